#!/usr/bin/env python3
"""MAVSDK-Python, gRPC flavour (PyPI `mavsdk-grpc` 4.0.5, imported as `mavsdk_grpc`), against
the daemon. `System.connect()` starts the wheel's `mavsdk_server` (MAVSDK v4.0.5) as a child
process; this script is run in a process group of its own, so the test's cleanup kills the
server too. Every call is bounded by asyncio.wait_for.

Checks: discovery (connection_state.is_connected), AUTOPILOT_VERSION via info.get_version,
param get/set float CTRL_MODE (every daemon parameter is REAL32, so float calls are the right
ones), get_all_params (all of them floats, none as int), mission_raw upload of local-frame
items (x, y = metres * 1e4) and download back identical, arm.
"""
import argparse
import asyncio
import math
import sys
import time

from hfclient import Checks

from mavsdk_grpc import System
from mavsdk_grpc.mission_raw import MissionItem

C = Checks("mavsdk grpc")


async def attempt(name, coro, timeout):
    try:
        return True, await asyncio.wait_for(coro, timeout)
    except Exception as e:  # noqa: BLE001
        return False, "%s: %s" % (type(e).__name__, e)


async def main():
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--grpc-port", type=int, required=True)
    a = p.parse_args()

    drone = System(port=a.grpc_port)
    t0 = time.monotonic()
    await drone.connect(system_address=a.url)
    try:
        await run(drone, t0)
    finally:
        drone._stop_mavsdk_server()  # the child mavsdk_server this script started
    return C.done()


async def run(drone, t0):
    async def connected():
        async for s in drone.core.connection_state():
            if s.is_connected:
                return time.monotonic() - t0
    ok, r = await attempt("connection_state", connected(), 20)
    C.check("connection_state", ok, "connected after %.2f s" % r if ok else r)
    if not ok:
        return

    ok, v = await attempt("info.get_version", drone.info.get_version(), 10)
    C.check("info.get_version", ok, "flight_sw %d.%d.%d" % (
        v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch) if ok else v)

    ok, v = await attempt("get", drone.param.get_param_float("CTRL_MODE"), 10)
    C.check("param.get_param_float CTRL_MODE", ok and v == 2.0, repr(v))
    ok, v = await attempt("set", drone.param.set_param_float("CTRL_MODE", 1.0), 10)
    ok2, v2 = await attempt("get", drone.param.get_param_float("CTRL_MODE"), 10)
    C.check("param.set_param_float CTRL_MODE 1", ok and ok2 and v2 == 1.0,
            "set %s, read back %r" % ("ok" if ok else v, v2))

    ok, r = await attempt("all", drone.param.get_all_params(), 30)
    if ok:
        floats = {x.name: x.value for x in r.float_params}
        ints = {x.name: x.value for x in r.int_params}
        C.check("param.get_all_params", "CTRL_MODE" in floats and floats["CTRL_MODE"] == 1.0 and not ints,
                "%d float params, int params %s; CTRL_MODE %r" % (len(floats), ints, floats.get("CTRL_MODE")))
    else:
        C.check("param.get_all_params", False, r)

    # seq, frame, command, current, autocontinue, p1..p4, x, y, z, mission_type
    items = [MissionItem(0, 1, 16, 1, 1, 1.0, 0.3, 0.0, 0.0, 10000, 0, 0.0, 0),
             MissionItem(1, 1, 16, 0, 1, 1.0, 0.3, 0.0, 90.0, 10000, 10000, 0.0, 0),
             MissionItem(2, 1, 19, 0, 1, 5.0, 0.0, 0.0, 0.0, 0, 10000, 0.0, 0)]  # NAV_LOITER_TIME 5 s
    ok, r = await attempt("upload", drone.mission_raw.upload_mission(items), 20)
    C.check("mission_raw.upload_mission", ok, "3 items" if ok else r)
    ok, r = await attempt("download", drone.mission_raw.download_mission(), 20)
    if ok:
        def key(i):
            return (i.seq, i.frame, i.command, i.autocontinue, i.param1, i.param2, i.param3, i.param4,
                    i.x, i.y, i.z, i.mission_type)
        sent, got = [key(i) for i in items], [key(i) for i in r]
        same = len(sent) == len(got) and all(
            all((isinstance(x, float) and math.isclose(x, y, abs_tol=1e-6)) or x == y for x, y in zip(s, g))
            for s, g in zip(sent, got))
        C.check("mission_raw.download_mission identical", same, "got %s" % got if not same else "%d items" % len(got))
    else:
        C.check("mission_raw.download_mission identical", False, r)

    ok, r = await attempt("arm", drone.action.arm(), 10)

    async def armed():
        async for x in drone.telemetry.armed():
            if x:
                return x
    ok2, r2 = await attempt("armed", armed(), 10) if ok else (False, "not attempted")
    C.check("action.arm", ok and ok2, "arm %s, telemetry.armed %s" % ("ok" if ok else r, r2))


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
