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

use nalgebra::{Cholesky, DMatrix, DVector};

use crate::config::Dof;
use crate::control::ControlError;
use crate::control::frame::DofLayout;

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
}

impl KalmanMatrices {
    /// The plant part of a design's discrete model, its noise covariances, and its
    /// a-priori steady-state covariance as P0.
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

/// Time-varying discrete Kalman filter (see module docs).
#[derive(Debug, Clone)]
pub struct KalmanFilter {
    m: KalmanMatrices,
    /// C^T (2n x n), so that C P is a `gemm_tr` (see the module docs on allocation).
    ct: DMatrix<f64>,
    layout: DofLayout,
    gate_sigma: f64,
    /// Gaps longer than this many nominal steps restart the filter from the sample.
    max_gap_steps: u64,
    x: DVector<f64>,
    p: DMatrix<f64>,
    time_usec: Option<u64>,
    rejects: RejectCounts,
    work: Work,
    /// The covariance half of the last measurement update is still to run (its operands
    /// K^T and V are in `work`).
    covariance_pending: bool,
}

/// Buffers of the per-sample algebra, sized at construction (2n states, n measured).
#[derive(Debug, Clone)]
struct Work {
    /// T_s(psi) = blockdiag(T, T) (2n x 2n) and T(psi) (n x n).
    ts: DMatrix<f64>,
    tn: DMatrix<f64>,
    /// Bd tau, the state in body-aligned coordinates before and after Ad (2n).
    bu: DVector<f64>,
    xb: DVector<f64>,
    xb_next: DVector<f64>,
    /// The covariance in body-aligned coordinates, and the next covariance (2n x 2n).
    pb: DMatrix<f64>,
    p_next: DMatrix<f64>,
    /// I - K C (2n x 2n).
    ikc: DMatrix<f64>,
    /// Workspaces of the quadratic forms (2n and n).
    col: DVector<f64>,
    col_n: DVector<f64>,
    /// Innovation and |nu_i| / sqrt(S_ii) of the last update (n).
    nu: DVector<f64>,
    normalized: DVector<f64>,
    /// NED measurement noise V, innovation covariance S then its Cholesky factor (n x n).
    v: DMatrix<f64>,
    s: DMatrix<f64>,
    /// K^T = S^-1 C P (n x 2n).
    kt: DMatrix<f64>,
}

impl Work {
    fn new(n: usize) -> Work {
        let m = 2 * n;
        Work {
            ts: DMatrix::zeros(m, m),
            tn: DMatrix::zeros(n, n),
            bu: DVector::zeros(m),
            xb: DVector::zeros(m),
            xb_next: DVector::zeros(m),
            pb: DMatrix::zeros(m, m),
            p_next: DMatrix::zeros(m, m),
            ikc: DMatrix::zeros(m, m),
            col: DVector::zeros(m),
            col_n: DVector::zeros(n),
            nu: DVector::zeros(n),
            normalized: DVector::zeros(n),
            v: DMatrix::zeros(n, n),
            s: DMatrix::zeros(n, n),
            kt: DMatrix::zeros(n, m),
        }
    }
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

impl KalmanFilter {
    /// Check shapes (C = [I 0]) and build; `gate_sigma` = `estimator.innovation_gate_sigma`.
    pub fn new(
        m: KalmanMatrices,
        dofs: &[Dof],
        gate_sigma: f64,
    ) -> Result<KalmanFilter, EstimatorError> {
        let layout = DofLayout::new(dofs)?;
        let n = layout.n();
        let shapes = [
            ("Ad", &m.ad, 2 * n, 2 * n),
            ("Bd", &m.bd, 2 * n, n),
            ("C", &m.c, n, 2 * n),
            ("Wd", &m.wd, 2 * n, 2 * n),
            ("Vd", &m.vd, n, n),
            ("P0", &m.p0, 2 * n, 2 * n),
        ];
        for (what, a, r, c) in shapes {
            if a.nrows() != r || a.ncols() != c {
                return Err(EstimatorError::Shape {
                    what,
                    expected: (r, c),
                    got: (a.nrows(), a.ncols()),
                });
            }
            if a.iter().any(|v| !v.is_finite()) {
                return Err(EstimatorError::Invalid(what));
            }
        }
        // The heading innovation is wrapped, so the heading must be measured directly.
        let mut c_want = DMatrix::zeros(n, 2 * n);
        c_want.view_mut((0, 0), (n, n)).fill_with_identity();
        if (&m.c - c_want).amax() > 1e-12 {
            return Err(EstimatorError::Invalid("C (must be [I 0])"));
        }
        if !(m.dt_s.is_finite() && m.dt_s > 0.0) {
            return Err(EstimatorError::Invalid("dt_s"));
        }
        if !(gate_sigma.is_finite() && gate_sigma > 0.0) {
            return Err(EstimatorError::Invalid("innovation_gate_sigma"));
        }
        Ok(KalmanFilter {
            ct: m.c.transpose(),
            max_gap_steps: gap_steps(DEFAULT_MAX_GAP_S, m.dt_s),
            p: m.p0.clone(),
            m,
            layout,
            gate_sigma,
            x: DVector::zeros(2 * n),
            time_usec: None,
            rejects: RejectCounts::default(),
            work: Work::new(n),
            covariance_pending: false,
        })
    }

