//! Timing figures of a rig run, the way real-time engineers read them: wake latency in
//! cyclictest's sense (actual wake minus programmed release), period jitter, compute time,
//! deadline misses, input age, sensor-to-actuator latency, and every message lost.

use std::collections::BTreeMap;

use hdrhistogram::Histogram;
use rig_contract::msg::*;
use serde::{Deserialize, Serialize};

/// Below this many samples a p99.9 is not worth printing without a warning.
pub const MIN_SAMPLES_P999: u64 = 10_000;
/// Below this many samples a p99 is not worth printing without a warning.
pub const MIN_SAMPLES_P99: u64 = 1_000;

/// Percentiles of a distribution of nanosecond values, reported in microseconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Percentiles {
    pub count: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    /// Set when a percentile rests on too few samples to mean much.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub warning: Option<String>,
}

/// A histogram of nanoseconds, 1 ns to 100 s, 3 significant digits.
#[derive(Debug, Clone)]
pub struct NsHistogram(Histogram<u64>);

impl Default for NsHistogram {
    fn default() -> Self {
        Self(Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid bounds"))
    }
}

impl NsHistogram {
    pub fn record(&mut self, ns: u64) {
        self.0.saturating_record(ns.max(1));
    }
    /// Records `count` samples of `ns` (a histogram bucket of another tool).
    pub fn record_n(&mut self, ns: u64, count: u64) {
        self.0.saturating_record_n(ns.max(1), count);
    }
    /// Adds every sample of `other` (pooling blocks).
    pub fn add(&mut self, other: &NsHistogram) {
        // Same bounds and precision on both sides: the addition cannot fail.
        let _ = self.0.add(&other.0);
    }
    pub fn len(&self) -> u64 {
        self.0.len()
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
    /// Samples above `ns`.
    pub fn count_above(&self, ns: u64) -> u64 {
        if self.0.is_empty() {
            return 0;
        }
        self.0.len() - self.0.count_between(1, ns)
    }
    pub fn percentiles(&self) -> Percentiles {
        let h = &self.0;
        let n = h.len();
        let us = |q: f64| if n == 0 { 0.0 } else { h.value_at_quantile(q) as f64 / 1000.0 };
        let warning = if n == 0 {
            Some("no samples".to_string())
        } else if n < MIN_SAMPLES_P99 {
            Some(format!("only {n} samples: p99 and p99.9 are not meaningful"))
        } else if n < MIN_SAMPLES_P999 {
            Some(format!("only {n} samples: p99.9 is not meaningful"))
        } else {
            None
        };
        Percentiles {
            count: n,
            p50_us: us(0.5),
            p99_us: us(0.99),
            p999_us: us(0.999),
            max_us: if n == 0 { 0.0 } else { h.max() as f64 / 1000.0 },
            warning,
        }
    }
}

/// One process's timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct ProcessTiming {
    pub cycles: u64,
    /// Wake latency: actual wake minus programmed release.
    pub wake_latency: Percentiles,
    /// Cycles more than 1 ms late, catch-up cycles included (on a VM that tail is the host's). A
    /// loop that runs late catches up on its grid, so one 6 ms stall makes six such cycles.
    pub wakes_over_1ms: u64,
    /// Stalls: runs of consecutive cycles woken more than 1 ms late, counted once each (what
    /// cyclictest, which skips missed periods, counts).
    #[serde(default)]
    pub stalls_over_1ms: u64,
    /// Cycles released while the loop was still behind (after a stall): they did not sleep, so
    /// `wake_latency` leaves them out; `wakes_over_1ms` counts them.
    #[serde(default)]
    pub catch_up_cycles: u64,
    /// `|interval between wakes - period|`.
    pub period_jitter: Percentiles,
    pub compute: Percentiles,
    pub deadline_misses: u64,
    pub skipped: u64,
    /// Hybrid wake: cycles whose sleep woke past the spin margin.
    pub spin_overruns: u64,
    /// Age at wake of the main input (state for the loops, command for the plant).
    pub input_age: Percentiles,
    /// Inputs that arrived but were never used: `inputs_skipped_by_design + inputs_lost`.
    pub inputs_missed: u64,
    /// Of those, the ones the loop leaves by design: a loop slower than its input reads one in
    /// `inputs_per_cycle` (the position loop, one state in ten), so up to `inputs_per_cycle - 1`
    /// a cycle (absent in older summaries).
    #[serde(default)]
    pub inputs_skipped_by_design: u64,
    /// The rest: inputs a cycle should have read and did not, a newer one having come first (the
    /// loop woke late, or its input came early): a cycle that drained more than `inputs_per_cycle`
    /// lost one for each further `inputs_per_cycle` begun (absent in older summaries).
    #[serde(default)]
    pub inputs_lost: u64,
    /// Inputs arriving per cycle by design: the loop's period over its input's (1 when it runs at
    /// its input's rate; 0 in older summaries).
    #[serde(default)]
    pub inputs_per_cycle: u64,
    pub inputs_repeated: u64,
    /// From the once-a-second machine statistics.
    pub involuntary_switches: u64,
    pub cpu_time_s: f64,
    pub max_steal_share: f64,
    pub max_busy_share: f64,
    /// What `[noise]` injected into this loop.
    #[serde(default)]
    pub injected: InjectedFaults,
}

/// Faults injected into a loop's cycles, as its timing records say.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct InjectedFaults {
    pub dropped_cycles: u64,
    pub stale_cycles: u64,
    pub delayed_cycles: u64,
    /// Compute plus publication delay of the delayed cycles.
    pub delay: Percentiles,
}

