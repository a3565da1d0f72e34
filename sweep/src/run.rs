//! Flying the cells: in-process (`sim`, in parallel), or as rig runs (lockstep in parallel,
//! realtime one at a time), with a progress bar and an estimate of the time left.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use rig_metrics::{Summary, SummaryBuilder};
use rig_processes::launcher::{self, RunRequest};
use rig_sim::Simulation;
use rig_sim::schedule::{FaultSchedule, LoopId, Schedule};
use serde::{Deserialize, Serialize};

use crate::config::SweepMode;
use crate::matrix::Cell;

/// How a cell ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Ok,
    /// Past a divergence bound: the run stopped there.
    Diverged,
    /// The run could not be made (a process died, a setting was refused): see `error`.
    Failed,
    /// Stopped in flight by a second Ctrl-C: neither a result nor a failure of the run.
    Interrupted,
}

/// What one cell measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    pub index: usize,
    pub status: Status,
    pub diverged_at_s: Option<f64>,
    /// RMS tracking error of the tracked axis over the run (m or rad).
    pub rms_error: f64,
    /// `|reference - final value|` of the tracked axis.
    pub steady_state_error: f64,
    /// Mean over the rotors of the RMS first difference of the commanded speed, RPM per sample.
    pub chattering_rpm: f64,
    /// Share of the run with at least one rotor at a bound.
    pub saturation_share: f64,
    /// Attitude and position cycles that missed their deadline (sim: on the explicit schedule).
    pub deadline_misses: u64,
    /// Those over the loops' cycles.
    pub deadline_miss_share: f64,
    /// Cycles dropped or skipped by the faults.
    pub dropped_cycles: u64,
    pub wall_s: f64,
    pub error: Option<String>,
    /// The scenario's verdicts on this run.
    pub checks: Vec<rig_metrics::verdict::Check>,
    /// How every axis of the plant ended, by name (absent in older shard results).
    #[serde(default)]
    pub axes: BTreeMap<String, AxisEnd>,
}

/// How one axis ended, in its unit (m for x, y, z; rad for roll, pitch, yaw).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisEnd {
    /// `reference - final value` at the end.
    pub final_error: f64,
    /// RMS of `reference - value` over the run.
    pub rms_error: f64,
}

impl CellResult {
    /// Names of the verdicts that did not hold.
    pub fn failed_verdicts(&self) -> Vec<&str> {
        self.checks
            .iter()
            .filter(|c| c.outcome == rig_metrics::verdict::Outcome::Failed)
            .map(|c| c.name.as_str())
            .collect()
    }
}

fn from_summary(cell: &Cell, s: &Summary, track: &str, misses: (u64, u64, u64), wall_s: f64) -> CellResult {
    let index = cell.index;
    let axis = s.axes.get(track);
    let chat = &s.chattering.rotor_cmd_diff_rms_rpm;
    let (missed, cycles, dropped) = misses;
    CellResult {
        index,
        status: if s.divergence.is_some() { Status::Diverged } else { Status::Ok },
        diverged_at_s: s.divergence.as_ref().map(|d| d.at_s),
        rms_error: axis.map_or(f64::NAN, |a| a.rms_error),
        steady_state_error: axis.map_or(f64::NAN, |a| a.steady_state_error.abs()),
        chattering_rpm: if chat.is_empty() { 0.0 } else { chat.iter().sum::<f64>() / chat.len() as f64 },
        saturation_share: s.saturation.share,
        deadline_misses: missed,
        deadline_miss_share: if cycles == 0 { 0.0 } else { missed as f64 / cycles as f64 },
        dropped_cycles: dropped,
        wall_s,
        error: None,
        checks: rig_metrics::verdict::evaluate(s, &cell.scenario.verdicts),
        axes: s
            .axes
            .iter()
            .map(|(name, a)| (name.clone(), AxisEnd { final_error: a.steady_state_error, rms_error: a.rms_error }))
            .collect(),
    }
}

fn failed(index: usize, error: String, wall_s: f64) -> CellResult {
    CellResult {
        index,
        status: Status::Failed,
        diverged_at_s: None,
        rms_error: f64::NAN,
        steady_state_error: f64::NAN,
        chattering_rpm: f64::NAN,
        saturation_share: f64::NAN,
        deadline_misses: 0,
        deadline_miss_share: f64::NAN,
        dropped_cycles: 0,
        wall_s,
        error: Some(error),
        checks: vec![],
        axes: BTreeMap::new(),
    }
}

/// `(deadline misses, cycles, dropped or skipped)` of both loops on a fault schedule.
fn schedule_misses(sched: &FaultSchedule, s: &rig_contract::scenario::Scenario) -> (u64, u64, u64) {
    let (mut missed, mut dropped) = (0, 0);
    for id in [LoopId::Attitude, LoopId::Position] {
        if let Some(st) = sched.stats(id) {
            missed += st.deadline_misses;
            dropped += st.dropped + st.skipped;
        }
    }
    // Cycles of both loops, faulty or not (the same denominator as a rig run's).
    let t = s.timing();
    let cycles = t.duration_ns / t.attitude_period_ns + t.position_period_ns.map_or(0, |p| t.duration_ns / p);
    (missed, cycles, dropped)
}

