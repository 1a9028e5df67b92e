//! A tree of stages and Newton's method on it: the surrogate of `tree` (a
//! scenario tree), of init's continuation (a chain) and of `moments` (a
//! chain in the space of the moments), all in n dimensions.
//!
//! Every node carries a state `z_n`, every node of stages `0..N-1` a control
//! `u_n` (m entries); a child's state is `F(z_n, u_n) + w_c`. The objective is
//! `sum_n p_n g(z_n, u_n) + sum_leaves p_n gN(z_n)`. The costates `lambda_n =
//! p_n g_z + A_n' sum_c lambda_c` (`p_n gN_z` at a leaf) give the gradient
//! `dJ/du_n = p_n g_u + B_n' sum_c lambda_c`. The Newton step solves the
//! tree's linear-quadratic subproblem with the Lagrangian's Hessian `p_n
//! g'' + sum_i (sum_c lambda_c)_i F_i''` by a backward block Riccati
//! recursion that adds the children's quadratic value functions, O(nodes d^3)
//! per iteration: for a chain this is the stage-structured Newton step of
//! init (acados' and the thesis' recursion with matrices for scalars). Its
//! pivots are those of the reduced Hessian's factorisation (a Cholesky of
//! each `Q_uu`), so a failing one means an indefinite Hessian: the recursion
//! restarts with a shift `mu D` (Levenberg-Marquardt; D the controls' own
//! curvature `p_n diag(R)`).

// Index loops over nodes, states and controls read like the recursions;
// negated comparisons are deliberate: a NaN pivot or slope must fail them.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use super::constrained::{Constrained, StateTerms, Use};
use super::stages::Stages;
use crate::controller::newton::{levenberg, ActiveSet, NewtonStats, Surrogate};
use crate::controller::Decision;
use crate::math::dense;
use crate::vector::Control;

/// The shape of a tree: nodes in stage order, children contiguous.
#[derive(Clone, Debug)]
pub struct Shape {
    /// Nodes of stages 0..N-1 (the ones with a control); leaves follow.
    pub controls: usize,
    /// First node of each stage 0..=N, and the node count after the last.
    pub stage_start: Vec<usize>,
    pub child_first: Vec<usize>,
    pub child_count: Vec<usize>,
    /// The noise added on the transition into each node (nz per node).
    pub w_in: Vec<f64>,
    /// Each node's probability.
    pub p: Vec<f64>,
}

impl Shape {
    /// A chain of `horizon` stages (one child per node, probability 1).
    pub fn chain(horizon: usize, nz: usize) -> Shape {
        Shape {
            controls: horizon,
            stage_start: (0..=horizon + 1).collect(),
            child_first: (1..=horizon).collect(),
            child_count: vec![1; horizon],
            w_in: vec![0.0; (horizon + 1) * nz],
            p: vec![1.0; horizon + 1],
        }
    }

