//! `[disturbance]`: the bounded disturbances of the notes acting on the plant, each channel a
//! constant bias plus an optional varying part, with their checks.

use serde::{Deserialize, Serialize};

use super::Axis;
use super::validate::Validator;

/// Bounded disturbances: `d1` on the translational accelerations (earth frame), `d2` on the
/// angular accelerations, each `bias + varying(t)`. Absent channels are zero.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Disturbances {
    /// `d1`, m/s^2, per earth axis `x`, `y`, `z`.
    #[serde(default)]
    pub outer: Xyz<DisturbanceChannel>,
    /// `d2`, rad/s^2, per body axis `roll`, `pitch`, `yaw` (also the single-axis model's `d`).
    #[serde(default)]
    pub inner: Rpy<DisturbanceChannel>,
    /// `d` of the chapter 4.2 example plant.
    #[serde(default)]
    pub example: DisturbanceChannel,
}

/// Per earth axis.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Xyz<T> {
    #[serde(default)]
    pub x: T,
    #[serde(default)]
    pub y: T,
    #[serde(default)]
    pub z: T,
}

/// Per attitude axis.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rpy<T> {
    #[serde(default)]
    pub roll: T,
    #[serde(default)]
    pub pitch: T,
    #[serde(default)]
    pub yaw: T,
}

impl<T> Rpy<T> {
    pub fn get(&self, axis: Axis) -> &T {
        match axis {
            Axis::Roll => &self.roll,
            Axis::Pitch => &self.pitch,
            Axis::Yaw => &self.yaw,
        }
    }
}

/// One disturbance channel: `bias + varying(t)`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceChannel {
    /// Constant part (Table 7.1: 0.2 on d1, 1 on d2).
    #[serde(default)]
    pub bias: f64,
    /// Time-varying part; absent: none.
    #[serde(default)]
    pub varying: Option<Varying>,
}

/// The varying part of a disturbance: bounded by `amplitude` by construction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Varying {
    /// `amplitude sin(2 pi frequency_hz t + phase_rad)`.
    Sinusoid {
        /// Peak value, in the disturbance's unit (m/s^2 on d1, rad/s^2 on d2).
        amplitude: f64,
        /// Frequency, Hz.
        frequency_hz: f64,
        /// Phase at t = 0, rad.
        #[serde(default)]
        phase_rad: f64,
    },
    /// Seeded band-limited noise in `[-amplitude, amplitude]`: random knots every
    /// `1 / (2 bandwidth_hz)`, joined by smoothstep, so it has no energy to speak of above the
    /// bandwidth and never exceeds the bound.
    Noise {
        /// Bound, in the disturbance's unit (m/s^2 on d1, rad/s^2 on d2).
        amplitude: f64,
        /// Below this the noise has its energy, Hz (under half the plant's rate).
        bandwidth_hz: f64,
    },
}

impl Disturbances {
    /// `plant_period`: the plant's period, ns, when valid (noise must stay below half its rate).
    pub(crate) fn validate(&self, plant_period: Option<u64>, v: &mut Validator) {
        for (name, ch) in [
            ("outer.x", &self.outer.x),
            ("outer.y", &self.outer.y),
            ("outer.z", &self.outer.z),
            ("inner.roll", &self.inner.roll),
            ("inner.pitch", &self.inner.pitch),
            ("inner.yaw", &self.inner.yaw),
            ("example", &self.example),
        ] {
            ch.validate(&format!("disturbance.{name}"), plant_period, v);
        }
    }
}

impl DisturbanceChannel {
    fn validate(&self, p: &str, plant_period: Option<u64>, v: &mut Validator) {
        v.finite(self.bias, &format!("{p}.bias"));
        match &self.varying {
            Some(Varying::Sinusoid { amplitude, frequency_hz, phase_rad }) => {
                v.non_negative(*amplitude, &format!("{p}.varying.sinusoid.amplitude"));
                v.positive(*frequency_hz, &format!("{p}.varying.sinusoid.frequency_hz"));
                v.finite(*phase_rad, &format!("{p}.varying.sinusoid.phase_rad"));
            }
            Some(Varying::Noise { amplitude, bandwidth_hz }) => {
                v.non_negative(*amplitude, &format!("{p}.varying.noise.amplitude"));
                v.positive(*bandwidth_hz, &format!("{p}.varying.noise.bandwidth_hz"));
                if let Some(pp) = plant_period {
                    let nyquist = 0.5e9 / pp as f64;
                    v.check(*bandwidth_hz <= nyquist, &format!("{p}.varying.noise.bandwidth_hz"), || {
                        format!("must be <= {nyquist} Hz (half the plant rate)")
                    });
                }
            }
            None => {}
        }
    }
}
