//! The operating point a design is made for (current and held heading), and the design at
//! it. Stand-in: the design at any operating point is the still-water design of the
//! configuration until the design at the operating point replaces this file.

use super::{Design, DesignError, for_config};
use crate::config::Config;

/// Where the design is linearized: the current and the heading held.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatingPoint {
    /// Current speed, m/s (>= 0).
    pub current_speed_mps: f64,
    /// Direction the current flows toward, rad from north (NED).
    pub current_toward_rad: f64,
    /// The heading held, rad (NED).
    pub heading_rad: f64,
}

impl OperatingPoint {
    /// No current, holding `heading_rad`.
    pub fn still_water(heading_rad: f64) -> OperatingPoint {
        OperatingPoint {
            current_speed_mps: 0.0,
            current_toward_rad: 0.0,
            heading_rad,
        }
    }
}

/// The design at `op` (for now the still-water design of `config`).
pub fn for_operating_point(config: &Config, op: &OperatingPoint) -> Result<Design, DesignError> {
    let _ = op;
    for_config(config)
}
