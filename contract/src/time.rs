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

/// Days since 1970-01-01 to a civil date `(year, month, day)` (Howard Hinnant's algorithm).
pub fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// A UTC time in ns since the Unix epoch as a person reads it: `2026-12-25 10:08:01.123 UTC`.
pub fn utc_text(ns: u64) -> String {
    let secs = ns / NS_PER_S;
    let (y, m, d) = civil_from_days((secs / 86_400) as i64);
    let s = secs % 86_400;
    let ms = ns % NS_PER_S / 1_000_000;
    format!("{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02}.{ms:03} UTC", s / 3600, s / 60 % 60, s % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_dates_read_as_dates() {
        assert_eq!(utc_text(0), "1970-01-01 00:00:00.000 UTC");
        assert_eq!(utc_text(1_798_193_281_123_456_789), "2026-12-25 10:08:01.123 UTC");
        assert_eq!(civil_from_days(-1), (1969, 12, 31));
        assert_eq!(civil_from_days(19_782), (2024, 2, 29));
    }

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
