//! Every message type goes through a real iceoryx2 service and comes out byte for byte unchanged.
//!
//! The values are random bit patterns: every field of every type is an integer or a float (no
//! `bool`, no Rust `enum`, no implicit padding, see the size assertions), so any bit pattern is
//! a valid value, NaN payloads and reserved bytes included.
#![cfg(feature = "node")]

use iceoryx2::prelude::{Node, ZeroCopySend};
use ipc_types::bus::{BusInputs, BusOutputs};
use ipc_types::node::{self, Svc};
use ipc_types::services::{CAMERA_FRAME, CONTROLLER_COMMAND, PubSubSpec};
use ipc_types::*;
use proptest::prelude::*;
use std::fmt::Debug;
use std::sync::atomic::{AtomicU32, Ordering};

fn bytes_of<T>(v: &T) -> &[u8] {
    // SAFETY: T is one of the contract's plain-old-data types; reading its bytes is sound.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), size_of::<T>()) }
}

fn random<T: Copy>(rng: &mut impl FnMut() -> u8) -> T {
    let mut v = std::mem::MaybeUninit::<T>::uninit();
    // SAFETY: every bit pattern is a valid T for the contract's types (see module docs).
    unsafe {
        let p = v.as_mut_ptr().cast::<u8>();
        for i in 0..size_of::<T>() {
            p.add(i).write(rng());
        }
        v.assume_init()
    }
}

fn rng_from(seed: u64) -> impl FnMut() -> u8 {
    let mut s = seed | 1;
    move || {
        // xorshift64*: a throwaway byte source, not a quality RNG.
        s ^= s >> 12;
        s ^= s << 25;
        s ^= s >> 27;
        (s.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 56) as u8
    }
}

fn test_node() -> Node<Svc> {
    static N: AtomicU32 = AtomicU32::new(0);
    let prefix = format!(
        "vst_rt_{}_{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    );
    let config = node::config(Some(&prefix)).unwrap();
    node::create_node("roundtrip", &config).unwrap()
}

fn pubsub_roundtrip<T>(name: &'static str, value: T)
where
    T: Copy + Debug + ZeroCopySend + 'static,
{
    let n = test_node();
    let spec = PubSubSpec {
        name,
        ..services::ROBOT_STATE
    };
    let service = node::open_pubsub::<T>(&n, &spec).unwrap();
    let publisher = node::publisher(&service, &spec).unwrap();
    let subscriber = node::subscriber(&service, &spec, 1).unwrap();
    node::publish(&publisher, &value).unwrap();
    let got = node::newest(&subscriber, 4)
        .unwrap()
        .expect("sample delivered");
    assert_eq!(
        bytes_of(&got),
        bytes_of(&value),
        "{name} changed in transit"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]

    #[test]
    fn robot_state(seed: u64) {
        pubsub_roundtrip::<RobotState>("t/robot_state", random(&mut rng_from(seed)));
    }

    #[test]
    fn pose_correction(seed: u64) {
        pubsub_roundtrip::<PoseCorrection>("t/pose_correction", random(&mut rng_from(seed)));
    }

    #[test]
    fn image_features(seed: u64) {
        pubsub_roundtrip::<ImageFeatures>("t/image_features", random(&mut rng_from(seed)));
    }

    #[test]
    fn controller_status(seed: u64) {
        pubsub_roundtrip::<ControllerStatus>("t/controller_status", random(&mut rng_from(seed)));
    }

    #[test]
    fn sim_truth(seed: u64) {
        pubsub_roundtrip::<SimTruth>("t/sim_truth", random(&mut rng_from(seed)));
    }

    #[test]
    fn bus_outputs(seed: u64) {
        pubsub_roundtrip::<BusOutputs>("t/bus_outputs", random(&mut rng_from(seed)));
    }

    #[test]
    fn bus_inputs(seed: u64) {
        pubsub_roundtrip::<BusInputs>("t/bus_inputs", random(&mut rng_from(seed)));
    }

    #[test]
    fn camera_frame(seed: u64, width in 1u32..640, height in 1u32..480) {
        let mut rng = rng_from(seed);
        let mut header: FrameHeader = random(&mut rng);
        header.stride = width;
        header.height = height;
        let pixels: Vec<u8> = (0..header.payload_len()).map(|_| rng()).collect();

        let n = test_node();
        let service = node::open_frames(&n, &CAMERA_FRAME).unwrap();
        let publisher = service.publisher_builder().initial_max_slice_len(services::MAX_FRAME_BYTES).create().unwrap();
        let subscriber = service.subscriber_builder().create().unwrap();
        let mut sample = publisher.loan_slice_uninit(pixels.len()).unwrap();
        *sample.user_header_mut() = header;
        sample.write_from_slice(&pixels).send().unwrap();
        let got = subscriber.receive().unwrap().expect("frame delivered");
        prop_assert_eq!(bytes_of(got.user_header()), bytes_of(&header));
        prop_assert_eq!(got.payload(), &pixels[..]);
    }

    #[test]
    fn operator_command_and_reply(seed: u64) {
        let mut rng = rng_from(seed);
        let command: OperatorCommand = random(&mut rng);
        let reply: CommandReply = random(&mut rng);

        let n = test_node();
        let service = node::open_reqres::<OperatorCommand, CommandReply>(&n, &CONTROLLER_COMMAND).unwrap();
        let server = service.server_builder().create().unwrap();
        let client = service.client_builder().create().unwrap();
        let pending = client.send_copy(command).unwrap();
        let mut seen = None;
        let served = node::serve(&server, 4, |c| {
            seen = Some(*c);
            reply
        })
        .unwrap();
        prop_assert_eq!(served, 1);
        let seen = seen.expect("request delivered");
        prop_assert_eq!(bytes_of(&seen), bytes_of(&command));
        let got = pending.receive().unwrap().expect("reply delivered");
        prop_assert_eq!(bytes_of(&*got), bytes_of(&reply));
    }
}
