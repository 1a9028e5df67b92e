//! The process noise `w ~ N(0, Sigma)`: from per-state standard deviations
//! (a diagonal Sigma) or a full covariance, with its Cholesky factor `L`
//! (`Sigma = L L'`), by which a standard normal vector `z` becomes `w = L z`.

// Index loops read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use serde::{Serialize, Serializer};

use crate::error::{Error, Result};
use crate::math::dense;
use crate::vector::MAX_STATES;

/// `N(0, Sigma)` in `n` dimensions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Noise {
    n: usize,
    /// Standard deviations `sqrt(Sigma_ii)` (as given, for a diagonal Sigma).
    std: [f64; MAX_STATES],
    /// `Sigma`, row-major `n x n` within the array.
    cov: [f64; MAX_STATES * MAX_STATES],
    /// `L`, lower triangular, row-major.
    chol: [f64; MAX_STATES * MAX_STATES],
    diagonal: bool,
}

impl Noise {
    /// One state with standard deviation `sigma` (finite, > 0).
    pub fn scalar(sigma: f64) -> Result<Noise> {
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(Error::invalid(
                "sigma",
                format!("{sigma} (must be a finite number > 0)"),
            ));
        }
        Noise::from_std(&[sigma])
    }

    /// Independent noise on each state, `std[i]` its standard deviation
    /// (each finite and > 0).
    pub fn from_std(std: &[f64]) -> Result<Noise> {
        let n = std.len();
        if n == 0 || n > MAX_STATES {
            return Err(Error::invalid(
                "sigma",
                format!("{n} standard deviations (a plant has 1 to {MAX_STATES} states)"),
            ));
        }
        if let Some(s) = std.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(Error::invalid(
                "sigma",
                format!("{s} (every standard deviation must be a finite number > 0)"),
            ));
        }
        let mut noise = Noise {
            n,
            std: [0.0; MAX_STATES],
            cov: [0.0; MAX_STATES * MAX_STATES],
            chol: [0.0; MAX_STATES * MAX_STATES],
            diagonal: true,
        };
        for (i, &s) in std.iter().enumerate() {
            noise.std[i] = s;
            noise.cov[i * n + i] = s * s;
            noise.chol[i * n + i] = s;
        }
        Ok(noise)
    }

    /// A full covariance (`n x n`, row-major), checked symmetric and
    /// positive definite.
    pub fn from_cov(cov: &[f64], n: usize) -> Result<Noise> {
        if n == 0 || n > MAX_STATES || cov.len() != n * n {
            return Err(Error::invalid(
                "noise covariance",
                format!("{} entries for {n} states (expected {n} x {n})", cov.len()),
            ));
        }
        if let Some(why) = dense::definiteness_issue(cov, n, true) {
            return Err(Error::invalid("noise covariance", format!("Sigma {why}")));
        }
        let mut noise = Noise {
            n,
            std: [0.0; MAX_STATES],
            cov: [0.0; MAX_STATES * MAX_STATES],
            chol: [0.0; MAX_STATES * MAX_STATES],
            diagonal: true,
        };
        noise.cov[..n * n].copy_from_slice(cov);
        for i in 0..n {
            noise.std[i] = cov[i * n + i].sqrt();
            for j in 0..n {
                if i != j && cov[i * n + j] != 0.0 {
                    noise.diagonal = false;
                }
            }
        }
        dense::cholesky(cov, n, &mut noise.chol)
            .ok_or_else(|| Error::invalid("noise covariance", "Sigma is not positive definite"))?;
        if noise.diagonal {
            // The factor of a diagonal Sigma is exactly its standard deviations.
            for i in 0..n {
                noise.chol[i * n + i] = noise.std[i];
            }
        }
        Ok(noise)
    }

    /// Dimension n.
    pub fn dims(&self) -> usize {
        self.n
    }

    /// The standard deviations `sqrt(Sigma_ii)`.
    pub fn std(&self) -> &[f64] {
        &self.std[..self.n]
    }

    /// The standard deviation of a one-state noise (the thesis' sigma).
    #[inline]
    pub fn sigma(&self) -> f64 {
        debug_assert_eq!(self.n, 1, "sigma() of a {}-state noise", self.n);
        self.std[0]
    }

    /// `Sigma`, row-major `n x n`.
    pub fn cov(&self) -> &[f64] {
        &self.cov[..self.n * self.n]
    }

    /// `L` with `L L' = Sigma`, lower triangular, row-major `n x n`.
    pub fn chol(&self) -> &[f64] {
        &self.chol[..self.n * self.n]
    }

    /// Whether Sigma is diagonal (the states' noises independent).
    pub fn is_diagonal(&self) -> bool {
        self.diagonal
    }

    /// `w = L z` for a standard normal `z` (`z.len() = out.len() = n`); for a
    /// diagonal Sigma `w_i = std_i z_i` exactly.
    #[inline]
    pub fn scale(&self, z: &[f64], out: &mut [f64]) {
        let n = self.n;
        if self.diagonal {
            for i in 0..n {
                out[i] = self.std[i] * z[i];
            }
        } else {
            for i in 0..n {
                let mut s = 0.0;
                for j in 0..=i {
                    s += self.chol[i * n + j] * z[j];
                }
                out[i] = s;
            }
        }
    }

    /// The word that keys this noise level's common random numbers: the
    /// standard deviation's bits for one state (so the thesis' streams stay
    /// what they always were), else a hash of the covariance.
    pub fn stream_word(&self) -> u64 {
        if self.n == 1 {
            return self.std[0].to_bits();
        }
        let bytes: Vec<u8> = self
            .cov()
            .iter()
            .flat_map(|v| v.to_bits().to_le_bytes())
            .collect();
        crate::plant::stable_hash(&[b"noise", &bytes])
    }

    /// `sigma=0.2` for one state, `sigma=(0.002, 0.002)` for independent
    /// noise, `Sigma=[[..], [..]]` otherwise: for logs and titles.
    pub fn label(&self) -> String {
        if self.n == 1 {
            format!("{}", self.std[0])
        } else if self.diagonal {
            let s: Vec<String> = self.std().iter().map(|v| v.to_string()).collect();
            format!("({})", s.join(", "))
        } else {
            let rows: Vec<String> = (0..self.n)
                .map(|i| {
                    let r: Vec<String> = self.cov[i * self.n..(i + 1) * self.n]
                        .iter()
                        .map(|v| v.to_string())
                        .collect();
                    format!("[{}]", r.join(", "))
                })
                .collect();
            format!("Sigma [{}]", rows.join(", "))
        }
    }
}

