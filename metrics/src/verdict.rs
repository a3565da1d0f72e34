//! Verdicts: the scenario's `[[verdicts]]` evaluated on a run's summary, a comparison with a golden
//! summary within `[golden]` tolerances, their text report and JUnit XML for CI systems.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use rig_contract::scenario::verdict::{GoldenConfig, Verdict};
use serde::{Deserialize, Serialize};

use crate::{Summary, SummaryBuilder};
use rig_contract::run_end::RunEnd;
use rig_contract::scenario::Scenario;
use rig_contract::scenario::schema::did_you_mean;

/// What one check found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    pub name: String,
    pub metric: String,
    /// The measured value (`None`: the summary has no such figure).
    pub value: Option<f64>,
    /// What it had to be.
    pub bound: String,
    pub outcome: Outcome,
    /// Why, when it did not pass.
    pub detail: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Passed,
    Failed,
    /// Not applicable to this kind of run (a timing figure of `rig sim`).
    Skipped,
}

/// The summary as JSON with the derived figures added: `diverged` and each process's
/// `deadline_miss_share`.
pub fn figures(s: &Summary) -> serde_json::Value {
    let mut v = serde_json::to_value(s).unwrap_or(serde_json::Value::Null);
    if let Some(o) = v.as_object_mut() {
        o.insert("diverged".into(), serde_json::json!(if s.divergence.is_some() { 1 } else { 0 }));
    }
    if let (Some(t), Some(procs)) = (&s.timing, v.pointer_mut("/timing/processes").and_then(|p| p.as_object_mut())) {
        for (name, p) in &t.processes {
            if let Some(o) = procs.get_mut(name).and_then(|x| x.as_object_mut()) {
                let share = if p.cycles == 0 { 0.0 } else { p.deadline_misses as f64 / p.cycles as f64 };
                o.insert("deadline_miss_share".into(), serde_json::json!(share));
            }
        }
    }
    v
}

/// The number at a dotted path (`None` when absent or not a number; `null` counts as absent).
pub fn lookup(v: &serde_json::Value, path: &str) -> Option<f64> {
    let mut cur = v;
    for seg in path.split('.') {
        cur = match cur {
            serde_json::Value::Object(o) => o.get(seg)?,
            serde_json::Value::Array(a) => a.get(seg.parse::<usize>().ok()?)?,
            _ => return None,
        };
    }
    match cur {
        serde_json::Value::Number(n) => n.as_f64(),
        serde_json::Value::Bool(b) => Some(f64::from(u8::from(*b))),
        _ => None,
    }
}

/// Every verdict metric and golden tolerance of `s` that no run of it can have in its summary:
/// `(field path, message)`, the message naming the valid names there and the closest one
/// (decision 0027). Checked against the summary of an empty run of `s` (which has the run's axes,
/// its estimator when it has sensors); a part that only a run fills (`timing`, a per-rotor list,
/// `divergence`) accepts any path below it.
pub fn unknown_metrics(s: &Scenario) -> Vec<(String, String)> {
    if s.verdicts.is_empty() && s.golden.tolerance.is_empty() {
        return vec![];
    }
    let end = RunEnd { end_ns: 0, steps: 0, divergence: None, rejected_commands: 0 };
    let shape = figures(&SummaryBuilder::new(s).finish(&end));
    // Left out of the summary when absent, so not in the empty run's: `rig run --remote` fills it.
    let late: &[&str] = if s.remote.is_some() { &["remote"] } else { &[] };
    let listed = s.verdicts.iter().enumerate().map(|(i, v)| (format!("verdicts.{i}.metric"), &v.metric));
    let golden = s.golden.tolerance.keys().map(|k| (format!("golden.tolerance.{k}"), k));
    listed.chain(golden).filter_map(|(field, metric)| resolve(&shape, metric, late).err().map(|m| (field, m))).collect()
}

