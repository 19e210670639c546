//! The vservo perception process: Multimodal DEFINET inference on camera frames.
//!
//! - [`spec`]: the model contract that travels inside each ONNX file (units, normalisation, sizes).
//! - [`preprocess`]: camera frame -> model input (crop, box downsampling, ROI mask, normalisation),
//!   allocation-free per frame.
//! - [`model`]: the network runner. Loads `encoder.onnx`/`head.onnx` (and `full.onnx`), checks them
//!   against the contract at start-up, caches the target's pooled features and runs one encoder and one
//!   head per frame; a non-finite output is returned as invalid, a frame of the wrong size is rejected.
//! - [`runtime`]: the two runtimes behind one graph interface: tract-onnx (the default) and
//!   onnxruntime (feature `onnxruntime`); the contract read from each file's metadata.
//! - [`features`]: the IBVS point features, each end effector's disc centroid in the image.
//! - [`node`]: the perception core, sans I/O: robot states, frames and commands in; corrections,
//!   features and replies out. The `perception` process and the lockstep benchmark both run it.
//! - [`target_cache`]: the kept target, so a restarted perception servos to the same target.
//! - [`cli_infer`]: `perception infer`, one inference from PNG files, printed as JSON.
//! - `ipc`: the process's iceoryx2 side.
//!
//! # Features
//! - `multithread`: tract's multithreaded matrix products (`tract-linalg/multithread-mm`), used when
//!   [`model::LoadOptions::threads`] is above 1.
//! - `onnxruntime`: the second runtime, onnxruntime through the `ort` crate, its shared library
//!   loaded at start-up ([`runtime::onnxruntime_library`]); nothing is downloaded when building.
//!
//! # Example
//! ```no_run
//! use perception::model::{Definet, LoadOptions};
//! use perception::preprocess::Frame;
//! let mut net = Definet::load("models/definet-small", &LoadOptions::default())?;
//! let target = vec![0u8; 640 * 480];
//! net.set_target(&Frame::new(640, 480, &target))?;
//! let current = vec![0u8; 640 * 480];
//! let c = net.infer(&Frame::new(640, 480, &current), &[[0.0; 6]; 2], &[[0.0; 6]; 2])?;
//! if c.is_valid() {
//!     println!("arm A dx = {} m", c.delta[0][0]);
//! }
//! # Ok::<(), perception::model::ModelError>(())
//! ```

pub mod cli_infer;
pub mod features;
pub mod ipc;
pub mod model;
pub mod node;
pub mod preprocess;
pub mod runtime;
pub mod spec;
pub mod target_cache;

/// Whether this build has the `multithread` feature (tract runs on more than one thread).
pub const MULTITHREAD: bool = cfg!(feature = "multithread");

/// The onnxruntime library this process runs the network with and its build information, once
/// a model has been loaded on it (`None` before, or without the `onnxruntime` feature).
pub fn onnxruntime_loaded() -> Option<(std::path::PathBuf, String)> {
    #[cfg(feature = "onnxruntime")]
    return runtime::onnxruntime::loaded_library();
    #[cfg(not(feature = "onnxruntime"))]
    None
}
