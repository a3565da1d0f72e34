//! Step responses against the reference, the way the control texts and the thesis read them.
//!
//! Each change of an axis's reference opens a window that runs to the axis's next change or the
//! end of the run; the response to that step is measured in its window only. Rise is 10 % to 90 %
//! of the way from the value at the step to the reference; overshoot is the peak beyond the
//! reference in the step's direction, % of the step size; the axis has settled when it stays
//! within [`SETTLING_BAND`] of the step around the reference through the window's final stretch
//! (its last [`FINAL_WINDOW`]). An axis that ends steady elsewhere settles off the reference, by
//! its final error; one still moving at the end has not settled by the end.

use rig_contract::time::ns_to_s;
use serde::{Deserialize, Serialize};

use crate::builder::Source;
use crate::{FINAL_WINDOW, SETTLING_BAND, SummaryBuilder};

/// An axis whose reference changes more often than this is tracking a moving reference (a curve,
/// a ramp), not answering steps: it gets no step figures.
pub const MAX_STEPS: usize = 20;

/// A reference step smaller than this (in the axis's unit) asks nothing of the axis.
const MIN_STEP: f64 = 1e-6;

/// How a step's window ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Settling {
    /// Inside the band around the reference through the window's final stretch.
    Settled,
    /// Steady (its final stretch spans less than the band) but outside the band around the
    /// reference: it settles off the reference by `final_error`.
    OffReference,
    /// Still moving when the window (the run, or the axis's next step) ended.
    NotSettled,
}

impl Settling {
    /// The words the text summary uses.
    pub fn words(self) -> &'static str {
        match self {
            Self::Settled => "settled",
            Self::OffReference => "settles off the reference",
            Self::NotSettled => "not settled by the end",
        }
    }
}

/// The response of one axis to one step of its reference, in the window from that step to the
/// axis's next step or the end of the run. Values in the axis's unit (m or rad).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepResponse {
    /// When the reference stepped, s.
    pub at_s: f64,
    /// End of the window: the axis's next step or the end of the run, s.
    pub until_s: f64,
    /// The value when the reference stepped.
    pub from: f64,
    /// The reference it stepped to.
    pub reference: f64,
    /// Mean of the last 10 % of the window.
    pub final_value: f64,
    /// `reference - final_value`.
    pub final_error: f64,
    /// 10 % to 90 % of the way from `from` to `reference`, s; `None` if it never got to 90 %.
    pub rise_time_s: Option<f64>,
    /// Peak beyond the reference in the direction of the step, % of the step size (0: it never
    /// passed the reference).
    pub overshoot_pct: f64,
    /// The final-value reading: peak beyond the window's final value, % of the step size.
    pub overshoot_vs_final_value_pct: f64,
    /// From the step until the axis stays within 2 % of the step size around the reference, s;
    /// `None` unless `settling` is `settled`.
    pub settling_time_s: Option<f64>,
    pub settling: Settling,
}

/// Where an axis's reference changed: the sample's index among the axis's tracked samples, its
/// time, the value there and the new reference.
#[derive(Clone, Copy)]
struct Change {
    index: usize,
    t: u64,
    y: f64,
    r: f64,
}

/// What the first walk learns of an axis.
#[derive(Default)]
struct Changes {
    n: usize,
    /// The first sample (a step when its reference is not the value), then each change, up to
    /// `MAX_STEPS + 1`.
    at: Vec<Change>,
    /// Every change of the reference, counted past the ones kept.
    count: usize,
    last_r: Option<f64>,
}

/// What the second walk accumulates of one window.
#[derive(Clone, Copy)]
struct Window {
    change: Change,
    end: usize,
    end_t: u64,
    tail_from: usize,
    t10: Option<u64>,
    t90: Option<u64>,
    /// Time of the first sample after the last one outside the band around the reference, and
    /// that last one's index.
    inside_since: Option<u64>,
    last_outside: usize,
    peak_past_reference: f64,
    peak: f64,
    tail_sum: f64,
    tail_min: f64,
    tail_max: f64,
}

