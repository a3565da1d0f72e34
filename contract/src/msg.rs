//! Message layouts: the payloads every rig channel carries.
//!
//! Each message is plain `Copy` data, `#[repr(C)]` + [`ZeroCopySend`] with an explicit type name,
//! so the same bytes travel through shared memory, are replayed in lockstep and are passed by
//! value in `rig sim`. Units are in the field names; times are integer nanoseconds.
//!
//! Axis conventions (see `docs/decisions/0002-thesis-conventions.md`): earth frame z up, Euler
//! angles ZYX `[roll, pitch, yaw]`, body rates `[p, q, r]`, rotors numbered 1..4 as in eq 2.24
//! (index 0..3 here).

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use serde::{Deserialize, Serialize};

use crate::fields::{self, FieldReader, FieldType, FieldWriter, Fields};

/// Bumped whenever any layout below changes; processes refuse peers with another version.
pub const LAYOUT_VERSION: u32 = 5;

/// Common header of every message.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::Header")]
pub struct Header {
    /// Producer's sequence number, counting from 0 for each topic.
    pub seq: u64,
    /// Simulation time at which the sample is valid.
    pub sim_time_ns: u64,
    /// CLOCK_MONOTONIC time at which the producer made the message; 0 in `rig sim`.
    pub mono_time_ns: u64,
}

/// Bits of [`PlantState::flags`].
pub mod state_flags {
    /// The vehicle rests on the ground (z = 0 contact active).
    pub const ON_GROUND: u32 = 1 << 0;
    /// The watchdog's failsafe is being applied instead of the newest command.
    /// The failsafe engaged or let go.
    pub const FAILSAFE: u32 = 1 << 1;
    /// A command was rejected as non-finite since the previous state; the last good one is held.
    /// A non-finite input was refused.
    pub const INPUT_REJECTED: u32 = 1 << 2;
    /// At least one rotor is at its speed bound in the command in effect.
    pub const ROTOR_SATURATED: u32 = 1 << 3;
    /// The state is the estimator's (`estimator/state`), not the truth.
    pub const ESTIMATED: u32 = 1 << 4;
}

/// Plant state, published by the plant every plant period.
///
/// Reduced plant kinds fill only what they model: the single-axis model (eqs 4.20-4.21) its
/// axis's entry of `euler_rad` and `body_rate_rad_s`; the chapter 4.2 example plant its scalar
/// state in `position_m[0]`. Every other field is zero.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::PlantState")]
pub struct PlantState {
    pub header: Header,
    /// Plant integration step index at which this state holds (`sim_time_ns / step_ns`).
    pub step: u64,
    /// Position in the earth frame, z up.
    pub position_m: [f64; 3],
    /// Velocity in the earth frame.
    pub velocity_m_s: [f64; 3],
    /// ZYX Euler angles `[roll, pitch, yaw]`.
    pub euler_rad: [f64; 3],
    /// Body rates `[p, q, r]`.
    pub body_rate_rad_s: [f64; 3],
    /// Attitude quaternion `[w, x, y, z]` (body to earth); what the 3D view shows.
    pub attitude_wxyz: [f64; 4],
    /// Actual rotor speeds (after the clamp and, when enabled, the motor lag).
    pub rotor_rpm: [f64; 4],
    /// Sequence number of the rotor command in effect (`u64::MAX` before the first one).
    pub cmd_seq: u64,
    /// Plant step at which that command took effect.
    pub cmd_effect_step: u64,
    /// [`state_flags`] bits.
    pub flags: u32,
    /// Padding to a multiple of 8 bytes; 0.
    pub _reserved: u32,
}

/// Bits of [`AttitudeSetpoint::flags`].
pub mod setpoint_flags {
    /// The tilt limit cut the requested attitude.
    pub const TILT_LIMITED: u32 = 1 << 0;
}

