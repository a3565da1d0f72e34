//! The attitude and position processes: a node of `rig_sim::nodes` on the bus and a clock.
//!
//! Realtime: each node's step is a [`PeriodicTask`] of the cycle runtime, which wakes it on its
//! own absolute release grid (or, for attitude, on each plant state that opens one of its
//! periods), drains and checks its inputs at the door, injects its faults and publishes its
//! timing. Lockstep: each runs exactly where the schedule releases it.

use std::collections::VecDeque;
use std::time::Duration;

use anyhow::Result;
use rig_contract::msg::*;
use rig_contract::scenario::{ExternalRole, RunMode, Trigger};
use rig_contract::topic;
use rig_runtime::bus::{LATEST_BUFFER, MAX_BUFFER, Pub, Sub};
use rig_runtime::clock::{Monotonic, monotonic_ns};
use rig_runtime::cycle::{self, Input, PeriodicTask, RealtimeLoop, Step, Stepped};
use rig_sim::nodes::{AttitudeNode, AttitudeOut, PositionNode, PositionOut};
use rig_sim::schedule::{FaultSchedule, LoopId, Release, Schedule};

use crate::common::{Ctx, ProcessArgs, lockstep_wait};
use crate::inject::PlannedFaults;
use crate::plant::Inbox;

/// What a controller does with a refused input.
const HELD: &str = "the last good one is held";

/// Realtime loops want the newest state; a lockstep loop keeps every state between its releases
/// (a stale input may read one of them).
fn state_buffer(ctx: &Ctx) -> usize {
    if ctx.scenario.rig.mode == RunMode::Lockstep { MAX_BUFFER } else { LATEST_BUFFER }
}

struct AttitudePorts {
    states: Sub<PlantState>,
    setpoints: Sub<AttitudeSetpoint>,
    command: Pub<RotorCommand>,
    internals: Pub<AttitudeInternals>,
    direct_setpoint: Option<Pub<AttitudeSetpoint>>,
    direct_reference: Option<Pub<Reference>>,
}

/// Runs the attitude loop to the end of the run.
pub fn attitude_main(args: ProcessArgs) -> Result<()> {
    let mut ctx = Ctx::join(Role::Attitude, &args)?;
    let direct = ctx.scenario.timing().position_period_ns.is_none();
    let ports = AttitudePorts {
        states: ctx.bus.subscriber(&topic::loop_state(&ctx.scenario), state_buffer(&ctx))?,
        setpoints: ctx.bus.subscriber(&topic::ATTITUDE_SETPOINT, LATEST_BUFFER)?,
        command: ctx.bus.publisher(&topic::ROTOR_COMMAND)?,
        internals: ctx.bus.publisher(&topic::ATTITUDE_INTERNALS)?.without_wakeup(),
        direct_setpoint: if direct { Some(ctx.bus.publisher(&topic::ATTITUDE_SETPOINT)?) } else { None },
        direct_reference: if direct { Some(ctx.bus.publisher(&topic::REFERENCE)?) } else { None },
    };
    let start = ctx.ready_and_wait_start()?;
    let mut node = AttitudeNode::new(&ctx.scenario);
    match ctx.scenario.rig.mode {
        RunMode::Realtime => attitude_realtime(&mut ctx, &ports, &mut node, start.t0_mono_ns),
        RunMode::Lockstep => attitude_lockstep(&mut ctx, &ports, &mut node),
    }
}

fn publish_attitude(ports: &AttitudePorts, out: &AttitudeOut) -> Result<()> {
    if let (Some(sp), Some(p)) = (&out.direct_setpoint, &ports.direct_setpoint) {
        p.publish(sp)?;
    }
    if let (Some(r), Some(p)) = (&out.direct_reference, &ports.direct_reference) {
        p.publish(r)?;
    }
    // Internals first: whoever has the command has its internals too.
    ports.internals.publish(&out.internals)?;
    ports.command.publish(&out.command)?;
    Ok(())
}

/// The attitude loop's step: the node on the newest state and setpoint.
struct AttitudeTask<'a> {
    ports: &'a AttitudePorts,
    node: &'a mut AttitudeNode,
    setpoints: Input<AttitudeSetpoint, &'a Sub<AttitudeSetpoint>>,
    warned_output: bool,
}

