//! `docs/reference/summary.md` against a real summary: the default scenario flown (2 s, in
//! process), its `summary.json` walked, every key looked for in the page, and every name the
//! page's first column starts with looked for in the file.

use std::collections::BTreeSet;

use rig_contract::scenario::Scenario;

/// Every object key of `v`, at any depth.
fn keys(v: &serde_json::Value, out: &mut BTreeSet<String>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                out.insert(k.clone());
                keys(x, out);
            }
        }
        serde_json::Value::Array(a) => a.iter().for_each(|x| keys(x, out)),
        _ => {}
    }
}

/// The words in backquotes of `text`, split at dots, brackets and commas (`axes.<x,y>` gives
/// `axes`, `x`, `y`).
fn quoted_words(text: &str) -> BTreeSet<String> {
    text.split('`')
        .skip(1)
        .step_by(2)
        .flat_map(|s| s.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).map(str::to_string))
        .filter(|w| !w.is_empty())
        .collect()
}

#[test]
fn summary_reference_names_every_field_of_a_summary() {
    let mut s = Scenario::from_toml(include_str!("../../scenarios/default.toml"), "scenarios/default.toml").unwrap();
    s.duration_s = 2.0;
    let mut builder = rig_metrics::SummaryBuilder::new(&s);
    let outcome = rig_sim::Simulation::new(&s).run(&mut builder);
    let mut summary = builder.finish(&outcome.into());
    summary.wall = Some(rig_metrics::Wall { elapsed_s: 1.0, real_time_factor: 2.0 });
    let json = serde_json::to_value(&summary).unwrap();
    let mut in_file = BTreeSet::new();
    keys(&json, &mut in_file);

    let page = std::fs::read_to_string(super::rust::root().join("docs/reference/summary.md")).unwrap();
    let named = quoted_words(&page);
    let missing: Vec<&String> = in_file.iter().filter(|k| !named.contains(*k)).collect();
    assert!(missing.is_empty(), "docs/reference/summary.md does not name these fields of summary.json: {missing:?}");

    // The first column's top-level names (`saturation.total_time_s` gives `saturation`) are keys
    // of the file.
    let top: Vec<String> = page
        .lines()
        .filter_map(|l| l.strip_prefix("| `"))
        .filter_map(|l| l.split(['`', '.', '[', ' ']).next())
        .filter(|w| !w.is_empty())
        .map(str::to_string)
        .collect();
    assert!(top.len() > 10, "the page's table: {top:?}");
    let stale: Vec<&String> = top.iter().filter(|w| json.get(w.as_str()).is_none()).collect();
    assert!(stale.is_empty(), "docs/reference/summary.md names fields summary.json does not have: {stale:?}");
}
