//! Agreement between the Rust controllers (`mpclab control ... --json`) and the
//! independent Python reference `tests/reference/mpc_ref.py` (numpy + scipy),
//! which was written from the thesis and the algorithm descriptions, not from
//! the Rust sources.
//!
//! The reference's outputs are stored in `tests/reference/data/control-*.json`
//! (inputs in `tests/reference/cases.json`), so these tests need no Python.
//! `.ci/run` regenerates the files with pinned numpy/scipy and fails when they
//! drift from the stored ones; after a deliberate change to the reference,
//! regenerate them with `python3 tests/reference/mpc_ref.py generate` (in an
//! environment with `tests/reference/requirements.txt`).
//!
//! Cases: the thesis x0 grid (sine: -1, -0.8, ..., 1 at sigma 0.1, 0.2, 0.3;
//! shifted-sine: -10, -8, ..., 10 at sigma 1, 3, 5), one `mpclab` call per x0.
//! Each test checks that the stored file covers exactly these states.
//!
//! Tolerances and why:
//! * init: 1e-6 on u, on every entry of U and (relative) on the value (4.6).
//!   Both sides stop Newton at ||F|| < 1e-8 with a well-conditioned Jacobian
//!   (about a*I), so U agrees to ~1e-10; finite-difference (reference) versus
//!   analytic (allowed in Rust) Jacobians converge to the same root.
//! * spline, spline-ut: 1e-6.  The reference integrates with adaptive
//!   quadrature (QUADPACK, |error| ~1e-13 measured) where Rust may use the
//!   closed form; it minimises the V-spline by a dense scan + root of V' where
//!   Rust may use the per-piece quadratic formula.  Both are ~1e-10 accurate.
//!   Where the V-spline has two local minima whose values agree to 1e-9
//!   (relative), either is accepted (a tie, reported), never a loose tolerance.
//! * spline-ut-scaled: its E_j = J + sigma^2/2 * (second difference of J) has
//!   weights of +-1667, so it is sensitive to the init sequence in closed loop
//!   (docs/ALGORITHMS.md#spline-ut-scaled).  For a single control call the
//!   cancellation costs only ~1e-11, so we compare a few representative points
//!   per (plant, sigma) with a looser 1e-5 (and the same tie rule).
//! * dp11, dp202: the same discrete choice.  Their control is
//!   u = (grid point of stage 1) - f0(x0) = U_0 + sigma * (fixed offset), so it
//!   inherits init's agreement (measured: changing the finite-difference step
//!   moves U by up to 6.5e-10) and cannot meet 1e-9 for sure; neighbouring
//!   candidates are >= 1e-3 apart, so 1e-7 still tests "same choice" exactly.
//!   dp202 detail: at stage 1 the variance is exactly sigma^2 and points 67 and
//!   134 of the 202 lie exactly on the bounds of G_1^init; the reference counts
//!   them as inside (inclusive, with a 1e-9-spacing tolerance).  An exact
//!   floating-point comparison includes or drops them by rounding; a failure
//!   at such a point means that.
//! * static: does not depend on init at all; 1e-9.
//! * opt: the reference discretises differently (piecewise-linear J_k on an
//!   8001-point grid, trapezoidal convolution, grid scan + parabola), with
//!   O(h^2) errors; measured over all six cases and x0 grids |du| <= 7e-6
//!   and relative |d value| <= 5e-9 (the N-step value J_0). Tolerances 5e-5
//!   and 1e-7; the reference's minimiser must never sit on the border of its
//!   successor range.
//! * For the three discrete DPs, when the reference reports other controls
//!   within 1e-9 (relative) of the minimum value (`near_ties`, e.g. the +-d/2
//!   successors of dp202 at x0 = 0 on the symmetric sine plant), the Rust
//!   choice may be any of them (reported as a note).

use serde_json::Value;
use std::path::PathBuf;
use std::process::Command;

const SINE_SIGMAS: [&str; 3] = ["0.1", "0.2", "0.3"];
const SHIFTED_SIGMAS: [&str; 3] = ["1", "3", "5"];
/// Relative value difference under which two local minima / two discrete
/// candidates count as a tie.
const TIE_REL: f64 = 1e-9;

fn configs() -> Vec<(&'static str, &'static str)> {
    let mut v = Vec::new();
    for s in SINE_SIGMAS {
        v.push(("sine", s));
    }
    for s in SHIFTED_SIGMAS {
        v.push(("shifted-sine", s));
    }
    v
}

