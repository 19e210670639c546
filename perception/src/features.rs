//! The IBVS point features: where each arm's end effector is in the image.
//!
//! Seed 003 servos on a centroid feature. The cell's camera looks down on the pressed cloth and
//! sees each end effector as a dark disc (the top of its pad) over the lit fabric. An arm's
//! feature is the centroid of the largest 4-connected blob of dark pixels (at most
//! [`FeatureParams::dark_max`]) whose centroid lies in that arm's half of the image (arm A
//! left, arm B right: the pads' references sit either side of the camera's axis), accepted only
//! when its area is that of the disc (`min_area_px..=max_area_px`) and it does not reach the
//! image's border. A disc cut by the border, merged with a dark neighbour or not there is reported as not found, never as a
//! biased point: the controller holds on a feature it does not get.
//!
//! The table around the cloth shows dark squares of the projected pattern at about the pads'
//! grey; they are separate blobs (4-connectivity keeps diagonal neighbours apart) far smaller
//! than a disc, so the area bound rejects them.

use crate::preprocess::Frame;
use ipc_types::MAX_ARMS;

/// What counts as an end effector's disc.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureParams {
    /// Darkest grey that is not a disc pixel: the simulated pad is drawn at 25 with noise of
    /// standard deviation 2, the darkest lit cloth is about 50.
    pub dark_max: u8,
    /// Smallest and largest blob area of a disc, px. The simulated disc (radius 2.5 cm, 0.68 m
    /// from the camera, f = 1120 px) covers about 5,300 px.
    pub min_area_px: u32,
    pub max_area_px: u32,
}

impl Default for FeatureParams {
    fn default() -> Self {
        Self {
            dark_max: 40,
            min_area_px: 3_000,
            max_area_px: 9_000,
        }
    }
}

/// One arm's feature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feature {
    /// Centroid `[u, v]`, px (pixel centres at half-integers).
    pub point_px: [f64; 2],
    pub area_px: u32,
}

/// Finds the features in frames of one size; its buffers are allocated once per size.
#[derive(Debug, Default)]
pub struct PadDetector {
    params: FeatureParams,
    visited: Vec<bool>,
    stack: Vec<u32>,
}

#[derive(Debug, Clone, Copy, Default)]
struct Blob {
    area: u32,
    sum_u: f64,
    sum_v: f64,
    /// Reaches the image's border: part of it may be outside.
    cut: bool,
}

impl PadDetector {
    pub fn new(params: FeatureParams) -> Self {
        Self {
            params,
            ..Self::default()
        }
    }

    /// Each arm's feature in `frame`, `None` where no blob of a disc's area is in its half.
    pub fn detect(&mut self, frame: &Frame<'_>) -> [Option<Feature>; MAX_ARMS] {
        let (w, h) = (frame.width, frame.height);
        self.visited.clear();
        self.visited.resize(w * h, false);
        let dark = |u: usize, v: usize| frame.pixels[v * frame.stride + u] <= self.params.dark_max;
        let mut best = [Blob::default(); MAX_ARMS];
        for v0 in 0..h {
            for u0 in 0..w {
                if self.visited[v0 * w + u0] || !dark(u0, v0) {
                    continue;
                }
                // Flood fill the blob.
                let mut blob = Blob::default();
                self.visited[v0 * w + u0] = true;
                self.stack.clear();
                self.stack.push((v0 * w + u0) as u32);
                while let Some(i) = self.stack.pop() {
                    let (u, v) = (i as usize % w, i as usize / w);
                    blob.area += 1;
                    blob.sum_u += u as f64 + 0.5;
                    blob.sum_v += v as f64 + 0.5;
                    blob.cut |= u == 0 || v == 0 || u + 1 == w || v + 1 == h;
                    let mut visit = |uu: usize, vv: usize| {
                        let j = vv * w + uu;
                        if !self.visited[j] && dark(uu, vv) {
                            self.visited[j] = true;
                            self.stack.push(j as u32);
                        }
                    };
                    if u > 0 {
                        visit(u - 1, v);
                    }
                    if u + 1 < w {
                        visit(u + 1, v);
                    }
                    if v > 0 {
                        visit(u, v - 1);
                    }
                    if v + 1 < h {
                        visit(u, v + 1);
                    }
                }
                let arm = usize::from(blob.sum_u / f64::from(blob.area) >= 0.5 * w as f64);
                if blob.area > best[arm].area {
                    best[arm] = blob;
                }
            }
        }
        best.map(|b| {
            let disc = b.area >= self.params.min_area_px && b.area <= self.params.max_area_px;
            (disc && !b.cut).then(|| {
                let n = f64::from(b.area);
                Feature {
                    point_px: [b.sum_u / n, b.sum_v / n],
                    area_px: b.area,
                }
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 640;
    const H: usize = 480;

    fn disc(img: &mut [u8], cu: f64, cv: f64, r: f64, level: u8) {
        for v in 0..H {
            for u in 0..W {
                let (du, dv) = (u as f64 + 0.5 - cu, v as f64 + 0.5 - cv);
                if du * du + dv * dv <= r * r {
                    img[v * W + u] = level;
                }
            }
        }
    }

    fn detect(img: &[u8]) -> [Option<Feature>; 2] {
        PadDetector::new(FeatureParams::default()).detect(&Frame::new(W, H, img))
    }

    #[test]
    fn each_disc_is_found_at_its_centre_on_its_arms_side() {
        let mut img = vec![180u8; W * H];
        disc(&mut img, 172.3, 236.8, 41.0, 25);
        disc(&mut img, 467.6, 244.1, 41.0, 25);
        let [a, b] = detect(&img);
        let (a, b) = (a.expect("arm A"), b.expect("arm B"));
        assert!((a.point_px[0] - 172.3).abs() < 0.05 && (a.point_px[1] - 236.8).abs() < 0.05);
        assert!((b.point_px[0] - 467.6).abs() < 0.05 && (b.point_px[1] - 244.1).abs() < 0.05);
        assert!((5_000..5_600).contains(&a.area_px), "{}", a.area_px);
    }

    #[test]
    fn dark_squares_beside_a_disc_do_not_move_it_and_are_never_a_feature() {
        let mut img = vec![180u8; W * H];
        // A checker of dark squares on the left edge, touching corner to corner.
        for v in 0..H {
            for u in 0..60 {
                if (u / 20 + v / 20) % 2 == 0 {
                    img[v * W + u] = 22;
                }
            }
        }
        disc(&mut img, 172.3, 236.8, 41.0, 25);
        let [a, b] = detect(&img);
        let a = a.expect("arm A");
        assert!((a.point_px[0] - 172.3).abs() < 0.05, "{a:?}");
        assert_eq!(b, None, "no disc on the right: nothing found");
    }

    #[test]
    fn a_disc_cut_by_the_border_or_too_small_is_not_found() {
        let mut img = vec![180u8; W * H];
        disc(&mut img, 10.0, 240.0, 41.0, 25);
        disc(&mut img, 470.0, 240.0, 20.0, 25);
        assert_eq!(detect(&img), [None, None]);
    }
}
