//! The simulated cell as an EtherCAT segment: an emulator of the cell's slaves that answers a
//! real master's frames (SOEM's, through `hal::ethercat::master`) on a raw socket.
//!
//! [`Segment`] is a line of emulated slave controllers ([`esc::Esc`]) in the layout of
//! `hal::ethercat`: arm A's six CiA 402 drives, arm B's six, then the two force/torque
//! sensors. [`Segment::process`] handles one Ethernet frame in place, the way the frame would
//! come back from a real line: every datagram passes every slave in order, which reads,
//! writes and counts the working counter as its addressing mode says (auto-increment,
//! configured station address, broadcast, logical through its FMMUs). It is sans-I/O and
//! deterministic; [`socket::RawSocket`] carries frames to and from an interface (a veth end
//! in a network namespace in the tests, [`netns::VethNetns`]), and [`serve`] answers them.
//!
//! The seam to the simulated world is the same process image as the sim bus
//! ([`ipc_types::bus`]): [`Segment::set_inputs`] encodes the world's [`BusInputs`] into the
//! slaves' TxPDO buffers, [`Segment::take_outputs`] decodes the RxPDOs the master wrote since
//! the last call into [`BusOutputs`] for `World::step`. Outputs count only while every drive
//! is in OP: in SAFE-OP a drive ignores them, so the world sees no fresh outputs and its
//! drives' own watchdog acts. [`Segment::tick`] runs each slave's SM watchdog.
//!
//! The drives have a mailbox with CoE ([`coe`]): SM0/SM1 mailbox sync managers, an object
//! dictionary (identity, name, modes, PDO mapping and assignment) and an SDO server, so a
//! master reads their PDO mapping over CoE and can read and write their objects in PRE-OP
//! and above. They boot with a vendor's mapping ([`DriveDefaults::Vendor`]), not
//! `hal::ethercat`'s layout, as a real drive does: a master writes the mapping it wants over
//! CoE in PRE-OP, and each drive's process image follows what was written
//! ([`coe::DriveOd::codec`]). The sensors have no mailbox.
//!
//! The drives have distributed clocks ([`dc`]): a frame passes each slave 120 ns after the
//! one before, the clocks drift, follow the reference's time the master distributes, and
//! SYNC0 latches the outputs a drive applies; without SYNC0 a drive refuses SAFE-OP.
//!
//! Not emulated: mailbox protocols other than CoE SDOs (no SDO information, emergency,
//! complete access, FoE, EoE), bit-granular FMMUs, redundancy, SYNC1, and frames of other
//! EtherTypes (passed on unanswered).

pub mod coe;
pub mod dc;
pub mod esc;
pub mod netns;
pub mod sii;
pub mod socket;

pub use coe::DriveDefaults;
use esc::{Esc, Touched};
use hal::canopen::od::{ObjectAddr, Value};
use hal::ethercat::{DRIVE_RXPDO, DRIVE_TXPDO, FT_INPUT_BYTES, FT_TXPDO, Scaling, SlaveIdentity};
use ipc_types::bus::{BusInputs, BusOutputs};
use ipc_types::{MAX_ARMS, NUM_JOINTS, SCHEMA_VERSION};
use sii::{MailboxSpec, ProcessSm, SlaveSpec};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// EtherType of EtherCAT frames.
pub const ETHERTYPE_ECAT: u16 = 0x88A4;
const ETH_HEADER: usize = 14;
const DATAGRAM_HEADER: usize = 10;

/// Where each device's PDOs sit in its slave's process RAM.
const OUTPUTS_AT: u16 = 0x1000;
const INPUTS_AT: u16 = 0x1100;
/// The most bytes of one direction's process image: four PDOs of the most bits each (the
/// room between `OUTPUTS_AT` and `INPUTS_AT`).
const MAX_IMAGE_BYTES: usize = (coe::MAX_PDO_BITS as usize / 8) * coe::PDOS_PER_DIRECTION as usize;
const _: () = assert!(OUTPUTS_AT as usize + MAX_IMAGE_BYTES <= INPUTS_AT as usize);
/// A drive's mailboxes: SM0 (master to drive) and SM1 (drive to master), 128 bytes each.
const MBX_RECEIVE_AT: u16 = 0x1800;
const MBX_SEND_AT: u16 = 0x1880;
const MBX_BYTES: u16 = 128;

