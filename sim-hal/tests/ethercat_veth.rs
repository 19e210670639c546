//! SOEM, the real EtherCAT master, against the simulator's slave emulator over real Ethernet
//! frames on a veth pair inside a network namespace of its own.
//!
//! The master (`hal::ethercat::master::EthercatBus`) enumerates the 14 emulated slaves, reads
//! their SII, maps their PDOs, brings them to OP and cycles process data at 1 kHz while the
//! simulated world steps behind the emulator. One test runs the drives alone on the line and
//! the sensors on a simulated CAN bus (`hal::can::CanFt`), as a cell with CAN sensors does. Needs root (network namespaces, raw sockets)
//! and `ip` from iproute2; without them each test says why and passes without running, unless
//! `VSERVO_REQUIRE_ETHERCAT=1` makes that a failure. The drives have CoE mailboxes: the
//! master sizes their process data from their mapping objects over SDO
//! (`tests/ethercat_coe.rs` tests the SDOs themselves).

use hal::can::{CanFt, CanFtConfig, ati};
use hal::cell::{ArmId, Cell, CellError};
use hal::ethercat::master::Layout;
use hal::ethercat::master::{EthercatBus, EthercatError, MasterConfig};
use hal::ethercat::{Scaling, SlaveIdentity};
use hal::{DriveGroup, ForceTorqueSensor, PowerRequest};
use ipc_types::DriveState;
use ipc_types::bus::BusInputs;
use sim_hal::can::MemoryCan;
use sim_hal::drive::ERR_WATCHDOG;
use sim_hal::ethercat::esc::{al, al_code};
use sim_hal::ethercat::netns::{MASTER_IF, SLAVE_IF, VethNetns};
use sim_hal::ethercat::socket::RawSocket;
use sim_hal::ethercat::{Segment, SharedSegment, lock, serve};
use sim_hal::world::{World, WorldConfig};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

/// The slave side running: the emulator answering frames and the world stepping at 1 kHz.
struct SlaveSide {
    segment: SharedSegment,
    world: Arc<Mutex<World<sim_hal::contact::SpringContact>>>,
    stop: Arc<AtomicBool>,
    threads: Vec<thread::JoinHandle<()>>,
}

impl SlaveSide {
    fn start(ns: &Arc<VethNetns>) -> Self {
        Self::start_with(ns, Segment::cell(Scaling::default()), None)
    }

    /// `segment` answering frames; with `can`, the world's F/T readings also go to the
    /// simulated CAN sensors every step.
    fn start_with(ns: &Arc<VethNetns>, segment: Segment, can: Option<MemoryCan>) -> Self {
        Self::start_arms(ns, segment, can, ipc_types::MAX_ARMS)
    }

    /// As [`Self::start_with`], the world of `arms` arms.
    fn start_arms(
        ns: &Arc<VethNetns>,
        segment: Segment,
        can: Option<MemoryCan>,
        arms: usize,
    ) -> Self {
        let segment: SharedSegment = Arc::new(Mutex::new(segment));
        let world = Arc::new(Mutex::new(
            World::with_spring_contact(WorldConfig {
                arms,
                ..WorldConfig::default()
            })
            .expect("world"),
        ));
        let stop = Arc::new(AtomicBool::new(false));
        let epoch = Instant::now();
        let mut threads = Vec::new();
        {
            let (ns, segment, stop) = (Arc::clone(ns), Arc::clone(&segment), Arc::clone(&stop));
            threads.push(thread::spawn(move || {
                ns.enter().expect("enter the namespace");
                let socket = RawSocket::open(SLAVE_IF).expect("raw socket on the slave end");
                serve(&socket, &segment, epoch, &stop).expect("serve frames");
            }));
        }
        {
            let (segment, world, stop) =
                (Arc::clone(&segment), Arc::clone(&world), Arc::clone(&stop));
            threads.push(thread::spawn(move || {
                let mut inputs = BusInputs::new(0, 0);
                let mut next = Instant::now();
                while !stop.load(Ordering::Relaxed) {
                    let now = epoch.elapsed().as_nanos() as u64;
                    let outputs = lock(&segment).take_outputs(now);
                    {
                        let mut w = world.lock().expect("world");
                        w.step(outputs.as_ref());
                        w.sample(&mut inputs);
                    }
                    if let Some(can) = &can {
                        can.set_readings(&inputs.ft);
                    }
                    {
                        let mut s = lock(&segment);
                        s.set_inputs(&inputs);
                        s.tick(now);
                    }
                    next += Duration::from_millis(1);
                    thread::sleep(next.saturating_duration_since(Instant::now()));
                }
            }));
        }
        Self {
            segment,
            world,
            stop,
            threads,
        }
    }
}

