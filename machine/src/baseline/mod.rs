//! `rig baseline` and `rig run --baseline`: the machine's floor in the rig's conditions.
//!
//! One [`Block`] measures, one part after the other (never two parts at once):
//!
//! 1. **Wake probes**: for each realtime loop of the scenario (plant, attitude, position), a thread
//!    placed as [`placement::resolve`] places the loop (core, SCHED_FIFO priority, wake mode)
//!    wakes on the loop's absolute release grid ([`Periodic`] on CLOCK_MONOTONIC, the loops' own
//!    code) and does nothing else. Its records go through the loops' own estimator
//!    ([`TimingBuilder`]): wake latency in cyclictest's sense (catch-up cycles after a stall are
//!    left out, as cyclictest skips missed periods) and stalls over 1 ms counted once. Probes on
//!    different cores run at the same time, as the loops do; probes that share a core run one
//!    after the other, so no probe ever measures another probe.
//! 2. **cyclictest** (rt-tests), when installed, with the same core, priority, period and PM QoS
//!    setting as each probe, in the same rounds. Absent, the result says so.
//! 3. **Wake-up round trips** through an iceoryx2 event pair (the mechanism the rig's channels
//!    wake their subscribers with), paced at the plant's period: the pinger placed as the plant,
//!    the ponger placed as the attitude loop (cross-core), then on the plant's core (same core).
//! 4. **The bare iceoryx2 channel**: publish-subscribe plus its paired event, publisher placed as
//!    the plant, subscriber as the attitude loop, at the plant's period; latency from the stamp
//!    taken just before `send` to the subscriber's wake.
//!
//! The scenario's `[rig] cpu_dma_latency_us` is held through every part, as the launcher holds
//! it through a run, and memory is locked while measuring when the loops lock theirs. A refused
//! SCHED_FIFO is a warning: the probe measures under SCHED_OTHER and says so.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Barrier, Mutex};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use rig_contract::msg::{Header, LoopTiming, PlantState, Role};
use rig_contract::scenario::{RunMode, Scenario, Trigger};
use rig_metrics::baseline::{Floor, Floors};
use rig_metrics::timing::{NsHistogram, Percentiles, ProcessTiming, TimingBuilder};
use rig_runtime::clock::{Clock, Monotonic, monotonic_ns};
use rig_runtime::periodic::{MissPolicy, Periodic, WakeMode};
use rig_runtime::placement::{self, Placement};
use rig_runtime::rt::{self, RtRequest};
use rig_runtime::stats::CpuTicks;
use rig_runtime::{bus, signal};
use serde::{Deserialize, Serialize};

mod channels;
mod cyclictest;
mod flight;
mod render;
mod wake;

use channels::*;
pub use channels::{BareChannel, BarePublisher, BareSubscriber};
use cyclictest::*;
pub use cyclictest::{CyclictestHistogram, cyclictest, cyclictest_args, cyclictest_installed, parse_cyclictest};
pub use flight::{after_flight, before_flight, floors};
pub use render::render;
use wake::*;

/// Version of [`Baseline`]'s JSON layout.
pub const BASELINE_SCHEMA: &str = "rig.baseline.v1";
/// The log's metadata record of `rig run --baseline`: `before` and `after` (each block's
/// [`Baseline`]) and `floor` (the pooled [`Floors`]), JSON strings.
use rig_metrics::baseline::BASELINE_METADATA;
/// A stall: a wake more than this late.
const STALL_NS: u64 = 1_000_000;
/// cyclictest's histogram bound (`-h`), us; later wakes are its overflows.
pub const CYCLICTEST_HISTOGRAM_US: u64 = 20_000;

/// One block of measurements: every part of the floor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Baseline {
    /// [`BASELINE_SCHEMA`].
    pub schema: String,
    pub scenario: String,
    /// The placement measured: `realtime` or `lockstep` (the scenario's mode).
    pub mode: String,
    pub cores: usize,
    /// Length of each part, s.
    pub seconds_per_part: f64,
    pub cpu_dma_latency: PmQos,
    /// One per realtime loop.
    pub wake: Vec<WakeProbe>,
    pub cyclictest: Cyclictest,
    pub round_trip: RoundTrips,
    pub channel: ChannelLatency,
    /// Share of the machine's CPU time over the block (/proc/stat) the host took (steal: a VM's
    /// hypervisor ran something else), and the share that was busy (anything else running shows).
    pub steal_share: f64,
    pub busy_share: f64,
    /// Refused settings and other caveats of this block.
    pub warnings: Vec<String>,
}

