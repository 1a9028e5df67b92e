//! The minimisation over u of `V(u) = g(x, u) + Q(V' f(x, u))` at one state
//! (module docs of [`super`], "Minimisation"): the u range rule, a scan,
//! and a safeguarded Newton polish with exact derivatives of Q's spline and
//! of the plant, best of several local minima.

// Index loops read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use super::grid::Frame;
use super::spline::{Axis, SplineAxis, TensorSpline};
use crate::problem::{Bounds, Cost, Plant};

/// Scan points of one control (m = 1): at least, at most.
pub const SCAN_1D: (usize, usize) = (16, 400);
/// Scan points per control (m = 2): at least, at most.
pub const SCAN_2D: (usize, usize) = (12, 32);
/// Local minima of the scan that are polished.
pub const POLISHED: usize = 3;
/// Times the u range is doubled when the minimiser sits on its edge.
pub const WIDENINGS: usize = 3;
/// The ellipse bound's half-widths are multiplied by this (slack).
const RANGE_SLACK: f64 = 1.05;

/// Scratch for one minimisation (sized once: no allocation per call).
#[derive(Clone, Debug)]
pub struct Scan {
    values: Vec<f64>,
}

impl Default for Scan {
    fn default() -> Self {
        Scan {
            values: Vec::with_capacity(SCAN_1D.1.max(SCAN_2D.1 * SCAN_2D.1)),
        }
    }
}

/// The result of one minimisation.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Outcome {
    /// The minimiser (m entries used).
    pub u: [f64; 2],
    /// `min_u V(u)`: `J_k(x)`.
    pub value: f64,
    /// The minimiser still sat on the edge of the u range after
    /// [`WIDENINGS`] doublings.
    pub u_border: bool,
    /// Its successor mean `f(x, u)` lies outside the grid (Q extrapolated
    /// by its quadratic extension).
    pub successor_outside: bool,
    /// Objective evaluations (values and derivatives).
    pub evaluations: u32,
}

/// `V(u) = g(x, u) + Q(V' f(x, u))` for one problem and one Q.
pub struct Objective<'a, A = Axis> {
    pub plant: &'a Plant,
    pub cost: &'a Cost,
    pub frame: &'a Frame,
    pub q: &'a TensorSpline<A>,
    pub n: usize,
    pub m: usize,
    /// The controls' box: the minimum is taken over it.
    pub bounds: &'a Bounds,
}

/// Value, gradient and Hessian of V in u.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Local {
    pub v: f64,
    pub g: [f64; 2],
    pub h: [f64; 4],
}

