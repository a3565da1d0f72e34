//! Clean stops: SIGINT and SIGTERM set a flag that every loop checks each cycle. A process that
//! stops in two steps (a sweep: the first Ctrl-C lets the runs in flight finish, the second
//! aborts them) counts the signals and says after how many a stop is requested.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
/// SIGINT and SIGTERM received so far.
static RECEIVED: AtomicUsize = AtomicUsize::new(0);
/// How many of them make [`stop_requested`] true.
static STOP_AFTER: AtomicUsize = AtomicUsize::new(1);
static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Installs the handlers (once per process) and returns the flag set by the first signal.
pub fn install() -> Arc<AtomicBool> {
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            // Registration only fails for signals that cannot be caught; these two can.
            let _ = signal_hook::flag::register(sig, Arc::clone(&flag));
            // SAFETY: the handler only increments an atomic (async-signal-safe).
            let _ = unsafe {
                signal_hook::low_level::register(sig, || {
                    RECEIVED.fetch_add(1, Ordering::SeqCst);
                })
            };
        }
        flag
    })
    .clone()
}

/// Whether a stop was requested (false before [`install`]).
pub fn stop_requested() -> bool {
    REQUESTED.load(Ordering::Relaxed) || RECEIVED.load(Ordering::Relaxed) >= STOP_AFTER.load(Ordering::Relaxed)
}

/// SIGINT and SIGTERM received since [`install`].
pub fn signals_received() -> usize {
    RECEIVED.load(Ordering::Relaxed)
}

/// From now on, [`stop_requested`] waits for `n` signals (at least 1), so that the process can
/// react to the first ones itself (see [`signals_received`]).
pub fn stop_after(n: usize) {
    STOP_AFTER.store(n.max(1), Ordering::Relaxed);
}

/// Requests a stop from inside the process.
pub fn request_stop() {
    install().store(true, Ordering::Relaxed);
    REQUESTED.store(true, Ordering::Relaxed);
}

/// Blocks SIGINT and SIGTERM in the calling thread, so that they reach the process's main thread
/// and cut its wait short (a helper thread calls this first).
pub fn block_stop_signals() {
    // SAFETY: an initialised, local signal set; pthread_sigmask only changes this thread's mask.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
    }
}
