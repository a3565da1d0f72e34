use super::query::{place, scontrol_pairs};
use super::*;

const SWEEP: &str = r#"
name = "tiny sweep"
base = "../scenarios/default.toml"
seeds = 4
[uncertainty]
corners = ["nominal", "worst"]
[[axis]]
name = "controller"
[[axis.values]]
name = "CSMC"
[[axis.values]]
name = "again"
"#;

fn sweep(extra: &str) -> SweepFile {
    toml::from_str(&format!("{extra}\n{SWEEP}")).unwrap()
}

fn opts() -> SlurmOptions {
    SlurmOptions { shards: 4, max_parallel: 2, ..Default::default() }
}

fn plan_at(o: &SlurmOptions, f: &SweepFile, out: &str, rig: &str) -> Result<Plan> {
    Plan::for_sweep(o, f, Path::new("/shared/sweeps/tiny.toml"), Path::new(out), Path::new(rig))
}

fn plan(o: &SlurmOptions) -> Result<Plan> {
    plan_at(o, &sweep(""), "/shared/out", "/shared/bin/rig")
}

#[test]
fn the_array_has_a_task_per_shard_and_a_cpu_per_run_in_flight() {
    let p = plan(&opts()).unwrap();
    assert_eq!(p.runs, 16);
    let (array, merge) = scripts(&p).unwrap();
    assert!(array.contains("\n#SBATCH --array=0-3%2\n"), "{array}");
    assert!(array.contains("\n#SBATCH --cpus-per-task=1\n"), "{array}");
    assert!(!array.contains("--exclusive"), "{array}");
    assert!(array.contains("\n#SBATCH --job-name=rig-tiny_sweep\n"), "{array}");
    assert!(array.contains(r#"#SBATCH --output="/shared/out/slurm/logs/%A_%a.out""#), "{array}");
    assert!(
        array.ends_with("exec \"$RIG\" sweep \"$SWEEP_FILE\" --shard \"$K/$N\" --out \"$OUT\" --mode sim --jobs 1\n")
    );
    assert!(merge.contains("\n#SBATCH --cpus-per-task=1\n") && !merge.contains("--array"), "{merge}");
    assert!(merge.ends_with("exec \"$RIG\" sweep-merge \"$OUT\"\n"), "{merge}");
    let o = SlurmOptions { jobs: Some(3), mode: Some(SweepMode::Lockstep), duration_s: Some(2.5), ..opts() };
    let (array, _) = scripts(&plan(&o).unwrap()).unwrap();
    assert!(array.contains("\n#SBATCH --cpus-per-task=3\n"), "{array}");
    assert!(array.contains("--mode lockstep --duration 2.5 --jobs 3\n"), "{array}");
    let (array, _) = scripts(&plan(&SlurmOptions { cpus_per_task: Some(4), ..opts() }).unwrap()).unwrap();
    assert!(array.contains("--cpus-per-task=4\n") && array.contains("--jobs 4\n"), "{array}");
    let p = plan_at(&opts(), &sweep("jobs = 2"), "/o", "/r").unwrap();
    assert_eq!((p.jobs, p.cpus_per_task), (Some(2), Some(2)));
    let e = plan(&SlurmOptions { jobs: Some(4), cpus_per_task: Some(2), ..opts() }).unwrap_err();
    assert!(e.to_string().contains("--jobs 4 with --cpus-per-task 2"), "{e}");
}

#[test]
fn a_realtime_task_takes_a_node_and_flies_into_node_local_scratch() {
    let p = plan(&SlurmOptions { mode: Some(SweepMode::Realtime), ..opts() }).unwrap();
    let (array, _) = scripts(&p).unwrap();
    assert!(array.contains("\n#SBATCH --exclusive\n#SBATCH --propagate=NONE\n"), "{array}");
    assert!(!array.contains("--cpus-per-task") && !array.contains("--jobs"), "{array}");
    assert!(
        array.contains(
            "SCRATCH=\"${SLURM_TMPDIR:-${TMPDIR:-/tmp}}/rig-${SLURM_ARRAY_JOB_ID:-0}-${SLURM_ARRAY_TASK_ID}\""
        ),
        "{array}"
    );
    assert!(array.contains("--mode realtime --scratch \"$SCRATCH\" || status=$?"), "{array}");
    let e = plan(&SlurmOptions { mode: Some(SweepMode::Realtime), cpus_per_task: Some(2), ..opts() });
    assert!(e.unwrap_err().to_string().contains("whole node"));
    let e = plan_at(&opts(), &sweep("mode = \"realtime\""), "/o", "/r").unwrap();
    assert!(e.exclusive);
}

#[test]
fn partition_account_time_and_extra_lines_pass_through_to_both_jobs() {
    let o = SlurmOptions {
        partition: Some("long,gpu".into()),
        account: Some("lab-42".into()),
        time_limit: Some("1-12:00".into()),
        extra_sbatch: vec!["#SBATCH --qos=high".into(), "--mem-per-cpu=2G".into(), "--constraint=\"avx2&rt\"".into()],
        ..opts()
    };
    let (array, merge) = scripts(&plan(&o).unwrap()).unwrap();
    for s in [&array, &merge] {
        assert!(
            s.contains(
                "#SBATCH --partition=long,gpu\n#SBATCH --account=lab-42\n#SBATCH --time=1-12:00\n\
                 #SBATCH --qos=high\n#SBATCH --mem-per-cpu=2G\n#SBATCH --constraint=\"avx2&rt\"\n"
            ),
            "{s}"
        );
    }
}

#[test]
fn values_that_would_inject_lines_or_break_the_plan_are_refused() {
    let bad = |o: SlurmOptions, says: &str| {
        let e = plan(&o).unwrap_err().to_string();
        assert!(e.contains(says), "{e}");
    };
    bad(SlurmOptions { shards: 0, ..opts() }, "--shards: at least 1");
    bad(SlurmOptions { max_parallel: 0, ..opts() }, "--max-parallel: at least 1");
    bad(SlurmOptions { shards: 17, ..opts() }, "the sweep has 16 runs");
    bad(SlurmOptions { partition: Some("a\n#SBATCH --x".into()), ..opts() }, "control character");
    bad(SlurmOptions { account: Some("a b".into()), ..opts() }, "a Slurm name");
    bad(SlurmOptions { time_limit: Some("1:2:3:4".into()), ..opts() }, "--time");
    bad(SlurmOptions { time_limit: Some("soon".into()), ..opts() }, "--time");
    bad(SlurmOptions { extra_sbatch: vec!["--qos=a\necho pwned".into()], ..opts() }, "control character");
    bad(SlurmOptions { extra_sbatch: vec!["echo pwned".into()], ..opts() }, "give an option");
    // Passed on as it is (sbatch judges it), without cutting a character in two.
    plan(&SlurmOptions { extra_sbatch: vec!["-é".into()], ..opts() }).unwrap();
    bad(SlurmOptions { extra_sbatch: vec!["#SBATCH --array=0-99".into()], ..opts() }, "set by rig itself");
    bad(SlurmOptions { extra_sbatch: vec!["-o/tmp/x".into()], ..opts() }, "-o is set by rig itself");
    bad(SlurmOptions { extra_sbatch: vec!["--arr=1".into()], ..opts() }, "--array is set by rig itself");
    bad(SlurmOptions { extra_sbatch: vec!["#SBATCH -c 8".into()], ..opts() }, "-c is set by rig itself");
    // Issue 26: every spelling of what the rig sets, however the line puts it, by name.
    for (line, own) in [
        ("--array=0-99", "--array"),
        ("--array 0-99", "--array"),
        ("#SBATCH   --array 0-99", "--array"),
        ("-a 0-99", "-a"),
        ("-a0-99", "-a"),
        ("-Qa0-99", "-a"),
        ("--qos=long --array=0-99", "--array"),
        ("--qos=\"a b\" -a 3", "-a"),
        ("--dep=afterok:1", "--dependency"),
        ("-d afterok:1", "-d"),
        ("--chdir=/", "--chdir"),
        ("-D /", "-D"),
        ("--output=/tmp/o", "--output"),
        ("-o /tmp/o", "-o"),
        ("--error /tmp/e", "--error"),
        ("-e/tmp/e", "-e"),
        ("--wrap=true", "--wrap"),
    ] {
        bad(SlurmOptions { extra_sbatch: vec![line.into()], ..opts() }, &format!("{own} is set by rig itself"));
    }
    // Values are no options, and options of the rig's only in a quoted value are no options.
    for line in ["--qos=long", "--comment=\"-a --array\"", "-J a-d", "--exclusive", "-Q", "--mem=4G"] {
        plan(&SlurmOptions { extra_sbatch: vec![line.into()], ..opts() }).unwrap();
    }
    bad(SlurmOptions { duration_s: Some(-1.0), ..opts() }, "--duration");
    for t in ["30", "1:30", "1:30:00", "2-12", "2-12:30", "2-12:30:00", "UNLIMITED"] {
        time_limit(t).unwrap();
    }
    let e = plan_at(&opts(), &sweep(""), "/shared/a\\b", "/r").unwrap_err();
    assert!(e.to_string().contains("backslash"), "{e}");
    let e = plan_at(&opts(), &sweep(""), "/shared/a\nb", "/r").unwrap_err();
    assert!(e.to_string().contains("control character"), "{e}");
    let e = plan_at(&opts(), &sweep(""), "/o", "/bin/ri\rg").unwrap_err();
    assert!(e.to_string().contains("control character"), "{e}");
}

/// What sh makes of the script's assignments, for a hostile path.
#[test]
fn hostile_paths_reach_the_shell_as_they_are() {
    let hostile = "/shared/it's a \"sweep\" $HOME `id` %A #1 ; rm -rf";
    let p = plan_at(&opts(), &sweep(""), &format!("{hostile}/out"), &format!("{hostile}/rig")).unwrap();
    let (array, merge) = scripts(&p).unwrap();
    let assignments: String =
        array.lines().filter(|l| l.starts_with("RIG=") || l.starts_with("OUT=")).collect::<Vec<_>>().join("\n");
    let out =
        Command::new("sh").arg("-c").arg(format!("{assignments}\nprintf '%s\\n' \"$RIG\" \"$OUT\"")).output().unwrap();
    assert_eq!(String::from_utf8(out.stdout).unwrap(), format!("{hostile}/rig\n{hostile}/out\n"));
    // sbatch's own quoting, and `%` doubled in the log file names (Slurm's escape for it).
    let chdir = format!("#SBATCH --chdir=\"{}/out\"", hostile.replace('"', "\\\""));
    assert!(array.contains(&chdir) && merge.contains(&chdir), "{array}");
    assert!(array.contains("%%A #1 ; rm -rf/out/slurm/logs/%A_%a.err\""), "{array}");
    // A plan read back from plan.json is the same plan.
    let back: Plan = serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
    assert_eq!(back, p);
}

#[test]
fn sbatch_parsable_answers() {
    assert_eq!(parse_parsable("1234\n").unwrap(), (1234, None));
    assert_eq!(parse_parsable("77;cluster2\n").unwrap(), (77, Some("cluster2".into())));
    assert!(parse_parsable("sbatch: error: Batch job submission failed").is_err());
}

#[test]
fn task_id_ranges_expand() {
    assert_eq!(parse_task_ids("3"), vec![3]);
    assert_eq!(parse_task_ids("0-1,3%2"), vec![0, 1, 3]);
    assert_eq!(parse_task_ids("1-7:3"), vec![1, 4, 7]);
    assert_eq!(parse_task_ids("0-99999999999"), Vec::<usize>::new());
    assert_eq!(parse_task_ids("N/A"), Vec::<usize>::new());
}

// Captured from Slurm 22.05.8 (Debian 12), with `-o` SQUEUE_FORMAT: array 15 (0-3%2, its
// working directory a path with `JobState=FAILED` in it) and its afterany merge job 16;
// task 2 cancelled while pending (it leaves no record), then task 0 while running.
const SQUEUE_PENDING: &str = include_str!("captured/pending.txt");
const SQUEUE_DONE: &str = include_str!("captured/done.txt");
const SCONTROL: &str = include_str!("captured/scontrol.txt");
const SCONTROL_MERGE: &str = include_str!("captured/merge.txt");
// Array 19 (0-4%1): task 0 running, 2 cancelled while pending, the rest a pending range.
const SCONTROL_RANGE: &str = include_str!("captured/range.txt");

fn jobs(array: u64, merge: u64) -> Jobs {
    Jobs { array_job_id: array, merge_job_id: merge, shards: 4, submitted_unix_s: 0.0, cluster: None }
}

fn status(squeue: &str, scontrol: &str, j: &Jobs) -> Status {
    let mut s = Status { tasks: vec![JobState::unknown(); j.shards], merge: JobState::unknown() };
    parse_squeue(squeue).into_iter().for_each(|r| place(&mut s, j, r, SeenBy::Squeue));
    parse_scontrol(scontrol).into_iter().for_each(|r| place(&mut s, j, r, SeenBy::Scontrol));
    s
}

#[test]
fn squeue_lines_give_each_task_and_the_merge_job() {
    let s = status(SQUEUE_PENDING, "", &jobs(15, 16));
    let states: Vec<State> = s.tasks.iter().map(|t| t.state.clone()).collect();
    assert_eq!(states, [State::Running, State::Running, State::Pending, State::Pending]);
    assert_eq!(s.tasks[0].job_id, Some(17));
    assert_eq!(s.tasks[2].reason.as_deref(), Some("JobArrayTaskLimit"));
    assert_eq!(s.tasks[1].end_time, None, "a running task's end is NONE");
    assert_eq!(s.tasks[1].start_time.as_deref(), Some("2026-12-17T11:27:57"));
    assert_eq!((s.merge.state.clone(), s.merge.reason.as_deref()), (State::Pending, Some("Dependency")));
    let s = status(SQUEUE_DONE, "", &jobs(15, 16));
    assert_eq!(s.tasks[0].state, State::Cancelled);
    assert_eq!(s.tasks[2], JobState::unknown(), "a task cancelled while pending leaves no record");
    assert_eq!(s.tasks[3].end_time.as_deref(), Some("2026-12-17T11:28:01"));
    assert_eq!((s.merge.state.clone(), s.merge.start_time.as_deref()), (State::Completed, Some("2026-12-17T11:28:02")));
    assert!(!s.merge.state.is_active() && s.tasks.iter().all(|t| !t.state.is_active()));
}

#[test]
fn scontrol_fills_in_what_squeue_did_not_list_and_paths_do_not_fool_it() {
    let s = status("", &format!("{SCONTROL}{SCONTROL_MERGE}"), &jobs(15, 16));
    assert_eq!(s.tasks[3].state, State::Completed, "the JobState= inside a path is not the job's");
    assert_eq!(s.tasks[3].exit_code.as_deref(), Some("0:0"));
    assert_eq!(s.tasks[3].seen_by, SeenBy::Scontrol);
    assert_eq!(s.tasks[0].state, State::Cancelled);
    assert_eq!(s.tasks[0].exit_code.as_deref(), Some("0:15"));
    assert_eq!(s.tasks[2].state, State::Unknown);
    assert_eq!(s.merge.state, State::Completed);
    let pairs = scontrol_pairs(SCONTROL.lines().next().unwrap());
    let workdir = pairs.iter().find(|(k, _)| *k == "WorkDir").unwrap();
    assert_eq!(workdir.1, "/shared/sweeps/w d", "a path with a `Key=` in it is cut there, after the fields read");
    // squeue's word stands over scontrol's.
    let s = status("17|15|0|RUNNING|2026-12-17T11:27:57|NONE|rignode|None\n", SCONTROL, &jobs(15, 16));
    assert_eq!((s.tasks[0].state.clone(), s.tasks[0].seen_by), (State::Running, SeenBy::Squeue));
    // A pending range stands for each of its tasks.
    let s = status("", SCONTROL_RANGE, &Jobs { shards: 5, ..jobs(19, 99) });
    let states: Vec<State> = s.tasks.iter().map(|t| t.state.clone()).collect();
    assert_eq!(states, [State::Running, State::Pending, State::Unknown, State::Pending, State::Pending]);
    assert_eq!(s.tasks[1].reason.as_deref(), Some("JobArrayTaskLimit"));
}

#[test]
fn states_are_read_as_slurm_names_them() {
    assert_eq!(State::parse("CANCELLED by 0"), State::Cancelled);
    assert_eq!(State::parse("CANCELLED+"), State::Cancelled);
    assert_eq!(State::parse("OUT_OF_MEMORY"), State::OutOfMemory);
    assert_eq!(State::parse("REQUEUED"), State::Other("REQUEUED".into()));
    assert!(State::parse("COMPLETING").is_active() && !State::parse("TIMEOUT").is_active());
    assert!(parse_squeue("garbage\n\n1|2\n").is_empty());
    assert!(parse_scontrol("Job 6_2 not found\n").is_empty());
}
