//! The network runtimes behind one graph interface.
//!
//! - [`Runtime::Tract`] (the default, pure Rust, always built): tract-onnx plans each graph with
//!   the contract's concrete shapes.
//! - [`Runtime::Onnxruntime`] (feature `onnxruntime`): Microsoft's onnxruntime through the `ort`
//!   crate, its shared library loaded at start-up from a file the user names (nothing is
//!   downloaded at build time). Where the library comes from: [`onnxruntime_library`].
//!
//! Both load the same files, check them against the same [`Signature`] (input and output names,
//! order, shapes, f32) and keep their input tensors between runs: the caller writes a frame's
//! inputs in place ([`Graph::with_input`]) and runs the graph ([`Graph::run`]); the output is
//! the graph's one f32 tensor. The model's checks, state and output handling above this layer
//! ([`crate::model::Definet`]) are the same for both, and so is the parity test against the
//! outputs recorded at export (`perception/tests/parity.rs`).

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::model::{ModelError, NameMismatch, ShapeMismatch};
use crate::spec::ModelSpec;

#[cfg(feature = "onnxruntime")]
pub(crate) mod onnxruntime;
pub mod tract;

/// Which runtime runs the network.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub enum Runtime {
    /// tract-onnx (pure Rust; the shipped default).
    #[default]
    Tract,
    /// onnxruntime's shared library through `ort` (feature `onnxruntime`).
    Onnxruntime,
}

impl Runtime {
    /// Both runtimes, in the order the benchmarks report them.
    pub const ALL: [Runtime; 2] = [Runtime::Tract, Runtime::Onnxruntime];

    /// The name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Runtime::Tract => "tract",
            Runtime::Onnxruntime => "onnxruntime",
        }
    }

    /// Whether this build can run it.
    pub fn is_built(self) -> bool {
        match self {
            Runtime::Tract => true,
            Runtime::Onnxruntime => cfg!(feature = "onnxruntime"),
        }
    }
}

impl fmt::Display for Runtime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Runtime {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "tract" => Ok(Runtime::Tract),
            "onnxruntime" | "ort" => Ok(Runtime::Onnxruntime),
            other => Err(format!(
                "unknown runtime `{other}`: expected `tract` or `onnxruntime`"
            )),
        }
    }
}

/// The environment variable that names onnxruntime's shared library (`libonnxruntime.so.1.x`).
pub const ONNXRUNTIME_ENV: &str = "VSERVO_ONNXRUNTIME";

/// Where onnxruntime's shared library is taken from, first match wins: `explicit` (the
/// `--onnxruntime-library` option), then [`ONNXRUNTIME_ENV`], then `ORT_DYLIB_PATH` (the `ort`
/// crate's own variable), then the wheel in the repository's `.venv` (the one
/// `training/train.sh` and `scripts/test.sh` install: `lib/python3.*/site-packages/onnxruntime/
/// capi/libonnxruntime.so.*`, in the working directory or the nearest folder above it that has
/// a `.venv`), then the system's `libonnxruntime.so` (the dynamic loader's search path).
pub fn onnxruntime_library(explicit: Option<&Path>) -> PathBuf {
    if let Some(p) = explicit {
        return p.to_path_buf();
    }
    for var in [ONNXRUNTIME_ENV, "ORT_DYLIB_PATH"] {
        if let Some(v) = std::env::var_os(var).filter(|v| !v.is_empty()) {
            return PathBuf::from(v);
        }
    }
    let cwd = std::env::current_dir().unwrap_or_default();
    cwd.ancestors()
        .map(|d| d.join(".venv"))
        .find(|v| v.is_dir())
        .and_then(|v| venv_library(&v))
        .unwrap_or_else(|| PathBuf::from("libonnxruntime.so"))
}

/// `libonnxruntime.so.*` of the onnxruntime wheel in the virtual environment `venv`.
pub fn venv_library(venv: &Path) -> Option<PathBuf> {
    let lib = std::fs::read_dir(venv.join("lib")).ok()?;
    let mut found: Vec<PathBuf> = lib
        .filter_map(|e| e.ok())
        .map(|e| e.path().join("site-packages/onnxruntime/capi"))
        .filter_map(|capi| std::fs::read_dir(capi).ok())
        .flatten()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("libonnxruntime.so"))
        })
        .collect();
    found.sort();
    found.pop()
}

/// The value of `key` in the `metadata_props` of the ONNX model `bytes` (a `ModelProto`,
/// field 14, each a `StringStringEntryProto` of key 1 and value 2), read from the protobuf
/// wire format without a runtime, so both runtimes take the contract from the same bytes.
///
/// # Errors
/// A message saying where the bytes stop being a protobuf message.
pub fn metadata_prop(bytes: &[u8], key: &str) -> Result<Option<String>, String> {
    let mut found = None;
    for field in Fields(bytes) {
        let (number, value) = field?;
        if number != 14 {
            continue;
        }
        let FieldValue::Bytes(entry) = value else {
            return Err("metadata_props is not a length-delimited entry".into());
        };
        let (mut k, mut v) = (None, None);
        for f in Fields(entry) {
            match f? {
                (1, FieldValue::Bytes(b)) => k = Some(b),
                (2, FieldValue::Bytes(b)) => v = Some(b),
                _ => {}
            }
        }
        if k == Some(key.as_bytes()) {
            let v = v.unwrap_or_default();
            let text = std::str::from_utf8(v)
                .map_err(|e| format!("metadata_props `{key}` is not UTF-8: {e}"))?;
            // The last entry of a repeated key wins, as protobuf's map semantics have it.
            found = Some(text.to_string());
        }
    }
    Ok(found)
}

