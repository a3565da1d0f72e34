//! `rig sim`: the flight in this process on its explicit schedule, its log and its plots.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use rig_analysis::{plots, report};
use rig_contract::msg::Role;
use rig_contract::scenario::Scenario;
use rig_contract::sink::MessageSink;
use rig_metrics::{SummaryBuilder, Wall};
use rig_recorder::{McapSink, TimeBase};
use rig_sim::Simulation;
use rig_sim::schedule::LoopId;

use super::check::domain_checks;
use super::flags::SimArgs;
use super::folders::run_folder;
use super::{check_plugins, judge, load, print_layout, print_plots};
use crate::exit::{Ending, Exit};

/// `rig sim`: one flight, as fast as the CPU allows (or on a recorded run's schedule).
pub(super) fn sim(args: SimArgs) -> Result<Exit> {
    let (recorded, mut replay) = match &args.schedule_from {
        Some(p) => report::recorded_schedule(p).map(|(s, r)| (Some(s), Some(r)))?,
        None => (None, None),
    };
    let mut scenario = match &recorded {
        Some(s) if args.scenario.is_none() => s.clone(),
        _ => load(args.scenario.as_deref())?,
    };
    if let (Some(d), Some(r), Some(p)) = (args.duration, &recorded, &args.schedule_from)
        && d > r.duration_s
    {
        anyhow::bail!(
            "--duration {d}: the run recorded in {} lasted {} s; a replay cannot fly past its recorded schedule (give at most {})",
            p.display(),
            r.duration_s,
            r.duration_s
        );
    }
    if let Some(d) = args.duration {
        scenario.duration_s = d;
        let origin =
            args.scenario.as_ref().map_or("<built-in default scenario>".to_string(), |p| p.display().to_string());
        scenario = Scenario::from_toml(&scenario.to_toml(), &format!("{origin} (with --duration {d})"))?;
    }
    rig_sim::refuse_external(&scenario).map_err(|e| anyhow::anyhow!("{}: {e}", scenario.name))?;
    domain_checks(
        &scenario,
        &args.scenario.as_ref().map_or(scenario.name.clone(), |p| p.display().to_string()),
        args.common.strict,
        args.duration.is_some(),
    )?;
    if let Some(note) = rig_processes::noise::ignored_note(&scenario, "rig sim") {
        eprintln!("rig: note: {note}");
    }
    check_plugins(&scenario, &scenario.name.clone())?;
    // `--no-log --json FILE` writes nothing into a run folder: it gets none (unless --out names one).
    let (out_dir, json_path) = match &args.json {
        Some(j) if args.no_log && args.common.out.is_none() => (None, j.clone()),
        j => {
            let d = run_folder(args.common.out.as_deref(), args.common.force, &scenario.name)?;
            let p = j.clone().unwrap_or_else(|| d.join("summary.json"));
            (Some(d), p)
        }
    };

    let started = Instant::now();
    let mut builder = SummaryBuilder::new(&scenario);
    // With a log, the plots: drawn from what the flight hands them, instead of from the log read
    // back. They start once the summary is written and the log closed (their buffers, the log's
    // compressor and the summary's samples are never in memory at once: a peak that does not grow
    // with the flight's length, decision 0037).
    let (outcome, logged) = match out_dir.as_ref().filter(|_| !args.no_log) {
        None => (fly(&scenario, replay.take(), &mut builder), None),
        Some(out_dir) => {
            let path = out_dir.join("run.mcap");
            // Never through a link in its place (the folder was emptied of any earlier run).
            let file = rig_contract::files::create_new(&path)?;
            let drawer = plots::Drawer::start(out_dir.clone(), plots::RunSetup::of(&scenario))?;
            let (outcome, log, data) =
                fly_logged(&scenario, replay.take(), &mut builder, std::io::BufWriter::new(file))
                    .map_err(|e| log_write_error(e, &path))?;
            (outcome, Some((log, path, drawer, data, out_dir)))
        }
    };
    let replay_ended = outcome.schedule_ended.as_ref().map(|why| {
        format!(
            "replay: {why}: stopped at {:.3} s of {} s (the summary covers the recorded part only)",
            outcome.end_ns as f64 * 1e-9,
            scenario.duration_s
        )
    });
    let mut summary = builder.finish(&outcome.into());
    let elapsed = started.elapsed().as_secs_f64();
    summary.wall = Some(Wall { elapsed_s: elapsed, real_time_factor: summary.duration_s / elapsed.max(1e-12) });

    let json = serde_json::to_string_pretty(&summary).context("cannot encode the summary")? + "\n";
    let logged = match logged {
        Some((log, path, drawer, data, out_dir)) => {
            let layout = run_layout(&scenario, log.channels(), out_dir)?;
            let files = rig_recorder::RunFiles { scenario: &scenario.to_toml(), summary: &json, layout: &layout };
            log.finish_run(&files).map_err(|e| log_write_error(e, &path))?;
            drawer.begin(data);
            Some((path, drawer, out_dir))
        }
        None => None,
    };
    rig_contract::files::replace_file(&json_path, json.as_bytes())
        .with_context(|| format!("cannot write the summary to {}", json_path.display()))?;
    print!("{}", rig_metrics::render::render(&summary));
    if let Some(note) = &replay_ended {
        println!("{note}");
        eprintln!("rig: {note}");
    }
    let verdicts_failed = judge(&scenario, &summary, &args.verdicts)?;
    if let Some((p, drawer, out_dir)) = logged {
        println!("log: {}", p.display());
        print_layout(out_dir);
        print_plots(drawer.finish());
    }
    println!("summary: {}", json_path.display());
    Ok(Exit::of(Ending { verdicts_failed, diverged: summary.divergence.is_some(), ..Ending::default() }))
}

