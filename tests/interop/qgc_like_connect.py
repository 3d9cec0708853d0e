#!/usr/bin/env python3
"""NOT QGroundControl: a pymavlink replay of the requests QGroundControl makes when it first
connects to a vehicle, as read from QGC's source (src/Vehicle/InitialConnectStateMachine.cc,
StandardModes.cc, ComponentInformation/RequestMetaDataTypeStateMachine.cc); QGC itself has no
headless package here (see shared/design/clients.md).

Before the replay a plain pymavlink session uploads a 2-item local mission, so the replay has
a mission to find. Then, on a fresh link, as QGC (HEARTBEAT 255/190 GCS at 1 Hz, requests to
1/1):
  vehicle created on a HEARTBEAT from compid 1
  1. REQUEST_MESSAGE(AUTOPILOT_VERSION 148)            -> ACK + AUTOPILOT_VERSION
  2. REQUEST_MESSAGE(AVAILABLE_MODES 435, p2=0)         optional: any ACK; modes if accepted
  3. REQUEST_MESSAGE(COMPONENT_METADATA 397), fallback COMPONENT_INFORMATION 395: optional
  4. PARAM_REQUEST_LIST                                 -> every PARAM_VALUE, count consistent
  5. mission download (type 0)                          -> the preloaded mission, identical
  6. fence (1), 7. rally (2): only if AUTOPILOT_VERSION advertises MISSION_FENCE / MISSION_RALLY
QGC moves on from an optional step on an UNSUPPORTED/DENIED ack; a missing ack costs it its
timeouts and retries, so each request must get exactly one ACK here.
Uses the 'development' dialect so AVAILABLE_MODES decodes (pymavlink 2.4.50's common lacks it).
"""
import argparse
import os
import sys
import time

from hfclient import Checks, connect, describe, download_mission, local_wp, param_list, same_item, \
    upload_mission, vehicle_heartbeat, wait
from pymavlink import mavutil

PRELOAD = [local_wp(0, 0.5, 0.0, current=1), local_wp(1, 0.5, 0.5, hold_s=3.0)]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--timeout", type=float, default=3.0)
    a = p.parse_args()
    c = Checks("qgc-like connect")

    # Preload, as a separate client would have done earlier.
    pre = connect(a.url)
    hb = vehicle_heartbeat(pre)
    ack, detail, _, _ = upload_mission(pre, 1, 0, PRELOAD) if hb else (None, "no heartbeat", None, None)
    c.check("preload mission", ack is not None and ack.type == 0, detail)
    pre.close()

    conn = mavutil.mavlink_connection(a.url, source_system=255, source_component=190, dialect="development")
    ml = mavutil.mavlink
    last_hb = [0.0]
    t_start = time.monotonic()

    def pump(types, timeout, cond=None):
        """recv with a GCS heartbeat every second (QGC sends one at 1 Hz)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if time.monotonic() - last_hb[0] > 1.0:
                conn.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, ml.MAV_STATE_ACTIVE)
                last_hb[0] = time.monotonic()
            m = conn.recv_match(type=types, blocking=True, timeout=0.1)
            if m is not None and (cond is None or cond(m)):
                return m
        return None

    hb = pump("HEARTBEAT", 10, lambda m: m.get_srcComponent() == 1 and m.type != ml.MAV_TYPE_GCS)
    c.check("vehicle HEARTBEAT from compid 1", hb is not None, hb and "type=%d autopilot=%d" % (hb.type, hb.autopilot))
    if hb is None:
        return c.done()
    ts, tc = hb.get_srcSystem(), 1

    def request_message(msg_id, p2=0.0):
        conn.mav.command_long_send(ts, tc, ml.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, p2, 0, 0, 0, 0, 0)
        return pump("COMMAND_ACK", a.timeout, lambda m: m.command == ml.MAV_CMD_REQUEST_MESSAGE)

    # 1. AUTOPILOT_VERSION
    ack = request_message(ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    av = pump("AUTOPILOT_VERSION", a.timeout) if ack and ack.result == 0 else None
    caps = av.capabilities if av else ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2  # QGC's fallback
    need = {"MAVLINK2": ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2, "MISSION_INT": ml.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
            "COMMAND_INT": ml.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
            "PARAM_ENCODE_C_CAST": ml.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST}
    missing = [n for n, b in need.items() if not caps & b]
    c.check("1 AUTOPILOT_VERSION", av is not None and not missing,
            "ack=%s caps=0x%x%s" % (ack and ack.result, caps, (" missing " + ",".join(missing)) if missing else ""))

    # 2. AVAILABLE_MODES (optional)
    ack = request_message(435, 0)
    modes = []
    if ack and ack.result == 0:
        while True:
            m = pump("AVAILABLE_MODES", a.timeout)
            if m is None:
                break
            modes.append((m.mode_index, m.standard_mode, m.custom_mode, m.mode_name))
            if m.mode_index >= m.number_modes:
                break
    c.check("2 AVAILABLE_MODES answered", ack is not None and (ack.result != 0 or modes),
            "ack=%s modes=%s" % (ack and ack.result, modes or "none -> QGC uses firmware-plugin modes"))

    # 3. COMPONENT_METADATA, fallback COMPONENT_INFORMATION (optional)
    ack = request_message(397)
    if not ack or ack.result != 0:
        ack2 = request_message(395)
        ok = ack is not None and ack2 is not None
        detail = "397 ack=%s, 395 ack=%s" % (ack and ack.result, ack2 and ack2.result)
    else:
        cm = pump("COMPONENT_METADATA", a.timeout)
        ok = cm is not None
        detail = "uri=%r" % (cm and cm.uri)
    c.check("3 COMPONENT_METADATA answered", ok, detail)

    # 4. parameters (QGC addresses them to 1/1; the GCS heartbeat keeps going in between)
    conn.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, ml.MAV_STATE_ACTIVE)
    params, problems, total = param_list(conn, ts, tc, timeout=15)
    c.check("4 PARAM_REQUEST_LIST", not problems and total, "%d/%s%s" % (
        len(params), total, ("; " + "; ".join(problems)) if problems else ""))

    # 5-7. mission, fence, rally
    count, got = download_mission(conn, ts, tc, 0, timeout=a.timeout * 2)
    diffs = [d for s, g in zip(PRELOAD, got) for d in same_item(s, g)]
    c.check("5 download mission_type=0", count == len(PRELOAD) and len(got) == count and not diffs,
            "count=%s %s %s" % (count, " ".join(describe(m) for m in got), "; ".join(diffs)))
    for mtype, bit in ((1, ml.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE), (2, ml.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)):
        name = "%d download mission_type=%d" % (5 + mtype, mtype)
        if not caps & bit:
            c.check(name, True, "not advertised, QGC does not ask")
            continue
        count, got = download_mission(conn, ts, tc, mtype, timeout=a.timeout * 2)
        c.check(name, count is not None and len(got) == count, "count=%s" % count)
    info_s = time.monotonic() - t_start
    print("INFO connect_s=%.1f" % info_s, flush=True)
    conn.close()
    return c.done()


if __name__ == "__main__":
    os.environ.setdefault("MAVLINK20", "1")
    sys.exit(main())
