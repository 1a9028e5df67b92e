//! Parameter sweeps (`mpclab sweep`, `mpclab merge`): the cartesian product
//! of plants, noise levels, control weights, targets and horizons, each cell
//! one `bench` case, written to `DIR/cells/<id>.json` when complete.
//!
//! - [`Sweep`]: the grid of [`Cell`]s in manifest order and the manifest
//!   `DIR/sweep.json` that says what "all cells" means;
//! - [`Shard`]: which cells one process runs (`--shard I/N`, a Slurm job
//!   array, a Kubernetes Indexed Job), decided by the cell id alone;
//! - [`cell`]: running one cell and writing it atomically, resuming;
//! - [`merge`]: checking that every cell is there exactly once, the tidy
//!   table `sweep.csv` and the figures;
//! - [`progress`]: a progress bar on a terminal, one line per cell in a log.
//!
//! A cell's id is the first 16 hex digits of the SHA-256 of its canonical
//! configuration ([`Cell::canonical`]): a text of one `key value` line per
//! setting, numbers as the hex of their IEEE-754 bits (exact) with the decimal
//! beside, the plant by content (name, canonical f0, noise stream id and the
//! hash of everything that defines it) and never by path. Its shard among N
//! is the first 16 hex digits read as a number, modulo N. Neither depends on
//! the command line's order of flags, on paths or on the machine.

pub mod cell;
pub mod merge;
pub mod progress;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::controller::ControllerKind;
use crate::error::{Error, Result};
use crate::problem::{Cost, Noise, Plant, Problem};
use crate::sim::montecarlo::{McConfig, McOptions};
use crate::vector::State;

/// Version of the canonical encoding, the cell files and the manifest. A
/// change of any of them that could change a number or a column bumps it, so
/// cells of an older mpclab never pass for current ones.
pub const FORMAT: u32 = 1;

/// Most values one list may expand to.
pub const MAX_LIST: usize = 10_000;
/// Most cells one sweep may have.
pub const MAX_CELLS: usize = 100_000;

/// What the command line gives: every list already parsed.
#[derive(Clone, Debug)]
pub struct SweepSpec {
    pub plants: Vec<Plant>,
    /// Noise levels, each a standard deviation on every state; `None`: each
    /// plant's own levels.
    pub sigmas: Option<Vec<f64>>,
    /// Control weights (plants of the thesis' form); `None`: the plant's
    /// default, else 2.
    pub a: Option<Vec<f64>>,
    /// Targets (plants of the thesis' form); `None`: the plant's default, else 0.
    pub c: Option<Vec<f64>>,
    /// Horizons; `None`: the plant's default, else 5.
    pub horizons: Option<Vec<usize>>,
    /// Lower and upper bounds of a one-control plant's control (infinite:
    /// none), each list an axis; `None`: the plant's own bounds.
    pub u_min: Option<Vec<f64>>,
    pub u_max: Option<Vec<f64>>,
    pub controllers: Vec<ControllerKind>,
    /// `--controllers all`: in each cell, the controllers that run on its plant.
    pub all_controllers: bool,
    pub runs: usize,
    /// Initial states of every cell; `None`: each plant's own.
    pub x0: Option<Vec<State>>,
    /// Closed-loop steps per run; `None`: each plant's own, else 10.
    pub steps: Option<usize>,
    pub seed: u64,
    /// Worker threads per cell (not part of a cell: results do not depend on it).
    pub threads: Option<usize>,
}

/// One cell: one bench case.
#[derive(Clone, Debug)]
pub struct Cell {
    pub id: String,
    pub config: McConfig,
    pub canonical: String,
}

/// One line of the manifest: the cell's id, where it sits in the grid, and its
/// canonical configuration (so a changed cell can be explained line by line).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ManifestCell {
    pub id: String,
    pub plant: String,
    /// The noise standard deviation (of the first state, for a plant in
    /// several dimensions: `noise` has them all).
    pub sigma: f64,
    /// The standard deviations per state, for a plant in several dimensions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise: Option<Vec<f64>>,
    /// a and c of the thesis' cost form (absent for a plant's own cost).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub a: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub c: Option<f64>,
    pub horizon: usize,
    /// The controls' bounds, `[lo, hi]` per control, when the cell has any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds: Option<String>,
    pub canonical: String,
}

