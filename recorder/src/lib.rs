//! The recorder's library: every message of a run to one MCAP file.
//!
//! [`McapSink`] is a [`MessageSink`]: `rig sim` hands it messages in-process, the recorder process
//! hands it what it receives. Rig messages are protobuf ([`proto`], from their `#[derive(Fields)]`; floats
//! round-trip bit for bit), Foxglove's own types (`/log`, and the 3D view's) protobuf through the
//! `foxglove` crate's schemas; one channel per topic, in zstd chunks written whole: the writer does
//! not seek, so a killed recorder leaves only whole chunks behind, and [`McapSink::flush`] closes a
//! chunk. docs/decisions/0021-log-encoding.md says why. The run log (`/log`) has a line per run
//! event and per episode [`story`] derives from the samples (deadline misses, injected faults,
//! rotor saturation).
//!
//! Time: each message's `log_time` and `publish_time` are its own sample time on the run's UTC
//! origin: in realtime the producer's CLOCK_MONOTONIC stamp mapped to UTC at run start (a remote
//! role's already moved onto this host's clock by its bridge), in `rig sim` and lockstep run start
//! plus sim time. So a 1 kHz topic has 1 kHz distinct times, whenever the recorder drained it. The
//! MCAP sequence counts each channel's messages from 0 (the payload keeps the producer's own).
//!
//! What the file keeps: every message bit for bit, unless the scenario's `[log]` thins topics or
//! rounds floats ([`McapSink::with_log`], decision 0026); each reduced channel says so in its
//! metadata ([`FLOATS_KEY`], [`MAX_RATE_KEY`]) and the run's summary goes in the file as
//! metadata ([`SUMMARY_METADATA`]), since it can no longer be recomputed from the samples.

pub mod encode;
pub mod live;
pub mod mcap_read;
pub mod proto;
pub mod read;
pub mod scene;
pub mod story;
mod writer;

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::Write;

use mcap::records::MessageHeader;
use mcap::write::NoSeek;
use rig_contract::catalogue::{Encoding, EveryMessage, Message, Topic, TopicKey};
use rig_contract::msg::*;
#[cfg(test)]
use rig_contract::topic;

/// Why the log could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot write the log: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("cannot encode a `{topic}` message: {reason}")]
    Encode { topic: String, reason: String },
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
    /// The sample time of a message with `header` (UTC ns): its producer's stamp; the receive
    /// time for a message that has none (the recorder's own lines).
    fn sample_time(&self, header: &Header, receive_mono_ns: u64) -> u64 {
        match *self {
            TimeBase::Sim { start_utc_ns } => start_utc_ns + header.sim_time_ns,
            TimeBase::Monotonic { t0_mono_ns, t0_utc_ns } => {
                let mono = if header.mono_time_ns > 0 { header.mono_time_ns } else { receive_mono_ns.max(1) };
                (t0_utc_ns as i128 + mono as i128 - t0_mono_ns as i128).max(0) as u64
            }
        }
    }

    /// The run's origin (UTC ns): where a thinned channel's intervals start.
    fn origin_ns(&self) -> u64 {
        match *self {
            TimeBase::Sim { start_utc_ns } => start_utc_ns,
            TimeBase::Monotonic { t0_utc_ns, .. } => t0_utc_ns,
        }
    }
}

/// How far the frame tree (`/tf_static`, the first `/tf`) is stamped before the log's first
/// message, so it opens the log. Lichtblick hands a panel the messages at exactly the time it
/// opens a file at twice (its backfill at that time, then playing from it): seen as the run log's
/// first line twice in the Log panel, though the file has it once. A static frame read twice
/// changes nothing.
pub const SCENE_LEAD_NS: u64 = 1;

/// Channel metadata key: `"f32"` when the channel's `f64` fields are protobuf `float`s.
pub const FLOATS_KEY: &str = "rig.floats";
/// Channel metadata key: the rate (Hz) a thinned channel was logged at, at most.
pub const MAX_RATE_KEY: &str = "rig.max_rate_hz";
/// Metadata record of a reduced log (`[log]`): `summary` holds the run's `summary.json`, computed
/// from every message, which the file's thinned or rounded samples would not give again.
pub const SUMMARY_METADATA: &str = "rig.summary";

/// A channel the sink created, with what its messages need.
struct Channel {
    id: u16,
    /// Messages written so far: the next one's MCAP sequence.
    written: u32,
    /// The newest reorder key of its messages.
    sort_key_ns: u64,
    /// Thinned (`[log] max_rate_hz`): one message per this many ns of log time.
    interval_ns: Option<u64>,
    /// The first interval (counted from the run's origin) a message may still be kept in.
    next_interval: u64,
}

impl Channel {
    fn new(id: u16, interval_ns: Option<u64>) -> Self {
        Self { id, written: 0, sort_key_ns: 0, interval_ns, next_interval: 0 }
    }

    /// Whether a message at `since_origin_ns` is logged: always, or for a thinned channel the
    /// first one in its interval.
    fn keeps(&mut self, since_origin_ns: u64) -> bool {
        let Some(interval) = self.interval_ns else { return true };
        let n = since_origin_ns / interval;
        if n < self.next_interval {
            return false;
        }
        self.next_interval = n + 1;
        true
    }
}

/// A channel of a rig topic, found by its key without building the topic's name.
struct RigChannel {
    key: TopicKey,
    /// Index in [`McapSink::channels_by_index`].
    channel: usize,
}

/// A channel of a Foxglove message the sink derives (`/log`, the 3D view's).
struct DerivedChannel {
    topic: &'static str,
    channel: usize,
}

/// A realtime message held until every message stamped before it has had time to arrive.
#[derive(PartialEq, Eq, PartialOrd, Ord)]
struct Held {
    /// The time it is written in order of: its own, or its channel's previous message's if later.
    key_ns: u64,
    /// Arrival order: equal keys keep it.
    order: u64,
    time_ns: u64,
    channel: usize,
    data: Vec<u8>,
}

