//! `mpclab sweep` and `mpclab merge` as users and schedulers run them: the
//! same merged table from one process, from Slurm array tasks, from
//! concurrent `--shard` processes and from a Kubernetes Indexed Job's
//! environment; resuming after SIGKILL; merges that must fail and name what
//! is wrong; bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_mpclab");

/// The 24-cell sweep of these tests: 2 plants x 3 sigmas x 2 a x 2 N, small
/// enough to run in a few seconds.
const GRID: [&str; 17] = [
    "--plant",
    "sine,hump",
    "--sigma",
    "0.1:0.3:0.1",
    "--a",
    "1,2",
    "--horizon",
    "3,5",
    "--controllers",
    "init,static,opt",
    "--runs",
    "6",
    "--steps",
    "4",
    "--x0=-1,0.5",
    "--seed",
    "3",
];

/// A command with none of the scheduler variables the test runner itself
/// may have inherited.
fn mpclab() -> Command {
    let mut c = Command::new(BIN);
    for k in mpclab::sweep::SHARD_ENV {
        c.env_remove(k);
    }
    c
}

fn run(cmd: &mut Command) -> Output {
    cmd.output().expect("run mpclab")
}

fn ok(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "mpclab failed: {err}");
    err
}

fn sweep(dir: &Path, extra: &[&str]) -> Command {
    let mut c = mpclab();
    c.arg("sweep").args(GRID).arg("--out").arg(dir).args(extra);
    c
}

fn merge(dirs: &[&Path], out: &Path) -> Output {
    run(mpclab().arg("merge").args(dirs).arg("--out").arg(out))
}

/// The merged table without its measured-time columns.
fn table_without_times(out: &Path) -> String {
    let text = std::fs::read_to_string(out.join("sweep.csv")).expect("sweep.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| !header[i].contains("time"))
        .collect();
    // No field of this grid's table holds a comma (the f0s have none).
    let mut s = String::new();
    for line in std::iter::once(header.join(",").as_str()).chain(lines) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), header.len(), "{line}");
        s.push_str(&keep.iter().map(|&i| f[i]).collect::<Vec<_>>().join(","));
        s.push('\n');
    }
    s
}

fn cell_files(dir: &Path) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(dir.join("cells")) else {
        return Vec::new();
    };
    let mut v: Vec<String> = entries
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    v.sort();
    v
}

/// The unsharded sweep, merged: the reference every other way of running
/// it must reproduce. Computed once for all tests.
fn reference() -> &'static String {
    static REF: OnceLock<String> = OnceLock::new();
    REF.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let err = ok(&run(&mut sweep(&dir.path().join("s"), &[])));
        assert!(err.contains("shard 1/1 (every cell: no --shard"), "{err}");
        let out = dir.path().join("merged");
        ok(&merge(&[&dir.path().join("s")], &out));
        let t = table_without_times(&out);
        // 24 cells x 3 controllers x 2 x0, plus the header.
        assert_eq!(t.lines().count(), 24 * 3 * 2 + 1);
        if cfg!(feature = "plots") {
            let files: Vec<String> = std::fs::read_dir(out.join("figures"))
                .unwrap()
                .flatten()
                .map(|e| e.file_name().to_string_lossy().to_string())
                .collect();
            for plant in ["sine", "hump"] {
                for f in ["gap-vs-sigma", "gap-vs-a", "gap-vs-horizon", "time-vs-gap"] {
                    let name = format!("{f}-{plant}.svg");
                    assert!(files.contains(&name), "{name} not in {files:?}");
                }
            }
        }
        t
    })
}

fn slurm_task(cmd: &mut Command, id: u32) -> &mut Command {
    cmd.env("SLURM_ARRAY_TASK_ID", id.to_string())
        .env("SLURM_ARRAY_TASK_MIN", "1")
        .env("SLURM_ARRAY_TASK_MAX", "3")
}

