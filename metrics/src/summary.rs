//! The summary's JSON: what a run's summary holds, figure by figure.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::{baseline, battery, estimation, link, segments, step, timing};

/// Version of the summary's JSON layout.
pub const SUMMARY_SCHEMA: &str = "rig.summary.v1";

impl Summary {
    /// Parses a `summary.json`.
    pub fn from_json(text: &str) -> Option<Self> {
        serde_json::from_str(text).ok()
    }

    /// The laws that flew, with each segment's times when they changed mid-run:
    /// `ch7 / csmc`, or `ch7 / csmc (0-7 s), pid / csmc (7-10 s)` (see [`segments::label`]).
    pub fn laws_label(&self) -> String {
        if self.segments.is_empty() {
            // An older summary: only the laws it started with.
            return format!("{} / {}", self.attitude_law, self.position_law.as_deref().unwrap_or("-"));
        }
        segments::label(&self.segments)
    }
}

/// The whole summary of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub schema: String,
    pub scenario: String,
    pub plant: String,
    pub attitude_law: String,
    pub position_law: Option<String>,
    pub altitude_law: Option<String>,
    /// Sim time flown, s.
    pub duration_s: f64,
    pub plant_steps: u64,
    /// The stretches flown by one set of laws on one plant: one, or one more per controller or
    /// rotor event (absent in older summaries). `attitude_law` and the others are the first's.
    #[serde(default)]
    pub segments: Vec<segments::Segment>,
    /// Per axis: `x`, `y`, `z` (m) and `roll`, `pitch`, `yaw` (rad) as the plant has them.
    pub axes: BTreeMap<String, AxisMetrics>,
    pub saturation: Saturation,
    pub chattering: Chattering,
    pub divergence: Option<DivergenceInfo>,
    /// Rotor commands the plant refused as non-finite.
    pub rejected_commands: u64,
    /// How the run was made: `sim`, `realtime` or `lockstep`.
    pub mode: String,
    /// Timing of a rig run (`rig run`); absent for `rig sim`.
    pub timing: Option<timing::TimingSummary>,
    /// Wall-clock figures: the only fields that differ between identical runs.
    pub wall: Option<Wall>,
    /// `rig run --baseline`: each loop's wake latency against the machine's floor, measured in
    /// blocks before and after the flight (`null` otherwise; absent in older summaries).
    #[serde(default)]
    pub baseline: Option<baseline::BaselineComparison>,
    /// `[sensors]` runs: the estimator's error against the truth (absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimation: Option<estimation::Estimation>,
    /// `[battery]` runs: the pack's end state and how long its sag cut the rotors (absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub battery: Option<battery::BatterySummary>,
    /// `rig run --remote`: round trips, drops, late commands and outages of the link (absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remote: Option<link::LinkReport>,
    /// The plant's watchdog and failsafe (absent in older summaries).
    #[serde(default)]
    pub failsafe: Option<FailsafeSummary>,
    /// `rig run`: what the launcher found and dealt with after the loops stopped (absent when it
    /// found nothing).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub leftovers: Option<Leftovers>,
}

/// What a run's processes left behind, found by the launcher as it ended the run: processes they
/// started and did not end (the launcher ended them), and external loops' output past its cap
/// (counted and dropped, so a chatty loop cannot fill the disk).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Leftovers {
    /// Processes still running after the run's own had stopped, ended by the launcher.
    pub processes_ended: u64,
    /// Per external loop whose output went past the cap.
    pub output_dropped: Vec<DroppedOutput>,
}

/// An external loop's output past the cap of its log file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct DroppedOutput {
    /// Whose output: `the external attitude loop`.
    pub process: String,
    /// The file that keeps its first `kept_bytes`, relative to the run folder.
    pub file: String,
    pub kept_bytes: u64,
    pub dropped_bytes: u64,
}

/// What the plant's watchdog saw and how long its failsafe flew the vehicle (from the states'
/// failsafe flag and the commands taking effect, so every mode and a recorded log agree).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct FailsafeSummary {
    /// `[rig] failsafe`: `recover`, `hold` or `cut`.
    pub mode: String,
    pub watchdog_ms: u64,
    /// Whether an engagement fails the run's verdicts (`[rig] failsafe_fails_run`).
    pub fails_run: bool,
    pub engaged: bool,
    pub engagements: u64,
    /// Time the failsafe flew the vehicle, s (in plant periods).
    pub total_s: f64,
    pub longest_s: f64,
    /// Longest sim time between two rotor commands taking effect (from the start), s.
    pub longest_command_gap_s: f64,
}

/// Tracking of one axis against its reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisMetrics {
    /// Rise time from 10 % to 90 % of the way from the value at the last reference step to the
    /// final value, s. `None` when the axis did not step or never got there.
    pub rise_time_s: Option<f64>,
    /// Time from the last reference step until the axis stays within 2 % (of the step size) of
    /// its final value, s.
    pub settling_time_s: Option<f64>,
    /// Largest excursion past the final value, % of the step size.
    pub overshoot_pct: Option<f64>,
    /// Mean over the last 10 % of the window since the last reference step.
    pub final_value: f64,
    /// Reference at the end of the run.
    pub final_reference: f64,
    /// `final_reference - final_value`.
    pub steady_state_error: f64,
    /// RMS of `reference - value` over the whole run.
    pub rms_error: f64,
    /// How many times the reference changed (absent in older summaries).
    #[serde(default)]
    pub reference_changes: usize,
    /// The response to each step of the reference, in its own window, against the reference
    /// (empty when the reference never stepped or changed more than [`step::MAX_STEPS`] times;
    /// absent in older summaries). The fields above read the last step against the final value.
    #[serde(default)]
    pub steps: Vec<step::StepResponse>,
}

impl AxisMetrics {
    /// The response to the last step of the reference, if it stepped.
    pub fn last_step(&self) -> Option<&step::StepResponse> {
        self.steps.last()
    }
}

/// The unit of an axis's values in the summary: `m` for x, y and z, `rad` for the angles.
pub fn axis_unit(axis: &str) -> &'static str {
    if matches!(axis, "x" | "y" | "z") { "m" } else { "rad" }
}

/// Time the rotors spend at a speed bound (in the command in effect).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Saturation {
    /// Time at least one rotor was at a bound, s.
    pub total_time_s: f64,
    /// That time over the run's duration.
    pub share: f64,
    /// Longest stretch with at least one rotor at a bound, s.
    pub longest_episode_s: f64,
    pub per_rotor: Vec<RotorSaturation>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct RotorSaturation {
    pub time_s: f64,
    pub share: f64,
    pub longest_episode_s: f64,
}

/// How much the commands chatter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Chattering {
    /// RMS of the first difference of each rotor's (clamped) commanded speed, RPM per sample.
    pub rotor_cmd_diff_rms_rpm: Vec<f64>,
    /// Sign changes of each sliding surface per second (`roll`, `pitch`, `yaw`, `x`, `y`, `z`).
    pub surface_zero_crossings_per_s: BTreeMap<String, f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DivergenceInfo {
    pub at_s: f64,
    pub reason: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    pub elapsed_s: f64,
    /// Sim time over wall time.
    pub real_time_factor: f64,
}
