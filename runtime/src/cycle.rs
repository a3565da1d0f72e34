//! The cycle of a periodic task, one loop for every mode: the runtime owns the sequence, the task
//! supplies only its step. What releases a cycle is the loop's [`Pace`]: the wall clock's grid or
//! a sample that opens a period (realtime), or the plant's told releases (lockstep, as PX4's
//! lockstep scheduler makes the simulator the clock). Every cycle of a [`CycleLoop`]:
//!
//! 1. stop? A signal or the launcher's STOP ([`Shell::should_stop`]), asked before every wait.
//! 2. Release: the next absolute release of the grid ([`Periodic`]); for a data-triggered loop a
//!    sample of the task's input that opens one of its periods; in lockstep the next
//!    [`LoopRelease`] the plant tells, with the input it names by sequence number, or (the plant,
//!    which owns the clock) at once. A clock-triggered wake after more of its releases passed
//!    (SIGSTOP, a host stall) is told once per stall.
//! 3. Drain: the task's [`Input`] (non-finite samples refused, counted and told at the 1st, 2nd,
//!    4th, ... refusal; the newest good sample kept), then its other inputs
//!    ([`PeriodicTask::drain_others`], each an [`Input`] too).
//! 4. Faults: what the shell's [`FaultSource`] injects into this release (`[noise.<loop>]`): a
//!    dropped cycle, a stale input, compute and publication delays. In lockstep the plant's
//!    schedule has drawn them already: the told release names the input and the effect.
//! 5. Step and publish ([`PeriodicTask::step`], [`PeriodicTask::publish`]), unless the miss policy
//!    skips the cycle or a fault drops it; the injected delays are spent between the two.
//! 6. The end stamp, then the rest of the task's cycle off the measured path
//!    ([`PeriodicTask::after`]: the plant integrates its next period there; in lockstep it first
//!    collects what its releases answered).
//! 7. Realtime: the cycle's [`LoopTiming`] (injected faults, input ages, missed and repeated
//!    inputs; a deadline miss told at the 1st, 2nd, 4th, ... miss), published
//!    ([`Shell::publish_timing`]). Lockstep's wall time means nothing to the run: no record.
//!
//! Nothing here knows a plant, a law or a topic: the process shell supplies its node and ports
//! as a [`PeriodicTask`], its events and timing records as a [`Shell`], its fault plan as a
//! [`FaultSource`], and in lockstep the source of its releases.

use std::collections::VecDeque;
use std::time::Duration;

use iceoryx2::prelude::ZeroCopySend;
use rig_contract::msg::{LoopRelease, LoopTiming, NO_SEQ, event_kind, release_flags, timing_flags};

use crate::bus::{BusError, Sub};
use crate::clock::Clock;
use crate::periodic::{Cycle, MissPolicy, Periodic};

/// A message a task reads: any message of the catalogue, checked at the door (finite) and stamped
/// by its publisher (its header).
pub use rig_contract::catalogue::Message as Sample;

/// Where an input's samples come from: a bus subscription, or a test's queue.
pub trait Source<T> {
    /// Hands every sample received so far to `f`, oldest first.
    fn drain(&self, f: &mut dyn FnMut(T)) -> Result<(), BusError>;
    /// Sleeps until a sample arrives or `timeout` passes; whether one arrived.
    fn wait(&self, timeout: Duration) -> bool;
}

impl<T: ZeroCopySend + Copy + std::fmt::Debug + 'static> Source<T> for Sub<T> {
    fn drain(&self, f: &mut dyn FnMut(T)) -> Result<(), BusError> {
        Sub::drain(self, f).map(|_| ())
    }
    fn wait(&self, timeout: Duration) -> bool {
        Sub::wait(self, timeout)
    }
}

impl<T, S: Source<T>> Source<T> for &S {
    fn drain(&self, f: &mut dyn FnMut(T)) -> Result<(), BusError> {
        (*self).drain(f)
    }
    fn wait(&self, timeout: Duration) -> bool {
        (*self).wait(timeout)
    }
}

/// Whether a count that just grew by `added` to `total` passed a power of two: what may happen
/// every cycle is told at the 1st, 2nd, 4th, 8th, ... time, and every time is still counted.
fn crossed_power_of_two(total: u64, added: u64) -> bool {
    added > 0 && (total + 1 - added..=total).any(u64::is_power_of_two)
}

/// One input of a task: drained every cycle, its non-finite samples refused (counted, and told on
/// the event topic at the 1st, 2nd, 4th, ... refusal), its newest good sample kept.
pub struct Input<T, S> {
    source: S,
    what: &'static str,
    instead: &'static str,
    newest: Option<T>,
    rejected: u64,
    /// Lockstep: the good samples of the last few periods, oldest first, for a told release to
    /// name one (a stale input reaches back); empty and unused in realtime.
    kept: VecDeque<T>,
    keep: usize,
    /// The highest sequence number that arrived, refused ones included.
    last_seq: Option<u64>,
}

/// What one drain of an [`Input`] took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drained<T> {
    /// The newest good sample that arrived since the previous drain.
    pub fresh: Option<T>,
    /// Good samples that arrived since the previous drain.
    pub good: u32,
    /// Samples refused in this drain.
    pub refused: u64,
}

impl<T: Sample, S: Source<T>> Input<T, S> {
    /// An input of `source` named `what` in events ("plant state"); `instead` says what the task
    /// does with a refused sample ("the last good one is held").
    pub fn new(source: S, what: &'static str, instead: &'static str) -> Self {
        Self { source, what, instead, newest: None, rejected: 0, kept: VecDeque::new(), keep: 0, last_seq: None }
    }

    /// Keeps the last `n` good samples, for a lockstep loop whose releases name the one to read.
    pub fn keeping(mut self, n: usize) -> Self {
        self.keep = n;
        self.kept = VecDeque::with_capacity(n);
        self
    }

