//! `[noise]`: the timing abuse of a run. Injected faults act on a loop's cycles (in `rig run` by
//! the process's cycle runtime, in `rig sim` and lockstep through the explicit schedule); CPU
//! noise is real interference from burner threads beside the loops (`rig run` realtime only).
//!
//! Every random draw is keyed by the scenario's `seed`, the loop and the cycle index, so a run's
//! faults are the same in every mode and every replay. The vocabulary follows PX4's failure
//! injection: a *slow* loop (`compute_delay`), a *delayed* output (`publication_delay`), an
//! *intermittent* loop (`drop`), a *stuck* input (`stale_input`); each can come in bursts. The
//! checks of every fault and burner sit beside their types.
//!
//! ```toml
//! [noise.attitude.compute_delay]
//! delay = { exponential = { mean_us = 300 } }
//! pattern = { bursts = { mean_gap_ms = 400, mean_length_ms = 40 } }
//!
//! [noise.attitude.stale_input]
//! cycles = 3
//! pattern = { probability = 0.05 }
//!
//! [[noise.cpu]]
//! core = 1
//! policy = "fifo"
//! priority = 90
//! duty = 0.2
//! burst_ms = 2
//! ```

use serde::{Deserialize, Serialize};

use super::MAX_DURATION_S;
use super::validate::Validator;

/// The `[noise]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct NoiseConfig {
    /// Faults of the attitude loop's cycles.
    #[serde(default)]
    pub attitude: LoopFaults,
    /// Faults of the position loop's cycles.
    #[serde(default)]
    pub position: LoopFaults,
    /// CPU burners started beside the loops (realtime runs only; `rig sim` and lockstep ignore them).
    #[serde(default)]
    pub cpu: Vec<CpuNoise>,
}

impl NoiseConfig {
    /// Whether the section asks for anything at all.
    pub fn is_quiet(&self) -> bool {
        self.attitude.is_empty() && self.position.is_empty() && self.cpu.is_empty()
    }
}

/// The faults of one loop. Each kind at most once; they combine (a cycle can be slow and stale).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct LoopFaults {
    /// *Slow*: extra computation after the law ran, busy on the loop's CPU (it occupies the loop
    /// and can make it miss its deadline).
    #[serde(default)]
    pub compute_delay: Option<DelayFault>,
    /// *Delayed*: the output is held back before it is published (the loop sleeps: transport or IO
    /// latency, no CPU burnt). Also occupies the loop.
    #[serde(default)]
    pub publication_delay: Option<DelayFault>,
    /// *Intermittent*: the cycle does not run at all (no output, the law's state does not advance).
    #[serde(default)]
    pub drop: Option<DropFault>,
    /// *Stuck*: the loop reads the plant state it read `cycles` cycles ago instead of the newest.
    #[serde(default)]
    pub stale_input: Option<StaleFault>,
}

impl LoopFaults {
    pub fn is_empty(&self) -> bool {
        self.compute_delay.is_none()
            && self.publication_delay.is_none()
            && self.drop.is_none()
            && self.stale_input.is_none()
    }
}

/// An extra delay drawn per affected cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DelayFault {
    pub delay: Distribution,
    /// Draws are clamped to this, us (heavy tails would otherwise stall a run). Default 1 s.
    #[serde(default = "default_max_us")]
    pub max_us: f64,
    #[serde(default)]
    pub pattern: Pattern,
    /// Active from this sim time, s (default 0).
    #[serde(default)]
    pub from_s: f64,
    /// Active until this sim time, s (default: the end).
    #[serde(default)]
    pub until_s: Option<f64>,
}

fn default_max_us() -> f64 {
    1e6
}

/// A dropped cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct DropFault {
    /// Which cycles it affects (default: every cycle of its window).
    #[serde(default)]
    pub pattern: Pattern,
    /// Active from this sim time, s (default 0).
    #[serde(default)]
    pub from_s: f64,
    /// Active until this sim time, s (default: the end).
    #[serde(default)]
    pub until_s: Option<f64>,
}

/// A stale input: the sample of `cycles` cycles ago.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StaleFault {
    /// How many of the loop's cycles old the sample is (1..=1000).
    pub cycles: u32,
    /// Which cycles it affects (default: every cycle of its window).
    #[serde(default)]
    pub pattern: Pattern,
    /// Active from this sim time, s (default 0).
    #[serde(default)]
    pub from_s: f64,
    /// Active until this sim time, s (default: the end).
    #[serde(default)]
    pub until_s: Option<f64>,
}

