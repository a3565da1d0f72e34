//! The scenario's `[[events]]` as the plant feels them: rotor efficiency, 1-cosine gusts and
//! Dryden-type turbulence, evaluated at the start of each plant step (like the disturbances), so a
//! run's events fall on the same steps in every mode.

use rig_contract::rng;
use rig_contract::scenario::events::Event;

/// The timeline of a run.
#[derive(Debug, Clone, Default)]
pub struct Timeline {
    events: Vec<(u64, Event)>,
    seed: u64,
    /// Index of the first event not yet started.
    next: usize,
    efficiency: [f64; 4],
    /// Gauss-Markov state of each turbulence event, per earth axis.
    turbulence: Vec<[f64; 3]>,
    started: Vec<(u64, String)>,
}

impl Timeline {
    pub fn new(events: &[Event], seed: u64) -> Self {
        let mut events: Vec<(u64, Event)> = events.iter().map(|e| ((e.at_s * 1e9).round() as u64, e.clone())).collect();
        events.sort_by_key(|(t, _)| *t);
        let n = events.len();
        Self { events, seed, next: 0, efficiency: [1.0; 4], turbulence: vec![[0.0; 3]; n], started: vec![] }
    }

    pub fn is_empty(&self) -> bool {
        self.events.is_empty()
    }

    /// Rotor efficiencies and the extra earth-axis acceleration over the step starting at `t_ns`
    /// (`step` keys the turbulence's random numbers, `h_s` is the step).
    pub fn at(&mut self, t_ns: u64, step: u64, h_s: f64) -> ([f64; 4], [f64; 3]) {
        while let Some((at, e)) = self.events.get(self.next) {
            if *at > t_ns {
                break;
            }
            if let Some(r) = &e.rotor {
                self.efficiency[r.index] = r.efficiency;
            }
            self.started.push((*at, e.describe()));
            self.next += 1;
        }
        let mut d = [0.0; 3];
        let t_s = t_ns as f64 * 1e-9;
        for (i, (at, e)) in self.events[..self.next].iter().enumerate() {
            let since = t_s - *at as f64 * 1e-9;
            if let Some(g) = &e.gust
                && since < g.duration_s
            {
                let shape = 0.5 * (1.0 - (2.0 * std::f64::consts::PI * since / g.duration_s).cos());
                for k in 0..3 {
                    d[k] += g.peak_m_s2[k] * shape;
                }
            }
            if let Some(tb) = &e.turbulence
                && tb.until_s.is_none_or(|u| t_s < u)
            {
                // x' = a x + sigma sqrt(1 - a^2) n: stationary standard deviation sigma.
                let a = (-h_s / tb.time_constant_s).exp();
                let b = tb.intensity_m_s2 * (1.0 - a * a).sqrt();
                for k in 0..3 {
                    let n = rng::normal(self.seed, rng::stream::TURBULENCE + 3 * i as u64 + k as u64, step);
                    self.turbulence[i][k] = a * self.turbulence[i][k] + b * n;
                    d[k] += self.turbulence[i][k];
                }
            }
        }
        (self.efficiency, d)
    }

    /// Events that started since the last call: `(sim time ns, what)`.
    pub fn take_started(&mut self) -> Vec<(u64, String)> {
        std::mem::take(&mut self.started)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_contract::scenario::events::{GustEvent, RotorEvent, TurbulenceEvent};

    fn ev(at_s: f64) -> Event {
        Event { at_s, rotor: None, gust: None, turbulence: None, sensor: None, controller: None }
    }

    #[test]
    fn a_gust_is_a_one_cosine_pulse_and_a_rotor_event_holds() {
        let mut g = ev(1.0);
        g.gust = Some(GustEvent { peak_m_s2: [2.0, 0.0, -1.0], duration_s: 0.5 });
        let mut r = ev(0.5);
        r.rotor = Some(RotorEvent { index: 2, efficiency: 0.0 });
        let mut t = Timeline::new(&[g, r], 1);
        let at = |t: &mut Timeline, s: f64| t.at((s * 1e9) as u64, (s * 1e4) as u64, 1e-4);
        assert_eq!(at(&mut t, 0.1), ([1.0; 4], [0.0; 3]));
        assert_eq!(at(&mut t, 0.6).0, [1.0, 1.0, 0.0, 1.0]);
        assert_eq!(t.take_started(), vec![(500_000_000, "rotor 3 (index 2) fails".to_string())]);
        let (_, d) = at(&mut t, 1.25);
        assert!((d[0] - 2.0).abs() < 1e-12 && (d[2] + 1.0).abs() < 1e-12, "{d:?}");
        assert_eq!(at(&mut t, 1.6).1, [0.0; 3]);
        assert_eq!(at(&mut t, 9.0).0, [1.0, 1.0, 0.0, 1.0]);
    }

    #[test]
    fn turbulence_has_its_intensity_and_repeats_from_the_seed() {
        let mut e = ev(0.0);
        e.turbulence = Some(TurbulenceEvent { intensity_m_s2: 0.5, time_constant_s: 0.05, until_s: None });
        let run = |seed| {
            let mut t = Timeline::new(std::slice::from_ref(&e), seed);
            (0..200_000u64).map(|k| t.at(k * 100_000, k, 1e-4).1[0]).collect::<Vec<f64>>()
        };
        let a = run(3);
        assert_eq!(a, run(3));
        assert_ne!(a, run(4));
        let rms = (a.iter().map(|x| x * x).sum::<f64>() / a.len() as f64).sqrt();
        assert!((rms - 0.5).abs() < 0.08, "rms {rms}");
    }
}
