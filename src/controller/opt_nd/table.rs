//! The offline solution of one problem: the backward DP on the tensor grid
//! (stages N-1 .. 1), `Q_1` for run time, and the build's statistics.

// Index loops read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use std::time::Instant;

use super::grid::{closed_loops, widen, Frame, Hull, Lq, RangeReport, RULE_POINTS, RULE_ROUNDS};
use super::kernel::{AxisKernel, KernelRule};
use super::minimise::{Objective, Outcome, Scan};
use super::spline::{Axis, FitScratch, TensorSpline};
use super::OptNdConfig;
use crate::error::{Error, Result};
use crate::problem::Problem;
use crate::vector::{Control, MAX_CONTROLS};

/// What one stage of the build met, over all grid states.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct StageStats {
    /// The stage `k` (`J_k` computed).
    pub stage: usize,
    /// Grid states minimised.
    pub states: usize,
    /// States whose minimiser stayed on the edge of the u range after its
    /// widenings.
    pub u_border: usize,
    /// States whose optimal successor mean lies outside the grid (Q
    /// extrapolated there): expected near the grid's border, where the
    /// plant moves states outward; never for the closed loops' states.
    pub successor_outside: usize,
    /// The smallest and largest optimal control, per control.
    pub u_min: [f64; 2],
    pub u_max: [f64; 2],
    /// Objective evaluations of the stage.
    pub evaluations: u64,
}

/// The offline solution of one problem.
#[derive(Clone, Debug)]
pub struct OptNdTable {
    problem: Problem,
    config: OptNdConfig,
    frame: Frame,
    lq: Lq,
    range: RangeReport,
    solved: Solved,
    build_seconds: f64,
}

/// The DP on one box.
#[derive(Clone, Debug)]
struct Solved {
    axes: Vec<Axis>,
    rules: Vec<KernelRule>,
    /// `Q_1 = E[J_1(s + w)]` (`E[gN]` for N = 1), in grid coordinates.
    q1: TensorSpline,
    /// The optimal controls of stage 1 at the grid states (N >= 2), hints
    /// for run time.
    u1: Option<Vec<[f64; 2]>>,
    stats: Vec<StageStats>,
}

/// What one run-time decision found.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct NdDecision {
    pub u: Control,
    /// `J_0(x)`.
    pub value: f64,
    /// The measured state lies outside the grid.
    pub state_outside: bool,
    /// See [`Outcome`].
    pub successor_outside: bool,
    pub u_border: bool,
}

impl NdDecision {
    /// Whether anything left the grid or the u range.
    pub fn out_of_range(&self) -> bool {
        self.state_outside || self.successor_outside || self.u_border
    }
}

