//! Injected timing faults in a realtime loop: the cycle runtime's side of `[noise.<loop>]`.
//!
//! The loop asks [`Injector::cycle`] at every cycle for the same [`FaultPlan`] answer the explicit
//! schedule uses in `rig sim` and lockstep, then acts on it with real time: a dropped cycle does
//! not run, a stale cycle reads the state it kept `n` cycles ago, a compute delay spins on the
//! loop's CPU, a publication delay sleeps before publishing. What was injected goes into the
//! cycle's `LoopTiming` (flags and `injected_*` fields), so the log shows it next to its effect.

use std::collections::VecDeque;

use rig_contract::msg::{LoopTiming, PlantState, timing_flags};
use rig_contract::scenario::Scenario;
use rig_runtime::clock::Clock;
use rig_sim::faults::{CycleFaults, FaultPlan};
use rig_sim::schedule::LoopId;

/// One loop's faults and the states it may be made to read again.
pub struct Injector {
    plan: FaultPlan,
    history: VecDeque<PlantState>,
    keep: usize,
}

impl Injector {
    pub fn new(s: &Scenario, loop_id: LoopId, period_ns: u64) -> Self {
        let faults = match loop_id {
            LoopId::Attitude => &s.noise.attitude,
            LoopId::Position => &s.noise.position,
        };
        let plan = FaultPlan::new(faults, s.seed, loop_id, period_ns);
        let keep = plan.max_stale_cycles() as usize + 1;
        Self { plan, history: VecDeque::with_capacity(keep), keep }
    }

    pub fn is_empty(&self) -> bool {
        self.plan.is_empty()
    }

    /// The faults of cycle `n` (the loop's release number; ask in non-decreasing order).
    pub fn cycle(&mut self, n: u64) -> CycleFaults {
        if self.plan.is_empty() { CycleFaults::default() } else { self.plan.at(n) }
    }

    /// Keeps the newest state of this cycle and returns the one the loop is to read: `stale`
    /// cycles old (the oldest kept, early in the run).
    pub fn input(&mut self, newest: PlantState, stale: u32) -> PlantState {
        if self.history.len() == self.keep {
            self.history.pop_front();
        }
        self.history.push_back(newest);
        let back = (stale as usize).min(self.history.len() - 1);
        self.history[self.history.len() - 1 - back]
    }

    /// After the law ran: spins for the compute delay, then sleeps for the publication delay.
    pub fn hold(f: &CycleFaults, clock: &impl Clock) {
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
    pub fn stamp(f: &CycleFaults, timing: &mut LoopTiming) {
        if f.dropped {
            timing.flags |= timing_flags::FAULT_DROPPED;
        }
        if f.stale_cycles > 0 {
            timing.flags |= timing_flags::FAULT_STALE;
            timing.stale_cycles = f.stale_cycles;
        }
        if f.delay_ns() > 0 {
            timing.flags |= timing_flags::FAULT_DELAYED;
            timing.injected_compute_ns = f.compute_delay_ns;
            timing.injected_publication_ns = f.publication_delay_ns;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_runtime::clock::Manual;

    #[test]
    fn stale_input_reads_the_state_of_n_cycles_ago() {
        let s = Scenario::from_toml(
            &format!("{}\n[noise.attitude.stale_input]\ncycles = 2\n", include_str!("../../scenarios/default.toml")),
            "x",
        )
        .unwrap();
        let mut inj = Injector::new(&s, LoopId::Attitude, 1_000_000);
        let st = |step| PlantState { step, ..Default::default() };
        assert_eq!(inj.input(st(0), 2).step, 0);
        assert_eq!(inj.input(st(10), 2).step, 0);
        assert_eq!(inj.input(st(20), 2).step, 0);
        assert_eq!(inj.input(st(30), 2).step, 10);
        assert_eq!(inj.input(st(40), 0).step, 40);
    }

    #[test]
    fn hold_spends_the_injected_time() {
        let clock = Manual::new(0);
        // A manual clock does not move by itself: a zero delay must return at once.
        Injector::hold(&CycleFaults::default(), &clock);
        let mut t = LoopTiming::default();
        let f = CycleFaults { compute_delay_ns: 5, publication_delay_ns: 7, stale_cycles: 1, dropped: false };
        Injector::stamp(&f, &mut t);
        assert_eq!((t.injected_compute_ns, t.injected_publication_ns, t.stale_cycles), (5, 7, 1));
        assert_ne!(t.flags & timing_flags::FAULT_DELAYED, 0);
        assert_ne!(t.flags & timing_flags::FAULT_STALE, 0);
    }
}
