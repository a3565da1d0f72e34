//! `[[events]]`: what happens to the vehicle at given sim times, in every mode alike.
//!
//! ```toml
//! [[events]]
//! at_s = 4.0
//! rotor = { index = 2, efficiency = 0.6 }       # rotor 2 gives 60 % of its thrust and torque
//!
//! [[events]]
//! at_s = 6.0
//! rotor = { index = 0, efficiency = 0.0 }       # rotor 1 (index 0) fails
//!
//! [[events]]
//! at_s = 3.0
//! gust = { peak_m_s2 = [2.0, 0.0, 0.0], duration_s = 0.5 }   # discrete 1-cosine gust
//!
//! [[events]]
//! at_s = 5.0
//! turbulence = { intensity_m_s2 = 0.4, time_constant_s = 0.5, until_s = 8.0 }  # Dryden-type
//!
//! [[events]]
//! at_s = 2.0
//! sensor = { name = "gyro", fault = "stuck", duration_s = 0.5 }   # or "dropout"; imu, accel, position
//!
//! [[events]]
//! at_s = 5.0
//! controller = { set = { "attitude.law.ch7.roll.k1" = 14.0 } }      # a gain change
//!
//! [[events]]
//! at_s = 7.0
//! controller = { set = { "attitude.law" = { pid = { roll = { kp = 6.0, ki = 1.0, kd = 2.0 } } } }, blend_s = 0.3 }
//! ```
//!
//! A `controller` event edits the scenario's `attitude.*` and `position.*` by dotted paths (as a
//! sweep's axes do; later events build on earlier ones): a gain change or a switch of law. The
//! incoming controller runs in shadow for `warmup_s` before `at_s` on the same inputs (its integrals
//! and filters are warm), then the output crossfades from the outgoing one over `blend_s` with a
//! raised cosine: no step in the command (`blend_s = 0`: an abrupt switch).
//!
//! Gusts and turbulence act as accelerations on the earth axes (the thesis's `d1`, m/s^2): a
//! `1-cosine` pulse `a(t) = peak (1 - cos(2 pi (t - at) / duration)) / 2`, and first-order
//! Gauss-Markov turbulence (the Dryden form's longitudinal filter, time constant `L/V`) with standard
//! deviation `intensity`, seeded by the scenario's seed, sampled once per plant step.
//!
//! Here too: the checks of each entry, and [`Scenario::controller_stages`], the controllers the
//! `controller` events make (each one validated as a scenario of its own).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::sensors::SensorsConfig;
use super::validate::Validator;
use super::{MAX_DURATION_S, Scenario};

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
    #[serde(default)]
    pub sensor: Option<SensorEvent>,
    #[serde(default)]
    pub controller: Option<ControllerEvent>,
}

impl Event {
    /// How many kinds the entry names (valid entries name exactly one).
    pub fn kinds(&self) -> usize {
        usize::from(self.rotor.is_some())
            + usize::from(self.gust.is_some())
            + usize::from(self.turbulence.is_some())
            + usize::from(self.sensor.is_some())
            + usize::from(self.controller.is_some())
    }

    /// What it is, for the log.
    pub fn describe(&self) -> String {
        if let Some(r) = &self.rotor {
            if r.efficiency == 0.0 {
                format!("rotor {} (index {}) fails", r.index + 1, r.index)
            } else {
                format!("rotor {} (index {}) at {:.0} % efficiency", r.index + 1, r.index, 100.0 * r.efficiency)
            }
        } else if let Some(g) = &self.gust {
            let [x, y, z] = g.peak_m_s2;
            format!("1-cosine gust, peak ({x}, {y}, {z}) m/s^2 (x, y, z) over {} s", g.duration_s)
        } else if let Some(t) = &self.turbulence {
            format!(
                "turbulence, {} m/s^2 rms, time constant {} s{}",
                t.intensity_m_s2,
                t.time_constant_s,
                t.until_s.map_or(String::new(), |u| format!(", until {u} s"))
            )
        } else if let Some(e) = &self.sensor {
            let what = match e.fault {
                SensorFault::Stuck => "sticks",
                SensorFault::Dropout => "drops out",
            };
            format!("{} {what}{}", e.name.name(), e.duration_s.map_or(String::new(), |d| format!(" for {d} s")))
        } else if let Some(c) = &self.controller {
            let set: Vec<String> = c.set.iter().map(|(k, v)| format!("{k} -> {}", value_words(v))).collect();
            let mut text = format!("controller: {}", set.join("; "));
            if c.blend_s > 0.0 {
                text += &format!(" (blend {} s)", c.blend_s);
            }
            text
        } else {
            "nothing".into()
        }
    }
}

