//! `static` for a plant with one or two states: offline dynamic
//! programming on a fixed tensor grid of states and controls (the thesis'
//! F.3 carried to n dimensions; docs/ALGORITHMS.md#the-thesis-methods-in-two-dimensions).
//!
//! - States: [`StaticNdConfig::points`] per axis, uniform over the box of
//!   `opt`'s range rule (where the closed loops go), in the grid's
//!   coordinates (Sigma's eigenvectors). Controls: `points * 3 / 2` per
//!   control for one control, `points` each for two, uniform over the
//!   controls that take a grid state to a corner of the box by the plant
//!   linearised at `u_ref` (10 % wider), within the bounds.
//! - The deterministic successor snaps to the nearest grid state per axis
//!   (clamped); the noise is the Gaussian integrated over each state's
//!   cell along each axis, the mass beyond the grid lumped on the border
//!   points; the expectation of every grid state is taken axis by axis.
//! - Each state takes the first control of least `g + E` (controls in
//!   their lattice order, the first control slowest). The table keeps the
//!   stage-0 controls; at run time the measured state snaps to the nearest
//!   grid state, and one more than half a cell beyond the grid is counted
//!   out of range.

// Index loops read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use std::sync::Arc;
use std::time::Instant;

use super::stage::{to_state, Linearised};
use crate::controller::cache::TableCache;
use crate::controller::opt_nd::{self, Frame};
use crate::controller::{Controller, Decision, Fallbacks};
use crate::error::{Error, Result};
use crate::math::gauss;
use crate::problem::Problem;
use crate::vector::Control;

/// States per axis by default.
pub const STATIC_POINTS: usize = 41;
/// The fewest and most states per axis.
pub const STATIC_POINTS_RANGE: (usize, usize) = (5, 401);

/// The grid's size.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct StaticNdConfig {
    /// States per axis.
    pub points: usize,
    /// Controls per control.
    pub controls: usize,
}

impl StaticNdConfig {
    /// `points` states per axis, and the controls per control that go with
    /// them for `m` controls.
    pub fn new(points: usize, m: usize) -> StaticNdConfig {
        StaticNdConfig {
            points,
            controls: if m == 1 { points * 3 / 2 } else { points },
        }
    }
}

/// A uniform axis `lo + i h`, `len` points.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Uniform {
    pub lo: f64,
    pub h: f64,
    pub len: usize,
}

impl Uniform {
    fn new(lo: f64, hi: f64, len: usize) -> Uniform {
        Uniform {
            lo,
            h: if len > 1 {
                (hi - lo) / (len - 1) as f64
            } else {
                0.0
            },
            len,
        }
    }

    fn at(&self, i: usize) -> f64 {
        self.lo + self.h * i as f64
    }

    /// The nearest point's index (clamped) and whether `v` lies more than
    /// half a cell beyond the ends.
    fn snap(&self, v: f64) -> (usize, bool) {
        let pos = ((v - self.lo) / self.h).round();
        let last = (self.len - 1) as f64;
        (
            pos.clamp(0.0, last) as usize,
            !(-0.5..=last + 0.5).contains(&((v - self.lo) / self.h)),
        )
    }
}

/// The offline table of one problem.
#[derive(Clone, Debug)]
pub struct StaticNdTable {
    frame: Frame,
    n: usize,
    m: usize,
    states: [Uniform; 2],
    controls: [Uniform; 2],
    /// Stage-0 control and `J_0` per grid state (row-major, axis 0 slowest).
    first: Vec<[f64; 2]>,
    values: Vec<f64>,
    build_seconds: f64,
}

