//! OpenStreetMap import: an `.osm.pbf` (or `.osm` XML) extract and a bbox → a CAIRN map in
//! the format of [`crate::map`] (`cairn-kb import-osm`).
//!
//! Read the file ([`OsmData::read`], or build an [`OsmData`] element by element), then
//! [`convert`] it; [`import_file`] does both and reads the DEM.
//!
//! # Tags → map features
//!
//! One class per element, tried in this order:
//!
//! | OSM tags | map feature |
//! |---|---|
//! | `natural=coastline` (ways) | `shoreline` lines, and the sea closed against the bbox (land is left of the coastline's direction) → a `lake` named "sea"; every lake's rings are then also written as shorelines, since explicit shorelines replace the lakes' outlines |
//! | `natural=water`, `water=*`, `landuse=reservoir\|basin`, `waterway=riverbank` (closed ways, multipolygons) | `lake`, islands kept as holes |
//! | `waterway=river\|stream\|canal\|drain\|ditch` | `waterway` |
//! | `highway=path\|footway\|track\|bridleway\|steps\|cycleway` | `trail` with `surface` |
//! | `highway=motorway…residential\|living_street\|service\|pedestrian\|road\|busway` (and `_link`s) | `road` with `surface` |
//! | `amenity=shelter` | `shelter` `lean_to` (`shelter_type=picnic_shelter\|gazebo\|pavilion`: `picnic_shelter`; `basic_hut`: `cabin`) |
//! | `building=hut\|cabin`, `tourism=alpine_hut\|wilderness_hut` | `shelter` `cabin` |
//! | `leisure=pavilion`, `building=pavilion` | `shelter` `picnic_shelter` |
//! | `amenity=toilets` | `shelter` `restroom` (as the synthetic maps count them) |
//! | `amenity=ranger_station`, `amenity=parking` | `structure` `ranger_station`, `parking` |
//! | `tourism=information`, `highway=trailhead` | `structure` `trailhead` (`information=office\|visitor_centre`: `office`) |
//! | `man_made=tower` | `structure` `tower` |
//! | `building=shed\|barn` / `office` / any other `building=*` | `shelter` `shed` / `structure` `office` / `structure` `building` |
//! | `landuse=forest`, `natural=wood` | `landcover` `forest`, canopy 0.7 |
//! | `natural=scrub\|heath` | `landcover` `shrub`, canopy 0.3 |
//! | `landuse=grass\|meadow\|farmland`, `leisure=park\|pitch`, `natural=grassland` | `landcover` `open`, canopy 0.05 |
//! | `natural=sand\|beach` | `landcover` `sand`, canopy 0 |
//! | `natural=bare_rock\|scree\|cliff` (areas) | `landcover` `rock`, canopy 0 |
//!
//! Canopy is the share of the ground hidden from a camera overhead (the simulator's detection
//! falls with it). OSM says what grows, not how dense it is, so one value per class: 0.7 for
//! forest, a closed temperate canopy and the middle of the synthetic maps' 0.6-0.85; 0.3 for
//! scrub and heath, low woody cover that hides a sitting or lying person part of the time
//! (synthetic maps: 0.15-0.3); 0.05 for grass, fields and parks; 0 for sand and rock.
//! Land cover is written largest first, so smaller patches inside override (the format's rule).
//!
//! Surfaces map to the format's words (`asphalt`, `concrete`, `paving_stones`… → `paved`;
//! `dirt`, `ground`, `gravel`, `compacted`… → `dirt`; `sand`; `rock`; `wood` → `boardwalk`);
//! other values are kept as OSM writes them.
//!
//! # Geometry
//!
//! Multipolygon relations (`type=multipolygon`) are assembled from their member ways, joined
//! end to end into rings (role `inner` → holes, any other → outer); a relation's outer way with
//! the same class is not written again. Areas are the union of the outer rings less the inner
//! ones, clipped to the bbox and closed along it (`geo` BooleanOps); a multipolygon becomes one
//! Polygon feature per part, holes kept as interior rings (buildings keep their outline only).
//! Lines are clipped to the bbox (a line leaving and coming back gives two features).
//! Degenerate geometry (a ring with < 3 distinct points, a line with < 2) is dropped and
//! counted, as are open areas and ways whose nodes are missing from the extract.
//!
//! # Elevation and terrain
//!
//! With `--dem FILE.hgt` (SRTM, 1″ or 3″) the tile is sampled bilinearly onto an
//! `elevation_grid` over the bbox at about the tile's spacing (at most 101 × 101). The map's
//! ISRID `terrain` is `mountainous` when the grid's relief (highest − lowest) is at least
//! [`MOUNTAINOUS_RELIEF_M`] = 300 m, the GCS's own boundary between hilly and mountainous
//! relief; `flat` otherwise, and `flat` without a DEM (OSM has no relief; pass `--terrain` to
//! say otherwise).

