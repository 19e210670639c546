//! The simulated dual-arm fabric cell: arms, drives, force/torque sensors, cloth and camera.
//!
//! # The cell frame
//! Every simulated part shares one frame, the *cell frame*: origin on the table surface under
//! the centre of the flat cloth, x to the right and y away from the viewer as the camera sees
//! the table, z up. The table is the plane z = 0. Each arm's base frame is a fixed transform
//! in this frame; the controller only ever sees poses in its arm's base frame.

pub mod cloth;

/// Edge length of the square cloth, m.
pub const CLOTH_SIZE_M: f64 = 0.25;
/// Radius of each soft pressing pad, m.
pub const PAD_RADIUS_M: f64 = 0.02;
/// Centre of pad A (arm A's end-effector) in the cell frame at the reference pose, m.
pub const PAD_A_REF_CELL_M: [f64; 2] = [-0.09, 0.0];
/// Centre of pad B (arm B's end-effector) in the cell frame at the reference pose, m.
pub const PAD_B_REF_CELL_M: [f64; 2] = [0.09, 0.0];
