//! Bad scenarios give an error that names the file, the line and the field; never a panic.

use rig_contract::scenario::Scenario;

const GOOD: &str = include_str!("../scenarios/default.toml");

fn err(src: &str) -> String {
    Scenario::from_toml(src, "bad.toml").expect_err("should be rejected").to_string()
}

fn line_of(src: &str, needle: &str) -> usize {
    src.lines().position(|l| l.contains(needle)).expect("needle") + 1
}

#[test]
fn the_default_scenario_is_valid() {
    Scenario::from_toml(GOOD, "default.toml").unwrap();
}

#[test]
fn unknown_field_names_its_line() {
    let src = GOOD.replace("mass_kg = 1.5\n", "mass_kg = 1.5\nmas_kg = 1.5\n");
    let e = err(&src);
    assert!(e.starts_with(&format!("bad.toml:{}:", line_of(&src, "mas_kg"))), "{e}");
    assert!(e.contains("unknown field `mas_kg`"), "{e}");
}

#[test]
fn wrong_type_names_its_line() {
    let src = GOOD.replace("arm_m = 0.2\n", "arm_m = \"0.2\"\n");
    let e = err(&src);
    assert!(e.starts_with(&format!("bad.toml:{}:", line_of(&src, "arm_m = \"0.2\""))), "{e}");
}

#[test]
fn negative_mass_names_field_and_line() {
    let src = GOOD.replace("mass_kg = 1.5", "mass_kg = -1.5");
    let e = err(&src);
    assert_eq!(
        e,
        format!("bad.toml:{}: plant.quadrotor.mass_kg: must be > 0 (got -1.5)", line_of(&src, "mass_kg = -1.5"))
    );
}

#[test]
fn eps_must_be_positive() {
    let src = GOOD.replace(
        "pitch = { a = 6.0, k1 = 10.0, k2 = 2.4, eps = 0.1 }",
        "pitch = { a = 6.0, k1 = 10.0, k2 = 2.4, eps = 0.0 }",
    );
    let e = err(&src);
    assert!(e.contains(&format!(":{}: attitude.law.ch7.pitch.eps: must be > 0", line_of(&src, "eps = 0.0"))), "{e}");
}

#[test]
fn rate_must_be_a_whole_number_of_plant_periods() {
    let src = GOOD.replace("rate_hz = 100\n", "rate_hz = 400\n");
    let e = err(&src);
    assert!(e.contains("position.rate_hz") && e.contains("whole number of plant periods"), "{e}");
    let src = GOOD.replace("step_ns = 100_000", "step_ns = 300_000");
    let e = err(&src);
    assert!(e.contains("rate_hz") && e.contains("whole number of plant steps"), "{e}");
}

#[test]
fn a_missing_axis_is_named() {
    let src = GOOD.replace("yaw = { a = 6.0, k1 = 1.0, k2 = 0.54, eps = 0.1 }\n", "");
    let e = err(&src);
    assert!(e.contains("attitude.law.ch7") && e.contains("`yaw`"), "{e}");
}

#[test]
fn every_problem_is_listed() {
    let src = GOOD.replace("mass_kg = 1.5", "mass_kg = -1.5").replace("arm_m = 0.2", "arm_m = 0.0");
    let e = err(&src);
    assert!(e.contains("mass_kg") && e.contains("also plant.quadrotor.arm_m"), "{e}");
}

