//! Plant files (TOML): parsed by hand from a `toml::Table` rather than by
//! serde derive, so that every mistake names its key and says what was
//! expected.
//!
//! Two forms. The thesis' scalar form `x+ = f0(x) + u`:
//!
//! ```toml
//! name = "bistable"                     # required
//! description = "one line"              # optional
//! f0 = "2*tanh(2*x)"                    # required, an expression in x
//! sigma = [0.3, 0.6]                    # required, > 0; the first is the default
//! x0 = { from = -3, to = 3, step = 0.6 } # required: a list, or from/to/step
//! a = 2                                 # optional defaults for the cost and horizon
//! c = 0
//! horizon = 5
//! steps = 10                            # optional: closed-loop steps of an episode
//! [static]                              # optional: the static table's state ranges
//! ranges = [[0.3, -3.5, 3.5]]           # [sigma, lo, hi], interpolated in sigma
//! ```
//!
//! And n states, m controls, any `f(x, u)`: `states`, `controls`, and either
//! `f` (the map `x+ = f(x, u)`) or `dxdt` with `dt` (an ODE, one step of
//! which is `substeps` RK4 steps over `dt`); `[parameters]` are named
//! constants; the cost is `Q`, `R`, `P` (diagonal lists or full matrices),
//! `x_ref`, `u_ref`; `sigma` lists noise levels, each one number (every
//! state's standard deviation), a list of n (one per state) or `{ cov =
//! [[..], ..] }`; `x0` lists states or is a grid `{ name = [..], ... }`.
//! The README's "Your own plant" shows both.

use toml::{Table, Value};

use super::expr::program::Tape;
use super::expr::{suggest, Expr};
use super::model::{Dynamics, Model};
use super::PlantDefaults;
use crate::error::{Error, Result};
use crate::problem::{
    Bounds, Constraint, Constraints, Cost, CostSpec, Noise, DEFAULT_EPSILON, MAX_HORIZON,
    MAX_HORIZON_ND,
};
use crate::vector::{State, MAX_CONTROLS, MAX_STATES};

/// The most initial states a plant may list (each is a Monte-Carlo case).
const MAX_X0: usize = 1000;
/// The most RK4 substeps per step.
const MAX_SUBSTEPS: usize = 10_000;

/// Keys of the scalar form.
const SCALAR_KEYS: [&str; 12] = [
    "name",
    "description",
    "f0",
    "sigma",
    "x0",
    "a",
    "c",
    "horizon",
    "steps",
    "static",
    "bounds",
    "constraints",
];

/// Keys of the n-dimensional form.
const VECTOR_KEYS: [&str; 21] = [
    "name",
    "description",
    "states",
    "controls",
    "f",
    "dxdt",
    "dt",
    "integrator",
    "substeps",
    "parameters",
    "sigma",
    "x0",
    "Q",
    "R",
    "P",
    "x_ref",
    "u_ref",
    "horizon",
    "steps",
    "bounds",
    "constraints",
];

/// The dynamics a plant file defines.
#[derive(Debug)]
pub(super) enum DefMap {
    /// `x+ = f0(x) + u`.
    Affine(Expr),
    /// n states, m controls.
    General(Model),
}

/// A parsed plant file.
#[derive(Debug)]
pub(super) struct PlantDef {
    pub name: String,
    pub description: String,
    pub states: Vec<String>,
    pub controls: Vec<String>,
    pub map: DefMap,
    pub parameters: Vec<(String, f64)>,
    pub levels: Vec<Noise>,
    pub x0: Vec<State>,
    pub defaults: PlantDefaults,
    pub cost: Cost,
    pub static_ranges: Vec<(f64, f64, f64)>,
    /// The controls' bounds of `[bounds]`, if any.
    pub bounds: Option<Bounds>,
    /// The state constraints of `[constraints]`.
    pub constraints: Constraints,
}

