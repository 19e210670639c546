//! The world behind the iceoryx2 sim bus: the same conformance checks as in process, and
//! cross-process lockstep giving the very same inputs as `LockstepCell`.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread;
use std::time::Duration;

use hal::cell::{ArmId, Cell};
use hal::sim_bus::{SimBusClient, SyncMode};
use hal::{CellBus, DriveGroup, PowerRequest};
use ipc_types::NUM_JOINTS;
use ipc_types::bus::BusInputs;
use sim_hal::contact::SpringContact;
use sim_hal::lockstep::LockstepCell;
use sim_hal::sim_bus::SimBusServer;
use sim_hal::world::{World, WorldConfig};

/// A process group of its own per test, so parallel tests never share services.
fn prefix(test: &str) -> String {
    format!("vsimbus_{}_{test}_", std::process::id())
}

/// Runs a lockstep server on its own thread until the returned flag is set; the join
/// handle gives the world back.
fn spawn_server(
    prefix: String,
    cfg: WorldConfig,
) -> (Arc<AtomicBool>, thread::JoinHandle<World<SpringContact>>) {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let handle = thread::spawn(move || {
        let config = ipc_types::node::config(Some(&prefix)).expect("config");
        let mut server = SimBusServer::open(&config, "world").expect("server");
        let mut world = World::with_spring_contact(cfg).expect("world");
        while !flag.load(Ordering::Relaxed) {
            if !server.serve_lockstep(&mut world).expect("serve") {
                thread::yield_now();
            }
        }
        world
    });
    (stop, handle)
}

fn client(prefix: &str) -> SimBusClient {
    let config = ipc_types::node::config(Some(prefix)).expect("config");
    // Generous: a loaded CI machine may deschedule the server thread for a while.
    SimBusClient::open(
        &config,
        "controller",
        SyncMode::Lockstep,
        Duration::from_secs(5),
    )
    .expect("client")
}

#[test]
fn conformance_over_the_sim_bus() {
    let p = prefix("conf");
    for arm in ArmId::ALL {
        let (stop, server) = spawn_server(format!("{p}{}", arm.index()), WorldConfig::default());
        let mut cell = Cell::new(client(&format!("{p}{}", arm.index())));
        hal::conformance::drive_group(&mut cell, arm).expect("drive group over sim bus");
        hal::conformance::force_torque(&mut cell, arm, 0.2).expect("F/T over sim bus");
        stop.store(true, Ordering::Relaxed);
        server.join().expect("server thread");
    }
}

fn command(cell: &mut Cell<impl CellBus>, k: u64) {
    for arm in ArmId::ALL {
        let mut view = cell.arm(arm);
        view.request_power(PowerRequest::Enable).expect("stage");
        let t = k as f64 * 1e-3;
        let qd: [f64; NUM_JOINTS] =
            core::array::from_fn(|j| 0.05 * (t * (1.0 + j as f64) + arm.index() as f64).sin());
        view.command_velocity(&qd).expect("stage");
    }
}

#[test]
fn ipc_lockstep_matches_in_process_lockstep_bit_for_bit() {
    let cfg = WorldConfig {
        seed: 21,
        ..WorldConfig::default()
    };
    let n = 400;
    let mut local = Cell::new(LockstepCell::new(
        World::with_spring_contact(cfg.clone()).expect("world"),
    ));
    let mut expect: Vec<BusInputs> = Vec::new();
    for k in 0..n {
        command(&mut local, k);
        local.exchange(k * 1_000_000).expect("exchange");
        expect.push(*local.inputs());
    }

    let p = prefix("bits");
    let (stop, server) = spawn_server(p.clone(), cfg);
    let mut remote = Cell::new(client(&p));
    for k in 0..n {
        command(&mut remote, k);
        remote.exchange(k * 1_000_000).expect("exchange");
        let got = remote.inputs();
        let want = &expect[k as usize];
        assert_eq!(got.stamp_ns, want.stamp_ns, "cycle {k}");
        for a in 0..2 {
            for j in 0..NUM_JOINTS {
                assert_eq!(
                    got.drives[a][j].position_rad.to_bits(),
                    want.drives[a][j].position_rad.to_bits(),
                    "cycle {k} arm {a} joint {j}"
                );
                assert_eq!(got.drives[a][j].statusword, want.drives[a][j].statusword);
            }
            assert_eq!(
                got.ft[a].wrench.to_array().map(f64::to_bits),
                want.ft[a].wrench.to_array().map(f64::to_bits)
            );
        }
    }
    stop.store(true, Ordering::Relaxed);
    let world = server.join().expect("server thread");
    let local_world = local.into_bus().into_world();
    for arm in ArmId::ALL {
        assert_eq!(
            world.flange_pose_base(arm).to_array().map(f64::to_bits),
            local_world
                .flange_pose_base(arm)
                .to_array()
                .map(f64::to_bits)
        );
    }
}

