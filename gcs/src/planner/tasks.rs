//! Strategy → search tasks (paper Sec. 2: "each strategy ... is mapped onto concrete search
//! tasks"). Geometry runs in a local plane (metres East/North of the LKP, exact WGS84 ENU from
//! `cairn_proto::EnuFrame`) and goes back to WGS84 for the wire.

use cairn_proto::{EnuFrame, GeoPoint, GeoPolygon, LatLon, Strategy, SweepPattern, TaskKind};
use geo::{Area, BooleanOps, Contains, Coord, LineString, MultiLineString, Polygon};

use super::PlannerConfig;
use super::map::SearchMap;

pub(crate) type Xy = [f64; 2];

/// The profile's ISRID distance rings, metres from the LKP (Koester 2008; see
/// `shared/data/isrid_distance_rings.csv`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RingDistances {
    pub p25_m: f64,
    pub p50_m: f64,
    pub p75_m: f64,
    pub p95_m: f64,
}

impl RingDistances {
    /// From a knowledge-base profile for an eco-region, terrain and age.
    pub fn from_profile(
        p: &cairn_kb::Profile,
        eco: cairn_kb::EcoRegion,
        terrain: cairn_kb::Terrain,
        age: Option<u8>,
    ) -> Option<RingDistances> {
        let r = p.distance_ring(eco, terrain, age)?;
        let p75 = r.p75_km.unwrap_or((r.p50_km + r.p95_km) / 2.0);
        Some(RingDistances {
            p25_m: r.p25_km * 1000.0,
            p50_m: r.p50_km * 1000.0,
            p75_m: p75 * 1000.0,
            p95_m: r.p95_km * 1000.0,
        })
    }

    pub(crate) fn check(&self) -> Result<(), RingsError> {
        let v = [self.p25_m, self.p50_m, self.p75_m, self.p95_m];
        if v.iter().any(|x| !(x.is_finite() && *x > 0.0)) || v.windows(2).any(|w| w[1] < w[0]) {
            return Err(RingsError { rings_m: v });
        }
        Ok(())
    }
}

/// Distance rings that are not positive and increasing (p25 <= p50 <= p75 <= p95).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("rings must be positive and increasing: {rings_m:?}")]
pub struct RingsError {
    /// p25, p50, p75, p95, metres.
    pub rings_m: [f64; 4],
}

/// A task before it has a drone.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Candidate {
    pub strategy: Strategy,
    pub kind: TaskKind,
    /// Share of the strategy's probability this task covers (normalised per strategy).
    pub weight: f64,
    /// Ground area imaged when done, m² (coverage).
    pub area_m2: f64,
    /// Flight length of the task itself, m.
    pub length_m: f64,
    pub start: Xy,
    pub rationale: String,
}

/// The local plane.
pub(crate) struct Plane {
    frame: EnuFrame,
}

impl Plane {
    pub fn new(origin: LatLon) -> Plane {
        Plane {
            frame: EnuFrame::new(GeoPoint::new(origin.lat, origin.lon, 0.0, 0.0)),
        }
    }
    pub fn xy(&self, p: LatLon) -> Xy {
        let v = self.frame.latlon_to_enu(&p);
        [v.e, v.n]
    }
    pub fn ll(&self, p: Xy) -> LatLon {
        self.frame
            .enu_to_latlon(&cairn_proto::Enu::new(p[0], p[1], 0.0))
    }
    pub fn line(&self, l: &[LatLon]) -> Vec<Xy> {
        l.iter().map(|p| self.xy(*p)).collect()
    }
    pub fn polygon(&self, ring: &[LatLon]) -> Polygon<f64> {
        Polygon::new(self.ring(ring), vec![])
    }
    /// A map polygon with its holes (an island stays land).
    pub fn area(&self, p: &GeoPolygon) -> Polygon<f64> {
        Polygon::new(
            self.ring(&p.exterior),
            p.holes.iter().map(|h| self.ring(h)).collect(),
        )
    }
    fn ring(&self, ring: &[LatLon]) -> LineString<f64> {
        LineString::from(
            ring.iter()
                .map(|p| to_coord(self.xy(*p)))
                .collect::<Vec<_>>(),
        )
    }
    pub fn to_geo_polygon(&self, p: &Polygon<f64>) -> GeoPolygon {
        let mut v: Vec<LatLon> = p.exterior().coords().map(|c| self.ll([c.x, c.y])).collect();
        if v.len() > 1 && v.first() == v.last() {
            v.pop();
        }
        GeoPolygon::new(v)
    }
}

