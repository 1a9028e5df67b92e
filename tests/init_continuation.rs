//! The adaptive continuation of `init` returns the fixed-step scheme's root.
//!
//! The states compared are those `init`'s closed loop visits in a default
//! `reproduce` run: every thesis case, every x0 of its grid, the noise of
//! seed 1 for the first [`RUNS`] runs of each x0 (the Monte-Carlo's common
//! random numbers), the T = 10 steps of each run, the repeated first state
//! counted once per x0; the loop applies the fixed scheme's control. At each
//! state both schemes solve. Where the fixed scheme needs no safeguard
//! (neither halved steps nor the global fallback) its root — its result
//! polished by Newton at gamma = 1 (its own result is within its tolerance
//! 1e-8 on the residual of that root) — and the adaptive result must agree to
//! 1e-9 in every control of U (or, where the adaptive scheme handed over to
//! the fixed one, equal its result); everywhere the two must decide alike on
//! the global fallback.
//!
//! Beyond the grids the fixed scheme's full Newton steps from the previous
//! solution can jump to another branch of stationary points (often a
//! saddle); the second test maps where and asserts what the adaptive scheme
//! returns there.

use mpclab::controller::{Continuation, Init};
use mpclab::problem::Noise;
use mpclab::problem::{Plant, Problem};
use mpclab::sim::{noise, DEFAULT_STEPS};

/// Runs per x0: 6 cases x 11 x0 x (1 + 9 RUNS) states >= 10^5.
const RUNS: u64 = 170;
/// The tolerance of the comparison on every control of U.
const TOL: f64 = 1e-9;

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .fold(0.0_f64, |m, (x, y)| m.max((x - y).abs()))
}

#[derive(Default, Debug)]
struct Tally {
    states: usize,
    compared: usize,
    both_fell_back: usize,
    /// Largest difference to the fixed scheme's root, and to its raw result.
    max_diff: f64,
    max_diff_raw: f64,
    worst_state: f64,
    mismatched_decisions: Vec<f64>,
    /// States where the fixed step needed halvings.
    halved: usize,
    /// Where the schemes ended at different roots or decisions: the state,
    /// whether the fixed scheme's result is a strict local minimum, whether
    /// it needed halvings, and the adaptive result's smallest pivot and
    /// residual.
    differ: Vec<Difference>,
    /// Of those, states where the fixed scheme needed no safeguard.
    differ_unsafeguarded: usize,
}

#[derive(Debug)]
#[allow(dead_code)] // read through Debug in the failure messages
struct Difference {
    x: f64,
    fixed_is_minimum: bool,
    fixed_halved: bool,
    fixed_fell_back: bool,
    adaptive_pivot: f64,
    adaptive_residual: f64,
    /// The noise-free N-step costs of the two results.
    fixed_cost: f64,
    adaptive_cost: f64,
}

impl Tally {
    /// Solves at `x` with both schemes and records the comparison; returns
    /// the fixed scheme's first control.
    fn compare(&mut self, fixed: &mut Init, adaptive: &mut Init, x: f64) -> f64 {
        let before = (fixed.stats(), adaptive.stats());
        let raw = fixed.solve(x).to_vec();
        let ua = adaptive.solve(x).to_vec();
        let fixed_fell = fixed.stats().global_fallbacks > before.0.global_fallbacks;
        let adaptive_fell = adaptive.stats().global_fallbacks > before.1.global_fallbacks;
        let halved = fixed.stats().halved_steps > before.0.halved_steps;
        fixed.polish(x);
        let root = fixed.controls().to_vec();
        self.states += 1;
        self.halved += halved as usize;
        // Where the adaptive scheme handed over to the fixed one it returns
        // the fixed scheme's own result, else (to rounding) its root.
        let d = max_diff(&root, &ua).min(max_diff(&raw, &ua));
        if fixed_fell != adaptive_fell || (!fixed_fell && d > TOL) {
            if !halved && fixed_fell == adaptive_fell {
                self.differ_unsafeguarded += 1;
            }
            self.differ.push(Difference {
                x,
                fixed_is_minimum: fixed.min_pivot(x) > 0.0,
                fixed_halved: halved,
                fixed_fell_back: fixed_fell,
                adaptive_pivot: adaptive.min_pivot(x),
                adaptive_residual: adaptive.stationarity_residual(x),
                fixed_cost: fixed.deterministic_cost(x),
                adaptive_cost: adaptive.deterministic_cost(x),
            });
        }
        if fixed_fell != adaptive_fell {
            self.mismatched_decisions.push(x);
        } else if fixed_fell {
            self.both_fell_back += 1;
        } else if !halved || d <= TOL {
            self.compared += 1;
            if d.is_nan() || d > self.max_diff {
                self.max_diff = d;
                self.worst_state = x;
            }
            self.max_diff_raw = self.max_diff_raw.max(max_diff(&raw, &ua));
        }
        raw[0]
    }

