//! The explicit schedule: which loop runs at which plant step, in which order, and at which
//! plant step its output takes effect.
//!
//! A schedule is data, not an accident of loop order. [`PeriodicSchedule`] derives it from the
//! scenario's rates; a recorded run's schedule (every command with the step it took effect at)
//! implements the same [`Schedule`] trait, which is how timing replay and injected faults act
//! on the same laws deterministically.

use std::collections::VecDeque;

use rig_contract::scenario::{MissConfig, RunTiming, Scenario, ScheduleConfig};

use crate::faults::{CycleFaults, FaultPlan};

/// A control loop of the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LoopId {
    /// The outer loop (100 Hz by default).
    Position = 0,
    /// The inner loop (1 kHz by default).
    Attitude = 1,
}

/// One run of a loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Release {
    pub loop_id: LoopId,
    /// The plant step at which the loop runs.
    pub step: u64,
    /// The loop reads the newest state published at or before this step (`step` unless its
    /// input is stale).
    pub input_step: u64,
    /// The plant step at which its output takes effect (becomes visible to its consumer:
    /// the attitude loop for a setpoint, the plant for a rotor command); `None`: dropped.
    pub effect_step: Option<u64>,
}

/// Source of releases, asked once per plant step in increasing step order.
pub trait Schedule {
    /// Appends the releases at `step` to `out`, in execution order.
    fn releases(&mut self, step: u64, out: &mut Vec<Release>);

    /// Replaces `out` with the releases of the plant period that starts at step `first` and
    /// spans `steps` plant steps (what one published state covers on the rig), in order.
    fn releases_of_period(&mut self, first: u64, steps: u64, out: &mut Vec<Release>) {
        out.clear();
        for j in first..first + steps {
            self.releases(j, out);
        }
    }

    /// How many plant steps before a release's own step its input can be (stale inputs).
    fn history_steps(&self) -> u64 {
        0
    }

    /// `(step, why)`: the schedule has no releases from `step` on (a recording ended there), so
    /// the run stops at that step instead of flying on without its loops. `None`: no end.
    fn end(&self) -> Option<(u64, String)> {
        None
    }
}

/// The schedule of the scenario's rates: every loop at each multiple of its period, position
/// before attitude when both fire (attitude then uses the fresh setpoint), a setpoint visible at
/// once, a rotor command `actuation_delay_steps` after the state it was computed from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PeriodicSchedule {
    pub attitude_period_steps: u64,
    pub position_period_steps: Option<u64>,
    pub actuation_delay_steps: u64,
}

impl PeriodicSchedule {
    pub fn new(t: &RunTiming, cfg: &ScheduleConfig) -> Self {
        Self {
            attitude_period_steps: t.attitude_period_ns / t.step_ns,
            position_period_steps: t.position_period_ns.map(|p| p / t.step_ns),
            actuation_delay_steps: cfg.actuation_delay_steps,
        }
    }
}

impl Schedule for PeriodicSchedule {
    fn releases(&mut self, step: u64, out: &mut Vec<Release>) {
        if let Some(p) = self.position_period_steps
            && step.is_multiple_of(p)
        {
            out.push(Release { loop_id: LoopId::Position, step, input_step: step, effect_step: Some(step) });
        }
        if step.is_multiple_of(self.attitude_period_steps) {
            out.push(Release {
                loop_id: LoopId::Attitude,
                step,
                input_step: step,
                effect_step: Some(step + self.actuation_delay_steps),
            });
        }
    }
}

/// The scenario's schedule: the periodic one with the `[noise]` faults acting on it (equal to
/// [`PeriodicSchedule`] when there are none). Lockstep's three processes and `rig sim` build the
/// same one from the same scenario, so they agree on every release.
///
/// How a fault becomes plant steps (decision 0007):
/// - a dropped cycle releases nothing;
/// - compute and publication delay `d` move the effect step by `ceil(d / step)` and keep the loop
///   busy that long: a release that finds its loop busy runs when it is free (it reads the state
///   of that step), or, with `[rig.<loop>] miss = "skip"`, is skipped once it would start past its
///   deadline, as the realtime cycle runtime does;
/// - a stale input of `n` cycles reads the state `n` loop periods before the step the loop runs at.
#[derive(Debug, Clone)]
pub struct FaultSchedule {
    base: PeriodicSchedule,
    step_ns: u64,
    /// Per loop (index `LoopId as usize`): the plan, the loop's period and deadline in steps,
    /// whether late releases are skipped, and the step from which the loop is free.
    loops: [Option<LoopState>; 2],
    pending: VecDeque<Release>,
    /// The base schedule's releases of the current step (kept: no allocation per step).
    nominal: Vec<Release>,
    faults: Vec<(LoopId, u64, CycleFaults)>,
    record: bool,
}

#[derive(Debug, Clone)]
struct LoopState {
    plan: FaultPlan,
    period_steps: u64,
    deadline_steps: u64,
    skip_late: bool,
    free_at: u64,
    stats: ScheduleStats,
}

