//! The summary as people read it in a terminal.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use crate::baseline::BaselineComparison;
use crate::step::Settling;
use crate::timing::{Percentiles, ProcessTiming, TimingSummary};
use crate::{AxisMetrics, FailsafeSummary, Summary};

fn opt(v: Option<f64>, unit: &str) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.3}{unit}"))
}

fn pct(p: &Percentiles) -> String {
    let mut s = format!(
        "p50 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1} us  (n={})",
        p.p50_us, p.p99_us, p.p999_us, p.max_us, p.count
    );
    if let Some(w) = &p.warning {
        let _ = write!(s, "  [{w}]");
    }
    s
}

/// The summary as text: what ran, the flight's figures, the rig's timing and how the run ended.
pub fn render(s: &Summary) -> String {
    let mut o = String::new();
    title(&mut o, s);
    axes(&mut o, &s.axes);
    actuators(&mut o, s);
    if let Some(b) = &s.battery {
        battery(&mut o, b);
    }
    if let Some(f) = &s.failsafe {
        failsafe(&mut o, f);
    }
    if let Some(t) = &s.timing {
        timing(&mut o, t);
    }
    if let Some(b) = &s.baseline {
        baseline(&mut o, b);
    }
    if let Some(l) = &s.leftovers {
        leftovers(&mut o, l);
    }
    ending(&mut o, s);
    o
}

/// What ran: scenario, plant, laws, duration and mode.
fn title(o: &mut String, s: &Summary) {
    let _ = writeln!(
        o,
        "{}: {} plant, attitude {}{}, {:.2} s {}",
        s.scenario,
        s.plant,
        s.attitude_law,
        s.position_law.as_ref().map_or(String::new(), |p| format!(
            ", position {p}, altitude {}",
            s.altitude_law.as_deref().unwrap_or("-")
        )),
        s.duration_s,
        if s.mode == "sim" { "simulated".to_string() } else { format!("flown ({})", s.mode) }
    );
    if s.segments.len() > 1 {
        let _ =
            writeln!(o, "the laws or the plant changed: {} segments (figures below span them all)", s.segments.len());
        for seg in &s.segments {
            let _ = writeln!(
                o,
                "  {:>7.3}-{:.3} s  attitude {}{}  ({})",
                seg.from_s,
                seg.to_s,
                seg.attitude_law,
                seg.position_law.as_ref().map_or(String::new(), |p| format!(
                    ", position {p}, altitude {}",
                    seg.altitude_law.as_deref().unwrap_or("-")
                )),
                seg.change
            );
        }
    }
}

/// An axis's value as printed, with its unit: metres for x, y and z, degrees for the angles (the
/// summary's JSON keeps radians).
pub fn axis_value(axis: &str, v: f64, decimals: usize) -> String {
    let (v, unit) = if crate::axis_unit(axis) == "m" { (v, "m") } else { (v.to_degrees(), "deg") };
    let text = format!("{v:.decimals$}");
    // A value that rounds to zero reads 0, not -0.0000.
    let text = match text.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => text,
    };
    format!("{text} {unit}")
}

