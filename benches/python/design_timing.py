"""python-control (slycot and scipy back-ends) and scipy timings on holdfast's own design matrices.

Run by `cargo bench --bench design_vs_python` in the venv the bench builds (target/design-bench-venv),
not by hand: it reads the design holdfast computed (the JSON of `holdfast design --json`, written by
the bench), times the same problems holdfast times, and prints one JSON object on stdout.

  python design_timing.py DESIGN.json CALLS

Regulator: augmented plant, n = 9 states, m = 3 inputs (CARE / DARE). Filter: plant, n = 6 states,
p = 3 outputs (dual CARE / DARE). Median (and 10/90 percentiles) of CALLS calls after a warm-up,
one process, wall clock (time.perf_counter), per call: Python call overhead included, as a user of
these libraries pays it.
"""

from __future__ import annotations

import json
import platform
import sys
import time

import numpy as np
import scipy
import scipy.linalg as sla


def _bench(fn, n_calls, warm):
    for _ in range(warm):
        fn()
    ts = np.empty(n_calls)
    for i in range(n_calls):
        t0 = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - t0
    return {
        "median_us": float(np.median(ts) * 1e6),
        "p10_us": float(np.percentile(ts, 10) * 1e6),
        "p90_us": float(np.percentile(ts, 90) * 1e6),
        "calls": n_calls,
    }


def _m(x):
    return np.array(x, dtype=float)


def _zoh(a, b, dt):
    n, m = a.shape[0], b.shape[1]
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a * dt
    big[:n, n:] = b * dt
    e = sla.expm(big)
    return e[:n, :n], e[:n, n:]


def run(des, n_calls):
    import control

    p, w, c, d = des["plant"], des["weights"], des["continuous"], des["discrete"]
    A, C, Bw = _m(p["A"]), _m(p["C"]), _m(p["Bw"])
    Q, Qe, R, W, V = _m(w["Q"]), _m(w["Qe"]), _m(w["R"]), _m(w["W"]), _m(w["V"])
    A_aug, B_aug = _m(c["A_aug"]), _m(c["B_aug"])
    Q_aug = sla.block_diag(Q, Qe)
    Ad_aug, Bd_aug, Qd, Rd = _m(d["Ad"]), _m(d["Bd"]), _m(d["Qd"]), _m(d["Rd"])
    n = A.shape[0]
    Ad = Ad_aug[:n, :n]
    Wd, Vd = _m(d["Wd"]), _m(d["Vd"])
    GWG = Bw @ W @ Bw.T
    warm = min(50, n_calls)

    res = {
        "scipy_care_9x9": _bench(lambda: sla.solve_continuous_are(A_aug, B_aug, Q_aug, R), n_calls, warm),
        "scipy_dare_9x9": _bench(lambda: sla.solve_discrete_are(Ad_aug, Bd_aug, Qd, Rd), n_calls, warm),
        "scipy_care_filter_6x6": _bench(lambda: sla.solve_continuous_are(A.T, C.T, GWG, V), n_calls, warm),
        "scipy_dare_filter_6x6": _bench(lambda: sla.solve_discrete_are(Ad.T, C.T, Wd, Vd), n_calls, warm),
        "scipy_expm_zoh_12x12": _bench(lambda: _zoh(A_aug, B_aug, des["dt_s"]), n_calls, warm),
    }
    for method in ("slycot", "scipy"):
        res[f"control_{method}_lqr_9x9"] = _bench(
            lambda: control.lqr(A_aug, B_aug, Q_aug, R, method=method), n_calls, warm)
        res[f"control_{method}_dlqr_9x9"] = _bench(
            lambda: control.dlqr(Ad_aug, Bd_aug, Qd, Rd, method=method), n_calls, warm)
        res[f"control_{method}_lqe_6x6"] = _bench(
            lambda: control.lqe(A, Bw, C, W, V, method=method), n_calls, warm)
        res[f"control_{method}_dlqe_6x6"] = _bench(
            lambda: control.dlqe(Ad, np.eye(n), C, Wd, Vd, method=method), n_calls, warm)

    # The same problems: python-control's gains against holdfast's.
    K, _, _ = control.lqr(A_aug, B_aug, Q_aug, R, method="slycot")
    Kd, _, _ = control.dlqr(Ad_aug, Bd_aug, Qd, Rd, method="slycot")
    L, _, _ = control.lqe(A, Bw, C, W, V, method="slycot")
    res["crosscheck_max_rel_diff"] = {
        "K_continuous": float(np.max(np.abs(K - _m(c["K"]))) / np.max(np.abs(K))),
        "K_discrete": float(np.max(np.abs(Kd - _m(d["K"]))) / np.max(np.abs(Kd))),
        "L_continuous": float(np.max(np.abs(L - _m(c["L"]))) / np.max(np.abs(L))),
    }
    import slycot

    res["environment"] = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "control": control.__version__,
        "slycot": slycot.__version__,
    }
    return res


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: design_timing.py DESIGN.json CALLS")
    with open(sys.argv[1]) as fh:
        design = json.load(fh)
    print(json.dumps(run(design, int(sys.argv[2]))))
