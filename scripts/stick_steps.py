#!/usr/bin/env python3
"""Stick steps through holdfast's MANUAL mode, for `holdfast identify --tlog`: a pymavlink
ground station arms holdfast (forced: MANUAL needs no estimate), switches to MANUAL and steps
each stick in turn (x, y, z, r) through amplitudes of both signs, each step held --step s and
followed by --rest s of neutral sticks, the whole cycle --reps times. Every DOF moves in every
part of the run, so the held-out last quarter sees them all. Disarms at the end.

    holdfast run --config C.toml --vehicle udpin:127.0.0.1:14560 --gcs udpin:127.0.0.1:14551 \\
        --tlog run.tlog &
    holdfast-sitl --config C.toml --autopilot udpout:127.0.0.1:14560 --speed 4 &
    python scripts/stick_steps.py --gcs udpout:127.0.0.1:14551 --speed 4
    holdfast identify --tlog run.tlog --config C.toml --out identified.toml

Times are the vehicle's seconds: with a simulator faster than real time give its --speed.
On a real vehicle: in open water, tethered, with a pilot ready to take over.
"""
import argparse
import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

MANUAL = 19


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--gcs", default="udpout:127.0.0.1:14551", help="pymavlink URL of holdfast's --gcs link")
    p.add_argument("--speed", type=float, default=1.0, help="vehicle seconds per wall second")
    p.add_argument("--amplitudes", default="300,600,1000", help="stick magnitudes, of 1000")
    p.add_argument("--step", type=float, default=2.0, help="s each step is held")
    p.add_argument("--rest", type=float, default=1.5, help="s of neutral sticks after each step")
    p.add_argument("--reps", type=int, default=2)
    a = p.parse_args()
    m = mavutil.mavlink_connection(a.gcs, source_system=255)
    end = time.time() + 10
    while not m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5):
        m.mav.heartbeat_send(6, 8, 0, 0, 0)
        if time.time() > end:
            raise SystemExit("no heartbeat from holdfast on %s" % a.gcs)
    m.mav.set_mode_send(1, 1, MANUAL)
    m.mav.command_long_send(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0)
    ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
    if ack is None or ack.result != 0:
        raise SystemExit("holdfast did not arm: %s" % ack)

    def hold(sticks, vehicle_s):
        stop = time.time() + vehicle_s / a.speed
        while time.time() < stop:
            m.mav.heartbeat_send(6, 8, 0, 0, 0)
            m.mav.manual_control_send(1, *sticks, 0)
            time.sleep(0.02)

    amplitudes = [int(s) for s in a.amplitudes.split(",")]
    for _ in range(a.reps):
        for mag in amplitudes:
            for sign in (1, -1):
                for axis in range(4):
                    sticks = [0, 0, 500, 0]  # z: 500 neutral, 0..1000
                    sticks[axis] = 500 + sign * mag // 2 if axis == 2 else sign * mag
                    hold(sticks, a.step)
                    hold([0, 0, 500, 0], a.rest)
    m.mav.command_long_send(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)
    print("stick steps done")


if __name__ == "__main__":
    main()
