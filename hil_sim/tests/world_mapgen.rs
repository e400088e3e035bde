//! The deterministic generator of the committed maps under `knowledge_base/scenarios/maps/`
//! (and the lost-girl mission that is placed on the Rocky Mountain map's geometry).
//!
//! The maps are synthetic but modelled on the paper's settings (Sec. 5): terrain from an
//! analytic function (regional slope, lake bowls, stream valleys, gentle hummocks) sampled
//! into an elevation grid; contours traced from that grid by marching squares; trails, roads
//! and streams as Catmull-Rom splines through hand-placed control points with a deterministic
//! meander; lakes and land cover as irregular blobs. Regenerate with
//! `cargo test -p cairn-sim --test world_mapgen -- --ignored`; the normal test run only checks
//! that the generator still reproduces the committed files byte for byte.

#![allow(clippy::unwrap_used, clippy::expect_used)]
// test fixtures: a panic is a test failure

// Phases use 6.28 rather than TAU: they are arbitrary, and changing them would change the
// committed maps.
#![allow(clippy::approx_constant)]

use serde_json::{Value, json};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::PathBuf;

type P = (f64, f64);
/// A grid edge: (0 = horizontal, 1 = vertical, row, column).
type Edge = (u8, usize, usize);

/// Local metres <-> lon/lat around an origin (equirectangular with the WGS84 metre-per-degree
/// series; ample for generating data a few km across).
struct Frame {
    lat0: f64,
    lon0: f64,
    m_lat: f64,
    m_lon: f64,
}

impl Frame {
    fn new(lat0: f64, lon0: f64) -> Self {
        let phi = lat0.to_radians();
        Frame {
            lat0,
            lon0,
            m_lat: 111_132.92 - 559.82 * (2.0 * phi).cos() + 1.175 * (4.0 * phi).cos(),
            m_lon: 111_412.84 * phi.cos() - 93.5 * (3.0 * phi).cos(),
        }
    }
    fn ll(&self, p: P) -> (f64, f64) {
        (self.lat0 + p.1 / self.m_lat, self.lon0 + p.0 / self.m_lon)
    }
    fn pos(&self, p: P) -> Value {
        let (lat, lon) = self.ll(p);
        json!([round(lon, 7), round(lat, 7)])
    }
    fn line(&self, pts: &[P]) -> Value {
        Value::Array(pts.iter().map(|p| self.pos(*p)).collect())
    }
    fn ring(&self, pts: &[P]) -> Value {
        let mut v: Vec<Value> = pts.iter().map(|p| self.pos(*p)).collect();
        v.push(self.pos(pts[0]));
        json!([v])
    }
}

fn round(v: f64, d: i32) -> f64 {
    let k = 10f64.powi(d);
    (v * k).round() / k
}

/// Tiny deterministic generator for phases (no dependency on rand's stream stability).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn spline(ctrl: &[P], step: f64) -> Vec<P> {
    let mut out = vec![ctrl[0]];
    for i in 0..ctrl.len() - 1 {
        let p0 = if i == 0 { ctrl[0] } else { ctrl[i - 1] };
        let (p1, p2) = (ctrl[i], ctrl[i + 1]);
        let p3 = if i + 2 < ctrl.len() { ctrl[i + 2] } else { p2 };
        let len = ((p2.0 - p1.0).powi(2) + (p2.1 - p1.1).powi(2)).sqrt();
        let n = (len / step).ceil().max(1.0) as usize;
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

/// Lateral meander: perpendicular offsets from two sines of the along-track distance; the
/// ends stay put so junctions still meet.
fn meander(pts: &[P], amp: f64, seed: u64) -> Vec<P> {
    let mut r = Lcg(seed);
    let (ph1, ph2) = (r.next() * 6.28, r.next() * 6.28);
    let total: f64 = pts.windows(2).map(|w| dist(w[0], w[1])).sum();
    let mut s = 0.0;
    let mut out = Vec::with_capacity(pts.len());
    for i in 0..pts.len() {
        if i > 0 {
            s += dist(pts[i - 1], pts[i]);
        }
        let (a, b) = (pts[i.saturating_sub(1)], pts[(i + 1).min(pts.len() - 1)]);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let l = (dx * dx + dy * dy).sqrt().max(1e-9);
        let taper = (s / 60.0).min(1.0).min((total - s) / 60.0).max(0.0);
        let o = taper * amp * ((s / 47.0 + ph1).sin() + 0.5 * (s / 19.0 + ph2).sin());
        out.push((pts[i].0 - dy / l * o, pts[i].1 + dx / l * o));
    }
    out
}

fn dist(a: P, b: P) -> f64 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
}

/// An irregular closed outline (without the repeated first vertex).
fn blob(c: P, rx: f64, ry: f64, rot_deg: f64, rough: f64, n: usize, seed: u64) -> Vec<P> {
    let mut r = Lcg(seed);
    let ph: Vec<f64> = (0..3).map(|_| r.next() * 6.28).collect();
    let (sr, cr) = rot_deg.to_radians().sin_cos();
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

fn dist_to_line(line: &[P], p: P) -> f64 {
    line.windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let (dx, dy) = (b.0 - a.0, b.1 - a.1);
            let t = (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / (dx * dx + dy * dy).max(1e-12))
                .clamp(0.0, 1.0);
            dist(p, (a.0 + t * dx, a.1 + t * dy))
        })
        .fold(f64::MAX, f64::min)
}

/// Scales an outline about its centre by a distance offset (for a trail around a lake).
fn offset_ring(ring: &[P], by: f64) -> Vec<P> {
    let n = ring.len() as f64;
    let c = (
        ring.iter().map(|p| p.0).sum::<f64>() / n,
        ring.iter().map(|p| p.1).sum::<f64>() / n,
    );
    ring.iter()
        .map(|p| {
            let d = dist(*p, c).max(1e-9);
            (
                c.0 + (p.0 - c.0) * (d + by) / d,
                c.1 + (p.1 - c.1) * (d + by) / d,
            )
        })
        .collect()
}

struct Grid {
    half: f64,
    n: usize,
    z: Vec<f64>,
}

