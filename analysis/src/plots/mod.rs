//! The report's PNG plots, drawn from a run's messages: read back from its log (`rig report`), or
//! taken while the run flies (`rig sim`, the recorder), so a run's plots need no second pass over
//! its log. Each plot is drawn into memory and written as a PNG on a thread of its own, as many at
//! once as there are cores. Fonts: DejaVu Sans is bundled (`fonts/`), so the plots render on a
//! machine without font packages.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;

mod data;
mod draw;
mod phase;
mod spectrum;
mod time;
mod timing;

pub use data::PlotData;
pub(crate) use data::Thinned;
pub use draw::fonts;
pub(crate) use time::compare;

use draw::{COLORS, Panel, Stroke, key_lines, stacked, stacked_size};
use phase::{draw_phase, phase_notes};
use spectrum::{draw_spectra, has_spectrum, spectrum_notes};
use time::{TrackingPlot, Unit, time_panel, tracking_plot};
use timing::plan_timing;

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
pub(super) type DrawFn<'a> = Box<dyn Fn(&Root) -> Result<()> + Send + Sync + 'a>;

/// One plot to draw: its file, its size in pixels and how to draw it.
pub(super) struct Plot<'a> {
    name: &'static str,
    size: (u32, u32),
    draw: DrawFn<'a>,
}

impl<'a> Plot<'a> {
    pub(super) fn new(
        name: &'static str,
        size: (u32, u32),
        draw: impl Fn(&Root) -> Result<()> + Send + Sync + 'a,
    ) -> Self {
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
    pub(super) fn title(&self, what: &str) -> String {
        format!("{what} | {}, {}", self.scenario, self.laws)
    }
}

/// Draws every plot the run's data allows into `dir`, on as many threads as there are cores (at
/// most one per plot); returns the files written, in a fixed order.
pub fn draw(mut data: PlotData, dir: &Path, setup: &RunSetup) -> Result<Vec<PathBuf>> {
    return_freed_memory();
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

/// Hands the memory freed so far back to the system before the drawing takes its buffers. The
/// heap's peak was the same for a 60 s and a 600 s log (heaptrack: 14.5 and 14.1 MB), yet the
/// resident peak of `rig report` was 33.6 against 38.2 MB: glibc kept what reading the longer log
/// had freed (its threshold for mapping a block on its own rises with the largest one freed), and
/// the drawing's pixel buffers came on top. After this one call: 33.8 and 33.2 MB (decision 0037).
fn return_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only releases free memory of the allocator's own heaps.
    unsafe {
        libc::malloc_trim(0);
    }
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
    let position = TrackingPlot {
        file: "position.png",
        title: "Position against its reference",
        axes: &setup.position_axes,
        names: ["x", "y", "z"],
        measured: &d.position,
        reference: &d.position_ref,
        unit: Unit { name: "m", span: 0.1, error_span: 0.01 },
        angles: false,
    };
    let attitude = TrackingPlot {
        file: "attitude.png",
        title: "Euler angles against their references",
        axes: &setup.euler_axes,
        names: ["roll", "pitch", "yaw"],
        measured: &d.euler,
        reference: &d.euler_ref,
        unit: Unit { name: "rad", span: 0.02, error_span: 0.002 },
        angles: true,
    };
    plots.extend([position, attitude].into_iter().filter_map(|k| tracking_plot(d, setup, &events, k)));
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

#[cfg(test)]
mod tests;