    /// Changes the innovation gate (parameter `EST_GATE`); non-positive or non-finite is ignored.
    pub fn set_gate_sigma(&mut self, gate_sigma: f64) {
        if gate_sigma.is_finite() && gate_sigma > 0.0 {
            self.gate_sigma = gate_sigma;
        }
    }

    /// Swaps in the matrices of a new design (noise levels changed), keeping the estimate and
    /// its covariance, so the filter carries on without a jump.
    pub fn replace_matrices(&mut self, m: KalmanMatrices) -> Result<(), EstimatorError> {
        let fresh = KalmanFilter::new(m, self.layout.dofs(), self.gate_sigma)?;
        self.finish();
        self.max_gap_steps = fresh.max_gap_steps;
        self.m = fresh.m;
        Ok(())
    }

    /// Gaps longer than `max_gap_s` restart the filter from the sample (default 10 s).
    pub fn set_max_gap_s(&mut self, max_gap_s: f64) {
        if max_gap_s.is_finite() && max_gap_s > 0.0 {
            self.max_gap_steps = gap_steps(max_gap_s, self.m.dt_s);
        }
    }

    pub fn n(&self) -> usize {
        self.layout.n()
    }

    pub fn is_initialized(&self) -> bool {
        self.time_usec.is_some()
    }

    /// Time of the state (the last sample fused or gated), if any.
    pub fn time_usec(&self) -> Option<u64> {
        self.time_usec
    }

    /// x_hat = [eta; R nu] in NED, heading wrapped.
    pub fn state_ned(&self) -> DVector<f64> {
        let mut x = self.x.clone();
        self.layout.wrap_angles(&mut x);
        x
    }

    /// [`state_ned`](Self::state_ned) into `out` (2n).
    pub fn state_ned_into(&self, out: &mut DVector<f64>) {
        crate::control::ensure_len(out, self.x.len());
        out.copy_from(&self.x);
        self.layout.wrap_angles(out);
    }

    /// Pose part of x_hat (n), heading wrapped.
    pub fn pose_ned(&self) -> DVector<f64> {
        let mut p = self.x.rows(0, self.n()).into_owned();
        self.layout.wrap_angles(&mut p);
        p
    }

    /// Velocity part of x_hat (n), NED.
    pub fn velocity_ned(&self) -> DVector<f64> {
        self.x.rows(self.n(), self.n()).into_owned()
    }

    /// Heading estimate for the body-aligned transform, wrapped (0 if yaw is not controlled).
    pub fn heading_rad(&self) -> f64 {
        crate::control::wrap_pi(self.psi())
    }

    fn psi(&self) -> f64 {
        self.layout.yaw_index().map_or(0.0, |k| self.x[k])
    }

    /// Covariance P in NED. Not between [`step_deferred`](Self::step_deferred) and
    /// [`finish`](Self::finish) (P is then still the a-priori one).
    pub fn covariance_ned(&self) -> &DMatrix<f64> {
        debug_assert!(!self.covariance_pending, "covariance read before finish()");
        &self.p
    }

    pub fn rejects(&self) -> RejectCounts {
        self.rejects
    }

    /// Forget the state; the next sample initializes (counters kept).
    pub fn reset(&mut self) {
        self.covariance_pending = false;
        self.time_usec = None;
        self.x.fill(0.0);
        self.p.copy_from(&self.m.p0);
    }