impl ManifestCell {
    /// `plant sigma=.. a=.. c=.. N=..`, for messages.
    pub fn describe(&self) -> String {
        let sigma = match &self.noise {
            Some(std) => format!(
                "({})",
                std.iter()
                    .map(|s| s.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            None => self.sigma.to_string(),
        };
        let bounds = self
            .bounds
            .as_ref()
            .map_or(String::new(), |b| format!(" u in {b}"));
        match (self.a, self.c) {
            (Some(a), Some(c)) => format!(
                "{} sigma={sigma} a={a} c={c} N={}{bounds}",
                self.plant, self.horizon
            ),
            _ => format!("{} sigma={sigma} N={}{bounds}", self.plant, self.horizon),
        }
    }
}

/// `DIR/sweep.json`: every cell of the sweep in order. The same bytes from
/// every shard (nothing of the shard, the machine or the time is in it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: u32,
    pub cells: Vec<ManifestCell>,
}

impl Manifest {
    pub fn ids(&self) -> Vec<&str> {
        self.cells.iter().map(|c| c.id.as_str()).collect()
    }
}

/// The whole grid, in manifest order: plant (outermost), sigma, a, c, N.
#[derive(Clone, Debug)]
pub struct Sweep {
    pub cells: Vec<Cell>,
}

impl Sweep {
    /// Expands and validates every cell (each as `McConfig::new` validates a
    /// bench case, the plant checked for the controllers) before any work.
    pub fn new(spec: &SweepSpec) -> Result<Sweep> {
        let mut names: Vec<&str> = Vec::new();
        for p in &spec.plants {
            if names.contains(&p.name()) {
                return Err(Error::invalid(
                    "plant",
                    format!(
                        "two plants are named '{}': the cells, table rows and figures of a sweep \
                         tell plants apart by name",
                        p.name()
                    ),
                ));
            }
            names.push(p.name());
        }
        let mut cells = Vec::new();
        for plant in &spec.plants {
            let d = plant.defaults();
            let scalar = plant.is_scalar_affine();
            if !scalar && (spec.a.is_some() || spec.c.is_some()) {
                return Err(Error::invalid(
                    if spec.a.is_some() { "a" } else { "c" },
                    format!(
                        "--a and --c are the thesis' cost 1/2((x - c)^2 + a u^2); plant '{}' has \
                         {} states and its own cost (Q, R, P, x_ref, u_ref in its file)",
                        plant.name(),
                        plant.states()
                    ),
                ));
            }
            let levels: Vec<Noise> = match &spec.sigmas {
                Some(list) => list
                    .iter()
                    .map(|&s| Noise::from_std(&vec![s; plant.states()]))
                    .collect::<Result<_>>()?,
                None => plant.noise_levels().to_vec(),
            };
            let a_list = spec
                .a
                .clone()
                .unwrap_or_else(|| vec![d.a.unwrap_or(Cost::default().a())]);
            let c_list = spec
                .c
                .clone()
                .unwrap_or_else(|| vec![d.c.unwrap_or(Cost::default().c())]);
            let (a_list, c_list) = if scalar {
                (a_list, c_list)
            } else {
                (vec![f64::NAN], vec![f64::NAN])
            };
            let n_list = spec
                .horizons
                .clone()
                .unwrap_or_else(|| vec![d.horizon.unwrap_or(5)]);
            let x0 = spec.x0.clone().unwrap_or_else(|| plant.x0_grid());
            let own = plant.bounds();
            if (spec.u_min.is_some() || spec.u_max.is_some()) && plant.controls() != 1 {
                return Err(Error::invalid(
                    if spec.u_min.is_some() {
                        "u-min"
                    } else {
                        "u-max"
                    },
                    format!(
                        "sweeps bound one control; plant '{}' has {} ({}): give its bounds in \
                         its file's [bounds]",
                        plant.name(),
                        plant.controls(),
                        plant.control_names().join(", ")
                    ),
                ));
            }
            let lo_list = spec.u_min.clone().unwrap_or_else(|| vec![own.lo()[0]]);
            let hi_list = spec.u_max.clone().unwrap_or_else(|| vec![own.hi()[0]]);
            let mut boxes = Vec::new();
            for &lo in &lo_list {
                for &hi in &hi_list {
                    boxes.push(if plant.controls() == 1 {
                        crate::problem::Bounds::new(&[lo], &[hi], &plant.control_names())?
                    } else {
                        own
                    });
                }
            }
            for noise in &levels {
                for &a in &a_list {
                    for &c in &c_list {
                        for (&n, bounds) in n_list
                            .iter()
                            .flat_map(|n| boxes.iter().map(move |b| (n, b)))
                        {
                            if cells.len() >= MAX_CELLS {
                                return Err(Error::invalid(
                                    "sweep",
                                    format!("more than {MAX_CELLS} cells"),
                                ));
                            }
                            let problem = if scalar {
                                Problem::new(plant.clone(), noise.sigma(), n, Cost::scalar(a, c))?
                            } else {
                                Problem::with_noise(plant.clone(), *noise, n, plant.default_cost())?
                            }
                            .with_bounds(*bounds)?;
                            let controllers = if spec.all_controllers {
                                spec.controllers
                                    .iter()
                                    .copied()
                                    .filter(|k| k.supports(&problem).is_ok())
                                    .collect()
                            } else {
                                spec.controllers.clone()
                            };
                            let config = McConfig::new(
                                problem,
                                x0.clone(),
                                McOptions {
                                    runs: spec.runs,
                                    steps: spec
                                        .steps
                                        .or(d.steps)
                                        .unwrap_or(crate::sim::DEFAULT_STEPS),
                                    seed: spec.seed,
                                    controllers,
                                    threads: spec.threads,
                                    dp202_runs: None,
                                    modern_runs: None,
                                    controller_options: Default::default(),
                                },
                            )?;
                            cells.push(Cell::new(config));
                        }
                    }
                }
            }
        }
        Ok(Sweep { cells })
    }