/// Parses the text of a plant file; `what` names it in errors ("plant file
/// plants/x.toml").
pub(super) fn parse(text: &str, what: &str) -> Result<PlantDef> {
    let err = |msg: String| Error::Plant(format!("{what}: {msg}"));
    let table: Table = text
        .parse()
        .map_err(|e: toml::de::Error| err(format!("not valid TOML: {}", e.to_string().trim())))?;
    let vector = !table.contains_key("f0")
        && ["states", "controls", "f", "dxdt"]
            .iter()
            .any(|k| table.contains_key(*k));
    let keys: &[&str] = if vector { &VECTOR_KEYS } else { &SCALAR_KEYS };
    if let Some(k) = table.keys().find(|k| !keys.contains(&k.as_str())) {
        let other: &[&str] = if vector { &SCALAR_KEYS } else { &VECTOR_KEYS };
        let msg = if other.contains(&k.as_str()) && table.contains_key("f0") {
            format!(
                "key `{k}` belongs to a plant in several dimensions (`states`, `controls`, \
                 `f` or `dxdt`), not to one of the form x+ = f0(x) + u; a plant file of that form has: {}",
                keys.join(", ")
            )
        } else if other.contains(&k.as_str()) {
            format!(
                "key `{k}` belongs to the scalar form x+ = f0(x) + u; a plant in several \
                 dimensions has: {}",
                keys.join(", ")
            )
        } else {
            let hint = suggest(k, keys)
                .map(|known| format!(" (did you mean `{known}`?)"))
                .unwrap_or_default();
            format!(
                "unknown key `{k}`{hint}; a plant file has: {}",
                keys.join(", ")
            )
        };
        return Err(err(msg));
    }
    let name = string(&table, "name", true)
        .map_err(err)?
        .unwrap_or_default();
    if name.is_empty()
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.')
    {
        return Err(err(format!(
            "key `name` = {name:?}: use letters, digits, '-', '_' or '.' (it names files and reports)"
        )));
    }
    let description = string(&table, "description", false)
        .map_err(err)?
        .unwrap_or_default();
    let max_horizon = if vector { MAX_HORIZON_ND } else { MAX_HORIZON };
    let horizon = whole(&table, "horizon", 1, max_horizon).map_err(err)?;
    let steps = whole(&table, "steps", 1, 10_000).map_err(err)?;
    if vector {
        return parse_vector(&table, name, description, horizon, steps).map_err(err);
    }
    let f0_text = string(&table, "f0", true)
        .map_err(|e| {
            if table.contains_key("f0") {
                e
            } else {
                "missing key `f0` (or, for a plant in several dimensions, `states`, `controls` \
                 and `f` or `dxdt`)"
                    .to_string()
            }
        })
        .map_err(err)?
        .unwrap_or_default();
    let f0 = Expr::parse(&f0_text).map_err(|e| err(format!("key `f0`: {}", e.render(&f0_text))))?;
    let sigmas = numbers(&table, "sigma").map_err(err)?;
    if sigmas.is_empty() {
        return Err(err("key `sigma` lists no noise level".into()));
    }
    if let Some(s) = sigmas.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
        return Err(err(format!("key `sigma`: {s} is not a number > 0")));
    }
    let levels = sigmas
        .iter()
        .map(|&s| Noise::scalar(s))
        .collect::<Result<Vec<_>>>()?;
    let x0 = x0_list(&table).map_err(err)?;
    let defaults = PlantDefaults {
        a: optional_number(&table, "a").map_err(err)?,
        c: optional_number(&table, "c").map_err(err)?,
        horizon,
        steps,
    };
    if let Some(a) = defaults.a {
        if !(a.is_finite() && a > 0.0) {
            return Err(err(format!("key `a` = {a}: expected a number > 0")));
        }
    }
    if let Some(c) = defaults.c {
        if !c.is_finite() {
            return Err(err(format!("key `c` = {c}: expected a finite number")));
        }
    }
    let static_ranges = static_ranges(&table).map_err(err)?;
    let controls = vec!["u".to_string()];
    let bounds = bounds(&table, &controls).map_err(err)?;
    let constraints = constraints(&table, &["x".to_string()], &[]).map_err(err)?;
    Ok(PlantDef {
        name,
        description,
        states: vec!["x".into()],
        controls,
        map: DefMap::Affine(f0),
        parameters: Vec::new(),
        levels,
        x0: x0.into_iter().map(State::scalar).collect(),
        cost: Cost::scalar(defaults.a.unwrap_or(2.0), defaults.c.unwrap_or(0.0)),
        defaults,
        static_ranges,
        bounds,
        constraints,
    })
}

