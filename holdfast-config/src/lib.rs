//! holdfast's configuration: one TOML file describes a vehicle set-up for both binaries
//! (`holdfast` and `holdfast-sitl`). Parsed with serde (`deny_unknown_fields`) and validated
//! once into domain types; every error names the file, the key and the reason.

pub mod dof;

pub use dof::Dof;
