//! The plant process: one [`PeriodicTask`] of the cycle runtime in both modes. Realtime, its
//! periods are released by CLOCK_MONOTONIC and it applies the newest rotor command (zero-order
//! hold); lockstep, it owns the clock: each period follows the last at once, and between
//! publishing a state and integrating the period it tells each loop its releases (the explicit
//! schedule of `rig sim`) and takes what they answered. It publishes the state every plant period
//! and records when each command took effect.

use std::time::Duration;

use anyhow::{Context as _, Result};
use rig_contract::msg::*;
use rig_contract::scenario::{ExternalRole, RunMode};
use rig_contract::topic;
use rig_runtime::bus::MAX_BUFFER;
use rig_runtime::bus::{LATEST_BUFFER, Pub, Sub};
use rig_runtime::clock::{Monotonic, monotonic_ns};
use rig_runtime::cycle::{CycleLoop, Input, Next, PeriodicTask, Step, Stepped};
use rig_sensors::SensorMessage;
use rig_sim::monitor::DivergenceMonitor;
use rig_sim::nodes::PlantNode;
use rig_sim::release::Releaser;
use rig_sim::schedule::{FaultSchedule, LoopId, Release, Schedule};

use crate::common::{Ctx, ProcessArgs, lockstep_wait};

struct Ports {
    state: Pub<PlantState>,
    /// `[sensors]`: the estimate, and what the sensors delivered.
    sensors: Option<SensorPorts>,
    actuation: Pub<Actuation>,
    battery: Option<Pub<BatteryState>>,
    commands: Sub<RotorCommand>,
    references: Sub<Reference>,
    acks: Sub<StepAck>,
    /// Lockstep: each loop's releases, told (`attitude/release`, `position/release`).
    releases: Option<Releases>,
}

struct Releases {
    attitude: Pub<LoopRelease>,
    position: Pub<LoopRelease>,
}

impl Releases {
    fn publish(&self, r: &LoopRelease) -> Result<()> {
        Ok(if r.role == Role::Attitude as u32 { self.attitude.publish(r) } else { self.position.publish(r) }?)
    }
}

struct SensorPorts {
    estimate: Pub<PlantState>,
    imu: Pub<ImuSample>,
    fix: Pub<PositionFix>,
}

impl Ports {
    /// The sensor messages delivered since the last call.
    fn publish_sensors(&self, node: &mut PlantNode) -> Result<()> {
        let Some(p) = &self.sensors else { return Ok(()) };
        let mut result = Ok(());
        node.take_sensor_messages(|m| {
            let r = match m {
                SensorMessage::Imu(s) => p.imu.publish(s),
                SensorMessage::Fix(f) => p.fix.publish(f),
            };
            if result.is_ok() {
                result = r;
            }
        });
        Ok(result?)
    }

    /// The true state, then (with sensors) its estimate: the loops read one of the two.
    fn publish_state(&self, node: &PlantNode, state: &PlantState) -> Result<()> {
        self.state.publish(state)?;
        if let (Some(p), Some(e)) = (&self.sensors, node.estimate_of(state)) {
            p.estimate.publish(&e)?;
        }
        if let (Some(p), Some(b)) = (&self.battery, node.battery_of(state)) {
            p.publish(&b)?;
        }
        Ok(())
    }
}

/// Runs the plant process to the end of the run.
pub fn main(args: ProcessArgs) -> Result<()> {
    let mut ctx = Ctx::join(Role::Plant, &args)?;
    // Lockstep's loops wake on their releases, published after the state they name, and the
    // recorder polls: a state's wake-up (about 8 us) would be paid every period for no one.
    let lockstep = ctx.scenario.rig.mode == RunMode::Lockstep;
    let state_port = |p: Pub<PlantState>| if lockstep { p.without_wakeup() } else { p };
    let ports = Ports {
        state: state_port(ctx.bus.publisher(&topic::PLANT_STATE)?),
        sensors: match &ctx.scenario.sensors {
            Some(_) => Some(SensorPorts {
                estimate: state_port(ctx.bus.publisher(&topic::ESTIMATED_STATE)?),
                imu: ctx.bus.publisher(&topic::IMU)?.without_wakeup(),
                fix: ctx.bus.publisher(&topic::POSITION_FIX)?.without_wakeup(),
            }),
            None => None,
        },
        actuation: ctx.bus.publisher(&topic::PLANT_ACTUATION)?.without_wakeup(),
        battery: ctx
            .scenario
            .battery
            .as_ref()
            .map(|_| ctx.bus.publisher(&topic::BATTERY).map(Pub::without_wakeup))
            .transpose()?,
        commands: ctx.bus.subscriber(&topic::ROTOR_COMMAND, LATEST_BUFFER)?,
        references: ctx.bus.subscriber(&topic::REFERENCE, LATEST_BUFFER)?,
        acks: ctx.bus.subscriber(&topic::STEP_ACK, LATEST_BUFFER)?,
        releases: match ctx.scenario.rig.mode {
            RunMode::Lockstep => Some(Releases {
                attitude: ctx.bus.publisher(&topic::ATTITUDE_RELEASE)?,
                position: ctx.bus.publisher(&topic::POSITION_RELEASE)?,
            }),
            RunMode::Realtime => None,
        },
    };
    let start = ctx.ready_and_wait_start()?;
    run(&mut ctx, &ports, start.t0_mono_ns)
}