/// What the position loop hands the attitude loop.
///
/// The position loop owns the reference and differentiates it (backward difference at its own
/// rate, zero on its first sample): the attitude loop never differentiates a reference.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::AttitudeSetpoint")]
pub struct AttitudeSetpoint {
    pub header: Header,
    /// Sequence number of the state this setpoint was computed from.
    pub source_state_seq: u64,
    /// Reference ZYX Euler angles `[roll, pitch, yaw]`.
    pub euler_ref_rad: [f64; 3],
    /// Time derivative of `euler_ref_rad`.
    pub euler_rate_ref_rad_s: [f64; 3],
    /// Demanded thrust along earth z, before tilt compensation. The attitude loop divides it by
    /// `max(cos(roll) cos(pitch), 0.5)` of the state it flies with, at its own rate.
    pub thrust_vertical_n: f64,
    /// [`setpoint_flags`] bits.
    pub flags: u32,
    /// Padding to a multiple of 8 bytes; 0.
    pub _reserved: u32,
}

/// What the attitude loop hands the plant.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::RotorCommand")]
pub struct RotorCommand {
    pub header: Header,
    /// Sequence number of the state this command was computed from.
    pub source_state_seq: u64,
    /// `sim_time_ns` of that state.
    pub source_state_sim_time_ns: u64,
    /// `mono_time_ns` of that state (0 in `rig sim`): the start of sensor-to-actuator latency.
    pub source_state_mono_time_ns: u64,
    /// Sequence number of the setpoint used (`u64::MAX` when the reference is direct).
    pub setpoint_seq: u64,
    /// The laws' demand `[u1 (N), u2 (N), u3 (N), u4 (N m)]` before mixing (eq 2.24). Reduced
    /// plants read their input here: the single-axis model its axis's entry, the example plant `u[0]`.
    pub wrench_demand: [f64; 4],
    /// Rotor speeds from the mixer before the clamp; negative when the mixer asks for a negative
    /// squared speed (signed square root), so the distance past the bound is visible.
    pub rotor_rpm_unclamped: [f64; 4],
    /// Rotor speeds after the clamp to `[0, rotor_max_rpm]`: what the plant applies.
    pub rotor_rpm: [f64; 4],
    /// Bit i set: rotor i was clamped.
    pub saturated_mask: u32,
    /// Padding to a multiple of 8 bytes; 0.
    pub _reserved: u32,
}

/// One control axis's internals for one sample: what phase portraits and chattering plots use.
///
/// Attitude axes: `e` = angle - reference (rad), `e_dot` in rad/s, `u` in N (roll, pitch) or
/// N m (yaw). Position axes: `e` = reference - position (m), `e_dot` in m/s, `u` dimensionless
/// (an angle reference in rad for x and y, a fractional collective for z).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::AxisInternals")]
pub struct AxisInternals {
    /// Error, in the axis's unit (the law's sign convention: decision 0002).
    pub e: f64,
    /// Error rate, the axis's unit per second.
    pub e_dot: f64,
    /// Sliding surface (for PID: 0).
    pub s: f64,
    /// The law's output before any limit.
    pub u: f64,
    /// What was actually applied: after the mixer's rotor clamp (attitude) or the tilt limit (position).
    pub u_applied: f64,
}

/// Attitude law internals, published with every rotor command.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::AttitudeInternals")]
pub struct AttitudeInternals {
    pub header: Header,
    /// `header.seq` of the state the law computed from.
    pub source_state_seq: u64,
    pub roll: AxisInternals,
    pub pitch: AxisInternals,
    pub yaw: AxisInternals,
    /// Collective `u1` demanded after tilt compensation, and as applied after the clamp.
    pub thrust_n: f64,
    /// Collective `u1` as applied after the clamp, N.
    pub thrust_applied_n: f64,
}

/// Position law internals, published with every attitude setpoint.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::PositionInternals")]
pub struct PositionInternals {
    pub header: Header,
    /// `header.seq` of the state the law computed from.
    pub source_state_seq: u64,
    pub x: AxisInternals,
    pub y: AxisInternals,
    pub z: AxisInternals,
}

