//! A small blocking client of the Foxglove WebSocket protocol, written from the protocol's spec
//! rather than from the server's code, for tests and checks: connect offering a subprotocol,
//! read the server's `serverInfo` and `advertise` messages, subscribe, receive message and time
//! frames.
//!
//! [`LiveClient::connect`] offers [`SUBPROTOCOL`] (`foxglove.sdk.v1`, what current Foxglove
//! apps offer); [`LiveClient::connect_offering`] offers what it is given, as Lichtblick
//! (`foxglove.websocket.v1`) or a client the server should refuse would.

use std::collections::BTreeMap;
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use base64::Engine;
use tungstenite::client::IntoClientRequest;
use tungstenite::http::HeaderValue;
use tungstenite::{Message, WebSocket};

/// The subprotocol [`LiveClient::connect`] offers.
pub const SUBPROTOCOL: &str = "foxglove.sdk.v1";

/// Why the client failed.
#[derive(Debug, thiserror::Error)]
pub enum LiveClientError {
    /// No connection to the address.
    #[error("cannot connect to {addr}: {source}")]
    Connect {
        /// The server's address.
        addr: SocketAddr,
        /// What the kernel said.
        source: std::io::Error,
    },
    /// The server refused the handshake with an HTTP status, saying why.
    #[error("{addr} refused the connection with HTTP {status}: {body}")]
    Refused {
        /// The server's address.
        addr: SocketAddr,
        /// The HTTP status (400: no subprotocol it speaks was offered).
        status: u16,
        /// The response's body.
        body: String,
    },
    /// The WebSocket handshake or a frame failed.
    #[error("WebSocket error with {addr}: {message}")]
    WebSocket {
        /// The server's address.
        addr: SocketAddr,
        /// What went wrong.
        message: String,
    },
    /// The server sent something that is not the protocol.
    #[error("unexpected message from {addr}: {message}")]
    Protocol {
        /// The server's address.
        addr: SocketAddr,
        /// What was wrong with it.
        message: String,
    },
}

/// A channel the server advertised.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Advertised {
    /// The server's channel id.
    pub id: u64,
    /// Topic.
    pub topic: String,
    /// Message encoding (`protobuf`, `json`).
    pub encoding: String,
    /// Schema name (`rig.PlantState`, `foxglove.FrameTransform`, ...).
    pub schema_name: String,
    /// Schema encoding (`protobuf`, `jsonschema`).
    pub schema_encoding: String,
    /// The schema's bytes (decoded from base64 for the binary schema encodings, `protobuf` and
    /// `flatbuffer`).
    pub schema: Vec<u8>,
}

/// What the server sent.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// The server's `serverInfo` (its whole JSON).
    ServerInfo(serde_json::Value),
    /// Channels advertised.
    Advertise(Vec<Advertised>),
    /// A message on a subscribed channel (binary opcode 1).
    Message {
        /// The channel it came on.
        channel: u64,
        /// Its log time, ns since the Unix epoch.
        log_time_ns: u64,
        /// Its bytes.
        payload: Vec<u8>,
    },
    /// A time message (binary opcode 2): the server's clock, ns since the Unix epoch.
    Time(u64),
    /// Another JSON message (`status`, `unadvertise`, ...), whole.
    Other(serde_json::Value),
    /// Nothing within the read timeout.
    Idle,
    /// The server closed the connection.
    Closed,
}

/// A connection to a live server.
pub struct LiveClient {
    addr: SocketAddr,
    subprotocol: String,
    ws: WebSocket<TcpStream>,
    channels: BTreeMap<u64, Advertised>,
    /// Subscription id to channel id.
    subscriptions: BTreeMap<u32, u64>,
}

impl LiveClient {
    /// Connects to `addr` offering [`SUBPROTOCOL`]; each [`LiveClient::read`] waits at most
    /// `read_timeout`.
    pub fn connect(addr: SocketAddr, read_timeout: Duration) -> Result<Self, LiveClientError> {
        Self::connect_offering(addr, read_timeout, &[SUBPROTOCOL])
    }

    /// Connects to `addr` offering these subprotocols (none: no `Sec-WebSocket-Protocol`).
    pub fn connect_offering(
        addr: SocketAddr,
        read_timeout: Duration,
        subprotocols: &[&str],
    ) -> Result<Self, LiveClientError> {
        let stream = TcpStream::connect_timeout(&addr, Duration::from_secs(5))
            .map_err(|source| LiveClientError::Connect { addr, source })?;
        stream.set_read_timeout(Some(read_timeout)).map_err(|source| LiveClientError::Connect { addr, source })?;
        let _ = stream.set_nodelay(true);
        let ws_err = |e: &dyn std::fmt::Display| LiveClientError::WebSocket { addr, message: e.to_string() };
        let mut request = format!("ws://{addr}/").into_client_request().map_err(|e| ws_err(&e))?;
        if !subprotocols.is_empty() {
            let offered = HeaderValue::from_str(&subprotocols.join(", ")).map_err(|e| ws_err(&e))?;
            request.headers_mut().insert("Sec-WebSocket-Protocol", offered);
        }
        let (ws, response) = tungstenite::client(request, stream).map_err(|e| match e {
            tungstenite::HandshakeError::Failure(tungstenite::Error::Http(res)) => LiveClientError::Refused {
                addr,
                status: res.status().as_u16(),
                body: String::from_utf8_lossy(res.body().as_deref().unwrap_or_default()).into_owned(),
            },
            other => ws_err(&other),
        })?;
        let subprotocol = response
            .headers()
            .get("Sec-WebSocket-Protocol")
            .and_then(|v| v.to_str().ok())
            .unwrap_or_default()
            .to_string();
        Ok(Self { addr, subprotocol, ws, channels: BTreeMap::new(), subscriptions: BTreeMap::new() })
    }

