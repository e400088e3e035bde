//! Camera → detector frame transport over iceoryx2 shared memory between two processes
//! (issue 7). The test binary re-runs itself as the camera process (`camera_process`, active
//! only with `CAIRN_TEST_CAMERA_SERVICE` set); this process is the detector.

#![cfg(feature = "iceoryx2")]
#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures: a panic is a test failure

use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use cairn_onboard::perception::config::TransportConfig;
use cairn_onboard::perception::transport::{FramePublisher, FrameSubscriber, ipc};
use cairn_proto::MissionTime;

const FRAMES: u64 = 60;
const W: u32 = 160;
const H: u32 = 120;

fn cfg(service: &str) -> TransportConfig {
    TransportConfig {
        service: service.to_owned(),
        max_frame_bytes: (W * H * 3) as usize,
        subscriber_buffer: 2,
    }
}

/// Pixel value of frame `seq` at byte `i` (the detector checks every byte).
fn pattern(seq: u64, i: usize) -> u8 {
    (seq as usize * 31 + i * 7) as u8
}

/// The camera process: publishes `FRAMES` frames at 200 Hz, rendering each in place in
/// shared memory, then prints its counters and waits for stdin to close.
#[test]
fn camera_process() {
    let Ok(service) = std::env::var("CAIRN_TEST_CAMERA_SERVICE") else {
        return; // only as the child of `frames_cross_processes_and_drops_are_counted`
    };
    let mut publ = FramePublisher::<ipc::Service>::open(&cfg(&service)).unwrap();
    println!("\nCAMERA-READY");
    let start = Instant::now();
    let mut longest = Duration::ZERO;
    for seq in 0..FRAMES {
        let t = Instant::now();
        publ.publish_with(W, H, MissionTime::from_millis(seq * 5), None, |buf| {
            for (i, b) in buf.iter_mut().enumerate() {
                *b = pattern(seq, i);
            }
        })
        .unwrap();
        longest = longest.max(t.elapsed());
        std::thread::sleep(Duration::from_millis(5));
    }
    let s = publ.stats();
    println!(
        "published {} dropped {} longest_publish_us {} total_ms {}",
        s.published,
        s.dropped,
        longest.as_micros(),
        start.elapsed().as_millis()
    );
    // Keep the shared memory alive until the detector has read everything.
    let mut sink = Vec::new();
    let _ = std::io::stdin().read_to_end(&mut sink);
}

#[test]
fn frames_cross_processes_and_drops_are_counted() {
    let service = format!("cairn/test/transport/{}", std::process::id());
    // The detector subscribes first, so it is connected before the first frame.
    let mut sub = FrameSubscriber::<ipc::Service>::open(&cfg(&service)).unwrap();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "camera_process",
            "--exact",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("CAIRN_TEST_CAMERA_SERVICE", &service)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    // libtest prints "test camera_process ... " first, on the same line.
    while !line.contains("CAMERA-READY") {
        line.clear();
        assert!(
            out.read_line(&mut line).unwrap() > 0,
            "camera process exited early"
        );
    }
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut seen = Vec::new();
    let mut stalled = false;
    while Instant::now() < deadline {
        match sub.receive().unwrap() {
            Some(f) => {
                let seq = f.frame.seq;
                assert_eq!((f.frame.image.width(), f.frame.image.height()), (W, H));
                assert_eq!(f.frame.captured_at, MissionTime::from_millis(seq * 5));
                assert!(
                    f.frame
                        .image
                        .data()
                        .iter()
                        .enumerate()
                        .all(|(i, &b)| b == pattern(seq, i)),
                    "frame {seq} corrupted"
                );
                seen.push(seq);
                if seq == FRAMES - 1 {
                    break;
                }
                // The detector falls behind once (a slow inference): the camera keeps going.
                if seq >= 10 && !stalled {
                    stalled = true;
                    std::thread::sleep(Duration::from_millis(120));
                }
            }
            None => std::thread::sleep(Duration::from_micros(200)),
        }
    }
    drop(child.stdin.take());
    let mut rest = String::new();
    out.read_to_string(&mut rest).unwrap();
    assert!(child.wait().unwrap().success());
    let stats_line = rest
        .lines()
        .find_map(|l| l.find("published ").map(|i| &l[i..]))
        .expect("camera stats");
    let nums: Vec<u64> = stats_line
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect();
    let (published, cam_dropped, longest_us) = (nums[0], nums[1], nums[2]);
    eprintln!("camera: {stats_line}; detector: {:?}", sub.stats());
    assert_eq!(
        seen.last(),
        Some(&(FRAMES - 1)),
        "last frame never arrived: {seen:?}"
    );
    assert!(
        seen.windows(2).all(|w| w[0] < w[1]),
        "out of order: {seen:?}"
    );
    // The stall cost frames, and every one is accounted for.
    let s = sub.stats();
    assert!(s.dropped > 0, "the stall dropped nothing: {seen:?}");
    assert_eq!(s.received + s.dropped, FRAMES);
    assert_eq!(published + cam_dropped, FRAMES);
    // The camera never waited for the stalled detector (a publish is a memory write).
    assert!(longest_us < 100_000, "a publish took {longest_us} us");
}
