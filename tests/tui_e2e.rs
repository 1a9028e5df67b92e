//! The real binary in a pseudo-terminal: the dashboard appears, answers keys
//! (toggle, pause, help, view, resize, the f0 editor), quits with exit
//! status 0 and restores the terminal; without a terminal it refuses with
//! exit status 2.
//!
//! The pty output goes through a small terminal emulator ([`Screen`]), so the
//! checks read the screen as a person would (ratatui only sends the cells
//! that change, so the raw byte stream alone does not show whole words).
//! `key_latency_and_frame_rate_while_dp202_runs` prints what it measures
//! (`cargo test --release --test tui_e2e -- --nocapture`).
#![cfg(feature = "tui")]

use std::io::Write;
use std::process::Command;
use std::time::{Duration, Instant};

use expectrl::process::unix::WaitStatus;
use expectrl::session::OsSession;
use expectrl::Session;

const BIN: &str = env!("CARGO_BIN_EXE_mpclab");
const TIMEOUT: Duration = Duration::from_secs(20);

/// Enough of a VT100 for ratatui's crossterm output: cursor moves, clears,
/// text; styles are ignored.
struct Screen {
    w: usize,
    h: usize,
    cells: Vec<Vec<char>>,
    row: usize,
    col: usize,
    pending: Vec<u8>,
    /// Everything received, for checks on the raw stream.
    raw: Vec<u8>,
}

impl Screen {
    fn new(w: u16, h: u16) -> Screen {
        let (w, h) = (w as usize, h as usize);
        Screen {
            w,
            h,
            cells: vec![vec![' '; w]; h],
            row: 0,
            col: 0,
            pending: Vec::new(),
            raw: Vec::new(),
        }
    }

    fn resize(&mut self, w: u16, h: u16) {
        let raw = std::mem::take(&mut self.raw);
        *self = Screen::new(w, h);
        self.raw = raw;
    }

    fn text(&self) -> String {
        self.cells
            .iter()
            .map(|r| r.iter().collect::<String>())
            .collect::<Vec<_>>()
            .join("\n")
    }

    fn put(&mut self, c: char) {
        if self.row < self.h && self.col < self.w {
            self.cells[self.row][self.col] = c;
        }
        self.col += 1;
    }

    fn csi(&mut self, params: &str, fin: u8) {
        let nums: Vec<usize> = params
            .trim_start_matches('?')
            .split(';')
            .map(|p| p.parse().unwrap_or(0))
            .collect();
        let n = |i: usize, d: usize| nums.get(i).copied().filter(|&v| v > 0).unwrap_or(d);
        match fin {
            b'H' | b'f' => {
                self.row = n(0, 1) - 1;
                self.col = n(1, 1) - 1;
            }
            b'J' if params.is_empty() || params == "2" || params == "0" => {
                if params == "2" {
                    self.cells = vec![vec![' '; self.w]; self.h];
                } else if self.row < self.h {
                    for c in self.col.min(self.w)..self.w {
                        self.cells[self.row][c] = ' ';
                    }
                    for r in self.row + 1..self.h {
                        self.cells[r] = vec![' '; self.w];
                    }
                }
            }
            b'K' if self.row < self.h => {
                for c in self.col.min(self.w)..self.w {
                    self.cells[self.row][c] = ' ';
                }
            }
            b'A' => self.row = self.row.saturating_sub(n(0, 1)),
            b'B' => self.row += n(0, 1),
            b'C' => self.col += n(0, 1),
            b'D' => self.col = self.col.saturating_sub(n(0, 1)),
            b'G' => self.col = n(0, 1) - 1,
            _ => {}
        }
    }

    fn feed(&mut self, bytes: &[u8]) {
        self.raw.extend_from_slice(bytes);
        self.pending.extend_from_slice(bytes);
        let mut i = 0;
        let p = std::mem::take(&mut self.pending);
        while i < p.len() {
            let b = p[i];
            if b == 0x1b {
                let Some(&next) = p.get(i + 1) else { break };
                if next == b'[' {
                    let Some(end) = p[i + 2..].iter().position(|c| (0x40..=0x7e).contains(c))
                    else {
                        break;
                    };
                    let params = String::from_utf8_lossy(&p[i + 2..i + 2 + end]).to_string();
                    self.csi(&params, p[i + 2 + end]);
                    i += 3 + end;
                } else if next == b']' {
                    let Some(end) = p[i..].iter().position(|&c| c == 0x07) else {
                        break;
                    };
                    i += end + 1;
                } else {
                    i += 2;
                }
            } else if b < 0x20 {
                match b {
                    b'\r' => self.col = 0,
                    b'\n' => self.row += 1,
                    0x08 => self.col = self.col.saturating_sub(1),
                    _ => {}
                }
                i += 1;
            } else {
                let len = match b {
                    0x00..=0x7f => 1,
                    0xc0..=0xdf => 2,
                    0xe0..=0xef => 3,
                    _ => 4,
                };
                if i + len > p.len() {
                    break;
                }
                let c = std::str::from_utf8(&p[i..i + len])
                    .ok()
                    .and_then(|s| s.chars().next())
                    .unwrap_or('?');
                self.put(c);
                i += len;
            }
        }
        self.pending = p[i..].to_vec();
    }
}

