//! The process runtime every rig process shares: the loop owns the wait, the period, the
//! deadline, the miss policy and the per-cycle timing record; a process supplies only "given these
//! inputs, produce these outputs".
//!
//! - [`clock`]: the [`clock::Clock`] trait, CLOCK_MONOTONIC with absolute sleeps, a manual clock;
//! - [`cycle`]: the realtime cycle of a periodic task (release, drain and refuse, faults, step,
//!   stamp, timing), the one every loop process runs with its node's step;
//! - [`periodic`]: absolute releases, sleep or hybrid wake, deadlines, the miss policy;
//! - [`rt`]: core, SCHED_FIFO, mlockall, pre-faulted stack, with refusals as warnings;
//! - [`stats`]: context switches, CPU time, host steal and machine load, once a second, from a
//!   thread beside the loop;
//! - [`signal`]: a stop flag set by SIGINT/SIGTERM;
//! - [`stale`]: what dead rig processes leave in iceoryx2's files, and cleaning it;
//! - [`supervise`]: children in their own process groups, parent-death signal, always reaped.

pub mod bus;
pub mod clock;
pub mod cycle;
pub mod periodic;
pub mod placement;
pub mod rt;
pub mod signal;
pub mod stale;
pub mod stats;
pub mod supervise;
