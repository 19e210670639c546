//! The camera: deterministic frames, an ROI mask that always covers the end-effectors, a
//! checker visible on the flat cloth and displaced over a wrinkle.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_hal::camera::{Camera, CameraParams, TASK_HALF_WIDTH_M};
use sim_hal::cloth::{Cloth, ClothParams, PadPose};
use sim_hal::{PAD_A_REF_CELL_M, PAD_B_REF_CELL_M};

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

/// A pressed cloth, then both pads moved `inward_m` toward each other and settled.
fn cloth_squeezed(seed: u64, inward_m: f64) -> (Cloth, [PadPose; 2]) {
    let mut cloth = Cloth::new(ClothParams::default(), seed).expect("default params are valid");
    let rest = pads([0.0; 3], [0.0; 3]);
    for _ in 0..150 {
        cloth.step(0.001, &rest);
    }
    for k in 1..=800 {
        let d = inward_m * (k.min(400) as f64 / 400.0);
        cloth.step(0.001, &pads([d, 0.0, 0.0], [-d, 0.0, 0.0]));
    }
    (cloth, pads([inward_m, 0.0, 0.0], [-inward_m, 0.0, 0.0]))
}

#[test]
fn camera_same_seed_same_image() {
    let (cloth, p) = cloth_squeezed(2, 0.004);
    let mut a = Camera::new(CameraParams::default()).expect("params");
    let mut b = Camera::new(CameraParams::default()).expect("params");
    let mut img_a = vec![0u8; a.pixel_count()];
    let mut img_b = vec![1u8; b.pixel_count()];
    a.render(&cloth, &p, 17, &mut img_a);
    b.render(&cloth, &p, 17, &mut img_b);
    assert!(
        img_a == img_b,
        "same state and frame index gave different images"
    );
    // Rendering again with the same camera (reused buffers) changes nothing either.
    a.render(&cloth, &p, 17, &mut img_b);
    assert!(img_a == img_b);
    // Another frame index draws other noise.
    a.render(&cloth, &p, 18, &mut img_b);
    assert!(img_a != img_b);
}

#[test]
fn camera_roi_mask_covers_the_end_effectors_in_every_frame() {
    // Pads drawn as 0 and no noise: then every 0 pixel is a pad (the darkest table pixel is the
    // ambient light on the table, well above 0).
    let params = CameraParams {
        pad_level: 0.0,
        noise_std: 0.0,
        ..CameraParams::default()
    };
    let mut cam = Camera::new(params).expect("params");
    let mut cloth = Cloth::new(ClothParams::default(), 8).expect("params");
    let n = cam.pixel_count();
    let (mut img, mut mask, mut fixed) = (vec![0u8; n], vec![0u8; n], vec![0u8; n]);
    cam.roi_mask_task_space(&mut fixed);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut pad_pixels = 0usize;
    for frame in 0..40u64 {
        let mut draw = || {
            [
                rng.random_range(-TASK_HALF_WIDTH_M..=TASK_HALF_WIDTH_M),
                rng.random_range(-TASK_HALF_WIDTH_M..=TASK_HALF_WIDTH_M),
                rng.random_range(-0.087..=0.087),
            ]
        };
        let mut p = pads(draw(), draw());
        // Every fifth frame one pad is lifted (higher, so larger and displaced in the image).
        let lifted = frame % 5 == 4;
        if lifted {
            p[1].pressing = false;
            p[1].pos_cell_m[2] = 0.03;
        }
        for _ in 0..17 {
            cloth.step(0.001, &p);
        }
        cam.render(&cloth, &p, frame, &mut img);
        cam.roi_mask(&p, &mut mask);
        for i in 0..n {
            if img[i] == 0 {
                pad_pixels += 1;
                assert_eq!(mask[i], 0, "frame {frame}: pad pixel {i} not masked");
                if !lifted {
                    assert_eq!(
                        fixed[i], 0,
                        "frame {frame}: pad pixel {i} outside the fixed mask"
                    );
                }
            }
        }
    }
    // Two discs of about 40 px radius per frame.
    assert!(
        pad_pixels > 40 * 2 * 4000,
        "only {pad_pixels} pad pixels seen"
    );
    // The masks keep most of the image.
    let kept = fixed.iter().filter(|&&m| m == 255).count();
    assert!(
        kept > n * 3 / 4,
        "fixed mask keeps only {kept} of {n} pixels"
    );
}

