//! Reading a run's log back, whole or cut short (a killed recorder leaves whole chunks only).

use std::collections::BTreeMap;
use std::sync::Arc;

/// Whether a logged topic (`/plant/state`) is the bus topic `topic` (`plant/state`).
pub fn same_topic(logged: &str, topic: &str) -> bool {
    logged == topic || logged.strip_prefix('/') == Some(topic)
}

/// One message as logged.
#[derive(Debug, Clone)]
pub struct Logged {
    pub topic: String,
    pub schema_name: String,
    pub log_time: u64,
    pub publish_time: u64,
    pub sequence: u32,
    pub data: Vec<u8>,
}

/// A channel as logged.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelInfo {
    pub topic: String,
    pub message_encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub schema: Vec<u8>,
}

/// What a log holds.
#[derive(Debug, Default)]
pub struct Log {
    pub messages: Vec<Logged>,
    pub channels: Vec<ChannelInfo>,
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Whether the file was finished (has its footer): `false` for a recorder that was killed.
    pub finished: bool,
    /// What stopped the reading early, if anything.
    pub cut_short: Option<String>,
}

impl Log {
    /// Decodes every message of `topic` as `T`.
    pub fn decode<T: serde::de::DeserializeOwned>(&self, topic: &str) -> Result<Vec<T>, String> {
        self.messages
            .iter()
            .filter(|m| same_topic(&m.topic, topic))
            .map(|m| serde_json::from_slice(&m.data).map_err(|e| format!("a `{topic}` message does not decode: {e}")))
            .collect()
    }
}

/// Reads a log's bytes: everything up to the first damage.
pub fn read(bytes: &[u8]) -> Result<Log, String> {
    let mut log = Log::default();
    let stream = mcap::MessageStream::new(bytes).map_err(|e| format!("not an MCAP file: {e}"))?;
    let mut seen: BTreeMap<u16, ()> = BTreeMap::new();
    for m in stream {
        match m {
            Ok(m) => {
                let schema: Option<Arc<mcap::Schema>> = m.channel.schema.clone();
                if seen.insert(m.channel.id, ()).is_none() {
                    log.channels.push(ChannelInfo {
                        topic: m.channel.topic.clone(),
                        message_encoding: m.channel.message_encoding.clone(),
                        schema_name: schema.as_ref().map_or_else(String::new, |s| s.name.clone()),
                        schema_encoding: schema.as_ref().map_or_else(String::new, |s| s.encoding.clone()),
                        schema: schema.as_ref().map_or_else(Vec::new, |s| s.data.to_vec()),
                    });
                }
                log.messages.push(Logged {
                    topic: m.channel.topic.clone(),
                    schema_name: schema.map_or_else(String::new, |s| s.name.clone()),
                    log_time: m.log_time,
                    publish_time: m.publish_time,
                    sequence: m.sequence,
                    data: m.data.into_owned(),
                });
            }
            Err(e) => {
                log.cut_short = Some(e.to_string());
                break;
            }
        }
    }
    for r in mcap::read::LinearReader::new(bytes).map_err(|e| e.to_string())? {
        match r {
            Ok(mcap::records::Record::Metadata(m)) => {
                log.metadata.insert(m.name.clone(), m.metadata.clone());
            }
            Ok(mcap::records::Record::Footer(_)) => log.finished = true,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    Ok(log)
}
