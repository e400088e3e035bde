//! The search map as the Global Planner needs it: trails, roads, streams, lakes, shorelines,
//! structures, contours and terrain, read from the same GeoJSON map format the simulator uses
//! (`knowledge_base/scenarios/maps/*.geojson`; each feature typed by its `kind` property, see
//! `cairn_sim::world::map`). Land cover is not needed for planning and is skipped.

use cairn_kb::{EcoRegion, Terrain};
use cairn_proto::{GeoPolygon, LatLon};
use geojson::{FeatureCollection, GeometryValue, JsonValue};

/// A map file the planner cannot use; names the file, feature index and field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {location}: {field}: {message}")]
pub struct MapError {
    pub file: String,
    /// `features[i]`, or `collection`.
    pub location: String,
    pub field: String,
    pub message: String,
}

/// A structure to visit.
#[derive(Debug, Clone, PartialEq)]
pub struct Structure {
    pub name: Option<String>,
    pub location: LatLon,
    /// A place a person can take refuge in (`kind = "shelter"`).
    pub shelter: bool,
    pub category: String,
}

/// A regular lat/lon elevation grid (row 0 south, column 0 west).
#[derive(Debug, Clone, PartialEq)]
pub struct Elevation {
    pub south: f64,
    pub west: f64,
    pub north: f64,
    pub east: f64,
    pub rows: usize,
    pub cols: usize,
    pub values_m: Vec<f64>,
}

impl Elevation {
    /// Bilinear elevation, `None` off the grid.
    pub fn at(&self, p: LatLon) -> Option<f64> {
        let fy = (p.lat - self.south) / (self.north - self.south) * (self.rows - 1) as f64;
        let fx = (p.lon - self.west) / (self.east - self.west) * (self.cols - 1) as f64;
        if !(fx >= 0.0 && fy >= 0.0 && fx <= (self.cols - 1) as f64 && fy <= (self.rows - 1) as f64)
        {
            return None;
        }
        let (c0, r0) = (
            (fx as usize).min(self.cols - 2),
            (fy as usize).min(self.rows - 2),
        );
        let (tx, ty) = (fx - c0 as f64, fy - r0 as f64);
        let z = |r: usize, c: usize| self.values_m[r * self.cols + c];
        let s = z(r0, c0) * (1.0 - tx) + z(r0, c0 + 1) * tx;
        let n = z(r0 + 1, c0) * (1.0 - tx) + z(r0 + 1, c0 + 1) * tx;
        Some(s * (1.0 - ty) + n * ty)
    }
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
    /// Explicit shorelines; when empty, lake outlines are used.
    pub shorelines: Vec<Vec<LatLon>>,
    pub structures: Vec<Structure>,
    /// Contour lines with their elevations, metres AMSL.
    pub contours: Vec<(f64, Vec<LatLon>)>,
    pub elevation: Option<Elevation>,
}

