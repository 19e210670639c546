pub mod bench_ipc;
pub mod demo;
