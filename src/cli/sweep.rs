//! `rig sweep` (on this machine, one shard of it, or submitted to Slurm) and `rig sweep-merge`.

use std::path::Path;

use anyhow::{Context, Result};

use super::check::sweep_checks;
use super::flags::{SweepAction, SweepArgs};
use super::folders::run_folder;
use crate::exit::{Ending, Exit};

/// The sweep file (clap requires it unless `status` was given).
fn sweep_file(a: &SweepArgs) -> Result<&Path> {
    a.sweep.as_deref().context("give the sweep file: rig sweep FILE.toml")
}

/// `rig sweep FILE`: the whole matrix on this machine, or `rig sweep status DIR`.
pub(super) fn sweep(a: SweepArgs) -> Result<Exit> {
    if let Some(SweepAction::Status { dir }) = &a.action {
        let s = rig_sweep::status::status(dir, &rig_sweep::slurm::Client::default())?;
        print!("{}", rig_sweep::status::render(dir, &s));
        return Ok(Exit::Success);
    }
    let slurm_only = [
        ("--shards", a.shards.is_some()),
        ("--max-parallel", a.max_parallel.is_some()),
        ("--partition", a.partition.is_some()),
        ("--account", a.account.is_some()),
        ("--time", a.time.is_some()),
        ("--cpus-per-task", a.cpus_per_task.is_some()),
        ("--sbatch", !a.sbatch.is_empty()),
    ];
    if a.slurm {
        return sweep_slurm(a);
    }
    if let Some((flag, _)) = slurm_only.iter().find(|(_, given)| *given) {
        anyhow::bail!("{flag} goes with --slurm (a sweep submitted as a Slurm job array)");
    }
    if let Some(spec) = a.shard {
        return sweep_shard(a, spec);
    }
    if a.scratch.is_some() {
        anyhow::bail!(
            "--scratch goes with --shard (a shard's rig runs on node-local storage); a sweep writes its runs into --out"
        );
    }
    let name = sweep_checks(sweep_file(&a)?, a.mode, a.duration, a.common.strict)?.file.name;
    if let Some(out) = &a.common.out {
        rig_sweep::refuse_shards(out)?;
    }
    let out_dir = run_folder(a.common.out.as_deref(), a.common.force, &format!("sweep-{name}"))?;
    let opts = rig_sweep::SweepOptions { out_dir: out_dir.clone(), jobs: a.jobs, mode: a.mode, duration_s: a.duration };
    // The first Ctrl-C starts no new run and lets those in flight finish; the second stops them.
    rig_runtime::signal::install();
    rig_runtime::signal::stop_after(2);
    say_when_interrupted();
    let o = rig_sweep::sweep(sweep_file(&a)?, &opts, &|| rig_runtime::signal::signals_received() > 0)?;
    print!("{}", o.table_md);
    println!(
        "\n{} runs in {:.1} s ({:.2} runs/s, {} at a time): {} diverged, {} failed{}",
        o.runs,
        o.elapsed_s,
        o.throughput,
        o.jobs,
        o.diverged,
        o.failed,
        if o.interrupted {
            format!(
                "; interrupted: the table has the {} runs made so far{}",
                o.runs - o.aborted,
                if o.aborted > 0 {
                    format!(" and {} stopped in flight (status interrupted)", o.aborted)
                } else {
                    String::new()
                }
            )
        } else {
            String::new()
        }
    );
    for f in &o.files {
        println!("wrote {}", f.display());
    }
    if !o.checks.is_empty() {
        println!("verdicts: {} of {} runs failed one (column verdicts_failed of runs.csv)", o.verdicts_failed, o.runs);
    }
    if let Some(path) = &a.junit {
        rig_contract::files::replace_file(
            path,
            rig_metrics::verdict::junit(&format!("rig sweep {name}"), &o.checks).as_bytes(),
        )
        .with_context(|| format!("cannot write {}", path.display()))?;
        println!("junit: {}", path.display());
    }
    Ok(sweep_exit(&o))
}

/// `rig sweep FILE --slurm --shards N --out DIR`: the job array and its merge job, submitted (or
/// printed with --dry-run).
fn sweep_slurm(a: SweepArgs) -> Result<Exit> {
    let file = sweep_file(&a)?;
    let Some(out) = a.common.out.as_deref() else {
        anyhow::bail!(
            "--slurm needs --out DIR on storage every node sees (the tasks write their shards there, the merge job reads them)"
        );
    };
    if a.shard.is_some() || a.scratch.is_some() {
        anyhow::bail!("--shard and --scratch are the array tasks' own: --slurm writes them into the batch script");
    }
    sweep_checks(file, a.mode, a.duration, a.common.strict)?;
    let shards = a.shards.unwrap_or(1);
    let opts = rig_sweep::slurm::SlurmOptions {
        shards,
        max_parallel: a.max_parallel.unwrap_or(shards),
        partition: a.partition.clone(),
        account: a.account.clone(),
        time_limit: a.time.clone(),
        extra_sbatch: a.sbatch.clone(),
        dry_run: a.dry_run,
        mode: a.mode,
        jobs: a.jobs,
        duration_s: a.duration,
        cpus_per_task: a.cpus_per_task,
    };
    let rig = std::env::current_exe().context("cannot tell which executable this is (the tasks must run it)")?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create the sweep folder {}", out.display()))?;
    let plan = rig_sweep::slurm::Plan::new(&opts, file, out, &rig)?;
    if a.dry_run {
        let (array, merge) = rig_sweep::slurm::write_files(&plan)?;
        for p in [&array, &merge] {
            println!("# {}", p.display());
            print!("{}", std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?);
            println!();
        }
        println!("not submitted (--dry-run): sbatch --parsable {}", array.display());
        println!("then: sbatch --parsable --dependency=afterany:<array job id> {}", merge.display());
        return Ok(Exit::Success);
    }
    let jobs = rig_sweep::slurm::submit(&rig_sweep::slurm::Client::default(), &plan)?;
    println!(
        "submitted `{}`: {} runs as array job {} ({} tasks, {} at once), merge job {} after it",
        plan.name, plan.runs, jobs.array_job_id, plan.shards, plan.max_parallel, jobs.merge_job_id
    );
    println!("status: rig sweep status {}", plan.out.display());
    println!("scripts and Slurm's logs: {}", rig_sweep::slurm::slurm_dir(&plan.out).display());
    Ok(Exit::Success)
}

