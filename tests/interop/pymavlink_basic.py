#!/usr/bin/env python3
"""pymavlink against the daemon, written the way an ArduSub user writes a script:
wait_heartbeat, flightmode, set_mode('POSHOLD'), arducopter_arm, the parameter list, PARAM_SET.
Requests are addressed as pymavlink addresses them after wait_heartbeat (system 1,
component 0 = broadcast), and the script sends no HEARTBEAT of its own.

  --phase first       everything above, ends with CTRL_MODE = 1 (prints INFO param_count=N)
  --phase restarted   after the daemon was restarted on the same --state-dir: CTRL_MODE is
                      still 1, the list is the same size, the vehicle came up disarmed
"""
import argparse
import sys

from hfclient import MODES, Checks, command, connect, heartbeat_with, info, ml, param_list, param_read, \
    param_set, vehicle_heartbeat, wait


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--phase", choices=["first", "restarted"], required=True)
    p.add_argument("--expect-count", type=int, default=None)
    a = p.parse_args()
    c = Checks("pymavlink basic (%s)" % a.phase)
    conn = connect(a.url)

    hb = vehicle_heartbeat(conn)
    ok = hb is not None and hb.type == ml.MAV_TYPE_SUBMARINE and hb.autopilot == ml.MAV_AUTOPILOT_GENERIC \
        and hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1 and conn.mavlink20()
    c.check("heartbeat", ok, hb and "sys %d comp %d type %d autopilot %d mavlink%d custom_mode %d" % (
        hb.get_srcSystem(), hb.get_srcComponent(), hb.type, hb.autopilot, 2 if conn.mavlink20() else 1,
        hb.custom_mode))
    if hb is None:
        return c.done()
    ts, tc = conn.target_system, conn.target_component
    info("target", "%d/%d" % (ts, tc))

    if a.phase == "first":
        c.check("flightmode name", conn.flightmode in MODES,
                "master.flightmode = %r (custom_mode %d)" % (conn.flightmode, hb.custom_mode))

        lp = wait(conn, "LOCAL_POSITION_NED", 15)
        c.check("estimate", lp is not None, lp and "x %.3f y %.3f" % (lp.x, lp.y))

        # Leave the mode first (the daemon may boot in POSHOLD), so the switch is observable.
        conn.set_mode("GUIDED")
        ack = wait(conn, "COMMAND_ACK", 5, lambda m: m.command == ml.MAV_CMD_DO_SET_MODE)
        hb4 = heartbeat_with(conn, 4, lambda m: m.custom_mode == MODES["GUIDED"])
        c.check("set_mode GUIDED", ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED and hb4 is not None
                and conn.flightmode == "GUIDED",
                "ack %s, heartbeat custom_mode 4 %s, flightmode %r" % (
                    ack and ack.result, hb4 is not None, conn.flightmode))
        conn.set_mode("POSHOLD")
        ack = wait(conn, "COMMAND_ACK", 5, lambda m: m.command == ml.MAV_CMD_DO_SET_MODE)
        hb16 = heartbeat_with(conn, 4, lambda m: m.custom_mode == MODES["POSHOLD"])
        c.check("set_mode POSHOLD", ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED and hb16 is not None
                and conn.flightmode == "POSHOLD",
                "ack %s, heartbeat custom_mode 16 %s, flightmode %r" % (
                    ack and ack.result, hb16 is not None, conn.flightmode))

        conn.arducopter_arm()
        ack = wait(conn, "COMMAND_ACK", 5, lambda m: m.command == ml.MAV_CMD_COMPONENT_ARM_DISARM)
        hba = heartbeat_with(conn, 4, lambda m: m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED)
        c.check("arm", ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED and hba is not None
                and conn.motors_armed(),
                "ack %s, armed heartbeat %s, motors_armed() %s" % (
                    ack and ack.result, hba is not None, conn.motors_armed()))

    params, problems, total = param_list(conn, ts, tc)
    names = sorted(params)
    if a.expect_count is not None and total != a.expect_count:
        problems.append("param_count %s after restart, %d before" % (total, a.expect_count))
    if "CTRL_MODE" not in params:
        problems.append("no CTRL_MODE")
    c.check("param list", not problems, "%s of param_count %s; %s%s" % (
        len(params), total, ", ".join(names[:40]) + (" ..." if len(names) > 40 else ""),
        ("; problems: " + "; ".join(problems)) if problems else ""))
    info("param_count", total)

    if a.phase == "first":
        before = params.get("CTRL_MODE")
        c.check("CTRL_MODE default 2", before is not None and before.param_value == 2.0,
                before and "CTRL_MODE = %r" % before.param_value)
        m = param_set(conn, ts, tc, "CTRL_MODE", 1.0)
        c.check("param set CTRL_MODE 1", m is not None and m.param_value == 1.0
                and m.param_type == ml.MAV_PARAM_TYPE_REAL32
                and (before is None or (m.param_index == before.param_index and m.param_count == before.param_count)),
                m and "echo value %r type %d index %d count %d" % (
                    m.param_value, m.param_type, m.param_index, m.param_count))
        r = param_read(conn, ts, tc, name="CTRL_MODE")
        ri = param_read(conn, ts, tc, index=before.param_index) if before is not None else None
        c.check("param read CTRL_MODE", r is not None and r.param_value == 1.0 and ri is not None
                and ri.param_id == "CTRL_MODE" and ri.param_value == 1.0,
                "by name %r, by index %r" % (r and r.param_value, ri and (ri.param_id, ri.param_value)))
        # A refused value is answered with the old one.
        m = param_set(conn, ts, tc, "CTRL_MODE", 7.0)
        c.check("param set CTRL_MODE 7 refused", m is not None and m.param_value == 1.0,
                m and "echo %r" % m.param_value)
    else:
        c.check("disarmed after restart", not (hb.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED),
                "base_mode 0x%x" % hb.base_mode)
        r = param_read(conn, ts, tc, name="CTRL_MODE")
        listed = params.get("CTRL_MODE")
        c.check("CTRL_MODE persisted", r is not None and r.param_value == 1.0 and listed is not None
                and listed.param_value == 1.0,
                "PARAM_REQUEST_READ %r, in list %r" % (r and r.param_value, listed and listed.param_value))
    conn.close()
    return c.done()


if __name__ == "__main__":
    sys.exit(main())
