//! The complementary filter: attitude from the gyro, pulled toward the accelerometer's gravity
//! direction (roll, pitch) and the position sensor's heading (yaw); position and velocity from
//! the accelerometer, pulled toward the position fixes.
//!
//! Attitude is Mahony's explicit complementary filter on the unit quaternion: with `a` the
//! measured specific force and `v` the estimated direction of the reference vector in the body
//! frame, the correction `e = a x v` enters as `omega = gyro - b + kp e` and the bias estimate as
//! `b' = -ki e` (`kp = 1 / attitude_time_constant_s`, `ki = kp / gyro_bias_time_constant_s`).
//!
//! The reference vector is where the difference between the two cases lies:
//! - IMU alone: gravity, `v = R^T e_z`. Right only when the vehicle does not accelerate; the
//!   correction is skipped while `| |a| - g |` exceeds the gate, and it pulls the estimate toward
//!   level during gentler accelerations (a quadrotor's accelerometer sees thrust along body z,
//!   not tilt).
//! - With a position sensor: the total specific force `g e_z + a_earth`, with the earth
//!   acceleration the position filter implies, `R a + c`, `c = w^2 (y - p)` its correction. The
//!   part the accelerometer already explains cancels, and tilt is corrected by the position
//!   innovation alone: a tilt error makes the inertial position drift from the fixes, and that
//!   drift turns the attitude back (velocity-aided attitude; stable for `kp < 2 w`).
//!
//! The translation is the second-order complementary filter `p' = v + 2w (y - p)`,
//! `v' = R a - g e_z + w^2 (y - p)` with `w = 1 / position_time_constant_s` (at most one per fix
//! period), each fix compared with the estimate of the step it measured, so a late fix corrects
//! the present without a lag error.

use std::collections::VecDeque;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rig_contract::msg::{ImuSample, PositionFix, sensor_flags};
use rig_contract::scenario::sensors::EstimatorConfig;

use rig_contract::angle::wrap;

/// How many past predictions are kept for late fixes (8 s at 1 kHz).
const HISTORY: usize = 8192;

#[derive(Debug, Clone)]
pub struct Estimator {
    kp: f64,
    ki: f64,
    gate_m_s2: f64,
    gravity_m_s2: f64,
    imu_dt_s: f64,
    heading_gain: f64,
    position_k1: f64,
    position_k2: f64,
    lowpass: Option<f64>,
    q: UnitQuaternion<f64>,
    gyro_bias: Vector3<f64>,
    rate: Vector3<f64>,
    p: Vector3<f64>,
    v: Vector3<f64>,
    /// The position filter's acceleration correction `w^2 (y - p)`, earth frame, and for how many
    /// more IMU samples it holds (one fix period: a dropped-out sensor stops correcting).
    accel_correction: Vector3<f64>,
    correction_samples_left: u32,
    samples_per_fix: u32,
    has_position: bool,
    w: f64,
    /// `(measured step, predicted position)`, oldest first.
    history: VecDeque<(u64, Vector3<f64>)>,
    /// Samples that corrected attitude with the accelerometer, and that skipped it (gate).
    pub accel_used: u64,
    pub accel_gated: u64,
}

impl Estimator {
    /// Aligned with the true initial state (as a flight controller aligns before take-off).
    /// `imu_period_s` and `fix_period_s` are the sensors' sample periods, when present.
    pub fn new(
        c: &EstimatorConfig,
        position_m: [f64; 3],
        velocity_m_s: [f64; 3],
        euler_rad: [f64; 3],
        gravity_m_s2: f64,
        imu_period_s: Option<f64>,
        fix_period_s: Option<f64>,
    ) -> Self {
        let kp = 1.0 / c.attitude_time_constant_s;
        let ki = c.gyro_bias_time_constant_s.filter(|t| *t > 0.0).map_or(0.0, |t| kp / t);
        let imu_dt_s = imu_period_s.unwrap_or(1e-3);
        let fix_dt = fix_period_s.unwrap_or(0.01);
        let w = (1.0 / c.position_time_constant_s).min(1.0 / fix_dt);
        Self {
            kp,
            ki,
            gate_m_s2: c.accel_gate_m_s2,
            gravity_m_s2,
            imu_dt_s,
            heading_gain: (fix_dt / c.heading_time_constant_s).min(1.0),
            position_k1: 2.0 * w * fix_dt,
            position_k2: w * w * fix_dt,
            lowpass: c.gyro_lowpass_hz.map(|f| {
                let tau = 1.0 / (std::f64::consts::TAU * f);
                imu_dt_s / (imu_dt_s + tau)
            }),
            q: UnitQuaternion::from_euler_angles(euler_rad[0], euler_rad[1], euler_rad[2]),
            gyro_bias: Vector3::zeros(),
            rate: Vector3::zeros(),
            p: Vector3::from(position_m),
            v: Vector3::from(velocity_m_s),
            accel_correction: Vector3::zeros(),
            correction_samples_left: 0,
            samples_per_fix: (fix_dt / imu_dt_s).round().max(1.0) as u32,
            has_position: fix_period_s.is_some(),
            w,
            history: VecDeque::new(),
            accel_used: 0,
            accel_gated: 0,
        }
    }

