//! Simulated detections over a socket (the SITL camera shortcut): each vehicle's
//! [`CameraModel`] looks at the scenario [`World`] from the vehicle's true pose a few times a
//! second, and every [`Detection`] goes as one UDP datagram to that vehicle's onboard agent,
//! where the real detector would sit. The datagram is a versioned `cairn_proto` [`Envelope`]
//! (JSON, schema [`cairn_proto::SCHEMA_VERSION`]) carrying a [`Message::ClueReport`], sent on
//! behalf of the drone (`sender` = the drone), so the agent decodes it with the same codec
//! and validation as everything else it receives.
//!
//! [`CameraFeed`] is the sans-IO core (truths and time in, datagrams out); [`spawn`] runs it
//! on a thread against any source of truths (normally [`crate::SimHandle::truths`]). Ground
//! truth about what produced each detection stays here ([`FeedRecord`]), for scoring only.

use crate::sim_thread::{SimThread, stopping};
use std::net::{SocketAddr, UdpSocket};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use cairn_proto::{ClueId, DroneId, Envelope, Message, MessageId, MissionTime, NodeId};
use serde::{Deserialize, Serialize};

use crate::autopilot::VehicleTruth;
use crate::world::{
    CameraConfigError, CameraModel, CameraPose, CameraSpec, DetectionSource, World, WorldObjectKind,
};

/// Camera feed settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraFeedConfig {
    /// Frames per second of mission time, per vehicle, in [0.01, 30].
    pub frame_hz: f64,
    /// Gimbal pitch, degrees (-90 = straight down, as the planner's sweep spacing assumes).
    pub gimbal_pitch_deg: f64,
    /// No frames below this height above home (on the ground, taking off), metres.
    pub min_alt_rel_m: f64,
    /// The camera and detector model.
    pub camera: CameraSpec,
    /// Seed of the detector's dice; vehicle `i` uses `seed + i`.
    pub seed: u64,
}

impl Default for CameraFeedConfig {
    fn default() -> Self {
        CameraFeedConfig {
            frame_hz: 2.0,
            gimbal_pitch_deg: -90.0,
            min_alt_rel_m: 5.0,
            camera: CameraSpec::default(),
            seed: 1,
        }
    }
}

impl CameraFeedConfig {
    /// Checks every field; the error names it.
    pub fn validate(&self) -> Result<(), CameraConfigError> {
        // At least 0.01 Hz: `1 / frame_hz` becomes a `Duration` (1e-300 panicked there).
        cairn_proto::time::check_range(self.frame_hz, 0.01, 30.0, "Hz")
            .map_err(|r| CameraConfigError::new("camera_feed.frame_hz", r.to_string()))?;
        if !(-90.0..=0.0).contains(&self.gimbal_pitch_deg) {
            return Err(CameraConfigError::new(
                "camera_feed.gimbal_pitch_deg",
                format!("{} must be in [-90, 0]", self.gimbal_pitch_deg),
            ));
        }
        if !(self.min_alt_rel_m.is_finite() && self.min_alt_rel_m >= 0.0) {
            return Err(CameraConfigError::new(
                "camera_feed.min_alt_rel_m",
                format!("{} must be >= 0", self.min_alt_rel_m),
            ));
        }
        self.camera.validate()
    }
}

/// Where one vehicle's detections go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FeedTarget {
    /// Vehicle index in the simulation.
    pub vehicle: usize,
    /// The drone the vehicle is (sender of its detections, owner of its clue ids).
    pub drone: DroneId,
    /// The agent's `[detections] sim_feed` address.
    pub addr: SocketAddr,
}

/// Ground truth of one datagram sent (never on the wire).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct FeedRecord {
    pub at: MissionTime,
    pub vehicle: usize,
    pub drone: DroneId,
    pub message: MessageId,
    pub clue: ClueId,
    pub label: String,
    /// Library id of the object seen; `None` for a false positive.
    pub object: Option<String>,
    /// Whether the object is the lost person.
    pub person: bool,
    /// Whether the object really belongs to the lost person (clues only).
    pub relevant: Option<bool>,
}

/// The sans-IO core: truths and time in, datagrams out.
pub struct CameraFeed {
    cfg: CameraFeedConfig,
    world: Arc<World>,
    targets: Vec<(FeedTarget, CameraModel, u64)>,
    next_frame: MissionTime,
    frames: u64,
}

impl CameraFeed {
    pub fn new(
        cfg: CameraFeedConfig,
        world: Arc<World>,
        targets: Vec<FeedTarget>,
    ) -> Result<CameraFeed, CameraConfigError> {
        cfg.validate()?;
        let targets = targets
            .into_iter()
            .map(|t| {
                let cam = CameraModel::new(cfg.camera, cfg.seed.wrapping_add(t.vehicle as u64));
                (t, cam, 0)
            })
            .collect();
        Ok(CameraFeed {
            cfg,
            world,
            targets,
            next_frame: MissionTime::ZERO,
            frames: 0,
        })
    }

