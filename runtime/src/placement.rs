//! Each process's placement, priority and timing: the scenario's `[rig.<role>]` over the mode's
//! defaults.
//!
//! Realtime on 2 cores: the attitude loop alone on core 1 (SCHED_FIFO 80); the plant (85), the
//! position loop (70) and the recorder (SCHED_OTHER) on core 0. Lockstep: every process that hands
//! off each step (the plant and the loops) on core 0 at SCHED_OTHER (a same-core wake-up costs
//! 5-8 us here, cross-core about 40 us) and no memory locking; the recorder, which takes the
//! steps in bursts a window behind, on the last core, where its encoding runs beside the flight.
//! On a 1-core machine everything goes to core 0.

use rig_contract::msg::Role;
use rig_contract::scenario::{MissConfig, ProcessConfig, RunMode, Scenario, WakeConfig};

use crate::periodic::{MissPolicy, WakeMode};
use crate::rt::RtRequest;

/// Resolved settings of one process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Placement {
    pub rt: RtRequest,
    pub wake: WakeMode,
    /// Relative deadline; `None`: the period.
    pub deadline_ns: Option<u64>,
    pub miss: MissPolicy,
    /// Offset of the release grid from the run's t0.
    pub phase_ns: u64,
}

/// The settings of `role` in scenario `s`, on a machine with `cores` cores.
pub fn resolve(s: &Scenario, role: Role, cores: usize) -> Placement {
    let cfg: &ProcessConfig = match role {
        Role::Plant => &s.rig.plant,
        Role::Attitude => &s.rig.attitude,
        Role::Position => &s.rig.position,
        // The bridge shares the recorder's place: off the attitude loop's core, SCHED_OTHER.
        Role::Recorder | Role::Launcher | Role::Bridge => &s.rig.recorder,
    };
    let last = cores.saturating_sub(1);
    let (core, prio, lock) = match (s.rig.mode, role) {
        (RunMode::Realtime, Role::Attitude) => (last.min(1), 80, true),
        (RunMode::Realtime, Role::Plant) => (0, 85, true),
        (RunMode::Realtime, Role::Position) => (0, 70, true),
        (RunMode::Realtime, _) => (0, 0, false),
        (RunMode::Lockstep, Role::Recorder | Role::Launcher | Role::Bridge) => (last, 0, false),
        (RunMode::Lockstep, _) => (0, 0, false),
    };
    let priority = cfg.priority.unwrap_or(prio);
    Placement {
        rt: RtRequest {
            core: Some(cfg.core.unwrap_or(core)),
            fifo_priority: (priority > 0).then_some(priority),
            lock_memory: cfg.lock_memory.unwrap_or(lock),
            prefault_stack_kib: if s.rig.mode == RunMode::Realtime { 512 } else { 0 },
        },
        wake: match cfg.wake {
            Some(WakeConfig::Hybrid { spin_us }) => WakeMode::Hybrid { spin_ns: spin_us * 1000 },
            _ => WakeMode::Sleep,
        },
        deadline_ns: cfg.deadline_us.map(|d| d * 1000),
        miss: match cfg.miss {
            Some(MissConfig::Skip) => MissPolicy::Skip,
            _ => MissPolicy::RunLate,
        },
        phase_ns: cfg.phase_us.map(|p| p * 1000).unwrap_or_else(|| {
            let plant = s.timing().plant_period_ns;
            match role {
                Role::Attitude => plant / 2,
                Role::Position => plant / 4,
                _ => 0,
            }
        }),
    }
}

/// Warnings about the scenario's `[rig.<role>] core` settings on a machine with `online` cores
/// (the ones each process would give when it starts), each with the field it comes from.
pub fn core_warnings(s: &Scenario, online: usize) -> Vec<String> {
    let roles = [
        ("rig.plant.core", s.rig.plant.core),
        ("rig.attitude.core", s.rig.attitude.core),
        ("rig.position.core", s.rig.position.core),
        ("rig.recorder.core", s.rig.recorder.core),
    ];
    roles
        .into_iter()
        .filter_map(|(field, core)| {
            core.and_then(|c| crate::rt::missing_core(c, online)).map(|w| format!("{field}: {w}"))
        })
        .collect()
}

/// Cores of this machine.
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(extra: &str) -> Scenario {
        let src = format!("{}\n{extra}", include_str!("../../scenarios/default.toml"));
        Scenario::from_toml(&src, "x").unwrap()
    }

    #[test]
    fn a_core_beyond_the_machine_is_named_with_its_field() {
        let s = scenario("[rig.attitude]\ncore = 99\n[rig.recorder]\ncore = 1\n");
        let w = core_warnings(&s, 2);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].starts_with("rig.attitude.core: core 99 does not exist on this machine (2 online"), "{w:?}");
        assert_eq!(core_warnings(&s, 128), Vec::<String>::new());
        assert_eq!(core_warnings(&scenario(""), 1), Vec::<String>::new());
    }

    #[test]
    fn realtime_defaults_put_attitude_alone() {
        let s = scenario("");
        let a = resolve(&s, Role::Attitude, 2);
        let p = resolve(&s, Role::Plant, 2);
        let r = resolve(&s, Role::Recorder, 2);
        assert_eq!((a.rt.core, a.rt.fifo_priority), (Some(1), Some(80)));
        assert_eq!((p.rt.core, p.rt.fifo_priority), (Some(0), Some(85)));
        assert_eq!((r.rt.core, r.rt.fifo_priority), (Some(0), None));
        assert_eq!(resolve(&s, Role::Attitude, 1).rt.core, Some(0));
    }

    #[test]
    fn lockstep_puts_the_step_handoff_on_one_core_and_the_recorder_beside_it_without_fifo() {
        let s = scenario("[rig]\nmode = \"lockstep\"\n");
        for role in [Role::Plant, Role::Attitude, Role::Position] {
            let p = resolve(&s, role, 2);
            assert_eq!((p.rt.core, p.rt.fifo_priority, p.rt.lock_memory), (Some(0), None, false));
        }
        let r = resolve(&s, Role::Recorder, 2);
        assert_eq!((r.rt.core, r.rt.fifo_priority, r.rt.lock_memory), (Some(1), None, false));
        assert_eq!(resolve(&s, Role::Recorder, 1).rt.core, Some(0));
    }

    #[test]
    fn scenario_overrides_win() {
        let s = scenario(
            "[rig.attitude]\ncore = 0\npriority = 0\nwake = { hybrid = { spin_us = 50 } }\nmiss = \"skip\"\ndeadline_us = 700\n",
        );
        let a = resolve(&s, Role::Attitude, 2);
        assert_eq!((a.rt.core, a.rt.fifo_priority), (Some(0), None));
        assert_eq!(a.wake, WakeMode::Hybrid { spin_ns: 50_000 });
        assert_eq!((a.miss, a.deadline_ns), (MissPolicy::Skip, Some(700_000)));
    }
}