    /// The manifest of this sweep.
    pub fn manifest(&self) -> Manifest {
        Manifest {
            format: FORMAT,
            cells: self.cells.iter().map(Cell::manifest_cell).collect(),
        }
    }
}

/// A list of bounds: numbers as [`parse_list`] takes them, or `inf`, `-inf`.
pub fn parse_bound_list(what: &'static str, list: &str) -> Result<Vec<f64>> {
    let mut out = Vec::new();
    for item in list.split(',') {
        match item.trim() {
            "inf" | "+inf" => out.push(f64::INFINITY),
            "-inf" => out.push(f64::NEG_INFINITY),
            other => out.extend(parse_list(what, other)?),
        }
    }
    Ok(out)
}

/// `3fd3333333333333 (0.3)`: exact bits, and the number for a reader.
fn exact(x: f64) -> String {
    format!("{:016x} ({x})", x.to_bits())
}

impl Cell {
    /// The cell of a validated bench configuration.
    pub fn new(config: McConfig) -> Cell {
        let canonical = canonical(&config);
        Cell {
            id: cell_id(&canonical),
            config,
            canonical,
        }
    }

    pub fn manifest_cell(&self) -> ManifestCell {
        let p = &self.config.problem;
        let thesis = p.is_thesis_form();
        ManifestCell {
            id: self.id.clone(),
            plant: p.plant.name().to_string(),
            sigma: p.noise.std()[0],
            noise: (p.states() > 1).then(|| p.noise.std().to_vec()),
            a: thesis.then(|| p.cost.a()),
            c: thesis.then(|| p.cost.c()),
            horizon: p.horizon,
            bounds: p.is_bounded().then(|| p.bounds.text(" ")),
            canonical: self.canonical.clone(),
        }
    }

