//! Common random numbers (docs/ALGORITHMS.md#monte-carlo-protocol): run m of a
//! given (plant, sigma, x0 index) uses the same noise sequence for every
//! controller, derived only from (seed, plant, sigma, x0 index, m), so results
//! do not depend on threads or on which controllers are selected. The plant
//! enters by its noise id ([`Plant::noise_id`]): the same name and expression
//! give the same noise.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::problem::Plant;

/// SplitMix64 finaliser: a bijective mixer of 64-bit words.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The 64-bit stream key of one run.
pub fn stream_key(seed: u64, plant: &Plant, sigma: f64, x0_index: usize, run: u64) -> u64 {
    let plant_id = plant.noise_id();
    let mut h = mix(seed);
    for word in [plant_id, sigma.to_bits(), x0_index as u64, run] {
        h = mix(h ^ word);
    }
    h
}

/// Fills `out` with the noise `w_0..w_{T-1} ~ N(0, sigma^2)` of one run.
pub fn fill(seed: u64, plant: &Plant, sigma: f64, x0_index: usize, run: u64, out: &mut [f64]) {
    let mut rng = ChaCha8Rng::seed_from_u64(stream_key(seed, plant, sigma, x0_index, run));
    for w in out.iter_mut() {
        let z: f64 = StandardNormal.sample(&mut rng);
        *w = sigma * z;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let mut a = [0.0; 10];
        let mut b = [0.0; 10];
        fill(1, &Plant::sine(), 0.2, 3, 7, &mut a);
        fill(1, &Plant::sine(), 0.2, 3, 7, &mut b);
        assert_eq!(a, b);
        fill(1, &Plant::sine(), 0.2, 3, 8, &mut b);
        assert_ne!(a, b);
        fill(2, &Plant::sine(), 0.2, 3, 7, &mut b);
        assert_ne!(a, b);
        fill(1, &Plant::shifted_sine(), 0.2, 3, 7, &mut b);
        assert_ne!(a, b);
    }

    #[test]
    fn noise_has_the_requested_spread() {
        let mut w = vec![0.0; 20_000];
        fill(5, &Plant::shifted_sine(), 3.0, 0, 0, &mut w);
        let n = w.len() as f64;
        let mean = w.iter().sum::<f64>() / n;
        let var = w.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0);
        // 5 standard errors: mean se = 3/sqrt(n) ~ 0.021, var se ~ 9*sqrt(2/n) ~ 0.09
        assert!(mean.abs() < 0.11, "{mean}");
        assert!((var - 9.0).abs() < 0.45, "{var}");
    }
}