/// How long (of the recorder's receive time) a realtime message waits for earlier-stamped ones
/// from other producers: the recorder drains every few ms, a loaded host delays a producer tens
/// of ms. Later stragglers are still written, just out of order (readers index by time).
pub const REORDER_WINDOW_NS: u64 = 250_000_000;

/// Name of the attached scenario, as run (overrides applied), in TOML.
pub const SCENARIO_ATTACHMENT: &str = "scenario.toml";
/// Name of the attached summary (`summary.json`'s text).
pub const SUMMARY_ATTACHMENT: &str = "summary.json";
/// Name of the attached Foxglove/Lichtblick layout of the run.
pub const LAYOUT_ATTACHMENT: &str = "layout.json";

/// The files a run's log carries as attachments.
#[derive(Debug, Clone, Copy)]
pub struct RunFiles<'a> {
    pub scenario: &'a str,
    pub summary: &'a str,
    /// The run's layout (`rig_analysis::layout::for_run` of [`McapSink::channels`]).
    pub layout: &'a str,
}

/// Writes messages to MCAP.
pub struct McapSink<W: Write> {
    out: writer::Out<W>,
    channels_by_index: Vec<Channel>,
    rig: Vec<RigChannel>,
    derived: Vec<DerivedChannel>,
    /// (topic, schema name) of every channel, in creation order.
    listed: Vec<(String, String)>,
    time: TimeBase,
    receive_mono_ns: u64,
    error: Option<RecordError>,
    written: u64,
    /// The newest log time written: the attachments' time.
    last_time_ns: u64,
    /// Realtime messages waiting to be written in time order.
    reorder: bool,
    held: std::collections::BinaryHeap<std::cmp::Reverse<Held>>,
    held_order: u64,
    /// One message's bytes, reused.
    buf: Vec<u8>,
    /// A live view that sees every channel and message the file gets.
    live: Option<Box<dyn live::LiveTap>>,
    /// The 3D view's messages, made from the rig's ([`scene`]).
    scene: Option<scene::Scene>,
    scene_started: bool,
    /// The scene's start waits for the first message out of the reorder buffer: the earliest of
    /// the run, whatever arrives first (a realtime log opens with the processes' startup events).
    scene_start_due: bool,
    /// Messages are being held together (the scene's start): `put` releases none meanwhile.
    holding: bool,
    viewer_due: Vec<(&'static str, scene::ViewerMessage)>,
    /// Each process's previous cycle, for its µs timing topic.
    timing_us: encode::TimingMicros,
    /// Where the phase portraits break their line.
    phase_breaks: encode::PhaseBreaks,
    /// What the file keeps (`[log]`).
    log: rig_contract::scenario::LogConfig,
    floats: proto::Floats,
    /// The run log's episodes ([`story`]) and their lines due.
    story: story::Story,
    story_due: Vec<story::Line>,
    /// The live view's share of the run log ([`story::LiveFold`]); `live_mute`: the next
    /// message goes to the file only.
    live_fold: story::LiveFold,
    live_mute: bool,
}

impl<W: Write> McapSink<W> {
    /// A sink writing to `w` (a file, or a `Vec<u8>` in tests), in the caller's thread: the
    /// recorder process, whose core and priority a thread of its own would share.
    pub fn new(w: W, time: TimeBase) -> Result<Self, RecordError> {
        Ok(Self::with_out(writer::Out::Inline(Box::new(Self::open(w)?)), time))
    }

    /// A sink whose MCAP framing and zstd chunks run in a thread of their own, beside the caller
    /// (`rig sim`, which flies and encodes meanwhile): the same file as [`McapSink::new`]'s.
    /// Write errors come back at the next call that waits for that thread (a new channel,
    /// [`McapSink::flush`], the finish).
    pub fn with_writer_thread(w: W, time: TimeBase) -> Result<Self, RecordError>
    where
        W: Send + 'static,
    {
        Ok(Self::with_out(writer::Out::in_thread(Self::open(w)?)?, time))
    }

    /// The MCAP writer on `w`, its header already out: a full disk or an unwritable sink fails
    /// here, before the run.
    fn open(w: W) -> Result<mcap::Writer<NoSeek<W>>, RecordError> {
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(concat!("rig ", env!("CARGO_PKG_VERSION")))
            .disable_seeking(true)
            .chunk_size(Some(1 << 20))
            // zstd in the writer's own thread: its worker threads measured slower here (409k
            // against 563k msg/s on 2 cores, `cargo bench --bench recorder`), and a recorder's
            // workers would inherit its core and priority.
            .compression_threads(0)
            .create(NoSeek::new(w))?;
        writer.flush()?;
        Ok(writer)
    }

    fn with_out(out: writer::Out<W>, time: TimeBase) -> Self {
        Self {
            out,
            channels_by_index: Vec::new(),
            rig: Vec::new(),
            derived: Vec::new(),
            listed: Vec::new(),
            time,
            receive_mono_ns: 0,
            error: None,
            written: 0,
            last_time_ns: 0,
            reorder: false,
            held: std::collections::BinaryHeap::new(),
            held_order: 0,
            buf: Vec::with_capacity(1024),
            live: None,
            scene: None,
            scene_started: false,
            scene_start_due: false,
            holding: false,
            viewer_due: Vec::new(),
            timing_us: Default::default(),
            phase_breaks: Default::default(),
            log: Default::default(),
            floats: proto::Floats::Double,
            story: story::Story::new(time.origin_ns()),
            story_due: Vec::new(),
            live_fold: story::LiveFold::default(),
            live_mute: false,
        }
    }

    /// Keeps what the scenario's `[log]` says of each message (thinned topics, `f32` floats)
    /// instead of every message bit for bit. Set before the first message. The live view gets
    /// what the file gets.
    pub fn with_log(mut self, log: &rig_contract::scenario::LogConfig) -> Self {
        self.floats = log.floats.into();
        self.log = log.clone();
        self
    }

