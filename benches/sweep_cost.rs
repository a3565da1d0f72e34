//! `cargo bench --bench sweep_cost`: what a sweep's run costs apart from its flight, at the
//! default scenario's 0.1 ms plant step and at 1 ms: expansion (the cell's scenario made and
//! validated), set-up (the simulation and the summary's builder), the flight with the summary
//! recording and without it (the difference is the metrics' share of the flight), the summary's
//! end, the verdicts, the cell's file and its row of runs.csv, per run, single-threaded; and what
//! a sweep pays once (the tables and the plots), shared by its runs. Seven blocks, both steps in
//! each, so the shares compare figures measured together on a machine whose speed drifts; medians
//! and ranges over the blocks. Prints figures; asserts nothing.

use std::path::PathBuf;
use std::time::Instant;

use rig_contract::sink::MessageSink;
use rig_metrics::SummaryBuilder;
use rig_sim::Simulation;
use rig_sweep::{SweepFile, matrix, report, run};

/// Runs per step size.
const RUNS: usize = 24;

struct Nothing;
impl MessageSink for Nothing {}

/// Blocks: each measures both steps.
const BLOCKS: usize = 7;

/// The shipped `thesis-under-noise` sweep's size: the per-sweep costs shared by its runs.
const SHIPPED_RUNS: f64 = 180.0;

fn median_range(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[0], v[v.len() - 1])
}

