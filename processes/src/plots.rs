//! The report's PNG plots, drawn from a run's log. Fonts: DejaVu Sans is bundled (`fonts/`), so
//! the plots render on a machine without font packages.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use rig_contract::msg::*;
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
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    lines: &[Line],
    shade: &[(f64, f64)],
    hlines: &[f64],
) -> Result<()> {
    line_chart_marked(path, title, x_desc, y_desc, lines, shade, hlines, &[])
}

/// A line chart with the times of scenario events (`marks`, s) drawn as grey vertical lines.
#[allow(clippy::too_many_arguments)]
fn line_chart_marked(
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    lines: &[Line],
    shade: &[(f64, f64)],
    hlines: &[f64],
    marks: &[f64],
) -> Result<()> {
    fonts();
    let root = BitMapBackend::new(path, (1200, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let ((x0, x1), (mut y0, mut y1)) = bounds(lines);
    for h in hlines {
        y0 = y0.min(*h);
        y1 = y1.max(*h);
    }
    let mut chart = ChartBuilder::on(&root)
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
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

fn t(h: &Header) -> f64 {
    h.sim_time_ns as f64 * 1e-9
}

/// Three measured axes and their references, one colour per axis (the reference fainter).
fn tracking<R>(
    names: &[&str; 3],
    states: &[PlantState],
    value: impl Fn(&PlantState) -> [f64; 3],
    refs: &[R],
    reference: impl Fn(&R) -> (f64, [f64; 3]),
) -> Vec<Line> {
    let mut lines = vec![];
    for i in 0..3 {
        lines.push(Line {
            label: names[i].into(),
            points: states.iter().map(|s| (t(&s.header), value(s)[i])).collect(),
            color: COLORS[i],
            reference: false,
        });
        lines.push(Line {
            label: format!("{} ref", names[i]),
            points: refs
                .iter()
                .map(|r| {
                    let (x, v) = reference(r);
                    (x, v[i])
                })
                .collect(),
            color: COLORS[i],
            reference: true,
        });
    }
    lines
}

/// The series the plots draw, decoded from a log in one pass (the raw messages are not kept).
#[derive(Default)]
pub struct PlotData {
    states: Vec<PlantState>,
    refs: Vec<Reference>,
    cmds: Vec<RotorCommand>,
    att: Vec<AttitudeInternals>,
    sps: Vec<AttitudeSetpoint>,
    /// Sim times (s) of scenario events.
    marks: Vec<f64>,
    estimates: Vec<PlantState>,
    timings: Vec<(Role, Vec<LoopTiming>)>,
    acts: Vec<Actuation>,
}

impl PlotData {
    /// Takes what the plots need from `messages`. A message of a plotted topic that does not
    /// decode is an error; optional ones (events, estimates, timing) that do not are left out.
    pub fn from_messages(messages: impl Iterator<Item = Logged>) -> Result<Self> {
        fn de<T: serde::de::DeserializeOwned>(m: &Logged) -> Result<T> {
            serde_json::from_slice(&m.data).map_err(|e| anyhow!("a `{}` message does not decode: {e}", m.topic))
        }
        let mut d = PlotData::default();
        let roles = [Role::Attitude, Role::Plant, Role::Position];
        let timing_topics: Vec<String> = roles.iter().map(|r| topic::timing(*r)).collect();
        let mut timings: Vec<Vec<LoopTiming>> = vec![vec![]; roles.len()];
        for m in messages {
            match m.topic.trim_start_matches('/') {
                topic::PLANT_STATE => d.states.push(de(&m)?),
                topic::REFERENCE => d.refs.push(de(&m)?),
                topic::ROTOR_COMMAND => d.cmds.push(de(&m)?),
                topic::ATTITUDE_INTERNALS => d.att.push(de(&m)?),
                topic::ATTITUDE_SETPOINT => d.sps.push(de(&m)?),
                topic::PLANT_ACTUATION => d.acts.push(de(&m)?),
                topic::ESTIMATED_STATE => d.estimates.extend(de::<PlantState>(&m).ok()),
                topic::EVENTS => {
                    let v: serde_json::Value = de(&m).unwrap_or_default();
                    if v["kind"].as_u64() == Some(u64::from(event_kind::SCENARIO_EVENT))
                        && let Some(ns) = v["header"]["sim_time_ns"].as_u64()
                    {
                        d.marks.push(ns as f64 * 1e-9);
                    }
                }
                t => {
                    if let Some(i) = timing_topics.iter().position(|x| x == t) {
                        timings[i].extend(de::<LoopTiming>(&m).ok());
                    }
                }
            }
        }
        d.timings = roles.into_iter().zip(timings).filter(|(_, v)| !v.is_empty()).collect();
        Ok(d)
    }
}

/// Draws every plot the log's data allows into `dir`; returns the files written.
pub fn draw(data: &PlotData, dir: &Path, pitch_slope: Option<f64>) -> Result<Vec<PathBuf>> {
    let PlotData { states, refs, cmds, att, sps, marks, estimates, timings, acts } = data;
    let mut files = vec![];
    let mut out = |name: &str| {
        let p = dir.join(name);
        files.push(p.clone());
        p
    };
    // Scenario events ([[events]]) as vertical lines on the time plots.
    let ev = if marks.is_empty() { "" } else { " (grey: scenario events)" };
    let position = tracking(&["x", "y", "z"], states, |s| s.position_m, refs, |r| (t(&r.header), r.position_m));
    let title = format!("Position vs reference{ev}");
    line_chart_marked(&out("position.png"), &title, "t (s)", "m", &position, &[], &[], marks)?;
    let attitude =
        tracking(&["roll", "pitch", "yaw"], states, |s| s.euler_rad, sps, |s| (t(&s.header), s.euler_ref_rad));
    let title = format!("Euler angles vs references{ev}");
    line_chart_marked(&out("attitude.png"), &title, "t (s)", "rad", &attitude, &[], &[], marks)?;
    // `[sensors]`: the estimator's error against the truth, paired by the state's sequence number.
    if !estimates.is_empty() {
        let truth: std::collections::HashMap<u64, &PlantState> = states.iter().map(|s| (s.header.seq, s)).collect();
        let pairs: Vec<(&PlantState, &PlantState)> =
            estimates.iter().filter_map(|e| Some((e, *truth.get(&e.header.seq)?))).collect();
        let error = |names: [&str; 3], f: &dyn Fn(&PlantState, &PlantState, usize) -> f64| -> Vec<Line> {
            (0..3)
                .map(|i| Line {
                    label: names[i].into(),
                    points: pairs.iter().map(|(e, s)| (t(&e.header), f(e, s, i))).collect(),
                    color: COLORS[i],
                    reference: false,
                })
                .collect()
        };
        let att = error(["roll", "pitch", "yaw"], &|e, s, i| {
            1e3 * rig_contract::angle::wrap(e.euler_rad[i] - s.euler_rad[i])
        });
        let title = format!("Attitude estimate minus truth{ev}");
        line_chart_marked(&out("estimation_attitude.png"), &title, "t (s)", "mrad", &att, &[], &[], marks)?;
        let pos = error(["x", "y", "z"], &|e, s, i| 1e3 * (e.position_m[i] - s.position_m[i]));
        let title = format!("Position estimate minus truth{ev}");
        line_chart_marked(&out("estimation_position.png"), &title, "t (s)", "mm", &pos, &[], &[], marks)?;
    }
    if cmds.iter().any(|c| c.rotor_rpm.iter().any(|r| *r != 0.0)) {
        let lines: Vec<Line> = (0..4)
            .map(|i| Line {
                label: format!("rotor {}", i + 1),
                points: cmds.iter().map(|c| (t(&c.header), c.rotor_rpm[i])).collect(),
                color: COLORS[i],
                reference: false,
            })
            .collect();
        // Shade the stretches where any rotor sat at a bound.
        let mut shade = vec![];
        let mut start: Option<f64> = None;
        for c in cmds.iter() {
            match (c.saturated_mask != 0, start) {
                (true, None) => start = Some(t(&c.header)),
                (false, Some(s)) => {
                    shade.push((s, t(&c.header)));
                    start = None;
                }
                _ => {}
            }
        }
        if let (Some(s), Some(last)) = (start, cmds.last()) {
            shade.push((s, t(&last.header)));
        }
        line_chart_marked(
            &out("rotors.png"),
            &format!("Rotor speeds (saturation shaded; bounds 0 and 7000 RPM){ev}"),
            "t (s)",
            "RPM",
            &lines,
            &shade,
            &[0.0, 7000.0],
            marks,
        )?;
    }
    if !att.is_empty() {
        let portrait = Line {
            label: "pitch (e, e_dot)".into(),
            points: att.iter().map(|a| (a.pitch.e, a.pitch.e_dot)).collect(),
            color: COLORS[0],
            reference: false,
        };
        let mut lines = vec![portrait];
        if let Some(a) = pitch_slope {
            let ((e0, e1), _) = bounds(&lines);
            lines.push(Line {
                label: format!("sliding line s = 0 (e_dot = -{a} e)"),
                points: vec![(e0, -a * e0), (e1, -a * e1)],
                color: COLORS[1],
                reference: true,
            });
        }
        line_chart(&out("phase_pitch.png"), "Phase portrait, pitch", "e (rad)", "e_dot (rad/s)", &lines, &[], &[])?;
    }
    // Rig runs: timing.
    if !timings.is_empty() {
        let wake: Vec<(&str, Vec<u64>)> = timings
            .iter()
            .map(|(r, ts)| {
                (
                    r.name(),
                    ts.iter().filter(|t| t.flags & timing_flags::CATCH_UP == 0).map(|t| t.wake_latency_ns).collect(),
                )
            })
            .collect();
        log_histogram(&out("wake_latency.png"), "Wake latency per process (log scales)", "wake latency (us)", &wake)?;
        let compute: Vec<(&str, Vec<u64>)> = timings
            .iter()
            .map(|(r, ts)| {
                (r.name(), ts.iter().filter(|t| t.flags & timing_flags::SKIPPED == 0).map(|t| t.compute_ns).collect())
            })
            .collect();
        log_histogram(
            &out("compute_time.png"),
            "Compute time per process (log scales)",
            "compute time (us)",
            &compute,
        )?;
        let lines = vec![Line {
            label: "sensor to actuator".into(),
            points: acts
                .iter()
                .filter(|a| a.effect_step != u64::MAX)
                .map(|a| (t(&a.header), a.latency_ns as f64 / 1000.0))
                .collect(),
            color: COLORS[0],
            reference: false,
        }];
        line_chart(&out("sensor_to_actuator.png"), "Sensor-to-actuator latency", "t (s)", "us", &lines, &[], &[])?;
    }
    // Spectra: rotor 1's command and the pitch sliding surface, at the attitude rate.
    if att.len() >= 256 {
        let rate = if att.len() > 1 {
            1e9 / ((att[1].header.sim_time_ns.saturating_sub(att[0].header.sim_time_ns)).max(1) as f64)
        } else {
            1000.0
        };
        let series: Vec<(String, Vec<f64>)> = vec![
            ("rotor 1 command (RPM)".into(), cmds.iter().map(|c| c.rotor_rpm[0]).collect()),
            ("pitch command u".into(), att.iter().map(|a| a.pitch.u).collect()),
            ("pitch sliding surface s".into(), att.iter().map(|a| a.pitch.s).collect()),
        ];
        // A constant series has no spectrum (the reduced plants have no rotors).
        let series: Vec<(String, Vec<f64>)> =
            series.into_iter().filter(|(_, v)| v.iter().any(|x| *x != v[0])).collect();
        let lines: Vec<Line> = series
            .iter()
            .enumerate()
            .filter(|(_, (_, v))| v.len() >= 256)
            .map(|(i, (name, v))| Line {
                label: name.clone(),
                points: spectrum(v, rate),
                color: COLORS[i],
                reference: false,
            })
            .collect();
        if !lines.is_empty() {
            line_chart(
                &out("spectrum.png"),
                &format!("Amplitude spectra (normalised; Nyquist {:.0} Hz: chattering shows at the right)", rate / 2.0),
                "frequency (Hz)",
                "log10 amplitude / peak",
                &lines,
                &[],
                &[],
            )?;
        }
    }
    Ok(files)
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
fn log_histogram(path: &Path, title: &str, x_desc: &str, series: &[(&str, Vec<u64>)]) -> Result<()> {
    fonts();
    let root = BitMapBackend::new(path, (1200, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let bins: Vec<f64> = (0..=50).map(|i| 10f64.powf(i as f64 / 10.0)).collect();
    let mut chart = ChartBuilder::on(&root)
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
    for (k, (name, values)) in series.iter().enumerate() {
        let mut counts = vec![0u64; bins.len()];
        for v in values {
            let us = (*v as f64 / 1000.0).max(1.0);
            let i = bins.iter().position(|b| *b >= us).unwrap_or(bins.len() - 1);
            counts[i] += 1;
        }
        let c = COLORS[k % COLORS.len()];
        let pts: Vec<(f64, f64)> =
            bins.iter().zip(&counts).filter(|(_, n)| **n > 0).map(|(b, n)| (*b, *n as f64)).collect();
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
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// Overlaid plots of several runs: x position and pitch error against time.
pub fn compare(runs: &[(String, Vec<PlantState>, Vec<AttitudeInternals>)], dir: &Path) -> Result<()> {
    let pos: Vec<Line> = runs
        .iter()
        .enumerate()
        .map(|(i, (n, s, _))| Line {
            label: n.clone(),
            points: s.iter().map(|s| (t(&s.header), s.position_m[0])).collect(),
            color: COLORS[i % COLORS.len()],
            reference: false,
        })
        .collect();
    line_chart(&dir.join("compare_x.png"), "x position, runs overlaid", "t (s)", "m", &pos, &[], &[])?;
    let err: Vec<Line> = runs
        .iter()
        .enumerate()
        .map(|(i, (n, _, a))| Line {
            label: n.clone(),
            points: a.iter().map(|a| (t(&a.header), a.pitch.e)).collect(),
            color: COLORS[i % COLORS.len()],
            reference: false,
        })
        .collect();
    line_chart(&dir.join("compare_pitch_error.png"), "Pitch error e, runs overlaid", "t (s)", "rad", &err, &[], &[])
}
