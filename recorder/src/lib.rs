//! The recorder's library: every message of a run to one MCAP file.
//!
//! [`McapSink`] is a [`MessageSink`]: `rig sim` hands it messages in-process, the recorder process
//! hands it what it receives. Messages are JSON (floats round-trip bit for bit), one channel per
//! topic, in zstd chunks written whole: the writer does not seek, so a killed recorder leaves only
//! whole chunks behind, and [`McapSink::flush`] closes a chunk.
//!
//! Clocks: in realtime, `log_time` is the receive time and `publish_time` the producer's stamp,
//! both CLOCK_MONOTONIC mapped to UTC at run start; in `rig sim` and lockstep both are run start
//! plus sim time. The MCAP sequence is the producer's (low 32 bits; the payload keeps all 64).

pub mod encode;
pub mod live;
pub mod mcap_read;
pub mod read;
pub mod scene;

use std::collections::BTreeMap;
use std::io::Write;

use mcap::records::MessageHeader;
use mcap::write::NoSeek;
use rig_contract::catalogue::{Encoding, EveryMessage, Message, Topic};
use rig_contract::msg::*;
use rig_contract::topic;

/// Why the log could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot write the log: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("cannot encode a `{topic}` message: {source}")]
    Encode { topic: String, source: serde_json::Error },
}

/// How message stamps become MCAP times.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeBase {
    /// `rig sim` and lockstep: run start (UTC ns) plus sim time.
    Sim { start_utc_ns: u64 },
    /// Realtime: monotonic stamps mapped to UTC through `(t0_mono_ns, t0_utc_ns)`.
    Monotonic { t0_mono_ns: u64, t0_utc_ns: u64 },
}

impl TimeBase {
    fn map(&self, header: &Header, receive_mono_ns: u64) -> (u64, u64) {
        match *self {
            TimeBase::Sim { start_utc_ns } => (start_utc_ns + header.sim_time_ns, start_utc_ns + header.sim_time_ns),
            TimeBase::Monotonic { t0_mono_ns, t0_utc_ns } => {
                let utc = |m: u64| (t0_utc_ns as i128 + m as i128 - t0_mono_ns as i128).max(0) as u64;
                let publish = if header.mono_time_ns > 0 { utc(header.mono_time_ns) } else { utc(receive_mono_ns) };
                (utc(receive_mono_ns.max(1)), publish)
            }
        }
    }
}

/// Writes messages to MCAP.
pub struct McapSink<W: Write> {
    writer: mcap::Writer<NoSeek<W>>,
    channels: BTreeMap<String, u16>,
    log_seq: u32,
    time: TimeBase,
    receive_mono_ns: u64,
    error: Option<RecordError>,
    written: u64,
    /// A live view that sees every channel and message the file gets.
    live: Option<Box<dyn live::LiveTap>>,
}

impl<W: Write> McapSink<W> {
    /// A sink writing to `w` (a file, or a `Vec<u8>` in tests).
    pub fn new(w: W, time: TimeBase) -> Result<Self, RecordError> {
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(concat!("rig ", env!("CARGO_PKG_VERSION")))
            .disable_seeking(true)
            .chunk_size(Some(1 << 20))
            .create(NoSeek::new(w))?;
        let mut sink = Self {
            writer,
            channels: BTreeMap::new(),
            log_seq: 0,
            time,
            receive_mono_ns: 0,
            error: None,
            written: 0,
            live: None,
        };
        // Write the header out now: a full disk or an unwritable sink fails here, before the run.
        sink.writer.flush()?;
        Ok(sink)
    }

    /// Also hands every channel and message to `tap` (a live view). Set before the first message:
    /// the tap learns channels as they are created.
    pub fn with_live(mut self, tap: Box<dyn live::LiveTap>) -> Self {
        self.live = Some(tap);
        self
    }

