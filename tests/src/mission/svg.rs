//! Hand-written SVG plots for the mission report: the belief over time and the paths flown
//! over the map. Plain text, no dependencies; every coordinate is computed here.

use std::fmt::Write;

use cairn_proto::{GeoPolygon, LatLon, Strategy};

use super::{BeliefSample, MissionOutcome, PathSample};

const COLOURS: [&str; 10] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf",
];

fn strategy_colour(s: Strategy) -> &'static str {
    match s {
        Strategy::Trail => "#8c564b",
        Strategy::Shelter => "#9467bd",
        Strategy::Waterways => "#1f77b4",
        Strategy::Contour => "#2ca02c",
        Strategy::Region => "#ff7f0e",
    }
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Belief P(s) per strategy over mission time: step lines (the belief holds between
/// updates), with the approval decisions marked.
pub fn belief_svg(
    samples: &[BeliefSample],
    start_s: f64,
    end_s: f64,
    marks: &[(f64, String)],
) -> String {
    let (w, h, ml, mr, mt, mb) = (900.0, 420.0, 60.0, 150.0, 30.0, 50.0);
    let (pw, ph) = (w - ml - mr, h - mt - mb);
    let span = (end_s - start_s).max(1.0);
    let x = |t: f64| ml + (t - start_s).clamp(0.0, span) / span * pw;
    let y = |p: f64| mt + (1.0 - p.clamp(0.0, 1.0)) * ph;
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = write!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = write!(
        s,
        r#"<text x="{}" y="18" font-size="14">Belief over search strategies, P(s) (Eq. 2 updates)</text>"#,
        ml
    );
    for i in 0..=5 {
        let p = i as f64 / 5.0;
        let _ = write!(
            s,
            r##"<line x1="{ml}" y1="{0:.1}" x2="{1:.1}" y2="{0:.1}" stroke="#ddd"/><text x="{2:.1}" y="{3:.1}" text-anchor="end">{p:.1}</text>"##,
            y(p),
            ml + pw,
            ml - 6.0,
            y(p) + 4.0
        );
    }
    for i in 0..=6 {
        let t = start_s + span * i as f64 / 6.0;
        let _ = write!(
            s,
            r##"<line x1="{0:.1}" y1="{mt}" x2="{0:.1}" y2="{1:.1}" stroke="#eee"/><text x="{0:.1}" y="{2:.1}" text-anchor="middle">{3:.0}</text>"##,
            x(t),
            mt + ph,
            mt + ph + 16.0,
            (t - start_s) / 60.0
        );
    }
    let _ = write!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">mission minutes since the swarm started</text>"#,
        ml + pw / 2.0,
        h - 10.0
    );
    for (t, label) in marks {
        let _ = write!(
            s,
            r##"<line x1="{0:.1}" y1="{mt}" x2="{0:.1}" y2="{1:.1}" stroke="#999" stroke-dasharray="4 3"/><text x="{2:.1}" y="{3:.1}" font-size="10" fill="#555">{4}</text>"##,
            x(*t),
            mt + ph,
            x(*t) + 3.0,
            mt + 12.0,
            esc(label)
        );
    }
    for (k, strat) in Strategy::ALL.into_iter().enumerate() {
        let mut d = String::new();
        let mut last: Option<f64> = None;
        for b in samples {
            let p = b.probabilities.get(strat.as_str()).copied().unwrap_or(0.0);
            match last {
                None => {
                    let _ = write!(d, "M{:.1},{:.1}", x(b.t_s), y(p));
                }
                Some(_) => {
                    let _ = write!(d, " H{:.1} V{:.1}", x(b.t_s), y(p));
                }
            }
            last = Some(p);
        }
        if last.is_some() {
            let _ = write!(d, " H{:.1}", x(end_s));
        }
        let c = strategy_colour(strat);
        let _ = write!(
            s,
            r#"<path d="{d}" fill="none" stroke="{c}" stroke-width="2"/>"#
        );
        let ly = mt + 20.0 + 20.0 * k as f64;
        let _ = write!(
            s,
            r#"<line x1="{0:.1}" y1="{ly:.1}" x2="{1:.1}" y2="{ly:.1}" stroke="{c}" stroke-width="3"/><text x="{2:.1}" y="{3:.1}">{4}</text>"#,
            ml + pw + 15.0,
            ml + pw + 40.0,
            ml + pw + 46.0,
            ly + 4.0,
            strat.as_str()
        );
    }
    s.push_str("</svg>\n");
    s
}

