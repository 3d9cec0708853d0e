//! The running discrete Kalman filter (paper eq. 9-11, discretized by zero-order hold) on the
//! plant x = [eta; nu] of the controlled DOFs, with an innovation gate.
//!
//! # Frames
//! The state is kept in NED: positions and heading, and NED velocities R(psi) nu. The design
//! matrices (Ad, Bd, Wd, Vd) are those of the psi = 0 design; each time update transforms the
//! state and covariance to body-aligned coordinates with T_s(psi_hat) = blockdiag(T, T) (see
//! [`crate::control::frame`]), applies Ad, Bd (tau in body axes) and Wd, and transforms back.
//! The heading estimate is kept continuous (unwrapped) inside and wrapped on output; heading
//! innovations are wrapped to (-pi, pi].
//!
//! # One sample (current-estimator form)
//! [`KalmanFilter::step`] with sample y_k and the tau that was applied since the last sample:
//! 1. time update from the last sample to this one with that tau held (k = round(gap / dt)
//!    nominal steps, k >= 1):
//!    x^- = T_s (Ad T_s^T x + Bd tau),  P^- = T_s (Ad T_s^T P T_s Ad^T + Wd) T_s^T;
//! 2. measurement update with y_k: nu = y - C x^- (heading wrapped), S = C P^- C^T + V,
//!    refused when some |nu_i| / sqrt(S_ii) exceeds the gate; else K = P^- C^T S^-1 (by
//!    Cholesky), x^+ = x^- + K nu, and the Joseph form
//!    P^+ = (I - K C) P^- (I - K C)^T + K V K^T, which stays symmetric positive definite.
//!
//! # At an operating point
//! A design at an operating point ([`crate::design::for_operating_point`]) is a model in
//! deviations from it: its Ad has a stiffness column at the heading and its input is
//! tau - tau_op. The time update then applies Ad to the heading deviation
//! wrap(psi - psi0) (added back after, so the heading stays continuous) and Bd to
//! tau - tau_op: a filter that fed the absolute heading to that column would predict a
//! moment the current does not produce. The positions need no offset (no force depends on
//! them). For the still-water design tau_op = 0 and no heading offset is applied.
//!
//! The controller then computes u_k from x^+, and the tau actually applied (after
//! saturation) is passed to the next `step`. [`predict`](KalmanFilter::predict) and
//! [`update`](KalmanFilter::update) are the two halves, without time bookkeeping.
//!
//! # Command before covariance (the daemon's split)
//! u_k needs only x^+. [`KalmanFilter::step_deferred`] does everything but the covariance
//! update P^+, which [`KalmanFilter::finish`] does once the command is out; every other
//! entry point runs a pending one first, so the two orders give the same numbers.
//!
//! # No allocation per sample
//! Every product writes into a buffer sized at construction (nalgebra's `gemv`,
//! `quadform_*_with_workspace`, `gemm_tr`; its `gemm` is avoided because on matrices larger
//! than 5 x 5 it calls matrixmultiply, which allocates packing buffers), so a fused sample
//! allocates nothing (tests/control_path_alloc.rs).

mod filter;

use nalgebra::{DMatrix, DVector};

use crate::control::ControlError;

pub use filter::KalmanFilter;

/// Design matrices of the filter (n DOFs, 2n states), psi = 0, body-aligned.
#[derive(Debug, Clone)]
pub struct KalmanMatrices {
    /// ZOH state matrix, 2n x 2n (the plant part of the design's `discrete.Ad`).
    pub ad: DMatrix<f64>,
    /// ZOH input matrix, 2n x n.
    pub bd: DMatrix<f64>,
    /// Output matrix, n x 2n; must be [I 0] (positions and heading measured).
    pub c: DMatrix<f64>,
    /// Per-step process noise covariance, 2n x 2n.
    pub wd: DMatrix<f64>,
    /// Per-sample measurement noise covariance, n x n.
    pub vd: DMatrix<f64>,
    /// Initial covariance (the a-priori steady-state covariance of the design), 2n x 2n.
    pub p0: DMatrix<f64>,
    /// Design sample time, s.
    pub dt_s: f64,
    /// The heading psi0 the model was linearized at (rad), for a design at an operating
    /// point: Ad then acts on wrap(psi - psi0). None for the still-water model.
    pub heading_op_rad: Option<f64>,
    /// The steady force at the operating point, body axes (n; zeros in still water): the
    /// model's input is tau - tau_op.
    pub tau_op: DVector<f64>,
}

