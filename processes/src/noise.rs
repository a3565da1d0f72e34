//! CPU noise (`[[noise.cpu]]`): real interference beside the loops of a realtime run.
//!
//! `rig noise [SCENARIO] [--seconds N]` starts one burner thread per entry, pinned to its `core`,
//! at its `policy` (SCHED_OTHER, or SCHED_FIFO at `priority`, through [`rig_runtime::rt`] like the
//! loops). A burner burns for a burst, then sleeps for a gap (so it yields the core), and so on:
//! `timing = "periodic"` uses fixed lengths `burst_ms` and [`CpuNoise::gap_ms`], `"random"`
//! exponential lengths with those means. The lengths are the [`BurstPlan`], a pure function of the
//! entry, the scenario's `seed` and the entry's index ([`plan`]), so a run's noise is reproducible
//! from its seed. Bursts are timed against CLOCK_MONOTONIC with absolute sleeps: burst `k` of a
//! burner starts at `t0` plus the lengths of the bursts and gaps before it, whatever the machine
//! did to the burner meanwhile. With `memory_kib > 0` a burner writes one byte per 64-byte line
//! through a buffer of that size while it burns, to evict the loops' cache lines and load the
//! memory bus.
//!
//! `rig run` (realtime mode) starts this process after the rig's processes are ready and hands it
//! the run's time origin, so the bursts start with the loops' release grids; it stops it (SIGTERM)
//! when the run ends and treats its death like any other child's. Before anything starts it
//! checks that every burner's core exists and prints [`rt_warnings`]: a SCHED_FIFO burner that
//! preempts a loop, or that makes the kernel's RT throttling stall the loops with it.

use std::io::{BufRead, Write as _};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use rig_contract::msg::Role;
use rig_contract::rng;
use rig_contract::scenario::noise::{BurstTiming, CpuNoise, NoisePolicy};
use rig_contract::scenario::{RunMode, Scenario};
use rig_runtime::clock::{Clock, Monotonic, monotonic_ns};
use rig_runtime::placement;
use rig_runtime::rt::{self, RtRequest};
use rig_runtime::signal;
use rig_runtime::supervise::{describe, tie_to_parent};

/// The name of the noise process in messages (and its subcommand).
pub const NAME: &str = "noise";

/// Key purposes within a burner's pair of streams (`CPU_NOISE + 2 * index + purpose`).
const PURPOSE_BURST: u64 = 0;
const PURPOSE_GAP: u64 = 1;

/// One burst and the gap after it, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Burst {
    pub on_ns: u64,
    pub off_ns: u64,
}

/// The bursts of one burner: burst `k` depends on the entry, the seed, the entry's index and `k`
/// only (keyed draws of [`rig_contract::rng`]), never on what was drawn before.
#[derive(Debug, Clone, PartialEq)]
pub struct BurstPlan {
    on_mean_ns: f64,
    off_mean_ns: f64,
    timing: BurstTiming,
    seed: u64,
    index: u64,
}

/// The plan of entry `index` of `[[noise.cpu]]` in a scenario with seed `seed`.
pub fn plan(c: &CpuNoise, seed: u64, index: usize) -> BurstPlan {
    BurstPlan {
        on_mean_ns: c.burst_ms * 1e6,
        off_mean_ns: c.gap_ms() * 1e6,
        timing: c.timing,
        seed,
        index: index as u64,
    }
}

impl BurstPlan {
    /// Burst `k` (from 0) and the gap after it. Random lengths are exponential,
    /// `-mean ln(1 - u)` with `u` in `[0, 1)`: finite, at most about 37 times the mean.
    pub fn burst(&self, k: u64) -> Burst {
        match self.timing {
            BurstTiming::Periodic => {
                Burst { on_ns: self.on_mean_ns.round() as u64, off_ns: self.off_mean_ns.round() as u64 }
            }
            BurstTiming::Random => {
                let stream = rng::stream::CPU_NOISE + 2 * self.index;
                let draw = |purpose: u64, mean: f64| {
                    let u = rng::uniform(self.seed, stream + purpose, k);
                    (-mean * (1.0 - u).ln()).round() as u64
                };
                Burst { on_ns: draw(PURPOSE_BURST, self.on_mean_ns), off_ns: draw(PURPOSE_GAP, self.off_mean_ns) }
            }
        }
    }

    /// Bursts `0, 1, 2, ...`.
    pub fn bursts(&self) -> impl Iterator<Item = Burst> + '_ {
        (0..).map(|k| self.burst(k))
    }
}