/// Datagram commands (ETG.1000.4 table 12).
mod cmd {
    pub const NOP: u8 = 0;
    pub const APRD: u8 = 1;
    pub const APWR: u8 = 2;
    pub const APRW: u8 = 3;
    pub const FPRD: u8 = 4;
    pub const FPWR: u8 = 5;
    pub const FPRW: u8 = 6;
    pub const BRD: u8 = 7;
    pub const BWR: u8 = 8;
    pub const LRD: u8 = 10;
    pub const LWR: u8 = 11;
    pub const LRW: u8 = 12;
    pub const ARMW: u8 = 13;
    pub const FRMW: u8 = 14;
}

/// The simulator's joint drive as a slave, with a vendor's power-on mapping
/// ([`DriveDefaults::Vendor`]): a master must remap it over CoE.
pub fn drive_spec() -> SlaveSpec {
    drive_spec_with(DriveDefaults::default())
}

/// The simulator's joint drive with the power-on PDO mapping `defaults`.
pub fn drive_spec_with(defaults: DriveDefaults) -> SlaveSpec {
    let name = "vservo sim CiA402 drive";
    let (rxpdo, txpdo) = defaults.pdos();
    SlaveSpec {
        identity: SlaveIdentity::SIM_DRIVE,
        revision: 1,
        name,
        mailbox: Some(MailboxSpec {
            receive: (MBX_RECEIVE_AT, MBX_BYTES),
            send: (MBX_SEND_AT, MBX_BYTES),
            coe: coe::CoeSpec {
                identity: SlaveIdentity::SIM_DRIVE,
                revision: 1,
                serial: 0,
                name,
                rxpdo,
                txpdo,
            },
        }),
        outputs: Some(ProcessSm {
            start: OUTPUTS_AT,
            pdo: DRIVE_RXPDO,
        }),
        inputs: Some(ProcessSm {
            start: INPUTS_AT,
            pdo: DRIVE_TXPDO,
        }),
        dc: true,
        sync0_required: true,
    }
}

/// The simulator's force/torque sensor as a slave.
pub fn ft_spec() -> SlaveSpec {
    SlaveSpec {
        identity: SlaveIdentity::SIM_FT,
        revision: 1,
        name: "vservo sim F/T sensor",
        mailbox: None,
        outputs: None,
        inputs: Some(ProcessSm {
            start: INPUTS_AT,
            pdo: FT_TXPDO,
        }),
        dc: false,
        sync0_required: false,
    }
}

/// What one frame did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Processed {
    /// Datagrams handled.
    pub datagrams: usize,
    /// Whether a logical command wrote outputs into a slave.
    pub wrote_outputs: bool,
}

/// Why a frame was not answered.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("not an EtherCAT frame (EtherType {0:#06x})")]
    NotEthercat(u16),
    #[error("EtherCAT frame malformed: {0}")]
    Malformed(&'static str),
}

/// Counters of the segment's traffic.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SegmentStats {
    pub frames: u64,
    pub datagrams: u64,
    /// Datagrams with a command the emulator does not implement (answered unchanged, working
    /// counter untouched, as by a slave that ignores them).
    pub unsupported: u64,
    /// SM watchdog expiries.
    pub watchdog_expiries: u64,
}

/// The cell's slaves on one line. See the module docs.
#[derive(Debug, Clone)]
pub struct Segment {
    slaves: Vec<Esc>,
    scaling: Scaling,
    /// Arms on the line (their drives, then their sensors).
    arms: usize,
    /// Positions (0-based) of each drive.
    drives: [[usize; NUM_JOINTS]; MAX_ARMS],
    /// Positions (0-based) of each sensor; `None`: a line of drives alone (the sensors on
    /// CAN, `sim_hal::can`).
    fts: Option<[usize; MAX_ARMS]>,
    fresh_outputs: bool,
    seq: u64,
    stats: SegmentStats,
}

impl Segment {
    /// The cell's line: arm A's drives, arm B's, then the two sensors (hal's default layout).
    pub fn cell(scaling: Scaling) -> Self {
        Self::line(MAX_ARMS, scaling, true)
    }

    /// A cell of `arms` arms (clamped to 1..=[`MAX_ARMS`]): each arm's six drives in turn,
    /// then one sensor per arm (hal's `Layout::sim(arms)`).
    pub fn cell_of(arms: usize, scaling: Scaling) -> Self {
        Self::line(arms, scaling, true)
    }

