#!/usr/bin/env python3
"""MAVProxy 1.8.75 headless against the daemon, typed at its prompt through a pipe (it reads
stdin and exits on EOF; no wx, no DISPLAY), each command sent when the previous one's answer
has appeared (or its bounded wait ran out):

  param show CTRL*, param set CTRL_MODE 1, param show CTRL_MODE, wp load <QGC WPL 110 file>,
  wp list, mode GUIDED, arm throttle

Then, with MAVProxy gone, pymavlink on the same port checks what the daemon holds: the
mission as MISSION_ITEM_INT in metres * 1e4, CTRL_MODE 1, armed, GUIDED.

The mission file and MAVProxy's scaling: MAVProxy turns every file item into MISSION_ITEM_INT
with x, y = int(value * 1e7) whatever the frame (mission_item_protocol.wp_to_mission_item_int),
while MAVLink says local-frame MISSION_ITEM_INT x, y are metres * 1e4. A file line in
MAV_FRAME_LOCAL_NED (1) holding metres, x = 1.0, reaches the vehicle as x = 10000000, i.e.
1000 m by the spec. So the file below writes local x, y in units of 1000 m (1 m = 0.001):
MAVProxy then sends exactly metres * 1e4 (0.001 * 1e7 = 10000), which is what the spec and
the daemon mean, and `wp list` shows them back as 0.001. A vehicle that "fixed" this by
dividing local x, y by 1e7 would break every spec-following client (MAVSDK, pymavlink, QGC).
"""
import argparse
import os
import re
import subprocess
import sys
import tempfile
import threading
import time

from hfclient import MODES, Checks, connect, describe, download_mission, heartbeat_with, ml, param_read, \
    vehicle_heartbeat

# seq current frame command p1(hold s) p2(radius m) p3 p4(yaw) x y z autocontinue; frame 1 = LOCAL_NED
MISSION = """QGC WPL 110
0\t1\t1\t16\t1.000000\t0.300000\t0.000000\t0.000000\t0.001000\t0.000000\t0.000000\t1
1\t0\t1\t16\t1.000000\t0.300000\t0.000000\t0.000000\t0.001000\t0.001500\t0.000000\t1
2\t0\t1\t16\t2.000000\t0.300000\t0.000000\t0.000000\t-0.000500\t0.001500\t0.000000\t1
"""
# What the daemon must hold afterwards: (x, y) in metres * 1e4, hold time.
EXPECT = [(10000, 0, 1.0), (10000, 15000, 1.0), (-5000, 15000, 2.0)]


