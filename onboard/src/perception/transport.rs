//! Frame transport over iceoryx2 shared memory (the `iceoryx2` feature): the camera process
//! publishes, the detector subscribes.
//!
//! Each sample is a byte slice: a fixed [`HEADER_BYTES`] header (sequence number, capture
//! time, size, and optionally the camera's pose at capture) followed by the BGR pixels. The
//! publisher loans the slice uninitialised in shared memory and the camera writes into it in
//! place (`loan_slice_uninit` + `write_from_fn`/`write_from_slice`, no intermediate copy).
//! The camera never blocks: a full subscriber queue overwrites its oldest frame (safe
//! overflow), and when every slot is still held by the detector the frame is dropped at the
//! camera; both kinds of drop are counted (the subscriber sees them as sequence gaps).
//!
//! The service type is a parameter: [`ipc::Service`] between processes, [`local::Service`]
//! for a single-process mode (tests, the in-process harness).

use cairn_proto::{GeoPoint, MissionTime};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use super::PerceptionError;
use super::config::TransportConfig;
use super::geoloc::{Attitude, CameraState, Gimbal, GimbalMount};
use super::image::Image;
use super::source::Frame;

pub use iceoryx2::prelude::{ipc, local};

/// Bytes before the pixels in every sample.
pub const HEADER_BYTES: usize = 128;
const MAGIC: u32 = 0x4341_4652; // "CAFR"
const VERSION: u16 = 1;

fn tr(e: impl std::fmt::Debug) -> PerceptionError {
    PerceptionError::Transport(format!("{e:?}"))
}

/// The header fields.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameHeader {
    pub seq: u64,
    pub captured_at: MissionTime,
    pub width: u32,
    pub height: u32,
    pub camera: Option<CameraState>,
}

impl FrameHeader {
    fn write(&self, out: &mut [u8]) {
        out[..HEADER_BYTES].fill(0);
        out[0..4].copy_from_slice(&MAGIC.to_le_bytes());
        out[4..6].copy_from_slice(&VERSION.to_le_bytes());
        out[8..16].copy_from_slice(&self.seq.to_le_bytes());
        out[16..24].copy_from_slice(&self.captured_at.as_millis().to_le_bytes());
        out[24..28].copy_from_slice(&self.width.to_le_bytes());
        out[28..32].copy_from_slice(&self.height.to_le_bytes());
        if let Some(c) = &self.camera {
            out[6] = 1;
            out[7] = match c.gimbal.mount {
                GimbalMount::Stabilised => 0,
                GimbalMount::BodyFixed => 1,
            };
            let vals = [
                c.position.lat,
                c.position.lon,
                c.position.alt_amsl_m,
                c.position.alt_rel_m,
                c.attitude.roll_deg,
                c.attitude.pitch_deg,
                c.attitude.yaw_deg,
                c.gimbal.pan_deg,
                c.gimbal.tilt_deg,
            ];
            for (i, v) in vals.iter().enumerate() {
                out[32 + 8 * i..40 + 8 * i].copy_from_slice(&v.to_le_bytes());
            }
        }
    }

    fn read(b: &[u8]) -> Result<FrameHeader, PerceptionError> {
        let bad = |what: &str| PerceptionError::Transport(format!("frame header: {what}"));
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
        let camera = (b[6] == 1).then(|| {
            let f = |i: usize| f64::from_bits(u64_at(32 + 8 * i));
            CameraState {
                position: GeoPoint::new(f(0), f(1), f(2), f(3)),
                attitude: Attitude {
                    roll_deg: f(4),
                    pitch_deg: f(5),
                    yaw_deg: f(6),
                },
                gimbal: Gimbal {
                    pan_deg: f(7),
                    tilt_deg: f(8),
                    mount: if b[7] == 1 {
                        GimbalMount::BodyFixed
                    } else {
                        GimbalMount::Stabilised
                    },
                },
            }
        });
        Ok(FrameHeader {
            seq: u64_at(8),
            captured_at: MissionTime::from_millis(u64_at(16)),
            width: u32_at(24),
            height: u32_at(28),
            camera,
        })
    }
}

/// The frame service: byte-slice payload, no user header.
type FrameService<S> = PubSubFactory<S, [u8], ()>;

