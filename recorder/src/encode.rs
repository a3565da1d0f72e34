//! Encoding, kept apart from the file: what each channel is called, its schema, and the JSON of
//! each message. Used by the MCAP sink, by `rig report`, and by tests on plain bytes.
//!
//! - Rig messages are JSON with `header.stamp = {sec, nsec}` added (the producer's sim time), so
//!   Foxglove can plot against the controller's own sample time. Floats are written so they read
//!   back bit for bit.
//! - Each channel has a flat, inline jsonschema (no `$ref`, no type arrays: what Foxglove reads),
//!   inferred from the message's fixed shape.
//! - Foxglove's well-known schemas where its panels look for them: `foxglove.FrameTransform`
//!   (world to `base_link`, the 3D panel), `foxglove.PoseInFrame`, `foxglove.Log` (run events).

use serde::Serialize;
use serde_json::{Map, Value, json};

use rig_contract::catalogue::{Encoding, Message, Topic, TopicVisitor};
use rig_contract::msg::{Header, LAYOUT_VERSION, PlantState, RunEvent};
use rig_contract::sink::MessageSink;
use rig_contract::topic;

/// Version of the JSON encoding (channels, field names, derived Foxglove channels).
pub const ENCODING_VERSION: u32 = 1;

/// Topic of the vehicle's transform (foxglove.FrameTransform).
pub const TF_TOPIC: &str = "/tf";
/// Topic of the vehicle's pose (foxglove.PoseInFrame).
pub const POSE_TOPIC: &str = "/pose";
/// Topic of the run's log (foxglove.Log).
pub const LOG_TOPIC: &str = "/log";
/// Frames of the 3D view.
pub const WORLD_FRAME: &str = "world";
pub const VEHICLE_FRAME: &str = "base_link";

/// `{sec, nsec}` of a time in ns.
pub fn stamp(ns: u64) -> Value {
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

/// A rig message as JSON, with `header.stamp` added.
pub fn rig_json<T: Serialize>(msg: &T, header: &Header) -> Value {
    let mut v = serde_json::to_value(msg).expect("rig messages always serialise");
    if let Some(h) = v.get_mut("header").and_then(Value::as_object_mut) {
        h.insert("stamp".into(), stamp(header.sim_time_ns));
    }
    v
}

/// A logged rig message, decoded in its catalogue encoding.
pub fn decode<T: Message>(m: &crate::read::Logged) -> Result<T, String> {
    match T::ENCODING {
        Encoding::Json => {
            serde_json::from_slice(&m.data).map_err(|e| format!("a `{}` message does not decode: {e}", m.topic))
        }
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

/// A flat jsonschema for a JSON value of fixed shape (objects inline, arrays of one item type).
pub fn infer_schema(v: &Value) -> Value {
    match v {
        Value::Object(m) => {
            let props: Map<String, Value> = m.iter().map(|(k, v)| (k.clone(), infer_schema(v))).collect();
            json!({ "type": "object", "properties": props })
        }
        Value::Array(a) => {
            let items = a.first().map_or(json!({}), infer_schema);
            json!({ "type": "array", "items": items, "minItems": a.len(), "maxItems": a.len() })
        }
        Value::Number(n) if n.is_f64() => json!({ "type": "number" }),
        Value::Number(_) => json!({ "type": "integer" }),
        Value::String(_) => json!({ "type": "string" }),
        Value::Bool(_) => json!({ "type": "boolean" }),
        Value::Null => json!({}),
    }
}

/// The schema of a rig message type, from its default value (every field present, fixed arrays).
pub fn rig_schema<T: Serialize>(sample: &T, title: &str) -> Value {
    let mut s = infer_schema(&rig_json(sample, &Header::default()));
    let obj = s.as_object_mut().expect("an object");
    obj.insert("title".into(), Value::String(title.into()));
    obj.insert(
        "description".into(),
        Value::String(format!("rig message layout {LAYOUT_VERSION}, encoding {ENCODING_VERSION}")),
    );
    s
}

fn time_schema() -> Value {
    json!({ "type": "object", "properties": { "sec": { "type": "integer" }, "nsec": { "type": "integer" } } })
}

fn vec3_schema() -> Value {
    json!({ "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" } } })
}

fn quat_schema() -> Value {
    json!({ "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" }, "w": { "type": "number" } } })
}

/// `foxglove.FrameTransform`'s jsonschema, flat.
pub fn frame_transform_schema() -> Value {
    json!({
        "title": "foxglove.FrameTransform",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "parent_frame_id": { "type": "string" },
            "child_frame_id": { "type": "string" },
            "translation": vec3_schema(),
            "rotation": quat_schema()
        }
    })
}

/// `foxglove.PoseInFrame`'s jsonschema, flat.
pub fn pose_in_frame_schema() -> Value {
    json!({
        "title": "foxglove.PoseInFrame",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "frame_id": { "type": "string" },
            "pose": { "type": "object", "properties": { "position": vec3_schema(), "orientation": quat_schema() } }
        }
    })
}

/// `foxglove.Log`'s jsonschema, flat.
pub fn log_schema() -> Value {
    json!({
        "title": "foxglove.Log",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "level": { "type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal" },
            "message": { "type": "string" },
            "name": { "type": "string" },
            "file": { "type": "string" },
            "line": { "type": "integer" }
        }
    })
}

