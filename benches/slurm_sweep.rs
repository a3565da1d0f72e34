//! `cargo bench --bench slurm_sweep`: a sweep on this machine as one local `rig sweep --jobs 2`
//! against the same sweep as a Slurm job array through a one-node cluster on loopback (the tests'
//! own, `tests/slurm/cluster.rs`), in alternating blocks. Whole commands of the built `rig`;
//! figures only.
//!
//! Per block: the local sweep's wall time; the Slurm sweep's from `rig sweep --slurm` to its merge
//! job's end; each shard's start and end as its folder shows them (polled every 10 ms); the
//! scheduler's overhead per task (submit, or the previous task's end, to the next task's start)
//! and from the last shard's end to the merge's end, less the merge's own time (the same merge
//! run again by hand). `SWEEP` (default sweeps/thesis-under-noise.toml), `SHARDS` (default 4),
//! `BLOCKS` (default 3), `RIG_BIN` (default the build beside this bench).

#[path = "../tests/slurm/cluster.rs"]
#[allow(dead_code)]
mod cluster;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rig_sweep::slurm::{self, Jobs};

fn spread(mut xs: Vec<f64>) -> String {
    xs.sort_by(f64::total_cmp);
    format!("{:.2} (range {:.2} to {:.2})", xs[xs.len() / 2], xs[0], xs[xs.len() - 1])
}

fn run(bin: &Path, args: &[&str], env: &[(String, String)]) -> f64 {
    let t = Instant::now();
    let o = Command::new(bin).args(args).envs(env.iter().cloned()).stdout(Stdio::null()).output().unwrap();
    assert!(o.status.success(), "{} {}: {}", bin.display(), args.join(" "), String::from_utf8_lossy(&o.stderr));
    t.elapsed().as_secs_f64()
}

struct SlurmBlock {
    wall_s: f64,
    /// Per task: waiting for the scheduler (eligible to started), s.
    start_waits: Vec<f64>,
    /// From the last shard's end to the merge job's end, less the merge's own time, s.
    end_to_merge_s: f64,
    /// Sum of the shards' own times, s.
    shard_work_s: f64,
}

fn slurm_block(bin: &Path, sweep: &Path, out: &Path, shards: usize, c: &cluster::Cluster) -> SlurmBlock {
    let env = c.env();
    let t0 = Instant::now();
    let n = shards.to_string();
    let args = ["sweep", sweep.to_str().unwrap(), "--slurm", "--shards", &n, "--max-parallel", "2", "--jobs", "1"];
    let out_s = out.to_str().unwrap();
    run(bin, &args.into_iter().chain(["--out", out_s]).collect::<Vec<_>>(), &env);
    let jobs = Jobs::load(out).unwrap();
    let (mut started, mut ended) = (vec![None; shards], vec![None; shards]);
    let merged = loop {
        let now = t0.elapsed().as_secs_f64();
        for k in 0..shards {
            let a = out.join(format!("shards/{k}-of-{shards}/attempt-1"));
            if started[k].is_none() && a.is_dir() {
                started[k] = Some(now);
            }
            if ended[k].is_none()
                && std::fs::read_to_string(a.join("shard.json")).is_ok_and(|t| t.contains("\"complete\""))
            {
                ended[k] = Some(now);
            }
        }
        if ended.iter().all(Option::is_some) {
            let s = slurm::query(&c.client(), &jobs).unwrap();
            if !s.merge.state.is_active() {
                assert_eq!(s.merge.state, slurm::State::Completed, "{s:?}");
                break now;
            }
        }
        assert!(now < 600.0, "the Slurm sweep did not end in 10 min");
        std::thread::sleep(Duration::from_millis(10));
    };
    let (started, ended): (Vec<f64>, Vec<f64>) =
        (started.into_iter().map(Option::unwrap).collect(), ended.into_iter().map(Option::unwrap).collect());
    // With two tasks at once, a task is eligible at submit (the first two) or when the one whose
    // slot it takes ended: the ends in order.
    let mut ends = ended.clone();
    ends.sort_by(f64::total_cmp);
    let mut order: Vec<usize> = (0..shards).collect();
    order.sort_by(|&a, &b| started[a].total_cmp(&started[b]));
    let start_waits =
        order.iter().enumerate().map(|(i, &k)| started[k] - if i < 2 { 0.0 } else { ends[i - 2] }).collect();
    let last_end = ends[shards - 1];
    let merge_own = run(bin, &["sweep-merge", out_s], &env);
    SlurmBlock {
        wall_s: merged,
        start_waits,
        end_to_merge_s: merged - last_end - merge_own,
        shard_work_s: started.iter().zip(&ended).map(|(s, e)| e - s).sum(),
    }
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let bin = std::env::var_os("RIG_BIN").map_or_else(
        || {
            let exe = std::env::current_exe().unwrap();
            exe.parent().unwrap().parent().unwrap().join("rig")
        },
        PathBuf::from,
    );
    let sweep = std::env::var_os("SWEEP").map_or(root.join("sweeps/thesis-under-noise.toml"), PathBuf::from);
    let shards: usize = std::env::var("SHARDS").ok().and_then(|s| s.parse().ok()).unwrap_or(4);
    let blocks: usize = std::env::var("BLOCKS").ok().and_then(|s| s.parse().ok()).unwrap_or(3);
    let scratch = std::env::temp_dir().join(format!("rig-bench-slurm-{}", std::process::id()));
    let c = cluster::Cluster::start();
    println!("slurm_sweep: {} as {shards} shards, {blocks} alternating blocks, {}", sweep.display(), bin.display());
    println!("cluster up in {:.2} s", c.started_in.as_secs_f64());
    let (mut local, mut cluster_wall, mut waits, mut to_merge, mut work) = (vec![], vec![], vec![], vec![], vec![]);
    for b in 0..blocks {
        let mut one = |slurm_first: bool| {
            for slurm_turn in [slurm_first, !slurm_first] {
                let out = scratch.join(format!("{b}-{}", if slurm_turn { "slurm" } else { "local" }));
                if slurm_turn {
                    let s = slurm_block(&bin, &sweep, &out, shards, &c);
                    cluster_wall.push(s.wall_s);
                    waits.extend(s.start_waits);
                    to_merge.push(s.end_to_merge_s);
                    work.push(s.shard_work_s);
                } else {
                    let args = ["sweep", sweep.to_str().unwrap(), "--jobs", "2", "--out", out.to_str().unwrap()];
                    local.push(run(&bin, &args, &[]));
                }
                let _ = std::fs::remove_dir_all(&out);
            }
        };
        one(b % 2 == 1);
    }
    let ratios: Vec<f64> = cluster_wall.iter().zip(&local).map(|(s, l)| s / l).collect();
    println!("local rig sweep --jobs 2, s:                  {}", spread(local));
    println!("Slurm array (2 at a time) to merge end, s:    {}", spread(cluster_wall));
    println!("  ratio Slurm / local per block:              {}", spread(ratios));
    println!("  sum of the shards' own times, s:            {}", spread(work.clone()));
    println!("  scheduler wait per task (to its start), s:  {}", spread(waits.clone()));
    println!("  last shard's end to merge end, less merge, s: {}", spread(to_merge.clone()));
    let per_task = {
        let mut w = waits.clone();
        w.sort_by(f64::total_cmp);
        w[w.len() / 2]
    };
    println!(
        "break-even: a task pays ~{per_task:.2} s to the scheduler; for that to be <= 10 % of a shard, a shard \
         needs >= {:.1} s of runs",
        per_task * 9.0
    );
    drop(c);
    let _ = std::fs::remove_dir_all(&scratch);
}
