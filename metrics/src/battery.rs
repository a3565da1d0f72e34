//! The pack over a run (`[battery]` runs): where its voltage and charge ended, and how long its
//! sag cut the rotors below their commands (docs/decisions/0038-battery.md).

use rig_contract::msg::BatteryState;
use rig_contract::time::ns_to_s;
use serde::{Deserialize, Serialize};

/// The battery's end state and its effect, from the `battery/state` messages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatterySummary {
    /// Messages summarised.
    pub samples: u64,
    /// Terminal voltage of the last message, V.
    pub final_voltage_v: f64,
    /// Lowest terminal voltage of any message, V.
    pub min_voltage_v: f64,
    /// State of charge of the last message, 0-1.
    pub final_state_of_charge: f64,
    /// Charge drawn by the last message, mAh.
    pub consumed_mah: f64,
    /// Largest current of any message, A.
    pub max_current_a: f64,
    /// Time at least one rotor's command was cut to the reachable speed, s (one message period
    /// per message that says so).
    pub rotor_limited_s: f64,
    /// That time over the run's duration.
    pub rotor_limited_share: f64,
    /// Sim time of the first message with a rotor cut, s (`null`: never).
    pub first_limited_at_s: Option<f64>,
}

/// Folds the messages in as they come.
#[derive(Debug, Clone)]
pub struct BatteryBuilder {
    period_ns: u64,
    end_ns: u64,
    samples: u64,
    last: Option<BatteryState>,
    min_voltage_v: f64,
    max_current_a: f64,
    limited: u64,
    first_limited_ns: Option<u64>,
}

impl BatteryBuilder {
    /// For messages every `period_ns` in a run of `end_ns` (later ones, computed from the final
    /// state or past it, are left out as the other figures leave them).
    pub fn new(period_ns: u64, end_ns: u64) -> Self {
        Self {
            period_ns,
            end_ns,
            samples: 0,
            last: None,
            min_voltage_v: f64::INFINITY,
            max_current_a: 0.0,
            limited: 0,
            first_limited_ns: None,
        }
    }

    pub fn push(&mut self, m: &BatteryState) {
        let t = m.header.sim_time_ns;
        if t >= self.end_ns {
            return;
        }
        self.samples += 1;
        self.min_voltage_v = self.min_voltage_v.min(m.voltage_v);
        self.max_current_a = self.max_current_a.max(m.current_a);
        if m.limited_mask != 0 {
            self.limited += 1;
            self.first_limited_ns.get_or_insert(t);
        }
        self.last = Some(*m);
    }

    /// The summary of a run that ended at `end_ns`; `None` without a message.
    pub fn finish(&self, end_ns: u64) -> Option<BatterySummary> {
        let last = self.last?;
        let limited_ns = self.limited * self.period_ns;
        Some(BatterySummary {
            samples: self.samples,
            final_voltage_v: last.voltage_v,
            min_voltage_v: self.min_voltage_v,
            final_state_of_charge: last.state_of_charge,
            consumed_mah: last.consumed_mah,
            max_current_a: self.max_current_a,
            rotor_limited_s: ns_to_s(limited_ns),
            rotor_limited_share: if end_ns > 0 { limited_ns as f64 / end_ns as f64 } else { 0.0 },
            first_limited_at_s: self.first_limited_ns.map(ns_to_s),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_contract::msg::Header;

    fn msg(t_ms: u64, voltage_v: f64, current_a: f64, limited_mask: u32) -> BatteryState {
        BatteryState {
            header: Header { seq: t_ms / 10, sim_time_ns: t_ms * 1_000_000, mono_time_ns: 0 },
            voltage_v,
            current_a,
            state_of_charge: 1.0 - t_ms as f64 * 1e-4,
            consumed_mah: t_ms as f64 * 0.01,
            limited_mask,
            ..Default::default()
        }
    }

    #[test]
    fn end_state_extremes_and_the_time_the_rotors_were_cut() {
        // GIVEN 100 Hz messages over 1 s, sagging from 16 V, the rotors cut from 0.7 s on
        let mut b = BatteryBuilder::new(10_000_000, 1_000_000_000);
        assert_eq!(b.finish(1_000_000_000), None, "no message, no summary");
        for t in (0..=1000).step_by(10) {
            let v = 16.0 - t as f64 * 1e-3;
            b.push(&msg(t, v, 10.0 + t as f64 * 1e-3, if t >= 700 { 0b0001 } else { 0 }));
        }
        // WHEN it is summarised (the message at the end itself left out)
        let s = b.finish(1_000_000_000).unwrap();
        // THEN
        assert_eq!(s.samples, 100);
        assert_eq!((s.final_voltage_v, s.min_voltage_v), (15.01, 15.01));
        assert!((s.max_current_a - 10.99).abs() < 1e-12);
        assert!((s.consumed_mah - 9.9).abs() < 1e-12 && (s.final_state_of_charge - 0.901).abs() < 1e-12);
        assert!((s.rotor_limited_s - 0.3).abs() < 1e-12 && (s.rotor_limited_share - 0.3).abs() < 1e-12);
        assert_eq!(s.first_limited_at_s, Some(0.7));
    }
}