    /// Also hands every channel and message to `tap` (a live view). Set before the first message:
    /// the tap learns channels as they are created.
    pub fn with_live(mut self, tap: Box<dyn live::LiveTap>) -> Self {
        self.live = Some(tap);
        self
    }

    /// Also writes the 3D view (`/tf_static`, then `/tf`, `/pose` and `/scene` at a viewer's rate)
    /// of the vehicle `scene` draws.
    pub fn with_scene(mut self, scene: scene::Scene) -> Self {
        self.scene = Some(scene);
        self
    }

    /// The receive time of the messages that follow (realtime): the time of a message without a
    /// producer's stamp.
    pub fn set_receive_time(&mut self, mono_ns: u64) {
        self.receive_mono_ns = mono_ns;
        if self.reorder
            && let TimeBase::Monotonic { .. } = self.time
        {
            let now = self.time.sample_time(&Header::default(), mono_ns);
            let r = self.release(now.saturating_sub(REORDER_WINDOW_NS));
            self.keep(r);
        }
    }

    /// Writes messages in log-time order although they arrive per producer (the recorder
    /// process): each waits [`REORDER_WINDOW_NS`] (of receive time in realtime, of sim time in
    /// lockstep) for earlier-stamped ones. `rig sim` hands messages in time order and needs none.
    pub fn with_reorder(mut self) -> Self {
        self.reorder = true;
        self
    }

    /// (topic, schema name) of every channel written so far: what a layout may show.
    pub fn channels(&self) -> &[(String, String)] {
        &self.listed
    }

    /// Creates a channel on `topic` with its schema; returns its MCAP id.
    fn create_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema: &[u8],
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<u16, RecordError> {
        let id = self.out.add_channel(topic, schema_name, schema_encoding, schema, message_encoding, metadata)?;
        self.listed.push((topic.to_string(), schema_name.to_string()));
        if let Some(tap) = &mut self.live {
            let info = live::ChannelInfo { topic, message_encoding, schema_name, schema_encoding, schema };
            tap.channel(id, &info);
        }
        Ok(id)
    }

    /// Writes `self.buf` at `time_ns` on channel `channel` (an index): now, or through the
    /// reorder window ([`Self::with_reorder`]). The live view gets it now.
    /// `one_producer`: the channel's messages keep their order even if a stamp goes back (a loop
    /// that read an older state); messages of several producers (events) go in time order.
    fn put(&mut self, channel: usize, time_ns: u64, one_producer: bool) -> Result<(), RecordError> {
        if !self.scene_started && self.scene.is_some() {
            self.scene_started = true;
            if self.reorder {
                // When the first message leaves the reorder buffer, the earliest of the run.
                self.scene_start_due = true;
            } else {
                // Before the first message, which waits in `buf` (log times only grow within a
                // chunk), for the live view too whatever it mutes of that message.
                let (waiting, mute) = (std::mem::take(&mut self.buf), std::mem::take(&mut self.live_mute));
                let started = self.start_scene(time_ns.saturating_sub(SCENE_LEAD_NS));
                (self.buf, self.live_mute) = (waiting, mute);
                started?;
            }
        }
        if let Some(tap) = &mut self.live {
            if !self.live_mute {
                tap.offer(self.channels_by_index[channel].id, time_ns, &self.buf);
            }
            if self.live_fold.pending() {
                let mut notes = vec![];
                self.live_fold.due(time_ns, &mut notes);
                self.offer_live_notes(&notes);
            }
        }
        self.written += 1;
        self.last_time_ns = self.last_time_ns.max(time_ns);
        if !self.reorder {
            return Self::write_now(&mut self.out, &mut self.channels_by_index[channel], time_ns, &self.buf);
        }
        self.held_order += 1;
        let c = &mut self.channels_by_index[channel];
        let key_ns = if one_producer { c.sort_key_ns.max(time_ns) } else { time_ns };
        c.sort_key_ns = key_ns;
        let held = Held { key_ns, order: self.held_order, time_ns, channel, data: self.buf.clone() };
        self.held.push(std::cmp::Reverse(held));
        if let TimeBase::Sim { .. } = self.time
            && !self.holding
        {
            // Lockstep: the newest sim time is how far the run has come.
            self.release(self.last_time_ns.saturating_sub(REORDER_WINDOW_NS))?;
        }
        Ok(())
    }

    fn write_now(
        writer: &mut writer::Out<W>,
        channel: &mut Channel,
        time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let header = MessageHeader {
            channel_id: channel.id,
            sequence: channel.written,
            log_time: time_ns,
            publish_time: time_ns,
        };
        writer.write(&header, data)?;
        channel.written = channel.written.wrapping_add(1);
        Ok(())
    }

    /// Writes the held messages stamped before `until_ns`, in time order.
    fn release(&mut self, until_ns: u64) -> Result<(), RecordError> {
        while let Some(first_ns) = self.held.peek().filter(|h| h.0.key_ns < until_ns).map(|h| h.0.time_ns) {
            if std::mem::take(&mut self.scene_start_due) {
                // All of the scene's start held before any is written (a lockstep `put`
                // releases as it goes), so they go out together, first.
                self.holding = true;
                let started = self.start_scene(first_ns.saturating_sub(SCENE_LEAD_NS));
                self.holding = false;
                started?;
                continue;
            }
            let std::cmp::Reverse(h) = self.held.pop().expect("peeked");
            Self::write_now(&mut self.out, &mut self.channels_by_index[h.channel], h.time_ns, &h.data)?;
        }
        Ok(())
    }

