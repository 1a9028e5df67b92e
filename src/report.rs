//! The headless report (docs/ALGORITHMS.md#report-schema): one JSON document
//! and one CSV table per (plant, sigma), built from a Monte-Carlo result, and
//! written atomically (a temporary file in the target directory, renamed when
//! complete).

use std::io::Write;
use std::path::Path;

use serde::Serialize;

use crate::controller::opt::OptAccuracy;
use crate::controller::{ControllerKind, ControllerOptions};
use crate::error::{Error, Result};
use crate::problem::{Cost, Noise};
use crate::sim::montecarlo::{McConfig, McResult};
use crate::sim::stats::{wilson95, StepCounts, StepTime};
use crate::vector::Points;

/// The offline table of `static` in several dimensions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StaticNdBuild {
    pub points: usize,
    pub controls: usize,
    pub build_s: f64,
}

/// One controller's line of the report.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ControllerReport {
    pub name: &'static str,
    /// Mean closed-loop cost per x0.
    pub mean_cost: Vec<f64>,
    /// Its standard error per x0.
    pub stderr: Vec<f64>,
    /// The first control from each x0 (a number per x0 for the thesis'
    /// scalar problem, a list of m otherwise).
    pub u0: Points<{ crate::vector::MAX_CONTROLS }>,
    /// Per-step controller wall time over all Monte-Carlo calls.
    pub step_time_s: Option<StepTime>,
    /// Median call time on identical states relative to init (Table 4.3).
    pub relative_time: Option<f64>,
    /// The thesis' Table 4.3 ratio, where it measured one.
    pub thesis_relative_time: Option<f64>,
    /// Calls whose control came from a fallback (global minimiser or DP-to-init).
    pub fallbacks: u64,
    /// Continuation steps that were halved (same solution, more work).
    pub halved_steps: u64,
    /// Calls at states beyond the controller's offline table (`static`,
    /// `opt`; see [`crate::controller::Fallbacks::out_of_range`]).
    pub out_of_range: u64,
    /// Runs per x0 this controller did.
    pub runs: usize,
    /// `100 (cost - cost_opt) / cost_opt` per x0 from paired differences, when
    /// `opt` was run.
    pub gap_to_opt_pct: Option<Vec<f64>>,
    /// Standard error of that gap (paired, on the common noise).
    pub gap_to_opt_stderr_pct: Option<Vec<f64>>,
    /// With bounds on the controls: per x0, the share of closed-loop steps
    /// whose applied control was on a bound.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bound_active_share: Option<Vec<f64>>,
    /// With state constraints: per constraint, how often the closed loops
    /// violated it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub violations: Option<Vec<Violations>>,
    /// With state constraints: calls whose chance constraints could not be
    /// met and that solved the soft form instead (tree, saa, moments).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub infeasible: Option<u64>,
}

/// How often one state constraint was violated: per x0, the share of
/// closed-loop steps whose successor state has `h(x) > 0`, with the Wilson
/// 95 % interval of that frequency, beside the constraint's target `epsilon`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Violations {
    pub constraint: String,
    pub epsilon: f64,
    pub frequency: Vec<f64>,
    pub ci95: Vec<[f64; 2]>,
    /// Steps counted per x0 (runs x steps), and of those the violations.
    pub steps: Vec<u64>,
    pub violated: Vec<u64>,
}

impl Violations {
    /// Constraint `j`'s violations from the counts per x0.
    pub fn of(c: &crate::problem::Constraint, j: usize, counts: &[StepCounts]) -> Violations {
        Violations {
            constraint: c.name().to_string(),
            epsilon: c.epsilon,
            frequency: counts.iter().map(|n| n.violation_frequency(j)).collect(),
            ci95: counts
                .iter()
                .map(|n| {
                    let (lo, hi) = wilson95(n.violations[j], n.steps);
                    [lo, hi]
                })
                .collect(),
            steps: counts.iter().map(|n| n.steps).collect(),
            violated: counts.iter().map(|n| n.violations[j]).collect(),
        }
    }

