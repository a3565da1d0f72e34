//! The sweep's outputs: one CSV row per run, a table per group of runs (CSV and Markdown) with the
//! level at which each series first diverges, and plots of each figure against the x axis.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use plotters::prelude::*;

use crate::config::{OffTolerance, SweepFile};
use crate::matrix::{Case, Place};
use crate::run::{CellResult, Status};

/// Mean and worst of one figure over the runs of a group that did not fail or diverge.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Stat {
    pub mean: f64,
    pub max: f64,
    pub n: usize,
}

fn stat(xs: impl Iterator<Item = f64>) -> Stat {
    let v: Vec<f64> = xs.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return Stat { mean: f64::NAN, max: f64::NAN, n: 0 };
    }
    Stat { mean: v.iter().sum::<f64>() / v.len() as f64, max: v.iter().copied().fold(f64::MIN, f64::max), n: v.len() }
}

/// The runs of one combination of axis values, over uncertainty cases and seeds.
#[derive(Debug, Clone)]
pub struct Group {
    pub values: Vec<usize>,
    pub runs: usize,
    pub diverged: usize,
    pub failed: usize,
    pub rms: Stat,
    pub ss: Stat,
    pub chattering: Stat,
    pub saturation: Stat,
    pub miss_share: Stat,
    /// Each run that did not diverge or fail: every axis's final error, for the `off` count.
    pub ends: Vec<BTreeMap<String, f64>>,
}

/// The axes of a run that end farther from their reference than `tolerance` allows, in the
/// plant's order.
pub fn off_axes(tolerance: &OffTolerance, ends: &BTreeMap<String, f64>) -> Vec<&'static str> {
    AXES.into_iter().filter(|a| ends.get(*a).is_some_and(|e| e.abs() > tolerance.of(a))).collect()
}

/// The plant's axes, in the order columns list them.
const AXES: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];

/// Runs of a group ending off (see [`off_axes`]), and the axes that were off in any of them.
fn off_runs(tolerance: &OffTolerance, g: &Group) -> (usize, Vec<&'static str>) {
    let mut axes = std::collections::BTreeSet::new();
    let mut runs = 0;
    for e in &g.ends {
        let off = off_axes(tolerance, e);
        runs += usize::from(!off.is_empty());
        axes.extend(off);
    }
    (runs, AXES.into_iter().filter(|a| axes.contains(a)).collect())
}

impl Group {
    pub fn diverged_share(&self) -> f64 {
        self.diverged as f64 / self.runs.max(1) as f64
    }
}

/// The figures plotted: name, panel caption, y axis with its unit (`{axis}` and `{unit}`: the
/// tracked axis and its unit), and the factor from the figure to the y axis.
pub const FIGURES: [(&str, &str, &str, f64); 6] = [
    ("rms", "tracking RMS error of {axis}", "RMS error ({unit})", 1.0),
    ("ss", "|steady-state error| of {axis}", "|final error| ({unit})", 1.0),
    ("chattering", "chattering: rotor command change", "RMS change per sample (rpm)", 1.0),
    ("saturation", "rotor saturation", "share of the run at a bound (%)", 100.0),
    ("misses", "deadline misses", "share of loop cycles missed (%)", 100.0),
    ("diverged", "runs diverged", "share of the runs (%)", 100.0),
];

/// The unit of the tracked axis's errors.
fn track_unit(track: &str) -> &'static str {
    if ["x", "y", "z"].contains(&track) { "m" } else { "rad" }
}

/// For each curve, the earlier curve it lies on (every point within a thousandth of the panel's
/// y range of that curve's, at the same x), if any: drawn on top of each other, the legend says so.
fn overlaps(curves: &[Vec<(f64, f64)>], y_span: f64) -> Vec<Option<usize>> {
    let tol = 1e-3 * y_span.abs().max(1e-12);
    let same = |a: &[(f64, f64)], b: &[(f64, f64)]| {
        !a.is_empty() && a.len() == b.len() && a.iter().zip(b).all(|(p, q)| p.0 == q.0 && (p.1 - q.1).abs() <= tol)
    };
    (0..curves.len()).map(|i| (0..i).find(|j| same(&curves[i], &curves[*j]))).collect()
}

