//! [`ScenarioError`]: a scenario that cannot be used, named by file, line and field, and the
//! search that finds a field's line in the file.

use std::fmt;
use std::path::{Path, PathBuf};

use super::validate::FieldError;

/// A scenario that cannot be used: where, which field, and what to change.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct ScenarioError {
    /// The file (or `<built-in default>`).
    pub origin: String,
    /// 1-based line, when the problem has a place in the file.
    pub line: Option<usize>,
    /// Dotted path of the field.
    pub field: Option<String>,
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.origin)?;
        if let Some(l) = self.line {
            write!(f, ":{l}")?;
        }
        write!(f, ": ")?;
        if let Some(field) = &self.field {
            write!(f, "{field}: ")?;
        }
        write!(f, "{}", self.message)
    }
}

impl ScenarioError {
    /// The file could not be read.
    pub(crate) fn unreadable(path: &Path, e: impl fmt::Display) -> Self {
        Self {
            origin: path.display().to_string(),
            line: None,
            field: None,
            message: format!("cannot read the scenario: {e}"),
        }
    }

    /// The TOML does not parse into the schema (syntax, type, unknown field): toml's message at
    /// its place, with the key of that line unless the message already names it.
    /// A type error on a field whose name carries a unit (`step_ns`, `at_s`) also says what the
    /// unit is and gives an example (decision 0027).
    pub(crate) fn unparsable(src: &str, origin: &str, e: &toml::de::Error) -> Self {
        let key = e.span().and_then(|s| key_at(src, s.start));
        let mut message = e.message().trim().to_string();
        if let Some(unit) = key.as_deref().filter(|_| is_type_error(&message)).and_then(|k| unit_sentence(k, &message))
        {
            message = format!("{message} ({unit})");
        }
        Self {
            origin: origin.to_string(),
            line: e.span().map(|s| line_of(src, s.start)),
            field: key.filter(|k| !e.message().contains(&format!("`{k}`"))),
            message,
        }
    }

    /// The values are out of range: the first problem located in the file, the next
    /// [`MAX_LISTED`] listed, the rest counted (a hostile file's thousands stay a screenful).
    pub(crate) fn invalid(src: &str, origin: &str, mut errors: Vec<FieldError>) -> Self {
        let first = errors.remove(0);
        let line = locate(src, &first.path);
        let mut more =
            errors.iter().take(MAX_LISTED).map(|e| format!("\n  also {}: {}", e.path, e.message)).collect::<String>();
        if errors.len() > MAX_LISTED {
            more += &format!("\n  and {} more problems", errors.len() - MAX_LISTED);
        }
        Self { origin: origin.to_string(), line, field: Some(first.path), message: format!("{}{more}", first.message) }
    }
}

/// Whether toml's message is about the value's type (not syntax or an unknown field).
fn is_type_error(message: &str) -> bool {
    message.starts_with("invalid type")
        || message.starts_with("invalid value")
        || message.contains("expected u")
        || message.contains("expected i")
}