/// A value of a controller event in words, short enough for the run log: a law by name with
/// its gains (`pid (kp -2, ki -0.5, kd -1 on roll, pitch and yaw)`), axes that share their
/// values said once, a number as written, a string bare. Never TOML syntax.
pub fn value_words(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Table(t) if t.len() == 1 && t.values().all(|v| v.is_table()) => {
            let (name, inner) = t.iter().next().expect("one entry");
            format!("{name} ({})", value_words(inner))
        }
        toml::Value::Table(t) => {
            // Axes with the same values: said once, with the axes they hold for.
            let first = t.values().next();
            let same = t.len() > 1 && t.values().all(|v| v.is_table() && Some(v) == first);
            if same && let Some(first) = first {
                let keys: Vec<&str> = t.keys().map(String::as_str).collect();
                let (last, rest) = keys.split_last().expect("more than one");
                return format!("{} on {} and {last}", value_words(first), rest.join(", "));
            }
            let parts: Vec<String> =
                t.iter()
                    .map(|(k, v)| {
                        if v.is_table() {
                            format!("{k}: {}", value_words(v))
                        } else {
                            format!("{k} {}", value_words(v))
                        }
                    })
                    .collect();
            parts.join(if t.values().any(|v| v.is_table()) { "; " } else { ", " })
        }
        toml::Value::Array(a) => {
            let parts: Vec<String> = a.iter().map(value_words).collect();
            format!("({})", parts.join(", "))
        }
        other => other.to_string(),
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
    /// Length of the `1-cosine` pulse, s.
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

/// A sensor fault.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorEvent {
    pub name: SensorName,
    pub fault: SensorFault,
    /// How long, s (default: to the end of the run).
    #[serde(default)]
    pub duration_s: Option<f64>,
}

/// Which sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SensorName {
    /// Gyro and accelerometer.
    Imu,
    Gyro,
    Accel,
    Position,
}

impl SensorName {
    pub fn name(self) -> &'static str {
        match self {
            Self::Imu => "imu",
            Self::Gyro => "gyro",
            Self::Accel => "accel",
            Self::Position => "position sensor",
        }
    }
}

/// What goes wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SensorFault {
    /// Keeps delivering its last sample before the fault (flagged as stuck).
    Stuck,
    /// Delivers nothing: the estimator coasts on what it has.
    Dropout,
}

/// A gain change or a switch of law, bumpless unless `blend_s = 0`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerEvent {
    /// Dotted paths under `attitude.` or `position.` and their new values.
    pub set: BTreeMap<String, toml::Value>,
    /// Crossfade from the outgoing to the incoming controller, s (default 0.2).
    #[serde(default = "default_blend")]
    pub blend_s: f64,
    /// The incoming controller runs in shadow this long before `at_s`, s (default 1).
    #[serde(default = "default_warmup")]
    pub warmup_s: f64,
}

fn default_blend() -> f64 {
    0.2
}
fn default_warmup() -> f64 {
    1.0
}

/// The crossfade weight of the *outgoing* controller, `blend_s` after a switch: a raised cosine
/// from 1 to 0, so the command has no step and no kink at either end.
pub fn outgoing_weight(since_s: f64, blend_s: f64) -> f64 {
    if blend_s <= 0.0 || since_s >= blend_s {
        0.0
    } else if since_s <= 0.0 {
        1.0
    } else {
        0.5 * (1.0 + (std::f64::consts::PI * since_s / blend_s).cos())
    }
}

