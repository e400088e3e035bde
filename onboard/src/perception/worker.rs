//! The detector thread of the agent (the `detector` feature): blocking ONNX inference runs
//! here, never on the async agent loop.
//!
//! ```text
//! frame source ──► Detector (letterbox → infer → decode + NMS) ──► Perception core
//!  iceoryx2 subscriber (default)          pose at the frame's time ◄── PoseHistory (telemetry)
//!  or folder / video / device             located, tracked ──► bounded channel ──► agent loop
//! ```
//!
//! Frames are stamped on arrival with the agent's mission clock (the camera's own clock is not
//! the agent's; shared-memory latency is well under a frame) and paired with the telemetry
//! pose nearest that time, or the header's pose with `pose_source = "frame"`. The subscriber
//! always takes the newest frame and counts the ones it skips; the camera never waits for the
//! detector. Merged reports go to the agent through a bounded channel with `try_send`: a full
//! queue drops the report and counts it, so the thread never waits on the agent either.
//!
//! Start-up is synchronous: [`PerceptionWorker::start`] returns only once the model, class map,
//! ONNX Runtime and the frame source are open, with a clear error otherwise.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::classmap::ClassMap;
use super::config::{PerceptionConfig, PoseSource, SourceKind};
use super::detector::{Detector, DetectorOptions};
use super::geoloc::{CameraState, FlatGround};
use super::image::Image;
use super::pipeline::Perception;
use super::pose::PoseHistory;
use super::source::FrameSource;
use super::{PerceptionError, WorkerStats};
use cairn_proto::{ClueReport, DroneId, MissionTime};

/// Where the thread reads frames.
enum Input {
    #[cfg(feature = "iceoryx2")]
    Shm(Box<super::transport::FrameSubscriber<super::transport::ipc::Service>>),
    Local(Box<dyn FrameSource>),
}

/// Opens the agent's frame source (on the detector thread: iceoryx2 ports stay on their
/// thread). The agent only subscribes: folders, videos, devices and GStreamer pipelines are
/// read by the camera process (`cairn-camera`), so the agent binary does not link OpenCV's
/// video and image-file libraries (they cost ~60 MB of resident memory at start).
fn open_input(cfg: &PerceptionConfig, drone: &DroneId) -> Result<(Input, String), PerceptionError> {
    match cfg.source.kind {
        SourceKind::Iceoryx2 => {
            #[cfg(feature = "iceoryx2")]
            {
                let mut t = cfg.transport.clone();
                t.service = t.service_for(drone.as_str());
                let sub =
                    super::transport::FrameSubscriber::<super::transport::ipc::Service>::open(&t)?;
                Ok((Input::Shm(Box::new(sub)), format!("iceoryx2 {}", t.service)))
            }
            #[cfg(not(feature = "iceoryx2"))]
            {
                let _ = drone;
                Err(PerceptionError::Source(
                    "perception.source.kind = \"iceoryx2\" needs the `iceoryx2` feature".into(),
                ))
            }
        }
        kind => Err(PerceptionError::Source(format!(
            "perception.source.kind = {kind:?} is read by the camera process: run `cairn-camera \
             --config FILE` beside the agent, whose perception.source.kind stays \"iceoryx2\" \
             (in process, use PerceptionWorker::start_with_source)"
        ))),
    }
}

/// Opens a frame source on the detector thread (single-process mode: tests, replays).
pub type SourceOpener = Box<dyn FnOnce() -> Result<Box<dyn FrameSource>, PerceptionError> + Send>;

/// Loads the class map configured, or the built-in one.
pub fn load_class_map(cfg: &PerceptionConfig) -> Result<ClassMap, PerceptionError> {
    match &cfg.class_map_path {
        Some(p) => ClassMap::load(p),
        None => ClassMap::fall_detection(),
    }
}

