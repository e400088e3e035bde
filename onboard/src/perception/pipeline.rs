//! The perception core (paper stage 1, after the detector): model boxes of one frame plus the
//! camera's state → labelled, calibrated (`C_cv`), geolocated observations with a JPEG
//! thumbnail → the [`ClueTracker`] → one [`ClueReport`] per object for the Local Planner.
//! Sans-IO: the frame, its camera state and the mission time are inputs.

use std::collections::BTreeMap;

use cairn_proto::{BoundingBox, ClueReport, DroneId, MissionTime, Thumbnail};
use serde::{Deserialize, Serialize};

use super::classmap::ClassMap;
use super::config::PerceptionConfig;
use super::decode::RawDetection;
use super::geoloc::{CameraState, Geolocator, Terrain};
use super::image::Image;
use super::track::{ClueTracker, Observation};
use super::{PerceptionConfigError, bad};

/// Thumbnail settings (TOML `[perception.thumbnail]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThumbnailConfig {
    /// Longest side of the crop after scaling, pixels.
    pub max_side_px: u32,
    /// Context around the box, as a fraction of its size on each side.
    pub margin: f64,
    /// JPEG quality, 1-100 (lowered automatically until the crop fits the byte budget).
    pub quality: u8,
    /// Byte budget for the mesh radio (at most `Thumbnail::MAX_BYTES`).
    pub max_bytes: usize,
}

impl Default for ThumbnailConfig {
    fn default() -> Self {
        ThumbnailConfig {
            max_side_px: 128,
            margin: 0.25,
            quality: 80,
            max_bytes: 16 * 1024,
        }
    }
}

impl ThumbnailConfig {
    pub fn validate(&self, prefix: &str) -> Result<(), PerceptionConfigError> {
        if !(16..=1024).contains(&self.max_side_px) {
            return Err(bad(
                format!("{prefix}max_side_px"),
                format!("{} is outside [16, 1024]", self.max_side_px),
            ));
        }
        if !(self.margin.is_finite() && (0.0..=2.0).contains(&self.margin)) {
            return Err(bad(
                format!("{prefix}margin"),
                format!("{} is outside [0, 2]", self.margin),
            ));
        }
        if !(1..=100).contains(&self.quality) {
            return Err(bad(
                format!("{prefix}quality"),
                format!("{} is outside [1, 100]", self.quality),
            ));
        }
        if !(1024..=Thumbnail::MAX_BYTES).contains(&self.max_bytes) {
            return Err(bad(
                format!("{prefix}max_bytes"),
                format!(
                    "{} is outside [1024, {}]",
                    self.max_bytes,
                    Thumbnail::MAX_BYTES
                ),
            ));
        }
        Ok(())
    }
}

/// A small JPEG of the box and some context, within the byte budget.
pub fn thumbnail(frame: &Image, bbox: &BoundingBox, cfg: &ThumbnailConfig) -> Option<Thumbnail> {
    let (mx, my) = (bbox.width * cfg.margin, bbox.height * cfg.margin);
    let crop = frame.crop(
        bbox.x - mx,
        bbox.y - my,
        bbox.width + 2.0 * mx,
        bbox.height + 2.0 * my,
    )?;
    let side = crop.width().max(crop.height());
    let small = if side > cfg.max_side_px {
        let k = cfg.max_side_px as f64 / side as f64;
        crop.resize_bilinear(
            ((crop.width() as f64 * k).round() as u32).max(1),
            ((crop.height() as f64 * k).round() as u32).max(1),
        )
    } else {
        crop
    };
    let mut q = cfg.quality;
    loop {
        let jpeg = small.encode_jpeg(q).ok()?;
        if jpeg.len() <= cfg.max_bytes {
            return Some(Thumbnail {
                jpeg,
                width: small.width(),
                height: small.height(),
            });
        }
        if q <= 10 {
            return None;
        }
        q = q.saturating_sub(15).max(10);
    }
}

/// The perception core for one drone.
pub struct Perception {
    classes: ClassMap,
    geolocator: Geolocator,
    terrain: Box<dyn Terrain + Send>,
    tracker: ClueTracker,
    thumbnail: ThumbnailConfig,
    stats: PerceptionStats,
}

impl std::fmt::Debug for Perception {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Perception")
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

/// Counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PerceptionStats {
    pub frames: u64,
    pub detections: u64,
    /// Classes the class map drops (empty label).
    pub ignored: u64,
    /// Boxes whose ray missed the ground (above the horizon, off the terrain data).
    pub not_located: u64,
    pub reports: u64,
}

impl Perception {
    /// `first_clue` numbers this drone's clue ids (see [`ClueTracker::new`]).
    pub fn new(
        cfg: &PerceptionConfig,
        classes: ClassMap,
        terrain: Box<dyn Terrain + Send>,
        drone: DroneId,
        first_clue: u64,
    ) -> Perception {
        Perception {
            classes,
            geolocator: Geolocator::new(cfg.camera.intrinsics(), cfg.uncertainty),
            terrain,
            tracker: ClueTracker::new(cfg.tracker, drone, first_clue),
            thumbnail: cfg.thumbnail,
            stats: PerceptionStats::default(),
        }
    }

    pub fn stats(&self) -> PerceptionStats {
        self.stats
    }

    pub fn class_map(&self) -> &ClassMap {
        &self.classes
    }

    /// Replaces the ground model (e.g. when a terrain tile is loaded).
    pub fn set_terrain(&mut self, terrain: Box<dyn Terrain + Send>) {
        self.terrain = terrain;
    }

