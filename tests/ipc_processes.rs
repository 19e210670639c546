//! rt-controller and perception as real processes over real iceoryx2 shared memory, with
//! sim-world as the cell and its camera.

mod common;

use common::{Proc, unique_prefix, wait_until};
use ipc_types::node::{self, PubSub, Subscriber};
use ipc_types::services::{CONTROLLER_STATUS, ROBOT_STATE};
use ipc_types::{ControllerStatus, RobotState};
use std::time::Duration;

const LIVENESS: Duration = Duration::from_secs(30);

/// The test's own view of the process group: it watches the controller's status.
struct Observer {
    status: Subscriber<ControllerStatus>,
    _service: PubSub<ControllerStatus>,
    _node: iceoryx2::prelude::Node<node::Svc>,
}

impl Observer {
    fn open(prefix: &str) -> Self {
        let config = node::config(Some(prefix)).unwrap();
        let n = node::create_node("test-observer", &config).unwrap();
        let service = node::open_pubsub::<ControllerStatus>(&n, &CONTROLLER_STATUS).unwrap();
        Self {
            status: node::subscriber(&service, &CONTROLLER_STATUS, 1).unwrap(),
            _service: service,
            _node: n,
        }
    }

    fn status(&self) -> Option<ControllerStatus> {
        node::newest(&self.status, 8).unwrap()
    }

    /// Waits until `cond` holds on the controller's status.
    fn wait_for(
        &mut self,
        mut cond: impl FnMut(&ControllerStatus) -> bool,
    ) -> Option<ControllerStatus> {
        let mut last = None;
        let held = wait_until(LIVENESS, || {
            if let Some(s) = self.status() {
                last = Some(s);
            }
            last.as_ref().is_some_and(&mut cond)
        });
        if held { last } else { None }
    }
}

const CONFIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim.toml");

fn world(prefix: &str) -> Proc {
    Proc::spawn("sim-world", &["--prefix", prefix])
}

fn controller(prefix: &str) -> Proc {
    Proc::spawn(
        "rt-controller",
        &["--config", CONFIG, "--prefix", prefix, "--duration", "120"],
    )
}

fn perception(prefix: &str) -> Proc {
    Proc::spawn(
        "perception",
        &["run", "--prefix", prefix, "--duration", "120"],
    )
}

#[test]
fn messages_flow_both_ways_between_the_processes() {
    let prefix = unique_prefix("flow");
    let mut obs = Observer::open(&prefix);
    let _world = world(&prefix);
    let _ctl = controller(&prefix);
    let _per = perception(&prefix);
    // Perception publishes a correction only for a camera frame it could match to a robot state
    // at the frame's capture time, so a controller counting corrections proves both directions:
    // state out, corrections back.
    let status = obs.wait_for(|s| s.corrections_received >= 20);
    let status = status.expect("controller never counted 20 corrections from perception");
    assert!(status.cycles > 0);
}

#[test]
fn a_peer_of_another_schema_version_is_refused_naming_both_versions() {
    let prefix = unique_prefix("schema");
    let config = node::config(Some(&prefix)).unwrap();
    let n = node::create_node("future-peer", &config).unwrap();
    // This test plays a peer built from a future contract: it created the service first.
    let _service = node::open_pubsub_versioned::<RobotState>(&n, &ROBOT_STATE, 99).unwrap();

    let ctl = controller(&prefix);
    let (status, stderr) = ctl
        .wait_exit(LIVENESS)
        .expect("rt-controller kept running against a schema-99 peer");
    assert!(
        !status.success(),
        "rt-controller exited successfully: {stderr}"
    );
    assert!(
        stderr.contains("schema version 99"),
        "message lacks the peer's version: {stderr}"
    );
    assert!(
        stderr.contains(&format!("schema version {}", ipc_types::SCHEMA_VERSION)),
        "message lacks our version: {stderr}"
    );
    assert!(
        stderr.contains(ROBOT_STATE.name),
        "message lacks the service: {stderr}"
    );
}

#[test]
fn a_killed_peer_is_noticed_cleaned_up_and_replaced() {
    let prefix = unique_prefix("restart");
    let mut obs = Observer::open(&prefix);
    let _world = world(&prefix);
    let _ctl = controller(&prefix);
    let mut per = perception(&prefix);
    let mut received = obs
        .wait_for(|s| s.corrections_received >= 5)
        .expect("no corrections before the first kill")
        .corrections_received;

    // More restarts than the correction service has publisher slots (2): each restarted
    // process must clean up its dead predecessor's ports or fail to start.
    for round in 0..3 {
        per.kill();
        // Nothing arrives any more: the count stands still. (With a model and a target, the
        // controller itself goes to a stale hold: tests/fault_drills.rs.)
        std::thread::sleep(Duration::from_millis(300));
        let a = obs.wait_for(|_| true).expect("status").corrections_received;
        std::thread::sleep(Duration::from_millis(300));
        let b = obs.wait_for(|_| true).expect("status").corrections_received;
        assert_eq!(
            a, b,
            "round {round}: corrections still arriving from a killed perception"
        );
        received = received.max(b);
        per = perception(&prefix);
        let before = received;
        let resumed = obs.wait_for(|s| s.corrections_received >= before + 5);
        received = resumed
            .unwrap_or_else(|| {
                panic!("round {round}: traffic did not resume after restarting perception")
            })
            .corrections_received;
    }

    // And the other way round: a killed controller is replaced, perception serves the new one.
    let cycles_at_kill = obs.status().map_or(u64::MAX, |s| s.cycles);
    drop(_ctl);
    let _ctl2 = controller(&prefix);
    // A fresh controller counts cycles from zero: that tells its status from the old one's.
    obs.wait_for(|s| s.cycles < cycles_at_kill && s.corrections_received >= 5)
        .expect("a restarted controller got no corrections from the running perception");
}