/// The reference the controllers follow, as sampled by the loop that owns it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::Reference")]
pub struct Reference {
    pub header: Header,
    /// Position reference, earth frame, z up.
    pub position_m: [f64; 3],
    /// Velocity reference (the reference differentiated by the loop that owns it).
    pub velocity_m_s: [f64; 3],
    /// Attitude reference `[roll, pitch, yaw]`: for position flight only yaw is the reference's
    /// own, the rest come from the position law (see [`AttitudeSetpoint`]).
    pub euler_rad: [f64; 3],
}

/// The plant's record of when a rotor command took effect: the explicit schedule, as it happened.
///
/// Published once per command, at the step it took effect. A command that was superseded before
/// it took effect is published with `effect_step = u64::MAX`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::Actuation")]
pub struct Actuation {
    pub header: Header,
    /// `header.seq` of the rotor command this record is about.
    pub cmd_seq: u64,
    /// Plant step of the state the command was computed from.
    pub source_state_step: u64,
    /// Plant step at which the command took effect.
    pub effect_step: u64,
    /// Sensor-to-actuator latency: effect time minus source-state time (sim time in `rig sim`,
    /// CLOCK_MONOTONIC on the rig).
    pub latency_ns: u64,
}

/// Bits of [`ImuSample::flags`] and [`PositionFix::flags`].
pub mod sensor_flags {
    /// The gyro repeats its last sample (a `sensor` event).
    pub const GYRO_STUCK: u32 = 1 << 0;
    /// The accelerometer repeats its last sample.
    pub const ACCEL_STUCK: u32 = 1 << 1;
    /// The position sensor repeats its last fix.
    pub const POSITION_STUCK: u32 = 1 << 2;
    /// The fix carries a heading (`yaw_rad` is valid): motion capture does, GPS does not.
    pub const HAS_HEADING: u32 = 1 << 3;
}

/// One inertial sample (gyro and accelerometer), as the sensor delivers it.
///
/// `header.sim_time_ns` is when it was delivered (measured plus the sensor's latency);
/// `measured_step` the plant step whose true state it measured.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::ImuSample")]
pub struct ImuSample {
    pub header: Header,
    pub measured_step: u64,
    /// Body rates `[p, q, r]` with noise and bias.
    pub gyro_rad_s: [f64; 3],
    /// Specific force in the body frame (what an accelerometer reads: `+g` up at hover).
    pub accel_m_s2: [f64; 3],
    /// [`sensor_flags`] bits.
    pub flags: u32,
    /// Padding to a multiple of 8 bytes; 0.
    pub _reserved: u32,
}

/// One position fix (motion capture or GPS), as the sensor delivers it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::PositionFix")]
pub struct PositionFix {
    pub header: Header,
    pub measured_step: u64,
    /// Position in the earth frame, z up.
    pub position_m: [f64; 3],
    /// Heading, when [`sensor_flags::HAS_HEADING`] is set.
    pub yaw_rad: f64,
    /// `sensor_flags`.
    pub flags: u32,
    /// Padding to a multiple of 8 bytes; 0.
    pub _reserved: u32,
}

/// The battery pack's state (`[battery]`), with the plant state of the same step (its header's
/// times; its own sequence), every `[battery] rate_hz` (docs/decisions/0038-battery.md).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::BatteryState")]
pub struct BatteryState {
    pub header: Header,
    /// Terminal voltage under the load of the last plant step: `V_oc - I R`.
    pub voltage_v: f64,
    /// Open-circuit voltage at the present charge.
    pub open_circuit_v: f64,
    /// Current drawn over the last plant step.
    pub current_a: f64,
    /// Electrical power drawn over the last plant step.
    pub power_w: f64,
    /// State of charge, 0 (empty) to 1 (full).
    pub state_of_charge: f64,
    /// Charge drawn since the start.
    pub consumed_mah: f64,
    /// The share of the plant's `rotor_max_rpm` the rotors can reach: terminal over full voltage.
    pub rotor_speed_fraction: f64,
    /// That reachable speed.
    pub rotor_limit_rpm: f64,
    /// Bit i: rotor i's command was cut to the reachable speed in the last plant step.
    pub limited_mask: u32,
    pub _reserved: u32,
}

