//! The map format: a GeoJSON FeatureCollection (RFC 7946, WGS84 lon/lat) whose features carry
//! a `kind` property:
//!
//! | `kind` | geometry | properties |
//! |---|---|---|
//! | `trail` | LineString | `name`, `surface` (dirt, sand, rock, paved, boardwalk) |
//! | `road` | LineString | `name`, `surface` |
//! | `waterway` | LineString, drawn downstream | `name` |
//! | `lake` | Polygon or MultiPolygon, holes (islands) kept | `name` (ponds, reservoirs and the sea too) |
//! | `shoreline` | LineString | `name` (optional: derived from lakes when absent) |
//! | `structure`, `shelter` | Point, Polygon or MultiPolygon | `name`, `category`; a shelter is a structure a person can take refuge in |
//! | `landcover` | Polygon or MultiPolygon, holes kept | `cover` (forest, shrub, open, sand, rock), `canopy` in [0, 1]; later features override earlier ones where they overlap |
//! | `contour` | LineString | `elevation_m` |
//! | `elevation_grid` | Polygon (the grid's extent) | `rows`, `cols`, `elevations_m` (row-major, row 0 south, column 0 west) |
//!
//! The collection itself has foreign members `name`, `source`, `eco_region` and `terrain`
//! (ISRID classes, which pick the profile's distance-ring row).
//!
//! Maps are knowledge-base data (`knowledge_base/scenarios/maps/`): this is the one reader.
//! The simulator builds its world from [`MapData`], the Global Planner its `SearchMap`.

use crate::{EcoRegion, Terrain};
use cairn_proto::{GeoPolygon, LatLon};
use geojson::{FeatureCollection, GeometryValue, JsonObject, JsonValue, Position};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

/// A map file that could not be read or does not follow the format. Names the file, the
/// feature (index and name, when known) and the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct MapError {
    pub file: String,
    /// Index in `features`, when the error is in one feature.
    pub feature: Option<usize>,
    /// The feature's `name` property, when it has one.
    pub name: Option<String>,
    /// The offending field, e.g. `properties.canopy` or `geometry`.
    pub field: String,
    pub message: String,
}

impl fmt::Display for MapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: ", self.file)?;
        if let Some(i) = self.feature {
            write!(f, "features[{i}]")?;
            if let Some(n) = &self.name {
                write!(f, " ({n})")?;
            }
            write!(f, ": ")?;
        }
        write!(f, "{}: {}", self.field, self.message)
    }
}

/// Land cover class of a `landcover` polygon.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Cover {
    Forest,
    Shrub,
    Open,
    Sand,
    Rock,
}

/// What a structure is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StructureCategory {
    Parking,
    Trailhead,
    Building,
    Restroom,
    RangerStation,
    Cabin,
    PicnicShelter,
    LeanTo,
    Tower,
    Shed,
    Office,
}

impl StructureCategory {
    /// The format's word for it, e.g. `ranger_station`.
    pub fn as_str(&self) -> &'static str {
        match self {
            StructureCategory::Parking => "parking",
            StructureCategory::Trailhead => "trailhead",
            StructureCategory::Building => "building",
            StructureCategory::Restroom => "restroom",
            StructureCategory::RangerStation => "ranger_station",
            StructureCategory::Cabin => "cabin",
            StructureCategory::PicnicShelter => "picnic_shelter",
            StructureCategory::LeanTo => "lean_to",
            StructureCategory::Tower => "tower",
            StructureCategory::Shed => "shed",
            StructureCategory::Office => "office",
        }
    }
}

/// One typed map feature.
#[derive(Debug, Clone, PartialEq)]
pub enum MapFeature {
    Trail {
        name: Option<String>,
        line: Vec<LatLon>,
        surface: Option<String>,
    },
    Road {
        name: Option<String>,
        line: Vec<LatLon>,
    },
    /// A stream or river, drawn downstream.
    Waterway {
        name: Option<String>,
        line: Vec<LatLon>,
    },
    Lake {
        name: Option<String>,
        outline: GeoPolygon,
    },
    Shoreline {
        name: Option<String>,
        line: Vec<LatLon>,
    },
    Structure {
        name: Option<String>,
        category: StructureCategory,
        /// A place a person can take refuge in (`kind = "shelter"`).
        shelter: bool,
        /// The point, or the outline's vertex mean.
        location: LatLon,
        outline: Option<GeoPolygon>,
    },
    Landcover {
        name: Option<String>,
        cover: Cover,
        canopy: f64,
        area: GeoPolygon,
    },
    Contour {
        elevation_m: f64,
        line: Vec<LatLon>,
    },
}

