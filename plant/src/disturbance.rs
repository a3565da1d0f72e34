//! Bounded disturbances `bias + varying(t)`, reproducible from the seed.
//!
//! Each channel is a pure function of time (and the seed): the plant samples it at the start of
//! every integration step and holds it over the step, like its inputs, so a value never depends
//! on the order in which anything was called.

use rig_contract::rng;
use rig_contract::scenario::{DisturbanceChannel, Varying};
use rig_contract::time::ns_to_s;

/// One evaluated channel.
#[derive(Debug, Clone)]
pub struct Disturbance {
    bias: f64,
    kind: Kind,
}

#[derive(Debug, Clone)]
enum Kind {
    None,
    Sinusoid { amplitude: f64, omega_rad_s: f64, phase_rad: f64 },
    Noise { amplitude: f64, knot_s: f64, seed: u64, stream: u64, cache: Option<(u64, f64, f64)> },
}

impl Disturbance {
    /// A channel from the scenario; `stream` keys its random numbers (one per channel).
    pub fn new(cfg: &DisturbanceChannel, seed: u64, stream: u64) -> Self {
        let kind = match &cfg.varying {
            None => Kind::None,
            Some(Varying::Sinusoid { amplitude, frequency_hz, phase_rad }) => Kind::Sinusoid {
                amplitude: *amplitude,
                omega_rad_s: 2.0 * std::f64::consts::PI * frequency_hz,
                phase_rad: *phase_rad,
            },
            Some(Varying::Noise { amplitude, bandwidth_hz }) => Kind::Noise {
                amplitude: *amplitude,
                knot_s: 0.5 / bandwidth_hz,
                seed,
                stream: rng::stream::DISTURBANCE + stream,
                cache: None,
            },
        };
        Self { bias: cfg.bias, kind }
    }

    /// A constant channel.
    pub fn constant(bias: f64) -> Self {
        Self { bias, kind: Kind::None }
    }

    /// The value at `t_ns`.
    pub fn at(&mut self, t_ns: u64) -> f64 {
        self.bias
            + match &mut self.kind {
                Kind::None => 0.0,
                Kind::Sinusoid { amplitude, omega_rad_s, phase_rad } => {
                    *amplitude * (*omega_rad_s * ns_to_s(t_ns) + *phase_rad).sin()
                }
                Kind::Noise { amplitude, knot_s, seed, stream, cache } => {
                    let u = ns_to_s(t_ns) / *knot_s;
                    let knot = u.floor() as u64;
                    let (v0, v1) = match *cache {
                        Some((k, v0, v1)) if k == knot => (v0, v1),
                        _ => {
                            let v = (rng::symmetric(*seed, *stream, knot), rng::symmetric(*seed, *stream, knot + 1));
                            *cache = Some((knot, v.0, v.1));
                            v
                        }
                    };
                    let f = u - knot as f64;
                    let smooth = f * f * (3.0 - 2.0 * f);
                    *amplitude * (v0 + (v1 - v0) * smooth)
                }
            }
    }

    /// Whether the channel is zero at all times (lets the plant skip it).
    pub fn is_zero(&self) -> bool {
        self.bias == 0.0 && matches!(self.kind, Kind::None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noise(amplitude: f64, bandwidth_hz: f64) -> DisturbanceChannel {
        DisturbanceChannel { bias: 0.2, varying: Some(Varying::Noise { amplitude, bandwidth_hz }) }
    }

    #[test]
    fn noise_is_bounded_and_reproducible() {
        let mut a = Disturbance::new(&noise(0.5, 2.0), 42, 0);
        let mut b = Disturbance::new(&noise(0.5, 2.0), 42, 0);
        let xs: Vec<f64> = (0..100_000u64).map(|k| a.at(k * 100_000)).collect();
        // Evaluated in another order, the values are the same.
        for k in (0..100_000u64).rev().step_by(97) {
            assert_eq!(b.at(k * 100_000), xs[k as usize]);
        }
        assert!(xs.iter().all(|x| (x - 0.2).abs() <= 0.5));
        let spread = xs.iter().cloned().fold(f64::MIN, f64::max) - xs.iter().cloned().fold(f64::MAX, f64::min);
        assert!(spread > 0.5, "noise should use its range, spread {spread}");
        let mut c = Disturbance::new(&noise(0.5, 2.0), 43, 0);
        assert!((0..1000u64).any(|k| c.at(k * 1_000_000) != xs[k as usize * 10]));
    }

    #[test]
    fn sinusoid_value() {
        let cfg = DisturbanceChannel {
            bias: 1.0,
            varying: Some(Varying::Sinusoid { amplitude: 0.5, frequency_hz: 1.0, phase_rad: 0.0 }),
        };
        let mut d = Disturbance::new(&cfg, 0, 0);
        assert!((d.at(250_000_000) - 1.5).abs() < 1e-12);
        assert!((d.at(0) - 1.0).abs() < 1e-12);
    }
}
