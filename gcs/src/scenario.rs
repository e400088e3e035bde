//! Clue reports for the knowledge base's scenarios: a library clue placed on a mission's map
//! at the scenario's location type, as the onboard detector would report it (stage 1).
//! Used by tests, the CLI examples and replays.

use cairn_kb::{ClueTemplate, LocationType};
use cairn_proto::{BoundingBox, ClueId, ClueReport, DroneId, GeoPoint, LatLon, MissionTime};

use crate::context::{FeatureKind, MissionContext};

fn first_feature(ctx: &MissionContext, kind: FeatureKind) -> Option<&crate::context::MapFeature> {
    ctx.map.features.iter().find(|f| f.kind == kind)
}

fn centroid(pts: &[LatLon]) -> Option<LatLon> {
    if pts.is_empty() {
        return None;
    }
    let n = pts.len() as f64;
    Some(LatLon::new(
        pts.iter().map(|p| p.lat).sum::<f64>() / n,
        pts.iter().map(|p| p.lon).sum::<f64>() / n,
    ))
}

/// A plausible position for a location type on this mission's map.
pub fn place(ctx: &MissionContext, location: LocationType) -> LatLon {
    let lkp = ctx.briefing.lkp.latlon();
    let water = first_feature(ctx, FeatureKind::Water).and_then(|f| f.polygon.as_ref());
    let line_mid = |kind| {
        first_feature(ctx, kind).and_then(|f| match f.line.len() {
            0 => None,
            1 => Some(f.line[0]),
            n => Some(LatLon::new(
                (f.line[n / 2 - 1].lat + f.line[n / 2].lat) / 2.0,
                (f.line[n / 2 - 1].lon + f.line[n / 2].lon) / 2.0,
            )),
        })
    };
    let p = match location {
        LocationType::Water => water.and_then(|w| centroid(&w.exterior)),
        LocationType::Shoreline => water.and_then(|w| {
            let (a, b) = (w.exterior.first()?, w.exterior.get(1)?);
            Some(LatLon::new((a.lat + b.lat) / 2.0, (a.lon + b.lon) / 2.0))
        }),
        LocationType::Stream => line_mid(FeatureKind::Stream),
        LocationType::Trail => line_mid(FeatureKind::Trail),
        LocationType::Trailhead | LocationType::ParkingLot => line_mid(FeatureKind::Trailhead),
        LocationType::Structure => first_feature(ctx, FeatureKind::Structure)
            .and_then(|f| centroid(f.polygon.as_ref().map_or(&f.line, |p| &p.exterior))),
        LocationType::Road => line_mid(FeatureKind::Road),
        LocationType::NearLkp => Some(lkp.destination(90.0, 40.0)),
        LocationType::Ridge => line_mid(FeatureKind::Ridge),
        _ => None,
    };
    p.unwrap_or_else(|| match location {
        LocationType::NearLkp => lkp.destination(90.0, 40.0),
        _ => lkp.destination(250.0, 350.0),
    })
}

/// The image box of clue reports made up without a camera (scenarios, evaluation cases).
pub const STAND_IN_BBOX: BoundingBox = BoundingBox {
    x: 300.0,
    y: 200.0,
    width: 60.0,
    height: 40.0,
    image_width: 1280,
    image_height: 720,
};

/// Stage 1's report of `template` found at `location` with detector confidence `c_cv`.
/// The location type and the onboard planner's detour estimate travel as attributes.
pub fn clue_report(
    ctx: &MissionContext,
    template: &ClueTemplate,
    location: LocationType,
    c_cv: f64,
    detour_minutes: Option<f64>,
    n: u64,
) -> ClueReport {
    let drone = ctx
        .briefing
        .drones
        .first()
        .cloned()
        .unwrap_or_else(|| DroneId::new("uav-1").unwrap_or_else(|_| unreachable_id()));
    let at = place(ctx, location);
    let mut attributes: std::collections::BTreeMap<String, String> =
        template.attributes().into_iter().collect();
    if let Ok(serde_json::Value::String(loc)) = serde_json::to_value(location) {
        attributes.insert("location".into(), loc);
    }
    if let Some(m) = detour_minutes {
        attributes.insert("detour_minutes".into(), format!("{m}"));
    }
    ClueReport {
        clue: ClueId::from_drone(&drone, n),
        drone,
        detected_at: MissionTime::from_millis(60_000 * n),
        label: template.label.clone(),
        bbox: STAND_IN_BBOX,
        c_cv,
        position: GeoPoint::new(at.lat, at.lon, ctx.briefing.lkp.alt_amsl_m, 0.0),
        error_radius_m: 5.0,
        description: Some(template.description.clone()),
        attributes,
        thumbnail: None,
        frames: 3,
    }
}

#[cold]
fn unreachable_id() -> DroneId {
    // "uav-1" satisfies the id rules; this cannot be reached.
    panic!("the literal drone id is valid")
}
