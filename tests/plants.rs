//! Your own plant: plant files, `--f0`, the bad plants and their messages,
//! and the thesis' sine written as a plant file against the built-in.

use mpclab::problem::Noise;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use mpclab::controller::ControllerKind;
use mpclab::problem::{Plant, Problem};
use mpclab::sim::{closed_loop, noise, DEFAULT_STEPS};
use mpclab::Error;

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

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

const GOOD: &str = "name = \"mine\"\nf0 = \"x/2 + sin(x)\"\nsigma = [0.3]\nx0 = [-1, 0, 1]\n";

/// Every bad plant: exit 2, a message that points at the problem, and no
/// output file (the bench was asked for one).
#[test]
fn bad_plants_fail_clearly_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write(d, "good.toml", GOOD);
    write(d, "missing.toml", "name = \"m\"\nf0 = \"x\"\nx0 = [0]\n");
    write(d, "typo.toml", &GOOD.replace("sigma =", "sigmas ="));
    write(d, "wrongtype.toml", &GOOD.replace("[0.3]", "\"0.3\""));
    write(
        d,
        "badexpr.toml",
        &GOOD.replace("x/2 + sin(x)", "x/2 + sin(x"),
    );
    write(d, "notoml.toml", "name = \"m\nf0 = x\n");
    write(d, "abs.toml", &GOOD.replace("x/2 + sin(x)", "abs(x)"));
    write(d, "pole.toml", &GOOD.replace("x/2 + sin(x)", "1/(x - 0.5)"));
    write(d, "ln.toml", &GOOD.replace("x/2 + sin(x)", "ln(x)"));
    write(d, "negsigma.toml", &GOOD.replace("[0.3]", "[0.3, -1]"));
    std::fs::create_dir(d.join("adir.toml")).unwrap();
    let before = files(d);
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (vec!["--f0", "sin(3x)"], vec!["--f0", "sin(3x)", "^", "3*x"]),
        (vec!["--f0", "sinn(x)"], vec!["unknown", "sinn", "sin"]),
        (vec!["--f0", "2*x +"], vec!["2*x +", "^"]),
        (
            vec!["--plant", "cosine"],
            vec![
                "cosine",
                "sine",
                "shifted-sine",
                "bistable",
                "hump",
                ".toml",
            ],
        ),
        (
            vec!["--plant", "missing.toml"],
            vec!["missing.toml", "`sigma`"],
        ),
        (
            vec!["--plant", "typo.toml"],
            vec!["`sigmas`", "did you mean `sigma`"],
        ),
        (
            vec!["--plant", "wrongtype.toml"],
            vec!["`sigma`", "list", "string"],
        ),
        (
            vec!["--plant", "badexpr.toml"],
            vec!["`f0`", "^", "x/2 + sin(x"],
        ),
        (vec!["--plant", "notoml.toml"], vec!["notoml.toml", "TOML"]),
        (
            vec!["--plant", "nope.toml"],
            vec!["nope.toml", "no such file"],
        ),
        (
            vec!["--plant", "adir.toml"],
            vec!["adir.toml", "cannot read"],
        ),
        (vec!["--plant", "abs.toml"], vec!["abs", "differentiable"]),
        (vec!["--plant", "pole.toml"], vec!["1/(x - 0.5)", "0.5"]),
        (vec!["--plant", "ln.toml"], vec!["ln(x)"]),
        (vec!["--plant", "negsigma.toml"], vec!["`sigma`", "-1"]),
        (
            vec!["--plant", "good.toml", "--f0", "x"],
            vec!["--f0", "--plant"],
        ),
    ];
    for (plant_args, says) in cases {
        for cmd in [
            vec!["bench", "--runs", "2", "--out", "out.json"],
            vec!["control", "--x=0"],
        ] {
            let mut args = cmd.clone();
            args.extend(&plant_args);
            let out = mpclab(&args, d);
            let err = stderr(&out);
            assert_eq!(
                out.status.code(),
                Some(2),
                "{args:?}: exit {:?}\n{err}",
                out.status
            );
            for s in &says {
                assert!(err.contains(s), "{args:?}: {s:?} not in\n{err}");
            }
            assert!(!err.contains("panicked"), "{args:?}: {err}");
        }
    }
    assert_eq!(files(d), before, "no output file appeared");
}