/// Whether `path` can name a number of a summary shaped like `shape`.
fn resolve(shape: &serde_json::Value, path: &str, late: &[&str]) -> Result<(), String> {
    use serde_json::Value;
    let segs: Vec<&str> = path.split('.').collect();
    let mut cur = shape;
    for (i, seg) in segs.iter().enumerate() {
        let here = if i == 0 { "the summary".to_string() } else { format!("`{}`", segs[..i].join(".")) };
        cur = match cur {
            Value::Object(o) => match o.get(*seg) {
                Some(x) => x,
                None if i == 0 && late.contains(seg) => return Ok(()),
                // A map the run fills (zero crossings per surface, say).
                None if o.is_empty() => return Ok(()),
                None => {
                    let names: Vec<&str> =
                        o.keys().map(String::as_str).chain(if i == 0 { late.to_vec() } else { vec![] }).collect();
                    return Err(format!(
                        "no figure `{path}`: {here} has no `{seg}`{}; the names there: {} (docs/reference/summary.md)",
                        did_you_mean(seg, names.iter().copied()),
                        names.join(", ")
                    ));
                }
            },
            Value::Array(a) => match seg.parse::<usize>() {
                Ok(_) if a.is_empty() => return Ok(()),
                Ok(k) if k < a.len() => &a[k],
                Ok(k) => {
                    return Err(format!(
                        "no figure `{path}`: {here} has {} entries, 0 to {} (got {k})",
                        a.len(),
                        a.len() - 1
                    ));
                }
                Err(_) => {
                    return Err(format!(
                        "no figure `{path}`: {here} is a list; name an entry by its index (`{}.0`)",
                        segs[..i].join(".")
                    ));
                }
            },
            Value::Null => return Ok(()),
            _ => return Err(format!("no figure `{path}`: {here} is a single value, with nothing below it")),
        };
    }
    match cur {
        Value::Number(_) | Value::Bool(_) | Value::Null => Ok(()),
        Value::String(_) => Err(format!("`{path}` is text, not a number a verdict can bound")),
        Value::Object(o) => {
            let names: Vec<&str> = o.keys().map(String::as_str).collect();
            Err(format!("`{path}` is a table, not a number; the figures in it: {}", names.join(", ")))
        }
        Value::Array(_) => Err(format!("`{path}` is a list, not a number; name an entry by its index (`{path}.0`)")),
    }
}

/// The metric of the implicit verdict on the failsafe.
pub const FAILSAFE_ENGAGEMENTS: &str = "failsafe.engagements";

/// Every verdict of the scenario on `summary`, and the implicit one: a run whose failsafe engaged
/// fails, unless `[rig] failsafe_fails_run = false` or a verdict of the scenario bounds a
/// `failsafe.*` figure itself. (Listed only when it fails, so other runs' output is unchanged.)
pub fn evaluate(summary: &Summary, verdicts: &[Verdict]) -> Vec<Check> {
    let mut checks = evaluate_listed(summary, verdicts);
    let user_judges_failsafe = verdicts.iter().any(|v| v.metric.starts_with("failsafe."));
    if let Some(f) = summary.failsafe.as_ref().filter(|f| f.engaged && f.fails_run && !user_judges_failsafe) {
        checks.push(Check {
            name: "the failsafe never engaged (implicit; `[rig] failsafe_fails_run = false` turns it off)".into(),
            metric: FAILSAFE_ENGAGEMENTS.into(),
            value: Some(f.engagements as f64),
            bound: "<= 0".into(),
            outcome: Outcome::Failed,
            detail: Some(format!(
                "the `{}` failsafe flew the vehicle {} time(s), {:.3} s in all (longest {:.3} s): the watchdog \
                 ({} ms) saw no rotor command for {:.3} s",
                f.mode, f.engagements, f.total_s, f.longest_s, f.watchdog_ms, f.longest_command_gap_s
            )),
        });
    }
    checks
}

fn evaluate_listed(summary: &Summary, verdicts: &[Verdict]) -> Vec<Check> {
    // The summary as JSON only when a verdict reads it (a sweep evaluates every run).
    if verdicts.is_empty() {
        return vec![];
    }
    let v = figures(summary);
    verdicts
        .iter()
        .map(|vd| {
            let value = lookup(&v, &vd.metric);
            let (outcome, detail) = match value {
                Some(x) if vd.holds(x) => (Outcome::Passed, None),
                Some(x) => (Outcome::Failed, Some(format!("measured {x}"))),
                None if vd.metric.starts_with("timing.") && summary.timing.is_none() => (
                    Outcome::Skipped,
                    Some(format!("a {} run has no timing figures (they come from rig run)", summary.mode)),
                ),
                None => (
                    Outcome::Failed,
                    Some(format!(
                        "the summary has no figure `{}` (see docs/reference/summary.md for the paths)",
                        vd.metric
                    )),
                ),
            };
            Check { name: vd.title(), metric: vd.metric.clone(), value, bound: vd.bounds(), outcome, detail }
        })
        .collect()
}