/// Per axis of `srcs`: how many times its reference changed, and its step responses (none when
/// it changed more than [`MAX_STEPS`] times). `end_ns`: the run's end, where the last window closes.
pub(crate) fn responses(b: &SummaryBuilder, srcs: &[Source], end_ns: u64) -> Vec<(usize, Vec<StepResponse>)> {
    let k = srcs.len();
    let mut changes: Vec<Changes> = (0..k).map(|_| Changes::default()).collect();
    // Walk 1: where each axis's reference changed.
    b.walk(srcs, |a, t, y, r| {
        let c = &mut changes[a];
        match c.last_r {
            None => c.at.push(Change { index: c.n, t, y, r }),
            Some(prev) if prev != r => {
                c.count += 1;
                if c.at.len() <= MAX_STEPS + 1 {
                    c.at.push(Change { index: c.n, t, y, r });
                }
            }
            Some(_) => {}
        }
        c.last_r = Some(r);
        c.n += 1;
    });
    // The windows of the axes answering steps: each change up to the next one or the end.
    let mut windows: Vec<Vec<Window>> = changes
        .iter()
        .map(|c| {
            if c.count > MAX_STEPS {
                return vec![];
            }
            (0..c.at.len())
                .map(|w| {
                    let change = c.at[w];
                    let (end, end_t) = c.at.get(w + 1).map_or((c.n, end_ns), |next| (next.index, next.t));
                    let len = end - change.index;
                    let tail = ((len as f64 * FINAL_WINDOW).ceil() as usize).clamp(1, len.max(1));
                    Window {
                        change,
                        end,
                        end_t,
                        tail_from: end - tail,
                        t10: None,
                        t90: None,
                        inside_since: None,
                        last_outside: 0,
                        peak_past_reference: 0.0,
                        peak: f64::NEG_INFINITY,
                        tail_sum: 0.0,
                        tail_min: f64::INFINITY,
                        tail_max: f64::NEG_INFINITY,
                    }
                })
                .collect()
        })
        .collect();
    // Walk 2: each window's figures.
    let mut index = vec![0usize; k];
    let mut current = vec![0usize; k];
    b.walk(srcs, |a, t, y, _| {
        let i = index[a];
        index[a] += 1;
        let ws = &mut windows[a];
        while current[a] + 1 < ws.len() && ws[current[a] + 1].change.index <= i {
            current[a] += 1;
        }
        let Some(w) = ws.get_mut(current[a]) else { return };
        let (y0, r) = (w.change.y, w.change.r);
        let size = r - y0;
        if size.abs() < MIN_STEP {
            return;
        }
        let progress = (y - y0) / size;
        if w.t10.is_none() && progress >= 0.1 {
            w.t10 = Some(t);
        }
        if w.t90.is_none() && progress >= 0.9 {
            w.t90 = Some(t);
        }
        if (y - r).abs() > SETTLING_BAND * size.abs() {
            (w.last_outside, w.inside_since) = (i, None);
        } else if w.inside_since.is_none() {
            w.inside_since = Some(t);
        }
        let dir = size.signum();
        w.peak_past_reference = w.peak_past_reference.max((y - r) * dir);
        w.peak = w.peak.max(y * dir);
        if i >= w.tail_from {
            w.tail_sum += y;
            w.tail_min = w.tail_min.min(y);
            w.tail_max = w.tail_max.max(y);
        }
    });
    changes
        .iter()
        .zip(windows)
        .map(|(c, ws)| {
            let steps = ws
                .iter()
                .filter(|w| (w.change.r - w.change.y).abs() >= MIN_STEP && w.end - w.change.index >= 2)
                .map(figures)
                .collect();
            (c.count, steps)
        })
        .collect()
}

/// The figures of one window walked.
fn figures(w: &Window) -> StepResponse {
    let Change { t: t0, y: y0, r, .. } = w.change;
    let size = r - y0;
    let (dir, band) = (size.signum(), SETTLING_BAND * size.abs());
    let final_value = w.tail_sum / (w.end - w.tail_from) as f64;
    let settling = if w.last_outside < w.tail_from {
        Settling::Settled
    } else if w.tail_max - w.tail_min <= band {
        Settling::OffReference
    } else {
        Settling::NotSettled
    };
    StepResponse {
        at_s: ns_to_s(t0),
        until_s: ns_to_s(w.end_t),
        from: y0,
        reference: r,
        final_value,
        final_error: r - final_value,
        rise_time_s: w.t10.zip(w.t90).map(|(a, b)| ns_to_s(b - a)),
        overshoot_pct: 100.0 * w.peak_past_reference / size.abs(),
        overshoot_vs_final_value_pct: 100.0 * (w.peak - final_value * dir).max(0.0) / size.abs(),
        settling_time_s: match settling {
            Settling::Settled => w.inside_since.map(|t| ns_to_s(t - t0)),
            _ => None,
        },
        settling,
    }
}

