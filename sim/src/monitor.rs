//! Divergence: a run past one of the scenario's bounds stops and says so. Decided from the
//! messages alone (state and reference), so the plant process and a log reader decide the same.

use rig_contract::msg::{PlantState, Reference};
use rig_contract::scenario::{Limits, PlantConfig, Scenario};

/// Watches states against the newest reference.
pub struct DivergenceMonitor {
    limits: Limits,
    kind: Kind,
    reference: Option<Reference>,
}

enum Kind {
    Quadrotor { position: bool },
    SingleAxis { axis: usize, name: &'static str },
    Example,
}

impl DivergenceMonitor {
    pub fn new(s: &Scenario) -> Self {
        let kind = match &s.plant {
            PlantConfig::Quadrotor(_) => Kind::Quadrotor { position: s.reference.is_position() },
            PlantConfig::SingleAxis(p) => Kind::SingleAxis { axis: p.axis.index(), name: p.axis.name() },
            PlantConfig::Example(_) => Kind::Example,
        };
        Self { limits: s.limits.clone(), kind, reference: None }
    }

    /// The newest reference sample.
    pub fn reference(&mut self, r: &Reference) {
        self.reference = Some(*r);
    }

    /// Why `s` is past a bound, if it is.
    pub fn check(&self, s: &PlantState) -> Option<String> {
        let all = s
            .position_m
            .iter()
            .chain(&s.velocity_m_s)
            .chain(&s.euler_rad)
            .chain(&s.body_rate_rad_s)
            .chain(&s.attitude_wxyz);
        if !all.clone().all(|v| v.is_finite()) {
            return Some("the state is no longer finite".into());
        }
        let l = &self.limits;
        match self.kind {
            Kind::Quadrotor { position } => {
                let [_, x, y, _] = s.attitude_wxyz;
                let tilt = (1.0 - 2.0 * (x * x + y * y)).clamp(-1.0, 1.0).acos().to_degrees();
                if tilt > l.max_tilt_deg {
                    return Some(format!("tilt {tilt:.1} deg is past limits.max_tilt_deg = {}", l.max_tilt_deg));
                }
                if let (true, Some(r)) = (position, &self.reference) {
                    let d = (0..3).map(|i| (s.position_m[i] - r.position_m[i]).powi(2)).sum::<f64>().sqrt();
                    if d > l.max_position_error_m {
                        return Some(format!(
                            "{d:.1} m from the reference is past limits.max_position_error_m = {}",
                            l.max_position_error_m
                        ));
                    }
                }
            }
            Kind::SingleAxis { axis, name } => {
                if let Some(r) = &self.reference {
                    let e = (s.euler_rad[axis] - r.euler_rad[axis]).abs();
                    if e > l.max_angle_error_rad {
                        return Some(format!(
                            "{name} error {e:.3} rad is past limits.max_angle_error_rad = {}",
                            l.max_angle_error_rad
                        ));
                    }
                }
            }
            Kind::Example => {
                if let Some(r) = &self.reference {
                    let e = (s.position_m[0] - r.position_m[0]).abs();
                    if e > l.max_scalar_error {
                        return Some(format!("error {e:.3} is past limits.max_scalar_error = {}", l.max_scalar_error));
                    }
                }
            }
        }
        None
    }
}
