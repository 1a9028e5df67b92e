//! Common random numbers (docs/ALGORITHMS.md#monte-carlo-protocol): run m of a
//! given (plant, sigma, x0 index) uses the same noise sequence for every
//! controller, derived only from (seed, plant, sigma, x0 index, m), so results
//! do not depend on threads or on which controllers are selected. The plant
//! enters by its noise id ([`Plant::noise_id`]): the same name and expression
//! give the same noise.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::problem::{Noise, Plant};
use crate::vector::MAX_STATES;

/// SplitMix64 finaliser: a bijective mixer of 64-bit words.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The 64-bit stream key of one run; the noise level enters by its
/// [`Noise::stream_word`] (a one-state level by its sigma's bits, as always).
pub fn stream_key(seed: u64, plant: &Plant, noise: &Noise, x0_index: usize, run: u64) -> u64 {
    let plant_id = plant.noise_id();
    let mut h = mix(seed);
    for word in [plant_id, noise.stream_word(), x0_index as u64, run] {
        h = mix(h ^ word);
    }
    h
}

/// Fills `out` with the noise `w_0, w_1, ... ~ N(0, Sigma)` of one run, n
/// numbers per step (`out.len()` a multiple of n): each step draws n
/// standard normal numbers `z` from the run's stream and takes `w = L z`
/// ([`Noise::scale`]; `sigma z` for one state).
pub fn fill(seed: u64, plant: &Plant, noise: &Noise, x0_index: usize, run: u64, out: &mut [f64]) {
    let n = noise.dims();
    let mut rng = ChaCha8Rng::seed_from_u64(stream_key(seed, plant, noise, x0_index, run));
    let mut z = [0.0; MAX_STATES];
    for w in out.chunks_exact_mut(n) {
        for zi in z[..n].iter_mut() {
            *zi = StandardNormal.sample(&mut rng);
        }
        noise.scale(&z[..n], w);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn level(sigma: f64) -> Noise {
        Noise::scalar(sigma).unwrap()
    }

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let mut a = [0.0; 10];
        let mut b = [0.0; 10];
        fill(1, &Plant::sine(), &level(0.2), 3, 7, &mut a);
        fill(1, &Plant::sine(), &level(0.2), 3, 7, &mut b);
        assert_eq!(a, b);
        fill(1, &Plant::sine(), &level(0.2), 3, 8, &mut b);
        assert_ne!(a, b);
        fill(2, &Plant::sine(), &level(0.2), 3, 7, &mut b);
        assert_ne!(a, b);
        fill(1, &Plant::shifted_sine(), &level(0.2), 3, 7, &mut b);
        assert_ne!(a, b);
    }

    #[test]
    fn vector_noise_has_the_requested_covariance() {
        let cov = [0.04, 0.018, 0.018, 0.09];
        let noise = Noise::from_cov(&cov, 2).unwrap();
        let plant = Plant::from_name("sine-pair").unwrap();
        let mut w = vec![0.0; 2 * 40_000];
        fill(3, &plant, &noise, 0, 0, &mut w);
        let n = (w.len() / 2) as f64;
        let (mut s00, mut s01, mut s11) = (0.0, 0.0, 0.0);
        for p in w.chunks_exact(2) {
            s00 += p[0] * p[0];
            s01 += p[0] * p[1];
            s11 += p[1] * p[1];
        }
        // 5 standard errors of each second moment (about sqrt(2/n) relative).
        assert!(
            (s00 / n - 0.04).abs() < 5.0 * 0.04 * (2.0 / n).sqrt(),
            "{}",
            s00 / n
        );
        assert!(
            (s11 / n - 0.09).abs() < 5.0 * 0.09 * (2.0 / n).sqrt(),
            "{}",
            s11 / n
        );
        assert!(
            (s01 / n - 0.018).abs() < 5.0 * 0.06 * (1.0 / n).sqrt(),
            "{}",
            s01 / n
        );
    }

    #[test]
    fn noise_has_the_requested_spread() {
        let mut w = vec![0.0; 20_000];
        fill(5, &Plant::shifted_sine(), &level(3.0), 0, 0, &mut w);
        let n = w.len() as f64;
        let mean = w.iter().sum::<f64>() / n;
        let var = w.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0);
        // 5 standard errors: mean se = 3/sqrt(n) ~ 0.021, var se ~ 9*sqrt(2/n) ~ 0.09
        assert!(mean.abs() < 0.11, "{mean}");
        assert!((var - 9.0).abs() < 0.45, "{var}");
    }
}
