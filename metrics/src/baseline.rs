//! Each loop's wake latency against the machine's floor (`rig run --baseline`).
//!
//! The floor of a loop is what a bare probe measured on the loop's core, at its priority and
//! period, with the rig's PM QoS setting, in blocks before and after the flight (never beside the
//! loops): [`Floors`]. [`compare`] puts a run's [`TimingSummary`] against it; the live summary
//! and `rig report` call it with the same inputs (the floor travels in the log), so both give the
//! same [`BaselineComparison`].

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::timing::{Percentiles, TimingSummary};

/// The floor of one loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Floor {
    /// What measured it: `wake probe` (a thread sleeping on absolute releases as the loop does)
    /// or `channel` (a data-triggered loop: a bare iceoryx2 channel from the plant's core).
    pub source: String,
    pub core: usize,
    /// SCHED_FIFO priority asked for (`None`: SCHED_OTHER).
    pub priority: Option<u8>,
    /// What the kernel granted the probe (`SCHED_FIFO priority 80 on core 1, ...`).
    pub in_effect: String,
    pub period_us: f64,
    /// Pooled over every block.
    pub latency: Percentiles,
    /// Stalls over 1 ms, each counted once (as cyclictest counts them).
    pub stalls_over_1ms: u64,
}

/// The floors of a run's loops, by process name (`plant`, `attitude-ctl`, `position-ctl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Floors {
    /// Blocks pooled (one before the flight, one after).
    pub blocks: u32,
    /// Length of each measurement of a block, s.
    pub seconds_per_part: f64,
    pub loops: BTreeMap<String, Floor>,
}

/// One loop against its floor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct LoopVsFloor {
    pub floor: Floor,
    /// The loop's own wake latency (the summary's `wake_latency`), us.
    pub loop_p50_us: f64,
    pub loop_p99_us: f64,
    /// Loop over floor; `None` when either side has no samples or the floor is zero.
    pub p50_ratio: Option<f64>,
    pub p99_ratio: Option<f64>,
}

/// Every loop of a run against its floor: the summary's `baseline`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct BaselineComparison {
    pub blocks: u32,
    pub seconds_per_part: f64,
    pub loops: BTreeMap<String, LoopVsFloor>,
}

fn ratio(a: f64, b: f64, samples: bool) -> Option<f64> {
    (samples && b > 0.0 && a.is_finite()).then(|| a / b)
}

/// Each loop of `timing` that has a floor, against it.
pub fn compare(floors: &Floors, timing: &TimingSummary) -> BaselineComparison {
    let loops = floors
        .loops
        .iter()
        .filter_map(|(name, floor)| {
            let p = timing.processes.get(name)?;
            let samples = p.wake_latency.count > 0 && floor.latency.count > 0;
            Some((
                name.clone(),
                LoopVsFloor {
                    floor: floor.clone(),
                    loop_p50_us: p.wake_latency.p50_us,
                    loop_p99_us: p.wake_latency.p99_us,
                    p50_ratio: ratio(p.wake_latency.p50_us, floor.latency.p50_us, samples),
                    p99_ratio: ratio(p.wake_latency.p99_us, floor.latency.p99_us, samples),
                },
            ))
        })
        .collect();
    BaselineComparison { blocks: floors.blocks, seconds_per_part: floors.seconds_per_part, loops }
}

/// The log's metadata record that carries the floor (`rig run --baseline`, `rig baseline --log`).
pub const BASELINE_METADATA: &str = "rig.baseline";

/// The floor a log's [`BASELINE_METADATA`] record carries, if it carries one.
pub fn floors_from_metadata(meta: &BTreeMap<String, String>) -> Result<Option<Floors>, String> {
    meta.get("floor")
        .map(|f| serde_json::from_str(f).map_err(|e| format!("the log's `rig.baseline` floor does not decode: {e}")))
        .transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::timing::ProcessTiming;

    fn pct(count: u64, p50: f64, p99: f64) -> Percentiles {
        Percentiles { count, p50_us: p50, p99_us: p99, p999_us: p99, max_us: p99, warning: None }
    }

    #[test]
    fn ratios_are_loop_over_floor_and_loops_without_a_floor_are_left_out() {
        let mut floors = Floors { blocks: 2, seconds_per_part: 3.0, ..Default::default() };
        floors.loops.insert("attitude-ctl".into(), Floor { latency: pct(6000, 20.0, 80.0), ..Default::default() });
        floors.loops.insert("plant".into(), Floor { latency: pct(0, 0.0, 0.0), ..Default::default() });
        let mut timing = TimingSummary::default();
        for name in ["attitude-ctl", "plant", "position-ctl"] {
            timing
                .processes
                .insert(name.into(), ProcessTiming { wake_latency: pct(4000, 30.0, 200.0), ..Default::default() });
        }
        let c = compare(&floors, &timing);
        let a = &c.loops["attitude-ctl"];
        assert_eq!((a.p50_ratio, a.p99_ratio), (Some(1.5), Some(2.5)));
        // A floor without samples gives no ratio; a loop without a floor is not listed.
        assert_eq!(c.loops["plant"].p50_ratio, None);
        assert!(!c.loops.contains_key("position-ctl"));
        assert_eq!((c.blocks, c.seconds_per_part), (2, 3.0));
    }
}
