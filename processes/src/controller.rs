//! The attitude and position processes: a node of `rig_sim::nodes` on the bus and a clock.
//!
//! Each node's step is a [`PeriodicTask`] of the cycle runtime, one loop in both modes. Realtime,
//! the runtime wakes it on its own absolute release grid (or, for attitude, on each plant state
//! that opens one of its periods), drains and checks its inputs at the door, injects its faults
//! and publishes its timing. Lockstep, it runs on each release the plant tells, on the state the
//! release names: the explicit schedule of `rig sim`, drawn once, by the plant.

use std::time::Duration;

use anyhow::Result;
use rig_contract::msg::*;
use rig_contract::scenario::{ExternalRole, RunMode, Trigger};
use rig_contract::topic;
use rig_runtime::bus::{LATEST_BUFFER, MAX_BUFFER, Pub, Sub};
use rig_runtime::clock::Monotonic;
use rig_runtime::cycle::{self, CycleLoop, Input, PeriodicTask, Step, Stepped};
use rig_sim::nodes::{AttitudeNode, AttitudeOut, PositionNode, PositionOut};
use rig_sim::schedule::LoopId;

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

/// Lockstep: the releases the plant tells this loop (`None` in realtime).
fn releases(ctx: &Ctx, topic: &rig_contract::catalogue::Topic<LoopRelease>) -> Result<Option<Sub<LoopRelease>>> {
    Ok(match ctx.scenario.rig.mode {
        RunMode::Lockstep => Some(ctx.bus.subscriber(topic, MAX_BUFFER)?),
        RunMode::Realtime => None,
    })
}

/// The states a lockstep loop keeps: as many as its subscription holds. A release names a state
/// as stale as its faults make it, and a loop whose output nobody waits for yet (the position
/// loop, whose setpoint takes effect later) may run some periods behind the plant (realtime reads
/// the newest, and its stale faults keep their own history).
fn states_kept(ctx: &Ctx) -> usize {
    if ctx.scenario.rig.mode == RunMode::Realtime { 0 } else { MAX_BUFFER }
}

/// A loop's one cycle runtime: realtime on `grid` (its faults injected), lockstep on the
/// plant's releases (which carry the faults already).
fn cycle_loop<'a>(
    ctx: &Ctx,
    name: &'static str,
    releases: Option<&'a Sub<LoopRelease>>,
    realtime: impl FnOnce() -> CycleLoop<'a, Monotonic>,
) -> CycleLoop<'a, Monotonic> {
    match releases {
        Some(r) => CycleLoop::told(name, r, ctx.scenario.rig.peer_wait(), "release from the plant", Monotonic),
        None => realtime(),
    }
}

/// Lockstep loops end with the plant's last release; they exit when the launcher stops the run,
/// so an exit before that is always a failure.
fn wait_for_stop(ctx: &mut Ctx) {
    while !ctx.should_stop() {
        std::thread::sleep(Duration::from_millis(10));
    }
}

struct AttitudePorts {
    states: Sub<PlantState>,
    setpoints: Sub<AttitudeSetpoint>,
    command: Pub<RotorCommand>,
    internals: Pub<AttitudeInternals>,
    direct_setpoint: Option<Pub<AttitudeSetpoint>>,
    direct_reference: Option<Pub<Reference>>,
    releases: Option<Sub<LoopRelease>>,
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
        releases: releases(&ctx, &topic::ATTITUDE_RELEASE)?,
    };
    let start = ctx.ready_and_wait_start()?;
    let mut node = AttitudeNode::new(&ctx.scenario);
    attitude_run(&mut ctx, &ports, &mut node, start.t0_mono_ns)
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
    /// Lockstep: the setpoints, taken by the sequence number each release names.
    told_setpoints: Option<ToldSetpoints<'a>>,
}

/// Lockstep: the position loop's setpoints, each taken when a release first names it.
struct ToldSetpoints<'a> {
    inbox: Inbox<'a, AttitudeSetpoint>,
    timeout: Duration,
    what: String,
    /// The one in effect.
    current: u64,
}

