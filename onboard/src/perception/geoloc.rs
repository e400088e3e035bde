//! Geolocation: from a pixel to a point on the ground (paper stage 1, the clue's position).
//!
//! A pinhole camera on a gimbal on the vehicle. The pixel's ray is built in the camera frame
//! (forward, right, down), rotated into the vehicle's NED frame by the gimbal and, unless the
//! gimbal is stabilised, by the vehicle attitude, then intersected with the ground: a level
//! plane at a known height, or a terrain grid by ray marching and bisection. The error radius
//! propagates 1-σ uncertainties of attitude, gimbal, altitude above ground, GNSS position and
//! pixel through numerical Jacobians into a horizontal covariance, then takes the 95 % circle
//! of its largest axis.
//!
//! Conventions match `cairn-sim`'s camera model: heading/yaw in degrees clockwise from north,
//! gimbal tilt 0 at the horizon and -90 straight down, image origin top-left.

use cairn_proto::{Enu, EnuFrame, GeoPoint, LatLon};
use serde::{Deserialize, Serialize};

use super::{PerceptionConfigError, bad};

/// √χ²₂(0.95): the 95 % radius of a 2-D Gaussian per σ of its largest axis.
pub const CHI2_2_95_SQRT: f64 = 2.447_746_830_680_816;

/// Pinhole intrinsics, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraIntrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl CameraIntrinsics {
    /// From fields of view (degrees), principal point at the centre.
    pub fn from_fov(width: u32, height: u32, hfov_deg: f64, vfov_deg: f64) -> CameraIntrinsics {
        CameraIntrinsics {
            fx: width as f64 / 2.0 / (hfov_deg.to_radians() / 2.0).tan(),
            fy: height as f64 / 2.0 / (vfov_deg.to_radians() / 2.0).tan(),
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
            width,
            height,
        }
    }

    /// The same camera at another resolution (the detector may see a downscaled frame).
    pub fn scaled_to(&self, width: u32, height: u32) -> CameraIntrinsics {
        let (sx, sy) = (
            width as f64 / self.width as f64,
            height as f64 / self.height as f64,
        );
        CameraIntrinsics {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
            width,
            height,
        }
    }
}

/// Vehicle attitude, degrees (aerospace: roll right-wing-down, pitch nose-up, yaw from north).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Attitude {
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub yaw_deg: f64,
}

/// How the gimbal is mounted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GimbalMount {
    /// Roll and pitch stabilised; pan relative to the vehicle's yaw (the usual 3-axis gimbal).
    #[default]
    Stabilised,
    /// Fixed to the airframe: the vehicle's roll and pitch tilt the camera too.
    BodyFixed,
}

/// Gimbal angles relative to the vehicle, degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gimbal {
    /// Clockwise from the vehicle's nose.
    pub pan_deg: f64,
    /// 0 at the horizon, -90 straight down.
    pub tilt_deg: f64,
    pub mount: GimbalMount,
}

impl Default for Gimbal {
    fn default() -> Self {
        Gimbal {
            pan_deg: 0.0,
            tilt_deg: -90.0,
            mount: GimbalMount::Stabilised,
        }
    }
}

/// Where the camera is and how it points when a frame is taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraState {
    pub position: GeoPoint,
    pub attitude: Attitude,
    pub gimbal: Gimbal,
}

/// 1-σ uncertainties that set the error radius.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Uncertainty {
    /// Roll and pitch (vehicle, or the stabiliser's residual), degrees.
    pub tilt_deg: f64,
    /// Heading, degrees (magnetometer: a few degrees).
    pub yaw_deg: f64,
    /// Gimbal angle readback, degrees.
    pub gimbal_deg: f64,
    /// Height above the ground (barometer and terrain data), metres.
    pub height_m: f64,
    /// Vehicle horizontal position (GNSS), metres.
    pub horizontal_m: f64,
    /// Where in the box the object's ground contact is, pixels.
    pub pixel: f64,
}

