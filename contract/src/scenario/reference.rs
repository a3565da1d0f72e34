//! `[reference]`: what the vehicle follows (a position trajectory, or an attitude or scalar step
//! for the models without a position loop), with its checks.

use serde::{Deserialize, Serialize};

use super::validate::Validator;

/// What the vehicle follows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ReferenceConfig {
    /// Hold one position.
    Hold {
        /// The position held, earth frame, z up.
        position_m: [f64; 3],
        /// Yaw held, rad.
        #[serde(default)]
        yaw_rad: f64,
    },
    /// Jump from `from_m` to `to_m` at `at_s`.
    Step {
        /// The position before the step, earth frame, z up.
        from_m: [f64; 3],
        /// The position from `at_s` on.
        to_m: [f64; 3],
        /// When the step happens, s of sim time.
        at_s: f64,
        /// Yaw held, rad.
        #[serde(default)]
        yaw_rad: f64,
    },
    /// Piecewise-constant positions; each point holds from its `at_s` on (the first at 0).
    Waypoints {
        /// The points, in time order.
        points: Vec<Waypoint>,
    },
    /// A horizontal circle starting at `center + (radius, 0, 0)`, counter-clockwise.
    Circle {
        /// The circle's centre, earth frame, z up.
        center_m: [f64; 3],
        /// Its radius.
        radius_m: f64,
        /// The time of one turn.
        period_s: f64,
        /// Yaw held, rad.
        #[serde(default)]
        yaw_rad: f64,
    },
    /// A horizontal figure-eight (Gerono lemniscate) of half-width `size_m`.
    FigureEight {
        /// The figure's centre, earth frame, z up.
        center_m: [f64; 3],
        /// Its half-width.
        size_m: f64,
        /// The time of one figure.
        period_s: f64,
        /// Yaw held, rad.
        #[serde(default)]
        yaw_rad: f64,
    },
    /// A direct attitude reference (no position loop): `[roll, pitch, yaw]` from `from_rad` to
    /// `to_rad` at `at_s`. For the single-axis model, or the 6-DOF plant flown on its inner loop
    /// with hover thrust.
    AttitudeStep {
        /// `[roll, pitch, yaw]` before the step.
        from_rad: [f64; 3],
        /// `[roll, pitch, yaw]` from `at_s` on.
        to_rad: [f64; 3],
        /// When the step happens, s of sim time.
        at_s: f64,
    },
    /// The example plant's scalar reference, from `from` to `to` at `at_s`.
    ScalarStep {
        /// The reference before the step, in the example plant's unit.
        from: f64,
        /// The reference from `at_s` on.
        to: f64,
        /// When the step happens, s of sim time.
        at_s: f64,
    },
}

impl ReferenceConfig {
    /// Whether this is a position reference (needs the position loop).
    pub fn is_position(&self) -> bool {
        !matches!(self, Self::AttitudeStep { .. } | Self::ScalarStep { .. })
    }
}

/// One point of `[reference.waypoints]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// From when it holds, s of sim time.
    pub at_s: f64,
    /// The position, earth frame, z up.
    pub position_m: [f64; 3],
    /// Yaw, rad.
    #[serde(default)]
    pub yaw_rad: f64,
}

impl ReferenceConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        match self {
            Self::Hold { position_m, yaw_rad } => {
                v.finite_all(position_m, "reference.hold.position_m");
                v.finite(*yaw_rad, "reference.hold.yaw_rad");
            }
            Self::Step { from_m, to_m, at_s, yaw_rad } => {
                v.finite_all(from_m, "reference.step.from_m");
                v.finite_all(to_m, "reference.step.to_m");
                check_start(*at_s, "reference.step.at_s", v);
                v.finite(*yaw_rad, "reference.step.yaw_rad");
            }
            Self::Waypoints { points } => check_waypoints(points, v),
            Self::Circle { center_m, radius_m, period_s, .. } => {
                v.finite_all(center_m, "reference.circle.center_m");
                v.positive(*radius_m, "reference.circle.radius_m");
                v.positive(*period_s, "reference.circle.period_s");
            }
            Self::FigureEight { center_m, size_m, period_s, .. } => {
                v.finite_all(center_m, "reference.figure_eight.center_m");
                v.positive(*size_m, "reference.figure_eight.size_m");
                v.positive(*period_s, "reference.figure_eight.period_s");
            }
            Self::AttitudeStep { from_rad, to_rad, at_s } => {
                v.finite_all(from_rad, "reference.attitude_step.from_rad");
                v.finite_all(to_rad, "reference.attitude_step.to_rad");
                check_start(*at_s, "reference.attitude_step.at_s", v);
            }
            Self::ScalarStep { from, to, at_s } => {
                v.finite(*from, "reference.scalar_step.from");
                v.finite(*to, "reference.scalar_step.to");
                check_start(*at_s, "reference.scalar_step.at_s", v);
            }
        }
    }
}

/// A step's time: finite and not before the start.
fn check_start(at_s: f64, path: &str, v: &mut Validator) {
    v.check(at_s.is_finite() && at_s >= 0.0, path, || format!("must be >= 0 (got {at_s})"));
}

fn check_waypoints(points: &[Waypoint], v: &mut Validator) {
    let path = "reference.waypoints.points";
    v.check(!points.is_empty(), path, || "needs at least one point".into());
    v.check(points.first().is_none_or(|p| p.at_s == 0.0), path, || "the first point holds from at_s = 0".into());
    v.check(points.windows(2).all(|w| w[1].at_s > w[0].at_s), path, || "at_s must increase".into());
    for (i, p) in points.iter().enumerate() {
        v.finite_all(&p.position_m, &format!("{path}.{i}.position_m"));
    }
}
