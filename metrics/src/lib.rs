//! The run summary: step-response, saturation, chattering and divergence estimators.
//!
//! [`SummaryBuilder`] is a [`MessageSink`]: it sees only the messages of a run, in order, so the
//! same estimators summarise `rig sim`, a rig run, or a recorded log. All figures are in SI units
//! (seconds, metres, radians, RPM); undefined figures (a rise time on an axis that never stepped)
//! are `None`, written as JSON `null`, never NaN.
//!
//! ```
//! use rig_contract::scenario::Scenario;
//! let mut s = Scenario::from_toml(include_str!("../../scenarios/default.toml"), "default").unwrap();
//! s.duration_s = 0.5;
//! let mut summary = rig_metrics::SummaryBuilder::new(&s);
//! let outcome = rig_sim::Simulation::new(&s).run(&mut summary);
//! let summary = summary.finish(&outcome.into());
//! assert!(summary.saturation.share >= 0.0);
//! ```

pub mod baseline;
pub mod estimation;
pub mod link;
pub mod render;
pub mod segments;
pub mod spill;
pub mod step;
pub mod timing;
pub mod verdict;

use std::collections::{BTreeMap, VecDeque};

use rig_contract::msg::*;
use rig_contract::run_end::RunEnd;
use rig_contract::scenario::{PlantConfig, Scenario};
use rig_contract::sink::MessageSink;
use rig_contract::time::ns_to_s;
use serde::{Deserialize, Serialize};

/// Version of the summary's JSON layout.
pub const SUMMARY_SCHEMA: &str = "rig.summary.v1";

/// Share of the analysis window, at its end, whose mean is the final value.
pub const FINAL_WINDOW: f64 = 0.1;
/// Settling band, relative to the size of the step.
pub const SETTLING_BAND: f64 = 0.02;

/// Rotor commands kept waiting for the plant's actuation record (65 s at 1 kHz).
const MAX_PENDING_COMMANDS: usize = 1 << 16;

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

#[derive(Default)]
struct ZeroCrossings {
    last_sign: f64,
    count: u64,
}

impl ZeroCrossings {
    fn push(&mut self, s: f64) {
        let sign = if s > 0.0 {
            1.0
        } else if s < 0.0 {
            -1.0
        } else {
            return;
        };
        if self.last_sign != 0.0 && sign != self.last_sign {
            self.count += 1;
        }
        self.last_sign = sign;
    }
}

#[derive(Default, Clone, Copy)]
struct Episode {
    total_ns: u64,
    current_ns: u64,
    longest_ns: u64,
}

impl Episode {
    fn add(&mut self, on: bool, dt_ns: u64) {
        if on {
            self.total_ns += dt_ns;
            self.current_ns += dt_ns;
            self.longest_ns = self.longest_ns.max(self.current_ns);
        } else {
            self.current_ns = 0;
        }
    }
}

