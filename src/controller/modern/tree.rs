//! `tree`: multi-stage MPC on a scenario tree (do-mpc's multi-stage MPC),
//! adapted to additive white noise (docs/ALGORITHMS.md#tree).
//!
//! Within the robust horizon R every node of stage k < R has three children,
//! one per noise value `w in {-sqrt(3) sigma, 0, +sqrt(3) sigma}` (the
//! three-point rule exact for the Gaussian's moments up to the fifth), with
//! conditional probabilities 1/6, 2/3, 1/6 (or do-mpc's 1/3 each); from stage R
//! on every branch has one child with `w = 0` (or do-mpc's: the branch's last
//! noise value, held). Each node carries one control (non-anticipativity: the
//! control may depend on the noise seen so far, not on the noise to come). The
//! objective is `sum_nodes p_n g(x_n, u_n) + sum_leaves p_n gN(x_n)`.
//!
//! Newton's method on the reduced objective (controls only; states by the
//! dynamics). The gradient comes from the costates
//! `lambda_n = p_n (x_n - c) + f0'(x_n) sum_children lambda`, and
//! `dJ/du_n = p_n a u_n + sum_children lambda`. The Newton step is the solution of the tree's linear-quadratic
//! subproblem (stage Hessian `p_n + f0''(x_n) sum_children lambda`, control
//! Hessian `p_n a`), solved by a backward Riccati recursion over the tree that
//! adds the children's quadratic value functions: O(nodes) per iteration. Its
//! pivots are those of the reduced Hessian's factorisation, so a non-positive
//! pivot means an indefinite Hessian: the recursion restarts with a shift
//! `mu D` (Levenberg-Marquardt; D the control Hessian's diagonal `p_n a`),
//! relaxed after each iteration (docs/ALGORITHMS.md#todays-methods).

// Index loops over nodes and stages read like the recursions they implement;
// negated comparisons are deliberate: a NaN pivot or slope must fail them.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use super::{init_fallbacks, ControllerOptions, TreeBeyond, TreeWeights};
use crate::controller::nd::tree::Shape as NdShape;
use crate::controller::newton::MAX_NEWTON;
use crate::controller::newton::{levenberg, max_abs, minimise, LineSearch, NewtonStats, Surrogate};
use crate::controller::starts::{ScenarioPlans, Start};
use crate::controller::{Controller, Decision, Fallbacks, Init};
use crate::problem::Problem;
use crate::problem::MAX_HORIZON;
use crate::vector::Control;

/// The tree's structure: nodes in stage order, children contiguous.
#[derive(Clone, Debug)]
struct Shape {
    /// Nodes of stages 0..N-1 (the ones with a control); leaves follow.
    controls: usize,
    /// First node of each stage 0..=N, and the node count after the last.
    stage_start: Vec<usize>,
    /// First child and child count (1 or 3) of every control node.
    child_first: Vec<usize>,
    child_count: Vec<usize>,
    /// The noise on the transition into each node (0 for the root).
    w_in: Vec<f64>,
    /// The probability of each node.
    p: Vec<f64>,
}

impl Shape {
    fn new(problem: &Problem, options: &ControllerOptions) -> Shape {
        let n = problem.horizon;
        let r = options.tree_robust_horizon.min(n);
        let mut stage_start = Vec::with_capacity(n + 2);
        let mut count = 1usize;
        let mut total = 0usize;
        for k in 0..=n {
            stage_start.push(total);
            total += count;
            if k < r {
                count *= 3;
            }
        }
        stage_start.push(total);
        let controls = stage_start[n];
        let (probs, w) = branch_rule(problem.sigma(), options.tree_weights);
        let mut child_first = vec![0; controls];
        let mut child_count = vec![0; controls];
        let mut w_in = vec![0.0; total];
        let mut p = vec![0.0; total];
        p[0] = 1.0;
        for k in 0..n {
            let next = stage_start[k + 1];
            for (j, node) in (stage_start[k]..stage_start[k + 1]).enumerate() {
                if k < r {
                    let first = next + 3 * j;
                    child_first[node] = first;
                    child_count[node] = 3;
                    for b in 0..3 {
                        w_in[first + b] = w[b];
                        p[first + b] = p[node] * probs[b];
                    }
                } else {
                    let child = next + j;
                    child_first[node] = child;
                    child_count[node] = 1;
                    w_in[child] = match options.tree_beyond {
                        TreeBeyond::Zero => 0.0,
                        TreeBeyond::Hold => w_in[node],
                    };
                    p[child] = p[node];
                }
            }
        }
        Shape {
            controls,
            stage_start,
            child_first,
            child_count,
            w_in,
            p,
        }
    }

