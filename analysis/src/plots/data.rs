//! The series the plots draw, taken from a run's messages in bounded memory.

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use rig_contract::msg::*;
use rig_contract::sink::MessageSink;
use rig_contract::topic;
use rig_recorder::read::Logged;

use super::draw::{Line, Mark, Stroke};
use super::spectrum::RATE_SAMPLES;

pub(super) fn t(h: &Header) -> f64 {
    h.sim_time_ns as f64 * 1e-9
}

/// Buckets a series against time keeps at most (two points each, its lowest and its highest): a
/// plot is 1200 pixels wide and a series never has fewer than half this many buckets once it has
/// that many samples, so every pixel column holds at least one whole bucket.
pub(super) const MAX_BUCKETS: usize = 4096;
/// Points the phase portrait keeps at most (thinned evenly in samples: see [`Strided`]).
pub(super) const MAX_POINTS: usize = 20_000;
/// Samples kept for a spectrum: it averages segments of the last 2^16 (see [`super::spectrum::spectrum`]).
pub(super) const SPECTRUM_SAMPLES: usize = 1 << 16;
/// Saturation stretches kept for shading; past this, neighbours merge (the gap between is shaded).
pub(super) const MAX_SHADES: usize = 10_000;

/// A series against time in bounded memory, as its envelope: the samples fall into buckets of
/// `width` consecutive samples (a power of two), and each bucket keeps its lowest and its highest
/// sample (the first of equals), in time order. Past [`MAX_BUCKETS`], neighbouring buckets merge
/// and the width doubles. Every kept point is a sample as it was (its time, its value), and
/// every extreme survives at the plot's resolution: chattering draws as the band it spans, a
/// spike as tall as it was, however long the flight (thinning by taking every k-th sample
/// drew an aliased few; decision 0037).
#[derive(Clone, Debug)]
pub(crate) struct Thinned {
    /// Two per bucket (lowest and highest, earlier first; one sample twice when they are one);
    /// the last two are the open bucket's.
    pub(super) points: Vec<(f64, f64)>,
    /// Samples per bucket.
    pub(super) width: u64,
    /// Samples in the open bucket (0: none open).
    filled: u64,
    /// The first and the latest sample: where the line starts and ends (a bucket keeps them
    /// only when they are its extremes).
    first: Option<(f64, f64)>,
    last: Option<(f64, f64)>,
}

impl Default for Thinned {
    fn default() -> Self {
        Self { points: Vec::new(), width: 1, filled: 0, first: None, last: None }
    }
}

/// The lowest and the highest of `points` (in time order; the earliest of equals), skipping
/// NaNs; the first point twice when all are NaN (a gap in the line).
fn extremes(points: &[(f64, f64)]) -> [(f64, f64); 2] {
    let mut low: Option<(f64, f64)> = None;
    let mut high: Option<(f64, f64)> = None;
    for p in points.iter().filter(|p| !p.1.is_nan()) {
        if low.is_none_or(|l| p.1 < l.1) {
            low = Some(*p);
        }
        if high.is_none_or(|h| p.1 > h.1) {
            high = Some(*p);
        }
    }
    match (low, high) {
        (Some(l), Some(h)) if l.0 <= h.0 => [l, h],
        (Some(l), Some(h)) => [h, l],
        _ => [points[0], points[0]],
    }
}

impl Thinned {
    pub(crate) fn push(&mut self, x: f64, y: f64) {
        let p = (x, y);
        if self.filled == 0 {
            if self.points.len() == 2 * MAX_BUCKETS {
                self.merge_neighbours();
            }
            if self.points.len() == self.points.capacity() {
                // Grown as a `Vec` does but never past its bound (no doubling into unused room).
                let more = self.points.len().max(64).min(2 * MAX_BUCKETS - self.points.len());
                self.points.reserve_exact(more);
            }
            self.points.extend([p, p]);
        } else {
            let n = self.points.len();
            let [a, b] = extremes(&[self.points[n - 2], self.points[n - 1], p]);
            self.points[n - 2] = a;
            self.points[n - 1] = b;
        }
        self.first.get_or_insert(p);
        self.last = Some(p);
        self.filled += 1;
        if self.filled == self.width {
            self.filled = 0;
        }
    }

