//! `[sensors]`: what the loops measure instead of the true state. Off unless the scenario has the
//! section; every noise is seeded (`seed`, default the scenario's).
//!
//! ```toml
//! [sensors]
//! feed_loops = true                  # the loops read the estimate (false: truth, sensors only logged)
//!
//! [sensors.imu]                      # gyro and accelerometer, one sample clock
//! rate_hz = 1000
//! latency_s = 0.0005
//! gyro = { noise_std_rad_s = 0.003, bias_rad_s = [0.002, -0.001, 0.0], bias_walk_rad_s_per_sqrt_s = 0.0002 }
//! accel = { noise_std_m_s2 = 0.05, bias_walk_m_s2_per_sqrt_s = 0.002 }
//!
//! [sensors.position]                 # motion capture: 100 Hz, 5 ms, 0.5 mm, with heading
//! preset = "mocap"
//!
//! [sensors.estimator]                # the complementary filter (see `rig_sensors`)
//! attitude_time_constant_s = 1.0
//! ```
//!
//! Each sensor samples the true state at a plant step and delivers the sample `latency_s` later
//! (both whole plant steps). Noise is white per sample; a bias starts at its given value and
//! walks by `bias_walk * sqrt(dt) * N(0, 1)` per sample. The checks of each part sit beside it.

use serde::{Deserialize, Serialize};

use super::validate::Validator;
use crate::time::period_ns;

/// The section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorsConfig {
    /// Seed of the sensors' noise (default: the scenario's seed).
    #[serde(default)]
    pub seed: Option<u64>,
    /// The loops read the estimator's state (default). `false`: they read the true state and the
    /// sensors and the estimate are only recorded (to see the estimator's error without its effect).
    #[serde(default = "super::yes")]
    pub feed_loops: bool,
    /// Gyro and accelerometer. Absent: the estimate's attitude and rates are the true ones.
    #[serde(default)]
    pub imu: Option<ImuConfig>,
    /// Position sensor. Absent: the estimate's position and velocity are the true ones.
    #[serde(default)]
    pub position: Option<PositionSensorConfig>,
    #[serde(default)]
    pub estimator: EstimatorConfig,
}

/// An inertial measurement unit: one sample clock for both parts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuConfig {
    /// Samples per second (default 1000); its period is a whole number of plant steps.
    #[serde(default = "default_imu_rate")]
    pub rate_hz: u32,
    /// From measurement to delivery, s (default 0); a whole number of plant steps.
    #[serde(default)]
    pub latency_s: f64,
    #[serde(default)]
    pub gyro: GyroConfig,
    #[serde(default)]
    pub accel: AccelConfig,
}

fn default_imu_rate() -> u32 {
    1000
}

/// Gyro errors, per body axis.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GyroConfig {
    /// Standard deviation of each sample's white noise, rad/s.
    #[serde(default)]
    pub noise_std_rad_s: f64,
    /// Bias at the start, rad/s.
    #[serde(default)]
    pub bias_rad_s: [f64; 3],
    /// Bias random walk, rad/s per sqrt(s).
    #[serde(default)]
    pub bias_walk_rad_s_per_sqrt_s: f64,
}

/// Accelerometer errors, per body axis.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccelConfig {
    /// Standard deviation of each sample's white noise, m/s^2.
    #[serde(default)]
    pub noise_std_m_s2: f64,
    /// Bias at the start, m/s^2.
    #[serde(default)]
    pub bias_m_s2: [f64; 3],
    /// Bias random walk, m/s^2 per sqrt(s).
    #[serde(default)]
    pub bias_walk_m_s2_per_sqrt_s: f64,
}

/// What kind of position sensor: the defaults of every field not given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PositionPreset {
    /// Motion capture: 100 Hz, 5 ms latency, 0.5 mm noise, heading with 2 mrad noise, no drift.
    #[default]
    Mocap,
    /// Single-frequency GPS: 10 Hz, 100 ms latency, 0.3 m horizontal and 0.6 m vertical noise,
    /// a position bias walking 0.02 m per sqrt(s), no heading.
    Gps,
}

