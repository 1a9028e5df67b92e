//! The command line's settings as plain values, for every front end: the
//! `mpclab` binary fills them from its flags, the Python package from keyword
//! arguments, and both get the same problem, controller options and
//! Monte-Carlo configuration from the same text, with the same errors.
//!
//! Every field holds what the flag of its name holds (`sigma` the text of
//! `--sigma`, `u_min` that of `--u-min`, ...); `None` is a flag not given.

use crate::controller::{ControllerKind, ControllerOptions};
use crate::error::{Error, Result};
use crate::problem::{Bounds, Cost, Noise, Plant, Problem, MAX_HORIZON, MAX_HORIZON_ND};
use crate::sim::montecarlo::{McConfig, McOptions};
use crate::vector::{parse_states, parse_vector, State};

/// The problem flags shared by every command.
#[derive(Clone, Debug, Default)]
pub struct ProblemFlags {
    /// `--plant NAME|FILE`.
    pub plant: Option<String>,
    /// `--f0 EXPR`, the inline plant `custom`.
    pub f0: Option<String>,
    /// A plant already made (a front end's plant object); takes the place of
    /// `plant` and `f0`.
    pub given: Option<Plant>,
    pub sigma: Option<String>,
    pub noise_cov: Option<String>,
    pub a: Option<f64>,
    pub c: Option<f64>,
    pub horizon: Option<usize>,
    pub u_min: Option<String>,
    pub u_max: Option<String>,
    pub epsilon: Option<f64>,
    pub penalty: Option<f64>,
}

impl ProblemFlags {
    /// The plant of `given`, `f0` or `plant` (`x0`: the inline plant's
    /// initial states, from `--x0` where the command has a list).
    pub fn plant(&self, x0: Option<Vec<f64>>) -> Result<Plant> {
        if let Some(p) = &self.given {
            return Ok(p.clone());
        }
        match (&self.f0, &self.plant) {
            (Some(f0), _) => {
                let sigma = match &self.sigma {
                    Some(t) => Some(parse_vector::<1>("sigma", t, 1, false)?.first()),
                    None => None,
                };
                if self.noise_cov.is_some() {
                    return Err(Error::invalid(
                        "noise-cov",
                        "--f0 is a plant of one state: give its noise with --sigma",
                    ));
                }
                Plant::inline(f0, sigma, x0)
            }
            (None, Some(name)) => Plant::resolve(name),
            (None, None) => Ok(Plant::sine()),
        }
    }

    /// The validated problem. The plant itself is checked where the
    /// controllers that will run are known (`check_controllers` in `control`
    /// and `McConfig::new`, `check_plant` for the dashboard).
    pub fn problem(&self, x0: Option<Vec<f64>>) -> Result<Problem> {
        let plant = self.plant(x0)?;
        let d = plant.defaults();
        let n = plant.states();
        let noise = match (&self.sigma, &self.noise_cov) {
            (Some(t), _) => Noise::from_std(&parse_vector::<8>("sigma", t, n, true)?)?,
            (None, Some(t)) => {
                let values = parse_states("noise-cov", t, n * n)?;
                if values.len() != 1 {
                    return Err(Error::invalid(
                        "noise-cov",
                        format!(
                            "{} numbers, expected {} ({n} x {n})",
                            values.len() * n * n,
                            n * n
                        ),
                    ));
                }
                let flat: Vec<f64> = values[0].iter().copied().collect();
                Noise::from_cov(&flat, n)?
            }
            (None, None) => plant.default_noise(),
        };
        if !plant.is_scalar_affine() {
            if let Some((flag, _)) = [("a", self.a), ("c", self.c)]
                .iter()
                .find(|(_, v)| v.is_some())
            {
                return Err(Error::invalid(
                    flag,
                    format!(
                        "--a and --c are the thesis' cost 1/2((x - c)^2 + a u^2); plant '{}' has \
                         {n} states and its own cost (Q, R, P, x_ref, u_ref in its file)",
                        plant.name()
                    ),
                ));
            }
            let max = MAX_HORIZON_ND;
            let horizon = self.horizon.or(d.horizon).unwrap_or(5);
            if horizon == 0 || horizon > max {
                return Err(Error::invalid(
                    "horizon",
                    format!("{horizon} (must be between 1 and {max})"),
                ));
            }
            let cost = plant.default_cost();
            let bounds = bounds_of(&plant, self.u_min.as_deref(), self.u_max.as_deref())?;
            let problem = Problem::with_noise(plant, noise, horizon, cost)?.with_bounds(bounds)?;
            return with_constraint_flags(problem, self.epsilon, self.penalty);
        }
        let defaults = plant.default_cost();
        let horizon = self.horizon.or(d.horizon).unwrap_or(5);
        if horizon > MAX_HORIZON {
            return Err(Error::invalid(
                "horizon",
                format!("{horizon} (must be between 1 and {MAX_HORIZON})"),
            ));
        }
        let bounds = bounds_of(&plant, self.u_min.as_deref(), self.u_max.as_deref())?;
        Problem::new(
            plant,
            noise.sigma(),
            horizon,
            Cost::scalar(
                self.a.unwrap_or(defaults.a()),
                self.c.unwrap_or(defaults.c()),
            ),
        )?
        .with_bounds(bounds)
        .and_then(|p| with_constraint_flags(p, self.epsilon, self.penalty))
    }
}

