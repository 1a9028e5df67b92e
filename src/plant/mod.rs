//! Plants `x_{k+1} = f(x_k, u_k) + w_k` with n states and m controls: the
//! thesis' two, the examples that ship with mpclab, and the user's own, from
//! an expression or a TOML file.
//!
//! Two forms. The thesis' scalar form `f(x, u) = f0(x) + u` (n = m = 1),
//! which its grid controllers and the scalar kernels of the others are
//! written for; and any `f(x, u)` in up to 8 states and 4 controls, a
//! discrete map or an ODE integrated by RK4 ([`model`]).
//!
//! A [`Plant`] is cheap to clone (shared, immutable) and carries, besides
//! `f`, what the front ends need to run it: the names of its states and
//! controls, the noise levels it offers (the first is the default), its
//! initial states, its cost and optional defaults for the horizon and the
//! episode length, and (scalar form) state ranges for the `static`
//! controller's table. Its identity is its name and the canonical form of its
//! expressions: two plants with the same name and expressions get the same
//! common random numbers in every command.
//!
//! Derivatives are exact: the thesis' two plants use hand-derived formulas
//! (property-tested against finite differences and against their own
//! expressions), every other plant compiled expressions with second-order
//! forward-mode automatic differentiation ([`expr`], [`model`]; through the
//! integrator for an ODE).

pub mod expr;
mod file;
pub mod model;

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use crate::error::{Error, Result};
use crate::problem::{Bounds, Constraints, Cost, Noise};
use crate::vector::State;
pub use expr::{DomainIssue, Expr, ExprError};
pub use model::{Dynamics, Model};

/// `q = 3 pi / 4` of the sine plant (4.1).
const Q_SINE: f64 = 3.0 * std::f64::consts::FRAC_PI_4;

/// How `f0` is evaluated.
#[derive(Clone, Debug)]
enum Drift {
    /// The thesis' (4.1), hand-derived.
    Sine,
    /// The thesis' (4.2), hand-derived.
    ShiftedSine,
    /// Any other plant.
    Expr(Expr),
}

/// Defaults a plant may give for the cost, the horizon and the episode length.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlantDefaults {
    /// The thesis' control weight (scalar form).
    pub a: Option<f64>,
    /// The thesis' target (scalar form).
    pub c: Option<f64>,
    pub horizon: Option<usize>,
    /// Closed-loop steps of an episode.
    pub steps: Option<usize>,
}

/// How `f` is evaluated.
#[derive(Clone, Debug)]
enum Map {
    /// `f0(x) + u`.
    Affine(Drift),
    /// Any `f(x, u)`.
    General(Model),
}

/// Where a plant came from.
#[derive(Clone, Debug, PartialEq)]
pub enum Origin {
    /// Compiled into mpclab (`assets/plants/`).
    Builtin,
    /// A plant file.
    File(PathBuf),
    /// `--f0 'EXPR'` on the command line or the dashboard's editor.
    Inline,
}

#[derive(Debug)]
struct Spec {
    name: String,
    description: String,
    states: Vec<String>,
    controls: Vec<String>,
    /// The expressions as written: `f0` (scalar form), or one per state.
    sources: Vec<String>,
    /// `sources` joined with `; `.
    source_line: String,
    canonical: String,
    map: Map,
    /// `f` as a [`Model`] for every plant (the scalar form's `f0(x) + u`
    /// compiled in the variables x and u), for computations on other number
    /// types ([`Plant::eval`]).
    generic: Model,
    parameters: Vec<(String, f64)>,
    levels: Vec<Noise>,
    /// The standard deviation of each level (scalar form; empty otherwise).
    sigmas: Vec<f64>,
    x0: Vec<State>,
    defaults: PlantDefaults,
    cost: Cost,
    /// `(sigma, lo, hi)` sorted by sigma; empty: the static range rule.
    static_ranges: Vec<(f64, f64, f64)>,
    bounds: Option<Bounds>,
    constraints: Constraints,
    origin: Origin,
    noise_id: u64,
    identity: u64,
}

/// The scalar kernels' call on a plant of another form: a bug, kept out of
/// line so that the drift's hot path stays small.
#[cold]
#[inline(never)]
fn not_scalar(name: &str) -> ! {
    panic!("plant '{name}' is not of the form x+ = f0(x) + u")
}

/// A plant `x+ = f(x, u)`: the scalar form `f0(x) + u`, or any map in n states
/// and m controls.
#[derive(Clone, Debug)]
pub struct Plant(Arc<Spec>);