impl Drop for SlaveSide {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn netns_or_skip(tag: &str) -> Option<Arc<VethNetns>> {
    match VethNetns::create(tag) {
        Ok(ns) => Some(Arc::new(ns)),
        Err(why) => {
            assert!(
                std::env::var("VSERVO_REQUIRE_ETHERCAT").as_deref() != Ok("1"),
                "VSERVO_REQUIRE_ETHERCAT=1 but no network namespace with a veth pair: {why}"
            );
            eprintln!(
                "skipped: no network namespace with a veth pair here ({why}); run as root with iproute2"
            );
            None
        }
    }
}

/// Runs `f` on a thread inside the namespace.
fn in_netns<T: Send + 'static>(ns: &Arc<VethNetns>, f: impl FnOnce() -> T + Send + 'static) -> T {
    ns.run_inside(f).expect("master thread")
}

/// The simulator's master settings with a receive budget for a loaded test machine: these
/// tests check what the frames carry, not how fast they come back (that is the
/// `cell_exchange` benchmark's).
fn master(interface: &str) -> MasterConfig {
    let mut cfg = MasterConfig::sim(interface);
    cfg.receive_timeout = Duration::from_millis(50);
    cfg
}

/// Exchanges every millisecond for `d`, calling `each` after every exchange.
fn cycle(cell: &mut Cell<EthercatBus>, d: Duration, mut each: impl FnMut(&mut Cell<EthercatBus>)) {
    let t0 = Instant::now();
    let mut next = t0;
    let mut k = 0u64;
    while t0.elapsed() < d {
        k += 1;
        cell.exchange(k * 1_000_000).expect("process data exchange");
        each(cell);
        next += Duration::from_millis(1);
        thread::sleep(next.saturating_duration_since(Instant::now()));
    }
}

/// Opens the line and enables arm A's drives, cycling 300 ms.
fn arm_a_enabled(cfg: MasterConfig) -> Cell<EthercatBus> {
    let mut cell = Cell::new(EthercatBus::open(cfg).expect("OP"));
    cell.arm(ArmId::A)
        .request_power(PowerRequest::Enable)
        .expect("stage");
    cycle(&mut cell, Duration::from_millis(300), |_| {});
    assert_eq!(cell.arm(ArmId::A).group_state(), DriveState::Enabled);
    cell
}

