//! In-process iceoryx2 publish + receive of the two payloads the stack moves every cycle or
//! frame: a `RobotState` (616 B) and a 640x480 Mono8 camera frame (written in place).

use criterion::{Criterion, criterion_group, criterion_main};
use ipc_types::node;
use ipc_types::services::{CAMERA_FRAME, MAX_FRAME_BYTES, ROBOT_STATE};
use ipc_types::{FrameHeader, RobotState};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let prefix = format!("vbench_crit_{}", std::process::id());
    let config = node::config(Some(&prefix)).expect("config");
    let n = node::create_node("bench", &config).expect("node");

    let state_service = node::open_pubsub::<RobotState>(&n, &ROBOT_STATE).expect("state service");
    let state_tx = node::publisher(&state_service, &ROBOT_STATE).expect("publisher");
    let state_rx = node::subscriber(&state_service, &ROBOT_STATE, 1).expect("subscriber");
    let mut state = RobotState::new(0, 0);
    c.bench_function("iceoryx2/robot_state/publish+receive", |b| {
        b.iter(|| {
            state.seq += 1;
            node::publish(&state_tx, &state).expect("publish");
            black_box(node::newest(&state_rx, 2).expect("receive"))
        })
    });

    let frame_service = node::open_frames(&n, &CAMERA_FRAME).expect("frame service");
    let frame_tx = frame_service
        .publisher_builder()
        .initial_max_slice_len(MAX_FRAME_BYTES)
        .create()
        .expect("frame publisher");
    let frame_rx = frame_service
        .subscriber_builder()
        .create()
        .expect("frame subscriber");
    let pixels = vec![0x5au8; MAX_FRAME_BYTES];
    let mut seq = 0u64;
    let mut round = |write_all: bool| {
        seq += 1;
        let mut sample = frame_tx.loan_slice_uninit(MAX_FRAME_BYTES).expect("loan");
        *sample.user_header_mut() = FrameHeader::mono8(640, 480, seq, 0);
        let sample = if write_all {
            sample.write_from_slice(&pixels)
        } else {
            sample.payload_mut()[0].write(seq as u8);
            // SAFETY: the warm-up below wrote every byte of every pooled sample.
            unsafe { sample.assume_init() }
        };
        sample.send().expect("send");
        let got = frame_rx.receive().expect("receive").expect("frame");
        black_box(got.payload()[MAX_FRAME_BYTES - 1]);
    };
    for _ in 0..64 {
        round(true);
    }
    c.bench_function("iceoryx2/frame_640x480/publish+receive (in place)", |b| {
        b.iter(|| round(false))
    });
    c.bench_function(
        "iceoryx2/frame_640x480/publish+receive (+ one memcpy)",
        |b| b.iter(|| round(true)),
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