    fn nodes(&self) -> usize {
        self.w_in.len()
    }

    fn children(&self, node: usize) -> std::ops::Range<usize> {
        self.child_first[node]..self.child_first[node] + self.child_count[node]
    }

    /// `sum_children v`, the two outer children (w = -+sqrt(3) sigma) added
    /// first: the mirror image of the tree (every w negated) swaps them, so on
    /// an odd plant the problem at -x gives the bits of the problem at x,
    /// negated, and the same minimum.
    fn child_sum(&self, node: usize, v: impl Fn(usize) -> f64) -> f64 {
        let first = self.child_first[node];
        if self.child_count[node] == 3 {
            (v(first) + v(first + 2)) + v(first + 1)
        } else {
            v(first)
        }
    }

    /// `sum v` over the nodes of stages `0..stages`, within a stage node i
    /// paired with its mirror image (the stage's node `m - 1 - i`), for the
    /// same reason.
    fn mirrored_sum(&self, stages: usize, v: impl Fn(usize) -> f64) -> f64 {
        let mut sum = 0.0;
        for k in 0..stages {
            let (mut lo, mut hi) = (self.stage_start[k], self.stage_start[k + 1]);
            while hi - lo >= 2 {
                hi -= 1;
                sum += v(lo) + v(hi);
                lo += 1;
            }
            if hi > lo {
                sum += v(lo);
            }
        }
        sum
    }
}

/// Conditional branch probabilities and noise values of one branching.
fn branch_rule(sigma: f64, weights: TreeWeights) -> ([f64; 3], [f64; 3]) {
    let h = 3f64.sqrt() * sigma;
    let probs = match weights {
        TreeWeights::Probability => [1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0],
        TreeWeights::Equal => [1.0 / 3.0; 3],
    };
    (probs, [-h, 0.0, h])
}

/// The states of one control path and f0's derivatives along it.
#[derive(Clone, Debug)]
struct Path {
    x: Vec<f64>,
    f1: Vec<f64>,
    f2: Vec<f64>,
    /// Each node's term of the objective (`p_n g` or `p_n gN`).
    cost: Vec<f64>,
}

impl Path {
    fn new(nodes: usize) -> Path {
        Path {
            x: vec![0.0; nodes],
            f1: vec![0.0; nodes],
            f2: vec![0.0; nodes],
            cost: vec![0.0; nodes],
        }
    }
}

/// The `tree` controller and its workspace.
#[derive(Clone, Debug)]
pub struct Tree {
    problem: Problem,
    init: Init,
    shape: Shape,
    robust_horizon: usize,
    u: Vec<f64>,
    u_trial: Vec<f64>,
    path: Path,
    trial: Path,
    du: Vec<f64>,
    dx: Vec<f64>,
    lam: Vec<f64>,
    grad: Vec<f64>,
    ric: Riccati,
    stats: NewtonStats,
    residual: f64,
    /// The measured state of the solve in hand.
    x0: f64,
    starts: Vec<Start>,
    best_u: Vec<f64>,
    /// The tree as the n-dimensional code has it, and its scenarios' plans
    /// (with `--starts scenarios`).
    scenario: Option<(NdShape, ScenarioPlans)>,
}

