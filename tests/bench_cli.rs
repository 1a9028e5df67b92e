//! `mpclab bench` and `mpclab control` as a user runs them: the report's
//! format, determinism across threads and controller subsets, and clear
//! errors (exit status 2, no partial output) on bad input.

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

fn mpclab(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mpclab"))
        .args(args)
        .output()
        .expect("run mpclab")
}

fn bench_json(dir: &Path, name: &str, extra: &[&str]) -> Value {
    let out = dir.join(name);
    let out_s = out.to_str().unwrap();
    let mut args = vec![
        "bench",
        "--plant",
        "sine",
        "--sigma",
        "0.3",
        "--x0=-1,0,0.6",
        "--runs",
        "24",
        "--quiet",
        "--out",
        out_s,
    ];
    args.extend_from_slice(extra);
    let o = mpclab(&args);
    assert!(
        o.status.success(),
        "bench failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap()
}

/// The report without the machine-dependent timing fields.
fn without_timing(mut v: Value) -> Value {
    fn strip(v: &mut Value) {
        match v {
            Value::Object(m) => {
                for k in mpclab::report::TIMING_KEYS {
                    m.remove(k);
                }
                m.values_mut().for_each(strip);
            }
            Value::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut v);
    v
}

#[test]
fn report_has_the_spec_format() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("r.csv");
    let v = bench_json(
        dir.path(),
        "r.json",
        &[
            "--controllers",
            "init,spline,static",
            "--csv",
            csv.to_str().unwrap(),
        ],
    );
    for key in [
        "plant",
        "sigma",
        "a",
        "c",
        "horizon",
        "steps",
        "runs",
        "seed",
        "x0",
        "controllers",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    assert_eq!(v["plant"], "sine");
    assert_eq!(v["sigma"], 0.3);
    assert_eq!(v["runs"], 24);
    assert_eq!(v["x0"].as_array().unwrap().len(), 3);
    let ctrls = v["controllers"].as_array().unwrap();
    assert_eq!(ctrls.len(), 3);
    for c in ctrls {
        for key in [
            "name",
            "mean_cost",
            "stderr",
            "u0",
            "step_time_s",
            "relative_time",
            "fallbacks",
        ] {
            assert!(c.get(key).is_some(), "missing {key} in {c}");
        }
        for key in ["mean_cost", "stderr", "u0"] {
            let a = c[key].as_array().unwrap();
            assert_eq!(a.len(), 3);
            assert!(
                a.iter().all(|x| x.as_f64().is_some_and(f64::is_finite)),
                "{key}: {a:?}"
            );
        }
        let t = &c["step_time_s"];
        assert!(
            t["median"].as_f64().unwrap() > 0.0
                && t["p90"].as_f64().unwrap() >= t["median"].as_f64().unwrap()
        );
    }
    assert_eq!(ctrls[0]["name"], "init");
    assert_eq!(ctrls[0]["relative_time"], 1.0);
    // u0 is the control from x0 itself.
    let init_u0 = ctrls[0]["u0"][1].as_f64().unwrap();
    assert!(init_u0.abs() < 1e-12, "init at x0 = 0: {init_u0}");
    let rows = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(rows.lines().count(), 1 + 3 * 3, "{rows}");
    assert!(rows.starts_with("plant,plant_f0,sigma,controller,x0,"));
    assert!(
        rows.lines()
            .nth(1)
            .unwrap()
            .starts_with("sine,\"sin(3*pi/4*x)\",0.3,init,"),
        "{rows}"
    );
}

#[test]
fn same_seed_same_numbers_for_any_threads_and_subset() {
    let dir = tempfile::tempdir().unwrap();
    let one = without_timing(bench_json(
        dir.path(),
        "t1.json",
        &["--controllers", "init,spline,dp11,static", "--threads", "1"],
    ));
    let two = without_timing(bench_json(
        dir.path(),
        "t2.json",
        &["--controllers", "init,spline,dp11,static", "--threads", "2"],
    ));
    assert_eq!(one, two, "1 and 2 threads differ");
    let three = without_timing(bench_json(
        dir.path(),
        "t3.json",
        &["--controllers", "init,spline,dp11,static", "--threads", "3"],
    ));
    assert_eq!(one, three, "1 and 3 threads differ");
    // A subset in another order: each controller's numbers are the same.
    let sub = without_timing(bench_json(
        dir.path(),
        "s.json",
        &["--controllers", "static,spline", "--threads", "2"],
    ));
    let find = |v: &Value, name: &str| {
        v["controllers"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == name)
            .cloned()
            .unwrap()
    };
    for name in ["spline", "static"] {
        let mut a = find(&one, name);
        let mut b = find(&sub, name);
        // gap fields depend on opt being selected; neither run has it.
        a.as_object_mut().unwrap().remove("gap_to_opt_pct");
        b.as_object_mut().unwrap().remove("gap_to_opt_pct");
        assert_eq!(a, b, "{name} differs between the full set and the subset");
    }
    // A different seed gives different numbers.
    let other = without_timing(bench_json(
        dir.path(),
        "o.json",
        &["--controllers", "init,spline,dp11,static", "--seed", "2"],
    ));
    assert_ne!(one["controllers"], other["controllers"]);
}

fn assert_usage_error(args: &[&str], needle: &str) {
    let o = mpclab(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{args:?}: status {:?}, stderr {err}",
        o.status
    );
    assert!(
        err.to_lowercase().contains(&needle.to_lowercase()),
        "{args:?}: stderr lacks '{needle}': {err}"
    );
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
}

#[test]
fn bad_bench_arguments_exit_2_without_output() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.json");
    let o = out.to_str().unwrap();
    let base = |extra: &[&'static str]| -> Vec<String> {
        let mut v: Vec<String> = ["bench", "--runs", "4", "--quiet", "--out", o]
            .iter()
            .map(|s| s.to_string())
            .collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let cases: Vec<(Vec<String>, &str)> = vec![
        (base(&["--sigma", "0"]), "sigma"),
        (base(&["--sigma=-1"]), "sigma"),
        (base(&["--sigma", "NaN"]), "sigma"),
        (base(&["--sigma", "inf"]), "sigma"),
        (base(&["--plant", "cosine"]), "unknown plant 'cosine'"),
        (
            base(&["--controllers", "init,mpc"]),
            "unknown controller 'mpc'",
        ),
        (base(&["--controllers", "init,init"]), "twice"),
        (base(&["--x0", ""]), "empty"),
        (base(&["--x0=1,,2"]), "not a number"),
        (base(&["--x0=1,nan"]), "finite"),
        (base(&["--runs", "1"]), "runs"),
        (base(&["--threads", "0"]), "threads"),
        (base(&["--horizon", "0"]), "horizon"),
        (base(&["--horizon", "13"]), "horizon"),
        (base(&["--a", "0"]), "a"),
        (
            base(&["--u-min", "1", "--u-max", "0"]),
            "lower bound 1 is above",
        ),
        (base(&["--u-min", "nan"]), "u-min"),
        (base(&["--u-max", "1,2"]), "1 control"),
        (
            base(&["--plant", "reactor", "--u-min", "200"]),
            "lower bound 200 is above upper bound 100",
        ),
    ];
    for (args, needle) in &cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        assert_usage_error(&args, needle);
        assert!(!out.exists(), "{args:?} left {o} behind");
    }
    // Unwritable outputs fail before any work.
    let missing = dir.path().join("no/such/dir/out.json");
    let m = missing.to_str().unwrap();
    assert_usage_error(
        &["bench", "--runs", "4", "--quiet", "--out", m],
        "cannot write",
    );
    assert_usage_error(
        &["bench", "--runs", "4", "--quiet", "--csv", m],
        "cannot write",
    );
    let d = dir.path().to_str().unwrap();
    assert_usage_error(
        &["bench", "--runs", "4", "--quiet", "--out", d],
        "is a directory",
    );
    assert!(
        std::fs::read_dir(dir.path()).unwrap().next().is_none(),
        "stray files in the output directory"
    );
}

#[test]
fn bad_control_arguments_exit_2() {
    assert_usage_error(&["control", "--x", "nan"], "x");
    assert_usage_error(
        &["control", "--x=1", "--controller", "lqr"],
        "unknown controller 'lqr'",
    );
    assert_usage_error(
        &["control", "--x=1", "--plant", "trebuchet"],
        "unknown plant",
    );
    assert_usage_error(&["control", "--x=1", "--sigma", "0"], "sigma");
    assert_usage_error(&["control"], "--x");
    let o = mpclab(&["control", "--x=-1", "--json"]);
    assert!(o.status.success());
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["controller"], "init");
    assert!(
        (v["u"].as_f64().unwrap() - 0.5868613307849455).abs() < 1e-9,
        "{v}"
    );
}

