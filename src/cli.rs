//! Command-line parsing and dispatch. Raw flags become validated values here,
//! before any work starts; errors carry the exit code `main` uses.

use clap::{Args, Parser, Subcommand};

use mpclab::controller::{ControllerKind, ControllerOptions};
use mpclab::embed::parse_controllers;
use mpclab::embed::{BenchFlags, MethodFlags, ProblemFlags};
use mpclab::problem::{Plant, Problem};
use mpclab::report;
use mpclab::reproduce::{Progress, ReproduceOptions};
use mpclab::sim::montecarlo::McConfig;
use mpclab::sink::{NullSink, Sink};
use mpclab::vector::{parse_states, parse_vector, State};
use mpclab::Error;

/// Stochastic model predictive control, side by side on the same noise.
#[derive(Debug, Parser)]
#[command(name = "mpclab", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Options of the live dashboard (used when no command is given).
    #[command(flatten)]
    pub tui: TuiArgs,
}

/// The dashboard's controllers at start: the thesis' online DPs and offline
/// table, today's three methods and the optimum, eight rows, which fit 80x24.
pub const DASHBOARD_CONTROLLERS: &str = "init,spline,dp11,static,tree,saa,moments,opt";

/// The dashboard's options: `mpclab [OPTIONS]` with no command opens it.
#[derive(Debug, Args, Clone)]
pub struct TuiArgs {
    #[command(flatten)]
    pub problem: ProblemArgs,
    #[command(flatten)]
    pub methods: MethodArgs,
    /// Initial state of every episode: a number, or n comma-separated
    /// numbers for a plant of n states [default: the plant's first initial state].
    #[arg(long, allow_hyphen_values = true)]
    pub x0: Option<String>,
    /// Seed of the common random numbers.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Controllers switched on at start: a comma-separated list or `all`
    /// (the default fits an 80x24 terminal; the others are a key away).
    #[arg(long, default_value = DASHBOARD_CONTROLLERS)]
    pub controllers: String,
    /// Closed-loop steps per episode [default: the plant's, else 10].
    #[arg(long)]
    pub steps: Option<usize>,
    /// Stream to the Rerun viewer: spawn | connect[=URL] | save=PATH.
    #[arg(long, value_name = "TARGET")]
    pub rerun: Option<String>,
}

#[cfg(feature = "tui")]
impl TuiArgs {
    /// The validated dashboard options.
    pub fn options(&self) -> Result<mpclab::tui::TuiOptions, Error> {
        let problem = self.problem.problem(None)?;
        // Every controller may be switched on in the dashboard; opt's wider
        // grid is not required (a failed opt shows as a failed row).
        mpclab::controller::check_plant(&problem)?;
        let x0 = match &self.x0 {
            Some(t) => parse_vector("x0", t, problem.states(), false)?,
            None => problem.plant.x0_grid()[0],
        };
        let controllers = parse_controllers(&self.controllers)?;
        // The default selection is the thesis' one; on another plant it is
        // the controllers that run there.
        let controllers =
            if self.controllers == DASHBOARD_CONTROLLERS || self.controllers.trim() == "all" {
                controllers
                    .into_iter()
                    .filter(|k| k.supports(&problem).is_ok())
                    .collect()
            } else {
                mpclab::controller::check_supported(&problem, &controllers)?;
                controllers
            };
        let steps = mpclab::embed::steps_of(self.steps, &problem.plant);
        if steps == 0 || steps > 10_000 {
            return Err(Error::invalid(
                "steps",
                format!("{steps} (must be between 1 and 10000)"),
            ));
        }
        let controller_options = self.methods.options()?;
        controller_options.validate_for(&problem)?;
        Ok(mpclab::tui::TuiOptions {
            controller_options,
            problem,
            x0,
            seed: self.seed,
            controllers,
            steps,
        })
    }
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// What would a controller do here: the first control from one measured state.
    Control(ControlArgs),
    /// Monte-Carlo closed-loop benchmark on common random numbers (the thesis' Chapter 4).
    Bench(BenchArgs),
    /// All six thesis cases, every controller: JSON/CSV per case, summary.md, SVG figures.
    Reproduce(ReproduceArgs),
    /// Parameter sweep: every cell of plants x sigma x a x c x N as one bench case,
    /// resumable, shardable over a Slurm job array or a Kubernetes Indexed Job.
    #[command(long_about = SWEEP_ABOUT)]
    Sweep(SweepArgs),
    /// Checks that every cell of a sweep is there exactly once, then writes the tidy
    /// table sweep.csv and the figures.
    #[command(long_about = MERGE_ABOUT)]
    Merge(MergeArgs),
}