/// The step-response table, one row per axis: where it ended against the reference, then its
/// response to the reference's last step (in that step's window, against the reference).
fn axes(o: &mut String, axes: &BTreeMap<String, AxisMetrics>) {
    let _ = writeln!(
        o,
        "{:<6} {:>12} {:>12} {:>13} {:>12} {:>14} {:>10} {:>10} {:>10}  settling (2 % of the step around the reference)",
        "axis", "reference", "final", "error", "rms error", "step at", "rise", "overshoot", "past final"
    );
    // The plant's order, not the map's: positions, then angles.
    let order = ["x", "y", "z", "roll", "pitch", "yaw"];
    let rank = |n: &str| order.iter().position(|o| *o == n).unwrap_or(order.len());
    let mut sorted: Vec<(&String, &AxisMetrics)> = axes.iter().collect();
    sorted.sort_by_key(|(n, _)| rank(n));
    for (name, a) in sorted {
        let _ = write!(
            o,
            "{:<6} {:>12} {:>12} {:>13} {:>12} ",
            name,
            axis_value(name, a.final_reference, 3),
            axis_value(name, a.final_value, 3),
            axis_value(name, a.steady_state_error, 4),
            axis_value(name, a.rms_error, 4)
        );
        let Some(step) = a.last_step() else {
            let why = if a.reference_changes > crate::step::MAX_STEPS {
                format!("the reference moves ({} changes): no step figures", a.reference_changes)
            } else {
                "no step of the reference".to_string()
            };
            let _ = writeln!(o, "{:>14} {:>10} {:>10} {:>10}  {why}", "-", "-", "-", "-");
            continue;
        };
        let at = if a.steps.len() > 1 {
            format!("{:.3} s (of {})", step.at_s, a.steps.len())
        } else {
            format!("{:.3} s", step.at_s)
        };
        let settling = settling_words(name, a);
        let _ = writeln!(
            o,
            "{at:>14} {:>10} {:>10} {:>10}  {settling}",
            step.rise_time_s.map_or_else(|| "not 90 %".into(), |v| format!("{v:.3} s")),
            format!("{:.1} %", step.overshoot_pct),
            format!("{:.1} %", step.overshoot_vs_final_value_pct),
        );
    }
    let _ = writeln!(
        o,
        "  (angles in deg, rad in summary.json; error = reference - final; rise 10-90 % of the step; overshoot: \
         peak past the reference; past final: the final-value reading, peak past the final value; both % of the step)"
    );
}

/// Rotor saturation, chattering and the commands the plant refused.
fn actuators(o: &mut String, s: &Summary) {
    let sat = &s.saturation;
    let _ = writeln!(
        o,
        "rotor saturation: {:.3} s ({:.2} % of the run), longest {:.3} s",
        sat.total_time_s,
        100.0 * sat.share,
        sat.longest_episode_s
    );
    if !s.chattering.rotor_cmd_diff_rms_rpm.is_empty() {
        let r: Vec<String> = s.chattering.rotor_cmd_diff_rms_rpm.iter().map(|v| format!("{v:.1}")).collect();
        let _ = writeln!(o, "chattering: rotor command first-difference RMS [{}] RPM", r.join(", "));
    }
    let z: Vec<String> = s.chattering.surface_zero_crossings_per_s.iter().map(|(k, v)| format!("{k} {v:.1}")).collect();
    if !z.is_empty() {
        let _ = writeln!(o, "sliding-surface zero crossings per s: {}", z.join(", "));
    }
    if s.rejected_commands > 0 {
        let _ = writeln!(o, "rejected non-finite commands: {}", s.rejected_commands);
    }
}

/// The pack's end state, and how long its sag held the rotors below their commands.
fn battery(o: &mut String, b: &crate::battery::BatterySummary) {
    let _ = writeln!(
        o,
        "battery: {:.2} V at the end (lowest {:.2} V), {:.1} % charge left, {:.1} mAh drawn, peak {:.1} A",
        b.final_voltage_v,
        b.min_voltage_v,
        100.0 * b.final_state_of_charge,
        b.consumed_mah,
        b.max_current_a
    );
    let cut = match b.first_limited_at_s {
        Some(at) => format!(
            "from {at:.2} s, {:.2} s in all ({:.1} % of the run)",
            b.rotor_limited_s,
            100.0 * b.rotor_limited_share
        ),
        None => "never".to_string(),
    };
    let _ = writeln!(o, "rotors cut to the pack's reachable speed: {cut}");
}

/// What the run's processes left behind and the launcher dealt with.
fn leftovers(o: &mut String, l: &crate::Leftovers) {
    if l.processes_ended > 0 {
        let n = l.processes_ended;
        let _ = writeln!(
            o,
            "left behind: {n} process{} still running after the run's own had stopped, ended by the launcher",
            if n == 1 { "" } else { "es" }
        );
    }
    for d in &l.output_dropped {
        let _ = writeln!(
            o,
            "output dropped: {} wrote {:.2} MiB; {} keeps the first {:.2} MiB, {} bytes after them were dropped",
            d.process,
            (d.kept_bytes + d.dropped_bytes) as f64 / MIB,
            d.file,
            d.kept_bytes as f64 / MIB,
            d.dropped_bytes
        );
    }
}

