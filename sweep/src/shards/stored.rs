//! `results.json`: a shard's `CellResult`s, stored so that every f64 reads back bit for bit.
//!
//! JSON has no NaN or infinities (serde_json writes them as `null`, which then reads back as
//! nothing or fails), and a failed run's figures are NaN. So a stored number is a JSON number when
//! finite (serde_json writes the shortest form that parses back to the same bits, `-0.0` too) and a
//! string otherwise: `"inf"`, `"-inf"`, `"NaN"` (the NaN Rust's `f64::NAN` is) or
//! `"NaN:0x7ff8000000000001"` (any other NaN, its bits).

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::run::{AxisEnd, CellResult, Status};
use rig_metrics::verdict::{Check, Outcome};

/// An f64 stored exactly.
#[derive(Debug, Clone, Copy)]
pub struct F64(pub f64);

impl Serialize for F64 {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let x = self.0;
        if x.is_finite() {
            s.serialize_f64(x)
        } else if x == f64::INFINITY {
            s.serialize_str("inf")
        } else if x == f64::NEG_INFINITY {
            s.serialize_str("-inf")
        } else if x.to_bits() == f64::NAN.to_bits() {
            s.serialize_str("NaN")
        } else {
            s.serialize_str(&format!("NaN:{:#018x}", x.to_bits()))
        }
    }
}

impl<'de> Deserialize<'de> for F64 {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = F64;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a number, or \"inf\", \"-inf\", \"NaN\" or \"NaN:0x<bits>\"")
            }
            fn visit_f64<E: serde::de::Error>(self, x: f64) -> Result<F64, E> {
                Ok(F64(x))
            }
            fn visit_u64<E: serde::de::Error>(self, x: u64) -> Result<F64, E> {
                Ok(F64(x as f64))
            }
            fn visit_i64<E: serde::de::Error>(self, x: i64) -> Result<F64, E> {
                Ok(F64(x as f64))
            }
            fn visit_str<E: serde::de::Error>(self, s: &str) -> Result<F64, E> {
                let nan_bits = |h: &str| u64::from_str_radix(h, 16).ok().map(f64::from_bits).filter(|x| x.is_nan());
                match s {
                    "inf" => Ok(F64(f64::INFINITY)),
                    "-inf" => Ok(F64(f64::NEG_INFINITY)),
                    "NaN" => Ok(F64(f64::NAN)),
                    _ => s
                        .strip_prefix("NaN:0x")
                        .and_then(nan_bits)
                        .map(F64)
                        .ok_or_else(|| E::invalid_value(serde::de::Unexpected::Str(s), &self)),
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// One `CellResult` as stored.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoredResult {
    pub index: usize,
    pub status: Status,
    pub diverged_at_s: Option<F64>,
    pub rms_error: F64,
    pub steady_state_error: F64,
    pub chattering_rpm: F64,
    pub saturation_share: F64,
    pub deadline_misses: u64,
    pub deadline_miss_share: F64,
    pub dropped_cycles: u64,
    pub wall_s: F64,
    pub error: Option<String>,
    pub checks: Vec<StoredCheck>,
    /// Each axis's `(final error, rms error)` (absent in results of older shards).
    #[serde(default)]
    pub axes: std::collections::BTreeMap<String, (F64, F64)>,
}

/// One verdict as stored (its measured value may be NaN too).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoredCheck {
    pub name: String,
    pub metric: String,
    pub value: Option<F64>,
    pub bound: String,
    pub outcome: Outcome,
    pub detail: Option<String>,
}

