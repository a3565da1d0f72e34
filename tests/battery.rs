//! `[battery]`: the pack's sag bounds the rotors, a long hover ends in saturation, and its
//! `battery/state` messages are what the model says, logged and read back bit for bit.

use rig_contract::msg::*;
use rig_contract::topic;

use crate::common::*;

/// Share of `commands` in `[from_s, to_s)` with a rotor at the controller's bound.
fn saturated_share(commands: &[RotorCommand], from_s: f64, to_s: f64) -> f64 {
    let within: Vec<&RotorCommand> =
        commands.iter().filter(|c| (from_s..to_s).contains(&(c.header.sim_time_ns as f64 * 1e-9))).collect();
    within.iter().filter(|c| c.saturated_mask != 0).count() as f64 / within.len() as f64
}

#[test]
fn a_long_hover_on_a_small_pack_ends_in_rotor_saturation() {
    // GIVEN the default vehicle hovering at 10 m on a 60 mAh 4S pack, and on an ideal supply
    let s = preset("battery-hover");
    let mut ideal = s.clone();
    ideal.battery = None;
    // WHEN both fly their 10 s
    let (rec, summary, outcome) = fly(&s);
    let (ideal_rec, ideal_summary, _) = fly(&ideal);
    assert!(outcome.divergence.is_none(), "{:?}", outcome.divergence);
    // THEN on the ideal supply the rotors never saturate and the vehicle holds its altitude
    assert_eq!(ideal_summary.saturation.share, 0.0);
    assert!(ideal_rec.batteries.is_empty() && ideal_summary.battery.is_none(), "no pack, no message");
    assert!((ideal_summary.axes["z"].final_value - 10.0).abs() < 0.05);
    // and on the pack the first half flies as well, the second ends at the controller's bound
    assert_eq!(saturated_share(&rec.commands, 0.0, 5.0), 0.0);
    let late = saturated_share(&rec.commands, 5.0, 10.0);
    assert!(late > 0.2, "saturated {late} of the second half");
    assert!(summary.saturation.share > 0.1, "{:?}", summary.saturation);
    // because the sag first cut the rotors below their commands, in the second half
    let b = summary.battery.as_ref().expect("the battery's summary");
    let first = b.first_limited_at_s.expect("the rotors were cut");
    assert!(first > 5.0 && first < 8.0, "first cut at {first} s");
    assert!(b.rotor_limited_s > 1.0, "{b:?}");
    // and the vehicle sank: the rotors cannot hold 1.5 kg up any more
    assert!(summary.axes["z"].final_value < 9.5, "z ends at {}", summary.axes["z"].final_value);
    // The end state: 4S sagged from 16.8 V, what the current drew.
    assert!(b.min_voltage_v < 14.5 && b.final_voltage_v <= 16.8, "{b:?}");
    assert!(b.consumed_mah > 30.0 && b.consumed_mah < 60.0, "{b:?}");
    assert!((b.final_state_of_charge - (1.0 - b.consumed_mah / 60.0)).abs() < 1e-9, "{b:?}");
}

#[test]
fn battery_messages_follow_the_model_at_their_rate() {
    let (rec, _, _) = fly(&preset("battery-hover"));
    let b = &rec.batteries;
    // 100 Hz for 10 s, the last state's included, each with the state of its step.
    assert_eq!(b.len(), 1001);
    assert!(
        b.iter().enumerate().all(|(i, m)| m.header.seq == i as u64 && m.header.sim_time_ns == i as u64 * 10_000_000)
    );
    let states: std::collections::HashMap<u64, &PlantState> =
        rec.states.iter().map(|s| (s.header.sim_time_ns, s)).collect();
    assert!(b.iter().all(|m| states.contains_key(&m.header.sim_time_ns)));
    // At rest before the first step: the full pack's open-circuit voltage, nothing drawn.
    assert_eq!((b[0].voltage_v, b[0].current_a, b[0].consumed_mah, b[0].state_of_charge), (16.8, 0.0, 0.0, 1.0));
    // Under load: V = V_oc - I R (0.05 ohm; V_oc is the charge after the step, V was under its
    // load: one step's drain apart, about 1e-5 V), P = V I; the charge falls as the current says.
    for m in &b[1..] {
        assert!((m.voltage_v - (m.open_circuit_v - 0.05 * m.current_a)).abs() < 1e-4, "{m:?}");
        assert!((m.power_w - m.voltage_v * m.current_a).abs() < 1e-9, "{m:?}");
        assert!((m.rotor_limit_rpm - 7000.0 * m.voltage_v / 16.8).abs() < 1e-9, "{m:?}");
    }
    let integrated_mah: f64 = b.windows(2).map(|w| w[1].current_a * 10e-3 / 3.6).sum();
    let consumed = b.last().unwrap().consumed_mah;
    assert!((integrated_mah - consumed).abs() < 0.01 * consumed, "{integrated_mah} vs {consumed} mAh");
    assert!(b.windows(2).all(|w| w[1].state_of_charge < w[0].state_of_charge));
    // Hover on a nearly full pack draws about 13 A (once the altitude loop's integral has made
    // up the 50 % mass error: at 2 s); the reachable speed is still above hover (6062 RPM).
    let hover = &b[200];
    assert!(hover.current_a > 12.0 && hover.current_a < 14.5, "{hover:?}");
    assert!(hover.rotor_limit_rpm > 6062.0 && hover.limited_mask == 0, "{hover:?}");
    // The cut rotors fly at the limit: the plant's rotor speeds never pass it.
    let last = b.last().unwrap();
    assert_ne!(last.limited_mask, 0);
    let state = states[&last.header.sim_time_ns];
    assert!(
        state.rotor_rpm.iter().all(|w| *w <= last.rotor_limit_rpm + 1.0),
        "{:?} vs {}",
        state.rotor_rpm,
        last.rotor_limit_rpm
    );
}

