#!/usr/bin/env python3
"""`holdfast identify --vehicle` against holdfast-sitl with a scaled truth: how close the
identified model comes to the simulated vehicle, and how the design made from it holds
station against that vehicle. docs/results.md ("Identification") shows its table.

    python3 scripts/identify_sitl.py --bin target/release --config config/default.toml \\
        --box 5 --splice docs/results.md

Per case (nominal, mass and added mass x0.7 and x1.3 with the buoyancy following the weight,
damping x0.5 and x2; `[sitl.truth]` of a copy of --config, sensor noise and disturbances on):
holdfast-sitl (paced at --speed) plays the vehicle, `holdfast identify --vehicle` flies the excitation with --config
as its base and writes the identified configuration. Then, per seed, `holdfast scenario run
sec41` twice against the same simulated vehicle: with the truth configuration (the base with
the scaled values written in) and with the identified one (`--vehicle-config` the truth).
Columns: per identified DOF, m_eff = mass + added mass, linear and quadratic damping as
identified / true (ratio); then RMS radial station-keeping error, truth design and
identified design (mean over seeds), and their ratio. Python standard library only.
"""
import argparse
import os
import re
import socket
import subprocess
import sys
import tempfile
import tomllib

from markdown_block import splice

CASES = [
    ("nominal", 1.0, 1.0),
    ("mass x0.7", 0.7, 1.0),
    ("mass x1.3", 1.3, 1.0),
    ("damping x0.5", 1.0, 0.5),
    ("damping x2", 1.0, 2.0),
]
ARRAYS = ("added_mass", "damping_linear", "damping_quadratic")
DOF_INDEX = {"x": 0, "y": 1, "z": 2, "roll": 3, "pitch": 4, "yaw": 5}


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def set_key(text, section, key, value):
    """Replaces `key = ...` inside [section] (the first occurrence after its header)."""
    head = text.index("[%s]" % section)
    m = re.compile(r"^%s\s*=.*$" % re.escape(key), re.M).search(text, head)
    if m is None:
        raise SystemExit("%s: no %s in [%s]" % ("config", key, section))
    return text[: m.start()] + "%s = %s" % (key, value) + text[m.end():]


def fmt(values):
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def truth_configs(base_text, base, mass_scale, damping_scale):
    """(sitl, design): the base with [sitl.truth] scaled, and the base with the scaled values
    written into [vehicle] (the configuration of the vehicle as it truly is)."""
    sitl = base_text
    # W scales with the mass: B follows, so the vehicle stays neutral (it does not sink).
    offset = (mass_scale - 1.0) * base["vehicle"]["weight_n"]
    for key, v in (("mass_scale", mass_scale), ("added_mass_scale", mass_scale),
                   ("damping_scale", damping_scale), ("buoyancy_offset_n", offset)):
        sitl = set_key(sitl, "sitl.truth", key, repr(float(v)))
    v = base["vehicle"]
    design = base_text
    design = set_key(design, "vehicle", "mass_kg", repr(v["mass_kg"] * mass_scale))
    design = set_key(design, "vehicle", "inertia_kgm2", fmt([i * mass_scale for i in v["inertia_kgm2"]]))
    design = set_key(design, "vehicle", "weight_n", repr(v["weight_n"] * mass_scale))
    design = set_key(design, "vehicle", "buoyancy_n", repr(v["buoyancy_n"] + offset))
    design = set_key(design, "vehicle", "added_mass", fmt([a * mass_scale for a in v["added_mass"]]))
    for key in ("damping_linear", "damping_quadratic"):
        design = set_key(design, "vehicle", key, fmt([d * damping_scale for d in v[key]]))
    return sitl, design


def rigid(v, i):
    return v["mass_kg"] if i < 3 else v["inertia_kgm2"][i - 3]


