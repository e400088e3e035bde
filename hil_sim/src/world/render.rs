//! The simulated camera image: what the drone's camera sees at its pose, so the real detector
//! path (decode → preprocess → infer → decode boxes) runs in SITL (issue 7). The
//! [`CameraModel`](super::CameraModel) shortcut stays for the fast harnesses.
//!
//! Same pinhole geometry as the camera model (heading from north, gimbal pitch 0 at the
//! horizon, -90 down). Each pixel's ray meets a level ground plane at the terrain height under
//! the drone; the ground is coloured by the map's land cover (forest, shrub, open, sand, rock),
//! lakes and trails, with seeded value noise for texture, and sky above the horizon. Clues are
//! drawn flat on the ground at their true size in their library colour. The lost person is an
//! upright billboard between the projections of their feet and head (true height, so the
//! size in pixels follows altitude, range and FOV), filled from a [`Sprite`] — a cut-out of a
//! real photograph when one is given, else a simple drawn figure. Output is BGR, as OpenCV
//! cameras deliver it. Deterministic for a seed.

use super::camera::{CameraPose, CameraSpec};
use super::map::Cover;
use super::model::{World, WorldObjectKind};

/// An upright picture of an object with its real height; alpha 0 is transparent.
#[derive(Debug, Clone, PartialEq)]
pub struct Sprite {
    pub width: u32,
    pub height: u32,
    /// RGBA, row-major.
    pub rgba: Vec<u8>,
    /// Real height of the picture's full height, metres.
    pub height_m: f64,
}

impl Sprite {
    /// From RGB pixels, all opaque.
    pub fn from_rgb(width: u32, height: u32, rgb: &[u8], height_m: f64) -> Option<Sprite> {
        if rgb.len() != width as usize * height as usize * 3 || width == 0 || height == 0 {
            return None;
        }
        let mut rgba = Vec::with_capacity(rgb.len() / 3 * 4);
        for p in rgb.chunks_exact(3) {
            rgba.extend_from_slice(&[p[0], p[1], p[2], 255]);
        }
        Some(Sprite {
            width,
            height,
            rgba,
            height_m,
        })
    }

    /// A simple standing figure (head, jacket, trousers), 1.75 m tall.
    pub fn drawn_person() -> Sprite {
        let (w, h) = (24_u32, 70_u32);
        let mut rgba = vec![0_u8; (w * h * 4) as usize];
        let mut put = |x: u32, y: u32, c: [u8; 3]| {
            let i = ((y * w + x) * 4) as usize;
            rgba[i..i + 4].copy_from_slice(&[c[0], c[1], c[2], 255]);
        };
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f64 - 11.5, y as f64);
                let head = fx * fx + (fy - 5.0) * (fy - 5.0) < 20.0;
                let torso = (10.0..38.0).contains(&fy) && fx.abs() < 6.5;
                let arms = (11.0..36.0).contains(&fy) && (6.5..9.5).contains(&fx.abs());
                let legs = (38.0..70.0).contains(&fy) && (0.8..5.5).contains(&fx.abs());
                if head {
                    put(x, y, [224, 172, 140]);
                } else if torso || arms {
                    put(x, y, [200, 40, 30]);
                } else if legs {
                    put(x, y, [40, 50, 80]);
                }
            }
        }
        Sprite {
            width: w,
            height: h,
            rgba,
            height_m: 1.75,
        }
    }
}

/// Renders camera frames of a world.
#[derive(Debug, Clone)]
pub struct Renderer {
    spec: CameraSpec,
    person: Sprite,
    seed: u64,
}

/// Ground colours (RGB) per land cover.
fn cover_rgb(c: Option<Cover>) -> [f32; 3] {
    match c {
        Some(Cover::Forest) => [38.0, 66.0, 34.0],
        Some(Cover::Shrub) => [92.0, 104.0, 52.0],
        Some(Cover::Open) | None => [112.0, 140.0, 70.0],
        Some(Cover::Sand) => [196.0, 178.0, 136.0],
        Some(Cover::Rock) => [128.0, 124.0, 118.0],
    }
}

const WATER: [f32; 3] = [46.0, 82.0, 110.0];
const TRAIL: [f32; 3] = [150.0, 122.0, 90.0];
const SKY: [f32; 3] = [170.0, 196.0, 224.0];
const TRAIL_HALF_WIDTH_M: f64 = 0.6;

