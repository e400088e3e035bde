//! Detector stages per frame (issue 7): preprocessing (letterbox to 640 × 640 + tensor),
//! inference (ONNX Runtime, the configured provider) and post-processing (decode + NMS +
//! mapping back), separately. Needs the model from `.ci/setup.d/perception.sh`
//! (`$CAIRN_MODELS/perception/best_fp16.onnx`) and `ORT_DYLIB_PATH`; without them only the
//! model-free stages run.
//!
//! `cargo bench -p cairn-onboard --features opencv --bench detector`
//! `CAIRN_BENCH_PROVIDERS=cuda,cpu` (or `tensorrt,cuda,cpu`) picks GPU providers.

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench fixtures

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Duration;

use cairn_onboard::perception::decode::{self, DecodeParams};
use cairn_onboard::perception::letterbox::{self, Letterbox};
use cairn_onboard::perception::{ClassMap, Image};
use criterion::{Criterion, criterion_group, criterion_main};

/// A 1280 × 720 camera frame with texture (the simulator's default frame size).
fn camera_frame() -> Image {
    let (w, h) = (1280_u32, 720_u32);
    let mut data = vec![0_u8; (w * h * 3) as usize];
    for (i, b) in data.iter_mut().enumerate() {
        *b = ((i * 2_654_435_761) >> 13) as u8;
    }
    Image::from_bgr(w, h, data).unwrap()
}

#[cfg_attr(not(feature = "detector"), allow(dead_code))]
fn model_dir() -> Option<PathBuf> {
    let d = PathBuf::from(std::env::var_os("CAIRN_MODELS")?).join("perception");
    (d.join("best_fp16.onnx").is_file() && std::env::var_os("ORT_DYLIB_PATH").is_some())
        .then_some(d)
}

fn stages(c: &mut Criterion) {
    let frame = camera_frame();
    let mut tensor = Vec::new();
    let path = if cfg!(feature = "opencv") {
        "opencv"
    } else {
        "rust"
    };
    c.bench_function(&format!("preprocess/1280x720/{path}"), |b| {
        b.iter(|| letterbox::preprocess(black_box(&frame), 640, &mut tensor).unwrap())
    });
    let lb = Letterbox::new(1280, 720, 640);
    c.bench_function("preprocess/1280x720/rust-resize", |b| {
        b.iter(|| {
            let sq = letterbox::letterbox_image_rust(black_box(&frame), &lb);
            letterbox::to_chw_rgb(&sq, &mut tensor);
        })
    });

    let classes = ClassMap::fall_detection().unwrap();
    let params = classes.decode_params();
    #[cfg(feature = "detector")]
    if let Some(dir) = model_dir() {
        use cairn_onboard::perception::Provider;
        use cairn_onboard::perception::detector::{Detector, DetectorOptions};
        let providers: Vec<Provider> = std::env::var("CAIRN_BENCH_PROVIDERS")
            .unwrap_or_else(|_| "cpu".into())
            .split(',')
            .map(|p| match p.trim() {
                "tensorrt" => Provider::Tensorrt,
                "cuda" => Provider::Cuda,
                _ => Provider::Cpu,
            })
            .collect();
        let mut det = Detector::load(
            &DetectorOptions {
                model: dir.join("best_fp16.onnx"),
                dylib: std::env::var_os("ORT_DYLIB_PATH").map(Into::into),
                providers,
                threads: 0,
            },
            &classes,
        )
        .unwrap();
        let provider = det.provider().name();
        let photo = Image::load(&dir.join("astronaut.png")).unwrap();
        let lb = det.preprocess(&photo).unwrap();
        let _ = det.infer().unwrap(); // warm-up (allocations, TensorRT engine build)
        let mut group = c.benchmark_group("detector");
        group
            .sample_size(10)
            .measurement_time(Duration::from_secs(8))
            .warm_up_time(Duration::from_secs(2));
        group.bench_function(format!("inference/640x640/{provider}"), |b| {
            b.iter(|| det.infer().unwrap())
        });
        let out = det.infer().unwrap();
        group.bench_function("postprocess/astronaut", |b| {
            b.iter(|| det.postprocess(black_box(&out), &lb).unwrap())
        });
        // Worst case for NMS: everything over a zero threshold.
        let all = DecodeParams {
            score_threshold: 0.0,
            ..params
        };
        group.bench_function("postprocess/threshold-0", |b| {
            b.iter(|| decode::postprocess(black_box(&out.data), &out.shape, &all, &lb).unwrap())
        });
        group.finish();
        return;
    }
    eprintln!("detector bench: model or ORT_DYLIB_PATH missing; inference skipped");
    // Model-free post-processing on a synthetic head of the same shape.
    let anchors = 8400;
    let mut t = vec![0.0_f32; 6 * anchors];
    for a in 0..anchors {
        t[a] = (a % 80) as f32 * 8.0;
        t[anchors + a] = (a / 80) as f32 * 6.0;
        t[2 * anchors + a] = 30.0;
        t[3 * anchors + a] = 60.0;
        t[4 * anchors + a] = if a % 97 == 0 { 0.9 } else { 0.01 };
    }
    let lb = Letterbox::new(1280, 720, 640);
    c.bench_function("postprocess/synthetic", |b| {
        b.iter(|| {
            decode::postprocess(black_box(&t), &[1, 6, anchors as i64], &params, &lb).unwrap()
        })
    });
}

criterion_group!(benches, stages);
criterion_main!(benches);
