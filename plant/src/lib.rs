//! The plant: the quadrotor of the notes and the reduced models of the thesis, as a library.
//!
//! [`Plant`] wraps the three kinds behind one interface the simulation and the plant process
//! share: take the newest rotor command ([`Plant::apply`], zero-order hold), advance one fixed
//! RK4 step ([`Plant::step`]), describe the state as a [`PlantState`] message.
//!
//! ```
//! use rig_contract::scenario::Scenario;
//! let scenario = Scenario::from_toml(include_str!("../../scenarios/default.toml"), "default").unwrap();
//! let mut plant = rig_plant::Plant::new(&scenario);
//! plant.step(0);
//! assert!(plant.state_msg(1, Default::default()).position_m[2] > 9.9);
//! ```

pub mod battery;
pub mod disturbance;
pub mod events;
pub mod quadrotor;
pub mod reduced;
pub mod rk4;

use nalgebra::SVector;
use rig_contract::msg::{Header, NO_SEQ, PlantState, RotorCommand, state_flags};
use rig_contract::scenario::{Axis, PlantConfig, Scenario};
use rig_contract::time::ns_to_s;

use disturbance::Disturbance;
use quadrotor::{QuadInputs, Quadrotor};
use reduced::{Example, SingleAxis};

/// Which model, with its state.
#[allow(clippy::large_enum_variant)] // one per run, stepped 10^4 times a second: no indirection
#[derive(Debug, Clone)]
pub enum Model {
    /// The 6-DOF quadrotor.
    Quadrotor(Quadrotor),
    /// The single-axis design model, on one attitude axis.
    SingleAxis(SingleAxis, Axis),
    /// The chapter 4.2 example plant.
    Example(Example),
}

/// A command that was refused because it held a non-finite value.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("rotor command {seq} holds a non-finite value; the last good command is held")]
pub struct RejectedCommand {
    /// Its sequence number.
    pub seq: u64,
}

/// A plant with its disturbances and the command in effect.
#[derive(Debug, Clone)]
pub struct Plant {
    /// The model and its state.
    pub model: Model,
    step_ns: u64,
    /// `d1` on x, y, z; `d2` on roll, pitch, yaw; the example plant's `d`.
    disturbances: [Disturbance; 7],
    any_disturbance: bool,
    command: Option<RotorCommand>,
    command_effect_step: u64,
    rotor_cmd_rpm: [f64; 4],
    rejected_since_state: bool,
    rejected_total: u64,
    /// `[[events]]`: rotor efficiency, gusts, turbulence.
    pub timeline: events::Timeline,
    /// `[battery]` (quadrotor only): the pack whose voltage bounds the rotors' speed.
    pub battery: Option<battery::Battery>,
}

impl Plant {
    /// The plant of a validated scenario, at its initial state.
    pub fn new(s: &Scenario) -> Self {
        let d = &s.disturbance;
        let disturbances: [Disturbance; 7] =
            [&d.outer.x, &d.outer.y, &d.outer.z, &d.inner.roll, &d.inner.pitch, &d.inner.yaw, &d.example]
                .iter()
                .enumerate()
                .map(|(i, c)| Disturbance::new(c, s.seed, i as u64))
                .collect::<Vec<_>>()
                .try_into()
                .expect("seven channels");
        let model = match &s.plant {
            PlantConfig::Quadrotor(q) => Model::Quadrotor(Quadrotor::new(q)),
            PlantConfig::SingleAxis(p) => Model::SingleAxis(
                SingleAxis {
                    inertia_kg_m2: p.inertia_kg_m2,
                    arm_m: p.arm_m,
                    x: SVector::<f64, 2>::new(p.initial_angle_rad, p.initial_rate_rad_s),
                },
                p.axis,
            ),
            PlantConfig::Example(p) => Model::Example(Example { a1: p.a1, a2: p.a2, x: p.initial_x }),
        };
        let rotor_cmd_rpm = match &model {
            Model::Quadrotor(q) => q.rotor_rpm(),
            _ => [0.0; 4],
        };
        let any_disturbance = disturbances.iter().any(|d: &Disturbance| !d.is_zero());
        Self {
            model,
            step_ns: s.plant.timing().step_ns,
            disturbances,
            any_disturbance,
            command: None,
            command_effect_step: 0,
            rotor_cmd_rpm,
            rejected_since_state: false,
            rejected_total: 0,
            timeline: events::Timeline::new(&s.events, s.seed),
            battery: s
                .battery
                .as_ref()
                .filter(|_| matches!(s.plant, PlantConfig::Quadrotor(_)))
                .map(battery::Battery::new),
        }
    }