const SWEEP_ABOUT: &str = "\
Parameter sweep: the cartesian product of --plant x --sigma x --a x --c x --horizon
(x --u-min x --u-max, bounds of a one-control plant's control), each
cell one `mpclab bench` case (the selected controllers, --runs M per initial state, the same
numbers bench gives for that case), written to DIR/cells/<cell-id>.json when complete. The
cell id is a hash of the cell's whole configuration (the plant by content, not by path).

Lists are comma-separated; every list item may also be FROM:TO:STEP (e.g. --sigma
0.1:0.5:0.1). Write negative values with '=': --c=-1,0.

Resume: the same command again skips the complete cells; an interrupted run (Ctrl-C,
SIGKILL, a lost node) leaves only complete cells. A different sweep in the same DIR is an
error naming the cells that differ.

Shards: --shard I/N runs only the cells whose id falls to shard I of N (1-based). Without it
the shard comes from the scheduler: a Slurm job array (SLURM_ARRAY_TASK_ID with
SLURM_ARRAY_TASK_MIN and _MAX or _COUNT), or a Kubernetes Indexed Job (JOB_COMPLETION_INDEX,
0-based, with --shards N). The log says which. Results do not depend on sharding.

Then: mpclab merge DIR... --out RESULTS.";

const MERGE_ABOUT: &str = "\
Merges the sweep directories of `mpclab sweep` (one shared DIR, or one per shard or node):
they must hold one identical manifest (sweep.json) and every cell exactly once (the same cell
in two DIRs only as byte-identical files). A missing or conflicting cell is named, the exit
status is non-zero and nothing is written.

Writes OUT/sweep.csv (one row per cell x controller x x0, every parameter a column; the
columns with `time` in their name are measured times, every other column is the same whether
the sweep ran in one process or in shards) and OUT/figures/: the gap to opt against sigma, a
and N per plant, and the step time against the gap (the cost-quality frontier).";

/// `mpclab sweep`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Plants: built-in names or plant files, comma-separated.
    #[arg(long, value_name = "LIST")]
    pub plant: String,
    /// Noise levels sigma > 0 (a list, items may be FROM:TO:STEP) [default: each plant's own].
    #[arg(long, value_name = "LIST", allow_hyphen_values = true)]
    pub sigma: Option<String>,
    /// Control weights a > 0 [default: the plant's, else 2].
    #[arg(long, value_name = "LIST", allow_hyphen_values = true)]
    pub a: Option<String>,
    /// Targets c [default: the plant's, else 0].
    #[arg(long, value_name = "LIST", allow_hyphen_values = true)]
    pub c: Option<String>,
    /// Horizons N (1..=12) [default: the plant's, else 5].
    #[arg(long, value_name = "LIST")]
    pub horizon: Option<String>,
    /// Lower bounds of the control of a one-control plant, an axis like
    /// --sigma (`-inf`: none) [default: the plant's [bounds], else none].
    #[arg(long, value_name = "LIST", allow_hyphen_values = true)]
    pub u_min: Option<String>,
    /// Upper bounds of the control, an axis (`inf`: none) [default: the plant's, else none].
    #[arg(long, value_name = "LIST", allow_hyphen_values = true)]
    pub u_max: Option<String>,
    /// Controllers of every cell: a comma-separated list or `all`.
    #[arg(long, default_value = "all")]
    pub controllers: String,
    /// Monte-Carlo runs per initial state (M >= 2).
    #[arg(long, default_value_t = 2000)]
    pub runs: usize,
    /// Initial states of every cell, comma-separated [default: each plant's own].
    #[arg(long, value_name = "LIST", allow_hyphen_values = true)]
    pub x0: Option<String>,
    /// Closed-loop steps per run (T) [default: the plant's, else 10].
    #[arg(long)]
    pub steps: Option<usize>,
    /// Seed of the common random numbers.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The sweep directory (created if missing): DIR/sweep.json, DIR/cells/.
    #[arg(long, value_name = "DIR")]
    pub out: std::path::PathBuf,
    /// Run only shard I of N (1-based), e.g. --shard 2/4 [default: from the environment, else all].
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// Number of shards of a Kubernetes Indexed Job (its completions), with JOB_COMPLETION_INDEX.
    #[arg(long, value_name = "N")]
    pub shards: Option<u64>,
    /// Worker threads per cell [default: the number of cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// No progress bar and no per-cell log lines (errors are still reported).
    #[arg(long)]
    pub quiet: bool,
}

