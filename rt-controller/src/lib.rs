//! The vservo hard-loop controller.
//!
//! Each cycle: read the cell through `hal` -> kinematics -> newest pose correction -> servo law
//! -> safety pipeline -> write the cell -> publish state. The loop never waits on perception.
//!
//! # Modules
//! - [`config`]: the TOML configuration, validated entirely before anything is enabled.
//! - [`kinematics`]: pose error, axis selection, task-space box, damped least squares,
//!   condition-number scaling (FK and Jacobian come from `hal::kinematics`).
//! - [`history`]: the fixed-size pose ring for latency compensation.
//! - [`laws`]: CNN (paper eq. 2), PBVS (seed 002) and IBVS (seed 003) behind one trait.
//! - [`safety`]: the joint-space safety stages and the fault log.
//! - [`controller`]: the pure step `Controller::step` and the state machine.
//! - [`runner`]: the fixed-rate loop, clocks, real-time setup and the exit summary.
//! - [`ipc`]: the iceoryx2 endpoint.
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::expect_used))]
// Per-arm and per-joint loops index several fixed-size arrays in step; iterator zips of four
// arrays would hide the arithmetic.
#![allow(clippy::needless_range_loop)]

pub mod app;
pub mod config;
pub mod controller;
pub mod hal_io;
pub mod history;
pub mod ipc;
pub mod ipc_thread;
pub mod kinematics;
pub mod laws;
pub mod runner;
pub mod safety;

#[cfg(test)]
mod testkit;
#[cfg(test)]
mod tests;
