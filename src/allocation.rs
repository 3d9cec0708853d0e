//! Thrust allocation: generalized force tau on the controlled DOFs -> thruster forces and
//! normalized commands (Fossen 2021 sec. 11.2.2), with saturation flags back to the control
//! law and a healthy-thruster mask.
//!
//! # Method
//! T is the n x m block of the thrust configuration matrix (rows: the controlled DOFs in
//! `dofs` order; columns: the healthy thrusters, in config order). The unconstrained solution
//! is the weighted pseudo-inverse (Fossen 2021 sec. 11.2.2; equation number not checked here)
//! f = W⁻¹Tᵀ(T W⁻¹Tᵀ)⁻¹ τ, minimizing fᵀ W f subject to T f = τ,
//! with W = diag(1 / c_i²), c_i = min(max_forward_n, max_reverse_n): it minimizes the sum of
//! squared normalized commands Σ (f_i / c_i)², so a stronger thruster carries proportionally
//! more. It is computed once (and again on a health change) as W^{-1/2} (T W^{-1/2})⁺ by SVD,
//! which equals the formula above when T has full row rank and is better conditioned.
//!
//! # Saturation
//! The DOFs split into independent groups: DOFs that share no healthy thruster (the BlueROV2
//! Heavy's {z} on the vertical thrusters and {x, y, yaw} on the horizontal ones). Within a
//! group, if any thruster would exceed its (asymmetric) limit, the heading comes first: the
//! yaw moment is met in full and the force of the group's other DOFs is scaled down (the same
//! direction, shorter) until every thruster is within its limit; if the yaw moment alone is
//! beyond them it is shortened to their limit and the others get nothing. A group without yaw
//! has its whole force vector scaled down by the largest ratio. Every DOF left short is
//! flagged saturated (ArduPilot AC_PID limit flags, PX4 unallocated torque). A surge demand
//! beyond capacity therefore costs neither depth hold nor heading: a vehicle swung off its
//! heading in a current meets a larger Munk moment and a broader side, and with a dead
//! thruster that load took the remaining three past their limits for good.
//!
//! Not done: using the null space to reach a larger scale before shrinking (an LP), thruster
//! deadband compensation, and the moments the horizontal thrusters put into uncontrolled
//! DOFs (roll/pitch are left to the restoring moments).

use nalgebra::{DMatrix, DVector, DVectorView};
use thiserror::Error;

use crate::config::{Dof, Vehicle};

/// Entries of T at or below this fraction of its largest entry count as zero when grouping.
const COUPLING_TOLERANCE: f64 = 1e-12;
/// Singular values below this fraction of the largest count as zero (rank test).
const RANK_TOLERANCE: f64 = 1e-9;

/// Why an allocator cannot be built or re-built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AllocationError {
    #[error("no controlled DOFs given")]
    NoDofs,
    #[error("controlled DOF `{0}` is listed twice")]
    DuplicateDof(&'static str),
    #[error("the vehicle has no thrusters")]
    NoThrusters,
    #[error("thruster {index} has a limit that is not a positive finite number")]
    BadLimit { index: usize },
    #[error("healthy mask has {got} entries but the vehicle has {expected} thrusters")]
    MaskLength { expected: usize, got: usize },
    #[error(
        "the {healthy} healthy thrusters cannot produce the controlled DOFs {dofs:?} (rank {rank} < {n})"
    )]
    RankDeficient {
        healthy: usize,
        dofs: Vec<&'static str>,
        rank: usize,
        n: usize,
    },
}

/// Why one allocation produced zero commands instead of an answer to the demand.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AllocationFault {
    /// τ held a NaN or an infinity.
    NonFiniteDemand,
    /// τ had the wrong number of entries.
    WrongLength { expected: usize, got: usize },
}

/// The result of one allocation.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Allocation {
    /// Thruster forces, N, in config order (0 for unhealthy thrusters).
    pub forces_n: Vec<f64>,
    /// Normalized commands in [-1, 1]: f / max_forward_n for f ≥ 0, f / max_reverse_n for f < 0.
    pub commands: Vec<f64>,
    /// Per controlled DOF (in `dofs` order): the demand was not met in full.
    pub saturated_dofs: Vec<bool>,
    /// Smallest scale applied to any DOF's demand, in [0, 1]; 1 = demand met in full.
    pub scale: f64,
    /// τ the forces produce on the controlled DOFs, N or N m (T f).
    pub achieved_tau: DVector<f64>,
    /// Set when the demand was refused (then every command is zero and `scale` is 0).
    pub fault: Option<AllocationFault>,
}

/// DOFs (row indices) and thrusters (column indices) that couple only among themselves.
#[derive(Debug, Clone)]
struct Group {
    dofs: Vec<usize>,
    thrusters: Vec<usize>,
    /// Weighted pseudo-inverse of this block, thrusters.len() x dofs.len().
    pinv: DMatrix<f64>,
    /// Index in `dofs` of yaw when the group holds it with other DOFs: met first when the
    /// group saturates ([`Allocator::heading_first`]).
    heading: Option<usize>,
}