    /// Takes everything that arrived: keeps the newest finite sample, refuses the others.
    pub fn drain(&mut self, shell: &mut impl Shell) -> Result<Drained<T>, BusError> {
        let mut taken = Drained { fresh: None, good: 0, refused: 0 };
        let (kept, keep, last_seq) = (&mut self.kept, self.keep, &mut self.last_seq);
        self.source.drain(&mut |m: T| {
            *last_seq = Some(m.header().seq);
            if m.all_finite() {
                taken.good += 1;
                taken.fresh = Some(m);
                if keep > 0 {
                    if kept.len() == keep {
                        kept.pop_front();
                    }
                    kept.push_back(m);
                }
            } else {
                taken.refused += 1;
            }
        })?;
        self.rejected += taken.refused;
        if crossed_power_of_two(self.rejected, taken.refused) {
            let text = format!("rejected a non-finite {} ({} so far); {}", self.what, self.rejected, self.instead);
            shell.event(event_kind::INPUT_REJECTED, 2, &text);
        }
        if taken.fresh.is_some() {
            self.newest = taken.fresh;
        }
        Ok(taken)
    }

    /// The newest good sample received so far.
    pub fn newest(&self) -> Option<&T> {
        self.newest.as_ref()
    }

    /// The sample a told release names, once it (or a later one) has arrived: the newest kept
    /// good one at or before `seq` (a refused sample leaves the one before it in effect, as in
    /// realtime). `None` while `seq` has not arrived; an error when it is no longer kept.
    fn told(&self, seq: u64) -> Result<Option<T>, BusError> {
        if self.last_seq.is_none_or(|l| l < seq) {
            return Ok(None);
        }
        match self.kept.iter().rev().find(|m| m.header().seq <= seq) {
            Some(m) => Ok(Some(*m)),
            // Older than all kept: the loop fell further behind its releases than it keeps.
            None if self.kept.front().is_some_and(|f| f.header().seq > seq) => {
                Err(BusError::Lost { what: format!("{} {seq}", self.what), kept: self.keep })
            }
            // Refused, and no good one before it: the first good one (a controller holds it).
            None => Ok(self.kept.front().copied()),
        }
    }
}

/// Where a cycle's messages go: the process's run events and timing records.
pub trait Shell {
    /// Whether to stop: a signal, or the launcher's STOP.
    fn should_stop(&mut self) -> bool;
    /// A run event: [`event_kind`], level (1 info, 2 warning, 3 error), text.
    fn event(&mut self, kind: u32, level: u32, text: &str);
    /// Publishes one cycle's timing record, stamped with sim time `sim_time_ns`.
    fn publish_timing(&mut self, timing: LoopTiming, sim_time_ns: u64);
}

/// The faults injected into one release (`[noise.<loop>]`), as the explicit schedule of `rig sim`
/// and lockstep draws them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Injected {
    /// The cycle does not run.
    pub dropped: bool,
    /// Extra busy time after the step, ns (spun on the loop's CPU).
    pub compute_delay_ns: u64,
    /// Extra wait before the output is published, ns (slept).
    pub publication_delay_ns: u64,
    /// Read the input of this many cycles ago (0: the newest).
    pub stale_cycles: u32,
}

/// A loop's fault plan: the shell's mapping of the scenario's `[noise.<loop>]`.
pub trait FaultSource {
    /// The faults of release `release` (asked in non-decreasing order).
    fn at(&mut self, release: u64) -> Injected;
    /// The most cycles an input may be made stale by: how many the loop keeps.
    fn max_stale_cycles(&self) -> u32;
}

/// What a task's step sees of its cycle.
pub struct Step<'a, I> {
    /// The release the cycle serves: the grid's cycle number, or for a data-triggered loop the
    /// period its triggering sample opens. The fault plan's and the plant's counter.
    pub release: u64,
    /// The input to compute on: the newest good sample, or an older one when a stale fault says
    /// so; `None` before the first good one (only for a task that runs without, see
    /// [`PeriodicTask::NEEDS_INPUT`]).
    pub input: Option<&'a I>,
    /// The newest good sample that arrived since the previous cycle.
    pub fresh: Option<&'a I>,
    /// Samples of the input were refused in this cycle.
    pub refused: bool,
    /// Lockstep: the release the plant told (the step it runs at, the input it reads, where its
    /// output takes effect); `None` in realtime and for the plant itself.
    pub told: Option<&'a LoopRelease>,
    pub clock: &'a dyn Clock,
}

/// What a step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stepped<O> {
    /// An output, to be published.
    Output(O),
    /// The run ends here, nothing published and no timing record (a plant that diverged).
    EndRun,
}

/// Whether the loop goes on after a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    Continue,
    /// This was the last cycle: its timing record is published, then the loop ends.
    EndRun,
}

/// A periodic task: what a process supplies to its [`CycleLoop`].
pub trait PeriodicTask {
    /// The process shell the task runs in (its events).
    type Shell: Shell;
    /// The input every cycle reads: the one its timing counts, a stale fault replaces and a
    /// data-triggered loop is released by.
    type Input: Sample;
    /// What one step produces.
    type Output;
    type Error: From<BusError>;

    /// Whether a cycle before the first good input produces nothing (a controller: nothing to fly
    /// with; only its timing is published) or steps without it (the plant: no command yet).
    const NEEDS_INPUT: bool = true;
    /// Whether a cycle the miss policy `skip` skips goes without its step (a controller) or steps
    /// anyway (the plant: physics cannot skip a period), only flagged.
    const SKIPPABLE: bool = true;

    /// Drains the task's other inputs, each an [`Input`] of its own (the attitude loop's setpoints).
    fn drain_others(&mut self, _shell: &mut Self::Shell) -> Result<(), Self::Error> {
        Ok(())
    }

    /// Computes the cycle's output.
    fn step(
        &mut self,
        shell: &mut Self::Shell,
        step: &Step<'_, Self::Input>,
    ) -> Result<Stepped<Self::Output>, Self::Error>;

