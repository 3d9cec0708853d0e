//! Design time, holdfast against python-control (slycot and scipy back-ends) and scipy, on the
//! same matrices, in one run: `cargo bench --bench design_vs_python`.
//!
//! holdfast designs the built-in paper AUV (`design::for_config`), writes that design as JSON
//! (`target/design-bench/design.json`, the object of `holdfast design --json`), and times its
//! pieces: `lqr` (CARE 9x9, augmented plant), `dlqr` (DARE 9x9), `lqe` (filter CARE 6x6),
//! `dlqe` (filter DARE 6x6), the ZOH (expm 12x12) and the whole `design_full`. Then
//! `benches/python/design_timing.py` times python-control's `lqr`/`dlqr`/`lqe`/`dlqe` (slycot
//! and scipy back-ends) and scipy's `solve_continuous_are`/`solve_discrete_are`/`expm` on the
//! matrices of that file, in `target/design-bench-venv`, a venv this bench builds from PyPI with
//! pinned versions (`tests/common/venv.rs`, `DESIGN_BENCH`; a failure to build it, or a failing
//! script, fails the bench: never skipped). Both sides use the same method: median of per-call
//! wall-clock times after a warm-up, one thread (BLAS pinned to one thread), so the ratios printed
//! at the end are computed here, not copied.
//!
//! Without `--bench` (as `cargo test --benches` runs it) the same runs with few calls: a check
//! that the comparison works, not a measurement.

#[path = "../tests/common/venv.rs"]
mod venv;

use std::hint::black_box;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use holdfast::config::Config;
use holdfast::design::{design_full, dlqe, dlqr, lqe, lqr};
use holdfast::model::zoh;
use nalgebra::DMatrix;

/// Median, 10th and 90th percentile of per-call times, us.
#[derive(Debug, Clone, Copy)]
struct Timing {
    median_us: f64,
    p10_us: f64,
    p90_us: f64,
}

