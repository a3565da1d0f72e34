//! What a careless or hostile user does to run folders and sweeps: two runs in the same second, an
//! `--out` that holds a run, a sweep whose base is a FIFO or whose matrix is astronomically large,
//! Ctrl-C in a sweep.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{fresh_dir, rig, scenario_path};
use crate::rig::ONE_RIG_AT_A_TIME;

fn stderr(o: &std::process::Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// The `run folder:` / `summary:` line a command printed.
fn printed_folder(o: &std::process::Output) -> PathBuf {
    let out = String::from_utf8_lossy(&o.stdout);
    let line = out.lines().find_map(|l| l.strip_prefix("summary: ")).unwrap_or_else(|| panic!("{out}"));
    Path::new(line).parent().unwrap().to_path_buf()
}

#[test]
fn concurrent_sims_in_one_second_get_their_own_folders() {
    let d = fresh_dir("same-second");
    // Four at once, from the same working folder: the default `runs/<UTC second>-default`.
    let children: Vec<_> = (0..4)
        .map(|_| {
            Command::new(env!("CARGO_BIN_EXE_rig"))
                .args(["sim", "--duration", "0.5"])
                .current_dir(&d)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let outs: Vec<_> = children.into_iter().map(|c| c.wait_with_output().unwrap()).collect();
    let mut folders = vec![];
    for o in &outs {
        assert!(o.status.success(), "{}", stderr(o));
        folders.push(d.join(printed_folder(o)));
    }
    let distinct: std::collections::BTreeSet<&PathBuf> = folders.iter().collect();
    assert_eq!(distinct.len(), 4, "{folders:?}");
    for f in &folders {
        // Each log is whole and its own: it reads back, and its summary is the run's.
        let r = rig(&["report", f.join("run.mcap").to_str().unwrap()]);
        assert!(r.status.success(), "{}: {}", f.display(), stderr(&r));
        assert!(f.join("summary.json").is_file());
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn an_out_folder_holding_a_run_is_refused_unless_forced() {
    let d = fresh_dir("out-taken");
    let out = d.join("run");
    let o = out.to_str().unwrap();
    let first = rig(&["sim", "--duration", "0.5", "--out", o]);
    assert!(first.status.success(), "{}", stderr(&first));
    let log_before = std::fs::read(out.join("run.mcap")).unwrap();
    // `rig sim` and `rig run` (both modes) refuse it, and leave the earlier run as it was.
    let cases: [&[&str]; 3] = [
        &["sim", "--duration", "0.5", "--out", o],
        &["run", "--mode", "lockstep", "--duration", "0.5", "--out", o],
        &["run", "--duration", "0.5", "--out", o],
    ];
    for args in cases {
        let r = rig(args);
        let e = stderr(&r);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains("already holds a run") && e.contains("--force"), "{args:?}: {e}");
    }
    assert_eq!(std::fs::read(out.join("run.mcap")).unwrap(), log_before, "the earlier run is untouched");
    // With --force it is written over.
    let forced = rig(&["sim", "--duration", "1", "--out", o, "--force"]);
    assert!(forced.status.success(), "{}", stderr(&forced));
    let s = rig_metrics::Summary::from_json(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s.duration_s, 1.0);
    // A sweep's folder too.
    let sweep = d.join("sweep.toml");
    std::fs::write(
        &sweep,
        format!("name = \"s\"\nbase = \"{}\"\nduration_s = 0.2\n", scenario_path("default").display()),
    )
    .unwrap();
    let sw = d.join("sw");
    let first = rig(&["sweep", sweep.to_str().unwrap(), "--out", sw.to_str().unwrap()]);
    assert!(first.status.success(), "{}", stderr(&first));
    let again = rig(&["sweep", sweep.to_str().unwrap(), "--out", sw.to_str().unwrap()]);
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert!(stderr(&again).contains("already holds a run"), "{}", stderr(&again));
    let forced = rig(&["sweep", sweep.to_str().unwrap(), "--out", sw.to_str().unwrap(), "--force"]);
    assert!(forced.status.success(), "{}", stderr(&forced));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_lockstep_and_a_realtime_run_started_together_get_their_own_folders() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let d = fresh_dir("two-runs");
    let children: Vec<_> = ["lockstep", "realtime"]
        .into_iter()
        .map(|mode| {
            Command::new(env!("CARGO_BIN_EXE_rig"))
                .args(["run", "--mode", mode, "--duration", "0.5"])
                .current_dir(&d)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let mut folders = vec![];
    for c in children {
        let o = c.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let out = String::from_utf8_lossy(&o.stdout);
        let f = out.lines().find_map(|l| l.strip_prefix("run folder: ")).unwrap().to_string();
        folders.push(d.join(f));
    }
    assert_ne!(folders[0], folders[1]);
    for f in &folders {
        assert!(f.join("run.mcap").is_file() && f.join("summary.json").is_file(), "{}", f.display());
    }
    let _ = std::fs::remove_dir_all(&d);
}

fn mkfifo(path: &Path) {
    let c = std::ffi::CString::new(path.to_str().unwrap()).unwrap();
    // SAFETY: a valid C string.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
}

#[test]
fn a_fifo_in_place_of_a_file_is_refused_at_once() {
    let d = fresh_dir("fifo");
    let fifo = d.join("base.toml");
    mkfifo(&fifo);
    let sweep = d.join("sweep.toml");
    std::fs::write(&sweep, "name = \"s\"\nbase = \"base.toml\"\nduration_s = 0.2\n").unwrap();
    let fifo_sweep = d.join("fifo-sweep.toml");
    mkfifo(&fifo_sweep);
    let (o1, o2) = (d.join("o"), d.join("o2"));
    // (arguments, what the error names)
    let cases: [(Vec<&str>, &str); 4] = [
        (vec!["sweep", sweep.to_str().unwrap(), "--out", o1.to_str().unwrap()], "base.toml"),
        (vec!["sweep", fifo_sweep.to_str().unwrap()], "fifo-sweep.toml"),
        (vec!["sim", fifo.to_str().unwrap(), "--out", o2.to_str().unwrap()], "base.toml"),
        (vec!["check", fifo.to_str().unwrap()], "base.toml"),
    ];
    for (args, names) in cases {
        let started = Instant::now();
        let mut child = Command::new(env!("CARGO_BIN_EXE_rig"))
            .args(&args)
            .current_dir(&d)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // A reader blocked on the FIFO would never end: give it 20 s, then kill it and fail.
        while child.try_wait().unwrap().is_none() && started.elapsed() < Duration::from_secs(20) {
            std::thread::sleep(Duration::from_millis(20));
        }
        if child.try_wait().unwrap().is_none() {
            let _ = child.kill();
            panic!("{args:?}: still blocked on the FIFO after 20 s");
        }
        let o = child.wait_with_output().unwrap();
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(names) && e.contains("FIFO"), "{args:?}: {e}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_sweep_too_large_to_hold_is_refused_before_it_allocates() {
    let d = fresh_dir("huge-sweep");
    let base = scenario_path("default");
    // (sweep file's extra lines, what the error names)
    let cases = [
        ("seeds = 1000000000\n", "seeds: 1000000000 is more than the 100000 runs"),
        ("[uncertainty]\nmonte_carlo = { draws = 4000000000 }\n", "uncertainty.monte_carlo.draws: 4000000000"),
        ("seeds = 1000\n[uncertainty]\nmonte_carlo = { draws = 101 }\n", "the matrix has 101000 runs"),
        ("seeds = 60000\n[uncertainty]\ncorners = [\"base\", \"light\"]\n", "the matrix has 120000 runs"),
    ];
    for (i, (extra, says)) in cases.into_iter().enumerate() {
        let file = d.join(format!("s{i}.toml"));
        let axes: String =
            (0..3).map(|a| format!("[[axis]]\nname = \"a{a}\"\n[[axis.values]]\nname = \"v\"\n")).collect();
        std::fs::write(&file, format!("name = \"s\"\nbase = \"{}\"\n{extra}{axes}", base.display())).unwrap();
        let o = rig(&["sweep", file.to_str().unwrap(), "--out", d.join(format!("o{i}")).to_str().unwrap()]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{extra}: {e}");
        assert!(e.contains(says) && !e.contains("memory allocation"), "{extra}: {e}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// A lockstep sweep of two 3 s runs, one at a time, and the run folder of its first run.
fn start_sweep(d: &Path) -> (std::process::Child, PathBuf) {
    let file = d.join("sweep.toml");
    std::fs::write(
        &file,
        format!(
            "name = \"s\"\nbase = \"{}\"\nmode = \"lockstep\"\nduration_s = 3.0\nseeds = 2\njobs = 1\n",
            scenario_path("default").display()
        ),
    )
    .unwrap();
    let out = d.join("out");
    let child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["sweep", file.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    (child, out)
}

/// Waits until the first run's recorder has written its log's header: the run is in flight.
fn wait_in_flight(out: &Path) {
    let log = out.join("runs").join("0000").join("run.mcap");
    let until = Instant::now() + Duration::from_secs(60);
    while !log.is_file() {
        assert!(Instant::now() < until, "the first run never started");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn sigint(child: &std::process::Child) {
    // SAFETY: a signal to our own child.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
}

fn statuses(out: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(out.join("runs.csv")).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = head.iter().position(|h| *h == "status").unwrap();
    lines.map(|l| l.split(',').nth(col).unwrap().to_string()).collect()
}

#[test]
fn sweep_ctrl_c_lets_the_run_in_flight_finish_and_a_second_stops_it() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // One Ctrl-C: the run in flight finishes and is kept (status ok); no other run starts.
    let d = fresh_dir("sweep-ctrl-c");
    let (child, out) = start_sweep(&d);
    wait_in_flight(&out);
    sigint(&child);
    let o = child.wait_with_output().unwrap();
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(130), "{e}");
    assert!(e.contains("the runs in flight finish"), "{e}");
    assert_eq!(statuses(&out), vec!["ok"], "{e}");
    assert!(!out.join("runs").join("0001").exists(), "no run starts after Ctrl-C");
    // Two: the run in flight stops, and is `interrupted`, not `failed`.
    let d = fresh_dir("sweep-ctrl-c-twice");
    let (child, out) = start_sweep(&d);
    wait_in_flight(&out);
    sigint(&child);
    std::thread::sleep(Duration::from_millis(200));
    sigint(&child);
    let o = child.wait_with_output().unwrap();
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(130), "{e}");
    assert_eq!(statuses(&out), vec!["interrupted"], "{e}");
    assert!(e.contains("0 failed") && e.contains("1 stopped in flight"), "{e}");
}

#[test]
fn rewriting_a_finished_log_replaces_it_whole_or_not_at_all() {
    let d = fresh_dir("rewrite-log");
    let out = d.join("run");
    let o = rig(&["sim", "--duration", "0.5", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let log = out.join("run.mcap");
    let meta = |v: &str| std::iter::once(("k".to_string(), v.to_string())).collect();
    rig_analysis::report::add_metadata(&log, "rig.test", meta("1")).unwrap();
    let part = out.join("run.mcap.part");
    assert!(!part.exists(), "the new file is renamed over the old one");
    let rewritten = std::fs::read(&log).unwrap();
    let read = rig_recorder::read::read(&rewritten).unwrap();
    assert!(read.finished && read.metadata["rig.test"]["k"] == "1");
    // A rewrite that cannot be written leaves the log as it was, byte for byte.
    std::fs::create_dir(&part).unwrap();
    assert!(rig_analysis::report::add_metadata(&log, "rig.test", meta("2")).is_err());
    assert_eq!(std::fs::read(&log).unwrap(), rewritten);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn processes_killed_while_starting_leave_nothing_the_next_run_cannot_clean() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let d = fresh_dir("early-kill");
    let scenario = scenario_path("default");
    // Every role, SIGKILLed from 0 to 60 ms after it started: inside iceoryx2's node creation,
    // its first services and ports, its wait for the run.
    let delays_ms = [0u64, 1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 60];
    for role in ["plant", "attitude-ctl", "position-ctl", "recorder"] {
        for (i, ms) in delays_ms.iter().enumerate() {
            let mut cmd = Command::new(env!("CARGO_BIN_EXE_rig"));
            cmd.args([role, "--run-id", &format!("early{}{i}", std::process::id()), "--scenario"]).arg(&scenario);
            if role == "recorder" {
                cmd.arg("--out").arg(&d);
            }
            let mut child = cmd.stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
            std::thread::sleep(Duration::from_millis(*ms));
            let _ = child.kill();
            let _ = child.wait();
        }
    }
    // Details left without a node count as leftovers once 2 s old.
    std::thread::sleep(Duration::from_millis(2100));
    let c = rig_runtime::stale::cleanup(Duration::from_secs(2));
    assert!(c.left.is_empty(), "left: {:?}", c.left);
    let dead = rig_runtime::stale::survey();
    assert!(dead.iter().all(|n| n.cleanable), "{dead:?}");
    assert!(rig_runtime::stale::orphan_details(Duration::from_secs(2)).is_empty());
    // And the next run starts cleanly, with nothing it cannot clean.
    let o = rig(&["run", "--mode", "lockstep", "--duration", "0.2", "--out", d.join("next").to_str().unwrap()]);
    let e = stderr(&o);
    assert!(o.status.success() && !e.contains("could not be cleaned"), "{e}");
    let doctor = String::from_utf8_lossy(&rig(&["doctor"]).stdout).to_string();
    assert!(!doctor.contains("cannot be cleaned automatically"), "{doctor}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_remote_run_that_would_let_anyone_in_stops_before_it_starts() {
    use std::os::unix::fs::PermissionsExt as _;
    let d = fresh_dir("remote-auth");
    let secret = |name: &str, text: &str, mode: u32| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
        p
    };
    let (empty, blank, loose, good) = (
        secret("empty", "", 0o600),
        secret("blank", "\n \n", 0o600),
        secret("loose", "fc:pw\n", 0o644),
        secret("good", "fc:pw\n", 0o600),
    );
    let base = std::fs::read_to_string(scenario_path("default")).unwrap();
    // ([remote] lines, what the error says)
    let cases = [
        (format!("peers_file = \"{}\"", empty.display()), "names no peer"),
        (format!("peers_file = \"{}\"", blank.display()), "names no peer"),
        (format!("peers_file = \"{}\"", loose.display()), "chmod 600"),
        ("listen = \"tcp/0:7447\"".to_string(), "listen_on_all_interfaces"),
        ("listen = \"tcp/[::0]:7447\"".to_string(), "listen_on_all_interfaces"),
        ("listen = \"tcp/0.0.0.0:7447\"\nlisten_on_all_interfaces = true".to_string(), "no remote.peers_file"),
        ("listen = \"tcp/10.0.0.1:7447\"".to_string(), "no remote.peers_file"),
    ];
    for (i, (remote, says)) in cases.iter().enumerate() {
        let file = d.join(format!("s{i}.toml"));
        std::fs::write(&file, format!("{base}\n[remote]\n{remote}\n")).unwrap();
        let started = Instant::now();
        let o = rig(&[
            "run",
            file.to_str().unwrap(),
            "--remote",
            "attitude",
            "--out",
            d.join(format!("o{i}")).to_str().unwrap(),
        ]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{remote}: {e}");
        assert!(e.contains(says) && !e.contains("waiting up to"), "{remote}: {e}");
        assert!(started.elapsed() < Duration::from_secs(20), "{remote}: refused before anything starts");
    }
    // rig join refuses a password file others can read, before it connects anywhere.
    let pw = secret("pw", "pw\n", 0o640);
    let o = rig(&[
        "join",
        "--run-id",
        "x",
        "--connect",
        "tcp/127.0.0.1:9",
        "--user",
        "fc",
        "--password-file",
        pw.to_str().unwrap(),
    ]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains(&format!("chmod 600 {}", pw.display())), "{e}");
    let _ = good;
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn live_beyond_loopback_warns_at_start_naming_what_is_exposed() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let d = fresh_dir("live-warning");
    let o = rig(&[
        "run",
        "--mode",
        "lockstep",
        "--duration",
        "0.2",
        "--out",
        d.join("r").to_str().unwrap(),
        "--live=0.0.0.0:0",
    ]);
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    assert!(
        e.contains("warning: --live 0.0.0.0:0 serves the run to every host")
            && e.contains("no TLS and no authentication")
            && e.contains("rotor commands"),
        "{e}"
    );
    let o = rig(&[
        "run",
        "--mode",
        "lockstep",
        "--duration",
        "0.2",
        "--out",
        d.join("l").to_str().unwrap(),
        "--live=127.0.0.1:0",
    ]);
    assert!(o.status.success() && !stderr(&o).contains("no TLS"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&d);
}

/// A reduced log's figures come from its `rig.summary` record: `rig report` gives the run's own
/// summary, and a record that is no summary is a clear error naming the file, never figures
/// from the thinned samples.
#[test]
fn a_reduced_logs_report_is_its_runs_summary_and_a_bad_summary_record_is_named() {
    let d = fresh_dir("reduced-report");
    let scenario = d.join("soak.toml");
    let default = std::fs::read_to_string(scenario_path("default")).unwrap();
    std::fs::write(&scenario, format!("{default}\n[log]\nmax_rate_hz = 50\n")).unwrap();
    let out = d.join("run");
    let o = rig(&["sim", scenario.to_str().unwrap(), "--duration", "2", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let log = out.join("run.mcap");
    let json = d.join("report.json");
    let o = rig(&["report", log.to_str().unwrap(), "--json", json.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let strip = |p: &Path| {
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
        v.as_object_mut().unwrap().remove("wall");
        v
    };
    assert_eq!(strip(&json), strip(&out.join("summary.json")));
    let meta = std::iter::once(("summary".to_string(), "{\"not\": \"a summary\"}".to_string())).collect();
    rig_analysis::report::add_metadata(&log, rig_recorder::SUMMARY_METADATA, meta).unwrap();
    let o = rig(&["report", log.to_str().unwrap()]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains(log.to_str().unwrap()) && e.contains("`rig.summary` metadata is not a summary"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}
