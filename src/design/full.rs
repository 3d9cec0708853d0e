//! The full integral-LQG design (paper eq. 3-4, 9-15) with the conventions of the reference
//! `ilqg.py`, and its predicted closed-loop RMS.

use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use super::DesignError;
use super::gains::{Dlqe, Dlqr, Lqe, Lqr, dlqe, dlqr, lqe, lqr};
use super::json::{mat, vector};
use super::linalg::symmetrize;
use super::lyapunov::{LyapunovError, dlyap};
use crate::config::Dof;
use crate::model::{
    Augmented, LinearModel, ModelError, Zoh, augment_integral, check_psd, check_spd, zoh,
};

/// Everything a design needs, per controlled DOF (n of them, in `dofs` order).
#[derive(Debug, Clone, PartialEq)]
pub struct DesignSpec {
    /// Controlled DOFs; x = [eta; nu] follows this order.
    pub dofs: Vec<Dof>,
    /// Rigid-body plus added-mass inertia M (n x n, SPD).
    pub m: DMatrix<f64>,
    /// Linear damping D (n x n): symmetric PSD in still water, any finite matrix at an
    /// operating point.
    pub d: DMatrix<f64>,
    /// Stiffness K (n x n, M nu_dot = tau - D nu - K eta): zero in still water.
    pub k: DMatrix<f64>,
    /// State weight Q on x = [eta; nu] (2n x 2n, PSD).
    pub q: DMatrix<f64>,
    /// Integral weight Qe on e (n x n, PSD).
    pub qe: DMatrix<f64>,
    /// Input weight R on u = tau (n x n, SPD).
    pub r: DMatrix<f64>,
    /// Disturbance force standard deviation per DOF and control step (N or N m).
    pub disturbance_std: DVector<f64>,
    /// Measurement standard deviation per DOF and sample (m or rad).
    pub measurement_std: DVector<f64>,
    /// Control period (s).
    pub dt_s: f64,
}

/// Continuous plant of eq. 3-4.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Plant {
    #[serde(rename = "M", serialize_with = "mat")]
    pub m: DMatrix<f64>,
    #[serde(rename = "D", serialize_with = "mat")]
    pub d: DMatrix<f64>,
    /// Stiffness (zero in still water).
    #[serde(rename = "K", serialize_with = "mat")]
    pub k: DMatrix<f64>,
    /// The steady force the current needs at the operating point, body axes (N, N m; zero in
    /// still water): u of the model is tau - tau_op.
    #[serde(serialize_with = "vector")]
    pub tau_op: DVector<f64>,
    #[serde(rename = "A", serialize_with = "mat")]
    pub a: DMatrix<f64>,
    #[serde(rename = "B", serialize_with = "mat")]
    pub b: DMatrix<f64>,
    #[serde(rename = "C", serialize_with = "mat")]
    pub c: DMatrix<f64>,
    #[serde(rename = "Bw", serialize_with = "mat")]
    pub bw: DMatrix<f64>,
}

/// Weights and noise intensities (continuous).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Weights {
    #[serde(rename = "Q", serialize_with = "mat")]
    pub q: DMatrix<f64>,
    #[serde(rename = "Qe", serialize_with = "mat")]
    pub qe: DMatrix<f64>,
    #[serde(rename = "R", serialize_with = "mat")]
    pub r: DMatrix<f64>,
    /// Process noise intensity entering via Bw: dt I (w of unit variance per control step).
    #[serde(rename = "W", serialize_with = "mat")]
    pub w: DMatrix<f64>,
    /// Measurement noise intensity: Vd dt.
    #[serde(rename = "V", serialize_with = "mat")]
    pub v: DMatrix<f64>,
}

