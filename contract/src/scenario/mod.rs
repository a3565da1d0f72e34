//! The scenario: one TOML file that describes one run.
//!
//! Parameters flow one way: TOML, then these typed structs (unknown fields rejected), then
//! [`Scenario::validate`], then the laws and the plant. Every unit is in the field name. Values
//! with a thesis default (drag, rotor constants, rates) may be left out; what a run cannot do
//! without (masses, gains, the reference) is required. See `README.md#scenario-format` for a
//! walk through the format and `scenarios/` for a file per gain table of the thesis.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

use crate::time::{period_ns, s_to_ns};
use noise::*;
use verdict::{GoldenConfig, Verdict};

pub mod events;
pub mod noise;
pub mod sensors;
pub mod verdict;

/// The schema version this build reads.
pub const SCHEMA_VERSION: u32 = 1;

/// The longest run, s (about 11.6 days; far inside the 584 years a u64 of nanoseconds holds):
/// longer soak tests are several runs.
pub const MAX_DURATION_S: f64 = 1e6;
/// The longest of the rig's waits and timeouts given in ms (watchdog, startup, lost link): 1 h.
pub const MAX_TIMEOUT_MS: u64 = 3_600_000;
/// The longest a run waits for a remote role to join, s: one day.
pub const MAX_JOIN_TIMEOUT_S: u64 = 86_400;
/// The largest per-process time in us (a deadline, a phase, a spin): 1 s.
pub const MAX_PROCESS_US: u64 = 1_000_000;

/// Standard gravity used by default, m/s^2 (the thesis's value).
pub const GRAVITY_M_S2: f64 = 9.81;
/// Rotor speed bound of the thesis, RPM.
pub const ROTOR_MAX_RPM: f64 = 7000.0;
/// Thrust coefficient, N/RPM^2: four rotors at 7000 RPM lift twice the nominal 1 kg (notes).
pub const THRUST_COEFF: f64 = 2.0 * 1.0 * GRAVITY_M_S2 / (4.0 * 7000.0 * 7000.0);
/// Torque coefficient, N m/RPM^2: 0.016 m times the thrust coefficient (notes).
pub const TORQUE_COEFF: f64 = 0.016 * THRUST_COEFF;
/// Drag coefficient per earth axis, N s/m (eq 2.29, Table 7.1).
pub const DRAG: f64 = 0.01;

/// One run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Must be [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Short name, used in folder names and reports.
    pub name: String,
    /// What the run shows, and where its numbers come from.
    #[serde(default)]
    pub description: String,
    /// Simulated duration, s; a whole number of plant steps.
    pub duration_s: f64,
    /// Seed of every random stream of the run.
    #[serde(default)]
    pub seed: u64,
    pub plant: PlantConfig,
    /// The model the controllers assume (the thesis's nominal values). Required by every law
    /// that uses a model (all but PID and the example-plant laws).
    #[serde(default)]
    pub nominal: Option<NominalParams>,
    #[serde(default)]
    pub disturbance: Disturbances,
    /// The inner loop. Required for every plant kind.
    pub attitude: AttitudeConfig,
    /// The outer loop. Required when the reference is a position reference.
    #[serde(default)]
    pub position: Option<PositionConfig>,
    pub reference: ReferenceConfig,
    #[serde(default)]
    pub schedule: ScheduleConfig,
    #[serde(default)]
    pub limits: Limits,
    /// Injected timing faults and CPU noise (see [`noise`]), seeded by `seed`.
    #[serde(default)]
    pub noise: NoiseConfig,
    /// A role on another host (`rig run --remote attitude`): the bridge's endpoint and peers.
    #[serde(default)]
    pub remote: Option<RemoteConfig>,
    /// What the loops measure (see [`crate::sensors`]); absent: they read the true state.
    #[serde(default)]
    pub sensors: Option<sensors::SensorsConfig>,
    /// What happens to the vehicle when (see [`crate::events`]).
    #[serde(default)]
    pub events: Vec<events::Event>,
    /// What the run must show to pass (see [`verdict`]).
    #[serde(default)]
    pub verdicts: Vec<Verdict>,
    /// Tolerances for a comparison with a golden summary (`--golden FILE`).
    #[serde(default)]
    pub golden: GoldenConfig,
    /// How `rig run` places and times the processes (ignored by `rig sim`, but for the watchdog
    /// and the failsafe, which act in every mode).
    #[serde(default)]
    pub rig: RigConfig,
}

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
    #[serde(default = "yes")]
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
    #[serde(default = "yes")]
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
/// and the recorder at SCHED_OTHER on core 0; lockstep: everything on core 0, SCHED_OTHER).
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
    Hybrid { spin_us: u64 },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MissConfig {
    RunLate,
    Skip,
}

/// Which plant, and its true parameters.
#[allow(clippy::large_enum_variant)] // read once per run; boxing would only obscure the schema
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum PlantConfig {
    /// The nonlinear 6-DOF quadrotor of the notes (eqs 2.18-2.24, 2.29, 2.30).
    Quadrotor(QuadrotorPlant),
    /// The single-axis design model `q_dot = l u / J + d`, `theta_dot = q` (eqs 4.20-4.21).
    SingleAxis(SingleAxisPlant),
    /// The chapter 4.2 example `x_dot = a1 x + a2 x^2 + u + d` (eq 4.1).
    Example(ExamplePlant),
}

/// Integration step and publication rate, common to every plant kind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantTiming {
    /// Fixed RK4 step, ns (default 100_000 = 0.1 ms).
    #[serde(default = "default_step_ns")]
    pub step_ns: u64,
    /// State publication rate, Hz (default 1000); its period is a whole number of steps. Commands
    /// may take effect at any step.
    #[serde(default = "default_plant_rate")]
    pub rate_hz: u32,
}

impl Default for PlantTiming {
    fn default() -> Self {
        Self { step_ns: default_step_ns(), rate_hz: default_plant_rate() }
    }
}

fn default_step_ns() -> u64 {
    100_000
}
fn default_plant_rate() -> u32 {
    1000
}

/// True parameters of the 6-DOF plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadrotorPlant {
    #[serde(default)]
    pub timing: PlantTiming,
    /// Mass, kg (> 0).
    pub mass_kg: f64,
    /// Moment arm about body x and y, m (> 0).
    pub arm_m: f64,
    /// `[Jx, Jy, Jz]`, kg m^2 (> 0).
    pub inertia_kg_m2: [f64; 3],
    /// Drag per earth axis, N s/m (>= 0; default 0.01).
    #[serde(default = "default_drag")]
    pub drag_n_s_m: [f64; 3],
    /// `KT`, N/RPM^2 (> 0; default [`THRUST_COEFF`]).
    #[serde(default = "default_kt")]
    pub thrust_coeff_n_per_rpm2: f64,
    /// `KQ`, N m/RPM^2 (> 0; default [`TORQUE_COEFF`]).
    #[serde(default = "default_kq")]
    pub torque_coeff_nm_per_rpm2: f64,
    /// Upper rotor speed bound, RPM (> 0; default 7000). The lower bound is 0.
    #[serde(default = "default_rotor_max")]
    pub rotor_max_rpm: f64,
    /// Ground effect of eq 2.30 (default on).
    #[serde(default = "yes")]
    pub ground_effect: bool,
    /// First-order motor lag time constant, s (> 0). Absent: no lag, as in the thesis.
    #[serde(default)]
    pub motor_time_constant_s: Option<f64>,
    /// m/s^2 (> 0; default 9.81).
    #[serde(default = "default_gravity")]
    pub gravity_m_s2: f64,
    #[serde(default)]
    pub initial: QuadrotorInitial,
}

/// Initial state of the 6-DOF plant.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadrotorInitial {
    /// m, earth frame, z up (z >= 0).
    #[serde(default)]
    pub position_m: [f64; 3],
    #[serde(default)]
    pub velocity_m_s: [f64; 3],
    /// ZYX `[roll, pitch, yaw]`, rad.
    #[serde(default)]
    pub euler_rad: [f64; 3],
    /// `[p, q, r]`, rad/s.
    #[serde(default)]
    pub body_rate_rad_s: [f64; 3],
    /// Initial rotor speeds, RPM (only meaningful with a motor lag). Absent: the true hover speed.
    #[serde(default)]
    pub rotor_rpm: Option<[f64; 4]>,
}

/// The single-axis design model (eqs 4.20-4.21).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SingleAxisPlant {
    #[serde(default)]
    pub timing: PlantTiming,
    /// Which attitude axis the model stands for (default pitch, as in the thesis).
    #[serde(default)]
    pub axis: Axis,
    /// True inertia about the axis, kg m^2 (> 0).
    pub inertia_kg_m2: f64,
    /// True moment arm, m (> 0); use 1 for yaw, where `u` is a torque.
    pub arm_m: f64,
    /// Initial angle, rad.
    #[serde(default)]
    pub initial_angle_rad: f64,
    /// Initial rate, rad/s.
    #[serde(default)]
    pub initial_rate_rad_s: f64,
}

/// The chapter 4.2 example plant (eq 4.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExamplePlant {
    #[serde(default)]
    pub timing: PlantTiming,
    /// Linear coefficient (thesis: 1).
    pub a1: f64,
    /// True quadratic coefficient (thesis: 1 nominal, 1 +- 0.5 uncertain).
    pub a2: f64,
    #[serde(default)]
    pub initial_x: f64,
}

/// An attitude axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    Roll,
    #[default]
    Pitch,
    Yaw,
}

impl Axis {
    /// Index in `[roll, pitch, yaw]` arrays.
    pub fn index(self) -> usize {
        self as usize
    }
    pub fn name(self) -> &'static str {
        ["roll", "pitch", "yaw"][self.index()]
    }
}

