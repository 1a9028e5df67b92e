//! The backward recursion of each grid method on the adaptive grid (module
//! docs of [`super`]).

// Index loops read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use super::layout::Layout;
use super::{Method, StageNd};
use crate::controller::better;
use crate::controller::grid::{EXT_POINTS, INIT_POINTS};
use crate::controller::opt_nd::Frame;
use crate::controller::opt_nd::Objective;
use crate::controller::opt_nd::{FitScratch, Knots, TensorSpline};
use crate::controller::spline::SCALED_ALPHA;
use crate::controller::ExpectationRule;
use crate::math::gauss;
use crate::math::spline::CubicSpline;
use crate::problem::Problem;

/// Knots of a line search at most.
const LINE_KNOTS: usize = 13;
/// A candidate whose successor lies this close to its target (in noise
/// standard deviations, per axis) takes the target's expectation.
const HIT: f64 = 1e-9;

/// The working memory of one grid controller (sized once).
#[derive(Clone, Debug)]
pub struct Work {
    method: Method,
    n: usize,
    m: usize,
    /// Per stage: its grid, and `J_k` once computed.
    views: Vec<StageNd>,
    scratch: FitScratch,
    line: CubicSpline,
    /// First-pass expectations (the exact rule).
    pass: Vec<f64>,
    /// The candidate successors of the stage (grid coordinates) and the
    /// expectation of `J_{k+1}` at each.
    targets: Vec<[f64; 2]>,
    target_e: Vec<f64>,
    /// Per axis, the index range of dp202's lattice inside `G_{k+1}^init`.
    ranges: [(usize, usize); 2],
    /// `Q_{k+1}` and, for the unscented rules, `J_{k+1}` (spline family).
    q: Option<TensorSpline<Knots>>,
    j: Option<TensorSpline<Knots>>,
    /// A line search's knots per control.
    knots: [Vec<f64>; 2],
    /// Candidate controls of one state; values along a line search.
    cands: Vec<[f64; 2]>,
    vals: Vec<f64>,
    /// The candidates a discrete minimum compares.
    picked: Vec<usize>,
    masses: [Vec<f64>; 2],
    /// dp202: per axis the cell masses seen from each target (rows).
    rows: [Vec<f64>; 2],
    /// The stage the targets belong to.
    k_next: usize,
}

impl Work {
    pub fn new(problem: &Problem, method: Method) -> Work {
        let (n, m) = (problem.states(), problem.controls());
        // Sized for the largest stage, so that no call after the first
        // allocates: a lattice of `side^n` states, as many targets.
        let side = match method {
            Method::Dp202 { points } => points,
            _ => EXT_POINTS,
        };
        let cap = side.pow(n as u32);
        let views = (0..=problem.horizon)
            .map(|k| StageNd {
                k,
                init: vec![Vec::with_capacity(INIT_POINTS); n],
                axes: vec![Vec::with_capacity(side); n],
                values: Vec::with_capacity(cap),
            })
            .collect();
        Work {
            method,
            n,
            m,
            views,
            scratch: FitScratch::default(),
            line: CubicSpline::with_capacity(EXT_POINTS),
            pass: Vec::with_capacity(cap),
            targets: Vec::with_capacity(cap),
            target_e: Vec::with_capacity(cap),
            ranges: [(0, 0); 2],
            q: None,
            j: None,
            knots: [Vec::with_capacity(cap), Vec::with_capacity(cap)],
            cands: Vec::with_capacity(cap),
            vals: Vec::with_capacity(cap),
            picked: Vec::with_capacity(cap),
            masses: [Vec::with_capacity(side), Vec::with_capacity(side)],
            rows: [
                Vec::with_capacity(side * side),
                Vec::with_capacity(side * side),
            ],
            k_next: 0,
        }
    }

    pub fn views(&self) -> &[StageNd] {
        &self.views
    }

