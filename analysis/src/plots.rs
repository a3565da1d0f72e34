//! The report's PNG plots, drawn from a run's messages: read back from its log (`rig report`), or
//! taken while the run flies (`rig sim`, the recorder), so a run's plots need no second pass over
//! its log. Each plot is drawn into memory and written as a PNG on a thread of its own, as many at
//! once as there are cores. Fonts: DejaVu Sans is bundled (`fonts/`), so the plots render on a
//! machine without font packages.

use std::path::{Path, PathBuf};
use std::sync::Once;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use rig_contract::msg::*;
use rig_contract::sink::MessageSink;
use rig_contract::topic;
use rig_recorder::read::Logged;

static FONT: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Registers the bundled font as `sans-serif` (once); call before drawing text.
pub fn fonts() {
    REGISTER.call_once(|| {
        // Registration only fails for a broken font file, which this is not.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
/// Scenario events and loop marks: drawn under the data, never in a series' colour.
const MARK_COLOR: RGBColor = RGBColor(90, 90, 90);
/// Rotor saturation, shaded under the data.
const SHADE_COLOR: RGBColor = RGBColor(255, 205, 205);

/// How a line is drawn: measured solid, references dashed, single points as markers.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Stroke {
    Solid,
    Dashed,
    /// A filled circle at each point (a phase portrait's start).
    Circle,
    /// A filled square at each point (its end).
    Square,
}

/// A line to draw: label, points (a non-finite point breaks the line), colour, stroke.
struct Line {
    label: String,
    points: Vec<(f64, f64)>,
    color: RGBColor,
    stroke: Stroke,
}

/// The smallest and largest finite x and y of `lines`, if any.
fn extent(lines: &[Line]) -> Option<((f64, f64), (f64, f64))> {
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
fn y_range(lo: f64, hi: f64, min_span: f64) -> (f64, f64) {
    let span = hi - lo;
    if span < min_span {
        let mid = 0.5 * (lo + hi);
        (mid - 0.5 * min_span, mid + 0.5 * min_span)
    } else {
        (lo - 0.06 * span, hi + 0.06 * span)
    }
}

/// Decimals that tell ticks over `span` apart (ticks are about a tenth of it).
fn decimals(span: f64) -> usize {
    if !(span.is_finite() && span > 0.0) {
        return 1;
    }
    (1.0 - span.log10().floor()).clamp(0.0, 6.0) as usize
}

/// A tick label with `decimals`; a value that rounds to zero reads 0, never -0.0.
fn tick(v: f64, decimals: usize) -> String {
    let text = format!("{v:.decimals$}");
    match text.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => text,
    }
}

/// The line's points split where they are not finite.
fn pieces(points: &[(f64, f64)]) -> impl Iterator<Item = &[(f64, f64)]> {
    points.split(|(x, y)| !(x.is_finite() && y.is_finite())).filter(|p| !p.is_empty())
}

/// A reference as the loops see it: each sample held until the next (a step stays a step).
fn held(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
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
struct Mark {
    at_s: f64,
    text: String,
}

/// Events named in a plot's key at most; the rest are counted.
const MAX_KEY_EVENTS: usize = 8;
/// Heights, pixels: the title, one panel of a stacked plot, one line of a plot's key.
const TITLE_H: u32 = 44;
const PANEL_H: u32 = 230;
const KEY_LINE_H: u32 = 20;
const WIDTH: u32 = 1200;
/// A plot of one chart (histograms, rotors, spectrum, phase portrait) before its key.
const SINGLE_H: u32 = 600;

/// The key under a plot: each event's number, time and text, then `notes`.
fn key_lines(marks: &[Mark], notes: &[String]) -> Vec<String> {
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
const KEY_LINE_CHARS: usize = 130;

/// `text` broken at spaces into lines of at most `width` characters (a longer word stands
/// alone), the lines after the first indented: a key line is never cut off at the plot's edge.
fn wrapped(text: &str, width: usize) -> Vec<String> {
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

fn key_height(lines: &[String]) -> u32 {
    if lines.is_empty() { 0 } else { 10 + KEY_LINE_H * lines.len() as u32 }
}

/// Titles `root` and draws the key at its foot; returns the area left for the charts.
fn frame<'b>(root: &Root<'b>, title: &str, key: &[String]) -> Result<Root<'b>> {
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
struct Panel {
    lines: Vec<Line>,
    x_desc: String,
    y_desc: String,
    /// The y range is at least this wide, in the y unit (see [`y_range`]).
    min_span: f64,
    /// Horizontal lines (bounds, zero), black, not in the legend.
    hlines: Vec<f64>,
    /// The x range, when panels share one; else the lines'.
    x_range: Option<(f64, f64)>,
    /// Vertical marks with their labels (events `E1`...; loop harmonics).
    marks: Vec<(f64, String)>,
    /// Saturation stretches (x from, x to), shaded; labelled once in the legend when `shade_label`.
    shade: Vec<(f64, f64)>,
    shade_label: bool,
}

impl Panel {
    fn new(x_desc: &str, y_desc: &str, min_span: f64, lines: Vec<Line>) -> Self {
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
fn event_marks(marks: &[Mark]) -> Vec<(f64, String)> {
    marks.iter().enumerate().map(|(i, m)| (m.at_s, format!("E{}", i + 1))).collect()
}

/// Width of the legend beside each chart, pixels: the legend never covers the data.
const LEGEND_W: u32 = 280;

/// One legend entry's swatch: how its line is drawn, or a shaded stretch.
#[derive(Clone, Copy)]
enum Swatch {
    Line(Stroke),
    Shade,
}

/// The legend beside a chart: a swatch drawn as the data is (solid, dashed, marker, shade) and its
/// label, one entry a line.
fn draw_legend(area: &Root, entries: &[(String, RGBColor, Swatch)]) -> Result<()> {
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

fn draw_panel(area: &Root, p: &Panel) -> Result<()> {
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
fn stacked(root: &Root, title: &str, key: &[String], panels: &[Panel]) -> Result<()> {
    let charts = frame(root, title, key)?;
    for (area, p) in charts.split_evenly((panels.len().max(1), 1)).iter().zip(panels) {
        draw_panel(area, p)?;
    }
    Ok(())
}

/// The size of a plot of `panels` stacked charts with a key of `key` lines.
fn stacked_size(panels: usize, key: &[String]) -> (u32, u32) {
    let charts = if panels == 1 { SINGLE_H - TITLE_H } else { PANEL_H * panels as u32 };
    (WIDTH, TITLE_H + charts + key_height(key))
}

fn t(h: &Header) -> f64 {
    h.sim_time_ns as f64 * 1e-9
}

/// Points a plotted series keeps at most: a plot is 1200 pixels wide, so a 10 s run at 1 kHz is
/// drawn whole and a long run is thinned instead of held whole in memory.
const MAX_POINTS: usize = 20_000;
/// Samples kept for a spectrum: the FFT takes at most the last 2^16 (see [`spectrum`]).
const SPECTRUM_SAMPLES: usize = 1 << 16;
/// Saturation stretches kept for shading; past this, neighbours merge (the gap between is shaded).
const MAX_SHADES: usize = 10_000;

/// A series in bounded memory: every sample until [`MAX_POINTS`], then every second point of
/// those and every 2^k-th sample from then on, so the points stay evenly spaced in samples.
#[derive(Clone, Debug, Default)]
pub(crate) struct Thinned {
    points: Vec<(f64, f64)>,
    stride: u64,
    seen: u64,
}

impl Thinned {
    pub(crate) fn push(&mut self, x: f64, y: f64) {
        let stride = self.stride.max(1);
        if self.seen.is_multiple_of(stride) {
            if self.points.len() >= MAX_POINTS {
                let mut i = 0usize;
                self.points.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
                self.stride = stride * 2;
                if self.seen.is_multiple_of(self.stride) {
                    self.keep((x, y));
                }
            } else {
                self.stride = stride;
                self.keep((x, y));
            }
        }
        self.seen += 1;
    }

    /// Appends a kept point, growing as a `Vec` does but never past [`MAX_POINTS`]: a doubling
    /// from 16,384 would hold 32,768 points' room, 200 kB a series, that is never used.
    fn keep(&mut self, p: (f64, f64)) {
        if self.points.len() == self.points.capacity() {
            let room = MAX_POINTS.saturating_sub(self.points.len()).max(1);
            let more = self.points.len().max(64).min(room);
            self.points.reserve_exact(more);
        }
        self.points.push(p);
    }

    fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    fn line(&self, label: impl Into<String>, color: RGBColor, stroke: Stroke) -> Line {
        Line { label: label.into(), points: self.points.clone(), color, stroke }
    }

    fn span(&self) -> Option<(f64, f64)> {
        Some((self.points.first()?.0, self.points.last()?.0))
    }
}

/// The last [`SPECTRUM_SAMPLES`] values of a series.
#[derive(Default)]
struct Tail(std::collections::VecDeque<f64>);

impl Tail {
    fn push(&mut self, v: f64) {
        if self.0.len() == SPECTRUM_SAMPLES {
            self.0.pop_front();
        }
        self.0.push_back(v);
    }
}

/// Counts on the log-spaced bins of [`log_histogram`] (1 us to 100 ms).
#[derive(Clone)]
struct LogBins([u64; 51]);

impl Default for LogBins {
    fn default() -> Self {
        Self([0; 51])
    }
}

impl LogBins {
    fn edge(i: usize) -> f64 {
        10f64.powf(i as f64 / 10.0)
    }
    fn add(&mut self, ns: u64) {
        let us = (ns as f64 / 1000.0).max(1.0);
        let i = (0..self.0.len()).find(|&i| Self::edge(i) >= us).unwrap_or(self.0.len() - 1);
        self.0[i] += 1;
    }
}

/// One loop's timing, binned.
#[derive(Default)]
struct TimingBins {
    wake: LogBins,
    compute: LogBins,
    cycles: u64,
}

/// The series the plots draw, taken from a log in one pass in bounded memory (neither the raw
/// messages nor the decoded ones are kept).
#[derive(Default)]
pub struct PlotData {
    position: [Thinned; 3],
    position_ref: [Thinned; 3],
    euler: [Thinned; 3],
    euler_ref: [Thinned; 3],
    rotors: [Thinned; 4],
    rotors_spin: bool,
    shade: Vec<(f64, f64)>,
    shade_from: Option<f64>,
    last_command_s: Option<f64>,
    phase: Thinned,
    attitude_samples: u64,
    attitude_times: Vec<u64>,
    spectra: [Tail; 3],
    /// Scenario events (faults, gusts, controller changes), failsafe actions and a divergence.
    marks: Vec<Mark>,
    /// Estimate minus truth (attitude in mrad, position in mm), paired by sequence number.
    estimation_attitude: [Thinned; 3],
    estimation_position: [Thinned; 3],
    /// Recent states and estimates not yet paired (the recorder may log either first).
    unpaired_truth: std::collections::VecDeque<(u64, [f64; 3], [f64; 3])>,
    unpaired_estimates: std::collections::VecDeque<(u64, f64, [f64; 3], [f64; 3])>,
    timings: [TimingBins; 3],
    sensor_to_actuator: Thinned,
}

/// Unpaired states or estimates kept at most (a pair is logged a few ms apart).
const PAIRING_WINDOW: usize = 4096;
const TIMED_ROLES: [Role; 3] = [Role::Attitude, Role::Plant, Role::Position];

impl PlotData {
    /// Takes what the plots need from `messages`. A logged message that does not decode is an
    /// error.
    pub fn from_messages(messages: impl Iterator<Item = Logged>) -> Result<Self> {
        let mut d = PlotData::default();
        let stats = format!("/{}/", topic::STATS.base());
        for m in messages {
            // Not drawn: not decoded.
            let unused = topic::POSITION_INTERNALS.matches(&m.topic)
                || topic::IMU.matches(&m.topic)
                || topic::POSITION_FIX.matches(&m.topic)
                || m.topic.starts_with(&stats);
            if !unused {
                rig_recorder::encode::deliver(&m, &mut d).map_err(|e| anyhow!(e))?;
            }
        }
        Ok(d)
    }

    /// Leaves the spectrum out: a log thinned below the loop's rate has none worth drawing.
    pub fn drop_spectrum(&mut self) {
        self.spectra = Default::default();
    }

    fn state(&mut self, s: &PlantState) {
        for i in 0..3 {
            self.position[i].push(t(&s.header), s.position_m[i]);
            self.euler[i].push(t(&s.header), s.euler_rad[i]);
        }
        let seq = s.header.seq;
        if let Some(k) = self.unpaired_estimates.iter().rposition(|e| e.0 == seq) {
            let (_, at, p, e) = self.unpaired_estimates.remove(k).unwrap_or_default();
            self.pair(at, (p, e), (s.position_m, s.euler_rad));
        } else {
            if self.unpaired_truth.len() == PAIRING_WINDOW {
                self.unpaired_truth.pop_front();
            }
            self.unpaired_truth.push_back((seq, s.position_m, s.euler_rad));
        }
    }

    /// The run's time span (s), which every time plot's panels share.
    fn time_range(&self) -> Option<(f64, f64)> {
        let spans = self.position.iter().chain(&self.euler).chain(&self.rotors).filter_map(Thinned::span);
        spans.reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))
    }

    fn has_estimates(&self) -> bool {
        !self.estimation_attitude[0].is_empty()
    }

    fn estimate(&mut self, e: &PlantState) {
        let seq = e.header.seq;
        if let Some(k) = self.unpaired_truth.iter().rposition(|s| s.0 == seq) {
            let (_, p, eu) = self.unpaired_truth.remove(k).unwrap_or_default();
            self.pair(t(&e.header), (e.position_m, e.euler_rad), (p, eu));
        } else {
            if self.unpaired_estimates.len() == PAIRING_WINDOW {
                self.unpaired_estimates.pop_front();
            }
            self.unpaired_estimates.push_back((seq, t(&e.header), e.position_m, e.euler_rad));
        }
    }

    fn pair(&mut self, at: f64, estimate: ([f64; 3], [f64; 3]), truth: ([f64; 3], [f64; 3])) {
        for i in 0..3 {
            self.estimation_attitude[i].push(at, 1e3 * rig_contract::angle::wrap(estimate.1[i] - truth.1[i]));
            self.estimation_position[i].push(at, 1e3 * (estimate.0[i] - truth.0[i]));
        }
    }

    fn command(&mut self, c: &RotorCommand) {
        let at = t(&c.header);
        for i in 0..4 {
            self.rotors[i].push(at, c.rotor_rpm[i]);
        }
        self.rotors_spin |= c.rotor_rpm.iter().any(|r| *r != 0.0);
        self.spectra[0].push(c.rotor_rpm[0]);
        // Shade the stretches where any rotor sat at a bound.
        match (c.saturated_mask != 0, self.shade_from) {
            (true, None) => self.shade_from = Some(at),
            (false, Some(s)) => {
                self.push_shade(s, at);
                self.shade_from = None;
            }
            _ => {}
        }
        self.last_command_s = Some(at);
    }

    fn push_shade(&mut self, from: f64, to: f64) {
        if self.shade.len() >= MAX_SHADES {
            let merged: Vec<(f64, f64)> = self.shade.chunks(2).map(|c| (c[0].0, c[c.len() - 1].1)).collect();
            self.shade = merged;
        }
        self.shade.push((from, to));
    }

    fn attitude(&mut self, a: &AttitudeInternals) {
        self.phase.push(a.pitch.e, a.pitch.e_dot);
        if self.attitude_times.len() < RATE_SAMPLES {
            self.attitude_times.push(a.header.sim_time_ns);
        }
        self.attitude_samples += 1;
        self.spectra[1].push(a.pitch.u);
        self.spectra[2].push(a.pitch.s);
    }
}

/// Every plot [`draw`] may write, in the order it lists them.
pub const FILE_NAMES: [&str; 10] = [
    "position.png",
    "attitude.png",
    "estimation_attitude.png",
    "estimation_position.png",
    "rotors.png",
    "phase_pitch.png",
    "wake_latency.png",
    "compute_time.png",
    "sensor_to_actuator.png",
    "spectrum.png",
];

/// The area a plot is drawn on: an RGB buffer of its size.
pub type Root<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// How one plot is drawn, on any thread.
type DrawFn<'a> = Box<dyn Fn(&Root) -> Result<()> + Send + Sync + 'a>;

/// One plot to draw: its file, its size in pixels and how to draw it.
struct Plot<'a> {
    name: &'static str,
    size: (u32, u32),
    draw: DrawFn<'a>,
}

impl<'a> Plot<'a> {
    fn new(name: &'static str, size: (u32, u32), draw: impl Fn(&Root) -> Result<()> + Send + Sync + 'a) -> Self {
        Self { name, size, draw: Box::new(draw) }
    }
}

/// What the plots say of a run that its messages do not carry, from its scenario: whose run it
/// is and which laws flew (in every title), the axes its plant has (one panel each), its loops'
/// rates (marked on the spectrum) and its rotors' bound.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSetup {
    /// The scenario's name.
    pub scenario: String,
    /// "attitude law / position law", then each mid-run switch: "ch7 / csmc, then pid / csmc from 7 s".
    pub laws: String,
    /// The slope `a` of the pitch sliding line (see [`crate::report::pitch_slope`]).
    pub pitch_slope: Option<f64>,
    pub attitude_hz: Option<f64>,
    pub position_hz: Option<f64>,
    pub rotor_max_rpm: Option<f64>,
    /// The position axes (0 x, 1 y, 2 z) and Euler axes (0 roll, 1 pitch, 2 yaw) the plant has.
    pub position_axes: Vec<usize>,
    pub euler_axes: Vec<usize>,
}

/// A log that does not carry its scenario: every axis, no rates, and titles that say so.
impl Default for RunSetup {
    fn default() -> Self {
        Self {
            scenario: "scenario not in the log".into(),
            laws: "laws unknown".into(),
            pitch_slope: None,
            attitude_hz: None,
            position_hz: None,
            rotor_max_rpm: None,
            position_axes: vec![0, 1, 2],
            euler_axes: vec![0, 1, 2],
        }
    }
}

impl RunSetup {
    pub fn of(s: &rig_contract::scenario::Scenario) -> Self {
        use rig_contract::scenario::PlantConfig;
        let laws =
            |s: &rig_contract::scenario::Scenario| match s.position.as_ref().filter(|_| s.reference.is_position()) {
                Some(p) => format!("{} / {}", s.attitude.law.display_name(), p.law.display_name()),
                None => s.attitude.law.display_name(),
            };
        let mut text = laws(s);
        let mut flying = text.clone();
        // A scenario whose controller events do not build is refused before it flies.
        for stage in s.controller_stages().unwrap_or_default() {
            let next = laws(&stage.scenario);
            if next != flying {
                text.push_str(&format!(", then {next} from {} s", stage.at_ns as f64 / 1e9));
                flying = next;
            }
        }
        let (position_axes, euler_axes, rotor_max_rpm) = match &s.plant {
            PlantConfig::Quadrotor(q) => (vec![0, 1, 2], vec![0, 1, 2], Some(q.rotor_max_rpm)),
            PlantConfig::SingleAxis(a) => (vec![], vec![a.axis.index()], None),
            PlantConfig::Example(_) => (vec![0], vec![], None),
        };
        Self {
            scenario: s.name.clone(),
            laws: text,
            pitch_slope: crate::report::pitch_slope(s),
            attitude_hz: Some(s.attitude.rate_hz as f64),
            position_hz: s.position.as_ref().map(|p| p.rate_hz as f64),
            rotor_max_rpm,
            position_axes,
            euler_axes,
        }
    }

    /// A plot's title: what it shows, whose run, which laws.
    fn title(&self, what: &str) -> String {
        format!("{what} | {}, {}", self.scenario, self.laws)
    }
}

/// Draws every plot the run's data allows into `dir`, on as many threads as there are cores (at
/// most one per plot); returns the files written, in a fixed order.
pub fn draw(mut data: PlotData, dir: &Path, setup: &RunSetup) -> Result<Vec<PathBuf>> {
    // A run that ended with a rotor at its bound: shade up to its last command.
    if let (Some(s), Some(last)) = (data.shade_from.take(), data.last_command_s) {
        data.push_shade(s, last);
    }
    let plots = plan(&data, setup);
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, plots.len().max(1));
    // Workers take the next plot until none is left: the slow plots do not wait on each other.
    let next = AtomicUsize::new(0);
    let mut done: Vec<(usize, Result<()>)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| {
                    let mut done = vec![];
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(plot) = plots.get(i) else { break done };
                        let path = dir.join(plot.name);
                        done.push((
                            i,
                            render_sized(&path, plot.size, &plot.draw)
                                .with_context(|| format!("cannot draw {}", path.display())),
                        ));
                    }
                })
            })
            .collect();
        workers.into_iter().flat_map(|w| w.join().unwrap_or_else(|p| std::panic::resume_unwind(p))).collect()
    });
    done.sort_by_key(|(i, _)| *i);
    for (_, r) in done {
        r?;
    }
    Ok(plots.iter().map(|p| dir.join(p.name)).collect())
}

