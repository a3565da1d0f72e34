//! The deterministic in-process simulation: the plant and the laws flown together on an
//! explicit [`schedule`].
//!
//! Within one plant step `k` the order is fixed: publish the state of step `k` (every plant
//! period), run the loops the schedule releases at `k` (position before attitude), make every
//! output whose effect step is `k` take effect, integrate the step. With no actuation delay a
//! command computed from the state at `k` acts over `[k, k + 1]`: the thesis's ideal. Every
//! message goes to a [`MessageSink`], the same messages the rig's channels carry.
//!
//! ```
//! use rig_contract::scenario::Scenario;
//! let mut s = Scenario::from_toml(include_str!("../../scenarios/default.toml"), "default").unwrap();
//! s.duration_s = 0.1;
//! let mut sim = rig_sim::Simulation::new(&s);
//! let outcome = sim.run(&mut ());
//! assert_eq!(outcome.steps, 1000);
//! ```

pub mod schedule;

use std::collections::VecDeque;

use attitude_ctl::AttitudeController;
use position_ctl::{PositionController, reference::Trajectory};
use rig_contract::msg::*;
use rig_contract::scenario::{PlantConfig, RunTiming, Scenario};
use rig_contract::sink::MessageSink;
use rig_contract::time::ns_to_s;
use rig_plant::Plant;
use schedule::{LoopId, PeriodicSchedule, Release, Schedule};

/// Why a run stopped early.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// Sim time of the first state past a bound.
    pub at_ns: u64,
    /// What was past which bound.
    pub reason: String,
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// Plant steps integrated.
    pub steps: u64,
    /// Sim time reached.
    pub end_ns: u64,
    pub divergence: Option<Divergence>,
    /// Commands the plant refused as non-finite.
    pub rejected_commands: u64,
}

/// A command waiting for its effect step.
#[derive(Debug, Clone, Copy)]
struct Pending<T> {
    effect_step: u64,
    source_state_step: u64,
    msg: T,
}

/// A run in progress.
pub struct Simulation<S: Schedule = PeriodicSchedule> {
    scenario: Scenario,
    timing: RunTiming,
    plant: Plant,
    attitude: AttitudeController,
    position: Option<PositionController>,
    trajectory: Trajectory,
    schedule: S,
    /// Direct references hold the nominal hover thrust.
    hover_thrust_n: f64,
    setpoint: AttitudeSetpoint,
    pending_setpoints: VecDeque<Pending<AttitudeSetpoint>>,
    pending_commands: VecDeque<Pending<RotorCommand>>,
    reference: Reference,
    seq: Seqs,
}

#[derive(Default)]
struct Seqs {
    state: u64,
    setpoint: u64,
    command: u64,
    reference: u64,
    actuation: u64,
}

fn make_header(step_ns: u64, step: u64, seq: u64) -> Header {
    Header { seq, sim_time_ns: step * step_ns, mono_time_ns: 0 }
}

fn next(seq: &mut u64) -> u64 {
    let s = *seq;
    *seq += 1;
    s
}

impl Simulation<PeriodicSchedule> {
    /// A run of a validated scenario on its periodic schedule.
    pub fn new(scenario: &Scenario) -> Self {
        let schedule = PeriodicSchedule::new(&scenario.timing(), &scenario.schedule);
        Self::with_schedule(scenario, schedule)
    }
}

impl<S: Schedule> Simulation<S> {
    /// A run on any schedule (a recorded one, one with injected faults).
    pub fn with_schedule(scenario: &Scenario, schedule: S) -> Self {
        let nominal = scenario.nominal_or_thesis();
        Self {
            timing: scenario.timing(),
            plant: Plant::new(scenario),
            attitude: AttitudeController::new(scenario),
            position: PositionController::new(scenario),
            trajectory: Trajectory::new(&scenario.reference),
            schedule,
            hover_thrust_n: nominal.mass_kg * nominal.gravity_m_s2,
            setpoint: AttitudeSetpoint { source_state_seq: NO_SEQ, ..Default::default() },
            pending_setpoints: VecDeque::new(),
            pending_commands: VecDeque::new(),
            reference: Reference::default(),
            seq: Seqs::default(),
            scenario: scenario.clone(),
        }
    }

