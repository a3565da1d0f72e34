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

// ---------------------------------------------------------------------------------------------
// Wake probes.

/// One probe: the loop's placement and release grid for `seconds`, nothing done per cycle.
fn probe(target: &Target, seconds: f64) -> (Vec<LoopTiming>, rt::RtReport) {
    let report = rt::apply(&target.thread_request());
    let period = target.period_ns;
    let cycles = ((seconds * 1e9) / period as f64).ceil().max(1.0) as u64;
    let mut out = Vec::with_capacity(cycles as usize);
    let clock = Monotonic;
    let start = (clock.now_ns() + 10_000_000).next_multiple_of(period);
    let mut p = Periodic::new(start, period, period, target.placement.wake, MissPolicy::RunLate);
    while p.cycles() < cycles && !signal::stop_requested() {
        // `None`: a signal interrupted the sleep; the release is absolute, so wait again.
        let Some(c) = p.wait(&clock) else { continue };
        let mut t = p.finish(&c, clock.now_ns());
        t.role = target.role as u32;
        out.push(t);
    }
    (out, report)
}

/// The loops' estimator over probe records.
fn wake_timing<'a>(role: Role, period_ns: u64, records: impl IntoIterator<Item = &'a LoopTiming>) -> ProcessTiming {
    let mut b = TimingBuilder::default();
    b.set_period(role, period_ns);
    for r in records {
        b.loop_timing(r);
    }
    b.finish().processes.remove(role.name()).unwrap_or_default()
}

fn wake_name(w: WakeMode) -> String {
    match w {
        WakeMode::Sleep => "sleep".into(),
        WakeMode::Hybrid { spin_ns } => format!("hybrid, spin {} us", spin_ns / 1000),
    }
}

type Records = Vec<(Role, u64, Vec<LoopTiming>)>;

fn wake_probes(targets: &[Target], seconds: f64, warnings: &mut Vec<String>) -> Result<(Vec<WakeProbe>, Records)> {
    let mut done: Vec<(usize, Vec<LoopTiming>, rt::RtReport)> = vec![];
    for round in rounds(targets) {
        let results = std::thread::scope(|sc| {
            let handles: Vec<_> = round
                .iter()
                .map(|t| {
                    let t: &Target = t;
                    std::thread::Builder::new()
                        .name(format!("probe-{}", t.role.name()))
                        .spawn_scoped(sc, move || probe(t, seconds))
                        .map(|h| (t, h))
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    let (t, h) = h.context("cannot start a wake probe thread")?;
                    let (records, report) = h.join().map_err(|_| anyhow!("the {} probe panicked", t.role.name()))?;
                    Ok((t, records, report))
                })
                .collect::<Result<Vec<_>>>()
        })?;
        for (t, records, report) in results {
            let i = targets.iter().position(|x| std::ptr::eq(x, t)).expect("a target of this block");
            done.push((i, records, report));
        }
        interrupted()?;
    }
    done.sort_by_key(|d| d.0);
    let mut probes = vec![];
    let mut records = vec![];
    for (i, recs, report) in done {
        let t = &targets[i];
        for w in report.warnings {
            push_unique(warnings, format!("{} probe: {w}", t.role.name()));
        }
        let timing = wake_timing(t.role, t.period_ns, &recs);
        probes.push(WakeProbe {
            role: t.role.name().to_string(),
            core: t.core(),
            priority: t.priority(),
            granted: granted(&report.in_effect),
            in_effect: report.in_effect.describe(),
            wake: wake_name(t.placement.wake),
            period_us: t.period_ns as f64 / 1000.0,
            latency: timing.wake_latency,
            stalls_over_1ms: timing.stalls_over_1ms,
            missed_periods: timing.catch_up_cycles,
        });
        records.push((t.role, t.period_ns, recs));
    }
    Ok((probes, records))
}

// ---------------------------------------------------------------------------------------------
// cyclictest.

/// Whether `cyclictest` can be started.
pub fn cyclictest_installed() -> bool {
    Command::new("cyclictest").arg("--help").stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok()
}

/// A parsed cyclictest histogram (`-h`, one thread).
#[derive(Debug, Clone)]
pub struct CyclictestHistogram {
    /// Every sample, at its bucket's lower edge; overflows at the histogram's bound.
    pub samples: NsHistogram,
    /// `# Max Latencies`, us.
    pub max_us: u64,
    pub overflows: u64,
    /// Samples of 1 ms or more (buckets from 1000 us, and the overflows).
    pub over_1ms: u64,
}

