"""Shared helpers of the interop client scripts (run with the venv's python by tests/interop.rs).

Every script prints one line per behaviour it checks:
    CHECK OK name | detail
    CHECK FAIL name | detail
plus `INFO key=value` lines the Rust side may read, and exits with the number of failures.
Every wait is bounded.
"""
import math
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

ml = mavutil.mavlink

# ArduSub custom_mode numbers (what the daemon's HEARTBEAT carries, what pymavlink decodes
# for MAV_TYPE_SUBMARINE).
MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "CIRCLE": 7,
         "SURFACE": 9, "POSHOLD": 16, "MANUAL": 19}


class Checks:
    def __init__(self, label):
        self.label = label
        self.results = []

    def check(self, name, ok, detail=""):
        ok = bool(ok)
        self.results.append((name, ok))
        print("CHECK %s %s | %s" % ("OK" if ok else "FAIL", name, detail), flush=True)
        return ok

    def done(self):
        fails = sum(1 for _, ok in self.results if not ok)
        print("%s: %d passed, %d failed" % (self.label, len(self.results) - fails, fails), flush=True)
        return min(fails, 100)


def info(key, value):
    print("INFO %s=%s" % (key, value), flush=True)


def connect(url):
    """A GCS link as a pymavlink user makes one: system 255, component 190, common dialect."""
    return mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="common")


def wait(conn, types, timeout, cond=None):
    """The next message of `types` that `cond` accepts, or None after `timeout` seconds."""
    end = time.monotonic() + timeout
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return None
        m = conn.recv_match(type=types, blocking=True, timeout=min(left, 0.5))
        if m is not None and (cond is None or cond(m)):
            return m


def vehicle_heartbeat(conn, timeout=15):
    """pymavlink's own wait_heartbeat, bounded; the daemon's heartbeat (1/1) or None."""
    return conn.wait_heartbeat(timeout=timeout)


def heartbeat_with(conn, timeout, pred):
    return wait(conn, "HEARTBEAT", timeout,
                lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1 and pred(m))


def param_list(conn, ts, tc, timeout=10.0):
    """PARAM_REQUEST_LIST; returns (params {name: msg}, problems [str], count or None)."""
    conn.mav.param_request_list_send(ts, tc)
    params, counts, indices, problems = {}, set(), {}, []
    end = time.monotonic() + timeout
    total = None
    while time.monotonic() < end and (total is None or len(params) < total):
        m = wait(conn, "PARAM_VALUE", min(3.0, end - time.monotonic()))
        if m is None:
            break
        if m.param_id in params:
            problems.append("duplicate %s" % m.param_id)
        params[m.param_id] = m
        counts.add(m.param_count)
        total = m.param_count
        if m.param_index in indices and indices[m.param_index] != m.param_id:
            problems.append("index %d used by %s and %s" % (m.param_index, indices[m.param_index], m.param_id))
        indices[m.param_index] = m.param_id
        if m.param_type != ml.MAV_PARAM_TYPE_REAL32:
            problems.append("%s has param_type %d, not REAL32" % (m.param_id, m.param_type))
        if len(m.param_id) > 16:
            problems.append("%s longer than 16 chars" % m.param_id)
    if len(counts) > 1:
        problems.append("param_count not stable: %s" % sorted(counts))
    if total is None:
        problems.append("no PARAM_VALUE at all")
    else:
        if len(params) != total:
            problems.append("got %d of param_count %d" % (len(params), total))
        if sorted(indices) != list(range(total)):
            missing = sorted(set(range(total)) - set(indices))
            problems.append("indices not 0..%d (missing %s)" % (total - 1, missing[:10]))
    return params, problems, total


def param_set(conn, ts, tc, name, value, timeout=5.0):
    conn.mav.param_set_send(ts, tc, name.encode(), value, ml.MAV_PARAM_TYPE_REAL32)
    return wait(conn, "PARAM_VALUE", timeout, lambda m: m.param_id == name)


def param_read(conn, ts, tc, name=None, index=-1, timeout=5.0):
    conn.mav.param_request_read_send(ts, tc, (name or "").encode(), index)
    if name:
        return wait(conn, "PARAM_VALUE", timeout, lambda m: m.param_id == name)
    return wait(conn, "PARAM_VALUE", timeout, lambda m: m.param_index == index)