/// What the faults did to one loop on the explicit schedule (sim time, so exact).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct ScheduleStats {
    /// Releases on the loop's grid.
    pub cycles: u64,
    pub dropped: u64,
    /// Skipped because they would have started past their deadline (`miss = "skip"`).
    pub skipped: u64,
    /// Cycles whose output came out after the deadline (release + deadline).
    pub deadline_misses: u64,
    pub stale: u64,
    pub delayed: u64,
}

impl FaultSchedule {
    pub fn new(s: &Scenario) -> Self {
        let t = s.timing();
        let base = PeriodicSchedule::new(&t, &s.schedule);
        let state = |id: LoopId, period_ns: u64, cfg: &rig_contract::scenario::ProcessConfig| {
            let faults = match id {
                LoopId::Attitude => &s.noise.attitude,
                LoopId::Position => &s.noise.position,
            };
            let plan = FaultPlan::new(faults, s.seed, id, period_ns);
            (!plan.is_empty()).then(|| LoopState {
                plan,
                period_steps: period_ns / t.step_ns,
                deadline_steps: cfg.deadline_us.map_or(period_ns, |d| d * 1000).div_ceil(t.step_ns),
                skip_late: cfg.miss == Some(MissConfig::Skip),
                free_at: 0,
                stats: ScheduleStats::default(),
            })
        };
        let position = t.position_period_ns.and_then(|p| state(LoopId::Position, p, &s.rig.position));
        let attitude = state(LoopId::Attitude, t.attitude_period_ns, &s.rig.attitude);
        Self {
            base,
            step_ns: t.step_ns,
            loops: [position, attitude],
            pending: VecDeque::new(),
            nominal: Vec::with_capacity(2),
            faults: vec![],
            record: false,
        }
    }

    /// Keep every cycle's faults (for tests and reports): see [`FaultSchedule::injected`].
    pub fn recording(mut self) -> Self {
        self.record = true;
        self
    }

    /// What the faults did to `loop_id` so far (`None`: the loop has no faults).
    pub fn stats(&self, loop_id: LoopId) -> Option<ScheduleStats> {
        self.loops[loop_id as usize].as_ref().map(|l| l.stats)
    }

    /// `(loop, cycle, faults)` of every faulty cycle so far, when [`FaultSchedule::recording`].
    pub fn injected(&self) -> &[(LoopId, u64, CycleFaults)] {
        &self.faults
    }

    fn place(&mut self, r: Release) {
        let Some(l) = &mut self.loops[r.loop_id as usize] else {
            self.pending.push_back(r);
            return;
        };
        let cycle = r.step / l.period_steps;
        let f = l.plan.at(cycle);
        if self.record && f.any() {
            self.faults.push((r.loop_id, cycle, f));
        }
        l.stats.cycles += 1;
        if f.dropped {
            l.stats.dropped += 1;
            return;
        }
        let start = r.step.max(l.free_at);
        if l.skip_late && start > r.step + l.deadline_steps {
            l.stats.skipped += 1;
            return;
        }
        // The output is out `delay` after the start: in whole steps for the schedule, exactly for
        // the deadline.
        let held = f.delay_ns().div_ceil(self.step_ns);
        l.free_at = start + held;
        let done_ns = (start - r.step) * self.step_ns + f.delay_ns();
        l.stats.deadline_misses += u64::from(done_ns > l.deadline_steps * self.step_ns);
        l.stats.stale += u64::from(f.stale_cycles > 0);
        l.stats.delayed += u64::from(f.delay_ns() > 0);
        let effect = r.effect_step.map(|e| e - r.step + start + held);
        let input_step = start.saturating_sub(u64::from(f.stale_cycles) * l.period_steps);
        self.pending.push_back(Release { loop_id: r.loop_id, step: start, input_step, effect_step: effect });
    }
}

impl Schedule for FaultSchedule {
    fn history_steps(&self) -> u64 {
        self.loops.iter().flatten().map(|l| u64::from(l.plan.max_stale_cycles()) * l.period_steps).max().unwrap_or(0)
    }

    fn releases(&mut self, step: u64, out: &mut Vec<Release>) {
        let mut nominal = std::mem::take(&mut self.nominal);
        nominal.clear();
        self.base.releases(step, &mut nominal);
        for r in &nominal {
            self.place(*r);
        }
        self.nominal = nominal;
        // Everything due now; position first within a step, as in the periodic schedule.
        let first = out.len();
        self.pending.retain(|r| {
            if r.step <= step {
                out.push(*r);
                false
            } else {
                true
            }
        });
        out[first..].sort_by_key(|r| r.loop_id == LoopId::Attitude);
    }
}

/// A schedule given as a list (from a recording, or made by a test): releases sorted by step.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RecordedSchedule {
    releases: Vec<Release>,
    next: usize,
    history: u64,
}

impl RecordedSchedule {
    /// Releases in execution order (sorted by step; order within a step kept).
    pub fn new(mut releases: Vec<Release>) -> Self {
        releases.sort_by_key(|r| r.step);
        let history = releases.iter().map(|r| r.step.saturating_sub(r.input_step)).max().unwrap_or(0);
        Self { releases, next: 0, history }
    }
}

