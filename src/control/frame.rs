//! Frames: NED and body-aligned coordinates of the controlled DOFs, and heading wrap.
//!
//! The design is made at psi = 0, where eta_dot = nu (paper eq. 3). To make it hold at any
//! heading the estimator and the laws work in *body-aligned* coordinates: with
//! T(psi) = blockdiag(R2(psi) on the (x, y) pair when both are controlled, 1 for z and yaw),
//! a NED vector v_n (positions, or NED velocities R(psi) nu) is v_b = T(psi)^T v_n in
//! body-aligned coordinates (Fossen 2021 eq. 2.40 restricted to the horizontal plane). A state
//! x = [eta; nu] (2n) is transformed with blockdiag(T, T).

use std::f64::consts::{PI, TAU};

use nalgebra::{DMatrix, DVector};

use crate::config::Dof;
use crate::fixed::{by_dofs, cols_mut};

use super::ControlError;

/// Wrap an angle to (-pi, pi]. A non-finite input stays non-finite.
///
/// The numbers of `angle_rad.rem_euclid(TAU)` then `- TAU` above pi. Below 2 pi in magnitude
/// the remainder is the angle itself (fmod is exact and returns x for |x| < |y|), so the
/// library fmod (about 100 instructions, four calls a sample) runs only for larger angles.
#[inline]
pub fn wrap_pi(angle_rad: f64) -> f64 {
    let r = if angle_rad.abs() < TAU {
        angle_rad
    } else {
        angle_rad % TAU
    };
    let w = if r < 0.0 { r + TAU } else { r }; // rem_euclid: [0, 2 pi)
    if w > PI { w - TAU } else { w }
}

/// sin and cos of a heading, computed once and shared by the rotations of one step
/// (`psi_rad.sin_cos()`, so results are those of passing the angle).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadingTrig {
    pub sin: f64,
    pub cos: f64,
}

impl HeadingTrig {
    pub fn new(psi_rad: f64) -> HeadingTrig {
        let (sin, cos) = psi_rad.sin_cos();
        HeadingTrig { sin, cos }
    }
}