#[test]
fn soem_brings_the_emulated_cell_to_op_and_drives_a_joint() {
    let Some(ns) = netns_or_skip("op") else {
        return;
    };
    let slaves = SlaveSide::start(&ns);
    let (q_fb, counter_delta, fz) = in_netns(&ns, || {
        let bus = EthercatBus::open(master(MASTER_IF)).expect("bring the segment to OP");
        assert_eq!(
            bus.expected_wkc(),
            12 * 3 + 2,
            "12 drives read and write, 2 sensors read"
        );
        let mut cell = Cell::new(bus);
        cell.arm(ArmId::A)
            .request_power(PowerRequest::Enable)
            .expect("stage");
        cell.arm(ArmId::B)
            .request_power(PowerRequest::Enable)
            .expect("stage");
        cycle(&mut cell, Duration::from_millis(300), |_| {});
        for arm in ArmId::ALL {
            assert_eq!(cell.arm(arm).group_state(), DriveState::Enabled, "{arm:?}");
        }
        let c0 = cell.arm(ArmId::A).reading().expect("ft").sample_counter;
        // Wrist joint of arm A at 0.2 rad/s for 0.5 s, every other joint held.
        let mut qd = [0.0; 6];
        qd[5] = 0.2;
        let q0 = cell.arm(ArmId::A).feedback().expect("fb").q_rad[5];
        cycle(&mut cell, Duration::from_millis(500), |c| {
            c.arm(ArmId::A).command_velocity(&qd).expect("stage");
        });
        cycle(&mut cell, Duration::from_millis(100), |c| {
            c.arm(ArmId::A).command_velocity(&[0.0; 6]).expect("stage");
        });
        let fb = cell.arm(ArmId::A).feedback().expect("fb");
        let ft = cell.arm(ArmId::A).reading().expect("ft");
        assert!(
            fb.q_rad[5] - q0 > 0.05,
            "the wrist moved: {} -> {}",
            q0,
            fb.q_rad[5]
        );
        cell.bus_mut().check_states().expect("every slave in OP");
        // Stamped in the bus clock every process shares (CLOCK_MONOTONIC).
        let stamp = cell.inputs().stamp_ns;
        let now = hal::monotonic_ns();
        assert!(
            stamp <= now && now - stamp < 1_000_000_000,
            "stamp {stamp}, now {now}"
        );
        (
            fb.q_rad,
            ft.sample_counter.wrapping_sub(c0),
            ft.wrench.force_n[2],
        )
    });
    // What the master read is the world's truth, to the encoder's resolution.
    let w = slaves.world.lock().expect("world");
    let truth = w.true_q(ArmId::A);
    for j in 0..6 {
        assert!(
            (q_fb[j] - truth[j]).abs() < 1e-3,
            "joint {j}: {} vs {}",
            q_fb[j],
            truth[j]
        );
    }
    assert!(
        counter_delta > 100,
        "the sensor sampled {counter_delta} times"
    );
    assert!(fz.is_finite());
    let stats = lock(&slaves.segment).stats();
    assert_eq!(stats.unsupported, 0, "{stats:?}");
    assert!(stats.frames > 900, "{stats:?}");
}

#[test]
fn when_the_master_stops_cycling_the_sm_watchdog_drops_the_slaves_and_the_drives_fault() {
    let Some(ns) = netns_or_skip("wd") else {
        return;
    };
    let slaves = SlaveSide::start(&ns);
    let (state_err, codes) = in_netns(&ns, || {
        // Without the master's supervision, which would bring the slaves back (next test).
        let mut cfg = master(MASTER_IF);
        cfg.state_check_interval = Duration::ZERO;
        let mut cell = arm_a_enabled(cfg);
        // The controller stops: no frames for 300 ms (the SM watchdog is 100 ms).
        thread::sleep(Duration::from_millis(300));
        let err = cell
            .bus_mut()
            .check_states()
            .expect_err("dropped out of OP");
        cell.exchange(0).expect("inputs still come in SAFE-OP");
        (err, cell.arm(ArmId::A).error_codes())
    });
    match state_err {
        EthercatError::State {
            position,
            state,
            al_status_code,
            ..
        } => {
            assert_eq!(position, 1, "the first drive");
            assert_eq!(state, u16::from(al::SAFE_OP | al::ERROR));
            assert_eq!(al_status_code, al_code::SM_WATCHDOG);
        }
        other => panic!("expected a state error, got {other}"),
    }
    assert!(
        codes.iter().all(|&c| c == ERR_WATCHDOG),
        "drive error codes {codes:x?}"
    );
    assert!(lock(&slaves.segment).stats().watchdog_expiries >= 12);
}