impl MapFeature {
    /// The `kind` word of the format.
    pub fn kind(&self) -> &'static str {
        match self {
            MapFeature::Trail { .. } => "trail",
            MapFeature::Road { .. } => "road",
            MapFeature::Waterway { .. } => "waterway",
            MapFeature::Lake { .. } => "lake",
            MapFeature::Shoreline { .. } => "shoreline",
            MapFeature::Structure { shelter: true, .. } => "shelter",
            MapFeature::Structure { .. } => "structure",
            MapFeature::Landcover { .. } => "landcover",
            MapFeature::Contour { .. } => "contour",
        }
    }

    pub fn name(&self) -> Option<&str> {
        match self {
            MapFeature::Trail { name, .. }
            | MapFeature::Road { name, .. }
            | MapFeature::Waterway { name, .. }
            | MapFeature::Lake { name, .. }
            | MapFeature::Shoreline { name, .. }
            | MapFeature::Structure { name, .. }
            | MapFeature::Landcover { name, .. } => name.as_deref(),
            MapFeature::Contour { .. } => None,
        }
    }
}

/// A regular lat/lon elevation grid, bilinearly interpolated.
#[derive(Debug, Clone, PartialEq)]
pub struct ElevationGrid {
    pub south: f64,
    pub west: f64,
    pub north: f64,
    pub east: f64,
    pub rows: usize,
    pub cols: usize,
    /// Row-major, row 0 at `south`, column 0 at `west`; metres AMSL.
    pub elevations_m: Vec<f64>,
}

/// Bilinear interpolation in a row-major grid of `cols` columns (at least 2 × 2), at
/// fractional column `fx` and row `fy` inside it.
pub fn bilinear(z: &[f64], cols: usize, fx: f64, fy: f64) -> f64 {
    let rows = z.len() / cols;
    let (c0, r0) = (
        (fx.floor() as usize).min(cols - 2),
        (fy.floor() as usize).min(rows - 2),
    );
    let (tx, ty) = (fx - c0 as f64, fy - r0 as f64);
    let at = |r: usize, c: usize| z[r * cols + c];
    let south = at(r0, c0) * (1.0 - tx) + at(r0, c0 + 1) * tx;
    let north = at(r0 + 1, c0) * (1.0 - tx) + at(r0 + 1, c0 + 1) * tx;
    south * (1.0 - ty) + north * ty
}

impl ElevationGrid {
    /// Elevation at a point, `None` outside the grid.
    pub fn elevation_at(&self, p: LatLon) -> Option<f64> {
        let fy = (p.lat - self.south) / (self.north - self.south) * (self.rows - 1) as f64;
        let fx = (p.lon - self.west) / (self.east - self.west) * (self.cols - 1) as f64;
        if !(fx >= 0.0 && fy >= 0.0 && fx <= (self.cols - 1) as f64 && fy <= (self.rows - 1) as f64)
        {
            return None;
        }
        Some(bilinear(&self.elevations_m, self.cols, fx, fy))
    }

    pub fn contains(&self, p: LatLon) -> bool {
        (self.south..=self.north).contains(&p.lat) && (self.west..=self.east).contains(&p.lon)
    }
}

/// A parsed, validated map.
#[derive(Debug, Clone, PartialEq)]
pub struct MapData {
    /// File name the map was read from (for error messages and `MissionBriefing::map_ref`).
    pub file: String,
    pub name: String,
    /// Where the geometry comes from (synthetic generator, survey, OSM extract, ...).
    pub source: String,
    pub eco_region: EcoRegion,
    pub terrain: Terrain,
    pub features: Vec<MapFeature>,
    pub elevation: Option<ElevationGrid>,
}

