//! Camera frames between processes (issue 7): the wire header every frame sample starts with,
//! and, with the `frames` feature, the iceoryx2 shared-memory publisher and subscriber.
//!
//! Shared by the camera process and the detector (`cairn-onboard`) and by the simulator's
//! rendered camera (`cairn-sim`), which publishes into the same service the agent's detector
//! subscribes to, without either crate depending on the other.
//!
//! Each sample is a byte slice: a fixed [`HEADER_BYTES`] little-endian header (magic `CAFR`,
//! version, sequence number, capture time, size, and optionally the camera's pose at capture)
//! followed by `width * height * 3` BGR pixels. The publisher loans the slice uninitialised in
//! shared memory and the camera writes into it in place (no intermediate copy). The camera
//! never blocks: a full subscriber queue overwrites its oldest frame (safe overflow), and when
//! every slot is still held by the detector the frame is dropped at the camera; both kinds of
//! drop are counted (the subscriber sees them as sequence gaps).

use crate::{GeoPoint, MissionTime};

/// Bytes before the pixels in every sample.
pub const HEADER_BYTES: usize = 128;
const MAGIC: u32 = 0x4341_4652; // "CAFR"
const VERSION: u16 = 1;

/// Where the camera was and how it pointed when the frame was taken (when the camera knows).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FramePose {
    pub position: GeoPoint,
    /// Vehicle attitude, degrees (yaw clockwise from north).
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub yaw_deg: f64,
    /// Gimbal pan (from the nose) and tilt (0 at the horizon, -90 straight down), degrees.
    pub gimbal_pan_deg: f64,
    pub gimbal_tilt_deg: f64,
    /// The camera is fixed to the body (else stabilised: roll and pitch do not move it).
    pub body_fixed: bool,
}

/// The header fields.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameHeader {
    pub seq: u64,
    /// Capture time on the camera's clock.
    pub captured_at: MissionTime,
    pub width: u32,
    pub height: u32,
    pub pose: Option<FramePose>,
}

/// A sample that is not a CAIRN frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("frame header: {0}")]
pub struct HeaderError(pub String);

impl FrameHeader {
    /// Pixel bytes the header announces (BGR).
    pub fn pixel_bytes(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }

    /// Writes the header into the first [`HEADER_BYTES`] of `out` (which must be that long).
    pub fn write(&self, out: &mut [u8]) {
        let Some(out) = out.get_mut(..HEADER_BYTES) else {
            return;
        };
        out.fill(0);
        out[0..4].copy_from_slice(&MAGIC.to_le_bytes());
        out[4..6].copy_from_slice(&VERSION.to_le_bytes());
        out[8..16].copy_from_slice(&self.seq.to_le_bytes());
        out[16..24].copy_from_slice(&self.captured_at.as_millis().to_le_bytes());
        out[24..28].copy_from_slice(&self.width.to_le_bytes());
        out[28..32].copy_from_slice(&self.height.to_le_bytes());
        if let Some(c) = &self.pose {
            out[6] = 1;
            out[7] = u8::from(c.body_fixed);
            let vals = [
                c.position.lat,
                c.position.lon,
                c.position.alt_amsl_m,
                c.position.alt_rel_m,
                c.roll_deg,
                c.pitch_deg,
                c.yaw_deg,
                c.gimbal_pan_deg,
                c.gimbal_tilt_deg,
            ];
            for (i, v) in vals.iter().enumerate() {
                out[32 + 8 * i..40 + 8 * i].copy_from_slice(&v.to_le_bytes());
            }
        }
    }

    /// Reads a header from the start of a sample.
    pub fn read(b: &[u8]) -> Result<FrameHeader, HeaderError> {
        let bad = |what: &str| HeaderError(what.to_owned());
        if b.len() < HEADER_BYTES {
            return Err(bad("short sample"));
        }
        let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let u64_at = |i: usize| {
            let mut a = [0; 8];
            a.copy_from_slice(&b[i..i + 8]);
            u64::from_le_bytes(a)
        };
        if u32_at(0) != MAGIC || u16::from_le_bytes([b[4], b[5]]) != VERSION {
            return Err(bad("not a CAIRN frame (magic or version)"));
        }
        let pose = (b[6] == 1).then(|| {
            let f = |i: usize| f64::from_bits(u64_at(32 + 8 * i));
            FramePose {
                position: GeoPoint::new(f(0), f(1), f(2), f(3)),
                roll_deg: f(4),
                pitch_deg: f(5),
                yaw_deg: f(6),
                gimbal_pan_deg: f(7),
                gimbal_tilt_deg: f(8),
                body_fixed: b[7] == 1,
            }
        });
        Ok(FrameHeader {
            seq: u64_at(8),
            captured_at: MissionTime::from_millis(u64_at(16)),
            width: u32_at(24),
            height: u32_at(28),
            pose,
        })
    }
}

