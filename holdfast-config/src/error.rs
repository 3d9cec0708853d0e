//! One error type for every configuration problem: file, key and reason.

use std::fmt;

/// A configuration error. Displayed as `FILE: KEY: REASON` so a user can go straight to it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct ConfigError {
    /// The file (or `<built-in default>`).
    pub file: String,
    /// The dotted key path, e.g. `vehicle.thrusters[2].axis` (empty for file-level errors).
    pub key: String,
    /// What is wrong, in words.
    pub reason: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}: {}", self.file, self.reason)
        } else {
            write!(f, "{}: {}: {}", self.file, self.key, self.reason)
        }
    }
}

/// Builds errors for one file while validating it.
#[derive(Debug, Clone)]
pub(crate) struct Ctx {
    pub file: String,
}

impl Ctx {
    pub fn err(&self, key: impl Into<String>, reason: impl Into<String>) -> ConfigError {
        ConfigError {
            file: self.file.clone(),
            key: key.into(),
            reason: reason.into(),
        }
    }

    /// `value` must be finite and inside [lo, hi].
    pub fn range(&self, key: &str, value: f64, lo: f64, hi: f64) -> Result<f64, ConfigError> {
        if !value.is_finite() {
            return Err(self.err(key, format!("must be a finite number, got {value}")));
        }
        if value < lo || value > hi {
            return Err(self.err(key, format!("must be in [{lo}, {hi}], got {value}")));
        }
        Ok(value)
    }

    /// `value` must be finite and strictly positive.
    pub fn positive(&self, key: &str, value: f64) -> Result<f64, ConfigError> {
        if !value.is_finite() || value <= 0.0 {
            return Err(self.err(key, format!("must be a finite number > 0, got {value}")));
        }
        Ok(value)
    }

    /// `value` must be finite and >= 0.
    pub fn non_negative(&self, key: &str, value: f64) -> Result<f64, ConfigError> {
        if !value.is_finite() || value < 0.0 {
            return Err(self.err(key, format!("must be a finite number >= 0, got {value}")));
        }
        Ok(value)
    }

    /// Every entry finite and inside [lo, hi]; `key[i]` named on failure.
    pub fn each(&self, key: &str, values: &[f64], lo: f64, hi: f64) -> Result<(), ConfigError> {
        for (i, v) in values.iter().enumerate() {
            self.range(&format!("{key}[{i}]"), *v, lo, hi)?;
        }
        Ok(())
    }

    /// Every entry finite and > 0.
    pub fn each_positive(&self, key: &str, values: &[f64]) -> Result<(), ConfigError> {
        for (i, v) in values.iter().enumerate() {
            self.positive(&format!("{key}[{i}]"), *v)?;
        }
        Ok(())
    }
}
