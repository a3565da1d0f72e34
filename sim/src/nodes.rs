//! The three nodes of a run: what the plant, the position loop and the attitude loop each do with
//! the messages they receive, independent of how those messages travel.
//!
//! `rig sim` composes them in one process on the explicit schedule; the rig's processes wrap each
//! in its bus and clock. The same code runs in both, which is what makes a lockstep run equal to
//! `rig sim` bit for bit.

use std::collections::VecDeque;

use attitude_ctl::AttitudeController;
use position_ctl::{PositionController, reference::Trajectory};
use rig_contract::msg::*;
use rig_contract::scenario::events::outgoing_weight;
use rig_contract::scenario::{ControllerStage, PlantConfig, Scenario};
use rig_contract::time::ns_to_s;
use rig_plant::Plant;
use rig_sensors::{SensorMessage, SensorSuite, models::TrueSample};

use crate::failsafe::{PlantFailsafe, Vehicle, WatchdogClock};

fn next(seq: &mut u64) -> u64 {
    let s = *seq;
    *seq += 1;
    s
}

/// A command waiting for its effect step.
#[derive(Debug, Clone, Copy)]
struct Pending<T> {
    effect_step: u64,
    source_state_step: u64,
    msg: T,
}

/// The plant: publishes states, holds commands until their effect step, integrates; and, with
/// `[sensors]`, samples the sensors on every step and runs the estimator.
pub struct PlantNode {
    pub plant: Plant,
    step_ns: u64,
    publish_every: u64,
    state_seq: u64,
    actuation_seq: u64,
    pending: VecDeque<Pending<RotorCommand>>,
    pub sensors: Option<SensorSuite>,
    /// Whether the loops fly on the estimate (`[sensors] feed_loops`).
    feed_loops: bool,
    /// Sensor messages delivered since the last [`PlantNode::take_sensor_messages`].
    sensor_out: Vec<SensorMessage>,
    sensor_mono_ns: u64,
    /// The watchdog on the commands and the failsafe it engages.
    pub failsafe: PlantFailsafe,
    /// `[battery]`: plant steps between two battery messages.
    battery_every: u64,
}

impl PlantNode {
    pub fn new(s: &Scenario) -> Self {
        let t = s.timing();
        Self {
            plant: Plant::new(s),
            step_ns: t.step_ns,
            publish_every: t.plant_period_ns / t.step_ns,
            state_seq: 0,
            actuation_seq: 0,
            pending: VecDeque::new(),
            sensors: SensorSuite::new(s),
            feed_loops: s.sensors.as_ref().is_some_and(|c| c.feed_loops),
            sensor_out: Vec::new(),
            sensor_mono_ns: 0,
            failsafe: PlantFailsafe::new(s),
            battery_every: s.battery.as_ref().map_or(u64::MAX, |b| b.period_ns() / t.step_ns),
        }
    }

    /// The state at plant step `k`, as the next message of the state topic (the true state).
    /// The sensors sample step `k` first, so the estimate of this step has what they delivered at `k`.
    pub fn publish_state(&mut self, k: u64, mono_time_ns: u64) -> PlantState {
        self.sensor_mono_ns = mono_time_ns;
        self.sense(k);
        let header = Header { seq: next(&mut self.state_seq), sim_time_ns: k * self.step_ns, mono_time_ns };
        let mut state = self.plant.state_msg(k, header);
        if self.failsafe.engaged() {
            state.flags |= state_flags::FAILSAFE;
        }
        state
    }

    /// The estimate that goes with `truth` (the state just published, with any flags the caller
    /// added), when the scenario has sensors.
    pub fn estimate_of(&self, truth: &PlantState) -> Option<PlantState> {
        self.sensors.as_ref().map(|s| s.estimate(truth))
    }

