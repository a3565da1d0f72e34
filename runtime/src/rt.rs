//! Real-time placement and priority: CPU core, SCHED_FIFO, mlockall, a pre-faulted stack.
//!
//! Every request may be refused (no CAP_SYS_NICE, RLIMIT_RTPRIO 0, an 8 MiB memlock limit). A
//! refusal never stops a run: it becomes a warning that says what was refused and how to allow
//! it, and [`RtReport::in_effect`] records what the kernel reports afterwards.

/// What a process asks for.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtRequest {
    /// Pin to this core.
    pub core: Option<usize>,
    /// SCHED_FIFO at this priority (1..=99); `None`: SCHED_OTHER.
    pub fifo_priority: Option<u8>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    pub lock_memory: bool,
    /// Touch this much stack now, so the loop never page-faults on it.
    pub prefault_stack_kib: usize,
}

/// What the kernel granted.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct InEffect {
    /// "SCHED_FIFO" or "SCHED_OTHER" (or another policy name).
    pub policy: String,
    pub priority: i32,
    /// Cores the process may run on.
    pub cores: Vec<usize>,
    /// Locked memory, KiB (VmLck of /proc/self/status).
    pub locked_kib: u64,
}

impl InEffect {
    /// One line for logs and summaries: "SCHED_FIFO priority 80 on core 1, 2048 KiB locked".
    pub fn describe(&self) -> String {
        let priority =
            if self.policy == "SCHED_OTHER" { String::new() } else { format!(" priority {}", self.priority) };
        format!("{}{priority} on {}, {} KiB locked", self.policy, cores_text(&self.cores), self.locked_kib)
    }
}

/// "core 1", "cores 0 and 1", "cores 0, 1 and 3", "no core" (a list as people write it).
pub fn cores_text(cores: &[usize]) -> String {
    match cores {
        [] => "no core".into(),
        [one] => format!("core {one}"),
        [init @ .., last] => {
            let init: Vec<String> = init.iter().map(|c| c.to_string()).collect();
            format!("cores {} and {last}", init.join(", "))
        }
    }
}

/// What was asked, as a sentence part: "core 1, SCHED_FIFO 80, memory locked, 256 KiB of stack
/// pre-faulted" (each part only when asked; "no real-time settings" when nothing was).
impl std::fmt::Display for RtRequest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut parts = vec![];
        if let Some(c) = self.core {
            parts.push(format!("core {c}"));
        }
        parts.push(match self.fifo_priority {
            Some(p) => format!("SCHED_FIFO {p}"),
            None => "SCHED_OTHER".into(),
        });
        if self.lock_memory {
            parts.push("memory locked".into());
        }
        if self.prefault_stack_kib > 0 {
            parts.push(format!("{} KiB of stack pre-faulted", self.prefault_stack_kib));
        }
        write!(f, "{}", parts.join(", "))
    }
}

/// The result of [`apply`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtReport {
    pub warnings: Vec<String>,
    pub in_effect: InEffect,
}

/// The online CPUs: what a process may move to, whatever the caller's affinity (a child of a
/// pinned parent inherits a one-core mask, and may still move to any core).
pub fn online_cores() -> usize {
    // SAFETY: plain query.
    (unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }).max(1) as usize
}

/// The warning for pinning to `core` on a machine with `online` cores, when it does not exist
/// (`rig check` gives the same one as a run).
pub fn missing_core(core: usize, online: usize) -> Option<String> {
    (core >= online).then(|| {
        format!(
            "core {core} does not exist on this machine ({online} online, see `nproc`); the process runs where it was"
        )
    })
}

/// Applies a request to the calling thread and process.
pub fn apply(req: &RtRequest) -> RtReport {
    let mut warnings = Vec::new();
    if let Some(core) = req.core {
        if let Some(w) = missing_core(core, online_cores()) {
            warnings.push(w);
        } else if !core_affinity::set_for_current(core_affinity::CoreId { id: core }) {
            warnings.push(format!("pinning to core {core} was refused by the kernel; the process runs where it was"));
        }
    }
    if let Some(prio) = req.fifo_priority {
        use thread_priority::*;
        let policy = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
        let value = ThreadPriorityValue::try_from(prio.min(99)).map(ThreadPriority::Crossplatform);
        let result = value
            .map_err(|e| e.to_string())
            .and_then(|v| set_thread_priority_and_policy(thread_native_id(), v, policy).map_err(priority_error));
        if let Err(e) = result {
            let rtprio = rlimit(libc::RLIMIT_RTPRIO);
            warnings.push(format!(
                "SCHED_FIFO priority {prio} was refused ({e}; RLIMIT_RTPRIO is {}): the loop runs under SCHED_OTHER. \
                 Allow it by running as root, granting CAP_SYS_NICE (`setcap cap_sys_nice+ep <binary>`), \
                 or raising the limit (`ulimit -r {prio}`, or `rtprio {prio}` in /etc/security/limits.conf)",
                rtprio.map_or("unknown".into(), |v| v.to_string())
            ));
        }
    }
    if req.lock_memory {
        // SAFETY: plain syscall.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc != 0 {
            let err = std::io::Error::last_os_error();
            let limit = rlimit(libc::RLIMIT_MEMLOCK);
            warnings.push(format!(
                "mlockall was refused ({err}; RLIMIT_MEMLOCK is {} bytes): pages may fault during the run. \
                 Allow it with `ulimit -l unlimited` or `memlock unlimited` in /etc/security/limits.conf \
                 (non-root users get 8 MiB by default)",
                limit.map_or("unknown".into(), |v| v.to_string())
            ));
        }
    }
    if req.prefault_stack_kib > 0 {
        prefault_stack(req.prefault_stack_kib);
    }
    RtReport { warnings, in_effect: in_effect() }
}