impl PeriodicTask for AttitudeTask<'_> {
    type Shell = Ctx;
    type Input = PlantState;
    type Output = AttitudeOut;
    type Error = anyhow::Error;

    fn drain_others(&mut self, ctx: &mut Ctx) -> Result<()> {
        if let Some(sp) = self.setpoints.drain(ctx)?.fresh {
            self.node.offer_setpoint(sp, 0);
        }
        Ok(())
    }

    fn step(&mut self, _: &mut Ctx, step: &Step<'_, PlantState>) -> Result<Stepped<AttitudeOut>> {
        let state = step.input.expect("the cycle runtime steps a controller only with a state");
        Ok(Stepped::Output(self.node.run(state, step.clock.now_ns())))
    }

    fn publish(&mut self, ctx: &mut Ctx, out: &AttitudeOut) -> Result<()> {
        if out.command.all_finite() {
            publish_attitude(self.ports, out)?;
        } else if !self.warned_output {
            self.warned_output = true;
            ctx.event(
                event_kind::WARNING,
                3,
                "the law produced a non-finite command: not published (the plant's watchdog will act)",
            );
        }
        Ok(())
    }

    fn second_input_mono_ns(&self) -> Option<u64> {
        Some(self.node.setpoint().header.mono_time_ns).filter(|m| *m > 0)
    }
}

fn attitude_realtime(ctx: &mut Ctx, ports: &AttitudePorts, node: &mut AttitudeNode, t0: u64) -> Result<()> {
    let period = ctx.scenario.timing().attitude_period_ns;
    let trigger = match ctx.scenario.rig.attitude_trigger {
        Trigger::Clock => cycle::Trigger::Clock,
        Trigger::Data => cycle::Trigger::Data,
    };
    let grid = ctx.release_grid(t0 + ctx.placement.phase_ns, period);
    let faults = PlannedFaults::new(&ctx.scenario, LoopId::Attitude, period);
    let mut task = AttitudeTask {
        ports,
        node,
        setpoints: Input::new(&ports.setpoints, "attitude setpoint", HELD),
        warned_output: false,
    };
    let mut states = Input::new(&ports.states, "plant state", HELD);
    ctx.report_machine_stats();
    RealtimeLoop::new("attitude", grid, Monotonic)
        .triggered_by(trigger)
        .telling_stalls()
        .telling_deadline_misses()
        .with_faults(faults)
        .run(ctx, &mut task, &mut states)?;
    Ok(())
}

fn attitude_lockstep(ctx: &mut Ctx, ports: &AttitudePorts, node: &mut AttitudeNode) -> Result<()> {
    let s = ctx.scenario.clone();
    let t = s.timing();
    let mut schedule = FaultSchedule::new(&s);
    let timeout = s.rig.peer_wait();
    let mut releases: Vec<Release> = Vec::new();
    let steps = t.duration_ns / t.step_ns;
    let publish_every = t.plant_period_ns / t.step_ns;
    let mut states = StateHistory::new(&schedule, publish_every);
    let mut setpoints = Inbox::new(&ports.setpoints);
    let (setpoint_timeout, setpoint_what) = lockstep_wait(&s, ExternalRole::Position, "attitude setpoint");
    let mut next_setpoint = 0;
    let mut k = 0;
    while k < steps {
        schedule.releases_of_period(k, publish_every, &mut releases);
        if releases.is_empty() {
            k += publish_every;
            continue;
        }
        if !states.wait_until(ctx, &ports.states, k, timeout)? {
            break;
        }
        for r in &releases {
            match r.loop_id {
                LoopId::Position => {
                    let want = next_setpoint;
                    let Some(sp) =
                        setpoints.wait_for(ctx, setpoint_timeout, |sp| sp.header.seq == want, &setpoint_what)?
                    else {
                        break;
                    };
                    next_setpoint += 1;
                    if let Some(effect) = r.effect_step {
                        node.offer_setpoint(sp, effect);
                    }
                }
                LoopId::Attitude => {
                    let out = node.run_at(states.at(r.input_step), r.step, 0);
                    publish_attitude(ports, &out)?;
                }
            }
        }
        k += publish_every;
    }
    wait_for_stop(ctx);
    Ok(())
}

/// A lockstep loop's copy of the plant states it may still read (stale inputs reach back).
struct StateHistory {
    states: VecDeque<PlantState>,
    keep: usize,
}

impl StateHistory {
    fn new(schedule: &impl Schedule, publish_every: u64) -> Self {
        let keep = (schedule.history_steps() / publish_every + 2) as usize;
        Self { states: VecDeque::with_capacity(keep), keep }
    }

    /// Takes every state that arrived until the one of step `k` is in; `false` when asked to stop.
    fn wait_until(&mut self, ctx: &mut Ctx, sub: &Sub<PlantState>, k: u64, timeout: Duration) -> Result<bool> {
        let until = monotonic_ns() + timeout.as_nanos() as u64;
        while self.states.back().is_none_or(|s| s.step < k) {
            sub.drain(|st| {
                if self.states.len() == self.keep {
                    self.states.pop_front();
                }
                self.states.push_back(st);
            })?;
            if self.states.back().is_some_and(|s| s.step >= k) {
                break;
            }
            if ctx.should_stop() {
                return Ok(false);
            }
            if monotonic_ns() > until {
                anyhow::bail!(
                    "lockstep: no plant state of step {k} within {} s: is the plant stuck or gone?",
                    timeout.as_secs()
                );
            }
            sub.wait(Duration::from_millis(20));
        }
        Ok(true)
    }

