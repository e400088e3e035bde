//! The console's map as GeoJSON: the scenario map's own vector features (no tiles are
//! reachable in the field), plus the mission's geofence, area, zones, LKP, home and the
//! profile's ISRID distance rings around the LKP.

use cairn_proto::{GeoPolygon, LatLon};
use serde_json::{Value, json};

use super::OversightError;
use crate::context::MissionContext;
use crate::planner::{RingDistances, SearchMap};

/// What the map shows besides the mission itself.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MapLayers {
    /// The scenario's GeoJSON FeatureCollection (any `elevation_grid` feature is dropped:
    /// it is data for the planner, not something to draw).
    pub source: Option<Value>,
    /// Search rings around the LKP (25/50/75/95 % of subjects found within).
    pub rings: Option<RingDistances>,
}

fn coord(p: &LatLon) -> Value {
    json!([p.lon, p.lat])
}

fn ring_coords(pts: &[LatLon]) -> Value {
    let mut v: Vec<Value> = pts.iter().map(coord).collect();
    if let (Some(f), Some(l)) = (pts.first(), pts.last())
        && f != l
    {
        v.push(coord(f));
    }
    Value::Array(v)
}

fn polygon(p: &GeoPolygon) -> Value {
    json!({ "type": "Polygon", "coordinates": [ring_coords(&p.exterior)] })
}

fn feature(geometry: Value, props: Value) -> Value {
    json!({ "type": "Feature", "geometry": geometry, "properties": props })
}

impl MapLayers {
    /// Layers for a mission: `map_text` parsed as GeoJSON, rings from the knowledge base's
    /// profile for the briefing's subject (eco-region and terrain from the map when given).
    pub fn for_mission(
        ctx: &MissionContext,
        map_text: Option<&str>,
    ) -> Result<MapLayers, OversightError> {
        let (source, parsed) = match map_text {
            Some(t) => {
                let v: Value = serde_json::from_str(t)
                    .map_err(|e| OversightError::Map(format!("not JSON: {e}")))?;
                let m = SearchMap::parse("oversight.map", t)
                    .map_err(|e| OversightError::Map(e.to_string()))?;
                (Some(v), Some(m))
            }
            None => (None, None),
        };
        let rings = cairn_kb::KnowledgeBase::embedded().ok().and_then(|kb| {
            let p = kb.profile(&ctx.briefing.subject.profile)?.clone();
            let eco = parsed
                .as_ref()
                .and_then(|m| m.eco_region)
                .unwrap_or(cairn_kb::EcoRegion::Any);
            let terrain = parsed
                .as_ref()
                .and_then(|m| m.terrain)
                .unwrap_or(cairn_kb::Terrain::Any);
            RingDistances::from_profile(&p, eco, terrain, ctx.briefing.subject.age_years)
        });
        Ok(MapLayers { source, rings })
    }

    /// The FeatureCollection the console draws. Every feature has `properties.kind`.
    pub fn geojson(&self, ctx: &MissionContext) -> Value {
        let mut out: Vec<Value> = Vec::new();
        let mut name = Value::Null;
        if let Some(src) = &self.source {
            name = src.get("name").cloned().unwrap_or(Value::Null);
            if let Some(fs) = src.get("features").and_then(Value::as_array) {
                out.extend(
                    fs.iter()
                        .filter(|f| {
                            f.pointer("/properties/kind").and_then(Value::as_str)
                                != Some("elevation_grid")
                        })
                        .cloned(),
                );
            }
        } else {
            // No map file: the briefing's own map features.
            for f in &ctx.map.features {
                let kind = serde_json::to_value(f.kind).unwrap_or(Value::Null);
                let geom = match (&f.polygon, f.line.len()) {
                    (Some(p), _) => polygon(p),
                    (None, 1) => json!({ "type": "Point", "coordinates": coord(&f.line[0]) }),
                    (None, _) => json!({
                        "type": "LineString",
                        "coordinates": f.line.iter().map(coord).collect::<Vec<_>>()
                    }),
                };
                out.push(feature(geom, json!({ "kind": kind, "name": f.name })));
            }
        }
        let b = &ctx.briefing;
        if let Some(g) = &b.geofence {
            out.push(feature(
                polygon(g),
                json!({ "kind": "geofence", "name": "geofence" }),
            ));
        }
        if let Some(a) = &ctx.mission_area {
            out.push(feature(
                polygon(a),
                json!({ "kind": "mission_area", "name": "mission area" }),
            ));
        }
        for z in &ctx.zones {
            out.push(feature(
                polygon(&z.polygon),
                json!({ "kind": "zone", "zone": z.kind, "name": z.name, "authorized": z.authorized }),
            ));
        }
        let lkp = b.lkp.latlon();
        if let Some(r) = &self.rings {
            for (pct, radius) in [(25, r.p25_m), (50, r.p50_m), (75, r.p75_m), (95, r.p95_m)] {
                let pts: Vec<LatLon> = (0..72)
                    .map(|i| lkp.destination(f64::from(i) * 5.0, radius))
                    .collect();
                out.push(feature(
                    json!({ "type": "Polygon", "coordinates": [ring_coords(&pts)] }),
                    json!({ "kind": "ring", "name": format!("{pct} % ring"), "percent": pct, "radius_m": radius }),
                ));
            }
        }
        out.push(feature(
            json!({ "type": "Point", "coordinates": coord(&lkp) }),
            json!({ "kind": "lkp", "name": "last known point" }),
        ));
        out.push(feature(
            json!({ "type": "Point", "coordinates": coord(&b.home.latlon()) }),
            json!({ "kind": "home", "name": "home / launch" }),
        ));
        json!({ "type": "FeatureCollection", "name": name, "features": out })
    }
}