impl InjectedFaults {
    pub fn any(&self) -> bool {
        self.dropped_cycles + self.stale_cycles + self.delayed_cycles > 0
    }
}

/// Timing of a whole run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TimingSummary {
    pub processes: BTreeMap<String, ProcessTiming>,
    /// Effect time of each command minus the stamp of the state it was computed from.
    pub sensor_to_actuator: Percentiles,
    /// Messages lost per topic (gaps in the producers' sequences seen by the recorder).
    pub messages_lost: BTreeMap<String, u64>,
    pub messages_lost_total: u64,
    /// Messages the recorder refused because they held a non-finite value, per topic.
    #[serde(default)]
    pub messages_rejected: BTreeMap<String, u64>,
    /// Real-time settings in effect per process, as each reported them.
    pub realtime_settings: BTreeMap<String, String>,
    /// Warnings the processes raised (refused settings and the like).
    pub warnings: Vec<String>,
    /// `rig run --live`: the live view's figures (`null` otherwise; absent in older summaries).
    #[serde(default)]
    pub live: Option<LiveSummary>,
    /// The attitude loop's commands as the rig sees them, whoever runs the loop (the rig's own
    /// process or an external one): what a loop written in another language costs (absent in
    /// older summaries).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub attitude_commands: Option<CommandTiming>,
}

/// The attitude loop's commands, timed on CLOCK_MONOTONIC against the states they answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct CommandTiming {
    /// Who ran the loop: `attitude-ctl` (the rig's) or `external: PROGRAM ARGS`.
    pub by: String,
    /// Each command's time stamp minus its source state's (the plant's stamp at publication):
    /// the loop's reaction from the state's appearance to its command, queueing and wake-up
    /// included (lockstep: the wall time of each answer).
    pub response: Percentiles,
    /// Commands with no usable stamp (0, or before their state's): not in `response`.
    pub unstamped: u64,
    /// Realtime: the loop's deadline counted from its release for the state (the state's stamp
    /// plus the loop's phase), us; `None` in lockstep, where nothing is late by construction.
    pub deadline_us: Option<f64>,
    /// Realtime: commands that took effect at the plant later than their release plus the
    /// deadline (the plant's own clock, so a loop's stamps cannot hide them).
    pub deadline_misses: u64,
}

