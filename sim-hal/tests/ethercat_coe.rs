//! CoE SDOs against the emulated drives, two independent ways:
//!
//! - SOEM itself (`ethercat_soem_ctx`, its `ecx_SDOread` / `ecx_SDOwrite`) over real Ethernet
//!   frames on a veth pair in a network namespace: expedited and segmented uploads, a
//!   download read back, an abort decoded by name. Needs root and `ip` from iproute2; without
//!   them each such test says why and passes, unless `VSERVO_REQUIRE_ETHERCAT=1` makes that a
//!   failure.
//! - `hal`'s own sans-I/O SDO client and CoE codec against the emulator's SDO server through
//!   `Segment::process` alone: frames built by hand (FPWR into the SM0 mailbox, FPRD of the
//!   SM1 status and mailbox), no socket, so it runs everywhere. It also remaps a drive whose
//!   power-on mapping differs from `hal::ethercat`'s layout and takes it to SAFE-OP.

use ethercat_soem_ctx::{Ctx, ErrType};
use hal::CellBus;
use hal::canopen::od::{ObjectAddr, PdoMapping, Value};
use hal::canopen::sdo::{AbortCode, Progress, SdoClient, SdoError};
use hal::ethercat::coe::{self, CoeService};
use hal::ethercat::profile::{ConfiguredPdo, DriveProfile, StartupSdo, parse_entry};
use hal::ethercat::{DRIVE_RXPDO, DRIVE_TXPDO, DriveCodec, Scaling, SlaveIdentity};
use ipc_types::bus::{BusInputs, BusOutputs};
use sim_hal::ethercat::esc::{al, al_code};
use sim_hal::ethercat::netns::{MASTER_IF, SLAVE_IF, VethNetns};
use sim_hal::ethercat::socket::RawSocket;
use sim_hal::ethercat::{DriveDefaults, ETHERTYPE_ECAT, Segment, SharedSegment, lock, serve};
use std::ffi::CString;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

const NAME: &str = "vservo sim CiA402 drive";
const TAG: &str = "arm A joint 2, left.";

fn required() -> bool {
    std::env::var("VSERVO_REQUIRE_ETHERCAT").is_ok_and(|v| v == "1")
}

fn netns_or_skip(tag: &str) -> Option<Arc<VethNetns>> {
    match VethNetns::create(tag) {
        Ok(ns) => Some(Arc::new(ns)),
        Err(why) => {
            assert!(
                !required(),
                "VSERVO_REQUIRE_ETHERCAT=1 but no network namespace with a veth pair: {why}"
            );
            eprintln!(
                "skipped: no network namespace with a veth pair here ({why}); run as root with iproute2"
            );
            None
        }
    }
}

/// The emulator answering frames on the slave end until dropped.
struct Emulator {
    segment: SharedSegment,
    /// The bus clock's origin of the emulator's times.
    epoch: Instant,
    stop: Arc<AtomicBool>,
    thread: Option<thread::JoinHandle<()>>,
}