fn time<T>(calls: usize, mut f: impl FnMut() -> T) -> Timing {
    for _ in 0..calls.min(50) {
        black_box(f());
    }
    let mut ts: Vec<f64> = (0..calls)
        .map(|_| {
            let t0 = Instant::now();
            black_box(f());
            t0.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    ts.sort_by(f64::total_cmp);
    let at = |q: f64| ts[((ts.len() - 1) as f64 * q).round() as usize];
    Timing {
        median_us: at(0.5),
        p10_us: at(0.1),
        p90_us: at(0.9),
    }
}

fn fail(what: &str) -> ! {
    eprintln!("design_vs_python: {what}");
    std::process::exit(1)
}

fn median(py: &serde_json::Value, key: &str) -> f64 {
    py[key]["median_us"]
        .as_f64()
        .unwrap_or_else(|| fail(&format!("the Python output has no {key}.median_us")))
}

/// /proc/loadavg's first three fields (the machine is shared: the figures move with it).
fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".to_string())
}

fn main() {
    let load_start = load();
    let full = std::env::args().any(|a| a == "--bench");
    let (calls, py_calls) = if full { (2000, 500) } else { (20, 5) };
    // One thread for every BLAS the Python side loads (and nalgebra uses none).
    for v in ["OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"] {
        // SAFETY: set before any thread is started.
        unsafe { std::env::set_var(v, "1") };
    }

    let config = Config::builtin_default().unwrap_or_else(|e| fail(&format!("config: {e:#}")));
    let spec = holdfast::design::spec_for_config(&config);
    let d = holdfast::design::for_config(&config).unwrap_or_else(|e| fail(&format!("design: {e}")));
    let target = venv::target_dir();
    let dir = target.join("design-bench");
    let json = dir.join("design.json");
    std::fs::create_dir_all(&dir)
        .and_then(|()| {
            std::fs::write(
                &json,
                serde_json::to_string(&d).map_err(std::io::Error::other)?,
            )
        })
        .unwrap_or_else(|e| fail(&format!("write {}: {e}", json.display())));

    // holdfast, on the matrices of that design.
    let (p, w, c, dd) = (&d.plant, &d.weights, &d.continuous, &d.discrete);
    let n = p.a.nrows();
    let mut q_aug = DMatrix::zeros(w.q.nrows() + w.qe.nrows(), w.q.ncols() + w.qe.ncols());
    q_aug.view_mut((0, 0), w.q.shape()).copy_from(&w.q);
    q_aug.view_mut(w.q.shape(), w.qe.shape()).copy_from(&w.qe);
    let ad = dd.ad.view((0, 0), (n, n)).into_owned();
    let rust = [
        time(calls, || lqr(&c.a_aug, &c.b_aug, &q_aug, &w.r).ok()),
        time(calls, || dlqr(&dd.ad, &dd.bd, &dd.qd, &dd.rd).ok()),
        time(calls, || lqe(&p.a, &p.bw, &p.c, &w.w, &w.v).ok()),
        time(calls, || dlqe(&ad, &p.c, &dd.wd, &dd.vd).ok()),
        time(calls, || zoh(&c.a_aug, &c.b_aug, d.dt_s).ok()),
        time(calls.div_ceil(4), || design_full(&spec).ok()),
    ];

    // Python, on the same file.
    let v = venv::build(&target, &venv::DESIGN_BENCH)
        .unwrap_or_else(|e| fail(&format!("design-bench venv: {e}")));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/python/design_timing.py");
    let out = Command::new(&v.python)
        .arg(&script)
        .arg(&json)
        .arg(py_calls.to_string())
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| fail(&format!("run {}: {e}", v.python.display())));
    if !out.status.success() {
        fail(&format!(
            "{} failed ({}):\n{}",
            script.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let py: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| fail(&format!("the Python output is not JSON: {e}")));

    let rows: [(&str, &str, &str, &str, &str); 5] = [
        (
            "CARE 9x9 regulator (`lqr`)",
            "control_slycot_lqr_9x9",
            "control_scipy_lqr_9x9",
            "scipy_care_9x9",
            "solve_continuous_are",
        ),
        (
            "DARE 9x9 regulator (`dlqr`)",
            "control_slycot_dlqr_9x9",
            "control_scipy_dlqr_9x9",
            "scipy_dare_9x9",
            "solve_discrete_are",
        ),
        (
            "CARE 6x6 filter (`lqe`)",
            "control_slycot_lqe_6x6",
            "control_scipy_lqe_6x6",
            "scipy_care_filter_6x6",
            "solve_continuous_are (dual)",
        ),
        (
            "DARE 6x6 filter (`dlqe`)",
            "control_slycot_dlqe_6x6",
            "control_scipy_dlqe_6x6",
            "scipy_dare_filter_6x6",
            "solve_discrete_are (dual)",
        ),
        ("ZOH, expm 12x12", "", "", "scipy_expm_zoh_12x12", "expm"),
    ];
    println!(
        "design_vs_python: {} calls per holdfast piece ({} for design_full), {py_calls} per Python call; medians, us{}",
        calls,
        calls.div_ceil(4),
        if full {
            ""
        } else {
            " (check run, not a measurement: pass --bench)"
        }
    );
    if cfg!(debug_assertions) {
        println!("built with debug assertions: holdfast's figures are not the release ones");
    }
    println!(
        "load average at start / end: {load_start} / {}; python environment: {}",
        load(),
        py["environment"]
    );
    println!(
        "same problems: python-control (slycot) gains vs holdfast's, max relative difference: {}",
        py["crosscheck_max_rel_diff"]
    );
    println!();
    println!(
        "| task | holdfast | python-control + slycot | python-control + scipy | scipy | slycot / holdfast | scipy / holdfast |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|");
    let cell = |k: &str| {
        if k.is_empty() {
            "-".to_string()
        } else {
            format!("{:.1}", median(&py, k))
        }
    };
    let ratio = |k: &str, r: f64| {
        if k.is_empty() {
            "-".to_string()
        } else {
            format!("{:.1}", median(&py, k) / r)
        }
    };
    let (mut sly, mut ctl_scipy, mut scipy) = (0.0, 0.0, 0.0);
    for (i, (task, ks, kc, kp, what)) in rows.iter().enumerate() {
        let r = rust[i].median_us;
        if !ks.is_empty() {
            sly += median(&py, ks);
            ctl_scipy += median(&py, kc);
        }
        scipy += median(&py, kp);
        println!(
            "| {task} | {r:.1} (p10 {:.1}, p90 {:.1}) | {} | {} | {} (`{what}`) | {} | {} |",
            rust[i].p10_us,
            rust[i].p90_us,
            cell(ks),
            cell(kc),
            cell(kp),
            ratio(ks, r),
            ratio(kp, r),
        );
    }
    let r = rust[5].median_us;
    println!(
        "| full design (holdfast `design_full`; Python: sum of the calls above) | {r:.1} (p10 {:.1}, p90 {:.1}) | {sly:.1} | {ctl_scipy:.1} | {scipy:.1} | {:.1} | {:.1} |",
        rust[5].p10_us,
        rust[5].p90_us,
        sly / r,
        scipy / r
    );
    println!();
    println!(
        "design-time ratio (python-control + slycot / holdfast, full design): {:.1}; scipy / holdfast: {:.1}",
        sly / r,
        scipy / r
    );
    println!(
        "(design_full computes more than the Python sum: the plain-LQG CARE and DARE too, two closed-loop Lyapunov solves, residual and stability checks and all poles; the Python sum's python-control column has no ZOH, the scipy column has it)"
    );
}
