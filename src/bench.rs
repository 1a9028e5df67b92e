//! The headless main job: one Monte-Carlo case with its timing pass, and the
//! thesis' Chapter 4 in one go (`reproduce`): six cases, every controller,
//! the qualitative findings checked with paired differences.

use std::fmt::Write as _;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::controller::opt::OptAccuracy;
use crate::controller::ControllerKind;
use crate::error::Result;
use crate::problem::{Plant, Problem};
use crate::report::Report;
use crate::sim::montecarlo::{self, McConfig, McResult};
use crate::sink::Sink;

/// `mpclab bench`: runs the case ([`run_case`]) into `sink`, finishes the
/// sink, then writes the JSON report to `json` and the CSV table to `csv`.
/// Both are encoded before either is written and each is written atomically,
/// so a failure leaves no file behind; on an error the sink is dropped
/// unfinished (a saved recording is discarded, not left half-written).
pub fn run_and_write(
    config: &McConfig,
    json: Option<&Path>,
    csv: Option<&Path>,
    sink: &mut dyn Sink,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Report> {
    let (report, _) = run_case(config, sink, progress)?;
    sink.finish();
    let json_text = report.to_json()?;
    let csv_text = report.to_csv()?;
    if let Some(path) = json {
        crate::report::write_atomic(path, json_text.as_bytes())?;
    }
    if let Some(path) = csv {
        crate::report::write_atomic(path, csv_text.as_bytes())?;
    }
    Ok(report)
}

/// Calls per state in the relative-time measurement.
pub const TIMING_REPEATS: usize = 3;

/// Runs one case: the Monte-Carlo simulation, then Table 4.3's timing pass on
/// identical states (init always included for the ratio).
pub fn run_case(
    config: &McConfig,
    sink: &mut dyn Sink,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(Report, McResult)> {
    run_case_cancellable(config, sink, progress, &AtomicBool::new(false))
}

/// [`run_case`], stopped when `cancel` becomes true (between Monte-Carlo
/// runs, or before the timing pass) with [`montecarlo::cancelled`]'s error.
pub fn run_case_cancellable(
    config: &McConfig,
    sink: &mut dyn Sink,
    progress: &mut dyn FnMut(usize, usize),
    cancel: &AtomicBool,
) -> Result<(Report, McResult)> {
    let result = montecarlo::run_cancellable(config, sink, progress, cancel)?;
    if cancel.load(Ordering::Relaxed) {
        return Err(montecarlo::cancelled());
    }
    let mut kinds = config.controllers.clone();
    if !kinds.contains(&ControllerKind::Init) {
        kinds.insert(0, ControllerKind::Init);
    }
    let states = montecarlo::timing_states(config);
    let timing = montecarlo::timing_pass(
        &config.problem,
        &config.controller_options,
        &kinds,
        &states,
        TIMING_REPEATS,
    );
    let mut report = Report::new(config, &result, &timing, states.len());
    if config.controllers.contains(&ControllerKind::Static) && !config.problem.is_thesis_form() {
        use crate::controller::grid_nd::static_nd;
        let cfg = static_nd::StaticNdConfig::new(
            config
                .controller_options
                .static_points
                .unwrap_or(static_nd::STATIC_POINTS),
            config.problem.controls(),
        );
        let table = static_nd::table_for(&config.problem, cfg)?;
        report.static_nd_table = Some(crate::report::StaticNdBuild {
            points: cfg.points,
            controls: cfg.controls,
            build_s: table.build_seconds(),
        });
    }
    if config.controllers.contains(&ControllerKind::Opt) {
        if config.problem.is_thesis_form() {
            let xs: Vec<f64> = config.x0.iter().map(|x| x.first()).collect();
            report.opt_accuracy = Some(OptAccuracy::check(&config.problem, &xs)?);
        } else {
            report.opt_nd_accuracy = Some(crate::controller::opt_nd::OptNdAccuracy::check(
                &config.problem,
                &config.x0,
            )?);
        }
    }
    Ok((report, result))
}

/// The six (plant, sigma) cases of the thesis' Chapter 4.
pub fn thesis_cases() -> Vec<(Plant, f64)> {
    Plant::thesis()
        .into_iter()
        .flat_map(|p| p.sigma_sweep().into_iter().map(move |s| (p.clone(), s)))
        .collect()
}

/// What a finding claims about controllers A and B.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Claim {
    /// A has the lower expected cost.
    Better,
    /// A and B are of about the same quality.
    Similar,
}

/// One qualitative statement of the thesis' Chapter 4 at one case
/// (docs/ALGORITHMS.md#findings).
#[derive(Clone, Debug, PartialEq)]
pub struct Finding {
    /// The thesis figure.
    pub figure: &'static str,
    pub plant: Plant,
    pub sigma: f64,
    pub a: ControllerKind,
    pub b: ControllerKind,
    pub claim: Claim,
}

/// The findings of the thesis' Chapter 4 (docs/ALGORITHMS.md#findings), one entry per
/// (statement, case).
// Long only because it is a table: one entry per line as rustfmt lays it out.
pub fn thesis_findings() -> Vec<Finding> {
    use ControllerKind::*;
    let f = |figure, plant, sigma, a, b, claim| Finding {
        figure,
        plant,
        sigma,
        a,
        b,
        claim,
    };
    let mut v = vec![
        f("4.4", Plant::sine(), 0.1, Static, Init, Claim::Similar),
        f("4.4", Plant::sine(), 0.3, Static, Init, Claim::Better),
        f(
            "4.5",
            Plant::shifted_sine(),
            3.0,
            Static,
            Init,
            Claim::Better,
        ),
        f(
            "4.5",
            Plant::shifted_sine(),
            5.0,
            Init,
            Static,
            Claim::Better,
        ),
    ];
    for (plant, sigma) in thesis_cases() {
        let fig = if plant == Plant::sine() {
            "4.10"
        } else {
            "4.11"
        };
        v.push(f(fig, plant, sigma, Spline, Init, Claim::Better));
    }
    v.extend([
        f(
            "4.12",
            Plant::shifted_sine(),
            5.0,
            Spline,
            SplineUt,
            Claim::Better,
        ),
        f(
            "4.13",
            Plant::sine(),
            0.2,
            Init,
            SplineUtScaled,
            Claim::Better,
        ),
        f("4.14", Plant::sine(), 0.2, SplineUt, Init, Claim::Better),
        f(
            "4.15",
            Plant::shifted_sine(),
            5.0,
            Spline,
            Dp11,
            Claim::Better,
        ),
        f("4.16", Plant::sine(), 0.1, Spline, Static, Claim::Similar),
        f("4.16", Plant::sine(), 0.3, Spline, Static, Claim::Better),
        f(
            "4.17",
            Plant::shifted_sine(),
            1.0,
            Spline,
            Static,
            Claim::Similar,
        ),
        f(
            "4.17",
            Plant::shifted_sine(),
            5.0,
            Spline,
            Static,
            Claim::Better,
        ),
        f(
            "4.18",
            Plant::shifted_sine(),
            3.0,
            Spline,
            Dp202,
            Claim::Similar,
        ),
        f(
            "4.18",
            Plant::shifted_sine(),
            5.0,
            Spline,
            Dp202,
            Claim::Similar,
        ),
    ]);
    v
}

/// Relative difference below which two controllers count as "about equal".
pub const SIMILAR_WITHIN: f64 = 0.01;
/// |z| beyond which a paired difference counts as clear.
pub const CLEAR_Z: f64 = 2.0;

/// The numbers behind a finding, from paired differences on the common noise.
#[derive(Clone, Debug, PartialEq)]
pub struct Evidence {
    /// Mean over x0 of `cost(A) - cost(B)`, and its standard error
    /// (`sqrt(sum se_i^2) / n`: the x0's use independent noise).
    pub mean_diff: f64,
    pub stderr: f64,
    /// `mean_diff` relative to the mean cost of B over x0.
    pub relative: f64,
    /// x0's where A is clearly better (z < -2), clearly worse (z > 2).
    pub a_better: usize,
    pub b_better: usize,
    pub points: usize,
}

impl Evidence {
    /// From the Monte-Carlo result of the finding's case; `None` if A or B was not run.
    pub fn of(f: &Finding, result: &McResult) -> Option<Evidence> {
        let pairs = result.paired(f.a, f.b)?;
        let base = result.controller(f.b)?;
        let n = pairs.len() as f64;
        let mean_diff = pairs.iter().map(|p| p.0).sum::<f64>() / n;
        let stderr = pairs.iter().map(|p| p.1 * p.1).sum::<f64>().sqrt() / n;
        let base_mean = base.cost.iter().map(|w| w.mean()).sum::<f64>() / n;
        Some(Evidence {
            mean_diff,
            stderr,
            relative: mean_diff / base_mean,
            a_better: pairs.iter().filter(|p| p.0 < -CLEAR_Z * p.1).count(),
            b_better: pairs.iter().filter(|p| p.0 > CLEAR_Z * p.1).count(),
            points: pairs.len(),
        })
    }

    /// z of the mean difference.
    pub fn z(&self) -> f64 {
        self.mean_diff / self.stderr
    }

    /// Whether the numbers support the claim: "better" needs a clearly
    /// negative mean difference; "similar" needs the mean difference within
    /// [`SIMILAR_WITHIN`] of the cost.
    pub fn supports(&self, claim: Claim) -> bool {
        match claim {
            Claim::Better => self.z() < -CLEAR_Z,
            Claim::Similar => self.relative.abs() < SIMILAR_WITHIN,
        }
    }

    /// A one-line verdict.
    pub fn verdict(&self, claim: Claim) -> &'static str {
        match (claim, self.supports(claim)) {
            (_, true) => "reproduced",
            (Claim::Better, false) if self.z() > CLEAR_Z => "reversed",
            (Claim::Better, false) => "not significant",
            (Claim::Similar, false) => "not similar",
        }
    }
}

