//! The same seed twice in lockstep gives identical trajectories (fault drill 5).
//!
//! `vservo bench servo` steps world, controller and perception together in simulated time,
//! with the inference latency modelled as a delay, so nothing of the host's timing enters a
//! run. Each episode carries a digest of every joint position of both arms, every 10 ms of
//! the servo phase.

mod common;

fn episode_json(seed: u64, out: &std::path::Path) -> serde_json::Value {
    let seed = seed.to_string();
    let args = [
        "--episodes",
        "1",
        "--methods",
        "oracle",
        "--scenario",
        "diagonal-wrinkle",
        "--seed",
        &seed,
    ];
    common::bench_servo(&args, out)["methods"]["oracle"]["episodes"][0].clone()
}

#[test]
fn the_same_seed_twice_gives_identical_trajectories() {
    let dir = std::env::temp_dir().join(format!("vservo_det_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let a = episode_json(11, &dir.join("a.json"));
    let b = episode_json(11, &dir.join("b.json"));
    assert!(a["trajectory_fnv"].is_string(), "{a}");
    assert_eq!(a, b, "two runs of seed 11 differ");
    // And the digest does see the trajectory: another seed moves differently.
    let c = episode_json(12, &dir.join("c.json"));
    assert_ne!(a["trajectory_fnv"], c["trajectory_fnv"]);
    std::fs::remove_dir_all(&dir).unwrap();
}