/// One line describing a burner, as the run's log shows it:
/// `cpu noise: core 1 fifo 90 duty 0.2 burst 2 ms periodic (noise.cpu.0)`.
pub fn describe_burner(c: &CpuNoise, index: usize) -> String {
    let policy = match c.policy {
        NoisePolicy::Other => "other".to_string(),
        NoisePolicy::Fifo => format!("fifo {}", c.priority),
    };
    let timing = match c.timing {
        BurstTiming::Periodic => "periodic",
        BurstTiming::Random => "random",
    };
    let memory = if c.memory_kib > 0 { format!(", striding {} KiB", c.memory_kib) } else { String::new() };
    format!(
        "cpu noise: core {} {policy} duty {} burst {} ms {timing}{memory} (noise.cpu.{index}, gap {} ms)",
        c.core,
        c.duty,
        c.burst_ms,
        round3(c.gap_ms())
    )
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

/// The note `rig sim` and lockstep runs print when the scenario has burners (`None` if it has none).
pub fn ignored_note(s: &Scenario, what: &str) -> Option<String> {
    (!s.noise.cpu.is_empty()).then(|| {
        format!(
            "[[noise.cpu]] ({} burner{}) is ignored by {what}: CPU noise is real interference, for realtime `rig run` only",
            s.noise.cpu.len(),
            if s.noise.cpu.len() == 1 { "" } else { "s" }
        )
    })
}

/// CPUs online on this machine (what a core number is checked against; a child of a pinned
/// parent may still move to any of them).
pub fn online_cores() -> usize {
    // SAFETY: plain query.
    (unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }).max(1) as usize
}

/// Every burner's core must exist: an error naming `noise.cpu.N.core` otherwise.
pub fn check_cores(burners: &[CpuNoise], online: usize) -> Result<(), String> {
    let bad: Vec<String> = burners
        .iter()
        .enumerate()
        .filter(|(_, c)| c.core >= online)
        .map(|(i, c)| {
            format!(
                "noise.cpu.{i}.core: core {} does not exist on this machine ({online} online: 0..={}, see `nproc`)",
                c.core,
                online - 1
            )
        })
        .collect();
    if bad.is_empty() { Ok(()) } else { Err(bad.join("; ")) }
}

// ---------------------------------------------------------------------------------------------
// The RT check.

/// A rig process as [`rt_warnings`] sees it: where it runs, at what priority, and an estimate of
/// the share of its core it keeps busy.
#[derive(Debug, Clone, PartialEq)]
pub struct Tenant {
    /// For messages: `the attitude loop`.
    pub name: String,
    pub core: usize,
    /// `None`: SCHED_OTHER.
    pub fifo_priority: Option<u8>,
    /// Estimated busy share of its core, 0..1 (counts toward the RT budget when SCHED_FIFO).
    pub share: f64,
}

/// The estimate of a loop's CPU time per cycle that [`rig_tenants`] uses for its share of the RT
/// budget, us: a round figure above what the attitude loop and the plant take on the rig's 2-core
/// test VM (compute p99 about 16 us; about 30 us of CPU time per cycle with the wake-up's kernel
/// time), so it errs toward warning.
pub const LOOP_CYCLE_ESTIMATE_US: f64 = 40.0;

/// The rig's processes of a realtime run of `s` on a machine with `cores` cores, placed as they
/// will place themselves ([`placement::resolve`]).
pub fn rig_tenants(s: &Scenario, cores: usize) -> Vec<Tenant> {
    let t = s.timing();
    let mut loops = vec![
        (Role::Plant, "the plant", Some(t.plant_period_ns)),
        (Role::Attitude, "the attitude loop", Some(t.attitude_period_ns)),
    ];
    if let Some(p) = t.position_period_ns {
        loops.push((Role::Position, "the position loop", Some(p)));
    }
    loops.push((Role::Recorder, "the recorder", None));
    let mut realtime = s.clone();
    realtime.rig.mode = RunMode::Realtime;
    loops
        .into_iter()
        .map(|(role, name, period_ns)| {
            let p = placement::resolve(&realtime, role, cores);
            let share = period_ns.map_or(0.0, |ns| (LOOP_CYCLE_ESTIMATE_US * 1e3 / ns.max(1) as f64).min(1.0));
            Tenant { name: name.into(), core: p.rt.core.unwrap_or(0), fifo_priority: p.rt.fifo_priority, share }
        })
        .collect()
}

/// `/proc/sys/kernel/sched_rt_runtime_us` and `sched_rt_period_us`, if readable.
pub fn read_rt_budget() -> Option<(i64, i64)> {
    let read = |p: &str| std::fs::read_to_string(p).ok()?.trim().parse::<i64>().ok();
    Some((read("/proc/sys/kernel/sched_rt_runtime_us")?, read("/proc/sys/kernel/sched_rt_period_us")?))
}

/// The largest share of any window of `window_ns` a burner can burn: exact for periodic bursts
/// (the window starting with a burst), the mean duty for random ones.
pub fn worst_window_share(c: &CpuNoise, window_ns: f64) -> f64 {
    match c.timing {
        BurstTiming::Random => c.duty,
        BurstTiming::Periodic => {
            let on = c.burst_ms * 1e6;
            let cycle = on + c.gap_ms() * 1e6;
            if cycle <= 0.0 || window_ns <= 0.0 {
                return c.duty;
            }
            let whole = (window_ns / cycle).floor();
            let rest = window_ns - whole * cycle;
            ((whole * on + rest.min(on)) / window_ns).min(1.0)
        }
    }
}