/// The plant's period: (realtime) apply the newest good command, publish the state of its first
/// step, then off the measured path (lockstep: once the releases of the period are answered)
/// integrate the period.
struct PlantTask<'a> {
    ports: &'a Ports,
    node: PlantNode,
    monitor: DivergenceMonitor,
    step_ns: u64,
    steps_per_period: u64,
    periods: u64,
    /// The first step of the latest period stepped.
    reached: u64,
    /// The sequence number of the latest state published.
    published: Option<u64>,
    /// Lockstep: what the plant, which owns the clock, waits for between two periods.
    lockstep: Option<Answers<'a>>,
}

/// Lockstep: the releases the plant tells each period and the answers it takes before going on.
struct Answers<'a> {
    told: &'a Releases,
    schedule: FaultSchedule,
    releases: Vec<Release>,
    releaser: Releaser,
    commands: Inbox<'a, RotorCommand>,
    command_timeout: Duration,
    command_what: String,
    next_command: u64,
    acks: &'a Sub<StepAck>,
    ack_timeout: Duration,
    /// The newest state the recorder has taken everything of.
    acked_through: Option<u64>,
    /// How many periods the plant may run ahead of the recorder's acknowledgements.
    ack_window: u64,
}

/// How many plant periods the plant may run ahead of the recorder: every period waited for is a
/// wake-up on the step's path, and the recorder, on its own core, keeps up in bursts. Bounded so
/// that a window of messages of any per-step topic fits the recorder's subscriber buffers.
fn ack_window(steps_per_period: u64) -> u64 {
    ((MAX_BUFFER as u64 / 2) / steps_per_period.max(1)).clamp(1, 64)
}

impl Answers<'_> {
    /// Tells each loop its releases of the period starting at step `k`, then takes the attitude
    /// loop's command for each (numbered from 0, one per release: faults may drop releases or
    /// move them in the period), in release order. `false` when asked to stop.
    fn collect(&mut self, ctx: &mut Ctx, node: &mut PlantNode, k: u64, step_ns: u64) -> Result<bool> {
        self.schedule.releases_of_period(k, self.releaser.publish_every(), &mut self.releases);
        for r in &self.releases {
            self.told.publish(&self.releaser.tell(r, monotonic_ns()))?;
        }
        for r in self.releases.iter().filter(|r| r.loop_id == LoopId::Attitude) {
            let want = self.next_command;
            let Some(cmd) = self
                .commands
                .wait_for(ctx, self.command_timeout, |c| c.header.seq == want, &self.command_what)
                .with_context(|| format!("answer {want} to release {want} (step {}) missing", r.step))?
            else {
                return Ok(false);
            };
            self.next_command += 1;
            if let Some(effect) = r.effect_step {
                node.submit(cmd, cmd.source_state_sim_time_ns / step_ns, effect);
            }
        }
        Ok(true)
    }

    /// Waits until the recorder has taken everything of state `seq`; `false` when asked to stop.
    fn acknowledged(&mut self, ctx: &mut Ctx, seq: u64) -> Result<bool> {
        let until = monotonic_ns() + self.ack_timeout.as_nanos() as u64;
        loop {
            self.acks.drain(|a| self.acked_through = self.acked_through.max(Some(a.state_seq)))?;
            if self.acked_through.is_some_and(|a| a >= seq) {
                return Ok(true);
            }
            if ctx.should_stop() {
                return Ok(false);
            }
            if monotonic_ns() > until {
                anyhow::bail!(
                    "lockstep: no recorder's step acknowledgement of state {seq} within {} s: is the recorder stuck or gone?",
                    self.ack_timeout.as_secs()
                );
            }
            self.acks.wait(Duration::from_millis(20));
        }
    }
}