    /// Publishes the output (after any injected delay); the cycle's end is stamped right after.
    fn publish(&mut self, shell: &mut Self::Shell, output: &Self::Output) -> Result<(), Self::Error>;

    /// The rest of a cycle that stepped, after its end stamp `end_ns`, off the measured path.
    fn after(
        &mut self,
        _shell: &mut Self::Shell,
        _step: &Step<'_, Self::Input>,
        _end_ns: u64,
    ) -> Result<Next, Self::Error> {
        Ok(Next::Continue)
    }

    /// The sim time of the cycle's timing record: by default its input's.
    fn timing_sim_time_ns(&self, step: &Step<'_, Self::Input>) -> u64 {
        step.input.map_or(0, |i| i.header().sim_time_ns)
    }

    /// When the second input in effect was published, for [`LoopTiming::input_age_ns`]`[1]`.
    fn second_input_mono_ns(&self) -> Option<u64> {
        None
    }
}

/// What releases a realtime loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trigger {
    /// The absolute releases of its grid.
    Clock,
    /// A sample of its input whose sim time starts one of its periods (the release is the
    /// sample's stamp).
    Data,
}

/// How a loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ended {
    /// Cycles run (in realtime: whose timing record was published).
    pub cycles: u64,
}

/// What releases a loop's cycles: the clock the same loop runs on in each mode.
enum Pace<'a> {
    /// Realtime: the grid on the wall clock, or (data-triggered) the samples that open a period.
    Realtime { periodic: Periodic, trigger: Trigger },
    /// Lockstep: the releases the plant tells, each naming the input sample to read; a release
    /// that does not come within `timeout` is an error (a peer stuck or gone).
    Told {
        releases: &'a dyn Source<LoopRelease>,
        timeout: Duration,
        what: &'static str,
        pending: VecDeque<LoopRelease>,
    },
    /// Lockstep's plant, which owns the clock: each cycle follows the last at once (its `after`
    /// waits for what its releases answered).
    Free,
}

/// The loop of one [`PeriodicTask`], in every mode: release, drain, faults, step, stamp, timing.
pub struct CycleLoop<'a, C: Clock> {
    name: &'static str,
    pace: Pace<'a>,
    clock: C,
    tell_stalls: bool,
    tell_deadline_misses: bool,
    faults: Option<Box<dyn FaultSource + 'a>>,
    stalls: Stalls,
    /// The sample a data-triggered loop last ran on: it runs once on each.
    last_trigger_seq: u64,
    /// Cycles released so far (the lockstep plant's release counter).
    released: u64,
}

impl<'a, C: Clock> CycleLoop<'a, C> {
    /// A realtime clock-triggered loop named `name` in events ("attitude"), on `periodic`'s grid;
    /// it tells nothing of its own timing until asked to.
    pub fn realtime(name: &'static str, periodic: Periodic, clock: C) -> Self {
        let stalls = Stalls::new(name, periodic.period_ns, periodic.miss);
        Self::with_pace(name, Pace::Realtime { periodic, trigger: Trigger::Clock }, clock, stalls)
    }

    /// A lockstep loop released by the plant's told `releases` (`attitude/release`), each read
    /// within `timeout`; `what` names their sender in the error ("the plant's releases"). Its
    /// input must keep enough samples for the stalest release ([`Input::keeping`]).
    pub fn told(
        name: &'static str,
        releases: &'a dyn Source<LoopRelease>,
        timeout: Duration,
        what: &'static str,
        clock: C,
    ) -> Self {
        let pace = Pace::Told { releases, timeout, what, pending: VecDeque::new() };
        Self::with_pace(name, pace, clock, Stalls::new(name, 1, MissPolicy::RunLate))
    }

    /// Lockstep's plant: released again as soon as a cycle ends; the task reads its inputs itself.
    pub fn free(name: &'static str, clock: C) -> Self {
        Self::with_pace(name, Pace::Free, clock, Stalls::new(name, 1, MissPolicy::RunLate))
    }

    fn with_pace(name: &'static str, pace: Pace<'a>, clock: C, stalls: Stalls) -> Self {
        Self {
            name,
            pace,
            clock,
            stalls,
            tell_stalls: false,
            tell_deadline_misses: false,
            faults: None,
            last_trigger_seq: NO_SEQ,
            released: 0,
        }
    }

    /// Realtime: what releases the loop (its grid by default).
    pub fn triggered_by(mut self, trigger: Trigger) -> Self {
        if let Pace::Realtime { trigger: t, .. } = &mut self.pace {
            *t = trigger;
        }
        self
    }

    /// Tell a clock-triggered wake after later releases had passed, once per stall.
    pub fn telling_stalls(mut self) -> Self {
        self.tell_stalls = true;
        self
    }

    /// Tell deadline misses at the 1st, 2nd, 4th, ... one.
    pub fn telling_deadline_misses(mut self) -> Self {
        self.tell_deadline_misses = true;
        self
    }

    /// Inject `faults` (none: no fault is injected). Realtime only: lockstep's faults are in the
    /// releases the plant tells.
    pub fn with_faults(mut self, faults: impl FaultSource + 'a) -> Self {
        self.faults = Some(Box::new(faults));
        self
    }