#[cfg(feature = "frames")]
pub use transport::*;

#[cfg(feature = "frames")]
mod transport {
    use super::{FrameHeader, FramePose, HEADER_BYTES, HeaderError};
    use crate::MissionTime;
    use iceoryx2::port::publisher::Publisher;
    use iceoryx2::port::subscriber::Subscriber;
    use iceoryx2::prelude::*;
    use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

    pub use iceoryx2::prelude::{ipc, local};
    /// The iceoryx2 service kind: [`ipc::Service`] between processes, [`local::Service`]
    /// within one (tests, single-process mode).
    pub use iceoryx2::service::Service as ServiceKind;

    /// Errors of the frame transport.
    #[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
    pub enum FrameError {
        #[error("frame transport: {0}")]
        Transport(String),
        #[error(transparent)]
        Header(#[from] HeaderError),
        #[error("frame {seq}: {reason}")]
        Size { seq: u64, reason: String },
    }

    fn tr(e: impl std::fmt::Debug) -> FrameError {
        FrameError::Transport(format!("{e:?}"))
    }

    /// Which service and how big its slots are.
    #[derive(Debug, Clone, PartialEq, Eq)]
    pub struct FrameServiceConfig {
        /// iceoryx2 service name, e.g. `cairn/uav-1/camera/frames`.
        pub service: String,
        /// Largest frame carried, bytes of BGR pixels (sets the shared-memory slot size).
        pub max_frame_bytes: usize,
        /// Frames the detector may fall behind before the oldest is overwritten.
        pub subscriber_buffer: usize,
    }

    /// The frame service: byte-slice payload, no user header.
    type FrameService<S> = PubSubFactory<S, [u8], ()>;

    fn open_service<S: Service>(
        cfg: &FrameServiceConfig,
    ) -> Result<(Node<S>, FrameService<S>), FrameError> {
        let node = NodeBuilder::new().create::<S>().map_err(tr)?;
        let name: ServiceName = cfg.service.as_str().try_into().map_err(tr)?;
        let service = node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .max_publishers(1)
            .max_subscribers(4)
            .history_size(0)
            .subscriber_max_buffer_size(cfg.subscriber_buffer)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(tr)?;
        Ok((node, service))
    }

    /// Camera-side counters.
    #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
    pub struct PublisherStats {
        pub published: u64,
        /// Frames dropped at the camera because no shared-memory slot was free.
        pub dropped: u64,
    }

    /// The camera's end.
    pub struct FramePublisher<S: Service = ipc::Service> {
        _node: Node<S>,
        _service: FrameService<S>,
        publisher: Publisher<S, [u8], ()>,
        max_frame_bytes: usize,
        seq: u64,
        stats: PublisherStats,
    }

    impl<S: Service> FramePublisher<S> {
        pub fn open(cfg: &FrameServiceConfig) -> Result<FramePublisher<S>, FrameError> {
            let (node, service) = open_service::<S>(cfg)?;
            let publisher = service
                .publisher_builder()
                .initial_max_slice_len(HEADER_BYTES + cfg.max_frame_bytes)
                .max_loaned_samples(1)
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .create()
                .map_err(tr)?;
            Ok(FramePublisher {
                _node: node,
                _service: service,
                publisher,
                max_frame_bytes: cfg.max_frame_bytes,
                seq: 0,
                stats: PublisherStats::default(),
            })
        }

        pub fn stats(&self) -> PublisherStats {
            self.stats
        }

