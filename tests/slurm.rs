//! `rig sweep --slurm` on a real one-node Slurm cluster ([`cluster::Cluster`]): the array of
//! shards and its merge job through the scheduler, with a stand-in for the rig binary that writes
//! the shard folders the real one does, at a path that tries every quoting mistake.

pub mod cluster;

use std::path::{Path, PathBuf};
use std::time::Duration;

use cluster::Cluster;
use rig_sweep::slurm::{self, Jobs, Plan, SlurmOptions, State, Status};

/// A folder name with what sh and sbatch would misread: quotes, `$`, a backquote, `%` (a Slurm
/// file name pattern), `#` (a comment in an `#SBATCH` line) and spaces.
const HOSTILE: &str = "it's a \"sweep\" $HOME `id` %A #1";

/// The stand-in for `rig`: records its arguments and times, writes
/// `OUT/shards/K-of-N/attempt-1/shard.json` (`"state": "complete"`) for `sweep ... --shard K/N`,
/// and `OUT/merge-started` for `sweep-merge OUT`. A task whose shard is `$hold` sleeps first
/// (until cancelled).
fn stand_in(dir: &Path, hold: Option<usize>) -> PathBuf {
    let hold = hold.map_or(String::new(), |k| format!("[ \"$k\" = {k} ] && sleep 300\n"));
    let script = format!(
        r#"#!/bin/sh
set -eu
prev=; shard=; out=; scratch=
for a in "$@"; do
  case "$prev" in --shard) shard=$a;; --out) out=$a;; --scratch) scratch=$a;; esac
  prev=$a
done
case "$1" in
sweep)
  k=${{shard%/*}}; n=${{shard#*/}}
  d="$out/shards/$k-of-$n/attempt-1"
  mkdir -p "$d"
  date +%s.%N > "$d/started"
  printf '%s\n' "$0" "$@" > "$d/argv"
  printf '%s\n' "${{SLURM_CPUS_PER_TASK:-}}" > "$d/cpus"
  if [ -n "$scratch" ]; then [ -d "$scratch" ] && echo "$scratch" > "$d/scratch"; fi
  {hold}  sleep 1
  printf '{{"state": "complete"}}\n' > "$d/shard.json"
  date +%s.%N > "$d/ended"
  echo "stand-in: shard $shard done"
  ;;
sweep-merge)
  date +%s.%N > "$2/merge-started"
  ls "$2/shards" > "$2/merged"
  ;;
esac
"#
    );
    let p = dir.join("rig stand-in");
    std::fs::write(&p, script).unwrap();
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    p
}

/// A sweep file of 16 runs (2 values x 2 corners x 4 seeds); only its size and name are read.
fn sweep_file(dir: &Path) -> PathBuf {
    let p = dir.join("tiny sweep.toml");
    std::fs::write(
        &p,
        "name = \"tiny\"\nbase = \"default.toml\"\nseeds = 4\n[uncertainty]\ncorners = [\"nominal\", \"worst\"]\n\
         [[axis]]\nname = \"controller\"\n[[axis.values]]\nname = \"a\"\n[[axis.values]]\nname = \"b\"\n",
    )
    .unwrap();
    p
}

/// A hostile folder with a stand-in rig and a sweep file in it.
fn setup(tag: &str, hold: Option<usize>) -> (PathBuf, PathBuf, PathBuf) {
    let root = crate::common::fresh_dir(&format!("slurm-{tag}")).join(HOSTILE);
    std::fs::create_dir_all(&root).unwrap();
    (stand_in(&root, hold), sweep_file(&root), root.join("out"))
}

fn time(p: &Path) -> f64 {
    let t = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    t.trim().parse().unwrap_or_else(|e| panic!("{}: `{t}`: {e}", p.display()))
}

fn attempt(out: &Path, k: usize, n: usize) -> PathBuf {
    out.join(format!("shards/{k}-of-{n}/attempt-1"))
}

fn states(s: &Status) -> Vec<State> {
    s.tasks.iter().map(|t| t.state.clone()).collect()
}