    /// One inertial sample: attitude, bias, rates, then the inertial prediction of position.
    pub fn imu(&mut self, s: &ImuSample) {
        let dt = self.imu_dt_s;
        let gyro = Vector3::from(s.gyro_rad_s);
        let accel = Vector3::from(s.accel_m_s2);
        let mut omega = gyro - self.gyro_bias;
        let norm = accel.norm();
        let reference = if self.has_position {
            if self.correction_samples_left > 0 {
                self.correction_samples_left -= 1;
                Some(accel + self.q.inverse_transform_vector(&self.accel_correction))
            } else {
                None
            }
        } else if (norm - self.gravity_m_s2).abs() <= self.gate_m_s2 {
            Some(self.q.inverse_transform_vector(&Vector3::z()))
        } else {
            None
        };
        match reference {
            Some(v) if norm > 1e-6 && v.norm() > 1e-6 => {
                let e = (accel / norm).cross(&v.normalize());
                omega += self.kp * e;
                self.gyro_bias -= self.ki * e * dt;
                self.accel_used += 1;
            }
            _ => self.accel_gated += 1,
        }
        let half = 0.5 * dt * omega;
        let dq = Quaternion::new(1.0, half.x, half.y, half.z);
        self.q = UnitQuaternion::new_normalize(self.q.into_inner() * dq);
        let rate = gyro - self.gyro_bias;
        self.rate = match self.lowpass {
            Some(alpha) => self.rate + alpha * (rate - self.rate),
            None => rate,
        };
        let a = self.q.transform_vector(&accel) - Vector3::new(0.0, 0.0, self.gravity_m_s2);
        self.p += self.v * dt + 0.5 * a * dt * dt;
        self.v += a * dt;
        self.remember(s.measured_step);
    }

    /// Without an IMU: constant-velocity prediction over one plant step.
    pub fn coast(&mut self, step: u64, h_s: f64) {
        self.p += self.v * h_s;
        self.remember(step);
    }

    fn remember(&mut self, step: u64) {
        if self.history.len() == HISTORY {
            self.history.pop_front();
        }
        self.history.push_back((step, self.p));
    }

    /// One position fix (and heading, when it has one).
    pub fn fix(&mut self, f: &PositionFix) {
        let then = self.history.iter().rev().find(|(k, _)| *k <= f.measured_step).map_or(self.p, |(_, p)| *p);
        let r = Vector3::from(f.position_m) - then;
        self.p += self.position_k1 * r;
        self.v += self.position_k2 * r;
        self.accel_correction = self.w * self.w * r;
        self.correction_samples_left = self.samples_per_fix;
        // The correction moves every remembered prediction alike, so the next fix compares
        // against estimates that already include this one.
        for (_, p) in &mut self.history {
            *p += self.position_k1 * r;
        }
        if f.flags & sensor_flags::HAS_HEADING != 0 {
            let yaw_err = wrap(f.yaw_rad - self.euler_rad()[2]);
            let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.heading_gain * yaw_err);
            self.q = turn * self.q;
        }
    }

    pub fn attitude_wxyz(&self) -> [f64; 4] {
        let q = self.q.quaternion();
        [q.w, q.i, q.j, q.k]
    }

    /// ZYX `[roll, pitch, yaw]`, as the plant computes them.
    pub fn euler_rad(&self) -> [f64; 3] {
        rig_contract::angle::euler_zyx(self.attitude_wxyz())
    }

    pub fn body_rate_rad_s(&self) -> [f64; 3] {
        self.rate.into()
    }

    pub fn position_m(&self) -> [f64; 3] {
        self.p.into()
    }

    pub fn velocity_m_s(&self) -> [f64; 3] {
        self.v.into()
    }

    pub fn gyro_bias_rad_s(&self) -> [f64; 3] {
        self.gyro_bias.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: f64 = 9.81;

    fn level(c: &EstimatorConfig, fix: Option<f64>) -> Estimator {
        Estimator::new(c, [0.0; 3], [0.0; 3], [0.0; 3], G, Some(1e-3), fix)
    }

    #[test]
    fn a_gyro_bias_is_learned_at_rest_and_the_attitude_stays_level() {
        let mut e = level(&EstimatorConfig::default(), None);
        let bias = [0.02, -0.015, 0.0];
        for n in 0..60_000u64 {
            let s =
                ImuSample { measured_step: 10 * n, gyro_rad_s: bias, accel_m_s2: [0.0, 0.0, G], ..Default::default() };
            e.imu(&s);
        }
        let b = e.gyro_bias_rad_s();
        assert!((b[0] - bias[0]).abs() < 0.002 && (b[1] - bias[1]).abs() < 0.002, "bias {b:?}");
        let [roll, pitch, _] = e.euler_rad();
        assert!(roll.abs() < 0.002 && pitch.abs() < 0.002, "{roll} {pitch}");
        // Without the accelerometer's correction the same bias would have tilted it by 1.2 rad.
        assert!(e.body_rate_rad_s()[0].abs() < 0.002);
    }

    #[test]
    fn late_fixes_of_a_steady_climb_leave_no_lag_error() {
        // Climbing at 1 m/s, level: the accelerometer reads g; fixes 100 Hz, each 50 ms late.
        let mut e = level(&EstimatorConfig::default(), Some(0.01));
        e.v = Vector3::new(0.0, 0.0, 0.5); // a wrong start, for the filter to correct
        let step_s = 1e-4;
        for n in 0..50_000u64 {
            let k = 10 * n;
            e.imu(&ImuSample { measured_step: k, accel_m_s2: [0.0, 0.0, G], ..Default::default() });
            let latency = 500;
            if k % 100 == 0 && k >= latency {
                let measured = k - latency;
                let f = PositionFix {
                    measured_step: measured,
                    position_m: [0.0, 0.0, measured as f64 * step_s],
                    ..Default::default()
                };
                e.fix(&f);
            }
        }
        let t = 49_999.0 * 10.0 * step_s;
        assert!((e.position_m()[2] - t).abs() < 1e-3, "z {} vs {t}", e.position_m()[2]);
        assert!((e.velocity_m_s()[2] - 1.0).abs() < 1e-3, "vz {}", e.velocity_m_s()[2]);
    }
}
