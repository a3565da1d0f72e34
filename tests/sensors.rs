//! `[sensors]`: sensor models, the complementary filter, sensor faults; and `controller` events
//! (gain changes and bumpless switches of law) on the timeline.

use rig_contract::msg::*;
use rig_contract::scenario::Scenario;
use rig_contract::topic;

use crate::common::*;
use crate::rig::ONE_RIG_AT_A_TIME;

fn scenario(name: &str, extra: &str, duration_s: f64) -> Scenario {
    let src = format!("{}\n{extra}", std::fs::read_to_string(scenario_path(name)).unwrap());
    let mut s = Scenario::from_toml(&src, name).unwrap_or_else(|e| panic!("{e}"));
    s.duration_s = duration_s;
    s
}

fn at_s(h: &Header) -> f64 {
    h.sim_time_ns as f64 * 1e-9
}

#[test]
fn sensor_noise_is_reproducible_from_its_seed_and_has_its_size() {
    let s = scenario("sensors-mocap", "", 3.0);
    let (a, _, _) = fly(&s);
    let (b, _, _) = fly(&s);
    assert_eq!(bits(&a.imu), bits(&b.imu));
    assert_eq!(bits(&a.fixes), bits(&b.fixes));
    assert_eq!(bits(&a.states), bits(&b.states));
    let mut other = s.clone();
    other.sensors.as_mut().unwrap().seed = Some(8);
    let (c, _, _) = fly(&other);
    assert_ne!(bits(&a.imu), bits(&c.imu));
    assert_ne!(bits(&a.states), bits(&c.states), "other noise, other flight");
    assert_eq!(a.imu.len(), 3000, "1 kHz for 3 s");
    assert_eq!(a.fixes.len(), 300, "100 Hz for 3 s");
    // Gyro minus the true rate at the measured step: successive differences cancel the slowly
    // walking bias and leave sqrt(2) times the white noise (0.003 rad/s).
    let truth: std::collections::HashMap<u64, [f64; 3]> =
        a.states.iter().map(|s| (s.step, s.body_rate_rad_s)).collect();
    let resid: Vec<f64> = a.imu.iter().map(|m| m.gyro_rad_s[0] - truth[&m.measured_step][0]).collect();
    let d: Vec<f64> = resid.windows(2).map(|w| w[1] - w[0]).collect();
    let std = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt() / 2f64.sqrt();
    assert!((std - 0.003).abs() < 0.0003, "gyro noise {std}");
    // The bias (0.004 rad/s at start on p) is in the mean residual.
    let mean = resid.iter().sum::<f64>() / resid.len() as f64;
    assert!((mean - 0.004).abs() < 0.002, "gyro bias {mean}");
}

#[test]
fn every_sample_arrives_its_latency_after_it_was_measured() {
    let (rec, _, _) = fly(&scenario("sensors-mocap", "", 1.0));
    let step_ns = 100_000;
    assert!(rec.imu.iter().all(|m| m.header.sim_time_ns == m.measured_step * step_ns + 500_000));
    assert!(rec.fixes.iter().all(|m| m.header.sim_time_ns == m.measured_step * step_ns + 5_000_000));
    assert!(rec.fixes.iter().all(|m| m.flags & sensor_flags::HAS_HEADING != 0), "motion capture gives heading");
    // The estimate carries its true state's header: the loops' sequence numbers are the same.
    assert_eq!(rec.estimates.len(), rec.states.len());
    assert!(
        rec.estimates
            .iter()
            .zip(&rec.states)
            .all(|(e, s)| e.header == s.header && e.flags & state_flags::ESTIMATED != 0)
    );
}

