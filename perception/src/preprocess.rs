//! Camera frame -> model input: crop, box downsampling, ROI mask, normalisation.
//!
//! The reduction is the collector's own ([`ipc_types::image::box_reduce`], which the collector's
//! `sim_hal::camera::Camera::downsample_square` calls too), so that the network sees at run time
//! what it saw in training: crop the rectangle [`PreprocessSpec::crop`] (the centred 480x480 square
//! of a 640x480 frame), box-reduce it with integer box bounds and the rounded mean, then set the
//! pixels outside the model-size ROI mask to `mask_fill`. The model input is
//! `(u8 / 255 - mean) / std`. The reduced image's buffer and the lookup table are made at
//! construction, so a frame costs no allocation.

use crate::spec::{ImageSpec, PreprocessSpec};
use ipc_types::image::{BoxMode, box_reduce};

/// A frame whose size is neither the camera's nor the model's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "frame is {width}x{height} (stride {stride}, {len} bytes): expected the camera's \
     {source_width}x{source_height} or the model's {model_width}x{model_height}, Mono8, \
     stride >= width and len >= stride * height"
)]
pub struct FrameSizeError {
    pub width: usize,
    pub height: usize,
    pub stride: usize,
    pub len: usize,
    pub source_width: usize,
    pub source_height: usize,
    pub model_width: usize,
    pub model_height: usize,
}

/// A borrowed 8-bit grayscale frame.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    pub width: usize,
    pub height: usize,
    /// Bytes per row (>= width).
    pub stride: usize,
    pub pixels: &'a [u8],
}

impl<'a> Frame<'a> {
    /// A frame with tight rows.
    pub fn new(width: usize, height: usize, pixels: &'a [u8]) -> Self {
        Self {
            width,
            height,
            stride: width,
            pixels,
        }
    }
}

/// Turns frames into normalised model inputs without allocating.
#[derive(Debug, Clone)]
pub struct Preprocessor {
    spec: PreprocessSpec,
    /// 1 = used, per model pixel.
    mask: Option<Vec<u8>>,
    /// The reduced camera frame, before the mask and the lookup.
    reduced: Vec<u8>,
    /// u8 -> normalised value.
    lut: [f32; 256],
}

impl Preprocessor {
    /// Builds the weights and buffers for `spec`.
    ///
    /// # Panics
    /// If `mask` is given and its length is not the model's pixel count (the spec check guarantees it).
    pub fn new(spec: &PreprocessSpec, image: &ImageSpec, mask: Option<Vec<u8>>) -> Self {
        if let Some(m) = &mask {
            assert_eq!(m.len(), spec.output_width * spec.output_height);
        }
        let mut lut = [0f32; 256];
        for (v, l) in lut.iter_mut().enumerate() {
            *l = ((v as f64 / 255.0 - image.mean) / image.std) as f32;
        }
        Self {
            reduced: vec![0; spec.output_width * spec.output_height],
            spec: spec.clone(),
            mask,
            lut,
        }
    }

    /// Model input width and height.
    pub fn model_size(&self) -> (usize, usize) {
        (self.spec.output_width, self.spec.output_height)
    }

    fn size_error(&self, f: &Frame<'_>) -> FrameSizeError {
        FrameSizeError {
            width: f.width,
            height: f.height,
            stride: f.stride,
            len: f.pixels.len(),
            source_width: self.spec.source_width,
            source_height: self.spec.source_height,
            model_width: self.spec.output_width,
            model_height: self.spec.output_height,
        }
    }

