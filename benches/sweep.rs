//! `cargo bench --bench sweep`: sweep throughput in sim mode, runs per second, one job against one
//! per core, in alternating blocks on the shipped `thesis-under-noise` sweep (180 runs of 15 s).
//! Prints figures; asserts nothing.

use std::path::PathBuf;
use std::time::Instant;

use rig_sweep::{SweepFile, SweepMode, matrix, run};

const BLOCKS: usize = 3;

fn main() {
    let file = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("sweeps").join("thesis-under-noise.toml");
    let f = SweepFile::load(&file).expect("the shipped sweep");
    let cells = matrix::expand(&f, &file).expect("its cells");
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let sim_s: f64 = cells.iter().map(|c| c.scenario.duration_s).sum();
    println!("sweep `{}`: {} runs, {sim_s:.0} s of flight in all; {cores} cores", f.name, cells.len());
    let tmp = std::env::temp_dir().join(format!("rig-bench-sweep-{}", std::process::id()));
    let mut rates: Vec<(usize, f64)> = vec![];
    for block in 0..BLOCKS {
        for jobs in [1, cores] {
            let t = Instant::now();
            let r = run::fly_all(&cells, SweepMode::Sim, jobs, &f.track, &tmp, &|| false);
            let el = t.elapsed().as_secs_f64();
            assert!(r.iter().all(Option::is_some));
            let rate = cells.len() as f64 / el;
            println!("block {block}, {jobs} job(s): {el:.2} s, {rate:.1} runs/s, {:.0}x real time in all", sim_s / el);
            rates.push((jobs, rate));
        }
    }
    let median = |j: usize| {
        let mut v: Vec<f64> = rates.iter().filter(|(k, _)| *k == j).map(|(_, r)| *r).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (one, all) = (median(1), median(cores));
    println!(
        "median: 1 job {one:.1} runs/s, {cores} jobs {all:.1} runs/s ({:.0} s of flight per s); speed-up {:.2} on {cores} cores",
        all * sim_s / cells.len() as f64,
        all / one
    );
    let _ = std::fs::remove_dir_all(&tmp);
}
