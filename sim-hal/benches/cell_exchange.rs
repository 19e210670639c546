//! One cyclic exchange of the whole cell's process image, the controller's one bus call per
//! period, through the two transports the controller has, measured in the same run:
//!
//! - `ethercat_veth_soem`: `hal::ethercat::master::EthercatBus::exchange`, SOEM's LRW frame
//!   of 328 bytes out through a raw socket, over a veth pair in a network namespace, answered
//!   by the 14 emulated slaves on a thread, and back (no world step: the world runs apart),
//!   with distributed clocks: SYNC0 on the drives and the reference clock's FRMW datagram in
//!   every frame;
//! - `ethercat_veth_soem_no_dc`: the same on a line without distributed clocks (no FRMW), the
//!   exchange as it was before the clocks;
//! - `ethercat_segment_in_process`: the same frame through `Segment::process` alone, the
//!   emulator's share of the above;
//! - `sim_bus_iceoryx2_lockstep`: `hal::sim_bus::SimBusClient::exchange` in lockstep over
//!   iceoryx2 shared memory, the world stepping once (spring contact) on a thread before it
//!   answers;
//! - `world_step_spring`: that world step alone, so the sim bus's transport is the
//!   difference.
//!
//! Both far ends run at SCHED_FIFO 75 where permitted. The EtherCAT figures need root
//! (network namespace, raw sockets); without it they are skipped with a message.

use criterion::{Criterion, criterion_group, criterion_main};
use hal::cell::Cell;
use hal::ethercat::Scaling;
use hal::ethercat::master::{EthercatBus, MasterConfig};
use hal::sim_bus::{SimBusClient, SyncMode};
use ipc_types::bus::{BusInputs, BusOutputs};
use sim_hal::contact::SpringContact;
use sim_hal::ethercat::netns::{MASTER_IF, SLAVE_IF, VethNetns};
use sim_hal::ethercat::socket::RawSocket;
use sim_hal::ethercat::{Segment, SharedSegment, lock, serve};
use sim_hal::sim_bus::SimBusServer;
use sim_hal::world::{World, WorldConfig};
use std::hint::black_box;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

/// SCHED_FIFO at `priority` for the calling thread when permitted, for both transports' far
/// ends alike (a real slave answers in hardware; a starved thread would measure the
/// scheduler).
fn realtime(priority: i32) {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: a valid sched_param for the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        eprintln!(
            "emulator thread without SCHED_FIFO: {}",
            std::io::Error::last_os_error()
        );
    }
}

fn world() -> World<SpringContact> {
    World::with_spring_contact(WorldConfig::default()).expect("default world")
}

fn ethercat(c: &mut Criterion) {
    let ns = match VethNetns::create("bench") {
        Ok(ns) => Arc::new(ns),
        Err(why) => {
            eprintln!("ethercat benchmarks skipped: {why} (needs root and iproute2)");
            return;
        }
    };
    let segment: SharedSegment = Arc::new(Mutex::new(Segment::cell(Scaling::default())));
    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let (ns, segment, stop) = (Arc::clone(&ns), Arc::clone(&segment), Arc::clone(&stop));
        thread::spawn(move || {
            ns.enter().expect("enter the namespace");
            realtime(75);
            let socket = RawSocket::open(SLAVE_IF).expect("raw socket");
            serve(&socket, &segment, Instant::now(), &stop).expect("serve");
        })
    };
    // The measuring thread joins the namespace too (for the rest of this process: the sim bus
    // figures do not care, shared memory is not namespaced).
    ns.enter().expect("enter the namespace");
    let bus = EthercatBus::open(MasterConfig::sim(MASTER_IF)).expect("the segment reaches OP");
    let mut group = c.benchmark_group("cell_exchange");
    group.measurement_time(Duration::from_secs(5));
    let cell = bench_exchange(&mut group, "ethercat_veth_soem", Cell::new(bus));
    if let Some(dc) = cell.bus().dc_sync() {
        eprintln!("ethercat_veth_soem: {dc}");
    }
    drop(cell);
    // The same line without clocks, the same master with them off.
    *lock(&segment) = Segment::cell(Scaling::default()).without_dc();
    let mut cfg = MasterConfig::sim(MASTER_IF);
    cfg.distributed_clocks = false;
    let bus = EthercatBus::open(cfg).expect("the line without DC reaches OP");
    drop(bench_exchange(
        &mut group,
        "ethercat_veth_soem_no_dc",
        Cell::new(bus),
    ));
    let mut seg = lock(&segment).clone();
    let frame = cyclic_frame();
    let mut f = frame.clone();
    group.bench_function("ethercat_segment_in_process", |b| {
        b.iter(|| {
            f.copy_from_slice(&frame);
            black_box(seg.process(&mut f, 0).expect("ecat"))
        })
    });
    group.finish();
    stop.store(true, Ordering::Relaxed);
    let _ = server.join();
}

