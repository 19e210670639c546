pub mod bench_ipc;
pub mod collect;
pub mod demo;