    fn report(&self, what: &str) {
        eprintln!(
            "{what}: {} states ({} with halvings), {} compared, {} with the global fallback in both, \
             {} decided differently; largest |du| = {:.3e} to the fixed scheme's root (at x = {}), \
             {:.3e} to its raw result; {} states differ",
            self.states,
            self.halved,
            self.compared,
            self.both_fell_back,
            self.mismatched_decisions.len(),
            self.max_diff,
            self.worst_state,
            self.max_diff_raw,
            self.differ.len()
        );
    }
}

fn closed_loops(plant: Plant, sigma: f64) -> Tally {
    let problem = Problem::thesis(plant.clone(), sigma).unwrap();
    let mut fixed = Init::with_continuation(&problem, Continuation::Fixed);
    let mut adaptive = Init::new(&problem);
    assert_eq!(adaptive.continuation_scheme(), Continuation::Adaptive);
    let mut tally = Tally::default();
    let mut w = [0.0; DEFAULT_STEPS];
    for (i, &x0) in plant.x0_values().iter().enumerate() {
        let u0 = tally.compare(&mut fixed, &mut adaptive, x0);
        for run in 0..RUNS {
            noise::fill(1, &plant, &Noise::scalar(sigma).unwrap(), i, run, &mut w);
            let mut x = problem.plant.f(x0, u0) + w[0];
            for wk in &w[1..] {
                let u = tally.compare(&mut fixed, &mut adaptive, x);
                x = problem.plant.f(x, u) + wk;
            }
        }
    }
    tally
}

