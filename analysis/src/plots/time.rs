//! Plots against the run's time: tracking (a panel per axis, then the error), and runs overlaid.

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;

use super::data::{PlotData, Thinned};
use super::draw::{COLORS, Line, Panel, SINGLE_H, Stroke, WIDTH, event_marks, held, stacked, stacked_size};
use super::{Plot, RunSetup, render_sized};

/// A tracking plot (position, attitude): its file and title, the axes the plant has, their
/// measured and reference series, its unit.
pub(super) struct TrackingPlot<'a> {
    pub(super) file: &'static str,
    pub(super) title: &'static str,
    /// Indices into `names`, `measured` and `reference`.
    pub(super) axes: &'a [usize],
    pub(super) names: [&'static str; 3],
    pub(super) measured: &'a [Thinned; 3],
    pub(super) reference: &'a [Thinned; 3],
    pub(super) unit: Unit,
    /// The values are angles: errors wrap to (-pi, pi].
    pub(super) angles: bool,
}

/// A panel per axis the plant has and the run logged, each in the axis's colour, then the error
/// panel; none when no such axis was logged.
pub(super) fn tracking_plot<'a>(
    d: &'a PlotData,
    setup: &'a RunSetup,
    events: &[String],
    k: TrackingPlot<'a>,
) -> Option<Plot<'a>> {
    let axes: Vec<usize> = k.axes.iter().copied().filter(|i| !k.measured[*i].is_empty()).collect();
    if axes.is_empty() {
        return None;
    }
    let size = stacked_size(axes.len() + 1, events);
    let events = events.to_vec();
    Some(Plot::new(k.file, size, move |root| {
        let tracked: Vec<Tracked> = axes
            .iter()
            .map(|i| Tracked {
                name: k.names[*i],
                color: COLORS[*i],
                measured: &k.measured[*i],
                reference: &k.reference[*i],
            })
            .collect();
        let panels = tracking(d, &tracked, &k.unit, k.angles);
        stacked(root, &setup.title(k.title), &events, &panels)
    }))
}

/// One axis of a tracking plot.
pub(super) struct Tracked<'a> {
    pub(super) name: &'static str,
    pub(super) color: RGBColor,
    pub(super) measured: &'a Thinned,
    pub(super) reference: &'a Thinned,
}

/// A tracking plot's unit, and the narrowest ranges its panels and its error panel draw.
pub(super) struct Unit {
    pub(super) name: &'static str,
    pub(super) span: f64,
    pub(super) error_span: f64,
}

/// A panel against the run's time, with its events marked and saturation shaded.
pub(super) fn time_panel(d: &PlotData, y_desc: &str, min_span: f64, lines: Vec<Line>) -> Panel {
    let mut p = Panel::new("t (s)", y_desc, min_span, lines);
    p.x_range = d.time_range();
    p.marks = event_marks(&d.marks);
    p.shade = d.shade.clone();
    p.shade_label = !d.shade.is_empty();
    p
}

/// A panel per axis, its measured line solid and its reference dashed (held between samples),
/// in the axis's colour; then one panel of every axis's reference minus measured.
pub(super) fn tracking(d: &PlotData, axes: &[Tracked], unit: &Unit, angles: bool) -> Vec<Panel> {
    let mut panels: Vec<Panel> = axes
        .iter()
        .map(|a| {
            let mut lines = vec![a.measured.line(format!("{} measured", a.name), a.color, Stroke::Solid)];
            if !a.reference.is_empty() {
                // Held between its samples (a series is at most 2 x MAX_BUCKETS points).
                let mut points = held(&a.reference.drawn());
                // A reference logged when it changes holds its last value to the end of the run.
                if let (Some(last), Some((_, end))) = (points.last().copied(), d.time_range())
                    && end > last.0
                {
                    points.push((end, last.1));
                }
                let label = format!("{} reference", a.name);
                lines.push(Line { label, points, color: a.color, stroke: Stroke::Dashed });
            }
            time_panel(d, &format!("{} ({})", a.name, unit.name), unit.span, lines)
        })
        .collect();
    let errors: Vec<Line> = axes
        .iter()
        .filter(|a| !a.reference.is_empty())
        .map(|a| Line {
            label: format!("{0} reference - {0}", a.name),
            points: error(&a.reference.drawn(), &a.measured.drawn(), angles),
            color: a.color,
            stroke: Stroke::Solid,
        })
        .collect();
    let mut p = time_panel(d, &format!("tracking error ({})", unit.name), unit.error_span, errors);
    p.hlines = vec![0.0];
    panels.push(p);
    panels
}

/// Reference minus measured at each measured sample, the reference held from its last sample
/// (none before the first); angles wrapped to (-pi, pi].
pub(super) fn error(reference: &[(f64, f64)], measured: &[(f64, f64)], angles: bool) -> Vec<(f64, f64)> {
    let mut k = 0;
    let mut out = Vec::with_capacity(measured.len());
    for (t, y) in measured {
        while k < reference.len() && reference[k].0 <= *t {
            k += 1;
        }
        if let Some((_, r)) = k.checked_sub(1).map(|i| reference[i]) {
            let e = r - y;
            out.push((*t, if angles { rig_contract::angle::wrap(e) } else { e }));
        }
    }
    out
}

/// Overlaid plots of several runs: x position and pitch error against time (`(name, x, pitch e)`).
pub(crate) fn compare(runs: &[(String, Thinned, Thinned)], dir: &Path) -> Result<()> {
    let color = |i: usize| COLORS[i % COLORS.len()];
    let x: Vec<Line> = runs.iter().enumerate().map(|(i, r)| r.1.line(&r.0, color(i), Stroke::Solid)).collect();
    let x = Panel::new("t (s)", "x (m)", 0.1, x);
    render_sized(&dir.join("compare_x.png"), (WIDTH, SINGLE_H), &|root| {
        stacked(root, "x position, runs overlaid", &[], std::slice::from_ref(&x))
    })?;
    let e: Vec<Line> = runs.iter().enumerate().map(|(i, r)| r.2.line(&r.0, color(i), Stroke::Solid)).collect();
    let e = Panel::new("t (s)", "pitch error e (rad)", 0.02, e);
    render_sized(&dir.join("compare_pitch_error.png"), (WIDTH, SINGLE_H), &|root| {
        stacked(root, "Pitch error e, runs overlaid", &[], std::slice::from_ref(&e))
    })
}
