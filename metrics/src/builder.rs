//! [`SummaryBuilder`]: the run's messages in, in order; saturation, chattering and the failsafe
//! counted as they come, and the summary at the end (the axes' tracking figures are `axes`).

use std::collections::VecDeque;

use rig_contract::msg::{
    Actuation, AttitudeInternals, BatteryState, ImuSample, PlantState, PositionFix, PositionInternals, Reference,
    RotorCommand, state_flags,
};
use rig_contract::run_end::RunEnd;
use rig_contract::scenario::{PlantConfig, Scenario};
use rig_contract::sink::MessageSink;
use rig_contract::time::ns_to_s;

use crate::summary::{
    Chattering, DivergenceInfo, FailsafeSummary, RotorSaturation, SUMMARY_SCHEMA, Saturation, Summary,
};
use crate::{battery, estimation, segments, spill, step};

mod axes;

/// Rotor commands kept waiting for the plant's actuation record (65 s at 1 kHz).
const MAX_PENDING_COMMANDS: usize = 1 << 16;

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
    battery: Option<battery::BatteryBuilder>,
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
pub(crate) enum Source {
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
            battery: s.battery.as_ref().map(|b| battery::BatteryBuilder::new(b.period_ns(), s.timing().duration_ns)),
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
            battery: self.battery.as_ref().and_then(|b| b.finish(end.end_ns)),
            remote: None,
            failsafe: Some(self.failsafe.finish()),
            leftovers: None,
        }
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
    fn battery_state(&mut self, m: &BatteryState) {
        if let Some(b) = &mut self.battery {
            b.push(m);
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
    use rig_contract::msg::{Actuation, Header, RotorCommand};
    use rig_contract::run_end::RunEnd;
    use rig_contract::scenario::Scenario;
    use rig_contract::sink::MessageSink;

    use super::{Episode, SummaryBuilder, ZeroCrossings};

    #[test]
    fn episodes() {
        let mut e = Episode::default();
        for on in [true, true, false, true, true, true, false] {
            e.add(on, 10);
        }
        assert_eq!((e.total_ns, e.longest_ns), (50, 30));
    }

    #[test]
    fn zero_crossings_ignore_exact_zeros() {
        let mut z = ZeroCrossings::default();
        for s in [1.0, 0.0, -1.0, -2.0, 0.0, 0.0, 3.0, 3.0] {
            z.push(s);
        }
        assert_eq!(z.count, 2);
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
}
