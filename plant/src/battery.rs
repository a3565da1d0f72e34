//! The battery pack that powers the rotors (`[battery]`; docs/decisions/0038-battery.md).
//!
//! - Open-circuit voltage linear in the state of charge between the empty and the full cell
//!   voltage, times the cells in series: `V_oc = n (v_empty + (v_full - v_empty) soc)`.
//! - The rotors' electrical power from their shaft power, the model's own drag torque
//!   (`KQ Omega^2`, the yaw coefficient of eq 2.24) times the angular speed, over one efficiency:
//!   `P = sum_i eff_i KQ Omega_i^2 omega_i / efficiency`, `omega_i = Omega_i 2 pi / 60` rad/s.
//! - A constant-power load on `V = V_oc - I R`: `I = (V_oc - sqrt(V_oc^2 - 4 R P)) / (2 R)`, the
//!   smaller root (the pack's most power, `V_oc^2 / (4 R)` at `I = V_oc / (2 R)`, caps it).
//! - The charge drawn is integrated over each plant step (forward Euler, the current held over
//!   the step): `consumed += I h`.
//! - The reachable rotor speed scales with the terminal voltage (a motor's no-load speed is its
//!   `Kv` times the voltage): `Omega_max_eff = Omega_max V / V_full`, with `V` the terminal
//!   voltage after the previous step (one plant step behind, so there is no algebraic loop).
//!
//! An empty pack holds its empty voltage and goes on counting what is drawn (no low-voltage
//! cutoff): the reachable speed, not a cutoff, is what the flight feels.

use rig_contract::scenario::BatteryConfig;

/// RPM to rad/s.
const RPM_TO_RAD_S: f64 = std::f64::consts::TAU / 60.0;

/// Shaft power of the four rotors, W: each rotor's drag torque `KQ Omega^2` (N m, `Omega` in RPM)
/// times its angular speed (rad/s), scaled by its efficiency as its torque is.
pub fn shaft_power_w(torque_coeff_nm_per_rpm2: f64, rotor_rpm: [f64; 4], rotor_efficiency: [f64; 4]) -> f64 {
    (0..4)
        .map(|i| {
            let w = rotor_rpm[i].max(0.0);
            rotor_efficiency[i] * torque_coeff_nm_per_rpm2 * w * w * w * RPM_TO_RAD_S
        })
        .sum()
}

/// A pack and its charge.
#[derive(Debug, Clone, PartialEq)]
pub struct Battery {
    cells: f64,
    capacity_ah: f64,
    resistance_ohm: f64,
    cell_full_v: f64,
    cell_empty_v: f64,
    efficiency: f64,
    initial_charge: f64,
    consumed_ah: f64,
    current_a: f64,
    power_w: f64,
    voltage_v: f64,
    min_voltage_v: f64,
    /// Bit i: rotor i's command was above the reachable speed in the last step.
    limited_mask: u32,
}

impl Battery {
    /// The pack of a validated `[battery]`, at rest.
    pub fn new(c: &BatteryConfig) -> Self {
        let mut b = Self {
            cells: f64::from(c.cells_in_series),
            capacity_ah: c.capacity_mah / 1000.0,
            resistance_ohm: c.internal_resistance_ohm,
            cell_full_v: c.cell_full_v,
            cell_empty_v: c.cell_empty_v,
            efficiency: c.efficiency,
            initial_charge: c.initial_charge,
            consumed_ah: 0.0,
            current_a: 0.0,
            power_w: 0.0,
            voltage_v: 0.0,
            min_voltage_v: 0.0,
            limited_mask: 0,
        };
        b.voltage_v = b.open_circuit_v();
        b.min_voltage_v = b.voltage_v;
        b
    }

    /// State of charge, 0-1 (0 once the pack is empty, however much more is drawn).
    pub fn state_of_charge(&self) -> f64 {
        (self.initial_charge - self.consumed_ah / self.capacity_ah).clamp(0.0, 1.0)
    }

    /// Open-circuit voltage at the present charge, V.
    pub fn open_circuit_v(&self) -> f64 {
        self.cells * (self.cell_empty_v + (self.cell_full_v - self.cell_empty_v) * self.state_of_charge())
    }