/// What the live view (`rig run --live`) did. `offered = unwatched + dropped + sent`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct LiveSummary {
    /// The address it listened on (`127.0.0.1:8765`).
    pub address: String,
    /// Messages its queue holds.
    pub queue_capacity: u64,
    /// Clients that connected.
    pub clients_seen: u64,
    /// Clients it dropped: they stalled past its limit or sent what is not the protocol.
    #[serde(default)]
    pub clients_dropped: u64,
    /// Messages the recorder offered it (every message it logged).
    pub offered: u64,
    /// Left because no client was subscribed to their topic.
    pub unwatched: u64,
    /// Dropped because the queue was full.
    pub dropped: u64,
    /// Handed to the server for the subscribed clients.
    pub sent: u64,
    /// Copies of sent messages a slow client's full backlog could not take (lost for it alone).
    #[serde(default)]
    pub lagged: u64,
    /// Where its threads ran, as the kernel reported them (`2 threads, cores [0], SCHED_OTHER`).
    pub threads: String,
}

#[derive(Default)]
struct PerProcess {
    cycles: u64,
    wake: NsHistogram,
    jitter: NsHistogram,
    compute: NsHistogram,
    age: NsHistogram,
    last_wake: Option<u64>,
    period_ns: Option<u64>,
    in_stall: bool,
    stalls: u64,
    catch_up: u64,
    late_1ms: u64,
    misses: u64,
    skipped: u64,
    overruns: u64,
    missed: u64,
    /// Cycles by how many inputs they left unused: bounded by the input's queue.
    missed_per_cycle: BTreeMap<u32, u64>,
    repeated: u64,
    stats: Option<MachineStats>,
    max_steal: f64,
    max_busy: f64,
    dropped: u64,
    stale: u64,
    delayed: u64,
    injected: NsHistogram,
}

/// Counts gaps in one producer's sequence.
#[derive(Default, Debug, Clone, Copy)]
pub struct GapCounter {
    next: Option<u64>,
    pub lost: u64,
}

impl GapCounter {
    /// Returns how many were lost just before `seq`.
    pub fn see(&mut self, seq: u64) -> u64 {
        let lost = match self.next {
            Some(n) if seq > n => seq - n,
            _ => 0,
        };
        self.lost += lost;
        self.next = Some(seq + 1);
        lost
    }
}

/// Builds a [`TimingSummary`] from a run's messages.
#[derive(Default)]
pub struct TimingBuilder {
    processes: BTreeMap<u32, PerProcess>,
    latency: NsHistogram,
    gaps: BTreeMap<String, GapCounter>,
    settings: BTreeMap<String, String>,
    warnings: Vec<String>,
    /// Warnings past [`MAX_WARNINGS`]: counted, not kept (each is in the log's `run/events`).
    more_warnings: u64,
    commands: Option<CommandsSeen>,
}

/// The attitude loop's commands so far (see [`CommandTiming`]).
#[derive(Default)]
struct CommandsSeen {
    by: String,
    response: NsHistogram,
    unstamped: u64,
    /// Release offset plus deadline, ns (realtime).
    late_after_ns: Option<u64>,
    misses: u64,
}

/// Warnings a summary lists; a run raising more (a warning per stall, say) keeps memory flat.
pub const MAX_WARNINGS: usize = 100;

impl TimingBuilder {
    /// Tells the builder the period of a role's loop, for the jitter figure.
    pub fn set_period(&mut self, role: Role, period_ns: u64) {
        self.processes.entry(role as u32).or_default().period_ns = Some(period_ns);
    }

    /// Sees a sequence number on `topic`; returns how many were lost just before it.
    pub fn sequence(&mut self, topic: &str, seq: u64) -> u64 {
        if let Some(g) = self.gaps.get_mut(topic) {
            return g.see(seq);
        }
        self.gaps.entry(topic.to_string()).or_default().see(seq)
    }