/// One finished case of `reproduce`.
pub struct CaseOutcome {
    pub problem: Problem,
    pub report: Report,
    pub result: McResult,
}

/// A markdown table header: the given first columns, then one column per case.
fn case_table_header(s: &mut String, first: &[&str], cases: &[CaseOutcome]) {
    s.push('|');
    for col in first {
        let _ = write!(s, " {col} |");
    }
    for c in cases {
        let _ = write!(s, " {}/{} |", c.problem.plant, c.problem.sigma());
    }
    s.push_str("\n|");
    for _ in 0..first.len() + cases.len() {
        s.push_str("---|");
    }
    s.push('\n');
}

/// The markdown summary of `reproduce`: the settings, then one section each
/// for the relative times, the findings, the gap to `opt` (when it ran) and
/// the mean costs.
pub fn summary_markdown(cases: &[CaseOutcome], settings: &str, elapsed: f64) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# mpclab reproduce: the thesis' Chapter 4\n");
    let _ = writeln!(s, "{settings}\n\nTotal wall time: {elapsed:.1} s.\n");
    let kinds: Vec<ControllerKind> = cases
        .first()
        .map(|c| c.result.controllers.iter().map(|r| r.kind).collect())
        .unwrap_or_default();
    relative_time_section(&mut s, cases, &kinds);
    findings_section(&mut s, cases);
    if kinds.contains(&ControllerKind::Opt) {
        gap_section(&mut s, cases, &kinds);
        if kinds.iter().any(|k| k.is_modern()) {
            modern_section(&mut s, cases, &kinds);
        }
    }
    cost_section(&mut s, cases);
    s
}