#[test]
fn slurm_array_tasks_merge_to_the_unsharded_table_and_two_of_three_fail() {
    let dir = tempfile::tempdir().unwrap();
    let shards: Vec<PathBuf> = (1..=3)
        .map(|i| dir.path().join(format!("task{i}")))
        .collect();
    let mut counts = Vec::new();
    for (i, d) in shards.iter().enumerate() {
        let err = ok(&run(slurm_task(&mut sweep(d, &[]), i as u32 + 1)));
        assert!(
            err.contains(&format!(
                "SLURM_ARRAY_TASK_ID={} of 3 tasks starting at 1",
                i + 1
            )),
            "{err}"
        );
        counts.push(cell_files(d).len());
    }
    // Every cell in exactly one shard.
    assert_eq!(counts.iter().sum::<usize>(), 24, "{counts:?}");
    let out = dir.path().join("merged");
    let all: Vec<&Path> = shards.iter().map(PathBuf::as_path).collect();
    ok(&merge(&all, &out));
    assert_eq!(&table_without_times(&out), reference());

    // Two of the three: fails, names each missing cell, writes nothing.
    let partial = dir.path().join("partial");
    let o = merge(&all[..2], &partial);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("{} of 24 cells are missing", counts[2])),
        "{err}"
    );
    for f in cell_files(&shards[2]) {
        let id = f.trim_end_matches(".json");
        assert!(err.contains(&format!("missing cell {id} (")), "{id}: {err}");
    }
    assert!(!partial.exists(), "merge wrote {partial:?} on an error");
}

#[test]
fn four_concurrent_shard_processes_in_one_directory() {
    let dir = tempfile::tempdir().unwrap();
    let shared = dir.path().join("shared");
    let children: Vec<_> = (1..=4)
        .map(|i| {
            sweep(&shared, &["--shard", &format!("{i}/4"), "--threads=1"])
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for c in children {
        ok(&c.wait_with_output().unwrap());
    }
    assert_eq!(cell_files(&shared).len(), 24);
    let out = dir.path().join("merged");
    ok(&merge(&[&shared], &out));
    assert_eq!(&table_without_times(&out), reference());
}

#[test]
fn kubernetes_indexed_job_environment() {
    let dir = tempfile::tempdir().unwrap();
    let shared = dir.path().join("pvc");
    for idx in 0..3 {
        let err = ok(&run(
            sweep(&shared, &["--shards", "3"]).env("JOB_COMPLETION_INDEX", idx.to_string())
        ));
        assert!(
            err.contains(&format!(
                "JOB_COMPLETION_INDEX={idx} (0-based) with --shards 3"
            )),
            "{err}"
        );
        assert!(err.contains(&format!("shard {}/3", idx + 1)), "{err}");
    }
    let out = dir.path().join("merged");
    ok(&merge(&[&shared], &out));
    assert_eq!(&table_without_times(&out), reference());
    // The index without --shards is an error, not a silent full run.
    let o = run(sweep(&dir.path().join("x"), &[]).env("JOB_COMPLETION_INDEX", "0"));
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--shards"));
}

#[test]
fn a_sweep_killed_with_sigkill_resumes_to_the_same_table() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("s");
    let mut child = sweep(&d, &[]).stderr(Stdio::null()).spawn().unwrap();
    let t0 = Instant::now();
    while cell_files(&d)
        .iter()
        .filter(|f| f.ends_with(".json"))
        .count()
        < 3
    {
        assert!(t0.elapsed() < Duration::from_secs(120), "no cells appeared");
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let done = cell_files(&d)
        .iter()
        .filter(|f| !f.starts_with('.'))
        .count();
    assert!(done < 24, "the sweep finished before it was killed");
    // What a kill during a write leaves: a temporary file next to the cells.
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("sweep.json")).unwrap()).unwrap();
    let missing = manifest["cells"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["id"].as_str().unwrap().to_string())
        .find(|id| !d.join("cells").join(format!("{id}.json")).exists())
        .unwrap();
    std::fs::write(
        d.join("cells").join(format!(".{missing}.Ab12Cd.tmp")),
        "{\"format\": 1, \"id\"",
    )
    .unwrap();
    // A merge now fails: the half-written file is not a cell.
    let o = merge(&[&d], &dir.path().join("early"));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains(&format!("missing cell {missing}")));

    let err = ok(&run(&mut sweep(&d, &[])));
    assert!(err.contains(&format!("{done} already complete")), "{err}");
    assert!(err.contains("removed 1 temporary file"), "{err}");
    let files = cell_files(&d);
    assert_eq!(files.len(), 24, "{files:?}");
    assert!(files.iter().all(|f| !f.starts_with('.')), "{files:?}");
    let out = dir.path().join("merged");
    ok(&merge(&[&d], &out));
    assert_eq!(&table_without_times(&out), reference());
    // A complete sweep started again computes nothing.
    let err = ok(&run(&mut sweep(&d, &[])));
    assert!(err.contains("24 already complete, 0 to run"), "{err}");
}