/// The n-dimensional form, after the keys common to both.
fn parse_vector(
    t: &Table,
    name: String,
    description: String,
    horizon: Option<usize>,
    steps: Option<usize>,
) -> std::result::Result<PlantDef, String> {
    let states = names(t, "states", MAX_STATES)?;
    let controls = names(t, "controls", MAX_CONTROLS)?;
    let (n, m) = (states.len(), controls.len());
    let parameters = parameters(t)?;
    let mut all: Vec<&str> = states.iter().map(String::as_str).collect();
    all.extend(controls.iter().map(String::as_str));
    for (p, _) in &parameters {
        all.push(p);
    }
    let mut seen: Vec<&str> = Vec::new();
    for name in &all {
        if seen.contains(name) {
            return Err(format!(
                "the name `{name}` is used twice among states, controls and parameters"
            ));
        }
        if ["pi", "e"].contains(name) || super::expr::is_function_name(name) {
            return Err(format!(
                "the name `{name}` is a constant or function of the expression language; choose another"
            ));
        }
        seen.push(name);
    }
    let values: Vec<f64> = parameters.iter().map(|(_, v)| *v).collect();
    let (key, dynamics) = match (t.get("f"), t.get("dxdt")) {
        (Some(_), Some(_)) => {
            return Err("give either `f` (a discrete map) or `dxdt` (an ODE), not both".into())
        }
        (None, None) => {
            return Err(
                "missing key `f` (the map x+ = f(x, u)) or `dxdt` (an ODE, with `dt`)".into(),
            )
        }
        (Some(_), None) => {
            for k in ["dt", "integrator", "substeps"] {
                if t.contains_key(k) {
                    return Err(format!(
                        "key `{k}` belongs to an ODE (`dxdt`); `f` is already the map of one step"
                    ));
                }
            }
            ("f", Dynamics::Map)
        }
        (None, Some(_)) => {
            let dt = match t.get("dt") {
                None => return Err("key `dxdt` needs `dt`, the time of one step".into()),
                Some(v) => as_number(v)
                    .ok_or_else(|| format!("key `dt` must be a number, not {}", type_name(v)))?,
            };
            if !(dt.is_finite() && dt > 0.0) {
                return Err(format!("key `dt` = {dt}: expected a number > 0"));
            }
            match string(t, "integrator", false)? {
                None => {}
                Some(s) if s == "rk4" => {}
                Some(s) => {
                    return Err(format!(
                    "key `integrator` = {s:?}: the integrator is \"rk4\" (classical Runge-Kutta)"
                ))
                }
            }
            let substeps = whole(t, "substeps", 1, MAX_SUBSTEPS)?.unwrap_or(1);
            ("dxdt", Dynamics::Ode { dt, substeps })
        }
    };
    let texts = match t.get(key) {
        Some(Value::Array(items)) => items
            .iter()
            .enumerate()
            .map(|(i, v)| match v {
                Value::String(s) => Ok(s.clone()),
                other => Err(format!(
                    "key `{key}`: entry {} is {}, expected an expression in quotes",
                    i + 1,
                    type_name(other)
                )),
            })
            .collect::<std::result::Result<Vec<_>, _>>()?,
        Some(other) => {
            return Err(format!(
                "key `{key}` must be a list of expressions, one per state, not {}",
                type_name(other)
            ))
        }
        None => unreachable!(),
    };
    if texts.len() != n {
        return Err(format!(
            "key `{key}` has {} expressions for {n} states ({}): one per state, in their order",
            texts.len(),
            states.join(", ")
        ));
    }
    let tapes = texts
        .iter()
        .zip(&states)
        .map(|(text, s)| {
            Tape::parse(text, &all, n + m, &values)
                .map_err(|e| format!("key `{key}`, the expression of {s}: {}", e.render(text)))
        })
        .collect::<std::result::Result<Vec<_>, _>>()?;
    if !tapes.iter().any(|tp| (n..n + m).any(|j| tp.uses(j))) {
        return Err(format!(
            "key `{key}`: no expression uses a control ({}), so nothing can be controlled",
            controls.join(", ")
        ));
    }
    let model = Model::new(tapes, m, dynamics);
    let levels = noise_levels(t, n)?;
    let x0 = x0_states(t, &states)?;
    let cost_spec = CostSpec {
        q: matrix(t, "Q", n)?,
        r: matrix(t, "R", m)?,
        p: matrix(t, "P", n)?,
        x_ref: vector(t, "x_ref", n)?,
        u_ref: vector(t, "u_ref", m)?,
    };
    let cost = Cost::new(n, m, &cost_spec).map_err(|e| match e {
        Error::Invalid { why, .. } => why,
        other => other.to_string(),
    })?;
    let bounds = bounds(t, &controls)?;
    let constraints = constraints(t, &states, &parameters)?;
    Ok(PlantDef {
        name,
        description,
        states,
        controls,
        map: DefMap::General(model),
        parameters,
        levels,
        x0,
        defaults: PlantDefaults {
            a: None,
            c: None,
            horizon,
            steps,
        },
        cost,
        static_ranges: Vec::new(),
        bounds,
        constraints,
    })
}

fn type_name(v: &Value) -> &'static str {
    match v {
        Value::String(_) => "a string",
        Value::Integer(_) => "an integer",
        Value::Float(_) => "a number",
        Value::Boolean(_) => "a boolean",
        Value::Datetime(_) => "a date",
        Value::Array(_) => "a list",
        Value::Table(_) => "a table",
    }
}