    /// Runs `task` on `input` until a stop request, the task ends the run or (lockstep) the plant
    /// tells the last release.
    pub fn run<T: PeriodicTask, S: Source<T::Input>>(
        mut self,
        shell: &mut T::Shell,
        task: &mut T,
        input: &mut Input<T::Input, S>,
    ) -> Result<Ended, T::Error> {
        let mut history = History::new(self.faults.as_ref().map_or(0, |f| f.max_stale_cycles()));
        let mut ended = Ended { cycles: 0 };
        while !shell.should_stop() {
            let released = match self.release(shell, input)? {
                Wake::Cycle(r) => r,
                Wake::Nothing => continue,
                Wake::End => return Ok(ended),
            };
            let Released { cycle, release, drained, told } = released;
            task.drain_others(shell)?;
            let newest = input.newest().copied();
            // Lockstep: the sample the release names; realtime: the newest, or a stale one.
            let faults =
                self.faults.as_mut().filter(|_| cycle.is_some()).map_or_else(Injected::default, |f| f.at(release));
            let used = match &told {
                Some(r) => Some(self.wait_told(shell, input, r)?),
                None => newest.map(|s| history.read(s, faults.stale_cycles)),
            };
            if T::NEEDS_INPUT && used.is_none() {
                // Nothing to compute on yet: the cycle has only its timing.
                if let (Some(c), Pace::Realtime { periodic, .. }) = (&cycle, &mut self.pace) {
                    shell.publish_timing(periodic.finish(c, self.clock.now_ns()), 0);
                }
                ended.cycles += 1;
                continue;
            }
            let step = Step {
                release,
                input: used.as_ref(),
                fresh: drained.fresh.as_ref(),
                refused: drained.refused > 0,
                told: told.as_ref(),
                clock: &self.clock,
            };
            let mut next = Next::Continue;
            let end = if (cycle.is_some_and(|c| c.skip) && T::SKIPPABLE) || faults.dropped {
                self.clock.now_ns()
            } else {
                let Stepped::Output(output) = task.step(shell, &step)? else { return Ok(ended) };
                hold(&faults, &self.clock);
                task.publish(shell, &output)?;
                let end = self.clock.now_ns();
                if let Some(s) = newest {
                    self.last_trigger_seq = s.header().seq;
                }
                next = task.after(shell, &step, end)?;
                end
            };
            if let Some(c) = &cycle {
                let sim_time_ns = task.timing_sim_time_ns(&step);
                let published_ns = [used.map(|s| s.header().mono_time_ns), task.second_input_mono_ns()];
                let timing = self.record(shell, c, end, &faults, &drained, published_ns);
                shell.publish_timing(timing, sim_time_ns);
            }
            ended.cycles += 1;
            if next == Next::EndRun {
                return Ok(ended);
            }
        }
        Ok(ended)
    }

    /// Waits for the next release and drains the input: the cycle (realtime), the release it
    /// serves and what the drain took.
    fn release<I: Sample, S: Source<I>>(
        &mut self,
        shell: &mut impl Shell,
        input: &mut Input<I, S>,
    ) -> Result<Wake<I>, BusError> {
        match &mut self.pace {
            Pace::Realtime { periodic, trigger: Trigger::Clock } => {
                let Some(c) = periodic.wait(&self.clock) else { return Ok(Wake::Nothing) };
                if self.tell_stalls
                    && let Some(text) = self.stalls.on_wake(&c)
                {
                    shell.event(event_kind::DEADLINE_MISS, 2, &text);
                }
                let drained = input.drain(shell)?;
                Ok(Wake::Cycle(Released { cycle: Some(c), release: c.cycle, drained, told: None }))
            }
            Pace::Realtime { periodic, trigger: Trigger::Data } => {
                if !input.source.wait(Duration::from_millis(100)) {
                    return Ok(Wake::Nothing);
                }
                let drained = input.drain(shell)?;
                let Some(h) = input.newest().map(|s| *s.header()) else { return Ok(Wake::Nothing) };
                if h.seq == self.last_trigger_seq || h.sim_time_ns % periodic.period_ns != 0 {
                    return Ok(Wake::Nothing);
                }
                let cycle = periodic.begin_data(h.mono_time_ns, self.clock.now_ns());
                let release = h.sim_time_ns / periodic.period_ns;
                Ok(Wake::Cycle(Released { cycle: Some(cycle), release, drained, told: None }))
            }
            Pace::Told { releases, timeout, what, pending } => {
                let until = self.clock.now_ns() + timeout.as_nanos() as u64;
                let told = loop {
                    // One release per cycle: the rest wait their turn.
                    if pending.is_empty() {
                        releases.drain(&mut |r| pending.push_back(r))?;
                    }
                    if let Some(r) = pending.pop_front() {
                        break Some(r);
                    }
                    if shell.should_stop() {
                        break None;
                    }
                    if self.clock.now_ns() > until {
                        return Err(BusError::Timeout {
                            what: format!("{what} to the {} loop", self.name),
                            waited_s: timeout.as_secs_f64(),
                        });
                    }
                    releases.wait(Duration::from_millis(20));
                };
                let Some(r) = told else { return Ok(Wake::Nothing) };
                if r.flags & release_flags::END != 0 {
                    return Ok(Wake::End);
                }
                let drained = input.drain(shell)?;
                Ok(Wake::Cycle(Released { cycle: None, release: r.header.seq, drained, told: Some(r) }))
            }
            Pace::Free => {
                let release = self.released;
                self.released += 1;
                Ok(Wake::Cycle(Released {
                    cycle: None,
                    release,
                    drained: Drained { fresh: None, good: 0, refused: 0 },
                    told: None,
                }))
            }
        }
    }

    /// The input a told release names, waiting for it (published before the release, on another
    /// topic, so it may be a moment behind).
    fn wait_told<I: Sample, S: Source<I>>(
        &self,
        shell: &mut impl Shell,
        input: &mut Input<I, S>,
        r: &LoopRelease,
    ) -> Result<I, BusError> {
        let Pace::Told { timeout, .. } = &self.pace else { unreachable!("told releases come only from a told pace") };
        let until = self.clock.now_ns() + timeout.as_nanos() as u64;
        loop {
            if let Some(m) = input.told(r.state_seq)? {
                return Ok(m);
            }
            if self.clock.now_ns() > until || shell.should_stop() {
                return Err(BusError::Timeout {
                    what: format!(
                        "{} {} named by release {} of the {} loop",
                        input.what, r.state_seq, r.header.seq, self.name
                    ),
                    waited_s: timeout.as_secs_f64(),
                });
            }
            input.source.wait(Duration::from_millis(20));
            input.drain(shell)?;
        }
    }

