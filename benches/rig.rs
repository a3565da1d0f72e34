//! `cargo bench --bench rig`: the rig's loops against the machine, figures only.
//!
//! 1. The attitude loop's wake latency (SCHED_FIFO 80, core 1, 1 kHz, inside a full realtime run)
//!    against cyclictest at the same period, priority and core, in alternating blocks, idle and
//!    under `stress-ng --cpu 2`, once with both sides holding /dev/cpu_dma_latency at 0 (cyclictest's
//!    default; the rig's `[rig] cpu_dma_latency_us = 0`) and once with both leaving it alone
//!    (cyclictest `--laptop`), so both always see the same power-management setting. The hybrid wake (sleep, then
//!    spin the last 100 us) is run as a third side, with its overrun share.
//! 2. The real-time factor of `rig run --mode lockstep` on the default scenario, recorder included.
//! 3. The attitude loop's wake-latency p99 with the recorder logging vs not, alternating
//!    (`cargo bench --bench rig -- recorder` runs only this).
//!
//! Needs `scripts/setup.sh` (rt-tests, stress-ng); says so and skips what it cannot run.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::Instant;

use rig_metrics::Summary;

const BLOCKS: usize = 5;
const BLOCK_S: u64 = 5;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() { f64::NAN } else { v[v.len() / 2] }
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rig-bench-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `(p99 us of wakes that slept, stalls over 1 ms, samples, overrun share)` of the attitude loop in one rig run.
fn rig_block(extra: &str, dir: &Path) -> Option<(f64, u64, u64, f64)> {
    let scenario = dir.join("s.toml");
    let src = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/default.toml")).unwrap();
    std::fs::write(&scenario, format!("{src}\n{extra}")).unwrap();
    let out = dir.join("run");
    let _ = std::fs::remove_dir_all(&out);
    let status = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["run", scenario.to_str().unwrap(), "--duration", &BLOCK_S.to_string(), "--out", out.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .ok()?;
    if !status.success() {
        return None;
    }
    let s = Summary::from_json(&std::fs::read_to_string(out.join("summary.json")).ok()?)?;
    let a = s.timing?.processes.get("attitude-ctl")?.clone();
    Some((
        a.wake_latency.p99_us,
        a.stalls_over_1ms,
        a.wake_latency.count,
        a.spin_overruns as f64 / a.cycles.max(1) as f64,
    ))
}

/// `(p99 us, stalls over 1 ms, samples)` of one cyclictest block at the attitude loop's core,
/// priority and period (`rig_machine::baseline::cyclictest`, which `rig baseline` runs too).
fn cyclictest_block(pm_qos: bool) -> Option<(f64, u64, u64)> {
    let run = rig_machine::baseline::cyclictest("attitude-ctl", 1, Some(80), 1000, BLOCK_S as f64, pm_qos.then_some(0));
    run.latency.map(|p| (p.p99_us, run.stalls_over_1ms, p.count))
}

fn condition(name: &str, stress: bool, pm_qos: bool) {
    let qos = if pm_qos { "[rig]\ncpu_dma_latency_us = 0\n" } else { "" };
    let dir = tmp(name);
    let mut hog: Option<Child> = None;
    if stress {
        match Command::new("stress-ng")
            .args(["--cpu", "2", "--cpu-method", "matrixprod", "--seed", "1", "--timeout", "600s", "--quiet"])
            .spawn()
        {
            Ok(c) => hog = Some(c),
            Err(_) => {
                println!("{name}: skipped, stress-ng is not installed (scripts/setup.sh)");
                return;
            }
        }
        std::thread::sleep(std::time::Duration::from_secs(1));
    }
    let (mut rig_p99, mut cyc_p99, mut hyb_p99, mut hyb_over) = (vec![], vec![], vec![], vec![]);
    let (mut rig_late, mut cyc_late, mut hyb_late, mut rig_n, mut cyc_n) = (0, 0, 0, 0, 0);
    for b in 0..BLOCKS {
        let r = rig_block(qos, &dir);
        let c = cyclictest_block(pm_qos);
        let h = rig_block(&format!("{qos}[rig.attitude]\nwake = {{ hybrid = {{ spin_us = 100 }} }}\n"), &dir);
        println!(
            "  {name} block {b}: rig sleep p99 {}, cyclictest p99 {}, rig hybrid p99 {}",
            r.map_or("-".into(), |r| format!("{:.0} us (n={}, >1ms {})", r.0, r.2, r.1)),
            c.map_or("- (cyclictest not installed)".into(), |c| format!("{:.0} us (n={}, >1ms {})", c.0, c.2, c.1)),
            h.map_or("-".into(), |h| format!("{:.0} us (>1ms {}, overruns {:.1} %)", h.0, h.1, 100.0 * h.3)),
        );
        if let Some(r) = r {
            rig_p99.push(r.0);
            rig_late += r.1;
            rig_n += r.2;
        }
        if let Some(c) = c {
            cyc_p99.push(c.0);
            cyc_late += c.1;
            cyc_n += c.2;
        }
        if let Some(h) = h {
            hyb_p99.push(h.0);
            hyb_late += h.1;
            hyb_over.push(h.3);
        }
    }
    if let Some(mut h) = hog {
        let _ = h.kill();
        let _ = h.wait();
    }
    let (r, c) = (median(rig_p99), median(cyc_p99));
    println!(
        "{name}: median block p99: rig sleeping wake {r:.0} us, cyclictest {c:.0} us, ratio {:.2} (target <= 1.2); hybrid {:.0} us, overrun share {:.2} %",
        r / c,
        median(hyb_p99),
        100.0 * median(hyb_over)
    );
    println!(
        "{name}: stalls over 1 ms (each counted once, as cyclictest counts them): rig {rig_late} in {rig_n} cycles, cyclictest {cyc_late} in {cyc_n}, hybrid {hyb_late}"
    );
}

fn lockstep_rtf() {
    let dir = tmp("lockstep");
    let (mut whole, mut flight) = (vec![], vec![]);
    for i in 0..5 {
        let out = dir.join(format!("run{i}"));
        let t = Instant::now();
        let ok = Command::new(env!("CARGO_BIN_EXE_rig"))
            .args(["run", "--mode", "lockstep", "--out", out.to_str().unwrap()])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        let wall = t.elapsed().as_secs_f64();
        if ok {
            whole.push(10.0 / wall);
            if let Some(w) = std::fs::read_to_string(out.join("summary.json"))
                .ok()
                .and_then(|t| Summary::from_json(&t))
                .and_then(|s| s.wall)
            {
                flight.push(w.real_time_factor);
            }
        }
    }
    let fmt = |v: &[f64]| v.iter().map(|r| format!("{r:.1}")).collect::<Vec<_>>().join(", ");
    println!(
        "lockstep, default scenario (10 s, recorder included), {} runs: flight (start to the plant's end) median {:.1}x real time [{}]; whole command with process start and stop median {:.1}x [{}] (target >= 20x)",
        whole.len(),
        median(flight.clone()),
        fmt(&flight),
        median(whole.clone()),
        fmt(&whole)
    );
}

/// The attitude loop's wake-latency p99 with the recorder logging vs not (`[rig] log = false`:
/// it still takes and summarises every message), in alternating runs, PM QoS 0.
fn recorder_on_off() {
    let dir = tmp("recorder");
    let (mut on, mut off) = (vec![], vec![]);
    for b in 0..BLOCKS {
        let a = rig_block("[rig]\ncpu_dma_latency_us = 0\n", &dir);
        let n = rig_block("[rig]\ncpu_dma_latency_us = 0\nlog = false\n", &dir);
        println!(
            "  recorder block {b}: logging p99 {}, not logging p99 {}",
            a.map_or("-".into(), |a| format!("{:.0} us", a.0)),
            n.map_or("-".into(), |n| format!("{:.0} us", n.0))
        );
        on.extend(a.map(|a| a.0));
        off.extend(n.map(|n| n.0));
    }
    let range = |v: &[f64]| (v.iter().cloned().fold(f64::MAX, f64::min), v.iter().cloned().fold(0.0, f64::max));
    let (a, b) = (range(&on), range(&off));
    println!(
        "recorder: attitude wake p99 median with logging {:.0} us (range {:.0}-{:.0}), without {:.0} us (range {:.0}-{:.0}), ratio {:.2}",
        median(on.clone()),
        a.0,
        a.1,
        median(off.clone()),
        b.0,
        b.1,
        median(on) / median(off)
    );
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    if std::env::args().any(|a| a == "recorder") {
        recorder_on_off();
        return;
    }
    lockstep_rtf();
    println!("loops: {BLOCKS} alternating blocks of {BLOCK_S} s per side");
    // Both sides hold /dev/cpu_dma_latency at 0 (cyclictest's default), then both leave it alone.
    condition("idle, PM QoS 0", false, true);
    condition("stress-ng --cpu 2, PM QoS 0", true, true);
    condition("idle, PM QoS untouched", false, false);
    condition("stress-ng --cpu 2, PM QoS untouched", true, false);
    recorder_on_off();
}
