//! Encoding, kept apart from the file: what each channel is called and how a logged message is
//! decoded. Used by the MCAP sink, by `rig report`, and by tests on plain bytes.
//!
//! - Rig messages are protobuf ([`crate::proto`]); logs written before encoding version 2 are
//!   JSON, and still read.
//! - Foxglove's well-known schemas where its panels look for them (`foxglove.Log` for run events,
//!   the 3D view's in [`crate::scene`]), protobuf through the `foxglove` crate.
//! - The viewers' own copies of rig figures, derived per message where a Plot panel needs them in
//!   another shape ([`PHASE_TOPIC`], [`timing_us_topic`], [`ACTUATION_US_TOPIC`]): small rig
//!   protobuf messages declared here once (`rig.Viewer*`), never rounded to `f32`.

use rig_contract::catalogue::{Message, Topic, TopicVisitor};
use rig_contract::fields::Fields;
use rig_contract::msg::{Actuation, AttitudeInternals, AxisInternals, LoopTiming, Role};
use rig_contract::sink::MessageSink;
use rig_contract::topic;
use serde::{Deserialize, Serialize};

use crate::read::MessageEncoding;

/// Version of the log's encoding (channels, field names, derived Foxglove channels): 1 was JSON
/// with jsonschemas, 2 is protobuf with per-sample log times.
pub const ENCODING_VERSION: u32 = 2;

/// Topic of the run's log (foxglove.Log).
pub const LOG_TOPIC: &str = "/log";

/// The plots' event timeline (foxglove.Log, decision 0039): one message per run-log line that
/// tells an event a person looks for on the plots (an episode, a scenario event, the failsafe),
/// at that line's time (an episode's when it closed), its `message` a short label of when it
/// started and what ("1.000 s saturation"). The viewers' plots take no annotations; their State
/// Transitions panel draws this as labelled segments on the same time axis, synced with the plots.
pub const EVENTS_TOPIC: &str = "/viewer/events";

/// The attitude errors `e` (roll, pitch, yaw as x, y, z; `foxglove.Vector3`), one message per
/// `/attitude/internals` message at its time: a recorded log's phase portraits' x axis.
///
/// A topic of its own because Lichtblick (1.28.1) draws no XY plot from a file whose x and y share
/// a topic: `CustomDatasetsBuilder.handleMessageRange` gives a batch of the x path's topic to the
/// x axis and returns, so the y series stays empty. From two topics with equal counts it pairs
/// them message by message. Live (no range source) it reads x and y from each frame's messages
/// instead, so there one topic is right and two can mismatch ([`PHASE_TOPIC`]).
pub const ATTITUDE_ERROR_TOPIC: &str = "/viewer/attitude_error";

/// The phase portraits' x-axis message of an attitude loop's internals.
pub fn attitude_error(i: &AttitudeInternals) -> foxglove::schemas::Vector3 {
    foxglove::schemas::Vector3 { x: i.roll.e, y: i.pitch.e, z: i.yaw.e }
}

/// The phase plane of each attitude axis ([`ViewerPhase`]), one message per
/// `/attitude/internals` message at its time: the phase portraits' y series (the trajectory and
/// the switching line), and, live, their x too: x and y from one message never pair samples of
/// different messages, whatever a lagging client loses.
pub const PHASE_TOPIC: &str = "/viewer/phase";

/// One axis of the phase plane.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, Fields)]
pub struct PhaseAxis {
    /// The error `e`, rad.
    pub e: f64,
    /// The error rate `e_dot` the law used, rad/s.
    pub e_dot: f64,
    /// The point at this `e` on the switching line `s = 0` of a law whose surface is
    /// `s = a e + e_dot` (every sliding-mode attitude law): `e_dot - s = -a e`, rad/s. Taken from
    /// the message, not the scenario, so it follows gain and law switches. NaN when `s` is exactly
    /// 0: a PID reports no surface (and a sliding-mode law exactly on it is on the line anyway).
    pub e_dot_on_s0: f64,
}

/// [`PHASE_TOPIC`]'s message (schema `rig.ViewerPhase`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, Fields)]
pub struct ViewerPhase {
    pub roll: PhaseAxis,
    pub pitch: PhaseAxis,
    pub yaw: PhaseAxis,
}

/// The phase plane of an attitude loop's internals.
pub fn phase(i: &AttitudeInternals) -> ViewerPhase {
    let axis = |a: &AxisInternals| PhaseAxis {
        e: a.e,
        e_dot: a.e_dot,
        e_dot_on_s0: if a.s == 0.0 { f64::NAN } else { a.e_dot - a.s },
    };
    ViewerPhase { roll: axis(&i.roll), pitch: axis(&i.pitch), yaw: axis(&i.yaw) }
}

