//! `rig doctor`: what this machine allows for real-time runs, and what to change.

use std::fmt::Write as _;

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path).ok().map(|s| s.trim().to_string())
}

fn rlimit(resource: libc::__rlimit_resource_t) -> Option<(u64, u64)> {
    let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: valid out-pointer.
    (unsafe { libc::getrlimit(resource, &mut r) } == 0).then_some((r.rlim_cur, r.rlim_max))
}

fn fmt_limit(v: u64) -> String {
    if v == libc::RLIM_INFINITY { "unlimited".into() } else { v.to_string() }
}

/// The report.
pub fn report() -> String {
    let mut o = String::new();
    let cores = rig_runtime::placement::cores();
    let _ = writeln!(
        o,
        "cores: {cores}{}",
        if cores < 2 { "  (the default placement wants 2: attitude alone on core 1)" } else { "" }
    );
    let version = read("/proc/version").unwrap_or_default();
    let preempt = if version.contains("PREEMPT_RT") {
        "PREEMPT_RT (fully preemptible)"
    } else if version.contains("PREEMPT_DYNAMIC") || version.contains("PREEMPT ") {
        "preemptible, not PREEMPT_RT: expect wake-up tails of tens of us, more on a VM"
    } else {
        "not preemptible (server kernel): expect long wake-up tails"
    };
    let _ = writeln!(o, "kernel: {}", version.split_whitespace().take(3).collect::<Vec<_>>().join(" "));
    let _ = writeln!(o, "preemption: {preempt}");
    if let Some(p) = read("/sys/kernel/realtime") {
        let _ = writeln!(o, "/sys/kernel/realtime: {p}");
    }
    // SCHED_FIFO: try it on a throwaway thread.
    let fifo = std::thread::spawn(|| {
        let r = rig_runtime::rt::apply(&rig_runtime::rt::RtRequest { fifo_priority: Some(80), ..Default::default() });
        r.warnings.is_empty()
    })
    .join()
    .unwrap_or(false);
    let rtprio = rlimit(libc::RLIMIT_RTPRIO);
    let _ = writeln!(
        o,
        "SCHED_FIFO 80: {}  (RLIMIT_RTPRIO {})",
        if fifo {
            "allowed"
        } else {
            "REFUSED: run as root, `setcap cap_sys_nice+ep` the binary, or raise rtprio in /etc/security/limits.conf"
        },
        rtprio.map_or("?".into(), |(c, m)| format!("{} / {}", fmt_limit(c), fmt_limit(m)))
    );
    let runtime = read("/proc/sys/kernel/sched_rt_runtime_us").and_then(|v| v.parse::<i64>().ok());
    let period = read("/proc/sys/kernel/sched_rt_period_us").and_then(|v| v.parse::<i64>().ok());
    if let (Some(r), Some(p)) = (runtime, period) {
        let share = if r < 0 { 100.0 } else { 100.0 * r as f64 / p as f64 };
        let _ = writeln!(
            o,
            "RT throttling: sched_rt_runtime_us {r} of {p} ({share:.0} %): a SCHED_FIFO hog above the loops gets stalled, with them, for the rest of each period{}",
            if r < 0 { " (disabled)" } else { "" }
        );
    }
    let memlock = rlimit(libc::RLIMIT_MEMLOCK);
    let _ = writeln!(
        o,
        "mlock limit: {}{}",
        memlock.map_or("?".into(), |(c, _)| fmt_limit(c)),
        match memlock {
            Some((c, _)) if c != libc::RLIM_INFINITY && c < 64 << 20 =>
                "  (low: raise it with `ulimit -l unlimited` or memlock in limits.conf)",
            _ => "",
        }
    );
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    let shm = std::ffi::CString::new("/dev/shm").expect("no NUL");
    // SAFETY: valid path and out-pointer.
    if unsafe { libc::statvfs(shm.as_ptr(), &mut st) } == 0 {
        let free = st.f_bavail as u64 * st.f_frsize as u64;
        let _ = writeln!(
            o,
            "/dev/shm free: {} MiB{}",
            free >> 20,
            if free < 256 << 20 { "  (low: a run maps about 100 MiB)" } else { "" }
        );
    }
    let idle = read("/sys/devices/system/cpu/cpuidle/current_driver").unwrap_or_else(|| "none".into());
    let governor = read("/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor").unwrap_or_else(|| "n/a".into());
    let _ = writeln!(o, "cpuidle driver: {idle}; cpufreq governor: {governor}");
    let _ = writeln!(
        o,
        "PM QoS: {}",
        if std::path::Path::new("/dev/cpu_dma_latency").exists() {
            "/dev/cpu_dma_latency exists (cyclictest holds it at 0 unless --laptop; the rig leaves it alone)"
        } else {
            "/dev/cpu_dma_latency absent"
        }
    );
    let (alive, dead) = rig_runtime::bus::list_nodes();
    let _ = writeln!(o, "rig processes on this machine: {alive} alive, {} dead{}", dead.len(), dead_nodes_note());
    let stress = std::process::Command::new("stress-ng").arg("--version").output().ok();
    let cyclictest = std::process::Command::new("cyclictest").arg("--help").output().is_ok();
    let _ = writeln!(
        o,
        "stress-ng: {}; cyclictest: {}",
        match stress {
            Some(out) => format!(
                "installed{}",
                stress_ng_version(&String::from_utf8_lossy(&out.stdout))
                    .map_or(String::new(), |v| format!(" (version {v})"))
            ),
            None => "not installed (scripts/setup.sh)".into(),
        },
        if cyclictest { "installed" } else { "not installed (scripts/setup.sh)" }
    );
    o
}

/// The version in `stress-ng --version`'s line (`stress-ng, version 0.15.06 (gcc ...)`).
fn stress_ng_version(out: &str) -> Option<&str> {
    let mut words = out.split_whitespace();
    words.find(|w| *w == "version")?;
    words.next()
}

/// What happens to the dead nodes' resources, as the next run's cleanup will find them.
fn dead_nodes_note() -> String {
    let survey = rig_runtime::stale::survey();
    let (cleanable, stuck): (Vec<_>, Vec<_>) = survey.iter().partition(|d| d.cleanable);
    let mut note = String::new();
    if !cleanable.is_empty() {
        let names: Vec<&str> = cleanable.iter().map(|d| d.name.as_str()).collect();
        note += &format!(" ({}): the next `rig run` cleans their resources", names.join(", "));
    }
    for d in stuck {
        let files: Vec<String> = d.files.iter().map(|f| f.display().to_string()).collect();
        note += &format!(
            "; {} cannot be cleaned automatically (it registered services when it died and iceoryx2 lost its details): with no rig process running, remove {}",
            d.name,
            files.join(" ")
        );
    }
    note
}

#[cfg(test)]
mod tests {
    #[test]
    fn reads_the_stress_ng_version() {
        let line = "stress-ng, version 0.15.06 (gcc 12.2.0, x86_64 Linux 6.1.0) \u{1f4bb}\n";
        assert_eq!(super::stress_ng_version(line), Some("0.15.06"));
        assert_eq!(super::stress_ng_version("stress-ng"), None);
    }
}
