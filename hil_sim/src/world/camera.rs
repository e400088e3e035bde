//! The camera model: which objects a drone's camera sees, and the detections the onboard
//! detector would report (paper stage 1: label, box, `C_cv`; description and attributes from
//! the clue library, as the paper's pre-tagged clue images).
//!
//! Geometry is a pinhole camera on a gimbal: heading (degrees from north) and pitch (0 at the
//! horizon, -90 straight down). Detection probability is a logistic function of the object's
//! size in pixels (equivalently its ground sample distance), scaled by how much of it the
//! canopy hides; false positives appear at a configurable rate per frame. Seeded (ChaCha8), so
//! a run replays exactly.

use cairn_proto::{BoundingBox, ClueId, ClueReport, DroneId, GeoPoint, MissionTime};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use super::model::World;

/// Camera and detector parameters (TOML section `[camera]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSpec {
    /// Horizontal field of view, degrees.
    pub hfov_deg: f64,
    /// Vertical field of view, degrees.
    pub vfov_deg: f64,
    pub image_width: u32,
    pub image_height: u32,
    /// Object size in pixels at which detection probability is half of `p_max`.
    pub px50: f64,
    /// Logistic width, pixels.
    pub px_scale: f64,
    /// Best per-frame detection probability in the open.
    pub p_max: f64,
    /// Fraction of canopy cover that hides an object (1: full canopy hides it completely).
    pub canopy_occlusion: f64,
    /// Expected false positives per frame.
    pub false_positive_rate: f64,
    /// Ground-position error (1 sigma) at zero range, metres.
    pub position_sigma_m: f64,
    /// Extra ground-position error per metre of slant range.
    pub position_sigma_per_m: f64,
}

impl Default for CameraSpec {
    /// A 4K-class gimbal camera with a 70° lens, downscaled to 1280 × 720 for the detector.
    fn default() -> Self {
        CameraSpec {
            hfov_deg: 70.0,
            vfov_deg: 43.0,
            image_width: 1280,
            image_height: 720,
            px50: 10.0,
            px_scale: 2.5,
            p_max: 0.9,
            canopy_occlusion: 0.9,
            false_positive_rate: 0.002,
            position_sigma_m: 0.8,
            position_sigma_per_m: 0.01,
        }
    }
}

/// A camera (or camera process) setting out of range, naming the field (`camera.hfov_deg`,
/// `camera_frames.frame_hz`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct CameraConfigError {
    pub field: String,
    pub reason: String,
}

impl CameraConfigError {
    pub(crate) fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        CameraConfigError {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

impl CameraSpec {
    /// Checks ranges; the error names the field.
    pub fn validate(&self) -> Result<(), CameraConfigError> {
        let check = |name: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(CameraConfigError::new(
                    format!("camera.{name}"),
                    format!("{v} is outside [{lo}, {hi}]"),
                ))
            }
        };
        check("hfov_deg", self.hfov_deg, 1.0, 170.0)?;
        check("vfov_deg", self.vfov_deg, 1.0, 170.0)?;
        check("image_width", self.image_width as f64, 16.0, 16384.0)?;
        check("image_height", self.image_height as f64, 16.0, 16384.0)?;
        check("px50", self.px50, 0.5, 1000.0)?;
        check("px_scale", self.px_scale, 0.1, 1000.0)?;
        check("p_max", self.p_max, 0.0, 1.0)?;
        check("canopy_occlusion", self.canopy_occlusion, 0.0, 1.0)?;
        check("false_positive_rate", self.false_positive_rate, 0.0, 10.0)?;
        check("position_sigma_m", self.position_sigma_m, 0.0, 100.0)?;
        check("position_sigma_per_m", self.position_sigma_per_m, 0.0, 1.0)
    }

    /// Focal length in pixels (horizontal).
    pub fn focal_px(&self) -> f64 {
        self.image_width as f64 / 2.0 / (self.hfov_deg.to_radians() / 2.0).tan()
    }

    /// Ground sample distance (m per pixel) at a slant range.
    pub fn gsd_m(&self, range_m: f64) -> f64 {
        range_m / self.focal_px()
    }

    /// Across-track width of the nadir footprint at a height above ground, metres.
    pub fn footprint_width_m(&self, height_m: f64) -> f64 {
        2.0 * height_m * (self.hfov_deg.to_radians() / 2.0).tan()
    }

    /// Detection probability for an object of `size_m` at `range_m` under `canopy`.
    pub fn detection_probability(&self, size_m: f64, range_m: f64, canopy: f64) -> f64 {
        let px = size_m / self.gsd_m(range_m.max(0.1));
        let logistic = 1.0 / (1.0 + (-(px - self.px50) / self.px_scale).exp());
        self.p_max * logistic * (1.0 - self.canopy_occlusion * canopy.clamp(0.0, 1.0))
    }
}

