//! [`KalmanFilter`]: the equations of the module docs on buffers sized at construction.

use nalgebra::{Cholesky, DMatrix, DVector};

use super::{
    DEFAULT_MAX_GAP_S, EstimatorError, Fused, Innovation, KalmanMatrices, Measurement,
    RejectCounts, RejectReason, StepReport,
};
use crate::config::Dof;
use crate::control::frame::DofLayout;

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
    /// tau - tau_op (n), Bd (tau - tau_op), the state in body-aligned coordinates before and
    /// after Ad (2n).
    du: DVector<f64>,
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
            du: DVector::zeros(n),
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
        if m.tau_op.len() != n {
            return Err(EstimatorError::Shape {
                what: "tau_op",
                expected: (n, 1),
                got: (m.tau_op.len(), 1),
            });
        }
        if m.tau_op.iter().any(|v| !v.is_finite()) {
            return Err(EstimatorError::Invalid("tau_op"));
        }
        if m.heading_op_rad.is_some_and(|h| !h.is_finite()) {
            return Err(EstimatorError::Invalid("heading_op_rad"));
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
        let w = &mut self.work;
        w.du.copy_from(tau_body);
        w.du -= &self.m.tau_op;
        w.bu.gemv(1.0, &self.m.bd, &w.du, 0.0);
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
        // at an operating point Ad acts on the heading deviation (module docs)
        let heading_shift = match (m.heading_op_rad, self.layout.yaw_index()) {
            (Some(psi0), Some(iy)) => {
                let dev = crate::control::wrap_pi(w.xb[iy] - psi0);
                let shift = w.xb[iy] - dev;
                w.xb[iy] = dev;
                Some((iy, shift))
            }
            _ => None,
        };
        // x_b+ = Ad x_b + Bd (tau - tau_op), P_b+ = Ad P_b Ad^T + Wd
        w.xb_next.copy_from(&w.bu);
        w.xb_next.gemv(1.0, &m.ad, &w.xb, 1.0);
        if let Some((iy, shift)) = heading_shift {
            w.xb_next[iy] += shift;
        }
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
