//! Decoding YOLOv8 / YOLO11 detection heads and class-aware non-maximum suppression.
//!
//! The ONNX export's output is `[1, 4 + classes, anchors]`, channel-major: for each anchor the
//! box centre and size in model-input pixels, then one sigmoid score per class (no objectness,
//! unlike YOLOv5). Ultralytics post-processing: best class per anchor, score threshold, greedy
//! NMS per class (boxes of different classes never suppress each other), `max_det` cap.

use super::PerceptionError;
use super::letterbox::Letterbox;

/// A box in pixels: corners (x0, y0) top-left and (x1, y1) bottom-right.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
}

impl Rect {
    pub fn from_center(cx: f64, cy: f64, w: f64, h: f64) -> Rect {
        Rect {
            x0: cx - w / 2.0,
            y0: cy - h / 2.0,
            x1: cx + w / 2.0,
            y1: cy + h / 2.0,
        }
    }

    pub fn width(&self) -> f64 {
        (self.x1 - self.x0).max(0.0)
    }

    pub fn height(&self) -> f64 {
        (self.y1 - self.y0).max(0.0)
    }

    pub fn area(&self) -> f64 {
        self.width() * self.height()
    }

    pub fn center(&self) -> (f64, f64) {
        ((self.x0 + self.x1) / 2.0, (self.y0 + self.y1) / 2.0)
    }

    /// Intersection over union (0 when either box is empty).
    pub fn iou(&self, o: &Rect) -> f64 {
        let iw = (self.x1.min(o.x1) - self.x0.max(o.x0)).max(0.0);
        let ih = (self.y1.min(o.y1) - self.y0.max(o.y0)).max(0.0);
        let inter = iw * ih;
        let union = self.area() + o.area() - inter;
        if union <= 0.0 { 0.0 } else { inter / union }
    }
}

/// One decoded box before mapping to clue labels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawDetection {
    pub rect: Rect,
    /// Model class index.
    pub class: usize,
    /// The model's class score (sigmoid), before calibration.
    pub score: f32,
}

/// Decoding thresholds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecodeParams {
    /// Minimum class score kept.
    pub score_threshold: f32,
    /// NMS IoU above which the lower-scored box of the same class is dropped.
    pub iou_threshold: f64,
    /// At most this many boxes per frame.
    pub max_detections: usize,
}

impl Default for DecodeParams {
    fn default() -> Self {
        DecodeParams {
            score_threshold: 0.25,
            iou_threshold: 0.7,
            max_detections: 300,
        }
    }
}

/// Checks an output shape `[1, 4 + classes, anchors]` and returns `(classes, anchors)`.
pub fn check_output_shape(shape: &[i64]) -> Result<(usize, usize), PerceptionError> {
    match shape {
        [1, c, a] if *c > 4 && *a > 0 => Ok((*c as usize - 4, *a as usize)),
        _ => Err(PerceptionError::Model(format!(
            "output shape {shape:?} is not a YOLOv8/YOLO11 detection head [1, 4 + classes, anchors]"
        ))),
    }
}

/// Boxes above the score threshold, in model-input pixels, before NMS.
pub fn decode_candidates(
    output: &[f32],
    shape: &[i64],
    params: &DecodeParams,
) -> Result<Vec<RawDetection>, PerceptionError> {
    let (classes, anchors) = check_output_shape(shape)?;
    if output.len() != (4 + classes) * anchors {
        return Err(PerceptionError::Model(format!(
            "output has {} values, shape {shape:?} needs {}",
            output.len(),
            (4 + classes) * anchors
        )));
    }
    let row = |r: usize| &output[r * anchors..(r + 1) * anchors];
    let (cx, cy, w, h) = (row(0), row(1), row(2), row(3));
    let mut out = Vec::new();
    for a in 0..anchors {
        let (mut best, mut class) = (f32::NEG_INFINITY, 0);
        for c in 0..classes {
            let s = output[(4 + c) * anchors + a];
            if s > best {
                best = s;
                class = c;
            }
        }
        if best > params.score_threshold && best.is_finite() {
            out.push(RawDetection {
                rect: Rect::from_center(cx[a] as f64, cy[a] as f64, w[a] as f64, h[a] as f64),
                class,
                score: best,
            });
        }
    }
    Ok(out)
}

/// Greedy class-aware NMS: highest score first; a box is dropped when it overlaps a kept box
/// of the same class by more than `iou_threshold`. Ties keep the earlier anchor.
pub fn nms(mut dets: Vec<RawDetection>, iou_threshold: f64, max: usize) -> Vec<RawDetection> {
    // Stable sort: equal scores keep anchor order (as torchvision's NMS does).
    dets.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut keep: Vec<RawDetection> = Vec::new();
    for d in dets {
        if keep.len() >= max {
            break;
        }
        if keep
            .iter()
            .all(|k| k.class != d.class || k.rect.iou(&d.rect) <= iou_threshold)
        {
            keep.push(d);
        }
    }
    keep
}

