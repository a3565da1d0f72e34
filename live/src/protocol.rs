//! The Foxglove WebSocket protocol's wire format, the subset a watch-only server needs: the
//! subprotocol names it negotiates, the server's JSON messages (`serverInfo`, `advertise`,
//! `unadvertise`, `status`), its binary frames (message data, time), and the client's requests
//! it understands (`subscribe`, `unsubscribe`).
//!
//! Written from the protocol's specification (foxglove/ws-protocol, `docs/spec.md`) and checked
//! against `@foxglove/ws-protocol`'s own client. `foxglove.websocket.v1` and `foxglove.sdk.v1`
//! name the same messages: the second is what the `foxglove` crate's server and current
//! Foxglove apps call it, the first what Lichtblick and `@foxglove/ws-protocol` offer.

use base64::Engine;
use serde_json::{Value, json};

/// A subprotocol this server speaks; both carry the same messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Subprotocol {
    /// `foxglove.websocket.v1`: Lichtblick, `@foxglove/ws-protocol`'s `FoxgloveClient`, older
    /// Foxglove apps.
    WebsocketV1,
    /// `foxglove.sdk.v1`: current Foxglove apps and the `foxglove` crate's clients.
    SdkV1,
}

impl Subprotocol {
    /// Every subprotocol this server accepts.
    pub const ALL: [Subprotocol; 2] = [Subprotocol::WebsocketV1, Subprotocol::SdkV1];

    /// Its name in `Sec-WebSocket-Protocol`.
    pub const fn name(self) -> &'static str {
        match self {
            Subprotocol::WebsocketV1 => "foxglove.websocket.v1",
            Subprotocol::SdkV1 => "foxglove.sdk.v1",
        }
    }

    /// The one this server takes from what a client offers: the first it offers that this server
    /// speaks, in the client's order (the header's values may each list several, comma
    /// separated). Names match exactly: `foxglove.sdk.v1.1` (schema tables) is not
    /// `foxglove.sdk.v1`.
    pub fn negotiate<'a>(offered: impl IntoIterator<Item = &'a str>) -> Option<Subprotocol> {
        offered
            .into_iter()
            .flat_map(|value| value.split(','))
            .find_map(|name| Subprotocol::ALL.into_iter().find(|p| p.name() == name.trim()))
    }
}

/// What a client that offers neither subprotocol is told (HTTP 400's body).
pub fn refusal_text() -> String {
    let names: Vec<&str> = Subprotocol::ALL.iter().map(|p| p.name()).collect();
    format!(
        "this live view speaks the Foxglove WebSocket protocol: offer one of {} in Sec-WebSocket-Protocol (open it from Foxglove or Lichtblick: Open connection, Foxglove WebSocket)",
        names.join(", ")
    )
}

/// `serverInfo`: this server's name, and its one capability, `time` (it sends time messages, so
/// the app's clock follows the run). `session` changes when the server restarts.
pub fn server_info(name: &str, session: &str) -> String {
    json!({
        "op": "serverInfo",
        "name": name,
        "capabilities": ["time"],
        "supportedEncodings": [],
        "metadata": {},
        "sessionId": session,
    })
    .to_string()
}

/// Why a channel cannot be advertised.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ChannelError {
    /// A schema of a text encoding must be UTF-8 to travel in JSON.
    #[error(
        "the live view cannot advertise {topic}: its {schema_encoding} schema is not UTF-8 text (only protobuf and flatbuffer schemas travel as binary, base64-encoded)"
    )]
    SchemaNotText {
        /// The channel's topic.
        topic: String,
        /// Its schema encoding.
        schema_encoding: String,
    },
}

/// A channel as `advertise` lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelEntry<'a> {
    /// The server's channel id.
    pub id: u64,
    /// Topic.
    pub topic: &'a str,
    /// Message encoding (`protobuf`, `json`, ...).
    pub message_encoding: &'a str,
    /// Schema name.
    pub schema_name: &'a str,
    /// Schema encoding (`protobuf`, `jsonschema`, ...).
    pub schema_encoding: &'a str,
    /// The schema's bytes.
    pub schema: &'a [u8],
}

