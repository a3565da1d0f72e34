//! MCAP records parsed from bytes without trusting them: every declared length (record, string,
//! map, array, chunk, uncompressed size) is checked against the bytes present and a cap before
//! anything is sliced or allocated, so no input can panic, abort or exhaust memory here.
//!
//! The mcap crate writes logs; of its reading, only `mcap::parse_record` of a message record is
//! used (a fixed header, the data borrowed): its other records' strings reserve the length they
//! declare before looking at the bytes (binrw's `count`, up to 4 GiB from a u32), its attachment
//! slices `body.len() - 4` unchecked, its message index does not check that the entries fill their
//! array, and its readers stop at the first bad record without saying where it was, where rig's
//! walk names each lost region and resumes after it (docs/decisions/0033).

use std::collections::BTreeMap;
use std::io::Read;

/// The 8 bytes an MCAP file starts and ends with.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Opcodes of the records this reader knows.
pub mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const ATTACHMENT: u8 = 0x09;
    pub const ATTACHMENT_INDEX: u8 = 0x0A;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}

/// A record's opcode and body length: the 9 bytes before every body.
pub const HEAD_LEN: u64 = 9;
/// The largest record body read whole (the rig's chunks are about 1 MiB uncompressed).
pub const MAX_RECORD: u64 = 256 << 20;
/// The largest chunk decompressed.
pub const MAX_UNCOMPRESSED: u64 = 256 << 20;
/// The footer record's body length.
pub const FOOTER_LEN: u64 = 20;

/// Why some bytes are not the record they claim to be.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct Malformed(pub String);

fn bad(what: impl Into<String>) -> Malformed {
    Malformed(what.into())
}

/// A reading position in untrusted bytes.
pub struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    pub fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    pub fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    pub fn position(&self) -> usize {
        self.pos
    }

    /// The next `n` bytes, if there are that many.
    pub fn take(&mut self, n: u64, what: &str) -> Result<&'a [u8], Malformed> {
        let have = self.remaining();
        let end = usize::try_from(n).ok().filter(|n| *n <= have).map(|n| self.pos + n);
        let Some(end) = end else {
            return Err(bad(format!("{what} declares {n} bytes but only {have} remain")));
        };
        let s = self.buf.get(self.pos..end).ok_or_else(|| bad(format!("{what}: out of range")))?;
        self.pos = end;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], Malformed> {
        let s = self.take(N as u64, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    pub fn u8(&mut self, what: &str) -> Result<u8, Malformed> {
        Ok(self.array::<1>(what)?[0])
    }
    pub fn u16(&mut self, what: &str) -> Result<u16, Malformed> {
        Ok(u16::from_le_bytes(self.array(what)?))
    }
    pub fn u32(&mut self, what: &str) -> Result<u32, Malformed> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }
    pub fn u64(&mut self, what: &str) -> Result<u64, Malformed> {
        Ok(u64::from_le_bytes(self.array(what)?))
    }

    /// A u32-length-prefixed byte string.
    pub fn bytes32(&mut self, what: &str) -> Result<&'a [u8], Malformed> {
        let n = self.u32(what)?;
        self.take(u64::from(n), what)
    }

    /// A u32-length-prefixed UTF-8 string.
    pub fn string(&mut self, what: &str) -> Result<String, Malformed> {
        let b = self.bytes32(what)?;
        std::str::from_utf8(b).map(str::to_string).map_err(|_| bad(format!("{what} is not UTF-8")))
    }

    /// A map of strings, prefixed by its length in bytes.
    pub fn string_map(&mut self, what: &str) -> Result<BTreeMap<String, String>, Malformed> {
        let body = self.bytes32(what)?;
        let mut c = Cursor::new(body);
        let mut map = BTreeMap::new();
        while c.remaining() > 0 {
            let k = c.string(what)?;
            let v = c.string(what)?;
            if map.insert(k, v).is_some() {
                return Err(bad(format!("{what} has a key twice")));
            }
        }
        Ok(map)
    }

    /// A map of u16 to u64, prefixed by its length in bytes.
    pub fn int_map(&mut self, what: &str) -> Result<BTreeMap<u16, u64>, Malformed> {
        let body = self.bytes32(what)?;
        if body.len() % 10 != 0 {
            return Err(bad(format!("{what}: {} bytes is not a whole number of entries", body.len())));
        }
        let mut c = Cursor::new(body);
        let mut map = BTreeMap::new();
        while c.remaining() > 0 {
            let k = c.u16(what)?;
            map.insert(k, c.u64(what)?);
        }
        Ok(map)
    }
}

