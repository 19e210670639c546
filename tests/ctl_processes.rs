//! `vservo ctl` against the real processes: status, arm, capture, servo, stop and shutdown of
//! sim-world, rt-controller and perception in a process group of their own, and the message of
//! every refusal the operator can meet on the way.

mod common;

use std::time::{Duration, Instant};

use common::{Proc, ctl, text, unique_prefix};

const UP: Duration = Duration::from_secs(30);

/// `ctl status --json` once it answers and `cond` holds, or panics after `timeout`.
fn status_until(
    prefix: &str,
    timeout: Duration,
    what: &str,
    cond: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let end = Instant::now() + timeout;
    let mut last = String::new();
    while Instant::now() < end {
        let o = ctl(prefix, &["status", "--json"]);
        last = text(&o);
        if o.status.success()
            && let Ok(v) = serde_json::from_slice::<serde_json::Value>(&o.stdout)
            && cond(&v)
        {
            return v;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    panic!("no status with {what} within {timeout:?}; last: {last}");
}

/// Repeats `args` until accepted; returns the refusals seen before.
fn until_accepted(prefix: &str, args: &[&str], timeout: Duration) -> Vec<String> {
    let end = Instant::now() + timeout;
    let mut refusals = Vec::new();
    while Instant::now() < end {
        let o = ctl(prefix, args);
        if o.status.success() {
            assert!(text(&o).contains("accepted"), "{}", text(&o));
            return refusals;
        }
        refusals.push(text(&o));
        std::thread::sleep(Duration::from_millis(200));
    }
    panic!("ctl {args:?} not accepted within {timeout:?}: {refusals:?}");
}

fn refused(prefix: &str, args: &[&str], expect: &[&str]) {
    let o = ctl(prefix, args);
    let t = text(&o);
    assert!(!o.status.success(), "ctl {args:?} must be refused: {t}");
    for e in expect {
        assert!(t.contains(e), "ctl {args:?}: {e:?} missing from: {t}");
    }
}

#[test]
fn an_operator_arms_captures_servos_stops_and_shuts_down_the_cell() {
    let prefix = unique_prefix("ctl");
    let _world = Proc::spawn("sim-world", &["--prefix", &prefix, "--seed", "3"]);
    let controller = Proc::spawn(
        "rt-controller",
        &["--config", "config/sim.toml", "--prefix", &prefix],
    );
    // First without a model: capture-target must be refused with the reason.
    let perception = Proc::spawn("perception", &["run", "--prefix", &prefix]);

    let s = status_until(&prefix, UP, "mode idle", |v| v["mode"] == "idle");
    assert_eq!(s["drives"], serde_json::json!(["disabled", "disabled"]));
    assert_eq!(s["faults"], serde_json::json!([]));
    let human = text(&ctl(&prefix, &["status"]));
    assert!(
        human.contains("mode idle") && human.contains("faults: none"),
        "{human}"
    );

    refused(
        &prefix,
        &["servo", "--law", "cnn"],
        &[
            "Controller refused Servo (mode idle)",
            "arm first (vservo ctl arm)",
        ],
    );
    refused(
        &prefix,
        &["reset"],
        &[
            "Controller refused Reset (mode idle)",
            "no fault is latched",
        ],
    );
    refused(
        &prefix,
        &["servo", "--law", "pbvs"],
        &["give both --goal-a and --goal-b"],
    );
    refused(
        &prefix,
        &["capture-target"],
        &["Perception refused CaptureTarget", "no model loaded"],
    );

    until_accepted(&prefix, &["arm"], UP);
    status_until(&prefix, UP, "mode enabled", |v| {
        v["mode"] == "enabled" && v["drives"] == serde_json::json!(["enabled", "enabled"])
    });

    // Perception with the shipped model, restarted in the same group.
    let _ = perception.kill();
    let _perception = Proc::spawn(
        "perception",
        &[
            "run",
            "--prefix",
            &prefix,
            "--model",
            "models/definet-small",
        ],
    );
    status_until(&prefix, UP, "perception answering", |v| {
        v["perception"] == "answering"
    });
    until_accepted(&prefix, &["capture-target"], UP);
    let before = until_accepted(&prefix, &["servo", "--law", "cnn"], UP);
    for r in &before {
        // Only the sensors' first samples may keep it waiting.
        assert!(r.contains("not ready"), "{r}");
    }
    let s = status_until(&prefix, UP, "servoing on fresh corrections", |v| {
        v["mode"] == "servoing" && v["law"] == "cnn" && v["correction_age_ms"].is_number()
    });
    assert_eq!(s["faults"], serde_json::json!([]));

    refused(
        &prefix,
        &[
            "servo",
            "--law",
            "pbvs",
            "--goal-a",
            "-320,380,300,180,0,-180",
            "--goal-b",
            "277,364,300,180,0,-180",
        ],
        &[
            "Controller refused Servo (mode servoing)",
            "another law is servoing: stop it first",
        ],
    );
    refused(
        &prefix,
        &["disarm"],
        &["Controller refused Disarm (mode servoing)", "stop first"],
    );

    until_accepted(&prefix, &["stop"], UP);
    status_until(&prefix, UP, "mode holding", |v| v["mode"] == "holding");
    let human = text(&ctl(&prefix, &["status"]));
    for part in [
        "mode holding",
        "law cnn",
        "arm A: drives enabled",
        "arm B: drives enabled",
        "newest correction",
        "perception answering",
    ] {
        assert!(human.contains(part), "{part:?} missing from: {human}");
    }

    until_accepted(&prefix, &["shutdown"], UP);
    let (code, log) = controller
        .wait_exit(Duration::from_secs(20))
        .expect("rt-controller exits after shutdown");
    assert!(code.success(), "rt-controller: {code}\n{log}");
}