/// Plots drawn on a thread started ahead of the run: it keeps the cores and the scheduling of the
/// thread that started it, so a process that then places itself on one core at a realtime priority
/// (the recorder) still draws on every core at normal priority; it draws once given the run's data,
/// while the caller finishes the run's log.
pub struct Drawer {
    data: std::sync::mpsc::SyncSender<PlotData>,
    thread: std::thread::JoinHandle<Result<Vec<PathBuf>>>,
}

impl Drawer {
    /// Starts the thread that will draw into `dir` the plots of a run of `setup`.
    pub fn start(dir: PathBuf, setup: RunSetup) -> Result<Self> {
        let (data, taken) = std::sync::mpsc::sync_channel(1);
        let thread = std::thread::Builder::new()
            .name("plots".into())
            .spawn(move || match taken.recv() {
                Ok(d) => draw(d, &dir, &setup),
                // The run ended without handing its data over (it failed): nothing to draw.
                Err(_) => Ok(vec![]),
            })
            .context("cannot start the thread that draws the plots")?;
        Ok(Self { data, thread })
    }

    /// Hands the run's data over: drawing starts now.
    pub fn begin(&self, data: PlotData) {
        // Only a drawing thread that already ended refuses it; `finish` says why.
        let _ = self.data.send(data);
    }

