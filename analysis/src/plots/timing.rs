//! A rig run's timing plots: wake latency and compute time per process, sensor to actuator.

use anyhow::{Result, anyhow};
use plotters::prelude::*;

use super::data::{LogBins, PlotData, TIMED_ROLES};
use super::draw::{COLORS, SINGLE_H, Stroke, WIDTH, frame, key_lines, stacked, stacked_size};
use super::time::time_panel;
use super::{Plot, Root, RunSetup};

/// Rig runs: each process's wake latency and compute time, and the sensor-to-actuator latency.
pub(super) fn plan_timing<'a>(d: &'a PlotData, setup: &'a RunSetup, plots: &mut Vec<Plot<'a>>) {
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

/// A histogram per series on log-spaced bins from 1 us to 100 ms, counts on a log axis.
pub(super) fn log_histogram(root: &Root, title: &str, x_desc: &str, series: &[(&str, &LogBins)]) -> Result<()> {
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
