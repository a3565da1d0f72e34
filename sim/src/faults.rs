//! Injected timing faults, cycle by cycle: what `[noise.<loop>]` does to cycle `n` of a loop.
//!
//! A [`FaultPlan`] is a pure function of the scenario's seed, the loop and the cycle index (the
//! loop's release number on its grid, so cycle `n` is released at sim time `n * period`). The
//! realtime processes ask it at every cycle and act on the answer with real time (spin, sleep,
//! skip, an old sample); [`crate::schedule::FaultSchedule`] asks the very same plan and turns the
//! answer into plant steps. The two modes therefore inject the same faults into the same cycles.
//!
//! Random bursts are a two-state chain advanced one cycle at a time; a plan must be asked for
//! non-decreasing cycle indices (skipped indices are advanced through, so a cycle the runtime
//! never ran does not shift later draws).

use rig_contract::rng::{self, stream};
use rig_contract::scenario::noise::{DelayFault, Distribution, LoopFaults, Pattern};

use crate::schedule::LoopId;

/// What happens to one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleFaults {
    /// The cycle does not run.
    pub dropped: bool,
    /// Extra busy time after the law ran, ns.
    pub compute_delay_ns: u64,
    /// Extra wait before the output is published, ns.
    pub publication_delay_ns: u64,
    /// Read the sample of this many cycles ago (0: the newest).
    pub stale_cycles: u32,
}

impl CycleFaults {
    /// Total time the output is held back, ns.
    pub fn delay_ns(&self) -> u64 {
        self.compute_delay_ns + self.publication_delay_ns
    }
    pub fn any(&self) -> bool {
        *self != Self::default()
    }
}

const COMPUTE: u64 = 0;
const PUBLICATION: u64 = 1;
const DROP: u64 = 2;
const STALE: u64 = 3;
// Purposes within a fault kind's block of 8 streams.
const ACTIVATION: u64 = 0;
const CHAIN: u64 = 1;
const DRAW: u64 = 2;

/// When one fault kind is active.
#[derive(Debug, Clone)]
struct Activation {
    pattern: Pattern,
    from_ns: u64,
    until_ns: u64,
    stream: u64,
    /// Bursts: state of the chain after `chain_cycle`.
    on: bool,
    chain_cycle: Option<u64>,
}

impl Activation {
    fn new(pattern: &Pattern, from_s: f64, until_s: Option<f64>, stream: u64) -> Self {
        Self {
            pattern: pattern.clone(),
            from_ns: (from_s * 1e9).round() as u64,
            until_ns: until_s.map_or(u64::MAX, |u| (u * 1e9).round() as u64),
            stream,
            on: false,
            chain_cycle: None,
        }
    }

    fn active(&mut self, seed: u64, cycle: u64, period_ns: u64) -> bool {
        // The chain runs whether or not the window is open, so the window never shifts it.
        if let Pattern::Bursts { mean_gap_ms, mean_length_ms } = self.pattern {
            let p_on = (period_ns as f64 / (mean_gap_ms * 1e6)).min(1.0);
            let p_off = (period_ns as f64 / (mean_length_ms * 1e6)).min(1.0);
            let first = self.chain_cycle.map_or(0, |c| c + 1);
            for i in first..=cycle {
                let u = rng::uniform(seed, self.stream + CHAIN, i);
                self.on = if self.on { u >= p_off } else { u < p_on };
            }
            self.chain_cycle = Some(self.chain_cycle.map_or(cycle, |c| c.max(cycle)));
        }
        let t = cycle.saturating_mul(period_ns);
        if t < self.from_ns || t >= self.until_ns {
            return false;
        }
        match self.pattern {
            Pattern::Always => true,
            Pattern::Probability(p) => rng::uniform(seed, self.stream + ACTIVATION, cycle) < p,
            Pattern::Periodic { every_ms, length_ms } => {
                let since = (t - self.from_ns) as f64;
                since % (every_ms * 1e6) < length_ms * 1e6
            }
            Pattern::Bursts { .. } => self.on,
        }
    }
}

#[derive(Debug, Clone)]
struct Delay {
    delay: Distribution,
    max_us: f64,
    when: Activation,
}

impl Delay {
    fn new(f: &DelayFault, stream: u64) -> Self {
        Self {
            delay: f.delay.clone(),
            max_us: f.max_us,
            when: Activation::new(&f.pattern, f.from_s, f.until_s, stream),
        }
    }