/// A jump of `e` in one sample this much above what the previous `e_dot` explains, as a share of
/// the range of `e` so far, is a reference step, not the loop's motion: the rule the run's
/// `phase_pitch.png` breaks its line by (a fifth of the range), taken on the range so far.
pub const PHASE_JUMP_SHARE: f64 = 0.2;
/// ... and at least this many rad: smaller steps do not show at a plot's scale.
pub const PHASE_JUMP_MIN_RAD: f64 = 1e-3;

/// Where the viewers' phase portraits break their line (decision 0039): the sample at which a
/// reference step moved `e` at once is written as NaN (its `e`, `e_dot` and the x message's
/// `e`), which Lichtblick's and Foxglove's plots draw as a gap; the straight segment from the
/// point before the step to the one after is no trajectory of the loop. That one sample is not
/// drawn; the line goes on from the next.
#[derive(Debug, Clone, Default)]
pub struct PhaseBreaks {
    axes: [Option<AxisSeen>; 3],
}

/// What one axis's previous sample and range were.
#[derive(Debug, Clone, Copy)]
struct AxisSeen {
    time_ns: u64,
    e: f64,
    e_dot: f64,
    e_min: f64,
    e_max: f64,
}

impl PhaseBreaks {
    /// The viewers' phase point and x message of internals `i`, NaN on an axis that jumped.
    pub fn observe(&mut self, i: &AttitudeInternals) -> (ViewerPhase, foxglove::schemas::Vector3) {
        let (mut p, mut x) = (phase(i), attitude_error(i));
        let t = i.header.sim_time_ns;
        let axes = [(&mut p.roll, &mut x.x), (&mut p.pitch, &mut x.y), (&mut p.yaw, &mut x.z)];
        for ((point, x), seen) in axes.into_iter().zip(&mut self.axes) {
            let e = point.e;
            if !e.is_finite() {
                continue;
            }
            let jumped = seen.as_mut().is_some_and(|s| {
                (s.e_min, s.e_max) = (s.e_min.min(e), s.e_max.max(e));
                let dt_s = t.saturating_sub(s.time_ns) as f64 * 1e-9;
                let unexplained = (e - s.e - s.e_dot * dt_s).abs();
                unexplained > (PHASE_JUMP_SHARE * (s.e_max - s.e_min)).max(PHASE_JUMP_MIN_RAD)
            });
            let (e_min, e_max) = seen.map_or((e, e), |s| (s.e_min, s.e_max));
            let e_dot = if point.e_dot.is_finite() { point.e_dot } else { 0.0 };
            *seen = Some(AxisSeen { time_ns: t, e, e_dot, e_min, e_max });
            if jumped {
                (point.e, point.e_dot, *x) = (f64::NAN, f64::NAN, f64::NAN);
            }
        }
        (p, x)
    }
}

/// Topic of a process's loop timing in microseconds ([`ViewerTiming`]), one message per
/// `/timing/<role>` message at its time. The viewers' Plot panel cannot scale a series, and ns
/// figures read as "2,000,000" with labels clipped.
pub fn timing_us_topic(role: Role) -> &'static str {
    match role {
        Role::Launcher => "/viewer/timing_us/launcher",
        Role::Plant => "/viewer/timing_us/plant",
        Role::Attitude => "/viewer/timing_us/attitude-ctl",
        Role::Position => "/viewer/timing_us/position-ctl",
        Role::Recorder => "/viewer/timing_us/recorder",
        Role::Bridge => "/viewer/timing_us/bridge",
    }
}

/// One cycle's timing in µs (schema `rig.ViewerTiming`): [`LoopTiming`]'s figures a person reads.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, Fields)]
pub struct ViewerTiming {
    /// Wake minus programmed release, µs.
    pub wake_latency_us: f64,
    /// Wake to output published, µs.
    pub compute_us: f64,
    /// Deadline minus end of compute, µs (negative on a miss).
    pub slack_us: f64,
    /// This wake-to-wake interval minus its release-to-release interval (the period, for a loop
    /// on its clock), µs, sign kept; NaN on a process's first cycle and after a gap in its cycle
    /// count. The summary's period jitter is its magnitude against the nominal period.
    pub period_jitter_us: f64,
    /// Age at wake of each input used ([`LoopTiming::input_age_ns`]), µs; NaN when the input was
    /// never received.
    pub input_age_us: [f64; 2],
    /// Deadline misses and skipped cycles since the process started ([`LoopTiming::misses_total`]):
    /// here too, so a viewer's timing panels need no subscription to the ns topic.
    pub misses_total: u64,
}