/// The PM QoS setting of the block (`[rig] cpu_dma_latency_us`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PmQos {
    /// `None`: left alone, as the run leaves it.
    pub requested_us: Option<u32>,
    /// The request was held through the block.
    pub held: bool,
}

/// A thread woken like one loop, on the loop's core, at its priority and period.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WakeProbe {
    /// The loop's process name (`plant`, `attitude-ctl`, `position-ctl`).
    pub role: String,
    pub core: usize,
    /// SCHED_FIFO priority asked for (`None`: SCHED_OTHER).
    pub priority: Option<u8>,
    /// What the kernel granted, short: `FIFO 85` or `OTHER`.
    pub granted: String,
    /// What the kernel granted, in full.
    pub in_effect: String,
    /// `sleep`, or `hybrid, spin N us`.
    pub wake: String,
    pub period_us: f64,
    /// Wake latency of the cycles that slept (catch-up cycles left out).
    pub latency: Percentiles,
    /// Stalls over 1 ms, each counted once.
    pub stalls_over_1ms: u64,
    /// Releases that had passed before the probe could sleep for them (after a stall).
    pub missed_periods: u64,
}

/// cyclictest's side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cyclictest {
    pub installed: bool,
    /// Why there are no runs, when there are none.
    pub note: Option<String>,
    pub runs: Vec<CyclictestRun>,
}

/// One cyclictest run, at one probe's core, priority, period and PM QoS.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CyclictestRun {
    pub role: String,
    pub core: usize,
    pub priority: Option<u8>,
    pub period_us: f64,
    /// The command line run.
    pub command: String,
    /// From its histogram (1 us buckets); `None` if it failed.
    pub latency: Option<Percentiles>,
    /// Samples over 1 ms (cyclictest skips missed periods: each stall is one sample).
    pub stalls_over_1ms: u64,
    pub error: Option<String>,
}

/// Wake-up round trips through an iceoryx2 event pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoundTrips {
    pub same_core: Option<RoundTrip>,
    /// `None` on a one-core machine.
    pub cross_core: Option<RoundTrip>,
}

/// Ping (notify), pong (notify back), measured at the pinger.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoundTrip {
    /// `[pinger, ponger]`.
    pub cores: [usize; 2],
    pub priorities: [Option<u8>; 2],
    /// What the kernel granted each, short (`FIFO 85`, `OTHER`).
    pub granted: [String; 2],
    pub period_us: f64,
    pub latency: Percentiles,
    /// Pings without a pong within a second.
    pub lost: u64,
}

/// The bare iceoryx2 channel (publish-subscribe plus its paired event).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelLatency {
    pub publisher_core: usize,
    pub subscriber_core: usize,
    pub publisher_priority: Option<u8>,
    pub subscriber_priority: Option<u8>,
    /// What the kernel granted each, short (`FIFO 85`, `OTHER`).
    pub publisher_granted: String,
    pub subscriber_granted: String,
    /// What the kernel granted the subscriber, in full.
    pub subscriber_in_effect: String,
    pub period_us: f64,
    /// From the stamp taken just before `send` to the subscriber's wake.
    pub latency: Percentiles,
    /// Messages sent but never received.
    pub lost: u64,
}

/// A measured block and the samples it rests on (so blocks pool into one floor).
#[derive(Debug, Clone)]
pub struct Block {
    pub baseline: Baseline,
    /// Every probe cycle, per loop.
    wake: Vec<(Role, u64, Vec<LoopTiming>)>,
    channel: NsHistogram,
}

/// A loop to probe: its role, placement and period.
struct Target {
    role: Role,
    placement: Placement,
    period_ns: u64,
}

impl Target {
    fn core(&self) -> usize {
        self.placement.rt.core.unwrap_or(0)
    }
    fn priority(&self) -> Option<u8> {
        self.placement.rt.fifo_priority
    }
    /// The loop's thread settings, without memory locking (process-wide: held for the block).
    fn thread_request(&self) -> RtRequest {
        RtRequest { lock_memory: false, ..self.placement.rt.clone() }
    }
}

fn targets(s: &Scenario, cores: usize) -> Vec<Target> {
    let t = s.timing();
    [
        (Role::Plant, Some(t.plant_period_ns)),
        (Role::Attitude, Some(t.attitude_period_ns)),
        (Role::Position, t.position_period_ns),
    ]
    .into_iter()
    .filter_map(|(role, period)| {
        period.map(|period_ns| Target { role, placement: placement::resolve(s, role, cores), period_ns })
    })
    .collect()
}