    /// The recursion from the measured state `x0`: the control and `J_0`;
    /// `None` on numerical failure (a spline that cannot be fitted, a
    /// value that is not finite).
    pub fn dynamic_programming(
        &mut self,
        problem: &Problem,
        layout: &Layout,
        x0: &[f64],
        plan: &[f64],
    ) -> Option<([f64; 2], f64)> {
        let (n, m, horizon) = (self.n, self.m, problem.horizon);
        let frame = *layout.frame();
        for k in 0..=horizon {
            self.lay_out(layout, k, x0);
        }
        let last = &mut self.views[horizon];
        let mut values = std::mem::take(&mut last.values);
        for_lattice(&last.axes, n, |y| {
            let x = to_state(&frame, y);
            values.push(problem.with_penalty(problem.cost.terminal(&x[..n]), &x[..n]));
        });
        self.views[horizon].values = values;
        for k in (0..horizon).rev() {
            self.expectations(layout, k + 1)?;
            let ubar = &plan[k * m..(k + 1) * m];
            let mut values = std::mem::take(&mut self.views[k].values);
            let axes = std::mem::take(&mut self.views[k].axes);
            let mut failed = false;
            let mut first = ([0.0; 2], f64::NAN);
            for_lattice(&axes, n, |y| {
                if failed {
                    return;
                }
                let x = if k == 0 {
                    let mut x = [0.0; 2];
                    x[..n].copy_from_slice(x0);
                    x
                } else {
                    to_state(&frame, y)
                };
                let Some((u, v)) = self.minimise_at(problem, &frame, &x[..n], ubar) else {
                    failed = true;
                    return;
                };
                let v = problem.with_penalty(v, &x[..n]);
                if !(v.is_finite() && u[..m].iter().all(|u| u.is_finite())) {
                    failed = true;
                    return;
                }
                values.push(v);
                first = (u, v);
            });
            self.views[k].values = values;
            self.views[k].axes = axes;
            if failed {
                return None;
            }
            if k == 0 {
                return Some(first);
            }
        }
        None
    }

    /// Stage k's grid for display and for the recursion: `G_k^init`, the
    /// states (`G_k^ext`, dp202's lattice over its range, or at k = 0 the
    /// measured state), no values yet.
    fn lay_out(&mut self, layout: &Layout, k: usize, x0: &[f64]) {
        let n = self.n;
        let method = self.method;
        let view = &mut self.views[k];
        view.init.resize(n, Vec::new());
        view.axes.resize(n, Vec::new());
        view.values.clear();
        let mut y0 = [0.0; 2];
        layout.frame().to_grid(x0, &mut y0);
        for a in 0..n {
            view.init[a].clear();
            view.init[a].extend_from_slice(layout.init(k, a));
            let axis = &mut view.axes[a];
            axis.clear();
            let ext = layout.ext(k, a);
            match method {
                _ if k == 0 => axis.push(y0[a]),
                Method::Dp202 { points } => {
                    let (lo, hi) = (ext[0], ext[EXT_POINTS - 1]);
                    let h = (hi - lo) / (points - 1) as f64;
                    axis.extend((0..points).map(|i| lo + h * i as f64));
                }
                _ => axis.extend_from_slice(ext),
            }
        }
    }

