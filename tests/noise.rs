//! CPU noise (`[[noise.cpu]]`, `rig noise`): burners consume the CPU they are set to, a SCHED_FIFO
//! hog on the attitude loop's core shows in the loop's recorded timing, the noise process is
//! supervised like the rig's own, and runs that cannot have noise say so. Whatever launches a rig
//! or burns CPU takes [`ONE_RIG_AT_A_TIME`].

use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use rig_contract::msg::event_kind;
use rig_contract::topic;
use rig_metrics::Summary;

use crate::common::{fresh_dir, rig, scenario_path};
use crate::rig::{ONE_RIG_AT_A_TIME, pids_with};

fn out_dir(tag: &str) -> std::path::PathBuf {
    fresh_dir(&format!("noise-{tag}"))
}

/// The default scenario plus `extra`, written into `dir`.
fn with_default(dir: &Path, name: &str, extra: &str) -> PathBuf {
    let src = std::fs::read_to_string(scenario_path("default")).unwrap();
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, format!("{src}\n{extra}\n")).unwrap();
    path
}

fn text(out: &Output) -> String {
    format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

fn summary(dir: &Path) -> Summary {
    Summary::from_json(&std::fs::read_to_string(dir.join("summary.json")).expect("summary.json")).expect("a summary")
}

fn events(dir: &Path) -> Vec<rig_contract::msg::RunEvent> {
    rig_recorder::read_topic(&std::fs::read(dir.join("run.mcap")).expect("run.mcap"), &topic::EVENTS).unwrap()
}

fn online_cores() -> usize {
    // SAFETY: plain query.
    (unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }).max(1) as usize
}

/// Whether this process may use SCHED_FIFO (tried on a throwaway thread).
fn fifo_allowed() -> bool {
    std::thread::spawn(|| {
        let param = libc::sched_param { sched_priority: 1 };
        // SAFETY: the calling thread's own scheduling parameters.
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) == 0 }
    })
    .join()
    .unwrap_or(false)
}

#[test]
fn rig_noise_consumes_about_its_duty_of_cpu_time() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("cpu");
    let scenario =
        with_default(&dir, "burn", "[[noise.cpu]]\ncore = 0\npolicy = \"other\"\nduty = 0.5\nburst_ms = 10\n");
    let started = Instant::now();
    #[expect(clippy::zombie_processes, reason = "reaped below by wait4, for its own resource usage")]
    let mut child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["noise", scenario.to_str().unwrap(), "--seconds", "1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Reap it ourselves, for its own resource usage (RUSAGE_CHILDREN would count the test's other children).
    let mut status = 0;
    // SAFETY: zeroed rusage is a valid out-value; waiting for our own child.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let pid = unsafe { libc::wait4(child.id() as libc::pid_t, &mut status, 0, &mut usage) };
    let wall = started.elapsed().as_secs_f64();
    assert_eq!(pid, child.id() as libc::pid_t);
    let mut stdout = String::new();
    child.stdout.take().unwrap().read_to_string(&mut stdout).unwrap();
    let mut stderr = String::new();
    child.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
    assert!(libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0, "status {status}\n{stdout}\n{stderr}");
    let cpu = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    let cpu_s = cpu(usage.ru_utime) + cpu(usage.ru_stime);
    println!("rig noise --seconds 1, one SCHED_OTHER burner at duty 0.5: {cpu_s:.3} s of CPU in {wall:.3} s");
    assert!(stdout.contains("cpu noise: core 0 other duty 0.5 burst 10 ms periodic (noise.cpu.0"), "{stdout}");
    assert!(stdout.contains("noise.cpu.0 in effect: SCHED_OTHER"), "{stdout}");
    assert!(stdout.contains("noise.cpu.0: ") && stdout.contains(" bursts, "), "{stdout}");
    // Half a core for a second, within what holds on a loaded 2-core machine.
    assert!((0.1..0.8).contains(&cpu_s), "{cpu_s} s of CPU\n{stdout}");
    assert!(wall < 10.0, "took {wall} s");
}