    /// Writes one rig message on its topic, in its catalogue encoding, with the Foxglove
    /// channels derived from it (the log line of an event).
    pub fn write<T: Message>(&mut self, topic: &Topic<T>, msg: &T) -> Result<(), RecordError> {
        let header = msg.header();
        let time_ns = self.time.sample_time(header, self.receive_mono_ns);
        let key = topic.key();
        let i = match self.rig.iter().position(|c| c.key == key) {
            Some(i) => i,
            None => {
                let name = format!("/{}", topic.name());
                let (schema, message_encoding) = match T::ENCODING {
                    Encoding::Protobuf => (proto::descriptor_set_with::<T>(self.floats), "protobuf"),
                };
                let interval_ns = self.log.interval_ns(&name);
                let mut metadata = BTreeMap::new();
                if self.floats == proto::Floats::Single {
                    metadata.insert(FLOATS_KEY.to_string(), "f32".to_string());
                }
                if let Some(hz) = self.log.max_rate_of(&name) {
                    metadata.insert(MAX_RATE_KEY.to_string(), hz.to_string());
                }
                let id =
                    self.create_channel(&name, T::SCHEMA_NAME, "protobuf", &schema, message_encoding, &metadata)?;
                self.channels_by_index.push(Channel::new(id, interval_ns));
                self.rig.push(RigChannel { key, channel: self.channels_by_index.len() - 1 });
                self.rig.len() - 1
            }
        };
        let channel = self.rig[i].channel;
        let kept = self.channels_by_index[channel].keeps(time_ns.saturating_sub(self.time.origin_ns()));
        if kept {
            self.buf.clear();
            match T::ENCODING {
                Encoding::Protobuf => proto::encode_with(msg, &mut self.buf, self.floats),
            }
            let one_producer = topic.sequence() == rig_contract::catalogue::Sequence::PerTopic;
            self.put(channel, time_ns, one_producer)?;
        }
        // The 3D view draws from every message, whatever the file keeps of its topic.
        if let Some(scene) = &mut self.scene {
            scene.observe(topic, msg, time_ns, &mut self.viewer_due);
            if !self.viewer_due.is_empty() {
                self.write_viewer(time_ns)?;
            }
        }
        // The run log's episodes see every sample too.
        self.observe_story(topic, msg, time_ns)?;
        let any = msg as &dyn std::any::Any;
        // Every cycle, kept or not: the period jitter is between consecutive cycles.
        let timing_us = any.downcast_ref::<LoopTiming>().and_then(|t| {
            let role = Role::ALL.into_iter().find(|r| topic.is(&rig_contract::topic::TIMING.of(*r)))?;
            Some((encode::timing_us_topic(role), self.timing_us.observe(role, t)))
        });
        if !kept {
            return Ok(());
        }
        if let Some(internals) = any.downcast_ref::<AttitudeInternals>()
            && topic.is(&rig_contract::topic::ATTITUDE_INTERNALS)
        {
            // A reference step's sample as a gap: the jump is no trajectory of the loop.
            let (phase, error) = self.phase_breaks.observe(internals);
            self.write_foxglove(encode::ATTITUDE_ERROR_TOPIC, time_ns, &error)?;
            self.write_viewer_rig(encode::PHASE_TOPIC, time_ns, &phase)?;
        }
        if let Some((us_topic, us)) = timing_us {
            self.write_viewer_rig(us_topic, time_ns, &us)?;
        }
        if let Some(actuation) = any.downcast_ref::<Actuation>()
            && topic.is(&rig_contract::topic::PLANT_ACTUATION)
        {
            self.write_viewer_rig(encode::ACTUATION_US_TOPIC, time_ns, &encode::actuation_us(actuation))?;
        }
        Ok(())
    }

    /// Writes a Foxglove message (`foxglove::schemas::*`) on a derived topic at `time_ns`.
    pub fn write_foxglove<M: foxglove::Encode>(
        &mut self,
        topic: &'static str,
        time_ns: u64,
        msg: &M,
    ) -> Result<(), RecordError> {
        self.write_derived(
            topic,
            time_ns,
            || (M::get_schema(), M::get_message_encoding()),
            |buf| msg.encode(buf).map_err(|e| e.to_string()),
        )
    }

    /// Writes a derived rig message (`encode::ViewerPhase`, ...) on `topic` at `time_ns`, in
    /// protobuf with its own schema, never rounded: the viewers' copy of figures the file has.
    fn write_viewer_rig<M: rig_contract::fields::Fields>(
        &mut self,
        topic: &'static str,
        time_ns: u64,
        msg: &M,
    ) -> Result<(), RecordError> {
        let schema = || {
            let schema = foxglove::Schema {
                name: encode::derived_schema_name::<M>(),
                encoding: "protobuf".to_string(),
                data: Cow::Owned(proto::descriptor_set::<M>()),
            };
            (Some(schema), "protobuf".to_string())
        };
        self.write_derived(topic, time_ns, schema, |buf| {
            proto::encode(msg, buf);
            Ok(())
        })
    }

    /// Writes what `encode` makes on a derived topic, creating its channel with `schema` first.
    fn write_derived(
        &mut self,
        topic: &'static str,
        time_ns: u64,
        schema: impl FnOnce() -> (Option<foxglove::Schema>, String),
        encode: impl FnOnce(&mut Vec<u8>) -> Result<(), String>,
    ) -> Result<(), RecordError> {
        let i = match self.derived.iter().position(|c| c.topic == topic) {
            Some(i) => i,
            None => {
                let (schema, encoding) = schema();
                let schema = schema.unwrap_or_else(|| foxglove::Schema {
                    name: String::new(),
                    encoding: String::new(),
                    data: Cow::Borrowed(&[]),
                });
                let id = self.create_channel(
                    topic,
                    &schema.name,
                    &schema.encoding,
                    &schema.data,
                    &encoding,
                    &BTreeMap::new(),
                )?;
                self.channels_by_index.push(Channel::new(id, None));
                self.derived.push(DerivedChannel { topic, channel: self.channels_by_index.len() - 1 });
                self.derived.len() - 1
            }
        };
        self.buf.clear();
        encode(&mut self.buf).map_err(|reason| RecordError::Encode { topic: topic.to_string(), reason })?;
        // Derived channels follow their sources' times (`/log` has every producer's events).
        self.put(self.derived[i].channel, time_ns, false)
    }