#[test]
fn the_complementary_filter_closes_the_loop_on_noisy_sensors() {
    let (_, truth_fed, _) = fly(&preset("default"));
    let (_, mocap, _) = fly(&preset("sensors-mocap"));
    assert!(mocap.divergence.is_none());
    let e = mocap.estimation.as_ref().expect("an estimation section");
    assert!(e.attitude_max_rad.iter().all(|a| *a < 0.02), "attitude error {:?}", e.attitude_max_rad);
    assert!(e.position_rms_m.iter().all(|p| *p < 0.01), "position error {:?}", e.position_rms_m);
    let rms = |s: &rig_metrics::Summary| s.axes["x"].rms_error;
    assert!((rms(&mocap) - rms(&truth_fed)).abs() < 0.03, "x rms {} vs {} on the truth", rms(&mocap), rms(&truth_fed));
    // Noise costs chattering.
    assert!(
        mocap.chattering.rotor_cmd_diff_rms_rpm.iter().sum::<f64>()
            > truth_fed.chattering.rotor_cmd_diff_rms_rpm.iter().sum::<f64>()
    );
    // GPS is much coarser, and a plain IMU-only filter pulls toward level while accelerating.
    let (_, gps, _) = fly(&preset("sensors-gps"));
    let g = gps.estimation.as_ref().unwrap();
    assert!(g.position_rms_m[0] > 5.0 * e.position_rms_m[0], "{:?} vs {:?}", g.position_rms_m, e.position_rms_m);
}

#[test]
fn sensors_that_do_not_feed_the_loops_change_nothing_but_the_log() {
    let (plain, _, _) = fly(&preset("default"));
    let (logged, summary, _) = fly(&scenario("sensors-mocap", "", 10.0).with_feed_loops(false));
    assert_eq!(bits(&plain.states), bits(&logged.states));
    assert_eq!(bits(&plain.commands), bits(&logged.commands));
    assert!(!logged.imu.is_empty() && summary.estimation.unwrap().samples == 10_001);
}

trait FeedLoops {
    fn with_feed_loops(self, on: bool) -> Self;
}
impl FeedLoops for Scenario {
    fn with_feed_loops(mut self, on: bool) -> Self {
        self.sensors.as_mut().unwrap().feed_loops = on;
        self
    }
}

#[test]
fn a_stuck_gyro_and_a_position_dropout_are_what_the_estimator_gets() {
    let faults = "[[events]]\nat_s = 3.0\nsensor = { name = \"gyro\", fault = \"stuck\", duration_s = 0.1 }\n\
                  [[events]]\nat_s = 5.0\nsensor = { name = \"position\", fault = \"dropout\", duration_s = 1.0 }\n";
    let (calm, calm_summary, _) = fly(&scenario("sensors-mocap", "", 8.0));
    let (rec, summary, _) = fly(&scenario("sensors-mocap", faults, 8.0));
    // Stuck: every sample measured in [3, 3.1) s repeats the last one before, flagged. (Stuck for
    // 0.3 s, the loop flies blind on rate and the worst corner loses the vehicle 3.6 s later; the
    // estimator alone, with `feed_loops = false`, recovers within 10 mrad.)
    let stuck: Vec<&ImuSample> = rec.imu.iter().filter(|m| (30_000..31_000).contains(&m.measured_step)).collect();
    assert_eq!(stuck.len(), 100);
    assert!(stuck.iter().all(|m| m.flags & sensor_flags::GYRO_STUCK != 0 && m.gyro_rad_s == stuck[0].gyro_rad_s));
    assert!(rec.imu.iter().filter(|m| m.measured_step >= 31_000).all(|m| m.flags & sensor_flags::GYRO_STUCK == 0));
    // Dropout: no fix measured in [5, 6) s.
    assert!(!rec.fixes.iter().any(|f| (50_000..60_000).contains(&f.measured_step)));
    assert_eq!(rec.fixes.len(), calm.fixes.len() - 100);
    // The estimate is worse for it, and the run's events say so.
    let err = |r: &Recording, from: f64, to: f64, f: &dyn Fn(&PlantState, &PlantState) -> f64| {
        r.estimates
            .iter()
            .zip(&r.states)
            .filter(|(e, _)| (from..to).contains(&at_s(&e.header)))
            .map(|(e, s)| f(e, s))
            .fold(0.0, f64::max)
    };
    let roll = |e: &PlantState, s: &PlantState| (e.euler_rad[0] - s.euler_rad[0]).abs();
    let pos = |e: &PlantState, s: &PlantState| (e.position_m[0] - s.position_m[0]).abs();
    assert!(err(&rec, 3.0, 3.2, &roll) > 3.0 * err(&calm, 3.0, 3.2, &roll), "a stuck gyro integrates a wrong rate");
    assert!(err(&rec, 5.0, 6.0, &pos) > 3.0 * err(&calm, 5.0, 6.0, &pos), "without fixes the position drifts");
    assert!(summary.estimation.as_ref().unwrap().stuck_samples == 100);
    assert!(calm_summary.divergence.is_none() && summary.divergence.is_none());
    let texts: Vec<String> = rec.events.iter().map(|e| e.text().to_string()).collect();
    assert!(texts.iter().any(|t| t.contains("gyro sticks for 0.1 s")), "{texts:?}");
    assert!(texts.iter().any(|t| t.contains("position sensor drops out for 1 s")), "{texts:?}");
}

