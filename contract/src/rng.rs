//! Keyed random streams: a value depends on `(seed, stream, index)` only, never on call order.
//!
//! Each `(seed, stream)` pair is its own ChaCha8 stream (ChaCha's 64-bit stream id), and `index`
//! is a word position in it, so any sample of any stream can be drawn directly: two processes, or
//! a replay, that ask for the same key get the same number whatever else they drew before.

use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};

/// Stream ids in use, so no two consumers share one.
pub mod stream {
    /// Band-limited disturbance noise: `DISTURBANCE + channel index`.
    pub const DISTURBANCE: u64 = 0x100;
    /// Injected timing faults: `FAULTS + 64 * loop + 8 * kind + purpose` (see `rig_sim::faults`).
    pub const FAULTS: u64 = 0x200;
    /// CPU noise burst timing: `CPU_NOISE + 2 * burner index + purpose`.
    pub const CPU_NOISE: u64 = 0x400;
    /// Turbulence events: `TURBULENCE + 3 * event index + axis`.
    pub const TURBULENCE: u64 = 0x500;
    /// Sensor noise and bias walks: `SENSORS + purpose + axis` (see `rig_sensors::models`).
    pub const SENSORS: u64 = 0x600;
}

/// One uniform sample in `[0, 1)` of stream `stream` at position `index`.
pub fn uniform(seed: u64, stream: u64, index: u64) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng.set_word_pos(index as u128 * 2);
    // 53 random bits: every f64 in [0, 1) with spacing 2^-53.
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// One standard normal sample (Box-Muller on two keyed uniforms of `stream` at `2 index`, `2 index + 1`).
pub fn normal(seed: u64, stream: u64, index: u64) -> f64 {
    let u1 = uniform(seed, stream, 2 * index);
    let u2 = uniform(seed, stream, 2 * index + 1);
    (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// `N` standard normal samples at once: Box-Muller on `2N` consecutive words of `stream`, from
/// word `2N index` on. One generator for all of them (a sensor's axes of one sample), where
/// [`normal`] builds one per uniform.
pub fn normals<const N: usize>(seed: u64, stream: u64, index: u64) -> [f64; N] {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng.set_word_pos(index as u128 * 2 * N as u128 * 2);
    let mut u = || (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
    std::array::from_fn(|_| {
        let (u1, u2) = (u(), u());
        (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    })
}

/// One uniform sample in `[-1, 1)`.
pub fn symmetric(seed: u64, stream: u64, index: u64) -> f64 {
    2.0 * uniform(seed, stream, index) - 1.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keyed_not_ordered() {
        let a = uniform(7, 1, 1000);
        let _ = uniform(7, 1, 3);
        assert_eq!(a, uniform(7, 1, 1000));
        assert_ne!(a, uniform(7, 2, 1000));
        assert_ne!(a, uniform(8, 1, 1000));
        assert_ne!(a, uniform(7, 1, 1001));
    }

    #[test]
    fn batched_normals_are_keyed_and_standard() {
        assert_eq!(normals::<3>(5, 9, 17), normals::<3>(5, 9, 17));
        assert_ne!(normals::<3>(5, 9, 17), normals::<3>(5, 9, 18));
        let xs: Vec<f64> = (0..20_000).flat_map(|i| normals::<3>(1, 2, i)).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(mean.abs() < 0.02 && (var - 1.0).abs() < 0.03, "{mean} {var}");
    }

    #[test]
    fn roughly_uniform() {
        let n = 20_000;
        let mean: f64 = (0..n).map(|i| uniform(1, 0, i)).sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
        assert!((0..n).all(|i| (0.0..1.0).contains(&uniform(1, 0, i))));
    }
}