/// A built-in plant: its name, its plant file, and the hand-derived drift
/// that replaces the file's expression (the thesis' two plants).
type Builtin = (&'static str, &'static str, Option<fn() -> Drift>);

/// The plants compiled into mpclab.
const BUILTINS: [Builtin; 11] = [
    (
        "sine",
        include_str!("../../assets/plants/sine.toml"),
        Some(|| Drift::Sine),
    ),
    (
        "shifted-sine",
        include_str!("../../assets/plants/shifted-sine.toml"),
        Some(|| Drift::ShiftedSine),
    ),
    (
        "bistable",
        include_str!("../../assets/plants/bistable.toml"),
        None,
    ),
    ("hump", include_str!("../../assets/plants/hump.toml"), None),
    (
        "nearly-linear",
        include_str!("../../assets/plants/nearly-linear.toml"),
        None,
    ),
    (
        "reactor",
        include_str!("../../assets/plants/reactor.toml"),
        None,
    ),
    (
        "pendulum",
        include_str!("../../assets/plants/pendulum.toml"),
        None,
    ),
    (
        "sine-pair",
        include_str!("../../assets/plants/sine-pair.toml"),
        None,
    ),
    (
        "sine-chain",
        include_str!("../../assets/plants/sine-chain.toml"),
        None,
    ),
    (
        "sine-bounded",
        include_str!("../../assets/plants/sine-bounded.toml"),
        Some(|| Drift::Sine),
    ),
    ("cstr", include_str!("../../assets/plants/cstr.toml"), None),
];

/// The noise stream ids of the thesis' plants before plants became data; kept,
/// so that their common random numbers (and every recorded result) are the
/// same as they always were. Every other plant hashes its name and expression.
const LEGACY_NOISE_IDS: [(&str, u64); 3] = [
    ("sine", 1),
    ("shifted-sine", 2),
    // The thesis' sine with an actuator limit: sine's noise, for comparison.
    ("sine-bounded", 1),
];

/// Samples of [`Plant::f0_range`].
pub const RANGE_SAMPLES: usize = 4097;

/// The inline plant's defaults when `--sigma` or `--x0` are not given.
pub const INLINE_SIGMA: f64 = 0.2;
/// The inline plant's initial states when `--x0` is not given: -1, -0.8, ..., 1.
pub fn inline_x0() -> Vec<f64> {
    (-5..=5).map(|i| i as f64 / 5.0).collect()
}

fn builtins() -> &'static [Plant] {
    static ALL: OnceLock<Vec<Plant>> = OnceLock::new();
    ALL.get_or_init(|| {
        BUILTINS
            .iter()
            .map(|(name, text, native)| {
                let def = file::parse(text, &format!("built-in plant '{name}'"))
                    .unwrap_or_else(|e| panic!("built-in plant {name}: {e}"));
                let drift = native.map(|f| f());
                let legacy = LEGACY_NOISE_IDS
                    .iter()
                    .find(|(n, _)| n == name)
                    .map(|&(_, id)| id);
                Plant::from_def(def, Origin::Builtin, drift, legacy)
            })
            .collect()
    })
}

/// The canonical text of a plant's expressions: `f0`'s for the scalar form
/// (as it always was); for another plant its states, controls, dynamics,
/// expressions and parameter values.
fn canonical_of(def: &file::PlantDef) -> String {
    match &def.map {
        file::DefMap::Affine(e) => e.canonical(),
        file::DefMap::General(m) => {
            let mut out = format!(
                "states {}; controls {}; ",
                def.states.join(","),
                def.controls.join(",")
            );
            match m.dynamics() {
                Dynamics::Map => out.push_str("map; "),
                Dynamics::Ode { dt, substeps } => out.push_str(&format!(
                    "ode rk4 dt {:016x} substeps {substeps}; ",
                    dt.to_bits()
                )),
            }
            for t in m.tapes() {
                out.push_str(t.canonical());
                out.push_str("; ");
            }
            for (k, v) in &def.parameters {
                out.push_str(&format!("{k} = {:016x}; ", v.to_bits()));
            }
            out
        }
    }
}