impl MapData {
    /// Reads and parses a map file.
    pub fn load(path: impl AsRef<Path>) -> Result<MapData, MapError> {
        let path = path.as_ref();
        let file = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| path.display().to_string());
        let text = std::fs::read_to_string(path).map_err(|e| MapError {
            file: path.display().to_string(),
            feature: None,
            name: None,
            field: "file".into(),
            message: e.to_string(),
        })?;
        MapData::parse(&file, &text)
    }

    /// Parses and validates GeoJSON text; `file` names it in errors.
    pub fn parse(file: &str, text: &str) -> Result<MapData, MapError> {
        let top = |field: &str, message: String| MapError {
            file: file.to_owned(),
            feature: None,
            name: None,
            field: field.to_owned(),
            message,
        };
        let fc: FeatureCollection =
            serde_json::from_str(text).map_err(|e| top("FeatureCollection", e.to_string()))?;
        let fm = fc.foreign_members.clone().unwrap_or_default();
        let string_member = |k: &str| fm.get(k).and_then(JsonValue::as_str).map(str::to_owned);
        let name = string_member("name").ok_or_else(|| top("name", "missing map name".into()))?;
        let source = string_member("source")
            .ok_or_else(|| top("source", "say where the geometry comes from".into()))?;
        let eco_region: EcoRegion =
            serde_json::from_value(fm.get("eco_region").cloned().unwrap_or(JsonValue::Null))
                .map_err(|e| {
                    top(
                        "eco_region",
                        format!("expected temperate, dry, urban or any: {e}"),
                    )
                })?;
        let terrain: Terrain =
            serde_json::from_value(fm.get("terrain").cloned().unwrap_or(JsonValue::Null))
                .map_err(|e| top("terrain", format!("expected mountainous, flat or any: {e}")))?;

        let mut features = Vec::new();
        let mut elevation = None;
        for (i, f) in fc.features.iter().enumerate() {
            let props = f.properties.clone().unwrap_or_default();
            let fname = props
                .get("name")
                .and_then(JsonValue::as_str)
                .map(str::to_owned);
            let ctx = FeatureCtx {
                file,
                index: i,
                name: fname.clone(),
            };
            let whole = f
                .geometry
                .as_ref()
                .map(|g| &g.value)
                .ok_or_else(|| ctx.err("geometry", "missing".into()))?;
            let kind = props
                .get("kind")
                .and_then(JsonValue::as_str)
                .ok_or_else(|| ctx.err("properties.kind", "missing or not a string".into()))?;
            // A MultiPolygon area (a lake in parts, a forest split by a road) is one feature
            // per part with the same properties, as OSM multipolygons are.
            let parts: Vec<GeometryValue> = match whole {
                GeometryValue::MultiPolygon { coordinates }
                    if matches!(kind, "lake" | "landcover" | "structure" | "shelter") =>
                {
                    coordinates
                        .iter()
                        .map(|c| GeometryValue::Polygon {
                            coordinates: c.clone(),
                        })
                        .collect()
                }
                g => vec![g.clone()],
            };
            for geom in &parts {
                let fname = fname.clone();
                let feature = match kind {
                    "trail" => MapFeature::Trail {
                        name: fname,
                        line: ctx.line(geom)?,
                        surface: props
                            .get("surface")
                            .and_then(JsonValue::as_str)
                            .map(str::to_owned),
                    },
                    "road" => MapFeature::Road {
                        name: fname,
                        line: ctx.line(geom)?,
                    },
                    "waterway" => MapFeature::Waterway {
                        name: fname,
                        line: ctx.line(geom)?,
                    },
                    "shoreline" => MapFeature::Shoreline {
                        name: fname,
                        line: ctx.line(geom)?,
                    },
                    "lake" => MapFeature::Lake {
                        name: fname,
                        outline: ctx.polygon(geom)?,
                    },
                    "structure" | "shelter" => {
                        let category: StructureCategory = serde_json::from_value(
                            props.get("category").cloned().unwrap_or(JsonValue::Null),
                        )
                        .map_err(|e| ctx.err("properties.category", e.to_string()))?;
                        let (location, outline) = match geom {
                            GeometryValue::Point { coordinates } => {
                                (ctx.position(coordinates, "geometry.coordinates")?, None)
                            }
                            GeometryValue::Polygon { .. } => {
                                let poly = ctx.polygon(geom)?;
                                (vertex_mean(&poly.exterior), Some(poly))
                            }
                            other => {
                                return Err(ctx.err(
                                    "geometry",
                                    format!(
                                        "a {kind} is a Point or Polygon, not {}",
                                        other.type_name()
                                    ),
                                ));
                            }
                        };
                        MapFeature::Structure {
                            name: fname,
                            category,
                            shelter: kind == "shelter",
                            location,
                            outline,
                        }
                    }
                    "landcover" => {
                        let cover: Cover = serde_json::from_value(
                            props.get("cover").cloned().unwrap_or(JsonValue::Null),
                        )
                        .map_err(|e| {
                            ctx.err(
                                "properties.cover",
                                format!("expected forest, shrub, open, sand or rock: {e}"),
                            )
                        })?;
                        let canopy = ctx.number(&props, "canopy")?;
                        if !(0.0..=1.0).contains(&canopy) {
                            return Err(
                                ctx.err("properties.canopy", format!("{canopy} is outside [0, 1]"))
                            );
                        }
                        MapFeature::Landcover {
                            name: fname,
                            cover,
                            canopy,
                            area: ctx.polygon(geom)?,
                        }
                    }
                    "contour" => {
                        let elevation_m = ctx.number(&props, "elevation_m")?;
                        if !(-500.0..=9000.0).contains(&elevation_m) {
                            return Err(ctx.err(
                                "properties.elevation_m",
                                format!("{elevation_m} m is not a terrain elevation"),
                            ));
                        }
                        MapFeature::Contour {
                            elevation_m,
                            line: ctx.line(geom)?,
                        }
                    }
                    "elevation_grid" => {
                        if elevation.is_some() {
                            return Err(ctx.err(
                                "properties.kind",
                                "a map has at most one elevation_grid".into(),
                            ));
                        }
                        elevation = Some(ctx.grid(geom, &props)?);
                        continue;
                    }
                    other => {
                        return Err(ctx.err(
                        "properties.kind",
                        format!(
                            "unknown kind `{other}`: expected trail, road, waterway, lake, shoreline, structure, shelter, landcover, contour or elevation_grid"
                        ),
                    ));
                    }
                };
                features.push(feature);
            }
        }
        if features.is_empty() {
            return Err(top("features", "a map needs at least one feature".into()));
        }
        Ok(MapData {
            file: file.to_owned(),
            name,
            source,
            eco_region,
            terrain,
            features,
            elevation,
        })
    }

    /// Shorelines: the explicit `shoreline` features, or every lake's outline and islands when
    /// the map has none.
    pub fn shorelines(&self) -> Vec<Vec<LatLon>> {
        let explicit: Vec<Vec<LatLon>> = self
            .features
            .iter()
            .filter_map(|f| match f {
                MapFeature::Shoreline { line, .. } => Some(line.clone()),
                _ => None,
            })
            .collect();
        if !explicit.is_empty() {
            return explicit;
        }
        self.features
            .iter()
            .filter_map(|f| match f {
                // An island's shore is a shore too.
                MapFeature::Lake { outline, .. } => Some(
                    std::iter::once(&outline.exterior)
                        .chain(&outline.holes)
                        .map(|r| {
                            let mut ring = r.clone();
                            if let Some(first) = ring.first().copied() {
                                ring.push(first);
                            }
                            ring
                        })
                        .collect::<Vec<_>>(),
                ),
                _ => None,
            })
            .flatten()
            .collect()
    }

    /// Count of features of a kind (for tests and summaries).
    pub fn count(&self, kind: &str) -> usize {
        self.features.iter().filter(|f| f.kind() == kind).count()
    }

    /// The bounding box of all feature coordinates: (south, west, north, east).
    pub fn bounds(&self) -> (f64, f64, f64, f64) {
        let mut b = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        let mut add = |p: &LatLon| {
            b.0 = b.0.min(p.lat);
            b.1 = b.1.min(p.lon);
            b.2 = b.2.max(p.lat);
            b.3 = b.3.max(p.lon);
        };
        for f in &self.features {
            match f {
                MapFeature::Trail { line, .. }
                | MapFeature::Road { line, .. }
                | MapFeature::Waterway { line, .. }
                | MapFeature::Shoreline { line, .. }
                | MapFeature::Contour { line, .. } => line.iter().for_each(&mut add),
                MapFeature::Lake { outline, .. } => outline.exterior.iter().for_each(&mut add),
                MapFeature::Landcover { area, .. } => area.exterior.iter().for_each(&mut add),
                MapFeature::Structure { location, .. } => add(location),
            }
        }
        if let Some(g) = &self.elevation {
            add(&LatLon::new(g.south, g.west));
            add(&LatLon::new(g.north, g.east));
        }
        b
    }
}