    /// The cell's drives alone, arm A's then arm B's (`hal`'s `Layout::drives_only`): the
    /// sensors are read over CAN.
    pub fn drives_only(scaling: Scaling) -> Self {
        Self::line(MAX_ARMS, scaling, false)
    }

    fn line(arms: usize, scaling: Scaling, with_sensors: bool) -> Self {
        let arms = arms.clamp(1, MAX_ARMS);
        let n = arms * NUM_JOINTS + if with_sensors { arms } else { 0 };
        let mut slaves = Vec::with_capacity(n);
        let mut drives = [[0usize; NUM_JOINTS]; MAX_ARMS];
        for (a, arm) in drives.iter_mut().enumerate().take(arms) {
            for (j, p) in arm.iter_mut().enumerate() {
                *p = a * NUM_JOINTS + j;
                let mut spec = drive_spec();
                if let Some(m) = &mut spec.mailbox {
                    m.coe.serial = *p as u32 + 1;
                }
                slaves.push(Esc::new(spec, !with_sensors && *p + 1 == n).with_clock(*p));
            }
        }
        let fts = with_sensors.then(|| {
            let mut fts = [0usize; MAX_ARMS];
            for (a, p) in fts.iter_mut().enumerate().take(arms) {
                *p = arms * NUM_JOINTS + a;
                slaves.push(Esc::new(ft_spec(), a + 1 == arms));
            }
            fts
        });
        Self {
            slaves,
            scaling,
            arms,
            drives,
            fts,
            fresh_outputs: false,
            seq: 0,
            stats: SegmentStats::default(),
        }
    }

    /// The line with every drive's power-on PDO mapping `defaults` (the drives at power-on:
    /// call before a master opens the line). Each drive's serial number (0x1018:04) is its
    /// position, 1-based.
    #[must_use]
    pub fn with_drive_defaults(mut self, defaults: DriveDefaults) -> Self {
        let n = self.slaves.len();
        for &p in self.drives[..self.arms].iter().flatten() {
            let mut spec = drive_spec_with(defaults);
            if let Some(m) = &mut spec.mailbox {
                m.coe.serial = p as u32 + 1;
            }
            self.slaves[p] = Esc::new(spec, p + 1 == n).with_clock(p);
        }
        self
    }

    /// The line with slaves that have no distributed clock (and so need no SYNC0): a line of
    /// simpler devices, and the DC benchmark's baseline. Call before a master opens the line.
    #[must_use]
    pub fn without_dc(mut self) -> Self {
        let n = self.slaves.len();
        for (k, s) in self.slaves.iter_mut().enumerate() {
            let mut spec = *s.spec();
            spec.dc = false;
            spec.sync0_required = false;
            *s = Esc::new(spec, k + 1 == n);
        }
        self
    }

    /// The slaves, in wire order.
    pub fn slaves(&self) -> &[Esc] {
        &self.slaves
    }

    /// The slaves, in wire order, to change (fault injection).
    pub fn slaves_mut(&mut self) -> &mut [Esc] {
        &mut self.slaves
    }

    /// Traffic counters.
    pub fn stats(&self) -> SegmentStats {
        self.stats
    }

