//! `cargo bench --bench log_speed`: what a log costs a run, as the user runs it, figures only.
//! Whole commands of the built `rig` (the default scenario, each run in a folder of its own), in
//! alternating blocks so every kind sees the same machine:
//!
//! - `rig sim` against `rig sim --no-log` (target: <= 3.5x);
//! - `rig run --mode lockstep` (10 s) against the same run with `[rig] log = false` (target:
//!   <= 1.5x); the logged commands include drawing their plots, as a user waits for them;
//! - `rig report LOG` of a sim log (the summary and the plots from the log read back);
//!
//! and, in this process, the default set of plots alone from a flight's data (target: <= 0.25 s on
//! the machine's cores) and the recorder's encode + MCAP write on 100k `PlantState`s and
//! `RotorCommand`s, interleaved (target: >= 1,000,000 msg/s). Medians, ranges (min to max) and
//! the ratios. `BLOCKS` sets the number of alternating blocks (default 5); `RIG_BIN` measures
//! another build of `rig` (an older revision, for before-and-after figures).
//!
//! Last, the size of a realtime log (`rig run`, `REALTIME_S` seconds, default 10) per minute of
//! flight, as a user gets it (target: <= 15 MiB): the default log (every message, bit for bit)
//! and the reductions `[log]` offers (decision 0026), one run each; sizes, not times, so they
//! need no alternation.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use rig_analysis::plots;
use rig_contract::msg::*;
use rig_contract::scenario::Scenario;
use rig_contract::sink::MessageSink;
use rig_recorder::{McapSink, TimeBase};

const DEFAULT: &str = include_str!("../scenarios/default.toml");

/// Median, min and max of some wall times, s.
struct Spread {
    median: f64,
    min: f64,
    max: f64,
}

fn spread(mut xs: Vec<f64>) -> Spread {
    xs.sort_by(f64::total_cmp);
    Spread { median: xs[xs.len() / 2], min: xs[0], max: xs[xs.len() - 1] }
}

/// Runs one whole command; its wall time, s. A failed command stops the benchmark: its figure
/// would be meaningless.
fn timed(bin: &Path, args: &[&str]) -> f64 {
    let started = Instant::now();
    let out = Command::new(bin).args(args).stdout(Stdio::null()).stderr(Stdio::piped()).output();
    let wall = started.elapsed().as_secs_f64();
    match out {
        Ok(o) if o.status.success() => wall,
        Ok(o) => panic!("{} {} failed: {}", bin.display(), args.join(" "), String::from_utf8_lossy(&o.stderr)),
        Err(e) => panic!("cannot run {}: {e}", bin.display()),
    }
}

/// The default scenario, written to `dir` with `[rig] log` as given.
fn scenario_file(dir: &Path, log: bool) -> PathBuf {
    let mut s = Scenario::from_toml(DEFAULT, "default").expect("the default scenario");
    s.rig.log = log;
    let path = dir.join(format!("default-log-{log}.toml"));
    std::fs::write(&path, s.to_toml()).expect("a scenario file");
    path
}

/// The realtime logs measured: a name and the `[log]` table appended to the default scenario.
const REALTIME_LOGS: &[(&str, &str)] = &[
    ("default: every message, bit for bit", ""),
    ("[log] floats = \"f32\"", "[log]\nfloats = \"f32\"\n"),
    (
        "f32, 100 Hz but the loops' timing (jitter soak)",
        "[log]\nfloats = \"f32\"\nmax_rate_hz = 100\ntopic_max_rate_hz = { \"timing/plant\" = inf, \"timing/attitude-ctl\" = inf }\n",
    ),
    ("f32, every topic at 200 Hz (soak)", "[log]\nfloats = \"f32\"\nmax_rate_hz = 200\n"),
];

/// One realtime run of the default scenario with `log_table` appended: its log's MiB per
/// minute of flight, and the messages it holds per second.
fn realtime_log_size(bin: &Path, dir: &Path, i: usize, log_table: &str, seconds: f64) -> (f64, f64) {
    let scenario = dir.join(format!("realtime-{i}.toml"));
    std::fs::write(&scenario, format!("{DEFAULT}\n{log_table}")).expect("a scenario file");
    let out = dir.join(format!("realtime-{i}"));
    let duration = seconds.to_string();
    timed(bin, &["run", scenario.to_str().unwrap(), "--duration", &duration, "--out", out.to_str().unwrap()]);
    let log = out.join("run.mcap");
    let bytes = std::fs::metadata(&log).expect("the run's log").len() as f64;
    let read = rig_recorder::read::read(&std::fs::read(&log).unwrap()).expect("the log reads");
    (bytes / (1u64 << 20) as f64 * 60.0 / seconds, read.messages.len() as f64 / seconds)
}

/// The default set of plots drawn from a flight's data, s (the flight itself not counted).
fn plots_alone(dir: &Path) -> f64 {
    let s = Scenario::from_toml(DEFAULT, "default").expect("the default scenario");
    let mut data = plots::PlotData::default();
    rig_sim::Simulation::new(&s).run(&mut data);
    let started = Instant::now();
    let files = plots::draw(data, dir, &plots::RunSetup::of(&s)).expect("the plots");
    let wall = started.elapsed().as_secs_f64();
    assert!(files.len() >= 5, "{files:?}");
    wall
}