/// Polls [`slurm::query`] until every task and the merge job have ended.
fn wait_for_the_end(cluster: &Cluster, jobs: &Jobs, timeout: Duration) -> Status {
    cluster.wait_until("end of the array and its merge job", timeout, || {
        let s = slurm::query(&cluster.client(), jobs).unwrap_or_else(|e| panic!("{e:#}"));
        let done = !s.merge.state.is_active() && s.tasks.iter().all(|t| !t.state.is_active());
        let shown = format!("tasks {:?}, merge {:?}", states(&s), s.merge.state);
        (done.then_some(s), shown)
    })
}

#[test]
fn an_array_of_shards_runs_two_at_a_time_and_its_merge_job_after_it() {
    // Not beside the tests that time rig runs or kill them while they start: four daemons, and
    // the packages' install on a fresh machine, load the cores.
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let cluster = Cluster::start();
    eprintln!("slurm: the cluster started in {:.2} s", cluster.started_in.as_secs_f64());
    let listening = cluster.listening();
    assert_eq!(listening.len(), 2, "slurmctld and slurmd listen: {listening:?}");
    assert!(listening.iter().all(|a| a.ip().is_loopback()), "beyond loopback: {listening:?}\n{}", cluster.log_tails());

    let (rig, file, out) = setup("array", None);
    let opts = SlurmOptions { shards: 4, max_parallel: 2, jobs: Some(1), ..Default::default() };
    let plan = Plan::new(&opts, &file, &out, &rig).unwrap();
    let jobs = slurm::submit(&cluster.client(), &plan).unwrap_or_else(|e| panic!("{e:#}\n{}", cluster.log_tails()));
    assert_eq!(Jobs::load(&out).unwrap(), jobs);
    let written: Plan = serde_json::from_str(&std::fs::read_to_string(out.join("slurm/plan.json")).unwrap()).unwrap();
    assert_eq!(written, plan);

    let s = wait_for_the_end(&cluster, &jobs, Duration::from_secs(60));
    assert_eq!(states(&s), vec![State::Completed; 4], "{s:#?}\n{}", cluster.log_tails());
    assert_eq!(s.merge.state, State::Completed, "{s:#?}");

    let mut spans = Vec::new();
    for k in 0..4 {
        let a = attempt(&out, k, 4);
        // The stand-in saw exactly the contract's command line, the hostile paths whole.
        let argv = std::fs::read_to_string(a.join("argv")).unwrap();
        let expected = [
            rig.to_str().unwrap(),
            "sweep",
            file.to_str().unwrap(),
            "--shard",
            &format!("{k}/4"),
            "--out",
            out.to_str().unwrap(),
            "--mode",
            "sim",
            "--jobs",
            "1",
        ]
        .map(|s| format!("{s}\n"))
        .concat();
        assert_eq!(argv, expected);
        assert_eq!(std::fs::read_to_string(a.join("cpus")).unwrap(), "1\n", "--cpus-per-task reached the task");
        assert!(a.join("shard.json").is_file());
        spans.push((time(&a.join("started")), time(&a.join("ended"))));
        let log = out.join(format!("slurm/logs/{}_{k}.out", jobs.array_job_id));
        let log = std::fs::read_to_string(&log).unwrap_or_else(|e| panic!("{}: {e}", log.display()));
        assert!(
            log.contains(&format!("rig sweep: shard {k}/4 on ")) && log.contains(&format!("shard {k}/4 done")),
            "{log}"
        );
    }
    // %2: never more than two at once.
    for &(start, _) in &spans {
        let running = spans.iter().filter(|&&(s, e)| s <= start && start < e).count();
        assert!(running <= 2, "{running} tasks ran at once: {spans:?}");
    }
    let first_start = spans.iter().map(|s| s.0).fold(f64::INFINITY, f64::min);
    let last_end = spans.iter().map(|s| s.1).fold(0.0, f64::max);
    let merge_started = time(&out.join("merge-started"));
    assert!(merge_started >= last_end, "the merge started before the last task ended: {merge_started} < {last_end}");
    assert_eq!(std::fs::read_to_string(out.join("merged")).unwrap(), "0-of-4\n1-of-4\n2-of-4\n3-of-4\n");
    assert!(out.join(format!("slurm/logs/merge-{}.out", jobs.merge_job_id)).is_file());
    eprintln!(
        "slurm: submit to the first task's start {:.2} s, the last task's end to the merge's start {:.2} s, \
         submit to merge start {:.2} s",
        first_start - jobs.submitted_unix_s,
        merge_started - last_end,
        merge_started - jobs.submitted_unix_s
    );

    // A second submission into the same folder is refused, naming the first.
    let e = slurm::submit(&cluster.client(), &plan).unwrap_err().to_string();
    assert!(e.contains("submitted already") && e.contains(&jobs.array_job_id.to_string()), "{e}");
    drop(cluster);
}