/// A small sweep of its own for the error paths.
fn small(dir: &Path, runs: &str) -> Command {
    let mut c = mpclab();
    c.args([
        "sweep",
        "--plant",
        "sine",
        "--sigma",
        "0.2,0.3",
        "--controllers",
        "init,opt",
        "--runs",
        runs,
        "--steps",
        "3",
        "--x0=-1,0.5",
    ])
    .arg("--out")
    .arg(dir);
    c
}

#[test]
fn conflicting_cells_and_sweeps_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let err = ok(&run(&mut small(&a, "4")));
    // Stderr is not a terminal: one line per finished cell, with its time.
    assert_eq!(err.matches("] cell ").count(), 2, "{err}");
    assert!(err.contains("[2/2] cell ") && err.contains(" s\n"), "{err}");

    // Another sweep in the same directory: named, nothing run.
    let o = run(&mut small(&a, "5"));
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("holds a different sweep") && e.contains("runs: 4 -> 5"),
        "{e}"
    );

    // The same cell computed twice, in two directories: a conflict.
    let b = dir.path().join("b");
    ok(&run(&mut small(&b, "4")));
    let o = merge(&[&a, &b], &dir.path().join("m1"));
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(e.matches("conflicting cell").count(), 2, "{e}");
    assert!(e.contains("computed twice"), "{e}");
    // ...but the same file copied twice is one cell.
    let copy = dir.path().join("copy");
    std::fs::create_dir_all(copy.join("cells")).unwrap();
    std::fs::copy(a.join("sweep.json"), copy.join("sweep.json")).unwrap();
    for f in cell_files(&a) {
        std::fs::copy(a.join("cells").join(&f), copy.join("cells").join(&f)).unwrap();
    }
    ok(&merge(&[&a, &copy], &dir.path().join("m2")));

    // A cell file whose contents no longer match its id.
    let f = a.join("cells").join(&cell_files(&a)[0]);
    let text = std::fs::read_to_string(&f).unwrap();
    std::fs::write(&f, text.replacen("seed 1", "seed 2", 1)).unwrap();
    let o = merge(&[&a], &dir.path().join("m3"));
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    let id = cell_files(&a)[0].trim_end_matches(".json").to_string();
    assert!(e.contains(&format!("conflicting cell {id}")), "{e}");
    assert!(!dir.path().join("m3").exists());
    // Resuming in that directory names it too.
    let o = run(&mut small(&a, "4"));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains(&id));
}