impl From<f64> for HeadingTrig {
    fn from(psi_rad: f64) -> HeadingTrig {
        HeadingTrig::new(psi_rad)
    }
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
        let mut t = DMatrix::identity(self.n(), self.n());
        if let Some((ix, iy)) = self.xy {
            let (s, c) = psi_rad.sin_cos();
            t[(ix, ix)] = c;
            t[(ix, iy)] = -s;
            t[(iy, ix)] = s;
            t[(iy, iy)] = c;
        }
        t
    }

    /// blockdiag(T, T) (2n x 2n) for x = [eta; nu].
    pub fn state_rotation(&self, psi_rad: f64) -> DMatrix<f64> {
        let n = self.n();
        let t = self.rotation(psi_rad);
        let mut out = DMatrix::zeros(2 * n, 2 * n);
        out.view_mut((0, 0), (n, n)).copy_from(&t);
        out.view_mut((n, n), (n, n)).copy_from(&t);
        out
    }
    /// In place, for the 2n-state rotation T_s = blockdiag(T, T) of [`state_rotation`]:
    /// `to_body` M <- T_s^T M T_s, else M <- T_s M T_s^T. T only mixes the (x, y) pair, so
    /// this is a plane rotation of two row pairs and two column pairs: the numbers of the
    /// dense products, at O(n) cost and without allocating.
    ///
    /// [`state_rotation`]: Self::state_rotation
    pub fn rotate_state_cov(
        &self,
        m: &mut DMatrix<f64>,
        psi: impl Into<HeadingTrig>,
        to_body: bool,
    ) {
        self.rotate_state_cov_slice(m.as_mut_slice(), psi.into(), to_body);
    }

    /// In place, n x n: `to_body` M <- T^T M T, else M <- T M T^T (see
    /// [`rotate_state_cov`](Self::rotate_state_cov)).
    pub fn rotate_cov(&self, m: &mut DMatrix<f64>, psi: impl Into<HeadingTrig>, to_body: bool) {
        self.rotate_cov_n_slice(m.as_mut_slice(), psi.into(), to_body);
    }

    /// [`rotate_state_cov`](Self::rotate_state_cov) on a column-major 2n x 2n slice.
    #[inline]
    pub fn rotate_state_cov_slice(&self, m: &mut [f64], psi: HeadingTrig, to_body: bool) {
        by_dofs!(self.n(), rotate_state_cov_fixed(self, m, psi, to_body));
    }

    /// [`rotate_cov`](Self::rotate_cov) on a column-major n x n slice.
    #[inline]
    pub fn rotate_cov_n_slice(&self, m: &mut [f64], psi: HeadingTrig, to_body: bool) {
        by_dofs!(self.n(), rotate_cov_n_fixed(self, m, psi, to_body));
    }

    /// The plane rotation of the (x, y) pair applied to rows and columns `off + ix`,
    /// `off + iy` of an R x R matrix given by its columns, for each offset.
    #[inline]
    pub fn rotate_cov_cols<const R: usize>(
        &self,
        m: &mut [[f64; R]; R],
        psi: HeadingTrig,
        to_body: bool,
        offs: &[usize],
    ) {
        let Some((ix, iy)) = self.xy else { return };
        let HeadingTrig { sin: s, cos: c } = psi;
        // T^T: (a, b) -> (c a + s b, -s a + c b); T: (a, b) -> (c a - s b, s a + c b)
        let s = if to_body { s } else { -s };
        for &off in offs {
            let (i, j) = (off + ix, off + iy);
            // rows i and j (column-major: one pair per column)
            for col in m.iter_mut() {
                let (a, b) = (col[i], col[j]);
                col[i] = c * a + s * b;
                col[j] = -s * a + c * b;
            }
            // columns i and j
            let [col_i, col_j] = m
                .get_disjoint_mut([i, j])
                .expect("x and y are two DOFs of the layout");
            for (x, y) in col_i.iter_mut().zip(col_j.iter_mut()) {
                let (a, b) = (*x, *y);
                *x = c * a + s * b;
                *y = -s * a + c * b;
            }
        }
    }

    /// In place: `to_body` v <- T_s^T v, else v <- T_s v (see [`rotate_state_cov`]).
    ///
    /// [`rotate_state_cov`]: Self::rotate_state_cov
    pub fn rotate_state_vec(
        &self,
        v: &mut DVector<f64>,
        psi: impl Into<HeadingTrig>,
        to_body: bool,
    ) {
        self.rotate_state_slice(v.as_mut_slice(), psi.into(), to_body);
    }

    /// [`rotate_state_vec`](Self::rotate_state_vec) on a 2n slice.
    #[inline]
    pub fn rotate_state_slice(&self, v: &mut [f64], psi: HeadingTrig, to_body: bool) {
        let (eta, nu) = v.split_at_mut(self.n());
        self.rotate_slice(eta, psi, to_body);
        self.rotate_slice(nu, psi, to_body);
    }

    /// v_b = T(psi)^T v_n for an n-vector.
    pub fn ned_to_body(&self, v_ned: &DVector<f64>, psi: impl Into<HeadingTrig>) -> DVector<f64> {
        self.rotate_pair(v_ned, psi, true)
    }

    /// v_n = T(psi) v_b for an n-vector.
    pub fn body_to_ned(&self, v_body: &DVector<f64>, psi: impl Into<HeadingTrig>) -> DVector<f64> {
        self.rotate_pair(v_body, psi, false)
    }

    /// T^T v (`to_body`) or T v for an n-vector, as a plane rotation of the (x, y) pair
    /// (the numbers of the dense product with [`rotation`](Self::rotation), one allocation).
    fn rotate_pair(
        &self,
        v: &DVector<f64>,
        psi: impl Into<HeadingTrig>,
        to_body: bool,
    ) -> DVector<f64> {
        let mut out = v.clone();
        self.rotate_vec(&mut out, psi, to_body);
        out
    }

    /// [`ned_to_body`](Self::ned_to_body) (`to_body`) or [`body_to_ned`](Self::body_to_ned)
    /// in place, for an n-vector.
    pub fn rotate_vec(&self, v: &mut DVector<f64>, psi: impl Into<HeadingTrig>, to_body: bool) {
        debug_assert_eq!(v.len(), self.n());
        self.rotate_slice(v.as_mut_slice(), psi.into(), to_body);
    }

    /// [`rotate_vec`](Self::rotate_vec) on an n slice.
    #[inline]
    pub fn rotate_slice(&self, v: &mut [f64], psi: HeadingTrig, to_body: bool) {
        if let Some((ix, iy)) = self.xy {
            let HeadingTrig { sin: s, cos: c } = psi;
            let s = if to_body { s } else { -s };
            let (a, b) = (v[ix], v[iy]);
            v[ix] = c * a + s * b;
            v[iy] = -s * a + c * b;
        }
    }

    /// Wrap every angular entry of an n-vector (or the first n of a 2n state) to (-pi, pi].
    pub fn wrap_angles(&self, v: &mut DVector<f64>) {
        self.wrap_angles_slice(v.as_mut_slice());
    }

    /// [`wrap_angles`](Self::wrap_angles) on a slice.
    #[inline]
    pub fn wrap_angles_slice(&self, v: &mut [f64]) {
        for (x, d) in v.iter_mut().zip(&self.dofs) {
            if d.is_angular() {
                *x = wrap_pi(*x);
            }
        }
    }
}

