//! Grayscale PNGs: frames and the paper's error images (|target - current|, Fig. 8c/8d).

use anyhow::Context;
use std::path::Path;

/// Writes a Mono8 image as PNG.
///
/// # Errors
/// When the sizes disagree or the file cannot be written.
pub fn write_gray(path: &Path, width: u32, height: u32, pixels: &[u8]) -> anyhow::Result<()> {
    anyhow::ensure!(
        pixels.len() == (width * height) as usize,
        "{}: {} bytes for a {width}x{height} image",
        path.display(),
        pixels.len()
    );
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.write_header()?.write_image_data(pixels)?;
    Ok(())
}

/// |a - b| per pixel, stretched so the largest difference is white.
pub fn abs_diff(a: &[u8], b: &[u8]) -> Vec<u8> {
    let diff: Vec<u8> = a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)).collect();
    let max = diff.iter().copied().max().unwrap_or(0).max(1) as u32;
    diff.iter().map(|d| (*d as u32 * 255 / max) as u8).collect()
}

/// Sum of squared differences, normalised per pixel.
pub fn ssd(a: &[u8], b: &[u8]) -> f64 {
    let sum: u64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x.abs_diff(*y) as u64).pow(2))
        .sum();
    sum as f64 / a.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diff_and_ssd() {
        assert_eq!(abs_diff(&[10, 20, 30], &[10, 25, 20]), vec![0, 127, 255]);
        assert_eq!(ssd(&[10, 20], &[10, 24]), 8.0);
        assert_eq!(ssd(&[1, 2, 3], &[1, 2, 3]), 0.0);
    }
}
