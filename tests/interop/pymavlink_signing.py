"""MAVLink 2 signing against the daemon (run by tests/signing.rs).

usage: pymavlink_signing.py PORT KEY_HEX NEW_KEY_HEX

The daemon runs with `--gcs udpin:127.0.0.1:PORT --signing-key` (KEY_HEX). Four clients:
  A  signed with the key (system 200, link id 1)           -> everything works
  B  unsigned (system 201)                                  -> commands ignored
  C  signed with a wrong key (system 202, link id 2)        -> commands ignored
  R  a raw socket replaying a captured signed frame of A    -> ignored
then A rotates the key with SETUP_SIGNING; the old key (client D) is refused after it.
"""
import socket
import sys
import time

from hfclient import Checks, MODES, command, heartbeat_with, info, ml, mavutil, param_set, wait

PORT = int(sys.argv[1])
KEY = bytes.fromhex(sys.argv[2])
NEW_KEY = bytes.fromhex(sys.argv[3])
URL = "udpout:127.0.0.1:%d" % PORT
ARM = ml.MAV_CMD_COMPONENT_ARM_DISARM
ACCEPTED = ml.MAV_RESULT_ACCEPTED

c = Checks("pymavlink signing")


def client(system, key=None, link_id=0):
    m = mavutil.mavlink_connection(URL, source_system=system, source_component=190, dialect="common")
    if key is not None:
        m.setup_signing(key, sign_outgoing=True, link_id=link_id)
    # udpin: the daemon learns a peer from its first datagram.
    m.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    return m


def armed(m):
    return bool(m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED)


def arm_state(conn, timeout=3.0):
    hb = heartbeat_with(conn, timeout, lambda m: True)
    return None if hb is None else armed(hb)


def no_ack(conn, cmd, timeout=2.0):
    return wait(conn, "COMMAND_ACK", timeout, lambda m: m.command == cmd) is None


def beat(conn, n=1):
    for _ in range(n):
        conn.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)


# --- A: a signed client -------------------------------------------------------------------
a = client(200, KEY, link_id=1)
hb = a.wait_heartbeat(timeout=15)
c.check("signed client hears the daemon", hb is not None and hb.get_srcSystem() == 1,
        "heartbeat %s" % hb)
c.check("the daemon's frames are signed with the key",
        hb is not None and getattr(hb, "_signed", False) and a.mav.signing.goodsig_count > 0
        and a.mav.signing.badsig_count == 0,
        "signed=%s good=%d bad=%d unsigned-rejected=%d" % (
            getattr(hb, "_signed", None), a.mav.signing.goodsig_count,
            a.mav.signing.badsig_count, getattr(a.mav.signing, "reject_count", -1)))
ack = command(a, 1, 1, ARM, 1)
c.check("signed arm accepted", ack is not None and ack.result == ACCEPTED, "ack %s" % ack)
c.check("armed", arm_state(a) is True)
a.mav.command_long_send(1, 1, ml.MAV_CMD_DO_SET_MODE, 0, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                        MODES["GUIDED"], 0, 0, 0, 0, 0)
ack = wait(a, "COMMAND_ACK", 5, lambda m: m.command == ml.MAV_CMD_DO_SET_MODE)
hb = heartbeat_with(a, 3, lambda m: m.custom_mode == MODES["GUIDED"])
c.check("signed set mode GUIDED", ack is not None and ack.result == ACCEPTED and hb is not None,
        "ack %s" % ack)
pv = param_set(a, 1, 1, "CTRL_MODE", 1.0)
c.check("signed PARAM_SET", pv is not None and pv.param_value == 1.0, "%s" % pv)

# --- B: unsigned ----------------------------------------------------------------------------
b = client(201)
hb = b.wait_heartbeat(timeout=5)
c.check("unsigned client still hears (signed) telemetry", hb is not None)
b.mav.command_long_send(1, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0)
c.check("unsigned disarm: no COMMAND_ACK", no_ack(b, ARM))
c.check("unsigned disarm: still armed", arm_state(a) is True)
b.mav.param_set_send(1, 1, b"CTRL_MODE", 0.0, ml.MAV_PARAM_TYPE_REAL32)
c.check("unsigned PARAM_SET: no PARAM_VALUE", wait(b, "PARAM_VALUE", 2.0) is None)
b.mav.radio_status_send(200, 190, 100, 90, 50, 0, 0)  # allow-listed: passes, no effect