/// Weighted pseudo-inverse allocator over the healthy thrusters.
#[derive(Debug, Clone)]
pub struct Allocator {
    dofs: Vec<Dof>,
    /// n x m rows of the thrust configuration matrix for `dofs`, all thrusters.
    t: DMatrix<f64>,
    max_forward_n: Vec<f64>,
    max_reverse_n: Vec<f64>,
    healthy: Vec<bool>,
    groups: Vec<Group>,
}

impl Allocator {
    /// Builds the allocator for `dofs` (in the order τ will use), all thrusters healthy.
    pub fn new(vehicle: &Vehicle, dofs: &[Dof]) -> Result<Allocator, AllocationError> {
        if dofs.is_empty() {
            return Err(AllocationError::NoDofs);
        }
        for (i, d) in dofs.iter().enumerate() {
            if dofs[..i].contains(d) {
                return Err(AllocationError::DuplicateDof(d.name()));
            }
        }
        let m = vehicle.thrusters.len();
        if m == 0 {
            return Err(AllocationError::NoThrusters);
        }
        for (index, th) in vehicle.thrusters.iter().enumerate() {
            let ok = |v: f64| v.is_finite() && v > 0.0;
            if !ok(th.max_forward_n) || !ok(th.max_reverse_n) {
                return Err(AllocationError::BadLimit { index });
            }
        }
        let full = vehicle.thrust_configuration();
        let t = DMatrix::from_fn(dofs.len(), m, |i, j| full[(dofs[i].index(), j)]);
        let mut a = Allocator {
            dofs: dofs.to_vec(),
            t,
            max_forward_n: vehicle.thrusters.iter().map(|t| t.max_forward_n).collect(),
            max_reverse_n: vehicle.thrusters.iter().map(|t| t.max_reverse_n).collect(),
            healthy: vec![true; m],
            groups: Vec::new(),
        };
        a.groups = a.build_groups(&a.healthy)?;
        Ok(a)
    }

    /// Marks thrusters healthy or not (config order) and recomputes the pseudo-inverse over
    /// the healthy ones. On error nothing changes.
    pub fn set_healthy(&mut self, healthy: &[bool]) -> Result<(), AllocationError> {
        if healthy.len() != self.t.ncols() {
            return Err(AllocationError::MaskLength {
                expected: self.t.ncols(),
                got: healthy.len(),
            });
        }
        let groups = self.build_groups(healthy)?;
        self.healthy = healthy.to_vec();
        self.groups = groups;
        Ok(())
    }

    /// The controlled DOFs, in the order of τ.
    pub fn dofs(&self) -> &[Dof] {
        &self.dofs
    }

    /// Number of thrusters (healthy or not).
    pub fn thruster_count(&self) -> usize {
        self.t.ncols()
    }

    /// The current health mask, config order.
    pub fn healthy(&self) -> &[bool] {
        &self.healthy
    }

    /// T: the n x m rows of the thrust configuration matrix for the controlled DOFs.
    pub fn configuration_matrix(&self) -> &DMatrix<f64> {
        &self.t
    }

    /// The m x n weighted pseudo-inverse in use (zero rows for unhealthy thrusters).
    pub fn pseudo_inverse(&self) -> DMatrix<f64> {
        let mut p = DMatrix::zeros(self.t.ncols(), self.t.nrows());
        for g in &self.groups {
            for (a, &th) in g.thrusters.iter().enumerate() {
                for (b, &d) in g.dofs.iter().enumerate() {
                    p[(th, d)] = g.pinv[(a, b)];
                }
            }
        }
        p
    }

    /// Allocates τ (n entries, body frame, N or N m, in `dofs` order). Never panics; a
    /// non-finite or wrongly sized τ gives zero commands and `fault` set.
    pub fn allocate(&self, tau: &DVector<f64>) -> Allocation {
        let mut out = Allocation::default();
        self.allocate_into(tau, &mut out);
        out
    }