/// Parses the output of `cyclictest -q -h BOUND -t 1`; `None` without a histogram.
pub fn parse_cyclictest(text: &str, bound_us: u64) -> Option<CyclictestHistogram> {
    let mut samples = NsHistogram::default();
    let (mut max_us, mut overflows, mut over_1ms, mut seen) = (None, 0, 0, false);
    for line in text.lines() {
        let field =
            |prefix: &str| line.strip_prefix(prefix).and_then(|r| r.split_whitespace().next()?.parse::<u64>().ok());
        if let Some(v) = field("# Max Latencies:") {
            max_us = Some(v);
        } else if let Some(v) = field("# Histogram Overflows:") {
            overflows = v;
        } else if !line.starts_with('#') {
            let mut it = line.split_whitespace();
            if let (Some(Ok(us)), Some(Ok(n))) = (it.next().map(str::parse::<u64>), it.next().map(str::parse::<u64>)) {
                seen = true;
                if n > 0 {
                    samples.record_n(us * 1000, n);
                    if us >= 1000 {
                        over_1ms += n;
                    }
                }
            }
        }
    }
    if !seen {
        return None;
    }
    if overflows > 0 {
        samples.record_n(bound_us * 1000, overflows);
    }
    Some(CyclictestHistogram { samples, max_us: max_us?, overflows, over_1ms: over_1ms + overflows })
}

/// The arguments of one cyclictest run: one thread, memory locked, histogram, summary only;
/// `--latency=US` for a PM QoS request, `--laptop` to leave PM QoS alone (as the rig does when
/// `[rig] cpu_dma_latency_us` is absent).
pub fn cyclictest_args(
    core: usize,
    priority: Option<u8>,
    period_us: u64,
    seconds: f64,
    cpu_dma_latency_us: Option<u32>,
) -> Vec<String> {
    let loops = ((seconds * 1e6) / period_us.max(1) as f64).round().max(1.0) as u64;
    let mut a: Vec<String> = vec!["-m".into(), "-q".into(), "-t".into(), "1".into()];
    match priority {
        Some(p) => a.extend(["-p".into(), p.to_string()]),
        None => a.push("--policy=other".into()),
    }
    a.extend(["-i".into(), period_us.to_string(), "-a".into(), core.to_string(), "-l".into(), loops.to_string()]);
    a.extend(["-h".into(), CYCLICTEST_HISTOGRAM_US.to_string()]);
    a.push(match cpu_dma_latency_us {
        Some(us) => format!("--latency={us}"),
        None => "--laptop".into(),
    });
    a
}

/// A started cyclictest run.
struct Running {
    run: CyclictestRun,
    child: Option<std::process::Child>,
}

fn start_cyclictest(
    role: &str,
    core: usize,
    priority: Option<u8>,
    period_us: u64,
    seconds: f64,
    cpu_dma_latency_us: Option<u32>,
) -> Running {
    let args = cyclictest_args(core, priority, period_us, seconds, cpu_dma_latency_us);
    let run = CyclictestRun {
        role: role.to_string(),
        core,
        priority,
        period_us: period_us as f64,
        command: format!("cyclictest {}", args.join(" ")),
        latency: None,
        stalls_over_1ms: 0,
        error: None,
    };
    match Command::new("cyclictest").args(&args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn() {
        Ok(child) => Running { run, child: Some(child) },
        Err(e) => {
            Running { run: CyclictestRun { error: Some(format!("cannot start cyclictest: {e}")), ..run }, child: None }
        }
    }
}

fn finish_cyclictest(r: Running) -> CyclictestRun {
    let mut run = r.run;
    let Some(child) = r.child else { return run };
    match child.wait_with_output() {
        Ok(out) => {
            let stdout = String::from_utf8_lossy(&out.stdout);
            match parse_cyclictest(&stdout, CYCLICTEST_HISTOGRAM_US) {
                Some(h) if out.status.success() => {
                    // A percentile reads a bucket's highest equivalent value, which can pass cyclictest's
                    // own (exact) maximum by a fraction of a us: cap at it.
                    let mut p = h.samples.percentiles();
                    p.max_us = h.max_us as f64;
                    for q in [&mut p.p50_us, &mut p.p99_us, &mut p.p999_us] {
                        *q = q.min(p.max_us);
                    }
                    run.latency = Some(p);
                    run.stalls_over_1ms = h.over_1ms;
                }
                _ => {
                    let stderr = String::from_utf8_lossy(&out.stderr);
                    let last = stderr.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("no output");
                    run.error = Some(format!("cyclictest failed ({}): {last}", out.status));
                }
            }
        }
        Err(e) => run.error = Some(format!("cyclictest did not finish: {e}")),
    }
    run
}

/// One cyclictest run at `core`, `priority`, `period_us`, for `seconds`, with the PM QoS
/// setting `cpu_dma_latency_us` (see [`cyclictest_args`]).
pub fn cyclictest(
    role: &str,
    core: usize,
    priority: Option<u8>,
    period_us: u64,
    seconds: f64,
    cpu_dma_latency_us: Option<u32>,
) -> CyclictestRun {
    finish_cyclictest(start_cyclictest(role, core, priority, period_us, seconds, cpu_dma_latency_us))
}

/// cyclictest at each probe's settings. Without the right to SCHED_FIFO it refuses to start (it
/// checks for it whatever the policy asked): each run then says so.
fn cyclictests(targets: &[Target], seconds: f64, cpu_dma_latency_us: Option<u32>) -> Cyclictest {
    if !cyclictest_installed() {
        return Cyclictest {
            installed: false,
            note: Some("cyclictest is not installed (rt-tests; scripts/setup.sh installs it): skipped".into()),
            runs: vec![],
        };
    }
    let mut runs = vec![];
    for round in rounds(targets) {
        let started: Vec<Running> = round
            .iter()
            .map(|t| {
                start_cyclictest(
                    t.role.name(),
                    t.core(),
                    t.priority(),
                    (t.period_ns / 1000).max(1),
                    seconds,
                    cpu_dma_latency_us,
                )
            })
            .collect();
        runs.extend(started.into_iter().map(finish_cyclictest));
        if signal::stop_requested() {
            break;
        }
    }
    let order = |r: &CyclictestRun| targets.iter().position(|t| t.role.name() == r.role);
    runs.sort_by_key(order);
    Cyclictest { installed: true, note: None, runs }
}

// ---------------------------------------------------------------------------------------------
// iceoryx2: bare channels and event pairs.

type PsFactory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, PlantState, ()>;
type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

static SERVICES: AtomicU64 = AtomicU64::new(0);

/// A fresh service name of this process, under the rig's resource prefix.
fn fresh_name(what: &str) -> String {
    format!("rig/baseline-{}-{}/{what}", std::process::id(), SERVICES.fetch_add(1, Ordering::Relaxed))
}

fn iox<E: std::fmt::Debug>(what: &str) -> impl FnOnce(E) -> anyhow::Error + '_ {
    move |e| anyhow!("iceoryx2: {what}: {e:?}")
}