/// What the burners will do to the rig, in words: one warning per problem, none if all is quiet.
///
/// - **RT throttling**: with `sched_rt_runtime_us` `runtime_us` of every `sched_rt_period_us`
///   `period_us`, SCHED_FIFO tasks of a core get at most that share of it; once the FIFO burners
///   of a core (their worst window) and the FIFO `tenants` there (their estimated share) reach it,
///   the kernel stalls the whole RT queue of that core, loops included, for the rest of each
///   period (50 ms per second at the default 95 %). Also when a single burst is longer than the
///   budget (for random bursts: when one in a thousand is). `runtime_us < 0` disables throttling:
///   then a FIFO burner at full duty holds its core and starves everything below it.
/// - **Priority**: a FIFO burner above a tenant's priority on its core preempts it for up to a
///   burst; at equal priority SCHED_FIFO does not preempt, so a tenant released during a burst
///   waits for it to end; SCHED_OTHER tenants (the recorder) wait out every burst.
pub fn rt_warnings(burners: &[CpuNoise], tenants: &[Tenant], runtime_us: i64, period_us: i64) -> Vec<String> {
    let mut out = vec![];
    let fifo: Vec<(usize, &CpuNoise)> =
        burners.iter().enumerate().filter(|(_, c)| c.policy == NoisePolicy::Fifo).collect();
    let period_ns = period_us.max(1) as f64 * 1e3;
    let mut cores: Vec<usize> = fifo.iter().map(|(_, c)| c.core).collect();
    cores.sort_unstable();
    cores.dedup();
    for core in cores {
        let here: Vec<&(usize, &CpuNoise)> = fifo.iter().filter(|(_, c)| c.core == core).collect();
        let names = here.iter().map(|(i, _)| format!("noise.cpu.{i}")).collect::<Vec<_>>().join(" + ");
        let burn: f64 = here.iter().map(|(_, c)| worst_window_share(c, period_ns)).sum();
        let loops: Vec<&Tenant> = tenants.iter().filter(|t| t.core == core && t.fifo_priority.is_some()).collect();
        let loop_share: f64 = loops.iter().map(|t| t.share).sum();
        let loop_names = loops.iter().map(|t| t.name.as_str()).collect::<Vec<_>>().join(", ");
        if runtime_us < 0 {
            if burn >= 1.0 {
                out.push(format!(
                    "{names} (SCHED_FIFO on core {core}) burn{} the whole core and RT throttling is disabled \
                     (sched_rt_runtime_us -1): everything below {} on core {core} starves for as long as it runs",
                    if here.len() == 1 { "s" } else { "" },
                    if here.len() == 1 { "its priority" } else { "their priorities" }
                ));
            }
            continue;
        }
        let budget = runtime_us as f64 / period_us.max(1) as f64;
        let stall_ms = (period_us - runtime_us).max(0) as f64 / 1e3;
        let throttle = format!(
            "the kernel's RT throttling (sched_rt_runtime_us {runtime_us} of sched_rt_period_us {period_us}: {:.0} %) \
             stops every SCHED_FIFO task on core {core}{} for up to {} ms of each {} ms",
            budget * 100.0,
            if loop_names.is_empty() { String::new() } else { format!(", {loop_names} included,") },
            round3(stall_ms),
            round3(period_us as f64 / 1e3)
        );
        if burn + loop_share >= budget {
            out.push(format!(
                "{names} (SCHED_FIFO on core {core}) burn{} up to {:.0} % of any {} ms{}, which reaches the RT budget: {throttle}",
                if here.len() == 1 { "s" } else { "" },
                burn * 100.0,
                round3(period_us as f64 / 1e3),
                if loop_share > 0.0 {
                    format!(" and the loops there an estimated {:.1} % more", loop_share * 100.0)
                } else {
                    String::new()
                }
            ));
            continue;
        }
        // A periodic burst longer than the budget already fills the worst window past it; random
        // bursts can be much longer than their mean.
        for (i, c) in here.iter().filter(|(_, c)| c.timing == BurstTiming::Random) {
            let runtime_ms = runtime_us as f64 / 1e3;
            let p = (-runtime_ms / c.burst_ms).exp();
            if p >= 1e-3 {
                out.push(format!(
                    "noise.cpu.{i} (SCHED_FIFO on core {core}): {:.1} % of its random bursts (mean {} ms) are longer than the RT budget of {} ms: {throttle}",
                    p * 100.0,
                    c.burst_ms,
                    round3(runtime_ms)
                ));
            }
        }
    }
    for (i, c) in &fifo {
        let length = match c.timing {
            BurstTiming::Periodic => format!("up to {} ms per burst", c.burst_ms),
            BurstTiming::Random => {
                format!("{} ms per burst on average (random lengths: some bursts are several times longer)", c.burst_ms)
            }
        };
        let who = format!("noise.cpu.{i} (SCHED_FIFO {} on core {})", c.priority, c.core);
        for t in tenants.iter().filter(|t| t.core == c.core) {
            match t.fifo_priority {
                Some(p) if p < c.priority => {
                    out.push(format!("{who} preempts {} (SCHED_FIFO {p}) for {length}", t.name))
                }
                Some(p) if p == c.priority => out.push(format!(
                    "{who} has the priority of {} (SCHED_FIFO {p}): SCHED_FIFO does not preempt at equal priority, \
                     so when it is released during a burst it waits for the burst to end ({length})",
                    t.name
                )),
                Some(_) => {}
                None => out.push(format!("{who} stops {} (SCHED_OTHER) for {length}", t.name)),
            }
        }
    }
    out
}