/// Largest rotor-command change between successive commands within `[from, to)` s.
fn largest_step(rec: &Recording, from: f64, to: f64) -> f64 {
    rec.commands
        .windows(2)
        .filter(|w| (from..to).contains(&at_s(&w[1].header)))
        .flat_map(|w| (0..4).map(move |i| (w[1].rotor_rpm[i] - w[0].rotor_rpm[i]).abs()))
        .fold(0.0, f64::max)
}

#[test]
fn a_switch_of_law_is_bumpless_and_a_gain_change_takes_effect() {
    let s = preset("events-law-switch");
    let (rec, summary, _) = fly(&s);
    assert!(summary.divergence.is_none());
    let (plain, _, _) = fly(&preset("default"));
    // Nothing changes before the first event: the shadows run beside the active laws, unseen.
    let before = rec.commands.iter().take_while(|c| c.header.sim_time_ns < 4_000_000_000).count();
    assert_eq!(bits(&rec.commands[..before]), bits(&plain.commands[..before]));
    assert_ne!(bits(&rec.commands[before..before + 200]), bits(&plain.commands[before..before + 200]));
    // The switch at 7 s: the same switch with blend_s = 0 steps the commands; the crossfade does not.
    let mut abrupt = s.clone();
    abrupt.events[1].controller.as_mut().unwrap().blend_s = 0.0;
    let (hard, _, _) = fly(&abrupt);
    let (bumpless, jump, usual) =
        (largest_step(&rec, 7.0, 7.05), largest_step(&hard, 7.0, 7.05), largest_step(&rec, 6.5, 6.99));
    println!("largest rotor step after 7 s: bumpless {bumpless:.1} RPM, abrupt {jump:.1} RPM; before {usual:.1} RPM");
    assert!(jump > 5.0 * usual, "an abrupt switch steps the command: {jump:.0} RPM vs {usual:.0} RPM before");
    assert!(bumpless < 0.2 * jump, "a bumpless switch: {bumpless:.0} RPM vs {jump:.0} RPM abrupt");
    assert!(bumpless <= 2.0 * usual + 1.0, "{bumpless:.0} RPM vs {usual:.0} RPM before the switch");
    // Both events are on the timeline.
    let texts: Vec<String> = rec.events.iter().map(|e| e.text().to_string()).collect();
    assert!(texts.iter().any(|t| t.starts_with("4.000 s: controller: attitude.law.ch7.pitch.k1 -> 14")), "{texts:?}");
    // In words, whole (issue 28): the law by name and its gains, not its TOML cut at 200 bytes.
    let switch =
        texts.iter().find(|t| t.starts_with("7.000 s: controller: attitude.law -> pid (")).expect("the switch");
    assert!(switch.ends_with("on pitch, roll and yaw) (blend 0.3 s)") && !switch.contains('{'), "{switch}");
}