#[test]
fn reproduce_rejects_an_unusable_output_directory() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    let o = mpclab(&[
        "reproduce",
        "--out",
        file.to_str().unwrap(),
        "--runs",
        "2",
        "--quiet",
    ]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "x");
}

/// A plant file with `body` after a valid scalar head.
fn plant_with(dir: &Path, name: &str, body: &str) -> String {
    let path = dir.join(name);
    let text = format!("name = \"b\"\nf0 = \"sin(x)\"\nsigma = [0.2]\nx0 = [-1, 1]\n{body}");
    std::fs::write(&path, text).unwrap();
    path.to_str().unwrap().to_string()
}

#[test]
fn bad_bounds_in_a_plant_file_exit_2_naming_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.json");
    let o = out.to_str().unwrap().to_string();
    let cases = [
        (
            "[bounds]\nu = [[1.0, -1.0]]\n",
            "lower bound 1 is above upper bound -1",
        ),
        ("[bounds]\nv = [-1.0, 1.0]\n", "`v` is not a control"),
        (
            "[bounds]\nu = [[-1.0, 1.0], [0.0, 1.0]]\n",
            "2 pairs for 1 control",
        ),
        ("[bounds]\nu = [-1.0]\n", "pair [lo, hi]"),
        ("[bounds]\nu = [\"a\", 1.0]\n", "pair [lo, hi]"),
        ("[bounds]\nu = [nan, 1.0]\n", "NaN"),
        ("bounds = 3\n", "must be a table"),
    ];
    for (i, (body, needle)) in cases.iter().enumerate() {
        let file = plant_with(dir.path(), &format!("p{i}.toml"), body);
        assert_usage_error(
            &[
                "bench", "--plant", &file, "--runs", "4", "--quiet", "--out", &o,
            ],
            needle,
        );
        assert!(!out.exists(), "{body}: left output behind");
    }
    let good = plant_with(dir.path(), "good.toml", "[bounds]\nu = [-inf, 0.5]\n");
    let r = mpclab(&["control", "--plant", &good, "--x=-1", "--json"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: Value = serde_json::from_slice(&r.stdout).unwrap();
    assert_eq!(v["bounds"], serde_json::json!([[null, 0.5]]));
    assert!(v["u"].as_f64().unwrap() <= 0.5);
}

#[test]
fn a_bounded_bench_reports_the_share_of_steps_on_a_bound() {
    let dir = tempfile::tempdir().unwrap();
    let v = bench_json(
        dir.path(),
        "b.json",
        &[
            "--u-min=-0.3",
            "--u-max",
            "0.3",
            "--controllers",
            "init,dp11,opt",
        ],
    );
    assert_eq!(v["bounds"], serde_json::json!([[-0.3, 0.3]]));
    for c in v["controllers"].as_array().unwrap() {
        let share = c["bound_active_share"].as_array().unwrap();
        assert_eq!(share.len(), 3);
        assert!(share
            .iter()
            .all(|s| (0.0..=1.0).contains(&s.as_f64().unwrap())));
        // From x0 = -1 at sigma 0.3 the bound is active in the transient
        // (dp11 picks among its seven candidates, here one inside).
        if c["name"] != "dp11" {
            assert!(share[0].as_f64().unwrap() > 0.0, "{c}");
        }
    }
    let free = bench_json(dir.path(), "f.json", &["--controllers", "init"]);
    assert!(free.get("bounds").is_none());
    assert!(free["controllers"][0].get("bound_active_share").is_none());
}

#[test]
fn bad_constraints_exit_2_naming_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.json");
    let o = out.to_str().unwrap().to_string();
    let cases = [
        ("[constraints]\nc = \"y - 1\"\n", "unknown"),
        ("[constraints]\nc = \"u - 1\"\n", "expression in the states"),
        (
            "[constraints]\nc = { h = \"x - 1\", epsilon = 0 }\n",
            "0 < epsilon < 1",
        ),
        (
            "[constraints]\nc = { h = \"x - 1\", epsilon = 1.5 }\n",
            "0 < epsilon < 1",
        ),
        (
            "[constraints]\nc = { h = \"x - 1\", penalty = -1 }\n",
            "penalty weight",
        ),
        (
            "[constraints]\nc = { h = \"x - 1\", weight = 3 }\n",
            "unknown key `weight`",
        ),
        ("[constraints]\nc = { epsilon = 0.1 }\n", "needs `h"),
        ("[constraints]\nc = 3\n", "expression in quotes"),
        ("[constraints]\nepsilon = 2\nc = \"x\"\n", "0 < epsilon < 1"),
        ("constraints = \"x\"\n", "must be a table"),
    ];
    for (i, (body, needle)) in cases.iter().enumerate() {
        let file = plant_with(dir.path(), &format!("c{i}.toml"), body);
        assert_usage_error(
            &[
                "bench", "--plant", &file, "--runs", "4", "--quiet", "--out", &o,
            ],
            needle,
        );
        assert!(!out.exists(), "{body}: left output behind");
    }
    let good = plant_with(dir.path(), "good.toml", "[constraints]\nc = \"x - 1\"\n");
    for (flag, value, needle) in [
        ("--epsilon", "0", "0 < epsilon < 1"),
        ("--epsilon", "1", "0 < epsilon < 1"),
        ("--penalty", "-2", "penalty weight"),
        ("--penalty", "nan", "penalty weight"),
    ] {
        assert_usage_error(
            &[
                "bench", "--plant", &good, flag, value, "--runs", "4", "--quiet", "--out", &o,
            ],
            needle,
        );
    }
    assert_usage_error(
        &[
            "bench",
            "--epsilon",
            "0.1",
            "--runs",
            "4",
            "--quiet",
            "--out",
            &o,
        ],
        "no state constraints",
    );
    assert!(!out.exists());
}

