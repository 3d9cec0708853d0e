#!/usr/bin/env python3
"""holdfast's integral LQG (through `--backend ardusub`) against ArduSub's own POSHOLD, on
ArduSub's own simulator: the same vehicle, the same position source (ArduSub's EKF), 5 m
deep, in currents from several directions. docs/results.md ("ArduSub") shows its table.

    target/interop-venv/bin/python scripts/ardusub_vs_poshold.py \\
        --ardusub-dir ../shared/ardusub --holdfast target/release/holdfast

(any python with pymavlink 2.4.50 will do; `cargo test --test ardusub -- --ignored` builds
that venv). One fresh ArduSub SITL per run. Each run: wait for the EKF origin, dive to the
setpoint (the start position at --depth, heading north), settle --settle s in still water,
turn the current on, hold --hold s. Times are ArduSub's simulated seconds.

Rows: `poshold` (this script is ArduSub's pilot: GUIDED to the setpoint, then POSHOLD, neutral
sticks; the setpoint is where POSHOLD was engaged) and `holdfast` (holdfast is the pilot, this
script its ground station: GUIDED setpoint). Columns, over the hold after --skip s:
truth (SIMSTATE) steady offset (norm of the mean error), RMS and max radial, heading RMS,
depth RMS (ArduSub's depth estimate); the peak radial truth error within --skip s of the
current coming on, and the same for ArduSub's estimate; ArduSub's estimate offset and RMS
against the setpoint, and the
estimate's own RMS error against the truth. Prints a markdown table and writes --json.
"""
import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests", "interop"))
os.environ.setdefault("MAVLINK20", "1")

from ardusub_observer import Observer  # noqa: E402
from markdown_block import splice  # noqa: E402
from pymavlink import mavutil  # noqa: E402

ml = mavutil.mavlink
GUIDED, POSHOLD, MANUAL = 4, 16, 19
POS_YAW_MASK = 0b0000_1001_1111_1000


def free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def listening(port):
    with open("/proc/net/tcp") as f:
        for line in f.readlines()[1:]:
            cols = line.split()
            if cols[1].endswith(":%04X" % port) and cols[3] == "0A":
                return True
    return False


def wait_port(port, proc, wall_s=30):
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise SystemExit("ArduSub SITL exited at start")
        if listening(port):
            return
        time.sleep(0.1)
    raise SystemExit("ArduSub SITL does not listen on %d" % port)


class Pilot:
    """Who flies: `send()` keeps its link alive; `engage()` gets to the setpoint."""

    def __init__(self, kind, a, base_port, workdir):
        self.kind, self.a, self.procs = kind, a, []
        self.log = open(os.path.join(workdir, "%s.log" % kind), "w")
        self.t_hb = self.t_mc = 0.0
        if kind == "holdfast":
            self.gcs_port = free_udp_port()
            self.procs.append(subprocess.Popen(
                [a.holdfast, "run", "--backend", "ardusub", "--vehicle", "tcp:127.0.0.1:%d" % base_port,
                 "--config", a.config, "--gcs", "udpout:127.0.0.1:%d" % self.gcs_port,
                 "--state-dir", os.path.join(workdir, "state")],
                stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True))
            self.link = mavutil.mavlink_connection("udpin:127.0.0.1:%d" % self.gcs_port, source_system=255,
                                                   source_component=190, dialect="common")
        else:
            # ArduSub's own pilot: sysid 255 on its first port, as a joystick ground station.
            self.link = mavutil.mavlink_connection("tcp:127.0.0.1:%d" % base_port, source_system=255,
                                                   source_component=190, dialect="ardupilotmega")

    def send(self):
        now = time.monotonic()
        if now - self.t_hb >= 0.2:
            self.t_hb = now
            self.link.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if self.kind == "poshold" and now - self.t_mc >= 0.02:
            self.t_mc = now
            self.link.mav.manual_control_send(1, 0, 0, 500, 0, 0)
        while self.link.recv_match(blocking=False) is not None:
            pass

    def command(self, cmd, *p):
        p = list(p) + [0.0] * (7 - len(p))
        self.link.mav.command_long_send(1, 1, cmd, 0, *p)

    def target(self, sp):
        self.link.mav.set_position_target_local_ned_send(0, 1, 1, ml.MAV_FRAME_LOCAL_NED, POS_YAW_MASK,
                                                         sp[0], sp[1], sp[2], 0, 0, 0, 0, 0, 0, 0.0, 0)

    def stop(self):
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()