/// The contract's JSON in `file`'s metadata.
pub(crate) fn spec_json(file: &Path) -> Result<String, ModelError> {
    let bytes = std::fs::read(file).map_err(|e| ModelError::Load {
        file: file.into(),
        source: e.into(),
    })?;
    metadata_prop(&bytes, crate::spec::SPEC_KEY)
        .map_err(|m| ModelError::Load {
            file: file.into(),
            source: anyhow::anyhow!("not an ONNX model: {m}"),
        })?
        .ok_or_else(|| ModelError::MissingSpec { file: file.into() })
}

enum FieldValue<'a> {
    Varint,
    Fixed,
    Bytes(&'a [u8]),
}

/// The top-level fields of one protobuf message.
struct Fields<'a>(&'a [u8]);

fn varint(b: &mut &[u8]) -> Result<u64, String> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let (&byte, rest) = b.split_first().ok_or("a varint runs past the end")?;
        *b = rest;
        v |= u64::from(byte & 0x7f) << shift;
        if byte & 0x80 == 0 {
            return Ok(v);
        }
    }
    Err("a varint is longer than 10 bytes".into())
}

impl<'a> Iterator for Fields<'a> {
    type Item = Result<(u64, FieldValue<'a>), String>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.0.is_empty() {
            return None;
        }
        let mut b = self.0;
        let r = (|| {
            let tag = varint(&mut b)?;
            let value = match tag & 7 {
                0 => {
                    varint(&mut b)?;
                    FieldValue::Varint
                }
                1 | 5 => {
                    let n = if tag & 7 == 1 { 8 } else { 4 };
                    b = b.get(n..).ok_or("a fixed-size field runs past the end")?;
                    FieldValue::Fixed
                }
                2 => {
                    let n = usize::try_from(varint(&mut b)?).map_err(|_| "length overflows")?;
                    let v = b.get(..n).ok_or_else(|| {
                        format!("field {} declares {n} bytes, {} remain", tag >> 3, b.len())
                    })?;
                    b = &b[n..];
                    FieldValue::Bytes(v)
                }
                w => return Err(format!("field {} has wire type {w}", tag >> 3)),
            };
            Ok((tag >> 3, value))
        })();
        // After an error the rest is not read.
        self.0 = if r.is_ok() { b } else { &[] };
        Some(r)
    }
}

/// How to build a graph.
#[derive(Debug, Clone, Default)]
pub(crate) struct GraphOptions {
    pub runtime: Runtime,
    pub threads: usize,
    /// onnxruntime's library (see [`onnxruntime_library`]).
    #[cfg_attr(not(feature = "onnxruntime"), allow(dead_code))]
    pub library: Option<PathBuf>,
}