    /// Writes the scene's first messages (the static frames, the vehicle's first transform) at
    /// `time_ns`, [`SCENE_LEAD_NS`] before the log's first message: a viewer opening the log at
    /// its start, or seeking to any time, has the whole frame tree.
    fn start_scene(&mut self, time_ns: u64) -> Result<(), RecordError> {
        let mut start = vec![];
        if let Some(scene) = &mut self.scene {
            scene.start(time_ns, &mut start);
        }
        for (topic, m) in &start {
            self.write_derived(
                topic,
                time_ns,
                || (m.schema(), "protobuf".to_string()),
                |buf| m.encode(buf).map_err(|e| e.to_string()),
            )?;
        }
        Ok(())
    }

    /// Writes the 3D view's messages the scene has made.
    fn write_viewer(&mut self, time_ns: u64) -> Result<(), RecordError> {
        let due = std::mem::take(&mut self.viewer_due);
        for (topic, m) in &due {
            self.write_derived(
                topic,
                time_ns,
                || (m.schema(), "protobuf".to_string()),
                |buf| m.encode(buf).map_err(|e| e.to_string()),
            )?;
        }
        self.viewer_due = due;
        self.viewer_due.clear();
        Ok(())
    }

    /// A line in the run's Foxglove log from the recorder itself (gaps, rejected messages), at
    /// the receive time.
    pub fn log(&mut self, foxglove_level: u32, text: &str) -> Result<(), RecordError> {
        let t = self.time.sample_time(&Header::default(), self.receive_mono_ns);
        self.log_at("recorder", foxglove_level, text, t)
    }

    /// Hands a sample to the run log's episodes and writes the lines of those it closed.
    fn observe_story<T: Message>(&mut self, topic: &Topic<T>, msg: &T, time_ns: u64) -> Result<(), RecordError> {
        let any = msg as &dyn std::any::Any;
        if let Some(t) = any.downcast_ref::<LoopTiming>() {
            self.story.timing(time_ns, t, &mut self.story_due);
        } else if let Some(c) = any.downcast_ref::<RotorCommand>()
            && topic.is(&rig_contract::topic::ROTOR_COMMAND)
        {
            self.story.command(time_ns, c, &mut self.story_due);
        } else if let Some(e) = any.downcast_ref::<RunEvent>() {
            // A loop's miss events are told by its episodes, a failsafe's cause and action in one line.
            self.story.event(time_ns, e, &mut self.story_due);
        }
        for line in std::mem::take(&mut self.story_due) {
            self.tell(&line)?;
        }
        Ok(())
    }

    /// Writes a line of the story: to the run log, and to the plots' event timeline
    /// ([`encode::EVENTS_TOPIC`]) when it is such an event, at the line's time (an episode's is
    /// when it closed: log times only grow within a chunk), its label saying when it started.
    fn tell(&mut self, line: &story::Line) -> Result<(), RecordError> {
        self.log_at(line.name, line.level, &line.text, line.time_ns)?;
        if let Some(mark) = line.mark(self.time.origin_ns()) {
            let event = encode::log_line(line.name, line.level, &mark, line.time_ns);
            self.write_foxglove(encode::EVENTS_TOPIC, line.time_ns, &event)?;
        }
        Ok(())
    }

    /// Writes a line of the run's log (`foxglove_level`: 1 debug .. 5 fatal): to the file always,
    /// to the live view unless [`story::LiveFold`] folds it.
    fn log_at(&mut self, name: &str, foxglove_level: u32, text: &str, time_ns: u64) -> Result<(), RecordError> {
        if self.live.is_some() {
            let mut notes = vec![];
            self.live_mute = !self.live_fold.pass(name, foxglove_level, time_ns, &mut notes);
            self.offer_live_notes(&notes);
        }
        let line = encode::log_line(name, foxglove_level, text, time_ns);
        let r = self.write_foxglove(encode::LOG_TOPIC, time_ns, &line);
        self.live_mute = false;
        r
    }

    /// The live view's notes of folded log lines (the file has the lines themselves).
    fn offer_live_notes(&mut self, notes: &[story::Line]) {
        let log = self.derived.iter().find(|c| c.topic == encode::LOG_TOPIC);
        let (Some(log), Some(tap)) = (log, &mut self.live) else { return };
        let id = self.channels_by_index[log.channel].id;
        let mut buf = Vec::new();
        for n in notes {
            buf.clear();
            if foxglove::Encode::encode(&encode::log_line(n.name, n.level, &n.text, n.time_ns), &mut buf).is_ok() {
                tap.offer(id, n.time_ns, &buf);
            }
        }
    }

    /// The end of the log: the lines of episodes still open, and the live view's last notes.
    fn close_story(&mut self) -> Result<(), RecordError> {
        let end_ns = self.last_time_ns;
        let mut lines = vec![];
        self.story.finish(end_ns, &mut lines);
        for line in lines {
            self.tell(&line)?;
        }
        let mut notes = vec![];
        self.live_fold.finish(end_ns, &mut notes);
        self.offer_live_notes(&notes);
        Ok(())
    }

    /// Writes file-level metadata (the scenario, the revision, the settings in effect).
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<(), RecordError> {
        self.out.metadata(mcap::records::Metadata { name: name.to_string(), metadata: entries })
    }

    /// Attaches a file to the log (the scenario as run, the summary, the run's layout), stamped
    /// at `time_ns`, so one file carries the run.
    pub fn attach(&mut self, name: &str, media_type: &str, time_ns: u64, data: &[u8]) -> Result<(), RecordError> {
        self.out.attach(name, media_type, time_ns, data)
    }

