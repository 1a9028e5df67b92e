//! The Rerun sink: a recording checked by the official `rerun` CLI of the
//! same version, streaming to a local headless server, and the failure
//! cases (no viewer, refused connect, viewer gone mid-stream, unwritable or
//! unfinished save).
//!
//! The CLI must be on PATH (`pip install rerun-sdk==0.36.3`): without it the
//! tests that need it fail, they do not skip.
#![cfg(feature = "rerun")]

use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mpclab::controller::ControllerKind;
use mpclab::problem::{Plant, Problem};
use mpclab::rerun_sink::{self, RerunSink, RerunTarget, RERUN_SDK_VERSION};
use mpclab::sim::montecarlo::{self, McConfig};
use mpclab::sink::{Sink, StepEvent};

/// The `rerun` CLI, checked to be the SDK's version.
fn rerun_cli() -> Command {
    let out = Command::new("rerun")
        .arg("--version")
        .env("CI", "1")
        .output();
    let out = match out {
        Ok(o) => o,
        Err(e) => panic!(
            "the `rerun` command-line tool is not on PATH ({e}); install it with \
             `pip install rerun-sdk=={RERUN_SDK_VERSION}`"
        ),
    };
    let version = String::from_utf8_lossy(&out.stdout);
    assert!(
        version.contains(&format!("rerun-cli {RERUN_SDK_VERSION} ")),
        "`rerun --version` says {version:?}, expected {RERUN_SDK_VERSION}: \
         pip install rerun-sdk=={RERUN_SDK_VERSION}"
    );
    let mut cmd = Command::new("rerun");
    // No analytics from test runs.
    cmd.env("CI", "1").stdin(Stdio::null());
    cmd
}