/// `mpclab merge`.
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// Sweep directories (the --out of `mpclab sweep`), one or more.
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<std::path::PathBuf>,
    /// Output directory (created if missing): sweep.csv and figures/.
    #[arg(long, value_name = "DIR")]
    pub out: std::path::PathBuf,
    /// No log lines.
    #[arg(long)]
    pub quiet: bool,
}

impl SweepArgs {
    /// The validated sweep specification.
    pub fn spec(&self) -> Result<mpclab::sweep::SweepSpec, Error> {
        use mpclab::sweep::{parse_horizons, parse_list};
        let mut plants = Vec::new();
        for name in self.plant.split(',').map(str::trim) {
            if name.is_empty() {
                return Err(Error::invalid(
                    "plant",
                    format!("'{}' has an empty name", self.plant),
                ));
            }
            plants.push(Plant::resolve(name)?);
        }
        let list = |what, l: &Option<String>| l.as_deref().map(|l| parse_list(what, l)).transpose();
        let x0 = match &self.x0 {
            Some(l) => {
                let n = plants[0].states();
                if plants.iter().any(|p| p.states() != n) {
                    return Err(Error::invalid(
                        "x0",
                        "the plants of this sweep differ in their number of states: \
                         leave out --x0 (each plant's own initial states) or sweep them apart",
                    ));
                }
                Some(parse_states("x0", l, n)?)
            }
            None => None,
        };
        Ok(mpclab::sweep::SweepSpec {
            plants,
            sigmas: list("sigma", &self.sigma)?,
            a: list("a", &self.a)?,
            c: list("c", &self.c)?,
            horizons: self.horizon.as_deref().map(parse_horizons).transpose()?,
            u_min: self
                .u_min
                .as_deref()
                .map(|l| mpclab::sweep::parse_bound_list("u-min", l))
                .transpose()?,
            u_max: self
                .u_max
                .as_deref()
                .map(|l| mpclab::sweep::parse_bound_list("u-max", l))
                .transpose()?,
            controllers: parse_controllers(&self.controllers)?,
            all_controllers: self.controllers.trim() == "all",
            runs: self.runs,
            x0,
            steps: self.steps,
            seed: self.seed,
            threads: self.threads,
        })
    }
}

/// `mpclab sweep`.
pub fn sweep(args: &SweepArgs) -> Result<(), Error> {
    use mpclab::sweep::{self as sw, cell, progress::Progress};
    let flag = args.shard.as_deref().map(sw::parse_shard).transpose()?;
    let choice = sw::choose_shard(flag, args.shards, &|k| std::env::var(k).ok())?;
    let sweep = sw::Sweep::new(&args.spec()?)?;
    if args.out.is_file() {
        return Err(Error::invalid(
            "out",
            format!(
                "{} is a file; the sweep needs a directory",
                args.out.display()
            ),
        ));
    }
    let mut progress = Progress::new(args.quiet);
    progress.log(&format!(
        "{} cells into {}; shard {} ({})",
        sweep.cells.len(),
        args.out.display(),
        choice.shard,
        choice.source
    ));
    let outcome = cell::run_shard(&sweep, &args.out, choice.shard, &mut progress)?;
    if let Some(e) = outcome.failure(&sweep, choice.shard) {
        return Err(e);
    }
    progress.log(&format!(
        "shard {} complete: {} cells computed, {} were already complete",
        choice.shard, outcome.computed, outcome.skipped
    ));
    Ok(())
}