mod data;
mod dem;
mod geometry;
mod tags;

pub use data::{Member, MemberType, OsmData, Relation, TaggedNode, Tags, Way, tags};
pub use dem::Hgt;
pub use tags::{CANOPY_BARE, CANOPY_FOREST, CANOPY_OPEN, CANOPY_SHRUB, Class, classify};

use crate::map::Cover;
use crate::{EcoRegion, Terrain};
use geo::{Area, BoundingRect, Coord, LineString, MultiPolygon, Polygon, Rect};
use serde_json::{Map, Value, json};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};

/// Relief (m) from which a map's terrain is `mountainous`.
pub const MOUNTAINOUS_RELIEF_M: f64 = 300.0;

/// Why an import failed; each names the file or the argument and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OsmError {
    #[error("{}: cannot read: {message}", path.display())]
    Io { path: PathBuf, message: String },
    #[error("{}: not a readable OSM PBF file: {message}", path.display())]
    Pbf { path: PathBuf, message: String },
    #[error("{}: line {line}: not readable OSM XML: {message}", path.display())]
    Xml {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{}: unknown file type: expected .osm.pbf (or .pbf) or .osm (XML)", path.display())]
    Format { path: PathBuf },
    #[error("--bbox `{text}`: {message} (expected S,W,N,E in degrees, e.g. 43.72,7.41,43.73,7.43)")]
    Bbox { text: String, message: String },
    #[error("{} (DEM): {message}", path.display())]
    Dem { path: PathBuf, message: String },
    #[error(
        "nothing to map inside bbox {bbox}: no trail, road, water, structure or land cover there"
    )]
    Empty { bbox: String },
}

/// The import area: south, west, north, east in degrees (WGS84).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bbox {
    pub south: f64,
    pub west: f64,
    pub north: f64,
    pub east: f64,
}

impl fmt::Display for Bbox {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{},{},{},{}",
            self.south, self.west, self.north, self.east
        )
    }
}

/// Why four numbers are not a bbox ([`Bbox::new`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BboxError {
    #[error("{side} {value} is not a latitude (-90..90)")]
    Latitude { side: &'static str, value: f64 },
    #[error("{side} {value} is not a longitude (-180..180)")]
    Longitude { side: &'static str, value: f64 },
    #[error("south {south} must be below north {north}")]
    SouthNorth { south: f64, north: f64 },
    #[error(
        "west {west} must be less than east {east} (a bbox across the antimeridian is not supported)"
    )]
    WestEast { west: f64, east: f64 },
}