/// Times `cell`'s exchange as `name` and says how many frames came back late; returns the cell.
fn bench_exchange(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    mut cell: Cell<EthercatBus>,
) -> Cell<EthercatBus> {
    let (mut k, mut late) = (0u64, 0u64);
    group.bench_function(name, |b| {
        b.iter(|| {
            k += 1;
            // A frame later than the 500 us budget counts as lost, as in the loop.
            if cell.exchange(k).is_err() {
                late += 1;
            }
            black_box(cell.inputs().drives[0][0].statusword)
        })
    });
    eprintln!("{name}: {late} of {k} frames not back within 500 us");
    cell
}

/// An LRW frame shaped as SOEM's cyclic one for this cell: outputs 0..96, inputs 96..328.
fn cyclic_frame() -> Vec<u8> {
    let len = 96 + 232;
    let mut body = vec![12u8, 0, 0, 0, 0, 0];
    body.extend_from_slice(&(len as u16).to_le_bytes());
    body.extend_from_slice(&[0, 0]);
    body.extend(std::iter::repeat_n(0u8, len + 2));
    let mut f = vec![0xFF; 6];
    f.extend_from_slice(&[0x01; 6]);
    f.extend_from_slice(&0x88A4u16.to_be_bytes());
    f.extend_from_slice(&((body.len() as u16) | 0x1000).to_le_bytes());
    f.extend_from_slice(&body);
    f
}

fn sim_bus(c: &mut Criterion) {
    let prefix = format!("vsb_{}", std::process::id());
    let config = ipc_types::node::config(Some(&prefix)).expect("iceoryx2 config");
    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let (config, stop) = (config.clone(), Arc::clone(&stop));
        thread::spawn(move || {
            realtime(75);
            let mut server = SimBusServer::open(&config, "bench-world").expect("server");
            let mut w = world();
            while !stop.load(Ordering::Relaxed) {
                if !server.serve_lockstep(&mut w).expect("serve") {
                    std::hint::spin_loop();
                }
            }
        })
    };
    let client = SimBusClient::open(
        &config,
        "bench-controller",
        SyncMode::Lockstep,
        Duration::from_millis(100),
    )
    .expect("client");
    let mut cell = Cell::new(client);
    let mut group = c.benchmark_group("cell_exchange");
    group.measurement_time(Duration::from_secs(5));
    let mut k = 0u64;
    group.bench_function("sim_bus_iceoryx2_lockstep", |b| {
        b.iter(|| {
            k += 1;
            cell.exchange(k).expect("exchange");
            black_box(cell.inputs().drives[0][0].statusword)
        })
    });
    let mut w = world();
    let outputs = BusOutputs::new(1, 0);
    let mut inputs = BusInputs::new(0, 0);
    group.bench_function("world_step_spring", |b| {
        b.iter(|| {
            w.step(Some(black_box(&outputs)));
            w.sample(&mut inputs);
            black_box(inputs.drives[0][0].statusword)
        })
    });
    group.finish();
    stop.store(true, Ordering::Relaxed);
    let _ = server.join();
}

criterion_group!(benches, ethercat, sim_bus);
criterion_main!(benches);
