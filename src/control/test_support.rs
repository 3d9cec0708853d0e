//! Test-only fixtures: the paper AUV design (`results.json`
//! `paper_auv.design.discrete` and `design_extra`), inlined so CI reads no shared files.

pub mod paper {
    use nalgebra::{DMatrix, DVector};

    pub const DT_S: f64 = 0.02;
    /// M and D diagonals.
    pub const M: [f64; 3] = [1297.707, 2588.058, 628.098];
    pub const D: [f64; 3] = [64.885, 129.403, 125.620];
    /// Current force tau_c (paper sec. 4.2).
    pub const TAU_C: [f64; 3] = [52.63, 160.12, -161.29];
    pub const TAU_MAX: [f64; 3] = [500.0, 500.0, 300.0];
    pub const SIGMA_Y: [f64; 3] = [0.05, 0.05, 0.02];
    pub const PROCESS_STD: f64 = 100.0;

    /// Discrete K (DARE at 50 Hz).
    const K_POS: [f64; 3] = [407.46442805874733, 443.3294388867268, 240.53835354938187];
    const K_VEL: [f64; 3] = [1012.0751697372851, 1422.920907213696, 468.97231923934197];
    const K_E: [f64; 3] = [-31.376059018942183, -31.44889031893889, -18.831912226238053];
    const K0_POS: [f64; 3] = [314.04982239898175, 314.7712096025796, 188.49311818298588];
    const K0_VEL: [f64; 3] = [893.381454103912, 1191.8758844740867, 411.37263631948474];
    /// Discrete measurement-update gain L.
    pub const L_POS: [f64; 3] = [
        0.03355133301208551,
        0.023601090161222818,
        0.07308864448298037,
    ];
    pub const L_VEL: [f64; 3] = [
        0.028624545253693293,
        0.014092078251702353,
        0.13866439256340926,
    ];
    /// A-priori steady-state covariance S_pred_disc: (pos, pos-vel, vel) per channel.
    const S_PP: [f64; 3] = [
        8.679026149586763e-05,
        6.042891364227309e-05,
        3.15407267579379e-05,
    ];
    const S_PV: [f64; 3] = [
        7.404569490200158e-05,
        3.608176460896816e-05,
        5.9839332742261635e-05,
    ];
    const S_VV: [f64; 3] = [
        0.00012891580954552,
        4.46153081824061e-05,
        0.0002343467014461604,
    ];

    fn blocks(pp: [f64; 3], pv: [f64; 3], vp: [f64; 3], vv: [f64; 3]) -> DMatrix<f64> {
        let mut m = DMatrix::zeros(6, 6);
        for i in 0..3 {
            m[(i, i)] = pp[i];
            m[(i, 3 + i)] = pv[i];
            m[(3 + i, i)] = vp[i];
            m[(3 + i, 3 + i)] = vv[i];
        }
        m
    }

    fn rows(pos: [f64; 3], vel: [f64; 3]) -> DMatrix<f64> {
        let mut m = DMatrix::zeros(3, 6);
        for i in 0..3 {
            m[(i, i)] = pos[i];
            m[(i, 3 + i)] = vel[i];
        }
        m
    }

    pub fn kx() -> DMatrix<f64> {
        rows(K_POS, K_VEL)
    }
    pub fn ke() -> DMatrix<f64> {
        DMatrix::from_diagonal(&DVector::from_row_slice(&K_E))
    }
    pub fn k0() -> DMatrix<f64> {
        rows(K0_POS, K0_VEL)
    }
    pub fn l() -> DMatrix<f64> {
        rows(L_POS, L_VEL).transpose()
    }
    pub fn p0() -> DMatrix<f64> {
        blocks(S_PP, S_PV, S_PV, S_VV)
    }

    /// Exact ZOH of eta_dot = nu, nu_dot = -a nu + b tau per channel, a = D/M, b = 1/M.
    pub fn ad_bd() -> (DMatrix<f64>, DMatrix<f64>) {
        let (mut pp, mut pv, mut vv) = ([1.0; 3], [0.0; 3], [0.0; 3]);
        let mut bd = DMatrix::zeros(6, 3);
        for i in 0..3 {
            let a = D[i] / M[i];
            let b = 1.0 / M[i];
            let ea = (-a * DT_S).exp();
            let g = (1.0 - ea) / a; // int_0^dt e^{-a s} ds
            pp[i] = 1.0;
            pv[i] = g;
            vv[i] = ea;
            bd[(i, i)] = b * (DT_S - g) / a;
            bd[(3 + i, i)] = b * g;
        }
        (blocks(pp, pv, [0.0; 3], vv), bd)
    }

    pub fn wd() -> DMatrix<f64> {
        let (_, bd) = ad_bd();
        let gw = bd * PROCESS_STD;
        &gw * gw.transpose()
    }

    pub fn vd() -> DMatrix<f64> {
        DMatrix::from_diagonal(&DVector::from_iterator(3, SIGMA_Y.iter().map(|s| s * s)))
    }

    pub fn c() -> DMatrix<f64> {
        let mut c = DMatrix::zeros(3, 6);
        for i in 0..3 {
            c[(i, i)] = 1.0;
        }
        c
    }
}

/// Truth model for closed-loop tests: the paper AUV's discrete linear model in body-aligned
/// coordinates (exactly what the filter assumes), state kept as NED pose and body velocity.
pub mod truth {
    use nalgebra::{DMatrix, DVector};

    use super::paper;
    use crate::config::Dof;
    use crate::control::frame::DofLayout;

    pub struct Plant {
        pub eta_ned: DVector<f64>,
        pub nu_body: DVector<f64>,
        ad: DMatrix<f64>,
        bd: DMatrix<f64>,
        layout: DofLayout,
    }

    impl Plant {
        pub fn new(eta_ned: [f64; 3]) -> Plant {
            let (ad, bd) = paper::ad_bd();
            Plant {
                eta_ned: DVector::from_row_slice(&eta_ned),
                nu_body: DVector::zeros(3),
                ad,
                bd,
                layout: DofLayout::new(&[Dof::X, Dof::Y, Dof::Yaw]).expect("layout"),
            }
        }

        pub fn psi(&self) -> f64 {
            self.eta_ned[2]
        }

        /// A NED force (x, y) and yaw moment as body-axis tau at the current heading.
        pub fn ned_force_in_body(&self, f_ned: [f64; 3]) -> DVector<f64> {
            self.layout
                .ned_to_body(&DVector::from_row_slice(&f_ned), self.psi())
        }

        /// NED velocity R nu.
        pub fn velocity_ned(&self) -> DVector<f64> {
            self.layout.body_to_ned(&self.nu_body, self.psi())
        }

        /// One 20 ms step with the body force `tau_body` held.
        pub fn step(&mut self, tau_body: &DVector<f64>) {
            let psi = self.psi();
            let mut xb = DVector::zeros(6);
            xb.rows_mut(0, 3)
                .copy_from(&self.layout.ned_to_body(&self.eta_ned, psi));
            xb.rows_mut(3, 3).copy_from(&self.nu_body);
            let xb = &self.ad * xb + &self.bd * tau_body;
            self.eta_ned = self.layout.body_to_ned(&xb.rows(0, 3).into_owned(), psi);
            self.nu_body = xb.rows(3, 3).into_owned();
        }

        /// Measured pose, heading wrapped.
        pub fn y(&self) -> DVector<f64> {
            let mut y = self.eta_ned.clone();
            y[2] = crate::control::wrap_pi(y[2]);
            y
        }
    }
}