/// `problem` with `--epsilon`/`--penalty` applied to its constraints.
fn with_constraint_flags(
    mut problem: Problem,
    epsilon: Option<f64>,
    penalty: Option<f64>,
) -> Result<Problem> {
    if epsilon.is_none() && penalty.is_none() {
        return Ok(problem);
    }
    if problem.constraints.is_empty() {
        let flag = if epsilon.is_some() {
            "epsilon"
        } else {
            "penalty"
        };
        return Err(Error::invalid(
            flag,
            format!(
                "plant '{}' has no state constraints ([constraints] in its file) for --{flag} to apply to",
                problem.plant.name()
            ),
        ));
    }
    problem.constraints = problem.constraints.with(epsilon, penalty)?;
    Ok(problem)
}

/// Bounds from `--u-min`/`--u-max` over `plant`'s own: one number per
/// control (`inf`, `-inf` for an open side).
pub fn bounds_of(plant: &Plant, u_min: Option<&str>, u_max: Option<&str>) -> Result<Bounds> {
    let own = plant.bounds();
    let m = plant.controls();
    let side = |flag: &'static str, text: Option<&str>, own: &[f64]| -> Result<Vec<f64>> {
        let Some(text) = text else {
            return Ok(own.to_vec());
        };
        let t = text.trim();
        let inner = t
            .strip_prefix('[')
            .and_then(|r| r.strip_suffix(']'))
            .unwrap_or(t);
        let values = inner
            .split(',')
            .map(|w| match w.trim().parse::<f64>() {
                Ok(v) if !v.is_nan() => Ok(v),
                _ => Err(Error::invalid(
                    flag,
                    format!("'{}' is not a number (inf or -inf for no bound)", w.trim()),
                )),
            })
            .collect::<Result<Vec<f64>>>()?;
        if values.len() != m {
            return Err(Error::invalid(
                flag,
                format!(
                    "'{text}' has {} number{}, but plant '{}' has {m} control{} ({})",
                    values.len(),
                    if values.len() == 1 { "" } else { "s" },
                    plant.name(),
                    if m == 1 { "" } else { "s" },
                    plant.control_names().join(", ")
                ),
            ));
        }
        Ok(values)
    };
    let lo = side("u-min", u_min, own.lo())?;
    let hi = side("u-max", u_max, own.hi())?;
    Bounds::new(&lo, &hi, &plant.control_names())
}

/// The controllers' options as the flags give them: init's continuation
/// scheme (for init and every controller started from its solution) and
/// today's methods' settings. `Default` holds the flags' defaults.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MethodFlags {
    pub init_continuation: String,
    pub tree_robust_horizon: usize,
    pub tree_weights: String,
    pub tree_beyond: String,
    pub tree_rule: String,
    pub moments_rule: String,
    pub moments_tightening: String,
    pub saa_samples: usize,
    pub saa_chance: String,
    pub starts: String,
    pub dp202_points: Option<usize>,
    pub static_points: Option<usize>,
}

