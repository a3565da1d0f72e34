//! The second pass: the messages one chunk at a time, and the damage accounting that names what
//! each unreadable region lost (from the chunk, the message indexes, the summary's index and
//! statistics, the neighbouring chunks' times).

use std::collections::BTreeMap;
use std::io;

use super::walk::{Step, Walker, chunk_head};
use super::{
    ChannelInfo, Damage, DamageKind, LOSSES_METADATA, LogState, Logged, MessageEncoding, ReadError, ReadOutcome,
    ReaderRef, Source, losses, read_vec,
};
use crate::mcap_read::{self as mr, HEAD_LEN, MAX_RECORD, Malformed, op};

/// The most attachment bytes a read keeps, all together (a run's are tens of kB).
const MAX_ATTACHMENTS: u64 = 64 << 20;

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
    pub(super) fn new(reader: ReaderRef<'r, S>) -> Self {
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