/// Equirectangular projection of a lat/lon box onto the plot.
struct Proj {
    s: f64,
    w: f64,
    n: f64,
    e: f64,
    kx: f64,
    px: f64,
    py: f64,
    margin: f64,
}

impl Proj {
    fn new(pts: &[LatLon], width_px: f64, margin: f64) -> Proj {
        let (mut s, mut w, mut n, mut e) = (90.0f64, 180.0f64, -90.0f64, -180.0f64);
        for p in pts {
            s = s.min(p.lat);
            n = n.max(p.lat);
            w = w.min(p.lon);
            e = e.max(p.lon);
        }
        let kx = ((s + n) / 2.0).to_radians().cos();
        let (dx, dy) = (((e - w) * kx).max(1e-6), (n - s).max(1e-6));
        let px = width_px;
        let py = width_px * dy / dx;
        Proj {
            s,
            w,
            n,
            e,
            kx,
            px,
            py,
            margin,
        }
    }
    fn xy(&self, p: LatLon) -> (f64, f64) {
        let dx = ((self.e - self.w) * self.kx).max(1e-6);
        (
            self.margin + (p.lon - self.w) * self.kx / dx * self.px,
            self.margin + (self.n - p.lat) / (self.n - self.s).max(1e-6) * self.py,
        )
    }
    fn polyline(&self, pts: &[LatLon]) -> String {
        pts.iter()
            .map(|p| {
                let (x, y) = self.xy(*p);
                format!("{x:.1},{y:.1}")
            })
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// The paths flown over the map: lakes, streams, trails, roads, structures, the geofence,
/// home and LKP, the placed objects (truth, marked after the run) and each drone's true track.
pub fn paths_svg(o: &MissionOutcome) -> String {
    // Frame: the flown paths, the objects and the LKP, with a margin; the whole fence if small.
    let mut pts: Vec<LatLon> = o
        .paths
        .values()
        .flatten()
        .filter(|p| p.armed)
        .map(|p| LatLon::new(p.lat, p.lon))
        .collect();
    pts.extend(o.objects.iter().map(|(_, p, _)| *p));
    pts.push(o.lkp);
    pts.push(o.home);
    let grow = |pts: &mut Vec<LatLon>| {
        let c = LatLon::new(
            pts.iter().map(|p| p.lat).sum::<f64>() / pts.len() as f64,
            pts.iter().map(|p| p.lon).sum::<f64>() / pts.len() as f64,
        );
        let r = pts.iter().map(|p| p.distance_m(&c)).fold(200.0, f64::max) * 1.1;
        pts.push(c.destination(0.0, r));
        pts.push(c.destination(90.0, r));
        pts.push(c.destination(180.0, r));
        pts.push(c.destination(270.0, r));
    };
    grow(&mut pts);
    let margin = 20.0;
    let proj = Proj::new(&pts, 860.0, margin);
    let (w, h) = (
        proj.px + 2.0 * margin + 170.0,
        proj.py + 2.0 * margin + 30.0,
    );
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0}" height="{h:.0}" viewBox="0 0 {w:.0} {h:.0}" font-family="sans-serif" font-size="11">"#
    );
    let _ = write!(
        s,
        r##"<rect width="{w:.0}" height="{h:.0}" fill="#f4f1e8"/><clipPath id="plot"><rect x="{margin}" y="{margin}" width="{:.0}" height="{:.0}"/></clipPath><g clip-path="url(#plot)">"##,
        proj.px, proj.py
    );
    let fence = |poly: &GeoPolygon| {
        let mut r = poly.exterior.clone();
        if let Some(f) = r.first().copied() {
            r.push(f);
        }
        proj.polyline(&r)
    };
    for lake in &o.map.lakes {
        let _ = write!(
            s,
            r##"<polygon points="{}" fill="#9ecae1" stroke="#4a90c2"/>"##,
            fence(lake)
        );
    }
    for line in &o.map.streams {
        let _ = write!(
            s,
            r##"<polyline points="{}" fill="none" stroke="#4a90c2" stroke-width="1.5"/>"##,
            proj.polyline(line)
        );
    }
    for line in &o.map.roads {
        let _ = write!(
            s,
            r##"<polyline points="{}" fill="none" stroke="#777" stroke-width="3"/>"##,
            proj.polyline(line)
        );
    }
    for line in &o.map.trails {
        let _ = write!(
            s,
            r##"<polyline points="{}" fill="none" stroke="#a0522d" stroke-width="1.2" stroke-dasharray="5 3"/>"##,
            proj.polyline(line)
        );
    }
    for st in &o.map.structures {
        let (x, y) = proj.xy(st.location);
        let _ = write!(
            s,
            r##"<rect x="{:.1}" y="{:.1}" width="6" height="6" fill="#555"/>"##,
            x - 3.0,
            y - 3.0
        );
    }
    let _ = write!(
        s,
        r##"<polygon points="{}" fill="none" stroke="#c00" stroke-width="2" stroke-dasharray="8 4"/>"##,
        fence(&o.geofence)
    );
    for (k, (drone, path)) in o.paths.iter().enumerate() {
        let c = COLOURS[k % COLOURS.len()];
        let flown: Vec<LatLon> = path
            .iter()
            .filter(|p: &&PathSample| p.armed)
            .map(|p| LatLon::new(p.lat, p.lon))
            .collect();
        if flown.len() >= 2 {
            let _ = write!(
                s,
                r#"<polyline points="{}" fill="none" stroke="{c}" stroke-width="1.6" opacity="0.85"><title>{}</title></polyline>"#,
                proj.polyline(&flown),
                esc(drone)
            );
        }
    }
    for (id, p, person) in &o.objects {
        let (x, y) = proj.xy(*p);
        let fill = if *person { "#e00" } else { "#222" };
        let r = if *person { 6.0 } else { 4.0 };
        let _ = write!(
            s,
            r##"<circle cx="{x:.1}" cy="{y:.1}" r="{r}" fill="{fill}" stroke="white"/><text x="{:.1}" y="{:.1}" fill="#222">{}</text>"##,
            x + 7.0,
            y + 4.0,
            esc(id)
        );
    }
    for (label, p, colour) in [("LKP", o.lkp, "#000"), ("home", o.home, "#060")] {
        let (x, y) = proj.xy(p);
        let _ = write!(
            s,
            r#"<path d="M{:.1},{:.1} l6,10 h-12 z" fill="{colour}"/><text x="{:.1}" y="{:.1}" font-weight="bold">{label}</text>"#,
            x,
            y - 6.0,
            x + 8.0,
            y + 4.0
        );
    }
    s.push_str("</g>");
    // Legend.
    let lx = proj.px + 2.0 * margin + 5.0;
    let _ = write!(
        s,
        r#"<text x="{lx:.0}" y="{:.0}" font-size="13">drones</text>"#,
        margin + 4.0
    );
    for (k, drone) in o.paths.keys().enumerate() {
        let y = margin + 22.0 + 18.0 * k as f64;
        let c = COLOURS[k % COLOURS.len()];
        let _ = write!(
            s,
            r#"<line x1="{lx:.0}" y1="{y:.0}" x2="{:.0}" y2="{y:.0}" stroke="{c}" stroke-width="3"/><text x="{:.0}" y="{:.0}">{}</text>"#,
            lx + 24.0,
            lx + 30.0,
            y + 4.0,
            esc(drone)
        );
    }
    let scale_m = 500.0;
    let a = proj.xy(o.lkp);
    let b = proj.xy(o.lkp.destination(90.0, scale_m));
    let sy = proj.py + 2.0 * margin + 10.0;
    let _ = write!(
        s,
        r##"<line x1="{margin}" y1="{sy:.0}" x2="{:.1}" y2="{sy:.0}" stroke="#000" stroke-width="3"/><text x="{:.1}" y="{:.0}">{scale_m:.0} m</text><text x="{:.1}" y="{:.0}">red: the person (truth); black dots: placed clues; dashed red: geofence</text>"##,
        margin + (b.0 - a.0),
        margin + (b.0 - a.0) + 6.0,
        sy + 4.0,
        margin + (b.0 - a.0) + 60.0,
        sy + 4.0
    );
    s.push_str("</svg>\n");
    s
}