/// What every controller assumes about the vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NominalParams {
    /// kg (> 0).
    pub mass_kg: f64,
    /// m (> 0).
    pub arm_m: f64,
    /// `[Jx, Jy, Jz]`, kg m^2 (> 0).
    pub inertia_kg_m2: [f64; 3],
    #[serde(default = "default_drag")]
    pub drag_n_s_m: [f64; 3],
    #[serde(default = "default_kt")]
    pub thrust_coeff_n_per_rpm2: f64,
    #[serde(default = "default_kq")]
    pub torque_coeff_nm_per_rpm2: f64,
    #[serde(default = "default_rotor_max")]
    pub rotor_max_rpm: f64,
    #[serde(default = "default_gravity")]
    pub gravity_m_s2: f64,
}

impl NominalParams {
    /// The thesis's nominal vehicle (Table 7.1).
    pub fn thesis() -> Self {
        Self {
            mass_kg: 1.0,
            arm_m: 0.25,
            inertia_kg_m2: [0.05, 0.05, 0.09],
            drag_n_s_m: default_drag(),
            thrust_coeff_n_per_rpm2: THRUST_COEFF,
            torque_coeff_nm_per_rpm2: TORQUE_COEFF,
            rotor_max_rpm: ROTOR_MAX_RPM,
            gravity_m_s2: GRAVITY_M_S2,
        }
    }
}

fn default_drag() -> [f64; 3] {
    [DRAG; 3]
}
fn default_kt() -> f64 {
    THRUST_COEFF
}
fn default_kq() -> f64 {
    TORQUE_COEFF
}
fn default_rotor_max() -> f64 {
    ROTOR_MAX_RPM
}
fn default_gravity() -> f64 {
    GRAVITY_M_S2
}
fn yes() -> bool {
    true
}

/// Bounded disturbances: `d1` on the translational accelerations (earth frame), `d2` on the
/// angular accelerations, each `bias + varying(t)`. Absent channels are zero.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Disturbances {
    /// `d1`, m/s^2, per earth axis `x`, `y`, `z`.
    #[serde(default)]
    pub outer: Xyz<DisturbanceChannel>,
    /// `d2`, rad/s^2, per body axis `roll`, `pitch`, `yaw` (also the single-axis model's `d`).
    #[serde(default)]
    pub inner: Rpy<DisturbanceChannel>,
    /// `d` of the chapter 4.2 example plant.
    #[serde(default)]
    pub example: DisturbanceChannel,
}

/// Per earth axis.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Xyz<T> {
    #[serde(default)]
    pub x: T,
    #[serde(default)]
    pub y: T,
    #[serde(default)]
    pub z: T,
}

/// Per attitude axis.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rpy<T> {
    #[serde(default)]
    pub roll: T,
    #[serde(default)]
    pub pitch: T,
    #[serde(default)]
    pub yaw: T,
}

impl<T> Rpy<T> {
    pub fn get(&self, axis: Axis) -> &T {
        match axis {
            Axis::Roll => &self.roll,
            Axis::Pitch => &self.pitch,
            Axis::Yaw => &self.yaw,
        }
    }
}

/// One disturbance channel: `bias + varying(t)`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceChannel {
    /// Constant part (Table 7.1: 0.2 on d1, 1 on d2).
    #[serde(default)]
    pub bias: f64,
    /// Time-varying part; absent: none.
    #[serde(default)]
    pub varying: Option<Varying>,
}

/// The varying part of a disturbance: bounded by `amplitude` by construction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Varying {
    /// `amplitude sin(2 pi frequency_hz t + phase_rad)`.
    Sinusoid {
        amplitude: f64,
        frequency_hz: f64,
        #[serde(default)]
        phase_rad: f64,
    },
    /// Seeded band-limited noise in `[-amplitude, amplitude]`: random knots every
    /// `1 / (2 bandwidth_hz)`, joined by smoothstep, so it has no energy to speak of above the
    /// bandwidth and never exceeds the bound.
    Noise { amplitude: f64, bandwidth_hz: f64 },
}

/// The inner loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeConfig {
    /// Hz (default 1000); its period is a whole number of plant periods.
    #[serde(default = "default_attitude_rate")]
    pub rate_hz: u32,
    /// What `e_dot` is for the sliding-mode laws (eq 4.29 uses the body rate).
    #[serde(default)]
    pub error_rate: ErrorRate,
    pub law: AttitudeLawConfig,
}

fn default_attitude_rate() -> u32 {
    1000
}

/// What the inner laws use as `e_dot`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorRate {
    /// The body rate itself (eq 4.29; the thesis).
    #[default]
    BodyRate,
    /// Body rate minus the setpoint's reference rate (a documented variant).
    RateError,
}

/// Gains per attitude axis; axes a plant does not have may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisGains<G> {
    // serde takes a missing `Option` as `None`; no `default` attribute, which would ask `G: Default`.
    pub roll: Option<G>,
    pub pitch: Option<G>,
    pub yaw: Option<G>,
}

impl<G> AxisGains<G> {
    pub fn get(&self, axis: Axis) -> Option<&G> {
        match axis {
            Axis::Roll => self.roll.as_ref(),
            Axis::Pitch => self.pitch.as_ref(),
            Axis::Yaw => self.yaw.as_ref(),
        }
    }
}

/// The inner law and its gains. `e = angle - reference`, `s = a e + e_dot` (notes, ch. 4-5, 7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum AttitudeLawConfig {
    /// PID (eq 7.1, Tables 3.x and 7.3).
    Pid(AxisGains<PidGains>),
    /// Sign SMC with the exact model, eq 4.24: `u = -k sgn(s) - (J/l) a e_dot`.
    SignExact(AxisGains<SignExactGains>),
    /// Robust sign SMC, eq 4.40: `u = -(k1 + k2 |e_dot|) sgn(s)`.
    SignRobust(AxisGains<SignRobustGains>),
    /// Boundary layer, eq 5.6: `u = -k sat(s/eps) - (J/l) a e_dot`.
    Sat(AxisGains<SatGains>),
    /// Robust boundary layer, eq 5.11: `u = -(k1 + k2 |e_dot|) sat(s/eps)`.
    SatRobust(AxisGains<SatRobustGains>),
    /// Approximate sign, eq 5.2: `u = -k s / (|s| + eps2)`.
    Approx(AxisGains<ApproxGains>),
    /// Mixed, eq 5.17: `u = -k1a sat(s/eps) - (k1b + k2 |e_dot|) sgn(s)`.
    Mixed(AxisGains<MixedGains>),
    /// Chapter 7, eq 7.2: `u = -k1 sat(s/eps) - k2 e_dot` (Table 7.2).
    Ch7(AxisGains<Ch7Gains>),
    /// Sign SMC of the chapter 4.2 example plant, eq 4.10 (example plant only).
    ExampleSign(ExampleSignGains),
    /// PID of the chapter 4.2 example plant, Tables 4.1/4.2 (example plant only).
    ExamplePid(ExamplePidGains),
    /// A law from another crate, registered under `name` (see `attitude_ctl::plugin`).
    Plugin(PluginLaw),
}

/// `[attitude.law.plugin]`: a registered law chosen by name, with its own parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PluginLaw {
    /// The name the law was registered under.
    pub name: String,
    /// Handed to the law's constructor as they are (it checks them and names what is wrong).
    #[serde(default)]
    pub params: toml::Table,
}

impl PluginLaw {
    /// The number parameter `name` (an integer is taken as a float), or `default` when absent.
    pub fn number(&self, name: &str, default: Option<f64>) -> Result<f64, String> {
        match self.params.get(name) {
            Some(toml::Value::Float(x)) if x.is_finite() => Ok(*x),
            Some(toml::Value::Integer(i)) => Ok(*i as f64),
            Some(other) => Err(format!("params.{name}: must be a finite number (got {other})")),
            None => default.ok_or_else(|| format!("params.{name}: required")),
        }
    }

    /// Refuses parameters the law does not know: a typo must not leave a default in place.
    pub fn reject_unknown(&self, known: &[&str]) -> Result<(), String> {
        match self.params.keys().find(|k| !known.contains(&k.as_str())) {
            Some(k) => Err(format!("params.{k}: unknown parameter (this law takes {})", known.join(", "))),
            None => Ok(()),
        }
    }
}

impl AttitudeLawConfig {
    /// The name used in the scenario file.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Pid(_) => "pid",
            Self::SignExact(_) => "sign_exact",
            Self::SignRobust(_) => "sign_robust",
            Self::Sat(_) => "sat",
            Self::SatRobust(_) => "sat_robust",
            Self::Approx(_) => "approx",
            Self::Mixed(_) => "mixed",
            Self::Ch7(_) => "ch7",
            Self::ExampleSign(_) => "example_sign",
            Self::ExamplePid(_) => "example_pid",
            Self::Plugin(_) => "plugin",
        }
    }

    /// The name a summary shows: a plugin's registered name.
    pub fn display_name(&self) -> String {
        match self {
            Self::Plugin(p) => p.name.clone(),
            other => other.name().to_string(),
        }
    }
    fn is_example(&self) -> bool {
        matches!(self, Self::ExampleSign(_) | Self::ExamplePid(_))
    }
    fn needs_model(&self) -> bool {
        !matches!(self, Self::Pid(_) | Self::ExampleSign(_) | Self::ExamplePid(_) | Self::Plugin(_))
    }
}

/// `u = kp e + ki int(e) + kd e_dot`, integral by forward Euler at the loop rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    /// Which error the gains act on. Tables 3.x: `reference_minus_measured`; Tables 4.x and 7.3
    /// (negative angle gains): `measured_minus_reference`.
    pub error_sign: ErrorSign,
    /// Anti-windup: stop integrating while the output is saturated (rotor clamp or tilt limit)
    /// and the error would drive it further in. Off in the thesis presets.
    #[serde(default)]
    pub anti_windup: bool,
    /// Clamp on `|ki int(e)|`, in output units (> 0). Absent: unbounded (the thesis).
    #[serde(default)]
    pub integral_limit: Option<f64>,
    /// What the derivative acts on (default `error`: the notes' reading; `measurement` makes the
    /// Table 7.3 cascade unstable even linearised).
    #[serde(default)]
    pub derivative_on: DerivativeOn,
}

