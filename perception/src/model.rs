//! Multimodal DEFINET: load, check against the contract, run per frame, on either runtime.
//!
//! A model folder holds `encoder.onnx` (image -> pooled features), `head.onnx` (pooled current and
//! target features, poses, forces -> r* - r of both arms) and optionally `full.onnx` (the single graph,
//! for comparison). Each file carries the [`ModelSpec`] in its metadata. Because global average pooling
//! is linear, the target's features are computed once ([`Definet::set_target`]) and each frame costs one
//! encoder run and one head run ([`Definet::infer`]).
//!
//! The graphs run on tract (the default) or onnxruntime ([`crate::runtime`]); either keeps its
//! input tensors between runs and the frame is preprocessed straight into the encoder's input,
//! so a frame allocates only what the runtime allocates inside a run.

use std::path::{Path, PathBuf};

use crate::preprocess::{Frame, FrameSizeError, Preprocessor};
use crate::runtime::{Graph, GraphOptions, Runtime, Signature, spec_json};
use crate::spec::{ModelSpec, SPEC_KEY};

/// Files of a model folder, in the order they are hashed into the model id.
pub const ENCODER_FILE: &str = "encoder.onnx";
pub const HEAD_FILE: &str = "head.onnx";
pub const FULL_FILE: &str = "full.onnx";

/// Why a model could not be loaded or a frame not be run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    #[error("{file}: cannot read or parse the ONNX file: {source}")]
    Load {
        file: PathBuf,
        #[source]
        source: anyhow::Error,
    },
    #[error("{file}: metadata_props has no `{SPEC_KEY}`: re-export it with training/definet.py")]
    MissingSpec { file: PathBuf },
    #[error("{file}: metadata `{SPEC_KEY}`: {message}")]
    BadSpec { file: PathBuf, message: String },
    #[error(
        "{file}: its `{SPEC_KEY}` differs from {other}'s: the files come from different exports"
    )]
    SpecMismatch { file: PathBuf, other: PathBuf },
    #[error(transparent)]
    Shape(Box<ShapeMismatch>),
    #[error(transparent)]
    Names(Box<NameMismatch>),
    #[error("{file}: {runtime} could not optimise or plan the graph: {source}")]
    Plan {
        runtime: Runtime,
        file: PathBuf,
        #[source]
        source: anyhow::Error,
    },
    #[error(transparent)]
    FrameSize(#[from] FrameSizeError),
    #[error("no target captured: call set_target before infer")]
    NoTarget,
    #[error(
        "{dir}: the model takes the wrench at the target's capture (spec target_ft): set the target with set_target_with_forces"
    )]
    NeedsTargetForces { dir: PathBuf },
    #[error("the wrench at the target's capture is not finite: {forces:?} (N, N m, arm A then B)")]
    NonFiniteTargetForces { forces: [[f64; 6]; 2] },
    #[error("this model folder has no {FULL_FILE}")]
    NoFullGraph,
    #[error("{runtime} failed running {graph}: {source}")]
    Run {
        runtime: Runtime,
        graph: &'static str,
        #[source]
        source: anyhow::Error,
    },
    #[error("{runtime}: cannot use the library {library}: {message}")]
    Library {
        runtime: Runtime,
        library: PathBuf,
        message: String,
    },
    #[error(
        "this build has no {runtime} runtime: build perception with `--features {runtime}` (the shipped default is tract)"
    )]
    NotBuilt { runtime: Runtime },
}

/// An input or output of a graph whose shape or type differs from the contract.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{file}: {kind} `{name}`: expected shape {expected:?} ({dtype}), found {actual}; the model does not fit contract v{}",
    crate::spec::CONTRACT_VERSION
)]
pub struct ShapeMismatch {
    pub file: PathBuf,
    /// `"input"` or `"output"`.
    pub kind: &'static str,
    pub name: String,
    pub expected: Vec<usize>,
    pub dtype: &'static str,
    pub actual: String,
}

