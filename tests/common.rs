//! Helpers shared by the integration tests.

use std::path::PathBuf;

use rig_contract::msg::*;
use rig_contract::scenario::Scenario;
use rig_contract::sink::MessageSink;
use rig_metrics::{Summary, SummaryBuilder};
use rig_sim::{Outcome, Simulation};

/// Path of a file under the repository's `scenarios/`.
pub fn scenario_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios").join(format!("{name}.toml"))
}

/// A shipped scenario, validated.
pub fn preset(name: &str) -> Scenario {
    Scenario::load(&scenario_path(name)).unwrap_or_else(|e| panic!("{e}"))
}

/// Every message of a run, kept.
#[derive(Default)]
pub struct Recording {
    pub states: Vec<PlantState>,
    pub commands: Vec<RotorCommand>,
    pub attitude: Vec<AttitudeInternals>,
    pub position: Vec<PositionInternals>,
    pub setpoints: Vec<AttitudeSetpoint>,
    pub references: Vec<Reference>,
    pub actuations: Vec<Actuation>,
    pub estimates: Vec<PlantState>,
    pub imu: Vec<ImuSample>,
    pub fixes: Vec<PositionFix>,
    pub batteries: Vec<BatteryState>,
    pub events: Vec<RunEvent>,
}

impl MessageSink for Recording {
    fn plant_state(&mut self, m: &PlantState) {
        self.states.push(*m);
    }
    fn rotor_command(&mut self, m: &RotorCommand) {
        self.commands.push(*m);
    }
    fn attitude_internals(&mut self, m: &AttitudeInternals) {
        self.attitude.push(*m);
    }
    fn position_internals(&mut self, m: &PositionInternals) {
        self.position.push(*m);
    }
    fn attitude_setpoint(&mut self, m: &AttitudeSetpoint) {
        self.setpoints.push(*m);
    }
    fn reference(&mut self, m: &Reference) {
        self.references.push(*m);
    }
    fn actuation(&mut self, m: &Actuation) {
        self.actuations.push(*m);
    }
    fn estimated_state(&mut self, m: &PlantState) {
        self.estimates.push(*m);
    }
    fn imu_sample(&mut self, m: &ImuSample) {
        self.imu.push(*m);
    }
    fn position_fix(&mut self, m: &PositionFix) {
        self.fixes.push(*m);
    }
    fn battery_state(&mut self, m: &BatteryState) {
        self.batteries.push(*m);
    }
    fn run_event(&mut self, m: &RunEvent) {
        self.events.push(*m);
    }
}

/// Flies a scenario, keeping every message and the summary.
pub fn fly(s: &Scenario) -> (Recording, Summary, Outcome) {
    let mut rec = Recording::default();
    let mut summary = SummaryBuilder::new(s);
    let outcome = Simulation::new(s).run(&mut rig_contract::sink::Tee(&mut rec, &mut summary));
    let summary = summary.finish(&outcome.clone().into());
    (rec, summary, outcome)
}

/// Mean of `f` over the samples whose sim time is within the last `window_s` of the run.
pub fn tail_mean<T>(xs: &[T], time_ns: impl Fn(&T) -> u64, window_s: f64, f: impl Fn(&T) -> f64) -> f64 {
    let end = xs.last().map_or(0, &time_ns);
    let from = end.saturating_sub((window_s * 1e9) as u64);
    let tail: Vec<f64> = xs.iter().filter(|x| time_ns(x) >= from).map(f).collect();
    tail.iter().sum::<f64>() / tail.len() as f64
}

/// Largest `|f|` over the last `window_s`.
pub fn tail_max_abs<T>(xs: &[T], time_ns: impl Fn(&T) -> u64, window_s: f64, f: impl Fn(&T) -> f64) -> f64 {
    let end = xs.last().map_or(0, &time_ns);
    let from = end.saturating_sub((window_s * 1e9) as u64);
    xs.iter().filter(|x| time_ns(x) >= from).map(|x| f(x).abs()).fold(0.0, f64::max)
}

/// The bytes of plain `repr(C)` messages, to compare runs bit for bit.
/// Asserts two message lists are equal bit for bit; on failure names the first message that
/// differs and shows both (a byte dump of thousands of messages reads as nothing).
#[track_caller]
pub fn assert_same_bits<T: Copy + std::fmt::Debug>(what: &str, a: &[T], b: &[T]) {
    assert_eq!(a.len(), b.len(), "{what}: {} against {} messages", a.len(), b.len());
    if let Some(i) = (0..a.len()).find(|&i| bits(&a[i..=i]) != bits(&b[i..=i])) {
        panic!("{what}: message {i} of {} differs:\n  {:?}\n  {:?}", a.len(), a[i], b[i]);
    }
}

pub fn bits<T: Copy>(xs: &[T]) -> Vec<u8> {
    // SAFETY: plain repr(C) messages with explicit padding fields, no pointers.
    xs.iter()
        .flat_map(|x| {
            unsafe { std::slice::from_raw_parts(x as *const T as *const u8, std::mem::size_of::<T>()) }.to_vec()
        })
        .collect()
}

/// Runs the `rig` binary to completion.
pub fn rig(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_rig")).args(args).output().expect("rig runs")
}

/// An empty folder of this test process under the temp dir (`rig-it-<tag>-<pid>`).
pub fn fresh_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rig-it-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}