impl Event {
    /// When, and that it names one kind the plant has (`quad`: the plant is the quadrotor), and
    /// that kind's values; `p` is the entry's path (`events.3`).
    pub(crate) fn validate(&self, p: &str, quad: bool, v: &mut Validator) {
        v.non_negative(self.at_s, &format!("{p}.at_s"));
        v.check(self.at_s.is_nan() || self.at_s <= MAX_DURATION_S, &format!("{p}.at_s"), || {
            format!("at most the longest run, {MAX_DURATION_S:e} s (got {:e})", self.at_s)
        });
        v.check(self.kinds() == 1, p, || "name exactly one of rotor, gust, turbulence, sensor, controller".into());
        v.check(quad || self.kinds() == 0, p, || "events act on the quadrotor plant only".into());
        if let Some(r) = &self.rotor {
            v.check(r.index < 4, &format!("{p}.rotor.index"), || format!("must be 0..=3 (got {})", r.index));
            v.check(
                r.efficiency.is_finite() && (0.0..=1.0).contains(&r.efficiency),
                &format!("{p}.rotor.efficiency"),
                || format!("must be within [0, 1] (got {})", r.efficiency),
            );
        }
        if let Some(g) = &self.gust {
            v.finite_all(&g.peak_m_s2, &format!("{p}.gust.peak_m_s2"));
            v.positive(g.duration_s, &format!("{p}.gust.duration_s"));
        }
        if let Some(t) = &self.turbulence {
            v.non_negative(t.intensity_m_s2, &format!("{p}.turbulence.intensity_m_s2"));
            v.positive(t.time_constant_s, &format!("{p}.turbulence.time_constant_s"));
            if let Some(u) = t.until_s {
                v.check(u.is_finite() && u > self.at_s, &format!("{p}.turbulence.until_s"), || {
                    format!("must be > at_s (got {u})")
                });
            }
        }
    }

    /// A sensor fault's sensor exists in `sensors`; a controller event's blend, warm-up and
    /// paths. Run after `[sensors]` is checked (the order of the messages).
    pub(crate) fn check_sensor_and_controller(&self, p: &str, sensors: Option<&SensorsConfig>, v: &mut Validator) {
        if let Some(se) = &self.sensor {
            if let Some(d) = se.duration_s {
                v.positive(d, &format!("{p}.sensor.duration_s"));
            }
            let needs_imu = se.name != SensorName::Position;
            let has = sensors.is_some_and(|c| if needs_imu { c.imu.is_some() } else { c.position.is_some() });
            v.check(has, &format!("{p}.sensor.name"), || {
                format!(
                    "the scenario has no {} to fault: add [sensors.{}]",
                    se.name.name(),
                    if needs_imu { "imu" } else { "position" }
                )
            });
        }
        if let Some(c) = &self.controller {
            v.non_negative(c.blend_s, &format!("{p}.controller.blend_s"));
            v.non_negative(c.warmup_s, &format!("{p}.controller.warmup_s"));
            v.check(!c.set.is_empty(), &format!("{p}.controller.set"), || "give at least one path to set".into());
        }
    }
}

/// The controllers from one `controller` event on (see [`Scenario::controller_stages`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerStage {
    /// Index of the event in `[[events]]`.
    pub event: usize,
    /// The switch: the first loop sample whose state is at or after it flies the new controller.
    pub at_ns: u64,
    /// The new controller starts running in shadow here.
    pub warmup_from_ns: u64,
    pub blend_ns: u64,
    pub attitude_changed: bool,
    pub position_changed: bool,
    /// The scenario the new controllers are built from.
    pub scenario: Scenario,
}