    /// The battery's state that goes with `truth` (the state just published), when the scenario
    /// has a pack and `truth`'s step is one of its samples: its header's times, its own sequence.
    pub fn battery_of(&self, truth: &PlantState) -> Option<BatteryState> {
        let b = self.plant.battery.as_ref().filter(|_| truth.step.is_multiple_of(self.battery_every))?;
        let max_rpm = match &self.plant.model {
            rig_plant::Model::Quadrotor(q) => q.params.rotor_max_rpm,
            _ => 0.0,
        };
        Some(BatteryState {
            header: Header { seq: truth.step / self.battery_every, ..truth.header },
            voltage_v: b.voltage_v(),
            open_circuit_v: b.open_circuit_v(),
            current_a: b.current_a(),
            power_w: b.power_w(),
            state_of_charge: b.state_of_charge(),
            consumed_mah: b.consumed_mah(),
            rotor_speed_fraction: b.speed_fraction(),
            rotor_limit_rpm: max_rpm * b.speed_fraction(),
            limited_mask: b.limited_mask(),
            _reserved: 0,
        })
    }

    /// What the loops read at this state: the estimate when the sensors feed them, else `truth`.
    pub fn loop_view(&self, truth: &PlantState, estimate: Option<&PlantState>) -> PlantState {
        match estimate {
            Some(e) if self.feed_loops => *e,
            _ => *truth,
        }
    }

    /// The sensor messages delivered since the last call, in delivery order.
    pub fn take_sensor_messages(&mut self, mut out: impl FnMut(&SensorMessage)) {
        for m in self.sensor_out.drain(..) {
            out(&m);
        }
    }

    fn sense(&mut self, k: u64) {
        let Some(suite) = &mut self.sensors else { return };
        let rig_plant::Model::Quadrotor(q) = &self.plant.model else { return };
        let truth = || TrueSample {
            body_rate_rad_s: q.body_rate_rad_s(),
            specific_force_body_m_s2: q.specific_force_body(),
            position_m: q.position_m(),
            yaw_rad: q.euler_rad()[2],
        };
        let out = &mut self.sensor_out;
        suite.sense(k, truth, self.sensor_mono_ns, |m| out.push(m));
    }

    /// Queues a command computed from the state of `source_state_step`, to take effect at
    /// `effect_step` (never before the current step).
    pub fn submit(&mut self, cmd: RotorCommand, source_state_step: u64, effect_step: u64) {
        self.pending.push_back(Pending { effect_step, source_state_step, msg: cmd });
    }

    /// Every queued command whose effect step is `k` or earlier takes effect now, in order (the
    /// last one wins). Returns the actuation record of each; `mono_time_ns` stamps them (and is the
    /// end of the sensor-to-actuator latency on the rig; 0 in `rig sim`, where latency is sim time).
    pub fn actuate(&mut self, k: u64, mono_time_ns: u64, mut out: impl FnMut(&Actuation)) {
        while let Some(p) = self.pending.front().copied() {
            if p.effect_step > k {
                break;
            }
            self.pending.pop_front();
            let took_effect = self.plant.apply(&p.msg, k).is_ok();
            if took_effect && self.failsafe.clock == WatchdogClock::Schedule {
                self.failsafe.command_arrived(k * self.step_ns, k * self.step_ns);
            }
            let latency_ns = if mono_time_ns > 0 && p.msg.source_state_mono_time_ns > 0 {
                mono_time_ns.saturating_sub(p.msg.source_state_mono_time_ns)
            } else {
                (k - p.source_state_step) * self.step_ns
            };
            out(&Actuation {
                header: Header { seq: next(&mut self.actuation_seq), sim_time_ns: k * self.step_ns, mono_time_ns },
                cmd_seq: p.msg.header.seq,
                source_state_step: p.source_state_step,
                effect_step: if took_effect { k } else { u64::MAX },
                latency_ns,
            });
        }
        if self.failsafe.clock == WatchdogClock::Schedule {
            self.failsafe.watch(k * self.step_ns, k * self.step_ns);
        }
        let vehicle = self.vehicle();
        if let Some(cmd) =
            self.failsafe.command(vehicle.as_ref(), k.is_multiple_of(self.publish_every), k * self.step_ns)
        {
            let _ = self.plant.apply(&cmd, k);
        }
    }

    /// The true state the failsafe flies on (`None` for the reduced models).
    fn vehicle(&self) -> Option<Vehicle> {
        let rig_plant::Model::Quadrotor(q) = &self.plant.model else { return None };
        Some(Vehicle {
            position_m: q.position_m(),
            velocity_m_s: q.velocity_m_s(),
            euler_rad: q.euler_rad(),
            body_rate_rad_s: q.body_rate_rad_s(),
        })
    }