impl PeriodicTask for PlantTask<'_> {
    type Shell = Ctx;
    type Input = RotorCommand;
    type Output = PlantState;
    type Error = anyhow::Error;
    const NEEDS_INPUT: bool = false;
    const SKIPPABLE: bool = false;

    fn drain_others(&mut self, _: &mut Ctx) -> Result<()> {
        self.ports.references.drain(|r| self.monitor.reference(&r))?;
        Ok(())
    }

    fn step(&mut self, ctx: &mut Ctx, step: &Step<'_, RotorCommand>) -> Result<Stepped<PlantState>> {
        let k = step.release * self.steps_per_period;
        self.reached = k;
        let now = step.clock.now_ns();
        if self.lockstep.is_none() {
            // The newest command; older ones that arrived in the same period never act (counted).
            if let Some(c) = step.fresh {
                self.node.failsafe.command_arrived(now, k * self.step_ns);
                self.node.submit(*c, c.source_state_sim_time_ns / self.step_ns, k);
            }
            self.node.failsafe.watch(now, k * self.step_ns);
            log_failsafe_notices(ctx, &mut self.node);
        }
        let mut state = self.node.publish_state(k, step.clock.now_ns());
        // Every refusal is counted (and told, rate-limited) by the runtime; it flags this state.
        if step.refused {
            state.flags |= state_flags::INPUT_REJECTED;
        }
        if diverged(ctx, &self.monitor, &state) {
            return Ok(Stepped::EndRun);
        }
        Ok(Stepped::Output(state))
    }

    fn publish(&mut self, _: &mut Ctx, state: &PlantState) -> Result<()> {
        self.ports.publish_sensors(&mut self.node)?;
        self.published = Some(state.header.seq);
        self.ports.publish_state(&self.node, state)
    }

    fn after(&mut self, ctx: &mut Ctx, step: &Step<'_, RotorCommand>, published: u64) -> Result<Next> {
        let k = step.release * self.steps_per_period;
        let Some(answers) = &mut self.lockstep else {
            // As on the explicit schedule: the state of step k first, then what takes effect at k
            // (the failsafe's command, while engaged).
            self.node.actuate(k, published, |a| {
                let _ = self.ports.actuation.publish(a);
            });
            if step.release == self.periods {
                return Ok(Next::EndRun);
            }
            self.node.set_sensor_clock(published);
            for j in k..k + self.steps_per_period {
                self.node.step(j);
            }
            self.ports.publish_sensors(&mut self.node)?;
            log_scenario_events(ctx, &mut self.node);
            return Ok(Next::Continue);
        };
        if step.release == self.periods {
            // The log holds the whole run before the plant says it stopped.
            answers.acknowledged(ctx, step.release)?;
            return Ok(Next::EndRun);
        }
        if !answers.collect(ctx, &mut self.node, k, self.step_ns)? {
            return Ok(Next::EndRun);
        }
        if let Some(behind) = step.release.checked_sub(answers.ack_window)
            && !answers.acknowledged(ctx, behind)?
        {
            return Ok(Next::EndRun);
        }
        for j in k..k + self.steps_per_period {
            self.node.actuate(j, 0, |a| {
                let _ = self.ports.actuation.publish(a);
            });
            self.node.step(j);
        }
        self.ports.publish_sensors(&mut self.node)?;
        log_failsafe_notices(ctx, &mut self.node);
        log_scenario_events(ctx, &mut self.node);
        Ok(Next::Continue)
    }

    fn timing_sim_time_ns(&self, step: &Step<'_, RotorCommand>) -> u64 {
        step.release * self.steps_per_period * self.step_ns
    }
}

/// The plant's one loop: realtime on its grid from the run's t0, lockstep as fast as its
/// releases are answered.
fn run(ctx: &mut Ctx, ports: &Ports, t0: u64) -> Result<()> {
    let s = ctx.scenario.clone();
    let t = s.timing();
    let steps_per_period = t.plant_period_ns / t.step_ns;
    let (command_timeout, command_what) = lockstep_wait(&s, ExternalRole::Attitude, "rotor command");
    let mut task = PlantTask {
        ports,
        node: PlantNode::new(&s),
        monitor: DivergenceMonitor::new(&s),
        step_ns: t.step_ns,
        steps_per_period,
        periods: t.duration_ns / t.plant_period_ns,
        reached: 0,
        published: None,
        lockstep: ports.releases.as_ref().map(|told| Answers {
            told,
            schedule: FaultSchedule::new(&s),
            releases: Vec::new(),
            releaser: Releaser::new(t.step_ns, steps_per_period),
            commands: Inbox::new(&ports.commands),
            command_timeout,
            command_what,
            next_command: 0,
            acks: &ports.acks,
            ack_timeout: s.rig.peer_wait(),
            acked_through: None,
            ack_window: ack_window(steps_per_period),
        }),
    };
    let mut commands = Input::new(&ports.commands, "rotor command", "the newest good one is applied");
    let ended = match s.rig.mode {
        RunMode::Realtime => {
            // The watchdog on wall time: what a stalled or lost loop looks like from here.
            task.node.failsafe.on_wall_clock(t0);
            ctx.report_machine_stats();
            // The plant's grid is the run's t0 itself: the loops' phases are offsets from it.
            let grid = ctx.release_grid(t0, t.plant_period_ns);
            CycleLoop::realtime("plant", grid, Monotonic).run(ctx, &mut task, &mut commands)?
        }
        RunMode::Lockstep => CycleLoop::free("plant", Monotonic).run(ctx, &mut task, &mut commands)?,
    };
    match &mut task.lockstep {
        None => ctx.event(event_kind::STOPPING, 1, &format!("plant stopping after {} periods", ended.cycles)),
        Some(answers) => {
            // A run that ended early (diverged) too: the log holds every state published, and
            // what answered it, before the plant says it stopped.
            if let Some(seq) = task.published {
                answers.acknowledged(ctx, seq)?;
            }
            // No more releases: an external loop stops computing (the launcher's STOP ends it).
            let k = task.reached;
            answers.told.publish(&answers.releaser.end(LoopId::Attitude, k, monotonic_ns()))?;
            answers.told.publish(&answers.releaser.end(LoopId::Position, k, monotonic_ns()))?;
            // At the sim time it stops: a lockstep log's times are sim times.
            ctx.event_at(event_kind::STOPPING, 1, "plant stopping (lockstep)", k * t.step_ns);
        }
    }
    Ok(())
}

