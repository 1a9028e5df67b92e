//! `opt` in one or two states and one or two controls: the exact N-step
//! stochastic optimum for any plant `x+ = f(x, u) + w` (not only the
//! thesis' scalar form, for which [`crate::controller::opt`] is the
//! reference).
//!
//! DOCS-PLACEHOLDER

mod grid;
mod kernel;
mod minimise;
mod spline;
mod table;

pub use grid::{
    closed_loops, widen, Frame, Hull, Lq, RangeReport, RULE_POINTS, RULE_ROUNDS, RULE_RUNS,
    RULE_SEED,
};
pub use kernel::{near_moments, AxisKernel, KernelRule};
pub use minimise::{Objective, Outcome, Scan, POLISHED, SCAN_1D, SCAN_2D, WIDENINGS};
pub use spline::{Axis, Eval, FitScratch, TensorSpline};
pub use table::{expectation, expectation_values, NdDecision, OptNdTable, StageStats};

use std::sync::Arc;

use super::cache::TableCache;
use super::{Controller, Decision, Fallbacks};
use crate::error::Result;
use crate::problem::Problem;
use crate::vector::State;

/// Grid points per axis of the default table.
pub const DEFAULT_POINTS: usize = 81;
/// The Gaussian window is cut at this many standard deviations.
pub const DEFAULT_TAIL_SDS: f64 = 10.0;
/// The range rule's margin beyond its closed loops' hull, in noise
/// standard deviations of each grid axis ...
pub const DEFAULT_MARGIN_SDS: f64 = 6.0;
/// ... plus this fraction of the hull's width.
pub const DEFAULT_MARGIN_FRAC: f64 = 0.1;

/// Build options of an [`OptNdTable`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct OptNdConfig {
    /// Grid points per axis over the rule's box.
    pub points: usize,
    /// Cut of the Gaussian window, in standard deviations.
    pub tail_sds: f64,
    /// The range rule's margins (module docs).
    pub margin_sds: f64,
    pub margin_frac: f64,
    /// The box scaled by this factor about its centre at the same spacing
    /// (`>= 1`; more points), for accuracy checks.
    pub enlarge: f64,
}

impl Default for OptNdConfig {
    fn default() -> Self {
        OptNdConfig {
            points: DEFAULT_POINTS,
            tail_sds: DEFAULT_TAIL_SDS,
            margin_sds: DEFAULT_MARGIN_SDS,
            margin_frac: DEFAULT_MARGIN_FRAC,
            enlarge: 1.0,
        }
    }
}

impl OptNdConfig {
    /// The default configuration with `points` per axis.
    pub fn with_points(points: usize) -> OptNdConfig {
        OptNdConfig {
            points,
            ..OptNdConfig::default()
        }
    }
}

/// The default-configuration table for `problem`, built on first use and
/// cached for the process (keyed by the whole problem).
///
/// # Errors
/// As [`OptNdTable::build`] (not cached then).
pub fn try_table_for(problem: &Problem) -> Result<Arc<OptNdTable>> {
    static CACHE: TableCache<Result<Arc<OptNdTable>>> = TableCache::new();
    let entry = CACHE.get_or_build(problem, || {
        OptNdTable::build(problem, &OptNdConfig::default()).map(Arc::new)
    });
    match &*entry {
        Ok(t) => Ok(Arc::clone(t)),
        Err(e) => Err(crate::error::Error::Numerical(format!(
            "opt: building the table for plant '{}' failed: {e}",
            problem.plant.name()
        ))),
    }
}

/// [`try_table_for`], panicking on failure.
///
/// # Panics
/// If the build fails (dimensions beyond 2, a plant not finite on the grid).
pub fn table_for(problem: &Problem) -> Arc<OptNdTable> {
    try_table_for(problem).unwrap_or_else(|e| panic!("{e}"))
}

/// The exact stochastic N-step MPC policy in up to two states and controls.
#[derive(Clone, Debug)]
pub struct OptNd {
    problem: Problem,
    table: Arc<OptNdTable>,
    scan: Scan,
    out_of_range: u64,
    last: Option<NdDecision>,
}

