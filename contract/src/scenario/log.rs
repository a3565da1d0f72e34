//! `[log]`: what `run.mcap` keeps of each message (decision 0026). By default every message of
//! every recorded topic, every float as flown; a long soak may thin topics and round floats to
//! single precision to keep the file small. The run's summary is computed from every message
//! either way (the recorder and `rig sim` see them all); only the file is reduced.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::validate::Validator;
use crate::catalogue::{Message, Topic, TopicVisitor, topic};

/// The highest `max_rate_hz` accepted: above any loop this rig runs, and a whole ns period.
pub const MAX_LOG_RATE_HZ: f64 = 1e6;

/// How the log writes the rig messages' `f64` fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogFloats {
    /// As flown: bit for bit (the default).
    #[default]
    F64,
    /// Rounded to the nearest `f32` (24-bit mantissa: 6e-8 relative), as protobuf `float`:
    /// half the bytes of the floats, which are most of a realtime log.
    F32,
}

/// `[log]`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogConfig {
    #[serde(default)]
    pub floats: LogFloats,
    /// Every recorded topic but the run's events logged at most this often, Hz: the first
    /// message of each `1 / rate` interval of log time since the run's start is kept. Absent:
    /// every message.
    #[serde(default)]
    pub max_rate_hz: Option<f64>,
    /// The same, per topic (`attitude/internals`, `timing/plant`), over `max_rate_hz`; `inf`:
    /// every message of that topic.
    #[serde(default)]
    pub topic_max_rate_hz: BTreeMap<String, f64>,
}

impl LogConfig {
    /// Whether the file keeps less than every message bit for bit.
    pub fn reduces(&self) -> bool {
        self.floats != LogFloats::F64 || self.max_rate_hz.is_some() || !self.topic_max_rate_hz.is_empty()
    }

    /// The default: every message, bit for bit.
    pub fn keeps_everything(&self) -> bool {
        !self.reduces()
    }

    /// The rate `name` (a topic, with or without its leading `/`) is thinned to, Hz; `None`:
    /// every message is logged.
    pub fn max_rate_of(&self, name: &str) -> Option<f64> {
        let name = name.strip_prefix('/').unwrap_or(name);
        match self.topic_max_rate_hz.get(name) {
            Some(hz) => Some(*hz),
            None if topic::EVENTS.matches(name) => None,
            None => self.max_rate_hz,
        }
        .filter(|hz| hz.is_finite())
    }

    /// Whether any topic is thinned.
    pub fn thins(&self) -> bool {
        self.max_rate_hz.is_some_and(f64::is_finite) || self.topic_max_rate_hz.values().any(|hz| hz.is_finite())
    }

    /// The interval of log time `name` is thinned to, ns ([`Self::max_rate_of`]).
    pub fn interval_ns(&self, name: &str) -> Option<u64> {
        self.max_rate_of(name).map(|hz| (1e9 / hz).round().max(1.0) as u64)
    }

    pub(crate) fn validate(&self, v: &mut Validator) {
        let rate = |v: &mut Validator, hz: f64, path: &str| {
            v.check(hz == f64::INFINITY || (hz > 0.0 && hz <= MAX_LOG_RATE_HZ), path, || {
                format!("must be within (0, {MAX_LOG_RATE_HZ}] Hz, or inf for every message (got {hz})")
            });
        };
        if let Some(hz) = self.max_rate_hz {
            rate(v, hz, "log.max_rate_hz");
        }
        for (name, hz) in &self.topic_max_rate_hz {
            let path = format!("log.topic_max_rate_hz.\"{name}\"");
            rate(v, *hz, &path);
            match topic::visit(name, Recorded) {
                Some((true, known)) if known == *name => {}
                Some((false, _)) => v.fail(&path, format!("`{name}` is the run's plumbing: it is never logged")),
                _ => v.fail(
                    &path,
                    format!(
                        "no recorded topic is called `{name}`{}; the recorded topics: {} (a family as `timing/plant`)",
                        super::schema::did_you_mean(name, topic::RECORDED.iter().copied()),
                        topic::RECORDED.join(", ")
                    ),
                ),
            }
            v.check(!topic::EVENTS.matches(name), &path, || {
                "the run's events are never thinned: each is the only record of what happened".into()
            });
        }
    }
}

/// Whether a catalogue topic is one the recorder logs, and its name (`timing/unknown` for a
/// family member of a role this build does not know).
struct Recorded;

impl TopicVisitor for Recorded {
    type Output = (bool, String);
    fn visit<T: Message>(self, topic: Topic<T>) -> (bool, String) {
        (topic.is_recorded(), topic.name())
    }
}
