//! The simulated camera as real frames (issue 7): the [`Renderer`] draws what each vehicle's
//! camera sees at its true pose, and the frame goes into the iceoryx2 shared-memory service
//! the vehicle's onboard detector subscribes to (`cairn_proto::frames`, the same wire format
//! as `cairn-camera`), rendered straight into the loaned slot. So the agent's real
//! detector path (subscribe → letterbox → ONNX inference → decode → geolocate → track) runs
//! in SITL, not only the camera model's shortcut detections ([`crate::camera_feed`], which
//! stays the fast option).
//!
//! Opt-in per run ([`CameraFramesConfig::enabled`], off by default: rendering costs CPU) and
//! rate-limited in simulation time ([`CameraFramesConfig::frame_hz`]). [`CameraFrames`] is the
//! sans-IO core (truths and time in, which vehicle to render at which pose out); [`spawn`]
//! runs it on a thread against any source of truths (normally [`crate::SimHandle::truths`]).

use crate::sim_thread::{SimThread, stopping};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use cairn_proto::frames::{FramePose, FramePublisher, FrameServiceConfig, ipc};
use cairn_proto::{DroneId, MissionTime};
use serde::{Deserialize, Serialize};

use crate::autopilot::VehicleTruth;
use crate::world::{CameraConfigError, CameraPose, CameraSpec, Renderer, Sprite, World};

/// Rendered-camera settings (e.g. a harness's `[camera_frames]` TOML section).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraFramesConfig {
    /// Render and publish frames at all. Off by default: only runs that exercise the onboard
    /// detector pay for rendering.
    pub enabled: bool,
    /// Frames per second of simulation time, per vehicle, in [0.01, 10].
    pub frame_hz: f64,
    /// Gimbal pitch, degrees (0 at the horizon, -90 straight down), in [-90, 0].
    pub gimbal_pitch_deg: f64,
    /// No frames below this height above home (on the ground, taking off), metres.
    pub min_alt_rel_m: f64,
    /// The camera: field of view and image size (the detector-model fields are unused here).
    pub camera: CameraSpec,
    /// iceoryx2 service per vehicle; `{drone}` is replaced by the drone id. The agent's
    /// `perception.transport.service` default is the same pattern.
    pub service: String,
    /// Frames the detector may fall behind before the oldest is overwritten, in [1, 64].
    pub subscriber_buffer: usize,
    /// Put the vehicle's true camera pose into each frame header (the agent uses it only with
    /// `perception.pose_source = "frame"`; by default it pairs frames with its telemetry).
    pub header_pose: bool,
    /// Seed of the ground texture noise.
    pub seed: u64,
}

impl Default for CameraFramesConfig {
    fn default() -> Self {
        CameraFramesConfig {
            enabled: false,
            frame_hz: 2.0,
            gimbal_pitch_deg: -90.0,
            min_alt_rel_m: 5.0,
            camera: CameraSpec {
                image_width: 640,
                image_height: 360,
                ..CameraSpec::default()
            },
            service: "cairn/{drone}/camera/frames".into(),
            subscriber_buffer: 2,
            header_pose: true,
            seed: 1,
        }
    }
}

impl CameraFramesConfig {
    /// Checks every field; the error names it.
    pub fn validate(&self) -> Result<(), CameraConfigError> {
        // At least 0.01 Hz: `1 / frame_hz` becomes a `Duration` (1e-300 panicked there).
        cairn_proto::time::check_range(self.frame_hz, 0.01, 10.0, "Hz")
            .map_err(|r| CameraConfigError::new("camera_frames.frame_hz", r.to_string()))?;
        if !(-90.0..=0.0).contains(&self.gimbal_pitch_deg) {
            return Err(CameraConfigError::new(
                "camera_frames.gimbal_pitch_deg",
                format!("{} must be in [-90, 0]", self.gimbal_pitch_deg),
            ));
        }
        if !(self.min_alt_rel_m.is_finite() && self.min_alt_rel_m >= 0.0) {
            return Err(CameraConfigError::new(
                "camera_frames.min_alt_rel_m",
                format!("{} must be >= 0", self.min_alt_rel_m),
            ));
        }
        if self.service.trim().is_empty() {
            return Err(CameraConfigError::new("camera_frames.service", "empty"));
        }
        if !(1..=64).contains(&self.subscriber_buffer) {
            return Err(CameraConfigError::new(
                "camera_frames.subscriber_buffer",
                format!("{} must be in [1, 64]", self.subscriber_buffer),
            ));
        }
        self.camera.validate().map_err(|e| CameraConfigError {
            field: format!("camera_frames.{}", e.field),
            reason: e.reason,
        })
    }

