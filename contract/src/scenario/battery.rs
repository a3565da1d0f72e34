//! `[battery]`: the pack that powers the rotors (quadrotor plant only). Absent: an ideal supply,
//! the rotors reach `rotor_max_rpm` whatever they draw. The model is `rig_plant::battery`
//! (docs/decisions/0038-battery.md).
//!
//! ```toml
//! [battery]
//! cells_in_series = 4             # 4S
//! capacity_mah = 5000.0
//! internal_resistance_ohm = 0.05  # the whole pack's
//! cell_full_v = 4.2               # open-circuit voltage per cell, full and empty (default LiPo)
//! cell_empty_v = 3.3
//! initial_charge = 1.0            # state of charge at the start, 0-1
//! efficiency = 0.7                # rotor shaft power over electrical power, 0-1
//! rate_hz = 100                   # `battery/state` messages per second
//! ```

use serde::{Deserialize, Serialize};

use super::validate::Validator;
use crate::time::period_ns;

/// Most cells in series a multirotor pack has (14S heavy lifters); more is a pack voltage given
/// as a cell count.
pub const MAX_CELLS: u32 = 14;

/// The section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatteryConfig {
    /// Cells in series (the pack's `S` count).
    pub cells_in_series: u32,
    /// Charge of the full pack, mAh.
    pub capacity_mah: f64,
    /// Internal resistance of the whole pack (all cells and wiring), ohm.
    pub internal_resistance_ohm: f64,
    /// Open-circuit voltage of one full cell, V (default 4.2, LiPo).
    #[serde(default = "default_cell_full")]
    pub cell_full_v: f64,
    /// Open-circuit voltage of one empty cell, V (default 3.3, LiPo); linear in between.
    #[serde(default = "default_cell_empty")]
    pub cell_empty_v: f64,
    /// State of charge at the start, a fraction 0-1 (default 1, full).
    #[serde(default = "default_initial_charge")]
    pub initial_charge: f64,
    /// Rotor shaft power over the pack's electrical power (motors and ESCs), 0-1 (default 0.7).
    #[serde(default = "default_efficiency")]
    pub efficiency: f64,
    /// `battery/state` messages per second (default 100); its period is a whole number of plant
    /// periods (each goes with a published state).
    #[serde(default = "default_rate")]
    pub rate_hz: u32,
}

fn default_cell_full() -> f64 {
    4.2
}
fn default_cell_empty() -> f64 {
    3.3
}
fn default_initial_charge() -> f64 {
    1.0
}
fn default_efficiency() -> f64 {
    0.7
}
fn default_rate() -> u32 {
    100
}

impl BatteryConfig {
    /// Open-circuit voltage of the full pack, V.
    pub fn full_v(&self) -> f64 {
        f64::from(self.cells_in_series) * self.cell_full_v
    }

    /// The message period, ns (call on a validated scenario).
    pub fn period_ns(&self) -> u64 {
        period_ns(self.rate_hz).unwrap_or(u64::MAX)
    }

    /// Checks the values: each in a range a pack can have, with the likely slip named when a value
    /// looks like another unit (mAh given in Ah, milliohms for ohms, a percent for a fraction).
    pub(crate) fn validate(&self, plant_period_ns: u64, v: &mut Validator) {
        let n = self.cells_in_series;
        v.check((1..=MAX_CELLS).contains(&n), "battery.cells_in_series", || {
            format!(
                "{n} cells: a multirotor pack has 1 to {MAX_CELLS} in series; give the cell count (4 for a \
                 4S pack of 14.8 V), not the voltage"
            )
        });
        let c = self.capacity_mah;
        v.check(c.is_finite() && c > 0.0, "battery.capacity_mah", || format!("must be > 0 mAh (got {c})"));
        v.check(!(c > 0.0 && c < 10.0), "battery.capacity_mah", || {
            format!("{c} mAh is smaller than any flying pack: the unit is mAh (a 5 Ah pack is 5000), not Ah")
        });
        v.check(c <= 200_000.0 || !c.is_finite(), "battery.capacity_mah", || {
            format!("{c} mAh is {} Ah, more than any multirotor carries (the unit is mAh)", c / 1000.0)
        });
        let r = self.internal_resistance_ohm;
        v.non_negative(r, "battery.internal_resistance_ohm");
        v.check(r <= 5.0 || !r.is_finite(), "battery.internal_resistance_ohm", || {
            format!("{r} ohm would sag any pack to nothing under hover current: the unit is ohm (20 milliohm is 0.02)")
        });
        let (full, empty) = (self.cell_full_v, self.cell_empty_v);
        v.check(full.is_finite() && full > 0.0 && full <= 4.5, "battery.cell_full_v", || {
            format!("{full} V: one cell's voltage, at most 4.5 V (a 4S pack of 16.8 V is 4 cells of 4.2 V)")
        });
        v.check(empty.is_finite() && empty > 0.0 && empty < full, "battery.cell_empty_v", || {
            format!("{empty} V: one cell's voltage, > 0 and below cell_full_v ({full} V)")
        });
        fraction(self.initial_charge, "battery.initial_charge", true, v);
        fraction(self.efficiency, "battery.efficiency", false, v);
        let hz = self.rate_hz;
        match period_ns(hz) {
            Some(p) if plant_period_ns > 0 && p % plant_period_ns == 0 => {}
            _ => v.fail(
                "battery.rate_hz",
                format!(
                    "{hz} Hz: its period must be a whole number of plant periods ({plant_period_ns} ns), \
                     each message goes with a published state"
                ),
            ),
        }
    }
}

