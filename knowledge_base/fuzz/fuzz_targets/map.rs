//! Any text as a GeoJSON map: `MapData::parse` returns a map or an error naming the field,
//! never panics; what parses has at least one feature, valid WGS84 positions and finite
//! bounds, and its elevation grid (if any) interpolates within its own values or answers
//! `None` (the map's corners, centre and a point off it).
#![no_main]

use cairn_kb::{MapData, MapFeature};
use cairn_proto::LatLon;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(map) = MapData::parse("fuzz.geojson", text) else {
        return;
    };
    assert!(!map.features.is_empty());
    for f in &map.features {
        let ok = match f {
            MapFeature::Trail { line, .. }
            | MapFeature::Road { line, .. }
            | MapFeature::Waterway { line, .. }
            | MapFeature::Shoreline { line, .. }
            | MapFeature::Contour { line, .. } => {
                line.len() >= 2 && line.iter().all(LatLon::is_valid)
            }
            MapFeature::Lake { outline, .. } | MapFeature::Landcover { area: outline, .. } => {
                outline.check().is_ok()
            }
            MapFeature::Structure {
                location, outline, ..
            } => location.is_valid() && outline.as_ref().is_none_or(|o| o.check().is_ok()),
        };
        assert!(ok, "invalid geometry accepted: {f:?}");
    }
    let (s, w, n, e) = map.bounds();
    assert!(s.is_finite() && w.is_finite() && n.is_finite() && e.is_finite() && s <= n && w <= e);
    let _ = map.shorelines();
    if let Some(g) = &map.elevation {
        assert_eq!(g.elevations_m.len(), g.rows * g.cols);
        let lo = g.elevations_m.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = g
            .elevations_m
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        for p in [
            LatLon::new(g.south, g.west),
            LatLon::new(g.north, g.east),
            LatLon::new((g.south + g.north) / 2.0, (g.west + g.east) / 2.0),
            LatLon::new(s, e),
            LatLon::new(g.north + 1.0, g.west),
        ] {
            if let Some(z) = g.elevation_at(p) {
                assert!(
                    z >= lo - 1e-6 && z <= hi + 1e-6,
                    "elevation {z} at {p:?} outside the grid's {lo}..{hi}"
                );
            }
        }
    }
});