/// Continuous-time design.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ContinuousDesign {
    #[serde(rename = "A_aug", serialize_with = "mat")]
    pub a_aug: DMatrix<f64>,
    #[serde(rename = "B_aug", serialize_with = "mat")]
    pub b_aug: DMatrix<f64>,
    /// Eq. 14: K = R^-1 B_aug^T P, u = -K [x - x_ref; e].
    #[serde(rename = "K", serialize_with = "mat")]
    pub k: DMatrix<f64>,
    /// Eq. 15 CARE solution on the augmented plant.
    #[serde(rename = "P", serialize_with = "mat")]
    pub p: DMatrix<f64>,
    /// Kalman gain L = S C^T V^-1.
    #[serde(rename = "L", serialize_with = "mat")]
    pub l: DMatrix<f64>,
    /// Filter error covariance.
    #[serde(rename = "S", serialize_with = "mat")]
    pub s: DMatrix<f64>,
    pub poles_regulator: Vec<[f64; 2]>,
    pub poles_estimator: Vec<[f64; 2]>,
}

/// Discrete-time design at `dt_s`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DiscreteDesign {
    /// ZOH of A_aug (the integrator row is the exact ZOH, not the Euler law used online).
    #[serde(rename = "Ad", serialize_with = "mat")]
    pub ad: DMatrix<f64>,
    #[serde(rename = "Bd", serialize_with = "mat")]
    pub bd: DMatrix<f64>,
    #[serde(rename = "Qd", serialize_with = "mat")]
    pub qd: DMatrix<f64>,
    #[serde(rename = "Rd", serialize_with = "mat")]
    pub rd: DMatrix<f64>,
    /// DARE gain on (Ad, Bd, Qd, Rd).
    #[serde(rename = "K", serialize_with = "mat")]
    pub k: DMatrix<f64>,
    /// Per-step process noise covariance on x: Gw Gw^T, (Ad, Gw) = ZOH(A, Bw).
    #[serde(rename = "Wd", serialize_with = "mat")]
    pub wd: DMatrix<f64>,
    #[serde(rename = "Vd", serialize_with = "mat")]
    pub vd: DMatrix<f64>,
    /// Measurement-update gain: x_hat+ = x_hat- + L (y - C x_hat-).
    #[serde(rename = "L", serialize_with = "mat")]
    pub l: DMatrix<f64>,
    pub poles_regulator: Vec<[f64; 2]>,
    pub poles_estimator: Vec<[f64; 2]>,
}

/// The predicted stationary RMS of the discrete closed loop. `None` (JSON null)
/// when the DOFs it needs are not controlled.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Predicted {
    /// sqrt(E[dx^2 + dy^2]) over the X and Y DOFs present.
    pub rms_position_m: Option<f64>,
    /// RMS heading error (Yaw DOF).
    pub rms_heading_rad: Option<f64>,
}

/// Stationary RMS figures from a covariance on x.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RmsPrediction {
    pub rms_position_m: Option<f64>,
    pub rms_heading_rad: Option<f64>,
    pub rms_depth_m: Option<f64>,
    /// sqrt of the diagonal for eta, in `dofs` order (m or rad).
    pub rms_per_dof: Vec<f64>,
}