impl Emulator {
    fn start(ns: &Arc<VethNetns>, segment: Segment) -> Self {
        let segment: SharedSegment = Arc::new(Mutex::new(segment));
        let stop = Arc::new(AtomicBool::new(false));
        let (ns, seg, st) = (Arc::clone(ns), Arc::clone(&segment), Arc::clone(&stop));
        let epoch = Instant::now();
        let thread = thread::spawn(move || {
            ns.enter().expect("enter the namespace");
            let socket = RawSocket::open(SLAVE_IF).expect("raw socket on the slave end");
            serve(&socket, &seg, epoch, &st).expect("serve frames");
        });
        Self {
            segment,
            epoch,
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Runs `f` on a thread inside the namespace.
fn in_netns<T: Send + 'static>(ns: &Arc<VethNetns>, f: impl FnOnce() -> T + Send + 'static) -> T {
    ns.run_inside(f).expect("master thread")
}

/// SOEM's context on the master end with the line enumerated: every slave in PRE-OP, its
/// mailbox set up (as `hal::ethercat::master` opens it, without mapping the PDOs).
fn soem_pre_op(expected: usize) -> Box<Ctx> {
    let mut ctx = Box::<Ctx>::default();
    assert!(
        ctx.init(CString::new(MASTER_IF).expect("name")) > 0,
        "ecx_init"
    );
    let found = ctx.config_init(false);
    assert_eq!(found, expected as i32, "slaves found");
    // ecx_config_init requested PRE-OP for every slave.
    let state = ctx.state_check(0, 0x02, Duration::from_secs(2));
    assert_eq!(state, 0x02, "every slave in PRE-OP");
    ctx
}

const TIMEOUT: Duration = Duration::from_millis(700);

fn soem_read(
    ctx: &mut Ctx,
    slave: u16,
    index: u16,
    sub: u8,
    buf: &mut [u8],
) -> Result<Vec<u8>, String> {
    let (wkc, data) = ctx.sdo_read(slave, index, sub, false, buf, TIMEOUT);
    if wkc > 0 {
        Ok(data.to_vec())
    } else {
        Err(pop_errors(ctx))
    }
}

/// SOEM's error list, each SDO abort decoded with `hal`'s names.
fn pop_errors(ctx: &mut Ctx) -> String {
    let mut v = Vec::new();
    while let Some(e) = ctx.pop_error() {
        v.push(match e.err_type {
            ErrType::Sdo => format!("SDO abort {}", AbortCode(e.abort_code as u32)),
            t => format!("{t} ({:#x}) {}", e.abort_code, e.msg),
        });
    }
    v.join("; ")
}

#[test]
fn soem_reads_and_writes_the_drives_objects_over_coe() {
    let Some(ns) = netns_or_skip("coe") else {
        return;
    };
    let emulator = Emulator::start(&ns, Segment::drives_only(Scaling::default()));
    let (vendor, product, name, mode, display, missing, missing_sub, ro) = in_netns(&ns, || {
        let mut ctx = soem_pre_op(12);
        let s = &ctx.slaves()[1];
        assert_eq!(
            (s.mbx_l(), s.mbx_rl()),
            (128, 128),
            "mailbox sizes from the SII"
        );
        assert_eq!(s.mbx_proto() & 0x0004, 0x0004, "CoE");
        let mut b4 = [0u8; 4];
        let vendor = soem_read(&mut ctx, 1, 0x1018, 1, &mut b4).expect("0x1018:01, expedited");
        let product = soem_read(&mut ctx, 7, 0x1018, 2, &mut b4).expect("0x1018:02");
        let mut b64 = [0u8; 64];
        let name = soem_read(&mut ctx, 12, 0x1008, 0, &mut b64).expect("0x1008, segmented");
        // Mode of operation: written, then read back, and shown in the display object.
        let wkc = ctx.sdo_write(3, 0x6060, 0, false, &[9], TIMEOUT);
        assert!(wkc > 0, "0x6060 write: {}", pop_errors(&mut ctx));
        let mut b1 = [0u8; 1];
        let mode = soem_read(&mut ctx, 3, 0x6060, 0, &mut b1).expect("0x6060");
        let display = soem_read(&mut ctx, 3, 0x6061, 0, &mut b1).expect("0x6061");
        // A 20-byte string: SOEM sends a CoE normal download with the data in the first
        // mailbox; read back in segments.
        let wkc = ctx.sdo_write(2, 0x2000, 0, false, TAG.as_bytes(), TIMEOUT);
        assert!(wkc > 0, "0x2000 write: {}", pop_errors(&mut ctx));
        let tag = soem_read(&mut ctx, 2, 0x2000, 0, &mut b64).expect("0x2000");
        assert_eq!(tag, TAG.as_bytes());
        let long = [b'x'; 40];
        let wkc = ctx.sdo_write(2, 0x2000, 0, false, &long, TIMEOUT);
        assert!(wkc <= 0, "40 bytes do not fit the tag");
        let too_long = pop_errors(&mut ctx);
        assert_eq!(
            too_long,
            "SDO abort 0x06070012 data type does not match, length of service parameter too high"
        );
        let missing = soem_read(&mut ctx, 1, 0x2345, 0, &mut b4).expect_err("no such object");
        let missing_sub = soem_read(&mut ctx, 1, 0x1018, 9, &mut b4).expect_err("no such subindex");
        let wkc = ctx.sdo_write(1, 0x1018, 1, false, &[1, 2, 3, 4], TIMEOUT);
        assert!(wkc <= 0, "0x1018:01 is read-only");
        let ro = pop_errors(&mut ctx);
        (
            vendor,
            product,
            name,
            mode,
            display,
            missing,
            missing_sub,
            ro,
        )
    });
    assert_eq!(vendor, SlaveIdentity::SIM_DRIVE.vendor_id.to_le_bytes());
    assert_eq!(product, SlaveIdentity::SIM_DRIVE.product_code.to_le_bytes());
    assert_eq!(name, NAME.as_bytes());
    assert_eq!((mode, display), (vec![9], vec![9]));
    assert_eq!(
        missing,
        "SDO abort 0x06020000 object does not exist in the object dictionary"
    );
    assert_eq!(missing_sub, "SDO abort 0x06090011 subindex does not exist");
    assert_eq!(
        ro,
        "SDO abort 0x06010002 attempt to write a read only object"
    );
    let seg = lock(&emulator.segment);
    // The first drive: 0x1018:01, two aborted reads, the refused write; one answer each.
    assert_eq!(seg.slaves()[0].mailbox_answers(), 4);
    // The segmented upload of the last drive's name: the initiate and 4 segments of 7 bytes.
    assert_eq!(
        seg.slaves()[11].mailbox_answers(),
        1 + NAME.len().div_ceil(7) as u64
    );
    assert_eq!(seg.stats().unsupported, 0);
}

fn open_drives_only(ns: &Arc<VethNetns>) -> Result<hal::ethercat::master::EthercatBus, String> {
    open_drives_with(ns, DriveProfile::sim())
}

/// Opens the twelve drives with `drive` as the configuration's drive profile.
fn open_drives_with(
    ns: &Arc<VethNetns>,
    drive: DriveProfile,
) -> Result<hal::ethercat::master::EthercatBus, String> {
    in_netns(ns, move || {
        let mut cfg = hal::ethercat::master::MasterConfig::sim(MASTER_IF);
        cfg.layout = hal::ethercat::master::Layout::drives_only();
        cfg.drive = drive;
        cfg.receive_timeout = Duration::from_millis(50);
        hal::ethercat::master::EthercatBus::open(cfg).map_err(|e| e.to_string())
    })
}

fn pdo(index: u16, fixed: bool, entries: &[&str]) -> ConfiguredPdo {
    let e: Vec<_> = entries
        .iter()
        .map(|s| parse_entry(s).expect("entry"))
        .collect();
    ConfiguredPdo {
        index,
        fixed,
        mapping: PdoMapping::from_entries(&e).expect("fits"),
    }
}

/// Each wrong configuration stops start-up in PRE-OP with the slave, the object, what was
/// written and what came back; no drive leaves PRE-OP.
#[test]
fn a_wrong_drive_configuration_stops_start_up_before_safe_op_and_says_why() {
    let Some(ns) = netns_or_skip("wrong") else {
        return;
    };
    let emulator = Emulator::start(&ns, Segment::drives_only(Scaling::default()));
    let abort = |code: AbortCode| code.to_string();
    let mut cases: Vec<(&str, DriveProfile, String)> = Vec::new();
    let mut p = DriveProfile::sim();
    p.revisions = (2, 5);
    cases.push((
        "revision",
        p,
        "EtherCAT slave 1 (drive): revision 0x00000001, the configuration accepts 0x00000002..=0x00000005".to_owned(),
    ));
    let mut p = DriveProfile::sim();
    p.startup
        .push(StartupSdo::typed(ObjectAddr::new(0x6041, 0), "u16", 1).expect("u16"));
    cases.push((
        "read-only start-up object",
        p,
        format!(
            "EtherCAT slave 1 (drive): SDO download of 0x6041:00 = 0x0001 failed: {}",
            abort(AbortCode::WRITE_READ_ONLY)
        ),
    ));
    // Before anything is remapped: the drive's 0x1600 holds its vendor's two entries.
    let mut p = DriveProfile::sim();
    p.rxpdos[0].fixed = true;
    cases.push((
        "a fixed PDO that maps something else",
        p,
        "EtherCAT slave 1 (drive): 0x1600:00 reads back 0x02 where 4 entries (the configuration's fixed PDO) was written or expected".to_owned(),
    ));
    let mut p = DriveProfile::sim();
    p.txpdos[0]
        .mapping
        .push(parse_entry("0x60FD:0:32").expect("entry"))
        .expect("fits");
    cases.push((
        "an object the drive does not have",
        p,
        format!(
            "EtherCAT slave 1 (drive): SDO download of 0x1a00:00 = 0x07 failed: {}",
            abort(AbortCode::OBJECT_DOES_NOT_EXIST)
        ),
    ));
    for (what, profile, expected) in cases {
        let msg = open_drives_with(&ns, profile).expect_err(what);
        assert_eq!(msg, expected, "{what}");
        let seg = lock(&emulator.segment);
        for s in seg.slaves() {
            assert!(!s.operational(), "{what}: nothing left PRE-OP");
        }
    }
    assert!(
        AbortCode::OBJECT_DOES_NOT_EXIST
            .to_string()
            .contains("object does not exist")
    );
}

/// A profile unlike the emulator's power-on mapping and unlike `hal`'s layout: two RxPDOs, the
/// objects in another order, torque actual and padding in the TxPDOs, a start-up SDO. The
/// master writes it, both ends agree on every offset, and the process data go through.
#[test]
fn a_drive_profile_of_its_own_is_written_and_both_ends_use_its_offsets() {
    let Some(ns) = netns_or_skip("prof") else {
        return;
    };
    let emulator = Emulator::start(&ns, Segment::drives_only(Scaling::default()));
    let profile = DriveProfile {
        rxpdos: vec![
            pdo(0x1600, false, &["0x6060:0", "pad:8", "0x6040:0"]),
            pdo(0x1601, false, &["0x60FF:0"]),
        ],
        txpdos: vec![
            pdo(
                0x1A00,
                false,
                &["0x6041:0", "0x6077:0", "0x6064:0", "0x606C:0"],
            ),
            pdo(0x1A03, false, &["0x6061:0", "pad:8", "0x603F:0"]),
        ],
        startup: vec![StartupSdo::typed(ObjectAddr::new(0x6060, 0), "i8", 9).expect("i8")],
        ..DriveProfile::sim()
    };
    let codec = profile.codec().expect("complete");
    assert_eq!((codec.output_bytes, codec.input_bytes), (8, 16));
    let bus = open_drives_with(&ns, profile).expect("OP with the configured mapping");
    {
        let seg = lock(&emulator.segment);
        for (k, s) in seg.slaves().iter().enumerate() {
            assert!(s.operational(), "drive {}", k + 1);
            assert_eq!(s.drive_codec(), Some(codec), "drive {}", k + 1);
            let od = s.coe().expect("CoE").od();
            assert_eq!(od.get(ObjectAddr::new(0x6061, 0)), Some(Value::Integer8(9)));
        }
    }
    // One exchange each way through the new offsets: drive 4's outputs, drive 9's inputs.
    // The drives apply their outputs at SYNC0 events (running once `open` returns): the
    // outputs take effect at the first event after the exchange.
    let (bus, sent) = in_netns(&ns, move || {
        let mut bus = bus;
        let mut out = BusOutputs::new(1, 0);
        out.drives[0][3].controlword = 0x000F;
        out.drives[0][3].mode_of_operation = 9;
        out.drives[0][3].target_velocity_rad_s = 0.25;
        let mut inputs = BusInputs::new(0, 0);
        bus.exchange(&out, &mut inputs).expect("exchange");
        (bus, out.drives[0][3])
    });
    thread::sleep(Duration::from_millis(3));
    let got = {
        let mut seg = lock(&emulator.segment);
        seg.tick(emulator.epoch.elapsed().as_nanos() as u64);
        assert!(
            seg.slaves()[3].dc().expect("clock").sync0_events > 0,
            "SYNC0 runs"
        );
        seg.take_outputs(0).expect("fresh outputs")
    };
    let d = got.drives[0][3];
    assert_eq!((d.controlword, d.mode_of_operation), (sent.controlword, 9));
    assert!((d.target_velocity_rad_s - 0.25).abs() < 1e-5, "{d:?}");
    let mut world = BusInputs::new(0, 0);
    world.drives[1][2].statusword = 0x0237;
    world.drives[1][2].position_rad = -1.25;
    world.drives[1][2].velocity_rad_s = 0.5;
    world.drives[1][2].mode_display = 9;
    world.drives[1][2].error_code = 0x7500;
    lock(&emulator.segment).set_inputs(&world);
    let read = in_netns(&ns, move || {
        let mut bus = bus;
        let mut inputs = BusInputs::new(0, 0);
        bus.exchange(&BusOutputs::new(2, 0), &mut inputs)
            .expect("exchange");
        inputs.drives[1][2]
    });
    assert_eq!(
        (read.statusword, read.mode_display, read.error_code),
        (0x0237, 9, 0x7500)
    );
    assert!((read.position_rad + 1.25).abs() < 1e-5 && (read.velocity_rad_s - 0.5).abs() < 1e-5);
}

#[test]
fn drives_that_boot_with_another_mapping_are_remapped_by_the_master_and_reach_op() {
    let Some(ns) = netns_or_skip("map") else {
        return;
    };
    let emulator = Emulator::start(
        &ns,
        Segment::drives_only(Scaling::default()).with_drive_defaults(DriveDefaults::Vendor),
    );
    {
        let seg = lock(&emulator.segment);
        for s in seg.slaves() {
            let od = s.coe().expect("CoE").od();
            assert_ne!(
                od.codec(),
                Some(DriveCodec::sim()),
                "boots with its own PDOs"
            );
        }
    }
    let bus = open_drives_only(&ns).expect("the master remaps every drive over CoE");
    let seg = lock(&emulator.segment);
    for (k, s) in seg.slaves().iter().enumerate() {
        let od = s.coe().expect("CoE").od();
        assert_eq!(
            od.codec(),
            Some(DriveCodec::sim()),
            "drive {} holds hal's mapping",
            k + 1
        );
        // Per direction the CiA 301 downloads (assignment 0, mapping 0, entries, count,
        // assignment, count) and their read-back; then SOEM sizing the PDOs from CoE:
        // 0x1C00:00, :03, :04, and per direction assignment :00, :01, mapping :00, entries.
        let rx = DRIVE_RXPDO.entries.len();
        let tx = DRIVE_TXPDO.entries.len();
        let downloads = (rx + 5) + (tx + 5);
        let readbacks = (rx + 3) + (tx + 3);
        let soem = 3 + (3 + rx) + (3 + tx);
        assert_eq!(
            s.mailbox_answers(),
            (downloads + readbacks + soem) as u64,
            "drive {}",
            k + 1
        );
    }
    drop(seg);
    drop(bus);
}

#[test]
fn an_sdo_abort_while_remapping_stops_start_up_naming_slave_object_value_and_abort() {
    let Some(ns) = netns_or_skip("abort") else {
        return;
    };
    let mut segment =
        Segment::drives_only(Scaling::default()).with_drive_defaults(DriveDefaults::Vendor);
    // Drive 3 cannot map its velocity actual value (an object the controller needs).
    let entry = ObjectAddr::new(0x1A00, 3);
    segment.slaves_mut()[2]
        .coe_mut()
        .expect("CoE")
        .od_mut()
        .refuse_downloads(entry, AbortCode::OBJECT_CANNOT_BE_MAPPED);
    let _emulator = Emulator::start(&ns, segment);
    let msg = open_drives_only(&ns).expect_err("the abort stops start-up");
    assert_eq!(
        msg,
        format!(
            "EtherCAT slave 3 (drive): SDO download of 0x1a00:03 = 0x606c0020 failed: {}",
            AbortCode::OBJECT_CANNOT_BE_MAPPED
        )
    );
    assert!(msg.contains("0x06040041"), "{msg}");
}

// --- hal's SDO client against the emulator through Segment::process, no socket ---

/// A frame of one datagram `(command, adp, ado, data)`.
fn frame(command: u8, adp: u16, ado: u16, data: &[u8]) -> Vec<u8> {
    let mut f = vec![0xFF; 6];
    f.extend_from_slice(&[0x02, 0, 0, 0, 0, 1]);
    f.extend_from_slice(&ETHERTYPE_ECAT.to_be_bytes());
    let len = 10 + data.len() + 2;
    f.extend_from_slice(&((len as u16) | 0x1000).to_le_bytes());
    f.push(command);
    f.push(0);
    f.extend_from_slice(&adp.to_le_bytes());
    f.extend_from_slice(&ado.to_le_bytes());
    f.extend_from_slice(&(data.len() as u16).to_le_bytes());
    f.extend_from_slice(&[0, 0]);
    f.extend_from_slice(data);
    f.extend_from_slice(&[0, 0]);
    f
}

const APWR: u8 = 2;
const FPRD: u8 = 4;
const FPWR: u8 = 5;
const STATION: u16 = 0x1001;
const MBX_OUT: u16 = 0x1800;
const MBX_IN: u16 = 0x1880;
const MBX_LEN: usize = 128;

/// A master's side of one drive's mailbox through `Segment::process`.
struct Line {
    seg: Segment,
    now: u64,
    counter: u8,
}

impl Line {
    /// One datagram; returns its data and working counter.
    fn datagram(&mut self, command: u8, adp: u16, ado: u16, data: &[u8]) -> (Vec<u8>, u16) {
        let mut f = frame(command, adp, ado, data);
        self.now += 10_000;
        self.seg
            .process(&mut f, self.now)
            .expect("an EtherCAT frame");
        let at = 16 + 10;
        let d = f[at..at + data.len()].to_vec();
        let wkc = u16::from_le_bytes([f[at + data.len()], f[at + data.len() + 1]]);
        (d, wkc)
    }

    /// The first drive with station address 0x1001, its mailboxes set up, in PRE-OP.
    fn pre_op(seg: Segment) -> Self {
        let mut l = Self {
            seg,
            now: 0,
            counter: 0,
        };
        assert_eq!(l.datagram(APWR, 0, 0x0010, &STATION.to_le_bytes()).1, 1);
        let mut sms = Vec::new();
        for (start, control) in [(MBX_OUT, 0x26u8), (MBX_IN, 0x22)] {
            sms.extend_from_slice(&start.to_le_bytes());
            sms.extend_from_slice(&(MBX_LEN as u16).to_le_bytes());
            sms.extend_from_slice(&[control, 0, 1, 0]);
        }
        assert_eq!(l.datagram(FPWR, STATION, 0x0800, &sms).1, 1);
        l.al_request(al::PRE_OP);
        assert_eq!(l.al_status(), al::PRE_OP);
        l
    }

    fn al_request(&mut self, state: u8) {
        assert_eq!(self.datagram(FPWR, STATION, 0x0120, &[state, 0]).1, 1);
    }

    fn al_status(&mut self) -> u8 {
        self.datagram(FPRD, STATION, 0x0130, &[0]).0[0]
    }

    /// Sends one SDO payload in a CoE mailbox and polls SM1 for the answer (SOEM's way:
    /// status first, then the whole mailbox); returns the answer's SDO payload.
    fn exchange(&mut self, sdo: &[u8]) -> Vec<u8> {
        let mut mbx = [0u8; MBX_LEN];
        self.counter = coe::next_counter(self.counter);
        coe::encode(&mut mbx, self.counter, CoeService::SdoRequest, sdo).expect("fits");
        assert_eq!(
            self.datagram(FPWR, STATION, MBX_OUT, &mbx).1,
            1,
            "SM0 accepted the mailbox"
        );
        let (status, wkc) = self.datagram(FPRD, STATION, 0x080D, &[0, 0]);
        assert_eq!((wkc, status[0] & 0x08), (1, 0x08), "SM1 full");
        let (reply, wkc) = self.datagram(FPRD, STATION, MBX_IN, &[0u8; MBX_LEN]);
        assert_eq!(wkc, 1);
        let m = coe::decode(&reply).expect("a CoE answer");
        // An abort comes as an SDO request (ETG.1000.6), every other answer as a response.
        let expected = if m.payload[0] == 0x80 {
            CoeService::SdoRequest
        } else {
            CoeService::SdoResponse
        };
        assert_eq!(m.coe.service, expected);
        assert_eq!(
            m.mailbox.counter, self.counter,
            "the slave counts its answers too"
        );
        m.payload.to_vec()
    }

    /// Runs a transfer from its first frame to its end.
    fn transfer(&mut self, client: &mut SdoClient, first: [u8; 8]) -> Result<Progress, SdoError> {
        let mut req = first;
        loop {
            let answer = self.exchange(&req);
            match client.on_response(&answer, self.now)? {
                Progress::Send(f) => req = f,
                done => return Ok(done),
            }
        }
    }

    fn upload(&mut self, client: &mut SdoClient, index: u16, sub: u8) -> Result<Vec<u8>, SdoError> {
        let f = client.upload(ObjectAddr::new(index, sub), self.now)?;
        self.transfer(client, f)?;
        Ok(client.data().to_vec())
    }

    fn download(
        &mut self,
        client: &mut SdoClient,
        index: u16,
        sub: u8,
        data: &[u8],
    ) -> Result<(), SdoError> {
        let f = client.download(ObjectAddr::new(index, sub), data, self.now)?;
        self.transfer(client, f).map(|_| ())
    }
}

#[test]
fn the_hal_sdo_client_reads_and_writes_the_emulated_drive_through_segment_process() {
    let mut line = Line::pre_op(Segment::drives_only(Scaling::default()));
    let mut c = SdoClient::new(100_000_000);
    let name = line.upload(&mut c, 0x1008, 0).expect("segmented upload");
    assert_eq!(name, NAME.as_bytes());
    let v = line.upload(&mut c, 0x1018, 1).expect("expedited upload");
    assert_eq!(v, SlaveIdentity::SIM_DRIVE.vendor_id.to_le_bytes());
    let serial = line.upload(&mut c, 0x1018, 4).expect("serial");
    assert_eq!(serial, 1u32.to_le_bytes(), "the first drive");
    let ty = line.upload(&mut c, 0x1000, 0).expect("device type");
    assert_eq!(
        u32::from_le_bytes(ty.try_into().expect("4 bytes")) & 0xFFFF,
        402
    );
    line.download(&mut c, 0x6060, 0, &[8]).expect("mode CSP");
    assert_eq!(line.upload(&mut c, 0x6061, 0).expect("display"), [8]);
    // A segmented download (7-byte segments, toggling), then read back.
    line.download(&mut c, 0x2000, 0, TAG.as_bytes())
        .expect("segmented download");
    assert_eq!(line.upload(&mut c, 0x2000, 0).expect("tag"), TAG.as_bytes());
    // A segmented download to a read-only string is refused at its initiate frame.
    let e = line
        .download(&mut c, 0x1008, 0, b"a new name")
        .expect_err("read-only");
    assert_eq!(e.abort_code(), Some(AbortCode::WRITE_READ_ONLY));
    let e = line.upload(&mut c, 0x2345, 0).expect_err("missing");
    assert_eq!(e.abort_code(), Some(AbortCode::OBJECT_DOES_NOT_EXIST));
    assert!(
        e.to_string().contains("0x06020000 object does not exist"),
        "{e}"
    );
    let e = line
        .download(&mut c, 0x6060, 0, &[1, 2])
        .expect_err("an INTEGER8");
    assert_eq!(e.abort_code(), Some(AbortCode::TYPE_MISMATCH));
    // SM assignment and mapping as SOEM reads them to size the process data.
    assert_eq!(line.upload(&mut c, 0x1C00, 0).expect("SM types"), [4]);
    assert_eq!(line.upload(&mut c, 0x1C00, 4).expect("SM3"), [4]);
    assert_eq!(
        line.upload(&mut c, 0x1C13, 1).expect("TxPDO"),
        0x1A00u16.to_le_bytes()
    );
    assert_eq!(
        line.upload(&mut c, 0x1A00, 1).expect("first entry"),
        0x6041_0010u32.to_le_bytes()
    );
}

#[test]
fn a_drive_with_a_vendor_mapping_is_remapped_by_sdo_and_then_goes_to_safe_op() {
    let mut line = Line::pre_op(
        Segment::drives_only(Scaling::default()).with_drive_defaults(DriveDefaults::Vendor),
    );
    let mut c = SdoClient::new(100_000_000);
    assert_eq!(line.upload(&mut c, 0x1A00, 0).expect("count"), [5]);
    assert_eq!(
        line.upload(&mut c, 0x1A00, 3).expect("torque"),
        0x6077_0010u32.to_le_bytes()
    );
    // Sync managers of the vendor's RxPDO (6 bytes) and hal's TxPDO (14): SAFE-OP is
    // refused, the TxPDO mapping is 10 bytes.
    let mut sms = Vec::new();
    for (start, len, control) in [(0x1000u16, 6u16, 0x64u8), (0x1100, 14, 0x20)] {
        sms.extend_from_slice(&start.to_le_bytes());
        sms.extend_from_slice(&len.to_le_bytes());
        sms.extend_from_slice(&[control, 0, 1, 0]);
    }
    assert_eq!(line.datagram(FPWR, STATION, 0x0810, &sms).1, 1);
    line.al_request(al::SAFE_OP);
    assert_eq!(line.al_status(), al::PRE_OP | al::ERROR);
    let (code, _) = line.datagram(FPRD, STATION, 0x0134, &[0, 0]);
    assert_eq!(
        u16::from_le_bytes([code[0], code[1]]),
        al_code::INVALID_INPUT_CONFIG
    );
    line.al_request(al::PRE_OP | al::ERROR);
    // Entries are refused while the mapping is valid (CiA 301: sub 0 to 0 first).
    let e = line
        .download(&mut c, 0x1A00, 1, &0x6041_0010u32.to_le_bytes())
        .expect_err("sub 0 is 5");
    assert_eq!(e.abort_code(), Some(AbortCode::SUBINDEX_CANNOT_BE_WRITTEN));
    // Remap the CiA 301 way to hal's layout.
    let m = PdoMapping::of(&DRIVE_TXPDO);
    for (addr, data, n) in m.downloads(0x1A00) {
        line.download(&mut c, addr.index, addr.sub, &data[..n])
            .unwrap_or_else(|e| panic!("{addr}: {e}"));
    }
    assert_eq!(line.upload(&mut c, 0x1A00, 0).expect("count"), [6]);
    let od = line.seg.slaves()[0].coe().expect("CoE").od();
    assert_eq!(od.codec().map(|c| c.input_bytes), Some(14));
    // A drive in cyclic synchronous velocity wants SYNC0 running (AL status code 0x0030).
    line.al_request(al::SAFE_OP);
    assert_eq!(line.al_status(), al::PRE_OP | al::ERROR, "no SYNC0 yet");
    let (code, _) = line.datagram(FPRD, STATION, 0x0134, &[0, 0]);
    assert_eq!(
        u16::from_le_bytes([code[0], code[1]]),
        al_code::INVALID_DC_SYNC_CONFIG
    );
    line.al_request(al::PRE_OP | al::ERROR);
    // SYNC0 every millisecond, as a master writes it: cycle time, start time, activation.
    assert_eq!(
        line.datagram(FPWR, STATION, 0x09A0, &1_000_000u32.to_le_bytes())
            .1,
        1
    );
    assert_eq!(
        line.datagram(FPWR, STATION, 0x0990, &0u64.to_le_bytes()).1,
        1
    );
    assert_eq!(line.datagram(FPWR, STATION, 0x0981, &[0x03]).1, 1);
    line.al_request(al::SAFE_OP);
    assert_eq!(
        line.al_status(),
        al::SAFE_OP,
        "the remapped drive with SYNC0 goes to SAFE-OP"
    );
    // In SAFE-OP the mapping is read-only.
    let e = line.download(&mut c, 0x1A00, 0, &[0]).expect_err("SAFE-OP");
    assert_eq!(
        e.abort_code(),
        Some(AbortCode::CANNOT_TRANSFER_DEVICE_STATE)
    );
    assert!(
        e.to_string()
            .contains("because of the present device state"),
        "{e}"
    );
}
