//! Degrees of freedom in Fossen's order: tau = [X Y Z K M N], eta = [x y z phi theta psi].

use serde::{Deserialize, Serialize};

/// One degree of freedom. `index()` is its position in Fossen's 6-vectors
/// (eta = [x, y, z, phi, theta, psi] in NED, nu = [u, v, w, p, q, r] in body FRD).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dof {
    /// North position x / surge u / force X.
    X,
    /// East position y / sway v / force Y.
    Y,
    /// Down position z (depth) / heave w / force Z.
    Z,
    /// Roll phi / p / moment K.
    Roll,
    /// Pitch theta / q / moment M.
    Pitch,
    /// Heading psi / yaw rate r / moment N.
    Yaw,
}

impl Dof {
    /// All six, in Fossen's order.
    pub const ALL: [Dof; 6] = [Dof::X, Dof::Y, Dof::Z, Dof::Roll, Dof::Pitch, Dof::Yaw];

    /// Index into Fossen's 6-vectors.
    pub fn index(self) -> usize {
        match self {
            Dof::X => 0,
            Dof::Y => 1,
            Dof::Z => 2,
            Dof::Roll => 3,
            Dof::Pitch => 4,
            Dof::Yaw => 5,
        }
    }

    /// True for the angular DOFs (radians, N m).
    pub fn is_angular(self) -> bool {
        matches!(self, Dof::Roll | Dof::Pitch | Dof::Yaw)
    }

    /// Lower-case name as written in the TOML file.
    pub fn name(self) -> &'static str {
        match self {
            Dof::X => "x",
            Dof::Y => "y",
            Dof::Z => "z",
            Dof::Roll => "roll",
            Dof::Pitch => "pitch",
            Dof::Yaw => "yaw",
        }
    }
}