    /// The receive time of the messages that follow (realtime).
    pub fn set_receive_time(&mut self, mono_ns: u64) {
        self.receive_mono_ns = mono_ns;
    }

    /// The channel of `topic`, created with `schema` (named `schema_name`) on first use.
    fn channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: impl FnOnce() -> serde_json::Value,
    ) -> Result<u16, RecordError> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let schema =
            serde_json::to_vec(&schema()).map_err(|source| RecordError::Encode { topic: topic.to_string(), source })?;
        let schema_id = self.writer.add_schema(schema_name, "jsonschema", &schema)?;
        let id = self.writer.add_channel(schema_id, topic, "json", &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), id);
        if let Some(tap) = &mut self.live {
            let info = live::ChannelInfo {
                topic,
                message_encoding: "json",
                schema_name,
                schema_encoding: "jsonschema",
                schema: &schema,
            };
            tap.channel(id, &info);
        }
        Ok(id)
    }

    fn put(
        &mut self,
        id: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        value: &serde_json::Value,
        topic: &str,
    ) -> Result<(), RecordError> {
        let data =
            serde_json::to_vec(value).map_err(|source| RecordError::Encode { topic: topic.to_string(), source })?;
        self.writer
            .write_to_known_channel(&MessageHeader { channel_id: id, sequence, log_time, publish_time }, &data)?;
        self.written += 1;
        if let Some(tap) = &mut self.live {
            tap.offer(id, log_time, &data);
        }
        Ok(())
    }

    /// Writes one rig message on its topic, in its catalogue encoding, with the Foxglove
    /// channels derived from it (the vehicle's transform and pose, the log line of an event).
    pub fn write<T: Message>(&mut self, topic: &Topic<T>, msg: &T) -> Result<(), RecordError> {
        let header = msg.header();
        // Foxglove's message paths expect topics that start with a slash.
        let topic_name = &format!("/{}", topic.name());
        let (log_time, publish_time) = self.time.map(header, self.receive_mono_ns);
        match T::ENCODING {
            Encoding::Json => {
                let value = encode::rig_json(msg, header);
                let id = self.channel(topic_name, T::SCHEMA_NAME, || {
                    let mut s = encode::infer_schema(&value);
                    s["title"] = serde_json::Value::String(T::SCHEMA_NAME.to_string());
                    s
                })?;
                self.put(id, header.seq as u32, log_time, publish_time, &value, topic_name)?;
            }
        }
        let any = msg as &dyn std::any::Any;
        if let Some(state) = any.downcast_ref::<PlantState>()
            && topic.is(&topic::PLANT_STATE)
        {
            self.plant_state_derived(state)?;
        }
        if let Some(event) = any.downcast_ref::<RunEvent>() {
            self.run_event_derived(event)?;
        }
        Ok(())
    }

    /// A line in the run's Foxglove log from the recorder itself (gaps, rejected messages).
    pub fn log(&mut self, foxglove_level: u32, text: &str) -> Result<(), RecordError> {
        let t = self.time.map(&Header::default(), self.receive_mono_ns).0;
        let id = self.channel(encode::LOG_TOPIC, "foxglove.Log", encode::log_schema)?;
        let seq = self.log_seq;
        self.log_seq += 1;
        self.put(id, seq, t, t, &encode::log_line("recorder", foxglove_level, text, t), encode::LOG_TOPIC)
    }

    fn plant_state_derived(&mut self, m: &PlantState) -> Result<(), RecordError> {
        let (log_time, publish_time) = self.time.map(&m.header, self.receive_mono_ns);
        let tf = self.channel(encode::TF_TOPIC, "foxglove.FrameTransform", encode::frame_transform_schema)?;
        self.put(
            tf,
            m.header.seq as u32,
            log_time,
            publish_time,
            &encode::frame_transform(m, publish_time),
            encode::TF_TOPIC,
        )?;
        let pose = self.channel(encode::POSE_TOPIC, "foxglove.PoseInFrame", encode::pose_in_frame_schema)?;
        self.put(
            pose,
            m.header.seq as u32,
            log_time,
            publish_time,
            &encode::pose_in_frame(m, publish_time),
            encode::POSE_TOPIC,
        )
    }

    fn run_event_derived(&mut self, m: &RunEvent) -> Result<(), RecordError> {
        let (log_time, publish_time) = self.time.map(&m.header, self.receive_mono_ns);
        let id = self.channel(encode::LOG_TOPIC, "foxglove.Log", encode::log_schema)?;
        let seq = self.log_seq;
        self.log_seq += 1;
        self.put(id, seq, log_time, publish_time, &encode::log_entry(m, publish_time), encode::LOG_TOPIC)
    }

    /// Writes file-level metadata (the scenario, the revision, the settings in effect).
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<(), RecordError> {
        self.writer.write_metadata(&mcap::records::Metadata { name: name.to_string(), metadata: entries })?;
        Ok(())
    }

    /// Closes the current chunk: everything so far survives a crash.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.writer.flush()?;
        Ok(())
    }

    /// Finishes the file (summary and index).
    pub fn finish(mut self) -> Result<u64, RecordError> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.writer.finish()?;
        Ok(self.written)
    }

    /// The first error a [`MessageSink`] call hit (they cannot return one).
    pub fn take_error(&mut self) -> Option<RecordError> {
        self.error.take()
    }

    pub fn messages_written(&self) -> u64 {
        self.written
    }

    fn keep(&mut self, r: Result<(), RecordError>) {
        if let (None, Err(e)) = (&self.error, r) {
            self.error = Some(e);
        }
    }
}

