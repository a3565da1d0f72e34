//! `docs/reference/summary.md` against real summaries: the default scenario, one with
//! `[sensors]` and one with `[battery]` flown (2 s each, in process), their `summary.json` walked, every key looked for in
//! the page, and every name the page's first column starts with looked for in a file. Sections
//! only a real-time or remote run writes (`timing`, `remote`, `leftovers`) are checked as far as
//! a simulated run has them.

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
    let mut in_file = BTreeSet::new();
    let mut top = BTreeSet::new();
    for (file, text) in [
        ("scenarios/default.toml", include_str!("../../scenarios/default.toml")),
        ("scenarios/sensors-mocap.toml", include_str!("../../scenarios/sensors-mocap.toml")),
        ("scenarios/battery-hover.toml", include_str!("../../scenarios/battery-hover.toml")),
    ] {
        let mut s = Scenario::from_toml(text, file).unwrap();
        s.duration_s = 2.0;
        let mut builder = rig_metrics::SummaryBuilder::new(&s);
        let outcome = rig_sim::Simulation::new(&s).run(&mut builder);
        let mut summary = builder.finish(&outcome.into());
        summary.wall = Some(rig_metrics::Wall { elapsed_s: 1.0, real_time_factor: 2.0 });
        let json = serde_json::to_value(&summary).unwrap();
        keys(&json, &mut in_file);
        top.extend(json.as_object().unwrap().keys().cloned());
    }
    // Written only by real-time or remote runs: named on the page, not in a simulated summary.
    top.extend(["remote", "leftovers"].map(String::from));

    let page = std::fs::read_to_string(super::rust::root().join("docs/reference/summary.md")).unwrap();
    let named = quoted_words(&page);
    let missing: Vec<&String> = in_file.iter().filter(|k| !named.contains(*k)).collect();
    assert!(missing.is_empty(), "docs/reference/summary.md does not name these fields of summary.json: {missing:?}");

    // The first column's top-level names (`saturation.total_time_s` gives `saturation`) are keys
    // of the file.
    let named_top: Vec<String> = page
        .lines()
        .filter_map(|l| l.strip_prefix("| `"))
        .filter_map(|l| l.split(['`', '.', '[', ' ']).next())
        .filter(|w| !w.is_empty())
        .map(str::to_string)
        .collect();
    assert!(named_top.len() > 10, "the page's table: {named_top:?}");
    let stale: Vec<&String> = named_top.iter().filter(|w| !top.contains(*w)).collect();
    assert!(stale.is_empty(), "docs/reference/summary.md names fields summary.json does not have: {stale:?}");
}