impl Grid {
    fn coord(&self, i: usize) -> f64 {
        -self.half + 2.0 * self.half * i as f64 / (self.n - 1) as f64
    }
    fn sample(half: f64, n: usize, f: &dyn Fn(P) -> f64) -> Grid {
        let mut g = Grid {
            half,
            n,
            z: Vec::new(),
        };
        for r in 0..n {
            for c in 0..n {
                g.z.push(round(f((g.coord(c), g.coord(r))), 1));
            }
        }
        g
    }
    /// Marching squares at `level`, segments chained into polylines.
    fn contour(&self, level: f64) -> Vec<Vec<P>> {
        let n = self.n;
        let z = |r: usize, c: usize| self.z[r * n + c];
        // Edge keys: (0, r, c) horizontal (r,c)-(r,c+1); (1, r, c) vertical (r,c)-(r+1,c).
        let point = |k: Edge| -> P {
            let (a, b) = if k.0 == 0 {
                ((k.1, k.2), (k.1, k.2 + 1))
            } else {
                ((k.1, k.2), (k.1 + 1, k.2))
            };
            let (za, zb) = (z(a.0, a.1), z(b.0, b.1));
            let t = ((level - za) / (zb - za)).clamp(0.0, 1.0);
            let pa = (self.coord(a.1), self.coord(a.0));
            let pb = (self.coord(b.1), self.coord(b.0));
            (pa.0 + t * (pb.0 - pa.0), pa.1 + t * (pb.1 - pa.1))
        };
        let mut segs: Vec<(Edge, Edge)> = Vec::new();
        for r in 0..n - 1 {
            for c in 0..n - 1 {
                let b = |zz: f64| (zz > level) as u8;
                let case = b(z(r, c))
                    | b(z(r, c + 1)) << 1
                    | b(z(r + 1, c + 1)) << 2
                    | b(z(r + 1, c)) << 3;
                let (s, e, nn, w) = ((0, r, c), (1, r, c + 1), (0, r + 1, c), (1, r, c));
                let pairs: &[(Edge, Edge)] = match case {
                    1 | 14 => &[(w, s)],
                    2 | 13 => &[(s, e)],
                    3 | 12 => &[(w, e)],
                    4 | 11 => &[(e, nn)],
                    5 => &[(w, nn), (s, e)],
                    6 | 9 => &[(s, nn)],
                    7 | 8 => &[(w, nn)],
                    10 => &[(w, s), (e, nn)],
                    _ => &[],
                };
                segs.extend_from_slice(pairs);
            }
        }
        let mut at: HashMap<(u8, usize, usize), Vec<usize>> = HashMap::new();
        for (i, s) in segs.iter().enumerate() {
            at.entry(s.0).or_default().push(i);
            at.entry(s.1).or_default().push(i);
        }
        let mut used = vec![false; segs.len()];
        let mut lines = Vec::new();
        for start in 0..segs.len() {
            if used[start] {
                continue;
            }
            used[start] = true;
            let mut chain = std::collections::VecDeque::from([segs[start].0, segs[start].1]);
            for forward in [true, false] {
                loop {
                    let end = if forward { chain.back() } else { chain.front() };
                    let Some(&end) = end else { break };
                    let next = at[&end].iter().copied().find(|&i| !used[i]);
                    let Some(i) = next else { break };
                    used[i] = true;
                    let other = if segs[i].0 == end {
                        segs[i].1
                    } else {
                        segs[i].0
                    };
                    if forward {
                        chain.push_back(other);
                    } else {
                        chain.push_front(other);
                    }
                }
            }
            if chain.len() >= 6 {
                lines.push(chain.into_iter().map(point).collect());
            }
        }
        lines.sort_by_key(|l: &Vec<P>| std::cmp::Reverse(l.len()));
        lines
    }
}

struct MapBuilder {
    frame: Frame,
    features: Vec<Value>,
}

impl MapBuilder {
    fn add(&mut self, kind: &str, name: Option<&str>, geometry: Value, extra: Value) {
        let mut props = serde_json::Map::new();
        props.insert("kind".into(), json!(kind));
        if let Some(n) = name {
            props.insert("name".into(), json!(n));
        }
        if let Value::Object(m) = extra {
            props.extend(m);
        }
        self.features
            .push(json!({"type": "Feature", "properties": props, "geometry": geometry}));
    }
    fn line(&mut self, kind: &str, name: &str, pts: &[P], extra: Value) {
        let g = json!({"type": "LineString", "coordinates": self.frame.line(pts)});
        self.add(kind, Some(name), g, extra);
    }
    fn poly(&mut self, kind: &str, name: Option<&str>, pts: &[P], extra: Value) {
        let g = json!({"type": "Polygon", "coordinates": self.frame.ring(pts)});
        self.add(kind, name, g, extra);
    }
    fn point(&mut self, kind: &str, name: &str, p: P, extra: Value) {
        let g = json!({"type": "Point", "coordinates": self.frame.pos(p)});
        self.add(kind, Some(name), g, extra);
    }
    fn grid_and_contours(&mut self, grid: &Grid, interval: f64) {
        let h = grid.half;
        let corners = [(-h, -h), (h, -h), (h, h), (-h, h)];
        let g = json!({"type": "Polygon", "coordinates": self.frame.ring(&corners)});
        let extra = json!({"rows": grid.n, "cols": grid.n, "elevations_m": grid.z});
        self.add("elevation_grid", Some("terrain"), g, extra);
        let (lo, hi) = grid
            .z
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &z| (a.min(z), b.max(z)));
        let mut level = (lo / interval).ceil() * interval;
        while level < hi {
            for l in grid.contour(level) {
                let g = json!({"type": "LineString", "coordinates": self.frame.line(&l)});
                self.add("contour", None, g, json!({"elevation_m": level}));
            }
            level += interval;
        }
    }
    fn write(self, name: &str, source: &str, eco: &str, terrain: &str) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{{\"type\":\"FeatureCollection\",\"name\":{},\"source\":{},\"eco_region\":\"{eco}\",\"terrain\":\"{terrain}\",\"features\":[",
            json!(name),
            json!(source)
        );
        for (i, f) in self.features.iter().enumerate() {
            s.push_str(&f.to_string());
            s.push_str(if i + 1 < self.features.len() {
                ",\n"
            } else {
                "\n"
            });
        }
        s.push_str("]}\n");
        s
    }
}

