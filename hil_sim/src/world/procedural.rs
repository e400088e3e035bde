//! Procedural maps (issue 19): seeded, of three kinds, for planning and benchmarking on maps
//! nobody tuned for. [`generate`] returns a [`MapData`] (the format of `cairn_kb::map`);
//! [`to_geojson`] writes it so that [`MapData::parse`] reads back the same value.
//!
//! # Kinds and how they are built
//! All three share one pipeline, in a local metre frame centred on the map (equirectangular,
//! the WGS84 metre-per-degree series), turned by a seeded multiple of 90° before writing so
//! the sea, the access road and the town face any side:
//!
//! 1. **Terrain**: fractal value noise (5 octaves, plus ridged noise and a regional tilt in
//!    the mountains) sampled on a ~40 m grid, rescaled to a drawn base and relief.
//! 2. **Roads, car parks, trailheads, farmsteads, town blocks**: kind-specific layout.
//! 3. **Lakes**: irregular outlines at the lowest of several random points, kept clear of
//!    roads and structures, the grid flattened to the lake level (its lowest shore point).
//!    `park-shore` also has a sea or bay along one side (a `lake` polygon plus a `shoreline`).
//! 4. **Streams**: priority-flood depression filling (Barnes et al. 2014) from the map edge
//!    and the water bodies (each cell drains to the cell the flood reached it from; in a
//!    filled flat the flood follows the original valley, so the flat drains along one
//!    channel), flow accumulation, channels where the contributing area passes a threshold
//!    chosen for the drawn drainage density; drawn downstream from the head, a tributary
//!    ending on a vertex of the stream it joins. The written grid is the filled one, so no
//!    stream runs uphill on it (heads, junctions and mouths sit on grid nodes).
//! 5. **Trail network**: nodes by Poisson-disk dart throwing with a noise-modulated spacing
//!    (dense and sparse parts) on land, candidate edges to the nearest neighbours that stay
//!    out of water, a minimum spanning forest by a slope-weighted length (trails prefer to
//!    traverse slopes), then loop edges up to the drawn density; no two edges cross and no two
//!    meet at less than 25°. Loops around lakes and a shore promenade are forced in. Edges
//!    meander; chains through degree-2 nodes become one way, so ways run junction to junction
//!    (or dead end) and share their end vertices, as OSM ways do.
//! 6. **Shelters and structures** along the network (cabins, lean-tos, picnic shelters,
//!    restrooms, lookouts), away from water; **land cover** as a base polygon with patches
//!    (later ones override earlier ones, as the format says).
//!
//! # Statistics and where they come from
//! Ranges are per map area (km/km², share, count per km²) for the default 3 km map; the
//! generator draws a target inside the range per seed and the tests check the measured value
//! against [`MapKind::ranges`] (slightly wider than the targets, for the measurement).
//!
//! | | `mountain-forest` | `farmland-water` | `park-shore` |
//! |---|---|---|---|
//! | trails (km/km²) | 1.5 – 4.5 | 1.3 – 3.8 | 4.5 – 12 |
//! | mean way length (m) | 150 – 900 | 150 – 900 | 40 – 200 |
//! | streams (km/km²) | 1.0 – 3.6 | 0.5 – 2.0 | 0 – 1.0 |
//! | water share | 0 – 6 % | 0.2 – 8 % | 12 – 45 % |
//! | structures per km² | 0.3 – 3 | 1 – 8 | 40 – 600 |
//! | relief (m) | 300 – 1000 | 10 – 60 | 2 – 20 |
//! | eco-region, terrain | temperate, mountainous | temperate, flat | urban, flat |
//!
//! - **Trails.** OSM `highway=path|footway|track|bridleway` lengths over an area. Forest
//!   recreation areas near trailheads: ~2–5 km/km² (estimate from extracts of e.g. the Harz,
//!   the Black Forest and Front Range trail corridors, forest tracks included; the wilderness
//!   average is far lower: Rocky Mountain NP's ~570 km of trail over 1076 km² is 0.5 km/km²,
//!   but missions start at trailheads, where density is highest). Farmland: England's public
//!   rights of way are ~190 000 km over 130 000 km², 1.45 km/km² (Defra), and OSM farm tracks
//!   add about as much again (estimate). Urban parks: Central Park has ~93 km (58 mi) of paths
//!   on 3.4 km², ~27 km/km²; the park is about half of a `park-shore` map (the rest is sea and
//!   town), hence 4.5–12 over the map. Way length junction to junction: an estimate from the
//!   same extracts (forest medians of a few hundred metres, park ways tens of metres).
//! - **Streams.** Drainage density of mapped channels in humid temperate uplands ~1.5–3
//!   km/km² (Strahler 1957, Horton 1945; USGS NHD high resolution is of that order in the
//!   Appalachians and Rockies); lowland farmland ~0.5–2 (many channels are ditches, not drawn
//!   here); urban areas lose most small streams to culverts (Elmore & Kaushal 2008: ~60 %
//!   buried in Baltimore), so 0–1.
//! - **Water share.** Mountain tarns cover ~0.5–3 % of alpine terrain (estimate; RMNP's
//!   ~150 lakes); temperate farmland has ~1–5 % ponds and lakes (Downing et al. 2006 put
//!   lakes and ponds at ~3 % of non-oceanic land); the shore kind is a sea or bay over
//!   18–30 % of the width plus a bay (by design).
//! - **Structures.** Trailhead areas: a car park, a trailhead, often a restroom, a few
//!   cabins and lean-tos (about one per km², estimate). Farmland: OSM building density of
//!   ~3–20 per km² in farmed landscapes (estimate: Midwest farmsteads ~1 per km², European
//!   farmland 10–30 buildings per km²), here 0.4–0.9 farmsteads per km² with 2–5 buildings.
//!   Town blocks: 500–1400 buildings per km² of block area (OSM footprint counts for
//!   residential districts: US suburbs ~400–900, European towns ~1000–3000; estimate), on
//!   blocks of 90–150 × 70–120 m, over 22–34 % of the map.
//! - **Relief.** Local relief over 3 km in the Rocky Mountain front or the Alps is 300–1000 m
//!   (the GCS calls < 50 m flat, < 300 m hilly); farmland on glacial till 10–60 m; a shore
//!   park a few metres above the sea.
//!
//! Every number above that has no citation is an estimate from general knowledge of OSM
//! data, not a measured survey; the ranges are meant to be representative, not exact.
//!
//! # Guarantees
//! Every coordinate lies in the requested square (which the elevation grid covers); lakes
//! hold no structure; trails stay out of lakes and the sea; the same kind, seed, centre and
//! size give a byte-identical [`to_geojson`]. Generating and writing a 3 km map takes about
//! 5 ms (`mountain-forest`, `farmland-water`) and 20 ms (`park-shore`, ~2300 features) with
//! the crate optimised, 20–250 ms in the unoptimised test build; a 10 km park-shore map
//! (~20 000 features) 1.4 s unoptimised. `a_three_km_map_takes_well_under_a_second` prints it.

use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap};
use std::fmt;
use std::str::FromStr;

use cairn_kb::{EcoRegion, Terrain};
use cairn_proto::{GeoPolygon, LatLon};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

use super::map::{Cover, ElevationGrid, MapData, MapFeature, StructureCategory};

/// Smallest and largest map side accepted by [`generate`], km (values outside are clamped).
pub const MIN_SIZE_KM: f64 = 0.5;
pub const MAX_SIZE_KM: f64 = 10.0;

/// What kind of landscape to generate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum MapKind {
    /// Forested mountains around a trailhead: steep relief, tarns, dense streams.
    MountainForest,
    /// Gentle farmland with woodlots, farmsteads, ponds and a lake, country roads, tracks.
    FarmlandWater,
    /// A near-flat urban park on a sea shore or bay, with a town grid inland.
    UrbanParkShore,
}

impl MapKind {
    pub const ALL: [MapKind; 3] = [
        MapKind::MountainForest,
        MapKind::FarmlandWater,
        MapKind::UrbanParkShore,
    ];

    /// The command-line word: `mountain-forest`, `farmland-water`, `park-shore`.
    pub fn as_str(&self) -> &'static str {
        match self {
            MapKind::MountainForest => "mountain-forest",
            MapKind::FarmlandWater => "farmland-water",
            MapKind::UrbanParkShore => "park-shore",
        }
    }

    /// The documented ranges of the kind's statistics (module doc), for a map of
    /// [`MIN_SIZE_KM`]..[`MAX_SIZE_KM`] (checked by the tests on 3 km maps).
    pub fn ranges(&self) -> KindRanges {
        match self {
            MapKind::MountainForest => KindRanges {
                trail_km_per_km2: (1.5, 4.5),
                mean_way_m: (150.0, 900.0),
                stream_km_per_km2: (1.0, 3.6),
                water_share: (0.0, 0.06),
                structures_per_km2: (0.3, 3.0),
                relief_m: (300.0, 1000.0),
            },
            MapKind::FarmlandWater => KindRanges {
                trail_km_per_km2: (1.3, 3.8),
                mean_way_m: (150.0, 900.0),
                stream_km_per_km2: (0.5, 2.0),
                water_share: (0.002, 0.08),
                structures_per_km2: (1.0, 8.0),
                relief_m: (10.0, 60.0),
            },
            MapKind::UrbanParkShore => KindRanges {
                trail_km_per_km2: (4.5, 12.0),
                mean_way_m: (40.0, 200.0),
                stream_km_per_km2: (0.0, 1.0),
                water_share: (0.12, 0.45),
                structures_per_km2: (40.0, 600.0),
                relief_m: (2.0, 20.0),
            },
        }
    }
}

impl fmt::Display for MapKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A name that is no procedural map kind.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown map kind `{name}`: expected mountain-forest, farmland-water or park-shore")]
pub struct UnknownMapKind {
    pub name: String,
}

impl FromStr for MapKind {
    type Err = UnknownMapKind;
    fn from_str(s: &str) -> Result<MapKind, UnknownMapKind> {
        MapKind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| UnknownMapKind { name: s.to_owned() })
    }
}

/// Documented ranges (inclusive) of a kind's statistics; see the module doc.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KindRanges {
    pub trail_km_per_km2: (f64, f64),
    /// Mean length of a trail way (junction or dead end to junction or dead end).
    pub mean_way_m: (f64, f64),
    pub stream_km_per_km2: (f64, f64),
    /// Share of the map's area under lakes and sea.
    pub water_share: (f64, f64),
    /// Structures and shelters per km².
    pub structures_per_km2: (f64, f64),
    /// Highest minus lowest elevation of the grid.
    pub relief_m: (f64, f64),
}

/// Statistics of a map (any map, not only generated ones).
#[derive(Debug, Clone, PartialEq)]
pub struct MapStats {
    pub area_km2: f64,
    pub features: usize,
    pub trails: usize,
    pub trail_km: f64,
    pub trail_km_per_km2: f64,
    pub mean_way_m: f64,
    /// Share of the trail length in the largest connected component (ways joined at shared
    /// vertices).
    pub largest_component_share: f64,
    /// Trail vertices where three or more way ends meet, and way ends that meet nothing.
    pub junctions: usize,
    pub dead_ends: usize,
    pub roads: usize,
    pub road_km: f64,
    pub streams: usize,
    pub stream_km_per_km2: f64,
    pub lakes: usize,
    pub water_share: f64,
    pub structures: usize,
    pub shelters: usize,
    pub landcover: usize,
    pub relief_m: f64,
}