    /// Start at pose `y` (NED), zero velocity, P = T_s P0 T_s^T.
    pub fn initialize(&mut self, time_usec: u64, y: &DVector<f64>) {
        self.covariance_pending = false;
        let n = self.n();
        self.x.fill(0.0);
        self.x.rows_mut(0, n).copy_from(y);
        let psi = self.psi();
        let w = &mut self.work;
        self.layout.state_rotation_into(psi, &mut w.ts);
        self.p
            .quadform_tr_with_workspace(&mut w.col, 1.0, &w.ts, &self.m.p0, 0.0);
        self.time_usec = Some(time_usec);
    }

    /// `steps` nominal time updates with `tau_body` held (body axes, N / N m), see the
    /// module docs. Does nothing before initialization or with a non-finite or wrong-size tau.
    pub fn predict(&mut self, tau_body: &DVector<f64>, steps: u64) {
        self.finish();
        let usable = tau_body.len() == self.n() && tau_body.iter().all(|v| v.is_finite());
        if !(self.is_initialized() && usable) {
            return;
        }
        self.work.bu.gemv(1.0, &self.m.bd, tau_body, 0.0);
        for _ in 0..steps {
            self.time_update();
        }
    }

    /// One nominal time update of (x, P) with `work.bu` = Bd tau.
    fn time_update(&mut self) {
        let psi = self.psi();
        let (m, w) = (&self.m, &mut self.work);
        self.layout.state_rotation_into(psi, &mut w.ts);
        // body-aligned: x_b = T_s^T x, P_b = T_s^T P T_s
        w.xb.gemv_tr(1.0, &w.ts, &self.x, 0.0);
        w.pb.quadform_with_workspace(&mut w.col, 1.0, &self.p, &w.ts, 0.0);
        // x_b+ = Ad x_b + Bd tau, P_b+ = Ad P_b Ad^T + Wd
        w.xb_next.copy_from(&w.bu);
        w.xb_next.gemv(1.0, &m.ad, &w.xb, 1.0);
        w.p_next.copy_from(&m.wd);
        w.p_next
            .quadform_tr_with_workspace(&mut w.col, 1.0, &m.ad, &w.pb, 1.0);
        // back to NED: x = T_s x_b+, P = T_s P_b+ T_s^T
        self.x.gemv(1.0, &w.ts, &w.xb_next, 0.0);
        self.p
            .quadform_tr_with_workspace(&mut w.col, 1.0, &w.ts, &w.p_next, 0.0);
        symmetrize(&mut self.p, &mut w.p_next);
    }

    /// The covariance half of a measurement update (Joseph form) from the K^T and V the
    /// state half left in `work`; harmless to call at any time (the daemon calls it once
    /// the command is out).
    pub fn finish(&mut self) {
        if !std::mem::replace(&mut self.covariance_pending, false) {
            return;
        }
        let w = &mut self.work;
        // P+ = (I - K C) P (I - K C)^T + K V K^T
        w.ikc.fill_with_identity();
        w.ikc.gemm_tr(-1.0, &w.kt, &self.m.c, 1.0);
        w.p_next
            .quadform_tr_with_workspace(&mut w.col, 1.0, &w.ikc, &self.p, 0.0);
        w.p_next
            .quadform_with_workspace(&mut w.col_n, 1.0, &w.v, &w.kt, 1.0);
        std::mem::swap(&mut self.p, &mut w.p_next);
        symmetrize(&mut self.p, &mut w.p_next);
    }

    /// Measurement noise covariance in NED: diag(variance) if given, else T Vd T^T.
    fn noise_ned(&self, variance: Option<&DVector<f64>>) -> DMatrix<f64> {
        let n = self.n();
        let (mut v, mut tn, mut col) = (
            DMatrix::zeros(n, n),
            DMatrix::zeros(n, n),
            DVector::zeros(n),
        );
        noise_ned_into(
            &self.m.vd,
            &self.layout,
            self.psi(),
            variance,
            &mut tn,
            &mut col,
            &mut v,
        );
        v
    }