    /// The candidate successors of stage `k` (grid coordinates), the
    /// expectation of `J_k` at each and, for the spline family, `Q_k`.
    fn expectations(&mut self, layout: &Layout, k: usize) -> Option<()> {
        let n = self.n;
        let std = *layout.frame();
        let std = std.std();
        self.targets.clear();
        self.target_e.clear();
        self.k_next = k;
        match self.method {
            Method::Dp202 { .. } => {
                let mut axes: [&[f64]; 2] = [&[], &[]];
                for a in 0..n {
                    let pts = &self.views[k].axes[a];
                    let init = layout.init(k, a);
                    let (slo, shi) = (init[0], init[INIT_POINTS - 1]);
                    let eps = 1e-9 * (pts[1] - pts[0]);
                    let lo = pts.iter().position(|&s| s >= slo - eps)?;
                    let hi = pts.iter().rposition(|&s| s <= shi + eps)?;
                    if lo > hi {
                        return None;
                    }
                    self.ranges[a] = (lo, hi);
                    axes[a] = &pts[lo..=hi];
                }
                let targets = &mut self.targets;
                for_lattice(&axes[..n], n, |y| targets.push(y));
                self.lattice_expectations(k, std);
            }
            Method::Dp11 => {
                let init: [&[f64]; 2] = [layout.init(k, 0), layout.init(k, n - 1)];
                let targets = &mut self.targets;
                for_lattice(&init[..n], n, |y| targets.push(y));
                for j in 0..self.targets.len() {
                    let y = self.targets[j];
                    let e = self.expect_at(k, std, &y);
                    self.target_e.push(e);
                }
            }
            Method::Spline(rule) => {
                let init: [&[f64]; 2] = [layout.init(k, 0), layout.init(k, n - 1)];
                let targets = &mut self.targets;
                for_lattice(&init[..n], n, |y| targets.push(y));
                let ext = [
                    Knots::new(layout.ext(k, 0)).ok()?,
                    Knots::new(layout.ext(k, n - 1)).ok()?,
                ];
                match rule {
                    ExpectationRule::Exact => self.exact_expectations(layout, k, std)?,
                    _ => {
                        let j = self.j.get_or_insert_with(TensorSpline::empty);
                        j.refit(&ext[..n], &self.views[k].values, &mut self.scratch)
                            .ok()?;
                        let nk = 3.0;
                        let kap = nk - n as f64;
                        let (scale, w0, wi) = if rule == ExpectationRule::ScaledUnscented {
                            let a2 = SCALED_ALPHA * SCALED_ALPHA;
                            let (o0, oi) = (kap / nk, 0.5 / nk);
                            (SCALED_ALPHA, (o0 + a2 - 1.0) / a2, oi / a2)
                        } else {
                            (1.0, kap / nk, 0.5 / nk)
                        };
                        for t in 0..self.targets.len() {
                            let s = self.targets[t];
                            let mut e = w0 * j.value(&s[..n]).0;
                            for a in 0..n {
                                let spread = scale * (nk * std[a] * std[a]).sqrt();
                                for sign in [-1.0, 1.0] {
                                    let mut p = s;
                                    p[a] += sign * spread;
                                    e += wi * j.value(&p[..n]).0;
                                }
                            }
                            self.target_e.push(e);
                        }
                    }
                }
                if !self.target_e.iter().all(|e| e.is_finite()) {
                    return None;
                }
                let init = [
                    Knots::new(layout.init(k, 0)).ok()?,
                    Knots::new(layout.init(k, n - 1)).ok()?,
                ];
                let q = self.q.get_or_insert_with(TensorSpline::empty);
                q.refit(&init[..n], &self.target_e, &mut self.scratch)
                    .ok()?;
            }
        }
        self.target_e.iter().all(|e| e.is_finite()).then_some(())
    }

    /// The exact expectation of the tensor spline of `J_k` over the range
    /// of `G_k^ext` at the 7^n successors: along the last axis for every
    /// line, then along axis 0 of those (the integral of a tensor spline
    /// against a product density factorises).
    fn exact_expectations(&mut self, layout: &Layout, k: usize, std: &[f64]) -> Option<()> {
        let n = self.n;
        let values = &self.views[k].values;
        let last = n - 1;
        let ext_l = layout.ext(k, last);
        let init_l = layout.init(k, last);
        let lines = values.len() / EXT_POINTS;
        self.pass.clear();
        for i in 0..lines {
            self.line
                .fit(ext_l, &values[i * EXT_POINTS..(i + 1) * EXT_POINTS])
                .ok()?;
            for &s in init_l {
                self.pass.push(self.line.gaussian_integral(
                    s,
                    std[last],
                    ext_l[0],
                    ext_l[EXT_POINTS - 1],
                ));
            }
        }
        if n == 1 {
            self.target_e.extend_from_slice(&self.pass);
            return Some(());
        }
        let (ext0, init0) = (layout.ext(k, 0), layout.init(k, 0));
        let mut col = [0.0; EXT_POINTS];
        let mut out = [[0.0; INIT_POINTS]; INIT_POINTS];
        for j1 in 0..INIT_POINTS {
            for i0 in 0..EXT_POINTS {
                col[i0] = self.pass[i0 * INIT_POINTS + j1];
            }
            self.line.fit(ext0, &col).ok()?;
            for (j0, &s) in init0.iter().enumerate() {
                out[j0][j1] = self
                    .line
                    .gaussian_integral(s, std[0], ext0[0], ext0[EXT_POINTS - 1]);
            }
        }
        self.target_e.extend(out.iter().flatten());
        Some(())
    }