    pub fn loop_timing(&mut self, m: &LoopTiming) {
        let p = self.processes.entry(m.role).or_default();
        p.cycles += 1;
        let late = m.wake_ns.saturating_sub(m.release_ns);
        // Wake latency in cyclictest's sense: only cycles that actually slept.
        if m.flags & timing_flags::CATCH_UP == 0 {
            p.wake.record(late);
        } else {
            p.catch_up += 1;
        }
        if late > 1_000_000 {
            p.late_1ms += 1;
        }
        if late > 1_000_000 && !p.in_stall {
            p.stalls += 1;
        }
        p.in_stall = late > 1_000_000;
        if let (Some(last), Some(period)) = (p.last_wake, p.period_ns) {
            p.jitter.record(m.wake_ns.saturating_sub(last).abs_diff(period));
        }
        p.last_wake = Some(m.wake_ns);
        if m.flags & timing_flags::SKIPPED == 0 {
            p.compute.record(m.compute_ns);
        }
        if m.input_age_ns[0] != u64::MAX {
            p.age.record(m.input_age_ns[0]);
        }
        p.misses = m.misses_total;
        p.skipped = m.skipped_total;
        if m.flags & timing_flags::SPIN_OVERRUN != 0 {
            p.overruns += 1;
        }
        let missed = m.inputs_missed[0].saturating_add(m.inputs_missed[1]);
        p.missed += u64::from(missed);
        if missed > 0 {
            *p.missed_per_cycle.entry(missed).or_default() += 1;
        }
        p.repeated += u64::from(m.inputs_repeated[0]);
        p.dropped += u64::from(m.flags & timing_flags::FAULT_DROPPED != 0);
        p.stale += u64::from(m.flags & timing_flags::FAULT_STALE != 0);
        if m.flags & timing_flags::FAULT_DELAYED != 0 {
            p.delayed += 1;
            p.injected.record(m.injected_compute_ns + m.injected_publication_ns);
        }
    }

    pub fn machine_stats(&mut self, m: &MachineStats) {
        let p = self.processes.entry(m.role).or_default();
        p.max_steal = p.max_steal.max(m.steal_share);
        p.max_busy = p.max_busy.max(m.busy_share);
        p.stats = Some(*m);
    }

    pub fn actuation(&mut self, m: &Actuation) {
        if m.effect_step != u64::MAX {
            self.latency.record(m.latency_ns);
            if let Some(c) = &mut self.commands
                && c.late_after_ns.is_some_and(|d| m.latency_ns > d)
            {
                c.misses += 1;
            }
        }
    }

    /// Times the attitude loop's commands from now on: `by` names who runs it; `late_after_ns`
    /// (realtime) is the loop's phase plus its deadline, past which a command taking effect
    /// after its state is a deadline miss.
    pub fn time_commands(&mut self, by: &str, late_after_ns: Option<u64>) {
        self.commands = Some(CommandsSeen { by: by.to_string(), late_after_ns, ..Default::default() });
    }

    pub fn rotor_command(&mut self, m: &RotorCommand) {
        let Some(c) = &mut self.commands else { return };
        let (made, state) = (m.header.mono_time_ns, m.source_state_mono_time_ns);
        if made > 0 && state > 0 && made >= state {
            c.response.record(made - state);
        } else {
            c.unstamped += 1;
        }
    }

    pub fn run_event(&mut self, m: &RunEvent) {
        let role = Role::from_u32(m.role).map_or("?", Role::name);
        match m.kind {
            event_kind::REALTIME_SETTINGS => {
                self.settings.insert(role.to_string(), m.text().to_string());
            }
            _ if m.level >= 2 && self.warnings.len() < MAX_WARNINGS => {
                self.warnings.push(format!("{role}: {}", m.text()))
            }
            _ if m.level >= 2 => self.more_warnings += 1,
            _ => {}
        }
    }

    /// Inputs arriving per cycle of `role`'s loop by design: the loops read the plant's states,
    /// the plant the attitude loop's commands; 1 when a period is unknown or the loop is faster.
    fn inputs_per_cycle(&self, role: u32) -> u64 {
        let period = |r: Role| self.processes.get(&(r as u32)).and_then(|p| p.period_ns);
        let (own, input) = match Role::from_u32(role) {
            Some(r @ (Role::Attitude | Role::Position)) => (period(r), period(Role::Plant)),
            Some(Role::Plant) => (period(Role::Plant), period(Role::Attitude)),
            _ => (None, None),
        };
        match (own, input) {
            (Some(own), Some(input)) if input > 0 => (own / input).max(1),
            _ => 1,
        }
    }