    /// The gain an update with the current P would use: K = P C^T (C P C^T + V)^-1 (NED,
    /// 2n x n). P is a-priori only after [`predict`](Self::predict) or right after
    /// initialization; after a `step` it is a-posteriori.
    pub fn gain(&self, variance: Option<&DVector<f64>>) -> Option<DMatrix<f64>> {
        debug_assert!(!self.covariance_pending, "gain read before finish()");
        let c = &self.m.c;
        let s = c * &self.p * c.transpose() + self.noise_ned(variance);
        // K^T = S^-1 C P (S and P symmetric)
        Some(s.cholesky()?.solve(&(c * &self.p)).transpose())
    }

    /// Measurement update with y (gated). Does not touch the time; checks values.
    pub fn update(
        &mut self,
        y: &DVector<f64>,
        variance: Option<&DVector<f64>>,
    ) -> Result<Innovation, RejectReason> {
        self.finish();
        self.update_counted(y, variance)?;
        self.finish();
        Ok(Innovation {
            innovation: self.work.nu.clone(),
            normalized: self.work.normalized.clone(),
        })
    }

    /// The state half of [`update`](Self::update), refusals counted, the covariance half
    /// left to [`finish`](Self::finish).
    fn update_counted(
        &mut self,
        y: &DVector<f64>,
        variance: Option<&DVector<f64>>,
    ) -> Result<(), RejectReason> {
        let r = check_values(y, variance, self.n()).and_then(|()| self.update_state(y, variance));
        if let Err(e) = &r {
            self.rejects.count(e);
        }
        r
    }

    /// nu, V, S, the gate, K^T and x^+ (module docs). On a refusal x and P are unchanged.
    fn update_state(
        &mut self,
        y: &DVector<f64>,
        variance: Option<&DVector<f64>>,
    ) -> Result<(), RejectReason> {
        let psi = self.psi();
        let (m, w) = (&self.m, &mut self.work);
        // nu = y - C x, the heading the short way
        w.nu.copy_from(y);
        w.nu.gemv(-1.0, &m.c, &self.x, 1.0);
        self.layout.wrap_angles(&mut w.nu);
        noise_ned_into(
            &m.vd,
            &self.layout,
            psi,
            variance,
            &mut w.tn,
            &mut w.col_n,
            &mut w.v,
        );
        // S = C P C^T + V
        w.s.copy_from(&w.v);
        w.s.quadform_tr_with_workspace(&mut w.col_n, 1.0, &m.c, &self.p, 1.0);
        for (i, z) in w.normalized.iter_mut().enumerate() {
            *z = w.nu[i].abs() / w.s[(i, i)].sqrt();
        }
        let gate_sigma = self.gate_sigma;
        let outside = |(_, z): &(usize, &f64)| !z.is_finite() || **z > gate_sigma;
        if let Some((axis, &normalized)) = w.normalized.iter().enumerate().find(outside) {
            return Err(RejectReason::Gate {
                axis,
                normalized,
                gate_sigma,
            });
        }
        // K^T = S^-1 C P (K = P C^T S^-1 transposed; S and P symmetric). The factor is
        // computed in S's own buffer, which is put back.
        w.kt.gemm_tr(1.0, &self.ct, &self.p, 0.0);
        let n = w.s.nrows();
        let Some(chol) = Cholesky::new(std::mem::replace(&mut w.s, DMatrix::zeros(0, 0))) else {
            w.s = DMatrix::zeros(n, n);
            return Err(RejectReason::Singular);
        };
        chol.solve_mut(&mut w.kt);
        w.s = chol.unpack_dirty();
        // x+ = x- + K nu
        self.x.gemv_tr(1.0, &w.kt, &w.nu, 1.0);
        self.covariance_pending = true;
        Ok(())
    }

    /// One sample: time update from the last sample with `tau_applied_body` held, then the
    /// gated measurement update (see module docs). The first sample initializes.
    pub fn step(
        &mut self,
        meas: &Measurement,
        tau_applied_body: &DVector<f64>,
    ) -> Result<StepReport, RejectReason> {
        let f = self.step_fused(meas, tau_applied_body)?;
        let (innovation, normalized_innovation) = if f.initialized {
            (DVector::zeros(self.n()), DVector::zeros(self.n()))
        } else {
            (self.work.nu.clone(), self.work.normalized.clone())
        };
        Ok(StepReport {
            time_usec: f.time_usec,
            predicted_steps: f.predicted_steps,
            initialized: f.initialized,
            innovation,
            normalized_innovation,
            fused: true,
        })
    }