impl Tree {
    /// The controller with the tree of `options` (robust horizon, weights,
    /// noise beyond the robust horizon); every buffer is allocated here.
    pub fn new(problem: &Problem, options: &ControllerOptions) -> Tree {
        let shape = Shape::new(problem, options);
        let nodes = shape.nodes();
        let controls = shape.controls;
        let scenario = options.starts.contains(Start::Scenarios).then(|| {
            let nd = NdShape {
                controls: shape.controls,
                stage_start: shape.stage_start.clone(),
                child_first: shape.child_first.clone(),
                child_count: shape.child_count.clone(),
                w_in: shape.w_in.clone(),
                p: shape.p.clone(),
            };
            let plans = ScenarioPlans::new(problem, &nd);
            (nd, plans)
        });
        Tree {
            problem: problem.clone(),
            init: Init::with_continuation(problem, options.init_continuation),
            robust_horizon: options.tree_robust_horizon,
            u: vec![0.0; controls],
            u_trial: vec![0.0; controls],
            path: Path::new(nodes),
            trial: Path::new(nodes),
            du: vec![0.0; controls],
            dx: vec![0.0; nodes],
            lam: vec![0.0; nodes],
            grad: vec![0.0; controls],
            ric: Riccati {
                vp: vec![0.0; nodes],
                vs: vec![0.0; nodes],
                kff: vec![0.0; controls],
                kfb: vec![0.0; controls],
            },
            shape,
            stats: NewtonStats::default(),
            residual: f64::NAN,
            x0: f64::NAN,
            starts: options.starts.list(),
            best_u: vec![0.0; controls],
            scenario,
        }
    }

    /// Work and fallback counters since construction.
    pub fn stats(&self) -> NewtonStats {
        self.stats
    }

    /// `max |dJ/du_n|` at the last call's solution (NaN before the first call;
    /// 0 for R = 0, which is init's problem).
    pub fn residual(&self) -> f64 {
        self.residual
    }

    /// The controls of the last call, one per node, in stage order (the root
    /// first, then the three nodes of stage 1 for w = -sqrt(3) sigma, 0, +sqrt(3) sigma, ...).
    pub fn node_controls(&self) -> &[f64] {
        &self.u
    }

    /// The tree's objective at the last call's controls.
    pub fn objective(&self, x0: f64) -> f64 {
        let mut path = self.trial.clone();
        forward(&self.problem, &self.shape, x0, &self.u, &mut path)
    }

    /// Sets the node controls to `start` from the measured state `x0`
    /// (after init's solve).
    fn load_start(&mut self, start: Start, x0: f64) {
        let n = self.problem.horizon;
        let mut plan = [0.0; MAX_HORIZON];
        match start {
            Start::Init => plan[..n].copy_from_slice(self.init.controls()),
            Start::Lq => self.init.lq_plan(x0, &mut plan),
            Start::Reference => {}
            Start::Scenarios => {
                let init_u = self.init.controls();
                if let Some((shape, plans)) = self.scenario.as_mut() {
                    plans.node_start(shape, &[x0], init_u, &mut self.u);
                    return;
                }
                plan[..n].copy_from_slice(init_u);
            }
        }
        for k in 0..n {
            for node in self.shape.stage_start[k]..self.shape.stage_start[k + 1] {
                self.u[node] = plan[k];
            }
        }
    }

    /// Newton from the current node controls; `None` if it does not converge.
    fn newton(&mut self, x0: f64) -> Option<f64> {
        self.x0 = x0;
        let mut stats = self.stats;
        let j = minimise(self, &mut stats, LineSearch::Halving, MAX_NEWTON);
        self.stats = stats;
        j
    }
}

impl Surrogate for Tree {
    fn start(&mut self) -> f64 {
        forward(&self.problem, &self.shape, self.x0, &self.u, &mut self.path)
    }

    fn gradient(&mut self) -> f64 {
        costates(
            &self.problem,
            &self.shape,
            &self.path,
            &self.u,
            &mut self.lam,
            &mut self.grad,
        );
        self.residual = max_abs(&self.grad);
        self.residual
    }

