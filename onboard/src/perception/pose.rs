//! The vehicle's recent poses from telemetry, so each camera frame is located with the pose at
//! (or nearest) its time. Sans-IO: the shell pushes every position update with its arrival
//! time; the detector thread asks for the pose at a frame's time.
//!
//! Between two samples the position is interpolated linearly and the heading along the short
//! way round; outside them the nearest sample is used. The answer carries its age (distance
//! in time to the nearest sample), which the caller checks against `max_pose_age_s`.

use std::collections::VecDeque;

use cairn_proto::{GeoPoint, MissionTime};

use super::config::CameraConfig;
use super::geoloc::{Attitude, CameraState, Gimbal};

/// One telemetry pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    pub at: MissionTime,
    pub position: GeoPoint,
    /// Vehicle attitude, degrees; yaw clockwise from north.
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub yaw_deg: f64,
}

impl PoseSample {
    /// The camera state for this pose with the configured gimbal.
    pub fn camera(&self, cam: &CameraConfig) -> CameraState {
        CameraState {
            position: self.position,
            attitude: Attitude {
                roll_deg: self.roll_deg,
                pitch_deg: self.pitch_deg,
                yaw_deg: self.yaw_deg,
            },
            gimbal: Gimbal {
                pan_deg: cam.gimbal_pan_deg,
                tilt_deg: cam.gimbal_tilt_deg,
                mount: cam.mount,
            },
        }
    }
}

/// A bounded, time-ordered history of poses.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    samples: VecDeque<PoseSample>,
    capacity: usize,
}

impl PoseHistory {
    /// Keeps the newest `capacity` samples (at least 2).
    pub fn new(capacity: usize) -> PoseHistory {
        PoseHistory {
            samples: VecDeque::new(),
            capacity: capacity.max(2),
        }
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Adds a sample; one older than the newest is ignored, one at the same time replaces it.
    pub fn push(&mut self, s: PoseSample) {
        if let Some(last) = self.samples.back_mut() {
            if s.at < last.at {
                return;
            }
            if s.at == last.at {
                *last = s;
                return;
            }
        }
        self.samples.push_back(s);
        while self.samples.len() > self.capacity {
            self.samples.pop_front();
        }
    }

    /// The pose at `t` and how far (in time) it is from the nearest real sample.
    pub fn at(&self, t: MissionTime) -> Option<(PoseSample, std::time::Duration)> {
        let first = self.samples.front()?;
        let last = self.samples.back()?;
        if t <= first.at {
            return Some((*first, first.at.since(t)));
        }
        if t >= last.at {
            return Some((*last, t.since(last.at)));
        }
        // First sample after t; the one before it is at or before t.
        let i = self.samples.partition_point(|s| s.at <= t);
        let (a, b) = (self.samples[i - 1], self.samples[i]);
        let span = b.at.since(a.at).as_secs_f64();
        let k = if span > 0.0 {
            t.since(a.at).as_secs_f64() / span
        } else {
            0.0
        };
        let lerp = |x: f64, y: f64| x + (y - x) * k;
        let dyaw = (b.yaw_deg - a.yaw_deg + 540.0).rem_euclid(360.0) - 180.0;
        let s = PoseSample {
            at: t,
            position: GeoPoint::new(
                lerp(a.position.lat, b.position.lat),
                lerp(a.position.lon, b.position.lon),
                lerp(a.position.alt_amsl_m, b.position.alt_amsl_m),
                lerp(a.position.alt_rel_m, b.position.alt_rel_m),
            ),
            roll_deg: lerp(a.roll_deg, b.roll_deg),
            pitch_deg: lerp(a.pitch_deg, b.pitch_deg),
            yaw_deg: (a.yaw_deg + dyaw * k).rem_euclid(360.0),
        };
        let age = t.since(a.at).min(b.at.since(t));
        Some((s, age))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn s(ms: u64, lat: f64, yaw: f64) -> PoseSample {
        PoseSample {
            at: MissionTime::from_millis(ms),
            position: GeoPoint::new(lat, 7.0, 500.0 + lat, 20.0),
            roll_deg: 0.0,
            pitch_deg: 0.0,
            yaw_deg: yaw,
        }
    }

    #[test]
    fn interpolates_between_samples_and_reports_age() {
        let mut h = PoseHistory::new(3);
        assert!(h.at(MissionTime::ZERO).is_none());
        h.push(s(1000, 46.0, 350.0));
        h.push(s(2000, 46.001, 10.0));
        let (p, age) = h.at(MissionTime::from_millis(1250)).unwrap();
        assert!((p.position.lat - 46.00025).abs() < 1e-9);
        assert!(
            (p.yaw_deg - 355.0).abs() < 1e-9,
            "short way round: {}",
            p.yaw_deg
        );
        assert_eq!(age, Duration::from_millis(250));
        // Outside: the nearest sample and its distance in time.
        let (p, age) = h.at(MissionTime::from_millis(2600)).unwrap();
        assert_eq!(p.position.lat, 46.001);
        assert_eq!(age, Duration::from_millis(600));
        let (_, age) = h.at(MissionTime::from_millis(400)).unwrap();
        assert_eq!(age, Duration::from_millis(600));
        // Bounded, and stale samples are ignored.
        h.push(s(3000, 46.002, 10.0));
        h.push(s(4000, 46.003, 10.0));
        h.push(s(3500, 47.0, 10.0));
        assert_eq!(h.len(), 3);
        let (p, _) = h.at(MissionTime::from_millis(1000)).unwrap();
        assert_eq!(p.position.lat, 46.001);
    }

    #[test]
    fn camera_state_uses_the_configured_gimbal() {
        let cam = CameraConfig {
            gimbal_tilt_deg: -35.0,
            ..CameraConfig::default()
        };
        let c = s(0, 46.0, 90.0).camera(&cam);
        assert_eq!(c.gimbal.tilt_deg, -35.0);
        assert_eq!(c.attitude.yaw_deg, 90.0);
    }
}