/// What a PID differentiates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DerivativeOn {
    /// The error's rate: `rate - reference rate` (no kick, with the reference differentiated by
    /// the loop that owns it).
    #[default]
    Error,
    /// The measured rate alone (the reference's rate is ignored).
    Measurement,
}

/// PID of the chapter 4.2 example plant. On this first-order plant `e_dot = x_dot` contains `u`
/// itself, so the law is solved for `u` with the nominal model `f(x) = a1 x + a2 x^2`:
/// `u = (kp e + ki int(e) + kd sigma f(x)) / (1 - kd sigma)`, `sigma` the error sign.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExamplePidGains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    pub error_sign: ErrorSign,
    /// Nominal linear coefficient (thesis: 1).
    pub a1: f64,
    /// Nominal quadratic coefficient (thesis: 1).
    pub a2: f64,
}

/// Sign convention of a PID's error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorSign {
    ReferenceMinusMeasured,
    MeasuredMinusReference,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignExactGains {
    pub a: f64,
    pub k: f64,
}
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignRobustGains {
    pub a: f64,
    pub k1: f64,
    pub k2: f64,
}
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SatGains {
    pub a: f64,
    pub k: f64,
    pub eps: f64,
}
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SatRobustGains {
    pub a: f64,
    pub k1: f64,
    pub k2: f64,
    pub eps: f64,
}
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApproxGains {
    pub a: f64,
    pub k: f64,
    pub eps2: f64,
}
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MixedGains {
    pub a: f64,
    pub k1a: f64,
    pub k1b: f64,
    pub k2: f64,
    pub eps: f64,
}
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ch7Gains {
    pub a: f64,
    pub k1: f64,
    pub k2: f64,
    pub eps: f64,
}
/// Eq 4.10: `u = -k1 sgn(s) x^2 - k2 sgn(s) - a1 x`, with `s = e = x - x_ref`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExampleSignGains {
    pub k1: f64,
    pub k2: f64,
    /// The known linear coefficient the law cancels (thesis: 1).
    pub a1: f64,
}

/// The outer loop: x and y by one law, altitude by its own, yaw reference held.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionConfig {
    /// Hz (default 100); its period is a whole number of plant periods.
    #[serde(default = "default_position_rate")]
    pub rate_hz: u32,
    /// Limit on the tilt of the attitude reference, degrees (0 < limit < 90). Absent: none (thesis).
    #[serde(default)]
    pub tilt_limit_deg: Option<f64>,
    pub law: PositionLawConfig,
    /// The altitude law; required, except with a plugin `law`, which flies all three axes.
    #[serde(default)]
    pub altitude: Option<PositionLawConfig>,
}

fn default_position_rate() -> u32 {
    100
}

/// Gains for x and y.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct XyGains<G> {
    pub x: G,
    pub y: G,
}

/// A position law. `e = reference - position`, `e_dot = reference rate - velocity`, output `w`:
/// `pitch_ref = w_x`, `roll_ref = -w_y` (at zero yaw), thrust `m0 g (1 + w_z)` (notes, ch. 6-7).
/// For `law`, the gains are given per axis (`x`, `y`); for `altitude`, once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum PositionLawConfig {
    /// PID (Tables 3.3, 7.3 position rows).
    Pid(AxesOrOne<PidGains>),
    /// CSMC with switching term, eq 6.3.
    CsmcSwitching(AxesOrOne<CsmcSwitchingGains>),
    /// CSMC for uncertain mass, eqs 6.10/7.3 (Table 7.2).
    Csmc(AxesOrOne<CsmcGains>),
    /// Agile adaptive-surface law, eq 7.4 (Table 7.4).
    Agile(AxesOrOne<AgileGains>),
    /// CSMC plus integral action: removes the sag under mass error (the rig's altitude default).
    CsmcIntegral(AxesOrOne<CsmcIntegralGains>),
    /// A whole outer loop from another crate (x, y and altitude), registered under `name` (see
    /// `position_ctl::plugin`). Only as `position.law`, without `position.altitude`.
    Plugin(PluginLaw),
}

impl PositionLawConfig {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Pid(_) => "pid",
            Self::CsmcSwitching(_) => "csmc_switching",
            Self::Csmc(_) => "csmc",
            Self::Agile(_) => "agile",
            Self::CsmcIntegral(_) => "csmc_integral",
            Self::Plugin(_) => "plugin",
        }
    }

    /// The name a summary shows: a plugin's registered name.
    pub fn display_name(&self) -> String {
        match self {
            Self::Plugin(p) => p.name.clone(),
            other => other.name().to_string(),
        }
    }
}

/// Either one gain set (altitude) or one per horizontal axis (`x`, `y`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum AxesOrOne<G> {
    Xy(XyGains<G>),
    One(G),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CsmcSwitchingGains {
    pub a2: f64,
    pub k3: f64,
    /// `L = max |d1|`, m/s^2.
    pub disturbance_bound: f64,
}
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CsmcGains {
    pub a2: f64,
    pub k3: f64,
    pub k4: f64,
    /// Documented variant: add 6.3's robust term in boundary-layer form, `(m0/T) L sat(s/eps)`.
    #[serde(default)]
    pub robust: Option<RobustTerm>,
}
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobustTerm {
    /// `L`, m/s^2 (>= 0).
    pub disturbance_bound: f64,
    /// Boundary-layer width (> 0).
    pub eps: f64,
}
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgileGains {
    pub a2: f64,
    pub a3: f64,
    pub k3: f64,
    pub k4: f64,
}
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CsmcIntegralGains {
    pub a2: f64,
    pub k3: f64,
    pub k4: f64,
    /// Integral gain on `e`, 1/(m s) (>= 0).
    pub ki: f64,
    /// Clamp on `|ki int(e)|`, dimensionless (> 0).
    pub integral_limit: f64,
}

/// What the vehicle follows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ReferenceConfig {
    /// Hold one position.
    Hold {
        position_m: [f64; 3],
        #[serde(default)]
        yaw_rad: f64,
    },
    /// Jump from `from_m` to `to_m` at `at_s`.
    Step {
        from_m: [f64; 3],
        to_m: [f64; 3],
        at_s: f64,
        #[serde(default)]
        yaw_rad: f64,
    },
    /// Piecewise-constant positions; each point holds from its `at_s` on (the first at 0).
    Waypoints { points: Vec<Waypoint> },
    /// A horizontal circle starting at `center + (radius, 0, 0)`, counter-clockwise.
    Circle {
        center_m: [f64; 3],
        radius_m: f64,
        period_s: f64,
        #[serde(default)]
        yaw_rad: f64,
    },
    /// A horizontal figure-eight (Gerono lemniscate) of half-width `size_m`.
    FigureEight {
        center_m: [f64; 3],
        size_m: f64,
        period_s: f64,
        #[serde(default)]
        yaw_rad: f64,
    },
    /// A direct attitude reference (no position loop): `[roll, pitch, yaw]` from `from_rad` to
    /// `to_rad` at `at_s`. For the single-axis model, or the 6-DOF plant flown on its inner loop
    /// with hover thrust.
    AttitudeStep { from_rad: [f64; 3], to_rad: [f64; 3], at_s: f64 },
    /// The example plant's scalar reference, from `from` to `to` at `at_s`.
    ScalarStep { from: f64, to: f64, at_s: f64 },
}

impl ReferenceConfig {
    /// Whether this is a position reference (needs the position loop).
    pub fn is_position(&self) -> bool {
        !matches!(self, Self::AttitudeStep { .. } | Self::ScalarStep { .. })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    pub at_s: f64,
    pub position_m: [f64; 3],
    #[serde(default)]
    pub yaw_rad: f64,
}

/// Settings of the explicit schedule.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleConfig {
    /// A rotor command takes effect this many plant steps after the state it was computed from
    /// (default 0: the thesis's ideal).
    #[serde(default)]
    pub actuation_delay_steps: u64,
}

/// When a run counts as diverged (and stops).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Tilt (angle between body z and earth z), degrees (default 80).
    #[serde(default = "default_max_tilt")]
    pub max_tilt_deg: f64,
    /// Distance from the reference, m (default 50).
    #[serde(default = "default_max_pos_err")]
    pub max_position_error_m: f64,
    /// Single-axis model: `|angle - reference|`, rad (default 1.5).
    #[serde(default = "default_max_angle_err")]
    pub max_angle_error_rad: f64,
    /// Example plant: `|x - reference|` (default 100).
    #[serde(default = "default_max_scalar_err")]
    pub max_scalar_error: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_tilt_deg: default_max_tilt(),
            max_position_error_m: default_max_pos_err(),
            max_angle_error_rad: default_max_angle_err(),
            max_scalar_error: default_max_scalar_err(),
        }
    }
}
fn default_max_tilt() -> f64 {
    80.0
}
fn default_max_pos_err() -> f64 {
    50.0
}
fn default_max_angle_err() -> f64 {
    1.5
}
fn default_max_scalar_err() -> f64 {
    100.0
}

impl PlantConfig {
    pub fn timing(&self) -> PlantTiming {
        match self {
            Self::Quadrotor(p) => p.timing,
            Self::SingleAxis(p) => p.timing,
            Self::Example(p) => p.timing,
        }
    }
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Quadrotor(_) => "quadrotor",
            Self::SingleAxis(_) => "single_axis",
            Self::Example(_) => "example",
        }
    }
}

/// Integer-nanosecond timing of a validated scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunTiming {
    pub step_ns: u64,
    pub plant_period_ns: u64,
    pub attitude_period_ns: u64,
    /// `None` when the run has no position loop.
    pub position_period_ns: Option<u64>,
    pub duration_ns: u64,
}