/// A record's head: opcode and declared body length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Head {
    pub opcode: u8,
    pub len: u64,
}

pub fn head(b: &[u8; 9]) -> Head {
    let mut len = [0u8; 8];
    len.copy_from_slice(&b[1..9]);
    Head { opcode: b[0], len: u64::from_le_bytes(len) }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Schema {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

pub fn schema(body: &[u8]) -> Result<Schema, Malformed> {
    schema_at(&mut Cursor::new(body))
}

fn schema_at(c: &mut Cursor<'_>) -> Result<Schema, Malformed> {
    Ok(Schema {
        id: c.u16("schema id")?,
        name: c.string("schema name")?,
        encoding: c.string("schema encoding")?,
        data: c.bytes32("schema data")?.to_vec(),
    })
}

#[derive(Debug, Clone, PartialEq)]
pub struct Channel {
    pub id: u16,
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

impl Channel {
    /// Its metadata says its `f64` fields are protobuf `float`s ([`crate::FLOATS_KEY`]).
    pub fn single_floats(&self) -> bool {
        self.metadata.get(crate::FLOATS_KEY).is_some_and(|f| f == "f32")
    }
}

pub fn channel(body: &[u8]) -> Result<Channel, Malformed> {
    channel_at(&mut Cursor::new(body))
}

fn channel_at(c: &mut Cursor<'_>) -> Result<Channel, Malformed> {
    let (id, schema_id) = (c.u16("channel id")?, c.u16("channel schema id")?);
    let (topic, message_encoding) = (c.string("channel topic")?, c.string("channel message encoding")?);
    let metadata = c.string_map("channel metadata")?;
    Ok(Channel { id, schema_id, topic, message_encoding, metadata })
}

#[derive(Debug, Clone, PartialEq)]
pub struct Message<'a> {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: &'a [u8],
}

/// A message record's body, by the mcap crate's own parser: a fixed 22-byte header and the bytes
/// after it, borrowed, so nothing a length declares is allocated.
pub fn message(body: &[u8]) -> Result<Message<'_>, Malformed> {
    match mcap::parse_record(op::MESSAGE, body) {
        Ok(mcap::records::Record::Message { header, data: std::borrow::Cow::Borrowed(data) }) => Ok(Message {
            channel_id: header.channel_id,
            sequence: header.sequence,
            log_time: header.log_time,
            publish_time: header.publish_time,
            data,
        }),
        Ok(_) => Err(bad("a message record that parses as something else")),
        Err(e) => Err(bad(format!("a message of {} bytes, short of its 22-byte header ({e})", body.len()))),
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Chunk<'a> {
    pub start_time: u64,
    pub end_time: u64,
    pub uncompressed_size: u64,
    pub uncompressed_crc: u32,
    pub compression: String,
    pub records: &'a [u8],
}

/// A chunk's header and its (compressed) records; `exact`: the records fill the body to its end
/// (what a scan for the next chunk asks of a candidate).
pub fn chunk(body: &[u8], exact: bool) -> Result<Chunk<'_>, Malformed> {
    let mut c = Cursor::new(body);
    let start_time = c.u64("chunk start time")?;
    let end_time = c.u64("chunk end time")?;
    let uncompressed_size = c.u64("chunk uncompressed size")?;
    let uncompressed_crc = c.u32("chunk CRC")?;
    let compression = c.string("chunk compression")?;
    let n = c.u64("chunk records length")?;
    let records = c.take(n, "chunk records")?;
    if exact && c.remaining() != 0 {
        return Err(bad("chunk records do not fill the chunk"));
    }
    if start_time > end_time {
        return Err(bad(format!("chunk starts ({start_time} ns) after it ends ({end_time} ns)")));
    }
    if uncompressed_size > MAX_UNCOMPRESSED {
        return Err(bad(format!(
            "chunk declares {uncompressed_size} bytes uncompressed (this reader takes at most {MAX_UNCOMPRESSED})"
        )));
    }
    Ok(Chunk { start_time, end_time, uncompressed_size, uncompressed_crc, compression, records })
}

/// The chunk's records, decompressed to exactly their declared size (never more) and checked
/// against the chunk's CRC when it has one.
pub fn decompress(chunk: &Chunk<'_>) -> Result<Vec<u8>, Malformed> {
    let size = chunk.uncompressed_size;
    let out = match chunk.compression.as_str() {
        "" => chunk.records.to_vec(),
        "zstd" => {
            // Grown as data really comes out, not reserved from the declared size.
            let mut out = Vec::with_capacity(size.min(8 << 20) as usize);
            let decoder = zstd::stream::read::Decoder::with_buffer(chunk.records)
                .map_err(|e| bad(format!("chunk does not decompress: {e}")))?;
            decoder
                .take(size.saturating_add(1))
                .read_to_end(&mut out)
                .map_err(|e| bad(format!("chunk does not decompress: {e}")))?;
            out
        }
        other => return Err(bad(format!("chunk compression `{other}` is not one this reader knows"))),
    };
    if out.len() as u64 != size {
        return Err(bad(format!("chunk holds {} bytes uncompressed, its header says {size}", out.len())));
    }
    if chunk.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&out);
        if crc != chunk.uncompressed_crc {
            return Err(bad(format!("chunk CRC mismatch (stored {:08x}, computed {crc:08x})", chunk.uncompressed_crc)));
        }
    }
    Ok(out)
}

