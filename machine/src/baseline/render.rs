//! The table `rig baseline` prints.

use super::*;

pub(super) fn cells(p: &Percentiles) -> String {
    format!("{:>7} {:>8.1} {:>8.1} {:>8.1} {:>8.1}", p.count, p.p50_us, p.p99_us, p.p999_us, p.max_us)
}

pub(super) fn few(p: &Percentiles) -> &'static str {
    if p.count < rig_metrics::timing::MIN_SAMPLES_P99 {
        "  (few samples: p99, p99.9 not meaningful)"
    } else if p.count < rig_metrics::timing::MIN_SAMPLES_P999 {
        "  (p99.9 on few samples)"
    } else {
        ""
    }
}

pub(super) fn prio(p: Option<u8>) -> String {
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
