//! Arms described by URDF: the serial chain between two links, read at start-up, and its
//! fixed-size, allocation-free forward kinematics and geometric Jacobian for the hard loop.
//!
//! # Two stages
//! 1. Start-up: [`RobotDescription::from_urdf`] (or [`RobotDescription::from_file`]) reads the
//!    URDF text, walks the link tree from `base_link` to `tip_link`, folds fixed joints into
//!    their neighbours and appends an optional tool frame. The configuration may then narrow
//!    limits with [`RobotDescription::tighten`], never widen them. This stage allocates and
//!    returns a [`UrdfError`] naming the file, the joint or link, the value and what was
//!    expected.
//! 2. Hard loop: [`RobotDescription::chain`] builds a [`Chain<N>`], `Copy` and heap-free, whose
//!    [`Chain::fk`], [`Chain::pose`], [`Chain::jacobian`] and [`Chain::fk_and_jacobian`]
//!    allocate nothing, lock nothing and cannot panic. `N` is the joint count the caller's
//!    types are sized for (6 for this cell); building a chain of another count is an error, so
//!    the hard loop never checks lengths.
//!
//! # What a chain may hold
//! Revolute joints, and continuous joints whose position limits the caller gives
//! ([`LoadOptions::continuous_limits`]); fixed joints anywhere on the path; origins with any
//! `rpy` (URDF's fixed-axis roll-pitch-yaw, `R = Rz(yaw) * Ry(pitch) * Rx(roll)`); oblique
//! axes, normalised as KDL's parser does (a zero axis is refused); side branches off the path
//! (ignored, whatever their joint types); a base that is not the file's root (`world` above
//! it), or that hangs off the tip's branch through fixed joints (UR's `base` beside
//! `base_link`). At most [`MAX_JOINTS`] moving joints. Prismatic, planar, floating and mimic
//! joints on the path are refused.
//!
//! # Units and frames
//! Joint positions in rad, lengths in m, velocity limits in rad/s, efforts in N·m. The pose of
//! the tip (tool included) is in the base link's frame, or in the parent frame given by
//! [`Chain::with_mounting`]; [`Chain::pose`] uses the fixed-axis angles of
//! [`crate::kinematics`] (`R = Rz(rz) * Ry(ry) * Rx(rx)`). Jacobian rows 0..3 are the linear
//! velocity of the tip origin, rows 3..6 the angular velocity, both in that same frame.
//!
//! # The shipped arm
//! [`VS068_URDF`] is the cell's DENSO VS-068 (`hal/robots/vs068.urdf`), base link `base_link`,
//! tip link `flange`. Its wrist-to-flange length is DENSO's 0.080 m, where
//! [`crate::kinematics`] has 0.085 m: the two agree except for 5 mm along the flange's z axis.
//!
//! # Example
//! ```
//! use hal::robot::{LoadOptions, RobotDescription, VS068_URDF};
//! # fn main() -> Result<(), hal::robot::UrdfError> {
//! let mut arm = RobotDescription::from_urdf(
//!     VS068_URDF,
//!     "hal/robots/vs068.urdf",
//!     "base_link",
//!     "flange",
//!     &LoadOptions::default(),
//! )?;
//! // Configuration may narrow J1 to +-150 deg and 2 rad/s; widening would be an error.
//! arm.tighten("joint_1", -150f64.to_radians(), 150f64.to_radians(), Some(2.0))?;
//! let chain = arm.chain::<6>()?;
//! let q = [0.0, 0.5, 1.6, 0.0, 1.04, 0.0];
//! let (flange, j) = chain.fk_and_jacobian(&q);
//! assert!(flange.translation.vector.norm() < 1.2);
//! assert!(j.determinant().abs() > 1e-6);
//! assert!(arm.tighten("joint_2", -3.0, 0.0, None).is_err());
//! # Ok(())
//! # }
//! ```

pub mod chain;
pub mod urdf;

pub use chain::{Chain, JointLimit};
pub use urdf::{ContinuousLimit, JointKind, JointSpec, LoadOptions, RobotDescription, UrdfError};

/// Most moving joints a description accepts. A 7-DOF arm fits; a longer path is almost
/// always a wrong tip (through a gripper to a finger) rather than an arm, and the bound keeps
/// every chain a small fixed-size value.
pub const MAX_JOINTS: usize = 7;

/// The cell's DENSO VS-068 as URDF (`hal/robots/vs068.urdf`): base link `base_link`, tip link
/// `flange`, joints `joint_1` .. `joint_6`.
pub const VS068_URDF: &str = include_str!("../../robots/vs068.urdf");