/// Turns each process's [`LoopTiming`] into [`ViewerTiming`], remembering its previous cycle for
/// the period jitter.
#[derive(Debug, Clone, Default)]
pub struct TimingMicros {
    /// `(cycle, wake_ns, release_ns)` of the previous cycle seen, per role.
    previous: [Option<(u64, u64, u64)>; Role::ALL.len()],
}

impl TimingMicros {
    /// The µs figures of `t`, a cycle of `role`. Call it for every cycle, kept in the file or not.
    pub fn observe(&mut self, role: Role, t: &LoopTiming) -> ViewerTiming {
        let us = |ns: u64| ns as f64 * 1e-3;
        let previous = self.previous[role as usize].replace((t.cycle, t.wake_ns, t.release_ns));
        let period_jitter_us = match previous {
            Some((cycle, wake, release)) if cycle.checked_add(1) == Some(t.cycle) => {
                (t.wake_ns as f64 - wake as f64 - (t.release_ns as f64 - release as f64)) * 1e-3
            }
            _ => f64::NAN,
        };
        ViewerTiming {
            wake_latency_us: us(t.wake_latency_ns),
            compute_us: us(t.compute_ns),
            slack_us: t.slack_ns as f64 * 1e-3,
            period_jitter_us,
            input_age_us: t.input_age_ns.map(|a| if a == u64::MAX { f64::NAN } else { us(a) }),
            misses_total: t.misses_total,
        }
    }
}

/// Topic of the plant's sensor-to-actuator latency in µs ([`ViewerActuation`]), one message per
/// `/plant/actuation` message.
pub const ACTUATION_US_TOPIC: &str = "/viewer/actuation_us";

/// [`ACTUATION_US_TOPIC`]'s message (schema `rig.ViewerActuation`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, Fields)]
pub struct ViewerActuation {
    /// [`Actuation::latency_ns`] in µs.
    pub latency_us: f64,
}

/// The µs figures of an actuation.
pub fn actuation_us(a: &Actuation) -> ViewerActuation {
    ViewerActuation { latency_us: a.latency_ns as f64 * 1e-3 }
}

/// The schema name of a derived rig message (`ViewerPhase` becomes `rig.ViewerPhase`).
pub fn derived_schema_name<T: Fields>() -> String {
    format!("{}.{}", crate::proto::PACKAGE, T::SCHEMA.name)
}

/// A message of a derived rig topic (`/viewer/phase`, `/viewer/timing_us/<role>`,
/// `/viewer/actuation_us`) as its fields' JSON (the names message paths use); `None` for any
/// other topic.
pub fn derived_as_json(topic: &str, data: &[u8]) -> Option<Result<serde_json::Value, String>> {
    fn json<T: Fields + Serialize>(data: &[u8]) -> Result<serde_json::Value, String> {
        let m: T = crate::proto::decode(data).map_err(|e| e.to_string())?;
        serde_json::to_value(m).map_err(|e| e.to_string())
    }
    if topic == PHASE_TOPIC {
        Some(json::<ViewerPhase>(data))
    } else if topic == ACTUATION_US_TOPIC {
        Some(json::<ViewerActuation>(data))
    } else if Role::ALL.into_iter().any(|r| timing_us_topic(r) == topic) {
        Some(json::<ViewerTiming>(data))
    } else {
        None
    }
}

/// A Foxglove timestamp of a time in ns (seconds past 2106 saturate).
pub fn timestamp(ns: u64) -> foxglove::schemas::Timestamp {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    foxglove::schemas::Timestamp::new(sec, (ns % 1_000_000_000) as u32)
}

/// A logged rig message, decoded in its channel's encoding.
pub fn decode<T: Message>(m: &crate::read::Logged) -> Result<T, String> {
    match m.encoding {
        MessageEncoding::Protobuf => {
            crate::proto::decode(&m.data).map_err(|e| format!("a `{}` message does not decode: {e}", m.topic))
        }
        MessageEncoding::ProtobufSingleFloats => crate::proto::decode_with(&m.data, crate::proto::Floats::Single)
            .map_err(|e| format!("a `{}` message does not decode: {e}", m.topic)),
        MessageEncoding::Json => {
            serde_json::from_slice(&m.data).map_err(|e| format!("a `{}` message does not decode: {e}", m.topic))
        }
        MessageEncoding::Other => Err(format!(
            "`{}` is in an encoding rig does not read (rig logs are protobuf, or JSON before encoding version 2)",
            m.topic
        )),
    }
}