fn to_coord(p: Xy) -> Coord<f64> {
    Coord { x: p[0], y: p[1] }
}

pub(crate) fn dist(a: Xy, b: Xy) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

pub(crate) fn length(l: &[Xy]) -> f64 {
    l.windows(2).map(|w| dist(w[0], w[1])).sum()
}

/// Koopman random-search spacing (shared/data/README.md): POD = 1 - exp(-W·L/A); a
/// lawnmower of spacing S over A flies L = A/S, so POD = 1 - exp(-W/S) and S = W / -ln(1-POD).
pub fn sweep_spacing_m(effective_sweep_width_m: f64, target_pod: f64) -> f64 {
    effective_sweep_width_m / -(1.0 - target_pod.clamp(0.01, 0.99)).ln()
}

/// Splits a polyline into pieces of at most `max` metres.
pub(crate) fn chunk(line: &[Xy], max: f64) -> Vec<Vec<Xy>> {
    let mut out = Vec::new();
    let mut cur = vec![line[0]];
    let mut acc = 0.0;
    for w in line.windows(2) {
        let (mut a, b) = (w[0], w[1]);
        let mut seg = dist(a, b);
        while acc + seg > max {
            let f = (max - acc) / seg;
            let p = [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f];
            cur.push(p);
            out.push(std::mem::replace(&mut cur, vec![p]));
            a = p;
            seg = dist(a, b);
            acc = 0.0;
        }
        cur.push(b);
        acc += seg;
    }
    if cur.len() >= 2 && length(&cur) > 1.0 {
        out.push(cur);
    }
    out
}

/// The parts of a polyline inside the fence.
pub(crate) fn clip(fence: &Polygon<f64>, line: &[Xy]) -> Vec<Vec<Xy>> {
    let ls = LineString::from(line.iter().map(|p| to_coord(*p)).collect::<Vec<_>>());
    fence
        .clip(&MultiLineString::new(vec![ls]), false)
        .0
        .into_iter()
        .map(|l| l.coords().map(|c| [c.x, c.y]).collect::<Vec<Xy>>())
        .filter(|l| l.len() >= 2 && length(l) > 5.0)
        .collect()
}

/// Context for building tasks.
pub(crate) struct Builder<'a> {
    pub plane: &'a Plane,
    pub map: &'a SearchMap,
    pub fence: &'a Polygon<f64>,
    pub lkp: Xy,
    pub lkp_elevation_m: Option<f64>,
    pub rings: RingDistances,
    pub cfg: &'a PlannerConfig,
    pub spacing_m: f64,
}