    /// When the next frame is due.
    pub fn poll_timeout(&self) -> MissionTime {
        self.next_frame
    }

    /// Frames taken so far (all vehicles).
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Takes one frame per airborne vehicle if one is due at `now`; returns each detection
    /// as (destination, datagram, ground truth).
    pub fn frame(
        &mut self,
        truths: &[VehicleTruth],
        now: MissionTime,
    ) -> Vec<(SocketAddr, Vec<u8>, FeedRecord)> {
        let mut out = Vec::new();
        if now < self.next_frame {
            return out;
        }
        self.next_frame = now + cairn_proto::time::period(self.cfg.frame_hz);
        for (target, cam, n) in &mut self.targets {
            let Some(t) = truths.get(target.vehicle) else {
                continue;
            };
            if !t.armed || t.landed || t.position.alt_rel_m < self.cfg.min_alt_rel_m {
                continue;
            }
            self.frames += 1;
            let pose = CameraPose {
                position: t.position,
                heading_deg: t.yaw_deg,
                gimbal_pitch_deg: self.cfg.gimbal_pitch_deg,
            };
            for d in cam.observe(&self.world, &pose) {
                *n += 1;
                let clue = ClueId::from_drone(&target.drone, *n);
                let message = MessageId::from_u128(
                    (0x0053_494d_u128 << 104) | ((target.vehicle as u128) << 64) | u128::from(*n),
                );
                let (object, person, relevant) = match d.source {
                    DetectionSource::Object(i) => match self.world.objects().get(i) {
                        Some(o) => match o.kind {
                            WorldObjectKind::Person => (Some(o.clue_id.clone()), true, None),
                            WorldObjectKind::Clue { relevant } => {
                                (Some(o.clue_id.clone()), false, Some(relevant))
                            }
                        },
                        None => (None, false, None),
                    },
                    DetectionSource::FalsePositive => (None, false, None),
                };
                let report = d.to_clue_report(clue.clone(), target.drone.clone(), now);
                let env = Envelope::new(
                    message,
                    NodeId::Drone(target.drone.clone()),
                    *n,
                    now,
                    Message::ClueReport(report),
                );
                out.push((
                    target.addr,
                    cairn_proto::encode(&env),
                    FeedRecord {
                        at: now,
                        vehicle: target.vehicle,
                        drone: target.drone.clone(),
                        message,
                        clue,
                        label: d.label.clone(),
                        object,
                        person,
                        relevant,
                    },
                ));
            }
        }
        out
    }
}

/// A running feed thread.
pub struct CameraFeedHandle {
    records: Arc<Mutex<Vec<FeedRecord>>>,
    thread: SimThread,
}

impl CameraFeedHandle {
    /// Every datagram sent so far, with its ground truth.
    pub fn records(&self) -> Vec<FeedRecord> {
        self.records.lock().map(|r| r.clone()).unwrap_or_default()
    }

    pub fn stop(mut self) {
        self.thread.stop();
    }
}

/// Runs `feed` on its own thread: `truths` returns the simulation's time and vehicle truths
/// (e.g. `move || (sim.now(), sim.truths())`); datagrams leave from an ephemeral UDP port
/// on whichever interface routes to each agent (loopback, or a bridge to its host).
pub fn spawn(
    mut feed: CameraFeed,
    truths: impl Fn() -> (MissionTime, Vec<VehicleTruth>) + Send + 'static,
) -> Result<CameraFeedHandle, crate::SimError> {
    let sock = UdpSocket::bind(SocketAddr::from(([0, 0, 0, 0], 0)))?;
    let records = Arc::new(Mutex::new(Vec::new()));
    let rec = records.clone();
    let thread = SimThread::spawn("cairn-camera-feed", move |st| {
        while !stopping(&st) {
            let (now, truths) = truths();
            if now >= feed.poll_timeout() {
                for (addr, bytes, record) in feed.frame(&truths, now) {
                    if let Err(e) = sock.send_to(&bytes, addr) {
                        tracing::debug!(error = %e, %addr, "detection datagram not sent");
                    }
                    tracing::debug!(?record, "detection sent");
                    if let Ok(mut r) = rec.lock() {
                        r.push(record);
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    })?;
    Ok(CameraFeedHandle { records, thread })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 18: a rate of 1e-300 Hz passed `validate()` and `1 / frame_hz` panicked in
    /// `Duration::from_secs_f64`.
    #[test]
    fn a_frame_rate_below_the_range_is_refused_naming_field_and_range() {
        assert!(CameraFeedConfig::default().validate().is_ok());
        for hz in [1e-300, 0.0, 31.0, f64::NAN] {
            let c = CameraFeedConfig {
                frame_hz: hz,
                ..CameraFeedConfig::default()
            };
            let e = c.validate().unwrap_err().to_string();
            assert!(
                e.starts_with("camera_feed.frame_hz:") && e.contains("[0.01, 30] Hz"),
                "{hz}: {e}"
            );
        }
    }
}