    pub fn finish(&self) -> TimingSummary {
        let processes = self
            .processes
            .iter()
            .filter(|(_, p)| p.cycles > 0 || p.stats.is_some())
            .map(|(role, p)| {
                let name = Role::from_u32(*role).map_or("?", Role::name);
                let per_cycle = self.inputs_per_cycle(*role);
                // A cycle that drained `n + 1` inputs spans `ceil((n + 1) / per_cycle)` of its
                // input's grids: it should have read one of each, and read one.
                let lost: u64 = p
                    .missed_per_cycle
                    .iter()
                    .map(|(&n, &cycles)| (u64::from(n) + 1).div_ceil(per_cycle).saturating_sub(1) * cycles)
                    .sum();
                let by_design = p.missed - lost;
                let t = ProcessTiming {
                    cycles: p.cycles,
                    wake_latency: p.wake.percentiles(),
                    wakes_over_1ms: p.late_1ms,
                    stalls_over_1ms: p.stalls,
                    catch_up_cycles: p.catch_up,
                    period_jitter: p.jitter.percentiles(),
                    compute: p.compute.percentiles(),
                    deadline_misses: p.misses,
                    skipped: p.skipped,
                    spin_overruns: p.overruns,
                    input_age: p.age.percentiles(),
                    inputs_missed: p.missed,
                    inputs_skipped_by_design: by_design,
                    inputs_lost: lost,
                    inputs_per_cycle: per_cycle,
                    inputs_repeated: p.repeated,
                    involuntary_switches: p.stats.map_or(0, |s| s.involuntary_switches),
                    cpu_time_s: p.stats.map_or(0.0, |s| s.cpu_time_ns as f64 * 1e-9),
                    max_steal_share: p.max_steal,
                    max_busy_share: p.max_busy,
                    injected: InjectedFaults {
                        dropped_cycles: p.dropped,
                        stale_cycles: p.stale,
                        delayed_cycles: p.delayed,
                        delay: p.injected.percentiles(),
                    },
                };
                (name.to_string(), t)
            })
            .collect();
        let messages_lost: BTreeMap<String, u64> = self.gaps.iter().map(|(k, g)| (k.clone(), g.lost)).collect();
        TimingSummary {
            processes,
            sensor_to_actuator: self.latency.percentiles(),
            messages_lost_total: messages_lost.values().sum(),
            messages_lost,
            messages_rejected: BTreeMap::new(),
            realtime_settings: self.settings.clone(),
            warnings: {
                let mut w = self.warnings.clone();
                if self.more_warnings > 0 {
                    w.push(format!(
                        "... and {} more warnings (every one is in the log's run/events)",
                        self.more_warnings
                    ));
                }
                w
            },
            live: None,
            attitude_commands: self.commands.as_ref().map(|c| CommandTiming {
                by: c.by.clone(),
                response: c.response.percentiles(),
                unstamped: c.unstamped,
                deadline_us: c.late_after_ns.map(|d| d as f64 * 1e-3),
                deadline_misses: c.misses,
            }),
        }
    }
}