    /// The integer timing of the run.
    pub fn timing(&self) -> &RunTiming {
        &self.timing
    }

    /// Flies the whole scenario, handing every message to `sink`.
    pub fn run(&mut self, sink: &mut dyn MessageSink) -> Outcome {
        let t = self.timing;
        let steps = t.duration_ns / t.step_ns;
        let publish_every = t.plant_period_ns / t.step_ns;
        let mut releases = Vec::with_capacity(2);
        let mut state = PlantState::default();
        for k in 0..=steps {
            if k % publish_every == 0 {
                state = self.plant.state_msg(k, make_header(self.timing.step_ns, k, next(&mut self.seq.state)));
                if let Some(reason) = self.diverged(&state) {
                    return self.outcome(k, Some(Divergence { at_ns: k * t.step_ns, reason }));
                }
                sink.plant_state(&state);
            }
            if k == steps {
                break;
            }
            releases.clear();
            self.schedule.releases(k, &mut releases);
            for r in &releases {
                self.release(r, &state, sink);
            }
            self.actuate(k, sink);
            self.plant.step(k);
        }
        self.outcome(steps, None)
    }

    fn outcome(&self, steps: u64, divergence: Option<Divergence>) -> Outcome {
        Outcome {
            steps,
            end_ns: steps * self.timing.step_ns,
            divergence,
            rejected_commands: self.plant.rejected_commands(),
        }
    }

