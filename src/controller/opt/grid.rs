//! The uniform state grid of `opt` and the range rule that sizes it: the
//! successor range `S` and the Gaussian tails around it (module docs of
//! [`super`], "Grid and range rule").

use crate::error::{Error, Result};
use crate::plant::Plant;
use crate::problem::Problem;

/// The successor range `S` of the range rule (module docs): the smallest
/// interval containing `c +- m` and the drift range of `S +- tail_sds sigma`
/// (joined with the plant's initial states) widened by `m = 1 + 2 sigma`.
///
/// For a drift that grows more slowly than the identity far out (every
/// plant shipped) the iteration settles; it stops when a step moves neither
/// end by more than 1e-12 of the width. For one that does not (an unstable
/// linear part), no finite `S` contains every successor of every state in
/// it: the iteration stops once `S` is [`MAX_GROWTH`] times as wide as where
/// it started, and the minimisers that reach its border are counted
/// ([`super::OptTable::clamped`], reported).
pub fn successor_range(plant: &Plant, sigma: f64, c: f64, tail_sds: f64) -> (f64, f64) {
    let m = 1.0 + 2.0 * sigma;
    let reach = tail_sds * sigma;
    let sweep = plant.x0_grid();
    let xlo = sweep
        .iter()
        .map(|x| x.first())
        .fold(f64::INFINITY, f64::min);
    let xhi = sweep
        .iter()
        .map(|x| x.first())
        .fold(f64::NEG_INFINITY, f64::max);
    let mut s = (c - m, c + m);
    let start = (s.1 - s.0).max(xhi - xlo);
    for _ in 0..500 {
        let (glo, ghi) = ((s.0 - reach).min(xlo), (s.1 + reach).max(xhi));
        let (elo, ehi) = plant.f0_range(glo, ghi);
        let next = (s.0.min(elo - m), s.1.max(ehi + m));
        let width = next.1 - next.0;
        let settled =
            (next.0 - s.0).abs() <= 1e-12 * width && (next.1 - s.1).abs() <= 1e-12 * width;
        s = next;
        if settled || width > MAX_GROWTH * start {
            break;
        }
    }
    s
}

/// How much wider than its start the successor range may grow.
pub const MAX_GROWTH: f64 = 20.0;

/// A uniform grid `x_j = lo + j h`, `j = 0..n`, whose inner points
/// `x_D ..= x_{n-1-D}` (`D h >= tail_sds sigma`) form the successor range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateGrid {
    pub(super) lo: f64,
    pub(super) h: f64,
    pub(super) n: usize,
    pub(super) radius: usize,
}

impl StateGrid {
    /// The grid of the range rule for `problem` ([`successor_range`] with
    /// `config.points` points over it and its noise tails, before any
    /// `config.widen`), and the rule's successor range itself (the grid's
    /// own rounds its end up to a whole cell).
    pub fn for_problem(problem: &Problem, config: &super::OptConfig) -> Result<(Self, (f64, f64))> {
        let (s_lo, s_hi) = successor_range(
            &problem.plant,
            problem.sigma(),
            problem.cost.c(),
            config.tail_sds,
        );
        let grid =
            StateGrid::with_points(s_lo, s_hi, config.points, problem.sigma(), config.tail_sds)?;
        Ok((grid, (s_lo, s_hi)))
    }

    /// The grid whose successor range starts at `s_lo` and covers `[s_lo, s_hi]`
    /// with spacing exactly `h` (the end is rounded up to a whole cell), with
    /// `D = ceil(tail_sds sigma / h)` cells on each side.
    pub fn with_spacing(s_lo: f64, s_hi: f64, h: f64, sigma: f64, tail_sds: f64) -> Result<Self> {
        if !(s_lo.is_finite() && s_hi.is_finite() && s_hi > s_lo) {
            return Err(Error::invalid(
                "opt grid",
                format!("range [{s_lo}, {s_hi}]"),
            ));
        }
        if !(h.is_finite() && h > 0.0 && sigma > 0.0 && tail_sds > 0.0) {
            return Err(Error::invalid(
                "opt grid",
                format!("spacing {h}, sigma {sigma}, tail {tail_sds}"),
            ));
        }
        let cells = ((s_hi - s_lo) / h - 1e-9).ceil().max(3.0);
        let radius = (tail_sds * sigma / h - 1e-9).ceil().max(1.0);
        let n = cells + 1.0 + 2.0 * radius;
        if n > 5e7 {
            return Err(Error::invalid("opt grid", format!("{n} points")));
        }
        let radius = radius as usize;
        Ok(StateGrid {
            lo: s_lo - radius as f64 * h,
            h,
            n: n as usize,
            radius,
        })
    }

    /// About `points` points over `[s_lo - tail_sds sigma, s_hi + tail_sds sigma]`.
    pub fn with_points(
        s_lo: f64,
        s_hi: f64,
        points: usize,
        sigma: f64,
        tail_sds: f64,
    ) -> Result<Self> {
        if points < 8 {
            return Err(Error::invalid("opt grid", format!("{points} points")));
        }
        let h = (s_hi - s_lo + 2.0 * tail_sds * sigma) / (points - 1) as f64;
        StateGrid::with_spacing(s_lo, s_hi, h, sigma, tail_sds)
    }

    /// Number of points `n`.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Always false (a grid has at least 8 points).
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Spacing `h`.
    pub fn spacing(&self) -> f64 {
        self.h
    }

    /// Point `j`.
    #[inline]
    pub fn x(&self, j: usize) -> f64 {
        self.lo + j as f64 * self.h
    }

    /// All points.
    pub fn points(&self) -> Vec<f64> {
        (0..self.n).map(|j| self.x(j)).collect()
    }

    /// `(x_0, x_{n-1})`.
    pub fn range(&self) -> (f64, f64) {
        (self.x(0), self.x(self.n - 1))
    }

    /// `D`: cells between the grid's ends and the successor range.
    pub fn tail_radius(&self) -> usize {
        self.radius
    }

    /// Indices `D ..= n-1-D` of the successor points.
    pub fn successor_indices(&self) -> std::ops::RangeInclusive<usize> {
        self.radius..=self.n - 1 - self.radius
    }

    /// The successor range `S = [x_D, x_{n-1-D}]`.
    pub fn successor_range(&self) -> (f64, f64) {
        (self.x(self.radius), self.x(self.n - 1 - self.radius))
    }
}