    /// Handles one Ethernet frame in place and makes it the answer: the datagrams carry the
    /// slaves' data and working counters, the source MAC gets the locally administered bit
    /// (as the first slave of a real line sets it).
    ///
    /// # Errors
    /// [`FrameError`] for a frame that is not EtherCAT or whose datagrams overrun it; such a
    /// frame is not to be sent back.
    pub fn process(&mut self, frame: &mut [u8], now_ns: u64) -> Result<Processed, FrameError> {
        if frame.len() < ETH_HEADER + 2 {
            return Err(FrameError::Malformed("shorter than the headers"));
        }
        let ethertype = u16::from_be_bytes([frame[12], frame[13]]);
        if ethertype != ETHERTYPE_ECAT {
            return Err(FrameError::NotEthercat(ethertype));
        }
        let header = u16::from_le_bytes([frame[14], frame[15]]);
        let len = usize::from(header & 0x07FF);
        if header >> 12 != 1 {
            return Err(FrameError::Malformed(
                "EtherCAT header type is not 1 (datagrams)",
            ));
        }
        let body = frame
            .get_mut(ETH_HEADER + 2..ETH_HEADER + 2 + len)
            .ok_or(FrameError::Malformed("length beyond the frame"))?;
        let mut p = Processed::default();
        let mut at = 0;
        loop {
            let h = body
                .get(at..at + DATAGRAM_HEADER)
                .ok_or(FrameError::Malformed("datagram header beyond the frame"))?;
            let command = h[0];
            let address = [h[2], h[3], h[4], h[5]];
            let lenf = u16::from_le_bytes([h[6], h[7]]);
            let dlen = usize::from(lenf & 0x07FF);
            let more = lenf & 0x8000 != 0;
            let data_at = at + DATAGRAM_HEADER;
            if data_at + dlen + 2 > body.len() {
                return Err(FrameError::Malformed("datagram data beyond the frame"));
            }
            let (head, rest) = body.split_at_mut(data_at);
            let (data, tail) = rest.split_at_mut(dlen);
            let mut wkc = u16::from_le_bytes([tail[0], tail[1]]);
            let new_adp = self.datagram(command, address, data, &mut wkc, now_ns, &mut p);
            head[at + 2..at + 4].copy_from_slice(&new_adp.to_le_bytes());
            tail[..2].copy_from_slice(&wkc.to_le_bytes());
            p.datagrams += 1;
            at = data_at + dlen + 2;
            if !more {
                break;
            }
        }
        frame[6] |= 0x02;
        self.stats.frames += 1;
        self.stats.datagrams += p.datagrams as u64;
        if p.wrote_outputs && self.all_drives_operational() {
            self.fresh_outputs = true;
            self.seq += 1;
        }
        Ok(p)
    }

    /// One datagram through every slave; returns the ADP field as it leaves the line.
    fn datagram(
        &mut self,
        command: u8,
        address: [u8; 4],
        data: &mut [u8],
        wkc: &mut u16,
        now_ns: u64,
        p: &mut Processed,
    ) -> u16 {
        let adp = u16::from_le_bytes([address[0], address[1]]);
        let ado = u16::from_le_bytes([address[2], address[3]]);
        let logical = u32::from_le_bytes(address);
        let n = self.slaves.len() as u16;
        // When the frame passes each slave, out through port 0 and back through port 1.
        let last = u64::from(n.saturating_sub(1));
        for (k, s) in self.slaves.iter_mut().enumerate() {
            let k = k as u64;
            s.set_pass(
                now_ns + k * dc::HOP_NS,
                now_ns + (2 * last - k) * dc::HOP_NS,
            );
        }
        match command {
            cmd::NOP => adp,
            cmd::APRD | cmd::APWR | cmd::APRW | cmd::ARMW => {
                for (k, s) in self.slaves.iter_mut().enumerate() {
                    let me = adp.wrapping_add(k as u16) == 0;
                    physical(s, command, me, ado, data, wkc);
                }
                adp.wrapping_add(n)
            }
            cmd::FPRD | cmd::FPWR | cmd::FPRW | cmd::FRMW => {
                for s in &mut self.slaves {
                    let me = s.station_address() == adp;
                    physical(s, command, me, ado, data, wkc);
                }
                adp
            }
            cmd::BRD => {
                for s in &self.slaves {
                    s.read_or(ado, data);
                    *wkc = wkc.wrapping_add(1);
                }
                adp.wrapping_add(n)
            }
            cmd::BWR => {
                for s in &mut self.slaves {
                    if s.write(ado, data) {
                        *wkc = wkc.wrapping_add(1);
                    }
                }
                adp.wrapping_add(n)
            }
            cmd::LRD | cmd::LWR | cmd::LRW => {
                let read = command != cmd::LWR;
                let write = command != cmd::LRD;
                // As on a real line, each slave sees the frame as the slaves before it left it.
                for s in &mut self.slaves {
                    let t: Touched = s.logical(logical, data, read, write, now_ns);
                    if t.read {
                        *wkc = wkc.wrapping_add(1);
                    }
                    if t.written {
                        *wkc = wkc.wrapping_add(if command == cmd::LRW { 2 } else { 1 });
                        p.wrote_outputs = true;
                    }
                }
                adp
            }
            _ => {
                self.stats.unsupported += 1;
                adp
            }
        }
    }

    /// Whether every drive is in OP without error.
    pub fn all_drives_operational(&self) -> bool {
        self.drives[..self.arms]
            .iter()
            .flatten()
            .all(|&p| self.slaves[p].operational())
    }