/// A running detector thread.
pub struct PerceptionWorker {
    stats: Arc<Mutex<WorkerStats>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl PerceptionWorker {
    /// Loads everything and starts the thread. `now` is the agent's mission clock, `poses`
    /// the telemetry pose history the shell keeps, `reports` the agent loop's queue.
    /// `first_clue` numbers the clue ids (see [`super::ClueTracker::new`]).
    pub fn start(
        cfg: &PerceptionConfig,
        drone: DroneId,
        first_clue: u64,
        now: impl Fn() -> MissionTime + Send + 'static,
        poses: Arc<Mutex<PoseHistory>>,
        reports: tokio::sync::mpsc::Sender<ClueReport>,
    ) -> Result<PerceptionWorker, PerceptionError> {
        Self::start_inner(cfg, drone, first_clue, Box::new(now), poses, reports, None)
    }

    /// As [`Self::start`], reading frames in process from the source `open` returns (e.g.
    /// `|| source::open_configured(&cfg.source)`) instead of the iceoryx2 subscription,
    /// paced at `source.frame_hz`.
    pub fn start_with_source(
        cfg: &PerceptionConfig,
        drone: DroneId,
        first_clue: u64,
        now: impl Fn() -> MissionTime + Send + 'static,
        poses: Arc<Mutex<PoseHistory>>,
        reports: tokio::sync::mpsc::Sender<ClueReport>,
        open: SourceOpener,
    ) -> Result<PerceptionWorker, PerceptionError> {
        Self::start_inner(
            cfg,
            drone,
            first_clue,
            Box::new(now),
            poses,
            reports,
            Some(open),
        )
    }

    fn start_inner(
        cfg: &PerceptionConfig,
        drone: DroneId,
        first_clue: u64,
        now: Box<dyn Fn() -> MissionTime + Send>,
        poses: Arc<Mutex<PoseHistory>>,
        reports: tokio::sync::mpsc::Sender<ClueReport>,
        open: Option<SourceOpener>,
    ) -> Result<PerceptionWorker, PerceptionError> {
        let model = cfg
            .model_path
            .clone()
            .ok_or_else(|| PerceptionError::Model("perception.model_path is not set".into()))?;
        if !model.is_file() {
            return Err(PerceptionError::Io {
                path: model,
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "model file"),
            });
        }
        let classes = load_class_map(cfg)?;
        super::detector::resolve_dylib(cfg.ort_dylib_path.as_deref())?;
        let stats = Arc::new(Mutex::new(WorkerStats::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), PerceptionError>>();
        let (cfg, st, sp) = (cfg.clone(), stats.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("cairn-detector".into())
            .spawn(move || {
                let opened = (|| {
                    let detector = Detector::load(
                        &DetectorOptions {
                            model,
                            dylib: cfg.ort_dylib_path.clone(),
                            providers: cfg.execution_providers.clone(),
                            threads: cfg.threads,
                        },
                        &classes,
                    )?;
                    let (input, name) = match open {
                        Some(open) => (Input::Local(open()?), "in-process source".to_owned()),
                        None => open_input(&cfg, &drone)?,
                    };
                    Ok((detector, input, name))
                })();
                let (detector, input, name) = match opened {
                    Ok(x) => x,
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                tracing::info!(
                    provider = detector.provider().name(),
                    source = %name,
                    "perception running"
                );
                if let Ok(mut s) = st.lock() {
                    s.provider = detector.provider().name().to_owned();
                    s.source = name;
                }
                let _ = ready_tx.send(Ok(()));
                let perception = Perception::new(
                    &cfg,
                    classes,
                    Box::new(FlatGround(cfg.ground_amsl_m.unwrap_or(0.0))),
                    drone,
                    first_clue,
                );
                run(Loop {
                    cfg,
                    detector,
                    input,
                    perception,
                    now,
                    poses,
                    reports,
                    stats: st,
                    stop: sp,
                });
            })
            .map_err(|e| PerceptionError::Source(format!("detector thread: {e}")))?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(PerceptionWorker {
                stats,
                stop,
                thread: Some(thread),
            }),
            Ok(Err(e)) => {
                let _ = thread.join();
                Err(e)
            }
            Err(_) => {
                let _ = thread.join();
                Err(PerceptionError::Source(
                    "detector thread stopped during start-up".into(),
                ))
            }
        }
    }

    pub fn stats(&self) -> WorkerStats {
        self.stats.lock().map(|s| s.clone()).unwrap_or_default()
    }

    pub fn stop(mut self) {
        self.stop_and_join();
    }

    fn stop_and_join(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for PerceptionWorker {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

struct Loop {
    cfg: PerceptionConfig,
    detector: Detector,
    input: Input,
    perception: Perception,
    now: Box<dyn Fn() -> MissionTime + Send>,
    poses: Arc<Mutex<PoseHistory>>,
    reports: tokio::sync::mpsc::Sender<ClueReport>,
    stats: Arc<Mutex<WorkerStats>>,
    stop: Arc<AtomicBool>,
}

/// The newest frame from the input (skipping older queued ones) with its header pose.
type Fetched = Option<(Image, Option<CameraState>)>;

/// What one poll of the input gave.
struct Poll {
    frame: Fetched,
    received: u64,
    /// Skipped for a newer frame, or never arrived (sequence gaps).
    lost: u64,
    ended: bool,
}

fn fetch(l: &mut Loop, last_read: &mut Option<Instant>) -> Result<Poll, PerceptionError> {
    match &mut l.input {
        #[cfg(feature = "iceoryx2")]
        Input::Shm(sub) => {
            let before = sub.stats();
            let mut newest = None;
            let mut received = 0;
            while let Some(f) = sub.receive()? {
                received += 1;
                newest = Some((f.frame.image, f.camera));
            }
            let gaps = sub.stats().dropped - before.dropped;
            Ok(Poll {
                frame: newest,
                received,
                lost: received.saturating_sub(1) + gaps,
                ended: false,
            })
        }
        Input::Local(src) => {
            let every = cairn_proto::time::period(l.cfg.source.frame_hz);
            let idle = Poll {
                frame: None,
                received: 0,
                lost: 0,
                ended: false,
            };
            if last_read.is_some_and(|t| t.elapsed() < every) {
                return Ok(idle);
            }
            *last_read = Some(Instant::now());
            Ok(match src.next_frame((l.now)())? {
                Some(f) => Poll {
                    frame: Some((f.image, None)),
                    received: 1,
                    ..idle
                },
                None => Poll {
                    ended: true,
                    ..idle
                },
            })
        }
    }
}

fn run(mut l: Loop) {
    let mut last_read = None;
    let mut ended = false;
    while !l.stop.load(Ordering::Relaxed) {
        let fetched = if ended {
            Ok(Poll {
                frame: None,
                received: 0,
                lost: 0,
                ended: true,
            })
        } else {
            fetch(&mut l, &mut last_read)
        };
        let now = (l.now)();
        let mut frame = None;
        match fetched {
            Ok(p) => {
                ended = p.ended;
                if let Ok(mut s) = l.stats.lock() {
                    s.frames_dropped += p.lost;
                    s.frames_received += p.received;
                    s.source_ended = p.ended;
                }
                frame = p.frame;
            }
            Err(e) => {
                tracing::warn!(error = %e, "frame source error");
                if let Ok(mut s) = l.stats.lock() {
                    s.errors += 1;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        }
        if let Some((image, header_pose)) = frame {
            process(&mut l, &image, header_pose, now);
        } else {
            l.perception.handle_timeout(now);
            std::thread::sleep(Duration::from_millis(5));
        }
        while let Some(r) = l.perception.poll_report() {
            tracing::info!(clue = %r.clue, label = %r.label, c_cv = r.c_cv, frames = r.frames, "clue from the detector");
            let sent = l.reports.try_send(r);
            if let Ok(mut s) = l.stats.lock() {
                match sent {
                    Ok(()) => s.reports += 1,
                    Err(tokio::sync::mpsc::error::TrySendError::Full(_)) => s.reports_dropped += 1,
                    Err(tokio::sync::mpsc::error::TrySendError::Closed(_)) => return,
                }
            }
        }
    }
}

fn process(l: &mut Loop, image: &Image, header_pose: Option<CameraState>, now: MissionTime) {
    let pose = match (l.cfg.pose_source, header_pose) {
        (PoseSource::Frame, Some(c)) => Some(c),
        _ => {
            let max_age = cairn_proto::time::secs(l.cfg.max_pose_age_s);
            l.poses
                .lock()
                .ok()
                .and_then(|h| h.at(now))
                .filter(|(_, age)| *age <= max_age)
                .map(|(s, _)| s.camera(&l.cfg.camera))
        }
    };
    let Some(camera) = pose else {
        if let Ok(mut s) = l.stats.lock() {
            s.frames_without_pose += 1;
        }
        l.perception.handle_timeout(now);
        return;
    };
    let t0 = Instant::now();
    let boxes = match l.detector.detect(image) {
        Ok(b) => b,
        Err(e) => {
            tracing::warn!(error = %e, "detector failed on a frame");
            if let Ok(mut s) = l.stats.lock() {
                s.errors += 1;
            }
            return;
        }
    };
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let ground = l.cfg.ground_amsl_m.unwrap_or(
        // Level ground at the take-off point: AMSL minus the height above home.
        camera.position.alt_amsl_m - camera.position.alt_rel_m,
    );
    l.perception.set_terrain(Box::new(FlatGround(ground)));
    l.perception.handle_frame(image, &camera, &boxes, now);
    if let Ok(mut s) = l.stats.lock() {
        s.frames_processed += 1;
        s.detections += boxes.len() as u64;
        s.last_detect_ms = ms;
        let n = s.frames_processed as f64;
        s.mean_detect_ms += (ms - s.mean_detect_ms) / n;
    }
    tracing::debug!(boxes = boxes.len(), ms, "frame processed");
}
