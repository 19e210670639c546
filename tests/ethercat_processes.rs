//! The cell over EtherCAT, real processes: `sim-world --ethercat` emulates the cell's 14
//! slaves on one end of a veth pair inside a network namespace of its own, and `rt-controller`
//! (built with its `ethercat` feature) is the SOEM master on the other end, with
//! `hal.backend = "ethercat"`. The test plays the operator over iceoryx2 as in the fault
//! drills: the controller-killed drill of `tests/fault_drills.rs`, over EtherCAT frames, then
//! the operator's recovery.
//!
//! Needs root and iproute2 (network namespaces, raw sockets) and an rt-controller built with
//! `--features ethercat`. Where either is missing the test says so and passes without
//! running, unless `VSERVO_REQUIRE_ETHERCAT=1` (set by `scripts/test.sh` where namespaces
//! work), which makes a missing part a failure.

mod common;

use common::cell::Seat;
use common::{Proc, unique_prefix};
use hal::kinematics::pose_delta;
use ipc_types::{CommandKind, ControllerMode, MAX_ARMS, Pose, ServoLaw};
use sim_hal::ethercat::netns::{MASTER_IF, SLAVE_IF, VethNetns};
use std::process::Command;
use std::time::Duration;

const UP: Duration = Duration::from_secs(30);

fn required() -> bool {
    std::env::var("VSERVO_REQUIRE_ETHERCAT").is_ok_and(|v| v == "1")
}

/// Skips (or, when required, fails) with `why`.
fn skip(why: &str) {
    assert!(!required(), "VSERVO_REQUIRE_ETHERCAT=1 but {why}");
    eprintln!("skipped: {why}");
}

/// Consecutive late cycles before the controller faults, in this test only (the shipped
/// config: 10). Each cycle here waits for its frame to come back through the emulated segment,
/// whose server shares the two cores with the world's stepping thread; on a virtual machine
/// whose hypervisor steals CPU (10 to 30% seen in `vmstat`'s `st` on the CI kind while this test
/// ran) runs of 10 late cycles happen, and the overrun fault, right on a robot PC, would end the
/// test before the EtherCAT path it checks. That fault is drilled on its own in rt-controller's
/// `safety_consecutive_overruns_stop_the_arms`.
const TEST_MAX_CONSECUTIVE_OVERRUNS: u32 = 200;

/// `config/sim.toml` with the EtherCAT backend on the master's veth end, in a temp file.
fn ethercat_config(prefix: &str) -> std::path::PathBuf {
    let sim = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim.toml"))
        .expect("config/sim.toml");
    let overruns = "max_consecutive_overruns = 10";
    assert!(
        sim.contains(overruns),
        "config/sim.toml has no `{overruns}`"
    );
    let text = sim
        .replace("backend = \"sim\"", "backend = \"ethercat\"")
        .replace(
            overruns,
            &format!("max_consecutive_overruns = {TEST_MAX_CONSECUTIVE_OVERRUNS}"),
        )
        + &format!("\n[hal.ethercat]\ninterface = \"{MASTER_IF}\"\n");
    let path = std::env::temp_dir().join(format!("{prefix}-ethercat.toml"));
    std::fs::write(&path, text).expect("write the test config");
    path
}

/// Whether this rt-controller was built with the EtherCAT backend.
fn controller_has_ethercat(config: &std::path::Path, prefix: &str) -> Result<(), String> {
    // A config check that needs no network: an interface that does not exist.
    let probe = std::fs::read_to_string(config)
        .expect("config")
        .replace(MASTER_IF, "vservo-probe-nonexistent0");
    let path = config.with_extension("probe.toml");
    std::fs::write(&path, probe).expect("write probe config");
    let out = Command::new(common::bin("rt-controller"))
        .args(["--config", path.to_str().expect("utf-8 path")])
        .args(["--prefix", &format!("{prefix}_probe")])
        .output()
        .expect("rt-controller runs");
    let _ = std::fs::remove_file(&path);
    let err = String::from_utf8_lossy(&out.stderr);
    if err.contains("built with the `ethercat` feature") {
        Err("rt-controller was built without its `ethercat` feature (cargo build --workspace --bins --features rt-controller/ethercat)".to_owned())
    } else {
        Ok(())
    }
}