fn hummocks(p: P, amp: f64, seed: u64) -> f64 {
    let mut r = Lcg(seed);
    let mut z = 0.0;
    for k in 0..4 {
        let (a, ph) = (r.next() * 6.28, r.next() * 6.28);
        let wl = 500.0 + 250.0 * k as f64;
        z += amp / (k as f64 + 1.0) * ((p.0 * a.cos() + p.1 * a.sin()) / wl * 6.28 + ph).sin();
    }
    z
}

/// Sets grid cells inside each lake to the lake's level (its lowest shore elevation).
fn flatten_lakes(grid: &mut Grid, lakes: &[Vec<P>], f: &dyn Fn(P) -> f64) -> Vec<f64> {
    let levels: Vec<f64> = lakes
        .iter()
        .map(|l| l.iter().map(|p| f(*p)).fold(f64::MAX, f64::min))
        .collect();
    for r in 0..grid.n {
        for c in 0..grid.n {
            let p = (grid.coord(c), grid.coord(r));
            for (l, lv) in lakes.iter().zip(&levels) {
                if inside(l, p) {
                    grid.z[r * grid.n + c] = round(*lv, 1);
                }
            }
        }
    }
    levels
}

struct Generated {
    geojson: String,
    mission: Option<String>,
}

const SYNTH: &str = "CAIRN synthetic terrain (hil_sim/tests/world_mapgen.rs), modelled on";