/// The flags' names (with `_` for `-`), in `--help`'s order.
pub const METHOD_FLAGS: [&str; 12] = [
    "init_continuation",
    "tree_robust_horizon",
    "tree_weights",
    "tree_beyond",
    "tree_rule",
    "moments_rule",
    "moments_tightening",
    "saa_samples",
    "saa_chance",
    "starts",
    "dp202_points",
    "static_points",
];

impl Default for MethodFlags {
    fn default() -> Self {
        MethodFlags {
            init_continuation: "adaptive".into(),
            tree_robust_horizon: 1,
            tree_weights: "probability".into(),
            tree_beyond: "zero".into(),
            tree_rule: "product".into(),
            moments_rule: "sigma".into(),
            moments_tightening: "gaussian".into(),
            saa_samples: 32,
            saa_chance: "scenario".into(),
            starts: "init".into(),
            dp202_points: None,
            static_points: None,
        }
    }
}

impl MethodFlags {
    /// The validated options.
    pub fn options(&self) -> Result<ControllerOptions> {
        let options = ControllerOptions {
            tree_robust_horizon: self.tree_robust_horizon,
            tree_weights: self.tree_weights.parse()?,
            tree_beyond: self.tree_beyond.parse()?,
            tree_rule: self.tree_rule.parse()?,
            moments_rule: self.moments_rule.parse()?,
            moments_tightening: self.moments_tightening.parse()?,
            saa_samples: self.saa_samples,
            saa_chance: self.saa_chance.parse()?,
            starts: self.starts.parse()?,
            init_continuation: self.init_continuation.parse()?,
            dp202_points: self.dp202_points,
            static_points: self.static_points,
        };
        options.validate()?;
        Ok(options)
    }

    /// Sets the flag `name` (one of [`METHOD_FLAGS`], `-` or `_`) from its
    /// text, as the command line reads it.
    pub fn set(&mut self, name: &str, text: &str) -> Result<()> {
        let count = |flag: &'static str| -> Result<usize> {
            text.trim().parse::<usize>().map_err(|_| {
                Error::invalid(flag, format!("'{text}' is not a non-negative whole number"))
            })
        };
        match name.replace('-', "_").as_str() {
            "init_continuation" => self.init_continuation = text.to_string(),
            "tree_robust_horizon" => self.tree_robust_horizon = count("tree-robust-horizon")?,
            "tree_weights" => self.tree_weights = text.to_string(),
            "tree_beyond" => self.tree_beyond = text.to_string(),
            "tree_rule" => self.tree_rule = text.to_string(),
            "moments_rule" => self.moments_rule = text.to_string(),
            "moments_tightening" => self.moments_tightening = text.to_string(),
            "saa_samples" => self.saa_samples = count("saa-samples")?,
            "saa_chance" => self.saa_chance = text.to_string(),
            "starts" => self.starts = text.to_string(),
            "dp202_points" => self.dp202_points = Some(count("dp202-points")?),
            "static_points" => self.static_points = Some(count("static-points")?),
            _ => {
                return Err(Error::Unknown {
                    kind: "controller option",
                    name: name.to_string(),
                    expected: METHOD_FLAGS.join(", "),
                })
            }
        }
        Ok(())
    }
}

/// The flags of `bench` beyond the problem and the controllers' options.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BenchFlags {
    /// `--x0`: initial states (the plant's when `None`).
    pub x0: Option<String>,
    pub runs: usize,
    pub steps: Option<usize>,
    pub seed: u64,
    /// `--controllers`: a comma-separated list or `all`.
    pub controllers: String,
    pub threads: Option<usize>,
    pub dp202_runs: Option<usize>,
    pub modern_runs: Option<usize>,
}

