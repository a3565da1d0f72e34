//! Where the messages of a run go: the summary, a recorder, a test.

use crate::msg::*;

/// Receives every message of a run, in the order the schedule produced them.
///
/// `rig sim` calls it in-process; on the rig the recorder calls it for what it receives. Every
/// method defaults to doing nothing, so a sink implements only what it uses.
#[allow(unused_variables)]
pub trait MessageSink {
    fn plant_state(&mut self, msg: &PlantState) {}
    fn actuation(&mut self, msg: &Actuation) {}
    fn rotor_command(&mut self, msg: &RotorCommand) {}
    fn attitude_internals(&mut self, msg: &AttitudeInternals) {}
    fn attitude_setpoint(&mut self, msg: &AttitudeSetpoint) {}
    fn position_internals(&mut self, msg: &PositionInternals) {}
    fn reference(&mut self, msg: &Reference) {}
    fn loop_timing(&mut self, msg: &LoopTiming) {}
    fn machine_stats(&mut self, msg: &MachineStats) {}
    fn run_event(&mut self, msg: &RunEvent) {}
    /// The estimator's state (`[sensors]`), with the true state's header.
    fn estimated_state(&mut self, msg: &PlantState) {}
    fn imu_sample(&mut self, msg: &ImuSample) {}
    fn position_fix(&mut self, msg: &PositionFix) {}
}

/// Forwards to two sinks, for a run that both summarises and records.
pub struct Tee<'a, A: ?Sized, B: ?Sized>(pub &'a mut A, pub &'a mut B);

macro_rules! tee {
    ($($name:ident: $ty:ty),*) => {
        impl<A: MessageSink + ?Sized, B: MessageSink + ?Sized> MessageSink for Tee<'_, A, B> {
            $(fn $name(&mut self, msg: &$ty) { self.0.$name(msg); self.1.$name(msg); })*
        }
    };
}
tee!(plant_state: PlantState, actuation: Actuation, rotor_command: RotorCommand,
     attitude_internals: AttitudeInternals, attitude_setpoint: AttitudeSetpoint,
     position_internals: PositionInternals, reference: Reference, loop_timing: LoopTiming,
     machine_stats: MachineStats, run_event: RunEvent, estimated_state: PlantState,
     imu_sample: ImuSample, position_fix: PositionFix);

/// The sink that drops everything (benchmarks, quick checks).
impl MessageSink for () {}