/// [`rt_warnings`] on this machine for a realtime run of `s` (none if the /proc values cannot be
/// read and no burner is above a loop).
pub fn warnings_for(s: &Scenario) -> Vec<String> {
    let tenants = rig_tenants(s, placement::cores());
    // Unreadable /proc values: assume the kernel's defaults.
    let (runtime, period) = read_rt_budget().unwrap_or((950_000, 1_000_000));
    rt_warnings(&s.noise.cpu, &tenants, runtime, period)
}

// ---------------------------------------------------------------------------------------------
// The noise process.

/// `rig noise`'s arguments.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct NoiseArgs {
    /// Scenario file (TOML) with `[[noise.cpu]]` entries. Default: the built-in default scenario
    /// (which has none).
    pub scenario: Option<PathBuf>,
    /// Burn for this many seconds, then stop (default: until Ctrl-C or SIGTERM).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Started by `rig run`: report on stdout, say `ready`, and wait for `start <t0 ns>` on stdin.
    #[arg(long, hide = true)]
    pub launched: bool,
}

/// What one burner did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BurnerReport {
    pub bursts: u64,
    /// CPU time of the burner thread, s.
    pub cpu_s: f64,
    /// From its first burst to its stop, s.
    pub elapsed_s: f64,
}

struct Setup {
    index: usize,
    in_effect: String,
    warnings: Vec<String>,
}

/// Runs the burners of `s` (the `rig noise` process).
pub fn main(s: &Scenario, args: &NoiseArgs) -> Result<Vec<BurnerReport>> {
    signal::install();
    if s.noise.cpu.is_empty() {
        bail!("scenario `{}` has no [[noise.cpu]] entries: nothing to burn", s.name);
    }
    if let Some(secs) = args.seconds
        && !(secs.is_finite() && secs > 0.0)
    {
        bail!("--seconds must be a positive number of seconds (got {secs})");
    }
    check_cores(&s.noise.cpu, online_cores()).map_err(|e| anyhow::anyhow!("scenario `{}`: {e}", s.name))?;
    let say = |line: &str| {
        println!("{line}");
        let _ = std::io::stdout().flush();
    };
    let warn = |line: &str| {
        if args.launched {
            say(&format!("warning: {line}"));
        } else {
            eprintln!("rig noise: warning: {line}");
        }
    };
    if !args.launched {
        // The launcher prints these itself before the run.
        for w in warnings_for(s) {
            warn(&w);
        }
    }
    let (setup_tx, setup_rx) = mpsc::channel::<Setup>();
    let mut starts = vec![];
    let mut threads = vec![];
    for (index, c) in s.noise.cpu.iter().enumerate() {
        let c = c.clone();
        let plan = plan(&c, s.seed, index);
        let (start_tx, start_rx) = mpsc::channel::<u64>();
        starts.push(start_tx);
        let setup_tx = setup_tx.clone();
        let t = std::thread::Builder::new()
            .name(format!("noise.cpu.{index}"))
            .spawn(move || burner(index, &c, &plan, setup_tx, &start_rx))
            .with_context(|| format!("cannot start the burner thread of noise.cpu.{index}"))?;
        threads.push(t);
    }
    drop(setup_tx);
    let mut setups: Vec<Setup> = setup_rx.iter().collect();
    setups.sort_by_key(|x| x.index);
    if setups.len() != s.noise.cpu.len() {
        bail!("a burner thread ended during its setup");
    }
    for (c, st) in s.noise.cpu.iter().zip(&setups) {
        say(&describe_burner(c, st.index));
        say(&format!("noise.cpu.{} in effect: {}", st.index, st.in_effect));
        for w in &st.warnings {
            warn(&format!("noise.cpu.{}: {w}", st.index));
        }
    }
    let t0 = if args.launched {
        say("ready");
        let mut line = String::new();
        std::io::stdin().lock().read_line(&mut line).context("cannot read the start from the launcher")?;
        match line.trim().strip_prefix("start ").and_then(|t| t.parse::<u64>().ok()) {
            Some(t0) => t0,
            None if line.is_empty() => bail!("the launcher went away before the run started"),
            None => bail!("expected `start <t0 ns>` from the launcher, got `{}`", line.trim()),
        }
    } else {
        match args.seconds {
            Some(secs) => say(&format!("burning for {secs} s (Ctrl-C stops)")),
            None => say("burning until Ctrl-C"),
        }
        monotonic_ns() + 10_000_000
    };
    for tx in &starts {
        let _ = tx.send(t0);
    }
    drop(starts);
    let end = args.seconds.map(|secs| t0 + (secs * 1e9) as u64);
    while !signal::stop_requested() {
        let now = monotonic_ns();
        if end.is_some_and(|e| now >= e) {
            signal::request_stop();
            break;
        }
        let next = end.map_or(now + 20_000_000, |e| e.min(now + 20_000_000));
        Monotonic.sleep_until(next);
    }
    let mut reports = vec![];
    for (index, t) in threads.into_iter().enumerate() {
        let r = t.join().map_err(|_| anyhow::anyhow!("the burner thread of noise.cpu.{index} panicked"))?;
        say(&format!(
            "noise.cpu.{index}: {} bursts, {:.3} s of CPU in {:.3} s ({:.2} of a core)",
            r.bursts,
            r.cpu_s,
            r.elapsed_s,
            r.cpu_s / r.elapsed_s.max(1e-9)
        ));
        reports.push(r);
    }
    Ok(reports)
}

