//! `perception infer`: one inference from PNG files, for checking a model outside the loop.
//!
//! ```text
//! perception infer --model models/definet-small --current cur.png --target tgt.png \
//!     --poses "-0.3202,0.37977,-0.89964,3.14159,0,-3.14159,0.2767,0.36406,-0.88809,3.14159,0,-3.14159" \
//!     --forces "0,0,-5,0,0,0,0,0,-5,0,0,0"
//! ```
//!
//! Images are 8-bit grayscale (colour is converted to luma), either camera size (cropped, resized and
//! masked as in the loop) or model size (masked only). Poses are arm A then arm B, `x, y, z` in m and
//! `rx, ry, rz` in rad; forces `fx, fy, fz` in N and `tx, ty, tz` in N m. Prints one JSON object with
//! the 12 outputs, arm A then arm B, in m and rad.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde_json::json;

use crate::model::{Definet, LoadOptions};
use crate::preprocess::Frame;

/// Arguments of `perception infer`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Model folder with encoder.onnx and head.onnx (and full.onnx for --full).
    #[arg(long)]
    pub model: PathBuf,
    /// Current image (PNG, camera or model size).
    #[arg(long)]
    pub current: PathBuf,
    /// Target image (PNG, camera or model size).
    #[arg(long)]
    pub target: PathBuf,
    /// 12 comma-separated numbers: arm A x,y,z [m], rx,ry,rz [rad], then arm B.
    #[arg(long, allow_hyphen_values = true)]
    pub poses: String,
    /// 12 comma-separated numbers: arm A fx,fy,fz [N], tx,ty,tz [N m], then arm B.
    #[arg(
        long,
        allow_hyphen_values = true,
        default_value = "0,0,0,0,0,0,0,0,0,0,0,0"
    )]
    pub forces: String,
    /// Run the single full graph instead of encoder + head.
    #[arg(long)]
    pub full: bool,
}

/// Parses 12 comma-separated numbers into two rows of six.
///
/// # Errors
/// Names the argument, the position and the text that is not a finite number, or the wrong count.
pub fn parse12(name: &str, s: &str) -> anyhow::Result<[[f64; 6]; 2]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 12 {
        bail!(
            "--{name}: expected 12 comma-separated numbers (arm A then arm B), got {}",
            parts.len()
        );
    }
    let mut out = [[0.0; 6]; 2];
    for (i, p) in parts.iter().enumerate() {
        let v: f64 = p
            .parse()
            .with_context(|| format!("--{name}: value {} is {p:?}, not a number", i + 1))?;
        out[i / 6][i % 6] = v;
    }
    Ok(out)
}

/// A decoded 8-bit grayscale image.
#[derive(Debug, Clone)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
}

/// Reads a PNG as 8-bit grayscale (RGB converted to luma, alpha dropped, 16 bit reduced to 8).
///
/// # Errors
/// When the file cannot be read or decoded.
pub fn read_png_gray(path: &Path) -> anyhow::Result<GrayImage> {
    let file =
        std::fs::File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec
        .read_info()
        .with_context(|| format!("{}: not a PNG", path.display()))?;
    let size = reader
        .output_buffer_size()
        .with_context(|| format!("{}: image too large", path.display()))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .with_context(|| format!("{}: cannot decode", path.display()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let ch = info.color_type.samples();
    let mut pixels = Vec::with_capacity(w * h);
    for y in 0..h {
        let row = &buf[y * info.line_size..y * info.line_size + w * ch];
        for px in row.chunks_exact(ch) {
            pixels.push(match ch {
                1 | 2 => px[0],
                _ => {
                    let l = 0.299 * px[0] as f64 + 0.587 * px[1] as f64 + 0.114 * px[2] as f64;
                    l.round().clamp(0.0, 255.0) as u8
                }
            });
        }
    }
    Ok(GrayImage {
        width: w,
        height: h,
        pixels,
    })
}

/// Runs one inference and returns the JSON that [`run`] prints.
///
/// # Errors
/// Bad arguments, a model that does not load or fit the contract, an image of the wrong size.
pub fn infer(args: &Args) -> anyhow::Result<serde_json::Value> {
    let poses = parse12("poses", &args.poses)?;
    let forces = parse12("forces", &args.forces)?;
    let mut net = Definet::load(
        &args.model,
        &LoadOptions {
            full: args.full,
            threads: 1,
            ..LoadOptions::default()
        },
    )?;
    let tgt = read_png_gray(&args.target)?;
    let cur = read_png_gray(&args.current)?;
    net.set_target(&Frame::new(tgt.width, tgt.height, &tgt.pixels))
        .with_context(|| format!("--target {}", args.target.display()))?;
    let frame = Frame::new(cur.width, cur.height, &cur.pixels);
    let c = if args.full {
        net.infer_full(&frame, &poses, &forces)
    } else {
        net.infer(&frame, &poses, &forces)
    }
    .with_context(|| format!("--current {}", args.current.display()))?;
    let flat: Vec<f64> = c.delta.iter().flatten().copied().collect();
    Ok(json!({
        "model": args.model.display().to_string(),
        "model_id": format!("{:#018x}", net.model_id()),
        "graph": if args.full { "full" } else { "encoder+head" },
        "valid": c.is_valid(),
        "invalid_reason": c.invalid.map(|r| format!("{r:?}")),
        "units": ["m", "m", "m", "rad", "rad", "rad"],
        "order": "arm A x, y, z, rx, ry, rz, then arm B: r* - r",
        "delta": flat,
        "arm_a": c.delta[0],
        "arm_b": c.delta[1],
    }))
}

/// `perception infer`: prints the 12 outputs as one JSON object on stdout.
///
/// # Errors
/// As [`infer`].
pub fn run(args: Args) -> anyhow::Result<()> {
    let v = infer(&args)?;
    println!("{}", serde_json::to_string_pretty(&v)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse12_counts_and_names() {
        let p = parse12("poses", "1,2,3,4,5,6,7,8,9,10,11,-12").expect("12 numbers");
        assert_eq!(p[1][5], -12.0);
        let e = parse12("forces", "1,2").unwrap_err().to_string();
        assert!(e.contains("--forces") && e.contains("got 2"), "{e}");
        let e = parse12("poses", "1,2,3,4,5,x,7,8,9,10,11,12")
            .unwrap_err()
            .to_string();
        assert!(e.contains("value 6"), "{e}");
    }
}
