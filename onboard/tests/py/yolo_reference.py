"""Reference YOLOv8/YOLO11 detector in Python (onnxruntime + OpenCV + NumPy), for checking the
Rust pipeline (onboard/src/perception) box for box.

Same steps as Ultralytics' predict: letterbox (cv2.resize INTER_LINEAR, centred grey-114
padding), BGR->RGB, /255, CHW; best class per anchor over the score threshold; greedy NMS per
class at the IoU threshold (torchvision.ops.batched_nms semantics); boxes mapped back through
the letterbox and clipped to the image.

Usage: python yolo_reference.py MODEL SCORE_THRESHOLD IOU_THRESHOLD IMAGE...
Prints one JSON object: {"images": [{"path", "max_score", "boxes": [{x0,y0,x1,y1,class,score}]}]}
"""

import json
import sys

import cv2
import numpy as np
import onnxruntime as ort


def letterbox(img, size):
    h, w = img.shape[:2]
    r = min(size / h, size / w)
    nw, nh = int(round(w * r)), int(round(h * r))
    dw, dh = (size - nw) / 2, (size - nh) / 2
    if (nw, nh) != (w, h):
        img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR)
    top, bottom = int(round(dh - 0.1)), int(round(dh + 0.1))
    left, right = int(round(dw - 0.1)), int(round(dw + 0.1))
    img = cv2.copyMakeBorder(img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(114, 114, 114))
    return img, r, left, top


def iou(a, b):
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def detect(sess, path, conf, iou_t):
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    size = sess.get_inputs()[0].shape[2]
    sq, r, left, top = letterbox(img, size)
    x = np.ascontiguousarray(sq[:, :, ::-1].transpose(2, 0, 1))[None].astype(np.float32) / 255.0
    out = sess.run(None, {sess.get_inputs()[0].name: x})[0][0]  # [4 + classes, anchors]
    scores = out[4:]
    cls = scores.argmax(0)
    best = scores.max(0)
    keep = np.nonzero(best > conf)[0]
    cand = []
    for a in keep:
        cx, cy, w, h = (float(v) for v in out[:4, a])
        cand.append(([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], int(cls[a]), float(best[a]), int(a)))
    cand.sort(key=lambda c: -c[2])  # stable: equal scores keep anchor order
    kept = []
    for c in cand:
        if all(k[1] != c[1] or iou(k[0], c[0]) <= iou_t for k in kept):
            kept.append(c)
    H, W = img.shape[:2]
    boxes = []
    for b, c, s, _ in kept:
        x0 = min(max((b[0] - left) / r, 0.0), W)
        y0 = min(max((b[1] - top) / r, 0.0), H)
        x1 = min(max((b[2] - left) / r, 0.0), W)
        y1 = min(max((b[3] - top) / r, 0.0), H)
        boxes.append({"x0": x0, "y0": y0, "x1": x1, "y1": y1, "class": c, "score": s})
    return {"path": path, "max_score": float(best.max()), "boxes": boxes}


def main():
    model, conf, iou_t = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    print(json.dumps({"images": [detect(sess, p, conf, iou_t) for p in sys.argv[4:]]}))


if __name__ == "__main__":
    main()
