//! cyclictest (rt-tests) with each probe's core, priority, period and PM QoS setting.

use super::*;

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
pub(super) struct Running {
    pub(super) run: CyclictestRun,
    pub(super) child: Option<std::process::Child>,
}

pub(super) fn start_cyclictest(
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

pub(super) fn finish_cyclictest(r: Running) -> CyclictestRun {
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
pub(super) fn cyclictests(targets: &[Target], seconds: f64, cpu_dma_latency_us: Option<u32>) -> Cyclictest {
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