/// What the daemon needs beyond the interface's design object.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DesignExtra {
    pub dofs: Vec<Dof>,
    /// Plain LQG (no integrator) continuous gain on x.
    #[serde(rename = "K_plain_continuous", serialize_with = "mat")]
    pub k_plain_continuous: DMatrix<f64>,
    pub poles_regulator_plain_continuous: Vec<[f64; 2]>,
    /// Plain LQG discrete gain on x (DARE on the plant ZOH, Q dt, R dt).
    #[serde(rename = "K_plain_discrete", serialize_with = "mat")]
    pub k_plain_discrete: DMatrix<f64>,
    pub poles_regulator_plain_discrete: Vec<[f64; 2]>,
    /// DARE solution of the discrete integral regulator.
    #[serde(rename = "P_discrete", serialize_with = "mat")]
    pub p_discrete: DMatrix<f64>,
    /// Discrete filter a-priori error covariance.
    #[serde(rename = "S_pred", serialize_with = "mat")]
    pub s_pred: DMatrix<f64>,
    /// Discrete filter a-posteriori error covariance.
    #[serde(rename = "S_post", serialize_with = "mat")]
    pub s_post: DMatrix<f64>,
    /// Predictor gain Ad L (python-control `dlqe`, MATLAB `kalman`).
    #[serde(rename = "L_predictor", serialize_with = "mat")]
    pub l_predictor: DMatrix<f64>,
    /// Per-DOF detail of `predicted` (integral LQG, measurement integrated).
    pub predicted_detail: RmsPrediction,
    /// The same loop without the integrator.
    pub predicted_plain_lqg: RmsPrediction,
    /// Filter floor: the a-priori filter error alone.
    pub floor_apriori: RmsPrediction,
    /// Stationary covariance of x in the integral loop (behind `predicted`).
    #[serde(rename = "Sigma_x", serialize_with = "mat")]
    pub sigma_x: DMatrix<f64>,
}

/// The complete design: serializes to the object of `holdfast design --json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Design {
    pub dt_s: f64,
    pub plant: Plant,
    pub weights: Weights,
    pub continuous: ContinuousDesign,
    pub discrete: DiscreteDesign,
    pub predicted: Predicted,
    pub extra: DesignExtra,
    /// Where the model was linearized; None for the still-water design of eq. 3.
    pub operating_point: Option<super::OperatingPoint>,
}

impl Design {
    /// Number of controlled DOFs n.
    pub fn n_dof(&self) -> usize {
        self.extra.dofs.len()
    }
    /// Plant part of the discrete design: (Ad, Bd) of the 2n-state plant.
    pub fn discrete_plant(&self) -> (DMatrix<f64>, DMatrix<f64>) {
        let nx = 2 * self.n_dof();
        (
            self.discrete.ad.view((0, 0), (nx, nx)).into_owned(),
            self.discrete
                .bd
                .view((0, 0), (nx, self.n_dof()))
                .into_owned(),
        )
    }
    /// Discrete gains split as (Kx on x - x_ref, Ke on e).
    pub fn discrete_gains(&self) -> (DMatrix<f64>, DMatrix<f64>) {
        let n = self.n_dof();
        (
            self.discrete.k.view((0, 0), (n, 2 * n)).into_owned(),
            self.discrete.k.view((0, 2 * n), (n, n)).into_owned(),
        )
    }
}

fn block_diag(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let (ra, ca) = a.shape();
    let (rb, cb) = b.shape();
    let mut out = DMatrix::zeros(ra + rb, ca + cb);
    out.view_mut((0, 0), (ra, ca)).copy_from(a);
    out.view_mut((ra, ca), (rb, cb)).copy_from(b);
    out
}

fn rms_from_cov(dofs: &[Dof], sx: &DMatrix<f64>) -> RmsPrediction {
    let var = |i: usize| sx[(i, i)].max(0.0);
    let per: Vec<f64> = (0..dofs.len()).map(|i| var(i).sqrt()).collect();
    let find = |d: Dof| dofs.iter().position(|&x| x == d);
    let horiz: Vec<usize> = [Dof::X, Dof::Y].iter().filter_map(|&d| find(d)).collect();
    RmsPrediction {
        rms_position_m: if horiz.is_empty() {
            None
        } else {
            Some(horiz.iter().map(|&i| var(i)).sum::<f64>().sqrt())
        },
        rms_heading_rad: find(Dof::Yaw).map(|i| var(i).sqrt()),
        rms_depth_m: find(Dof::Z).map(|i| var(i).sqrt()),
        rms_per_dof: per,
    }
}

