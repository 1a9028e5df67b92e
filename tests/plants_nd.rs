//! Plant files in several dimensions: a good one on every headless command,
//! and every mistake a clear message, exit 2 and no output file.

use std::path::Path;
use std::process::{Command, Output};

fn mpclab(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mpclab"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("run mpclab")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A damped oscillator with a nonlinear spring, as the README writes a plant.
const GOOD: &str = r#"
name = "duffing"
description = "a damped Duffing oscillator, forced by u"
states = ["p", "v"]
controls = ["u"]
dxdt = ["v", "-k*p - eps*p^3 - c*v + u"]
dt = 0.1
integrator = "rk4"
substeps = 2
Q = [1, 0.1]
R = 0.5
x_ref = [0, 0]
horizon = 10
steps = 15
sigma = [[0.01, 0.02], 0.05]
x0 = { p = [-1, 1], v = [0] }

[parameters]
k = 1.0
eps = 0.5
c = 0.1
"#;

fn write(dir: &Path, name: &str, text: &str) {
    std::fs::write(dir.join(name), text).unwrap();
}

fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn a_two_state_plant_file_runs_on_every_headless_command() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write(d, "duffing.toml", GOOD);
    let out = mpclab(
        &[
            "control",
            "--plant",
            "duffing.toml",
            "--controller",
            "tree",
            "--x",
            "-1,0",
            "--json",
        ],
        d,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["states"], serde_json::json!(["p", "v"]));
    assert_eq!(v["x"], serde_json::json!([-1.0, 0.0]));
    assert_eq!(v["u"].as_array().unwrap().len(), 1);
    assert_eq!(v["u_sequence"].as_array().unwrap().len(), 10);
    assert_eq!(v["solution"].as_array().unwrap().len(), 1 + 9 * 9);
    let out = mpclab(
        &[
            "bench",
            "--plant",
            "duffing.toml",
            "--controllers",
            "init,tree,saa,moments",
            "--runs",
            "4",
            "--out",
            "r.json",
            "--csv",
            "r.csv",
            "--quiet",
        ],
        d,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("r.json")).unwrap()).unwrap();
    assert_eq!(r["steps"], 15, "the plant's episode length");
    assert_eq!(r["x0"], serde_json::json!([[-1.0, 0.0], [1.0, 0.0]]));
    assert_eq!(r["sigma"], serde_json::json!([0.01, 0.02]));
    let csv = std::fs::read_to_string(d.join("r.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    for col in ["sigma_p", "sigma_v", "x0_p", "x0_v", "u0_u"] {
        assert!(header.contains(col), "{header}");
    }
    assert_eq!(csv.lines().count(), 1 + 4 * 2);
    let out = mpclab(
        &[
            "sweep",
            "--plant",
            "duffing.toml,sine",
            "--controllers",
            "init,tree",
            "--runs",
            "3",
            "--out",
            "sw",
            "--quiet",
        ],
        d,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let out = mpclab(&["merge", "sw", "--out", "merged", "--quiet"], d);
    assert!(out.status.success(), "{}", stderr(&out));
    let table = std::fs::read_to_string(d.join("merged/sweep.csv")).unwrap();
    // Two noise levels of the file's, three of sine's; 2 and 11 x0; 2 controllers.
    assert_eq!(table.lines().count(), 1 + 2 * 2 * 2 + 3 * 11 * 2, "{table}");
    assert!(
        table.contains("duffing") && table.contains("-1 0"),
        "{table}"
    );
}

#[test]
fn mistakes_in_plant_files_and_flags_are_named_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        (
            "threef.toml",
            GOOD.replace(
                r#"dxdt = ["v", "-k*p - eps*p^3 - c*v + u"]"#,
                r#"dxdt = ["v", "u", "p"]"#,
            ),
            vec!["3 expressions for 2 states"],
        ),
        (
            "qsize.toml",
            GOOD.replace("Q = [1, 0.1]", "Q = [1, 0.1, 3]"),
            vec!["`Q`", "3 entries"],
        ),
        (
            "x0len.toml",
            GOOD.replace("x0 = { p = [-1, 1], v = [0] }", "x0 = [[1.0, 2.0, 3.0]]"),
            vec!["`x0`", "3 numbers, expected 2"],
        ),
        (
            "unknown.toml",
            GOOD.replace(" c*v", " cc*v"),
            vec!["unknown name 'cc'", "did you mean"],
        ),
        (
            "qneg.toml",
            GOOD.replace("Q = [1, 0.1]", "Q = [[1, 2], [2, 1]]"),
            vec!["Q is not positive semi-definite"],
        ),
        (
            "rzero.toml",
            GOOD.replace("R = 0.5", "R = 0"),
            vec!["R is not positive definite"],
        ),
        (
            "cov.toml",
            GOOD.replace(
                "sigma = [[0.01, 0.02], 0.05]",
                "sigma = [{ cov = [[1, 2], [2, 1]] }]",
            ),
            vec!["sigma", "not positive definite"],
        ),
        (
            "dt.toml",
            GOOD.replace("dt = 0.1", "dt = -0.1"),
            vec!["`dt`", "-0.1"],
        ),
        (
            "rk.toml",
            GOOD.replace(r#"integrator = "rk4""#, r#"integrator = "euler""#),
            vec!["integrator", "rk4"],
        ),
        (
            "nocontrol.toml",
            GOOD.replace("+ u\"]", "\"]"),
            vec!["no expression uses a control"],
        ),
        (
            "twice.toml",
            GOOD.replace("c = 0.1", "v = 0.1"),
            vec!["`v` is used twice"],
        ),
        (
            "both.toml",
            GOOD.replace("dt = 0.1", "dt = 0.1\nf = [\"p\", \"v\"]"),
            vec!["either `f`", "not both"],
        ),
    ];
    for (name, text, _) in &cases {
        write(d, name, text);
    }
    write(d, "good.toml", GOOD);
    write(
        d,
        "three.toml",
        "name = \"three\"\nstates = [\"a\", \"b\", \"c\"]\ncontrols = [\"u\"]\n\
         f = [\"0.9*a + b\", \"0.9*b + c\", \"0.9*c + u\"]\nhorizon = 20\nsigma = [0.1]\nx0 = [[0, 0, 0]]\n",
    );
    let before = files(d);
    for (name, _, says) in &cases {
        for cmd in [
            vec!["bench", "--runs", "2", "--out", "out.json", "--plant", name],
            vec!["control", "--x", "0,0", "--plant", name],
        ] {
            let out = mpclab(&cmd, d);
            let err = stderr(&out);
            assert_eq!(out.status.code(), Some(2), "{cmd:?}: {err}");
            for s in says {
                assert!(err.contains(s), "{cmd:?}: {s:?} not in\n{err}");
            }
            assert!(!err.contains("panicked"), "{err}");
        }
    }
    let flags: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (
            vec!["control", "--plant", "good.toml", "--x", "1"],
            vec!["x", "1 number, expected 2"],
        ),
        (
            vec![
                "control",
                "--plant",
                "good.toml",
                "--x",
                "0,0",
                "--sigma",
                "1,2,3",
            ],
            vec!["sigma", "3 numbers"],
        ),
        (
            vec!["control", "--plant", "good.toml", "--x", "0,0", "--a", "3"],
            vec!["--a and --c", "own cost"],
        ),
        (
            vec![
                "control",
                "--plant",
                "three.toml",
                "--x",
                "0,0,0",
                "--controller",
                "spline",
            ],
            vec![
                "spline does not run on plant 'three'",
                "init, tree, saa, moments",
            ],
        ),
        (
            vec![
                "bench",
                "--plant",
                "good.toml",
                "--x0",
                "[1,2,3]",
                "--runs",
                "2",
                "--out",
                "out.json",
            ],
            vec!["x0", "expected 2"],
        ),
        (
            vec![
                "control",
                "--plant",
                "three.toml",
                "--x",
                "0,0,0",
                "--controller",
                "tree",
                "--tree-robust-horizon",
                "3",
            ],
            vec!["tree-robust-horizon", "nodes", "--tree-rule sigma"],
        ),
        (
            vec![
                "control",
                "--plant",
                "good.toml",
                "--x",
                "0,0",
                "--noise-cov",
                "1,2,2,1",
            ],
            vec!["noise covariance", "not positive definite"],
        ),
    ];
    for (cmd, says) in flags {
        let out = mpclab(&cmd, d);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{cmd:?}: {err}");
        for s in says {
            assert!(err.contains(s), "{cmd:?}: {s:?} not in\n{err}");
        }
    }
    assert_eq!(files(d), before, "no output file appeared");
}

#[test]
fn a_state_leaving_the_domain_stops_the_run_naming_state_and_step() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // ln(p + 2) is fine near the start; the control cannot keep p > -2 against a
    // large push: the state leaves f's domain within the episode.
    let text = GOOD.replace(
        r#"dxdt = ["v", "-k*p - eps*p^3 - c*v + u"]"#,
        r#"dxdt = ["v", "-20 + ln(p + 2) + 0.01*u"]"#,
    );
    write(d, "leaves.toml", &text);
    let out = mpclab(
        &[
            "bench",
            "--plant",
            "leaves.toml",
            "--controllers",
            "init",
            "--runs",
            "2",
            "--quiet",
        ],
        d,
    );
    let err = stderr(&out);
    assert_ne!(out.status.code(), Some(0), "{err}");
    assert!(
        err.contains("step") && err.contains("x = (") && err.contains("duffing"),
        "{err}"
    );
    assert!(!err.contains("panicked") && !err.contains("NaN"), "{err}");
}
