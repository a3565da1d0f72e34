//! Time is integer nanoseconds everywhere; float seconds exist only inside a law.

/// Nanoseconds per second.
pub const NS_PER_S: u64 = 1_000_000_000;

/// Seconds as `f64`, for laws and printing only.
pub fn ns_to_s(ns: u64) -> f64 {
    ns as f64 / NS_PER_S as f64
}

/// Converts a duration in seconds from a scenario file to nanoseconds, rounding to the nearest
/// nanosecond. `None` when the value is negative, not finite or too large for `u64`.
pub fn s_to_ns(s: f64) -> Option<u64> {
    let ns = (s * NS_PER_S as f64).round();
    (s.is_finite() && ns >= 0.0 && ns < u64::MAX as f64).then_some(ns as u64)
}

/// Period of a rate in Hz, when the rate divides one second into whole nanoseconds.
pub fn period_ns(rate_hz: u32) -> Option<u64> {
    (rate_hz > 0 && NS_PER_S.is_multiple_of(rate_hz as u64)).then(|| NS_PER_S / rate_hz as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions() {
        assert_eq!(s_to_ns(0.0001), Some(100_000));
        assert_eq!(s_to_ns(-1.0), None);
        assert_eq!(s_to_ns(f64::NAN), None);
        assert_eq!(period_ns(1000), Some(1_000_000));
        assert_eq!(period_ns(3), None);
        assert_eq!(period_ns(0), None);
    }
}
