//! `reproduce`: the thesis' Chapter 4 in one go. The six (plant, sigma)
//! cases with every controller, each written as `<plant>-<sigma>.json` and
//! `.csv`, then `summary.md` (the findings checked with paired differences)
//! and the SVG figures under `figures/`. Front ends watch through the two
//! callbacks and do no work of their own.

use std::path::PathBuf;
use std::time::Instant;

use crate::bench::{self, CaseOutcome};
use crate::controller::{Continuation, ControllerKind, ControllerOptions};
use crate::error::{Error, Result};
use crate::problem::Problem;
use crate::report;
use crate::sim::montecarlo::{McConfig, McOptions};
use crate::sink::NullSink;

/// What `reproduce` runs and where it writes.
#[derive(Clone, Debug, PartialEq)]
pub struct ReproduceOptions {
    /// Output directory (created if missing).
    pub out: PathBuf,
    /// Monte-Carlo runs per initial state (M >= 2).
    pub runs: usize,
    /// Runs for dp202, the slowest controller (capped at `runs`).
    pub dp202_runs: usize,
    /// Runs for each of today's methods (capped at `runs`).
    pub modern_runs: usize,
    /// How init (and every controller started from its solution) follows
    /// its homotopy path.
    pub init_continuation: Continuation,
    /// Seed of the common random numbers.
    pub seed: u64,
    /// Worker threads; `None`: the number of cores.
    pub threads: Option<usize>,
    /// Runs per x0 of the section in two dimensions (0: no section).
    pub two_d_runs: usize,
    /// The plants of that section.
    pub two_d_plants: Vec<String>,
}

/// The plants of the section in two dimensions by default: the two whose
/// horizon is the thesis' 5 (a step of every grid method in milliseconds).
pub const TWO_D_PLANTS: [&str; 2] = ["sine-pair", "sine-chain"];
/// Every plant of two states that ships.
pub const TWO_D_ALL: [&str; 4] = ["sine-pair", "sine-chain", "pendulum", "reactor"];
/// The controllers of that section.
pub const TWO_D_CONTROLLERS: [ControllerKind; 8] = [
    ControllerKind::Init,
    ControllerKind::Spline,
    ControllerKind::SplineUt,
    ControllerKind::SplineUtScaled,
    ControllerKind::Dp11,
    ControllerKind::Dp202,
    ControllerKind::Static,
    ControllerKind::Opt,
];

/// Where `reproduce` is, for a progress display.
#[derive(Clone, Copy, Debug)]
pub enum Progress<'a> {
    /// A case starts its Monte-Carlo runs.
    CaseStarted(&'a McConfig),
    /// (items done, items total) of the current case's runs.
    Runs { done: usize, total: usize },
    /// The current case is finished (runs, timing pass and accuracy check).
    CaseFinished,
}

/// Runs the six thesis cases and writes every file. Every setting of every
/// case is validated, and the output directory made and checked writable,
/// before any work. `progress` follows the cases; `log` gets one line per
/// finished case and one at the end.
pub fn reproduce(
    options: &ReproduceOptions,
    progress: &mut dyn FnMut(Progress),
    log: &mut dyn FnMut(&str),
) -> Result<()> {
    let t0 = Instant::now();
    let out = &options.out;
    std::fs::create_dir_all(out).map_err(|e| {
        Error::invalid(
            "out",
            format!("{}: cannot create the directory: {e}", out.display()),
        )
    })?;
    let summary_path = out.join("summary.md");
    report::check_writable(&summary_path)?;
    let configs = thesis_configs(options)?;
    let two_d = two_d_configs(options)?;
    let mut cases = Vec::new();
    let mut cases_2d = Vec::new();
    for (i, config) in configs.iter().chain(&two_d).enumerate() {
        progress(Progress::CaseStarted(config));
        let run = bench::run_case(config, &mut NullSink, &mut |done, total| {
            progress(Progress::Runs { done, total })
        });
        progress(Progress::CaseFinished);
        let (report, result) = run?;
        let stem = format!("{}-{}", config.problem.plant, config.problem.noise.label());
        report::write_atomic(
            &out.join(format!("{stem}.json")),
            report.to_json()?.as_bytes(),
        )?;
        report::write_atomic(
            &out.join(format!("{stem}.csv")),
            report.to_csv()?.as_bytes(),
        )?;
        log(&format!("{stem}: {:.1} s", report.elapsed_s));
        let outcome = CaseOutcome {
            problem: config.problem.clone(),
            report,
            result,
        };
        if i < configs.len() {
            cases.push(outcome);
        } else {
            cases_2d.push(outcome);
        }
    }
    #[cfg(feature = "plots")]
    write_figures(&out.join("figures"), &cases, &cases_2d)?;
    #[cfg(not(feature = "plots"))]
    log("no figures: this mpclab was built without the feature `plots`");
    let threads = configs.first().map_or(1, |c| c.threads);
    let mut md = bench::summary_markdown(
        &cases,
        &settings_line(options, threads),
        t0.elapsed().as_secs_f64(),
    );
    if !cases_2d.is_empty() {
        let settings = format!(
            "Settings: M = {} runs per x0, the plants' own horizon, steps and initial states, seed {}.",
            options.two_d_runs, options.seed
        );
        bench::two_d_section(&mut md, &cases_2d, &settings);
    }
    report::write_atomic(&summary_path, md.as_bytes())?;
    log(&format!(
        "wrote {} in {:.1} s",
        out.display(),
        t0.elapsed().as_secs_f64()
    ));
    Ok(())
}

