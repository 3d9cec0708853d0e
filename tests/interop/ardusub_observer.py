"""Watching ArduSub SITL from a spare port of its own (system 250, which ArduSub never takes
pilot input from): SIMSTATE ground truth, its estimate (LOCAL_POSITION_NED, ATTITUDE), HEARTBEAT,
RC_CHANNELS, and its SIM_WIND_* water current. Used by tests/interop/ardusub_hold.py and
scripts/ardusub_vs_poshold.py.
"""
import math

from pymavlink import mavutil

ml = mavutil.mavlink

EARTH_RADIUS_M = 6378137.0


class Observer:
    """The second ArduSub port: truth, estimate, mode; simulated time from time_boot_ms."""

    def __init__(self, url=None, conn=None):
        self.conn = conn or mavutil.mavlink_connection(url, source_system=250, source_component=191,
                                                       dialect="ardupilotmega")
        self.latest = {}
        self.boot_s = 0.0
        self.origin = None

    def pump(self):
        while True:
            m = self.conn.recv_match(blocking=False)
            if m is None:
                return
            t = m.get_type()
            if m.get_srcSystem() != 1:
                continue
            self.latest[t] = m
            if hasattr(m, "time_boot_ms"):
                self.boot_s = max(self.boot_s, m.time_boot_ms / 1000.0)
            if t == "GPS_GLOBAL_ORIGIN":
                self.origin = (m.latitude / 1e7, m.longitude / 1e7)

    def truth_ne(self):
        """SIMSTATE's position as north, east metres from the EKF origin."""
        s = self.latest.get("SIMSTATE")
        if s is None or self.origin is None:
            return None
        lat0, lon0 = self.origin
        n = math.radians(s.lat / 1e7 - lat0) * EARTH_RADIUS_M
        e = math.radians(s.lng / 1e7 - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        return n, e, s.yaw

    def interval(self, msg_id, hz):
        self.conn.mav.command_long_send(1, 1, ml.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz,
                                        0, 0, 0, 0, 0)

    def param_set(self, name, value):
        self.conn.mav.param_set_send(1, 1, name.encode(), value, ml.MAV_PARAM_TYPE_REAL32)


    def current(self, speed_mps, from_deg):
        """The water current: `speed_mps` coming from `from_deg` (SIM_WIND_T 1 puts the wind
        underwater)."""
        self.param_set("SIM_WIND_T", 1)
        self.param_set("SIM_WIND_DIR", from_deg)
        self.param_set("SIM_WIND_SPD", speed_mps)

    def armed_in(self, armed, custom_mode):
        h = self.latest.get("HEARTBEAT")
        return h is not None and bool(h.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED) == armed \
            and h.custom_mode == custom_mode
