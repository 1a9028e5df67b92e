//! `static`: offline dynamic programming on a static grid (Sections 4.2.3,
//! 4.5.2; F.3). 250 states x 300 controls, equally spaced on the ranges of
//! Tables 4.1, 4.2. The deterministic successor snaps to the nearest state
//! point (clamped); the noise is the Gaussian integrated over each state cell
//! around it, the mass beyond the grid lumped on the border points (F.4,
//! F.5). N stages of DP from `J_N = gN` give a table of first-stage controls;
//! at run time the measured state snaps to the nearest state point.
//!
//! Because the noise kernel around a snapped successor n depends only on n,
//! each stage first computes `E[n] = sum_j T_w(n, j) J_{k+1}(j)` for the 250
//! possible successors and then minimises `g + E[n(i, t)]` over the controls:
//! O(250^2 + 250 * 300) per stage instead of the tensor's O(250^2 * 300).
//!
//! Tables are built once per (plant, sigma, a, c, N) and shared through a
//! process-wide cache.

use crate::vector::Control;
use std::sync::Arc;

use super::cache::TableCache;
use super::grid::soft_state_cost;
use super::{Controller, Decision, Fallbacks};
use crate::math::gauss;
use crate::problem::Problem;

/// State grid points.
pub const STATES: usize = 250;
/// Control grid points.
pub const CONTROLS: usize = 300;

/// State and control ranges of the static grid for `problem`.
///
/// State range: where the plant gives ranges for its noise levels (the
/// thesis' plants carry Tables 4.1, 4.2), they are interpolated linearly in
/// sigma between the two nearest levels, held at the smallest level's range
/// below it and extrapolated linearly from the two largest above it.
/// Otherwise the rule: the hull `H` of the plant's initial states and the
/// target `c`, joined with one step of the drift from `H` and three noise
/// standard deviations, `[min f0(H) - 3 sigma, max f0(H) + 3 sigma]`. (For the
/// thesis' plants the rule gives sine/0.1 [-1.3, 1.3], /0.3 [-1.9, 1.9];
/// shifted-sine/1 [-10.4, 10], /5 [-22.4, 20.4] against the tables' [-1, 1],
/// [-1.8, 1.7], [-10, 10], [-23, 20].)
///
/// Control range: the tables widen the state range by 1 on each side, and
/// plants with tables keep that. The rule takes every control that moves any
/// state of the range to any state of the range,
/// `[lo - max f0, hi - min f0]` over the range.
pub fn grid_ranges(problem: &Problem) -> ((f64, f64), (f64, f64)) {
    let (plant, sigma) = (&problem.plant, problem.sigma());
    let table = plant.static_ranges();
    if !table.is_empty() {
        let (lo, hi) = interpolate_ranges(table, sigma);
        return ((lo, hi), (lo - 1.0, hi + 1.0));
    }
    let x0 = plant.x0_grid();
    let c = problem.cost.c();
    let h_lo = x0.iter().map(|x| x.first()).fold(c, f64::min);
    let h_hi = x0.iter().map(|x| x.first()).fold(c, f64::max);
    let (f_lo, f_hi) = plant.f0_range(h_lo, h_hi);
    let lo = h_lo.min(f_lo - 3.0 * sigma);
    let hi = h_hi.max(f_hi + 3.0 * sigma);
    let (e_lo, e_hi) = plant.f0_range(lo, hi);
    ((lo, hi), (lo - e_hi, hi - e_lo))
}

/// `(lo, hi)` at `sigma` from `(sigma, lo, hi)` rows sorted by sigma.
fn interpolate_ranges(table: &[(f64, f64, f64)], sigma: f64) -> (f64, f64) {
    if sigma <= table[0].0 || table.len() == 1 {
        return (table[0].1, table[0].2);
    }
    // The segment containing sigma, or the last one for extrapolation.
    let i = (0..table.len() - 1)
        .find(|&i| sigma <= table[i + 1].0)
        .unwrap_or(table.len() - 2);
    let (s0, l0, h0) = table[i];
    let (s1, l1, h1) = table[i + 1];
    let t = (sigma - s0) / (s1 - s0);
    (l0 + t * (l1 - l0), h0 + t * (h1 - h0))
}

/// The first-stage control table of one problem.
#[derive(Clone, Debug)]
pub struct StaticTable {
    lo: f64,
    dx: f64,
    controls: Vec<f64>,
    values: Vec<f64>,
}