    /// Integrates plant step `k` (the sensors sample it first, unless it is a publication step,
    /// where [`PlantNode::publish_state`] did). `mono_time_ns` stamps sensor messages.
    pub fn step(&mut self, k: u64) {
        if self.sensors.is_some() && !k.is_multiple_of(self.publish_every) {
            self.sense(k);
        }
        self.plant.step(k);
    }

    /// Stamps the sensor messages delivered from now on (realtime; 0 in `rig sim`).
    pub fn set_sensor_clock(&mut self, mono_time_ns: u64) {
        self.sensor_mono_ns = mono_time_ns;
    }

    pub fn step_ns(&self) -> u64 {
        self.step_ns
    }
}

/// A loop's controller changes on the timeline (`controller` events): the incoming controller
/// runs in shadow from its warm-up on, takes over at the switch, and the outgoing one keeps running
/// while the output crossfades (see `rig_contract::scenario::events`).
struct Stages<C> {
    /// Each coming controller, built when the loop is (never inside the loop), with its times.
    upcoming: VecDeque<(ControllerStage, C)>,
    /// Whether the front of `upcoming` has started its warm-up.
    warming: bool,
    outgoing: Option<(C, u64, u64)>,
}

impl<C> Stages<C> {
    /// The stages of `s` that change the attitude loop (`attitude`) or the position loop.
    fn new(s: &Scenario, attitude: bool, build: impl Fn(&Scenario) -> C) -> Self {
        let upcoming = s
            .controller_stages()
            .unwrap_or_default()
            .into_iter()
            .filter(|st| if attitude { st.attitude_changed } else { st.position_changed })
            .map(|st| {
                let c = build(&st.scenario);
                (st, c)
            })
            .collect();
        Self { upcoming, warming: false, outgoing: None }
    }

    /// Before a sample on a state of sim time `t_ns`: starts the shadow, makes the switch.
    fn advance(&mut self, t_ns: u64, active: &mut C) {
        let Some((next, _)) = self.upcoming.front() else { return };
        self.warming = t_ns >= next.warmup_from_ns;
        if t_ns >= next.at_ns {
            let (next, incoming) = self.upcoming.pop_front().expect("checked");
            let outgoing = std::mem::replace(active, incoming);
            self.outgoing = (next.blend_ns > 0).then_some((outgoing, next.at_ns, next.blend_ns));
            self.warming = self.upcoming.front().is_some_and(|(n, _)| t_ns >= n.warmup_from_ns);
        }
    }

    /// The incoming controller while it runs in shadow.
    fn shadow(&mut self) -> Option<&mut C> {
        if self.warming { self.upcoming.front_mut().map(|(_, c)| c) } else { None }
    }

    /// The outgoing controller and its weight at `t_ns`, while the crossfade lasts.
    fn outgoing_at(&mut self, t_ns: u64) -> Option<(&mut C, f64)> {
        let (_, at, blend) = self.outgoing.as_ref()?;
        let w = outgoing_weight(ns_to_s(t_ns.saturating_sub(*at)), ns_to_s(*blend));
        if w <= 0.0 {
            self.outgoing = None;
            return None;
        }
        self.outgoing.as_mut().map(|(c, _, _)| (c, w))
    }
}

fn blend(old: f64, new: f64, w_old: f64) -> f64 {
    w_old * old + (1.0 - w_old) * new
}

fn blend_axis(old: &AxisInternals, new: &mut AxisInternals, w_old: f64) {
    new.u = blend(old.u, new.u, w_old);
    new.u_applied = blend(old.u_applied, new.u_applied, w_old);
}

/// What one position-loop sample produces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionOut {
    pub reference: Reference,
    pub setpoint: AttitudeSetpoint,
    pub internals: PositionInternals,
}

/// The position loop: reference, law, setpoint.
pub struct PositionNode {
    ctl: PositionController,
    stages: Stages<PositionController>,
    /// The attitude reference of the last sample, while a crossfade makes its rate.
    prev_euler_ref: Option<[f64; 3]>,
    trajectory: Trajectory,
    dt_s: f64,
    setpoint_seq: u64,
    reference_seq: u64,
}

