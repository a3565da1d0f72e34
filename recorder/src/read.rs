//! Reading a run's log back without trusting it, in bounded memory.
//!
//! [`LogReader::open`] makes a first, cheap pass over the file's records (it seeks over chunk
//! bodies): the metadata, the footer and the summary. [`LogReader::messages`] then streams the
//! messages one chunk at a time, checking each chunk's CRC, the data section's CRC, the message
//! indexes and the summary against what the data holds. A log ends in one of three states
//! ([`LogState`]): finished, unfinished (a killed recorder: whole chunks, no summary) or damaged,
//! in which case every region that could not be read is a [`Damage`] naming its chunk, bytes, time
//! span and the messages lost. A damaged chunk is skipped and reading goes on at the next record
//! (found by scanning when the damage hides where it is).
//!
//! One concern a file: `damage` what a log lost and the `rig.losses` record that carries it into
//! a rewritten log, `walk` the records of the data section and the resynchronisation after bytes
//! that are none, `outline` the first pass, `stream` the second and its damage accounting.
//! [`crate::mcap_read`] parses each record.

use std::collections::BTreeMap;
use std::fs::File;
use std::io;
use std::path::Path;

use serde::Serialize;

use crate::mcap_read::{self as mr, MAGIC};

mod damage;
mod outline;
mod stream;
mod walk;

pub use damage::{Damage, DamageKind, LOSSES_METADATA, losses, losses_metadata};
pub use outline::{Outline, SummaryIndex};
pub use stream::Messages;

/// Whether a logged topic (`/plant/state`) is the bus topic `topic` (`plant/state`).
pub fn same_topic(logged: &str, topic: &str) -> bool {
    logged == topic || logged.strip_prefix('/') == Some(topic)
}

/// How a logged message's bytes are encoded (its channel's MCAP message encoding).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageEncoding {
    /// Logs from this version on (docs/decisions/0021-log-encoding.md).
    Protobuf,
    /// Protobuf with every `f64` field a `float` (`[log] floats = "f32"`, decision 0026).
    ProtobufSingleFloats,
    /// Logs written before the protobuf encoding (encoding version 1): still read.
    Json,
    /// Anything else: a foreign log's own.
    Other,
}

impl MessageEncoding {
    pub fn of(mcap_message_encoding: &str) -> Self {
        match mcap_message_encoding {
            "protobuf" => Self::Protobuf,
            "json" => Self::Json,
            _ => Self::Other,
        }
    }
}

/// One message as logged.
#[derive(Debug, Clone)]
pub struct Logged {
    pub topic: String,
    pub schema_name: String,
    pub encoding: MessageEncoding,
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
    /// The channel's own metadata (what `[log]` did to it: [`crate::FLOATS_KEY`],
    /// [`crate::MAX_RATE_KEY`]).
    pub metadata: BTreeMap<String, String>,
}

/// What a log is, once read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LogState {
    /// Footer, summary and data all there and in agreement.
    Finished,
    /// Whole records up to where the file ends, no summary: a recorder that was killed.
    Unfinished,
    /// Something in the file is not what was written: see its [`Damage`].
    Damaged,
}

/// Why a log could not be read at all.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {path}: {source}")]
    Io { path: String, source: io::Error },
    #[error("{path} is not a regular file (a log is a run's run.mcap)")]
    NotAFile { path: String },
    #[error("{path} is not an MCAP log: {why}")]
    NotMcap { path: String, why: String },
}

/// Bytes to read from: a file, or bytes in memory.
pub trait Source {
    fn size(&self) -> u64;
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> io::Result<()>;
}

impl Source for &[u8] {
    fn size(&self) -> u64 {
        self.len() as u64
    }
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> io::Result<()> {
        let start = usize::try_from(offset).map_err(|_| io::ErrorKind::UnexpectedEof)?;
        let src =
            start.checked_add(buf.len()).and_then(|end| self.get(start..end)).ok_or(io::ErrorKind::UnexpectedEof)?;
        buf.copy_from_slice(src);
        Ok(())
    }
}

/// A log file, read with `pread`: no seeking state, no whole-file buffer.
pub struct FileSource {
    file: File,
    size: u64,
}

impl Source for FileSource {
    fn size(&self) -> u64 {
        self.size
    }
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> io::Result<()> {
        std::os::unix::fs::FileExt::read_exact_at(&self.file, buf, offset)
    }
}

fn read_vec<S: Source>(src: &S, offset: u64, len: u64) -> io::Result<Vec<u8>> {
    // Callers bound `len` by the file's size and `MAX_RECORD`.
    let mut buf = vec![0u8; len as usize];
    src.read_at(offset, &mut buf)?;
    Ok(buf)
}

/// What the file is, from its first bytes, for a file that is not MCAP.
fn not_mcap_why(first: &[u8], size: u64) -> String {
    if size == 0 {
        return "the file is empty".into();
    }
    if MAGIC.starts_with(first) {
        return format!("it is {size} bytes long, cut within the MCAP magic");
    }
    if first.starts_with(b"\x89PNG") {
        return "it is a PNG image".into();
    }
    let shown: String = first.iter().take(8).map(|b| if b.is_ascii_graphic() { *b as char } else { '.' }).collect();
    if first.iter().all(|b| b.is_ascii() && (!b.is_ascii_control() || b.is_ascii_whitespace())) {
        return format!("it is text (starts with `{shown}`), without the MCAP magic");
    }
    format!("it does not start with the MCAP magic (its first bytes: `{shown}`)")
}

