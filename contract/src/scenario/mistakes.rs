//! The mistakes table of decision 0027: a shipped scenario with one plausible mistake in it, and
//! what the checks must say about it (an error from [`Scenario::from_toml`], or a warning from
//! [`Scenario::lint`]), down to the field and the words that tell the fix.

use super::Scenario;
use crate::edit::set_path;

/// What the checks must say: the field it is named at and a part of the message.
enum Says {
    Error(&'static str, &'static str),
    Warning(&'static str, &'static str),
}
use Says::{Error, Warning};

/// A scenario to start from.
#[derive(Clone, Copy)]
enum Base {
    /// `scenarios/default.toml`: the 6-DOF plant, a 0.5 m x step at 1 s, 10 s.
    Default,
    /// `scenarios/ch5-sign.toml`: the single-axis pitch plant, a 0.1 rad step at 0.5 s, 10 s.
    SingleAxis,
    /// `scenarios/sensors-gps.toml`: the default on an IMU and a GPS.
    Sensors,
}

fn base(b: Base) -> &'static str {
    match b {
        Base::Default => include_str!("../../../scenarios/default.toml"),
        Base::SingleAxis => include_str!("../../../scenarios/ch5-sign.toml"),
        Base::Sensors => include_str!("../../../scenarios/sensors-gps.toml"),
    }
}

/// One row: what the mistake is, the scenario, its edits (dotted path = TOML value) and the
/// expected finding.
type Row = (&'static str, Base, &'static [(&'static str, &'static str)], Says);

const D: Base = Base::Default;
const A: Base = Base::SingleAxis;
const S: Base = Base::Sensors;