/// A clue's colour word → RGB.
fn colour_rgb(word: Option<&str>) -> [f32; 3] {
    match word.unwrap_or("") {
        "red" => [200.0, 30.0, 30.0],
        "orange" => [240.0, 120.0, 20.0],
        "yellow" => [240.0, 210.0, 40.0],
        "green" => [40.0, 120.0, 40.0],
        "blue" => [30.0, 70.0, 200.0],
        "purple" => [120.0, 40.0, 150.0],
        "pink" => [240.0, 130.0, 170.0],
        "brown" => [110.0, 70.0, 40.0],
        "tan" => [200.0, 170.0, 120.0],
        "black" => [20.0, 20.0, 24.0],
        "white" => [240.0, 240.0, 236.0],
        "gray" => [120.0, 120.0, 120.0],
        "silver" => [190.0, 192.0, 196.0],
        _ => [200.0, 60.0, 160.0],
    }
}

/// Hash noise in [0, 1) on an integer lattice.
fn lattice(ix: i64, iy: i64, seed: u64) -> f32 {
    let mut h = (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Smooth value noise in [0, 1) at `scale` metres.
fn value_noise(x: f64, y: f64, scale: f64, seed: u64) -> f32 {
    let (gx, gy) = (x / scale, y / scale);
    let (ix, iy) = (gx.floor() as i64, gy.floor() as i64);
    let (fx, fy) = ((gx - ix as f64) as f32, (gy - iy as f64) as f32);
    let s = |t: f32| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (s(fx), s(fy));
    let a = lattice(ix, iy, seed) * (1.0 - sx) + lattice(ix + 1, iy, seed) * sx;
    let b = lattice(ix, iy + 1, seed) * (1.0 - sx) + lattice(ix + 1, iy + 1, seed) * sx;
    a * (1.0 - sy) + b * sy
}

fn seg_dist(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

/// Coarse land-cover samples over the visible ground (queries are too slow per pixel).
struct CoverGrid {
    x0: f64,
    y0: f64,
    cell: f64,
    nx: usize,
    ny: usize,
    /// Per cell: colour and water flag.
    cells: Vec<([f32; 3], bool)>,
}

impl CoverGrid {
    fn build(world: &World, lo: [f64; 2], hi: [f64; 2]) -> CoverGrid {
        let area = ((hi[0] - lo[0]) * (hi[1] - lo[1])).max(1.0);
        let cell = (area / 20_000.0).sqrt().max(0.5);
        let nx = (((hi[0] - lo[0]) / cell).ceil() as usize + 1).max(1);
        let ny = (((hi[1] - lo[1]) / cell).ceil() as usize + 1).max(1);
        let mut cells = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let xy = [
                    lo[0] + (i as f64 + 0.5) * cell,
                    lo[1] + (j as f64 + 0.5) * cell,
                ];
                let water = world.in_water_xy(xy);
                let cover = world.cover_at(world.to_latlon(xy)).map(|c| c.0);
                cells.push((cover_rgb(cover), water));
            }
        }
        CoverGrid {
            x0: lo[0],
            y0: lo[1],
            cell,
            nx,
            ny,
            cells,
        }
    }

    fn at(&self, xy: [f64; 2]) -> ([f32; 3], bool) {
        let i = (((xy[0] - self.x0) / self.cell).floor().max(0.0) as usize).min(self.nx - 1);
        let j = (((xy[1] - self.y0) / self.cell).floor().max(0.0) as usize).min(self.ny - 1);
        self.cells[j * self.nx + i]
    }
}

impl Renderer {
    /// A renderer with the drawn person figure.
    pub fn new(spec: CameraSpec, seed: u64) -> Renderer {
        Renderer {
            spec,
            person: Sprite::drawn_person(),
            seed,
        }
    }

    /// Uses `sprite` (e.g. a person cut from a photograph) for the lost person.
    pub fn with_person_sprite(mut self, sprite: Sprite) -> Renderer {
        self.person = sprite;
        self
    }

    pub fn spec(&self) -> &CameraSpec {
        &self.spec
    }

    /// Bytes of one BGR frame.
    pub fn frame_bytes(&self) -> usize {
        self.spec.image_width as usize * self.spec.image_height as usize * 3
    }

    /// One frame as a new BGR buffer.
    pub fn render(&self, world: &World, pose: &CameraPose) -> Vec<u8> {
        let mut out = vec![0; self.frame_bytes()];
        self.render_into(world, pose, &mut out);
        out
    }

    /// One frame into `out` (`width * height * 3` BGR bytes), e.g. straight into a loaned
    /// shared-memory slot. A buffer of the wrong size is left untouched.
    pub fn render_into(&self, world: &World, pose: &CameraPose, out: &mut [u8]) {
        if out.len() != self.frame_bytes() {
            return;
        }
        let s = &self.spec;
        let (w, h) = (s.image_width as usize, s.image_height as usize);
        let fx = s.focal_px();
        let fy = h as f64 / 2.0 / (s.vfov_deg.to_radians() / 2.0).tan();
        let (f, r, u) = pose.axes();
        let cam = world.frame().to_enu(&pose.position);
        let ground_amsl = world.elevation_at(pose.position.latlon());
        let ground_u = cam.u - (pose.position.alt_amsl_m - ground_amsl);
        let height = (cam.u - ground_u).max(0.1);
        let max_range = 600.0_f64.max(20.0 * height);
        let ray = |x: f64, y: f64| {
            let (a, b) = ((x - w as f64 / 2.0) / fx, -(y - h as f64 / 2.0) / fy);
            [
                f[0] + a * r[0] + b * u[0],
                f[1] + a * r[1] + b * u[1],
                f[2] + a * r[2] + b * u[2],
            ]
        };
        let hit = |d: [f64; 3]| -> Option<[f64; 2]> {
            if d[2] >= -1e-6 {
                return None;
            }
            let t = height / -d[2];
            let p = [cam.e + d[0] * t, cam.n + d[1] * t];
            ((p[0] - cam.e).hypot(p[1] - cam.n) <= max_range).then_some(p)
        };
        // Footprint: sample the image border for the ground bounds.
        let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
        let border = (0..=16).flat_map(|i| {
            let t = i as f64 / 16.0;
            [
                (t * w as f64, 0.0),
                (t * w as f64, h as f64),
                (0.0, t * h as f64),
                (w as f64, t * h as f64),
            ]
        });
        for (x, y) in border {
            let d = ray(x, y);
            let p = hit(d).unwrap_or_else(|| {
                // Towards the horizon: clamp at the range limit along the ray's azimuth.
                let n = d[0].hypot(d[1]).max(1e-9);
                [cam.e + d[0] / n * max_range, cam.n + d[1] / n * max_range]
            });
            lo = [lo[0].min(p[0]), lo[1].min(p[1])];
            hi = [hi[0].max(p[0]), hi[1].max(p[1])];
        }
        let grid = CoverGrid::build(world, lo, hi);
        let centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
        let radius = ((hi[0] - lo[0]).hypot(hi[1] - lo[1]) / 2.0).min(max_range);
        let trails = world.trail_segments_near(centre, radius + 2.0);
        // Clues lying on the ground, as (xy, radius, colour).
        let flat: Vec<([f64; 2], f64, [f32; 3])> = world
            .objects()
            .iter()
            .filter(|o| !matches!(o.kind, WorldObjectKind::Person))
            .map(|o| {
                (
                    [o.enu[0], o.enu[1]],
                    o.size_m / 2.0,
                    colour_rgb(o.attributes.get("colour").map(String::as_str)),
                )
            })
            .filter(|(p, rad, _)| {
                p[0] + rad >= lo[0]
                    && p[0] - rad <= hi[0]
                    && p[1] + rad >= lo[1]
                    && p[1] - rad <= hi[1]
            })
            .collect();
        let seed = self.seed;
        for y in 0..h {
            for x in 0..w {
                let d = ray(x as f64 + 0.5, y as f64 + 0.5);
                let rgb = match hit(d) {
                    None => SKY,
                    Some(p) => {
                        let (base, water) = grid.at(p);
                        let mut c = if water { WATER } else { base };
                        if !water
                            && trails
                                .iter()
                                .any(|(a, b)| seg_dist(p, *a, *b) < TRAIL_HALF_WIDTH_M)
                        {
                            c = TRAIL;
                        }
                        for (o, rad, col) in &flat {
                            if (p[0] - o[0]).hypot(p[1] - o[1]) <= *rad {
                                c = *col;
                            }
                        }
                        let grain = value_noise(p[0], p[1], 0.15, seed) - 0.5;
                        let patch = value_noise(p[0], p[1], 4.0, seed ^ 0x55) - 0.5;
                        let k = 1.0 + 0.25 * grain + 0.3 * patch;
                        [c[0] * k, c[1] * k, c[2] * k]
                    }
                };
                let i = (y * w + x) * 3;
                out[i] = rgb[2].clamp(0.0, 255.0) as u8;
                out[i + 1] = rgb[1].clamp(0.0, 255.0) as u8;
                out[i + 2] = rgb[0].clamp(0.0, 255.0) as u8;
            }
        }
        for o in world.objects() {
            if matches!(o.kind, WorldObjectKind::Person) {
                let foot = [o.enu[0], o.enu[1], ground_u];
                let head = [o.enu[0], o.enu[1], ground_u + self.person.height_m];
                self.draw_billboard(out, &cam, (f, r, u), (fx, fy), foot, head, o.canopy);
            }
        }
    }

    /// Projects an ENU point to pixels; `None` behind the camera.
    fn project(
        &self,
        cam: &cairn_proto::Enu,
        (f, r, u): ([f64; 3], [f64; 3], [f64; 3]),
        (fx, fy): (f64, f64),
        p: [f64; 3],
    ) -> Option<(f64, f64)> {
        let v = [p[0] - cam.e, p[1] - cam.n, p[2] - cam.u];
        let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let z = dot(&v, &f);
        if z <= 0.5 {
            return None;
        }
        let (w, h) = (self.spec.image_width as f64, self.spec.image_height as f64);
        Some((
            w / 2.0 + fx * dot(&v, &r) / z,
            h / 2.0 - fy * dot(&v, &u) / z,
        ))
    }

    #[allow(clippy::too_many_arguments)]
    fn draw_billboard(
        &self,
        out: &mut [u8],
        cam: &cairn_proto::Enu,
        axes: ([f64; 3], [f64; 3], [f64; 3]),
        focal: (f64, f64),
        foot: [f64; 3],
        head: [f64; 3],
        canopy: f64,
    ) {
        let (Some(pf), Some(ph)) = (
            self.project(cam, axes, focal, foot),
            self.project(cam, axes, focal, head),
        ) else {
            return;
        };
        let sp = &self.person;
        // Upright in the image, between the projected feet and head; width by aspect ratio
        // at the same scale (metres per pixel across at the object's range).
        let tall = (pf.1 - ph.1).abs().max(1.0);
        let range =
            ((foot[0] - cam.e).powi(2) + (foot[1] - cam.n).powi(2) + (foot[2] - cam.u).powi(2))
                .sqrt()
                .max(0.5);
        let m_per_px = range / focal.0;
        let wide = (sp.width as f64 / sp.height as f64 * sp.height_m / m_per_px).max(1.0);
        let (x0, y0) = ((pf.0 + ph.0) / 2.0 - wide / 2.0, pf.1.min(ph.1));
        let (w, h) = (self.spec.image_width as i64, self.spec.image_height as i64);
        let visible = 1.0 - 0.9 * canopy.clamp(0.0, 1.0);
        let (xs, xe) = (x0.floor() as i64, (x0 + wide).ceil() as i64);
        let (ys, ye) = (y0.floor() as i64, (y0 + tall).ceil() as i64);
        for py in ys.max(0)..ye.min(h) {
            let v = ((py as f64 + 0.5 - y0) / tall).clamp(0.0, 0.9999);
            for px in xs.max(0)..xe.min(w) {
                let uu = ((px as f64 + 0.5 - x0) / wide).clamp(0.0, 0.9999);
                // Bilinear sample of the sprite.
                let (sx, sy) = (uu * sp.width as f64 - 0.5, v * sp.height as f64 - 0.5);
                let (ix, iy) = (sx.floor(), sy.floor());
                let (tx, ty) = (sx - ix, sy - iy);
                let at = |x: f64, y: f64| {
                    let x = x.clamp(0.0, sp.width as f64 - 1.0) as usize;
                    let y = y.clamp(0.0, sp.height as f64 - 1.0) as usize;
                    let i = (y * sp.width as usize + x) * 4;
                    [
                        sp.rgba[i] as f64,
                        sp.rgba[i + 1] as f64,
                        sp.rgba[i + 2] as f64,
                        sp.rgba[i + 3] as f64 / 255.0,
                    ]
                };
                let (a, b, c, d) = (
                    at(ix, iy),
                    at(ix + 1.0, iy),
                    at(ix, iy + 1.0),
                    at(ix + 1.0, iy + 1.0),
                );
                let s: [f64; 4] = std::array::from_fn(|k| {
                    (a[k] * (1.0 - tx) + b[k] * tx) * (1.0 - ty)
                        + (c[k] * (1.0 - tx) + d[k] * tx) * ty
                });
                let alpha = s[3] * visible;
                if alpha <= 0.0 {
                    continue;
                }
                let i = (py as usize * w as usize + px as usize) * 3;
                for (ch, src) in [(2, s[0]), (1, s[1]), (0, s[2])] {
                    let dst = out[i + ch] as f64;
                    out[i + ch] = (dst * (1.0 - alpha) + src * alpha)
                        .round()
                        .clamp(0.0, 255.0) as u8;
                }
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::world::map::MapData;
    use cairn_proto::GeoPoint;

    fn world() -> World {
        let text = r#"{"type":"FeatureCollection","name":"render test","source":"hand-made for this test","eco_region":"temperate","terrain":"flat","features":[
          {"type":"Feature","properties":{"kind":"landcover","cover":"open","canopy":0.0},
           "geometry":{"type":"Polygon","coordinates":[[[8.0,46.0],[8.004,46.0],[8.004,46.003],[8.0,46.003],[8.0,46.0]]]}},
          {"type":"Feature","properties":{"kind":"lake"},
           "geometry":{"type":"Polygon","coordinates":[[[8.0025,46.0],[8.004,46.0],[8.004,46.003],[8.0025,46.003],[8.0025,46.0]]]}}
        ]}"#;
        World::new(MapData::parse("t", text).unwrap())
    }

    #[test]
    fn sky_ground_and_water_where_the_geometry_says() {
        let w = world();
        let spec = CameraSpec {
            image_width: 160,
            image_height: 90,
            ..CameraSpec::default()
        };
        let r = Renderer::new(spec, 1);
        // The map's centre; the lake is its eastern half from 8.0025° E.
        let c = cairn_proto::LatLon::new(46.0015, 8.002);
        // Looking at the horizon: top half sky, bottom half ground.
        let pose = CameraPose {
            position: GeoPoint::new(c.lat, c.lon, 30.0, 30.0),
            heading_deg: 270.0,
            gimbal_pitch_deg: 0.0,
        };
        let img = r.render(&w, &pose);
        let px = |x: usize, y: usize| {
            let i = (y * 160 + x) * 3;
            [img[i + 2], img[i + 1], img[i]]
        };
        assert_eq!(px(80, 10), [170, 196, 224]);
        assert_ne!(px(80, 80), [170, 196, 224]);
        // Straight down at the map centre, lake to the east: blue on the right, green left.
        // The lake's shore is 38 m east of the centre; from 120 m up the 70° lens sees
        // ±84 m across, so column 150 is ~73 m east (water) and column 10 ~73 m west (meadow).
        // (From 60 m, as this test first had it, column 150 is 36.8 m east: still meadow.)
        let down = CameraPose {
            position: GeoPoint::new(c.lat, c.lon, 120.0, 120.0),
            heading_deg: 0.0,
            gimbal_pitch_deg: -90.0,
        };
        let img = r.render(&w, &down);
        let px = |x: usize, y: usize| {
            let i = (y * 160 + x) * 3;
            [img[i + 2] as i32, img[i + 1] as i32, img[i] as i32]
        };
        let right = px(150, 45);
        let left = px(10, 45);
        assert!(right[2] > right[1], "water is blue: {right:?}");
        assert!(left[1] > left[2], "meadow is green: {left:?}");
        // Deterministic.
        assert_eq!(r.render(&w, &down), r.render(&w, &down));
    }

    #[test]
    fn the_person_scales_with_range() {
        let mut w = world();
        let kb = cairn_kb::KnowledgeBase::embedded().unwrap();
        let person = kb.clue("person_lying_shoreline").unwrap().clone();
        let at = w.to_latlon([-60.0, 0.0]);
        w.place(&person, at, WorldObjectKind::Person, None, 0.0);
        let spec = CameraSpec {
            image_width: 640,
            image_height: 360,
            ..CameraSpec::default()
        };
        let r = Renderer::new(spec, 1);
        let sprite_rows = |dist: f64| {
            let c = w.to_latlon([-60.0, -dist]);
            let pose = CameraPose {
                position: GeoPoint::new(c.lat, c.lon, dist * 0.2, dist * 0.2),
                heading_deg: 0.0,
                gimbal_pitch_deg: -(0.2_f64.atan().to_degrees()),
            };
            let img = r.render(&w, &pose);
            // Rows holding the jacket's red.
            (0..360)
                .filter(|&y| {
                    (0..640).any(|x| {
                        let i = (y * 640 + x) * 3;
                        img[i + 2] > 150 && img[i + 1] < 80 && img[i] < 80
                    })
                })
                .count()
        };
        let near = sprite_rows(20.0);
        let far = sprite_rows(40.0);
        assert!(near > 0 && far > 0);
        let ratio = near as f64 / far as f64;
        assert!((1.6..2.5).contains(&ratio), "{near} vs {far}");
    }
}
