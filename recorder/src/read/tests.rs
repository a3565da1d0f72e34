//! The reader on logs made in memory and then damaged: never a panic, never a silent wrong answer.

use std::collections::BTreeMap;

use rig_contract::msg::{Header, PlantState, Reference, RotorCommand};
use rig_contract::sink::MessageSink;

use super::*;
use crate::{McapSink, TimeBase};

const START: u64 = 1_700_000_000_000_000_000;

/// A finished log: metadata, `chunks` chunks of `per_chunk` steps (a state, a command and a
/// reference each: topics the recorder derives no viewer copy from), metadata.
fn sample(chunks: u64, per_chunk: u64) -> Vec<u8> {
    let mut buf = Vec::new();
    {
        let mut sink = McapSink::new(&mut buf, TimeBase::Sim { start_utc_ns: START }).unwrap();
        sink.metadata("rig.run", BTreeMap::from([("scenario".to_string(), "name = \"x\"".to_string())])).unwrap();
        for c in 0..chunks {
            for i in 0..per_chunk {
                let seq = c * per_chunk + i;
                let header = Header { seq, sim_time_ns: seq * 1_000_000, mono_time_ns: 0 };
                sink.plant_state(&PlantState { header, position_m: [seq as f64, 0.5, -1.0], ..Default::default() });
                sink.rotor_command(&RotorCommand { header, rotor_rpm: [seq as f64; 4], ..Default::default() });
                sink.reference(&Reference { header, ..Default::default() });
            }
            sink.flush().unwrap();
        }
        sink.metadata("rig.end", BTreeMap::from([("steps".to_string(), "7".to_string())])).unwrap();
        sink.finish().unwrap();
    }
    buf
}

fn open(bytes: &[u8]) -> Result<LogReader<&[u8]>, ReadError> {
    LogReader::from_source(bytes, "test.mcap")
}

fn read_all(bytes: &[u8]) -> (Vec<Logged>, ReadOutcome) {
    let r = open(bytes).unwrap();
    let mut s = r.messages();
    let msgs: Vec<Logged> = s.by_ref().collect();
    (msgs, s.finish().unwrap())
}

/// `(offset, length)` of each chunk record, from the clean file's summary.
fn chunk_spans(bytes: &[u8]) -> Vec<(u64, u64)> {
    let r = open(bytes).unwrap();
    r.outline().summary.as_ref().unwrap().chunks.iter().map(|c| (c.chunk_offset, c.chunk_length)).collect()
}

fn same(a: &[Logged], b: &[Logged]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| x.topic == y.topic && x.log_time == y.log_time && x.data == y.data)
}

#[test]
fn a_clean_log_reads_whole_and_agrees_with_the_mcap_crate() {
    let bytes = sample(5, 40);
    let (msgs, out) = read_all(&bytes);
    assert_eq!(out.state, LogState::Finished, "{}", out.describe());
    assert_eq!((msgs.len(), out.messages), (600, 600));
    let theirs: Vec<_> = mcap::MessageStream::new(&bytes).unwrap().map(|m| m.unwrap()).collect();
    assert_eq!(theirs.len(), msgs.len());
    for (a, b) in msgs.iter().zip(&theirs) {
        assert_eq!(
            (a.topic.as_str(), a.log_time, a.sequence, &a.data[..]),
            (b.channel.topic.as_str(), b.log_time, b.sequence, &b.data[..])
        );
    }
    let r = open(&bytes).unwrap();
    assert_eq!(r.metadata()["rig.end"]["steps"], "7");
    assert!(r.metadata()["rig.run"]["scenario"].contains("name"));
    assert_eq!(chunk_spans(&bytes).len(), 5);
}

#[test]
fn a_log_cut_at_a_chunk_boundary_is_unfinished_not_damaged() {
    let bytes = sample(5, 40);
    let spans = chunk_spans(&bytes);
    // The writer puts each chunk's message indexes after it: cut just before the third chunk.
    let cut = spans[2].0 as usize;
    let (msgs, out) = read_all(&bytes[..cut]);
    assert_eq!(out.state, LogState::Unfinished, "{}", out.describe());
    assert_eq!(msgs.len(), 240);
    assert!(!open(&bytes[..cut]).unwrap().finished());
    // Still has its start metadata.
    assert!(open(&bytes[..cut]).unwrap().metadata().contains_key("rig.run"));
}

#[test]
fn a_flipped_bit_in_a_chunk_names_the_chunk_its_span_and_its_messages_and_reading_goes_on() {
    let bytes = sample(5, 40);
    let (offset, len) = chunk_spans(&bytes)[2];
    let mut bad = bytes.clone();
    bad[(offset + len / 2) as usize] ^= 0x10;
    let (msgs, out) = read_all(&bad);
    assert_eq!(out.state, LogState::Damaged);
    assert_eq!(out.damage.len(), 1, "{}", out.describe());
    let d = &out.damage[0];
    assert_eq!((d.chunk, d.offset, d.messages_lost), (Some(2), offset, Some(120)), "{d:?}");
    assert_eq!((d.start_ns, d.end_ns), (Some(START + 80_000_000), Some(START + 119_000_000)));
    assert_eq!(msgs.len(), 480);
    let text = d.describe(out.start_ns);
    assert!(
        text.contains("chunk 2") && text.contains("0.080 s to 0.119 s") && text.contains("120 messages lost"),
        "{text}"
    );
}