impl StaticNdTable {
    /// The table for `problem` on the box of opt's range rule.
    ///
    /// # Errors
    /// opt's range rule failing (a plant not finite on its grid), or a
    /// control range that is not finite.
    pub fn build(problem: &Problem, config: StaticNdConfig) -> Result<StaticNdTable> {
        let t0 = Instant::now();
        let (n, m) = (problem.states(), problem.controls());
        let frame = Frame::of(&problem.noise);
        let range = *opt_nd::try_table_for(problem)?.range();
        let mut boxed = [(0.0, 0.0); 2];
        for a in 0..n {
            boxed[a] = (range.lo[a], range.hi[a]);
        }
        let states: Vec<Uniform> = (0..n)
            .map(|a| Uniform::new(boxed[a].0, boxed[a].1, config.points))
            .collect();
        // Controls that take a grid state to a corner of the box.
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        let u_ref = problem.cost.u_ref();
        let corners: Vec<[f64; 2]> = (0..1usize << n)
            .map(|c| {
                let mut y = [0.0; 2];
                for a in 0..n {
                    y[a] = if c >> a & 1 == 0 {
                        boxed[a].0
                    } else {
                        boxed[a].1
                    };
                }
                y
            })
            .collect();
        for i in 0..config.points.pow(n as u32) {
            let x = to_state(&frame, lattice_point(&states, n, i));
            let Some(lin) = Linearised::new(problem, &frame, &x[..n], u_ref) else {
                continue;
            };
            for c in &corners {
                let u = lin.control(c);
                for j in 0..m {
                    lo[j] = lo[j].min(u[j]);
                    hi[j] = hi[j].max(u[j]);
                }
            }
        }
        let mut controls = [Uniform::new(0.0, 0.0, 1); 2];
        for j in 0..m {
            let pad = 0.05 * (hi[j] - lo[j]);
            let (mut a, mut b) = (lo[j] - pad, hi[j] + pad);
            a = a.max(problem.bounds.lo()[j]);
            b = b.min(problem.bounds.hi()[j]);
            if !(a.is_finite() && b.is_finite() && a <= b) {
                return Err(Error::invalid(
                    "static",
                    format!(
                        "plant '{}': no finite control range (control {j}: [{a}, {b}])",
                        problem.plant.name()
                    ),
                ));
            }
            controls[j] = Uniform::new(a, b, config.controls);
        }
        let mut st = [Uniform::new(0.0, 0.0, 1); 2];
        st[..n].copy_from_slice(&states);
        let mut table = StaticNdTable::solve(problem, &frame, st, controls)?;
        table.build_seconds = t0.elapsed().as_secs_f64();
        Ok(table)
    }

    /// The DP on given state axes (grid coordinates) and control axes.
    pub fn solve(
        problem: &Problem,
        frame: &Frame,
        states: [Uniform; 2],
        controls: [Uniform; 2],
    ) -> Result<StaticNdTable> {
        let (n, m) = (problem.states(), problem.controls());
        let (cost, plant) = (&problem.cost, &problem.plant);
        let std = frame.std();
        let total: usize = (0..n).map(|a| states[a].len).product();
        let ncontrols: usize = (0..m).map(|j| controls[j].len).product();
        // Per axis the noise matrix: mass[a][s * len + j] from snapped
        // successor s to state j (F.4; the border cells take the tails).
        let mut mass: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
        for a in 0..n {
            let len = states[a].len;
            let (mut interior, mut tail) = (vec![0.0; len], vec![0.0; len]);
            gauss::uniform_cell_kernel(states[a].h / std[a], &mut interior, &mut tail);
            let last = len - 1;
            mass[a] = vec![0.0; len * len];
            for s in 0..len {
                let row = &mut mass[a][s * len..(s + 1) * len];
                row[0] = tail[s];
                row[last] = tail[last - s];
                for j in 1..last {
                    row[j] = interior[j.abs_diff(s)];
                }
            }
        }
        // Deterministic successors per (state, control) and the stage cost.
        let mut succ = vec![0u32; total * ncontrols];
        let mut stage = vec![0.0; total * ncontrols];
        for i in 0..total {
            let x = to_state(frame, lattice_point(&states, n, i));
            for t in 0..ncontrols {
                let u = lattice_point(&controls, m, t);
                let mut f = [0.0; 2];
                plant.step(&x[..n], &u[..m], &mut f[..n]);
                let mut y = [0.0; 2];
                frame.to_grid(&f, &mut y);
                let mut idx = 0;
                for a in 0..n {
                    idx = idx * states[a].len + states[a].snap(y[a]).0;
                }
                succ[i * ncontrols + t] = idx as u32;
                stage[i * ncontrols + t] = cost.stage(&x[..n], &u[..m]);
            }
        }
        let mut j_next: Vec<f64> = (0..total)
            .map(|i| {
                let x = to_state(frame, lattice_point(&states, n, i));
                problem.with_penalty(cost.terminal(&x[..n]), &x[..n])
            })
            .collect();
        let mut j_cur = vec![0.0; total];
        let mut expect = vec![0.0; total];
        let mut pass = vec![0.0; total];
        let mut first = vec![[0.0; 2]; total];
        for k in (0..problem.horizon).rev() {
            expectation(&states, n, &mass, &j_next, &mut pass, &mut expect);
            for i in 0..total {
                let x = to_state(frame, lattice_point(&states, n, i));
                let (mut best, mut arg) = (f64::INFINITY, 0);
                for t in 0..ncontrols {
                    let v = stage[i * ncontrols + t] + expect[succ[i * ncontrols + t] as usize];
                    if v < best {
                        (best, arg) = (v, t);
                    }
                }
                if !best.is_finite() {
                    return Err(Error::invalid(
                        "static",
                        format!(
                            "plant '{}': a value on its grid is not finite (stage {k})",
                            problem.plant.name()
                        ),
                    ));
                }
                j_cur[i] = problem.with_penalty(best, &x[..n]);
                if k == 0 {
                    first[i] = lattice_point(&controls, m, arg);
                }
            }
            std::mem::swap(&mut j_cur, &mut j_next);
        }
        Ok(StaticNdTable {
            frame: *frame,
            n,
            m,
            states,
            controls,
            first,
            values: j_next,
            build_seconds: 0.0,
        })
    }

