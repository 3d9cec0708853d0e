#!/usr/bin/env python3
"""A ground station flying ArduSub SITL through holdfast (`--backend ardusub`), with ArduSub's
simulator as the judge (run by tests/ardusub.rs).

Two links: the ground station's, to holdfast (`--gcs`, common dialect, system 255), and an
observer's, to a second ArduSub port (`--ardusub`, ardupilotmega dialect, system 250, which
ArduSub never takes pilot input from): SIMSTATE (ground truth), LOCAL_POSITION_NED and ATTITUDE
(ArduSub's own estimate), HEARTBEAT and RC_CHANNELS, and the SIM_WIND_* parameters that make the
water current. Times are ArduSub's simulated seconds (its boot clock).

  1. holdfast's estimate appears (ArduSub's EKF has an origin); current on
  2. arm + GUIDED through holdfast: ArduSub reports armed in MANUAL
  3. setpoint --distance m away at --depth m with a heading: reached, then held --hold s;
     checks the truth radial error (max), heading and depth
  4. SIGTERM to holdfast (--holdfast-pid): ArduSub in ALT_HOLD with neutral sticks

Prints CHECK lines and INFO figures (hfclient.py); exits with the number of failures.
"""
import argparse
import math
import os
import signal
import time

from ardusub_observer import Observer
from hfclient import MODES, Checks, command, info, ml
from pymavlink import mavutil