#[test]
fn lockstep_with_sensors_and_switches_equals_sim_and_records_the_sensor_topics() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let extra = "[[events]]\nat_s = 1.2\nsensor = { name = \"accel\", fault = \"stuck\", duration_s = 0.2 }\n\
                 [[events]]\nat_s = 1.5\ncontroller = { set = { \"position.law.csmc.x.k4\" = 3.0 }, warmup_s = 0.5 }\n";
    let mut s = scenario("sensors-mocap", extra, 2.0);
    s.rig.mode = rig_contract::scenario::RunMode::Lockstep;
    let dir = fresh_dir("sensors-lockstep");
    let file = dir.join("scenario.toml");
    std::fs::write(&file, s.to_toml()).unwrap();
    let out = rig(&["run", file.to_str().unwrap(), "--out", dir.join("run").to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let log = std::fs::read(dir.join("run").join("run.mcap")).unwrap();
    let (rec, _, _) = fly(&s);
    let zero = |mut h: Header| {
        h.mono_time_ns = 0;
        h
    };
    let imu: Vec<ImuSample> = rig_recorder::read_topic(&log, &topic::IMU).unwrap();
    let imu: Vec<ImuSample> = imu
        .into_iter()
        .map(|mut m| {
            m.header = zero(m.header);
            m
        })
        .collect();
    assert_eq!(bits(&imu), bits(&rec.imu));
    let fixes: Vec<PositionFix> = rig_recorder::read_topic(&log, &topic::POSITION_FIX).unwrap();
    assert_eq!(fixes.len(), rec.fixes.len());
    let est: Vec<PlantState> = rig_recorder::read_topic(&log, &topic::ESTIMATED_STATE).unwrap();
    let est: Vec<PlantState> = est
        .into_iter()
        .map(|mut m| {
            m.header = zero(m.header);
            m
        })
        .collect();
    assert_eq!(bits(&est), bits(&rec.estimates));
    // The report draws the estimator's error.
    for png in ["estimation_attitude.png", "estimation_position.png"] {
        assert!(dir.join("run").join(png).is_file(), "{png}");
    }
    let commands: Vec<RotorCommand> = rig_recorder::read_topic(&log, &topic::ROTOR_COMMAND).unwrap();
    let commands: Vec<RotorCommand> = commands
        .into_iter()
        .map(|mut c| {
            c.header = zero(c.header);
            c.source_state_mono_time_ns = 0;
            c
        })
        .collect();
    assert_eq!(bits(&commands), bits(&rec.commands));
}

#[test]
fn bad_sensor_and_controller_entries_name_the_field() {
    let default = std::fs::read_to_string(scenario_path("default")).unwrap();
    let mocap = std::fs::read_to_string(scenario_path("sensors-mocap")).unwrap();
    for (src, extra, field) in [
        (&default, "[[events]]\nat_s = 1.0\nsensor = { name = \"gyro\", fault = \"stuck\" }\n", "events.0.sensor.name"),
        (
            &mocap,
            "[[events]]\nat_s = 1.0\nsensor = { name = \"gyro\", fault = \"melts\" }\n",
            "unknown variant `melts`",
        ),
        (
            &default,
            "[[events]]\nat_s = 2.0\ncontroller = { set = { \"plant.quadrotor.mass_kg\" = 2.0 } }\n",
            "events.0.controller.set",
        ),
        (
            &default,
            "[[events]]\nat_s = 2.0\ncontroller = { set = { \"attitude.law.ch7.roll.eps\" = -1.0 } }\n",
            "attitude.law.ch7.roll.eps",
        ),
        (
            &default,
            "[[events]]\nat_s = 2.0\ncontroller = { set = { \"attitude.rate_hz\" = 500 } }\n",
            "cannot change a loop's rate",
        ),
        (&mocap, "", ""),
    ] {
        let r = Scenario::from_toml(&format!("{src}\n{extra}"), "x.toml");
        if field.is_empty() {
            r.unwrap();
            continue;
        }
        let e = r.unwrap_err().to_string();
        assert!(e.contains(field), "{extra}: {e}");
    }
    let bad_rate = mocap.replace("rate_hz = 1000\nlatency_s = 0.0005", "rate_hz = 3000\nlatency_s = 0.0005");
    let e = Scenario::from_toml(&bad_rate, "x.toml").unwrap_err().to_string();
    assert!(e.contains("sensors.imu.rate_hz"), "{e}");
    let bad_latency = mocap.replace("latency_s = 0.0005", "latency_s = 0.00005");
    let e = Scenario::from_toml(&bad_latency, "x.toml").unwrap_err().to_string();
    assert!(e.contains("sensors.imu.latency_s"), "{e}");
}
