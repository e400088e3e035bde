//! Camera images as plain byte buffers: 8-bit BGR, interleaved, row-major (OpenCV's layout, so a
//! `Mat` converts without reordering). PNG decoding and JPEG encoding are pure Rust, so frames
//! from files and thumbnails work in builds without OpenCV (the aarch64 cross build).

use std::path::Path;

use super::PerceptionError;

/// An 8-bit BGR image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    width: u32,
    height: u32,
    /// `width * height * 3` bytes, B, G, R per pixel.
    data: Vec<u8>,
}

impl Image {
    /// Wraps a BGR buffer; the error says which size was expected.
    pub fn from_bgr(width: u32, height: u32, data: Vec<u8>) -> Result<Image, PerceptionError> {
        let want = width as usize * height as usize * 3;
        if width == 0 || height == 0 || data.len() != want {
            return Err(PerceptionError::Image(format!(
                "BGR buffer of {} bytes does not fit {width}x{height}x3 ({want} bytes)",
                data.len()
            )));
        }
        Ok(Image {
            width,
            height,
            data,
        })
    }

    /// A uniform image.
    pub fn filled(width: u32, height: u32, bgr: [u8; 3]) -> Image {
        let n = width as usize * height as usize;
        let mut data = Vec::with_capacity(n * 3);
        for _ in 0..n {
            data.extend_from_slice(&bgr);
        }
        Image {
            width,
            height,
            data,
        }
    }