/// Whether a schema encoding's schemas are binary: they travel base64-encoded.
pub fn is_binary_schema(schema_encoding: &str) -> bool {
    matches!(schema_encoding, "protobuf" | "flatbuffer")
}

impl ChannelEntry<'_> {
    /// The channel's entry in `advertise`: the schema as text, base64 for binary encodings.
    pub fn to_json(&self) -> Result<Value, ChannelError> {
        let schema = if is_binary_schema(self.schema_encoding) {
            base64::engine::general_purpose::STANDARD.encode(self.schema)
        } else {
            std::str::from_utf8(self.schema)
                .map_err(|_| ChannelError::SchemaNotText {
                    topic: self.topic.to_string(),
                    schema_encoding: self.schema_encoding.to_string(),
                })?
                .to_string()
        };
        Ok(json!({
            "id": self.id,
            "topic": self.topic,
            "encoding": self.message_encoding,
            "schemaName": self.schema_name,
            "schemaEncoding": self.schema_encoding,
            "schema": schema,
        }))
    }
}

/// `advertise` with these channels (each from [`ChannelEntry::to_json`]).
pub fn advertise<'a>(channels: impl IntoIterator<Item = &'a Value>) -> String {
    json!({ "op": "advertise", "channels": channels.into_iter().collect::<Vec<_>>() }).to_string()
}

/// `unadvertise` of these channel ids.
pub fn unadvertise(ids: &[u64]) -> String {
    json!({ "op": "unadvertise", "channelIds": ids }).to_string()
}

/// A `status` message's level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// Something the client asked is not done, nothing else is wrong.
    Warning = 1,
    /// The client's request was not understood.
    Error = 2,
}

/// `status`: a message for the app's problems panel.
pub fn status(level: Level, message: &str) -> String {
    json!({ "op": "status", "level": level as u8, "message": message }).to_string()
}

/// Binary opcode of message data.
pub const MESSAGE_DATA: u8 = 1;
/// Binary opcode of a time message.
pub const TIME: u8 = 2;

/// A message data frame: opcode 1, the subscription id (u32), the log time (u64 ns), the bytes;
/// integers little endian.
pub fn message_frame(subscription: u32, log_time_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut frame = Vec::with_capacity(13 + payload.len());
    frame.push(MESSAGE_DATA);
    frame.extend_from_slice(&subscription.to_le_bytes());
    frame.extend_from_slice(&log_time_ns.to_le_bytes());
    frame.extend_from_slice(payload);
    frame
}

/// A time frame: opcode 2, the server's time (u64 ns since the Unix epoch, little endian).
pub fn time_frame(time_ns: u64) -> Vec<u8> {
    let mut frame = Vec::with_capacity(9);
    frame.push(TIME);
    frame.extend_from_slice(&time_ns.to_le_bytes());
    frame
}

/// A client's request, as far as this server acts on it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    /// `subscribe`: (subscription id, channel id) pairs.
    Subscribe(Vec<(u32, u64)>),
    /// `unsubscribe`: subscription ids.
    Unsubscribe(Vec<u32>),
    /// Any other operation (publishing, parameters, services...): not offered by this server.
    Unsupported(String),
}

