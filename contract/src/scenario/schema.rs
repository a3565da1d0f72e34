//! Names against the scenario schema: whether a dotted path (`attitude.law.ch7.roll.k1`, a sweep's
//! `take` or `set`) names a field the schema has, and the closest valid name when it does not.
//!
//! The schema is the serde types themselves: each segment is probed by deserialising the scenario
//! with that segment alone in its table, so `deny_unknown_fields` answers, with the names it
//! expected. Nothing here lists fields by hand, so a field added to a type is known at once.

use super::Scenario;
use crate::edit::set_path;

/// The closest of `candidates` to `name` by edit distance, when close enough to be a typo
/// (at most a third of the longer name, and at least one edit): `Some("attitude")` for `atitude`.
pub fn closest<'a>(name: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    candidates
        .into_iter()
        .map(|c| (edit_distance(name, c), c))
        .filter(|(d, c)| *d > 0 && *d <= name.chars().count().max(c.chars().count()).div_ceil(3))
        .min_by_key(|(d, _)| *d)
        .map(|(_, c)| c)
}

/// ` (did you mean `X`?)` when one candidate is close to `name`, else nothing.
pub fn did_you_mean<'a>(name: &str, candidates: impl IntoIterator<Item = &'a str>) -> String {
    closest(name, candidates).map_or(String::new(), |c| format!(" (did you mean `{c}`?)"))
}

/// Edit distance in characters, a swap of two neighbours counting as one edit (optimal string
/// alignment: `pdi` is one edit from `pid`).
pub fn edit_distance(a: &str, b: &str) -> usize {
    let (a, b): (Vec<char>, Vec<char>) = (a.chars().collect(), b.chars().collect());
    let mut d = vec![vec![0usize; b.len() + 1]; a.len() + 1];
    for (i, row) in d.iter_mut().enumerate() {
        row[0] = i;
    }
    for j in 0..=b.len() {
        d[0][j] = j;
    }
    for i in 1..=a.len() {
        for j in 1..=b.len() {
            let cost = usize::from(a[i - 1] != b[j - 1]);
            d[i][j] = (d[i - 1][j] + 1).min(d[i][j - 1] + 1).min(d[i - 1][j - 1] + cost);
            if i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1] {
                d[i][j] = d[i][j].min(d[i - 2][j - 2] + 1);
            }
        }
    }
    d[a.len()][b.len()]
}

/// Whether `path` names a field of the scenario schema, given `base`, a scenario's TOML table
/// (which decides, say, which law's gains exist under `attitude.law`). `Err`: which segment does
/// not exist, the names valid there and the closest one.
pub fn check_path(base: &toml::Table, path: &str) -> Result<(), String> {
    let segs: Vec<&str> = path.split('.').collect();
    if segs.iter().any(|s| s.is_empty()) {
        return Err(format!("`{path}` is not a dotted path"));
    }
    for k in 0..segs.len() {
        let mut probe = base.clone();
        // The segment alone in its table: an unknown field or variant is then the only error the
        // schema can raise about it.
        let parent = segs[..k].join(".");
        if k > 0 {
            set_path(&mut probe, &parent, Some(toml::Value::Table(toml::Table::new())))?;
        } else {
            probe.clear();
        }
        let here = segs[..=k].join(".");
        // A value no field of the schema takes as is, so a known name fails on its type instead.
        let sentinel = toml::Value::Datetime("1979-05-27T00:00:00Z".parse().expect("a valid datetime"));
        set_path(&mut probe, &here, Some(sentinel))?;
        let Err(e) = Scenario::deserialize_table(probe) else { continue };
        let message = e.message();
        let seg = segs[k];
        for kind in ["field", "variant"] {
            if message.contains(&format!("unknown {kind} `{seg}`")) {
                let valid = expected_names(message);
                let within = if k == 0 { "the scenario".to_string() } else { format!("`{parent}`") };
                let list = if valid.is_empty() { "none".to_string() } else { valid.join(", ") };
                return Err(format!(
                    "`{path}`: {within} has no {} `{seg}`{}; the names there: {list}",
                    if kind == "field" { "field" } else { "kind" },
                    did_you_mean(seg, valid.iter().map(String::as_str))
                ));
            }
        }
    }
    Ok(())
}

/// The backquoted names after `expected` in serde's unknown-field message.
fn expected_names(message: &str) -> Vec<String> {
    let Some((_, rest)) = message.split_once("expected") else { return vec![] };
    rest.split('`').skip(1).step_by(2).map(str::to_string).collect()
}

impl Scenario {
    /// The table as a scenario, unchecked (what a probe of the schema needs).
    fn deserialize_table(t: toml::Table) -> Result<Scenario, toml::de::Error> {
        t.try_into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn default_table() -> toml::Table {
        toml::from_str(include_str!("../../../scenarios/default.toml")).unwrap()
    }

    #[test]
    fn distance_counts_edits() {
        assert_eq!(edit_distance("", ""), 0);
        assert_eq!(edit_distance("atitude", "attitude"), 1);
        assert_eq!(edit_distance("kitten", "sitting"), 3);
        assert_eq!(edit_distance("pdi", "pid"), 1);
        assert_eq!(closest("atitude", ["attitude", "position"]), Some("attitude"));
        assert_eq!(closest("zzzz", ["attitude", "position"]), None);
    }

    #[test]
    fn valid_paths_resolve() {
        let t = default_table();
        for p in ["attitude", "position", "attitude.law", "attitude.rate_hz", "noise.attitude.compute_delay", "nominal"]
        {
            check_path(&t, p).unwrap_or_else(|e| panic!("{p}: {e}"));
        }
        // A law other than the base's, and a key of a map.
        check_path(&t, "attitude.law.pid").unwrap();
        check_path(&t, "log.topic_max_rate_hz.anything").unwrap();
    }

    #[test]
    fn a_typo_names_the_segment_and_the_closest_name() {
        let t = default_table();
        let e = check_path(&t, "atitude").unwrap_err();
        assert!(e.contains("the scenario has no field `atitude` (did you mean `attitude`?)"), "{e}");
        let e = check_path(&t, "attitude.rate_hzz").unwrap_err();
        assert!(e.contains("`attitude` has no field `rate_hzz` (did you mean `rate_hz`?)"), "{e}");
        let e = check_path(&t, "attitude.law.pdi").unwrap_err();
        assert!(e.contains("has no kind `pdi` (did you mean `pid`?)"), "{e}");
    }
}