/// Decodes a logged message of a catalogue topic and hands it to that topic's sink method;
/// `Ok(false)` for a channel outside the catalogue (the derived Foxglove channels, a foreign
/// log's own).
pub fn deliver(m: &crate::read::Logged, sink: &mut dyn MessageSink) -> Result<bool, String> {
    struct Deliver<'a, 'b> {
        m: &'a crate::read::Logged,
        sink: &'a mut (dyn MessageSink + 'b),
    }
    impl TopicVisitor for Deliver<'_, '_> {
        type Output = Result<(), String>;
        fn visit<T: Message>(self, topic: Topic<T>) -> Self::Output {
            topic.deliver(&decode::<T>(self.m)?, self.sink);
            Ok(())
        }
    }
    match topic::visit(&m.topic, Deliver { m, sink }) {
        Some(r) => r.map(|()| true),
        None => Ok(false),
    }
}

/// The schema name of a rig message type (`rig::PlantState` becomes `rig.PlantState`).
pub fn schema_name(type_name: &str) -> String {
    type_name.replace("::", ".")
}

/// A line of the run's Foxglove log (`foxglove_level`: 1 debug .. 5 fatal) at `time_ns`.
pub fn log_line(name: &str, foxglove_level: u32, message: &str, time_ns: u64) -> foxglove::schemas::Log {
    foxglove::schemas::Log {
        timestamp: Some(timestamp(time_ns)),
        level: foxglove_level.min(5) as i32,
        message: message.to_string(),
        name: name.to_string(),
        file: String::new(),
        line: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_contract::msg::*;

    fn logged(topic: &str, encoding: MessageEncoding, data: Vec<u8>) -> crate::read::Logged {
        crate::read::Logged {
            topic: topic.into(),
            schema_name: String::new(),
            encoding,
            log_time: 0,
            publish_time: 0,
            sequence: 0,
            data,
        }
    }

    #[test]
    fn both_encodings_decode_and_a_foreign_one_is_named() {
        let s = PlantState { position_m: [1.0, -0.0, 1.0 / 3.0], ..Default::default() };
        let mut pb = Vec::new();
        crate::proto::encode(&s, &mut pb);
        let back: PlantState = decode(&logged("/plant/state", MessageEncoding::Protobuf, pb)).unwrap();
        assert_eq!(back, s);
        // A version-1 log's JSON, with the `header.stamp` it carried.
        let json = br#"{"header":{"seq":3,"sim_time_ns":5,"mono_time_ns":0,"stamp":{"sec":0,"nsec":5}},"step":0,"position_m":[1.0,-0.0,0.3333333333333333],"velocity_m_s":[0,0,0],"euler_rad":[0,0,0],"body_rate_rad_s":[0,0,0],"attitude_wxyz":[0,0,0,0],"rotor_rpm":[0,0,0,0],"cmd_seq":0,"cmd_effect_step":0,"flags":0,"_reserved":0}"#;
        let old: PlantState = decode(&logged("/plant/state", MessageEncoding::Json, json.to_vec())).unwrap();
        assert_eq!(old.header.seq, 3);
        assert_eq!(old.position_m.map(f64::to_bits), s.position_m.map(f64::to_bits));
        let e = decode::<PlantState>(&logged("/plant/state", MessageEncoding::Other, vec![])).unwrap_err();
        assert!(e.contains("/plant/state") && e.contains("protobuf"), "{e}");
    }

    #[test]
    fn the_switching_line_point_is_minus_a_e_and_absent_for_a_pid() {
        // A sliding-mode axis: s = a e + e_dot with a = 6.
        let (e, e_dot) = (0.2, -0.5);
        let smc = AxisInternals { e, e_dot, s: 6.0 * e + e_dot, ..Default::default() };
        let pid = AxisInternals { e, e_dot, s: 0.0, ..Default::default() };
        let p = phase(&AttitudeInternals { roll: smc, pitch: pid, ..Default::default() });
        assert_eq!((p.roll.e, p.roll.e_dot), (e, e_dot));
        assert!((p.roll.e_dot_on_s0 - (-6.0 * e)).abs() < 1e-12, "{}", p.roll.e_dot_on_s0);
        assert!(p.pitch.e_dot_on_s0.is_nan(), "a PID has no switching line");
    }

    #[test]
    fn timing_in_microseconds_with_the_period_jitter_of_consecutive_cycles() {
        let cycle = |cycle: u64, release_ns: u64, wake_ns: u64| LoopTiming {
            cycle,
            release_ns,
            wake_ns,
            wake_latency_ns: wake_ns - release_ns,
            compute_ns: 12_345,
            slack_ns: -2_500,
            input_age_ns: [40_000, u64::MAX],
            misses_total: 3,
            ..Default::default()
        };
        let mut us = TimingMicros::default();
        let first = us.observe(Role::Attitude, &cycle(7, 1_000_000, 1_003_000));
        assert_eq!((first.wake_latency_us, first.compute_us, first.slack_us), (3.0, 12.345, -2.5));
        assert_eq!((first.input_age_us[0], first.misses_total), (40.0, 3));
        assert!(first.input_age_us[1].is_nan(), "never received");
        assert!(first.period_jitter_us.is_nan(), "no previous cycle");
        // Another process's cycles do not disturb this one's.
        us.observe(Role::Plant, &cycle(1, 5_000_000, 5_000_100));
        // Woke 3 us late, then 1 us late: the interval was 2 us short of the period.
        let next = us.observe(Role::Attitude, &cycle(8, 2_000_000, 2_001_000));
        assert!((next.period_jitter_us - -2.0).abs() < 1e-9, "{}", next.period_jitter_us);
        // A gap in the cycle count: no interval to compare.
        assert!(us.observe(Role::Attitude, &cycle(10, 4_000_000, 4_001_000)).period_jitter_us.is_nan());
    }

    #[test]
    fn every_role_has_its_timing_topic_and_the_derived_messages_read_back() {
        for role in Role::ALL {
            assert_eq!(timing_us_topic(role), format!("/viewer/timing_us/{}", role.name()));
        }
        let mut buf = vec![];
        crate::proto::encode(&ViewerTiming { wake_latency_us: 1.5, ..Default::default() }, &mut buf);
        let v = derived_as_json(timing_us_topic(Role::Plant), &buf).unwrap().unwrap();
        assert_eq!(v["wake_latency_us"], 1.5);
        assert!(derived_as_json("/plant/state", &buf).is_none());
        assert!(derived_as_json(PHASE_TOPIC, &[0xff, 0xff]).unwrap().is_err(), "damage is an error, not a panic");
        assert_eq!(derived_schema_name::<ViewerPhase>(), "rig.ViewerPhase");
    }

    /// Pitch internals at `ms` with error `e` and rate `e_dot`.
    fn pitch_at(ms: u64, e: f64, e_dot: f64) -> AttitudeInternals {
        let mut i = AttitudeInternals::default();
        i.header.sim_time_ns = ms * 1_000_000;
        (i.pitch.e, i.pitch.e_dot, i.pitch.s) = (e, e_dot, e_dot + 3.0 * e);
        i
    }

    #[test]
    fn the_phase_portrait_breaks_at_a_reference_step_only() {
        // GIVEN pitch at rest, a 0.4 rad reference step at 10 ms, the loop's smooth return
        // (e_dot explains each sample's move), and the small steps of a 100 Hz reference
        let mut breaks = PhaseBreaks::default();
        let mut samples = vec![];
        for ms in 0..10 {
            samples.push(pitch_at(ms, 0.0, 0.0));
        }
        let mut e = -0.4;
        for ms in 10..400 {
            let e_dot = -2.0 * e;
            // each 10 ms the reference moves 5 mrad: no trajectory either, but a plot's staircase
            let staircase = if ms % 10 == 0 && ms > 10 { 0.005 } else { 0.0 };
            samples.push(pitch_at(ms, e + staircase, e_dot));
            e += e_dot * 1e-3 + staircase;
        }
        let out: Vec<_> = samples.iter().map(|i| breaks.observe(i)).collect();
        // THEN only the step's sample is a gap, in the y and the x messages alike
        let gaps: Vec<usize> = (0..out.len()).filter(|&k| out[k].0.pitch.e_dot.is_nan()).collect();
        assert_eq!(gaps, [10]);
        assert!(out[10].0.pitch.e.is_nan() && out[10].1.y.is_nan());
        assert!(out[10].0.pitch.e_dot_on_s0.is_finite(), "the switching line's own value stays");
        assert_eq!(out[11].0.pitch, phase(&samples[11]).pitch, "the line goes on from the next sample");
        assert_eq!((out[11].1.y, out[11].1.x), (samples[11].pitch.e, 0.0));
        // and the other axes, at rest, never break
        assert!(out.iter().all(|(p, x)| p.roll.e == 0.0 && x.x == 0.0 && p.yaw.e_dot == 0.0));
    }

    #[test]
    fn log_lines_carry_their_time_and_level() {
        let l = log_line("plant", 4, "watchdog", 1_700_000_000_250_000_000);
        assert_eq!((l.level, l.name.as_str()), (4, "plant"));
        let t = l.timestamp.unwrap();
        assert_eq!((t.sec(), t.nsec()), (1_700_000_000, 250_000_000));
    }
}