/// `rig sweep FILE --shard K/N --out DIR`: one shard's runs, its own share of the table.
fn sweep_shard(a: SweepArgs, spec: rig_sweep::shards::ShardSpec) -> Result<Exit> {
    let Some(out) = a.common.out.clone() else {
        anyhow::bail!(
            "--shard {}/{} needs --out DIR: every shard of a sweep writes into the same DIR (DIR/shards/K-of-N/), \
             where `rig sweep-merge DIR` finds them; a default folder would be a new one per shard",
            spec.k,
            spec.n
        );
    };
    if a.common.force {
        anyhow::bail!(
            "--force does nothing with --shard: a shard never writes over one (a re-run is a new attempt folder)"
        );
    }
    let name = sweep_checks(sweep_file(&a)?, a.mode, a.duration, a.common.strict)?.file.name;
    let opts = rig_sweep::SweepOptions { out_dir: out.clone(), jobs: a.jobs, mode: a.mode, duration_s: a.duration };
    rig_runtime::signal::install();
    rig_runtime::signal::stop_after(2);
    say_when_interrupted();
    let s = rig_sweep::shards::run_shard(sweep_file(&a)?, &opts, spec, a.scratch.as_deref(), &|| {
        rig_runtime::signal::signals_received() > 0
    })?;
    let o = &s.sweep;
    print!("{}", o.table_md);
    println!(
        "\nshard {spec} (attempt {}): {} of the sweep's {} runs in {:.1} s ({:.2} runs/s, {} at a time): {} diverged, {} failed{}",
        s.attempt,
        o.runs,
        s.total_cells,
        o.elapsed_s,
        o.throughput,
        o.jobs,
        o.diverged,
        o.failed,
        if o.interrupted { "; interrupted: this attempt is incomplete, run the shard again" } else { "" }
    );
    println!("wrote {}", s.attempt_dir.display());
    println!("merge the shards, once all {} are done: rig sweep-merge {}", spec.n, out.display());
    if let Some(path) = &a.junit {
        rig_contract::files::replace_file(
            path,
            rig_metrics::verdict::junit(&format!("rig sweep {name} shard {spec}"), &o.checks).as_bytes(),
        )
        .with_context(|| format!("cannot write {}", path.display()))?;
        println!("junit: {}", path.display());
    }
    Ok(sweep_exit(o))
}

/// `rig sweep-merge DIR`.
pub(super) fn sweep_merge(dir: &Path) -> Result<Exit> {
    let m = rig_sweep::shards::merge(dir)?;
    for n in &m.notes {
        eprintln!("rig sweep-merge: {n}");
    }
    let o = &m.sweep;
    print!("{}", o.table_md);
    println!(
        "\nmerged {} runs of sweep `{}` from {} shards: {} diverged, {} failed",
        o.runs, m.record.sweep, m.shards, o.diverged, o.failed
    );
    for r in &m.failed_runs {
        println!("run {} (shard {}) failed: {}", r.name, r.shard, r.error);
    }
    for f in &o.files {
        println!("wrote {}", f.display());
    }
    if !o.checks.is_empty() {
        println!("verdicts: {} of {} runs failed one (column verdicts_failed of runs.csv)", o.verdicts_failed, o.runs);
    }
    // Failed runs are rows of the merged sweep, not a failed merge: the shards said so already.
    Ok(Exit::Success)
}

/// A sweep's status; a diverged run is a row of its table, not a failed sweep.
fn sweep_exit(o: &rig_sweep::SweepOutcome) -> Exit {
    Exit::of(Ending {
        interrupted: o.interrupted,
        failed: o.failed > 0,
        verdicts_failed: o.verdicts_failed > 0,
        diverged: false,
    })
}

/// Says, when it happens, what the first and the second Ctrl-C of a sweep do.
fn say_when_interrupted() {
    use rig_runtime::signal::signals_received;
    std::thread::spawn(|| {
        for (n, what) in [
            (1, "interrupted: no new run starts; the runs in flight finish and are kept (Ctrl-C again to stop them)"),
            (2, "interrupted again: stopping the rig runs in flight"),
        ] {
            while signals_received() < n {
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
            eprintln!("rig sweep: {what}");
        }
    });
}
