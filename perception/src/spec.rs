//! The model contract as it travels inside each ONNX file (`metadata_props` key [`SPEC_KEY`]).
//!
//! Training (`training/definet.py`) writes one JSON object into every exported graph: the input image
//! size and its normalisation, the pose reference and scales, the force/torque scales, the output
//! scales, the pooled feature width and how a camera frame becomes the model input. Perception reads it
//! here, so the two sides cannot disagree on units or normalisation.

use serde::Deserialize;

/// `metadata_props` key holding the JSON spec.
pub const SPEC_KEY: &str = "vservo.spec";
/// The contract version this crate implements.
pub const CONTRACT_VERSION: u32 = 1;

/// Normalisation of the image input: `x = (u8 / 255 - mean) / std`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ImageSpec {
    /// `[1, 1, height, width]`.
    pub shape: [usize; 4],
    pub mean: f64,
    pub std: f64,
}

/// Normalisation of the pose input: `x = wrap(pose - reference) / std` (angles wrapped to (-pi, pi]).
/// Units m and rad, rows arm A and arm B, components x, y, z, rx, ry, rz.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct PoseSpec {
    pub reference: [[f64; 6]; 2],
    pub std: [[f64; 6]; 2],
}

/// Normalisation of the force/torque input: `x = (wrench - mean) / std`. Units N and N m.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct AffineSpec {
    pub mean: [[f64; 6]; 2],
    pub std: [[f64; 6]; 2],
}

/// How a camera frame becomes the model input: crop, box downsampling, ROI mask.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct PreprocessSpec {
    pub source_width: usize,
    pub source_height: usize,
    /// `[x, y, width, height]` of the crop in source pixels.
    pub crop: [usize; 4],
    pub output_width: usize,
    pub output_height: usize,
    /// Value written where the ROI mask is 0.
    #[serde(default)]
    pub mask_fill: u8,
    /// Run lengths of the model-size ROI mask (row-major, starting with a run of zeros).
    #[serde(default)]
    pub roi_mask_rle: Option<Vec<usize>>,
}

/// The whole spec of a model folder.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ModelSpec {
    pub contract: u32,
    pub image: ImageSpec,
    pub poses: PoseSpec,
    /// Absent for the ablation trained without force/torque.
    #[serde(default)]
    pub forces: Option<AffineSpec>,
    /// Denormalisation of the output: `delta = y * std + mean`, units m and rad.
    pub output: AffineSpec,
    pub feature_dim: usize,
    pub uses_force_torque: bool,
    /// The head also takes the wrench at the target image's capture: `forces` is `[1, 2, 12]`, per
    /// arm the current wrench then the target's, both normalised with `forces`' statistics
    /// (`definet.py train --target-ft`). Absent: `[1, 2, 6]`, the current wrench only (the paper's).
    #[serde(default)]
    pub target_ft: bool,
    pub preprocess: PreprocessSpec,
}

impl ModelSpec {
    /// Parses and checks a spec; the error names the field and the accepted range.
    ///
    /// # Errors
    /// A message naming the offending field when the JSON does not parse or a value is out of range.
    pub fn parse(json: &str) -> Result<Self, String> {
        let s: ModelSpec =
            serde_json::from_str(json).map_err(|e| format!("does not parse: {e}"))?;
        s.check()?;
        Ok(s)
    }

