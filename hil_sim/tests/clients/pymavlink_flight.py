#!/usr/bin/env python3
"""Fly one cairn-sim vehicle with pymavlink, as a GCS script would fly a real autopilot.

heartbeat -> read all params -> set a param -> arm -> take off to 30 m -> upload a
5-waypoint mission -> start it -> MISSION_ITEM_REACHED for each -> RTL -> land -> disarm.
Asserts ACK codes and positions; prints one JSON line with what it saw; exit 0 on success.
"""
import argparse
import json
import math
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink


def fail(msg):
    print(json.dumps({"ok": False, "error": msg}))
    sys.exit(1)


def dist_m(lat1, lon1, lat2, lon2):
    r = 6371000.0
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * r * math.asin(math.sqrt(a))


def offset(lat, lon, north, east):
    dlat = north / 6378137.0
    dlon = east / (6378137.0 * math.cos(math.radians(lat)))
    return lat + math.degrees(dlat), lon + math.degrees(dlon)


class Vehicle:
    def __init__(self, url, sysid, timescale):
        self.m = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="ardupilotmega")
        self.sysid = sysid
        self.ts = timescale  # simulated seconds per wall second
        self.pos = None
        self.armed = False
        self.reached = []
        self.statustexts = []
        self.last_gcs_hb = 0.0

    def pump(self, wall_timeout=0.05):
        msg = self.m.recv_match(blocking=True, timeout=wall_timeout)
        now = time.time()
        if now - self.last_gcs_hb > 0.5:
            self.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self.last_gcs_hb = now
        if msg is None:
            return None
        if msg.get_srcSystem() != self.sysid:
            return None
        t = msg.get_type()
        if t == "GLOBAL_POSITION_INT":
            self.pos = msg
        elif t == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS:
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self.hb = msg
        elif t == "MISSION_ITEM_REACHED":
            self.reached.append((msg.seq, self.pos.lat / 1e7 if self.pos else None, self.pos.lon / 1e7 if self.pos else None, self.pos.relative_alt / 1000 if self.pos else None))
        elif t == "STATUSTEXT":
            self.statustexts.append(msg.text)
        return msg

    def wait(self, pred, sim_seconds, what):
        deadline = time.time() + sim_seconds / self.ts + 5.0
        while time.time() < deadline:
            msg = self.pump()
            if msg is not None:
                r = pred(msg)
                if r:
                    return msg if r is True else r
        fail(f"timeout waiting for {what}")

    def command(self, cmd, params, expect=mavlink.MAV_RESULT_ACCEPTED):
        for attempt in range(3):
            self.m.mav.command_long_send(self.sysid, 1, cmd, attempt, *params)
            deadline = time.time() + 2.0
            while time.time() < deadline:
                msg = self.pump()
                if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
                    if expect is not None and msg.result != expect:
                        fail(f"command {cmd}: result {msg.result}, expected {expect}")
                    return msg.result
        fail(f"no COMMAND_ACK for {cmd}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--flavour", choices=["px4", "ardupilot"], required=True)
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--timescale", type=float, default=1.0)
    a = ap.parse_args()
    v = Vehicle(a.url, a.sysid, a.timescale)
    px4 = a.flavour == "px4"

    hb = v.wait(lambda m: m.get_type() == "HEARTBEAT" and m.type != mavlink.MAV_TYPE_GCS, 10, "heartbeat")
    want_ap = mavlink.MAV_AUTOPILOT_PX4 if px4 else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    if hb.autopilot != want_ap or hb.type != mavlink.MAV_TYPE_HEXAROTOR:
        fail(f"heartbeat autopilot {hb.autopilot} type {hb.type}")
    home = v.wait(lambda m: m.get_type() == "HOME_POSITION", 30, "HOME_POSITION")
    home_lat, home_lon, home_alt = home.latitude / 1e7, home.longitude / 1e7, home.altitude / 1000.0

    # Parameters: the whole list, indices 0..count-1 once each.
    v.m.mav.param_request_list_send(a.sysid, 1)
    params = {}
    count = [None]

    def on_param(m):
        if m.get_type() == "PARAM_VALUE":
            params[m.param_id] = (m.param_value, m.param_type)
            count[0] = m.param_count
            return len(params) >= m.param_count
        return False

    v.wait(on_param, 20, "parameter list")
    if count[0] < 30:
        fail(f"only {count[0]} parameters")
    # Set the return altitude so RTL does not climb (and check the echo).
    name, value = ("RTL_RETURN_ALT", 30.0) if px4 else ("RTL_ALT", 3000.0)
    ptype = mavlink.MAV_PARAM_TYPE_REAL32 if px4 else mavlink.MAV_PARAM_TYPE_INT32
    v.m.mav.param_set_send(a.sysid, 1, name.encode(), value, ptype)
    echo = v.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 10, "param echo")
    if abs(echo.param_value - value) > 1e-3:
        fail(f"{name} echoed {echo.param_value}")

    # Arm and take off to 30 m.
    if not px4:
        v.command(mavlink.MAV_CMD_DO_SET_MODE, [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 0, 0, 0, 0, 0])
        v.wait(lambda m: m.get_type() == "HEARTBEAT" and m.type != mavlink.MAV_TYPE_GCS and m.custom_mode == 4, 10, "GUIDED")
    # Arm only once the flight controller is ready (it refuses before: "Arm: Need Position
    # Estimate"): PX4's pre-arm bit in SYS_STATUS; ArduPilot's EKF, as STABILIZE's pre-arm
    # checks pass without a position.
    if px4:
        v.wait(lambda m: m.get_type() == "SYS_STATUS"
               and m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 60, "pre-arm checks")
    else:
        v.wait(lambda m: m.get_type() == "EKF_STATUS_REPORT" and m.flags & mavlink.EKF_POS_HORIZ_ABS
               and not m.flags & mavlink.EKF_CONST_POS_MODE, 60, "EKF position estimate")
    v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0])
    v.wait(lambda m: m.get_type() == "HEARTBEAT" and v.armed, 10, "armed heartbeat")
    takeoff_alt = home_alt + 30.0 if px4 else 30.0  # PX4: AMSL; ArduPilot: relative
    v.command(mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, float("nan"), float("nan"), float("nan"), takeoff_alt])
    v.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > 29500, 60, "30 m")
    if dist_m(v.pos.lat / 1e7, v.pos.lon / 1e7, home_lat, home_lon) > 2.0:
        fail("drifted during takeoff")

    # Five waypoints, 40 m apart.
    legs = [(40, 0), (40, 40), (0, 40), (-20, 20), (0, 10)]
    wps = [offset(home_lat, home_lon, n, e) for n, e in legs]
    items = []
    if not px4:
        items.append((home_lat, home_lon, 0.0))  # item 0 = home
    items += [(lat, lon, 30.0) for lat, lon in wps]
    v.m.mav.mission_count_send(a.sysid, 1, len(items))
    while True:
        m = v.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), 10, "mission request")
        if m.get_type() == "MISSION_ACK":
            if m.type != mavlink.MAV_MISSION_ACCEPTED:
                fail(f"mission ack {m.type}")
            break
        lat, lon, alt = items[m.seq]
        v.m.mav.mission_item_int_send(a.sysid, 1, m.seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT,
                                      0, 1, 0, 0, 0, float("nan"), int(lat * 1e7), int(lon * 1e7), alt)

    # Start: PX4 AUTO.MISSION (4/4), ArduPilot AUTO (3).
    if px4:
        v.command(mavlink.MAV_CMD_DO_SET_MODE, [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4, 0, 0, 0, 0])
    else:
        v.command(mavlink.MAV_CMD_DO_SET_MODE, [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, 0, 0, 0, 0, 0])
    first = 0 if px4 else 1
    want = list(range(first, first + 5))
    v.wait(lambda m: [r[0] for r in v.reached] == want, 200, f"MISSION_ITEM_REACHED {want}")
    for (seq, lat, lon, alt), (wlat, wlon) in zip(v.reached, wps):
        d = dist_m(lat, lon, wlat, wlon)
        if d > 3.0 or abs(alt - 30.0) > 1.5:
            fail(f"item {seq} reached {d:.1f} m from waypoint at {alt:.1f} m")

    # RTL: return at 30 m (parameter honoured), land, auto-disarm.
    v.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, [0] * 7)
    max_alt = [0.0]

    def landed(m):
        if m.get_type() == "GLOBAL_POSITION_INT":
            max_alt[0] = max(max_alt[0], m.relative_alt / 1000)
        return m.get_type() == "HEARTBEAT" and m.type != mavlink.MAV_TYPE_GCS and not v.armed

    v.wait(landed, 200, "landed and disarmed")
    if max_alt[0] > 31.0:
        fail(f"RTL climbed to {max_alt[0]:.1f} m despite {name}")
    d_home = dist_m(v.pos.lat / 1e7, v.pos.lon / 1e7, home_lat, home_lon)
    if d_home > 2.0 or v.pos.relative_alt > 300:
        fail(f"landed {d_home:.1f} m from home at {v.pos.relative_alt / 1000:.2f} m")
    print(json.dumps({"ok": True, "params": count[0], "reached": [r[0] for r in v.reached], "home_error_m": round(d_home, 2),
                      "rtl_max_alt_m": round(max_alt[0], 2), "statustexts": v.statustexts[-5:]}))


if __name__ == "__main__":
    main()