    fn draw_ns(&mut self, seed: u64, cycle: u64, period_ns: u64) -> u64 {
        if !self.when.active(seed, cycle, period_ns) {
            return 0;
        }
        let s = self.when.stream + DRAW;
        let us = sample_us(&self.delay, || rng::uniform(seed, s, cycle), || rng::normal(seed, s, cycle));
        (us.clamp(0.0, self.max_us) * 1e3).round() as u64
    }
}

/// One draw of `d`, us, from a uniform `u()` in [0, 1) (inverse CDF) or a standard normal `z()`.
pub fn sample_us(d: &Distribution, u: impl Fn() -> f64, z: impl Fn() -> f64) -> f64 {
    match *d {
        Distribution::Fixed { us } => us,
        Distribution::Uniform { min_us, max_us } => min_us + (max_us - min_us) * u(),
        Distribution::Exponential { mean_us } => -mean_us * (1.0 - u()).ln(),
        Distribution::Pareto { min_us, shape } => min_us * (1.0 - u()).powf(-1.0 / shape),
        Distribution::LogNormal { median_us, sigma } => median_us * (sigma * z()).exp(),
    }
}

/// The faults of one loop, cycle by cycle.
#[derive(Debug, Clone)]
pub struct FaultPlan {
    seed: u64,
    period_ns: u64,
    compute: Option<Delay>,
    publication: Option<Delay>,
    drop: Option<Activation>,
    stale: Option<(u32, Activation)>,
}

impl FaultPlan {
    /// The plan of `loop_id` (period `period_ns`) under `faults`, seeded by the scenario's seed.
    pub fn new(faults: &LoopFaults, seed: u64, loop_id: LoopId, period_ns: u64) -> Self {
        let base = stream::FAULTS + 64 * loop_id as u64;
        let kind = |k: u64| base + 8 * k;
        Self {
            seed,
            period_ns,
            compute: faults.compute_delay.as_ref().map(|f| Delay::new(f, kind(COMPUTE))),
            publication: faults.publication_delay.as_ref().map(|f| Delay::new(f, kind(PUBLICATION))),
            drop: faults.drop.as_ref().map(|f| Activation::new(&f.pattern, f.from_s, f.until_s, kind(DROP))),
            stale: faults
                .stale_input
                .as_ref()
                .map(|f| (f.cycles, Activation::new(&f.pattern, f.from_s, f.until_s, kind(STALE)))),
        }
    }

    /// Whether the plan never injects anything.
    pub fn is_empty(&self) -> bool {
        self.compute.is_none() && self.publication.is_none() && self.drop.is_none() && self.stale.is_none()
    }

    /// The most cycles a stale input can reach back.
    pub fn max_stale_cycles(&self) -> u32 {
        self.stale.as_ref().map_or(0, |(c, _)| *c)
    }