impl Scenario {
    /// Parses TOML; `origin` names the source in errors (a path, or `<built-in default>`).
    pub fn from_toml(src: &str, origin: &str) -> Result<Self, ScenarioError> {
        let scenario: Scenario = toml::from_str(src).map_err(|e| ScenarioError {
            origin: origin.to_string(),
            line: e.span().map(|s| line_of(src, s.start)),
            field: e.span().and_then(|s| key_at(src, s.start)).filter(|k| !e.message().contains(&format!("`{k}`"))),
            message: e.message().trim().to_string(),
        })?;
        scenario.validate().map_err(|mut errors| {
            // Locate the first problem's field in the file.
            let first = errors.remove(0);
            let line = locate(src, &first.path);
            let more = errors.iter().map(|e| format!("\n  also {}: {}", e.path, e.message)).collect::<String>();
            ScenarioError {
                origin: origin.to_string(),
                line,
                field: Some(first.path),
                message: format!("{}{more}", first.message),
            }
        })?;
        Ok(scenario)
    }

    /// Reads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let src = crate::files::read_text(path).map_err(|e| ScenarioError {
            origin: path.display().to_string(),
            line: None,
            field: None,
            message: format!("cannot read the scenario: {e}"),
        })?;
        Self::from_toml(&src, &path.display().to_string())
    }

    /// The scenario as TOML (what a log stores to explain itself).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a scenario always serialises")
    }

    /// Integer timing; call on a validated scenario.
    pub fn timing(&self) -> RunTiming {
        let t = self.plant.timing();
        RunTiming {
            step_ns: t.step_ns,
            plant_period_ns: period_ns(t.rate_hz).unwrap_or(t.step_ns),
            attitude_period_ns: period_ns(self.attitude.rate_hz).unwrap_or(t.step_ns),
            position_period_ns: self
                .position
                .as_ref()
                .filter(|_| self.reference.is_position())
                .map(|p| period_ns(p.rate_hz).unwrap_or(t.step_ns)),
            duration_ns: s_to_ns(self.duration_s).unwrap_or(0),
        }
    }

    /// The controllers after each `controller` event, in time order: each stage is this scenario
    /// with the event's (and every earlier one's) `set` applied, without events. Errors name the
    /// event's index.
    pub fn controller_stages(&self) -> Result<Vec<ControllerStage>, (usize, String)> {
        let mut order: Vec<(usize, &events::Event)> =
            self.events.iter().enumerate().filter(|(_, e)| e.controller.is_some()).collect();
        order.sort_by(|a, b| a.1.at_s.total_cmp(&b.1.at_s));
        let mut base = self.clone();
        base.events.clear();
        base.verdicts.clear();
        let mut table = toml::Table::try_from(&base).map_err(|e| (0, e.to_string()))?;
        let mut stages = vec![];
        let mut prev_at = f64::NEG_INFINITY;
        for (i, e) in order {
            let c = e.controller.as_ref().expect("filtered");
            if e.at_s - c.warmup_s < prev_at {
                return Err((
                    i,
                    format!("its warm-up ({} s before at_s) overlaps the previous controller event", c.warmup_s),
                ));
            }
            prev_at = e.at_s + c.blend_s;
            for (path, value) in &c.set {
                if !(path.starts_with("attitude.") || path.starts_with("position.")) {
                    return Err((i, format!("`{path}`: a controller event sets attitude.* or position.* only")));
                }
                crate::edit::set_path(&mut table, path, Some(value.clone())).map_err(|m| (i, m))?;
            }
            let next: Scenario =
                table.clone().try_into().map_err(|e: toml::de::Error| (i, e.message().trim().to_string()))?;
            if let Err(errors) = next.validate() {
                let text: Vec<String> = errors.iter().map(|e| format!("{}: {}", e.path, e.message)).collect();
                return Err((i, format!("the controller it makes is invalid: {}", text.join("; "))));
            }
            let same_rates = next.attitude.rate_hz == base.attitude.rate_hz
                && next.position.as_ref().map(|p| p.rate_hz) == base.position.as_ref().map(|p| p.rate_hz)
                && next.position.is_some() == base.position.is_some();
            if !same_rates {
                return Err((i, "a controller event cannot change a loop's rate or remove a loop".into()));
            }
            let ns = |s: f64| (s.max(0.0) * 1e9).round() as u64;
            let last = stages.last().map_or(&base, |st: &ControllerStage| &st.scenario);
            stages.push(ControllerStage {
                event: i,
                at_ns: ns(e.at_s),
                warmup_from_ns: ns(e.at_s - c.warmup_s),
                blend_ns: ns(c.blend_s),
                attitude_changed: next.attitude != last.attitude,
                position_changed: next.position != last.position,
                scenario: next,
            });
        }
        Ok(stages)
    }

    /// Upper bounds of the integer times that become `Duration`s and nanoseconds in the processes
    /// (beyond them a product overflows or a deadline lies past the end of time).
    fn check_time_limits(&self, v: &mut Validator) {
        let ms = [("rig.watchdog_ms", self.rig.watchdog_ms), ("rig.startup_timeout_ms", self.rig.startup_timeout_ms)];
        let remote_ms = self.remote.as_ref().map(|r| ("remote.link_timeout_ms", r.link_timeout_ms));
        for (path, x) in ms.into_iter().chain(remote_ms) {
            v.check(x <= MAX_TIMEOUT_MS, path, || format!("at most {MAX_TIMEOUT_MS} ms (1 h) (got {x})"));
        }
        if let Some(r) = &self.remote {
            v.check(r.join_timeout_s <= MAX_JOIN_TIMEOUT_S, "remote.join_timeout_s", || {
                format!("at most {MAX_JOIN_TIMEOUT_S} s (a day) (got {})", r.join_timeout_s)
            });
        }
        for (name, p) in [
            ("plant", &self.rig.plant),
            ("attitude", &self.rig.attitude),
            ("position", &self.rig.position),
            ("recorder", &self.rig.recorder),
        ] {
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

    /// The nominal model, or the thesis's when the scenario gives none.
    pub fn nominal_or_thesis(&self) -> NominalParams {
        self.nominal.clone().unwrap_or_else(NominalParams::thesis)
    }

    /// Checks ranges and everything that spans fields. Returns every problem found.
    pub fn validate(&self) -> Result<(), Vec<FieldError>> {
        let mut v = Validator::default();
        v.check(self.schema_version == SCHEMA_VERSION, "schema_version", || {
            format!("this rig reads schema version {SCHEMA_VERSION}, the file says {}", self.schema_version)
        });
        v.check(!self.name.trim().is_empty(), "name", || "must not be empty".into());

        let t = self.plant.timing();
        let plant_path = format!("plant.{}.timing", self.plant.kind());
        v.check(t.step_ns > 0, &format!("{plant_path}.step_ns"), || "must be > 0".into());
        let plant_period = period_ns(t.rate_hz);
        match plant_period {
            None => v.fail(
                &format!("{plant_path}.rate_hz"),
                format!("{} Hz does not divide a second into whole nanoseconds", t.rate_hz),
            ),
            Some(p) if t.step_ns > 0 && p % t.step_ns != 0 => v.fail(
                &format!("{plant_path}.rate_hz"),
                format!("the plant period ({p} ns) must be a whole number of plant steps ({} ns)", t.step_ns),
            ),
            _ => {}
        }
        let d = self.duration_s;
        match s_to_ns(d) {
            _ if !d.is_finite() => v.fail("duration_s", format!("must be a finite number of seconds (got {d})")),
            _ if d > MAX_DURATION_S => v.fail(
                "duration_s",
                format!(
                    "at most {MAX_DURATION_S:e} s (about 11.6 days; split longer soak tests into runs) (got {d:e} s)"
                ),
            ),
            Some(d) if d > 0 && t.step_ns > 0 && d % t.step_ns == 0 => {}
            Some(d) if d > 0 => {
                v.fail("duration_s", format!("must be a whole number of plant steps ({} ns)", t.step_ns))
            }
            _ => v.fail("duration_s", format!("must be > 0 s (got {d})")),
        }
        self.check_time_limits(&mut v);
        let loop_rate = |rate: u32, path: &str, v: &mut Validator| {
            match (period_ns(rate), plant_period) {
            (None, _) => v.fail(path, format!("{rate} Hz does not divide a second into whole nanoseconds")),
            (Some(p), Some(pp)) if p % pp != 0 => v.fail(
                path,
                format!("the loop period ({p} ns) must be a whole number of plant periods ({pp} ns): a loop reads published states"),
            ),
            _ => {}
        }
        };
        loop_rate(self.attitude.rate_hz, "attitude.rate_hz", &mut v);
        if let Some(p) = &self.position {
            loop_rate(p.rate_hz, "position.rate_hz", &mut v);
        }

        // Plant parameters.
        match &self.plant {
            PlantConfig::Quadrotor(q) => {
                let b = "plant.quadrotor";
                v.positive(q.mass_kg, &format!("{b}.mass_kg"));
                v.positive(q.arm_m, &format!("{b}.arm_m"));
                v.positive_all(&q.inertia_kg_m2, &format!("{b}.inertia_kg_m2"));
                v.non_negative_all(&q.drag_n_s_m, &format!("{b}.drag_n_s_m"));
                v.positive(q.thrust_coeff_n_per_rpm2, &format!("{b}.thrust_coeff_n_per_rpm2"));
                v.positive(q.torque_coeff_nm_per_rpm2, &format!("{b}.torque_coeff_nm_per_rpm2"));
                v.positive(q.rotor_max_rpm, &format!("{b}.rotor_max_rpm"));
                v.positive(q.gravity_m_s2, &format!("{b}.gravity_m_s2"));
                if let Some(tau) = q.motor_time_constant_s {
                    v.positive(tau, &format!("{b}.motor_time_constant_s"));
                }
                let i = &q.initial;
                v.finite_all(&i.position_m, &format!("{b}.initial.position_m"));
                v.check(i.position_m[2] >= 0.0, &format!("{b}.initial.position_m"), || {
                    "z must be >= 0 (the ground is z = 0)".into()
                });
                v.finite_all(&i.velocity_m_s, &format!("{b}.initial.velocity_m_s"));
                v.finite_all(&i.euler_rad, &format!("{b}.initial.euler_rad"));
                v.check(i.euler_rad[1].abs() < 1.5, &format!("{b}.initial.euler_rad"), || {
                    "|pitch| must be < 1.5 rad".into()
                });
                v.finite_all(&i.body_rate_rad_s, &format!("{b}.initial.body_rate_rad_s"));
                if let Some(r) = &i.rotor_rpm {
                    v.check(
                        r.iter().all(|w| (0.0..=q.rotor_max_rpm).contains(w)),
                        &format!("{b}.initial.rotor_rpm"),
                        || format!("each must be within [0, {}]", q.rotor_max_rpm),
                    );
                }
            }
            PlantConfig::SingleAxis(p) => {
                v.positive(p.inertia_kg_m2, "plant.single_axis.inertia_kg_m2");
                v.positive(p.arm_m, "plant.single_axis.arm_m");
                v.finite(p.initial_angle_rad, "plant.single_axis.initial_angle_rad");
                v.finite(p.initial_rate_rad_s, "plant.single_axis.initial_rate_rad_s");
            }
            PlantConfig::Example(p) => {
                v.finite(p.a1, "plant.example.a1");
                v.finite(p.a2, "plant.example.a2");
                v.finite(p.initial_x, "plant.example.initial_x");
            }
        }
        if let Some(n) = &self.nominal {
            v.positive(n.mass_kg, "nominal.mass_kg");
            v.positive(n.arm_m, "nominal.arm_m");
            v.positive_all(&n.inertia_kg_m2, "nominal.inertia_kg_m2");
            v.non_negative_all(&n.drag_n_s_m, "nominal.drag_n_s_m");
            v.positive(n.thrust_coeff_n_per_rpm2, "nominal.thrust_coeff_n_per_rpm2");
            v.positive(n.torque_coeff_nm_per_rpm2, "nominal.torque_coeff_nm_per_rpm2");
            v.positive(n.rotor_max_rpm, "nominal.rotor_max_rpm");
            v.positive(n.gravity_m_s2, "nominal.gravity_m_s2");
        }

        // Disturbances.
        let d = &self.disturbance;
        for (name, ch) in [
            ("outer.x", &d.outer.x),
            ("outer.y", &d.outer.y),
            ("outer.z", &d.outer.z),
            ("inner.roll", &d.inner.roll),
            ("inner.pitch", &d.inner.pitch),
            ("inner.yaw", &d.inner.yaw),
            ("example", &d.example),
        ] {
            let p = format!("disturbance.{name}");
            v.finite(ch.bias, &format!("{p}.bias"));
            match &ch.varying {
                Some(Varying::Sinusoid { amplitude, frequency_hz, phase_rad }) => {
                    v.non_negative(*amplitude, &format!("{p}.varying.sinusoid.amplitude"));
                    v.positive(*frequency_hz, &format!("{p}.varying.sinusoid.frequency_hz"));
                    v.finite(*phase_rad, &format!("{p}.varying.sinusoid.phase_rad"));
                }
                Some(Varying::Noise { amplitude, bandwidth_hz }) => {
                    v.non_negative(*amplitude, &format!("{p}.varying.noise.amplitude"));
                    v.positive(*bandwidth_hz, &format!("{p}.varying.noise.bandwidth_hz"));
                    if let Some(pp) = plant_period {
                        let nyquist = 0.5e9 / pp as f64;
                        v.check(*bandwidth_hz <= nyquist, &format!("{p}.varying.noise.bandwidth_hz"), || {
                            format!("must be <= {nyquist} Hz (half the plant rate)")
                        });
                    }
                }
                None => {}
            }
        }

        // Loops against the plant kind and the reference.
        let law = &self.attitude.law;
        match &self.plant {
            PlantConfig::Example(_) => {
                v.check(law.is_example(), &format!("attitude.law.{}", law.name()), || {
                    "the example plant is flown by `example_sign` or `example_pid`".into()
                });
                v.check(matches!(self.reference, ReferenceConfig::ScalarStep { .. }), "reference", || {
                    "the example plant follows a `scalar_step` reference".into()
                });
            }
            PlantConfig::SingleAxis(p) => {
                v.check(!law.is_example(), &format!("attitude.law.{}", law.name()), || {
                    "example-plant laws fly only the example plant".into()
                });
                v.check(matches!(self.reference, ReferenceConfig::AttitudeStep { .. }), "reference", || {
                    "the single-axis model follows an `attitude_step` reference".into()
                });
                self.check_axis_gains(&mut v, &[p.axis]);
            }
            PlantConfig::Quadrotor(_) => {
                v.check(!law.is_example(), &format!("attitude.law.{}", law.name()), || {
                    "example-plant laws fly only the example plant".into()
                });
                v.check(!matches!(self.reference, ReferenceConfig::ScalarStep { .. }), "reference", || {
                    "`scalar_step` is for the example plant".into()
                });
                self.check_axis_gains(&mut v, &[Axis::Roll, Axis::Pitch, Axis::Yaw]);
                if self.reference.is_position() {
                    v.check(self.position.is_some(), "position", || {
                        "a position reference needs a [position] loop".into()
                    });
                }
            }
        }
        if law.needs_model() && self.nominal.is_none() {
            v.fail("nominal", format!("the `{}` law uses the nominal model: add a [nominal] table", law.name()));
        }
        if let Some(p) = &self.position {
            if self.nominal.is_none() {
                v.fail("nominal", "the position loop uses the nominal model: add a [nominal] table".into());
            }
            if let Some(t) = p.tilt_limit_deg {
                v.check(t > 0.0 && t < 90.0, "position.tilt_limit_deg", || format!("must be within (0, 90) (got {t})"));
            }
            match (&p.law, &p.altitude) {
                (PositionLawConfig::Plugin(pl), alt) => {
                    v.check(!pl.name.trim().is_empty(), "position.law.plugin.name", || {
                        "must name a registered law".into()
                    });
                    v.check(alt.is_none(), "position.altitude", || {
                        "a plugin position law flies altitude too: remove [position.altitude]".into()
                    });
                }
                (law, Some(alt)) => {
                    check_position_law(&mut v, law, "position.law", true);
                    if matches!(alt, PositionLawConfig::Plugin(_)) {
                        v.fail(
                            "position.altitude.plugin",
                            "a plugin flies the whole outer loop: make it position.law".into(),
                        );
                    } else {
                        check_position_law(&mut v, alt, "position.altitude", false);
                    }
                }
                (law, None) => {
                    check_position_law(&mut v, law, "position.law", true);
                    v.fail(
                        "position.altitude",
                        "required: the altitude law (e.g. [position.altitude.csmc_integral])".into(),
                    );
                }
            }
        }

        // Reference.
        let dur = self.duration_s;
        match &self.reference {
            ReferenceConfig::Hold { position_m, yaw_rad } => {
                v.finite_all(position_m, "reference.hold.position_m");
                v.finite(*yaw_rad, "reference.hold.yaw_rad");
            }
            ReferenceConfig::Step { from_m, to_m, at_s, yaw_rad } => {
                v.finite_all(from_m, "reference.step.from_m");
                v.finite_all(to_m, "reference.step.to_m");
                v.check(at_s.is_finite() && *at_s >= 0.0, "reference.step.at_s", || {
                    format!("must be >= 0 (got {at_s})")
                });
                v.finite(*yaw_rad, "reference.step.yaw_rad");
            }
            ReferenceConfig::Waypoints { points } => {
                v.check(!points.is_empty(), "reference.waypoints.points", || "needs at least one point".into());
                v.check(points.first().is_none_or(|p| p.at_s == 0.0), "reference.waypoints.points", || {
                    "the first point holds from at_s = 0".into()
                });
                v.check(points.windows(2).all(|w| w[1].at_s > w[0].at_s), "reference.waypoints.points", || {
                    "at_s must increase".into()
                });
                for (i, p) in points.iter().enumerate() {
                    v.finite_all(&p.position_m, &format!("reference.waypoints.points.{i}.position_m"));
                }
            }
            ReferenceConfig::Circle { center_m, radius_m, period_s, .. } => {
                v.finite_all(center_m, "reference.circle.center_m");
                v.positive(*radius_m, "reference.circle.radius_m");
                v.positive(*period_s, "reference.circle.period_s");
            }
            ReferenceConfig::FigureEight { center_m, size_m, period_s, .. } => {
                v.finite_all(center_m, "reference.figure_eight.center_m");
                v.positive(*size_m, "reference.figure_eight.size_m");
                v.positive(*period_s, "reference.figure_eight.period_s");
            }
            ReferenceConfig::AttitudeStep { from_rad, to_rad, at_s } => {
                v.finite_all(from_rad, "reference.attitude_step.from_rad");
                v.finite_all(to_rad, "reference.attitude_step.to_rad");
                v.check(at_s.is_finite() && *at_s >= 0.0, "reference.attitude_step.at_s", || {
                    format!("must be >= 0 (got {at_s})")
                });
            }
            ReferenceConfig::ScalarStep { from, to, at_s } => {
                v.finite(*from, "reference.scalar_step.from");
                v.finite(*to, "reference.scalar_step.to");
                v.check(at_s.is_finite() && *at_s >= 0.0, "reference.scalar_step.at_s", || {
                    format!("must be >= 0 (got {at_s})")
                });
            }
        }
        let _ = dur;

        for (name, p) in [
            ("plant", &self.rig.plant),
            ("attitude", &self.rig.attitude),
            ("position", &self.rig.position),
            ("recorder", &self.rig.recorder),
        ] {
            if let Some(prio) = p.priority {
                v.check(prio <= 99, &format!("rig.{name}.priority"), || {
                    format!("SCHED_FIFO priorities are 1..=99, 0 for SCHED_OTHER (got {prio})")
                });
            }
            if let Some(WakeConfig::Hybrid { spin_us }) = p.wake {
                v.check(spin_us > 0, &format!("rig.{name}.wake.hybrid.spin_us"), || "must be > 0".into());
            }
            if let Some(d) = p.deadline_us {
                v.check(d > 0, &format!("rig.{name}.deadline_us"), || "must be > 0".into());
            }
        }
        // A watchdog shorter than two attitude periods fires between healthy commands.
        let attitude_period_ns = self.timing().attitude_period_ns;
        v.check(self.rig.watchdog_ms.saturating_mul(1_000_000) >= 2 * attitude_period_ns, "rig.watchdog_ms", || {
            format!("must be at least two attitude periods ({} ms)", (2 * attitude_period_ns).div_ceil(1_000_000))
        });
        v.check(self.rig.startup_timeout_ms > 0, "rig.startup_timeout_ms", || "must be > 0".into());

        let l = &self.limits;
        v.check(l.max_tilt_deg > 0.0 && l.max_tilt_deg < 90.0, "limits.max_tilt_deg", || {
            format!("must be within (0, 90) (got {})", l.max_tilt_deg)
        });
        v.positive(l.max_position_error_m, "limits.max_position_error_m");
        v.positive(l.max_angle_error_rad, "limits.max_angle_error_rad");
        v.positive(l.max_scalar_error, "limits.max_scalar_error");

        check_noise(&mut v, &self.noise, self.timing().position_period_ns.is_some());
        let quad = matches!(self.plant, PlantConfig::Quadrotor(_));
        for (i, e) in self.events.iter().enumerate() {
            let p = format!("events.{i}");
            v.non_negative(e.at_s, &format!("{p}.at_s"));
            v.check(e.at_s.is_nan() || e.at_s <= MAX_DURATION_S, &format!("{p}.at_s"), || {
                format!("at most the longest run, {MAX_DURATION_S:e} s (got {:e})", e.at_s)
            });
            v.check(e.kinds() == 1, &p, || "name exactly one of rotor, gust, turbulence, sensor, controller".into());
            v.check(quad || e.kinds() == 0, &p, || "events act on the quadrotor plant only".into());
            if let Some(r) = &e.rotor {
                v.check(r.index < 4, &format!("{p}.rotor.index"), || format!("must be 0..=3 (got {})", r.index));
                v.check(
                    r.efficiency.is_finite() && (0.0..=1.0).contains(&r.efficiency),
                    &format!("{p}.rotor.efficiency"),
                    || format!("must be within [0, 1] (got {})", r.efficiency),
                );
            }
            if let Some(g) = &e.gust {
                v.finite_all(&g.peak_m_s2, &format!("{p}.gust.peak_m_s2"));
                v.positive(g.duration_s, &format!("{p}.gust.duration_s"));
            }
            if let Some(t) = &e.turbulence {
                v.non_negative(t.intensity_m_s2, &format!("{p}.turbulence.intensity_m_s2"));
                v.positive(t.time_constant_s, &format!("{p}.turbulence.time_constant_s"));
                if let Some(u) = t.until_s {
                    v.check(u.is_finite() && u > e.at_s, &format!("{p}.turbulence.until_s"), || {
                        format!("must be > at_s (got {u})")
                    });
                }
            }
        }
        if let Some(r) = &self.remote {
            // Numeric forms here; a host name is resolved when the run starts (the bridge checks
            // what it resolves to the same way).
            match crate::endpoint::tcp_host_port(&r.listen) {
                Err(e) => v.fail("remote.listen", e),
                Ok((host, _)) => {
                    let scope = crate::endpoint::literal_ip(host).map(|ip| crate::endpoint::scope(&[ip]));
                    v.check(
                        scope != Some(crate::endpoint::Scope::AllInterfaces) || r.listen_on_all_interfaces,
                        "remote.listen",
                        || {
                            format!(
                                "`{}` listens on every interface: set remote.listen_on_all_interfaces = true to mean it",
                                r.listen
                            )
                        },
                    );
                }
            }
            if let Some(p) = &r.peers_file {
                v.check(!p.as_os_str().is_empty(), "remote.peers_file", || {
                    "is empty: name the file of `user:password` lines".into()
                });
            }
            v.check(r.link_timeout_ms >= 20, "remote.link_timeout_ms", || {
                "must be >= 20 (the heartbeat is 20 ms)".into()
            });
        }
        if let Some(c) = &self.sensors {
            v.check(quad, "sensors", || "sensors are modelled on the quadrotor plant only".into());
            check_sensors(&mut v, c, t.step_ns);
        }
        for (i, e) in self.events.iter().enumerate() {
            let p = format!("events.{i}");
            if let Some(se) = &e.sensor {
                if let Some(d) = se.duration_s {
                    v.positive(d, &format!("{p}.sensor.duration_s"));
                }
                use events::SensorName;
                let has = |imu: bool| {
                    self.sensors.as_ref().is_some_and(|c| if imu { c.imu.is_some() } else { c.position.is_some() })
                };
                let needs_imu = se.name != SensorName::Position;
                v.check(has(needs_imu), &format!("{p}.sensor.name"), || {
                    format!(
                        "the scenario has no {} to fault: add [sensors.{}]",
                        se.name.name(),
                        if needs_imu { "imu" } else { "position" }
                    )
                });
            }
            if let Some(c) = &e.controller {
                v.non_negative(c.blend_s, &format!("{p}.controller.blend_s"));
                v.non_negative(c.warmup_s, &format!("{p}.controller.warmup_s"));
                v.check(!c.set.is_empty(), &format!("{p}.controller.set"), || "give at least one path to set".into());
            }
        }
        if v.errors.is_empty()
            && let Err((i, message)) = self.controller_stages()
        {
            v.fail(&format!("events.{i}.controller.set"), message);
        }
        for (i, vd) in self.verdicts.iter().enumerate() {
            let p = format!("verdicts.{i}");
            v.check(!vd.metric.trim().is_empty(), &format!("{p}.metric"), || "must name a summary figure".into());
            v.check(vd.min.is_some() || vd.max.is_some() || vd.abs_max.is_some(), &p, || {
                "give at least one bound: min, max or abs_max".into()
            });
            for (name, b) in [("min", vd.min), ("max", vd.max), ("abs_max", vd.abs_max)] {
                if let Some(b) = b {
                    v.finite(b, &format!("{p}.{name}"));
                }
            }
            if let (Some(lo), Some(hi)) = (vd.min, vd.max) {
                v.check(lo <= hi, &format!("{p}.max"), || format!("must be >= min ({lo})"));
            }
        }
        for (path, tol) in &self.golden.tolerance {
            v.non_negative(*tol, &format!("golden.tolerance.{path}"));
        }

        if v.errors.is_empty() { Ok(()) } else { Err(v.errors) }
    }

    fn check_axis_gains(&self, v: &mut Validator, axes: &[Axis]) {
        let law = &self.attitude.law;
        if let AttitudeLawConfig::Plugin(p) = law {
            // Its parameters are the plugin's to check when it is built.
            v.check(!p.name.trim().is_empty(), "attitude.law.plugin.name", || "must name a registered law".into());
            return;
        }
        let base = format!("attitude.law.{}", law.name());
        for &axis in axes {
            let path = format!("{base}.{}", axis.name());
            let present = match law {
                AttitudeLawConfig::Pid(g) => g.get(axis).map(|g| check_pid(v, g, &path)).is_some(),
                AttitudeLawConfig::SignExact(g) => g
                    .get(axis)
                    .map(|g| {
                        v.positive(g.a, &format!("{path}.a"));
                        v.non_negative(g.k, &format!("{path}.k"));
                    })
                    .is_some(),
                AttitudeLawConfig::SignRobust(g) => g
                    .get(axis)
                    .map(|g| {
                        v.positive(g.a, &format!("{path}.a"));
                        v.non_negative(g.k1, &format!("{path}.k1"));
                        v.non_negative(g.k2, &format!("{path}.k2"));
                    })
                    .is_some(),
                AttitudeLawConfig::Sat(g) => g
                    .get(axis)
                    .map(|g| {
                        v.positive(g.a, &format!("{path}.a"));
                        v.non_negative(g.k, &format!("{path}.k"));
                        v.positive(g.eps, &format!("{path}.eps"));
                    })
                    .is_some(),
                AttitudeLawConfig::SatRobust(g) => g
                    .get(axis)
                    .map(|g| {
                        v.positive(g.a, &format!("{path}.a"));
                        v.non_negative(g.k1, &format!("{path}.k1"));
                        v.non_negative(g.k2, &format!("{path}.k2"));
                        v.positive(g.eps, &format!("{path}.eps"));
                    })
                    .is_some(),
                AttitudeLawConfig::Approx(g) => g
                    .get(axis)
                    .map(|g| {
                        v.positive(g.a, &format!("{path}.a"));
                        v.non_negative(g.k, &format!("{path}.k"));
                        v.positive(g.eps2, &format!("{path}.eps2"));
                    })
                    .is_some(),
                AttitudeLawConfig::Mixed(g) => g
                    .get(axis)
                    .map(|g| {
                        v.positive(g.a, &format!("{path}.a"));
                        v.non_negative(g.k1a, &format!("{path}.k1a"));
                        v.non_negative(g.k1b, &format!("{path}.k1b"));
                        v.non_negative(g.k2, &format!("{path}.k2"));
                        v.positive(g.eps, &format!("{path}.eps"));
                    })
                    .is_some(),
                AttitudeLawConfig::Ch7(g) => g
                    .get(axis)
                    .map(|g| {
                        v.positive(g.a, &format!("{path}.a"));
                        v.non_negative(g.k1, &format!("{path}.k1"));
                        v.non_negative(g.k2, &format!("{path}.k2"));
                        v.positive(g.eps, &format!("{path}.eps"));
                    })
                    .is_some(),
                AttitudeLawConfig::ExampleSign(_) | AttitudeLawConfig::ExamplePid(_) | AttitudeLawConfig::Plugin(_) => {
                    true
                }
            };
            if !present {
                v.fail(&base, format!("gains for `{}` are missing: this plant has that axis", axis.name()));
            }
        }
        if let AttitudeLawConfig::ExampleSign(g) = law {
            v.non_negative(g.k1, &format!("{base}.k1"));
            v.non_negative(g.k2, &format!("{base}.k2"));
            v.finite(g.a1, &format!("{base}.a1"));
        }
        if let AttitudeLawConfig::ExamplePid(g) = law {
            for (x, f) in [(g.kp, "kp"), (g.ki, "ki"), (g.kd, "kd"), (g.a1, "a1"), (g.a2, "a2")] {
                v.finite(x, &format!("{base}.{f}"));
            }
            let sigma = if g.error_sign == ErrorSign::MeasuredMinusReference { 1.0 } else { -1.0 };
            v.check((1.0 - g.kd * sigma).abs() > 1e-9, &format!("{base}.kd"), || {
                "with this kd and error sign the algebraic loop u = ... + kd e_dot(u) has no solution".into()
            });
        }
    }
}

fn check_pid(v: &mut Validator, g: &PidGains, path: &str) {
    v.finite(g.kp, &format!("{path}.kp"));
    v.finite(g.ki, &format!("{path}.ki"));
    v.finite(g.kd, &format!("{path}.kd"));
    if let Some(l) = g.integral_limit {
        v.positive(l, &format!("{path}.integral_limit"));
    }
}

fn check_position_law(v: &mut Validator, law: &PositionLawConfig, base: &str, horizontal: bool) {
    if matches!(law, PositionLawConfig::Plugin(_)) {
        // Checked by the caller; its parameters are the plugin's to check.
        return;
    }
    let base = format!("{base}.{}", law.name());
    fn each<'a, G>(g: &'a AxesOrOne<G>, horizontal: bool, base: &str, v: &mut Validator) -> Vec<(String, &'a G)> {
        match (g, horizontal) {
            (AxesOrOne::Xy(xy), true) => vec![(format!("{base}.x"), &xy.x), (format!("{base}.y"), &xy.y)],
            (AxesOrOne::One(g), false) => vec![(base.to_string(), g)],
            (AxesOrOne::Xy(_), false) => {
                v.fail(base, "altitude takes one gain set, not `x` and `y`".into());
                vec![]
            }
            (AxesOrOne::One(_), true) => {
                v.fail(base, "give the horizontal gains per axis: `x = {...}` and `y = {...}`".into());
                vec![]
            }
        }
    }
    match law {
        PositionLawConfig::Pid(g) => {
            for (p, g) in each(g, horizontal, &base, v) {
                check_pid(v, g, &p);
            }
        }
        PositionLawConfig::CsmcSwitching(g) => {
            for (p, g) in each(g, horizontal, &base, v) {
                v.positive(g.a2, &format!("{p}.a2"));
                v.non_negative(g.k3, &format!("{p}.k3"));
                v.non_negative(g.disturbance_bound, &format!("{p}.disturbance_bound"));
            }
        }
        PositionLawConfig::Csmc(g) => {
            for (p, g) in each(g, horizontal, &base, v) {
                v.positive(g.a2, &format!("{p}.a2"));
                v.non_negative(g.k3, &format!("{p}.k3"));
                v.non_negative(g.k4, &format!("{p}.k4"));
                if let Some(r) = &g.robust {
                    v.non_negative(r.disturbance_bound, &format!("{p}.robust.disturbance_bound"));
                    v.positive(r.eps, &format!("{p}.robust.eps"));
                }
            }
        }
        PositionLawConfig::Agile(g) => {
            for (p, g) in each(g, horizontal, &base, v) {
                v.positive(g.a2, &format!("{p}.a2"));
                v.non_negative(g.a3, &format!("{p}.a3"));
                v.positive(g.k3, &format!("{p}.k3"));
                v.non_negative(g.k4, &format!("{p}.k4"));
            }
        }
        PositionLawConfig::CsmcIntegral(g) => {
            for (p, g) in each(g, horizontal, &base, v) {
                v.positive(g.a2, &format!("{p}.a2"));
                v.non_negative(g.k3, &format!("{p}.k3"));
                v.non_negative(g.k4, &format!("{p}.k4"));
                v.non_negative(g.ki, &format!("{p}.ki"));
                v.positive(g.integral_limit, &format!("{p}.integral_limit"));
            }
        }
        PositionLawConfig::Plugin(_) => {}
    }
}