impl Builder<'_> {
    fn max_line_m(&self) -> f64 {
        self.cfg.speed_m_s * self.cfg.max_task_minutes * 60.0
            / self.cfg.line_offsets_m.len().max(1) as f64
    }
    fn max_area_m2(&self) -> f64 {
        self.spacing_m * self.cfg.speed_m_s * self.cfg.max_task_minutes * 60.0 * 0.85
    }
    fn decay(&self, d: f64) -> f64 {
        (-d / self.rings.p50_m.max(300.0)).exp()
    }
    fn elevation(&self, p: Xy) -> Option<f64> {
        self.map.elevation_at(self.plane.ll(p))
    }
    fn swath_m(&self) -> f64 {
        self.cfg.footprint_width_m() + spread(&self.cfg.line_offsets_m)
    }

    fn follow(
        &self,
        strategy: Strategy,
        line: Vec<Xy>,
        weight: f64,
        rationale: String,
    ) -> Candidate {
        let len = length(&line);
        Candidate {
            strategy,
            start: line[0],
            kind: TaskKind::FollowLine {
                line: line.iter().map(|p| self.plane.ll(*p)).collect(),
                altitude_rel_m: self.cfg.altitude_rel_m,
                offsets_m: self.cfg.line_offsets_m.clone(),
                speed_m_s: Some(self.cfg.speed_m_s),
            },
            weight,
            area_m2: len * self.swath_m(),
            length_m: len * self.cfg.line_offsets_m.len().max(1) as f64,
            rationale,
        }
    }

    fn sweep(
        &self,
        strategy: Strategy,
        poly: &Polygon<f64>,
        heading_deg: f64,
        weight: f64,
        rationale: String,
    ) -> Candidate {
        let area = poly.unsigned_area();
        let start = poly
            .exterior()
            .coords()
            .next()
            .map(|c| [c.x, c.y])
            .unwrap_or(self.lkp);
        Candidate {
            strategy,
            start,
            kind: TaskKind::AreaSweep {
                area: self.plane.to_geo_polygon(poly),
                pattern: SweepPattern::Lawnmower {
                    spacing_m: self.spacing_m,
                    heading_deg: heading_deg.rem_euclid(180.0),
                },
                altitude_rel_m: self.cfg.altitude_rel_m,
                speed_m_s: Some(self.cfg.speed_m_s),
            },
            weight,
            area_m2: area,
            length_m: area / self.spacing_m + 2.0 * area.sqrt(),
            rationale,
        }
    }

    /// Lines searched outward from the LKP: a line passing near the LKP is split there and
    /// followed both ways; others start at their end nearer the LKP. Chunks further along get
    /// less weight; a chunk leading downhill gets more ("downhill first").
    fn lines_from_lkp(
        &self,
        strategy: Strategy,
        lines: &[(Vec<Xy>, f64, String)],
    ) -> Vec<Candidate> {
        let attach = self.rings.p25_m.max(300.0);
        let mut out = Vec::new();
        for (line, base, label) in lines {
            for piece in clip(self.fence, line) {
                let (k, dk) = piece
                    .iter()
                    .enumerate()
                    .map(|(i, p)| (i, dist(*p, self.lkp)))
                    .fold((0, f64::MAX), |a, b| if b.1 < a.1 { b } else { a });
                let mut dirs: Vec<Vec<Xy>> = Vec::new();
                if dk <= attach && k > 0 && k + 1 < piece.len() {
                    dirs.push(piece[k..].to_vec());
                    let mut back = piece[..=k].to_vec();
                    back.reverse();
                    dirs.push(back);
                } else {
                    let mut p = piece.clone();
                    if dist(p[p.len() - 1], self.lkp) < dist(p[0], self.lkp) {
                        p.reverse();
                    }
                    dirs.push(p);
                }
                for d in dirs {
                    let d0 = dist(d[0], self.lkp);
                    let mut along = 0.0;
                    for c in chunk(&d, self.max_line_m()) {
                        let slope = match (self.elevation(c[0]), self.elevation(c[c.len() - 1])) {
                            (Some(a), Some(b)) if b < a - 2.0 => 1.3,
                            (Some(a), Some(b)) if b > a + 2.0 => 0.8,
                            _ => 1.0,
                        };
                        let w = base * slope * self.decay(d0 + along);
                        let dir = if slope > 1.0 {
                            "downhill"
                        } else if slope < 1.0 {
                            "uphill"
                        } else {
                            "level"
                        };
                        let why = format!(
                            "{strategy} search: follow {label} {dir}, {:.0} m from the LKP along the line",
                            d0 + along
                        );
                        along += length(&c);
                        out.push(self.follow(strategy, c, w, why));
                    }
                }
            }
        }
        out
    }

    /// Region: rings from the LKP at the profile's 25/50/75/95 % distances, holding 25/25/25/20
    /// % of the probability, cut into annular cells small enough for one task and swept by
    /// lawnmower; each cell's weight is its ring's mass × its share of the ring's area.
    pub fn region(&self) -> Vec<Candidate> {
        let r = self.rings;
        let rings = [
            (0.0, r.p25_m, 0.25),
            (r.p25_m, r.p50_m, 0.25),
            (r.p50_m, r.p75_m, 0.25),
            (r.p75_m, r.p95_m, 0.20),
        ];
        let a_max = self.max_area_m2();
        let band = a_max.sqrt().max(150.0);
        // A person on foot is not out in a lake or the sea: open water is left out of the
        // cells (the sweep along a cell's shore edge still sees the near-shore water), so
        // drones do not spend the ring's time over a bay (issue 19: 15-24 % of airborne time
        // over open sea on a shore map).
        let open_water = geo::MultiPolygon::new(
            self.map
                .lakes
                .iter()
                .map(|l| self.plane.area(l))
                .filter(|p| p.unsigned_area() > self.cfg.small_water_m2)
                .collect(),
        );
        let mut out = Vec::new();
        for (ri, (r0, r1, mass)) in rings.into_iter().enumerate() {
            if r1 <= r0 {
                continue;
            }
            let ring_area = std::f64::consts::PI * (r1 * r1 - r0 * r0);
            let nb = ((r1 - r0) / band).ceil().max(1.0) as usize;
            for b in 0..nb {
                let a = r0 + (r1 - r0) * b as f64 / nb as f64;
                let c = r0 + (r1 - r0) * (b + 1) as f64 / nb as f64;
                let band_area = std::f64::consts::PI * (c * c - a * a);
                let ns = (band_area / a_max).ceil().max(1.0) as usize;
                for s in 0..ns {
                    let t0 = std::f64::consts::TAU * s as f64 / ns as f64;
                    let t1 = std::f64::consts::TAU * (s + 1) as f64 / ns as f64;
                    let cell = sector(self.lkp, a, c, t0, t1);
                    let mut inside = cell.intersection(self.fence);
                    if !open_water.0.is_empty() {
                        inside = inside.difference(&open_water);
                    }
                    for piece in inside.0 {
                        let area = piece.unsigned_area();
                        if area < 0.02 * a_max {
                            continue;
                        }
                        let mid = (t0 + t1) / 2.0;
                        // Tracks along the arc: compass bearing of the tangent.
                        let heading = (90.0 - mid.to_degrees()) + 90.0;
                        let why = format!(
                            "Region search: ring {} ({:.0}-{:.0} m from the LKP, {:.0} % of finds), cell {}/{}",
                            ri + 1,
                            r0,
                            r1,
                            mass * 100.0,
                            s + 1,
                            ns
                        );
                        out.push(self.sweep(
                            Strategy::Region,
                            &piece,
                            heading,
                            mass * area / ring_area,
                            why,
                        ));
                    }
                }
            }
        }
        out
    }

    /// Trail: trails (and, with less weight, roads) followed from the LKP both ways.
    pub fn trail(&self) -> Vec<Candidate> {
        let name = |i: usize, kind: &str| format!("{kind} {}", i + 1);
        let mut lines: Vec<(Vec<Xy>, f64, String)> = self
            .map
            .trails
            .iter()
            .enumerate()
            .map(|(i, t)| (self.plane.line(t), 1.0, name(i, "trail")))
            .collect();
        lines.extend(
            self.map
                .roads
                .iter()
                .enumerate()
                .map(|(i, t)| (self.plane.line(t), 0.6, name(i, "road"))),
        );
        self.lines_from_lkp(Strategy::Trail, &lines)
    }

    /// Waterways: shorelines and streams followed from the LKP; small water bodies swept.
    pub fn waterways(&self) -> Vec<Candidate> {
        let mut lines: Vec<(Vec<Xy>, f64, String)> = Vec::new();
        for (i, shore) in self.map.shorelines.iter().enumerate() {
            let ring = self.plane.line(shore);
            // Start the ring at the point nearest the LKP and go both ways round.
            let k = ring
                .iter()
                .enumerate()
                .map(|(i, p)| (i, dist(*p, self.lkp)))
                .fold((0, f64::MAX), |a, b| if b.1 < a.1 { b } else { a })
                .0;
            let closed = ring.len() > 2 && dist(ring[0], ring[ring.len() - 1]) < 1.0;
            if closed {
                let mut rot: Vec<Xy> = ring[k..ring.len() - 1].to_vec();
                rot.extend_from_slice(&ring[..=k]);
                let m = rot.len() / 2;
                let first = rot[..=m].to_vec();
                let mut second = rot[m..].to_vec();
                second.reverse();
                lines.push((first, 1.2, format!("shoreline {}", i + 1)));
                lines.push((second, 1.2, format!("shoreline {}", i + 1)));
            } else {
                lines.push((ring, 1.2, format!("shoreline {}", i + 1)));
            }
        }
        for (i, s) in self.map.streams.iter().enumerate() {
            lines.push((self.plane.line(s), 1.0, format!("stream {}", i + 1)));
        }
        let mut out = self.lines_from_lkp(Strategy::Waterways, &lines);
        let a_max = self.max_area_m2();
        for (i, lake) in self.map.lakes.iter().enumerate() {
            let poly = self.plane.area(lake);
            let area = poly.unsigned_area();
            if area > self.cfg.small_water_m2 {
                continue;
            }
            for piece in poly.intersection(self.fence).0 {
                let pa = piece.unsigned_area();
                let parts = (pa / a_max).ceil().max(1.0) as usize;
                for strip in strips(&piece, parts) {
                    let centre = centroid(&strip);
                    let w = 0.8 * self.decay(dist(centre, self.lkp)) * strip.unsigned_area()
                        / area.max(1.0);
                    let why = format!(
                        "Waterways search: sweep water body {} ({:.1} ha), {:.0} m from the LKP",
                        i + 1,
                        area / 1e4,
                        dist(centre, self.lkp)
                    );
                    out.push(self.sweep(Strategy::Waterways, &strip, 0.0, w, why));
                }
            }
        }
        out
    }

    /// Shelter: orbit every structure inside the fence; shelters first, nearer first.
    pub fn shelter(&self) -> Vec<Candidate> {
        // Structures close together (a town's buildings, a campground) are one orbit round
        // the group, not one per building: overlapping orbits fly the same ground again
        // (issue 19: a real map has thousands of buildings).
        let r0 = self.cfg.orbit_radius_m;
        // Leader clustering, nearest the LKP first: a structure within two orbit radii of a
        // group's first member joins that group (deterministic, and a group stays small).
        let join = 2.0 * r0;
        let mut order: Vec<(f64, &super::map::Structure)> = self
            .map
            .structures
            .iter()
            .map(|s| (dist(self.plane.xy(s.location), self.lkp), s))
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut groups: Vec<(Xy, Vec<&super::map::Structure>)> = Vec::new();
        for (_, s) in order {
            let c = self.plane.xy(s.location);
            match groups.iter_mut().find(|(lead, _)| dist(*lead, c) < join) {
                Some((_, members)) => members.push(s),
                None => groups.push((c, vec![s])),
            }
        }
        let mut out = Vec::new();
        for (_, members) in &groups {
            let pts: Vec<Xy> = members.iter().map(|s| self.plane.xy(s.location)).collect();
            let n = pts.len() as f64;
            let c = [
                pts.iter().map(|p| p[0]).sum::<f64>() / n,
                pts.iter().map(|p| p[1]).sum::<f64>() / n,
            ];
            let spread = pts.iter().map(|p| dist(*p, c)).fold(0.0, f64::max);
            let r = (spread + r0 * 0.5).clamp(r0, 3.0 * r0);
            let ring_inside = (0..8).all(|k| {
                let a = k as f64 * std::f64::consts::FRAC_PI_4;
                self.fence
                    .contains(&geo::Point::new(c[0] + r * a.cos(), c[1] + r * a.sin()))
            });
            if !ring_inside {
                continue;
            }
            let d = dist(c, self.lkp);
            let shelter = members.iter().any(|s| s.shelter);
            // More buildings, more places to be, with diminishing returns.
            let w = if shelter { 1.5 } else { 1.0 } * self.decay(d) * (1.0 + n.ln());
            let len = std::f64::consts::TAU * r * self.cfg.orbit_turns;
            let first = members[0];
            let label = first.name.clone().unwrap_or_else(|| first.category.clone());
            let what = if members.len() == 1 {
                format!("{label} ({})", first.category)
            } else {
                format!("{} structures round {label}", members.len())
            };
            out.push(Candidate {
                strategy: Strategy::Shelter,
                kind: TaskKind::Orbit {
                    center: self.plane.ll(c),
                    radius_m: r,
                    altitude_rel_m: self.cfg.altitude_rel_m,
                    turns: self.cfg.orbit_turns,
                },
                weight: w,
                area_m2: std::f64::consts::PI * (r + self.cfg.footprint_width_m() / 2.0).powi(2),
                length_m: len,
                start: [c[0] + r, c[1]],
                rationale: format!("Shelter search: orbit {what}, {d:.0} m from the LKP"),
            });
        }
        out
    }

    /// Contour: contour lines within the band of the LKP's elevation, nearest level first.
    pub fn contour(&self) -> Vec<Candidate> {
        let Some(z0) = self.lkp_elevation_m else {
            return Vec::new();
        };
        let band = self.cfg.contour_band_m;
        let lines: Vec<(Vec<Xy>, f64, String)> = self
            .map
            .contours
            .iter()
            .filter(|(z, _)| (z - z0).abs() <= band)
            .map(|(z, l)| {
                (
                    self.plane.line(l),
                    (-(z - z0).abs() / band).exp(),
                    format!("the {z:.0} m contour"),
                )
            })
            .collect();
        self.lines_from_lkp(Strategy::Contour, &lines)
    }
}

