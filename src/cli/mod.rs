pub mod bench_infer;
pub mod bench_ipc;
pub mod bench_servo;
pub mod collect;
pub mod ctl;
pub mod demo;
pub mod operator;
pub mod robot;
