//! What the machine gives a rig, measured or arranged apart from any run's processes:
//!
//! - [`baseline`]: the floor of each loop's wake latency (a bare probe on the loop's core, at its
//!   priority and period, cyclictest, and the bare iceoryx2 channel), before and after a flight
//!   (`rig run --baseline`, `rig baseline`);
//! - [`doctor`]: `rig doctor`, what this machine allows (cores, SCHED_FIFO, memory locking, PM QoS,
//!   the tools the benchmarks use);
//! - [`netns`]: two network namespaces joined by a veth pair, so a remote-role run and its
//!   benchmark have two "hosts" on one machine.

pub mod baseline;
pub mod doctor;
pub mod netns;