#[test]
fn a_chunk_length_beyond_the_file_or_huge_is_damage_and_the_next_chunk_is_found() {
    let bytes = sample(4, 30);
    let (offset, _) = chunk_spans(&bytes)[1];
    for len in [u64::MAX, 1 << 62, bytes.len() as u64, 300 << 20] {
        let mut bad = bytes.clone();
        bad[offset as usize + 1..offset as usize + 9].copy_from_slice(&len.to_le_bytes());
        let (msgs, out) = read_all(&bad);
        assert_eq!(out.state, LogState::Damaged, "{len}");
        assert_eq!(msgs.len(), 270, "{len}: {}", out.describe());
        assert_eq!(out.lost(), (90, false), "{len}: {}", out.describe());
        assert!(out.damage.iter().any(|d| d.chunk == Some(1)), "{len}: {}", out.describe());
    }
}

#[test]
fn bytes_9_to_17_overwritten_lose_no_message() {
    let bytes = sample(3, 20);
    let mut bad = bytes.clone();
    bad[9..17].fill(0xff);
    let (msgs, out) = read_all(&bad);
    assert_eq!(out.state, LogState::Damaged);
    assert_eq!(msgs.len(), 180, "{}", out.describe());
}

#[test]
fn what_is_not_mcap_is_an_error_saying_what_it_is() {
    let png = b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR".to_vec();
    let random: Vec<u8> = (0..4096u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8).collect();
    for (bytes, says) in [
        (vec![], "empty"),
        (b"hello, this is text\n".to_vec(), "text"),
        (png, "PNG"),
        (random, "MCAP magic"),
        (MAGIC[..5].to_vec(), "cut within the MCAP magic"),
    ] {
        let e = open(&bytes).err().expect("an error");
        assert!(matches!(e, ReadError::NotMcap { .. }) && e.to_string().contains(says), "{e}");
    }
}

#[test]
fn a_file_cut_inside_its_summary_or_footer_is_damaged_but_loses_no_message() {
    let bytes = sample(3, 20);
    for keep in [bytes.len() - 1, bytes.len() - 8, bytes.len() - 30, bytes.len() - 60] {
        let (msgs, out) = read_all(&bytes[..keep]);
        assert_eq!(out.state, LogState::Damaged, "{keep}");
        assert_eq!(msgs.len(), 180, "{keep}");
        assert_eq!(out.lost(), (0, false), "{keep}: {}", out.describe());
    }
}

/// A small deterministic generator (no dependency).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        self.0 >> 33
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

/// Thousands of random damages: no panic, and whenever the reader says the log is not damaged,
/// what it read is exactly the original (all of it, or a prefix of whole chunks when unfinished).
#[test]
fn random_damage_never_panics_and_never_reads_wrong_silently() {
    let bytes = sample(4, 25);
    let (clean, _) = read_all(&bytes);
    let clean_meta = open(&bytes).unwrap().metadata().clone();
    let mut rng = Lcg(12);
    for case in 0..3000 {
        let mut bad = bytes.clone();
        match case % 5 {
            0 => {
                let i = rng.below(bad.len() as u64) as usize;
                bad[i] ^= 1 << rng.below(8);
            }
            1 => {
                for _ in 0..1 + rng.below(10) {
                    let i = rng.below(bad.len() as u64) as usize;
                    bad[i] = rng.next() as u8;
                }
            }
            2 => bad.truncate(rng.below(bad.len() as u64) as usize),
            3 => {
                // A length field: 8 bytes of 0xff or a huge value somewhere.
                let i = rng.below(bad.len() as u64 - 8) as usize;
                let v = [u64::MAX, 1 << 62, 1 << 40, bad.len() as u64][rng.below(4) as usize];
                bad[i..i + 8].copy_from_slice(&v.to_le_bytes());
            }
            _ => {
                let i = rng.below(bad.len() as u64) as usize;
                let n = rng.below(200) as usize;
                bad.splice(i..i, std::iter::repeat_n(rng.next() as u8, n));
            }
        }
        let Ok(r) = open(&bad) else { continue };
        let mut s = r.messages();
        let msgs: Vec<Logged> = s.by_ref().collect();
        let out = s.finish().unwrap();
        match out.state {
            LogState::Finished => {
                assert!(same(&msgs, &clean), "case {case}: finished but read differently");
                assert_eq!(r.metadata(), &clean_meta, "case {case}");
            }
            LogState::Unfinished => {
                assert!(same(&msgs, &clean[..msgs.len()]), "case {case}: unfinished but not a prefix");
                assert!(msgs.len().is_multiple_of(75), "case {case}: {} messages is not whole chunks", msgs.len());
            }
            LogState::Damaged => assert!(!out.damage.is_empty()),
        }
    }
}

