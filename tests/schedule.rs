//! The explicit schedule as the simulation applies it.

use crate::common::*;
use rig_contract::msg::{PlantState, RotorCommand};
use rig_contract::topic;
use rig_metrics::Summary;
use rig_plant::Plant;

#[test]
fn commands_take_effect_at_the_step_of_their_state_by_default() {
    let mut s = preset("default");
    s.duration_s = 0.5;
    let (rec, _, _) = fly(&s);
    assert_eq!(rec.commands.len(), 500, "1 kHz for 0.5 s");
    assert_eq!(rec.actuations.len(), rec.commands.len());
    for a in &rec.actuations {
        assert_eq!(a.effect_step, a.source_state_step);
        assert_eq!(a.latency_ns, 0);
    }
    // Every state names the command in effect and when it took effect.
    for st in rec.states.iter().skip(1) {
        let cmd = &rec.commands[st.cmd_seq as usize];
        assert_eq!(st.cmd_effect_step, cmd.source_state_sim_time_ns / 100_000);
    }
}

#[test]
fn actuation_delay_moves_the_effect_step() {
    let mut s = preset("default");
    s.duration_s = 0.5;
    s.schedule.actuation_delay_steps = 7;
    let (rec, _, _) = fly(&s);
    for a in &rec.actuations {
        assert_eq!(a.effect_step, a.source_state_step + 7);
        assert_eq!(a.latency_ns, 700_000);
    }
    // A delay changes the trajectory (the thesis's ideal is delay 0).
    let mut ideal = s.clone();
    ideal.schedule.actuation_delay_steps = 0;
    let (rec0, _, _) = fly(&ideal);
    assert_ne!(rec0.states.last().unwrap().euler_rad, rec.states.last().unwrap().euler_rad);
}

#[test]
fn position_runs_first_and_attitude_uses_the_fresh_setpoint() {
    let mut s = preset("default");
    s.duration_s = 0.2;
    let (rec, _, _) = fly(&s);
    // At every 100 Hz release, the 1 kHz command of the same step used the setpoint of that step.
    for sp in &rec.setpoints {
        let cmd = rec.commands.iter().find(|c| c.header.sim_time_ns == sp.header.sim_time_ns).unwrap();
        assert_eq!(cmd.setpoint_seq, sp.header.seq);
    }
    assert_eq!(rec.setpoints.len(), 20);
}

#[test]
fn a_non_finite_command_never_reaches_the_physics() {
    let s = preset("default");
    let mut plant = Plant::new(&s);
    let good = RotorCommand { rotor_rpm: [5000.0; 4], wrench_demand: [10.0, 0.0, 0.0, 0.0], ..Default::default() };
    plant.apply(&good, 0).unwrap();
    let mut bad = good;
    bad.header.seq = 1;
    bad.rotor_rpm[2] = f64::NAN;
    assert!(plant.apply(&bad, 1).is_err());
    for k in 0..1000 {
        plant.step(k);
    }
    let st = plant.state_msg(1000, Default::default());
    assert!(plant.is_finite());
    assert_eq!(st.cmd_seq, 0, "the last good command stays in effect");
    assert_ne!(st.flags & rig_contract::msg::state_flags::INPUT_REJECTED, 0);
    assert_eq!(plant.rejected_commands(), 1);
}

/// A log of the first `keep_s` of `log`'s flight, finished but without the rest (a recording that
/// stopped there: a killed recorder's log after `rig recover`).
fn first_part(log: &std::path::Path, keep_s: f64, out: &std::path::Path) {
    let bytes = std::fs::read(log).unwrap();
    let read = rig_recorder::read::read(&bytes).unwrap();
    let mut w = mcap::WriteOptions::new().create(std::io::BufWriter::new(std::fs::File::create(out).unwrap())).unwrap();
    let mut ids = std::collections::BTreeMap::new();
    for c in &read.channels {
        let schema = w.add_schema(&c.schema_name, &c.schema_encoding, &c.schema).unwrap();
        ids.insert(c.topic.clone(), w.add_channel(schema, &c.topic, &c.message_encoding, &Default::default()).unwrap());
    }
    let first_log_time = read.messages.first().unwrap().log_time;
    for m in read.messages.iter().filter(|m| m.log_time - first_log_time <= (keep_s * 1e9) as u64) {
        let header = mcap::records::MessageHeader {
            channel_id: ids[&m.topic],
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        w.write_to_known_channel(&header, &m.data).unwrap();
    }
    for name in ["rig.run", "rig.noise"] {
        let metadata = read.metadata[name].clone();
        w.write_metadata(&mcap::records::Metadata { name: name.into(), metadata }).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn a_replay_stops_where_its_recording_ends_and_says_so() {
    let d = fresh_dir("replay-cut");
    let full = d.join("full");
    let out = rig(&["sim", "--duration", "2", "--out", full.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cut = d.join("cut.mcap");
    first_part(&full.join("run.mcap"), 1.2, &cut);
    let replay = d.join("replay");
    let out = rig(&["sim", "--schedule-from", cut.to_str().unwrap(), "--out", replay.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("replay: the recording ends at step") && stdout.contains("of 2 s"), "{stdout}");
    // It flew the recorded part only, and that part as recorded.
    let recorded: Vec<PlantState> =
        rig_recorder::read_topic(&std::fs::read(&cut).unwrap(), &topic::PLANT_STATE).unwrap();
    let replayed: Vec<PlantState> =
        rig_recorder::read_topic(&std::fs::read(replay.join("run.mcap")).unwrap(), &topic::PLANT_STATE).unwrap();
    assert_eq!(bits(&recorded), bits(&replayed));
    let s = Summary::from_json(&std::fs::read_to_string(replay.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s.duration_s, rig_contract::time::ns_to_s(recorded.last().unwrap().header.sim_time_ns));
    assert!(s.duration_s > 1.0 && s.duration_s < 1.3, "{}", s.duration_s);

    // A duration past the recording is refused, naming the log and the limit.
    let out = rig(&["sim", "--schedule-from", full.join("run.mcap").to_str().unwrap(), "--duration", "5"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("lasted 2 s") && stderr.contains("run.mcap"), "{stderr}");
}