impl Default for Uncertainty {
    /// A GNSS-only multirotor with a 3-axis gimbal and a barometer.
    fn default() -> Self {
        Uncertainty {
            tilt_deg: 1.0,
            yaw_deg: 2.0,
            gimbal_deg: 0.5,
            height_m: 1.5,
            horizontal_m: 1.5,
            pixel: 2.0,
        }
    }
}

impl Uncertainty {
    /// Checks ranges; the error names the field.
    pub fn validate(&self, prefix: &str) -> Result<(), PerceptionConfigError> {
        for (name, v) in [
            ("tilt_deg", self.tilt_deg),
            ("yaw_deg", self.yaw_deg),
            ("gimbal_deg", self.gimbal_deg),
            ("height_m", self.height_m),
            ("horizontal_m", self.horizontal_m),
            ("pixel", self.pixel),
        ] {
            if !(v.is_finite() && (0.0..=100.0).contains(&v)) {
                return Err(bad(
                    format!("{prefix}{name}"),
                    format!("{v} is outside [0, 100]"),
                ));
            }
        }
        Ok(())
    }
}

/// Ground height, metres above mean sea level.
pub trait Terrain {
    /// Elevation at a point, `None` outside the data.
    fn elevation_amsl(&self, at: LatLon) -> Option<f64>;
    /// Whether the ground is one level plane (fast, closed-form intersection).
    fn flat_height(&self) -> Option<f64> {
        None
    }
}

/// Level ground at one height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlatGround(pub f64);

impl Terrain for FlatGround {
    fn elevation_amsl(&self, _at: LatLon) -> Option<f64> {
        Some(self.0)
    }
    fn flat_height(&self) -> Option<f64> {
        Some(self.0)
    }
}

/// Why a [`TerrainGrid`] cannot be made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum TerrainGridError {
    /// Fewer than 2 × 2 posts, or not `rows × cols` heights.
    #[error("terrain grid: {heights} heights for {cols} x {rows} posts")]
    Posts {
        heights: usize,
        cols: usize,
        rows: usize,
    },
    #[error("terrain grid: cell size and heights must be finite")]
    NotFinite,
}

/// A regular elevation grid in a local ENU frame (e.g. from a DEM tile), bilinear between
/// posts.
#[derive(Debug, Clone, PartialEq)]
pub struct TerrainGrid {
    frame: EnuFrame,
    /// ENU of the south-west post, metres.
    origin_en: (f64, f64),
    cell_m: f64,
    cols: usize,
    rows: usize,
    /// Row-major from the south row, west to east; metres AMSL.
    heights: Vec<f64>,
}

impl TerrainGrid {
    /// `heights` is `rows × cols`, row 0 the southern edge.
    pub fn new(
        frame: EnuFrame,
        origin_en: (f64, f64),
        cell_m: f64,
        cols: usize,
        rows: usize,
        heights: Vec<f64>,
    ) -> Result<TerrainGrid, TerrainGridError> {
        if cols < 2 || rows < 2 || heights.len() != cols * rows {
            return Err(TerrainGridError::Posts {
                heights: heights.len(),
                cols,
                rows,
            });
        }
        if !(cell_m.is_finite() && cell_m > 0.0) || heights.iter().any(|h| !h.is_finite()) {
            return Err(TerrainGridError::NotFinite);
        }
        Ok(TerrainGrid {
            frame,
            origin_en,
            cell_m,
            cols,
            rows,
            heights,
        })
    }

    /// Elevation at local ENU (e, n).
    pub fn elevation_en(&self, e: f64, n: f64) -> Option<f64> {
        let gx = (e - self.origin_en.0) / self.cell_m;
        let gy = (n - self.origin_en.1) / self.cell_m;
        if !(0.0..=(self.cols - 1) as f64).contains(&gx)
            || !(0.0..=(self.rows - 1) as f64).contains(&gy)
        {
            return None;
        }
        let (x0, y0) = (
            (gx.floor() as usize).min(self.cols - 2),
            (gy.floor() as usize).min(self.rows - 2),
        );
        let (fx, fy) = (gx - x0 as f64, gy - y0 as f64);
        let h = |x: usize, y: usize| self.heights[y * self.cols + x];
        let south = h(x0, y0) * (1.0 - fx) + h(x0 + 1, y0) * fx;
        let north = h(x0, y0 + 1) * (1.0 - fx) + h(x0 + 1, y0 + 1) * fx;
        Some(south * (1.0 - fy) + north * fy)
    }
}

