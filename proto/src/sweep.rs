//! Sweep tracks over an area: the one lawnmower and expanding-square generator, used by the
//! onboard mission state machine (and by anything else that must fly or draw a sweep the way
//! a drone does). Geometry is local ENU metres through an [`EnuFrame`].

use geo::{BoundingRect, Centroid, Contains, LineString, Polygon, coord};

use crate::{EnuFrame, GeoPolygon, SweepPattern};

/// Why a sweep has no usable track.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SweepError {
    /// The track spacing is not finite or below 1 m.
    #[error("sweep spacing {spacing} m is below 1 m")]
    Spacing { spacing: f64 },
    /// The spacing is too small for the area (over 2000 lawnmower tracks).
    #[error("sweep would need {tracks} tracks; spacing too small for the area")]
    TooManyTracks { tracks: usize },
    #[error("sweep area has no centroid")]
    NoCentroid,
    #[error("sweep area is empty")]
    EmptyArea,
    #[error("sweep pattern has no track inside the area")]
    NoTrack,
}

/// The polygon in the frame's east/north metres.
pub fn polygon_enu(frame: &EnuFrame, p: &GeoPolygon) -> Polygon<f64> {
    Polygon::new(
        LineString::new(
            p.exterior
                .iter()
                .map(|ll| {
                    let e = frame.latlon_to_enu(ll);
                    coord! { x: e.e, y: e.n }
                })
                .collect(),
        ),
        vec![],
    )
}

/// The track points (east, north metres in `frame`) of `pattern` over `area`; an error when
/// the pattern is unusable or has no track inside the area.
pub fn track_enu(
    frame: &EnuFrame,
    area: &GeoPolygon,
    pattern: &SweepPattern,
) -> Result<Vec<(f64, f64)>, SweepError> {
    let poly = polygon_enu(frame, area);
    let pts = match pattern {
        SweepPattern::Lawnmower {
            spacing_m,
            heading_deg,
        } => lawnmower(&poly, *spacing_m, *heading_deg)?,
        SweepPattern::ExpandingSquare { spacing_m } => expanding_square(&poly, *spacing_m)?,
    };
    if pts.is_empty() {
        return Err(SweepError::NoTrack);
    }
    Ok(pts)
}

/// Parallel tracks `spacing` apart along bearing `heading_deg`, serpentine, clipped to the
/// polygon and inset by half a spacing at the ends.
pub fn lawnmower(
    poly: &Polygon<f64>,
    spacing: f64,
    heading_deg: f64,
) -> Result<Vec<(f64, f64)>, SweepError> {
    if !(spacing.is_finite() && spacing >= 1.0) {
        return Err(SweepError::Spacing { spacing });
    }
    // Rotate so the tracks run along +x: track direction (sin h, cos h) in ENU maps to x.
    let h = heading_deg.to_radians();
    let (ux, uy) = (h.sin(), h.cos());
    let to_local = |x: f64, y: f64| (x * ux + y * uy, -x * uy + y * ux);
    let to_world = |a: f64, b: f64| (a * ux - b * uy, a * uy + b * ux);
    let ring: Vec<(f64, f64)> = poly
        .exterior()
        .coords()
        .map(|c| to_local(c.x, c.y))
        .collect();
    let (ymin, ymax) = ring.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
        (lo.min(p.1), hi.max(p.1))
    });
    let tracks = ((ymax - ymin) / spacing).floor() as usize + 1;
    if tracks > 2000 {
        return Err(SweepError::TooManyTracks { tracks });
    }
    let mut out = Vec::new();
    for k in 0..tracks {
        let y = ymin + spacing * (k as f64 + 0.5);
        if y > ymax {
            break;
        }
        let mut xs: Vec<f64> = ring
            .windows(2)
            .filter_map(|w| {
                let (a, b) = (w[0], w[1]);
                if (a.1 <= y) != (b.1 <= y) {
                    Some(a.0 + (y - a.1) / (b.1 - a.1) * (b.0 - a.0))
                } else {
                    None
                }
            })
            .collect();
        xs.sort_by(f64::total_cmp);
        let mut segs: Vec<(f64, f64)> = xs
            .chunks_exact(2)
            .filter_map(|c| {
                let inset = (spacing / 2.0).min((c[1] - c[0]) / 2.0);
                (c[1] - c[0] > 1.0).then_some((c[0] + inset, c[1] - inset))
            })
            .collect();
        if k % 2 == 1 {
            segs.reverse();
            for s in segs.iter_mut() {
                *s = (s.1, s.0);
            }
        }
        for (x0, x1) in segs {
            out.push(to_world(x0, y));
            out.push(to_world(x1, y));
        }
    }
    Ok(out)
}

/// A square spiral outward from the centroid (legs s, s, 2s, 2s, ...), keeping only the
/// corners that lie inside the polygon.
pub fn expanding_square(poly: &Polygon<f64>, spacing: f64) -> Result<Vec<(f64, f64)>, SweepError> {
    if !(spacing.is_finite() && spacing >= 1.0) {
        return Err(SweepError::Spacing { spacing });
    }
    let c = poly.centroid().ok_or(SweepError::NoCentroid)?;
    let bb = poly.bounding_rect().ok_or(SweepError::EmptyArea)?;
    let reach = (bb.width().max(bb.height())) * 0.75 + spacing;
    let (mut x, mut y) = (c.x(), c.y());
    let mut out = Vec::new();
    if poly.contains(&geo::Point::new(x, y)) {
        out.push((x, y));
    }
    let dirs = [(0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0)];
    let mut leg = 0usize;
    loop {
        let len = spacing * ((leg / 2) + 1) as f64;
        if len > 2.0 * reach || leg > 4000 {
            break;
        }
        let (dx, dy) = dirs[leg % 4];
        x += dx * len;
        y += dy * len;
        if poly.contains(&geo::Point::new(x, y)) {
            out.push((x, y));
        }
        leg += 1;
    }
    Ok(out)
}
