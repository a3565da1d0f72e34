//! Per-axis inner laws, and the thesis's laws on the axes a plant models as one [`AttitudeLaw`].
//! Each is a pure function of the axis state, its reference, the nominal model and the sample
//! time; the only state is a PID's integral.

pub mod pid;
pub mod smc;

pub use pid::AxisPid;
pub use smc::Smc;

use rig_contract::msg::{AttitudeSetpoint, AxisInternals, PlantState};
use rig_contract::scenario::{AttitudeLawConfig, Axis, ErrorRate, Scenario};

use crate::plugin::{AttitudeLaw, LawOutput};

/// What a law sees of one axis, all in SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisInput {
    pub angle_rad: f64,
    pub rate_rad_s: f64,
    pub angle_ref_rad: f64,
    pub rate_ref_rad_s: f64,
}

/// The nominal model of one axis: `rate_dot = arm u / inertia` (eq 4.20; arm = 1 for yaw).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisModel {
    pub inertia_kg_m2: f64,
    pub arm_m: f64,
}

/// One sample of a law: its output and the internals users plot.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisStep {
    /// `angle - reference`, rad.
    pub e: f64,
    /// The error rate the law used, rad/s.
    pub e_dot: f64,
    /// Sliding surface `a e + e_dot` (0 for PID).
    pub s: f64,
    /// Output (N for roll and pitch, N m for yaw).
    pub u: f64,
}

/// One axis's law, chosen by the scenario.
#[derive(Debug, Clone, PartialEq)]
pub enum AxisLaw {
    Pid(AxisPid),
    Smc(Smc),
}

impl AxisLaw {
    /// The law `cfg` names on `axis`; `None` for a law that is not per axis (the example
    /// plant's, a plug-in) or gains without this axis.
    pub fn new(cfg: &AttitudeLawConfig, axis: Axis, m: AxisModel) -> Option<Self> {
        Some(match cfg {
            AttitudeLawConfig::Pid(g) => Self::Pid(AxisPid::new(g.get(axis)?)),
            AttitudeLawConfig::SignExact(g) => Self::Smc(Smc::sign_exact(g.get(axis)?, m)),
            AttitudeLawConfig::SignRobust(g) => Self::Smc(Smc::sign_robust(g.get(axis)?)),
            AttitudeLawConfig::Sat(g) => Self::Smc(Smc::sat(g.get(axis)?, m)),
            AttitudeLawConfig::SatRobust(g) => Self::Smc(Smc::sat_robust(g.get(axis)?)),
            AttitudeLawConfig::Approx(g) => Self::Smc(Smc::approx(g.get(axis)?)),
            AttitudeLawConfig::Mixed(g) => Self::Smc(Smc::mixed(g.get(axis)?)),
            AttitudeLawConfig::Ch7(g) => Self::Smc(Smc::ch7(g.get(axis)?)),
            AttitudeLawConfig::ExampleSign(_) | AttitudeLawConfig::ExamplePid(_) | AttitudeLawConfig::Plugin(_) => {
                return None;
            }
        })
    }

    /// One sample.
    pub fn update(&mut self, x: &AxisInput, e_dot: f64, dt_s: f64) -> AxisStep {
        match self {
            Self::Pid(p) => p.update(x, dt_s),
            Self::Smc(s) => s.update(x, e_dot),
        }
    }

    /// Feeds back how the output was limited downstream: `+1` clamped from above, `-1` from
    /// below, `0` not at all (anti-windup).
    pub fn set_saturation(&mut self, direction: i8) {
        if let Self::Pid(p) = self {
            p.set_saturation(direction);
        }
    }

    /// Clears the law's state.
    pub fn reset(&mut self) {
        if let Self::Pid(p) = self {
            p.reset();
        }
    }
}

/// The scenario's per-axis law on each axis it flies (roll, pitch, yaw; `None` on an axis the
/// plant does not model): the thesis's laws, behind the interface a plug-in law implements.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisLaws {
    axes: [Option<AxisLaw>; 3],
    error_rate: ErrorRate,
}

impl AxisLaws {
    /// The law of a validated scenario on `flown` (all three for the quadrotor, one for the
    /// single-axis model), with the nominal model's inertia and arm.
    pub fn new(s: &Scenario, flown: &[Axis]) -> Self {
        let nominal = s.nominal_or_thesis();
        let build = |axis: Axis| {
            let m = AxisModel {
                inertia_kg_m2: nominal.inertia_kg_m2[axis.index()],
                arm_m: if axis == Axis::Yaw { 1.0 } else { nominal.arm_m },
            };
            AxisLaw::new(&s.attitude.law, axis, m)
        };
        let mut axes = [None, None, None];
        for &axis in flown {
            axes[axis.index()] = build(axis);
        }
        Self { axes, error_rate: s.attitude.error_rate }
    }
}

impl AttitudeLaw for AxisLaws {
    fn update(&mut self, state: &PlantState, sp: &AttitudeSetpoint, dt_s: f64) -> LawOutput {
        let mut out = LawOutput::default();
        for (i, law) in self.axes.iter_mut().enumerate() {
            let Some(law) = law else { continue };
            let x = AxisInput {
                angle_rad: state.euler_rad[i],
                rate_rad_s: state.body_rate_rad_s[i],
                angle_ref_rad: sp.euler_ref_rad[i],
                rate_ref_rad_s: sp.euler_rate_ref_rad_s[i],
            };
            let e_dot = match self.error_rate {
                ErrorRate::BodyRate => x.rate_rad_s,
                ErrorRate::RateError => x.rate_rad_s - x.rate_ref_rad_s,
            };
            let step = law.update(&x, e_dot, dt_s);
            out.torque_nm[i] = step.u;
            out.internals[i] = AxisInternals { e: step.e, e_dot: step.e_dot, s: step.s, u: step.u, u_applied: step.u };
        }
        out
    }

    fn saturation(&mut self, direction: [i8; 3]) {
        for (law, d) in self.axes.iter_mut().zip(direction) {
            if let Some(law) = law {
                law.set_saturation(d);
            }
        }
    }

    fn reset(&mut self) {
        for law in self.axes.iter_mut().flatten() {
            law.reset();
        }
    }
}
