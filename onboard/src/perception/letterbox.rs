//! Letterbox preprocessing as Ultralytics does it for YOLOv8/YOLO11: scale to fit the square
//! model input keeping the aspect ratio, pad evenly with grey 114, BGR → RGB, scale to [0, 1],
//! HWC → CHW. The geometry ([`Letterbox`]) is shared by the OpenCV path (`imgproc::resize` +
//! `copyMakeBorder`, the `opencv` feature) and the pure-Rust fallback, and maps boxes back.

use super::image::Image;

/// Pad value Ultralytics uses.
pub const PAD_VALUE: u8 = 114;

/// How a source image sits inside the model input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    /// Model input side, pixels.
    pub size: u32,
    /// Source → model scale.
    pub scale: f64,
    /// Resized image size.
    pub resized: (u32, u32),
    /// Padding left and top, pixels.
    pub pad: (u32, u32),
    /// Source size.
    pub source: (u32, u32),
}

impl Letterbox {
    /// The geometry for a `width` × `height` source (Ultralytics `LetterBox`, `center=True`).
    pub fn new(width: u32, height: u32, size: u32) -> Letterbox {
        let (w, h) = (width.max(1) as f64, height.max(1) as f64);
        let scale = (size as f64 / h).min(size as f64 / w);
        let rw = ((w * scale).round() as u32).clamp(1, size);
        let rh = ((h * scale).round() as u32).clamp(1, size);
        let dw = (size - rw) as f64 / 2.0;
        let dh = (size - rh) as f64 / 2.0;
        // Python's round() (half to even) of dw - 0.1: values are k/2 - 0.1, never ties.
        let left = (dw - 0.1).round().max(0.0) as u32;
        let top = (dh - 0.1).round().max(0.0) as u32;
        Letterbox {
            size,
            scale,
            resized: (rw, rh),
            pad: (left, top),
            source: (width, height),
        }
    }

    /// A model-input point back in source pixels (clamped to the image).
    pub fn to_source(&self, x: f64, y: f64) -> (f64, f64) {
        (
            ((x - self.pad.0 as f64) / self.scale).clamp(0.0, self.source.0 as f64),
            ((y - self.pad.1 as f64) / self.scale).clamp(0.0, self.source.1 as f64),
        )
    }
}

/// The letterboxed image (size × size BGR) with the pure-Rust resize.
pub fn letterbox_image_rust(img: &Image, lb: &Letterbox) -> Image {
    let resized = img.resize_bilinear(lb.resized.0, lb.resized.1);
    let mut out = Image::filled(lb.size, lb.size, [PAD_VALUE; 3]);
    let stride = lb.size as usize * 3;
    let rstride = lb.resized.0 as usize * 3;
    for y in 0..lb.resized.1 as usize {
        let dst = (y + lb.pad.1 as usize) * stride + lb.pad.0 as usize * 3;
        out.data_mut()[dst..dst + rstride]
            .copy_from_slice(&resized.data()[y * rstride..(y + 1) * rstride]);
    }
    out
}

/// The letterboxed image, through OpenCV when built with it (bit-identical to Python's cv2).
pub fn letterbox_image(img: &Image, lb: &Letterbox) -> Result<Image, super::PerceptionError> {
    #[cfg(feature = "opencv")]
    {
        super::cv::letterbox(img, lb)
    }
    #[cfg(not(feature = "opencv"))]
    {
        Ok(letterbox_image_rust(img, lb))
    }
}

/// Writes a size × size BGR image as an RGB CHW float tensor in [0, 1] into `out`.
pub fn to_chw_rgb(square: &Image, out: &mut Vec<f32>) {
    let n = square.width() as usize * square.height() as usize;
    out.clear();
    out.resize(3 * n, 0.0);
    let (r, rest) = out.split_at_mut(n);
    let (g, b) = rest.split_at_mut(n);
    const K: f32 = 1.0 / 255.0;
    for (i, px) in square.data().chunks_exact(3).enumerate() {
        b[i] = px[0] as f32 * K;
        g[i] = px[1] as f32 * K;
        r[i] = px[2] as f32 * K;
    }
}

/// Letterbox + tensor: the detector's whole preprocessing step.
pub fn preprocess(
    img: &Image,
    size: u32,
    out: &mut Vec<f32>,
) -> Result<Letterbox, super::PerceptionError> {
    let lb = Letterbox::new(img.width(), img.height(), size);
    let square = letterbox_image(img, &lb)?;
    to_chw_rgb(&square, out);
    Ok(lb)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn geometry_matches_ultralytics() {
        // 600x400 (coffee.png) into 640: scale 1.0667, 640x427, pad top 106.
        let lb = Letterbox::new(600, 400, 640);
        assert_eq!(lb.resized, (640, 427));
        assert_eq!(lb.pad, (0, 106));
        // 1280x720 camera: 640x360, pad 140.
        let lb = Letterbox::new(1280, 720, 640);
        assert_eq!((lb.resized, lb.pad), ((640, 360), (0, 140)));
        let (x, y) = lb.to_source(320.0, 140.0 + 180.0);
        assert!((x - 640.0).abs() < 1e-9 && (y - 360.0).abs() < 1e-9);
    }

    #[test]
    fn tensor_is_rgb_chw_and_pad_is_grey() {
        let img = Image::filled(64, 32, [10, 20, 30]);
        let lb = Letterbox::new(64, 32, 64);
        let sq = letterbox_image_rust(&img, &lb);
        let mut t = Vec::new();
        to_chw_rgb(&sq, &mut t);
        let n = 64 * 64;
        assert_eq!(t.len(), 3 * n);
        // Pixel (0, 0) is padding; pixel (0, 32) is the image.
        assert!((t[0] - 114.0 / 255.0).abs() < 1e-6);
        let i = 32 * 64;
        assert!((t[i] - 30.0 / 255.0).abs() < 1e-6); // R
        assert!((t[n + i] - 20.0 / 255.0).abs() < 1e-6); // G
        assert!((t[2 * n + i] - 10.0 / 255.0).abs() < 1e-6); // B
    }
}
