//! The README's first command, `vservo demo`, on the real processes: it runs to the end and
//! writes the whole report (issue 6, item 1). Whether the episode converges within its window
//! depends on the real-time loop on a shared machine, so this checks that it servoed (the
//! errors and the SSD came down, no fault), not how far or how fast.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

const TOPICS: [&str; 6] = [
    "/robot_state",
    "/pose_correction",
    "/image_features",
    "/controller_status",
    "/camera/image",
    "/sim/truth",
];

fn worst(summary: &serde_json::Value, which: &str) -> f64 {
    (0..2)
        .map(|arm| {
            let e = &summary["arms"][arm][which];
            let c = |k: usize| e[k].as_f64().unwrap_or_else(|| panic!("{which}[{k}]: {e}"));
            // Translation in mm and rz in deg, against the 0.5 mm / 0.5 deg tolerance.
            c(0).hypot(c(1)).max(c(2).abs())
        })
        .fold(0.0, f64::max)
}

fn png_size(path: &Path) -> (u32, u32) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let info = reader.info();
    (info.width, info.height)
}

#[test]
fn the_demo_runs_to_the_end_and_writes_its_report() {
    let out = std::env::temp_dir().join(format!("vservo_demo_test_{}", std::process::id()));
    let output = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["demo", "--seed", "2", "--out"])
        .arg(&out)
        .output()
        .expect("vservo runs");
    check_report(&output, &out, "sim");
}

/// The same episode with the drives on the emulated EtherCAT line over a veth pair (the demo
/// makes the namespace; root and iproute2 needed, and rt-controller built with its `ethercat`
/// feature). Without a namespace the test says so and passes, unless
/// `VSERVO_REQUIRE_ETHERCAT=1` (set by `scripts/test.sh` where namespaces work).
#[test]
fn the_demo_runs_over_ethercat() {
    let out = std::env::temp_dir().join(format!("vservo_demo_ecat_{}", std::process::id()));
    let output = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["demo", "--backend", "ethercat", "--seed", "2", "--out"])
        .arg(&out)
        .output()
        .expect("vservo runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    if !output.status.success() && stderr.contains("cannot be made here") {
        assert!(
            std::env::var("VSERVO_REQUIRE_ETHERCAT").map_or(true, |v| v != "1"),
            "VSERVO_REQUIRE_ETHERCAT=1 but {stderr}"
        );
        eprintln!("skipped: {stderr}");
        return;
    }
    check_report(&output, &out, "ethercat");
}

/// What every demo run must leave: a successful exit, its progress, a summary of a servoed
/// episode on `backend`, the plots, images, logs and recording.
fn check_report(output: &std::process::Output, out: &Path, backend: &str) {
    let stdout = String::from_utf8_lossy(&output.stdout);
    let logs = || {
        ["rt-controller.log", "sim-world.log"]
            .iter()
            .map(|l| {
                format!(
                    "{l}: {}",
                    std::fs::read_to_string(out.join(l)).unwrap_or_default()
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert!(
        output.status.success(),
        "vservo demo failed ({}):\n{stdout}\n{}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr),
        logs()
    );
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    let summary: serde_json::Value = serde_json::from_str(&text).expect("summary.json parses");
    assert_eq!(summary["backend"], backend, "{summary}");
    // Progress once a second while servoing, and once at the end (the last tick and the end
    // may fall together).
    let servo_s = summary["servo_time_s"].as_f64().expect("servo_time_s");
    let lines = stdout.lines().filter(|l| l.contains("| SSD")).count();
    assert!(
        lines >= (servo_s.ceil() as usize).saturating_sub(1).max(1),
        "{lines} progress lines over {servo_s:.1} s of servoing:\n{stdout}"
    );
    assert_eq!(summary["seed"], 2);
    assert_eq!(summary["fault_bits"], 0, "{summary}");
    assert!(
        summary["corrections_received"].as_u64().unwrap() > 0,
        "{summary}"
    );
    // Servoed toward the target, unless starved. How far it gets in the window is the real-time
    // loop's on a shared machine: starved of CPU, perception's corrections go stale and the
    // arms hold (as they must), which the summary reports; where the controller servoed for
    // most of the window the errors and the SSD must have come down well.
    let (initial, last) = (
        worst(&summary, "initial_error"),
        worst(&summary, "final_error"),
    );
    let holding_s = summary["holding_s"].as_f64().expect("holding_s");
    assert!(initial > 1.0, "no perturbation: {summary}");
    if holding_s < servo_s / 2.0 {
        assert!(
            last < initial / 2.0,
            "the perturbation was {initial:.2} and the servo left {last:.2} (mm or deg): {summary}\n{stdout}"
        );
        let ssd = |k: &str| {
            summary[k]
                .as_f64()
                .unwrap_or_else(|| panic!("{k}: {summary}"))
        };
        assert!(ssd("ssd_final") < ssd("ssd_initial"), "{summary}\n{stdout}");
    } else {
        assert!(stdout.contains("held the arms"), "{stdout}");
        eprintln!(
            "the controller held for {holding_s:.1} of {servo_s:.1} s: perception was starved here"
        );
    }

    for svg in ["trajectories.svg", "ssd.svg"] {
        let s = std::fs::read_to_string(out.join(svg)).unwrap_or_else(|e| panic!("{svg}: {e}"));
        assert!(
            s.contains("<svg") && s.contains("</svg>"),
            "{svg} is no SVG"
        );
    }
    for image in ["target.png", "error_initial.png", "error_final.png"] {
        assert_eq!(png_size(&out.join(image)), (640, 480), "{image}");
    }
    for log in ["sim-world.log", "rt-controller.log", "perception.log"] {
        assert!(out.join(log).exists(), "{log} missing");
    }

    // The recording: every channel has messages, in the order of their stamps per channel.
    let bytes = std::fs::read(out.join("recording.mcap")).expect("recording.mcap");
    let mut count: BTreeMap<String, usize> = BTreeMap::new();
    let mut last_time: BTreeMap<String, u64> = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let message = message.expect("a readable message");
        let topic = message.channel.topic.clone();
        serde_json::from_slice::<serde_json::Value>(&message.data)
            .unwrap_or_else(|e| panic!("{topic}: {e}"));
        let t = last_time.entry(topic.clone()).or_insert(0);
        assert!(message.log_time >= *t, "{topic} goes back in time");
        *t = message.log_time;
        *count.entry(topic).or_insert(0) += 1;
    }
    for topic in TOPICS {
        assert!(
            count.get(topic).copied().unwrap_or(0) > 0,
            "no {topic} in the recording: {count:?}"
        );
    }
    std::fs::remove_dir_all(out).unwrap();
}