impl Scenario {
    /// The controllers after each `controller` event, in time order: each stage is this scenario
    /// with the event's (and every earlier one's) `set` applied, without events. Errors name the
    /// event's index.
    pub fn controller_stages(&self) -> Result<Vec<ControllerStage>, (usize, String)> {
        let mut order: Vec<(usize, &Event)> =
            self.events.iter().enumerate().filter(|(_, e)| e.controller.is_some()).collect();
        order.sort_by(|a, b| a.1.at_s.total_cmp(&b.1.at_s));
        let mut base = self.clone();
        base.events.clear();
        base.verdicts.clear();
        let mut table = toml::Table::try_from(&base).map_err(|e| (0, e.to_string()))?;
        let mut stages = vec![];
        let mut prev_at = f64::NEG_INFINITY;
        for (i, e) in order {
            let c = e.controller.as_ref().expect("filtered");
            if e.at_s - c.warmup_s < prev_at {
                return Err((
                    i,
                    format!("its warm-up ({} s before at_s) overlaps the previous controller event", c.warmup_s),
                ));
            }
            prev_at = e.at_s + c.blend_s;
            for (path, value) in &c.set {
                if !(path.starts_with("attitude.") || path.starts_with("position.")) {
                    return Err((i, format!("`{path}`: a controller event sets attitude.* or position.* only")));
                }
                crate::edit::set_path(&mut table, path, Some(value.clone())).map_err(|m| (i, m))?;
            }
            let next: Scenario =
                table.clone().try_into().map_err(|e: toml::de::Error| (i, e.message().trim().to_string()))?;
            if let Err(errors) = next.validate() {
                let text: Vec<String> = errors.iter().map(|e| format!("{}: {}", e.path, e.message)).collect();
                return Err((i, format!("the controller it makes is invalid: {}", text.join("; "))));
            }
            let same_rates = next.attitude.rate_hz == base.attitude.rate_hz
                && next.position.as_ref().map(|p| p.rate_hz) == base.position.as_ref().map(|p| p.rate_hz)
                && next.position.is_some() == base.position.is_some();
            if !same_rates {
                return Err((i, "a controller event cannot change a loop's rate or remove a loop".into()));
            }
            let ns = |s: f64| (s.max(0.0) * 1e9).round() as u64;
            let last = stages.last().map_or(&base, |st: &ControllerStage| &st.scenario);
            stages.push(ControllerStage {
                event: i,
                at_ns: ns(e.at_s),
                warmup_from_ns: ns(e.at_s - c.warmup_s),
                blend_ns: ns(c.blend_s),
                attitude_changed: next.attitude != last.attitude,
                position_changed: next.position != last.position,
                scenario: next,
            });
        }
        Ok(stages)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn controller(set: &str) -> String {
        let e: Event =
            toml::from_str(&format!("at_s = 7.0\ncontroller = {{ blend_s = 0.3, set = {{ {set} }} }}\n")).unwrap();
        e.describe()
    }

    /// Issue 28: a law switch read as a TOML dump cut at 200 bytes ("attitude.law = { pid = {
    /// pitch = { error_sign = ..."). It reads as words now, whole, axes with one set of gains once.
    #[test]
    fn a_controller_event_reads_in_words() {
        let pid = "kp = -2.0, ki = -0.5, kd = -1.0, error_sign = \"measured_minus_reference\"";
        let text = controller(&format!(
            "\"attitude.law\" = {{ pid = {{ roll = {{ {pid} }}, pitch = {{ {pid} }}, yaw = {{ {pid} }} }} }}"
        ));
        assert_eq!(
            text,
            "controller: attitude.law -> pid (error_sign measured_minus_reference, kd -1.0, ki -0.5, kp -2.0 on \
             pitch, roll and yaw) (blend 0.3 s)"
        );
        assert!(text.len() < crate::msg::EVENT_TEXT_BYTES, "fits a run event whole: {} bytes", text.len());
        // Different gains on each axis: every axis told, and the whole line fits an event.
        let gains = |kp: &str| format!("kp = {kp}, ki = -0.5, kd = -1.0, error_sign = \"measured_minus_reference\"");
        let text = controller(&format!(
            "\"attitude.law\" = {{ pid = {{ roll = {{ {} }}, pitch = {{ {} }}, yaw = {{ {} }} }} }}",
            gains("-2.0"),
            gains("-3.5"),
            gains("-1.25")
        ));
        assert!(text.contains("kp -3.5") && text.contains("kp -1.25") && text.ends_with("(blend 0.3 s)"), "{text}");
        let event = crate::msg::RunEvent::new(Default::default(), crate::msg::Role::Plant, 11, 1, &text);
        assert_eq!(event.text(), text, "told whole ({} bytes)", text.len());
        let text = controller("\"attitude.law.ch7.roll.k1\" = 14.0, \"attitude.law.ch7.pitch.k1\" = 14.0");
        assert_eq!(
            text,
            "controller: attitude.law.ch7.pitch.k1 -> 14.0; attitude.law.ch7.roll.k1 -> 14.0 (blend 0.3 s)"
        );
        // Different gains per axis: each said with its axis.
        let text = controller("\"attitude.law\" = { pid = { roll = { kp = 1.0 }, pitch = { kp = 2.0 } } }");
        assert_eq!(text, "controller: attitude.law -> pid (pitch: kp 2.0; roll: kp 1.0) (blend 0.3 s)");
    }

    #[test]
    fn a_gust_has_no_debug_formatting() {
        let e: Event =
            toml::from_str("at_s = 1.0\ngust = { peak_m_s2 = [3.0, 0.0, 0.0], duration_s = 0.5 }\n").unwrap();
        assert_eq!(e.describe(), "1-cosine gust, peak (3, 0, 0) m/s^2 (x, y, z) over 0.5 s");
    }
}