fn node() -> Result<Node<ipc::Service>> {
    NodeBuilder::new().config(&bus::config()).create::<ipc::Service>().map_err(iox("cannot create a node"))
}

fn event_service(node: &Node<ipc::Service>, name: &str) -> Result<EventFactory> {
    let n = ServiceName::new(name).map_err(iox(name))?;
    node.service_builder(&n).event().open_or_create().map_err(iox(name))
}

/// A bare iceoryx2 channel: a publish-subscribe service of [`PlantState`] paired with an event
/// service of the same name, as the rig's bus pairs them, without the bus around it. Each side
/// opens it with its own node (as separate processes do); keep it alive while its ports are used.
pub struct BareChannel {
    node: Node<ipc::Service>,
    ps: PsFactory,
    ev: EventFactory,
}

impl BareChannel {
    /// Opens (or creates) the channel `name` under the rig's resource prefix.
    pub fn open(name: &str) -> Result<Self> {
        set_log_level(LogLevel::Error);
        let node = node()?;
        let n = ServiceName::new(name).map_err(iox(name))?;
        let ps = node
            .service_builder(&n)
            .publish_subscribe::<PlantState>()
            .subscriber_max_buffer_size(bus::LATEST_BUFFER)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(iox(name))?;
        let ev = event_service(&node, name)?;
        Ok(Self { node, ps, ev })
    }

    pub fn publisher(&self) -> Result<BarePublisher> {
        Ok(BarePublisher {
            publisher: self.ps.publisher_builder().create().map_err(iox("publisher"))?,
            notifier: self.ev.notifier_builder().create().map_err(iox("notifier"))?,
        })
    }

    pub fn subscriber(&self) -> Result<BareSubscriber> {
        Ok(BareSubscriber {
            subscriber: self
                .ps
                .subscriber_builder()
                .buffer_size(bus::LATEST_BUFFER)
                .create()
                .map_err(iox("subscriber"))?,
            listener: self.ev.listener_builder().create().map_err(iox("listener"))?,
        })
    }

    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }
}

/// Sends and notifies.
pub struct BarePublisher {
    publisher: Publisher<ipc::Service, PlantState, ()>,
    notifier: Notifier<ipc::Service>,
}

impl BarePublisher {
    pub fn send(&self, m: &PlantState) -> Result<()> {
        self.publisher.send_copy(*m).map_err(iox("send"))?;
        self.notifier.notify().map_err(iox("notify"))?;
        Ok(())
    }
}

/// Sleeps on the event, then takes the samples.
pub struct BareSubscriber {
    subscriber: Subscriber<ipc::Service, PlantState, ()>,
    listener: Listener<ipc::Service>,
}

impl BareSubscriber {
    /// Sleeps until a notification or `timeout`; the wake time (CLOCK_MONOTONIC, ns) if one came.
    pub fn wait(&self, timeout: Duration) -> Option<u64> {
        match self.listener.timed_wait(|_| {}, timeout) {
            Ok(n) if n > 0 => Some(monotonic_ns()),
            _ => None,
        }
    }

    /// Hands every sample received so far to `f`; returns how many.
    pub fn drain(&self, mut f: impl FnMut(&PlantState)) -> usize {
        let mut n = 0;
        while let Ok(Some(s)) = self.subscriber.receive() {
            f(s.payload());
            n += 1;
        }
        n
    }
}