/// `mpclab merge`.
pub fn merge(args: &MergeArgs) -> Result<(), Error> {
    let quiet = args.quiet;
    let mut log = |line: &str| {
        if !quiet {
            eprintln!("mpclab merge: {line}");
        }
    };
    let outcome = mpclab::sweep::merge::merge(&args.dirs, &args.out, &mut log)?;
    log(&format!(
        "{} cells, {} rows: {}",
        outcome.cells,
        outcome.rows,
        outcome
            .files
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    ));
    Ok(())
}

#[derive(Debug, Args)]
pub struct ReproduceArgs {
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: std::path::PathBuf,
    /// Monte-Carlo runs per initial state (M >= 2).
    #[arg(long, default_value_t = 2000)]
    pub runs: usize,
    /// Runs for dp202, the slowest controller (at most --runs).
    #[arg(long, default_value_t = 500)]
    pub dp202_runs: usize,
    /// Runs for each of today's methods, tree, saa and moments (at most --runs).
    #[arg(long, default_value_t = 200)]
    pub modern_runs: usize,
    /// init: `adaptive` (the same root as the thesis' scheme, far faster) or
    /// `fixed` (the thesis' 100 steps of 0.01, literally).
    #[arg(long, value_name = "SCHEME", default_value = "adaptive")]
    pub init_continuation: mpclab::controller::Continuation,
    /// Seed of the common random numbers.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads [default: the number of cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Runs per x0 of the section "the thesis' methods in two dimensions"
    /// (0: no section).
    #[arg(long, value_name = "M", default_value_t = 4)]
    pub two_d_runs: usize,
    /// Plants of that section, comma-separated, or `all` (sine-pair,
    /// sine-chain, pendulum, reactor; the last two have a horizon of 20 and
    /// take minutes per run).
    #[arg(long, value_name = "LIST", default_value = "sine-pair,sine-chain")]
    pub two_d_plants: String,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

/// The problem flags shared by every command.
#[derive(Debug, Args, Clone)]
pub struct ProblemArgs {
    /// Plant: a built-in (sine, shifted-sine, bistable, hump, nearly-linear, reactor,
    /// pendulum, sine-pair, sine-chain, sine-bounded, cstr) or a
    /// TOML plant file (see the README) [default: sine].
    #[arg(long, value_name = "NAME|FILE")]
    pub plant: Option<String>,
    /// Your own plant inline, named `custom`: f0 as an expression in x, e.g.
    /// --f0 '2*tanh(2*x)' (sigma from --sigma, default 0.2; initial states
    /// from --x0, default -1, -0.8, ..., 1).
    #[arg(
        long,
        value_name = "EXPR",
        conflicts_with = "plant",
        allow_hyphen_values = true
    )]
    pub f0: Option<String>,
    /// Noise standard deviation sigma > 0; for a plant of n states one
    /// number for every state or n comma-separated ones, one per state
    /// [default: the plant's first noise level].
    #[arg(long, allow_hyphen_values = true)]
    pub sigma: Option<String>,
    /// A full noise covariance instead of --sigma: n x n numbers, row by row,
    /// comma-separated (symmetric, positive definite).
    #[arg(
        long,
        value_name = "LIST",
        conflicts_with = "sigma",
        allow_hyphen_values = true
    )]
    pub noise_cov: Option<String>,
    /// Control weight a > 0 of the stage cost 1/2((x-c)^2 + a u^2) [default: the plant's, else 2].
    /// Plants of the thesis' form only (others have Q, R, P in their file).
    #[arg(long, allow_negative_numbers = true)]
    pub a: Option<f64>,
    /// Target state c [default: the plant's, else 0]. Plants of the thesis' form only.
    #[arg(long, allow_negative_numbers = true)]
    pub c: Option<f64>,
    /// MPC horizon N (1..=12; 1..=50 for a plant in several dimensions)
    /// [default: the plant's, else 5].
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Lower bound on the control, a hard actuator limit at every stage: one
    /// number, or one per control comma-separated, `-inf` for none
    /// [default: the plant's [bounds], else none].
    #[arg(long, value_name = "LO", allow_hyphen_values = true)]
    pub u_min: Option<String>,
    /// Upper bound on the control, as --u-min; `inf` for none.
    #[arg(long, value_name = "HI", allow_hyphen_values = true)]
    pub u_max: Option<String>,
    /// The risk of every state constraint of the plant, P[h(x) <= 0] >= 1 - epsilon,
    /// 0 < epsilon < 1 [default: the plant's, else 0.05].
    #[arg(long, allow_hyphen_values = true)]
    pub epsilon: Option<f64>,
    /// The weight of every state constraint's soft form, penalty * max(0, h(x))
    /// added to the stage cost, >= 0 [default: the plant's].
    #[arg(long, allow_hyphen_values = true)]
    pub penalty: Option<f64>,
}