impl StaticTable {
    /// Runs the N-stage DP for `problem` (O(N (250^2 + 250 * 300))).
    pub fn build(problem: &Problem) -> StaticTable {
        let ((lo, hi), (ulo, uhi)) = grid_ranges(problem);
        let (plant, cost, sigma) = (&problem.plant, &problem.cost, problem.sigma());
        let dx = (hi - lo) / (STATES - 1) as f64;
        let du = (uhi - ulo) / (CONTROLS - 1) as f64;
        let xs: Vec<f64> = (0..STATES).map(|i| lo + dx * i as f64).collect();
        let us: Vec<f64> = (0..CONTROLS).map(|t| ulo + du * t as f64).collect();
        // Deterministic successor index per (state, control), F.3.
        let mut succ = vec![0u16; STATES * CONTROLS];
        for (i, &x) in xs.iter().enumerate() {
            let drift = plant.f0(x);
            for (t, &u) in us.iter().enumerate() {
                let pos = ((drift + u - lo) / dx).round();
                succ[i * CONTROLS + t] = pos.clamp(0.0, (STATES - 1) as f64) as u16;
            }
        }
        // Discretised Gaussian (F.4): mass of the cell at offset d, and the
        // tail beyond the border cell at distance d from it.
        let mut interior = vec![0.0; STATES];
        let mut tail = vec![0.0; STATES];
        gauss::uniform_cell_kernel(dx / sigma, &mut interior, &mut tail);
        let last = STATES - 1;
        let mut j_next: Vec<f64> = xs
            .iter()
            .map(|&x| soft_state_cost(problem, cost.terminal1(x), x))
            .collect();
        let mut j_cur = vec![0.0; STATES];
        let mut expect = vec![0.0; STATES];
        let mut controls = vec![0.0; STATES];
        for k in (0..problem.horizon).rev() {
            for (n, e) in expect.iter_mut().enumerate() {
                let mut s = tail[n] * j_next[0] + tail[last - n] * j_next[last];
                for j in 1..last {
                    s += interior[j.abs_diff(n)] * j_next[j];
                }
                *e = s;
            }
            for (i, &x) in xs.iter().enumerate() {
                let row = &succ[i * CONTROLS..(i + 1) * CONTROLS];
                // First minimal index, as MATLAB's min (F.5).
                let mut best = f64::INFINITY;
                let mut arg = 0;
                for (t, (&u, &n)) in us.iter().zip(row).enumerate() {
                    let v = cost.stage1(x, u) + expect[n as usize];
                    if v < best {
                        best = v;
                        arg = t;
                    }
                }
                let mut u_best = us[arg];
                if !problem.bounds.contains(&[u_best]) {
                    // With bounds: the first minimum over the grid's controls
                    // in the bounds and the bounds themselves.
                    (best, u_best) = (f64::INFINITY, f64::NAN);
                    let b = &problem.bounds;
                    let edges = [b.lo()[0], b.hi()[0]].map(|u| u.clamp(ulo, uhi));
                    let at = |u: f64| {
                        let pos = ((plant.f0(x) + u - lo) / dx).round();
                        cost.stage1(x, u) + expect[pos.clamp(0.0, (STATES - 1) as f64) as usize]
                    };
                    for (&u, &n) in us.iter().zip(row) {
                        if b.contains(&[u]) {
                            let v = cost.stage1(x, u) + expect[n as usize];
                            if v < best {
                                (best, u_best) = (v, u);
                            }
                        }
                    }
                    for u in edges.map(|u| b.clamp_one(0, u)) {
                        let v = at(u);
                        if v < best || u_best.is_nan() {
                            (best, u_best) = (v, u);
                        }
                    }
                }
                j_cur[i] = soft_state_cost(problem, best, x);
                if k == 0 {
                    controls[i] = u_best;
                }
            }
            std::mem::swap(&mut j_cur, &mut j_next);
        }
        StaticTable {
            lo,
            dx,
            controls,
            values: j_next,
        }
    }

    /// Index of the state point nearest to `x` (clamped to the grid).
    #[inline]
    pub fn index(&self, x: f64) -> usize {
        let pos = ((x - self.lo) / self.dx).round();
        // NaN maps to 0 through the clamp-and-cast; callers pass finite states.
        pos.clamp(0.0, (STATES - 1) as f64) as usize
    }

    /// The tabulated first control at the state point nearest to `x`.
    #[inline]
    pub fn control(&self, x: f64) -> f64 {
        self.controls[self.index(x)]
    }

    /// The DP's N-step expected cost at the state point nearest to `x`.
    #[inline]
    pub fn value(&self, x: f64) -> f64 {
        self.values[self.index(x)]
    }

    /// Whether `x` lies within half a cell of the state grid (its nearest
    /// grid state is then its own cell's, not the clamped edge).
    #[inline]
    pub fn covers(&self, x: f64) -> bool {
        let (lo, hi) = self.state_range();
        x >= lo - 0.5 * self.dx && x <= hi + 0.5 * self.dx
    }