struct Tui {
    session: OsSession,
    screen: Screen,
}

impl Tui {
    fn spawn(args: &[&str], cols: u16, rows: u16) -> Tui {
        let mut cmd = Command::new(BIN);
        cmd.args(args).env("TERM", "xterm-256color");
        let mut session = Session::spawn(cmd).expect("spawn mpclab in a pty");
        session
            .get_process_mut()
            .set_window_size(cols, rows)
            .expect("set the pty size");
        Tui {
            session,
            screen: Screen::new(cols, rows),
        }
    }

    /// Reads what the program has written so far.
    fn pump(&mut self) {
        let mut buf = [0u8; 65536];
        loop {
            match self.session.try_read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => self.screen.feed(&buf[..n]),
            }
        }
    }

    /// Keeps reading for `d` (a real terminal reads all the time).
    fn watch(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.pump();
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Waits until the screen shows `needle`; returns how long that took.
    fn wait_for(&mut self, needle: &str) -> Duration {
        let t0 = Instant::now();
        loop {
            self.pump();
            if self.screen.text().contains(needle) {
                return t0.elapsed();
            }
            assert!(
                t0.elapsed() < TIMEOUT,
                "'{needle}' did not appear; the screen:\n{}",
                self.screen.text()
            );
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    fn send(&mut self, keys: &str) {
        self.session.write_all(keys.as_bytes()).unwrap();
        self.session.flush().unwrap();
    }

    fn resize(&mut self, cols: u16, rows: u16) {
        self.pump();
        self.session
            .get_process_mut()
            .set_window_size(cols, rows)
            .unwrap();
        self.screen.resize(cols, rows);
    }

    /// Reads until the program exits; its status.
    fn wait_exit(&mut self) -> WaitStatus {
        let t0 = Instant::now();
        loop {
            self.pump();
            match self.session.get_process().status() {
                Ok(WaitStatus::StillAlive) if t0.elapsed() < TIMEOUT => {
                    std::thread::sleep(Duration::from_millis(2))
                }
                Ok(status) => {
                    self.pump();
                    return status;
                }
                Err(e) => panic!("wait for mpclab: {e}"),
            }
        }
    }

    fn assert_restored(&self) {
        let raw = String::from_utf8_lossy(&self.screen.raw);
        let quit = raw.rfind("\x1b[?1049l").expect("alternate screen left");
        assert!(raw.rfind("\x1b[?1049h").unwrap() < quit);
        assert!(raw.contains("\x1b[?1000l"), "mouse capture released");
    }
}

fn exited_ok(status: WaitStatus) -> bool {
    matches!(status, WaitStatus::Exited(_, 0))
}

#[test]
fn dashboard_answers_keys_and_quits_cleanly() {
    let mut t = Tui::spawn(
        &["--controllers", "init,spline,dp202", "--seed", "3"],
        100,
        30,
    );
    t.wait_for("This episode");
    t.wait_for("Monte-Carlo cost");
    t.wait_for("sine f0 = sin(3*pi/4*x) σ=0.2 N=5 a=2 c=0 x0=-1 seed=3");
    // Toggle init off: its row says so in both tables.
    t.send("1");
    t.wait_for("init off");
    t.wait_for("init             off");
    // Pause: the header says so and the step counter stops.
    t.send(" ");
    t.wait_for("paused");
    // Help overlay, closed again with '?'.
    t.send("?");
    t.wait_for("mpclab keys");
    t.wait_for("single step (pauses)");
    t.send("?");
    // One single step (the pause may have come before the first step), then
    // the value view of the spline controller.
    t.send(".");
    t.send("\t");
    t.wait_for("Adaptive grid G_k (Fig 4.6)");
    t.wait_for("Value functions J_k");
    // Too small, then big enough again.
    t.resize(60, 20);
    t.wait_for("Terminal too small");
    t.resize(100, 30);
    t.wait_for("Adaptive grid G_k (Fig 4.6)");
    t.send("q");
    let status = t.wait_exit();
    assert!(exited_ok(status), "{status:?}");
    t.assert_restored();
}

/// A plant of two states: the controllers that run on it, the state shown
/// cycled with `i`, the phase plane under the tables and in its own view,
/// and back on the thesis' plant the live view; quits cleanly.
#[test]
fn a_two_state_plant_shows_its_states_and_phase_plane() {
    let mut t = Tui::spawn(
        &["--plant", "sine-chain", "--controllers", "init,tree,saa"],
        100,
        36,
    );
    t.wait_for("sine-chain");
    t.wait_for("σ=(0.1, 0.2) N=5 x0=(-1, -0.5)");
    t.wait_for("x1_k");
    t.wait_for("Phase plane: x1 ");
    assert!(
        t.screen.text().contains("2 spline           off"),
        "{}",
        t.screen.text()
    );
    t.send("i");
    t.wait_for("x2_k");
    t.send("\t");
    t.wait_for("Phase plane (x1, x2), this episode");
    t.wait_for("State x2_k, this episode");
    t.resize(160, 48);
    t.wait_for("Phase plane (x1, x2), this episode");
    // The thesis' grid controllers run on two states: spline's key adds it.
    t.send("2");
    t.wait_for("spline");
    // The next plant is the thesis' sine with |u| <= 0.5: no phase plane,
    // the live view, the bounds in the header and the share of steps on them.
    t.send("p");
    t.wait_for("sine-bounded f0 = sin(3*pi/4*x)");
    t.wait_for("u∈[-0.5, 0.5]");
    t.wait_for("State x_k, this episode");
    t.send("q");
    let status = t.wait_exit();
    assert!(exited_ok(status), "{status:?}");
    t.assert_restored();
}

/// The f0 editor: `f` opens it on the plant's f0, a syntax error shows as
/// you type, `q` is text there, Enter switches to the plant `custom`.
#[test]
fn f0_editor_switches_to_your_own_plant() {
    let mut t = Tui::spawn(&["--controllers", "init"], 100, 30);
    t.wait_for("sine f0 = sin(3*pi/4*x) σ=0.2");
    t.send("f");
    t.wait_for("f0(x) = sin(3*pi/4*x)");
    t.wait_for(" ok · Enter runs it as plant custom");
    // Backspace (DEL) over the whole text, then an unknown name.
    t.send(&"\x7f".repeat("sin(3*pi/4*x)".len()));
    t.send("x/2 + q");
    t.wait_for("f0(x) = x/2 + q");
    t.wait_for("unknown name 'q'");
    t.send("\x7f");
    t.send("tanh(x)");
    t.wait_for(" ok · Enter runs it as plant custom");
    t.send("\r");
    t.wait_for("custom f0 = x/2 + tanh(x) σ=0.2");
    t.wait_for("This episode");
    t.send("q");
    let status = t.wait_exit();
    assert!(exited_ok(status), "{status:?}");
    t.assert_restored();
}

#[test]
fn ctrl_c_quits_with_status_0_and_restores_the_terminal() {
    let mut t = Tui::spawn(&["--controllers", "init"], 80, 24);
    t.wait_for("This episode");
    t.send("\x03");
    let status = t.wait_exit();
    assert!(exited_ok(status), "{status:?}");
    t.assert_restored();
}

#[test]
fn sigterm_and_sigint_from_outside_quit_and_restore_the_terminal() {
    for sig in ["-TERM", "-INT"] {
        let mut t = Tui::spawn(&["--controllers", "init"], 80, 24);
        t.wait_for("This episode");
        let pid = t.session.get_process().pid().to_string();
        let kill = Command::new("kill").args([sig, &pid]).status().unwrap();
        assert!(kill.success());
        let status = t.wait_exit();
        assert!(exited_ok(status), "{sig}: {status:?}");
        t.assert_restored();
    }
}

/// A terminal window closed under the dashboard: the pty's master goes away
/// and the shell's hang-up signal follows. The dashboard must end (crossterm
/// alone would read the dead tty forever, on a core), with 128 + SIGHUP.
#[test]
fn a_closed_terminal_ends_the_dashboard() {
    use nix::fcntl::{fcntl, FcntlArg, FdFlag, OFlag};
    use nix::pty::{openpty, Winsize};
    use std::os::fd::AsRawFd;
    use std::os::unix::process::ExitStatusExt;

    let size = Winsize {
        ws_row: 24,
        ws_col: 80,
        ws_xpixel: 0,
        ws_ypixel: 0,
    };
    let pty = openpty(Some(&size), None).expect("openpty");
    // The child must not inherit the master, or closing ours closes nothing.
    fcntl(
        pty.master.as_raw_fd(),
        FcntlArg::F_SETFD(FdFlag::FD_CLOEXEC),
    )
    .unwrap();
    let slave = std::fs::File::from(pty.slave);
    let mut child = Command::new(BIN)
        .args(["--controllers", "init"])
        .env("TERM", "xterm-256color")
        .stdin(slave.try_clone().unwrap())
        .stdout(slave.try_clone().unwrap())
        .stderr(slave)
        .spawn()
        .expect("spawn mpclab on the pty");
    let fd = pty.master.as_raw_fd();
    let flags = OFlag::from_bits_truncate(fcntl(fd, FcntlArg::F_GETFL).unwrap());
    fcntl(fd, FcntlArg::F_SETFL(flags | OFlag::O_NONBLOCK)).unwrap();
    let mut master = std::fs::File::from(pty.master);
    let mut screen = Screen::new(80, 24);
    let t0 = Instant::now();
    let mut buf = [0u8; 65536];
    while !screen.text().contains("This episode") {
        match std::io::Read::read(&mut master, &mut buf) {
            Ok(n) if n > 0 => screen.feed(&buf[..n]),
            _ => std::thread::sleep(Duration::from_millis(5)),
        }
        assert!(
            t0.elapsed() < TIMEOUT,
            "no dashboard; the screen:\n{}",
            screen.text()
        );
    }
    drop(master);
    std::thread::sleep(Duration::from_millis(300));
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-HUP", &pid])
        .status()
        .unwrap()
        .success());
    let t0 = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if t0.elapsed() > Duration::from_secs(10) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the dashboard still ran 10 s after its terminal closed and SIGHUP");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    // It ends on its own, by a status and not by a signal: 1 where drawing on
    // the dead terminal failed first (its message to a stderr that is gone
    // as well), 0 or 128 + 1 where the hang-up was seen first.
    assert!(
        matches!(status.code(), Some(0 | 1 | 129)),
        "{status:?} (signal {:?})",
        status.signal()
    );
}

#[test]
fn without_a_terminal_it_points_at_bench() {
    let out = Command::new(BIN)
        .args(["--controllers", "init"])
        .output()
        .expect("run mpclab");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("terminal") && err.contains("mpclab bench"),
        "{err}"
    );
    assert!(out.stdout.is_empty());
}