const MIB: f64 = (1u64 << 20) as f64;

/// The watchdog's longest command gap and whether the failsafe flew.
fn failsafe(o: &mut String, f: &FailsafeSummary) {
    let engaged = if f.engaged {
        format!("ENGAGED {} time(s), {:.3} s in all, longest {:.3} s", f.engagements, f.total_s, f.longest_s)
    } else {
        "never engaged".into()
    };
    let _ = writeln!(
        o,
        "longest command gap {:.1} ms; watchdog {} ms, failsafe `{}` {engaged}",
        f.longest_command_gap_s * 1e3,
        f.watchdog_ms,
        f.mode
    );
}

/// Each process's cycles and latencies, then the rig-wide figures of a rig run.
fn timing(o: &mut String, t: &TimingSummary) {
    for (name, p) in &t.processes {
        if p.cycles > 0 {
            process_timing(o, name, p);
        }
    }
    let _ = writeln!(o, "sensor-to-actuator latency {}", pct(&t.sensor_to_actuator));
    if let Some(c) = &t.attitude_commands {
        let _ = writeln!(o, "attitude commands ({}): state to command {}", c.by, pct(&c.response));
        match c.deadline_us {
            Some(d) => {
                let _ = writeln!(
                    o,
                    "  {} took effect after release + deadline ({d:.0} us after their state){}",
                    c.deadline_misses,
                    if c.unstamped > 0 { format!("; {} without a usable stamp", c.unstamped) } else { String::new() }
                );
            }
            None if c.unstamped > 0 => {
                let _ = writeln!(o, "  {} without a usable stamp", c.unstamped);
            }
            None => {}
        }
    }
    let _ = writeln!(o, "messages lost: {}", t.messages_lost_total);
    for (topic, n) in &t.messages_rejected {
        let _ = writeln!(o, "non-finite messages rejected on {topic}: {n}");
    }
    if let Some(l) = &t.live {
        let _ = writeln!(
            o,
            "live view ws://{}: {} client(s) seen, {} dropped as too slow or not speaking the protocol; of {} messages offered, {} sent ({} copies lost to slow clients), {} dropped (queue of {} full), {} unwatched (no client subscribed); {}",
            l.address,
            l.clients_seen,
            l.clients_dropped,
            l.offered,
            l.sent,
            l.lagged,
            l.dropped,
            l.queue_capacity,
            l.unwatched,
            l.threads
        );
    }
    for (role, setting) in &t.realtime_settings {
        let _ = writeln!(o, "in effect, {role}: {setting}");
    }
    for w in &t.warnings {
        let _ = writeln!(o, "warning: {w}");
    }
}