/// What the kernel reports for the calling thread.
pub fn in_effect() -> InEffect {
    // SAFETY: plain queries of the calling thread.
    let (policy, priority) = unsafe {
        let mut param = libc::sched_param { sched_priority: 0 };
        let mut policy = 0;
        libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param);
        (policy, param.sched_priority)
    };
    let policy = policy_name(policy).to_string();
    let cores = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0 {
            (0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect()
        } else {
            vec![]
        }
    };
    let locked_kib = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmLck:")).and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0);
    InEffect { policy, priority, cores, locked_kib }
}

/// Makes the process `cmd` starts take `req`'s core and SCHED_FIFO priority from its first
/// instruction (a program that is not the rig's, an external loop, cannot apply them itself; its
/// threads inherit them). Memory locking does not survive exec and is not asked. Refusals are
/// silent here: [`in_effect_of`] on the child says what the kernel granted.
pub fn apply_to_child(cmd: &mut std::process::Command, req: &RtRequest) {
    use std::os::unix::process::CommandExt;
    let core = req.core.filter(|&c| c < online_cores());
    let priority = req.fifo_priority.map(|p| i32::from(p.clamp(1, 99)));
    // SAFETY: only async-signal-safe syscalls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            if let Some(c) = core {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(c, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
            }
            if let Some(p) = priority {
                let param = libc::sched_param { sched_priority: p };
                libc::sched_setscheduler(0, libc::SCHED_FIFO, &param);
            }
            Ok(())
        });
    }
}

/// What the kernel reports for process `pid`'s main thread: policy, priority and cores.
pub fn in_effect_of(pid: u32) -> InEffect {
    let pid = pid as libc::pid_t;
    // SAFETY: plain queries of another process; failures leave the defaults.
    let (policy, priority, cores) = unsafe {
        let policy = libc::sched_getscheduler(pid);
        let mut param = libc::sched_param { sched_priority: 0 };
        libc::sched_getparam(pid, &mut param);
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        let cores = if libc::sched_getaffinity(pid, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0 {
            (0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect()
        } else {
            vec![]
        };
        (policy, param.sched_priority, cores)
    };
    InEffect { policy: policy_name(policy).to_string(), priority, cores, locked_kib: 0 }
}

fn policy_name(policy: i32) -> &'static str {
    match policy {
        libc::SCHED_FIFO => "SCHED_FIFO",
        libc::SCHED_RR => "SCHED_RR",
        libc::SCHED_OTHER => "SCHED_OTHER",
        libc::SCHED_BATCH => "SCHED_BATCH",
        libc::SCHED_IDLE => "SCHED_IDLE",
        _ => "unknown",
    }
}

fn rlimit(resource: libc::__rlimit_resource_t) -> Option<u64> {
    let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: valid out-pointer.
    (unsafe { libc::getrlimit(resource, &mut r) } == 0).then_some(r.rlim_cur)
}

#[inline(never)]
fn prefault_stack(kib: usize) {
    // Touch each page of a stack buffer once; black_box keeps the writes.
    const CHUNK: usize = 64 * 1024;
    fn touch(left: usize) {
        let mut buf = [0u8; CHUNK];
        for i in (0..CHUNK).step_by(4096) {
            buf[i] = 1;
        }
        std::hint::black_box(&mut buf);
        if left > CHUNK {
            touch(left - CHUNK);
        }
    }
    touch(kib * 1024);
}

/// Writes a PM QoS CPU latency request to `/dev/cpu_dma_latency` (what cyclictest does with 0
/// unless `--laptop`); it holds while the returned file stays open, and the kernel drops it when
/// the file closes (or the process exits). Needs root.
pub fn hold_cpu_dma_latency(us: u32) -> std::io::Result<std::fs::File> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency")?;
    f.write_all(&(us as i32).to_ne_bytes())?;
    Ok(f)
}

/// The kernel's refusal as its errno reads ("Operation not permitted (os error 1)").
fn priority_error(e: thread_priority::Error) -> String {
    match e {
        thread_priority::Error::OS(code) => std::io::Error::from_raw_os_error(code).to_string(),
        e => e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_request_changes_nothing_and_reports() {
        let r = apply(&RtRequest::default());
        assert!(r.warnings.is_empty());
        assert!(!r.in_effect.policy.is_empty());
        assert!(!r.in_effect.cores.is_empty());
    }

    #[test]
    fn a_missing_core_is_a_warning_not_an_error() {
        let r = apply(&RtRequest { core: Some(4096), ..Default::default() });
        assert!(r.warnings[0].contains("does not exist"), "{:?}", r.warnings);
    }
}