fn rotate_state_cov_fixed<const N: usize, const M: usize>(
    layout: &DofLayout,
    m: &mut [f64],
    psi: HeadingTrig,
    to_body: bool,
) {
    layout.rotate_cov_cols(cols_mut::<M, M>(m), psi, to_body, &[0, N]);
}

fn rotate_cov_n_fixed<const N: usize, const M: usize>(
    layout: &DofLayout,
    m: &mut [f64],
    psi: HeadingTrig,
    to_body: bool,
) {
    layout.rotate_cov_cols(cols_mut::<N, N>(m), psi, to_body, &[0]);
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
    fn wrap_gives_the_numbers_of_rem_euclid() {
        let reference = |a: f64| {
            let w = a.rem_euclid(TAU);
            if w > PI { w - TAU } else { w }
        };
        let mut cases = vec![
            0.0,
            -0.0,
            PI,
            -PI,
            TAU,
            -TAU,
            TAU.next_down(),
            (-TAU).next_up(),
            f64::MIN_POSITIVE,
            -5e-324,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        // a deterministic spread over +-40 rad and its neighbours of 2 pi multiples
        let mut x = 0.123_456_789_f64;
        for k in 0..20_000 {
            x = (x * 9_301.0 + 0.497).fract();
            cases.push((x - 0.5) * 80.0);
            cases.push((k as f64 - 10_000.0) * TAU / 1_000.0);
        }
        for a in cases {
            assert_eq!(wrap_pi(a).to_bits(), reference(a).to_bits(), "angle {a:e}");
        }
        assert!(wrap_pi(f64::NAN).is_nan() && reference(f64::NAN).is_nan());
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

    #[test]
    fn in_place_state_rotation_matches_the_dense_products() {
        for dofs in [
            &[Dof::X, Dof::Y, Dof::Yaw][..],
            &[Dof::Z, Dof::Yaw, Dof::Y, Dof::X][..],
        ] {
            let l = DofLayout::new(dofs).unwrap();
            let n2 = 2 * l.n();
            let m = DMatrix::from_fn(n2, n2, |i, j| ((i * 7 + j * 3) % 11) as f64 - 5.0);
            let v = DVector::from_fn(n2, |i, _| i as f64 - 2.5);
            let psi = 0.83;
            let t = l.state_rotation(psi);
            let (mut mb, mut mn) = (m.clone(), m.clone());
            l.rotate_state_cov(&mut mb, psi, true);
            l.rotate_state_cov(&mut mn, psi, false);
            assert!((mb - t.transpose() * &m * &t).amax() < 1e-12);
            assert!((mn - &t * &m * t.transpose()).amax() < 1e-12);
            let (mut vb, mut vn) = (v.clone(), v.clone());
            l.rotate_state_vec(&mut vb, psi, true);
            l.rotate_state_vec(&mut vn, psi, false);
            assert!((vb - t.transpose() * &v).amax() < 1e-12);
            assert!((vn - &t * &v).amax() < 1e-12);
            let r = l.rotation(psi);
            let small = m.view((0, 0), (l.n(), l.n())).into_owned();
            let mut sb = small.clone();
            l.rotate_cov(&mut sb, psi, false);
            assert!((sb - &r * &small * r.transpose()).amax() < 1e-12);
        }
    }
}