fn figure(g: &Group, name: &str) -> f64 {
    match name {
        "rms" => g.rms.mean,
        "ss" => g.ss.mean,
        "chattering" => g.chattering.mean,
        "saturation" => g.saturation.mean,
        "misses" => g.miss_share.mean,
        _ => g.diverged_share(),
    }
}

/// Groups results by axis values (cell order kept).
pub fn groups(cells: &[Place], results: &[CellResult]) -> Vec<Group> {
    let mut by: BTreeMap<Vec<usize>, Vec<&CellResult>> = BTreeMap::new();
    for (c, r) in cells.iter().zip(results) {
        by.entry(c.values.clone()).or_default().push(r);
    }
    by.into_iter()
        .map(|(values, rs)| {
            // Tracking figures of a run that diverged only say how it blew up: left out.
            let ok = || rs.iter().filter(|r| r.status == Status::Ok);
            Group {
                values,
                runs: rs.len(),
                diverged: rs.iter().filter(|r| r.status == Status::Diverged).count(),
                failed: rs.iter().filter(|r| r.status == Status::Failed).count(),
                rms: stat(ok().map(|r| r.rms_error)),
                ss: stat(ok().map(|r| r.steady_state_error)),
                chattering: stat(ok().map(|r| r.chattering_rpm)),
                saturation: stat(ok().map(|r| r.saturation_share)),
                miss_share: stat(
                    rs.iter()
                        .filter(|r| matches!(r.status, Status::Ok | Status::Diverged))
                        .map(|r| r.deadline_miss_share),
                ),
                ends: ok().map(|r| r.axes.iter().map(|(a, e)| (a.clone(), e.final_error)).collect()).collect(),
            }
        })
        .collect()
}

fn level(f: &SweepFile, axis: usize, value: usize) -> f64 {
    f.axis[axis].values[value].level.unwrap_or(value as f64)
}

