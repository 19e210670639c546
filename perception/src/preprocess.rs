//! Camera frame -> model input: crop, area resize, ROI mask, normalisation.
//!
//! The collector (`vservo collect`) turns each 640x480 render into the model-size image the same way:
//! crop the rectangle [`PreprocessSpec::crop`], resize it by area averaging (each output pixel is the
//! mean of the source pixels its footprint covers, fractional pixels weighted by coverage), round to
//! u8, then set the pixels outside the ROI mask to `mask_fill`. The model input is
//! `(u8 / 255 - mean) / std`. All weights and buffers are computed at construction, so a frame costs
//! no allocation.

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

/// Separable area-resize weights for one axis: for each output index, the source range and weights.
#[derive(Debug, Clone)]
struct AxisWeights {
    start: Vec<usize>,
    weights: Vec<Vec<f32>>,
}

impl AxisWeights {
    fn new(src_len: usize, dst_len: usize) -> Self {
        let scale = src_len as f64 / dst_len as f64;
        let mut start = Vec::with_capacity(dst_len);
        let mut weights = Vec::with_capacity(dst_len);
        for o in 0..dst_len {
            let a = o as f64 * scale;
            let b = (o + 1) as f64 * scale;
            let first = a.floor() as usize;
            let last = (b.ceil() as usize).min(src_len);
            let w: Vec<f32> = (first..last)
                .map(|s| {
                    let lo = a.max(s as f64);
                    let hi = b.min((s + 1) as f64);
                    ((hi - lo).max(0.0) / scale) as f32
                })
                .collect();
            start.push(first);
            weights.push(w);
        }
        Self { start, weights }
    }
}

/// Turns frames into normalised model inputs without allocating.
#[derive(Debug, Clone)]
pub struct Preprocessor {
    spec: PreprocessSpec,
    /// 1 = used, per model pixel.
    mask: Option<Vec<u8>>,
    rows: AxisWeights,
    cols: AxisWeights,
    /// Vertical pass result: model rows x crop width.
    tmp: Vec<f32>,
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
            rows: AxisWeights::new(ch, spec.output_height),
            cols: AxisWeights::new(cw, spec.output_width),
            tmp: vec![0.0; spec.output_height * cw],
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
        let [cx, cy, cw, _] = self.spec.crop;
        // Vertical pass: model rows x crop columns.
        for (oy, (&s0, ws)) in self.rows.start.iter().zip(&self.rows.weights).enumerate() {
            let dst = &mut self.tmp[oy * cw..(oy + 1) * cw];
            dst.fill(0.0);
            for (k, &w) in ws.iter().enumerate() {
                let r0 = (cy + s0 + k) * frame.stride + cx;
                let src = &frame.pixels[r0..r0 + cw];
                for (d, &p) in dst.iter_mut().zip(src) {
                    *d += w * p as f32;
                }
            }
        }
        // Horizontal pass, rounding to u8 as the collector stores the images.
        for oy in 0..mh {
            let src = &self.tmp[oy * cw..(oy + 1) * cw];
            for (ox, (&s0, ws)) in self.cols.start.iter().zip(&self.cols.weights).enumerate() {
                let v: f32 = ws.iter().zip(&src[s0..]).map(|(w, p)| w * p).sum();
                let q = v.round().clamp(0.0, 255.0) as u8;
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
    fn area_resize_of_constant_is_constant_and_mask_applies() {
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
    fn area_resize_averages_the_footprint() {
        let (p, i) = spec();
        let mut pre = Preprocessor::new(&p, &i, None);
        // Left half of the crop 0, right half 240: the middle column straddles both.
        let px: Vec<u8> = (0..12 * 8)
            .map(|k| if k % 12 >= 6 { 240 } else { 0 })
            .collect();
        let mut out = vec![0f32; 9];
        pre.run(&Frame::new(12, 8, &px), &mut out).expect("frame");
        assert!(out[0].abs() < 1e-3);
        assert!((out[1] - 120.0).abs() < 1e-3, "{}", out[1]);
        assert!((out[2] - 240.0).abs() < 1e-3);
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
