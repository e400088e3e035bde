//! The search map as the Global Planner needs it: trails, roads, streams, lakes, shorelines,
//! structures, contours and terrain, built from the one map reader, [`cairn_kb::MapData`]
//! (`knowledge_base/scenarios/maps/*.geojson`, the format the simulator flies over too). Land
//! cover is not needed for planning and is left out.

use cairn_kb::{EcoRegion, MapData, MapFeature, Terrain};
use cairn_proto::{GeoPolygon, LatLon};

/// A map file the planner cannot use; names the file, feature and field.
pub use cairn_kb::MapError;

/// The terrain grid: a regular lat/lon elevation grid, bilinearly interpolated.
pub type Elevation = cairn_kb::ElevationGrid;

/// A structure to visit.
#[derive(Debug, Clone, PartialEq)]
pub struct Structure {
    pub name: Option<String>,
    pub location: LatLon,
    /// A place a person can take refuge in (`kind = "shelter"`).
    pub shelter: bool,
    /// The map's `category` word, e.g. `restroom` or `ranger_station`.
    pub category: String,
}

/// The planner's map.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SearchMap {
    pub name: String,
    /// ISRID classes of the area (pick the profile's distance-ring row).
    pub eco_region: Option<EcoRegion>,
    pub terrain: Option<Terrain>,
    pub trails: Vec<Vec<LatLon>>,
    pub roads: Vec<Vec<LatLon>>,
    pub streams: Vec<Vec<LatLon>>,
    pub lakes: Vec<GeoPolygon>,
    /// The explicit shorelines, or the lakes' closed outlines when the map has none
    /// ([`MapData::shorelines`]).
    pub shorelines: Vec<Vec<LatLon>>,
    pub structures: Vec<Structure>,
    /// Contour lines with their elevations, metres AMSL.
    pub contours: Vec<(f64, Vec<LatLon>)>,
    pub elevation: Option<Elevation>,
}

impl SearchMap {
    /// Reads a map file ([`MapData::load`]).
    pub fn load(path: impl AsRef<std::path::Path>) -> Result<SearchMap, MapError> {
        MapData::load(path).map(|m| SearchMap::from_map(&m))
    }

    /// Parses and validates GeoJSON text ([`MapData::parse`]); `file` names it in errors.
    pub fn parse(file: &str, text: &str) -> Result<SearchMap, MapError> {
        MapData::parse(file, text).map(|m| SearchMap::from_map(&m))
    }

    /// The planner's view of a validated map.
    pub fn from_map(m: &MapData) -> SearchMap {
        let mut map = SearchMap {
            name: m.name.clone(),
            eco_region: Some(m.eco_region),
            terrain: Some(m.terrain),
            elevation: m.elevation.clone(),
            shorelines: m.shorelines(),
            ..SearchMap::default()
        };
        for f in &m.features {
            match f {
                MapFeature::Trail { line, .. } => map.trails.push(line.clone()),
                MapFeature::Road { line, .. } => map.roads.push(line.clone()),
                MapFeature::Waterway { line, .. } => map.streams.push(line.clone()),
                MapFeature::Lake { outline, .. } => map.lakes.push(outline.clone()),
                MapFeature::Structure {
                    name,
                    category,
                    shelter,
                    location,
                    ..
                } => map.structures.push(Structure {
                    name: name.clone(),
                    location: *location,
                    shelter: *shelter,
                    category: category.as_str().to_owned(),
                }),
                MapFeature::Contour { elevation_m, line } => {
                    map.contours.push((*elevation_m, line.clone()))
                }
                // Shorelines come resolved from `MapData::shorelines`; cover is not planned on.
                MapFeature::Shoreline { .. } | MapFeature::Landcover { .. } => {}
            }
        }
        map
    }

    /// Terrain elevation, when the map has a grid.
    pub fn elevation_at(&self, p: LatLon) -> Option<f64> {
        self.elevation.as_ref().and_then(|e| e.elevation_at(p))
    }
}