/// Where the camera is and where it points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    pub position: GeoPoint,
    /// Degrees clockwise from north.
    pub heading_deg: f64,
    /// Gimbal pitch, degrees: 0 at the horizon, -90 straight down.
    pub gimbal_pitch_deg: f64,
}

impl CameraPose {
    /// Camera axes in ENU: forward, right, up.
    pub fn axes(&self) -> ([f64; 3], [f64; 3], [f64; 3]) {
        let (sp, cp) = self.heading_deg.to_radians().sin_cos();
        let (st, ct) = self.gimbal_pitch_deg.to_radians().sin_cos();
        let f = [ct * sp, ct * cp, st];
        let r = [cp, -sp, 0.0];
        let u = [
            r[1] * f[2] - r[2] * f[1],
            r[2] * f[0] - r[0] * f[2],
            r[0] * f[1] - r[1] * f[0],
        ];
        (f, r, u)
    }
}

/// What produced a detection (ground truth; never put on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DetectionSource {
    /// Index into [`World::objects`].
    Object(usize),
    FalsePositive,
}

/// An object in the field of view (geometry only, before the detector's dice).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InView {
    pub object: usize,
    pub bbox: BoundingBox,
    pub range_m: f64,
    pub size_px: f64,
    pub p_detect: f64,
}

/// One detection, shaped like what the onboard detector reports.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    pub source: DetectionSource,
    pub label: String,
    pub bbox: BoundingBox,
    pub c_cv: f64,
    /// Estimated ground position (with error).
    pub position: GeoPoint,
    pub error_radius_m: f64,
    pub description: String,
    pub attributes: BTreeMap<String, String>,
}

impl Detection {
    /// The stage-1 wire report.
    pub fn to_clue_report(&self, clue: ClueId, drone: DroneId, at: MissionTime) -> ClueReport {
        ClueReport {
            clue,
            drone,
            detected_at: at,
            label: self.label.clone(),
            bbox: self.bbox,
            c_cv: self.c_cv,
            position: self.position,
            error_radius_m: self.error_radius_m,
            description: Some(self.description.clone()),
            attributes: self.attributes.clone(),
            thumbnail: None,
            frames: 1,
        }
    }
}

/// Labels the detector confuses with rocks, logs and shadows (false positives).
const CONFUSABLE: [&str; 6] = ["hat", "backpack", "cloth", "shoe", "person", "jacket"];

/// The camera model with its own seeded generator.
#[derive(Debug, Clone)]
pub struct CameraModel {
    spec: CameraSpec,
    rng: ChaCha8Rng,
}