fn check_std(
    name: &'static str,
    v: &DVector<f64>,
    n: usize,
    positive: bool,
) -> Result<(), ModelError> {
    if v.len() != n {
        return Err(ModelError::Length {
            name,
            expected: n,
            len: v.len(),
        });
    }
    for (index, &value) in v.iter().enumerate() {
        let ok = value.is_finite() && if positive { value > 0.0 } else { value >= 0.0 };
        if !ok {
            return Err(ModelError::BadStd { name, index, value });
        }
    }
    Ok(())
}

/// Stationary covariance of x for the implemented discrete loop (ilqg.py `cl_cov_discrete`,
/// integrate = "measurement"): z = [x; e; x_hat-], per step: measurement update,
/// u = -Kx x_hat - Ke e, e+ = e - dt y, plant and time update. `ke = None`: plain LQG.
#[allow(clippy::too_many_arguments)]
fn closed_loop_cov(
    ad: &DMatrix<f64>,
    bd: &DMatrix<f64>,
    c: &DMatrix<f64>,
    wd: &DMatrix<f64>,
    vd: &DMatrix<f64>,
    kx: &DMatrix<f64>,
    ke: Option<&DMatrix<f64>>,
    l: &DMatrix<f64>,
    dt_s: f64,
) -> Result<DMatrix<f64>, LyapunovError> {
    let nx = ad.nrows();
    let p = c.nrows();
    let lc = l * c;
    let ilc = DMatrix::identity(nx, nx) - &lc;
    let bkx = bd * kx;
    let ambk = ad - &bkx;
    let pe = if ke.is_some() { p } else { 0 };
    let dim = 2 * nx + pe;
    let (ie, ih) = (nx, nx + pe);
    let mut phi = DMatrix::zeros(dim, dim);
    phi.view_mut((0, 0), (nx, nx)).copy_from(&(ad - &bkx * &lc));
    phi.view_mut((0, ih), (nx, nx)).copy_from(&(-&bkx * &ilc));
    phi.view_mut((ih, 0), (nx, nx)).copy_from(&(&ambk * &lc));
    phi.view_mut((ih, ih), (nx, nx)).copy_from(&(&ambk * &ilc));
    // noise input for v: [-Bd Kx L; -dt I; (Ad - Bd Kx) L]
    let mut gv = DMatrix::zeros(dim, p);
    gv.view_mut((0, 0), (nx, p)).copy_from(&(-&bkx * l));
    gv.view_mut((ih, 0), (nx, p)).copy_from(&(&ambk * l));
    if let Some(ke) = ke {
        let bke = -(bd * ke);
        phi.view_mut((0, ie), (nx, p)).copy_from(&bke);
        phi.view_mut((ih, ie), (nx, p)).copy_from(&bke);
        phi.view_mut((ie, 0), (p, nx)).copy_from(&(c * -dt_s));
        for i in 0..p {
            phi[(ie + i, ie + i)] = 1.0;
            gv[(ie + i, i)] = -dt_s;
        }
    }
    let mut qcl = &gv * vd * gv.transpose();
    let mut top = qcl.view_mut((0, 0), (nx, nx));
    top += wd;
    let sig = dlyap(&phi, &qcl)?;
    Ok(sig.view((0, 0), (nx, nx)).into_owned())
}

/// The validated inputs of a design: the model of eq. 3-4, its integral augmentation
/// (eq. 12) and the weights and noise covariances the solves take.
struct Inputs {
    model: LinearModel,
    aug: Augmented,
    /// blockdiag(Q, Qe).
    q_aug: DMatrix<f64>,
    /// Process noise intensity dt I.
    w: DMatrix<f64>,
    /// Measurement noise covariance per sample, diag(measurement_std^2).
    vd: DMatrix<f64>,
    /// Measurement noise intensity Vd dt.
    v: DMatrix<f64>,
}