#[test]
fn a_syntax_error_has_a_caret_under_the_position() {
    let err = Plant::inline("x + 2 * * x", None, None)
        .unwrap_err()
        .to_string();
    let lines: Vec<&str> = err.lines().collect();
    let expr_line = lines
        .iter()
        .position(|l| l.contains("x + 2 * * x"))
        .expect("the expression is shown");
    let caret = lines[expr_line + 1];
    let col = caret.find('^').expect("a caret line");
    assert_eq!(
        &lines[expr_line][col..col + 1],
        "*",
        "the caret points at the second '*':\n{err}"
    );
}

#[test]
fn a_plant_file_runs_on_every_controller_and_reports_its_f0() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write(d, "mine.toml", GOOD);
    let out = mpclab(
        &[
            "bench",
            "--plant",
            "mine.toml",
            "--runs",
            "4",
            "--steps",
            "3",
            "--controllers",
            "all",
            "--quiet",
            "--out",
            "r.json",
            "--csv",
            "r.csv",
        ],
        d,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("r.json")).unwrap()).unwrap();
    assert_eq!(report["plant"], "mine");
    assert_eq!(report["plant_f0"], "x/2 + sin(x)");
    assert_eq!(report["sigma"], 0.3, "the file's first noise level");
    assert_eq!(report["x0"], serde_json::json!([-1.0, 0.0, 1.0]));
    let ctrls = report["controllers"].as_array().unwrap();
    assert_eq!(ctrls.len(), ControllerKind::ALL.len());
    for c in ctrls {
        for v in c["mean_cost"].as_array().unwrap() {
            assert!(v.as_f64().unwrap().is_finite(), "{c}");
        }
    }
    assert!(report["opt_accuracy"]["refinement_du"].as_f64().unwrap() < 1e-4);
    let csv = std::fs::read_to_string(d.join("r.csv")).unwrap();
    assert!(csv
        .lines()
        .nth(1)
        .unwrap()
        .starts_with("mine,\"x/2 + sin(x)\",0.3,"));
}

#[test]
fn defaults_of_a_plant_file_apply_and_flags_override_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write(
        d,
        "p.toml",
        &format!("{GOOD}a = 0.5\nc = 0.25\nhorizon = 3\n"),
    );
    let json = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec!["control", "--plant", "p.toml", "--x=1", "--json"];
        args.extend(extra);
        let out = mpclab(&args, d);
        assert!(out.status.success(), "{}", stderr(&out));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let v = json(&[]);
    assert_eq!((v["a"].as_f64(), v["c"].as_f64()), (Some(0.5), Some(0.25)));
    assert_eq!(v["horizon"], 3);
    assert_eq!(v["u_sequence"].as_array().unwrap().len(), 3);
    let v = json(&["--a", "2", "--horizon", "5"]);
    assert_eq!(
        (v["a"].as_f64(), v["horizon"].as_u64()),
        (Some(2.0), Some(5))
    );
}