    /// Over all x0: the pooled frequency with its interval.
    pub fn pooled(&self) -> (f64, [f64; 2]) {
        let steps: u64 = self.steps.iter().sum();
        let k: u64 = self.violated.iter().sum();
        let (lo, hi) = wilson95(k, steps);
        (
            if steps == 0 {
                0.0
            } else {
                k as f64 / steps as f64
            },
            [lo, hi],
        )
    }
}

/// The per-(plant, sigma) report.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Report {
    pub plant: String,
    /// The plant's f0, as written (scalar form), else its expressions
    /// joined with `; `.
    pub plant_f0: String,
    /// The noise: a number for one state, the standard deviations per state,
    /// or `{"cov": [[..], ..]}`.
    pub sigma: Noise,
    /// The thesis' cost form's a and c (absent for another cost: see `cost`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub a: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub c: Option<f64>,
    /// The names of the states and controls (plants in several dimensions).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub states: Option<Vec<String>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub controls: Option<Vec<String>>,
    /// Q, R, P, x_ref and u_ref, when the cost is not of the thesis' form.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cost: Option<Cost>,
    pub horizon: usize,
    pub steps: usize,
    pub runs: usize,
    pub seed: u64,
    /// The initial states (numbers for the thesis' scalar problem, lists of
    /// n otherwise).
    pub x0: Points<{ crate::vector::MAX_STATES }>,
    /// The controls' bounds, `[[lo, hi], ...]` per control (an open side
    /// null), when the problem has any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bounds: Option<crate::problem::Bounds>,
    /// The state constraints, when the problem has any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub constraints: Option<crate::problem::Constraints>,
    pub controllers: Vec<ControllerReport>,
    /// Worker threads used.
    pub threads: usize,
    /// Wall time of the Monte-Carlo simulation, seconds.
    pub elapsed_s: f64,
    /// States used for the relative-time measurement (Table 4.3).
    pub timing_states: usize,
    /// `opt`'s own accuracy check on this plant, when `opt` ran.
    pub opt_accuracy: Option<OptAccuracy>,
    /// The same for `opt` on a plant in several dimensions.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub opt_nd_accuracy: Option<crate::controller::opt_nd::OptNdAccuracy>,
    /// `static` on a plant in several dimensions: its table's states per
    /// axis, controls per control and build time (seconds, opt's range rule
    /// included), when it ran.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub static_nd_table: Option<StaticNdBuild>,
    /// The options of today's methods, when any differs from its default
    /// (absent: every default, docs/ALGORITHMS.md#todays-methods).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub controller_options: Option<ControllerOptions>,
}

/// Keys whose values depend on the machine, not on the seed.
pub const TIMING_KEYS: [&str; 5] = [
    "step_time_s",
    "relative_time",
    "elapsed_s",
    "threads",
    "timing_states",
];