impl ProblemArgs {
    /// The flags as the library takes them.
    pub fn flags(&self) -> ProblemFlags {
        ProblemFlags {
            plant: self.plant.clone(),
            f0: self.f0.clone(),
            given: None,
            sigma: self.sigma.clone(),
            noise_cov: self.noise_cov.clone(),
            a: self.a,
            c: self.c,
            horizon: self.horizon,
            u_min: self.u_min.clone(),
            u_max: self.u_max.clone(),
            epsilon: self.epsilon,
            penalty: self.penalty,
        }
    }

    /// The validated problem ([`ProblemFlags::problem`]).
    pub fn problem(&self, x0: Option<Vec<f64>>) -> Result<Problem, Error> {
        self.flags().problem(x0)
    }
}

/// The controllers' options: init's continuation scheme (for init and every
/// controller started from its solution) and today's methods' settings.
#[derive(Debug, Args, Clone)]
pub struct MethodArgs {
    /// init: `adaptive` (default: the same root as the thesis' scheme, far
    /// faster) or `fixed` (the thesis' 100 steps of 0.01, literally).
    #[arg(long, value_name = "SCHEME", default_value = "adaptive")]
    pub init_continuation: String,
    /// tree: stages that branch into the three noise values (0..=3).
    #[arg(long, value_name = "R", default_value_t = 1)]
    pub tree_robust_horizon: usize,
    /// tree: scenario weights, `probability` (1/6, 2/3, 1/6 per branching) or
    /// `equal` (do-mpc: every scenario 1/n).
    #[arg(long, value_name = "WEIGHTS", default_value = "probability")]
    pub tree_weights: String,
    /// tree: the noise after the robust horizon, `zero` or `hold` (do-mpc:
    /// each branch keeps its last value).
    #[arg(long, value_name = "BEYOND", default_value = "zero")]
    pub tree_beyond: String,
    /// tree on a plant of several states: how a node branches, `product`
    /// (the three noise values per axis, 3^n children) or `sigma` (the 2n+1
    /// sigma points of the unscented transform).
    #[arg(long, value_name = "RULE", default_value = "product")]
    pub tree_rule: String,
    /// moments on a plant of several states: its sigma points, `sigma` (the
    /// 2n+1 points of the unscented transform) or `product` (the 3^n points
    /// of the three-point rule per axis).
    #[arg(long, value_name = "RULE", default_value = "sigma")]
    pub moments_rule: String,
    /// moments with chance constraints: the back-off `kappa sqrt(var h)`
    /// with `kappa` from the Gaussian quantile (`gaussian`) or from
    /// Cantelli's inequality, valid for any distribution (`chebyshev`).
    #[arg(long, value_name = "BOUND", default_value = "gaussian")]
    pub moments_tightening: String,
    /// saa: noise sequences (1..=4096).
    #[arg(long, value_name = "K", default_value_t = 32)]
    pub saa_samples: usize,
    /// saa with chance constraints: met on every sample (`scenario`, the
    /// scenario approach) or as a smooth CVaR over the samples (`cvar`).
    #[arg(long, value_name = "FORM", default_value = "scenario")]
    pub saa_chance: String,
    /// tree, saa, moments: where Newton starts, a comma-separated set of
    /// `init` (init's plan), `lq` (the LQ plan), `ref` (u_ref everywhere),
    /// `scenarios` (tree: each scenario's own noise-free plan); the lowest
    /// objective reached is kept.
    #[arg(long, value_name = "LIST", default_value = "init")]
    pub starts: String,
    /// dp202 on a plant of two states: lattice points per axis (5..=202;
    /// default 15; one state always takes the thesis' 202).
    #[arg(long, value_name = "P")]
    pub dp202_points: Option<usize>,
    /// static on a plant of two states: its offline table's states per axis
    /// (5..=401; default 41), with 1.5 times as many controls for one
    /// control, as many per control for two.
    #[arg(long, value_name = "P")]
    pub static_points: Option<usize>,
}