    /// [`allocate`](Self::allocate) into `out`, reusing its vectors (the control loop's
    /// call: no allocation once `out` has been filled once).
    pub fn allocate_into(&self, tau: &DVector<f64>, out: &mut Allocation) {
        let n = self.t.nrows();
        let m = self.t.ncols();
        refill(&mut out.forces_n, m, 0.0);
        refill(&mut out.commands, m, 0.0);
        refill(&mut out.saturated_dofs, n, false);
        crate::control::ensure_len(&mut out.achieved_tau, n);
        out.achieved_tau.fill(0.0);
        let tau = tau.as_slice();
        let fault = if tau.len() != n {
            Some(AllocationFault::WrongLength {
                expected: n,
                got: tau.len(),
            })
        } else if tau.iter().any(|v| !v.is_finite()) {
            Some(AllocationFault::NonFiniteDemand)
        } else {
            None
        };
        if fault.is_some() {
            // Zero output for a refused demand.
            out.scale = 0.0;
            out.fault = fault;
            return;
        }
        out.fault = None;
        // The forces before the clamp go where the final ones will.
        let forces = &mut out.forces_n[..];
        let saturated = &mut out.saturated_dofs[..];
        let mut scale_min: f64 = 1.0;
        for g in &self.groups {
            // The group's demand scaled to max |tau_i| = 1, so that a huge finite demand
            // cannot overflow to inf or NaN (at most six DOFs: it fits on the stack).
            let mut unit = [0.0f64; 6];
            let unit = &mut unit[..g.dofs.len()];
            for (u, &d) in unit.iter_mut().zip(&g.dofs) {
                *u = tau[d];
            }
            let k = unit.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if k == 0.0 {
                continue;
            }
            unit.iter_mut().for_each(|u| *u /= k);
            let unit = DVectorView::from_slice(unit, unit.len());
            // f_unit = pinv (tau / k), into the group's own thrusters (groups are disjoint)
            let mut ratio_unit: f64 = 0.0;
            for (a, &th) in g.thrusters.iter().enumerate() {
                let f = g.pinv.row(a).tr_dot(&unit);
                forces[th] = f;
                ratio_unit = ratio_unit.max(self.load_ratio(th, f));
            }
            let scale = if k * ratio_unit <= 1.0 || ratio_unit <= 0.0 {
                for &th in &g.thrusters {
                    forces[th] *= k;
                }
                1.0
            } else if let Some(p) = g.heading.filter(|&p| unit[p] != 0.0) {
                self.heading_first(g, p, &unit, k, forces, saturated, tau)
            } else {
                // The largest thruster load decides: shrink the whole group's force vector
                // so that it sits on its limit (same direction, shorter). ratio_unit > 0
                // because T f_unit = tau / k != 0.
                for &th in &g.thrusters {
                    forces[th] /= ratio_unit;
                }
                for &d in &g.dofs {
                    saturated[d] = tau[d] != 0.0;
                }
                1.0 / (k * ratio_unit)
            };
            scale_min = scale_min.min(scale);
        }
        // Commands clamped to [-1, 1] (only round-off is clipped), forces from the commands.
        for (i, (f, c)) in forces.iter_mut().zip(&mut out.commands).enumerate() {
            *c = (*f / self.limit_for(i, *f)).clamp(-1.0, 1.0);
            *f = *c * self.limit_for(i, *c);
        }
        // achieved tau = T f
        let forces = DVectorView::from_slice(&out.forces_n, m);
        out.achieved_tau.gemv(1.0, &self.t, &forces, 0.0);
        out.scale = scale_min;
    }

    /// Saturation of a group that holds the heading: the yaw moment is met first and the
    /// other DOFs' force (same direction) is shortened to what the thrusters have left. A
    /// vehicle that cannot keep its heading in a current turns off it, and the Munk moment and
    /// the broader side then ask more of thrusters that are already at their limit: with a
    /// dead thruster the three left saturate, a whole-vector scale cut the yaw moment with
    /// the rest and the vehicle was swept off station. If the yaw demand alone is beyond the
    /// thrusters, it is shortened to their limit and the other DOFs get nothing. `f_unit`
    /// (in `forces`) is the group's answer to `unit` = tau / k; returns the smallest scale.
    #[allow(clippy::too_many_arguments)]
    fn heading_first(
        &self,
        g: &Group,
        p: usize,
        unit: &DVectorView<f64>,
        k: f64,
        forces: &mut [f64],
        saturated: &mut [bool],
        tau: &[f64],
    ) -> f64 {
        let heading_force = |a: usize| g.pinv[(a, p)] * unit[p];
        let ratio_h = g.thrusters.iter().enumerate().fold(0.0f64, |m, (a, &th)| {
            m.max(self.load_ratio(th, heading_force(a)))
        });
        for (b, &d) in g.dofs.iter().enumerate() {
            saturated[d] = b != p && tau[d] != 0.0;
        }
        if k * ratio_h >= 1.0 {
            saturated[g.dofs[p]] = true;
            for (a, &th) in g.thrusters.iter().enumerate() {
                forces[th] = heading_force(a) / ratio_h;
            }
            return 0.0;
        }
        // The largest s in [0, 1] with f_h + s f_r within every limit (in units of k: a huge
        // demand cannot overflow); s = 0 is within them because k ratio_h < 1.
        let mut s: f64 = 1.0;
        for (a, &th) in g.thrusters.iter().enumerate() {
            let fh = heading_force(a);
            let fr = forces[th] - fh;
            let room = if fr > 0.0 {
                self.max_forward_n[th] / k - fh
            } else {
                -self.max_reverse_n[th] / k - fh
            };
            if fr != 0.0 {
                s = s.min((room / fr).max(0.0));
            }
        }
        for (a, &th) in g.thrusters.iter().enumerate() {
            let fh = heading_force(a);
            forces[th] = k * (fh + s * (forces[th] - fh));
        }
        s
    }

