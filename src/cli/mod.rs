/// The controller configuration the launcher's commands run on by default (the shipped
/// `config/sim.toml`, embedded).
pub const SHIPPED_CONFIG: &str = include_str!("../../config/sim.toml");
/// The shipped model folder, in this source tree.
pub const SHIPPED_MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/definet-small");

pub mod bench_infer;
pub mod bench_ipc;
pub mod bench_latency;
pub mod bench_loop;
pub mod bench_servo;
pub mod collect;
pub mod ctl;
pub mod demo;
pub mod ethercat;
pub mod operator;
pub mod procs;
pub mod robot;
