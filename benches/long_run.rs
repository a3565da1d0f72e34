//! `cargo bench --bench long_run`: peak memory and wall time of long runs against short ones,
//! figures only. Each command runs as a child of this benchmark; its peak resident set is the
//! kernel's `ru_maxrss` for it (with `rig run`, the largest of the launcher and the processes it
//! started and waited for: plant, loops, recorder). A `rig run` row also gives each process's
//! own peak (`VmHWM` of `/proc/PID/status`, sampled every 20 ms while it runs: the recorder's
//! peak, drawing the plots at the end, lasts far longer than that).
//!
//! 1. `rig sim` of the default scenario (`--duration` each of `SIM_S`, default `60,3600`: 60 s
//!    against an hour of flight, the comparison of issue 26);
//! 2. `rig run --mode lockstep` (`LOCKSTEP_S`, default `60,3600`);
//! 3. `rig report` of each of those logs up to `REPORT_MAX_S` of flight (default 3600);
//! 4. a realtime `rig run` (`REALTIME_S`, default `10,120`: realtime runs take their duration in
//!    wall time) and `rig sim --schedule-from` of each of its logs.
//!
//! `RIG_BIN` measures another build of `rig` (an older revision, for before-and-after figures);
//! the default is this build's. Runs go to a temporary folder, removed at the end.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Wall time, peak RSS and whether the command succeeded.
struct Measured {
    wall_s: f64,
    max_rss_mb: f64,
    ok: bool,
    /// The peak of each process the command started, by its subcommand (`recorder`, `plant`...).
    children: BTreeMap<String, f64>,
}

/// `VmHWM` (peak resident set) of `pid`, MB, while it lives.
fn vm_hwm_mb(pid: u32) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    Some(line.split_whitespace().nth(1)?.parse::<f64>().ok()? / 1024.0)
}

/// The processes whose parent is `parent`: (pid, subcommand, the word after the executable).
fn children_of(parent: u32) -> Vec<(u32, String)> {
    let Ok(dir) = std::fs::read_dir("/proc") else { return vec![] };
    dir.filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            // `pid (comm) state ppid ...`: comm may hold spaces, so count from its closing paren.
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
            let after = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
            after.split_whitespace().nth(1).and_then(|p| p.parse::<u32>().ok()) == Some(parent)
        })
        .map(|pid| {
            let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            let role = cmdline.split(|b| *b == 0).nth(1).map(|w| String::from_utf8_lossy(w).into_owned());
            (pid, role.unwrap_or_else(|| "?".into()))
        })
        .collect()
}

fn measure(bin: &Path, args: &[&str]) -> Measured {
    let started = Instant::now();
    let child = Command::new(bin).args(args).stdout(Stdio::null()).stderr(Stdio::piped()).spawn();
    let Ok(mut child) = child else {
        return Measured { wall_s: 0.0, max_rss_mb: 0.0, ok: false, children: BTreeMap::new() };
    };
    // Each started process's own peak, sampled until the command ends.
    let done = Arc::new(AtomicBool::new(false));
    let sampler = {
        let (done, parent) = (done.clone(), child.id());
        std::thread::spawn(move || {
            let mut peaks: BTreeMap<String, f64> = BTreeMap::new();
            while !done.load(Ordering::Relaxed) {
                for (pid, role) in children_of(parent) {
                    if let Some(mb) = vm_hwm_mb(pid) {
                        let peak = peaks.entry(role).or_insert(0.0);
                        *peak = peak.max(mb);
                    }
                }
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            peaks
        })
    };
    // Read stderr on a thread so a chatty child never blocks on a full pipe.
    let mut err = child.stderr.take().expect("piped");
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut err, &mut s);
        s
    });
    let mut status = 0;
    // SAFETY: plain wait4 on our own child, into zeroed out-parameters.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let pid = child.id() as libc::pid_t;
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    let wall_s = started.elapsed().as_secs_f64();
    done.store(true, Ordering::Relaxed);
    let children = sampler.join().unwrap_or_default();
    let stderr = reader.join().unwrap_or_default();
    let ok = r == pid && libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0;
    if !ok {
        eprintln!("  {} {} failed:\n{}", bin.display(), args.join(" "), stderr.trim_end());
    }
    Measured { wall_s, max_rss_mb: usage.ru_maxrss as f64 / 1024.0, ok, children }
}

fn list(var: &str, default: &str) -> Vec<u64> {
    std::env::var(var).unwrap_or_else(|_| default.into()).split(',').filter_map(|s| s.trim().parse().ok()).collect()
}

fn row(what: &str, flight_s: u64, m: &Measured) {
    println!(
        "{what:<34} {flight_s:>6} s  wall {:>8.2} s  ({:>7.2} ms per flight s)  peak RSS {:>8.1} MB{}",
        m.wall_s,
        1e3 * m.wall_s / flight_s.max(1) as f64,
        m.max_rss_mb,
        if m.ok { "" } else { "  FAILED" }
    );
    if !m.children.is_empty() {
        let each: Vec<String> = m.children.iter().map(|(role, mb)| format!("{role} {mb:.1} MB")).collect();
        println!("{:<34} {:>6}    peak RSS of each process: {}", "", "", each.join(", "));
    }
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let bin = std::env::var_os("RIG_BIN").map_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_rig")), PathBuf::from);
    let dir = std::env::temp_dir().join(format!("rig-bench-long-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a temporary folder");
    let report_max = list("REPORT_MAX_S", "3600").first().copied().unwrap_or(3600);
    println!("rig: {}", bin.display());
    let mut logs = vec![];
    for s in list("SIM_S", "60,3600") {
        let out = dir.join(format!("sim-{s}"));
        let m = measure(&bin, &["sim", "--duration", &s.to_string(), "--out", out.to_str().unwrap()]);
        row("rig sim", s, &m);
        logs.push(("rig report (sim log)", s, out.join("run.mcap")));
    }
    for s in list("LOCKSTEP_S", "60,3600") {
        let out = dir.join(format!("lockstep-{s}"));
        let m =
            measure(&bin, &["run", "--mode", "lockstep", "--duration", &s.to_string(), "--out", out.to_str().unwrap()]);
        row("rig run --mode lockstep", s, &m);
        logs.push(("rig report (lockstep log)", s, out.join("run.mcap")));
    }
    for (what, s, log) in &logs {
        if *s <= report_max && log.exists() {
            let size = std::fs::metadata(log).map_or(0, |m| m.len());
            let m = measure(&bin, &["report", log.to_str().unwrap()]);
            row(&format!("{what} {:.0} MB", size as f64 / 1e6), *s, &m);
        }
    }
    for s in list("REALTIME_S", "10,120") {
        let out = dir.join(format!("realtime-{s}"));
        let m = measure(&bin, &["run", "--duration", &s.to_string(), "--out", out.to_str().unwrap()]);
        row("rig run (realtime)", s, &m);
        let replay = dir.join(format!("replay-{s}"));
        let log = out.join("run.mcap");
        let m = measure(&bin, &["sim", "--schedule-from", log.to_str().unwrap(), "--out", replay.to_str().unwrap()]);
        row("rig sim --schedule-from", s, &m);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