fn run_cli(args: &[&str]) -> Output {
    let out = rerun_cli().args(args).output().expect("run rerun");
    assert!(
        out.status.success(),
        "rerun {args:?} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Verifies `rrd` with the CLI and returns what `rerun rrd print -v` shows.
fn cli_contents(rrd: &Path) -> String {
    let path = rrd.to_str().expect("utf-8 path");
    run_cli(&["rrd", "verify", path]);
    let out = run_cli(&["rrd", "print", "-vv", path]);
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn assert_has_paths(contents: &str, paths: &[&str]) {
    let missing: Vec<&&str> = paths.iter().filter(|p| !contents.contains(**p)).collect();
    assert!(
        missing.is_empty(),
        "entity paths {missing:?} not in the recording; `rerun rrd print` shows:\n{}",
        &contents[..contents.len().min(6000)]
    );
}

/// A small Monte-Carlo case recorded through `sink` by the real collector.
fn run_bench(sink: &mut dyn Sink) {
    let config = McConfig {
        problem: Problem::thesis(Plant::sine(), 0.3).expect("problem"),
        x0: vec![-1.0, 0.5, 2.0],
        runs: 2,
        steps: 4,
        seed: 7,
        controllers: vec![ControllerKind::Init, ControllerKind::Spline],
        threads: 1,
        limited_runs: Vec::new(),
        record_runs: 1,
    };
    montecarlo::run(&config, sink, &mut |_, _| {}).expect("monte carlo");
}

fn warnings_to(log: &Arc<Mutex<Vec<String>>>) -> Box<dyn FnMut(&str) + Send> {
    let log = Arc::clone(log);
    Box::new(move |msg| log.lock().unwrap().push(msg.to_string()))
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port()
}

fn url(port: u16) -> String {
    format!("rerun+http://127.0.0.1:{port}/proxy")
}

/// A headless Rerun gRPC server on loopback that writes what it receives
/// to `save`; stopped on drop. It runs in its own process group, because
/// pip's `rerun` is a launcher with the server as its child.
struct Server(Child, bool);

impl Server {
    fn start(port: u16, save: &Path) -> Server {
        use std::os::unix::process::CommandExt as _;
        let child = rerun_cli()
            .args(["--bind", "127.0.0.1", "--port", &port.to_string(), "--save"])
            .arg(save)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .process_group(0)
            .spawn()
            .expect("start rerun");
        let server = Server(child, false);
        let t0 = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "the rerun server did not listen on port {port}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        server
    }

    /// Interrupts the group (the server finishes its file), then kills
    /// what is left of it.
    fn stop(&mut self) {
        if std::mem::replace(&mut self.1, true) {
            return;
        }
        let group = format!("-{}", self.0.id());
        let signal = |sig: &str| {
            let _ = Command::new("kill")
                .args([sig, "--", &group])
                .stderr(Stdio::null())
                .status();
        };
        signal("-INT");
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = self.0.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        signal("-KILL");
        let _ = self.0.wait();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop();
    }
}

fn step(controller: ControllerKind, episode: u64, step: usize) -> StepEvent {
    StepEvent {
        controller,
        episode,
        x0_index: 0,
        step,
        x: (step as f64 * 0.3).sin(),
        u: -0.1 * step as f64,
        stage_cost: 0.5,
        seconds: 1e-5,
    }
}

fn leftovers(dir: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(dir)
        .expect("read dir")
        .map(|e| e.expect("entry").path())
        .collect()
}

#[test]
fn targets_parse_with_clear_errors() {
    assert_eq!("spawn".parse::<RerunTarget>().unwrap(), RerunTarget::Spawn);
    assert_eq!(
        "connect".parse::<RerunTarget>().unwrap(),
        RerunTarget::Connect(rerun_sink::DEFAULT_URL.to_string())
    );
    assert_eq!(
        "connect=rerun+http://127.0.0.1:9000/proxy"
            .parse::<RerunTarget>()
            .unwrap(),
        RerunTarget::Connect("rerun+http://127.0.0.1:9000/proxy".to_string())
    );
    assert_eq!(
        "save=out/run.rrd".parse::<RerunTarget>().unwrap(),
        RerunTarget::Save(PathBuf::from("out/run.rrd"))
    );
    for (bad, says) in [
        ("", "expected spawn, connect"),
        ("viewer", "expected spawn, connect"),
        ("save", "save=PATH"),
        ("save=", "save=PATH"),
        ("spawn=1", "no value"),
        ("connect=http://127.0.0.1:9876", "rerun+http://"),
        ("connect=rerun+http://127.0.0.1:9876", "--rerun connect URL"),
    ] {
        let err = bad.parse::<RerunTarget>().expect_err(bad).to_string();
        assert!(err.contains(says), "{bad:?} gave {err:?}");
    }
    let t: RerunTarget = "save=a.rrd".parse().unwrap();
    assert_eq!(t.to_string(), "save=a.rrd");
}

#[test]
fn bench_recording_is_read_by_the_official_cli() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bench.rrd");
    let target = RerunTarget::Save(path.clone());
    target.check().expect("writable");
    let log = Arc::new(Mutex::new(Vec::new()));
    let mut sink = rerun_sink::open_with_warnings(&target, "mpclab-bench", warnings_to(&log));
    assert!(sink.is_active());
    run_bench(&mut sink);
    assert!(!path.exists(), "the file appears only when finished");
    sink.finish();
    assert!(log.lock().unwrap().is_empty(), "{:?}", log.lock().unwrap());
    assert_eq!(
        leftovers(dir.path()),
        vec![path.clone()],
        "no temp file left"
    );
    use std::os::unix::fs::PermissionsExt as _;
    let mode = std::fs::metadata(&path).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o644, "a recording is readable by others");

    let contents = cli_contents(&path);
    assert_has_paths(
        &contents,
        &[
            "/problem",
            "/state/init/x0_0",
            "/state/spline/x0_2",
            "/control/spline/x0_1",
            "/stage_cost/init/x0_2",
            "/step_time_us/spline/x0_0",
            "/episode_cost/spline",
            "/value_function/spline/x0_0/stage_1/spline",
            "/value_function/spline/x0_2/stage_1/grid",
            "/montecarlo/init/mean_cost",
            "/montecarlo/spline/stderr_band",
            "/montecarlo/spline/error_bars",
            "index_name: step",
            "index_name: x0_index",
        ],
    );
    // The blueprint travels in the same file, activated.
    assert_has_paths(
        &contents,
        &[
            "BlueprintActivationCommand",
            "make_active: true",
            "/viewport",
            "/time_panel",
        ],
    );
}

#[test]
fn dashboard_recording_has_episode_timelines() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tui.rrd");
    let mut sink = rerun_sink::open(&RerunTarget::Save(path.clone()), "mpclab");
    sink.on_problem(&Problem::thesis(Plant::shifted_sine(), 0.5).unwrap());
    for episode in 0..2 {
        for k in 0..5 {
            for kind in [ControllerKind::Init, ControllerKind::Dp11] {
                sink.on_step(&step(kind, episode, k));
            }
        }
        sink.on_episode_end(ControllerKind::Init, episode, 3.0);
    }
    sink.finish();
    let contents = cli_contents(&path);
    assert_has_paths(
        &contents,
        &[
            "/state/init/x0_0",
            "/control/dp11/x0_0",
            "/episode_cost/init",
            "index_name: tick",
            "index_name: episode",
            "index_name: step",
        ],
    );
}