/// Collects a run's messages and computes its [`Summary`].
pub struct SummaryBuilder {
    scenario: String,
    plant: &'static str,
    attitude_law: String,
    position_law: Option<String>,
    altitude_law: Option<String>,
    axes: Vec<(&'static str, Source)>,
    segments: Vec<segments::Start>,
    /// `(t_ns, position, euler)` of every state (on disk past the first few thousand).
    states: spill::Samples,
    /// `(t_ns, position, euler)` of every reference sample.
    references: spill::Samples,
    // Rotor commands not yet in effect, and the one in effect.
    pending: VecDeque<(u64, u32)>,
    /// Actuations (command, sim time) whose command has not arrived yet: a recorder drains its
    /// topics in turn, so under load it may take a command's actuation before the command.
    early_actuations: VecDeque<(u64, u64)>,
    mask_in_effect: u32,
    mask_since_ns: u64,
    any: Episode,
    rotors: [Episode; 4],
    prev_rpm: Option<[f64; 4]>,
    diff_sq: [f64; 4],
    diffs: u64,
    surfaces: [ZeroCrossings; 6],
    surface_names: [&'static str; 6],
    has_rotors: bool,
    estimation: Option<estimation::EstimationBuilder>,
    failsafe: FailsafeBuilder,
    /// The run's end (its duration): outputs the loops computed from the last state or later
    /// never acted (a rig's loops run on the final state until stopped; `rig sim` does not run
    /// them there), so they are left out, and a realtime run and its replay summarise alike.
    end_ns: u64,
}

/// Failsafe episodes from the states' flags, command gaps from the actuations.
#[derive(Default)]
struct FailsafeBuilder {
    summary: FailsafeSummary,
    episode: Episode,
    /// Sim time and flag of the previous state.
    prev: Option<(u64, bool)>,
    last_effect_ns: u64,
    longest_gap_ns: u64,
}

impl FailsafeBuilder {
    fn state(&mut self, t_ns: u64, engaged: bool) {
        if let Some((t0, was)) = self.prev {
            self.episode.add(was, t_ns.saturating_sub(t0));
        }
        if engaged && !self.prev.is_some_and(|p| p.1) {
            self.summary.engagements += 1;
        }
        self.prev = Some((t_ns, engaged));
    }

    fn took_effect(&mut self, t_ns: u64) {
        self.longest_gap_ns = self.longest_gap_ns.max(t_ns.saturating_sub(self.last_effect_ns));
        self.last_effect_ns = self.last_effect_ns.max(t_ns);
    }

    fn finish(&self) -> FailsafeSummary {
        FailsafeSummary {
            engaged: self.summary.engagements > 0,
            total_s: ns_to_s(self.episode.total_ns),
            longest_s: ns_to_s(self.episode.longest_ns),
            longest_command_gap_s: ns_to_s(self.longest_gap_ns),
            ..self.summary.clone()
        }
    }
}

#[derive(Clone, Copy)]
enum Source {
    Position(usize),
    Euler(usize),
}

const SURFACES: [&str; 6] = ["roll", "pitch", "yaw", "x", "y", "z"];

impl SummaryBuilder {
    /// A builder for a run of `s` (which axes exist depends on the plant).
    pub fn new(s: &Scenario) -> Self {
        let axes = match &s.plant {
            PlantConfig::Quadrotor(_) => {
                let mut a = vec![];
                if s.reference.is_position() {
                    a.extend([("x", Source::Position(0)), ("y", Source::Position(1)), ("z", Source::Position(2))]);
                }
                a.extend([("roll", Source::Euler(0)), ("pitch", Source::Euler(1)), ("yaw", Source::Euler(2))]);
                a
            }
            PlantConfig::SingleAxis(p) => vec![(p.axis.name(), Source::Euler(p.axis.index()))],
            PlantConfig::Example(_) => vec![("x", Source::Position(0))],
        };
        let (attitude_law, position_law, altitude_law) = segments::laws_of(s);
        Self {
            scenario: s.name.clone(),
            plant: s.plant.kind(),
            attitude_law,
            position_law,
            altitude_law,
            axes,
            segments: segments::plan(s),
            states: spill::Samples::default(),
            references: spill::Samples::default(),
            pending: VecDeque::new(),
            early_actuations: VecDeque::new(),
            mask_in_effect: 0,
            mask_since_ns: 0,
            any: Episode::default(),
            rotors: [Episode::default(); 4],
            prev_rpm: None,
            diff_sq: [0.0; 4],
            diffs: 0,
            surfaces: Default::default(),
            // The example plant's law sits in the attitude loop's first slot; its state is `x`.
            surface_names: if matches!(s.plant, PlantConfig::Example(_)) {
                ["x", "-", "-", "-", "-", "-"]
            } else {
                SURFACES
            },
            has_rotors: matches!(s.plant, PlantConfig::Quadrotor(_)),
            estimation: s.sensors.as_ref().map(|_| estimation::EstimationBuilder::default()),
            failsafe: FailsafeBuilder {
                summary: FailsafeSummary {
                    mode: s.rig.failsafe.name().to_string(),
                    watchdog_ms: s.rig.watchdog_ms,
                    fails_run: s.rig.failsafe_fails_run,
                    ..Default::default()
                },
                ..Default::default()
            },
            end_ns: s.timing().duration_ns,
        }
    }

    fn advance_saturation(&mut self, to_ns: u64) {
        let dt = to_ns.saturating_sub(self.mask_since_ns);
        if dt > 0 {
            self.any.add(self.mask_in_effect != 0, dt);
            for (i, r) in self.rotors.iter_mut().enumerate() {
                r.add(self.mask_in_effect >> i & 1 == 1, dt);
            }
        }
        self.mask_since_ns = to_ns;
    }

    /// Puts each actuation's command in effect, in the actuations' order, once both arrived
    /// (whichever came first): the figures do not depend on how a recorder interleaved the two
    /// topics. An actuation whose command is missing (a later command came) changes nothing.
    fn match_actuations(&mut self) {
        while let Some(&(cmd_seq, t_ns)) = self.early_actuations.front() {
            while self.pending.front().is_some_and(|&(seq, _)| seq < cmd_seq) {
                self.pending.pop_front();
            }
            match self.pending.front() {
                // The command has not arrived yet.
                None => return,
                Some(&(seq, mask)) => {
                    if seq == cmd_seq {
                        self.pending.pop_front();
                        self.advance_saturation(t_ns);
                        self.mask_in_effect = mask;
                    }
                    self.early_actuations.pop_front();
                }
            }
        }
    }

    /// The summary; `wall` adds the wall-clock figures.
    pub fn finish(mut self, end: &RunEnd) -> Summary {
        self.advance_saturation(end.end_ns);
        let duration_s = ns_to_s(end.end_ns);
        let share = |ns: u64| if end.end_ns > 0 { ns as f64 / end.end_ns as f64 } else { 0.0 };
        let saturation = Saturation {
            total_time_s: ns_to_s(self.any.total_ns),
            share: share(self.any.total_ns),
            longest_episode_s: ns_to_s(self.any.longest_ns),
            per_rotor: if self.has_rotors {
                self.rotors
                    .iter()
                    .map(|r| RotorSaturation {
                        time_s: ns_to_s(r.total_ns),
                        share: share(r.total_ns),
                        longest_episode_s: ns_to_s(r.longest_ns),
                    })
                    .collect()
            } else {
                vec![]
            },
        };
        let chattering = Chattering {
            rotor_cmd_diff_rms_rpm: if self.has_rotors && self.diffs > 0 {
                self.diff_sq.iter().map(|s| (s / self.diffs as f64).sqrt()).collect()
            } else {
                vec![]
            },
            surface_zero_crossings_per_s: self
                .surface_names
                .iter()
                .zip(&self.surfaces)
                .filter(|(_, z)| z.last_sign != 0.0)
                .map(|(n, z)| (n.to_string(), if duration_s > 0.0 { z.count as f64 / duration_s } else { 0.0 }))
                .collect(),
        };
        let srcs: Vec<Source> = self.axes.iter().map(|(_, src)| *src).collect();
        let mut figures = self.all_axes(&srcs);
        for (m, (changes, steps)) in figures.iter_mut().zip(step::responses(&self, &srcs, end.end_ns)) {
            (m.reference_changes, m.steps) = (changes, steps);
        }
        let axes = self.axes.iter().zip(figures).map(|((name, _), m)| (name.to_string(), m)).collect();
        Summary {
            schema: SUMMARY_SCHEMA.to_string(),
            scenario: self.scenario,
            plant: self.plant.to_string(),
            attitude_law: self.attitude_law.clone(),
            position_law: self.position_law.clone(),
            altitude_law: self.altitude_law.clone(),
            duration_s,
            plant_steps: end.steps,
            segments: segments::finish(&self.segments, end.end_ns),
            axes,
            saturation,
            chattering,
            divergence: end
                .divergence
                .as_ref()
                .map(|(at, reason)| DivergenceInfo { at_s: ns_to_s(*at), reason: reason.clone() }),
            rejected_commands: end.rejected_commands,
            mode: "sim".to_string(),
            timing: None,
            wall: None,
            baseline: None,
            estimation: self.estimation.as_ref().map(|e| e.finish()),
            remote: None,
            failsafe: Some(self.failsafe.finish()),
            leftovers: None,
        }
    }

    /// Every state with, for each of `srcs`, the value and the reference sampled at or before it
    /// (`None` for an axis whose reference is not finite there): one walk of the states for all
    /// axes, pairing them as [`SummaryBuilder::tracking`] does for one.
    fn each_tracked(&self, srcs: &[Source], mut f: impl FnMut(u64, &[Option<(f64, f64)>])) {
        let mut refs = self.references.iter_from(0);
        let mut current = refs.next();
        let mut next = refs.next();
        let mut at = vec![None; srcs.len()];
        for (t, p, e) in self.states.iter_from(0) {
            while next.is_some_and(|n| n.0 <= t) {
                current = next;
                next = refs.next();
            }
            let r = current.filter(|x| x.0 <= t);
            for (v, src) in at.iter_mut().zip(srcs) {
                let (y, reference) = match *src {
                    Source::Position(i) => (p[i], r.map_or(f64::NAN, |x| x.1[i])),
                    Source::Euler(i) => (e[i], r.map_or(f64::NAN, |x| x.2[i])),
                };
                *v = reference.is_finite().then_some((y, reference));
            }
            f(t, &at);
        }
    }

    /// Calls `f(axis, t, y, r)` for every tracked sample of `srcs` in the states' order, as
    /// [`SummaryBuilder::each_tracked`] pairs them. States in memory are walked as a slice, which
    /// is about three times as fast as the spill-aware iterator.
    fn walk(&self, srcs: &[Source], mut f: impl FnMut(usize, u64, f64, f64)) {
        let (Some(states), Some(refs)) = (self.states.in_memory(), self.references.in_memory()) else {
            return self.each_tracked(srcs, |t, at| {
                for (a, v) in at.iter().enumerate() {
                    if let Some((y, r)) = *v {
                        f(a, t, y, r);
                    }
                }
            });
        };
        // The pointer walk of `each_tracked`, on indices: `current` moves on while the next
        // reference is at or before the state, and counts only if it is itself.
        let mut current = 0;
        for &(t, p, e) in states {
            while current + 1 < refs.len() && refs[current + 1].0 <= t {
                current += 1;
            }
            let Some((_, rp, re)) = refs.get(current).filter(|r| r.0 <= t) else { continue };
            for (a, src) in srcs.iter().enumerate() {
                let (y, r) = match *src {
                    Source::Position(i) => (p[i], rp[i]),
                    Source::Euler(i) => (e[i], re[i]),
                };
                if r.is_finite() {
                    f(a, t, y, r);
                }
            }
        }
    }

    /// The step-response figures of the axes `srcs`, as [`SummaryBuilder::axis`] computes each,
    /// bit for bit, in three walks over the run's samples (which may be on disk) for all axes
    /// together instead of three per axis: each axis's sums are the same sums in the same order.
    fn all_axes(&self, srcs: &[Source]) -> Vec<AxisMetrics> {
        // The starting value of `Iterator::sum` for f64 (-0.0 or 0.0, by toolchain): kept, so a
        // sum written as a loop has the very bits `sum()` had.
        let zero = || std::iter::empty::<f64>().sum::<f64>();
        #[derive(Clone, Copy)]
        struct First {
            n: usize,
            sq: f64,
            first: Option<(u64, f64, f64)>,
            last: Option<(u64, f64, f64)>,
            changes: usize,
            start: usize,
            at_start: Option<(u64, f64, f64)>,
        }
        let k = srcs.len();
        // Walk 1: the error, the reference's changes, the last sample.
        let mut w1 = vec![First { n: 0, sq: zero(), first: None, last: None, changes: 0, start: 0, at_start: None }; k];
        // In memory, each axis's last values in a ring long enough for any window's tail (at most
        // FINAL_WINDOW of every state), so the final value needs no second walk: a few kB a run.
        let ring_len = self.states.in_memory().map(|s| ((s.len() as f64 * FINAL_WINDOW).ceil() as usize).max(1));
        let mut rings = vec![vec![0.0; ring_len.unwrap_or(0)]; k];
        self.walk(srcs, |a, t, y, r| {
            let w = &mut w1[a];
            if let Some(len) = ring_len {
                rings[a][w.n % len] = y;
            }
            let p = (t, y, r);
            w.sq += (p.2 - p.1).powi(2);
            if let Some(prev) = w.last
                && p.2 != prev.2
            {
                w.changes += 1;
                (w.start, w.at_start) = (w.n, Some(p));
            }
            w.first.get_or_insert(p);
            w.last = Some(p);
            w.n += 1;
        });
        // The analysis window starts at the last change of the reference (a step response).
        let windows: Vec<(usize, usize)> = w1
            .iter()
            .map(|w| {
                let window_len = w.n - w.start.min(w.n);
                (window_len, ((window_len as f64 * FINAL_WINDOW).ceil() as usize).clamp(1, window_len.max(1)))
            })
            .collect();
        // Walk 2: the final value, the mean of each window's tail (from the rings in memory).
        let mut sums = vec![zero(); k];
        match ring_len {
            Some(len) => {
                for a in 0..k {
                    let ((window_len, tail), n) = (windows[a], w1[a].n);
                    if window_len > 0 {
                        for i in n - tail..n {
                            sums[a] += rings[a][i % len];
                        }
                    }
                }
            }
            None => {
                let mut index = vec![0usize; k];
                self.walk(srcs, |a, _, y, _| {
                    let (window_len, tail) = windows[a];
                    if window_len > 0 && index[a] >= w1[a].n - tail {
                        sums[a] += y;
                    }
                    index[a] += 1;
                });
            }
        }
        let mut out = vec![];
        /// What walk 3 needs of an axis with a step response.
        #[derive(Clone, Copy)]
        struct Step {
            t0: u64,
            y0: f64,
            change: f64,
            dir: f64,
            band: f64,
            final_value: f64,
            start: usize,
        }
        let mut steps: Vec<Option<Step>> = vec![None; k];
        for a in 0..k {
            let w = &w1[a];
            let (window_len, tail) = windows[a];
            let rms_error = if w.n == 0 { 0.0 } else { (w.sq / w.n as f64).sqrt() };
            let final_reference = w.last.map_or(0.0, |p| p.2);
            let window_start = w.at_start.or(w.first);
            let end_t = w.last.map_or(0, |p| p.0);
            let piecewise_constant = w.changes <= 20
                && window_start.is_none_or(|p| {
                    let t_first = w.first.map_or(0, |f| f.0);
                    p.0 <= t_first + (end_t - t_first) / 2
                });
            let final_value = if window_len == 0 { 0.0 } else { sums[a] / tail as f64 };
            out.push(AxisMetrics {
                rise_time_s: None,
                settling_time_s: None,
                overshoot_pct: None,
                final_value,
                final_reference,
                steady_state_error: final_reference - final_value,
                rms_error,
                reference_changes: 0,
                steps: vec![],
            });
            let Some((t0, y0, r0)) = window_start.filter(|_| piecewise_constant && window_len >= 2) else { continue };
            let change = final_value - y0;
            // The demanded step: from where the axis was to where the reference then pointed. An
            // axis whose reference never asked it to move (held yaw) has no step response.
            let step_size = (r0 - y0).abs();
            if step_size < 1e-6 || change.abs() < 1e-9 {
                continue;
            }
            let (dir, band) = (change.signum(), SETTLING_BAND * change.abs());
            steps[a] = Some(Step { t0, y0, change, dir, band, final_value, start: w.start });
        }
        if steps.iter().all(Option::is_none) {
            return out;
        }
        // Walk 3: rise, settling and overshoot against the final value.
        #[derive(Clone, Copy)]
        struct Third {
            t10: Option<u64>,
            t90: Option<u64>,
            /// After the last sample outside the band: `Some(None)` when that was the last sample.
            settled_from: Option<Option<u64>>,
            previous_outside: bool,
            peak: f64,
        }
        let mut w3 = vec![Third { t10: None, t90: None, settled_from: None, previous_outside: false, peak: 0.0 }; k];
        let mut index = vec![0usize; k];
        // Only the axes with a step response are walked (an axis's samples do not depend on the others).
        let stepped: Vec<usize> = (0..k).filter(|&a| steps[a].is_some()).collect();
        let stepped_srcs: Vec<Source> = stepped.iter().map(|&a| srcs[a]).collect();
        self.walk(&stepped_srcs, |j, t, y, _| {
            let a = stepped[j];
            let i = index[a];
            index[a] += 1;
            let Some(Step { y0, change, dir, band, final_value, start, .. }) = steps[a] else { return };
            if i < start {
                return;
            }
            let w = &mut w3[a];
            let progress = (y - y0) / change;
            if w.t10.is_none() && progress >= 0.1 {
                w.t10 = Some(t);
            }
            if w.t90.is_none() && progress >= 0.9 {
                w.t90 = Some(t);
            }
            if w.previous_outside {
                w.settled_from = Some(Some(t));
            }
            w.previous_outside = (y - final_value).abs() > band;
            if w.previous_outside {
                w.settled_from = Some(None);
            }
            w.peak = f64::max(w.peak, (y - final_value) * dir);
        });
        for a in 0..k {
            let Some(Step { t0, change, .. }) = steps[a] else { continue };
            let (w, m) = (&w3[a], &mut out[a]);
            let end_t = w1[a].last.map_or(0, |p| p.0);
            if let (Some(a), Some(b)) = (w.t10, w.t90) {
                m.rise_time_s = Some(ns_to_s(b - a));
            }
            m.settling_time_s = Some(match w.settled_from {
                Some(Some(t)) => ns_to_s(t - t0),
                Some(None) => ns_to_s(end_t - t0),
                None => 0.0,
            });
            m.overshoot_pct = Some(100.0 * w.peak / change.abs());
        }
        out
    }

    /// Every state paired with the reference sampled at or before it (as the pointer walk over
    /// the references in arrival order finds it), without the states that have none: `(t, y, r)`.
    #[cfg(test)]
    fn tracking(&self, src: Source) -> impl Iterator<Item = (u64, f64, f64)> + '_ {
        let pick = move |p: &[f64; 3], e: &[f64; 3]| match src {
            Source::Position(i) => p[i],
            Source::Euler(i) => e[i],
        };
        let mut refs = self.references.iter_from(0);
        let mut current = refs.next();
        let mut next = refs.next();
        self.states.iter_from(0).filter_map(move |(t, p, e)| {
            while next.is_some_and(|n| n.0 <= t) {
                current = next;
                next = refs.next();
            }
            let reference = current.filter(|x| x.0 <= t).map(|x| pick(&x.1, &x.2)).unwrap_or(f64::NAN);
            reference.is_finite().then(|| (t, pick(&p, &e), reference))
        })
    }

    /// The step-response figures of one axis, in three passes over the run's samples (which may
    /// be on disk): the same sums in the same order as over one in-memory vector, so the same bits.
    /// The formulas as they were written one axis at a time: the oracle of [`SummaryBuilder::all_axes`].
    #[cfg(test)]
    fn axis(&self, src: Source) -> AxisMetrics {
        // The starting value of `Iterator::sum` for f64 (-0.0 or 0.0, by toolchain): kept, so a
        // sum written as a loop has the very bits `sum()` had.
        let zero = || std::iter::empty::<f64>().sum::<f64>();
        // Pass 1: the error, the reference's changes, the last sample.
        let (mut n, mut sq) = (0usize, zero());
        let mut first: Option<(u64, f64, f64)> = None;
        let mut last: Option<(u64, f64, f64)> = None;
        let (mut changes, mut start, mut at_start) = (0usize, 0usize, None);
        for p in self.tracking(src) {
            sq += (p.2 - p.1).powi(2);
            if let Some(prev) = last
                && p.2 != prev.2
            {
                changes += 1;
                (start, at_start) = (n, Some(p));
            }
            first.get_or_insert(p);
            last = Some(p);
            n += 1;
        }
        let rms_error = if n == 0 { 0.0 } else { (sq / n as f64).sqrt() };
        let final_reference = last.map_or(0.0, |p| p.2);
        // The analysis window starts at the last change of the reference (a step response).
        let window_start = at_start.or(first);
        let end_t = last.map_or(0, |p| p.0);
        let piecewise_constant = changes <= 20
            && window_start.is_none_or(|p| {
                let t_first = first.map_or(0, |f| f.0);
                p.0 <= t_first + (end_t - t_first) / 2
            });
        let window_len = n - start.min(n);
        let tail = ((window_len as f64 * FINAL_WINDOW).ceil() as usize).clamp(1, window_len.max(1));
        // Pass 2: the final value, the mean of the window's tail.
        let final_value = if window_len == 0 {
            0.0
        } else {
            let mut sum = zero();
            for p in self.tracking(src).skip(n - tail) {
                sum += p.1;
            }
            sum / tail as f64
        };
        let mut m = AxisMetrics {
            rise_time_s: None,
            settling_time_s: None,
            overshoot_pct: None,
            final_value,
            final_reference,
            steady_state_error: final_reference - final_value,
            rms_error,
            reference_changes: 0,
            steps: vec![],
        };
        let Some((t0, y0, r0)) = window_start.filter(|_| piecewise_constant && window_len >= 2) else {
            return m;
        };
        let change = final_value - y0;
        // The demanded step: from where the axis was to where the reference then pointed. An axis
        // whose reference never asked it to move (held yaw) has no step response.
        let step_size = (r0 - y0).abs();
        if step_size < 1e-6 || change.abs() < 1e-9 {
            return m;
        }
        // Pass 3: rise, settling and overshoot against the final value.
        let dir = change.signum();
        let progress = |y: f64| (y - y0) / change;
        let band = SETTLING_BAND * change.abs();
        let (mut t10, mut t90) = (None, None);
        // After the last sample outside the band: `Some(None)` when that was the last sample.
        let mut settled_from: Option<Option<u64>> = None;
        let mut previous_outside = false;
        let mut peak = 0.0;
        for (t, y, _) in self.tracking(src).skip(start) {
            if t10.is_none() && progress(y) >= 0.1 {
                t10 = Some(t);
            }
            if t90.is_none() && progress(y) >= 0.9 {
                t90 = Some(t);
            }
            if previous_outside {
                settled_from = Some(Some(t));
            }
            previous_outside = (y - final_value).abs() > band;
            if previous_outside {
                settled_from = Some(None);
            }
            peak = f64::max(peak, (y - final_value) * dir);
        }
        if let (Some(a), Some(b)) = (t10, t90) {
            m.rise_time_s = Some(ns_to_s(b - a));
        }
        m.settling_time_s = Some(match settled_from {
            Some(Some(t)) => ns_to_s(t - t0),
            Some(None) => ns_to_s(end_t - t0),
            None => 0.0,
        });
        m.overshoot_pct = Some(100.0 * peak / change.abs());
        m
    }
}

impl MessageSink for SummaryBuilder {
    fn plant_state(&mut self, m: &PlantState) {
        self.failsafe.state(m.header.sim_time_ns, m.flags & state_flags::FAILSAFE != 0);
        self.states.push((m.header.sim_time_ns, m.position_m, m.euler_rad));
        if let Some(e) = &mut self.estimation {
            e.truth(m);
        }
    }
    fn estimated_state(&mut self, m: &PlantState) {
        if let Some(e) = &mut self.estimation {
            e.estimate(m);
        }
    }
    fn imu_sample(&mut self, m: &ImuSample) {
        if let Some(e) = &mut self.estimation {
            e.imu(m);
        }
    }
    fn position_fix(&mut self, m: &PositionFix) {
        if let Some(e) = &mut self.estimation {
            e.fix(m);
        }
    }
    fn reference(&mut self, m: &Reference) {
        if m.header.sim_time_ns >= self.end_ns {
            return;
        }
        self.references.push((m.header.sim_time_ns, m.position_m, m.euler_rad));
    }
    fn rotor_command(&mut self, m: &RotorCommand) {
        if m.source_state_sim_time_ns >= self.end_ns {
            return;
        }
        // Commands the plant never reports (a plant that stopped, a lossy log) are not kept
        // for ever: one that old is never applied.
        if self.pending.len() == MAX_PENDING_COMMANDS {
            self.pending.pop_front();
        }
        self.pending.push_back((m.header.seq, m.saturated_mask));
        self.match_actuations();
        if let Some(prev) = self.prev_rpm {
            for i in 0..4 {
                self.diff_sq[i] += (m.rotor_rpm[i] - prev[i]).powi(2);
            }
            self.diffs += 1;
        }
        self.prev_rpm = Some(m.rotor_rpm);
    }
    fn actuation(&mut self, m: &Actuation) {
        if m.effect_step == u64::MAX {
            return;
        }
        self.failsafe.took_effect(m.header.sim_time_ns);
        if self.early_actuations.len() == MAX_PENDING_COMMANDS {
            self.early_actuations.pop_front();
        }
        self.early_actuations.push_back((m.cmd_seq, m.header.sim_time_ns));
        self.match_actuations();
    }
    fn attitude_internals(&mut self, m: &AttitudeInternals) {
        if m.header.sim_time_ns >= self.end_ns {
            return;
        }
        self.surfaces[0].push(m.roll.s);
        self.surfaces[1].push(m.pitch.s);
        self.surfaces[2].push(m.yaw.s);
    }
    fn position_internals(&mut self, m: &PositionInternals) {
        if m.header.sim_time_ns >= self.end_ns {
            return;
        }
        self.surfaces[3].push(m.x.s);
        self.surfaces[4].push(m.y.s);
        self.surfaces[5].push(m.z.s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episodes() {
        let mut e = Episode::default();
        for on in [true, true, false, true, true, true, false] {
            e.add(on, 10);
        }
        assert_eq!((e.total_ns, e.longest_ns), (50, 30));
    }

    use rig_contract::scenario::Scenario;

    /// A single-axis builder fed a synthetic response `y(t)` to a unit step at 1 s.
    fn step_response(y: impl Fn(f64) -> f64) -> AxisMetrics {
        let mut s = Scenario::from_toml(include_str!("../../scenarios/ch5-sat-exact.toml"), "x").unwrap();
        s.duration_s = 10.0;
        let mut b = SummaryBuilder::new(&s);
        for k in 0..=10_000u64 {
            let t_ns = k * 1_000_000;
            let t = k as f64 * 1e-3;
            let r = if t >= 1.0 { 1.0 } else { 0.0 };
            b.reference(&Reference {
                header: Header { sim_time_ns: t_ns, ..Default::default() },
                euler_rad: [0.0, r, 0.0],
                ..Default::default()
            });
            let value = if t >= 1.0 { y(t - 1.0) } else { 0.0 };
            b.plant_state(&PlantState {
                header: Header { sim_time_ns: t_ns, ..Default::default() },
                euler_rad: [0.0, value, 0.0],
                ..Default::default()
            });
        }
        let summary = b.finish(&RunEnd { end_ns: 10_000_000_000, steps: 100_000, ..Default::default() });
        summary.axes["pitch"].clone()
    }

    #[test]
    fn first_order_step_response() {
        // y = 1 - e^(-t/tau): rise time tau ln 9, 2 % settling tau ln 50, no overshoot.
        let tau = 0.5;
        let m = step_response(|t| 1.0 - (-t / tau).exp());
        assert!((m.rise_time_s.unwrap() - tau * 9f64.ln()).abs() < 2e-3, "{m:?}");
        assert!((m.settling_time_s.unwrap() - tau * 50f64.ln()).abs() < 2e-3, "{m:?}");
        assert!(m.overshoot_pct.unwrap() < 1e-3, "{m:?}");
        assert!(m.steady_state_error.abs() < 1e-6);
    }

    #[test]
    fn second_order_overshoot() {
        // Underdamped, zeta = 0.5: overshoot exp(-pi zeta / sqrt(1 - zeta^2)) = 16.3 %.
        let (zeta, wn) = (0.5f64, 4.0f64);
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let m = step_response(|t| {
            1.0 - (-zeta * wn * t).exp() * ((wd * t).cos() + zeta / (1.0 - zeta * zeta).sqrt() * (wd * t).sin())
        });
        let expected = 100.0 * (-std::f64::consts::PI * zeta / (1.0 - zeta * zeta).sqrt()).exp();
        assert!((m.overshoot_pct.unwrap() - expected).abs() < 0.05, "{m:?} vs {expected}");
    }

    #[test]
    fn a_constant_offset_is_the_steady_state_error() {
        let m = step_response(|t| 0.9 * (1.0 - (-t / 0.2).exp()));
        assert!((m.steady_state_error - 0.1).abs() < 1e-6, "{m:?}");
        assert!(m.rms_error > 0.1);
    }

    #[test]
    fn zero_crossings_ignore_exact_zeros() {
        let mut z = ZeroCrossings::default();
        for s in [1.0, 0.0, -1.0, -2.0, 0.0, 0.0, 3.0, 3.0] {
            z.push(s);
        }
        assert_eq!(z.count, 2);
    }

    /// Every figure of an axis as bits (`==` would take -0.0 for 0.0).
    fn axis_bits(m: &AxisMetrics) -> [Option<u64>; 7] {
        let b = |x: f64| Some(x.to_bits());
        [
            m.rise_time_s.map(f64::to_bits),
            m.settling_time_s.map(f64::to_bits),
            m.overshoot_pct.map(f64::to_bits),
            b(m.final_value),
            b(m.final_reference),
            b(m.steady_state_error),
            b(m.rms_error),
        ]
    }

    #[test]
    fn the_axes_in_three_walks_equal_each_axis_in_its_own_passes_bit_for_bit() {
        let flown = |name: &str, src: &str, duration_s: f64| {
            let mut s = Scenario::from_toml(src, name).unwrap();
            s.duration_s = duration_s;
            let mut b = SummaryBuilder::new(&s);
            rig_sim::Simulation::new(&s).run(&mut b);
            b
        };
        let cases = [
            // The default step in x (spilled to disk past 16.4 s of states), a curved reference
            // that moves every axis all the time, and a single-axis plant.
            flown("default", include_str!("../../scenarios/default.toml"), 3.0),
            flown("default", include_str!("../../scenarios/default.toml"), 17.0),
            flown("figure-eight", include_str!("../../scenarios/agile-figure-eight.toml"), 4.0),
            flown("ch5", include_str!("../../scenarios/ch5-sat-exact.toml"), 3.0),
        ];
        for (i, b) in cases.iter().enumerate() {
            let srcs: Vec<Source> = b.axes.iter().map(|(_, s)| *s).collect();
            let folded = b.all_axes(&srcs);
            assert_eq!(folded.len(), srcs.len());
            let mut stepped = 0;
            for ((name, src), got) in b.axes.iter().zip(&folded) {
                let want = b.axis(*src);
                assert_eq!(axis_bits(got), axis_bits(&want), "case {i}, axis {name}: {got:?} against {want:?}");
                stepped += usize::from(want.rise_time_s.is_some());
            }
            assert!(i == 2 || stepped > 0, "case {i}: no axis had a step response");
        }
        assert!(cases[1].states.len() > spill::MEMORY_SAMPLES as u64);
    }

    #[test]
    fn an_actuation_taken_before_its_command_counts_as_in_order() {
        let cmd = |seq: u64, mask: u32| RotorCommand {
            header: Header { seq, sim_time_ns: seq * 1_000_000, ..Default::default() },
            saturated_mask: mask,
            ..Default::default()
        };
        let act = |seq: u64| Actuation {
            header: Header { seq, sim_time_ns: (seq + 1) * 1_000_000, ..Default::default() },
            cmd_seq: seq,
            effect_step: (seq + 1) * 10,
            ..Default::default()
        };
        let s = Scenario::from_toml(include_str!("../../scenarios/default.toml"), "x").unwrap();
        let masks = [0, 1, 1, 0, 3, 0, 0, 2];
        let run = |swap: &dyn Fn(u64) -> bool| {
            let mut b = SummaryBuilder::new(&s);
            for (i, &m) in masks.iter().enumerate() {
                let i = i as u64;
                // Command 5 never arrives (a lossy log); its actuation changes nothing.
                if swap(i) {
                    b.actuation(&act(i));
                    if i != 5 {
                        b.rotor_command(&cmd(i, m));
                    }
                } else {
                    if i != 5 {
                        b.rotor_command(&cmd(i, m));
                    }
                    b.actuation(&act(i));
                }
            }
            b.finish(&RunEnd { end_ns: 10_000_000, steps: 100, ..Default::default() }).saturation
        };
        let in_order = run(&|_| false);
        assert!(in_order.total_time_s > 0.0, "{in_order:?}");
        assert_eq!(run(&|i| i % 2 == 1), in_order);
        assert_eq!(run(&|_| true), in_order);
    }

    /// `cargo test --locked -p rig-metrics --lib axes_cost -- --ignored --nocapture`: the summary's
    /// axes of a 10 s default run, per axis in its own passes against three walks for all, in
    /// alternating blocks (medians and ranges of 15 blocks), at the 0.1 ms and the 1 ms step.
    #[test]
    #[ignore]
    fn axes_cost() {
        for step_ns in [100_000u64, 1_000_000] {
            let src = include_str!("../../scenarios/default.toml")
                .replace("step_ns = 100_000", &format!("step_ns = {step_ns}"));
            let s = Scenario::from_toml(&src, "x").unwrap();
            let mut b = SummaryBuilder::new(&s);
            rig_sim::Simulation::new(&s).run(&mut b);
            let srcs: Vec<Source> = b.axes.iter().map(|(_, s)| *s).collect();
            let (mut old, mut new) = (vec![], vec![]);
            let t = std::time::Instant::now();
            for _ in 0..20 {
                b.each_tracked(&srcs, |t, at| {
                    std::hint::black_box((t, at));
                });
            }
            println!("each_tracked {:.3} ms", t.elapsed().as_secs_f64() / 20.0 * 1e3);
            for _ in 0..15 {
                let t = std::time::Instant::now();
                for _ in 0..5 {
                    std::hint::black_box(srcs.iter().map(|x| b.axis(*x)).collect::<Vec<_>>());
                }
                old.push(t.elapsed().as_secs_f64() / 5.0 * 1e3);
                let t = std::time::Instant::now();
                for _ in 0..5 {
                    std::hint::black_box(b.all_axes(&srcs));
                }
                new.push(t.elapsed().as_secs_f64() / 5.0 * 1e3);
            }
            let mut ratio: Vec<f64> = old.iter().zip(&new).map(|(o, n)| n / o).collect();
            for v in [&mut old, &mut new, &mut ratio] {
                v.sort_by(f64::total_cmp);
            }
            println!(
                "step {step_ns} ns, {} states: per axis {:.3} ms [{:.3}, {:.3}], three walks {:.3} ms [{:.3}, {:.3}], ratio {:.3} [{:.3}, {:.3}]",
                b.states.len(),
                old[7],
                old[0],
                old[14],
                new[7],
                new[0],
                new[14],
                ratio[7],
                ratio[0],
                ratio[14]
            );
        }
    }
}
