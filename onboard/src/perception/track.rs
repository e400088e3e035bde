//! Merging detections of the same object across frames (track by ground position), so one
//! object gives one [`ClueReport`]. Sans-IO: observations and the mission time in, reports out.
//!
//! An observation joins the nearest open track with the same label whose position lies within
//! the sum of both 95 % error radii (at least `min_gate_m`); otherwise it starts a track. The
//! merged position is the inverse-variance mean; the radius stays the smallest single-frame
//! radius (frame errors share the attitude bias, so averaging does not shrink them like
//! 1/√n). A track with at least `min_frames` frames is reported once it has been out of sight
//! for `close_after_s`, or after `max_open_s` in view; the report carries the best frame's
//! box, `C_cv` and thumbnail. A reported track keeps absorbing sightings for `forget_after_s`
//! so the same object is not reported again on the next pass.

use std::collections::{BTreeMap, VecDeque};
use std::time::Duration;

use cairn_proto::{BoundingBox, ClueId, ClueReport, DroneId, GeoPoint, MissionTime, Thumbnail};
use serde::{Deserialize, Serialize};

use super::{PerceptionConfigError, bad};

/// One located detection in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub label: String,
    pub attributes: BTreeMap<String, String>,
    /// Calibrated `C_cv`.
    pub c_cv: f64,
    pub bbox: BoundingBox,
    pub position: GeoPoint,
    pub error_radius_m: f64,
    pub thumbnail: Option<Thumbnail>,
}

/// Tracker settings (TOML `[perception.tracker]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Frames needed before a track is reported (1 reports single sightings).
    pub min_frames: u32,
    /// A track is closed and reported after this long without a sighting, seconds.
    pub close_after_s: f64,
    /// A track still in view is reported after this long, seconds.
    pub max_open_s: f64,
    /// Smallest association gate, metres.
    pub min_gate_m: f64,
    /// A reported track is kept (absorbing sightings, not re-reported) this long, seconds.
    pub forget_after_s: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            min_frames: 2,
            close_after_s: 3.0,
            max_open_s: 20.0,
            min_gate_m: 3.0,
            forget_after_s: 300.0,
        }
    }
}

impl TrackerConfig {
    /// Checks ranges; the error names the field.
    pub fn validate(&self, prefix: &str) -> Result<(), PerceptionConfigError> {
        if self.min_frames == 0 {
            return Err(bad(format!("{prefix}min_frames"), "must be at least 1"));
        }
        for (name, v, lo, hi) in [
            ("close_after_s", self.close_after_s, 0.0, 3600.0),
            ("max_open_s", self.max_open_s, 0.1, 3600.0),
            ("min_gate_m", self.min_gate_m, 0.0, 1000.0),
            ("forget_after_s", self.forget_after_s, 0.0, 86_400.0),
        ] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(bad(
                    format!("{prefix}{name}"),
                    format!("{v} is outside [{lo}, {hi}]"),
                ));
            }
        }
        Ok(())
    }
}

#[derive(Debug, Clone)]
struct Track {
    label: String,
    first_seen: MissionTime,
    last_seen: MissionTime,
    frames: u32,
    /// Inverse-variance sums: Σw, Σw·lat, Σw·lon, Σw·alt.
    w: f64,
    wlat: f64,
    wlon: f64,
    walt: f64,
    alt_rel_offset: f64,
    min_radius: f64,
    best: Observation,
    reported: bool,
}

impl Track {
    fn new(obs: Observation, now: MissionTime) -> Track {
        let mut t = Track {
            label: obs.label.clone(),
            first_seen: now,
            last_seen: now,
            frames: 0,
            w: 0.0,
            wlat: 0.0,
            wlon: 0.0,
            walt: 0.0,
            alt_rel_offset: obs.position.alt_amsl_m - obs.position.alt_rel_m,
            min_radius: f64::INFINITY,
            best: obs.clone(),
            reported: false,
        };
        t.add(obs, now);
        t
    }