#[test]
fn a_slave_dropped_by_its_watchdog_is_brought_back_to_op_and_a_reset_re_enables_the_drives() {
    let Some(ns) = netns_or_skip("rc") else {
        return;
    };
    let slaves = SlaveSide::start(&ns);
    let (found, recovered_after, stats, group_after_recovery, group_after_reset) =
        in_netns(&ns, || {
            let mut cell = arm_a_enabled(master(MASTER_IF));
            assert_eq!(cell.bus_mut().supervision().drops, 0, "a healthy line");
            assert!(cell.bus_mut().supervision().state_checks >= 2);
            // The loop stalls for 300 ms: every slave's SM watchdog (100 ms) drops it.
            thread::sleep(Duration::from_millis(300));
            // The next exchange's state check finds it and acknowledges the error; the
            // following ones request OP and check again until every slave is back.
            let found = cell.exchange(1).expect_err("a slave out of OP is an error");
            let mut recovered_after = None;
            for k in 0..200 {
                thread::sleep(Duration::from_millis(1));
                if cell.exchange(2 + k).is_ok() {
                    recovered_after = Some(k + 1);
                    break;
                }
            }
            let stats = cell.bus_mut().supervision();
            cell.bus_mut()
                .check_states()
                .expect("every slave in OP again");
            // Back in OP the drives still hold their latched watchdog fault: nothing moves
            // until the fault is reset, then they enable again.
            let group_after_recovery = cell.arm(ArmId::A).group_state();
            cell.arm(ArmId::A)
                .request_power(PowerRequest::FaultReset)
                .expect("stage");
            cycle(&mut cell, Duration::from_millis(100), |_| {});
            cell.arm(ArmId::A)
                .request_power(PowerRequest::Enable)
                .expect("stage");
            cycle(&mut cell, Duration::from_millis(300), |_| {});
            let group_after_reset = cell.arm(ArmId::A).group_state();
            (
                found,
                recovered_after,
                stats,
                group_after_recovery,
                group_after_reset,
            )
        });
    match found {
        CellError::Bus(EthercatError::State {
            position,
            state,
            al_status_code,
            ..
        }) => {
            assert_eq!(position, 1, "the first drive");
            assert_eq!(state, u16::from(al::SAFE_OP | al::ERROR));
            assert_eq!(al_status_code, al_code::SM_WATCHDOG);
        }
        other => panic!("expected a state error, got {other}"),
    }
    let n = recovered_after.expect("the line back in OP within 200 exchanges");
    assert!(
        n >= 1,
        "the acknowledgement and the OP request take an exchange each"
    );
    assert_eq!(stats.drops, 1);
    assert_eq!(stats.recoveries, 1);
    // Each of the 12 drives: its error acknowledged, then OP requested (the sensors have no
    // outputs, so no watchdog: they stayed in OP).
    assert!(stats.recovery_requests >= 24, "{stats:?}");
    assert_eq!(group_after_recovery, DriveState::Fault);
    assert_eq!(group_after_reset, DriveState::Enabled);
    assert!(lock(&slaves.segment).stats().watchdog_expiries >= 12);
}

#[test]
fn a_wrong_layout_is_refused_before_any_output_is_written() {
    let Some(ns) = netns_or_skip("id") else {
        return;
    };
    let _slaves = SlaveSide::start(&ns);
    let err = in_netns(&ns, || {
        let mut cfg = master(MASTER_IF);
        cfg.layout.ft_identity.product_code = 0x1234;
        EthercatBus::open(cfg).expect_err("wrong product code")
    });
    let msg = err.to_string();
    assert!(
        msg.contains("slave 13 (force/torque sensor)") && msg.contains("expected vendor"),
        "{msg}"
    );
}