#[test]
fn an_unfinished_save_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cut.rrd");
    {
        let mut sink = rerun_sink::open(&RerunTarget::Save(path.clone()), "mpclab-bench");
        for k in 0..50 {
            sink.on_step(&step(ControllerKind::Spline, 0, k));
        }
        // Dropped without finish(), as when the run fails.
    }
    assert!(
        leftovers(dir.path()).is_empty(),
        "left behind: {:?}",
        leftovers(dir.path())
    );
}

#[test]
fn unwritable_save_paths_fail_the_check() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    for bad in [
        dir.path().to_path_buf(),
        dir.path().join("missing-dir").join("run.rrd"),
        file.join("run.rrd"),
    ] {
        let err = RerunTarget::Save(bad.clone())
            .check()
            .expect_err(&bad.display().to_string());
        assert!(
            matches!(err, mpclab::Error::Invalid { .. }),
            "{bad:?}: {err:?}"
        );
        assert!(err.to_string().contains("--rerun save path"), "{err}");
    }
    let missing = RerunTarget::Save(dir.path().join("no-such-dir").join("run.rrd"));
    let err = missing.check().unwrap_err().to_string();
    assert!(err.contains("does not exist"), "{err}");
    assert!(RerunTarget::Save(dir.path().join("ok.rrd")).check().is_ok());
    assert!(RerunTarget::Spawn.check().is_ok());
    assert_eq!(leftovers(dir.path()), vec![file], "check leaves nothing");
}

#[test]
fn a_refused_connect_warns_once_and_the_run_goes_on() {
    let port = free_port();
    let log = Arc::new(Mutex::new(Vec::new()));
    let t0 = Instant::now();
    let target = RerunTarget::Connect(url(port));
    let mut sink = rerun_sink::open_with_warnings(&target, "mpclab-bench", warnings_to(&log));
    assert!(
        t0.elapsed() < Duration::from_secs(5),
        "open took {:?}",
        t0.elapsed()
    );
    assert!(!sink.is_active());
    run_bench(&mut sink);
    sink.finish();
    let log = log.lock().unwrap();
    assert_eq!(log.len(), 1, "{log:?}");
    assert!(log[0].contains("no Rerun viewer at"), "{}", log[0]);
    assert!(log[0].contains("goes on"), "{}", log[0]);
    assert!(t0.elapsed() < Duration::from_secs(10));
}

