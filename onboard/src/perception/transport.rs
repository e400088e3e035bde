//! Frame transport over iceoryx2 shared memory (the `iceoryx2` feature): the camera process
//! (or the simulator's rendered camera) publishes, the detector subscribes.
//!
//! The wire format and the iceoryx2 ports live in [`cairn_proto::frames`] (feature `frames`),
//! so `cairn-sim` publishes into the same service without depending on this crate. Each
//! sample is a [`HEADER_BYTES`] header (sequence number, capture time, size, and optionally
//! the camera's pose at capture) followed by the BGR pixels, written in place into the loaned
//! slot (`loan_slice_uninit`). The camera never blocks: a full subscriber queue overwrites its
//! oldest frame (safe overflow), and when every slot is still held by the detector the frame
//! is dropped at the camera; both kinds of drop are counted (the subscriber sees them as
//! sequence gaps). This module adapts those ports to the perception types ([`Image`],
//! [`CameraState`]).
//!
//! The service type is a parameter: [`ipc::Service`] between processes, [`local::Service`]
//! for a single-process mode (tests, the in-process harness).

use cairn_proto::MissionTime;
use cairn_proto::frames::{self as wire, FramePose, FrameServiceConfig, ServiceKind};

use super::PerceptionError;
use super::config::TransportConfig;
use super::geoloc::{Attitude, CameraState, Gimbal, GimbalMount};
use super::image::Image;
use super::source::Frame;

pub use cairn_proto::frames::{
    FrameHeader, HEADER_BYTES, PublisherStats, SubscriberStats, ipc, local,
};

fn tr(e: impl std::fmt::Display) -> PerceptionError {
    PerceptionError::Transport(e.to_string())
}

impl TransportConfig {
    /// The wire-level service settings.
    pub fn service_config(&self) -> FrameServiceConfig {
        FrameServiceConfig {
            service: self.service.clone(),
            max_frame_bytes: self.max_frame_bytes,
            subscriber_buffer: self.subscriber_buffer,
        }
    }
}

/// The header's pose for a camera state.
pub fn to_pose(c: &CameraState) -> FramePose {
    FramePose {
        position: c.position,
        roll_deg: c.attitude.roll_deg,
        pitch_deg: c.attitude.pitch_deg,
        yaw_deg: c.attitude.yaw_deg,
        gimbal_pan_deg: c.gimbal.pan_deg,
        gimbal_tilt_deg: c.gimbal.tilt_deg,
        body_fixed: matches!(c.gimbal.mount, GimbalMount::BodyFixed),
    }
}

/// The camera state a header's pose describes.
pub fn from_pose(p: &FramePose) -> CameraState {
    CameraState {
        position: p.position,
        attitude: Attitude {
            roll_deg: p.roll_deg,
            pitch_deg: p.pitch_deg,
            yaw_deg: p.yaw_deg,
        },
        gimbal: Gimbal {
            pan_deg: p.gimbal_pan_deg,
            tilt_deg: p.gimbal_tilt_deg,
            mount: if p.body_fixed {
                GimbalMount::BodyFixed
            } else {
                GimbalMount::Stabilised
            },
        },
    }
}

/// The camera process's end.
pub struct FramePublisher<S: ServiceKind = ipc::Service>(wire::FramePublisher<S>);

impl<S: ServiceKind> FramePublisher<S> {
    pub fn open(cfg: &TransportConfig) -> Result<FramePublisher<S>, PerceptionError> {
        wire::FramePublisher::open(&cfg.service_config())
            .map(FramePublisher)
            .map_err(tr)
    }

    pub fn stats(&self) -> PublisherStats {
        self.0.stats()
    }

    /// Publishes a frame whose pixels `fill` writes straight into shared memory (given the
    /// `width * height * 3` BGR bytes to fill, zeroed). Returns whether it went out; `false`
    /// is a counted drop. Never blocks.
    pub fn publish_with(
        &mut self,
        width: u32,
        height: u32,
        captured_at: MissionTime,
        camera: Option<&CameraState>,
        fill: impl FnOnce(&mut [u8]),
    ) -> Result<bool, PerceptionError> {
        let pose = camera.map(to_pose);
        self.0
            .publish_with(width, height, captured_at, pose.as_ref(), fill)
            .map_err(tr)
    }

