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

use std::collections::BTreeMap;
use std::fs::File;
use std::io;
use std::path::Path;

use serde::Serialize;

use crate::mcap_read::{self as mr, HEAD_LEN, MAGIC, MAX_RECORD, Malformed, op};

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

/// What a damaged region held, where it matters beyond its messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DamageKind {
    /// Chunks, messages, indexes, the summary: see `messages_lost`.
    Data,
    /// A metadata record (the scenario, how the run ended...) is lost.
    Metadata,
    /// The data section's CRC fails where no chunk does: metadata may be wrong.
    Unlocated,
    /// Lost before this file was written: a log rewritten without its damage (`rig recover`)
    /// names each span it dropped in its [`LOSSES_METADATA`] record, and reads as partial.
    Dropped,
}

/// The metadata record of a rewritten log naming what it lost (each span: kind, what, chunk,
/// bytes and times in the log it was rewritten from, messages lost). A reader turns it back into
/// [`Damage`] of kind [`DamageKind::Dropped`], so the log reads as partial as the damaged one did.
pub const LOSSES_METADATA: &str = "rig.losses";

/// The [`LOSSES_METADATA`] record for `damage` (of a log whose first time was `start_ns`).
pub fn losses_metadata(damage: &[Damage], start_ns: Option<u64>) -> BTreeMap<String, String> {
    let mut m = BTreeMap::from([("spans".to_string(), damage.len().to_string())]);
    if let Some(t) = start_ns {
        m.insert("log_start_ns".into(), t.to_string());
    }
    let opt = |v: Option<u64>| v.map_or_else(|| "unknown".to_string(), |v| v.to_string());
    for (i, d) in damage.iter().enumerate() {
        let kind = match d.kind {
            DamageKind::Data => "data",
            DamageKind::Metadata => "metadata",
            DamageKind::Unlocated => "unlocated",
            DamageKind::Dropped => "dropped",
        };
        for (k, v) in [
            ("kind", kind.to_string()),
            ("what", d.what.clone()),
            ("offset", d.offset.to_string()),
            ("end_offset", d.end_offset.to_string()),
            ("chunk", opt(d.chunk)),
            ("start_ns", opt(d.start_ns)),
            ("end_ns", opt(d.end_ns)),
            ("messages_lost", opt(d.messages_lost)),
        ] {
            m.insert(format!("{i}.{k}"), v);
        }
    }
    m
}

/// The spans a [`LOSSES_METADATA`] record names, as damage, and the first time of the log they
/// were lost from. A record that cannot be read is one span of unknown size: what the log lost
/// is then unknown, never nothing.
pub fn losses(record: &BTreeMap<String, String>) -> (Vec<Damage>, Option<u64>) {
    let parsed = (|| -> Result<Vec<Damage>, String> {
        let get = |k: &str| record.get(k).ok_or_else(|| format!("no `{k}`"));
        let num = |k: &str| get(k)?.parse::<u64>().map_err(|_| format!("`{k}` is not a count"));
        let opt = |k: &str| match get(k)?.as_str() {
            "unknown" => Ok(None),
            v => v.parse::<u64>().map(Some).map_err(|_| format!("`{k}` is not a number")),
        };
        let spans = num("spans")?;
        // Each span has 8 keys: more spans than keys is a record that lies about its size.
        if spans > record.len() as u64 {
            return Err(format!("it claims {spans} spans in {} entries", record.len()));
        }
        (0..spans)
            .map(|i| {
                let mut d = Damage::new(get(&format!("{i}.what"))?.clone(), num(&format!("{i}.offset"))?, 0);
                d.end_offset = num(&format!("{i}.end_offset"))?;
                d.chunk = opt(&format!("{i}.chunk"))?;
                d.start_ns = opt(&format!("{i}.start_ns"))?;
                d.end_ns = opt(&format!("{i}.end_ns"))?;
                d.messages_lost = opt(&format!("{i}.messages_lost"))?;
                d.kind = DamageKind::Dropped;
                Ok(d)
            })
            .collect()
    })();
    let start = record.get("log_start_ns").and_then(|v| v.parse().ok());
    match parsed {
        Ok(d) => (d, start),
        Err(why) => {
            let mut d = Damage::new(
                format!("its `{LOSSES_METADATA}` record cannot be read ({why}): what the log lost is unknown"),
                0,
                0,
            );
            d.kind = DamageKind::Dropped;
            (vec![d], start)
        }
    }
}

/// A region of a log that could not be read, or a part of it that disagrees with another.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Damage {
    pub kind: DamageKind,
    /// What is wrong.
    pub what: String,
    /// The bytes concerned, `[offset, end_offset)`.
    pub offset: u64,
    pub end_offset: u64,
    /// The chunk's place among the file's chunks (0 = first), when the damage is a chunk.
    pub chunk: Option<u64>,
    /// The log times (ns) the region spans, when known (from the chunk, the summary's index or
    /// the neighbouring chunks).
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    /// Messages that could not be read (`None`: unknown).
    pub messages_lost: Option<u64>,
}

impl Damage {
    fn new(what: impl Into<String>, offset: u64, end_offset: u64) -> Self {
        Self {
            kind: DamageKind::Data,
            what: what.into(),
            offset,
            end_offset,
            chunk: None,
            start_ns: None,
            end_ns: None,
            messages_lost: None,
        }
    }