    /// The grid state nearest to `x` (state coordinates) and whether `x`
    /// lies beyond the grid.
    pub fn index(&self, x: &[f64]) -> (usize, bool) {
        let mut y = [0.0; 2];
        self.frame.to_grid(x, &mut y);
        let (mut idx, mut out) = (0, false);
        for a in 0..self.n {
            let (i, o) = self.states[a].snap(y[a]);
            idx = idx * self.states[a].len + i;
            out |= o;
        }
        (idx, out)
    }

    /// The tabulated first control and `J_0` at the grid state nearest to `x`.
    pub fn lookup(&self, x: &[f64]) -> ([f64; 2], f64, bool) {
        let (i, out) = self.index(x);
        (self.first[i], self.values[i], out)
    }

    /// Seconds the build took (the range rule included).
    pub fn build_seconds(&self) -> f64 {
        self.build_seconds
    }

    /// States per axis and controls per control.
    pub fn sizes(&self) -> (usize, usize) {
        (self.states[0].len, self.controls[0].len)
    }

    /// The controls.
    pub fn controls(&self) -> usize {
        self.m
    }
}

/// Point `i` of the tensor grid of `axes` (the first axis slowest).
fn lattice_point(axes: &[Uniform], n: usize, i: usize) -> [f64; 2] {
    let mut y = [0.0; 2];
    let mut rest = i;
    for a in (0..n).rev() {
        y[a] = axes[a].at(rest % axes[a].len);
        rest /= axes[a].len;
    }
    y
}

/// `E[s] = sum_j T(s, j) J(j)` for every grid state s, axis by axis (the
/// last axis first); each sum takes the two border cells first, as the
/// scalar `static` does.
fn expectation(
    states: &[Uniform; 2],
    n: usize,
    mass: &[Vec<f64>; 2],
    values: &[f64],
    pass: &mut [f64],
    out: &mut [f64],
) {
    let sum = |row: &[f64], at: &dyn Fn(usize) -> f64| {
        let last = row.len() - 1;
        let mut s = row[0] * at(0) + row[last] * at(last);
        for j in 1..last {
            s += row[j] * at(j);
        }
        s
    };
    if n == 1 {
        let len = states[0].len;
        for s in 0..len {
            out[s] = sum(&mass[0][s * len..(s + 1) * len], &|j| values[j]);
        }
        return;
    }
    let (p0, p1) = (states[0].len, states[1].len);
    for l0 in 0..p0 {
        let line = &values[l0 * p1..(l0 + 1) * p1];
        for s1 in 0..p1 {
            pass[l0 * p1 + s1] = sum(&mass[1][s1 * p1..(s1 + 1) * p1], &|j| line[j]);
        }
    }
    for s0 in 0..p0 {
        let row = &mass[0][s0 * p0..(s0 + 1) * p0];
        for s1 in 0..p1 {
            out[s0 * p1 + s1] = sum(row, &|j| pass[j * p1 + s1]);
        }
    }
}

/// The table for `problem` and `config`, built on first use and cached for
/// the process.
pub fn table_for(problem: &Problem, config: StaticNdConfig) -> Result<Arc<StaticNdTable>> {
    static CACHE: TableCache<std::result::Result<Arc<StaticNdTable>, String>> = TableCache::new();
    let key = (config.points as u64) << 32 | config.controls as u64;
    let t = CACHE.get_or_build_keyed(problem, key, || {
        StaticNdTable::build(problem, config)
            .map(Arc::new)
            .map_err(|e| e.to_string())
    });
    match &*t {
        Ok(table) => Ok(Arc::clone(table)),
        Err(e) => Err(Error::Plant(e.clone())),
    }
}

/// `static` in one or two dimensions: a look-up in its problem's table.
#[derive(Clone, Debug)]
pub struct StaticNd {
    problem: Problem,
    table: Arc<StaticNdTable>,
    out_of_range: u64,
}

impl StaticNd {
    /// The controller for `problem` on `table`.
    pub fn new(problem: &Problem, table: Arc<StaticNdTable>) -> StaticNd {
        StaticNd {
            problem: problem.clone(),
            table,
            out_of_range: 0,
        }
    }

    /// Its table.
    pub fn table(&self) -> &StaticNdTable {
        &self.table
    }
}

impl Controller for StaticNd {
    fn name(&self) -> &'static str {
        "static"
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        let (u, v, out) = self.table.lookup(x);
        if out {
            self.out_of_range += 1;
        }
        Decision {
            u: Control::from_slice(&u[..self.table.m]),
            value: Some(v),
        }
    }

    fn fallbacks(&self) -> Fallbacks {
        Fallbacks {
            out_of_range: self.out_of_range,
            ..Fallbacks::default()
        }
    }
}
