//! The adaptive grid shared by `spline`, `dp11` and `dp202` (Sections 3.2.3,
//! 3.2.4; F.2.1, F.2.2): means and variances of `x_1..x_N` propagated by the
//! unscented transformation under `init`'s controls, the seven points `P_k`
//! around each mean (F.1), the target substitution that makes `G_k^init`
//! (3.54), and the buffer of four dummy points that makes `G_k^ext` (F.2).

use super::better;
use super::init::{Continuation, Init};
use super::nd::InitNd;
use super::{Controller, Decision, Fallbacks, StageView};
use crate::math::{gauss, unscented};
use crate::problem::Problem;
use crate::vector::Control;

/// Points of `P_k` and `G_k^init`.
pub const INIT_POINTS: usize = 7;
/// Points of `G_k^ext`.
pub const EXT_POINTS: usize = 11;
/// Offsets of `P_k` in standard deviations (F.1).
pub const P_OFFSETS: [f64; INIT_POINTS] = [-1.5, -0.75, -0.375, 0.0, 0.375, 0.75, 1.5];
/// First stage at which the target `c` replaces its nearest grid point: the
/// second half of the horizon, `ceil(N / 2)`. The thesis chose stage 3 for
/// N = 5 "heuristically for system (4.1)" (F.2.2); the rule gives the same
/// there and depends on nothing but N, so it serves every plant: by then the
/// controlled state is expected near the target, where resolving it pays.
pub fn target_from_stage(horizon: usize) -> usize {
    horizon.div_ceil(2)
}

/// `kappa_k` of the k-th prediction step (Section 3.2.3, n = 1): 2 for the
/// first two steps, then `2.5 - 2k/N`, reaching 1/2 at k = N.
pub fn kappa(k: usize, horizon: usize) -> f64 {
    if k <= 2 {
        2.0
    } else {
        2.5 - 2.0 * k as f64 / horizon as f64
    }
}

/// Grids of all stages 0..=N for one measured state and control sequence.
#[derive(Clone, Debug, Default)]
pub struct AdaptiveGrid {
    means: Vec<f64>,
    vars: Vec<f64>,
    init: Vec<[f64; INIT_POINTS]>,
    ext: Vec<[f64; EXT_POINTS]>,
}

impl AdaptiveGrid {
    /// Storage for horizon `n`.
    pub fn new(n: usize) -> Self {
        AdaptiveGrid {
            means: vec![0.0; n + 1],
            vars: vec![0.0; n + 1],
            init: vec![[0.0; INIT_POINTS]; n + 1],
            ext: vec![[0.0; EXT_POINTS]; n + 1],
        }
    }

    /// Builds the grids from the measured state `x0` under controls `u`
    /// (`u.len()` = N). Allocation-free.
    pub fn build(&mut self, problem: &Problem, x0: f64, u: &[f64]) {
        let n = problem.horizon;
        let sigma = problem.sigma();
        let plant = &problem.plant;
        let c = problem.cost.c();
        self.means[0] = x0;
        self.vars[0] = 0.0;
        for k in 1..=n {
            // Prediction step k maps x_{k-1} to x_k; x_0 is known exactly.
            let sp = unscented::sigma_points(self.means[k - 1], self.vars[k - 1], kappa(k, n));
            let uk = u[k - 1];
            let (m, v) = unscented::transform(&sp, |x| plant.f(x, uk));
            self.means[k] = m;
            self.vars[k] = v.max(0.0) + sigma * sigma;
        }
        for k in 0..=n {
            let substitute = k >= target_from_stage(n);
            let sd = self.vars[k].sqrt();
            (self.init[k], self.ext[k]) = place_axis(self.means[k], sd, c, substitute, sigma);
        }
    }

    /// Horizon N the grid was built for.
    pub fn horizon(&self) -> usize {
        self.means.len() - 1
    }

    /// Predicted mean of `x_k`.
    pub fn mean(&self, k: usize) -> f64 {
        self.means[k]
    }

    /// Predicted variance of `x_k` (0 at k = 0).
    pub fn variance(&self, k: usize) -> f64 {
        self.vars[k]
    }

    /// `G_k^init`, ascending.
    pub fn init(&self, k: usize) -> &[f64; INIT_POINTS] {
        &self.init[k]
    }