/// The thesis x0 grid as decimal strings (identical text for both programs).
fn x_grid(plant: &str) -> Vec<String> {
    (-5..=5)
        .map(|i| {
            let x = if plant == "sine" {
                i as f64 / 5.0
            } else {
                2.0 * i as f64
            };
            format!("{x}")
        })
        .collect()
}

/// A few representative points (both ends and the centre).
fn x_representative(plant: &str) -> Vec<String> {
    let g = x_grid(plant);
    vec![g[0].clone(), g[5].clone(), g[10].clone()]
}

fn manifest_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The stored reference outputs of one controller:
/// `tests/reference/data/control-<controller>.json`, one case per
/// (plant, sigma) with the reference's result at every x.
fn stored_reference(controller: &str) -> Vec<Value> {
    let path = manifest_dir()
        .join("tests")
        .join("reference")
        .join("data")
        .join(format!("control-{controller}.json"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "cannot read the stored reference outputs {}: {e}\n\
             (regenerate them with `python3 tests/reference/mpc_ref.py generate`)",
            path.display()
        )
    });
    let doc: Value = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("{} is not JSON: {e}", path.display()));
    doc["cases"]
        .as_array()
        .unwrap_or_else(|| panic!("{}: no `cases` list", path.display()))
        .clone()
}

/// The reference's results for one (plant, sigma) of `stored`, checked to
/// cover exactly the states `xs` (so a stored file cannot silently shrink
/// what is compared).
fn reference_results(stored: &[Value], plant: &str, sigma: &str, xs: &[String]) -> Vec<Value> {
    let what = format!("{plant} sigma={sigma}");
    let case = stored
        .iter()
        .find(|c| c["plant"] == plant && c["sigma"] == sigma)
        .unwrap_or_else(|| panic!("the stored reference has no case {what}"));
    let stored_xs: Vec<&str> = case["x"]
        .as_array()
        .unwrap_or_else(|| panic!("{what}: no `x` list"))
        .iter()
        .map(|x| x.as_str().expect("x as text"))
        .collect();
    assert_eq!(
        stored_xs, xs,
        "{what}: the stored reference covers other states than the test"
    );
    let res = case["results"]
        .as_array()
        .unwrap_or_else(|| panic!("no results for {what}"))
        .clone();
    assert_eq!(
        res.len(),
        xs.len(),
        "the stored reference has {} results for {what}",
        res.len()
    );
    res
}

/// One `mpclab control ... --json` call.
fn rust_control(plant: &str, sigma: &str, controller: &str, x: &str) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_mpclab"))
        .args([
            "control",
            "--plant",
            plant,
            "--sigma",
            sigma,
            "--controller",
            controller,
        ])
        .arg(format!("--x={x}"))
        .arg("--json")
        .output()
        .expect("cannot run the mpclab binary");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "mpclab control --plant {plant} --sigma {sigma} --controller {controller} --x={x} --json failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // One JSON object; tolerate stray lines before it by taking the last one
    // that parses.
    serde_json::from_str(stdout.trim())
        .ok()
        .or_else(|| {
            stdout
                .lines()
                .rev()
                .find_map(|l| serde_json::from_str(l.trim()).ok())
        })
        .unwrap_or_else(|| panic!("mpclab output is not one JSON object:\n{stdout}"))
}

fn num(v: &Value, key: &str, ctx: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{ctx}: missing or non-numeric `{key}` in {v}"))
}

fn nums(v: &Value, key: &str) -> Option<Vec<f64>> {
    v[key]
        .as_array()
        .map(|a| a.iter().map(|t| t.as_f64().expect("number")).collect())
}

/// Collected comparison rows; panics at the end with the failures.
#[derive(Default)]
struct Report {
    lines: Vec<String>,
    failures: Vec<String>,
    notes: Vec<String>,
    compared: usize,
}

impl Report {
    fn row(&mut self, ok: bool, ctx: &str, what: &str, rust: f64, reference: f64) {
        self.compared += 1;
        let line = format!(
            "{:<4} {ctx:<36} {what:<10} rust={rust:>+.12e} ref={reference:>+.12e} diff={:.3e}",
            if ok { "ok" } else { "FAIL" },
            (rust - reference).abs()
        );
        if !ok {
            self.failures.push(line.clone());
        }
        self.lines.push(line);
    }
    fn fail(&mut self, msg: String) {
        self.lines.push(format!("FAIL {msg}"));
        self.failures.push(msg);
    }
    fn note(&mut self, msg: String) {
        self.lines.push(format!("note {msg}"));
        self.notes.push(msg);
    }
    fn finish(self, family: &str) {
        for l in &self.lines {
            println!("{l}");
        }
        println!(
            "{family}: {} comparisons, {} failures, {} notes",
            self.compared,
            self.failures.len(),
            self.notes.len()
        );
        if !self.failures.is_empty() {
            panic!(
                "{family}: {} of {} comparisons disagree with the Python reference:\n{}\n(ties/notes: {})",
                self.failures.len(),
                self.compared,
                self.failures.join("\n"),
                self.notes.join("; ")
            );
        }
    }
}