    /// The service name for one drone.
    pub fn service_for(&self, drone: &DroneId) -> String {
        self.service.replace("{drone}", drone.as_str())
    }
}

/// One vehicle whose camera is rendered.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameTarget {
    /// Vehicle index in the simulation.
    pub vehicle: usize,
    /// The drone the vehicle is (names its frame service).
    pub drone: DroneId,
}

/// One frame to render: which target, at which pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameJob {
    /// Index into the targets.
    pub target: usize,
    pub pose: CameraPose,
}

/// The sans-IO core: truths and time in, render jobs out.
#[derive(Debug, Clone)]
pub struct CameraFrames {
    cfg: CameraFramesConfig,
    targets: Vec<FrameTarget>,
    next_frame: MissionTime,
}

impl CameraFrames {
    pub fn new(
        cfg: CameraFramesConfig,
        targets: Vec<FrameTarget>,
    ) -> Result<CameraFrames, CameraConfigError> {
        cfg.validate()?;
        Ok(CameraFrames {
            cfg,
            targets,
            next_frame: MissionTime::ZERO,
        })
    }

    pub fn config(&self) -> &CameraFramesConfig {
        &self.cfg
    }

    pub fn targets(&self) -> &[FrameTarget] {
        &self.targets
    }

    /// When the next frame is due.
    pub fn poll_timeout(&self) -> MissionTime {
        self.next_frame
    }

    /// The frames due at `now`: one per airborne target vehicle, at its true pose.
    pub fn jobs(&mut self, truths: &[VehicleTruth], now: MissionTime) -> Vec<FrameJob> {
        if now < self.next_frame {
            return Vec::new();
        }
        self.next_frame = now + cairn_proto::time::period(self.cfg.frame_hz);
        self.targets
            .iter()
            .enumerate()
            .filter_map(|(i, target)| {
                let t = truths.get(target.vehicle)?;
                if !t.armed || t.landed || t.position.alt_rel_m < self.cfg.min_alt_rel_m {
                    return None;
                }
                Some(FrameJob {
                    target: i,
                    pose: CameraPose {
                        position: t.position,
                        heading_deg: t.yaw_deg,
                        gimbal_pitch_deg: self.cfg.gimbal_pitch_deg,
                    },
                })
            })
            .collect()
    }
}

/// The header pose of a rendered frame (a stabilised gimbal: level, pointing along heading).
pub fn frame_pose(pose: &CameraPose) -> FramePose {
    FramePose {
        position: pose.position,
        roll_deg: 0.0,
        pitch_deg: 0.0,
        yaw_deg: pose.heading_deg,
        gimbal_pan_deg: 0.0,
        gimbal_tilt_deg: pose.gimbal_pitch_deg,
        body_fixed: false,
    }
}

/// Counters of one target's camera.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct CameraFramesStats {
    pub drone: String,
    pub service: String,
    pub rendered: u64,
    pub published: u64,
    /// No free shared-memory slot: the frame was dropped at the camera (never blocks).
    pub dropped: u64,
    /// Longest render into the slot, milliseconds of wall time.
    pub longest_render_ms: u64,
}

/// A running rendered-camera thread.
pub struct CameraFramesHandle {
    stats: Arc<Mutex<Vec<CameraFramesStats>>>,
    thread: SimThread,
}

impl CameraFramesHandle {
    /// Per-target counters so far.
    pub fn stats(&self) -> Vec<CameraFramesStats> {
        self.stats.lock().map(|s| s.clone()).unwrap_or_default()
    }

    pub fn stop(mut self) {
        self.thread.stop();
    }
}

