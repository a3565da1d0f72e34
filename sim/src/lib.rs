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

pub mod failsafe;
pub mod faults;
pub mod monitor;
pub mod nodes;
pub mod release;
pub mod replay;
pub mod schedule;

use monitor::DivergenceMonitor;
use nodes::{AttitudeNode, PlantNode, PositionNode};
use rig_contract::msg::*;
use rig_contract::run_end::RunEnd;
use rig_contract::scenario::{RunTiming, Scenario};
use rig_contract::sink::MessageSink;
use schedule::{FaultSchedule, LoopId, Schedule};
use std::collections::VecDeque;

/// Builds a scenario's plug-in laws once (attitude and position) to check them: call wherever a
/// scenario is loaded, so an unregistered name or a refused parameter is an error naming the field
/// before anything flies (building the controllers later cannot fail then).
pub fn check_plugins(s: &Scenario) -> Result<(), String> {
    attitude_ctl::plugin::check(s)?;
    position_ctl::plugin::check(s)?;
    // The controllers `controller` events switch to, too.
    for stage in s.controller_stages().map_err(|(i, e)| format!("events.{i}.controller.set: {e}"))? {
        let at = |e: String| format!("events.{}.controller: {e}", stage.event);
        attitude_ctl::plugin::check(&stage.scenario).map_err(at)?;
        position_ctl::plugin::check(&stage.scenario).map_err(at)?;
    }
    Ok(())
}

/// `rig sim` (and a sweep in `sim` mode) flies every loop in one process on the schedule: a loop
/// that another process flies (`[external]`) cannot be in it. The reason, when the scenario has one.
pub fn refuse_external(s: &Scenario) -> Result<(), String> {
    match s.external.as_ref().and_then(|e| e.loops().next()) {
        Some((role, _)) => Err(format!(
            "[external] {} loop: `rig sim` flies every loop inside one process and cannot wait on another one; \
             fly an external loop with `rig run --mode lockstep` (deterministic, the same schedule) or realtime",
            role.key()
        )),
        None => Ok(()),
    }
}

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
    /// Why the run stopped before its duration although it did not diverge: its (recorded)
    /// schedule ended ([`Schedule::end`]).
    pub schedule_ended: Option<String>,
}

/// The summary's view of the end (`rig_metrics::SummaryBuilder::finish` takes it): here, where both
/// types are known, so the summary depends on the contract alone.
impl From<Outcome> for RunEnd {
    fn from(o: Outcome) -> Self {
        Self {
            end_ns: o.end_ns,
            steps: o.steps,
            divergence: o.divergence.map(|d| (d.at_ns, d.reason)),
            rejected_commands: o.rejected_commands,
        }
    }
}

/// A run in progress: the three nodes on one schedule.
pub struct Simulation<S: Schedule = FaultSchedule> {
    timing: RunTiming,
    plant: PlantNode,
    position: Option<PositionNode>,
    attitude: AttitudeNode,
    monitor: DivergenceMonitor,
    schedule: S,
}

impl Simulation<FaultSchedule> {
    /// A run of a validated scenario on its own schedule: the periodic one, with its `[noise]`
    /// faults.
    pub fn new(scenario: &Scenario) -> Self {
        Self::with_schedule(scenario, FaultSchedule::new(scenario))
    }
}