#[test]
fn streams_to_a_local_headless_server() {
    let dir = tempfile::tempdir().unwrap();
    let received = dir.path().join("received.rrd");
    let port = free_port();
    let mut server = Server::start(port, &received);
    let log = Arc::new(Mutex::new(Vec::new()));
    let target = RerunTarget::Connect(url(port));
    let mut sink = rerun_sink::open_with_warnings(&target, "mpclab-bench", warnings_to(&log));
    assert!(sink.is_active(), "{:?}", log.lock().unwrap());
    run_bench(&mut sink);
    sink.finish();
    assert!(log.lock().unwrap().is_empty(), "{:?}", log.lock().unwrap());
    // The server writes as it receives; give it a moment, then stop it.
    let t0 = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(300));
        let size = std::fs::metadata(&received).map_or(0, |m| m.len());
        if size > 10_000 || t0.elapsed() > Duration::from_secs(20) {
            break;
        }
    }
    std::thread::sleep(Duration::from_millis(500));
    server.stop();
    let out = run_cli(&["rrd", "print", "-vv", received.to_str().unwrap()]);
    let contents = String::from_utf8_lossy(&out.stdout);
    assert_has_paths(
        &contents,
        &["/state/spline/x0_1", "/montecarlo/spline/mean_cost"],
    );
}

#[test]
fn a_viewer_closed_mid_stream_warns_once_and_the_run_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut server = Server::start(port, &dir.path().join("received.rrd"));
    let log = Arc::new(Mutex::new(Vec::new()));
    let target = RerunTarget::Connect(url(port));
    let mut sink = rerun_sink::open_with_warnings(&target, "mpclab", warnings_to(&log));
    assert!(sink.is_active());
    let mut k = 0;
    for _ in 0..20 {
        sink.on_step(&step(ControllerKind::Init, 0, k));
        k += 1;
        std::thread::sleep(Duration::from_millis(10));
    }
    server.stop();
    let t0 = Instant::now();
    while sink.is_active() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the sink did not notice the viewer was gone"
        );
        sink.on_step(&step(ControllerKind::Init, 0, k));
        k += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    // Later events are dropped, quickly, without more warnings.
    let t1 = Instant::now();
    for _ in 0..1000 {
        sink.on_step(&step(ControllerKind::Init, 1, k));
        k += 1;
    }
    sink.finish();
    assert!(t1.elapsed() < Duration::from_secs(2), "{:?}", t1.elapsed());
    let log = log.lock().unwrap();
    assert_eq!(log.len(), 1, "{log:?}");
    assert!(log[0].contains("went away"), "{}", log[0]);
}

/// Run by [`spawn_without_a_viewer_on_path_warns`] in a child process whose
/// PATH is an empty directory (PATH is process-wide, so not here).
#[test]
#[ignore = "run by spawn_without_a_viewer_on_path_warns in a child process"]
fn spawn_child_with_empty_path() {
    assert!(std::env::var_os("MPCLAB_RERUN_SPAWN_CHILD").is_some());
    let log = Arc::new(Mutex::new(Vec::new()));
    let mut sink: RerunSink =
        rerun_sink::open_with_warnings(&RerunTarget::Spawn, "mpclab", warnings_to(&log));
    if TcpStream::connect(("127.0.0.1", 9876)).is_ok() {
        // A viewer already listens on the default port: spawn reuses it.
        assert!(sink.is_active());
        println!("SPAWN-CHILD: reused a running viewer");
        return;
    }
    assert!(!sink.is_active());
    for k in 0..10 {
        sink.on_step(&step(ControllerKind::Spline, 0, k));
    }
    sink.finish();
    let log = log.lock().unwrap();
    assert_eq!(log.len(), 1, "{log:?}");
    assert!(log[0].contains("no `rerun` viewer on PATH"), "{}", log[0]);
    assert!(
        log[0].contains("pip install rerun-sdk==0.36.3"),
        "{}",
        log[0]
    );
    println!("SPAWN-CHILD: warned: {}", log[0]);
}

#[test]
fn spawn_without_a_viewer_on_path_warns() {
    let empty = tempfile::tempdir().unwrap();
    let out = Command::new(std::env::current_exe().unwrap())
        .args([
            "--ignored",
            "--exact",
            "spawn_child_with_empty_path",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("PATH", empty.path())
        .env("MPCLAB_RERUN_SPAWN_CHILD", "1")
        .output()
        .expect("run the child test");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("SPAWN-CHILD:"),
        "child failed ({}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}