def command(conn, ts, tc, cmd, *params, timeout=5.0):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(ts, tc, cmd, 0, *p)
    return wait(conn, "COMMAND_ACK", timeout, lambda m: m.command == cmd)


def local_wp(seq, x_m, y_m, hold_s=1.0, radius_m=0.3, yaw_deg=0.0, z_m=0.0, current=0):
    """A MISSION_ITEM_INT tuple (after target ids): MAV_FRAME_LOCAL_NED NAV_WAYPOINT,
    x/y as int32 metres * 1e4 (the MAVLink rule for local frames in MISSION_ITEM_INT)."""
    return dict(seq=seq, frame=ml.MAV_FRAME_LOCAL_NED, command=ml.MAV_CMD_NAV_WAYPOINT,
                current=current, autocontinue=1, param1=hold_s, param2=radius_m, param3=0.0,
                param4=yaw_deg, x=int(round(x_m * 1e4)), y=int(round(y_m * 1e4)), z=z_m,
                mission_type=ml.MAV_MISSION_TYPE_MISSION)


def upload_mission(conn, ts, tc, items, timeout=5.0):
    """MISSION_COUNT, answer each MISSION_REQUEST_INT, wait MISSION_ACK.
    Returns (ack or None, detail string, requested seqs, used deprecated MISSION_REQUEST)."""
    conn.mav.mission_count_send(ts, tc, len(items), ml.MAV_MISSION_TYPE_MISSION)
    requested, deprecated, ack = [], False, None
    while True:
        m = wait(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout)
        if m is None:
            break
        if m.get_type() == "MISSION_ACK":
            ack = m
            break
        if m.get_type() == "MISSION_REQUEST":
            deprecated = True
        requested.append(m.seq)
        if 0 <= m.seq < len(items):
            it = items[m.seq]
            conn.mav.mission_item_int_send(ts, tc, it["seq"], it["frame"], it["command"], it["current"],
                                           it["autocontinue"], it["param1"], it["param2"], it["param3"],
                                           it["param4"], it["x"], it["y"], it["z"], it["mission_type"])
    if ack is None:
        detail = "no MISSION_ACK within %.0f s of the last message; requests seen %s" % (timeout, requested)
    else:
        detail = "ack %s (mission_type %d), requests %s%s" % (
            ml.enums["MAV_MISSION_RESULT"][ack.type].name, ack.mission_type, requested,
            ", deprecated MISSION_REQUEST used" if deprecated else "")
    return ack, detail, requested, deprecated


def download_mission(conn, ts, tc, mission_type=0, timeout=5.0):
    """MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT each -> MISSION_ACK.
    Returns (count or None, [MISSION_ITEM_INT messages])."""
    conn.mav.mission_request_list_send(ts, tc, mission_type)
    cnt = wait(conn, "MISSION_COUNT", timeout, lambda m: m.mission_type == mission_type)
    got = []
    if cnt is None:
        return None, got
    for seq in range(cnt.count):
        m = None
        for _ in range(3):  # as QGC does: retry a lost request
            conn.mav.mission_request_int_send(ts, tc, seq, mission_type)
            m = wait(conn, "MISSION_ITEM_INT", timeout / 2,
                     lambda m, s=seq: m.seq == s and m.mission_type == mission_type)
            if m is not None:
                break
        if m is None:
            break
        got.append(m)
    conn.mav.mission_ack_send(ts, tc, ml.MAV_MISSION_ACCEPTED, mission_type)
    return cnt.count, got


FIELDS = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "param4", "x", "y", "z",
          "mission_type")


def same_item(sent, got):
    """Field-by-field comparison of an uploaded item dict and a downloaded MISSION_ITEM_INT;
    returns a list of differences."""
    diffs = []
    for f in FIELDS:
        a, b = sent[f], getattr(got, f)
        if isinstance(a, float) and math.isnan(a):
            same = isinstance(b, float) and math.isnan(b)
        elif isinstance(a, float):
            same = abs(a - b) <= 1e-6 * max(1.0, abs(a))
        else:
            same = a == b
        if not same:
            diffs.append("seq %d %s sent %r got %r" % (sent["seq"], f, a, b))
    return diffs


def describe(m):
    return "(seq %d frame %d cmd %d p1 %g p2 %g p4 %g x %d y %d z %g)" % (
        m.seq, m.frame, m.command, m.param1, m.param2, m.param4, m.x, m.y, m.z)


def die(msg):
    print(msg, flush=True)
    sys.exit(1)