/// One block of one step.
#[derive(Clone)]
struct Block {
    /// The parts, ms per run (the per-sweep ones per sweep).
    parts: Vec<(&'static str, f64)>,
    /// run::fly's own wall time, ms per run.
    fly: f64,
    /// The whole `rig sweep FILE --jobs 1` command's wall time, ms per run.
    command: f64,
}

impl Block {
    fn flight(&self) -> f64 {
        self.parts.iter().find(|(n, _)| *n == "flight, plant and laws").map_or(0.0, |x| x.1)
    }
}

fn block(dir: &std::path::Path, file: &std::path::Path, f: &SweepFile) -> Block {
    let t = Instant::now();
    let cells = matrix::expand(f, file).expect("its cells");
    let n = cells.len() as f64;
    let expand = t.elapsed().as_secs_f64() / n;
    let (mut setup, mut flight, mut bare, mut finish, mut verdicts) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let mut results = vec![];
    for c in &cells {
        let t = Instant::now();
        let mut summary = SummaryBuilder::new(&c.scenario);
        let mut sim = Simulation::new(&c.scenario);
        setup += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let outcome = sim.run(&mut summary);
        flight += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let s = summary.finish(&outcome.into());
        finish += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let checks = rig_metrics::verdict::evaluate(&s, &c.scenario.verdicts);
        verdicts += t.elapsed().as_secs_f64();
        std::hint::black_box(checks);
        // The same flight into no sink: the plant, sensors and laws alone.
        let mut sim = Simulation::new(&c.scenario);
        let t = Instant::now();
        std::hint::black_box(sim.run(&mut Nothing));
        bare += t.elapsed().as_secs_f64();
        results.push(run::fly(c, f.mode, &f.track, dir));
    }
    let out = dir.join("out");
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).expect("an output folder");
    let t = Instant::now();
    let tomls: Vec<String> = cells.iter().map(|c| c.scenario.to_toml()).collect();
    rig_sweep::write_cells(&out, cells.iter().zip(&tomls).map(|(c, t)| (c.name.as_str(), t.as_bytes())))
        .expect("cells");
    let cell_files = t.elapsed().as_secs_f64() / n;
    let cases = matrix::cases(f);
    let places: Vec<matrix::Place> = cells.iter().map(matrix::Cell::place).collect();
    let t = Instant::now();
    report::write_runs_csv(f, &places, &cases, &results, &out.join("runs.csv")).expect("runs.csv");
    let rows = t.elapsed().as_secs_f64() / n;
    let t = Instant::now();
    let groups = report::groups(&places, &results);
    report::write_tables(f, &groups, cases.len() * f.seeds.list().len(), &out).expect("tables");
    let tables = t.elapsed().as_secs_f64();
    let t = Instant::now();
    std::hint::black_box(report::write_plots(f, &groups, &out).expect("plots"));
    let plots = t.elapsed().as_secs_f64();
    let whole = results.iter().map(|r| r.wall_s).sum::<f64>() / n;
    // What a user runs: the whole command, its process, files and plots included.
    let cmd_out = dir.join("command");
    let _ = std::fs::remove_dir_all(&cmd_out);
    let rig = std::env::var_os("RIG_BIN").map_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_rig")), PathBuf::from);
    let t = Instant::now();
    let status = std::process::Command::new(&rig)
        .args([
            "sweep".as_ref(),
            file.as_os_str(),
            "--jobs".as_ref(),
            "1".as_ref(),
            "--out".as_ref(),
            cmd_out.as_os_str(),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .expect("rig sweep starts");
    let command = t.elapsed().as_secs_f64() / n;
    assert!(status.success(), "rig sweep {} failed: {status}", file.display());
    let ms = 1e3;
    Block {
        parts: vec![
            ("expansion", expand * ms),
            ("set-up", setup / n * ms),
            ("flight, plant and laws", bare / n * ms),
            ("flight, the summary's recording", (flight - bare).max(0.0) / n * ms),
            ("summary end (metrics)", finish / n * ms),
            ("verdicts", verdicts / n * ms),
            ("cells/ file", cell_files * ms),
            ("runs.csv row", rows * ms),
            ("tables (per sweep)", tables * ms),
            ("plots (per sweep)", plots * ms),
        ],
        fly: whole * ms,
        command: command * ms,
    }
}

fn main() {
    let dir = std::env::temp_dir().join(format!("rig-bench-sweep-cost-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a temp folder");
    let base = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios").join("default.toml");
    let steps = [("0.1 ms", 100_000), ("1 ms", 1_000_000)];
    let files: Vec<(PathBuf, SweepFile)> = steps
        .iter()
        .map(|(label, step_ns)| {
            let file = dir.join(format!("cost-{step_ns}.toml"));
            let src = format!(
                "name = \"cost\"\nbase = \"{}\"\nseeds = {RUNS}\n[[axis]]\nname = \"step\"\n[[axis.values]]\nname = \"{label}\"\n\
                 [axis.values.set]\n\"plant.quadrotor.timing.step_ns\" = {step_ns}\n",
                base.display()
            );
            std::fs::write(&file, src).expect("the sweep file");
            let f = SweepFile::load(&file).expect("the sweep");
            (file, f)
        })
        .collect();
    // blocks[step][block]
    let mut blocks: Vec<Vec<Block>> = vec![vec![]; steps.len()];
    for _ in 0..BLOCKS {
        for (i, (file, f)) in files.iter().enumerate() {
            blocks[i].push(block(&dir, file, f));
        }
    }
    for ((label, _), bs) in steps.iter().zip(&blocks) {
        println!(
            "step {label}: {RUNS} runs of the default scenario a block, {BLOCKS} blocks; ms per run (per sweep where said), median [range]:"
        );
        let names: Vec<&str> = bs[0].parts.iter().map(|(n, _)| *n).collect();
        for (k, what) in names.iter().enumerate() {
            let (m, lo, hi) = median_range(bs.iter().map(|b| b.parts[k].1).collect());
            println!("  {what:34} {m:8.3} [{lo:.3}, {hi:.3}]");
        }
        // The share of a run's time that is not its flight, in each block: per-sweep costs
        // shared by this sweep's runs, and by the shipped sweep's 180.
        let share = |runs: f64| {
            median_range(
                bs.iter()
                    .map(|Block { parts, .. }| {
                        let (mut total, mut flight) = (0.0, 0.0);
                        for (name, v) in parts {
                            let v = if name.ends_with("(per sweep)") { v / runs } else { *v };
                            total += v;
                            if *name == "flight, plant and laws" {
                                flight = v;
                            }
                        }
                        100.0 * (total - flight) / total
                    })
                    .collect(),
            )
        };
        let (m, lo, hi) = share(RUNS as f64);
        let (m2, lo2, hi2) = share(SHIPPED_RUNS);
        let (w, wlo, whi) = median_range(bs.iter().map(|b| b.fly).collect());
        println!(
            "  everything but the plant and laws' flight: {m:.1} % [{lo:.1}, {hi:.1}] of a run in this {RUNS}-run sweep, \
             {m2:.1} % [{lo2:.1}, {hi2:.1}] in a {SHIPPED_RUNS}-run one; run::fly's own wall time {w:.3} ms [{wlo:.3}, {whi:.3}]"
        );
        // The whole command against the flights measured in the same block.
        let (c, clo, chi) = median_range(bs.iter().map(|b| b.command).collect());
        let (cs, cslo, cshi) = median_range(bs.iter().map(|b| 100.0 * (b.command - b.flight()) / b.command).collect());
        println!(
            "  whole `rig sweep --jobs 1` command: {c:.3} ms [{clo:.3}, {chi:.3}] per run; everything but the flight {cs:.1} % [{cslo:.1}, {cshi:.1}]"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