    /// Makes `cmd` the command in effect from plant step `step` on (zero-order hold). A command
    /// with a non-finite value is refused: the last good one stays in effect, and the refusal is
    /// counted and flagged in the next state.
    pub fn apply(&mut self, cmd: &RotorCommand, step: u64) -> Result<(), RejectedCommand> {
        let finite = cmd.rotor_rpm.iter().chain(&cmd.wrench_demand).all(|v| v.is_finite());
        if !finite {
            self.rejected_since_state = true;
            self.rejected_total += 1;
            return Err(RejectedCommand { seq: cmd.header.seq });
        }
        if let Model::Quadrotor(q) = &mut self.model {
            // The plant's own clamp: the physics feels the forces of the clamped speeds.
            let max = q.params.rotor_max_rpm;
            self.rotor_cmd_rpm = cmd.rotor_rpm.map(|w| w.clamp(0.0, max));
            q.set_rotor_speeds_if_instant(self.rotor_cmd_rpm);
        }
        self.command = Some(*cmd);
        self.command_effect_step = step;
        Ok(())
    }

    /// Integrates plant step `step`, from `step * h` to `(step + 1) * h`.
    pub fn step(&mut self, step: u64) {
        let t_ns = step * self.step_ns;
        let h_s = ns_to_s(self.step_ns);
        let mut d = [0.0; 7];
        if self.any_disturbance {
            for (v, ch) in d.iter_mut().zip(self.disturbances.iter_mut()) {
                *v = ch.at(t_ns);
            }
        }
        let wrench = self.command.map_or([0.0; 4], |c| c.wrench_demand);
        match &mut self.model {
            Model::Quadrotor(q) => {
                let (rotor_efficiency, extra) =
                    if self.timeline.is_empty() { ([1.0; 4], [0.0; 3]) } else { self.timeline.at(t_ns, step, h_s) };
                let mut rotor_cmd_rpm = self.rotor_cmd_rpm;
                if let Some(b) = &mut self.battery {
                    // The sagged pack bounds the speeds; the rotors draw their power over the step.
                    rotor_cmd_rpm = b.limit(rotor_cmd_rpm, q.params.rotor_max_rpm);
                    q.set_rotor_speeds_if_instant(rotor_cmd_rpm);
                    b.draw(battery::shaft_power_w(q.params.torque_coeff, q.rotor_rpm(), rotor_efficiency), h_s);
                }
                let inputs = QuadInputs {
                    rotor_cmd_rpm,
                    d1_m_s2: [d[0] + extra[0], d[1] + extra[1], d[2] + extra[2]],
                    d2_rad_s2: [d[3], d[4], d[5]],
                    rotor_efficiency,
                };
                q.step(&inputs, h_s);
            }
            Model::SingleAxis(m, axis) => m.step(wrench[axis.index() + 1], d[3 + axis.index()], h_s),
            Model::Example(m) => m.step(wrench[0], d[6], h_s),
        }
    }

    /// The state as a message, for plant step `step`. Clears the rejected-input flag.
    pub fn state_msg(&mut self, step: u64, header: Header) -> PlantState {
        let mut msg = PlantState { header, step, cmd_seq: NO_SEQ, ..Default::default() };
        if let Some(c) = &self.command {
            msg.cmd_seq = c.header.seq;
            msg.cmd_effect_step = self.command_effect_step;
            if c.saturated_mask != 0 {
                msg.flags |= state_flags::ROTOR_SATURATED;
            }
        }
        if std::mem::take(&mut self.rejected_since_state) {
            msg.flags |= state_flags::INPUT_REJECTED;
        }
        match &self.model {
            Model::Quadrotor(q) => {
                msg.position_m = q.position_m();
                msg.velocity_m_s = q.velocity_m_s();
                msg.euler_rad = q.euler_rad();
                msg.body_rate_rad_s = q.body_rate_rad_s();
                msg.attitude_wxyz = q.attitude_wxyz();
                msg.rotor_rpm = q.rotor_rpm();
                if q.on_ground() {
                    msg.flags |= state_flags::ON_GROUND;
                }
            }
            Model::SingleAxis(m, axis) => {
                msg.euler_rad[axis.index()] = m.x[0];
                msg.body_rate_rad_s[axis.index()] = m.x[1];
                let half = 0.5 * m.x[0];
                msg.attitude_wxyz = [half.cos(), 0.0, 0.0, 0.0];
                msg.attitude_wxyz[axis.index() + 1] = half.sin();
            }
            Model::Example(m) => {
                msg.position_m[0] = m.x;
                msg.attitude_wxyz = [1.0, 0.0, 0.0, 0.0];
            }
        }
        msg
    }

    /// Commands refused so far.
    pub fn rejected_commands(&self) -> u64 {
        self.rejected_total
    }

    /// Whether every state variable is finite.
    pub fn is_finite(&self) -> bool {
        match &self.model {
            Model::Quadrotor(q) => q.is_finite(),
            Model::SingleAxis(m, _) => m.x.iter().all(|v| v.is_finite()),
            Model::Example(m) => m.x.is_finite(),
        }
    }

    /// Tilt of the 6-DOF vehicle, rad (`None` for the reduced models).
    pub fn tilt_rad(&self) -> Option<f64> {
        match &self.model {
            Model::Quadrotor(q) => Some(q.tilt_rad()),
            _ => None,
        }
    }
}