impl Report {
    /// Builds the report; `timing` holds the median call time per controller
    /// on identical states (init's included for the ratio).
    pub fn new(
        config: &McConfig,
        result: &McResult,
        timing: &[(ControllerKind, f64)],
        timing_states: usize,
    ) -> Report {
        let init_time = timing
            .iter()
            .find(|(k, _)| *k == ControllerKind::Init)
            .map(|&(_, t)| t);
        let opt = result.controller(ControllerKind::Opt);
        let controllers = result
            .controllers
            .iter()
            .map(|c| {
                let own_time = timing.iter().find(|(k, _)| *k == c.kind).map(|&(_, t)| t);
                let relative_time = match (own_time, init_time) {
                    (Some(t), Some(i)) if i > 0.0 => Some(t / i),
                    _ => None,
                };
                let (gap, gap_se) = match (opt, result.paired(c.kind, ControllerKind::Opt)) {
                    (Some(o), Some(p)) => {
                        let base: Vec<f64> = o.cost.iter().map(|w| w.mean()).collect();
                        (
                            Some(p.iter().zip(&base).map(|(d, b)| 100.0 * d.0 / b).collect()),
                            Some(p.iter().zip(&base).map(|(d, b)| 100.0 * d.1 / b).collect()),
                        )
                    }
                    (Some(_), None) if c.kind == ControllerKind::Opt => (
                        Some(vec![0.0; config.x0.len()]),
                        Some(vec![0.0; config.x0.len()]),
                    ),
                    _ => (None, None),
                };
                ControllerReport {
                    name: c.kind.name(),
                    mean_cost: c.cost.iter().map(|w| w.mean()).collect(),
                    stderr: c.cost.iter().map(|w| w.stderr()).collect(),
                    u0: Points {
                        values: c.u0.clone(),
                        flat: config.problem.plant.is_scalar_affine(),
                    },
                    step_time_s: StepTime::of(&c.step_times),
                    relative_time,
                    thesis_relative_time: c.kind.thesis_relative_time(),
                    fallbacks: c.fallbacks.total(),
                    halved_steps: c.fallbacks.halved_steps,
                    out_of_range: c.fallbacks.out_of_range,
                    runs: c.runs,
                    gap_to_opt_pct: gap,
                    gap_to_opt_stderr_pct: gap_se,
                    bound_active_share: config
                        .problem
                        .is_bounded()
                        .then(|| c.counts.iter().map(|n| n.active_share()).collect()),
                    violations: (!config.problem.constraints.is_empty()).then(|| {
                        config
                            .problem
                            .constraints
                            .iter()
                            .enumerate()
                            .map(|(j, k)| Violations::of(k, j, &c.counts))
                            .collect()
                    }),
                    infeasible: (!config.problem.constraints.is_empty())
                        .then_some(c.fallbacks.infeasible),
                }
            })
            .collect();
        let problem = &config.problem;
        let thesis_cost = problem.cost.is_scalar_thesis();
        let names = |v: Vec<&str>| {
            (!problem.plant.is_scalar_affine()).then(|| v.iter().map(|s| s.to_string()).collect())
        };
        Report {
            plant: problem.plant.name().to_string(),
            plant_f0: problem.plant.f0_source().to_string(),
            sigma: problem.noise,
            a: thesis_cost.then(|| problem.cost.a()),
            c: thesis_cost.then(|| problem.cost.c()),
            states: names(problem.plant.state_names()),
            controls: names(problem.plant.control_names()),
            cost: (!thesis_cost).then_some(problem.cost),
            horizon: problem.horizon,
            steps: config.steps,
            runs: config.runs,
            seed: config.seed,
            x0: Points {
                values: config.x0.clone(),
                flat: problem.plant.is_scalar_affine(),
            },
            bounds: problem.is_bounded().then_some(problem.bounds),
            constraints: (!problem.constraints.is_empty()).then(|| problem.constraints.clone()),
            controllers,
            threads: config.threads,
            elapsed_s: result.elapsed,
            timing_states,
            opt_accuracy: None,
            opt_nd_accuracy: None,
            static_nd_table: None,
            controller_options: (config.controller_options != ControllerOptions::default())
                .then_some(config.controller_options),
        }
    }

    /// The line of controller `kind`, if it was run.
    pub fn controller(&self, kind: ControllerKind) -> Option<&ControllerReport> {
        self.controllers.iter().find(|r| r.name == kind.name())
    }

    /// Every number must be finite: a NaN or infinity is an error, not output
    /// (a single run gives no standard error, so ask for at least two).
    pub fn check_finite(&self) -> Result<()> {
        let bad = |what: &str, name: &str| {
            Err(Error::Numerical(format!(
                "non-finite {what} for {name} in the report (at least 2 runs are needed for a standard error)"
            )))
        };
        for c in &self.controllers {
            if c.u0.iter().any(|u| !u.is_finite()) {
                return bad("u0", c.name);
            }
            let lists = [
                Some(&c.mean_cost),
                Some(&c.stderr),
                c.gap_to_opt_pct.as_ref(),
                c.gap_to_opt_stderr_pct.as_ref(),
            ];
            for (what, list) in [
                "mean_cost",
                "stderr",
                "gap_to_opt_pct",
                "gap_to_opt_stderr_pct",
            ]
            .iter()
            .zip(lists)
            {
                if list.is_some_and(|v| v.iter().any(|x| !x.is_finite())) {
                    return bad(what, c.name);
                }
            }
            if c.relative_time.is_some_and(|x| !x.is_finite()) {
                return bad("relative_time", c.name);
            }
            if let Some(t) = c.step_time_s {
                if !(t.median.is_finite() && t.p90.is_finite()) {
                    return bad("step_time_s", c.name);
                }
            }
        }
        if self
            .opt_accuracy
            .is_some_and(|a| !a.refinement_du.is_finite())
            || self
                .opt_nd_accuracy
                .is_some_and(|a| !(a.refinement_du.is_finite() && a.refinement_dj.is_finite()))
        {
            return bad("refinement_du", "opt");
        }
        Ok(())
    }