    /// The timing record of a cycle that ended at `end_ns`; a deadline miss told. `published_ns`:
    /// when the input used and the task's second input were published.
    fn record<I>(
        &mut self,
        shell: &mut impl Shell,
        cycle: &Cycle,
        end_ns: u64,
        faults: &Injected,
        drained: &Drained<I>,
        published_ns: [Option<u64>; 2],
    ) -> LoopTiming {
        let Pace::Realtime { periodic, trigger } = &mut self.pace else {
            unreachable!("only a realtime cycle has timing")
        };
        let mut timing = periodic.finish(cycle, end_ns);
        stamp(faults, &mut timing);
        timing.input_age_ns = published_ns.map(|p| p.map_or(u64::MAX, |m| cycle.wake_ns.saturating_sub(m)));
        // A data-triggered cycle took the one sample that released it.
        if *trigger == Trigger::Clock {
            timing.inputs_missed[0] = drained.good.saturating_sub(1);
            timing.inputs_repeated[0] = u32::from(drained.good == 0);
        }
        if self.tell_deadline_misses
            && timing.flags & timing_flags::DEADLINE_MISSED != 0
            && crossed_power_of_two(timing.misses_total, 1)
        {
            let text = format!(
                "{} deadline missed ({} so far), slack {} µs",
                self.name,
                timing.misses_total,
                timing.slack_ns / 1000
            );
            shell.event(event_kind::DEADLINE_MISS, 2, &text);
        }
        timing
    }
}

/// What a wait for a release brought.
enum Wake<I> {
    Cycle(Released<I>),
    /// Nothing to run (a signal cut the wait; no new sample opened a period).
    Nothing,
    /// Lockstep: the plant told the last release.
    End,
}

/// A cycle released (its realtime timing, if any), the release it serves, what the drain of the
/// input took and, in lockstep, the release as told.
struct Released<I> {
    cycle: Option<Cycle>,
    release: u64,
    drained: Drained<I>,
    told: Option<LoopRelease>,
}

/// The input samples of the last cycles, for a stale fault to read an old one.
struct History<T> {
    samples: VecDeque<T>,
    keep: usize,
}

impl<T: Copy> History<T> {
    fn new(max_stale_cycles: u32) -> Self {
        let keep = max_stale_cycles as usize + 1;
        Self { samples: VecDeque::with_capacity(keep), keep }
    }

    /// Keeps this cycle's `newest` and returns the one `stale` cycles old (the oldest kept, early
    /// in the run).
    fn read(&mut self, newest: T, stale: u32) -> T {
        if self.samples.len() == self.keep {
            self.samples.pop_front();
        }
        self.samples.push_back(newest);
        let back = (stale as usize).min(self.samples.len() - 1);
        self.samples[self.samples.len() - 1 - back]
    }
}

/// After the step: spins for the compute delay, then sleeps for the publication delay.
fn hold(f: &Injected, clock: &impl Clock) {
    if f.compute_delay_ns > 0 {
        let until = clock.now_ns() + f.compute_delay_ns;
        while clock.now_ns() < until {
            std::hint::spin_loop();
        }
    }
    if f.publication_delay_ns > 0 {
        let until = clock.now_ns() + f.publication_delay_ns;
        // A signal cuts the sleep short; the stop check follows the cycle anyway.
        while clock.now_ns() < until && clock.sleep_until(until) {}
    }
}

/// Marks what was injected in the cycle's timing record.
fn stamp(f: &Injected, timing: &mut LoopTiming) {
    if f.dropped {
        timing.flags |= timing_flags::FAULT_DROPPED;
    }
    if f.stale_cycles > 0 {
        timing.flags |= timing_flags::FAULT_STALE;
        timing.stale_cycles = f.stale_cycles;
    }
    if f.compute_delay_ns + f.publication_delay_ns > 0 {
        timing.flags |= timing_flags::FAULT_DELAYED;
        timing.injected_compute_ns = f.compute_delay_ns;
        timing.injected_publication_ns = f.publication_delay_ns;
    }
}

/// Stalls told one by one (after that, at powers of two; every one is counted).
const STALLS_TOLD: u64 = 16;

/// Notices a clock-triggered loop waking after more of its own releases already passed (SIGSTOP,
/// a host stall, a higher-priority hog) and says what its miss policy does about them: one event
/// per stall, not per late cycle.
struct Stalls {
    loop_name: &'static str,
    period_ns: u64,
    miss: MissPolicy,
    behind: bool,
    stalls: u64,
}

impl Stalls {
    fn new(loop_name: &'static str, period_ns: u64, miss: MissPolicy) -> Self {
        Self { loop_name, period_ns, miss, behind: false, stalls: 0 }
    }

    /// The event's text when cycle `c` is the first of a stall and is to be told.
    fn on_wake(&mut self, c: &Cycle) -> Option<String> {
        let late_ns = c.wake_ns.saturating_sub(c.release_ns);
        let passed = late_ns / self.period_ns.max(1);
        let was_behind = std::mem::replace(&mut self.behind, passed > 0);
        if passed == 0 || was_behind {
            return None;
        }
        self.stalls += 1;
        if self.stalls > STALLS_TOLD && !self.stalls.is_power_of_two() {
            return None;
        }
        // Short enough that the whole sentence fits an event (`EVENT_TEXT_BYTES`) at any count.
        let policy = match self.miss {
            MissPolicy::RunLate => "run_late: it runs them now, back to back on the newest inputs, then keeps its grid",
            MissPolicy::Skip => "skip: it skips the releases past their deadline (counted, no output)",
        };
        Some(format!(
            "{} loop woke {:.1} ms late at release {}: {passed} later release{} had passed; {policy} (stall {})",
            self.loop_name,
            late_ns as f64 * 1e-6,
            c.cycle,
            if passed == 1 { "" } else { "s" },
            self.stalls
        ))
    }
}

#[cfg(test)]
mod tests {
    use std::cell::{Cell, RefCell};
    use std::rc::Rc;

