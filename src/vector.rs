//! Small vectors on the stack: states (at most [`MAX_STATES`] entries) and
//! controls (at most [`MAX_CONTROLS`]).
//!
//! A [`Vector`] is `Copy`, dereferences to the slice of its entries, and
//! serialises as a plain number when it has one entry (the thesis' scalar
//! problems keep the report schema they always had) and as a list otherwise.

use std::fmt;
use std::ops::{Deref, DerefMut};

use serde::{Serialize, Serializer};

/// The most states a plant may have.
pub const MAX_STATES: usize = 8;
/// The most controls a plant may have.
pub const MAX_CONTROLS: usize = 4;

/// At most `CAP` numbers, stored inline.
#[derive(Clone, Copy, PartialEq)]
pub struct Vector<const CAP: usize> {
    len: u8,
    data: [f64; CAP],
}

/// A state `x` in R^n.
pub type State = Vector<MAX_STATES>;
/// A control `u` in R^m.
pub type Control = Vector<MAX_CONTROLS>;

impl<const CAP: usize> Vector<CAP> {
    /// `len` zeros. Panics if `len > CAP` (a dimension the caller validated).
    pub fn zeros(len: usize) -> Self {
        assert!(
            len <= CAP,
            "a vector of {len} entries exceeds its capacity {CAP}"
        );
        Vector {
            len: len as u8,
            data: [0.0; CAP],
        }
    }

    /// The entries of `values`. Panics if there are more than `CAP`.
    pub fn from_slice(values: &[f64]) -> Self {
        let mut v = Vector::zeros(values.len());
        v.data[..values.len()].copy_from_slice(values);
        v
    }

    /// One entry (the scalar controllers' every decision: no length check).
    #[inline]
    pub fn scalar(x: f64) -> Self {
        let mut data = [0.0; CAP];
        data[0] = x;
        Vector { len: 1, data }
    }

    /// The first entry: the value of a one-entry vector.
    #[inline]
    pub fn first(&self) -> f64 {
        self.data[0]
    }

    /// Whether every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.iter().all(|x| x.is_finite())
    }
}

impl<const CAP: usize> Deref for Vector<CAP> {
    type Target = [f64];
    #[inline]
    fn deref(&self) -> &[f64] {
        &self.data[..self.len as usize]
    }
}

impl<const CAP: usize> DerefMut for Vector<CAP> {
    #[inline]
    fn deref_mut(&mut self) -> &mut [f64] {
        &mut self.data[..self.len as usize]
    }
}

impl<const CAP: usize> From<f64> for Vector<CAP> {
    fn from(x: f64) -> Self {
        Vector::scalar(x)
    }
}

impl<const CAP: usize> From<&[f64]> for Vector<CAP> {
    fn from(x: &[f64]) -> Self {
        Vector::from_slice(x)
    }
}

impl<const CAP: usize> Default for Vector<CAP> {
    fn default() -> Self {
        Vector::zeros(0)
    }
}

impl<const CAP: usize> fmt::Debug for Vector<CAP> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.len == 1 {
            write!(f, "{:?}", self.data[0])
        } else {
            f.debug_list().entries(self.iter()).finish()
        }
    }
}

impl<const CAP: usize> fmt::Display for Vector<CAP> {
    /// `x` for one entry, `(x1, x2, ...)` otherwise, each number as `{}` prints it.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.len == 1 {
            return write!(f, "{}", self.data[0]);
        }
        f.write_str("(")?;
        for (i, x) in self.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{x}")?;
        }
        f.write_str(")")
    }
}

impl<const CAP: usize> Serialize for Vector<CAP> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if self.len == 1 {
            s.serialize_f64(self.data[0])
        } else {
            self.deref().serialize(s)
        }
    }
}

/// A list of states or controls as a report writes it: numbers when every
/// point has one entry and the problem is the thesis' scalar one (`flat`),
/// lists of numbers otherwise (also a one-control list of a plant in several
/// states, so that a program reading a report of such a plant meets one shape).
#[derive(Clone, Debug, PartialEq)]
pub struct Points<const CAP: usize> {
    pub values: Vec<Vector<CAP>>,
    pub flat: bool,
}

impl<const CAP: usize> Deref for Points<CAP> {
    type Target = [Vector<CAP>];
    fn deref(&self) -> &[Vector<CAP>] {
        &self.values
    }
}

impl<const CAP: usize> Serialize for Points<CAP> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeSeq;
        let mut seq = s.serialize_seq(Some(self.values.len()))?;
        for v in &self.values {
            if self.flat {
                seq.serialize_element(&v.first())?;
            } else {
                seq.serialize_element(&v[..])?;
            }
        }
        seq.end()
    }
}

/// One state or control as a report writes it (see [`Points`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point<const CAP: usize> {
    pub value: Vector<CAP>,
    pub flat: bool,
}

impl<const CAP: usize> Deref for Point<CAP> {
    type Target = Vector<CAP>;
    fn deref(&self) -> &Vector<CAP> {
        &self.value
    }
}

impl<const CAP: usize> Serialize for Point<CAP> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if self.flat {
            s.serialize_f64(self.value.first())
        } else {
            self.value[..].serialize(s)
        }
    }
}

/// One-entry states, one per number (the thesis' x0 lists).
pub fn scalars(xs: &[f64]) -> Vec<State> {
    xs.iter().map(|&x| State::scalar(x)).collect()
}