impl Bbox {
    /// Parses `S,W,N,E`.
    pub fn parse(text: &str) -> Result<Bbox, OsmError> {
        let bad = |message: String| OsmError::Bbox {
            text: text.to_owned(),
            message,
        };
        let parts: Vec<&str> = text.split(',').map(str::trim).collect();
        if parts.len() != 4 {
            return Err(bad(format!("{} numbers, need 4", parts.len())));
        }
        let names = ["south", "west", "north", "east"];
        let mut v = [0.0; 4];
        for (i, p) in parts.iter().enumerate() {
            v[i] = p
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| bad(format!("{} `{p}` is not a number", names[i])))?;
        }
        Bbox::new(v[0], v[1], v[2], v[3]).map_err(|e| bad(e.to_string()))
    }

    /// Checks the ranges and order.
    pub fn new(south: f64, west: f64, north: f64, east: f64) -> Result<Bbox, BboxError> {
        for (side, value) in [("south", south), ("north", north)] {
            if !(-90.0..=90.0).contains(&value) {
                return Err(BboxError::Latitude { side, value });
            }
        }
        for (side, value) in [("west", west), ("east", east)] {
            if !(-180.0..=180.0).contains(&value) {
                return Err(BboxError::Longitude { side, value });
            }
        }
        if south >= north {
            return Err(BboxError::SouthNorth { south, north });
        }
        if west >= east {
            return Err(BboxError::WestEast { west, east });
        }
        Ok(Bbox {
            south,
            west,
            north,
            east,
        })
    }

    pub fn rect(&self) -> Rect<f64> {
        Rect::new(
            Coord {
                x: self.west,
                y: self.south,
            },
            Coord {
                x: self.east,
                y: self.north,
            },
        )
    }

    pub fn polygon(&self) -> Polygon<f64> {
        self.rect().to_polygon()
    }

    pub fn contains(&self, lat: f64, lon: f64) -> bool {
        (self.south..=self.north).contains(&lat) && (self.west..=self.east).contains(&lon)
    }

    fn contains_rect(&self, r: &Rect<f64>) -> bool {
        self.contains(r.min().y, r.min().x) && self.contains(r.max().y, r.max().x)
    }

    /// Area in km² (spherical Earth).
    pub fn area_km2(&self) -> f64 {
        let k = 111.195;
        (self.north - self.south)
            * k
            * (self.east - self.west)
            * k
            * ((self.north + self.south) / 2.0).to_radians().cos()
    }

    /// Position of a boundary point counter-clockwise from the south-west corner, in degrees
    /// of perimeter; `None` off the boundary.
    fn boundary_param(&self, c: Coord<f64>, eps: f64) -> Option<f64> {
        let (w, h) = (self.east - self.west, self.north - self.south);
        let near = |a: f64, b: f64| (a - b).abs() <= eps;
        if near(c.y, self.south) {
            Some(c.x - self.west)
        } else if near(c.x, self.east) {
            Some(w + c.y - self.south)
        } else if near(c.y, self.north) {
            Some(w + h + self.east - c.x)
        } else if near(c.x, self.west) {
            Some(2.0 * w + h + self.north - c.y)
        } else {
            None
        }
    }

    /// Corners with their boundary position: SW, SE, NE, NW.
    fn corners_ccw(&self) -> [(f64, Coord<f64>); 4] {
        let (w, h) = (self.east - self.west, self.north - self.south);
        let c = |x, y| Coord { x, y };
        [
            (0.0, c(self.west, self.south)),
            (w, c(self.east, self.south)),
            (w + h, c(self.east, self.north)),
            (2.0 * w + h, c(self.west, self.north)),
        ]
    }
}

/// What to import and how to describe the map.
#[derive(Debug, Clone)]
pub struct ImportOptions {
    pub bbox: Bbox,
    /// The map's name (default: the input file's stem).
    pub name: Option<String>,
    pub eco_region: EcoRegion,
    /// Overrides the terrain derived from the DEM.
    pub terrain: Option<Terrain>,
    /// An SRTM `.hgt` tile covering the bbox.
    pub dem: Option<PathBuf>,
}

impl ImportOptions {
    pub fn new(bbox: Bbox) -> ImportOptions {
        ImportOptions {
            bbox,
            name: None,
            eco_region: EcoRegion::Temperate,
            terrain: None,
            dem: None,
        }
    }
}

/// Kept and dropped counts of one kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Tally {
    /// Features written.
    pub kept: usize,
    /// OSM elements or pieces dropped (degenerate, open area, missing nodes).
    pub dropped: usize,
    /// Features that were cut by the bbox.
    pub clipped: usize,
}

/// An imported map: the GeoJSON FeatureCollection and what was kept.
#[derive(Debug, Clone)]
pub struct Import {
    pub geojson: Value,
    /// Per `kind`.
    pub counts: BTreeMap<&'static str, Tally>,
    /// Things worth telling the user (no sea drawn and why, terrain source, ...).
    pub notes: Vec<String>,
    pub terrain: Terrain,
}