/// A process of the rig (the `role` of timing, stats and event messages).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    Launcher = 0,
    Plant = 1,
    Attitude = 2,
    Position = 3,
    Recorder = 4,
    /// The bridge to a remote host's role (`rig run --remote`).
    Bridge = 5,
}

impl Role {
    /// Every role, in start order after the launcher.
    pub const ALL: [Role; 6] =
        [Role::Launcher, Role::Recorder, Role::Plant, Role::Position, Role::Attitude, Role::Bridge];

    /// The process name users see (and the `rig` subcommand that runs it).
    pub fn name(self) -> &'static str {
        match self {
            Role::Launcher => "launcher",
            Role::Plant => "plant",
            Role::Attitude => "attitude-ctl",
            Role::Position => "position-ctl",
            Role::Recorder => "recorder",
            Role::Bridge => "bridge",
        }
    }

    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|r| *r as u32 == v)
    }

    /// The role named `name` (as [`Role::name`] spells it).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.name() == name)
    }
}

/// Bits of [`LoopTiming::flags`].
pub mod timing_flags {
    /// The cycle finished after its deadline.
    pub const DEADLINE_MISSED: u32 = 1 << 0;
    /// The cycle was skipped (miss policy `skip`): no output.
    pub const SKIPPED: u32 = 1 << 1;
    /// Hybrid wake: the sleep woke after the spin margin (the spin could not absorb it).
    pub const SPIN_OVERRUN: u32 = 1 << 2;
    /// The loop was released by new data rather than by its clock.
    pub const DATA_TRIGGERED: u32 = 1 << 3;
    /// The release had passed before the loop went to wait (it is catching up after a stall): no
    /// sleep, so its lateness is the loop's backlog, not a wake-up latency.
    pub const CATCH_UP: u32 = 1 << 4;
    /// `[noise]` dropped this cycle: the loop did not run.
    pub const FAULT_DROPPED: u32 = 1 << 5;
    /// `[noise]` made the loop read an old sample (`stale_cycles` cycles old).
    pub const FAULT_STALE: u32 = 1 << 6;
    /// `[noise]` added compute or publication delay (`injected_*_ns`).
    pub const FAULT_DELAYED: u32 = 1 << 7;
}

/// One cycle of a periodic process, published every cycle.
///
/// Times are CLOCK_MONOTONIC nanoseconds. Wake latency in cyclictest's sense is
/// `wake_ns - release_ns`; slack is `deadline_ns - end of compute` (negative on a miss).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::LoopTiming")]
pub struct LoopTiming {
    pub header: Header,
    /// [`Role`] as u32.
    pub role: u32,
    /// [`timing_flags`] bits.
    pub flags: u32,
    /// Cycle counter since the process started (skipped cycles included).
    pub cycle: u64,
    /// Programmed release time (for a data-triggered loop: the stamp of the triggering sample).
    pub release_ns: u64,
    /// When the process actually woke.
    pub wake_ns: u64,
    /// `wake_ns - release_ns`, spelled out for plots that cannot subtract.
    pub wake_latency_ns: u64,
    /// Time from wake to the output being published.
    pub compute_ns: u64,
    /// Absolute deadline of this cycle.
    pub deadline_ns: u64,
    /// Deadline minus end of compute.
    pub slack_ns: i64,
    /// Age at wake of each input used (`[state, setpoint]` for attitude, `[state, -]` for position,
    /// `[command, -]` for the plant); `u64::MAX` when the input was never received.
    pub input_age_ns: [u64; 2],
    /// Inputs that arrived but were never used, since the previous cycle.
    pub inputs_missed: [u32; 2],
    /// Cycles that reused the previous input because no new one had arrived.
    pub inputs_repeated: [u32; 2],
    /// Deadline misses and skipped cycles since the process started.
    pub misses_total: u64,
    /// Cycles skipped so far (miss policy `skip`).
    pub skipped_total: u64,
    /// Injected compute delay of this cycle (`[noise]`), ns: part of `compute_ns`.
    pub injected_compute_ns: u64,
    /// Injected publication delay of this cycle, ns: part of `compute_ns`.
    pub injected_publication_ns: u64,
    /// Age of the sample read, in cycles of this loop, when `[noise]` made it stale.
    pub stale_cycles: u32,
    /// Padding to a multiple of 8 bytes; 0.
    pub _reserved: u32,
}