/// `run` against a golden summary: each `[golden]` tolerance path within `|run - golden| <= tol`.
pub fn compare_golden(run: &Summary, golden: &Summary, cfg: &GoldenConfig) -> Vec<Check> {
    let (a, b) = (figures(run), figures(golden));
    cfg.tolerance
        .iter()
        .map(|(path, tol)| {
            let (x, g) = (lookup(&a, path), lookup(&b, path));
            let bound = format!("within {tol} of the golden run");
            let (outcome, detail) = match (x, g) {
                (Some(x), Some(g)) if (x - g).abs() <= *tol => (Outcome::Passed, None),
                (Some(x), Some(g)) => {
                    (Outcome::Failed, Some(format!("{x} against golden {g} (off by {})", (x - g).abs())))
                }
                (None, _) => (Outcome::Failed, Some(format!("this run has no figure `{path}`"))),
                (_, None) => (Outcome::Failed, Some(format!("the golden summary has no figure `{path}`"))),
            };
            Check { name: format!("golden: {path}"), metric: path.clone(), value: x, bound, outcome, detail }
        })
        .collect()
}

/// Whether any check failed.
pub fn failed(checks: &[Check]) -> bool {
    checks.iter().any(|c| c.outcome == Outcome::Failed)
}

/// One line per check.
pub fn render(checks: &[Check]) -> String {
    let mut o = String::new();
    if checks.is_empty() {
        return o;
    }
    let passed = checks.iter().filter(|c| c.outcome == Outcome::Passed).count();
    let _ = writeln!(o, "verdicts: {passed} of {} passed", checks.len());
    for c in checks {
        let tag = match c.outcome {
            Outcome::Passed => "PASS",
            Outcome::Failed => "FAIL",
            Outcome::Skipped => "SKIP",
        };
        let value = c.value.map_or("-".into(), |x| format!("{x:.6}"));
        let _ = write!(o, "  {tag}  {}: {} = {value} (must be {})", c.name, c.metric, c.bound);
        if let Some(d) = &c.detail
            && c.outcome != Outcome::Passed
        {
            let _ = write!(o, ": {d}");
        }
        o.push('\n');
    }
    o
}

/// JUnit XML: a test suite per run (`(suite name, checks)`), a test case per check.
pub fn junit(report_name: &str, suites: &[(String, Vec<Check>)]) -> String {
    use quick_junit::{NonSuccessKind, Report, TestCase, TestCaseStatus, TestSuite};
    let mut report = Report::new(report_name);
    for (name, checks) in suites {
        let mut suite = TestSuite::new(name.as_str());
        for c in checks {
            let status = match c.outcome {
                Outcome::Passed => TestCaseStatus::success(),
                Outcome::Failed => {
                    let mut s = TestCaseStatus::non_success(NonSuccessKind::Failure);
                    s.set_message(format!(
                        "{} = {} (must be {}){}",
                        c.metric,
                        c.value.map_or("-".into(), |x| x.to_string()),
                        c.bound,
                        c.detail.as_ref().map_or(String::new(), |d| format!(": {d}"))
                    ));
                    s
                }
                Outcome::Skipped => {
                    let mut s = TestCaseStatus::skipped();
                    if let Some(d) = &c.detail {
                        s.set_message(d.as_str());
                    }
                    s
                }
            };
            let mut case = TestCase::new(c.name.as_str(), status);
            case.set_classname(name.as_str());
            suite.add_test_case(case);
        }
        report.add_test_suite(suite);
    }
    report.to_string().unwrap_or_default()
}

/// `(name, checks)` keyed for a sweep: one suite per run.
pub type Suites = BTreeMap<String, Vec<Check>>;

#[cfg(test)]
mod tests {
    use super::*;