    /// `plant sigma=.. a=.. c=.. N=..`, for messages.
    pub fn describe(&self) -> String {
        self.manifest_cell().describe()
    }
}

/// The canonical configuration of a cell (module docs): what the id hashes.
pub fn canonical(config: &McConfig) -> String {
    let p = &config.problem;
    let mut s = String::new();
    let _ = writeln!(s, "mpclab sweep cell {FORMAT}");
    let _ = writeln!(s, "plant {}", p.plant.name());
    let _ = writeln!(s, "f0 {}", p.plant.f0_canonical());
    let _ = writeln!(s, "noise_id {:016x}", p.plant.noise_id());
    let _ = writeln!(s, "plant_identity {:016x}", p.plant.identity());
    if p.states() == 1 {
        let _ = writeln!(s, "sigma {}", exact(p.sigma()));
    } else {
        let cov: Vec<String> = p.noise.cov().iter().map(|&v| exact(v)).collect();
        let _ = writeln!(s, "noise_cov {}", cov.join(" "));
    }
    if p.is_thesis_form() {
        let _ = writeln!(s, "a {}", exact(p.cost.a()));
        let _ = writeln!(s, "c {}", exact(p.cost.c()));
    } else {
        let c = &p.cost;
        let all: Vec<String> = c
            .q()
            .iter()
            .chain(c.r())
            .chain(c.p())
            .chain(c.x_ref())
            .chain(c.u_ref())
            .map(|&v| exact(v))
            .collect();
        let _ = writeln!(s, "cost {}", all.join(" "));
    }
    let _ = writeln!(s, "horizon {}", p.horizon);
    if p.is_bounded() {
        let b: Vec<String> = p
            .bounds
            .lo()
            .iter()
            .zip(p.bounds.hi())
            .map(|(&l, &h)| format!("{} {}", exact(l), exact(h)))
            .collect();
        let _ = writeln!(s, "bounds {}", b.join(" "));
    }
    let names: Vec<&str> = config.controllers.iter().map(|k| k.name()).collect();
    let _ = writeln!(s, "controllers {}", names.join(","));
    let _ = writeln!(s, "runs {}", config.runs);
    let _ = writeln!(s, "steps {}", config.steps);
    let _ = writeln!(s, "seed {}", config.seed);
    let x0: Vec<String> = config
        .x0
        .iter()
        .map(|x| x.iter().map(|&v| exact(v)).collect::<Vec<_>>().join(","))
        .collect();
    let _ = writeln!(s, "x0 {}", x0.join(" "));
    s
}

/// The id of a canonical configuration: 16 hex digits of its SHA-256.
pub fn cell_id(canonical: &str) -> String {
    let digest = Sha256::digest(canonical.as_bytes());
    digest[..8].iter().fold(String::new(), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    })
}