    /// A scenario tree: stages `0..robust` branch into `rule`'s children
    /// (noise vector, conditional probability); later stages have one child,
    /// with no noise or (`hold`) the noise of the branch's last branching.
    pub fn scenarios(
        horizon: usize,
        nz: usize,
        robust: usize,
        rule: &[(Vec<f64>, f64)],
        hold: bool,
    ) -> Shape {
        let r = robust.min(horizon);
        let b = rule.len();
        let mut stage_start = Vec::with_capacity(horizon + 2);
        let (mut count, mut total) = (1usize, 0usize);
        for k in 0..=horizon {
            stage_start.push(total);
            total += count;
            if k < r {
                count *= b;
            }
        }
        stage_start.push(total);
        let controls = stage_start[horizon];
        let mut child_first = vec![0; controls];
        let mut child_count = vec![0; controls];
        let mut w_in = vec![0.0; total * nz];
        let mut p = vec![0.0; total];
        p[0] = 1.0;
        for k in 0..horizon {
            let next = stage_start[k + 1];
            for (j, node) in (stage_start[k]..stage_start[k + 1]).enumerate() {
                if k < r {
                    let first = next + b * j;
                    child_first[node] = first;
                    child_count[node] = b;
                    for (c, (w, q)) in rule.iter().enumerate() {
                        w_in[(first + c) * nz..(first + c + 1) * nz].copy_from_slice(w);
                        p[first + c] = p[node] * q;
                    }
                } else {
                    let child = next + j;
                    child_first[node] = child;
                    child_count[node] = 1;
                    if hold {
                        let (src, dst) = (node * nz, child * nz);
                        for i in 0..nz {
                            w_in[dst + i] = w_in[src + i];
                        }
                    }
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

    pub fn nodes(&self) -> usize {
        self.p.len()
    }

    pub fn horizon(&self) -> usize {
        self.stage_start.len() - 2
    }

    fn children(&self, node: usize) -> std::ops::Range<usize> {
        self.child_first[node]..self.child_first[node] + self.child_count[node]
    }
}

/// Newton's method on a tree of stages: the surrogate and its workspace,
/// every buffer allocated at construction.
#[derive(Clone, Debug)]
pub struct TreeNewton<S: Stages> {
    pub stages: S,
    pub shape: Shape,
    nz: usize,
    m: usize,
    /// The root's state.
    pub z0: Vec<f64>,
    /// Controls (m per control node) and states (nz per node), current and trial.
    pub u: Vec<f64>,
    ut: Vec<f64>,
    pub z: Vec<f64>,
    zt: Vec<f64>,
    du: Vec<f64>,
    pub grad: Vec<f64>,
    /// Per control node: F's Jacobian and second derivatives, the stage
    /// cost's gradient and Hessian; per leaf: the terminal cost's.
    fj: Vec<f64>,
    fh: Vec<f64>,
    cg: Vec<f64>,
    ch: Vec<f64>,
    tg: Vec<f64>,
    th: Vec<f64>,
    lam: Vec<f64>,
    /// The value functions' Hessians and slopes, the feedback law.
    pub v: Vec<f64>,
    s: Vec<f64>,
    kfb: Vec<f64>,
    kff: Vec<f64>,
    dz: Vec<f64>,
    curvature: Vec<f64>,
    /// The controls' box and the entries held on their bound (the active
    /// set of a projected Newton iteration); without bounds every bound
    /// test below is skipped.
    active: ActiveSet,
    /// The state constraints' terms at every node after the root (the
    /// slots are the nodes), where the surrogate has any.
    pub terms: Option<StateTerms>,
    scratch: Scratch,
}

/// Per-node temporaries of the recursion.
#[derive(Clone, Debug)]
struct Scratch {
    vb: Vec<f64>,
    sb: Vec<f64>,
    lb: Vec<f64>,
    q: Vec<f64>,
    qv: Vec<f64>,
    w: Vec<f64>,
    quu: Vec<f64>,
    l: Vec<f64>,
    rhs: Vec<f64>,
    f: Vec<f64>,
}

impl<S: Stages> TreeNewton<S> {
    /// The surrogate of `stages` on `shape`.
    pub fn new(stages: S, shape: Shape) -> TreeNewton<S> {
        let (nz, m) = (stages.nz(), stages.m());
        let d = nz + m;
        let (nodes, controls) = (shape.nodes(), shape.controls);
        let leaves = nodes - controls;
        let mut curvature = vec![0.0; m];
        stages.control_curvature(&mut curvature);
        TreeNewton {
            nz,
            m,
            z0: vec![0.0; nz],
            u: vec![0.0; controls * m],
            ut: vec![0.0; controls * m],
            z: vec![0.0; nodes * nz],
            zt: vec![0.0; nodes * nz],
            du: vec![0.0; controls * m],
            grad: vec![0.0; controls * m],
            fj: vec![0.0; controls * nz * d],
            fh: vec![0.0; controls * nz * d * d],
            cg: vec![0.0; controls * d],
            ch: vec![0.0; controls * d * d],
            tg: vec![0.0; leaves * nz],
            th: vec![0.0; leaves * nz * nz],
            lam: vec![0.0; nodes * nz],
            v: vec![0.0; nodes * nz * nz],
            s: vec![0.0; nodes * nz],
            kfb: vec![0.0; controls * m * nz],
            kff: vec![0.0; controls * m],
            dz: vec![0.0; nodes * nz],
            curvature,
            active: ActiveSet::new(&crate::problem::Bounds::none(m), controls * m),
            terms: None,
            scratch: Scratch {
                vb: vec![0.0; nz * nz],
                sb: vec![0.0; nz],
                lb: vec![0.0; nz],
                q: vec![0.0; d * d],
                qv: vec![0.0; d],
                w: vec![0.0; nz * d],
                quu: vec![0.0; m * m],
                l: vec![0.0; m * m],
                rhs: vec![0.0; m * (nz + 1)],
                f: vec![0.0; nz],
            },
            stages,
            shape,
        }
    }

    /// The same surrogate with every control held in `bounds` (m intervals):
    /// a projected Newton iteration (docs/ALGORITHMS.md#bounds-on-the-controls).
    pub fn with_bounds(mut self, bounds: &crate::problem::Bounds) -> TreeNewton<S> {
        self.active = ActiveSet::new(bounds, self.active.len());
        self
    }

    /// The same surrogate with `problem`'s state constraints as `usage`
    /// takes them, at every node after the root.
    pub fn with_constraints(
        mut self,
        problem: &crate::problem::Problem,
        usage: Use,
    ) -> TreeNewton<S> {
        self.terms = StateTerms::new(problem, usage, self.shape.nodes());
        self
    }

    /// After Newton from one start returned `j` (a strict minimum, or
    /// `None`): keeps the current controls in `best_u` if their first stage
    /// is finite and `j` is below `best`; whether it did.
    pub fn keep_if_best(&self, j: Option<f64>, best: &mut Option<f64>, best_u: &mut [f64]) -> bool {
        let Some(j) = j else {
            return false;
        };
        let finite = self.u[..self.m].iter().all(|u| u.is_finite());
        if finite && best.is_none_or(|b| j < b) {
            *best = Some(j);
            best_u.copy_from_slice(&self.u);
            return true;
        }
        false
    }

    /// The decision of a call whose starts gave `result` (the controls of
    /// the best one current): its first control and objective, or where no
    /// start reached a strict minimum `fallback` (init's plan, open loop)
    /// with its objective, counted in `stats.fallbacks`.
    pub fn decision(
        &mut self,
        result: Option<f64>,
        fallback: &[f64],
        stats: &mut NewtonStats,
    ) -> Decision {
        let value = match result {
            Some(j) => Some(j),
            None => {
                stats.fallbacks += 1;
                self.set_open_loop(fallback);
                // The objective of the fallback plan itself: without the
                // failed loop's multipliers, with the soft constraints'
                // exact penalty.
                let terms = self.terms.take();
                let mut j = self.start();
                if let Some(t) = &terms {
                    let nz = self.nz;
                    for n in 1..self.shape.nodes() {
                        j += self.shape.p[n] * t.exact_value(n, &self.z[n * nz..(n + 1) * nz]);
                    }
                }
                self.terms = terms;
                j.is_finite().then_some(j)
            }
        };
        Decision {
            u: Control::from_slice(&self.u[..self.m]),
            value,
        }
    }

    /// Sets every control node's controls to `plan[k]` of its stage (m per
    /// stage), the start of a solve.
    pub fn set_open_loop(&mut self, plan: &[f64]) {
        let m = self.m;
        for k in 0..self.shape.horizon() {
            for n in self.shape.stage_start[k]..self.shape.stage_start[k + 1] {
                self.u[n * m..(n + 1) * m].copy_from_slice(&plan[k * m..(k + 1) * m]);
            }
        }
        self.active.project(&mut self.u);
    }

    /// The objective at controls `u` from `z0`, the states into `z`.
    fn forward(&self, u: &[f64], z: &mut [f64]) -> f64 {
        let (nz, m) = (self.nz, self.m);
        let sh = &self.shape;
        z[..nz].copy_from_slice(&self.z0);
        let mut f = [0.0; 64];
        let mut j = 0.0;
        for n in 0..sh.controls {
            let (zn, un) = (&z[n * nz..(n + 1) * nz], &u[n * m..(n + 1) * m]);
            j += sh.p[n] * self.stages.stage_value(zn, un);
            self.stages.step(zn, un, &mut f[..nz]);
            for c in sh.children(n) {
                for i in 0..nz {
                    z[c * nz + i] = f[i] + sh.w_in[c * nz + i];
                }
            }
        }
        for n in sh.controls..sh.nodes() {
            j += sh.p[n] * self.stages.terminal_value(&z[n * nz..(n + 1) * nz]);
        }
        if let Some(t) = &self.terms {
            for n in 1..sh.nodes() {
                j += sh.p[n] * t.value(n, &z[n * nz..(n + 1) * nz]);
            }
        }
        j
    }

    /// The objective at the current controls (states into the current buffer).
    pub fn objective(&mut self) -> f64 {
        let mut z = std::mem::take(&mut self.z);
        let j = self.forward(&self.u, &mut z);
        self.z = z;
        j
    }

    /// The backward recursion with the shift `mu`; at a failing pivot, the
    /// shift that would make its stage's `Q_uu` diagonally dominant by the
    /// controls' own curvature (the largest of the stage's).
    pub fn riccati(&mut self, mu: f64) -> Result<(), f64> {
        let (nz, m) = (self.nz, self.m);
        let d = nz + m;
        let sh = &self.shape;
        let sc = &mut self.scratch;
        for n in sh.controls..sh.nodes() {
            let leaf = n - sh.controls;
            let p = sh.p[n];
            for i in 0..nz * nz {
                self.v[n * nz * nz + i] = p * self.th[leaf * nz * nz + i];
            }
            for i in 0..nz {
                self.s[n * nz + i] = p * self.tg[leaf * nz + i];
            }
        }
        for k in (0..sh.horizon()).rev() {
            let mut needed = None::<f64>;
            for n in sh.stage_start[k]..sh.stage_start[k + 1] {
                let p = sh.p[n];
                for v in sc
                    .vb
                    .iter_mut()
                    .chain(sc.sb.iter_mut())
                    .chain(sc.lb.iter_mut())
                {
                    *v = 0.0;
                }
                for c in sh.children(n) {
                    for i in 0..nz * nz {
                        sc.vb[i] += self.v[c * nz * nz + i];
                    }
                    for i in 0..nz {
                        sc.sb[i] += self.s[c * nz + i];
                        sc.lb[i] += self.lam[c * nz + i];
                    }
                }
                let jac = &self.fj[n * nz * d..(n + 1) * nz * d];
                let hess = &self.fh[n * nz * d * d..(n + 1) * nz * d * d];
                // Q = p g'' + sum_i lb_i F_i'' + [A B]' Vb [A B];  q = p g' + [A B]' sb.
                for a in 0..d * d {
                    let mut v = p * self.ch[n * d * d + a];
                    for i in 0..nz {
                        v += sc.lb[i] * hess[i * d * d + a];
                    }
                    sc.q[a] = v;
                }
                for i in 0..nz {
                    for b in 0..d {
                        let mut v = 0.0;
                        for j in 0..nz {
                            v += sc.vb[i * nz + j] * jac[j * d + b];
                        }
                        sc.w[i * d + b] = v;
                    }
                }
                for a in 0..d {
                    for b in 0..d {
                        let mut v = 0.0;
                        for i in 0..nz {
                            v += jac[i * d + a] * sc.w[i * d + b];
                        }
                        sc.q[a * d + b] += v;
                    }
                    let mut v = p * self.cg[n * d + a];
                    for i in 0..nz {
                        v += jac[i * d + a] * sc.sb[i];
                    }
                    sc.qv[a] = v;
                }
                // Symmetric to rounding by construction; make it exact.
                for a in 0..d {
                    for b in 0..a {
                        let v = 0.5 * (sc.q[a * d + b] + sc.q[b * d + a]);
                        sc.q[a * d + b] = v;
                        sc.q[b * d + a] = v;
                    }
                }
                for i in 0..m {
                    for j in 0..m {
                        sc.quu[i * m + j] = sc.q[(nz + i) * d + nz + j];
                    }
                    sc.quu[i * m + i] += mu * p * self.curvature[i];
                }
                if self.active.is_bounded() {
                    // A held control leaves the subproblem: its row and column
                    // become the identity's, its step is zero (below), and the
                    // value function is that of the free controls.
                    for i in (0..m).filter(|&i| self.active.is_held(n * m + i)) {
                        for j in 0..m {
                            sc.quu[i * m + j] = 0.0;
                            sc.quu[j * m + i] = 0.0;
                        }
                        sc.quu[i * m + i] = p * self.curvature[i];
                    }
                }
                if dense::cholesky(&sc.quu, m, &mut sc.l).is_none() {
                    // Gershgorin: this shift makes every row dominant by p D_ii.
                    let mut shift = 0.0_f64;
                    for i in 0..m {
                        let off: f64 = (0..m)
                            .filter(|&j| j != i)
                            .map(|j| sc.quu[i * m + j].abs())
                            .sum();
                        let dii = p * self.curvature[i];
                        shift = shift.max((off - sc.q[(nz + i) * d + nz + i]) / dii + 1.0);
                    }
                    needed = Some(needed.map_or(shift, |s| s.max(shift)));
                    continue;
                }
                // K = -Quu^-1 Quz (m x nz), k = -Quu^-1 qu: one solve per column.
                for col in 0..=nz {
                    for i in 0..m {
                        sc.rhs[i] = if col < nz {
                            -sc.q[(nz + i) * d + col]
                        } else {
                            -sc.qv[nz + i]
                        };
                        if self.active.is_held(n * m + i) {
                            sc.rhs[i] = 0.0;
                        }
                    }
                    dense::cholesky_solve(&sc.l, m, &mut sc.rhs[..m]);
                    for i in 0..m {
                        if col < nz {
                            self.kfb[(n * m + i) * nz + col] = sc.rhs[i];
                        } else {
                            self.kff[n * m + i] = sc.rhs[i];
                        }
                    }
                }
                // V = Qzz + Quz' K, s = qz + Quz' k.
                for a in 0..nz {
                    for b in 0..nz {
                        let mut v = sc.q[a * d + b];
                        for i in 0..m {
                            v += sc.q[(nz + i) * d + a] * self.kfb[(n * m + i) * nz + b];
                        }
                        self.v[n * nz * nz + a * nz + b] = v;
                    }
                    let mut v = sc.qv[a];
                    for i in 0..m {
                        v += sc.q[(nz + i) * d + a] * self.kff[n * m + i];
                    }
                    self.s[n * nz + a] = v;
                }
                for a in 0..nz {
                    for b in 0..a {
                        let i = n * nz * nz;
                        let v = 0.5 * (self.v[i + a * nz + b] + self.v[i + b * nz + a]);
                        self.v[i + a * nz + b] = v;
                        self.v[i + b * nz + a] = v;
                    }
                }
            }
            if let Some(shift) = needed {
                return Err(shift);
            }
        }
        Ok(())
    }

    /// The value function's Hessian at node `n` after [`TreeNewton::riccati`].
    pub fn value_hessian(&self, n: usize) -> &[f64] {
        &self.v[n * self.nz * self.nz..(n + 1) * self.nz * self.nz]
    }
}

impl<S: Stages> Surrogate for TreeNewton<S> {
    fn start(&mut self) -> f64 {
        // Every iterate lies in the box, the first too (a predictor or a
        // start may lie outside).
        self.active.project(&mut self.u);
        self.objective()
    }

    fn gradient(&mut self) -> f64 {
        let (nz, m) = (self.nz, self.m);
        let d = nz + m;
        let sh = &self.shape;
        for n in 0..sh.controls {
            let (zn, un) = (&self.z[n * nz..(n + 1) * nz], &self.u[n * m..(n + 1) * m]);
            self.stages.derivs(
                zn,
                un,
                &mut self.scratch.f,
                &mut self.fj[n * nz * d..(n + 1) * nz * d],
                &mut self.fh[n * nz * d * d..(n + 1) * nz * d * d],
            );
            self.stages.stage_derivs(
                zn,
                un,
                &mut self.cg[n * d..(n + 1) * d],
                &mut self.ch[n * d * d..(n + 1) * d * d],
            );
            if let (Some(t), true) = (&self.terms, n > 0) {
                t.add_derivs(
                    n,
                    zn,
                    &mut self.cg[n * d..(n + 1) * d],
                    &mut self.ch[n * d * d..(n + 1) * d * d],
                    d,
                );
            }
        }
        for n in sh.controls..sh.nodes() {
            let leaf = n - sh.controls;
            self.stages.terminal_derivs(
                &self.z[n * nz..(n + 1) * nz],
                &mut self.tg[leaf * nz..(leaf + 1) * nz],
                &mut self.th[leaf * nz * nz..(leaf + 1) * nz * nz],
            );
            if let Some(t) = &self.terms {
                t.add_derivs(
                    n,
                    &self.z[n * nz..(n + 1) * nz],
                    &mut self.tg[leaf * nz..(leaf + 1) * nz],
                    &mut self.th[leaf * nz * nz..(leaf + 1) * nz * nz],
                    nz,
                );
            }
            for i in 0..nz {
                self.lam[n * nz + i] = sh.p[n] * self.tg[leaf * nz + i];
            }
        }
        let lb = &mut self.scratch.lb;
        for n in (0..sh.controls).rev() {
            for v in lb.iter_mut() {
                *v = 0.0;
            }
            for c in sh.children(n) {
                for i in 0..nz {
                    lb[i] += self.lam[c * nz + i];
                }
            }
            let jac = &self.fj[n * nz * d..(n + 1) * nz * d];
            let p = sh.p[n];
            for a in 0..d {
                let mut v = p * self.cg[n * d + a];
                for i in 0..nz {
                    v += jac[i * d + a] * lb[i];
                }
                if a < nz {
                    self.lam[n * nz + a] = v;
                } else {
                    self.grad[n * m + a - nz] = v;
                }
            }
        }
        self.active.residual(&self.u, &self.grad)
    }

    fn is_minimum(&mut self) -> bool {
        self.riccati(0.0).is_ok()
    }

    fn direction(&mut self, mu: &mut f64, stats: &mut NewtonStats) -> Option<f64> {
        if !levenberg(mu, stats, |mu| self.riccati(mu)) {
            return None;
        }
        let mut slope = self.newton_step();
        if self.active.is_bounded() {
            // A free control on its bound whose step leaves the box joins the
            // held ones, and the step is taken again without it (the reduced
            // Hessian stays positive definite: a principal submatrix).
            for _ in 0..self.active.len() {
                if !self.active.hold_leaving(&self.u, &self.du) {
                    break;
                }
                if self.riccati(*mu).is_err() {
                    return None;
                }
                slope = self.newton_step();
            }
        }
        Some(slope)
    }

    fn steepest(&mut self) -> f64 {
        let m = self.m;
        let mut slope = 0.0;
        for n in 0..self.shape.controls {
            for i in 0..m {
                let k = n * m + i;
                let mut du = -self.grad[k] / (self.shape.p[n] * self.curvature[i]);
                if self.active.blocks(k, self.u[k], du) {
                    du = 0.0;
                }
                self.du[k] = du;
                slope += self.grad[k] * du;
            }
        }
        slope
    }

    fn trial(&mut self, t: f64) -> f64 {
        for i in 0..self.u.len() {
            self.ut[i] = self.u[i] + t * self.du[i];
        }
        self.active.project(&mut self.ut);
        let mut zt = std::mem::take(&mut self.zt);
        let j = self.forward(&self.ut, &mut zt);
        self.zt = zt;
        j
    }

    fn accept(&mut self) {
        std::mem::swap(&mut self.u, &mut self.ut);
        std::mem::swap(&mut self.z, &mut self.zt);
    }
}

impl<S: Stages> Constrained for TreeNewton<S> {
    fn terms(&mut self) -> Option<&mut StateTerms> {
        self.terms.as_mut()
    }

    fn update_terms(&mut self) -> f64 {
        let nz = self.nz;
        let Some(t) = self.terms.as_mut() else {
            return 0.0;
        };
        let mut r = 0.0_f64;
        for n in 1..self.shape.nodes() {
            let zn = &self.z[n * nz..(n + 1) * nz];
            r = r.max(t.set_backoff(n, zn)).max(t.update(n, zn));
        }
        r
    }
}

impl<S: Stages> TreeNewton<S> {
    /// Whether a soft constraint is violated at some node after the root of
    /// the current states (init's test for a constrained solve).
    pub fn violates(&self) -> bool {
        let nz = self.nz;
        self.terms.as_ref().is_some_and(|t| {
            (1..self.shape.nodes()).any(|n| t.violated(n, &self.z[n * nz..(n + 1) * nz]))
        })
    }

    /// The Newton step from the feedback law of the last recursion, into
    /// `du`; its directional derivative.
    fn newton_step(&mut self) -> f64 {
        let (nz, m) = (self.nz, self.m);
        let d = nz + m;
        let sh = &self.shape;
        for v in self.dz[..nz].iter_mut() {
            *v = 0.0;
        }
        let mut slope = 0.0;
        let mut next = [0.0; 64];
        for n in 0..sh.controls {
            for i in 0..m {
                let mut v = self.kff[n * m + i];
                for j in 0..nz {
                    v += self.kfb[(n * m + i) * nz + j] * self.dz[n * nz + j];
                }
                self.du[n * m + i] = v;
                slope += self.grad[n * m + i] * v;
            }
            let jac = &self.fj[n * nz * d..(n + 1) * nz * d];
            for i in 0..nz {
                let mut v = 0.0;
                for j in 0..nz {
                    v += jac[i * d + j] * self.dz[n * nz + j];
                }
                for j in 0..m {
                    v += jac[i * d + nz + j] * self.du[n * m + j];
                }
                next[i] = v;
            }
            for c in sh.children(n) {
                self.dz[c * nz..(c + 1) * nz].copy_from_slice(&next[..nz]);
            }
        }
        slope
    }
}