    /// Encodes the world's inputs into the slaves' TxPDO buffers, each drive's at the
    /// offsets of the mapping it was given. The drives do not model motor torque: 0x6077,
    /// where mapped, reads 0.
    pub fn set_inputs(&mut self, inputs: &BusInputs) {
        for a in 0..self.arms {
            for j in 0..NUM_JOINTS {
                let s = &mut self.slaves[self.drives[a][j]];
                let Some(codec) = s.drive_codec() else {
                    continue;
                };
                let mut b = [0u8; MAX_IMAGE_BYTES];
                let n = codec.input_bytes.min(MAX_IMAGE_BYTES);
                self.scaling
                    .encode_drive_input(&codec, &inputs.drives[a][j], 0, &mut b[..n]);
                s.set_inputs(&b[..n]);
            }
            if let Some(fts) = &self.fts {
                let mut b = [0u8; FT_INPUT_BYTES];
                self.scaling.encode_ft_input(&inputs.ft[a], &mut b);
                self.slaves[fts[a]].set_inputs(&b);
            }
        }
    }

    /// The outputs the master wrote since the last call, while every drive was in OP; `None`
    /// when there are none (the world then counts a missed cycle). `seq` counts such frames.
    pub fn take_outputs(&mut self, stamp_ns: u64) -> Option<BusOutputs> {
        if !std::mem::take(&mut self.fresh_outputs) || !self.all_drives_operational() {
            return None;
        }
        let mut o = BusOutputs::new(self.seq, stamp_ns);
        o.schema_version = SCHEMA_VERSION;
        o.arm_count = self.arms as u8;
        for a in 0..self.arms {
            for j in 0..NUM_JOINTS {
                let s = &self.slaves[self.drives[a][j]];
                let codec = s.drive_codec().unwrap_or_default();
                let mut d = self
                    .scaling
                    .decode_drive_output(&codec, s.outputs().unwrap_or(&[]));
                // A mode the RxPDOs do not carry is the one written over SDO.
                if codec.offset(0x6060).is_none()
                    && let Some(Value::Integer8(mode)) =
                        s.coe().and_then(|c| c.od().get(ObjectAddr::new(0x6060, 0)))
                {
                    d.mode_of_operation = mode;
                }
                o.drives[a][j] = d;
            }
        }
        Some(o)
    }

    /// Runs every slave's SM watchdog and SYNC0 unit at bus time `now_ns`.
    pub fn tick(&mut self, now_ns: u64) {
        for s in &mut self.slaves {
            if s.watchdog(now_ns) {
                self.stats.watchdog_expiries += 1;
            }
            s.dc_tick(now_ns);
        }
    }
}

/// A physical-address command on one slave; `me` says whether it is the addressed one. The
/// working counter counts what the slave accepted (a mailbox can refuse, [`esc`]).
fn physical(s: &mut Esc, command: u8, me: bool, ado: u16, data: &mut [u8], wkc: &mut u16) {
    let count = |wkc: &mut u16, accepted: bool, by: u16| {
        if accepted {
            *wkc = wkc.wrapping_add(by);
        }
    };
    match command {
        cmd::APRD | cmd::FPRD if me => count(wkc, s.read(ado, data), 1),
        cmd::APWR | cmd::FPWR if me => count(wkc, s.write(ado, data), 1),
        cmd::APRW | cmd::FPRW if me => {
            // A datagram's data is at most 1486 bytes (one Ethernet frame).
            let mut sent = [0u8; 1536];
            let n = data.len().min(sent.len());
            sent[..n].copy_from_slice(&data[..n]);
            count(wkc, s.read(ado, data), 1);
            count(wkc, s.write(ado, &sent[..n]), 2);
        }
        // Read-multiple-write: the addressed slave reads, every other one writes.
        cmd::ARMW | cmd::FRMW => {
            let accepted = if me {
                s.read(ado, data)
            } else {
                s.write(ado, data)
            };
            count(wkc, accepted, 1);
        }
        _ => {}
    }
}

/// A segment shared between the thread that answers frames and the world's stepping loop.
pub type SharedSegment = Arc<Mutex<Segment>>;