impl<A: SplineAxis> Objective<'_, A> {
    /// `V(u)`.
    #[inline]
    pub fn value(&self, x: &[f64], u: &[f64]) -> f64 {
        let n = self.n;
        let mut s = [0.0; 2];
        self.plant.step(x, &u[..self.m], &mut s[..n]);
        let mut y = [0.0; 2];
        self.frame.to_grid(&s, &mut y);
        self.cost.stage(x, &u[..self.m]) + self.q.value(&y[..n]).0
    }

    /// `V`, its gradient and Hessian in u: `V_u = R (u - u_ref) + f_u' grad
    /// Q`, `V_uu = R + f_u' H_Q f_u + sum_i (grad Q)_i f_i,uu` (grad Q and
    /// H_Q in state coordinates).
    pub(crate) fn local(&self, x: &[f64], u: &[f64]) -> Local {
        let (n, m) = (self.n, self.m);
        let (mut f, mut fu, mut fuu) = ([0.0; 2], [0.0; 4], [0.0; 8]);
        self.plant.control_derivs(
            x,
            &u[..m],
            &mut f[..n],
            &mut fu[..n * m],
            &mut fuu[..n * m * m],
        );
        let mut y = [0.0; 2];
        self.frame.to_grid(&f, &mut y);
        let e = self.q.eval(&y[..n]);
        // Gradient and Hessian of Q in state coordinates: V grad, V H V'.
        let (gx, hx) = match self.frame.rotation() {
            None => (e.grad, e.hess),
            Some(v) => {
                let mut gx = [0.0; 2];
                let mut hx = [0.0; 4];
                for i in 0..2 {
                    gx[i] = v[i * 2] * e.grad[0] + v[i * 2 + 1] * e.grad[1];
                    for k in 0..2 {
                        let mut s = 0.0;
                        for a in 0..2 {
                            for b in 0..2 {
                                s += v[i * 2 + a] * e.hess[a * 2 + b] * v[k * 2 + b];
                            }
                        }
                        hx[i * 2 + k] = s;
                    }
                }
                (gx, hx)
            }
        };
        let r = self.cost.r();
        let ur = self.cost.u_ref();
        let fu = |i: usize, j: usize| fu[i * m + j];
        let mut g = [0.0; 2];
        let mut h = [0.0; 4];
        for j in 0..m {
            let mut s = 0.0;
            for l in 0..m {
                s += r[j * m + l] * (u[l] - ur[l]);
            }
            for i in 0..n {
                s += gx[i] * fu(i, j);
            }
            g[j] = s;
            for l in 0..m {
                let mut t = r[j * m + l];
                for i in 0..n {
                    for k in 0..n {
                        t += fu(i, j) * hx[i * 2 + k] * fu(k, l);
                    }
                    t += gx[i] * fuu[(i * m + j) * m + l];
                }
                h[j * m + l] = t;
            }
        }
        Local {
            v: self.cost.stage(x, &u[..m]) + e.value,
            g,
            h,
        }
    }

    /// Whether the successor mean of `u` lies outside the grid.
    pub fn successor_outside(&self, x: &[f64], u: &[f64]) -> bool {
        let mut s = [0.0; 2];
        self.plant.step(x, &u[..self.m], &mut s[..self.n]);
        let mut y = [0.0; 2];
        self.frame.to_grid(&s, &mut y);
        !self.q.contains(&y[..self.n])
    }

    /// One control: the local minimum of V in the scan bracket `[a, b]`
    /// around the scan point `u0`, by Newton's method safeguarded by
    /// bisection on the sign of `V'` (golden section if V' does not
    /// bracket a minimum).
    pub(crate) fn polish1(
        &self,
        x: &[f64],
        a: f64,
        b: f64,
        u0: f64,
        evaluations: &mut u32,
    ) -> (f64, f64) {
        self.polish_line(x, ([0.0; 2], 0), a, b, u0, evaluations)
    }

    /// [`Objective::polish1`] along control `c` through `base` (the other
    /// control held at its value there): `(u_c, V)`.
    pub(crate) fn polish_line(
        &self,
        x: &[f64],
        (base, c): ([f64; 2], usize),
        a: f64,
        b: f64,
        u0: f64,
        evaluations: &mut u32,
    ) -> (f64, f64) {
        let at = |t: f64| {
            let mut u = base;
            u[c] = t;
            u
        };
        let l0 = self.local(x, &at(u0));
        *evaluations += 1;
        if l0.g[c] == 0.0 {
            return (u0, l0.v);
        }
        let (mut lo, mut hi) = if l0.g[c] > 0.0 {
            let la = self.local(x, &at(a));
            *evaluations += 1;
            if la.g[c] < 0.0 {
                (a, u0)
            } else if a == u0 {
                return (u0, l0.v); // the scan's edge, V rising: the edge
            } else {
                return self.golden(x, (base, c), a, b, evaluations);
            }
        } else {
            let lb = self.local(x, &at(b));
            *evaluations += 1;
            if lb.g[c] > 0.0 {
                (u0, b)
            } else if b == u0 {
                return (u0, l0.v);
            } else {
                return self.golden(x, (base, c), a, b, evaluations);
            }
        };
        let mut u = u0;
        let mut cur = l0;
        for _ in 0..100 {
            let hcc = cur.h[c * 2 + c];
            let mut next = if hcc > 0.0 {
                u - cur.g[c] / hcc
            } else {
                f64::NAN
            };
            if !(next > lo && next < hi) {
                next = 0.5 * (lo + hi);
            }
            let small = (next - u).abs() <= 1e-15 * (1.0 + u.abs());
            u = next;
            if small || hi - lo <= 4e-16 * (1.0 + u.abs()) {
                break;
            }
            cur = self.local(x, &at(u));
            *evaluations += 1;
            if cur.g[c] < 0.0 {
                lo = u;
            } else if cur.g[c] > 0.0 {
                hi = u;
            } else {
                break;
            }
        }
        *evaluations += 1;
        (u, self.value(x, &at(u)))
    }

    /// Golden-section search for a local minimum of V on `[a, b]`.
    fn golden(
        &self,
        x: &[f64],
        (base, k): ([f64; 2], usize),
        mut a: f64,
        mut b: f64,
        evaluations: &mut u32,
    ) -> (f64, f64) {
        let at = |t: f64| {
            let mut u = base;
            u[k] = t;
            u
        };
        let r = 0.5 * (5f64.sqrt() - 1.0);
        let mut c = b - r * (b - a);
        let mut d = a + r * (b - a);
        let mut fc = self.value(x, &at(c));
        let mut fd = self.value(x, &at(d));
        for _ in 0..100 {
            if (b - a).abs() <= 1e-15 * (1.0 + a.abs()) {
                break;
            }
            if fc <= fd {
                b = d;
                d = c;
                fd = fc;
                c = b - r * (b - a);
                fc = self.value(x, &at(c));
            } else {
                a = c;
                c = d;
                fc = fd;
                d = a + r * (b - a);
                fd = self.value(x, &at(d));
            }
            *evaluations += 1;
        }
        if fc <= fd {
            (c, fc)
        } else {
            (d, fd)
        }
    }

    /// Two controls: Newton's method from the scan point `u0` with the
    /// Hessian shifted to positive definiteness where it is not, a
    /// backtracking (Armijo) line search, steps projected onto the box.
    pub(crate) fn polish2(
        &self,
        x: &[f64],
        u0: [f64; 2],
        lo: &[f64; 2],
        hi: &[f64; 2],
        evaluations: &mut u32,
    ) -> ([f64; 2], f64) {
        let mut u = u0;
        let mut cur = self.local(x, &u);
        *evaluations += 1;
        for _ in 0..100 {
            let [h00, h01, _, h11] = cur.h;
            let g = cur.g;
            // Smallest eigenvalue of the symmetric 2 x 2 Hessian.
            let tr = 0.5 * (h00 + h11);
            let det_part = (0.25 * (h00 - h11) * (h00 - h11) + h01 * h01).sqrt();
            let lmin = tr - det_part;
            let lmax = tr + det_part;
            let shift = if lmin > 1e-12 * lmax.abs().max(1e-300) {
                0.0
            } else {
                (1e-6 * lmax.abs()).max(1e-12) - lmin
            };
            let (a, b, c) = (h00 + shift, h01, h11 + shift);
            let det = a * c - b * b;
            let mut p = [-(c * g[0] - b * g[1]) / det, -(a * g[1] - b * g[0]) / det];
            if !(p[0].is_finite() && p[1].is_finite()) {
                p = [-g[0], -g[1]];
            }
            let slope = g[0] * p[0] + g[1] * p[1];
            let mut t = 1.0;
            let mut accepted = None;
            for _ in 0..60 {
                let mut trial = [u[0] + t * p[0], u[1] + t * p[1]];
                for j in 0..2 {
                    trial[j] = trial[j].clamp(lo[j], hi[j]);
                }
                let lt = self.local(x, &trial);
                *evaluations += 1;
                let flat = slope.abs() <= 1e-14 * (1.0 + cur.v.abs());
                let gn = |l: &Local| l.g[0].abs().max(l.g[1].abs());
                if lt.v <= cur.v + 1e-4 * t * slope || (flat && gn(&lt) < gn(&cur)) {
                    accepted = Some((trial, lt));
                    break;
                }
                if flat {
                    break;
                }
                t *= 0.5;
            }
            let Some((trial, lt)) = accepted else {
                break;
            };
            let moved = (trial[0] - u[0]).abs().max((trial[1] - u[1]).abs());
            u = trial;
            cur = lt;
            if moved <= 1e-15 * (1.0 + u[0].abs().max(u[1].abs())) {
                break;
            }
        }
        (u, cur.v)
    }
}