/// Decode + NMS + mapping back to source-image pixels: the detector's post-processing.
pub fn postprocess(
    output: &[f32],
    shape: &[i64],
    params: &DecodeParams,
    letterbox: &Letterbox,
) -> Result<Vec<RawDetection>, PerceptionError> {
    let cands = decode_candidates(output, shape, params)?;
    let mut kept = nms(cands, params.iou_threshold, params.max_detections);
    for d in &mut kept {
        let (x0, y0) = letterbox.to_source(d.rect.x0, d.rect.y0);
        let (x1, y1) = letterbox.to_source(d.rect.x1, d.rect.y1);
        d.rect = Rect { x0, y0, x1, y1 };
    }
    Ok(kept)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A `[1, 4 + classes, anchors]` tensor from (cx, cy, w, h, scores) per anchor.
    fn tensor(anchors: &[([f32; 4], Vec<f32>)]) -> (Vec<f32>, Vec<i64>) {
        let classes = anchors[0].1.len();
        let n = anchors.len();
        let mut t = vec![0.0; (4 + classes) * n];
        for (a, (b, s)) in anchors.iter().enumerate() {
            for r in 0..4 {
                t[r * n + a] = b[r];
            }
            for (c, v) in s.iter().enumerate() {
                t[(4 + c) * n + a] = *v;
            }
        }
        (t, vec![1, 4 + classes as i64, n as i64])
    }

    #[test]
    fn decode_picks_best_class_and_thresholds() {
        let (t, shape) = tensor(&[
            ([100.0, 100.0, 20.0, 40.0], vec![0.1, 0.9]),
            ([300.0, 50.0, 10.0, 10.0], vec![0.2, 0.1]),
            ([50.0, 60.0, 8.0, 4.0], vec![0.6, 0.3]),
        ]);
        let d = decode_candidates(&t, &shape, &DecodeParams::default()).unwrap();
        assert_eq!(d.len(), 2);
        assert_eq!(d[0].class, 1);
        assert!((d[0].score - 0.9).abs() < 1e-6);
        assert_eq!(
            d[0].rect,
            Rect {
                x0: 90.0,
                y0: 80.0,
                x1: 110.0,
                y1: 120.0
            }
        );
        assert_eq!(d[1].class, 0);
    }

    #[test]
    fn nms_suppresses_within_a_class_only() {
        let (t, shape) = tensor(&[
            ([100.0, 100.0, 40.0, 40.0], vec![0.8, 0.0]),
            ([102.0, 101.0, 40.0, 40.0], vec![0.7, 0.0]), // same class, IoU ~0.9: dropped
            ([101.0, 100.0, 40.0, 40.0], vec![0.0, 0.75]), // other class: kept
            ([200.0, 200.0, 40.0, 40.0], vec![0.5, 0.0]), // far away: kept
        ]);
        let p = DecodeParams::default();
        let kept = nms(
            decode_candidates(&t, &shape, &p).unwrap(),
            p.iou_threshold,
            300,
        );
        let scores: Vec<f32> = kept.iter().map(|k| k.score).collect();
        assert_eq!(scores, vec![0.8, 0.75, 0.5]);
        // max_det caps after suppression.
        let capped = nms(
            decode_candidates(&t, &shape, &p).unwrap(),
            p.iou_threshold,
            2,
        );
        assert_eq!(capped.len(), 2);
    }

    #[test]
    fn iou_of_known_boxes() {
        let a = Rect::from_center(0.0, 0.0, 2.0, 2.0);
        let b = Rect::from_center(1.0, 0.0, 2.0, 2.0);
        assert!((a.iou(&b) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(a.iou(&Rect::from_center(10.0, 0.0, 2.0, 2.0)), 0.0);
    }

    #[test]
    fn wrong_shapes_are_errors() {
        assert!(check_output_shape(&[1, 84, 8400]).is_ok());
        assert!(check_output_shape(&[1, 8400, 84]).is_ok()); // shape check alone can't tell
        assert!(check_output_shape(&[1, 4, 8400]).is_err());
        assert!(check_output_shape(&[2, 6, 8400]).is_err());
        assert!(check_output_shape(&[1, 25200, 85, 1]).is_err());
        let e = decode_candidates(&[0.0; 10], &[1, 6, 8400], &DecodeParams::default());
        assert!(e.is_err());
    }

    #[test]
    fn postprocess_maps_back_through_the_letterbox() {
        let lb = Letterbox::new(1280, 720, 640);
        let (t, shape) = tensor(&[([320.0, 320.0, 64.0, 32.0], vec![0.9])]);
        let d = postprocess(&t, &shape, &DecodeParams::default(), &lb).unwrap();
        let r = d[0].rect;
        assert!((r.x0 - 576.0).abs() < 1e-9 && (r.x1 - 704.0).abs() < 1e-9);
        assert!((r.y0 - 328.0).abs() < 1e-9 && (r.y1 - 392.0).abs() < 1e-9);
    }
}