/// Runs one controller over all configurations; `check` compares one point.
fn compare_family(
    controller: &str,
    points: fn(&str) -> Vec<String>,
    mut check: impl FnMut(&mut Report, &str, &Value, &Value),
) {
    let mut rep = Report::default();
    let stored = stored_reference(controller);
    for (plant, sigma) in configs() {
        let xs = points(plant);
        let reference = reference_results(&stored, plant, sigma, &xs);
        let rust: Vec<Value> = xs
            .iter()
            .map(|x| rust_control(plant, sigma, controller, x))
            .collect();
        for ((x, r), p) in xs.iter().zip(&rust).zip(&reference) {
            let ctx = format!("{controller} {plant} s={sigma} x0={x}");
            let xr = num(r, "x", &ctx);
            let xp = num(p, "x", &ctx);
            if (xr - xp).abs() > 1e-12 {
                rep.fail(format!(
                    "{ctx}: the binary echoed x={xr}, the reference x={xp}"
                ));
                continue;
            }
            if let Some(c) = r["controller"].as_str() {
                if c != controller {
                    rep.fail(format!("{ctx}: the binary echoed controller {c}"));
                }
            }
            check(&mut rep, &ctx, r, p);
        }
    }
    rep.finish(controller);
}

/// Fallback counts: where the reference needed no safeguard at all (the fixed
/// 0.01 step converged everywhere), the Rust side must report none either.
/// (How the two count halvings vs global fallbacks may differ, so nonzero
/// counts are only reported.)
fn check_fallbacks(rep: &mut Report, ctx: &str, r: &Value, p: &Value) {
    let fr = r["fallbacks"].as_u64();
    let fp = p["fallbacks"].as_u64().unwrap_or(0);
    match fr {
        None => rep.fail(format!(
            "{ctx}: `fallbacks` missing or not an integer in {r}"
        )),
        Some(fr) if fp == 0 && fr != 0 => rep.fail(format!(
            "{ctx}: rust reports {fr} fallbacks, the reference needed none"
        )),
        Some(fr) if fp != 0 || fr != 0 => rep.note(format!("{ctx}: fallbacks rust={fr} ref={fp}")),
        _ => {}
    }
}

/// u of a continuous controller, accepting another local minimum of the
/// reference's V-spline when its value ties with the global one.
fn check_spline_u(rep: &mut Report, ctx: &str, r: &Value, p: &Value, tol: f64) {
    let ur = num(r, "u", ctx);
    let up = num(p, "u", ctx);
    if (ur - up).abs() < tol {
        rep.row(true, ctx, "u", ur, up);
        return;
    }
    let minima: Vec<(f64, f64)> = p["local_minima"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|m| (m[0].as_f64().unwrap(), m[1].as_f64().unwrap()))
                .collect()
        })
        .unwrap_or_default();
    if let Some(&(_, vbest)) = minima.first() {
        let tie = minima.iter().any(|&(u, v)| {
            (u - ur).abs() < tol && (v - vbest).abs() <= TIE_REL * vbest.abs().max(1.0)
        });
        if tie {
            rep.note(format!(
                "{ctx}: tie between V-spline minima, rust u={ur}, ref u={up}"
            ));
            rep.row(true, ctx, "u(tie)", ur, up);
            return;
        }
    }
    rep.row(false, ctx, "u", ur, up);
}

/// u of a discrete controller, accepting any of the reference's near ties.
fn check_discrete_u(rep: &mut Report, ctx: &str, r: &Value, p: &Value, tol: f64) {
    let ur = num(r, "u", ctx);
    let up = num(p, "u", ctx);
    if (ur - up).abs() < tol {
        rep.row(true, ctx, "u", ur, up);
        return;
    }
    let ties = nums(p, "near_ties").unwrap_or_default();
    if ties.len() > 1 && ties.iter().any(|t| (t - ur).abs() < tol) {
        rep.note(format!("{ctx}: near tie {ties:?}, rust u={ur}, ref u={up}"));
        rep.row(true, ctx, "u(tie)", ur, up);
        return;
    }
    rep.row(false, ctx, "u", ur, up);
}

