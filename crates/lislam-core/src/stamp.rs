//! Timestamps with nanosecond resolution.
//!
//! Laser logs print stamps as decimal seconds (`976052905.167303`, `1.01893e+09`) or as
//! integer microseconds; ROS stamps are seconds + nanoseconds. An `f64` cannot hold a Unix
//! time to the nanosecond, so stamps are integer nanoseconds, parsed from the decimal text
//! without rounding and printed back with no digits lost.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A point in time, in integer nanoseconds since the log's epoch.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
pub struct Stamp(pub i64);

/// Why a decimal timestamp could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StampError {
    /// The text is not a decimal number.
    #[error("not a decimal number: {0:?}")]
    NotANumber(String),
    /// The value does not fit 64-bit nanoseconds (about +-292 years).
    #[error("timestamp out of range: {0:?}")]
    OutOfRange(String),
}

impl Stamp {
    /// From whole nanoseconds.
    pub const fn from_nanos(ns: i64) -> Self {
        Stamp(ns)
    }

    /// From whole microseconds.
    pub const fn from_micros(us: i64) -> Self {
        Stamp(us.saturating_mul(1000))
    }

    /// From seconds + nanoseconds (a ROS `time`).
    pub fn from_sec_nsec(sec: i64, nsec: u32) -> Self {
        Stamp(
            sec.saturating_mul(1_000_000_000)
                .saturating_add(i64::from(nsec)),
        )
    }

    /// Seconds as a float (for arithmetic where nanoseconds do not matter).
    pub fn as_secs_f64(self) -> f64 {
        // Split to keep the fractional part exact for large values.
        let s = self.0.div_euclid(1_000_000_000);
        let n = self.0.rem_euclid(1_000_000_000);
        s as f64 + n as f64 * 1e-9
    }

    /// Seconds from `earlier` to `self`.
    pub fn seconds_since(self, earlier: Stamp) -> f64 {
        (self.0 - earlier.0) as f64 * 1e-9
    }

    /// Parses decimal seconds (`12.5`, `-0.445999`, `1.01893e+09`) exactly to nanoseconds;
    /// digits beyond the ninth decimal are truncated.
    pub fn parse_seconds(text: &str) -> Result<Stamp, StampError> {
        let bad = || StampError::NotANumber(text.to_string());
        let range = || StampError::OutOfRange(text.to_string());
        let t = text.trim();
        let (neg, body) = match t.as_bytes().first() {
            Some(b'-') => (true, &t[1..]),
            Some(b'+') => (false, &t[1..]),
            _ => (false, t),
        };
        let (mantissa, exp) = match body.find(['e', 'E']) {
            Some(i) => {
                let e: i32 = body[i + 1..].parse().map_err(|_| bad())?;
                (&body[..i], e)
            }
            None => (body, 0),
        };
        let (int_part, frac_part) = match mantissa.find('.') {
            Some(i) => (&mantissa[..i], &mantissa[i + 1..]),
            None => (mantissa, ""),
        };
        if int_part.is_empty() && frac_part.is_empty() {
            return Err(bad());
        }
        if !int_part.bytes().all(|b| b.is_ascii_digit())
            || !frac_part.bytes().all(|b| b.is_ascii_digit())
        {
            return Err(bad());
        }
        // All digits as one integer D with the decimal point `frac_len - exp` places from
        // the right; nanoseconds = D * 10^(9 - frac_len + exp).
        let digits = format!("{int_part}{frac_part}");
        let digits = digits.trim_start_matches('0');
        let shift = 9 - frac_part.len() as i64 + i64::from(exp);
        let mut value: i128 = 0;
        let mut kept = digits.len() as i64;
        if shift < 0 {
            kept += shift;
        }
        for b in digits.bytes().take(kept.max(0) as usize) {
            value = value * 10 + i128::from(b - b'0');
            if value > i128::from(i64::MAX) * 10 {
                return Err(range());
            }
        }
        if shift > 0 {
            for _ in 0..shift {
                value *= 10;
                if value > i128::from(i64::MAX) {
                    return Err(range());
                }
            }
        }
        let v = i64::try_from(value).map_err(|_| range())?;
        Ok(Stamp(if neg { -v } else { v }))
    }
}

impl fmt::Display for Stamp {
    /// Decimal seconds with trailing zeros dropped (`32.9068`, `212.387282`, `5.0`).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let neg = self.0 < 0;
        let a = self.0.unsigned_abs();
        let s = a / 1_000_000_000;
        let n = a % 1_000_000_000;
        let mut frac = format!("{n:09}");
        while frac.len() > 1 && frac.ends_with('0') {
            frac.pop();
        }
        write!(f, "{}{}.{}", if neg { "-" } else { "" }, s, frac)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parses_log_stamps_exactly() {
        assert_eq!(
            Stamp::parse_seconds("976052905.167303").ok(),
            Some(Stamp(976_052_905_167_303_000))
        );
        assert_eq!(
            Stamp::parse_seconds("1.01893e+09").ok(),
            Some(Stamp(1_018_930_000_000_000_000))
        );
        assert_eq!(
            Stamp::parse_seconds("-0.445999").ok(),
            Some(Stamp(-445_999_000))
        );
        assert_eq!(Stamp::parse_seconds("0").ok(), Some(Stamp(0)));
        assert_eq!(Stamp::parse_seconds(".5").ok(), Some(Stamp(500_000_000)));
        assert_eq!(Stamp::parse_seconds("2.5e-3").ok(), Some(Stamp(2_500_000)));
        assert!(Stamp::parse_seconds("pippo").is_err());
        assert!(Stamp::parse_seconds("").is_err());
        assert!(Stamp::parse_seconds("1e30").is_err());
        assert!(Stamp::parse_seconds("1.2.3").is_err());
    }

    #[test]
    fn displays_without_losing_digits() {
        assert_eq!(Stamp(32_906_800_000).to_string(), "32.9068");
        assert_eq!(Stamp::from_micros(212_387_282).to_string(), "212.387282");
        assert_eq!(
            Stamp::from_sec_nsec(1_282_836_370, 970_123_456).to_string(),
            "1282836370.970123456"
        );
        assert_eq!(Stamp(5_000_000_000).to_string(), "5.0");
        assert_eq!(Stamp(-445_999_000).to_string(), "-0.445999");
    }

    proptest! {
        #[test]
        fn display_parse_round_trip(ns in -4_000_000_000_000_000_000i64..4_000_000_000_000_000_000i64) {
            let s = Stamp(ns);
            prop_assert_eq!(Stamp::parse_seconds(&s.to_string()).ok(), Some(s));
        }
    }
}