impl OptNdTable {
    /// Runs the DP for `problem` (n, m in {1, 2}) on the grid of the range
    /// rule.
    ///
    /// # Errors
    /// Dimensions beyond 2, an invalid configuration, a plant not finite on
    /// the grid (non-finite values).
    pub fn build(problem: &Problem, config: &OptNdConfig) -> Result<OptNdTable> {
        let t0 = Instant::now();
        let (n, m) = (problem.states(), problem.controls());
        if !(1..=2).contains(&n) || !(1..=2).contains(&m) {
            return Err(Error::invalid(
                "opt",
                format!("{n} states and {m} controls (opt solves 1 or 2 of each)"),
            ));
        }
        let valid = config.tail_sds > 0.0 && config.enlarge >= 1.0 && config.margin_sds >= 0.0;
        if config.points < 5 || !valid {
            return Err(Error::invalid("opt", format!("configuration {config:?}")));
        }
        let frame = Frame::of(&problem.noise);
        let lq = Lq::new(problem)?;
        // The range rule (module docs): a coarse opt on a provisional box,
        // its closed loops' hull, the box grown until that hull (widened)
        // lies inside it and no closed-loop decision left its grid.
        let mut start = Hull::empty();
        for x in problem.plant.x0_grid() {
            start.include(&frame, &x);
        }
        start.include(&frame, problem.cost.x_ref());
        let mut pad = [0.0; 2];
        for a in 0..n {
            pad[a] =
                (0.5 * (start.hi[a] - start.lo[a])).max(2.0 * config.margin_sds * frame.std()[a]);
        }
        let mut round = 0;
        let (hull, report) = loop {
            round += 1;
            let mut provisional = start;
            for a in 0..n {
                provisional.lo[a] -= pad[a];
                provisional.hi[a] += pad[a];
            }
            let coarse =
                Solved::solve(problem, config, &frame, &lq, &provisional, RULE_POINTS, 1.0)?;
            let mut hull = Hull::empty();
            let mut scan = Scan::default();
            let (runs, steps, flagged) = closed_loops(problem, &frame, &mut hull, |x, u| {
                let d = coarse.decide(problem, &frame, &lq, x, &mut scan);
                u[..m].copy_from_slice(&d.u);
                d.out_of_range()
            });
            let need = widen(&hull, &frame, config);
            let inside =
                (0..n).all(|a| need.lo[a] >= provisional.lo[a] && need.hi[a] <= provisional.hi[a]);
            let report = RangeReport {
                hull_lo: hull.lo,
                hull_hi: hull.hi,
                lo: need.lo,
                hi: need.hi,
                coarse_lo: provisional.lo,
                coarse_hi: provisional.hi,
                steps,
                runs,
                rounds: round,
                flagged,
            };
            if (inside && flagged == 0) || round == RULE_ROUNDS {
                break (need, report);
            }
            for a in 0..n {
                pad[a] = 2.0
                    * pad[a]
                        .max(start.lo[a] - need.lo[a])
                        .max(need.hi[a] - start.hi[a]);
            }
        };
        let solved = Solved::solve(
            problem,
            config,
            &frame,
            &lq,
            &hull,
            config.points,
            config.enlarge,
        )?;
        Ok(OptNdTable {
            problem: problem.clone(),
            config: *config,
            frame,
            lq,
            range: report,
            solved,
            build_seconds: t0.elapsed().as_secs_f64(),
        })
    }

    /// The problem it solves.
    pub fn problem(&self) -> &Problem {
        &self.problem
    }

    /// Its build options.
    pub fn config(&self) -> &OptNdConfig {
        &self.config
    }

    /// The grid's coordinates.
    pub fn frame(&self) -> &Frame {
        &self.frame
    }

    /// The range rule's closed-loop hull and box.
    pub fn range(&self) -> &RangeReport {
        &self.range
    }

    /// The grid's axes (grid coordinates).
    pub fn axes(&self) -> &[Axis] {
        &self.solved.axes
    }

    /// The expectation rule of each axis.
    pub fn kernel_rules(&self) -> &[KernelRule] {
        &self.solved.rules
    }

    /// Grid points in all.
    pub fn points(&self) -> usize {
        self.solved.axes.iter().map(|a| a.len).product()
    }

    /// `Q_1`.
    pub fn q1(&self) -> &TensorSpline {
        &self.solved.q1
    }

    /// Per stage `1..N-1`, what the build met.
    pub fn stats(&self) -> &[StageStats] {
        &self.solved.stats
    }

    /// Grid states of all stages whose minimiser sat on the u range's edge.
    pub fn u_border_in_build(&self) -> usize {
        self.solved.stats.iter().map(|s| s.u_border).sum()
    }

    /// Grid states of all stages whose optimal successor left the grid.
    pub fn successor_outside_in_build(&self) -> usize {
        self.solved.stats.iter().map(|s| s.successor_outside).sum()
    }

    /// Wall time of the build, seconds.
    pub fn build_seconds(&self) -> f64 {
        self.build_seconds
    }

    /// Whether the state `x` lies on the grid.
    pub fn contains(&self, x: &[f64]) -> bool {
        let mut y = [0.0; 2];
        self.frame.to_grid(x, &mut y);
        self.solved.q1.contains(&y[..self.problem.states()])
    }

