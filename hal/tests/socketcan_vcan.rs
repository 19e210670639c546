//! `hal::can::CanFt` over a real SocketCAN interface: a sensor thread answers ATI's requests
//! on a second raw socket of the same interface. Needs a CAN interface (`vcan0`, or
//! `VSERVO_CAN_IFACE`): `ip link add dev vcan0 type vcan && ip link set vcan0 up`. Where
//! there is none (this project's build machines: no vcan module, no AF_CAN) the test says so
//! and passes, unless `VSERVO_REQUIRE_CAN=1` makes that a failure.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use hal::CellBus;
use hal::can::socket::SocketCan;
use hal::can::{CanFt, CanFtConfig, CanTransport, ati};
use ipc_types::bus::{BusInputs, BusOutputs};
use ipc_types::{MAX_ARMS, Wrench};

const BASE: [u16; MAX_ARMS] = [0x100, 0x110];

/// The drive side of this test: nothing on it.
struct NoDrives;

impl CellBus for NoDrives {
    type Error = hal::ErrorKind;
    fn exchange(&mut self, o: &BusOutputs, i: &mut BusInputs) -> Result<(), hal::ErrorKind> {
        i.applied_seq = o.seq;
        i.stamp_ns = o.stamp_ns;
        Ok(())
    }
}

fn wrench(a: usize) -> Wrench {
    let s = if a == 0 { 1.0 } else { -1.0 };
    Wrench {
        force_n: [1.5 * s, -2.25, 10.0 * s],
        torque_nm: [0.0125, -0.05 * s, 0.067],
    }
}

#[test]
fn the_sensors_answer_over_a_real_can_socket() {
    let iface = std::env::var("VSERVO_CAN_IFACE").unwrap_or_else(|_| "vcan0".to_owned());
    let cfg = CanFtConfig {
        arms: 2,
        base_ids: BASE,
        scaling: [ati::Scaling::SIM; MAX_ARMS],
        // A thread on a shared machine answers: generous, this is no timing test.
        receive_timeout: Duration::from_millis(200),
    };
    let master = match SocketCan::open(&iface, &cfg.reply_ids()) {
        Ok(s) => s,
        Err(e) => {
            let msg = format!(
                "no CAN interface to test on: {e} (this kernel may lack the vcan module and AF_CAN; the CAN logic is tested against simulated sensors in sim-hal/tests/can_ft.rs)"
            );
            if std::env::var("VSERVO_REQUIRE_CAN").as_deref() == Ok("1") {
                panic!("VSERVO_REQUIRE_CAN=1: {msg}");
            }
            eprintln!("skipping: {msg}");
            return;
        }
    };
    let mut sensor = SocketCan::open(&iface, &BASE).expect("the sensors' socket");
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let sensors = std::thread::spawn(move || {
        let mut counter = [0u16; MAX_ARMS];
        while !stop2.load(Ordering::Relaxed) {
            let Some(f) = sensor.recv(Duration::from_millis(50)).expect("recv") else {
                continue;
            };
            let Some(a) = BASE.iter().position(|b| *b == f.id()) else {
                continue;
            };
            if f.data() != [ati::REQUEST_SAMPLE] {
                continue;
            }
            counter[a] = counter[a].wrapping_add(1);
            let s = ati::Sample::from_wrench(&wrench(a), &ati::Scaling::SIM, 0, counter[a]);
            for r in s.encode(BASE[a]) {
                sensor.send(&r).expect("send");
            }
        }
    });
    let mut bus = CanFt::new(NoDrives, master, cfg).expect("config");
    let mut inputs = BusInputs::new(0, 0);
    for seq in 1..=100u64 {
        bus.exchange(&BusOutputs::new(seq, seq), &mut inputs)
            .expect("exchange");
    }
    stop.store(true, Ordering::Relaxed);
    sensors.join().expect("sensor thread");
    assert_eq!(bus.stats().failed, 0, "{:?}", bus.last_error());
    for a in 0..MAX_ARMS {
        assert_eq!(inputs.ft[a].sample_counter, 100);
        let (got, want) = (inputs.ft[a].wrench, wrench(a));
        for k in 0..3 {
            assert!((got.force_n[k] - want.force_n[k]).abs() <= 0.005);
            assert!((got.torque_nm[k] - want.torque_nm[k]).abs() <= 0.00005);
        }
    }
}