    /// Attaches the run's files and finishes the log: one file carries the run.
    pub fn finish_run(mut self, files: &RunFiles) -> Result<u64, RecordError> {
        self.close_story()?;
        self.release(u64::MAX)?;
        if self.log.reduces() {
            // Metadata, not only the attachment: the readers that must not recompute it from the
            // reduced samples (`rig report`) read metadata, which the summary section indexes.
            self.metadata(SUMMARY_METADATA, BTreeMap::from([("summary".to_string(), files.summary.to_string())]))?;
        }
        let t = self.last_time_ns;
        self.attach(SCENARIO_ATTACHMENT, "application/toml", t, files.scenario.as_bytes())?;
        self.attach(SUMMARY_ATTACHMENT, "application/json", t, files.summary.as_bytes())?;
        self.attach(LAYOUT_ATTACHMENT, "application/json", t, files.layout.as_bytes())?;
        self.finish()
    }

    /// Closes the current chunk: everything written so far survives a crash (realtime messages
    /// still in the reorder window go out with a later chunk).
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.out.flush()
    }

    /// Finishes the file (summary and index).
    pub fn finish(mut self) -> Result<u64, RecordError> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.close_story()?;
        self.release(u64::MAX)?;
        self.out.finish()?;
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

    /// The log times of each topic of an MCAP file's bytes.
    fn times_by_topic(buf: &[u8]) -> BTreeMap<String, Vec<u64>> {
        let reader = read::LogReader::from_source(buf, "the log").unwrap();
        let mut by = BTreeMap::<String, Vec<u64>>::new();
        for m in reader.messages() {
            by.entry(m.topic.clone()).or_default().push(m.log_time);
        }
        by
    }

    #[test]
    fn the_frame_tree_is_in_the_log_at_its_first_time_whatever_arrives_first() {
        // GIVEN a realtime recorder whose first message is a plant state at 5 ms, then the
        // processes' startup events stamped earlier (1 ms and 3 ms), as a realtime run's are
        let path = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/default.toml"));
        let s = rig_contract::scenario::Scenario::load(&path).unwrap();
        let (t0_mono, t0_utc) = (1_000_000_000, 1_700_000_000_000_000_000);
        let ms = |k: u64| Header { seq: k, sim_time_ns: k * 1_000_000, mono_time_ns: t0_mono + k * 1_000_000 };
        let mut buf = Vec::new();
        {
            let time = TimeBase::Monotonic { t0_mono_ns: t0_mono, t0_utc_ns: t0_utc };
            let mut sink =
                McapSink::new(&mut buf, time).unwrap().with_scene(scene::Scene::for_scenario(&s)).with_reorder();
            sink.set_receive_time(t0_mono + 6_000_000);
            sink.plant_state(&PlantState { header: ms(5), attitude_wxyz: [1.0, 0.0, 0.0, 0.0], ..Default::default() });
            sink.run_event(&RunEvent::new(ms(1), Role::Attitude, 1, 1, "attitude-ctl started"));
            sink.run_event(&RunEvent::new(ms(3), Role::Plant, 1, 1, "plant started"));
            sink.set_receive_time(t0_mono + 2_000_000_000);
            sink.finish().unwrap();
        }
        // THEN the static frames and the vehicle's first transform open the log, just before
        // its earliest event
        let by = times_by_topic(&buf);
        let first = by.values().flatten().min().copied().unwrap();
        assert_eq!(first, t0_utc + 1_000_000 - SCENE_LEAD_NS);
        assert_eq!(by["/run/events"][0], t0_utc + 1_000_000, "the earliest event");
        assert_eq!(by["/tf_static"], [first]);
        assert_eq!(by["/tf"][0], first);
        assert_eq!(by["/tf"][1], t0_utc + 5_000_000, "then the state's own frame");
        // and the transforms carry that time too (a viewer looks frames up by their stamp)
        let reader = read::LogReader::from_source(buf.as_slice(), "the log").unwrap();
        let tf = reader.messages().find(|m| m.topic == "/tf_static").unwrap();
        use foxglove::Decode;
        let tf = foxglove::schemas::FrameTransforms::decode(tf.data.as_slice()).unwrap();
        assert_eq!(tf.transforms.len(), 4);
        assert!(tf.transforms.iter().all(|t| t.timestamp.unwrap().total_nanos() == first));
    }

    #[test]
    fn a_lockstep_log_opens_with_its_frame_tree_and_its_times_only_grow() {
        // GIVEN a lockstep recorder (reordering on sim time, releasing as it goes): a note at 0,
        // then 400 ms of states, whose first ones leave the buffer while later ones come in
        let path = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/default.toml"));
        let s = rig_contract::scenario::Scenario::load(&path).unwrap();
        let start = 1_700_000_000_000_000_000;
        let mut buf = Vec::new();
        {
            let mut sink = McapSink::new(&mut buf, TimeBase::Sim { start_utc_ns: start })
                .unwrap()
                .with_scene(scene::Scene::for_scenario(&s))
                .with_reorder();
            sink.log(2, "recorder started").unwrap();
            for k in 0..400 {
                let h = Header { seq: k, sim_time_ns: k * 1_000_000, mono_time_ns: 0 };
                sink.plant_state(&PlantState { header: h, attitude_wxyz: [1.0, 0.0, 0.0, 0.0], ..Default::default() });
            }
            sink.finish().unwrap();
        }
        // THEN in file order the frame tree comes first and no log time goes back (a chunk's
        // times must only grow: the MCAP doctor's NON_MONOTONIC_LOG_TIME)
        let in_file: Vec<(String, u64)> = mcap::MessageStream::new(&buf)
            .unwrap()
            .map(|m| m.map(|m| (m.channel.topic.clone(), m.log_time)).unwrap())
            .collect();
        assert_eq!(in_file[0], ("/tf_static".to_string(), start - SCENE_LEAD_NS));
        assert_eq!(in_file[1], ("/tf".to_string(), start - SCENE_LEAD_NS));
        assert!(in_file.windows(2).all(|w| w[0].1 <= w[1].1), "{:?}", &in_file[..12]);
    }