    fn is_minimum(&mut self) -> bool {
        // A minimum only if the unshifted pivots are positive.
        self.ric
            .solve(
                &self.problem,
                &self.shape,
                &self.path,
                &self.lam,
                &self.u,
                0.0,
            )
            .is_ok()
    }

    fn direction(&mut self, mu: &mut f64, stats: &mut NewtonStats) -> Option<f64> {
        // The Newton direction, shifted until the pivots are positive.
        let (problem, shape, path, lam, u) =
            (&self.problem, &self.shape, &self.path, &self.lam, &self.u);
        let ric = &mut self.ric;
        if !levenberg(mu, stats, |mu| ric.solve(problem, shape, path, lam, u, mu)) {
            return None;
        }
        self.dx[0] = 0.0;
        for n in 0..shape.controls {
            let du = self.ric.kff[n] + self.ric.kfb[n] * self.dx[n];
            self.du[n] = du;
            let dxc = self.path.f1[n] * self.dx[n] + du;
            for ch in shape.children(n) {
                self.dx[ch] = dxc;
            }
        }
        Some(shape.mirrored_sum(self.problem.horizon, |n| self.grad[n] * self.du[n]))
    }

    fn steepest(&mut self) -> f64 {
        // Steepest descent, scaled by the control Hessian's diagonal (the
        // metric of the shift).
        let a = self.problem.cost.a();
        let shape = &self.shape;
        for n in 0..shape.controls {
            self.du[n] = -self.grad[n] / (shape.p[n] * a);
        }
        shape.mirrored_sum(self.problem.horizon, |n| self.grad[n] * self.du[n])
    }

    fn trial(&mut self, t: f64) -> f64 {
        for n in 0..self.shape.controls {
            self.u_trial[n] = self.u[n] + t * self.du[n];
        }
        forward(
            &self.problem,
            &self.shape,
            self.x0,
            &self.u_trial,
            &mut self.trial,
        )
    }

    fn accept(&mut self) {
        std::mem::swap(&mut self.u, &mut self.u_trial);
        std::mem::swap(&mut self.path, &mut self.trial);
    }
}

/// The Newton subproblem's backward recursion: the value functions'
/// curvature and slope, and the feedback law, per node.
#[derive(Clone, Debug)]
struct Riccati {
    vp: Vec<f64>,
    vs: Vec<f64>,
    kff: Vec<f64>,
    kfb: Vec<f64>,
}

impl Riccati {
    /// The recursion at the controls `u` (states and costates in `path`,
    /// `lam`) for the Hessian plus `mu D`, D the control Hessian's diagonal
    /// `p_n a` (so that unlikely nodes are not damped more than likely ones).
    /// At a pivot `Q_uu` that is not positive (or not finite): the shift that
    /// would lift it to `p_n a`, the largest of its stage's.
    fn solve(
        &mut self,
        problem: &Problem,
        shape: &Shape,
        path: &Path,
        lam: &[f64],
        u: &[f64],
        mu: f64,
    ) -> Result<(), f64> {
        let a = problem.cost.a();
        let c = problem.cost.c();
        let leaves = shape.stage_start[problem.horizon];
        for n in leaves..shape.nodes() {
            self.vp[n] = shape.p[n];
            self.vs[n] = lam[n];
        }
        for k in (0..problem.horizon).rev() {
            // The nodes of a stage depend only on the next stage's: a failing
            // pivot ends the recursion after its whole stage, with the
            // largest shift the stage needs (whatever the nodes' order, so
            // the same on the tree's mirror image).
            let mut needed = None::<f64>;
            for n in shape.stage_start[k]..shape.stage_start[k + 1] {
                let lb = shape.child_sum(n, |ch| lam[ch]);
                let pb = shape.child_sum(n, |ch| self.vp[ch]);
                let sb = shape.child_sum(n, |ch| self.vs[ch]);
                let p = shape.p[n];
                let f1 = path.f1[n];
                let r = p * a;
                let quu = r * (1.0 + mu) + pb;
                if !(quu > 1e-10 * (r + pb.abs())) {
                    // (f64::max ignores a NaN from either side: the same
                    // whatever the order)
                    let shift = -pb / r;
                    needed = Some(needed.map_or(shift, |m| m.max(shift)));
                    continue;
                }
                let qux = pb * f1;
                let qu = r * u[n] + sb;
                self.kff[n] = -qu / quu;
                self.kfb[n] = -qux / quu;
                let hxx = p + path.f2[n] * lb;
                self.vp[n] = hxx + pb * f1 * f1 - qux * qux / quu;
                self.vs[n] = p * (path.x[n] - c) + f1 * sb - qux * qu / quu;
            }
            if let Some(shift) = needed {
                return Err(shift);
            }
        }
        Ok(())
    }
}