impl Terrain for TerrainGrid {
    fn elevation_amsl(&self, at: LatLon) -> Option<f64> {
        let p = self.frame.latlon_to_enu(&at);
        self.elevation_en(p.e, p.n)
    }
}

/// A located pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundFix {
    /// The ground point (`alt_rel_m` relative to the vehicle's home, as the vehicle's own).
    pub position: GeoPoint,
    /// 95 % horizontal error radius, metres.
    pub error_radius_m: f64,
    /// Camera-to-ground distance, metres.
    pub slant_range_m: f64,
}

/// Why a pixel could not be located.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeolocError {
    #[error("the pixel's ray does not reach the ground within {0} m")]
    NoIntersection(f64),
    #[error("no terrain data under the ray")]
    NoTerrain,
}

type V3 = [f64; 3];

fn rot_z(a: f64, v: V3) -> V3 {
    let (s, c) = a.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]
}

fn rot_y(a: f64, v: V3) -> V3 {
    let (s, c) = a.sin_cos();
    [c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2]]
}

fn rot_x(a: f64, v: V3) -> V3 {
    let (s, c) = a.sin_cos();
    [v[0], c * v[1] - s * v[2], s * v[1] + c * v[2]]
}

/// Additive perturbations of the pointing inputs (for the error Jacobian).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Delta {
    /// Roll and pitch of the gimbal base: the vehicle's own for a body-fixed camera, the
    /// stabiliser's residual (nominally 0) for a stabilised one. Degrees.
    roll: f64,
    pitch: f64,
    yaw: f64,
    tilt: f64,
    px: (f64, f64),
    height: f64,
}

impl Delta {
    fn scaled(&self, k: f64) -> Delta {
        Delta {
            roll: self.roll * k,
            pitch: self.pitch * k,
            yaw: self.yaw * k,
            tilt: self.tilt * k,
            px: (self.px.0 * k, self.px.1 * k),
            height: self.height * k,
        }
    }
}

/// The pixel's viewing direction in local ENU (not normalised).
pub fn pixel_ray_enu(k: &CameraIntrinsics, cam: &CameraState, px: (f64, f64)) -> V3 {
    ray(k, cam, px, &Delta::default())
}

fn ray(k: &CameraIntrinsics, cam: &CameraState, px: (f64, f64), dl: &Delta) -> V3 {
    // Camera frame (forward, right, down) = the gimbal's NED-style axes.
    let (u, v) = (px.0 + dl.px.0, px.1 + dl.px.1);
    let d = [1.0, (u - k.cx) / k.fx, (v - k.cy) / k.fy];
    let g = cam.gimbal;
    let a = cam.attitude;
    let (roll, pitch) = match g.mount {
        GimbalMount::Stabilised => (dl.roll, dl.pitch),
        GimbalMount::BodyFixed => (a.roll_deg + dl.roll, a.pitch_deg + dl.pitch),
    };
    let cam_in_base = rot_z(
        g.pan_deg.to_radians(),
        rot_y((g.tilt_deg + dl.tilt).to_radians(), d),
    );
    let ned = rot_z(
        (a.yaw_deg + dl.yaw).to_radians(),
        rot_y(pitch.to_radians(), rot_x(roll.to_radians(), cam_in_base)),
    );
    [ned[1], ned[0], -ned[2]]
}

/// Pixel → ground, with uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geolocator {
    pub intrinsics: CameraIntrinsics,
    pub uncertainty: Uncertainty,
    /// Rays are followed at most this far, metres.
    pub max_range_m: f64,
}

impl Geolocator {
    pub fn new(intrinsics: CameraIntrinsics, uncertainty: Uncertainty) -> Geolocator {
        Geolocator {
            intrinsics,
            uncertainty,
            max_range_m: 2000.0,
        }
    }