/// What the machine did to a process, published once a second.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::MachineStats")]
pub struct MachineStats {
    pub header: Header,
    /// `Role` of the process measured, as u32.
    pub role: u32,
    /// Padding to a multiple of 8 bytes; 0.
    pub _reserved: u32,
    /// Involuntary context switches of the process since it started (getrusage).
    pub involuntary_switches: u64,
    /// Voluntary context switches of the process so far (it slept or waited).
    pub voluntary_switches: u64,
    /// User plus system CPU time of the process since it started.
    pub cpu_time_ns: u64,
    /// Share of the last second the host stole from this VM (/proc/stat, all CPUs).
    pub steal_share: f64,
    /// Share of the last second the machine's CPUs were busy (not idle, not iowait, not steal).
    pub busy_share: f64,
}

/// Kinds of [`RunEvent`].
pub mod event_kind {
    /// A process started.
    pub const STARTED: u32 = 1;
    /// What real-time settings a process got (in the text).
    pub const REALTIME_SETTINGS: u32 = 2;
    /// A loop missed its deadline.
    pub const DEADLINE_MISS: u32 = 3;
    /// The plant's watchdog saw no command in time.
    pub const WATCHDOG: u32 = 4;
    pub const FAILSAFE: u32 = 5;
    pub const INPUT_REJECTED: u32 = 6;
    /// A process of the run exited (the launcher says how).
    pub const PROCESS_EXIT: u32 = 7;
    /// Anything else worth a person's attention.
    pub const WARNING: u32 = 8;
    /// A process is stopping.
    pub const STOPPING: u32 = 9;
    /// The vehicle passed a `[limits]` bound; the run ends.
    pub const DIVERGED: u32 = 10;
    /// A scenario `[[events]]` entry started (rotor efficiency, gust, turbulence).
    pub const SCENARIO_EVENT: u32 = 11;
    /// The link to a remote host was lost, or came back (`rig run --remote`).
    pub const LINK: u32 = 12;
}

/// Room for an event's text: a law switch with different gains on each axis, in words, is about
/// 300 bytes (200 cut it short). Events are rare, so the room costs nothing on a hot path.
pub const EVENT_TEXT_BYTES: usize = 480;

/// Something that happened in a run, for people: logged, shown in Foxglove's log panel.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("rig::RunEvent")]
pub struct RunEvent {
    pub header: Header,
    /// `Role` of the process that sent it, as u32.
    pub role: u32,
    /// [`event_kind`].
    pub kind: u32,
    /// 1 info, 2 warning, 3 error (Foxglove's log levels less one).
    pub level: u32,
    /// Length of `text` in use.
    pub text_len: u32,
    /// UTF-8, not NUL-terminated.
    pub text: [u8; EVENT_TEXT_BYTES],
}

impl Serialize for RunEvent {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut st = s.serialize_struct("RunEvent", 5)?;
        st.serialize_field("header", &self.header)?;
        st.serialize_field("role", &self.role)?;
        st.serialize_field("kind", &self.kind)?;
        st.serialize_field("level", &self.level)?;
        st.serialize_field("text", self.text())?;
        st.end()
    }
}

/// A logged event reads back as it was written: the text as a string, cut to
/// [`EVENT_TEXT_BYTES`] on a character boundary as [`RunEvent::new`] cuts it.
impl<'de> Deserialize<'de> for RunEvent {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        struct Logged {
            header: Header,
            role: u32,
            kind: u32,
            level: u32,
            text: String,
        }
        let l = Logged::deserialize(d)?;
        let mut e = RunEvent::new(l.header, Role::Launcher, l.kind, l.level, &l.text);
        e.role = l.role;
        Ok(e)
    }
}

