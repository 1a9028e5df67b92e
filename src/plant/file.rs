//! Plant files (TOML): parsed by hand from a `toml::Table` rather than by
//! serde derive, so that every mistake names its key and says what was
//! expected.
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
//! [static]                              # optional: the static table's state ranges
//! ranges = [[0.3, -3.5, 3.5]]           # [sigma, lo, hi], interpolated in sigma
//! ```

use toml::{Table, Value};

use super::expr::{suggest, Expr};
use super::PlantDefaults;
use crate::error::{Error, Result};
use crate::problem::MAX_HORIZON;

/// The most initial states a plant may list (each is a Monte-Carlo case).
const MAX_X0: usize = 1000;

const KEYS: [&str; 9] = [
    "name",
    "description",
    "f0",
    "sigma",
    "x0",
    "a",
    "c",
    "horizon",
    "static",
];

/// A parsed plant file.
#[derive(Debug)]
pub(super) struct PlantDef {
    pub name: String,
    pub description: String,
    pub f0: Expr,
    pub sigmas: Vec<f64>,
    pub x0: Vec<f64>,
    pub defaults: PlantDefaults,
    pub static_ranges: Vec<(f64, f64, f64)>,
}

/// Parses the text of a plant file; `what` names it in errors ("plant file
/// plants/x.toml").
pub(super) fn parse(text: &str, what: &str) -> Result<PlantDef> {
    let err = |msg: String| Error::Plant(format!("{what}: {msg}"));
    let table: Table = text
        .parse()
        .map_err(|e: toml::de::Error| err(format!("not valid TOML: {}", e.to_string().trim())))?;
    if let Some(k) = table.keys().find(|k| !KEYS.contains(&k.as_str())) {
        let hint = suggest(k, &KEYS)
            .map(|known| format!(" (did you mean `{known}`?)"))
            .unwrap_or_default();
        return Err(err(format!(
            "unknown key `{k}`{hint}; a plant file has: {}",
            KEYS.join(", ")
        )));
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
    let f0_text = string(&table, "f0", true).map_err(err)?.unwrap_or_default();
    let f0 = Expr::parse(&f0_text).map_err(|e| err(format!("key `f0`: {}", e.render(&f0_text))))?;
    let sigmas = numbers(&table, "sigma").map_err(err)?;
    if sigmas.is_empty() {
        return Err(err("key `sigma` lists no noise level".into()));
    }
    if let Some(s) = sigmas.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
        return Err(err(format!("key `sigma`: {s} is not a number > 0")));
    }
    let x0 = x0_list(&table).map_err(err)?;
    let defaults = PlantDefaults {
        a: optional_number(&table, "a").map_err(err)?,
        c: optional_number(&table, "c").map_err(err)?,
        horizon: match table.get("horizon") {
            None => None,
            Some(Value::Integer(n)) if (1..=MAX_HORIZON as i64).contains(n) => Some(*n as usize),
            Some(v) => {
                return Err(err(format!(
                    "key `horizon` is {}: expected a whole number from 1 to {MAX_HORIZON}",
                    match v {
                        Value::Integer(n) => n.to_string(),
                        other => type_name(other).to_string(),
                    }
                )))
            }
        },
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
    Ok(PlantDef {
        name,
        description,
        f0,
        sigmas,
        x0,
        defaults,
        static_ranges,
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

/// `x0 = [..]` or `x0 = { from, to, step }`; every point the double nearest
/// to its decimal (from + i step is rounded to 12 significant digits, so
/// -3 + 0.6 * 4 is -0.6, not -0.6000000000000005).
fn x0_list(t: &Table) -> std::result::Result<Vec<f64>, String> {
    let list = match t.get("x0") {
        None => return Err("missing key `x0`".into()),
        Some(Value::Table(r)) => {
            if let Some(k) = r
                .keys()
                .find(|k| !["from", "to", "step"].contains(&k.as_str()))
            {
                return Err(format!(
                    "key `x0`: unknown key `{k}`; a range has from, to and step"
                ));
            }
            let get = |k: &str| -> std::result::Result<f64, String> {
                match r.get(k) {
                    None => Err(format!(
                        "key `x0`: missing `{k}` (a range has from, to and step)"
                    )),
                    Some(v) => as_number(v)
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| format!("key `x0`: `{k}` must be a finite number")),
                }
            };
            let (from, to, step) = (get("from")?, get("to")?, get("step")?);
            // step is finite (checked above), so `<= 0.0` also covers what `!(> 0)` would.
            if step <= 0.0 || to < from {
                return Err(format!(
                    "key `x0`: from = {from}, to = {to}, step = {step}: need step > 0 and to >= from"
                ));
            }
            let n = ((to - from) / step + 1e-9).floor();
            if n + 1.0 > MAX_X0 as f64 {
                return Err(format!("key `x0`: {} points, at most {MAX_X0}", n + 1.0));
            }
            let scale = from.abs().max(to.abs()).max(step);
            (0..=n as usize)
                .map(|i| {
                    let x = from + step * i as f64;
                    if x.abs() < 1e-12 * scale {
                        0.0
                    } else {
                        format!("{x:.11e}").parse().unwrap_or(x)
                    }
                })
                .collect()
        }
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
