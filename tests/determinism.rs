//! `rig sim` is deterministic: every state and command bit for bit, the summary byte for byte
//! apart from its wall-clock fields.

use crate::common::*;
use rig_contract::scenario::{Scenario, Varying};

fn noisy() -> Scenario {
    let mut s = preset("default");
    s.duration_s = 3.0;
    s.disturbance.outer.x.varying = Some(Varying::Noise { amplitude: 0.5, bandwidth_hz: 5.0 });
    s.disturbance.inner.pitch.varying = Some(Varying::Noise { amplitude: 0.5, bandwidth_hz: 20.0 });
    s.disturbance.inner.roll.varying = Some(Varying::Sinusoid { amplitude: 0.5, frequency_hz: 2.0, phase_rad: 0.3 });
    s
}

#[test]
fn two_runs_are_bit_identical() {
    let s = noisy();
    let (a, sa, _) = fly(&s);
    let (b, sb, _) = fly(&s);
    assert_eq!(bits(&a.states), bits(&b.states));
    assert_eq!(bits(&a.commands), bits(&b.commands));
    assert_eq!(bits(&a.attitude), bits(&b.attitude));
    assert_eq!(bits(&a.position), bits(&b.position));
    assert_eq!(bits(&a.actuations), bits(&b.actuations));
    assert_eq!(serde_json::to_string(&sa).unwrap(), serde_json::to_string(&sb).unwrap());
}

#[test]
fn the_seed_changes_the_noise_and_only_the_noise() {
    let s = noisy();
    let mut other = s.clone();
    other.seed += 1;
    let (a, _, _) = fly(&s);
    let (b, _, _) = fly(&other);
    assert_ne!(bits(&a.states), bits(&b.states));
    // Without noise the seed changes nothing.
    let mut quiet = preset("default");
    quiet.duration_s = 1.0;
    let mut quiet2 = quiet.clone();
    quiet2.seed = 99;
    assert_eq!(bits(&fly(&quiet).0.states), bits(&fly(&quiet2).0.states));
}

#[test]
fn rig_sim_summary_files_are_byte_equal_apart_from_wall_time() {
    let dir = std::env::temp_dir().join(format!("rig-determinism-{}", std::process::id()));
    let run = |n: &str| {
        let out = dir.join(n);
        let status =
            std::process::Command::new(env!("CARGO_BIN_EXE_rig")).args(["sim", "--out"]).arg(&out).output().unwrap();
        assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
        let mut v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
        assert!(v["wall"]["real_time_factor"].as_f64().unwrap() > 0.0);
        v.as_object_mut().unwrap().remove("wall");
        serde_json::to_string(&v).unwrap()
    };
    assert_eq!(run("a"), run("b"));
    let _ = std::fs::remove_dir_all(&dir);
}