    /// Each pair of neighbouring buckets becomes one of twice the width.
    fn merge_neighbours(&mut self) {
        // In place: bucket i is written at 2i, after its four points at 4i were read.
        let buckets = self.points.len() / 4;
        for i in 0..buckets {
            let [low_or_high, other] = extremes(&self.points[4 * i..4 * i + 4]);
            self.points[2 * i] = low_or_high;
            self.points[2 * i + 1] = other;
        }
        self.points.truncate(2 * buckets);
        self.width *= 2;
    }

    pub(super) fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The points drawn: the envelope from the first sample to the latest.
    pub(super) fn drawn(&self) -> Vec<(f64, f64)> {
        let mut out = Vec::with_capacity(self.points.len() + 2);
        out.extend(self.first.filter(|f| self.points.first() != Some(f)));
        out.extend_from_slice(&self.points);
        out.extend(self.last.filter(|l| self.points.last() != Some(l)));
        out
    }

    pub(super) fn line(&self, label: impl Into<String>, color: RGBColor, stroke: Stroke) -> Line {
        Line { label: label.into(), points: self.drawn(), color, stroke }
    }

    pub(super) fn span(&self) -> Option<(f64, f64)> {
        Some((self.first?.0, self.last?.0))
    }
}

/// A series whose order is its meaning (the phase portrait's path): every sample until
/// [`MAX_POINTS`], then every second point of those and every 2^k-th sample from then on, so
/// the points stay evenly spaced in samples.
#[derive(Clone, Debug, Default)]
pub(crate) struct Strided {
    pub(super) points: Vec<(f64, f64)>,
    pub(super) stride: u64,
    pub(super) seen: u64,
}

impl Strided {
    pub(crate) fn push(&mut self, x: f64, y: f64) {
        let stride = self.stride.max(1);
        if self.seen.is_multiple_of(stride) {
            if self.points.len() >= MAX_POINTS {
                let mut i = 0usize;
                self.points.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
                self.stride = stride * 2;
                if self.seen.is_multiple_of(self.stride) {
                    self.keep((x, y));
                }
            } else {
                self.stride = stride;
                self.keep((x, y));
            }
        }
        self.seen += 1;
    }

    /// Appends a kept point, growing as a `Vec` does but never past [`MAX_POINTS`]: a doubling
    /// from 16,384 would hold 32,768 points' room, 200 kB a series, that is never used.
    fn keep(&mut self, p: (f64, f64)) {
        if self.points.len() == self.points.capacity() {
            let room = MAX_POINTS.saturating_sub(self.points.len()).max(1);
            let more = self.points.len().max(64).min(room);
            self.points.reserve_exact(more);
        }
        self.points.push(p);
    }
}

/// The last [`SPECTRUM_SAMPLES`] values of a series.
#[derive(Default)]
pub(super) struct Tail(pub(super) std::collections::VecDeque<f64>);

impl Tail {
    pub(super) fn push(&mut self, v: f64) {
        if self.0.len() == SPECTRUM_SAMPLES {
            self.0.pop_front();
        }
        self.0.push_back(v);
    }
}

/// Counts on the log-spaced bins of [`super::timing::log_histogram`] (1 us to 100 ms).
#[derive(Clone)]
pub(super) struct LogBins(pub(super) [u64; 51]);

impl Default for LogBins {
    fn default() -> Self {
        Self([0; 51])
    }
}

impl LogBins {
    pub(super) fn edge(i: usize) -> f64 {
        10f64.powf(i as f64 / 10.0)
    }
    pub(super) fn add(&mut self, ns: u64) {
        let us = (ns as f64 / 1000.0).max(1.0);
        let i = (0..self.0.len()).find(|&i| Self::edge(i) >= us).unwrap_or(self.0.len() - 1);
        self.0[i] += 1;
    }
}

/// One loop's timing, binned.
#[derive(Default)]
pub(super) struct TimingBins {
    pub(super) wake: LogBins,
    pub(super) compute: LogBins,
    pub(super) cycles: u64,
}