/// `[remote]`: how the simulator host's bridge meets a remote role (see the `rig-bridge` crate).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemoteConfig {
    /// The Zenoh endpoint the bridge listens on (default `tcp/127.0.0.1:7447`: this host only).
    #[serde(default = "default_remote_listen")]
    pub listen: String,
    /// Required to listen on every interface (`0.0.0.0`, `[::]`): nothing does unless asked.
    #[serde(default)]
    pub listen_on_all_interfaces: bool,
    /// Zenoh's user/password dictionary of the peers allowed to join, `user:password` per line,
    /// readable by its owner only (`chmod 600`). Required unless `listen` is loopback; absent on
    /// loopback: any process of this host may join (a warning says so).
    #[serde(default)]
    pub peers_file: Option<std::path::PathBuf>,
    /// What a lost link does to the run once it comes back: go on (default) or end the run.
    #[serde(default)]
    pub on_link_loss: LinkLoss,
    /// No heartbeat for this long is a lost link, ms (default 200).
    #[serde(default = "default_link_timeout")]
    pub link_timeout_ms: u64,
    /// How long `rig run` waits for the remote role to join, s (default 120).
    #[serde(default = "default_join_timeout")]
    pub join_timeout_s: u64,
}

fn default_remote_listen() -> String {
    "tcp/127.0.0.1:7447".into()
}
fn default_link_timeout() -> u64 {
    200
}
fn default_join_timeout() -> u64 {
    120
}

