#!/usr/bin/env python3
"""pymavlink mission round trip and execution, to the mission protocol of mavlink.io:
clear, upload 3 MAV_FRAME_LOCAL_NED NAV_WAYPOINTs as MISSION_ITEM_INT (x, y = metres * 1e4)
answering MISSION_REQUEST_INT, download them back field for field, arm, set_mode('AUTO'),
then MISSION_CURRENT (1 Hz) and one MISSION_ITEM_REACHED per item in order, and POSHOLD
when the last item is done, with the vehicle at the last waypoint.
"""
import argparse
import math
import sys
import time

from hfclient import MODES, Checks, command, connect, describe, download_mission, heartbeat_with, ml, \
    local_wp, same_item, upload_mission, vehicle_heartbeat, wait

# A 1 m square's three corners from the start at the origin; 1 s hold, 0.3 m radius.
WAYPOINTS = [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--run-timeout", type=float, default=75.0, help="wall seconds for the whole AUTO run")
    a = p.parse_args()
    c = Checks("pymavlink mission")
    conn = connect(a.url)
    hb = vehicle_heartbeat(conn)
    c.check("heartbeat", hb is not None, hb and "type %d" % hb.type)
    if hb is None:
        return c.done()
    ts, tc = conn.target_system, conn.target_component
    lp = wait(conn, "LOCAL_POSITION_NED", 15)
    c.check("estimate", lp is not None, lp and "x %.3f y %.3f" % (lp.x, lp.y))

    conn.mav.mission_clear_all_send(ts, tc, ml.MAV_MISSION_TYPE_MISSION)
    ack = wait(conn, "MISSION_ACK", 5)
    c.check("mission clear", ack is not None and ack.type == ml.MAV_MISSION_ACCEPTED and ack.mission_type == 0,
            ack and "ack type %d mission_type %d" % (ack.type, ack.mission_type) or "no MISSION_ACK within 5 s")

    items = [local_wp(i, x, y, current=1 if i == 0 else 0) for i, (x, y) in enumerate(WAYPOINTS)]
    ack, detail, requested, deprecated = upload_mission(conn, ts, tc, items)
    uploaded = ack is not None and ack.type == ml.MAV_MISSION_ACCEPTED and requested == [0, 1, 2] \
        and not deprecated and ack.mission_type == 0
    c.check("mission upload", uploaded, detail)

    count, got = download_mission(conn, ts, tc)
    diffs = ["count %s, want 3" % count] if count != 3 else []
    diffs += ["item %d missing" % i for i in range(len(got), len(items))]
    for sent, m in zip(items, got):
        diffs += same_item(sent, m)
    c.check("mission download identical", count == 3 and len(got) == 3 and not diffs,
            "; ".join(diffs) if diffs else " ".join(describe(m) for m in got))

    # The rest only means something with a mission on board; it still reports FAIL otherwise.
    ack = command(conn, ts, tc, ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    hba = heartbeat_with(conn, 4, lambda m: m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED)
    c.check("arm", ack is not None and ack.result == 0 and hba is not None, "ack %s" % (ack and ack.result))

    conn.set_mode("AUTO")
    ack = wait(conn, "COMMAND_ACK", 5, lambda m: m.command == ml.MAV_CMD_DO_SET_MODE)
    hb3 = heartbeat_with(conn, 4, lambda m: m.custom_mode == MODES["AUTO"])
    c.check("set_mode AUTO", ack is not None and ack.result == 0 and hb3 is not None,
            "ack %s, heartbeat custom_mode 3 %s, flightmode %r" % (ack and ack.result, hb3 is not None,
                                                                   conn.flightmode))

    t0 = time.monotonic()
    current_seen, current_times, reached, reached_order_ok = [], [], [], True
    poshold_after_end, last_lp = None, None
    end = t0 + a.run_timeout
    first_current_deadline = t0 + 10.0
    while time.monotonic() < end:
        m = wait(conn, ["MISSION_CURRENT", "MISSION_ITEM_REACHED", "HEARTBEAT", "LOCAL_POSITION_NED"], 0.5)
        now = time.monotonic()
        if not current_times and now > first_current_deadline:
            break  # no MISSION_CURRENT at all: nothing runs a mission; give up rather than burn the budget
        if m is None:
            continue
        t = m.get_type()
        if t == "MISSION_CURRENT":
            current_times.append(now)
            if not current_seen or current_seen[-1] != m.seq:
                current_seen.append(m.seq)
        elif t == "MISSION_ITEM_REACHED":
            if m.seq not in reached:
                if reached and m.seq != reached[-1] + 1:
                    reached_order_ok = False
                reached.append(m.seq)
                print("  reached seq %d at %.1f s" % (m.seq, now - t0), flush=True)
        elif t == "LOCAL_POSITION_NED":
            last_lp = m
        elif t == "HEARTBEAT" and m.get_srcComponent() == 1 and reached and reached[-1] == len(items) - 1:
            if m.custom_mode == MODES["POSHOLD"]:
                poshold_after_end = now - t0
                # let the position settle in POSHOLD for a moment, then stop
                settle = time.monotonic() + 2.0
                while time.monotonic() < settle:
                    lm = wait(conn, "LOCAL_POSITION_NED", 0.5)
                    last_lp = lm or last_lp
                break

    span = current_times[-1] - current_times[0] if len(current_times) > 1 else 0.0
    rate = (len(current_times) - 1) / span if span > 0 else 0.0
    c.check("MISSION_CURRENT", current_seen[:1] == [0] and current_seen[-1:] == [len(items) - 1]
            and sorted(set(current_seen)) == list(range(len(items))) and 0.5 <= rate <= 5.0,
            "seq sequence %s, %d messages, %.2f Hz" % (current_seen, len(current_times), rate))
    c.check("MISSION_ITEM_REACHED each item", reached == list(range(len(items))) and reached_order_ok,
            "reached %s within %.0f s" % (reached, time.monotonic() - t0))
    c.check("POSHOLD at end", poshold_after_end is not None,
            "POSHOLD heartbeat %s s after AUTO" % (None if poshold_after_end is None else round(poshold_after_end, 1)))
    if last_lp is not None:
        dist = math.hypot(last_lp.x - WAYPOINTS[-1][0], last_lp.y - WAYPOINTS[-1][1])
    else:
        dist = float("inf")
    c.check("at last waypoint", dist <= 0.4,
            last_lp and "estimate (%.3f, %.3f), %.3f m from (%.1f, %.1f)" % (
                last_lp.x, last_lp.y, dist, WAYPOINTS[-1][0], WAYPOINTS[-1][1]))
    conn.close()
    return c.done()


if __name__ == "__main__":
    sys.exit(main())
