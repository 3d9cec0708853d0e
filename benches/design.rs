//! Design-time costs: the full integral-LQG design for the paper AUV, and its building blocks
//! (CARE 9x9, DARE 9x9, expm 12x12 of the ZOH block matrix).

use criterion::{Criterion, criterion_group, criterion_main};
use holdfast::config::Dof;
use holdfast::design::{DesignSpec, care, dare, design_full};
use holdfast::model::{LinearModel, augment_integral, expm, zoh};
use nalgebra::{DMatrix, DVector};
use std::hint::black_box;

fn paper_spec() -> DesignSpec {
    let diag = |v: &[f64]| DMatrix::from_diagonal(&DVector::from_row_slice(v));
    DesignSpec {
        dofs: vec![Dof::X, Dof::Y, Dof::Yaw],
        m: diag(&[1297.7065280261193, 2588.057634326864, 628.098272355417]),
        d: diag(&[64.88532640130596, 129.4028817163432, 125.6196544710834]),
        q: DMatrix::identity(6, 6),
        qe: DMatrix::identity(3, 3) * 0.01,
        r: diag(&[1e-5, 1e-5, 2.777777777777778e-05]),
        disturbance_std: DVector::from_row_slice(&[100.0, 100.0, 100.0]),
        measurement_std: DVector::from_row_slice(&[0.05, 0.05, 0.02]),
        dt_s: 0.02,
    }
}

fn benches(c: &mut Criterion) {
    let spec = paper_spec();
    c.bench_function("design_full paper AUV", |bch| {
        bch.iter(|| design_full(black_box(&spec)).unwrap())
    });

    let model = LinearModel::new(&spec.m, &spec.d, &spec.disturbance_std).unwrap();
    let aug = augment_integral(&model.a, &model.b, &model.c).unwrap();
    let mut q_aug = DMatrix::zeros(9, 9);
    q_aug.view_mut((0, 0), (6, 6)).copy_from(&spec.q);
    q_aug.view_mut((6, 6), (3, 3)).copy_from(&spec.qe);
    c.bench_function("care 9x9", |bch| {
        bch.iter(|| care(black_box(&aug.a_aug), &aug.b_aug, &q_aug, &spec.r).unwrap())
    });

    let dt = spec.dt_s;
    let z = zoh(&aug.a_aug, &aug.b_aug, dt).unwrap();
    let qd = &q_aug * dt;
    let rd = &spec.r * dt;
    c.bench_function("dare 9x9", |bch| {
        bch.iter(|| dare(black_box(&z.ad), &z.bd, &qd, &rd).unwrap())
    });

    let mut big = DMatrix::zeros(12, 12);
    big.view_mut((0, 0), (9, 9)).copy_from(&(&aug.a_aug * dt));
    big.view_mut((0, 9), (9, 3)).copy_from(&(&aug.b_aug * dt));
    c.bench_function("expm 12x12 (ZOH block, dt 0.02)", |bch| {
        bch.iter(|| expm(black_box(&big)).unwrap())
    });
    let big1 = &big * 250.0; // ||.||_1 ~ 10: exercises the degree-13 + squaring path
    c.bench_function("expm 12x12 (scaled x250, Pade 13)", |bch| {
        bch.iter(|| expm(black_box(&big1)).unwrap())
    });
}

criterion_group!(design, benches);
criterion_main!(design);