    /// dp202: the expectation at the lattice points inside `G_k^init`: the
    /// cell masses of each axis seen from each target, applied axis by axis.
    fn lattice_expectations(&mut self, k: usize, std: &[f64]) {
        let n = self.n;
        let view = &self.views[k];
        for a in 0..n {
            let pts = &view.axes[a];
            let (lo, hi) = self.ranges[a];
            let p = pts.len();
            self.rows[a].clear();
            self.rows[a].resize((hi - lo + 1) * p, 0.0);
            for j in lo..=hi {
                let r = (j - lo) * p;
                gauss::cell_masses(pts, pts[j], std[a], &mut self.rows[a][r..r + p]);
            }
        }
        let values = &view.values;
        if n == 1 {
            let p = view.axes[0].len();
            for r in self.rows[0].chunks(p) {
                self.target_e
                    .push(r.iter().zip(values).map(|(m, v)| m * v).sum());
            }
            return;
        }
        let (p0, p1) = (view.axes[0].len(), view.axes[1].len());
        let n1 = self.ranges[1].1 - self.ranges[1].0 + 1;
        // Along axis 1: pass[l0 * n1 + j1].
        self.pass.clear();
        for l0 in 0..p0 {
            let line = &values[l0 * p1..(l0 + 1) * p1];
            for r in self.rows[1].chunks(p1) {
                self.pass.push(r.iter().zip(line).map(|(m, v)| m * v).sum());
            }
        }
        for r in self.rows[0].chunks(p0) {
            for j1 in 0..n1 {
                let mut e = 0.0;
                for l0 in 0..p0 {
                    e += r[l0] * self.pass[l0 * n1 + j1];
                }
                self.target_e.push(e);
            }
        }
    }

    /// The expectation of `J_k` (known at stage k's states) at a successor
    /// `y` off the candidate targets: the sum over the cells, axis by axis.
    fn expect_at(&mut self, k: usize, std: &[f64], y: &[f64; 2]) -> f64 {
        let n = self.n;
        let view = &self.views[k];
        for a in 0..n {
            let pts = &view.axes[a];
            self.masses[a].resize(pts.len(), 0.0);
            gauss::cell_masses(pts, y[a], std[a], &mut self.masses[a]);
        }
        let values = &view.values;
        if n == 1 {
            return self.masses[0].iter().zip(values).map(|(m, v)| m * v).sum();
        }
        let p1 = view.axes[1].len();
        let mut e = 0.0;
        for (l0, m0) in self.masses[0].iter().enumerate() {
            if *m0 == 0.0 {
                continue;
            }
            let line = &values[l0 * p1..(l0 + 1) * p1];
            let s: f64 = self.masses[1].iter().zip(line).map(|(m, v)| m * v).sum();
            e += m0 * s;
        }
        e
    }

    /// The candidate controls of state `x` for the stage's targets, by the
    /// plant linearised at `(x, ubar)`: `false` where the linearisation
    /// does not determine them (a singular input matrix).
    fn candidates(&mut self, problem: &Problem, frame: &Frame, x: &[f64], ubar: &[f64]) -> bool {
        let Some(lin) = Linearised::new(problem, frame, x, ubar) else {
            return false;
        };
        self.cands.clear();
        self.cands
            .extend(self.targets.iter().map(|t| lin.control(t)));
        true
    }

    /// The stage's minimum at state `x`: `(u, value)`.
    fn minimise_at(
        &mut self,
        problem: &Problem,
        frame: &Frame,
        x: &[f64],
        ubar: &[f64],
    ) -> Option<([f64; 2], f64)> {
        if !self.candidates(problem, frame, x, ubar) {
            return None;
        }
        match self.method {
            Method::Spline(_) => self.continuous_minimum(problem, frame, x),
            _ => self.discrete_minimum(problem, frame, x),
        }
    }