    fn release(&mut self, r: &Release, state: &PlantState, sink: &mut dyn MessageSink) {
        let t_ns = r.step * self.timing.step_ns;
        match r.loop_id {
            LoopId::Position => {
                let Some(pos) = &mut self.position else { return };
                let sample = self.trajectory.sample(ns_to_s(t_ns));
                let dt = ns_to_s(self.timing.position_period_ns.unwrap_or(self.timing.attitude_period_ns));
                let out = pos.update(state, &sample, dt);
                self.reference = Reference {
                    header: make_header(self.timing.step_ns, r.step, next(&mut self.seq.reference)),
                    position_m: sample.position_m,
                    velocity_m_s: sample.velocity_m_s,
                    euler_rad: out.setpoint.euler_ref_rad,
                };
                sink.reference(&self.reference);
                let header = make_header(self.timing.step_ns, r.step, next(&mut self.seq.setpoint));
                let sp = AttitudeSetpoint { header, source_state_seq: state.header.seq, ..out.setpoint };
                sink.attitude_setpoint(&sp);
                sink.position_internals(&PositionInternals {
                    header,
                    source_state_seq: state.header.seq,
                    x: out.internals[0],
                    y: out.internals[1],
                    z: out.internals[2],
                });
                if let Some(effect_step) = r.effect_step {
                    self.pending_setpoints.push_back(Pending { effect_step, source_state_step: state.step, msg: sp });
                }
            }
            LoopId::Attitude => {
                // The newest setpoint visible at this step.
                while self.pending_setpoints.front().is_some_and(|p| p.effect_step <= r.step) {
                    self.setpoint = self.pending_setpoints.pop_front().expect("checked").msg;
                }
                if self.position.is_none() {
                    self.direct_setpoint(r.step, sink);
                }
                let dt = ns_to_s(self.timing.attitude_period_ns);
                let out = self.attitude.update(state, &self.setpoint, dt);
                let header = make_header(self.timing.step_ns, r.step, next(&mut self.seq.command));
                let cmd = RotorCommand {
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
                sink.rotor_command(&cmd);
                sink.attitude_internals(&AttitudeInternals {
                    header,
                    source_state_seq: state.header.seq,
                    roll: out.internals[0],
                    pitch: out.internals[1],
                    yaw: out.internals[2],
                    thrust_n: out.thrust_n,
                    thrust_applied_n: out.thrust_applied_n,
                });
                if let Some(effect_step) = r.effect_step {
                    self.pending_commands.push_back(Pending { effect_step, source_state_step: state.step, msg: cmd });
                }
            }
        }
    }

    /// Without a position loop the reference drives the attitude loop directly.
    fn direct_setpoint(&mut self, step: u64, sink: &mut dyn MessageSink) {
        let sample = self.trajectory.sample(ns_to_s(step * self.timing.step_ns));
        let changed = sample.euler_rad != self.reference.euler_rad || self.setpoint.source_state_seq == NO_SEQ;
        let header = make_header(
            self.timing.step_ns,
            step,
            if changed { next(&mut self.seq.setpoint) } else { self.setpoint.header.seq },
        );
        self.setpoint = AttitudeSetpoint {
            header,
            source_state_seq: 0,
            euler_ref_rad: sample.euler_rad,
            thrust_vertical_n: if matches!(self.scenario.plant, PlantConfig::Quadrotor(_)) {
                self.hover_thrust_n
            } else {
                0.0
            },
            ..Default::default()
        };
        if changed {
            sink.attitude_setpoint(&self.setpoint);
        }
        self.reference = Reference {
            header: make_header(self.timing.step_ns, step, next(&mut self.seq.reference)),
            position_m: sample.position_m,
            velocity_m_s: sample.velocity_m_s,
            euler_rad: sample.euler_rad,
        };
        sink.reference(&self.reference);
    }

    /// Every command whose effect step is `k` takes effect now, in order; the last one wins.
    fn actuate(&mut self, k: u64, sink: &mut dyn MessageSink) {
        while let Some(p) = self.pending_commands.front().copied() {
            if p.effect_step > k {
                break;
            }
            self.pending_commands.pop_front();
            let took_effect = self.plant.apply(&p.msg, k).is_ok();
            sink.actuation(&Actuation {
                header: make_header(self.timing.step_ns, k, next(&mut self.seq.actuation)),
                cmd_seq: p.msg.header.seq,
                source_state_step: p.source_state_step,
                effect_step: if took_effect { k } else { u64::MAX },
                latency_ns: (k - p.source_state_step) * self.timing.step_ns,
            });
        }
    }

    /// Whether the state is past a divergence bound, and which.
    fn diverged(&self, s: &PlantState) -> Option<String> {
        if !self.plant.is_finite() {
            return Some("the state is no longer finite".into());
        }
        let l = &self.scenario.limits;
        let r = &self.reference;
        match &self.scenario.plant {
            PlantConfig::Quadrotor(_) => {
                let tilt = self.plant.tilt_rad().unwrap_or(0.0).to_degrees();
                if tilt > l.max_tilt_deg {
                    return Some(format!("tilt {tilt:.1} deg is past limits.max_tilt_deg = {}", l.max_tilt_deg));
                }
                if self.trajectory.is_position() && self.seq.reference > 0 {
                    let d = (0..3).map(|i| (s.position_m[i] - r.position_m[i]).powi(2)).sum::<f64>().sqrt();
                    if d > l.max_position_error_m {
                        return Some(format!(
                            "{d:.1} m from the reference is past limits.max_position_error_m = {}",
                            l.max_position_error_m
                        ));
                    }
                }
            }
            PlantConfig::SingleAxis(p) => {
                let i = p.axis.index();
                let e = (s.euler_rad[i] - r.euler_rad[i]).abs();
                if self.seq.reference > 0 && e > l.max_angle_error_rad {
                    return Some(format!(
                        "{} error {e:.3} rad is past limits.max_angle_error_rad = {}",
                        p.axis.name(),
                        l.max_angle_error_rad
                    ));
                }
            }
            PlantConfig::Example(_) => {
                let e = (s.position_m[0] - r.position_m[0]).abs();
                if self.seq.reference > 0 && e > l.max_scalar_error {
                    return Some(format!("error {e:.3} is past limits.max_scalar_error = {}", l.max_scalar_error));
                }
            }
        }
        None
    }
}