impl Import {
    /// The map as JSON text (what `MapData::parse` reads).
    pub fn to_json(&self) -> String {
        serde_json::to_string(&self.geojson).expect("a JSON value serialises")
    }

    /// One line per kind: `trail: 120 kept (8 clipped), 2 dropped`.
    pub fn summary(&self) -> Vec<String> {
        self.counts
            .iter()
            .map(|(kind, t)| {
                format!(
                    "{kind}: {} kept ({} clipped to the bbox), {} dropped",
                    t.kept, t.clipped, t.dropped
                )
            })
            .collect()
    }

    pub fn write(&self, path: &Path) -> Result<(), OsmError> {
        std::fs::write(path, self.to_json()).map_err(|e| OsmError::Io {
            path: path.to_owned(),
            message: format!("cannot write: {e}"),
        })
    }
}

/// Reads `input` (and the DEM) and converts it; `source` in the map names the file's name.
pub fn import_file(input: &Path, opts: &ImportOptions) -> Result<Import, OsmError> {
    let dem = match &opts.dem {
        Some(p) => {
            let hgt = Hgt::read(p)?;
            Some(hgt.grid(&opts.bbox, p)?)
        }
        None => None,
    };
    let data = OsmData::read(input)?;
    let file = input
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| input.display().to_string());
    let mut opts = opts.clone();
    if opts.name.is_none() {
        opts.name = Some(file.split('.').next().unwrap_or(&file).to_owned());
    }
    convert(&data, &opts, &file, dem)
}

/// A feature before it is written.
struct Out {
    kind: &'static str,
    props: Map<String, Value>,
    geometry: Value,
    /// For land cover order.
    area: f64,
}

fn round7(x: f64) -> f64 {
    (x * 1e7).round() / 1e7
}

fn coords_json(ls: &LineString<f64>) -> Value {
    Value::Array(
        ls.0.iter()
            .map(|c| json!([round7(c.x), round7(c.y)]))
            .collect(),
    )
}

/// Rounds and removes repeated points, so what is counted is what is written.
fn tidy(ls: &LineString<f64>) -> LineString<f64> {
    let mut v: Vec<Coord<f64>> =
        ls.0.iter()
            .map(|c| Coord {
                x: round7(c.x),
                y: round7(c.y),
            })
            .collect();
    v.dedup();
    LineString::new(v)
}

struct Builder<'a> {
    bbox: Bbox,
    positions: &'a HashMap<i64, (f64, f64)>,
    counts: BTreeMap<&'static str, Tally>,
    out: Vec<Out>,
    /// Water rings kept, to write as shorelines when there is a coastline.
    water_rings: Vec<LineString<f64>>,
}