    /// Open-circuit voltage of the full pack, V.
    pub fn full_v(&self) -> f64 {
        self.cells * self.cell_full_v
    }

    /// Terminal voltage under the last step's load, V.
    pub fn voltage_v(&self) -> f64 {
        self.voltage_v
    }

    /// The lowest terminal voltage so far, V.
    pub fn min_voltage_v(&self) -> f64 {
        self.min_voltage_v
    }

    /// Current drawn over the last step, A.
    pub fn current_a(&self) -> f64 {
        self.current_a
    }

    /// Electrical power drawn over the last step, W.
    pub fn power_w(&self) -> f64 {
        self.power_w
    }

    /// Charge drawn since the start, mAh.
    pub fn consumed_mah(&self) -> f64 {
        self.consumed_ah * 1000.0
    }

    /// The share of `rotor_max_rpm` the rotors can reach now: terminal over full voltage.
    pub fn speed_fraction(&self) -> f64 {
        (self.voltage_v / self.full_v()).clamp(0.0, 1.0)
    }

    /// Bit i: rotor i's command was cut to the reachable speed in the last step.
    pub fn limited_mask(&self) -> u32 {
        self.limited_mask
    }

    /// Cuts each command to the speed the rotors can reach now (`max_rpm` times
    /// [`Battery::speed_fraction`]), noting which it cut.
    pub fn limit(&mut self, rotor_cmd_rpm: [f64; 4], max_rpm: f64) -> [f64; 4] {
        let top = max_rpm * self.speed_fraction();
        self.limited_mask = 0;
        std::array::from_fn(|i| {
            if rotor_cmd_rpm[i] > top {
                self.limited_mask |= 1 << i;
                top
            } else {
                rotor_cmd_rpm[i]
            }
        })
    }