/// Whether `name` has the form of a cell id (16 lowercase hex digits).
pub fn is_cell_id(name: &str) -> bool {
    name.len() == 16
        && name
            .bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

/// The first line where two canonical configurations differ, as
/// `key: old -> new`, for messages.
pub fn first_difference(old: &str, new: &str) -> String {
    let (o, n): (Vec<&str>, Vec<&str>) = (old.lines().collect(), new.lines().collect());
    for i in 0..o.len().max(n.len()) {
        let (a, b) = (o.get(i).copied(), n.get(i).copied());
        if a != b {
            let key = a.or(b).and_then(|l| l.split(' ').next()).unwrap_or("?");
            let value = |l: Option<&str>| {
                l.map_or("(none)".to_string(), |l| {
                    l.split_once(' ').map_or("", |x| x.1).to_string()
                })
            };
            return format!("{key}: {} -> {}", value(a), value(b));
        }
    }
    "no difference".to_string()
}

/// One shard of N (1-based `index`, as `--shard I/N`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

impl Shard {
    /// Every cell.
    pub const ALL: Shard = Shard { index: 1, count: 1 };

    pub fn new(index: u64, count: u64, what: &'static str) -> Result<Shard> {
        if count == 0 {
            return Err(Error::invalid(
                what,
                "the number of shards must be at least 1",
            ));
        }
        if index == 0 || index > count {
            return Err(Error::invalid(
                what,
                format!("shard {index} of {count}: the shard must be between 1 and {count}"),
            ));
        }
        Ok(Shard { index, count })
    }

    /// Whether the cell with this id is in this shard.
    pub fn contains(&self, id: &str) -> bool {
        shard_of(id, self.count) == self.index
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// The 1-based shard of N a cell id belongs to.
pub fn shard_of(id: &str, count: u64) -> u64 {
    let v = u64::from_str_radix(&id[..16.min(id.len())], 16).unwrap_or(0);
    v % count + 1
}

/// Parses `--shard I/N`.
pub fn parse_shard(s: &str) -> Result<Shard> {
    let bad = || {
        Error::invalid(
            "shard",
            format!("'{s}' (expected I/N with 1 <= I <= N, e.g. --shard 2/4)"),
        )
    };
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let i: u64 = i.trim().parse().map_err(|_| bad())?;
    let n: u64 = n.trim().parse().map_err(|_| bad())?;
    Shard::new(i, n, "shard")
}

/// Which shard this process runs, and a sentence saying where that came from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ShardChoice {
    pub shard: Shard,
    pub source: String,
}

/// Environment variables read by [`choose_shard`].
pub const SHARD_ENV: [&str; 6] = [
    "SLURM_ARRAY_TASK_ID",
    "SLURM_ARRAY_TASK_MIN",
    "SLURM_ARRAY_TASK_MAX",
    "SLURM_ARRAY_TASK_COUNT",
    "SLURM_ARRAY_TASK_STEP",
    "JOB_COMPLETION_INDEX",
];

/// The shard: `--shard I/N` if given; else a Slurm job array's task
/// (SLURM_ARRAY_TASK_ID with _MIN and _MAX or _COUNT, and _STEP when the
/// array has one); else a Kubernetes Indexed Job's JOB_COMPLETION_INDEX
/// (0-based) with `--shards N`; else every cell. `env` reads a variable.
pub fn choose_shard(
    flag: Option<Shard>,
    shards: Option<u64>,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<ShardChoice> {
    if let Some(shard) = flag {
        return Ok(ShardChoice {
            shard,
            source: "from --shard".to_string(),
        });
    }
    let num =
        |name: &'static str| -> Result<Option<u64>> {
            match env(name) {
                None => Ok(None),
                Some(v) if v.trim().is_empty() => Ok(None),
                Some(v) => v.trim().parse::<u64>().map(Some).map_err(|_| {
                    Error::invalid(name, format!("'{v}' is not a non-negative integer"))
                }),
            }
        };
    if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
        let min = num("SLURM_ARRAY_TASK_MIN")?.ok_or_else(|| {
            Error::invalid(
                "SLURM_ARRAY_TASK_MIN",
                "not set, but SLURM_ARRAY_TASK_ID is (both come from a Slurm job array)",
            )
        })?;
        let step = num("SLURM_ARRAY_TASK_STEP")?.unwrap_or(1).max(1);
        let count = match (num("SLURM_ARRAY_TASK_COUNT")?, num("SLURM_ARRAY_TASK_MAX")?) {
            (Some(c), _) => c,
            (None, Some(max)) if max >= min => (max - min) / step + 1,
            _ => {
                return Err(Error::invalid(
                    "SLURM_ARRAY_TASK_MAX",
                    "neither SLURM_ARRAY_TASK_MAX (>= _MIN) nor SLURM_ARRAY_TASK_COUNT is set",
                ))
            }
        };
        if id < min || (id - min) % step != 0 {
            return Err(Error::invalid(
                "SLURM_ARRAY_TASK_ID",
                format!(
                    "{id} is not a task of the array {min}..(step {step}): sweeps need an \
                     evenly spaced array such as --array=1-{count}"
                ),
            ));
        }
        let index = (id - min) / step + 1;
        let shard = Shard::new(index, count, "SLURM_ARRAY_TASK_ID")?;
        if let Some(n) = shards {
            if n != count {
                return Err(Error::invalid(
                    "shards",
                    format!("--shards {n}, but the Slurm job array has {count} tasks"),
                ));
            }
        }
        return Ok(ShardChoice {
            shard,
            source: format!(
                "from the Slurm job array: SLURM_ARRAY_TASK_ID={id} of {count} tasks starting at {min}"
            ),
        });
    }
    if let Some(idx) = num("JOB_COMPLETION_INDEX")? {
        let n = shards.ok_or_else(|| {
            Error::invalid(
                "shards",
                format!(
                    "JOB_COMPLETION_INDEX={idx} is set (a Kubernetes Indexed Job) but --shards N \
                     is not: give --shards with the Job's completions"
                ),
            )
        })?;
        let shard = Shard::new(idx + 1, n, "JOB_COMPLETION_INDEX")?;
        return Ok(ShardChoice {
            shard,
            source: format!(
                "from the Kubernetes Indexed Job: JOB_COMPLETION_INDEX={idx} (0-based) with --shards {n}"
            ),
        });
    }
    if let Some(n) = shards {
        return Err(Error::invalid(
            "shards",
            format!(
                "--shards {n} needs JOB_COMPLETION_INDEX (a Kubernetes Indexed Job); elsewhere \
                 use --shard I/{n}"
            ),
        ));
    }
    Ok(ShardChoice {
        shard: Shard::ALL,
        source: "every cell: no --shard, no Slurm array or Kubernetes index in the environment"
            .to_string(),
    })
}

/// Parses a list of numbers: comma-separated items, each a number or
/// `FROM:TO:STEP` (FROM, FROM+STEP, ... up to TO, TO included when it is on
/// the grid; each value rounded to 12 significant digits, so that
/// `0.1:0.3:0.1` gives 0.3 and not 0.30000000000000004). No duplicates.
pub fn parse_list(what: &'static str, list: &str) -> Result<Vec<f64>> {
    if list.trim().is_empty() {
        return Err(Error::invalid(what, "the list is empty"));
    }
    let number = |t: &str| -> Result<f64> {
        match t.trim().parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(v) => Err(Error::invalid(what, format!("{v} (must be finite)"))),
            Err(_) => Err(Error::invalid(
                what,
                format!(
                    "'{}' is not a number (expected a list like 0.1,0.2 or FROM:TO:STEP)",
                    t.trim()
                ),
            )),
        }
    };
    let mut out: Vec<f64> = Vec::new();
    for item in list.split(',') {
        if item.trim().is_empty() {
            return Err(Error::invalid(what, format!("'{list}' has an empty item")));
        }
        let parts: Vec<&str> = item.split(':').collect();
        match parts.len() {
            1 => out.push(number(parts[0])?),
            3 => {
                let (from, to, step) = (number(parts[0])?, number(parts[1])?, number(parts[2])?);
                if step <= 0.0 {
                    return Err(Error::invalid(
                        what,
                        format!("'{}': the step must be > 0", item.trim()),
                    ));
                }
                if to < from {
                    return Err(Error::invalid(
                        what,
                        format!("'{}': TO must not be below FROM", item.trim()),
                    ));
                }
                // A relative slack so that TO counts when rounding puts it a
                // hair beyond the last step.
                let n = ((to - from) / step * (1.0 + 1e-12) + 1e-9).floor();
                if n + 1.0 > MAX_LIST as f64 {
                    return Err(Error::invalid(
                        what,
                        format!("'{}' has more than {MAX_LIST} values", item.trim()),
                    ));
                }
                for i in 0..=(n as usize) {
                    let v = from + step * i as f64;
                    out.push(format!("{v:.11e}").parse().unwrap_or(v));
                }
            }
            _ => {
                return Err(Error::invalid(
                    what,
                    format!("'{}' (expected a number or FROM:TO:STEP)", item.trim()),
                ))
            }
        }
        if out.len() > MAX_LIST {
            return Err(Error::invalid(what, format!("more than {MAX_LIST} values")));
        }
    }
    for (i, v) in out.iter().enumerate() {
        if out[..i].contains(v) {
            return Err(Error::invalid(
                what,
                format!("{v} is listed twice (each value makes its own cells)"),
            ));
        }
    }
    Ok(out)
}