/// The log's fields of an event, as its serde form has them: the text as a string.
impl Fields for RunEvent {
    const SCHEMA: fields::Schema = fields::Schema {
        name: "RunEvent",
        fields: &[
            fields::Field { name: "header", kind: <Header as FieldType>::KIND, array: None },
            fields::Field { name: "role", kind: <u32 as FieldType>::KIND, array: None },
            fields::Field { name: "kind", kind: <u32 as FieldType>::KIND, array: None },
            fields::Field { name: "level", kind: <u32 as FieldType>::KIND, array: None },
            fields::Field { name: "text", kind: fields::Kind::Scalar(fields::Scalar::Str), array: None },
        ],
    };
    fn write_fields<W: FieldWriter>(&self, w: &mut W) {
        w.message(1, &self.header);
        w.u32(2, self.role);
        w.u32(3, self.kind);
        w.u32(4, self.level);
        w.str(5, self.text());
    }
    fn read_fields<R: FieldReader>(r: &mut R) -> Result<Self, R::Error> {
        let (header, role) = (r.message(1, "header")?, r.u32(2, "role")?);
        let (kind, level) = (r.u32(3, "kind")?, r.u32(4, "level")?);
        let mut e = RunEvent::new(header, Role::Launcher, kind, level, r.str(5, "text")?);
        e.role = role;
        Ok(e)
    }
}

impl RunEvent {
    /// An event with `text`; one too long to fit is cut at a word (a character boundary when it
    /// has no space) and ends in `…`, so a reader sees that it was cut. Texts the rig writes fit.
    pub fn new(header: Header, role: Role, kind: u32, level: u32, text: &str) -> Self {
        let mut buf = [0u8; EVENT_TEXT_BYTES];
        let len = if text.len() <= EVENT_TEXT_BYTES {
            buf[..text.len()].copy_from_slice(text.as_bytes());
            text.len()
        } else {
            const ELLIPSIS: &str = " …";
            let mut cut = EVENT_TEXT_BYTES - ELLIPSIS.len();
            while !text.is_char_boundary(cut) {
                cut -= 1;
            }
            if let Some(space) = text[..cut].rfind(' ').filter(|&i| i > cut / 2) {
                cut = space;
            }
            let kept = text[..cut].trim_end();
            buf[..kept.len()].copy_from_slice(kept.as_bytes());
            buf[kept.len()..kept.len() + ELLIPSIS.len()].copy_from_slice(ELLIPSIS.as_bytes());
            kept.len() + ELLIPSIS.len()
        };
        Self { header, role: role as u32, kind, level, text_len: len as u32, text: buf }
    }

    pub fn text(&self) -> &str {
        std::str::from_utf8(&self.text[..(self.text_len as usize).min(EVENT_TEXT_BYTES)]).unwrap_or("<invalid utf-8>")
    }
}

/// Commands of [`RunControl`].
pub mod control {
    /// Start the run: the loops' release grids begin at `t0_mono_ns`.
    pub const START: u32 = 1;
    /// Stop at the next cycle and exit cleanly.
    pub const STOP: u32 = 2;
    /// To the recorder, after every producer has stopped and the launcher has said what it found
    /// at the end (processes left running, output dropped): take what is left and finish the log.
    /// The recorder ignores STOP, so the run's last words reach the log.
    pub const FINISH_LOG: u32 = 3;
}

/// A remote host's clock against the simulator host's, from the bridges' heartbeat (`rig join`,
/// every heartbeat): the estimate that maps that host's monotonic stamps onto this one's. Its
/// `header.mono_time_ns` is already on the simulator host's clock.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::ClockOffset")]
pub struct ClockOffset {
    pub header: Header,
    /// The remote host's CLOCK_MONOTONIC minus the simulator host's: the median of the recent
    /// heartbeats' estimates (each: arrival - send - half the round trip).
    pub offset_ns: i64,
    /// The round trip the newest estimate used.
    pub rtt_ns: u64,
    /// Heartbeats in the median.
    pub samples: u64,
}