/// Graph inputs or outputs whose names or order differ from the contract.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}: {kind}s are {actual:?}, expected {expected:?} in this order")]
pub struct NameMismatch {
    pub file: PathBuf,
    pub kind: &'static str,
    pub expected: Vec<String>,
    pub actual: Vec<String>,
}

/// Why a correction is not valid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Invalid {
    /// A pose or force input was NaN or infinite; the model was not run.
    NonFiniteInput,
    /// The network produced a NaN or infinite value.
    NonFiniteOutput,
}

/// The result of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correction {
    /// r* - r per arm, `[dx_m, dy_m, dz_m, drx_rad, dry_rad, drz_rad]`; all zero when invalid.
    pub delta: [[f64; 6]; 2],
    /// The raw network output before denormalisation (for parity tests); zero when the model was not run.
    pub raw: [[f32; 6]; 2],
    /// `None` when the correction may be used.
    pub invalid: Option<Invalid>,
}

impl Correction {
    /// True when the correction may reach a controller.
    pub fn is_valid(&self) -> bool {
        self.invalid.is_none()
    }

    fn invalid(why: Invalid, raw: [[f32; 6]; 2]) -> Self {
        Self {
            delta: [[0.0; 6]; 2],
            raw,
            invalid: Some(why),
        }
    }
}

/// FNV-1a, 64 bit: the model id that [`ipc_types::PoseCorrection::model_id`] carries.
#[derive(Debug, Clone, Copy)]
pub struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Self {
        Self::new()
    }
}

impl Fnv {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;

    pub fn new() -> Self {
        Self(Self::OFFSET)
    }

    pub fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(Self::PRIME);
        }
    }

    pub fn finish(&self) -> u64 {
        self.0
    }

    /// FNV-1a of the concatenated contents of `files`.
    ///
    /// # Errors
    /// The I/O error of the first file that cannot be read.
    pub fn of_files<P: AsRef<Path>>(files: &[P]) -> std::io::Result<u64> {
        let mut h = Self::new();
        for f in files {
            h.write(&std::fs::read(f)?);
        }
        Ok(h.finish())
    }
}

/// How to load a model folder.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// Load `full.onnx` too when present (needed only for [`Definet::infer_full`]).
    pub full: bool,
    /// Threads of the network's runtime (1 = single-threaded; tract needs the `multithread`
    /// feature for more).
    pub threads: usize,
    /// Which runtime runs the graphs.
    pub runtime: Runtime,
    /// onnxruntime's shared library ([`crate::runtime::onnxruntime_library`] says where it is
    /// looked for when this is `None`).
    pub onnxruntime_library: Option<PathBuf>,
}

/// A loaded, checked, ready-to-run Multimodal DEFINET.
#[derive(Debug)]
pub struct Definet {
    spec: ModelSpec,
    dir: PathBuf,
    model_id: u64,
    pre: Preprocessor,
    /// Input 0: the image. Also where a target's image is preprocessed before its features are
    /// taken (every frame rewrites it).
    encoder: Graph,
    /// Inputs: the current features, the target's (written at [`Definet::set_target`]), poses,
    /// forces.
    head: Graph,
    /// Inputs: the current image, the target's, poses, forces.
    full: Option<Graph>,
    /// The wrench at the target's capture (N, N m), for a `target_ft` model.
    target_forces: [[f64; 6]; 2],
    has_target: bool,
    timing: InferTiming,
}

/// Where the last [`Definet::infer`] spent its time (wall clock).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InferTiming {
    /// The image reduced to the network's input and the state loaded, ns.
    pub preprocess_ns: u64,
    /// The encoder on the current image, the head and the output's checks, ns.
    pub network_ns: u64,
}