impl Serialize for Noise {
    /// A number for one state (the report's `sigma`), the list of standard
    /// deviations for independent noise, `{"cov": [[..], ..]}` otherwise.
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        if self.n == 1 {
            s.serialize_f64(self.std[0])
        } else if self.diagonal {
            self.std().serialize(s)
        } else {
            use serde::ser::SerializeMap;
            let rows: Vec<&[f64]> = (0..self.n)
                .map(|i| &self.cov[i * self.n..(i + 1) * self.n])
                .collect();
            let mut m = s.serialize_map(Some(1))?;
            m.serialize_entry("cov", &rows)?;
            m.end()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalar_noise_scales_exactly_and_keeps_its_stream_word() {
        let n = Noise::scalar(0.2).unwrap();
        let mut w = [0.0];
        n.scale(&[1.7], &mut w);
        assert_eq!(w[0].to_bits(), (0.2 * 1.7f64).to_bits());
        assert_eq!(n.stream_word(), 0.2f64.to_bits());
        assert_eq!(serde_json::to_string(&n).unwrap(), "0.2");
        assert!(Noise::scalar(0.0).is_err());
        assert!(Noise::scalar(f64::NAN).is_err());
    }

    #[test]
    fn a_full_covariance_is_factored_and_checked() {
        let cov = [4.0, 1.2, 1.2, 1.0];
        let n = Noise::from_cov(&cov, 2).unwrap();
        assert!(!n.is_diagonal());
        let mut w = [0.0; 2];
        n.scale(&[1.0, 0.0], &mut w);
        assert_eq!(w[0], 2.0);
        assert!((w[1] - 0.6).abs() < 1e-15);
        let err = Noise::from_cov(&[1.0, 2.0, 2.0, 1.0], 2)
            .unwrap_err()
            .to_string();
        assert!(err.contains("not positive definite"), "{err}");
        let err = Noise::from_cov(&[1.0, 0.1, 0.2, 1.0], 2)
            .unwrap_err()
            .to_string();
        assert!(err.contains("not symmetric"), "{err}");
        assert_ne!(
            Noise::from_std(&[0.1, 0.2]).unwrap().stream_word(),
            Noise::from_std(&[0.2, 0.1]).unwrap().stream_word()
        );
    }
}