/// The timing builder takes a run's messages as any sink does (the recorder and the report tee it
/// with the summary); the summary takes what it needs of the same messages.
impl rig_contract::sink::MessageSink for TimingBuilder {
    fn loop_timing(&mut self, m: &LoopTiming) {
        TimingBuilder::loop_timing(self, m);
    }
    fn machine_stats(&mut self, m: &MachineStats) {
        TimingBuilder::machine_stats(self, m);
    }
    fn actuation(&mut self, m: &Actuation) {
        TimingBuilder::actuation(self, m);
    }
    fn rotor_command(&mut self, m: &RotorCommand) {
        TimingBuilder::rotor_command(self, m);
    }
    fn run_event(&mut self, m: &RunEvent) {
        TimingBuilder::run_event(self, m);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warnings_are_bounded_and_the_rest_counted() {
        let mut b = TimingBuilder::default();
        for i in 0..MAX_WARNINGS + 250 {
            b.run_event(&RunEvent::new(Header::default(), Role::Plant, event_kind::WARNING, 2, &format!("stall {i}")));
        }
        let w = b.finish().warnings;
        assert_eq!(w.len(), MAX_WARNINGS + 1);
        assert_eq!(w[0], "plant: stall 0");
        assert!(w[MAX_WARNINGS].contains("250 more warnings"), "{}", w[MAX_WARNINGS]);
    }

    #[test]
    fn gaps_are_counted() {
        let mut g = GapCounter::default();
        for s in [0, 1, 2, 5, 6, 9] {
            g.see(s);
        }
        assert_eq!(g.lost, 4);
    }

    #[test]
    fn percentiles_and_warnings() {
        let mut h = NsHistogram::default();
        for i in 1..=100u64 {
            h.record(i * 1000);
        }
        let p = h.percentiles();
        assert_eq!(p.count, 100);
        assert!((p.p50_us - 50.0).abs() < 0.1 && (p.max_us - 100.0).abs() < 0.1, "{p:?}");
        assert!(p.warning.unwrap().contains("only 100 samples"));
        assert_eq!(h.count_above(90_000), 10);
    }

    #[test]
    fn buckets_and_pooled_histograms_count_every_sample() {
        let (mut a, mut b) = (NsHistogram::default(), NsHistogram::default());
        a.record_n(10_000, 90);
        b.record_n(2_000_000, 10);
        a.add(&b);
        let p = a.percentiles();
        assert_eq!((p.count, a.count_above(1_000_000)), (100, 10));
        assert!((p.p50_us - 10.0).abs() < 0.1 && (p.max_us - 2000.0).abs() < 2.0, "{p:?}");
    }

    #[test]
    fn a_decimating_loop_skips_inputs_by_design_and_loses_only_the_rest() {
        // GIVEN states at 1 kHz, the position loop at 100 Hz and the attitude loop at 1 kHz.
        let mut b = TimingBuilder::default();
        b.set_period(Role::Plant, 1_000_000);
        b.set_period(Role::Attitude, 1_000_000);
        b.set_period(Role::Position, 10_000_000);
        let cycle = |role: Role, missed: u32| LoopTiming {
            role: role as u32,
            inputs_missed: [missed, 0],
            inputs_repeated: [u32::from(missed == 0), 0],
            ..Default::default()
        };
        // WHEN the position loop drains ten states a cycle for 1000 cycles, one cycle takes
        // twenty (it woke late: one state it should have read was overwritten) and the next none;
        for _ in 0..1000 {
            b.loop_timing(&cycle(Role::Position, 9));
        }
        b.loop_timing(&cycle(Role::Position, 19));
        b.loop_timing(&cycle(Role::Position, 0));
        // and the attitude loop, at its input's rate, leaves two states unread in one cycle.
        b.loop_timing(&cycle(Role::Attitude, 0));
        b.loop_timing(&cycle(Role::Attitude, 2));
        let t = b.finish();
        // THEN the position loop skipped nine in ten by design and lost the one state of the
        // late cycle's first period.
        let p = &t.processes["position-ctl"];
        assert_eq!((p.inputs_missed, p.inputs_skipped_by_design, p.inputs_lost), (9019, 9018, 1));
        assert_eq!((p.inputs_per_cycle, p.inputs_repeated), (10, 1));
        let a = &t.processes["attitude-ctl"];
        assert_eq!((a.inputs_missed, a.inputs_skipped_by_design, a.inputs_lost, a.inputs_per_cycle), (2, 0, 2, 1));
    }

    #[test]
    fn wake_latency_and_jitter_from_timing_records() {
        let mut b = TimingBuilder::default();
        b.set_period(Role::Attitude, 1_000_000);
        for n in 0..2000u64 {
            let release = n * 1_000_000;
            let late = if n % 100 == 0 { 2_000_000 } else { 50_000 };
            b.loop_timing(&LoopTiming {
                role: Role::Attitude as u32,
                release_ns: release,
                wake_ns: release + late,
                compute_ns: 10_000,
                input_age_ns: [5_000, 0],
                ..Default::default()
            });
        }
        let t = b.finish();
        let a = &t.processes["attitude-ctl"];
        assert_eq!(a.cycles, 2000);
        assert_eq!(a.wakes_over_1ms, 20);
        assert_eq!(a.stalls_over_1ms, 20);
        assert!((a.wake_latency.p50_us - 50.0).abs() < 0.1);
        assert!(a.period_jitter.max_us > 1900.0);
    }
}