fn rocky_lake() -> Generated {
    // Origin: Bear Lake, Rocky Mountain National Park (about 40.3133 N, 105.6480 W, 2880 m).
    let frame = Frame::new(40.3133, -105.6480);
    let lake = blob((0.0, 0.0), 170.0, 115.0, 15.0, 0.12, 72, 11);
    let nymph = blob((-760.0, -390.0), 75.0, 55.0, 30.0, 0.15, 36, 12);
    let dream = blob((-1650.0, -960.0), 260.0, 55.0, 28.0, 0.10, 48, 13);
    let bierstadt = blob((1550.0, 2020.0), 150.0, 120.0, -10.0, 0.15, 48, 14);
    let lakes = vec![
        lake.clone(),
        nymph.clone(),
        dream.clone(),
        bierstadt.clone(),
    ];
    let inlet = meander(
        &spline(
            &[
                (-1420.0, -850.0),
                (-1150.0, -640.0),
                (-830.0, -420.0),
                (-690.0, -360.0),
                (-450.0, -230.0),
                (-175.0, -40.0),
            ],
            12.0,
        ),
        6.0,
        21,
    );
    let outlet = meander(
        &spline(
            &[
                (150.0, 70.0),
                (420.0, 330.0),
                (760.0, 520.0),
                (1200.0, 760.0),
                (1700.0, 1100.0),
                (2150.0, 1500.0),
                (2500.0, 1800.0),
            ],
            12.0,
        ),
        8.0,
        22,
    );
    let glacier_creek = meander(
        &spline(
            &[
                (-1200.0, -2500.0),
                (-600.0, -2000.0),
                (200.0, -1650.0),
                (900.0, -1250.0),
                (1600.0, -900.0),
                (2100.0, -500.0),
                (2500.0, -300.0),
            ],
            12.0,
        ),
        10.0,
        23,
    );
    let chaos_creek = meander(
        &spline(
            &[
                (-2500.0, -1500.0),
                (-2000.0, -1600.0),
                (-1400.0, -1850.0),
                (-900.0, -2150.0),
                (-600.0, -2000.0),
            ],
            12.0,
        ),
        8.0,
        24,
    );
    let streams = vec![
        inlet.clone(),
        outlet.clone(),
        glacier_creek.clone(),
        chaos_creek.clone(),
    ];
    let terrain = |p: P| -> f64 {
        let u = -(0.75 * p.0 + 0.66 * p.1);
        let mut z = 2880.0 + 0.07 * u + 0.000_025 * u.max(0.0).powi(2);
        z -= 22.0 * (-(p.0 * p.0 + p.1 * p.1) / (2.0 * 280.0f64.powi(2))).exp();
        for s in &streams {
            let d = dist_to_line(s, p);
            z -= 9.0 * (-(d * d) / (2.0 * 70.0f64.powi(2))).exp();
        }
        z + hummocks(p, 6.0, 7)
    };
    let mut grid = Grid::sample(2500.0, 101, &terrain);
    flatten_lakes(&mut grid, &lakes, &terrain);

    let mut m = MapBuilder {
        frame,
        features: Vec::new(),
    };
    let cover = |c: &str, canopy: f64| json!({"cover": c, "canopy": canopy});
    m.poly(
        "landcover",
        Some("Subalpine spruce-fir forest"),
        &[
            (-2500.0, -2500.0),
            (2500.0, -2500.0),
            (2500.0, 2500.0),
            (-2500.0, 2500.0),
        ],
        cover("forest", 0.65),
    );
    m.poly(
        "landcover",
        Some("Aspen and lodgepole stand"),
        &blob((900.0, 800.0), 450.0, 300.0, 35.0, 0.2, 40, 31),
        cover("forest", 0.4),
    );
    m.poly(
        "landcover",
        Some("Lakeshore openings"),
        &blob((0.0, 0.0), 240.0, 185.0, 15.0, 0.1, 60, 32),
        cover("open", 0.2),
    );
    m.poly(
        "landcover",
        Some("Willow carr on the inlet"),
        &blob((-470.0, -240.0), 230.0, 70.0, 33.0, 0.2, 36, 33),
        cover("shrub", 0.15),
    );
    m.poly(
        "landcover",
        Some("Trailhead clearing"),
        &blob((290.0, 0.0), 120.0, 75.0, 20.0, 0.1, 36, 34),
        cover("open", 0.02),
    );
    m.poly(
        "landcover",
        Some("Talus below Hallett Peak"),
        &blob((-1900.0, -1750.0), 650.0, 480.0, 40.0, 0.25, 48, 35),
        cover("rock", 0.02),
    );
    m.poly(
        "landcover",
        Some("Flattop shoulder"),
        &blob((-2050.0, 1600.0), 550.0, 420.0, -20.0, 0.25, 48, 36),
        cover("rock", 0.05),
    );
    m.poly(
        "landcover",
        Some("Bierstadt moraine meadow"),
        &blob((1300.0, 1750.0), 380.0, 260.0, 10.0, 0.2, 40, 37),
        cover("open", 0.0),
    );
    m.poly(
        "landcover",
        Some("Glacier Gorge meadow"),
        &blob((1800.0, -1100.0), 300.0, 180.0, 30.0, 0.2, 40, 38),
        cover("shrub", 0.1),
    );
    m.poly("lake", Some("Bear Lake"), &lake, json!({}));
    m.poly("lake", Some("Nymph Lake"), &nymph, json!({}));
    m.poly("lake", Some("Dream Lake"), &dream, json!({}));
    m.poly("lake", Some("Bierstadt Lake"), &bierstadt, json!({}));
    m.line(
        "waterway",
        "Bear Lake inlet (Tyndall Creek)",
        &inlet,
        json!({}),
    );
    m.line("waterway", "Bear Lake outlet", &outlet, json!({}));
    m.line("waterway", "Glacier Creek", &glacier_creek, json!({}));
    m.line("waterway", "Chaos Creek", &chaos_creek, json!({}));
    let dirt = json!({"surface": "dirt"});
    let mut loop_ring = offset_ring(&lake, 30.0);
    loop_ring.push(loop_ring[0]);
    m.line(
        "trail",
        "Bear Lake Loop",
        &meander(&loop_ring, 3.0, 41),
        json!({"surface": "sand"}),
    );
    let trails: [(&str, &[P], u64); 6] = [
        (
            "Dream Lake Trail",
            &[
                (215.0, -55.0),
                (80.0, -160.0),
                (-150.0, -250.0),
                (-430.0, -300.0),
                (-600.0, -330.0),
                (-740.0, -300.0),
                (-1000.0, -460.0),
                (-1300.0, -700.0),
                (-1480.0, -850.0),
            ],
            42,
        ),
        (
            "Flattop Mountain Trail",
            &[
                (80.0, 150.0),
                (-100.0, 400.0),
                (-400.0, 600.0),
                (-700.0, 560.0),
                (-900.0, 800.0),
                (-1200.0, 900.0),
                (-1600.0, 1100.0),
                (-2100.0, 1300.0),
                (-2450.0, 1500.0),
            ],
            43,
        ),
        (
            "Bierstadt Lake Trail",
            &[
                (250.0, 50.0),
                (500.0, 300.0),
                (700.0, 700.0),
                (820.0, 1100.0),
                (1000.0, 1500.0),
                (1250.0, 1800.0),
                (1420.0, 1930.0),
            ],
            44,
        ),
        (
            "Glacier Gorge Trail",
            &[
                (260.0, -120.0),
                (500.0, -450.0),
                (800.0, -700.0),
                (1200.0, -900.0),
                (1600.0, -1000.0),
                (2000.0, -1300.0),
                (2300.0, -1600.0),
                (2450.0, -2100.0),
            ],
            45,
        ),
        (
            "Lake Haiyaha Trail",
            &[
                (-1300.0, -700.0),
                (-1150.0, -1000.0),
                (-900.0, -1300.0),
                (-300.0, -1420.0),
                (400.0, -1200.0),
                (800.0, -700.0),
            ],
            46,
        ),
        (
            "Mill Creek cutoff",
            &[
                (700.0, 700.0),
                (1100.0, 520.0),
                (1500.0, 380.0),
                (1900.0, 150.0),
                (2450.0, 60.0),
            ],
            47,
        ),
    ];
    for (name, ctrl, seed) in trails {
        m.line(
            "trail",
            name,
            &meander(&spline(ctrl, 10.0), 5.0, seed),
            dirt.clone(),
        );
    }
    let road = meander(
        &spline(
            &[
                (340.0, 10.0),
                (600.0, 100.0),
                (1000.0, -50.0),
                (1400.0, 150.0),
                (1800.0, 500.0),
                (2200.0, 700.0),
                (2500.0, 1000.0),
            ],
            15.0,
        ),
        6.0,
        48,
    );
    m.line("road", "Bear Lake Road", &road, json!({"surface": "paved"}));
    m.poly(
        "structure",
        Some("Bear Lake trailhead parking lot"),
        &blob((290.0, 0.0), 75.0, 38.0, 20.0, 0.0, 4, 0),
        json!({"category": "parking"}),
    );
    m.point(
        "structure",
        "Bear Lake trailhead kiosk",
        (215.0, -45.0),
        json!({"category": "trailhead"}),
    );
    m.point(
        "shelter",
        "Bear Lake restrooms",
        (250.0, 55.0),
        json!({"category": "restroom"}),
    );
    m.point(
        "structure",
        "Bear Lake ranger station",
        (335.0, 62.0),
        json!({"category": "ranger_station"}),
    );
    m.point(
        "shelter",
        "Glacier Gorge junction privy",
        (2290.0, -1570.0),
        json!({"category": "restroom"}),
    );
    m.point(
        "shelter",
        "Flattop emergency cache cabin",
        (-1250.0, 960.0),
        json!({"category": "cabin"}),
    );
    m.point(
        "shelter",
        "Old ranger patrol cabin",
        (1680.0, -320.0),
        json!({"category": "cabin"}),
    );
    m.point(
        "shelter",
        "Bierstadt Lake lean-to",
        (1380.0, 1880.0),
        json!({"category": "lean_to"}),
    );
    m.grid_and_contours(&grid, 20.0);
    let geojson = m.write(
        "Rocky Mountain lake (Bear Lake area)",
        &format!("{SYNTH} the Bear Lake area, Rocky Mountain National Park, Colorado (paper Sec. 5, Fig. 6)"),
        "temperate",
        "mountainous",
    );

    // The lost-girl mission (paper Sec. 5): positions derived from this geometry.
    let f = Frame::new(40.3133, -105.6480);
    let shore = |deg: f64, by: f64| -> P {
        // The lake vertex nearest the bearing, pushed `by` metres outward (negative: inward).
        let i = ((deg.rem_euclid(360.0)) / 360.0 * lake.len() as f64).round() as usize % lake.len();
        offset_ring(&lake, by)[i]
    };
    let lkp = (290.0, 0.0);
    let home = (300.0, 25.0);
    let doll = (205.0, -20.0);
    let spectacles = (320.0, -55.0);
    let loop_south = shore(255.0, 30.0);
    let loop_west = shore(190.0, 30.0);
    let girl = shore(175.0, 6.0);
    let hat = shore(160.0, -12.0);
    let cloth = (-120.0, 240.0);
    let boots = (470.0, -330.0);
    let bicycle = (640.0, 140.0);
    let ll = |p: P| {
        let (lat, lon) = f.ll(p);
        format!("{{ lat = {:.7}, lon = {:.7} }}", lat, lon)
    };
    let tp = |t: f64, p: P| {
        let (lat, lon) = f.ll(p);
        format!("  {{ t_min = {t:.1}, lat = {lat:.7}, lon = {lon:.7} }},\n")
    };
    let clue = |id: &str, p: P, relevant: bool, c_cv: f64, note: &str| {
        let (lat, lon) = f.ll(p);
        format!(
            "\n[[truth.clues]]\nclue = \"{id}\"\nlat = {lat:.7}\nlon = {lon:.7}\nrelevant = {relevant}\nc_cv = {c_cv}\nnote = \"{note}\"\n"
        )
    };
    let fence: Vec<String> = [
        (-2400.0, -2400.0),
        (2400.0, -2400.0),
        (2400.0, 2400.0),
        (-2400.0, 2400.0),
    ]
    .iter()
    .map(|p| format!("  {},\n", ll(*p)))
    .collect();
    let mut t = String::new();
    t.push_str("# The paper's lost-girl mission (Cleland-Huang et al., CAIRN, Sec. 5 and Fig. 6): a small girl\n");
    t.push_str("# is lost near a Rocky Mountain lake, 60 minutes after her last known point at a trailhead\n");
    t.push_str("# parking lot; seven sUAS search. Generated with the map by hil_sim/tests/world_mapgen.rs.\n");
    t.push_str("# Clue c_cv values are those of knowledge_base/scenarios/paper.toml (lost_girl_rockies).\n");
    t.push_str("id = \"lost_girl_bear_lake\"\ntitle = \"Lost girl near a Rocky Mountain lake\"\nmap = \"../maps/rocky_lake.geojson\"\nkb_scenario = \"lost_girl_rockies\"\n");
    t.push_str("source = \"Cleland-Huang et al., CAIRN (2025), Sec. 5 (validation) and Fig. 6\"\n\n[briefing]\nmission = \"lost-girl-bear-lake\"\nprofile = \"child_4_6\"\nage_years = 5\n");
    t.push_str("description = \"A small girl wearing a red hat, yellow shirt, blue shorts, gym shoes and a backpack, carrying a doll and a teddy bear. Last seen 60 minutes ago at the trailhead parking lot above the lake.\"\n");
    let _ = writeln!(
        t,
        "lkp = {}\nminutes_since_lkp = 60.0\ndaylight = \"day\"\ndrones = 7\nhome = {}",
        ll(lkp),
        ll(home)
    );
    let _ = write!(t, "geofence = [\n{}]\n", fence.concat());
    t.push_str("\n[briefing.weather]\ncondition = \"clear\"\ntemperature_c = 16.0\nwind_speed_m_s = 3.0\nwind_from_deg = 250.0\n\n");
    t.push_str("# Hidden from the GCS: she walked past the doll's spot, round the south side of the loop\n# trail and has been playing on the west shore since about 35 minutes.\n");
    let _ = write!(
        t,
        "[truth]\nperson_clue = \"person_lying_shoreline\"\nfinal_location = {}\ntrajectory = [\n",
        ll(girl)
    );
    t.push_str(&tp(0.0, lkp));
    t.push_str(&tp(4.0, doll));
    t.push_str(&tp(14.0, loop_south));
    t.push_str(&tp(28.0, loop_west));
    t.push_str(&tp(35.0, girl));
    t.push_str(&tp(60.0, girl));
    t.push_str("]\n");
    t.push_str(&clue(
        "doll",
        doll,
        true,
        0.85,
        "dropped near the LKP as she left the parking lot",
    ));
    t.push_str(&clue(
        "spectacles",
        spectacles,
        false,
        0.8,
        "old adult reading glasses near the LKP",
    ));
    t.push_str(&clue(
        "red_cloth_in_tree",
        cloth,
        false,
        0.35,
        "red rag in a tree north of the lake; the inspection rejects it",
    ));
    t.push_str(&clue(
        "old_adult_boots",
        boots,
        false,
        0.8,
        "long-weathered work boots in the woods",
    ));
    t.push_str(&clue(
        "bicycle_adult",
        bicycle,
        false,
        0.85,
        "an old adult bicycle by the road",
    ));
    t.push_str(&clue(
        "red_hat_in_water",
        hat,
        true,
        0.85,
        "her red hat, floating a few metres off the west shore",
    ));
    Generated {
        geojson,
        mission: Some(t),
    }
}

