//! `cargo bench --bench long_run`: peak memory and wall time of long runs against short ones,
//! figures only. Each command runs as a child of this benchmark; its peak resident set is the
//! kernel's `ru_maxrss` for it (with `rig run`, the largest of the launcher and the processes it
//! started and waited for: plant, loops, recorder).
//!
//! 1. `rig sim` of the default scenario (`--duration` each of `SIM_S`, default `10,1800`);
//! 2. `rig run --mode lockstep` (`LOCKSTEP_S`, default `10,1800`);
//! 3. `rig report` of each of those logs up to `REPORT_MAX_S` of flight (default 1800);
//! 4. a realtime `rig run` (`REALTIME_S`, default `10,120`: realtime runs take their duration in
//!    wall time) and `rig sim --schedule-from` of each of its logs.
//!
//! `RIG_BIN` measures another build of `rig` (an older revision, for before-and-after figures);
//! the default is this build's. Runs go to a temporary folder, removed at the end.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

/// Wall time, peak RSS and whether the command succeeded.
struct Measured {
    wall_s: f64,
    max_rss_mb: f64,
    ok: bool,
}

fn measure(bin: &Path, args: &[&str]) -> Measured {
    let started = Instant::now();
    let child = Command::new(bin).args(args).stdout(Stdio::null()).stderr(Stdio::piped()).spawn();
    let Ok(mut child) = child else {
        return Measured { wall_s: 0.0, max_rss_mb: 0.0, ok: false };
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
    let stderr = reader.join().unwrap_or_default();
    let ok = r == pid && libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0;
    if !ok {
        eprintln!("  {} {} failed:\n{}", bin.display(), args.join(" "), stderr.trim_end());
    }
    Measured { wall_s, max_rss_mb: usage.ru_maxrss as f64 / 1024.0, ok }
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
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let bin = std::env::var_os("RIG_BIN").map_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_rig")), PathBuf::from);
    let dir = std::env::temp_dir().join(format!("rig-bench-long-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a temporary folder");
    let report_max = list("REPORT_MAX_S", "1800").first().copied().unwrap_or(1800);
    println!("rig: {}", bin.display());
    let mut logs = vec![];
    for s in list("SIM_S", "10,1800") {
        let out = dir.join(format!("sim-{s}"));
        let m = measure(&bin, &["sim", "--duration", &s.to_string(), "--out", out.to_str().unwrap()]);
        row("rig sim", s, &m);
        logs.push(("rig report (sim log)", s, out.join("run.mcap")));
    }
    for s in list("LOCKSTEP_S", "10,1800") {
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