#[test]
fn drives_on_ethercat_and_the_sensors_on_can() {
    let Some(ns) = netns_or_skip("can") else {
        return;
    };
    let can = MemoryCan::cell(&[0x100, 0x110]);
    let slaves = SlaveSide::start_with(
        &ns,
        Segment::drives_only(Scaling::default()),
        Some(can.clone()),
    );
    let can_master = can.clone();
    let (wkc, counters, wrench) = in_netns(&ns, move || {
        let mut cfg = master(MASTER_IF);
        cfg.layout = Layout::drives_only();
        let bus = EthercatBus::open(cfg).expect("a line of 12 drives to OP");
        let wkc = bus.expected_wkc();
        let ft = CanFtConfig {
            arms: 2,
            base_ids: [0x100, 0x110],
            scaling: [ati::Scaling::SIM; 2],
            receive_timeout: Duration::from_millis(50),
        };
        let mut cell = Cell::new(CanFt::new(bus, can_master, ft).expect("CAN config"));
        for arm in ArmId::ALL {
            cell.arm(arm)
                .request_power(PowerRequest::Enable)
                .expect("stage");
        }
        let t0 = Instant::now();
        let mut k = 0u64;
        while t0.elapsed() < Duration::from_millis(300) {
            k += 1;
            cell.exchange(k * 1_000_000).expect("exchange");
            thread::sleep(Duration::from_millis(1));
        }
        for arm in ArmId::ALL {
            assert_eq!(cell.arm(arm).group_state(), DriveState::Enabled, "{arm:?}");
        }
        assert_eq!(
            cell.bus().stats().failed,
            0,
            "{:?}",
            cell.bus().last_error()
        );
        let counters = ArmId::ALL.map(|a| cell.arm(a).reading().expect("ft").sample_counter);
        (wkc, counters, cell.inputs().ft[0].wrench)
    });
    assert_eq!(
        wkc,
        12 * 3,
        "12 drives read and write, no sensor on the line"
    );
    // One CAN sample per exchange (about 300), each the world's reading to one count.
    assert!(counters.iter().all(|c| *c > 100), "{counters:?}");
    // The simulated sensor's bias and noise: a real reading, not the zeros of no answer.
    assert!(wrench.force_n.iter().any(|v| *v != 0.0), "{wrench:?}");
    assert_eq!(lock(&slaves.segment).slaves().len(), 12);

    // A master that expects the sensors on the line refuses it, naming the count.
    let err = in_netns(&ns, || {
        EthercatBus::open(master(MASTER_IF)).expect_err("14 expected")
    });
    let msg = err.to_string();
    assert!(msg.contains("14") && msg.contains("12"), "{msg}");
}

#[test]
fn a_one_arm_line_of_six_drives_and_a_sensor_reaches_op_and_a_two_arm_layout_is_refused() {
    let Some(ns) = netns_or_skip("one") else {
        return;
    };
    let slaves = SlaveSide::start_arms(&ns, Segment::cell_of(1, Scaling::default()), None, 1);
    let (refused, wkc, arm_count, moved, counter_delta) = in_netns(&ns, || {
        // The simulator's two-arm layout against the seven slaves: refused at start-up.
        let refused = EthercatBus::open(master(MASTER_IF))
            .map(|_| ())
            .expect_err("a two-arm layout on a one-arm line")
            .to_string();
        let mut cfg = master(MASTER_IF);
        cfg.layout = Layout::sim(1);
        let bus = EthercatBus::open(cfg).expect("the one-arm line to OP");
        let wkc = bus.expected_wkc();
        let mut cell = Cell::with_arms(bus, 1);
        cell.arm(ArmId::A)
            .request_power(PowerRequest::Enable)
            .expect("stage");
        cycle(&mut cell, Duration::from_millis(300), |_| {});
        assert_eq!(cell.arm(ArmId::A).group_state(), DriveState::Enabled);
        let c0 = cell.arm(ArmId::A).reading().expect("ft").sample_counter;
        let q0 = cell.arm(ArmId::A).feedback().expect("fb").q_rad[5];
        let mut qd = [0.0; 6];
        qd[5] = 0.2;
        cycle(&mut cell, Duration::from_millis(300), |c| {
            c.arm(ArmId::A).command_velocity(&qd).expect("stage");
        });
        let q1 = cell.arm(ArmId::A).feedback().expect("fb").q_rad[5];
        let c1 = cell.arm(ArmId::A).reading().expect("ft").sample_counter;
        (
            refused,
            wkc,
            cell.inputs().arm_count,
            q1 - q0,
            c1.wrapping_sub(c0),
        )
    });
    drop(slaves);
    assert!(
        refused.contains("found 7 slaves, the layout expects 14"),
        "{refused}"
    );
    assert_eq!(wkc, 6 * 3 + 1, "6 drives read and write, 1 sensor read");
    assert_eq!(arm_count, 1);
    assert!(moved > 0.03, "the wrist turned {moved} rad");
    assert!(counter_delta > 100, "F/T counter moved {counter_delta}");
}

