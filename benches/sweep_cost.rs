//! `cargo bench --bench sweep_cost`: what a sim sweep's run costs apart from its flight, at the
//! default scenario's 0.1 ms plant step and at 1 ms: expansion (the cell's scenario made and
//! validated), set-up (the simulation and the summary's builder), the flight with the summary
//! recording and without it (the difference is the metrics' share of the flight), the summary's
//! end, the verdicts, and the files (cells/, runs.csv, tables, plots), per run, single-threaded.
//! Prints figures; asserts nothing.

use std::path::PathBuf;
use std::time::Instant;

use rig_contract::sink::MessageSink;
use rig_metrics::SummaryBuilder;
use rig_sim::Simulation;
use rig_sweep::{SweepFile, matrix, run};

/// Runs per step size.
const RUNS: usize = 24;

struct Nothing;
impl MessageSink for Nothing {}

fn main() {
    let dir = std::env::temp_dir().join(format!("rig-bench-sweep-cost-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a temp folder");
    let base = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios").join("default.toml");
    for (label, step_ns) in [("0.1 ms", 100_000), ("1 ms", 1_000_000)] {
        let file = dir.join(format!("cost-{step_ns}.toml"));
        let src = format!(
            "name = \"cost\"\nbase = \"{}\"\nseeds = {RUNS}\n[[axis]]\nname = \"step\"\n[[axis.values]]\nname = \"{label}\"\n\
             [axis.values.set]\n\"plant.quadrotor.timing.step_ns\" = {step_ns}\n",
            base.display()
        );
        std::fs::write(&file, src).expect("the sweep file");
        let f = SweepFile::load(&file).expect("the sweep");
        let t = Instant::now();
        let cells = matrix::expand(&f, &file).expect("its cells");
        let expand = t.elapsed().as_secs_f64() / cells.len() as f64;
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
            results.push(run::fly(c, f.mode, &f.track, &dir));
        }
        let out = dir.join(format!("out-{step_ns}"));
        std::fs::create_dir_all(&out).expect("an output folder");
        let t = Instant::now();
        let tomls: Vec<String> = cells.iter().map(|c| c.scenario.to_toml()).collect();
        rig_sweep::write_cells(&out, cells.iter().zip(&tomls).map(|(c, t)| (c.name.as_str(), t.as_bytes())))
            .expect("cells");
        let cell_files = t.elapsed().as_secs_f64() / cells.len() as f64;
        let places: Vec<matrix::Place> = cells.iter().map(matrix::Cell::place).collect();
        let t = Instant::now();
        rig_sweep::write_outputs(&out, &f, &matrix::cases(&f), &places, &results).expect("outputs");
        let outputs = t.elapsed().as_secs_f64() / cells.len() as f64;
        let n = cells.len() as f64;
        let whole: f64 = results.iter().map(|r| r.wall_s).sum::<f64>() / n;
        let parts = [
            ("expansion", expand),
            ("set-up", setup / n),
            ("flight, plant and laws", bare / n),
            ("flight, the summary's recording", (flight - bare).max(0.0) / n),
            ("summary end (metrics)", finish / n),
            ("verdicts", verdicts / n),
            ("cells/ file", cell_files),
            ("runs.csv, tables, plots", outputs),
        ];
        let total: f64 = parts.iter().map(|(_, s)| s).sum();
        println!("step {label}: {RUNS} runs of {} s; per run (ms), single-threaded:", cells[0].scenario.duration_s);
        for (what, s) in parts {
            println!("  {what:34} {:8.3} ms  {:5.1} %", s * 1e3, 100.0 * s / total);
        }
        println!(
            "  {:34} {:8.3} ms; everything but the plant and laws' flight: {:.1} % (run::fly's own wall time: {:.3} ms)",
            "sum",
            total * 1e3,
            100.0 * (total - bare / n) / total,
            whole * 1e3
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