impl PositionNode {
    /// `None` when the scenario has no position loop.
    pub fn new(s: &Scenario) -> Option<Self> {
        let t = s.timing();
        Some(Self {
            ctl: PositionController::new(s)?,
            stages: Stages::new(s, false, |st| PositionController::new(st).expect("a stage keeps the position loop")),
            prev_euler_ref: None,
            trajectory: Trajectory::new(&s.reference),
            dt_s: ns_to_s(t.position_period_ns?),
            setpoint_seq: 0,
            reference_seq: 0,
        })
    }

    /// One sample on `state`, stamped with the state's sim time and `mono_time_ns`.
    pub fn run(&mut self, state: &PlantState, mono_time_ns: u64) -> PositionOut {
        let t_ns = state.header.sim_time_ns;
        let sample = self.trajectory.sample(ns_to_s(t_ns));
        self.stages.advance(t_ns, &mut self.ctl);
        let mut out = self.ctl.update(state, &sample, self.dt_s);
        if let Some(shadow) = self.stages.shadow() {
            shadow.update(state, &sample, self.dt_s);
        }
        if let Some((old, w)) = self.stages.outgoing_at(t_ns) {
            let o = old.update(state, &sample, self.dt_s);
            let sp = &mut out.setpoint;
            for i in 0..2 {
                sp.euler_ref_rad[i] = blend(o.setpoint.euler_ref_rad[i], sp.euler_ref_rad[i], w);
            }
            sp.thrust_vertical_n = blend(o.setpoint.thrust_vertical_n, sp.thrust_vertical_n, w);
            sp.flags |= o.setpoint.flags;
            // The blended reference's own backward difference, as each controller makes its own.
            if let Some(prev) = self.prev_euler_ref {
                sp.euler_rate_ref_rad_s = std::array::from_fn(|i| (sp.euler_ref_rad[i] - prev[i]) / self.dt_s);
            }
            for i in 0..3 {
                blend_axis(&o.internals[i], &mut out.internals[i], w);
            }
        }
        self.prev_euler_ref = Some(out.setpoint.euler_ref_rad);
        let reference = Reference {
            header: Header { seq: next(&mut self.reference_seq), sim_time_ns: t_ns, mono_time_ns },
            position_m: sample.position_m,
            velocity_m_s: sample.velocity_m_s,
            euler_rad: out.setpoint.euler_ref_rad,
        };
        let header = Header { seq: next(&mut self.setpoint_seq), sim_time_ns: t_ns, mono_time_ns };
        let setpoint = AttitudeSetpoint { header, source_state_seq: state.header.seq, ..out.setpoint };
        let internals = PositionInternals {
            header,
            source_state_seq: state.header.seq,
            x: out.internals[0],
            y: out.internals[1],
            z: out.internals[2],
        };
        PositionOut { reference, setpoint, internals }
    }
}

/// What one attitude-loop sample produces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeOut {
    pub command: RotorCommand,
    pub internals: AttitudeInternals,
    /// Without a position loop the attitude loop owns the reference: the setpoint it made (when
    /// it changed) and the reference sample.
    pub direct_setpoint: Option<AttitudeSetpoint>,
    pub direct_reference: Option<Reference>,
}

/// The attitude loop: the setpoint in effect, the law, the mixer.
pub struct AttitudeNode {
    ctl: AttitudeController,
    stages: Stages<AttitudeController>,
    /// `Some` when there is no position loop.
    direct: Option<Trajectory>,
    hover_thrust_n: f64,
    quadrotor: bool,
    dt_s: f64,
    setpoint: AttitudeSetpoint,
    pending: VecDeque<(u64, AttitudeSetpoint)>,
    command_seq: u64,
    setpoint_seq: u64,
    reference_seq: u64,
    last_direct: Option<[f64; 3]>,
}

impl AttitudeNode {
    pub fn new(s: &Scenario) -> Self {
        let n = s.nominal_or_thesis();
        let t = s.timing();
        Self {
            ctl: AttitudeController::new(s),
            stages: Stages::new(s, true, AttitudeController::new),
            direct: t.position_period_ns.is_none().then(|| Trajectory::new(&s.reference)),
            hover_thrust_n: n.mass_kg * n.gravity_m_s2,
            quadrotor: matches!(s.plant, PlantConfig::Quadrotor(_)),
            dt_s: ns_to_s(t.attitude_period_ns),
            // Until the first setpoint: level at hover thrust, as the contract asks of every
            // attitude loop (docs/contract.md section 5), so an external one can match it.
            setpoint: AttitudeSetpoint {
                header: Header { seq: NO_SEQ, ..Default::default() },
                source_state_seq: NO_SEQ,
                thrust_vertical_n: if matches!(s.plant, PlantConfig::Quadrotor(_)) {
                    n.mass_kg * n.gravity_m_s2
                } else {
                    0.0
                },
                ..Default::default()
            },
            pending: VecDeque::new(),
            command_seq: 0,
            setpoint_seq: 0,
            reference_seq: 0,
            last_direct: None,
        }
    }

