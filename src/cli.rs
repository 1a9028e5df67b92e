//! Command-line parsing and dispatch. Raw flags become validated values here,
//! before any work starts; errors carry the exit code `main` uses.

use clap::{Args, Parser, Subcommand};
use serde::Serialize;

use mpclab::controller::ControllerKind;
use mpclab::problem::{Cost, Plant, Problem};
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

/// The dashboard's options: `mpclab [OPTIONS]` with no command opens it.
#[derive(Debug, Args, Clone)]
pub struct TuiArgs {
    #[command(flatten)]
    pub problem: ProblemArgs,
    /// Initial state of every episode [default: -1 for sine, -10 for shifted-sine].
    #[arg(long, allow_negative_numbers = true)]
    pub x0: Option<f64>,
    /// Seed of the common random numbers.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Controllers shown at start: a comma-separated list or `all`.
    #[arg(long, default_value = "all")]
    pub controllers: String,
    /// Closed-loop steps per episode.
    #[arg(long, default_value_t = mpclab::sim::DEFAULT_STEPS)]
    pub steps: usize,
}

impl TuiArgs {
    /// The validated dashboard options.
    pub fn options(&self) -> Result<mpclab::tui::TuiOptions, Error> {
        let problem = self.problem.problem()?;
        let x0 = self.x0.unwrap_or(match problem.plant {
            Plant::Sine => -1.0,
            Plant::ShiftedSine => -10.0,
        });
        if !x0.is_finite() {
            return Err(Error::invalid("x0", format!("{x0} (must be finite)")));
        }
        if self.steps == 0 || self.steps > 10_000 {
            return Err(Error::invalid(
                "steps",
                format!("{} (must be between 1 and 10000)", self.steps),
            ));
        }
        Ok(mpclab::tui::TuiOptions {
            problem,
            x0,
            seed: self.seed,
            controllers: parse_controllers(&self.controllers)?,
            steps: self.steps,
        })
    }
}

/// Parses `all` or a comma-separated list of controller names (no duplicates,
/// not empty), in the order given.
pub fn parse_controllers(list: &str) -> Result<Vec<ControllerKind>, Error> {
    if list.trim() == "all" {
        return Ok(ControllerKind::ALL.to_vec());
    }
    let mut out: Vec<ControllerKind> = Vec::new();
    for name in list.split(',').map(str::trim) {
        if name.is_empty() {
            return Err(Error::invalid("controllers", format!("'{list}' has an empty name")));
        }
        let kind = ControllerKind::from_name(name)?;
        if out.contains(&kind) {
            return Err(Error::invalid("controllers", format!("'{name}' is listed twice")));
        }
        out.push(kind);
    }
    Ok(out)
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// What would a controller do here: the first control from one measured state.
    Control(ControlArgs),
}

/// The problem flags shared by every command.
#[derive(Debug, Args, Clone)]
pub struct ProblemArgs {
    /// Plant: sine (4.1) or shifted-sine (4.2).
    #[arg(long, default_value = "sine")]
    pub plant: String,
    /// Noise standard deviation sigma > 0 [default: 0.2 for sine, 3 for shifted-sine].
    #[arg(long, allow_negative_numbers = true)]
    pub sigma: Option<f64>,
    /// Control weight a > 0 of the stage cost 1/2((x-c)^2 + a u^2).
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true)]
    pub a: f64,
    /// Target state c.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub c: f64,
    /// MPC horizon N (1..=12).
    #[arg(long, default_value_t = 5)]
    pub horizon: usize,
}

impl ProblemArgs {
    /// The validated problem.
    pub fn problem(&self) -> Result<Problem, Error> {
        let plant = Plant::from_name(&self.plant)?;
        let sigma = self.sigma.unwrap_or_else(|| plant.default_sigma());
        Problem::new(
            plant,
            sigma,
            self.horizon,
            Cost {
                a: self.a,
                c: self.c,
            },
        )
    }
}

#[derive(Debug, Args)]
pub struct ControlArgs {
    #[command(flatten)]
    pub problem: ProblemArgs,
    /// Controller: init, spline, spline-ut, spline-ut-scaled, dp11, dp202, static.
    #[arg(long, default_value = "init")]
    pub controller: String,
    /// The measured state x.
    #[arg(long, allow_negative_numbers = true)]
    pub x: f64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The answer of `mpclab control`.
#[derive(Debug, Serialize)]
struct ControlReport {
    plant: Plant,
    sigma: f64,
    a: f64,
    c: f64,
    horizon: usize,
    controller: &'static str,
    x: f64,
    u: f64,
    u_sequence: Option<Vec<f64>>,
    value: Option<f64>,
    fallbacks: u64,
    halved_steps: u64,
}

/// `mpclab control`.
pub fn control(args: &ControlArgs) -> Result<(), Error> {
    let problem = args.problem.problem()?;
    let kind = ControllerKind::from_name(&args.controller)?;
    if !args.x.is_finite() {
        return Err(Error::invalid("x", format!("{} (must be finite)", args.x)));
    }
    let mut ctrl = kind.build(&problem);
    let d = ctrl.decide(args.x);
    let fb = ctrl.fallbacks();
    let report = ControlReport {
        plant: problem.plant,
        sigma: problem.sigma,
        a: problem.cost.a,
        c: problem.cost.c,
        horizon: problem.horizon,
        controller: kind.name(),
        x: args.x,
        u: d.u,
        u_sequence: ctrl.plan().map(<[f64]>::to_vec),
        value: d.value,
        fallbacks: fb.total(),
        halved_steps: fb.halved_steps,
    };
    if args.json {
        let text = serde_json::to_string(&report)
            .map_err(|e| Error::Numerical(format!("cannot encode the report: {e}")))?;
        println!("{text}");
    } else {
        println!(
            "{} on {} (sigma {}, N {}, a {}, c {}) at x = {}",
            report.controller,
            report.plant,
            report.sigma,
            report.horizon,
            report.a,
            report.c,
            report.x
        );
        println!("  u       = {:.12}", report.u);
        if let Some(v) = report.value {
            let what = if kind == ControllerKind::Init {
                "approximate value (4.6)"
            } else {
                "value estimate"
            };
            println!("  {what} = {v:.12}");
        }
        if let Some(seq) = &report.u_sequence {
            let s: Vec<String> = seq.iter().map(|u| format!("{u:.9}")).collect();
            println!("  init U  = [{}]", s.join(", "));
        }
        println!(
            "  fallbacks = {} (halved continuation steps: {})",
            report.fallbacks, report.halved_steps
        );
    }
    Ok(())
}