/// Table 4.3: each controller's median call time relative to init's, per case.
fn relative_time_section(s: &mut String, cases: &[CaseOutcome], kinds: &[ControllerKind]) {
    let _ = writeln!(s, "## Relative execution time (Table 4.3)\n");
    let _ = writeln!(
        s,
        "Median wall time of one controller call (one MPC step, init's solve included) on identical states \
         (the x0 grid and the states init visits from it), relative to init. The thesis measured the sine plant \
         in MATLAB 7.1; `static` is a look-up (its table is built once per case, offline).\n"
    );
    case_table_header(s, &["controller", "thesis"], cases);
    for &k in kinds {
        let thesis = k
            .thesis_relative_time()
            .map_or("—".into(), |t| format!("{t:.2}"));
        let _ = write!(s, "| {k} | {thesis} |");
        for c in cases {
            let cell = c
                .report
                .controller(k)
                .and_then(|r| r.relative_time.zip(r.step_time_s))
                .map_or("—".into(), |(rel, t)| {
                    format!("{rel:.3} ({})", crate::report::duration(t.median))
                });
            let _ = write!(s, " {cell} |");
        }
        s.push('\n');
    }
    let _ = writeln!(s, "\nIn parentheses: the median per-step time inside the Monte-Carlo runs (all threads busy).\n");
    let _ = writeln!(
        s,
        "Our init is no longer the thesis' literal scheme in cost, only in result: it follows the homotopy path with \
         adaptive steps, a tangent predictor and Newton through the stage structure, and returns the root of the \
         thesis' 100 fixed steps of 0.01 (docs/ALGORITHMS.md#adaptive-continuation). The ratios to init are therefore \
         larger than the thesis' by that speed-up alone; `--init-continuation fixed` runs the literal scheme.\n"
    );
}