impl MethodArgs {
    /// The flags as the library takes them.
    pub fn flags(&self) -> MethodFlags {
        MethodFlags {
            init_continuation: self.init_continuation.clone(),
            tree_robust_horizon: self.tree_robust_horizon,
            tree_weights: self.tree_weights.clone(),
            tree_beyond: self.tree_beyond.clone(),
            tree_rule: self.tree_rule.clone(),
            moments_rule: self.moments_rule.clone(),
            moments_tightening: self.moments_tightening.clone(),
            saa_samples: self.saa_samples,
            saa_chance: self.saa_chance.clone(),
            starts: self.starts.clone(),
            dp202_points: self.dp202_points,
            static_points: self.static_points,
        }
    }

    /// The validated options.
    pub fn options(&self) -> Result<ControllerOptions, Error> {
        self.flags().options()
    }
}

#[derive(Debug, Args)]
pub struct ControlArgs {
    #[command(flatten)]
    pub problem: ProblemArgs,
    #[command(flatten)]
    pub methods: MethodArgs,
    /// Controller: init, spline, spline-ut, spline-ut-scaled, dp11, dp202, static,
    /// tree, saa, moments, opt.
    #[arg(long, default_value = "init")]
    pub controller: String,
    /// The measured state x: a number, or n comma-separated numbers for a
    /// plant of n states (e.g. --x 0.3,0.01).
    #[arg(long, allow_hyphen_values = true)]
    pub x: String,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(flatten)]
    pub problem: ProblemArgs,
    #[command(flatten)]
    pub methods: MethodArgs,
    /// Initial states, comma-separated (e.g. --x0=-1,0,1); for a plant of n
    /// states bracketed vectors (--x0 '[0.3,0.01],[0.5,0.05]') or n numbers
    /// per state [default: the plant's initial states].
    #[arg(long, allow_hyphen_values = true)]
    pub x0: Option<String>,
    /// Monte-Carlo runs per initial state (M >= 2).
    #[arg(long, default_value_t = 2000)]
    pub runs: usize,
    /// Closed-loop steps per run (T) [default: the plant's, else 10].
    #[arg(long)]
    pub steps: Option<usize>,
    /// Seed of the common random numbers.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Controllers: a comma-separated list or `all`.
    #[arg(long, default_value = "all")]
    pub controllers: String,
    /// Worker threads [default: the number of cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Runs for dp202 (the slowest controller), at most --runs [default: --runs].
    #[arg(long)]
    pub dp202_runs: Option<usize>,
    /// Runs for each of tree, saa and moments, at most --runs [default: --runs].
    #[arg(long)]
    pub modern_runs: Option<usize>,
    /// Write the JSON report here (its fields: docs/ALGORITHMS.md#report-schema).
    #[arg(long)]
    pub out: Option<std::path::PathBuf>,
    /// Write one CSV row per (controller, x0) here.
    #[arg(long)]
    pub csv: Option<std::path::PathBuf>,
    /// Stream run 0 of every x0 and the Monte-Carlo curves to the Rerun viewer:
    /// spawn | connect[=URL] | save=PATH.
    #[arg(long, value_name = "TARGET")]
    pub rerun: Option<String>,
    /// No progress bar and no summary table.
    #[arg(long)]
    pub quiet: bool,
}