/// From the launcher to every process of a run.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::RunControl")]
pub struct RunControl {
    pub header: Header,
    /// [`control`].
    pub command: u32,
    /// [`LAYOUT_VERSION`] of the launcher.
    pub layout_version: u32,
    /// CLOCK_MONOTONIC time of sim time 0.
    pub t0_mono_ns: u64,
    /// UTC (ns since the Unix epoch) at `t0_mono_ns`: maps monotonic stamps to wall-clock dates.
    pub t0_utc_ns: u64,
}

/// From each process to the launcher once its ports are open.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::Ready")]
pub struct Ready {
    pub header: Header,
    /// [`Role`] as u32.
    pub role: u32,
    /// [`LAYOUT_VERSION`] the process was built with.
    pub layout_version: u32,
    /// The process id.
    pub pid: u64,
}

/// Lockstep: the recorder has taken every message derived from plant state `state_seq` and from
/// every state before it (one acknowledgement may stand for many).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::StepAck")]
pub struct StepAck {
    pub header: Header,
    /// `header.seq` of the plant state whose messages the recorder has taken.
    pub state_seq: u64,
}

/// Bits of [`LoopRelease::flags`].
pub mod release_flags {
    /// The run's schedule has no more releases for this loop: stop computing (and exit on STOP).
    pub const END: u32 = 1 << 0;
}

/// Lockstep: the plant tells a loop to run once, one message per release of the explicit
/// schedule, in order (docs/contract.md section 7). An external loop follows these instead of a
/// schedule of its own, so injected timing faults reach it without its knowing them: a dropped
/// cycle is a release whose output does not take effect, a delayed one a later `step`, a stale
/// input an older `state_seq`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, Fields)]
#[type_name("rig::LoopRelease")]
pub struct LoopRelease {
    /// `seq` counts this loop's releases from 0; `sim_time_ns` is `step`'s sim time.
    pub header: Header,
    /// The `header.seq` the loop's output must carry (its commands or setpoints count from 0,
    /// one per release); [`NO_SEQ`] on the [`release_flags::END`] message.
    pub answer_seq: u64,
    /// `header.seq` of the state to read, on the loop's state topic (`plant/state`, or
    /// `estimator/state` with `[sensors]`); published before this release.
    pub state_seq: u64,
    /// Attitude loop: `header.seq` of the setpoint in effect ([`NO_SEQ`]: none yet, hold level at
    /// hover thrust). [`NO_SEQ`] for the position loop.
    pub setpoint_seq: u64,
    /// The plant step at which the loop runs.
    pub step: u64,
    /// The plant step of the state it reads (`step` unless the input is stale).
    pub input_step: u64,
    /// The plant step at which the output takes effect; [`NO_SEQ`]: dropped by an injected fault
    /// (answer it all the same: the plant counts answers, not effects).
    pub effect_step: u64,
    /// [`release_flags`].
    pub flags: u32,
    /// [`Role`] as u32: the loop released.
    pub role: u32,
}

/// Sentinel for "no such sequence number yet".
pub const NO_SEQ: u64 = u64::MAX;

/// Whether every float of a message is finite: receivers check this at the door, so a NaN never
/// reaches the physics, a law, a summary or a log.
pub trait AllFinite {
    fn all_finite(&self) -> bool;
}

fn finite<'a>(xs: impl IntoIterator<Item = &'a f64>) -> bool {
    xs.into_iter().all(|v| v.is_finite())
}