/// A record inside a chunk.
pub enum Inner<'a> {
    Schema(Schema),
    Channel(Channel),
    Message(Message<'a>),
    Other,
}

/// The records of a decompressed chunk, each checked; the first malformed one ends the list.
pub fn inner_records(data: &[u8]) -> Result<Vec<Inner<'_>>, Malformed> {
    let mut c = Cursor::new(data);
    let mut out = vec![];
    while c.remaining() > 0 {
        let opcode = c.u8("record opcode")?;
        let len = c.u64("record length")?;
        let body = c.take(len, "record in the chunk")?;
        out.push(match opcode {
            op::SCHEMA => Inner::Schema(schema(body)?),
            op::CHANNEL => Inner::Channel(channel(body)?),
            op::MESSAGE => Inner::Message(message(body)?),
            _ => Inner::Other,
        });
    }
    Ok(out)
}

#[derive(Debug, Clone, PartialEq)]
pub struct MessageIndex {
    pub channel_id: u16,
    /// `(log_time, offset in the uncompressed chunk)` per message.
    pub entries: Vec<(u64, u64)>,
}

pub fn message_index(body: &[u8]) -> Result<MessageIndex, Malformed> {
    let mut c = Cursor::new(body);
    let channel_id = c.u16("message index channel")?;
    let arr = c.bytes32("message index entries")?;
    if arr.len() % 16 != 0 || c.remaining() != 0 {
        return Err(bad("message index entries are not whole"));
    }
    let mut a = Cursor::new(arr);
    let mut entries = Vec::with_capacity(arr.len() / 16);
    while a.remaining() > 0 {
        entries.push((a.u64("message index time")?, a.u64("message index offset")?));
    }
    Ok(MessageIndex { channel_id, entries })
}

#[derive(Debug, Clone, PartialEq)]
pub struct ChunkIndex {
    pub start_time: u64,
    pub end_time: u64,
    pub chunk_offset: u64,
    pub chunk_length: u64,
    pub message_index_offsets: BTreeMap<u16, u64>,
    pub message_index_length: u64,
}