impl Builder<'_> {
    fn tally(&mut self, kind: &'static str) -> &mut Tally {
        self.counts.entry(kind).or_default()
    }

    /// Node ids → coordinates; `None` when a node is missing.
    fn line_of(&self, refs: &[i64]) -> Option<LineString<f64>> {
        refs.iter()
            .map(|r| {
                self.positions
                    .get(r)
                    .map(|&(lat, lon)| Coord { x: lon, y: lat })
            })
            .collect::<Option<Vec<_>>>()
            .map(LineString::new)
    }

    fn add_line(&mut self, kind: &'static str, line: LineString<f64>, props: Map<String, Value>) {
        let inside = line
            .bounding_rect()
            .is_some_and(|r| self.bbox.contains_rect(&r));
        let pieces = geometry::clip_line(&self.bbox, line);
        for piece in pieces {
            let piece = tidy(&piece);
            if geometry::distinct_points(&piece.0) < 2 || piece.0.len() < 2 {
                self.tally(kind).dropped += 1;
                continue;
            }
            let t = self.tally(kind);
            t.kept += 1;
            if !inside {
                t.clipped += 1;
            }
            self.out.push(Out {
                kind,
                props: props.clone(),
                geometry: json!({"type": "LineString", "coordinates": coords_json(&piece)}),
                area: 0.0,
            });
        }
    }

    /// Writes each part of an area (clipped) as a Polygon feature; `holes` false keeps the
    /// outline only.
    fn add_area(
        &mut self,
        kind: &'static str,
        area: MultiPolygon<f64>,
        props: Map<String, Value>,
        holes: bool,
    ) {
        let inside = area
            .bounding_rect()
            .is_some_and(|r| self.bbox.contains_rect(&r));
        let clipped = geometry::clip_area(&self.bbox, area);
        if clipped.0.is_empty() {
            return;
        }
        for poly in clipped {
            let ext = tidy(&close(poly.exterior().clone()));
            if geometry::distinct_points(&ext.0) < 3 {
                self.tally(kind).dropped += 1;
                continue;
            }
            let mut rings = vec![coords_json(&ext)];
            let mut kept_rings = vec![ext.clone()];
            if holes {
                for hole in poly.interiors() {
                    let h = tidy(&close(hole.clone()));
                    if geometry::distinct_points(&h.0) >= 3 {
                        rings.push(coords_json(&h));
                        kept_rings.push(h);
                    }
                }
            }
            let t = self.tally(kind);
            t.kept += 1;
            if !inside {
                t.clipped += 1;
            }
            if kind == "lake" {
                self.water_rings.extend(kept_rings);
            }
            self.out.push(Out {
                kind,
                props: props.clone(),
                geometry: json!({"type": "Polygon", "coordinates": rings}),
                area: poly.unsigned_area(),
            });
        }
    }
}

fn close(mut ls: LineString<f64>) -> LineString<f64> {
    ls.close();
    ls
}

/// The `kind` and properties of a class.
fn kind_props(class: &Class, tags: &Tags) -> (&'static str, Map<String, Value>) {
    let mut p = Map::new();
    if let Some(n) = tags.get("name") {
        p.insert("name".into(), json!(n));
    }
    let kind = match class {
        Class::Trail { surface } | Class::Road { surface } => {
            if let Some(s) = surface {
                p.insert("surface".into(), json!(s));
            }
            if matches!(class, Class::Trail { .. }) {
                "trail"
            } else {
                "road"
            }
        }
        Class::Waterway => "waterway",
        Class::Water => "lake",
        Class::Coastline => "shoreline",
        Class::Structure { category, shelter } => {
            p.insert("category".into(), json!(category.as_str()));
            if *shelter { "shelter" } else { "structure" }
        }
        Class::Landcover { cover, canopy } => {
            p.insert("cover".into(), json!(cover_word(*cover)));
            p.insert("canopy".into(), json!(canopy));
            "landcover"
        }
    };
    p.insert("kind".into(), json!(kind));
    (kind, p)
}

fn cover_word(c: Cover) -> &'static str {
    match c {
        Cover::Forest => "forest",
        Cover::Shrub => "shrub",
        Cover::Open => "open",
        Cover::Sand => "sand",
        Cover::Rock => "rock",
    }
}

fn with_osm(mut p: Map<String, Value>, id: &str) -> Map<String, Value> {
    p.insert("osm".into(), json!(id));
    p
}