/// A fraction: `[0, 1]` (`(0, 1]` unless `zero`), a percent named as the slip.
fn fraction(x: f64, path: &str, zero: bool, v: &mut Validator) {
    let ok = x.is_finite() && x <= 1.0 && if zero { x >= 0.0 } else { x > 0.0 };
    let low = if zero { "0" } else { "above 0" };
    v.check(ok, path, || {
        if x > 1.0 && x <= 100.0 {
            format!("{x} is a percent: give a fraction from {low} to 1 ({} for {x} %)", x / 100.0)
        } else {
            format!("must be a fraction from {low} to 1 (got {x})")
        }
    });
}

#[cfg(test)]
mod tests {
    use crate::scenario::Scenario;

    fn with(battery: &str) -> Result<Scenario, String> {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/default.toml");
        let text = std::fs::read_to_string(path).unwrap() + "\n[battery]\n" + battery;
        Scenario::from_toml(&text, "default.toml").map_err(|e| e.to_string())
    }

    const PACK: &str = "cells_in_series = 4\ncapacity_mah = 5000.0\ninternal_resistance_ohm = 0.05\n";

    #[test]
    fn a_pack_parses_with_its_defaults() {
        let s = with(PACK).unwrap();
        let b = s.battery.unwrap();
        assert_eq!(
            (b.cell_full_v, b.cell_empty_v, b.initial_charge, b.efficiency, b.rate_hz),
            (4.2, 3.3, 1.0, 0.7, 100)
        );
        assert!((b.full_v() - 16.8).abs() < 1e-12);
        assert_eq!(b.period_ns(), 10_000_000);
    }

    #[test]
    fn values_in_another_unit_are_refused_by_name_with_the_fix() {
        for (edit, field, says) in [
            (
                "cells_in_series = 16\ncapacity_mah = 5000.0\ninternal_resistance_ohm = 0.05\n",
                "cells_in_series",
                "not the voltage",
            ),
            ("cells_in_series = 4\ncapacity_mah = 5.0\ninternal_resistance_ohm = 0.05\n", "capacity_mah", "not Ah"),
            (
                "cells_in_series = 4\ncapacity_mah = 5000.0\ninternal_resistance_ohm = 20.0\n",
                "internal_resistance_ohm",
                "0.02",
            ),
            (&format!("{PACK}cell_full_v = 16.8\n"), "cell_full_v", "4 cells of 4.2 V"),
            (&format!("{PACK}cell_empty_v = 4.3\n"), "cell_empty_v", "below cell_full_v"),
            (&format!("{PACK}initial_charge = 80.0\n"), "initial_charge", "0.8 for 80 %"),
            (&format!("{PACK}efficiency = 0.0\n"), "efficiency", "above 0"),
            (&format!("{PACK}rate_hz = 300\n"), "rate_hz", "whole number of plant periods"),
            (&format!("{PACK}volts = 3\n"), "volts", "unknown field"),
        ] {
            let e = with(edit).expect_err(edit);
            assert!(e.contains(field) && e.contains(says), "{edit}: {e}");
        }
    }

    #[test]
    fn the_battery_needs_the_quadrotor() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/ch5-sign.toml");
        let text = std::fs::read_to_string(path).unwrap() + "\n[battery]\n" + PACK;
        let e = Scenario::from_toml(&text, "ch5-sign.toml").unwrap_err().to_string();
        assert!(e.contains("battery") && e.contains("quadrotor"), "{e}");
    }
}