    /// dp11, dp202: the best candidate (within the bounds; where none is,
    /// the first candidate clamped onto them), its expectation at its own
    /// successor.
    fn discrete_minimum(
        &mut self,
        problem: &Problem,
        frame: &Frame,
        x: &[f64],
    ) -> Option<([f64; 2], f64)> {
        let (n, m) = (self.n, self.m);
        let bounds = &problem.bounds;
        let std = frame.std();
        let k_next = self.k_next;
        // With fewer controls than states the candidates' controls lie on a
        // line, many close together: as many as the lattice has points per
        // axis are kept, evenly by rank.
        self.picked.clear();
        self.picked.extend(0..self.cands.len());
        if m < n {
            let cands = &self.cands;
            self.picked
                .sort_by(|&a, &b| cands[a][0].total_cmp(&cands[b][0]).then(a.cmp(&b)));
            self.picked.dedup_by(|a, b| cands[*a][0] == cands[*b][0]);
            let most = match self.method {
                Method::Dp202 { points } => points,
                _ => LINE_KNOTS,
            };
            let len = self.picked.len();
            if len > most {
                for i in 0..most {
                    self.picked[i] = self.picked[i * (len - 1) / (most - 1)];
                }
                self.picked.truncate(most);
            }
        }
        let inside = !bounds.is_none()
            && self
                .picked
                .iter()
                .any(|&j| bounds.contains(&self.cands[j][..m]));
        let mut best = (f64::INFINITY, [f64::NAN; 2]);
        for p in 0..self.picked.len() {
            let j = self.picked[p];
            let mut u = self.cands[j];
            if !bounds.is_none() && !bounds.contains(&u[..m]) {
                if inside || p > 0 {
                    continue;
                }
                bounds.clamp(&mut u[..m]);
            }
            let mut s = [0.0; 2];
            problem.plant.step(x, &u[..m], &mut s[..n]);
            let mut y = [0.0; 2];
            frame.to_grid(&s, &mut y);
            let t = self.targets[j];
            let hit = (0..n).all(|a| (y[a] - t[a]).abs() <= HIT * std[a]);
            let e = if hit {
                self.target_e[j]
            } else {
                self.expect_at(k_next, std, &y)
            };
            let v = problem.cost.stage(x, &u[..m]) + e;
            let wins = if m == 1 {
                better(v, u[0], best.0, best.1[0]) || best.1[0].is_nan()
            } else {
                let norm = |u: &[f64; 2]| u[0] * u[0] + u[1] * u[1];
                v < best.0 || (v == best.0 && norm(&u) < norm(&best.1)) || best.1[0].is_nan()
            };
            if wins {
                best = (v, u);
            }
        }
        best.0.is_finite().then_some((best.1, best.0))
    }