/// Converts elements to a map over `opts.bbox`; `file` is named in `source`; `dem` is an
/// already sampled grid (rows, cols, elevations row 0 south).
pub fn convert(
    data: &OsmData,
    opts: &ImportOptions,
    file: &str,
    dem: Option<(usize, usize, Vec<f64>)>,
) -> Result<Import, OsmError> {
    let bbox = opts.bbox;
    let mut b = Builder {
        bbox,
        positions: &data.positions,
        counts: BTreeMap::new(),
        out: Vec::new(),
        water_rings: Vec::new(),
    };
    let ways: HashMap<i64, &Way> = data.ways.iter().map(|w| (w.id, w)).collect();

    // Multipolygon relations.
    let mut outer_ways: HashSet<(i64, &'static str)> = HashSet::new();
    for rel in &data.relations {
        if rel.tags.get("type").map(String::as_str) != Some("multipolygon") {
            continue;
        }
        let Some(class) = classify(&rel.tags).filter(Class::is_area) else {
            continue;
        };
        let (kind, props) = kind_props(&class, &rel.tags);
        let (mut outer, mut inner) = (Vec::new(), Vec::new());
        let mut missing = false;
        for m in rel.members.iter().filter(|m| m.kind == MemberType::Way) {
            let Some(w) = ways.get(&m.id) else {
                missing = true;
                continue;
            };
            if m.role == "inner" {
                inner.push(w.refs.clone());
            } else {
                outer_ways.insert((w.id, kind));
                outer.push(w.refs.clone());
            }
        }
        let rings = |refs: Vec<Vec<i64>>, b: &mut Builder<'_>| {
            let (closed, open) = geometry::join(refs, false);
            let mut out = Vec::new();
            let mut dropped = !open.is_empty();
            for r in closed {
                match b.line_of(&r) {
                    Some(ls) if geometry::distinct_points(&ls.0) >= 3 => out.push(ls),
                    _ => dropped = true,
                }
            }
            (out, dropped)
        };
        let (outers, d1) = rings(outer, &mut b);
        let (inners, d2) = rings(inner, &mut b);
        if missing || d1 || d2 {
            // Members outside the extract or rings that do not close: count the relation as
            // dropped when nothing is left, else as kept with what closed.
            if outers.is_empty() {
                b.tally(kind).dropped += 1;
                continue;
            }
        }
        let area = geometry::area_from_rings(outers, inners);
        let holes = kind != "structure" && kind != "shelter";
        b.add_area(kind, area, with_osm(props, &format!("r{}", rel.id)), holes);
    }

    // Ways.
    let mut coast_chains = Vec::new();
    for w in &data.ways {
        let Some(class) = classify(&w.tags) else {
            continue;
        };
        let (kind, props) = kind_props(&class, &w.tags);
        if outer_ways.contains(&(w.id, kind)) {
            continue;
        }
        if class == Class::Coastline {
            coast_chains.push(w.refs.clone());
            continue;
        }
        let Some(line) = b.line_of(&w.refs) else {
            b.tally(kind).dropped += 1;
            continue;
        };
        let props = with_osm(props, &format!("w{}", w.id));
        if class.is_area() {
            let closed = w.refs.len() >= 4 && w.refs.first() == w.refs.last();
            if !closed || geometry::distinct_points(&line.0) < 3 {
                b.tally(kind).dropped += 1;
                continue;
            }
            let holes = kind != "structure" && kind != "shelter";
            b.add_area(
                kind,
                MultiPolygon::new(vec![Polygon::new(line, vec![])]),
                props,
                holes,
            );
        } else {
            if geometry::distinct_points(&line.0) < 2 {
                b.tally(kind).dropped += 1;
                continue;
            }
            b.add_line(kind, line, props);
        }
    }

    // Tagged nodes: point structures.
    for n in &data.tagged_nodes {
        let Some(class @ Class::Structure { .. }) = classify(&n.tags) else {
            continue;
        };
        if !bbox.contains(n.lat, n.lon) {
            continue;
        }
        let (kind, props) = kind_props(&class, &n.tags);
        b.tally(kind).kept += 1;
        b.out.push(Out {
            kind,
            props: with_osm(props, &format!("n{}", n.id)),
            geometry: json!({"type": "Point", "coordinates": [round7(n.lon), round7(n.lat)]}),
            area: 0.0,
        });
    }

    // Coastline: shorelines and the sea.
    let mut notes = Vec::new();
    if !coast_chains.is_empty() {
        let (closed, open) = geometry::join(coast_chains, true);
        let mut chains = Vec::new();
        for c in closed.into_iter().chain(open) {
            match b.line_of(&c) {
                Some(ls) => chains.push(ls),
                None => b.tally("shoreline").dropped += 1,
            }
        }
        let pieces: Vec<LineString<f64>> = geometry::coast_pieces(&bbox, &chains)
            .iter()
            .map(tidy)
            .filter(|p| geometry::distinct_points(&p.0) >= 2)
            .collect();
        for p in &pieces {
            b.tally("shoreline").kept += 1;
            let mut props = Map::new();
            props.insert("kind".into(), json!("shoreline"));
            props.insert("name".into(), json!("coastline"));
            b.out.push(Out {
                kind: "shoreline",
                props,
                geometry: json!({"type": "LineString", "coordinates": coords_json(p)}),
                area: 0.0,
            });
        }
        // Explicit shorelines replace the lakes' outlines in MapData::shorelines, so the
        // lakes' rings are written as shorelines too (not the sea's: its shore is the coast).
        let rings = std::mem::take(&mut b.water_rings);
        for r in rings {
            b.tally("shoreline").kept += 1;
            let mut props = Map::new();
            props.insert("kind".into(), json!("shoreline"));
            b.out.push(Out {
                kind: "shoreline",
                props,
                geometry: json!({"type": "LineString", "coordinates": coords_json(&r)}),
                area: 0.0,
            });
        }
        if !pieces.is_empty() {
            match geometry::sea(&bbox, &pieces) {
                Ok(sea) => {
                    let mut props = Map::new();
                    props.insert("kind".into(), json!("lake"));
                    props.insert("name".into(), json!("sea"));
                    b.add_area("lake", sea, props, true);
                }
                Err(why) => notes.push(format!("no sea polygon: {why}")),
            }
        }
    }

    if b.out.is_empty() {
        return Err(OsmError::Empty {
            bbox: bbox.to_string(),
        });
    }

    // Order: land cover (largest first), lakes, shorelines, waterways, roads, trails,
    // structures, shelters.
    let rank = |k: &str| match k {
        "landcover" => 0,
        "lake" => 1,
        "shoreline" => 2,
        "waterway" => 3,
        "road" => 4,
        "trail" => 5,
        "structure" => 6,
        _ => 7,
    };
    let mut out = b.out;
    out.sort_by(|a, c| {
        rank(a.kind)
            .cmp(&rank(c.kind))
            .then(c.area.total_cmp(&a.area))
    });
    let mut features: Vec<Value> = out
        .into_iter()
        .map(|o| json!({"type": "Feature", "properties": o.props, "geometry": o.geometry}))
        .collect();

    let terrain = match (&opts.terrain, &dem) {
        (Some(t), _) => {
            notes.push("terrain as given".into());
            *t
        }
        (None, Some((_, _, z))) => {
            let (lo, hi) = z
                .iter()
                .fold((f64::MAX, f64::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
            let relief = hi - lo;
            notes.push(format!(
                "relief {relief:.0} m over the bbox: {}",
                if relief >= MOUNTAINOUS_RELIEF_M {
                    "mountainous"
                } else {
                    "flat"
                }
            ));
            if relief >= MOUNTAINOUS_RELIEF_M {
                Terrain::Mountainous
            } else {
                Terrain::Flat
            }
        }
        (None, None) => {
            notes.push("no DEM: terrain flat, no elevation grid".into());
            Terrain::Flat
        }
    };
    let mut counts = b.counts;
    if let Some((rows, cols, z)) = dem {
        let (s, w, n, e) = (bbox.south, bbox.west, bbox.north, bbox.east);
        features.push(json!({
            "type": "Feature",
            "properties": {"kind": "elevation_grid", "rows": rows, "cols": cols, "elevations_m": z},
            "geometry": {"type": "Polygon", "coordinates": [[[w, s], [e, s], [e, n], [w, n], [w, s]]]},
        }));
        counts.entry("elevation_grid").or_default().kept = 1;
    }
    let word = |v: serde_json::Result<Value>| v.unwrap_or(Value::Null);
    let geojson = json!({
        "type": "FeatureCollection",
        "name": opts.name.clone().unwrap_or_else(|| file.to_owned()),
        "source": format!("OpenStreetMap contributors, ODbL (openstreetmap.org/copyright); imported by cairn-kb import-osm from {file}, bbox {bbox}"),
        "eco_region": word(serde_json::to_value(opts.eco_region)),
        "terrain": word(serde_json::to_value(terrain)),
        "features": features,
    });
    Ok(Import {
        geojson,
        counts,
        notes,
        terrain,
    })
}