#[test]
fn a_cell_is_the_bench_case() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("s");
    ok(&run(&mut small(&d, "4")));
    ok(&merge(&[&d], &dir.path().join("m")));
    let table = std::fs::read_to_string(dir.path().join("m/sweep.csv")).unwrap();
    let csv = dir.path().join("bench.csv");
    ok(&run(mpclab().args([
        "bench",
        "--plant",
        "sine",
        "--sigma",
        "0.3",
        "--controllers",
        "init,opt",
        "--runs",
        "4",
        "--steps",
        "3",
        "--x0=-1,0.5",
        "--quiet",
        "--csv",
        csv.to_str().unwrap(),
    ])));
    let bench = std::fs::read_to_string(&csv).unwrap();
    // bench: plant,plant_f0,sigma,controller,x0,runs,mean_cost,stderr,u0,...
    let mut compared = 0;
    for line in bench.lines().skip(1) {
        let b: Vec<&str> = line.split(',').collect();
        let row = table
            .lines()
            .map(|l| l.split(',').collect::<Vec<_>>())
            .find(|r| r[3] == "0.3" && r[12] == b[3] && r[14] == b[4])
            .unwrap_or_else(|| panic!("no sweep row for {line}"));
        assert_eq!(&row[15..18], &b[6..9], "mean cost, stderr, u0 of {line}");
        assert_eq!(row[18], b[9], "gap of {line}");
        compared += 1;
    }
    assert_eq!(compared, 4);
}

#[test]
fn an_empty_shard_exits_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let dirs: Vec<PathBuf> = (1..=8).map(|i| dir.path().join(format!("s{i}"))).collect();
    let mut empty = 0;
    for (i, d) in dirs.iter().enumerate() {
        let err = ok(&run(
            small(d, "3").args(["--shard", &format!("{}/8", i + 1)])
        ));
        if err.contains("no cells (the 2 cell ids all hash to other shards)") {
            empty += 1;
        }
    }
    // Two cells in eight shards leave at least six empty.
    assert!(empty >= 6, "{empty}");
    let all: Vec<&Path> = dirs.iter().map(PathBuf::as_path).collect();
    ok(&merge(&all, &dir.path().join("m")));
}

#[test]
fn bad_input_is_named_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never");
    let cases: [(&[&str], &str); 9] = [
        (&["--sigma", "0.1,x"], "'x' is not a number"),
        (&["--sigma", "0.1:0.3:0"], "the step must be > 0"),
        (&["--sigma", "0.3:0.1:0.1"], "TO must not be below FROM"),
        (&["--sigma", "0.1:0.3"], "expected a number or FROM:TO:STEP"),
        (&["--sigma", "-0.1"], "sigma"),
        (&["--shard", "0/3"], "between 1 and 3"),
        (&["--shard", "4/3"], "between 1 and 3"),
        (&["--plant", "sine,nosuch"], "unknown plant 'nosuch'"),
        (&["--horizon", "0"], "horizon"),
    ];
    for (extra, want) in cases {
        let mut c = mpclab();
        c.args(["sweep", "--runs", "3", "--controllers", "init"]);
        if !extra.contains(&"--plant") {
            c.args(["--plant", "sine"]);
        }
        c.args(extra).arg("--out").arg(&out);
        let o = run(&mut c);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {e}");
        assert!(e.contains(want), "{extra:?}: {e}");
        assert!(!e.contains("panicked"), "{e}");
        assert!(!out.exists(), "{extra:?} created {out:?}");
    }
    // An --out that cannot be a directory.
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    let o = run(small(&file.join("sub"), "3").arg("--quiet"));
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot create the sweep directory"));
    // merge of a directory that is no sweep.
    let o = merge(&[dir.path()], &dir.path().join("m"));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("has no sweep.json"));
}