/// Distribution of an injected delay, us.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Distribution {
    /// The same delay every time.
    Fixed {
        /// The delay, us.
        us: f64,
    },
    /// Uniform between two bounds.
    Uniform {
        /// The shortest delay, us.
        min_us: f64,
        /// The longest delay, us.
        max_us: f64,
    },
    /// Exponential (memoryless).
    Exponential {
        /// The mean delay, us.
        mean_us: f64,
    },
    /// Heavy-tailed: Pareto with scale `min_us` and tail index `shape` (mean infinite for
    /// shape <= 1; `max_us` of the fault bounds it).
    Pareto {
        /// The scale: the shortest delay, us.
        min_us: f64,
        /// The tail index (smaller: heavier tail).
        shape: f64,
    },
    /// Heavy-tailed, all moments finite: `median_us * exp(sigma N(0, 1))`.
    LogNormal {
        /// The median delay, us.
        median_us: f64,
        /// The spread of `ln(delay)`.
        sigma: f64,
    },
}

/// Which cycles a fault affects (within its `from_s..until_s` window).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Pattern {
    /// Every cycle.
    #[default]
    Always,
    /// Each cycle independently with this probability.
    Probability(f64),
    /// On for `length_ms` at the start of every `every_ms`.
    Periodic {
        /// The period of the pattern, ms.
        every_ms: f64,
        /// How long it is on at the start of each period, ms.
        length_ms: f64,
    },
    /// Random bursts: a two-state chain with mean off time `mean_gap_ms` and mean on time
    /// `mean_length_ms` (exponential, drawn per cycle).
    Bursts {
        /// Mean time between bursts, ms.
        mean_gap_ms: f64,
        /// Mean length of a burst, ms.
        mean_length_ms: f64,
    },
}

/// One CPU burner thread.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CpuNoise {
    /// The core it is pinned to.
    pub core: usize,
    #[serde(default)]
    pub policy: NoisePolicy,
    /// SCHED_FIFO priority (1-99) for `policy = "fifo"`; compare with the loops' (plant 85,
    /// attitude 80, position 70 by default). Must be 0 (the default) for `other`.
    #[serde(default)]
    pub priority: u8,
    /// Share of the time spent burning, (0, 1].
    pub duty: f64,
    /// Length of one burst, ms (mean length for `random`).
    pub burst_ms: f64,
    #[serde(default)]
    pub timing: BurstTiming,
    /// 0: burn the ALU only. Otherwise stride through a buffer of this size while burning, to
    /// evict the loops' cache lines and load the memory bus (use more than the last-level cache).
    #[serde(default)]
    pub memory_kib: u64,
}

/// Scheduling policy of a burner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum NoisePolicy {
    #[default]
    Other,
    Fifo,
}

/// How bursts follow each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BurstTiming {
    /// Burst, gap, burst, ... with fixed lengths.
    #[default]
    Periodic,
    /// Exponential burst and gap lengths with the same means (seeded).
    Random,
}

impl CpuNoise {
    /// Mean gap between bursts, ms.
    pub fn gap_ms(&self) -> f64 {
        self.burst_ms * (1.0 - self.duty) / self.duty
    }
}

impl NoiseConfig {
    /// `has_position`: whether the run has a position loop (its faults need one).
    pub(crate) fn validate(&self, has_position: bool, v: &mut Validator) {
        self.attitude.validate("noise.attitude", v);
        if !has_position {
            v.check(self.position.is_empty(), "noise.position", || {
                "this scenario has no position loop to inject faults into".into()
            });
        }
        self.position.validate("noise.position", v);
        for (i, c) in self.cpu.iter().enumerate() {
            c.validate(&format!("noise.cpu.{i}"), v);
        }
    }
}

impl LoopFaults {
    fn validate(&self, base: &str, v: &mut Validator) {
        for (kind, d) in [("compute_delay", &self.compute_delay), ("publication_delay", &self.publication_delay)] {
            if let Some(d) = d {
                d.validate(&format!("{base}.{kind}"), v);
            }
        }
        if let Some(d) = &self.drop {
            check_activation(&d.pattern, d.from_s, d.until_s, &format!("{base}.drop"), v);
        }
        if let Some(st) = &self.stale_input {
            let p = format!("{base}.stale_input");
            v.check((1..=1000).contains(&st.cycles), &format!("{p}.cycles"), || {
                format!("must be within 1..=1000 (got {})", st.cycles)
            });
            check_activation(&st.pattern, st.from_s, st.until_s, &p, v);
        }
    }
}

