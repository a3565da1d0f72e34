//! How far the estimator's state is from the truth (`[sensors]` runs): the error the loops fly on.

use std::collections::VecDeque;

use rig_contract::angle::wrap;
use rig_contract::msg::{ImuSample, PlantState, PositionFix, sensor_flags};
use serde::{Deserialize, Serialize};

/// Estimation error over a run: estimate minus truth, paired by the state's sequence number.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Estimation {
    /// Estimates paired with their true state.
    pub samples: u64,
    /// RMS per earth axis, m.
    pub position_rms_m: [f64; 3],
    pub velocity_rms_m_s: [f64; 3],
    /// RMS of roll, pitch, yaw errors (yaw wrapped), rad.
    pub attitude_rms_rad: [f64; 3],
    /// Largest absolute roll, pitch, yaw error, rad.
    pub attitude_max_rad: [f64; 3],
    pub rate_rms_rad_s: [f64; 3],
    pub imu_samples: u64,
    pub position_fixes: u64,
    /// Samples flagged stuck (any part).
    pub stuck_samples: u64,
}

#[derive(Debug, Clone, Default)]
pub struct EstimationBuilder {
    truths: VecDeque<PlantState>,
    estimates: VecDeque<PlantState>,
    n: u64,
    pos_sq: [f64; 3],
    vel_sq: [f64; 3],
    att_sq: [f64; 3],
    att_max: [f64; 3],
    rate_sq: [f64; 3],
    imu: u64,
    fixes: u64,
    stuck: u64,
}

fn push_bounded(q: &mut VecDeque<PlantState>, m: PlantState) {
    if q.len() == 256 {
        q.pop_front();
    }
    q.push_back(m);
}

impl EstimationBuilder {
    /// A true state; paired with its estimate whichever of the two arrives first (a recorder
    /// drains the two topics one after the other).
    pub fn truth(&mut self, m: &PlantState) {
        if let Some(i) = self.estimates.iter().position(|e| e.header.seq == m.header.seq) {
            let e = self.estimates.remove(i).expect("found");
            self.pair(m, &e);
            return;
        }
        push_bounded(&mut self.truths, *m);
    }

    pub fn estimate(&mut self, e: &PlantState) {
        if let Some(i) = self.truths.iter().position(|t| t.header.seq == e.header.seq) {
            let t = self.truths.remove(i).expect("found");
            self.pair(&t, e);
            return;
        }
        push_bounded(&mut self.estimates, *e);
    }

    fn pair(&mut self, t: &PlantState, e: &PlantState) {
        self.n += 1;
        for a in 0..3 {
            self.pos_sq[a] += (e.position_m[a] - t.position_m[a]).powi(2);
            self.vel_sq[a] += (e.velocity_m_s[a] - t.velocity_m_s[a]).powi(2);
            let d = wrap(e.euler_rad[a] - t.euler_rad[a]);
            self.att_sq[a] += d * d;
            self.att_max[a] = self.att_max[a].max(d.abs());
            self.rate_sq[a] += (e.body_rate_rad_s[a] - t.body_rate_rad_s[a]).powi(2);
        }
    }

    pub fn imu(&mut self, s: &ImuSample) {
        self.imu += 1;
        self.stuck += u64::from(s.flags & (sensor_flags::GYRO_STUCK | sensor_flags::ACCEL_STUCK) != 0);
    }

    pub fn fix(&mut self, f: &PositionFix) {
        self.fixes += 1;
        self.stuck += u64::from(f.flags & sensor_flags::POSITION_STUCK != 0);
    }

    pub fn finish(&self) -> Estimation {
        let rms = |sq: [f64; 3]| sq.map(|s| if self.n > 0 { (s / self.n as f64).sqrt() } else { 0.0 });
        Estimation {
            samples: self.n,
            position_rms_m: rms(self.pos_sq),
            velocity_rms_m_s: rms(self.vel_sq),
            attitude_rms_rad: rms(self.att_sq),
            attitude_max_rad: self.att_max,
            rate_rms_rad_s: rms(self.rate_sq),
            imu_samples: self.imu,
            position_fixes: self.fixes,
            stuck_samples: self.stuck,
        }
    }
}