/// FNV-1a, 64 bit: a stable hash (the same on every machine and build), for
/// noise stream ids and cache keys.
pub(crate) fn stable_hash(parts: &[&[u8]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for part in parts {
        for &b in part.iter() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        // A separator, so ("ab", "c") and ("a", "bc") differ.
        h ^= 0xff;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

impl Plant {
    /// The built-in plants, in menu order: the thesis' two, then the examples.
    pub fn builtins() -> &'static [Plant] {
        builtins()
    }

    /// The thesis' sine plant (4.1).
    pub fn sine() -> Plant {
        builtins()[0].clone()
    }

    /// The thesis' shifted-sine plant (4.2).
    pub fn shifted_sine() -> Plant {
        builtins()[1].clone()
    }

    /// The thesis' two plants.
    pub fn thesis() -> [Plant; 2] {
        [Plant::sine(), Plant::shifted_sine()]
    }

    /// A built-in plant by name.
    pub fn from_name(name: &str) -> Result<Plant> {
        builtins()
            .iter()
            .find(|p| p.name() == name)
            .cloned()
            .ok_or_else(|| Error::Unknown {
                kind: "plant",
                name: name.to_string(),
                expected: format!(
                    "{}, or a path to a .toml plant file",
                    builtins()
                        .iter()
                        .map(|p| p.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })
    }

    /// `--plant NAME|FILE`: a built-in name, else a plant file. A word that
    /// is neither (no such file, no path separator, no `.toml`) is an unknown
    /// name, and the error lists the known ones.
    pub fn resolve(arg: &str) -> Result<Plant> {
        if let Ok(p) = Plant::from_name(arg) {
            return Ok(p);
        }
        let path = Path::new(arg);
        let looks_like_a_path = arg.contains(std::path::MAIN_SEPARATOR)
            || arg.contains('/')
            || arg.ends_with(".toml")
            || path.exists();
        if looks_like_a_path {
            Plant::from_file(path)
        } else {
            Plant::from_name(arg)
        }
    }

    /// A plant file (format: README, "Your own plant").
    pub fn from_file(path: &Path) -> Result<Plant> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            Error::Plant(format!(
                "cannot read plant file {}: {}",
                path.display(),
                match e.kind() {
                    std::io::ErrorKind::NotFound => "no such file".to_string(),
                    _ => e.to_string(),
                }
            ))
        })?;
        let def = file::parse(&text, &format!("plant file {}", path.display()))?;
        Ok(Plant::from_user_def(def, Origin::File(path.to_path_buf())))
    }

    /// A plant from the text of a plant file (format: README, "Your own
    /// plant"); `label` names it in errors (e.g. "plant text").
    pub fn from_toml(text: &str, label: &str) -> Result<Plant> {
        let def = file::parse(text, label)?;
        Ok(Plant::from_user_def(def, Origin::Inline))
    }

    /// The inline plant `custom` of `--f0 'EXPR'`: noise levels and initial
    /// states as given, or [`INLINE_SIGMA`] and [`inline_x0`].
    pub fn inline(f0: &str, sigma: Option<f64>, x0: Option<Vec<f64>>) -> Result<Plant> {
        let expr = Expr::parse(f0).map_err(|e| Error::Plant(format!("--f0: {}", e.render(f0))))?;
        let sigma = sigma.unwrap_or(INLINE_SIGMA);
        let def = file::PlantDef {
            name: "custom".to_string(),
            description: String::new(),
            states: vec!["x".into()],
            controls: vec!["u".into()],
            map: file::DefMap::Affine(expr),
            parameters: Vec::new(),
            levels: vec![Noise::scalar(sigma)?],
            x0: x0
                .unwrap_or_else(inline_x0)
                .into_iter()
                .map(State::scalar)
                .collect(),
            defaults: PlantDefaults::default(),
            cost: Cost::default(),
            static_ranges: Vec::new(),
            bounds: None,
            constraints: Default::default(),
        };
        Ok(Plant::from_user_def(def, Origin::Inline))
    }

    /// A plant of the user's: it shares the noise stream of a built-in with
    /// the same name and expression (so a file holding the thesis' sine gets
    /// its legacy stream), else its own.
    fn from_user_def(def: file::PlantDef, origin: Origin) -> Plant {
        let canonical = canonical_of(&def);
        let same = builtins()
            .iter()
            .find(|b| b.name() == def.name && b.f0_canonical() == canonical)
            .map(Plant::noise_id);
        Plant::from_def(def, origin, None, same)
    }

    /// `noise_id`: the stream to use, else the hash of name and expression.
    fn from_def(
        def: file::PlantDef,
        origin: Origin,
        native: Option<Drift>,
        noise_id: Option<u64>,
    ) -> Plant {
        let canonical = canonical_of(&def);
        let noise_id =
            noise_id.unwrap_or_else(|| stable_hash(&[def.name.as_bytes(), canonical.as_bytes()]));
        let mut key = format!("{}\n{canonical}\n", def.name);
        let affine = matches!(def.map, file::DefMap::Affine(_));
        for level in &def.levels {
            // The scalar form keys a level by its sigma, as it always did.
            let words = if affine { level.std() } else { level.cov() };
            for s in words {
                key.push_str(&format!("{:016x} ", s.to_bits()));
            }
            if !affine {
                key.push(';');
            }
        }
        key.push('\n');
        for x in &def.x0 {
            for v in x.iter() {
                key.push_str(&format!("{:016x} ", v.to_bits()));
            }
        }
        key.push('\n');
        if !affine {
            let c = &def.cost;
            for v in c
                .q()
                .iter()
                .chain(c.r())
                .chain(c.p())
                .chain(c.x_ref())
                .chain(c.u_ref())
            {
                key.push_str(&format!("{:016x} ", v.to_bits()));
            }
            key.push('\n');
        }
        for (s, lo, hi) in &def.static_ranges {
            key.push_str(&format!(
                "{:016x} {:016x} {:016x} ",
                s.to_bits(),
                lo.to_bits(),
                hi.to_bits()
            ));
        }
        for c in def.constraints.iter() {
            key.push_str(&format!(
                "\nconstraint {} {} {:016x} {}",
                c.name(),
                c.source(),
                c.epsilon.to_bits(),
                c.penalty
                    .map_or(String::new(), |p| format!("{:016x}", p.to_bits()))
            ));
        }
        if let Some(b) = &def.bounds {
            key.push_str("\nbounds ");
            for v in b.lo().iter().chain(b.hi()) {
                key.push_str(&format!("{:016x} ", v.to_bits()));
            }
        }
        let identity = stable_hash(&[key.as_bytes()]);
        let (sources, map, generic) = match def.map {
            file::DefMap::Affine(e) => {
                let text = format!("({}) + u", e.canonical());
                let tape = expr::program::Tape::parse(&text, &["x", "u"], 2, &[])
                    .unwrap_or_else(|err| panic!("the canonical form of an f0 re-parses: {err}"));
                (
                    vec![e.source().to_string()],
                    Map::Affine(native.unwrap_or(Drift::Expr(e))),
                    Model::new(vec![tape], 1, Dynamics::Map),
                )
            }
            file::DefMap::General(m) => (
                m.tapes().iter().map(|t| t.source().to_string()).collect(),
                Map::General(m.clone()),
                m,
            ),
        };
        let sigmas = if def.states.len() == 1 {
            def.levels.iter().map(|l| l.std()[0]).collect()
        } else {
            Vec::new()
        };
        Plant(Arc::new(Spec {
            name: def.name,
            description: def.description,
            states: def.states,
            controls: def.controls,
            source_line: sources.join("; "),
            sources,
            canonical,
            map,
            generic,
            parameters: def.parameters,
            levels: def.levels,
            sigmas,
            x0: def.x0,
            defaults: def.defaults,
            cost: def.cost,
            static_ranges: def.static_ranges,
            bounds: def.bounds,
            constraints: def.constraints,
            origin,
            noise_id,
            identity,
        }))
    }

    /// The name used on the command line, in the TUI and in reports.
    pub fn name(&self) -> &str {
        &self.0.name
    }

    /// One line on what the plant shows (may be empty).
    pub fn description(&self) -> &str {
        &self.0.description
    }

    /// `f0` as written (scalar form), else the expressions of `f` or
    /// `dx/dt` as written, joined with `; `.
    pub fn f0_source(&self) -> &str {
        &self.0.source_line
    }

    /// The expressions as written: `f0` (scalar form), or one per state
    /// (of `f`, or of `dx/dt`).
    pub fn sources(&self) -> &[String] {
        &self.0.sources
    }

    /// The canonical form of the plant's expressions (its identity, with its
    /// name): `f0`'s for the scalar form.
    pub fn f0_canonical(&self) -> &str {
        &self.0.canonical
    }

    /// States n.
    pub fn states(&self) -> usize {
        self.0.states.len()
    }

    /// Controls m.
    pub fn controls(&self) -> usize {
        self.0.controls.len()
    }

    /// The states' names (`x` for the scalar form).
    pub fn state_names(&self) -> Vec<&str> {
        self.0.states.iter().map(String::as_str).collect()
    }

    /// The controls' names (`u` for the scalar form).
    pub fn control_names(&self) -> Vec<&str> {
        self.0.controls.iter().map(String::as_str).collect()
    }

    /// The named parameters of a plant file, sorted by name.
    pub fn parameters(&self) -> &[(String, f64)] {
        &self.0.parameters
    }

    /// Whether the plant has the thesis' scalar form `f(x, u) = f0(x) + u`.
    pub fn is_scalar_affine(&self) -> bool {
        matches!(self.0.map, Map::Affine(_))
    }

    /// The n-dimensional model (`None` for the scalar form).
    pub fn model(&self) -> Option<&Model> {
        match &self.0.map {
            Map::General(m) => Some(m),
            Map::Affine(_) => None,
        }
    }

    /// What `f` is, in one line: `f0(x) = ...` or `x+ = f(x, u)` /
    /// `dx/dt, RK4 over dt = ...` with the expressions.
    pub fn formula(&self) -> String {
        match &self.0.map {
            Map::Affine(_) => format!("f0 = {}", self.0.sources[0]),
            Map::General(m) => {
                let lhs = |s: &str| match m.dynamics() {
                    Dynamics::Map => format!("{s}+ = "),
                    Dynamics::Ode { .. } => format!("d{s}/dt = "),
                };
                let eqs: Vec<String> = self
                    .0
                    .states
                    .iter()
                    .zip(&self.0.sources)
                    .map(|(s, e)| format!("{}{e}", lhs(s)))
                    .collect();
                let tail = match m.dynamics() {
                    Dynamics::Map => String::new(),
                    Dynamics::Ode { dt, substeps } => {
                        format!(
                            " (RK4, dt = {dt}, {substeps} substep{})",
                            if *substeps == 1 { "" } else { "s" }
                        )
                    }
                };
                format!("{}{tail}", eqs.join(", "))
            }
        }
    }

    /// The plant's cost (the thesis' a = 2, c = 0 unless the file gives others).
    pub fn default_cost(&self) -> Cost {
        self.0.cost
    }

    /// Where the plant came from.
    pub fn origin(&self) -> &Origin {
        &self.0.origin
    }

    /// The key of the plant's common random numbers: the same for the same
    /// name and expression.
    pub fn noise_id(&self) -> u64 {
        self.0.noise_id
    }

    /// A hash of everything that defines the plant (for caches).
    pub fn identity(&self) -> u64 {
        self.0.identity
    }

    /// Defaults for a, c and N the plant gives, if any.
    pub fn defaults(&self) -> PlantDefaults {
        self.0.defaults
    }

    /// The state constraints the plant's file gives (`[constraints]`).
    pub fn constraints(&self) -> &Constraints {
        &self.0.constraints
    }

    /// The controls' bounds the plant's file gives (`[bounds]`), else none.
    pub fn bounds(&self) -> Bounds {
        self.0
            .bounds
            .unwrap_or_else(|| Bounds::none(self.controls()))
    }

    /// State ranges for the `static` table given by the plant, `(sigma, lo,
    /// hi)` sorted by sigma (empty: the range rule applies).
    pub fn static_ranges(&self) -> &[(f64, f64, f64)] {
        &self.0.static_ranges
    }

    /// The drift of the scalar form (panics for another plant: the callers
    /// are the scalar kernels, built only for plants of that form).
    #[inline]
    fn drift(&self) -> &Drift {
        match &self.0.map {
            Map::Affine(d) => d,
            Map::General(_) => not_scalar(&self.0.name),
        }
    }

    /// The drift `f0(x)` (scalar form).
    #[inline]
    pub fn f0(&self, x: f64) -> f64 {
        match self.drift() {
            Drift::Sine => (Q_SINE * x).sin(),
            Drift::ShiftedSine => {
                std::f64::consts::SQRT_2 * (x + std::f64::consts::FRAC_PI_4).sin() + 0.5 * x - 1.0
            }
            Drift::Expr(e) => expr_value(e, x),
        }
    }

    /// `(f0(x), f0'(x), f0''(x))`, exact. One `sin_cos` call for the thesis' plants.
    #[inline]
    pub fn f0_derivs(&self, x: f64) -> (f64, f64, f64) {
        match self.drift() {
            Drift::Sine => {
                let (s, c) = (Q_SINE * x).sin_cos();
                (s, Q_SINE * c, -Q_SINE * Q_SINE * s)
            }
            Drift::ShiftedSine => {
                let (s, c) = (x + std::f64::consts::FRAC_PI_4).sin_cos();
                let r = std::f64::consts::SQRT_2;
                (r * s + 0.5 * x - 1.0, r * c + 0.5, -r * s)
            }
            Drift::Expr(e) => expr_derivs(e, x),
        }
    }

    /// The plant `f(x, u) = f0(x) + u` (noise-free part of (2.1); scalar form).
    #[inline]
    pub fn f(&self, x: f64, u: f64) -> f64 {
        self.f0(x) + u
    }

    /// `x+ = f(x, u)` (noise-free) into `out`, for any plant.
    #[inline]
    pub fn step(&self, x: &[f64], u: &[f64], out: &mut [f64]) {
        match &self.0.map {
            Map::Affine(_) => out[0] = self.f(x[0], u[0]),
            Map::General(m) => m.f(x, u, out),
        }
    }

    /// `x+ = f(x, u)` on any number type (for the derivatives of a map built
    /// on the plant, e.g. the moments' unscented transform). For the scalar
    /// form this is `f0`'s expression in the language of several variables,
    /// equal to [`Plant::step`] up to rounding.
    pub fn eval<T: crate::math::ad::Num>(&self, x: &[T], u: &[T], out: &mut [T]) {
        self.0.generic.eval(x, u, out);
    }

    /// `f(x, u)` and its Jacobian in `v = (x, u)`: `jac[i * d + j] = d f_i /
    /// d v_j`, `d = n + m`.
    pub fn jacobian(&self, x: &[f64], u: &[f64], f: &mut [f64], jac: &mut [f64]) {
        match &self.0.map {
            Map::Affine(_) => {
                let (f0, d1, _) = self.f0_derivs(x[0]);
                f[0] = f0 + u[0];
                jac[0] = d1;
                jac[1] = 1.0;
            }
            Map::General(m) => m.jacobian(x, u, f, jac),
        }
    }

    /// `f(x, u)`, its Jacobian (as [`Plant::jacobian`]) and its second
    /// derivatives `hess[(i * d + j) * d + l] = d2 f_i / d v_j d v_l`.
    pub fn derivs(&self, x: &[f64], u: &[f64], f: &mut [f64], jac: &mut [f64], hess: &mut [f64]) {
        match &self.0.map {
            Map::Affine(_) => {
                let (f0, d1, d2) = self.f0_derivs(x[0]);
                f[0] = f0 + u[0];
                jac[0] = d1;
                jac[1] = 1.0;
                hess[..4].copy_from_slice(&[d2, 0.0, 0.0, 0.0]);
            }
            Map::General(m) => m.derivs(x, u, f, jac, hess),
        }
    }

    /// `f(x, u)` and its derivatives in the controls only: `fu[i * m + j]`,
    /// `fuu[(i * m + j) * m + l]` (the same numbers as [`Plant::derivs`]'
    /// control entries).
    pub fn control_derivs(
        &self,
        x: &[f64],
        u: &[f64],
        f: &mut [f64],
        fu: &mut [f64],
        fuu: &mut [f64],
    ) {
        match &self.0.map {
            Map::Affine(_) => {
                let (f0, _, _) = self.f0_derivs(x[0]);
                f[0] = f0 + u[0];
                fu[0] = 1.0;
                fuu[0] = 0.0;
            }
            Map::General(m) => m.control_derivs(x, u, f, fu, fuu),
        }
    }

    /// The plant's initial states (the thesis' `X_1`, `X_2` for its plants).
    pub fn x0_grid(&self) -> Vec<State> {
        self.0.x0.clone()
    }

    /// The initial states of a plant of one state, as numbers.
    pub fn x0_values(&self) -> Vec<f64> {
        self.0.x0.iter().map(|x| x.first()).collect()
    }

    /// The noise levels the plant offers, as given (the first is the default).
    pub fn noise_levels(&self) -> &[Noise] {
        &self.0.levels
    }

    /// The noise standard deviations the plant offers, as given (scalar
    /// form; empty for a plant in several dimensions).
    pub fn sigmas(&self) -> &[f64] {
        &self.0.sigmas
    }

    /// The noise levels, sorted by their standard deviations (the sweep of
    /// `reproduce` and of the dashboard's key).
    pub fn noise_sweep(&self) -> Vec<Noise> {
        let mut s = self.0.levels.clone();
        s.sort_by(|a, b| {
            a.std()
                .iter()
                .zip(b.std())
                .map(|(x, y)| x.total_cmp(y))
                .find(|o| o.is_ne())
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        s.dedup();
        s
    }

    /// The noise levels in increasing order (the thesis' `S_1`, `S_2`).
    pub fn sigma_sweep(&self) -> Vec<f64> {
        let mut s = self.0.sigmas.clone();
        s.sort_by(f64::total_cmp);
        s.dedup();
        s
    }

    /// The default noise standard deviation: the first level the plant
    /// lists (scalar form).
    pub fn default_sigma(&self) -> f64 {
        self.0.levels[0].std()[0]
    }

    /// The default noise level: the first the plant lists.
    pub fn default_noise(&self) -> Noise {
        self.0.levels[0]
    }

    /// The range of `f0` over `[lo, hi]`, sampled at [`RANGE_SAMPLES`] evenly
    /// spaced points and widened on both sides by the largest sampled `|f0'|`
    /// times half the spacing, so that a maximum between two samples is
    /// covered as long as the slope changes little within a spacing (for the
    /// thesis' plants at the widths used here the widening exceeds the
    /// sampling error by orders of magnitude). Samples where `f0` or `f0'` is
    /// not finite (outside its domain) are left out; where it is not finite
    /// matters to [`Plant::check_on`], not here.
    pub fn f0_range(&self, lo: f64, hi: f64) -> (f64, f64) {
        let n = RANGE_SAMPLES;
        let h = (hi - lo) / (n - 1) as f64;
        let (mut min, mut max, mut slope) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
        for i in 0..n {
            let (f, d1, _) = self.f0_derivs(lo + h * i as f64);
            if !(f.is_finite() && d1.is_finite()) {
                continue;
            }
            min = min.min(f);
            max = max.max(f);
            slope = slope.max(d1.abs());
        }
        if min > max {
            // Not finite anywhere: an empty range at the middle.
            let mid = 0.5 * (lo + hi);
            return (mid, mid);
        }
        let pad = 0.5 * slope * h;
        (min - pad, max + pad)
    }

    /// Checks that `f0` is finite and twice differentiable on `[lo, hi]`
    /// (a sampling check; see [`Expr::check_on`]). The thesis' plants are
    /// smooth everywhere.
    pub fn check_on(&self, lo: f64, hi: f64) -> Result<()> {
        let Map::Affine(drift) = &self.0.map else {
            return Ok(());
        };
        match drift {
            Drift::Expr(e) => e.check_on(lo, hi).map_err(|issue| {
                Error::Plant(format!(
                    "plant '{}': f0 = {} {issue} (the controllers need f0 finite and \
                     twice differentiable where the states go, here [{lo}, {hi}])",
                    self.name(),
                    self.f0_source()
                ))
            }),
            _ => Ok(()),
        }
    }
}

impl PartialEq for Plant {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0) || self.0.identity == other.0.identity
    }
}

impl Eq for Plant {}

impl std::hash::Hash for Plant {
    fn hash<H: std::hash::Hasher>(&self, state: &mut H) {
        self.0.identity.hash(state);
    }
}

impl std::fmt::Display for Plant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Plant {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Plant::resolve(s)
    }
}