    #[test]
    fn a_sim_log_has_its_frame_tree_at_its_first_time() {
        let path = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/default.toml"));
        let s = rig_contract::scenario::Scenario::load(&path).unwrap();
        let start = 1_700_000_000_000_000_000;
        let mut buf = Vec::new();
        {
            let mut sink = McapSink::new(&mut buf, TimeBase::Sim { start_utc_ns: start })
                .unwrap()
                .with_scene(scene::Scene::for_scenario(&s));
            // `rig sim` opens its log with a line, then the first state at its sim time
            sink.log(2, "rig sim: scenario `default`, 10 s").unwrap();
            for k in 0..3 {
                let h = Header { seq: k, sim_time_ns: k * 1_000_000, mono_time_ns: 0 };
                sink.plant_state(&PlantState { header: h, attitude_wxyz: [1.0, 0.0, 0.0, 0.0], ..Default::default() });
            }
            sink.finish().unwrap();
        }
        let by = times_by_topic(&buf);
        assert_eq!(by["/log"], [start], "the first line after the log's first time, read once");
        assert_eq!(by["/tf_static"], [start - SCENE_LEAD_NS]);
        assert_eq!(by["/tf"][0], start - SCENE_LEAD_NS);
    }

    #[test]
    fn a_reduced_log_thins_on_log_time_rounds_floats_and_says_so() {
        let log = rig_contract::scenario::LogConfig {
            floats: rig_contract::scenario::LogFloats::F32,
            max_rate_hz: None,
            topic_max_rate_hz: BTreeMap::from([("plant/state".into(), 250.0), ("attitude/internals".into(), 500.0)]),
        };
        let start = 1_700_000_000_000_000_000;
        let mut buf = Vec::new();
        {
            let mut sink = McapSink::new(&mut buf, TimeBase::Sim { start_utc_ns: start }).unwrap().with_log(&log);
            for i in 0..100u64 {
                let h = Header { seq: i, sim_time_ns: i * 1_000_000, mono_time_ns: 0 };
                sink.plant_state(&PlantState {
                    header: h,
                    position_m: [i as f64 / 3.0, 0.0, 1.0],
                    ..Default::default()
                });
                sink.attitude_internals(&AttitudeInternals {
                    header: h,
                    pitch: AxisInternals { e: 0.1 * i as f64, ..Default::default() },
                    ..Default::default()
                });
                sink.rotor_command(&RotorCommand { header: h, ..Default::default() });
                if i == 50 {
                    sink.run_event(&RunEvent::new(h, Role::Plant, 1, 2, "kept"));
                }
            }
            if let Some(e) = sink.take_error() {
                panic!("{e}");
            }
            sink.finish_run(&RunFiles { scenario: "", summary: "{\"the\": \"summary\"}", layout: "{}" }).unwrap();
        }
        let reader = read::LogReader::from_source(buf.as_slice(), "the log").unwrap();
        let mut stream = reader.messages();
        let mut per_topic: BTreeMap<String, Vec<(u64, u32)>> = BTreeMap::new();
        for m in stream.by_ref() {
            per_topic.entry(m.topic.clone()).or_default().push((m.log_time - start, m.sequence));
        }
        let ms = |v: &[(u64, u32)]| v.iter().map(|(t, _)| t / 1_000_000).collect::<Vec<_>>();
        // 250 Hz: the first message of every 4 ms; 500 Hz: of every 2 ms; the rest all.
        let states = &per_topic["/plant/state"];
        assert_eq!(ms(states), (0..100).step_by(4).collect::<Vec<_>>());
        assert_eq!(ms(&per_topic["/attitude/internals"]), (0..100).step_by(2).collect::<Vec<_>>());
        assert_eq!(per_topic["/attitude/rotor_command"].len(), 100);
        assert_eq!(per_topic["/run/events"].len(), 1);
        assert_eq!(per_topic[encode::ATTITUDE_ERROR_TOPIC].len(), 50, "the viewer's copy follows its source");
        for (topic, v) in &per_topic {
            let seqs: Vec<u32> = v.iter().map(|(_, s)| *s).collect();
            assert_eq!(seqs, (0..v.len() as u32).collect::<Vec<_>>(), "{topic}: sequences count what is logged");
        }
        let meta = |topic: &str| stream.channel(topic).unwrap().metadata.clone();
        assert_eq!(meta("/plant/state").get(FLOATS_KEY).map(String::as_str), Some("f32"));
        assert_eq!(meta("/plant/state").get(MAX_RATE_KEY).map(String::as_str), Some("250"));
        assert_eq!(meta("/attitude/rotor_command").get(MAX_RATE_KEY), None);
        assert!(meta(encode::ATTITUDE_ERROR_TOPIC).is_empty(), "Foxglove's own types are never rounded");
        assert_eq!(reader.metadata()[SUMMARY_METADATA]["summary"], "{\"the\": \"summary\"}");
        let back: Vec<PlantState> = read_topic(&buf, &topic::PLANT_STATE).unwrap();
        assert_eq!(back[1].position_m[0], f64::from((4.0f64 / 3.0) as f32), "decoded as the nearest f32");
        assert_ne!(back[1].position_m[0], 4.0 / 3.0);
    }

