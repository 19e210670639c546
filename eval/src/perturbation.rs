//! The seeded perturbations an episode servos from, and what to do with one that slipped.

use hal::cell::ArmId;
use ipc_types::{MAX_ARMS, Pose};
use serde::Serialize;

/// Longest perturbation move, simulated seconds.
pub const PERTURB_S: f64 = 10.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scenario {
    /// Each arm displaced uniformly in +-4 mm, +-4 mm, +-4 deg.
    Random,
    /// The pads pushed toward each other along the line joining them: a wrinkle across it.
    VerticalWrinkle,
    /// Toward each other and sheared in opposite directions: a diagonal wrinkle.
    DiagonalWrinkle,
}

/// What an episode does when its perturbation move slipped the fabric under a pad beyond the
/// tolerance (the fabric-consistent pose of an arm over [`TOL_MM`](crate::criterion::TOL_MM) or [`TOL_DEG`](crate::criterion::TOL_DEG) from its
/// target when the servo would start).
///
/// Such a move is a different task from the one the benchmark poses: the fabric no longer
/// lies on the pads as it did when the target image was taken, so no pad pose gives both the
/// target image and the target pose, and a method that sees only the fabric (the paper's pads
/// are masked out of the image) cannot meet the pose criterion. The paper assumes that the
/// first wrinkle can be flattened by the pads ("it is assumed that the flattening of the fabric
/// part from the first given wrinkle is always controllable", section III-C), and an
/// experimenter whose manual perturbation tore the fabric off a pad would do it again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SlippedPerturbation {
    /// Start the episode again (same world seed) with the next draw of its perturbation stream,
    /// at most [`MAX_PERTURBATION_DRAWS`] draws; the report counts the episodes redrawn.
    Redraw,
    /// Servo from the slipped start anyway; the pose criterion cannot be met there by a method
    /// that restores the fabric (the protocol before this option, kept for comparison).
    Keep,
}

/// Draws of one episode's perturbation under [`SlippedPerturbation::Redraw`]; when all of them
/// slip, the episode servos from the last one (and counts in `slipped_in_perturbation`).
pub const MAX_PERTURBATION_DRAWS: u32 = 8;

/// Uniform in [-1, 1) from a SplitMix64 stream.
fn unit(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// The perturbation of each arm in the cell frame: (dx mm, dy mm, drz deg); the episode's first
/// draw ([`perturbation_draw`] 0).
pub fn perturbation(scenario: Scenario, seed: u64) -> [[f64; 3]; 2] {
    perturbation_draw(scenario, seed, 0)
}

/// Draw `draw` of the episode's seeded perturbation stream: draw 0 is [`perturbation`], each
/// later one the next values of the same stream.
pub fn perturbation_draw(scenario: Scenario, seed: u64, draw: u32) -> [[f64; 3]; 2] {
    let mut s = seed ^ 0x005e_ed0f_5e12;
    let mut next = || match scenario {
        Scenario::Random => {
            core::array::from_fn(|_| [4.0 * unit(&mut s), 4.0 * unit(&mut s), 4.0 * unit(&mut s)])
        }
        Scenario::VerticalWrinkle => {
            let push = 3.0 + unit(&mut s).abs();
            [[push, 0.0, 0.0], [-push, 0.0, 0.0]]
        }
        Scenario::DiagonalWrinkle => {
            let push = 3.0 + unit(&mut s).abs();
            let shear = 2.5 + unit(&mut s).abs();
            [[push, shear, 2.0], [-push, -shear, -2.0]]
        }
    };
    let mut moves = next();
    for _ in 0..draw {
        moves = next();
    }
    moves
}

/// The goals of a perturbation: `moves` are pad moves on the table (cell frame: dx mm, dy mm,
/// drz deg), taken into each arm's base frame through its mounting (the bases are yawed, their
/// z stays vertical, so rz carries over).
pub fn perturbed_goals(
    target: &[Pose; MAX_ARMS],
    moves: &[[f64; 3]; MAX_ARMS],
) -> [Pose; MAX_ARMS] {
    let mut goal = *target;
    for arm in ArmId::ALL {
        let [dx, dy, drz] = moves[arm.index()];
        let d: nalgebra::Vector3<f64> = sim_hal::base_in_cell(arm).rotation.inverse()
            * nalgebra::Vector3::new(dx * 1e-3, dy * 1e-3, 0.0);
        let g = &mut goal[arm.index()];
        g.pos_m[0] += d.x;
        g.pos_m[1] += d.y;
        g.rot_rad[2] += drz.to_radians();
    }
    goal
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perturbation_draws_continue_the_episodes_stream() {
        for scenario in [
            Scenario::Random,
            Scenario::VerticalWrinkle,
            Scenario::DiagonalWrinkle,
        ] {
            // Draw 0 is the episode's perturbation as it always was; later draws differ from it
            // and from each other, and are the same every time.
            assert_eq!(perturbation_draw(scenario, 7, 0), perturbation(scenario, 7));
            let draws: Vec<_> = (0..4).map(|d| perturbation_draw(scenario, 7, d)).collect();
            for (i, a) in draws.iter().enumerate() {
                assert_eq!(*a, perturbation_draw(scenario, 7, i as u32));
                for b in &draws[i + 1..] {
                    assert_ne!(a, b, "{scenario:?}");
                }
            }
        }
        // Inside the random scenario's box: 4 mm, 4 mm, 4 deg per arm.
        for d in 0..MAX_PERTURBATION_DRAWS {
            for arm in perturbation_draw(Scenario::Random, 1_000_084, d) {
                assert!(arm.iter().all(|v| v.abs() < 4.0), "{arm:?}");
            }
        }
    }
}
