//! The attitude loop's logic: the inner laws of the thesis on roll, pitch and yaw, the mixer,
//! and the laws of the chapter 4.2 example plant.
//!
//! [`AttitudeController::update`] is a pure function of the state, the setpoint, the nominal
//! model and the sample time (plus a PID's integral): no IO and no clock. It returns the rotor
//! command fields and the internals of every axis.
//!
//! ```
//! use rig_contract::{scenario::Scenario, AttitudeSetpoint, PlantState};
//! let s = Scenario::from_toml(include_str!("../../scenarios/default.toml"), "default").unwrap();
//! let mut ctl = attitude_ctl::AttitudeController::new(&s);
//! let state = PlantState { euler_rad: [0.1, 0.0, 0.0], ..Default::default() };
//! let out = ctl.update(&state, &AttitudeSetpoint { thrust_vertical_n: 9.81, ..Default::default() }, 1e-3);
//! assert!(out.internals[0].u < 0.0); // rolled right: push back
//! ```

pub mod example;
pub mod law;
pub mod mixer;
pub mod plugin;

use example::ExampleLaw;
use law::AxisLaws;
use mixer::Mixer;
use plugin::AttitudeLaw;
use rig_contract::msg::{AttitudeSetpoint, AxisInternals, PlantState};
use rig_contract::scenario::{Axis, PlantConfig, Scenario};

/// What the controller flies: where the law's output goes.
#[derive(Debug, Clone, PartialEq)]
enum Target {
    /// All three axes, through the mixer.
    Quadrotor { mixer: Mixer },
    /// One axis of the single-axis model; its `u` goes out directly.
    SingleAxis(Axis),
    /// The example plant: its `u` goes out directly, in entry 0.
    Example,
}

/// One sample's result.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AttitudeOutput {
    /// `[u1, u2, u3, u4]` demanded.
    pub wrench_demand: [f64; 4],
    pub rotor_rpm_unclamped: [f64; 4],
    pub rotor_rpm: [f64; 4],
    pub saturated_mask: u32,
    /// `[roll, pitch, yaw]` internals (the example plant's in `[0]`).
    pub internals: [AxisInternals; 3],
    /// Collective after tilt compensation, and as the clamped rotors give it.
    pub thrust_n: f64,
    pub thrust_applied_n: f64,
}

/// The inner loop: one law (the thesis's per-axis laws, the example plant's or a plug-in's, all
/// behind [`AttitudeLaw`]) and where its output goes.
pub struct AttitudeController {
    law: Box<dyn AttitudeLaw>,
    /// `attitude.law`'s name, for `Debug` (a law need not implement it).
    law_name: &'static str,
    target: Target,
}

impl std::fmt::Debug for AttitudeController {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AttitudeController").field("law", &self.law_name).field("target", &self.target).finish()
    }
}

impl AttitudeController {
    /// Builds the laws of a validated scenario whose plugin law (if any) passed
    /// [`plugin::check`]; see [`AttitudeController::try_new`].
    pub fn new(s: &Scenario) -> Self {
        // Every entry point checks plugins when it loads a scenario: this cannot fail there.
        Self::try_new(s).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Builds the laws of a validated scenario; fails only for a plugin law that is not
    /// registered or refuses its parameters.
    pub fn try_new(s: &Scenario) -> Result<Self, String> {
        let plugin = plugin::build(s)?;
        let nominal = s.nominal_or_thesis();
        let target = match &s.plant {
            PlantConfig::Quadrotor(_) => Target::Quadrotor {
                mixer: Mixer {
                    thrust_coeff: nominal.thrust_coeff_n_per_rpm2,
                    torque_coeff: nominal.torque_coeff_nm_per_rpm2,
                    rotor_max_rpm: nominal.rotor_max_rpm,
                },
            },
            PlantConfig::SingleAxis(p) => Target::SingleAxis(p.axis),
            PlantConfig::Example(_) => Target::Example,
        };
        let law: Box<dyn AttitudeLaw> = match (&target, plugin) {
            (Target::Example, _) => Box::new(ExampleLaw::new(&s.attitude.law)),
            (_, Some(plugin)) => plugin,
            (Target::Quadrotor { .. }, None) => Box::new(AxisLaws::new(s, &[Axis::Roll, Axis::Pitch, Axis::Yaw])),
            (Target::SingleAxis(axis), None) => Box::new(AxisLaws::new(s, &[*axis])),
        };
        Ok(Self { law, law_name: s.attitude.law.name(), target })
    }

    /// One sample: the state it flies with, the setpoint in effect, the sample time in seconds.
    ///
    /// For the reduced plants the setpoint's `euler_ref_rad` carries the reference of the
    /// modelled coordinate (the example plant's scalar reference in entry 0).
    pub fn update(&mut self, state: &PlantState, sp: &AttitudeSetpoint, dt_s: f64) -> AttitudeOutput {
        let law = self.law.update(state, sp, dt_s);
        let u = law.torque_nm;
        let mut out = AttitudeOutput { internals: law.internals, ..Default::default() };
        match &self.target {
            Target::Quadrotor { mixer } => {
                // Collective: the vertical demand over the tilt, recomputed at this loop's rate.
                let tilt = (state.euler_rad[0].cos() * state.euler_rad[1].cos()).max(0.5);
                let thrust = sp.thrust_vertical_n / tilt;
                out.wrench_demand = [thrust, u[0], u[1], u[2]];
                let m = mixer.mix(out.wrench_demand);
                out.rotor_rpm_unclamped = m.rotor_rpm_unclamped;
                out.rotor_rpm = m.rotor_rpm;
                out.saturated_mask = m.saturated_mask;
                out.thrust_n = thrust;
                out.thrust_applied_n = m.wrench_applied[0];
                let mut dirs = [0i8; 3];
                for i in 0..3 {
                    let applied = m.wrench_applied[i + 1];
                    out.internals[i].u_applied = applied;
                    dirs[i] = if m.saturated_mask == 0 { 0 } else { (u[i] - applied).signum() as i8 };
                }
                self.law.saturation(dirs);
            }
            Target::SingleAxis(axis) => out.wrench_demand[axis.index() + 1] = u[axis.index()],
            Target::Example => out.wrench_demand[0] = u[0],
        }
        out
    }

    /// Recomputes the rotor speeds (and what they apply) of `out` from its `wrench_demand`, as
    /// [`AttitudeController::update`] does: for an output made by blending two controllers'.
    pub fn remix(&self, out: &mut AttitudeOutput) {
        let Target::Quadrotor { mixer } = &self.target else { return };
        let m = mixer.mix(out.wrench_demand);
        out.rotor_rpm_unclamped = m.rotor_rpm_unclamped;
        out.rotor_rpm = m.rotor_rpm;
        out.saturated_mask = m.saturated_mask;
        out.thrust_n = out.wrench_demand[0];
        out.thrust_applied_n = m.wrench_applied[0];
        for i in 0..3 {
            out.internals[i].u_applied = m.wrench_applied[i + 1];
        }
    }

    /// Clears every law's state (integrals).
    pub fn reset(&mut self) {
        self.law.reset();
    }
}