    /// The spline family: the minimum of `g(x, u) + Q(f(x, u))` over the
    /// span of the candidate controls (within the bounds): global line
    /// searches along each control from the centre successor's candidate,
    /// then Newton on both controls (one control: Newton on the line).
    fn continuous_minimum(
        &mut self,
        problem: &Problem,
        frame: &Frame,
        x: &[f64],
    ) -> Option<([f64; 2], f64)> {
        let (n, m) = (self.n, self.m);
        let q = self.q.as_ref()?;
        let bounds = &problem.bounds;
        let obj = Objective {
            plant: &problem.plant,
            cost: &problem.cost,
            frame,
            q,
            n,
            m,
            bounds,
        };
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for u in &self.cands {
            for j in 0..m {
                lo[j] = lo[j].min(u[j]);
                hi[j] = hi[j].max(u[j]);
            }
        }
        if !bounds.is_none() {
            for j in 0..m {
                let (bl, bh) = (bounds.lo()[j], bounds.hi()[j]);
                let (a, b) = (lo[j].max(bl), hi[j].min(bh));
                (lo[j], hi[j]) = if a <= b {
                    (a, b)
                } else if hi[j] < bl {
                    (bl, bl)
                } else {
                    (bh, bh)
                };
            }
        }
        for u in self.cands.iter_mut() {
            for j in 0..m {
                u[j] = u[j].clamp(lo[j], hi[j]);
            }
        }
        let count = self.cands.len();
        let mut evaluations = 0u32;
        let mut best;
        // Along each control, its candidates' distinct values are the knots
        // of the line search (the successors' knots where f is affine in u).
        let knots = &mut self.knots;
        for c in 0..m {
            let k = &mut knots[c];
            k.clear();
            k.extend(self.cands.iter().map(|u| u[c]));
            k.sort_unstable_by(f64::total_cmp);
            k.dedup();
            thin(k, LINE_KNOTS);
        }
        // From the candidate of the centre successor (the predicted mean).
        let mut u = self.cands[count / 2];
        let scratch = (&mut self.line, &mut self.vals);
        if m == 1 {
            best = line_minimum(&obj, x, (u, 0), &knots[0], scratch, true, &mut evaluations);
        } else {
            // A sweep of global line searches along each control (exact
            // where V separates), then Newton on both controls from there.
            for c in 0..2 {
                let s = (&mut *scratch.0, &mut *scratch.1);
                (u, _) = line_minimum(&obj, x, (u, c), &knots[c], s, false, &mut evaluations);
            }
            best = obj.polish2(x, u, &lo, &hi, &mut evaluations);
        }
        if !bounds.is_none() {
            bounds.clamp(&mut best.0[..m]);
        }
        best.1.is_finite().then_some((best.0, best.1))
    }
}

/// Keeps at most `most` of the ascending `knots`, evenly by rank, the ends
/// included (one control of two states: the 49 candidates' controls).
fn thin(knots: &mut Vec<f64>, most: usize) {
    let len = knots.len();
    if len <= most {
        return;
    }
    for i in 0..most {
        knots[i] = knots[i * (len - 1) / (most - 1)];
    }
    knots.truncate(most);
}

/// Calls `f` at every point of the tensor grid of `axes` (n of them), axis 0
/// slowest.
pub(crate) fn for_lattice(axes: &[impl AsRef<[f64]>], n: usize, mut f: impl FnMut([f64; 2])) {
    match n {
        1 => {
            for &a in axes[0].as_ref() {
                f([a, 0.0]);
            }
        }
        _ => {
            for &a in axes[0].as_ref() {
                for &b in axes[1].as_ref() {
                    f([a, b]);
                }
            }
        }
    }
}

/// `x = V y`.
pub(crate) fn to_state(frame: &Frame, y: [f64; 2]) -> [f64; 2] {
    let mut x = [0.0; 2];
    frame.to_state(&y, &mut x);
    x
}

/// The global minimum of V along control `c` through `base` over the knots'
/// span (ascending, distinct): the not-a-knot spline through V's values at
/// the knots, its global minimum (every piece's stationary points and the
/// ends), then with `polish` Newton on V itself in the knot interval
/// around it. Where f is affine in u with as many controls as states, V on
/// a line along a control is that spline (Q restricted to a grid line is a
/// not-a-knot spline on its knots, and the stage cost a quadratic), so its
/// minimum is V's.
fn line_minimum(
    obj: &Objective<Knots>,
    x: &[f64],
    (base, c): ([f64; 2], usize),
    knots: &[f64],
    (spline, vals): (&mut CubicSpline, &mut Vec<f64>),
    polish: bool,
    evaluations: &mut u32,
) -> ([f64; 2], f64) {
    let at = |t: f64| {
        let mut u = base;
        u[c] = t;
        u
    };
    let count = knots.len();
    vals.clear();
    vals.extend(knots.iter().map(|&t| obj.value(x, &at(t))));
    *evaluations += count as u32;
    let first = (0..count)
        .min_by(|&a, &b| vals[a].total_cmp(&vals[b]))
        .unwrap_or(0);
    let (mut t, mut v) = (knots[first], vals[first]);
    if count >= 2 && spline.fit(knots, vals).is_ok() {
        let (ts, _) = spline.minimum_on(knots[0], knots[count - 1]);
        let vs = obj.value(x, &at(ts));
        *evaluations += 1;
        if vs < v {
            (t, v) = (ts, vs);
        }
    }
    if polish && count >= 2 {
        let i = knots.partition_point(|&k| k < t).min(count - 1);
        let (a, b) = (knots[i.saturating_sub(1)], knots[(i + 1).min(count - 1)]);
        let (tp, vp) = obj.polish_line(x, (base, c), a, b, t, evaluations);
        if vp < v {
            (t, v) = (tp, vp);
        }
    }
    (at(t), v)
}

