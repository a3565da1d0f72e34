//! The attitude and position processes: a node of `rig_sim::nodes` on the bus and a clock.
//!
//! Realtime: each loop wakes on its own absolute release grid (or, for attitude, on each plant
//! state that opens one of its periods), reads the newest inputs, checks them at the door, runs
//! its node and publishes. Lockstep: each runs exactly where the schedule releases it.

use std::collections::VecDeque;
use std::time::Duration;

use anyhow::Result;
use rig_contract::msg::*;
use rig_contract::scenario::{RunMode, Trigger};
use rig_contract::topic;
use rig_runtime::bus::{LATEST_BUFFER, MAX_BUFFER, Pub, Sub};
use rig_runtime::clock::{Clock, Monotonic, monotonic_ns};
use rig_runtime::periodic::{Cycle, MissPolicy, Periodic};
use rig_sim::nodes::{AttitudeNode, PositionNode};
use rig_sim::schedule::{FaultSchedule, LoopId, Release, Schedule};

use crate::common::{Ctx, ProcessArgs, command_is_finite, setpoint_is_finite, state_is_finite};
use crate::inject::Injector;
use crate::plant::Inbox;

/// Whether a count that just grew by `added` to `total` passed a power of two: rejection events are
/// rate-limited that way (1, 2, 4, 8, ... refusals), every refusal still counted.
fn crossed_power_of_two(total: u64, added: u64) -> bool {
    added > 0 && (total + 1 - added..=total).any(u64::is_power_of_two)
}

/// Stalls reported one by one (after that, at powers of two; every one is counted).
const STALLS_LOGGED: u64 = 16;

/// Notices a clock-triggered loop waking after more of its own releases already passed (SIGSTOP,
/// a host stall, a higher-priority hog) and says what its miss policy does about them: one event
/// per stall, not per late cycle.
struct Resumes {
    loop_name: &'static str,
    period_ns: u64,
    miss: MissPolicy,
    behind: bool,
    stalls: u64,
}

impl Resumes {
    fn new(loop_name: &'static str, period_ns: u64, miss: MissPolicy) -> Self {
        Self { loop_name, period_ns, miss, behind: false, stalls: 0 }
    }

    /// The event's text when cycle `c` is the first of a stall and is to be logged.
    fn on_wake(&mut self, c: &Cycle) -> Option<String> {
        let late_ns = c.wake_ns.saturating_sub(c.release_ns);
        let passed = late_ns / self.period_ns.max(1);
        let was_behind = std::mem::replace(&mut self.behind, passed > 0);
        if passed == 0 || was_behind {
            return None;
        }
        self.stalls += 1;
        if self.stalls > STALLS_LOGGED && !self.stalls.is_power_of_two() {
            return None;
        }
        let policy = match self.miss {
            MissPolicy::RunLate => {
                "miss policy `run_late`: it catches up, running each missed release now, late and back \
                                    to back on the newest inputs, then keeps its grid"
            }
            MissPolicy::Skip => {
                "miss policy `skip`: it skips ahead, every release already past its deadline skipped \
                                 (no output, counted), up to the first on time"
            }
        };
        Some(format!(
            "{} loop resumed {:.1} ms after release {}: {passed} later release(s) had passed; {policy} (stall {})",
            self.loop_name,
            late_ns as f64 * 1e-6,
            c.cycle,
            self.stalls
        ))
    }
}

/// Keeps the newest good sample of an input and counts what happened to the others.
struct Input<T> {
    last: Option<T>,
    last_seq: u64,
    rejected: u64,
}

impl<T: Copy> Input<T> {
    fn new() -> Self {
        Self { last: None, last_seq: NO_SEQ, rejected: 0 }
    }