/// Flies one cell. `runs_dir`: where rig runs put their folders (lockstep, realtime).
pub fn fly(cell: &Cell, mode: SweepMode, track: &str, runs_dir: &Path) -> CellResult {
    let started = Instant::now();
    match mode {
        SweepMode::Sim => {
            let mut summary = SummaryBuilder::new(&cell.scenario);
            let mut sim = Simulation::new(&cell.scenario);
            let outcome = sim.run(&mut summary);
            let s = summary.finish(&outcome.into());
            from_summary(
                cell,
                &s,
                track,
                schedule_misses(sim.schedule(), &cell.scenario),
                started.elapsed().as_secs_f64(),
            )
        }
        SweepMode::Lockstep | SweepMode::Realtime => {
            let req = RunRequest {
                scenario: cell.scenario.clone(),
                out_dir: runs_dir.join(&cell.name),
                json: None,
                run_id: None,
                process_bin: None,
                verbose: false,
                baseline_seconds: None,
                remote: None,
                live: None,
            };
            let wall = || started.elapsed().as_secs_f64();
            match launcher::run(&req) {
                Err(_) if launcher::stop_requested() => CellResult {
                    status: Status::Interrupted,
                    ..failed(cell.index, "stopped while starting by a second Ctrl-C".into(), wall())
                },
                Err(e) => failed(cell.index, format!("{e:#}"), wall()),
                Ok(r) if r.interrupted => CellResult {
                    status: Status::Interrupted,
                    ..failed(cell.index, "stopped in flight by a second Ctrl-C".into(), wall())
                },
                Ok(r) if !r.failures.is_empty() => failed(cell.index, r.failures.join("; "), wall()),
                Ok(r) => match r.summary {
                    None => failed(cell.index, "the run left no summary".into(), wall()),
                    Some(s) => {
                        let (mut missed, mut cycles, mut dropped) = (0, 0, 0);
                        if mode == SweepMode::Lockstep {
                            // Lockstep has no wall-clock deadlines: its misses are the schedule's,
                            // as in sim (the same schedule, flown by the processes).
                            let mut sched = FaultSchedule::new(&cell.scenario);
                            let t = cell.scenario.timing();
                            let mut out = vec![];
                            for k in 0..t.duration_ns / t.step_ns {
                                out.clear();
                                sched.releases(k, &mut out);
                            }
                            (missed, cycles, dropped) = schedule_misses(&sched, &cell.scenario);
                        } else if let Some(t) = &s.timing {
                            for role in ["attitude-ctl", "position-ctl"] {
                                if let Some(p) = t.processes.get(role) {
                                    missed += p.deadline_misses;
                                    cycles += p.cycles;
                                    dropped += p.injected.dropped_cycles + p.skipped;
                                }
                            }
                        }
                        from_summary(cell, &s, track, (missed, cycles, dropped), wall())
                    }
                },
            }
        }
    }
}

/// Flies every cell with up to `jobs` in flight, drawing progress on stderr. Results come back in
/// cell order; `stop` is polled between cells: once it holds, no cell starts and the cells in
/// flight finish (a rig run among them stops early only if the process is asked to stop itself:
/// a second Ctrl-C).
pub fn fly_all(
    cells: &[Cell],
    mode: SweepMode,
    jobs: usize,
    track: &str,
    runs_dir: &Path,
    stop: &(dyn Fn() -> bool + Sync),
) -> Vec<Option<CellResult>> {
    fly_all_with(cells, mode, jobs, track, runs_dir, stop, &|_| {})
}

/// [`fly_all`], calling `on_done` with each result as it comes (a shard counts its progress).
pub fn fly_all_with(
    cells: &[Cell],
    mode: SweepMode,
    jobs: usize,
    track: &str,
    runs_dir: &Path,
    stop: &(dyn Fn() -> bool + Sync),
    on_done: &(dyn Fn(&CellResult) + Sync),
) -> Vec<Option<CellResult>> {
    let bar = ProgressBar::new(cells.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {elapsed} elapsed, about {eta} left {msg}")
            .expect("a valid template"),
    );
    let plain = bar.is_hidden();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<CellResult>>> = Mutex::new(vec![None; cells.len()]);
    let started = Instant::now();
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| {
                loop {
                    if stop() {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(cell) = cells.get(i) else { break };
                    let r = fly(cell, mode, track, runs_dir);
                    if r.status == Status::Failed {
                        bar.println(format!("run {} failed: {}", cell.index, r.error.as_deref().unwrap_or("?")));
                    }
                    on_done(&r);
                    results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(r);
                    let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                    bar.inc(1);
                    // Without a terminal (CI logs), a line every tenth of the way.
                    let tenth = cells.len().div_ceil(10).max(1);
                    if plain && (n.is_multiple_of(tenth) || n == cells.len()) {
                        let el = started.elapsed().as_secs_f64();
                        let left = el / n as f64 * (cells.len() - n) as f64;
                        eprintln!("rig sweep: {n}/{} runs, {el:.1} s elapsed, about {left:.1} s left", cells.len());
                    }
                }
            });
        }
    });
    bar.finish_and_clear();
    results.into_inner().unwrap_or_else(|e| e.into_inner())
}