fn string(t: &Table, key: &str, required: bool) -> std::result::Result<Option<String>, String> {
    match t.get(key) {
        None if required => Err(format!("missing key `{key}`")),
        None => Ok(None),
        Some(Value::String(s)) => Ok(Some(s.trim().to_string())),
        Some(v) => Err(format!(
            "key `{key}` must be a string, not {}",
            type_name(v)
        )),
    }
}

/// An optional whole number in `lo..=hi`.
fn whole(t: &Table, key: &str, lo: usize, hi: usize) -> std::result::Result<Option<usize>, String> {
    match t.get(key) {
        None => Ok(None),
        Some(Value::Integer(n)) if (lo as i64..=hi as i64).contains(n) => Ok(Some(*n as usize)),
        Some(v) => Err(format!(
            "key `{key}` is {}: expected a whole number from {lo} to {hi}",
            match v {
                Value::Integer(n) => n.to_string(),
                other => type_name(other).to_string(),
            }
        )),
    }
}

fn as_number(v: &Value) -> Option<f64> {
    match v {
        Value::Integer(i) => Some(*i as f64),
        Value::Float(f) => Some(*f),
        _ => None,
    }
}

fn optional_number(t: &Table, key: &str) -> std::result::Result<Option<f64>, String> {
    match t.get(key) {
        None => Ok(None),
        Some(v) => as_number(v)
            .map(Some)
            .ok_or_else(|| format!("key `{key}` must be a number, not {}", type_name(v))),
    }
}

fn number_list(v: &Value, key: &str) -> std::result::Result<Vec<f64>, String> {
    match v {
        Value::Array(items) => items
            .iter()
            .enumerate()
            .map(|(i, x)| {
                as_number(x).ok_or_else(|| {
                    format!(
                        "key `{key}`: entry {} is {}, expected a number",
                        i + 1,
                        type_name(x)
                    )
                })
            })
            .collect(),
        other => Err(format!(
            "key `{key}` must be a list of numbers, not {}",
            type_name(other)
        )),
    }
}

fn numbers(t: &Table, key: &str) -> std::result::Result<Vec<f64>, String> {
    match t.get(key) {
        None => Err(format!("missing key `{key}`")),
        Some(v) => number_list(v, key),
    }
}

/// `states` or `controls`: a list of 1..=max distinct names.
fn names(t: &Table, key: &str, max: usize) -> std::result::Result<Vec<String>, String> {
    let items = match t.get(key) {
        None => {
            return Err(format!(
                "missing key `{key}`: a plant in several dimensions names its {key}, e.g. {key} = [\"x1\", \"x2\"]"
            ))
        }
        Some(Value::Array(items)) => items,
        Some(other) => {
            return Err(format!(
                "key `{key}` must be a list of names, not {}",
                type_name(other)
            ))
        }
    };
    if items.is_empty() || items.len() > max {
        return Err(format!(
            "key `{key}` has {} names: a plant has 1 to {max} {key}",
            items.len()
        ));
    }
    items
        .iter()
        .map(|v| match v {
            Value::String(s)
                if !s.is_empty()
                    && s.chars()
                        .next()
                        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
                    && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') =>
            {
                Ok(s.clone())
            }
            Value::String(s) => Err(format!(
                "key `{key}`: {s:?} is not a name (letters, digits and '_', starting with a letter)"
            )),
            other => Err(format!(
                "key `{key}` must list names in quotes, not {}",
                type_name(other)
            )),
        })
        .collect()
}

/// `[parameters]`: named finite numbers, in the file's order of appearance
/// is not kept by TOML tables, so sorted by name.
fn parameters(t: &Table) -> std::result::Result<Vec<(String, f64)>, String> {
    let Some(v) = t.get("parameters") else {
        return Ok(Vec::new());
    };
    let Value::Table(p) = v else {
        return Err(format!(
            "key `parameters` must be a table ([parameters] with name = number lines), not {}",
            type_name(v)
        ));
    };
    p.iter()
        .map(|(k, v)| {
            let x = as_number(v).ok_or_else(|| {
                format!("parameter `{k}` must be a number, not {}", type_name(v))
            })?;
            if !x.is_finite() {
                return Err(format!("parameter `{k}` = {x} is not finite"));
            }
            let valid = k.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
                && k.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
            if !valid {
                return Err(format!(
                    "parameter {k:?} is not a name (letters, digits and '_', starting with a letter)"
                ));
            }
            Ok((k.clone(), x))
        })
        .collect()
}