    /// Stage 0 at the measured state `x`: the minimisation itself, with
    /// `u_ref`, the LQ control and the stage-1 control of the nearest grid
    /// state as candidates. Allocation-free given `scan`.
    pub fn decide(&self, x: &[f64], scan: &mut Scan) -> NdDecision {
        self.solved
            .decide(&self.problem, &self.frame, &self.lq, x, scan)
    }
}

impl Solved {
    /// The DP on the box `hull` with `points` per axis (scaled by `enlarge`
    /// about the box's centre at the same spacing).
    fn solve(
        problem: &Problem,
        config: &OptNdConfig,
        frame: &Frame,
        lq: &Lq,
        hull: &Hull,
        points: usize,
        enlarge: f64,
    ) -> Result<Solved> {
        let (n, m) = (problem.states(), problem.controls());
        let mut axes = Vec::with_capacity(n);
        for a in 0..n {
            let (lo, hi) = (hull.lo[a], hull.hi[a]);
            let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
            let cells = ((points - 1) as f64 * enlarge).round() as usize;
            let half = half * cells as f64 / (points - 1) as f64;
            axes.push(Axis::new(mid - half, mid + half, cells + 1)?);
        }
        let kernels: Vec<AxisKernel> = (0..n)
            .map(|a| AxisKernel::new(axes[a].h, frame.std()[a], config.tail_sds, None))
            .collect();
        let rules = kernels.iter().map(AxisKernel::rule).collect();
        let total: usize = axes.iter().map(|a| a.len).product();
        // Grid states in state coordinates, row-major (last axis fastest).
        let states: Vec<[f64; 2]> = (0..total)
            .map(|g| {
                let mut y = [0.0; 2];
                if n == 1 {
                    y[0] = axes[0].x(g);
                } else {
                    y[0] = axes[0].x(g / axes[1].len);
                    y[1] = axes[1].x(g % axes[1].len);
                }
                let mut x = [0.0; 2];
                frame.to_state(&y, &mut x);
                x
            })
            .collect();
        let cost = &problem.cost;
        let mut values: Vec<f64> = states
            .iter()
            .map(|x| problem.with_penalty(cost.terminal(&x[..n]), &x[..n]))
            .collect();
        let mut scratch = FitScratch::default();
        let mut q = expectation(&axes, &kernels, &values, &mut scratch)?;
        let mut stats = Vec::new();
        let mut u_next: Option<Vec<[f64; 2]>> = None;
        let mut scan = Scan::default();
        for k in (1..problem.horizon).rev() {
            let obj = Objective {
                plant: &problem.plant,
                cost,
                frame,
                q: &q,
                n,
                m,
                bounds: &problem.bounds,
            };
            let mut st = StageStats {
                stage: k,
                states: total,
                u_border: 0,
                successor_outside: 0,
                u_min: [f64::INFINITY; 2],
                u_max: [f64::NEG_INFINITY; 2],
                evaluations: 0,
            };
            let mut u_k = Vec::with_capacity(total);
            for (g, x) in states.iter().enumerate() {
                let mut cands = [[0.0; 2]; 3];
                let mut nc = 2;
                cands[0][..m].copy_from_slice(cost.u_ref());
                lq.control(&x[..n], cost.x_ref(), cost.u_ref(), &mut cands[1]);
                if let Some(prev) = &u_next {
                    cands[2] = prev[g];
                    nc = 3;
                }
                let out = obj.minimise(&x[..n], &cands[..nc], &mut scan);
                if !out.value.is_finite() {
                    return Err(Error::Numerical(format!(
                        "opt: non-finite J_{k} at x = {:?} (plant '{}')",
                        &x[..n],
                        problem.plant.name()
                    )));
                }
                record(&mut st, &out, m);
                values[g] = problem.with_penalty(out.value, &x[..n]);
                u_k.push(out.u);
            }
            stats.push(st);
            q = expectation(&axes, &kernels, &values, &mut scratch)?;
            u_next = Some(u_k);
        }
        stats.reverse();
        Ok(Solved {
            axes,
            rules,
            q1: q,
            u1: u_next,
            stats,
        })
    }