impl AllFinite for PlantState {
    fn all_finite(&self) -> bool {
        finite(
            self.position_m
                .iter()
                .chain(&self.velocity_m_s)
                .chain(&self.euler_rad)
                .chain(&self.body_rate_rad_s)
                .chain(&self.attitude_wxyz)
                .chain(&self.rotor_rpm),
        )
    }
}
impl AllFinite for RotorCommand {
    fn all_finite(&self) -> bool {
        finite(self.wrench_demand.iter().chain(&self.rotor_rpm_unclamped).chain(&self.rotor_rpm))
    }
}
impl AllFinite for AttitudeSetpoint {
    fn all_finite(&self) -> bool {
        finite(self.euler_ref_rad.iter().chain(&self.euler_rate_ref_rad_s).chain([&self.thrust_vertical_n]))
    }
}
impl AllFinite for AxisInternals {
    fn all_finite(&self) -> bool {
        finite([&self.e, &self.e_dot, &self.s, &self.u, &self.u_applied])
    }
}
impl AllFinite for AttitudeInternals {
    fn all_finite(&self) -> bool {
        self.roll.all_finite()
            && self.pitch.all_finite()
            && self.yaw.all_finite()
            && finite([&self.thrust_n, &self.thrust_applied_n])
    }
}
impl AllFinite for PositionInternals {
    fn all_finite(&self) -> bool {
        self.x.all_finite() && self.y.all_finite() && self.z.all_finite()
    }
}
impl AllFinite for ImuSample {
    fn all_finite(&self) -> bool {
        finite(self.gyro_rad_s.iter().chain(&self.accel_m_s2))
    }
}
impl AllFinite for PositionFix {
    fn all_finite(&self) -> bool {
        finite(self.position_m.iter().chain([&self.yaw_rad]))
    }
}
impl AllFinite for BatteryState {
    fn all_finite(&self) -> bool {
        finite([
            &self.voltage_v,
            &self.open_circuit_v,
            &self.current_a,
            &self.power_w,
            &self.state_of_charge,
            &self.consumed_mah,
            &self.rotor_speed_fraction,
            &self.rotor_limit_rpm,
        ])
    }
}
impl AllFinite for Reference {
    fn all_finite(&self) -> bool {
        finite(self.position_m.iter().chain(&self.velocity_m_s).chain(&self.euler_rad))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_have_no_implicit_padding() {
        // Every field is 8 bytes or a u32 pair, so size is the sum of fields: a layout change that
        // adds padding shows up here before it shows up on the wire.
        assert_eq!(std::mem::size_of::<Header>(), 24);
        assert_eq!(std::mem::size_of::<PlantState>(), 24 + 8 + 8 * (3 * 4 + 4 + 4) + 16 + 8);
        assert_eq!(std::mem::size_of::<AxisInternals>(), 40);
        assert_eq!(std::mem::size_of::<ImuSample>(), 24 + 8 + 48 + 8);
        assert_eq!(std::mem::size_of::<PositionFix>(), 24 + 8 + 32 + 8);
        assert_eq!(std::mem::size_of::<BatteryState>(), 24 + 8 * 8 + 8);
        assert_eq!(std::mem::size_of::<RotorCommand>(), 24 + 32 + 8 * 12 + 8);
        assert_eq!(std::mem::size_of::<LoopTiming>(), 24 + 8 + 8 * 7 + 16 + 16 + 16 + 8 * 2 + 8);
    }

    #[test]
    fn event_text_is_cut_on_a_char_boundary() {
        let long = "é".repeat(EVENT_TEXT_BYTES);
        let e = RunEvent::new(Header::default(), Role::Plant, event_kind::WARNING, 2, &long);
        assert!(e.text().len() <= EVENT_TEXT_BYTES && e.text().ends_with(" …"), "{}", e.text());
        assert!(e.text().trim_end_matches(" …").chars().all(|c| c == 'é'));
    }

    #[test]
    fn a_long_event_text_is_cut_at_a_word_and_says_so() {
        let long = "the plant saw a gap ".repeat(EVENT_TEXT_BYTES / 10);
        let e = RunEvent::new(Header::default(), Role::Plant, event_kind::WARNING, 2, &long);
        assert!(e.text().len() <= EVENT_TEXT_BYTES, "{}", e.text().len());
        assert!(e.text().ends_with("gap …") || e.text().ends_with("a …") || e.text().ends_with(" …"), "{}", e.text());
        assert!(!e.text().trim_end_matches(" …").ends_with(' '));
        // A text that fits is kept whole, and reads back whole.
        let short = "plant started";
        assert_eq!(RunEvent::new(Header::default(), Role::Plant, 1, 1, short).text(), short);
        let exactly = "x".repeat(EVENT_TEXT_BYTES);
        assert_eq!(RunEvent::new(Header::default(), Role::Plant, 1, 1, &exactly).text(), exactly);
    }
}