#[test]
fn attachments_read_back_and_a_damaged_one_is_an_error_not_a_panic() {
    let mut buf = Vec::new();
    {
        let mut sink = McapSink::new(&mut buf, TimeBase::Sim { start_utc_ns: START }).unwrap();
        sink.plant_state(&PlantState::default());
        let files = crate::RunFiles { scenario: "name = \"x\"", summary: "{\"duration_s\": 1}", layout: "{}" };
        sink.finish_run(&files).unwrap();
    }
    let log = read(&buf).unwrap();
    let names: Vec<&str> = log.attachments.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names, ["scenario.toml", "summary.json", "layout.json"]);
    assert_eq!(log.attachments[1].data, b"{\"duration_s\": 1}");
    assert_eq!(log.attachments[1].media_type, "application/json");
    // A flipped byte in the summary's text: its CRC says so; the rest still reads.
    let at = buf.windows(16).position(|w| w == b"{\"duration_s\": 1".as_slice()).unwrap();
    let damaged = |bytes: &[u8]| {
        let log = read(bytes).unwrap();
        assert_eq!(log.outcome.state, LogState::Damaged);
        let d = &log.outcome.damage[0];
        assert_eq!((d.kind, d.messages_lost), (DamageKind::Metadata, Some(0)), "{d:?}");
        assert!(d.drops_data(), "a file of the run is lost");
        assert_eq!(log.messages.len(), 1, "the messages still read");
        (d.what.clone(), log.attachments.iter().map(|a| a.name.clone()).collect::<Vec<_>>())
    };
    let mut bad = buf.clone();
    bad[at + 3] ^= 0x20;
    let (what, left) = damaged(&bad);
    assert!(what.contains("attachment") && what.contains("CRC"), "{what}");
    assert_eq!(left, ["scenario.toml", "layout.json"]);
    // A hostile data length (far past the record): damage, no allocation of it.
    let mut bad = buf.clone();
    bad[at - 8..at].copy_from_slice(&u64::MAX.to_le_bytes());
    let (what, _) = damaged(&bad);
    assert!(what.contains("attachment data"), "{what}");
}

/// Issue 26: what a rewritten log lost is read back as it was written, and a record that cannot
/// be read means "lost an unknown amount", never "lost nothing".
#[test]
fn a_losses_record_reads_back_as_the_spans_it_names() {
    let mut lost = Damage::new("the chunk's CRC fails", 2709, 388_192);
    lost.chunk = Some(3);
    lost.start_ns = Some(START + 2_000_000_000);
    lost.end_ns = Some(START + 3_000_000_000);
    lost.messages_lost = Some(12_345);
    let mut unknown = Damage::new("the data section's CRC fails", 9, 10);
    unknown.kind = DamageKind::Unlocated;
    let record = losses_metadata(&[lost.clone(), unknown.clone()], Some(START));
    let (spans, start) = losses(&record);
    assert_eq!(start, Some(START));
    // Each comes back as a span dropped when the log was rewritten, with every figure it had.
    for (back, sent) in spans.iter().zip([&lost, &unknown]) {
        assert_eq!(back.kind, DamageKind::Dropped);
        assert_eq!(Damage { kind: sent.kind, ..back.clone() }, *sent);
    }
    assert_eq!(spans.len(), 2);
    let line = spans[0].describe(Some(START));
    assert!(
        line.contains("chunk 3 of the log it was rewritten from") && line.contains("12345 messages lost"),
        "{line}"
    );
    // A record with a span missing, a field that is no number, or more spans than entries.
    let mut missing = record.clone();
    missing.remove("1.offset");
    let mut garbled = record.clone();
    garbled.insert("0.messages_lost".into(), "many".into());
    let lying = BTreeMap::from([("spans".to_string(), u64::MAX.to_string())]);
    for (case, bad) in [("missing", missing), ("garbled", garbled), ("lying", lying)] {
        let (spans, _) = losses(&bad);
        assert_eq!(spans.len(), 1, "{case}");
        assert_eq!((spans[0].kind, spans[0].messages_lost), (DamageKind::Dropped, None), "{case}");
        assert!(spans[0].describe(None).contains("what the log lost is unknown"), "{case}");
    }
}

#[test]
fn damage_whose_log_start_was_lost_says_when_in_utc() {
    let mut d = super::damage::Damage::new("a chunk whose CRC does not match", 100, 900);
    d.chunk = Some(0);
    d.start_ns = Some(1_798_193_281_123_456_789);
    d.end_ns = Some(1_798_193_282_000_000_000);
    d.messages_lost = Some(12);
    let line = d.describe(None);
    assert!(line.contains("2026-12-25 10:08:01.123 UTC"), "{line}");
    assert!(!line.contains(" ns"), "no raw nanoseconds: {line}");
    assert!(d.describe(Some(1_798_193_281_000_000_000)).contains("0.123 s"), "{}", d.describe(Some(0)));
}