    /// The faults of cycle `cycle` (ask in non-decreasing order).
    pub fn at(&mut self, cycle: u64) -> CycleFaults {
        let (seed, p) = (self.seed, self.period_ns);
        // Every kind is evaluated every cycle so that its chain advances even when another kind
        // drops the cycle.
        let dropped = self.drop.as_mut().is_some_and(|a| a.active(seed, cycle, p));
        let compute_delay_ns = self.compute.as_mut().map_or(0, |d| d.draw_ns(seed, cycle, p));
        let publication_delay_ns = self.publication.as_mut().map_or(0, |d| d.draw_ns(seed, cycle, p));
        let stale_cycles = self.stale.as_mut().map_or(0, |(c, a)| if a.active(seed, cycle, p) { *c } else { 0 });
        if dropped {
            return CycleFaults { dropped, ..Default::default() };
        }
        CycleFaults { dropped, compute_delay_ns, publication_delay_ns, stale_cycles }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_contract::scenario::noise::{DropFault, StaleFault};

    fn delay(d: Distribution, pattern: Pattern) -> Option<DelayFault> {
        Some(DelayFault { delay: d, max_us: 1e6, pattern, from_s: 0.0, until_s: None })
    }

    #[test]
    fn same_seed_same_faults_other_seed_other_faults() {
        let f = LoopFaults {
            compute_delay: delay(Distribution::Exponential { mean_us: 200.0 }, Pattern::Probability(0.3)),
            drop: Some(DropFault {
                pattern: Pattern::Bursts { mean_gap_ms: 50.0, mean_length_ms: 5.0 },
                ..Default::default()
            }),
            ..Default::default()
        };
        let run = |seed| {
            let mut p = FaultPlan::new(&f, seed, LoopId::Attitude, 1_000_000);
            (0..5000).map(|n| p.at(n)).collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }

    #[test]
    fn skipping_cycles_does_not_shift_later_draws() {
        let f = LoopFaults {
            drop: Some(DropFault {
                pattern: Pattern::Bursts { mean_gap_ms: 20.0, mean_length_ms: 4.0 },
                ..Default::default()
            }),
            compute_delay: delay(Distribution::Uniform { min_us: 0.0, max_us: 100.0 }, Pattern::Always),
            ..Default::default()
        };
        let mut every = FaultPlan::new(&f, 9, LoopId::Attitude, 1_000_000);
        let all: Vec<_> = (0..2000).map(|n| every.at(n)).collect();
        let mut sparse = FaultPlan::new(&f, 9, LoopId::Attitude, 1_000_000);
        for n in (0..2000).step_by(7) {
            assert_eq!(sparse.at(n), all[n as usize], "cycle {n}");
        }
    }

    #[test]
    fn distributions_have_their_means() {
        let n = 40_000u64;
        let mean_of = |d: Distribution| {
            let mut p = FaultPlan::new(
                &LoopFaults { compute_delay: delay(d, Pattern::Always), ..Default::default() },
                1,
                LoopId::Attitude,
                1_000_000,
            );
            (0..n).map(|c| p.at(c).compute_delay_ns as f64 / 1e3).sum::<f64>() / n as f64
        };
        assert!((mean_of(Distribution::Fixed { us: 250.0 }) - 250.0).abs() < 1e-9);
        assert!((mean_of(Distribution::Uniform { min_us: 100.0, max_us: 300.0 }) - 200.0).abs() < 3.0);
        assert!((mean_of(Distribution::Exponential { mean_us: 200.0 }) - 200.0).abs() < 6.0);
        // Pareto(xm 50, alpha 3): mean = alpha xm / (alpha - 1) = 75.
        assert!((mean_of(Distribution::Pareto { min_us: 50.0, shape: 3.0 }) - 75.0).abs() < 3.0);
        // Log-normal: mean = median exp(sigma^2 / 2).
        let ln = mean_of(Distribution::LogNormal { median_us: 100.0, sigma: 0.5 });
        assert!((ln - 100.0 * (0.125f64).exp()).abs() < 3.0, "{ln}");
    }

    #[test]
    fn patterns_affect_the_share_they_say() {
        let share = |pattern: Pattern| {
            let f = LoopFaults { drop: Some(DropFault { pattern, ..Default::default() }), ..Default::default() };
            let mut p = FaultPlan::new(&f, 5, LoopId::Position, 10_000_000);
            (0..50_000).filter(|n| p.at(*n).dropped).count() as f64 / 50_000.0
        };
        assert_eq!(share(Pattern::Always), 1.0);
        assert!((share(Pattern::Probability(0.1)) - 0.1).abs() < 0.01);
        assert!((share(Pattern::Periodic { every_ms: 1000.0, length_ms: 250.0 }) - 0.25).abs() < 1e-9);
        // Bursts: on share = length / (gap + length) = 50 / 250.
        let b = share(Pattern::Bursts { mean_gap_ms: 200.0, mean_length_ms: 50.0 });
        assert!((b - 0.2).abs() < 0.04, "{b}");
    }

    #[test]
    fn window_and_stale() {
        let f = LoopFaults {
            stale_input: Some(StaleFault { cycles: 4, pattern: Pattern::Always, from_s: 1.0, until_s: Some(2.0) }),
            ..Default::default()
        };
        let mut p = FaultPlan::new(&f, 1, LoopId::Attitude, 1_000_000);
        let stale: Vec<u32> = (0..3000).map(|n| p.at(n).stale_cycles).collect();
        assert!(stale[..1000].iter().all(|c| *c == 0));
        assert!(stale[1000..2000].iter().all(|c| *c == 4));
        assert!(stale[2000..].iter().all(|c| *c == 0));
        assert_eq!(p.max_stale_cycles(), 4);
    }
}