/// The plant linearised at `(x, ubar)`, inverted: the control that takes
/// `x` to a given successor (exact where `f` is affine in `u` and there
/// are as many controls as states), or with fewer controls the one whose
/// successor is nearest in the noise's metric (grid coordinates scaled by
/// each axis' standard deviation).
pub(crate) struct Linearised {
    n: usize,
    m: usize,
    frame: Frame,
    ubar: [f64; 2],
    /// `f(x, ubar)`, in state coordinates.
    f: [f64; 2],
    /// m = n: `B^-1` (row-major); m < n: the scaled column of B in grid
    /// coordinates and its squared norm.
    inv: [f64; 4],
    bw: [f64; 2],
    bb: f64,
}

impl Linearised {
    pub(crate) fn new(problem: &Problem, frame: &Frame, x: &[f64], ubar: &[f64]) -> Option<Self> {
        let (n, m) = (problem.states(), problem.controls());
        let d = n + m;
        let (mut f, mut jac) = ([0.0; 2], [0.0; 8]);
        problem
            .plant
            .jacobian(x, ubar, &mut f[..n], &mut jac[..n * d]);
        let b = |i: usize, j: usize| jac[i * d + n + j];
        let mut lin = Linearised {
            n,
            m,
            frame: *frame,
            ubar: [0.0; 2],
            f,
            inv: [0.0; 4],
            bw: [0.0; 2],
            bb: 0.0,
        };
        lin.ubar[..m].copy_from_slice(ubar);
        if m == n {
            let (det, inv) = if n == 1 {
                (b(0, 0), [1.0 / b(0, 0), 0.0, 0.0, 0.0])
            } else {
                let det = b(0, 0) * b(1, 1) - b(0, 1) * b(1, 0);
                (
                    det,
                    [b(1, 1) / det, -b(0, 1) / det, -b(1, 0) / det, b(0, 0) / det],
                )
            };
            lin.inv = inv;
            (det != 0.0 && det.is_finite()).then_some(lin)
        } else {
            let std = frame.std();
            let mut col = [0.0; 2];
            frame.vec_to_grid(&[b(0, 0), b(1, 0)], &mut col);
            lin.bw = [col[0] / std[0], col[1] / std[1]];
            lin.bb = lin.bw[0] * lin.bw[0] + lin.bw[1] * lin.bw[1];
            (lin.bb > 0.0 && lin.bb.is_finite()).then_some(lin)
        }
    }

    /// The control for the successor `t` (grid coordinates).
    pub(crate) fn control(&self, t: &[f64; 2]) -> [f64; 2] {
        let (ubar, f, inv) = (self.ubar, self.f, self.inv);
        let mut u = [0.0; 2];
        if self.m == self.n {
            let s = to_state(&self.frame, *t);
            if self.n == 1 {
                u[0] = ubar[0] + (s[0] - f[0]) * inv[0];
            } else {
                let r = [s[0] - f[0], s[1] - f[1]];
                u[0] = ubar[0] + inv[0] * r[0] + inv[1] * r[1];
                u[1] = ubar[1] + inv[2] * r[0] + inv[3] * r[1];
            }
        } else {
            let std = self.frame.std();
            let mut fy = [0.0; 2];
            self.frame.to_grid(&f, &mut fy);
            let r = [(t[0] - fy[0]) / std[0], (t[1] - fy[1]) / std[1]];
            u[0] = ubar[0] + (self.bw[0] * r[0] + self.bw[1] * r[1]) / self.bb;
        }
        u
    }
}