fn quarry_ponds() -> Generated {
    // A sand and gravel quarry in the flat glacial outwash of northern Indiana (about 41.729 N,
    // 86.266 W, 225 m), like the DroneResponse quarry demonstrations (paper Sec. 5.2).
    let frame = Frame::new(41.7290, -86.2660);
    let (pc, prx, pry, prot) = ((100.0, -100.0), 720.0, 460.0, 12.0f64);
    let pit = move |p: P| -> f64 {
        let (sr, cr) = prot.to_radians().sin_cos();
        let (x, y) = (p.0 - pc.0, p.1 - pc.1);
        let (u, v) = (x * cr + y * sr, -x * sr + y * cr);
        let rho = ((u / prx).powi(2) + (v / pry).powi(2)).sqrt();
        let f = ((1.08 - rho) / 0.28).clamp(0.0, 1.0);
        // Benches: three terraces with steep faces between them.
        let bench = (f * 3.0).floor() / 3.0 + ((f * 3.0).fract().powi(4)) / 3.0;
        bench.min(1.0)
    };
    let ponds = vec![
        blob((-250.0, -150.0), 165.0, 90.0, 20.0, 0.15, 48, 51),
        blob((260.0, -40.0), 120.0, 70.0, -15.0, 0.15, 40, 52),
        blob((430.0, -310.0), 70.0, 50.0, 40.0, 0.2, 32, 53),
        blob((-920.0, 520.0), 85.0, 60.0, 0.0, 0.2, 32, 54),
    ];
    let creek = meander(
        &spline(
            &[
                (-1500.0, 900.0),
                (-900.0, 1000.0),
                (-300.0, 880.0),
                (400.0, 1050.0),
                (1000.0, 980.0),
                (1500.0, 1120.0),
            ],
            10.0,
        ),
        12.0,
        55,
    );
    let ditch = meander(
        &spline(
            &[
                (-420.0, -230.0),
                (-700.0, -500.0),
                (-1000.0, -700.0),
                (-1500.0, -880.0),
            ],
            10.0,
        ),
        5.0,
        56,
    );
    let terrain = |p: P| -> f64 {
        let mut z = 225.0 + 0.004 * p.0 - 0.002 * p.1 + hummocks(p, 1.5, 57);
        z -= 14.0 * pit(p);
        let d = dist_to_line(&creek, p);
        z -= 3.0 * (-(d * d) / (2.0 * 60.0f64.powi(2))).exp();
        z
    };
    let mut grid = Grid::sample(1500.0, 61, &terrain);
    flatten_lakes(&mut grid, &ponds, &terrain);
    let mut m = MapBuilder {
        frame,
        features: Vec::new(),
    };
    let cover = |c: &str, canopy: f64| json!({"cover": c, "canopy": canopy});
    m.poly(
        "landcover",
        Some("Old fields"),
        &[
            (-1500.0, -1500.0),
            (1500.0, -1500.0),
            (1500.0, 1500.0),
            (-1500.0, 1500.0),
        ],
        cover("open", 0.05),
    );
    m.poly(
        "landcover",
        Some("North woods along the creek"),
        &blob((0.0, 1050.0), 1500.0, 380.0, 0.0, 0.15, 60, 61),
        cover("forest", 0.7),
    );
    m.poly(
        "landcover",
        Some("West woodlot"),
        &blob((-1150.0, -400.0), 330.0, 650.0, 10.0, 0.2, 40, 62),
        cover("forest", 0.6),
    );
    m.poly(
        "landcover",
        Some("Pit-edge scrub"),
        &blob(pc, prx * 1.2, pry * 1.25, prot, 0.05, 60, 63),
        cover("shrub", 0.25),
    );
    m.poly(
        "landcover",
        Some("Quarry floor"),
        &blob(pc, prx * 0.95, pry * 0.95, prot, 0.05, 60, 64),
        cover("sand", 0.0),
    );
    m.poly(
        "landcover",
        Some("Gravel stockpiles"),
        &blob((620.0, -520.0), 140.0, 90.0, 30.0, 0.2, 24, 65),
        cover("rock", 0.0),
    );
    m.poly(
        "landcover",
        Some("Reclaimed grassland"),
        &blob((900.0, 300.0), 380.0, 240.0, -20.0, 0.2, 36, 66),
        cover("open", 0.0),
    );
    for (i, (pond, name)) in ponds
        .iter()
        .zip(["Big pond", "East pond", "Settling pond", "Field pond"])
        .enumerate()
    {
        let _ = i;
        m.poly("lake", Some(name), pond, json!({}));
    }
    m.line("waterway", "Juday Creek", &creek, json!({}));
    m.line("waterway", "Pit drainage ditch", &ditch, json!({}));
    let sand = json!({"surface": "sand"});
    let mut rim = offset_ring(&blob(pc, prx * 1.05, pry * 1.08, prot, 0.04, 90, 67), 0.0);
    rim.push(rim[0]);
    m.line(
        "trail",
        "Pit rim haul road",
        &meander(&rim, 4.0, 68),
        sand.clone(),
    );
    let trails: [(&str, &[P], u64); 5] = [
        (
            "Ramp to the quarry floor",
            &[
                (760.0, -420.0),
                (560.0, -300.0),
                (380.0, -180.0),
                (120.0, -120.0),
                (-60.0, -260.0),
                (-420.0, -300.0),
                (-600.0, -150.0),
            ],
            69,
        ),
        (
            "Pond causeway",
            &[
                (-40.0, 250.0),
                (40.0, 60.0),
                (90.0, -80.0),
                (160.0, -260.0),
                (200.0, -480.0),
            ],
            70,
        ),
        (
            "Creek footpath",
            &[
                (-1450.0, 780.0),
                (-900.0, 880.0),
                (-300.0, 760.0),
                (400.0, 930.0),
                (1000.0, 860.0),
                (1450.0, 990.0),
            ],
            71,
        ),
        (
            "Woodlot loop",
            &[
                (-880.0, 300.0),
                (-1250.0, 80.0),
                (-1350.0, -500.0),
                (-1150.0, -950.0),
                (-900.0, -500.0),
                (-880.0, 300.0),
            ],
            72,
        ),
        (
            "Field track",
            &[
                (-600.0, 420.0),
                (-300.0, 560.0),
                (200.0, 480.0),
                (700.0, 520.0),
                (1200.0, 300.0),
                (1450.0, -100.0),
            ],
            73,
        ),
    ];
    for (name, ctrl, seed) in trails {
        m.line(
            "trail",
            name,
            &meander(&spline(ctrl, 10.0), 4.0, seed),
            sand.clone(),
        );
    }
    let road = meander(
        &spline(
            &[
                (1500.0, -640.0),
                (1250.0, -600.0),
                (1000.0, -560.0),
                (820.0, -520.0),
            ],
            12.0,
        ),
        3.0,
        74,
    );
    m.line(
        "road",
        "Quarry access road",
        &road,
        json!({"surface": "gravel"}),
    );
    m.poly(
        "structure",
        Some("Quarry office"),
        &blob((860.0, -600.0), 18.0, 10.0, 10.0, 0.0, 4, 0),
        json!({"category": "office"}),
    );
    m.poly(
        "structure",
        Some("Office parking"),
        &blob((930.0, -640.0), 45.0, 25.0, 10.0, 0.0, 4, 0),
        json!({"category": "parking"}),
    );
    m.point(
        "structure",
        "Scale house",
        (1020.0, -575.0),
        json!({"category": "building"}),
    );
    m.point(
        "structure",
        "Crusher plant",
        (560.0, -460.0),
        json!({"category": "building"}),
    );
    m.point(
        "shelter",
        "Equipment shed",
        (700.0, -380.0),
        json!({"category": "shed"}),
    );
    m.point(
        "shelter",
        "Old pump house",
        (-90.0, -260.0),
        json!({"category": "shed"}),
    );
    m.point(
        "shelter",
        "Hunting blind",
        (-1180.0, -620.0),
        json!({"category": "lean_to"}),
    );
    m.point(
        "structure",
        "Creek trailhead",
        (-1450.0, 780.0),
        json!({"category": "trailhead"}),
    );
    m.grid_and_contours(&grid, 2.0);
    let geojson = m.write(
        "Quarry with ponds and sandy trails",
        &format!("{SYNTH} a sand and gravel quarry near South Bend, Indiana (paper Sec. 5.2, DroneResponse quarry demonstrations)"),
        "temperate",
        "flat",
    );
    Generated {
        geojson,
        mission: None,
    }
}

