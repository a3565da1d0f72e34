//! The stretches of a run between changes of what flies: a controller event's `set` (a new law or
//! new gains) or a rotor event (the plant itself changes). Figures of a run with several segments
//! mix the laws; the summary says which flew when.

use rig_contract::scenario::Scenario;
use rig_contract::time::ns_to_s;
use serde::{Deserialize, Serialize};

/// One stretch of a run flown by one set of laws on one plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    /// Sim time it starts, s (a controller event's switch time; its crossfade follows).
    pub from_s: f64,
    /// Sim time it ends: the next change or the end of the run, s.
    pub to_s: f64,
    pub attitude_law: String,
    pub position_law: Option<String>,
    pub altitude_law: Option<String>,
    /// What started it: `start`, `controller: attitude.law = pid`, `rotor 2 (index 1) at 50 % efficiency`.
    pub change: String,
}

impl Segment {
    /// `ch7 / csmc`, with what changed when the laws kept their names (new gains, a rotor).
    fn laws(&self) -> String {
        format!("{} / {}", self.attitude_law, self.position_law.as_deref().unwrap_or("-"))
    }
}

/// The laws of one line-up: attitude, position and altitude (the last two only when a position
/// loop flies).
pub(crate) fn laws_of(s: &Scenario) -> (String, Option<String>, Option<String>) {
    let position = s.position.as_ref().filter(|_| s.reference.is_position());
    (
        s.attitude.law.display_name(),
        position.map(|p| p.law.display_name()),
        position.and_then(|p| p.altitude.as_ref()).map(|a| a.name().to_string()),
    )
}

/// A segment's start before the run's end is known.
#[derive(Debug, Clone)]
pub(crate) struct Start {
    at_ns: u64,
    segment: Segment,
}

/// The segments `s` plans: one from the start, one more at each controller or rotor event.
pub(crate) fn plan(s: &Scenario) -> Vec<Start> {
    let (attitude_law, position_law, altitude_law) = laws_of(s);
    let first = Segment { from_s: 0.0, to_s: 0.0, attitude_law, position_law, altitude_law, change: "start".into() };
    // A validated scenario's stages build (a run refuses one whose do not): none otherwise.
    let stages = s.controller_stages().unwrap_or_default();
    let mut changes: Vec<Start> = stages
        .iter()
        .map(|st| {
            let (attitude_law, position_law, altitude_law) = laws_of(&st.scenario);
            let set = s.events[st.event].controller.as_ref().map(|c| &c.set);
            // `path = value`, short: a table that is a law by name shows the name
            // (`attitude.law = pid`), another table only its path.
            let what: Vec<String> = set
                .into_iter()
                .flatten()
                .map(|(path, value)| match value.as_table() {
                    Some(t) if t.len() == 1 => format!("{path} = {}", t.keys().next().expect("one key")),
                    Some(_) => format!("{path} replaced"),
                    None => format!("{path} = {value}"),
                })
                .collect();
            let change = format!("controller: {}", what.join(", "));
            Start {
                at_ns: st.at_ns,
                segment: Segment { from_s: 0.0, to_s: 0.0, attitude_law, position_law, altitude_law, change },
            }
        })
        .collect();
    for e in s.events.iter().filter(|e| e.rotor.is_some()) {
        let at_ns = (e.at_s.max(0.0) * 1e9).round() as u64;
        // The laws in effect then: the last controller stage at or before it.
        let laws = changes.iter().rfind(|c| c.at_ns <= at_ns).map_or(&first, |c| &c.segment);
        let segment = Segment { change: e.describe(), ..laws.clone() };
        changes.push(Start { at_ns, segment });
    }
    changes.sort_by_key(|c| c.at_ns);
    let mut all = vec![Start { at_ns: 0, segment: first }];
    all.extend(changes.into_iter().filter(|c| c.at_ns > 0));
    all
}

/// The segments of a run that ended at `end_ns`: the planned ones that began before it, each
/// closed by the next.
pub(crate) fn finish(plan: &[Start], end_ns: u64) -> Vec<Segment> {
    let begun: Vec<&Start> = plan.iter().filter(|s| s.at_ns == 0 || s.at_ns < end_ns).collect();
    begun
        .iter()
        .enumerate()
        .map(|(i, s)| Segment {
            from_s: ns_to_s(s.at_ns),
            to_s: ns_to_s(begun.get(i + 1).map_or(end_ns, |n| n.at_ns)),
            ..s.segment.clone()
        })
        .collect()
}