    /// From interleaved RGB bytes (the simulator's renderer and PNG files use RGB).
    pub fn from_rgb(width: u32, height: u32, mut rgb: Vec<u8>) -> Result<Image, PerceptionError> {
        for px in rgb.chunks_exact_mut(3) {
            px.swap(0, 2);
        }
        Image::from_bgr(width, height, rgb)
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// BGR bytes.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    pub fn data_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }

    pub fn into_data(self) -> Vec<u8> {
        self.data
    }

    /// The pixel at (x, y) as BGR; `None` outside.
    pub fn pixel(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        Some([self.data[i], self.data[i + 1], self.data[i + 2]])
    }

    /// Decodes a PNG (8- or 16-bit; grey, grey+alpha, RGB or RGBA; alpha dropped).
    pub fn decode_png(bytes: &[u8]) -> Result<Image, PerceptionError> {
        let err = |e: png::DecodingError| PerceptionError::Image(format!("PNG: {e}"));
        let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        decoder.set_transformations(png::Transformations::normalize_to_color8());
        let mut reader = decoder.read_info().map_err(err)?;
        let size = reader
            .output_buffer_size()
            .ok_or_else(|| PerceptionError::Image("PNG: image too large".into()))?;
        let mut buf = vec![0; size];
        let info = reader.next_frame(&mut buf).map_err(err)?;
        let (w, h) = (info.width, info.height);
        let px = w as usize * h as usize;
        let src = &buf[..info.buffer_size()];
        let mut bgr = Vec::with_capacity(px * 3);
        match info.color_type {
            png::ColorType::Rgb => {
                for p in src.chunks_exact(3) {
                    bgr.extend_from_slice(&[p[2], p[1], p[0]]);
                }
            }
            png::ColorType::Rgba => {
                for p in src.chunks_exact(4) {
                    bgr.extend_from_slice(&[p[2], p[1], p[0]]);
                }
            }
            png::ColorType::Grayscale => {
                for &g in src {
                    bgr.extend_from_slice(&[g, g, g]);
                }
            }
            png::ColorType::GrayscaleAlpha => {
                for p in src.chunks_exact(2) {
                    bgr.extend_from_slice(&[p[0], p[0], p[0]]);
                }
            }
            png::ColorType::Indexed => {
                return Err(PerceptionError::Image(
                    "PNG: palette not expanded".to_owned(),
                ));
            }
        }
        Image::from_bgr(w, h, bgr)
    }

    /// Reads an image file: PNG always; JPEG and other formats through OpenCV's `imgcodecs`
    /// when the `opencv` feature is on.
    pub fn load(path: &Path) -> Result<Image, PerceptionError> {
        let bytes = std::fs::read(path).map_err(|e| PerceptionError::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        if bytes.starts_with(b"\x89PNG") {
            return Image::decode_png(&bytes)
                .map_err(|e| PerceptionError::Image(format!("{}: {e}", path.display())));
        }
        #[cfg(feature = "opencv")]
        {
            super::cv::imdecode(&bytes)
                .map_err(|e| PerceptionError::Image(format!("{}: {e}", path.display())))
        }
        #[cfg(not(feature = "opencv"))]
        Err(PerceptionError::Image(format!(
            "{}: only PNG can be read without the `opencv` feature",
            path.display()
        )))
    }

    /// The pixels inside a rectangle, clamped to the image; `None` if nothing is left.
    pub fn crop(&self, x: f64, y: f64, w: f64, h: f64) -> Option<Image> {
        let x0 = x.floor().clamp(0.0, self.width as f64) as u32;
        let y0 = y.floor().clamp(0.0, self.height as f64) as u32;
        let x1 = (x + w).ceil().clamp(0.0, self.width as f64) as u32;
        let y1 = (y + h).ceil().clamp(0.0, self.height as f64) as u32;
        if x1 <= x0 || y1 <= y0 {
            return None;
        }
        let (cw, ch) = (x1 - x0, y1 - y0);
        let mut data = Vec::with_capacity(cw as usize * ch as usize * 3);
        let stride = self.width as usize * 3;
        for row in y0..y1 {
            let start = row as usize * stride + x0 as usize * 3;
            data.extend_from_slice(&self.data[start..start + cw as usize * 3]);
        }
        Some(Image {
            width: cw,
            height: ch,
            data,
        })
    }

    /// Bilinear resize with OpenCV's `INTER_LINEAR` sampling (pixel centres at +0.5, edges
    /// clamped), in floating point.
    pub fn resize_bilinear(&self, width: u32, height: u32) -> Image {
        let (sw, sh) = (self.width as usize, self.height as usize);
        let (dw, dh) = (width.max(1) as usize, height.max(1) as usize);
        if (sw, sh) == (dw, dh) {
            return self.clone();
        }
        let (fx, fy) = (sw as f32 / dw as f32, sh as f32 / dh as f32);
        // Per-column source index and weight, computed once.
        let cols: Vec<(usize, usize, f32)> =
            (0..dw).map(|x| sample_coord(x, fx, sw)).collect::<Vec<_>>();
        let mut out = vec![0_u8; dw * dh * 3];
        let stride = sw * 3;
        for y in 0..dh {
            let (y0, y1, wy) = sample_coord(y, fy, sh);
            let (r0, r1) = (&self.data[y0 * stride..], &self.data[y1 * stride..]);
            let orow = &mut out[y * dw * 3..(y + 1) * dw * 3];
            for (x, &(x0, x1, wx)) in cols.iter().enumerate() {
                for c in 0..3 {
                    let a = r0[x0 * 3 + c] as f32 * (1.0 - wx) + r0[x1 * 3 + c] as f32 * wx;
                    let b = r1[x0 * 3 + c] as f32 * (1.0 - wx) + r1[x1 * 3 + c] as f32 * wx;
                    orow[x * 3 + c] = (a * (1.0 - wy) + b * wy).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        Image {
            width: dw as u32,
            height: dh as u32,
            data: out,
        }
    }

    /// Baseline JPEG at `quality` (1-100).
    pub fn encode_jpeg(&self, quality: u8) -> Result<Vec<u8>, PerceptionError> {
        let mut out = Vec::new();
        let enc = jpeg_encoder::Encoder::new(&mut out, quality.clamp(1, 100));
        let (w, h) = (
            u16::try_from(self.width)
                .map_err(|_| PerceptionError::Image("JPEG: wider than 65535".into()))?,
            u16::try_from(self.height)
                .map_err(|_| PerceptionError::Image("JPEG: taller than 65535".into()))?,
        );
        enc.encode(&self.data, w, h, jpeg_encoder::ColorType::Bgr)
            .map_err(|e| PerceptionError::Image(format!("JPEG: {e}")))?;
        Ok(out)
    }
}

/// OpenCV's INTER_LINEAR source coordinate for destination index `d` at scale `f`.
fn sample_coord(d: usize, f: f32, n: usize) -> (usize, usize, f32) {
    let s = ((d as f32 + 0.5) * f - 0.5).max(0.0);
    let i0 = (s.floor() as usize).min(n - 1);
    let i1 = (i0 + 1).min(n - 1);
    (i0, i1, s - i0 as f32)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_keeps_pixels_and_swaps_to_bgr() {
        let (w, h) = (3_u32, 2_u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 13) as u8).collect();
        let mut bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut bytes, w, h);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut wr = enc.write_header().unwrap();
            wr.write_image_data(&rgb).unwrap();
        }
        let img = Image::decode_png(&bytes).unwrap();
        assert_eq!((img.width(), img.height()), (w, h));
        assert_eq!(img.pixel(1, 0).unwrap(), [rgb[5], rgb[4], rgb[3]]);
        assert!(Image::decode_png(&bytes[..20]).is_err());
    }

    #[test]
    fn crop_clamps_and_resize_keeps_uniform_colour() {
        let img = Image::filled(10, 8, [1, 2, 3]);
        let c = img.crop(-3.0, 6.5, 5.0, 10.0).unwrap();
        assert_eq!((c.width(), c.height()), (2, 2));
        assert!(img.crop(20.0, 0.0, 5.0, 5.0).is_none());
        let r = img.resize_bilinear(33, 5);
        assert_eq!((r.width(), r.height()), (33, 5));
        assert!(r.data().chunks(3).all(|p| p == [1, 2, 3]));
    }

    #[test]
    fn resize_interpolates_between_columns() {
        // 2x1: black, white -> 4x1: OpenCV gives 0, 64, 191, 255.
        let img = Image::from_bgr(2, 1, vec![0, 0, 0, 255, 255, 255]).unwrap();
        let r = img.resize_bilinear(4, 1);
        let row: Vec<u8> = r.data().chunks(3).map(|p| p[0]).collect();
        assert_eq!(row, vec![0, 64, 191, 255]);
    }

    #[test]
    fn jpeg_is_a_jpeg() {
        let img = Image::filled(40, 30, [0, 128, 255]);
        let j = img.encode_jpeg(80).unwrap();
        assert_eq!(&j[..2], &[0xFF, 0xD8]);
        assert!(j.len() < 4000);
    }

    #[test]
    fn wrong_buffer_size_is_an_error() {
        assert!(Image::from_bgr(4, 4, vec![0; 47]).is_err());
        assert!(Image::from_bgr(0, 4, vec![]).is_err());
    }
}
