//! A walk over the data section's top-level records, both passes alike: each record whole
//! inside the data section, or the bytes that are none and the next plausible record after them
//! (the resynchronisation), or where the file is cut.

use std::io;

use super::{Source, read_vec};
use crate::mcap_read::{self as mr, HEAD_LEN, MAX_RECORD, op};

/// One step of a walk over the data section's records.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Step {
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
pub(super) struct Walker {
    pub(super) pos: u64,
    pub(super) end: u64,
}

/// The records a walk reads the bodies of: they must fit `MAX_RECORD`.
fn read_whole(opcode: u8) -> bool {
    matches!(opcode, op::CHUNK | op::MESSAGE | op::SCHEMA | op::CHANNEL | op::METADATA | op::MESSAGE_INDEX)
}

impl Walker {
    pub(super) fn next<S: Source>(&mut self, src: &S) -> io::Result<Step> {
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
pub(super) fn chunk_head(prefix: &[u8], len: u64) -> Option<(u64, u64)> {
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