impl<S: Schedule> Simulation<S> {
    /// A run on any schedule (a recorded one, one with injected faults).
    pub fn with_schedule(scenario: &Scenario, schedule: S) -> Self {
        Self {
            timing: scenario.timing(),
            plant: PlantNode::new(scenario),
            position: PositionNode::new(scenario),
            attitude: AttitudeNode::new(scenario),
            monitor: DivergenceMonitor::new(scenario),
            schedule,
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
        // Published states, newest last, as far back as a stale input can reach (a recorded
        // schedule learns that as it reads its log: asked again at every state).
        let keep = |s: &S| (s.history_steps() / publish_every + 2) as usize;
        let mut states: VecDeque<PlantState> = VecDeque::with_capacity(keep(&self.schedule));
        let mut event_seq = 0;
        for k in 0..=steps {
            if k % publish_every == 0 {
                let state = self.plant.publish_state(k, 0);
                if let Some(reason) = self.monitor.check(&state) {
                    return self.outcome(k, Some(Divergence { at_ns: k * t.step_ns, reason }));
                }
                self.plant.take_sensor_messages(|m| sensor_message(sink, m));
                sink.plant_state(&state);
                let estimate = self.plant.estimate_of(&state);
                if let Some(e) = &estimate {
                    sink.estimated_state(e);
                }
                if let Some(b) = self.plant.battery_of(&state) {
                    sink.battery_state(&b);
                }
                while states.len() >= keep(&self.schedule) {
                    states.pop_front();
                }
                states.push_back(self.plant.loop_view(&state, estimate.as_ref()));
            }
            if k == steps {
                break;
            }
            releases.clear();
            self.schedule.releases(k, &mut releases);
            if let Some((end, why)) = self.schedule.end()
                && end <= k
            {
                let mut outcome = self.outcome(k, None);
                outcome.schedule_ended = Some(why);
                return outcome;
            }
            for r in &releases {
                let state = *state_at(&states, r.input_step);
                match r.loop_id {
                    LoopId::Position => {
                        let Some(pos) = &mut self.position else { continue };
                        let out = pos.run(&state, 0);
                        self.monitor.reference(&out.reference);
                        sink.reference(&out.reference);
                        sink.attitude_setpoint(&out.setpoint);
                        sink.position_internals(&out.internals);
                        if let Some(effect) = r.effect_step {
                            self.attitude.offer_setpoint(out.setpoint, effect);
                        }
                    }
                    LoopId::Attitude => {
                        let out = self.attitude.run_at(&state, r.step, 0);
                        if let Some(sp) = &out.direct_setpoint {
                            sink.attitude_setpoint(sp);
                        }
                        if let Some(r) = &out.direct_reference {
                            self.monitor.reference(r);
                            sink.reference(r);
                        }
                        sink.rotor_command(&out.command);
                        sink.attitude_internals(&out.internals);
                        if let Some(effect) = r.effect_step {
                            self.plant.submit(out.command, state.step, effect);
                        }
                    }
                }
            }
            self.plant.actuate(k, 0, |a| sink.actuation(a));
            self.plant.step(k);
            self.plant.take_sensor_messages(|m| sensor_message(sink, m));
            for n in self.plant.failsafe.take_notices() {
                let h = Header { seq: next(&mut event_seq), sim_time_ns: n.at_ns, mono_time_ns: 0 };
                sink.run_event(&RunEvent::new(h, Role::Plant, n.kind, n.level, &n.text));
            }
            for (at_ns, text) in self.plant.plant.timeline.take_started() {
                let h = Header { seq: next(&mut event_seq), sim_time_ns: at_ns, mono_time_ns: 0 };
                let text = format!("{:.3} s: {text}", at_ns as f64 * 1e-9);
                sink.run_event(&RunEvent::new(h, Role::Plant, event_kind::SCENARIO_EVENT, 1, &text));
            }
        }
        self.outcome(steps, None)
    }

    /// The schedule flown (e.g. to read what it injected).
    pub fn schedule(&self) -> &S {
        &self.schedule
    }

    fn outcome(&self, steps: u64, divergence: Option<Divergence>) -> Outcome {
        Outcome {
            steps,
            end_ns: steps * self.timing.step_ns,
            divergence,
            rejected_commands: self.plant.plant.rejected_commands(),
            schedule_ended: None,
        }
    }
}

fn next(seq: &mut u64) -> u64 {
    *seq += 1;
    *seq - 1
}

/// A delivered sensor message to its sink method.
pub fn sensor_message(sink: &mut dyn MessageSink, m: &rig_sensors::SensorMessage) {
    match m {
        rig_sensors::SensorMessage::Imu(s) => sink.imu_sample(s),
        rig_sensors::SensorMessage::Fix(f) => sink.position_fix(f),
    }
}

/// The newest of `states` (oldest first, never empty once the run started) published at or
/// before `step`; the oldest kept when `step` is older than all.
pub fn state_at(states: &VecDeque<PlantState>, step: u64) -> &PlantState {
    states.iter().rev().find(|s| s.step <= step).unwrap_or_else(|| states.front().expect("a published state"))
}
