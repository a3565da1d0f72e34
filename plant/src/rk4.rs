//! Classic fixed-step fourth-order Runge-Kutta over a fixed-size state.

use nalgebra::SVector;

/// One RK4 step of `x_dot = f(x)` over `h` seconds; inputs are held over the step (zero-order
/// hold), so `f` takes no time argument.
#[inline]
pub fn rk4<const N: usize>(
    x: &SVector<f64, N>,
    h: f64,
    mut f: impl FnMut(&SVector<f64, N>) -> SVector<f64, N>,
) -> SVector<f64, N> {
    let k1 = f(x);
    let k2 = f(&(x + k1 * (0.5 * h)));
    let k3 = f(&(x + k2 * (0.5 * h)));
    let k4 = f(&(x + k3 * h));
    x + (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exponential_decay_is_fourth_order() {
        // x' = -x from 1 over 1 s: the global error falls 16x when the step halves.
        let run = |n: u32| {
            let h = 1.0 / n as f64;
            let mut x = SVector::<f64, 1>::new(1.0);
            for _ in 0..n {
                x = rk4(&x, h, |x| -x);
            }
            (x[0] - (-1.0f64).exp()).abs()
        };
        let ratio = run(10) / run(20);
        assert!((ratio - 16.0).abs() < 1.0, "{ratio}");
    }
}
