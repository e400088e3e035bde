//! Geometry: ways joined into rings and chains, clipping to the bbox (georust `geo`
//! BooleanOps), and the sea closed from the coastline against the bbox.

use super::Bbox;
use geo::{
    BooleanOps, BoundingRect, Coord, Intersects, LineString, MultiLineString, MultiPolygon, Polygon,
};

/// Joins node-id sequences end to end. Returns (closed rings, open chains). With
/// `keep_direction` a way is only attached head to tail (coastlines: the direction matters);
/// otherwise ways are reversed as needed (multipolygon members).
pub fn join(mut pending: Vec<Vec<i64>>, keep_direction: bool) -> (Vec<Vec<i64>>, Vec<Vec<i64>>) {
    pending.retain(|w| w.len() >= 2);
    let (mut closed, mut open) = (Vec::new(), Vec::new());
    while let Some(mut cur) = pending.pop() {
        loop {
            if cur.len() >= 4 && cur.first() == cur.last() {
                closed.push(cur);
                break;
            }
            let (start, end) = (cur[0], cur[cur.len() - 1]);
            let at_end = pending
                .iter()
                .position(|w| w[0] == end || (!keep_direction && w[w.len() - 1] == end));
            if let Some(i) = at_end {
                let mut w = pending.swap_remove(i);
                if w[0] != end {
                    w.reverse();
                }
                cur.extend_from_slice(&w[1..]);
                continue;
            }
            let at_start = pending
                .iter()
                .position(|w| w[w.len() - 1] == start || (!keep_direction && w[0] == start));
            if let Some(i) = at_start {
                let mut w = pending.swap_remove(i);
                if w[w.len() - 1] != start {
                    w.reverse();
                }
                w.pop();
                w.extend_from_slice(&cur);
                cur = w;
                continue;
            }
            open.push(cur);
            break;
        }
    }
    (closed, open)
}

/// Number of distinct consecutive points of a coordinate sequence (a closing point equal to
/// the first is not counted).
pub fn distinct_points(coords: &[Coord<f64>]) -> usize {
    let mut v: Vec<Coord<f64>> = coords.to_vec();
    v.dedup();
    if v.len() > 1 && v.first() == v.last() {
        v.pop();
    }
    v.len()
}

/// Lines clipped to the bbox: the pieces inside it, each in the line's own direction (a line
/// crossing the bbox twice gives two). The clipper may cut a piece at vertices or reverse it,
/// so the pieces are put back in order along the line and joined where they meet.
pub fn clip_line(bbox: &Bbox, line: LineString<f64>) -> Vec<LineString<f64>> {
    let Some(rect) = line.bounding_rect() else {
        return vec![];
    };
    if bbox.contains_rect(&rect) {
        return vec![line];
    }
    if !bbox.rect().intersects(&rect) {
        return vec![];
    }
    let mut pieces: Vec<(f64, LineString<f64>)> = bbox
        .polygon()
        .clip(&MultiLineString::new(vec![line.clone()]), false)
        .0
        .into_iter()
        .filter(|p| p.0.len() >= 2)
        .map(|mut p| {
            let (a, b) = (
                param_on(&line.0, p.0[0]),
                param_on(&line.0, p.0[p.0.len() - 1]),
            );
            if a > b {
                p.0.reverse();
            }
            (a.min(b), p)
        })
        .collect();
    pieces.sort_by(|a, b| a.0.total_cmp(&b.0));
    let near =
        |a: Coord<f64>, b: Coord<f64>| (a.x - b.x).abs() < 1e-12 && (a.y - b.y).abs() < 1e-12;
    let mut out: Vec<LineString<f64>> = Vec::new();
    for (_, p) in pieces {
        match out.last_mut() {
            Some(last) if near(last.0[last.0.len() - 1], p.0[0]) => {
                last.0.extend_from_slice(&p.0[1..]);
            }
            _ => out.push(p),
        }
    }
    out
}

/// Areas clipped to the bbox and closed along it.
pub fn clip_area(bbox: &Bbox, area: MultiPolygon<f64>) -> MultiPolygon<f64> {
    let Some(rect) = area.bounding_rect() else {
        return MultiPolygon::new(vec![]);
    };
    if bbox.contains_rect(&rect) {
        return area;
    }
    if !bbox.rect().intersects(&rect) {
        return MultiPolygon::new(vec![]);
    }
    area.intersection(&bbox.polygon())
}