/// Where the two threads of a pair meet once set up (placed, ports opened), so neither measures
/// before the other listens; if either failed to set up, neither measures.
struct Meet {
    barrier: Barrier,
    failed: AtomicBool,
    /// Set by a side that is done or failed: the other stops too.
    stop: AtomicBool,
}

impl Meet {
    fn new() -> Self {
        Self { barrier: Barrier::new(2), failed: AtomicBool::new(false), stop: AtomicBool::new(false) }
    }

    /// `Ok(None)`: the other side failed to set up.
    fn arrive<T>(&self, setup: Result<T>) -> Result<Option<T>> {
        if setup.is_err() {
            self.failed.store(true, Ordering::SeqCst);
        }
        self.barrier.wait();
        let t = setup?;
        Ok((!self.failed.load(Ordering::SeqCst)).then_some(t))
    }

    fn stopped(&self) -> bool {
        self.stop.load(Ordering::SeqCst) || signal::stop_requested()
    }

    fn stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }
}

/// Joins a side of a pair; a panic becomes an error.
fn join<T>(h: std::thread::ScopedJoinHandle<'_, Result<T>>, what: &str) -> Result<T> {
    h.join().map_err(|_| anyhow!("the {what} thread panicked"))?
}

fn cycles(seconds: f64, period_ns: u64) -> u64 {
    ((seconds * 1e9) / period_ns as f64).ceil().max(1.0) as u64
}

/// Ping-pong through two event services, paced at `period_ns`: the pinger notifies `ping` and
/// sleeps on `pong`, the ponger sleeps on `ping` and notifies `pong`; the round trip is measured
/// at the pinger.
fn round_trip(
    ping_req: RtRequest,
    pong_req: RtRequest,
    period_ns: u64,
    seconds: f64,
    warnings: &Mutex<Vec<String>>,
) -> Result<RoundTrip> {
    let (ping, pong) = (fresh_name("ping"), fresh_name("pong"));
    // Created here, kept through the measurement: both sides only open them.
    let keeper = node()?;
    let _services = (event_service(&keeper, &ping)?, event_service(&keeper, &pong)?);
    let meet = Meet::new();
    let n = cycles(seconds, period_ns);
    let granted_to = Mutex::new([String::new(), String::new()]);
    let note = |side: usize, r: rt::RtReport| {
        let mut w = warnings.lock().unwrap_or_else(|e| e.into_inner());
        for x in r.warnings {
            push_unique(&mut w, format!("round trip: {x}"));
        }
        granted_to.lock().unwrap_or_else(|e| e.into_inner())[side] = granted(&r.in_effect);
    };
    let (hist, lost) = std::thread::scope(|sc| -> Result<(NsHistogram, u64)> {
        let ponger = sc.spawn(|| -> Result<()> {
            note(1, rt::apply(&pong_req));
            let setup = (|| -> Result<_> {
                let node = node()?;
                let listener = event_service(&node, &ping)?.listener_builder().create().map_err(iox("listener"))?;
                let notifier = event_service(&node, &pong)?.notifier_builder().create().map_err(iox("notifier"))?;
                Ok((node, listener, notifier))
            })();
            let Some((_node, listener, notifier)) = meet.arrive(setup)? else { return Ok(()) };
            let r = (|| -> Result<()> {
                while !meet.stopped() {
                    let got = listener.timed_wait(|_| {}, Duration::from_millis(100)).map_err(iox("wait"))?;
                    if got > 0 && !meet.stopped() {
                        notifier.notify().map_err(iox("notify"))?;
                    }
                }
                Ok(())
            })();
            meet.stop();
            r
        });
        let pinger = sc.spawn(|| -> Result<(NsHistogram, u64)> {
            note(0, rt::apply(&ping_req));
            let setup = (|| -> Result<_> {
                let node = node()?;
                let notifier = event_service(&node, &ping)?.notifier_builder().create().map_err(iox("notifier"))?;
                let listener = event_service(&node, &pong)?.listener_builder().create().map_err(iox("listener"))?;
                Ok((node, notifier, listener))
            })();
            let mut hist = NsHistogram::default();
            let mut lost = 0;
            let Some((_node, notifier, listener)) = meet.arrive(setup)? else { return Ok((hist, lost)) };
            let r = (|| -> Result<()> {
                let clock = Monotonic;
                let start = clock.now_ns() + 10_000_000;
                for k in 0..n {
                    if meet.stopped() {
                        break;
                    }
                    clock.sleep_until(start + k * period_ns);
                    let t0 = monotonic_ns();
                    notifier.notify().map_err(iox("notify"))?;
                    if listener.timed_wait(|_| {}, Duration::from_secs(1)).map_err(iox("wait"))? > 0 {
                        hist.record(monotonic_ns() - t0);
                    } else {
                        lost += 1;
                    }
                }
                Ok(())
            })();
            meet.stop();
            // Wake the ponger so it sees the stop.
            let _ = notifier.notify();
            r.map(|_| (hist, lost))
        });
        let p = join(pinger, "pinger");
        meet.stop();
        join(ponger, "ponger")?;
        p
    })?;
    Ok(RoundTrip {
        cores: [ping_req.core.unwrap_or(0), pong_req.core.unwrap_or(0)],
        priorities: [ping_req.fifo_priority, pong_req.fifo_priority],
        granted: granted_to.into_inner().unwrap_or_else(|e| e.into_inner()),
        period_us: period_ns as f64 / 1000.0,
        latency: hist.percentiles(),
        lost,
    })
}