    /// The most loaded healthy thruster's share of its limit when τ is answered in full
    /// (> 1: τ is beyond the thrusters), from the weighted pseudo-inverse before saturation.
    pub fn peak_load(&self, tau: &DVector<f64>) -> f64 {
        let p = self.pseudo_inverse();
        if tau.len() != p.ncols() {
            return f64::NAN;
        }
        let f = p * tau;
        f.iter()
            .enumerate()
            .fold(0.0f64, |m, (i, &fi)| m.max(self.load_ratio(i, fi)))
    }

    /// The limit that applies to a force of this sign, N.
    fn limit_for(&self, i: usize, f: f64) -> f64 {
        if f >= 0.0 {
            self.max_forward_n[i]
        } else {
            self.max_reverse_n[i]
        }
    }

    /// |f| as a fraction of its (asymmetric) limit.
    fn load_ratio(&self, i: usize, f: f64) -> f64 {
        f.abs() / self.limit_for(i, f)
    }

    /// Splits the controlled DOFs into groups coupled through healthy thrusters and computes
    /// each group's weighted pseudo-inverse, checking that it has full row rank.
    fn build_groups(&self, healthy: &[bool]) -> Result<Vec<Group>, AllocationError> {
        let n = self.t.nrows();
        let m = self.t.ncols();
        let tol = COUPLING_TOLERANCE * self.t.amax();
        let acts = |d: usize, th: usize| self.t[(d, th)].abs() > tol;
        // Union-find over DOFs: two DOFs join when one healthy thruster acts on both.
        let mut parent: Vec<usize> = (0..n).collect();
        fn root(parent: &mut [usize], mut i: usize) -> usize {
            while parent[i] != i {
                parent[i] = parent[parent[i]];
                i = parent[i];
            }
            i
        }
        for th in (0..m).filter(|&th| healthy[th]) {
            let touched: Vec<usize> = (0..n).filter(|&d| acts(d, th)).collect();
            for w in touched.windows(2) {
                let a = root(&mut parent, w[0]);
                let b = root(&mut parent, w[1]);
                parent[a] = b;
            }
        }
        let mut groups = Vec::new();
        let mut seen = vec![false; n];
        for d0 in 0..n {
            let r0 = root(&mut parent, d0);
            if seen[r0] {
                continue;
            }
            seen[r0] = true;
            let dofs: Vec<usize> = (0..n).filter(|&d| root(&mut parent, d) == r0).collect();
            let thrusters: Vec<usize> = (0..m)
                .filter(|&th| healthy[th] && dofs.iter().any(|&d| acts(d, th)))
                .collect();
            let pinv = self.group_pinv(&dofs, &thrusters, healthy)?;
            let heading = (dofs.len() > 1)
                .then(|| dofs.iter().position(|&d| self.dofs[d] == Dof::Yaw))
                .flatten();
            groups.push(Group {
                dofs,
                thrusters,
                pinv,
                heading,
            });
        }
        Ok(groups)
    }

    /// W⁻¹Tᵀ(T W⁻¹Tᵀ)⁻¹ for one block, as W^{-1/2} (T W^{-1/2})⁺.
    fn group_pinv(
        &self,
        dofs: &[usize],
        thrusters: &[usize],
        healthy: &[bool],
    ) -> Result<DMatrix<f64>, AllocationError> {
        let rank_error = |rank: usize| AllocationError::RankDeficient {
            healthy: healthy.iter().filter(|h| **h).count(),
            dofs: dofs.iter().map(|&d| self.dofs[d].name()).collect(),
            rank,
            n: dofs.len(),
        };
        if thrusters.is_empty() {
            return Err(rank_error(0));
        }
        let c: Vec<f64> = thrusters
            .iter()
            .map(|&th| self.max_forward_n[th].min(self.max_reverse_n[th]))
            .collect();
        // T W^{-1/2}: column j scaled by c_j.
        let ts = DMatrix::from_fn(dofs.len(), thrusters.len(), |i, j| {
            self.t[(dofs[i], thrusters[j])] * c[j]
        });
        let svd = ts.svd(true, true);
        let smax = svd.singular_values.max();
        let eps = RANK_TOLERANCE * smax;
        let rank = svd.singular_values.iter().filter(|s| **s > eps).count();
        if smax <= 0.0 || !smax.is_finite() || rank < dofs.len() {
            return Err(rank_error(rank));
        }
        let ts_pinv = svd.pseudo_inverse(eps).map_err(|_| rank_error(rank))?;
        // W^{-1/2} (T W^{-1/2})⁺: row j scaled by c_j.
        Ok(DMatrix::from_fn(thrusters.len(), dofs.len(), |j, i| {
            ts_pinv[(j, i)] * c[j]
        }))
    }
}