/// Targets in rounds: one per core per round, each core's in the scenario's order.
fn rounds(targets: &[Target]) -> Vec<Vec<&Target>> {
    let mut by_core: BTreeMap<usize, Vec<&Target>> = BTreeMap::new();
    for t in targets {
        by_core.entry(t.core()).or_default().push(t);
    }
    let n = by_core.values().map(Vec::len).max().unwrap_or(0);
    (0..n).map(|r| by_core.values().filter_map(|v| v.get(r).copied()).collect()).collect()
}

/// Wall time of one block of `seconds` per part on this machine's placement of `s`, s (about).
pub fn estimated_seconds(s: &Scenario, seconds: f64) -> f64 {
    let n = rounds(&targets(s, placement::cores())).len() as f64;
    let cyclictest = if cyclictest_installed() { n } else { 0.0 };
    seconds * (n + cyclictest + 3.0)
}

fn push_unique(warnings: &mut Vec<String>, w: impl Into<String>) {
    let w = w.into();
    if !warnings.contains(&w) {
        warnings.push(w);
    }
}

fn granted(in_effect: &rt::InEffect) -> String {
    if in_effect.policy == "SCHED_FIFO" || in_effect.policy == "SCHED_RR" {
        format!("{} {}", &in_effect.policy[6..], in_effect.priority)
    } else {
        in_effect.policy.trim_start_matches("SCHED_").to_string()
    }
}

/// Locks memory for the block (when the loops lock theirs) and unlocks it after: the launcher
/// must not keep its later allocations (a whole log, rewritten) locked.
struct MemoryLock(bool);

impl MemoryLock {
    fn new(want: bool, warnings: &mut Vec<String>) -> Self {
        if !want {
            return Self(false);
        }
        let r = rt::apply(&RtRequest { lock_memory: true, ..Default::default() });
        let locked = r.warnings.is_empty();
        for w in r.warnings {
            push_unique(warnings, w);
        }
        Self(locked)
    }
}

impl Drop for MemoryLock {
    fn drop(&mut self) {
        if self.0 {
            // SAFETY: plain syscall.
            unsafe { libc::munlockall() };
        }
    }
}

fn interrupted() -> Result<()> {
    if signal::stop_requested() { bail!("interrupted while measuring the baseline") } else { Ok(()) }
}

/// Measures one block of `seconds` per part for scenario `s` (its placement, periods, wake modes
/// and PM QoS setting).
pub fn measure(s: &Scenario, seconds: f64) -> Result<Block> {
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= 3600.0) {
        bail!("the baseline's seconds per part must be a number of seconds in (0, 3600], not {seconds}");
    }
    set_log_level(LogLevel::Error);
    let cores = placement::cores();
    let targets = targets(s, cores);
    let mut warnings = vec![];
    if s.rig.mode == RunMode::Lockstep {
        warnings.push(
            "lockstep placement: the loops do not wake on the clock in lockstep; the probes measure their placement only"
                .to_string(),
        );
    }
    let requested_us = s.rig.cpu_dma_latency_us;
    let pm_qos = match requested_us {
        Some(us) => match rt::hold_cpu_dma_latency(us) {
            Ok(f) => Some(f),
            Err(e) => {
                warnings.push(format!(
                    "cannot hold /dev/cpu_dma_latency at {us} us ({e}); deep idle states stay allowed (needs root)"
                ));
                None
            }
        },
        None => None,
    };
    let memory = MemoryLock::new(targets.iter().any(|t| t.placement.rt.lock_memory), &mut warnings);
    let ticks = CpuTicks::read();

    let (wake, records) = wake_probes(&targets, seconds, &mut warnings)?;
    interrupted()?;
    let cyclictest = cyclictests(&targets, seconds, requested_us);
    interrupted()?;
    let round_trip = round_trips(&targets, cores, seconds, &mut warnings)?;
    interrupted()?;
    let (channel, channel_hist) = channel(&targets, seconds, &mut warnings)?;
    interrupted()?;
    let (steal_share, busy_share) = match (CpuTicks::read(), ticks) {
        (Some(now), Some(then)) => now.shares(&then),
        _ => (0.0, 0.0),
    };
    drop(memory);
    let held = pm_qos.is_some();
    drop(pm_qos);
    Ok(Block {
        baseline: Baseline {
            schema: BASELINE_SCHEMA.to_string(),
            scenario: s.name.clone(),
            mode: match s.rig.mode {
                RunMode::Realtime => "realtime",
                RunMode::Lockstep => "lockstep",
            }
            .to_string(),
            cores,
            seconds_per_part: seconds,
            cpu_dma_latency: PmQos { requested_us, held },
            wake,
            cyclictest,
            round_trip,
            channel,
            steal_share,
            busy_share,
            warnings,
        },
        wake: records,
        channel: channel_hist,
    })
}

#[cfg(test)]
mod tests;