# --- C: wrong key ---------------------------------------------------------------------------
wrong = bytes(x ^ 0x5A for x in KEY)
cc = client(202, wrong, link_id=2)
time.sleep(0.3)
cc.mav.command_long_send(1, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0)
c.check("wrong-key disarm: no COMMAND_ACK", no_ack(cc, ARM))
c.check("wrong-key disarm: still armed", arm_state(a) is True)

# --- R: replay of a captured signed frame ---------------------------------------------------
disarm = a.mav.command_long_encode(1, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0)
captured = disarm.pack(a.mav)  # signed with the key, A's timestamp
a.write(captured)
ack = wait(a, "COMMAND_ACK", 5, lambda m: m.command == ARM)
c.check("captured signed disarm accepted once", ack is not None and ack.result == ACCEPTED,
        "ack %s" % ack)
c.check("disarmed", heartbeat_with(a, 3, lambda m: not armed(m)) is not None)
ack = command(a, 1, 1, ARM, 1)
c.check("re-armed", ack is not None and ack.result == ACCEPTED
        and heartbeat_with(a, 3, armed) is not None)
raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
raw.bind(("127.0.0.1", 0))
raw.settimeout(0.2)
for _ in range(3):
    raw.sendto(captured, ("127.0.0.1", PORT))
replay_acked = False
end = time.monotonic() + 2.0
while time.monotonic() < end:
    try:
        data, _ = raw.recvfrom(65536)
    except socket.timeout:
        continue
    if len(data) > 10 and data[0] == 0xFD and data[7] == 77:  # COMMAND_ACK
        replay_acked = True
c.check("replayed disarm from another socket: no COMMAND_ACK", not replay_acked)
a.write(captured)
c.check("replayed disarm from the client's own socket: no COMMAND_ACK", no_ack(a, ARM))
c.check("replays: still armed", arm_state(a) is True)

# --- counters -------------------------------------------------------------------------------
ss = wait(a, "SYS_STATUS", 5, lambda m: m.errors_comm >= 6)
c.check("SYS_STATUS errors_comm counts the refusals", ss is not None,
        "errors_comm %s" % (ss.errors_comm if ss else None))
st = wait(a, "STATUSTEXT", 8, lambda m: m.text.startswith("Signing: refused"))
c.check("STATUSTEXT reports the refusals", st is not None, "%s" % (st.text if st else None))
if ss is not None:
    info("errors_comm", ss.errors_comm)

# --- SETUP_SIGNING rotation -----------------------------------------------------------------
ts = a.mav.signing.timestamp + 1
a.mav.setup_signing_send(1, 1, list(NEW_KEY), ts)
time.sleep(0.3)
a.setup_signing(NEW_KEY, sign_outgoing=True, link_id=1, initial_timestamp=a.mav.signing.timestamp + 1)
st = wait(a, "STATUSTEXT", 5, lambda m: m.text.startswith("Signing: key rotated"))
c.check("SETUP_SIGNING: rotation reported (signed with the new key)", st is not None,
        "%s" % (st.text if st else None))
ack = command(a, 1, 1, ml.MAV_CMD_DO_SET_MODE, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
              MODES["POSHOLD"])
c.check("new key: command accepted", ack is not None and ack.result == ACCEPTED, "ack %s" % ack)
d = client(203, KEY, link_id=3)
time.sleep(0.3)
d.mav.command_long_send(1, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0)
c.check("old key after rotation: no COMMAND_ACK", no_ack(d, ARM))
c.check("old key after rotation: still armed", arm_state(a) is True)
# pymavlink drops frames whose signature fails, so a signed heartbeat now proves the new key.
hb = heartbeat_with(a, 3, lambda m: getattr(m, "_signed", False))
c.check("the daemon's frames verify under the new key", hb is not None,
        "good=%d bad=%d" % (a.mav.signing.goodsig_count, a.mav.signing.badsig_count))
ack = command(a, 1, 1, ARM, 0)
c.check("new key: disarm accepted", ack is not None and ack.result == ACCEPTED, "ack %s" % ack)

sys.exit(c.done())
