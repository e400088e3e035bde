//! The perception parts of the agent's shell and command line without a model (issue 7):
//! `cairn-camera` publishes an image folder into the drone's iceoryx2 frame service,
//! and an agent with `[perception]` enabled refuses to start, naming what is missing.

#![cfg(feature = "iceoryx2")]
#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures: a panic is a test failure

use std::process::Command;
use std::time::{Duration, Instant};

use cairn_onboard::config::OnboardConfig;
use cairn_onboard::perception::SourceKind;
use cairn_onboard::perception::transport::{FrameSubscriber, ipc};
use cairn_proto::{DroneId, MissionId};

const CAMERA: &str = env!("CARGO_BIN_EXE_cairn-camera");

fn write_png(path: &std::path::Path, w: u32, h: u32, rgb: [u8; 3]) {
    let f = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut wr = enc.write_header().unwrap();
    let data: Vec<u8> = (0..w * h).flat_map(|_| rgb).collect();
    wr.write_image_data(&data).unwrap();
}

fn base_config(dir: &std::path::Path) -> OnboardConfig {
    let mut cfg = OnboardConfig::new(
        DroneId::new("uav-7").unwrap(),
        MissionId::new("cam-test").unwrap(),
    );
    cfg.gcs.outbox_dir = dir.join("outbox");
    cfg.log.dir = dir.join("logs");
    cfg
}

#[test]
fn camera_command_publishes_a_folder_into_the_drones_service() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    write_png(&frames.join("a.png"), 32, 24, [255, 0, 0]);
    write_png(&frames.join("b.png"), 32, 24, [0, 0, 255]);
    let mut cfg = base_config(dir.path());
    let p = &mut cfg.perception;
    p.source.kind = SourceKind::Folder;
    p.source.path = Some(frames.display().to_string());
    p.source.looping = true;
    p.source.frame_hz = 20.0;
    p.transport.service = format!("cairn/test-cam-{}/{{drone}}/frames", std::process::id());
    p.transport.max_frame_bytes = 32 * 24 * 3;
    p.transport.subscriber_buffer = 8;
    let path = dir.path().join("onboard.toml");
    std::fs::write(&path, toml::to_string(&cfg).unwrap()).unwrap();

    // The detector's end subscribes first, to the service with the drone id filled in.
    let mut t = cfg.perception.transport.clone();
    t.service = t.service_for("uav-7");
    let mut sub = FrameSubscriber::<ipc::Service>::open(&t).unwrap();
    // Read while the camera runs (its shared memory goes with the process).
    let child = Command::new(CAMERA)
        .args(["--config", path.to_str().unwrap(), "--frames", "6"])
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("runs");
    let mut got = Vec::new();
    let start = Instant::now();
    while got.len() < 6 && start.elapsed() < Duration::from_secs(10) {
        match sub.receive().unwrap() {
            Some(f) => got.push(f),
            None => std::thread::sleep(Duration::from_millis(2)),
        }
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("6 frames published"), "{stdout}");
    assert_eq!(got.len(), 6, "{:?}", sub.stats());
    // Folder order, looping: red, blue, red, ... (BGR in the frame).
    assert_eq!(got[0].frame.image.pixel(0, 0), Some([0, 0, 255]));
    assert_eq!(got[1].frame.image.pixel(0, 0), Some([255, 0, 0]));
    assert_eq!(got[2].frame.image.pixel(0, 0), Some([0, 0, 255]));
    assert!(got.iter().all(|f| f.camera.is_none()));
    assert_eq!(sub.stats().dropped, 0);

    // An iceoryx2 source is no source for the camera process; `--kind` overrides the file's.
    cfg.perception.source.kind = SourceKind::Iceoryx2;
    std::fs::write(&path, toml::to_string(&cfg).unwrap()).unwrap();
    let out = Command::new(CAMERA)
        .args(["--config", path.to_str().unwrap()])
        .output()
        .expect("runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("iceoryx2"));
    let out = Command::new(CAMERA)
        .args([
            "--config",
            path.to_str().unwrap(),
            "--kind",
            "folder",
            "--frames",
            "1",
        ])
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[cfg(feature = "detector")]
#[tokio::test]
async fn agent_with_perception_refuses_to_start_without_its_model() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = base_config(dir.path());
    cfg.perception.enabled = true;
    cfg.perception.model_path = Some(dir.path().join("missing.onnx"));
    let e = cairn_onboard::shell::spawn(cfg.clone())
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("perception") && e.contains("missing.onnx"),
        "{e}"
    );

    // A model file but no class map file.
    std::fs::write(dir.path().join("m.onnx"), b"not really").unwrap();
    cfg.perception.model_path = Some(dir.path().join("m.onnx"));
    cfg.perception.class_map_path = Some(dir.path().join("classes.toml"));
    let e = cairn_onboard::shell::spawn(cfg.clone())
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("classes.toml"), "{e}");

    // The agent subscribes; it does not read videos itself (the camera process does).
    let mut c2 = cfg.clone();
    c2.perception.model_path = Some(dir.path().join("m.onnx"));
    c2.perception.class_map_path = None;
    if let Some(ort) = std::env::var_os("ORT_DYLIB_PATH") {
        c2.perception.ort_dylib_path = Some(ort.into());
        c2.perception.source.kind = SourceKind::Video;
        c2.perception.source.path = Some("flight.mp4".into());
        let e = cairn_onboard::shell::spawn(c2)
            .err()
            .expect("refused")
            .to_string();
        // The model load fails first on this fake file, or the source names the camera.
        assert!(e.contains("cairn-camera") || e.contains("ONNX"), "{e}");
    }

    // A model and class map but no ONNX Runtime library.
    cfg.perception.class_map_path = None;
    cfg.perception.ort_dylib_path = Some(dir.path().join("libonnxruntime.so"));
    let e = cairn_onboard::shell::spawn(cfg)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("libonnxruntime.so"), "{e}");
}
