//! Injected timing faults (`[noise.<loop>]`): through the explicit schedule in `rig sim` and
//! lockstep, by the cycle runtime in realtime, and reproduced offline by timing replay.

use std::path::Path;

use rig_contract::msg::*;
use rig_contract::scenario::Scenario;
use rig_contract::topic;
use rig_sim::faults::FaultPlan;
use rig_sim::schedule::LoopId;

use crate::common::*;
use crate::rig::ONE_RIG_AT_A_TIME;

fn with_noise(noise: &str, duration_s: f64) -> Scenario {
    let src = format!("{}\n{noise}", std::fs::read_to_string(scenario_path("default")).unwrap());
    let mut s = Scenario::from_toml(&src, "default + noise").unwrap_or_else(|e| panic!("{e}"));
    s.duration_s = duration_s;
    s
}

const MIXED: &str = r#"
[noise.attitude.compute_delay]
delay = { exponential = { mean_us = 600 } }
pattern = { probability = 0.3 }
[noise.attitude.stale_input]
cycles = 2
pattern = { bursts = { mean_gap_ms = 100, mean_length_ms = 20 } }
[noise.attitude.drop]
pattern = { probability = 0.05 }
[noise.position.publication_delay]
delay = { uniform = { min_us = 0, max_us = 15000 } }
"#;

#[test]
fn noise_is_reproducible_from_its_seed_and_changes_the_flight() {
    let s = with_noise(MIXED, 3.0);
    let (a, _, _) = fly(&s);
    let (b, _, _) = fly(&s);
    assert_eq!(bits(&a.states), bits(&b.states), "same seed, same run");
    assert_eq!(bits(&a.commands), bits(&b.commands));
    let mut other = s.clone();
    other.seed += 1;
    let (c, _, _) = fly(&other);
    assert_ne!(bits(&a.commands), bits(&c.commands), "another seed, other faults");
    let mut quiet = s.clone();
    quiet.noise = Default::default();
    let (q, _, _) = fly(&quiet);
    assert_ne!(bits(&q.states), bits(&a.states), "faults change the flight");
    // Dropped cycles make no command: about 5 % fewer (3000 cycles, generous bounds).
    let dropped = 3000 - a.commands.len() as i64;
    assert!((90..=220).contains(&dropped), "{dropped} of 3000 attitude cycles dropped");
}

#[test]
fn a_delay_moves_the_step_at_which_a_command_takes_effect() {
    // 320 us on every cycle of a 1 ms loop: 4 plant steps (0.1 ms each, rounded up), never late.
    let s = with_noise("[noise.attitude.compute_delay]\ndelay = { fixed = { us = 320 } }\n", 0.5);
    let (rec, _, _) = fly(&s);
    assert_eq!(rec.actuations.len(), 500);
    assert!(rec.actuations.iter().all(|a| a.effect_step == a.source_state_step + 4 && a.latency_ns == 400_000));
    // 1.5 ms on every cycle: the loop falls behind; each release waits for the previous output.
    let s = with_noise("[noise.attitude.compute_delay]\ndelay = { fixed = { us = 1500 } }\n", 0.5);
    let (rec, _, _) = fly(&s);
    let effects: Vec<u64> = rec.actuations.iter().map(|a| a.effect_step).collect();
    assert!(effects.windows(2).all(|w| w[1] - w[0] == 15), "one output every 1.5 ms: {:?}", &effects[..5]);
}

#[test]
fn a_stale_input_reads_the_state_of_n_cycles_ago() {
    let s = with_noise("[noise.attitude.stale_input]\ncycles = 3\nfrom_s = 0.1\n", 0.3);
    let (rec, _, _) = fly(&s);
    // The command computed at cycle n read the state of cycle n - 3.
    let sources: Vec<u64> = rec.commands.iter().map(|c| c.source_state_sim_time_ns / 1_000_000).collect();
    assert_eq!(sources[150], 147);
    assert_eq!(sources[50], 50);
}

fn out_dir(tag: &str) -> std::path::PathBuf {
    fresh_dir(&format!("faults-{tag}"))
}

fn write(dir: &Path, s: &Scenario) -> std::path::PathBuf {
    let p = dir.join("scenario.toml");
    std::fs::write(&p, s.to_toml()).unwrap();
    p
}

#[test]
fn lockstep_with_faults_equals_sim_bit_for_bit() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let s = with_noise(&format!("{MIXED}\n[rig]\nmode = \"lockstep\"\n"), 1.5);
    let dir = out_dir("lockstep");
    let out = rig(&["run", write(&dir, &s).to_str().unwrap(), "--out", dir.join("run").to_str().unwrap()]);
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let log = std::fs::read(dir.join("run").join("run.mcap")).unwrap();
    let states: Vec<PlantState> = rig_recorder::read_topic(&log, &topic::PLANT_STATE).unwrap();
    let commands: Vec<RotorCommand> = rig_recorder::read_topic(&log, &topic::ROTOR_COMMAND).unwrap();
    let (rec, _, _) = fly(&s);
    let zs = |mut s: PlantState| {
        s.header.mono_time_ns = 0;
        s
    };
    let zc = |mut c: RotorCommand| {
        c.source_state_mono_time_ns = 0;
        c
    };
    let commands: Vec<_> = commands.into_iter().map(zc).collect();
    assert_same_bits(
        "rotor commands, lockstep against sim",
        &commands,
        &rec.commands.into_iter().map(zc).collect::<Vec<_>>(),
    );
    let states: Vec<_> = states.into_iter().map(zs).collect();
    assert_same_bits(
        "plant states, lockstep against sim",
        &states,
        &rec.states.into_iter().map(zs).collect::<Vec<_>>(),
    );
    // The noise and its seed are in the log.
    let meta = rig_recorder::read::read(&log).unwrap().metadata;
    let noise = &meta["rig.noise"];
    assert_eq!(noise["seed"], s.seed.to_string());
    assert!(noise["noise"].contains("exponential"), "{noise:?}");
}