/// Every finding of [`thesis_findings`] whose case ran, with its evidence and verdict.
fn findings_section(s: &mut String, cases: &[CaseOutcome]) {
    let _ = writeln!(s, "## The thesis' findings (Chapter 4)\n");
    let _ = writeln!(
        s,
        "Paired differences on the common noise, averaged over the x0 grid: mean of cost(A) − cost(B) ± its \
         standard error, relative to B's cost; 'A/B clearly better' counts the x0 where |z| > {CLEAR_Z}. \
         'Better' is reproduced when z < −{CLEAR_Z}; 'similar' when the difference is within {:.0} %.\n",
        SIMILAR_WITHIN * 100.0
    );
    let _ = writeln!(
        s,
        "| fig | case | claim | mean diff ± se | relative | A/B clearly better at | verdict |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for f in thesis_findings() {
        let Some(case) = cases
            .iter()
            .find(|c| c.problem.plant == f.plant && c.problem.sigma() == f.sigma)
        else {
            continue;
        };
        let claim = match f.claim {
            Claim::Better => format!("{} better than {}", f.a, f.b),
            Claim::Similar => format!("{} ≈ {}", f.a, f.b),
        };
        match Evidence::of(&f, &case.result) {
            Some(e) => {
                let _ = writeln!(
                    s,
                    "| {} | {}/{} | {claim} | {:+.4} ± {:.4} | {:+.2} % | {}/{} of {} | {} |",
                    f.figure,
                    f.plant,
                    f.sigma,
                    e.mean_diff,
                    e.stderr,
                    100.0 * e.relative,
                    e.a_better,
                    e.b_better,
                    e.points,
                    e.verdict(f.claim)
                );
            }
            None => {
                let _ = writeln!(
                    s,
                    "| {} | {}/{} | {claim} | — | — | — | not run |",
                    f.figure, f.plant, f.sigma
                );
            }
        }
    }
}

/// The mean gap of each controller to `opt`, per case.
fn gap_section(s: &mut String, cases: &[CaseOutcome], kinds: &[ControllerKind]) {
    let _ = writeln!(s, "\n## Gap to the optimum\n");
    let _ = writeln!(
        s,
        "Mean over x0 of 100 (cost − cost_opt) / cost_opt, from paired differences. `opt` is the exact 5-step \
         stochastic MPC, not a bound on the 10-step closed-loop cost: a controller may beat it slightly.\n"
    );
    case_table_header(s, &["controller"], cases);
    for &k in kinds {
        let _ = write!(s, "| {k} |");
        for c in cases {
            let cell = c
                .report
                .controller(k)
                .and_then(|r| {
                    r.gap_to_opt_pct
                        .as_ref()
                        .zip(r.gap_to_opt_stderr_pct.as_ref())
                })
                .map_or("—".into(), |(g, se)| {
                    let n = g.len() as f64;
                    let mean = g.iter().sum::<f64>() / n;
                    let se = se.iter().map(|x| x * x).sum::<f64>().sqrt() / n;
                    format!("{mean:+.2} ± {se:.2}")
                });
            let _ = write!(s, " {cell} |");
        }
        s.push('\n');
    }
}