    fn summary() -> Summary {
        Summary::from_json(
            r#"{"schema":"rig.summary.v1","scenario":"t","plant":"quadrotor","attitude_law":"ch7","position_law":null,
            "altitude_law":null,"duration_s":1.0,"plant_steps":10,"axes":{"x":{"rise_time_s":null,"settling_time_s":null,
            "overshoot_pct":null,"final_value":0.49,"final_reference":0.5,"steady_state_error":0.01,"rms_error":0.1}},
            "saturation":{"total_time_s":0.0,"share":0.03,"longest_episode_s":0.0,"per_rotor":[]},
            "chattering":{"rotor_cmd_diff_rms_rpm":[],"surface_zero_crossings_per_s":{}},"divergence":null,
            "rejected_commands":0,"mode":"sim","timing":null,"wall":null}"#,
        )
        .unwrap()
    }

    fn v(metric: &str, max: Option<f64>, abs_max: Option<f64>) -> Verdict {
        Verdict { name: None, metric: metric.into(), min: None, max, abs_max }
    }

    #[test]
    fn metrics_resolve_against_the_runs_summary() {
        let mut s = Scenario::from_toml(include_str!("../../scenarios/default.toml"), "default").unwrap();
        let metric = |m: &str| Verdict { name: None, metric: m.into(), min: None, max: Some(1.0), abs_max: None };
        let good = ["axes.x.rms_error", "diverged", "saturation.per_rotor.2.share", "failsafe.engagements"];
        let good = good.iter().chain(&["timing.processes.attitude-ctl.deadline_miss_share", "divergence.at_s"]);
        s.verdicts = good.map(|m| metric(m)).collect();
        assert_eq!(unknown_metrics(&s), vec![]);
        s.verdicts = vec![metric("axes.x.rms_eror"), metric("axes.roll"), metric("mode"), metric("axis.x.rms_error")];
        let found = unknown_metrics(&s);
        assert_eq!(found.len(), 4, "{found:?}");
        assert!(found[0].1.contains("`axes.x` has no `rms_eror` (did you mean `rms_error`?)"), "{}", found[0].1);
        assert!(found[1].1.contains("is a table, not a number"), "{}", found[1].1);
        assert!(found[2].1.contains("is text"), "{}", found[2].1);
        assert!(found[3].1.contains("(did you mean `axes`?)"), "{}", found[3].1);
        assert_eq!(found[3].0, "verdicts.3.metric");
    }

    #[test]
    fn verdicts_pass_fail_and_skip_as_they_should() {
        let s = summary();
        let c = evaluate(
            &s,
            &[
                v("axes.x.steady_state_error", None, Some(0.02)),
                v("axes.x.steady_state_error", None, Some(0.005)),
                v("saturation.share", Some(0.02), None),
                v("diverged", Some(0.0), None),
                v("timing.processes.attitude-ctl.deadline_miss_share", Some(0.001), None),
                v("axes.q.rms_error", Some(1.0), None),
            ],
        );
        let o: Vec<Outcome> = c.iter().map(|c| c.outcome).collect();
        use Outcome::*;
        assert_eq!(o, [Passed, Failed, Failed, Passed, Skipped, Failed]);
        assert!(failed(&c));
        assert!(c[5].detail.as_ref().unwrap().contains("no figure `axes.q.rms_error`"));
        let text = render(&c);
        assert!(text.contains("FAIL  saturation.share <= 0.02: saturation.share = 0.030000"), "{text}");
        let xml = junit("rig", &[("t".into(), c)]);
        assert!(xml.contains("<testsuite name=\"t\" tests=\"6\"") && xml.contains("failures=\"3\""), "{xml}");
        assert!(xml.contains("<skipped"), "{xml}");
    }

    #[test]
    fn golden_comparison_within_tolerance() {
        let golden = summary();
        let mut run = summary();
        run.axes.get_mut("x").unwrap().rms_error = 0.1015;
        let cfg = GoldenConfig { tolerance: [("axes.x.rms_error".to_string(), 0.001)].into() };
        assert_eq!(compare_golden(&run, &golden, &cfg)[0].outcome, Outcome::Failed);
        let cfg = GoldenConfig { tolerance: [("axes.x.rms_error".to_string(), 0.002)].into() };
        assert_eq!(compare_golden(&run, &golden, &cfg)[0].outcome, Outcome::Passed);
    }
}