#[test]
fn realtime_faults_appear_in_the_timing_topic_and_replay_offline() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // Exponential compute delay (mean 200 us) on half the attitude cycles, a stale state in
    // bursts, and 5 % dropped cycles.
    let noise = r#"
[noise.attitude.compute_delay]
delay = { exponential = { mean_us = 200 } }
pattern = { probability = 0.5 }
[noise.attitude.stale_input]
cycles = 2
pattern = { bursts = { mean_gap_ms = 150, mean_length_ms = 30 } }
[noise.attitude.drop]
pattern = { probability = 0.05 }
"#;
    let s = with_noise(noise, 3.0);
    let dir = out_dir("realtime");
    let out = rig(&["run", write(&dir, &s).to_str().unwrap(), "--out", dir.join("rt").to_str().unwrap()]);
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let log = std::fs::read(dir.join("rt").join("run.mcap")).unwrap();
    let timing: Vec<LoopTiming> = rig_recorder::read_topic(&log, &topic::TIMING.of(Role::Attitude)).unwrap();
    assert!(timing.len() > 2500, "{} attitude cycles", timing.len());

    // What the runtime injected is what the seeded plan says for those cycles, exactly.
    let mut plan = FaultPlan::new(&s.noise.attitude, s.seed, LoopId::Attitude, 1_000_000);
    let mut delays = vec![];
    // (Cycles before the first state arrived had nothing to fly with: no output, no faults.)
    let timing: Vec<LoopTiming> = timing.into_iter().filter(|t| t.input_age_ns[0] != u64::MAX).collect();
    for t in &timing {
        let f = plan.at(t.cycle);
        assert_eq!(t.flags & timing_flags::FAULT_DROPPED != 0, f.dropped, "cycle {}", t.cycle);
        assert_eq!(t.injected_compute_ns, f.compute_delay_ns, "cycle {}", t.cycle);
        assert_eq!(t.stale_cycles, f.stale_cycles, "cycle {}", t.cycle);
        if t.injected_compute_ns > 0 {
            // The delay was really spent inside the cycle.
            assert!(t.compute_ns >= t.injected_compute_ns, "cycle {}: {t:?}", t.cycle);
            delays.push(t.injected_compute_ns as f64 / 1e3);
        }
    }
    // And it has the configured distribution (generous bounds: ~1400 draws of Exp(200 us)).
    let n = timing.iter().filter(|t| t.flags & timing_flags::FAULT_DROPPED == 0).count() as f64;
    let share = delays.len() as f64 / n;
    assert!((0.42..=0.58).contains(&share), "{share} of cycles delayed");
    let mean = delays.iter().sum::<f64>() / delays.len() as f64;
    assert!((160.0..=240.0).contains(&mean), "mean injected delay {mean} us");
    delays.sort_by(f64::total_cmp);
    let median = delays[delays.len() / 2];
    assert!((200.0 * 0.5f64.ln().abs() - median).abs() < 35.0, "median {median} us (Exp: mean ln 2)");
    let summary =
        rig_metrics::Summary::from_json(&std::fs::read_to_string(dir.join("rt").join("summary.json")).unwrap())
            .unwrap();
    let inj = &summary.timing.unwrap().processes["attitude-ctl"].injected;
    assert_eq!(inj.delayed_cycles, delays.len() as u64);
    assert!(inj.dropped_cycles > 0 && inj.stale_cycles > 0, "{inj:?}");

    // Timing replay turns this run into a deterministic case: the same states bit for bit.
    let rt_log = dir.join("rt").join("run.mcap");
    let out = rig(&["sim", "--schedule-from", rt_log.to_str().unwrap(), "--out", dir.join("replay").to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let recorded: Vec<PlantState> = rig_recorder::read_topic(&log, &topic::PLANT_STATE).unwrap();
    let replayed: Vec<PlantState> =
        rig_recorder::read_topic(&std::fs::read(dir.join("replay").join("run.mcap")).unwrap(), &topic::PLANT_STATE)
            .unwrap();
    assert_eq!(recorded.len(), replayed.len());
    for (i, (a, b)) in recorded.iter().zip(&replayed).enumerate() {
        let (mut a, mut b) = (*a, *b);
        a.header.mono_time_ns = 0;
        b.header.mono_time_ns = 0;
        assert_eq!(bits(&[a]), bits(&[b]), "state {i} differs:\n{a:?}\n{b:?}");
    }
}