    /// The subprotocol the server chose (empty if it named none).
    pub fn subprotocol(&self) -> &str {
        &self.subprotocol
    }

    /// Every channel advertised so far, by id.
    pub fn channels(&self) -> &BTreeMap<u64, Advertised> {
        &self.channels
    }

    /// The advertised channel of `topic`.
    pub fn channel(&self, topic: &str) -> Option<&Advertised> {
        self.channels.values().find(|c| c.topic == topic)
    }

    /// Subscribes to channels (subscription ids are chosen here).
    pub fn subscribe(&mut self, channel_ids: &[u64]) -> Result<(), LiveClientError> {
        let mut subs = vec![];
        for &channel in channel_ids {
            let id = self.subscriptions.keys().next_back().map_or(1, |k| k + 1);
            self.subscriptions.insert(id, channel);
            subs.push(serde_json::json!({ "id": id, "channelId": channel }));
        }
        self.send(&serde_json::json!({ "op": "subscribe", "subscriptions": subs }).to_string())
    }

    /// Ends this client's subscriptions to these channels.
    pub fn unsubscribe(&mut self, channel_ids: &[u64]) -> Result<(), LiveClientError> {
        let ids: Vec<u32> =
            self.subscriptions.iter().filter(|(_, ch)| channel_ids.contains(ch)).map(|(&id, _)| id).collect();
        self.subscriptions.retain(|id, _| !ids.contains(id));
        self.send(&serde_json::json!({ "op": "unsubscribe", "subscriptionIds": ids }).to_string())
    }

    /// Sends a text message as it is (a request of the protocol, or not: to test a server).
    pub fn send(&mut self, text: &str) -> Result<(), LiveClientError> {
        self.ws
            .send(Message::text(text))
            .map_err(|e| LiveClientError::WebSocket { addr: self.addr, message: e.to_string() })
    }

    /// The next thing the server sent.
    pub fn read(&mut self) -> Result<Event, LiveClientError> {
        let addr = self.addr;
        let protocol = |message: String| LiveClientError::Protocol { addr, message };
        let msg = match self.ws.read() {
            Ok(m) => m,
            Err(tungstenite::Error::Io(e))
                if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) =>
            {
                return Ok(Event::Idle);
            }
            Err(
                tungstenite::Error::ConnectionClosed
                | tungstenite::Error::AlreadyClosed
                | tungstenite::Error::Protocol(tungstenite::error::ProtocolError::ResetWithoutClosingHandshake),
            ) => return Ok(Event::Closed),
            Err(e) => return Err(LiveClientError::WebSocket { addr, message: e.to_string() }),
        };
        match msg {
            Message::Text(text) => {
                let v: serde_json::Value =
                    serde_json::from_str(text.as_str()).map_err(|e| protocol(format!("not JSON ({e}): {text}")))?;
                match v["op"].as_str() {
                    Some("serverInfo") => Ok(Event::ServerInfo(v)),
                    Some("advertise") => {
                        let list = v["channels"].as_array().ok_or_else(|| protocol(format!("no channels: {v}")))?;
                        let mut out = vec![];
                        for c in list {
                            let s = |k: &str| c[k].as_str().unwrap_or_default().to_string();
                            let id = c["id"].as_u64().ok_or_else(|| protocol(format!("a channel without id: {c}")))?;
                            let schema_encoding = s("schemaEncoding");
                            let schema = if matches!(schema_encoding.as_str(), "protobuf" | "flatbuffer") {
                                base64::engine::general_purpose::STANDARD.decode(s("schema")).map_err(|e| {
                                    protocol(format!("a {schema_encoding} schema that is not base64 ({e}): {c}"))
                                })?
                            } else {
                                s("schema").into_bytes()
                            };
                            let a = Advertised {
                                id,
                                topic: s("topic"),
                                encoding: s("encoding"),
                                schema_name: s("schemaName"),
                                schema_encoding,
                                schema,
                            };
                            self.channels.insert(id, a.clone());
                            out.push(a);
                        }
                        Ok(Event::Advertise(out))
                    }
                    _ => Ok(Event::Other(v)),
                }
            }
            Message::Binary(b) => {
                // Time: opcode 2, u64 ns (little endian).
                if b.len() == 9 && b[0] == 2 {
                    return Ok(Event::Time(u64::from_le_bytes(b[1..9].try_into().expect("8 bytes"))));
                }
                // Message data: opcode 1, u32 subscription id, u64 log time (little endian), payload.
                if b.len() < 13 || b[0] != 1 {
                    return Ok(Event::Other(serde_json::json!({ "binary_opcode": b.first() })));
                }
                let sub = u32::from_le_bytes(b[1..5].try_into().expect("4 bytes"));
                let log_time_ns = u64::from_le_bytes(b[5..13].try_into().expect("8 bytes"));
                let channel = *self.subscriptions.get(&sub).ok_or_else(|| {
                    protocol(format!("a message for subscription {sub}, which this client never made"))
                })?;
                Ok(Event::Message { channel, log_time_ns, payload: b[13..].to_vec() })
            }
            Message::Close(_) => Ok(Event::Closed),
            Message::Ping(_) | Message::Pong(_) | Message::Frame(_) => Ok(Event::Idle),
        }
    }

    /// Closes the connection politely.
    pub fn close(mut self) {
        let _ = self.ws.close(None);
        let _ = self.ws.flush();
    }
}