class Prompt:
    def __init__(self, cmd, cwd, env):
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, cwd=cwd, env=env)
        self.lines, self.lock = [], threading.Lock()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        for line in iter(self.proc.stdout.readline, ""):
            with self.lock:
                self.lines.append(line.rstrip("\n"))
            print("  mavproxy| " + line.rstrip("\n"), flush=True)

    def mark(self):
        with self.lock:
            return len(self.lines)

    def send(self, line):
        print("  mavproxy< " + line, flush=True)
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return self.mark()

    def expect(self, pattern, since, timeout):
        """First line at or after `since` matching `pattern` (regex), or None after timeout."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        while True:
            with self.lock:
                for line in self.lines[since:]:
                    mo = rx.search(line)
                    if mo:
                        return mo
            if time.monotonic() > end or self.proc.poll() is not None:
                return None
            time.sleep(0.05)

    def close(self, timeout=10):
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()  # the child this script started, by its handle
            self.proc.wait()
            return None
        finally:
            self.reader.join(timeout=2)

    def text(self, since=0):
        with self.lock:
            return "\n".join(self.lines[since:])


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--master", required=True)
    a = p.parse_args()
    c = Checks("mavproxy headless")
    tmp = tempfile.mkdtemp(prefix="holdfast-mavproxy-")
    mission = os.path.join(tmp, "mission.txt")
    with open(mission, "w") as f:
        f.write(MISSION)

    exe = os.path.join(os.path.dirname(sys.executable), "mavproxy.py")
    cmd = [sys.executable, exe, "--master=" + a.master,
           "--no-state",                 # no logs / aircraft dirs written
           "--cmd=set param_ftp 0",      # no MAVLink-FTP param download attempt (10 s timeout)
           "--default-modules=log,signing,wp,rally,fence,param,arm,mode,misc,cmdlong,battery,output"]
    t0 = time.monotonic()
    mp = Prompt(cmd, tmp, dict(os.environ))
    try:
        mo = mp.expect(r"Detected vehicle 1:1", 0, 20)
        c.check("connected", mo, "after %.1f s" % (time.monotonic() - t0))
        mo = mp.expect(r"Received (\d+) parameters", 0, 25)
        c.check("params received", mo, mo and mo.group(0))
        time.sleep(0.5)

        s = mp.send("param show CTRL*")
        mo = mp.expect(r"^\s*(?:\S+>\s*)?CTRL_MODE\s+(\S+)", s, 5)
        c.check("param show CTRL*", mo and float(mo.group(1)) == 2.0, mo and mo.group(0).strip())

        s = mp.send("param set CTRL_MODE 1")
        time.sleep(1.0)
        s2 = mp.send("param show CTRL_MODE")
        mo = mp.expect(r"^\s*(?:\S+>\s*)?CTRL_MODE\s+(\S+)", s2, 5)
        c.check("param set CTRL_MODE 1", mo and float(mo.group(1)) == 1.0,
                (mo and mo.group(0).strip()) or mp.text(s)[-300:])

        s = mp.send("wp load " + mission)
        sent = mp.expect(r"Sent all (\d+) waypoints", s, 10)
        ack = mp.expect(r"Got MISSION_ACK: TYPE_MISSION: (\w+)", s, 10)
        c.check("wp load accepted", sent and sent.group(1) == "3" and ack and ack.group(1) == "ACCEPTED",
                "%s / %s" % (sent and sent.group(0), (ack and ack.group(0)) or mp.text(s)[-400:]))

        s = mp.send("wp list")
        req = mp.expect(r"Requesting (\d+) waypoints", s, 8)
        rows = []
        if req:
            end = time.monotonic() + 8
            rx = re.compile(r"^\s*(?:\S+>\s*)?16 1 (-?[\d.]+) (-?[\d.]+) (-?[\d.]+) p1=([\d.]+)")
            while time.monotonic() < end and len(rows) < 3:
                rows = [rx.search(ln) for ln in mp.text(s).splitlines()]
                rows = [r for r in rows if r]
                time.sleep(0.1)
        shown = [(round(float(r.group(1)) * 1e7), round(float(r.group(2)) * 1e7), float(r.group(4))) for r in rows]
        c.check("wp list read back", req and req.group(1) == "3" and shown == EXPECT,
                "%s; rows as x,y*1e7: %s" % (req and req.group(0), shown))

        s = mp.send("mode GUIDED")
        ack = mp.expect(r"DO_SET_MODE: (\w+)", s, 5)
        shown = mp.expect(r"Mode GUIDED", s, 5)
        c.check("mode GUIDED", ack and ack.group(1) == "ACCEPTED" and shown,
                "%s, %s" % (ack and ack.group(0), shown and shown.group(0)))

        s = mp.send("arm throttle")
        ack = mp.expect(r"COMPONENT_ARM_DISARM: (\w+)", s, 5)
        armed = mp.expect(r"\bARMED\b", s, 5)
        c.check("arm throttle", ack and ack.group(1) == "ACCEPTED" and armed,
                "%s, %s" % (ack and ack.group(0), armed and armed.group(0)))
        time.sleep(0.5)
    finally:
        rc = mp.close()
    c.check("mavproxy exits on EOF", rc is not None, "rc %s after %.1f s" % (rc, time.monotonic() - t0))
    bad = [ln for ln in mp.text().splitlines() if "Traceback" in ln or "Exception" in ln]
    c.check("no python errors in MAVProxy", not bad, "; ".join(bad[:5]))

    # What the daemon now holds, read with pymavlink on the port MAVProxy used.
    conn = connect(a.master)
    hb = vehicle_heartbeat(conn, 10)
    if hb is None:
        c.check("daemon holds the mission in metres*1e4", False, "no heartbeat after MAVProxy left")
        c.check("daemon state after MAVProxy", False, "no heartbeat after MAVProxy left")
        return c.done()
    ts, tc = conn.target_system, conn.target_component
    count, got = download_mission(conn, ts, tc)
    held = [(m.x, m.y, m.param1) for m in got]
    frames = {m.frame for m in got}
    c.check("daemon holds the mission in metres*1e4",
            count == 3 and held == [(x, y, h) for x, y, h in EXPECT] and frames == {ml.MAV_FRAME_LOCAL_NED},
            "count %s: %s" % (count, " ".join(describe(m) for m in got)))
    r = param_read(conn, ts, tc, name="CTRL_MODE")
    hb = heartbeat_with(conn, 3, lambda m: True)
    ok = r is not None and r.param_value == 1.0 and hb is not None and hb.custom_mode == MODES["GUIDED"] \
        and hb.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED
    c.check("daemon state after MAVProxy", ok, "CTRL_MODE %r, custom_mode %s, base_mode %s" % (
        r and r.param_value, hb and hb.custom_mode, hb and hex(hb.base_mode)))
    conn.close()
    return c.done()


if __name__ == "__main__":
    sys.exit(main())