impl Inputs {
    fn new(spec: &DesignSpec) -> Result<Self, DesignError> {
        let n = spec.dofs.len();
        if n == 0 {
            return Err(DesignError::NoDofs);
        }
        for (i, d) in spec.dofs.iter().enumerate() {
            if spec.dofs[..i].contains(d) {
                return Err(DesignError::DuplicateDof { dof: d.name() });
            }
        }
        let dt = spec.dt_s;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ModelError::NonPositiveStep { dt_s: dt }.into());
        }
        let model = LinearModel::with_stiffness(&spec.m, &spec.d, &spec.k, &spec.disturbance_std)?;
        check_std("measurement_std", &spec.measurement_std, n, true)?;
        check_psd("Q", &spec.q, 2 * n).map_err(ModelError::from)?;
        check_psd("Qe", &spec.qe, n).map_err(ModelError::from)?;
        check_spd("R", &spec.r, n).map_err(ModelError::from)?;
        let aug = augment_integral(&model.a, &model.b, &model.c).map_err(ModelError::from)?;
        let q_aug = block_diag(&spec.q, &spec.qe);
        let w = DMatrix::identity(n, n) * dt;
        let vd = DMatrix::from_diagonal(&spec.measurement_std.map(|s| s * s));
        let v = &vd * dt;
        Ok(Self {
            model,
            aug,
            q_aug,
            w,
            vd,
            v,
        })
    }
}

/// Every solve of the design, before assembly into [`Design`].
struct Solved {
    /// Continuous integral regulator (eq. 14-15 on the augmented plant).
    reg: Lqr,
    /// Continuous plain regulator.
    plain: Lqr,
    /// Continuous Kalman filter (eq. 9-11).
    kf: Lqe,
    /// ZOH of the augmented plant.
    z: Zoh,
    /// Discrete integral regulator.
    dreg: Dlqr,
    /// Discrete plain regulator.
    dplain: Dlqr,
    /// Per-step process noise covariance on x.
    wd: DMatrix<f64>,
    /// Discrete Kalman filter.
    dkf: Dlqe,
    /// Stationary covariance of x, integral loop.
    sx: DMatrix<f64>,
    /// Stationary covariance of x, plain loop.
    sx_plain: DMatrix<f64>,
}

/// Every solve of the design (any coupling between DOFs).
fn solve(spec: &DesignSpec, inp: &Inputs) -> Result<Solved, DesignError> {
    let n = spec.dofs.len();
    let nx = 2 * n;
    let dt = spec.dt_s;
    let (model, aug) = (&inp.model, &inp.aug);
    let ric = |stage: &'static str| move |source| DesignError::Riccati { stage, source };

    // continuous
    let reg = lqr(&aug.a_aug, &aug.b_aug, &inp.q_aug, &spec.r)
        .map_err(ric("continuous integral regulator"))?;
    let plain =
        lqr(&model.a, &model.b, &spec.q, &spec.r).map_err(ric("continuous plain regulator"))?;
    let kf = lqe(&model.a, &model.bw, &model.c, &inp.w, &inp.v)
        .map_err(ric("continuous Kalman filter"))?;

    // discrete: one ZOH of the augmented plant; its top-left block is the plant's ZOH
    // (A_aug is block lower triangular).
    let z = zoh(&aug.a_aug, &aug.b_aug, dt)?;
    let ad = z.ad.view((0, 0), (nx, nx)).into_owned();
    let bd = z.bd.view((0, 0), (nx, n)).into_owned();
    let rd = &spec.r * dt;
    let dreg =
        dlqr(&z.ad, &z.bd, &(&inp.q_aug * dt), &rd).map_err(ric("discrete integral regulator"))?;
    let dplain = dlqr(&ad, &bd, &(&spec.q * dt), &rd).map_err(ric("discrete plain regulator"))?;
    // Gw of ZOH(A, Bw) is Bd diag(disturbance_std) because Bw = B diag(disturbance_std).
    let mut gw = bd.clone();
    for (j, &s) in spec.disturbance_std.iter().enumerate() {
        gw.column_mut(j).scale_mut(s);
    }
    let mut wd = &gw * gw.transpose();
    symmetrize(&mut wd);
    let dkf = dlqe(&ad, &model.c, &wd, &inp.vd).map_err(ric("discrete Kalman filter"))?;

    // predicted stationary covariance of the implemented loop
    let kx = dreg.k.view((0, 0), (n, nx)).into_owned();
    let ke = dreg.k.view((0, nx), (n, n)).into_owned();
    let lyp = |stage: &'static str| move |source| DesignError::Lyapunov { stage, source };
    let sx = closed_loop_cov(&ad, &bd, &model.c, &wd, &inp.vd, &kx, Some(&ke), &dkf.l, dt)
        .map_err(lyp("integral LQG closed loop"))?;
    let sx_plain = closed_loop_cov(
        &ad, &bd, &model.c, &wd, &inp.vd, &dplain.k, None, &dkf.l, dt,
    )
    .map_err(lyp("plain LQG closed loop"))?;
    Ok(Solved {
        reg,
        plain,
        kf,
        z,
        dreg,
        dplain,
        wd,
        dkf,
        sx,
        sx_plain,
    })
}