#[test]
fn the_binary_reports_without_a_panic() {
    let dir = std::env::temp_dir().join(format!("rig-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, GOOD.replace("duration_s = 10.0", "duration_s = -1.0")).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rig"))
        .arg("sim")
        .arg(&path)
        .arg("--out")
        .arg(dir.join("run"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.starts_with("rig: ") && stderr.contains("bad.toml:") && stderr.contains("duration_s"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let missing =
        std::process::Command::new(env!("CARGO_BIN_EXE_rig")).args(["sim", "/nonexistent/x.toml"]).output().unwrap();
    assert_eq!(missing.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("cannot read the scenario"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Hostile values (huge, negative, NaN, infinite, beyond what an integer holds) in the fields that
/// become counts, sizes, loops, nanoseconds or timeouts: each is refused, naming its field, and
/// nothing panics or aborts on the way.
#[test]
fn hostile_values_are_refused_naming_their_field() {
    let huge = i64::MAX.to_string();
    // (what to append to the default scenario, or a replacement in it; the field named)
    let appended: Vec<(String, &str)> = vec![
        (format!("[rig]\nwatchdog_ms = {huge}\n"), "rig.watchdog_ms"),
        (format!("[rig]\nstartup_timeout_ms = {huge}\n"), "rig.startup_timeout_ms"),
        ("[rig]\nstartup_timeout_ms = -1\n".into(), "startup_timeout_ms"),
        ("[rig]\ncpu_dma_latency_us = 4294967296\n".into(), "cpu_dma_latency_us"),
        (format!("[rig.attitude]\ndeadline_us = {huge}\n"), "rig.attitude.deadline_us"),
        (format!("[rig.position]\nphase_us = {huge}\n"), "rig.position.phase_us"),
        (format!("[rig.plant]\nwake = {{ hybrid = {{ spin_us = {huge} }} }}\n"), "rig.plant.wake.hybrid.spin_us"),
        ("[rig.recorder]\npriority = 300\n".into(), "priority"),
        (format!("[remote]\nlink_timeout_ms = {huge}\n"), "remote.link_timeout_ms"),
        (format!("[remote]\njoin_timeout_s = {huge}\n"), "remote.join_timeout_s"),
        ("[noise.attitude.stale_input]\ncycles = 4294967295\n".into(), "noise.attitude.stale_input.cycles"),
        ("[noise.attitude.stale_input]\ncycles = 4294967296\n".into(), "cycles"),
        (
            "[noise.attitude.compute_delay]\ndelay = { fixed = { us = 100 } }\nmax_us = inf\n".into(),
            "noise.attitude.compute_delay.max_us",
        ),
        (
            "[noise.attitude.compute_delay]\ndelay = { exponential = { mean_us = nan } }\n".into(),
            "noise.attitude.compute_delay.delay.exponential.mean_us",
        ),
        (format!("[[noise.cpu]]\ncore = 0\nduty = 0.5\nburst_ms = 1\nmemory_kib = {huge}\n"), "noise.cpu.0.memory_kib"),
        ("[[noise.cpu]]\ncore = 0\nduty = nan\nburst_ms = 1\n".into(), "noise.cpu.0.duty"),
        ("[[noise.cpu]]\ncore = 0\nduty = 0.5\nburst_ms = inf\n".into(), "noise.cpu.0.burst_ms"),
        ("[[noise.cpu]]\ncore = 0\nduty = 0.5\nburst_ms = 1e300\n".into(), "noise.cpu.0.burst_ms"),
        ("[[noise.cpu]]\ncore = -1\nduty = 0.5\nburst_ms = 1\n".into(), "core"),
        ("[sensors.imu]\nrate_hz = 4294967295\n".into(), "sensors.imu.rate_hz"),
        ("[[events]]\nat_s = inf\ngust = { peak_m_s2 = [1.0, 0.0, 0.0], duration_s = 0.1 }\n".into(), "events.0.at_s"),
        (
            "[[events]]\nat_s = 1e300\ngust = { peak_m_s2 = [1.0, 0.0, 0.0], duration_s = 0.1 }\n".into(),
            "events.0.at_s",
        ),
    ];
    let replaced: Vec<(&str, String, &str)> = vec![
        ("duration_s = 10.0", "duration_s = 1e12".into(), "duration_s"),
        ("duration_s = 10.0", "duration_s = 1e300".into(), "duration_s"),
        ("duration_s = 10.0", "duration_s = 1000000.1".into(), "duration_s"),
        ("duration_s = 10.0", "duration_s = inf".into(), "duration_s"),
        ("duration_s = 10.0", "duration_s = -inf".into(), "duration_s"),
        ("duration_s = 10.0", "duration_s = nan".into(), "duration_s"),
        ("duration_s = 10.0", "duration_s = -1.0".into(), "duration_s"),
        ("duration_s = 10.0", "duration_s = 1e-300".into(), "duration_s"),
        ("seed = 1", "seed = -1".into(), "seed"),
        ("step_ns = 100_000", "step_ns = 0".into(), "step_ns"),
        ("step_ns = 100_000", format!("step_ns = {huge}"), "plant steps (9223372036854775807 ns)"),
        ("step_ns = 100_000", "step_ns = -5".into(), "step_ns"),
        ("[attitude]\nrate_hz = 1000", "[attitude]\nrate_hz = 4294967295".into(), "attitude.rate_hz"),
        ("[attitude]\nrate_hz = 1000", "[attitude]\nrate_hz = 0".into(), "attitude.rate_hz"),
        ("[position]\nrate_hz = 100", "[position]\nrate_hz = 4294967296".into(), "rate_hz"),
        ("at_s = 1.0", "at_s = nan".into(), "reference.step.at_s"),
        ("mass_kg = 1.5", "mass_kg = 1e309".into(), "mass_kg"),
        ("mass_kg = 1.5", "mass_kg = inf".into(), "plant.quadrotor.mass_kg"),
    ];
    let mut cases: Vec<(String, &str)> =
        appended.into_iter().map(|(extra, field)| (format!("{GOOD}\n{extra}"), field)).collect();
    for (from, to, field) in replaced {
        assert!(GOOD.contains(from), "{from}");
        cases.push((GOOD.replacen(from, &to, 1), field));
    }
    for (src, field) in &cases {
        let got = std::panic::catch_unwind(|| Scenario::from_toml(src, "bad.toml"));
        let e = match got {
            Err(_) => panic!("{field}: panicked"),
            Ok(Ok(_)) => panic!("{field}: accepted"),
            Ok(Err(e)) => e.to_string(),
        };
        assert!(e.starts_with("bad.toml") && e.contains(field), "{field}: {e}");
    }
}

#[test]
fn an_overlong_duration_says_the_limit_not_a_sign() {
    let e = err(&GOOD.replace("duration_s = 10.0", "duration_s = 1e12"));
    assert!(e.contains("duration_s: at most 1e6 s") && !e.contains("> 0"), "{e}");
    // The longest run allowed is valid (and a whole number of steps).
    Scenario::from_toml(&GOOD.replace("duration_s = 10.0", "duration_s = 1e6"), "ok.toml").unwrap();
}

#[test]
fn hostile_command_line_numbers_are_refused_by_the_binary() {
    let dir = crate::common::fresh_dir("hostile-cli");
    let out = dir.join("run");
    let o = out.to_str().unwrap();
    // (arguments, what the error names)
    let cases: [(&[&str], &str); 9] = [
        (&["sim", "--duration", "1e12", "--out", o], "duration_s"),
        (&["sim", "--duration", "NaN", "--out", o], "duration_s"),
        (&["sim", "--duration", "inf", "--out", o], "duration_s"),
        (&["sim", "--duration=-1", "--out", o], "duration_s"),
        (&["run", "--duration", "1e12", "--out", o], "duration_s"),
        (&["run", "--external-timeout", "1e300", "--out", o], "--external-timeout"),
        (&["run", "--external-timeout", "NaN", "--out", o], "--external-timeout"),
        (&["run", "--baseline", "--baseline-seconds", "1e15", "--out", o], "--baseline-seconds"),
        (&["baseline", "--seconds", "inf"], "--seconds"),
    ];
    for (args, names) in cases {
        let r = crate::common::rig(args);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(names) && !stderr.contains("panicked"), "{args:?}: {stderr}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_reports_every_file_and_fails_if_any_does() {
    let dir = crate::common::fresh_dir("check-many");
    let good = dir.join("good.toml");
    let bad1 = dir.join("bad1.toml");
    let bad2 = dir.join("bad2.toml");
    let good2 = dir.join("good2.toml");
    std::fs::write(&good, GOOD).unwrap();
    std::fs::write(&good2, GOOD).unwrap();
    std::fs::write(&bad1, GOOD.replace("mass_kg = 1.5", "mass_kg = -1.5")).unwrap();
    std::fs::write(&bad2, GOOD.replace("duration_s = 10.0", "duration_s = nan")).unwrap();
    let paths: Vec<&str> = [&good, &bad1, &bad2, &good2].iter().map(|p| p.to_str().unwrap()).collect();
    let r = crate::common::rig(&[&["check"], paths.as_slice()].concat());
    let (stdout, stderr) = (String::from_utf8_lossy(&r.stdout), String::from_utf8_lossy(&r.stderr));
    assert_eq!(r.status.code(), Some(2), "{stdout}{stderr}");
    assert!(stdout.contains(&format!("{}: ok", paths[0])) && stdout.contains(&format!("{}: ok", paths[3])), "{stdout}");
    assert!(stderr.contains("bad1.toml") && stderr.contains("mass_kg"), "{stderr}");
    assert!(stderr.contains("bad2.toml") && stderr.contains("duration_s"), "{stderr}");
    assert!(stderr.contains("2 of 4 files failed"), "{stderr}");
    // All good: exit 0.
    let r = crate::common::rig(&["check", paths[0], paths[3]]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_warns_of_a_core_this_machine_lacks_as_a_run_would() {
    let dir = crate::common::fresh_dir("check-core");
    let path = dir.join("core99.toml");
    std::fs::write(&path, format!("{GOOD}\n[rig.attitude]\ncore = 99\n")).unwrap();
    let r = crate::common::rig(&["check", path.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    let online = rig_runtime::rt::online_cores();
    let runtime_text = rig_runtime::rt::missing_core(99, online).unwrap();
    assert!(stderr.contains(&format!("warning: {}: rig.attitude.core: {runtime_text}", path.display())), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_refuses_a_peers_file_the_run_would_refuse() {
    // Regression: `rig check` passed an empty, loose or binary peers file that `rig run --remote`
    // then refused.
    let dir = crate::common::fresh_dir("check-peers");
    let cases: [(&str, &[u8], u32, bool); 4] = [
        ("empty", b"", 0o600, false),
        ("binary", &[0xff, 0xfe, 0x00, 0x13], 0o600, false),
        ("loose", b"fc:wind-in-the-rotors\n", 0o644, false),
        ("good", b"fc:wind-in-the-rotors\n", 0o600, true),
    ];
    for (name, text, mode, ok) in cases {
        let peers = dir.join(format!("peers-{name}"));
        std::fs::write(&peers, text).unwrap();
        std::fs::set_permissions(&peers, std::os::unix::fs::PermissionsExt::from_mode(mode)).unwrap();
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, format!("{GOOD}\n[remote]\npeers_file = \"{}\"\n", peers.display())).unwrap();
        let r = crate::common::rig(&["check", path.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.success(), ok, "{name}: {stderr}");
        if !ok {
            assert!(stderr.contains("peers") && !stderr.contains("panicked"), "{name}: {stderr}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_log_section_names_a_bad_topic_rate_or_field() {
    let with = |log: &str| format!("{GOOD}\n[log]\n{log}\n");
    let e = err(&with("topic_max_rate_hz = { \"plant/stat\" = 100 }"));
    assert!(e.contains("log.topic_max_rate_hz.\"plant/stat\": no recorded topic is called `plant/stat`"), "{e}");
    assert!(e.contains("plant/state"), "lists the topics: {e}");
    let e = err(&with("topic_max_rate_hz = { \"timing/nobody\" = 100 }"));
    assert!(e.contains("no recorded topic is called `timing/nobody`"), "{e}");
    let e = err(&with("topic_max_rate_hz = { \"run/control\" = 100 }"));
    assert!(e.contains("`run/control` is the run's plumbing"), "{e}");
    let e = err(&with("topic_max_rate_hz = { \"run/events\" = 100 }"));
    assert!(e.contains("events are never thinned"), "{e}");
    for bad in ["0", "-5", "nan", "-inf", "2e6"] {
        let e = err(&with(&format!("max_rate_hz = {bad}")));
        assert!(e.contains("log.max_rate_hz: must be within (0, 1000000] Hz"), "{bad}: {e}");
        let e = err(&with(&format!("topic_max_rate_hz = {{ \"timing/plant\" = {bad} }}")));
        assert!(e.contains("log.topic_max_rate_hz.\"timing/plant\": must be within"), "{bad}: {e}");
    }
    let e = err(&with("floats = \"f16\""));
    assert!(e.contains("unknown variant `f16`"), "{e}");
    let e = err(&with("max_rate = 100"));
    assert!(e.contains("unknown field `max_rate`"), "{e}");
}

#[test]
fn a_log_section_survives_the_scenario_as_run_and_is_absent_by_default() {
    let s = Scenario::from_toml(GOOD, "default.toml").unwrap();
    assert!(!s.to_toml().contains("[log"), "the default keeps the file as it was");
    let src = format!(
        "{GOOD}\n[log]\nfloats = \"f32\"\nmax_rate_hz = 200\ntopic_max_rate_hz = {{ \"timing/attitude-ctl\" = 1000 }}\n"
    );
    let s = Scenario::from_toml(&src, "soak.toml").unwrap();
    let back = Scenario::from_toml(&s.to_toml(), "as run").unwrap();
    assert_eq!(back.log, s.log);
    assert_eq!(s.log.max_rate_of("/plant/state"), Some(200.0));
    assert_eq!(s.log.max_rate_of("timing/attitude-ctl"), Some(1000.0), "a topic's own rate wins");
    assert_eq!(s.log.max_rate_of("run/events"), None, "events are never thinned");
    assert_eq!(s.log.interval_ns("plant/state"), Some(5_000_000));
    let src = format!("{GOOD}\n[log]\nmax_rate_hz = 100\ntopic_max_rate_hz = {{ \"timing/plant\" = inf }}\n");
    let s = Scenario::from_toml(&src, "jitter-soak.toml").unwrap();
    assert_eq!((s.log.max_rate_of("timing/plant"), s.log.max_rate_of("plant/state")), (None, Some(100.0)));
    assert!(s.log.thins() && s.log.reduces());
    assert_eq!(Scenario::from_toml(&s.to_toml(), "as run").unwrap().log, s.log, "inf survives the scenario as run");
}

#[test]
fn thousands_of_problems_are_a_screenful_not_megabytes() {
    let mut src = format!("{GOOD}\n[log.topic_max_rate_hz]\n");
    for i in 0..5_000 {
        src += &format!("\"nothing/{i}\" = 1\n");
    }
    let e = err(&src);
    assert!(e.lines().count() <= 25 && e.len() < 20_000, "{} lines, {} bytes", e.lines().count(), e.len());
    assert!(e.contains("nothing/0") && e.ends_with("and 4979 more problems"), "{}", &e[e.len() - 200..]);
}