/// Parses a client's text message; the error says what is wrong with it.
pub fn parse_request(text: &str) -> Result<Request, String> {
    let v: Value = serde_json::from_str(text).map_err(|e| format!("a client message that is not JSON ({e})"))?;
    let op = v["op"].as_str().ok_or("a client message without \"op\"")?;
    let list = |key: &str| v[key].as_array().ok_or_else(|| format!("\"{op}\" without the list \"{key}\""));
    match op {
        "subscribe" => list("subscriptions")?
            .iter()
            .map(|s| {
                let id = s["id"].as_u64().and_then(|id| u32::try_from(id).ok());
                match (id, s["channelId"].as_u64()) {
                    (Some(id), Some(channel)) => Ok((id, channel)),
                    _ => Err(format!("a subscription without a u32 \"id\" and a \"channelId\": {s}")),
                }
            })
            .collect::<Result<_, _>>()
            .map(Request::Subscribe),
        "unsubscribe" => list("subscriptionIds")?
            .iter()
            .map(|id| {
                id.as_u64()
                    .and_then(|id| u32::try_from(id).ok())
                    .ok_or_else(|| format!("a subscription id that is not a u32: {id}"))
            })
            .collect::<Result<_, _>>()
            .map(Request::Unsubscribe),
        other => Ok(Request::Unsupported(other.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_offered_subprotocol_this_server_speaks_is_taken_exactly() {
        let cases: [(&[&str], Option<Subprotocol>); 7] = [
            (&["foxglove.websocket.v1"], Some(Subprotocol::WebsocketV1)),
            (&["foxglove.sdk.v1"], Some(Subprotocol::SdkV1)),
            (&["foxglove.sdk.v1.1, foxglove.sdk.v1"], Some(Subprotocol::SdkV1)),
            (&["x", " foxglove.websocket.v1 ", "foxglove.sdk.v1"], Some(Subprotocol::WebsocketV1)),
            (&["foxglove.sdk.v1.1"], None),
            (&["foxglove.websocket.v10", "chat"], None),
            (&[], None),
        ];
        for (offered, expected) in cases {
            assert_eq!(Subprotocol::negotiate(offered.iter().copied()), expected, "{offered:?}");
        }
        let text = refusal_text();
        assert!(text.contains("foxglove.websocket.v1") && text.contains("foxglove.sdk.v1"), "{text}");
    }

    #[test]
    fn binary_schemas_travel_base64_and_text_schemas_as_they_are() {
        let spec = |schema_encoding, schema| ChannelEntry {
            id: 3,
            topic: "/t",
            message_encoding: "protobuf",
            schema_name: "rig.T",
            schema_encoding,
            schema,
        };
        let fds = [0x0a, 0x00, 0xff, 0x10];
        let v = spec("protobuf", &fds).to_json().unwrap();
        assert_eq!(v["schema"], "CgD/EA==");
        assert_eq!((v["id"].as_u64(), v["encoding"].as_str()), (Some(3), Some("protobuf")));
        assert_eq!((v["schemaName"].as_str(), v["schemaEncoding"].as_str()), (Some("rig.T"), Some("protobuf")));
        let v = spec("jsonschema", br#"{"type":"object"}"#).to_json().unwrap();
        assert_eq!(v["schema"], r#"{"type":"object"}"#);
        let err = spec("jsonschema", &fds).to_json().unwrap_err().to_string();
        assert!(err.contains("/t") && err.contains("jsonschema"), "{err}");
    }

    #[test]
    fn frames_are_laid_out_as_the_spec_says() {
        assert_eq!(message_frame(7, 0x0102, b"ab"), [1, 7, 0, 0, 0, 2, 1, 0, 0, 0, 0, 0, 0, b'a', b'b']);
        assert_eq!(time_frame(0x0a0b), [2, 0x0b, 0x0a, 0, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn client_requests_parse_or_say_what_is_wrong() {
        let ok = [
            (
                r#"{"op":"subscribe","subscriptions":[{"id":0,"channelId":4},{"id":1,"channelId":9}]}"#,
                Request::Subscribe(vec![(0, 4), (1, 9)]),
            ),
            (r#"{"op":"unsubscribe","subscriptionIds":[0,1]}"#, Request::Unsubscribe(vec![0, 1])),
            (r#"{"op":"getParameters","parameterNames":[]}"#, Request::Unsupported("getParameters".into())),
        ];
        for (text, expected) in ok {
            assert_eq!(parse_request(text), Ok(expected), "{text}");
        }
        let bad = [
            ("{", "not JSON"),
            (r#"{"subscriptions":[]}"#, "without \"op\""),
            (r#"{"op":"subscribe"}"#, "\"subscriptions\""),
            (r#"{"op":"subscribe","subscriptions":[{"id":-1,"channelId":1}]}"#, "u32"),
            (r#"{"op":"unsubscribe","subscriptionIds":[4294967296]}"#, "u32"),
        ];
        for (text, says) in bad {
            let err = parse_request(text).unwrap_err();
            assert!(err.contains(says), "{text}: {err}");
        }
    }
}