impl Default for RemoteConfig {
    fn default() -> Self {
        Self {
            listen: default_remote_listen(),
            listen_on_all_interfaces: false,
            peers_file: None,
            on_link_loss: LinkLoss::default(),
            link_timeout_ms: default_link_timeout(),
            join_timeout_s: default_join_timeout(),
        }
    }
}

/// What a lost link to a remote role does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkLoss {
    /// The plant's watchdog holds the failsafe; when commands are back, the run goes on.
    #[default]
    Resume,
    /// The run ends (what was recorded is kept).
    End,
}

/// The controllers from one `controller` event on (see [`Scenario::controller_stages`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerStage {
    /// Index of the event in `[[events]]`.
    pub event: usize,
    /// The switch: the first loop sample whose state is at or after it flies the new controller.
    pub at_ns: u64,
    /// The new controller starts running in shadow here.
    pub warmup_from_ns: u64,
    pub blend_ns: u64,
    pub attitude_changed: bool,
    pub position_changed: bool,
    /// The scenario the new controllers are built from.
    pub scenario: Scenario,
}

fn check_sensors(v: &mut Validator, c: &sensors::SensorsConfig, step_ns: u64) {
    let whole_steps = |v: &mut Validator, seconds: f64, path: &str| {
        v.non_negative(seconds, path);
        let ns = seconds * 1e9;
        if step_ns > 0
            && seconds.is_finite()
            && seconds >= 0.0
            && (ns / step_ns as f64 - (ns / step_ns as f64).round()).abs() > 1e-6
        {
            v.fail(path, format!("must be a whole number of plant steps ({step_ns} ns)"));
        }
    };
    let rate = |v: &mut Validator, hz: u32, path: &str| match period_ns(hz) {
        Some(p) if step_ns > 0 && p % step_ns == 0 => {}
        _ => v.fail(path, format!("{hz} Hz: the sample period must be a whole number of plant steps ({step_ns} ns)")),
    };
    if let Some(imu) = &c.imu {
        rate(v, imu.rate_hz, "sensors.imu.rate_hz");
        whole_steps(v, imu.latency_s, "sensors.imu.latency_s");
        let g = &imu.gyro;
        v.non_negative(g.noise_std_rad_s, "sensors.imu.gyro.noise_std_rad_s");
        v.finite_all(&g.bias_rad_s, "sensors.imu.gyro.bias_rad_s");
        v.non_negative(g.bias_walk_rad_s_per_sqrt_s, "sensors.imu.gyro.bias_walk_rad_s_per_sqrt_s");
        let a = &imu.accel;
        v.non_negative(a.noise_std_m_s2, "sensors.imu.accel.noise_std_m_s2");
        v.finite_all(&a.bias_m_s2, "sensors.imu.accel.bias_m_s2");
        v.non_negative(a.bias_walk_m_s2_per_sqrt_s, "sensors.imu.accel.bias_walk_m_s2_per_sqrt_s");
    }
    if let Some(p) = &c.position {
        let r = p.resolved();
        rate(v, r.rate_hz, "sensors.position.rate_hz");
        whole_steps(v, r.latency_s, "sensors.position.latency_s");
        v.non_negative_all(&r.noise_std_m, "sensors.position.noise_std_m");
        v.non_negative(r.bias_walk_m_per_sqrt_s, "sensors.position.bias_walk_m_per_sqrt_s");
        if let Some(h) = r.heading_noise_std_rad {
            v.non_negative(h, "sensors.position.heading_noise_std_rad");
        }
    }
    let e = &c.estimator;
    v.positive(e.attitude_time_constant_s, "sensors.estimator.attitude_time_constant_s");
    if let Some(b) = e.gyro_bias_time_constant_s {
        v.non_negative(b, "sensors.estimator.gyro_bias_time_constant_s");
    }
    v.positive(e.accel_gate_m_s2, "sensors.estimator.accel_gate_m_s2");
    v.positive(e.heading_time_constant_s, "sensors.estimator.heading_time_constant_s");
    v.positive(e.position_time_constant_s, "sensors.estimator.position_time_constant_s");
    if let Some(f) = e.gyro_lowpass_hz {
        v.positive(f, "sensors.estimator.gyro_lowpass_hz");
    }
}