    /// A setpoint from the position loop that becomes visible at plant step `effect_step`.
    pub fn offer_setpoint(&mut self, sp: AttitudeSetpoint, effect_step: u64) {
        self.pending.push_back((effect_step, sp));
    }

    /// The setpoint in effect.
    pub fn setpoint(&self) -> &AttitudeSetpoint {
        &self.setpoint
    }

    /// One sample on `state`, run at the state's own step.
    pub fn run(&mut self, state: &PlantState, mono_time_ns: u64) -> AttitudeOut {
        self.run_at(state, state.step, mono_time_ns)
    }

    /// One sample on `state` (perhaps an old one) run at plant step `now_step`, which decides
    /// which offered setpoints are visible.
    pub fn run_at(&mut self, state: &PlantState, now_step: u64, mono_time_ns: u64) -> AttitudeOut {
        while self.pending.front().is_some_and(|(e, _)| *e <= now_step) {
            self.setpoint = self.pending.pop_front().expect("checked").1;
        }
        let t_ns = state.header.sim_time_ns;
        let (mut direct_setpoint, mut direct_reference) = (None, None);
        if let Some(traj) = &self.direct {
            let sample = traj.sample(ns_to_s(t_ns));
            if self.last_direct != Some(sample.euler_rad) {
                self.last_direct = Some(sample.euler_rad);
                self.setpoint = AttitudeSetpoint {
                    header: Header { seq: next(&mut self.setpoint_seq), sim_time_ns: t_ns, mono_time_ns },
                    source_state_seq: state.header.seq,
                    euler_ref_rad: sample.euler_rad,
                    thrust_vertical_n: if self.quadrotor { self.hover_thrust_n } else { 0.0 },
                    ..Default::default()
                };
                direct_setpoint = Some(self.setpoint);
            }
            direct_reference = Some(Reference {
                header: Header { seq: next(&mut self.reference_seq), sim_time_ns: t_ns, mono_time_ns },
                position_m: sample.position_m,
                velocity_m_s: sample.velocity_m_s,
                euler_rad: sample.euler_rad,
            });
        }
        self.stages.advance(t_ns, &mut self.ctl);
        let mut out = self.ctl.update(state, &self.setpoint, self.dt_s);
        if let Some(shadow) = self.stages.shadow() {
            shadow.update(state, &self.setpoint, self.dt_s);
        }
        if let Some((old, w)) = self.stages.outgoing_at(t_ns) {
            let o = old.update(state, &self.setpoint, self.dt_s);
            out.wrench_demand = std::array::from_fn(|i| blend(o.wrench_demand[i], out.wrench_demand[i], w));
            for i in 0..3 {
                blend_axis(&o.internals[i], &mut out.internals[i], w);
            }
            self.ctl.remix(&mut out);
        }
        let header = Header { seq: next(&mut self.command_seq), sim_time_ns: t_ns, mono_time_ns };
        let command = RotorCommand {
            header,
            source_state_seq: state.header.seq,
            source_state_sim_time_ns: state.header.sim_time_ns,
            source_state_mono_time_ns: state.header.mono_time_ns,
            setpoint_seq: self.setpoint.header.seq,
            wrench_demand: out.wrench_demand,
            rotor_rpm_unclamped: out.rotor_rpm_unclamped,
            rotor_rpm: out.rotor_rpm,
            saturated_mask: out.saturated_mask,
            _reserved: 0,
        };
        let internals = AttitudeInternals {
            header,
            source_state_seq: state.header.seq,
            roll: out.internals[0],
            pitch: out.internals[1],
            yaw: out.internals[2],
            thrust_n: out.thrust_n,
            thrust_applied_n: out.thrust_applied_n,
        };
        AttitudeOut { command, internals, direct_setpoint, direct_reference }
    }
}