#[test]
fn a_scan_lists_every_slave_with_its_identity_state_and_mailbox() {
    let Some(ns) = netns_or_skip("scan") else {
        return;
    };
    let _slaves = SlaveSide::start(&ns);
    let found = in_netns(&ns, || {
        hal::ethercat::master::scan(MASTER_IF).expect("scan")
    });
    assert_eq!(found.len(), 14, "12 drives and 2 sensors");
    for (k, s) in found.iter().enumerate() {
        assert_eq!(usize::from(s.position), k + 1);
        assert_eq!(s.station, 0x1001 + k as u16, "SOEM's station addresses");
        assert_eq!(s.state_name(), "PRE-OP", "slave {}", k + 1);
        assert_eq!(s.revision, 1);
        assert_eq!(
            s.dc,
            k < 12,
            "the drives have a distributed clock, the sensors none"
        );
        if k < 12 {
            assert_eq!(s.identity, SlaveIdentity::SIM_DRIVE);
            assert_eq!(s.name, "vservo sim CiA402 drive");
            assert_eq!(s.protocols(), "CoE");
        } else {
            assert_eq!(s.identity, SlaveIdentity::SIM_FT);
            assert_eq!(s.name, "vservo sim F/T sensor");
            assert_eq!(s.protocols(), "-");
        }
    }
    let e = hal::ethercat::master::scan("vservo-none0").expect_err("no interface");
    assert!(e.to_string().contains("no such interface"), "{e}");
}

/// Distributed clocks over the veth pair: SOEM measures each drive's propagation delay from
/// the latched receive times (the emulator's line: `HOP_NS` per slave), sets the offsets,
/// starts SYNC0, and with every frame's FRMW the drives' clocks, each drifting on its own,
/// follow the first drive's; the master reads their system time differences.
#[test]
fn distributed_clocks_measure_the_delays_and_keep_the_drives_in_sync() {
    let Some(ns) = netns_or_skip("dc") else {
        return;
    };
    let slaves = SlaveSide::start(&ns);
    let (delays, stats) = in_netns(&ns, || {
        let mut cfg = master(MASTER_IF);
        cfg.state_check_interval = Duration::from_millis(10);
        let mut cell = Cell::new(EthercatBus::open(cfg).expect("OP with SYNC0"));
        cycle(&mut cell, Duration::from_millis(1500), |_| {});
        let bus = cell.bus_mut();
        (
            bus.dc_delays(),
            bus.dc_sync().expect("distributed clocks on"),
        )
    });
    let hop = sim_hal::ethercat::dc::HOP_NS as i32;
    for (k, &(position, delay)) in delays.iter().enumerate() {
        assert_eq!(usize::from(position), k + 1);
        // Within 1 ns per hop: SOEM halves each hop's round trip in integers and adds the
        // parent's delay (the clocks' drift over a round trip is below 0.1 ns).
        assert!(
            (delay - k as i32 * hop).abs() <= k as i32 + 1,
            "drive {position}'s propagation delay: {delay} ns, expected {} ns",
            k as i32 * hop
        );
    }
    assert_eq!(delays.len(), 12, "the sensors have no clock");
    assert_eq!(stats.synced, 12, "{stats}");
    assert!(stats.samples > 50, "{stats}");
    let seg = lock(&slaves.segment);
    // At one instant (the last frame's) every drive's system time is the reference's, to the
    // compensation's residual; each one's last measured difference is small; and each one's
    // SYNC0 fired about once per millisecond since it started.
    let t = seg.slaves()[0].passed_at();
    let reference = seg.slaves()[0].system_time(t).expect("a clock");
    for (k, s) in seg.slaves().iter().take(12).enumerate() {
        let own = s.system_time(t).expect("a clock");
        let off = own as i64 - reference as i64;
        assert!(
            off.abs() < 1_000,
            "drive {}: {off} ns from the reference",
            k + 1
        );
        let diff = s.dc().expect("clock").last_diff_ns;
        assert!(
            diff.abs() < 1_000,
            "drive {}: last difference {diff} ns",
            k + 1
        );
        if k == 0 {
            assert_eq!(diff, 0, "the reference follows no one");
        }
        let events = s.dc().expect("clock").sync0_events;
        assert!(events > 1000, "drive {}: {events} SYNC0 events", k + 1);
    }
    assert!(seg.slaves()[12].dc().is_none());
    eprintln!("{stats}");
}

