//! OpenCV glue (the `opencv` feature): `Mat` ↔ [`Image`], `imgproc` letterbox, `imgcodecs`
//! decoding.

use opencv::boxed_ref::BoxedRef;
use opencv::core::{self, Mat, Scalar, Size};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};

use super::PerceptionError;
use super::image::Image;
use super::letterbox::{Letterbox, PAD_VALUE};

fn cv_err(e: opencv::Error) -> PerceptionError {
    PerceptionError::Image(format!("OpenCV: {e}"))
}

/// Copies a `CV_8UC3` (BGR) matrix into an [`Image`].
pub fn mat_to_image(m: &Mat) -> Result<Image, PerceptionError> {
    if m.typ() != core::CV_8UC3 {
        return Err(PerceptionError::Image(format!(
            "OpenCV: expected an 8-bit 3-channel frame, got type {}",
            m.typ()
        )));
    }
    let (w, h) = (m.cols() as u32, m.rows() as u32);
    let bytes = if m.is_continuous() {
        m.data_bytes().map_err(cv_err)?.to_vec()
    } else {
        m.try_clone()
            .map_err(cv_err)?
            .data_bytes()
            .map_err(cv_err)?
            .to_vec()
    };
    Image::from_bgr(w, h, bytes)
}

/// Runs `f` on a borrowed `CV_8UC3` view of the image (no copy).
fn with_mat<T>(
    img: &Image,
    f: impl FnOnce(&BoxedRef<'_, Mat>) -> Result<T, opencv::Error>,
) -> Result<T, PerceptionError> {
    let flat =
        Mat::new_rows_cols_with_data(img.height() as i32, img.width() as i32 * 3, img.data())
            .map_err(cv_err)?;
    let m = flat.reshape(3, img.height() as i32).map_err(cv_err)?;
    f(&m).map_err(cv_err)
}

/// The grey border around the fitted image that makes the square model input.
fn pad(fitted: &impl core::ToInputArray, lb: &Letterbox) -> Result<Mat, opencv::Error> {
    let (left, top) = (lb.pad.0 as i32, lb.pad.1 as i32);
    let right = lb.size as i32 - lb.resized.0 as i32 - left;
    let bottom = lb.size as i32 - lb.resized.1 as i32 - top;
    let mut out = Mat::default();
    core::copy_make_border(
        fitted,
        &mut out,
        top,
        bottom,
        left,
        right,
        core::BORDER_CONSTANT,
        Scalar::all(PAD_VALUE as f64),
    )?;
    Ok(out)
}

/// Letterbox with `imgproc::resize` (INTER_LINEAR) and `copyMakeBorder`, as Ultralytics does.
pub fn letterbox(img: &Image, lb: &Letterbox) -> Result<Image, PerceptionError> {
    let out = with_mat(img, |src| {
        if (img.width(), img.height()) != lb.resized {
            let mut resized = Mat::default();
            imgproc::resize(
                src,
                &mut resized,
                Size::new(lb.resized.0 as i32, lb.resized.1 as i32),
                0.0,
                0.0,
                imgproc::INTER_LINEAR,
            )?;
            pad(&resized, lb)
        } else {
            pad(src, lb)
        }
    })?;
    mat_to_image(&out)
}

/// Decodes JPEG, PNG, BMP, ... with `imgcodecs`.
pub fn imdecode(bytes: &[u8]) -> Result<Image, PerceptionError> {
    let buf = Mat::from_slice(bytes).map_err(cv_err)?;
    let m = imgcodecs::imdecode(&buf, imgcodecs::IMREAD_COLOR).map_err(cv_err)?;
    if m.empty() {
        return Err(PerceptionError::Image(
            "OpenCV could not decode the image".into(),
        ));
    }
    mat_to_image(&m)
}
