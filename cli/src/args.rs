//! Checked command-line values: durations and rates within the range a command can use.
//!
//! `Duration::from_secs_f64` panics on a negative, non-finite or huge value, so every duration
//! and rate flag goes through these parsers (as a clap `value_parser`) and a value outside its
//! range is refused before the command starts, naming the range.

use std::time::Duration;

/// The longest run any command accepts: one week, s.
pub const MAX_RUN_SECONDS: f64 = 7.0 * 86_400.0;
/// The longest timeout any command accepts: one hour, s.
pub const MAX_TIMEOUT_SECONDS: f64 = 3_600.0;

/// `text` as seconds in `(min, max]` when `min` is 0, else `[min, max]`.
///
/// # Errors
/// A message naming the accepted range when `text` is not a number or lies outside it.
pub fn seconds_in(text: &str, min: f64, max: f64) -> Result<Duration, String> {
    let value: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a number of seconds"))?;
    let above_min = if min == 0.0 {
        value > 0.0
    } else {
        value >= min
    };
    if !(value.is_finite() && above_min && value <= max) {
        let low = if min == 0.0 {
            "above 0".to_string()
        } else {
            format!("at least {min}")
        };
        return Err(format!(
            "{value} s is outside the accepted range: {low} and at most {max} s"
        ));
    }
    Ok(Duration::from_secs_f64(value))
}

/// A run length: more than 0 s, at most [`MAX_RUN_SECONDS`]. For `#[arg(value_parser = run_seconds)]`.
///
/// # Errors
/// As [`seconds_in`].
pub fn run_seconds(text: &str) -> Result<Duration, String> {
    seconds_in(text, 0.0, MAX_RUN_SECONDS)
}

/// A timeout or a hold: more than 0 s, at most [`MAX_TIMEOUT_SECONDS`].
///
/// # Errors
/// As [`seconds_in`].
pub fn timeout_seconds(text: &str) -> Result<Duration, String> {
    seconds_in(text, 0.0, MAX_TIMEOUT_SECONDS)
}

/// `text` as a rate in Hz within `[min, max]`.
///
/// # Errors
/// A message naming the accepted range when `text` is not a number or lies outside it.
pub fn hertz_in(text: &str, min: f64, max: f64) -> Result<f64, String> {
    let value: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a rate in Hz"))?;
    if !(value.is_finite() && value >= min && value <= max) {
        return Err(format!(
            "{value} Hz is outside the accepted range [{min}, {max}] Hz"
        ));
    }
    Ok(value)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn a_duration_outside_its_range_is_refused_with_the_range() {
        assert_eq!(run_seconds("2.5").unwrap(), Duration::from_millis(2500));
        for bad in ["0", "-1", "nan", "inf", "1e300", "ten"] {
            let error = run_seconds(bad).unwrap_err();
            assert!(
                error.contains(bad) || error.contains("range"),
                "{bad}: {error}"
            );
        }
        assert!(run_seconds("1e300").unwrap_err().contains("604800"));
        assert!(timeout_seconds("3601").is_err());
        assert_eq!(
            seconds_in("0.5", 0.5, 1.0).unwrap(),
            Duration::from_millis(500)
        );
        assert!(
            seconds_in("0.4", 0.5, 1.0)
                .unwrap_err()
                .contains("at least 0.5")
        );
    }

    #[test]
    fn a_rate_outside_its_range_is_refused() {
        assert_eq!(hertz_in("100", 1.0, 1000.0).unwrap(), 100.0);
        assert!(hertz_in("0", 1.0, 1000.0).is_err());
        assert!(
            hertz_in("1e9", 1.0, 1000.0)
                .unwrap_err()
                .contains("[1, 1000]")
        );
    }
}