#[cfg(test)]
mod tests {
    use rig_contract::msg::{Header, PlantState, Reference};
    use rig_contract::run_end::RunEnd;
    use rig_contract::scenario::Scenario;
    use rig_contract::sink::MessageSink;

    use super::*;
    use crate::{AxisMetrics, Summary};

    /// Sample period of the synthetic runs, s.
    const DT: f64 = 1e-3;

    /// A single-axis (pitch) run of `duration_s` whose reference is `r(t)` and whose pitch is
    /// `y(t)`, sampled every [`DT`].
    fn flown(duration_s: f64, r: impl Fn(f64) -> f64, y: impl Fn(f64) -> f64) -> Summary {
        let mut s = Scenario::from_toml(include_str!("../../scenarios/ch5-sat-exact.toml"), "x").unwrap();
        s.duration_s = duration_s;
        let mut b = SummaryBuilder::new(&s);
        let samples = (duration_s / DT).round() as u64;
        for k in 0..=samples {
            let (t_ns, t) = (k * 1_000_000, k as f64 / 1000.0);
            let header = Header { sim_time_ns: t_ns, ..Default::default() };
            b.reference(&Reference { header, euler_rad: [0.0, r(t), 0.0], ..Default::default() });
            b.plant_state(&PlantState { header, euler_rad: [0.0, y(t), 0.0], ..Default::default() });
        }
        b.finish(&RunEnd { end_ns: samples * 1_000_000, steps: samples * 10, ..Default::default() })
    }

    /// The pitch figures of a unit step at 1 s answered by `y(time since the step)`.
    fn unit_step(duration_s: f64, y: impl Fn(f64) -> f64) -> AxisMetrics {
        let step = |t: f64| if t >= 1.0 { 1.0 } else { 0.0 };
        flown(duration_s, step, |t| if t >= 1.0 { y(t - 1.0) } else { 0.0 }).axes["pitch"].clone()
    }

    #[test]
    fn a_first_order_step_rises_in_2_197_tau_and_settles_in_3_9_tau() {
        // GIVEN y = 1 - e^(-t/tau): 10 % at tau ln(10/9), 90 % at tau ln 10, 2 % at tau ln 50.
        let tau = 0.5;
        let m = unit_step(10.0, |t| 1.0 - (-t / tau).exp());
        let s = &m.steps[0];
        assert_eq!(m.steps.len(), 1);
        assert_eq!((s.at_s, s.until_s, s.from, s.reference), (1.0, 10.0, 0.0, 1.0));
        assert!((s.rise_time_s.unwrap() - 2.197 * tau).abs() < 2e-3, "{s:?}");
        assert!((s.settling_time_s.unwrap() - 3.912 * tau).abs() < 2e-3, "{s:?}");
        assert_eq!(s.settling, Settling::Settled);
        // Still rising by a hair at the end: its last samples pass the tail's mean by 3e-6 %.
        assert!(s.overshoot_pct == 0.0 && s.overshoot_vs_final_value_pct < 1e-3, "{s:?}");
        assert!(s.final_error.abs() < 1e-6, "{s:?}");
    }

    #[test]
    fn an_underdamped_step_overshoots_the_reference_by_the_textbook_share() {
        // GIVEN zeta = 0.5: peak exp(-pi zeta / sqrt(1 - zeta^2)) = 16.3 % past the reference.
        let (zeta, wn) = (0.5f64, 4.0f64);
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let m = unit_step(10.0, |t| {
            1.0 - (-zeta * wn * t).exp() * ((wd * t).cos() + zeta / (1.0 - zeta * zeta).sqrt() * (wd * t).sin())
        });
        let s = &m.steps[0];
        let expected = 100.0 * (-std::f64::consts::PI * zeta / (1.0 - zeta * zeta).sqrt()).exp();
        assert!((s.overshoot_pct - expected).abs() < 0.05, "{s:?} against {expected}");
        // The final value is the reference here, so both readings agree.
        assert!((s.overshoot_vs_final_value_pct - expected).abs() < 0.05, "{s:?}");
        // The envelope e^(-zeta wn t) is under 2 % (of a step damped by sqrt(1 - zeta^2)) by
        // ln(50 / sqrt(0.75)) / 2 = 2.03 s; the response itself is inside the band a little earlier.
        let settled = s.settling_time_s.unwrap();
        assert!(s.settling == Settling::Settled && settled > 1.0 && settled < 2.03, "{s:?}");
    }