#[test]
fn violation_frequency_of_a_known_constraint_lies_in_its_interval() {
    // x+ = 0 x + u + w: the optimal control is 0, so x_{k+1} = w ~ N(0, 0.2^2)
    // and P[x > 0.2] = 1 - Phi(1) = 0.158655.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("white.toml");
    std::fs::write(
        &path,
        "name = \"white\"\nf0 = \"0*x\"\nsigma = [0.2]\nx0 = [0]\n\
         [constraints]\nabove = \"x - 0.2\"\n",
    )
    .unwrap();
    let out = dir.path().join("r.json");
    let o = mpclab(&[
        "bench",
        "--plant",
        path.to_str().unwrap(),
        "--runs",
        "600",
        "--controllers",
        "init,opt",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(v["constraints"][0]["name"], "above");
    assert_eq!(v["constraints"][0]["epsilon"], 0.05);
    for c in v["controllers"].as_array().unwrap() {
        let viol = &c["violations"][0];
        assert_eq!(viol["constraint"], "above");
        assert_eq!(viol["steps"][0], 6000);
        let f = viol["frequency"][0].as_f64().unwrap();
        let (lo, hi) = (
            viol["ci95"][0][0].as_f64().unwrap(),
            viol["ci95"][0][1].as_f64().unwrap(),
        );
        assert!(lo < f && f < hi, "{viol}");
        assert!(lo < 0.158655 && 0.158655 < hi, "{}: {viol}", c["name"]);
    }
}

#[test]
fn every_controller_stays_in_the_bounds_over_a_bounded_monte_carlo_run() {
    // The closed loop refuses a control outside the bounds (an error, exit
    // 1): a run that completes had every control of every state it visited
    // inside them.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("all.json");
    let o = mpclab(&[
        "bench",
        "--plant",
        "sine-bounded",
        "--x0=-1,-0.6,0,0.6,1",
        "--runs",
        "100",
        "--controllers",
        "all",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(v["controllers"].as_array().unwrap().len(), 11);
    assert_eq!(v["bounds"], serde_json::json!([[-0.5, 0.5]]));
}

#[test]
fn reproduce_writes_the_section_in_two_dimensions() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rep");
    let o = mpclab(&[
        "reproduce",
        "--out",
        out.to_str().unwrap(),
        "--runs",
        "2",
        "--dp202-runs",
        "2",
        "--modern-runs",
        "2",
        "--two-d-runs",
        "2",
        "--two-d-plants",
        "sine-pair",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    let section = md
        .split("## The thesis' methods in two dimensions")
        .nth(1)
        .expect("the section");
    for k in ["spline", "spline-ut", "dp11", "dp202", "static"] {
        let row = section
            .lines()
            .find(|l| l.starts_with(&format!("| {k} |")))
            .unwrap_or_else(|| panic!("no row for {k}"));
        // One cell per noise level of sine-pair, each a gap and a time.
        assert_eq!(row.matches('×').count(), 3, "{row}");
    }
    assert!(out.join("sine-pair-(0.2, 0.2).json").exists());
    #[cfg(feature = "plots")]
    assert!(out.join("figures").join("frontier-2d.svg").exists());
    let bad = mpclab(&[
        "reproduce",
        "--out",
        out.to_str().unwrap(),
        "--two-d-plants",
        "sine",
        "--quiet",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("two-d-plants"));
}
