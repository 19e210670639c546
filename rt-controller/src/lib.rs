//! The vservo hard-loop controller.
//!
//! Each cycle: read the cell through `hal` -> kinematics -> newest pose correction -> servo law
//! -> safety pipeline -> write the cell -> publish state. The loop never waits on perception.

pub mod ipc;