fn csv_err(e: csv::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// `runs.csv`: every run, one row.
pub fn write_runs_csv(
    f: &SweepFile,
    cells: &[Place],
    cases: &[Case],
    results: &[CellResult],
    path: &Path,
) -> Result<()> {
    // Written whole (beside, then renamed): a full disk leaves the old file, never half a new one.
    let mut w = csv::Writer::from_writer(vec![]);
    let mut head: Vec<String> = vec!["run".into()];
    for a in &f.axis {
        head.push(a.name.clone());
        head.push(format!("{}_level", a.name));
    }
    head.extend(
        [
            "uncertainty",
            "seed",
            "status",
            "diverged_at_s",
            "rms_error",
            "steady_state_error",
            "chattering_rpm",
            "saturation_share",
            "deadline_misses",
            "deadline_miss_share",
            "dropped_cycles",
            "wall_s",
            "verdicts_failed",
            "error",
        ]
        .map(String::from),
    );
    // Every axis any run has, each error in its unit.
    let axes: Vec<&str> = AXES.into_iter().filter(|a| results.iter().any(|r| r.axes.contains_key(*a))).collect();
    for a in &axes {
        let unit = rig_metrics::axis_unit(a);
        head.push(format!("{a}_final_error_{unit}"));
        head.push(format!("{a}_rms_error_{unit}"));
    }
    head.push("off_axes".into());
    w.write_record(&head).map_err(csv_err)?;
    for (c, r) in cells.iter().zip(results) {
        let mut row = vec![c.index.to_string()];
        for (ai, vi) in c.values.iter().enumerate() {
            row.push(f.axis[ai].values[*vi].name.clone());
            row.push(level(f, ai, *vi).to_string());
        }
        let status = serde_json::to_value(r.status).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default();
        row.extend([
            cases[c.uncertainty].name.clone(),
            c.seed.to_string(),
            status,
            r.diverged_at_s.map(|t| t.to_string()).unwrap_or_default(),
            r.rms_error.to_string(),
            r.steady_state_error.to_string(),
            r.chattering_rpm.to_string(),
            r.saturation_share.to_string(),
            r.deadline_misses.to_string(),
            r.deadline_miss_share.to_string(),
            r.dropped_cycles.to_string(),
            format!("{:.4}", r.wall_s),
            r.failed_verdicts().join("; "),
            r.error.clone().unwrap_or_default(),
        ]);
        for a in &axes {
            let end = r.axes.get(*a);
            row.push(end.map_or(String::new(), |e| e.final_error.to_string()));
            row.push(end.map_or(String::new(), |e| e.rms_error.to_string()));
        }
        let ends: BTreeMap<String, f64> = r.axes.iter().map(|(a, e)| (a.clone(), e.final_error)).collect();
        let off = if r.status == Status::Ok { off_axes(&f.off_tolerance, &ends) } else { vec![] };
        row.push(off.join("; "));
        w.write_record(&row).map_err(csv_err)?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("cannot encode {}: {}", path.display(), e.error()))?;
    rig_contract::files::replace_file(path, &bytes).with_context(|| format!("cannot write {}", path.display()))
}

fn g3(x: f64) -> String {
    if x.is_nan() {
        "-".into()
    } else if x == 0.0 {
        "0".into()
    } else if x.abs() >= 1000.0 || x.abs() < 0.001 {
        format!("{x:.2e}")
    } else {
        format!("{x:.4}")
    }
}

/// Decimals that tell a panel's ticks over `span` apart.
fn decimals(span: f64) -> usize {
    if span.is_finite() && span > 0.0 { (1.0 - span.log10().floor()).clamp(0.0, 6.0) as usize } else { 1 }
}

fn percent(x: f64) -> String {
    if x.is_nan() { "-".into() } else { format!("{:.2} %", 100.0 * x) }
}

/// `table.csv` and the Markdown table (returned, and written to `table.md`).
pub fn write_tables(f: &SweepFile, groups: &[Group], runs_per_group: usize, dir: &Path) -> Result<String> {
    let (csv, md) = tables(f, groups, runs_per_group)?;
    for (name, bytes) in [("table.csv", csv.as_slice()), ("table.md", md.as_bytes())] {
        let p = dir.join(name);
        rig_contract::files::replace_file(&p, bytes).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(md)
}

/// The text of `table.csv` and of `table.md`.
pub fn tables(f: &SweepFile, groups: &[Group], runs_per_group: usize) -> Result<(Vec<u8>, String)> {
    let mut w = csv::Writer::from_writer(vec![]);
    let mut head: Vec<String> = f.axis.iter().map(|a| a.name.clone()).collect();
    let cols = [
        "runs",
        "diverged",
        "failed",
        "rms_mean",
        "rms_max",
        "ss_mean",
        "ss_max",
        "chattering_mean",
        "saturation_mean",
        "deadline_miss_share_mean",
        "off",
        "off_axes",
    ];
    head.extend(cols.map(String::from));
    w.write_record(&head).map_err(csv_err)?;
    let mut md = String::new();
    let _ = writeln!(md, "# Sweep `{}`\n", f.name);
    if !f.description.is_empty() {
        let _ = writeln!(md, "{}\n", f.description);
    }
    let tol = &f.off_tolerance;
    let unit = rig_metrics::axis_unit(&f.track);
    let _ = writeln!(
        md,
        "Mode `{}`; runs per row: {runs_per_group} (uncertainty cases x seeds). Tracking figures are means \
         (and worst) over the runs that did not diverge; `{}` is the tracked axis ({unit}). A run is off when \
         any axis ends farther from its reference than {} m (x, y, z) or {} rad (roll, pitch, yaw) \
         (`off_tolerance`); the off column names the axes.\n",
        f.mode.name(),
        f.track,
        tol.position_m,
        tol.attitude_rad
    );
    let names: Vec<&str> = f.axis.iter().map(|a| a.name.as_str()).collect();
    let _ = writeln!(
        md,
        "| {} | diverged | off | RMS error, {unit} (worst) | \\|ss error\\|, {unit} (worst) | chattering RPM | saturation | deadline misses |",
        names.join(" | ")
    );
    let _ = writeln!(md, "|{}", "---|".repeat(names.len() + 7));
    for g in groups {
        let labels: Vec<String> = g.values.iter().enumerate().map(|(a, v)| f.axis[a].values[*v].name.clone()).collect();
        let mut row = labels.clone();
        row.extend([
            g.runs.to_string(),
            g.diverged.to_string(),
            g.failed.to_string(),
            g.rms.mean.to_string(),
            g.rms.max.to_string(),
            g.ss.mean.to_string(),
            g.ss.max.to_string(),
            g.chattering.mean.to_string(),
            g.saturation.mean.to_string(),
            g.miss_share.mean.to_string(),
        ]);
        let (off, off_names) = off_runs(tol, g);
        row.extend([off.to_string(), off_names.join("; ")]);
        w.write_record(&row).map_err(csv_err)?;
        let failed = if g.failed > 0 { format!(" ({} failed)", g.failed) } else { String::new() };
        let off_cell =
            if off == 0 { format!("0/{}", g.runs) } else { format!("**{off}/{}** ({})", g.runs, off_names.join(", ")) };
        let _ = writeln!(
            md,
            "| {} | {}/{}{failed} | {off_cell} | {} ({}) | {} ({}) | {} | {} | {} |",
            labels.join(" | "),
            g.diverged,
            g.runs,
            g3(g.rms.mean),
            g3(g.rms.max),
            g3(g.ss.mean),
            g3(g.ss.max),
            g3(g.chattering.mean),
            percent(g.saturation.mean),
            percent(g.miss_share.mean)
        );
    }
    let csv = w.into_inner().map_err(|e| anyhow::anyhow!("cannot write table.csv: {}", e.error()))?;
    md.push_str(&first_divergence(f, groups));
    Ok((csv, md))
}

/// The facets of the plots: every combination of the axes that are neither x nor series.
fn facet_of(f: &SweepFile, g: &Group) -> Vec<usize> {
    let (x, series) = f.plot_axes();
    g.values.iter().enumerate().filter(|(a, _)| Some(*a) != x && Some(*a) != series).map(|(_, v)| *v).collect()
}

fn facet_name(f: &SweepFile, g: &Group) -> String {
    let (x, series) = f.plot_axes();
    let parts: Vec<String> = g
        .values
        .iter()
        .enumerate()
        .filter(|(a, _)| Some(*a) != x && Some(*a) != series)
        .map(|(a, v)| format!("{}={}", f.axis[a].name, f.axis[a].values[*v].name))
        .collect();
    parts.join(", ")
}

/// For each series (and facet): the lowest x level at which a run diverged.
fn first_divergence(f: &SweepFile, groups: &[Group]) -> String {
    let (Some(x), Some(series)) = f.plot_axes() else { return String::new() };
    let mut md = format!(
        "\n## Where each {} first diverges (lowest `{}` level with a diverged run)\n\n",
        f.axis[series].name, f.axis[x].name
    );
    // (facet, series value) -> the lowest diverged x level and its name.
    type Key = (Vec<usize>, usize);
    let mut rows: BTreeMap<Key, Option<(f64, String)>> = BTreeMap::new();
    for g in groups {
        let key = (facet_of(f, g), g.values[series]);
        let entry = rows.entry(key).or_insert(None);
        if g.diverged > 0 {
            let l = level(f, x, g.values[x]);
            if entry.as_ref().is_none_or(|(e, _)| l < *e) {
                *entry = Some((l, f.axis[x].values[g.values[x]].name.clone()));
            }
        }
    }
    let facets = f.axis.len() > 2;
    // The map: diverged runs over runs, series down, x across, one grid per facet.
    let mut by_facet: BTreeMap<Vec<usize>, Vec<&Group>> = BTreeMap::new();
    for g in groups {
        by_facet.entry(facet_of(f, g)).or_default().push(g);
    }
    for gs in by_facet.values() {
        if facets {
            let _ = writeln!(md, "{}:\n", facet_name(f, gs[0]));
        }
        let xs = &f.axis[x].values;
        let head: Vec<&str> = xs.iter().map(|v| v.name.as_str()).collect();
        let _ = writeln!(md, "| {} \\ {} | {} |", f.axis[series].name, f.axis[x].name, head.join(" | "));
        let _ = writeln!(md, "|---|{}", "---|".repeat(xs.len()));
        for (si, sv) in f.axis[series].values.iter().enumerate() {
            let cells: Vec<String> = (0..xs.len())
                .map(|xi| {
                    gs.iter().find(|g| g.values[series] == si && g.values[x] == xi).map_or("".into(), |g| {
                        if g.diverged == 0 { "ok".into() } else { format!("**{}/{}**", g.diverged, g.runs) }
                    })
                })
                .collect();
            let _ = writeln!(md, "| {} | {} |", sv.name, cells.join(" | "));
        }
        md.push('\n');
    }
    let _ = writeln!(md, "| {}{} | first diverges at |", if facets { "facet | " } else { "" }, f.axis[series].name);
    let _ = writeln!(md, "|{}---|", if facets { "---|---|" } else { "---|" });
    for ((facet, s), first) in rows {
        let g = groups.iter().find(|g| facet_of(f, g) == facet && g.values[series] == s).expect("a group");
        let at = first.map_or("never (within the sweep)".to_string(), |(l, n)| format!("{n} (level {l})"));
        let fc = if facets { format!("{} | ", facet_name(f, g)) } else { String::new() };
        let _ = writeln!(md, "| {fc}{} | {at} |", f.axis[series].values[s].name);
    }
    md
}

/// One PNG per facet: each figure against the x axis's level, one curve per series value.
pub fn write_plots(f: &SweepFile, groups: &[Group], dir: &Path) -> Result<Vec<std::path::PathBuf>> {
    let (Some(x), series) = f.plot_axes() else { return Ok(vec![]) };
    rig_analysis::plots::fonts();
    let mut facets: BTreeMap<Vec<usize>, Vec<&Group>> = BTreeMap::new();
    for g in groups {
        facets.entry(facet_of(f, g)).or_default().push(g);
    }
    let mut written = vec![];
    for (i, (_, gs)) in facets.iter().enumerate() {
        let title = facet_name(f, gs[0]);
        let file = dir.join(if facets.len() == 1 { "sweep.png".to_string() } else { format!("sweep-{i}.png") });
        let part = rig_contract::files::part_path(&file);
        draw(f, x, series, gs, &title, &part)
            .and_then(|()| Ok(rig_contract::files::commit(&part, &file)?))
            .inspect_err(|_| {
                let _ = std::fs::remove_file(&part);
            })
            .with_context(|| format!("cannot draw {}", file.display()))?;
        written.push(file);
    }
    Ok(written)
}

fn draw(f: &SweepFile, x: usize, series: Option<usize>, gs: &[&Group], title: &str, file: &Path) -> Result<()> {
    // The run's PNG writer (fast zlib, one filter): the default encoder took most of a sweep's
    // fixed cost at small runs.
    rig_analysis::plots::render_sized(file, (1500, 900), &|root| panels(f, x, series, gs, title, root))
}

fn panels(
    f: &SweepFile,
    x: usize,
    series: Option<usize>,
    gs: &[&Group],
    title: &str,
    root: &rig_analysis::plots::Root,
) -> Result<()> {
    let heading = format!("{}{}{}", f.name, if title.is_empty() { "" } else { ": " }, title);
    let root = root.titled(&heading, ("sans-serif", 22))?;
    let panels = root.split_evenly((2, 3));
    let levels: Vec<f64> = (0..f.axis[x].values.len()).map(|v| level(f, x, v)).collect();
    let (x0, x1) = levels.iter().fold((f64::MAX, f64::MIN), |(a, b), l| (a.min(*l), b.max(*l)));
    let pad = ((x1 - x0) * 0.05).max(0.05);
    let n_series = series.map_or(1, |s| f.axis[s].values.len());
    let unit = track_unit(&f.track);
    for (panel, (name, caption, y_desc, scale)) in panels.iter().zip(FIGURES) {
        let (names, curves): (Vec<String>, Vec<Vec<(f64, f64)>>) = (0..n_series)
            .map(|s| {
                let mut pts: Vec<(f64, f64)> = gs
                    .iter()
                    .filter(|g| series.is_none_or(|sa| g.values[sa] == s))
                    .map(|g| (level(f, x, g.values[x]), scale * figure(g, name)))
                    .filter(|(_, y)| y.is_finite())
                    .collect();
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                (series.map_or(String::new(), |sa| f.axis[sa].values[s].name.clone()), pts)
            })
            .unzip();
        let ys = curves.iter().flat_map(|p| p.iter().map(|(_, y)| *y));
        let (y0, y1) = ys.fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(y), b.max(y)));
        // A flat figure (all zero: no misses) gets a range of its own scale, so its ticks differ.
        let (y0, y1) = if y0 > y1 { (0.0, 1.0) } else { (y0.min(0.0), if y1 > y0 { y1 * 1.08 } else { y0 + 1.0 }) };
        let on = overlaps(&curves, y1 - y0);
        let yd = decimals(y1 - y0);
        let mut chart = ChartBuilder::on(panel)
            .caption(caption.replace("{axis}", &f.track), ("sans-serif", 17))
            .margin(8)
            .x_label_area_size(40)
            .y_label_area_size(74)
            .build_cartesian_2d(x0 - pad..x1 + pad, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(format!("{} (level set in the sweep file)", f.axis[x].name))
            .y_desc(y_desc.replace("{unit}", unit))
            .x_labels(levels.len().min(10))
            .y_label_formatter(&|v| format!("{v:.yd$}"))
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .draw()?;
        let n = curves.len();
        for (i, pts) in curves.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            // Earlier curves carry larger markers and later ones are drawn over them, so curves
            // that coincide stay visible as rings of their colours.
            let r = 3 + 2 * (n - 1 - i).min(4) as i32;
            let label = match on[i] {
                Some(j) => format!("{} (on {}: same values)", names[i], names[j]),
                None => names[i].clone(),
            };
            chart.draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))?.label(label).legend(
                move |(lx, ly)| {
                    EmptyElement::at((lx, ly))
                        + PathElement::new(vec![(0, 0), (22, 0)], color.stroke_width(2))
                        + Circle::new((11, 0), r, color.stroke_width(2))
                },
            );
            chart.draw_series(pts.iter().map(|p| Circle::new(*p, r, color.stroke_width(2))))?;
        }
        if series.is_some() {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .draw()?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::AxisEnd;

    fn result(index: usize, status: Status, ends: &[(&str, f64)]) -> CellResult {
        CellResult {
            index,
            status,
            diverged_at_s: None,
            rms_error: 0.1,
            steady_state_error: 0.01,
            chattering_rpm: 1.0,
            saturation_share: 0.0,
            deadline_misses: 0,
            deadline_miss_share: 0.0,
            dropped_cycles: 0,
            wall_s: 0.5,
            error: None,
            checks: vec![],
            axes: ends.iter().map(|(a, e)| (a.to_string(), AxisEnd { final_error: *e, rms_error: 2.0 * e })).collect(),
        }
    }

    #[test]
    fn a_run_ending_off_in_any_axis_is_counted_off_and_the_table_names_the_axis() {
        // GIVEN one axis of two values, x tracked, and the default tolerances (0.05 m, 0.02 rad).
        let f: SweepFile = toml::from_str(
            "name = \"t\"\nbase = \"b.toml\"\n[[axis]]\nname = \"law\"\n[[axis.values]]\nname = \"a\"\n[[axis.values]]\nname = \"b\"\n",
        )
        .unwrap();
        let place = |index, value| Place { index, values: vec![value], uncertainty: 0, seed: 1 };
        let cells = [place(0, 0), place(1, 0), place(2, 1), place(3, 1)];
        let results = [
            // x on its reference but 1.77 m off in z: off, though the tracked axis is fine.
            result(0, Status::Ok, &[("x", 0.001), ("z", -1.77), ("pitch", 0.001)]),
            result(1, Status::Ok, &[("x", 0.001), ("z", 0.0), ("pitch", 0.03)]),
            result(2, Status::Ok, &[("x", 0.04), ("z", 0.0), ("pitch", -0.019)]),
            // A diverged run is counted diverged, not off.
            result(3, Status::Diverged, &[("x", 9.0), ("z", 9.0), ("pitch", 1.0)]),
        ];
        let groups = groups(&cells, &results);
        assert_eq!(off_runs(&f.off_tolerance, &groups[0]), (2, vec!["z", "pitch"]));
        assert_eq!(off_runs(&f.off_tolerance, &groups[1]), (0, vec![]));
        let (csv, md) = tables(&f, &groups, 2).unwrap();
        assert!(md.contains("| a | 0/2 | **2/2** (z, pitch) |") && md.contains("| b | 1/2 | 0/2 |"), "{md}");
        assert!(md.contains("0.05 m (x, y, z) or 0.02 rad"), "{md}");
        let csv = String::from_utf8(csv).unwrap();
        assert!(csv.lines().nth(1).unwrap().ends_with(",2,z; pitch"), "{csv}");
        // runs.csv: every axis's final and RMS error in its unit, and the axes off.
        let dir = std::env::temp_dir().join(format!("rig-sweep-off-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cases = [crate::matrix::Case { name: "base".into(), plant: None }];
        write_runs_csv(&f, &cells, &cases, &results, &dir.join("runs.csv")).unwrap();
        let runs = std::fs::read_to_string(dir.join("runs.csv")).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        let head = runs.lines().next().unwrap();
        assert!(
            head.ends_with("x_final_error_m,x_rms_error_m,z_final_error_m,z_rms_error_m,pitch_final_error_rad,pitch_rms_error_rad,off_axes"),
            "{head}"
        );
        assert!(runs.lines().nth(1).unwrap().ends_with(",0.001,0.002,-1.77,-3.54,0.001,0.002,z"), "{runs}");
        assert!(runs.lines().nth(4).unwrap().ends_with(",1,2,"), "{runs}");
    }

    #[test]
    fn curves_on_top_of_each_other_are_found_and_distinct_ones_are_not() {
        let a = vec![(0.0, 1.0), (1.0, 2.0)];
        let near = vec![(0.0, 1.0 + 1e-6), (1.0, 2.0)];
        let apart = vec![(0.0, 1.0), (1.0, 2.5)];
        let short = vec![(0.0, 1.0)];
        assert_eq!(
            overlaps(&[a, near, apart.clone(), short, apart, vec![]], 2.0),
            [None, Some(0), None, None, Some(2), None]
        );
    }

    #[test]
    fn every_figure_has_a_unit_and_errors_take_the_tracked_axis_unit() {
        for (name, _, y_desc, _) in FIGURES {
            assert!(y_desc.ends_with(')') && y_desc.contains(" ("), "{name}: {y_desc}");
        }
        assert_eq!((track_unit("z"), track_unit("pitch")), ("m", "rad"));
        let ticks: Vec<String> = (0..=10).map(|k| format!("{:.d$}", 0.01 * k as f64, d = decimals(0.1))).collect();
        assert_eq!(ticks.iter().collect::<std::collections::BTreeSet<_>>().len(), 11, "{ticks:?}");
    }
}
