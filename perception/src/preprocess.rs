//! Camera frame -> model input: crop, box downsampling, ROI mask, normalisation.
//!
//! This is the same computation as the collector's (`sim_hal::camera::Camera::downsample_square`),
//! so that the network sees at run time what it saw in training: crop the rectangle
//! [`PreprocessSpec::crop`] (the centred 480x480 square of a 640x480 frame), box-downsample it with
//! integer box bounds (output `o` averages source `[o * n / m, (o + 1) * n / m)`, so boxes of 3 or 4
//! pixels for 480 -> 128) and the rounded mean `(sum + count / 2) / count`, then set the pixels outside
//! the model-size ROI mask to `mask_fill`. The model input is `(u8 / 255 - mean) / std`. The box bounds
//! and the lookup table are computed at construction, so a frame costs no allocation.

use crate::spec::{ImageSpec, PreprocessSpec};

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

/// Integer box bounds along one axis: output `o` averages source `[o * n / m, (o + 1) * n / m)`.
fn boxes(src_len: usize, dst_len: usize) -> Vec<(usize, usize)> {
    (0..dst_len)
        .map(|o| {
            (
                o * src_len / dst_len,
                ((o + 1) * src_len / dst_len).max(o * src_len / dst_len + 1),
            )
        })
        .collect()
}

/// Turns frames into normalised model inputs without allocating.
#[derive(Debug, Clone)]
pub struct Preprocessor {
    spec: PreprocessSpec,
    /// 1 = used, per model pixel.
    mask: Option<Vec<u8>>,
    rows: Vec<(usize, usize)>,
    cols: Vec<(usize, usize)>,
    /// u8 -> normalised value.
    lut: [f32; 256],
}

impl Preprocessor {
    /// Builds the weights and buffers for `spec`.
    ///
    /// # Panics
    /// If `mask` is given and its length is not the model's pixel count (the spec check guarantees it).
    pub fn new(spec: &PreprocessSpec, image: &ImageSpec, mask: Option<Vec<u8>>) -> Self {
        let [_, _, cw, ch] = spec.crop;
        if let Some(m) = &mask {
            assert_eq!(m.len(), spec.output_width * spec.output_height);
        }
        let mut lut = [0f32; 256];
        for (v, l) in lut.iter_mut().enumerate() {
            *l = ((v as f64 / 255.0 - image.mean) / image.std) as f32;
        }
        Self {
            rows: boxes(ch, spec.output_height),
            cols: boxes(cw, spec.output_width),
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
        let [cx, cy, _, _] = self.spec.crop;
        for (oy, &(y0, y1)) in self.rows.iter().enumerate() {
            for (ox, &(x0, x1)) in self.cols.iter().enumerate() {
                let mut sum = 0u32;
                for y in y0..y1 {
                    let r = (cy + y) * frame.stride + cx;
                    sum += frame.pixels[r + x0..r + x1]
                        .iter()
                        .map(|&p| u32::from(p))
                        .sum::<u32>();
                }
                let count = ((y1 - y0) * (x1 - x0)) as u32;
                let q = ((sum + count / 2) / count) as u8;
                out[oy * mw + ox] = self.lut[self.masked(oy * mw + ox, q) as usize];
            }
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
        // Rounding: (sum + count / 2) / count in integers.
        assert_eq!(boxes(480, 128)[0], (0, 3));
        assert_eq!(boxes(480, 128)[1], (3, 7));
        assert_eq!(boxes(480, 128)[127], (476, 480));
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
