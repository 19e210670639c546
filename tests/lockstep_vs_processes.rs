//! The servo benchmark's figures do not depend on which driver runs the shipped pieces: the
//! same seeded episodes through the lockstep driver (`vservo bench servo`: controller, perception
//! core and simulated camera in one process, simulated time) and through the real processes in
//! real time (`vservo demo --full-window`: sim-world, rt-controller and perception over iceoryx2)
//! end the same way.
//!
//! The real-time tolerance (docs/results/realtime-vs-lockstep.md): a real-time run is not
//! bit-identical (the camera's ticks, perception's latency and the loop's wake-ups fall where
//! the machine puts them), so the two runs of a seed agree when each arm's final error differs
//! by at most [`TOL_MM`] in the table plane and [`TOL_DEG`] about z, the benchmark's own success
//! tolerance, and they started from the same perturbation to within the same amounts. The
//! real-time run servos for [`REALTIME_WINDOW_S`], twice the benchmark's 7 s: on a loaded machine
//! perception's corrections arrive late, the controller holds until fresh ones come (its stale
//! rule), and the run reaches the same settled state later; the comparison is of where each run
//! settles, not of how fast. A failure prints how long the controller held and perception's
//! inference time, so a starved machine is told apart from a driver that differs.

mod common;

use std::process::Command;

const TOL_MM: f64 = 0.5;
const TOL_DEG: f64 = 0.5;
/// Episodes `0..EPISODES` of `bench servo --seed 0` have seeds `0..EPISODES`.
const EPISODES: u64 = 2;
/// The real-time run's servo window, s.
const REALTIME_WINDOW_S: f64 = 14.0;

fn f(v: &serde_json::Value, what: &str) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("{what}: {v}"))
}

#[test]
fn lockstep_and_real_processes_end_the_same_episodes_alike() {
    let dir = std::env::temp_dir().join(format!("vservo_drivers_{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    // The demo servos from the first perturbation draw, so the benchmark keeps it too.
    let bench = common::bench_servo(
        &[
            "--episodes",
            &EPISODES.to_string(),
            "--seed",
            "0",
            "--methods",
            "cnn",
            "--slipped-perturbation",
            "keep",
        ],
        &dir.join("bench.json"),
    );
    let episodes = &bench["methods"]["cnn"]["episodes"];
    let mut lines = Vec::new();
    for seed in 0..EPISODES {
        let out = dir.join(format!("demo{seed}"));
        let output = Command::new(env!("CARGO_BIN_EXE_vservo"))
            .args(["demo", "--full-window", "--seed", &seed.to_string()])
            .args(["--timeout", &REALTIME_WINDOW_S.to_string(), "--out"])
            .arg(&out)
            .output()
            .expect("vservo runs");
        assert!(
            output.status.success(),
            "vservo demo --seed {seed} failed ({}):\n{}\n{}",
            output.status,
            String::from_utf8_lossy(&output.stdout),
            String::from_utf8_lossy(&output.stderr)
        );
        let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
        let demo: serde_json::Value = serde_json::from_str(&text).expect("summary.json parses");
        let ls = &episodes[seed as usize];
        assert_eq!(ls["seed"].as_u64(), Some(seed), "{ls}");
        lines.push(format!(
            "seed {seed}, real time: held {:.2} of {:.2} s, inference p50 {:.1} ms, {} overruns",
            f(&demo["holding_s"], "holding_s"),
            f(&demo["servo_time_s"], "servo_time_s"),
            demo["inference_ms"]["median"].as_f64().unwrap_or(f64::NAN),
            demo["controller_overruns"]
        ));
        for arm in 0..2 {
            let d = &demo["arms"][arm];
            let planar = |e: &serde_json::Value, what: &str| {
                (f(&e[0], what).hypot(f(&e[1], what)), f(&e[2], what).abs())
            };
            let (rt_mm0, rt_deg0) = planar(&d["initial_error"], "initial_error");
            let (rt_mm, rt_deg) = planar(&d["final_error"], "final_error");
            let ls_mm0 = f(&ls["initial_error_mm"][arm], "initial_error_mm");
            let ls_deg0 = f(&ls["initial_error_deg"][arm], "initial_error_deg");
            let ls_mm = f(&ls["final_error_mm"][arm], "final_error_mm");
            let ls_deg = f(&ls["final_error_deg"][arm], "final_error_deg");
            lines.push(format!(
                "seed {seed} arm {arm}: start {rt_mm0:.3} mm {rt_deg0:.3} deg (real time) / {ls_mm0:.3} mm {ls_deg0:.3} deg (lockstep); end {rt_mm:.3} mm {rt_deg:.3} deg / {ls_mm:.3} mm {ls_deg:.3} deg"
            ));
            let close = |a: f64, b: f64, tol: f64| (a - b).abs() <= tol;
            assert!(
                close(rt_mm0, ls_mm0, TOL_MM) && close(rt_deg0, ls_deg0, TOL_DEG),
                "the two drivers started seed {seed} from different perturbations:\n{}",
                lines.join("\n")
            );
            assert!(
                close(rt_mm, ls_mm, TOL_MM) && close(rt_deg, ls_deg, TOL_DEG),
                "the two drivers ended seed {seed} differently:\n{}",
                lines.join("\n")
            );
        }
    }
    // The figures, for the record (cargo test shows them with --nocapture).
    println!("{}", lines.join("\n"));
    std::fs::remove_dir_all(&dir).ok();
}
