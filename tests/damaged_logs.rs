//! Damaged and foreign logs: every reader (`report`, `report --compare`, `recover`,
//! `sim --schedule-from`) ends in its documented message and exit code, never a panic (101) or a
//! signal, never a silently wrong summary.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use crate::common::{fresh_dir, rig};

/// `rig report` and `rig recover` on a damaged log (docs/guide/log.md).
const DAMAGED: i32 = 5;

/// A finished log of a short default `rig sim` run, made once.
fn short_log() -> &'static (PathBuf, Vec<u8>) {
    static LOG: OnceLock<(PathBuf, Vec<u8>)> = OnceLock::new();
    LOG.get_or_init(|| {
        let dir = fresh_dir("damaged-source");
        let out = rig(&["sim", "--duration", "1", "--out", dir.to_str().unwrap()]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let path = dir.join("run.mcap");
        let bytes = std::fs::read(&path).unwrap();
        (path, bytes)
    })
}

/// A default run's log (10 s: several chunks, where the short one has one), made once.
fn full_log() -> &'static (PathBuf, Vec<u8>) {
    static LOG: OnceLock<(PathBuf, Vec<u8>)> = OnceLock::new();
    LOG.get_or_init(|| {
        let dir = fresh_dir("damaged-full-source");
        let out = rig(&["sim", "--out", dir.to_str().unwrap()]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let path = dir.join("run.mcap");
        let bytes = std::fs::read(&path).unwrap();
        (path, bytes)
    })
}

/// `(opcode, offset, body length)` of every top-level record of a clean log.
fn records(bytes: &[u8]) -> Vec<(u8, usize, usize)> {
    let mut out = vec![];
    let mut at = 8;
    while at + 9 <= bytes.len() - 8 {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        out.push((bytes[at], at, len));
        at += 9 + len;
    }
    out
}

/// The `n`th record of `opcode`, from the end when `n` is negative.
fn nth(bytes: &[u8], opcode: u8, n: isize) -> (usize, usize) {
    let all: Vec<(usize, usize)> =
        records(bytes).into_iter().filter(|r| r.0 == opcode).map(|(_, o, l)| (o, l)).collect();
    assert!(!all.is_empty(), "no record 0x{opcode:02x}");
    let i = if n < 0 { all.len() as isize + n } else { n } as usize;
    all[i.min(all.len() - 1)]
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// Never a panic, never a signal.
fn no_crash(o: &Output, case: &str, cmd: &str) {
    let t = text(o);
    assert!(o.status.code().is_some(), "{case}: {cmd} died by a signal: {t}");
    assert_ne!(o.status.code(), Some(101), "{case}: {cmd} panicked: {t}");
    assert!(!t.contains("panicked"), "{case}: {cmd}: {t}");
}

/// What every command must do with a case.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Expect {
    /// Not MCAP at all: an error (2) from every command.
    NotMcap,
    /// Damaged: report 5; recover 5 when it drops something (`drops`), else 0 with a warning.
    Damaged { drops: bool },
    /// Unfinished (cut at a record boundary): report 0 saying so, recover 0; or, when the cut
    /// leaves no chunk (`empty`), recover 2: there is nothing to recover (issue 26).
    Unfinished { empty: bool },
    /// A valid MCAP file that is no rig log: report and replay refuse it (2).
    Foreign,
}

