//! The primitives the attitude and the position loops both build their laws on: the switching
//! functions [`sat`] and [`sgn`], the [`Pid`] of eq 7.1, and the [`registry`] that plug-in laws of
//! either loop are registered in. Pure functions of their inputs and state: no IO, no clock.
//!
//! ```
//! use control_core::{sat, sgn};
//! assert_eq!((sat(2.5), sat(-0.25), sgn(0.0), sgn(-3.0)), (1.0, -0.25, 0.0, -1.0));
//! ```

pub mod pid;
pub mod registry;

pub use pid::Pid;

/// `sat(x) = clip(x, -1, 1)` (eq 5.1; the printed `|s/eps| <= eps` means `<= 1`).
#[inline]
pub fn sat(x: f64) -> f64 {
    x.clamp(-1.0, 1.0)
}

/// `sgn` with `sgn(0) = 0` (eq 4.9).
#[inline]
pub fn sgn(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}
