//! examples/python-attitude: the chapter 7 attitude loop in Python (numpy, iceoryx2's Python
//! bindings) against the Rust it mirrors. The tests make their own virtualenv (cached in the target
//! folder, `target/python-attitude-venv`, rebuilt when requirements.txt changes) and never skip:
//! a machine without python3 or without PyPI fails them.
//!
//! - its ctypes layouts equal the Rust ones, field by field;
//! - its law gives the Rust law's outputs (to 1e-9 relative) on inputs that cover saturation;
//! - in lockstep it flies the default scenario as the rig's own loop does, command for command;
//! - in realtime it flies it as well as the rig's loop (x RMS within 5 %), losing nothing.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

use iceoryx2::prelude::ZeroCopySend;
use rig_contract::msg::*;
use rig_contract::scenario::Scenario;
use rig_contract::topic;
use rig_metrics::Summary;

use crate::common::*;
use crate::rig::ONE_RIG_AT_A_TIME;

fn example_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples").join("python-attitude")
}

fn attitude_py() -> PathBuf {
    example_dir().join("attitude.py")
}

/// The cargo target folder (the rig binary is in `target/<profile>/rig`).
fn target_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_rig")).parent().and_then(Path::parent).expect("target/<profile>/rig").into()
}

fn run_ok(cmd: &mut Command, what: &str) -> std::process::Output {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

static VENV: Mutex<Option<PathBuf>> = Mutex::new(None);

/// The venv's python, with requirements.txt installed: reused when its copy of requirements.txt
/// is the current one and its packages import; else built beside it and renamed into place (a
/// venv whose `bin/python` is the only entry point used moves freely).
pub(crate) fn venv_python() -> PathBuf {
    let mut cached = VENV.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(p) = cached.as_ref() {
        return p.clone();
    }
    let venv = target_dir().join("python-attitude-venv");
    let python = venv.join("bin").join("python");
    let requirements = std::fs::read_to_string(example_dir().join("requirements.txt")).unwrap();
    let usable = |venv: &Path| {
        std::fs::read_to_string(venv.join("requirements.txt")).is_ok_and(|r| r == requirements)
            && Command::new(venv.join("bin").join("python"))
                .args(["-c", "import iceoryx2, numpy"])
                .output()
                .is_ok_and(|o| o.status.success())
    };
    if !usable(&venv) {
        let building = target_dir().join(format!("python-attitude-venv.building-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&building);
        run_ok(Command::new("python3").args(["-m", "venv"]).arg(&building), "python3 -m venv");
        run_ok(
            Command::new(building.join("bin").join("python"))
                .args(["-m", "pip", "install", "--quiet", "--disable-pip-version-check", "-r"])
                .arg(example_dir().join("requirements.txt")),
            "pip install -r examples/python-attitude/requirements.txt",
        );
        std::fs::write(building.join("requirements.txt"), &requirements).unwrap();
        let _ = std::fs::remove_dir_all(&venv);
        std::fs::rename(&building, &venv).unwrap();
        assert!(usable(&venv), "the new venv at {} does not import iceoryx2 and numpy", venv.display());
    }
    *cached = Some(python.clone());
    python
}

/// `{"size", "align", "fields": [[name, offset], ...]}` of one message, under its iceoryx2 type
/// name. The pattern without `..` makes the field list complete: a field added to the struct and
/// not here does not compile.
macro_rules! layout {
    ($t:ident, $name:literal, [$($f:ident),* $(,)?]) => {{
        #[allow(dead_code)]
        fn every_field(x: &$t) {
            let $t { $($f: _),* } = x;
        }
        // SAFETY: reads the derive's constant type name.
        assert_eq!(unsafe { <$t as ZeroCopySend>::type_name() }, $name);
        (
            $name.to_string(),
            serde_json::json!({
                "size": std::mem::size_of::<$t>(),
                "align": std::mem::align_of::<$t>(),
                "fields": [$([stringify!($f), std::mem::offset_of!($t, $f)]),*],
            }),
        )
    }};
}

/// Every message the Python loop speaks, as the Rust compiler lays it out.
fn rust_layouts() -> serde_json::Map<String, serde_json::Value> {
    [
        layout!(Header, "rig::Header", [seq, sim_time_ns, mono_time_ns]),
        layout!(
            PlantState,
            "rig::PlantState",
            [
                header,
                step,
                position_m,
                velocity_m_s,
                euler_rad,
                body_rate_rad_s,
                attitude_wxyz,
                rotor_rpm,
                cmd_seq,
                cmd_effect_step,
                flags,
                _reserved
            ]
        ),
        layout!(
            AttitudeSetpoint,
            "rig::AttitudeSetpoint",
            [header, source_state_seq, euler_ref_rad, euler_rate_ref_rad_s, thrust_vertical_n, flags, _reserved]
        ),
        layout!(
            RotorCommand,
            "rig::RotorCommand",
            [
                header,
                source_state_seq,
                source_state_sim_time_ns,
                source_state_mono_time_ns,
                setpoint_seq,
                wrench_demand,
                rotor_rpm_unclamped,
                rotor_rpm,
                saturated_mask,
                _reserved
            ]
        ),
        layout!(AxisInternals, "rig::AxisInternals", [e, e_dot, s, u, u_applied]),
        layout!(
            AttitudeInternals,
            "rig::AttitudeInternals",
            [header, source_state_seq, roll, pitch, yaw, thrust_n, thrust_applied_n]
        ),
        layout!(RunControl, "rig::RunControl", [header, command, layout_version, t0_mono_ns, t0_utc_ns]),
        layout!(Ready, "rig::Ready", [header, role, layout_version, pid]),
        layout!(
            LoopRelease,
            "rig::LoopRelease",
            [header, answer_seq, state_seq, setpoint_seq, step, input_step, effect_step, flags, role]
        ),
    ]
    .into_iter()
    .collect()
}

fn check_layout(
    python: &Path,
    layouts: &serde_json::Map<String, serde_json::Value>,
    file: &Path,
) -> std::process::Output {
    std::fs::write(file, serde_json::to_string_pretty(layouts).unwrap()).unwrap();
    Command::new(python).arg(attitude_py()).arg("--check-layout").arg(file).output().unwrap()
}

#[test]
fn python_message_layouts_equal_the_rust_ones() {
    let python = venv_python();
    let dir = fresh_dir("py-layout");
    let layouts = rust_layouts();
    let out = check_layout(&python, &layouts, &dir.join("layouts.json"));
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    // The check does look: one offset, one size, one missing type each fail it.
    let mut moved = layouts.clone();
    moved["rig::RotorCommand"]["fields"][5][1] = serde_json::json!(64);
    let mut resized = layouts.clone();
    resized["rig::LoopRelease"]["size"] = serde_json::json!(88);
    let mut missing = layouts.clone();
    missing.remove("rig::Ready");
    for (what, bad) in [("a moved field", moved), ("a resized struct", resized), ("a missing type", missing)] {
        let out = check_layout(&python, &bad, &dir.join("bad.json"));
        assert!(!out.status.success(), "{what} passed the layout check");
        assert!(String::from_utf8_lossy(&out.stderr).contains("layout mismatch"), "{what}: {out:?}");
    }
}

/// `|a - b| <= 1e-9 max(|a|, |b|)`, or within `1e-12` absolute (u near zero: a relative bound
/// means nothing at 1e-300).
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs()) || (a - b).abs() <= 1e-12
}

fn rel_diff(a: f64, b: f64) -> f64 {
    if a == b { 0.0 } else { (a - b).abs() / a.abs().max(b.abs()) }
}

/// The Rust law and the Python law on the same inputs: a grid through the saturation corners and
/// the boundary layer, with both error-rate variants.
#[test]
fn python_law_equals_the_rust_law_on_the_same_inputs() {
    let python = venv_python();
    let dir = fresh_dir("py-law");
    let mut inputs = vec![];
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut rnd = |scale: f64| {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        ((seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * scale
    };
    for i in 0..400 {
        // Small errors (inside the boundary layer), large ones (rotors at both bounds), big tilts.
        let scale = [0.005, 0.05, 0.5, 1.4][i % 4];
        let state = PlantState {
            euler_rad: [rnd(scale), rnd(scale), rnd(3.0)],
            body_rate_rad_s: [rnd(4.0 * scale), rnd(4.0 * scale), rnd(2.0)],
            ..Default::default()
        };
        let sp = AttitudeSetpoint {
            euler_ref_rad: [rnd(scale), rnd(scale), rnd(1.0)],
            euler_rate_ref_rad_s: [rnd(1.0), rnd(1.0), rnd(1.0)],
            thrust_vertical_n: [9.81, 0.0, 25.0, 5.0][(i / 4) % 4] + rnd(2.0).abs(),
            ..Default::default()
        };
        inputs.push((state, sp));
    }
    let mut saturated = 0;
    for error_rate in ["body_rate", "rate_error"] {
        let src = std::fs::read_to_string(scenario_path("default")).unwrap();
        let src = src.replace("[attitude]\n", &format!("[attitude]\nerror_rate = \"{error_rate}\"\n"));
        let file = dir.join(format!("{error_rate}.toml"));
        std::fs::write(&file, &src).unwrap();
        let s = Scenario::load(&file).unwrap();
        let json: Vec<_> = inputs
            .iter()
            .map(|(x, p)| {
                serde_json::json!({
                    "euler_rad": x.euler_rad, "body_rate_rad_s": x.body_rate_rad_s,
                    "euler_ref_rad": p.euler_ref_rad, "euler_rate_ref_rad_s": p.euler_rate_ref_rad_s,
                    "thrust_vertical_n": p.thrust_vertical_n,
                })
            })
            .collect();
        let (inp, outp) = (dir.join("in.json"), dir.join("out.json"));
        std::fs::write(&inp, serde_json::to_string(&json).unwrap()).unwrap();
        run_ok(Command::new(&python).arg(example_dir().join("law.py")).arg(&file).arg(&inp).arg(&outp), "law.py");
        let py: Vec<serde_json::Value> = serde_json::from_str(&std::fs::read_to_string(&outp).unwrap()).unwrap();
        assert_eq!(py.len(), inputs.len());
        let mut law = attitude_ctl::AttitudeController::try_new(&s).unwrap();
        let mut worst = 0.0f64;
        for (i, ((x, p), o)) in inputs.iter().zip(&py).enumerate() {
            let r = law.update(x, p, 1e-3);
            let f = |k: &str, j: usize| o[k][j].as_f64().unwrap();
            let internals = |j: usize| r.internals[j];
            let mut pairs = vec![];
            for j in 0..4 {
                pairs.push(("wrench_demand", r.wrench_demand[j], f("wrench_demand", j)));
                pairs.push(("rotor_rpm_unclamped", r.rotor_rpm_unclamped[j], f("rotor_rpm_unclamped", j)));
                pairs.push(("rotor_rpm", r.rotor_rpm[j], f("rotor_rpm", j)));
            }
            for j in 0..3 {
                pairs.push(("e", internals(j).e, f("e", j)));
                pairs.push(("e_dot", internals(j).e_dot, f("e_dot", j)));
                pairs.push(("s", internals(j).s, f("s", j)));
                pairs.push(("u", internals(j).u, f("u", j)));
                pairs.push(("u_applied", internals(j).u_applied, f("u_applied", j)));
            }
            pairs.push(("thrust_n", r.thrust_n, o["thrust_n"].as_f64().unwrap()));
            pairs.push(("thrust_applied_n", r.thrust_applied_n, o["thrust_applied_n"].as_f64().unwrap()));
            for (name, a, b) in pairs {
                assert!(close(a, b), "{error_rate} input {i}: {name} Rust {a} Python {b}");
                worst = worst.max(rel_diff(a, b));
            }
            assert_eq!(o["saturated_mask"].as_u64().unwrap(), r.saturated_mask as u64, "{error_rate} input {i}");
            saturated += (r.saturated_mask != 0) as usize;
        }
        eprintln!("law.py ({error_rate}): {} inputs, largest relative difference {worst:e}", inputs.len());
    }
    // The grid reached the clamp (both bounds) on a good share of its inputs.
    assert!(saturated > 100, "only {saturated} inputs saturated a rotor");
}

fn summary(dir: &Path) -> Summary {
    Summary::from_json(&std::fs::read_to_string(dir.join("summary.json")).expect("summary.json")).expect("a summary")
}

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rig-it-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `rig run scenarios/default.toml ARGS... --out DIR`, which must succeed; DIR.
fn rig_run(tag: &str, args: &[&str], external: Option<&Path>) -> PathBuf {
    let dir = out_dir(tag);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_rig"));
    cmd.arg("run").arg(scenario_path("default")).args(args).arg("--out").arg(&dir);
    if let Some(python) = external {
        // --external-cmd takes the rest of the command line.
        cmd.args(["--external", "attitude", "--external-cmd"]).arg(python).arg(attitude_py());
    }
    let out = run_ok(&mut cmd, &format!("rig run {tag}"));
    if external.is_some() {
        let log = std::fs::read_to_string(dir.join("external-attitude.log")).unwrap_or_default();
        eprintln!("{tag}: external-attitude.log:\n{log}");
    }
    let _ = out;
    dir
}

fn x_rms(dir: &Path) -> f64 {
    summary(dir).axes["x"].rms_error
}

#[test]
fn python_loop_flies_lockstep_as_the_rust_law_command_for_command() {
    let python = venv_python();
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = rig_run("py-lockstep", &["--mode", "lockstep"], Some(&python));
    let builtin = rig_run("py-lockstep-builtin", &["--mode", "lockstep"], None);

    // Every command against the Rust law on the state and setpoint it names.
    let s = Scenario::load(&dir.join("scenario.toml")).unwrap();
    let log = std::fs::read(dir.join("run.mcap")).unwrap();
    let states: std::collections::HashMap<u64, PlantState> =
        rig_recorder::read_topic(&log, &topic::PLANT_STATE).unwrap().into_iter().map(|x| (x.header.seq, x)).collect();
    let setpoints: std::collections::HashMap<u64, AttitudeSetpoint> =
        rig_recorder::read_topic(&log, &topic::ATTITUDE_SETPOINT)
            .unwrap()
            .into_iter()
            .map(|p| (p.header.seq, p))
            .collect();
    let mut commands: Vec<RotorCommand> = rig_recorder::read_topic(&log, &topic::ROTOR_COMMAND).unwrap();
    commands.sort_by_key(|c| c.header.seq);
    let n = s.nominal_or_thesis();
    let hover = AttitudeSetpoint {
        header: Header { seq: NO_SEQ, ..Default::default() },
        source_state_seq: NO_SEQ,
        thrust_vertical_n: n.mass_kg * n.gravity_m_s2,
        ..Default::default()
    };
    let dt_s = s.timing().attitude_period_ns as f64 * 1e-9;
    let mut law = attitude_ctl::AttitudeController::try_new(&s).unwrap();
    let (mut worst, mut saturated, mut from_setpoints) = (0.0f64, 0, 0);
    for (i, c) in commands.iter().enumerate() {
        assert_eq!(c.header.seq, i as u64, "commands are numbered from 0 without gaps");
        let x =
            states.get(&c.source_state_seq).unwrap_or_else(|| panic!("command {i}: no state {}", c.source_state_seq));
        let sp = if c.setpoint_seq == NO_SEQ {
            &hover
        } else {
            from_setpoints += 1;
            setpoints.get(&c.setpoint_seq).unwrap_or_else(|| panic!("command {i}: no setpoint {}", c.setpoint_seq))
        };
        let r = law.update(x, sp, dt_s);
        for j in 0..4 {
            for (name, a, b) in [
                ("rotor_rpm", r.rotor_rpm[j], c.rotor_rpm[j]),
                ("rotor_rpm_unclamped", r.rotor_rpm_unclamped[j], c.rotor_rpm_unclamped[j]),
                ("wrench_demand", r.wrench_demand[j], c.wrench_demand[j]),
            ] {
                assert!(close(a, b), "command {i}: {name}[{j}] Rust {a} Python {b}");
                worst = worst.max(rel_diff(a, b));
            }
        }
        assert_eq!(r.saturated_mask, c.saturated_mask, "command {i}");
        saturated += (c.saturated_mask != 0) as usize;
    }
    let t = s.timing();
    let expected = t.duration_ns / t.attitude_period_ns;
    assert!(commands.len() as u64 >= expected, "{} commands, {expected} releases expected", commands.len());
    assert!(from_setpoints > commands.len() / 2 && saturated > 0, "{from_setpoints} {saturated}");
    eprintln!(
        "lockstep: {} commands ({from_setpoints} on setpoints, {saturated} saturated), largest relative difference {worst:e}",
        commands.len()
    );

    // And the flight is the rig's own.
    let (py, rs) = (x_rms(&dir), x_rms(&builtin));
    eprintln!("lockstep x RMS: Python {py} built-in {rs} ({:+.4} %)", (py / rs - 1.0) * 100.0);
    assert!((py - rs).abs() <= 0.01 * rs, "x RMS {py} against the built-in loop's {rs}");
    assert!(summary(&dir).divergence.is_none());
}

#[test]
fn python_loop_flies_realtime_as_well_as_the_rig_loop() {
    let python = venv_python();
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // Started by the rig (--external-cmd): on the attitude loop's core and priority, as its own.
    let dir = rig_run("py-realtime", &["--duration", "5"], Some(&python));
    let builtin = rig_run("py-realtime-builtin", &["--duration", "5"], None);
    let (py, rs) = (summary(&dir), summary(&builtin));
    let (px, rx) = (py.axes["x"].rms_error, rs.axes["x"].rms_error);
    eprintln!("realtime x RMS: Python {px} built-in {rx} ({:+.2} %)", (px / rx - 1.0) * 100.0);
    assert!((px - rx).abs() <= 0.05 * rx, "x RMS {px} against the built-in loop's {rx}");
    let t = py.timing.expect("a realtime run's timing");
    assert_eq!(t.messages_lost_total, 0, "{:?}", t.messages_lost);
    eprintln!("realtime: sensor-to-actuator {:?}", t.sensor_to_actuator);
    // The summary says who flew the loop, and times its commands as the rig sees them.
    let c = t.attitude_commands.as_ref().expect("the attitude loop's command timing");
    assert!(c.by.starts_with("external: ") && c.by.contains("attitude.py"), "{}", c.by);
    assert!(c.response.count > 4500 && c.deadline_us.is_some(), "{c:?}");
    eprintln!("realtime: state to command {:?}, {} late", c.response, c.deadline_misses);
    // Commands that took effect (a late one is superseded before it does): most of 5000.
    assert!(t.sensor_to_actuator.count > 2500, "{:?}", t.sensor_to_actuator);
    assert!(py.divergence.is_none());
    let commands: Vec<RotorCommand> =
        rig_recorder::read_topic(&std::fs::read(dir.join("run.mcap")).unwrap(), &topic::ROTOR_COMMAND).unwrap();
    assert!(commands.len() > 4500, "{} commands in 5 s", commands.len());
}
