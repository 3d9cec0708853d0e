//! Frames: NED and body-aligned coordinates of the controlled DOFs, and heading wrap.
//!
//! The design is made at psi = 0, where eta_dot = nu (paper eq. 3). To make it hold at any
//! heading the estimator and the laws work in *body-aligned* coordinates: with
//! T(psi) = blockdiag(R2(psi) on the (x, y) pair when both are controlled, 1 for z and yaw),
//! a NED vector v_n (positions, or NED velocities R(psi) nu) is v_b = T(psi)^T v_n in
//! body-aligned coordinates (Fossen 2021 eq. 2.40 restricted to the horizontal plane). A state
//! x = [eta; nu] (2n) is transformed with blockdiag(T, T).

use std::f64::consts::{PI, TAU};

use nalgebra::{DMatrix, DVector, Dim, Matrix, StorageMut, U1};

use crate::config::Dof;

use super::ControlError;

/// Wrap an angle to (-pi, pi]. A non-finite input stays non-finite.
pub fn wrap_pi(angle_rad: f64) -> f64 {
    let w = angle_rad.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

/// Where each controlled DOF sits in the n-vectors (order of `controller.dofs`).
#[derive(Debug, Clone, PartialEq)]
pub struct DofLayout {
    dofs: Vec<Dof>,
    /// Indices of x and y when both are controlled (the rotated pair).
    xy: Option<(usize, usize)>,
    yaw: Option<usize>,
}

impl DofLayout {
    /// Layout of `dofs`; each DOF at most once, at least one.
    pub fn new(dofs: &[Dof]) -> Result<DofLayout, ControlError> {
        if dofs.is_empty() {
            return Err(ControlError::NoDofs);
        }
        for (i, d) in dofs.iter().enumerate() {
            if dofs[..i].contains(d) {
                return Err(ControlError::DuplicateDof(d.name()));
            }
        }
        let pos = |d: Dof| dofs.iter().position(|&x| x == d);
        let xy = match (pos(Dof::X), pos(Dof::Y)) {
            (Some(ix), Some(iy)) => Some((ix, iy)),
            _ => None,
        };
        Ok(DofLayout {
            dofs: dofs.to_vec(),
            xy,
            yaw: pos(Dof::Yaw),
        })
    }

    /// Number of controlled DOFs n.
    pub fn n(&self) -> usize {
        self.dofs.len()
    }

    pub fn dofs(&self) -> &[Dof] {
        &self.dofs
    }

    /// Index of the heading in the n-vectors, if yaw is controlled.
    pub fn yaw_index(&self) -> Option<usize> {
        self.yaw
    }

    /// T(psi) (n x n): NED = T body.
    pub fn rotation(&self, psi_rad: f64) -> DMatrix<f64> {
        let mut t = DMatrix::zeros(self.n(), self.n());
        self.rotation_into(psi_rad, &mut t);
        t
    }

    /// blockdiag(T, T) (2n x 2n) for x = [eta; nu].
    pub fn state_rotation(&self, psi_rad: f64) -> DMatrix<f64> {
        let mut t = DMatrix::zeros(2 * self.n(), 2 * self.n());
        self.state_rotation_into(psi_rad, &mut t);
        t
    }

    /// [`rotation`](Self::rotation) into `t` (n x n), without allocating.
    pub fn rotation_into(&self, psi_rad: f64, t: &mut DMatrix<f64>) {
        t.fill_with_identity();
        self.set_plane_rotation(t, 0, psi_rad);
    }

    /// [`state_rotation`](Self::state_rotation) into `t` (2n x 2n), without allocating.
    pub fn state_rotation_into(&self, psi_rad: f64, t: &mut DMatrix<f64>) {
        t.fill_with_identity();
        self.set_plane_rotation(t, 0, psi_rad);
        self.set_plane_rotation(t, self.n(), psi_rad);
    }

    /// R2(psi) on the (x, y) pair of the block starting at row and column `off`.
    fn set_plane_rotation(&self, t: &mut DMatrix<f64>, off: usize, psi_rad: f64) {
        if let Some((ix, iy)) = self.xy {
            let (s, c) = psi_rad.sin_cos();
            let (i, j) = (off + ix, off + iy);
            t[(i, i)] = c;
            t[(i, j)] = -s;
            t[(j, i)] = s;
            t[(j, j)] = c;
        }
    }

    /// v_b = T(psi)^T v_n for an n-vector.
    pub fn ned_to_body(&self, v_ned: &DVector<f64>, psi_rad: f64) -> DVector<f64> {
        self.rotation(psi_rad).tr_mul(v_ned)
    }

    /// v_n = T(psi) v_b for an n-vector.
    pub fn body_to_ned(&self, v_body: &DVector<f64>, psi_rad: f64) -> DVector<f64> {
        self.rotation(psi_rad) * v_body
    }

    /// Wrap every angular entry of an n-vector (or the first n of a 2n state) to (-pi, pi].
    pub fn wrap_angles<R: Dim, S: StorageMut<f64, R>>(&self, v: &mut Matrix<f64, R, U1, S>) {
        for (x, d) in v.iter_mut().zip(&self.dofs) {
            if d.is_angular() {
                *x = wrap_pi(*x);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_takes_the_short_way() {
        // A step 3.0 -> -3.0 rad turns +0.283 rad, not -6.0.
        let turn = wrap_pi(-3.0 - 3.0);
        assert!((turn - (TAU - 6.0)).abs() < 1e-12, "got {turn}");
        assert!((wrap_pi(PI) - PI).abs() < 1e-15);
        assert!((wrap_pi(-PI) - PI).abs() < 1e-15);
        assert!(wrap_pi(f64::NAN).is_nan());
    }

    #[test]
    fn rotation_is_orthogonal_and_ned_equals_t_body() {
        let l = DofLayout::new(&[Dof::X, Dof::Y, Dof::Yaw]).unwrap();
        let t = l.rotation(0.7);
        let i = &t * t.transpose();
        assert!((i - DMatrix::identity(3, 3)).norm() < 1e-12);
        // Surge 1 m/s at heading 90 deg is 1 m/s east.
        let v_n = l.body_to_ned(&DVector::from_vec(vec![1.0, 0.0, 0.0]), PI / 2.0);
        assert!((v_n - DVector::from_vec(vec![0.0, 1.0, 0.0])).norm() < 1e-12);
    }

    #[test]
    fn four_dof_rotates_only_the_horizontal_pair() {
        let l = DofLayout::new(&[Dof::X, Dof::Y, Dof::Z, Dof::Yaw]).unwrap();
        let t = l.rotation(1.2);
        assert_eq!(t[(2, 2)], 1.0);
        assert_eq!(t[(3, 3)], 1.0);
        assert!((t[(0, 1)] + 1.2f64.sin()).abs() < 1e-15);
        let s = l.state_rotation(1.2);
        assert!((s.view((4, 4), (4, 4)) - &t).norm() < 1e-15);
        assert_eq!(l.yaw_index(), Some(3));
    }

    #[test]
    fn layout_rejects_duplicates() {
        assert!(DofLayout::new(&[Dof::X, Dof::X]).is_err());
        assert!(DofLayout::new(&[]).is_err());
        let l = DofLayout::new(&[Dof::X, Dof::Z, Dof::Yaw]).unwrap();
        // x without y: nothing to rotate.
        assert_eq!(l.rotation(1.0), DMatrix::identity(3, 3));
    }
}