/// The recorder's encode + MCAP write (zstd chunks) of 100k messages, messages per second: in the
/// caller's thread (the recorder process) or with the writer thread `rig sim` uses.
fn encode_rate(in_thread: bool) -> f64 {
    let n = 100_000u64;
    let (out, time) = (Vec::with_capacity(64 << 20), TimeBase::Sim { start_utc_ns: 1_700_000_000_000_000_000 });
    let mut sink = if in_thread { McapSink::with_writer_thread(out, time) } else { McapSink::new(out, time) }.unwrap();
    let t = Instant::now();
    for i in 0..n / 2 {
        let h = Header { seq: i, sim_time_ns: i * 1_000_000, mono_time_ns: 0 };
        sink.plant_state(&PlantState {
            header: h,
            position_m: [i as f64 * 1e-3, 0.1, 10.0],
            attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        });
        sink.rotor_command(&RotorCommand { header: h, rotor_rpm: [6000.0 + i as f64 * 1e-3; 4], ..Default::default() });
    }
    let written = sink.messages_written();
    std::hint::black_box(sink.finish().unwrap());
    written as f64 / t.elapsed().as_secs_f64()
}

fn row(what: &str, s: &Spread) {
    println!("{what:<44} median {:>7.3} s  (min {:.3}, max {:.3})", s.median, s.min, s.max);
}

fn ratio(what: &str, r: &Spread, target: &str) {
    println!("{what:<44} median {:>5.2}  (min {:.2}, max {:.2} per block; target {target})", r.median, r.min, r.max);
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let bin = std::env::var_os("RIG_BIN").map_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_rig")), PathBuf::from);
    let blocks: usize = std::env::var("BLOCKS").ok().and_then(|b| b.parse().ok()).unwrap_or(5).max(1);
    let dir = std::env::temp_dir().join(format!("rig-bench-log-speed-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a temporary folder");
    let (logged, unlogged) = (scenario_file(&dir, true), scenario_file(&dir, false));
    let (logged, unlogged) = (logged.to_str().unwrap(), unlogged.to_str().unwrap());
    println!("rig: {} ({blocks} alternating blocks, {} cores)", bin.display(), rig_cores());

    let (mut sim, mut sim_no_log, mut lockstep, mut lockstep_no_log, mut report_log, mut plots) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    let (mut encode, mut encode_inline) = (vec![], vec![]);
    for b in 0..blocks {
        let out = |kind: &str| dir.join(format!("{kind}-{b}")).to_str().unwrap().to_string();
        sim_no_log.push(timed(&bin, &["sim", "--no-log", "--out", &out("sim-no-log")]));
        let sim_out = out("sim");
        sim.push(timed(&bin, &["sim", "--out", &sim_out]));
        lockstep_no_log.push(timed(&bin, &["run", unlogged, "--mode", "lockstep", "--out", &out("lockstep-no-log")]));
        lockstep.push(timed(&bin, &["run", logged, "--mode", "lockstep", "--out", &out("lockstep")]));
        let log = Path::new(&sim_out).join("run.mcap");
        report_log.push(timed(&bin, &["report", log.to_str().unwrap()]));
        let plots_dir = dir.join(format!("plots-{b}"));
        std::fs::create_dir_all(&plots_dir).expect("a plots folder");
        plots.push(plots_alone(&plots_dir));
        encode.push(encode_rate(true));
        encode_inline.push(encode_rate(false));
    }
    // Each block's ratio: the two commands ran back to back on the same machine.
    let per_block = |a: &[f64], b: &[f64]| spread(a.iter().zip(b).map(|(x, y)| x / y).collect());
    let (sim_ratio, lockstep_ratio) = (per_block(&sim, &sim_no_log), per_block(&lockstep, &lockstep_no_log));
    let (sim, sim_no_log) = (spread(sim), spread(sim_no_log));
    let (lockstep, lockstep_no_log) = (spread(lockstep), spread(lockstep_no_log));
    let (report_log, plots) = (spread(report_log), spread(plots));
    row("rig sim --no-log", &sim_no_log);
    row("rig sim (log, plots)", &sim);
    row("rig run --mode lockstep, [rig] log = false", &lockstep_no_log);
    row("rig run --mode lockstep (log, plots)", &lockstep);
    row("rig report LOG (sim log read back, plots)", &report_log);
    row("default plots alone, from a flight's data", &plots);
    for (what, e) in [
        ("encode + write, writer thread (rig sim)", &mut encode),
        ("encode + write, one thread (recorder)", &mut encode_inline),
    ] {
        e.sort_by(f64::total_cmp);
        println!(
            "{what:<44} median {:>9.0} msg/s  (min {:.0}, max {:.0}; 100k PlantState + RotorCommand)",
            e[e.len() / 2],
            e[0],
            e[e.len() - 1]
        );
    }
    ratio("ratio: rig sim / rig sim --no-log", &sim_ratio, "<= 3.5");
    ratio("ratio: lockstep logged / lockstep unlogged", &lockstep_ratio, "<= 1.5");
    println!("{:<44} {:>7.3} s  (target <= 0.25 s)", "plots alone", plots.median);
    println!("{:<44} {:>7.2} M msg/s  (target >= 1)", "encoder throughput (rig sim's)", encode[encode.len() / 2] / 1e6);
    let seconds: f64 = std::env::var("REALTIME_S").ok().and_then(|s| s.parse().ok()).unwrap_or(10.0);
    println!("realtime log of the default scenario, {seconds} s per run (target <= 15 MiB per minute of flight):");
    let mut full = None;
    for (i, (what, table)) in REALTIME_LOGS.iter().enumerate() {
        let (mib_per_min, msg_per_s) = realtime_log_size(&bin, &dir, i, table, seconds);
        let of_full = full.get_or_insert(mib_per_min);
        println!(
            "  {what:<42} {mib_per_min:>6.1} MiB/min  ({:>3.0} % of the default; {msg_per_s:>5.0} msg/s logged)",
            100.0 * mib_per_min / *of_full
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The cores this process may run on (the plots draw on as many).
fn rig_cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
