//! Per-axis inner laws. Each is a pure function of the axis state, its reference, the nominal
//! model and the sample time; the only state is a PID's integral.

pub mod pid;
pub mod smc;

pub use pid::AxisPid;
pub use smc::Smc;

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
