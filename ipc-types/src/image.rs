//! The one reduction of a Mono8 camera frame to a smaller image: crop a rectangle, then
//! box-average it with integer box bounds.
//!
//! The collector that makes the training images (`sim_hal::collect`) and the perception core
//! that feeds the model at run time both call [`box_reduce`], so the network sees at run time
//! exactly what it saw in training. Output pixel `o` of an axis of `n` source pixels reduced to
//! `m` averages source `[o * n / m, max((o + 1) * n / m, o * n / m + 1))` (boxes of 3 or 4 for
//! 480 -> 128), with the rounded mean `(sum + count / 2) / count`. No allocation.

/// Output `o`'s box along an axis of `src_len` source pixels reduced to `dst_len`.
pub const fn box_bounds(o: usize, src_len: usize, dst_len: usize) -> (usize, usize) {
    let start = o * src_len / dst_len;
    let end = (o + 1) * src_len / dst_len;
    (start, if end > start { end } else { start + 1 })
}

/// How a box becomes one output pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoxMode {
    /// The rounded mean.
    Mean,
    /// The rounded mean, or 0 when any source pixel of the box is 0: a reduced mask still
    /// covers everything the full-size mask covered.
    ZeroWins,
}

/// Crops `crop = [x, y, width, height]` of the Mono8 image `src` (rows `stride` bytes apart)
/// and box-reduces it to `out_width x out_height` into `out` (tight rows).
///
/// # Panics
/// If the crop is empty or not inside `src`, or `out` is shorter than `out_width * out_height`
/// (callers check sizes against their contract first).
pub fn box_reduce(
    src: &[u8],
    stride: usize,
    crop: [usize; 4],
    out_width: usize,
    out_height: usize,
    mode: BoxMode,
    out: &mut [u8],
) {
    let [cx, cy, cw, ch] = crop;
    assert!(cw > 0 && ch > 0, "box_reduce: empty crop {crop:?}");
    assert!(
        cx + cw <= stride && (cy + ch - 1) * stride + cx + cw <= src.len(),
        "box_reduce: crop {crop:?} outside a {}-byte image of stride {stride}",
        src.len()
    );
    assert!(
        out.len() >= out_width * out_height,
        "box_reduce: output shorter than {out_width}x{out_height}"
    );
    for oy in 0..out_height {
        let (y0, y1) = box_bounds(oy, ch, out_height);
        for ox in 0..out_width {
            let (x0, x1) = box_bounds(ox, cw, out_width);
            let mut sum = 0u32;
            let mut min = u8::MAX;
            for y in y0..y1 {
                let r = (cy + y) * stride + cx;
                for &p in &src[r + x0..r + x1] {
                    sum += u32::from(p);
                    min = min.min(p);
                }
            }
            let count = ((y1 - y0) * (x1 - x0)) as u32;
            out[oy * out_width + ox] = if mode == BoxMode::ZeroWins && min == 0 {
                0
            } else {
                ((sum + count / 2) / count) as u8
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_cover_the_axis_without_gaps() {
        assert_eq!(box_bounds(0, 480, 128), (0, 3));
        assert_eq!(box_bounds(1, 480, 128), (3, 7));
        assert_eq!(box_bounds(127, 480, 128), (476, 480));
        let mut end = 0;
        for o in 0..128 {
            let (a, b) = box_bounds(o, 480, 128);
            assert_eq!(a, end);
            end = b;
        }
        assert_eq!(end, 480);
        // Upsampling still gives non-empty boxes.
        assert_eq!(box_bounds(1, 2, 4), (0, 1));
    }

    #[test]
    fn crop_mean_rounding_and_zero_wins() {
        // 12 x 8, crop columns 2..10 into 3 x 1 rows of 8: boxes [0,2) [2,5) [5,8).
        let src: [u8; 96] = core::array::from_fn(|k| (30 * ((k % 12) as i32 - 2).max(0)) as u8);
        let mut out = [0u8; 3];
        box_reduce(&src, 12, [2, 0, 8, 8], 3, 1, BoxMode::Mean, &mut out);
        // (0 + 30) / 2 = 15; (60 + 90 + 120) / 3 = 90; (150 + 180 + 210) / 3 = 180.
        assert_eq!(out, [15, 90, 180]);
        box_reduce(&src, 12, [2, 0, 8, 8], 3, 1, BoxMode::ZeroWins, &mut out);
        assert_eq!(out, [0, 90, 180]);
    }
}
