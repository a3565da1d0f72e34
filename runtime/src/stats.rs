//! What the machine did to a process: context switches, CPU time, host steal, machine load.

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

/// getrusage(RUSAGE_SELF): `(involuntary switches, voluntary switches, cpu time ns)`.
pub fn rusage() -> (u64, u64, u64) {
    // SAFETY: valid out-pointer.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as u64 * 1_000_000_000 + t.tv_usec as u64 * 1000;
    (ru.ru_nivcsw as u64, ru.ru_nvcsw as u64, tv(ru.ru_utime) + tv(ru.ru_stime))
}

/// Samples once a second, on request: call [`Sampler::poll`] every cycle; it returns a reading
/// when a second has passed.
#[derive(Debug)]
pub struct Sampler {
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
    pub fn new(now_ns: u64) -> Self {
        Self { last_ns: now_ns, last: CpuTicks::read() }
    }

    pub fn poll(&mut self, now_ns: u64) -> Option<Reading> {
        if now_ns < self.last_ns + 1_000_000_000 {
            return None;
        }
        self.last_ns = now_ns;
        let ticks = CpuTicks::read();
        let (steal_share, busy_share) = match (ticks, self.last) {
            (Some(t), Some(l)) => t.shares(&l),
            _ => (0.0, 0.0),
        };
        self.last = ticks;
        let (involuntary_switches, voluntary_switches, cpu_time_ns) = rusage();
        Some(Reading { involuntary_switches, voluntary_switches, cpu_time_ns, steal_share, busy_share })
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
        let (_, _, cpu) = rusage();
        assert!(cpu > 0);
    }
}