    /// Drains `sub`: `(missed, repeated, newly rejected)`; keeps the newest finite sample.
    fn take(&mut self, sub: &Sub<T>, ok: impl Fn(&T) -> bool, seq: impl Fn(&T) -> u64) -> Result<(u32, u32, u64)>
    where
        T: iceoryx2::prelude::ZeroCopySend + std::fmt::Debug + 'static,
    {
        let mut good = 0u32;
        let mut bad = 0u64;
        let mut newest = None;
        sub.drain(|m| {
            if ok(&m) {
                good += 1;
                newest = Some(m);
            } else {
                bad += 1;
            }
        })?;
        self.rejected += bad;
        if let Some(m) = newest {
            self.last_seq = seq(&m);
            self.last = Some(m);
        }
        Ok((good.saturating_sub(1), u32::from(good == 0), bad))
    }
}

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
        states: ctx.bus.subscriber(topic::loop_state(&ctx.scenario), state_buffer(&ctx))?,
        setpoints: ctx.bus.subscriber(topic::ATTITUDE_SETPOINT, LATEST_BUFFER)?,
        command: ctx.bus.publisher(topic::ROTOR_COMMAND)?,
        internals: ctx.bus.publisher(topic::ATTITUDE_INTERNALS)?.without_wakeup(),
        direct_setpoint: if direct { Some(ctx.bus.publisher(topic::ATTITUDE_SETPOINT)?) } else { None },
        direct_reference: if direct { Some(ctx.bus.publisher(topic::REFERENCE)?) } else { None },
    };
    let start = ctx.ready_and_wait_start()?;
    let mut node = AttitudeNode::new(&ctx.scenario);
    match ctx.scenario.rig.mode {
        RunMode::Realtime => attitude_realtime(&mut ctx, &ports, &mut node, start.t0_mono_ns),
        RunMode::Lockstep => attitude_lockstep(&mut ctx, &ports, &mut node),
    }
}