#[test]
fn a_burner_on_a_core_that_does_not_exist_is_an_error_naming_its_field() {
    let dir = out_dir("nocore");
    let core = online_cores() + 3;
    let scenario = with_default(&dir, "nocore", &format!("[[noise.cpu]]\ncore = {core}\nduty = 0.5\nburst_ms = 1\n"));
    // The file itself is valid (cores are the machine's business)...
    let out = rig(&["check", scenario.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    // ...but neither `rig noise` nor a realtime run starts anything with it.
    let want = format!("noise.cpu.0.core: core {core} does not exist on this machine");
    let out = rig(&["noise", scenario.to_str().unwrap(), "--seconds", "1"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(String::from_utf8_lossy(&out.stderr).contains(&want), "{}", text(&out));
    let run = dir.join("run");
    let out = rig(&["run", scenario.to_str().unwrap(), "--duration", "1", "--out", run.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(String::from_utf8_lossy(&out.stderr).contains(&want), "{}", text(&out));
    assert!(!run.exists(), "the run folder was made before the check");
}

#[test]
fn rig_sim_and_lockstep_ignore_cpu_noise_with_a_note() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("ignored");
    let hog = scenario_path("noise-fifo-hog");
    let out = rig(&["sim", hog.to_str().unwrap(), "--duration", "0.2", "--no-log", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("[[noise.cpu]] (1 burner) is ignored by rig sim"), "{stderr}");
    let run = dir.join("lockstep");
    let run_id = format!("noise-lockstep-{}", std::process::id());
    let out = rig(&[
        "run",
        hog.to_str().unwrap(),
        "--mode",
        "lockstep",
        "--duration",
        "0.3",
        "--run-id",
        &run_id,
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("is ignored by lockstep runs"), "{stderr}");
    assert!(!stderr.contains("preempts"), "a lockstep run warned about noise it does not start: {stderr}");
    assert!(events(&run).iter().all(|e| !e.text().starts_with("cpu noise")));
}

/// The attitude loop's recorded timing of a 2 s realtime run.
fn attitude_timing(scenario: &Path, dir: &Path, run_id: &str) -> (Output, rig_metrics::timing::ProcessTiming) {
    let out = rig(&[
        "run",
        scenario.to_str().unwrap(),
        "--duration",
        "2",
        "--run-id",
        run_id,
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let t = summary(dir).timing.expect("timing");
    (out, t.processes["attitude-ctl"].clone())
}

#[test]
fn a_fifo_hog_above_the_attitude_loop_shows_in_its_timing() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if online_cores() < 2 {
        println!("skipped: the hog goes on core 1, and this machine has one core");
        return;
    }
    if !fifo_allowed() {
        println!("skipped: SCHED_FIFO is not permitted here (root or CAP_SYS_NICE), so no burner can preempt a loop");
        return;
    }
    let dir = out_dir("hog");
    let pid = std::process::id();
    // Without it, then with it: the same scenario but for the burner.
    let (_, quiet) = attitude_timing(&scenario_path("default"), &dir.join("quiet"), &format!("noise-quiet-{pid}"));
    let run_id = format!("noise-hog-{pid}");
    let run = dir.join("hog");
    let (out, hog) = attitude_timing(&scenario_path("noise-fifo-hog"), &run, &run_id);
    println!(
        "attitude loop over 2 s: without the hog wake latency max {:.0} us, p99 {:.0} us, {} stalls over 1 ms, \
         {} deadline misses; with it max {:.0} us, p99 {:.0} us, {} stalls over 1 ms, {} deadline misses",
        quiet.wake_latency.max_us,
        quiet.wake_latency.p99_us,
        quiet.stalls_over_1ms,
        quiet.deadline_misses,
        hog.wake_latency.max_us,
        hog.wake_latency.p99_us,
        hog.stalls_over_1ms,
        hog.deadline_misses
    );
    // Said before the run, on stderr and in the log.
    let stderr = String::from_utf8_lossy(&out.stderr);
    let warning =
        "noise.cpu.0 (SCHED_FIFO 90 on core 1) preempts the attitude loop (SCHED_FIFO 80) for up to 5 ms per burst";
    assert!(stderr.contains(warning), "{stderr}");
    let ev = events(&run);
    let said = |kind: u32, what: &str| ev.iter().any(|e| e.kind == kind && e.text().contains(what));
    assert!(said(event_kind::WARNING, warning), "{ev:?}");
    assert!(said(event_kind::STARTED, "cpu noise: core 1 fifo 90 duty 0.3 burst 5 ms periodic"), "{ev:?}");
    assert!(said(event_kind::STARTED, "noise.cpu.0 in effect: SCHED_FIFO priority 90 on core 1"), "{ev:?}");
    assert!(said(event_kind::STOPPING, "noise.cpu.0: "), "{ev:?}");
    // 5 ms bursts every 16.7 ms for 2 s: ~120 preemptions. The first release inside a burst waits
    // for its end (4 to 5 ms late); each burst is one stall of the loop.
    // (On a VM a host stall can make one quiet wake-up that late too; one in a hundred cannot be.)
    assert!(hog.wake_latency.max_us > 2000.0, "max wake latency {} us", hog.wake_latency.max_us);
    assert!(hog.wake_latency.p99_us > 2000.0, "p99 wake latency {} us", hog.wake_latency.p99_us);
    assert!(
        hog.stalls_over_1ms >= quiet.stalls_over_1ms + 20,
        "stalls over 1 ms: {} with the hog, {} without",
        hog.stalls_over_1ms,
        quiet.stalls_over_1ms
    );
    // Nothing of the run is left: no burner, no loop.
    let scenario_arg = run.join("scenario.toml").display().to_string();
    assert!(pids_with(&["noise", &scenario_arg]).is_empty(), "the noise process is still running");
    assert!(pids_with(&["--run-id", &run_id]).is_empty(), "rig processes are still running");
}

#[test]
fn a_killed_noise_process_fails_the_run_naming_it() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("kill");
    // A gentle SCHED_OTHER burner: nothing here needs real-time rights.
    let scenario =
        with_default(&dir, "gentle", "[[noise.cpu]]\ncore = 0\nduty = 0.1\nburst_ms = 1\ntiming = \"random\"\n");
    let run = dir.join("run");
    let run_id = format!("noise-kill-{}", std::process::id());
    let started = Instant::now();
    let child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["run", scenario.to_str().unwrap(), "--duration", "20", "--run-id", &run_id])
        .arg("--out")
        .arg(&run)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let scenario_arg = run.join("scenario.toml").display().to_string();
    let mut victim = None;
    for _ in 0..200 {
        std::thread::sleep(Duration::from_millis(50));
        if let Some(pid) = pids_with(&["noise", "--launched", &scenario_arg]).first().copied()
            && run.join("run.mcap").exists()
        {
            std::thread::sleep(Duration::from_millis(700));
            victim = Some(pid);
            break;
        }
    }
    let pid = victim.expect("the noise process appeared");
    // SAFETY: signalling a process this test's rig started.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("noise exited: killed by SIGKILL"), "{stderr}");
    assert!(started.elapsed() < Duration::from_secs(15), "the run went on without its noise");
    assert!(
        events(&run).iter().any(|e| e.kind == event_kind::PROCESS_EXIT && e.text().contains("noise exited")),
        "the log does not say the noise died"
    );
    assert!(pids_with(&["--run-id", &run_id]).is_empty(), "rig processes are still running");
}

#[test]
fn doctor_says_whether_stress_ng_is_installed() {
    let out = rig(&["doctor"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    match Command::new("stress-ng").arg("--version").output() {
        Ok(v) => {
            let version = String::from_utf8_lossy(&v.stdout)
                .split_whitespace()
                .skip_while(|w| *w != "version")
                .nth(1)
                .unwrap_or("?")
                .to_string();
            assert!(stdout.contains(&format!("stress-ng: installed (version {version})")), "{stdout}");
        }
        Err(_) => assert!(stdout.contains("stress-ng: not installed"), "{stdout}"),
    }
}
