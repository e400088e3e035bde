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

/// Round tick positions for a time axis of `span_s` seconds: the step (seconds), the unit's
/// length in seconds and its name. At most `max_ticks` + 1 ticks; every label is a whole
/// number of the unit, so no two are alike.
pub fn time_ticks(span_s: f64, max_ticks: usize) -> (f64, f64, &'static str) {
    const STEPS: [f64; 17] = [
        1.0, 2.0, 5.0, 10.0, 15.0, 30.0, 60.0, 120.0, 300.0, 600.0, 900.0, 1800.0, 3600.0, 7200.0,
        10800.0, 21600.0, 43200.0,
    ];
    let step = STEPS
        .iter()
        .copied()
        .find(|st| span_s / st <= max_ticks as f64)
        .unwrap_or(86400.0);
    let (unit, name) = if step < 60.0 {
        (1.0, "s")
    } else if step < 3600.0 {
        (60.0, "min")
    } else {
        (3600.0, "h")
    };
    (step, unit, name)
}

/// The ticks of a time axis of `span_s` seconds ([`time_ticks`]): each tick's offset in
/// seconds from the start and its label in the unit; and the unit's length and name.
pub fn time_axis(span_s: f64, max_ticks: usize) -> (Vec<(f64, i64)>, f64, &'static str) {
    let (step, unit, name) = time_ticks(span_s, max_ticks);
    let ticks = (0u32..)
        .map(|k| f64::from(k) * step)
        .take_while(|dt| *dt <= span_s + 1e-9)
        .map(|dt| (dt, (dt / unit).round() as i64))
        .collect();
    (ticks, unit, name)
}

/// Text width estimate for the plots' sans-serif at `size` px (wide glyphs included).
pub fn text_width(text: &str, size: f64) -> f64 {
    text.chars().count() as f64 * size * 0.62
}