    /// Publishes an image already in memory (one copy, into the loaned slot).
    pub fn publish(
        &mut self,
        image: &Image,
        captured_at: MissionTime,
        camera: Option<&CameraState>,
    ) -> Result<bool, PerceptionError> {
        self.publish_with(image.width(), image.height(), captured_at, camera, |buf| {
            buf.copy_from_slice(image.data())
        })
    }
}

/// A received frame with its header.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceivedFrame {
    pub frame: Frame,
    pub camera: Option<CameraState>,
}

/// The detector process's end.
pub struct FrameSubscriber<S: ServiceKind = ipc::Service>(wire::FrameSubscriber<S>);

impl<S: ServiceKind> FrameSubscriber<S> {
    pub fn open(cfg: &TransportConfig) -> Result<FrameSubscriber<S>, PerceptionError> {
        wire::FrameSubscriber::open(&cfg.service_config())
            .map(FrameSubscriber)
            .map_err(tr)
    }

    pub fn stats(&self) -> SubscriberStats {
        self.0.stats()
    }

    /// The oldest queued frame, copied out of shared memory (the slot is released at once so
    /// the camera can reuse it); `None` when the queue is empty.
    pub fn receive(&mut self) -> Result<Option<ReceivedFrame>, PerceptionError> {
        let Some((h, pixels)) = self.0.receive().map_err(tr)? else {
            return Ok(None);
        };
        let image = Image::from_bgr(h.width, h.height, pixels)?;
        Ok(Some(ReceivedFrame {
            frame: Frame {
                seq: h.seq,
                captured_at: h.captured_at,
                image,
            },
            camera: h.pose.as_ref().map(from_pose),
        }))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn cfg(name: &str) -> TransportConfig {
        TransportConfig {
            service: format!("cairn/test/{name}/{}", std::process::id()),
            max_frame_bytes: 64 * 48 * 3,
            subscriber_buffer: 2,
        }
    }

    #[test]
    fn camera_state_round_trips_through_the_header_pose() {
        let c = CameraState {
            position: cairn_proto::GeoPoint::new(46.1, 7.2, 812.5, 40.0),
            attitude: Attitude {
                roll_deg: 1.0,
                pitch_deg: -2.0,
                yaw_deg: 270.0,
            },
            gimbal: Gimbal {
                pan_deg: 5.0,
                tilt_deg: -80.0,
                mount: GimbalMount::BodyFixed,
            },
        };
        assert_eq!(from_pose(&to_pose(&c)), c);
    }

    #[test]
    fn single_process_frames_arrive_and_overflow_is_counted() {
        let c = cfg("local");
        let mut publ = FramePublisher::<local::Service>::open(&c).unwrap();
        let mut sub = FrameSubscriber::<local::Service>::open(&c).unwrap();
        let img = Image::filled(64, 48, [1, 2, 3]);
        assert!(
            publ.publish(&img, MissionTime::from_millis(5), None)
                .unwrap()
        );
        let got = sub.receive().unwrap().unwrap();
        assert_eq!(got.frame.image, img);
        assert_eq!(got.frame.captured_at, MissionTime::from_millis(5));
        assert!(sub.receive().unwrap().is_none());
        // The detector stalls for 6 frames: the queue keeps the newest 2, the camera never
        // blocks, and the subscriber counts the 4 it never saw.
        for i in 0..6_u8 {
            let ok = publ
                .publish_with(64, 48, MissionTime::from_millis(10 + i as u64), None, |b| {
                    b.fill(i)
                })
                .unwrap();
            assert!(ok);
        }
        let a = sub.receive().unwrap().unwrap();
        let b = sub.receive().unwrap().unwrap();
        assert!(sub.receive().unwrap().is_none());
        assert_eq!((a.frame.seq, b.frame.seq), (5, 6));
        assert_eq!(b.frame.image.data()[0], 5);
        assert_eq!(sub.stats().dropped, 4);
        assert_eq!(sub.stats().received, 3);
        assert_eq!(publ.stats().published, 7);
        // Too large for the slots: an error, not a panic.
        assert!(
            publ.publish(&Image::filled(128, 48, [0; 3]), MissionTime::ZERO, None)
                .is_err()
        );
    }
}