/// `sigma` of the n-dimensional form: a list of levels, each a number (every
/// state's standard deviation), a list of n (one per state) or `{ cov = ..}`.
fn noise_levels(t: &Table, n: usize) -> std::result::Result<Vec<Noise>, String> {
    let items = match t.get("sigma") {
        None => {
            return Err("missing key `sigma` (the noise levels; the first is the default)".into())
        }
        Some(Value::Array(items)) => items,
        Some(other) => {
            return Err(format!(
                "key `sigma` must be a list of noise levels, not {}",
                type_name(other)
            ))
        }
    };
    if items.is_empty() {
        return Err("key `sigma` lists no noise level".into());
    }
    let why = |e: Error| match e {
        Error::Invalid { why, .. } => why,
        other => other.to_string(),
    };
    items
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let at = format!("key `sigma`, level {}", i + 1);
            match v {
                Value::Integer(_) | Value::Float(_) => {
                    let s = as_number(v).unwrap_or(f64::NAN);
                    Noise::from_std(&vec![s; n]).map_err(|e| format!("{at}: {}", why(e)))
                }
                Value::Array(_) => {
                    let std = number_list(v, "sigma")?;
                    if std.len() != n {
                        return Err(format!(
                            "{at} has {} standard deviations for {n} states",
                            std.len()
                        ));
                    }
                    Noise::from_std(&std).map_err(|e| format!("{at}: {}", why(e)))
                }
                Value::Table(c) => {
                    if let Some(k) = c.keys().find(|k| k.as_str() != "cov") {
                        return Err(format!("{at}: unknown key `{k}`; a level given as a table has `cov`"));
                    }
                    let cov = c
                        .get("cov")
                        .ok_or_else(|| format!("{at}: a level given as a table needs `cov`"))?;
                    let flat = rows(cov, &at, n)?;
                    Noise::from_cov(&flat, n).map_err(|e| format!("{at}: {}", why(e)))
                }
                other => Err(format!(
                    "{at} is {}: expected a number, a list of {n} numbers or {{ cov = [[..], ..] }}",
                    type_name(other)
                )),
            }
        })
        .collect()
}

/// A full `n x n` matrix written as a list of n rows.
fn rows(v: &Value, at: &str, n: usize) -> std::result::Result<Vec<f64>, String> {
    let Value::Array(rs) = v else {
        return Err(format!("{at}: expected a list of {n} rows"));
    };
    if rs.len() != n {
        return Err(format!("{at}: {} rows for {n} states", rs.len()));
    }
    let mut out = Vec::with_capacity(n * n);
    for (i, r) in rs.iter().enumerate() {
        let row = number_list(r, at)
            .map_err(|_| format!("{at}: row {} is not a list of numbers", i + 1))?;
        if row.len() != n {
            return Err(format!(
                "{at}: row {} has {} entries, expected {n}",
                i + 1,
                row.len()
            ));
        }
        out.extend(row);
    }
    Ok(out)
}

/// `Q`, `R` or `P`: a number (for k = 1), a diagonal list of k, or k rows of k.
fn matrix(t: &Table, key: &str, k: usize) -> std::result::Result<Option<Vec<f64>>, String> {
    let Some(v) = t.get(key) else {
        return Ok(None);
    };
    match v {
        Value::Integer(_) | Value::Float(_) if k == 1 => Ok(as_number(v).map(|x| vec![x])),
        Value::Integer(_) | Value::Float(_) => Err(format!(
            "key `{key}` is one number but the matrix is {k} x {k}: give its diagonal ({k} numbers) or {k} rows"
        )),
        Value::Array(items) if items.iter().all(|i| matches!(i, Value::Array(_))) && !items.is_empty() => {
            rows(v, &format!("key `{key}`"), k).map(Some)
        }
        Value::Array(_) => {
            let d = number_list(v, key)?;
            if d.len() != k {
                return Err(format!(
                    "key `{key}` has {} entries: give its diagonal ({k} numbers) or {k} rows of {k}",
                    d.len()
                ));
            }
            Ok(Some(d))
        }
        other => Err(format!(
            "key `{key}` must be a number, a list or a list of rows, not {}",
            type_name(other)
        )),
    }
}

/// `x_ref` or `u_ref`: a number (for k = 1) or a list of k.
fn vector(t: &Table, key: &str, k: usize) -> std::result::Result<Option<Vec<f64>>, String> {
    let Some(v) = t.get(key) else {
        return Ok(None);
    };
    let out = match v {
        Value::Integer(_) | Value::Float(_) if k == 1 => vec![as_number(v).unwrap_or(f64::NAN)],
        Value::Array(_) => number_list(v, key)?,
        other => {
            return Err(format!(
                "key `{key}` must be a list of {k} numbers, not {}",
                type_name(other)
            ))
        }
    };
    if out.len() != k {
        return Err(format!(
            "key `{key}` has {} entries, expected {k}",
            out.len()
        ));
    }
    Ok(Some(out))
}

