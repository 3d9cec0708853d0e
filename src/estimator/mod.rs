//! The running discrete Kalman filter (paper eq. 9-11, discretized: REPORT sec. 5) on the
//! plant x = [eta; nu] of the controlled DOFs, with an innovation gate.
//!
//! # Frames
//! The state is kept in NED: positions and heading, and NED velocities R(psi) nu. The design
//! matrices (Ad, Bd, Wd, Vd) are those of the psi = 0 design; each time update transforms the
//! state and covariance to body-aligned coordinates with T(psi_hat) (see
//! [`crate::control::frame`]), applies Ad, Bd (tau in body axes) and Wd, and transforms back.
//! The heading estimate is kept continuous (unwrapped) inside and wrapped on output; heading
//! innovations are wrapped to (-pi, pi].
//!
//! # Order (current-estimator form, REPORT sec. 5)
//! [`KalmanFilter::step`] with sample y_k and the tau that was applied since the last sample:
//! 1. time update from the last sample to this one with that tau held (k = round(gap / dt)
//!    nominal steps, k >= 1), which is the "time update with u_{k-1}" of the previous cycle;
//! 2. measurement update with y_k (gated).
//!
//! The controller then computes u_k from the a-posteriori estimate, and the tau actually
//! applied (after saturation) is passed to the next `step`. [`predict`](KalmanFilter::predict)
//! and [`update`](KalmanFilter::update) are the two halves, without time bookkeeping.
//!
//! # Work after the command (the daemon's split)
//! Only x_hat^+ is needed for u_k; the covariance update and the next sample's time update
//! are not. [`KalmanFilter::step_deferred`] does the time update (taking one step computed
//! ahead when there is one) and the state update and leaves the Joseph-form covariance
//! update pending; [`KalmanFilter::finish`], called once the command is out, does it and
//! runs the next nominal time update ahead with the tau just applied. The same operations
//! on the same operands: the numbers are bit-identical to [`KalmanFilter::step`]
//! (tests/step_exact.rs).

mod kernels;

use nalgebra::{DMatrix, DVector};

use crate::config::Dof;
use crate::control::ControlError;
use crate::control::frame::{DofLayout, HeadingTrig};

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
    /// `m.ad`'s non-zero entries (the time update's products skip the exact zeros).
    ad: kernels::SparseRows,
    layout: DofLayout,
    gate_sigma: f64,
    /// Gaps longer than this many nominal steps restart the filter from the sample.
    max_gap_steps: u64,
    x: DVector<f64>,
    p: DMatrix<f64>,
    time_usec: Option<u64>,
    rejects: RejectCounts,
    /// Buffers of the per-sample algebra (no allocation in the time update).
    work: Work,
    /// The Joseph covariance update of the last [`step_deferred`](Self::step_deferred) is
    /// still to run (its operands are in `work`).
    joseph_pending: bool,
    /// One nominal time update from (x, P), run by [`finish`](Self::finish) with `tau`.
    ahead: Ahead,
}

/// A time-update step computed before its sample arrived; also the output buffers of every
/// time-update step (each step writes here and swaps with the filter's x and P).
#[derive(Debug, Clone)]
struct Ahead {
    x: DVector<f64>,
    p: DMatrix<f64>,
    /// The tau it was computed with (compared bit for bit before use).
    tau: DVector<f64>,
    /// Holds a step from the current (x, P); cleared by anything that changes them.
    valid: bool,
}