impl BenchArgs {
    /// The validated Monte-Carlo configuration.
    pub fn config(&self) -> Result<McConfig, Error> {
        let bench = BenchFlags {
            x0: self.x0.clone(),
            runs: self.runs,
            steps: self.steps,
            seed: self.seed,
            controllers: self.controllers.clone(),
            threads: self.threads,
            dp202_runs: self.dp202_runs,
            modern_runs: self.modern_runs,
        };
        bench.config(&self.problem.flags(), &self.methods.flags())
    }
}

impl ReproduceArgs {
    /// The options of `reproduce` (validated when it starts, before any work).
    pub fn options(&self) -> ReproduceOptions {
        ReproduceOptions {
            out: self.out.clone(),
            runs: self.runs,
            dp202_runs: self.dp202_runs,
            modern_runs: self.modern_runs,
            init_continuation: self.init_continuation,
            seed: self.seed,
            threads: self.threads,
            two_d_runs: self.two_d_runs,
            two_d_plants: if self.two_d_plants.trim() == "all" {
                mpclab::reproduce::TWO_D_ALL.map(String::from).to_vec()
            } else {
                self.two_d_plants
                    .split(',')
                    .map(|p| p.trim().to_string())
                    .filter(|p| !p.is_empty())
                    .collect()
            },
        }
    }
}

/// The progress bar of one Monte-Carlo case on stderr, hidden when stderr is
/// not a terminal or when quiet.
struct CaseBar(Option<indicatif::ProgressBar>);

impl CaseBar {
    fn new(quiet: bool, config: &McConfig) -> CaseBar {
        use std::io::IsTerminal;
        if quiet || !std::io::stderr().is_terminal() {
            return CaseBar(None);
        }
        let bar = indicatif::ProgressBar::new(1);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{prefix} [{bar:40}] {pos}/{len} runs  {elapsed_precise} (eta {eta})",
        ) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_prefix(format!(
            "{}/{}",
            config.problem.plant,
            config.problem.sigma()
        ));
        CaseBar(Some(bar))
    }

    /// (runs done, runs total), redrawn every 16 runs.
    fn update(&self, done: usize, total: usize) {
        if let Some(b) = &self.0 {
            if done == 1 {
                b.set_length(total as u64);
            }
            if done % 16 == 0 || done == total {
                b.set_position(done as u64);
            }
        }
    }

    fn finish(self) {
        if let Some(b) = self.0 {
            b.finish_and_clear();
        }
    }
}

/// `mpclab reproduce`.
pub fn reproduce(args: &ReproduceArgs) -> Result<(), Error> {
    let mut bar: Option<CaseBar> = None;
    let mut progress = |p: Progress| match p {
        Progress::CaseStarted(config) => bar = Some(CaseBar::new(args.quiet, config)),
        Progress::Runs { done, total } => {
            if let Some(b) = &bar {
                b.update(done, total);
            }
        }
        Progress::CaseFinished => {
            if let Some(b) = bar.take() {
                b.finish();
            }
        }
    };
    let mut log = |line: &str| {
        if !args.quiet {
            eprintln!("{line}");
        }
    };
    mpclab::reproduce::reproduce(&args.options(), &mut progress, &mut log)
}