impl DelayFault {
    fn validate(&self, p: &str, v: &mut Validator) {
        self.delay.validate(&format!("{p}.delay"), v);
        v.positive(self.max_us, &format!("{p}.max_us"));
        check_activation(&self.pattern, self.from_s, self.until_s, p, v);
    }
}

impl Distribution {
    fn validate(&self, p: &str, v: &mut Validator) {
        match self {
            Self::Fixed { us } => v.non_negative(*us, &format!("{p}.fixed.us")),
            Self::Uniform { min_us, max_us } => {
                v.non_negative(*min_us, &format!("{p}.uniform.min_us"));
                v.check(max_us.is_finite() && max_us >= min_us, &format!("{p}.uniform.max_us"), || {
                    format!("must be >= min_us (got {max_us})")
                });
            }
            Self::Exponential { mean_us } => v.positive(*mean_us, &format!("{p}.exponential.mean_us")),
            Self::Pareto { min_us, shape } => {
                v.positive(*min_us, &format!("{p}.pareto.min_us"));
                v.positive(*shape, &format!("{p}.pareto.shape"));
            }
            Self::LogNormal { median_us, sigma } => {
                v.positive(*median_us, &format!("{p}.log_normal.median_us"));
                v.non_negative(*sigma, &format!("{p}.log_normal.sigma"));
            }
        }
    }
}

/// When a fault is active: its window (`from_s`, `until_s`) and its pattern, under `p`.
fn check_activation(pattern: &Pattern, from_s: f64, until_s: Option<f64>, p: &str, v: &mut Validator) {
    v.non_negative(from_s, &format!("{p}.from_s"));
    if let Some(u) = until_s {
        v.check(u.is_finite() && u > from_s, &format!("{p}.until_s"), || format!("must be > from_s (got {u})"));
    }
    match pattern {
        Pattern::Always => {}
        Pattern::Probability(prob) => {
            v.check(prob.is_finite() && (0.0..=1.0).contains(prob), &format!("{p}.pattern.probability"), || {
                format!("must be within [0, 1] (got {prob})")
            })
        }
        Pattern::Periodic { every_ms, length_ms } => {
            v.positive(*every_ms, &format!("{p}.pattern.periodic.every_ms"));
            v.check(
                length_ms.is_finite() && *length_ms > 0.0 && length_ms <= every_ms,
                &format!("{p}.pattern.periodic.length_ms"),
                || format!("must be within (0, every_ms] (got {length_ms})"),
            );
        }
        Pattern::Bursts { mean_gap_ms, mean_length_ms } => {
            v.positive(*mean_gap_ms, &format!("{p}.pattern.bursts.mean_gap_ms"));
            v.positive(*mean_length_ms, &format!("{p}.pattern.bursts.mean_length_ms"));
        }
    }
}

impl CpuNoise {
    fn validate(&self, p: &str, v: &mut Validator) {
        v.check(self.duty.is_finite() && self.duty > 0.0 && self.duty <= 1.0, &format!("{p}.duty"), || {
            format!("must be within (0, 1] (got {})", self.duty)
        });
        v.positive(self.burst_ms, &format!("{p}.burst_ms"));
        v.check(self.burst_ms <= MAX_DURATION_S * 1e3, &format!("{p}.burst_ms"), || {
            format!("at most the longest run, {:e} ms (got {})", MAX_DURATION_S * 1e3, self.burst_ms)
        });
        match self.policy {
            NoisePolicy::Fifo => v.check((1..=99).contains(&self.priority), &format!("{p}.priority"), || {
                format!("a SCHED_FIFO burner needs a priority within 1..=99 (got {})", self.priority)
            }),
            NoisePolicy::Other => v.check(self.priority == 0, &format!("{p}.priority"), || {
                "SCHED_OTHER has no priority: leave it out or use policy = \"fifo\"".into()
            }),
        }
        v.check(self.memory_kib <= 4 << 20, &format!("{p}.memory_kib"), || {
            format!("at most 4 GiB (got {} KiB)", self.memory_kib)
        });
    }
}