/// Locks a shared segment; a poisoned lock is taken over (the segment holds no invariant a
/// panicking holder could break halfway that a master would not see as a bad frame).
pub fn lock(s: &SharedSegment) -> std::sync::MutexGuard<'_, Segment> {
    s.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Answers frames on `socket` against `segment` until `stop` is set; times are nanoseconds
/// since `epoch`. Returns the number of frames answered.
///
/// # Errors
/// The socket's I/O error, other than a receive timeout.
pub fn serve(
    socket: &socket::RawSocket,
    segment: &SharedSegment,
    epoch: Instant,
    stop: &std::sync::atomic::AtomicBool,
) -> std::io::Result<u64> {
    let mut buf = [0u8; 1536];
    let mut answered = 0;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let Some(n) = socket.recv(&mut buf, Duration::from_millis(20))? else {
            continue;
        };
        let now = epoch.elapsed().as_nanos() as u64;
        let ok = lock(segment).process(&mut buf[..n], now).is_ok();
        if ok {
            socket.send(&buf[..n])?;
            answered += 1;
        }
    }
    Ok(answered)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame with the given datagrams `(command, adp, ado, data)`.
    fn frame(datagrams: &[(u8, u16, u16, Vec<u8>)]) -> Vec<u8> {
        let mut body = Vec::new();
        for (k, (c, adp, ado, d)) in datagrams.iter().enumerate() {
            body.push(*c);
            body.push(k as u8);
            body.extend_from_slice(&adp.to_le_bytes());
            body.extend_from_slice(&ado.to_le_bytes());
            let more = if k + 1 < datagrams.len() { 0x8000 } else { 0 };
            body.extend_from_slice(&((d.len() as u16) | more).to_le_bytes());
            body.extend_from_slice(&[0, 0]);
            body.extend_from_slice(d);
            body.extend_from_slice(&[0, 0]);
        }
        let mut f = vec![0xFF; 6];
        f.extend_from_slice(&[0x01; 6]);
        f.extend_from_slice(&ETHERTYPE_ECAT.to_be_bytes());
        f.extend_from_slice(&((body.len() as u16) | 0x1000).to_le_bytes());
        f.extend_from_slice(&body);
        f
    }

    /// `(data, wkc)` of datagram `k` of an answered frame.
    fn answer(f: &[u8], k: usize) -> (Vec<u8>, u16) {
        let mut at = ETH_HEADER + 2;
        for i in 0.. {
            let len = usize::from(u16::from_le_bytes([f[at + 6], f[at + 7]]) & 0x07FF);
            let d = f[at + 10..at + 10 + len].to_vec();
            let wkc = u16::from_le_bytes([f[at + 10 + len], f[at + 11 + len]]);
            if i == k {
                return (d, wkc);
            }
            at += 12 + len;
        }
        unreachable!()
    }

    #[test]
    fn broadcast_counts_the_slaves_and_auto_increment_addresses_one() {
        let mut s = Segment::cell(Scaling::default());
        let mut f = frame(&[
            (cmd::BRD, 0, 0x0000, vec![0, 0]),
            (cmd::APWR, (1u16).wrapping_sub(3), 0x0010, vec![0x03, 0x10]),
            (cmd::FPRD, 0x1003, 0x0010, vec![0, 0]),
        ]);
        let p = s.process(&mut f, 0).expect("ecat");
        assert_eq!(p.datagrams, 3);
        assert_eq!(
            answer(&f, 0),
            (vec![0x11, 0], 14),
            "every slave answers BRD"
        );
        assert_eq!(answer(&f, 1).1, 1, "one slave addressed");
        assert_eq!(s.slaves()[2].station_address(), 0x1003, "the third slave");
        assert_eq!(answer(&f, 2), (vec![0x03, 0x10], 1));
        assert_eq!(f[6], 0x03, "locally administered source MAC");
    }

    #[test]
    fn other_ethertypes_and_truncated_frames_are_not_answered() {
        let mut s = Segment::cell(Scaling::default());
        let mut f = frame(&[(cmd::BRD, 0, 0, vec![0, 0])]);
        f[12] = 0x08;
        f[13] = 0x00;
        assert_eq!(s.process(&mut f, 0), Err(FrameError::NotEthercat(0x0800)));
        let mut f = frame(&[(cmd::BRD, 0, 0, vec![0, 0])]);
        f.truncate(f.len() - 3);
        assert!(matches!(
            s.process(&mut f, 0),
            Err(FrameError::Malformed(_))
        ));
    }
}
