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

/// A line to draw: label, points, dashed (a reference).
struct Line {
    label: String,
    points: Vec<(f64, f64)>,
    color: RGBColor,
    reference: bool,
}

fn bounds(lines: &[Line]) -> ((f64, f64), (f64, f64)) {
    let pts = lines.iter().flat_map(|l| l.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in pts {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    if x0 > x1 {
        return ((0.0, 1.0), (0.0, 1.0));
    }
    let pad = ((y1 - y0) * 0.05).max(1e-9);
    ((x0, x1.max(x0 + 1e-9)), (y0 - pad, y1 + pad))
}

fn line_chart(
    root: &Root,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    lines: &[Line],
    shade: &[(f64, f64)],
    hlines: &[f64],
) -> Result<()> {
    line_chart_marked(root, title, x_desc, y_desc, lines, shade, hlines, &[])
}

/// A line chart with the times of scenario events (`marks`, s) drawn as grey vertical lines.
#[allow(clippy::too_many_arguments)]
fn line_chart_marked(
    root: &Root,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    lines: &[Line],
    shade: &[(f64, f64)],
    hlines: &[f64],
    marks: &[f64],
) -> Result<()> {
    let ((x0, x1), (mut y0, mut y1)) = bounds(lines);
    for h in hlines {
        y0 = y0.min(*h);
        y1 = y1.max(*h);
    }
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (a, b) in shade {
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(*a, y0), (*b, y1)],
                RGBColor(255, 200, 200).mix(0.5).filled(),
            )))
            .map_err(|e| anyhow!("{e}"))?;
    }
    for h in hlines {
        chart.draw_series(LineSeries::new([(x0, *h), (x1, *h)], BLACK.stroke_width(1))).map_err(|e| anyhow!("{e}"))?;
    }
    for m in marks.iter().filter(|m| (x0..=x1).contains(*m)) {
        chart
            .draw_series(LineSeries::new([(*m, y0), (*m, y1)], RGBColor(90, 90, 90).stroke_width(2)))
            .map_err(|e| anyhow!("{e}"))?;
    }
    for l in lines {
        let style = if l.reference { l.color.mix(0.6).stroke_width(1) } else { l.color.stroke_width(2) };
        let c = l.color;
        chart
            .draw_series(LineSeries::new(l.points.iter().copied(), style))
            .map_err(|e| anyhow!("{e}"))?
            .label(l.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    Ok(())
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
                    self.points.push((x, y));
                }
            } else {
                self.stride = stride;
                self.points.push((x, y));
            }
        }
        self.seen += 1;
    }

    fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    fn line(&self, label: impl Into<String>, color: RGBColor, reference: bool) -> Line {
        Line { label: label.into(), points: self.points.clone(), color, reference }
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
    /// Sim times (s) of scenario events.
    marks: Vec<f64>,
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
        if self.attitude_times.len() < 2 {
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

/// The area a plot is drawn on: an RGB buffer of [`SIZE`].
pub type Root<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Every plot's size in pixels.
const SIZE: (u32, u32) = (1200, 600);

/// How one plot is drawn, on any thread.
type DrawFn<'a> = Box<dyn Fn(&Root) -> Result<()> + Send + Sync + 'a>;

/// One plot to draw: its file and how to draw it.
struct Plot<'a> {
    name: &'static str,
    draw: DrawFn<'a>,
}

impl<'a> Plot<'a> {
    fn new(name: &'static str, draw: impl Fn(&Root) -> Result<()> + Send + Sync + 'a) -> Self {
        Self { name, draw: Box::new(draw) }
    }
}

/// Draws every plot the run's data allows into `dir`, on as many threads as there are cores (at
/// most one per plot); returns the files written, in a fixed order.
pub fn draw(mut data: PlotData, dir: &Path, pitch_slope: Option<f64>) -> Result<Vec<PathBuf>> {
    // A run that ended with a rotor at its bound: shade up to its last command.
    if let (Some(s), Some(last)) = (data.shade_from.take(), data.last_command_s) {
        data.push_shade(s, last);
    }
    let plots = plan(&data, pitch_slope);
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
                            render(&path, &plot.draw).with_context(|| format!("cannot draw {}", path.display())),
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
    /// Starts the thread that will draw into `dir`, with the phase portrait's sliding line of slope
    /// `pitch_slope` (see [`crate::report::pitch_slope`]).
    pub fn start(dir: PathBuf, pitch_slope: Option<f64>) -> Result<Self> {
        let (data, taken) = std::sync::mpsc::sync_channel(1);
        let thread = std::thread::Builder::new()
            .name("plots".into())
            .spawn(move || match taken.recv() {
                Ok(d) => draw(d, &dir, pitch_slope),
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

/// Draws one plot into memory and writes it as a PNG at `path`.
fn render(path: &Path, draw: &dyn Fn(&Root) -> Result<()>) -> Result<()> {
    render_sized(path, SIZE, draw)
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
fn plan(d: &PlotData, pitch_slope: Option<f64>) -> Vec<Plot<'_>> {
    // Scenario events ([[events]]) as vertical lines on the time plots.
    let ev = if d.marks.is_empty() { "" } else { " (grey: scenario events)" };
    let mut plots = vec![
        Plot::new("position.png", move |root| {
            let position = tracking(["x", "y", "z"], &d.position, &d.position_ref);
            let title = format!("Position vs reference{ev}");
            line_chart_marked(root, &title, "t (s)", "m", &position, &[], &[], &d.marks)
        }),
        Plot::new("attitude.png", move |root| {
            let attitude = tracking(["roll", "pitch", "yaw"], &d.euler, &d.euler_ref);
            let title = format!("Euler angles vs references{ev}");
            line_chart_marked(root, &title, "t (s)", "rad", &attitude, &[], &[], &d.marks)
        }),
    ];
    // `[sensors]`: the estimator's error against the truth, paired by the state's sequence number.
    if d.has_estimates() {
        let error = |names: [&str; 3], series: &[Thinned; 3]| -> Vec<Line> {
            (0..3).map(|i| series[i].line(names[i], COLORS[i], false)).collect()
        };
        plots.push(Plot::new("estimation_attitude.png", move |root| {
            let att = error(["roll", "pitch", "yaw"], &d.estimation_attitude);
            let title = format!("Attitude estimate minus truth{ev}");
            line_chart_marked(root, &title, "t (s)", "mrad", &att, &[], &[], &d.marks)
        }));
        plots.push(Plot::new("estimation_position.png", move |root| {
            let pos = error(["x", "y", "z"], &d.estimation_position);
            let title = format!("Position estimate minus truth{ev}");
            line_chart_marked(root, &title, "t (s)", "mm", &pos, &[], &[], &d.marks)
        }));
    }
    if d.rotors_spin {
        plots.push(Plot::new("rotors.png", move |root| {
            let lines: Vec<Line> =
                (0..4).map(|i| d.rotors[i].line(format!("rotor {}", i + 1), COLORS[i], false)).collect();
            line_chart_marked(
                root,
                &format!("Rotor speeds (saturation shaded; bounds 0 and 7000 RPM){ev}"),
                "t (s)",
                "RPM",
                &lines,
                &d.shade,
                &[0.0, 7000.0],
                &d.marks,
            )
        }));
    }
    if d.attitude_samples > 0 {
        plots.push(Plot::new("phase_pitch.png", move |root| draw_phase(d, root, pitch_slope)));
    }
    plan_timing(d, &mut plots);
    // Spectra: rotor 1's command and the pitch sliding surface, at the attitude rate.
    if d.attitude_samples >= 256 && d.spectra.iter().any(has_spectrum) {
        plots.push(Plot::new("spectrum.png", move |root| draw_spectra(d, root)));
    }
    plots
}

/// Each measured series beside its reference, dashed.
fn tracking(names: [&str; 3], measured: &[Thinned; 3], reference: &[Thinned; 3]) -> Vec<Line> {
    (0..3)
        .flat_map(|i| {
            [
                measured[i].line(names[i], COLORS[i], false),
                reference[i].line(format!("{} ref", names[i]), COLORS[i], true),
            ]
        })
        .collect()
}

fn draw_phase(d: &PlotData, root: &Root, pitch_slope: Option<f64>) -> Result<()> {
    let mut lines = vec![d.phase.line("pitch (e, e_dot)", COLORS[0], false)];
    if let Some(a) = pitch_slope {
        let ((e0, e1), _) = bounds(&lines);
        lines.push(Line {
            label: format!("sliding line s = 0 (e_dot = -{a} e)"),
            points: vec![(e0, -a * e0), (e1, -a * e1)],
            color: COLORS[1],
            reference: true,
        });
    }
    line_chart(root, "Phase portrait, pitch", "e (rad)", "e_dot (rad/s)", &lines, &[], &[])
}

/// Rig runs: each process's wake latency and compute time, and the sensor-to-actuator latency.
fn plan_timing<'a>(d: &'a PlotData, plots: &mut Vec<Plot<'a>>) {
    if d.timings.iter().all(|b| b.cycles == 0) {
        return;
    }
    let timed = move || TIMED_ROLES.iter().zip(&d.timings).filter(|(_, b)| b.cycles > 0).map(|(r, b)| (r.name(), b));
    plots.push(Plot::new("wake_latency.png", move |root| {
        let wake: Vec<(&str, &LogBins)> = timed().map(|(n, b)| (n, &b.wake)).collect();
        log_histogram(root, "Wake latency per process (log scales)", "wake latency (us)", &wake)
    }));
    plots.push(Plot::new("compute_time.png", move |root| {
        let compute: Vec<(&str, &LogBins)> = timed().map(|(n, b)| (n, &b.compute)).collect();
        log_histogram(root, "Compute time per process (log scales)", "compute time (us)", &compute)
    }));
    plots.push(Plot::new("sensor_to_actuator.png", move |root| {
        let lines = vec![d.sensor_to_actuator.line("sensor to actuator", COLORS[0], false)];
        line_chart(root, "Sensor-to-actuator latency", "t (s)", "us", &lines, &[], &[])
    }));
}

/// A series a spectrum can be drawn of: enough samples, not constant (the reduced plants have no
/// rotors).
fn has_spectrum(tail: &Tail) -> bool {
    let v = &tail.0;
    v.len() >= 256 && v.iter().any(|x| *x != v[0])
}

fn draw_spectra(d: &PlotData, root: &Root) -> Result<()> {
    let rate = match d.attitude_times[..] {
        [a, b, ..] => 1e9 / (b.saturating_sub(a).max(1) as f64),
        _ => 1000.0,
    };
    let names = ["rotor 1 command (RPM)", "pitch command u", "pitch sliding surface s"];
    let lines: Vec<Line> = names
        .iter()
        .zip(&d.spectra)
        .filter(|(_, tail)| has_spectrum(tail))
        .enumerate()
        .map(|(i, (name, tail))| Line {
            label: name.to_string(),
            points: spectrum(&tail.0.iter().copied().collect::<Vec<f64>>(), rate),
            color: COLORS[i],
            reference: false,
        })
        .collect();
    line_chart(
        root,
        &format!("Amplitude spectra (normalised; Nyquist {:.0} Hz: chattering shows at the right)", rate / 2.0),
        "frequency (Hz)",
        "log10 amplitude / peak",
        &lines,
        &[],
        &[],
    )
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
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d((1f64..100_000f64).log_scale(), (0.5f64..1e6f64).log_scale())
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc("cycles")
        .label_style(("sans-serif", 14))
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
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// Overlaid plots of several runs: x position and pitch error against time (`(name, x, pitch e)`).
pub(crate) fn compare(runs: &[(String, Thinned, Thinned)], dir: &Path) -> Result<()> {
    let pos: Vec<Line> =
        runs.iter().enumerate().map(|(i, (n, x, _))| x.line(n.clone(), COLORS[i % COLORS.len()], false)).collect();
    render(&dir.join("compare_x.png"), &|root| {
        line_chart(root, "x position, runs overlaid", "t (s)", "m", &pos, &[], &[])
    })?;
    let err: Vec<Line> =
        runs.iter().enumerate().map(|(i, (n, _, e))| e.line(n.clone(), COLORS[i % COLORS.len()], false)).collect();
    render(&dir.join("compare_pitch_error.png"), &|root| {
        line_chart(root, "Pitch error e, runs overlaid", "t (s)", "rad", &err, &[], &[])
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
        if e.kind == event_kind::SCENARIO_EVENT {
            self.marks.push(e.header.sim_time_ns as f64 * 1e-9);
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
            d.plant_state(&PlantState { header: h, position_m: [x, 0.0, 10.0], ..Default::default() });
            d.estimated_state(&PlantState { header: h, position_m: [x + 1e-3, 0.0, 10.0], ..Default::default() });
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

    #[test]
    fn every_plot_is_drawn_in_the_listed_order_at_its_size() {
        let dir = std::env::temp_dir().join(format!("rig-plots-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let files = draw(every_plots_data(), &dir, Some(6.0)).unwrap();
        let names: Vec<String> = files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
        assert_eq!(names, FILE_NAMES);
        for f in &files {
            let png = png::Decoder::new(std::fs::File::open(f).unwrap()).read_info().unwrap();
            let info = png.info();
            assert_eq!((info.width, info.height, info.color_type), (SIZE.0, SIZE.1, png::ColorType::Rgb), "{f:?}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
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
