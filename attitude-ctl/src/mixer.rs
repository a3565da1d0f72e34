//! The mixer: the exact inverse of eq 2.24, then each rotor clamped on its own.
//!
//! `U1..U3 = u1..u3 / KT`, `U4 = u4 / KQ`;
//! `W1 = (U1+U2-U3-U4)/4, W2 = (U1-U2+U3-U4)/4, W3 = (U1-U2-U3+U4)/4, W4 = (U1+U2+U3+U4)/4`,
//! `Omega_i = sqrt(W_i)` clamped to `[0, max]`. The applied wrench is recomputed from the clamped
//! speeds, so the laws (and the plots) see what the rotors can actually give.

/// Mixer constants from the nominal model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mixer {
    pub thrust_coeff: f64,
    pub torque_coeff: f64,
    pub rotor_max_rpm: f64,
}

/// The mixer's result for one command.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Mixed {
    /// Signed square root of the demanded squared speeds (negative: the demand was below zero).
    pub rotor_rpm_unclamped: [f64; 4],
    /// After the clamp.
    pub rotor_rpm: [f64; 4],
    /// Bit i set: rotor i clamped.
    pub saturated_mask: u32,
    /// `[u1, u2, u3, u4]` the clamped speeds produce (no ground effect: the controller's model).
    pub wrench_applied: [f64; 4],
}

impl Mixer {
    /// Squared rotor speeds for a wrench `[u1 (N), u2 (N), u3 (N), u4 (N m)]`.
    pub fn squared_speeds(&self, u: [f64; 4]) -> [f64; 4] {
        let (u1, u2, u3) = (u[0] / self.thrust_coeff, u[1] / self.thrust_coeff, u[2] / self.thrust_coeff);
        let u4 = u[3] / self.torque_coeff;
        [(u1 + u2 - u3 - u4) / 4.0, (u1 - u2 + u3 - u4) / 4.0, (u1 - u2 - u3 + u4) / 4.0, (u1 + u2 + u3 + u4) / 4.0]
    }

    /// Eq 2.24 forward: the wrench of squared speeds.
    pub fn wrench(&self, w: [f64; 4]) -> [f64; 4] {
        let (kt, kq) = (self.thrust_coeff, self.torque_coeff);
        [
            kt * (w[0] + w[1] + w[2] + w[3]),
            kt * (w[0] - w[1] - w[2] + w[3]),
            kt * (-w[0] + w[1] - w[2] + w[3]),
            kq * (-w[0] - w[1] + w[2] + w[3]),
        ]
    }

    /// Mixes and clamps.
    pub fn mix(&self, u: [f64; 4]) -> Mixed {
        let w = self.squared_speeds(u);
        let unclamped = w.map(|w| w.signum() * w.abs().sqrt());
        let rpm = unclamped.map(|o| o.clamp(0.0, self.rotor_max_rpm));
        let mut mask = 0;
        for i in 0..4 {
            if rpm[i] != unclamped[i] {
                mask |= 1 << i;
            }
        }
        Mixed {
            rotor_rpm_unclamped: unclamped,
            rotor_rpm: rpm,
            saturated_mask: mask,
            wrench_applied: self.wrench(rpm.map(|o| o * o)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_contract::scenario::{THRUST_COEFF, TORQUE_COEFF};

    const MIXER: Mixer = Mixer { thrust_coeff: THRUST_COEFF, torque_coeff: TORQUE_COEFF, rotor_max_rpm: 7000.0 };

    #[test]
    fn round_trip_against_the_plant() {
        // The mixer inverts the plant's own eq 2.24 (rig_plant::quadrotor::rotor_wrench).
        for u in [[9.81, 0.0, 0.0, 0.0], [12.0, 0.3, -0.2, 0.01], [5.0, -0.5, 0.5, -0.02]] {
            let m = MIXER.mix(u);
            assert_eq!(m.saturated_mask, 0);
            let back = rig_plant::quadrotor::rotor_wrench(m.rotor_rpm.map(|o| o * o), THRUST_COEFF, TORQUE_COEFF, 1.0);
            for i in 0..4 {
                assert!((back[i] - u[i]).abs() < 1e-9 * (1.0 + u[i].abs()), "{u:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn hover() {
        let m = MIXER.mix([9.81, 0.0, 0.0, 0.0]);
        assert!(m.rotor_rpm.iter().all(|o| (o - 4949.747).abs() < 1e-3));
    }

    #[test]
    fn saturation_recomputes_the_applied_wrench() {
        // GIVEN a roll demand far beyond what the rotors give
        let m = MIXER.mix([9.81, 20.0, 0.0, 0.0]);
        // THEN rotors 2 and 3 are at 0, 1 and 4 at 7000, and the applied roll is what those give
        assert_eq!(m.saturated_mask, 0b1111);
        assert_eq!(m.rotor_rpm, [7000.0, 0.0, 0.0, 7000.0]);
        assert!(m.rotor_rpm_unclamped[1] < 0.0);
        let expected = THRUST_COEFF * 2.0 * 7000.0f64.powi(2);
        assert!((m.wrench_applied[1] - expected).abs() < 1e-9);
        assert!((m.wrench_applied[0] - expected).abs() < 1e-9);
    }

    #[test]
    fn exhaustive_clamp_combinations() {
        // Every rotor below, inside and above its range: the mask matches the clamp.
        for code in 0..81u32 {
            let levels: [f64; 4] =
                std::array::from_fn(|i| [-1.0e6, 2.0e7, 6.0e7][((code / 3u32.pow(i as u32)) % 3) as usize]);
            let u = MIXER.wrench(levels);
            let m = MIXER.mix(u);
            for i in 0..4 {
                let clamped = levels[i] < 0.0 || levels[i] > 4.9e7;
                assert_eq!(m.saturated_mask >> i & 1 == 1, clamped, "code {code} rotor {i}");
            }
        }
    }
}