/// The series the plots draw, taken from a log in one pass in bounded memory (neither the raw
/// messages nor the decoded ones are kept).
#[derive(Default)]
pub struct PlotData {
    pub(super) position: [Thinned; 3],
    pub(super) position_ref: [Thinned; 3],
    pub(super) euler: [Thinned; 3],
    pub(super) euler_ref: [Thinned; 3],
    pub(super) rotors: [Thinned; 4],
    pub(super) rotors_spin: bool,
    pub(super) shade: Vec<(f64, f64)>,
    pub(super) shade_from: Option<f64>,
    pub(super) last_command_s: Option<f64>,
    pub(super) phase: Strided,
    pub(super) attitude_samples: u64,
    pub(super) attitude_times: Vec<u64>,
    pub(super) spectra: [Tail; 3],
    /// Scenario events (faults, gusts, controller changes), failsafe actions and a divergence.
    pub(super) marks: Vec<Mark>,
    /// Estimate minus truth (attitude in mrad, position in mm), paired by sequence number.
    pub(super) estimation_attitude: [Thinned; 3],
    pub(super) estimation_position: [Thinned; 3],
    /// Recent states and estimates not yet paired (the recorder may log either first).
    pub(super) unpaired_truth: std::collections::VecDeque<(u64, [f64; 3], [f64; 3])>,
    pub(super) unpaired_estimates: std::collections::VecDeque<(u64, f64, [f64; 3], [f64; 3])>,
    pub(super) timings: [TimingBins; 3],
    pub(super) sensor_to_actuator: Thinned,
}

/// Unpaired states or estimates kept at most (a pair is logged a few ms apart).
pub(super) const PAIRING_WINDOW: usize = 4096;
pub(super) const TIMED_ROLES: [Role; 3] = [Role::Attitude, Role::Plant, Role::Position];

impl PlotData {
    /// Takes what the plots need from `messages`. A logged message that does not decode is an
    /// error.
    pub fn from_messages(messages: impl Iterator<Item = Logged>) -> Result<Self> {
        let mut d = PlotData::default();
        let stats = format!("/{}/", topic::STATS.base());
        for m in messages {
            // Not drawn: not decoded.
            let unused = topic::POSITION_INTERNALS.matches(&m.topic)
                || topic::IMU.matches(&m.topic)
                || topic::POSITION_FIX.matches(&m.topic)
                || m.topic.starts_with(&stats);
            if !unused {
                rig_recorder::encode::deliver(&m, &mut d).map_err(|e| anyhow!(e))?;
            }
        }
        Ok(d)
    }

    /// Leaves the spectrum out: a log thinned below the loop's rate has none worth drawing.
    pub fn drop_spectrum(&mut self) {
        self.spectra = Default::default();
    }

    pub(super) fn state(&mut self, s: &PlantState) {
        for i in 0..3 {
            self.position[i].push(t(&s.header), s.position_m[i]);
            self.euler[i].push(t(&s.header), s.euler_rad[i]);
        }
        let seq = s.header.seq;
        if let Some(k) = self.unpaired_estimates.iter().rposition(|e| e.0 == seq) {
            let (_, at, p, e) = self.unpaired_estimates.remove(k).unwrap_or_default();
            self.pair(at, (p, e), (s.position_m, s.euler_rad));
        } else {
            if self.unpaired_truth.len() == PAIRING_WINDOW {
                self.unpaired_truth.pop_front();
            }
            self.unpaired_truth.push_back((seq, s.position_m, s.euler_rad));
        }
    }

