//! `[[events]]`: what happens to the vehicle at given sim times, in every mode alike.
//!
//! ```toml
//! [[events]]
//! at_s = 4.0
//! rotor = { index = 2, efficiency = 0.6 }       # rotor 2 gives 60 % of its thrust and torque
//!
//! [[events]]
//! at_s = 6.0
//! rotor = { index = 0, efficiency = 0.0 }       # rotor 0 fails
//!
//! [[events]]
//! at_s = 3.0
//! gust = { peak_m_s2 = [2.0, 0.0, 0.0], duration_s = 0.5 }   # discrete 1-cosine gust
//!
//! [[events]]
//! at_s = 5.0
//! turbulence = { intensity_m_s2 = 0.4, time_constant_s = 0.5, until_s = 8.0 }  # Dryden-type
//! ```
//!
//! Gusts and turbulence act as accelerations on the earth axes (the thesis's `d1`, m/s^2): a
//! `1-cosine` pulse `a(t) = peak (1 - cos(2 pi (t - at) / duration)) / 2`, and first-order
//! Gauss-Markov turbulence (the Dryden form's longitudinal filter, time constant `L/V`) with standard
//! deviation `intensity`, seeded by the scenario's seed, sampled once per plant step.

use serde::{Deserialize, Serialize};

/// One event: when, and exactly one of what.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Event {
    /// Sim time it starts, s.
    pub at_s: f64,
    #[serde(default)]
    pub rotor: Option<RotorEvent>,
    #[serde(default)]
    pub gust: Option<GustEvent>,
    #[serde(default)]
    pub turbulence: Option<TurbulenceEvent>,
}

impl Event {
    /// How many kinds the entry names (valid entries name exactly one).
    pub fn kinds(&self) -> usize {
        usize::from(self.rotor.is_some()) + usize::from(self.gust.is_some()) + usize::from(self.turbulence.is_some())
    }

    /// What it is, for the log.
    pub fn describe(&self) -> String {
        if let Some(r) = &self.rotor {
            if r.efficiency == 0.0 {
                format!("rotor {} fails", r.index)
            } else {
                format!("rotor {} at {:.0} % efficiency", r.index, 100.0 * r.efficiency)
            }
        } else if let Some(g) = &self.gust {
            format!("1-cosine gust, peak {:?} m/s^2 over {} s", g.peak_m_s2, g.duration_s)
        } else if let Some(t) = &self.turbulence {
            format!(
                "turbulence, {} m/s^2 rms, time constant {} s{}",
                t.intensity_m_s2,
                t.time_constant_s,
                t.until_s.map_or(String::new(), |u| format!(", until {u} s"))
            )
        } else {
            "nothing".into()
        }
    }
}

/// A rotor's thrust and torque scaled by `efficiency` from then on (0: failed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotorEvent {
    /// 0..=3, the mixer's numbering.
    pub index: usize,
    /// 0..=1.
    pub efficiency: f64,
}

/// A discrete 1-cosine gust.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GustEvent {
    /// Peak acceleration on the earth axes, m/s^2.
    pub peak_m_s2: [f64; 3],
    pub duration_s: f64,
}

/// Dryden-type turbulence on the earth axes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TurbulenceEvent {
    /// Standard deviation of the acceleration on each axis, m/s^2.
    pub intensity_m_s2: f64,
    /// `L / V`, s.
    pub time_constant_s: f64,
    /// Ends then (default: the end of the run).
    #[serde(default)]
    pub until_s: Option<f64>,
}