    /// [`step`](Self::step) without building the report's vectors (no allocation).
    pub fn step_fused(
        &mut self,
        meas: &Measurement,
        tau_applied_body: &DVector<f64>,
    ) -> Result<Fused, RejectReason> {
        let r = self.step_deferred(meas, tau_applied_body);
        self.finish();
        r
    }

    /// [`step_fused`](Self::step_fused) with the covariance update left to
    /// [`finish`](Self::finish), which must follow (module docs: the daemon's split). The
    /// state x_hat^+ is final.
    pub fn step_deferred(
        &mut self,
        meas: &Measurement,
        tau_applied_body: &DVector<f64>,
    ) -> Result<Fused, RejectReason> {
        self.finish();
        let n = self.n();
        let pre = check_values(&meas.y, meas.variance.as_ref(), n).and_then(|()| {
            if tau_applied_body.len() != n {
                Err(RejectReason::Dimension {
                    expected: n,
                    got: tau_applied_body.len(),
                })
            } else if tau_applied_body.iter().any(|v| !v.is_finite()) {
                Err(RejectReason::NonFinite)
            } else {
                Ok(())
            }
        });
        if let Err(e) = pre {
            self.rejects.count(&e);
            return Err(e);
        }
        let restart = Fused {
            time_usec: meas.time_usec,
            predicted_steps: 0,
            initialized: true,
        };
        let Some(last) = self.time_usec else {
            self.initialize(meas.time_usec, &meas.y);
            return Ok(restart);
        };
        if meas.time_usec <= last {
            let e = RejectReason::OutOfOrder {
                time_usec: meas.time_usec,
                last_usec: last,
            };
            self.rejects.count(&e);
            return Err(e);
        }
        let gap_s = (meas.time_usec - last) as f64 * 1e-6;
        let steps = ((gap_s / self.m.dt_s).round() as u64).max(1);
        if steps > self.max_gap_steps {
            self.initialize(meas.time_usec, &meas.y);
            return Ok(restart);
        }
        self.predict(tau_applied_body, steps);
        self.time_usec = Some(meas.time_usec);
        self.update_counted(&meas.y, meas.variance.as_ref())?;
        Ok(Fused {
            time_usec: meas.time_usec,
            predicted_steps: steps,
            initialized: false,
        })
    }
}

/// A gap of `gap_s` in nominal steps of `dt_s` (at least one).
fn gap_steps(gap_s: f64, dt_s: f64) -> u64 {
    (gap_s / dt_s).round().max(1.0) as u64
}

/// P <- (P + P^T) / 2, with `pt` (same shape) as the buffer for P^T.
fn symmetrize(p: &mut DMatrix<f64>, pt: &mut DMatrix<f64>) {
    p.transpose_to(pt);
    *p += &*pt;
    *p *= 0.5;
}

/// The NED measurement noise V into `out` (n x n): diag(variance) if given, else
/// T(psi) Vd T(psi)^T (`tn` and `col` are buffers, n x n and n).
fn noise_ned_into(
    vd: &DMatrix<f64>,
    layout: &DofLayout,
    psi_rad: f64,
    variance: Option<&DVector<f64>>,
    tn: &mut DMatrix<f64>,
    col: &mut DVector<f64>,
    out: &mut DMatrix<f64>,
) {
    match variance {
        Some(v) => {
            out.fill(0.0);
            out.set_diagonal(v);
        }
        None => {
            layout.rotation_into(psi_rad, tn);
            out.quadform_tr_with_workspace(col, 1.0, tn, vd, 0.0);
        }
    }
}

fn check_values(
    y: &DVector<f64>,
    variance: Option<&DVector<f64>>,
    n: usize,
) -> Result<(), RejectReason> {
    if y.len() != n {
        return Err(RejectReason::Dimension {
            expected: n,
            got: y.len(),
        });
    }
    if y.as_slice().iter().any(|v| !v.is_finite()) {
        return Err(RejectReason::NonFinite);
    }
    if let Some(v) = variance {
        if v.len() != n {
            return Err(RejectReason::Dimension {
                expected: n,
                got: v.len(),
            });
        }
        if v.as_slice().iter().any(|s| !s.is_finite() || *s <= 0.0) {
            return Err(RejectReason::BadVariance);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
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
                plain.x, split.x,
                "x at {k}: want the plain step's, got the split's"
            );
            split.finish();
            assert_eq!(
                plain.p, split.p,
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
}
