//! Injected timing faults in a realtime loop: the scenario's `[noise.<loop>]` as the cycle
//! runtime's [`FaultSource`].
//!
//! Each release gets the same [`FaultPlan`] answer the explicit schedule uses in `rig sim` and
//! lockstep; the cycle runtime ([`rig_runtime::cycle`]) acts on it with real time: a dropped cycle
//! does not run, a stale cycle reads the input it kept `n` cycles ago, a compute delay spins on
//! the loop's CPU, a publication delay sleeps before publishing. What was injected goes into the
//! cycle's `LoopTiming` (flags and `injected_*` fields), so the log shows it next to its effect.

use rig_contract::scenario::Scenario;
use rig_runtime::cycle::{FaultSource, Injected};
use rig_sim::faults::FaultPlan;
use rig_sim::schedule::LoopId;

/// One loop's fault plan.
pub struct PlannedFaults(FaultPlan);

impl PlannedFaults {
    pub fn new(s: &Scenario, loop_id: LoopId, period_ns: u64) -> Self {
        let faults = match loop_id {
            LoopId::Attitude => &s.noise.attitude,
            LoopId::Position => &s.noise.position,
        };
        Self(FaultPlan::new(faults, s.seed, loop_id, period_ns))
    }
}

impl FaultSource for PlannedFaults {
    fn at(&mut self, release: u64) -> Injected {
        if self.0.is_empty() {
            return Injected::default();
        }
        let f = self.0.at(release);
        Injected {
            dropped: f.dropped,
            compute_delay_ns: f.compute_delay_ns,
            publication_delay_ns: f.publication_delay_ns,
            stale_cycles: f.stale_cycles,
        }
    }

    fn max_stale_cycles(&self) -> u32 {
        self.0.max_stale_cycles()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(noise: &str) -> Scenario {
        Scenario::from_toml(&format!("{}\n{noise}", include_str!("../../scenarios/default.toml")), "x").unwrap()
    }

    #[test]
    fn each_release_gets_the_plan_of_the_explicit_schedule() {
        let s = scenario(
            "[noise.attitude.stale_input]\ncycles = 2\npattern = { probability = 0.5 }\n\
             [noise.attitude.compute_delay]\ndelay = { fixed = { us = 40 } }\npattern = { probability = 0.5 }\n",
        );
        let mut ours = PlannedFaults::new(&s, LoopId::Attitude, 1_000_000);
        let mut plan = FaultPlan::new(&s.noise.attitude, s.seed, LoopId::Attitude, 1_000_000);
        assert_eq!(ours.max_stale_cycles(), 2);
        for n in 0..200 {
            let (a, b) = (ours.at(n), plan.at(n));
            assert_eq!(
                (a.dropped, a.compute_delay_ns, a.publication_delay_ns, a.stale_cycles),
                (b.dropped, b.compute_delay_ns, b.publication_delay_ns, b.stale_cycles),
                "release {n}"
            );
        }
        let mut none = PlannedFaults::new(&scenario(""), LoopId::Position, 10_000_000);
        assert!((0..100).all(|n| none.at(n) == Injected::default()));
    }
}