    fn add(&mut self, obs: Observation, now: MissionTime) {
        let r = obs.error_radius_m.max(0.05);
        let w = 1.0 / (r * r);
        self.w += w;
        self.wlat += w * obs.position.lat;
        self.wlon += w * obs.position.lon;
        self.walt += w * obs.position.alt_amsl_m;
        self.min_radius = self.min_radius.min(r);
        self.frames += 1;
        self.last_seen = now;
        if obs.c_cv > self.best.c_cv || self.frames == 1 {
            self.best = obs;
        }
    }

    fn position(&self) -> GeoPoint {
        let alt = self.walt / self.w;
        GeoPoint::new(
            self.wlat / self.w,
            self.wlon / self.w,
            alt,
            alt - self.alt_rel_offset,
        )
    }
}

/// The tracker: one per drone.
#[derive(Debug, Clone)]
pub struct ClueTracker {
    cfg: TrackerConfig,
    drone: DroneId,
    next_clue: u64,
    tracks: Vec<Track>,
    out: VecDeque<ClueReport>,
}

fn secs(d: f64) -> Duration {
    cairn_proto::time::secs(d)
}

impl ClueTracker {
    /// `first_clue` numbers this drone's clues (`ClueId::from_drone`); restart-safe callers
    /// pass a value past the ones already used.
    pub fn new(cfg: TrackerConfig, drone: DroneId, first_clue: u64) -> ClueTracker {
        ClueTracker {
            cfg,
            drone,
            next_clue: first_clue,
            tracks: Vec::new(),
            out: VecDeque::new(),
        }
    }

    /// Open and recently reported tracks.
    pub fn track_count(&self) -> usize {
        self.tracks.len()
    }

    /// Adds one observation.
    pub fn observe(&mut self, obs: Observation, now: MissionTime) {
        self.handle_timeout(now);
        let gate_min = self.cfg.min_gate_m;
        let best = self
            .tracks
            .iter_mut()
            .filter(|t| t.label == obs.label)
            .map(|t| {
                let d = t.position().distance_m(&obs.position);
                let gate = (t.min_radius + obs.error_radius_m).max(gate_min);
                (d, gate, t)
            })
            .filter(|(d, gate, _)| d <= gate)
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match best {
            Some((_, _, t)) => t.add(obs, now),
            None => self.tracks.push(Track::new(obs, now)),
        }
    }

    /// Closes tracks whose time has come; call on every frame and at [`Self::poll_timeout`].
    pub fn handle_timeout(&mut self, now: MissionTime) {
        let cfg = self.cfg;
        let mut i = 0;
        while i < self.tracks.len() {
            let t = &self.tracks[i];
            let unseen = now.since(t.last_seen);
            if t.reported {
                if unseen >= secs(cfg.forget_after_s) {
                    self.tracks.swap_remove(i);
                    continue;
                }
            } else if t.frames >= cfg.min_frames
                && (unseen >= secs(cfg.close_after_s)
                    || now.since(t.first_seen) >= secs(cfg.max_open_s))
            {
                let report = self.report(i);
                self.out.push_back(report);
            } else if t.frames < cfg.min_frames && unseen >= secs(cfg.close_after_s) {
                // Too few sightings: a one-frame false positive.
                self.tracks.swap_remove(i);
                continue;
            }
            i += 1;
        }
    }

    fn report(&mut self, i: usize) -> ClueReport {
        let clue = ClueId::from_drone(&self.drone, self.next_clue);
        self.next_clue += 1;
        let t = &mut self.tracks[i];
        t.reported = true;
        ClueReport {
            clue,
            drone: self.drone.clone(),
            detected_at: t.first_seen,
            label: t.label.clone(),
            bbox: t.best.bbox,
            c_cv: t.best.c_cv,
            position: t.position(),
            error_radius_m: t.min_radius,
            description: None,
            attributes: t.best.attributes.clone(),
            thumbnail: t.best.thumbnail.clone(),
            frames: t.frames,
        }
    }

    /// The next finished report.
    pub fn poll_report(&mut self) -> Option<ClueReport> {
        self.out.pop_front()
    }