    /// Waits for the plots; the files drawn (none when no data was handed over).
    pub fn finish(self) -> Result<Vec<PathBuf>> {
        drop(self.data);
        self.thread.join().map_err(|_| anyhow!("the thread drawing the plots panicked"))?
    }
}

/// Draws a `size` (width, height) plot into memory and writes it as a PNG at `path`, as the
/// run's plots are written (what a sweep's plots use too).
pub fn render_sized(path: &Path, size: (u32, u32), draw: &dyn Fn(&Root) -> Result<()>) -> Result<()> {
    fonts();
    let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        draw(&root)?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    write_png(path, size, &rgb)
}

/// Writes an RGB buffer of `size` as a PNG: each row as its difference from the row above (PNG
/// filter "Up") and zlib at its fastest level. Most of a plot is flat colour, so this gives files
/// about 1.5x those of the adaptive filter at the default level, in a tenth of its time (lossless
/// either way: the pixels are the same).
fn write_png(path: &Path, size: (u32, u32), rgb: &[u8]) -> Result<()> {
    use std::io::Write;
    let (w, h) = (size.0 as usize, size.1 as usize);
    let row = 3 * w;
    let mut z = flate2::write::ZlibEncoder::new(Vec::with_capacity(rgb.len() / 8), flate2::Compression::fast());
    let mut filtered = vec![0u8; row + 1];
    filtered[0] = 2; // Up
    for y in 0..h {
        let (line, above) = (&rgb[y * row..][..row], y.checked_sub(1).map(|a| &rgb[a * row..][..row]));
        for x in 0..row {
            filtered[x + 1] = line[x].wrapping_sub(above.map_or(0, |a| a[x]));
        }
        z.write_all(&filtered)?;
    }
    let idat = z.finish()?;
    let mut ihdr = Vec::with_capacity(13);
    ihdr.extend_from_slice(&size.0.to_be_bytes());
    ihdr.extend_from_slice(&size.1.to_be_bytes());
    // 8 bits per channel, RGB, deflate, filtered per row, not interlaced.
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    let mut out = Vec::with_capacity(idat.len() + 64);
    out.write_all(b"\x89PNG\r\n\x1a\n")?;
    for (kind, data) in [(b"IHDR", &ihdr[..]), (b"IDAT", &idat[..]), (b"IEND", &[][..])] {
        out.write_all(&(data.len() as u32).to_be_bytes())?;
        out.write_all(kind)?;
        out.write_all(data)?;
        let mut crc = crc32fast::Hasher::new();
        crc.update(kind);
        crc.update(data);
        out.write_all(&crc.finalize().to_be_bytes())?;
    }
    // Whole or not at all, and never through a link in its place.
    Ok(rig_contract::files::replace_file(path, &out)?)
}