    /// `G_k^ext`, ascending.
    pub fn ext(&self, k: usize) -> &[f64; EXT_POINTS] {
        &self.ext[k]
    }
}

/// `G_k^init` and `G_k^ext` of one axis: the seven points `P_k` around
/// `mean` scaled by the predicted standard deviation `sd`, with the target
/// `c` substituted where `substitute` (the stage is in the second half of
/// the horizon) and `c` lies among them, and the four buffer points spaced
/// by the noise's standard deviation `sigma` along the axis.
pub(crate) fn place_axis(
    mean: f64,
    sd: f64,
    c: f64,
    substitute: bool,
    sigma: f64,
) -> ([f64; INIT_POINTS], [f64; EXT_POINTS]) {
    let mut p = [0.0; INIT_POINTS];
    for (pi, off) in p.iter_mut().zip(P_OFFSETS) {
        *pi = mean + sd * off;
    }
    if substitute && p[0] <= c && c <= p[INIT_POINTS - 1] {
        // (3.54), F.2.2: the nearest point of the unmodified P_k becomes c,
        // its mirror image 2 mean - c keeps the set symmetric.
        let mut i = 0;
        for (j, pj) in p.iter().enumerate() {
            if (pj - c).abs() < (p[i] - c).abs() {
                i = j;
            }
        }
        let centre = INIT_POINTS / 2;
        if i == centre {
            p[centre] = c;
        } else {
            p[i] = c;
            p[INIT_POINTS - 1 - i] = 2.0 * mean - c;
        }
        // The substitution keeps the order except at exact ties; sort to be sure.
        p.sort_by(f64::total_cmp);
    }
    let (lo, hi) = (p[0], p[INIT_POINTS - 1]);
    let mut e = [0.0; EXT_POINTS];
    e[0] = lo - 3.0 * sigma;
    e[1] = lo - 1.5 * sigma;
    e[2..2 + INIT_POINTS].copy_from_slice(&p);
    e[EXT_POINTS - 2] = hi + 1.5 * sigma;
    e[EXT_POINTS - 1] = hi + 3.0 * sigma;
    (p, e)
}

/// `v`, the value of state `x` (its quadratic state cost plus the stage's
/// minimum), with the soft constraints' penalty at `x` added where the
/// problem has any: the penalty depends on the state alone, so it moves
/// no stage's minimiser, only the values the earlier stages see.
#[inline]
pub(crate) fn soft_state_cost(problem: &Problem, v: f64, x: f64) -> f64 {
    problem.with_penalty(v, &[x])
}

/// The minimum over the candidate successors `succ` (with `E[J_{k+1}]` in
/// `expect`) whose control lies in the problem's bounds, by the scan's rule:
/// `(value, u)`. Where none does, the bound nearest to the candidates, with
/// `E[J_{k+1}]` at its successor from the stage-(k+1) points `pts` and
/// values `vals` (the same cell masses; at most [`super::dp202::POINTS`]). The
/// stage minimisation of `dp11` and `dp202` with bounds.
pub(crate) fn within_bounds(
    problem: &Problem,
    xi: f64,
    drift: f64,
    succ: &[f64],
    expect: &[f64],
    pts: &[f64],
    vals: &[f64],
) -> (f64, f64) {
    let (cost, bounds) = (&problem.cost, &problem.bounds);
    let mut best = (f64::INFINITY, f64::NAN);
    for (&s, &e) in succ.iter().zip(expect) {
        let u = s - drift;
        if bounds.contains(&[u]) {
            let v = cost.stage1(xi, u) + e;
            if better(v, u, best.0, best.1) || best.1.is_nan() {
                best = (v, u);
            }
        }
    }
    if best.1.is_nan() {
        let u = bounds.clamp_one(0, succ[0] - drift);
        let mut masses = [0.0; super::dp202::POINTS];
        gauss::cell_masses(pts, drift + u, problem.sigma(), &mut masses[..pts.len()]);
        let e: f64 = masses.iter().zip(vals).map(|(m, v)| m * v).sum();
        best = (cost.stage1(xi, u) + e, u);
    }
    best
}