    fn at(&self, step: u64) -> &PlantState {
        rig_sim::state_at(&self.states, step)
    }
}

/// Lockstep loops end with the schedule; they exit when the launcher stops the run, so an exit
/// before that is always a failure.
fn wait_for_stop(ctx: &mut Ctx) {
    while !ctx.should_stop() {
        std::thread::sleep(Duration::from_millis(10));
    }
}

struct PositionPorts {
    states: Sub<PlantState>,
    setpoint: Pub<AttitudeSetpoint>,
    internals: Pub<PositionInternals>,
    reference: Pub<Reference>,
}

/// Runs the position loop to the end of the run.
pub fn position_main(args: ProcessArgs) -> Result<()> {
    let mut ctx = Ctx::join(Role::Position, &args)?;
    let ports = PositionPorts {
        states: ctx.bus.subscriber(&topic::loop_state(&ctx.scenario), state_buffer(&ctx))?,
        setpoint: ctx.bus.publisher(&topic::ATTITUDE_SETPOINT)?,
        internals: ctx.bus.publisher(&topic::POSITION_INTERNALS)?.without_wakeup(),
        reference: ctx.bus.publisher(&topic::REFERENCE)?.without_wakeup(),
    };
    let start = ctx.ready_and_wait_start()?;
    let Some(mut node) = PositionNode::new(&ctx.scenario) else {
        // A direct reference: the attitude loop owns it; nothing to do but wait for the stop.
        while !ctx.should_stop() {
            std::thread::sleep(Duration::from_millis(20));
        }
        return Ok(());
    };
    match ctx.scenario.rig.mode {
        RunMode::Realtime => position_realtime(&mut ctx, &ports, &mut node, start.t0_mono_ns),
        RunMode::Lockstep => position_lockstep(&mut ctx, &ports, &mut node),
    }
}

fn publish_position(ports: &PositionPorts, out: &PositionOut) -> Result<()> {
    ports.reference.publish(&out.reference)?;
    ports.internals.publish(&out.internals)?;
    ports.setpoint.publish(&out.setpoint)?;
    Ok(())
}

/// The position loop's step: the node on the newest state.
struct PositionTask<'a> {
    ports: &'a PositionPorts,
    node: &'a mut PositionNode,
}

impl PeriodicTask for PositionTask<'_> {
    type Shell = Ctx;
    type Input = PlantState;
    type Output = PositionOut;
    type Error = anyhow::Error;

    fn step(&mut self, _: &mut Ctx, step: &Step<'_, PlantState>) -> Result<Stepped<PositionOut>> {
        let state = step.input.expect("the cycle runtime steps a controller only with a state");
        Ok(Stepped::Output(self.node.run(state, step.clock.now_ns())))
    }

    fn publish(&mut self, _: &mut Ctx, out: &PositionOut) -> Result<()> {
        if out.setpoint.all_finite() { publish_position(self.ports, out) } else { Ok(()) }
    }
}

fn position_realtime(ctx: &mut Ctx, ports: &PositionPorts, node: &mut PositionNode, t0: u64) -> Result<()> {
    let period = ctx.scenario.timing().position_period_ns.expect("a position loop");
    let grid = ctx.release_grid(t0 + ctx.placement.phase_ns, period);
    let faults = PlannedFaults::new(&ctx.scenario, LoopId::Position, period);
    let mut states = Input::new(&ports.states, "plant state", HELD);
    ctx.report_machine_stats();
    RealtimeLoop::new("position", grid, Monotonic).telling_stalls().with_faults(faults).run(
        ctx,
        &mut PositionTask { ports, node },
        &mut states,
    )?;
    Ok(())
}

fn position_lockstep(ctx: &mut Ctx, ports: &PositionPorts, node: &mut PositionNode) -> Result<()> {
    let s = ctx.scenario.clone();
    let t = s.timing();
    let mut schedule = FaultSchedule::new(&s);
    let timeout = s.rig.peer_wait();
    let steps = t.duration_ns / t.step_ns;
    let publish_every = t.plant_period_ns / t.step_ns;
    let mut states = StateHistory::new(&schedule, publish_every);
    let mut releases = Vec::new();
    let mut k = 0;
    while k < steps {
        schedule.releases_of_period(k, publish_every, &mut releases);
        let mine: Vec<Release> = releases.iter().filter(|r| r.loop_id == LoopId::Position).copied().collect();
        if !mine.is_empty() {
            if !states.wait_until(ctx, &ports.states, k, timeout)? {
                break;
            }
            for r in mine {
                let out = node.run(states.at(r.input_step), 0);
                publish_position(ports, &out)?;
            }
        } else {
            // Keep the states a later stale input may read.
            ports.states.drain(|st| {
                if states.states.len() == states.keep {
                    states.states.pop_front();
                }
                states.states.push_back(st);
            })?;
        }
        k += publish_every;
    }
    wait_for_stop(ctx);
    Ok(())
}
