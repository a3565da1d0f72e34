//! The phase portrait of the pitch loop.

use anyhow::Result;
use plotters::prelude::*;

use super::data::PlotData;
use super::draw::{COLORS, Line, Panel, Stroke, extent, stacked};
use super::{Root, RunSetup};

/// The phase portrait of the pitch loop: its start and end marked, and broken where the error
/// jumps (a reference step moves `e` at once, which is no trajectory of the loop).
pub(super) fn draw_phase(d: &PlotData, setup: &RunSetup, notes: &[String], root: &Root) -> Result<()> {
    let points = broken_at_jumps(&d.phase.points);
    let mut lines = vec![Line { label: "pitch (e, e_dot)".into(), points, color: COLORS[0], stroke: Stroke::Solid }];
    if let (Some(first), Some(last)) = (d.phase.points.first(), d.phase.points.last()) {
        lines.push(Line { label: "start".into(), points: vec![*first], color: COLORS[2], stroke: Stroke::Circle });
        lines.push(Line { label: "end".into(), points: vec![*last], color: COLORS[1], stroke: Stroke::Square });
    }
    if let (Some(a), Some(((e0, e1), _))) = (setup.pitch_slope, extent(&lines)) {
        lines.push(Line {
            label: format!("sliding line e_dot = -{a} e"),
            points: vec![(e0, -a * e0), (e1, -a * e1)],
            color: COLORS[4],
            stroke: Stroke::Dashed,
        });
    }
    let p = Panel::new("e, pitch error (rad)", "e_dot, its rate (rad/s)", 0.01, lines);
    stacked(root, &setup.title("Phase portrait, pitch"), notes, &[p])
}

/// The phase portrait's key: what its gaps are, when it has any.
pub(super) fn phase_notes(d: &PlotData) -> Vec<String> {
    if broken_at_jumps(&d.phase.points).iter().any(|p| p.0.is_nan()) {
        vec!["Gaps: a reference step moved the error at once (not a trajectory of the loop, not drawn).".to_string()]
    } else {
        vec![]
    }
}

/// The points with a break (NaN) wherever one coordinate moves more than a fifth of its range
/// in one sample: a loop's state moves a little per sample, a reference step all at once.
pub(super) fn broken_at_jumps(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let Some(((x0, x1), (y0, y1))) =
        extent(&[Line { label: String::new(), points: points.to_vec(), color: BLACK, stroke: Stroke::Solid }])
    else {
        return vec![];
    };
    let (jx, jy) = (0.2 * (x1 - x0), 0.2 * (y1 - y0));
    let mut out = Vec::with_capacity(points.len() + 8);
    for (i, p) in points.iter().enumerate() {
        if let Some(prev) = i.checked_sub(1).map(|j| points[j])
            && ((p.0 - prev.0).abs() > jx && jx > 0.0 || (p.1 - prev.1).abs() > jy && jy > 0.0)
        {
            out.push((f64::NAN, f64::NAN));
        }
        out.push(*p);
    }
    out
}
