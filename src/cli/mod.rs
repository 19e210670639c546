pub mod bench_ipc;