impl From<&CellResult> for StoredResult {
    fn from(r: &CellResult) -> Self {
        // Destructured whole: a field added to CellResult does not compile until it is stored.
        let CellResult {
            index,
            status,
            diverged_at_s,
            rms_error,
            steady_state_error,
            chattering_rpm,
            saturation_share,
            deadline_misses,
            deadline_miss_share,
            dropped_cycles,
            wall_s,
            error,
            checks,
            axes,
        } = r;
        Self {
            index: *index,
            status: *status,
            diverged_at_s: diverged_at_s.map(F64),
            rms_error: F64(*rms_error),
            steady_state_error: F64(*steady_state_error),
            chattering_rpm: F64(*chattering_rpm),
            saturation_share: F64(*saturation_share),
            deadline_misses: *deadline_misses,
            deadline_miss_share: F64(*deadline_miss_share),
            dropped_cycles: *dropped_cycles,
            wall_s: F64(*wall_s),
            error: error.clone(),
            checks: checks
                .iter()
                .map(|c| {
                    let Check { name, metric, value, bound, outcome, detail } = c;
                    StoredCheck {
                        name: name.clone(),
                        metric: metric.clone(),
                        value: value.map(F64),
                        bound: bound.clone(),
                        outcome: *outcome,
                        detail: detail.clone(),
                    }
                })
                .collect(),
            axes: axes.iter().map(|(k, a)| (k.clone(), (F64(a.final_error), F64(a.rms_error)))).collect(),
        }
    }
}

impl From<StoredResult> for CellResult {
    fn from(r: StoredResult) -> Self {
        Self {
            index: r.index,
            status: r.status,
            diverged_at_s: r.diverged_at_s.map(|x| x.0),
            rms_error: r.rms_error.0,
            steady_state_error: r.steady_state_error.0,
            chattering_rpm: r.chattering_rpm.0,
            saturation_share: r.saturation_share.0,
            deadline_misses: r.deadline_misses,
            deadline_miss_share: r.deadline_miss_share.0,
            dropped_cycles: r.dropped_cycles,
            wall_s: r.wall_s.0,
            error: r.error,
            checks: r
                .checks
                .into_iter()
                .map(|c| Check {
                    name: c.name,
                    metric: c.metric,
                    value: c.value.map(|x| x.0),
                    bound: c.bound,
                    outcome: c.outcome,
                    detail: c.detail,
                })
                .collect(),
            axes: r.axes.into_iter().map(|(k, (e, rms))| (k, AxisEnd { final_error: e.0, rms_error: rms.0 })).collect(),
        }
    }
}

/// `results.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResultsFile {
    pub format: u32,
    pub shard: usize,
    pub shards: usize,
    /// The sweep's fingerprint, as in `shard.json`.
    pub fingerprint: String,
    /// SHA-256 of the shard, its fingerprint and its results as JSON ([`ResultsFile::digest_of`]):
    /// a merge refuses a file edited or damaged after the shard wrote it.
    pub digest: String,
    pub results: Vec<StoredResult>,
}

impl ResultsFile {
    /// The file of shard `shard` of `shards`, its digest computed.
    pub fn new(format: u32, shard: usize, shards: usize, fingerprint: String, results: Vec<StoredResult>) -> Self {
        let mut f = Self { format, shard, shards, fingerprint, digest: String::new(), results };
        f.digest = f.digest_of();
        f
    }

    /// What the digest of this content is. Every f64 is stored so that it reads back bit for bit
    /// and serde_json writes each in one shortest form, so a file read back hashes as written;
    /// an edited value (a digit, a status, a run's index) does not.
    pub fn digest_of(&self) -> String {
        use sha2::{Digest, Sha256};
        let mut h = Sha256::new();
        h.update(format!("{} {} {} {}\n", self.format, self.shard, self.shards, self.fingerprint));
        h.update(serde_json::to_vec(&self.results).expect("stored results encode as JSON"));
        super::hex(&h.finalize())
    }