fn check_noise(v: &mut Validator, n: &NoiseConfig, has_position: bool) {
    for (name, f) in [("attitude", &n.attitude), ("position", &n.position)] {
        let base = format!("noise.{name}");
        if name == "position" && !has_position {
            v.check(f.is_empty(), &base, || "this scenario has no position loop to inject faults into".into());
        }
        for (kind, d) in [("compute_delay", &f.compute_delay), ("publication_delay", &f.publication_delay)] {
            let Some(d) = d else { continue };
            let p = format!("{base}.{kind}");
            match &d.delay {
                Distribution::Fixed { us } => v.non_negative(*us, &format!("{p}.delay.fixed.us")),
                Distribution::Uniform { min_us, max_us } => {
                    v.non_negative(*min_us, &format!("{p}.delay.uniform.min_us"));
                    v.check(max_us.is_finite() && max_us >= min_us, &format!("{p}.delay.uniform.max_us"), || {
                        format!("must be >= min_us (got {max_us})")
                    });
                }
                Distribution::Exponential { mean_us } => {
                    v.positive(*mean_us, &format!("{p}.delay.exponential.mean_us"))
                }
                Distribution::Pareto { min_us, shape } => {
                    v.positive(*min_us, &format!("{p}.delay.pareto.min_us"));
                    v.positive(*shape, &format!("{p}.delay.pareto.shape"));
                }
                Distribution::LogNormal { median_us, sigma } => {
                    v.positive(*median_us, &format!("{p}.delay.log_normal.median_us"));
                    v.non_negative(*sigma, &format!("{p}.delay.log_normal.sigma"));
                }
            }
            v.positive(d.max_us, &format!("{p}.max_us"));
            check_activation(v, &d.pattern, d.from_s, d.until_s, &p);
        }
        if let Some(d) = &f.drop {
            check_activation(v, &d.pattern, d.from_s, d.until_s, &format!("{base}.drop"));
        }
        if let Some(st) = &f.stale_input {
            let p = format!("{base}.stale_input");
            v.check((1..=1000).contains(&st.cycles), &format!("{p}.cycles"), || {
                format!("must be within 1..=1000 (got {})", st.cycles)
            });
            check_activation(v, &st.pattern, st.from_s, st.until_s, &p);
        }
    }
    for (i, c) in n.cpu.iter().enumerate() {
        let p = format!("noise.cpu.{i}");
        v.check(c.duty.is_finite() && c.duty > 0.0 && c.duty <= 1.0, &format!("{p}.duty"), || {
            format!("must be within (0, 1] (got {})", c.duty)
        });
        v.positive(c.burst_ms, &format!("{p}.burst_ms"));
        v.check(c.burst_ms <= MAX_DURATION_S * 1e3, &format!("{p}.burst_ms"), || {
            format!("at most the longest run, {:e} ms (got {})", MAX_DURATION_S * 1e3, c.burst_ms)
        });
        match c.policy {
            NoisePolicy::Fifo => v.check((1..=99).contains(&c.priority), &format!("{p}.priority"), || {
                format!("a SCHED_FIFO burner needs a priority within 1..=99 (got {})", c.priority)
            }),
            NoisePolicy::Other => v.check(c.priority == 0, &format!("{p}.priority"), || {
                "SCHED_OTHER has no priority: leave it out or use policy = \"fifo\"".into()
            }),
        }
        v.check(c.memory_kib <= 4 << 20, &format!("{p}.memory_kib"), || {
            format!("at most 4 GiB (got {} KiB)", c.memory_kib)
        });
    }
}