    #[test]
    fn a_run_that_ends_mid_transient_has_not_settled_by_the_end() {
        // GIVEN tau = 0.5 and the run cut 1 s after the step: 86 % of the way, never at 90 %.
        let m = unit_step(2.0, |t| 1.0 - (-t / 0.5).exp());
        let s = &m.steps[0];
        assert_eq!(s.settling, Settling::NotSettled);
        assert_eq!((s.rise_time_s, s.settling_time_s), (None, None));
        assert!((s.final_value - 0.85).abs() < 0.02, "{s:?}");
        // The final-value figures read it as settled onto its own last value.
        assert!(m.settling_time_s.is_some());
        let text = crate::render::render(&flown(
            2.0,
            |t| f64::from(u8::from(t >= 1.0)),
            |t| {
                if t >= 1.0 { 1.0 - (-(t - 1.0) / 0.5).exp() } else { 0.0 }
            },
        ));
        assert!(text.contains("not settled by the end") && text.contains("not 90 %"), "{text}");
    }

    #[test]
    fn an_offset_that_never_closes_settles_off_the_reference() {
        // GIVEN a response that stops at 90 % of the step: steady, 0.1 rad short.
        let m = unit_step(10.0, |t| 0.9 * (1.0 - (-t / 0.2).exp()));
        let s = &m.steps[0];
        assert_eq!(s.settling, Settling::OffReference);
        assert_eq!(s.settling_time_s, None);
        assert!((s.final_error - 0.1).abs() < 1e-6, "{s:?}");
        // Against its own final value it overshoots nothing and settles (the old reading).
        assert!(m.settling_time_s.unwrap() < 1.0 && s.overshoot_pct == 0.0, "{m:?}");
        let text = crate::render::render(&flown(
            10.0,
            |t| f64::from(u8::from(t >= 1.0)),
            |t| {
                if t >= 1.0 { 0.9 * (1.0 - (-(t - 1.0) / 0.2).exp()) } else { 0.0 }
            },
        ));
        // 0.1 rad is 5.7296 deg.
        assert!(text.contains("settles 5.7296 deg off the reference"), "{text}");
    }

    #[test]
    fn each_step_is_measured_in_its_own_window() {
        // GIVEN a step up at 1 s and back down at 5 s, each answered with tau = 0.5.
        let tau = 0.5;
        let r = |t: f64| if (1.0..5.0).contains(&t) { 1.0 } else { 0.0 };
        let y = |t: f64| match t {
            t if t < 1.0 => 0.0,
            t if t < 5.0 => 1.0 - (-(t - 1.0) / tau).exp(),
            t => (1.0 - (-4.0 / tau).exp()) * (-(t - 5.0) / tau).exp(),
        };
        let m = flown(10.0, r, y).axes["pitch"].clone();
        assert_eq!((m.reference_changes, m.steps.len()), (2, 2));
        let (up, down) = (&m.steps[0], &m.steps[1]);
        assert_eq!((up.at_s, up.until_s, down.at_s, down.until_s), (1.0, 5.0, 5.0, 10.0));
        assert!((down.from - 0.99966).abs() < 1e-4 && down.reference == 0.0, "{down:?}");
        for s in [up, down] {
            assert!((s.rise_time_s.unwrap() - 2.197 * tau).abs() < 3e-3, "{s:?}");
            assert_eq!(s.settling, Settling::Settled);
        }
    }

    #[test]
    fn an_axis_with_no_step_or_a_moving_reference_has_no_step_figures() {
        let held = flown(2.0, |_| 0.0, |_| 0.0).axes["pitch"].clone();
        assert_eq!((held.reference_changes, held.steps.len()), (0, 0));
        // A ramp changes every sample: a tracked curve, not a step.
        let ramp = flown(2.0, |t| 0.1 * t, |t| 0.1 * t).axes["pitch"].clone();
        assert!(ramp.reference_changes > MAX_STEPS && ramp.steps.is_empty(), "{ramp:?}");
        let text = crate::render::render(&flown(2.0, |t| 0.1 * t, |t| 0.1 * t));
        // A reference at the run's end is past it (a rig's loops go on): 1999 changes, not 2000.
        assert!(text.contains("the reference moves (1999 changes): no step figures"), "{text}");
    }
}
