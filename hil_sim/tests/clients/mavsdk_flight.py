#!/usr/bin/env python3
"""Fly a cairn-sim PX4 vehicle with MAVSDK (the embedded mavsdk_server from the wheel).

connect -> health (global + home position) -> arm -> takeoff -> goto_location -> upload
and run a Mission-plugin mission -> RTL -> land, while subscribed to position and battery.
Prints one JSON line; exit 0 on success.
"""
import argparse
import asyncio
import json
import math
import sys

from mavsdk import System
from mavsdk.mission import MissionItem, MissionPlan


def dist_m(lat1, lon1, lat2, lon2):
    r = 6371000.0
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * r * math.asin(math.sqrt(a))


def offset(lat, lon, north, east):
    return (lat + math.degrees(north / 6378137.0),
            lon + math.degrees(east / (6378137.0 * math.cos(math.radians(lat)))))


class Telemetry:
    def __init__(self):
        self.pos = None
        self.battery = []
        self.positions = 0


async def watch_position(drone, t):
    async for p in drone.telemetry.position():
        t.pos = p
        t.positions += 1


async def watch_battery(drone, t):
    async for b in drone.telemetry.battery():
        t.battery.append(b.remaining_percent)


async def until(pred, timeout, what):
    try:
        async with asyncio.timeout(timeout):
            while not pred():
                await asyncio.sleep(0.05)
    except TimeoutError:
        raise RuntimeError(f"timeout waiting for {what}")


async def run(a):
    drone = System(port=a.grpc_port)
    await drone.connect(system_address=a.url)
    async with asyncio.timeout(30):
        async for s in drone.core.connection_state():
            if s.is_connected:
                break
    async with asyncio.timeout(30):
        async for h in drone.telemetry.health():
            if h.is_global_position_ok and h.is_home_position_ok and h.is_armable:
                break
    async with asyncio.timeout(10):
        async for home in drone.telemetry.home():
            break
    t = Telemetry()
    tasks = [asyncio.create_task(watch_position(drone, t)), asyncio.create_task(watch_battery(drone, t))]
    await until(lambda: t.pos is not None, 10, "position")

    await drone.action.set_takeoff_altitude(30.0)
    await drone.action.set_return_to_launch_altitude(30.0)
    await drone.action.arm()
    await drone.action.takeoff()
    await until(lambda: t.pos.relative_altitude_m > 29.5, 60, "30 m")

    # goto_location: 40 m north at 30 m (AMSL altitude, as MAVSDK specifies).
    glat, glon = offset(home.latitude_deg, home.longitude_deg, 40.0, 0.0)
    await drone.action.goto_location(glat, glon, home.absolute_altitude_m + 30.0, 0.0)
    await until(lambda: dist_m(t.pos.latitude_deg, t.pos.longitude_deg, glat, glon) < 1.5, 60, "goto_location target")

    items = []
    for n, e in [(40, 40), (0, 40), (0, 0)]:
        lat, lon = offset(home.latitude_deg, home.longitude_deg, n, e)
        items.append(MissionItem(lat, lon, 30.0, 8.0, True, float("nan"), float("nan"),
                                 MissionItem.CameraAction.NONE, float("nan"), float("nan"), 2.0, float("nan"),
                                 float("nan"), MissionItem.VehicleAction.NONE))
    await drone.mission.set_return_to_launch_after_mission(False)
    await drone.mission.upload_mission(MissionPlan(items))
    downloaded = await drone.mission.download_mission()
    if len(downloaded.mission_items) != len(items):
        raise RuntimeError(f"downloaded {len(downloaded.mission_items)} items")
    await drone.mission.start_mission()
    async with asyncio.timeout(120):
        async for p in drone.mission.mission_progress():
            if p.current == p.total and p.total == len(items):
                break
    end_err = dist_m(t.pos.latitude_deg, t.pos.longitude_deg, home.latitude_deg, home.longitude_deg)

    await drone.action.return_to_launch()
    async with asyncio.timeout(120):
        async for in_air in drone.telemetry.in_air():
            if not in_air:
                break
    async with asyncio.timeout(30):
        async for armed in drone.telemetry.armed():
            if not armed:
                break
    home_err = dist_m(t.pos.latitude_deg, t.pos.longitude_deg, home.latitude_deg, home.longitude_deg)
    for task in tasks:
        task.cancel()
    if home_err > 2.0 or t.pos.relative_altitude_m > 0.5:
        raise RuntimeError(f"landed {home_err:.1f} m from home at {t.pos.relative_altitude_m:.1f} m")
    if not t.battery or not (t.battery[-1] < t.battery[0] <= 100.0):
        raise RuntimeError(f"battery telemetry did not drain: {t.battery[:1]} .. {t.battery[-1:]}")
    return {"ok": True, "positions": t.positions, "battery_first": t.battery[0], "battery_last": t.battery[-1],
            "mission_end_error_m": round(end_err, 2), "home_error_m": round(home_err, 2)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--grpc-port", type=int, default=50051)
    a = ap.parse_args()
    try:
        result = asyncio.run(run(a))
    except Exception as e:  # report any failure as JSON for the Rust driver
        print(json.dumps({"ok": False, "error": f"{type(e).__name__}: {e}"}))
        sys.exit(1)
    print(json.dumps(result))
    sys.exit(0)


if __name__ == "__main__":
    main()
