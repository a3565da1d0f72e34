//! What a log lost: [`Damage`], one region each, and the [`LOSSES_METADATA`] record a rewritten
//! log (`rig recover`) carries them in.

use std::collections::BTreeMap;

use serde::Serialize;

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
    pub(super) fn new(what: impl Into<String>, offset: u64, end_offset: u64) -> Self {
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
            // The log's start was lost with it: a rig log's times are UTC, so say when.
            (Some(t), None) if t >= 946_684_800 * rig_contract::time::NS_PER_S => rig_contract::time::utc_text(t),
            (Some(t), None) => format!("{:.3} s of log time", t as f64 * 1e-9),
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
