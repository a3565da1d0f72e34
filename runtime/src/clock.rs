//! Clocks: the real CLOCK_MONOTONIC one, and a manual one for tests.

/// What a loop needs of time. Injected, so loops run the same on the rig and in tests.
pub trait Clock {
    /// Current time, ns.
    fn now_ns(&self) -> u64;
    /// Sleeps until the absolute time `t_ns` (returns at once if it has passed). Returns early
    /// (with `false`) only if interrupted by a signal.
    fn sleep_until(&self, t_ns: u64) -> bool;
}

/// CLOCK_MONOTONIC with absolute sleeps (`clock_nanosleep(TIMER_ABSTIME)`): a late wake-up does
/// not shift the following releases.
#[derive(Debug, Clone, Copy, Default)]
pub struct Monotonic;

/// CLOCK_MONOTONIC now, ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

impl Clock for Monotonic {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn sleep_until(&self, t_ns: u64) -> bool {
        let ts = libc::timespec {
            tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc =
            unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        // EINTR: a signal; the caller checks whether to stop and waits again (the release is absolute).
        rc != libc::EINTR
    }
}

/// A clock that only moves when told (tests).
#[derive(Debug, Default)]
pub struct Manual {
    now: std::cell::Cell<u64>,
}

impl Manual {
    pub fn new(start_ns: u64) -> Self {
        Self { now: std::cell::Cell::new(start_ns) }
    }
    pub fn advance(&self, dt_ns: u64) {
        self.now.set(self.now.get() + dt_ns);
    }
}

impl Clock for Manual {
    fn now_ns(&self) -> u64 {
        self.now.get()
    }
    fn sleep_until(&self, t_ns: u64) -> bool {
        if t_ns > self.now.get() {
            self.now.set(t_ns);
        }
        true
    }
}

/// A borrowed clock is a clock: a loop can run on a clock its caller keeps (and moves, in tests).
impl<C: Clock + ?Sized> Clock for &C {
    fn now_ns(&self) -> u64 {
        (**self).now_ns()
    }
    fn sleep_until(&self, t_ns: u64) -> bool {
        (**self).sleep_until(t_ns)
    }
}