    /// The run's time span (s), which every time plot's panels share.
    pub(super) fn time_range(&self) -> Option<(f64, f64)> {
        let spans = self.position.iter().chain(&self.euler).chain(&self.rotors).filter_map(Thinned::span);
        spans.reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))
    }

    pub(super) fn has_estimates(&self) -> bool {
        !self.estimation_attitude[0].is_empty()
    }

    pub(super) fn estimate(&mut self, e: &PlantState) {
        let seq = e.header.seq;
        if let Some(k) = self.unpaired_truth.iter().rposition(|s| s.0 == seq) {
            let (_, p, eu) = self.unpaired_truth.remove(k).unwrap_or_default();
            self.pair(t(&e.header), (e.position_m, e.euler_rad), (p, eu));
        } else {
            if self.unpaired_estimates.len() == PAIRING_WINDOW {
                self.unpaired_estimates.pop_front();
            }
            self.unpaired_estimates.push_back((seq, t(&e.header), e.position_m, e.euler_rad));
        }
    }

    pub(super) fn pair(&mut self, at: f64, estimate: ([f64; 3], [f64; 3]), truth: ([f64; 3], [f64; 3])) {
        for i in 0..3 {
            self.estimation_attitude[i].push(at, 1e3 * rig_contract::angle::wrap(estimate.1[i] - truth.1[i]));
            self.estimation_position[i].push(at, 1e3 * (estimate.0[i] - truth.0[i]));
        }
    }

    pub(super) fn command(&mut self, c: &RotorCommand) {
        let at = t(&c.header);
        for i in 0..4 {
            self.rotors[i].push(at, c.rotor_rpm[i]);
        }
        self.rotors_spin |= c.rotor_rpm.iter().any(|r| *r != 0.0);
        self.spectra[0].push(c.rotor_rpm[0]);
        // Shade the stretches where any rotor sat at a bound.
        match (c.saturated_mask != 0, self.shade_from) {
            (true, None) => self.shade_from = Some(at),
            (false, Some(s)) => {
                self.push_shade(s, at);
                self.shade_from = None;
            }
            _ => {}
        }
        self.last_command_s = Some(at);
    }

    pub(super) fn push_shade(&mut self, from: f64, to: f64) {
        if self.shade.len() >= MAX_SHADES {
            let merged: Vec<(f64, f64)> = self.shade.chunks(2).map(|c| (c[0].0, c[c.len() - 1].1)).collect();
            self.shade = merged;
        }
        self.shade.push((from, to));
    }

    pub(super) fn attitude(&mut self, a: &AttitudeInternals) {
        self.phase.push(a.pitch.e, a.pitch.e_dot);
        if self.attitude_times.len() < RATE_SAMPLES {
            self.attitude_times.push(a.header.sim_time_ns);
        }
        self.attitude_samples += 1;
        self.spectra[1].push(a.pitch.u);
        self.spectra[2].push(a.pitch.s);
    }
}

/// The plots take what they draw of a run's messages.
impl MessageSink for PlotData {
    fn plant_state(&mut self, s: &PlantState) {
        self.state(s);
    }
    fn estimated_state(&mut self, e: &PlantState) {
        self.estimate(e);
    }
    fn reference(&mut self, r: &Reference) {
        for i in 0..3 {
            self.position_ref[i].push(t(&r.header), r.position_m[i]);
        }
    }
    fn rotor_command(&mut self, c: &RotorCommand) {
        self.command(c);
    }
    fn attitude_internals(&mut self, a: &AttitudeInternals) {
        self.attitude(a);
    }
    fn attitude_setpoint(&mut self, sp: &AttitudeSetpoint) {
        for i in 0..3 {
            self.euler_ref[i].push(t(&sp.header), sp.euler_ref_rad[i]);
        }
    }
    fn actuation(&mut self, a: &Actuation) {
        if a.effect_step != u64::MAX {
            self.sensor_to_actuator.push(t(&a.header), a.latency_ns as f64 / 1000.0);
        }
    }
    fn run_event(&mut self, e: &RunEvent) {
        use event_kind::*;
        if [SCENARIO_EVENT, FAILSAFE, WATCHDOG, DIVERGED].contains(&e.kind) {
            self.marks.push(Mark { at_s: t(&e.header), text: e.text().to_string() });
        }
    }
    fn loop_timing(&mut self, c: &LoopTiming) {
        let Some(i) = TIMED_ROLES.iter().position(|r| *r as u32 == c.role) else { return };
        let b = &mut self.timings[i];
        b.cycles += 1;
        if c.flags & timing_flags::CATCH_UP == 0 {
            b.wake.add(c.wake_latency_ns);
        }
        if c.flags & timing_flags::SKIPPED == 0 {
            b.compute.add(c.compute_ns);
        }
    }
}