    use super::*;
    use crate::clock::Manual;
    use crate::periodic::WakeMode;
    use rig_contract::msg::{Header, PlantState};

    const MS: u64 = 1_000_000;

    /// A queue standing in for a subscription.
    #[derive(Default)]
    struct Queue(RefCell<VecDeque<PlantState>>);

    impl Source<PlantState> for Queue {
        fn drain(&self, f: &mut dyn FnMut(PlantState)) -> Result<(), BusError> {
            while let Some(m) = self.0.borrow_mut().pop_front() {
                f(m);
            }
            Ok(())
        }
        fn wait(&self, _: Duration) -> bool {
            !self.0.borrow().is_empty()
        }
    }

    /// A shell that puts `arrivals[i]` on the queue at the `i`-th stop check (one per loop turn)
    /// and stops after the last; what it was told.
    #[derive(Default)]
    struct Log {
        queue: Rc<Queue>,
        arrivals: Vec<Vec<PlantState>>,
        turns: usize,
        events: Vec<String>,
        timing: Vec<(LoopTiming, u64)>,
    }

    impl Log {
        fn new(arrivals: Vec<Vec<PlantState>>) -> Self {
            Self { arrivals, ..Default::default() }
        }
        fn input(&self) -> Input<PlantState, Rc<Queue>> {
            Input::new(self.queue.clone(), "plant state", "the last good one is held")
        }
    }

    impl Source<PlantState> for Rc<Queue> {
        fn drain(&self, f: &mut dyn FnMut(PlantState)) -> Result<(), BusError> {
            self.as_ref().drain(f)
        }
        fn wait(&self, t: Duration) -> bool {
            self.as_ref().wait(t)
        }
    }

    impl Shell for Log {
        fn should_stop(&mut self) -> bool {
            let now = self.arrivals.get(self.turns).cloned();
            self.turns += 1;
            for m in now.iter().flatten() {
                self.queue.0.borrow_mut().push_back(*m);
            }
            now.is_none()
        }
        fn event(&mut self, _kind: u32, _level: u32, text: &str) {
            self.events.push(text.to_string());
        }
        fn publish_timing(&mut self, timing: LoopTiming, sim_time_ns: u64) {
            self.timing.push((timing, sim_time_ns));
        }
    }

    fn state(seq: u64, sim_time_ns: u64) -> PlantState {
        PlantState { header: Header { seq, sim_time_ns, mono_time_ns: seq + 1 }, step: seq, ..Default::default() }
    }

    fn nan() -> PlantState {
        PlantState { position_m: [f64::NAN, 0.0, 0.0], ..Default::default() }
    }

    /// A task that records the input it stepped on; `busy` moves a manual clock by that much in
    /// each step; `plant` makes it run without input and through skips, as the plant does.
    #[derive(Default)]
    struct Echo<'c, const PLANT: bool> {
        stepped: Vec<(u64, Option<u64>)>,
        published: usize,
        end_after: Option<u64>,
        busy: Option<(&'c Manual, u64)>,
    }

    impl<const PLANT: bool> PeriodicTask for Echo<'_, PLANT> {
        type Shell = Log;
        type Input = PlantState;
        type Output = ();
        type Error = BusError;
        const NEEDS_INPUT: bool = !PLANT;
        const SKIPPABLE: bool = !PLANT;

