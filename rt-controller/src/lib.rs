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
//! - [`ipc`]: the iceoryx2 endpoint.
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::expect_used))]

pub mod config;
pub mod history;
pub mod ipc;
pub mod kinematics;
pub mod laws;
