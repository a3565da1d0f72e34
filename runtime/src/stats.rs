//! What the machine did to a process: context switches, CPU time, host steal, machine load,
//! read once a second by a [`Reporter`] thread beside the loop (decision 0018).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::clock::monotonic_ns;

/// CPU counters of /proc/stat's first line, in clock ticks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CpuTicks {
    pub busy: u64,
    pub idle: u64,
    pub steal: u64,
}

impl CpuTicks {
    /// Reads the aggregate `cpu` line of /proc/stat.
    pub fn read() -> Option<Self> {
        let s = std::fs::read_to_string("/proc/stat").ok()?;
        Self::parse(s.lines().next()?)
    }

    /// Parses `cpu user nice system idle iowait irq softirq steal ...`.
    pub fn parse(line: &str) -> Option<Self> {
        let mut it = line.split_whitespace();
        if it.next()? != "cpu" {
            return None;
        }
        let v: Vec<u64> = it.map(|x| x.parse().unwrap_or(0)).collect();
        let get = |i: usize| v.get(i).copied().unwrap_or(0);
        let (user, nice, system, idle, iowait, irq, softirq, steal) =
            (get(0), get(1), get(2), get(3), get(4), get(5), get(6), get(7));
        Some(Self { busy: user + nice + system + irq + softirq, idle: idle + iowait, steal })
    }

    /// `(steal share, busy share)` between two readings.
    pub fn shares(&self, earlier: &Self) -> (f64, f64) {
        let busy = self.busy.saturating_sub(earlier.busy) as f64;
        let idle = self.idle.saturating_sub(earlier.idle) as f64;
        let steal = self.steal.saturating_sub(earlier.steal) as f64;
        let total = busy + idle + steal;
        if total == 0.0 { (0.0, 0.0) } else { (steal / total, busy / total) }
    }
}

/// getrusage of `who`: `(involuntary switches, voluntary switches, cpu time ns)`.
fn rusage(who: libc::c_int) -> (u64, u64, u64) {
    // SAFETY: valid out-pointer.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(who, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as u64 * 1_000_000_000 + t.tv_usec as u64 * 1000;
    (ru.ru_nivcsw as u64, ru.ru_nvcsw as u64, tv(ru.ru_utime) + tv(ru.ru_stime))
}

/// The process's switches and CPU time, less the calling thread's own: read from the statistics
/// thread, what the rest of the process (its loop) did, as when the loop read them itself.
fn rusage_of_other_threads() -> (u64, u64, u64) {
    let (pi, pv, pc) = rusage(libc::RUSAGE_SELF);
    let (ti, tv, tc) = rusage(libc::RUSAGE_THREAD);
    (pi.saturating_sub(ti), pv.saturating_sub(tv), pc.saturating_sub(tc))
}

/// Samples every `interval`, on request: [`Sampler::poll`] returns a reading once the interval
/// has passed since the previous one.
#[derive(Debug)]
pub struct Sampler {
    interval_ns: u64,
    last_ns: u64,
    last: Option<CpuTicks>,
}

/// One reading.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reading {
    pub involuntary_switches: u64,
    pub voluntary_switches: u64,
    pub cpu_time_ns: u64,
    pub steal_share: f64,
    pub busy_share: f64,
}

impl Sampler {
    pub fn new(now_ns: u64, interval: Duration) -> Self {
        Self { interval_ns: interval.as_nanos() as u64, last_ns: now_ns, last: CpuTicks::read() }
    }

    /// When the next reading is due.
    pub fn due_ns(&self) -> u64 {
        self.last_ns + self.interval_ns
    }

    pub fn poll(&mut self, now_ns: u64) -> Option<Reading> {
        if now_ns < self.due_ns() {
            return None;
        }
        self.last_ns = now_ns;
        let ticks = CpuTicks::read();
        let (steal_share, busy_share) = match (ticks, self.last) {
            (Some(t), Some(l)) => t.shares(&l),
            _ => (0.0, 0.0),
        };
        self.last = ticks;
        let (involuntary_switches, voluntary_switches, cpu_time_ns) = rusage_of_other_threads();
        Some(Reading { involuntary_switches, voluntary_switches, cpu_time_ns, steal_share, busy_share })
    }
}