impl PeriodicTask for AttitudeTask<'_> {
    type Shell = Ctx;
    type Input = PlantState;
    type Output = AttitudeOut;
    type Error = anyhow::Error;

    fn drain_others(&mut self, ctx: &mut Ctx) -> Result<()> {
        if self.told_setpoints.is_none()
            && let Some(sp) = self.setpoints.drain(ctx)?.fresh
        {
            self.node.offer_setpoint(sp, 0);
        }
        Ok(())
    }

    fn step(&mut self, ctx: &mut Ctx, step: &Step<'_, PlantState>) -> Result<Stepped<AttitudeOut>> {
        let state = step.input.expect("the cycle runtime steps a controller only with a state");
        let (Some(r), Some(told)) = (step.told, &mut self.told_setpoints) else {
            return Ok(Stepped::Output(self.node.run(state, step.clock.now_ns())));
        };
        // The setpoint in effect at the release's step, as the plant's schedule says.
        if r.setpoint_seq != NO_SEQ && r.setpoint_seq != told.current {
            let want = r.setpoint_seq;
            let Some(sp) = told.inbox.wait_for(ctx, told.timeout, |sp| sp.header.seq == want, &told.what)? else {
                return Ok(Stepped::EndRun);
            };
            told.current = want;
            self.node.offer_setpoint(sp, 0);
        }
        Ok(Stepped::Output(self.node.run_at(state, r.step, 0)))
    }

    fn publish(&mut self, ctx: &mut Ctx, out: &AttitudeOut) -> Result<()> {
        // Lockstep answers every release, as `rig sim` does: the plant refuses and counts a
        // non-finite command.
        if self.told_setpoints.is_some() || out.command.all_finite() {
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

fn attitude_run(ctx: &mut Ctx, ports: &AttitudePorts, node: &mut AttitudeNode, t0: u64) -> Result<()> {
    let period = ctx.scenario.timing().attitude_period_ns;
    let (timeout, what) = lockstep_wait(&ctx.scenario, ExternalRole::Position, "attitude setpoint");
    let mut task = AttitudeTask {
        ports,
        node,
        setpoints: Input::new(&ports.setpoints, "attitude setpoint", HELD),
        warned_output: false,
        told_setpoints: ports.releases.as_ref().map(|_| ToldSetpoints {
            inbox: Inbox::new(&ports.setpoints),
            timeout,
            what,
            current: NO_SEQ,
        }),
    };
    let mut states = Input::new(&ports.states, "plant state", HELD).keeping(states_kept(ctx));
    let cycle = cycle_loop(ctx, "attitude", ports.releases.as_ref(), || {
        let trigger = match ctx.scenario.rig.attitude_trigger {
            Trigger::Clock => cycle::Trigger::Clock,
            Trigger::Data => cycle::Trigger::Data,
        };
        let grid = ctx.release_grid(t0 + ctx.placement.phase_ns, period);
        ctx.report_machine_stats();
        CycleLoop::realtime("attitude", grid, Monotonic)
            .triggered_by(trigger)
            .telling_stalls()
            .telling_deadline_misses()
            .with_faults(PlannedFaults::new(&ctx.scenario, LoopId::Attitude, period))
    });
    cycle.run(ctx, &mut task, &mut states)?;
    if ports.releases.is_some() {
        wait_for_stop(ctx);
    }
    Ok(())
}

struct PositionPorts {
    states: Sub<PlantState>,
    setpoint: Pub<AttitudeSetpoint>,
    internals: Pub<PositionInternals>,
    reference: Pub<Reference>,
    releases: Option<Sub<LoopRelease>>,
}

/// Runs the position loop to the end of the run.
pub fn position_main(args: ProcessArgs) -> Result<()> {
    let mut ctx = Ctx::join(Role::Position, &args)?;
    let ports = PositionPorts {
        states: ctx.bus.subscriber(&topic::loop_state(&ctx.scenario), state_buffer(&ctx))?,
        setpoint: ctx.bus.publisher(&topic::ATTITUDE_SETPOINT)?,
        internals: ctx.bus.publisher(&topic::POSITION_INTERNALS)?.without_wakeup(),
        reference: ctx.bus.publisher(&topic::REFERENCE)?.without_wakeup(),
        releases: releases(&ctx, &topic::POSITION_RELEASE)?,
    };
    let start = ctx.ready_and_wait_start()?;
    let Some(mut node) = PositionNode::new(&ctx.scenario) else {
        // A direct reference: the attitude loop owns it; nothing to do but wait for the stop.
        while !ctx.should_stop() {
            std::thread::sleep(Duration::from_millis(20));
        }
        return Ok(());
    };
    position_run(&mut ctx, &ports, &mut node, start.t0_mono_ns)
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
        // Lockstep stamps no wall time, as `rig sim` does not.
        let mono_time_ns = if step.told.is_some() { 0 } else { step.clock.now_ns() };
        Ok(Stepped::Output(self.node.run(state, mono_time_ns)))
    }

    fn publish(&mut self, _: &mut Ctx, out: &PositionOut) -> Result<()> {
        // Lockstep answers every release, as `rig sim` does.
        if self.ports.releases.is_some() || out.setpoint.all_finite() {
            publish_position(self.ports, out)
        } else {
            Ok(())
        }
    }
}

fn position_run(ctx: &mut Ctx, ports: &PositionPorts, node: &mut PositionNode, t0: u64) -> Result<()> {
    let period = ctx.scenario.timing().position_period_ns.expect("a position loop");
    let mut states = Input::new(&ports.states, "plant state", HELD).keeping(states_kept(ctx));
    let cycle = cycle_loop(ctx, "position", ports.releases.as_ref(), || {
        let grid = ctx.release_grid(t0 + ctx.placement.phase_ns, period);
        ctx.report_machine_stats();
        CycleLoop::realtime("position", grid, Monotonic).telling_stalls().with_faults(PlannedFaults::new(
            &ctx.scenario,
            LoopId::Position,
            period,
        ))
    });
    cycle.run(ctx, &mut PositionTask { ports, node }, &mut states)?;
    if ports.releases.is_some() {
        wait_for_stop(ctx);
    }
    Ok(())
}
