//! Multimodal DEFINET with tract-onnx: load, check against the contract, run per frame.
//!
//! A model folder holds `encoder.onnx` (image -> pooled features), `head.onnx` (pooled current and
//! target features, poses, forces -> r* - r of both arms) and optionally `full.onnx` (the single graph,
//! for comparison). Each file carries the [`ModelSpec`] in its metadata. Because global average pooling
//! is linear, the target's features are computed once ([`Definet::set_target`]) and each frame costs one
//! encoder run and one head run ([`Definet::infer`]).
//!
//! Shapes are pinned with `set_input_fact` before `into_optimized`; the spawned states and the input
//! tensors are kept and reused, so a frame allocates only what tract allocates inside a run.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::plan::SimplePlan;
use tract_onnx::tract_hir::infer::{Factoid, InferenceFact};

use crate::preprocess::{Frame, FrameSizeError, Preprocessor};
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
    #[error("{file}: tract could not optimise or plan the graph: {source}")]
    Plan {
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
    #[error("tract failed running {graph}: {source}")]
    Run {
        graph: &'static str,
        #[source]
        source: anyhow::Error,
    },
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

type Plan = TypedSimplePlan;
type State = TypedSimpleState;

/// One graph: its plan and a reused state.
#[derive(Debug)]
struct Graph {
    state: State,
    name: &'static str,
}

impl Graph {
    fn run(&mut self, inputs: TVec<TValue>) -> Result<TVec<TValue>, ModelError> {
        self.state.run(inputs).map_err(|source| ModelError::Run {
            graph: self.name,
            source,
        })
    }
}

/// The expected signature of a graph: input and output names and shapes.
struct Signature {
    inputs: Vec<(&'static str, Vec<usize>)>,
    output: (&'static str, Vec<usize>),
}

fn signature(role: &str, spec: &ModelSpec) -> Signature {
    let img = spec.image.shape.to_vec();
    let feat = vec![1, spec.feature_dim];
    let arms = vec![1, 2, 6];
    let mut inputs = match role {
        "encoder" => {
            return Signature {
                inputs: vec![("image", img)],
                output: ("features", feat),
            };
        }
        "head" => vec![
            ("features_current", feat.clone()),
            ("features_target", feat),
            ("poses", arms.clone()),
        ],
        _ => vec![
            ("image_current", img.clone()),
            ("image_target", img),
            ("poses", arms.clone()),
        ],
    };
    if spec.uses_force_torque {
        inputs.push(("forces", vec![1, 2, if spec.target_ft { 12 } else { 6 }]));
    }
    Signature {
        inputs,
        output: ("delta", arms),
    }
}

fn load_onnx(file: &Path) -> Result<(InferenceModel, String), ModelError> {
    let model = tract_onnx::onnx()
        .model_for_path(file)
        .map_err(|source| ModelError::Load {
            file: file.into(),
            source,
        })?;
    let key = format!("onnx.metadata_props.{SPEC_KEY}");
    let json = model
        .properties
        .get(&key)
        .and_then(|t| {
            t.try_as_plain_ram()
                .ok()
                .and_then(|v| v.to_scalar::<String>().ok().cloned())
        })
        .ok_or_else(|| ModelError::MissingSpec { file: file.into() })?;
    Ok((model, json))
}

fn fact_string(f: &InferenceFact) -> String {
    match f.shape.as_concrete_finite() {
        Ok(Some(s)) => format!("{:?} ({:?})", s.as_slice(), f.datum_type),
        _ => format!("{f:?}"),
    }
}

/// Checks the declared inputs and output of `model` against `sig`, pins the input facts, optimises
/// and plans it.
fn prepare(
    file: &Path,
    mut model: InferenceModel,
    sig: &Signature,
    options: &RunOptions,
) -> Result<Arc<Plan>, ModelError> {
    let names = |outlets: &[OutletId], m: &InferenceModel| -> Vec<String> {
        outlets
            .iter()
            .map(|o| m.node(o.node).name.clone())
            .collect()
    };
    let in_outlets = model
        .input_outlets()
        .map_err(|e| plan_err(file, e))?
        .to_vec();
    let actual = names(&in_outlets, &model);
    let expected: Vec<String> = sig.inputs.iter().map(|(n, _)| n.to_string()).collect();
    if actual != expected {
        return Err(ModelError::Names(Box::new(NameMismatch {
            file: file.into(),
            kind: "input",
            expected,
            actual,
        })));
    }
    for (ix, (name, shape)) in sig.inputs.iter().enumerate() {
        let fact = model.input_fact(ix).map_err(|e| plan_err(file, e))?.clone();
        let concrete = fact.shape.as_concrete_finite().ok().flatten();
        let dt_ok = fact
            .datum_type
            .concretize()
            .is_none_or(|d| d == f32::datum_type());
        let shape_ok = match &concrete {
            Some(s) => s.as_slice() == shape.as_slice(),
            // A symbolic dimension is allowed as long as the rank fits: it is pinned below.
            None => fact
                .shape
                .rank()
                .concretize()
                .is_none_or(|r| r as usize == shape.len()),
        };
        if !shape_ok || !dt_ok {
            return Err(ModelError::Shape(Box::new(ShapeMismatch {
                file: file.into(),
                kind: "input",
                name: name.to_string(),
                expected: shape.clone(),
                dtype: "f32",
                actual: fact_string(&fact),
            })));
        }
        model
            .set_input_fact(ix, f32::fact(shape).into())
            .map_err(|e| plan_err(file, e))?;
    }
    let out_outlets = model
        .output_outlets()
        .map_err(|e| plan_err(file, e))?
        .to_vec();
    // ONNX output names are outlet labels in tract (the node carries the op's name).
    let out_names: Vec<String> = out_outlets
        .iter()
        .map(|o| {
            model
                .outlet_label(*o)
                .map(str::to_string)
                .unwrap_or_else(|| model.node(o.node).name.clone())
        })
        .collect();
    if out_names != [sig.output.0] {
        return Err(ModelError::Names(Box::new(NameMismatch {
            file: file.into(),
            kind: "output",
            expected: vec![sig.output.0.to_string()],
            actual: out_names,
        })));
    }
    let typed = model
        .into_typed()
        .and_then(|m| m.into_optimized())
        .map_err(|e| plan_err(file, e))?;
    let out = typed.output_fact(0).map_err(|e| plan_err(file, e))?;
    let out_shape = out.shape.as_concrete().map(|s| s.to_vec());
    if out_shape.as_deref() != Some(sig.output.1.as_slice()) || out.datum_type != f32::datum_type()
    {
        return Err(ModelError::Shape(Box::new(ShapeMismatch {
            file: file.into(),
            kind: "output",
            name: sig.output.0.to_string(),
            expected: sig.output.1.clone(),
            dtype: "f32",
            actual: format!("{out:?}"),
        })));
    }
    SimplePlan::new_with_options(typed, options).map_err(|e| plan_err(file, e))
}

fn plan_err(file: &Path, source: anyhow::Error) -> ModelError {
    ModelError::Plan {
        file: file.into(),
        source,
    }
}

/// How to load a model folder.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// Load `full.onnx` too when present (needed only for [`Definet::infer_full`]).
    pub full: bool,
    /// Threads for tract's matrix products (1 = single-threaded; more needs the `multithread` feature).
    pub threads: usize,
}

/// A loaded, checked, ready-to-run Multimodal DEFINET.
#[derive(Debug)]
pub struct Definet {
    spec: ModelSpec,
    dir: PathBuf,
    model_id: u64,
    pre: Preprocessor,
    encoder: Graph,
    head: Graph,
    full: Option<Graph>,
    image: Arc<Tensor>,
    image_target: Arc<Tensor>,
    feat_current: Arc<Tensor>,
    feat_target: Arc<Tensor>,
    poses: Arc<Tensor>,
    forces: Arc<Tensor>,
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

fn executor_options(threads: usize) -> RunOptions {
    #[cfg(feature = "multithread")]
    if threads > 1 {
        return RunOptions {
            executor: Some(tract_linalg::multithread::Executor::multithread(threads)),
            ..Default::default()
        };
    }
    let _ = threads;
    RunOptions::default()
}

/// Writes into a reused input tensor. tract drops its references at the end of each run, so this
/// does not copy; `make_mut` only copies if a caller still holds a clone.
fn with_slot<R>(t: &mut Arc<Tensor>, f: impl FnOnce(&mut [f32]) -> R) -> R {
    let mut view = Arc::make_mut(t)
        .try_as_plain_ram_mut()
        .expect("input tensors are plain f32 by construction");
    f(view
        .as_slice_mut::<f32>()
        .expect("input tensors are plain f32 by construction"))
}

fn f32s<'a>(v: &'a TValue, graph: &'static str) -> Result<&'a [f32], ModelError> {
    v.try_as_plain_ram()
        .and_then(|p| p.as_slice::<f32>())
        .map_err(|source| ModelError::Run { graph, source })
}

impl Definet {
    /// Loads `dir/encoder.onnx` and `dir/head.onnx` (and `full.onnx` with `options.full`), checks
    /// each against the contract and its spec against the others', and plans them with concrete shapes.
    ///
    /// # Errors
    /// [`ModelError`] naming the file and the input or output that does not fit.
    pub fn load(dir: impl AsRef<Path>, options: &LoadOptions) -> Result<Self, ModelError> {
        let dir = dir.as_ref().to_path_buf();
        let run_options = executor_options(options.threads.max(1));
        let enc_file = dir.join(ENCODER_FILE);
        let head_file = dir.join(HEAD_FILE);
        let (enc_model, enc_json) = load_onnx(&enc_file)?;
        let spec = ModelSpec::parse(&enc_json).map_err(|message| ModelError::BadSpec {
            file: enc_file.clone(),
            message,
        })?;
        let (head_model, head_json) = load_onnx(&head_file)?;
        check_same_spec(&head_file, &head_json, &enc_file, &spec)?;
        let encoder = prepare(
            &enc_file,
            enc_model,
            &signature("encoder", &spec),
            &run_options,
        )?;
        let head = prepare(
            &head_file,
            head_model,
            &signature("head", &spec),
            &run_options,
        )?;
        let full_file = dir.join(FULL_FILE);
        let full = if options.full && full_file.exists() {
            let (m, json) = load_onnx(&full_file)?;
            check_same_spec(&full_file, &json, &enc_file, &spec)?;
            Some(prepare(
                &full_file,
                m,
                &signature("full", &spec),
                &run_options,
            )?)
        } else {
            None
        };
        let model_id = Fnv::of_files(&[&enc_file, &head_file]).map_err(|e| ModelError::Load {
            file: dir.clone(),
            source: e.into(),
        })?;
        let spawn = |p: &Arc<Plan>, name: &'static str, file: &Path| -> Result<Graph, ModelError> {
            Ok(Graph {
                state: p.spawn().map_err(|e| plan_err(file, e))?,
                name,
            })
        };
        let img_shape = spec.image.shape;
        let pre = Preprocessor::new(&spec.preprocess, &spec.image, spec.roi_mask());
        Ok(Self {
            encoder: spawn(&encoder, "encoder", &enc_file)?,
            head: spawn(&head, "head", &head_file)?,
            full: full
                .as_ref()
                .map(|p| spawn(p, "full", &full_file))
                .transpose()?,
            image: Arc::new(Tensor::zero::<f32>(&img_shape).map_err(|e| plan_err(&dir, e))?),
            image_target: Arc::new(Tensor::zero::<f32>(&img_shape).map_err(|e| plan_err(&dir, e))?),
            feat_current: Arc::new(
                Tensor::zero::<f32>(&[1, spec.feature_dim]).map_err(|e| plan_err(&dir, e))?,
            ),
            feat_target: Arc::new(
                Tensor::zero::<f32>(&[1, spec.feature_dim]).map_err(|e| plan_err(&dir, e))?,
            ),
            poses: Arc::new(Tensor::zero::<f32>(&[1, 2, 6]).map_err(|e| plan_err(&dir, e))?),
            forces: Arc::new(
                Tensor::zero::<f32>(&[1, 2, if spec.target_ft { 12 } else { 6 }])
                    .map_err(|e| plan_err(&dir, e))?,
            ),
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

    /// Preprocesses `frame` (camera size or model size) into the reused image tensor.
    fn load_image(
        pre: &mut Preprocessor,
        dst: &mut Arc<Tensor>,
        frame: &Frame<'_>,
    ) -> Result<(), ModelError> {
        with_slot(dst, |s| pre.run(frame, s))?;
        Ok(())
    }

    fn encode(&mut self, target: bool) -> Result<(), ModelError> {
        let input = if target {
            &self.image_target
        } else {
            &self.image
        };
        let out = self.encoder.run(tvec![TValue::from_const(input.clone())])?;
        let f = f32s(&out[0], "encoder")?;
        let dst = if target {
            &mut self.feat_target
        } else {
            &mut self.feat_current
        };
        with_slot(dst, |d| d.copy_from_slice(f));
        Ok(())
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
    /// [`ModelError::FrameSize`] for a frame of the wrong size (not fed), or a tract failure;
    /// [`ModelError::NeedsTargetForces`] for a model that takes the target's wrench too.
    pub fn set_target(&mut self, frame: &Frame<'_>) -> Result<(), ModelError> {
        if self.spec.target_ft {
            return Err(ModelError::NeedsTargetForces {
                dir: self.dir.clone(),
            });
        }
        self.set_target_image(frame)
    }

    fn set_target_image(&mut self, frame: &Frame<'_>) -> Result<(), ModelError> {
        let saved = self.image_target.clone();
        if let Err(e) = Self::load_image(&mut self.pre, &mut self.image_target, frame) {
            self.image_target = saved;
            return Err(e);
        }
        let saved_feat = self.feat_target.clone();
        match self.encode(true) {
            Ok(()) => {
                self.has_target = true;
                Ok(())
            }
            Err(e) => {
                self.feat_target = saved_feat;
                self.image_target = saved;
                Err(e)
            }
        }
    }

    /// Writes normalised poses and forces; false when any is not finite.
    fn load_state(&mut self, poses: &[[f64; 6]; 2], forces: &[[f64; 6]; 2]) -> bool {
        if poses.iter().chain(forces).flatten().any(|v| !v.is_finite()) {
            return false;
        }
        let p = &self.spec.poses;
        with_slot(&mut self.poses, |dst| {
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
        if let Some(f) = &self.spec.forces {
            let (width, target) = if self.spec.target_ft {
                (12, Some(&self.target_forces))
            } else {
                (6, None)
            };
            with_slot(&mut self.forces, |dst| {
                for a in 0..2 {
                    for k in 0..6 {
                        dst[a * width + k] = ((forces[a][k] - f.mean[a][k]) / f.std[a][k]) as f32;
                        if let Some(t) = target {
                            dst[a * width + 6 + k] =
                                ((t[a][k] - f.mean[a][k]) / f.std[a][k]) as f32;
                        }
                    }
                }
            });
        }
        true
    }

    fn finish(&self, out: &TValue, graph: &'static str) -> Result<Correction, ModelError> {
        let y = f32s(out, graph)?;
        let mut raw = [[0f32; 6]; 2];
        for a in 0..2 {
            raw[a].copy_from_slice(&y[a * 6..a * 6 + 6]);
        }
        if y.iter().any(|v| !v.is_finite()) {
            return Ok(Correction::invalid(Invalid::NonFiniteOutput, raw));
        }
        let o = &self.spec.output;
        let mut delta = [[0f64; 6]; 2];
        for a in 0..2 {
            for k in 0..6 {
                delta[a][k] = raw[a][k] as f64 * o.std[a][k] + o.mean[a][k];
            }
        }
        if delta.iter().flatten().any(|v| !v.is_finite()) {
            return Ok(Correction::invalid(Invalid::NonFiniteOutput, raw));
        }
        Ok(Correction {
            delta,
            raw,
            invalid: None,
        })
    }

    fn head_inputs(&self, first: &Arc<Tensor>, second: &Arc<Tensor>) -> TVec<TValue> {
        let mut v: TVec<TValue> = tvec![
            TValue::from_const(first.clone()),
            TValue::from_const(second.clone()),
            TValue::from_const(self.poses.clone()),
        ];
        if self.spec.uses_force_torque {
            v.push(TValue::from_const(self.forces.clone()));
        }
        v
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
    /// wrong size, which is not fed; a tract failure.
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
        Self::load_image(&mut self.pre, &mut self.image, current)?;
        if !self.load_state(poses, forces) {
            return Ok(Correction::invalid(Invalid::NonFiniteInput, [[0.0; 6]; 2]));
        }
        let t1 = std::time::Instant::now();
        self.encode(false)?;
        let inputs = self.head_inputs(&self.feat_current, &self.feat_target);
        let out = self.head.run(inputs)?;
        let result = self.finish(&out[0], "head");
        self.timing = InferTiming {
            preprocess_ns: (t1 - t0).as_nanos() as u64,
            network_ns: t1.elapsed().as_nanos() as u64,
        };
        result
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
        if self.full.is_none() {
            return Err(ModelError::NoFullGraph);
        }
        if !self.has_target {
            return Err(ModelError::NoTarget);
        }
        Self::load_image(&mut self.pre, &mut self.image, current)?;
        if !self.load_state(poses, forces) {
            return Ok(Correction::invalid(Invalid::NonFiniteInput, [[0.0; 6]; 2]));
        }
        let inputs = self.head_inputs(&self.image, &self.image_target);
        let out = match self.full.as_mut() {
            Some(g) => g.run(inputs)?,
            None => return Err(ModelError::NoFullGraph),
        };
        self.finish(&out[0], "full")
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