/// The expected signature of a graph: input and output names and shapes.
pub(crate) struct Signature {
    pub inputs: Vec<(&'static str, Vec<usize>)>,
    pub output: (&'static str, Vec<usize>),
}

impl Signature {
    /// The signature of `role` (`"encoder"`, `"head"` or `"full"`) under `spec`.
    pub fn of(role: &str, spec: &ModelSpec) -> Signature {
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

    /// The input names in order.
    pub fn input_names(&self) -> Vec<String> {
        self.inputs.iter().map(|(n, _)| n.to_string()).collect()
    }

    /// Refuses `actual` input names that are not the signature's, in order.
    pub fn check_input_names(&self, file: &Path, actual: Vec<String>) -> Result<(), ModelError> {
        let expected = self.input_names();
        if actual != expected {
            return Err(ModelError::Names(Box::new(NameMismatch {
                file: file.into(),
                kind: "input",
                expected,
                actual,
            })));
        }
        Ok(())
    }

    /// Refuses output names other than the signature's one output.
    pub fn check_output_names(&self, file: &Path, actual: Vec<String>) -> Result<(), ModelError> {
        if actual != [self.output.0] {
            return Err(ModelError::Names(Box::new(NameMismatch {
                file: file.into(),
                kind: "output",
                expected: vec![self.output.0.to_string()],
                actual,
            })));
        }
        Ok(())
    }
}

/// A shape or type refusal for input or output `name` (`kind`), `actual` as the runtime saw it.
pub(crate) fn shape_error(
    file: &Path,
    kind: &'static str,
    name: &str,
    expected: &[usize],
    actual: String,
) -> ModelError {
    ModelError::Shape(Box::new(ShapeMismatch {
        file: file.into(),
        kind,
        name: name.to_string(),
        expected: expected.to_vec(),
        dtype: "f32",
        actual,
    }))
}

/// One loaded, checked graph with its reused input tensors.
#[derive(Debug)]
pub(crate) enum Graph {
    Tract(tract::TractGraph),
    #[cfg(feature = "onnxruntime")]
    Onnxruntime(onnxruntime::OrtGraph),
}

impl Graph {
    /// Loads `file` and checks it against `sig`.
    pub fn load(
        file: &Path,
        name: &'static str,
        sig: &Signature,
        options: &GraphOptions,
    ) -> Result<Graph, ModelError> {
        match options.runtime {
            Runtime::Tract => {
                tract::TractGraph::load(file, name, sig, options.threads).map(Graph::Tract)
            }
            #[cfg(feature = "onnxruntime")]
            Runtime::Onnxruntime => {
                onnxruntime::OrtGraph::load(file, name, sig, options).map(Graph::Onnxruntime)
            }
            #[cfg(not(feature = "onnxruntime"))]
            Runtime::Onnxruntime => Err(ModelError::NotBuilt {
                runtime: Runtime::Onnxruntime,
            }),
        }
    }

    /// Which runtime runs it.
    pub fn runtime(&self) -> Runtime {
        match self {
            Graph::Tract(_) => Runtime::Tract,
            #[cfg(feature = "onnxruntime")]
            Graph::Onnxruntime(_) => Runtime::Onnxruntime,
        }
    }

    /// Writes input `ix` in place (its data, row-major, the signature's shape).
    pub fn with_input<R>(&mut self, ix: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
        match self {
            Graph::Tract(g) => g.with_input(ix, f),
            #[cfg(feature = "onnxruntime")]
            Graph::Onnxruntime(g) => g.with_input(ix, f),
        }
    }

    /// Input `ix` as last written.
    pub fn input(&self, ix: usize) -> &[f32] {
        match self {
            Graph::Tract(g) => g.input(ix),
            #[cfg(feature = "onnxruntime")]
            Graph::Onnxruntime(g) => g.input(ix),
        }
    }

    /// Runs the graph on its inputs; the output's data.
    pub fn run(&mut self) -> Result<&[f32], ModelError> {
        match self {
            Graph::Tract(g) => g.run(),
            #[cfg(feature = "onnxruntime")]
            Graph::Onnxruntime(g) => g.run(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runtime_names_round_trip() {
        for r in Runtime::ALL {
            assert_eq!(r.name().parse::<Runtime>(), Ok(r));
        }
        assert_eq!("ort".parse::<Runtime>(), Ok(Runtime::Onnxruntime));
        let e = "torch".parse::<Runtime>().unwrap_err();
        assert!(
            e.contains("`torch`") && e.contains("`tract` or `onnxruntime`"),
            "{e}"
        );
    }

    /// A protobuf field: `number`, wire type 2, `body`.
    fn field(number: u8, body: &[u8]) -> Vec<u8> {
        let mut v = vec![(number << 3) | 2, body.len() as u8];
        v.extend_from_slice(body);
        v
    }

    #[test]
    fn metadata_is_read_from_the_wire_format() {
        let mut model = vec![0x08, 0x07]; // ir_version 7
        model.extend(field(2, b"pytorch"));
        let entry = [field(1, b"other"), field(2, b"x")].concat();
        model.extend(field(14, &entry));
        let entry = [field(1, b"vservo.spec"), field(2, b"{\"contract\":1}")].concat();
        model.extend(field(14, &entry));
        model.extend([0x15, 1, 2, 3, 4]); // a fixed32 field
        assert_eq!(
            metadata_prop(&model, "vservo.spec"),
            Ok(Some("{\"contract\":1}".into()))
        );
        assert_eq!(metadata_prop(&model, "absent"), Ok(None));
        let cut = &model[..model.len() - 8];
        let e = metadata_prop(cut, "vservo.spec").unwrap_err();
        assert!(e.contains("declares") || e.contains("past the end"), "{e}");
        assert!(
            metadata_prop(&[0x0b], "k")
                .unwrap_err()
                .contains("wire type 3")
        );
    }

    #[test]
    fn the_shipped_model_carries_its_spec() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/definet-small");
        let json = spec_json(&dir.join("encoder.onnx")).expect("spec");
        ModelSpec::parse(&json).expect("a valid spec");
    }

    #[test]
    fn an_explicit_library_wins() {
        let p = Path::new("lib/libonnxruntime.so.1.99");
        assert_eq!(onnxruntime_library(Some(p)), p);
    }

    #[test]
    fn the_wheel_is_found_in_a_venv() {
        let dir = std::env::temp_dir().join(format!("vservo-venv-{}", std::process::id()));
        let capi = dir.join("lib/python3.11/site-packages/onnxruntime/capi");
        std::fs::create_dir_all(&capi).expect("mkdir");
        assert_eq!(venv_library(&dir), None);
        std::fs::write(capi.join("libonnxruntime.so.1.32.0"), b"").expect("write");
        std::fs::write(capi.join("libonnxruntime_providers_shared.so"), b"").expect("write");
        assert_eq!(
            venv_library(&dir),
            Some(capi.join("libonnxruntime.so.1.32.0"))
        );
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