    /// The state grid's range.
    pub fn state_range(&self) -> (f64, f64) {
        (self.lo, self.lo + self.dx * (STATES - 1) as f64)
    }
}

/// The table for `problem`, built on first use and cached for the process.
pub fn table_for(problem: &Problem) -> Arc<StaticTable> {
    static CACHE: TableCache<StaticTable> = TableCache::new();
    CACHE.get_or_build(problem, || StaticTable::build(problem))
}

/// The `static` controller: a look-up in its problem's table.
#[derive(Clone, Debug)]
pub struct StaticDp {
    problem: Problem,
    table: Arc<StaticTable>,
    out_of_range: u64,
}

impl StaticDp {
    /// The controller for `problem` (builds or reuses the table).
    pub fn new(problem: &Problem) -> StaticDp {
        StaticDp {
            problem: problem.clone(),
            table: table_for(problem),
            out_of_range: 0,
        }
    }

    /// The table it looks up.
    pub fn table(&self) -> &StaticTable {
        &self.table
    }
}

impl Controller for StaticDp {
    fn name(&self) -> &'static str {
        "static"
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        let x = x[0];
        if !self.table.covers(x) {
            self.out_of_range += 1;
        }
        Decision {
            u: Control::scalar(self.table.control(x)),
            value: Some(self.table.value(x)),
        }
    }

    fn fallbacks(&self) -> Fallbacks {
        Fallbacks {
            out_of_range: self.out_of_range,
            ..Fallbacks::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::Plant;

    fn ranges(plant: Plant, sigma: f64) -> ((f64, f64), (f64, f64)) {
        grid_ranges(&Problem::thesis(plant, sigma).unwrap())
    }

    #[test]
    fn thesis_ranges_and_interpolation() {
        assert_eq!(ranges(Plant::sine(), 0.2), ((-1.1, 1.0), (-2.1, 2.0)));
        assert_eq!(
            ranges(Plant::shifted_sine(), 5.0),
            ((-23.0, 20.0), (-24.0, 21.0))
        );
        // below the table: the smallest level's range
        assert_eq!(ranges(Plant::sine(), 0.05).0, (-1.0, 1.0));
        // between: linear
        let ((lo, hi), _) = ranges(Plant::shifted_sine(), 2.0);
        assert!((lo + 11.5).abs() < 1e-12 && (hi - 11.5).abs() < 1e-12);
        // above: extrapolated from the last segment
        let ((lo, hi), _) = ranges(Plant::sine(), 0.4);
        assert!(
            (lo + 2.5).abs() < 1e-12 && (hi - 2.4).abs() < 1e-12,
            "{lo} {hi}"
        );
    }

    #[test]
    fn the_rule_covers_initial_states_one_drift_step_and_three_sigma() {
        // f0 = x/2 on x0 in [-4, 2], c = 0: f0 of the hull is [-2, 1].
        let plant = Plant::inline("x/2", Some(0.5), Some(vec![-4.0, 2.0])).unwrap();
        let ((lo, hi), (ulo, uhi)) = ranges(plant, 0.5);
        // [-4, 2] joined with [-3.5, 2.5] (up to the sampling pad, 0.25 h).
        assert_eq!(lo, -4.0);
        assert!(hi >= 2.5 && hi - 2.5 < 1e-3, "{hi}");
        // Every control that takes any state of the range to any other.
        assert!((ulo - (-4.0 - 1.25)).abs() < 1e-3, "{ulo}");
        assert!((uhi - (2.5 + 2.0)).abs() < 1e-3, "{uhi}");
        // The target is inside the range even when no initial state is near it.
        let plant = Plant::inline("0*x", Some(0.1), Some(vec![5.0, 6.0])).unwrap();
        let ((lo, hi), _) = ranges(plant, 0.1);
        assert!(lo <= -0.3 && hi >= 6.0, "[{lo}, {hi}]");
    }

    #[test]
    fn table_is_cached_and_lookup_snaps() {
        let p = Problem::thesis(Plant::sine(), 0.1).unwrap();
        let a = table_for(&p);
        let b = table_for(&p);
        assert!(Arc::ptr_eq(&a, &b));
        assert_eq!(a.index(-5.0), 0);
        assert_eq!(a.index(5.0), STATES - 1);
        assert_eq!(a.index(-1.0 + 2.0 / 249.0 * 0.4), 0);
        assert_eq!(a.index(-1.0 + 2.0 / 249.0 * 0.6), 1);
        // c = 0 is the target: the control there is small
        assert!(a.control(0.0).abs() < 0.1, "{}", a.control(0.0));
    }
}