/// The vehicle's transform in the world at `time_ns` (the log's time axis).
pub fn frame_transform(s: &PlantState, time_ns: u64) -> Value {
    let [w, x, y, z] = s.attitude_wxyz;
    json!({
        "timestamp": stamp(time_ns),
        "parent_frame_id": WORLD_FRAME,
        "child_frame_id": VEHICLE_FRAME,
        "translation": { "x": s.position_m[0], "y": s.position_m[1], "z": s.position_m[2] },
        "rotation": { "x": x, "y": y, "z": z, "w": w }
    })
}

/// The vehicle's pose in the world at `time_ns`.
pub fn pose_in_frame(s: &PlantState, time_ns: u64) -> Value {
    let [w, x, y, z] = s.attitude_wxyz;
    json!({
        "timestamp": stamp(time_ns),
        "frame_id": WORLD_FRAME,
        "pose": {
            "position": { "x": s.position_m[0], "y": s.position_m[1], "z": s.position_m[2] },
            "orientation": { "x": x, "y": y, "z": z, "w": w }
        }
    })
}

/// A run event as a Foxglove log line at `time_ns`.
pub fn log_entry(e: &RunEvent, time_ns: u64) -> Value {
    let name = rig_contract::msg::Role::from_u32(e.role).map_or("rig", |r| r.name());
    log_line(name, e.level + 1, e.text(), time_ns)
}

/// A log line from the recorder itself (gaps, rejected messages).
pub fn log_line(name: &str, foxglove_level: u32, message: &str, time_ns: u64) -> Value {
    json!({ "timestamp": stamp(time_ns), "level": foxglove_level, "message": message, "name": name, "file": "", "line": 0 })
}

/// Whether `v` conforms to the flat `schema` (types, properties present, array lengths): what the
/// tests check every channel's messages against.
pub fn conforms(v: &Value, schema: &Value) -> Result<(), String> {
    let ty = schema.get("type").and_then(Value::as_str);
    match (ty, v) {
        (None, _) => Ok(()),
        (Some("object"), Value::Object(m)) => {
            if let Some(props) = schema.get("properties").and_then(Value::as_object) {
                for (k, s) in props {
                    let field = m.get(k).ok_or_else(|| format!("missing field `{k}`"))?;
                    conforms(field, s).map_err(|e| format!("{k}: {e}"))?;
                }
            }
            Ok(())
        }
        (Some("array"), Value::Array(a)) => {
            if let Some(n) = schema.get("minItems").and_then(Value::as_u64)
                && (a.len() as u64) < n
            {
                return Err(format!("{} items, expected {n}", a.len()));
            }
            if let Some(items) = schema.get("items") {
                for (i, x) in a.iter().enumerate() {
                    conforms(x, items).map_err(|e| format!("[{i}]: {e}"))?;
                }
            }
            Ok(())
        }
        (Some("number"), Value::Number(_)) => Ok(()),
        (Some("integer"), Value::Number(n)) if n.is_u64() || n.is_i64() => Ok(()),
        (Some("string"), Value::String(_)) => Ok(()),
        (Some("boolean"), Value::Bool(_)) => Ok(()),
        (Some(t), v) => Err(format!("expected {t}, found {v}")),
    }
}

/// Whether a schema uses only what Foxglove's JSON decoder reads: no `$ref`, no type arrays.
pub fn is_flat(schema: &Value) -> bool {
    match schema {
        Value::Object(m) => m.iter().all(|(k, v)| k != "$ref" && !(k == "type" && v.is_array()) && is_flat(v)),
        Value::Array(a) => a.iter().all(is_flat),
        _ => true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_contract::msg::*;

    #[test]
    fn schemas_are_flat_and_messages_conform() {
        let s = PlantState {
            header: Header { seq: 3, sim_time_ns: 1_500_000_000, mono_time_ns: 7 },
            position_m: [1.0, 2.0, 3.0],
            ..Default::default()
        };
        let schema = rig_schema(&PlantState::default(), "rig.PlantState");
        assert!(is_flat(&schema));
        let v = rig_json(&s, &s.header);
        conforms(&v, &schema).unwrap();
        assert_eq!(v["header"]["stamp"], json!({"sec": 1, "nsec": 500_000_000}));
        for (schema, v) in [
            (frame_transform_schema(), frame_transform(&s, 10)),
            (pose_in_frame_schema(), pose_in_frame(&s, 10)),
            (log_schema(), log_entry(&RunEvent::new(Header::default(), Role::Plant, event_kind::WATCHDOG, 3, "x"), 10)),
        ] {
            assert!(is_flat(&schema));
            conforms(&v, &schema).unwrap();
        }
        assert!(conforms(&json!({"header": 1}), &schema).is_err());
    }

    #[test]
    fn integers_and_floats_are_told_apart() {
        let schema = rig_schema(&RotorCommand::default(), "x");
        assert_eq!(schema["properties"]["header"]["properties"]["seq"]["type"], "integer");
        assert_eq!(schema["properties"]["rotor_rpm"]["items"]["type"], "number");
        assert_eq!(schema["properties"]["rotor_rpm"]["maxItems"], 4);
    }
}