fn check(case: &str, bytes: &[u8], expect: Expect, dir: &Path) {
    let log = dir.join(format!("{case}.mcap"));
    std::fs::write(&log, bytes).unwrap();
    let log_s = log.to_str().unwrap();
    let rep = rig(&["report", log_s]);
    no_crash(&rep, case, "report");
    let (rt, rc) = (text(&rep), rep.status.code());
    let out = dir.join(format!("{case}.recovered.mcap"));
    let rec = rig(&["recover", log_s, "-o", out.to_str().unwrap()]);
    no_crash(&rec, case, "recover");
    let (ct, cc) = (text(&rec), rec.status.code());
    let cmp = rig(&["report", "--compare", log_s, short_log().0.to_str().unwrap(), "--out", dir.to_str().unwrap()]);
    no_crash(&cmp, case, "compare");
    let replay =
        rig(&["sim", "--schedule-from", log_s, "--duration", "0.3", "--no-log", "--out", dir.to_str().unwrap()]);
    no_crash(&replay, case, "sim --schedule-from");
    let pt = text(&replay);
    match expect {
        Expect::NotMcap => {
            for (o, t) in [(&rep, &rt), (&rec, &ct), (&cmp, &text(&cmp)), (&replay, &pt)] {
                assert_eq!(o.status.code(), Some(2), "{case}: {t}");
                assert!(t.contains("is not an MCAP log"), "{case}: {t}");
            }
            assert!(!out.exists(), "{case}: recover wrote {}", out.display());
        }
        Expect::Damaged { drops } => {
            assert_eq!(rc, Some(DAMAGED), "{case}: report: {rt}");
            assert!(rt.contains("is damaged") && !rt.contains("s simulated"), "{case}: report: {rt}");
            assert_eq!(cmp.status.code(), Some(DAMAGED), "{case}: compare: {}", text(&cmp));
            assert_eq!(replay.status.code(), Some(2), "{case}: replay: {pt}");
            assert!(pt.contains("is damaged"), "{case}: replay: {pt}");
            if ct.contains("no message could be recovered") {
                // Nothing readable is no log: an error, and no file (issue 26).
                assert!(drops && cc == Some(2) && !out.exists(), "{case}: recover: {ct}");
                return;
            }
            assert_eq!(cc, Some(if drops { DAMAGED } else { 0 }), "{case}: recover: {ct}");
            assert!(ct.contains("is damaged"), "{case}: recover: {ct}");
            // What recover wrote is a finished file; what it dropped makes it partial still.
            let again_path = dir.join(format!("{case}.again.mcap"));
            let again = rig(&["recover", out.to_str().unwrap(), "-o", again_path.to_str().unwrap()]);
            let at = text(&again);
            if drops {
                assert_eq!(again.status.code(), Some(DAMAGED), "{case}: {at}");
                assert!(at.contains("is incomplete (rewritten without what it lost)"), "{case}: {at}");
            } else {
                assert!(again.status.success() && !at.contains("is damaged"), "{case}: {at}");
            }
        }
        Expect::Unfinished { empty } => {
            assert_eq!(rc, Some(0), "{case}: report: {rt}");
            assert!(rt.contains("was not finished"), "{case}: report: {rt}");
            if empty {
                assert_eq!(cc, Some(2), "{case}: recover: {ct}");
                assert!(ct.contains("no message could be recovered (the file holds none)"), "{case}: recover: {ct}");
                assert!(!out.exists(), "{case}: recover wrote {}", out.display());
            } else {
                assert_eq!(cc, Some(0), "{case}: recover: {ct}");
            }
        }
        Expect::Foreign => {
            assert_eq!(rc, Some(2), "{case}: report: {rt}");
            assert!(rt.contains("not a rig log"), "{case}: report: {rt}");
            assert_eq!(replay.status.code(), Some(2), "{case}: replay: {pt}");
            assert!(pt.contains("not a rig log"), "{case}: replay: {pt}");
            assert_eq!(cc, Some(0), "{case}: recover of a valid MCAP file: {ct}");
        }
    }
}

fn flip(bytes: &[u8], at: usize) -> Vec<u8> {
    let mut b = bytes.to_vec();
    b[at] ^= 0x08;
    b
}

fn with_u64(bytes: &[u8], at: usize, v: u64) -> Vec<u8> {
    let mut b = bytes.to_vec();
    b[at..at + 8].copy_from_slice(&v.to_le_bytes());
    b
}

