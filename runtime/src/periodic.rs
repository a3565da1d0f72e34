//! The periodic loop: absolute releases, wake modes, deadlines, the miss policy and the timing
//! record of every cycle. A process supplies only "given these inputs, produce these outputs".

use rig_contract::msg::{LoopTiming, timing_flags};

use crate::clock::Clock;

/// How a loop waits for its release.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WakeMode {
    /// Sleep until the release (clock_nanosleep, absolute).
    Sleep,
    /// Sleep until `spin_ns` before the release, then spin on the clock.
    Hybrid { spin_ns: u64 },
}

/// What a late cycle does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissPolicy {
    /// Run every cycle, late if need be; releases stay on the grid.
    RunLate,
    /// A cycle that wakes after its deadline is skipped (no output), counted and published.
    Skip,
}

/// As the scenario spells it: "sleep", "hybrid (spin the last 50 µs)".
impl std::fmt::Display for WakeMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WakeMode::Sleep => write!(f, "sleep"),
            WakeMode::Hybrid { spin_ns } => write!(f, "hybrid (spin the last {} µs)", spin_ns / 1000),
        }
    }
}

/// As the scenario spells it: `run_late`, `skip`.
impl std::fmt::Display for MissPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            MissPolicy::RunLate => "run_late",
            MissPolicy::Skip => "skip",
        })
    }
}

/// A periodic schedule of absolute releases: `start + n * period`.
#[derive(Debug, Clone)]
pub struct Periodic {
    pub period_ns: u64,
    /// Relative deadline (default: the period).
    pub deadline_ns: u64,
    pub wake: WakeMode,
    pub miss: MissPolicy,
    start_ns: u64,
    cycle: u64,
    misses: u64,
    skipped: u64,
    overruns: u64,
}

/// One cycle in progress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cycle {
    pub cycle: u64,
    pub release_ns: u64,
    pub wake_ns: u64,
    pub deadline_ns: u64,
    /// The cycle is to be skipped (woke past its deadline, policy `Skip`).
    pub skip: bool,
    pub flags: u32,
}

impl Periodic {
    /// A loop whose first release is `start_ns`.
    pub fn new(start_ns: u64, period_ns: u64, deadline_ns: u64, wake: WakeMode, miss: MissPolicy) -> Self {
        Self { period_ns, deadline_ns, wake, miss, start_ns, cycle: 0, misses: 0, skipped: 0, overruns: 0 }
    }

    /// Release time of the next cycle.
    pub fn next_release_ns(&self) -> u64 {
        self.start_ns + self.cycle * self.period_ns
    }

    /// Waits for the next release. `None` if a signal interrupted the wait (the caller checks
    /// whether to stop, then calls again).
    pub fn wait(&mut self, clock: &impl Clock) -> Option<Cycle> {
        let release = self.next_release_ns();
        let mut flags = 0;
        if clock.now_ns() > release {
            flags |= timing_flags::CATCH_UP;
        }
        match self.wake {
            WakeMode::Sleep => {
                if !clock.sleep_until(release) {
                    return None;
                }
            }
            WakeMode::Hybrid { spin_ns } => {
                let wake_at = release.saturating_sub(spin_ns);
                if !clock.sleep_until(wake_at) {
                    return None;
                }
                if clock.now_ns() > release {
                    flags |= timing_flags::SPIN_OVERRUN;
                    self.overruns += 1;
                }
                while clock.now_ns() < release {
                    std::hint::spin_loop();
                }
            }
        }
        let wake = clock.now_ns();
        Some(self.begin(release, wake, flags))
    }

    /// Starts a cycle released by data (`release_ns` = the triggering sample's stamp).
    pub fn begin_data(&mut self, release_ns: u64, wake_ns: u64) -> Cycle {
        self.begin(release_ns, wake_ns, timing_flags::DATA_TRIGGERED)
    }