#[rustfmt::skip]
const ROWS: &[Row] = &[
    // Times outside the run.
    ("a step after the end", D, &[("reference.step.at_s", "1000.0")],
        Warning("reference.step.at_s", "1000 s is not inside the run (duration_s = 10 s): the step never happens")),
    ("a step at the very end", D, &[("reference.step.at_s", "10.0")],
        Warning("reference.step.at_s", "not inside the run")),
    ("an attitude step after the end", A, &[("reference.attitude_step.at_s", "30.0")],
        Warning("reference.attitude_step.at_s", "lengthen duration_s")),
    ("an event at 4000 s", D, &[("events", "[{ at_s = 4000.0, rotor = { index = 0, efficiency = 0.5 } }]")],
        Warning("events.0.at_s", "4000 s is not inside the run (duration_s = 10 s): the event never happens")),
    ("a waypoint after the end", D,
        &[("reference", "{ waypoints = { points = [{ at_s = 0.0, position_m = [0.0, 0.0, 10.0] }, { at_s = 12.0, position_m = [1.0, 0.0, 10.0] }] } }")],
        Warning("reference.waypoints.points.1.at_s", "the waypoint never happens")),
    ("a gust longer than the run", D, &[("events", "[{ at_s = 1.0, gust = { peak_m_s2 = [1.0, 0.0, 0.0], duration_s = 60.0 } }]")],
        Warning("events.0.gust.duration_s", "a 60 s gust is longer than the run (duration_s = 10 s)")),
    ("turbulence until after the end", D,
        &[("events", "[{ at_s = 1.0, turbulence = { intensity_m_s2 = 1.0, time_constant_s = 0.5, until_s = 30.0 } }]")],
        Warning("events.0.turbulence.until_s", "30 s is past the end of the run")),
    ("a compute delay that starts after the end", D,
        &[("noise.attitude.compute_delay", "{ delay = { fixed = { us = 300 } }, max_us = 1000, from_s = 20.0 }")],
        Warning("noise.attitude.compute_delay.from_s", "the fault never happens")),
    ("a drop window that ends after the end", D,
        &[("noise.position.drop", "{ pattern = { probability = 0.1 }, from_s = 2.0, until_s = 50.0 }")],
        Warning("noise.position.drop.until_s", "50 s is past the end of the run")),
    ("a stale-input window that starts after the end", D,
        &[("noise.attitude.stale_input", "{ cycles = 2, pattern = { probability = 0.1 }, from_s = 11.0 }")],
        Warning("noise.attitude.stale_input.from_s", "not inside the run")),
    ("a publication delay that starts after the end", D,
        &[("noise.position.publication_delay", "{ delay = { fixed = { us = 300 } }, max_us = 1000, from_s = 100.0 }")],
        Warning("noise.position.publication_delay.from_s", "not inside the run")),
    ("a sensor latency in ms given as s", S, &[("sensors.imu.latency_s", "50.0")],
        Warning("sensors.imu.latency_s", "no sample arrives within the run (duration_s = 10 s); latencies are seconds")),
    ("a sensor fault longer than the run", S,
        &[("events", "[{ at_s = 1.0, sensor = { name = \"position\", fault = \"dropout\", duration_s = 20.0 } }]")],
        Warning("events.0.sensor.duration_s", "20 s is longer than the run (duration_s = 10 s)")),
    // The vehicle.
    ("a mass in grams", D, &[("plant.quadrotor.mass_kg", "1500.0")],
        Error("plant.quadrotor.mass_kg", "the vehicle cannot hover: 1500 kg weighs")),
    ("a mass in grams, the fix", D, &[("plant.quadrotor.mass_kg", "1500.0")],
        Error("plant.quadrotor.mass_kg", "grams meant? (1500 g is 1.5 kg)")),
    ("rotors too slow to hover", D, &[("plant.quadrotor.rotor_max_rpm", "1000.0")],
        Error("plant.quadrotor.rotor_max_rpm", "raise rotor_max_rpm above")),
    ("a vehicle that hovers near its limit", D, &[("plant.quadrotor.mass_kg", "1.9")],
        Warning("plant.quadrotor.mass_kg", "hovering 1.9 kg takes 95 % of the rotors' thrust at rotor_max_rpm (7000 RPM): 5 % is left")),
    ("a vehicle twice too heavy", D, &[("plant.quadrotor.mass_kg", "4.0")],
        Error("plant.quadrotor.rotor_max_rpm", "4 kg weighs 39.24 N, the four rotors give at most 19.62 N at rotor_max_rpm 7000 RPM")),
    ("a nominal model that cannot hover", D, &[("nominal.mass_kg", "1000.0")],
        Warning("nominal.mass_kg", "the nominal model cannot hover")),
    // Angles.
    ("a tilt in degrees", D, &[("reference", "{ attitude_step = { from_rad = [0.0, 0.0, 0.0], to_rad = [0.0, 10.0, 0.0], at_s = 1.0 } }")],
        Error("reference.attitude_step.to_rad", "past limits.max_tilt_deg (80 deg)")),
    ("a tilt in degrees, the fix", D, &[("reference", "{ attitude_step = { from_rad = [0.0, 0.0, 0.0], to_rad = [0.0, 10.0, 0.0], at_s = 1.0 } }")],
        Error("reference.attitude_step.to_rad", "degrees meant? (10 deg is 0.1745 rad)")),
    ("a tilt past the limit in radians", D, &[("reference", "{ attitude_step = { from_rad = [0.0, 0.0, 0.0], to_rad = [1.5, 0.0, 0.0], at_s = 1.0 } }")],
        Error("reference.attitude_step.to_rad", "tilt the vehicle 85.9 deg")),
    ("a starting tilt past the limit", D, &[("reference", "{ attitude_step = { from_rad = [1.45, 0.0, 0.0], to_rad = [0.0, 0.0, 0.0], at_s = 1.0 } }")],
        Error("reference.attitude_step.from_rad", "past limits.max_tilt_deg")),
    ("a yaw step in degrees", D, &[("reference", "{ attitude_step = { from_rad = [0.0, 0.0, 0.0], to_rad = [0.0, 0.0, 45.0], at_s = 1.0 } }")],
        Warning("reference.attitude_step.to_rad", "yaw 45 rad is more than a full turn: degrees meant?")),
    ("a single-axis step in degrees", A, &[("reference.attitude_step.to_rad", "[0.0, 5.0, 0.0]")],
        Warning("reference.attitude_step.to_rad", "pitch 5 rad is more than a right angle: degrees meant? (5 deg is 0.0873 rad)")),
    ("a yaw hold in degrees", D, &[("reference.step.yaw_rad", "90.0")],
        Warning("reference.step.yaw_rad", "90 rad is more than a full turn: degrees meant? (90 deg is 1.5708 rad)")),
    ("a waypoint yaw in degrees", D,
        &[("reference", "{ waypoints = { points = [{ at_s = 0.0, position_m = [0.0, 0.0, 10.0], yaw_rad = 180.0 }] } }")],
        Warning("reference.waypoints.points.0.yaw_rad", "degrees meant?")),
    ("an initial roll in degrees", D, &[("plant.quadrotor.initial.euler_rad", "[20.0, 0.0, 0.0]")],
        Warning("plant.quadrotor.initial.euler_rad", "degrees meant?")),
    ("a single-axis initial angle in degrees", A, &[("plant.single_axis.initial_angle_rad", "10.0")],
        Warning("plant.single_axis.initial_angle_rad", "10 rad is more than a right angle")),
    ("a tilt limit in radians", D, &[("limits.max_tilt_deg", "1.2")],
        Warning("limits.max_tilt_deg", "1.2 deg looks like radians: 1.2 rad is 69 deg")),
    ("an angle-error limit in degrees", D, &[("limits.max_angle_error_rad", "30.0")],
        Warning("limits.max_angle_error_rad", "30 rad is more than half a turn: degrees meant?")),
    // Steps, periods and cost.
    ("a step in microseconds", D, &[("plant.quadrotor.timing.step_ns", "100")],
        Warning("plant.quadrotor.timing.step_ns", "100 ns is under 1 us: microseconds meant? (100 us is 100000 ns")),
    ("a step of one nanosecond", D, &[("plant.quadrotor.timing.step_ns", "1")],
        Warning("plant.quadrotor.timing.step_ns", "is 1.0e10 plant steps: about")),
    ("a run of a day", D, &[("duration_s", "86400.0")],
        Warning("duration_s", "86400 s in steps of 100000 ns is 8.6e8 plant steps: about")),
    ("a loop period that is not a multiple of the step", D, &[("plant.quadrotor.timing.step_ns", "300_000")],
        Error("plant.quadrotor.timing.rate_hz", "must be a whole number of plant steps (300000 ns)")),
    ("an actuation delay of 1e12 steps", D, &[("schedule.actuation_delay_steps", "1_000_000_000_000")],
        Error("schedule.actuation_delay_steps", "no rotor command ever takes effect")),
    ("an actuation delay past the watchdog", D, &[("schedule.actuation_delay_steps", "1000")],
        Warning("schedule.actuation_delay_steps", "1000 steps of 100000 ns are 100 ms, longer than the watchdog (50 ms)")),
    // Windows that reach past the run.
    ("a gust cut short", D, &[("events", "[{ at_s = 8.0, gust = { peak_m_s2 = [1.0, 0.0, 0.0], duration_s = 5.0 } }]")],
        Warning("events.0.gust.duration_s", "the gust from 8 s for 5 s is cut short by the end of the run (10 s)")),
    ("a sensor fault that outlasts the run", S,
        &[("events", "[{ at_s = 8.0, sensor = { name = \"position\", fault = \"dropout\", duration_s = 5.0 } }]")],
        Warning("events.0.sensor.duration_s", "outlasts the run (10 s)")),
    ("a controller warm-up before the start", D,
        &[("events", "[{ at_s = 1.0, controller = { set = { \"position.law.csmc.x.k3\" = 0.5 }, warmup_s = 2.0 } }]")],
        Warning("events.0.controller.warmup_s", "starts before the run")),
    ("a controller blend cut short", D,
        &[("events", "[{ at_s = 9.0, controller = { set = { \"position.law.csmc.x.k3\" = 0.5 }, blend_s = 3.0 } }]")],
        Warning("events.0.controller.blend_s", "is cut short by the end of the run")),
    ("a lap longer than the run", D,
        &[("reference", "{ circle = { center_m = [0.0, 0.0, 10.0], radius_m = 1.0, period_s = 60.0 } }")],
        Warning("reference.circle.period_s", "a 60 s lap is longer than the run (10 s)")),
    // Type errors name the unit.
    ("a step in milliseconds as a fraction", D, &[("plant.quadrotor.timing.step_ns", "0.1")],
        Error("step_ns", "step_ns: integer nanoseconds, e.g. 100_000 for 0.1 ms")),
    ("a duration as text", D, &[("duration_s", "\"10\"")],
        Error("duration_s", "duration_s: seconds, e.g. 2.5")),
    ("a mass as text", D, &[("plant.quadrotor.mass_kg", "\"1.5 kg\"")],
        Error("mass_kg", "mass_kg: kilograms, e.g. 1.5 for 1500 g")),
    ("a rate as a fraction", D, &[("attitude.rate_hz", "999.5")],
        Error("rate_hz", "rate_hz: integer hertz (per second), e.g. 1000 for a 1 ms period")),
    ("a delay in steps as a fraction", D, &[("schedule.actuation_delay_steps", "2.5")],
        Error("actuation_delay_steps", "actuation_delay_steps: integer plant steps, e.g. 10 for 1 ms of 0.1 ms steps")),
    // The log's names against the message catalogue.
    ("a log topic with a typo", D, &[("log.topic_max_rate_hz", "{ \"atitude/internals\" = 50.0 }")],
        Error("log.topic_max_rate_hz.\"atitude/internals\"", "no recorded topic is called `atitude/internals` (did you mean `attitude/internals`?)")),
    ("a log topic that is plumbing", D, &[("log.topic_max_rate_hz", "{ \"run/control\" = 50.0 }")],
        Error("log.topic_max_rate_hz.\"run/control\"", "`run/control` is the run's plumbing: it is never logged")),
    ("the run's events thinned", D, &[("log.topic_max_rate_hz", "{ \"run/events\" = 50.0 }")],
        Error("log.topic_max_rate_hz.\"run/events\"", "the run's events are never thinned")),
];