    fn decide(
        &self,
        problem: &Problem,
        frame: &Frame,
        lq: &Lq,
        x: &[f64],
        scan: &mut Scan,
    ) -> NdDecision {
        let (n, m) = (problem.states(), problem.controls());
        let cost = &problem.cost;
        let mut cands = [[0.0; 2]; 3];
        let mut nc = 2;
        cands[0][..m].copy_from_slice(cost.u_ref());
        lq.control(&x[..n], cost.x_ref(), cost.u_ref(), &mut cands[1]);
        let mut y = [0.0; 2];
        frame.to_grid(x, &mut y);
        let inside = self.q1.contains(&y[..n]);
        if let (Some(u1), true) = (&self.u1, inside) {
            let mut g = 0;
            for a in 0..n {
                let ax = &self.axes[a];
                let j = (((y[a] - ax.lo) / ax.h).round() as usize).min(ax.len - 1);
                g = g * ax.len + j;
            }
            cands[2] = u1[g];
            nc = 3;
        }
        let obj = Objective {
            plant: &problem.plant,
            cost,
            frame,
            q: &self.q1,
            n,
            m,
            bounds: &problem.bounds,
        };
        let out = obj.minimise(&x[..n], &cands[..nc], scan);
        let mut u = Control::zeros(m);
        u.copy_from_slice(&out.u[..m]);
        debug_assert!(m <= MAX_CONTROLS);
        NdDecision {
            u,
            value: problem.with_penalty(out.value, &x[..n]),
            state_outside: !inside,
            successor_outside: out.successor_outside,
            u_border: out.u_border,
        }
    }
}

fn record(st: &mut StageStats, out: &Outcome, m: usize) {
    st.u_border += usize::from(out.u_border);
    st.successor_outside += usize::from(out.successor_outside);
    st.evaluations += u64::from(out.evaluations);
    for j in 0..m {
        st.u_min[j] = st.u_min[j].min(out.u[j]);
        st.u_max[j] = st.u_max[j].max(out.u[j]);
    }
}

/// `Q = E[F(y + w)]` at every grid point (F the extended tensor spline of
/// `values`), by one convolution pass per axis, and Q's own tensor spline.
pub fn expectation(
    axes: &[Axis],
    kernels: &[AxisKernel],
    values: &[f64],
    scratch: &mut FitScratch,
) -> Result<TensorSpline> {
    let q = expectation_values(axes, kernels, values, scratch)?;
    TensorSpline::fit(axes, &q, scratch)
}

/// The values of [`expectation`] at the grid points (row-major).
pub fn expectation_values(
    axes: &[Axis],
    kernels: &[AxisKernel],
    values: &[f64],
    scratch: &mut FitScratch,
) -> Result<Vec<f64>> {
    if axes.len() == 1 {
        let mut out = vec![0.0; axes[0].len];
        scratch.fit_line(&axes[0], values)?;
        kernels[0].convolve(scratch.coefs(), axes[0].h, &mut out);
        return Ok(out);
    }
    let (p0, p1) = (axes[0].len, axes[1].len);
    // Along axis 0 for every i1.
    let mut g = vec![0.0; p0 * p1];
    let mut line = vec![0.0; p0];
    let mut out = vec![0.0; p0];
    for i1 in 0..p1 {
        for i0 in 0..p0 {
            line[i0] = values[i0 * p1 + i1];
        }
        scratch.fit_line(&axes[0], &line)?;
        kernels[0].convolve(scratch.coefs(), axes[0].h, &mut out);
        for i0 in 0..p0 {
            g[i0 * p1 + i1] = out[i0];
        }
    }
    // Along axis 1 for every i0.
    let mut q = vec![0.0; p0 * p1];
    for i0 in 0..p0 {
        scratch.fit_line(&axes[1], &g[i0 * p1..(i0 + 1) * p1])?;
        kernels[1].convolve(scratch.coefs(), axes[1].h, &mut q[i0 * p1..(i0 + 1) * p1]);
    }
    Ok(q)
}