    #[test]
    fn the_viewer_copies_follow_their_sources_and_the_jitter_sees_every_cycle() {
        // Timing thinned to 250 Hz: the µs copy follows what is kept, its jitter every cycle.
        let log = rig_contract::scenario::LogConfig {
            topic_max_rate_hz: BTreeMap::from([("timing/attitude-ctl".into(), 250.0)]),
            ..Default::default()
        };
        let start = 1_700_000_000_000_000_000;
        let mut buf = Vec::new();
        {
            let mut sink = McapSink::new(&mut buf, TimeBase::Sim { start_utc_ns: start }).unwrap().with_log(&log);
            for i in 0..20u64 {
                let h = Header { seq: i, sim_time_ns: i * 1_000_000, mono_time_ns: 0 };
                // Wakes alternate 10 us and 30 us late: every interval is 20 us off the period.
                let late = if i % 2 == 0 { 10_000 } else { 30_000 };
                let release_ns = i * 1_000_000;
                sink.loop_timing(&LoopTiming {
                    header: h,
                    role: Role::Attitude as u32,
                    cycle: i,
                    release_ns,
                    wake_ns: release_ns + late,
                    wake_latency_ns: late,
                    ..Default::default()
                });
                let pitch = AxisInternals { e: 0.1, e_dot: 0.3, s: 0.5, ..Default::default() };
                sink.attitude_internals(&AttitudeInternals { header: h, pitch, ..Default::default() });
                sink.actuation(&Actuation { header: h, latency_ns: 250_000, ..Default::default() });
            }
            sink.finish().unwrap();
        }
        let log = read::read(&buf).unwrap();
        let derived = |topic: &str| -> Vec<serde_json::Value> {
            let msgs = log.messages.iter().filter(|m| m.topic == topic);
            msgs.map(|m| encode::derived_as_json(topic, &m.data).unwrap().unwrap()).collect()
        };
        let timing = derived(encode::timing_us_topic(Role::Attitude));
        assert_eq!(timing.len(), 5, "one per kept cycle (every 4 ms)");
        assert_eq!(timing[1]["wake_latency_us"], 10.0);
        // Cycle 4 after cycle 3 (not kept): 10 us late after 30 us late.
        assert_eq!(timing[1]["period_jitter_us"], -20.0);
        let phase = derived(encode::PHASE_TOPIC);
        assert_eq!(phase.len(), 20, "one per internals message");
        assert!((phase[0]["pitch"]["e_dot_on_s0"].as_f64().unwrap() - -0.2).abs() < 1e-12, "e_dot - s");
        assert_eq!(derived(encode::ACTUATION_US_TOPIC)[0]["latency_us"], 250.0);
        let reader = read::LogReader::from_source(buf.as_slice(), "the log").unwrap();
        let mut stream = reader.messages();
        stream.by_ref().for_each(drop);
        assert_eq!(stream.channel(encode::PHASE_TOPIC).unwrap().schema_name, "rig.ViewerPhase");
        assert_eq!(stream.channel("/viewer/timing_us/attitude-ctl").unwrap().schema_name, "rig.ViewerTiming");
    }

    /// A file shared with the test, that fills after `room` bytes (`usize::MAX`: never).
    #[derive(Clone)]
    struct Disk(std::sync::Arc<std::sync::Mutex<(Vec<u8>, usize)>>);

    impl Disk {
        fn with_room(room: usize) -> Self {
            Self(std::sync::Arc::new(std::sync::Mutex::new((vec![], room))))
        }
        fn bytes(&self) -> Vec<u8> {
            self.0.lock().unwrap().0.clone()
        }
    }

    impl Write for Disk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let mut d = self.0.lock().unwrap();
            if buf.len() > d.1 {
                return Err(std::io::ErrorKind::StorageFull.into());
            }
            d.1 -= buf.len();
            d.0.extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// Several channels (more messages than a batch holds, some after a flush), metadata, a log
    /// line and attachments: what a run writes.
    fn a_run(mut sink: McapSink<Disk>) -> Result<u64, RecordError> {
        sink.metadata("rig.run", BTreeMap::from([("mode".to_string(), "sim".to_string())]))?;
        for i in 0..20_000u64 {
            let h = Header { seq: i, sim_time_ns: i * 100_000, mono_time_ns: 0 };
            sink.plant_state(&PlantState { header: h, position_m: [i as f64 * 1e-3, 0.1, 10.0], ..Default::default() });
            if i % 10 == 0 {
                sink.rotor_command(&RotorCommand {
                    header: h,
                    rotor_rpm: [6000.0 + i as f64; 4],
                    ..Default::default()
                });
            }
            if i == 7_000 {
                sink.log(2, "halfway")?;
                sink.flush()?;
            }
        }
        if let Some(e) = sink.take_error() {
            return Err(e);
        }
        sink.finish_run(&RunFiles { scenario: "name = \"x\"", summary: "{}", layout: "{}" })
    }

    #[test]
    fn the_writer_thread_writes_the_inline_writers_file() {
        let time = TimeBase::Sim { start_utc_ns: 1_700_000_000_000_000_000 };
        let (inline, threaded) = (Disk::with_room(usize::MAX), Disk::with_room(usize::MAX));
        let n = a_run(McapSink::new(inline.clone(), time).unwrap()).unwrap();
        assert_eq!(a_run(McapSink::with_writer_thread(threaded.clone(), time).unwrap()).unwrap(), n);
        assert!(inline.bytes().len() > 2 * writer::BATCH_BYTES, "more than one batch went to the thread");
        assert!(inline.bytes() == threaded.bytes(), "the same bytes");
        assert_eq!(read_topic(&threaded.bytes(), &topic::PLANT_STATE).unwrap().len(), 20_000);
    }

    #[test]
    fn a_full_disk_under_the_writer_thread_is_its_first_error_and_keeps_what_was_written() {
        let time = TimeBase::Sim { start_utc_ns: 1_700_000_000_000_000_000 };
        let whole = Disk::with_room(usize::MAX);
        a_run(McapSink::new(whole.clone(), time).unwrap()).unwrap();
        let whole = whole.bytes();
        for room in [100, whole.len() / 3, whole.len() - 10] {
            let disk = Disk::with_room(room);
            let e = match McapSink::with_writer_thread(disk.clone(), time) {
                Err(e) => e,
                Ok(sink) => a_run(sink).expect_err("the disk is full"),
            };
            let io = std::iter::successors(Some(&e as &dyn std::error::Error), |e| e.source())
                .find_map(|e| e.downcast_ref::<std::io::Error>())
                .unwrap_or_else(|| panic!("{room}: not an I/O error: {e:?}"));
            assert_eq!(io.kind(), std::io::ErrorKind::StorageFull, "{room}: {e}");
            let kept = disk.bytes();
            assert!(!kept.is_empty() && whole.starts_with(&kept), "{room}: what was written is the file's start");
        }
    }
}