/// The scenario of a row, or the error of loading it.
fn load(b: Base, edits: &[(&str, &str)]) -> Result<Scenario, super::ScenarioError> {
    let mut t: toml::Table = toml::from_str(base(b)).expect("a shipped scenario parses");
    for (path, value) in edits {
        let v: toml::Table =
            toml::from_str(&format!("v = {value}")).unwrap_or_else(|e| panic!("{path} = {value}: {e}"));
        set_path(&mut t, path, v.get("v").cloned()).expect("a settable path");
    }
    // Through the text, as a file is read: type errors come from toml with their line and key.
    Scenario::from_toml(&toml::to_string(&t).expect("a table serialises"), "mistake.toml")
}

#[test]
fn every_mistake_is_named_with_its_fix() {
    assert!(ROWS.len() >= 40, "the table has {} rows", ROWS.len());
    let mut wrong = vec![];
    for (what, b, edits, says) in ROWS {
        let found = match (load(*b, edits), says) {
            (Err(e), Error(field, text)) => {
                let all = e.to_string();
                (all.contains(field) && all.contains(text)).then_some(()).ok_or(all)
            }
            (Ok(s), Warning(field, text)) => {
                let lint = s.lint();
                lint.iter().any(|w| w.path == *field && w.message.contains(text)).then_some(()).ok_or_else(|| {
                    lint.iter().map(|w| format!("{}: {}", w.path, w.message)).collect::<Vec<_>>().join(" | ")
                })
            }
            (Ok(s), Error(..)) => Err(format!(
                "loaded without an error (warnings: {})",
                s.lint().iter().map(|w| format!("{}: {}", w.path, w.message)).collect::<Vec<_>>().join(" | ")
            )),
            (Err(e), Warning(..)) => Err(format!("an error instead of a warning: {e}")),
        };
        if let Err(got) = found {
            let want = match says {
                Error(f, t) | Warning(f, t) => format!("{f}: {t}"),
            };
            wrong.push(format!("{what}:\n    want {want}\n    got  {got}"));
        }
    }
    assert!(wrong.is_empty(), "{} of {} rows:\n{}", wrong.len(), ROWS.len(), wrong.join("\n"));
}

#[test]
fn the_bases_are_clean() {
    for b in [D, A, S] {
        let s = load(b, &[]).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.lint(), vec![], "{}", s.name);
    }
}