impl SearchMap {
    /// Reads a map file.
    pub fn load(path: impl AsRef<std::path::Path>) -> Result<SearchMap, MapError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| MapError {
            file: file.clone(),
            location: "file".into(),
            field: "-".into(),
            message: e.to_string(),
        })?;
        SearchMap::parse(&file, &text)
    }

    /// Parses GeoJSON text.
    pub fn parse(file: &str, text: &str) -> Result<SearchMap, MapError> {
        let err = |location: String, field: &str, message: String| MapError {
            file: file.to_owned(),
            location,
            field: field.to_owned(),
            message,
        };
        let fc: FeatureCollection = serde_json::from_str(text)
            .map_err(|e| err("collection".into(), "FeatureCollection", e.to_string()))?;
        let fm = fc.foreign_members.clone().unwrap_or_default();
        let mut map = SearchMap {
            name: fm
                .get("name")
                .and_then(JsonValue::as_str)
                .unwrap_or("map")
                .to_owned(),
            eco_region: fm
                .get("eco_region")
                .and_then(|v| serde_json::from_value(v.clone()).ok()),
            terrain: fm
                .get("terrain")
                .and_then(|v| serde_json::from_value(v.clone()).ok()),
            ..SearchMap::default()
        };
        for (i, f) in fc.features.iter().enumerate() {
            let loc = || format!("features[{i}]");
            let props = f.properties.clone().unwrap_or_default();
            let kind = props
                .get("kind")
                .and_then(JsonValue::as_str)
                .ok_or_else(|| err(loc(), "properties.kind", "missing or not a string".into()))?;
            let name = props
                .get("name")
                .and_then(JsonValue::as_str)
                .map(str::to_owned);
            let geom = f
                .geometry
                .as_ref()
                .map(|g| &g.value)
                .ok_or_else(|| err(loc(), "geometry", "missing".into()))?;
            let pos = |c: &geojson::Position| -> Result<LatLon, MapError> {
                let s = c.as_slice();
                let p = LatLon::new(
                    *s.get(1).unwrap_or(&f64::NAN),
                    *s.first().unwrap_or(&f64::NAN),
                );
                if p.is_valid() {
                    Ok(p)
                } else {
                    Err(err(
                        loc(),
                        "geometry.coordinates",
                        format!("{s:?} is not a WGS84 lon/lat"),
                    ))
                }
            };
            let line = || -> Result<Vec<LatLon>, MapError> {
                match geom {
                    GeometryValue::LineString { coordinates } if coordinates.len() >= 2 => {
                        coordinates.iter().map(pos).collect()
                    }
                    other => Err(err(
                        loc(),
                        "geometry",
                        format!(
                            "expected a LineString of 2+ positions, found {}",
                            other.type_name()
                        ),
                    )),
                }
            };
            let ring = || -> Result<Vec<LatLon>, MapError> {
                match geom {
                    GeometryValue::Polygon { coordinates } if !coordinates.is_empty() => {
                        let mut r: Vec<LatLon> =
                            coordinates[0].iter().map(pos).collect::<Result<_, _>>()?;
                        if r.len() >= 2 && r.first() == r.last() {
                            r.pop();
                        }
                        if r.len() < 3 {
                            return Err(err(
                                loc(),
                                "geometry.coordinates",
                                "a polygon needs 3+ vertices".into(),
                            ));
                        }
                        Ok(r)
                    }
                    other => Err(err(
                        loc(),
                        "geometry",
                        format!("expected a Polygon, found {}", other.type_name()),
                    )),
                }
            };
            match kind {
                "trail" => map.trails.push(line()?),
                "road" => map.roads.push(line()?),
                "waterway" => map.streams.push(line()?),
                "shoreline" => map.shorelines.push(line()?),
                "lake" => map.lakes.push(GeoPolygon::new(ring()?)),
                "structure" | "shelter" => {
                    let location = match geom {
                        GeometryValue::Point { coordinates } => pos(coordinates)?,
                        _ => {
                            let r = ring()?;
                            let n = r.len() as f64;
                            LatLon::new(
                                r.iter().map(|p| p.lat).sum::<f64>() / n,
                                r.iter().map(|p| p.lon).sum::<f64>() / n,
                            )
                        }
                    };
                    map.structures.push(Structure {
                        name,
                        location,
                        shelter: kind == "shelter",
                        category: props
                            .get("category")
                            .and_then(JsonValue::as_str)
                            .unwrap_or("building")
                            .to_owned(),
                    });
                }
                "contour" => {
                    let z = props
                        .get("elevation_m")
                        .and_then(JsonValue::as_f64)
                        .ok_or_else(|| {
                            err(
                                loc(),
                                "properties.elevation_m",
                                "missing or not a number".into(),
                            )
                        })?;
                    map.contours.push((z, line()?));
                }
                "elevation_grid" => {
                    let r = ring()?;
                    let lat = r.iter().map(|p| p.lat);
                    let lon = r.iter().map(|p| p.lon);
                    let num = |k: &str| {
                        props.get(k).and_then(JsonValue::as_f64).ok_or_else(|| {
                            err(
                                loc(),
                                &format!("properties.{k}"),
                                "missing or not a number".into(),
                            )
                        })
                    };
                    let (rows, cols) = (num("rows")? as usize, num("cols")? as usize);
                    let values_m: Vec<f64> = props
                        .get("elevations_m")
                        .and_then(JsonValue::as_array)
                        .map(|a| a.iter().filter_map(JsonValue::as_f64).collect())
                        .unwrap_or_default();
                    if rows < 2 || cols < 2 || values_m.len() != rows * cols {
                        return Err(err(
                            loc(),
                            "properties.elevations_m",
                            format!("{} values for {rows} x {cols}", values_m.len()),
                        ));
                    }
                    map.elevation = Some(Elevation {
                        south: lat.clone().fold(f64::MAX, f64::min),
                        north: lat.fold(f64::MIN, f64::max),
                        west: lon.clone().fold(f64::MAX, f64::min),
                        east: lon.fold(f64::MIN, f64::max),
                        rows,
                        cols,
                        values_m,
                    });
                }
                "landcover" => {}
                other => {
                    return Err(err(
                        loc(),
                        "properties.kind",
                        format!("unknown kind `{other}`"),
                    ));
                }
            }
        }
        Ok(map)
    }

    /// Shorelines: explicit ones, else the lakes' closed outlines.
    pub fn shoreline_lines(&self) -> Vec<Vec<LatLon>> {
        if !self.shorelines.is_empty() {
            return self.shorelines.clone();
        }
        self.lakes
            .iter()
            .map(|l| {
                let mut r = l.exterior.clone();
                if let Some(f) = r.first().copied() {
                    r.push(f);
                }
                r
            })
            .collect()
    }

    /// Terrain elevation, when the map has a grid.
    pub fn elevation_at(&self, p: LatLon) -> Option<f64> {
        self.elevation.as_ref().and_then(|e| e.at(p))
    }
}