impl KalmanMatrices {
    /// The plant part of a design's discrete model, its noise covariances, its
    /// a-priori steady-state covariance as P0, and its operating point's heading and force.
    pub fn from_design(design: &crate::design::Design) -> KalmanMatrices {
        let (ad, bd) = design.discrete_plant();
        KalmanMatrices {
            ad,
            bd,
            c: design.plant.c.clone(),
            wd: design.discrete.wd.clone(),
            vd: design.discrete.vd.clone(),
            p0: design.extra.s_pred.clone(),
            dt_s: design.dt_s,
            heading_op_rad: design.operating_point.map(|op| op.heading_rad),
            tau_op: design.plant.tau_op.clone(),
        }
    }
}

/// Construction errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimatorError {
    #[error("{what}: expected {expected:?} (rows, cols), got {got:?}")]
    Shape {
        what: &'static str,
        expected: (usize, usize),
        got: (usize, usize),
    },
    #[error("{0}: non-finite or out-of-range")]
    Invalid(&'static str),
    #[error(transparent)]
    Dofs(#[from] ControlError),
}

/// One position/heading sample (NED, in the order of `dofs`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Measurement {
    pub time_usec: u64,
    /// Positions (m) and heading (rad).
    pub y: DVector<f64>,
    /// Per-axis variance (m^2, rad^2) from the message; None = the design's Vd.
    pub variance: Option<DVector<f64>>,
}

/// Why a sample was not fused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RejectReason {
    #[error("sample at {time_usec} us is not newer than the filter's {last_usec} us")]
    OutOfOrder { time_usec: u64, last_usec: u64 },
    #[error("non-finite measurement or tau")]
    NonFinite,
    #[error("variance must be finite and > 0")]
    BadVariance,
    #[error("expected {expected} values, got {got}")]
    Dimension { expected: usize, got: usize },
    #[error("innovation on axis {axis} is {normalized:.1} sigma (gate {gate_sigma})")]
    Gate {
        axis: usize,
        normalized: f64,
        gate_sigma: f64,
    },
    #[error("innovation covariance not positive definite")]
    Singular,
}

/// Refusals so far, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectCounts {
    pub out_of_order: u64,
    pub non_finite: u64,
    pub bad_variance: u64,
    pub dimension: u64,
    pub gate: u64,
    pub singular: u64,
}

impl RejectCounts {
    pub fn total(&self) -> u64 {
        self.out_of_order
            + self.non_finite
            + self.bad_variance
            + self.dimension
            + self.gate
            + self.singular
    }

    fn count(&mut self, r: &RejectReason) {
        match r {
            RejectReason::OutOfOrder { .. } => self.out_of_order += 1,
            RejectReason::NonFinite => self.non_finite += 1,
            RejectReason::BadVariance => self.bad_variance += 1,
            RejectReason::Dimension { .. } => self.dimension += 1,
            RejectReason::Gate { .. } => self.gate += 1,
            RejectReason::Singular => self.singular += 1,
        }
    }
}

/// What a fused sample did.
#[derive(Debug, Clone, PartialEq)]
pub struct StepReport {
    pub time_usec: u64,
    /// Nominal time-update steps run before the fusion (0 for the first sample).
    pub predicted_steps: u64,
    /// This sample started (or restarted after a long gap) the filter.
    pub initialized: bool,
    /// Innovation y - C x_hat^- (heading wrapped); zeros when initialized.
    pub innovation: DVector<f64>,
    /// Per-axis |nu_i| / sqrt(S_ii).
    pub normalized_innovation: DVector<f64>,
    /// Always true in a report (a refused sample is an `Err`).
    pub fused: bool,
}

/// Result of a measurement update.
#[derive(Debug, Clone, PartialEq)]
pub struct Innovation {
    pub innovation: DVector<f64>,
    pub normalized: DVector<f64>,
}

