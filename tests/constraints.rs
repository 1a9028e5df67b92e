//! Known answers with state constraints: moments' tightening on a linear
//! Gaussian plant, where it is exact (the analytic back-off, and a
//! closed-loop violation frequency of exactly epsilon); tree's and saa's
//! chance constraints met at every scenario and every sample; the exact L1
//! penalty's two regimes (the minimiser on the constraint, and beyond it);
//! and an infeasible chance constraint, which falls back to the soft form.

use std::path::PathBuf;

use mpclab::controller::modern::standard_samples;
use mpclab::controller::nd::constrained::Tightening;
use mpclab::controller::{ControllerKind, ControllerOptions};
use mpclab::math::gauss::normal_quantile;
use mpclab::problem::{Plant, Problem};

fn plant_file(name: &str, text: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, text).unwrap();
    (dir, path)
}

/// `x+ = 0.9 x + u + w`, sigma 0.1, pulled towards 1 and held below 0.5.
fn linear(horizon: usize, constraint: &str) -> Problem {
    let text = format!(
        "name = \"linear\"\nstates = [\"x\"]\ncontrols = [\"u\"]\nf = [\"0.9*x + u\"]\n\
         Q = [1]\nR = [0.1]\nx_ref = [1.0]\nhorizon = {horizon}\nsteps = 10\nsigma = [0.1]\n\
         x0 = [[-1.0], [0.0], [0.3]]\n[constraints]\n{constraint}\n"
    );
    let (_dir, path) = plant_file("linear.toml", &text);
    Problem::of_plant(Plant::from_file(&path).unwrap()).unwrap()
}

fn options(t: Tightening) -> ControllerOptions {
    ControllerOptions {
        moments_tightening: t,
        ..ControllerOptions::default()
    }
}

#[test]
fn moments_tightening_gives_the_analytic_back_off_on_a_linear_gaussian_plant() {
    // The mean and variance of a linear plant are exact: mu_1 = 0.9 x + u_0,
    // Sigma_1 = sigma^2. The target lies beyond the constraint, so the first
    // stage's tightened constraint mu_1 + kappa sigma <= 0.5 is active and
    // u_0 = 0.5 - kappa sigma - 0.9 x, at every horizon.
    for horizon in [1, 3] {
        let problem = linear(horizon, "top = \"x - 0.5\"");
        for (t, kappa) in [
            (Tightening::Gaussian, normal_quantile(0.95)),
            (Tightening::Chebyshev, (0.95f64 / 0.05).sqrt()),
        ] {
            let mut c = ControllerKind::Moments.build_with(&problem, &options(t));
            for x in [-1.0, 0.0, 0.3, 0.45] {
                let u = c.decide(&[x]).u[0];
                let want = 0.5 - kappa * 0.1 - 0.9 * x;
                assert!(
                    (u - want).abs() < 1e-6,
                    "N = {horizon} {t:?} x = {x}: u {u} vs {want}"
                );
            }
            assert_eq!(c.fallbacks().infeasible, 0);
            assert_eq!(c.fallbacks().dp_to_init, 0);
        }
    }
}