/// What a [`Reporter`]'s thread and its owner share.
#[derive(Debug, Default)]
struct Shared {
    reporting: AtomicBool,
    stop: AtomicBool,
    sim_time_ns: AtomicU64,
}

/// Machine statistics from a thread of their own, off the process's loop: the /proc/stat read
/// and getrusage (tens of microseconds) never run in a cycle. Idle until [`Reporter::start`];
/// then a reading every interval, handed to the publisher it was given; stopped when dropped.
#[derive(Debug)]
pub struct Reporter {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl Reporter {
    /// Spawns the thread. Spawn it before the process places itself ([`crate::rt::apply`]): it
    /// keeps SCHED_OTHER and every core rather than the loop's priority and core, and a small
    /// stack, locked or not. `publish` gets each reading, its time and the sim time last set.
    pub fn spawn(
        interval: Duration,
        mut publish: impl FnMut(&Reading, u64, u64) + Send + 'static,
    ) -> std::io::Result<Self> {
        let shared = Arc::new(Shared::default());
        let ours = shared.clone();
        let thread = std::thread::Builder::new().name("rig-stats".into()).stack_size(256 * 1024).spawn(move || {
            crate::signal::block_stop_signals();
            let mut sampler = Sampler::new(monotonic_ns(), interval);
            while !ours.stop.load(Ordering::Acquire) {
                if !ours.reporting.load(Ordering::Acquire) {
                    std::thread::park();
                    continue;
                }
                let now = monotonic_ns();
                match sampler.poll(now) {
                    Some(r) => publish(&r, now, ours.sim_time_ns.load(Ordering::Relaxed)),
                    None => std::thread::park_timeout(Duration::from_nanos(sampler.due_ns() - now)),
                }
            }
        })?;
        Ok(Self { shared, thread: Some(thread) })
    }

    /// Starts the readings (the first once an interval has passed since the spawn).
    pub fn start(&self) {
        self.shared.reporting.store(true, Ordering::Release);
        if let Some(t) = &self.thread {
            t.thread().unpark();
        }
    }

    /// The sim time the next readings are stamped with.
    pub fn set_sim_time(&self, sim_time_ns: u64) {
        self.shared.sim_time_ns.store(sim_time_ns, Ordering::Relaxed);
    }
}

impl Drop for Reporter {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_proc_stat() {
        let a = CpuTicks::parse("cpu  100 0 50 800 10 5 5 30 0 0").unwrap();
        let b = CpuTicks::parse("cpu  150 0 70 900 10 5 5 50 0 0").unwrap();
        assert_eq!(a, CpuTicks { busy: 160, idle: 810, steal: 30 });
        let (steal, busy) = b.shares(&a);
        assert!((steal - 20.0 / 190.0).abs() < 1e-12 && (busy - 70.0 / 190.0).abs() < 1e-12);
    }

    #[test]
    fn reads_this_machine() {
        assert!(CpuTicks::read().is_some());
        let (_, _, cpu) = rusage(libc::RUSAGE_SELF);
        assert!(cpu > 0);
    }

    #[test]
    fn a_reporter_reads_once_started_every_interval_until_dropped() {
        let (tx, rx) = std::sync::mpsc::channel();
        let reporter = Reporter::spawn(Duration::from_millis(20), move |r, now, sim| {
            let _ = tx.send((*r, now, sim));
        })
        .unwrap();
        assert!(rx.recv_timeout(Duration::from_millis(100)).is_err(), "read before start");
        reporter.set_sim_time(42);
        reporter.start();
        let (first, t1, sim) = rx.recv_timeout(Duration::from_secs(5)).expect("a reading");
        let (_, t2, _) = rx.recv_timeout(Duration::from_secs(5)).expect("a second reading");
        assert_eq!(sim, 42);
        assert!(t2 >= t1 + 20_000_000, "readings {} ms apart", (t2 - t1) / 1_000_000);
        assert!(first.cpu_time_ns > 0, "this test thread's CPU time is another thread's to it");
        drop(reporter);
        while rx.try_recv().is_ok() {}
        assert!(rx.recv_timeout(Duration::from_millis(100)).is_err(), "read after drop");
    }
}