/// Parses a list of horizons (integers, or `FROM:TO:STEP` of integers).
pub fn parse_horizons(list: &str) -> Result<Vec<usize>> {
    let values = parse_list("horizon", list)?;
    values
        .into_iter()
        .map(|v| {
            if v.fract() == 0.0 && (0.0..=1e6).contains(&v) {
                Ok(v as usize)
            } else {
                Err(Error::invalid(
                    "horizon",
                    format!("{v} (must be a whole number)"),
                ))
            }
        })
        .collect()
}

/// `DIR/sweep.json`.
pub fn manifest_path(dir: &Path) -> PathBuf {
    dir.join("sweep.json")
}

/// `DIR/cells`.
pub fn cells_dir(dir: &Path) -> PathBuf {
    dir.join("cells")
}

/// Reads a manifest.
pub fn read_manifest(path: &Path) -> Result<Manifest> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let m: Manifest = serde_json::from_str(&text).map_err(|e| {
        Error::invalid(
            "sweep directory",
            format!("{} is not a sweep manifest: {e}", path.display()),
        )
    })?;
    if m.format != FORMAT {
        return Err(Error::invalid(
            "sweep directory",
            format!(
                "{} has format {}, this mpclab writes {FORMAT}",
                path.display(),
                m.format
            ),
        ));
    }
    Ok(m)
}