/// The init sequence the spline family / adaptive DPs started from, if the
/// binary reports it.
fn check_sequence(rep: &mut Report, ctx: &str, r: &Value, p: &Value, tol: f64, required: bool) {
    match (nums(r, "u_sequence"), nums(p, "u_sequence")) {
        (Some(sr), Some(sp)) => {
            if sr.len() != sp.len() {
                rep.fail(format!(
                    "{ctx}: u_sequence length rust={} ref={}",
                    sr.len(),
                    sp.len()
                ));
                return;
            }
            for (k, (a, b)) in sr.iter().zip(&sp).enumerate() {
                rep.row((a - b).abs() < tol, ctx, &format!("U[{k}]"), *a, *b);
            }
        }
        (None, Some(_)) if required => rep.fail(format!("{ctx}: the binary gave no u_sequence")),
        _ => {}
    }
}

/// The control within `tol_u`, and the value estimate within `tol_v`
/// (relative to max(1, |value|)); the binary must report a value.
fn check_u_and_value(rep: &mut Report, ctx: &str, r: &Value, p: &Value, tol_u: f64, tol_v: f64) {
    let ur = num(r, "u", ctx);
    let up = num(p, "u", ctx);
    rep.row((ur - up).abs() < tol_u, ctx, "u", ur, up);
    let vp = num(p, "value", ctx);
    match r["value"].as_f64() {
        Some(vr) => rep.row(
            (vr - vp).abs() <= tol_v * vp.abs().max(1.0),
            ctx,
            "value",
            vr,
            vp,
        ),
        None => rep.fail(format!("{ctx}: the binary gave no value")),
    }
}

#[test]
fn init_agrees_with_reference() {
    compare_family("init", x_grid, |rep, ctx, r, p| {
        check_u_and_value(rep, ctx, r, p, 1e-6, 1e-6);
        check_sequence(rep, ctx, r, p, 1e-6, true);
        let res = num(p, "stationarity_residual", ctx);
        if res >= 1e-8 {
            rep.fail(format!(
                "{ctx}: the reference's own stationarity residual is {res:e}"
            ));
        }
        check_fallbacks(rep, ctx, r, p);
    });
}

#[test]
fn spline_agrees_with_reference() {
    compare_family("spline", x_grid, |rep, ctx, r, p| {
        check_spline_u(rep, ctx, r, p, 1e-6);
        check_sequence(rep, ctx, r, p, 1e-6, false);
        check_fallbacks(rep, ctx, r, p);
    });
}

#[test]
fn spline_ut_agrees_with_reference() {
    compare_family("spline-ut", x_grid, |rep, ctx, r, p| {
        check_spline_u(rep, ctx, r, p, 1e-6);
        check_sequence(rep, ctx, r, p, 1e-6, false);
    });
}

#[test]
fn spline_ut_scaled_agrees_loosely_at_representative_points() {
    // See the module docs: ill-conditioned in closed loop by design, so only
    // both ends and the centre of each x0 grid, with 1e-5.
    compare_family("spline-ut-scaled", x_representative, |rep, ctx, r, p| {
        check_spline_u(rep, ctx, r, p, 1e-5);
    });
}

#[test]
fn dp11_agrees_with_reference() {
    compare_family("dp11", x_grid, |rep, ctx, r, p| {
        check_discrete_u(rep, ctx, r, p, 1e-7)
    });
}

#[test]
fn dp202_agrees_with_reference() {
    compare_family("dp202", x_grid, |rep, ctx, r, p| {
        check_discrete_u(rep, ctx, r, p, 1e-7)
    });
}

#[test]
fn static_agrees_with_reference() {
    compare_family("static", x_grid, |rep, ctx, r, p| {
        check_discrete_u(rep, ctx, r, p, 1e-9)
    });
}

#[test]
fn opt_agrees_with_reference() {
    compare_family("opt", x_grid, |rep, ctx, r, p| {
        check_u_and_value(rep, ctx, r, p, 5e-5, 1e-7);
        if p["clamped"].as_bool() != Some(false) || p["clamped_in_build"].as_u64() != Some(0) {
            rep.fail(format!("{ctx}: the reference's range is too narrow: {p}"));
        }
    });
}