/// `x0` of the n-dimensional form: a list of states (lists of n numbers),
/// or a grid `{ name = [..] or {from, to, step}, ... }` with one axis per
/// state, the first state outermost.
fn x0_states(t: &Table, states: &[String]) -> std::result::Result<Vec<State>, String> {
    let n = states.len();
    let list: Vec<State> = match t.get("x0") {
        None => return Err("missing key `x0` (the initial states)".into()),
        Some(Value::Table(axes)) => {
            if let Some(k) = axes.keys().find(|k| !states.contains(k)) {
                let known: Vec<&str> = states.iter().map(String::as_str).collect();
                let hint = suggest(k, &known)
                    .map(|s| format!(" (did you mean `{s}`?)"))
                    .unwrap_or_default();
                return Err(format!(
                    "key `x0`: `{k}` is not a state{hint}; a grid has one list per state: {}",
                    states.join(", ")
                ));
            }
            let mut values = Vec::with_capacity(n);
            for s in states {
                let axis = match axes.get(s) {
                    None => {
                        return Err(format!("key `x0`: the grid has no values for state `{s}`"))
                    }
                    Some(Value::Table(r)) => range(r, &format!("x0.{s}"))?,
                    Some(v) => number_list(v, &format!("x0.{s}"))?,
                };
                if axis.is_empty() {
                    return Err(format!("key `x0`: the grid lists no value for state `{s}`"));
                }
                values.push(axis);
            }
            let total: usize = values.iter().map(Vec::len).product();
            if total > MAX_X0 {
                return Err(format!("key `x0`: {total} points, at most {MAX_X0}"));
            }
            let mut out = Vec::with_capacity(total);
            let mut idx = vec![0usize; n];
            for _ in 0..total {
                let x: Vec<f64> = (0..n).map(|i| values[i][idx[i]]).collect();
                out.push(State::from_slice(&x));
                for i in (0..n).rev() {
                    idx[i] += 1;
                    if idx[i] < values[i].len() {
                        break;
                    }
                    idx[i] = 0;
                }
            }
            out
        }
        Some(Value::Array(items)) => items
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let x = number_list(v, "x0").map_err(|_| {
                    format!(
                        "key `x0`: entry {} is {}, expected a list of {n} numbers ({})",
                        i + 1,
                        type_name(v),
                        states.join(", ")
                    )
                })?;
                if x.len() != n {
                    return Err(format!(
                        "key `x0`: entry {} has {} numbers, expected {n} ({})",
                        i + 1,
                        x.len(),
                        states.join(", ")
                    ));
                }
                Ok(State::from_slice(&x))
            })
            .collect::<std::result::Result<Vec<_>, _>>()?,
        Some(other) => {
            return Err(format!(
                "key `x0` must be a list of states or a grid table, not {}",
                type_name(other)
            ))
        }
    };
    if list.is_empty() {
        return Err("key `x0` lists no initial state".into());
    }
    if list.len() > MAX_X0 {
        return Err(format!("key `x0`: {} points, at most {MAX_X0}", list.len()));
    }
    if let Some(x) = list.iter().find(|x| !x.is_finite()) {
        return Err(format!("key `x0`: {x} is not finite"));
    }
    Ok(list)
}

/// `{ from, to, step }`; every point the double nearest to its decimal
/// (from + i step is rounded to 12 significant digits, so -3 + 0.6 * 4 is
/// -0.6, not -0.6000000000000005).
fn range(r: &Table, key: &str) -> std::result::Result<Vec<f64>, String> {
    if let Some(k) = r
        .keys()
        .find(|k| !["from", "to", "step"].contains(&k.as_str()))
    {
        return Err(format!(
            "key `{key}`: unknown key `{k}`; a range has from, to and step"
        ));
    }
    let get = |k: &str| -> std::result::Result<f64, String> {
        match r.get(k) {
            None => Err(format!(
                "key `{key}`: missing `{k}` (a range has from, to and step)"
            )),
            Some(v) => as_number(v)
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("key `{key}`: `{k}` must be a finite number")),
        }
    };
    let (from, to, step) = (get("from")?, get("to")?, get("step")?);
    // step is finite (checked above), so `<= 0.0` also covers what `!(> 0)` would.
    if step <= 0.0 || to < from {
        return Err(format!(
            "key `{key}`: from = {from}, to = {to}, step = {step}: need step > 0 and to >= from"
        ));
    }
    let n = ((to - from) / step + 1e-9).floor();
    if n + 1.0 > MAX_X0 as f64 {
        return Err(format!("key `{key}`: {} points, at most {MAX_X0}", n + 1.0));
    }
    let scale = from.abs().max(to.abs()).max(step);
    Ok((0..=n as usize)
        .map(|i| {
            let x = from + step * i as f64;
            if x.abs() < 1e-12 * scale {
                0.0
            } else {
                format!("{x:.11e}").parse().unwrap_or(x)
            }
        })
        .collect())
}