#[test]
fn rig_sim_logs_the_battery_and_summarises_it() {
    // GIVEN `rig sim` of the hover on the small pack, with its log
    let dir = fresh_dir("battery-sim");
    let out =
        rig(&["sim", scenario_path("battery-hover").to_str().unwrap(), "--out", dir.to_str().unwrap(), "--force"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // THEN the log's battery/state decodes to the messages the simulation made, bit for bit
    let log = std::fs::read(dir.join("run.mcap")).unwrap();
    let logged: Vec<BatteryState> = rig_recorder::read_topic(&log, &topic::BATTERY).unwrap();
    let (rec, summary, _) = fly(&preset("battery-hover"));
    assert_eq!(logged.len(), 1001);
    assert_eq!(bits(&logged), bits(&rec.batteries));
    // and the summary file has the battery's end state with its units, as the library made it
    let text = std::fs::read_to_string(dir.join("summary.json")).unwrap();
    let file: serde_json::Value = serde_json::from_str(&text).unwrap();
    for field in ["final_voltage_v", "min_voltage_v", "consumed_mah", "rotor_limited_s", "first_limited_at_s"] {
        assert!(file["battery"][field].is_number(), "battery.{field} in {}", file["battery"]);
    }
    assert_eq!(file["battery"], serde_json::to_value(summary.battery.as_ref().unwrap()).unwrap());
    // and the printed summary says it, with units
    let printed = String::from_utf8_lossy(&out.stdout);
    assert!(
        printed.contains("mAh drawn") && printed.contains("rotors cut to the pack's reachable speed: from"),
        "{printed}"
    );
}

#[test]
fn a_realtime_run_on_the_pack_publishes_records_and_summarises_it() {
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // GIVEN the hover on a pack of 25 mAh, so the sag cuts the rotors within 4 s of wall time
    let dir = fresh_dir("battery-realtime");
    let src = std::fs::read_to_string(scenario_path("battery-hover")).unwrap();
    let small = src.replace("capacity_mah = 60.0", "capacity_mah = 25.0");
    assert_ne!(small, src);
    let path = dir.join("battery-small.toml");
    std::fs::write(&path, small).unwrap();
    // WHEN it flies realtime
    let out_dir = dir.join("run");
    let out = rig(&["run", path.to_str().unwrap(), "--duration", "4", "--out", out_dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    // THEN the plant process published the battery at 100 Hz and the recorder logged every one
    let log = std::fs::read(out_dir.join("run.mcap")).unwrap();
    let b: Vec<BatteryState> = rig_recorder::read_topic(&log, &topic::BATTERY).unwrap();
    assert!(b.len() >= 390 && b.len() <= 401, "{} messages in 4 s", b.len());
    assert!(b.iter().enumerate().all(|(i, m)| m.header.seq == i as u64), "a gap in battery/state");
    assert!(b.iter().all(|m| m.header.mono_time_ns > 0), "stamped on the wall clock");
    // and its summary has the sag cutting the rotors, as in sim
    let summary: rig_metrics::Summary =
        rig_metrics::Summary::from_json(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary.mode, "realtime");
    let s = summary.battery.expect("the battery's summary");
    assert!(s.first_limited_at_s.is_some_and(|t| t > 1.0 && t < 4.0), "{s:?}");
    assert!(s.min_voltage_v < 14.6 && s.consumed_mah > 8.0, "{s:?}");
}
