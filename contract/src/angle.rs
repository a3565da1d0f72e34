//! Angle conventions every producer of attitude shares (decision 0002): ZYX Euler angles from the
//! body-to-earth quaternion, and angles wrapped to the half-open circle.

/// ZYX `[roll, pitch, yaw]` of the unit quaternion `[w, x, y, z]` (body to earth).
pub fn euler_zyx(q: [f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

/// An angle in `(-pi, pi]`.
pub fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a - t * (a / t).round();
    if w <= -std::f64::consts::PI { w + t } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_keeps_angles_in_the_half_open_circle() {
        assert!((wrap(3.5) - (3.5 - std::f64::consts::TAU)).abs() < 1e-12);
        assert_eq!(wrap(std::f64::consts::PI), std::f64::consts::PI);
        assert_eq!(wrap(-std::f64::consts::PI), std::f64::consts::PI);
    }

    #[test]
    fn euler_of_a_pure_yaw() {
        let h: f64 = 0.3;
        let e = euler_zyx([h.cos(), 0.0, 0.0, h.sin()]);
        assert!(e[0].abs() < 1e-15 && e[1].abs() < 1e-15 && (e[2] - 0.6).abs() < 1e-12);
    }
}