/// What the unit suffix of `key` means, with an example: `step_ns: integer nanoseconds, e.g.
/// 100_000 for 0.1 ms`. `message` is toml's, which says whether an integer was expected.
fn unit_sentence(key: &str, message: &str) -> Option<String> {
    let key = key.rsplit('.').next().unwrap_or(key).trim().trim_matches('"');
    let integer = ["expected u8", "expected u16", "expected u32", "expected u64", "expected usize", "expected i"]
        .iter()
        .any(|t| message.contains(t));
    const UNITS: [(&str, &str, &str, &str); 14] = [
        ("_per_sqrt_s", "a noise density per square root of a second", "0.002", ""),
        ("_rad_s", "radians per second", "0.5", "1 rad/s is 57 deg/s"),
        ("_m_s2", "metres per second squared", "0.2", ""),
        ("_m_s", "metres per second", "1.5", ""),
        ("_ns", "nanoseconds", "100_000", "0.1 ms"),
        ("_us", "microseconds", "500", "0.5 ms"),
        ("_ms", "milliseconds", "50", "0.05 s"),
        ("_hz", "hertz (per second)", "1000", "a 1 ms period"),
        ("_rad", "radians", "0.1745", "10 deg"),
        ("_deg", "degrees", "80", ""),
        ("_kg", "kilograms", "1.5", "1500 g"),
        ("_rpm", "revolutions per minute", "7000", ""),
        ("_steps", "plant steps", "10", "1 ms of 0.1 ms steps"),
        ("_s", "seconds", "2.5", ""),
    ];
    let (_, unit, example, meaning) = UNITS
        .iter()
        .find(|(suffix, ..)| key.ends_with(suffix))
        .copied()
        .or_else(|| key.ends_with("_m").then_some(("_m", "metres", "0.25", "")))?;
    let kind = if integer { "integer " } else { "" };
    // A float field's example reads as one (`10.0`, not `10`).
    let example = if integer || example.contains('.') { example.to_string() } else { format!("{example}.0") };
    let meaning = if meaning.is_empty() { String::new() } else { format!(" for {meaning}") };
    Some(format!("{key}: {kind}{unit}, e.g. {example}{meaning}"))
}

/// The most problems an invalid scenario's error lists after the first.
const MAX_LISTED: usize = 20;

/// The key of the `key = value` line at `offset`, to name the field of a value that does not
/// parse (out of its type's range, say).
fn key_at(src: &str, offset: usize) -> Option<String> {
    let start = src[..offset.min(src.len())].rfind('\n').map_or(0, |i| i + 1);
    let line = src[start..].lines().next()?;
    let (key, _) = line.split_once('=')?;
    let key = key.trim().trim_matches('"');
    (!key.is_empty() && !key.starts_with('[') && !key.starts_with('#')).then(|| key.to_string())
}

fn line_of(src: &str, offset: usize) -> usize {
    src[..offset.min(src.len())].bytes().filter(|&b| b == b'\n').count() + 1
}

/// The line of the deepest part of a dotted path that exists in the document.
fn locate(src: &str, path: &str) -> Option<usize> {
    let doc = toml_edit::Document::parse(src.to_string()).ok()?;
    let segs: Vec<&str> = path.split('.').collect();
    let mut best = None;
    walk_table(doc.as_table(), &segs, &mut best);
    best.map(|offset| line_of(src, offset))
}

fn walk_table(table: &dyn toml_edit::TableLike, segs: &[&str], best: &mut Option<usize>) {
    let Some((seg, rest)) = segs.split_first() else { return };
    let Some((key, item)) = table.get_key_value(seg) else { return };
    if let Some(s) = key.span().or_else(|| item.span()) {
        *best = Some(s.start);
    }
    let index = rest.first().and_then(|s| s.parse::<usize>().ok());
    match item {
        toml_edit::Item::Table(t) => walk_table(t, rest, best),
        toml_edit::Item::Value(v) => walk_value(v, rest, index, best),
        toml_edit::Item::ArrayOfTables(a) => {
            if let Some(t) = index.and_then(|i| a.get(i)) {
                if let Some(s) = t.span() {
                    *best = Some(s.start);
                }
                walk_table(t, &rest[1..], best);
            }
        }
        toml_edit::Item::None => {}
    }
}

fn walk_value(value: &toml_edit::Value, segs: &[&str], index: Option<usize>, best: &mut Option<usize>) {
    match value {
        toml_edit::Value::InlineTable(t) => walk_table(t, segs, best),
        toml_edit::Value::Array(a) => {
            if let Some(v) = index.and_then(|i| a.get(i)) {
                if let Some(s) = v.span() {
                    *best = Some(s.start);
                }
                let rest = &segs[1..];
                walk_value(v, rest, rest.first().and_then(|s| s.parse().ok()), best);
            }
        }
        _ => {}
    }
}

/// Where a scenario comes from, for messages.
pub fn origin_of(path: Option<&PathBuf>) -> String {
    path.map_or_else(|| "<built-in default>".to_string(), |p| p.display().to_string())
}