fn publish_attitude(ports: &AttitudePorts, out: &rig_sim::nodes::AttitudeOut) -> Result<()> {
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

fn attitude_realtime(ctx: &mut Ctx, ports: &AttitudePorts, node: &mut AttitudeNode, t0: u64) -> Result<()> {
    let t = ctx.scenario.timing();
    let clock = Monotonic;
    let deadline = ctx.placement.deadline_ns.unwrap_or(t.attitude_period_ns);
    let mut periodic = Periodic::new(
        t0 + ctx.placement.phase_ns,
        t.attitude_period_ns,
        deadline,
        ctx.placement.wake,
        ctx.placement.miss,
    );
    let mut state_in = Input::new();
    let mut sp_in = Input::new();
    let data = ctx.scenario.rig.attitude_trigger == Trigger::Data;
    let mut last_run_seq = NO_SEQ;
    let mut warned_output = false;
    let mut injector = Injector::new(&ctx.scenario, LoopId::Attitude, t.attitude_period_ns);
    let mut resumes = Resumes::new("attitude", t.attitude_period_ns, ctx.placement.miss);
    ctx.report_machine_stats();
    while !ctx.should_stop() {
        let cycle: Cycle = if data {
            // Sleep until a state arrives; run on a state that opens one of this loop's periods.
            if !ports.states.wait(Duration::from_millis(100)) {
                continue;
            }
            let (_, _, bad) = state_in.take(&ports.states, state_is_finite, |s: &PlantState| s.header.seq)?;
            if crossed_power_of_two(state_in.rejected, bad) {
                ctx.event(
                    event_kind::INPUT_REJECTED,
                    2,
                    "rejected a non-finite plant state; the last good one is held",
                );
            }
            let Some(s) = state_in.last else { continue };
            if s.header.seq == last_run_seq || s.header.sim_time_ns % t.attitude_period_ns != 0 {
                continue;
            }
            periodic.begin_data(s.header.mono_time_ns, clock.now_ns())
        } else {
            let Some(c) = periodic.wait(&clock) else { continue };
            if let Some(text) = resumes.on_wake(&c) {
                ctx.event(event_kind::DEADLINE_MISS, 2, &text);
            }
            c
        };
        let (missed, repeated, bad) = if data {
            (0, 0, 0)
        } else {
            state_in.take(&ports.states, state_is_finite, |s: &PlantState| s.header.seq)?
        };
        if crossed_power_of_two(state_in.rejected, bad) {
            ctx.event(
                event_kind::INPUT_REJECTED,
                2,
                &format!("rejected a non-finite plant state ({} so far); the last good one is held", state_in.rejected),
            );
        }
        let (_, _, bad_sp) = sp_in.take(&ports.setpoints, setpoint_is_finite, |s: &AttitudeSetpoint| s.header.seq)?;
        if crossed_power_of_two(sp_in.rejected, bad_sp) {
            ctx.event(
                event_kind::INPUT_REJECTED,
                2,
                &format!(
                    "rejected a non-finite attitude setpoint ({} so far); the last good one is held",
                    sp_in.rejected
                ),
            );
        }
        let Some(state) = state_in.last else {
            // Nothing to fly with yet: the cycle produces no output.
            let timing = periodic.finish(&cycle, clock.now_ns());
            ctx.publish_timing(timing, 0);
            continue;
        };
        if let Some(sp) = sp_in.last.take() {
            node.offer_setpoint(sp, 0);
        }
        let n = if data { state.header.sim_time_ns / t.attitude_period_ns } else { cycle.cycle };
        let faults = injector.cycle(n);
        let state = injector.input(state, faults.stale_cycles);
        let mut end = clock.now_ns();
        if !cycle.skip && !faults.dropped {
            let out = node.run(&state, clock.now_ns());
            Injector::hold(&faults, &clock);
            if command_is_finite(&out.command) {
                publish_attitude(ports, &out)?;
            } else if !warned_output {
                warned_output = true;
                ctx.event(
                    event_kind::WARNING,
                    3,
                    "the law produced a non-finite command: not published (the plant's watchdog will act)",
                );
            }
            last_run_seq = state.header.seq;
            end = clock.now_ns();
        }
        let mut timing = periodic.finish(&cycle, end);
        Injector::stamp(&faults, &mut timing);
        timing.input_age_ns = [
            cycle.wake_ns.saturating_sub(state.header.mono_time_ns),
            node.setpoint()
                .header
                .mono_time_ns
                .checked_sub(0)
                .filter(|m| *m > 0)
                .map_or(u64::MAX, |m| cycle.wake_ns.saturating_sub(m)),
        ];
        timing.inputs_missed[0] = missed;
        timing.inputs_repeated[0] = repeated;
        if timing.flags & timing_flags::DEADLINE_MISSED != 0 && timing.misses_total.is_power_of_two() {
            ctx.event(
                event_kind::DEADLINE_MISS,
                2,
                &format!(
                    "attitude deadline missed ({} so far), slack {} us",
                    timing.misses_total,
                    timing.slack_ns / 1000
                ),
            );
        }
        ctx.publish_timing(timing, state.header.sim_time_ns);
    }
    Ok(())
}

fn attitude_lockstep(ctx: &mut Ctx, ports: &AttitudePorts, node: &mut AttitudeNode) -> Result<()> {
    let s = ctx.scenario.clone();
    let t = s.timing();
    let mut schedule = FaultSchedule::new(&s);
    let timeout = Duration::from_millis(s.rig.startup_timeout_ms.max(1000) * 4);
    let mut releases: Vec<Release> = Vec::new();
    let steps = t.duration_ns / t.step_ns;
    let publish_every = t.plant_period_ns / t.step_ns;
    let mut states = StateHistory::new(&schedule, publish_every);
    let mut setpoints = Inbox::new(&ports.setpoints);
    let mut next_setpoint = 0;
    let mut k = 0;
    while k < steps {
        releases.clear();
        for j in k..k + publish_every {
            schedule.releases(j, &mut releases);
        }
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
                    let Some(sp) = setpoints.wait_for(ctx, timeout, |sp| sp.header.seq == want, "attitude setpoint")?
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
        states: ctx.bus.subscriber(topic::loop_state(&ctx.scenario), state_buffer(&ctx))?,
        setpoint: ctx.bus.publisher(topic::ATTITUDE_SETPOINT)?,
        internals: ctx.bus.publisher(topic::POSITION_INTERNALS)?.without_wakeup(),
        reference: ctx.bus.publisher(topic::REFERENCE)?.without_wakeup(),
    };
    let start = ctx.ready_and_wait_start()?;
    let Some(mut node) = PositionNode::new(&ctx.scenario) else {
        // A direct reference: the attitude loop owns it; nothing to do but wait for the stop.
        while !ctx.should_stop() {
            std::thread::sleep(Duration::from_millis(20));
        }
        return Ok(());
    };
    let publish = |out: &rig_sim::nodes::PositionOut| -> Result<()> {
        ports.reference.publish(&out.reference)?;
        ports.internals.publish(&out.internals)?;
        ports.setpoint.publish(&out.setpoint)?;
        Ok(())
    };
    let s = ctx.scenario.clone();
    let t = s.timing();
    match s.rig.mode {
        RunMode::Realtime => {
            let clock = Monotonic;
            let period = t.position_period_ns.expect("a position loop");
            let mut periodic = Periodic::new(
                start.t0_mono_ns + ctx.placement.phase_ns,
                period,
                ctx.placement.deadline_ns.unwrap_or(period),
                ctx.placement.wake,
                ctx.placement.miss,
            );
            let mut state_in = Input::new();
            let mut injector = Injector::new(&s, LoopId::Position, period);
            let mut resumes = Resumes::new("position", period, ctx.placement.miss);
            ctx.report_machine_stats();
            while !ctx.should_stop() {
                let Some(cycle) = periodic.wait(&clock) else { continue };
                if let Some(text) = resumes.on_wake(&cycle) {
                    ctx.event(event_kind::DEADLINE_MISS, 2, &text);
                }
                let (missed, repeated, bad) =
                    state_in.take(&ports.states, state_is_finite, |s: &PlantState| s.header.seq)?;
                if crossed_power_of_two(state_in.rejected, bad) {
                    ctx.event(
                        event_kind::INPUT_REJECTED,
                        2,
                        &format!("rejected a non-finite plant state ({} so far)", state_in.rejected),
                    );
                }
                let Some(state) = state_in.last else {
                    let timing = periodic.finish(&cycle, clock.now_ns());
                    ctx.publish_timing(timing, 0);
                    continue;
                };
                let faults = injector.cycle(cycle.cycle);
                let state = injector.input(state, faults.stale_cycles);
                if !cycle.skip && !faults.dropped {
                    let out = node.run(&state, clock.now_ns());
                    Injector::hold(&faults, &clock);
                    if setpoint_is_finite(&out.setpoint) {
                        publish(&out)?;
                    }
                }
                let end = clock.now_ns();
                let mut timing = periodic.finish(&cycle, end);
                Injector::stamp(&faults, &mut timing);
                timing.input_age_ns[0] = cycle.wake_ns.saturating_sub(state.header.mono_time_ns);
                timing.inputs_missed[0] = missed;
                timing.inputs_repeated[0] = repeated;
                ctx.publish_timing(timing, state.header.sim_time_ns);
            }
        }
        RunMode::Lockstep => {
            let mut schedule = FaultSchedule::new(&s);
            let timeout = Duration::from_millis(s.rig.startup_timeout_ms.max(1000) * 4);
            let steps = t.duration_ns / t.step_ns;
            let publish_every = t.plant_period_ns / t.step_ns;
            let mut states = StateHistory::new(&schedule, publish_every);
            let mut releases = Vec::new();
            let mut k = 0;
            while k < steps {
                releases.clear();
                for j in k..k + publish_every {
                    schedule.releases(j, &mut releases);
                }
                let mine: Vec<Release> = releases.iter().filter(|r| r.loop_id == LoopId::Position).copied().collect();
                if !mine.is_empty() {
                    if !states.wait_until(&mut ctx, &ports.states, k, timeout)? {
                        break;
                    }
                    for r in mine {
                        let out = node.run(states.at(r.input_step), 0);
                        publish(&out)?;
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
            wait_for_stop(&mut ctx);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cycle(n: u64, release_ns: u64, wake_ns: u64) -> Cycle {
        Cycle { cycle: n, release_ns, wake_ns, deadline_ns: release_ns + 1_000_000, skip: false, flags: 0 }
    }

    #[test]
    fn a_stall_is_told_once_with_the_releases_missed_and_the_policy() {
        let ms = 1_000_000;
        for (miss, says) in [(MissPolicy::RunLate, "catches up"), (MissPolicy::Skip, "skips ahead")] {
            let mut r = Resumes::new("attitude", ms, miss);
            // On time, then a 300 ms stall after release 10, caught up one release per 10 us.
            assert_eq!(r.on_wake(&cycle(9, 9 * ms, 9 * ms + 40_000)), None);
            let text = r.on_wake(&cycle(10, 10 * ms, 310 * ms + 5_000)).expect("the stall is told");
            assert!(text.contains("300 later release(s)") && text.contains(says), "{text}");
            for n in 11..310 {
                assert_eq!(r.on_wake(&cycle(n, n * ms, 310 * ms + (n - 10) * 10_000)), None, "cycle {n}");
            }
            assert_eq!(r.on_wake(&cycle(311, 311 * ms, 311 * ms + 30_000)), None);
            // A second stall is a new event.
            assert!(r.on_wake(&cycle(312, 312 * ms, 315 * ms)).unwrap().contains("(stall 2)"));
        }
    }
}