/// `x0 = [..]` or `x0 = { from, to, step }` of the scalar form.
fn x0_list(t: &Table) -> std::result::Result<Vec<f64>, String> {
    let list = match t.get("x0") {
        None => return Err("missing key `x0`".into()),
        Some(Value::Table(r)) => range(r, "x0")?,
        Some(v) => number_list(v, "x0")?,
    };
    if list.is_empty() {
        return Err("key `x0` lists no initial state".into());
    }
    if list.len() > MAX_X0 {
        return Err(format!("key `x0`: {} points, at most {MAX_X0}", list.len()));
    }
    if let Some(x) = list.iter().find(|x| !x.is_finite()) {
        return Err(format!("key `x0`: {x} is not finite"));
    }
    Ok(list)
}

fn static_ranges(t: &Table) -> std::result::Result<Vec<(f64, f64, f64)>, String> {
    let Some(v) = t.get("static") else {
        return Ok(Vec::new());
    };
    let Value::Table(s) = v else {
        return Err(format!(
            "key `static` must be a table ([static] with `ranges`), not {}",
            type_name(v)
        ));
    };
    if let Some(k) = s.keys().find(|k| k.as_str() != "ranges") {
        return Err(format!(
            "key `static.{k}` is unknown; [static] has `ranges`"
        ));
    }
    let Some(Value::Array(rows)) = s.get("ranges") else {
        return Err("key `static.ranges` must be a list of [sigma, lo, hi]".into());
    };
    let mut out = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        let r = number_list(row, "static.ranges")
            .ok()
            .filter(|r| r.len() == 3)
            .ok_or_else(|| {
                format!(
                    "key `static.ranges`: entry {} is not [sigma, lo, hi]",
                    i + 1
                )
            })?;
        if !(r[0].is_finite() && r[0] > 0.0 && r[1].is_finite() && r[2].is_finite() && r[1] < r[2])
        {
            return Err(format!(
                "key `static.ranges`: entry {} = {r:?} needs sigma > 0 and lo < hi",
                i + 1
            ));
        }
        out.push((r[0], r[1], r[2]));
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    if out.windows(2).any(|w| w[0].0 == w[1].0) {
        return Err("key `static.ranges` lists a sigma twice".into());
    }
    Ok(out)
}

/// `[bounds]`: `u = [[lo, hi], ...]`, one pair per control in their order,
/// or `<control> = [lo, hi]` per named control (`inf`, `-inf` for an open
/// side). None where the file has no `[bounds]`.
fn bounds(t: &Table, controls: &[String]) -> std::result::Result<Option<Bounds>, String> {
    let Some(v) = t.get("bounds") else {
        return Ok(None);
    };
    let Value::Table(b) = v else {
        return Err(format!(
            "key `bounds` must be a table ([bounds] with `u = [[lo, hi], ...]` or              `<control> = [lo, hi]` lines), not {}",
            type_name(v)
        ));
    };
    let m = controls.len();
    let (mut lo, mut hi) = (vec![f64::NEG_INFINITY; m], vec![f64::INFINITY; m]);
    let pair = |v: &Value, at: &str| -> std::result::Result<(f64, f64), String> {
        let nums = match v {
            Value::Array(items) if items.len() == 2 => {
                items.iter().map(as_number).collect::<Option<Vec<f64>>>()
            }
            _ => None,
        };
        match nums.as_deref() {
            Some([l, h]) => Ok((*l, *h)),
            _ => Err(format!(
                "{at} must be a pair [lo, hi] of numbers (inf or -inf for no bound), not {}",
                match v {
                    Value::Array(items) => format!("a list of {} entries", items.len()),
                    other => type_name(other).to_string(),
                }
            )),
        }
    };
    let all_form =
        |v: &Value| matches!(v, Value::Array(items) if items.iter().all(|i| i.is_array()));
    for (key, v) in b {
        if key == "u" && all_form(v) {
            let Value::Array(items) = v else {
                unreachable!()
            };
            if items.len() != m {
                return Err(format!(
                    "[bounds] u has {} pairs for {m} control{} ({}): one [lo, hi] per control",
                    items.len(),
                    if m == 1 { "" } else { "s" },
                    controls.join(", ")
                ));
            }
            for (i, item) in items.iter().enumerate() {
                (lo[i], hi[i]) = pair(item, &format!("[bounds] u, entry {}", i + 1))?;
            }
            continue;
        }
        let Some(i) = controls.iter().position(|c| c == key) else {
            let names: Vec<&str> = controls.iter().map(String::as_str).collect();
            let hint = suggest(key, &names)
                .map(|known| format!(" (did you mean `{known}`?)"))
                .unwrap_or_default();
            return Err(format!(
                "[bounds]: `{key}` is not a control{hint}; the controls are {} (or `u = [[lo, hi], ...]` for all)",
                controls.join(", ")
            ));
        };
        (lo[i], hi[i]) = pair(v, &format!("[bounds] {key}"))?;
    }
    Bounds::new(&lo, &hi, controls)
        .map(Some)
        .map_err(|e| match e {
            Error::Invalid { why, .. } => format!("[bounds]: {why}"),
            other => other.to_string(),
        })
}