fn check_activation(v: &mut Validator, pattern: &Pattern, from_s: f64, until_s: Option<f64>, p: &str) {
    v.non_negative(from_s, &format!("{p}.from_s"));
    if let Some(u) = until_s {
        v.check(u.is_finite() && u > from_s, &format!("{p}.until_s"), || format!("must be > from_s (got {u})"));
    }
    match pattern {
        Pattern::Always => {}
        Pattern::Probability(prob) => {
            v.check(prob.is_finite() && (0.0..=1.0).contains(prob), &format!("{p}.pattern.probability"), || {
                format!("must be within [0, 1] (got {prob})")
            })
        }
        Pattern::Periodic { every_ms, length_ms } => {
            v.positive(*every_ms, &format!("{p}.pattern.periodic.every_ms"));
            v.check(
                length_ms.is_finite() && *length_ms > 0.0 && length_ms <= every_ms,
                &format!("{p}.pattern.periodic.length_ms"),
                || format!("must be within (0, every_ms] (got {length_ms})"),
            );
        }
        Pattern::Bursts { mean_gap_ms, mean_length_ms } => {
            v.positive(*mean_gap_ms, &format!("{p}.pattern.bursts.mean_gap_ms"));
            v.positive(*mean_length_ms, &format!("{p}.pattern.bursts.mean_length_ms"));
        }
    }
}

/// One invalid value: its dotted path in the file and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    pub path: String,
    pub message: String,
}

#[derive(Default)]
struct Validator {
    errors: Vec<FieldError>,
}

impl Validator {
    fn fail(&mut self, path: &str, message: String) {
        self.errors.push(FieldError { path: path.to_string(), message });
    }
    fn check(&mut self, ok: bool, path: &str, message: impl FnOnce() -> String) {
        if !ok {
            self.fail(path, message());
        }
    }
    fn finite(&mut self, x: f64, path: &str) {
        self.check(x.is_finite(), path, || format!("must be a finite number (got {x})"));
    }
    fn positive(&mut self, x: f64, path: &str) {
        self.check(x.is_finite() && x > 0.0, path, || format!("must be > 0 (got {x})"));
    }
    fn non_negative(&mut self, x: f64, path: &str) {
        self.check(x.is_finite() && x >= 0.0, path, || format!("must be >= 0 (got {x})"));
    }
    fn finite_all(&mut self, xs: &[f64], path: &str) {
        self.check(xs.iter().all(|x| x.is_finite()), path, || format!("must be finite numbers (got {xs:?})"));
    }
    fn positive_all(&mut self, xs: &[f64], path: &str) {
        self.check(xs.iter().all(|x| x.is_finite() && *x > 0.0), path, || format!("each must be > 0 (got {xs:?})"));
    }
    fn non_negative_all(&mut self, xs: &[f64], path: &str) {
        self.check(xs.iter().all(|x| x.is_finite() && *x >= 0.0), path, || format!("each must be >= 0 (got {xs:?})"));
    }
}

/// A scenario that cannot be used: where, which field, and what to change.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct ScenarioError {
    /// The file (or `<built-in default>`).
    pub origin: String,
    /// 1-based line, when the problem has a place in the file.
    pub line: Option<usize>,
    /// Dotted path of the field.
    pub field: Option<String>,
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.origin)?;
        if let Some(l) = self.line {
            write!(f, ":{l}")?;
        }
        write!(f, ": ")?;
        if let Some(field) = &self.field {
            write!(f, "{field}: ")?;
        }
        write!(f, "{}", self.message)
    }
}

/// The key of the `key = value` line at `offset`, to name the field of a value that does not
/// parse (out of its type's range, say).
fn key_at(src: &str, offset: usize) -> Option<String> {
    let start = src[..offset.min(src.len())].rfind('\n').map_or(0, |i| i + 1);
    let line = src[start..].lines().next()?;
    let (key, _) = line.split_once('=')?;
    let key = key.trim().trim_matches('"');
    (!key.is_empty() && !key.starts_with('[') && !key.starts_with('#')).then(|| key.to_string())
}

fn line_of(src: &str, offset: usize) -> usize {
    src[..offset.min(src.len())].bytes().filter(|&b| b == b'\n').count() + 1
}

/// The line of the deepest part of a dotted path that exists in the document.
fn locate(src: &str, path: &str) -> Option<usize> {
    let doc = toml_edit::Document::parse(src.to_string()).ok()?;
    let segs: Vec<&str> = path.split('.').collect();
    let mut best = None;
    walk_table(doc.as_table(), &segs, &mut best);
    best.map(|offset| line_of(src, offset))
}

fn walk_table(table: &dyn toml_edit::TableLike, segs: &[&str], best: &mut Option<usize>) {
    let Some((seg, rest)) = segs.split_first() else { return };
    let Some((key, item)) = table.get_key_value(seg) else { return };
    if let Some(s) = key.span().or_else(|| item.span()) {
        *best = Some(s.start);
    }
    let index = rest.first().and_then(|s| s.parse::<usize>().ok());
    match item {
        toml_edit::Item::Table(t) => walk_table(t, rest, best),
        toml_edit::Item::Value(v) => walk_value(v, rest, index, best),
        toml_edit::Item::ArrayOfTables(a) => {
            if let Some(t) = index.and_then(|i| a.get(i)) {
                if let Some(s) = t.span() {
                    *best = Some(s.start);
                }
                walk_table(t, &rest[1..], best);
            }
        }
        toml_edit::Item::None => {}
    }
}

fn walk_value(value: &toml_edit::Value, segs: &[&str], index: Option<usize>, best: &mut Option<usize>) {
    match value {
        toml_edit::Value::InlineTable(t) => walk_table(t, segs, best),
        toml_edit::Value::Array(a) => {
            if let Some(v) = index.and_then(|i| a.get(i)) {
                if let Some(s) = v.span() {
                    *best = Some(s.start);
                }
                let rest = &segs[1..];
                walk_value(v, rest, rest.first().and_then(|s| s.parse().ok()), best);
            }
        }
        _ => {}
    }
}

/// Where a scenario comes from, for messages.
pub fn origin_of(path: Option<&PathBuf>) -> String {
    path.map_or_else(|| "<built-in default>".to_string(), |p| p.display().to_string())
}