/// An area from outer and inner rings (closed coordinate rings): the union of the outers less
/// the union of the inners, so islands stay holes.
pub fn area_from_rings(
    outers: Vec<LineString<f64>>,
    inners: Vec<LineString<f64>>,
) -> MultiPolygon<f64> {
    let union = |rings: Vec<LineString<f64>>| {
        rings.into_iter().fold(MultiPolygon::new(vec![]), |acc, r| {
            acc.union(&Polygon::new(r, vec![]))
        })
    };
    let outer = union(outers);
    if inners.is_empty() {
        return outer;
    }
    outer.difference(&union(inners))
}

/// Position along a line (segment index + fraction) of the point nearest to `p`.
fn param_on(line: &[Coord<f64>], p: Coord<f64>) -> f64 {
    let mut best = (f64::MAX, 0.0);
    for (i, w) in line.windows(2).enumerate() {
        let (a, b) = (w[0], w[1]);
        let d = b - a;
        let len2 = d.x * d.x + d.y * d.y;
        let t = if len2 > 0.0 {
            (((p - a).x * d.x + (p - a).y * d.y) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = a + d * t;
        let dist = (p - q).x.powi(2) + (p - q).y.powi(2);
        if dist < best.0 {
            best = (dist, i as f64 + t);
        }
    }
    best.1
}

/// The coastline chains clipped to the bbox, each piece in the coastline's direction (land on
/// its left): the shoreline lines.
pub fn coast_pieces(bbox: &Bbox, chains: &[LineString<f64>]) -> Vec<LineString<f64>> {
    chains
        .iter()
        .flat_map(|c| clip_line(bbox, c.clone()))
        .collect()
}

/// Why no sea polygon can be drawn ([`sea`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SeaError {
    /// A coastline piece ends inside the bbox: the extract cuts it.
    #[error(
        "the coastline ends inside the bbox at {lat:.6}, {lon:.6} (lat, lon): the extract cuts it"
    )]
    CoastlineEnds { lat: f64, lon: f64 },
    #[error("no coastline crosses the bbox")]
    NoCoastline,
}

/// The sea inside the bbox from coastline pieces (land on the left of the coastline): land
/// polygons are the pieces joined by walking the bbox boundary counter-clockwise from each
/// exit to the next entry, and closed islands; the sea is the bbox less the land. `Err` says
/// why no sea can be drawn (a coastline ending inside the bbox, or none crossing it).
pub fn sea(bbox: &Bbox, pieces: &[LineString<f64>]) -> Result<MultiPolygon<f64>, SeaError> {
    let perimeter = 2.0 * (bbox.east - bbox.west) + 2.0 * (bbox.north - bbox.south);
    let eps = 1e-9 * (1.0 + perimeter);
    let mut islands = Vec::new();
    let mut crossing = Vec::new();
    for p in pieces {
        let (a, b) = (p.0[0], p.0[p.0.len() - 1]);
        if a == b && p.0.len() >= 4 {
            islands.push(Polygon::new(p.clone(), vec![]));
            continue;
        }
        for q in [a, b] {
            if bbox.boundary_param(q, eps).is_none() {
                return Err(SeaError::CoastlineEnds { lat: q.y, lon: q.x });
            }
        }
        crossing.push(p);
    }
    if crossing.is_empty() && islands.is_empty() {
        return Err(SeaError::NoCoastline);
    }
    let t = |c: Coord<f64>| bbox.boundary_param(c, eps).unwrap_or(0.0);
    let corners = bbox.corners_ccw();
    let mut used = vec![false; crossing.len()];
    let mut land = MultiPolygon::new(islands);
    for start in 0..crossing.len() {
        if used[start] {
            continue;
        }
        let mut ring: Vec<Coord<f64>> = Vec::new();
        let mut i = start;
        loop {
            used[i] = true;
            ring.extend(crossing[i].0.iter().copied());
            let exit = t(*crossing[i].0.last().expect("piece has points"));
            let ahead = |x: f64| (x - exit).rem_euclid(perimeter);
            let j = (0..crossing.len())
                .min_by(|&a, &b| ahead(t(crossing[a].0[0])).total_cmp(&ahead(t(crossing[b].0[0]))))
                .expect("one piece at least");
            let gap = ahead(t(crossing[j].0[0]));
            let mut passed: Vec<(f64, Coord<f64>)> = corners
                .iter()
                .map(|&(tc, c)| (ahead(tc), c))
                .filter(|&(d, _)| d > 0.0 && d < gap)
                .collect();
            passed.sort_by(|a, b| a.0.total_cmp(&b.0));
            ring.extend(passed.into_iter().map(|(_, c)| c));
            if j == start || used[j] {
                break;
            }
            i = j;
        }
        if ring.len() >= 3 {
            land = land.union(&Polygon::new(LineString::new(ring), vec![]));
        }
    }
    Ok(bbox.polygon().difference(&land))
}