fn open_service<S: Service>(
    cfg: &TransportConfig,
) -> Result<(Node<S>, FrameService<S>), PerceptionError> {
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

/// The camera process's end.
pub struct FramePublisher<S: Service = ipc::Service> {
    _node: Node<S>,
    _service: FrameService<S>,
    publisher: Publisher<S, [u8], ()>,
    max_frame_bytes: usize,
    seq: u64,
    stats: PublisherStats,
}

impl<S: Service> FramePublisher<S> {
    pub fn open(cfg: &TransportConfig) -> Result<FramePublisher<S>, PerceptionError> {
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
        let px = width as usize * height as usize * 3;
        if px > self.max_frame_bytes || px == 0 {
            return Err(PerceptionError::Transport(format!(
                "{width}x{height} frame ({px} bytes) exceeds transport.max_frame_bytes {}",
                self.max_frame_bytes
            )));
        }
        let sample = match self.publisher.loan_slice_uninit(HEADER_BYTES + px) {
            Ok(s) => s,
            Err(e) => {
                tracing::debug!(error = ?e, "no free frame slot; frame dropped");
                self.stats.dropped += 1;
                self.seq += 1;
                return Ok(false);
            }
        };
        // Safe in-place initialisation: zero the slot once, then the camera writes the pixels.
        let mut sample = sample.write_from_fn(|_| 0_u8);
        let buf = sample.payload_mut();
        FrameHeader {
            seq: self.seq,
            captured_at,
            width,
            height,
            camera: camera.copied(),
        }
        .write(&mut buf[..HEADER_BYTES]);
        fill(&mut buf[HEADER_BYTES..]);
        sample.send().map_err(tr)?;
        self.seq += 1;
        self.stats.published += 1;
        Ok(true)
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

/// Detector-side counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SubscriberStats {
    pub received: u64,
    /// Frames that never arrived (sequence gaps: overwritten in the queue or dropped at the
    /// camera).
    pub dropped: u64,
}

/// A received frame with its header.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceivedFrame {
    pub frame: Frame,
    pub camera: Option<CameraState>,
}

/// The detector process's end.
pub struct FrameSubscriber<S: Service = ipc::Service> {
    _node: Node<S>,
    _service: FrameService<S>,
    subscriber: Subscriber<S, [u8], ()>,
    next_seq: Option<u64>,
    stats: SubscriberStats,
}

impl<S: Service> FrameSubscriber<S> {
    pub fn open(cfg: &TransportConfig) -> Result<FrameSubscriber<S>, PerceptionError> {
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

    /// The oldest queued frame, copied out of shared memory (the slot is released at once so
    /// the camera can reuse it); `None` when the queue is empty.
    pub fn receive(&mut self) -> Result<Option<ReceivedFrame>, PerceptionError> {
        let Some(sample) = self.subscriber.receive().map_err(tr)? else {
            return Ok(None);
        };
        let bytes: &[u8] = sample.payload();
        let h = FrameHeader::read(bytes)?;
        let px = h.width as usize * h.height as usize * 3;
        if bytes.len() != HEADER_BYTES + px {
            return Err(PerceptionError::Transport(format!(
                "frame {} says {}x{} but carries {} pixel bytes",
                h.seq,
                h.width,
                h.height,
                bytes.len() - HEADER_BYTES
            )));
        }
        let image = Image::from_bgr(h.width, h.height, bytes[HEADER_BYTES..].to_vec())?;
        drop(sample);
        if let Some(want) = self.next_seq
            && h.seq > want
        {
            self.stats.dropped += h.seq - want;
        }
        self.next_seq = Some(h.seq + 1);
        self.stats.received += 1;
        Ok(Some(ReceivedFrame {
            frame: Frame {
                seq: h.seq,
                captured_at: h.captured_at,
                image,
            },
            camera: h.camera,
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
    fn header_round_trips() {
        let h = FrameHeader {
            seq: 42,
            captured_at: MissionTime::from_millis(12_345),
            width: 64,
            height: 48,
            camera: Some(CameraState {
                position: GeoPoint::new(46.1, 7.2, 812.5, 40.0),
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
            }),
        };
        let mut b = vec![0; HEADER_BYTES];
        h.write(&mut b);
        assert_eq!(FrameHeader::read(&b).unwrap(), h);
        b[0] ^= 1;
        assert!(FrameHeader::read(&b).is_err());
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
