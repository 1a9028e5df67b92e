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

use std::sync::Arc;

use super::cache::TableCache;
use super::{Controller, Decision, Fallbacks};
use crate::math::gauss;
use crate::problem::{Plant, Problem};

/// State grid points.
pub const STATES: usize = 250;
/// Control grid points.
pub const CONTROLS: usize = 300;

/// Tabulated state ranges (Tables 4.1, 4.2): (sigma, lo, hi).
const SINE_RANGES: [(f64, f64, f64); 3] = [(0.1, -1.0, 1.0), (0.2, -1.1, 1.0), (0.3, -1.8, 1.7)];
const SHIFTED_RANGES: [(f64, f64, f64); 3] =
    [(1.0, -10.0, 10.0), (3.0, -13.0, 13.0), (5.0, -23.0, 20.0)];

/// State and control ranges of the static grid for `(plant, sigma)`.
///
/// The thesis' pairs use Tables 4.1, 4.2 (the control range is always the
/// state range widened by 1 on each side there). Other noise levels use this
/// rule: the state range is interpolated linearly in sigma between the two
/// nearest tabulated levels of the plant, held at the smallest level's range
/// below it and extrapolated linearly from the two largest above it; the
/// control range is the state range widened by 1 on each side.
pub fn grid_ranges(plant: Plant, sigma: f64) -> ((f64, f64), (f64, f64)) {
    let table = match plant {
        Plant::Sine => &SINE_RANGES,
        Plant::ShiftedSine => &SHIFTED_RANGES,
    };
    let (lo, hi) = if sigma <= table[0].0 {
        (table[0].1, table[0].2)
    } else {
        // The segment containing sigma, or the last one for extrapolation.
        let i = (0..table.len() - 1)
            .find(|&i| sigma <= table[i + 1].0)
            .unwrap_or(table.len() - 2);
        let (s0, l0, h0) = table[i];
        let (s1, l1, h1) = table[i + 1];
        let t = (sigma - s0) / (s1 - s0);
        (l0 + t * (l1 - l0), h0 + t * (h1 - h0))
    };
    ((lo, hi), (lo - 1.0, hi + 1.0))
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
        let ((lo, hi), (ulo, uhi)) = grid_ranges(problem.plant, problem.sigma);
        let (plant, cost, sigma) = (problem.plant, problem.cost, problem.sigma);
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
        let mut j_next: Vec<f64> = xs.iter().map(|&x| cost.terminal(x)).collect();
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
                    let v = cost.stage(x, u) + expect[n as usize];
                    if v < best {
                        best = v;
                        arg = t;
                    }
                }
                j_cur[i] = best;
                if k == 0 {
                    controls[i] = us[arg];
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
}

impl StaticDp {
    /// The controller for `problem` (builds or reuses the table).
    pub fn new(problem: &Problem) -> StaticDp {
        StaticDp {
            problem: *problem,
            table: table_for(problem),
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

    fn decide(&mut self, x: f64) -> Decision {
        Decision {
            u: self.table.control(x),
            value: Some(self.table.value(x)),
        }
    }

    fn fallbacks(&self) -> Fallbacks {
        Fallbacks::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_ranges_and_rule() {
        assert_eq!(grid_ranges(Plant::Sine, 0.2), ((-1.1, 1.0), (-2.1, 2.0)));
        assert_eq!(
            grid_ranges(Plant::ShiftedSine, 5.0),
            ((-23.0, 20.0), (-24.0, 21.0))
        );
        // below the table: the smallest level's range
        assert_eq!(grid_ranges(Plant::Sine, 0.05).0, (-1.0, 1.0));
        // between: linear
        let ((lo, hi), _) = grid_ranges(Plant::ShiftedSine, 2.0);
        assert!((lo + 11.5).abs() < 1e-12 && (hi - 11.5).abs() < 1e-12);
        // above: extrapolated from the last segment
        let ((lo, hi), _) = grid_ranges(Plant::Sine, 0.4);
        assert!(
            (lo + 2.5).abs() < 1e-12 && (hi - 2.4).abs() < 1e-12,
            "{lo} {hi}"
        );
    }

    #[test]
    fn table_is_cached_and_lookup_snaps() {
        let p = Problem::thesis(Plant::Sine, 0.1).unwrap();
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
