//! `[rig]`: how `rig run` places and times the processes, and the watchdog and failsafe that act
//! in every mode, with their checks.

use serde::{Deserialize, Serialize};

use super::validate::Validator;

/// The longest of the rig's waits and timeouts given in ms (watchdog, startup, lost link): 1 h.
pub const MAX_TIMEOUT_MS: u64 = 3_600_000;
/// The largest per-process time in us (a deadline, a phase, a spin): 1 s.
pub const MAX_PROCESS_US: u64 = 1_000_000;

/// `rig run` settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    /// `realtime` (wall clock) or `lockstep` (the plant waits for every command).
    #[serde(default)]
    pub mode: RunMode,
    #[serde(default)]
    pub plant: ProcessConfig,
    #[serde(default)]
    pub attitude: ProcessConfig,
    #[serde(default)]
    pub position: ProcessConfig,
    #[serde(default)]
    pub recorder: ProcessConfig,
    /// What releases the attitude loop in realtime: its clock, or each new plant state that opens
    /// one of its periods (a faster plant is decimated).
    #[serde(default)]
    pub attitude_trigger: Trigger,
    /// The plant applies the failsafe when no rotor command arrived for this long, ms: wall time
    /// in realtime, sim time (commands taking effect) in `rig sim` and lockstep. Default 50: 2.5
    /// times the longest host stall seen on a 2-vCPU VM, short enough to catch a stalled attitude
    /// loop before a held command tips the vehicle over (docs/decisions/0015).
    #[serde(default = "default_watchdog_ms")]
    pub watchdog_ms: u64,
    /// What the plant does once the watchdog fired (every mode, `rig sim` included).
    #[serde(default)]
    pub failsafe: Failsafe,
    /// A run whose failsafe engaged fails its verdicts (exit 4) unless this is `false` (or a
    /// verdict of the scenario bounds a `failsafe.*` figure itself).
    #[serde(default = "super::yes")]
    pub failsafe_fails_run: bool,
    /// How long a process waits for its peers (and for the launcher's run) before giving up, ms.
    #[serde(default = "default_startup_timeout_ms")]
    pub startup_timeout_ms: u64,
    /// Hold this PM QoS CPU latency (us) through /dev/cpu_dma_latency for the run, as cyclictest
    /// does (with 0) unless given `--laptop`. Absent: leave power management alone.
    #[serde(default)]
    pub cpu_dma_latency_us: Option<u32>,
    /// Write `run.mcap` (default true). `false`: the recorder still takes every message and
    /// computes the summary, but encodes and writes nothing (to measure what logging costs).
    #[serde(default = "super::yes")]
    pub log: bool,
}

impl Default for RigConfig {
    fn default() -> Self {
        Self {
            mode: RunMode::default(),
            plant: ProcessConfig::default(),
            attitude: ProcessConfig::default(),
            position: ProcessConfig::default(),
            recorder: ProcessConfig::default(),
            attitude_trigger: Trigger::default(),
            watchdog_ms: default_watchdog_ms(),
            failsafe: Failsafe::default(),
            failsafe_fails_run: true,
            startup_timeout_ms: default_startup_timeout_ms(),
            cpu_dma_latency_us: None,
            log: true,
        }
    }
}

fn default_watchdog_ms() -> u64 {
    50
}
fn default_startup_timeout_ms() -> u64 {
    5000
}

/// How the processes advance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunMode {
    /// Wall clock: the mode for latency and jitter testing.
    #[default]
    Realtime,
    /// The plant advances only when the commands for the current step have arrived and the
    /// recorder has taken the step's messages; bit for bit equal to `rig sim`.
    Lockstep,
}

impl RunMode {
    /// The name the scenario spells it with.
    pub fn name(self) -> &'static str {
        match self {
            Self::Realtime => "realtime",
            Self::Lockstep => "lockstep",
        }
    }
}

/// What releases a loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    #[default]
    Clock,
    Data,
}

/// What the plant does when its watchdog fires.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Failsafe {
    /// Fly the vehicle from the plant's own true state and parameters: damp the body rates, then
    /// level (roll and pitch to 0, yaw held), then hover (vertical speed to 0, the altitude of
    /// the engagement held), through the mixer and rotor bounds.
    #[default]
    Recover,
    /// All rotors at hover speed for the nominal mass (no torque: a spinning or tilted vehicle
    /// stays so).
    Hold,
    /// Stop the rotors.
    Cut,
}

impl Failsafe {
    pub fn name(self) -> &'static str {
        match self {
            Self::Recover => "recover",
            Self::Hold => "hold",
            Self::Cut => "cut",
        }
    }
}

