//! `vservo bench loop` and `vservo bench latency` on the real processes: each runs, and its JSON
//! has what the README's tables are made of. The figures themselves are the benchmarks' to
//! report (this machine is shared and noisy); here only their presence and their consistency.

use std::process::Command;

fn run_json(args: &[&str], name: &str) -> serde_json::Value {
    let out = std::env::temp_dir().join(format!("vservo_{name}_{}.json", std::process::id()));
    let o = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(args)
        .arg("--json")
        .arg(&out)
        .output()
        .expect("vservo runs");
    assert!(
        o.status.success(),
        "vservo {args:?}: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(&out).expect("the JSON report");
    let _ = std::fs::remove_file(&out);
    serde_json::from_str(&text).expect("valid JSON")
}

#[test]
fn bench_loop_compares_the_controllers_wake_ups_with_the_probes() {
    let r = run_json(&["bench", "loop", "--seconds", "1"], "bench_loop");
    for side in ["probe", "controller"] {
        let s = &r[side];
        let cycles = s["cycles"].as_u64().expect("cycles");
        // One second at 1 kHz, less the deadlines a busy machine made it skip.
        assert!((500..=1001).contains(&cycles), "{side}: {s}");
        let q = ["p50_us", "p99_us", "p999_us", "max_us"].map(|k| s[k].as_f64().expect(k));
        assert!(q.windows(2).all(|w| w[0] <= w[1]), "{side}: {s}");
    }
    let ratio = r["ratio_p99"].as_f64().expect("ratio_p99");
    let want = r["controller"]["p99_us"].as_f64().unwrap() / r["probe"]["p99_us"].as_f64().unwrap();
    assert!((ratio - want).abs() < 1e-9, "{r}");
}

#[test]
fn bench_latency_times_every_stage_of_applied_corrections() {
    let r = run_json(&["bench", "latency", "--seconds", "3"], "bench_latency");
    assert!(
        r["corrections_applied"].as_u64().expect("applied") > 0,
        "{r}"
    );
    let s = &r["stages"];
    for k in [
        "camera_to_perception",
        "preprocessing",
        "inference",
        "publish",
        "controller_pickup",
        "capture_to_applied",
    ] {
        let p50 = s[k]["p50_us"].as_f64().expect(k);
        let max = s[k]["max_us"].as_f64().expect(k);
        assert!(p50 >= 0.0 && p50 <= max, "{k}: {}", s[k]);
    }
    // The whole way is at least the network's time: the stamps share one clock.
    assert!(
        s["capture_to_applied"]["p50_us"].as_f64().unwrap()
            >= s["inference"]["p50_us"].as_f64().unwrap(),
        "{s}"
    );
}