/// `rig ARGS` as a user of this cluster runs it (its `SLURM_CONF`).
fn rig_on(cluster: &Cluster, args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_rig")).args(args).envs(cluster.env()).output().unwrap()
}

fn text(o: &std::process::Output) -> String {
    format!("{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// `runs.csv` without its wall_s column.
fn runs_without_wall(dir: &Path) -> Vec<Vec<String>> {
    let rows = crate::sweep::csv_rows(&dir.join("runs.csv"));
    let wall = rows[0].iter().position(|h| h == "wall_s").unwrap();
    rows.into_iter()
        .map(|mut r| {
            r.remove(wall);
            r
        })
        .collect()
}

/// The files a sweep writes, apart from wall times, equal in `a` and `b`.
fn same_sweep(a: &Path, b: &Path) {
    assert_eq!(runs_without_wall(a), runs_without_wall(b), "runs.csv");
    for f in ["table.csv", "table.md", "sweep.png"] {
        assert!(std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(), "{f} differs");
    }
    let names = |d: &Path| {
        let mut v: Vec<(std::ffi::OsString, Vec<u8>)> = std::fs::read_dir(d.join("cells"))
            .unwrap()
            .map(|e| e.unwrap())
            .map(|e| (e.file_name(), std::fs::read(e.path()).unwrap()))
            .collect();
        v.sort();
        v
    };
    assert!(names(a) == names(b), "cells/ differ");
}

/// The real rig: a 16-run sweep as a 4-shard array (two at a time) and its merge job, through the
/// scheduler, gives the files the unsharded local sweep writes.
#[test]
fn a_sweep_through_slurm_merges_into_the_local_sweeps_files() {
    // Not beside the tests that time rig runs or kill them while they start: four daemons, and
    // the packages' install on a fresh machine, load the cores.
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let cluster = Cluster::start();
    let d = crate::common::fresh_dir("slurm-sweep");
    let file = crate::sweep::small_sweep(&d, "");
    let (whole, sharded) = (d.join("whole"), d.join("sharded"));
    let o = rig_on(&cluster, &["sweep", file.to_str().unwrap(), "--out", whole.to_str().unwrap(), "--duration", "0.5"]);
    assert!(o.status.success(), "{}", text(&o));
    let o = rig_on(
        &cluster,
        &["sweep", file.to_str().unwrap(), "--slurm", "--shards", "4", "--max-parallel", "2"]
            .into_iter()
            .chain(["--out", sharded.to_str().unwrap(), "--duration", "0.5"])
            .collect::<Vec<_>>(),
    );
    assert!(o.status.success(), "{}\n{}", text(&o), cluster.log_tails());
    let jobs = Jobs::load(&sharded).unwrap();
    assert!(text(&o).contains(&format!("array job {}", jobs.array_job_id)), "{}", text(&o));
    let s = wait_for_the_end(&cluster, &jobs, Duration::from_secs(120));
    assert_eq!(states(&s), vec![State::Completed; 4], "{s:#?}\n{}", cluster.log_tails());
    assert_eq!(s.merge.state, State::Completed, "{s:#?}");
    same_sweep(&sharded, &whole);
    for k in 0..4 {
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(attempt(&sharded, k, 4).join("shard.json")).unwrap())
                .unwrap();
        assert_eq!(m["state"], "complete", "{m}");
        let recorded = m.to_string();
        assert!(recorded.contains(&jobs.array_job_id.to_string()), "the shard records its Slurm job: {m}");
    }
    let o = rig_on(&cluster, &["sweep", "status", sharded.to_str().unwrap()]);
    let t = text(&o);
    assert!(o.status.success() && t.contains("4 shards: 4 done") && t.contains("; merged"), "{t}");
    assert!(t.contains(&format!("slurm: array job {}", jobs.array_job_id)), "{t}");
    drop(cluster);
    let _ = std::fs::remove_dir_all(&d);
}

/// A shard cancelled while it waits (`scancel ARRAY_3`): the merge job still runs (afterany),
/// names the missing shard and writes no table; status says it is missing; the one shard run
/// again through the array's own script completes the sweep.
#[test]
fn a_cancelled_shard_is_named_by_the_merge_and_running_it_again_completes_the_sweep() {
    // Not beside the tests that time rig runs or kill them while they start: four daemons, and
    // the packages' install on a fresh machine, load the cores.
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let cluster = Cluster::start();
    let d = crate::common::fresh_dir("slurm-cancel");
    let file = crate::sweep::small_sweep(&d, "");
    let (whole, sharded) = (d.join("whole"), d.join("sharded"));
    let o = rig_on(&cluster, &["sweep", file.to_str().unwrap(), "--out", whole.to_str().unwrap(), "--duration", "0.5"]);
    assert!(o.status.success(), "{}", text(&o));
    // One at a time, so shard 3 is still pending when it is cancelled.
    let args = ["sweep", file.to_str().unwrap(), "--slurm", "--shards", "4", "--max-parallel", "1"];
    let more = ["--out", sharded.to_str().unwrap(), "--duration", "0.5"];
    let o = rig_on(&cluster, &args.into_iter().chain(more).collect::<Vec<_>>());
    assert!(o.status.success(), "{}\n{}", text(&o), cluster.log_tails());
    let jobs = Jobs::load(&sharded).unwrap();
    cluster.run("scancel", &[&format!("{}_3", jobs.array_job_id)]);
    let s = wait_for_the_end(&cluster, &jobs, Duration::from_secs(120));
    assert_eq!(&states(&s)[..3], [State::Completed, State::Completed, State::Completed], "{s:#?}");
    assert_ne!(s.tasks[3].state, State::Completed, "{s:#?}");
    assert_eq!(s.merge.state, State::Failed, "the merge of an incomplete set fails: {s:#?}");
    let err = std::fs::read_to_string(sharded.join(format!("slurm/logs/merge-{}.err", jobs.merge_job_id))).unwrap();
    assert!(err.contains("3-of-4"), "the merge names the missing shard: {err}");
    assert!(!sharded.join("runs.csv").exists() && !sharded.join("table.md").exists(), "no table that looks whole");
    let o = rig_on(&cluster, &["sweep", "status", sharded.to_str().unwrap()]);
    let t = text(&o);
    assert!(t.contains("4 shards: 3 done") && t.contains("1 missing"), "{t}");
    assert!(t.contains("run again: 3-of-4"), "{t}");

    // Again, that shard alone: the script's own header says how.
    let script = sharded.join("slurm/array.sbatch");
    let again: u64 =
        cluster.run("sbatch", &["--parsable", "--array=3", script.to_str().unwrap()]).trim().parse().unwrap();
    cluster.wait_until("shard 3 run again", Duration::from_secs(120), || {
        let q = cluster.run("squeue", &["-h", "-j", &again.to_string()]);
        (q.trim().is_empty().then_some(()), q)
    });
    assert!(attempt(&sharded, 3, 4).join("shard.json").is_file());
    let o = rig_on(&cluster, &["sweep-merge", sharded.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    same_sweep(&sharded, &whole);
    drop(cluster);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_realtime_array_takes_the_node_and_flies_into_node_local_scratch() {
    // Not beside the tests that time rig runs or kill them while they start: four daemons, and
    // the packages' install on a fresh machine, load the cores.
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let cluster = Cluster::start();
    let (rig, file, out) = setup("realtime", None);
    let opts = SlurmOptions {
        shards: 2,
        max_parallel: 2,
        mode: Some(rig_sweep::SweepMode::Realtime),
        partition: Some(cluster::PARTITION.into()),
        time_limit: Some("5".into()),
        extra_sbatch: vec!["--comment=rig-test".into()],
        ..Default::default()
    };
    let plan = Plan::new(&opts, &file, &out, &rig).unwrap();
    let jobs = slurm::submit(&cluster.client(), &plan).unwrap_or_else(|e| panic!("{e:#}"));
    let s = wait_for_the_end(&cluster, &jobs, Duration::from_secs(60));
    assert_eq!(states(&s), [State::Completed, State::Completed], "{s:#?}\n{}", cluster.log_tails());
    let spans: Vec<(f64, f64)> = (0..2)
        .map(|k| {
            let a = attempt(&out, k, 2);
            (time(&a.join("started")), time(&a.join("ended")))
        })
        .collect();
    // --exclusive on a 2-CPU node: one at a time although %2 allows two.
    assert!(spans[0].1 <= spans[1].0 || spans[1].1 <= spans[0].0, "two realtime tasks overlapped: {spans:?}");
    for k in 0..2 {
        let a = attempt(&out, k, 2);
        let scratch = std::fs::read_to_string(a.join("scratch")).expect("the scratch folder existed while it ran");
        let scratch = PathBuf::from(scratch.trim());
        assert_eq!(scratch.file_name().unwrap().to_str().unwrap(), format!("rig-{}-{k}", jobs.array_job_id));
        assert!(!scratch.exists(), "a completed task's scratch is removed: {}", scratch.display());
        let argv = std::fs::read_to_string(a.join("argv")).unwrap();
        assert!(argv.contains("--mode\nrealtime\n--scratch\n") && !argv.contains("--jobs"), "{argv}");
    }
    let info = cluster.run("scontrol", &["-o", "show", "job", &jobs.array_job_id.to_string()]);
    assert!(info.contains("OverSubscribe=NO") && info.contains("TimeLimit=00:05:00"), "{info}");
    drop(cluster);
}

#[test]
fn no_daemon_or_job_process_outlives_the_cluster() {
    // Not beside the tests that time rig runs or kill them while they start: four daemons, and
    // the packages' install on a fresh machine, load the cores.
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let cluster = Cluster::start();
    let (rig, file, out) = setup("strays", Some(0));
    let plan =
        Plan::new(&SlurmOptions { shards: 1, max_parallel: 1, ..Default::default() }, &file, &out, &rig).unwrap();
    let jobs = slurm::submit(&cluster.client(), &plan).unwrap();
    cluster.wait_until("the task running", Duration::from_secs(30), || {
        let s = slurm::query(&cluster.client(), &jobs).unwrap();
        (s.tasks[0].state.eq(&State::Running).then_some(()), format!("{:?}", states(&s)))
    });
    let conf = cluster.conf.clone();
    let before = cluster.strays();
    assert!(before.len() >= 4, "the daemons, slurmstepd and the job's processes carry SLURM_CONF: {before:?}");
    let ports = cluster.ports;
    drop(cluster);
    let needle = format!("SLURM_CONF={}", conf.display());
    let left: Vec<i32> = before
        .into_iter()
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/environ"))
                .is_ok_and(|e| e.split(|&b| b == 0).any(|v| v == needle.as_bytes()))
        })
        .collect();
    assert!(left.is_empty(), "left running: {left:?}");
    assert!(std::net::TcpListener::bind(("127.0.0.1", ports[0])).is_ok(), "slurmctld's port is free again");
}