fn spread(offsets: &[f64]) -> f64 {
    let (lo, hi) = offsets
        .iter()
        .fold((0.0f64, 0.0f64), |(a, b), &o| (a.min(o), b.max(o)));
    hi - lo
}

fn centroid(p: &Polygon<f64>) -> Xy {
    use geo::Centroid;
    p.centroid().map(|c| [c.x(), c.y()]).unwrap_or([0.0, 0.0])
}

/// An annular sector (angles in radians from east, counter-clockwise).
fn sector(c: Xy, r0: f64, r1: f64, t0: f64, t1: f64) -> Polygon<f64> {
    let steps = (((t1 - t0) / 10f64.to_radians()).ceil() as usize).max(2);
    let mut pts = Vec::new();
    for k in 0..=steps {
        let t = t0 + (t1 - t0) * k as f64 / steps as f64;
        pts.push(to_coord([c[0] + r1 * t.cos(), c[1] + r1 * t.sin()]));
    }
    if r0 < 1.0 {
        pts.push(to_coord(c));
    } else {
        for k in (0..=steps).rev() {
            let t = t0 + (t1 - t0) * k as f64 / steps as f64;
            pts.push(to_coord([c[0] + r0 * t.cos(), c[1] + r0 * t.sin()]));
        }
    }
    Polygon::new(LineString::from(pts), vec![])
}

/// Cuts a polygon into `n` strips across its longer bounding-box side.
fn strips(p: &Polygon<f64>, n: usize) -> Vec<Polygon<f64>> {
    use geo::BoundingRect;
    let Some(b) = p.bounding_rect() else {
        return vec![];
    };
    if n <= 1 {
        return vec![p.clone()];
    }
    let (w, h) = (b.width(), b.height());
    let mut out = Vec::new();
    for i in 0..n {
        let (f0, f1) = (i as f64 / n as f64, (i + 1) as f64 / n as f64);
        let rect = if w >= h {
            geo::Rect::new(
                Coord {
                    x: b.min().x + w * f0,
                    y: b.min().y,
                },
                Coord {
                    x: b.min().x + w * f1,
                    y: b.max().y,
                },
            )
        } else {
            geo::Rect::new(
                Coord {
                    x: b.min().x,
                    y: b.min().y + h * f0,
                },
                Coord {
                    x: b.max().x,
                    y: b.min().y + h * f1,
                },
            )
        };
        out.extend(p.intersection(&rect.to_polygon()).0);
    }
    out
}
