//! Reference trajectories: pure functions of time.

use rig_contract::scenario::ReferenceConfig;
use std::f64::consts::TAU;

/// One sample of the reference.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefSample {
    pub position_m: [f64; 3],
    pub velocity_m_s: [f64; 3],
    /// `[roll, pitch, yaw]`: only yaw for position references; all three for a direct attitude
    /// reference; the example plant's scalar in entry 0.
    pub euler_rad: [f64; 3],
}

/// A reference from the scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory(ReferenceConfig);

impl Trajectory {
    pub fn new(cfg: &ReferenceConfig) -> Self {
        Self(cfg.clone())
    }

    /// Whether the position loop follows it.
    pub fn is_position(&self) -> bool {
        self.0.is_position()
    }

    /// The reference at `t_s`.
    pub fn sample(&self, t_s: f64) -> RefSample {
        let mut r = RefSample::default();
        match &self.0 {
            ReferenceConfig::Hold { position_m, yaw_rad } => {
                r.position_m = *position_m;
                r.euler_rad[2] = *yaw_rad;
            }
            ReferenceConfig::Step { from_m, to_m, at_s, yaw_rad } => {
                r.position_m = if t_s >= *at_s { *to_m } else { *from_m };
                r.euler_rad[2] = *yaw_rad;
            }
            ReferenceConfig::Waypoints { points } => {
                let p = points.iter().rev().find(|p| t_s >= p.at_s).unwrap_or(&points[0]);
                r.position_m = p.position_m;
                r.euler_rad[2] = p.yaw_rad;
            }
            ReferenceConfig::Circle { center_m, radius_m, period_s, yaw_rad } => {
                let w = TAU / period_s;
                let (s, c) = (w * t_s).sin_cos();
                r.position_m = [center_m[0] + radius_m * c, center_m[1] + radius_m * s, center_m[2]];
                r.velocity_m_s = [-radius_m * w * s, radius_m * w * c, 0.0];
                r.euler_rad[2] = *yaw_rad;
            }
            ReferenceConfig::FigureEight { center_m, size_m, period_s, yaw_rad } => {
                // Gerono lemniscate: x = a sin(wt), y = a sin(wt) cos(wt).
                let w = TAU / period_s;
                let (s, c) = (w * t_s).sin_cos();
                r.position_m = [center_m[0] + size_m * s, center_m[1] + size_m * s * c, center_m[2]];
                r.velocity_m_s = [size_m * w * c, size_m * w * (c * c - s * s), 0.0];
                r.euler_rad[2] = *yaw_rad;
            }
            ReferenceConfig::AttitudeStep { from_rad, to_rad, at_s } => {
                r.euler_rad = if t_s >= *at_s { *to_rad } else { *from_rad };
            }
            ReferenceConfig::ScalarStep { from, to, at_s } => {
                r.euler_rad[0] = if t_s >= *at_s { *to } else { *from };
                r.position_m[0] = r.euler_rad[0];
            }
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circle_velocity_is_the_derivative() {
        let t = Trajectory::new(&ReferenceConfig::Circle {
            center_m: [0.0, 0.0, 10.0],
            radius_m: 2.0,
            period_s: 8.0,
            yaw_rad: 0.0,
        });
        let (a, b) = (t.sample(1.0), t.sample(1.0 + 1e-6));
        for i in 0..3 {
            assert!(((b.position_m[i] - a.position_m[i]) / 1e-6 - a.velocity_m_s[i]).abs() < 1e-5);
        }
    }

    #[test]
    fn figure_eight_velocity_is_the_derivative() {
        let t = Trajectory::new(&ReferenceConfig::FigureEight {
            center_m: [0.0, 0.0, 10.0],
            size_m: 2.0,
            period_s: 10.0,
            yaw_rad: 0.0,
        });
        let (a, b) = (t.sample(2.3), t.sample(2.3 + 1e-6));
        for i in 0..3 {
            assert!(((b.position_m[i] - a.position_m[i]) / 1e-6 - a.velocity_m_s[i]).abs() < 1e-5);
        }
    }

    #[test]
    fn step_switches_at_its_time() {
        let t = Trajectory::new(&ReferenceConfig::Step {
            from_m: [0.0; 3],
            to_m: [0.5, 0.0, 0.0],
            at_s: 1.0,
            yaw_rad: 0.0,
        });
        assert_eq!(t.sample(0.999).position_m[0], 0.0);
        assert_eq!(t.sample(1.0).position_m[0], 0.5);
    }
}