class Run:
    def __init__(self, a):
        self.a = a
        self.gcs = mavutil.mavlink_connection(a.gcs, source_system=255, source_component=190,
                                              dialect="common")
        self.obs = Observer(a.ardusub)
        self.gcs_latest = {}
        self.texts = []
        self.t_hb = 0.0

    def pump(self, wall_s):
        """Reads both links for `wall_s` wall seconds, keeping holdfast's GCS link alive."""
        end = time.monotonic() + wall_s
        while True:
            now = time.monotonic()
            if now - self.t_hb >= 0.5:
                self.t_hb = now
                self.gcs.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            while True:
                m = self.gcs.recv_match(blocking=False)
                if m is None:
                    break
                self.gcs_latest[m.get_type()] = m
                if m.get_type() == "STATUSTEXT":
                    self.texts.append(m.text)
                    print("holdfast says:", m.text, flush=True)
            self.obs.pump()
            if now >= end:
                return
            time.sleep(0.005)

    def until(self, wall_s, cond):
        """Pumps until `cond()` is true (returns True) or `wall_s` wall seconds pass."""
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            self.pump(0.02)
            if cond():
                return True
        return False

    def sim_wait(self, sim_s, wall_limit_s, each=None):
        """Pumps `sim_s` simulated seconds (bounded by wall time), calling `each()` per step."""
        start = self.obs.boot_s
        end = time.monotonic() + wall_limit_s
        while self.obs.boot_s - start < sim_s and time.monotonic() < end:
            self.pump(0.02)
            if each:
                each()
        return self.obs.boot_s - start >= sim_s


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--gcs", required=True, help="holdfast's GCS link, e.g. udpin:127.0.0.1:14550")
    p.add_argument("--ardusub", required=True, help="a spare ArduSub port, e.g. tcp:127.0.0.1:5762")
    p.add_argument("--holdfast-pid", type=int, required=True)
    p.add_argument("--current", type=float, default=0.25, help="m/s")
    p.add_argument("--current-from-deg", type=float, default=90.0)
    p.add_argument("--distance", type=float, default=3.0)
    p.add_argument("--depth", type=float, default=5.0)
    p.add_argument("--yaw-deg", type=float, default=60.0)
    p.add_argument("--settle", type=float, default=90.0, help="simulated s to reach the setpoint")
    p.add_argument("--hold", type=float, default=60.0, help="simulated s held and measured")
    p.add_argument("--tolerance", type=float, default=0.10, help="m, truth radial")
    a = p.parse_args()
    c = Checks("ArduSub hold")
    r = Run(a)
    obs = r.obs

    seen = r.until(60, lambda: "HEARTBEAT" in obs.latest and "HEARTBEAT" in r.gcs_latest)
    c.check("both links up", seen, "ArduSub %s, holdfast %s" % (
        "HEARTBEAT" in obs.latest, "HEARTBEAT" in r.gcs_latest))
    if not seen:
        return c.done()
    for msg_id, hz in ((164, 10), (32, 10), (30, 10), (65, 5)):  # SIMSTATE, LPN, ATTITUDE, RC_CHANNELS
        obs.interval(msg_id, hz)
    estimate = r.until(120, lambda: "LOCAL_POSITION_NED" in r.gcs_latest)
    c.check("holdfast estimate from ArduSub's odometry", estimate,
            "after %.0f s simulated" % obs.boot_s)
    if not estimate:
        return c.done()
    obs.conn.mav.command_long_send(1, 1, ml.MAV_CMD_REQUEST_MESSAGE, 0, 49, 0, 0, 0, 0, 0, 0)
    r.until(10, lambda: obs.origin is not None and "SIMSTATE" in obs.latest)
    c.check("EKF origin and SIMSTATE", obs.origin is not None and "SIMSTATE" in obs.latest,
            "origin %s" % (obs.origin,))
    if obs.origin is None:
        return c.done()
    obs.current(a.current, a.current_from_deg)

    ack = command(r.gcs, 1, 1, ml.MAV_CMD_DO_SET_MODE, 1, MODES["GUIDED"])
    c.check("holdfast GUIDED", ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED, "ack %s" % ack)
    ack = command(r.gcs, 1, 1, ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    c.check("holdfast arms", ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED, "ack %s" % ack)

    c.check("ArduSub armed in MANUAL", r.until(10, lambda: obs.armed_in(True, MODES["MANUAL"])),
            "ArduSub heartbeat %s" % obs.latest.get("HEARTBEAT"))

    lp = obs.latest["LOCAL_POSITION_NED"]
    bearing = math.radians(30.0)
    target = (lp.x + a.distance * math.cos(bearing), lp.y + a.distance * math.sin(bearing), a.depth)
    yaw_t = math.radians(a.yaw_deg)
    mask = 0b0000_1001_1111_1000  # position and yaw only

    def send_target():
        r.gcs.mav.set_position_target_local_ned_send(0, 1, 1, ml.MAV_FRAME_LOCAL_NED, mask, target[0],
                                                     target[1], target[2], 0, 0, 0, 0, 0, 0, yaw_t, 0)
    send_target()
    info("target", "%.2f,%.2f,%.2f,yaw %.1f deg" % (target[0], target[1], target[2], a.yaw_deg))

    def truth_error():
        t = obs.truth_ne()
        if t is None:
            return None
        n, e, yaw = t
        dyaw = math.atan2(math.sin(yaw - yaw_t), math.cos(yaw - yaw_t))
        return math.hypot(n - target[0], e - target[1]), dyaw

    reached = [None]

    def watch_arrival():
        te = truth_error()
        lpn = obs.latest.get("LOCAL_POSITION_NED")
        if te and lpn and te[0] < a.tolerance and abs(lpn.z - target[2]) < 0.2 and reached[0] is None:
            reached[0] = obs.boot_s
    t0 = obs.boot_s
    r.sim_wait(a.settle, a.settle / 2 + 60, watch_arrival)
    c.check("setpoint reached", reached[0] is not None,
            "within %.2f m after %s s simulated" % (a.tolerance, reached[0] and round(reached[0] - t0, 1)))

    radial, heading, depth, est = [], [], [], []

    def sample():
        te = truth_error()
        lpn = obs.latest.get("LOCAL_POSITION_NED")
        if te is None or lpn is None:
            return
        radial.append(te[0])
        heading.append(te[1])
        depth.append(lpn.z - target[2])
        est.append(math.hypot(lpn.x - target[0], lpn.y - target[1]))
    last = [0.0]

    def each():
        if obs.boot_s - last[0] >= 0.1:
            last[0] = obs.boot_s
            sample()
    done = r.sim_wait(a.hold, a.hold / 2 + 60, each)

    def rms(xs):
        return math.sqrt(sum(x * x for x in xs) / len(xs)) if xs else float("nan")
    if radial:
        info("truth_rms_radial_m", "%.4f" % rms(radial))
        info("truth_max_radial_m", "%.4f" % max(radial))
        info("estimate_rms_radial_m", "%.4f" % rms(est))
        info("heading_rms_deg", "%.3f" % math.degrees(rms(heading)))
        info("depth_rms_m", "%.4f" % rms(depth))
        info("samples", len(radial))
    c.check("held %.0f s in %.2f m/s" % (a.hold, a.current),
            done and radial and max(radial) < a.tolerance,
            "truth radial max %.3f m, RMS %.3f m over %d samples" % (
                max(radial, default=float("nan")), rms(radial), len(radial)))
    c.check("heading held", heading and max(abs(h) for h in heading) < math.radians(5),
            "RMS %.2f deg" % math.degrees(rms(heading)))
    c.check("depth held", depth and max(abs(d) for d in depth) < 0.15, "RMS %.3f m" % rms(depth))

    def sticks_of(rc):
        return rc and (rc.chan3_raw, rc.chan4_raw, rc.chan5_raw, rc.chan6_raw)
    before = sticks_of(obs.latest.get("RC_CHANNELS"))
    c.check("holdfast's sticks reach ArduSub", before and any(abs(v - 1500) > 10 for v in before),
            "RC3 throttle, RC4 yaw, RC5 forward, RC6 lateral = %s while holding" % (before,))
    os.kill(a.holdfast_pid, signal.SIGTERM)
    t_kill = obs.boot_s
    released = r.until(10, lambda: obs.armed_in(True, MODES["ALT_HOLD"]) or obs.armed_in(False, MODES["ALT_HOLD"]))
    c.check("ArduSub in ALT_HOLD after holdfast stops", released,
            "heartbeat %s, %.1f s simulated after SIGTERM" % (obs.latest.get("HEARTBEAT"), obs.boot_s - t_kill))
    rc = obs.latest.get("RC_CHANNELS")
    r.until(3, lambda: obs.latest.get("RC_CHANNELS") is not rc)
    rc = obs.latest.get("RC_CHANNELS")
    sticks = sticks_of(rc)
    c.check("neutral sticks", sticks and all(abs(v - 1500) <= 10 for v in sticks),
            "RC3 throttle, RC4 yaw, RC5 forward, RC6 lateral = %s" % (sticks,))
    return c.done()


if __name__ == "__main__":
    raise SystemExit(main())
