//! `collect` writes a dataset whose bytes do not depend on the thread count, in the documented
//! layout.

use sim_hal::collect::{CollectConfig, Collector, collect};
use std::path::PathBuf;

fn out_dir(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn collect_is_deterministic_across_thread_counts_and_documented() {
    let base = CollectConfig {
        pairs: 6,
        seed: 11,
        ..CollectConfig::default()
    };
    let mut runs = Vec::new();
    for threads in [1, 2] {
        let dir = out_dir(&format!("collect_threads_{threads}"));
        let cfg = CollectConfig {
            threads,
            ..base.clone()
        };
        let mut seen = Vec::new();
        let summary = collect(&cfg, &dir, &mut |n| seen.push(n)).expect("collect");
        assert_eq!(summary.pairs, 6);
        assert_eq!(summary.episodes, 2);
        assert_eq!(seen.last(), Some(&6));
        runs.push(dir);
    }
    let side = 128;
    for file in ["target.u8", "current.u8", "roi_mask.u8", "labels.json"] {
        let a = std::fs::read(runs[0].join(file)).expect("read");
        let b = std::fs::read(runs[1].join(file)).expect("read");
        assert!(a == b, "{file} differs between 1 and 2 threads");
        match file {
            "target.u8" | "current.u8" => assert_eq!(a.len(), 6 * side * side),
            "roi_mask.u8" => assert_eq!(a.len(), side * side),
            _ => {}
        }
    }
    let labels = std::fs::read_to_string(runs[0].join("labels.json")).expect("labels");
    assert!(labels.contains("\"format\":\"vservo-collect-v1\""));
    assert_eq!(labels.matches("\"index\":").count(), 6);
    for png in [
        "flat.png",
        "compressed.png",
        "stretched.png",
        "roi_mask.png",
    ] {
        let meta = std::fs::metadata(runs[0].join("gallery").join(png)).expect("gallery file");
        assert!(meta.len() > 1000, "{png} is only {} bytes", meta.len());
    }
    assert!(runs[0].join("README.md").exists());
    // The current image of pair 1 is the target image of pair 0 (same episode, consecutive).
    let t = std::fs::read(runs[0].join("target.u8")).expect("read");
    let c = std::fs::read(runs[0].join("current.u8")).expect("read");
    assert_eq!(t[..side * side], c[side * side..2 * side * side]);
}

#[test]
fn fine_moves_end_near_and_then_at_the_press_pose() {
    let cfg = CollectConfig {
        fine_moves: 3,
        seed: 5,
        ..CollectConfig::default()
    };
    let (w, a) = (cfg.fine_half_width_m, cfg.fine_half_angle_rad);
    let mut c = Collector::new(cfg).expect("collector");
    let ep = c.episode(0).expect("episode");
    assert_eq!(ep.captures.len(), 1 + 4 + 3);
    let r0 = ep.captures[0].pad_cell;
    for (k, cap) in ep.captures[5..].iter().enumerate() {
        for (pad, pad0) in cap.pad_cell.iter().zip(&r0) {
            let d = [0, 1, 5].map(|i| (pad[i] - pad0[i]).abs());
            if k == 2 {
                assert!(d.iter().all(|v| *v < 1e-12), "last fine move is r_0: {d:?}");
            } else {
                assert!(
                    d[0] <= w + 1e-12 && d[1] <= w + 1e-12 && d[2] <= a + 1e-12,
                    "{d:?}"
                );
            }
        }
    }
}

#[test]
fn collect_with_fine_moves_counts_pairs_per_episode() {
    let dir = out_dir("collect_fine");
    let cfg = CollectConfig {
        pairs: 14,
        seed: 3,
        fine_moves: 3,
        ..CollectConfig::default()
    };
    let s = collect(&cfg, &dir, &mut |_| {}).expect("collect");
    assert_eq!((s.pairs, s.episodes), (14, 2));
    let labels = std::fs::read_to_string(dir.join("labels.json")).expect("labels");
    assert!(labels.contains("\"fine_moves\":3"));
    assert_eq!(labels.matches("\"slip_current\":[[").count(), 14);
    assert_eq!(labels.matches("\"slip_target\":[[").count(), 14);
    assert_eq!(labels.matches("\"step\":7").count(), 2);
}

#[test]
fn cloth_state_is_written_beside_unchanged_images() {
    let cfg = CollectConfig {
        pairs: 4,
        seed: 9,
        ..CollectConfig::default()
    };
    let plain = out_dir("collect_plain");
    let with = out_dir("collect_cloth_state");
    collect(&cfg, &plain, &mut |_| {}).expect("collect");
    let cfg_cloth = CollectConfig {
        cloth_state: true,
        ..cfg.clone()
    };
    collect(&cfg_cloth, &with, &mut |_| {}).expect("collect with cloth state");
    // The option only adds files (and their entry in the meta): the images are the same bytes.
    for file in ["target.u8", "current.u8", "roi_mask.u8"] {
        let a = std::fs::read(plain.join(file)).expect("read");
        let b = std::fs::read(with.join(file)).expect("read");
        assert!(a == b, "{file} changed with cloth_state");
    }
    assert!(!plain.join("cloth_target.f32").exists());
    let labels = std::fs::read_to_string(with.join("labels.json")).expect("labels");
    let particles = 41 * 41;
    let doc: serde_json::Value = serde_json::from_str(&labels).expect("labels.json parses");
    assert_eq!(
        doc["meta"]["cloth_state"]["particles"].as_u64(),
        Some(particles as u64),
        "{}",
        doc["meta"]
    );
    let read = |name: &str| -> Vec<f32> {
        std::fs::read(with.join(name))
            .expect("read")
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    };
    let (target, current) = (read("cloth_target.f32"), read("cloth_current.f32"));
    assert_eq!(target.len(), 4 * particles * 5);
    assert_eq!(current.len(), target.len());
    // Consecutive pairs chain: the current cloth of pair 1 is the target cloth of pair 0.
    let rec = particles * 5;
    assert_eq!(current[rec..2 * rec], target[..rec]);
    // Positions are on the table within the cloth's square and inside the stored image, and
    // the mask hides the particles at the pads' centres.
    let mask = std::fs::read(with.join("roi_mask.u8")).expect("mask");
    let side = 128.0;
    let mut masked = 0;
    for p in target[..rec].chunks_exact(5) {
        assert!(p[0].abs() < 0.2 && p[1].abs() < 0.2, "{p:?}");
        assert!((-0.001..0.02).contains(&p[2]), "{p:?}");
        assert!(
            p[3] > 0.0 && p[3] < side && p[4] > 0.0 && p[4] < side,
            "{p:?}"
        );
        if mask[p[4] as usize * 128 + p[3] as usize] == 0 {
            masked += 1;
        }
    }
    assert!(
        masked > 20 && masked < particles / 2,
        "{masked} of {particles} particles under the mask"
    );
}

/// On demand (`cargo test -p sim-hal --test collect_dataset -- --ignored --nocapture`): the
/// issue's 200-pair run, with its wall time printed (never asserted).
#[test]
#[ignore = "about a minute of CPU; run on demand for the speed figure"]
fn collect_200_pairs_speed_report() {
    let dir = out_dir("collect_200");
    let cfg = CollectConfig {
        pairs: 200,
        seed: 1,
        threads: 2,
        ..CollectConfig::default()
    };
    let start = std::time::Instant::now();
    let summary = collect(&cfg, &dir, &mut |_| {}).expect("collect");
    let wall_s = start.elapsed().as_secs_f64();
    eprintln!(
        "200 pairs, 2 threads: {wall_s:.1} s wall, {:.1} s simulated, mean target wrinkle {:.2} mm, worst leftover {:.2} mm, into {}",
        summary.simulated_s,
        summary.mean_max_height_m * 1e3,
        summary.worst_returned_height_m * 1e3,
        dir.display()
    );
    assert_eq!(summary.pairs, 200);
}
