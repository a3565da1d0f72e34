//! The first pass over a log: footer, summary and metadata, seeking over chunk bodies.

use std::collections::BTreeMap;
use std::io;

use super::walk::{Step, Walker};
use super::{Damage, DamageKind, Source, read_vec};
use crate::mcap_read::{self as mr, HEAD_LEN, MAGIC, Malformed, op};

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
    pub(super) data_limit: u64,
}

/// The largest summary section read (the rig's is a few kB).
const MAX_SUMMARY: u64 = 64 << 20;
/// The most metadata read, all records together.
const MAX_METADATA: u64 = 64 << 20;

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
pub(super) fn outline<S: Source>(src: &S) -> io::Result<Outline> {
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