/// A log opened for reading: its outline read, its messages to stream.
pub struct LogReader<S: Source> {
    src: S,
    name: String,
    outline: Outline,
}

impl LogReader<FileSource> {
    /// Opens a log file (a regular file only: a FIFO or a device would block or read forever).
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let name = path.display().to_string();
        let io = |source| ReadError::Io { path: name.clone(), source };
        let meta = std::fs::metadata(path).map_err(io)?;
        if !meta.is_file() {
            return Err(ReadError::NotAFile { path: name });
        }
        let file = File::open(path).map_err(io)?;
        let size = file.metadata().map_err(io)?.len();
        Self::from_source(FileSource { file, size }, &name)
    }
}

impl<S: Source> LogReader<S> {
    /// Reads the outline of the log in `src`, named `name` in messages.
    pub fn from_source(src: S, name: &str) -> Result<Self, ReadError> {
        let io = |source| ReadError::Io { path: name.to_string(), source };
        let mut first = vec![0u8; src.size().min(64) as usize];
        src.read_at(0, &mut first).map_err(io)?;
        if !first.starts_with(MAGIC) {
            return Err(ReadError::NotMcap { path: name.to_string(), why: not_mcap_why(&first, src.size()) });
        }
        let outline = outline::outline(&src).map_err(io)?;
        Ok(Self { src, name: name.to_string(), outline })
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn metadata(&self) -> &BTreeMap<String, BTreeMap<String, String>> {
        &self.outline.metadata
    }
    /// The file has its footer (the recorder finished it).
    pub fn finished(&self) -> bool {
        self.outline.finished
    }
    pub fn outline(&self) -> &Outline {
        &self.outline
    }

    /// The messages, in file order, one chunk in memory at a time.
    pub fn messages(&self) -> Messages<'_, S> {
        Messages::new(ReaderRef::Borrowed(self))
    }

    /// The messages, owning the reader: for a stream that outlives the scope that opened the log
    /// (timing replay reads the log while it flies).
    pub fn into_messages(self) -> Messages<'static, S> {
        Messages::new(ReaderRef::Owned(std::rc::Rc::new(self)))
    }
}

/// The reader a stream reads from: borrowed, or owned by the stream.
enum ReaderRef<'r, S: Source> {
    Borrowed(&'r LogReader<S>),
    Owned(std::rc::Rc<LogReader<S>>),
}

impl<S: Source> Clone for ReaderRef<'_, S> {
    fn clone(&self) -> Self {
        match self {
            Self::Borrowed(r) => Self::Borrowed(r),
            Self::Owned(r) => Self::Owned(r.clone()),
        }
    }
}

impl<S: Source> std::ops::Deref for ReaderRef<'_, S> {
    type Target = LogReader<S>;
    fn deref(&self) -> &LogReader<S> {
        match self {
            Self::Borrowed(r) => r,
            Self::Owned(r) => r,
        }
    }
}

/// How a whole read went.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReadOutcome {
    pub state: LogState,
    pub damage: Vec<Damage>,
    /// Messages read.
    pub messages: u64,
    /// The log's first time (ns), to give damage as seconds into the log.
    pub start_ns: Option<u64>,
}

impl ReadOutcome {
    /// Every damage on its own line.
    pub fn describe(&self) -> String {
        self.damage.iter().map(|d| format!("  {}\n", d.describe(self.start_ns))).collect()
    }

    /// Messages known to be lost, and whether some damage lost an unknown number more.
    pub fn lost(&self) -> (u64, bool) {
        let known = self.damage.iter().filter_map(|d| d.messages_lost).sum();
        (known, self.damage.iter().any(|d| d.messages_lost.is_none()))
    }
}

/// What a log holds, whole in memory (tests and small files; commands stream with [`LogReader`]).
#[derive(Debug)]
pub struct Log {
    pub messages: Vec<Logged>,
    /// Channels in the order of their first message.
    pub channels: Vec<ChannelInfo>,
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Whether the file was finished (has its footer): `false` for a recorder that was killed.
    pub finished: bool,
    pub outcome: ReadOutcome,
    /// The attachments (the run's scenario, summary and layout).
    pub attachments: Vec<mr::Attachment>,
}

impl Log {
    /// Decodes every message of `topic` as `T`.
    pub fn decode<T: rig_contract::Message>(&self, topic: &rig_contract::topic::Topic<T>) -> Result<Vec<T>, String> {
        let topic = &topic.name();
        self.messages.iter().filter(|m| same_topic(&m.topic, topic)).map(crate::encode::decode).collect()
    }
}

/// Reads a log's bytes whole: every readable message, and what could not be read.
pub fn read(bytes: &[u8]) -> Result<Log, String> {
    let reader = LogReader::from_source(bytes, "the log").map_err(|e| e.to_string())?;
    let mut stream = reader.messages();
    let mut messages = vec![];
    let mut channels: Vec<ChannelInfo> = vec![];
    while let Some(m) = stream.next() {
        if !channels.iter().any(|c| c.topic == m.topic)
            && let Some(c) = stream.channel(&m.topic)
        {
            channels.push(c.clone());
        }
        messages.push(m);
    }
    let attachments = stream.attachments().to_vec();
    let outcome = stream.finish().map_err(|e| e.to_string())?;
    let metadata = reader.outline.metadata.clone();
    Ok(Log { messages, channels, metadata, finished: reader.finished(), outcome, attachments })
}

#[cfg(test)]
mod tests;
