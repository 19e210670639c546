//! The F/T sensors over CAN: `hal::can::CanFt` against simulated ATI sensors on an in-memory
//! bus (`sim_hal::can`), over the lockstep world. This kernel has no SocketCAN; the real
//! socket is tested in `hal/tests/socketcan_vcan.rs` where a vcan interface exists.

use std::time::Duration;

use hal::CellBus;
use hal::can::{CanFt, CanFtConfig, CanFtError, Frame, ati};
use hal::cell::{ArmId, Cell};
use ipc_types::MAX_ARMS;
use ipc_types::bus::{BusInputs, BusOutputs};
use sim_hal::can::{MemoryCan, NodeFault, SensorsOnCan};
use sim_hal::contact::SpringContact;
use sim_hal::lockstep::LockstepCell;
use sim_hal::world::{World, WorldConfig};

const BASE: [u16; MAX_ARMS] = [0x100, 0x110];

type Chain = CanFt<SensorsOnCan<LockstepCell<SpringContact>>, MemoryCan>;

fn config() -> CanFtConfig {
    CanFtConfig {
        arms: 2,
        base_ids: BASE,
        scaling: [ati::Scaling::SIM; MAX_ARMS],
        receive_timeout: Duration::from_micros(500),
    }
}

fn chain() -> (Chain, MemoryCan) {
    let can = MemoryCan::cell(&BASE);
    let world = World::with_spring_contact(WorldConfig::default()).expect("world");
    let inner = SensorsOnCan {
        bus: LockstepCell::new(world),
        can: can.clone(),
    };
    (
        CanFt::new(inner, can.clone(), config()).expect("config"),
        can,
    )
}

fn exchange(bus: &mut Chain, seq: u64, inputs: &mut BusInputs) {
    let out = BusOutputs::new(seq, seq * 1_000_000);
    bus.exchange(&out, inputs).expect("exchange");
}

#[test]
fn conformance_over_can() {
    for arm in ArmId::ALL {
        let mut cell = Cell::new(chain().0);
        hal::conformance::drive_group(&mut cell, arm).expect("drive group with F/T on CAN");
        let mut cell = Cell::new(chain().0);
        // One noisy sample becomes the bias: 4 sigma of the default 0.05 N noise.
        hal::conformance::force_torque(&mut cell, arm, 0.2).expect("F/T over CAN");
    }
}

#[test]
fn the_wrench_over_can_is_the_sensors_sample_of_the_cycle() {
    let (mut bus, can) = chain();
    let mut inputs = BusInputs::new(0, 0);
    let mut changed = 0;
    let mut last = inputs.ft[0].wrench;
    for seq in 1..=200u64 {
        exchange(&mut bus, seq, &mut inputs);
        for a in 0..MAX_ARMS {
            // What the sensor held when the request reached it, to one count.
            let want = can.with_node(a, |n| *n.reading());
            let got = &inputs.ft[a].wrench;
            for k in 0..3 {
                assert!((got.force_n[k] - want.wrench.force_n[k]).abs() <= 0.005 + 1e-12);
                assert!((got.torque_nm[k] - want.wrench.torque_nm[k]).abs() <= 0.00005 + 1e-12);
            }
            assert_eq!(
                inputs.ft[a].sample_counter, seq as u32,
                "one sample a cycle"
            );
            assert_eq!(inputs.ft[a].status, 0);
        }
        if inputs.ft[0].wrench != last {
            changed += 1;
        }
        last = inputs.ft[0].wrench;
    }
    assert_eq!(bus.stats().complete, 200);
    assert_eq!(bus.stats().failed, 0);
    assert_eq!(can.sent(), 400, "one request per sensor and cycle");
    // The world's F/T noise makes every sample differ: the comparison followed real readings.
    assert!(changed > 150, "{changed} of 200 samples changed");
}

#[test]
fn a_silent_sensor_freezes_its_own_reading_only_and_is_named() {
    let (mut bus, can) = chain();
    let mut inputs = BusInputs::new(0, 0);
    for seq in 1..=5 {
        exchange(&mut bus, seq, &mut inputs);
    }
    can.with_node(1, |n| n.fault = NodeFault::Silent);
    for seq in 6..=10 {
        exchange(&mut bus, seq, &mut inputs);
    }
    // Arm A's sensor kept counting, arm B's froze at its last sample: the controller's F/T
    // supervision faults on a frozen counter; the drives' feedback came through every cycle.
    assert_eq!(inputs.ft[0].sample_counter, 10);
    assert_eq!(inputs.ft[1].sample_counter, 5);
    assert_eq!(inputs.applied_seq, 10);
    assert_eq!(bus.stats().failed, 5);
    let e = bus.last_error().expect("an error was kept");
    let msg = e.to_string();
    assert!(
        matches!(
            e,
            CanFtError::Timeout {
                arm: 1,
                base_id: 0x110,
                ..
            }
        ),
        "{msg}"
    );
    assert!(
        msg.contains("arm 1") && msg.contains("0x110") && msg.contains("both replies"),
        "{msg}"
    );
    assert_eq!(hal::Error::kind(e), hal::ErrorKind::Timeout);
    // It speaks again: its counter moves on.
    can.with_node(1, |n| n.fault = NodeFault::None);
    exchange(&mut bus, 11, &mut inputs);
    assert_eq!(inputs.ft[1].sample_counter, 6);
}

