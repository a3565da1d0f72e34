//! Encoding, kept apart from the file: what each channel is called and how a logged message is
//! decoded. Used by the MCAP sink, by `rig report`, and by tests on plain bytes.
//!
//! - Rig messages are protobuf ([`crate::proto`]); logs written before encoding version 2 are
//!   JSON, and still read.
//! - Foxglove's well-known schemas where its panels look for them (`foxglove.Log` for run events,
//!   the 3D view's in [`crate::scene`]), protobuf through the `foxglove` crate.

use rig_contract::catalogue::{Message, Topic, TopicVisitor};
use rig_contract::sink::MessageSink;
use rig_contract::topic;

use crate::read::MessageEncoding;

/// Version of the log's encoding (channels, field names, derived Foxglove channels): 1 was JSON
/// with jsonschemas, 2 is protobuf with per-sample log times.
pub const ENCODING_VERSION: u32 = 2;

/// Topic of the run's log (foxglove.Log).
pub const LOG_TOPIC: &str = "/log";

/// The attitude errors `e` (roll, pitch, yaw as x, y, z; `foxglove.Vector3`), one message per
/// `/attitude/internals` message at its time: the phase portraits' x axis. A topic of its own
/// because Lichtblick's XY plot takes x and y from the same topic only for the x axis (the y
/// series stays empty); from two topics with equal counts it pairs them message by message.
pub const ATTITUDE_ERROR_TOPIC: &str = "/viewer/attitude_error";

/// The phase portraits' x-axis message of an attitude loop's internals.
pub fn attitude_error(i: &rig_contract::msg::AttitudeInternals) -> foxglove::schemas::Vector3 {
    foxglove::schemas::Vector3 { x: i.roll.e, y: i.pitch.e, z: i.yaw.e }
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
    fn log_lines_carry_their_time_and_level() {
        let l = log_line("plant", 4, "watchdog", 1_700_000_000_250_000_000);
        assert_eq!((l.level, l.name.as_str()), (4, "plant"));
        let t = l.timestamp.unwrap();
        assert_eq!((t.sec(), t.nsec()), (1_700_000_000, 250_000_000));
    }
}