impl MapStats {
    /// Measures a map. Lengths are geodesic; areas in the map's own equirectangular frame.
    pub fn of(map: &MapData) -> MapStats {
        let (s, w, n, e) = map.bounds();
        let c = LatLon::new((s + n) / 2.0, (w + e) / 2.0);
        let frame = Frame::new(c);
        let xy = |p: &LatLon| frame.xy(*p);
        let area_m2 = (n - s) * frame.m_lat * (e - w) * frame.m_lon;
        let line_len = |l: &[LatLon]| l.windows(2).map(|w| w[0].distance_m(&w[1])).sum::<f64>();
        let mut st = MapStats {
            area_km2: area_m2 / 1e6,
            features: map.features.len(),
            trails: 0,
            trail_km: 0.0,
            trail_km_per_km2: 0.0,
            mean_way_m: 0.0,
            largest_component_share: 0.0,
            junctions: 0,
            dead_ends: 0,
            roads: 0,
            road_km: 0.0,
            streams: 0,
            stream_km_per_km2: 0.0,
            lakes: 0,
            water_share: 0.0,
            structures: 0,
            shelters: 0,
            landcover: 0,
            relief_m: 0.0,
        };
        let mut water_m2 = 0.0;
        let mut stream_m = 0.0;
        // Trail graph: vertices keyed by their exact coordinates.
        let mut vid: BTreeMap<(u64, u64), usize> = BTreeMap::new();
        let mut ways: Vec<(Vec<usize>, f64)> = Vec::new();
        for f in &map.features {
            match f {
                MapFeature::Trail { line, .. } => {
                    let len = line_len(line);
                    st.trails += 1;
                    st.trail_km += len / 1000.0;
                    let ids = line
                        .iter()
                        .map(|p| {
                            let k = (p.lat.to_bits(), p.lon.to_bits());
                            let next = vid.len();
                            *vid.entry(k).or_insert(next)
                        })
                        .collect();
                    ways.push((ids, len));
                }
                MapFeature::Road { line, .. } => {
                    st.roads += 1;
                    st.road_km += line_len(line) / 1000.0;
                }
                MapFeature::Waterway { line, .. } => {
                    st.streams += 1;
                    stream_m += line_len(line);
                }
                MapFeature::Lake { outline, .. } => {
                    st.lakes += 1;
                    let ring: Vec<P> = outline.exterior.iter().map(xy).collect();
                    water_m2 += shoelace(&ring).abs();
                }
                MapFeature::Structure { shelter, .. } => {
                    st.structures += 1;
                    st.shelters += usize::from(*shelter);
                }
                MapFeature::Landcover { .. } => st.landcover += 1,
                MapFeature::Shoreline { .. } | MapFeature::Contour { .. } => {}
            }
        }
        let mut uf: Vec<usize> = (0..vid.len()).collect();
        let mut degree = vec![0usize; vid.len()];
        for (ids, _) in &ways {
            for w in ids.windows(2) {
                union(&mut uf, w[0], w[1]);
            }
            if let (Some(&a), Some(&b)) = (ids.first(), ids.last()) {
                degree[a] += 1;
                degree[b] += 1;
            }
        }
        let mut comp: BTreeMap<usize, f64> = BTreeMap::new();
        for (ids, len) in &ways {
            if let Some(&a) = ids.first() {
                *comp.entry(find(&mut uf, a)).or_default() += len;
            }
        }
        let total_m = st.trail_km * 1000.0;
        if total_m > 0.0 {
            st.largest_component_share = comp.values().fold(0.0, |a: f64, &b| a.max(b)) / total_m;
            st.mean_way_m = total_m / st.trails as f64;
        }
        st.junctions = degree.iter().filter(|&&d| d >= 3).count();
        st.dead_ends = degree.iter().filter(|&&d| d == 1).count();
        st.trail_km_per_km2 = st.trail_km / st.area_km2.max(1e-9);
        st.stream_km_per_km2 = stream_m / 1000.0 / st.area_km2.max(1e-9);
        st.water_share = water_m2 / area_m2.max(1e-9);
        if let Some(g) = &map.elevation {
            let (lo, hi) = g
                .elevations_m
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), &z| (a.min(z), b.max(z)));
            st.relief_m = hi - lo;
        }
        st
    }

    /// One line: feature counts, trail km, water share.
    pub fn summary(&self) -> String {
        format!(
            "{:.1} km², {} features: {} trails {:.1} km ({:.1} km/km², largest component {:.0} %, {} junctions, {} dead ends), {} roads {:.1} km, {} streams ({:.1} km/km²), {} lakes (water {:.1} %), {} structures ({} shelters), {} land cover, relief {:.0} m",
            self.area_km2,
            self.features,
            self.trails,
            self.trail_km,
            self.trail_km_per_km2,
            100.0 * self.largest_component_share,
            self.junctions,
            self.dead_ends,
            self.roads,
            self.road_km,
            self.streams,
            self.stream_km_per_km2,
            self.lakes,
            100.0 * self.water_share,
            self.structures,
            self.shelters,
            self.landcover,
            self.relief_m
        )
    }
}

/// Generates a map of `kind` from `seed`, a `size_km` square (clamped to
/// [`MIN_SIZE_KM`]..=[`MAX_SIZE_KM`]) centred on `center` (latitude clamped to ±80°).
/// Deterministic: the same arguments give the same map, and the same [`to_geojson`] bytes.
pub fn generate(kind: MapKind, seed: u64, center: LatLon, size_km: f64) -> MapData {
    let size_km = if size_km.is_finite() {
        size_km.clamp(MIN_SIZE_KM, MAX_SIZE_KM)
    } else {
        3.0
    };
    let finite = |v: f64| if v.is_finite() { v } else { 0.0 };
    let center = LatLon::new(
        finite(center.lat).clamp(-80.0, 80.0),
        finite(center.lon).clamp(-179.0, 179.0),
    );
    let salt = match kind {
        MapKind::MountainForest => 0x6d66_u64,
        MapKind::FarmlandWater => 0x6677,
        MapKind::UrbanParkShore => 0x7073,
    };
    let mut g = Gen::new(seed ^ salt.rotate_left(40), size_km * 500.0);
    match kind {
        MapKind::MountainForest => g.mountain_forest(),
        MapKind::FarmlandWater => g.farmland_water(),
        MapKind::UrbanParkShore => g.park_shore(),
    }
    g.finish(kind, seed, center, size_km)
}

/// Writes a map as GeoJSON in the format of `cairn_kb::map` (one feature a line);
/// `MapData::parse(&map.file, &to_geojson(&map))` gives `map` back.
pub fn to_geojson(map: &MapData) -> String {
    let pos = |p: &LatLon| json!([p.lon, p.lat]);
    let line = |l: &[LatLon]| json!({"type": "LineString", "coordinates": l.iter().map(pos).collect::<Vec<_>>()});
    let poly = |p: &GeoPolygon| {
        // Through georust so that holes, where the polygon type has them, are written too.
        let g = p.to_geo();
        let ring = |r: &geo::LineString<f64>| {
            let mut v: Vec<Value> = r.coords().map(|c| json!([c.x, c.y])).collect();
            if r.0.first() != r.0.last()
                && let Some(c) = r.0.first()
            {
                v.push(json!([c.x, c.y]));
            }
            Value::Array(v)
        };
        let mut rings = vec![ring(g.exterior())];
        rings.extend(g.interiors().iter().map(ring));
        json!({"type": "Polygon", "coordinates": rings})
    };
    let feature = |props: Value, geometry: Value| {
        json!({"type": "Feature", "properties": props, "geometry": geometry}).to_string()
    };
    let named = |kind: &str, name: &Option<String>| {
        let mut m = serde_json::Map::new();
        m.insert("kind".into(), json!(kind));
        if let Some(n) = name {
            m.insert("name".into(), json!(n));
        }
        m
    };
    let mut out = Vec::with_capacity(map.features.len() + 1);
    for f in &map.features {
        let kind = f.kind();
        out.push(match f {
            MapFeature::Trail {
                name,
                line: l,
                surface,
            } => {
                let mut m = named(kind, name);
                if let Some(s) = surface {
                    m.insert("surface".into(), json!(s));
                }
                feature(Value::Object(m), line(l))
            }
            MapFeature::Road { name, line: l }
            | MapFeature::Waterway { name, line: l }
            | MapFeature::Shoreline { name, line: l } => {
                feature(Value::Object(named(kind, name)), line(l))
            }
            MapFeature::Lake { name, outline } => {
                feature(Value::Object(named(kind, name)), poly(outline))
            }
            MapFeature::Structure {
                name,
                category,
                location,
                outline,
                ..
            } => {
                let mut m = named(kind, name);
                m.insert("category".into(), json!(category.as_str()));
                let geom = match outline {
                    Some(o) => poly(o),
                    None => json!({"type": "Point", "coordinates": pos(location)}),
                };
                feature(Value::Object(m), geom)
            }
            MapFeature::Landcover {
                name,
                cover,
                canopy,
                area,
            } => {
                let mut m = named(kind, name);
                m.insert("cover".into(), json!(cover));
                m.insert("canopy".into(), json!(canopy));
                feature(Value::Object(m), poly(area))
            }
            MapFeature::Contour {
                elevation_m,
                line: l,
            } => feature(json!({"kind": kind, "elevation_m": elevation_m}), line(l)),
        });
    }
    if let Some(g) = &map.elevation {
        let ring = GeoPolygon::new(vec![
            LatLon::new(g.south, g.west),
            LatLon::new(g.south, g.east),
            LatLon::new(g.north, g.east),
            LatLon::new(g.north, g.west),
        ]);
        out.push(feature(
            json!({"kind": "elevation_grid", "name": "terrain", "rows": g.rows, "cols": g.cols, "elevations_m": g.elevations_m}),
            poly(&ring),
        ));
    }
    format!(
        "{{\"type\":\"FeatureCollection\",\"name\":{},\"source\":{},\"eco_region\":{},\"terrain\":{},\"features\":[\n{}\n]}}\n",
        json!(map.name),
        json!(map.source),
        json!(map.eco_region),
        json!(map.terrain),
        out.join(",\n")
    )
}

// ---------------------------------------------------------------------------------------
// Geometry helpers (local metres, x east, y north).

type P = (f64, f64);

fn dist(a: P, b: P) -> f64 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

fn lerp(a: P, b: P, t: f64) -> P {
    (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t)
}

fn inside(poly: &[P], p: P) -> bool {
    let mut c = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + n - 1) % n]);
        if (a.1 > p.1) != (b.1 > p.1) && p.0 < (b.0 - a.0) * (p.1 - a.1) / (b.1 - a.1) + a.0 {
            c = !c;
        }
    }
    c
}

fn seg_dist(p: P, a: P, b: P) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let t =
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / (dx * dx + dy * dy).max(1e-12)).clamp(0.0, 1.0);
    dist(p, (a.0 + t * dx, a.1 + t * dy))
}

fn ring_dist(ring: &[P], p: P) -> f64 {
    let n = ring.len();
    (0..n)
        .map(|i| seg_dist(p, ring[i], ring[(i + 1) % n]))
        .fold(f64::MAX, f64::min)
}