    /// Something of the log is lost with it (messages or metadata), or may be.
    pub fn drops_data(&self) -> bool {
        self.messages_lost != Some(0) || self.kind != DamageKind::Data
    }

    /// One line: where, when (seconds after `t0_ns`, the log's first time), what, how much.
    pub fn describe(&self, t0_ns: Option<u64>) -> String {
        let place = match (self.chunk, self.kind) {
            (Some(c), DamageKind::Dropped) => {
                format!("chunk {c} of the log it was rewritten from (its bytes {}..{})", self.offset, self.end_offset)
            }
            (None, DamageKind::Dropped) if self.end_offset == 0 => "the log".to_string(),
            (None, DamageKind::Dropped) => {
                format!("bytes {}..{} of the log it was rewritten from", self.offset, self.end_offset)
            }
            (Some(c), _) => format!("chunk {c} (bytes {}..{})", self.offset, self.end_offset),
            (None, _) => format!("bytes {}..{}", self.offset, self.end_offset),
        };
        let at = |t: Option<u64>, none: &str| match (t, t0_ns) {
            (Some(t), Some(t0)) => format!("{:.3} s", t.saturating_sub(t0) as f64 * 1e-9),
            (Some(t), None) => format!("log time {t} ns"),
            (None, _) => none.to_string(),
        };
        let span = if self.start_ns.is_none() && self.end_ns.is_none() && self.messages_lost == Some(0) {
            String::new()
        } else {
            format!(", {} to {} into the log", at(self.start_ns, "the start"), at(self.end_ns, "the end"))
        };
        let lost = match self.messages_lost {
            Some(0) => "no message lost".to_string(),
            Some(n) => format!("{n} messages lost"),
            None => "an unknown number of messages lost".to_string(),
        };
        let when = if self.kind == DamageKind::Dropped { " (dropped when it was rewritten)" } else { "" };
        format!("{place}{span}: {}; {lost}{when}", self.what)
    }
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

/// The summary section, when the file has one and it checks out.
#[derive(Debug, Default)]
pub struct SummaryIndex {
    pub chunks: Vec<mr::ChunkIndex>,
    pub statistics: Option<mr::Statistics>,
    pub channels: Vec<mr::Channel>,
    pub schemas: Vec<mr::Schema>,
    /// `(offset, name)` of every metadata record.
    pub metadata: Vec<(u64, String)>,
}

/// What the first pass found.
#[derive(Debug, Default)]
pub struct Outline {
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// The file has its footer.
    pub finished: bool,
    pub summary: Option<SummaryIndex>,
    /// Damage only this pass sees (metadata, header, summary, footer).
    pub damage: Vec<Damage>,
    /// Where the data section may end at the latest.
    data_limit: u64,
}

/// The largest summary section read (the rig's is a few kB).
const MAX_SUMMARY: u64 = 64 << 20;
/// The most metadata read, all records together.
const MAX_METADATA: u64 = 64 << 20;
/// The most attachment bytes a read keeps, all together (a run's are tens of kB).
const MAX_ATTACHMENTS: u64 = 64 << 20;

/// One step of a walk over the data section's records.
#[derive(Debug, Clone, PartialEq)]
enum Step {
    /// A record wholly inside the data section.
    Record {
        offset: u64,
        head: mr::Head,
    },
    /// Bytes that are no record (`why`); the walk resumes at `to`, a plausible record.
    Garbage {
        from: u64,
        to: u64,
        why: String,
    },
    /// The file ends inside the record at `offset` (or inside a record's head: `head` is `None`).
    Cut {
        offset: u64,
        head: Option<mr::Head>,
    },
    End,
}

/// A walk over top-level records from the first one after the magic. Both passes walk alike.
struct Walker {
    pos: u64,
    end: u64,
}

/// The records a walk reads the bodies of: they must fit `MAX_RECORD`.
fn read_whole(opcode: u8) -> bool {
    matches!(opcode, op::CHUNK | op::MESSAGE | op::SCHEMA | op::CHANNEL | op::METADATA | op::MESSAGE_INDEX)
}

impl Walker {
    fn next<S: Source>(&mut self, src: &S) -> io::Result<Step> {
        let pos = self.pos;
        if pos >= self.end {
            return Ok(Step::End);
        }
        if self.end - pos < HEAD_LEN {
            self.pos = self.end;
            return Ok(Step::Cut { offset: pos, head: None });
        }
        let mut h = [0u8; 9];
        src.read_at(pos, &mut h)?;
        let head = mr::head(&h);
        let room = self.end - pos - HEAD_LEN;
        let why = if !mr::known(head.opcode) && head.opcode < 0x80 {
            Some(format!("opcode 0x{:02x} is no MCAP record", head.opcode))
        } else if head.len > room {
            Some(format!("a record declares {} bytes, {room} remain", head.len))
        } else if read_whole(head.opcode) && head.len > MAX_RECORD {
            Some(format!("a record declares {} bytes (this reader takes at most {MAX_RECORD})", head.len))
        } else {
            None
        };
        let Some(why) = why else {
            self.pos = pos + HEAD_LEN + head.len;
            return Ok(Step::Record { offset: pos, head });
        };
        match self.scan(src, pos + 1)? {
            Some(to) => {
                self.pos = to;
                Ok(Step::Garbage { from: pos, to, why })
            }
            None => {
                self.pos = self.end;
                if head.len > room && mr::known(head.opcode) {
                    Ok(Step::Cut { offset: pos, head: Some(head) })
                } else {
                    Ok(Step::Garbage { from: pos, to: self.end, why })
                }
            }
        }
    }