/// The master and the world in lockstep over real frames, as the sim bus's conformance test
/// runs them: after every exchange the world takes the outputs the frame wrote, steps once,
/// samples, and the inputs wait in the slaves for the next frame. A line without distributed
/// clocks (the drives apply outputs as written): the checks count cycles, and a free-running
/// world would step as the scheduler pleases.
struct Lockstep {
    bus: EthercatBus,
    segment: SharedSegment,
    world: World<sim_hal::contact::SpringContact>,
    sampled: BusInputs,
    t_ns: u64,
}

impl hal::CellBus for Lockstep {
    type Error = EthercatError;
    fn exchange(
        &mut self,
        outputs: &ipc_types::bus::BusOutputs,
        inputs: &mut BusInputs,
    ) -> Result<(), EthercatError> {
        let result = self.bus.exchange(outputs, inputs);
        self.t_ns += 1_000_000;
        let mut seg = lock(&self.segment);
        let applied = seg.take_outputs(self.t_ns);
        self.world.step(applied.as_ref());
        self.world.sample(&mut self.sampled);
        seg.set_inputs(&self.sampled);
        result
    }
}

/// `hal`'s conformance checks, the ones every backend passes, over EtherCAT frames on the veth
/// pair: the drive group of each arm and its F/T sensor.
#[test]
fn hal_conformance_over_ethercat() {
    let Some(ns) = netns_or_skip("conf") else {
        return;
    };
    let segment: SharedSegment =
        Arc::new(Mutex::new(Segment::cell(Scaling::default()).without_dc()));
    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let (ns, segment, stop) = (Arc::clone(&ns), Arc::clone(&segment), Arc::clone(&stop));
        thread::spawn(move || {
            ns.enter().expect("enter the namespace");
            let socket = RawSocket::open(SLAVE_IF).expect("raw socket on the slave end");
            serve(&socket, &segment, Instant::now(), &stop).expect("serve frames");
        })
    };
    let seg = Arc::clone(&segment);
    in_netns(&ns, move || {
        let mut cfg = master(MASTER_IF);
        cfg.distributed_clocks = false;
        let bus = EthercatBus::open(cfg).expect("OP");
        let world = World::with_spring_contact(WorldConfig::default()).expect("world");
        // The world's state is in the slaves before the first frame reads them.
        let mut sampled = BusInputs::new(0, 0);
        world.sample(&mut sampled);
        lock(&seg).set_inputs(&sampled);
        let mut cell = Cell::new(Lockstep {
            bus,
            segment: seg,
            world,
            sampled,
            t_ns: 0,
        });
        for arm in ArmId::ALL {
            hal::conformance::drive_group(&mut cell, arm)
                .unwrap_or_else(|e| panic!("drive group {arm:?} over EtherCAT: {e}"));
            hal::conformance::force_torque(&mut cell, arm, 0.2)
                .unwrap_or_else(|e| panic!("F/T {arm:?} over EtherCAT: {e}"));
        }
    });
    stop.store(true, Ordering::Relaxed);
    server.join().expect("frame server");
}