fn shoelace(ring: &[P]) -> f64 {
    let n = ring.len();
    (0..n)
        .map(|i| {
            let (a, b) = (ring[i], ring[(i + 1) % n]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum::<f64>()
        / 2.0
}

fn polyline_len(l: &[P]) -> f64 {
    l.windows(2).map(|w| dist(w[0], w[1])).sum()
}

/// Whether segments ab and cd cross; segments sharing an end point do not.
fn segments_cross(a: P, b: P, c: P, d: P) -> bool {
    if a == c || a == d || b == c || b == d {
        return false;
    }
    let o = |p: P, q: P, r: P| (q.0 - p.0) * (r.1 - p.1) - (q.1 - p.1) * (r.0 - p.0);
    let (d1, d2, d3, d4) = (o(c, d, a), o(c, d, b), o(a, b, c), o(a, b, d));
    (d1 > 0.0) != (d2 > 0.0) && (d3 > 0.0) != (d4 > 0.0)
}

/// Catmull-Rom spline through the control points, about `step` metres between vertices.
fn spline(ctrl: &[P], step: f64) -> Vec<P> {
    let Some(&first) = ctrl.first() else {
        return Vec::new();
    };
    let mut out = vec![first];
    for i in 0..ctrl.len().saturating_sub(1) {
        let p0 = if i == 0 { ctrl[0] } else { ctrl[i - 1] };
        let (p1, p2) = (ctrl[i], ctrl[i + 1]);
        let p3 = if i + 2 < ctrl.len() { ctrl[i + 2] } else { p2 };
        let n = (dist(p1, p2) / step).ceil().max(1.0) as usize;
        for k in 1..=n {
            let t = k as f64 / n as f64;
            let (t2, t3) = (t * t, t * t * t);
            let f = |a: f64, b: f64, c: f64, d: f64| {
                0.5 * (2.0 * b
                    + (-a + c) * t
                    + (2.0 * a - 5.0 * b + 4.0 * c - d) * t2
                    + (-a + 3.0 * b - 3.0 * c + d) * t3)
            };
            out.push((f(p0.0, p1.0, p2.0, p3.0), f(p0.1, p1.1, p2.1, p3.1)));
        }
    }
    out
}

/// Lateral meander by two sines of the along-track distance, tapered to zero at both ends
/// (so end points, the shared junction vertices, stay put).
fn meander(pts: &[P], amp: f64, phases: (f64, f64), waves: (f64, f64)) -> Vec<P> {
    let total = polyline_len(pts);
    let mut s = 0.0;
    let mut out = Vec::with_capacity(pts.len());
    for i in 0..pts.len() {
        if i > 0 {
            s += dist(pts[i - 1], pts[i]);
        }
        let (a, b) = (pts[i.saturating_sub(1)], pts[(i + 1).min(pts.len() - 1)]);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let l = dx.hypot(dy).max(1e-9);
        let taper = (s / 40.0).min(1.0).min((total - s) / 40.0).max(0.0);
        let o =
            taper * amp * ((s / waves.0 + phases.0).sin() + 0.5 * (s / waves.1 + phases.1).sin());
        out.push((pts[i].0 - dy / l * o, pts[i].1 + dx / l * o));
    }
    out
}

/// Points every `step` metres along a closed ring (`closed`) or an open line.
fn resample(pts: &[P], step: f64, closed: bool) -> Vec<P> {
    let mut seq: Vec<P> = pts.to_vec();
    if closed && let Some(&f) = pts.first() {
        seq.push(f);
    }
    let total = polyline_len(&seq);
    let n = (total / step).round().max(if closed { 3.0 } else { 1.0 }) as usize;
    let step = total / n as f64;
    let mut out = Vec::new();
    let (mut acc, mut target) = (0.0, 0.0);
    for w in seq.windows(2) {
        let l = dist(w[0], w[1]);
        while target <= acc + l && out.len() < n + usize::from(!closed) {
            out.push(lerp(
                w[0],
                w[1],
                ((target - acc) / l.max(1e-9)).clamp(0.0, 1.0),
            ));
            target += step;
        }
        acc += l;
    }
    if !closed
        && out.len() <= n
        && let Some(&l) = seq.last()
    {
        out.push(l);
    }
    out
}

fn find(uf: &mut [usize], mut i: usize) -> usize {
    while uf[i] != i {
        uf[i] = uf[uf[i]];
        i = uf[i];
    }
    i
}

fn union(uf: &mut [usize], a: usize, b: usize) -> bool {
    let (ra, rb) = (find(uf, a), find(uf, b));
    if ra == rb {
        return false;
    }
    uf[ra.max(rb)] = ra.min(rb);
    true
}

fn round_to(v: f64, d: i32) -> f64 {
    let k = 10f64.powi(d);
    (v * k).round() / k
}

// ---------------------------------------------------------------------------------------
// Noise.

fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

fn lattice(seed: u64, ix: i64, iy: i64) -> f64 {
    unit(mix64(
        seed ^ mix64(ix as u64 ^ mix64(iy as u64 ^ 0x5851_F42D_4C95_7F2D)),
    ))
}

fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i64, fy as i64);
    let s = |t: f64| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let (sx, sy) = (s(x - fx), s(y - fy));
    let v = |dx: i64, dy: i64| lattice(seed, ix + dx, iy + dy);
    let a = v(0, 0) + (v(1, 0) - v(0, 0)) * sx;
    let b = v(0, 1) + (v(1, 1) - v(0, 1)) * sx;
    a + (b - a) * sy
}

/// Fractal value noise in [0, 1]; `ridged` folds each octave into ridges.
fn fbm(seed: u64, x: f64, y: f64, octaves: u32, ridged: bool) -> f64 {
    let (mut sum, mut amp, mut norm, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        let of = f64::from(o);
        let mut n = value_noise(
            seed.wrapping_add(u64::from(o) * 7919),
            x * f + of * 17.3,
            y * f - of * 9.1,
        );
        if ridged {
            n = (1.0 - (2.0 * n - 1.0).abs()).powi(2);
        }
        sum += amp * n;
        norm += amp;
        amp *= 0.5;
        f *= 2.03;
    }
    sum / norm
}

// ---------------------------------------------------------------------------------------
// Output frame.

/// Local metres <-> lon/lat around an origin (equirectangular, WGS84 metres per degree).
struct Frame {
    lat0: f64,
    lon0: f64,
    m_lat: f64,
    m_lon: f64,
}

impl Frame {
    fn new(c: LatLon) -> Frame {
        let phi = c.lat.to_radians();
        Frame {
            lat0: c.lat,
            lon0: c.lon,
            m_lat: 111_132.92 - 559.82 * (2.0 * phi).cos() + 1.175 * (4.0 * phi).cos(),
            m_lon: 111_412.84 * phi.cos() - 93.5 * (3.0 * phi).cos(),
        }
    }
    fn ll(&self, p: P) -> LatLon {
        LatLon::new(
            round_to(self.lat0 + p.1 / self.m_lat, 7),
            round_to(self.lon0 + p.0 / self.m_lon, 7),
        )
    }
    fn xy(&self, p: LatLon) -> P {
        (
            (p.lon - self.lon0) * self.m_lon,
            (p.lat - self.lat0) * self.m_lat,
        )
    }
}

/// Turns a canonical-frame point by `k` quarter turns anticlockwise.
fn rotate(k: u8, p: P) -> P {
    match k % 4 {
        0 => p,
        1 => (-p.1, p.0),
        2 => (-p.0, -p.1),
        _ => (p.1, -p.0),
    }
}

// ---------------------------------------------------------------------------------------
// The generator.

struct Grid {
    n: usize,
    h: f64,
    step: f64,
    z: Vec<f64>,
}

impl Grid {
    fn coord(&self, i: usize) -> f64 {
        -self.h + self.step * i as f64
    }
    fn point(&self, idx: usize) -> P {
        (self.coord(idx % self.n), self.coord(idx / self.n))
    }
    fn at(&self, p: P) -> f64 {
        let m = (self.n - 1) as f64;
        let fx = ((p.0 + self.h) / self.step).clamp(0.0, m);
        let fy = ((p.1 + self.h) / self.step).clamp(0.0, m);
        cairn_kb::map::bilinear(&self.z, self.n, fx, fy)
    }
}

struct Lake {
    name: String,
    ring: Vec<P>,
    center: P,
    rmax: f64,
}

struct Site {
    name: Option<String>,
    category: StructureCategory,
    shelter: bool,
    at: P,
    outline: Option<Vec<P>>,
}

/// Trail-network settings.
struct NetParams {
    /// Total length to reach, metres (forced edges included).
    target_m: f64,
    /// Share of the target left for loop edges after the spanning forest.
    loop_share: f64,
    /// Meander amplitude as a share of 6 % of an edge's length (capped at 20 m).
    meander: f64,
    /// Cost weight of the steepest grade along an edge.
    slope_w: f64,
    /// Where nodes may go: min x, min y, max x, max y.
    region: [f64; 4],
    /// Clearance from water, metres.
    water_buf: f64,
    /// A way through degree-2 nodes is split once longer than this (OSM ways split where
    /// the name, surface or a bridge changes), metres.
    max_way_m: f64,
}

/// Names a trail way from its line and tag (`TAG_NONE`, `TAG_PROMENADE`, lake index + 1).
type NameFn<'a> = &'a dyn Fn(&mut Gen, &[P], u32) -> Option<String>;

/// Tags of network edges: which forced feature they belong to.
const TAG_NONE: u32 = 0;
const TAG_PROMENADE: u32 = u32::MAX;

struct NetEdge {
    a: usize,
    b: usize,
    tag: u32,
}

const WORDS: [&str; 32] = [
    "Bear", "Elk", "Heron", "Loon", "Mirror", "Fern", "Otter", "Willow", "Crane", "Beaver",
    "Cedar", "Trout", "Aspen", "Marten", "Osprey", "Pike", "Hemlock", "Raven", "Birch", "Fox",
    "Juniper", "Larch", "Sparrow", "Granite", "Maple", "Alder", "Lynx", "Owl", "Spruce", "Badger",
    "Kestrel", "Sorrel",
];

struct Gen {
    rng: ChaCha8Rng,
    nseed: u64,
    rot: u8,
    h: f64,
    grid: Grid,
    lakes: Vec<Lake>,
    /// Coast samples (x ascending); the sea is where y < coast(x).
    coast: Option<Vec<P>>,
    sea_name: String,
    roads: Vec<(Option<String>, Vec<P>)>,
    streams: Vec<(Option<String>, Vec<P>)>,
    trails: Vec<(Option<String>, Vec<P>, &'static str)>,
    sites: Vec<Site>,
    cover: Vec<(Cover, f64, Vec<P>)>,
    /// Trail nodes and their degree, after the network is built.
    nodes: Vec<(P, usize)>,
}

impl Gen {
    fn new(seed: u64, h: f64) -> Gen {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = ((2.0 * h / 40.0).round() as usize + 1).clamp(17, 201);
        let rot = rng.random_range(0..4u8);
        let nseed = rng.random();
        Gen {
            rng,
            nseed,
            rot,
            h,
            grid: Grid {
                n,
                h,
                step: 2.0 * h / (n - 1) as f64,
                z: vec![0.0; n * n],
            },
            lakes: Vec::new(),
            coast: None,
            sea_name: String::new(),
            roads: Vec::new(),
            streams: Vec::new(),
            trails: Vec::new(),
            sites: Vec::new(),
            cover: Vec::new(),
            nodes: Vec::new(),
        }
    }

    fn r(&mut self, lo: f64, hi: f64) -> f64 {
        self.rng.random_range(lo..hi)
    }

    fn chance(&mut self, p: f64) -> bool {
        self.rng.random::<f64>() < p
    }

    fn count(&mut self, lo: usize, hi: usize) -> usize {
        self.rng.random_range(lo..=hi)
    }

    /// A count drawn for a 3 km map, scaled to this map's area (at least 1 if `lo` is).
    fn count_per_area(&mut self, lo: usize, hi: usize) -> usize {
        let n = self.count(lo, hi) as f64 * self.area_km2() / 9.0;
        (n.round() as usize).max(lo.min(1))
    }

    /// A count drawn for a 3 km map, scaled to this map's side.
    fn count_per_side(&mut self, lo: usize, hi: usize) -> usize {
        let n = self.count(lo, hi) as f64 * self.area_km2().sqrt() / 3.0;
        (n.round() as usize).max(lo.min(1))
    }

    fn word(&mut self) -> &'static str {
        WORDS[self.rng.random_range(0..WORDS.len())]
    }

    fn area_km2(&self) -> f64 {
        (2.0 * self.h / 1000.0).powi(2)
    }

    fn clamp(&self, p: P) -> P {
        (p.0.clamp(-self.h, self.h), p.1.clamp(-self.h, self.h))
    }

    fn in_bounds(&self, p: P, inset: f64) -> bool {
        p.0.abs() <= self.h - inset && p.1.abs() <= self.h - inset
    }

    fn coast_y(&self, x: f64) -> Option<f64> {
        let c = self.coast.as_ref()?;
        let i = c.partition_point(|q| q.0 < x).clamp(1, c.len() - 1);
        let (a, b) = (c[i - 1], c[i]);
        let t = ((x - a.0) / (b.0 - a.0).max(1e-9)).clamp(0.0, 1.0);
        Some(a.1 + (b.1 - a.1) * t)
    }

    /// In a lake or the sea, or within `buf` metres of one.
    fn in_water(&self, p: P, buf: f64) -> bool {
        if let Some(y) = self.coast_y(p.0)
            && p.1 < y + buf
        {
            return true;
        }
        self.lakes.iter().any(|l| {
            dist(p, l.center) <= l.rmax + buf
                && (inside(&l.ring, p) || (buf > 0.0 && ring_dist(&l.ring, p) < buf))
        })
    }

    fn near_site(&self, p: P, d: f64) -> bool {
        self.sites.iter().any(|s| dist(s.at, p) < d)
    }

    /// Sets the grid to fractal terrain: `base` + `relief` × normalised noise^`gamma`.
    fn terrain(
        &mut self,
        base: f64,
        relief: f64,
        gamma: f64,
        wavelength: f64,
        ridged: f64,
        tilt: f64,
    ) {
        let a = self.r(0.0, std::f64::consts::TAU);
        let (ox, oy) = (self.r(-1e4, 1e4), self.r(-1e4, 1e4));
        let (s1, s2) = (self.nseed, self.nseed ^ 0xA5A5);
        let n = self.grid.n;
        let h = self.h;
        let raw: Vec<f64> = (0..n * n)
            .map(|i| {
                let p = self.grid.point(i);
                let (x, y) = ((p.0 + ox) / wavelength, (p.1 + oy) / wavelength);
                let v = (1.0 - ridged) * fbm(s1, x, y, 5, false) + ridged * fbm(s2, x, y, 4, true);
                v + tilt * (p.0 * a.cos() + p.1 * a.sin()) / (2.0 * h)
            })
            .collect();
        let (lo, hi) = raw
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &z| (a.min(z), b.max(z)));
        self.grid.z = raw
            .iter()
            .map(|v| base + relief * ((v - lo) / (hi - lo).max(1e-9)).powf(gamma))
            .collect();
    }

    /// An irregular closed outline (no repeated first vertex), unclamped.
    fn blob(&mut self, c: P, r: f64, aspect: f64, rough: f64, n: usize) -> Vec<P> {
        let rot = self.r(0.0, std::f64::consts::PI);
        let ph: Vec<f64> = (0..3).map(|_| self.r(0.0, std::f64::consts::TAU)).collect();
        let (rx, ry) = (r * aspect.sqrt(), r / aspect.sqrt());
        let (sr, cr) = rot.sin_cos();
        (0..n)
            .map(|i| {
                let a = i as f64 / n as f64 * std::f64::consts::TAU;
                let k = 1.0
                    + rough
                        * (0.5 * (2.0 * a + ph[0]).sin()
                            + 0.3 * (3.0 * a + ph[1]).sin()
                            + 0.2 * (5.0 * a + ph[2]).sin());
                let (x, y) = (rx * k * a.cos(), ry * k * a.sin());
                (c.0 + x * cr - y * sr, c.1 + x * sr + y * cr)
            })
            .collect()
    }

    /// A land-cover patch at a random point of `region`, clamped to the map.
    fn patch(&mut self, cover: Cover, canopy: (f64, f64), r: (f64, f64), region: [f64; 4]) {
        let c = (self.r(region[0], region[2]), self.r(region[1], region[3]));
        self.patch_at(cover, canopy, r, c, region);
    }

    fn patch_at(
        &mut self,
        cover: Cover,
        canopy: (f64, f64),
        r: (f64, f64),
        c: P,
        region: [f64; 4],
    ) {
        let rr = self.r(r.0, r.1);
        let aspect = self.r(0.5, 2.0);
        let rough = self.r(0.15, 0.35);
        let k = if canopy.1 > canopy.0 {
            self.r(canopy.0, canopy.1)
        } else {
            canopy.0
        };
        let ring: Vec<P> = self
            .blob(c, rr, aspect, rough, 28)
            .into_iter()
            .map(|p| {
                let p = self.clamp(p);
                (
                    p.0.clamp(region[0], region[2]),
                    p.1.clamp(region[1], region[3]),
                )
            })
            .collect();
        if shoelace(&ring).abs() > 100.0 {
            self.cover.push((cover, round_to(k, 2), ring));
        }
    }

    /// A road through control points (spline, meander, clamped to the map).
    fn road(&mut self, name: Option<String>, ctrl: &[P], amp: f64) -> Vec<P> {
        let pts = spline(ctrl, 25.0);
        let ph = (self.r(0.0, 6.3), self.r(0.0, 6.3));
        let line: Vec<P> = meander(&pts, amp, ph, (90.0, 37.0))
            .into_iter()
            .map(|p| self.clamp(p))
            .collect();
        self.roads.push((name, line.clone()));
        line
    }

    fn edge_point(&mut self, side: u8, lo: f64, hi: f64) -> P {
        let t = self.r(lo, hi) * self.h;
        match side % 4 {
            0 => (t, -self.h),
            1 => (self.h, t),
            2 => (t, self.h),
            _ => (-self.h, t),
        }
    }

    fn site(&mut self, name: Option<String>, category: StructureCategory, shelter: bool, at: P) {
        let at = self.clamp(at);
        self.sites.push(Site {
            name,
            category,
            shelter,
            at,
            outline: None,
        });
    }

    /// A rectangular building outline, `w` × `d` metres, turned by `a` radians.
    fn rect(c: P, w: f64, d: f64, a: f64) -> Vec<P> {
        let (s, co) = a.sin_cos();
        [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)]
            .iter()
            .map(|(u, v)| {
                let (x, y) = (u * w, v * d);
                (c.0 + x * co - y * s, c.1 + x * s + y * co)
            })
            .collect()
    }

    fn building(&mut self, name: Option<String>, category: StructureCategory, outline: Vec<P>) {
        let outline: Vec<P> = outline.into_iter().map(|p| self.clamp(p)).collect();
        let n = outline.len() as f64;
        let at = (
            outline.iter().map(|p| p.0).sum::<f64>() / n,
            outline.iter().map(|p| p.1).sum::<f64>() / n,
        );
        self.sites.push(Site {
            name,
            category,
            shelter: false,
            at,
            outline: Some(outline),
        });
    }

    /// Places a lake of radius about `r` at the lowest of several random points, clear of
    /// `keep` (point, radius), the other water and the map edge; flattens the grid under it.
    fn place_lake(&mut self, r: f64, keep: &[(P, f64)], region: [f64; 4], suffix: &str) -> bool {
        for _ in 0..40 {
            let mut best: Option<(P, f64)> = None;
            for _ in 0..8 {
                let c = (self.r(region[0], region[2]), self.r(region[1], region[3]));
                let z = self.grid.at(c);
                if best.is_none_or(|b| z < b.1) {
                    best = Some((c, z));
                }
            }
            let Some((c, _)) = best else { continue };
            let aspect = self.r(0.55, 1.8);
            let rough = self.r(0.12, 0.3);
            let nv = 24 + (r / 12.0) as usize;
            let ring = self.blob(c, r, aspect, rough, nv.min(64));
            let rmax = ring.iter().map(|p| dist(*p, c)).fold(0.0, f64::max);
            let ok = ring
                .iter()
                .all(|p| self.in_bounds(*p, 20.0) && !self.in_water(*p, 40.0))
                && keep.iter().all(|(k, kr)| dist(*k, c) > rmax + kr)
                && self
                    .lakes
                    .iter()
                    .all(|l| dist(l.center, c) > l.rmax + rmax + 40.0);
            if !ok {
                continue;
            }
            let level = ring
                .iter()
                .map(|p| self.grid.at(*p))
                .fold(f64::MAX, f64::min);
            for i in 0..self.grid.z.len() {
                let p = self.grid.point(i);
                if dist(p, c) <= rmax && inside(&ring, p) {
                    self.grid.z[i] = level;
                }
            }
            let name = format!("{} {suffix}", self.word());
            self.lakes.push(Lake {
                name,
                ring,
                center: c,
                rmax,
            });
            return true;
        }
        false
    }

    /// Fills depressions, routes flow (D8) and draws the channels for `density` km/km².
    fn hydrology(&mut self, density: f64, word: &str) {
        let n = self.grid.n;
        let nn = n * n;
        let water: Vec<bool> = (0..nn)
            .map(|i| self.in_water(self.grid.point(i), 0.0))
            .collect();
        let mut z = self.grid.z.clone();
        let key = |v: f64| (v * 1000.0).round() as i64;
        // Ordered by filled elevation, then by the original one: inside a filled depression the
        // flood runs from the spill point down the original valley first, so the flow there
        // converges on one channel through it instead of fanning out in straight lines.
        let orig = self.grid.z.clone();
        let mut heap: BinaryHeap<Reverse<(i64, i64, usize)>> = BinaryHeap::new();
        let mut seen = vec![false; nn];
        let mut dir = vec![usize::MAX; nn];
        for i in 0..nn {
            let (r, c) = (i / n, i % n);
            if water[i] || r == 0 || c == 0 || r == n - 1 || c == n - 1 {
                seen[i] = true;
                heap.push(Reverse((key(z[i]), key(orig[i]), i)));
            }
        }
        let mut order = Vec::with_capacity(nn);
        while let Some(Reverse((_, _, i))) = heap.pop() {
            order.push(i);
            let (r, c) = ((i / n) as i64, (i % n) as i64);
            for (dr, dc) in [
                (-1, 0),
                (1, 0),
                (0, -1),
                (0, 1),
                (-1, -1),
                (-1, 1),
                (1, -1),
                (1, 1),
            ] {
                let (rr, cc) = (r + dr, c + dc);
                if rr < 0 || cc < 0 || rr >= n as i64 || cc >= n as i64 {
                    continue;
                }
                let j = rr as usize * n + cc as usize;
                if seen[j] {
                    continue;
                }
                seen[j] = true;
                z[j] = z[j].max(z[i]);
                dir[j] = i;
                heap.push(Reverse((key(z[j]), key(orig[j]), j)));
            }
        }
        self.grid.z = z;
        let mut acc = vec![1u32; nn];
        for &i in order.iter().rev() {
            if dir[i] != usize::MAX {
                acc[dir[i]] += acc[i];
            }
        }
        let mut land_acc: Vec<u32> = (0..nn).filter(|&i| !water[i]).map(|i| acc[i]).collect();
        land_acc.sort_unstable_by(|a, b| b.cmp(a));
        let want = (density * self.area_km2() * 1000.0 / (self.grid.step * 1.12)) as usize;
        let threshold = land_acc
            .get(want.min(land_acc.len().saturating_sub(1)))
            .copied()
            .unwrap_or(u32::MAX)
            .max(4);
        if density <= 0.0 {
            return;
        }
        let stream = |i: usize| !water[i] && acc[i] >= threshold;
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); nn];
        let mut outlets = Vec::new();
        for (i, &d) in dir.iter().enumerate() {
            if !stream(i) {
                continue;
            }
            match d {
                usize::MAX => outlets.push((i, None)),
                d if water[d] => outlets.push((i, Some(d))),
                d => children[d].push(i),
            }
        }
        for k in &mut children {
            k.sort_by(|a, b| acc[*b].cmp(&acc[*a]).then(a.cmp(b)));
        }
        let step = self.grid.step;
        // Heads, junctions and outlets sit on grid nodes (so a stream's ends are exactly
        // its cells' elevations, downhill on the filled grid); the vertices between are
        // jittered within their cell so the channel is not drawn on the grid's 8 directions.
        let pt = |i: usize| -> P {
            let p = self.grid.point(i);
            if children[i].len() != 1 || dir[i] == usize::MAX || water[dir[i]] {
                return p;
            }
            let hsh = mix64(self.nseed ^ (i as u64).wrapping_mul(0x9E37));
            let (jx, jy) = (unit(hsh) - 0.5, unit(mix64(hsh)) - 0.5);
            self.clamp((p.0 + 0.6 * step * jx, p.1 + 0.6 * step * jy))
        };
        let mut lines = Vec::new();
        for (o, mouth) in outlets {
            let mut stack: Vec<(Option<usize>, usize)> = vec![(mouth, o)];
            let mut first = true;
            while let Some((start, c0)) = stack.pop() {
                let mut cells: Vec<usize> = start.into_iter().collect();
                let mut c = c0;
                loop {
                    cells.push(c);
                    let kids = &children[c];
                    let Some(&main) = kids.first() else { break };
                    for &k in &kids[1..] {
                        stack.push((Some(c), k));
                    }
                    c = main;
                }
                cells.reverse();
                let mut line: Vec<P> = cells.iter().map(|&i| pt(i)).collect();
                if let (Some(m), Some(last)) = (start.filter(|_| first), line.last_mut()) {
                    *last = self.grid.point(m);
                }
                if line.len() >= 3 || (first && line.len() >= 2) {
                    lines.push(line);
                }
                first = false;
            }
        }
        for line in lines {
            let name = (polyline_len(&line) > 900.0 && self.chance(0.6))
                .then(|| format!("{} {word}", self.word()));
            self.streams.push((name, line));
        }
    }

    fn trail_ok(&self, np: &NetParams, p: P, buf: f64) -> bool {
        let r = np.region;
        p.0 >= r[0] && p.0 <= r[2] && p.1 >= r[1] && p.1 <= r[3] && !self.in_water(p, buf)
    }

    fn segment_ok(&self, np: &NetParams, a: P, b: P, buf: f64) -> bool {
        let k = (dist(a, b) / 10.0).ceil().max(1.0) as usize;
        (0..=k).all(|i| self.trail_ok(np, lerp(a, b, i as f64 / k as f64), buf))
    }

    /// Nodes at `spacing` around lake `li`, `offset` metres out, and the ring's edges.
    fn lake_ring(
        &self,
        li: usize,
        offset: f64,
        spacing: f64,
        np: &NetParams,
    ) -> (Vec<P>, Vec<(usize, usize)>) {
        let l = &self.lakes[li];
        let ring: Vec<P> = l
            .ring
            .iter()
            .map(|p| {
                let d = dist(*p, l.center).max(1e-9);
                lerp(l.center, *p, (d + offset) / d)
            })
            .collect();
        let pts = resample(&ring, spacing, true);
        let ok: Vec<bool> = pts
            .iter()
            .map(|p| self.trail_ok(np, *p, np.water_buf))
            .collect();
        let m = pts.len();
        let mut out = Vec::new();
        let mut idx = vec![usize::MAX; m];
        for i in 0..m {
            if ok[i] {
                idx[i] = out.len();
                out.push(pts[i]);
            }
        }
        let mut edges = Vec::new();
        for i in 0..m {
            let j = (i + 1) % m;
            if ok[i] && ok[j] && self.segment_ok(np, pts[i], pts[j], np.water_buf * 0.5) {
                edges.push((idx[i], idx[j]));
            }
        }
        (out, edges)
    }

    /// Builds the trail network (see the module doc) and appends its ways to `trails`.
    fn network(
        &mut self,
        np: &NetParams,
        mut nodes: Vec<P>,
        forced: Vec<(usize, usize, u32)>,
        surface: &dyn Fn(&Gen, &[P], u32) -> &'static str,
        names: NameFn<'_>,
    ) {
        let reg = np.region;
        let (rw, rh) = (reg[2] - reg[0], reg[3] - reg[1]);
        let mut okn = 0;
        for i in 0..30 {
            for j in 0..30 {
                let p = (
                    reg[0] + rw * (i as f64 + 0.5) / 30.0,
                    reg[1] + rh * (j as f64 + 0.5) / 30.0,
                );
                okn += usize::from(self.trail_ok(np, p, np.water_buf));
            }
        }
        let area = rw * rh * okn as f64 / 900.0;
        let forced_len: f64 = forced
            .iter()
            .map(|&(a, b, _)| dist(nodes[a], nodes[b]))
            .sum();
        let mst_target = (np.target_m * (1.0 - np.loop_share) - forced_len).max(np.target_m * 0.25);
        let want = ((mst_target / 0.8).powi(2) / area.max(1.0))
            .round()
            .max(4.0) as usize;
        let s = (0.5 * area / want as f64).sqrt();
        // Buckets of node indices, cell `s`, over the map.
        let (cell, h) = (s, self.h);
        let nb = ((2.0 * h / cell).ceil() as usize).max(1);
        let bucket_of = |p: P| -> (usize, usize) {
            (
                (((p.0 + h) / cell).max(0.0) as usize).min(nb - 1),
                (((p.1 + h) / cell).max(0.0) as usize).min(nb - 1),
            )
        };
        let mut buckets: Vec<Vec<usize>> = vec![Vec::new(); nb * nb];
        for (i, p) in nodes.iter().enumerate() {
            let (bx, by) = bucket_of(*p);
            buckets[by * nb + bx].push(i);
        }
        let near = |buckets: &[Vec<usize>], nodes: &[P], p: P, r: f64| -> Vec<(f64, usize)> {
            let (bx, by) = bucket_of(p);
            let k = (r / cell).ceil() as usize;
            let mut out = Vec::new();
            for y in by.saturating_sub(k)..=(by + k).min(nb - 1) {
                for x in bx.saturating_sub(k)..=(bx + k).min(nb - 1) {
                    for &i in &buckets[y * nb + x] {
                        let d = dist(nodes[i], p);
                        if d < r {
                            out.push((d, i));
                        }
                    }
                }
            }
            out
        };
        let ns = self.rng.random::<u64>();
        let (mut placed, mut tries) = (0, 0);
        while placed < want && tries < 40 * want {
            tries += 1;
            let p = (self.r(reg[0], reg[2]), self.r(reg[1], reg[3]));
            if !self.trail_ok(np, p, np.water_buf * 1.5) {
                continue;
            }
            let sl = s * (0.55 + 0.9 * fbm(ns, p.0 / 900.0, p.1 / 900.0, 3, false));
            if !near(&buckets, &nodes, p, sl).is_empty() {
                continue;
            }
            let (bx, by) = bucket_of(p);
            buckets[by * nb + bx].push(nodes.len());
            nodes.push(p);
            placed += 1;
        }
        // Candidate edges: up to 6 nearest neighbours within 3 spacings, out of water.
        let mut cands: Vec<(usize, usize)> = Vec::new();
        for i in 0..nodes.len() {
            let mut nbrs = near(&buckets, &nodes, nodes[i], 3.0 * s);
            nbrs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            for &(_, j) in nbrs.iter().filter(|x| x.1 != i).take(6) {
                cands.push((i.min(j), i.max(j)));
            }
        }
        cands.sort_unstable();
        cands.dedup();
        let mut scored: Vec<(f64, usize, usize)> = Vec::new();
        for (a, b) in cands {
            let (pa, pb) = (nodes[a], nodes[b]);
            if !self.segment_ok(np, pa, pb, np.water_buf * 0.5) {
                continue;
            }
            let len = dist(pa, pb);
            let k = (len / 20.0).ceil().max(1.0) as usize;
            let mut grade: f64 = 0.0;
            for i in 0..k {
                let (u, v) = (
                    lerp(pa, pb, i as f64 / k as f64),
                    lerp(pa, pb, (i + 1) as f64 / k as f64),
                );
                grade = grade.max((self.grid.at(v) - self.grid.at(u)).abs() / (len / k as f64));
            }
            scored.push((len * (1.0 + np.slope_w * grade.min(1.5)), a, b));
        }
        scored.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));

        let mut edges: Vec<NetEdge> = Vec::new();
        let mut inc: Vec<Vec<usize>> = vec![Vec::new(); nodes.len()];
        let mut uf: Vec<usize> = (0..nodes.len()).collect();
        let mut total = 0.0;
        let can_add = |edges: &[NetEdge], inc: &[Vec<usize>], a: usize, b: usize| -> bool {
            let (pa, pb) = (nodes[a], nodes[b]);
            let min_cos = 25f64.to_radians().cos();
            for (x, y) in [(a, b), (b, a)] {
                let (px, py) = (nodes[x], nodes[y]);
                let (dx, dy) = ((py.0 - px.0) / dist(px, py), (py.1 - px.1) / dist(px, py));
                for &e in &inc[x] {
                    let o = if edges[e].a == x {
                        edges[e].b
                    } else {
                        edges[e].a
                    };
                    let po = nodes[o];
                    let l = dist(px, po).max(1e-9);
                    if (dx * (po.0 - px.0) + dy * (po.1 - px.1)) / l > min_cos {
                        return false;
                    }
                }
            }
            let (lo, hi) = (
                (pa.0.min(pb.0), pa.1.min(pb.1)),
                (pa.0.max(pb.0), pa.1.max(pb.1)),
            );
            !edges.iter().any(|e| {
                let (pc, pd) = (nodes[e.a], nodes[e.b]);
                pc.0.max(pd.0) >= lo.0
                    && pc.0.min(pd.0) <= hi.0
                    && pc.1.max(pd.1) >= lo.1
                    && pc.1.min(pd.1) <= hi.1
                    && segments_cross(pa, pb, pc, pd)
            })
        };
        let mut have: BTreeMap<(usize, usize), ()> = BTreeMap::new();
        for (a, b, tag) in forced {
            if a == b || have.contains_key(&(a.min(b), a.max(b))) {
                continue;
            }
            have.insert((a.min(b), a.max(b)), ());
            union(&mut uf, a, b);
            inc[a].push(edges.len());
            inc[b].push(edges.len());
            total += dist(nodes[a], nodes[b]);
            edges.push(NetEdge { a, b, tag });
        }
        for &(_, a, b) in &scored {
            if find(&mut uf, a) != find(&mut uf, b) && can_add(&edges, &inc, a, b) {
                union(&mut uf, a, b);
                have.insert((a, b), ());
                inc[a].push(edges.len());
                inc[b].push(edges.len());
                total += dist(nodes[a], nodes[b]);
                edges.push(NetEdge {
                    a,
                    b,
                    tag: TAG_NONE,
                });
            }
        }
        let mut loops: Vec<(f64, usize, usize)> = scored
            .iter()
            .map(|&(c, a, b)| (c * self.r(0.6, 1.6), a, b))
            .collect();
        loops.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
        for (_, a, b) in loops {
            if total >= np.target_m {
                break;
            }
            if have.contains_key(&(a, b)) || inc[a].len() >= 4 || inc[b].len() >= 4 {
                continue;
            }
            if dist(nodes[a], nodes[b]) > 2.2 * s || !can_add(&edges, &inc, a, b) {
                continue;
            }
            have.insert((a, b), ());
            inc[a].push(edges.len());
            inc[b].push(edges.len());
            total += dist(nodes[a], nodes[b]);
            edges.push(NetEdge {
                a,
                b,
                tag: TAG_NONE,
            });
        }
        // Edge geometry: meandering (forced ones straight), clear of water or straight.
        let mut geoms: Vec<Vec<P>> = Vec::with_capacity(edges.len());
        for e in &edges {
            let (pa, pb) = (nodes[e.a], nodes[e.b]);
            let len = dist(pa, pb);
            let k = (len / 20.0).ceil().max(1.0) as usize;
            let straight: Vec<P> = (0..=k).map(|i| lerp(pa, pb, i as f64 / k as f64)).collect();
            let ph = (self.r(0.0, 6.3), self.r(0.0, 6.3));
            let waves = (self.r(25.0, 60.0), self.r(9.0, 20.0));
            if e.tag != TAG_NONE || np.meander <= 0.0 || k < 3 {
                geoms.push(straight);
                continue;
            }
            let amp = np.meander * (len * 0.06).min(20.0);
            let mut m = meander(&straight, amp, ph, waves);
            if m.iter().any(|p| !self.trail_ok(np, *p, np.water_buf * 0.5)) {
                m = straight;
            }
            if let Some(l) = m.len().checked_sub(1) {
                m[0] = pa;
                m[l] = pb;
            }
            geoms.push(m);
        }
        // Ways: chains through degree-2 nodes merged, junction to junction.
        let deg: Vec<usize> = inc.iter().map(Vec::len).collect();
        let mut used = vec![false; edges.len()];
        let mut ways: Vec<(Vec<P>, u32)> = Vec::new();
        let walk = |start: usize, e0: usize, used: &mut Vec<bool>| -> (Vec<P>, u32) {
            let mut line: Vec<P> = Vec::new();
            let (mut cur, mut e) = (start, e0);
            let tag = edges[e0].tag;
            loop {
                used[e] = true;
                let g = &geoms[e];
                let fwd = edges[e].a == cur;
                let seg: Vec<P> = if fwd {
                    g.clone()
                } else {
                    g.iter().rev().copied().collect()
                };
                if line.is_empty() {
                    line.extend(seg);
                } else {
                    line.extend(seg.into_iter().skip(1));
                }
                cur = if fwd { edges[e].b } else { edges[e].a };
                if deg[cur] != 2 || cur == start || polyline_len(&line) > np.max_way_m {
                    break;
                }
                match inc[cur].iter().copied().find(|&x| !used[x]) {
                    Some(x) => e = x,
                    None => break,
                }
            }
            (line, tag)
        };
        for i in 0..nodes.len() {
            if deg[i] == 2 || deg[i] == 0 {
                continue;
            }
            for &e in &inc[i] {
                if !used[e] {
                    ways.push(walk(i, e, &mut used));
                }
            }
        }
        for e in 0..edges.len() {
            if !used[e] {
                ways.push(walk(edges[e].a, e, &mut used));
            }
        }
        for (line, tag) in ways {
            let sfc = surface(self, &line, tag);
            let name = names(self, &line, tag);
            self.trails.push((name, line, sfc));
        }
        self.nodes = nodes
            .iter()
            .zip(&deg)
            .filter(|(_, d)| **d > 0)
            .map(|(p, d)| (*p, *d))
            .collect();
    }

    /// Puts `count` sites near trail nodes (dead ends first when `dead_end`), at least
    /// `from_d` metres from `from`, clear of water and other sites.
    fn sites_on_trails(
        &mut self,
        count: usize,
        category: StructureCategory,
        shelter: bool,
        dead_end: bool,
        (from, from_d): (P, f64),
        label: &str,
    ) {
        let mut cands: Vec<P> = self
            .nodes
            .iter()
            .filter(|(p, d)| (!dead_end || *d == 1) && dist(*p, from) >= from_d)
            .map(|(p, _)| *p)
            .collect();
        if cands.len() < count {
            cands = self.nodes.iter().map(|(p, _)| *p).collect();
        }
        let mut placed = 0;
        for _ in 0..count * 20 {
            if placed >= count || cands.is_empty() {
                break;
            }
            let p = cands[self.rng.random_range(0..cands.len())];
            let a = self.r(0.0, std::f64::consts::TAU);
            let d = self.r(12.0, 30.0);
            let q = (p.0 + d * a.cos(), p.1 + d * a.sin());
            if !self.in_bounds(q, 10.0) || self.in_water(q, 25.0) || self.near_site(q, 80.0) {
                continue;
            }
            let name = format!("{} {label}", self.word());
            self.site(Some(name), category, shelter, q);
            placed += 1;
        }
    }

    fn keep_outs(&self) -> Vec<(P, f64)> {
        let mut k: Vec<(P, f64)> = self.sites.iter().map(|s| (s.at, 40.0)).collect();
        for (_, l) in &self.roads {
            k.extend(l.iter().step_by(2).map(|p| (*p, 30.0)));
        }
        k
    }

    // -----------------------------------------------------------------------------------
    // Kinds.

    fn mountain_forest(&mut self) {
        let h = self.h;
        let base = self.r(1400.0, 2600.0);
        let relief = self.r(360.0, 880.0);
        let wl = self.r(900.0, 1600.0);
        let tilt = self.r(0.3, 0.8);
        self.terrain(base, relief, 1.35, wl, 0.55, tilt);
        // Access road from the south edge up to the trailhead car park.
        let x0 = self.r(-0.6, 0.6) * h;
        let start = (x0, -h);
        let lot = (x0 + self.r(-0.3, 0.3) * h, -h + self.r(0.35, 0.8) * h);
        let mid = lerp(start, lot, 0.5);
        let mid = (mid.0 + self.r(-0.15, 0.15) * h, mid.1);
        let road_name = format!("{} Road", self.word());
        let road = self.road(Some(road_name), &[start, mid, lot], 12.0);
        if self.chance(0.4) {
            let y = self.r(-0.85, -0.3) * h;
            let a = (-h, y + self.r(-0.1, 0.1) * h);
            let b = (h, y + self.r(-0.1, 0.1) * h);
            let m = (self.r(-0.3, 0.3) * h, y + self.r(-0.1, 0.1) * h);
            let name = format!("{} Highway", self.word());
            self.road(Some(name), &[a, m, b], 15.0);
        }
        let end = road.last().copied().unwrap_or(lot);
        let prev = road
            .get(road.len().saturating_sub(4))
            .copied()
            .unwrap_or(start);
        let d = dist(prev, end).max(1e-9);
        let (ux, uy) = ((end.0 - prev.0) / d, (end.1 - prev.1) / d);
        let word = self.word();
        self.site(
            Some(format!("{word} Trailhead parking")),
            StructureCategory::Parking,
            false,
            end,
        );
        let th = self.clamp((end.0 + 40.0 * ux, end.1 + 40.0 * uy));
        self.site(
            Some(format!("{word} Trailhead")),
            StructureCategory::Trailhead,
            false,
            th,
        );
        if self.chance(0.6) {
            self.site(
                Some(format!("{word} restroom")),
                StructureCategory::Restroom,
                false,
                (end.0 - 25.0 * uy, end.1 + 25.0 * ux),
            );
        }
        if self.chance(0.35) {
            self.site(
                Some(format!("{word} ranger station")),
                StructureCategory::RangerStation,
                false,
                (end.0 + 45.0 * uy, end.1 - 45.0 * ux),
            );
        }
        let keep = self.keep_outs();
        let lakes = match self.rng.random_range(0..20) {
            0..11 => 1,
            11..17 => 2,
            _ => 3,
        };
        let lakes = ((lakes as f64 * self.area_km2() / 9.0).round() as usize).max(1);
        let region = [-h * 0.85, -h * 0.85, h * 0.85, h * 0.85];
        for i in 0..lakes {
            let r = if i == 0 {
                self.r(70.0, 200.0)
            } else {
                self.r(35.0, 110.0)
            };
            self.place_lake(r, &keep, region, if r > 80.0 { "Lake" } else { "Tarn" });
        }
        let density = self.r(1.4, 2.8);
        self.hydrology(density, "Creek");

        let np = NetParams {
            target_m: self.r(1.8, 3.4) * self.area_km2() * 1000.0,
            loop_share: 0.25,
            meander: 0.7,
            slope_w: 3.0,
            region: [-h + 5.0, -h + 5.0, h - 5.0, h - 5.0],
            water_buf: 12.0,
            max_way_m: 700.0,
        };
        let mut nodes = vec![th];
        let mut forced = Vec::new();
        for li in 0..self.lakes.len() {
            if self.chance(if li == 0 { 0.75 } else { 0.3 }) {
                let off = self.r(20.0, 40.0);
                let (pts, es) = self.lake_ring(li, off, 80.0, &np);
                let base_i = nodes.len();
                nodes.extend(pts);
                forced.extend(
                    es.into_iter()
                        .map(|(a, b)| (base_i + a, base_i + b, li as u32 + 1)),
                );
            }
        }
        let z_hi = base + 0.7 * relief;
        let lake_names: Vec<String> = self.lakes.iter().map(|l| l.name.clone()).collect();
        self.network(
            &np,
            nodes,
            forced,
            &|g, l, _| {
                let z = l.iter().map(|p| g.grid.at(*p)).sum::<f64>() / l.len().max(1) as f64;
                if z > z_hi { "rock" } else { "dirt" }
            },
            &|g, l, tag| match tag {
                TAG_NONE => (polyline_len(l) > 500.0 && g.chance(0.5)).then(|| {
                    format!(
                        "{} {}",
                        g.word(),
                        ["Trail", "Ridge Trail", "Cutoff", "Loop"][g.rng.random_range(0..4)]
                    )
                }),
                t => lake_names.get(t as usize - 1).map(|n| format!("{n} Loop")),
            },
        );
        let (n_cabin, n_lean) = (self.count_per_area(1, 3), self.count_per_area(1, 3));
        self.sites_on_trails(
            n_cabin,
            StructureCategory::Cabin,
            true,
            false,
            (th, 400.0),
            "Cabin",
        );
        self.sites_on_trails(
            n_lean,
            StructureCategory::LeanTo,
            true,
            true,
            (th, 600.0),
            "Lean-to",
        );
        if self.chance(0.3) {
            self.sites_on_trails(
                1,
                StructureCategory::Tower,
                false,
                true,
                (th, 800.0),
                "Lookout",
            );
        }
        // Land cover: forest, meadows, shrub, rock on the high ground, talus.
        let all = [-h, -h, h, h];
        let canopy = self.r(0.6, 0.82);
        self.cover.push((
            Cover::Forest,
            round_to(canopy, 2),
            vec![(-h, -h), (h, -h), (h, h), (-h, h)],
        ));
        for _ in 0..self.count_per_area(2, 6) {
            self.patch(Cover::Open, (0.03, 0.1), (80.0, 250.0), all);
        }
        for _ in 0..self.count_per_area(1, 4) {
            self.patch(Cover::Shrub, (0.2, 0.35), (60.0, 180.0), all);
        }
        let mut peaks: Vec<(f64, P)> = (0..self.grid.z.len())
            .map(|i| (self.grid.z[i], self.grid.point(i)))
            .filter(|(z, _)| *z > base + 0.72 * relief)
            .collect();
        peaks.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.0.total_cmp(&b.1.0)));
        let mut chosen: Vec<P> = Vec::new();
        for (_, p) in peaks {
            if chosen.len() < 3 && chosen.iter().all(|q| dist(*q, p) > 500.0) {
                chosen.push(p);
            }
        }
        for p in chosen {
            self.patch_at(Cover::Rock, (0.0, 0.0), (90.0, 260.0), p, all);
        }
        for _ in 0..self.count_per_area(0, 3) {
            self.patch(Cover::Rock, (0.0, 0.0), (30.0, 90.0), all);
        }
    }

    fn farmland_water(&mut self) {
        let h = self.h;
        let base = self.r(60.0, 400.0);
        let relief = self.r(16.0, 45.0);
        let wl = self.r(900.0, 1800.0);
        let tilt = self.r(0.2, 0.6);
        self.terrain(base, relief, 1.0, wl, 0.0, tilt);
        // Country roads from edge to edge.
        let n_roads = self.count_per_side(2, 4);
        for i in 0..n_roads {
            let s1 = self.rng.random_range(0..4u8);
            let s2 = (s1 + self.rng.random_range(1..4u8)) % 4;
            let a = self.edge_point(s1, -0.8, 0.8);
            let b = self.edge_point(s2, -0.8, 0.8);
            let mut ctrl = vec![a];
            for k in 1..=self.count(1, 2) {
                let m = lerp(a, b, k as f64 / 3.0);
                ctrl.push((m.0 + self.r(-0.15, 0.15) * h, m.1 + self.r(-0.15, 0.15) * h));
            }
            ctrl.push(b);
            let name = if i == 0 {
                format!("County Road {}", self.count(2, 98))
            } else {
                format!("{} Road", self.word())
            };
            self.road(Some(name), &ctrl, 8.0);
        }
        // Farmsteads by the roads: a house, a barn, sheds, and a lane.
        let n_farms = ((self.area_km2() * self.r(0.4, 0.9)).round() as usize).max(2);
        let mut farms: Vec<P> = Vec::new();
        for _ in 0..n_farms * 15 {
            if farms.len() >= n_farms {
                break;
            }
            let ri = self.rng.random_range(0..self.roads.len());
            let line = self.roads[ri].1.clone();
            if line.len() < 3 {
                continue;
            }
            let k = self.rng.random_range(1..line.len() - 1);
            let (p, q) = (line[k - 1], line[k + 1]);
            let d = dist(p, q).max(1e-9);
            let (ux, uy) = ((q.0 - p.0) / d, (q.1 - p.1) / d);
            let side = if self.chance(0.5) { 1.0 } else { -1.0 };
            let off = self.r(50.0, 110.0);
            let yard = (line[k].0 - uy * off * side, line[k].1 + ux * off * side);
            if !self.in_bounds(yard, 50.0) || farms.iter().any(|f| dist(*f, yard) < 350.0) {
                continue;
            }
            farms.push(yard);
            let a = uy.atan2(ux);
            let family = self.word();
            self.road(Some(format!("{family} Farm lane")), &[line[k], yard], 0.0);
            let mut rects: Vec<(P, f64)> = Vec::new();
            for b in 0..self.count(2, 5) {
                let (w, dd, cat) = match b {
                    0 => (
                        self.r(10.0, 16.0),
                        self.r(8.0, 12.0),
                        StructureCategory::Building,
                    ),
                    1 => (
                        self.r(18.0, 35.0),
                        self.r(12.0, 20.0),
                        StructureCategory::Building,
                    ),
                    _ => (
                        self.r(6.0, 14.0),
                        self.r(5.0, 10.0),
                        StructureCategory::Shed,
                    ),
                };
                for _ in 0..20 {
                    let c = (yard.0 + self.r(-35.0, 35.0), yard.1 + self.r(-35.0, 35.0));
                    let rr = w.max(dd) * 0.75;
                    if rects.iter().all(|(q, qr)| dist(*q, c) > rr + qr + 4.0) {
                        rects.push((c, rr));
                        let name = (b == 0).then(|| format!("{family} farmhouse"));
                        self.building(name, cat, Gen::rect(c, w, dd, a));
                        break;
                    }
                }
            }
        }
        // Car parks and trailheads off the roads.
        let mut ths = Vec::new();
        for _ in 0..self.count_per_side(1, 2) {
            for _ in 0..20 {
                let ri = self.rng.random_range(0..self.roads.len());
                let line = self.roads[ri].1.clone();
                if line.len() < 3 {
                    continue;
                }
                let k = self.rng.random_range(1..line.len() - 1);
                let d = dist(line[k - 1], line[k + 1]).max(1e-9);
                let (ux, uy) = (
                    (line[k + 1].0 - line[k - 1].0) / d,
                    (line[k + 1].1 - line[k - 1].1) / d,
                );
                let lot = (line[k].0 - uy * 25.0, line[k].1 + ux * 25.0);
                let th = (line[k].0 - uy * 55.0, line[k].1 + ux * 55.0);
                if !self.in_bounds(th, 40.0) || self.near_site(lot, 150.0) {
                    continue;
                }
                let w = self.word();
                self.site(
                    Some(format!("{w} parking")),
                    StructureCategory::Parking,
                    false,
                    lot,
                );
                self.site(
                    Some(format!("{w} trailhead")),
                    StructureCategory::Trailhead,
                    false,
                    th,
                );
                ths.push(th);
                break;
            }
        }
        let keep = self.keep_outs();
        let region = [-h * 0.85, -h * 0.85, h * 0.85, h * 0.85];
        if self.chance(0.7) {
            let r = self.r(120.0, 280.0);
            self.place_lake(r, &keep, region, "Lake");
        }
        for _ in 0..self.count_per_area(2, 5) {
            let r = self.r(30.0, 80.0);
            self.place_lake(r, &keep, region, "Pond");
        }
        let density = self.r(0.7, 1.5);
        self.hydrology(density, "Brook");
        let np = NetParams {
            target_m: self.r(1.6, 3.0) * self.area_km2() * 1000.0,
            loop_share: 0.3,
            meander: 0.25,
            slope_w: 0.5,
            region: [-h + 5.0, -h + 5.0, h - 5.0, h - 5.0],
            water_buf: 10.0,
            max_way_m: 700.0,
        };
        let mut nodes = ths.clone();
        let mut forced = Vec::new();
        for li in 0..self.lakes.len() {
            if self.lakes[li].rmax > 100.0 && self.chance(0.6) {
                let off = self.r(15.0, 30.0);
                let (pts, es) = self.lake_ring(li, off, 70.0, &np);
                let b = nodes.len();
                nodes.extend(pts);
                forced.extend(es.into_iter().map(|(x, y)| (b + x, b + y, li as u32 + 1)));
            }
        }
        let lake_names: Vec<String> = self.lakes.iter().map(|l| l.name.clone()).collect();
        self.network(
            &np,
            nodes,
            forced,
            &|_, _, tag| if tag == TAG_NONE { "dirt" } else { "sand" },
            &|g, l, tag| match tag {
                TAG_NONE => (polyline_len(l) > 600.0 && g.chance(0.35)).then(|| {
                    format!(
                        "{} {}",
                        g.word(),
                        ["Track", "Lane", "Footpath"][g.rng.random_range(0..3)]
                    )
                }),
                t => lake_names
                    .get(t as usize - 1)
                    .map(|n| format!("{n} Shore Path")),
            },
        );
        let from = ths.first().copied().unwrap_or((0.0, 0.0));
        let n = self.count_per_area(0, 2);
        self.sites_on_trails(
            n,
            StructureCategory::LeanTo,
            true,
            true,
            (from, 400.0),
            "hide",
        );
        if self.chance(0.5) {
            self.sites_on_trails(
                1,
                StructureCategory::PicnicShelter,
                true,
                false,
                (from, 0.0),
                "picnic shelter",
            );
        }
        if self.chance(0.4) {
            self.sites_on_trails(
                1,
                StructureCategory::Tower,
                false,
                false,
                (from, 300.0),
                "observation tower",
            );
        }
        // Land cover: fields, woodlots, scrub, a sand pit.
        let all = [-h, -h, h, h];
        self.cover
            .push((Cover::Open, 0.02, vec![(-h, -h), (h, -h), (h, h), (-h, h)]));
        for _ in 0..self.count_per_area(4, 10) {
            self.patch(Cover::Forest, (0.55, 0.8), (80.0, 300.0), all);
        }
        for _ in 0..self.count_per_area(2, 6) {
            self.patch(Cover::Shrub, (0.2, 0.4), (40.0, 120.0), all);
        }
        if self.chance(0.3) {
            self.patch(Cover::Sand, (0.0, 0.0), (30.0, 60.0), all);
        }
    }

    fn park_shore(&mut self) {
        let h = self.h;
        let w = 2.0 * h;
        // The coast: a sea strip along the (canonical) south side, a bay, a headland.
        let sea_w = self.r(0.18, 0.3) * w;
        let amp = self.r(30.0, 110.0);
        let bay = self.chance(0.65).then(|| {
            (
                self.r(-0.6, 0.6) * h,
                self.r(0.06, 0.14) * w,
                self.r(0.07, 0.15) * w,
            )
        });
        let head = self.chance(0.3).then(|| {
            (
                self.r(-0.7, 0.7) * h,
                self.r(0.04, 0.08) * w,
                self.r(0.03, 0.06) * w,
            )
        });
        let cs = self.rng.random::<u64>();
        let n_coast = (w / 25.0).ceil() as usize;
        let coast: Vec<P> = (0..=n_coast)
            .map(|i| {
                let x = -h + w * i as f64 / n_coast as f64;
                let mut y = -h + sea_w + amp * 2.0 * (fbm(cs, x / 450.0, 0.5, 4, false) - 0.5);
                if let Some((xb, d, sg)) = bay {
                    y += d * (-(x - xb).powi(2) / (2.0 * sg * sg)).exp();
                }
                if let Some((xh, d, sg)) = head {
                    y -= d * (-(x - xh).powi(2) / (2.0 * sg * sg)).exp();
                }
                (x, y.clamp(-h + 60.0, -h + 0.5 * w))
            })
            .collect();
        let coast_max = coast.iter().map(|p| p.1).fold(f64::MIN, f64::max);
        self.coast = Some(coast.clone());
        self.sea_name = format!(
            "{} {}",
            self.word(),
            if bay.is_some() { "Bay" } else { "Sound" }
        );
        let relief = self.r(4.0, 14.0);
        self.terrain(0.0, relief, 1.0, 700.0, 0.0, 0.3);
        for i in 0..self.grid.z.len() {
            let p = self.grid.point(i);
            let d = p.1 - self.coast_y(p.0).unwrap_or(-h);
            self.grid.z[i] = if d < 0.0 {
                0.0
            } else {
                let t = (d / 350.0).min(1.0);
                0.8 + self.grid.z[i] * t * t * (3.0 - 2.0 * t)
            };
        }
        // The town: a street grid inland of the park.
        let y_city = (h - self.r(0.22, 0.34) * w)
            .max(coast_max + 0.3 * w)
            .min(h - 0.12 * w);
        let (bx, by) = (self.r(90.0, 150.0), self.r(70.0, 120.0));
        let x_off = self.r(0.0, bx);
        let mut xs: Vec<f64> = Vec::new();
        let mut x = -h + x_off;
        while x < h {
            xs.push(x);
            x += bx;
        }
        let mut ys = vec![y_city];
        while ys.last().is_some_and(|y| *y + by < h - 20.0) {
            let y = ys.last().copied().unwrap_or(h) + by;
            ys.push(y);
        }
        let shore_drive = format!("{} Shore Drive", self.word());
        self.roads
            .push((Some(shore_drive), vec![(-h, y_city), (h, y_city)]));
        for (i, &x) in xs.iter().enumerate() {
            let name = format!("{} {}", ordinal(i + 1), "Street");
            self.roads.push((Some(name), vec![(x, y_city), (x, h)]));
        }
        for &y in ys.iter().skip(1) {
            let name = format!("{} Avenue", self.word());
            self.roads.push((Some(name), vec![(-h, y), (h, y)]));
        }
        let mut xe = vec![-h];
        xe.extend(xs.iter().copied());
        xe.push(h);
        let mut ye = ys.clone();
        ye.push(h);
        let density = self.r(500.0, 1400.0) / 1e6;
        for j in 0..ye.len() - 1 {
            for i in 0..xe.len() - 1 {
                let b = [xe[i] + 7.0, ye[j] + 7.0, xe[i + 1] - 7.0, ye[j + 1] - 7.0];
                if b[2] - b[0] < 20.0 || b[3] - b[1] < 20.0 {
                    continue;
                }
                let roll = self.r(0.0, 1.0);
                if roll < 0.07 {
                    let outline = vec![
                        (b[0] + 4.0, b[1] + 4.0),
                        (b[2] - 4.0, b[1] + 4.0),
                        (b[2] - 4.0, b[3] - 4.0),
                        (b[0] + 4.0, b[3] - 4.0),
                    ];
                    self.building(None, StructureCategory::Parking, outline);
                    continue;
                }
                if roll < 0.12 {
                    continue;
                }
                let want = ((b[2] - b[0]) * (b[3] - b[1]) * density).round().max(1.0) as usize;
                let mut rects: Vec<[f64; 4]> = Vec::new();
                for _ in 0..want * 6 {
                    if rects.len() >= want {
                        break;
                    }
                    let (bw, bd) = (self.r(9.0, 22.0), self.r(8.0, 16.0));
                    if b[2] - b[0] < bw + 2.0 || b[3] - b[1] < bd + 2.0 {
                        break;
                    }
                    let c = (
                        self.r(b[0] + bw / 2.0, b[2] - bw / 2.0),
                        self.r(b[1] + bd / 2.0, b[3] - bd / 2.0),
                    );
                    let r = [
                        c.0 - bw / 2.0,
                        c.1 - bd / 2.0,
                        c.0 + bw / 2.0,
                        c.1 + bd / 2.0,
                    ];
                    if rects.iter().any(|q| {
                        r[0] < q[2] + 3.0
                            && q[0] < r[2] + 3.0
                            && r[1] < q[3] + 3.0
                            && q[1] < r[3] + 3.0
                    }) {
                        continue;
                    }
                    rects.push(r);
                    let cat = match self.rng.random_range(0..25) {
                        0..2 => StructureCategory::Office,
                        2 => StructureCategory::Shed,
                        _ => StructureCategory::Building,
                    };
                    self.building(None, cat, Gen::rect(c, bw, bd, 0.0));
                }
            }
        }
        // The park: car parks and entrances along Shore Drive.
        let mut entrances = Vec::new();
        let n_lots = self.count(2, 4);
        for k in 0..n_lots {
            let x = -h + w * (k as f64 + self.r(0.25, 0.75)) / n_lots as f64;
            let c = (x, y_city - 30.0);
            if self.in_water(c, 30.0) {
                continue;
            }
            let name = format!("{} parking", self.word());
            let rect = Gen::rect(c, self.r(35.0, 60.0), self.r(20.0, 30.0), 0.0);
            self.building(Some(name), StructureCategory::Parking, rect);
            if k % 2 == 0 {
                let e = (x + 40.0, y_city - 18.0);
                let name = format!("{} Gate", self.word());
                self.site(Some(name), StructureCategory::Trailhead, false, e);
                entrances.push(e);
            }
        }
        let keep = self.keep_outs();
        let park = [
            -h * 0.9,
            coast_max.min(y_city - 300.0) + 0.0,
            h * 0.9,
            y_city - 80.0,
        ];
        let park_lo = [-h * 0.9, -h + 0.3 * w, h * 0.9, y_city - 80.0];
        for _ in 0..match self.rng.random_range(0..20) {
            0..6 => 0,
            6..15 => 1,
            _ => 2,
        } {
            let r = self.r(30.0, 90.0);
            let region = if park[3] - park[1] > 2.0 * r + 100.0 {
                park
            } else {
                park_lo
            };
            self.place_lake(r, &keep, region, "Pond");
        }
        let density = self.r(0.1, 0.7);
        self.hydrology(density, "Creek");
        // Footways: the promenade along the shore, loops round ponds, the park network.
        let np = NetParams {
            target_m: self.r(5.5, 10.0) * self.area_km2() * 1000.0,
            loop_share: 0.4,
            meander: 0.5,
            slope_w: 0.0,
            region: [-h + 5.0, -h + 5.0, h - 5.0, y_city - 12.0],
            water_buf: 6.0,
            max_way_m: 250.0,
        };
        let mut nodes = entrances.clone();
        let mut forced = Vec::new();
        let off = self.r(35.0, 60.0);
        let mut prev: Option<usize> = None;
        let mut xq = -h + 8.0;
        while xq <= h - 8.0 {
            let p = (xq, self.coast_y(xq).unwrap_or(-h) + off);
            if self.trail_ok(&np, p, np.water_buf) {
                let i = nodes.len();
                nodes.push(p);
                if let Some(j) = prev
                    && self.segment_ok(&np, nodes[j], p, np.water_buf * 0.5)
                {
                    forced.push((j, i, TAG_PROMENADE));
                }
                prev = Some(i);
            } else {
                prev = None;
            }
            xq += 60.0;
        }
        for li in 0..self.lakes.len() {
            if self.chance(0.8) {
                let off = self.r(10.0, 20.0);
                let (pts, es) = self.lake_ring(li, off, 40.0, &np);
                let b = nodes.len();
                nodes.extend(pts);
                forced.extend(es.into_iter().map(|(x, y)| (b + x, b + y, li as u32 + 1)));
            }
        }
        let lake_names: Vec<String> = self.lakes.iter().map(|l| l.name.clone()).collect();
        let prom = format!("{} Promenade", self.sea_name);
        self.network(
            &np,
            nodes,
            forced,
            &|g, l, tag| match tag {
                TAG_PROMENADE => "paved",
                TAG_NONE => {
                    let near_sea = l
                        .iter()
                        .any(|p| g.coast_y(p.0).is_some_and(|y| p.1 < y + 40.0));
                    if near_sea { "sand" } else { "paved" }
                }
                _ => "boardwalk",
            },
            &|g, l, tag| match tag {
                TAG_PROMENADE => Some(prom.clone()),
                TAG_NONE => {
                    (polyline_len(l) > 250.0 && g.chance(0.3)).then(|| format!("{} Walk", g.word()))
                }
                t => lake_names.get(t as usize - 1).map(|n| format!("{n} Path")),
            },
        );
        let from = entrances.first().copied().unwrap_or((0.0, y_city));
        let n = self.count_per_area(2, 4);
        self.sites_on_trails(
            n,
            StructureCategory::Restroom,
            false,
            false,
            (from, 0.0),
            "restroom",
        );
        let n = self.count_per_area(2, 5);
        self.sites_on_trails(
            n,
            StructureCategory::PicnicShelter,
            true,
            false,
            (from, 0.0),
            "pavilion",
        );
        let n = self.count_per_side(1, 3);
        let mut towers = 0;
        for _ in 0..n * 10 {
            if towers >= n {
                break;
            }
            let x = self.r(-0.85, 0.85) * h;
            let p = (x, self.coast_y(x).unwrap_or(-h) + 18.0);
            if !self.in_water(p, 8.0) && !self.near_site(p, 150.0) && self.in_bounds(p, 10.0) {
                let name = format!("Lifeguard tower {}", towers + 1);
                self.site(Some(name), StructureCategory::Tower, false, p);
                towers += 1;
            }
        }
        if self.chance(0.6) {
            self.sites_on_trails(
                1,
                StructureCategory::Office,
                false,
                false,
                (from, 0.0),
                "park office",
            );
        }
        // Land cover: lawns, groves, shrubbery, the town, beach and rocky shore.
        let lawn = self.r(0.05, 0.12);
        self.cover.push((
            Cover::Open,
            round_to(lawn, 2),
            vec![(-h, -h), (h, -h), (h, h), (-h, h)],
        ));
        let park_box = [-h, -h, h, y_city - 5.0];
        for _ in 0..self.count_per_area(4, 10) {
            let c = (
                self.r(-h, h),
                self.r(coast_max.min(y_city - 100.0), y_city - 20.0),
            );
            self.patch_at(Cover::Forest, (0.4, 0.7), (40.0, 160.0), c, park_box);
        }
        for _ in 0..self.count_per_area(2, 6) {
            let c = (
                self.r(-h, h),
                self.r(coast_max.min(y_city - 100.0), y_city - 20.0),
            );
            self.patch_at(Cover::Shrub, (0.2, 0.35), (25.0, 80.0), c, park_box);
        }
        self.cover.push((
            Cover::Open,
            0.08,
            vec![(-h, y_city - 3.0), (h, y_city - 3.0), (h, h), (-h, h)],
        ));
        let stretches = self.count(1, 3);
        for k in 0..stretches {
            let x0 = -h + w * (k as f64 + self.r(0.0, 0.3)) / stretches as f64;
            let x1 = (-h + w * (k as f64 + self.r(0.7, 1.0)) / stretches as f64).min(h);
            let width = self.r(25.0, 60.0);
            let rocky = self.chance(0.2);
            let lo: Vec<P> = coast
                .iter()
                .filter(|p| p.0 >= x0 && p.0 <= x1)
                .copied()
                .collect();
            if lo.len() < 2 {
                continue;
            }
            let mut ring: Vec<P> = lo.iter().map(|p| (p.0, p.1 - 5.0)).collect();
            ring.extend(lo.iter().rev().map(|p| (p.0, p.1 + width)));
            let ring: Vec<P> = ring.into_iter().map(|p| self.clamp(p)).collect();
            let cover = if rocky { Cover::Rock } else { Cover::Sand };
            self.cover.push((cover, 0.0, ring));
        }
    }

    // -----------------------------------------------------------------------------------
    // Output.

    fn finish(self, kind: MapKind, seed: u64, center: LatLon, size_km: f64) -> MapData {
        let frame = Frame::new(center);
        let (h, rot) = (self.h, self.rot);
        let ll = |p: P| frame.ll(rotate(rot, (p.0.clamp(-h, h), p.1.clamp(-h, h))));
        let line = |l: &[P]| -> Vec<LatLon> {
            let mut v: Vec<LatLon> = l.iter().map(|p| ll(*p)).collect();
            v.dedup();
            v
        };
        let ring = |l: &[P]| -> Option<GeoPolygon> {
            let mut v = line(l);
            while v.len() > 1 && v.first() == v.last() {
                v.pop();
            }
            (v.len() >= 3).then(|| GeoPolygon::new(v))
        };
        let mut features = Vec::new();
        for (cover, canopy, area) in &self.cover {
            if let Some(area) = ring(area) {
                features.push(MapFeature::Landcover {
                    name: None,
                    cover: *cover,
                    canopy: *canopy,
                    area,
                });
            }
        }
        if let Some(coast) = &self.coast {
            let mut sea = vec![(-h, -h), (h, -h)];
            sea.extend(coast.iter().rev().copied());
            if let Some(outline) = ring(&sea) {
                features.push(MapFeature::Lake {
                    name: Some(self.sea_name.clone()),
                    outline,
                });
            }
        }
        for l in &self.lakes {
            if let Some(outline) = ring(&l.ring) {
                features.push(MapFeature::Lake {
                    name: Some(l.name.clone()),
                    outline,
                });
            }
        }
        // With an explicit shoreline, the format takes only the explicit ones: then every
        // lake's outline is a shoreline too.
        if let Some(coast) = &self.coast {
            features.push(MapFeature::Shoreline {
                name: Some(format!("{} shore", self.sea_name)),
                line: line(coast),
            });
            for l in &self.lakes {
                let mut r = l.ring.clone();
                r.push(l.ring[0]);
                features.push(MapFeature::Shoreline {
                    name: Some(format!("{} shore", l.name)),
                    line: line(&r),
                });
            }
        }
        for (name, l) in &self.streams {
            let l = line(l);
            if l.len() >= 2 {
                features.push(MapFeature::Waterway {
                    name: name.clone(),
                    line: l,
                });
            }
        }
        for (name, l) in &self.roads {
            let l = line(l);
            if l.len() >= 2 {
                features.push(MapFeature::Road {
                    name: name.clone(),
                    line: l,
                });
            }
        }
        for (name, l, surface) in &self.trails {
            let l = line(l);
            if l.len() >= 2 {
                features.push(MapFeature::Trail {
                    name: name.clone(),
                    line: l,
                    surface: Some((*surface).to_owned()),
                });
            }
        }
        for s in &self.sites {
            let outline = s.outline.as_deref().and_then(&ring);
            let location = match &outline {
                Some(o) => {
                    let n = o.exterior.len() as f64;
                    LatLon::new(
                        o.exterior.iter().map(|p| p.lat).sum::<f64>() / n,
                        o.exterior.iter().map(|p| p.lon).sum::<f64>() / n,
                    )
                }
                None => ll(s.at),
            };
            features.push(MapFeature::Structure {
                name: s.name.clone(),
                category: s.category,
                shelter: s.shelter,
                location,
                outline,
            });
        }
        // The grid in the output frame: row 0 south, column 0 west.
        let n = self.grid.n;
        let inv = (4 - rot % 4) % 4;
        let step = self.grid.step;
        let mut z = Vec::with_capacity(n * n);
        for r in 0..n {
            for c in 0..n {
                let q = rotate(inv, (self.grid.coord(c), self.grid.coord(r)));
                let ci = (((q.0 + h) / step).round() as usize).min(n - 1);
                let ri = (((q.1 + h) / step).round() as usize).min(n - 1);
                z.push(round_to(self.grid.z[ri * n + ci], 1));
            }
        }
        let (sw, ne) = (frame.ll((-h, -h)), frame.ll((h, h)));
        let (eco_region, terrain) = match kind {
            MapKind::MountainForest => (EcoRegion::Temperate, Terrain::Mountainous),
            MapKind::FarmlandWater => (EcoRegion::Temperate, Terrain::Flat),
            MapKind::UrbanParkShore => (EcoRegion::Urban, Terrain::Flat),
        };
        MapData {
            file: format!("{kind}-{seed}.geojson"),
            name: format!("Procedural {kind} {seed}"),
            source: format!(
                "CAIRN procedural generator (cairn_sim::world::procedural): {kind}, seed {seed}, {size_km} km at {:.5},{:.5}; statistics after OpenStreetMap areas (module doc)",
                center.lat, center.lon
            ),
            eco_region,
            terrain,
            features,
            elevation: Some(ElevationGrid {
                south: sw.lat,
                west: sw.lon,
                north: ne.lat,
                east: ne.lon,
                rows: n,
                cols: n,
                elevations_m: z,
            }),
        }
    }
}

fn ordinal(n: usize) -> String {
    let suffix = match (n % 10, n % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}