fn vertex_mean(ring: &[LatLon]) -> LatLon {
    let n = ring.len().max(1) as f64;
    LatLon::new(
        ring.iter().map(|p| p.lat).sum::<f64>() / n,
        ring.iter().map(|p| p.lon).sum::<f64>() / n,
    )
}

struct FeatureCtx<'a> {
    file: &'a str,
    index: usize,
    name: Option<String>,
}

impl FeatureCtx<'_> {
    fn err(&self, field: &str, message: String) -> MapError {
        MapError {
            file: self.file.to_owned(),
            feature: Some(self.index),
            name: self.name.clone(),
            field: field.to_owned(),
            message,
        }
    }

    fn position(&self, p: &Position, field: &str) -> Result<LatLon, MapError> {
        let s = p.as_slice();
        if s.len() < 2 {
            return Err(self.err(field, "a position needs longitude and latitude".into()));
        }
        let ll = LatLon::new(s[1], s[0]);
        if !ll.is_valid() {
            return Err(self.err(
                field,
                format!("[{}, {}] is not a WGS84 lon/lat", s[0], s[1]),
            ));
        }
        Ok(ll)
    }

    fn line(&self, g: &GeometryValue) -> Result<Vec<LatLon>, MapError> {
        let GeometryValue::LineString { coordinates } = g else {
            return Err(self.err(
                "geometry",
                format!("expected a LineString, found {}", g.type_name()),
            ));
        };
        if coordinates.len() < 2 {
            return Err(self.err(
                "geometry.coordinates",
                "a line needs at least 2 positions".into(),
            ));
        }
        coordinates
            .iter()
            .enumerate()
            .map(|(j, p)| self.position(p, &format!("geometry.coordinates[{j}]")))
            .collect()
    }

    fn polygon(&self, g: &GeometryValue) -> Result<GeoPolygon, MapError> {
        let GeometryValue::Polygon { coordinates } = g else {
            return Err(self.err(
                "geometry",
                format!("expected a Polygon, found {}", g.type_name()),
            ));
        };
        let Some(outer) = coordinates.first() else {
            return Err(self.err(
                "geometry.coordinates",
                "a polygon needs an outer ring".into(),
            ));
        };
        let ring = |k: usize, r: &[Position]| -> Result<Vec<LatLon>, MapError> {
            let mut ring: Vec<LatLon> = r
                .iter()
                .enumerate()
                .map(|(j, p)| self.position(p, &format!("geometry.coordinates[{k}][{j}]")))
                .collect::<Result<_, _>>()?;
            if ring.len() >= 2 && ring.first() == ring.last() {
                ring.pop();
            }
            Ok(ring)
        };
        let exterior = ring(0, outer)?;
        let holes = coordinates
            .iter()
            .enumerate()
            .skip(1)
            .map(|(k, r)| ring(k, r))
            .collect::<Result<Vec<_>, _>>()?;
        let poly = GeoPolygon::with_holes(exterior, holes);
        poly.check()
            .map_err(|m| self.err("geometry.coordinates", m.to_string()))?;
        Ok(poly)
    }

    fn number(&self, props: &JsonObject, key: &str) -> Result<f64, MapError> {
        props
            .get(key)
            .and_then(JsonValue::as_f64)
            .filter(|v| v.is_finite())
            .ok_or_else(|| {
                self.err(
                    &format!("properties.{key}"),
                    "missing or not a number".into(),
                )
            })
    }

    fn grid(&self, g: &GeometryValue, props: &JsonObject) -> Result<ElevationGrid, MapError> {
        let poly = self.polygon(g)?;
        let lat = poly.exterior.iter().map(|p| p.lat);
        let lon = poly.exterior.iter().map(|p| p.lon);
        let (south, north) = (
            lat.clone().fold(f64::MAX, f64::min),
            lat.fold(f64::MIN, f64::max),
        );
        let (west, east) = (
            lon.clone().fold(f64::MAX, f64::min),
            lon.fold(f64::MIN, f64::max),
        );
        let rows = self.number(props, "rows")? as usize;
        let cols = self.number(props, "cols")? as usize;
        if rows < 2 || cols < 2 {
            return Err(self.err(
                "properties.rows",
                "a grid needs at least 2 rows and 2 columns".into(),
            ));
        }
        let values = props
            .get("elevations_m")
            .and_then(JsonValue::as_array)
            .ok_or_else(|| self.err("properties.elevations_m", "missing or not an array".into()))?;
        // Checked: `rows * cols` wrapping to 0 (rows = 2^63, cols = 2) accepted an empty
        // grid that `elevation_at` then indexed out of bounds (fuzz target `map`).
        let cells = rows.checked_mul(cols).ok_or_else(|| {
            self.err(
                "properties.rows",
                format!("a {rows} × {cols} grid is too large"),
            )
        })?;
        if values.len() != cells {
            return Err(self.err(
                "properties.elevations_m",
                format!("{} values, expected rows × cols = {cells}", values.len()),
            ));
        }
        let elevations_m = values
            .iter()
            .enumerate()
            .map(|(j, v)| {
                v.as_f64()
                    .filter(|z| z.is_finite() && (-500.0..=9000.0).contains(z))
                    .ok_or_else(|| {
                        self.err(
                            &format!("properties.elevations_m[{j}]"),
                            format!("{v} is not an elevation"),
                        )
                    })
            })
            .collect::<Result<Vec<f64>, _>>()?;
        Ok(ElevationGrid {
            south,
            west,
            north,
            east,
            rows,
            cols,
            elevations_m,
        })
    }
}
