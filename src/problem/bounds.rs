//! Hard bounds on the controls, `lo_i <= u_i <= hi_i` at every stage of the
//! horizon (an actuator's limits). An unbounded side is infinite; a problem
//! without bounds has every side infinite, and every controller then
//! computes exactly what it computes without them.

use serde::ser::SerializeSeq;
use serde::{Serialize, Serializer};

use crate::error::{Error, Result};
use crate::vector::{Control, MAX_CONTROLS};

/// The box `lo <= u <= hi` of m controls.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    lo: Control,
    hi: Control,
}

impl Bounds {
    /// No bounds on `m` controls.
    pub fn none(m: usize) -> Bounds {
        let mut lo = Control::zeros(m);
        let mut hi = Control::zeros(m);
        lo.iter_mut().for_each(|v| *v = f64::NEG_INFINITY);
        hi.iter_mut().for_each(|v| *v = f64::INFINITY);
        Bounds { lo, hi }
    }

    /// The box `lo <= u <= hi`; `names` name the controls in errors. Each
    /// side is a number or infinite (unbounded), never NaN, and `lo <= hi`
    /// (`lo = hi` fixes the control).
    pub fn new<S: AsRef<str>>(lo: &[f64], hi: &[f64], names: &[S]) -> Result<Bounds> {
        let names: Vec<&str> = names.iter().map(AsRef::as_ref).collect();
        let m = names.len();
        if lo.len() != m || hi.len() != m {
            return Err(Error::invalid(
                "bounds",
                format!(
                    "{} lower and {} upper bounds for {m} control{} ({})",
                    lo.len(),
                    hi.len(),
                    if m == 1 { "" } else { "s" },
                    names.join(", ")
                ),
            ));
        }
        if m > MAX_CONTROLS {
            return Err(Error::invalid("bounds", format!("{m} controls")));
        }
        for i in 0..m {
            let (l, h) = (lo[i], hi[i]);
            if l.is_nan() || h.is_nan() {
                return Err(Error::invalid(
                    "bounds",
                    format!("control {}: a bound is NaN", names[i]),
                ));
            }
            if l > h {
                return Err(Error::invalid(
                    "bounds",
                    format!(
                        "control {}: lower bound {l} is above upper bound {h} (need lo <= hi)",
                        names[i]
                    ),
                ));
            }
            if l == f64::INFINITY || h == f64::NEG_INFINITY {
                return Err(Error::invalid(
                    "bounds",
                    format!("control {}: [{l}, {h}] admits no control", names[i]),
                ));
            }
        }
        Ok(Bounds {
            lo: Control::from_slice(lo),
            hi: Control::from_slice(hi),
        })
    }

    /// Controls m.
    pub fn controls(&self) -> usize {
        self.lo.len()
    }

    /// Whether no side is finite (the problem has no bounds).
    pub fn is_none(&self) -> bool {
        self.lo.iter().all(|v| *v == f64::NEG_INFINITY)
            && self.hi.iter().all(|v| *v == f64::INFINITY)
    }

    /// The lower bounds.
    pub fn lo(&self) -> &[f64] {
        &self.lo
    }

    /// The upper bounds.
    pub fn hi(&self) -> &[f64] {
        &self.hi
    }

    /// Whether every control of `u` (a plan: m numbers per stage) lies in
    /// the box. NaN is outside.
    pub fn contains(&self, u: &[f64]) -> bool {
        let m = self.controls();
        u.iter()
            .enumerate()
            .all(|(i, &v)| v >= self.lo[i % m] && v <= self.hi[i % m])
    }

    /// Projects `u` (m numbers per stage) onto the box.
    pub fn clamp(&self, u: &mut [f64]) {
        let m = self.controls();
        for (i, v) in u.iter_mut().enumerate() {
            *v = v.clamp(self.lo[i % m], self.hi[i % m]);
        }
    }

    /// `v` projected onto control `i`'s interval.
    #[inline]
    pub fn clamp_one(&self, i: usize, v: f64) -> f64 {
        v.clamp(self.lo[i], self.hi[i])
    }

    /// Whether some control of `u` (m numbers per stage) is on a finite bound.
    pub fn is_active(&self, u: &[f64]) -> bool {
        let m = self.controls();
        u.iter()
            .enumerate()
            .any(|(i, &v)| v == self.lo[i % m] || v == self.hi[i % m])
    }

    /// Control `i`'s interval as text, `[10, 100]`, `[-inf, 0]`.
    pub fn label(&self, i: usize) -> String {
        format!("[{}, {}]", self.lo[i], self.hi[i])
    }

    /// Every control's interval, joined by `sep`: `[5, 100] x [-8500, 0]`.
    pub fn text(&self, sep: &str) -> String {
        (0..self.controls())
            .map(|i| self.label(i))
            .collect::<Vec<_>>()
            .join(sep)
    }
}

/// `[[lo, hi], ...]` per control, an infinite side as `null`.
impl Serialize for Bounds {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let side = |v: f64| v.is_finite().then_some(v);
        let mut seq = s.serialize_seq(Some(self.controls()))?;
        for i in 0..self.controls() {
            seq.serialize_element(&[side(self.lo[i]), side(self.hi[i])])?;
        }
        seq.end()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(m: usize) -> Vec<String> {
        (0..m).map(|i| format!("u{i}")).collect()
    }

    #[test]
    fn bad_bounds_are_rejected_with_the_control_named() {
        let e = Bounds::new(&[1.0], &[0.0], &names(1)).unwrap_err();
        assert!(e.to_string().contains("u0"), "{e}");
        assert!(Bounds::new(&[f64::NAN], &[0.0], &names(1)).is_err());
        assert!(Bounds::new(&[0.0], &[1.0, 2.0], &names(1)).is_err());
        assert!(Bounds::new(&[f64::INFINITY], &[f64::INFINITY], &names(1)).is_err());
        assert!(Bounds::new(&[1.0], &[1.0], &names(1)).is_ok());
    }

    #[test]
    fn a_plan_is_clamped_per_control() {
        let b = Bounds::new(&[-1.0, 0.0], &[1.0, f64::INFINITY], &names(2)).unwrap();
        let mut u = [2.0, -1.0, -3.0, 5.0];
        assert!(!b.contains(&u));
        b.clamp(&mut u);
        assert_eq!(u, [1.0, 0.0, -1.0, 5.0]);
        assert!(b.contains(&u) && b.is_active(&u));
        assert!(Bounds::none(2).is_none() && !b.is_none());
        assert!(Bounds::none(1).contains(&[1e300]));
        assert!(!Bounds::none(1).contains(&[f64::NAN]));
        let json = serde_json::to_string(&b).unwrap();
        assert_eq!(json, "[[-1.0,1.0],[0.0,null]]");
    }
}