#[test]
fn client_times_out_without_a_world() {
    let p = prefix("none");
    let config = ipc_types::node::config(Some(&p)).expect("config");
    let mut bus =
        SimBusClient::open(&config, "lonely", SyncMode::Latest, Duration::ZERO).expect("client");
    let mut inputs = BusInputs::new(0, 0);
    let before = inputs;
    let err = bus
        .exchange(&ipc_types::bus::BusOutputs::new(1, 0), &mut inputs)
        .expect_err("nobody answers");
    assert_eq!(hal::Error::kind(&err), hal::ErrorKind::Timeout);
    assert_eq!(inputs, before);
}

#[test]
fn a_latest_mode_client_keeps_the_last_inputs_through_a_silence_and_records_its_length() {
    let p = prefix("silence");
    let config = ipc_types::node::config(Some(&p)).expect("config");
    let mut bus = SimBusClient::open(
        &config,
        "controller",
        SyncMode::Latest,
        Duration::from_secs(5),
    )
    .expect("client");
    // The test is the world: it publishes inputs when it likes.
    let node = ipc_types::node::create_node("world", &config).expect("node");
    let service =
        ipc_types::node::open_pubsub::<BusInputs>(&node, &ipc_types::services::SIM_BUS_INPUTS)
            .expect("service");
    let world = ipc_types::node::publisher(&service, &ipc_types::services::SIM_BUS_INPUTS)
        .expect("publisher");
    let outputs = ipc_types::bus::BusOutputs::new(1, 0);
    let mut inputs = BusInputs::new(0, 0);
    let exchange_until_fresh = |bus: &mut SimBusClient, inputs: &mut BusInputs, stamp: u64| {
        let end = std::time::Instant::now() + Duration::from_secs(5);
        while inputs.stamp_ns != stamp {
            bus.exchange(&outputs, inputs).expect("within the budget");
            assert!(
                std::time::Instant::now() < end,
                "inputs {stamp} never arrived"
            );
            thread::sleep(Duration::from_millis(1));
        }
    };
    ipc_types::node::publish(&world, &BusInputs::new(1, 1)).expect("publish");
    exchange_until_fresh(&mut bus, &mut inputs, 1);
    assert_eq!(
        bus.longest_silence(),
        Duration::ZERO,
        "one fresh input: no silence yet"
    );
    thread::sleep(Duration::from_millis(40));
    // Within the budget, a cycle with nothing new keeps the last inputs.
    bus.exchange(&outputs, &mut inputs)
        .expect("within the budget");
    assert_eq!(inputs.stamp_ns, 1);
    ipc_types::node::publish(&world, &BusInputs::new(2, 2)).expect("publish");
    exchange_until_fresh(&mut bus, &mut inputs, 2);
    let silence = bus.longest_silence();
    assert!(
        silence >= Duration::from_millis(40) && silence < Duration::from_secs(5),
        "{silence:?}"
    );
}

#[test]
fn real_time_world_serves_a_latest_mode_client() {
    let p = prefix("rt");
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let server_prefix = p.clone();
    let server = thread::spawn(move || {
        let config = ipc_types::node::config(Some(&server_prefix)).expect("config");
        let mut server = SimBusServer::open(&config, "world").expect("server");
        let mut world = World::with_spring_contact(WorldConfig::default()).expect("world");
        let mut frames = 0u64;
        let stats = server
            .run_realtime(&mut world, &flag, |w| {
                if w.take_camera_tick().is_some() {
                    frames += 1;
                }
            })
            .expect("run");
        (stats, frames, world)
    });
    let config = ipc_types::node::config(Some(&p)).expect("config");
    // A wide budget: the point is freshness, not timing, on a shared machine.
    let bus = SimBusClient::open(
        &config,
        "controller",
        SyncMode::Latest,
        Duration::from_secs(2),
    )
    .expect("client");
    let mut cell = Cell::new(bus);
    // The world is free-running: each exchange takes the newest inputs without waiting, so a
    // cycle may see the same inputs again, never older ones.
    let mut last = 0;
    let mut fresh = 0;
    let mut k = 0u64;
    while fresh < 200 {
        k += 1;
        thread::sleep(Duration::from_micros(500));
        match cell.exchange(k) {
            Ok(()) => {}
            // Until the world's first inputs arrive, the cell has never been heard from.
            Err(_) if last == 0 => continue,
            Err(e) => panic!("the real-time world went silent: {e:?}"),
        }
        if fresh == 1 {
            cell.arm(ArmId::A)
                .request_power(PowerRequest::Enable)
                .expect("stage");
        }
        let stamp = cell.inputs().stamp_ns;
        assert!(stamp >= last, "stamps never go back: {stamp} after {last}");
        if stamp > last {
            fresh += 1;
        }
        last = stamp;
    }
    assert_eq!(
        cell.arm(ArmId::A).feedback().expect("fb").state,
        ipc_types::DriveState::Enabled
    );
    stop.store(true, Ordering::Relaxed);
    let (stats, frames, world) = server.join().expect("server thread");
    assert!(stats.ticks >= 200, "{stats:?}");
    // The camera clock follows simulated time, whatever the pacing achieved.
    assert_eq!(frames, world.time_ns() * 60 / 1_000_000_000 + 1);
}
