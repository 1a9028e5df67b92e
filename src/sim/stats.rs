//! Streaming statistics: running mean and standard error (Welford), and a
//! log-spaced histogram of wall times for medians and percentiles in O(1)
//! memory.

use serde::Serialize;

/// Running mean and variance (Welford's algorithm): numerically stable and
/// order-dependent only in rounding, so feeding it in a fixed order gives
/// bit-identical results.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Welford {
    n: u64,
    mean: f64,
    m2: f64,
}

impl Welford {
    /// Adds one sample.
    #[inline]
    pub fn push(&mut self, x: f64) {
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
    }

    /// Samples so far.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// Sample mean (NaN with no samples).
    pub fn mean(&self) -> f64 {
        if self.n == 0 {
            f64::NAN
        } else {
            self.mean
        }
    }

    /// Unbiased sample variance (NaN with fewer than two samples).
    pub fn variance(&self) -> f64 {
        if self.n < 2 {
            f64::NAN
        } else {
            self.m2 / (self.n - 1) as f64
        }
    }

    /// Standard error of the mean, `sqrt(variance / n)`.
    pub fn stderr(&self) -> f64 {
        (self.variance() / self.n as f64).sqrt()
    }
}

/// Bins per factor of ten: 0.5 % relative resolution.
const BINS_PER_DECADE: f64 = 460.0;
/// Smallest time resolved (1 ns) and decades covered (1 ns .. 100 s).
const T_MIN: f64 = 1e-9;
const DECADES: f64 = 11.0;

/// Histogram of durations on a log scale (1 ns to 100 s, 0.5 % bins).
#[derive(Clone, Debug, PartialEq)]
pub struct TimeHistogram {
    bins: Vec<u64>,
    total: u64,
}

impl Default for TimeHistogram {
    fn default() -> Self {
        TimeHistogram {
            bins: vec![0; (BINS_PER_DECADE * DECADES) as usize + 1],
            total: 0,
        }
    }
}

impl TimeHistogram {
    /// Adds one duration in seconds (clamped into the covered range).
    pub fn push(&mut self, seconds: f64) {
        let pos = if seconds > T_MIN {
            ((seconds / T_MIN).log10() * BINS_PER_DECADE) as usize
        } else {
            0
        };
        let last = self.bins.len() - 1;
        self.bins[pos.min(last)] += 1;
        self.total += 1;
    }

    /// Adds another histogram's counts.
    pub fn merge(&mut self, other: &TimeHistogram) {
        for (a, b) in self.bins.iter_mut().zip(&other.bins) {
            *a += b;
        }
        self.total += other.total;
    }

    /// Number of durations recorded.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// The q-quantile (0..=1) in seconds, at the geometric centre of its
    /// bin (within 0.25 %); `None` when empty.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        if self.total == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &c) in self.bins.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Some(T_MIN * 10f64.powf((i as f64 + 0.5) / BINS_PER_DECADE));
            }
        }
        None
    }
}

/// Median and 90th percentile of a controller's per-step wall time.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StepTime {
    pub median: f64,
    pub p90: f64,
}

impl StepTime {
    /// From a histogram; `None` when it is empty.
    pub fn of(h: &TimeHistogram) -> Option<StepTime> {
        Some(StepTime {
            median: h.quantile(0.5)?,
            p90: h.quantile(0.9)?,
        })
    }
}

/// Median of a slice (sorts a copy); NaN when empty.
pub fn median(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn welford_matches_two_pass() {
        let xs: Vec<f64> = (0..1000)
            .map(|i| ((i * 37) % 101) as f64 * 0.1 + 1e6)
            .collect();
        let mut w = Welford::default();
        xs.iter().for_each(|&x| w.push(x));
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (xs.len() - 1) as f64;
        assert!((w.mean() - mean).abs() < 1e-9);
        assert!((w.variance() - var).abs() < 1e-9 * var);
        assert!((w.stderr() - (var / 1000.0).sqrt()).abs() < 1e-12);
        assert!(Welford::default().mean().is_nan());
    }

    #[test]
    fn histogram_quantiles_are_within_the_bin_resolution() {
        let mut h = TimeHistogram::default();
        for i in 1..=1000 {
            h.push(i as f64 * 1e-6);
        }
        let m = h.quantile(0.5).unwrap();
        assert!((m / 500e-6 - 1.0).abs() < 0.006, "{m}");
        let p90 = h.quantile(0.9).unwrap();
        assert!((p90 / 900e-6 - 1.0).abs() < 0.006, "{p90}");
        let mut other = TimeHistogram::default();
        other.push(1.0);
        h.merge(&other);
        assert_eq!(h.count(), 1001);
        assert!(TimeHistogram::default().quantile(0.5).is_none());
    }

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }
}

/// Counts of closed-loop steps with an event: a bound on a control active
/// (the applied control on a finite bound), a state constraint violated by
/// the state the step leads to. Integers, so sums over runs do not depend
/// on their order or the thread count.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct StepCounts {
    /// Closed-loop steps.
    pub steps: u64,
    /// Steps whose applied control was on a finite bound.
    pub bound_active: u64,
    /// Per state constraint: steps whose successor `x_{k+1}` violates it.
    pub violations: [u64; crate::problem::MAX_CONSTRAINTS],
}

impl StepCounts {
    /// Adds another count to this one.
    pub fn add(&mut self, o: &StepCounts) {
        self.steps += o.steps;
        self.bound_active += o.bound_active;
        for (v, w) in self.violations.iter_mut().zip(&o.violations) {
            *v += w;
        }
    }

    /// The violation frequency of constraint `j` (0 without steps).
    pub fn violation_frequency(&self, j: usize) -> f64 {
        if self.steps == 0 {
            0.0
        } else {
            self.violations[j] as f64 / self.steps as f64
        }
    }

    /// The share of steps with a bound active (0 without steps).
    pub fn active_share(&self) -> f64 {
        if self.steps == 0 {
            0.0
        } else {
            self.bound_active as f64 / self.steps as f64
        }
    }
}

/// The Wilson score interval at 95 % of a frequency `k / n` (0 to 1 without
/// trials): honest at 0 and 1, where the normal approximation is not.
pub fn wilson95(k: u64, n: u64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959963984540054_f64;
    let (n, p) = (n as f64, k as f64 / n as f64);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    // At k = 0 (k = n) the lower (upper) end is 0 (1) exactly; the formula
    // gives it up to rounding.
    let lo = if k == 0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let hi = if k as f64 == n {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    (lo, hi)
}

#[cfg(test)]
mod count_tests {
    use super::*;

    #[test]
    fn wilson_interval_contains_the_frequency_and_is_honest_at_zero() {
        let (lo, hi) = wilson95(5, 100);
        assert!(lo < 0.05 && 0.05 < hi, "({lo}, {hi})");
        // The textbook values for 5 of 100: 0.0215 and 0.1118.
        assert!((lo - 0.0215).abs() < 1e-3 && (hi - 0.1118).abs() < 1e-3);
        let (lo, hi) = wilson95(0, 100);
        assert_eq!(lo, 0.0);
        assert!(hi > 0.03 && hi < 0.04, "{hi}");
        let (lo, hi) = wilson95(100, 100);
        assert_eq!(hi, 1.0);
        assert!(lo > 0.96 && lo < 0.97, "{lo}");
    }
}