/// The costates `lam` of every node and the objective's gradient `grad` at
/// the controls `u` whose states and f0 derivatives are in `path`.
fn costates(
    problem: &Problem,
    shape: &Shape,
    path: &Path,
    u: &[f64],
    lam: &mut [f64],
    grad: &mut [f64],
) {
    let (a, c) = (problem.cost.a(), problem.cost.c());
    let leaves = shape.stage_start[problem.horizon];
    for n in leaves..shape.nodes() {
        lam[n] = shape.p[n] * (path.x[n] - c);
    }
    for n in (0..shape.controls).rev() {
        let lb = shape.child_sum(n, |ch| lam[ch]);
        grad[n] = shape.p[n] * a * u[n] + lb;
        lam[n] = shape.p[n] * (path.x[n] - c) + path.f1[n] * lb;
    }
}

/// The states along the tree for controls `u` from `x0`, with f0's
/// derivatives at the control nodes; returns the objective.
fn forward(problem: &Problem, shape: &Shape, x0: f64, u: &[f64], path: &mut Path) -> f64 {
    let cost = &problem.cost;
    path.x[0] = x0;
    for n in 0..shape.controls {
        let x = path.x[n];
        let (f, f1, f2) = problem.plant.f0_derivs(x);
        path.f1[n] = f1;
        path.f2[n] = f2;
        path.cost[n] = shape.p[n] * cost.stage1(x, u[n]);
        let next = f + u[n];
        for ch in shape.children(n) {
            path.x[ch] = next + shape.w_in[ch];
        }
    }
    for n in shape.controls..shape.nodes() {
        path.cost[n] = shape.p[n] * cost.terminal1(path.x[n]);
    }
    shape.mirrored_sum(problem.horizon + 1, |n| path.cost[n])
}