/// Preallocated storage for [`KalmanFilter::predict`] (Bd tau; the body-frame copies are on
/// the time-update kernel's stack) and the gain and Joseph-form update: a fused sample
/// allocates only the two vectors it reports.
#[derive(Debug, Clone)]
struct Work {
    /// Bd tau (2n).
    bu: DVector<f64>,
    /// NED measurement noise V (n x n).
    v: DMatrix<f64>,
    /// Innovation covariance S = C P C^T + V, then its Cholesky factor (n x n).
    s: DMatrix<f64>,
    /// K^T = S^-1 C P (n x 2n).
    kt: DMatrix<f64>,
    /// Innovation and |nu_i| / sqrt(S_ii) of the last update (n).
    nu: DVector<f64>,
    normalized: DVector<f64>,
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
        let max_gap_steps = (DEFAULT_MAX_GAP_S / m.dt_s).round().max(1.0) as u64;
        let p = m.p0.clone();
        let work = Work {
            bu: DVector::zeros(2 * n),
            v: DMatrix::zeros(n, n),
            s: DMatrix::zeros(n, n),
            kt: DMatrix::zeros(n, 2 * n),
            nu: DVector::zeros(n),
            normalized: DVector::zeros(n),
        };
        let ahead = Ahead {
            x: DVector::zeros(2 * n),
            p: DMatrix::zeros(2 * n, 2 * n),
            tau: DVector::zeros(n),
            valid: false,
        };
        Ok(KalmanFilter {
            ad: kernels::SparseRows::new(&m.ad),
            m,
            layout,
            gate_sigma,
            max_gap_steps,
            x: DVector::zeros(2 * n),
            p,
            time_usec: None,
            rejects: RejectCounts::default(),
            work,
            joseph_pending: false,
            ahead,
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
        self.settle();
        self.ahead.valid = false;
        self.max_gap_steps = fresh.max_gap_steps;
        self.ad = fresh.ad;
        self.m = fresh.m;
        Ok(())
    }

    /// Gaps longer than `max_gap_s` restart the filter from the sample (default 10 s).
    pub fn set_max_gap_s(&mut self, max_gap_s: f64) {
        if max_gap_s.is_finite() && max_gap_s > 0.0 {
            self.max_gap_steps = (max_gap_s / self.m.dt_s).round().max(1.0) as u64;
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
        self.layout
            .yaw_index()
            .map_or(0.0, |k| crate::control::wrap_pi(self.x[k]))
    }

    fn psi(&self) -> f64 {
        self.layout.yaw_index().map_or(0.0, |k| self.x[k])
    }

    /// Covariance P in NED. Not between [`step_deferred`](Self::step_deferred) and
    /// [`finish`](Self::finish) (P is then still the a-priori one).
    pub fn covariance_ned(&self) -> &DMatrix<f64> {
        debug_assert!(!self.joseph_pending, "covariance read before finish()");
        &self.p
    }

    pub fn rejects(&self) -> RejectCounts {
        self.rejects
    }

    /// Forget the state; the next sample initializes (counters kept).
    pub fn reset(&mut self) {
        self.joseph_pending = false;
        self.ahead.valid = false;
        self.time_usec = None;
        self.x.fill(0.0);
        self.p = self.m.p0.clone();
    }

    /// Start at pose `y` (NED), zero velocity, P = T P0 T^T.
    pub fn initialize(&mut self, time_usec: u64, y: &DVector<f64>) {
        self.joseph_pending = false;
        self.ahead.valid = false;
        let n = self.n();
        self.x = DVector::zeros(2 * n);
        self.x.rows_mut(0, n).copy_from(y);
        let t = self.layout.state_rotation(self.psi());
        self.p = &t * &self.m.p0 * t.transpose();
        self.time_usec = Some(time_usec);
    }

    /// `steps` nominal time updates with `tau_body` held (body axes, N / N m):
    /// x_b = T^T x_n; x_b+ = Ad x_b + Bd tau; P_b+ = Ad P_b Ad^T + Wd; back to NED.
    /// Does nothing before initialization or with a non-finite or wrong-size tau.
    /// The first step is the one [`finish`](Self::finish) computed ahead when it was made
    /// from this (x, P) with the same tau.
    pub fn predict(&mut self, tau_body: &DVector<f64>, mut steps: u64) {
        self.settle();
        if !self.usable_tau(tau_body) {
            return;
        }
        let ahead = std::mem::replace(&mut self.ahead.valid, false);
        if steps > 0 && ahead && same_bits(&self.ahead.tau, tau_body) {
            self.take_ahead();
            steps -= 1;
        }
        if steps == 0 {
            return;
        }
        self.work.bu.gemv(1.0, &self.m.bd, tau_body, 0.0);
        for _ in 0..steps {
            self.time_update_ahead();
            self.take_ahead();
        }
    }

    fn usable_tau(&self, tau_body: &DVector<f64>) -> bool {
        self.is_initialized()
            && tau_body.len() == self.n()
            && tau_body.iter().all(|v| v.is_finite())
    }

    /// One nominal time update of (x, P) with `work.bu` = Bd tau, into `ahead`.
    fn time_update_ahead(&mut self) {
        // The frame rotation T_s only mixes the (x, y) pair: applied in place
        // (`rotate_state_*`) rather than as dense 2n x 2n products.
        let update = kernels::TimeUpdate {
            ad: &self.ad,
            wd: self.m.wd.as_slice(),
            bu: self.work.bu.as_slice(),
            layout: &self.layout,
            psi: HeadingTrig::new(self.psi()),
        };
        kernels::time_update(
            self.ahead.x.as_mut_slice(),
            self.ahead.p.as_mut_slice(),
            self.x.as_slice(),
            self.p.as_slice(),
            &update,
            self.layout.n(),
        );
    }

    /// (x, P) <- the step in `ahead` (swapped: its buffers become the next step's output).
    fn take_ahead(&mut self) {
        std::mem::swap(&mut self.x, &mut self.ahead.x);
        std::mem::swap(&mut self.p, &mut self.ahead.p);
        self.ahead.valid = false;
    }

    /// The work a sample leaves after its command: the pending covariance update, then the
    /// next nominal time update with `tau_next_body` (the tau just applied), kept for the
    /// next [`predict`](Self::predict). Harmless to call at any time.
    pub fn finish(&mut self, tau_next_body: &DVector<f64>) {
        self.settle();
        self.ahead.valid = false;
        if !self.usable_tau(tau_next_body) {
            return;
        }
        self.work.bu.gemv(1.0, &self.m.bd, tau_next_body, 0.0);
        self.time_update_ahead();
        self.ahead.tau.copy_from(tau_next_body);
        self.ahead.valid = true;
    }

    /// Runs a pending covariance update.
    fn settle(&mut self) {
        if self.joseph_pending {
            self.joseph_pending = false;
            self.joseph();
        }
    }

    /// Measurement noise covariance in NED: diag(variance) if given, else T Vd T^T.
    fn noise_ned(&self, variance: Option<&DVector<f64>>) -> DMatrix<f64> {
        let n = self.n();
        let mut v = DMatrix::zeros(n, n);
        noise_ned_into(&self.m.vd, &self.layout, self.psi(), variance, &mut v);
        v
    }

    /// The gain an update with the current P would use: K = P C^T (C P C^T + V)^-1 (NED,
    /// 2n x n). P is a-priori only after [`predict`](Self::predict) or right after
    /// initialization; after a `step` it is a-posteriori.
    pub fn gain(&self, variance: Option<&DVector<f64>>) -> Option<DMatrix<f64>> {
        debug_assert!(!self.joseph_pending, "gain read before finish()");
        self.gain_with_noise(&self.noise_ned(variance))
    }

    /// [`gain`](Self::gain) with the NED measurement noise already formed.
    fn gain_with_noise(&self, v: &DMatrix<f64>) -> Option<DMatrix<f64>> {
        let n = self.n();
        let s = self.p.view((0, 0), (n, n)) + v;
        let chol = s.cholesky()?;
        let pct = self.p.columns(0, n).into_owned();
        // K = P C^T S^-1, S symmetric: K^T = S^-1 C P.
        Some(chol.solve(&pct.transpose()).transpose())
    }

    /// Measurement update with y (gated). Does not touch the time; checks values.
    pub fn update(
        &mut self,
        y: &DVector<f64>,
        variance: Option<&DVector<f64>>,
    ) -> Result<Innovation, RejectReason> {
        self.settle();
        self.update_in_place(y, variance)?;
        self.settle();
        Ok(Innovation {
            innovation: self.work.nu.clone(),
            normalized: self.work.normalized.clone(),
        })
    }

    /// [`update`](Self::update) leaving the innovation in `work` (no allocation) and the
    /// covariance update pending (see [`settle`](Self::settle)).
    fn update_in_place(
        &mut self,
        y: &DVector<f64>,
        variance: Option<&DVector<f64>>,
    ) -> Result<(), RejectReason> {
        let r = self.try_update(y, variance);
        if let Err(e) = &r {
            self.rejects.count(e);
        }
        r
    }

    fn try_update(
        &mut self,
        y: &DVector<f64>,
        variance: Option<&DVector<f64>>,
    ) -> Result<(), RejectReason> {
        let n = self.n();
        check_values(y, variance, n)?;
        let update = kernels::MeasurementUpdate {
            y: y.as_slice(),
            variance: variance.map(|v| v.as_slice()),
            vd: self.m.vd.as_slice(),
            layout: &self.layout,
            psi_rad: self.psi(),
            gate_sigma: self.gate_sigma,
        };
        let w = &mut self.work;
        let mut work = kernels::UpdateWork {
            nu: w.nu.as_mut_slice(),
            normalized: w.normalized.as_mut_slice(),
            v: w.v.as_mut_slice(),
            s: w.s.as_mut_slice(),
            kt: w.kt.as_mut_slice(),
        };
        kernels::measurement_update(self.x.as_mut_slice(), self.p.as_slice(), &update, &mut work)?;
        self.ahead.valid = false;
        self.joseph_pending = true;
        Ok(())
    }

    /// The covariance half of the update, from the K^T, V and a-priori P it left (Joseph
    /// form, [`kernels::joseph`]).
    fn joseph(&mut self) {
        let n = self.n();
        let w = &mut self.work;
        kernels::joseph(self.p.as_mut_slice(), w.kt.as_slice(), w.v.as_slice(), n);
        kernels::symmetrize(self.p.as_mut_slice(), n);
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
        self.settle();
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
        self.settle();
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
        self.update_in_place(&meas.y, meas.variance.as_ref())?;
        Ok(Fused {
            time_usec: meas.time_usec,
            predicted_steps: steps,
            initialized: false,
        })
    }
}

/// Equal bit for bit (so a step computed ahead is used only when it is exactly the one asked).
fn same_bits(a: &DVector<f64>, b: &DVector<f64>) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b.iter())
            .all(|(x, y)| x.to_bits() == y.to_bits())
}