/// One process's cycles, latencies, missed inputs and injected faults.
fn process_timing(o: &mut String, name: &str, p: &ProcessTiming) {
    let _ = writeln!(
        o,
        "{name}: {} cycles, {} deadline misses, {} skipped, {} cycles over 1 ms late in {} stalls ({} catch-up cycles)",
        p.cycles, p.deadline_misses, p.skipped, p.wakes_over_1ms, p.stalls_over_1ms, p.catch_up_cycles
    );
    let _ = writeln!(o, "  wake latency   {}", pct(&p.wake_latency));
    let _ = writeln!(o, "  period jitter  {}", pct(&p.period_jitter));
    let _ = writeln!(o, "  compute        {}", pct(&p.compute));
    let _ = writeln!(o, "  input age      {}", pct(&p.input_age));
    let missed = if p.inputs_skipped_by_design + p.inputs_lost != p.inputs_missed {
        // An older summary, without the split.
        format!("inputs missed {}", p.inputs_missed)
    } else if p.inputs_per_cycle > 1 {
        format!(
            "inputs skipped by design {} (reads one in {}), lost {}",
            p.inputs_skipped_by_design, p.inputs_per_cycle, p.inputs_lost
        )
    } else {
        format!("inputs lost {}", p.inputs_lost)
    };
    let _ = writeln!(
        o,
        "  {missed}, repeated {}; involuntary switches {}; host steal up to {:.1} %, machine busy up to {:.0} %",
        p.inputs_repeated,
        p.involuntary_switches,
        100.0 * p.max_steal_share,
        100.0 * p.max_busy_share
    );
    if p.injected.any() {
        let _ = writeln!(
            o,
            "  injected: {} dropped, {} stale, {} delayed cycles; delay {}",
            p.injected.dropped_cycles,
            p.injected.stale_cycles,
            p.injected.delayed_cycles,
            pct(&p.injected.delay)
        );
    }
    if p.spin_overruns > 0 {
        let _ = writeln!(
            o,
            "  hybrid wake overruns {} ({:.2} % of cycles)",
            p.spin_overruns,
            100.0 * p.spin_overruns as f64 / p.cycles as f64
        );
    }
}

/// Each loop's wake latency against the machine's floor (`rig run --baseline`).
fn baseline(o: &mut String, b: &BaselineComparison) {
    let _ = writeln!(
        o,
        "wake latency against the machine's floor ({} blocks of {} s per part, before and after the flight):",
        b.blocks, b.seconds_per_part
    );
    if b.loops.is_empty() {
        let _ = writeln!(o, "  no loop of this run recorded wake latencies to compare");
    }
    for (name, l) in &b.loops {
        let x = |r: Option<f64>| r.map_or_else(|| "-".into(), |r| format!("{r:.2}x"));
        let prio = l.floor.priority.map_or_else(|| "SCHED_OTHER".into(), |p| format!("FIFO {p}"));
        let _ = writeln!(
            o,
            "  {name:<13} p50 {:.1} us = {} floor {:.1}; p99 {:.1} us = {} floor {:.1}  ({}, core {}, {prio}, n={}, {} stalls > 1 ms)",
            l.loop_p50_us,
            x(l.p50_ratio),
            l.floor.latency.p50_us,
            l.loop_p99_us,
            x(l.p99_ratio),
            l.floor.latency.p99_us,
            l.floor.source,
            l.floor.core,
            l.floor.latency.count,
            l.floor.stalls_over_1ms
        );
    }
}

/// Whether the run diverged, and its wall time.
fn ending(o: &mut String, s: &Summary) {
    match &s.divergence {
        Some(d) => {
            let _ = writeln!(o, "DIVERGED at {:.3} s: {}", d.at_s, d.reason);
        }
        None => {
            let _ = writeln!(o, "no divergence");
        }
    }
    if let Some(w) = &s.wall {
        let _ = writeln!(o, "wall time {:.3} s, {:.0}x real time", w.elapsed_s, w.real_time_factor);
    }
}

/// How the last step of an axis ended, in a few words: `1.234 s` (settled), `settles 0.0800 m
/// off the reference`, `not settled by the end`, or `no step`.
pub fn settling_words(axis: &str, a: &AxisMetrics) -> String {
    match a.last_step() {
        None if a.reference_changes > crate::step::MAX_STEPS => "moving reference".into(),
        None => "no step".into(),
        Some(step) => match step.settling {
            Settling::Settled => opt(step.settling_time_s, " s"),
            Settling::OffReference => {
                format!("settles {} off the reference", axis_value(axis, step.final_error.abs(), 4))
            }
            Settling::NotSettled => Settling::NotSettled.words().to_string(),
        },
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_value_that_rounds_to_zero_has_no_sign() {
        assert_eq!(super::axis_value("yaw", -1e-9, 4), "0.0000 deg");
        assert_eq!(super::axis_value("x", -0.00004, 4), "0.0000 m");
        assert_eq!(super::axis_value("x", -0.0803, 4), "-0.0803 m");
    }
}