        /// Publishes a frame whose pixels `fill` writes straight into shared memory (given the
        /// `width * height * 3` BGR bytes to fill, zeroed). Returns whether it went out;
        /// `false` is a counted drop. Never blocks.
        pub fn publish_with(
            &mut self,
            width: u32,
            height: u32,
            captured_at: MissionTime,
            pose: Option<&FramePose>,
            fill: impl FnOnce(&mut [u8]),
        ) -> Result<bool, FrameError> {
            let px = width as usize * height as usize * 3;
            if px > self.max_frame_bytes || px == 0 {
                return Err(FrameError::Size {
                    seq: self.seq,
                    reason: format!(
                        "{width}x{height} ({px} bytes) exceeds max_frame_bytes {}",
                        self.max_frame_bytes
                    ),
                });
            }
            let sample = match self.publisher.loan_slice_uninit(HEADER_BYTES + px) {
                Ok(s) => s,
                Err(_) => {
                    self.stats.dropped += 1;
                    self.seq += 1;
                    return Ok(false);
                }
            };
            // Safe in-place initialisation: zero the slot once, then the camera writes pixels.
            let mut sample = sample.write_from_fn(|_| 0_u8);
            let buf = sample.payload_mut();
            FrameHeader {
                seq: self.seq,
                captured_at,
                width,
                height,
                pose: pose.copied(),
            }
            .write(&mut buf[..HEADER_BYTES]);
            fill(&mut buf[HEADER_BYTES..]);
            sample.send().map_err(tr)?;
            self.seq += 1;
            self.stats.published += 1;
            Ok(true)
        }
    }

    /// Detector-side counters.
    #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
    pub struct SubscriberStats {
        pub received: u64,
        /// Frames that never arrived (sequence gaps: overwritten in the queue or dropped at
        /// the camera).
        pub dropped: u64,
    }

    /// The detector's end.
    pub struct FrameSubscriber<S: Service = ipc::Service> {
        _node: Node<S>,
        _service: FrameService<S>,
        subscriber: Subscriber<S, [u8], ()>,
        next_seq: Option<u64>,
        stats: SubscriberStats,
    }

    impl<S: Service> FrameSubscriber<S> {
        pub fn open(cfg: &FrameServiceConfig) -> Result<FrameSubscriber<S>, FrameError> {
            let (node, service) = open_service::<S>(cfg)?;
            let subscriber = service.subscriber_builder().create().map_err(tr)?;
            Ok(FrameSubscriber {
                _node: node,
                _service: service,
                subscriber,
                next_seq: None,
                stats: SubscriberStats::default(),
            })
        }

        pub fn stats(&self) -> SubscriberStats {
            self.stats
        }

        /// The oldest queued frame: its header and its BGR pixels, copied out of shared memory
        /// (the slot is released at once so the camera can reuse it); `None` when the queue
        /// is empty.
        pub fn receive(&mut self) -> Result<Option<(FrameHeader, Vec<u8>)>, FrameError> {
            let Some(sample) = self.subscriber.receive().map_err(tr)? else {
                return Ok(None);
            };
            let bytes: &[u8] = sample.payload();
            let h = FrameHeader::read(bytes)?;
            if bytes.len() != HEADER_BYTES + h.pixel_bytes() {
                return Err(FrameError::Size {
                    seq: h.seq,
                    reason: format!(
                        "says {}x{} but carries {} pixel bytes",
                        h.width,
                        h.height,
                        bytes.len() - HEADER_BYTES
                    ),
                });
            }
            let pixels = bytes[HEADER_BYTES..].to_vec();
            drop(sample);
            if let Some(want) = self.next_seq
                && h.seq > want
            {
                self.stats.dropped += h.seq - want;
            }
            self.next_seq = Some(h.seq + 1);
            self.stats.received += 1;
            Ok(Some((h, pixels)))
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn header_round_trips() {
        let h = FrameHeader {
            seq: 42,
            captured_at: MissionTime::from_millis(12_345),
            width: 64,
            height: 48,
            pose: Some(FramePose {
                position: GeoPoint::new(46.1, 7.2, 812.5, 40.0),
                roll_deg: 1.0,
                pitch_deg: -2.0,
                yaw_deg: 270.0,
                gimbal_pan_deg: 5.0,
                gimbal_tilt_deg: -80.0,
                body_fixed: true,
            }),
        };
        let mut b = vec![0; HEADER_BYTES];
        h.write(&mut b);
        assert_eq!(FrameHeader::read(&b).unwrap(), h);
        let none = FrameHeader { pose: None, ..h };
        none.write(&mut b);
        assert_eq!(FrameHeader::read(&b).unwrap(), none);
        b[0] ^= 1;
        assert!(FrameHeader::read(&b).is_err());
        assert!(FrameHeader::read(&b[..10]).is_err());
    }
}