impl Objective<'_, Axis> {
    /// The global minimum of V over the u range of the rule (module docs),
    /// found from `candidates` (controls whose V bounds the minimum), within
    /// the controls' bounds: where the minimum without them lies inside the
    /// box it is the minimum over the box; else the minimisation is
    /// repeated over the box, from the candidates projected onto it.
    pub fn minimise(&self, x: &[f64], candidates: &[[f64; 2]], scan: &mut Scan) -> Outcome {
        let out = self.minimise_in(x, candidates, scan, false);
        if self.bounds.is_none() || self.bounds.contains(&out.u[..self.m]) {
            return out;
        }
        let mut inside = [[0.0; 2]; 8];
        let nc = candidates.len().min(inside.len());
        for (c, u) in inside.iter_mut().zip(candidates) {
            *c = *u;
            self.bounds.clamp(&mut c[..self.m]);
        }
        let mut boxed = self.minimise_in(x, &inside[..nc], scan, true);
        boxed.evaluations += out.evaluations;
        boxed
    }

    /// [`Objective::minimise`] without (`boxed` false) or within the bounds.
    fn minimise_in(
        &self,
        x: &[f64],
        candidates: &[[f64; 2]],
        scan: &mut Scan,
        boxed: bool,
    ) -> Outcome {
        let m = self.m;
        let ur = self.cost.u_ref();
        let mut evaluations = 0u32;
        // The bound B = min V(u_c) - g(x, u_ref) - min(0, min Q).
        let mut best_c = 0;
        let mut best_v = f64::INFINITY;
        for (c, u) in candidates.iter().enumerate() {
            let v = self.value(x, u);
            evaluations += 1;
            if v < best_v {
                best_v = v;
                best_c = c;
            }
        }
        let gx = self.cost.stage(x, ur);
        let bound = (best_v - gx - self.q.min_value().min(0.0)).max(0.0);
        let r = self.cost.r();
        // (R^-1)_jj.
        let rinv = if m == 1 {
            [1.0 / r[0], 0.0]
        } else {
            let det = r[0] * r[3] - r[1] * r[2];
            [r[3] / det, r[0] / det]
        };
        let mut center = [0.0; 2];
        let mut half = [0.0; 2];
        for j in 0..m {
            center[j] = ur[j];
            half[j] = RANGE_SLACK * (2.0 * bound * rinv[j]).sqrt() + 1e-9 * (1.0 + ur[j].abs());
        }
        // Scan spacing: the successor moves at most one grid cell per step.
        let counts = self.scan_counts(x, &candidates[best_c], &half);
        let mut result = None;
        for _ in 0..=WIDENINGS {
            let (out, edge) =
                self.scan_and_polish(x, (&center, &half, boxed), &counts, scan, &mut evaluations);
            result = Some((out, edge));
            if !edge.iter().any(|&e| e) {
                break;
            }
            for j in 0..m {
                half[j] *= 2.0;
            }
        }
        let (best, edge) = result.expect("at least one scan");
        Outcome {
            u: best.0,
            value: best.1,
            u_border: edge.iter().any(|&e| e),
            successor_outside: self.successor_outside(x, &best.0),
            evaluations,
        }
    }

    /// Points per control of the scan.
    fn scan_counts(&self, x: &[f64], u: &[f64; 2], half: &[f64; 2]) -> [usize; 2] {
        let (n, m) = (self.n, self.m);
        let d = n + m;
        let (mut f, mut jac) = ([0.0; 2], [0.0; 8]);
        self.plant
            .jacobian(x, &u[..m], &mut f[..n], &mut jac[..n * d]);
        let (lo, hi) = if m == 1 { SCAN_1D } else { SCAN_2D };
        let axes = self.q.axes();
        let mut counts = [1; 2];
        for j in 0..m {
            let mut col = [0.0; 2];
            for i in 0..n {
                col[i] = jac[i * d + n + j];
            }
            let mut gcol = [0.0; 2];
            self.frame.vec_to_grid(&col, &mut gcol);
            let mut du = f64::INFINITY;
            for a in 0..n {
                if gcol[a] != 0.0 {
                    du = du.min(axes[a].h / gcol[a].abs());
                }
            }
            let want = if du.is_finite() && du > 0.0 {
                (2.0 * half[j] / du).ceil() + 1.0
            } else {
                0.0
            };
            counts[j] = (want.min(hi as f64) as usize).max(lo);
        }
        counts
    }

    /// One scan of the box `center +- half` (within the bounds where
    /// `boxed`) and the polish of its best
    /// discrete local minima: `((u, V), on_edge per control)`.
    fn scan_and_polish(
        &self,
        x: &[f64],
        (center, half, boxed): (&[f64; 2], &[f64; 2], bool),
        counts: &[usize; 2],
        scan: &mut Scan,
        evaluations: &mut u32,
    ) -> (([f64; 2], f64), [bool; 2]) {
        let m = self.m;
        let mut lo = [0.0; 2];
        let mut hi = [center[0] + half[0], center[1] + half[1]];
        let mut step = [0.0; 2];
        // Which ends of the scanned interval are the box's (a minimiser
        // there is no reason to widen the range).
        let mut box_end = [[false; 2]; 2];
        for j in 0..m {
            lo[j] = center[j] - half[j];
            step[j] = 2.0 * half[j] / (counts[j] - 1) as f64;
            if boxed {
                let (bl, bh) = (self.bounds.lo()[j], self.bounds.hi()[j]);
                box_end[j] = [lo[j] <= bl, hi[j] >= bh];
                lo[j] = lo[j].max(bl);
                hi[j] = hi[j].min(bh).max(lo[j]);
                step[j] = (hi[j] - lo[j]) / (counts[j] - 1) as f64;
            }
        }
        let at = |j: usize, k: usize| {
            if k + 1 == counts[j] {
                hi[j]
            } else {
                lo[j] + k as f64 * step[j]
            }
        };
        let (c0, c1) = (counts[0], if m == 2 { counts[1] } else { 1 });
        scan.values.clear();
        for k0 in 0..c0 {
            for k1 in 0..c1 {
                let u = [at(0, k0), if m == 2 { at(1, k1) } else { 0.0 }];
                scan.values.push(self.value(x, &u));
            }
        }
        *evaluations += (c0 * c1) as u32;
        let vals = &scan.values;
        // The POLISHED best discrete local minima (index, value).
        let mut minima = [(usize::MAX, f64::INFINITY); POLISHED];
        for k0 in 0..c0 {
            for k1 in 0..c1 {
                let v = vals[k0 * c1 + k1];
                if !v.is_finite() {
                    continue;
                }
                let mut is_min = true;
                'nb: for d0 in -1i64..=1 {
                    for d1 in -1i64..=1 {
                        if (d0, d1) == (0, 0) {
                            continue;
                        }
                        let (a, b) = (k0 as i64 + d0, k1 as i64 + d1);
                        if a < 0 || b < 0 || a >= c0 as i64 || b >= c1 as i64 {
                            continue;
                        }
                        let w = vals[a as usize * c1 + b as usize];
                        // Ties: the first in scan order is the minimum.
                        let earlier = (d0, d1) < (0, 0);
                        if w < v || (w == v && earlier) {
                            is_min = false;
                            break 'nb;
                        }
                    }
                }
                if is_min {
                    let idx = k0 * c1 + k1;
                    if let Some(pos) = minima.iter().position(|&(_, mv)| v < mv) {
                        for p in (pos + 1..POLISHED).rev() {
                            minima[p] = minima[p - 1];
                        }
                        minima[pos] = (idx, v);
                    }
                }
            }
        }
        let mut best = ([f64::NAN; 2], f64::INFINITY);
        for &(idx, _) in minima.iter().filter(|(i, _)| *i != usize::MAX) {
            let (k0, k1) = (idx / c1, idx % c1);
            let found = if m == 1 {
                let a = at(0, k0.saturating_sub(1));
                let b = at(0, (k0 + 1).min(c0 - 1));
                let (u, v) = self.polish1(x, a, b, at(0, k0), evaluations);
                ([u, 0.0], v)
            } else {
                let u0 = [at(0, k0), at(1, k1)];
                self.polish2(x, u0, &lo, &hi, evaluations)
            };
            if found.1 < best.1 {
                best = found;
            }
        }
        let mut edge = [false; 2];
        for j in 0..m {
            let tol = 1e-9 * (hi[j] - lo[j]);
            edge[j] = (best.0[j] <= lo[j] + tol && !box_end[j][0])
                || (best.0[j] >= hi[j] - tol && !box_end[j][1]);
        }
        (best, edge)
    }
}
