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
        // OpenStreetMap ways are short: plan over routes between junctions, not segments.
        for net in [&mut map.trails, &mut map.roads, &mut map.streams] {
            *net = join_network(std::mem::take(net), JOIN_SNAP_M);
        }
        map
    }

    /// Terrain elevation, when the map has a grid.
    pub fn elevation_at(&self, p: LatLon) -> Option<f64> {
        self.elevation.as_ref().and_then(|e| e.elevation_at(p))
    }
}

/// Line ends closer than this are one network node, metres.
pub const JOIN_SNAP_M: f64 = 2.0;

/// Joins lines that meet end to end into routes: ends within `snap_m` are one node; a node
/// where exactly two lines meet is passed through; junctions (three or more) and dead ends
/// end a route. Lines meeting in another's interior are not split.
pub fn join_network(lines: Vec<Vec<LatLon>>, snap_m: f64) -> Vec<Vec<LatLon>> {
    let lines: Vec<Vec<LatLon>> = lines.into_iter().filter(|l| l.len() >= 2).collect();
    let mut nodes: Vec<LatLon> = Vec::new();
    let mut node_of = |p: LatLon| -> usize {
        match nodes.iter().position(|n| n.distance_m(&p) <= snap_m) {
            Some(i) => i,
            None => {
                nodes.push(p);
                nodes.len() - 1
            }
        }
    };
    // Each line: (start node, end node).
    let ends: Vec<(usize, usize)> = lines
        .iter()
        .map(|l| (node_of(l[0]), node_of(l[l.len() - 1])))
        .collect();
    let mut at: Vec<Vec<usize>> = vec![Vec::new(); nodes.len()];
    for (i, (a, b)) in ends.iter().enumerate() {
        at[*a].push(i);
        at[*b].push(i);
    }
    let mut used = vec![false; lines.len()];
    let mut out = Vec::new();
    // Oriented copy of line `i` leaving node `from`, and the node it arrives at.
    let leave = |i: usize, from: usize| -> (Vec<LatLon>, usize) {
        let (a, b) = ends[i];
        if a == from {
            (lines[i].clone(), b)
        } else {
            (lines[i].iter().rev().copied().collect(), a)
        }
    };
    // Start at route ends first (junctions, dead ends), then what is left (closed loops).
    let mut starts: Vec<usize> = (0..lines.len()).collect();
    starts.sort_by_key(|i| {
        let (a, b) = ends[*i];
        usize::from(at[a].len() == 2 && at[b].len() == 2)
    });
    for first in starts {
        if used[first] {
            continue;
        }
        used[first] = true;
        let (a, b) = ends[first];
        let from = if at[a].len() != 2 || at[b].len() == 2 {
            a
        } else {
            b
        };
        let (mut route, mut node) = leave(first, from);
        while at[node].len() == 2 {
            let Some(&next) = at[node].iter().find(|&&j| !used[j]) else {
                break;
            };
            used[next] = true;
            let (more, to) = leave(next, node);
            route.extend(more.into_iter().skip(1));
            node = to;
        }
        out.push(route);
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn p(e: f64, n: f64) -> LatLon {
        LatLon::new(46.0, 7.0)
            .destination(90.0, e)
            .destination(0.0, n)
    }

    #[test]
    fn short_ways_join_into_routes_between_junctions() {
        // A path in ten 20 m pieces (some reversed, as OSM ways come), then a T junction at
        // its end with two 50 m branches, and a separate closed loop of three pieces.
        let mut lines: Vec<Vec<LatLon>> = (0..10)
            .map(|i| {
                let (a, b) = (p(0.0, 20.0 * i as f64), p(0.0, 20.0 * (i + 1) as f64));
                if i % 3 == 1 { vec![b, a] } else { vec![a, b] }
            })
            .collect();
        let j = p(0.0, 200.0);
        lines.push(vec![j, p(50.0, 200.0)]);
        lines.push(vec![p(-50.0, 200.0), j]);
        lines.push(vec![p(500.0, 0.0), p(600.0, 0.0)]);
        lines.push(vec![p(600.0, 0.0), p(550.0, 80.0)]);
        lines.push(vec![p(550.0, 80.0), p(500.0, 0.0)]);
        let routes = join_network(lines, JOIN_SNAP_M);
        assert_eq!(routes.len(), 4, "{routes:?}");
        let length = |r: &Vec<LatLon>| r.windows(2).map(|w| w[0].distance_m(&w[1])).sum::<f64>();
        let mut lens: Vec<f64> = routes.iter().map(length).collect();
        lens.sort_by(f64::total_cmp);
        assert!(
            (lens[0] - 50.0).abs() < 1.0 && (lens[1] - 50.0).abs() < 1.0,
            "{lens:?}"
        );
        assert!(
            (lens[2] - 200.0).abs() < 1.0,
            "the path is one route: {lens:?}"
        );
        assert!(lens[3] > 280.0, "the loop is one route: {lens:?}");
        // The joined path runs continuously: no jump between consecutive points.
        let path = routes
            .iter()
            .find(|r| (length(r) - 200.0).abs() < 1.0)
            .unwrap();
        assert!(path.windows(2).all(|w| w[0].distance_m(&w[1]) < 21.0));
    }
}