/// Parses one vector of `n` numbers from the command line: `0.3,0.01`, or
/// the same in brackets `[0.3, 0.01]`; with `uniform`, one number stands for
/// all `n` (a noise level on every state). Errors name the flag `what`.
pub fn parse_vector<const CAP: usize>(
    what: &'static str,
    text: &str,
    n: usize,
    uniform: bool,
) -> crate::Result<Vector<CAP>> {
    let t = text.trim();
    let inner = t
        .strip_prefix('[')
        .and_then(|r| r.strip_suffix(']'))
        .unwrap_or(t);
    let values = parse_numbers(what, inner)?;
    match values.len() {
        k if k == n => Ok(Vector::from_slice(&values)),
        1 if uniform => Ok(Vector::from_slice(&vec![values[0]; n])),
        k => Err(crate::Error::invalid(
            what,
            format!(
                "'{text}' has {k} number{}, expected {n}{}",
                if k == 1 { "" } else { "s" },
                if uniform { " (or one for all)" } else { "" }
            ),
        )),
    }
}

/// Parses a list of states of `n` numbers each: for `n = 1` numbers
/// separated by commas (`-1,0,1`); otherwise bracketed vectors
/// (`[0.3,0.01],[0.5,0.05]`), vectors separated by `;`, or plain numbers
/// taken `n` at a time.
pub fn parse_states(what: &'static str, text: &str, n: usize) -> crate::Result<Vec<State>> {
    let t = text.trim();
    if t.is_empty() {
        return Err(crate::Error::invalid(what, "the list is empty"));
    }
    let groups: Vec<String> = if t.contains('[') {
        let mut out = Vec::new();
        let mut rest = t;
        while let Some(open) = rest.find('[') {
            let between = rest[..open].trim().trim_matches(',').trim();
            if !between.is_empty() {
                return Err(crate::Error::invalid(
                    what,
                    format!("'{between}' stands outside the brackets of '{text}'"),
                ));
            }
            let close = rest[open..].find(']').ok_or_else(|| {
                crate::Error::invalid(what, format!("'{text}' has an unclosed '['"))
            })?;
            out.push(rest[open + 1..open + close].to_string());
            rest = &rest[open + close + 1..];
        }
        if !rest.trim().trim_matches(',').trim().is_empty() {
            return Err(crate::Error::invalid(
                what,
                format!("'{}' stands outside the brackets of '{text}'", rest.trim()),
            ));
        }
        out
    } else if t.contains(';') {
        t.split(';').map(str::to_string).collect()
    } else {
        let values = parse_numbers(what, t)?;
        if values.len() % n != 0 {
            return Err(crate::Error::invalid(
                what,
                format!(
                    "{} numbers, not a multiple of the {n} states of a point",
                    values.len()
                ),
            ));
        }
        return Ok(values.chunks(n).map(State::from_slice).collect());
    };
    groups
        .iter()
        .map(|g| parse_vector(what, g, n, false))
        .collect()
}

/// Comma-separated finite numbers (not empty).
fn parse_numbers(what: &'static str, list: &str) -> crate::Result<Vec<f64>> {
    if list.trim().is_empty() {
        return Err(crate::Error::invalid(what, "the list is empty"));
    }
    list.split(',')
        .map(|t| {
            let t = t.trim();
            match t.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                Ok(v) => Err(crate::Error::invalid(what, format!("{v} (must be finite)"))),
                Err(_) => Err(crate::Error::invalid(
                    what,
                    format!("'{t}' is not a number"),
                )),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_entry_serialises_as_a_number_more_as_a_list() {
        assert_eq!(serde_json::to_string(&State::scalar(-0.8)).unwrap(), "-0.8");
        let v = State::from_slice(&[0.3, 0.01]);
        assert_eq!(serde_json::to_string(&v).unwrap(), "[0.3,0.01]");
        assert_eq!(v.to_string(), "(0.3, 0.01)");
        assert_eq!(&v[..], &[0.3, 0.01]);
        assert_eq!(Control::from(2.0).first(), 2.0);
    }

    #[test]
    fn command_line_vectors_and_lists_parse() {
        let v: State = parse_vector("x", "0.3, 0.01", 2, false).unwrap();
        assert_eq!(&v[..], &[0.3, 0.01]);
        let v: State = parse_vector("x", "[0.3,0.01]", 2, false).unwrap();
        assert_eq!(&v[..], &[0.3, 0.01]);
        let v: State = parse_vector("sigma", "0.002", 2, true).unwrap();
        assert_eq!(&v[..], &[0.002, 0.002]);
        let e = parse_vector::<8>("x", "0.3", 2, false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("expected 2"), "{e}");
        let l = parse_states("x0", "-1,0,1", 1).unwrap();
        assert_eq!(l.len(), 3);
        let l = parse_states("x0", "[0.3,0.01],[0.5, 0.05]", 2).unwrap();
        assert_eq!(&l[1][..], &[0.5, 0.05]);
        let l = parse_states("x0", "0.3,0.01; 0.5,0.05", 2).unwrap();
        assert_eq!(&l[0][..], &[0.3, 0.01]);
        let l = parse_states("x0", "0.3,0.01,0.5,0.05", 2).unwrap();
        assert_eq!(l.len(), 2);
        assert!(parse_states("x0", "0.3,0.01,0.5", 2).is_err());
        assert!(parse_states("x0", "[0.3,0.01", 2).is_err());
        assert!(parse_states("x0", "1,nan", 1).is_err());
    }

    #[test]
    #[should_panic(expected = "exceeds its capacity")]
    fn too_many_entries_panic() {
        let _ = Control::zeros(5);
    }
}