def one_run(kind, speed, from_deg, a, instance):
    workdir = tempfile.mkdtemp(prefix="hf-vs-%s-" % kind)
    base = 5760 + 10 * instance
    sitl = subprocess.Popen(["bash", os.path.join(a.ardusub_dir, "run.sh"), str(a.speedup), str(instance),
                             os.path.join(workdir, "ardusub")], stdout=open(os.path.join(workdir, "ardusub.log"), "w"),
                            stderr=subprocess.STDOUT, start_new_session=True)
    pilot = None
    try:
        wait_port(base, sitl)
        pilot = Pilot(kind, a, base, workdir)
        wait_port(base + 2, sitl)
        obs = Observer("tcp:127.0.0.1:%d" % (base + 2))
        for msg_id in (164, 32, 30):
            obs.interval(msg_id, 10)

        def pump(cond=None, sim_s=None, wall_s=600.0, each=None):
            start, end = obs.boot_s, time.monotonic() + wall_s
            while time.monotonic() < end:
                pilot.send()
                obs.pump()
                if each:
                    each()
                if cond and cond():
                    return True
                if sim_s is not None and obs.boot_s - start >= sim_s:
                    return True
                time.sleep(0.002)
            return False

        if not pump(lambda: "LOCAL_POSITION_NED" in obs.latest and obs.boot_s > 45, wall_s=120):
            raise RuntimeError("no EKF position")
        obs.conn.mav.command_long_send(1, 1, ml.MAV_CMD_REQUEST_MESSAGE, 0, 49, 0, 0, 0, 0, 0, 0)
        pump(lambda: obs.origin is not None and obs.truth_ne() is not None, wall_s=10)
        if obs.origin is None:
            raise RuntimeError("no EKF origin")
        lp = obs.latest["LOCAL_POSITION_NED"]
        sp = [lp.x, lp.y, a.depth]
        pilot.command(ml.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        pump(sim_s=1)
        pilot.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        pump(lambda: obs.armed_in(True, GUIDED if kind == "poshold" else MANUAL), wall_s=10)
        for _ in range(5):
            pilot.target(sp)
            pump(sim_s=1)
        pump(sim_s=a.settle)
        if kind == "poshold":
            pilot.command(ml.MAV_CMD_DO_SET_MODE, 1, POSHOLD)
            if not pump(lambda: obs.armed_in(True, POSHOLD), wall_s=10):
                raise RuntimeError("ArduSub did not enter POSHOLD: %s" % obs.latest.get("HEARTBEAT"))
            lp = obs.latest["LOCAL_POSITION_NED"]
            sp = [lp.x, lp.y, lp.z]
            pump(sim_s=10)
        rows = []
        t_on = obs.boot_s
        obs.current(speed, from_deg)
        last = [0.0]

        def sample():
            if obs.boot_s - last[0] < 0.1:
                return
            last[0] = obs.boot_s
            t = obs.truth_ne()
            lpn = obs.latest.get("LOCAL_POSITION_NED")
            if t is None or lpn is None:
                return
            rows.append((obs.boot_s - t_on, t[0], t[1], t[2], lpn.x, lpn.y, lpn.z))
        pump(sim_s=a.hold, wall_s=a.hold / a.speedup * 4 + 60, each=sample)
        armed = obs.armed_in(True, POSHOLD if kind == "poshold" else MANUAL)
        return figures(rows, sp, a.skip, armed)
    finally:
        if pilot:
            pilot.stop()
        os.killpg(sitl.pid, signal.SIGKILL)
        sitl.wait()


def figures(rows, sp, skip, armed):
    def rms(xs):
        return math.sqrt(sum(x * x for x in xs) / len(xs))
    steady = [r for r in rows if r[0] >= skip]
    early = [r for r in rows if r[0] < skip]
    en = [(r[1] - sp[0], r[2] - sp[1]) for r in steady]
    est = [(r[4] - sp[0], r[5] - sp[1]) for r in steady]
    est_err = [math.hypot(r[4] - r[1], r[5] - r[2]) for r in steady]
    yaw = [math.atan2(math.sin(r[3]), math.cos(r[3])) for r in steady]

    def offset(v):
        return math.hypot(sum(x for x, _ in v) / len(v), sum(y for _, y in v) / len(v))
    return {
        "still_flying": armed,
        "samples": len(steady),
        "truth_offset_m": offset(en),
        "truth_rms_m": rms([math.hypot(*e) for e in en]),
        "truth_max_m": max(math.hypot(*e) for e in en),
        "heading_rms_deg": math.degrees(rms(yaw)),
        "depth_rms_m": rms([r[6] - sp[2] for r in steady]),
        "peak_m": max((math.hypot(r[1] - sp[0], r[2] - sp[1]) for r in early), default=float("nan")),
        "est_peak_m": max((math.hypot(r[4] - sp[0], r[5] - sp[1]) for r in early), default=float("nan")),
        "est_offset_m": offset(est),
        "est_rms_m": rms([math.hypot(*e) for e in est]),
        "est_error_rms_m": rms(est_err),
    }


COLUMNS = [("truth_offset_m", "offset", 100), ("truth_rms_m", "RMS", 100), ("truth_max_m", "max", 100),
           ("heading_rms_deg", "heading RMS deg", 1), ("depth_rms_m", "depth RMS", 100),
           ("peak_m", "peak at onset", 100), ("est_peak_m", "est. peak", 100), ("est_offset_m", "est. offset", 100),
           ("est_rms_m", "est. RMS", 100), ("est_error_rms_m", "est. error", 100)]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ardusub-dir", required=True, help="directory of ArduSub SITL's run.sh")
    p.add_argument("--holdfast", default=os.path.join(HERE, "..", "target", "release", "holdfast"))
    p.add_argument("--config", default=os.path.join(HERE, "..", "config", "ardusub-sitl.toml"))
    p.add_argument("--speedup", type=int, default=10)
    p.add_argument("--currents", default="0,0.25,0.5", help="m/s, comma-separated")
    p.add_argument("--from-deg", default="0,90,180,270", help="directions the current comes from")
    p.add_argument("--depth", type=float, default=5.0)
    p.add_argument("--settle", type=float, default=60.0)
    p.add_argument("--hold", type=float, default=300.0)
    p.add_argument("--skip", type=float, default=60.0, help="s after current onset: the peak window")
    p.add_argument("--rows", default="poshold,holdfast")
    p.add_argument("--instance", type=int, default=9)
    p.add_argument(
        "--json",
        default=os.path.join(HERE, "..", "target", "ardusub_vs_poshold.json"),
        help="where the figures go",
    )
    p.add_argument("--from-json", help="render a previous run's figures instead of flying")
    p.add_argument("--splice", help="a markdown file whose <!-- ardusub:table --> block gets the table")
    a = p.parse_args()
    if a.from_json:
        with open(a.from_json) as fh:
            return report(json.load(fh), a)
    cells = []
    for s in [float(x) for x in a.currents.split(",")]:
        for d in ([0.0] if s == 0 else [float(x) for x in a.from_deg.split(",")]):
            cells.append((s, d))
    results = []
    for s, d in cells:
        for kind in a.rows.split(","):
            t0 = time.monotonic()
            try:
                f = one_run(kind, s, d, a, a.instance)
            except RuntimeError as e:
                f = {"error": str(e)}
            f.update(controller=kind, current_mps=s, from_deg=d)
            results.append(f)
            print("%-8s %.2f m/s from %3.0f: %s (%.0f s)" % (kind, s, d, json.dumps(
                {k: round(v, 4) if isinstance(v, float) else v for k, v in f.items()}), time.monotonic() - t0),
                flush=True)
    with open(a.json, "w") as fh:
        json.dump(results, fh, indent=1)
    report(results, a)


def table(results):
    lines = ["| controller | current m/s, from | " + " | ".join(
        c[1] + (" cm" if c[2] == 100 else "") for c in COLUMNS) + " |",
        "|---|---|" + "---:|" * len(COLUMNS)]
    for f in results:
        where = "%.2f, %.0f°" % (f["current_mps"], f["from_deg"])
        if "error" in f:
            lines.append("| %s | %s | %s |" % (f["controller"], where, f["error"]))
            continue
        cells = ["%.2f" % (f[k] * scale) for k, _, scale in COLUMNS]
        flag = "" if f["still_flying"] else " (stopped flying)"
        lines.append("| %s%s | %s | %s |" % (f["controller"], flag, where, " | ".join(cells)))
    return lines


def verdicts(results):
    """The goal per cell: holdfast's estimate offset < 5 mm and estimate RMS <= half POSHOLD's;
    truth RMS below POSHOLD's and <= 1.1x the estimate's own error; onset peak <= half POSHOLD's."""
    by = {(f["controller"], f["current_mps"], f["from_deg"]): f for f in results}
    lines = []
    for (kind, s, d), h in sorted(by.items()):
        ph = by.get(("poshold", s, d))
        if kind != "holdfast" or ph is None or "error" in h or "error" in ph:
            continue
        misses = []
        if h["est_offset_m"] >= 0.005:
            misses.append("estimate offset %.1f mm" % (h["est_offset_m"] * 1000))
        if h["est_rms_m"] > 0.5 * ph["est_rms_m"]:
            misses.append("estimate RMS %.2f cm > half of POSHOLD's %.2f" % (h["est_rms_m"] * 100, ph["est_rms_m"] * 100))
        if h["truth_rms_m"] >= ph["truth_rms_m"]:
            misses.append("truth RMS %.2f cm >= POSHOLD's %.2f" % (h["truth_rms_m"] * 100, ph["truth_rms_m"] * 100))
        if h["truth_rms_m"] > 1.1 * h["est_error_rms_m"]:
            misses.append("truth RMS %.2f cm > 1.1 x estimate error %.2f" % (
                h["truth_rms_m"] * 100, h["est_error_rms_m"] * 100))
        if s > 0 and h["peak_m"] > 0.5 * ph["peak_m"]:
            misses.append("onset peak %.1f cm > half of POSHOLD's %.1f (estimate: %.1f against %.1f)" % (
                h["peak_m"] * 100, ph["peak_m"] * 100, h["est_peak_m"] * 100, ph["est_peak_m"] * 100))
        lines.append("- %.2f m/s from %.0f°: %s" % (s, d, "; ".join(misses) if misses else "every goal met"))
    return lines


def report(results, a):
    text = table(results) + [""] + verdicts(results)
    print("\n".join(text))
    if a.splice:
        splice(a.splice, "ardusub:table", "\n".join(text))


if __name__ == "__main__":
    main()