impl Schedule for RecordedSchedule {
    fn history_steps(&self) -> u64 {
        self.history
    }

    fn releases(&mut self, step: u64, out: &mut Vec<Release>) {
        while let Some(r) = self.releases.get(self.next) {
            if r.step > step {
                break;
            }
            if r.step == step {
                out.push(*r);
            }
            self.next += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn periodic(delay: u64) -> PeriodicSchedule {
        PeriodicSchedule { attitude_period_steps: 10, position_period_steps: Some(100), actuation_delay_steps: delay }
    }

    #[test]
    fn position_runs_before_attitude() {
        let mut s = periodic(0);
        let mut out = vec![];
        s.releases(200, &mut out);
        assert_eq!(out.iter().map(|r| r.loop_id).collect::<Vec<_>>(), [LoopId::Position, LoopId::Attitude]);
        assert!(out.iter().all(|r| r.effect_step == Some(200)));
    }

    #[test]
    fn rates_and_delay() {
        let mut s = periodic(3);
        let mut out = vec![];
        for k in 0..1000 {
            s.releases(k, &mut out);
        }
        assert_eq!(out.iter().filter(|r| r.loop_id == LoopId::Attitude).count(), 100);
        assert_eq!(out.iter().filter(|r| r.loop_id == LoopId::Position).count(), 10);
        assert!(out.iter().filter(|r| r.loop_id == LoopId::Attitude).all(|r| r.effect_step == Some(r.step + 3)));
    }

    fn scenario(extra: &str) -> Scenario {
        let src = format!("{}\n{extra}", include_str!("../../scenarios/default.toml"));
        Scenario::from_toml(&src, "x").unwrap()
    }

    fn all(s: &mut impl Schedule, steps: u64) -> Vec<Release> {
        let mut out = vec![];
        for k in 0..steps {
            s.releases(k, &mut out);
        }
        out
    }

    #[test]
    fn without_faults_the_scenario_schedule_is_the_periodic_one() {
        let s = scenario("");
        let mut p = PeriodicSchedule::new(&s.timing(), &s.schedule);
        assert_eq!(all(&mut FaultSchedule::new(&s), 3000), all(&mut p, 3000));
    }

    #[test]
    fn a_compute_delay_moves_the_effect_and_keeps_the_loop_busy() {
        // 2.5 ms on every attitude cycle of a 1 ms loop (10 steps): effect 25 steps later, and
        // each release waits for the previous one, so the loop falls further behind every cycle.
        let s = scenario("[noise.attitude.compute_delay]\ndelay = { fixed = { us = 2500 } }\n");
        let att: Vec<_> =
            all(&mut FaultSchedule::new(&s), 100).into_iter().filter(|r| r.loop_id == LoopId::Attitude).collect();
        assert_eq!(att[0], Release { loop_id: LoopId::Attitude, step: 0, input_step: 0, effect_step: Some(25) });
        assert_eq!(att[1], Release { loop_id: LoopId::Attitude, step: 25, input_step: 25, effect_step: Some(50) });
        assert_eq!(att[3].step, 75);
    }

    #[test]
    fn skip_policy_drops_releases_that_would_start_past_their_deadline() {
        let s = scenario(
            "[rig.attitude]\nmiss = \"skip\"\n[noise.attitude.compute_delay]\ndelay = { fixed = { us = 2500 } }\n",
        );
        let att: Vec<_> =
            all(&mut FaultSchedule::new(&s), 200).into_iter().filter(|r| r.loop_id == LoopId::Attitude).collect();
        // Release 1 (step 10) starts at 25 > 10 + 10: skipped; release 2 (step 20) at 25: runs.
        assert_eq!(att.iter().map(|r| r.step).take(3).collect::<Vec<_>>(), [0, 25, 50]);
        assert!(att.windows(2).all(|w| w[1].effect_step > w[0].effect_step));
    }

    #[test]
    fn dropped_and_stale_cycles() {
        let s = scenario(
            "[noise.attitude.drop]\npattern = { periodic = { every_ms = 10, length_ms = 2 } }\n\
             [noise.position.stale_input]\ncycles = 3\n",
        );
        let mut f = FaultSchedule::new(&s);
        let rs = all(&mut f, 1000);
        let att: Vec<_> = rs.iter().filter(|r| r.loop_id == LoopId::Attitude).collect();
        // 2 of every 10 attitude cycles dropped.
        assert_eq!(att.len(), 80);
        assert!(att.iter().all(|r| r.step % 100 >= 20));
        let pos: Vec<_> = rs.iter().filter(|r| r.loop_id == LoopId::Position).collect();
        assert_eq!(pos[5].input_step, 500 - 300);
        assert_eq!(pos[1].input_step, 0);
        assert_eq!(f.history_steps(), 300);
    }

    #[test]
    fn recorded_equals_periodic_when_made_from_it() {
        let mut p = periodic(2);
        let mut all = vec![];
        for k in 0..500 {
            p.releases(k, &mut all);
        }
        let mut r = RecordedSchedule::new(all.clone());
        let mut again = vec![];
        for k in 0..500 {
            r.releases(k, &mut again);
        }
        assert_eq!(all, again);
    }
}
