#!/usr/bin/env python3
"""Writes seeds/map/: each map of scenarios/maps/ (and the OSM import of Monaco) cut down to a
few features of every kind it has (lines to 4 positions, rings to 6, holes kept, the
elevation grid subsampled to 3 x 3), so that every kind's parser is in the corpus while one
execution stays fast; the full maps are parsed by cairn-kb's own tests."""
import json
import os

here = os.path.dirname(os.path.abspath(__file__))
maps = os.path.join(here, "..", "scenarios", "maps")
out = os.path.join(here, "seeds", "map")


def ring(r, n=6):
    if len(r) <= n:
        return r
    step = max(1, len(r) // (n - 1))
    pts = r[:-1:step][: n - 1]
    return pts + [pts[0]]


def cut(geom):
    t, c = geom["type"], geom.get("coordinates")
    if t == "LineString":
        return {"type": t, "coordinates": c[:4]}
    if t == "Polygon":
        return {"type": t, "coordinates": [ring(r) for r in c[:2]]}
    if t == "MultiPolygon":
        return {"type": t, "coordinates": [[ring(r) for r in p[:2]] for p in c[:2]]}
    return geom


def grid(f):
    p = dict(f["properties"])
    rows, cols, z = p["rows"], p["cols"], p["elevations_m"]
    rs = [0, rows // 2, rows - 1]
    cs = [0, cols // 2, cols - 1]
    p["rows"], p["cols"] = 3, 3
    p["elevations_m"] = [z[r * cols + c] for r in rs for c in cs]
    return {"type": "Feature", "properties": p, "geometry": f["geometry"]}


for name in ["quarry_ponds.geojson", "rocky_lake.geojson", "wooded_hills.geojson", "osm/monaco.geojson"]:
    with open(os.path.join(maps, name)) as fh:
        fc = json.load(fh)
    per_kind = {}
    feats = []
    for f in fc["features"]:
        k = f["properties"].get("kind")
        if per_kind.get(k, 0) >= 2:
            continue
        per_kind[k] = per_kind.get(k, 0) + 1
        if k == "elevation_grid":
            feats.append(grid(f))
        else:
            feats.append({"type": "Feature", "properties": f["properties"], "geometry": cut(f["geometry"])})
    small = {k: v for k, v in fc.items() if k != "features"}
    small["features"] = feats
    base = os.path.basename(name).replace(".geojson", "")
    with open(os.path.join(out, base + ".geojson"), "w") as fh:
        json.dump(small, fh, separators=(",", ":"))
    print(base, sorted(per_kind), os.path.getsize(os.path.join(out, base + ".geojson")))