/// `[constraints]`: `name = "h(x)"` (the chance constraint `P[h <= 0] >=
/// 1 - epsilon`, epsilon 0.05), or `name = { h = "..", epsilon = .., penalty
/// = .. }`; `epsilon = ..` and `penalty = ..` as numbers set every
/// constraint's that does not give its own. `h` is an expression in the
/// states (and parameters).
fn constraints(
    t: &Table,
    states: &[String],
    parameters: &[(String, f64)],
) -> std::result::Result<Constraints, String> {
    let Some(v) = t.get("constraints") else {
        return Ok(Constraints::default());
    };
    let Value::Table(table) = v else {
        return Err(format!(
            "key `constraints` must be a table ([constraints] with name = \"h(x)\" lines, \
             meaning h(x) <= 0), not {}",
            type_name(v)
        ));
    };
    let number = |key: &str| -> std::result::Result<Option<f64>, String> {
        match table.get(key) {
            Some(v) if !v.is_str() && !v.is_table() => as_number(v).map(Some).ok_or_else(|| {
                format!("[constraints] {key} must be a number, not {}", type_name(v))
            }),
            _ => Ok(None),
        }
    };
    let epsilon_all = number("epsilon")?;
    let penalty_all = number("penalty")?;
    let mut names: Vec<&str> = states.iter().map(String::as_str).collect();
    names.extend(parameters.iter().map(|(p, _)| p.as_str()));
    let values: Vec<f64> = parameters.iter().map(|(_, v)| *v).collect();
    let invalid = |e: Error| match e {
        Error::Invalid { why, .. } => format!("[constraints] {why}"),
        other => other.to_string(),
    };
    let mut list = Vec::new();
    for (key, v) in table {
        let (text, epsilon, penalty) = match v {
            Value::String(text) => (text.clone(), epsilon_all, penalty_all),
            Value::Table(c) => {
                if let Some(k) = c
                    .keys()
                    .find(|k| !["h", "epsilon", "penalty"].contains(&k.as_str()))
                {
                    return Err(format!(
                        "[constraints] {key}: unknown key `{k}`; a constraint has `h` (the expression, \
                         h <= 0), `epsilon` and `penalty`"
                    ));
                }
                let text = match c.get("h") {
                    Some(Value::String(s)) => s.clone(),
                    _ => {
                        return Err(format!(
                            "[constraints] {key} needs `h = \"..\"`, an expression in the states"
                        ))
                    }
                };
                let num = |k: &str| -> std::result::Result<Option<f64>, String> {
                    c.get(k)
                        .map(|v| {
                            as_number(v).ok_or_else(|| {
                                format!(
                                    "[constraints] {key}: `{k}` must be a number, not {}",
                                    type_name(v)
                                )
                            })
                        })
                        .transpose()
                };
                (
                    text,
                    num("epsilon")?.or(epsilon_all),
                    num("penalty")?.or(penalty_all),
                )
            }
            _ if key == "epsilon" || key == "penalty" => continue,
            other => {
                return Err(format!(
                    "[constraints] {key} must be an expression in quotes (h(x) <= 0) or a table \
                     {{ h = \"..\", epsilon = .., penalty = .. }}, not {}",
                    type_name(other)
                ))
            }
        };
        let tape = Tape::parse(&text, &names, states.len(), &values).map_err(|e| {
            format!(
                "[constraints] {key}: {} (a constraint is an expression in the states: {})",
                e.render(&text),
                states.join(", ")
            )
        })?;
        let c = Constraint::new(key, tape, epsilon.unwrap_or(DEFAULT_EPSILON), penalty)
            .map_err(invalid)?;
        list.push(c);
    }
    if list.len() > crate::problem::MAX_CONSTRAINTS {
        return Err(format!(
            "[constraints] has {} constraints; at most {}",
            list.len(),
            crate::problem::MAX_CONSTRAINTS
        ));
    }
    if let Some(e) = epsilon_all {
        crate::problem::check_epsilon("(all)", e).map_err(invalid)?;
    }
    if let Some(p) = penalty_all {
        crate::problem::check_penalty("(all)", p).map_err(invalid)?;
    }
    Ok(Constraints::new(list))
}