/// Full integral-LQG design: continuous CARE/Kalman, exact ZOH, DARE
/// regulator and filter, and the predicted stationary RMS of the implemented discrete loop.
/// M, D and the weights may couple the DOFs in any way.
pub fn design_full(spec: &DesignSpec) -> Result<Design, DesignError> {
    let inp = Inputs::new(spec)?;
    let solved = solve(spec, &inp)?;
    Ok(assemble(spec, inp, solved))
}

fn assemble(spec: &DesignSpec, inp: Inputs, s: Solved) -> Design {
    let dt = spec.dt_s;
    let n = spec.dofs.len();
    let nx = 2 * n;
    let detail = rms_from_cov(&spec.dofs, &s.sx);
    let l_predictor = s.z.ad.view((0, 0), (nx, nx)) * &s.dkf.l;
    let (model, aug) = (inp.model, inp.aug);
    Design {
        dt_s: dt,
        plant: Plant {
            m: model.m,
            d: model.d,
            k: model.k,
            tau_op: DVector::zeros(n),
            a: model.a,
            b: model.b,
            c: model.c,
            bw: model.bw,
        },
        weights: Weights {
            q: spec.q.clone(),
            qe: spec.qe.clone(),
            r: spec.r.clone(),
            w: inp.w,
            v: inp.v,
        },
        continuous: ContinuousDesign {
            a_aug: aug.a_aug,
            b_aug: aug.b_aug,
            k: s.reg.k,
            p: s.reg.s,
            l: s.kf.l,
            s: s.kf.p,
            poles_regulator: s.reg.poles,
            poles_estimator: s.kf.poles,
        },
        discrete: DiscreteDesign {
            ad: s.z.ad,
            bd: s.z.bd,
            qd: &inp.q_aug * dt,
            rd: &spec.r * dt,
            k: s.dreg.k,
            wd: s.wd,
            vd: inp.vd,
            l: s.dkf.l,
            poles_regulator: s.dreg.poles,
            poles_estimator: s.dkf.poles,
        },
        predicted: Predicted {
            rms_position_m: detail.rms_position_m,
            rms_heading_rad: detail.rms_heading_rad,
        },
        extra: DesignExtra {
            dofs: spec.dofs.clone(),
            k_plain_continuous: s.plain.k,
            poles_regulator_plain_continuous: s.plain.poles,
            k_plain_discrete: s.dplain.k,
            poles_regulator_plain_discrete: s.dplain.poles,
            p_discrete: s.dreg.s,
            predicted_plain_lqg: rms_from_cov(&spec.dofs, &s.sx_plain),
            floor_apriori: rms_from_cov(&spec.dofs, &s.dkf.p_prior),
            s_pred: s.dkf.p_prior,
            s_post: s.dkf.p_post,
            l_predictor,
            predicted_detail: detail,
            sigma_x: s.sx,
        },
        operating_point: None,
    }
}
