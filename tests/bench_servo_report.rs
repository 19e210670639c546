//! What `vservo bench servo` reports beside the pose criterion: the fabric's slip under the pads,
//! the same criterion against the fabric-consistent pose, the final image's distance from the
//! target image, and the perturbation drawn again when its move slipped, checked on one episode.

mod common;

#[test]
fn the_oracle_sits_on_the_target_so_its_fabric_error_is_the_slip() {
    let dir = std::env::temp_dir().join(format!("vservo_report_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("r.json");
    // Episode seed 7 000 021 (random scenario): pad A is turned 3.7 deg on the way out, past the
    // torque its patch holds, and the patch slips about 1 deg. Kept, not drawn again.
    let v = common::bench_servo(
        &[
            "--episodes",
            "1",
            "--methods",
            "oracle",
            "--seed",
            "7",
            "--slipped-perturbation",
            "keep",
        ],
        &out,
    );
    std::fs::remove_dir_all(&dir).unwrap();
    let m = &v["methods"]["oracle"];
    let e = &m["episodes"][0];
    let f = |k: &str, i: usize| {
        e[k][i]
            .as_f64()
            .unwrap_or_else(|| panic!("{k}[{i}] in {e}"))
    };
    assert!(f("slip_shift_deg", 0) > 0.5, "no slip to check in {e}");
    // The slip happened in the perturbation move: it is there when the servo starts, and the
    // oracle's way back to the target does not change it.
    assert!(
        (f("start_slip_shift_deg", 0) - f("slip_shift_deg", 0)).abs() < 0.05,
        "{e}"
    );
    assert_eq!(m["slipped_in_perturbation"].as_u64(), Some(1), "{m}");
    assert_eq!(e["perturbation_draw"], 0, "{e}");
    assert_eq!(m["perturbations_redrawn"], 0, "{m}");
    // On the target pose, so the pose criterion is met; the fabric lies a slip away from where
    // the target image has it, so the fabric criterion is not.
    assert_eq!(e["converged"], true, "{e}");
    assert_eq!(e["fabric_converged"], false, "{e}");
    assert!(e["fabric_time_to_converge_s"].is_null(), "{e}");
    assert_eq!(m["success_rate"], 1.0, "{m}");
    assert_eq!(m["fabric_success_rate"], 0.0, "{m}");
    for arm in 0..2 {
        // The oracle ends on the target pose (micrometres), so the distance from there to the
        // fabric-consistent pose is the slip's shift of that pose.
        assert!(f("final_error_mm", arm) < 0.01, "{e}");
        let d_mm = (f("fabric_error_mm", arm) - f("slip_shift_mm", arm)).abs();
        let d_deg = (f("fabric_error_deg", arm) - f("slip_shift_deg", arm)).abs();
        assert!(d_mm < 0.01 && d_deg < 0.01, "arm {arm}: {e}");
    }
    // The final SSD is the mean of the curve's last 0.5 s (30 frames at 60 fps).
    let ssd: Vec<f64> = e["ssd"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let last = &ssd[ssd.len() - 30..];
    let mean = last.iter().sum::<f64>() / 30.0;
    let final_ssd = e["final_ssd"].as_f64().unwrap();
    assert!(
        (final_ssd - mean).abs() < 1e-9 * mean.max(1.0),
        "{final_ssd} vs {mean}"
    );
    assert!(
        final_ssd > 0.0 && final_ssd < ssd[0],
        "{final_ssd}, start {}",
        ssd[0]
    );
    // No oracle to compare the oracle with; the slip count and the rate over the rest agree.
    assert!(m["final_ssd_above_oracle"].is_null(), "{m}");
    let slipped = m["slipped_beyond_tolerance"].as_u64().unwrap();
    assert_eq!(
        m["success_rate_without_slip"].is_null(),
        slipped == 1,
        "{m}"
    );
}

/// By default a perturbation move that slipped the fabric beyond the tolerance is drawn again:
/// the same episode as above servos from a later draw that the grip held, the same draw for
/// every method, and both criteria are met.
#[test]
fn a_perturbation_that_slipped_is_drawn_again() {
    let dir = std::env::temp_dir().join(format!("vservo_redraw_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("r.json");
    let v = common::bench_servo(
        &["--episodes", "1", "--methods", "cnn,oracle", "--seed", "7"],
        &out,
    );
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(v["slipped_perturbation"], "redraw", "{v}");
    let oracle = &v["methods"]["oracle"];
    let e = &oracle["episodes"][0];
    let f = |k: &str, i: usize, j: Option<usize>| {
        let x = match j {
            Some(j) => &e[k][i][j],
            None => &e[k][i],
        };
        x.as_f64().unwrap_or_else(|| panic!("{k}[{i}] in {e}"))
    };
    assert!(e["perturbation_draw"].as_u64().unwrap() >= 1, "{e}");
    assert_eq!(oracle["perturbations_redrawn"], 1, "{oracle}");
    assert_eq!(oracle["slipped_in_perturbation"], 0, "{oracle}");
    for arm in 0..2 {
        assert!(f("start_slip_shift_mm", arm, None) <= 0.5, "{e}");
        assert!(f("start_slip_shift_deg", arm, None) <= 0.5, "{e}");
        // The pads start where the redrawn move put them, less what the PBVS move left and the
        // slip under the tolerance: the move's length and twist (the offset is in the target
        // pad's frame, the move in the cell's, so only the length is compared).
        let (ox, oy, orz) = (
            f("initial_offset", arm, Some(0)),
            f("initial_offset", arm, Some(1)),
            f("initial_offset", arm, Some(2)),
        );
        let (px, py, prz) = (
            f("perturbation", arm, Some(0)),
            f("perturbation", arm, Some(1)),
            f("perturbation", arm, Some(2)),
        );
        assert!(px.hypot(py) > 1.0, "arm {arm}: a move to check in {e}");
        assert!(
            (ox.hypot(oy) - px.hypot(py)).abs() < 0.1 && (orz - prz).abs() < 0.1,
            "arm {arm}: offset ({ox}, {oy}, {orz}), move ({px}, {py}, {prz}) in {e}"
        );
    }
    assert_eq!(e["converged"], true, "{e}");
    assert_eq!(e["fabric_converged"], true, "{e}");
    // The perturbation runs before the method does: the cnn servoed from the same draw.
    let c = &v["methods"]["cnn"]["episodes"][0];
    assert_eq!(c["perturbation_draw"], e["perturbation_draw"]);
    assert_eq!(c["perturbation"], e["perturbation"]);
    assert_eq!(c["initial_offset"], e["initial_offset"]);
}

/// `--record` writes the closed loop's own states as a training set: the flat target capture,
/// then one capture per record time, chained as consecutive pairs whose poses are the world's;
/// `--frames` puts every frame's network output beside the truth into the report.
#[test]
fn record_writes_the_closed_loops_states_as_a_chained_data_set() {
    let dir = std::env::temp_dir().join(format!("vservo_record_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("r.json");
    let rec = dir.join("rec");
    let rec_arg = rec.to_str().expect("a UTF-8 temp path");
    let report = common::bench_servo(
        &[
            "--episodes",
            "1",
            "--methods",
            "cnn,oracle",
            "--seed",
            "3",
            "--record",
            rec_arg,
            "--frames",
        ],
        &out,
    );
    let labels: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec.join("cnn/labels.json")).unwrap())
            .expect("valid labels.json");
    let target = std::fs::read(rec.join("cnn/target.u8")).unwrap();
    let current = std::fs::read(rec.join("cnn/current.u8")).unwrap();
    let mask = std::fs::read(rec.join("cnn/roi_mask.u8")).unwrap();
    // The oracle has no network to train: nothing is recorded for it.
    let oracle_recorded = rec.join("oracle").exists();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(!oracle_recorded);

    let meta = &labels["meta"];
    assert_eq!(meta["format"], "vservo-collect-v1");
    let times = meta["record_at_s"].as_array().unwrap();
    let pairs = labels["pairs"].as_array().unwrap();
    // Target capture + one per record time, chained: one pair fewer than captures.
    assert_eq!(pairs.len(), times.len());
    assert_eq!(meta["pairs"].as_u64().unwrap() as usize, pairs.len());
    let side = meta["image_side_px"].as_u64().unwrap() as usize;
    let n = side * side;
    assert_eq!(target.len(), pairs.len() * n);
    assert_eq!(current.len(), pairs.len() * n);
    assert_eq!(mask.len(), n);
    let rows = |p: &serde_json::Value, k: &str| number_rows(&p[k], k);
    for j in 1..pairs.len() {
        // Capture j is pair j-1's target and pair j's current, images and poses alike.
        assert_eq!(
            rows(&pairs[j], "pose_current"),
            rows(&pairs[j - 1], "pose_target")
        );
        assert_eq!(
            current[j * n..(j + 1) * n],
            target[(j - 1) * n..j * n],
            "capture {j}"
        );
    }
    for img in [&target, &current] {
        for (k, (&p, &m)) in img.iter().zip(mask.iter().cycle()).enumerate() {
            assert!(m != 0 || p == 0, "pixel {k} is masked but {p}");
        }
    }
    // The first capture is the target, the last the state at the end of the window: their
    // difference is the episode's final error in the report.
    let first = rows(&pairs[0], "pose_current");
    let last = rows(&pairs[pairs.len() - 1], "pose_target");
    let e = &report["methods"]["cnn"]["episodes"][0];
    for arm in 0..2 {
        let mm = (last[arm][0] - first[arm][0]).hypot(last[arm][1] - first[arm][1]) * 1e3;
        let mut drz = last[arm][5] - first[arm][5];
        drz = (drz + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
            - std::f64::consts::PI;
        let want_mm = e["final_error_mm"][arm].as_f64().unwrap();
        let want_deg = e["final_error_deg"][arm].as_f64().unwrap();
        assert!((mm - want_mm).abs() < 1e-6, "arm {arm}: {mm} vs {want_mm}");
        assert!(
            (drz.abs().to_degrees() - want_deg).abs() < 1e-6,
            "arm {arm}: {drz} vs {want_deg}"
        );
    }

    check_frames(e);
    // The oracle has no network output to show.
    assert!(report["methods"]["oracle"]["episodes"][0]["frames"].is_null());
}

/// `--frames` rows of a model-method episode: `[t s, arm, true dx mm, dy mm, drz deg, network
/// dx mm, dy mm, drz deg]`, arm A then B per frame, one frame per SSD sample, and the same errors
/// the episode's summary columns were computed from.
fn check_frames(e: &serde_json::Value) {
    let rows = number_rows(&e["frames"], "frames");
    assert_eq!(rows.len(), 2 * e["ssd"].as_array().unwrap().len());
    let mut last_t = 0.0;
    let (mut sum_mm, mut sum_deg) = (0.0, 0.0);
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r.len(), 8);
        assert_eq!(r[1], (i % 2) as f64, "row {i}: arm");
        assert!(r[0] >= last_t && r[0] < 7.0, "row {i}: t {}", r[0]);
        last_t = r[0];
        sum_mm += (r[5] - r[2]).hypot(r[6] - r[3]);
        sum_deg += (r[7] - r[4]).abs();
    }
    let n = rows.len() as f64;
    let want_mm = e["perception_error_mm"].as_f64().unwrap();
    let want_deg = e["perception_error_deg"].as_f64().unwrap();
    assert!(
        (sum_mm / n - want_mm).abs() < 1e-9,
        "{} vs {want_mm}",
        sum_mm / n
    );
    assert!(
        (sum_deg / n - want_deg).abs() < 1e-9,
        "{} vs {want_deg}",
        sum_deg / n
    );
    // The first frame is taken at the servo start, where the arms have not moved yet.
    for arm in 0..2 {
        let r = &rows[arm];
        let mm = r[2].hypot(r[3]);
        let want_mm = e["initial_error_mm"][arm].as_f64().unwrap();
        let want_deg = e["initial_error_deg"][arm].as_f64().unwrap();
        assert!((mm - want_mm).abs() < 0.05, "arm {arm}: {mm} vs {want_mm}");
        assert!(
            (r[4].abs() - want_deg).abs() < 0.05,
            "arm {arm}: {} vs {want_deg}",
            r[4]
        );
    }
}

/// A JSON array of arrays of numbers, as rows.
fn number_rows(v: &serde_json::Value, what: &str) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap_or_else(|| panic!("{what}: not an array in {v}"))
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap_or_else(|| panic!("{what}: a row is not an array: {r}"))
                .iter()
                .map(|x| {
                    x.as_f64()
                        .unwrap_or_else(|| panic!("{what}: {x} is not a number"))
                })
                .collect()
        })
        .collect()
}