#[test]
fn an_f0_that_turns_non_finite_in_a_run_names_plant_controller_and_state() {
    // ln(x + 3) is fine near its initial states; a large noise sample pushes
    // the state past -3.
    let plant = Plant::inline("ln(x + 3)", Some(0.2), None).unwrap();
    let problem = Problem::thesis(plant, 0.2).unwrap();
    mpclab::controller::check_plant(&problem).expect("smooth where its states go");
    let mut w = [0.0; DEFAULT_STEPS];
    w[0] = -10.0;
    for kind in [
        ControllerKind::Init,
        ControllerKind::Spline,
        ControllerKind::Static,
    ] {
        let mut c = kind.build(&problem);
        let err = closed_loop(c.as_mut(), &[0.0], &w).expect_err("the run must stop");
        assert!(matches!(err, Error::NonFinite { .. }), "{err:?}");
        let msg = err.to_string();
        for s in ["custom", "ln(x + 3)", kind.name(), "x = "] {
            assert!(msg.contains(s), "{s:?} not in {msg}");
        }
    }
    // The same through the binary: control at a state outside the domain.
    let dir = tempfile::tempdir().unwrap();
    let out = mpclab(
        &[
            "control",
            "--f0",
            "ln(x + 3)",
            "--controller",
            "init",
            "--x=-5",
        ],
        dir.path(),
    );
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("ln(x + 3)") && err.contains("init") && err.contains("-5"),
        "{err}"
    );
    assert!(!String::from_utf8_lossy(&out.stdout).contains("NaN"));
    // opt tabulates f0 over a wider grid (the noise tails around its
    // successor range), which reaches past -3: said before any work.
    let err = mpclab::controller::check_controllers(&problem, &[ControllerKind::Opt])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("opt needs f0 finite") && err.contains("ln(x + 3)"),
        "{err}"
    );
    let out = mpclab(
        &[
            "bench",
            "--f0",
            "ln(x + 3)",
            "--runs",
            "2",
            "--controllers",
            "init,opt",
        ],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("without opt"), "{}", stderr(&out));
    let out = mpclab(
        &[
            "bench",
            "--f0",
            "ln(x + 3)",
            "--runs",
            "2",
            "--controllers",
            "init,static",
            "--quiet",
        ],
        dir.path(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
}

fn sine_file() -> Plant {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/plants/sine-as-a-file.toml"
    );
    Plant::from_file(Path::new(path)).unwrap()
}

/// The thesis' sine as a plant file: the expression compiler instead of the
/// hand-derived formulas, the same controls (1e-12) on the x0 grid at every
/// thesis noise level, every controller.
#[test]
fn the_sine_as_a_plant_file_gives_the_built_ins_controls() {
    let file = sine_file();
    assert_eq!(file.name(), "sine");
    assert_eq!(
        file.noise_id(),
        Plant::sine().noise_id(),
        "same name and f0"
    );
    assert_eq!(file.x0_values(), Plant::sine().x0_values());
    let mut worst = (0.0f64, String::new());
    for sigma in Plant::sine().sigma_sweep() {
        let a = Problem::thesis(Plant::sine(), sigma).unwrap();
        let b = Problem::thesis(file.clone(), sigma).unwrap();
        for kind in ControllerKind::ALL {
            let (mut ca, mut cb) = (kind.build(&a), kind.build(&b));
            for x in Plant::sine().x0_values() {
                let du = (ca.decide(&[x]).u[0] - cb.decide(&[x]).u[0]).abs();
                if du > worst.0 {
                    worst = (du, format!("{kind} sigma={sigma} x={x}"));
                }
            }
        }
    }
    println!("largest |du| {:.2e} at {}", worst.0, worst.1);
    assert!(worst.0 <= 1e-12, "|du| = {:e} at {}", worst.0, worst.1);
}

/// ... and the same Monte-Carlo numbers on the same noise.
#[test]
fn the_sine_as_a_plant_file_gives_the_built_ins_bench_numbers() {
    let file = sine_file();
    let mut w = [0.0; DEFAULT_STEPS];
    for kind in ControllerKind::ALL {
        let mut ca = kind.build(&Problem::thesis(Plant::sine(), 0.3).unwrap());
        let mut cb = kind.build(&Problem::thesis(file.clone(), 0.3).unwrap());
        for (i, x0) in Plant::sine().x0_values().into_iter().enumerate() {
            for run in 0..3 {
                noise::fill(
                    5,
                    &Plant::sine(),
                    &Noise::scalar(0.3).unwrap(),
                    i,
                    run,
                    &mut w,
                );
                let mut w2 = [0.0; DEFAULT_STEPS];
                noise::fill(5, &file, &Noise::scalar(0.3).unwrap(), i, run, &mut w2);
                assert_eq!(w, w2, "the same noise");
                let a = closed_loop(ca.as_mut(), &[x0], &w).unwrap().cost;
                let b = closed_loop(cb.as_mut(), &[x0], &w).unwrap().cost;
                assert!(
                    (a - b).abs() <= 1e-10 * a.abs().max(1.0),
                    "{kind} x0={x0} run {run}: {a} vs {b}"
                );
            }
        }
    }
}