    /// The first offset at or after `from` where a plausible record starts.
    fn scan<S: Source>(&self, src: &S, from: u64) -> io::Result<Option<u64>> {
        const WINDOW: u64 = 1 << 16;
        let mut at = from;
        while at + HEAD_LEN <= self.end {
            let n = (self.end - at).min(WINDOW + HEAD_LEN);
            let buf = read_vec(src, at, n)?;
            for i in 0..buf.len().saturating_sub(HEAD_LEN as usize - 1) {
                let opcode = buf[i];
                if !matches!(
                    opcode,
                    op::CHUNK | op::MESSAGE_INDEX | op::METADATA | op::DATA_END | op::SCHEMA | op::CHANNEL
                ) {
                    continue;
                }
                let mut h = [0u8; 9];
                h.copy_from_slice(&buf[i..i + 9]);
                let head = mr::head(&h);
                let p = at + i as u64;
                if head.len > self.end - p - HEAD_LEN || head.len > MAX_RECORD {
                    continue;
                }
                if self.plausible_at(src, p, head)? {
                    return Ok(Some(p));
                }
            }
            at += WINDOW;
        }
        Ok(None)
    }

    fn plausible_at<S: Source>(&self, src: &S, p: u64, head: mr::Head) -> io::Result<bool> {
        if head.opcode == op::CHUNK {
            // The header alone says whether the records fill the chunk exactly.
            let prefix = read_vec(src, p + HEAD_LEN, head.len.min(4096))?;
            return Ok(chunk_head_fills(&prefix, head.len));
        }
        let body = read_vec(src, p + HEAD_LEN, head.len)?;
        Ok(mr::plausible(head.opcode, &body))
    }
}

/// The fixed fields of a chunk from the first bytes of its body, if its records' declared length
/// makes the body exactly `len` bytes long.
fn chunk_head(prefix: &[u8], len: u64) -> Option<(u64, u64)> {
    let mut c = mr::Cursor::new(prefix);
    let start = c.u64("").ok()?;
    let end = c.u64("").ok()?;
    let size = c.u64("").ok()?;
    c.u32("").ok()?;
    let compression = c.bytes32("").ok()?;
    let records = c.u64("").ok()?;
    let header = c.position() as u64;
    let fills = header.checked_add(records) == Some(len);
    (fills && start <= end && size <= mr::MAX_UNCOMPRESSED && compression.len() <= 16).then_some((start, end))
}

fn chunk_head_fills(prefix: &[u8], len: u64) -> bool {
    chunk_head(prefix, len).is_some()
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
        let outline = outline(&src).map_err(io)?;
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

/// The footer at the file's end, if it has one; `Err`: the end looks like a footer but is not one.
fn read_footer<S: Source>(src: &S) -> io::Result<Result<Option<(u64, mr::Footer)>, Damage>> {
    let size = src.size();
    let tail_len = HEAD_LEN + mr::FOOTER_LEN + 8;
    if size < 8 + tail_len {
        return Ok(Ok(None));
    }
    let at = size - tail_len;
    let tail = read_vec(src, at, tail_len)?;
    if &tail[tail.len() - 8..] != MAGIC {
        return Ok(Ok(None));
    }
    let mut h = [0u8; 9];
    h.copy_from_slice(&tail[..9]);
    let head = mr::head(&h);
    let footer = mr::footer(&tail[9..29]).ok().filter(|f| {
        head == mr::Head { opcode: op::FOOTER, len: mr::FOOTER_LEN }
            && f.summary_start <= at
            && f.summary_offset_start <= at
            && (f.summary_start == 0 || f.summary_start >= 8)
    });
    Ok(footer.map(|f| Some((at, f))).ok_or_else(|| Damage {
        messages_lost: Some(0),
        ..Damage::new("the file ends with the MCAP magic but its footer is damaged", at, size)
    }))
}

/// The first pass: footer, summary, metadata.
fn outline<S: Source>(src: &S) -> io::Result<Outline> {
    let mut o = Outline::default();
    let footer = match read_footer(src)? {
        Ok(f) => f,
        Err(d) => {
            o.data_limit = d.offset;
            o.damage.push(d);
            None
        }
    };
    if o.data_limit == 0 {
        o.data_limit = src.size();
    }
    if let Some((at, f)) = footer {
        o.finished = true;
        // The walk stops at the data end itself; the footer only says where the summary is.
        o.data_limit = at;
        if f.summary_start > 0 && !data_end_before(src, f.summary_start)? {
            let what = "the footer's summary start does not follow a data-end record: the footer is damaged, the summary is not used";
            o.damage.push(Damage { messages_lost: Some(0), ..Damage::new(what, at, src.size()) });
        } else if f.summary_start > 0 {
            match read_summary(src, f.summary_start, at, f.summary_crc)? {
                Ok(s) => o.summary = Some(s),
                Err(d) => o.damage.push(d),
            }
        }
    }
    let mut walk = Walker { pos: 8, end: o.data_limit };
    let mut first = true;
    let mut metadata_bytes = 0u64;
    let mut read_metadata = vec![];
    loop {
        let step = walk.next(src)?;
        let (offset, head) = match step {
            Step::Record { offset, head } => (offset, head),
            Step::Garbage { .. } => {
                first = false;
                continue;
            }
            Step::Cut { .. } | Step::End => break,
        };
        if first && head.opcode != op::HEADER {
            let d = Damage::new("the file has no header record after its magic", 8, offset);
            o.damage.push(Damage { messages_lost: Some(0), ..d });
        }
        first = false;
        match head.opcode {
            op::METADATA => {
                metadata_bytes += head.len;
                let end = offset + HEAD_LEN + head.len;
                if metadata_bytes > MAX_METADATA {
                    let mut d = Damage::new(
                        format!("more than {MAX_METADATA} bytes of metadata: the rest is not read"),
                        offset,
                        end,
                    );
                    (d.kind, d.messages_lost) = (DamageKind::Metadata, Some(0));
                    o.damage.push(d);
                    continue;
                }
                let body = read_vec(src, offset + HEAD_LEN, head.len)?;
                match mr::metadata(&body) {
                    Ok((name, map)) => {
                        read_metadata.push(offset);
                        o.metadata.insert(name, map);
                    }
                    Err(e) => {
                        let mut d = Damage::new(format!("a metadata record is unreadable ({e})"), offset, end);
                        d.messages_lost = Some(0);
                        d.kind = DamageKind::Metadata;
                        o.damage.push(d);
                    }
                }
            }
            op::DATA_END
            | op::CHUNK_INDEX
            | op::STATISTICS
            | op::METADATA_INDEX
            | op::SUMMARY_OFFSET
            | op::ATTACHMENT_INDEX
            | op::FOOTER => break,
            _ => {}
        }
    }
    if let Some(s) = &o.summary {
        for (offset, name) in &s.metadata {
            if !read_metadata.contains(offset) {
                let mut d = Damage::new(
                    format!("the metadata record `{name}` the summary lists is missing or unreadable"),
                    *offset,
                    *offset,
                );
                d.messages_lost = Some(0);
                d.kind = DamageKind::Metadata;
                o.damage.push(d);
            }
        }
    }
    Ok(o)
}

/// Whether a data-end record ends just before `offset` (where a summary starts).
fn data_end_before<S: Source>(src: &S, offset: u64) -> io::Result<bool> {
    let Some(at) = offset.checked_sub(HEAD_LEN + 4).filter(|a| *a >= 8) else { return Ok(false) };
    let mut h = [0u8; 9];
    src.read_at(at, &mut h)?;
    Ok(mr::head(&h) == mr::Head { opcode: op::DATA_END, len: 4 })
}

/// The summary section `[start, footer_at)`, checked against the footer's CRC.
fn read_summary<S: Source>(src: &S, start: u64, footer_at: u64, crc: u32) -> io::Result<Result<SummaryIndex, Damage>> {
    // The summary holds no message: the data's own checks say whether any was lost.
    let damage = |what: String| Damage { messages_lost: Some(0), ..Damage::new(what, start, footer_at) };
    let len = footer_at - start;
    if len > MAX_SUMMARY {
        return Ok(Err(damage(format!("the summary declares {len} bytes (at most {MAX_SUMMARY} are read)"))));
    }
    // The CRC covers the summary and the footer up to its own CRC field.
    let bytes = read_vec(src, start, len + HEAD_LEN + 16)?;
    if crc != 0 && crc32fast::hash(&bytes) != crc {
        return Ok(Err(damage("the summary's CRC does not match: the summary is not used".into())));
    }
    let parse = || -> Result<SummaryIndex, Malformed> {
        let mut s = SummaryIndex::default();
        let mut c = mr::Cursor::new(&bytes[..len as usize]);
        while c.remaining() > 0 {
            let opcode = c.u8("summary record opcode")?;
            let n = c.u64("summary record length")?;
            let body = c.take(n, "summary record")?;
            match opcode {
                op::CHUNK_INDEX => s.chunks.push(mr::chunk_index(body)?),
                op::STATISTICS => s.statistics = Some(mr::statistics(body)?),
                op::CHANNEL => s.channels.push(mr::channel(body)?),
                op::SCHEMA => s.schemas.push(mr::schema(body)?),
                op::METADATA_INDEX => {
                    let mut m = mr::Cursor::new(body);
                    let offset = m.u64("metadata index offset")?;
                    m.u64("metadata index length")?;
                    s.metadata.push((offset, m.string("metadata index name")?));
                }
                _ => {}
            }
        }
        s.chunks.sort_by_key(|c| c.chunk_offset);
        Ok(s)
    };
    Ok(parse().map_err(|e| damage(format!("the summary is unreadable ({e}): it is not used"))))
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

/// The last chunk seen, until its message indexes (which follow it) are checked.
struct ChunkSeen {
    ordinal: u64,
    /// Messages per channel read from it (`None`: the chunk was damaged).
    read: Option<BTreeMap<u16, u64>>,
    /// Messages per channel its indexes list.
    indexed: BTreeMap<u16, u64>,
    damage: Option<usize>,
    offset: u64,
    end: u64,
}

/// The streaming pass: messages one chunk at a time, damage noted as it is met.
pub struct Messages<'r, S: Source> {
    reader: ReaderRef<'r, S>,
    walk: Walker,
    crc: crc32fast::Hasher,
    hashed_to: u64,
    data_end_crc: Option<u32>,
    schemas: BTreeMap<u16, mr::Schema>,
    channels: BTreeMap<u16, mr::Channel>,
    by_topic: BTreeMap<String, ChannelInfo>,
    pending: std::vec::IntoIter<Logged>,
    damage: Vec<Damage>,
    chunks: u64,
    last_chunk: Option<ChunkSeen>,
    /// The summary's chunk index, by offset, and whether the walk met each.
    indexed: BTreeMap<u64, (usize, bool)>,
    last_good_end: Option<u64>,
    /// Damage still waiting for the start time of the next good chunk as its end.
    awaiting_end: Vec<usize>,
    orphans: u64,
    read: u64,
    start_ns: Option<u64>,
    error: Option<io::Error>,
    done: bool,
    /// The attachments the walk met and could read.
    attachments: Vec<mr::Attachment>,
}

impl<'r, S: Source> Messages<'r, S> {
    fn new(reader: ReaderRef<'r, S>) -> Self {
        let mut m = Self {
            reader: reader.clone(),
            walk: Walker { pos: 8, end: reader.outline.data_limit },
            crc: crc32fast::Hasher::new(),
            hashed_to: 0,
            data_end_crc: None,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            by_topic: BTreeMap::new(),
            pending: Vec::new().into_iter(),
            damage: vec![],
            chunks: 0,
            last_chunk: None,
            indexed: BTreeMap::new(),
            last_good_end: None,
            awaiting_end: vec![],
            orphans: 0,
            read: 0,
            start_ns: None,
            error: None,
            done: false,
            attachments: vec![],
        };
        if let Some(s) = &reader.outline.summary {
            for (i, c) in s.chunks.iter().enumerate() {
                m.indexed.insert(c.chunk_offset, (i, false));
            }
            for sc in &s.schemas {
                m.schemas.insert(sc.id, sc.clone());
            }
            for ch in &s.channels {
                m.define(ch.clone());
            }
            m.start_ns = s.statistics.as_ref().filter(|s| s.message_count > 0).map(|s| s.start_time);
        }
        m
    }

    /// The channel of a topic, as defined so far.
    pub fn channel(&self, topic: &str) -> Option<&ChannelInfo> {
        self.by_topic.get(topic)
    }

    /// Every channel defined so far.
    pub fn channels(&self) -> impl Iterator<Item = &ChannelInfo> {
        self.by_topic.values()
    }

    /// The attachments the walk has met so far (all of them once it has ended), their CRCs
    /// checked; an unreadable one is damage of the read instead ([`DamageKind::Metadata`]).
    pub fn attachments(&self) -> &[mr::Attachment] {
        &self.attachments
    }

    fn define(&mut self, ch: mr::Channel) {
        let schema = self.schemas.get(&ch.schema_id);
        self.by_topic.entry(ch.topic.clone()).or_insert_with(|| ChannelInfo {
            topic: ch.topic.clone(),
            message_encoding: ch.message_encoding.clone(),
            schema_name: schema.map_or_else(String::new, |s| s.name.clone()),
            schema_encoding: schema.map_or_else(String::new, |s| s.encoding.clone()),
            schema: schema.map_or_else(Vec::new, |s| s.data.clone()),
            metadata: ch.metadata.clone(),
        });
        self.channels.insert(ch.id, ch);
    }

    /// Feeds the data-section CRC with the file's bytes up to `to`.
    fn hash_to(&mut self, to: u64) -> io::Result<()> {
        while self.hashed_to < to {
            let n = (to - self.hashed_to).min(1 << 20);
            let buf = read_vec(&self.reader.src, self.hashed_to, n)?;
            self.crc.update(&buf);
            self.hashed_to += n;
        }
        Ok(())
    }

    fn hash(&mut self, offset: u64, bytes: &[u8]) -> io::Result<()> {
        self.hash_to(offset)?;
        self.crc.update(bytes);
        self.hashed_to = offset + bytes.len() as u64;
        Ok(())
    }

    fn push_damage(&mut self, mut d: Damage, wants_times: bool) -> usize {
        if wants_times && d.start_ns.is_none() {
            d.start_ns = self.last_good_end;
        }
        let i = self.damage.len();
        if wants_times && d.end_ns.is_none() {
            self.awaiting_end.push(i);
        }
        self.damage.push(d);
        i
    }

    /// The summary's index entry of the chunk at `offset`, marked met.
    fn index_entry(&mut self, offset: u64) -> Option<mr::ChunkIndex> {
        let (i, met) = self.indexed.get_mut(&offset)?;
        *met = true;
        self.reader.outline.summary.as_ref().map(|s| s.chunks[*i].clone())
    }

    /// Closes the chunk an unfinished file ends with: the indexes that made it to the file
    /// (some channels' may be missing) against what it held.
    fn close_last_chunk(&mut self) {
        if !self.reader.outline.finished
            && let Some(c) = &mut self.last_chunk
            && let Some(read) = &c.read
        {
            c.indexed.retain(|ch, n| read.get(ch) != Some(n));
            if c.indexed.is_empty() {
                self.last_chunk = None;
            }
        }
        self.close_chunk();
    }

    /// Closes the last chunk: its indexes against what it held.
    fn close_chunk(&mut self) {
        let Some(c) = self.last_chunk.take() else { return };
        let listed: u64 = c.indexed.values().sum();
        match (&c.read, c.damage) {
            (None, Some(d)) if self.damage[d].messages_lost.is_none() && !c.indexed.is_empty() => {
                self.damage[d].messages_lost = Some(listed);
            }
            (Some(read), _) if !c.indexed.is_empty() && *read != c.indexed => {
                let held: u64 = read.values().sum();
                let mut d = Damage::new(
                    format!("the chunk's message indexes list {listed} messages, the chunk holds {held}"),
                    c.offset,
                    c.end,
                );
                d.chunk = Some(c.ordinal);
                d.messages_lost = Some(0);
                self.damage.push(d);
            }
            _ => {}
        }
    }

    fn chunk(&mut self, offset: u64, body: &[u8]) {
        self.close_chunk();
        let end = offset + HEAD_LEN + body.len() as u64;
        let ordinal = self.chunks;
        self.chunks += 1;
        let index = self.index_entry(offset);
        let decoded = mr::chunk(body, false).and_then(|c| {
            let data = mr::decompress(&c)?;
            Ok((c.start_time, c.end_time, data))
        });
        let mut seen = ChunkSeen { ordinal, read: None, indexed: BTreeMap::new(), damage: None, offset, end };
        let (start, stop, data) = match decoded {
            Ok(d) => d,
            Err(e) => {
                let mut d = Damage::new(e.0, offset, end);
                d.chunk = Some(ordinal);
                let times = index.as_ref().map(|i| (i.start_time, i.end_time)).or_else(|| {
                    let prefix = &body[..body.len().min(4096)];
                    chunk_head(prefix, body.len() as u64)
                });
                if let Some((a, b)) = times {
                    (d.start_ns, d.end_ns) = (Some(a), Some(b));
                }
                seen.damage = Some(self.push_damage(d, true));
                self.last_chunk = Some(seen);
                return;
            }
        };
        match self.records(&data) {
            Ok((messages, per_channel)) => {
                self.start_ns = Some(self.start_ns.map_or(start, |s| s.min(start)));
                for i in self.awaiting_end.drain(..) {
                    self.damage[i].end_ns.get_or_insert(start);
                }
                self.last_good_end = Some(stop);
                self.read += messages.len() as u64;
                self.pending = messages.into_iter();
                seen.read = Some(per_channel);
            }
            Err(e) => {
                let mut d = Damage::new(format!("the chunk's records are malformed ({e})"), offset, end);
                (d.chunk, d.start_ns, d.end_ns) = (Some(ordinal), Some(start), Some(stop));
                seen.damage = Some(self.push_damage(d, false));
            }
        }
        self.last_chunk = Some(seen);
    }

    /// The messages of a decompressed chunk, with their count per channel.
    #[allow(clippy::type_complexity)]
    fn records(&mut self, data: &[u8]) -> Result<(Vec<Logged>, BTreeMap<u16, u64>), Malformed> {
        let mut out = vec![];
        let mut per_channel = BTreeMap::new();
        for r in mr::inner_records(data)? {
            match r {
                mr::Inner::Schema(s) => {
                    self.schemas.insert(s.id, s);
                }
                mr::Inner::Channel(c) => self.define(c),
                mr::Inner::Message(m) => {
                    *per_channel.entry(m.channel_id).or_insert(0) += 1;
                    match self.logged(&m) {
                        Some(l) => out.push(l),
                        None => self.orphans += 1,
                    }
                }
                mr::Inner::Other => {}
            }
        }
        Ok((out, per_channel))
    }

    fn logged(&self, m: &mr::Message<'_>) -> Option<Logged> {
        let ch = self.channels.get(&m.channel_id)?;
        Some(Logged {
            topic: ch.topic.clone(),
            schema_name: self.schemas.get(&ch.schema_id).map_or_else(String::new, |s| s.name.clone()),
            encoding: match MessageEncoding::of(&ch.message_encoding) {
                MessageEncoding::Protobuf if ch.single_floats() => MessageEncoding::ProtobufSingleFloats,
                e => e,
            },
            log_time: m.log_time,
            publish_time: m.publish_time,
            sequence: m.sequence,
            data: m.data.to_vec(),
        })
    }

    /// Walks to the next chunk or message; `false` at the end of the data section.
    fn advance(&mut self) -> io::Result<bool> {
        let reader = self.reader.clone();
        let src = &reader.src;
        let step = self.walk.next(src)?;
        match step {
            Step::End => {
                self.close_last_chunk();
                return Ok(false);
            }
            Step::Garbage { from, to, why } => {
                self.close_chunk();
                self.hash_to(to)?;
                let d = Damage::new(format!("these bytes are not MCAP records ({why})"), from, to);
                self.push_damage(d, true);
            }
            Step::Cut { offset, head } => {
                // A killed recorder can leave the message indexes after its last whole chunk cut
                // short: they hold no message, so the log is merely unfinished.
                if head.is_some_and(|h| h.opcode == op::MESSAGE_INDEX) && !reader.outline.finished {
                    self.close_last_chunk();
                    return Ok(false);
                }
                self.close_chunk();
                let size = self.walk.end;
                let mut d = match head {
                    Some(h) => Damage::new(
                        format!(
                            "the file ends inside a record (opcode 0x{:02x}) that declares {} bytes; {} are there",
                            h.opcode,
                            h.len,
                            size - offset - HEAD_LEN
                        ),
                        offset,
                        size,
                    ),
                    None => Damage::new("the file ends inside a record's head", offset, size),
                };
                if head.is_some_and(|h| h.opcode == op::CHUNK) {
                    d.chunk = Some(self.chunks);
                    let prefix = read_vec(src, offset + HEAD_LEN, (size - offset - HEAD_LEN).min(4096))?;
                    // The declared length is what the header's own fields add up to.
                    if let Some((a, b)) = head.and_then(|h| chunk_head(&prefix, h.len)) {
                        (d.start_ns, d.end_ns) = (Some(a), Some(b));
                    }
                }
                self.push_damage(d, true);
                return Ok(false);
            }
            Step::Record { offset, head } => {
                let body_at = offset + HEAD_LEN;
                match head.opcode {
                    op::DATA_END => {
                        self.close_chunk();
                        self.hash_to(offset)?;
                        let body = read_vec(src, body_at, head.len.min(64))?;
                        self.data_end_crc = mr::data_end(&body).ok();
                        return Ok(false);
                    }
                    op::CHUNK_INDEX
                    | op::STATISTICS
                    | op::METADATA_INDEX
                    | op::SUMMARY_OFFSET
                    | op::ATTACHMENT_INDEX
                    | op::FOOTER => {
                        self.close_chunk();
                        return Ok(false);
                    }
                    op::CHUNK | op::MESSAGE_INDEX | op::SCHEMA | op::CHANNEL | op::MESSAGE => {
                        let mut h = [0u8; 9];
                        h[0] = head.opcode;
                        h[1..].copy_from_slice(&head.len.to_le_bytes());
                        let body = read_vec(src, body_at, head.len)?;
                        self.hash(offset, &h)?;
                        self.hash(body_at, &body)?;
                        self.record(offset, head.opcode, &body);
                    }
                    op::ATTACHMENT => {
                        let end = body_at + head.len;
                        let kept: u64 = self.attachments.iter().map(|a| a.data.len() as u64).sum();
                        let read = if kept.saturating_add(head.len) > MAX_ATTACHMENTS {
                            self.hash_to(end)?;
                            Err(format!(
                                "it declares {} bytes, past what this reader keeps ({MAX_ATTACHMENTS} bytes of attachments in all)",
                                head.len
                            ))
                        } else {
                            let body = read_vec(src, body_at, head.len)?;
                            self.hash_to(body_at)?;
                            self.hash(body_at, &body)?;
                            mr::attachment(&body).map_err(|e| e.0)
                        };
                        match read {
                            Ok(a) => self.attachments.push(a),
                            Err(why) => {
                                // A file of the run is lost, no message: like a metadata record.
                                let mut d = Damage::new(format!("an attachment is unreadable ({why})"), offset, end);
                                (d.kind, d.messages_lost) = (DamageKind::Metadata, Some(0));
                                self.damage.push(d);
                            }
                        }
                    }
                    _ => self.hash_to(body_at + head.len)?,
                }
            }
        }
        Ok(true)
    }

    fn record(&mut self, offset: u64, opcode: u8, body: &[u8]) {
        let end = offset + HEAD_LEN + body.len() as u64;
        let unreadable = |what: &str, e: Malformed| {
            let mut d = Damage::new(format!("{what} is unreadable ({e})"), offset, end);
            d.messages_lost = Some(u64::from(what == "a message"));
            d
        };
        match opcode {
            op::CHUNK => self.chunk(offset, body),
            op::MESSAGE_INDEX => match mr::message_index(body) {
                Ok(ix) => {
                    if let Some(c) = &mut self.last_chunk {
                        *c.indexed.entry(ix.channel_id).or_insert(0) += ix.entries.len() as u64;
                    }
                }
                Err(e) => {
                    self.damage.push(unreadable("a message index", e));
                }
            },
            op::SCHEMA => match mr::schema(body) {
                Ok(s) => {
                    self.schemas.insert(s.id, s);
                }
                Err(e) => self.damage.push(unreadable("a schema", e)),
            },
            op::CHANNEL => match mr::channel(body) {
                Ok(c) => self.define(c),
                Err(e) => self.damage.push(unreadable("a channel", e)),
            },
            _ => match mr::message(body) {
                Ok(m) => {
                    self.read += 1;
                    match self.logged(&m) {
                        Some(l) => self.pending = vec![l].into_iter(),
                        None => self.orphans += 1,
                    }
                }
                Err(e) => self.damage.push(unreadable("a message", e)),
            },
        }
    }

    /// What the data as a whole says once read: CRC, summary, orphans.
    fn conclude(&mut self) {
        let data_damaged = !self.damage.is_empty();
        if let Some(crc) = self.data_end_crc.filter(|c| *c != 0) {
            let computed = std::mem::take(&mut self.crc).finalize();
            if computed != crc && !data_damaged {
                let mut d = Damage::new(
                    format!(
                        "the data section's CRC does not match (stored {crc:08x}, computed {computed:08x}) though every chunk checked out: bytes outside the messages (metadata, a chunk header or an index) are damaged"
                    ),
                    0,
                    self.hashed_to,
                );
                (d.kind, d.messages_lost) = (DamageKind::Unlocated, Some(0));
                self.damage.push(d);
            }
        }
        if self.data_end_crc.is_some() && !self.reader.outline.finished && self.reader.outline.damage.is_empty() {
            // Only a finished file has a data end: what followed it (summary, footer) is cut.
            let mut d = Damage::new(
                "the file ends after its data section, without its footer: the summary or footer is cut or damaged",
                self.hashed_to,
                self.reader.src.size(),
            );
            d.messages_lost = Some(0);
            self.damage.push(d);
        } else if self.reader.outline.finished && self.data_end_crc.is_none() && !data_damaged {
            let d = Damage::new("the finished file has no data-end record", self.hashed_to, self.hashed_to);
            self.damage.push(Damage { messages_lost: Some(0), ..d });
        }
        self.unmet_chunks();
        if self.orphans > 0 {
            let mut d = Damage::new(
                format!("{} messages are on channels whose definition was lost", self.orphans),
                0,
                self.hashed_to,
            );
            d.messages_lost = Some(self.orphans);
            self.damage.push(d);
        }
        self.against_statistics();
    }

    /// Chunks the summary lists that the walk did not meet (they were inside damaged bytes).
    fn unmet_chunks(&mut self) {
        let Some(summary) = &self.reader.outline.summary else { return };
        let unmet: Vec<usize> = self.indexed.values().filter(|(_, met)| !met).map(|(i, _)| *i).collect();
        for i in unmet {
            let c = &summary.chunks[i];
            let lost = self.index_count(c);
            let end = c.chunk_offset.saturating_add(c.chunk_length);
            let mut d = Damage::new("a chunk the summary lists is not readable where it says", c.chunk_offset, end);
            (d.chunk, d.start_ns, d.end_ns, d.messages_lost) =
                (Some(i as u64), Some(c.start_time), Some(c.end_time), lost);
            // The damaged region that swallowed it is now named by the chunk itself.
            self.damage.retain(|r| {
                !(r.chunk.is_none()
                    && r.messages_lost.is_none()
                    && r.offset <= c.chunk_offset
                    && c.chunk_offset < r.end_offset)
            });
            self.damage.push(d);
        }
        self.damage.sort_by_key(|d| d.offset);
    }

    /// The messages the message indexes of a chunk list, read where the summary says they are.
    fn index_count(&self, c: &mr::ChunkIndex) -> Option<u64> {
        let mut n = 0;
        for off in c.message_index_offsets.values() {
            let size = self.reader.src.size();
            let mut h = [0u8; 9];
            self.reader.src.read_at(*off, &mut h).ok()?;
            let head = mr::head(&h);
            if head.opcode != op::MESSAGE_INDEX
                || head.len > MAX_RECORD
                || head.len > size.saturating_sub(off + HEAD_LEN)
            {
                return None;
            }
            let body = read_vec(&self.reader.src, off + HEAD_LEN, head.len).ok()?;
            n += mr::message_index(&body).ok()?.entries.len() as u64;
        }
        Some(n)
    }

    /// The summary's message count against what was read.
    fn against_statistics(&mut self) {
        let Some(stats) = self.reader.outline.summary.as_ref().and_then(|s| s.statistics.as_ref()) else { return };
        let read = self.read;
        let known: u64 = self.damage.iter().filter_map(|d| d.messages_lost).sum();
        let unknown: Vec<usize> =
            self.damage.iter().enumerate().filter(|(_, d)| d.messages_lost.is_none()).map(|(i, _)| i).collect();
        let missing = stats.message_count.checked_sub(read + known);
        match (unknown.as_slice(), missing) {
            ([one], Some(m)) => self.damage[*one].messages_lost = Some(m),
            ([], Some(0)) => {}
            ([], _) => {
                let mut d = Damage::new(
                    format!("the summary counts {} messages, the data holds {read}", stats.message_count),
                    0,
                    self.hashed_to,
                );
                d.messages_lost = Some(missing.unwrap_or(0));
                self.damage.push(d);
            }
            _ => {}
        }
    }

    /// Ends the read: the state and the damage found (an I/O error is an error, not damage).
    pub fn finish(mut self) -> Result<ReadOutcome, ReadError> {
        while !self.done {
            self.pending = Vec::new().into_iter();
            self.step();
        }
        if let Some(source) = self.error.take() {
            return Err(ReadError::Io { path: self.reader.name.clone(), source });
        }
        let mut damage = self.reader.outline.damage.clone();
        damage.append(&mut self.damage);
        damage.sort_by_key(|d| d.offset);
        // A rewritten log lost what its record names: partial as the damaged one was.
        let mut start_ns = self.start_ns;
        if let Some(record) = self.reader.outline.metadata.get(LOSSES_METADATA) {
            let (dropped, from_start) = losses(record);
            damage.extend(dropped);
            start_ns = match (start_ns, from_start) {
                (Some(a), Some(b)) => Some(a.min(b)),
                (a, b) => a.or(b),
            };
        }
        let state = if !damage.is_empty() {
            LogState::Damaged
        } else if self.reader.outline.finished {
            LogState::Finished
        } else {
            LogState::Unfinished
        };
        Ok(ReadOutcome { state, damage, messages: self.read, start_ns })
    }

    fn step(&mut self) {
        match self.advance() {
            Ok(true) => {}
            Ok(false) => {
                self.done = true;
                self.conclude();
            }
            Err(e) => {
                self.error = Some(e);
                self.done = true;
            }
        }
    }
}

impl<S: Source> Iterator for Messages<'_, S> {
    type Item = Logged;

    fn next(&mut self) -> Option<Logged> {
        loop {
            if let Some(m) = self.pending.next() {
                return Some(m);
            }
            if self.done {
                return None;
            }
            self.step();
        }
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