pub fn chunk_index(body: &[u8]) -> Result<ChunkIndex, Malformed> {
    let mut c = Cursor::new(body);
    let ci = ChunkIndex {
        start_time: c.u64("chunk index start")?,
        end_time: c.u64("chunk index end")?,
        chunk_offset: c.u64("chunk index offset")?,
        chunk_length: c.u64("chunk index length")?,
        message_index_offsets: c.int_map("chunk index message index offsets")?,
        message_index_length: c.u64("chunk index message index length")?,
    };
    c.string("chunk index compression")?;
    c.u64("chunk index compressed size")?;
    c.u64("chunk index uncompressed size")?;
    Ok(ci)
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Statistics {
    pub message_count: u64,
    pub chunk_count: u32,
    pub start_time: u64,
    pub end_time: u64,
    pub channel_message_counts: BTreeMap<u16, u64>,
}

pub fn statistics(body: &[u8]) -> Result<Statistics, Malformed> {
    let mut c = Cursor::new(body);
    let message_count = c.u64("statistics message count")?;
    c.u16("statistics schema count")?;
    c.u32("statistics channel count")?;
    c.u32("statistics attachment count")?;
    c.u32("statistics metadata count")?;
    let chunk_count = c.u32("statistics chunk count")?;
    Ok(Statistics {
        message_count,
        chunk_count,
        start_time: c.u64("statistics start")?,
        end_time: c.u64("statistics end")?,
        channel_message_counts: c.int_map("statistics channel message counts")?,
    })
}

/// A metadata record: name and entries.
pub fn metadata(body: &[u8]) -> Result<(String, BTreeMap<String, String>), Malformed> {
    let mut c = Cursor::new(body);
    let name = c.string("metadata name")?;
    let map = c.string_map("metadata entries")?;
    if c.remaining() != 0 {
        return Err(bad("metadata record has bytes after its entries"));
    }
    Ok((name, map))
}

/// An attachment record (the scenario, summary and layout a run's log carries).
#[derive(Debug, Clone, PartialEq)]
pub struct Attachment {
    pub log_time: u64,
    pub create_time: u64,
    pub name: String,
    pub media_type: String,
    pub data: Vec<u8>,
}

/// An attachment record's body, its CRC checked (0: none written).
pub fn attachment(body: &[u8]) -> Result<Attachment, Malformed> {
    let mut c = Cursor::new(body);
    let log_time = c.u64("attachment log time")?;
    let create_time = c.u64("attachment create time")?;
    let name = c.string("attachment name")?;
    let media_type = c.string("attachment media type")?;
    let n = c.u64("attachment data length")?;
    let data = c.take(n, "attachment data")?;
    let covered = c.position();
    let crc = c.u32("attachment CRC")?;
    if crc != 0 && crc != crc32fast::hash(&body[..covered]) {
        return Err(bad(format!("attachment `{name}` fails its CRC")));
    }
    Ok(Attachment { log_time, create_time, name, media_type, data: data.to_vec() })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Footer {
    pub summary_start: u64,
    pub summary_offset_start: u64,
    pub summary_crc: u32,
}

pub fn footer(body: &[u8]) -> Result<Footer, Malformed> {
    let mut c = Cursor::new(body);
    Ok(Footer {
        summary_start: c.u64("footer summary start")?,
        summary_offset_start: c.u64("footer summary offset start")?,
        summary_crc: c.u32("footer summary CRC")?,
    })
}

pub fn data_end(body: &[u8]) -> Result<u32, Malformed> {
    Cursor::new(body).u32("data end CRC")
}

/// Whether `opcode` is one the MCAP spec defines.
pub fn known(opcode: u8) -> bool {
    (op::HEADER..=op::DATA_END).contains(&opcode)
}

/// Whether a record of `opcode` with `body` (the whole declared body) is one a scan for the next
/// record may resume at: a record whose structure fills its declared length exactly (random bytes
/// almost never do).
pub fn plausible(opcode: u8, body: &[u8]) -> bool {
    match opcode {
        op::CHUNK => chunk(body, true).is_ok(),
        op::MESSAGE_INDEX => message_index(body).is_ok(),
        op::METADATA => metadata(body).is_ok(),
        op::DATA_END => body.len() == 4,
        op::SCHEMA => {
            let mut c = Cursor::new(body);
            schema_at(&mut c).is_ok() && c.remaining() == 0
        }
        op::CHANNEL => {
            let mut c = Cursor::new(body);
            channel_at(&mut c).is_ok() && c.remaining() == 0
        }
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lengths_beyond_the_bytes_are_errors_not_panics() {
        let mut c = Cursor::new(&[0xff, 0xff, 0xff, 0xff, 1, 2]);
        assert!(c.string("s").unwrap_err().0.contains("declares 4294967295 bytes but only 2 remain"));
        assert!(Cursor::new(&[1, 2, 3]).take(u64::MAX, "x").is_err());
        let mut body = vec![0u8; 28];
        body[16..24].copy_from_slice(&(1u64 << 62).to_le_bytes());
        assert!(chunk(&body, false).is_err());
    }

    #[test]
    fn a_chunk_decompresses_to_its_declared_size_only() {
        let data = vec![7u8; 10_000];
        let z = zstd::encode_all(&data[..], 3).unwrap();
        let ok = Chunk {
            start_time: 0,
            end_time: 1,
            uncompressed_size: 10_000,
            uncompressed_crc: crc32fast::hash(&data),
            compression: "zstd".into(),
            records: &z,
        };
        assert_eq!(decompress(&ok).unwrap(), data);
        let short = Chunk { uncompressed_size: 100, ..ok.clone() };
        assert!(decompress(&short).unwrap_err().0.contains("holds 101 bytes"));
        let bad_crc = Chunk { uncompressed_crc: 1, ..ok.clone() };
        assert!(decompress(&bad_crc).unwrap_err().0.contains("CRC mismatch"));
        let lz4 = Chunk { compression: "lz4".into(), ..ok };
        assert!(decompress(&lz4).is_err());
    }
}