/// A controller's mean gap to `opt` over x0 in percent, with its paired
/// standard error, in one case.
pub fn mean_gap(report: &Report, kind: ControllerKind) -> Option<(f64, f64)> {
    let r = report.controller(kind)?;
    let (g, se) = r
        .gap_to_opt_pct
        .as_ref()
        .zip(r.gap_to_opt_stderr_pct.as_ref())?;
    let n = g.len() as f64;
    let mean = g.iter().sum::<f64>() / n;
    let se = se.iter().map(|x| x * x).sum::<f64>().sqrt() / n;
    Some((mean, se))
}

/// The thesis' controllers against today's methods: per case, the gap to
/// `opt` and the step time relative to init, and the controllers that no
/// other beats on both (the cost-quality frontier).
fn modern_section(s: &mut String, cases: &[CaseOutcome], kinds: &[ControllerKind]) {
    let _ = writeln!(s, "\n## The thesis' controllers against today's methods\n");
    let _ = writeln!(
        s,
        "Per case: the mean gap to `opt` over x0 in percent ± its paired standard error, and the median \
         step time relative to init's (Table 4.3's measurement). `tree`: multi-stage MPC on a scenario tree \
         (do-mpc; robust horizon 1), `saa`: sample-average MPC (32 antithetic noise sequences), `moments`: \
         moment propagation by the unscented transform (GRAMPC-S); docs/ALGORITHMS.md#todays-methods. \
         Marked *: on the frontier of the case (no other controller is both faster and closer to `opt`, \
         by more than two standard errors in the gap). Figure: `figures/frontier.svg`.\n"
    );
    case_table_header(s, &["controller"], cases);
    let shown: Vec<ControllerKind> = kinds
        .iter()
        .copied()
        .filter(|&k| k != ControllerKind::Opt)
        .collect();
    frontier_rows(s, cases, &shown);
    let fb: Vec<String> = cases
        .iter()
        .flat_map(|c| {
            ControllerKind::MODERN.iter().filter_map(move |&k| {
                let r = c.report.controller(k)?;
                (r.fallbacks > 0).then(|| {
                    format!(
                        "{k} at {}/{}: {} fallbacks to init",
                        c.problem.plant,
                        c.problem.sigma(),
                        r.fallbacks
                    )
                })
            })
        })
        .collect();
    if fb.is_empty() {
        let _ = writeln!(
            s,
            "\nEvery Newton solve of today's methods reached its stationarity tolerance (1e-8): no fallback to init."
        );
    } else {
        let _ = writeln!(s, "\nFallbacks: {}.", fb.join("; "));
    }
}

/// One row per controller of `shown`, one cell per case: the mean gap to
/// `opt` ± its paired standard error, the step time relative to init, and
/// `*` where no other controller of `shown` is both faster and closer to
/// `opt` by more than two standard errors.
fn frontier_rows(s: &mut String, cases: &[CaseOutcome], shown: &[ControllerKind]) {
    for &k in shown {
        let _ = write!(s, "| {k} |");
        for c in cases {
            let time = |k: ControllerKind| c.report.controller(k).and_then(|r| r.relative_time);
            let cell = match (mean_gap(&c.report, k), time(k)) {
                (Some((g, se)), Some(t)) => {
                    let dominated = shown.iter().any(|&o| {
                        o != k
                            && match (mean_gap(&c.report, o), time(o)) {
                                (Some((go, seo)), Some(to)) => {
                                    to < t && go + 2.0 * (se * se + seo * seo).sqrt() < g
                                }
                                _ => false,
                            }
                    });
                    let star = if dominated { "" } else { " *" };
                    format!("{g:+.2} ± {se:.2} · {t:.2}×{star}")
                }
                _ => "—".into(),
            };
            let _ = write!(s, " {cell} |");
        }
        s.push('\n');
    }
}

