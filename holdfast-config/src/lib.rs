//! holdfast's configuration: one TOML file describes a vehicle set-up for both binaries
//! (`holdfast` and `holdfast-sitl`). Parsed with serde (`deny_unknown_fields`) and validated
//! once into domain types; every error names the file, the key and the reason.
//!
//! This is its own crate so the simulator can read the same file without depending on the
//! daemon (the SITL is the test oracle and must stay independent of it).

pub mod dof;
pub mod domain;
pub mod error;
mod schema;

pub use dof::Dof;
pub use domain::*;
pub use error::ConfigError;