impl Definet {
    /// Loads `dir/encoder.onnx` and `dir/head.onnx` (and `full.onnx` with `options.full`) on
    /// `options.runtime`, checks each against the contract and its spec against the others',
    /// and plans them with concrete shapes.
    ///
    /// # Errors
    /// [`ModelError`] naming the file and the input or output that does not fit;
    /// [`ModelError::NotBuilt`] or [`ModelError::Library`] when the runtime cannot be had.
    pub fn load(dir: impl AsRef<Path>, options: &LoadOptions) -> Result<Self, ModelError> {
        let dir = dir.as_ref().to_path_buf();
        let graph_options = GraphOptions {
            runtime: options.runtime,
            threads: options.threads.max(1),
            library: options.onnxruntime_library.clone(),
        };
        let enc_file = dir.join(ENCODER_FILE);
        let head_file = dir.join(HEAD_FILE);
        // The encoder's spec fixes every graph's signature; the others must carry the same.
        let spec = read_spec(&enc_file)?;
        check_same_spec(&head_file, &spec_json(&head_file)?, &enc_file, &spec)?;
        let encoder = Graph::load(
            &enc_file,
            "encoder",
            &Signature::of("encoder", &spec),
            &graph_options,
        )?;
        let head = Graph::load(
            &head_file,
            "head",
            &Signature::of("head", &spec),
            &graph_options,
        )?;
        let full_file = dir.join(FULL_FILE);
        let full = if options.full && full_file.exists() {
            check_same_spec(&full_file, &spec_json(&full_file)?, &enc_file, &spec)?;
            Some(Graph::load(
                &full_file,
                "full",
                &Signature::of("full", &spec),
                &graph_options,
            )?)
        } else {
            None
        };
        let model_id = Fnv::of_files(&[&enc_file, &head_file]).map_err(|e| ModelError::Load {
            file: dir.clone(),
            source: e.into(),
        })?;
        let pre = Preprocessor::new(&spec.preprocess, &spec.image, spec.roi_mask());
        Ok(Self {
            encoder,
            head,
            full,
            target_forces: [[0.0; 6]; 2],
            has_target: false,
            timing: InferTiming::default(),
            pre,
            spec,
            dir,
            model_id,
        })
    }

    /// The contract the model was exported with.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// The folder it was loaded from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The runtime that runs it.
    pub fn runtime(&self) -> Runtime {
        self.encoder.runtime()
    }

    /// FNV-1a of `encoder.onnx` followed by `head.onnx`: for [`ipc_types::PoseCorrection::model_id`].
    pub fn model_id(&self) -> u64 {
        self.model_id
    }

    /// Whether [`Self::set_target`] has succeeded.
    pub fn has_target(&self) -> bool {
        self.has_target
    }

    /// Whether `full.onnx` was loaded.
    pub fn has_full(&self) -> bool {
        self.full.is_some()
    }

    /// Whether the model takes the wrench at the target's capture ([`Self::set_target_with_forces`]).
    pub fn needs_target_forces(&self) -> bool {
        self.spec.target_ft
    }

    /// [`Self::set_target`] for a model that also takes the wrench at the target's capture
    /// (`forces`, N and N m, as [`Self::infer`] takes the current one); for any other model the
    /// wrench is ignored.
    ///
    /// # Errors
    /// As [`Self::set_target`]; a non-finite wrench (for a model that takes it) is refused as
    /// [`ModelError::NonFiniteTargetForces`] and leaves the previous target in place.
    pub fn set_target_with_forces(
        &mut self,
        frame: &Frame<'_>,
        forces: &[[f64; 6]; 2],
    ) -> Result<(), ModelError> {
        if self.spec.target_ft && forces.iter().flatten().any(|v| !v.is_finite()) {
            return Err(ModelError::NonFiniteTargetForces { forces: *forces });
        }
        self.set_target_image(frame)?;
        self.target_forces = *forces;
        Ok(())
    }