/// The sink for `--rerun TARGET`: validated before any work (an unwritable
/// save path is a usage error); spawn/connect failures only warn.
pub fn rerun_target(target: Option<&str>) -> Result<Option<RerunChoice>, Error> {
    let Some(t) = target else {
        return Ok(None);
    };
    #[cfg(feature = "rerun")]
    {
        let target: mpclab::rerun_sink::RerunTarget = t.parse()?;
        target.check()?;
        Ok(Some(RerunChoice(target)))
    }
    #[cfg(not(feature = "rerun"))]
    {
        Err(Error::invalid(
            "rerun",
            format!(
                "'{t}': this mpclab was built without Rerun support (--no-default-features); \
                 rebuild with the default features to stream"
            ),
        ))
    }
}

/// A validated `--rerun` target.
#[derive(Debug)]
pub struct RerunChoice(#[cfg(feature = "rerun")] mpclab::rerun_sink::RerunTarget);

impl RerunChoice {
    /// Opens the stream (never fails the run: a missing viewer only warns,
    /// once, through `warn`).
    pub fn open(&self, app_id: &str, warn: Box<dyn FnMut(&str) + Send>) -> Box<dyn Sink> {
        #[cfg(feature = "rerun")]
        {
            Box::new(mpclab::rerun_sink::open_with_warnings(
                &self.0, app_id, warn,
            ))
        }
        #[cfg(not(feature = "rerun"))]
        {
            let _ = (app_id, warn);
            Box::new(NullSink)
        }
    }
}

/// Warnings straight to stderr (the headless commands).
fn warn_to_stderr() -> Box<dyn FnMut(&str) + Send> {
    Box::new(|w: &str| eprintln!("warning: {w}"))
}

/// `mpclab` with no command: the dashboard.
#[cfg(not(feature = "tui"))]
pub fn dashboard(_args: &TuiArgs) -> Result<(), Error> {
    Err(Error::invalid(
        "dashboard",
        "this mpclab was built without the feature `tui`; rebuild with the default features \
         for the dashboard, or run a command (mpclab --help)",
    ))
}

/// `mpclab` with no command: the dashboard.
#[cfg(feature = "tui")]
pub fn dashboard(args: &TuiArgs) -> Result<(), Error> {
    let opts = args.options()?;
    match rerun_target(args.rerun.as_deref())? {
        Some(target) => {
            // The sink's warnings go to the dashboard's hint bar, not over the screen.
            let (tx, rx) = crossbeam::channel::unbounded();
            let warn = Box::new(move |w: &str| {
                let _ = tx.send(w.to_string());
            });
            mpclab::tui::run_with_sink(opts, target.open("mpclab", warn), rx)
        }
        None => mpclab::tui::run(opts),
    }
}

/// `mpclab bench`.
pub fn bench(args: &BenchArgs) -> Result<(), Error> {
    let mut config = args.config()?;
    for path in [&args.out, &args.csv].into_iter().flatten() {
        report::check_writable(path)?;
    }
    let rerun = rerun_target(args.rerun.as_deref())?;
    let mut sink: Box<dyn Sink> = match &rerun {
        Some(target) => {
            config.record_runs = 1;
            target.open("mpclab-bench", warn_to_stderr())
        }
        None => Box::new(NullSink),
    };
    let bar = CaseBar::new(args.quiet, &config);
    let report = mpclab::bench::run_and_write(
        &config,
        args.out.as_deref(),
        args.csv.as_deref(),
        sink.as_mut(),
        &mut |done, total| bar.update(done, total),
    );
    bar.finish();
    let report = report?;
    if !args.quiet {
        print!("{}", report.summary());
    }
    Ok(())
}

/// `mpclab control`.
pub fn control(args: &ControlArgs) -> Result<(), Error> {
    let problem = args.problem.problem(None)?;
    let kind = ControllerKind::from_name(&args.controller)?;
    let options = args.methods.options()?;
    let x: State = parse_vector("x", &args.x, problem.states(), false)?;
    let report = mpclab::control::control(&problem, kind, &options, &x)?;
    if args.json {
        println!("{}", report.to_json()?);
    } else {
        print!("{}", report.to_text());
    }
    Ok(())
}