/// Opens one iceoryx2 publisher per target and renders on a thread: `truths` returns the
/// simulation's time and vehicle truths (e.g. `move || (sim.now(), sim.truths())`).
/// `person` replaces the drawn figure of the lost person (e.g. a cut-out of a photograph the
/// detector recognises). Returns `Ok(None)` when the config is not enabled.
pub fn spawn(
    mut frames: CameraFrames,
    world: Arc<World>,
    person: Option<Sprite>,
    truths: impl Fn() -> (MissionTime, Vec<VehicleTruth>) + Send + 'static,
) -> Result<Option<CameraFramesHandle>, crate::SimError> {
    let cfg = frames.config().clone();
    if !cfg.enabled {
        return Ok(None);
    }
    let mut renderer = Renderer::new(cfg.camera, cfg.seed);
    if let Some(s) = person {
        renderer = renderer.with_person_sprite(s);
    }
    let (w, h) = (cfg.camera.image_width, cfg.camera.image_height);
    let services: Vec<(String, String)> = frames
        .targets()
        .iter()
        .map(|t| (t.drone.to_string(), cfg.service_for(&t.drone)))
        .collect();
    let stats = Arc::new(Mutex::new(
        services
            .iter()
            .map(|(drone, service)| CameraFramesStats {
                drone: drone.clone(),
                service: service.clone(),
                ..CameraFramesStats::default()
            })
            .collect::<Vec<_>>(),
    ));
    let st = stats.clone();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
    let frame_bytes = renderer.frame_bytes();
    let thread = SimThread::spawn("cairn-camera-frames", move |sp| {
        // iceoryx2 ports stay on the thread that opened them.
        let mut publishers = Vec::new();
        for (drone, service) in &services {
            let sc = FrameServiceConfig {
                service: service.clone(),
                max_frame_bytes: frame_bytes,
                subscriber_buffer: cfg.subscriber_buffer,
            };
            match FramePublisher::<ipc::Service>::open(&sc) {
                Ok(p) => publishers.push(p),
                Err(e) => {
                    let _ = ready_tx.send(Err(format!("camera_frames `{service}`: {e}")));
                    return;
                }
            }
            tracing::info!(%drone, %service, "publishing rendered camera frames");
        }
        let _ = ready_tx.send(Ok(()));
        while !stopping(&sp) {
            let (now, truths) = truths();
            for job in frames.jobs(&truths, now) {
                let Some(p) = publishers.get_mut(job.target) else {
                    continue;
                };
                let pose = cfg.header_pose.then(|| frame_pose(&job.pose));
                let t0 = std::time::Instant::now();
                let r = p.publish_with(w, h, now, pose.as_ref(), |buf| {
                    renderer.render_into(&world, &job.pose, buf)
                });
                let ms = t0.elapsed().as_millis() as u64;
                if let Ok(mut s) = st.lock()
                    && let Some(s) = s.get_mut(job.target)
                {
                    let ps = p.stats();
                    s.rendered += u64::from(matches!(r, Ok(true)));
                    s.published = ps.published;
                    s.dropped = ps.dropped;
                    s.longest_render_ms = s.longest_render_ms.max(ms);
                }
                if let Err(e) = r {
                    tracing::warn!(error = %e, "rendered frame not published");
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    })?;
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            thread.join();
            return Err(crate::SimError::Config(e));
        }
        Err(_) => {
            thread.join();
            return Err(crate::SimError::Thread(
                "camera frames thread stopped during start-up".into(),
            ));
        }
    }
    Ok(Some(CameraFramesHandle { stats, thread }))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use cairn_proto::frames::{FrameHeader, FrameSubscriber};

    fn truth(alt_rel: f64, armed: bool) -> VehicleTruth {
        let cfg = crate::SimConfig::default();
        let mut swarm = crate::Swarm::new(cfg).unwrap();
        swarm.step(Duration::from_millis(100));
        let mut t = swarm.truth(0).unwrap();
        t.position.alt_rel_m = alt_rel;
        t.armed = armed;
        t.landed = !armed;
        t
    }

    #[test]
    fn config_defaults_are_off_and_validate() {
        let c = CameraFramesConfig::default();
        assert!(!c.enabled);
        c.validate().unwrap();
        assert_eq!(
            c.service_for(&DroneId::new("uav-2").unwrap()),
            "cairn/uav-2/camera/frames"
        );
        let bad = CameraFramesConfig {
            frame_hz: 0.0,
            ..c.clone()
        };
        assert_eq!(bad.validate().unwrap_err().field, "camera_frames.frame_hz");
        // Issue 18: 1e-300 Hz passed and `1 / frame_hz` panicked `Duration::from_secs_f64`.
        let bad = CameraFramesConfig {
            frame_hz: 1e-300,
            ..CameraFramesConfig::default()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(
            e.contains("camera_frames.frame_hz: 1e-300 is outside [0.01, 10] Hz"),
            "{e}"
        );
        let text = toml::to_string(&c).unwrap();
        assert_eq!(toml::from_str::<CameraFramesConfig>(&text).unwrap(), c);
    }

    #[test]
    fn jobs_are_rate_limited_and_only_for_airborne_vehicles() {
        let targets = vec![FrameTarget {
            vehicle: 0,
            drone: DroneId::new("uav-1").unwrap(),
        }];
        let cfg = CameraFramesConfig {
            enabled: true,
            frame_hz: 2.0,
            ..Default::default()
        };
        let mut f = CameraFrames::new(cfg, targets).unwrap();
        let ground = [truth(0.0, false)];
        assert!(f.jobs(&ground, MissionTime::ZERO).is_empty());
        let flying = [truth(20.0, true)];
        let t = MissionTime::from_millis(600);
        assert_eq!(f.jobs(&flying, t).len(), 1);
        assert!(f.jobs(&flying, MissionTime::from_millis(900)).is_empty());
        assert_eq!(f.jobs(&flying, MissionTime::from_millis(1100)).len(), 1);
        assert_eq!(f.poll_timeout(), MissionTime::from_millis(1600));
    }

    #[test]
    fn rendered_frames_arrive_in_the_drones_service() {
        let kb_dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../knowledge_base");
        let kb = cairn_kb::KnowledgeBase::load(&kb_dir).unwrap();
        let (scenario, map) = crate::world::ScenarioFile::load(
            kb_dir.join("scenarios/missions/lost_girl_bear_lake.toml"),
            &kb,
        )
        .unwrap();
        let world = Arc::new(World::with_truth(map, &scenario.truth, &kb).unwrap());
        let drone = DroneId::new(format!("t{}", std::process::id())).unwrap();
        let cfg = CameraFramesConfig {
            enabled: true,
            frame_hz: 10.0,
            camera: CameraSpec {
                image_width: 64,
                image_height: 36,
                ..CameraSpec::default()
            },
            service: "cairn/test/{drone}/frames".into(),
            ..Default::default()
        };
        let service = cfg.service_for(&drone);
        let mut sub = FrameSubscriber::<ipc::Service>::open(&FrameServiceConfig {
            service,
            max_frame_bytes: 64 * 36 * 3,
            subscriber_buffer: 2,
        })
        .unwrap();
        let mut t = truth(30.0, true);
        let p = scenario.truth.final_location;
        t.position = cairn_proto::GeoPoint::new(p.lat, p.lon, world.elevation_at(p) + 30.0, 30.0);
        let frames = CameraFrames::new(
            cfg,
            vec![FrameTarget {
                vehicle: 0,
                drone: drone.clone(),
            }],
        )
        .unwrap();
        let start = std::time::Instant::now();
        let handle = spawn(frames, world, None, move || {
            (
                MissionTime::from_secs_f64(start.elapsed().as_secs_f64()),
                vec![t.clone()],
            )
        })
        .unwrap()
        .unwrap();
        let mut got: Option<(FrameHeader, Vec<u8>)> = None;
        while got.is_none() && start.elapsed() < Duration::from_secs(10) {
            got = sub.receive().unwrap();
            std::thread::sleep(Duration::from_millis(10));
        }
        let stats = handle.stats();
        handle.stop();
        let (h, px) = got.expect("a frame arrives");
        assert_eq!((h.width, h.height), (64, 36));
        assert_eq!(px.len(), 64 * 36 * 3);
        assert!(px.iter().any(|&b| b != 0), "the frame is drawn");
        let pose = h.pose.unwrap();
        assert_eq!(pose.gimbal_tilt_deg, -90.0);
        assert!(stats[0].published >= 1);
    }
}