/// Key press to its effect on the screen, with dp202 and static running flat
/// out on shifted-sine (and the static table rebuilt for a new sigma), and the
/// UI's own frame statistics from the help overlay.
#[test]
fn key_latency_and_frame_rate_while_dp202_runs() {
    let mut t = Tui::spawn(
        &["--controllers", "dp202,static", "--plant", "shifted-sine"],
        100,
        30,
    );
    t.wait_for("This episode");
    t.send(&"+".repeat(10));
    t.wait_for("▶ max");
    t.send("S"); // new sigma: the static table is rebuilt
    t.wait_for("σ=5");
    let mut latencies = Vec::new();
    for i in 0..20 {
        t.watch(Duration::from_millis(50));
        let t0 = Instant::now();
        t.send(" ");
        t.wait_for(if i % 2 == 0 { "paused" } else { "▶ max" });
        latencies.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    latencies.sort_by(f64::total_cmp);
    let (med, worst) = (
        latencies[latencies.len() / 2],
        latencies[latencies.len() - 1],
    );
    // Still running flat out (20 toggles leave it running).
    t.watch(Duration::from_millis(1500));
    t.send("?");
    t.wait_for("worst frame gap");
    let text = t.screen.text();
    let line = text
        .lines()
        .find(|l| l.contains(" fps, worst frame gap"))
        .unwrap();
    let stats = &line[line.find("UI:").unwrap()..];
    let nums: Vec<f64> = stats
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .filter_map(|s| s.parse().ok())
        .collect();
    let (fps, gap) = (nums[0], nums[1]);
    eprintln!(
        "key press to screen through the pty: median {med:.1} ms, worst {worst:.1} ms \
         (20 presses); UI {fps} fps, worst frame gap {gap} ms over the last second \
         (dp202 + static at max speed)"
    );
    t.send("q");
    let status = t.wait_exit();
    assert!(exited_ok(status), "{status:?}");
    // Bounds for a shared CI machine; the figures are printed above.
    assert!(med < 50.0, "median key latency {med} ms");
    assert!(worst < 250.0, "worst key latency {worst} ms");
    assert!(fps >= 30.0, "{fps} fps");
}
