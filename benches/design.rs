//! Design-time costs: the full integral-LQG design for the built-in paper AUV, and its building blocks
//! (CARE 9x9, DARE 9x9, the ZOH of the augmented plant: one expm 12x12).

use criterion::{Criterion, criterion_group, criterion_main};
use holdfast::config::Config;
use holdfast::design::{care, dare, design_full};
use holdfast::model::{LinearModel, augment_integral, zoh};
use nalgebra::DMatrix;
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let config = Config::builtin_default().expect("the built-in configuration loads");
    let spec = holdfast::design::spec_for_config(&config);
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

    c.bench_function("zoh 9x9 + 3 inputs (expm 12x12)", |bch| {
        bch.iter(|| zoh(black_box(&aug.a_aug), &aug.b_aug, dt).unwrap())
    });
}

criterion_group!(design, benches);
criterion_main!(design);