/// What `spline`, `dp11` and `dp202` share: `init` and its control sequence,
/// the adaptive grid built around it, and the count of DP failures that fell
/// back to init's control.
#[derive(Clone, Debug)]
pub struct AdaptiveFront {
    init: Init,
    /// With soft state constraints: init of the penalised problem, whose
    /// path the grids are placed around (the scalar kernel has no penalty).
    soft: Option<Box<InitNd>>,
    grid: AdaptiveGrid,
    plan: Vec<f64>,
    dp_failures: u64,
}

impl AdaptiveFront {
    /// Workspaces for `problem`.
    pub fn new(problem: &Problem) -> AdaptiveFront {
        AdaptiveFront::with_continuation(problem, Continuation::default())
    }

    /// Workspaces for `problem`, init following its path with `scheme`.
    pub fn with_continuation(problem: &Problem, scheme: Continuation) -> AdaptiveFront {
        let n = problem.horizon;
        AdaptiveFront {
            init: Init::with_continuation(problem, scheme),
            soft: problem
                .has_soft_constraints()
                .then(|| Box::new(InitNd::new(problem))),
            grid: AdaptiveGrid::new(n),
            plan: vec![0.0; n],
            dp_failures: 0,
        }
    }

    /// The problem.
    pub fn problem(&self) -> &Problem {
        self.init.problem()
    }

    /// One call of `spline`, `dp11` or `dp202` from the measured state `x`:
    /// init and the grids around its control sequence ([`AdaptiveFront::prepare`]),
    /// then the controller's own dynamic programming `dp` on those grids
    /// (`Some((u, value))`, `None` where it failed numerically), then the
    /// decision ([`AdaptiveFront::decision`]).
    pub fn decide(
        &mut self,
        x: f64,
        dp: impl FnOnce(&Problem, &AdaptiveGrid) -> Option<(f64, f64)>,
    ) -> Decision {
        self.prepare(x);
        let solved = dp(self.init.problem(), &self.grid);
        self.decision(solved)
    }

    /// The first step of `spline`, `dp11` and `dp202`: init from the measured
    /// state `x`, then the grids around its control sequence
    /// (docs/ALGORITHMS.md#adaptive-grid).
    pub fn prepare(&mut self, x: f64) {
        let problem = self.init.problem().clone();
        match self.soft.as_mut() {
            Some(nd) => self.plan.copy_from_slice(nd.solve(&[x])),
            None => self.plan.copy_from_slice(self.init.solve(x)),
        }
        self.grid.build(&problem, x, &self.plan);
    }

    /// The grids of the last [`AdaptiveFront::prepare`].
    pub fn grid(&self) -> &AdaptiveGrid {
        &self.grid
    }

    /// init's control sequence of the last call.
    pub fn plan(&self) -> &[f64] {
        &self.plan
    }

    /// The decision from the DP's `(u, value)`; where the DP failed
    /// numerically, init's control, counted as a fallback.
    pub fn decision(&mut self, dp: Option<(f64, f64)>) -> Decision {
        match dp {
            Some((u, v)) => Decision {
                u: Control::scalar(u),
                value: Some(v),
            },
            None => {
                self.dp_failures += 1;
                Decision {
                    u: Control::scalar(self.plan[0]),
                    value: match &self.soft {
                        Some(nd) => nd.value(),
                        None => self.init.value(),
                    },
                }
            }
        }
    }

    /// init's counters plus the DP failures.
    pub fn fallbacks(&self) -> Fallbacks {
        let mut f = self.init.fallbacks();
        if let Some(nd) = &self.soft {
            f = nd.fallbacks();
        }
        f.dp_to_init = self.dp_failures;
        f
    }
}

/// What tells `spline`, `dp11` and `dp202` apart: the dynamic programme on
/// the adaptive grids, with its own working memory. Everything else they
/// share — init, the grids, the fallback to init's control, the plan, the
/// counters — is [`AdaptiveFront`]; [`OnGrid`] joins the two into a
/// [`Controller`].
pub trait GridDp: Send {
    /// The controller's name.
    fn name(&self) -> &'static str;
    /// From the measured state `x` on `grid`: `Some((u, value))`, or `None`
    /// where the DP failed numerically.
    fn dynamic_programming(
        &mut self,
        problem: &Problem,
        grid: &AdaptiveGrid,
        x: f64,
    ) -> Option<(f64, f64)>;
    /// The per-stage grids and value functions of the last call, if kept.
    fn stages(&self) -> Option<&[StageView]> {
        None
    }
}