/// The run's layout, written into its folder: for the channels the log has.
fn run_layout(scenario: &Scenario, channels: &[(String, String)], out_dir: &Path) -> Result<String> {
    let text = serde_json::to_string_pretty(&rig_analysis::layout::for_run(scenario, channels))? + "\n";
    let path = out_dir.join(rig_analysis::layout::LAYOUT_FILE);
    rig_contract::files::replace_file(&path, text.as_bytes())
        .with_context(|| format!("cannot write the layout {}", path.display()))?;
    Ok(text)
}

/// Flies with a log written to `w`: the same channels and schemas as a rig run, on sim time from
/// now; returns the plots' data with the log, which is left open for the run's
/// files ([`McapSink::finish_run`]). The first write that failed is the error (not a later write
/// the writer then refused).
fn fly_logged<W: std::io::Write + Send + 'static>(
    scenario: &Scenario,
    schedule: Option<report::Replay>,
    builder: &mut SummaryBuilder,
    w: W,
) -> Result<(rig_sim::Outcome, McapSink<W>, plots::PlotData), rig_recorder::RecordError> {
    let start_utc_ns =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    // The MCAP framing and zstd in a thread beside the flight (the messages' own encoding stays
    // here): most of a logged run's time was those two after each message.
    let mut log = McapSink::with_writer_thread(w, TimeBase::Sim { start_utc_ns })?
        .with_scene(rig_recorder::scene::Scene::for_scenario(scenario))
        .with_log(&scenario.log);
    log.metadata(report::RUN_METADATA, report::run_metadata(scenario, "sim", "sim"))?;
    log.metadata(report::NOISE_METADATA, report::noise_metadata(scenario))?;
    // The run's log panel says what flew, as a rig run's events do.
    log.log(2, &format!("rig sim: scenario `{}`, {} s", scenario.name, scenario.duration_s))?;
    let mut data = plots::PlotData::default();
    let taken = &mut rig_contract::sink::Tee(builder, &mut data);
    let outcome = fly(scenario, schedule, &mut rig_contract::sink::Tee(taken, &mut log));
    if let Some(e) = log.take_error() {
        return Err(e);
    }
    if let Some(d) = &outcome.divergence {
        let h = rig_contract::msg::Header { seq: 0, sim_time_ns: d.at_ns, mono_time_ns: 0 };
        log.run_event(&rig_contract::msg::RunEvent::new(
            h,
            Role::Plant,
            rig_contract::msg::event_kind::DIVERGED,
            3,
            &d.reason,
        ));
    }
    log.metadata(report::END_METADATA, report::end_metadata(&outcome.clone().into()))?;
    Ok((outcome, log, data))
}

