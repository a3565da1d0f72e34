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

/// A byte limit as a person reads it: `8 MiB`, `64 KiB`, `unlimited`.
fn fmt_bytes(v: u64) -> String {
    match v {
        libc::RLIM_INFINITY => "unlimited".into(),
        v if v >= 1 << 30 && v % (1 << 30) == 0 => format!("{} GiB", v >> 30),
        v if v >= 1 << 20 && v % (1 << 20) == 0 => format!("{} MiB", v >> 20),
        v if v >= 1 << 10 && v % (1 << 10) == 0 => format!("{} KiB", v >> 10),
        v => format!("{v} bytes"),
    }
}

/// Whether this process holds the capability numbered `bit` in CapEff; `None` when
/// /proc/self/status cannot tell.
fn has_capability(bit: u32) -> Option<bool> {
    let status = read("/proc/self/status")?;
    let hex = status.lines().find_map(|l| l.strip_prefix("CapEff:"))?.trim();
    let caps = u64::from_str_radix(hex, 16).ok()?;
    Some(caps & (1 << bit) != 0)
}

/// CAP_SYS_NICE lets a process take SCHED_FIFO whatever RLIMIT_RTPRIO says.
fn cap_sys_nice() -> Option<bool> {
    has_capability(23)
}

/// The mlock line: the limit, and whether it binds (CAP_IPC_LOCK lifts it).
fn mlock_text(limit: Option<u64>, cap_ipc_lock: Option<bool>) -> String {
    let shown = limit.map_or("unknown".into(), fmt_bytes);
    match (limit, cap_ipc_lock) {
        (Some(_), Some(true)) => {
            format!(
                "mlock limit: {shown}, which does not bind: this process holds CAP_IPC_LOCK (root), so a run locks all it maps"
            )
        }
        (Some(c), _) if c != libc::RLIM_INFINITY && c < 64 << 20 => format!(
            "mlock limit: {shown}  (low: a realtime run locks about 115 MiB in each process; raise it with `ulimit -l unlimited` or memlock in limits.conf)"
        ),
        _ => format!("mlock limit: {shown}"),
    }
}

/// The SCHED_FIFO line: what the try found, and why, read from the limit and the capability.
fn fifo_text(allowed: bool, rtprio: Option<(u64, u64)>, cap_sys_nice: Option<bool>) -> String {
    let limit = rtprio.map_or("unknown".into(), |(c, m)| format!("{} (hard {})", fmt_limit(c), fmt_limit(m)));
    let why = match (allowed, cap_sys_nice) {
        (true, Some(true)) => format!(
            "this process holds CAP_SYS_NICE (root, or `setcap cap_sys_nice+ep`), which overrides RLIMIT_RTPRIO {limit}"
        ),
        (true, _) => format!("RLIMIT_RTPRIO {limit} allows priority 80"),
        (false, _) => format!(
            "RLIMIT_RTPRIO {limit} and no CAP_SYS_NICE: run as root, `setcap cap_sys_nice+ep` the binary, or raise rtprio in /etc/security/limits.conf"
        ),
    };
    format!("SCHED_FIFO priority 80: {}; {why}", if allowed { "allowed" } else { "REFUSED" })
}

/// The RT throttling line for `sched_rt_runtime_us` `runtime` of `sched_rt_period_us` `period`:
/// the kernel stalls every SCHED_FIFO thread of a core once they used `runtime` of a `period`,
/// until the period ends; at -1, or a runtime equal to the period, it never does.
fn throttling_text(runtime: i64, period: i64) -> String {
    let head = format!("RT throttling: sched_rt_runtime_us {runtime} us of sched_rt_period_us {period} us");
    if runtime < 0 || runtime >= period {
        format!(
            "{head}: off; a SCHED_FIFO thread that never sleeps is never throttled and can starve everything else on its core, the rig's other loops included"
        )
    } else {
        let share = 100.0 * runtime as f64 / period as f64;
        format!(
            "{head} ({share:.0} %): once SCHED_FIFO threads have run {} ms of a {} ms period on a core, they are all stalled, the loops with them, for the remaining {} ms",
            runtime as f64 / 1e3,
            period as f64 / 1e3,
            (period - runtime) as f64 / 1e3
        )
    }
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
    let _ = writeln!(o, "{}", fifo_text(fifo, rtprio, cap_sys_nice()));
    let runtime = read("/proc/sys/kernel/sched_rt_runtime_us").and_then(|v| v.parse::<i64>().ok());
    let period = read("/proc/sys/kernel/sched_rt_period_us").and_then(|v| v.parse::<i64>().ok());
    if let (Some(r), Some(p)) = (runtime, period) {
        let _ = writeln!(o, "{}", throttling_text(r, p));
    }
    let memlock = rlimit(libc::RLIMIT_MEMLOCK);
    let _ = writeln!(o, "{}", mlock_text(memlock.map(|(c, _)| c), has_capability(14)));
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

    /// Issue 25: at 100 % (or -1) the kernel never throttles, so a hog is not "stalled for the
    /// rest of each period": it starves its core.
    #[test]
    fn throttling_is_told_as_the_kernel_applies_it() {
        let off = super::throttling_text(-1, 1_000_000);
        assert!(off.contains(": off;") && off.contains("never throttled"), "{off}");
        let full = super::throttling_text(1_000_000, 1_000_000);
        assert!(full.contains(": off;") && !full.contains("stalled"), "{full}");
        let on = super::throttling_text(950_000, 1_000_000);
        assert!(
            on.contains("(95 %)") && on.contains("run 950 ms of a 1000 ms period") && on.contains("remaining 50 ms"),
            "{on}"
        );
    }

    #[test]
    fn fifo_says_what_allowed_it() {
        let root = super::fifo_text(true, Some((0, 0)), Some(true));
        assert!(root.contains("CAP_SYS_NICE") && root.contains("overrides RLIMIT_RTPRIO 0 (hard 0)"), "{root}");
        let limit = super::fifo_text(true, Some((99, 99)), Some(false));
        assert!(limit.contains("RLIMIT_RTPRIO 99 (hard 99) allows priority 80"), "{limit}");
        let refused = super::fifo_text(false, Some((0, 0)), Some(false));
        assert!(refused.starts_with("SCHED_FIFO priority 80: REFUSED;") && refused.contains("setcap"), "{refused}");
    }

    #[test]
    fn byte_limits_carry_units() {
        assert_eq!(super::fmt_bytes(8_388_608), "8 MiB");
        assert_eq!(super::fmt_bytes(65_536), "64 KiB");
        assert_eq!(super::fmt_bytes(1000), "1000 bytes");
        assert_eq!(super::fmt_bytes(libc::RLIM_INFINITY), "unlimited");
        let root = super::mlock_text(Some(8 << 20), Some(true));
        assert!(root.starts_with("mlock limit: 8 MiB, which does not bind"), "{root}");
        let user = super::mlock_text(Some(8 << 20), Some(false));
        assert!(user.contains("8 MiB  (low:"), "{user}");
        assert_eq!(super::mlock_text(Some(libc::RLIM_INFINITY), Some(false)), "mlock limit: unlimited");
    }
}
