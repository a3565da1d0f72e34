//! The explicit schedule: which loop runs at which plant step, in which order, and at which
//! plant step its output takes effect.
//!
//! A schedule is data, not an accident of loop order. [`PeriodicSchedule`] derives it from the
//! scenario's rates; a recorded run's schedule (every command with the step it took effect at)
//! implements the same [`Schedule`] trait, which is how timing replay and injected faults act
//! on the same laws deterministically.

use rig_contract::scenario::{RunTiming, ScheduleConfig};

/// A control loop of the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LoopId {
    /// The outer loop (100 Hz by default).
    Position,
    /// The inner loop (1 kHz by default).
    Attitude,
}

/// One run of a loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Release {
    pub loop_id: LoopId,
    /// The plant step whose state the loop reads.
    pub step: u64,
    /// The plant step at which its output takes effect (becomes visible to its consumer:
    /// the attitude loop for a setpoint, the plant for a rotor command); `None`: dropped.
    pub effect_step: Option<u64>,
}

/// Source of releases, asked once per plant step in increasing step order.
pub trait Schedule {
    /// Appends the releases at `step` to `out`, in execution order.
    fn releases(&mut self, step: u64, out: &mut Vec<Release>);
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
            out.push(Release { loop_id: LoopId::Position, step, effect_step: Some(step) });
        }
        if step.is_multiple_of(self.attitude_period_steps) {
            out.push(Release { loop_id: LoopId::Attitude, step, effect_step: Some(step + self.actuation_delay_steps) });
        }
    }
}

/// A schedule given as a list (from a recording, or made by a test): releases sorted by step.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RecordedSchedule {
    releases: Vec<Release>,
    next: usize,
}

impl RecordedSchedule {
    /// Releases in execution order (sorted by step; order within a step kept).
    pub fn new(mut releases: Vec<Release>) -> Self {
        releases.sort_by_key(|r| r.step);
        Self { releases, next: 0 }
    }
}

impl Schedule for RecordedSchedule {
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
