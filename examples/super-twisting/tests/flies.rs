//! The plug-in law flies the default scenario, in-process and through its own rig binary.

use std::path::PathBuf;
use std::process::Command;

use rig_contract::scenario::Scenario;

fn scenario_file() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("default-super-twisting.toml")
}

fn fly(s: &Scenario) -> rig_metrics::Summary {
    let mut b = rig_metrics::SummaryBuilder::new(s);
    let outcome = rig_sim::Simulation::new(s).run(&mut b);
    b.finish(&outcome.into())
}

#[test]
fn the_law_flies_the_default_scenario_and_chatters_less_than_the_boundary_layer() {
    super_twisting::register();
    let s = Scenario::load(&scenario_file()).unwrap();
    attitude_ctl::plugin::check(&s).unwrap();
    let st = fly(&s);
    assert!(st.divergence.is_none(), "{:?}", st.divergence);
    assert_eq!(st.attitude_law, "super_twisting");
    let x = &st.axes["x"];
    assert!((x.final_value - 0.5).abs() < 0.1, "x ends at {}", x.final_value);
    // The same flight with chapter 7's boundary-layer law (the default scenario).
    let csmc = fly(&Scenario::from_toml(include_str!("../../../scenarios/default.toml"), "default").unwrap());
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (a, b) = (mean(&st.chattering.rotor_cmd_diff_rms_rpm), mean(&csmc.chattering.rotor_cmd_diff_rms_rpm));
    assert!(a < 0.8 * b, "rotor command first-difference RMS: super-twisting {a:.1} vs ch7 {b:.1} RPM");
}

#[test]
fn bad_parameters_name_the_parameter() {
    super_twisting::register();
    let src = std::fs::read_to_string(scenario_file()).unwrap().replace("k1 = 30.0", "k1 = -30.0");
    let s = Scenario::from_toml(&src, "x").unwrap();
    let e = attitude_ctl::plugin::check(&s).unwrap_err();
    assert!(e.contains("attitude.law.plugin (super_twisting): params.k1: must be > 0"), "{e}");
    let src = std::fs::read_to_string(scenario_file()).unwrap().replace("yaw_k2 = 4.0", "yaw_k2 = 4.0, kk = 1");
    let e = attitude_ctl::plugin::check(&Scenario::from_toml(&src, "x").unwrap()).unwrap_err();
    assert!(e.contains("params.kk: unknown parameter"), "{e}");
}

#[test]
fn its_binary_is_a_whole_rig_and_the_plain_rig_says_what_is_missing() {
    let dir = std::env::temp_dir().join(format!("rig-it-super-twisting-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let bin = env!("CARGO_BIN_EXE_super-twisting-rig");
    let file = scenario_file();
    // Lockstep: the attitude process, started from this binary, builds the plugin law; the run
    // equals the in-process flight.
    let out = Command::new(bin)
        .args(["run", file.to_str().unwrap(), "--mode", "lockstep", "--duration", "2", "--out"])
        .arg(dir.join("lockstep"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let summary =
        rig_metrics::Summary::from_json(&std::fs::read_to_string(dir.join("lockstep").join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary.attitude_law, "super_twisting");
    super_twisting::register();
    let mut s = Scenario::load(&file).unwrap();
    s.duration_s = 2.0;
    let inproc = fly(&s);
    assert_eq!(serde_json::to_string(&summary.axes).unwrap(), serde_json::to_string(&inproc.axes).unwrap());
    // The rig binary (built alongside, in the same target folder) has no such law: a clear error.
    let rig = PathBuf::from(bin).with_file_name("rig");
    if !rig.exists() {
        eprintln!("note: {} not built (run the workspace's tests): the plain-rig check is left out", rig.display());
    } else {
        let out = Command::new(&rig)
            .args(["sim", file.to_str().unwrap(), "--no-log", "--out"])
            .arg(dir.join("plain"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains("no law is registered as `super_twisting`") && !err.contains("panicked"), "{err}");
    }
}