/// What a fused sample did, without the vectors of [`StepReport`] (see
/// [`KalmanFilter::step_fused`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fused {
    pub time_usec: u64,
    /// Nominal time-update steps run before the fusion (0 for the first sample).
    pub predicted_steps: u64,
    /// This sample started (or restarted after a long gap) the filter.
    pub initialized: bool,
}

/// Default restart threshold: a gap longer than this (s) restarts the filter.
pub const DEFAULT_MAX_GAP_S: f64 = 10.0;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Dof;
    use crate::control::test_support::paper;

    const DOFS: [Dof; 3] = [Dof::X, Dof::Y, Dof::Yaw];
    const DT_US: u64 = 20_000;

    fn matrices(p0: DMatrix<f64>) -> KalmanMatrices {
        let (ad, bd) = paper::ad_bd();
        KalmanMatrices {
            ad,
            bd,
            c: paper::c(),
            wd: paper::wd(),
            vd: paper::vd(),
            p0,
            dt_s: paper::DT_S,
            heading_op_rad: None,
            tau_op: DVector::zeros(3),
        }
    }

    fn filter() -> KalmanFilter {
        KalmanFilter::new(matrices(paper::p0()), &DOFS, 6.0).unwrap()
    }

    fn meas(t: u64, y: [f64; 3]) -> Measurement {
        Measurement {
            time_usec: t,
            y: DVector::from_row_slice(&y),
            variance: None,
        }
    }

    /// The daemon's split (state update, command, then the covariance update) gives the
    /// numbers of the plain step, through gaps of several samples, gated samples, message
    /// variances, a restart and a design swap; the state is final before `finish`.
    #[test]
    fn deferred_step_with_finish_equals_step() {
        let mut plain = filter();
        let mut split = filter();
        let mut t = 1_000_000u64;
        let mut tau = DVector::from_vec(vec![0.0, 0.0, 0.0]);
        let (mut gated, mut gaps) = (0, 0);
        for k in 0..400u64 {
            let gap = if k % 37 == 5 { 3 } else { 1 };
            gaps += usize::from(gap > 1);
            t += gap * DT_US;
            let s = k as f64 * 0.02;
            let mut y = [
                0.3 * (0.7 * s).sin(),
                -0.2 * (0.4 * s).cos(),
                3.1 * (0.2 * s).sin(),
            ];
            if k % 53 == 7 {
                y[0] += 50.0; // far outside the gate
            }
            let m = Measurement {
                variance: (k % 5 == 2).then(|| DVector::from_vec(vec![0.01, 0.02, 0.001])),
                ..meas(t, y)
            };
            if k == 200 {
                plain.reset();
                split.reset();
            }
            if k == 300 {
                let mut swapped = matrices(paper::p0());
                swapped.vd *= 4.0;
                plain.replace_matrices(swapped.clone()).unwrap();
                split.replace_matrices(swapped).unwrap();
            }
            let a = plain.step_fused(&m, &tau);
            let b = split.step_deferred(&m, &tau);
            assert_eq!(a, b, "sample {k}");
            gated += usize::from(matches!(a, Err(RejectReason::Gate { .. })));
            assert_eq!(
                plain.state_ned(),
                split.state_ned(),
                "x at {k}: want the plain step's, got the split's"
            );
            split.finish();
            assert_eq!(
                plain.covariance_ned(),
                split.covariance_ned(),
                "P at {k}: want the plain step's, got the split's"
            );
            tau = DVector::from_vec(vec![40.0 * s.sin(), -25.0 * s.cos(), 3.0]);
        }
        assert!(gated >= 5 && gaps >= 10, "gated {gated}, gaps {gaps}");
    }

    fn zero() -> DVector<f64> {
        DVector::zeros(3)
    }

    #[test]
    fn steady_state_gain_is_the_design_l() {
        let mut kf = filter();
        kf.step(&meas(1, [0.0; 3]), &zero()).unwrap();
        let k = kf.gain(None).unwrap();
        assert!((&k - paper::l()).amax() < 1e-9, "K = {k}");
    }

    #[test]
    fn gain_converges_to_the_design_l_from_a_wrong_start() {
        let mut kf = KalmanFilter::new(matrices(paper::p0() * 400.0), &DOFS, 6.0).unwrap();
        kf.step(&meas(1, [0.0; 3]), &zero()).unwrap();
        let first = (kf.gain(None).unwrap() - paper::l()).amax();
        for k in 1..3000 {
            kf.step(&meas(1 + k * DT_US, [0.0; 3]), &zero()).unwrap();
        }
        // The design's L is the gain on the a-priori covariance: probe one time update ahead.
        let mut probe = kf.clone();
        probe.predict(&zero(), 1);
        let last = (probe.gain(None).unwrap() - paper::l()).amax();
        assert!(first > 1e-2 && last < 1e-7, "first {first}, last {last}");
        assert!(
            kf.covariance_ned().clone().cholesky().is_some(),
            "P stays SPD"
        );
    }

    #[test]
    fn gain_is_rotated_with_the_heading() {
        // At psi = 90 deg the body surge channel (L of x) acts on NED east.
        let mut kf = filter();
        kf.step(&meas(1, [0.0, 0.0, std::f64::consts::FRAC_PI_2]), &zero())
            .unwrap();
        let k = kf.gain(None).unwrap();
        assert!((k[(1, 1)] - paper::L_POS[0]).abs() < 1e-9);
        assert!((k[(0, 0)] - paper::L_POS[1]).abs() < 1e-9);
    }

    #[test]
    fn gate_rejects_a_ten_sigma_jump_and_counts_it() {
        let mut kf = filter();
        kf.step(&meas(1, [0.0; 3]), &zero()).unwrap();
        let s = (paper::p0()[(0, 0)] + 0.05f64.powi(2)).sqrt();
        let r = kf.step(&meas(1 + DT_US, [10.0 * s, 0.0, 0.0]), &zero());
        assert!(
            matches!(r, Err(RejectReason::Gate { axis: 0, .. })),
            "{r:?}"
        );
        assert_eq!(kf.rejects().gate, 1);
        // A 3 sigma one passes.
        let r = kf
            .step(&meas(1 + 2 * DT_US, [3.0 * s, 0.0, 0.0]), &zero())
            .unwrap();
        assert!(r.normalized_innovation[0] < 6.0);
    }

    #[test]
    fn non_finite_and_bad_variance_are_refused_without_change() {
        let mut kf = filter();
        kf.step(&meas(1, [1.0, 2.0, 0.1]), &zero()).unwrap();
        let before = (kf.state_ned(), kf.covariance_ned().clone());
        let r = kf.step(&meas(1 + DT_US, [f64::NAN, 2.0, 0.1]), &zero());
        assert_eq!(r, Err(RejectReason::NonFinite));
        let mut m = meas(1 + DT_US, [1.0, 2.0, 0.1]);
        m.variance = Some(DVector::from_vec(vec![0.01, -1.0, 0.01]));
        assert_eq!(kf.step(&m, &zero()), Err(RejectReason::BadVariance));
        assert_eq!(kf.state_ned(), before.0);
        assert_eq!(kf.covariance_ned(), &before.1);
        assert_eq!(kf.rejects().non_finite, 1);
        assert_eq!(kf.rejects().bad_variance, 1);
    }

    #[test]
    fn out_of_order_is_refused() {
        let mut kf = filter();
        kf.step(&meas(100_000, [0.0; 3]), &zero()).unwrap();
        kf.step(&meas(120_000, [0.0; 3]), &zero()).unwrap();
        for t in [120_000, 110_000] {
            assert!(matches!(
                kf.step(&meas(t, [0.0; 3]), &zero()),
                Err(RejectReason::OutOfOrder { .. })
            ));
        }
        assert_eq!(kf.rejects().out_of_order, 2);
    }

    #[test]
    fn a_gap_is_predicted_through_and_p_grows() {
        let mut kf = filter();
        kf.step(&meas(1, [0.0; 3]), &zero()).unwrap();
        kf.step(&meas(1 + DT_US, [0.0; 3]), &zero()).unwrap();
        let p_before = kf.covariance_ned()[(0, 0)];
        // Five samples lost: the next one is 6 periods later (with 1 ms jitter).
        let prior = |steps| {
            let mut probe = kf.clone();
            probe.predict(&zero(), steps);
            probe.covariance_ned()[(0, 0)]
        };
        let (p_one, p_prior) = (prior(1), prior(6));
        let r = kf
            .step(&meas(1 + 7 * DT_US + 1000, [0.0; 3]), &zero())
            .unwrap();
        assert_eq!(r.predicted_steps, 6);
        assert!(
            p_prior > 1.15 * p_one && p_one > p_before,
            "prior {p_prior}, one {p_one}, {p_before}"
        );
        // The velocity estimate carried the motion through the gap under a held force.
        let mut kf2 = filter();
        kf2.step(&meas(1, [0.0; 3]), &zero()).unwrap();
        kf2.predict(&DVector::from_vec(vec![500.0, 0.0, 0.0]), 50);
        assert!(kf2.velocity_ned()[0] > 0.0 && kf2.pose_ned()[0] > 0.0);
    }

    #[test]
    fn heading_innovation_is_wrapped_and_the_output_too() {
        let mut kf = filter();
        kf.step(&meas(1, [0.0, 0.0, 3.1]), &zero()).unwrap();
        // -3.1 is 0.083 rad from 3.1 the short way: a small innovation, not 6.2 rad.
        let r = kf
            .step(&meas(1 + DT_US, [0.0, 0.0, -3.1]), &zero())
            .unwrap();
        assert!((r.innovation[2] - (std::f64::consts::TAU - 6.2)).abs() < 1e-9);
        assert!(kf.heading_rad().abs() <= std::f64::consts::PI);
        assert!(kf.heading_rad() > 3.1);
    }

    #[test]
    fn message_variance_replaces_vd() {
        let mut kf = filter();
        kf.step(&meas(1, [0.0; 3]), &zero()).unwrap();
        let big = DVector::from_vec(vec![1.0, 1.0, 1.0]);
        let k = kf.gain(Some(&big)).unwrap();
        assert!(k[(0, 0)] < 0.1 * paper::L_POS[0]);
    }

    /// At an operating point the filter predicts with psi - psi0 and tau - tau_op: a vehicle
    /// at rest there at any multiple of 2 pi stays at rest, while the same model fed the
    /// absolute heading would turn it.
    #[test]
    fn operating_point_prediction_sees_the_heading_deviation_and_the_force_deviation() {
        let cfg = crate::config::Config::builtin_default().unwrap();
        let psi0 = 2.5;
        let op = crate::design::OperatingPoint {
            current_speed_mps: 0.5,
            current_toward_rad: psi0 + std::f64::consts::PI,
            heading_rad: psi0,
        };
        let design = crate::design::for_operating_point(&cfg, &op).unwrap();
        let m = KalmanMatrices::from_design(&design);
        assert_eq!(m.heading_op_rad, Some(psi0));
        let tau_op = m.tau_op.clone();
        let mut absolute = m.clone();
        absolute.heading_op_rad = None;
        absolute.tau_op = DVector::zeros(3);
        for turns in [0.0, 1.0, -2.0] {
            let psi = psi0 + turns * std::f64::consts::TAU;
            let mut f = KalmanFilter::new(m.clone(), &DOFS, 6.0).unwrap();
            f.initialize(0, &DVector::from_vec(vec![1.0, -2.0, psi]));
            f.predict(&tau_op, 50);
            let x = f.state_ned();
            assert!(x.rows(3, 3).amax() < 1e-12, "{turns} turns: velocity {x}");
            assert!((crate::control::wrap_pi(x[2] - psi0)).abs() < 1e-12);
            let mut g = KalmanFilter::new(absolute.clone(), &DOFS, 6.0).unwrap();
            g.initialize(0, &DVector::from_vec(vec![1.0, -2.0, psi]));
            g.predict(&tau_op, 50);
            assert!(
                g.state_ned()[5].abs() > 1e-3,
                "the absolute heading must show"
            );
        }
        let mut bad = m;
        bad.tau_op = DVector::zeros(2);
        assert!(KalmanFilter::new(bad, &DOFS, 6.0).is_err());
    }
}