impl Controller for Tree {
    fn name(&self) -> &'static str {
        "tree"
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        let x = x[0];
        self.stats.calls += 1;
        let init_u = self.init.solve(x);
        if self.robust_horizon == 0 {
            // The tree is the noise-free path: init's problem, init's solution.
            self.residual = 0.0;
            let u0 = init_u[0];
            self.u.copy_from_slice(init_u);
            let j = forward(&self.problem, &self.shape, x, &self.u, &mut self.trial);
            return Decision {
                u: Control::scalar(u0),
                value: Some(j),
            };
        }
        // Newton from every start; the lowest objective at a strict minimum.
        let mut best: Option<(f64, f64)> = None;
        for i in 0..self.starts.len() {
            self.load_start(self.starts[i], x);
            if let Some(j) = self.newton(x) {
                if self.u[0].is_finite() && best.is_none_or(|(b, _)| j < b) {
                    best = Some((j, self.residual));
                    self.best_u.copy_from_slice(&self.u);
                }
            }
        }
        if let Some((_, r)) = best {
            self.u.copy_from_slice(&self.best_u);
            self.residual = r;
        }
        match best.map(|(j, _)| j) {
            Some(j) => Decision {
                u: Control::scalar(self.u[0]),
                value: Some(j),
            },
            None => {
                self.stats.fallbacks += 1;
                let init_u = self.init.controls();
                for k in 0..self.problem.horizon {
                    for n in self.shape.stage_start[k]..self.shape.stage_start[k + 1] {
                        self.u[n] = init_u[k];
                    }
                }
                let j = forward(&self.problem, &self.shape, x, &self.u, &mut self.trial);
                Decision {
                    u: Control::scalar(self.u[0]),
                    value: j.is_finite().then_some(j),
                }
            }
        }
    }

    fn plan(&self) -> Option<&[f64]> {
        Some(self.init.controls())
    }

    fn solution(&self) -> Option<&[f64]> {
        Some(self.node_controls())
    }

    fn fallbacks(&self) -> Fallbacks {
        init_fallbacks(&self.init, self.stats.fallbacks)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::Plant;

    /// The gradient at `u` by the costate recursion of `newton`.
    fn gradient(t: &mut Tree, x0: f64, u: &[f64]) -> Vec<f64> {
        t.u.copy_from_slice(u);
        forward(&t.problem, &t.shape, x0, &t.u, &mut t.path);
        costates(&t.problem, &t.shape, &t.path, &t.u, &mut t.lam, &mut t.grad);
        t.grad.clone()
    }

    /// Gradient against central differences of the objective, and the
    /// Newton direction against central differences of the gradient:
    /// `(H + mu D) d = -g`, D the control Hessian's diagonal `p_n a`.
    #[test]
    fn derivatives_match_finite_differences() {
        for (plant, sigma, x0, r) in [
            (Plant::sine(), 0.2, -1.0, 2),
            (Plant::sine(), 0.3, 0.6, 3),
            (Plant::shifted_sine(), 3.0, 8.0, 2),
        ] {
            let problem = Problem::thesis(plant, sigma).unwrap();
            let opts = ControllerOptions {
                tree_robust_horizon: r,
                ..Default::default()
            };
            let mut t = Tree::new(&problem, &opts);
            let nc = t.shape.controls;
            // Near the solution (where the Hessian is positive definite and the
            // step is Newton's), perturbed per node.
            t.decide(&[x0]);
            assert_eq!(t.stats().fallbacks, 0);
            let u: Vec<f64> = (0..nc)
                .map(|n| t.u[n] + 0.01 * ((n * 7919) % 13) as f64 / 13.0)
                .collect();
            let g = gradient(&mut t, x0, &u);
            let h = 1e-6;
            for i in 0..nc {
                let mut up = u.clone();
                let mut um = u.clone();
                up[i] += h;
                um[i] -= h;
                let jp = forward(&problem, &t.shape, x0, &up, &mut t.trial);
                let jm = forward(&problem, &t.shape, x0, &um, &mut t.trial);
                let fd = (jp - jm) / (2.0 * h);
                assert!((fd - g[i]).abs() < 1e-7, "grad {i}: {} vs {fd}", g[i]);
            }
            let _ = gradient(&mut t, x0, &u);
            let mu = 0.5;
            let ok = t.ric.solve(&problem, &t.shape, &t.path, &t.lam, &t.u, mu);
            assert_eq!(ok, Ok(()), "positive definite near the solution");
            let mut d = vec![0.0; nc];
            let mut dx = vec![0.0; t.shape.nodes()];
            for n in 0..nc {
                d[n] = t.ric.kff[n] + t.ric.kfb[n] * dx[n];
                let dxc = t.path.f1[n] * dx[n] + d[n];
                for ch in t.shape.children(n) {
                    dx[ch] = dxc;
                }
            }
            let eps = 1e-6;
            let up: Vec<f64> = u.iter().zip(&d).map(|(a, b)| a + eps * b).collect();
            let um: Vec<f64> = u.iter().zip(&d).map(|(a, b)| a - eps * b).collect();
            let gp = gradient(&mut t, x0, &up);
            let gm = gradient(&mut t, x0, &um);
            let a = problem.cost.a();
            for i in 0..nc {
                let hd = (gp[i] - gm[i]) / (2.0 * eps) + mu * t.shape.p[i] * a * d[i];
                assert!(
                    (hd + g[i]).abs() < 1e-6 * (1.0 + g[i].abs()),
                    "R={r} mu={mu} node {i}: (H + mu D) d = {hd}, -g = {}",
                    -g[i]
                );
            }
        }
    }
}