    /// Whether the content is what was written: an error saying so when not.
    pub fn verify(&self) -> Result<(), String> {
        let got = self.digest_of();
        if got != self.digest {
            return Err(format!(
                "results.json does not match its digest (written {}, content now {}): the file was edited or damaged after its shard wrote it; run the shard again",
                super::short(&self.digest),
                super::short(&got)
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bits(r: &CellResult) -> Vec<u64> {
        let mut v = vec![
            r.rms_error.to_bits(),
            r.steady_state_error.to_bits(),
            r.chattering_rpm.to_bits(),
            r.saturation_share.to_bits(),
            r.deadline_miss_share.to_bits(),
            r.wall_s.to_bits(),
            r.diverged_at_s.map_or(1, f64::to_bits),
        ];
        v.extend(r.checks.iter().map(|c| c.value.map_or(1, f64::to_bits)));
        v.extend(r.axes.values().flat_map(|a| [a.final_error.to_bits(), a.rms_error.to_bits()]));
        v
    }

    #[test]
    fn every_f64_reads_back_bit_for_bit() {
        let odd_nan = f64::from_bits(0x7ff8_0000_0000_0001);
        let neg_nan = -f64::NAN;
        let awkward = [
            0.1 + 0.2,
            -0.0,
            f64::MIN_POSITIVE / 3.0,
            f64::MAX,
            1e-320,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            odd_nan,
            neg_nan,
            std::f64::consts::PI,
            3.0,
        ];
        for (i, &x) in awkward.iter().enumerate() {
            let y = awkward[(i + 5) % awkward.len()];
            let r = CellResult {
                index: i,
                status: if x.is_nan() { Status::Failed } else { Status::Ok },
                diverged_at_s: (i % 2 == 0).then_some(y),
                rms_error: x,
                steady_state_error: y,
                chattering_rpm: -x,
                saturation_share: x * 0.5,
                deadline_misses: u64::MAX - i as u64,
                deadline_miss_share: y,
                dropped_cycles: i as u64,
                wall_s: x,
                error: x.is_nan().then(|| "a \"quoted\"\nerror".into()),
                checks: vec![Check {
                    name: "c".into(),
                    metric: "m".into(),
                    value: Some(y),
                    bound: "< 1".into(),
                    outcome: Outcome::Failed,
                    detail: None,
                }],
                axes: [("z".to_string(), AxisEnd { final_error: y, rms_error: x })].into(),
            };
            let text = serde_json::to_string(&StoredResult::from(&r)).unwrap();
            let back: CellResult = serde_json::from_str::<StoredResult>(&text).unwrap().into();
            assert_eq!(bits(&back), bits(&r), "{text}");
            assert_eq!((back.index, back.status, back.error.clone()), (r.index, r.status, r.error.clone()));
            assert_eq!(back.deadline_misses, r.deadline_misses);
        }
        for bad in ["\"nan\"", "\"NaN:0x1\"", "\"NaN:zz\"", "null", "\"1.0\""] {
            assert!(serde_json::from_str::<F64>(bad).is_err(), "{bad}");
        }
    }

    /// Issue 26: an edited results.json was merged; its digest now reads back as written, and
    /// an edited value, status or index does not.
    #[test]
    fn the_digest_holds_through_the_file_and_catches_an_edit() {
        let r = |index: usize, x: f64| CellResult {
            index,
            status: Status::Ok,
            diverged_at_s: None,
            rms_error: x,
            steady_state_error: -0.0,
            chattering_rpm: f64::NAN,
            saturation_share: 0.1 + 0.2,
            deadline_misses: 3,
            deadline_miss_share: f64::from_bits(0x7ff8_0000_0000_0001),
            dropped_cycles: 0,
            wall_s: 1e-320,
            error: None,
            checks: vec![],
            axes: [("z".to_string(), crate::run::AxisEnd { final_error: -x, rms_error: x })].into(),
        };
        let file = ResultsFile::new(1, 1, 3, "f".repeat(64), [r(4, 0.123), r(5, 7.0)].iter().map(Into::into).collect());
        let text = serde_json::to_string_pretty(&file).unwrap();
        let back: ResultsFile = serde_json::from_str(&text).unwrap();
        back.verify().unwrap();
        for (from, to) in [("0.123", "0.124"), ("\"ok\"", "\"failed\""), ("\"index\": 5", "\"index\": 6")] {
            assert!(text.contains(from), "{from} in {text}");
            let edited: ResultsFile = serde_json::from_str(&text.replacen(from, to, 1)).unwrap();
            let e = edited.verify().unwrap_err();
            assert!(e.contains("does not match its digest"), "{from}: {e}");
        }
    }
}