/// Grey levels of the cloth's central region, away from the pads and the edges.
fn centre_region(cam: &Camera, img: &[u8]) -> Vec<u8> {
    let (u0, v0) = cam.project([-0.05, 0.10, 0.0]);
    let (u1, v1) = cam.project([0.05, -0.10, 0.0]);
    let w = cam.params().width_px;
    let mut out = Vec::new();
    for v in v0 as usize..v1 as usize {
        for u in u0 as usize..u1 as usize {
            out.push(img[v * w + u]);
        }
    }
    out
}

#[test]
fn camera_checker_is_visible_on_the_flat_cloth() {
    let (cloth, p) = cloth_squeezed(3, 0.0);
    let mut cam = Camera::new(CameraParams::default()).expect("params");
    let mut img = vec![0u8; cam.pixel_count()];
    cam.render(&cloth, &p, 0, &mut img);
    let region = centre_region(&cam, &img);
    let bright = region.iter().filter(|&&g| g > 150).count() as f64 / region.len() as f64;
    let dark = region.iter().filter(|&&g| g < 90).count() as f64 / region.len() as f64;
    eprintln!("flat cloth centre: {bright:.2} bright, {dark:.2} dark");
    assert!(
        bright > 0.35 && dark > 0.35,
        "not a checker: {bright} bright, {dark} dark"
    );
    // The squares have the right size: 12.5 mm is about 20 px at this scale; along a row the
    // parity flips about every 20 px.
    let w = cam.params().width_px;
    let (u0, v) = cam.project([-0.05, 0.03, 0.0]);
    let (u1, _) = cam.project([0.05, 0.03, 0.0]);
    let row: Vec<bool> = (u0 as usize..u1 as usize)
        .map(|u| img[v as usize * w + u] > 120)
        .collect();
    let flips = row.windows(2).filter(|p| p[0] != p[1]).count();
    let expected = 0.10 / 0.0125;
    assert!(
        (flips as f64 - expected).abs() <= 2.0,
        "{flips} flips over 10 cm, want about {expected}"
    );
}

#[test]
fn camera_checker_shifts_over_a_wrinkle() {
    let (flat, p_flat) = cloth_squeezed(5, 0.0);
    let (wrinkled, p_wr) = cloth_squeezed(5, 0.005);
    assert!(wrinkled.max_height_m() > 0.003, "no wrinkle to look at");
    let mut cam = Camera::new(CameraParams::default()).expect("params");
    let n = cam.pixel_count();
    let (mut a, mut b, mut c) = (vec![0u8; n], vec![0u8; n], vec![0u8; n]);
    cam.render(&flat, &p_flat, 0, &mut a);
    cam.render(&wrinkled, &p_wr, 0, &mut b);
    cam.render(&flat, &p_flat, 1, &mut c);
    let w = cam.params().width_px;
    // Compare where the wrinkle stands more than 3 mm high.
    let (mut changed, mut noise, mut count) = (0.0, 0.0, 0usize);
    for q in wrinkled.positions_cell_m() {
        if q[2] < 0.003 {
            continue;
        }
        let (u, v) = cam.project(*q);
        let i = v as usize * w + u as usize;
        changed += (f64::from(a[i]) - f64::from(b[i])).abs();
        noise += (f64::from(a[i]) - f64::from(c[i])).abs();
        count += 1;
    }
    let (changed, noise) = (changed / count as f64, noise / count as f64);
    eprintln!(
        "over {count} wrinkle points: mean |flat - wrinkled| {changed:.1}, noise alone {noise:.1}"
    );
    assert!(count > 5);
    assert!(
        changed > 10.0 * noise.max(1.0),
        "the pattern barely changed: {changed} vs noise {noise}"
    );
}

/// FNV-1a of `bytes`.
fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[test]
fn rendering_into_uninitialised_memory_gives_the_same_frame_bit_for_bit() {
    let (cloth, p) = cloth_squeezed(2, 0.004);
    let mut cam = Camera::new(CameraParams::default()).expect("params");
    let mut img = vec![0u8; cam.pixel_count()];
    cam.render(&cloth, &p, 17, &mut img);
    // The frame of this state and index as the renderer drew it before it could write into a
    // loaned sample (the digest of 7ea1cb6's `render`): the change moved no pixel.
    assert_eq!(fnv(&img), 0x1fc8_d1d8_714a_5ef1);
    let mut raw = vec![std::mem::MaybeUninit::<u8>::uninit(); cam.pixel_count() + 3];
    let written = cam.render_uninit(&cloth, &p, 17, &mut raw);
    assert_eq!(written.len(), cam.pixel_count());
    assert!(written == img.as_slice());
    // One pad: the other pad's disc is not drawn.
    let mut one = vec![0u8; cam.pixel_count()];
    cam.render(&cloth, &p[..1], 17, &mut one);
    assert!(one != img);
}