#[test]
fn the_cluster_files_run_mpclab_sweep_and_merge() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/cluster");
    let sbatch = std::fs::read_to_string(root.join("sweep.sbatch")).unwrap();
    assert!(sbatch.starts_with("#!"));
    assert!(sbatch.contains("#SBATCH --array="), "no job array");
    assert!(sbatch.contains("sweep") && sbatch.contains("merge"));
    assert!(
        sbatch.contains("afterok:$SLURM_ARRAY_JOB_ID"),
        "no merge job after the array"
    );
    // A structural check of the Kubernetes Job (no YAML parser among the
    // dependencies; tests/cluster/slurm.sh parses it when python3 has yaml).
    let yaml = std::fs::read_to_string(root.join("sweep-job.yaml")).unwrap();
    assert!(!yaml.contains('\t'), "YAML must not be indented with tabs");
    let value = |key: &str| -> Vec<String> {
        yaml.lines()
            .filter_map(|l| l.trim().strip_prefix(key))
            .map(|v| v.trim().to_string())
            .collect()
    };
    assert!(value("completionMode:").contains(&"Indexed".to_string()));
    let completions = value("completions:");
    assert_eq!(completions.len(), 2, "{completions:?}"); // the sweep and the merge Job
    let n = &completions[0];
    assert!(
        yaml.contains(&format!("\"--shards\", \"{n}\"")),
        "--shards {n} not in the Job"
    );
}

#[test]
fn an_edited_plant_file_is_a_different_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let plant = dir.path().join("mine.toml");
    let write = |f0: &str| {
        std::fs::write(
            &plant,
            format!("name = \"mine\"\nf0 = \"{f0}\"\nsigma = [0.2]\nx0 = [-1, 0.5]\n"),
        )
        .unwrap()
    };
    let d = dir.path().join("s");
    let sweep = || {
        let mut c = mpclab();
        c.args(["sweep", "--plant"])
            .arg(&plant)
            .args([
                "--controllers",
                "init",
                "--runs",
                "3",
                "--steps",
                "3",
                "--out",
            ])
            .arg(&d);
        c
    };
    write("x/2 + sin(x)");
    ok(&run(&mut sweep()));
    write("x/2 + sin(x)/2");
    let o = run(&mut sweep());
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("(mine sigma=0.2 a=2 c=0 N=5) has changed (f0: "),
        "{e}"
    );
}

#[test]
fn on_a_terminal_a_progress_bar_counts_cells_with_an_eta() {
    use expectrl::process::unix::WaitStatus;
    use expectrl::Session;
    let dir = tempfile::tempdir().unwrap();
    let mut cmd = mpclab();
    cmd.args([
        "sweep",
        "--plant",
        "sine",
        "--sigma",
        "0.1,0.2,0.3",
        "--controllers",
        "init,opt",
        "--runs",
        "200",
        "--x0=-1,0.5",
    ])
    .arg("--out")
    .arg(dir.path().join("s"))
    .env("TERM", "xterm-256color");
    let mut session = Session::spawn(cmd).expect("spawn mpclab in a pty");
    let mut raw = Vec::new();
    let mut buf = [0u8; 65536];
    let t0 = Instant::now();
    let status = loop {
        while let Ok(n @ 1..) = session.try_read(&mut buf) {
            raw.extend_from_slice(&buf[..n]);
        }
        match session.get_process().status() {
            Ok(WaitStatus::StillAlive) => {
                assert!(t0.elapsed() < Duration::from_secs(120), "no exit");
                std::thread::sleep(Duration::from_millis(2));
            }
            Ok(s) => break s,
            Err(e) => panic!("wait for mpclab: {e}"),
        }
    };
    while let Ok(n @ 1..) = session.try_read(&mut buf) {
        raw.extend_from_slice(&buf[..n]);
    }
    assert!(matches!(status, WaitStatus::Exited(_, 0)), "{status:?}");
    let text = String::from_utf8_lossy(&raw);
    // Redrawn in place: cells done of total, and an ETA.
    assert!(
        text.contains("cells 0/3") && text.contains("(eta "),
        "{text}"
    );
    assert!(text.contains('\r'), "{text}");
    // The per-cell lines are for batch logs.
    assert!(!text.contains("] cell "), "{text}");
    assert_eq!(cell_files(&dir.path().join("s")).len(), 3);
}