/// A valid MCAP file with channels of its own and no rig metadata.
fn foreign_mcap() -> Vec<u8> {
    let mut w = mcap::Writer::new(std::io::Cursor::new(Vec::new())).unwrap();
    let schema = w.add_schema("geometry_msgs/Point", "jsonschema", b"{}").unwrap();
    let ch = w.add_channel(schema, "/points", "json", &Default::default()).unwrap();
    for i in 0..100u64 {
        let h = mcap::records::MessageHeader { channel_id: ch, sequence: i as u32, log_time: i, publish_time: i };
        w.write_to_known_channel(&h, br#"{"x":1}"#).unwrap();
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

#[test]
fn every_kind_of_damage_ends_in_its_message_and_exit_code() {
    let (_, clean) = short_log();
    let dir = fresh_dir("damaged-table");
    let (chunk0, chunk0_len) = nth(clean, 0x06, 0);
    let (chunk1, chunk1_len) = nth(clean, 0x06, 1);
    let (last_chunk, _) = nth(clean, 0x06, -1);
    let (index, _) = nth(clean, 0x07, 0);
    let (meta0, meta0_len) = nth(clean, 0x0C, 0);
    let (data_end, _) = nth(clean, 0x0F, 0);
    let (schema, _) = nth(clean, 0x03, 0);
    let (channel, _) = nth(clean, 0x04, 0);
    let (chunk_index, _) = nth(clean, 0x08, 0);
    let (stats, _) = nth(clean, 0x0B, 0);
    let footer = clean.len() - 8 - 29;
    let n = clean.len();
    let random: Vec<u8> = (0..50_000u32).map(|i| (i.wrapping_mul(2654435761) >> 11) as u8).collect();
    let damaged = Expect::Damaged { drops: true };
    let intact = Expect::Damaged { drops: false };
    let cases: Vec<(&str, Vec<u8>, Expect)> = vec![
        // Foreign files.
        ("empty", vec![], Expect::NotMcap),
        ("text", b"[rig]\nname = \"not a log\"\n".to_vec(), Expect::NotMcap),
        ("png", b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR\0\0\0\x10".to_vec(), Expect::NotMcap),
        ("random", random.clone(), Expect::NotMcap),
        ("foreign-mcap", foreign_mcap(), Expect::Foreign),
        // Truncations.
        ("cut-in-magic", clean[..5].to_vec(), Expect::NotMcap),
        ("cut-in-header", clean[..12].to_vec(), damaged),
        ("cut-mid-first-chunk", clean[..chunk0 + chunk0_len / 2].to_vec(), damaged),
        // A short log may be one chunk: then a cut at its "second" leaves none.
        ("cut-at-second-chunk", clean[..chunk1].to_vec(), Expect::Unfinished { empty: chunk1 == chunk0 }),
        ("cut-mid-second-chunk", clean[..chunk1 + chunk1_len / 3].to_vec(), damaged),
        ("cut-at-last-chunk", clean[..last_chunk].to_vec(), Expect::Unfinished { empty: last_chunk == chunk0 }),
        ("cut-mid-summary", clean[..(data_end + footer) / 2].to_vec(), intact),
        ("cut-in-footer", clean[..n - 20].to_vec(), intact),
        ("cut-last-byte", clean[..n - 1].to_vec(), intact),
        // Bit flips in each record type.
        ("flip-header-magic", flip(clean, 3), Expect::NotMcap),
        ("flip-header-record", flip(clean, 8 + 9 + 2), damaged),
        ("flip-chunk-header-time", flip(clean, chunk1 + 9 + 3), damaged),
        ("flip-chunk-body", flip(clean, chunk1 + chunk1_len / 2), damaged),
        ("flip-message-index", flip(clean, index + 9 + 8), damaged),
        ("flip-metadata", flip(clean, meta0 + meta0_len / 2), damaged),
        ("flip-data-end", flip(clean, data_end + 9 + 1), damaged),
        ("flip-summary-schema", flip(clean, schema + 12), intact),
        ("flip-summary-channel", flip(clean, channel + 12), intact),
        ("flip-chunk-index", flip(clean, chunk_index + 9 + 17), intact),
        ("flip-statistics", flip(clean, stats + 9 + 1), intact),
        ("flip-footer", flip(clean, footer + 9 + 2), intact),
        ("flip-end-magic", flip(clean, n - 2), intact),
        // Huge declared lengths.
        (
            "bytes-9-17-ff",
            {
                let mut b = clean.clone();
                b[9..17].fill(0xff);
                b
            },
            intact,
        ),
        ("chunk-length-max", with_u64(clean, chunk1 + 1, u64::MAX), damaged),
        ("chunk-length-2^62", with_u64(clean, chunk1 + 1, 1 << 62), damaged),
        ("chunk-length-beyond-file", with_u64(clean, chunk1 + 1, n as u64), damaged),
        ("uncompressed-size-huge", with_u64(clean, chunk1 + 9 + 16, 1 << 62), damaged),
        ("metadata-length-max", with_u64(clean, meta0 + 1, u64::MAX), damaged),
        ("summary-start-max", with_u64(clean, footer + 9, u64::MAX), intact),
        (
            "garbage-in-the-middle",
            {
                let mut b = clean.clone();
                b.splice(chunk1..chunk1, random[..5000].iter().copied());
                b
            },
            damaged,
        ),
    ];
    for (case, bytes, expect) in &cases {
        check(case, bytes, *expect, &dir);
    }
}

/// The issue's example: one flipped bit near the middle of the default run's log.
#[test]
fn one_flipped_bit_mid_file_is_named_by_report_and_recover() {
    let dir = fresh_dir("damaged-flip");
    let clean = &full_log().1;
    let total = rig_recorder::read::read(clean).unwrap().messages.len() as u64;
    // The chunk around the middle of the file, a bit in the middle of it.
    let (at, len) = records(clean)
        .into_iter()
        .filter(|r| r.0 == 0x06)
        .map(|(_, o, l)| (o, l))
        .find(|(o, l)| o + 9 + l > clean.len() / 2)
        .unwrap();
    let bad_path = dir.join("flipped.mcap");
    std::fs::write(&bad_path, flip(clean, at + 9 + len / 2)).unwrap();
    let bad = bad_path.to_str().unwrap();

    let rep = rig(&["report", bad]);
    let t = text(&rep);
    assert_eq!(rep.status.code(), Some(DAMAGED), "{t}");
    assert!(t.contains("is damaged") && t.contains(&format!("(bytes {at}..")) && !t.contains("s simulated"), "{t}");

    let json = dir.join("partial.json");
    let rep = rig(&["report", bad, "--allow-partial", "--json", json.to_str().unwrap()]);
    let t = text(&rep);
    assert!(rep.status.success() && t.contains("PARTIAL"), "{t}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["partial"], true);
    let d = &v["damage"][0];
    assert_eq!(d["offset"], at as u64, "{v}");
    let lost = d["messages_lost"].as_u64().expect("a count of the messages lost");
    assert!(lost > 0 && d["start_s"].as_f64().unwrap() < d["end_s"].as_f64().unwrap(), "{d}");

    let fixed = dir.join("fixed.mcap");
    let rec = rig(&["recover", bad, "-o", fixed.to_str().unwrap()]);
    let t = text(&rec);
    assert_eq!(rec.status.code(), Some(DAMAGED), "{t}");
    assert!(
        t.contains(&format!("{} messages recovered", total - lost)) && t.contains(&format!("{lost} messages")),
        "{t}"
    );
    let again = rig_recorder::read::read(&std::fs::read(&fixed).unwrap()).unwrap();
    assert!(again.finished);
    assert_eq!(again.messages.len() as u64, total - lost);
    assert!(again.metadata["rig.recovered"]["damage"].contains("chunk"));
    // What it lost travels with it (issue 26): the recovered log reads as partial.
    assert_eq!(again.outcome.state, rig_recorder::read::LogState::Damaged);
    assert_eq!(again.outcome.lost(), (lost, false));
    assert_eq!(again.outcome.damage[0].kind, rig_recorder::read::DamageKind::Dropped);
}

/// Issue 26, point 1: a recovered log read as complete. Every reader treats it as the damaged
/// log it came from: report and compare exit 5 (PARTIAL with --allow-partial), a timing replay
/// refuses it naming the gap's time; and recovering nothing is an error.
#[test]
fn a_recovered_log_carries_its_losses_to_every_reader() {
    let (log, clean) = full_log();
    let dir = fresh_dir("damaged-recovered");
    // GIVEN the middle chunk flipped, and recovered
    let chunks: Vec<(usize, usize)> =
        records(clean).into_iter().filter(|r| r.0 == 0x06).map(|(_, o, l)| (o, l)).collect();
    assert!(chunks.len() >= 3, "{} chunks", chunks.len());
    let (at, len) = chunks[chunks.len() / 2];
    let bad = dir.join("bad.mcap");
    std::fs::write(&bad, flip(clean, at + 9 + len / 2)).unwrap();
    let fixed = dir.join("fixed.mcap");
    let rec = rig(&["recover", bad.to_str().unwrap(), "-o", fixed.to_str().unwrap()]);
    assert_eq!(rec.status.code(), Some(DAMAGED), "{}", text(&rec));
    assert!(text(&rec).contains("rig.losses"), "{}", text(&rec));
    let f = fixed.to_str().unwrap();
    // WHEN it is reported: exit 5, naming the chunk it lost and when
    let rep = rig(&["report", f]);
    let t = text(&rep);
    assert_eq!(rep.status.code(), Some(DAMAGED), "{t}");
    let chunk = chunks.len() / 2;
    assert!(
        t.contains("is incomplete (rewritten without what it lost)")
            && t.contains(&format!("chunk {chunk} of the log it was rewritten from"))
            && t.contains("s into the log")
            && !t.contains("s simulated"),
        "{t}"
    );
    let rep = rig(&["report", f, "--allow-partial"]);
    assert!(rep.status.success() && text(&rep).contains("PARTIAL"), "{}", text(&rep));
    let cmp = rig(&["report", "--compare", f, log.to_str().unwrap(), "--out", dir.to_str().unwrap()]);
    assert_eq!(cmp.status.code(), Some(DAMAGED), "{}", text(&cmp));
    // AND replayed: refused, naming the lost span, nothing flown
    let replay = rig(&["sim", "--schedule-from", f, "--no-log", "--json", dir.join("r.json").to_str().unwrap()]);
    let t = text(&replay);
    assert_eq!(replay.status.code(), Some(2), "{t}");
    assert!(t.contains("is incomplete") && t.contains(" s to ") && !t.contains("DIVERGED"), "{t}");
    assert!(!dir.join("r.json").exists());

    // GIVEN every chunk damaged: nothing to recover, an error naming why, and no file
    let mut all = clean.clone();
    for (o, l) in &chunks {
        all[o + 9 + l / 2] ^= 0x08;
    }
    // And an 8-byte file that is the magic alone.
    let magic = clean[..8].to_vec();
    for (case, bytes) in [("every-chunk", all), ("magic-only", magic)] {
        let input = dir.join(format!("{case}.mcap"));
        std::fs::write(&input, bytes).unwrap();
        let out = dir.join(format!("{case}.recovered.mcap"));
        let rec = rig(&["recover", input.to_str().unwrap(), "-o", out.to_str().unwrap()]);
        let t = text(&rec);
        assert_eq!(rec.status.code(), Some(2), "{case}: {t}");
        assert!(t.contains("no message could be recovered") && t.contains(input.to_str().unwrap()), "{case}: {t}");
        assert!(!out.exists(), "{case}: recover wrote {}", out.display());
    }
    // An existing output is never written over.
    let rec = rig(&["recover", bad.to_str().unwrap(), "-o", fixed.to_str().unwrap()]);
    assert!(rec.status.code() == Some(2) && text(&rec).contains("exists already"), "{}", text(&rec));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `rig recover -o` onto a full disk leaves no partial file (the file size limit stands in for
/// the disk: writes past it fail with EFBIG).
#[test]
fn recover_onto_a_full_disk_leaves_no_partial_output() {
    use std::os::unix::process::CommandExt;
    let (log, _) = short_log();
    let dir = fresh_dir("damaged-full");
    let out = dir.join("out.mcap");
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_rig"));
    cmd.args(["recover", log.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            let lim = libc::rlimit { rlim_cur: 64 << 10, rlim_max: 64 << 10 };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let o = cmd.output().unwrap();
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(t.contains("out.mcap was not written") && t.contains("File too large"), "{t}");
    let left: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}
