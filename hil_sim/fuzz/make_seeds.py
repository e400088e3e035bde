#!/usr/bin/env python3
"""Writes seeds/mavlink/: MAVLink 1 and 2 frames as a GCS and a PX4/ArduPilot autopilot send
them (pymavlink, the independent implementation the simulator's tests also fly against),
framed for the fuzz target: an even first byte = a byte stream, an odd one = sys, comp, seq,
u16 message id, payload. Run with the project's venv: target/venv/bin/python make_seeds.py"""
import os
import struct

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as m2  # noqa: E402

out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "seeds", "mavlink")


class Sink:
    def write(self, b):
        pass


def link(sys=255, comp=190):
    return m2.MAVLink(Sink(), srcSystem=sys, srcComponent=comp)


def msgs():
    C = m2
    return [
        ("heartbeat", C.MAVLink_heartbeat_message(C.MAV_TYPE_GCS, C.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)),
        ("hb_px4", C.MAVLink_heartbeat_message(C.MAV_TYPE_HEXAROTOR, C.MAV_AUTOPILOT_PX4, 157, 0x040000, C.MAV_STATE_STANDBY, 3)),
        ("command_long_arm", C.MAVLink_command_long_message(1, 1, C.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)),
        ("command_long_takeoff", C.MAVLink_command_long_message(1, 1, C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, float("nan"), 0, 0, 20)),
        ("command_int_reposition", C.MAVLink_command_int_message(1, 1, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, C.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, float("nan"), 403428000, -1056836000, 40)),
        ("set_position_target", C.MAVLink_set_position_target_local_ned_message(1000, 1, 1, C.MAV_FRAME_LOCAL_NED, 0x0DF8, 10, -5, -40, 0, 0, 0, 0, 0, 0, 0, 0)),
        ("set_mode", C.MAVLink_set_mode_message(1, 1, 4)),
        ("param_request_list", C.MAVLink_param_request_list_message(1, 1)),
        ("param_set", C.MAVLink_param_set_message(1, 1, b"RTL_ALT", 1500.0, C.MAV_PARAM_TYPE_REAL32)),
        ("mission_count", C.MAVLink_mission_count_message(1, 1, 3, 0)),
        ("mission_item_int", C.MAVLink_mission_item_int_message(1, 1, 0, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, C.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 2, 0, float("nan"), 403428000, -1056836000, 40, 0)),
        ("request_message", C.MAVLink_command_long_message(1, 1, C.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)),
        ("global_position_int", C.MAVLink_global_position_int_message(1234, 403428000, -1056836000, 2940000, 40000, 100, -50, 0, 9000)),
        ("sys_status", C.MAVLink_sys_status_message(0, 0, 0, 500, 22800, 1200, 87, 0, 0, 0, 0, 0, 0)),
        ("battery_status", C.MAVLink_battery_status_message(0, 1, 1, 2500, [3900] * 6 + [65535] * 4, 1200, -1, -1, 87)),
        ("gps_raw_int", C.MAVLink_gps_raw_int_message(10**6, 3, 403428000, -1056836000, 2940000, 90, 110, 0, 0, 12)),
        ("home_position", C.MAVLink_home_position_message(403428000, -1056836000, 2900000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)),
        ("command_ack", C.MAVLink_command_ack_message(C.MAV_CMD_NAV_TAKEOFF, C.MAV_RESULT_ACCEPTED)),
        ("statustext", C.MAVLink_statustext_message(C.MAV_SEVERITY_WARNING, b"Failsafe: link lost")),
        ("system_time", C.MAVLink_system_time_message(1_700_000_000_000_000, 123456)),
        ("timesync", C.MAVLink_timesync_message(0, 123456789)),
    ]


def main():
    os.makedirs(out, exist_ok=True)
    stream = b""
    for i, (name, msg) in enumerate(msgs()):
        v2 = msg.pack(link())
        v1 = None
        try:
            v1 = msg.pack(link(), force_mavlink1=True)
        except Exception:
            pass
        stream += v2
        with open(os.path.join(out, f"{name}.v2"), "wb") as f:
            f.write(b"\x00" + v2)
        if v1 is not None and len(v1) > 0 and v1[0] == 0xFE and msg.get_msgId() < 256:
            with open(os.path.join(out, f"{name}.v1"), "wb") as f:
                f.write(b"\x02" + v1)
        # The payload behind the CRC, for the well-framed mode.
        payload = v2[10:-2]
        with open(os.path.join(out, f"{name}.payload"), "wb") as f:
            f.write(b"\x01" + struct.pack("<BBBH", 1, 1, i, msg.get_msgId()) + payload)
    # A stream: garbage, every frame, a frame split by noise, a bad CRC.
    bad = bytearray(msgs()[0][1].pack(link()))
    bad[-1] ^= 0xFF
    with open(os.path.join(out, "stream_mixed"), "wb") as f:
        f.write(b"\x0e" + b"\x00\x13\xfd" + stream[:200] + bytes(bad) + stream[200:])


main()