/// Placement, priority and timing of one process. Absent fields take the mode's default
/// (realtime on 2 cores: attitude alone on core 1 at SCHED_FIFO 80; plant at 85, position at 70
/// and the recorder at SCHED_OTHER on core 0; lockstep: the plant and the loops on core 0, the
/// recorder on the last core, SCHED_OTHER).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessConfig {
    /// CPU core to pin to.
    pub core: Option<usize>,
    /// SCHED_FIFO priority 1..=99; 0 asks for SCHED_OTHER.
    pub priority: Option<u8>,
    /// mlockall (default true in realtime).
    pub lock_memory: Option<bool>,
    /// `sleep` (default) or `hybrid`: sleep, then spin the last `spin_us`.
    pub wake: Option<WakeConfig>,
    /// Relative deadline, us (default: the period).
    pub deadline_us: Option<u64>,
    /// What a cycle that wakes past its deadline does (default `run_late`).
    pub miss: Option<MissConfig>,
    /// Offset of a clock-triggered loop's releases from the plant's, us (default: half a plant
    /// period for attitude, a quarter for position, so each reads the state of the current period
    /// instead of racing the plant for it).
    pub phase_us: Option<u64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum WakeConfig {
    Sleep,
    Hybrid {
        /// How long before the release the sleep ends and the spin begins, us.
        spin_us: u64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MissConfig {
    RunLate,
    Skip,
}

impl RigConfig {
    /// How long a launcher waits for its processes to be ready: twice the startup timeout, at
    /// least 2 s (a loaded machine starts processes slowly).
    pub fn startup_wait(&self) -> std::time::Duration {
        std::time::Duration::from_millis(self.startup_timeout_ms.max(1000) * 2)
    }

    /// How long a process of the run waits for the launcher's start or a peer's message before it
    /// calls that peer gone: four times the startup timeout, at least 4 s.
    pub fn peer_wait(&self) -> std::time::Duration {
        std::time::Duration::from_millis(self.startup_timeout_ms.max(1000) * 4)
    }

    /// The four processes by their names in `[rig]`.
    fn processes(&self) -> [(&'static str, &ProcessConfig); 4] {
        [
            ("plant", &self.plant),
            ("attitude", &self.attitude),
            ("position", &self.position),
            ("recorder", &self.recorder),
        ]
    }

    /// Upper bounds of the waits given in ms (they become `Duration`s in the processes).
    pub(crate) fn check_timeout_limits(&self, v: &mut Validator) {
        check_timeout_ms(self.watchdog_ms, "rig.watchdog_ms", v);
        check_timeout_ms(self.startup_timeout_ms, "rig.startup_timeout_ms", v);
    }

    /// Upper bounds of the per-process times in us (beyond them a deadline lies past the end of
    /// time).
    pub(crate) fn check_process_time_limits(&self, v: &mut Validator) {
        for (name, p) in self.processes() {
            let spin = match p.wake {
                Some(WakeConfig::Hybrid { spin_us }) => Some(("wake.hybrid.spin_us", spin_us)),
                _ => None,
            };
            for (field, us) in [("deadline_us", p.deadline_us), ("phase_us", p.phase_us)]
                .into_iter()
                .filter_map(|(f, x)| x.map(|x| (f, x)))
                .chain(spin)
            {
                v.check(us <= MAX_PROCESS_US, &format!("rig.{name}.{field}"), || {
                    format!("at most {MAX_PROCESS_US} us (1 s) (got {us})")
                });
            }
        }
    }

    /// The processes' settings, the watchdog against the attitude period (`attitude_period_ns`)
    /// and the startup timeout.
    pub(crate) fn validate(&self, attitude_period_ns: u64, v: &mut Validator) {
        for (name, p) in self.processes() {
            p.validate(name, v);
        }
        // A watchdog shorter than two attitude periods fires between healthy commands.
        v.check(self.watchdog_ms.saturating_mul(1_000_000) >= 2 * attitude_period_ns, "rig.watchdog_ms", || {
            format!("must be at least two attitude periods ({} ms)", (2 * attitude_period_ns).div_ceil(1_000_000))
        });
        v.check(self.startup_timeout_ms > 0, "rig.startup_timeout_ms", || "must be > 0".into());
    }
}

impl ProcessConfig {
    /// `name`: the process's table under `[rig]`.
    fn validate(&self, name: &str, v: &mut Validator) {
        if let Some(prio) = self.priority {
            v.check(prio <= 99, &format!("rig.{name}.priority"), || {
                format!("SCHED_FIFO priorities are 1..=99, 0 for SCHED_OTHER (got {prio})")
            });
        }
        if let Some(WakeConfig::Hybrid { spin_us }) = self.wake {
            v.check(spin_us > 0, &format!("rig.{name}.wake.hybrid.spin_us"), || "must be > 0".into());
        }
        if let Some(d) = self.deadline_us {
            v.check(d > 0, &format!("rig.{name}.deadline_us"), || "must be > 0".into());
        }
    }
}

/// A wait given in ms: at most [`MAX_TIMEOUT_MS`].
pub(crate) fn check_timeout_ms(x: u64, path: &str, v: &mut Validator) {
    v.check(x <= MAX_TIMEOUT_MS, path, || format!("at most {MAX_TIMEOUT_MS} ms (1 h) (got {x})"));
}