    /// The JSON document (pretty-printed), after [`Report::check_finite`].
    pub fn to_json(&self) -> Result<String> {
        self.check_finite()?;
        serde_json::to_string_pretty(self)
            .map_err(|e| Error::Numerical(format!("cannot encode the report: {e}")))
    }

    /// The CSV table: one row per (controller, x0). For a plant in several
    /// dimensions the columns `sigma`, `x0` and `u0` become one per state or
    /// control (`sigma_cA`, `x0_cA`, `u0_u`, ...; a full covariance adds
    /// `noise_cov`, its rows).
    pub fn to_csv(&self) -> Result<String> {
        self.check_finite()?;
        let (sigma_h, x0_h, u0_h) = match (&self.states, &self.controls) {
            (Some(st), Some(ct)) => {
                let cols = |p: &str, names: &[String]| {
                    names
                        .iter()
                        .map(|n| format!("{p}_{n}"))
                        .collect::<Vec<_>>()
                        .join(",")
                };
                let mut sigma = cols("sigma", st);
                if !self.sigma.is_diagonal() {
                    sigma.push_str(",noise_cov");
                }
                (sigma, cols("x0", st), cols("u0", ct))
            }
            _ => ("sigma".to_string(), "x0".to_string(), "u0".to_string()),
        };
        let mut extra = String::new();
        if self.bounds.is_some() {
            extra.push_str(",bound_active_share");
        }
        if let Some(cs) = &self.constraints {
            for name in cs.names() {
                extra.push_str(&format!(
                    ",viol_{name},viol_{name}_ci95_lo,viol_{name}_ci95_hi"
                ));
            }
        }
        let mut out = format!(
            "plant,plant_f0,{sigma_h},controller,{x0_h},runs,mean_cost,stderr,{u0_h},gap_to_opt_pct,gap_to_opt_stderr_pct,step_time_median_s,step_time_p90_s,relative_time,fallbacks,out_of_range{extra}\n",
        );
        let opt = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x}"));
        let join = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x}"))
                .collect::<Vec<_>>()
                .join(",")
        };
        let mut sigma = join(self.sigma.std());
        if !self.sigma.is_diagonal() {
            sigma.push_str(&format!(",\"{}\"", join(self.sigma.cov())));
        }
        for c in &self.controllers {
            for (i, x0) in self.x0.iter().enumerate() {
                let mut active = c
                    .bound_active_share
                    .as_ref()
                    .map_or(String::new(), |v| format!(",{}", v[i]));
                for v in c.violations.iter().flatten() {
                    active.push_str(&format!(
                        ",{},{},{}",
                        v.frequency[i], v.ci95[i][0], v.ci95[i][1]
                    ));
                }
                out.push_str(&format!(
                    "{},\"{}\",{},{},{},{},{},{},{},{},{},{},{},{},{},{}{active}\n",
                    self.plant,
                    self.plant_f0,
                    sigma,
                    c.name,
                    join(x0),
                    c.runs,
                    c.mean_cost[i],
                    c.stderr[i],
                    join(&c.u0[i]),
                    opt(c.gap_to_opt_pct.as_ref().map(|g| g[i])),
                    opt(c.gap_to_opt_stderr_pct.as_ref().map(|g| g[i])),
                    opt(c.step_time_s.map(|t| t.median)),
                    opt(c.step_time_s.map(|t| t.p90)),
                    opt(c.relative_time),
                    c.fallbacks,
                    c.out_of_range
                ));
            }
        }
        Ok(out)
    }

    /// A plain-text summary for the terminal.
    pub fn summary(&self) -> String {
        let cost = match (self.a, self.c) {
            (Some(a), Some(c)) => format!("a={a} c={c}"),
            _ => "cost of the plant".to_string(),
        };
        let what = if self.states.is_some() { "f" } else { "f0" };
        let mut s = format!(
            "{} ({what} = {}) sigma={} {cost} N={} T={} runs={} seed={} ({} threads, {:.1} s)\n\n",
            self.plant,
            self.plant_f0,
            self.sigma.label(),
            self.horizon,
            self.steps,
            self.runs,
            self.seed,
            self.threads,
            self.elapsed_s
        );
        let x0_text: Vec<String> = self
            .x0
            .iter()
            .map(|x| {
                let parts: Vec<String> = x.iter().map(|v| format!("{v:.3}")).collect();
                if parts.len() == 1 {
                    parts[0].clone()
                } else {
                    format!("({})", parts.join(", "))
                }
            })
            .collect();
        let w = x0_text
            .iter()
            .map(|t| t.chars().count())
            .max()
            .unwrap_or(2)
            .max(8);
        s.push_str(&format!("{:>w$}", "x0"));
        for c in &self.controllers {
            s.push_str(&format!(" {:>22}", c.name));
        }
        s.push('\n');
        for (i, x0) in x0_text.iter().enumerate() {
            s.push_str(&format!("{x0:>w$}"));
            for c in &self.controllers {
                let cell = format!("{:.4} ± {:.4}", c.mean_cost[i], c.stderr[i]);
                s.push_str(&format!(" {cell:>22}"));
            }
            s.push('\n');
        }
        s.push_str(&format!(
            "\n{:<18} {:>8} {:>12} {:>12} {:>10} {:>8} {:>10} {:>10}\n",
            "controller", "runs", "median", "p90", "rel. time", "thesis", "gap opt %", "fallbacks"
        ));
        for c in &self.controllers {
            let f = |v: Option<f64>, p: usize| v.map_or("—".to_string(), |x| format!("{x:.p$}"));
            let gap = c
                .gap_to_opt_pct
                .as_ref()
                .map(|g| g.iter().sum::<f64>() / g.len() as f64);
            s.push_str(&format!(
                "{:<18} {:>8} {:>12} {:>12} {:>10} {:>8} {:>10} {:>10}\n",
                c.name,
                c.runs,
                c.step_time_s.map_or("—".into(), |t| duration(t.median)),
                c.step_time_s.map_or("—".into(), |t| duration(t.p90)),
                f(c.relative_time, 3),
                f(c.thesis_relative_time, 2),
                f(gap, 2),
                c.fallbacks
            ));
        }
        if let Some(b) = &self.bounds {
            let shares: Vec<String> = self
                .controllers
                .iter()
                .filter_map(|c| {
                    let v = c.bound_active_share.as_ref()?;
                    let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
                    Some(format!("{} {:.1} %", c.name, 100.0 * mean))
                })
                .collect();
            s.push_str(&format!(
                "
bounds u in {}; steps with a control on a bound (mean over x0): {}
",
                b.text(" x "),
                shares.join(", ")
            ));
        }
        if let Some(cs) = &self.constraints {
            for (j, k) in cs.iter().enumerate() {
                let cells: Vec<String> = self
                    .controllers
                    .iter()
                    .filter_map(|c| {
                        let v = &c.violations.as_ref()?[j];
                        let (f, [lo, hi]) = v.pooled();
                        Some(format!(
                            "{} {:.2} % [{:.2}, {:.2}]",
                            c.name,
                            100.0 * f,
                            100.0 * lo,
                            100.0 * hi
                        ))
                    })
                    .collect();
                s.push_str(&format!(
                    "\nconstraint {} ({} <= 0, target P[violation] <= {:.0} %): violated in {} of the steps (95 % interval)\n",
                    k.name(),
                    k.source(),
                    100.0 * k.epsilon,
                    cells.join(", ")
                ));
            }
        }
        let infeasible: Vec<String> = self
            .controllers
            .iter()
            .filter(|c| c.infeasible.is_some_and(|n| n > 0))
            .map(|c| format!("{} {}", c.name, c.infeasible.unwrap_or(0)))
            .collect();
        if !infeasible.is_empty() {
            s.push_str(&format!(
                "calls whose chance constraints could not be met (solved in the soft form): {}\n",
                infeasible.join(", ")
            ));
        }
        let beyond: Vec<String> = self
            .controllers
            .iter()
            .filter(|c| c.out_of_range > 0)
            .map(|c| format!("{} {}", c.name, c.out_of_range))
            .collect();
        if !beyond.is_empty() {
            s.push_str(&format!(
                "\ncalls at states beyond the offline tables (edge control held / successor on the border): {}\n",
                beyond.join(", ")
            ));
        }
        if let Some(t) = &self.static_nd_table {
            s.push_str(&format!(
                "static: table of {} states per axis and {} controls per control, built in {:.2} s\n",
                t.points, t.controls, t.build_s
            ));
        }
        if let Some(a) = &self.opt_nd_accuracy {
            s.push_str(&format!(
                "opt: {} grid points per axis; refinement check |du| <= {:.1e}, |dJ0| <= {:.1e} \
                 against half the points; in the build {} grid states on the u range's edge, {} \
                 with their successor off the grid\n",
                a.points,
                a.refinement_du,
                a.refinement_dj,
                a.u_border_in_build,
                a.successor_outside_in_build
            ));
        }
        if let Some(a) = &self.opt_accuracy {
            s.push_str(&format!(
                "opt: {} grid points; refinement check |du| <= {:.1e} against half the points; \
                 {} grid states on the successor border in the build\n",
                a.points, a.refinement_du, a.border_in_build
            ));
        }
        s
    }
}