/// The validated configuration of each thesis case, in the order of
/// [`bench::thesis_cases`].
pub fn thesis_configs(options: &ReproduceOptions) -> Result<Vec<McConfig>> {
    bench::thesis_cases()
        .into_iter()
        .map(|(plant, sigma)| {
            let x0 = plant.x0_grid();
            let problem = Problem::thesis(plant, sigma)?;
            McConfig::new(
                problem,
                x0,
                McOptions {
                    runs: options.runs,
                    steps: crate::sim::DEFAULT_STEPS,
                    seed: options.seed,
                    controllers: ControllerKind::ALL.to_vec(),
                    threads: options.threads,
                    dp202_runs: Some(options.dp202_runs),
                    modern_runs: Some(options.modern_runs),
                    controller_options: ControllerOptions {
                        init_continuation: options.init_continuation,
                        ..ControllerOptions::default()
                    },
                },
            )
        })
        .collect()
}

/// The cases of the section in two dimensions: each plant of
/// `two_d_plants` at each of its noise levels, the grid controllers, init
/// and opt (none where `two_d_runs` is 0).
pub fn two_d_configs(options: &ReproduceOptions) -> Result<Vec<McConfig>> {
    if options.two_d_runs == 0 {
        return Ok(Vec::new());
    }
    let mut configs = Vec::new();
    for name in &options.two_d_plants {
        let plant = crate::problem::Plant::resolve(name)?;
        if plant.states() != 2 {
            return Err(Error::invalid(
                "two-d-plants",
                format!(
                    "{name} has {} states (the section takes plants of two)",
                    plant.states()
                ),
            ));
        }
        for &noise in plant.noise_levels() {
            configs.push(McConfig::new(
                Problem::of_plant_at(plant.clone(), noise)?,
                plant.x0_grid(),
                McOptions {
                    runs: options.two_d_runs,
                    steps: plant.defaults().steps.unwrap_or(crate::sim::DEFAULT_STEPS),
                    seed: options.seed,
                    controllers: TWO_D_CONTROLLERS.to_vec(),
                    threads: options.threads,
                    dp202_runs: None,
                    modern_runs: None,
                    controller_options: ControllerOptions {
                        init_continuation: options.init_continuation,
                        ..ControllerOptions::default()
                    },
                },
            )?);
        }
    }
    Ok(configs)
}

/// The thesis' figures as SVG files in `dir` (created if missing), and the
/// frontier of the section in two dimensions.
#[cfg(feature = "plots")]
fn write_figures(
    dir: &std::path::Path,
    cases: &[CaseOutcome],
    cases_2d: &[CaseOutcome],
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::Io {
        path: dir.to_path_buf(),
        source: e,
    })?;
    use crate::plots;
    for spec in plots::thesis_figures() {
        let svg = plots::render(&spec, cases)?;
        report::write_atomic(&dir.join(plots::file_name(&spec)), svg.as_bytes())?;
    }
    let svg = plots::render_frontier(cases)?;
    report::write_atomic(&dir.join(plots::FRONTIER_FILE), svg.as_bytes())?;
    if !cases_2d.is_empty() {
        let svg = plots::render_frontier(cases_2d)?;
        report::write_atomic(&dir.join(FRONTIER_2D_FILE), svg.as_bytes())?;
    }
    Ok(())
}

/// The frontier figure of the section in two dimensions.
pub const FRONTIER_2D_FILE: &str = "frontier-2d.svg";

/// The summary's settings line.
fn settings_line(options: &ReproduceOptions, threads: usize) -> String {
    format!(
        "Settings: M = {} runs per x0 (dp202: {} runs — it is ~30x slower than init in the thesis; tree, saa, \
         moments: {} runs each; paired comparisons with them use their runs only), T = {} steps, N = 5, a = 2, \
         c = 0, seed {}, {} worker threads.",
        options.runs,
        options.dp202_runs.min(options.runs),
        options.modern_runs.min(options.runs),
        crate::sim::DEFAULT_STEPS,
        options.seed,
        threads
    )
}