fn target(targets: &[Target], role: Role) -> Result<&Target> {
    targets.iter().find(|t| t.role == role).ok_or_else(|| anyhow!("the scenario has no {} loop", role.name()))
}

fn round_trips(targets: &[Target], cores: usize, seconds: f64, warnings: &mut Vec<String>) -> Result<RoundTrips> {
    let plant = target(targets, Role::Plant)?;
    let attitude = target(targets, Role::Attitude)?;
    let period = plant.period_ns;
    let shared = Mutex::new(std::mem::take(warnings));
    let ping = plant.thread_request();
    let on = |core: usize| RtRequest { core: Some(core), ..attitude.thread_request() };
    // Cross-core: the attitude loop's core, or another one if it shares the plant's.
    let other = if attitude.core() != plant.core() {
        Some(attitude.core())
    } else {
        (cores > 1).then(|| (plant.core() + 1) % cores)
    };
    let cross_core = match other {
        Some(core) => Some(round_trip(ping.clone(), on(core), period, seconds, &shared)?),
        None => None,
    };
    interrupted()?;
    let same_core = Some(round_trip(ping, on(plant.core()), period, seconds, &shared)?);
    *warnings = shared.into_inner().unwrap_or_else(|e| e.into_inner());
    if other.is_none() {
        push_unique(warnings, "one core: no cross-core round trip");
    }
    Ok(RoundTrips { same_core, cross_core })
}

/// The bare channel: publisher placed as the plant, subscriber as the attitude loop.
fn channel(targets: &[Target], seconds: f64, warnings: &mut Vec<String>) -> Result<(ChannelLatency, NsHistogram)> {
    let plant = target(targets, Role::Plant)?;
    let attitude = target(targets, Role::Attitude)?;
    let period = plant.period_ns;
    let name = fresh_name("channel");
    let _keeper = BareChannel::open(&name)?;
    let meet = Meet::new();
    let n = cycles(seconds, period);
    let ((hist, received, sub_report), (sent, pub_report)) = std::thread::scope(|sc| {
        let sub = sc.spawn(|| -> Result<(NsHistogram, u64, rt::RtReport)> {
            let report = rt::apply(&attitude.thread_request());
            let setup = BareChannel::open(&name).and_then(|c| Ok((c.subscriber()?, c)));
            let mut hist = NsHistogram::default();
            let mut received = 0;
            let Some((sub, _c)) = meet.arrive(setup)? else { return Ok((hist, received, report)) };
            while !meet.stopped() {
                if let Some(now) = sub.wait(Duration::from_millis(100)) {
                    received += sub.drain(|m| hist.record(now.saturating_sub(m.header.mono_time_ns))) as u64;
                }
            }
            let now = monotonic_ns();
            received += sub.drain(|m| hist.record(now.saturating_sub(m.header.mono_time_ns))) as u64;
            Ok((hist, received, report))
        });
        let publ = sc.spawn(|| -> Result<(u64, rt::RtReport)> {
            let report = rt::apply(&plant.thread_request());
            let setup = BareChannel::open(&name).and_then(|c| Ok((c.publisher()?, c)));
            let mut sent = 0;
            let Some((publ, _c)) = meet.arrive(setup)? else { return Ok((sent, report)) };
            let r = (|| -> Result<()> {
                let clock = Monotonic;
                let start = clock.now_ns() + 10_000_000;
                for seq in 0..n {
                    if meet.stopped() {
                        break;
                    }
                    clock.sleep_until(start + seq * period);
                    let header = Header { seq, sim_time_ns: 0, mono_time_ns: monotonic_ns() };
                    publ.send(&PlantState { header, ..Default::default() })?;
                    sent += 1;
                }
                Ok(())
            })();
            // Let the last message arrive, then stop the subscriber.
            std::thread::sleep(Duration::from_millis(20));
            meet.stop();
            r.map(|_| (sent, report))
        });
        let p = join(publ, "publisher");
        meet.stop();
        let s = join(sub, "subscriber");
        Ok::<_, anyhow::Error>((s?, p?))
    })?;
    let (publisher_granted, subscriber_granted) = (granted(&pub_report.in_effect), granted(&sub_report.in_effect));
    for w in sub_report.warnings.into_iter().chain(pub_report.warnings) {
        push_unique(warnings, format!("channel: {w}"));
    }
    Ok((
        ChannelLatency {
            publisher_core: plant.core(),
            subscriber_core: attitude.core(),
            publisher_priority: plant.priority(),
            subscriber_priority: attitude.priority(),
            publisher_granted,
            subscriber_granted,
            subscriber_in_effect: sub_report.in_effect.describe(),
            period_us: period as f64 / 1000.0,
            latency: hist.percentiles(),
            lost: sent.saturating_sub(received),
        },
        hist,
    ))
}