impl CameraModel {
    pub fn new(spec: CameraSpec, seed: u64) -> CameraModel {
        CameraModel {
            spec,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    pub fn spec(&self) -> &CameraSpec {
        &self.spec
    }

    /// Objects in the field of view, with their boxes and detection probabilities.
    pub fn in_view(&self, world: &World, pose: &CameraPose) -> Vec<InView> {
        let s = &self.spec;
        let cam = world.frame().to_enu(&pose.position);
        let (f, r, u) = pose.axes();
        let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let (w, h) = (s.image_width as f64, s.image_height as f64);
        let fx = s.focal_px();
        let fy = h / 2.0 / (s.vfov_deg.to_radians() / 2.0).tan();
        let mut out = Vec::new();
        for (i, o) in world.objects().iter().enumerate() {
            let v = [o.enu[0] - cam.e, o.enu[1] - cam.n, o.enu[2] - cam.u];
            let z = dot(&v, &f);
            if z <= 0.5 {
                continue; // behind or at the lens
            }
            let x = w / 2.0 + fx * dot(&v, &r) / z;
            let y = h / 2.0 - fy * dot(&v, &u) / z;
            if !(0.0..w).contains(&x) || !(0.0..h).contains(&y) {
                continue;
            }
            let range = dot(&v, &v).sqrt();
            let size_px = o.size_m * fx / range;
            let half = (size_px / 2.0).max(1.0);
            let (x0, y0) = ((x - half).max(0.0), (y - half).max(0.0));
            let bbox = BoundingBox {
                x: x0,
                y: y0,
                width: ((x + half).min(w) - x0).max(1.0),
                height: ((y + half).min(h) - y0).max(1.0),
                image_width: s.image_width,
                image_height: s.image_height,
            };
            let p = s.detection_probability(o.size_m, range, o.canopy) * (1.0 - o.extra_occlusion);
            out.push(InView {
                object: i,
                bbox,
                range_m: range,
                size_px,
                p_detect: p,
            });
        }
        out
    }

    fn gauss(&mut self) -> f64 {
        crate::vehicle::gaussian(&mut self.rng)
    }

    /// One frame: rolls detection for every object in view and adds false positives.
    pub fn observe(&mut self, world: &World, pose: &CameraPose) -> Vec<Detection> {
        let mut out = Vec::new();
        for v in self.in_view(world, pose) {
            if self.rng.random::<f64>() >= v.p_detect {
                continue;
            }
            let o = &world.objects()[v.object];
            let sigma = self.spec.position_sigma_m + self.spec.position_sigma_per_m * v.range_m;
            let (dx, dy) = (self.gauss() * sigma, self.gauss() * sigma);
            let est = world.to_latlon([o.enu[0] + dx, o.enu[1] + dy]);
            let c_cv = match o.c_cv {
                Some(c) => c + 0.02 * self.gauss(),
                None => {
                    let vis = 1.0 - self.spec.canopy_occlusion * o.canopy;
                    0.3 + 0.65 * (1.0 - (-v.size_px / (3.0 * self.spec.px50)).exp()) * vis
                        + 0.04 * self.gauss()
                }
            }
            .clamp(0.05, 0.99);
            out.push(Detection {
                source: DetectionSource::Object(v.object),
                label: o.label.clone(),
                bbox: v.bbox,
                c_cv,
                position: GeoPoint::new(
                    est.lat,
                    est.lon,
                    o.ground_amsl_m,
                    o.ground_amsl_m - pose.position.alt_amsl_m + pose.position.alt_rel_m,
                ),
                // 95 % radius of a circular Gaussian: sigma * sqrt(-2 ln 0.05).
                error_radius_m: sigma * 2.4477,
                description: o.description.clone(),
                attributes: o.attributes.clone(),
            });
        }
        if self.rng.random::<f64>() < self.spec.false_positive_rate.min(1.0) {
            out.push(self.false_positive(world, pose));
        }
        out
    }

    fn false_positive(&mut self, world: &World, pose: &CameraPose) -> Detection {
        let s = self.spec;
        let (x, y) = (
            self.rng.random::<f64>() * s.image_width as f64,
            self.rng.random::<f64>() * s.image_height as f64,
        );
        // Ground point: the pixel's ray onto a level plane at the terrain below the drone.
        let ground = world.elevation_at(pose.position.latlon());
        let hgt = (pose.position.alt_amsl_m - ground).max(1.0);
        let (sp, cp) = pose.heading_deg.to_radians().sin_cos();
        let (st, ct) = pose.gimbal_pitch_deg.to_radians().sin_cos();
        let fx = s.focal_px();
        let fy = s.image_height as f64 / 2.0 / (s.vfov_deg.to_radians() / 2.0).tan();
        let (a, b) = (
            (x - s.image_width as f64 / 2.0) / fx,
            -(y - s.image_height as f64 / 2.0) / fy,
        );
        let f = [ct * sp, ct * cp, st];
        let r = [cp, -sp, 0.0];
        let u = [
            r[1] * f[2] - r[2] * f[1],
            r[2] * f[0] - r[0] * f[2],
            r[0] * f[1] - r[1] * f[0],
        ];
        let d = [
            f[0] + a * r[0] + b * u[0],
            f[1] + a * r[1] + b * u[1],
            f[2] + a * r[2] + b * u[2],
        ];
        let t = if d[2] < -0.05 { hgt / -d[2] } else { 200.0 };
        let t = t.min(400.0);
        let cam = world.frame().to_enu(&pose.position);
        let at = world.to_latlon([cam.e + d[0] * t, cam.n + d[1] * t]);
        let label = CONFUSABLE[self.rng.random_range(0..CONFUSABLE.len())];
        let size_px = self.rng.random_range(6.0..20.0);
        Detection {
            source: DetectionSource::FalsePositive,
            label: label.to_owned(),
            bbox: BoundingBox {
                x: (x - size_px / 2.0).max(0.0),
                y: (y - size_px / 2.0).max(0.0),
                width: size_px,
                height: size_px,
                image_width: s.image_width,
                image_height: s.image_height,
            },
            c_cv: self.rng.random_range(0.15..0.5),
            position: GeoPoint::new(
                at.lat,
                at.lon,
                ground,
                ground - pose.position.alt_amsl_m + pose.position.alt_rel_m,
            ),
            error_radius_m: (s.position_sigma_m + s.position_sigma_per_m * t) * 2.4477,
            description: format!(
                "An indistinct shape that might be a {label}; it could also be a rock, a log or a shadow."
            ),
            attributes: BTreeMap::new(),
        }
    }
}