impl Default for BenchFlags {
    fn default() -> Self {
        BenchFlags {
            x0: None,
            runs: 2000,
            steps: None,
            seed: 1,
            controllers: "all".into(),
            threads: None,
            dp202_runs: None,
            modern_runs: None,
        }
    }
}

impl BenchFlags {
    /// The validated Monte-Carlo configuration.
    pub fn config(&self, problem: &ProblemFlags, methods: &MethodFlags) -> Result<McConfig> {
        // The inline plant (--f0) takes its initial states from --x0.
        let inline_x0 = match (&self.x0, &problem.f0, &problem.given) {
            (Some(list), Some(_), None) => Some(parse_floats("x0", list)?),
            _ => None,
        };
        let problem = problem.problem(inline_x0)?;
        let x0: Vec<State> = match &self.x0 {
            Some(list) => parse_states("x0", list, problem.states())?,
            None => problem.plant.x0_grid(),
        };
        let steps = steps_of(self.steps, &problem.plant);
        let controllers = controllers_for(&self.controllers, &problem)?;
        McConfig::new(
            problem,
            x0,
            McOptions {
                runs: self.runs,
                steps,
                seed: self.seed,
                controllers,
                threads: self.threads,
                dp202_runs: self.dp202_runs,
                modern_runs: self.modern_runs,
                controller_options: methods.options()?,
            },
        )
    }
}

/// `--steps`, else the plant's episode length, else the thesis' 10.
pub fn steps_of(flag: Option<usize>, plant: &Plant) -> usize {
    flag.or(plant.defaults().steps)
        .unwrap_or(crate::sim::DEFAULT_STEPS)
}

/// `list` for `problem`: `all` is every controller that runs on it
/// ([`ControllerKind::supports`]), a list is taken as given (and checked
/// later, with a message for any that does not run there).
pub fn controllers_for(list: &str, problem: &Problem) -> Result<Vec<ControllerKind>> {
    let kinds = parse_controllers(list)?;
    Ok(if list.trim() == "all" {
        kinds
            .into_iter()
            .filter(|k| k.supports(problem).is_ok())
            .collect()
    } else {
        kinds
    })
}

/// Parses `all` or a comma-separated list of controller names (no duplicates,
/// not empty), in the order given.
pub fn parse_controllers(list: &str) -> Result<Vec<ControllerKind>> {
    if list.trim() == "all" {
        return Ok(ControllerKind::ALL.to_vec());
    }
    let mut out: Vec<ControllerKind> = Vec::new();
    for name in list.split(',').map(str::trim) {
        if name.is_empty() {
            return Err(Error::invalid(
                "controllers",
                format!("'{list}' has an empty name"),
            ));
        }
        let kind = ControllerKind::from_name(name)?;
        if out.contains(&kind) {
            return Err(Error::invalid(
                "controllers",
                format!("'{name}' is listed twice"),
            ));
        }
        out.push(kind);
    }
    Ok(out)
}

/// Parses a comma-separated list of finite numbers (not empty).
pub fn parse_floats(what: &'static str, list: &str) -> Result<Vec<f64>> {
    if list.trim().is_empty() {
        return Err(Error::invalid(what, "the list is empty"));
    }
    list.split(',')
        .map(|t| {
            let t = t.trim();
            match t.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                Ok(v) => Err(Error::invalid(what, format!("{v} (must be finite)"))),
                Err(_) => Err(Error::invalid(what, format!("'{t}' is not a number"))),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flags_defaults_are_the_options_defaults() {
        assert_eq!(
            MethodFlags::default().options().unwrap(),
            ControllerOptions::default()
        );
    }

    #[test]
    fn options_are_set_by_their_flag_names() {
        let mut m = MethodFlags::default();
        m.set("tree-robust-horizon", "2").unwrap();
        m.set("saa_samples", "64").unwrap();
        assert_eq!(m.options().unwrap().tree_robust_horizon, 2);
        assert_eq!(m.options().unwrap().saa_samples, 64);
        let e = m.set("tree_depth", "2").unwrap_err().to_string();
        assert!(e.contains("tree_robust_horizon"), "{e}");
    }
}