// ---------------------------------------------------------------------------------------------
// Floors and `rig run --baseline`.

/// The floor of each loop of `s`, pooled over `blocks`: the wake probe's cycles of every block
/// through the loops' estimator; for a data-triggered attitude loop, the bare channel (its wake
/// is a message's arrival, not a clock release).
pub fn floors(s: &Scenario, blocks: &[&Block]) -> Floors {
    let Some(first) = blocks.first() else { return Floors::default() };
    let mut loops = BTreeMap::new();
    for probe in &first.baseline.wake {
        let Some(&(role, period_ns, _)) = first.wake.iter().find(|w| w.0.name() == probe.role) else { continue };
        let floor = if role == Role::Attitude && s.rig.attitude_trigger == Trigger::Data {
            let mut h = NsHistogram::default();
            for b in blocks {
                h.add(&b.channel);
            }
            let c = &first.baseline.channel;
            Floor {
                source: "channel".into(),
                core: c.subscriber_core,
                priority: c.subscriber_priority,
                in_effect: c.subscriber_in_effect.clone(),
                period_us: c.period_us,
                stalls_over_1ms: h.count_above(STALL_NS),
                latency: h.percentiles(),
            }
        } else {
            let records = blocks.iter().flat_map(|b| b.wake.iter().filter(|w| w.0 == role).flat_map(|w| w.2.iter()));
            let t = wake_timing(role, period_ns, records);
            Floor {
                source: "wake probe".into(),
                core: probe.core,
                priority: probe.priority,
                in_effect: probe.in_effect.clone(),
                period_us: probe.period_us,
                latency: t.wake_latency,
                stalls_over_1ms: t.stalls_over_1ms,
            }
        };
        loops.insert(probe.role.clone(), floor);
    }
    Floors { blocks: blocks.len() as u32, seconds_per_part: first.baseline.seconds_per_part, loops }
}

/// One line per block for the launcher's progress output.
fn brief(b: &Baseline) -> String {
    let wake: Vec<String> =
        b.wake.iter().map(|w| format!("{} {:.0}/{:.0}", w.role, w.latency.p50_us, w.latency.p99_us)).collect();
    format!(
        "wake p50/p99 {} us; channel {:.0}/{:.0} us",
        wake.join(", "),
        b.channel.latency.p50_us,
        b.channel.latency.p99_us
    )
}

/// `rig run --baseline`, before the flight (before any process of the run starts): one block.
pub fn before_flight(s: &Scenario, seconds: f64, verbose: bool) -> Result<Block> {
    if verbose {
        eprintln!(
            "rig: baseline: measuring the machine's floor before the flight ({seconds} s per part, about {:.0} s)",
            estimated_seconds(s, seconds)
        );
    }
    let b = measure(s, seconds).context("the baseline block before the flight")?;
    if verbose {
        eprintln!("rig: baseline before the flight: {}", brief(&b.baseline));
        for w in &b.baseline.warnings {
            eprintln!("rig: baseline: warning: {w}");
        }
    }
    Ok(b)
}

/// `rig run --baseline`, after the flight (every process of the run stopped): the second block;
/// both blocks and their pooled floor go into the run's log (a `rig.baseline` metadata record,
/// the finished log rewritten) and the floor and each loop's ratio to it into `summary.json`.
/// A failure is a warning: the run and its log are safe already.
pub fn after_flight(s: &Scenario, before: &Block, out_dir: &Path, verbose: bool) {
    if let Err(e) = record_after_flight(s, before, out_dir, verbose) {
        eprintln!("rig: warning: baseline: {e:#}");
    }
}

fn record_after_flight(s: &Scenario, before: &Block, out_dir: &Path, verbose: bool) -> Result<()> {
    let seconds = before.baseline.seconds_per_part;
    if verbose {
        eprintln!(
            "rig: baseline: measuring the machine's floor after the flight (about {:.0} s)",
            estimated_seconds(s, seconds)
        );
    }
    let after = measure(s, seconds).context("the baseline block after the flight")?;
    if verbose {
        eprintln!("rig: baseline after the flight: {}", brief(&after.baseline));
    }
    let floors = floors(s, &[before, &after]);
    let floor_json = serde_json::to_string(&floors)?;
    let summary = update_summary(&out_dir.join("summary.json"), &floors);
    let log = out_dir.join("run.mcap");
    let logged = if log.is_file() {
        let mut meta = BTreeMap::new();
        meta.insert("schema".to_string(), BASELINE_SCHEMA.to_string());
        meta.insert("before".to_string(), serde_json::to_string(&before.baseline)?);
        meta.insert("after".to_string(), serde_json::to_string(&after.baseline)?);
        meta.insert("floor".to_string(), floor_json);
        rig_analysis::report::add_metadata(&log, BASELINE_METADATA, meta)
    } else if s.rig.log {
        Err(anyhow!("there is no {} to record the baseline in", log.display()))
    } else {
        Ok(())
    };
    summary.and(logged)
}