impl serde::Serialize for Plant {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

/// The expression branch of [`Plant::f0`] out of line, so that the built-in
/// plants' few instructions inline into the controllers' loops (the
/// interpreter's loop would keep `f0` from inlining anywhere).
#[inline(never)]
fn expr_value(e: &Expr, x: f64) -> f64 {
    e.eval(x)
}

/// The expression branch of [`Plant::f0_derivs`] out of line, likewise.
#[inline(never)]
fn expr_derivs(e: &Expr, x: f64) -> (f64, f64, f64) {
    e.eval_derivs(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn derivatives_match_finite_differences(x in -25.0f64..25.0) {
            for plant in Plant::builtins().iter().filter(|p| p.is_scalar_affine()) {
                let (f, d1, d2) = plant.f0_derivs(x);
                prop_assert!((f - plant.f0(x)).abs() < 1e-14 * (1.0 + f.abs()));
                let h = 1e-5;
                let fd1 = (plant.f0(x + h) - plant.f0(x - h)) / (2.0 * h);
                let fd2 = (plant.f0(x + h) - 2.0 * plant.f0(x) + plant.f0(x - h)) / (h * h);
                let scale = 1.0 + f.abs();
                prop_assert!((d1 - fd1).abs() < 1e-7 * scale, "{plant} f' at {x}: {d1} vs {fd1}");
                prop_assert!((d2 - fd2).abs() < 1e-3 * scale, "{plant} f'' at {x}: {d2} vs {fd2}");
            }
        }

        #[test]
        fn the_native_thesis_plants_equal_their_expressions(x in -25.0f64..25.0) {
            for (name, text, _) in BUILTINS.iter().take(2) {
                let def = file::parse(text, name).unwrap();
                let native = Plant::from_name(name).unwrap().f0_derivs(x);
                let file::DefMap::Affine(f0) = &def.map else {
                    panic!("{name} is of the scalar form");
                };
                let e = f0.eval_derivs(x);
                prop_assert!((native.0 - e.0).abs() <= 4e-16 * (1.0 + e.0.abs()), "{name} f0 at {x}");
                prop_assert!((native.1 - e.1).abs() <= 4e-16 * (1.0 + e.1.abs()), "{name} f' at {x}");
                prop_assert!((native.2 - e.2).abs() <= 4e-16 * (1.0 + e.2.abs()), "{name} f'' at {x}");
            }
        }
    }

    #[test]
    fn names_round_trip_and_unknown_lists_the_known() {
        for p in Plant::builtins() {
            assert_eq!(&Plant::from_name(p.name()).unwrap(), p);
        }
        let err = Plant::resolve("cosine").unwrap_err().to_string();
        for known in [
            "sine",
            "shifted-sine",
            "bistable",
            "hump",
            "nearly-linear",
            ".toml",
        ] {
            assert!(err.contains(known), "{err}");
        }
        assert!(err.contains("cosine"), "{err}");
    }

    #[test]
    fn grids_are_the_thesis_grids() {
        let scalars = |p: Plant| p.x0_grid().iter().map(|x| x.first()).collect::<Vec<_>>();
        let g = scalars(Plant::sine());
        assert_eq!(g.len(), 11);
        assert_eq!(g, (-5..=5).map(|i| i as f64 / 5.0).collect::<Vec<_>>());
        let g = scalars(Plant::shifted_sine());
        assert_eq!(g, (-5..=5).map(|i| i as f64 * 2.0).collect::<Vec<_>>());
        assert_eq!(Plant::sine().sigma_sweep(), vec![0.1, 0.2, 0.3]);
        assert_eq!(Plant::shifted_sine().sigma_sweep(), vec![1.0, 3.0, 5.0]);
        assert_eq!(Plant::sine().default_sigma(), 0.2);
        assert_eq!(Plant::shifted_sine().default_sigma(), 3.0);
    }

    #[test]
    fn from_to_step_grids_are_the_decimals() {
        let g: Vec<f64> = Plant::from_name("bistable")
            .unwrap()
            .x0_grid()
            .iter()
            .map(|x| x.first())
            .collect();
        assert_eq!(g.len(), 11);
        assert_eq!(g[0], -3.0);
        assert_eq!(g[1], -2.4);
        assert_eq!(g[4], -0.6);
        assert_eq!(g[5], 0.0);
        assert_eq!(g[10], 3.0);
    }

    #[test]
    fn thesis_plants_keep_their_noise_streams_and_others_hash() {
        assert_eq!(Plant::sine().noise_id(), 1);
        assert_eq!(Plant::shifted_sine().noise_id(), 2);
        let same = Plant::inline("sin(3*pi/4*x)", None, None).unwrap();
        assert_ne!(same.noise_id(), 1, "another name is another plant");
        let a = Plant::inline("x/2", None, None).unwrap();
        let b = Plant::inline("x / 2", Some(0.5), None).unwrap();
        assert_eq!(a.noise_id(), b.noise_id(), "same name and expression");
        assert_ne!(a.identity(), b.identity(), "but other noise levels");
        let c = Plant::inline("x/3", None, None).unwrap();
        assert_ne!(a.noise_id(), c.noise_id());
    }

    #[test]
    fn shifted_sine_has_its_equilibrium_at_zero() {
        // c = 0 is an (unstable) equilibrium of both plants for u = 0 (Section 4.2).
        assert!(Plant::shifted_sine().f0(0.0).abs() < 1e-15);
        assert_eq!(Plant::sine().f0(0.0), 0.0);
    }
}
