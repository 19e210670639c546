//! tract-onnx: each graph's input facts pinned to the contract's shapes before `into_optimized`,
//! one spawned state and the input tensors kept and reused, so a run allocates only what tract
//! allocates inside it.

use std::path::Path;
use std::sync::Arc;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::plan::SimplePlan;
use tract_onnx::tract_hir::infer::{Factoid, InferenceFact};

use super::{Runtime, Signature, shape_error};
use crate::model::ModelError;

type Plan = TypedSimplePlan;
type State = TypedSimpleState;

/// One planned graph.
#[derive(Debug)]
pub(crate) struct TractGraph {
    state: State,
    inputs: Vec<Arc<Tensor>>,
    outputs: TVec<TValue>,
    name: &'static str,
}

/// Reads `file`.
fn load_onnx(file: &Path) -> Result<InferenceModel, ModelError> {
    tract_onnx::onnx()
        .model_for_path(file)
        .map_err(|source| ModelError::Load {
            file: file.into(),
            source,
        })
}

fn fact_string(f: &InferenceFact) -> String {
    match f.shape.as_concrete_finite() {
        Ok(Some(s)) => format!("{:?} ({:?})", s.as_slice(), f.datum_type),
        _ => format!("{f:?}"),
    }
}

fn plan_err(file: &Path, source: anyhow::Error) -> ModelError {
    ModelError::Plan {
        runtime: Runtime::Tract,
        file: file.into(),
        source,
    }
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

/// Checks the declared inputs and output of `model` against `sig`, pins the input facts,
/// optimises and plans it.
fn prepare(
    file: &Path,
    mut model: InferenceModel,
    sig: &Signature,
    options: &RunOptions,
) -> Result<Arc<Plan>, ModelError> {
    let in_outlets = model
        .input_outlets()
        .map_err(|e| plan_err(file, e))?
        .to_vec();
    let actual = in_outlets
        .iter()
        .map(|o| model.node(o.node).name.clone())
        .collect();
    sig.check_input_names(file, actual)?;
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
            return Err(shape_error(file, "input", name, shape, fact_string(&fact)));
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
    let out_names = out_outlets
        .iter()
        .map(|o| {
            model
                .outlet_label(*o)
                .map(str::to_string)
                .unwrap_or_else(|| model.node(o.node).name.clone())
        })
        .collect();
    sig.check_output_names(file, out_names)?;
    let typed = model
        .into_typed()
        .and_then(|m| m.into_optimized())
        .map_err(|e| plan_err(file, e))?;
    let out = typed.output_fact(0).map_err(|e| plan_err(file, e))?;
    let out_shape = out.shape.as_concrete().map(|s| s.to_vec());
    if out_shape.as_deref() != Some(sig.output.1.as_slice()) || out.datum_type != f32::datum_type()
    {
        return Err(shape_error(
            file,
            "output",
            sig.output.0,
            &sig.output.1,
            format!("{out:?}"),
        ));
    }
    SimplePlan::new_with_options(typed, options).map_err(|e| plan_err(file, e))
}

impl TractGraph {
    pub(crate) fn load(
        file: &Path,
        name: &'static str,
        sig: &Signature,
        threads: usize,
    ) -> Result<Self, ModelError> {
        let model = load_onnx(file)?;
        let plan = prepare(file, model, sig, &executor_options(threads.max(1)))?;
        let inputs = sig
            .inputs
            .iter()
            .map(|(_, shape)| Tensor::zero::<f32>(shape).map(Arc::new))
            .collect::<TractResult<Vec<_>>>()
            .map_err(|e| plan_err(file, e))?;
        let state = plan.spawn().map_err(|e| plan_err(file, e))?;
        Ok(Self {
            state,
            inputs,
            outputs: tvec![],
            name,
        })
    }

    /// tract drops its references to the inputs at the end of each run, so this writes in
    /// place; `make_mut` would only copy if a caller still held a clone.
    pub(crate) fn with_input<R>(&mut self, ix: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
        let mut view = Arc::make_mut(&mut self.inputs[ix])
            .try_as_plain_ram_mut()
            .expect("input tensors are plain f32 by construction");
        f(view
            .as_slice_mut::<f32>()
            .expect("input tensors are plain f32 by construction"))
    }

    pub(crate) fn input(&self, ix: usize) -> &[f32] {
        self.inputs[ix]
            .try_as_plain_ram()
            .and_then(|v| v.as_slice::<f32>())
            .expect("input tensors are plain f32 by construction")
    }

    pub(crate) fn run(&mut self) -> Result<&[f32], ModelError> {
        let inputs = self
            .inputs
            .iter()
            .map(|t| TValue::from_const(t.clone()))
            .collect();
        // The previous outputs go first, so nothing of the last run is held during this one.
        self.outputs.clear();
        self.outputs = self.state.run(inputs).map_err(|source| ModelError::Run {
            runtime: Runtime::Tract,
            graph: self.name,
            source,
        })?;
        let graph = self.name;
        self.outputs[0]
            .try_as_plain_ram()
            .and_then(|p| p.as_slice::<f32>())
            .map_err(|source| ModelError::Run {
                runtime: Runtime::Tract,
                graph,
                source,
            })
    }
}

/// The time tract spends in one kind of operator of one graph.
#[derive(Debug, Clone, PartialEq)]
pub struct OpCost {
    /// `"encoder"` or `"head"`.
    pub graph: &'static str,
    /// The operator's name in tract's optimised plan (`Conv`, `OptMatMul`, `Max`...).
    pub op: String,
    /// Nodes of that operator in the plan.
    pub nodes: usize,
    /// Mean time per run, summed over those nodes, us.
    pub mean_us: f64,
}

/// tract's own per-node timing of the shipped per-frame graphs: `encoder.onnx` and `head.onnx`
/// of `dir`, loaded as perception loads them (`TractGraph::load`, single-threaded), run `iters` times on
/// zero inputs after `iters / 10 + 1` untimed runs, each node timed around tract's `eval` (the
/// way `tract --profile` does). Returns the operators by graph, the costliest first.
///
/// # Errors
/// [`ModelError`] as [`crate::model::Definet::load`] gives it.
pub fn profile(dir: &Path, iters: usize) -> Result<Vec<OpCost>, ModelError> {
    use std::collections::BTreeMap;
    use std::time::{Duration, Instant};
    use tract_onnx::tract_core::plan::eval;

    let enc_file = dir.join(crate::model::ENCODER_FILE);
    let spec = crate::spec::ModelSpec::parse(&super::spec_json(&enc_file)?).map_err(|message| {
        ModelError::BadSpec {
            file: enc_file.clone(),
            message,
        }
    })?;
    let mut out = Vec::new();
    for (graph, file) in [
        ("encoder", crate::model::ENCODER_FILE),
        ("head", crate::model::HEAD_FILE),
    ] {
        let mut g = TractGraph::load(&dir.join(file), graph, &Signature::of(graph, &spec), 1)?;
        let mut per_node: BTreeMap<usize, Duration> = BTreeMap::new();
        let warmup = iters / 10 + 1;
        for i in 0..warmup + iters {
            let values = g
                .inputs
                .iter()
                .map(|t| TValue::from_const(t.clone()))
                .collect();
            let timed = i >= warmup;
            g.state
                .run_plan_with_eval(values, |ctx, op_state, node, input| {
                    let t = Instant::now();
                    let r = eval(ctx, op_state, node, input);
                    if timed {
                        *per_node.entry(node.id).or_default() += t.elapsed();
                    }
                    r
                })
                .map_err(|source| ModelError::Run {
                    runtime: Runtime::Tract,
                    graph,
                    source,
                })?;
        }
        let model = g.state.model();
        let mut by_op: BTreeMap<String, (usize, Duration)> = BTreeMap::new();
        for (id, d) in per_node {
            let e = by_op
                .entry(model.node(id).op().name().to_string())
                .or_default();
            e.0 += 1;
            e.1 += d;
        }
        let mut ops: Vec<OpCost> = by_op
            .into_iter()
            .map(|(op, (nodes, d))| OpCost {
                graph,
                op,
                nodes,
                mean_us: d.as_secs_f64() * 1e6 / iters.max(1) as f64,
            })
            .collect();
        ops.sort_by(|a, b| b.mean_us.total_cmp(&a.mean_us));
        out.extend(ops);
    }
    Ok(out)
}