fn wooded_hills() -> Generated {
    // A wooded hiking area in the unglaciated hills of southern Indiana (about 39.185 N,
    // 86.229 W, 200-320 m): ridges, hollows, two small lakes, shelters and a fire tower.
    let frame = Frame::new(39.1850, -86.2290);
    let main = meander(
        &spline(
            &[
                (-2000.0, 300.0),
                (-1300.0, 150.0),
                (-600.0, 320.0),
                (0.0, 0.0),
                (700.0, -250.0),
                (1300.0, -150.0),
                (2000.0, -450.0),
            ],
            12.0,
        ),
        15.0,
        81,
    );
    let tribs: Vec<Vec<P>> = vec![
        meander(
            &spline(
                &[
                    (-900.0, 1900.0),
                    (-800.0, 1300.0),
                    (-650.0, 800.0),
                    (-600.0, 330.0),
                ],
                12.0,
            ),
            8.0,
            82,
        ),
        meander(
            &spline(
                &[
                    (600.0, 1950.0),
                    (700.0, 1400.0),
                    (760.0, 900.0),
                    (650.0, 400.0),
                    (700.0, -240.0),
                ],
                12.0,
            ),
            8.0,
            83,
        ),
        meander(
            &spline(
                &[
                    (-1100.0, -1950.0),
                    (-800.0, -1400.0),
                    (-700.0, -900.0),
                    (-400.0, -400.0),
                    (0.0, 0.0),
                ],
                12.0,
            ),
            8.0,
            84,
        ),
        meander(
            &spline(
                &[
                    (1400.0, -1950.0),
                    (1300.0, -1200.0),
                    (1250.0, -600.0),
                    (1300.0, -160.0),
                ],
                12.0,
            ),
            8.0,
            85,
        ),
    ];
    let lakes = vec![
        blob((-720.0, -900.0), 230.0, 105.0, 60.0, 0.15, 48, 86),
        blob((760.0, 880.0), 150.0, 80.0, 80.0, 0.15, 40, 87),
    ];
    let terrain = |p: P| -> f64 {
        let d = dist_to_line(&main, p);
        let mut z =
            205.0 - 0.006 * p.0 + 85.0 * (1.0 - (-(d * d) / (2.0 * 650.0f64.powi(2))).exp());
        for t in &tribs {
            let dt = dist_to_line(t, p);
            z -= 28.0 * (-(dt * dt) / (2.0 * 160.0f64.powi(2))).exp();
        }
        z + hummocks(p, 5.0, 88)
    };
    let mut grid = Grid::sample(2000.0, 81, &terrain);
    flatten_lakes(&mut grid, &lakes, &terrain);
    let mut m = MapBuilder {
        frame,
        features: Vec::new(),
    };
    let cover = |c: &str, canopy: f64| json!({"cover": c, "canopy": canopy});
    m.poly(
        "landcover",
        Some("Oak-hickory forest"),
        &[
            (-2000.0, -2000.0),
            (2000.0, -2000.0),
            (2000.0, 2000.0),
            (-2000.0, 2000.0),
        ],
        cover("forest", 0.85),
    );
    m.poly(
        "landcover",
        Some("Pine plantation"),
        &blob((1300.0, 1300.0), 450.0, 300.0, 20.0, 0.2, 40, 91),
        cover("forest", 0.7),
    );
    m.poly(
        "landcover",
        Some("Bottomland meadow"),
        &blob((-1300.0, 180.0), 420.0, 140.0, -10.0, 0.2, 40, 92),
        cover("open", 0.0),
    );
    m.poly(
        "landcover",
        Some("Lodge lawn"),
        &blob((200.0, -1250.0), 200.0, 140.0, 0.0, 0.1, 32, 93),
        cover("open", 0.05),
    );
    m.poly(
        "landcover",
        Some("Windthrow regrowth"),
        &blob((-300.0, 1300.0), 380.0, 260.0, 40.0, 0.25, 40, 94),
        cover("shrub", 0.3),
    );
    m.poly(
        "landcover",
        Some("Sandstone outcrop"),
        &blob((1600.0, -900.0), 120.0, 80.0, 30.0, 0.3, 24, 95),
        cover("rock", 0.2),
    );
    m.poly("lake", Some("Ogle Lake"), &lakes[0], json!({}));
    m.poly("lake", Some("Strahl Lake"), &lakes[1], json!({}));
    m.line("waterway", "Salt Creek", &main, json!({}));
    for (t, name) in tribs.iter().zip([
        "Hesitation Hollow run",
        "Strahl Hollow run",
        "Ogle Hollow run",
        "Taggart Hollow run",
    ]) {
        m.line("waterway", name, t, json!({}));
    }
    let dirt = json!({"surface": "dirt"});
    let trails: [(&str, &[P], u64); 7] = [
        (
            "Ridge Trail 8",
            &[
                (200.0, -1250.0),
                (-300.0, -1500.0),
                (-1000.0, -1600.0),
                (-1600.0, -1200.0),
                (-1700.0, -500.0),
                (-1500.0, 900.0),
                (-1200.0, 1500.0),
                (-300.0, 1700.0),
                (300.0, 1500.0),
                (1100.0, 1700.0),
                (1700.0, 1000.0),
                (1800.0, -300.0),
                (1700.0, -1400.0),
                (900.0, -1600.0),
                (200.0, -1250.0),
            ],
            101,
        ),
        (
            "Ogle Lake Trail",
            &[
                (200.0, -1250.0),
                (-200.0, -1100.0),
                (-500.0, -1050.0),
                (-900.0, -1050.0),
                (-1000.0, -800.0),
                (-600.0, -700.0),
                (-200.0, -900.0),
                (200.0, -1250.0),
            ],
            102,
        ),
        (
            "Strahl Lake Loop",
            &[
                (300.0, 1500.0),
                (500.0, 1100.0),
                (600.0, 800.0),
                (900.0, 700.0),
                (1000.0, 1000.0),
                (800.0, 1200.0),
                (300.0, 1500.0),
            ],
            103,
        ),
        (
            "Hollow Trail 3",
            &[
                (-1500.0, 900.0),
                (-1100.0, 700.0),
                (-700.0, 500.0),
                (-300.0, 200.0),
                (100.0, -50.0),
                (700.0, -150.0),
                (1300.0, -50.0),
                (1800.0, -300.0),
            ],
            104,
        ),
        (
            "Fire tower spur",
            &[(-300.0, 1700.0), (-500.0, 1350.0), (-750.0, 1100.0)],
            105,
        ),
        (
            "Nature center connector",
            &[
                (200.0, -1250.0),
                (150.0, -800.0),
                (0.0, -400.0),
                (100.0, -50.0),
            ],
            106,
        ),
        (
            "Taggart bridle path",
            &[
                (1700.0, -1400.0),
                (1400.0, -1000.0),
                (1250.0, -600.0),
                (1300.0, -160.0),
                (1500.0, 300.0),
                (1700.0, 1000.0),
            ],
            107,
        ),
    ];
    for (name, ctrl, seed) in trails {
        m.line(
            "trail",
            name,
            &meander(&spline(ctrl, 10.0), 5.0, seed),
            dirt.clone(),
        );
    }
    let road = meander(
        &spline(
            &[
                (2000.0, -1500.0),
                (1400.0, -1750.0),
                (700.0, -1500.0),
                (250.0, -1350.0),
                (-200.0, -600.0),
                (-400.0, 600.0),
                (-350.0, 1300.0),
                (-300.0, 2000.0),
            ],
            15.0,
        ),
        10.0,
        108,
    );
    m.line(
        "road",
        "State park road",
        &road,
        json!({"surface": "paved"}),
    );
    let fire_road = meander(
        &spline(
            &[
                (-350.0, 1300.0),
                (200.0, 1450.0),
                (800.0, 1600.0),
                (1400.0, 1500.0),
            ],
            15.0,
        ),
        8.0,
        109,
    );
    m.line(
        "road",
        "Fire road",
        &fire_road,
        json!({"surface": "gravel"}),
    );
    m.poly(
        "structure",
        Some("Lodge"),
        &blob((220.0, -1300.0), 35.0, 18.0, 15.0, 0.0, 4, 0),
        json!({"category": "building"}),
    );
    m.poly(
        "structure",
        Some("Lodge parking"),
        &blob((330.0, -1380.0), 60.0, 30.0, 15.0, 0.0, 4, 0),
        json!({"category": "parking"}),
    );
    m.point(
        "structure",
        "Nature center",
        (120.0, -800.0),
        json!({"category": "building"}),
    );
    m.point(
        "structure",
        "Fire tower",
        (-760.0, 1110.0),
        json!({"category": "tower"}),
    );
    m.point(
        "structure",
        "North trailhead",
        (-320.0, 1690.0),
        json!({"category": "trailhead"}),
    );
    m.point(
        "shelter",
        "Ogle Lake picnic shelter",
        (-950.0, -1080.0),
        json!({"category": "picnic_shelter"}),
    );
    m.point(
        "shelter",
        "Hesitation Point shelter",
        (-1650.0, -420.0),
        json!({"category": "picnic_shelter"}),
    );
    m.point(
        "shelter",
        "Strahl Lake shelter",
        (980.0, 1020.0),
        json!({"category": "picnic_shelter"}),
    );
    m.point(
        "shelter",
        "Ridge restroom",
        (-1200.0, 1480.0),
        json!({"category": "restroom"}),
    );
    m.point(
        "shelter",
        "Backpackers' lean-to",
        (1760.0, 200.0),
        json!({"category": "lean_to"}),
    );
    m.grid_and_contours(&grid, 10.0);
    let geojson = m.write(
        "Wooded hiking area (southern Indiana hills)",
        &format!("{SYNTH} a state-park hiking area in the hills of Brown County, Indiana (paper Sec. 5: wooded search areas)"),
        "temperate",
        "flat",
    );
    Generated {
        geojson,
        mission: None,
    }
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn all() -> Vec<(&'static str, Generated)> {
    vec![
        ("rocky_lake", rocky_lake()),
        ("quarry_ponds", quarry_ponds()),
        ("wooded_hills", wooded_hills()),
    ]
}

fn outputs() -> Vec<(PathBuf, String)> {
    let mut v = Vec::new();
    for (name, g) in all() {
        v.push((
            repo().join(format!("knowledge_base/scenarios/maps/{name}.geojson")),
            g.geojson,
        ));
        if let Some(t) = g.mission {
            let mission = if name == "rocky_lake" {
                "lost_girl_bear_lake"
            } else {
                name
            };
            v.push((
                repo().join(format!("knowledge_base/scenarios/missions/{mission}.toml")),
                t,
            ));
        }
    }
    v
}

#[test]
#[ignore = "writes the committed map files; run on purpose"]
fn regenerate_maps() {
    for (path, text) in outputs() {
        std::fs::write(&path, text).unwrap();
        println!("wrote {}", path.display());
    }
}

#[test]
fn committed_maps_are_what_the_generator_produces() {
    for (path, text) in outputs() {
        let committed = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            committed == text,
            "{} differs from the generator's output; rerun `cargo test -p cairn-sim --test world_mapgen -- --ignored`",
            path.display()
        );
    }
}