/// Why two manifests differ, naming cells: those only in one of them, and for
/// a cell at the same place in the grid the first line of its configuration
/// that changed (a plant file edited, other runs, steps, seed, x0).
pub fn explain_difference(old: &Manifest, new: &Manifest, old_name: &str) -> String {
    let mut lines = Vec::new();
    let key = |c: &ManifestCell| {
        (
            c.plant.clone(),
            c.sigma.to_bits(),
            c.noise
                .as_ref()
                .map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>()),
            c.a.map(f64::to_bits),
            c.c.map(f64::to_bits),
            c.horizon,
        )
    };
    for n in &new.cells {
        if old.cells.iter().any(|o| o.id == n.id) {
            continue;
        }
        match old.cells.iter().find(|o| key(o) == key(n)) {
            Some(o) => lines.push(format!(
                "cell {} ({}) has changed ({}; its id was {})",
                n.id,
                n.describe(),
                first_difference(&o.canonical, &n.canonical),
                o.id
            )),
            None => lines.push(format!(
                "cell {} ({}) is not in {old_name}",
                n.id,
                n.describe()
            )),
        }
    }
    for o in &old.cells {
        if !new.cells.iter().any(|n| n.id == o.id || key(n) == key(o)) {
            lines.push(format!(
                "cell {} ({}) of {old_name} is not in this sweep",
                o.id,
                o.describe()
            ));
        }
    }
    if lines.is_empty() {
        lines.push("the same cells in another order".to_string());
    }
    let more = lines.len().saturating_sub(5);
    lines.truncate(5);
    let mut s = lines.join("; ");
    if more > 0 {
        let _ = write!(s, "; and {more} more");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_and_ranges() {
        assert_eq!(parse_list("sigma", "0.1,0.2").unwrap(), vec![0.1, 0.2]);
        assert_eq!(
            parse_list("sigma", "0.1:0.3:0.1").unwrap(),
            vec![0.1, 0.2, 0.3]
        );
        assert_eq!(
            parse_list("sigma", "1:2:0.5,5").unwrap(),
            vec![1.0, 1.5, 2.0, 5.0]
        );
        // TO not on the grid: the last step below it.
        assert_eq!(parse_list("a", "1:2:0.4").unwrap(), vec![1.0, 1.4, 1.8]);
        assert_eq!(parse_list("c", "-1,0").unwrap(), vec![-1.0, 0.0]);
        for bad in [
            "",
            "0.1,,0.2",
            "x",
            "0.1:0.3",
            "0.1:0.3:0",
            "0.3:0.1:0.1",
            "1,1",
            "nan",
        ] {
            assert!(parse_list("sigma", bad).is_err(), "{bad}");
        }
        assert_eq!(parse_horizons("3:7:2").unwrap(), vec![3, 5, 7]);
        assert!(parse_horizons("2.5").is_err());
    }

    #[test]
    fn shards_from_flags_and_environment() {
        let none = |_: &str| None;
        assert_eq!(parse_shard("2/4").unwrap(), Shard { index: 2, count: 4 });
        for bad in ["0/3", "4/3", "1/0", "3", "a/b", "1/3/4"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
        assert_eq!(choose_shard(None, None, &none).unwrap().shard, Shard::ALL);
        let slurm = |id: &'static str| {
            move |k: &str| match k {
                "SLURM_ARRAY_TASK_ID" => Some(id.to_string()),
                "SLURM_ARRAY_TASK_MIN" => Some("1".to_string()),
                "SLURM_ARRAY_TASK_MAX" => Some("3".to_string()),
                _ => None,
            }
        };
        assert_eq!(
            choose_shard(None, None, &slurm("3")).unwrap().shard,
            Shard { index: 3, count: 3 }
        );
        // --shard wins over the environment.
        let two = Shard { index: 1, count: 2 };
        assert_eq!(
            choose_shard(Some(two), None, &slurm("3")).unwrap().shard,
            two
        );
        assert!(choose_shard(None, Some(4), &slurm("1")).is_err());
        let stepped = |k: &str| match k {
            "SLURM_ARRAY_TASK_ID" => Some("4".to_string()),
            "SLURM_ARRAY_TASK_MIN" => Some("0".to_string()),
            "SLURM_ARRAY_TASK_COUNT" => Some("3".to_string()),
            "SLURM_ARRAY_TASK_STEP" => Some("2".to_string()),
            _ => None,
        };
        assert_eq!(
            choose_shard(None, None, &stepped).unwrap().shard,
            Shard { index: 3, count: 3 }
        );
        let k8s = |k: &str| (k == "JOB_COMPLETION_INDEX").then(|| "0".to_string());
        assert_eq!(
            choose_shard(None, Some(3), &k8s).unwrap().shard,
            Shard { index: 1, count: 3 }
        );
        assert!(choose_shard(None, None, &k8s).is_err());
        let k8s_out = |k: &str| (k == "JOB_COMPLETION_INDEX").then(|| "3".to_string());
        assert!(choose_shard(None, Some(3), &k8s_out).is_err());
        assert!(choose_shard(None, Some(3), &none).is_err());
    }

    #[test]
    fn every_cell_is_in_exactly_one_shard() {
        let ids: Vec<String> = (0..200).map(|i| cell_id(&format!("cell {i}"))).collect();
        for n in 1..6 {
            let mut sizes = vec![0; n as usize];
            for id in &ids {
                let owners: Vec<u64> = (1..=n)
                    .filter(|&i| Shard { index: i, count: n }.contains(id))
                    .collect();
                assert_eq!(owners.len(), 1);
                sizes[owners[0] as usize - 1] += 1;
            }
            // SHA-256 spreads 200 ids evenly enough that no shard is empty.
            assert!(sizes.iter().all(|&s| s > 0), "{sizes:?}");
        }
    }

    #[test]
    fn the_cell_id_is_stable() {
        // The id of a fixed cell, pinned: a change of the canonical encoding
        // must come with a new FORMAT (old cells would otherwise be reused).
        let problem = Problem::thesis(Plant::sine(), 0.2).unwrap();
        let config = McConfig::new(
            problem,
            vec![State::scalar(-1.0), State::scalar(0.5)],
            McOptions {
                runs: 8,
                steps: 5,
                seed: 1,
                controllers: vec![ControllerKind::Init, ControllerKind::Opt],
                threads: Some(1),
                dp202_runs: None,
                modern_runs: None,
                controller_options: Default::default(),
            },
        )
        .unwrap();
        let cell = Cell::new(config.clone());
        assert!(is_cell_id(&cell.id));
        assert!(cell.canonical.contains("sigma 3fc999999999999a (0.2)"));
        // Threads are not part of a cell.
        let more_threads = McConfig {
            threads: 2,
            ..config.clone()
        };
        assert_eq!(Cell::new(more_threads).id, cell.id);
        let other_seed = McConfig { seed: 2, ..config };
        let other = Cell::new(other_seed);
        assert_ne!(other.id, cell.id);
        assert_eq!(
            first_difference(&cell.canonical, &other.canonical),
            "seed: 1 -> 2"
        );
        assert_eq!(cell.id, PINNED_ID);
    }

    /// See `the_cell_id_is_stable`.
    const PINNED_ID: &str = "7c6bffc62a616a28";
}
