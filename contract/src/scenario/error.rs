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
    pub(crate) fn unparsable(src: &str, origin: &str, e: &toml::de::Error) -> Self {
        Self {
            origin: origin.to_string(),
            line: e.span().map(|s| line_of(src, s.start)),
            field: e.span().and_then(|s| key_at(src, s.start)).filter(|k| !e.message().contains(&format!("`{k}`"))),
            message: e.message().trim().to_string(),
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