        fn step(&mut self, _: &mut Log, step: &Step<'_, PlantState>) -> Result<Stepped<()>, BusError> {
            self.stepped.push((step.release, step.input.map(|s| s.header.seq)));
            if let Some((clock, ns)) = self.busy {
                clock.advance(ns);
            }
            Ok(Stepped::Output(()))
        }
        fn publish(&mut self, _: &mut Log, _: &()) -> Result<(), BusError> {
            self.published += 1;
            Ok(())
        }
        fn after(&mut self, _: &mut Log, step: &Step<'_, PlantState>, _: u64) -> Result<Next, BusError> {
            Ok(if Some(step.release) == self.end_after { Next::EndRun } else { Next::Continue })
        }
    }

    fn grid(clock: &Manual, deadline_ns: u64, miss: MissPolicy) -> Periodic {
        Periodic::new(clock.now_ns() + MS, MS, deadline_ns, WakeMode::Sleep, miss)
    }

    #[test]
    fn refusals_are_all_counted_and_told_when_the_count_passes_a_power_of_two() {
        let shell = Log::default();
        let mut input = shell.input();
        let push = |n: usize, good: bool| {
            for _ in 0..n {
                shell.queue.0.borrow_mut().push_back(if good { state(0, 0) } else { nan() });
            }
        };
        push(1, true);
        push(5, false);
        let first = input.drain(&mut Log::default()).unwrap();
        assert_eq!((first.good, first.refused, input.newest().map(|s| s.header.seq)), (1, 5, Some(0)));
        let mut told = vec![];
        for refused in [1, 2] {
            push(refused, false);
            let mut log = Log::default();
            input.drain(&mut log).unwrap();
            told.extend(log.events);
        }
        // 5 passed 1, 2 and 4 at once; 6 passes none; 8 is the next.
        assert_eq!(told, ["rejected a non-finite plant state (8 so far); the last good one is held"]);
        assert!(!crossed_power_of_two(3, 0) && crossed_power_of_two(4, 1) && !crossed_power_of_two(6, 2));
    }

    #[test]
    fn a_controller_publishes_only_timing_until_its_first_good_input_then_holds_it() {
        let clock = Manual::new(0);
        let mut shell = Log::new(vec![vec![nan()], vec![], vec![state(7, 7 * MS)], vec![], vec![]]);
        let mut input = shell.input();
        let mut task = Echo::<false>::default();
        let ended = CycleLoop::realtime("attitude", grid(&clock, MS, MissPolicy::RunLate), &clock)
            .run(&mut shell, &mut task, &mut input)
            .unwrap();
        assert_eq!(ended, Ended { cycles: 5 });
        assert_eq!(task.stepped, [(2, Some(7)), (3, Some(7)), (4, Some(7))]);
        assert_eq!(task.published, 3);
        let sim: Vec<u64> = shell.timing.iter().map(|(_, s)| *s).collect();
        assert_eq!(sim, [0, 0, 7 * MS, 7 * MS, 7 * MS]);
        let repeated: Vec<u32> = shell.timing[2..].iter().map(|(t, _)| t.inputs_repeated[0]).collect();
        assert_eq!(repeated, [0, 1, 1]);
        assert_eq!(shell.events, ["rejected a non-finite plant state (1 so far); the last good one is held"]);
    }

    #[test]
    fn the_plant_steps_without_input_and_through_a_skip() {
        let clock = Manual::new(0);
        let mut shell = Log::new(vec![vec![]; 3]);
        let mut input = shell.input();
        // The first step takes 1.6 ms: the second cycle wakes past its 0.5 ms deadline.
        let mut plant = Echo::<true> { busy: Some((&clock, 1_600_000)), ..Default::default() };
        CycleLoop::realtime("plant", grid(&clock, MS / 2, MissPolicy::Skip), &clock)
            .run(&mut shell, &mut plant, &mut input)
            .unwrap();
        assert_eq!(plant.stepped, [(0, None), (1, None), (2, None)]);
        assert_ne!(shell.timing[1].0.flags & timing_flags::SKIPPED, 0);
        // A controller skips it.
        let clock = Manual::new(0);
        let mut shell = Log::new(vec![vec![state(0, 0)], vec![], vec![]]);
        let mut input = shell.input();
        let mut ctl = Echo::<false> { busy: Some((&clock, 1_600_000)), ..Default::default() };
        CycleLoop::realtime("attitude", grid(&clock, MS / 2, MissPolicy::Skip), &clock)
            .run(&mut shell, &mut ctl, &mut input)
            .unwrap();
        assert_eq!(ctl.stepped.iter().map(|s| s.0).collect::<Vec<_>>(), [0, 2]);
    }

    #[test]
    fn late_cycles_tell_the_stall_once_and_deadline_misses_at_powers_of_two() {
        let clock = Manual::new(0);
        let mut shell = Log::new(vec![vec![state(0, 0)], vec![], vec![], vec![]]);
        let mut input = shell.input();
        // Every step takes 2.5 ms of a 1 ms period: every cycle misses, the loop falls behind.
        let mut task = Echo::<false> { busy: Some((&clock, 2_500_000)), ..Default::default() };
        CycleLoop::realtime("attitude", grid(&clock, MS, MissPolicy::RunLate), &clock)
            .telling_stalls()
            .telling_deadline_misses()
            .run(&mut shell, &mut task, &mut input)
            .unwrap();
        assert_eq!(
            shell.events,
            [
                "attitude deadline missed (1 so far), slack -1500 µs",
                "attitude loop woke 1.5 ms late at release 1: 1 later release had passed; run_late: it runs \
                 them now, back to back on the newest inputs, then keeps its grid (stall 1)",
                "attitude deadline missed (2 so far), slack -3000 µs",
                "attitude deadline missed (4 so far), slack -6000 µs",
            ]
        );
    }

    /// Drops release 1, makes release 3 read the input of one cycle earlier, delays release 4.
    struct Plan;

    impl FaultSource for Plan {
        fn at(&mut self, release: u64) -> Injected {
            match release {
                1 => Injected { dropped: true, ..Default::default() },
                3 => Injected { stale_cycles: 1, ..Default::default() },
                4 => Injected { compute_delay_ns: 300_000, publication_delay_ns: 200_000, ..Default::default() },
                _ => Injected::default(),
            }
        }
        fn max_stale_cycles(&self) -> u32 {
            1
        }
    }

    /// A clock that moves 1 us each time it is read (an injected compute delay spins on it).
    struct Ticking(Cell<u64>);

    impl Clock for Ticking {
        fn now_ns(&self) -> u64 {
            self.0.set(self.0.get() + 1000);
            self.0.get()
        }
        fn sleep_until(&self, t_ns: u64) -> bool {
            self.0.set(self.0.get().max(t_ns));
            true
        }
    }

    #[test]
    fn injected_faults_drop_make_stale_and_delay_and_are_stamped() {
        let clock = Ticking(Cell::new(0));
        let mut shell = Log::new((0..5).map(|n| vec![state(n, n * MS)]).collect());
        let mut input = shell.input();
        let mut task = Echo::<false>::default();
        let periodic = Periodic::new(MS, MS, MS, WakeMode::Sleep, MissPolicy::RunLate);
        CycleLoop::realtime("attitude", periodic, &clock)
            .with_faults(Plan)
            .run(&mut shell, &mut task, &mut input)
            .unwrap();
        assert_eq!(task.stepped, [(0, Some(0)), (2, Some(2)), (3, Some(2)), (4, Some(4))]);
        let t: Vec<&LoopTiming> = shell.timing.iter().map(|(t, _)| t).collect();
        assert_ne!(t[1].flags & timing_flags::FAULT_DROPPED, 0);
        assert_eq!((t[3].flags & timing_flags::FAULT_STALE != 0, t[3].stale_cycles), (true, 1));
        assert_eq!(shell.timing[3].1, 2 * MS, "the timing is stamped with the sim time read");
        assert_eq!((t[4].injected_compute_ns, t[4].injected_publication_ns), (300_000, 200_000));
        assert!(t[4].compute_ns >= 500_000 && t[4].flags & timing_flags::FAULT_DELAYED != 0);
    }

    /// The plant's told releases, for a lockstep loop.
    #[derive(Default)]
    struct Releases(RefCell<VecDeque<LoopRelease>>);

    impl Source<LoopRelease> for Releases {
        fn drain(&self, f: &mut dyn FnMut(LoopRelease)) -> Result<(), BusError> {
            while let Some(m) = self.0.borrow_mut().pop_front() {
                f(m);
            }
            Ok(())
        }
        fn wait(&self, _: Duration) -> bool {
            !self.0.borrow().is_empty()
        }
    }

    fn release(seq: u64, state_seq: u64) -> LoopRelease {
        LoopRelease { header: Header { seq, ..Default::default() }, state_seq, step: seq, ..Default::default() }
    }

    #[test]
    fn a_told_loop_runs_on_each_release_on_the_state_it_names_and_ends_at_the_last() {
        let clock = Manual::new(0);
        let mut shell = Log::new(vec![(0..6).map(|k| state(k, k * MS)).collect(), vec![], vec![], vec![], vec![]]);
        let mut input = shell.input().keeping(8);
        let end = LoopRelease { flags: release_flags::END, ..release(3, NO_SEQ) };
        let told = Releases(RefCell::new([release(0, 0), release(1, 2), release(2, 1), end].into()));
        let mut task = Echo::<false>::default();
        let ended = CycleLoop::told("attitude", &told, Duration::from_secs(1), "release from the plant", &clock)
            .run(&mut shell, &mut task, &mut input)
            .unwrap();
        // The second release reads state 2 though 5 arrived; the third a stale one.
        assert_eq!(task.stepped, [(0, Some(0)), (1, Some(2)), (2, Some(1))]);
        assert_eq!(ended, Ended { cycles: 3 });
        assert!(shell.timing.is_empty(), "lockstep's wall time is no timing record");
    }

    #[test]
    fn a_told_release_naming_a_state_no_longer_kept_is_an_error_not_another_state() {
        let clock = Manual::new(0);
        let mut shell = Log::new(vec![(0..6).map(|k| state(k, k * MS)).collect(), vec![]]);
        let mut input = shell.input().keeping(2);
        let told = Releases(RefCell::new([release(0, 1)].into()));
        let err = CycleLoop::told("position", &told, Duration::from_secs(1), "release from the plant", &clock)
            .run(&mut shell, &mut Echo::<false>::default(), &mut input)
            .unwrap_err();
        assert!(err.to_string().contains("plant state 1 is no longer kept"), "{err}");
    }

    #[test]
    fn a_data_triggered_loop_runs_once_on_each_sample_that_opens_one_of_its_periods() {
        let clock = Manual::new(0);
        let arrivals = vec![vec![state(0, 0)], vec![state(1, MS / 2)], vec![], vec![state(2, MS)], vec![nan()]];
        let mut shell = Log::new(arrivals);
        let mut input = shell.input();
        let mut task = Echo::<false> { end_after: Some(9), ..Default::default() };
        CycleLoop::realtime("attitude", grid(&clock, MS, MissPolicy::RunLate), &clock)
            .triggered_by(Trigger::Data)
            .run(&mut shell, &mut task, &mut input)
            .unwrap();
        assert_eq!(task.stepped, [(0, Some(0)), (1, Some(2))]);
        let releases: Vec<u64> = shell.timing.iter().map(|(t, _)| t.release_ns).collect();
        assert_eq!(releases, [1, 3], "released at the samples' stamps");
        assert!(shell.timing.iter().all(|(t, _)| t.flags & timing_flags::DATA_TRIGGERED != 0));
    }

    #[test]
    fn the_task_ends_the_run_after_publishing_its_last_timing() {
        let clock = Manual::new(0);
        let mut shell = Log::new(vec![vec![]; 10]);
        let mut input = shell.input();
        let mut plant = Echo::<true> { end_after: Some(2), ..Default::default() };
        let ended = CycleLoop::realtime("plant", grid(&clock, MS, MissPolicy::RunLate), &clock)
            .run(&mut shell, &mut plant, &mut input)
            .unwrap();
        assert_eq!((ended, shell.timing.len()), (Ended { cycles: 3 }, 3));
    }

    fn at(n: u64, release_ns: u64, wake_ns: u64) -> Cycle {
        Cycle { cycle: n, release_ns, wake_ns, deadline_ns: release_ns + MS, skip: false, flags: 0 }
    }

    #[test]
    fn a_stall_is_told_once_with_the_releases_missed_and_the_policy() {
        for (miss, says) in [(MissPolicy::RunLate, "runs them now"), (MissPolicy::Skip, "skips the releases")] {
            let mut r = Stalls::new("attitude", MS, miss);
            // On time, then a 300 ms stall after release 10, caught up one release per 10 us.
            assert_eq!(r.on_wake(&at(9, 9 * MS, 9 * MS + 40_000)), None);
            let text = r.on_wake(&at(10, 10 * MS, 310 * MS + 5_000)).expect("the stall is told");
            assert!(text.contains("300 later releases") && text.contains(says), "{text}");
            // The whole sentence fits an event with the widest numbers a run can have: release 1e9
            // (1e6 s at 1 kHz), an hour's stall, the millionth stall.
            let mut wide = Stalls { stalls: (1 << 20) - 1, ..Stalls::new("position", MS, miss) };
            let worst = wide.on_wake(&at(999_999_999, 0, 3_600_000 * MS)).expect("a power of two is told");
            assert!(worst.len() <= rig_contract::msg::EVENT_TEXT_BYTES, "{} bytes: {worst}", worst.len());
            for n in 11..310 {
                assert_eq!(r.on_wake(&at(n, n * MS, 310 * MS + (n - 10) * 10_000)), None, "cycle {n}");
            }
            assert_eq!(r.on_wake(&at(311, 311 * MS, 311 * MS + 30_000)), None);
            // A second stall is a new event.
            assert!(r.on_wake(&at(312, 312 * MS, 315 * MS)).unwrap().contains("(stall 2)"));
        }
    }

    #[test]
    fn a_stale_input_is_the_one_of_n_cycles_ago() {
        let mut h = History::new(2);
        assert_eq!(h.read(0, 2), 0);
        assert_eq!(h.read(10, 2), 0);
        assert_eq!(h.read(20, 2), 0);
        assert_eq!(h.read(30, 2), 10);
        assert_eq!(h.read(40, 0), 40);
    }
}