/// The laws that flew, for a table's column head: `ch7 / csmc` for a run of one segment, else each
/// segment with its times: `ch7 / csmc (0-7 s), pid / csmc (7-10 s)`; a segment whose laws kept
/// their names says what changed (`new gains`, a rotor event).
pub fn label(segments: &[Segment]) -> String {
    if segments.len() == 1 {
        return segments[0].laws();
    }
    let parts: Vec<String> = segments
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let same_laws = i > 0 && segments[i - 1].laws() == s.laws();
            let what = match () {
                _ if !same_laws => String::new(),
                _ if s.change.starts_with("controller") => ", new gains".into(),
                _ => format!(", {}", s.change),
            };
            format!("{}{what} ({}-{} s)", s.laws(), seconds(s.from_s), seconds(s.to_s))
        })
        .collect();
    parts.join(", ")
}

/// Seconds as short as they are exact to the millisecond: `7`, `7.5`, `7.125`.
pub fn seconds(s: f64) -> String {
    let text = format!("{s:.3}");
    text.trim_end_matches('0').trim_end_matches('.').to_string()
}

#[cfg(test)]
mod tests {
    use rig_contract::run_end::RunEnd;

    use super::*;
    use crate::SummaryBuilder;

    fn summary_of(src: &str, end_s: u64) -> crate::Summary {
        let s = Scenario::from_toml(src, "x").unwrap();
        let end_ns = end_s * 1_000_000_000;
        SummaryBuilder::new(&s).finish(&RunEnd { end_ns, ..Default::default() })
    }

    #[test]
    fn a_run_without_events_is_one_segment_named_by_its_laws() {
        let s = summary_of(include_str!("../../scenarios/default.toml"), 10);
        assert_eq!(s.segments.len(), 1);
        assert_eq!((s.segments[0].from_s, s.segments[0].to_s, s.segments[0].change.as_str()), (0.0, 10.0, "start"));
        assert_eq!(s.laws_label(), "ch7 / csmc");
    }

    #[test]
    fn a_law_switch_and_a_gain_change_make_segments_with_their_times() {
        // GIVEN new roll and pitch k1 at 4 s and Table 7.3's PID from 7 s.
        let s = summary_of(include_str!("../../scenarios/events-law-switch.toml"), 10);
        let spans: Vec<(f64, f64, &str)> =
            s.segments.iter().map(|g| (g.from_s, g.to_s, g.attitude_law.as_str())).collect();
        assert_eq!(spans, [(0.0, 4.0, "ch7"), (4.0, 7.0, "ch7"), (7.0, 10.0, "pid")]);
        assert_eq!(s.segments[2].change, "controller: attitude.law = pid");
        assert!(s.segments[1].change.contains("attitude.law.ch7.pitch.k1 = 14"), "{}", s.segments[1].change);
        assert_eq!(s.laws_label(), "ch7 / csmc (0-4 s), ch7 / csmc, new gains (4-7 s), pid / csmc (7-10 s)");
        let text = crate::render::render(&s);
        assert!(text.contains("3 segments") && text.contains("7.000-10.000 s  attitude pid"), "{text}");
        // WHEN the run ends (diverges) at 5 s THEN the switch it never reached is not a segment.
        let short = summary_of(include_str!("../../scenarios/events-law-switch.toml"), 5);
        assert_eq!(short.laws_label(), "ch7 / csmc (0-4 s), ch7 / csmc, new gains (4-5 s)");
    }

    #[test]
    fn a_rotor_event_is_a_segment_of_the_same_laws() {
        let src = format!(
            "{}\n[[events]]\nat_s = 2.5\nrotor = {{ index = 1, efficiency = 0.5 }}\n",
            include_str!("../../scenarios/default.toml")
        );
        let s = summary_of(&src, 10);
        assert_eq!(s.laws_label(), "ch7 / csmc (0-2.5 s), ch7 / csmc, rotor 2 (index 1) at 50 % efficiency (2.5-10 s)");
    }

    #[test]
    fn seconds_are_as_short_as_exact() {
        assert_eq!([seconds(7.0), seconds(7.5), seconds(7.125), seconds(0.0)], ["7", "7.5", "7.125", "0"]);
    }
}