/// The plots the data allows, in the order [`draw`] lists their files.
fn plan<'a>(d: &'a PlotData, setup: &'a RunSetup) -> Vec<Plot<'a>> {
    let events = key_lines(&d.marks, &[]);
    let mut plots = vec![];
    let position: Vec<usize> = setup.position_axes.iter().copied().filter(|i| !d.position[*i].is_empty()).collect();
    if !position.is_empty() {
        let size = stacked_size(position.len() + 1, &events);
        let events = events.clone();
        plots.push(Plot::new("position.png", size, move |root| {
            let axes = position.iter().map(|i| Tracked {
                name: ["x", "y", "z"][*i],
                color: COLORS[*i],
                measured: &d.position[*i],
                reference: &d.position_ref[*i],
            });
            let panels =
                tracking(d, &axes.collect::<Vec<_>>(), &Unit { name: "m", span: 0.1, error_span: 0.01 }, false);
            stacked(root, &setup.title("Position against its reference"), &events, &panels)
        }));
    }
    let euler: Vec<usize> = setup.euler_axes.iter().copied().filter(|i| !d.euler[*i].is_empty()).collect();
    if !euler.is_empty() {
        let size = stacked_size(euler.len() + 1, &events);
        let events = events.clone();
        plots.push(Plot::new("attitude.png", size, move |root| {
            let axes = euler.iter().map(|i| Tracked {
                name: ["roll", "pitch", "yaw"][*i],
                color: COLORS[*i],
                measured: &d.euler[*i],
                reference: &d.euler_ref[*i],
            });
            let panels =
                tracking(d, &axes.collect::<Vec<_>>(), &Unit { name: "rad", span: 0.02, error_span: 0.002 }, true);
            stacked(root, &setup.title("Euler angles against their references"), &events, &panels)
        }));
    }
    let single = stacked_size(1, &events);
    // `[sensors]`: the estimator's error against the truth, paired by the state's sequence number.
    if d.has_estimates() {
        let estimate_error = move |names: [&str; 3], series: &'a [Thinned; 3], unit: &str| -> Panel {
            let lines = (0..3).map(|i| series[i].line(names[i], COLORS[i], Stroke::Solid)).collect();
            time_panel(d, &format!("estimate - truth ({unit})"), 1.0, lines)
        };
        let (e1, e2) = (events.clone(), events.clone());
        plots.push(Plot::new("estimation_attitude.png", single, move |root| {
            let p = estimate_error(["roll", "pitch", "yaw"], &d.estimation_attitude, "mrad");
            stacked(root, &setup.title("Attitude estimate minus truth"), &e1, &[p])
        }));
        plots.push(Plot::new("estimation_position.png", single, move |root| {
            let p = estimate_error(["x", "y", "z"], &d.estimation_position, "mm");
            stacked(root, &setup.title("Position estimate minus truth"), &e2, &[p])
        }));
    }
    if d.rotors_spin {
        let events = events.clone();
        plots.push(Plot::new("rotors.png", single, move |root| {
            let lines =
                (0..4).map(|i| d.rotors[i].line(format!("rotor {}", i + 1), COLORS[i], Stroke::Solid)).collect();
            let mut p = time_panel(d, "rotor speed (rpm)", 100.0, lines);
            p.hlines = std::iter::once(0.0).chain(setup.rotor_max_rpm).collect();
            let bounds = setup.rotor_max_rpm.map_or("bound 0 rpm".to_string(), |m| format!("bounds 0 and {m:.0} rpm"));
            stacked(root, &setup.title(&format!("Rotor speed commands ({bounds}, black)")), &events, &[p])
        }));
    }
    if d.attitude_samples > 0 {
        let notes = key_lines(&[], &phase_notes(d));
        plots.push(Plot::new("phase_pitch.png", stacked_size(1, &notes), move |root| {
            draw_phase(d, setup, &notes, root)
        }));
    }
    plan_timing(d, setup, &mut plots);
    // Spectra: rotor 1's command and the pitch sliding surface, at the attitude rate.
    if d.attitude_samples >= 256 && d.spectra.iter().any(has_spectrum) {
        let notes = key_lines(&[], &spectrum_notes(d, setup));
        plots
            .push(Plot::new("spectrum.png", stacked_size(1, &notes), move |root| draw_spectra(d, setup, &notes, root)));
    }
    plots
}