def identify(a, work, base_path, sitl_path, out_path):
    port = free_port()
    ident = subprocess.Popen(
        [os.path.join(a.bin, "holdfast"), "identify", "--vehicle", "udpin:127.0.0.1:%d" % port,
         "--config", base_path, "--out", out_path, "--force", "--box", str(a.box),
         "--max-thrust", str(a.max_thrust), "--excite-s", str(a.excite_s)]
        + (["--dofs", a.dofs] if a.dofs else []),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sitl = subprocess.Popen(
        [os.path.join(a.bin, "holdfast-sitl"), "--config", sitl_path, "--autopilot",
         "udpout:127.0.0.1:%d" % port, "--speed", str(a.speed)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        out, err = ident.communicate(timeout=a.timeout)
    finally:
        sitl.kill()
        sitl.wait()
    if ident.returncode != 0:
        why = [l for l in err.splitlines() if l.startswith("holdfast identify:")] or err.strip().splitlines()[-1:]
        return None, "exit %d: %s" % (ident.returncode, why[-1].split("; nothing written")[0])
    return out, None


def rms(a, config, vehicle, seed):
    cmd = [os.path.join(a.bin, "holdfast"), "scenario", "run", "sec41", "--config", config, "--seed", str(seed)]
    if vehicle:
        cmd += ["--vehicle-config", vehicle]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    m = re.search(r"RMS radial ([0-9.]+) m", out)
    if m is None:
        raise SystemExit("no RMS in: " + out)
    return float(m.group(1))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bin", default="target/release", help="directory of holdfast and holdfast-sitl")
    p.add_argument("--config", default="config/default.toml", help="the base (and nominal truth) configuration")
    p.add_argument("--dofs", help="--dofs for identify (default: the config's)")
    p.add_argument("--box", type=float, default=5.0)
    p.add_argument("--max-thrust", type=float, default=0.4)
    p.add_argument("--excite-s", type=float, default=180.0)
    p.add_argument("--seeds", type=int, default=3, help="sec41 runs per design")
    p.add_argument("--speed", type=float, default=20.0,
                   help="holdfast-sitl --speed: paced, so the daemon's 10 Hz tick (arming, stops) falls at the same vehicle time each run; 0 (lockstep, as fast as it goes) makes the runs differ")
    p.add_argument("--timeout", type=float, default=600.0, help="wall seconds per identification")
    p.add_argument("--splice", help="a markdown file whose <!-- identify:table --> block gets the table")
    a = p.parse_args()

    with open(a.config) as fh:
        base_text = fh.read()
    base = tomllib.loads(base_text)
    dofs = a.dofs.split(",") if a.dofs else base["controller"]["dofs"]
    work = tempfile.mkdtemp(prefix="holdfast-identify-sitl-")
    head = "| truth | " + " | ".join("%s m_eff | %s d_lin | %s d_quad" % (d, d, d) for d in dofs)
    head += " | RMS truth design | RMS identified | ratio |"
    rows = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, ms, ds in CASES:
        tag = name.replace(" ", "_").replace(".", "")
        sitl_text, design_text = truth_configs(base_text, base, ms, ds)
        paths = {k: os.path.join(work, "%s-%s.toml" % (tag, k)) for k in ("sitl", "design", "identified")}
        for k, text in (("sitl", sitl_text), ("design", design_text)):
            with open(paths[k], "w") as fh:
                fh.write(text)
        _, error = identify(a, work, a.config, paths["sitl"], paths["identified"])
        if error:
            rows.append("| %s | %s |" % (name, error.replace("|", "/").replace("\n", " ")))
            print(rows[-1], file=sys.stderr)
            continue
        with open(paths["identified"], "rb") as fh:
            got = tomllib.load(fh)["vehicle"]
        v = base["vehicle"]
        cells = []
        for d in dofs:
            i = DOF_INDEX[d]
            true = [ms * (rigid(v, i) + v["added_mass"][i]), ds * v["damping_linear"][i], ds * v["damping_quadratic"][i]]
            fit = [rigid(v, i) + got["added_mass"][i], got["damping_linear"][i], got["damping_quadratic"][i]]
            for f, t in zip(fit, true):
                cells.append("%.4g / %.4g (%.2f)" % (f, t, f / t) if t else "%.4g / 0" % f)
        r_truth = sum(rms(a, paths["design"], None, s) for s in range(1, a.seeds + 1)) / a.seeds
        r_ident = sum(rms(a, paths["identified"], paths["sitl"], s) for s in range(1, a.seeds + 1)) / a.seeds
        rows.append("| %s | %s | %.4f m | %.4f m | %.3f |" % (name, " | ".join(cells), r_truth, r_ident, r_ident / r_truth))
        print(rows[-1], file=sys.stderr)
    table = "\n".join(rows)
    print(table)
    if a.splice:
        splice(a.splice, "identify:table", table)


if __name__ == "__main__":
    main()
