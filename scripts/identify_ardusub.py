#!/usr/bin/env python3
"""`holdfast identify --backend ardusub` against ArduSub's own simulator, compared with the
simulator's physics constants (../shared/ardusub/reference/SIM_Submarine.*). docs/results.md
("Identification through ArduSub") shows its table.

    target/interop-venv/bin/python scripts/identify_ardusub.py --ardusub-dir ../shared/ardusub \\
        --runs 3 --splice docs/results.md

Per run a fresh ArduSub SITL (speed-up --speedup) and `holdfast identify --backend ardusub
--depth 5 --box 2 --max-thrust 0.5` with --config as its base (it arms ArduSub, dives to 5 m,
excites x, y, z and yaw in turn and writes the identified configuration). Columns per DOF:
m_eff = mass + added mass, linear and quadratic damping as identified (the simulator's value
in the last row). Needs the python of ardusub_vs_poshold.py (pymavlink) for its helpers.
"""
import argparse
import os
import subprocess
import sys
import tempfile
import tomllib

from ardusub_vs_poshold import wait_port
from markdown_block import splice

HERE = os.path.dirname(os.path.abspath(__file__))
DOFS = [("x", 0), ("y", 1), ("z", 2), ("yaw", 5)]
# SIM_Submarine.h: weight 10.5 kg, inertia 2/5 m r^2 of 16.75 kg at 0.2 m; no added mass; drag
# quadratic only, 0.5 x 1023.6 kg/m^3 x Cd (1.4, 1.8, 2.0) x 0.0674 m^2; yaw 7.08 (as
# config/ardusub-sitl.toml derives it).
SIMULATOR = {"x": (10.5, 0.0, 48.3), "y": (10.5, 0.0, 62.1), "z": (10.5, 0.0, 69.0), "yaw": (0.268, 0.0, 7.08)}


def one_run(a, k, work):
    run_dir = os.path.join(work, "run%d" % k)
    os.makedirs(run_dir)
    port = 5760 + 10 * a.instance
    sitl = subprocess.Popen(
        ["bash", os.path.join(a.ardusub_dir, "run.sh"), str(a.speedup), str(a.instance), os.path.join(run_dir, "ardusub")],
        stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True)
    out = os.path.join(run_dir, "identified.toml")
    try:
        wait_port(port, sitl)
        cmd = [a.holdfast, "identify", "--backend", "ardusub", "--vehicle", "tcp:127.0.0.1:%d" % port,
               "--config", a.config, "--depth", "5", "--box", "2", "--max-thrust", "0.5", "--out", out]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=a.timeout)
    finally:
        os.killpg(sitl.pid, 9)
        sitl.wait()
    if p.returncode != 0:
        last = (p.stderr.strip().splitlines() or ["exit %d" % p.returncode])[-1]
        return None, last
    with open(out, "rb") as fh:
        return tomllib.load(fh)["vehicle"], None


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ardusub-dir", required=True, help="directory of ArduSub SITL's run.sh")
    p.add_argument("--holdfast", default=os.path.join(HERE, "..", "target", "release", "holdfast"))
    p.add_argument("--config", default=os.path.join(HERE, "..", "config", "ardusub-sitl.toml"))
    p.add_argument("--speedup", type=int, default=10)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--instance", type=int, default=6)
    p.add_argument("--timeout", type=float, default=600.0, help="wall seconds per identification")
    p.add_argument("--splice", help="a markdown file whose <!-- identify-ardusub:table --> block gets the table")
    a = p.parse_args()
    a.ardusub_dir = os.path.abspath(a.ardusub_dir)
    work = tempfile.mkdtemp(prefix="holdfast-identify-ardusub-")
    head = "| run | " + " | ".join("%s m_eff | %s d_lin | %s d_quad" % (d, d, d) for d, _ in DOFS) + " |"
    rows = [head, "|" + "---|" * (head.count("|") - 1)]
    for k in range(1, a.runs + 1):
        got, error = one_run(a, k, work)
        if error:
            rows.append("| %d | %s |" % (k, error.replace("|", "/")))
        else:
            cells = []
            for d, i in DOFS:
                rigid = got["inertia_kgm2"][i - 3] if i >= 3 else got["mass_kg"]
                fit = (rigid + got["added_mass"][i], got["damping_linear"][i], got["damping_quadratic"][i])
                cells += ["%.4g (%+.0f %%)" % (f, 100 * (f / t - 1)) if t else "%.3g" % f
                          for f, t in zip(fit, SIMULATOR[d])]
            rows.append("| %d | %s |" % (k, " | ".join(cells)))
        print(rows[-1], file=sys.stderr)
    rows.append("| simulator | " + " | ".join("%.4g" % v for d, _ in DOFS for v in SIMULATOR[d]) + " |")
    table = "\n".join(rows)
    print(table)
    if a.splice:
        splice(a.splice, "identify-ardusub:table", table)


if __name__ == "__main__":
    main()