/// One axis of a tracking plot.
struct Tracked<'a> {
    name: &'static str,
    color: RGBColor,
    measured: &'a Thinned,
    reference: &'a Thinned,
}

/// A tracking plot's unit, and the narrowest ranges its panels and its error panel draw.
struct Unit {
    name: &'static str,
    span: f64,
    error_span: f64,
}

/// A panel against the run's time, with its events marked and saturation shaded.
fn time_panel(d: &PlotData, y_desc: &str, min_span: f64, lines: Vec<Line>) -> Panel {
    let mut p = Panel::new("t (s)", y_desc, min_span, lines);
    p.x_range = d.time_range();
    p.marks = event_marks(&d.marks);
    p.shade = d.shade.clone();
    p.shade_label = !d.shade.is_empty();
    p
}

/// A panel per axis, its measured line solid and its reference dashed (held between samples),
/// in the axis's colour; then one panel of every axis's reference minus measured.
fn tracking(d: &PlotData, axes: &[Tracked], unit: &Unit, angles: bool) -> Vec<Panel> {
    let mut panels: Vec<Panel> = axes
        .iter()
        .map(|a| {
            let mut lines = vec![a.measured.line(format!("{} measured", a.name), a.color, Stroke::Solid)];
            if !a.reference.is_empty() {
                // Held straight from the series (no copy of it first).
                let mut points = held(&a.reference.points);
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
            points: error(&a.reference.points, &a.measured.points, angles),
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
fn error(reference: &[(f64, f64)], measured: &[(f64, f64)], angles: bool) -> Vec<(f64, f64)> {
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

/// The phase portrait of the pitch loop: its start and end marked, and broken where the error
/// jumps (a reference step moves `e` at once, which is no trajectory of the loop).
fn draw_phase(d: &PlotData, setup: &RunSetup, notes: &[String], root: &Root) -> Result<()> {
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
fn phase_notes(d: &PlotData) -> Vec<String> {
    if broken_at_jumps(&d.phase.points).iter().any(|p| p.0.is_nan()) {
        vec!["Gaps: a reference step moved the error at once (not a trajectory of the loop, not drawn).".to_string()]
    } else {
        vec![]
    }
}

/// The points with a break (NaN) wherever one coordinate moves more than a fifth of its range
/// in one sample: a loop's state moves a little per sample, a reference step all at once.
fn broken_at_jumps(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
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

/// Rig runs: each process's wake latency and compute time, and the sensor-to-actuator latency.
fn plan_timing<'a>(d: &'a PlotData, setup: &'a RunSetup, plots: &mut Vec<Plot<'a>>) {
    if d.timings.iter().all(|b| b.cycles == 0) {
        return;
    }
    let timed = move || TIMED_ROLES.iter().zip(&d.timings).filter(|(_, b)| b.cycles > 0).map(|(r, b)| (r.name(), b));
    let single = (WIDTH, SINGLE_H);
    plots.push(Plot::new("wake_latency.png", single, move |root| {
        let wake: Vec<(&str, &LogBins)> = timed().map(|(n, b)| (n, &b.wake)).collect();
        log_histogram(root, &setup.title("Wake latency per process (log scales)"), "wake latency (us)", &wake)
    }));
    plots.push(Plot::new("compute_time.png", single, move |root| {
        let compute: Vec<(&str, &LogBins)> = timed().map(|(n, b)| (n, &b.compute)).collect();
        log_histogram(root, &setup.title("Compute time per process (log scales)"), "compute time (us)", &compute)
    }));
    let events = key_lines(&d.marks, &[]);
    plots.push(Plot::new("sensor_to_actuator.png", stacked_size(1, &events), move |root| {
        let lines = vec![d.sensor_to_actuator.line("sensor to actuator", COLORS[0], Stroke::Solid)];
        let p = time_panel(d, "latency (us)", 1.0, lines);
        stacked(root, &setup.title("Sensor-to-actuator latency"), &events, &[p])
    }));
}

/// A series a spectrum can be drawn of: enough samples, not constant (the reduced plants have no
/// rotors).
fn has_spectrum(tail: &Tail) -> bool {
    let v = &tail.0;
    v.len() >= 256 && v.iter().any(|x| *x != v[0])
}

/// Attitude-loop samples whose spacing gives the spectra's rate.
const RATE_SAMPLES: usize = 65;

/// The rate the spectra's samples came at: the attitude loop's, as measured (the median spacing
/// of its first samples), else as set. Two samples alone do not do: a realtime loop that catches
/// up runs twice on one state, 0 ns apart, which read as 1 GHz and drew five million harmonics.
fn spectrum_rate(d: &PlotData, setup: &RunSetup) -> f64 {
    let mut gaps: Vec<u64> =
        d.attitude_times.windows(2).map(|w| w[1].saturating_sub(w[0])).filter(|g| *g > 0).collect();
    gaps.sort_unstable();
    match gaps.get(gaps.len() / 2) {
        Some(g) if gaps.len() >= 8 || setup.attitude_hz.is_none() => 1e9 / *g as f64,
        _ => setup.attitude_hz.unwrap_or(1000.0),
    }
}

/// Frequencies (Hz) of the position loop's rate and its harmonics up to Nyquist.
fn loop_harmonics(setup: &RunSetup, rate: f64) -> Vec<f64> {
    match setup.position_hz {
        // At most 50 lines: more would be a wall, not marks (and a wrong rate must not cost millions).
        Some(p) if p > 0.0 && p < rate / 2.0 => {
            (1..=50).map(|k| k as f64 * p).take_while(|f| *f <= rate / 2.0).collect()
        }
        _ => vec![],
    }
}

/// Names of the spectra, in [`PlotData::spectra`]'s order.
const SPECTRUM_NAMES: [&str; 3] = ["rotor 1 command", "pitch command u", "pitch sliding surface s"];

/// The series drawn, each with its spectrum.
fn spectra(d: &PlotData, rate: f64) -> Vec<(&'static str, Vec<(f64, f64)>)> {
    SPECTRUM_NAMES
        .iter()
        .zip(&d.spectra)
        .filter(|(_, tail)| has_spectrum(tail))
        .map(|(name, tail)| (*name, spectrum(&tail.0.iter().copied().collect::<Vec<f64>>(), rate)))
        .collect()
}

/// The largest peak of `s` (Hz, log10 amplitude) in the upper half of the band and clear of the
/// loop harmonics `h` (a tenth of the harmonics' spacing either side, their skirts): where a law's
/// own chattering shows (it switches within a few samples), rather than the flight's dynamics
/// (low) or the outer loop's updates. A peak is the largest value within 2 Hz either side.
fn peak_off_harmonics(s: &[(f64, f64)], h: &[f64], rate: f64) -> Option<(f64, f64)> {
    // The bins' spacing, from two neighbours: the first bin alone is no spacing when the spectrum
    // starts at 0 Hz, and 2 Hz / 1e-9 Hz made every peak test scan the whole spectrum (a
    // realtime run's recorder stalled on it for minutes).
    let bin = match s {
        [a, b, ..] => (b.0 - a.0).abs(),
        _ => 1.0,
    }
    .max(1e-6);
    let clear = h.first().map_or(0.0, |f| 0.1 * f).max(3.0 * bin);
    let near = |f: f64| h.iter().any(|x| (f - x).abs() <= clear);
    let reach = ((2.0 / bin).ceil() as usize).clamp(1, s.len().max(1));
    let is_peak = |i: usize| {
        let (lo, hi) = (i.saturating_sub(reach), (i + reach).min(s.len() - 1));
        s[lo..=hi].iter().all(|q| q.1 <= s[i].1)
    };
    (0..s.len())
        .filter(|&i| s[i].0 >= rate / 4.0 && !near(s[i].0) && is_peak(i))
        .map(|i| s[i])
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

/// What the spectrum's key says: where the samples come from, what the dashed lines are, and
/// where each series' largest peak off them lies.
fn spectrum_notes(d: &PlotData, setup: &RunSetup) -> Vec<String> {
    let rate = spectrum_rate(d, setup);
    let harmonics = loop_harmonics(setup, rate);
    let mut notes = vec![format!(
        "Sampled once per attitude-loop cycle ({rate:.0} Hz; Nyquist {:.0} Hz): that loop's rate and harmonics fold onto 0 Hz.",
        rate / 2.0
    )];
    if let (Some(p), false) = (setup.position_hz, harmonics.is_empty()) {
        notes.push(format!(
            "Dashed: the {p:.0} Hz position loop and its harmonics (its new setpoint every {:.0} ms); they are not chattering.",
            1e3 / p
        ));
    }
    let peaks: Vec<String> = spectra(d, rate)
        .iter()
        .filter_map(|(name, s)| {
            peak_off_harmonics(s, &harmonics, rate)
                .map(|(f, a)| format!("{name} {f:.0} Hz ({:.1} decades below its top)", -a))
        })
        .collect();
    if !peaks.is_empty() {
        notes.push(format!(
            "Chattering shows off those lines in the upper half of the band; largest peak there (dots): {}.",
            peaks.join("; ")
        ));
    }
    notes
}

fn draw_spectra(d: &PlotData, setup: &RunSetup, notes: &[String], root: &Root) -> Result<()> {
    let rate = spectrum_rate(d, setup);
    let harmonics = loop_harmonics(setup, rate);
    let mut lines = vec![];
    for (i, (name, s)) in spectra(d, rate).into_iter().enumerate() {
        if let Some(peak) = peak_off_harmonics(&s, &harmonics, rate) {
            lines.push(Line {
                label: format!("peak of {name}"),
                points: vec![peak],
                color: COLORS[i],
                stroke: Stroke::Circle,
            });
        }
        lines.insert(i, Line { label: name.to_string(), points: s, color: COLORS[i], stroke: Stroke::Solid });
    }
    let mut p = Panel::new("frequency (Hz)", "log10 (amplitude / largest)", 1.0, lines);
    p.x_range = Some((0.0, rate / 2.0));
    p.marks = harmonics.iter().map(|f| (*f, format!("{f:.0} Hz"))).collect();
    stacked(root, &setup.title("Amplitude spectra at the attitude rate"), notes, &[p])
}

/// The amplitude spectrum of `x` sampled at `rate_hz` (mean removed, Hann window), as
/// `(Hz, log10(amplitude / peak))`.
fn spectrum(x: &[f64], rate_hz: f64) -> Vec<(f64, f64)> {
    use rustfft::{FftPlanner, num_complex::Complex};
    let n = x.len().min(1 << 16).next_power_of_two() / 2 * 2;
    let n = if n > x.len() { n / 2 } else { n };
    let tail = &x[x.len() - n..];
    let mean = tail.iter().sum::<f64>() / n as f64;
    let mut buf: Vec<Complex<f64>> = tail
        .iter()
        .enumerate()
        .map(|(i, v)| Complex::new((v - mean) * (0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / n as f64).cos()), 0.0))
        .collect();
    FftPlanner::new().plan_fft_forward(n).process(&mut buf);
    let amp: Vec<f64> = buf[1..n / 2].iter().map(|c| c.norm()).collect();
    let peak = amp.iter().cloned().fold(1e-300, f64::max);
    amp.iter().enumerate().map(|(k, a)| ((k + 1) as f64 * rate_hz / n as f64, (a / peak).max(1e-12).log10())).collect()
}

/// A histogram per series on log-spaced bins from 1 us to 100 ms, counts on a log axis.
fn log_histogram(root: &Root, title: &str, x_desc: &str, series: &[(&str, &LogBins)]) -> Result<()> {
    let bins: Vec<f64> = (0..=50).map(LogBins::edge).collect();
    let area = frame(root, title, &[])?;
    let mut chart = ChartBuilder::on(&area)
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d((1f64..100_000f64).log_scale(), (0.5f64..1e6f64).log_scale())
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc("cycles (count)")
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (k, (name, counts)) in series.iter().enumerate() {
        let counts = &counts.0;
        let c = COLORS[k % COLORS.len()];
        let pts: Vec<(f64, f64)> =
            bins.iter().zip(counts).filter(|(_, n)| **n > 0).map(|(b, n)| (*b, *n as f64)).collect();
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(2)))
            .map_err(|e| anyhow!("{e}"))?
            .label(name.to_string())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    Ok(())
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

/// The plots take what they draw of a run's messages.
impl MessageSink for PlotData {
    fn plant_state(&mut self, s: &PlantState) {
        self.state(s);
    }
    fn estimated_state(&mut self, e: &PlantState) {
        self.estimate(e);
    }
    fn reference(&mut self, r: &Reference) {
        for i in 0..3 {
            self.position_ref[i].push(t(&r.header), r.position_m[i]);
        }
    }
    fn rotor_command(&mut self, c: &RotorCommand) {
        self.command(c);
    }
    fn attitude_internals(&mut self, a: &AttitudeInternals) {
        self.attitude(a);
    }
    fn attitude_setpoint(&mut self, sp: &AttitudeSetpoint) {
        for i in 0..3 {
            self.euler_ref[i].push(t(&sp.header), sp.euler_ref_rad[i]);
        }
    }
    fn actuation(&mut self, a: &Actuation) {
        if a.effect_step != u64::MAX {
            self.sensor_to_actuator.push(t(&a.header), a.latency_ns as f64 / 1000.0);
        }
    }
    fn run_event(&mut self, e: &RunEvent) {
        use event_kind::*;
        if [SCENARIO_EVENT, FAILSAFE, WATCHDOG, DIVERGED].contains(&e.kind) {
            self.marks.push(Mark { at_s: t(&e.header), text: e.text().to_string() });
        }
    }
    fn loop_timing(&mut self, c: &LoopTiming) {
        let Some(i) = TIMED_ROLES.iter().position(|r| *r as u32 == c.role) else { return };
        let b = &mut self.timings[i];
        b.cycles += 1;
        if c.flags & timing_flags::CATCH_UP == 0 {
            b.wake.add(c.wake_latency_ns);
        }
        if c.flags & timing_flags::SKIPPED == 0 {
            b.compute.add(c.compute_ns);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_series_is_kept_whole() {
        let mut s = Thinned::default();
        for i in 0..MAX_POINTS {
            s.push(i as f64, 0.0);
        }
        assert_eq!(s.points.len(), MAX_POINTS);
        assert!(s.points.iter().enumerate().all(|(i, p)| p.0 == i as f64));
    }

    #[test]
    fn a_long_series_stays_bounded_and_evenly_spaced() {
        let mut s = Thinned::default();
        let n = 37 * MAX_POINTS as u64 + 11;
        for i in 0..n {
            s.push(i as f64, 0.0);
        }
        assert!(s.points.len() <= MAX_POINTS && s.points.len() > MAX_POINTS / 4, "{}", s.points.len());
        assert!(s.points.capacity() <= MAX_POINTS, "room for {} points, not flat in flight time", s.points.capacity());
        let gap = s.points[1].0 - s.points[0].0;
        assert_eq!(gap, s.stride as f64);
        assert!(s.points.windows(2).all(|w| w[1].0 - w[0].0 == gap), "uneven spacing");
        assert_eq!(s.points[0].0, 0.0);
        assert!(s.points.last().unwrap().0 > (n - 1 - s.stride) as f64, "the end of the run is drawn");
    }

    #[test]
    fn shading_merges_neighbours_past_its_bound() {
        let mut d = PlotData::default();
        for i in 0..3 * MAX_SHADES {
            d.push_shade(i as f64, i as f64 + 0.5);
        }
        assert!(d.shade.len() <= MAX_SHADES);
        assert_eq!(d.shade[0].0, 0.0);
        assert_eq!(d.shade.last().unwrap().1, 3.0 * MAX_SHADES as f64 - 0.5);
    }

    /// Data for every plot: states and their estimates, references, spinning rotors, the
    /// attitude loop's internals (a pitch surface that moves), and each loop's timing.
    fn every_plots_data() -> PlotData {
        let mut d = PlotData::default();
        for k in 0..1000u64 {
            let h = Header { seq: k, sim_time_ns: k * 1_000_000, mono_time_ns: 0 };
            let x = (k as f64 * 0.01).sin();
            let position_m = [x, 0.3 * x, 10.0 + 0.1 * x];
            d.plant_state(&PlantState { header: h, position_m, ..Default::default() });
            let estimate = [x + 1e-3, 0.3 * x, 10.0 + 0.1 * x];
            d.estimated_state(&PlantState { header: h, position_m: estimate, ..Default::default() });
            d.reference(&Reference { header: h, position_m: [0.5, 0.0, 10.0], ..Default::default() });
            d.attitude_setpoint(&AttitudeSetpoint { header: h, ..Default::default() });
            let rpm = 4000.0 + 3000.0 * x;
            d.rotor_command(&RotorCommand { header: h, rotor_rpm: [rpm; 4], ..Default::default() });
            let mut a = AttitudeInternals { header: h, ..Default::default() };
            (a.pitch.e, a.pitch.e_dot, a.pitch.u, a.pitch.s) = (x, x.cos(), x, 6.0 * x);
            d.attitude_internals(&a);
            d.actuation(&Actuation { header: h, latency_ns: 1000 + k, ..Default::default() });
            for role in TIMED_ROLES {
                d.loop_timing(&LoopTiming {
                    header: h,
                    role: role as u32,
                    wake_latency_ns: 5000 + k,
                    ..Default::default()
                });
            }
        }
        d
    }

    fn setup() -> RunSetup {
        RunSetup {
            scenario: "unit".into(),
            laws: "ch7 / csmc".into(),
            pitch_slope: Some(6.0),
            attitude_hz: Some(1000.0),
            position_hz: Some(100.0),
            rotor_max_rpm: Some(7000.0),
            ..RunSetup::default()
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("rig-plots-unit-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// A PNG's width, height and RGB pixels.
    fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
        let mut png = png::Decoder::new(std::fs::File::open(path).unwrap()).read_info().unwrap();
        let mut buf = vec![0; png.output_buffer_size()];
        let info = png.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb, "{}", path.display());
        (info.width, info.height, buf)
    }

    /// The colours of the middle half (in height) of stacked panel `k`, with their pixel counts.
    fn panel_colours(png: &(u32, u32, Vec<u8>), k: u32) -> std::collections::HashMap<[u8; 3], usize> {
        let (w, _, px) = png;
        let top = TITLE_H + k * PANEL_H;
        let mut seen = std::collections::HashMap::new();
        for y in top + PANEL_H / 4..top + 3 * PANEL_H / 4 {
            for x in 0..*w {
                let i = 3 * (y * w + x) as usize;
                *seen.entry([px[i], px[i + 1], px[i + 2]]).or_insert(0) += 1;
            }
        }
        seen
    }

    fn has(c: &std::collections::HashMap<[u8; 3], usize>, color: RGBColor) -> bool {
        c.get(&[color.0, color.1, color.2]).is_some_and(|n| *n > 20)
    }

    #[test]
    fn every_plot_is_drawn_in_the_listed_order_at_its_size() {
        let dir = scratch("all");
        let data = every_plots_data();
        let sizes: Vec<(u32, u32)> = plan(&data, &setup()).iter().map(|p| p.size).collect();
        let files = draw(every_plots_data(), &dir, &setup()).unwrap();
        let names: Vec<String> = files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
        assert_eq!(names, FILE_NAMES);
        for (f, size) in files.iter().zip(sizes) {
            let (w, h, px) = decode(f);
            assert_eq!((w, h), size, "{}", f.display());
            assert!(w == WIDTH && h >= SINGLE_H, "{}: {w} x {h}", f.display());
            assert!(px.chunks(3).any(|p| p != [255, 255, 255]), "{} is blank", f.display());
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_tracking_plot_has_a_panel_per_axis_in_its_colour_then_the_error_panel() {
        let dir = scratch("tracking");
        draw(every_plots_data(), &dir, &setup()).unwrap();
        let png = decode(&dir.join("position.png"));
        assert_eq!(png.1, stacked_size(4, &[]).1, "x, y, z and the error: four panels");
        for k in 0..3 {
            let c = panel_colours(&png, k);
            assert!(c.len() > 8, "panel {k} is flat: {} colours", c.len());
            for (j, color) in COLORS[..3].iter().enumerate() {
                assert_eq!(has(&c, *color), j == k as usize, "panel {k}, colour of axis {j}");
            }
        }
        let error = panel_colours(&png, 3);
        assert!(COLORS[..3].iter().all(|c| has(&error, *c)), "the error panel draws every axis");
        // A single-axis plant: its axis and the error, no position plot.
        let single = RunSetup { position_axes: vec![], euler_axes: vec![1], ..setup() };
        let files = draw(every_plots_data(), &dir, &single).unwrap();
        assert!(!files.iter().any(|f| f.ends_with("position.png")), "{files:?}");
        let png = decode(&dir.join("attitude.png"));
        assert_eq!(png.1, stacked_size(2, &[]).1);
        let pitch = panel_colours(&png, 0);
        assert!(has(&pitch, COLORS[1]) && !has(&pitch, COLORS[0]) && !has(&pitch, COLORS[2]));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn events_are_numbered_on_the_plots_and_told_in_their_key() {
        let mut d = every_plots_data();
        let event = |at_ns: u64, kind: u32, text: &str| {
            RunEvent::new(Header { seq: 0, sim_time_ns: at_ns, mono_time_ns: 0 }, Role::Plant, kind, 1, text)
        };
        d.run_event(&event(400_000_000, event_kind::SCENARIO_EVENT, "0.400 s: controller: attitude.law set"));
        d.run_event(&event(600_000_000, event_kind::FAILSAFE, "failsafe engaged: hover"));
        d.run_event(&event(700_000_000, event_kind::STARTED, "not a mark"));
        let key = key_lines(&d.marks, &[]);
        assert_eq!(key, ["E1  at 0.400 s: controller: attitude.law set", "E2  at 0.600 s: failsafe engaged: hover"]);
        let dir = scratch("events");
        draw(d, &dir, &setup()).unwrap();
        assert_eq!(decode(&dir.join("position.png")).1, stacked_size(4, &key).1, "the key is under the panels");
        std::fs::remove_dir_all(&dir).unwrap();
        let many: Vec<Mark> = (0..12).map(|i| Mark { at_s: i as f64, text: format!("gust {i}") }).collect();
        let key = key_lines(&many, &[]);
        assert_eq!(key.len(), MAX_KEY_EVENTS + 1);
        assert!(key[MAX_KEY_EVENTS].starts_with("and 4 more events"), "{key:?}");
    }

    #[test]
    fn a_long_key_line_wraps_at_spaces_and_keeps_every_word() {
        let text = "E2  at 7.000 s: controller: attitude.law = { pid = { pitch = { kp = -2.0 } } } (blend 0.3 s)";
        let lines = wrapped(text, 30);
        assert!(lines.len() > 2 && lines.iter().all(|l| l.chars().count() <= 30), "{lines:?}");
        assert!(lines[1..].iter().all(|l| l.starts_with("      ")), "{lines:?}");
        let words: Vec<&str> = lines.iter().flat_map(|l| l.split_whitespace()).collect();
        assert_eq!(words, text.split_whitespace().collect::<Vec<_>>());
        assert_eq!(wrapped("short", 30), ["short"]);
    }

    #[test]
    fn a_flat_signal_gets_a_range_of_its_unit_whose_ticks_differ() {
        let (lo, hi) = y_range(10.0, 10.0, 0.1);
        assert!((lo - 9.95).abs() < 1e-12 && (hi - 10.05).abs() < 1e-12, "{lo} {hi}");
        for (span, min) in [(0.1, 0.1), (1e-9, 0.02), (7000.0, 100.0), (0.5, 0.1)] {
            let (lo, hi) = y_range(0.0, span, min);
            let d = decimals(hi - lo);
            let ticks: Vec<String> = (0..=10).map(|k| format!("{:.d$}", lo + (hi - lo) * k as f64 / 10.0)).collect();
            let distinct: std::collections::BTreeSet<&String> = ticks.iter().collect();
            assert_eq!(distinct.len(), ticks.len(), "span {span}: {ticks:?}");
        }
        assert_eq!((tick(-0.001, 1), tick(-0.25, 1), tick(3.0, 0)), ("0.0".into(), "-0.2".into(), "3".into()));
        // A signal that moves keeps its own range, padded.
        assert_eq!(y_range(0.0, 1.0, 0.1), (-0.06, 1.06));
    }

    #[test]
    fn a_reference_is_held_between_its_samples_and_the_error_uses_the_held_value() {
        let r = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.5), (3.0, 0.5)];
        assert_eq!(held(&r), [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (2.0, 0.5), (3.0, 0.5)]);
        assert!(held(&r).capacity() <= r.len() + 2, "a point per change and the run's end, not twice the series");
        let measured = [(-0.5, 9.0), (0.5, 0.1), (2.5, 0.4)];
        let e = error(&r, &measured, false);
        assert_eq!(e.len(), 2, "no error before the first reference: {e:?}");
        assert!((e[0].1 + 0.1).abs() < 1e-12 && (e[1].1 - 0.1).abs() < 1e-12, "{e:?}");
        let wrapped = error(&[(0.0, 3.1)], &[(0.0, -3.1)], true);
        assert!((wrapped[0].1 - (6.2 - std::f64::consts::TAU)).abs() < 1e-12, "{wrapped:?}");
    }

    #[test]
    fn the_phase_portrait_breaks_at_a_jump_only() {
        let smooth: Vec<(f64, f64)> = (0..100).map(|k| ((k as f64 * 0.1).cos(), (k as f64 * 0.1).sin())).collect();
        assert!(broken_at_jumps(&smooth).iter().all(|p| p.0.is_finite()));
        let mut stepped = smooth.clone();
        stepped.extend(smooth.iter().map(|(e, v)| (e + 5.0, *v)));
        let broken = broken_at_jumps(&stepped);
        assert_eq!(broken.iter().filter(|p| p.0.is_nan()).count(), 1);
        assert_eq!(pieces(&broken).count(), 2);
    }

    #[test]
    /// A realtime recorder stalled for minutes: its loop's first two samples were 0 ns apart (a
    /// catch-up), which read as a 1 GHz rate with five million harmonics to mark.
    fn the_spectrum_rate_is_the_loops_median_spacing_and_survives_a_catch_up() {
        let mut d = PlotData {
            attitude_times: vec![0u64, 0, 1_000_000, 2_000_000, 2_000_000, 3_000_000],
            ..Default::default()
        };
        d.attitude_times.extend((4..70).map(|k| k * 1_000_000 + (k % 3) * 1000));
        d.attitude_times.truncate(RATE_SAMPLES);
        let rate = spectrum_rate(&d, &setup());
        assert!((rate - 1000.0).abs() < 5.0, "{rate}");
        assert!(loop_harmonics(&setup(), 1e9).len() <= 50);
    }

    #[test]
    fn the_spectrum_marks_the_position_loop_and_finds_the_peak_off_its_harmonics() {
        assert_eq!(loop_harmonics(&setup(), 1000.0), [100.0, 200.0, 300.0, 400.0, 500.0]);
        assert!(loop_harmonics(&RunSetup { position_hz: None, ..setup() }, 1000.0).is_empty());
        // The 100 Hz loop's harmonics strong, a 437 Hz tone weaker: the tone is the peak found.
        let x: Vec<f64> = (0..4096)
            .map(|k| {
                let t = k as f64 / 1000.0;
                let tone = |f: f64, a: f64| a * (std::f64::consts::TAU * f * t).sin();
                tone(100.0, 5.0) + tone(200.0, 3.0) + tone(437.0, 0.5)
            })
            .collect();
        let s = spectrum(&x, 1000.0);
        let (f, _) = peak_off_harmonics(&s, &[100.0, 200.0, 300.0, 400.0, 500.0], 1000.0).unwrap();
        assert!((f - 437.0).abs() < 1.0, "{f} Hz");
    }

    #[test]
    fn titles_name_the_scenario_and_every_law_flown() {
        let text = include_str!("../../scenarios/events-law-switch.toml");
        let s = rig_contract::scenario::Scenario::from_toml(text, "events-law-switch.toml").unwrap();
        let setup = RunSetup::of(&s);
        assert_eq!(setup.laws, "ch7 / csmc, then pid / csmc from 7 s");
        assert_eq!(setup.title("Position"), "Position | events-law-switch, ch7 / csmc, then pid / csmc from 7 s");
        assert_eq!(
            (setup.attitude_hz, setup.position_hz, setup.rotor_max_rpm),
            (Some(1000.0), Some(100.0), Some(7000.0))
        );
    }

    #[test]
    fn estimates_pair_with_their_states_in_either_order() {
        let state = |seq: u64, x: f64| PlantState {
            header: Header { seq, sim_time_ns: seq * 1_000_000, mono_time_ns: 0 },
            position_m: [x, 0.0, 0.0],
            ..Default::default()
        };
        let mut d = PlotData::default();
        d.state(&state(0, 1.0));
        d.estimate(&state(0, 1.001));
        d.estimate(&state(1, 2.002));
        d.state(&state(1, 2.0));
        let p = &d.estimation_position[0].points;
        assert_eq!(p.len(), 2);
        assert!((p[0].1 - 1.0).abs() < 1e-9 && (p[1].1 - 2.0).abs() < 1e-9, "{p:?}");
    }
}