    /// Draws `shaft_power_w` (see [`shaft_power_w`]) at the rotors for `h_s` seconds.
    pub fn draw(&mut self, shaft_power_w: f64, h_s: f64) {
        let p = shaft_power_w.max(0.0) / self.efficiency;
        let v_oc = self.open_circuit_v();
        let r = self.resistance_ohm;
        let i = if r > 0.0 {
            // The smaller root of R I^2 - V_oc I + P = 0; past the pack's most power, that most.
            let disc = v_oc * v_oc - 4.0 * r * p;
            (v_oc - disc.max(0.0).sqrt()) / (2.0 * r)
        } else {
            p / v_oc
        };
        self.current_a = i;
        self.voltage_v = v_oc - i * r;
        self.power_w = self.voltage_v * i;
        self.min_voltage_v = self.min_voltage_v.min(self.voltage_v);
        self.consumed_ah += i * h_s / 3600.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pack(capacity_mah: f64, resistance_ohm: f64) -> BatteryConfig {
        BatteryConfig {
            cells_in_series: 4,
            capacity_mah,
            internal_resistance_ohm: resistance_ohm,
            cell_full_v: 4.2,
            cell_empty_v: 3.3,
            initial_charge: 1.0,
            efficiency: 0.7,
            rate_hz: 100,
        }
    }

    #[test]
    fn at_rest_the_terminal_voltage_is_the_open_circuit_one() {
        // GIVEN a full 4S pack and one at half charge
        let mut b = Battery::new(&pack(5000.0, 0.05));
        assert_eq!(b.voltage_v(), 16.8);
        let mut half = pack(5000.0, 0.05);
        half.initial_charge = 0.5;
        let mut h = Battery::new(&half);
        // WHEN nothing is drawn for a second
        for _ in 0..10_000 {
            b.draw(0.0, 1e-4);
            h.draw(0.0, 1e-4);
        }
        // THEN each reads its open-circuit voltage (linear: halfway is 4 x 3.75 V) and keeps its charge
        assert_eq!((b.voltage_v(), b.current_a(), b.consumed_mah(), b.state_of_charge()), (16.8, 0.0, 0.0, 1.0));
        assert!((h.voltage_v() - 15.0).abs() < 1e-12, "{}", h.voltage_v());
        assert_eq!(b.speed_fraction(), 1.0);
    }

    #[test]
    fn under_load_the_voltage_sags_by_the_current_times_the_resistance() {
        // GIVEN a full pack of 0.05 ohm
        let mut b = Battery::new(&pack(5000.0, 0.05));
        // WHEN it powers 150 W at the shafts (about the default 1.5 kg quad's hover)
        b.draw(150.0, 1e-4);
        // THEN it delivers the electrical power 150 / 0.7 W at V = V_oc - I R
        let (v, i) = (b.voltage_v(), b.current_a());
        assert!((v * i - 150.0 / 0.7).abs() < 1e-9, "{v} V x {i} A");
        assert!((v - (16.8 - 0.05 * i)).abs() < 1e-12);
        assert!(i > 12.0 && i < 13.5, "{i} A");
        // and the reachable speed drops with it
        assert!((b.speed_fraction() - v / 16.8).abs() < 1e-15 && b.speed_fraction() < 0.97);
        let cut = b.limit([6000.0, 7000.0, 5000.0, 6900.0], 7000.0);
        let top = 7000.0 * b.speed_fraction();
        assert_eq!(cut, [6000.0, top, 5000.0, top]);
        assert_eq!(b.limited_mask(), 0b1010);
        // A load past the pack's most power gets that most, at half the open-circuit voltage.
        b.draw(1e6, 1e-4);
        assert!((b.voltage_v() - 0.5 * b.open_circuit_v()).abs() < 1e-3, "{}", b.voltage_v());
    }

    #[test]
    fn the_charge_falls_at_the_rate_the_current_says() {
        // GIVEN a 1000 mAh pack without resistance under a constant 100 W electrical load
        let mut b = Battery::new(&pack(1000.0, 0.0));
        let mut expected_mah = 0.0;
        // WHEN it flies 60 s in 0.1 ms steps
        for _ in 0..600_000 {
            let i = 100.0 / b.open_circuit_v();
            expected_mah += i * 1e-4 / 3.6;
            b.draw(70.0, 1e-4);
        }
        // THEN the charge drawn is the current integrated (about 6 A for a minute, 100 mAh)
        assert!((b.consumed_mah() - expected_mah).abs() < 1e-6, "{} mAh vs {expected_mah}", b.consumed_mah());
        assert!(b.consumed_mah() > 95.0 && b.consumed_mah() < 105.0, "{} mAh", b.consumed_mah());
        assert!((b.state_of_charge() - (1.0 - b.consumed_mah() / 1000.0)).abs() < 1e-12);
        // and the open-circuit voltage follows the line: 10 % of the way down 0.9 V per cell
        let soc = b.state_of_charge();
        assert!((b.open_circuit_v() - 4.0 * (3.3 + 0.9 * soc)).abs() < 1e-12);
        // An empty pack holds its empty voltage.
        let mut empty = Battery::new(&pack(10.0, 0.0));
        for _ in 0..100_000 {
            empty.draw(70.0, 1e-4);
        }
        assert_eq!(empty.state_of_charge(), 0.0);
        assert!((empty.open_circuit_v() - 13.2).abs() < 1e-12);
    }

    #[test]
    fn hover_power_of_the_default_quad_is_plausible() {
        // The default plant (1.5 kg on the thesis's rotors) hovers at sqrt(m g / (4 KT)) RPM.
        let kt = rig_contract::scenario::THRUST_COEFF;
        let kq = rig_contract::scenario::TORQUE_COEFF;
        let hover = (1.5 * 9.81 / (4.0 * kt)).sqrt();
        let p = shaft_power_w(kq, [hover; 4], [1.0; 4]);
        // About 150 W at the shafts, 100 W per kg: what 10-inch props on a 1.5 kg quad take.
        assert!(p > 140.0 && p < 160.0, "{p} W");
        // A failed rotor draws nothing.
        assert!((shaft_power_w(kq, [hover; 4], [1.0, 1.0, 1.0, 0.0]) - 0.75 * p).abs() < 1e-9);
    }
}