/// A position sensor (and, for motion capture, heading).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionSensorConfig {
    /// The sensor whose figures are the defaults of the fields below.
    #[serde(default)]
    pub preset: PositionPreset,
    /// Fixes per second (default: the preset's); its period is a whole number of plant steps.
    #[serde(default)]
    pub rate_hz: Option<u32>,
    /// From measurement to delivery, s (default: the preset's); a whole number of plant steps.
    #[serde(default)]
    pub latency_s: Option<f64>,
    /// Per earth axis, m.
    #[serde(default)]
    pub noise_std_m: Option<[f64; 3]>,
    /// Position bias random walk, m per sqrt(s).
    #[serde(default)]
    pub bias_walk_m_per_sqrt_s: Option<f64>,
    /// Heading noise, rad; `heading = false` for none.
    #[serde(default)]
    pub heading_noise_std_rad: Option<f64>,
    /// Whether fixes carry a heading (default: motion capture yes, GPS no).
    #[serde(default)]
    pub heading: Option<bool>,
}

/// A position sensor with every default filled in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionSensor {
    pub rate_hz: u32,
    pub latency_s: f64,
    pub noise_std_m: [f64; 3],
    pub bias_walk_m_per_sqrt_s: f64,
    /// `Some(noise)` when fixes carry a heading.
    pub heading_noise_std_rad: Option<f64>,
}

impl PositionSensorConfig {
    /// The preset's values under the given ones.
    pub fn resolved(&self) -> PositionSensor {
        let (rate, latency, noise, walk, heading) = match self.preset {
            PositionPreset::Mocap => (100, 0.005, [0.0005; 3], 0.0, Some(0.002)),
            PositionPreset::Gps => (10, 0.1, [0.3, 0.3, 0.6], 0.02, None),
        };
        let heading = match self.heading {
            Some(false) => None,
            Some(true) => Some(self.heading_noise_std_rad.or(heading).unwrap_or(0.0)),
            None => heading.map(|h| self.heading_noise_std_rad.unwrap_or(h)),
        };
        PositionSensor {
            rate_hz: self.rate_hz.unwrap_or(rate),
            latency_s: self.latency_s.unwrap_or(latency),
            noise_std_m: self.noise_std_m.unwrap_or(noise),
            bias_walk_m_per_sqrt_s: self.bias_walk_m_per_sqrt_s.unwrap_or(walk),
            heading_noise_std_rad: heading,
        }
    }
}

/// The complementary filter's tuning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorConfig {
    /// How fast the accelerometer's gravity direction pulls roll and pitch, s (Mahony's
    /// `kp = 1 / tau`; default 1). Shorter trusts the accelerometer more, which is wrong while
    /// the vehicle accelerates.
    #[serde(default = "default_attitude_tau")]
    pub attitude_time_constant_s: f64,
    /// Gyro bias estimation, s (Mahony's `ki = kp / tau_b`; default 10). Absent or 0: none.
    #[serde(default = "default_bias_tau")]
    pub gyro_bias_time_constant_s: Option<f64>,
    /// Skip the accelerometer correction while `| |a| - g |` exceeds this, m/s^2 (default 2).
    #[serde(default = "default_accel_gate")]
    pub accel_gate_m_s2: f64,
    /// How fast a heading fix pulls yaw, s (default 0.5).
    #[serde(default = "default_heading_tau")]
    pub heading_time_constant_s: f64,
    /// How fast position fixes pull the inertial position and velocity, s (default 0.3).
    #[serde(default = "default_position_tau")]
    pub position_time_constant_s: f64,
    /// First-order low-pass on the rates handed to the loops, Hz (absent: none).
    #[serde(default)]
    pub gyro_lowpass_hz: Option<f64>,
}

fn default_attitude_tau() -> f64 {
    1.0
}
fn default_bias_tau() -> Option<f64> {
    Some(10.0)
}
fn default_accel_gate() -> f64 {
    2.0
}
fn default_heading_tau() -> f64 {
    0.5
}
fn default_position_tau() -> f64 {
    0.3
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            attitude_time_constant_s: default_attitude_tau(),
            gyro_bias_time_constant_s: default_bias_tau(),
            accel_gate_m_s2: default_accel_gate(),
            heading_time_constant_s: default_heading_tau(),
            position_time_constant_s: default_position_tau(),
            gyro_lowpass_hz: None,
        }
    }
}