/// [`KalmanFilter::noise_ned`] into `out` (n x n): diag(variance) if given, else T Vd T^T.
fn noise_ned_into(
    vd: &DMatrix<f64>,
    layout: &DofLayout,
    psi_rad: f64,
    variance: Option<&DVector<f64>>,
    out: &mut DMatrix<f64>,
) {
    match variance {
        Some(v) => {
            out.fill(0.0);
            out.set_diagonal(v);
        }
        None => {
            out.copy_from(vd);
            layout.rotate_cov(out, psi_rad, false);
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

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// The daemon's split (state update, command, then covariance and the next time update
    /// ahead) gives the numbers of the plain step bit for bit, through the cases that must
    /// not use the step computed ahead: gaps of several samples, gated samples, a tau that
    /// changed after `finish`, a restart, and a design swap.
    #[test]
    fn deferred_step_with_finish_is_bit_identical_to_step() {
        let mut plain = filter();
        let mut split = filter();
        let mut t = 1_000_000u64;
        let mut tau = DVector::from_vec(vec![0.0, 0.0, 0.0]);
        let (mut gated, mut gaps, mut used_ahead) = (0, 0, 0);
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
            used_ahead += usize::from(split.ahead.valid && same_bits(&split.ahead.tau, &tau));
            let b = split.step_deferred(&m, &tau);
            assert_eq!(a, b, "sample {k}");
            gated += usize::from(matches!(a, Err(RejectReason::Gate { .. })));
            // the state is final before finish: the command is computed from it
            assert_eq!(
                bits(plain.x.as_slice()),
                bits(split.x.as_slice()),
                "x at {k}"
            );
            let next = DVector::from_vec(vec![40.0 * s.sin(), -25.0 * s.cos(), 3.0]);
            split.finish(&next);
            tau = if k % 11 == 4 { next * 0.5 } else { next };
            assert_eq!(
                bits(plain.p.as_slice()),
                bits(split.p.as_slice()),
                "P at {k}"
            );
        }
        assert_eq!(bits(plain.x.as_slice()), bits(split.x.as_slice()));
        assert!(gated >= 5 && gaps >= 10, "gated {gated}, gaps {gaps}");
        assert!(
            used_ahead > 300,
            "the step ahead was used {used_ahead} times"
        );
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