fn offset(p: &Pose, dx_mm: f64, dy_mm: f64) -> Pose {
    let mut q = *p;
    q.pos_m[0] += dx_mm * 1e-3;
    q.pos_m[1] += dy_mm * 1e-3;
    q
}

#[test]
fn over_ethercat_the_controller_servos_a_killed_one_leaves_the_arms_stopped_and_a_reset_recovers() {
    let prefix = unique_prefix("ecat");
    let config = ethercat_config(&prefix);
    if let Err(why) = controller_has_ethercat(&config, &prefix) {
        return skip(&why);
    }
    let ns = match VethNetns::create("proc") {
        Ok(ns) => ns,
        Err(why) => {
            return skip(&format!(
                "no network namespace with a veth pair here ({why}); run as root with iproute2"
            ));
        }
    };
    let cfg = config.to_str().expect("utf-8 path");
    let mut seat = Seat::open(&prefix);
    let _world = Proc::spawn_in_netns(
        ns.name(),
        "sim-world",
        &["--prefix", &prefix, "--seed", "3", "--ethercat", SLAVE_IF],
    );
    assert!(
        seat.wait(UP, |s| s.truth.is_some()),
        "no truth from sim-world"
    );
    let ctl = Proc::spawn_in_netns(
        ns.name(),
        "rt-controller",
        &["--config", cfg, "--prefix", &prefix],
    );
    assert!(
        seat.wait(UP, |s| s.status.is_some()),
        "no status from the EtherCAT controller"
    );
    let r = seat
        .controller(CommandKind::Arm, ServoLaw::Cnn, [Pose::default(); 2])
        .expect("arm answered");
    assert_eq!(r.accepted, 1, "{r:?}");
    assert!(
        seat.wait(UP, |s| s.mode() == Some(ControllerMode::Enabled)),
        "the drives never reached Operation enabled over EtherCAT"
    );

    // Servo both arms 3 mm with PBVS: the drives move through the EtherCAT PDOs.
    let start = seat.truth.expect("truth").flange_pose_base;
    let goal = [offset(&start[0], 3.0, 0.0), offset(&start[1], 0.0, -3.0)];
    assert!(seat.controller_until_accepted(CommandKind::Servo, ServoLaw::Pbvs, goal, UP));
    assert!(
        seat.wait(UP, |s| s.truth.is_some_and(|t| {
            (0..MAX_ARMS).all(|a| {
                let d = pose_delta(&t.flange_pose_base[a], &goal[a]);
                d[0].abs() < 0.1e-3 && d[1].abs() < 0.1e-3
            })
        })),
        "the arms did not reach their goals over EtherCAT (controller {:?}, status {:?})",
        seat.mode(),
        seat.status
    );

    // The master dies: no more frames. The slaves' SM watchdog and the drives' own stop them.
    let log = ctl.kill();
    assert!(
        log.contains("EtherCAT on \"ecm0\": 14 slaves in OP"),
        "{log}"
    );
    seat.assert_arms_stopped_without_controller();

    // A new master re-enumerates the segment from INIT and comes up idle. The drives latched
    // their watchdog fault: arming is refused while they report it (no fault of the new
    // controller's), the operator's reset in idle clears it (CiA 402 fault reset through the
    // PDOs), and arming is accepted once the drives have left Fault.
    let cycles_before = seat.status.expect("status").cycles;
    let _ctl2 = Proc::spawn_in_netns(
        ns.name(),
        "rt-controller",
        &["--config", cfg, "--prefix", &prefix],
    );
    seat.assert_restarted_idle(cycles_before, UP);
    seat.assert_latched_drive_faults_cleared_by_reset(UP);
    assert!(
        seat.wait(UP, |s| s.mode() == Some(ControllerMode::Enabled)),
        "after a reset the restarted master could not enable the drives"
    );
    let _ = std::fs::remove_file(&config);
}