/// A duration in seconds with a unit that keeps three significant digits.
pub fn duration(seconds: f64) -> String {
    if !seconds.is_finite() {
        "—".to_string()
    } else if seconds < 1e-6 {
        format!("{:.0} ns", seconds * 1e9)
    } else if seconds < 1e-3 {
        format!("{:.1} µs", seconds * 1e6)
    } else if seconds < 1.0 {
        format!("{:.2} ms", seconds * 1e3)
    } else {
        format!("{seconds:.2} s")
    }
}

/// Checks, before any work, that an output file can be created at `path`
/// (`--out`, `--csv`): not a directory, in a directory that exists and
/// accepts a new file.
pub fn check_writable(path: &Path) -> Result<()> {
    check_writable_as(path, "output path")
}

/// [`check_writable`] with `what` naming the flag in the error (the Rerun
/// sink's `--rerun save path` uses it too).
pub fn check_writable_as(path: &Path, what: &'static str) -> Result<()> {
    if path.is_dir() || path.as_os_str().to_string_lossy().ends_with('/') {
        return Err(Error::invalid(
            what,
            format!("{} is a directory", path.display()),
        ));
    }
    let dir = parent_dir(path);
    if !dir.is_dir() {
        return Err(Error::invalid(
            what,
            format!(
                "{}: cannot write there: the directory {} does not exist",
                path.display(),
                dir.display()
            ),
        ));
    }
    tempfile::NamedTempFile::new_in(dir)
        .map(drop)
        .map_err(|e| Error::invalid(what, format!("{}: cannot write there: {e}", path.display())))
}

/// Writes `contents` to `path` atomically: a temporary file in the same
/// directory, flushed, then renamed over `path`.
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    write_atomic_prefixed(path, contents, ".tmp", "")
}

/// [`write_atomic`] with the temporary file named `<prefix>XXXXXX<suffix>`,
/// so that whoever owns it can recognise one an interrupted run left behind
/// (the sweep's cells: `.<id>.XXXXXX.tmp`).
pub fn write_atomic_prefixed(
    path: &Path,
    contents: &[u8],
    prefix: &str,
    suffix: &str,
) -> Result<()> {
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(prefix)
        .suffix(suffix)
        .tempfile_in(parent_dir(path))
        .map_err(io)?;
    // A temporary file is private (0600); the report is an ordinary file.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o644))
            .map_err(io)?;
    }
    tmp.write_all(contents).map_err(io)?;
    tmp.as_file().sync_all().map_err(io)?;
    tmp.persist(path).map_err(|e| io(e.error))?;
    Ok(())
}

/// The directory a file at `path` goes to (`.` for a bare file name).
pub(crate) fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}