/// Sets `v` to `len` copies of `value`, reusing its allocation.
fn refill<T: Copy>(v: &mut Vec<T>, len: usize, value: T) {
    if v.len() == len {
        v.fill(value);
    } else {
        v.clear();
        v.resize(len, value);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use proptest::prelude::*;

    fn paper() -> Config {
        Config::builtin_default().expect("built-in default config")
    }

    fn bluerov() -> Config {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/bluerov2-heavy.toml");
        Config::from_file(&path).expect("bluerov2-heavy.toml")
    }

    fn allocator(cfg: &Config) -> Allocator {
        Allocator::new(&cfg.vehicle, &cfg.controller.dofs).expect("allocator")
    }

    fn v(x: &[f64]) -> DVector<f64> {
        DVector::from_column_slice(x)
    }

    /// One reused `Allocation` gives what a fresh `allocate` gives, through refusals,
    /// saturated and zero demands, for both vehicles.
    #[test]
    fn allocate_into_a_reused_buffer_equals_allocate() {
        for cfg in [paper(), bluerov()] {
            let a = allocator(&cfg);
            let n = cfg.controller.dofs.len();
            let mut out = Allocation::default();
            for k in 0..60 {
                let mut tau = DVector::from_fn(n, |i, _| {
                    ((k * 7 + i * 3) as f64).sin() * 40.0 * (1 + k % 9) as f64
                });
                if k % 13 == 5 {
                    tau[0] = f64::NAN;
                }
                if k % 17 == 3 {
                    tau.fill(0.0);
                }
                let tau = if k % 19 == 7 { v(&[1.0]) } else { tau };
                a.allocate_into(&tau, &mut out);
                assert_eq!(out, a.allocate(&tau), "demand {k}");
            }
        }
    }

    fn assert_close(got: &DVector<f64>, want: &DVector<f64>, tol: f64) {
        let err = (got - want).amax();
        assert!(err <= tol, "want {want:?}, got {got:?} (err {err:e})");
    }

    /// |a × b| / (|a| |b|) generalized: the residual of a after projecting on b.
    fn parallel_residual(a: &DVector<f64>, b: &DVector<f64>) -> f64 {
        let bb = b.dot(b);
        if bb == 0.0 {
            return a.amax();
        }
        let proj = b * (a.dot(b) / bb);
        (a - proj).amax()
    }

    #[test]
    fn paper_single_axis_capacity_is_met_exactly() {
        let cfg = paper();
        let a = allocator(&cfg);
        assert_eq!(cfg.controller.dofs, vec![Dof::X, Dof::Y, Dof::Yaw]);
        // 4 x 180 N x cos 45 deg = 509.1 N; yaw 4 x 180 N x 0.955 m = 687 N m.
        let cap_x = 4.0 * 180.0 * std::f64::consts::FRAC_1_SQRT_2;
        let cap_n = 4.0 * 180.0 * (0.9 * 0.7071067811865475 + 0.45 * 0.7071067811865475);
        for tau in [
            v(&[cap_x, 0.0, 0.0]),
            v(&[0.0, -cap_x, 0.0]),
            v(&[0.0, 0.0, cap_n]),
        ] {
            let out = a.allocate(&tau);
            assert_eq!(out.fault, None);
            assert!(
                (out.scale - 1.0).abs() < 1e-12,
                "scale {} for {tau:?}",
                out.scale
            );
            assert_close(&out.achieved_tau, &tau, 1e-9);
            for u in &out.commands {
                assert!((u.abs() - 1.0).abs() < 1e-9, "commands {:?}", out.commands);
            }
        }
        assert!((cap_x - 509.0).abs() < 1.0 && (cap_n - 687.0).abs() < 1.0);
    }

    #[test]
    fn paper_over_capacity_scales_the_demand_and_flags_its_dofs() {
        let a = allocator(&paper());
        let tau = v(&[1000.0, 0.0, 0.0]);
        let out = a.allocate(&tau);
        let want_scale = 4.0 * 180.0 * std::f64::consts::FRAC_1_SQRT_2 / 1000.0;
        assert!((out.scale - want_scale).abs() < 1e-9, "scale {}", out.scale);
        assert_close(&out.achieved_tau, &(&tau * want_scale), 1e-9);
        assert_eq!(out.saturated_dofs, vec![true, false, false]);
        let tau = v(&[400.0, -300.0, 500.0]);
        let out = a.allocate(&tau);
        assert!(out.scale < 1.0);
        assert_eq!(out.saturated_dofs, vec![true, true, false]);
        assert!(
            (out.achieved_tau[2] - 500.0).abs() < 1e-9,
            "{}",
            out.achieved_tau
        );
        let xy = |t: &DVector<f64>| v(&[t[0], t[1]]);
        assert!(parallel_residual(&xy(&out.achieved_tau), &xy(&tau)) < 1e-9);
        assert!(out.commands.iter().any(|u| (u.abs() - 1.0).abs() < 1e-12));
        // The yaw moment alone beyond the 687 N m the four thrusters have: at their limit,
        // nothing left for surge and sway.
        let out = a.allocate(&v(&[100.0, 100.0, 1000.0]));
        assert_eq!(out.saturated_dofs, vec![true, true, true]);
        assert_eq!(out.scale, 0.0);
        assert!(out.achieved_tau[0].abs() < 1e-9 && out.achieved_tau[1].abs() < 1e-9);
        assert!(
            (out.achieved_tau[2] - 687.3).abs() < 0.1,
            "{}",
            out.achieved_tau
        );
    }

    /// Three thrusters left (front-port dead) and the hold of a 0.5 m/s current at 45 deg
    /// with the position error of a transient on top: over their limits. The yaw moment is
    /// met in full, surge and sway are shortened along their own direction, and one thruster
    /// sits on its limit.
    #[test]
    fn a_saturated_demand_keeps_the_yaw_moment_first() {
        let mut a = allocator(&paper());
        a.set_healthy(&[true, false, true, true])
            .expect("three span x, y, yaw");
        let tau = v(&[-115.0, -300.0, 100.0]);
        assert!(a.peak_load(&tau) > 1.0);
        let out = a.allocate(&tau);
        assert!(out.scale > 0.0 && out.scale < 1.0, "scale {}", out.scale);
        assert_eq!(out.saturated_dofs, vec![true, true, false]);
        assert!(
            (out.achieved_tau[2] - 100.0).abs() < 1e-9,
            "{}",
            out.achieved_tau
        );
        assert_close(
            &v(&[out.achieved_tau[0], out.achieved_tau[1]]),
            &(v(&[-115.0, -300.0]) * out.scale),
            1e-9,
        );
        assert_eq!(out.commands[1], 0.0);
        let peak = out.commands.iter().fold(0.0f64, |m, u| m.max(u.abs()));
        assert!((peak - 1.0).abs() < 1e-12, "{:?}", out.commands);
    }

    /// `peak_load` is the most loaded thruster's share of its limit before saturation: 1 at
    /// the single-axis capacity, proportional to the demand.
    #[test]
    fn peak_load_is_the_unsaturated_load_of_the_most_loaded_thruster() {
        let a = allocator(&paper());
        let cap_x = 4.0 * 180.0 * std::f64::consts::FRAC_1_SQRT_2;
        assert!((a.peak_load(&v(&[cap_x, 0.0, 0.0])) - 1.0).abs() < 1e-12);
        assert!((a.peak_load(&v(&[0.0, -2.0 * cap_x, 0.0])) - 2.0).abs() < 1e-12);
        assert!(a.peak_load(&v(&[1.0, 2.0])).is_nan());
    }

    #[test]
    fn asymmetric_limits_use_the_reverse_limit_for_negative_force() {
        let mut cfg = paper();
        for th in &mut cfg.vehicle.thrusters {
            th.max_forward_n = 200.0;
            th.max_reverse_n = 100.0;
        }
        let a = allocator(&cfg);
        // Pure surge: thrusters 0, 1 push forward (+), 2, 3 push with negative force.
        let out = a.allocate(&v(&[
            4.0 * 100.0 * std::f64::consts::FRAC_1_SQRT_2,
            0.0,
            0.0,
        ]));
        assert!((out.scale - 1.0).abs() < 1e-12);
        assert!((out.forces_n[2] + 100.0).abs() < 1e-9, "{:?}", out.forces_n);
        assert!((out.commands[2] + 1.0).abs() < 1e-9);
        assert!((out.commands[0] - 0.5).abs() < 1e-9);
        let out = a.allocate(&v(&[400.0, 0.0, 0.0]));
        assert!(out.scale < 1.0 && out.commands.iter().all(|u| u.abs() <= 1.0));
    }

    #[test]
    fn zero_in_zero_out_and_faults_give_zero_commands() {
        let a = allocator(&paper());
        let out = a.allocate(&v(&[0.0, 0.0, 0.0]));
        assert_eq!(out.commands, vec![0.0; 4]);
        assert_eq!(out.saturated_dofs, vec![false; 3]);
        assert_eq!((out.scale, out.fault), (1.0, None));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let out = a.allocate(&v(&[1.0, bad, 0.0]));
            assert_eq!(out.fault, Some(AllocationFault::NonFiniteDemand));
            assert_eq!(out.commands, vec![0.0; 4]);
            assert!(out.achieved_tau.iter().all(|x| *x == 0.0));
        }
        let out = a.allocate(&v(&[1.0, 2.0]));
        assert_eq!(
            out.fault,
            Some(AllocationFault::WrongLength {
                expected: 3,
                got: 2
            })
        );
        let huge = a.allocate(&v(&[f64::MAX, -f64::MAX, f64::MAX]));
        assert!(
            huge.commands
                .iter()
                .all(|u| u.is_finite() && u.abs() <= 1.0)
        );
        assert!(huge.saturated_dofs.iter().all(|s| *s));
        let tiny = a.allocate(&v(&[5e-324, 0.0, 0.0]));
        assert!(tiny.commands.iter().all(|u| u.is_finite()));
    }

    #[test]
    fn dead_thruster_redistributes_and_too_few_is_an_error() {
        let mut a = allocator(&paper());
        let tau = v(&[100.0, 50.0, -80.0]);
        a.set_healthy(&[true, true, false, true])
            .expect("3 of 4 span x, y, yaw");
        let out = a.allocate(&tau);
        assert_eq!(out.forces_n[2], 0.0);
        assert_eq!(out.commands[2], 0.0);
        assert!((out.scale - 1.0).abs() < 1e-12);
        assert_close(&out.achieved_tau, &tau, 1e-9);
        let err = a.set_healthy(&[true, false, false, true]).unwrap_err();
        assert!(
            matches!(err, AllocationError::RankDeficient { rank: 2, n: 3, .. }),
            "{err}"
        );
        // Unchanged after the error.
        assert_eq!(a.healthy(), &[true, true, false, true]);
        assert!(matches!(
            a.set_healthy(&[true; 3]),
            Err(AllocationError::MaskLength {
                expected: 4,
                got: 3
            })
        ));
        assert!(a.set_healthy(&[false; 4]).is_err());
        a.set_healthy(&[true; 4]).expect("all healthy again");
        assert_close(&a.allocate(&tau).achieved_tau, &tau, 1e-9);
    }

    #[test]
    fn bluerov_groups_keep_depth_when_surge_saturates() {
        let cfg = bluerov();
        let a = allocator(&cfg);
        assert_eq!(cfg.controller.dofs, vec![Dof::X, Dof::Y, Dof::Z, Dof::Yaw]);
        assert_eq!(a.groups.len(), 2, "{{x, y, yaw}} and {{z}}");
        // 4 x 30.4 N x cos 45 = 86 N of surge; demand 200 N with 40 N of heave.
        let tau = v(&[200.0, 0.0, 40.0, 0.0]);
        let out = a.allocate(&tau);
        assert_eq!(out.saturated_dofs, vec![true, false, false, false]);
        assert!(
            (out.achieved_tau[2] - 40.0).abs() < 1e-9,
            "{:?}",
            out.achieved_tau
        );
        let cap_x = 4.0 * 30.4 * std::f64::consts::FRAC_1_SQRT_2;
        assert!((out.achieved_tau[0] - cap_x).abs() < 1e-9);
        assert!((out.scale - cap_x / 200.0).abs() < 1e-9);
        // Heave: 4 verticals pointing up (-z) give up to 121.6 N either way.
        let out = a.allocate(&v(&[0.0, 0.0, -121.6, 0.0]));
        assert!((out.scale - 1.0).abs() < 1e-9);
        for i in 4..8 {
            assert!((out.commands[i] - 1.0).abs() < 1e-9, "{:?}", out.commands);
        }
    }

    #[test]
    fn bluerov_dead_vertical_redistributes_all_verticals_dead_is_an_error() {
        let mut a = allocator(&bluerov());
        a.set_healthy(&[true, true, true, true, false, true, true, true])
            .expect("3 verticals");
        let tau = v(&[10.0, -5.0, 30.0, 2.0]);
        let out = a.allocate(&tau);
        assert_eq!(out.forces_n[4], 0.0);
        assert_close(&out.achieved_tau, &tau, 1e-9);
        let err = a
            .set_healthy(&[true, true, true, true, false, false, false, false])
            .unwrap_err();
        match err {
            AllocationError::RankDeficient { dofs, rank, n, .. } => {
                assert_eq!((dofs, rank, n), (vec!["z"], 0, 1));
            }
            other => panic!("want RankDeficient, got {other:?}"),
        }
    }

    #[test]
    fn constructor_errors() {
        let cfg = paper();
        assert_eq!(
            Allocator::new(&cfg.vehicle, &[]).unwrap_err(),
            AllocationError::NoDofs
        );
        assert_eq!(
            Allocator::new(&cfg.vehicle, &[Dof::X, Dof::X]).unwrap_err(),
            AllocationError::DuplicateDof("x")
        );
        // The horizontal-only paper AUV cannot heave.
        assert!(matches!(
            Allocator::new(&cfg.vehicle, &[Dof::X, Dof::Z]),
            Err(AllocationError::RankDeficient { .. })
        ));
        let mut none = cfg.vehicle.clone();
        none.thrusters.clear();
        assert_eq!(
            Allocator::new(&none, &[Dof::X]).unwrap_err(),
            AllocationError::NoThrusters
        );
        let mut bad = cfg.vehicle.clone();
        bad.thrusters[1].max_reverse_n = f64::NAN;
        assert_eq!(
            Allocator::new(&bad, &[Dof::X]).unwrap_err(),
            AllocationError::BadLimit { index: 1 }
        );
    }

    #[test]
    fn pseudo_inverse_matches_fossen_formula() {
        for cfg in [paper(), bluerov()] {
            let a = allocator(&cfg);
            let t = a.configuration_matrix();
            let w_inv = DMatrix::from_diagonal(&DVector::from_iterator(
                t.ncols(),
                cfg.vehicle
                    .thrusters
                    .iter()
                    .map(|th| th.max_forward_n.min(th.max_reverse_n).powi(2)),
            ));
            let inner = (t * &w_inv * t.transpose())
                .try_inverse()
                .expect("full rank");
            let want = &w_inv * t.transpose() * inner;
            let got = a.pseudo_inverse();
            assert!(
                (&got - &want).amax() < 1e-9 * want.amax(),
                "{got} vs {want}"
            );
            let identity = t * got;
            assert!((identity - DMatrix::identity(t.nrows(), t.nrows())).amax() < 1e-12);
        }
    }

    fn tau_strategy(n: usize, max: f64) -> impl Strategy<Value = Vec<f64>> {
        proptest::collection::vec(prop_oneof![3 => -max..max, 1 => Just(0.0)], n)
    }

    proptest! {
        #[test]
        fn prop_paper(tau in tau_strategy(3, 2000.0)) {
            check_properties(&allocator(&paper()), &v(&tau), true);
        }

        #[test]
        fn prop_bluerov(tau in tau_strategy(4, 300.0)) {
            check_properties(&allocator(&bluerov()), &v(&tau), false);
        }

        #[test]
        fn prop_any_input_is_finite(tau in proptest::collection::vec(proptest::num::f64::ANY, 0..6)) {
            let a = allocator(&paper());
            let out = a.allocate(&DVector::from_vec(tau));
            prop_assert!(out.commands.iter().all(|u| u.is_finite() && u.abs() <= 1.0));
            prop_assert!(out.forces_n.iter().all(|f| f.is_finite()));
            prop_assert!(out.achieved_tau.iter().all(|f| f.is_finite()));
            prop_assert!(out.scale.is_finite() && (0.0..=1.0).contains(&out.scale));
        }
    }

    /// The defining properties; `one_group`: the whole τ must stay parallel when saturated.
    fn check_properties(a: &Allocator, tau: &DVector<f64>, one_group: bool) {
        let out = a.allocate(tau);
        assert_eq!(out.fault, None);
        assert!(
            out.commands.iter().all(|u| u.is_finite() && u.abs() <= 1.0),
            "{:?}",
            out.commands
        );
        let scale_tol = 1e-9 * tau.amax().max(1.0);
        if out.scale == 1.0 {
            assert_close(&out.achieved_tau, tau, scale_tol);
            assert!(out.saturated_dofs.iter().all(|s| !s));
        } else {
            assert!(out.scale >= 0.0 && out.scale < 1.0);
            assert!(out.commands.iter().any(|u| (u.abs() - 1.0).abs() < 1e-9));
            let yaw = a.dofs().iter().position(|d| *d == Dof::Yaw);
            if one_group && let Some(p) = yaw {
                // Heading first: surge and sway are scaled by `scale` along their own
                // direction; yaw is met unless it alone is beyond the thrusters.
                for i in (0..tau.len()).filter(|&i| i != p) {
                    let want = tau[i] * out.scale;
                    assert!((out.achieved_tau[i] - want).abs() <= scale_tol, "DOF {i}");
                }
                if out.saturated_dofs[p] {
                    assert_eq!(out.scale, 0.0, "yaw short only when it alone is beyond");
                }
            }
            for (i, s) in out.saturated_dofs.iter().enumerate() {
                if *s {
                    assert!(tau[i] != 0.0);
                    assert!(out.achieved_tau[i].abs() < tau[i].abs());
                    let along = out.achieved_tau[i] * tau[i].signum();
                    assert!(along >= -scale_tol, "same sign or none: {along}");
                } else {
                    assert!((out.achieved_tau[i] - tau[i]).abs() <= scale_tol);
                }
            }
        }
        if tau.iter().all(|x| *x == 0.0) {
            assert!(out.commands.iter().all(|u| *u == 0.0));
        }
    }
}