    fn check(&self) -> Result<(), String> {
        if self.contract != CONTRACT_VERSION {
            return Err(format!(
                "contract is {}, this perception implements {CONTRACT_VERSION}",
                self.contract
            ));
        }
        let [n, c, h, w] = self.image.shape;
        if n != 1 || c != 1 || h == 0 || w == 0 {
            return Err(format!(
                "image.shape is {:?}, expected [1, 1, H, W] with H, W > 0",
                self.image.shape
            ));
        }
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} is {v}, expected a finite value > 0"))
            }
        };
        let finite = |name: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(format!("{name} is {v}, expected a finite value"))
            }
        };
        positive("image.std", self.image.std)?;
        finite("image.mean", self.image.mean)?;
        for a in 0..2 {
            for k in 0..6 {
                positive("poses.std", self.poses.std[a][k])?;
                finite("poses.reference", self.poses.reference[a][k])?;
                positive("output.std", self.output.std[a][k])?;
                finite("output.mean", self.output.mean[a][k])?;
                if let Some(f) = &self.forces {
                    positive("forces.std", f.std[a][k])?;
                    finite("forces.mean", f.mean[a][k])?;
                }
            }
        }
        if self.uses_force_torque != self.forces.is_some() {
            return Err(format!(
                "uses_force_torque is {} but forces normalisation is {}",
                self.uses_force_torque,
                if self.forces.is_some() {
                    "present"
                } else {
                    "absent"
                }
            ));
        }
        if self.target_ft && !self.uses_force_torque {
            return Err("target_ft is true but uses_force_torque is false, expected both".into());
        }
        if self.feature_dim == 0 {
            return Err("feature_dim is 0, expected > 0".into());
        }
        let p = &self.preprocess;
        if (p.output_height, p.output_width) != (h, w) {
            return Err(format!(
                "preprocess output is {}x{}, image.shape says {w}x{h}",
                p.output_width, p.output_height
            ));
        }
        let [cx, cy, cw, ch] = p.crop;
        if cw == 0 || ch == 0 || cx + cw > p.source_width || cy + ch > p.source_height {
            return Err(format!(
                "preprocess.crop {:?} does not fit the {}x{} source",
                p.crop, p.source_width, p.source_height
            ));
        }
        if let Some(rle) = &p.roi_mask_rle {
            let total: usize = rle.iter().sum();
            if total != h * w {
                return Err(format!(
                    "preprocess.roi_mask_rle covers {total} pixels, expected {} ({w}x{h})",
                    h * w
                ));
            }
        }
        Ok(())
    }

    /// The model-size ROI mask (1 = used), if the spec has one.
    pub fn roi_mask(&self) -> Option<Vec<u8>> {
        let rle = self.preprocess.roi_mask_rle.as_ref()?;
        let mut m = Vec::with_capacity(self.image.shape[2] * self.image.shape[3]);
        let mut v = 0u8;
        for &r in rle {
            m.extend(std::iter::repeat_n(v, r));
            v ^= 1;
        }
        Some(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn json(contract: u32, rle: &str) -> String {
        format!(
            r#"{{"contract": {contract}, "image": {{"shape": [1,1,4,4], "mean": 0.5, "std": 0.25}},
            "poses": {{"reference": [[0,0,0,0,0,0],[0,0,0,0,0,0]], "std": [[1,1,1,1,1,1],[1,1,1,1,1,1]]}},
            "output": {{"mean": [[0,0,0,0,0,0],[0,0,0,0,0,0]], "std": [[1,1,1,1,1,1],[1,1,1,1,1,1]]}},
            "feature_dim": 3, "uses_force_torque": false,
            "preprocess": {{"source_width": 8, "source_height": 8, "crop": [0,0,8,8],
              "output_width": 4, "output_height": 4 {rle}}}}}"#
        )
    }

    #[test]
    fn parses_and_expands_mask() {
        let s = ModelSpec::parse(&json(1, r#", "roi_mask_rle": [4, 8, 4]"#)).expect("valid spec");
        let m = s.roi_mask().expect("mask");
        assert_eq!(m.len(), 16);
        assert_eq!(&m[..4], &[0, 0, 0, 0]);
        assert_eq!(&m[4..12], &[1; 8]);
    }

    #[test]
    fn rejects_wrong_contract_and_mask_size() {
        assert!(
            ModelSpec::parse(&json(2, ""))
                .unwrap_err()
                .contains("contract")
        );
        let e = ModelSpec::parse(&json(1, r#", "roi_mask_rle": [4, 8]"#)).unwrap_err();
        assert!(e.contains("roi_mask_rle covers 12"), "{e}");
    }
}