#[test]
fn a_short_reply_is_a_protocol_error_naming_the_frame() {
    let (mut bus, can) = chain();
    let mut inputs = BusInputs::new(0, 0);
    exchange(&mut bus, 1, &mut inputs);
    can.with_node(0, |n| n.fault = NodeFault::ShortReply);
    exchange(&mut bus, 2, &mut inputs);
    let e = bus.last_error().expect("error");
    assert_eq!(hal::Error::kind(e), hal::ErrorKind::Protocol);
    let msg = e.to_string();
    assert!(
        msg.contains("arm 0") && msg.contains("0x106") && msg.contains("6 bytes, expected 8"),
        "{msg}"
    );
    assert_eq!(
        inputs.ft[0].sample_counter, 1,
        "the malformed sample was not taken"
    );
    assert_eq!(inputs.ft[1].sample_counter, 2, "the other sensor's was");
}

#[test]
fn replies_left_over_from_an_earlier_cycle_are_dropped_not_taken() {
    let (mut bus, can) = chain();
    let mut inputs = BusInputs::new(0, 0);
    exchange(&mut bus, 1, &mut inputs);
    let before = inputs.ft[0];
    // A late reply pair of arm A's sensor with a made-up reading sits in the queue.
    let late = ati::Sample {
        counts: [9999; 6],
        status: 0,
        sample_counter: 777,
    }
    .encode(BASE[0]);
    for f in late {
        can.inject(f);
    }
    can.inject(Frame::new(0x701, &[0x05]).expect("a heartbeat"));
    exchange(&mut bus, 2, &mut inputs);
    assert_eq!(bus.stats().stale_frames, 3);
    assert_eq!(inputs.ft[0].sample_counter, before.sample_counter + 1);
    assert!(
        inputs.ft[0].wrench.force_n[0] < 50.0,
        "the late reading was not taken"
    );
}

#[test]
fn the_sixteen_bit_counter_extends_across_its_wrap() {
    let (mut bus, can) = chain();
    let mut inputs = BusInputs::new(0, 0);
    can.with_node(0, |n| n.set_counter(65533));
    let mut counters = Vec::new();
    for seq in 1..=6 {
        exchange(&mut bus, seq, &mut inputs);
        counters.push(inputs.ft[0].sample_counter);
    }
    // 65534, 65535, 0, 1, ... on the wire; strictly one more every cycle in the image.
    assert!(
        counters.windows(2).all(|w| w[1] == w[0] + 1),
        "{counters:?}"
    );
    assert_eq!(counters[0], 65534);
}

#[test]
fn a_sensor_error_bit_reaches_the_process_image() {
    let (mut bus, can) = chain();
    let mut inputs = BusInputs::new(0, 0);
    exchange(&mut bus, 1, &mut inputs);
    can.with_node(1, |n| n.fault = NodeFault::GaugeError);
    exchange(&mut bus, 2, &mut inputs);
    assert_ne!(inputs.ft[1].status & ati::FT_INPUT_ERROR, 0);
    assert_eq!(inputs.ft[0].status & ati::FT_INPUT_ERROR, 0);
}

#[test]
fn the_sensors_bias_command_zeroes_what_they_read_now() {
    let (mut bus, can) = chain();
    let mut inputs = BusInputs::new(0, 0);
    for seq in 1..=5 {
        exchange(&mut bus, seq, &mut inputs);
    }
    let before = inputs.ft[0].wrench;
    assert!(before.force_n.iter().any(|v| v.abs() > 0.05), "{before:?}");
    bus.bias_sensors().expect("bias request");
    for seq in 6..=50 {
        exchange(&mut bus, seq, &mut inputs);
    }
    // What is left is the world's sensor noise (0.05 N sigma) around the bias taken.
    let after = inputs.ft[0].wrench;
    for k in 0..3 {
        assert!(
            (after.force_n[k]).abs() < 0.25,
            "component {k}: {} before, {} after the bias",
            before.force_n[k],
            after.force_n[k]
        );
    }
    assert_eq!(can.sent(), 2 * 50 + 2, "the two bias requests went out");
}

#[test]
fn a_one_arm_cell_polls_its_one_sensor_and_waits_for_no_other() {
    let can = MemoryCan::cell(&BASE[..1]);
    let world = World::with_spring_contact(WorldConfig {
        arms: 1,
        ..WorldConfig::default()
    })
    .expect("world");
    let inner = SensorsOnCan {
        bus: LockstepCell::new(world),
        can: can.clone(),
    };
    let cfg = CanFtConfig {
        arms: 1,
        ..config()
    };
    let mut bus = CanFt::new(inner, can.clone(), cfg).expect("config");
    let mut inputs = BusInputs::new(0, 0);
    for seq in 1..=50u64 {
        let mut out = BusOutputs::new(seq, seq * 1_000_000);
        out.arm_count = 1;
        bus.exchange(&out, &mut inputs).expect("exchange");
    }
    assert_eq!(inputs.arm_count, 1);
    assert_eq!(inputs.ft[0].sample_counter, 50, "one sample a cycle");
    assert_eq!(inputs.ft[1], Default::default(), "no arm B, no reading");
    // One request per cycle, to the one sensor; every exchange complete.
    assert_eq!(can.sent(), 50);
    assert_eq!(bus.stats().complete, 50);
    assert_eq!(bus.stats().failed, 0);
}