    /// When [`Self::handle_timeout`] next has something to do.
    pub fn poll_timeout(&self) -> Option<MissionTime> {
        let cfg = self.cfg;
        self.tracks
            .iter()
            .map(|t| {
                if t.reported {
                    t.last_seen + secs(cfg.forget_after_s)
                } else {
                    let close = t.last_seen + secs(cfg.close_after_s);
                    if t.frames >= cfg.min_frames {
                        close.min(t.first_seen + secs(cfg.max_open_s))
                    } else {
                        close
                    }
                }
            })
            .min()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use cairn_proto::LatLon;

    fn obs(label: &str, east_m: f64, c: f64) -> Observation {
        let p = LatLon::new(46.5, 8.0).destination(90.0, east_m);
        Observation {
            label: label.into(),
            attributes: BTreeMap::new(),
            c_cv: c,
            bbox: BoundingBox {
                x: 10.0,
                y: 10.0,
                width: 5.0,
                height: 5.0,
                image_width: 100,
                image_height: 100,
            },
            position: GeoPoint::new(p.lat, p.lon, 1000.0, 0.0),
            error_radius_m: 2.0,
            thumbnail: None,
        }
    }

    fn t(s: f64) -> MissionTime {
        MissionTime::from_secs_f64(s)
    }

    fn tracker() -> ClueTracker {
        ClueTracker::new(TrackerConfig::default(), DroneId::new("d1").unwrap(), 1)
    }

    #[test]
    fn frames_of_one_object_merge_into_one_report() {
        let mut tr = tracker();
        for (i, (e, c)) in [(0.0, 0.5), (0.8, 0.7), (-0.6, 0.6), (0.3, 0.55)]
            .iter()
            .enumerate()
        {
            tr.observe(obs("person", *e, *c), t(i as f64 * 0.5));
        }
        tr.observe(obs("person", 50.0, 0.9), t(1.0)); // another object
        tr.handle_timeout(t(2.0));
        assert!(tr.poll_report().is_none(), "still in view");
        assert_eq!(tr.poll_timeout(), Some(t(4.0)));
        tr.handle_timeout(t(4.6));
        let r = tr.poll_report().unwrap();
        assert_eq!(r.frames, 4);
        assert_eq!(r.c_cv, 0.7);
        assert_eq!(r.detected_at, t(0.0));
        let truth = GeoPoint::new(46.5, 8.0, 1000.0, 0.0);
        assert!(r.position.distance_m(&truth) < 0.2);
        // The far single sighting was a false positive: dropped, not reported.
        assert!(tr.poll_report().is_none());
        // The same object on the next pass merges silently.
        tr.observe(obs("person", 0.2, 0.8), t(30.0));
        tr.observe(obs("person", 0.1, 0.8), t(30.5));
        tr.handle_timeout(t(40.0));
        assert!(tr.poll_report().is_none());
        assert_eq!(tr.track_count(), 1);
    }

    #[test]
    fn labels_and_distance_keep_tracks_apart() {
        let mut tr = tracker();
        for i in 0..3 {
            let s = i as f64 * 0.5;
            tr.observe(obs("person", 0.0, 0.6), t(s));
            tr.observe(obs("backpack", 0.5, 0.6), t(s));
            tr.observe(obs("person", 12.0, 0.6), t(s));
        }
        tr.handle_timeout(t(10.0));
        let mut labels: Vec<String> = std::iter::from_fn(|| tr.poll_report())
            .map(|r| r.label)
            .collect();
        labels.sort();
        assert_eq!(labels, vec!["backpack", "person", "person"]);
    }

    #[test]
    fn a_long_look_is_reported_while_still_in_view() {
        let mut tr = tracker();
        for i in 0..50 {
            tr.observe(obs("person", 0.0, 0.6), t(i as f64));
        }
        let r = tr.poll_report().unwrap();
        assert_eq!(r.frames, 20);
        assert!(tr.poll_report().is_none());
    }

    #[test]
    fn config_errors_name_the_field() {
        let c = TrackerConfig {
            close_after_s: -1.0,
            ..TrackerConfig::default()
        };
        let e = c.validate("t.").unwrap_err();
        assert_eq!(e.field, "t.close_after_s");
        assert_eq!(e.to_string(), "t.close_after_s: -1 is outside [0, 3600]");
    }
}