impl<W: Write> EveryMessage for McapSink<W> {
    fn message<T: Message>(&mut self, topic: &Topic<T>, msg: &T) {
        let r = self.write(topic, msg);
        self.keep(r);
    }
}

/// Reads back the messages of one topic from an MCAP file's bytes, decoded; a damaged log is an
/// error (an unfinished one is read up to where it ends).
pub fn read_topic<T: Message>(mcap_bytes: &[u8], topic: &Topic<T>) -> Result<Vec<T>, String> {
    let topic = &topic.name();
    let reader = read::LogReader::from_source(mcap_bytes, "the log").map_err(|e| e.to_string())?;
    let mut stream = reader.messages();
    let mut out = vec![];
    for m in stream.by_ref().filter(|m| read::same_topic(&m.topic, topic)) {
        out.push(encode::decode(&m)?);
    }
    let outcome = stream.finish().map_err(|e| e.to_string())?;
    if outcome.state == read::LogState::Damaged {
        return Err(format!("the log is damaged:\n{}", outcome.describe()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_contract::sink::MessageSink;

    #[test]
    fn round_trip_is_bit_exact() {
        let mut buf = Vec::new();
        let states: Vec<PlantState> = (0..100u64)
            .map(|i| PlantState {
                header: Header { seq: i, sim_time_ns: i * 1_000_000, mono_time_ns: 0 },
                position_m: [0.1 * i as f64, 1.0 / 3.0, std::f64::consts::PI * i as f64],
                euler_rad: [1e-300, -0.0, 5e-324],
                ..Default::default()
            })
            .collect();
        {
            let mut sink = McapSink::new(&mut buf, TimeBase::Sim { start_utc_ns: 1_700_000_000_000_000_000 }).unwrap();
            for s in &states {
                sink.plant_state(s);
            }
            sink.finish().unwrap();
        }
        let back: Vec<PlantState> = read_topic(&buf, &topic::PLANT_STATE).unwrap();
        assert_eq!(back.len(), states.len());
        for (a, b) in states.iter().zip(&back) {
            assert_eq!(a.position_m.map(f64::to_bits), b.position_m.map(f64::to_bits));
            assert_eq!(a.euler_rad.map(f64::to_bits), b.euler_rad.map(f64::to_bits));
        }
    }
}