/// The thesis' grid controllers on plants of two states against `opt`:
/// the gap, the time relative to init and the frontier per case, and the
/// counted numerical events.
pub fn two_d_section(s: &mut String, cases: &[CaseOutcome], settings: &str) {
    let _ = writeln!(s, "\n## The thesis' methods in two dimensions\n");
    let _ = writeln!(
        s,
        "The adaptive-grid controllers on plants of two states (docs/ALGORITHMS.md#the-thesis-methods-in-two-dimensions): \
         per case the mean gap to `opt` (the exact N-step stochastic MPC on its tensor grid) over x0 in percent \
         ± its paired standard error, and the median step time relative to init's. Marked *: on the case's \
         frontier (no other controller is both faster and closer to `opt` by more than two standard errors). \
         Figure: `figures/frontier-2d.svg`. {settings}\n"
    );
    let _ = write!(s, "| controller |");
    for c in cases {
        let _ = write!(s, " {}/{} |", c.problem.plant, c.problem.noise.label());
    }
    s.push_str("\n|---|");
    for _ in cases {
        s.push_str("---|");
    }
    s.push('\n');
    let shown: Vec<ControllerKind> = cases
        .first()
        .map(|c| {
            c.result
                .controllers
                .iter()
                .map(|r| r.kind)
                .collect::<Vec<_>>()
        })
        .unwrap_or_default()
        .into_iter()
        .filter(|&k| k != ControllerKind::Opt)
        .collect();
    frontier_rows(s, cases, &shown);
    // opt's own refinement check: where its grid does not resolve the
    // problem, the gaps above are not gaps to the optimum.
    let _ = write!(s, "| opt: max abs du0 against half its grid |");
    for c in cases {
        let cell = c
            .report
            .opt_nd_accuracy
            .as_ref()
            .map_or("—".into(), |a| format!("{:.1e}", a.refinement_du));
        let _ = write!(s, " {cell} |");
    }
    s.push('\n');
    let events: Vec<String> = cases
        .iter()
        .flat_map(|c| {
            c.report
                .controllers
                .iter()
                .filter(|r| r.fallbacks > 0 || r.out_of_range > 0)
                .map(move |r| {
                    format!(
                        "{} at {}/{}: {} fallbacks to init, {} calls beyond its table",
                        r.name,
                        c.problem.plant,
                        c.problem.noise.label(),
                        r.fallbacks,
                        r.out_of_range
                    )
                })
        })
        .collect();
    if events.is_empty() {
        let _ = writeln!(
            s,
            "\nNo fallback to init and no call beyond an offline table."
        );
    } else {
        let _ = writeln!(s, "\nCounted: {}.", events.join("; "));
    }
}

/// Per case: the mean closed-loop cost of every controller at every x0, and
/// the numerical events.
fn cost_section(s: &mut String, cases: &[CaseOutcome]) {
    let _ = writeln!(s, "\n## Mean closed-loop cost per x0\n");
    for c in cases {
        let _ = writeln!(s, "### {}/{}\n", c.problem.plant, c.problem.sigma());
        let _ = write!(s, "| x0 |");
        for r in &c.report.controllers {
            let _ = write!(s, " {} |", r.name);
        }
        let _ = write!(s, "\n|---|");
        for _ in &c.report.controllers {
            let _ = write!(s, "---|");
        }
        s.push('\n');
        for (i, x0) in c.report.x0.iter().enumerate() {
            let _ = write!(s, "| {x0} |");
            for r in &c.report.controllers {
                let _ = write!(s, " {:.4} ± {:.4} |", r.mean_cost[i], r.stderr[i]);
            }
            s.push('\n');
        }
        let fb: Vec<String> = c
            .report
            .controllers
            .iter()
            .filter(|r| r.fallbacks > 0 || r.halved_steps > 0)
            .map(|r| {
                format!(
                    "{}: {} fallbacks, {} halved steps",
                    r.name, r.fallbacks, r.halved_steps
                )
            })
            .collect();
        if !fb.is_empty() {
            let _ = writeln!(s, "\nNumerical events: {}.", fb.join("; "));
        }
        s.push('\n');
    }
}
