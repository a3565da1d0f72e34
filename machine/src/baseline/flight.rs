//! Floors and `rig run --baseline`: a block before the flight, one after, the summary updated.

use super::*;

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
pub(super) fn brief(b: &Baseline) -> String {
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

pub(super) fn record_after_flight(s: &Scenario, before: &Block, out_dir: &Path, verbose: bool) -> Result<()> {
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

pub(super) fn update_summary(path: &Path, floors: &Floors) -> Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut summary = rig_metrics::Summary::from_json(&text)
        .ok_or_else(|| anyhow!("{} is not a summary: the baseline is not in it", path.display()))?;
    summary.baseline = summary.timing.as_ref().map(|t| rig_metrics::baseline::compare(floors, t));
    Ok(rig_contract::files::replace_file(path, (serde_json::to_string_pretty(&summary)? + "\n").as_bytes())?)
}
