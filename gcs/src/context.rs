//! What the GCS knows about a mission beyond the wire briefing: map facts (terrain from GIS
//! and satellite analysis, paper Sec. 2.1), the search area, airspace and people zones, and
//! the operation's waivers. The CLI reads it as one JSON file (`--briefing`).

use cairn_proto::{GeoPolygon, LatLon, MissionBriefing};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Relief of the search area.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Terrain {
    Flat,
    Hilly,
    Mountainous,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Vegetation {
    Open,
    Mixed,
    Dense,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TrailDensity {
    None,
    Some,
    Many,
}

/// A mapped feature the planner can task drones along or over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FeatureKind {
    /// A lake or pond (polygon); its outline is the shoreline.
    Water,
    /// A stream or river (line).
    Stream,
    /// A trail or path (line).
    Trail,
    Trailhead,
    Structure,
    Road,
    Ridge,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapFeature {
    pub name: String,
    pub kind: FeatureKind,
    /// Outline for areas (water, structures).
    #[serde(default)]
    pub polygon: Option<GeoPolygon>,
    /// Centre line for linear features (trails, streams, roads, ridges), or a single point.
    #[serde(default)]
    pub line: Vec<LatLon>,
}

/// Map facts that enter Eq. 1 as evidence; `None` leaves the node unobserved.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapFacts {
    pub terrain: Option<Terrain>,
    /// ISRID eco-region of the area (temperate, dry, urban), for the distance rings.
    pub eco_region: Option<cairn_kb::EcoRegion>,
    pub vegetation: Option<Vegetation>,
    pub water_nearby: Option<bool>,
    pub trails: Option<TrailDensity>,
    pub structures: Option<bool>,
    pub features: Vec<MapFeature>,
}

/// What a zone means to the regulatory and ethics advocates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ZoneKind {
    /// Controlled airspace (14 CFR 107.41): needs an ATC authorisation (LAANC).
    ControlledAirspace,
    /// No-fly geofence (TFR, protected area).
    NoFly,
    /// People on the ground: campground, picnic area, crowd (14 CFR 107.39).
    People,
    /// Moving vehicles: a road in use (14 CFR 107.39/107.145).
    Road,
    /// Private residences: bystander privacy.
    Private,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Zone {
    pub name: String,
    pub kind: ZoneKind,
    pub polygon: GeoPolygon,
    /// For controlled airspace: whether an authorisation is held.
    #[serde(default)]
    pub authorized: bool,
}

/// Waivers and equipment of the operation (FAA Part 107 subpart D).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Operations {
    /// Anti-collision lighting visible 3 statute miles (107.29): needed for night and civil
    /// twilight operations.
    pub anti_collision_lighting: bool,
    /// A 107.31 waiver (beyond visual line of sight) is held.
    pub bvlos_waiver: bool,
    /// Range from the remote pilot within which visual line of sight holds, m.
    pub vlos_range_m: f64,
    /// Operations over people are permitted (107 subpart D category, or waiver).
    pub over_people_permitted: bool,
    /// Altitude ceiling above ground, m (400 ft = 121.92 m unless waived).
    pub max_altitude_agl_m: f64,
    /// Wind above which flight is unsafe for the airframe, m/s.
    pub max_wind_m_s: f64,
}

impl Default for Operations {
    fn default() -> Self {
        Operations {
            anti_collision_lighting: true,
            bvlos_waiver: false,
            vlos_range_m: 1200.0,
            over_people_permitted: false,
            max_altitude_agl_m: 121.92,
            max_wind_m_s: 12.0,
        }
    }
}

/// Explicit facts about this subject that override the profile's typical values in Eq. 1.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SubjectFacts {
    /// `none`, `some` or `expert` (network node `experience`).
    pub experience: Option<String>,
    /// `low`, `medium` or `high` (network node `mobility`).
    pub mobility: Option<String>,
    /// `alert`, `confused` or `despondent` (network node `mental_state`).
    pub mental_state: Option<String>,
}

/// A mission as the GCS reasons about it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionContext {
    pub briefing: MissionBriefing,
    #[serde(default)]
    pub map: MapFacts,
    /// Where tasks may go; defaults to the briefing's geofence.
    #[serde(default)]
    pub mission_area: Option<GeoPolygon>,
    #[serde(default)]
    pub zones: Vec<Zone>,
    #[serde(default)]
    pub operations: Operations,
    #[serde(default)]
    pub subject_facts: SubjectFacts,
}

/// A mission context the GCS cannot rely on, naming the field (`zones[2] (north).polygon`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct ContextError {
    pub field: String,
    pub reason: String,
}

fn bad(field: impl Into<String>, reason: impl Into<String>) -> ContextError {
    ContextError {
        field: field.into(),
        reason: reason.into(),
    }
}

impl MissionContext {
    /// The polygon tasks must stay inside, if any.
    pub fn area(&self) -> Option<&GeoPolygon> {
        self.mission_area
            .as_ref()
            .or(self.briefing.geofence.as_ref())
    }

    /// Checks the parts the GCS relies on; the error names the field.
    pub fn validate(&self) -> Result<(), ContextError> {
        if let Some(a) = self.area() {
            a.check().map_err(|e| bad("mission_area", e.to_string()))?;
        }
        for (i, z) in self.zones.iter().enumerate() {
            z.polygon
                .check()
                .map_err(|e| bad(format!("zones[{i}] ({}).polygon", z.name), e.to_string()))?;
        }
        for (i, f) in self.map.features.iter().enumerate() {
            if let Some(p) = &f.polygon {
                p.check().map_err(|e| {
                    bad(
                        format!("map.features[{i}] ({}).polygon", f.name),
                        e.to_string(),
                    )
                })?;
            }
            if f.polygon.is_none() && f.line.is_empty() {
                return Err(bad(
                    format!("map.features[{i}] ({})", f.name),
                    "needs a polygon or a line",
                ));
            }
            if let Some(j) = f.line.iter().position(|p| !p.is_valid()) {
                return Err(bad(
                    format!("map.features[{i}] ({}).line[{j}]", f.name),
                    "not a valid WGS84 position",
                ));
            }
        }
        let o = &self.operations;
        if !(o.vlos_range_m.is_finite() && o.vlos_range_m > 0.0) {
            return Err(bad(
                "operations.vlos_range_m",
                format!("{} must be > 0", o.vlos_range_m),
            ));
        }
        if !(o.max_altitude_agl_m.is_finite() && o.max_altitude_agl_m > 0.0) {
            return Err(bad(
                "operations.max_altitude_agl_m",
                format!("{} must be > 0", o.max_altitude_agl_m),
            ));
        }
        if !(o.max_wind_m_s.is_finite() && o.max_wind_m_s > 0.0) {
            return Err(bad(
                "operations.max_wind_m_s",
                format!("{} must be > 0", o.max_wind_m_s),
            ));
        }
        if !self.briefing.lkp.is_valid() {
            return Err(bad("briefing.lkp", "not a valid WGS84 position"));
        }
        Ok(())
    }
}