    /// Makes `frame` the servo target: runs the encoder on it once and caches its pooled features.
    /// A failed call leaves the previous target in place.
    ///
    /// # Errors
    /// [`ModelError::FrameSize`] for a frame of the wrong size (not fed), or a runtime failure;
    /// [`ModelError::NeedsTargetForces`] for a model that takes the target's wrench too.
    pub fn set_target(&mut self, frame: &Frame<'_>) -> Result<(), ModelError> {
        if self.spec.target_ft {
            return Err(ModelError::NeedsTargetForces {
                dir: self.dir.clone(),
            });
        }
        self.set_target_image(frame)
    }

    /// The target's image goes through the encoder's input slot; only once its features are out
    /// are they (and, for `full.onnx`, the image) written where the target is kept, so a failure
    /// leaves the previous target.
    fn set_target_image(&mut self, frame: &Frame<'_>) -> Result<(), ModelError> {
        let pre = &mut self.pre;
        self.encoder.with_input(0, |s| pre.run(frame, s))?;
        let features = self.encoder.run()?;
        self.head.with_input(1, |d| d.copy_from_slice(features));
        if let Some(full) = self.full.as_mut() {
            let image = self.encoder.input(0);
            full.with_input(1, |d| d.copy_from_slice(image));
        }
        self.has_target = true;
        Ok(())
    }

    /// One frame: encoder on `current`, then the head with the cached target features.
    /// `poses` are each arm's current end-effector pose (m, rad), `forces` its wrench (N, N m); the
    /// forces are ignored by a model trained without them.
    ///
    /// A non-finite pose or force, or a non-finite network output, gives an invalid [`Correction`]
    /// (never a valid one).
    ///
    /// # Errors
    /// [`ModelError::NoTarget`] before [`Self::set_target`]; [`ModelError::FrameSize`] for a frame of the
    /// wrong size, which is not fed; a runtime failure.
    pub fn infer(
        &mut self,
        current: &Frame<'_>,
        poses: &[[f64; 6]; 2],
        forces: &[[f64; 6]; 2],
    ) -> Result<Correction, ModelError> {
        if !self.has_target {
            return Err(ModelError::NoTarget);
        }
        let t0 = std::time::Instant::now();
        let pre = &mut self.pre;
        self.encoder.with_input(0, |s| pre.run(current, s))?;
        if !write_state(
            &self.spec,
            &self.target_forces,
            &mut self.head,
            poses,
            forces,
        ) {
            return Ok(Correction::invalid(Invalid::NonFiniteInput, [[0.0; 6]; 2]));
        }
        let t1 = std::time::Instant::now();
        let features = self.encoder.run()?;
        self.head.with_input(0, |d| d.copy_from_slice(features));
        let result = finish(&self.spec, self.head.run()?);
        self.timing = InferTiming {
            preprocess_ns: (t1 - t0).as_nanos() as u64,
            network_ns: t1.elapsed().as_nanos() as u64,
        };
        Ok(result)
    }

    /// Where the last [`Self::infer`] spent its time.
    pub fn last_timing(&self) -> InferTiming {
        self.timing
    }

    /// Like [`Self::infer`] but through `full.onnx`: both branches run on every call (for comparison
    /// and benchmarks). Uses the image given to the last [`Self::set_target`].
    ///
    /// # Errors
    /// As [`Self::infer`], plus [`ModelError::NoFullGraph`] when `full.onnx` was not loaded.
    pub fn infer_full(
        &mut self,
        current: &Frame<'_>,
        poses: &[[f64; 6]; 2],
        forces: &[[f64; 6]; 2],
    ) -> Result<Correction, ModelError> {
        let Some(full) = self.full.as_mut() else {
            return Err(ModelError::NoFullGraph);
        };
        if !self.has_target {
            return Err(ModelError::NoTarget);
        }
        let pre = &mut self.pre;
        full.with_input(0, |s| pre.run(current, s))?;
        if !write_state(&self.spec, &self.target_forces, full, poses, forces) {
            return Ok(Correction::invalid(Invalid::NonFiniteInput, [[0.0; 6]; 2]));
        }
        Ok(finish(&self.spec, full.run()?))
    }
}

