//! What every plot is drawn with: the bundled font, colours, lines, panels, the title and key.

use std::sync::Once;

use anyhow::{Result, anyhow};
use plotters::prelude::*;

use super::Root;

static FONT: &[u8] = include_bytes!("../../fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Registers the bundled font as `sans-serif` (once); call before drawing text.
pub fn fonts() {
    REGISTER.call_once(|| {
        // Registration only fails for a broken font file, which this is not.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

pub(super) const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
/// Scenario events and loop marks: drawn under the data, never in a series' colour.
pub(super) const MARK_COLOR: RGBColor = RGBColor(90, 90, 90);
/// Rotor saturation, shaded under the data.
pub(super) const SHADE_COLOR: RGBColor = RGBColor(255, 205, 205);

/// How a line is drawn: measured solid, references dashed, single points as markers.
#[derive(Clone, Copy, PartialEq, Debug)]
pub(super) enum Stroke {
    Solid,
    Dashed,
    /// A filled circle at each point (a phase portrait's start).
    Circle,
    /// A filled square at each point (its end).
    Square,
}

/// A line to draw: label, points (a non-finite point breaks the line), colour, stroke.
pub(super) struct Line {
    pub(super) label: String,
    pub(super) points: Vec<(f64, f64)>,
    pub(super) color: RGBColor,
    pub(super) stroke: Stroke,
}

/// The smallest and largest finite x and y of `lines`, if any.
pub(super) fn extent(lines: &[Line]) -> Option<((f64, f64), (f64, f64))> {
    let pts = lines.iter().flat_map(|l| l.points.iter()).filter(|(x, y)| x.is_finite() && y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in pts {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    (x0 <= x1).then_some(((x0, x1), (y0, y1)))
}

/// A y range around `(lo, hi)` at least `min_span` wide: a flat or nearly flat signal is drawn
/// inside a range of its unit's scale (ticks that differ), not blown up to fill the panel.
pub(super) fn y_range(lo: f64, hi: f64, min_span: f64) -> (f64, f64) {
    let span = hi - lo;
    if span < min_span {
        let mid = 0.5 * (lo + hi);
        (mid - 0.5 * min_span, mid + 0.5 * min_span)
    } else {
        (lo - 0.06 * span, hi + 0.06 * span)
    }
}

/// Decimals that tell ticks over `span` apart (ticks are about a tenth of it).
pub(super) fn decimals(span: f64) -> usize {
    if !(span.is_finite() && span > 0.0) {
        return 1;
    }
    (1.0 - span.log10().floor()).clamp(0.0, 6.0) as usize
}

/// A tick label with `decimals`; a value that rounds to zero reads 0, never -0.0.
pub(super) fn tick(v: f64, decimals: usize) -> String {
    let text = format!("{v:.decimals$}");
    match text.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => text,
    }
}

/// The line's points split where they are not finite.
pub(super) fn pieces(points: &[(f64, f64)]) -> impl Iterator<Item = &[(f64, f64)]> {
    points.split(|(x, y)| !(x.is_finite() && y.is_finite())).filter(|p| !p.is_empty())
}

/// A reference as the loops see it: each sample held until the next (a step stays a step).
pub(super) fn held(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    // Sized exactly (a point per change, one for the end of the run): not twice the series.
    let changes = points.windows(2).filter(|w| w[0].1 != w[1].1).count();
    let mut out = Vec::with_capacity(points.len() + changes + 1);
    for (i, p) in points.iter().enumerate() {
        if let Some(prev) = i.checked_sub(1).map(|j| points[j])
            && prev.1 != p.1
        {
            out.push((p.0, prev.1));
        }
        out.push(*p);
    }
    out
}

/// A scenario event, a failsafe action or a divergence: a labelled vertical line on time plots.
#[derive(Clone, Debug)]
pub(super) struct Mark {
    pub(super) at_s: f64,
    pub(super) text: String,
}

/// Events named in a plot's key at most; the rest are counted.
pub(super) const MAX_KEY_EVENTS: usize = 8;
/// Heights, pixels: the title, one panel of a stacked plot, one line of a plot's key.
pub(super) const TITLE_H: u32 = 44;
pub(super) const PANEL_H: u32 = 230;
pub(super) const KEY_LINE_H: u32 = 20;
pub(super) const WIDTH: u32 = 1200;
/// A plot of one chart (histograms, rotors, spectrum, phase portrait) before its key.
pub(super) const SINGLE_H: u32 = 600;

/// The key under a plot: each event's number, time and text, then `notes`.
pub(super) fn key_lines(marks: &[Mark], notes: &[String]) -> Vec<String> {
    let mut lines: Vec<String> = marks
        .iter()
        .take(MAX_KEY_EVENTS)
        .enumerate()
        .map(|(i, m)| {
            // Scenario events' texts start with their time; it is in the key once.
            let text = m.text.split_once(" s: ").filter(|(t, _)| t.parse::<f64>().is_ok()).map_or(&m.text[..], |p| p.1);
            format!("E{}  at {:.3} s: {text}", i + 1, m.at_s)
        })
        .collect();
    if marks.len() > MAX_KEY_EVENTS {
        lines.push(format!(
            "and {} more events (numbered on the plot; all in the run's log)",
            marks.len() - MAX_KEY_EVENTS
        ));
    }
    lines.extend(notes.iter().cloned());
    lines.iter().flat_map(|l| wrapped(l, KEY_LINE_CHARS)).collect()
}

/// Characters of a key line at most: the key's font fits about this many across the plot.
pub(super) const KEY_LINE_CHARS: usize = 130;

/// `text` broken at spaces into lines of at most `width` characters (a longer word stands
/// alone), the lines after the first indented: a key line is never cut off at the plot's edge.
pub(super) fn wrapped(text: &str, width: usize) -> Vec<String> {
    let mut lines: Vec<String> = vec![];
    let mut line = String::new();
    for word in text.split(' ') {
        if !line.trim().is_empty() && line.chars().count() + 1 + word.chars().count() > width {
            lines.push(std::mem::take(&mut line));
            line.push_str("      ");
        } else if !line.is_empty() && !line.ends_with("      ") {
            line.push(' ');
        }
        line.push_str(word);
    }
    lines.push(line);
    lines
}

pub(super) fn key_height(lines: &[String]) -> u32 {
    if lines.is_empty() { 0 } else { 10 + KEY_LINE_H * lines.len() as u32 }
}

/// Titles `root` and draws the key at its foot; returns the area left for the charts.
pub(super) fn frame<'b>(root: &Root<'b>, title: &str, key: &[String]) -> Result<Root<'b>> {
    let body = root.titled(title, ("sans-serif", 22)).map_err(|e| anyhow!("{e}"))?;
    let (_, h) = body.dim_in_pixel();
    let (charts, foot) = body.split_vertically(h.saturating_sub(key_height(key)));
    for (i, line) in key.iter().enumerate() {
        foot.draw(&Text::new(line.clone(), (70, 4 + KEY_LINE_H as i32 * i as i32), ("sans-serif", 15)))
            .map_err(|e| anyhow!("{e}"))?;
    }
    Ok(charts)
}

/// One chart of a plot.
pub(super) struct Panel {
    pub(super) lines: Vec<Line>,
    pub(super) x_desc: String,
    pub(super) y_desc: String,
    /// The y range is at least this wide, in the y unit (see [`y_range`]).
    pub(super) min_span: f64,
    /// Horizontal lines (bounds, zero), black, not in the legend.
    pub(super) hlines: Vec<f64>,
    /// The x range, when panels share one; else the lines'.
    pub(super) x_range: Option<(f64, f64)>,
    /// Vertical marks with their labels (events `E1`...; loop harmonics).
    pub(super) marks: Vec<(f64, String)>,
    /// Saturation stretches (x from, x to), shaded; labelled once in the legend when `shade_label`.
    pub(super) shade: Vec<(f64, f64)>,
    pub(super) shade_label: bool,
}

impl Panel {
    pub(super) fn new(x_desc: &str, y_desc: &str, min_span: f64, lines: Vec<Line>) -> Self {
        Self {
            lines,
            x_desc: x_desc.into(),
            y_desc: y_desc.into(),
            min_span,
            hlines: vec![],
            x_range: None,
            marks: vec![],
            shade: vec![],
            shade_label: false,
        }
    }
}

/// The numbered event marks of a time plot.
pub(super) fn event_marks(marks: &[Mark]) -> Vec<(f64, String)> {
    marks.iter().enumerate().map(|(i, m)| (m.at_s, format!("E{}", i + 1))).collect()
}

/// Width of the legend beside each chart, pixels: the legend never covers the data.
pub(super) const LEGEND_W: u32 = 280;

/// One legend entry's swatch: how its line is drawn, or a shaded stretch.
#[derive(Clone, Copy)]
pub(super) enum Swatch {
    Line(Stroke),
    Shade,
}

/// The legend beside a chart: a swatch drawn as the data is (solid, dashed, marker, shade) and its
/// label, one entry a line.
pub(super) fn draw_legend(area: &Root, entries: &[(String, RGBColor, Swatch)]) -> Result<()> {
    let e = |e: &dyn std::fmt::Display| anyhow!("{e}");
    for (i, (label, c, swatch)) in entries.iter().enumerate() {
        let (x, y) = (6, 24 + 22 * i as i32);
        let style = c.stroke_width(2);
        match swatch {
            Swatch::Line(Stroke::Solid) => area.draw(&PathElement::new(vec![(x, y), (x + 26, y)], style)),
            Swatch::Line(Stroke::Dashed) => area
                .draw(&PathElement::new(vec![(x, y), (x + 8, y)], style))
                .and_then(|_| area.draw(&PathElement::new(vec![(x + 13, y), (x + 21, y)], style))),
            Swatch::Line(Stroke::Circle) => area.draw(&Circle::new((x + 13, y), 6, c.filled())),
            Swatch::Line(Stroke::Square) => area.draw(&Rectangle::new([(x + 7, y - 6), (x + 19, y + 6)], c.filled())),
            Swatch::Shade => area.draw(&Rectangle::new([(x, y - 7), (x + 26, y + 7)], c.filled())),
        }
        .map_err(|x| e(&x))?;
        area.draw(&Text::new(label.clone(), (x + 34, y - 8), ("sans-serif", 14))).map_err(|x| e(&x))?;
    }
    Ok(())
}

pub(super) fn draw_panel(area: &Root, p: &Panel) -> Result<()> {
    let e = |e: &dyn std::fmt::Display| anyhow!("{e}");
    let (w, _) = area.dim_in_pixel();
    let (area, legend) = area.split_horizontally(w.saturating_sub(LEGEND_W));
    let ((lx0, lx1), (ly0, ly1)) = extent(&p.lines).unwrap_or(((0.0, 1.0), (0.0, 0.0)));
    let (x0, x1) = p.x_range.unwrap_or((lx0, lx1));
    let x1 = x1.max(x0 + 1e-9);
    let (y0, y1) = p.hlines.iter().fold((ly0, ly1), |(a, b), h| (a.min(*h), b.max(*h)));
    let (y0, y1) = y_range(y0, y1, p.min_span);
    let (xd, yd) = (decimals(x1 - x0), decimals(y1 - y0));
    let mut chart = ChartBuilder::on(&area)
        .margin(10)
        .x_label_area_size(42)
        .y_label_area_size(84)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc(p.x_desc.as_str())
        .y_desc(p.y_desc.as_str())
        .x_label_formatter(&|v| tick(*v, xd))
        .y_label_formatter(&|v| tick(*v, yd))
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(|x| e(&x))?;
    let mut entries = vec![];
    if p.shade_label && !p.shade.is_empty() {
        entries.push(("rotor at a bound (shaded)".to_string(), SHADE_COLOR, Swatch::Shade));
    }
    for (a, b) in &p.shade {
        chart
            .draw_series(std::iter::once(Rectangle::new([(*a, y0), (*b, y1)], SHADE_COLOR.filled())))
            .map_err(|x| e(&x))?;
    }
    for h in &p.hlines {
        chart.draw_series(LineSeries::new([(x0, *h), (x1, *h)], BLACK.stroke_width(1))).map_err(|x| e(&x))?;
    }
    for (at, label) in p.marks.iter().filter(|(m, _)| (x0..=x1).contains(m)) {
        let style = MARK_COLOR.stroke_width(1);
        chart.draw_series(DashedLineSeries::new([(*at, y0), (*at, y1)], 6, 4, style)).map_err(|x| e(&x))?;
        let font = ("sans-serif", 14).into_font().color(&MARK_COLOR);
        chart
            .draw_series(std::iter::once(EmptyElement::at((*at, y1)) + Text::new(label.clone(), (3, 2), font)))
            .map_err(|x| e(&x))?;
    }
    for l in &p.lines {
        let c = l.color;
        let finite = || l.points.iter().filter(|(x, y)| x.is_finite() && y.is_finite());
        match l.stroke {
            Stroke::Solid => {
                for piece in pieces(&l.points) {
                    chart.draw_series(LineSeries::new(piece.iter().copied(), c.stroke_width(2))).map_err(|x| e(&x))?;
                }
            }
            Stroke::Dashed => {
                for piece in pieces(&l.points) {
                    let dashes = DashedLineSeries::new(piece.iter().copied(), 7, 5, c.stroke_width(2));
                    chart.draw_series(dashes).map_err(|x| e(&x))?;
                }
            }
            Stroke::Circle => {
                chart.draw_series(finite().map(|p| Circle::new(*p, 6, c.filled()))).map_err(|x| e(&x))?;
            }
            Stroke::Square => {
                let square = |p: &(f64, f64)| EmptyElement::at(*p) + Rectangle::new([(-6, -6), (6, 6)], c.filled());
                chart.draw_series(finite().map(square)).map_err(|x| e(&x))?;
            }
        }
        entries.push((l.label.clone(), c, Swatch::Line(l.stroke)));
    }
    draw_legend(&legend, &entries)
}

/// Draws `panels` stacked, one above the next, under `title` with `key` at the foot.
pub(super) fn stacked(root: &Root, title: &str, key: &[String], panels: &[Panel]) -> Result<()> {
    let charts = frame(root, title, key)?;
    for (area, p) in charts.split_evenly((panels.len().max(1), 1)).iter().zip(panels) {
        draw_panel(area, p)?;
    }
    Ok(())
}

/// The size of a plot of `panels` stacked charts with a key of `key` lines.
pub(super) fn stacked_size(panels: usize, key: &[String]) -> (u32, u32) {
    let charts = if panels == 1 { SINGLE_H - TITLE_H } else { PANEL_H * panels as u32 };
    (WIDTH, TITLE_H + charts + key_height(key))
}
