//! Sensor, random streams and ODOMETRY encoding.

use holdfast_config::Config;
use holdfast_sitl::link::odometry;
use holdfast_sitl::{SimOptions, Simulator};

fn cfg() -> Config {
    Config::builtin_default().expect("built-in config")
}

fn opts(calm: bool, seed: u64) -> SimOptions {
    SimOptions {
        seed: Some(seed),
        calm,
        ..SimOptions::default()
    }
}

#[test]
fn calm_sample_is_the_truth_stamped_with_sim_time() {
    let mut sim = Simulator::new(&cfg(), opts(true, 1)).expect("sim");
    for k in 0..50u64 {
        let tr = sim.truth();
        let s = sim.sample().expect("no dropout configured");
        assert_eq!(s.time_usec, k * 20_000);
        assert_eq!(s.position_ned_m, tr.position_ned_m);
        assert_eq!(s.yaw_rad, tr.yaw_rad);
        assert_eq!(s.position_var_m2, 0.0);
        assert!(sim.sample().is_none(), "one sample per period");
        sim.advance(&[0.3, 0.1, -0.2, 0.0]);
    }
}

#[test]
fn latency_delivers_late_with_the_measurement_time() {
    let mut c = cfg();
    c.sitl.latency_s = 0.05; // rounded up to 3 periods of 20 ms
    let mut sim = Simulator::new(&c, opts(true, 1)).expect("sim");
    let mut got = Vec::new();
    for _ in 0..10 {
        got.push(sim.sample().map(|s| s.time_usec));
        sim.advance(&[0.0; 4]);
    }
    assert_eq!(&got[..4], &[None, None, None, Some(0)]);
    assert_eq!(got[9], Some(6 * 20_000));
}

#[test]
fn dropouts_do_not_shift_the_other_streams() {
    let mut c = cfg();
    let mut a = Simulator::new(&c, opts(false, 3)).expect("sim");
    c.sitl.dropout_probability = 0.5;
    let mut b = Simulator::new(&c, opts(false, 3)).expect("sim");
    let (mut sent, mut same_noise) = (0, 0);
    for _ in 0..500 {
        let sa = a.sample().expect("no dropout in a");
        if let Some(sb) = b.sample() {
            sent += 1;
            same_noise += usize::from(sa == sb);
        }
        a.advance(&[0.0; 4]);
        b.advance(&[0.0; 4]);
        assert_eq!(a.truth(), b.truth(), "the disturbance stream moved");
    }
    assert_eq!(same_noise, sent, "the noise stream moved");
    assert_eq!(b.stats().dropped as usize + sent, 500);
    assert!((150..350).contains(&sent), "{sent} of 500 sent at p = 0.5");
}

#[test]
fn noise_has_the_configured_spread() {
    let c = cfg();
    let mut sim = Simulator::new(&c, opts(false, 11)).expect("sim");
    // Vehicle nearly still over 1 s: compare noisy x with the truth.
    let mut sq = 0.0;
    let n = 2000;
    for _ in 0..n {
        let tr = sim.truth();
        let s = sim.sample().expect("sample");
        sq += (s.position_ned_m[0] - tr.position_ned_m[0]).powi(2);
        sim.set_command(&[0.0; 4]);
        sim.step_period();
    }
    let std = (sq / n as f64).sqrt();
    assert!(
        (std - c.sitl.position_noise_m).abs() < 0.1 * c.sitl.position_noise_m,
        "std {std}"
    );
}

#[test]
fn odometry_carries_frames_quaternion_and_covariances() {
    let mut c = cfg();
    c.sitl.initial_yaw_rad = 1.0;
    let mut sim = Simulator::new(&c, opts(false, 5)).expect("sim");
    let s = sim.sample().expect("sample");
    let o = odometry(&s);
    assert_eq!(o.time_usec, 0);
    let q = s.quaternion_wxyz();
    let norm: f64 = q.iter().map(|x| x * x).sum();
    assert!((norm - 1.0).abs() < 1e-12);
    let yaw = (2.0 * (q[0] * q[3] + q[1] * q[2])).atan2(1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]));
    assert!((yaw - s.yaw_rad).abs() < 1e-9);
    let var = |x: f64| (x * x) as f32;
    for i in [0, 6, 11] {
        assert_eq!(o.pose_covariance[i], var(c.sitl.position_noise_m));
        assert_eq!(o.velocity_covariance[i], var(c.sitl.velocity_noise_mps));
    }
    assert_eq!(o.pose_covariance[15], var(c.sitl.attitude_noise_rad));
    assert_eq!(o.pose_covariance[18], var(c.sitl.attitude_noise_rad));
    assert_eq!(o.pose_covariance[20], var(c.sitl.heading_noise_rad));
    for i in [15, 18, 20] {
        assert_eq!(o.velocity_covariance[i], var(c.sitl.rate_noise_radps));
    }
    let off: f32 = o
        .pose_covariance
        .iter()
        .enumerate()
        .filter(|(i, _)| ![0, 6, 11, 15, 18, 20].contains(i))
        .map(|(_, x)| x.abs())
        .sum();
    assert_eq!(off, 0.0);
}