impl SensorsConfig {
    /// `step_ns`: the plant step, which every sample period and latency is a whole number of.
    pub(crate) fn validate(&self, step_ns: u64, v: &mut Validator) {
        if let Some(imu) = &self.imu {
            imu.validate(step_ns, v);
        }
        if let Some(p) = &self.position {
            p.validate(step_ns, v);
        }
        self.estimator.validate(v);
    }
}

impl ImuConfig {
    fn validate(&self, step_ns: u64, v: &mut Validator) {
        check_sample_rate(self.rate_hz, "sensors.imu.rate_hz", step_ns, v);
        check_whole_steps(self.latency_s, "sensors.imu.latency_s", step_ns, v);
        let g = &self.gyro;
        v.non_negative(g.noise_std_rad_s, "sensors.imu.gyro.noise_std_rad_s");
        v.finite_all(&g.bias_rad_s, "sensors.imu.gyro.bias_rad_s");
        v.non_negative(g.bias_walk_rad_s_per_sqrt_s, "sensors.imu.gyro.bias_walk_rad_s_per_sqrt_s");
        let a = &self.accel;
        v.non_negative(a.noise_std_m_s2, "sensors.imu.accel.noise_std_m_s2");
        v.finite_all(&a.bias_m_s2, "sensors.imu.accel.bias_m_s2");
        v.non_negative(a.bias_walk_m_s2_per_sqrt_s, "sensors.imu.accel.bias_walk_m_s2_per_sqrt_s");
    }
}

impl PositionSensorConfig {
    /// Checks the values the sensor will use: the given ones over the preset's.
    fn validate(&self, step_ns: u64, v: &mut Validator) {
        let r = self.resolved();
        check_sample_rate(r.rate_hz, "sensors.position.rate_hz", step_ns, v);
        check_whole_steps(r.latency_s, "sensors.position.latency_s", step_ns, v);
        v.non_negative_all(&r.noise_std_m, "sensors.position.noise_std_m");
        v.non_negative(r.bias_walk_m_per_sqrt_s, "sensors.position.bias_walk_m_per_sqrt_s");
        if let Some(h) = r.heading_noise_std_rad {
            v.non_negative(h, "sensors.position.heading_noise_std_rad");
        }
    }
}

impl EstimatorConfig {
    fn validate(&self, v: &mut Validator) {
        v.positive(self.attitude_time_constant_s, "sensors.estimator.attitude_time_constant_s");
        if let Some(b) = self.gyro_bias_time_constant_s {
            v.non_negative(b, "sensors.estimator.gyro_bias_time_constant_s");
        }
        v.positive(self.accel_gate_m_s2, "sensors.estimator.accel_gate_m_s2");
        v.positive(self.heading_time_constant_s, "sensors.estimator.heading_time_constant_s");
        v.positive(self.position_time_constant_s, "sensors.estimator.position_time_constant_s");
        if let Some(f) = self.gyro_lowpass_hz {
            v.positive(f, "sensors.estimator.gyro_lowpass_hz");
        }
    }
}

/// A sample period: a whole number of plant steps (a sensor samples the state at a step).
fn check_sample_rate(hz: u32, path: &str, step_ns: u64, v: &mut Validator) {
    match period_ns(hz) {
        Some(p) if step_ns > 0 && p % step_ns == 0 => {}
        _ => v.fail(path, format!("{hz} Hz: the sample period must be a whole number of plant steps ({step_ns} ns)")),
    }
}

/// A latency: non-negative and a whole number of plant steps (delivered at a step).
fn check_whole_steps(seconds: f64, path: &str, step_ns: u64, v: &mut Validator) {
    v.non_negative(seconds, path);
    let ns = seconds * 1e9;
    if step_ns > 0
        && seconds.is_finite()
        && seconds >= 0.0
        && (ns / step_ns as f64 - (ns / step_ns as f64).round()).abs() > 1e-6
    {
        v.fail(path, format!("must be a whole number of plant steps ({step_ns} ns)"));
    }
}