fn update_summary(path: &Path, floors: &Floors) -> Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut summary = rig_metrics::Summary::from_json(&text)
        .ok_or_else(|| anyhow!("{} is not a summary: the baseline is not in it", path.display()))?;
    summary.baseline = summary.timing.as_ref().map(|t| rig_metrics::baseline::compare(floors, t));
    Ok(rig_contract::files::replace_file(path, (serde_json::to_string_pretty(&summary)? + "\n").as_bytes())?)
}

// ---------------------------------------------------------------------------------------------
// The table.

fn cells(p: &Percentiles) -> String {
    format!("{:>7} {:>8.1} {:>8.1} {:>8.1} {:>8.1}", p.count, p.p50_us, p.p99_us, p.p999_us, p.max_us)
}

fn few(p: &Percentiles) -> &'static str {
    if p.count < rig_metrics::timing::MIN_SAMPLES_P99 {
        "  (few samples: p99, p99.9 not meaningful)"
    } else if p.count < rig_metrics::timing::MIN_SAMPLES_P999 {
        "  (p99.9 on few samples)"
    } else {
        ""
    }
}

fn prio(p: Option<u8>) -> String {
    p.map_or_else(|| "OTHER".into(), |p| format!("FIFO {p}"))
}

/// The block as a table (latencies in us).
pub fn render(b: &Baseline) -> String {
    let mut o = String::new();
    let qos = match (b.cpu_dma_latency.requested_us, b.cpu_dma_latency.held) {
        (Some(us), true) => format!("/dev/cpu_dma_latency held at {us} us"),
        (Some(us), false) => format!("/dev/cpu_dma_latency at {us} us REFUSED"),
        (None, _) => "/dev/cpu_dma_latency left alone".into(),
    };
    let _ = writeln!(
        o,
        "baseline of `{}` ({} placement, {} cores): {} s per part; {qos}; host steal {:.1} %, machine busy {:.1} %",
        b.scenario,
        b.mode,
        b.cores,
        b.seconds_per_part,
        100.0 * b.steal_share,
        100.0 * b.busy_share
    );
    let head = format!("{:>7} {:>8} {:>8} {:>8} {:>8}", "n", "p50", "p99", "p99.9", "max");
    let _ = writeln!(
        o,
        "wake latency, us (absolute releases as the loops wake; missed periods skipped, stalls counted once)"
    );
    let _ = writeln!(o, "  {:<13} {:>4} {:<9} {:>9}  {head} {:>5}  wake", "probe", "core", "granted", "period", ">1ms");
    for w in &b.wake {
        let _ = writeln!(
            o,
            "  {:<13} {:>4} {:<9} {:>6} us  {} {:>5}  {}{}",
            w.role,
            w.core,
            w.granted,
            w.period_us,
            cells(&w.latency),
            w.stalls_over_1ms,
            w.wake,
            few(&w.latency)
        );
    }
    if b.cyclictest.installed {
        let _ = writeln!(o, "cyclictest, us (same core, priority, period and PM QoS; 1 us buckets)");
        if let Some(note) = &b.cyclictest.note {
            let _ = writeln!(o, "  ({note})");
        }
        let _ = writeln!(o, "  {:<13} {:>4} {:<9} {:>9}  {head} {:>5}", "run", "core", "priority", "period", ">1ms");
        for r in &b.cyclictest.runs {
            match (&r.latency, &r.error) {
                (Some(p), _) => {
                    let _ = writeln!(
                        o,
                        "  {:<13} {:>4} {:<9} {:>6} us  {} {:>5}{}",
                        r.role,
                        r.core,
                        prio(r.priority),
                        r.period_us,
                        cells(p),
                        r.stalls_over_1ms,
                        few(p)
                    );
                }
                (None, e) => {
                    let _ = writeln!(o, "  {:<13} {:>4}  {}", r.role, r.core, e.as_deref().unwrap_or("no result"));
                }
            }
        }
    } else {
        let _ = writeln!(o, "cyclictest: {}", b.cyclictest.note.as_deref().unwrap_or("not run"));
    }
    let period = b.round_trip.same_core.as_ref().map_or(0.0, |r| r.period_us);
    let _ = writeln!(o, "wake-up round trip through an iceoryx2 event pair, us (paced at {period} us)");
    let _ = writeln!(o, "  {:<36}  {head} {:>5}", "pair (pinger <-> ponger)", "lost");
    for (label, r) in [("same core", &b.round_trip.same_core), ("cross core", &b.round_trip.cross_core)] {
        match r {
            Some(r) => {
                let who = format!("{label} ({} {} <-> {} {})", r.cores[0], r.granted[0], r.cores[1], r.granted[1]);
                let _ = writeln!(o, "  {who:<36}  {} {:>5}{}", cells(&r.latency), r.lost, few(&r.latency));
            }
            None => {
                let _ = writeln!(o, "  {label:<36}  - (one core)");
            }
        }
    }
    let c = &b.channel;
    let _ = writeln!(
        o,
        "bare iceoryx2 channel (publish + paired event), us: core {} {} -> core {} {} every {} us",
        c.publisher_core, c.publisher_granted, c.subscriber_core, c.subscriber_granted, c.period_us
    );
    let _ = writeln!(o, "  {:<36}  {head} {:>5}", "", "lost");
    let _ = writeln!(o, "  {:<36}  {} {:>5}{}", "send to wake", cells(&c.latency), c.lost, few(&c.latency));
    for w in &b.warnings {
        let _ = writeln!(o, "warning: {w}");
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(extra: &str) -> Scenario {
        let src = format!("{}\n{extra}", include_str!("../../scenarios/default.toml"));
        Scenario::from_toml(&src, "x").unwrap()
    }

    #[test]
    fn probes_that_share_a_core_run_in_separate_rounds() {
        let t = targets(&scenario(""), 2);
        let r: Vec<Vec<&str>> = rounds(&t).iter().map(|r| r.iter().map(|t| t.role.name()).collect()).collect();
        assert_eq!(r, vec![vec!["plant", "attitude-ctl"], vec!["position-ctl"]]);
        // On one core, every probe in its own round.
        assert_eq!(rounds(&targets(&scenario(""), 1)).len(), 3);
    }

    #[test]
    fn cyclictest_gets_the_rigs_pm_qos_setting() {
        let a = cyclictest_args(1, Some(80), 1000, 2.0, None);
        assert!(a.contains(&"--laptop".to_string()) && a.windows(2).any(|w| w == ["-l", "2000"]), "{a:?}");
        let a = cyclictest_args(0, None, 10_000, 1.0, Some(0));
        assert!(a.contains(&"--latency=0".to_string()) && a.contains(&"--policy=other".to_string()), "{a:?}");
    }

    #[test]
    fn cyclictest_histogram_parses_with_overflows_and_stalls() {
        let text = "# /dev/cpu_dma_latency set to 0us\n000000 000000\n000010 000090\n000011 000005\n\
                    001200 000002\n# Total: 000000099\n# Min Latencies: 00010\n# Avg Latencies: 00040\n\
                    # Max Latencies: 25000\n# Histogram Overflows: 00002\n# Thread 0: 00003 00007\n";
        let h = parse_cyclictest(text, 20_000).unwrap();
        let p = h.samples.percentiles();
        assert_eq!((p.count, h.overflows, h.over_1ms, h.max_us), (99, 2, 4, 25_000));
        assert!((p.p50_us - 10.0).abs() < 0.01, "{p:?}");
        assert!(parse_cyclictest("cyclictest: unable to change scheduling policy\n", 20_000).is_none());
    }

    #[test]
    fn a_short_block_measures_every_part_and_blocks_pool() {
        let s = scenario("");
        let a = measure(&s, 0.1).unwrap();
        let b = measure(&s, 0.1).unwrap();
        let roles: Vec<&str> = a.baseline.wake.iter().map(|w| w.role.as_str()).collect();
        assert_eq!(roles, ["plant", "attitude-ctl", "position-ctl"]);
        for w in &a.baseline.wake {
            assert!(w.latency.count > 0 && w.latency.p50_us <= w.latency.p99_us, "{w:?}");
        }
        assert!(a.baseline.channel.latency.count > 0);
        assert!(a.baseline.round_trip.same_core.as_ref().unwrap().latency.count > 0);
        let f = floors(&s, &[&a, &b]);
        let n = |x: &Block| x.baseline.wake[1].latency.count;
        assert_eq!(f.loops["attitude-ctl"].latency.count, n(&a) + n(&b));
        assert_eq!((f.blocks, f.loops["attitude-ctl"].source.as_str()), (2, "wake probe"));
        // A data-triggered attitude loop's floor is the channel.
        let data = scenario("[rig]\nattitude_trigger = \"data\"\n");
        let f = floors(&data, &[&a, &b]);
        assert_eq!(f.loops["attitude-ctl"].source, "channel");
        assert_eq!(f.loops["attitude-ctl"].latency.count, a.channel.len() + b.channel.len());
        let text = render(&a.baseline);
        assert!(text.contains("wake latency") && text.contains("round trip") && text.contains("channel"), "{text}");
    }

    #[test]
    fn seconds_must_be_positive() {
        assert!(measure(&scenario(""), 0.0).unwrap_err().to_string().contains("seconds"));
    }
}