#[test]
fn moments_meets_its_risk_exactly_on_a_linear_gaussian_plant() {
    // In closed loop every successor is 0.5 - kappa sigma + w: violated with
    // probability exactly 1 - Phi(kappa) = epsilon.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("linear.toml");
    std::fs::write(
        &path,
        "name = \"linear\"\nstates = [\"x\"]\ncontrols = [\"u\"]\nf = [\"0.9*x + u\"]\n\
         Q = [1]\nR = [0.1]\nx_ref = [1.0]\nhorizon = 2\nsteps = 10\nsigma = [0.1]\n\
         x0 = [[0.0]]\n[constraints]\ntop = { h = \"x - 0.5\", epsilon = 0.1 }\n",
    )
    .unwrap();
    let out = dir.path().join("r.json");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_mpclab"))
        .args([
            "bench",
            "--plant",
            path.to_str().unwrap(),
            "--runs",
            "800",
            "--controllers",
            "init,moments",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let controllers = v["controllers"].as_array().unwrap();
    let moments = controllers.iter().find(|c| c["name"] == "moments").unwrap();
    let viol = &moments["violations"][0];
    assert_eq!(viol["steps"][0], 8000);
    let (lo, hi) = (
        viol["ci95"][0][0].as_f64().unwrap(),
        viol["ci95"][0][1].as_f64().unwrap(),
    );
    assert!(lo < 0.1 && 0.1 < hi, "{viol}");
    assert_eq!(moments["infeasible"], 0);
    // init, which does not take chance constraints, aims at the target.
    let init = controllers.iter().find(|c| c["name"] == "init").unwrap();
    assert!(init["violations"][0]["frequency"][0].as_f64().unwrap() > 0.5);
}

#[test]
fn tree_meets_a_chance_constraint_at_every_scenario() {
    // One branching stage of the three-point rule, w in {-sqrt 3, 0, sqrt 3}
    // sigma: the highest branch lies on the constraint.
    for horizon in [1, 2] {
        let problem = linear(horizon, "top = \"x - 0.5\"");
        let mut c = ControllerKind::Tree.build(&problem);
        for x in [-1.0, 0.0, 0.3] {
            let u = c.decide(&[x]).u[0];
            let want = 0.5 - 3f64.sqrt() * 0.1 - 0.9 * x;
            assert!(
                (u - want).abs() < 1e-6,
                "N = {horizon} x = {x}: {u} vs {want}"
            );
        }
    }
}

#[test]
fn saa_meets_a_chance_constraint_on_every_sample() {
    // N = 1: the sample with the largest noise lies on the constraint.
    let problem = linear(1, "top = \"x - 0.5\"");
    let z = standard_samples(ControllerOptions::default().saa_samples, 1);
    let top = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut c = ControllerKind::Saa.build(&problem);
    for x in [-1.0, 0.0, 0.3] {
        let u = c.decide(&[x]).u[0];
        let want = 0.5 - 0.1 * top - 0.9 * x;
        assert!((u - want).abs() < 1e-6, "x = {x}: {u} vs {want}");
    }
}

#[test]
fn the_l1_penalty_is_exact() {
    // init, N = 1: minimise 1/2 (y - 1)^2 + 1/2 0.1 (y - 0.9 x)^2 + w max(0,
    // y - 0.5) over y = 0.9 x + u. The slope at y = 0.5 from below is
    // g = (0.5 - 1) + 0.1 (0.5 - 0.9 x) < 0; where g + w >= 0 the minimiser
    // is y = 0.5 exactly, else it solves g(y) = -w beyond the constraint.
    for (w, x) in [(100.0, 0.0), (100.0, -1.0), (0.2, 0.0), (0.2, 0.3)] {
        let problem = linear(1, &format!("top = {{ h = \"x - 0.5\", penalty = {w} }}"));
        let g = (0.5 - 1.0) + 0.1 * (0.5 - 0.9 * x);
        let y = if g + w >= 0.0 {
            0.5
        } else {
            (1.0 + 0.1 * 0.9 * x - w) / 1.1
        };
        let u = ControllerKind::Init.build(&problem).decide(&[x]).u[0];
        assert!(
            (u - (y - 0.9 * x)).abs() < 1e-7,
            "w = {w} x = {x}: {u} vs {}",
            y - 0.9 * x
        );
    }
}

#[test]
fn a_large_penalty_gives_the_hard_solution() {
    // The exact penalty's threshold: once the weight exceeds the
    // multipliers, the soft form's minimiser is the constrained one.
    let hard = linear(2, "top = \"x - 0.5\"");
    let soft = linear(2, "top = { h = \"x - 0.5\", penalty = 1000 }");
    for kind in [
        ControllerKind::Tree,
        ControllerKind::Saa,
        ControllerKind::Moments,
    ] {
        let (mut h, mut s) = (kind.build(&hard), kind.build(&soft));
        for x in [-1.0, 0.0, 0.3] {
            let (uh, us) = (h.decide(&[x]).u[0], s.decide(&[x]).u[0]);
            assert!(
                (uh - us).abs() < 1e-6,
                "{kind} x = {x}: hard {uh} soft {us}"
            );
        }
    }
}

#[test]
fn an_infeasible_chance_constraint_falls_back_to_the_soft_form_and_is_counted() {
    // |u| <= 0.1 cannot bring x = 2 below 0.5: the hard form has no
    // solution; the soft form's control is the bound that gets closest.
    let text = "name = \"stuck\"\nstates = [\"x\"]\ncontrols = [\"u\"]\nf = [\"0.9*x + u\"]\n\
                Q = [1]\nR = [0.1]\nx_ref = [1.0]\nhorizon = 2\nsigma = [0.1]\nx0 = [[2.0]]\n\
                [bounds]\nu = [-0.1, 0.1]\n[constraints]\ntop = \"x - 0.5\"\n";
    let (_dir, path) = plant_file("stuck.toml", text);
    let problem = Problem::of_plant(Plant::from_file(&path).unwrap()).unwrap();
    for kind in [
        ControllerKind::Tree,
        ControllerKind::Saa,
        ControllerKind::Moments,
    ] {
        let mut c = kind.build(&problem);
        let d = c.decide(&[2.0]);
        assert!(
            d.u[0].is_finite() && d.value.is_some_and(f64::is_finite),
            "{kind}"
        );
        assert!((d.u[0] + 0.1).abs() < 1e-9, "{kind}: {}", d.u[0]);
        assert_eq!(c.fallbacks().infeasible, 1, "{kind}");
    }
}

#[test]
fn the_grid_methods_and_opt_minimise_the_expected_l1_penalty() {
    // The thesis' form, N = 1: x+ = 1.5 x + u + w, cost 1/2 (x^2 + 2 u^2) +
    // 1/2 x1^2 + 2 max(0, x1 - 0.3). With y = 1.5 x + u and w ~ N(0, s^2),
    // E[max(0, y + w - 0.3)]' = Phi((y - 0.3) / s): the minimiser solves
    // 2 (y - 1.5 x) + y + 2 Phi((y - 0.3) / s) = 0.
    let s = 0.2;
    let text = "name = \"kinked\"\nf0 = \"1.5*x\"\nsigma = [0.2]\nx0 = [-0.5, 1]\nhorizon = 1\n\
                [constraints]\ntop = { h = \"x - 0.3\", penalty = 2 }\n";
    let (_dir, path) = plant_file("kinked.toml", text);
    let problem = Problem::of_plant(Plant::from_file(&path).unwrap()).unwrap();
    assert!(problem.is_thesis_form() && problem.horizon == 1);
    let exact = |x: f64| {
        let g =
            |y: f64| 2.0 * (y - 1.5 * x) + y + 2.0 * mpclab::math::gauss::normal_cdf((y - 0.3) / s);
        let (mut lo, mut hi) = (-10.0, 10.0);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if g(mid) > 0.0 {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        0.5 * (lo + hi) - 1.5 * x
    };
    let states = [-0.5, 0.0, 0.2, 0.35, 0.5, 0.8, 1.0];
    // How close each comes: opt and the exact-expectation spline to their
    // grids' interpolation of a value with a kink (measured 3.4e-5 and
    // 8.5e-3), dp11 to its seven candidate successors, dp202 and static to
    // their grid resolution; the unscented variants take the expectation of
    // the kinked value with three points (measured 0.091 and 0.22, against
    // 0.53 for the control without the penalty).
    let tolerance = |kind: ControllerKind| match kind {
        ControllerKind::Opt => 1e-4,
        ControllerKind::Spline => 2e-2,
        ControllerKind::SplineUt => 0.12,
        ControllerKind::SplineUtScaled => 0.3,
        ControllerKind::Dp11 => 0.75 * s,
        ControllerKind::Dp202 => 0.01,
        ControllerKind::Static => 0.05,
        _ => unreachable!(),
    };
    for kind in [
        ControllerKind::Spline,
        ControllerKind::SplineUt,
        ControllerKind::SplineUtScaled,
        ControllerKind::Dp11,
        ControllerKind::Dp202,
        ControllerKind::Static,
        ControllerKind::Opt,
    ] {
        let mut c = kind.build(&problem);
        let mut worst = 0.0_f64;
        for &x in &states {
            let u = c.decide(&[x]).u[0];
            worst = worst.max((u - exact(x)).abs());
        }
        eprintln!("{kind}: largest |u - u*| {worst:.2e}");
        assert!(worst <= tolerance(kind), "{kind}: {worst}");
    }
    // Without the penalty the minimiser is -0.5 x: the penalty moves it.
    assert!((exact(1.0) + 0.5).abs() > 0.5);
}

#[test]
fn saa_with_the_cvar_option_meets_the_samples_cvar() {
    // N = 1, y = 0.9 x + u: the samples' h_s = y + 0.1 z_s - 0.5. The
    // smooth CVaR bounds the empirical CVaR_eps from above, so at saa's
    // control the empirical one is <= 0, and close to 0: the constraint is
    // active (the target lies beyond it). With 256 samples the CVaR is well
    // below the largest sample, so the scenario form, which holds every
    // sample, is the more cautious one.
    let problem = linear(1, "top = \"x - 0.5\"");
    for samples in [32, 256] {
        let options = ControllerOptions {
            saa_chance: mpclab::controller::nd::constrained::SaaChance::Cvar,
            saa_samples: samples,
            ..ControllerOptions::default()
        };
        let mut z = standard_samples(samples, 1);
        z.sort_by(f64::total_cmp);
        let eps = 0.05;
        let cvar = |y: f64| {
            let h: Vec<f64> = z.iter().map(|zs| y + 0.1 * zs - 0.5).collect();
            let t = h[((1.0 - eps) * samples as f64).ceil() as usize - 1];
            t + h.iter().map(|v| (v - t).max(0.0)).sum::<f64>() / (samples as f64 * eps)
        };
        let mut c = ControllerKind::Saa.build_with(&problem, &options);
        let scenario_options = ControllerOptions {
            saa_samples: samples,
            ..ControllerOptions::default()
        };
        let mut scenario = ControllerKind::Saa.build_with(&problem, &scenario_options);
        for x in [-1.0, 0.0, 0.3] {
            let u = c.decide(&[x]).u[0];
            let v = cvar(0.9 * x + u);
            eprintln!("K {samples} x {x}: u {u} empirical CVaR {v}");
            assert!(
                (-0.02..=1e-7).contains(&v),
                "K {samples} x = {x}: CVaR {v} at u {u}"
            );
            let us = scenario.decide(&[x]).u[0];
            if samples == 256 {
                assert!(us < u - 0.01, "x = {x}: scenario {us} cvar {u}");
            }
        }
        assert_eq!(c.fallbacks().infeasible, 0);
        assert_eq!(c.fallbacks().dp_to_init, 0);
    }
}

#[test]
fn unknown_constraint_forms_are_refused() {
    for (flag, value, want) in [
        ("--saa-chance", "cvr", "expected scenario or cvar"),
        (
            "--moments-tightening",
            "markov",
            "expected gaussian or chebyshev",
        ),
    ] {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_mpclab"))
            .args([
                "control",
                "--plant",
                "reactor",
                "--controller",
                "saa",
                "--x=0.5,0.1",
                flag,
                value,
            ])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flag}: {err}");
        assert!(err.contains(want) && err.contains(value), "{flag}: {err}");
        assert!(o.stdout.is_empty());
    }
}