    /// The ground point in the camera-anchored ENU frame (origin at the camera).
    fn intersect(
        &self,
        frame: &EnuFrame,
        cam: &CameraState,
        px: (f64, f64),
        terrain: &dyn Terrain,
        dl: &Delta,
    ) -> Result<Enu, GeolocError> {
        let d = ray(&self.intrinsics, cam, px, dl);
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let d = [d[0] / norm, d[1] / norm, d[2] / norm];
        let cam_alt = cam.position.alt_amsl_m + dl.height;
        if let Some(h) = terrain.flat_height() {
            let drop = cam_alt - h;
            if d[2] >= -1e-9 || drop <= 0.0 {
                return Err(GeolocError::NoIntersection(self.max_range_m));
            }
            let t = drop / -d[2];
            if t > self.max_range_m {
                return Err(GeolocError::NoIntersection(self.max_range_m));
            }
            return Ok(Enu::new(d[0] * t, d[1] * t, d[2] * t));
        }
        // Ray march in steps of ~2 m (or finer near the camera), then bisect the crossing.
        let above = |t: f64| -> Result<f64, GeolocError> {
            let p = Enu::new(d[0] * t, d[1] * t, d[2] * t);
            let ll = frame.enu_to_latlon(&p);
            let g = terrain.elevation_amsl(ll).ok_or(GeolocError::NoTerrain)?;
            Ok(cam_alt + d[2] * t - g)
        };
        let step = 2.0;
        if above(0.0)? <= 0.0 {
            return Err(GeolocError::NoIntersection(0.0));
        }
        let mut t0 = 0.0;
        let mut t1 = step;
        while t1 <= self.max_range_m {
            if above(t1)? <= 0.0 {
                let (mut lo, mut hi) = (t0, t1);
                for _ in 0..40 {
                    let mid = 0.5 * (lo + hi);
                    if above(mid)? > 0.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                let t = 0.5 * (lo + hi);
                return Ok(Enu::new(d[0] * t, d[1] * t, d[2] * t));
            }
            t0 = t1;
            t1 += step;
        }
        Err(GeolocError::NoIntersection(self.max_range_m))
    }

    /// Locates a pixel. `alt_rel_m` of the result is relative to the vehicle's home.
    pub fn locate(
        &self,
        cam: &CameraState,
        px: (f64, f64),
        terrain: &dyn Terrain,
    ) -> Result<GroundFix, GeolocError> {
        let frame = EnuFrame::new(GeoPoint::new(
            cam.position.lat,
            cam.position.lon,
            cam.position.alt_amsl_m,
            cam.position.alt_rel_m,
        ));
        let p = self.intersect(&frame, cam, px, terrain, &Delta::default())?;
        // Numerical Jacobian (central differences at ±1σ) of the horizontal ground point over
        // each uncertain input; independent inputs, so the covariance is a sum of outer products.
        let u = self.uncertainty;
        let inputs = [
            Delta {
                roll: u.tilt_deg,
                ..Delta::default()
            },
            Delta {
                pitch: u.tilt_deg,
                ..Delta::default()
            },
            Delta {
                yaw: u.yaw_deg,
                ..Delta::default()
            },
            Delta {
                tilt: u.gimbal_deg,
                ..Delta::default()
            },
            Delta {
                px: (u.pixel, 0.0),
                ..Delta::default()
            },
            Delta {
                px: (0.0, u.pixel),
                ..Delta::default()
            },
            Delta {
                height: u.height_m,
                ..Delta::default()
            },
        ];
        let mut cov = [
            u.horizontal_m * u.horizontal_m,
            0.0,
            u.horizontal_m * u.horizontal_m,
        ]; // ee, en, nn
        for dl in inputs {
            let plus = self.intersect(&frame, cam, px, terrain, &dl).ok();
            let minus = self
                .intersect(&frame, cam, px, terrain, &dl.scaled(-1.0))
                .ok();
            let (de, dn) = match (plus, minus) {
                (Some(a), Some(b)) => ((a.e - b.e) / 2.0, (a.n - b.n) / 2.0),
                (Some(a), None) => (a.e - p.e, a.n - p.n),
                (None, Some(b)) => (p.e - b.e, p.n - b.n),
                // The ray grazes the horizon: the error is as large as the range limit.
                (None, None) => (self.max_range_m, self.max_range_m),
            };
            cov[0] += de * de;
            cov[1] += de * dn;
            cov[2] += dn * dn;
        }
        // Largest eigenvalue of the 2x2 covariance.
        let (a, b, c) = (cov[0], cov[1], cov[2]);
        let lmax = 0.5 * (a + c) + (0.25 * (a - c) * (a - c) + b * b).sqrt();
        let geo = frame.to_geo(&p);
        Ok(GroundFix {
            position: geo,
            error_radius_m: CHI2_2_95_SQRT * lmax.sqrt(),
            slant_range_m: p.norm(),
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn cam(alt: f64, yaw: f64, tilt: f64) -> CameraState {
        CameraState {
            position: GeoPoint::new(46.5, 8.0, 1000.0 + alt, alt),
            attitude: Attitude {
                roll_deg: 0.0,
                pitch_deg: 0.0,
                yaw_deg: yaw,
            },
            gimbal: Gimbal {
                pan_deg: 0.0,
                tilt_deg: tilt,
                mount: GimbalMount::Stabilised,
            },
        }
    }

    fn offset(from: &GeoPoint, to: &GeoPoint) -> (f64, f64) {
        let f = EnuFrame::new(*from);
        let p = f.to_enu(to);
        (p.e, p.n)
    }

    fn k() -> CameraIntrinsics {
        CameraIntrinsics::from_fov(1280, 720, 70.0, 43.0)
    }

    fn zero() -> Uncertainty {
        Uncertainty {
            tilt_deg: 0.0,
            yaw_deg: 0.0,
            gimbal_deg: 0.0,
            height_m: 0.0,
            horizontal_m: 0.0,
            pixel: 0.0,
        }
    }

    #[test]
    fn nadir_centre_is_straight_below_and_pixels_scale_with_height() {
        let g = Geolocator::new(k(), zero());
        let c = cam(50.0, 0.0, -90.0);
        let fix = g.locate(&c, (640.0, 360.0), &FlatGround(1000.0)).unwrap();
        let (e, n) = offset(&c.position, &fix.position);
        assert!(e.abs() < 1e-6 && n.abs() < 1e-6);
        assert!((fix.position.alt_amsl_m - 1000.0).abs() < 1e-3);
        assert!((fix.slant_range_m - 50.0).abs() < 1e-6);
        // Looking north with the camera down: image right is east, image top is north.
        let dx = 100.0;
        let fix = g
            .locate(&c, (640.0 + dx, 360.0 - dx), &FlatGround(1000.0))
            .unwrap();
        let (e, n) = offset(&c.position, &fix.position);
        let want = 50.0 * dx / k().fx;
        assert!((e - want).abs() < 1e-3, "{e} vs {want}");
        assert!((n - 50.0 * dx / k().fy).abs() < 1e-3, "{n}");
    }

    #[test]
    fn oblique_view_and_heading() {
        // Heading east, tilt -45°: the image centre hits the ground `h` metres east.
        let g = Geolocator::new(k(), zero());
        let c = cam(40.0, 90.0, -45.0);
        let fix = g.locate(&c, (640.0, 360.0), &FlatGround(1000.0)).unwrap();
        let (e, n) = offset(&c.position, &fix.position);
        assert!((e - 40.0).abs() < 1e-3 && n.abs() < 1e-3, "{e} {n}");
        // Above the horizon: no ground.
        let up = cam(40.0, 0.0, 10.0);
        assert!(g.locate(&up, (640.0, 360.0), &FlatGround(1000.0)).is_err());
    }

    #[test]
    fn body_fixed_camera_follows_the_vehicle_roll() {
        // Roll 30° right wing down, camera fixed pointing down: the centre ray leans west...
        // in NED a positive roll turns the body's down axis towards -y (west when facing north).
        let g = Geolocator::new(k(), zero());
        let mut c = cam(100.0, 0.0, -90.0);
        c.gimbal.mount = GimbalMount::BodyFixed;
        c.attitude.roll_deg = 30.0;
        let fix = g.locate(&c, (640.0, 360.0), &FlatGround(1000.0)).unwrap();
        let (e, n) = offset(&c.position, &fix.position);
        let want = -100.0 * 30_f64.to_radians().tan();
        assert!((e - want).abs() < 1e-3 && n.abs() < 1e-3, "{e} {n}");
    }

    #[test]
    fn terrain_grid_intersection_matches_a_sloped_plane() {
        // Ground rising 0.2 m per metre eastward; camera 60 m above the ground under it,
        // looking east at -30°. Closed form: t sin30 + ... solve 60 - t sin30 = 0.2 t cos30.
        let c = cam(60.0, 90.0, -30.0);
        let frame = EnuFrame::new(c.position);
        let (cols, rows, cell) = (201, 201, 5.0);
        let origin = (-500.0, -500.0);
        let mut heights = Vec::new();
        for _r in 0..rows {
            for col in 0..cols {
                heights.push(1000.0 + 0.2 * (origin.0 + col as f64 * cell));
            }
        }
        let grid = TerrainGrid::new(frame, origin, cell, cols, rows, heights).unwrap();
        let g = Geolocator::new(k(), zero());
        let fix = g.locate(&c, (640.0, 360.0), &grid).unwrap();
        let (s, co) = 30_f64.to_radians().sin_cos();
        let t = 60.0 / (s + 0.2 * co);
        let (e, n) = offset(&c.position, &fix.position);
        assert!((e - t * co).abs() < 0.05, "{e} vs {}", t * co);
        assert!(n.abs() < 0.05);
        assert!((fix.position.alt_amsl_m - (1000.0 + 0.2 * t * co)).abs() < 0.05);
        // Flat ground would have put it further: 60 / tan 30 = 103.9 m.
        assert!(t * co < 100.0);
    }

    #[test]
    fn error_radius_from_known_sigmas() {
        // Nadir at 100 m, only a 1° tilt residual: σ = 100 tan 1° along each axis (the 2nd
        // axis through the equivalent pixel shift), 95 % radius = 2.4477 σ.
        let mut u = zero();
        u.tilt_deg = 1.0;
        let g = Geolocator::new(k(), u);
        let c = cam(100.0, 0.0, -90.0);
        let fix = g.locate(&c, (640.0, 360.0), &FlatGround(1000.0)).unwrap();
        let sigma = 100.0 * 1_f64.to_radians().tan();
        assert!((fix.error_radius_m - CHI2_2_95_SQRT * sigma).abs() < 0.01 * sigma);
        // Only GNSS: radius = 2.4477 σ_gnss, independent of geometry.
        let mut u = zero();
        u.horizontal_m = 2.0;
        let g = Geolocator::new(k(), u);
        let fix = g.locate(&c, (100.0, 700.0), &FlatGround(1000.0)).unwrap();
        assert!((fix.error_radius_m - CHI2_2_95_SQRT * 2.0).abs() < 1e-9);
        // Height error at nadir centre moves nothing; off-centre it scales the offset.
        let mut u = zero();
        u.height_m = 5.0;
        let g = Geolocator::new(k(), u);
        let centre = g.locate(&c, (640.0, 360.0), &FlatGround(1000.0)).unwrap();
        assert!(centre.error_radius_m < 1e-6);
        let edge = g.locate(&c, (1280.0, 360.0), &FlatGround(1000.0)).unwrap();
        let off = 100.0 * 35_f64.to_radians().tan();
        let want = CHI2_2_95_SQRT * off * 5.0 / 100.0;
        assert!(
            (edge.error_radius_m - want).abs() < 0.01 * want,
            "{}",
            edge.error_radius_m
        );
    }

    #[test]
    fn radius_grows_with_altitude() {
        let g = Geolocator::new(k(), Uncertainty::default());
        let lo = g
            .locate(&cam(30.0, 0.0, -90.0), (640.0, 360.0), &FlatGround(1000.0))
            .unwrap();
        let hi = g
            .locate(&cam(120.0, 0.0, -90.0), (640.0, 360.0), &FlatGround(1000.0))
            .unwrap();
        assert!(hi.error_radius_m > lo.error_radius_m + 1.0);
    }
}
