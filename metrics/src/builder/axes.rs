//! The axes' tracking figures (rise, settling, overshoot, final value and error) from the
//! states and references a [`SummaryBuilder`] kept: three walks for all axes together, and, for
//! the tests, the passes of one axis at a time they must equal bit for bit.

use rig_contract::time::ns_to_s;

use super::{Source, SummaryBuilder};
use crate::summary::AxisMetrics;
use crate::{FINAL_WINDOW, SETTLING_BAND};

impl SummaryBuilder {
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
    pub(crate) fn walk(&self, srcs: &[Source], mut f: impl FnMut(usize, u64, f64, f64)) {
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
    pub(super) fn all_axes(&self, srcs: &[Source]) -> Vec<AxisMetrics> {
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

#[cfg(test)]
mod tests {
    use rig_contract::msg::{Header, PlantState, Reference};
    use rig_contract::run_end::RunEnd;
    use rig_contract::scenario::Scenario;
    use rig_contract::sink::MessageSink;

    use crate::builder::{Source, SummaryBuilder};
    use crate::spill;
    use crate::summary::AxisMetrics;

    /// A single-axis builder fed a synthetic response `y(t)` to a unit step at 1 s.
    fn step_response(y: impl Fn(f64) -> f64) -> AxisMetrics {
        let mut s = Scenario::from_toml(include_str!("../../../scenarios/ch5-sat-exact.toml"), "x").unwrap();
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
            flown("default", include_str!("../../../scenarios/default.toml"), 3.0),
            flown("default", include_str!("../../../scenarios/default.toml"), 17.0),
            flown("figure-eight", include_str!("../../../scenarios/agile-figure-eight.toml"), 4.0),
            flown("ch5", include_str!("../../../scenarios/ch5-sat-exact.toml"), 3.0),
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

    /// `cargo test --locked -p rig-metrics --lib axes_cost -- --ignored --nocapture`: the summary's
    /// axes of a 10 s default run, per axis in its own passes against three walks for all, in
    /// alternating blocks (medians and ranges of 15 blocks), at the 0.1 ms and the 1 ms step.
    #[test]
    #[ignore]
    fn axes_cost() {
        for step_ns in [100_000u64, 1_000_000] {
            let src = include_str!("../../../scenarios/default.toml")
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
