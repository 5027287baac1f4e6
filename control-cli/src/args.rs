//! Value parsers shared by the subcommands' flags: a bad number is refused by clap (exit 2)
//! with what is allowed, before anything connects or computes.

use std::time::Duration;

/// The longest wait a flag may ask for: about 11.6 days. `Duration` itself overflows near
/// 1.8e19 s, and no operator means a wait longer than this.
pub const MAX_SECONDS: f64 = 1e6;

/// Seconds: finite, not negative, at most [`MAX_SECONDS`] (`inf`, `NaN`, `-1` are refused).
pub fn seconds(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a number of seconds"))?;
    if !(0.0..=MAX_SECONDS).contains(&v) {
        return Err(format!(
            "`{text}` seconds is out of range: allowed 0 to {MAX_SECONDS:e} (finite)"
        ));
    }
    // -0 reads as 0.
    Ok(v.max(0.0))
}

/// A positive finite rate or factor, at most 1e6 (frames per second, replay speed, steps).
pub fn positive(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a number"))?;
    if !v.is_finite() || v <= 0.0 || v > 1e6 {
        return Err(format!(
            "`{text}` is out of range: allowed a finite number in (0, 1e6]"
        ));
    }
    Ok(v)
}

/// Zero (as fast as possible) or a positive finite factor, at most 1e6 (replay `--rate`).
pub fn rate(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a number"))?;
    if !(0.0..=1e6).contains(&v) {
        return Err(format!(
            "`{text}` is out of range: allowed 0 (as fast as possible) or a finite number up to 1e6"
        ));
    }
    Ok(v.max(0.0))
}

/// A `Duration` from seconds that never panics: non-finite or negative input saturates
/// (what the parsers above let through is always in range; this guards computed values).
pub fn duration(seconds: f64) -> Duration {
    if seconds.is_nan() || seconds <= 0.0 {
        Duration::ZERO
    } else {
        Duration::try_from_secs_f64(seconds).unwrap_or(Duration::MAX)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hostile_seconds_are_refused() {
        for bad in ["inf", "-inf", "NaN", "-1", "1e308", "", "x", "1e7"] {
            assert!(seconds(bad).is_err(), "{bad}");
        }
        assert_eq!(seconds("-0").unwrap().to_bits(), 0.0f64.to_bits());
        assert_eq!(seconds("2.5").unwrap(), 2.5);
        assert!(positive("0").is_err());
        assert!(rate("0").is_ok());
        assert!(rate("NaN").is_err());
        assert_eq!(duration(f64::INFINITY), Duration::MAX);
        assert_eq!(duration(f64::NAN), Duration::ZERO);
        assert_eq!(duration(-3.0), Duration::ZERO);
    }
}