/// The spec in `file`'s metadata.
fn read_spec(file: &Path) -> Result<ModelSpec, ModelError> {
    let json = spec_json(file)?;
    ModelSpec::parse(&json).map_err(|message| ModelError::BadSpec {
        file: file.into(),
        message,
    })
}

/// Writes the normalised poses and forces into inputs 2 and 3 of `graph` (the head or the full
/// graph); false, writing nothing, when any is not finite.
fn write_state(
    spec: &ModelSpec,
    target_forces: &[[f64; 6]; 2],
    graph: &mut Graph,
    poses: &[[f64; 6]; 2],
    forces: &[[f64; 6]; 2],
) -> bool {
    if poses.iter().chain(forces).flatten().any(|v| !v.is_finite()) {
        return false;
    }
    let p = &spec.poses;
    graph.with_input(2, |dst| {
        for a in 0..2 {
            for k in 0..6 {
                let mut d = poses[a][k] - p.reference[a][k];
                if k >= 3 {
                    d = wrap_angle(d);
                }
                dst[a * 6 + k] = (d / p.std[a][k]) as f32;
            }
        }
    });
    if let Some(f) = &spec.forces {
        let (width, target) = if spec.target_ft {
            (12, Some(target_forces))
        } else {
            (6, None)
        };
        graph.with_input(3, |dst| {
            for a in 0..2 {
                for k in 0..6 {
                    dst[a * width + k] = ((forces[a][k] - f.mean[a][k]) / f.std[a][k]) as f32;
                    if let Some(t) = target {
                        dst[a * width + 6 + k] = ((t[a][k] - f.mean[a][k]) / f.std[a][k]) as f32;
                    }
                }
            }
        });
    }
    true
}

/// The network's output `y` (2 x 6, normalised) as a correction: denormalised, invalid when
/// anything is not finite.
fn finish(spec: &ModelSpec, y: &[f32]) -> Correction {
    let mut raw = [[0f32; 6]; 2];
    for a in 0..2 {
        raw[a].copy_from_slice(&y[a * 6..a * 6 + 6]);
    }
    if y.iter().any(|v| !v.is_finite()) {
        return Correction::invalid(Invalid::NonFiniteOutput, raw);
    }
    let o = &spec.output;
    let mut delta = [[0f64; 6]; 2];
    for a in 0..2 {
        for k in 0..6 {
            delta[a][k] = raw[a][k] as f64 * o.std[a][k] + o.mean[a][k];
        }
    }
    if delta.iter().flatten().any(|v| !v.is_finite()) {
        return Correction::invalid(Invalid::NonFiniteOutput, raw);
    }
    Correction {
        delta,
        raw,
        invalid: None,
    }
}

fn check_same_spec(
    file: &Path,
    json: &str,
    other: &Path,
    spec: &ModelSpec,
) -> Result<(), ModelError> {
    let s = ModelSpec::parse(json).map_err(|message| ModelError::BadSpec {
        file: file.into(),
        message,
    })?;
    if &s != spec {
        return Err(ModelError::SpecMismatch {
            file: file.into(),
            other: other.into(),
        });
    }
    Ok(())
}

/// Wraps an angle in radians to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    a - 2.0 * PI * ((a + PI) / (2.0 * PI)).floor()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv_matches_reference_vectors() {
        let mut h = Fnv::new();
        assert_eq!(h.finish(), 0xcbf2_9ce4_8422_2325);
        h.write(b"a");
        assert_eq!(h.finish(), 0xaf63_dc4c_8601_ec8c);
        let mut h = Fnv::new();
        h.write(b"foobar");
        assert_eq!(h.finish(), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn wrap_angle_range() {
        use std::f64::consts::PI;
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_angle(-0.1) + 0.1).abs() < 1e-12);
        assert!(wrap_angle(2.0 * PI).abs() < 1e-12);
    }
}
