//! onnxruntime through the `ort` crate, its shared library loaded at run time (`load-dynamic`):
//! nothing is downloaded or linked at build time, the user names the library (the wheel that
//! `pip install onnxruntime` brings holds one), see [`super::onnxruntime_library`].
//!
//! One process-wide environment, made with the first graph from the first library asked for; a
//! later graph that names another library is refused (one library per process). Each graph is
//! one session at full graph optimisation, sequential execution, `threads` intra-op threads
//! (no spinning: on a robot PC the other cores belong to the hard loop), its input tensors
//! allocated once and written in place, its one output copied into a kept buffer.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{Session, SessionInputValue};
use ort::value::{Tensor, TensorElementType, ValueType};

use super::{GraphOptions, Runtime, Signature, onnxruntime_library, shape_error};
use crate::model::ModelError;

/// The environment and the library it was made from, or why it could not be.
static ENVIRONMENT: OnceLock<Result<(Environment, PathBuf), String>> = OnceLock::new();

/// The process's environment from `library` (made on the first call).
fn environment(library: &Path) -> Result<&'static Environment, ModelError> {
    // Relative paths are the user's (the working directory), not the executable's folder,
    // which is where `ort` would look first.
    let library = std::fs::canonicalize(library).unwrap_or_else(|_| library.to_path_buf());
    let made = ENVIRONMENT.get_or_init(|| {
        ort::init_from(&library)
            .map_err(|e| e.to_string())?
            .with_name("vservo-perception")
            .build()
            .map(|env| (env, library.clone()))
            .map_err(|e| e.to_string())
    });
    match made {
        Ok((env, from)) if *from == library => Ok(env),
        Ok((_, from)) => Err(ModelError::Library {
            runtime: Runtime::Onnxruntime,
            library: library.clone(),
            message: format!(
                "this process already runs onnxruntime from {}: one library per process",
                from.display()
            ),
        }),
        Err(message) => Err(ModelError::Library {
            runtime: Runtime::Onnxruntime,
            library,
            message: format!(
                "{message}; name the library (libonnxruntime.so.1.x, e.g. from `pip install onnxruntime`) with --onnxruntime-library or {}",
                super::ONNXRUNTIME_ENV
            ),
        }),
    }
}

/// The library this process runs onnxruntime from and its build information, once a graph
/// has been loaded.
pub(crate) fn loaded_library() -> Option<(PathBuf, String)> {
    ENVIRONMENT
        .get()
        .and_then(|r| r.as_ref().ok())
        .map(|(_, path)| (path.clone(), ort::info().to_string()))
}

/// One onnxruntime session.
#[derive(Debug)]
pub(crate) struct OrtGraph {
    session: Session,
    inputs: Vec<Tensor<f32>>,
    output: Vec<f32>,
    name: &'static str,
}

fn load_err(file: &Path, e: impl std::fmt::Display) -> ModelError {
    ModelError::Load {
        file: file.into(),
        source: anyhow::anyhow!("onnxruntime: {e}"),
    }
}

/// `[1, 2, 6]`, with `-1` for a dynamic dimension, as the contract's mismatch message prints it.
fn type_string(t: &ValueType) -> String {
    match t {
        ValueType::Tensor { ty, shape, .. } => format!("{:?} ({ty:?})", &shape[..]),
        other => format!("{other:?}"),
    }
}

/// Whether a declared outlet fits `shape` as f32: each dimension equal or dynamic.
fn fits(t: &ValueType, shape: &[usize]) -> bool {
    match t {
        ValueType::Tensor { ty, shape: s, .. } => {
            *ty == TensorElementType::Float32
                && s.len() == shape.len()
                && s.iter().zip(shape).all(|(&d, &w)| d < 0 || d as usize == w)
        }
        _ => false,
    }
}

impl OrtGraph {
    pub(crate) fn load(
        file: &Path,
        name: &'static str,
        sig: &Signature,
        options: &GraphOptions,
    ) -> Result<Self, ModelError> {
        let env = environment(&onnxruntime_library(options.library.as_deref()))?;
        let build = || -> ort::Result<Session> {
            Session::builder(env)?
                .with_optimization_level(GraphOptimizationLevel::All)?
                .with_intra_threads(options.threads.max(1))?
                .with_inter_threads(1)?
                .with_parallel_execution(false)?
                .with_intra_op_spinning(false)?
                .commit_from_file(file)
        };
        let session = build().map_err(|e| load_err(file, e))?;
        sig.check_input_names(
            file,
            session
                .inputs()
                .iter()
                .map(|o| o.name().to_string())
                .collect(),
        )?;
        for (outlet, (name, shape)) in session.inputs().iter().zip(&sig.inputs) {
            if !fits(outlet.dtype(), shape) {
                return Err(shape_error(
                    file,
                    "input",
                    name,
                    shape,
                    type_string(outlet.dtype()),
                ));
            }
        }
        sig.check_output_names(
            file,
            session
                .outputs()
                .iter()
                .map(|o| o.name().to_string())
                .collect(),
        )?;
        let out = session.outputs()[0].dtype();
        if !fits(out, &sig.output.1) {
            return Err(shape_error(
                file,
                "output",
                sig.output.0,
                &sig.output.1,
                type_string(out),
            ));
        }
        let inputs = sig
            .inputs
            .iter()
            .map(|(_, shape)| {
                let n = shape.iter().product();
                let dims: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
                Tensor::from_array((dims, vec![0f32; n]))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| load_err(file, e))?;
        let mut graph = Self {
            session,
            inputs,
            output: Vec::with_capacity(sig.output.1.iter().product()),
            name,
        };
        // A dynamic output dimension is checked on a first run with the contract's shapes.
        let want: usize = sig.output.1.iter().product();
        let got = graph.run()?.len();
        if got != want {
            return Err(shape_error(
                file,
                "output",
                sig.output.0,
                &sig.output.1,
                format!("{got} values on a run with the contract's input shapes"),
            ));
        }
        Ok(graph)
    }

    pub(crate) fn with_input<R>(&mut self, ix: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
        f(self.inputs[ix].extract_tensor_mut().1)
    }

    pub(crate) fn input(&self, ix: usize) -> &[f32] {
        self.inputs[ix].extract_tensor().1
    }

    pub(crate) fn run(&mut self) -> Result<&[f32], ModelError> {
        let graph = self.name;
        let err = |e: ort::Error| ModelError::Run {
            runtime: Runtime::Onnxruntime,
            graph,
            source: anyhow::anyhow!("{e}"),
        };
        let values: Vec<SessionInputValue<'_>> =
            self.inputs.iter().map(SessionInputValue::from).collect();
        let out = self.session.run(values.as_slice()).map_err(err)?;
        let (_, y) = out[0].try_extract_tensor::<f32>().map_err(err)?;
        self.output.clear();
        self.output.extend_from_slice(y);
        Ok(&self.output)
    }
}
