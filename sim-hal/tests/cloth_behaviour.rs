//! The cloth behaviours the sim-HAL issue asks for: flat when the pads return, wrinkles under
//! compression, tension under stretch, carried along by a common motion, and determinism.

use sim_hal::cloth::{Cloth, ClothParams, PadPose};
use sim_hal::{PAD_A_REF_CELL_M, PAD_B_REF_CELL_M};

const CONTROL_DT_S: f64 = 0.001;

/// Pads at the reference poses shifted by `(dx, dy, drz)` each.
fn pads(a: [f64; 3], b: [f64; 3]) -> [PadPose; 2] {
    [
        PadPose::pressing_at(
            [PAD_A_REF_CELL_M[0] + a[0], PAD_A_REF_CELL_M[1] + a[1]],
            a[2],
        ),
        PadPose::pressing_at(
            [PAD_B_REF_CELL_M[0] + b[0], PAD_B_REF_CELL_M[1] + b[1]],
            b[2],
        ),
    ]
}

fn hold(cloth: &mut Cloth, p: &[PadPose; 2], seconds: f64) {
    for _ in 0..(seconds / CONTROL_DT_S).round() as usize {
        cloth.step(CONTROL_DT_S, p);
    }
}

/// Moves the pads linearly from `from` to `to` over `seconds`, then holds them.
fn move_pads(
    cloth: &mut Cloth,
    from: [[f64; 3]; 2],
    to: [[f64; 3]; 2],
    seconds: f64,
    settle_s: f64,
) {
    let n = (seconds / CONTROL_DT_S).round() as usize;
    for k in 1..=n {
        let t = k as f64 / n as f64;
        let lerp =
            |i: usize| -> [f64; 3] { [0, 1, 2].map(|a| from[i][a] + t * (to[i][a] - from[i][a])) };
        cloth.step(CONTROL_DT_S, &pads(lerp(0), lerp(1)));
    }
    hold(cloth, &pads(to[0], to[1]), settle_s);
}

fn pressed_cloth(seed: u64) -> Cloth {
    let mut cloth = Cloth::new(ClothParams::default(), seed).expect("default params are valid");
    hold(&mut cloth, &pads([0.0; 3], [0.0; 3]), 0.2);
    cloth
}

/// Tension between the pads: the pull of the cloth on pad B along +x... seen as how hard the
/// cloth pulls the pads toward each other.
fn tension_n(cloth: &Cloth) -> f64 {
    0.5 * (cloth.pad_force_cell(0)[0] - cloth.pad_force_cell(1)[0])
}

#[test]
fn cloth_compression_raises_wrinkles_and_return_flattens() {
    let mut cloth = pressed_cloth(3);
    let flat = cloth.max_height_m();
    assert!(flat < 1e-3, "pressed flat cloth is {flat} m high");
    let zero = [[0.0; 3]; 2];
    let squeezed = [[0.005, 0.0, 0.0], [-0.005, 0.0, 0.0]];
    move_pads(&mut cloth, zero, squeezed, 0.5, 0.5);
    let wrinkle = cloth.max_height_m();
    eprintln!("compressed by 2 x 5 mm: max height {:.2} mm", wrinkle * 1e3);
    assert!(wrinkle > 0.003, "wrinkle only {wrinkle} m");
    move_pads(&mut cloth, squeezed, zero, 0.5, 1.0);
    let back = cloth.max_height_m();
    eprintln!("returned: max height {:.3} mm", back * 1e3);
    assert!(back < 0.001, "returned cloth still {back} m high");
}

#[test]
fn cloth_compression_of_one_pad_by_5mm_wrinkles() {
    let mut cloth = pressed_cloth(4);
    move_pads(
        &mut cloth,
        [[0.0; 3]; 2],
        [[0.005, 0.0, 0.0], [0.0; 3]],
        0.5,
        0.5,
    );
    let wrinkle = cloth.max_height_m();
    eprintln!(
        "pad A moved 5 mm toward B: max height {:.2} mm",
        wrinkle * 1e3
    );
    assert!(wrinkle > 0.003, "wrinkle only {wrinkle} m");
}

#[test]
fn cloth_stretch_raises_tension_monotonically() {
    let mut cloth = pressed_cloth(5);
    let mut last = tension_n(&cloth);
    eprintln!("stretch 0.0 mm: tension {last:.3} N");
    let mut at = 0.0;
    for step_mm in 1..=5 {
        let next = step_mm as f64 * 0.001;
        move_pads(
            &mut cloth,
            [[-at, 0.0, 0.0], [at, 0.0, 0.0]],
            [[-next, 0.0, 0.0], [next, 0.0, 0.0]],
            0.2,
            0.3,
        );
        at = next;
        let t = tension_n(&cloth);
        eprintln!(
            "stretch {:.1} mm per pad: tension {t:.3} N, forces A {:?} B {:?}",
            next * 1e3,
            cloth.pad_force_cell(0),
            cloth.pad_force_cell(1)
        );
        assert!(t > last, "tension fell from {last} to {t} N at {next} m");
        last = t;
    }
    assert!(last > 0.5, "5 mm stretch gives only {last} N");
}

#[test]
fn cloth_is_carried_by_a_common_pad_motion() {
    let mut cloth = pressed_cloth(6);
    let before = cloth.centroid_cell_m();
    let shift = [0.005, -0.004, 0.0];
    move_pads(&mut cloth, [[0.0; 3]; 2], [shift, shift], 0.5, 0.3);
    let after = cloth.centroid_cell_m();
    let moved = [after[0] - before[0], after[1] - before[1]];
    eprintln!("pads moved {shift:?}, cloth centroid moved {moved:?}");
    for a in 0..2 {
        assert!(
            (moved[a] - shift[a]).abs() < 0.001,
            "axis {a}: {moved:?} vs {shift:?}"
        );
    }
    assert!(cloth.max_height_m() < 0.001);
}

#[test]
fn cloth_same_seed_same_state() {
    let run = |seed| {
        let mut cloth = pressed_cloth(seed);
        move_pads(
            &mut cloth,
            [[0.0; 3]; 2],
            [[0.004, 0.002, 0.05], [-0.003, -0.001, -0.04]],
            0.3,
            0.1,
        );
        cloth
    };
    let (a, b) = (run(9), run(9));
    let bits = |c: &Cloth| -> Vec<u64> {
        c.positions_cell_m()
            .iter()
            .flat_map(|p| p.map(f64::to_bits))
            .collect()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(
        a.pad_force_cell(0).map(f64::to_bits),
        b.pad_force_cell(0).map(f64::to_bits)
    );
    assert_ne!(
        bits(&a),
        bits(&run(10)),
        "another seed should give another perturbation"
    );
}
