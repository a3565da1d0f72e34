//! Topic names: one constant per channel, shared by every producer, consumer and the recorder.
//!
//! On the bus a run's service name is `rig/<run id>/<topic>`; in logs the topic is the channel name.

/// [`crate::msg::PlantState`], from the plant, every plant period.
pub const PLANT_STATE: &str = "plant/state";
/// [`crate::msg::Actuation`], from the plant, once per rotor command.
pub const PLANT_ACTUATION: &str = "plant/actuation";
/// [`crate::msg::RotorCommand`], from the attitude loop.
pub const ROTOR_COMMAND: &str = "attitude/rotor_command";
/// [`crate::msg::AttitudeInternals`], from the attitude loop with every command.
pub const ATTITUDE_INTERNALS: &str = "attitude/internals";
/// [`crate::msg::AttitudeSetpoint`], from the position loop (or the direct reference).
pub const ATTITUDE_SETPOINT: &str = "position/attitude_setpoint";
/// [`crate::msg::PositionInternals`], from the position loop with every setpoint.
pub const POSITION_INTERNALS: &str = "position/internals";
/// [`crate::msg::Reference`], from the loop that owns the reference.
pub const REFERENCE: &str = "position/reference";

/// [`crate::msg::ImuSample`], from the plant's sensors (`[sensors.imu]`), at the IMU's rate.
pub const IMU: &str = "sensors/imu";
/// [`crate::msg::PositionFix`], from the plant's sensors (`[sensors.position]`), at its rate.
pub const POSITION_FIX: &str = "sensors/position";
/// [`crate::msg::PlantState`] as the estimator sees it (`[sensors]`), every plant period, with the
/// true state's header: what the loops read when the scenario has sensors.
pub const ESTIMATED_STATE: &str = "estimator/state";

/// Every topic, in a fixed order (what the recorder subscribes to).
pub const ALL: [&str; 10] = [
    PLANT_STATE,
    PLANT_ACTUATION,
    ROTOR_COMMAND,
    ATTITUDE_INTERNALS,
    ATTITUDE_SETPOINT,
    POSITION_INTERNALS,
    REFERENCE,
    IMU,
    POSITION_FIX,
    ESTIMATED_STATE,
];

/// The state topic the loops read: the estimate when the scenario's sensors feed them, the true
/// state otherwise.
pub fn loop_state(s: &crate::scenario::Scenario) -> &'static str {
    if s.sensors.as_ref().is_some_and(|c| c.feed_loops) { ESTIMATED_STATE } else { PLANT_STATE }
}

/// [`crate::msg::LoopTiming`] of one process: `timing/<role>`.
pub fn timing(role: crate::msg::Role) -> String {
    format!("timing/{}", role.name())
}

/// [`crate::msg::MachineStats`] of one process: `stats/<role>`.
pub fn stats(role: crate::msg::Role) -> String {
    format!("stats/{}", role.name())
}

/// [`crate::msg::RunEvent`], from every process.
pub const EVENTS: &str = "run/events";

/// [`crate::msg::RunControl`], from the launcher. The launcher creates it; a process that finds
/// no such service was given a run id that no launcher started.
pub const CONTROL: &str = "run/control";

/// [`crate::msg::Ready`], from each process to the launcher.
pub const READY: &str = "run/ready";

/// [`crate::msg::StepAck`], from the recorder to the plant (lockstep).
pub const STEP_ACK: &str = "run/step_ack";
