//! What `vservo bench servo` reports beside the pose criterion: the fabric's slip under the pads
//! and the final image's distance from the target image, checked on one oracle episode.

use std::process::Command;

#[test]
fn the_oracle_sits_on_the_target_so_its_fabric_error_is_the_slip() {
    let dir = std::env::temp_dir().join(format!("vservo_report_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("r.json");
    let status = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["bench", "servo", "--episodes", "1", "--methods", "oracle"])
        // Episode seed 7 000 021 (random scenario): pad A is turned 3.7 deg on the way out, past
        // the torque its patch holds, and the patch slips about 1 deg.
        .args(["--seed", "7", "--json"])
        .arg(&out)
        .status()
        .expect("vservo runs");
    assert!(status.success(), "vservo bench servo failed: {status}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).expect("valid json");
    std::fs::remove_dir_all(&dir).unwrap();
    let m = &v["methods"]["oracle"];
    let e = &m["episodes"][0];
    let f = |k: &str, i: usize| {
        e[k][i]
            .as_f64()
            .unwrap_or_else(|| panic!("{k}[{i}] in {e}"))
    };
    assert!(f("slip_shift_deg", 0) > 0.5, "no slip to check in {e}");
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
