//! Validation shared by the configurations of every crate.
//!
//! Every configuration struct deserialises with unknown keys rejected and then validates its
//! values; a bad value is reported as an [`InvalidConfig`] naming the key (relative to the
//! struct; the caller prefixes its own section, so the user sees `base.sim.max_linear_speed`).

use core::fmt;

/// A configuration value that cannot be used.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("`{key}`: {reason}")]
pub struct InvalidConfig {
    /// The dotted key path, for example `max_linear_speed` or `base.sim.max_linear_speed`.
    pub key: String,
    /// What is wrong with its value.
    pub reason: String,
}

impl InvalidConfig {
    /// An invalid value at `key`.
    pub fn new(key: impl Into<String>, reason: impl fmt::Display) -> Self {
        InvalidConfig {
            key: key.into(),
            reason: reason.to_string(),
        }
    }

    /// The same error with `prefix.` put in front of the key.
    #[must_use]
    pub fn within(mut self, prefix: &str) -> Self {
        if !prefix.is_empty() {
            self.key = if self.key.is_empty() {
                prefix.to_string()
            } else {
                format!("{prefix}.{}", self.key)
            };
        }
        self
    }
}

/// `value` must be finite and > 0.
pub fn positive(key: &str, value: f64) -> Result<(), InvalidConfig> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(InvalidConfig::new(
            key,
            format!("must be a positive number, got {value}"),
        ))
    }
}

/// `value` must be finite and >= 0.
pub fn non_negative(key: &str, value: f64) -> Result<(), InvalidConfig> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(InvalidConfig::new(
            key,
            format!("must be zero or positive, got {value}"),
        ))
    }
}

/// `value` must be finite and in `[min, max]`.
pub fn in_range(key: &str, value: f64, min: f64, max: f64) -> Result<(), InvalidConfig> {
    if value.is_finite() && (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(InvalidConfig::new(
            key,
            format!("must lie in [{min}, {max}], got {value}"),
        ))
    }
}

/// Every value must be finite.
pub fn finite(key: &str, values: &[f64]) -> Result<(), InvalidConfig> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(InvalidConfig::new(
            key,
            format!("must be finite numbers, got {values:?}"),
        ))
    }
}