/// One burner thread: place itself, touch its buffer, report, wait for the start, burn.
fn burner(
    index: usize,
    c: &CpuNoise,
    plan: &BurstPlan,
    setup: mpsc::Sender<Setup>,
    start: &mpsc::Receiver<u64>,
) -> BurnerReport {
    let req = RtRequest {
        core: Some(c.core),
        fifo_priority: (c.policy == NoisePolicy::Fifo).then_some(c.priority),
        lock_memory: false,
        prefault_stack_kib: 0,
    };
    let report = rt::apply(&req);
    // Touch every page now, so the bursts write to memory, not to the page-fault handler.
    let mut buf = vec![0u8; (c.memory_kib as usize) * 1024];
    for i in (0..buf.len()).step_by(4096) {
        buf[i] = 1;
    }
    let _ = setup.send(Setup { index, in_effect: report.in_effect.describe(), warnings: report.warnings });
    drop(setup);
    let none = BurnerReport { bursts: 0, cpu_s: 0.0, elapsed_s: 0.0 };
    let Ok(t0) = start.recv() else { return none };
    let cpu0 = thread_cpu_ns();
    let clock = Monotonic;
    let mut t = t0;
    let mut bursts = 0;
    let mut cursor = 0;
    let mut acc = index as u64 + 1;
    // Before t0: a plain wait (no burst).
    sleep_until(&clock, t);
    for b in plan.bursts() {
        if signal::stop_requested() {
            break;
        }
        let on_end = t + b.on_ns;
        if clock.now_ns() < on_end {
            bursts += 1;
            burn_until(&clock, on_end, &mut buf, &mut cursor, &mut acc);
        }
        t = on_end + b.off_ns;
        sleep_until(&clock, t);
    }
    std::hint::black_box(acc);
    BurnerReport {
        bursts,
        cpu_s: (thread_cpu_ns() - cpu0) as f64 * 1e-9,
        elapsed_s: clock.now_ns().saturating_sub(t0) as f64 * 1e-9,
    }
}

/// Burns until `end_ns` (or a stop): ALU work, or one write per 64-byte line of `buf`.
fn burn_until(clock: &Monotonic, end_ns: u64, buf: &mut [u8], cursor: &mut usize, acc: &mut u64) {
    const LINE: usize = 64;
    loop {
        if buf.is_empty() {
            for _ in 0..256 {
                *acc = std::hint::black_box(
                    acc.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407),
                );
            }
        } else {
            for _ in 0..16 {
                // SAFETY: `cursor` stays below `buf.len()`; a volatile access keeps every write.
                unsafe {
                    let p = buf.as_mut_ptr().add(*cursor);
                    p.write_volatile(p.read_volatile().wrapping_add(1));
                }
                *cursor += LINE;
                if *cursor >= buf.len() {
                    *cursor = 0;
                }
            }
        }
        if clock.now_ns() >= end_ns || signal::stop_requested() {
            return;
        }
    }
}

/// Sleeps until `t_ns` in slices of at most 20 ms, so a stop is seen within one slice.
fn sleep_until(clock: &Monotonic, t_ns: u64) {
    loop {
        let now = clock.now_ns();
        if now >= t_ns || signal::stop_requested() {
            return;
        }
        clock.sleep_until(t_ns.min(now + 20_000_000));
    }
}

fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: valid out-pointer; the calling thread's CPU clock always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// `main` of the standalone `rig-noise` binary (what `rig run --process-bin DIR` starts).
pub fn standalone_main() -> std::process::ExitCode {
    use clap::Parser;
    #[derive(clap::Parser)]
    struct Standalone {
        #[command(flatten)]
        args: NoiseArgs,
    }
    let a = Standalone::parse().args;
    let result = match &a.scenario {
        Some(p) => Scenario::load(p).map_err(anyhow::Error::from).and_then(|s| main(&s, &a)),
        None => Err(anyhow::anyhow!("give the scenario file with the [[noise.cpu]] entries")),
    };
    match result {
        Ok(_) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("rig-noise: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The launcher's side.

/// The noise process of a run, as the launcher holds it: started in its own process group with a
/// parent-death signal, reaped, killed if still running when dropped.
pub struct NoiseProcess {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: mpsc::Receiver<String>,
    status: Option<ExitStatus>,
}

/// A line of the noise process, for the run's log: `(level, text)`, level 1 info, 2 warning.
pub fn classify(line: &str) -> (u32, &str) {
    match line.strip_prefix("warning: ") {
        Some(w) => (2, w),
        None => (1, line),
    }
}

impl NoiseProcess {
    /// Starts the noise process of a run: `cmd` is `rig noise SCENARIO` (or `rig-noise SCENARIO`);
    /// `--launched` is added here.
    pub fn spawn(mut cmd: Command) -> std::io::Result<Self> {
        cmd.arg("--launched").stdin(Stdio::piped()).stdout(Stdio::piped());
        tie_to_parent(&mut cmd);
        let mut child = cmd.spawn()?;
        let stdin = child.stdin.take();
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Ok(Self { child, stdin, lines, status: None })
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits until the burners are placed and ready; returns what the process reported on the way
    /// (burner settings and warnings, see [`classify`]).
    pub fn wait_ready(&mut self, timeout: Duration) -> Result<Vec<String>> {
        let until = Instant::now() + timeout;
        let mut said = vec![];
        loop {
            match self.lines.recv_timeout(Duration::from_millis(20)) {
                Ok(l) if l == "ready" => return Ok(said),
                Ok(l) => said.push(l),
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    let st = self.child.wait().ok();
                    self.status = st;
                    bail!("{NAME} exited before the run started: {}", st.map_or("unknown".into(), describe));
                }
            }
            if let Some(st) = self.poll() {
                bail!("{NAME} exited before the run started: {}", describe(st));
            }
            if signal::stop_requested() {
                bail!("interrupted while starting");
            }
            if Instant::now() > until {
                bail!("{NAME} did not get ready within {} s", timeout.as_secs());
            }
        }
    }

    /// Hands the burners the run's time origin: their bursts start then.
    pub fn start(&mut self, t0_mono_ns: u64) -> Result<()> {
        let stdin = self.stdin.as_mut().context("the noise process was already started")?;
        writeln!(stdin, "start {t0_mono_ns}")
            .and_then(|_| stdin.flush())
            .with_context(|| format!("cannot start {NAME}"))?;
        self.stdin = None;
        Ok(())
    }

    /// The exit status, the first time it is seen (reaps it).
    pub fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none()
            && let Ok(Some(s)) = self.child.try_wait()
        {
            self.status = Some(s);
            return Some(s);
        }
        None
    }

    /// Asks it to stop (SIGTERM), waits up to `grace`, then kills it; always reaps it. Returns
    /// its status and the lines it printed since [`Self::wait_ready`] (its burners' reports).
    pub fn stop(&mut self, grace: Duration) -> (Option<ExitStatus>, Vec<String>) {
        if self.status.is_none() {
            // SAFETY: signalling our own child.
            unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) };
            let until = Instant::now() + grace;
            while Instant::now() < until {
                if let Ok(Some(s)) = self.child.try_wait() {
                    self.status = Some(s);
                    break;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            if self.status.is_none() {
                let _ = self.child.kill();
                self.status = self.child.wait().ok();
            }
        }
        // Its stdout closed with it: the reader ends after the last line.
        let mut said = vec![];
        while let Ok(l) = self.lines.recv_timeout(Duration::from_millis(200)) {
            said.push(l);
        }
        (self.status, said)
    }
}

impl Drop for NoiseProcess {
    fn drop(&mut self) {
        if self.status.is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn burner(extra: &str) -> CpuNoise {
        let src = format!("{}\n[[noise.cpu]]\n{extra}\n", include_str!("../../scenarios/default.toml"));
        Scenario::from_toml(&src, "test").unwrap().noise.cpu.remove(0)
    }

    fn duty_of(p: &BurstPlan, n: usize) -> (f64, f64, f64) {
        let (mut on, mut off) = (0u64, 0u64);
        for b in p.bursts().take(n) {
            on += b.on_ns;
            off += b.off_ns;
        }
        (on as f64 / (on + off) as f64, on as f64 / n as f64 / 1e6, off as f64 / n as f64 / 1e6)
    }

    #[test]
    fn periodic_bursts_have_the_configured_lengths_and_duty() {
        let c = burner("core = 1\npolicy = \"fifo\"\npriority = 90\nduty = 0.2\nburst_ms = 2");
        let p = plan(&c, 1, 0);
        assert_eq!(p.burst(0), Burst { on_ns: 2_000_000, off_ns: 8_000_000 });
        assert!(p.bursts().take(100).all(|b| b == p.burst(0)));
        let (duty, _, _) = duty_of(&p, 100);
        assert!((duty - 0.2).abs() < 1e-12, "{duty}");
        // Full duty: no gap at all.
        let full = plan(&burner("core = 0\nduty = 1.0\nburst_ms = 5"), 1, 0);
        assert_eq!(full.burst(7), Burst { on_ns: 5_000_000, off_ns: 0 });
    }

    #[test]
    fn random_bursts_are_reproducible_from_the_seed_and_keyed_by_index() {
        let c = burner("core = 1\nduty = 0.3\nburst_ms = 5\ntiming = \"random\"");
        let a: Vec<Burst> = plan(&c, 42, 0).bursts().take(500).collect();
        let b: Vec<Burst> = plan(&c, 42, 0).bursts().take(500).collect();
        assert_eq!(a, b);
        // Keyed, not ordered: burst 300 drawn alone is the 300th of the sequence.
        assert_eq!(plan(&c, 42, 0).burst(300), a[300]);
        assert_ne!(plan(&c, 43, 0).bursts().take(500).collect::<Vec<_>>(), a, "another seed");
        assert_ne!(plan(&c, 42, 1).bursts().take(500).collect::<Vec<_>>(), a, "another entry");
        // Lengths vary (not the periodic plan in disguise), and the burst and gap draws differ.
        assert!(a.iter().any(|x| x.on_ns != a[0].on_ns));
        assert!(a.iter().filter(|x| x.on_ns == x.off_ns).count() < 5);
    }

    #[test]
    fn random_bursts_have_the_configured_means_and_duty() {
        let c = burner("core = 1\nduty = 0.3\nburst_ms = 5\ntiming = \"random\"");
        let n = 40_000;
        let (duty, on_ms, off_ms) = duty_of(&plan(&c, 7, 2), n);
        // Exponential lengths: the sample mean of n draws is within a few 1/sqrt(n) of the mean.
        assert!((on_ms - 5.0).abs() < 0.15, "mean burst {on_ms} ms");
        assert!((off_ms - c.gap_ms()).abs() < 0.35, "mean gap {off_ms} ms (want {})", c.gap_ms());
        assert!((duty - 0.3).abs() < 0.01, "duty {duty}");
        // Exponential, not uniform: about e^-1 of the bursts are longer than the mean.
        let longer = plan(&c, 7, 2).bursts().take(n).filter(|b| b.on_ns > 5_000_000).count() as f64 / n as f64;
        assert!((longer - (-1f64).exp()).abs() < 0.01, "{longer}");
    }

    #[test]
    fn the_log_line_says_what_the_burner_does() {
        let c = burner("core = 1\npolicy = \"fifo\"\npriority = 90\nduty = 0.2\nburst_ms = 2");
        assert!(describe_burner(&c, 0).starts_with("cpu noise: core 1 fifo 90 duty 0.2 burst 2 ms periodic"));
        let c = burner("core = 0\nduty = 0.5\nburst_ms = 10\ntiming = \"random\"\nmemory_kib = 8192");
        assert_eq!(
            describe_burner(&c, 3),
            "cpu noise: core 0 other duty 0.5 burst 10 ms random, striding 8192 KiB (noise.cpu.3, gap 10 ms)"
        );
    }

    #[test]
    fn a_missing_core_names_its_field() {
        let ok = burner("core = 1\nduty = 0.5\nburst_ms = 1");
        let bad = burner("core = 7\nduty = 0.5\nburst_ms = 1");
        assert!(check_cores(std::slice::from_ref(&ok), 2).is_ok());
        let e = check_cores(&[ok, bad], 2).unwrap_err();
        assert!(e.starts_with("noise.cpu.1.core: core 7 does not exist"), "{e}");
    }

    fn tenants() -> Vec<Tenant> {
        let src = include_str!("../../scenarios/default.toml");
        rig_tenants(&Scenario::from_toml(src, "default").unwrap(), 2)
    }

    #[test]
    fn the_default_placement_is_what_the_check_sees() {
        let t = tenants();
        let att = t.iter().find(|t| t.name.contains("attitude")).unwrap();
        assert_eq!((att.core, att.fifo_priority), (1, Some(80)));
        assert!((att.share - 0.04).abs() < 1e-12, "40 us of each 1 ms: {}", att.share);
        let rec = t.iter().find(|t| t.name.contains("recorder")).unwrap();
        assert_eq!((rec.core, rec.fifo_priority, rec.share), (0, None, 0.0));
    }

    #[test]
    fn a_fifo_burner_above_the_attitude_loop_is_said_to_preempt_it() {
        let c = burner("core = 1\npolicy = \"fifo\"\npriority = 90\nduty = 0.2\nburst_ms = 2");
        let w = rt_warnings(&[c], &tenants(), 950_000, 1_000_000);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("preempts the attitude loop (SCHED_FIFO 80) for up to 2 ms per burst"), "{w:?}");
        // Below the loop's priority: nothing to say; equal: it waits for the burst.
        let below = burner("core = 1\npolicy = \"fifo\"\npriority = 50\nduty = 0.2\nburst_ms = 2");
        assert!(rt_warnings(&[below], &tenants(), 950_000, 1_000_000).is_empty());
        let equal = burner("core = 1\npolicy = \"fifo\"\npriority = 80\nduty = 0.2\nburst_ms = 2");
        let w = rt_warnings(&[equal], &tenants(), 950_000, 1_000_000);
        assert!(w.len() == 1 && w[0].contains("does not preempt at equal priority"), "{w:?}");
        // SCHED_OTHER burners never preempt anything.
        let other = burner("core = 1\nduty = 1.0\nburst_ms = 2");
        assert!(rt_warnings(&[other], &tenants(), 950_000, 1_000_000).is_empty());
    }

    #[test]
    fn a_fifo_burner_that_reaches_the_rt_budget_is_said_to_throttle_the_loops() {
        let t = tenants();
        // 0.94 alone is under 95 %, but with the attitude loop's estimated 4 % it is not.
        let c = burner("core = 1\npolicy = \"fifo\"\npriority = 10\nduty = 0.94\nburst_ms = 2");
        let w = rt_warnings(std::slice::from_ref(&c), &t, 950_000, 1_000_000);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("reaches the RT budget") && w[0].contains("the attitude loop included"), "{w:?}");
        assert!(w[0].contains("for up to 50 ms of each 1000 ms"), "{w:?}");
        // With no loop on that core the same burner is under the budget.
        assert!(rt_warnings(std::slice::from_ref(&c), &[], 950_000, 1_000_000).is_empty());
        // Two burners on one core add up.
        let half = burner("core = 0\npolicy = \"fifo\"\npriority = 1\nduty = 0.5\nburst_ms = 2");
        let w = rt_warnings(&[half.clone(), half.clone()], &[], 950_000, 1_000_000);
        assert!(w.len() == 1 && w[0].starts_with("noise.cpu.0 + noise.cpu.1 (SCHED_FIFO on core 0)"), "{w:?}");
        // A lower budget is reached sooner; throttling disabled warns only of a full-duty burner.
        assert_eq!(rt_warnings(std::slice::from_ref(&half), &[], 400_000, 1_000_000).len(), 1);
        assert!(rt_warnings(&[half], &[], -1, 1_000_000).is_empty());
        let full = burner("core = 0\npolicy = \"fifo\"\npriority = 1\nduty = 1.0\nburst_ms = 2");
        let w = rt_warnings(&[full], &[], -1, 1_000_000);
        assert!(w.len() == 1 && w[0].contains("RT throttling is disabled"), "{w:?}");
    }

    #[test]
    fn one_burst_longer_than_the_budget_is_said_to_throttle() {
        // Duty 0.5 but 960 ms bursts: the window that starts with a burst is 96 % busy.
        let long = burner("core = 0\npolicy = \"fifo\"\npriority = 1\nduty = 0.5\nburst_ms = 960");
        assert!((worst_window_share(&long, 1e9) - 0.96).abs() < 1e-9);
        let w = rt_warnings(&[long], &[], 950_000, 1_000_000);
        assert!(w.len() == 1 && w[0].contains("reaches the RT budget"), "{w:?}");
        // A long period: 2 s cycles, one 1.2 s burst: the budget window holds only burn.
        let longer = burner("core = 0\npolicy = \"fifo\"\npriority = 1\nduty = 0.6\nburst_ms = 1200");
        assert_eq!(worst_window_share(&longer, 1e9), 1.0);
        // Random bursts with a 300 ms mean: e^(-950/300) = 4 % of them are longer than the budget.
        let random =
            burner("core = 0\npolicy = \"fifo\"\npriority = 1\nduty = 0.3\nburst_ms = 300\ntiming = \"random\"");
        let w = rt_warnings(&[random], &[], 950_000, 1_000_000);
        assert!(w.len() == 1 && w[0].contains("4.2 % of its random bursts"), "{w:?}");
        // Short periodic bursts at a modest duty: nothing to say.
        let fine = burner("core = 0\npolicy = \"fifo\"\npriority = 1\nduty = 0.5\nburst_ms = 20");
        assert!((worst_window_share(&fine, 1e9) - 0.5).abs() < 1e-9);
        assert!(rt_warnings(&[fine], &[], 950_000, 1_000_000).is_empty());
    }

    #[test]
    fn sim_and_lockstep_notes() {
        let src = include_str!("../../scenarios/default.toml");
        let quiet = Scenario::from_toml(src, "x").unwrap();
        assert_eq!(ignored_note(&quiet, "rig sim"), None);
        let noisy =
            Scenario::from_toml(&format!("{src}\n[[noise.cpu]]\ncore = 0\nduty = 0.5\nburst_ms = 1\n"), "x").unwrap();
        assert!(ignored_note(&noisy, "rig sim").unwrap().contains("1 burner) is ignored by rig sim"));
    }
}