/// Belief P(s) per strategy over mission time: step lines (the belief holds between
/// updates). Marked events (approvals, the find, losses) are numbered circles on the plot,
/// staggered so none overlap, with a numbered legend below.
pub fn belief_svg(
    samples: &[BeliefSample],
    start_s: f64,
    end_s: f64,
    marks: &[(f64, String)],
) -> String {
    let (w, ml, mr, mt, plot_h) = (900.0, 60.0, 150.0, 30.0, 340.0);
    let pw = w - ml - mr;
    let span = (end_s - start_s).max(1.0);
    let x = |t: f64| ml + (t - start_s).clamp(0.0, span) / span * pw;
    // Marker rows: a circle goes to the first row where it clears the last one by 2 px.
    let r_mark = 8.0;
    let mut row_end: Vec<f64> = Vec::new();
    let mut mark_rows = Vec::new();
    for (t, _) in marks {
        let cx = x(*t);
        let row = match row_end.iter().position(|end| cx - r_mark >= *end + 2.0) {
            Some(r) => r,
            None => {
                row_end.push(f64::NEG_INFINITY);
                row_end.len() - 1
            }
        };
        row_end[row] = cx + r_mark;
        mark_rows.push(row);
    }
    let marks_h = row_end.len() as f64 * (2.0 * r_mark + 2.0);
    let top = mt + marks_h;
    let ph = plot_h - 50.0;
    let y = |p: f64| top + (1.0 - p.clamp(0.0, 1.0)) * ph;
    // Legend: two columns of numbered lines under the axis title.
    let cols = 2usize;
    let legend_rows = marks.len().div_ceil(cols);
    let legend_top = top + ph + 56.0;
    let h = legend_top + legend_rows as f64 * 16.0 + 10.0;
    let col_w = (w - ml) / cols as f64;
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h:.0}" viewBox="0 0 {w} {h:.0}" font-family="sans-serif" font-size="12">"#
    );
    let _ = write!(s, r#"<rect width="{w}" height="{h:.0}" fill="white"/>"#);
    let _ = write!(
        s,
        r#"<text x="{ml}" y="18" font-size="14">Belief over search strategies, P(s) (Eq. 2 updates)</text>"#
    );
    for i in 0..=5 {
        let p = i as f64 / 5.0;
        let _ = write!(
            s,
            r##"<line x1="{ml}" y1="{0:.1}" x2="{1:.1}" y2="{0:.1}" stroke="#ddd"/><text class="tick-y" x="{2:.1}" y="{3:.1}" text-anchor="end">{p:.1}</text>"##,
            y(p),
            ml + pw,
            ml - 6.0,
            y(p) + 4.0
        );
    }
    let (ticks, unit, unit_name) = time_axis(span, 8);
    for (dt, label) in ticks {
        let _ = write!(
            s,
            r##"<line x1="{0:.1}" y1="{top:.1}" x2="{0:.1}" y2="{1:.1}" stroke="#eee"/><text class="tick-x" x="{0:.1}" y="{2:.1}" text-anchor="middle">{label}</text>"##,
            x(start_s + dt),
            top + ph,
            top + ph + 16.0,
        );
    }
    let _ = write!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">mission time since the swarm started ({unit_name})</text>"#,
        ml + pw / 2.0,
        top + ph + 38.0
    );
    for (i, ((t, label), row)) in marks.iter().zip(&mark_rows).enumerate() {
        let n = i + 1;
        let cx = x(*t);
        let cy = mt + r_mark + 1.0 + *row as f64 * (2.0 * r_mark + 2.0);
        let _ = write!(
            s,
            r##"<line x1="{cx:.1}" y1="{0:.1}" x2="{cx:.1}" y2="{1:.1}" stroke="#999" stroke-dasharray="4 3"/><circle cx="{cx:.1}" cy="{cy:.1}" r="{r_mark}" fill="white" stroke="#555"/><text class="mark" x="{cx:.1}" y="{2:.1}" font-size="9" text-anchor="middle">{n}</text>"##,
            cy + r_mark,
            top + ph,
            cy + 3.0,
        );
        let (col, line) = (i % cols, i / cols);
        let lx = ml + col as f64 * col_w;
        let ly = legend_top + line as f64 * 16.0;
        // In the axis's unit, so a marker's time reads straight off the ticks.
        let at = (t - start_s) / unit;
        let text = if unit_name == "s" {
            format!("{n}: {at:.0} s, {label}")
        } else {
            format!("{n}: {at:.1} {unit_name}, {label}")
        };
        // Cut a long label so it stays inside its column.
        let max_chars = ((col_w - 10.0) / text_width("m", 11.0)) as usize;
        let text: String = if text.chars().count() > max_chars {
            let mut t: String = text.chars().take(max_chars.saturating_sub(1)).collect();
            t.push('…');
            t
        } else {
            text
        };
        let _ = write!(
            s,
            r##"<text class="legend" x="{lx:.1}" y="{ly:.1}" font-size="11" fill="#333">{}</text>"##,
            esc(&text)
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
        let ly = top + 20.0 + 20.0 * k as f64;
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    /// A `<text>` element: its class, box (x0, y0, x1, y1) and content.
    struct Text {
        class: String,
        bbox: (f64, f64, f64, f64),
        content: String,
    }

    fn attr(tag: &str, name: &str) -> Option<String> {
        let key = format!(" {name}=\"");
        let at = tag.find(&key)? + key.len();
        let end = tag[at..].find('"')? + at;
        Some(tag[at..end].to_string())
    }

    fn texts(svg: &str) -> Vec<Text> {
        svg.split("<text")
            .skip(1)
            .filter_map(|part| {
                let (tag, rest) = part.split_once('>')?;
                let content = rest.split("</text>").next()?.to_string();
                let num = |n: &str| attr(tag, n).and_then(|v| v.parse::<f64>().ok());
                let (x, y) = (num("x")?, num("y")?);
                let size = num("font-size").unwrap_or(12.0);
                let w = text_width(&content, size);
                let x0 = match attr(tag, "text-anchor").as_deref() {
                    Some("middle") => x - w / 2.0,
                    Some("end") => x - w,
                    _ => x,
                };
                Some(Text {
                    class: attr(tag, "class").unwrap_or_default(),
                    bbox: (x0, y - size * 0.8, x0 + w, y + size * 0.2),
                    content,
                })
            })
            .collect()
    }

    fn overlap(a: (f64, f64, f64, f64), b: (f64, f64, f64, f64)) -> bool {
        a.0 < b.2 && b.0 < a.2 && a.1 < b.3 && b.1 < a.3
    }

    fn mission(span_s: f64, n_marks: usize) -> String {
        let start = 120.0;
        let samples: Vec<BeliefSample> = (0..20)
            .map(|i| BeliefSample {
                t_s: start + span_s * f64::from(i) / 20.0,
                revision: u64::from(i as u32),
                probabilities: BTreeMap::from([("region".to_string(), 0.5)]),
                active: Strategy::Region,
            })
            .collect();
        // Marks bunched in time, as approvals and a find often are.
        let marks: Vec<(f64, String)> = (0..n_marks)
            .map(|i| {
                let t = start + span_s * 0.6 + i as f64 * span_s * 0.004;
                (t, format!("approval a{i} approved by unattended-policy"))
            })
            .collect();
        belief_svg(&samples, start, start + span_s, &marks)
    }

    fn assert_readable(svg: &str, unit: &str) {
        let all = texts(svg);
        let ticks: Vec<&Text> = all.iter().filter(|t| t.class == "tick-x").collect();
        assert!(ticks.len() >= 3, "too few ticks: {}", ticks.len());
        let labels: Vec<i64> = ticks.iter().map(|t| t.content.parse().unwrap()).collect();
        let mut unique = labels.clone();
        unique.dedup();
        assert_eq!(unique, labels, "repeated tick labels");
        let steps: Vec<i64> = labels.windows(2).map(|w| w[1] - w[0]).collect();
        assert!(steps.iter().all(|s| *s == steps[0] && *s > 0), "{labels:?}");
        assert!(
            [1, 2, 5, 10, 15, 30].contains(&steps[0]),
            "not a round step: {labels:?}"
        );
        assert!(svg.contains(&format!("({unit})")), "axis unit {unit}");
        for (i, a) in all.iter().enumerate() {
            for b in &all[i + 1..] {
                assert!(
                    !overlap(a.bbox, b.bbox),
                    "text overlaps: {:?} {:?} / {:?} {:?}",
                    a.content,
                    a.bbox,
                    b.content,
                    b.bbox
                );
            }
        }
        assert!(all.iter().filter(|t| t.class == "legend").count() > 0);
    }

    #[test]
    fn a_three_minute_mission_has_round_unique_ticks_and_no_overlapping_text() {
        let svg = mission(180.0, 9);
        assert_readable(&svg, "s");
    }

    #[test]
    fn a_sixty_minute_mission_has_round_unique_ticks_and_no_overlapping_text() {
        let svg = mission(3600.0, 14);
        assert_readable(&svg, "min");
        let ticks: Vec<String> = texts(&svg)
            .into_iter()
            .filter(|t| t.class == "tick-x")
            .map(|t| t.content)
            .collect();
        assert_eq!(ticks.first().map(String::as_str), Some("0"));
        assert_eq!(ticks.last().map(String::as_str), Some("60"));
    }

    #[test]
    fn tick_steps_are_round_for_any_span() {
        for span in [
            1.0,
            59.0,
            61.0,
            180.0,
            599.0,
            3600.0,
            4000.0,
            5.0 * 3600.0,
            30.0 * 3600.0,
        ] {
            let (step, unit, _) = time_ticks(span, 8);
            assert!(span / step <= 8.0 || step >= 86400.0, "{span}: {step}");
            assert_eq!((step / unit).fract(), 0.0, "{span}: {step} / {unit}");
        }
    }
}