/// Says on the event topic what the watchdog and the failsafe did.
fn log_failsafe_notices(ctx: &mut Ctx, node: &mut PlantNode) {
    for n in node.failsafe.take_notices() {
        ctx.event_at(n.kind, n.level, &n.text, n.at_ns);
    }
}

/// Says on the event topic which `[[events]]` entries started in the steps just integrated.
fn log_scenario_events(ctx: &mut Ctx, node: &mut PlantNode) {
    for (at_ns, text) in node.plant.timeline.take_started() {
        ctx.event_at(event_kind::SCENARIO_EVENT, 1, &format!("{:.3} s: {text}", at_ns as f64 * 1e-9), at_ns);
    }
}

/// Whether `state` is past a divergence bound; if so, says so on the event topic (which ends the run).
fn diverged(ctx: &mut Ctx, monitor: &DivergenceMonitor, state: &PlantState) -> bool {
    let Some(reason) = monitor.check(state) else { return false };
    ctx.event(
        event_kind::DIVERGED,
        3,
        &format!("diverged at {:.3} s: {reason}", state.header.sim_time_ns as f64 * 1e-9),
    );
    true
}

/// A lockstep subscription that keeps what arrived before it was wanted: a plant period can hold
/// several messages of one topic (two rotor commands of a late and an on-time release), and a
/// drain must not lose the second while looking for the first.
pub struct Inbox<'a, T: iceoryx2::prelude::ZeroCopySend + std::fmt::Debug + 'static> {
    pub sub: &'a Sub<T>,
    held: std::collections::VecDeque<T>,
}

impl<'a, T: iceoryx2::prelude::ZeroCopySend + Copy + std::fmt::Debug + 'static> Inbox<'a, T> {
    pub fn new(sub: &'a Sub<T>) -> Self {
        Self { sub, held: Default::default() }
    }

    /// Waits for the first message matching `want`; everything before it is dropped, everything
    /// after it kept. `None` when asked to stop.
    pub fn wait_for(
        &mut self,
        ctx: &mut Ctx,
        timeout: Duration,
        want: impl Fn(&T) -> bool,
        what: &str,
    ) -> Result<Option<T>> {
        let until = monotonic_ns() + timeout.as_nanos() as u64;
        loop {
            if let Some(i) = self.held.iter().position(&want) {
                let m = self.held[i];
                self.held.drain(..=i);
                return Ok(Some(m));
            }
            self.held.clear();
            self.sub.drain(|m| self.held.push_back(m))?;
            if !self.held.is_empty() {
                continue;
            }
            if ctx.should_stop() {
                return Ok(None);
            }
            if monotonic_ns() > until {
                anyhow::bail!("lockstep: no {what} within {} s: is a peer process stuck or gone?", timeout.as_secs());
            }
            self.sub.wait(Duration::from_millis(20));
        }
    }
}

/// Waits until a message matching `want` arrives (whatever else arrived is dropped); `None` when
/// asked to stop.
pub fn wait_for<T: iceoryx2::prelude::ZeroCopySend + Copy + std::fmt::Debug + 'static>(
    ctx: &mut Ctx,
    sub: &Sub<T>,
    timeout: Duration,
    want: impl Fn(&T) -> bool,
    what: &str,
) -> Result<Option<T>> {
    Inbox::new(sub).wait_for(ctx, timeout, want, what)
}