/// A failed write of the log at `path`, naming it, and saying so plainly when the disk is full.
fn log_write_error(e: rig_recorder::RecordError, path: &Path) -> anyhow::Error {
    let full = std::iter::successors(Some(&e as &dyn std::error::Error), |e| e.source())
        .filter_map(|e| e.downcast_ref::<std::io::Error>())
        .any(|io| io.kind() == std::io::ErrorKind::StorageFull);
    let what = if full {
        format!(
            "cannot write the log {}: the disk is full (ENOSPC); free space or choose another --out (the summary is not written either)",
            path.display()
        )
    } else {
        format!("cannot write the log {}", path.display())
    };
    anyhow::Error::new(e).context(what)
}

/// Flies on the scenario's periodic schedule, or on a recorded one.
fn fly(
    s: &Scenario,
    schedule: Option<report::Replay>,
    sink: &mut dyn rig_contract::sink::MessageSink,
) -> rig_sim::Outcome {
    match schedule {
        Some(r) => Simulation::with_schedule(s, r).run(sink),
        None => {
            let mut sim = Simulation::new(s);
            let outcome = sim.run(sink);
            for (name, id) in [("position", LoopId::Position), ("attitude", LoopId::Attitude)] {
                if let Some(st) = sim.schedule().stats(id) {
                    eprintln!(
                        "injected into the {name} loop: {} of {} cycles dropped, {} skipped, {} stale, {} delayed; {} deadline misses",
                        st.dropped, st.cycles, st.skipped, st.stale, st.delayed, st.deadline_misses
                    );
                }
            }
            outcome
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::DEFAULT_SCENARIO;
    use super::*;

    /// A disk that fills after `room` bytes.
    struct FullAfter {
        room: usize,
    }

    impl std::io::Write for FullAfter {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if buf.len() > self.room {
                return Err(std::io::Error::from(std::io::ErrorKind::StorageFull));
            }
            self.room -= buf.len();
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// A disk with room for anything, counting what it was given.
    #[derive(Clone, Default)]
    struct Counting(std::sync::Arc<std::sync::atomic::AtomicUsize>);

    impl std::io::Write for Counting {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.fetch_add(buf.len(), std::sync::atomic::Ordering::Relaxed);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// The whole of `rig sim`'s logging, the run's files included.
    fn log_run<W: std::io::Write + Send + 'static>(s: &Scenario, w: W) -> Result<(), rig_recorder::RecordError> {
        let (_, log, _) = fly_logged(s, None, &mut SummaryBuilder::new(s), w)?;
        log.finish_run(&rig_recorder::RunFiles { scenario: &s.to_toml(), summary: "{}", layout: "{}" }).map(|_| ())
    }

    #[test]
    fn a_disk_that_fills_during_a_sim_names_enospc_and_the_log() {
        let s = Scenario::from_toml(&DEFAULT_SCENARIO.replace("duration_s = 10.0", "duration_s = 2.0"), "d").unwrap();
        // The whole log's size (it varies by a few bytes: host name, wall times), then room on
        // the disk at the header, in the first chunks, halfway and near the end.
        let whole = Counting::default();
        log_run(&s, whole.clone()).unwrap();
        let n = whole.0.load(std::sync::atomic::Ordering::Relaxed);
        for room in [0, 4096, n / 2, n * 9 / 10] {
            let e = log_run(&s, FullAfter { room }).expect_err("the disk is full");
            let text = format!("{:#}", log_write_error(e, Path::new("runs/x/run.mcap")));
            assert!(text.contains("runs/x/run.mcap") && text.contains("ENOSPC"), "{room}: {text}");
            assert!(!text.contains("attempted another write"), "{room}: {text}");
        }
    }
}