    fn begin(&mut self, release_ns: u64, wake_ns: u64, mut flags: u32) -> Cycle {
        let deadline_ns = release_ns + self.deadline_ns;
        let skip = self.miss == MissPolicy::Skip && wake_ns > deadline_ns;
        if skip {
            flags |= timing_flags::SKIPPED;
            self.skipped += 1;
        }
        let c = Cycle { cycle: self.cycle, release_ns, wake_ns, deadline_ns, skip, flags };
        self.cycle += 1;
        c
    }

    /// Ends a cycle whose output went out at `end_ns`: the timing record (header and input
    /// fields are the caller's).
    pub fn finish(&mut self, c: &Cycle, end_ns: u64) -> LoopTiming {
        let mut flags = c.flags;
        if end_ns > c.deadline_ns {
            flags |= timing_flags::DEADLINE_MISSED;
            self.misses += 1;
        }
        LoopTiming {
            flags,
            cycle: c.cycle,
            release_ns: c.release_ns,
            wake_ns: c.wake_ns,
            wake_latency_ns: c.wake_ns.saturating_sub(c.release_ns),
            compute_ns: end_ns.saturating_sub(c.wake_ns),
            deadline_ns: c.deadline_ns,
            slack_ns: c.deadline_ns as i64 - end_ns as i64,
            misses_total: self.misses,
            skipped_total: self.skipped,
            input_age_ns: [u64::MAX; 2],
            ..Default::default()
        }
    }

    /// Hybrid wakes whose sleep woke past the spin margin.
    pub fn spin_overruns(&self) -> u64 {
        self.overruns
    }
    pub fn cycles(&self) -> u64 {
        self.cycle
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::Manual;

    #[test]
    fn releases_stay_on_the_grid_after_a_late_cycle() {
        // GIVEN a 1 ms loop on a manual clock
        let clock = Manual::new(1_000_000);
        let mut p = Periodic::new(1_000_000, 1_000_000, 1_000_000, WakeMode::Sleep, MissPolicy::RunLate);
        let c0 = p.wait(&clock).unwrap();
        // WHEN the first cycle computes for 2.5 ms
        clock.advance(2_500_000);
        let t0 = p.finish(&c0, clock.now_ns());
        assert_ne!(t0.flags & timing_flags::DEADLINE_MISSED, 0);
        assert_eq!(t0.slack_ns, -1_500_000);
        // THEN the next release is still start + 1 ms (late), not now + 1 ms
        let c1 = p.wait(&clock).unwrap();
        assert_eq!(c1.release_ns, 2_000_000);
        assert_eq!(c1.wake_ns - c1.release_ns, 1_500_000);
    }

    #[test]
    fn skip_policy_skips_a_cycle_woken_past_its_deadline() {
        let clock = Manual::new(0);
        let mut p = Periodic::new(0, 1_000_000, 500_000, WakeMode::Sleep, MissPolicy::Skip);
        let c = p.wait(&clock).unwrap();
        clock.advance(1_800_000);
        p.finish(&c, clock.now_ns());
        let late = p.wait(&clock).unwrap();
        assert!(late.skip && late.flags & timing_flags::SKIPPED != 0);
        let t = p.finish(&late, clock.now_ns());
        assert_eq!(t.skipped_total, 1);
    }

    #[test]
    fn real_clock_never_wakes_before_its_release() {
        // Holds on any machine, loaded or not: absolute sleeps and the spin only end late.
        let clock = crate::clock::Monotonic;
        let start = clock.now_ns() + 1_000_000;
        for wake in [WakeMode::Sleep, WakeMode::Hybrid { spin_ns: 100_000 }] {
            let mut p = Periodic::new(
                start + 20_000_000 * (wake != WakeMode::Sleep) as u64,
                500_000,
                500_000,
                wake,
                MissPolicy::RunLate,
            );
            for _ in 0..20 {
                let c = p.wait(&clock).unwrap();
                assert!(c.wake_ns >= c.release_ns, "{wake:?}: woke {} ns early", c.release_ns - c.wake_ns);
                p.finish(&c, clock.now_ns());
            }
            assert_eq!(p.cycles(), 20);
        }
    }
}
