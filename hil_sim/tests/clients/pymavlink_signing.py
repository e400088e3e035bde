#!/usr/bin/env python3
"""MAVLink 2 signing against cairn-sim with pymavlink's own implementation.

With the simulator's key: every frame pymavlink accepts from the vehicle must carry a good
signature (pymavlink rejects unsigned ones without an allow_unsigned_callback); a signed
COMMAND_LONG is answered; the same command signed again with an old timestamp (a replay) is
not, nor is it sent unsigned. Prints one JSON line; exit 0 when every check holds.
"""
import argparse
import json
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink
CMD = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL


def fail(msg, **seen):
    print(json.dumps({"ok": False, "error": msg, **seen}))
    sys.exit(1)


def command(m, sysid):
    # GLOBAL_POSITION_INT at 5 Hz: harmless, and answered with a COMMAND_ACK.
    m.mav.command_long_send(sysid, 1, CMD, 0, 33, 200000, 0, 0, 0, 0, 0)


def acked(m, sysid, wall_s):
    end = time.time() + wall_s
    while time.time() < end:
        msg = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
        if msg is not None and msg.get_srcSystem() == sysid and msg.command == CMD:
            return msg.result == mavlink.MAV_RESULT_ACCEPTED
    return None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--key-hex", required=True)
    ap.add_argument("--sysid", type=int, default=1)
    a = ap.parse_args()
    m = mavutil.mavlink_connection(a.url, source_system=255, source_component=190, dialect="ardupilotmega")
    m.setup_signing(bytes.fromhex(a.key_hex), sign_outgoing=True, link_id=7)
    s = m.mav.signing
    hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
    if hb is None:
        fail("no signed HEARTBEAT in 10 s", reject=s.reject_count, badsig=s.badsig_count)
    # A second of telemetry: every frame signed, every signature good.
    end = time.time() + 1.0
    while time.time() < end:
        m.recv_match(blocking=True, timeout=0.1)
    seen = {"goodsig": s.goodsig_count, "badsig": s.badsig_count, "unsigned_rejected": s.reject_count}
    if s.goodsig_count < 5 or s.badsig_count or s.reject_count:
        fail("the vehicle's frames are not all signed with the key", **seen)
    # Signed: answered.
    first = s.timestamp
    command(m, a.sysid)
    seen["signed_acked"] = acked(m, a.sysid, 3.0)
    # Replay: the same command signed with the first command's timestamp again.
    s.timestamp = first
    command(m, a.sysid)
    seen["replay_acked"] = acked(m, a.sysid, 1.5)
    # Unsigned: not answered either.
    s.sign_outgoing = False
    command(m, a.sysid)
    seen["unsigned_acked"] = acked(m, a.sysid, 1.5)
    s.sign_outgoing = True
    # Signed again with a fresh timestamp: still answered (the link is not broken).
    s.timestamp = max(s.timestamp, first) + 1000
    command(m, a.sysid)
    seen["signed_again_acked"] = acked(m, a.sysid, 3.0)
    ok = (
        seen["signed_acked"] is True
        and seen["replay_acked"] is None
        and seen["unsigned_acked"] is None
        and seen["signed_again_acked"] is True
    )
    print(json.dumps({"ok": ok, **seen}))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
