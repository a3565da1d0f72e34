//! Wake probes: a thread placed as each loop, waking on its grid and doing nothing else.

use super::*;

/// One probe: the loop's placement and release grid for `seconds`, nothing done per cycle.
pub(super) fn probe(target: &Target, seconds: f64) -> (Vec<LoopTiming>, rt::RtReport) {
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
pub(super) fn wake_timing<'a>(
    role: Role,
    period_ns: u64,
    records: impl IntoIterator<Item = &'a LoopTiming>,
) -> ProcessTiming {
    let mut b = TimingBuilder::default();
    b.set_period(role, period_ns);
    for r in records {
        b.loop_timing(r);
    }
    b.finish().processes.remove(role.name()).unwrap_or_default()
}

pub(super) fn wake_name(w: WakeMode) -> String {
    match w {
        WakeMode::Sleep => "sleep".into(),
        WakeMode::Hybrid { spin_ns } => format!("hybrid, spin {} us", spin_ns / 1000),
    }
}

pub(super) type Records = Vec<(Role, u64, Vec<LoopTiming>)>;

pub(super) fn wake_probes(
    targets: &[Target],
    seconds: f64,
    warnings: &mut Vec<String>,
) -> Result<(Vec<WakeProbe>, Records)> {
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