/// An adaptive-grid controller: the shared front and one [`GridDp`].
#[derive(Clone, Debug)]
pub struct OnGrid<W> {
    front: AdaptiveFront,
    work: W,
}

impl<W: GridDp> OnGrid<W> {
    /// The controller for `problem` running `work`'s DP.
    pub fn new(problem: &Problem, work: W) -> OnGrid<W> {
        OnGrid::with_continuation(problem, work, Continuation::default())
    }

    /// The same, with init following its path with `scheme`.
    pub fn with_continuation(problem: &Problem, work: W, scheme: Continuation) -> OnGrid<W> {
        OnGrid {
            front: AdaptiveFront::with_continuation(problem, scheme),
            work,
        }
    }

    /// The adaptive grid of the last call.
    pub fn grid(&self) -> &AdaptiveGrid {
        self.front.grid()
    }
}

impl<W: GridDp> Controller for OnGrid<W> {
    fn name(&self) -> &'static str {
        self.work.name()
    }

    fn problem(&self) -> &Problem {
        self.front.problem()
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        let x = x[0];
        let work = &mut self.work;
        self.front.decide(x, |problem, grid| {
            work.dynamic_programming(problem, grid, x)
        })
    }

    fn plan(&self) -> Option<&[f64]> {
        Some(self.front.plan())
    }

    fn fallbacks(&self) -> Fallbacks {
        self.front.fallbacks()
    }

    fn stages(&self) -> Option<&[StageView]> {
        self.work.stages()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::{Plant, Problem};

    #[test]
    fn kappa_schedule_matches_the_thesis() {
        assert_eq!(kappa(1, 5), 2.0);
        assert_eq!(kappa(2, 5), 2.0);
        assert!((kappa(3, 5) - 1.3).abs() < 1e-15);
        assert!((kappa(5, 5) - 0.5).abs() < 1e-15);
    }

    #[test]
    fn first_step_is_gaussian_with_the_noise_variance() {
        let pr = Problem::thesis(Plant::sine(), 0.2).unwrap();
        let mut g = AdaptiveGrid::new(5);
        let u = [0.1, -0.2, 0.0, 0.05, 0.0];
        g.build(&pr, -1.0, &u);
        assert_eq!(g.mean(0), -1.0);
        assert!((g.mean(1) - Plant::sine().f(-1.0, 0.1)).abs() < 1e-15);
        assert!((g.variance(1) - 0.04).abs() < 1e-15);
        // every later variance includes the noise
        for k in 1..=5 {
            assert!(g.variance(k) >= 0.04 - 1e-15);
        }
    }

    #[test]
    fn grids_are_sorted_symmetric_and_hold_the_target() {
        let pr = Problem::thesis(Plant::shifted_sine(), 3.0).unwrap();
        let mut g = AdaptiveGrid::new(5);
        g.build(&pr, 2.0, &[-1.0, -0.5, -0.2, -0.1, 0.0]);
        for k in 0..=5 {
            let e = g.ext(k);
            assert!(e.windows(2).all(|w| w[0] <= w[1]), "stage {k}: {e:?}");
            let init = g.init(k);
            // symmetric about the mean
            for i in 0..INIT_POINTS {
                let a = init[i] - g.mean(k);
                let b = g.mean(k) - init[INIT_POINTS - 1 - i];
                assert!(
                    (a - b).abs() < 1e-9 * (1.0 + a.abs()) || k >= target_from_stage(5),
                    "stage {k}: {init:?}"
                );
            }
            if k >= target_from_stage(5) && init[0] <= 0.0 && 0.0 <= init[6] {
                assert!(init.contains(&0.0), "stage {k}: {init:?}");
            }
            assert!((e[0] - (init[0] - 9.0)).abs() < 1e-12);
            assert!((e[10] - (init[6] + 9.0)).abs() < 1e-12);
        }
    }

    #[test]
    fn the_target_stage_is_the_second_half_of_the_horizon() {
        assert_eq!(target_from_stage(5), 3, "the thesis' choice for N = 5");
        assert_eq!(target_from_stage(1), 1);
        assert_eq!(target_from_stage(4), 2);
        assert_eq!(target_from_stage(12), 6);
    }
}