    /// Writes the normalised model input for `frame` into `out` (`output_height * output_width`
    /// values, row-major). A camera-size frame is cropped, resized and masked; a model-size frame
    /// (as the collector stores them) is only masked.
    ///
    /// # Errors
    /// [`FrameSizeError`] when the frame is neither size or its buffer is too short; `out` is then
    /// left untouched.
    ///
    /// # Panics
    /// If `out` is not `output_height * output_width` long.
    pub fn run(&mut self, frame: &Frame<'_>, out: &mut [f32]) -> Result<(), FrameSizeError> {
        let (mw, mh) = self.model_size();
        assert_eq!(out.len(), mw * mh, "output buffer length");
        let fits = frame.stride >= frame.width
            && frame.height > 0
            && frame.pixels.len() >= frame.stride * (frame.height - 1) + frame.width;
        if !fits {
            return Err(self.size_error(frame));
        }
        if (frame.width, frame.height) == (mw, mh) {
            for y in 0..mh {
                let row = &frame.pixels[y * frame.stride..y * frame.stride + mw];
                for (x, &p) in row.iter().enumerate() {
                    out[y * mw + x] = self.lut[self.masked(y * mw + x, p) as usize];
                }
            }
            return Ok(());
        }
        if (frame.width, frame.height) != (self.spec.source_width, self.spec.source_height) {
            return Err(self.size_error(frame));
        }
        let crop = self.spec.crop;
        let [cx, cy, cw, ch] = crop;
        if cw == 0 || ch == 0 || cx + cw > frame.width || cy + ch > frame.height {
            return Err(self.size_error(frame));
        }
        box_reduce(
            frame.pixels,
            frame.stride,
            crop,
            mw,
            mh,
            BoxMode::Mean,
            &mut self.reduced,
        );
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.lut[self.masked(i, self.reduced[i]) as usize];
        }
        Ok(())
    }

    #[inline]
    fn masked(&self, i: usize, p: u8) -> u8 {
        match &self.mask {
            Some(m) if m[i] == 0 => self.spec.mask_fill,
            _ => p,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> (PreprocessSpec, ImageSpec) {
        (
            PreprocessSpec {
                source_width: 12,
                source_height: 8,
                crop: [2, 0, 8, 8],
                output_width: 3,
                output_height: 3,
                mask_fill: 0,
                roi_mask_rle: None,
            },
            ImageSpec {
                shape: [1, 1, 3, 3],
                mean: 0.0,
                std: 1.0 / 255.0,
            },
        )
    }

    #[test]
    fn box_resize_of_constant_is_constant_and_mask_applies() {
        let (p, i) = spec();
        let mut mask = vec![1u8; 9];
        mask[4] = 0;
        let mut pre = Preprocessor::new(&p, &i, Some(mask));
        let px = vec![100u8; 12 * 8];
        let mut out = vec![0f32; 9];
        pre.run(&Frame::new(12, 8, &px), &mut out)
            .expect("camera-size frame");
        for (k, v) in out.iter().enumerate() {
            let want = if k == 4 { 0.0 } else { 100.0 };
            assert!((v - want).abs() < 1e-3, "pixel {k}: {v}");
        }
    }

    #[test]
    fn box_resize_matches_the_collector() {
        let (p, i) = spec();
        let mut pre = Preprocessor::new(&p, &i, None);
        // Crop columns 2..10 (8 wide) into 3: integer boxes [0,2) [2,5) [5,8) of the crop.
        // Crop column c has value 30 * c; rows are identical.
        let px: Vec<u8> = (0..12 * 8)
            .map(|k| (30 * (k % 12 - 2).max(0)) as u8)
            .collect();
        let mut out = vec![0f32; 9];
        pre.run(&Frame::new(12, 8, &px), &mut out).expect("frame");
        // (0 + 30) / 2 = 15; (60 + 90 + 120) / 3 = 90; (150 + 180 + 210) / 3 = 180.
        assert_eq!(&out[..3], &[15.0, 90.0, 180.0]);
    }

    #[test]
    fn wrong_size_is_rejected_and_output_untouched() {
        let (p, i) = spec();
        let mut pre = Preprocessor::new(&p, &i, None);
        let px = vec![0u8; 10 * 8];
        let mut out = vec![7f32; 9];
        let e = pre.run(&Frame::new(10, 8, &px), &mut out).unwrap_err();
        assert_eq!((e.width, e.height), (10, 8));
        assert!(out.iter().all(|&v| v == 7.0));
        // Right size, short buffer.
        let e = pre.run(&Frame::new(12, 8, &px), &mut out).unwrap_err();
        assert_eq!(e.len, 80);
    }
}