    /// Turns one frame's boxes into observations (exposed for tests and logging).
    pub fn observations(
        &mut self,
        frame: &Image,
        camera: &CameraState,
        detections: &[RawDetection],
    ) -> Vec<Observation> {
        let k = self
            .geolocator
            .intrinsics
            .scaled_to(frame.width(), frame.height());
        let geo = Geolocator {
            intrinsics: k,
            ..self.geolocator
        };
        let mut out = Vec::new();
        for d in detections {
            self.stats.detections += 1;
            let Some(class) = self.classes.class(d.class) else {
                self.stats.ignored += 1;
                continue;
            };
            if class.label.is_empty() {
                self.stats.ignored += 1;
                continue;
            }
            let bbox = BoundingBox {
                x: d.rect.x0,
                y: d.rect.y0,
                width: d.rect.width(),
                height: d.rect.height(),
                image_width: frame.width(),
                image_height: frame.height(),
            };
            // Looking down, the box centre is over the object; looking across, its foot is.
            let (cx, cy) = d.rect.center();
            let px = if camera.gimbal.tilt_deg < -60.0 {
                (cx, cy)
            } else {
                (cx, d.rect.y1)
            };
            let fix = match geo.locate(camera, px, self.terrain.as_ref()) {
                Ok(f) => f,
                Err(_) => {
                    self.stats.not_located += 1;
                    continue;
                }
            };
            let mut attributes: BTreeMap<String, String> = class.attributes.clone();
            attributes.insert("detector_class".into(), class.name.clone());
            out.push(Observation {
                label: class.label.clone(),
                attributes,
                c_cv: class.calibration.apply(d.score as f64),
                bbox,
                position: fix.position,
                error_radius_m: fix.error_radius_m,
                thumbnail: thumbnail(frame, &bbox, &self.thumbnail),
            });
        }
        out
    }

    /// One frame: its boxes are located, labelled and tracked.
    pub fn handle_frame(
        &mut self,
        frame: &Image,
        camera: &CameraState,
        detections: &[RawDetection],
        now: MissionTime,
    ) {
        self.stats.frames += 1;
        for obs in self.observations(frame, camera, detections) {
            self.tracker.observe(obs, now);
        }
        self.tracker.handle_timeout(now);
    }

    /// Closes tracks that have gone out of sight.
    pub fn handle_timeout(&mut self, now: MissionTime) {
        self.tracker.handle_timeout(now);
    }

    pub fn poll_timeout(&self) -> Option<MissionTime> {
        self.tracker.poll_timeout()
    }

    /// The next finished clue report, for the Local Planner (`Agent::handle_detection`).
    pub fn poll_report(&mut self) -> Option<ClueReport> {
        let r = self.tracker.poll_report();
        if r.is_some() {
            self.stats.reports += 1;
        }
        r
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::perception::decode::Rect;
    use crate::perception::geoloc::{Attitude, FlatGround, Gimbal};
    use cairn_proto::GeoPoint;

    #[test]
    fn thumbnail_fits_budget_and_keeps_aspect() {
        let mut img = Image::filled(1280, 720, [40, 90, 30]);
        for (i, b) in img.data_mut().iter_mut().enumerate() {
            *b = b.wrapping_add((i * 7919 % 61) as u8); // texture, so JPEG has work to do
        }
        let bbox = BoundingBox {
            x: 600.0,
            y: 300.0,
            width: 200.0,
            height: 100.0,
            image_width: 1280,
            image_height: 720,
        };
        let cfg = ThumbnailConfig::default();
        let t = thumbnail(&img, &bbox, &cfg).unwrap();
        assert_eq!((t.width, t.height), (128, 64));
        assert!(t.jpeg.len() <= cfg.max_bytes);
        let tight = ThumbnailConfig {
            max_bytes: 1024,
            max_side_px: 512,
            ..cfg
        };
        if let Some(t) = thumbnail(&img, &bbox, &tight) {
            assert!(t.jpeg.len() <= 1024);
        }
    }

    #[test]
    fn frame_boxes_become_one_located_report() {
        let classes = ClassMap::fall_detection().unwrap();
        let mut p = Perception::new(
            &PerceptionConfig::default(),
            classes,
            Box::new(FlatGround(500.0)),
            DroneId::new("d2").unwrap(),
            7,
        );
        let cam = CameraState {
            position: GeoPoint::new(46.0, 7.0, 540.0, 40.0),
            attitude: Attitude::default(),
            gimbal: Gimbal::default(),
        };
        let frame = Image::filled(1280, 720, [0, 0, 0]);
        let det = RawDetection {
            rect: Rect::from_center(640.0, 360.0, 40.0, 20.0),
            class: 1,
            score: 0.8,
        };
        for i in 0..3 {
            p.handle_frame(&frame, &cam, &[det], MissionTime::from_millis(i * 500));
        }
        assert!(p.poll_report().is_none());
        p.handle_timeout(MissionTime::from_secs_f64(10.0));
        let r = p.poll_report().unwrap();
        assert_eq!(r.clue.as_str(), "d2:c7");
        assert_eq!(r.label, "person");
        assert_eq!(r.attributes["posture"], "lying");
        assert_eq!(r.attributes["detector_class"], "Fall");
        assert_eq!(r.frames, 3);
        assert!((r.c_cv - 0.8).abs() < 1e-6);
        assert!(r.position.distance_m(&cam.position) < 0.01);
        assert!((r.position.alt_amsl_m - 500.0).abs() < 0.01);
        assert!(r.error_radius_m > 1.0 && r.error_radius_m < 10.0);
        assert!(r.thumbnail.is_some());
        assert_eq!(p.stats().reports, 1);
    }
}
