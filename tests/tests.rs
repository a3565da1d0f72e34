//! Integration tests of the rig, grouped by topic (one target, so they build once).

mod baseline;
mod common;
mod damaged_logs;
mod determinism;
mod events;
mod external;
mod failsafe;
mod faults;
mod hostile;
mod live;
mod log;
mod noise;
mod plots;
mod plugins;
mod python_attitude;
mod readers;
mod remote;
mod rig;
mod scenario_errors;
mod schedule;
mod sensors;
mod shards;
mod slurm;
mod sweep;
mod thesis;
mod verdicts;