#[test]
fn the_adaptive_scheme_finds_the_fixed_schemes_root_where_reproduce_goes() {
    let cases: Vec<(Plant, f64)> = Plant::thesis()
        .into_iter()
        .flat_map(|p| p.sigma_sweep().into_iter().map(move |s| (p.clone(), s)))
        .collect();
    let tallies: Vec<(String, Tally)> = std::thread::scope(|s| {
        let handles: Vec<_> = cases
            .iter()
            .map(|(p, sigma)| {
                let (p, sigma) = (p.clone(), *sigma);
                s.spawn(move || (format!("{p}/{sigma}"), closed_loops(p, sigma)))
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let mut states = 0;
    for (name, tally) in &tallies {
        tally.report(name);
        assert!(
            tally.mismatched_decisions.is_empty(),
            "{name}: {:?}",
            tally.differ
        );
        assert!(tally.max_diff <= TOL, "{name}: {:?}", tally.differ);
        assert_eq!(tally.differ_unsafeguarded, 0, "{name}: {:?}", tally.differ);
        // Where the fixed step needed halvings and the roots differ, the
        // fixed scheme ended at a saddle; the adaptive one at a minimum.
        for d in &tally.differ {
            assert!(d.fixed_halved && !d.fixed_is_minimum, "{name}: {d:?}");
            assert!(
                d.adaptive_pivot > 0.0 && d.adaptive_residual < 1e-8,
                "{name}: {d:?}"
            );
            assert!(d.adaptive_cost < d.fixed_cost, "{name}: {d:?}");
        }
        assert!(
            tally.differ.len() * 1000 <= tally.states,
            "{name}: {:?}",
            tally.differ
        );
        states += tally.states;
    }
    assert!(states >= 100_000, "only {states} states compared");
}

#[test]
fn beyond_the_grids_the_adaptive_scheme_stays_on_a_branch_of_minima() {
    // Far from the target the fixed step needs halvings (sine beyond
    // |x| = 1.44, shifted-sine beyond 12), its full Newton steps can jump to
    // another branch, and paths fold (the global fallback). The schemes may
    // differ only there, outside the thesis' grids, and wherever they do the
    // adaptive scheme's result is a strict local minimum of the N-step cost
    // with a residual below the tolerance.
    for (plant, range, sigma) in [
        (Plant::sine(), 4.0, 0.2),
        (Plant::shifted_sine(), 40.0, 3.0),
    ] {
        let problem = Problem::thesis(plant.clone(), sigma).unwrap();
        let mut fixed = Init::with_continuation(&problem, Continuation::Fixed);
        let mut adaptive = Init::new(&problem);
        let mut tally = Tally::default();
        for i in 0..=2000 {
            let x = -range + 2.0 * range * i as f64 / 2000.0;
            tally.compare(&mut fixed, &mut adaptive, x);
        }
        tally.report(&format!("{plant} over [-{range}, {range}]"));
        assert!(
            tally.halved > 0,
            "{plant}: the sweep must reach the hard region"
        );
        let lower = tally
            .differ
            .iter()
            .filter(|d| d.adaptive_cost < d.fixed_cost)
            .count();
        let trouble = tally
            .differ
            .iter()
            .filter(|d| d.fixed_halved || !d.fixed_is_minimum || d.fixed_fell_back)
            .count();
        eprintln!(
            "  where they differ: the adaptive N-step cost is lower at {lower} of {}; the fixed \
             scheme halved, ended at a saddle or fell back at {trouble}",
            tally.differ.len()
        );
        let edge = plant
            .x0_values()
            .iter()
            .fold(0.0_f64, |m, x| m.max(x.abs()));
        for d in &tally.differ {
            assert!(d.x.abs() > edge, "{plant}: within the thesis grid: {d:?}");
            assert!(
                d.adaptive_pivot > 0.0 && d.adaptive_residual < 1e-8,
                "{plant}: {d:?}"
            );
        }
    }
}

#[test]
fn on_the_example_plants_the_schemes_differ_only_where_the_fixed_newton_jumps() {
    // The built-in example plants over twice their x0 ranges. The fixed
    // scheme's full Newton steps from the previous solution sometimes land
    // on another branch without needing a halving (seen on `hump`: at x0 =
    // -0.4 its last step takes 8 iterations and moves u_0 from -0.416 to
    // -0.367); the adaptive scheme follows its branch to gamma = 1. Wherever
    // the two differ, the adaptive result is a strict local minimum with a
    // residual below the tolerance.
    for name in ["bistable", "hump", "nearly-linear"] {
        let plant = Plant::from_name(name).unwrap();
        let edge = plant
            .x0_values()
            .iter()
            .fold(0.0_f64, |m, x| m.max(x.abs()));
        let problem = Problem::thesis(plant.clone(), plant.default_sigma()).unwrap();
        let mut fixed = Init::with_continuation(&problem, Continuation::Fixed);
        let mut adaptive = Init::new(&problem);
        let mut tally = Tally::default();
        for i in 0..=400 {
            let x = 2.0 * edge * (-1.0 + 2.0 * i as f64 / 400.0);
            tally.compare(&mut fixed, &mut adaptive, x);
        }
        tally.report(&format!("{plant} over [-{}, {}]", 2.0 * edge, 2.0 * edge));
        let lower = tally
            .differ
            .iter()
            .filter(|d| d.adaptive_cost < d.fixed_cost)
            .count();
        eprintln!(
            "  where they differ: the adaptive N-step cost is lower at {lower} of {}",
            tally.differ.len()
        );
        for d in &tally.differ {
            assert!(
                d.adaptive_pivot > 0.0 && d.adaptive_residual < 1e-8,
                "{plant}: {d:?}"
            );
        }
        if name == "nearly-linear" {
            assert!(tally.differ.is_empty(), "{plant}: {:?}", tally.differ);
        }
    }
}