impl OptNd {
    /// The controller for `problem` (builds or reuses the cached default
    /// table).
    ///
    /// # Panics
    /// As [`table_for`].
    pub fn new(problem: &Problem) -> OptNd {
        OptNd::with_table(table_for(problem))
    }

    /// [`OptNd::new`] with the build's error instead of a panic.
    pub fn try_new(problem: &Problem) -> Result<OptNd> {
        Ok(OptNd::with_table(try_table_for(problem)?))
    }

    /// The controller on a given table (e.g. one built with another
    /// [`OptNdConfig`]).
    pub fn with_table(table: Arc<OptNdTable>) -> OptNd {
        OptNd {
            problem: table.problem().clone(),
            table,
            scan: Scan::default(),
            out_of_range: 0,
            last: None,
        }
    }

    /// Its table.
    pub fn table(&self) -> &OptNdTable {
        &self.table
    }

    /// The last decision with its border flags.
    pub fn last(&self) -> Option<&NdDecision> {
        self.last.as_ref()
    }

    /// Calls at a state outside the grid, or whose optimal successor left
    /// the grid or whose control sat on the u range's edge.
    pub fn out_of_range_calls(&self) -> u64 {
        self.out_of_range
    }
}

impl Controller for OptNd {
    fn name(&self) -> &'static str {
        "opt"
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        let d = self.table.decide(x, &mut self.scan);
        if d.out_of_range() {
            self.out_of_range += 1;
        }
        self.last = Some(d);
        Decision {
            u: d.u,
            value: Some(d.value),
        }
    }

    fn fallbacks(&self) -> Fallbacks {
        Fallbacks {
            out_of_range: self.out_of_range,
            ..Fallbacks::default()
        }
    }
}

/// How well `opt`'s grid resolves one problem: its refinement check
/// against a grid of half the points per axis, and the border counts.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct OptNdAccuracy {
    /// Points per axis of the default grid.
    pub points: usize,
    /// The largest `|du|` (any control) at the checked states between the
    /// default grid and one with `(points + 1) / 2` points per axis.
    pub refinement_du: f64,
    /// The largest `|dJ_0|` there.
    pub refinement_dj: f64,
    /// Grid states of any stage of the default build whose minimiser sat on
    /// the u range's edge.
    pub u_border_in_build: usize,
    /// Grid states of any stage whose optimal successor left the grid (the
    /// grid's border region; see [`StageStats::successor_outside`]).
    pub successor_outside_in_build: usize,
    /// Checked states outside the grid, or whose successor left it, or on
    /// the u range's edge (default grid).
    pub out_of_range_at_states: usize,
}

impl OptNdAccuracy {
    /// The check for `problem` at the states `xs` (builds the coarser table;
    /// the default one comes from the cache).
    pub fn check(problem: &Problem, xs: &[State]) -> Result<OptNdAccuracy> {
        let fine = try_table_for(problem)?;
        let coarse = OptNdTable::build(
            problem,
            &OptNdConfig::with_points(DEFAULT_POINTS.div_ceil(2)),
        )?;
        let mut scan = Scan::default();
        let (mut du, mut dj, mut flagged) = (0.0f64, 0.0f64, 0);
        for x in xs {
            let a = fine.decide(x, &mut scan);
            let b = coarse.decide(x, &mut scan);
            for j in 0..problem.controls() {
                du = du.max((a.u[j] - b.u[j]).abs());
            }
            dj = dj.max((a.value - b.value).abs());
            flagged += usize::from(a.out_of_range());
        }
        Ok(OptNdAccuracy {
            points: DEFAULT_POINTS,
            refinement_du: du,
            refinement_dj: dj,
            u_border_in_build: fine.u_border_in_build(),
            successor_outside_in_build: fine.successor_outside_in_build(),
            out_of_range_at_states: flagged,
        })
    }
}
