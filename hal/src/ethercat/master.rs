//! The EtherCAT master backend: [`EthercatBus`], a [`CellBus`] over SOEM (feature `ethercat`).
//!
//! [`EthercatBus::open`] brings the segment up the way an EtherCAT master does before the hard
//! loop starts, and refuses, with the slave's position and what was expected, anything that
//! is not the configured cell:
//! 1. `ecx_init` on the interface, `ecx_config_init` (enumeration, station addresses, SII);
//! 2. the slave count and each slave's vendor id and product code against [`Layout`] and
//!    [`MasterConfig::drive`], each drive's revision against the profile's range;
//! 3. in PRE-OP, each drive that speaks CoE gets the profile's start-up SDOs written and read
//!    back, then its PDO assignment and mapping (CiA 301's sequence: assignment count 0, for
//!    each writable PDO mapping count 0, the entries, the mapping count; the assignment
//!    entries, their count), every written object read back, and each fixed PDO's mapping
//!    read and compared: a drive boots with its own default mapping, which need not be the
//!    controller's. An abort or a read-back that differs stops start-up naming the slave, the
//!    object, what was written and what came back;
//! 4. `ecx_config_map_group` (PDO sizes from the CoE objects, or the SII of a slave without a
//!    mailbox, sync managers, FMMUs) and each slave's mapped sizes against the profile's
//!    PDOs ([`super::profile::DriveCodec`]);
//! 5. with [`MasterConfig::distributed_clocks`], the clocks (`ecx_configdc`: propagation
//!    delays, offsets) and SYNC0 at the control period on every drive with a clock;
//! 6. SAFE-OP, then OP while process data cycles (a slave's SM watchdog needs outputs), and
//!    with SYNC0 until its first event has passed (a drive applies no outputs before it).
//!
//! [`CellBus::exchange`] then writes every drive's RxPDO into the I/O map (at the codec's
//! offsets, so any order of the objects works), sends one
//! process-data frame (one LRW), waits for it up to [`MasterConfig::receive_timeout`], checks
//! the working counter and reads the TxPDOs back into [`BusInputs`].
//!
//! # Supervision
//! A slave can leave OP while the loop runs: its SM watchdog drops it to SAFE-OP with an error
//! when outputs stop for longer than the watchdog (a stalled loop), and in SAFE-OP it ignores
//! the outputs, while the working counter need not change (an ESC may go on accepting the
//! writes). So every [`MasterConfig::state_check_interval`] an exchange also reads the AL states
//! (one broadcast round trip when all agree). A slave found in SAFE-OP is brought back the
//! way SOEM's own supervision does: its error acknowledged (SAFE-OP + ACK), then OP requested,
//! one step per exchange without waiting; meanwhile every exchange checks the states and
//! fails with [`EthercatError::State`] naming the slave and its AL status code, so the
//! controller faults on it and records why. Back in OP nothing moves by itself: the drives
//! latched their own fault (CiA 402) and need the operator's reset. A slave below SAFE-OP
//! (power-cycled, its configuration lost) is not reconfigured in the loop: it stays an
//! error until the master is opened again.
//!
//! # Timing
//! `exchange` costs one frame round trip: on a veth pair tens of microseconds; SOEM's receive
//! spins until the frame is back or the timeout passes. Every `state_check_interval` one
//! exchange also reads the AL states and, with distributed clocks, one drive's system time
//! difference (two more round trips), and while a slave is being brought back every exchange
//! does, plus one write per slave out of OP. With distributed clocks SOEM adds an FRMW
//! datagram of the reference clock's time to every frame. It does not allocate.
//!
//! # Licence
//! SOEM is GPL-2.0-only: a binary built with this feature and distributed is GPL-2.0.

use super::profile::{ConfiguredPdo, DriveCodec, DriveProfile, StartupSdo};
use super::soem::Soem;
use super::{FT_INPUT_BYTES, Scaling, SlaveIdentity};
use crate::canopen::od::{MappingEntry, ObjectAddr, PdoKind};
use crate::canopen::sdo::AbortCode;
use crate::{CellBus, Error, ErrorKind};
use ipc_types::bus::{BusInputs, BusOutputs};
use ipc_types::{MAX_ARMS, NUM_JOINTS, SCHEMA_VERSION};
use std::ffi::CString;
use std::time::{Duration, Instant};

/// SOEM's state codes (`ec_state`).
const STATE_SAFE_OP: u16 = 0x04;
const STATE_OP: u16 = 0x08;
/// The error flag of an AL status; written in AL control, the acknowledgement of an error.
const STATE_ERROR: u16 = 0x10;
const STATE_ACK: u16 = STATE_ERROR;
/// Slaves SOEM's context can hold (`EC_MAX_SLAVE` of ethercat-soem-ctx, entry 0 is the master's).
const MAX_SLAVES: u16 = 199;
/// CoE in a slave's SII mailbox protocols word (ETG.2010).
const MBX_PROTO_COE: u16 = 0x0004;
/// How long one SDO request of the start-up configuration may take.
const SDO_TIMEOUT: Duration = Duration::from_millis(500);

/// Where each device sits on the segment and what it must be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Arms on the line, 1..=[`MAX_ARMS`]: the first `arms` rows of `drive_positions` and
    /// entries of `ft_positions` are used, the others never read.
    pub arms: usize,
    /// Slave positions (1-based, in wire order) of arm A's six drives, then arm B's.
    pub drive_positions: [[u16; NUM_JOINTS]; MAX_ARMS],
    /// Slave positions of each arm's force/torque sensor; `None`: the sensors are not on
    /// this line (read over CAN, `hal::can::CanFt`), and the F/T half of the inputs is left
    /// as it was.
    pub ft_positions: Option<[u16; MAX_ARMS]>,
    /// What every sensor must report (the drives' identity is [`MasterConfig::drive`]'s).
    pub ft_identity: SlaveIdentity,
}

impl Default for Layout {
    /// The simulator's line: arm A's drives at 1..=6, arm B's at 7..=12, the sensors at 13, 14.
    fn default() -> Self {
        Self::sim(MAX_ARMS)
    }
}

impl Layout {
    /// The simulator's line of `arms` arms: each arm's six drives in turn (1..=6, 7..=12,
    /// ...), then one sensor per arm.
    pub fn sim(arms: usize) -> Self {
        let arms = arms.clamp(1, MAX_ARMS);
        let mut drive_positions = [[0u16; NUM_JOINTS]; MAX_ARMS];
        let mut ft_positions = [0u16; MAX_ARMS];
        let n = (arms * NUM_JOINTS) as u16;
        for a in 0..arms {
            for (j, p) in drive_positions[a].iter_mut().enumerate() {
                *p = (a * NUM_JOINTS + j + 1) as u16;
            }
            ft_positions[a] = n + 1 + a as u16;
        }
        Self {
            arms,
            drive_positions,
            ft_positions: Some(ft_positions),
            ft_identity: SlaveIdentity::SIM_FT,
        }
    }

    /// The number of slaves the layout names.
    pub const fn slave_count(&self) -> usize {
        self.arms * NUM_JOINTS
            + if self.ft_positions.is_some() {
                self.arms
            } else {
                0
            }
    }

    /// The drive positions of the arms on the line.
    pub fn drives(&self) -> &[[u16; NUM_JOINTS]] {
        &self.drive_positions[..self.arms.min(MAX_ARMS)]
    }

    /// The sensor positions of the arms on the line (empty: the sensors are elsewhere).
    pub fn sensors(&self) -> &[u16] {
        match &self.ft_positions {
            Some(p) => &p[..self.arms.min(MAX_ARMS)],
            None => &[],
        }
    }

    /// The simulator's line without its sensors: the drives alone at 1..=12.
    pub fn drives_only() -> Self {
        Self {
            ft_positions: None,
            ..Self::default()
        }
    }
}

/// Settings of [`EthercatBus::open`]. [`MasterConfig::sim`] gives the simulator's.
#[derive(Debug, Clone, PartialEq)]
pub struct MasterConfig {
    /// Network interface of the segment (`eth1`, a veth end).
    pub interface: String,
    pub layout: Layout,
    /// The drives' identity, PDO mapping and start-up SDOs (every drive of the line).
    pub drive: DriveProfile,
    pub scaling: Scaling,
    /// How long one exchange waits for its frame to come back; at most the control period.
    pub receive_timeout: Duration,
    /// How long each state change may take during [`EthercatBus::open`].
    pub state_timeout: Duration,
    /// How often an exchange also reads the slaves' AL states (see the module docs);
    /// `Duration::ZERO`: never (the states are then only read by [`EthercatBus::check_states`]).
    pub state_check_interval: Duration,
    /// Distributed clocks: measure the propagation delays and set the system-time offsets
    /// (`ecx_configdc`), and run SYNC0 every [`MasterConfig::cycle`] on every drive with a
    /// clock, before SAFE-OP. A drive in a cyclic synchronous mode refuses SAFE-OP without it.
    pub distributed_clocks: bool,
    /// The control period: SYNC0's cycle.
    pub cycle: Duration,
}

impl MasterConfig {
    /// The simulator's layout and scaling on `interface`, a 500 us receive budget.
    pub fn sim(interface: &str) -> Self {
        Self {
            interface: interface.to_owned(),
            layout: Layout::default(),
            drive: DriveProfile::sim(),
            scaling: Scaling::default(),
            receive_timeout: Duration::from_micros(500),
            state_timeout: Duration::from_secs(2),
            state_check_interval: Duration::from_millis(100),
            distributed_clocks: true,
            cycle: Duration::from_millis(1),
        }
    }
}

/// How far the drives' clocks are from the reference clock (the first slave with DC), from
/// their system time difference registers (0x092C), ns. The supervision reads one drive's
/// per state check, in turn.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DcSyncStats {
    /// Slaves whose SYNC0 runs.
    pub synced: usize,
    /// Differences read so far.
    pub samples: usize,
    pub p50_ns: u32,
    pub p99_ns: u32,
    pub max_ns: u32,
}

impl core::fmt::Display for DcSyncStats {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "distributed clocks on {} drives, sync error p50 {} ns, p99 {} ns, max {} ns over {} readings",
            self.synced, self.p50_ns, self.p99_ns, self.max_ns, self.samples
        )
    }
}

/// Sync-error readings kept (a ring: the latest this many).
const DC_SAMPLES: usize = 4096;
/// The system time difference register.
const REG_DC_SYSTEM_TIME_DIFF: u16 = 0x092C;
/// The start time of cyclic operation (the first SYNC0 event), system time.
const REG_DC_START_TIME: u16 = 0x0990;

/// An error of the EtherCAT master.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum EthercatError {
    /// The interface does not exist or SOEM could not open a raw socket on it.
    #[error(
        "EtherCAT interface {interface:?}: {why} (needs an existing interface and CAP_NET_RAW)"
    )]
    Interface { interface: String, why: String },
    /// Enumeration found another number of slaves than the layout names.
    #[error("EtherCAT on {interface:?}: found {found} slaves, the layout expects {expected}")]
    SlaveCount {
        interface: String,
        expected: usize,
        found: usize,
    },
    /// A slave's identity is not the one its position is configured for.
    #[error(
        "EtherCAT slave {position} ({role}): vendor {found_vendor:#010x} product {found_product:#010x}, expected vendor {expected_vendor:#010x} product {expected_product:#010x}"
    )]
    Identity {
        position: u16,
        role: &'static str,
        expected_vendor: u32,
        expected_product: u32,
        found_vendor: u32,
        found_product: u32,
    },
    /// A slave's revision is outside the configured range.
    #[error(
        "EtherCAT slave {position} ({role}): revision {found:#010x}, the configuration accepts {min:#010x}..={max:#010x}"
    )]
    Revision {
        position: u16,
        role: &'static str,
        found: u32,
        min: u32,
        max: u32,
    },
    /// The configured drive profile cannot carry what the controller needs.
    #[error("EtherCAT drive profile: {0}")]
    Profile(String),
    /// A slave's mapped process data has another size than the configured PDOs.
    #[error(
        "EtherCAT slave {position} ({role}): {found_out} output and {found_in} input bytes mapped, the configured PDOs make {expected_out} and {expected_in}{hint}"
    )]
    Mapping {
        position: u16,
        role: &'static str,
        expected_out: usize,
        expected_in: usize,
        found_out: usize,
        found_in: usize,
        /// Why it may differ (a slave without CoE keeps its own mapping).
        hint: &'static str,
    },
    /// A slave did not reach the requested state.
    #[error(
        "EtherCAT slave {position}: requested state {requested:#04x}, it is in {state:#04x} (AL status code {al_status_code:#06x})"
    )]
    State {
        position: u16,
        requested: u16,
        state: u16,
        al_status_code: u16,
    },
    /// An SDO of the start-up configuration was aborted or not answered.
    #[error("EtherCAT slave {position} ({role}): SDO {operation} of {object}{data} failed: {why}")]
    Sdo {
        position: u16,
        role: &'static str,
        operation: &'static str,
        object: ObjectAddr,
        /// What was written (`" = 0x..."`), empty for an upload.
        data: String,
        /// The abort code by name, or that no answer came.
        why: String,
        abort: Option<AbortCode>,
    },
    /// An object of the start-up configuration reads back other than what was written (or,
    /// for a fixed PDO, than the configuration says it holds).
    #[error(
        "EtherCAT slave {position} ({role}): {object} reads back {read} where {wrote} was written or expected"
    )]
    ReadBack {
        position: u16,
        role: &'static str,
        object: ObjectAddr,
        wrote: String,
        read: String,
    },
    /// A configuration value is out of range.
    #[error("EtherCAT layout: {0}")]
    Layout(String),
    /// No process-data frame came back within the receive timeout.
    #[error("EtherCAT process data: no frame back within {timeout_us} us")]
    NoFrame { timeout_us: u64 },
    /// The frame came back with a working counter other than the slaves' count.
    #[error("EtherCAT process data: working counter {got}, expected {expected}")]
    WorkingCounter { expected: i32, got: i32 },
}

impl Error for EthercatError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Interface { .. } => ErrorKind::Disconnected,
            Self::NoFrame { .. } => ErrorKind::Timeout,
            Self::WorkingCounter { .. }
            | Self::Mapping { .. }
            | Self::Identity { .. }
            | Self::Revision { .. }
            | Self::Sdo { .. }
            | Self::ReadBack { .. } => ErrorKind::Protocol,
            Self::State { .. } => ErrorKind::DeviceFault,
            Self::SlaveCount { .. } | Self::Layout(_) | Self::Profile(_) => ErrorKind::InvalidInput,
        }
    }
}

/// Offsets of one drive's PDOs in SOEM's I/O map.
#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    out_at: usize,
    in_at: usize,
}

/// The EtherCAT master as a [`CellBus`]. See the module docs.
pub struct EthercatBus {
    /// SOEM's context; its records point into its own boxed storage and I/O map.
    ctx: Soem,
    cfg: MasterConfig,
    /// Where the CiA 402 objects sit in every drive's PDOs.
    codec: DriveCodec,
    drives: [[Slot; NUM_JOINTS]; MAX_ARMS],
    /// Where each sensor's TxPDO sits in the I/O map (sensors have no outputs); `None` where
    /// the sensors are not on this line.
    fts: Option<[usize; MAX_ARMS]>,
    expected_wkc: i32,
    /// Where the I/O map's outputs end: `[0, outputs_len)` is written by the master.
    outputs_len: usize,
    last_seq: u64,
    /// When the next exchange reads the AL states.
    next_state_check: Instant,
    /// A slave was found out of OP and is being brought back: check on every exchange.
    recovering: bool,
    stats: SupervisionStats,
    /// Station addresses of the slaves whose SYNC0 runs, and the next one to read.
    dc_stations: Vec<u16>,
    dc_next: usize,
    /// The latest |system time difference| readings, ns.
    dc_diffs: Box<[u32; DC_SAMPLES]>,
    dc_count: usize,
}

/// What the master's supervision found and did (see the module docs).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SupervisionStats {
    /// AL state reads by exchanges.
    pub state_checks: u64,
    /// Times a slave was found out of OP while the line had been operational.
    pub drops: u64,
    /// Error acknowledgements and OP requests written to slaves.
    pub recovery_requests: u64,
    /// Times every slave was back in OP after a drop.
    pub recoveries: u64,
}

impl core::fmt::Debug for EthercatBus {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("EthercatBus")
            .field("interface", &self.cfg.interface)
            .field("expected_wkc", &self.expected_wkc)
            .finish_non_exhaustive()
    }
}

// SAFETY: the SOEM context's raw pointers point into heap allocations owned by `Soem` itself
// (boxed, so they do not move with the value) and SOEM's `ecx_*` functions keep no
// thread-local state: the bus may move to the thread that runs the hard loop. It is not
// `Sync`: every call takes `&mut self`.
unsafe impl Send for EthercatBus {}

impl EthercatBus {
    /// Opens the segment and brings every slave to OP. See the module docs.
    ///
    /// # Errors
    /// Every [`EthercatError`] but the process-data ones, naming the slave and what was
    /// expected. Nothing has been commanded to any drive when this fails.
    pub fn open(cfg: MasterConfig) -> Result<Self, EthercatError> {
        validate_layout(&cfg.layout)?;
        let codec = cfg
            .drive
            .codec()
            .map_err(|e| EthercatError::Profile(e.to_string()))?;
        let (mut ctx, found) = enumerate(&cfg.interface)?;
        let expected = cfg.layout.slave_count();
        if found != expected || ctx.slave_count() != expected {
            return Err(EthercatError::SlaveCount {
                interface: cfg.interface.clone(),
                expected,
                found: found.max(ctx.slave_count()),
            });
        }
        let roles = roles(&cfg.layout, cfg.drive.identity);
        for (position, (role, identity)) in roles.iter().enumerate().skip(1) {
            let s = &ctx.slave(position);
            if s.eep_man() != identity.vendor_id || s.eep_id() != identity.product_code {
                return Err(EthercatError::Identity {
                    position: position as u16,
                    role,
                    expected_vendor: identity.vendor_id,
                    expected_product: identity.product_code,
                    found_vendor: s.eep_man(),
                    found_product: s.eep_id(),
                });
            }
            let (min, max) = cfg.drive.revisions;
            if *role == "drive" && !(min..=max).contains(&s.eep_rev()) {
                return Err(EthercatError::Revision {
                    position: position as u16,
                    role,
                    found: s.eep_rev(),
                    min,
                    max,
                });
            }
        }
        // In PRE-OP since ecx_config_init: each drive's start-up SDOs and PDOs over CoE,
        // before SOEM sizes the process data from them.
        for (position, (role, _)) in roles.iter().enumerate().skip(1) {
            let position = position as u16;
            if *role == "drive" && ctx.slave(usize::from(position)).mbx_proto() & MBX_PROTO_COE != 0
            {
                let mut sdo = Sdo {
                    ctx: &mut ctx,
                    position,
                    role,
                };
                for w in &cfg.drive.startup {
                    sdo.startup(w)?;
                }
                sdo.assign(PdoKind::Rx, &cfg.drive.rxpdos)?;
                sdo.assign(PdoKind::Tx, &cfg.drive.txpdos)?;
            }
        }
        // The master requests SAFE-OP itself, once the clocks and SYNC0 are set (SOEM would
        // request it at the end of the mapping).
        ctx.set_manual_state_change(true);
        let _io_bytes = ctx.config_map_group();
        let base = ctx.io_map.as_ptr() as usize;
        let offset = |p: *const u8| (p as usize).saturating_sub(base);
        let mut drives = [[Slot::default(); NUM_JOINTS]; MAX_ARMS];
        let mut fts = cfg.layout.ft_positions.map(|_| [0usize; MAX_ARMS]);
        for (position, (role, _)) in roles.iter().enumerate().skip(1) {
            let s = &ctx.slave(position);
            let drive = *role == "drive";
            let (want_out, want_in) = if drive {
                (codec.output_bytes, codec.input_bytes)
            } else {
                (0, FT_INPUT_BYTES)
            };
            let (out, inp) = (s.output_bytes() as usize, s.input_bytes() as usize);
            if out != want_out || inp != want_in || s.output_start_bit() != 0 {
                return Err(EthercatError::Mapping {
                    position: position as u16,
                    role,
                    expected_out: want_out,
                    expected_in: want_in,
                    found_out: out,
                    found_in: inp,
                    hint: if drive && s.mbx_proto() & MBX_PROTO_COE == 0 {
                        " (the drive has no CoE: its own mapping must be the configured one)"
                    } else {
                        ""
                    },
                });
            }
        }
        for (slots, positions) in drives.iter_mut().zip(cfg.layout.drives()) {
            for (slot, &p) in slots.iter_mut().zip(positions) {
                let s = &ctx.slave(usize::from(p));
                *slot = Slot {
                    out_at: offset(s.outputs_ptr()),
                    in_at: offset(s.inputs_ptr()),
                };
            }
        }
        if let Some(fts) = &mut fts {
            for (at, &p) in fts.iter_mut().zip(cfg.layout.sensors()) {
                *at = offset(ctx.slave(usize::from(p)).inputs_ptr());
            }
        }
        let dc_stations = if cfg.distributed_clocks {
            configure_dc(&mut ctx, &roles, cfg.cycle)
        } else {
            Vec::new()
        };
        let (outputs_wkc, inputs_wkc) = ctx.group_wkc();
        let expected_wkc = 2 * i32::from(outputs_wkc) + i32::from(inputs_wkc);
        let outputs_len = ctx.slave(0).output_bytes() as usize;
        let mut bus = Self {
            ctx,
            cfg,
            codec,
            drives,
            fts,
            expected_wkc,
            outputs_len,
            last_seq: 0,
            next_state_check: Instant::now(),
            recovering: false,
            stats: SupervisionStats::default(),
            dc_stations,
            dc_next: 0,
            dc_diffs: Box::new([0; DC_SAMPLES]),
            dc_count: 0,
        };
        // A drive in a cyclic synchronous mode checks the clocks and SYNC0 on this transition.
        bus.ctx.set_requested_state(0, STATE_SAFE_OP);
        bus.ctx.write_state(0);
        bus.require_state(STATE_SAFE_OP)?;
        bus.go_operational()?;
        bus.wait_for_sync0()?;
        bus.next_state_check = Instant::now() + bus.cfg.state_check_interval;
        Ok(bus)
    }

    /// The line this master runs.
    pub fn layout(&self) -> &Layout {
        &self.cfg.layout
    }

    /// The working counter a complete exchange returns (2 per slave with outputs, 1 per slave
    /// with inputs).
    pub fn expected_wkc(&self) -> i32 {
        self.expected_wkc
    }

    /// Reads every slave's AL state and returns the first that is not in OP, with its AL
    /// status code (a slave's SM watchdog drops it to SAFE-OP with 0x001B when cycles stop).
    /// One broadcast round trip when all agree, more when they differ. The exchanges' own
    /// supervision (module docs) reads the states at [`MasterConfig::state_check_interval`];
    /// this reads them now and changes nothing.
    ///
    /// # Errors
    /// [`EthercatError::State`] for the first slave not in OP.
    pub fn check_states(&mut self) -> Result<(), EthercatError> {
        self.ctx.read_state();
        match self.first_not_in(STATE_OP) {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// What the supervision found and did so far.
    pub fn supervision(&self) -> SupervisionStats {
        self.stats
    }

    /// The drives' sync error so far; `None` without distributed clocks.
    pub fn dc_sync(&self) -> Option<DcSyncStats> {
        if self.dc_stations.is_empty() {
            return None;
        }
        let n = self.dc_count.min(DC_SAMPLES);
        let mut v = self.dc_diffs[..n].to_vec();
        v.sort_unstable();
        let at = |q: f64| {
            v.get(((n as f64 - 1.0) * q).round() as usize)
                .copied()
                .unwrap_or(0)
        };
        Some(DcSyncStats {
            synced: self.dc_stations.len(),
            samples: self.dc_count,
            p50_ns: at(0.5),
            p99_ns: at(0.99),
            max_ns: v.last().copied().unwrap_or(0),
        })
    }

    /// Each synced drive's position and the propagation delay SOEM measured to it from the
    /// reference clock, ns.
    pub fn dc_delays(&self) -> Vec<(u16, i32)> {
        (1..=self.ctx.slave_count())
            .filter(|&p| self.dc_stations.contains(&self.ctx.slave(p).config_addr()))
            .map(|p| (p as u16, self.ctx.slave(p).propagation_delay_ns()))
            .collect()
    }

    /// Reads the next synced drive's system time difference (one round trip).
    fn read_dc_diff(&mut self) {
        let Some(&station) = self.dc_stations.get(self.dc_next) else {
            return;
        };
        self.dc_next = (self.dc_next + 1) % self.dc_stations.len();
        let mut b = [0u8; 4];
        if self.ctx.fprd(station, REG_DC_SYSTEM_TIME_DIFF, &mut b) == 1 {
            let v = u32::from_le_bytes(b) & 0x7FFF_FFFF;
            self.dc_diffs[self.dc_count % DC_SAMPLES] = v;
            self.dc_count += 1;
        }
    }

    /// One supervision step (see the module docs): reads the AL states; for each slave in
    /// SAFE-OP, acknowledges its error or, without one, requests OP. Never waits for a state.
    fn supervise(&mut self) -> Result<(), EthercatError> {
        self.stats.state_checks += 1;
        self.read_dc_diff();
        self.ctx.read_state();
        let Some(first) = self.first_not_in(STATE_OP) else {
            if self.recovering {
                self.recovering = false;
                self.stats.recoveries += 1;
            }
            return Ok(());
        };
        if !self.recovering {
            self.recovering = true;
            self.stats.drops += 1;
        }
        for position in 1..=self.ctx.slave_count() as u16 {
            let state = self.ctx.slave(usize::from(position)).state();
            let request = match state {
                s if s == STATE_SAFE_OP | STATE_ERROR => STATE_SAFE_OP | STATE_ACK,
                STATE_SAFE_OP => STATE_OP,
                _ => continue,
            };
            self.ctx.set_requested_state(usize::from(position), request);
            self.ctx.write_state(position);
            self.stats.recovery_requests += 1;
        }
        Err(first)
    }

    fn require_state(&mut self, state: u16) -> Result<(), EthercatError> {
        if self.ctx.state_check(0, state, self.cfg.state_timeout) == state {
            return Ok(());
        }
        Err(self.state_error(state))
    }

    /// The first slave not in `requested` (or with its error flag set), after reading states.
    fn state_error(&mut self, requested: u16) -> EthercatError {
        self.ctx.read_state();
        self.first_not_in(requested)
            .unwrap_or(EthercatError::State {
                position: 0,
                requested,
                state: self.ctx.slave(0).state(),
                al_status_code: 0,
            })
    }

    fn first_not_in(&self, requested: u16) -> Option<EthercatError> {
        (1..=self.ctx.slave_count()).find_map(|position| {
            let s = &self.ctx.slave(position);
            (s.state() != requested).then(|| EthercatError::State {
                position: position as u16,
                requested,
                state: s.state(),
                al_status_code: s.al_status_code(),
            })
        })
    }

    /// With SYNC0 set, cycles process data (outputs all zero) until the reference clock has
    /// passed the first SYNC0 event of every synced drive: before it a drive applies no
    /// outputs, and the line is not ready.
    fn wait_for_sync0(&mut self) -> Result<(), EthercatError> {
        let mut start = 0u64;
        for k in 0..self.dc_stations.len() {
            let mut b = [0u8; 8];
            if self
                .ctx
                .fprd(self.dc_stations[k], REG_DC_START_TIME, &mut b)
                == 1
            {
                start = start.max(u64::from_le_bytes(b));
            }
        }
        if start == 0 {
            return Ok(());
        }
        let deadline = Instant::now() + self.cfg.state_timeout;
        while Instant::now() < deadline {
            self.ctx.send_processdata();
            self.ctx.receive_processdata(self.cfg.receive_timeout);
            let now = self.ctx.dc_time() as u64;
            if now > start + self.cfg.cycle.as_nanos() as u64 {
                return Ok(());
            }
            std::thread::sleep(self.cfg.cycle);
        }
        Err(EthercatError::Layout(format!(
            "SYNC0 did not start within {} ms (the reference clock reads {} ns, the first event is at {start} ns)",
            self.cfg.state_timeout.as_millis(),
            self.ctx.dc_time()
        )))
    }

    /// Requests OP for every slave while process data cycles with all-zero outputs (every
    /// drive's controlword 0: disable voltage).
    fn go_operational(&mut self) -> Result<(), EthercatError> {
        self.ctx.io_map[..self.outputs_len].fill(0);
        self.ctx.set_requested_state(0, STATE_OP);
        self.ctx.write_state(0);
        let deadline = Instant::now() + self.cfg.state_timeout;
        while Instant::now() < deadline {
            self.ctx.send_processdata();
            self.ctx.receive_processdata(self.cfg.receive_timeout);
            if self.ctx.state_check(0, STATE_OP, Duration::from_millis(5)) == STATE_OP {
                return Ok(());
            }
        }
        Err(self.state_error(STATE_OP))
    }
}

impl CellBus for EthercatBus {
    type Error = EthercatError;

    fn exchange(
        &mut self,
        outputs: &BusOutputs,
        inputs: &mut BusInputs,
    ) -> Result<(), Self::Error> {
        let s = self.cfg.scaling;
        let c = self.codec;
        let arms = self.cfg.layout.drives().len();
        for a in 0..arms {
            for j in 0..NUM_JOINTS {
                let at = self.drives[a][j].out_at;
                let image = &mut self.ctx.io_map[at..at + c.output_bytes];
                s.encode_drive_output(&c, &outputs.drives[a][j], image);
            }
        }
        self.ctx.send_processdata();
        let wkc = self.ctx.receive_processdata(self.cfg.receive_timeout);
        if wkc < 0 {
            return Err(EthercatError::NoFrame {
                timeout_us: self.cfg.receive_timeout.as_micros() as u64,
            });
        }
        if wkc != self.expected_wkc {
            return Err(EthercatError::WorkingCounter {
                expected: self.expected_wkc,
                got: wkc,
            });
        }
        let mut fresh = *inputs;
        fresh.schema_version = SCHEMA_VERSION;
        // The frame read the inputs the devices latched before it wrote these outputs: they
        // answer the previous exchange's.
        fresh.applied_seq = self.last_seq;
        fresh.stamp_ns = crate::monotonic_ns();
        fresh.arm_count = arms as u8;
        for a in 0..arms {
            for j in 0..NUM_JOINTS {
                let at = self.drives[a][j].in_at;
                let image = &self.ctx.io_map[at..at + c.input_bytes];
                fresh.drives[a][j] = s.decode_drive_input(&c, image);
            }
            if let Some(fts) = &self.fts {
                let at = fts[a];
                let mut buf = [0u8; FT_INPUT_BYTES];
                buf.copy_from_slice(&self.ctx.io_map[at..at + FT_INPUT_BYTES]);
                fresh.ft[a] = s.decode_ft_input(&buf);
            }
        }
        self.last_seq = outputs.seq;
        *inputs = fresh;
        let interval = self.cfg.state_check_interval;
        if self.recovering || (!interval.is_zero() && Instant::now() >= self.next_state_check) {
            self.next_state_check = Instant::now() + interval;
            self.supervise()?;
        }
        Ok(())
    }
}

/// Role and identity of every position, index 0 unused.
/// SDO access to one slave in PRE-OP through SOEM's mailbox functions, for start-up only.
struct Sdo<'a> {
    ctx: &'a mut Soem,
    position: u16,
    role: &'static str,
}

impl Sdo<'_> {
    /// The abort SOEM recorded for the last request, draining its error list.
    fn abort(&mut self) -> Option<AbortCode> {
        let mut abort = None;
        while let Some(e) = self.ctx.pop_error() {
            if e.abort_code != 0 {
                abort = Some(AbortCode(e.abort_code));
            }
        }
        abort
    }

    fn failed(
        &mut self,
        operation: &'static str,
        object: ObjectAddr,
        data: &[u8],
    ) -> EthercatError {
        let abort = self.abort();
        EthercatError::Sdo {
            position: self.position,
            role: self.role,
            operation,
            object,
            data: if data.is_empty() {
                String::new()
            } else {
                format!(" = {}", hex(data))
            },
            why: abort.map_or_else(
                || format!("no answer within {} ms", SDO_TIMEOUT.as_millis()),
                |a| a.to_string(),
            ),
            abort,
        }
    }

    fn download(&mut self, object: ObjectAddr, data: &[u8]) -> Result<(), EthercatError> {
        let _ = self.abort();
        let wkc = self
            .ctx
            .sdo_write(self.position, object.index, object.sub, data, SDO_TIMEOUT);
        if wkc <= 0 || self.ctx.is_err() {
            return Err(self.failed("download", object, data));
        }
        Ok(())
    }

    /// The object's bytes (at most 8: the start-up values, mapping and assignment entries).
    fn upload(&mut self, object: ObjectAddr) -> Result<Vec<u8>, EthercatError> {
        let _ = self.abort();
        let mut buf = [0u8; 8];
        let (wkc, n) = self.ctx.sdo_read(
            self.position,
            object.index,
            object.sub,
            &mut buf,
            SDO_TIMEOUT,
        );
        let got = buf[..n].to_vec();
        if wkc <= 0 || self.ctx.is_err() {
            return Err(self.failed("upload", object, &[]));
        }
        Ok(got)
    }

    /// Reads `object` back and compares it with what was written.
    fn read_back(&mut self, object: ObjectAddr, wrote: &[u8]) -> Result<(), EthercatError> {
        let read = self.upload(object)?;
        if read.len() < wrote.len() || read[..wrote.len()] != wrote[..] {
            return Err(EthercatError::ReadBack {
                position: self.position,
                role: self.role,
                object,
                wrote: hex(wrote),
                read: hex(&read),
            });
        }
        Ok(())
    }

    /// Writes one start-up SDO and reads it back.
    fn startup(&mut self, w: &StartupSdo) -> Result<(), EthercatError> {
        self.download(w.object, &w.data)?;
        self.read_back(w.object, &w.data)
    }

    /// Assigns `pdos` to the sync manager of `kind` the CiA 301 way (assignment count 0, each
    /// writable PDO's mapping, the assignment entries, their count), reads every written
    /// object back, and checks that each fixed PDO maps what the configuration says.
    fn assign(&mut self, kind: PdoKind, pdos: &[ConfiguredPdo]) -> Result<(), EthercatError> {
        let assign = kind.assign_index();
        let mut written: Vec<(ObjectAddr, Vec<u8>)> = Vec::new();
        let mut put = |s: &mut Self, object: ObjectAddr, data: &[u8]| {
            s.download(object, data)?;
            written.retain(|(o, _)| *o != object);
            written.push((object, data.to_vec()));
            Ok::<(), EthercatError>(())
        };
        put(self, ObjectAddr::new(assign, 0), &[0])?;
        for p in pdos.iter().filter(|p| !p.fixed) {
            for (object, data, n) in p.mapping.downloads(p.index) {
                put(self, object, &data[..n])?;
            }
        }
        for (k, p) in pdos.iter().enumerate() {
            put(
                self,
                ObjectAddr::new(assign, k as u8 + 1),
                &p.index.to_le_bytes(),
            )?;
        }
        put(self, ObjectAddr::new(assign, 0), &[pdos.len() as u8])?;
        for (object, wrote) in &written {
            self.read_back(*object, wrote)?;
        }
        for p in pdos.iter().filter(|p| p.fixed) {
            let count = ObjectAddr::new(p.index, 0);
            let read = self.upload(count)?;
            if read.first().copied() != Some(p.mapping.len() as u8) {
                return Err(EthercatError::ReadBack {
                    position: self.position,
                    role: self.role,
                    object: count,
                    wrote: format!(
                        "{} entries (the configuration's fixed PDO)",
                        p.mapping.len()
                    ),
                    read: hex(&read),
                });
            }
            for (k, e) in p.mapping.entries().iter().enumerate() {
                let object = ObjectAddr::new(p.index, k as u8 + 1);
                let read = self.upload(object)?;
                let mut b = [0u8; 4];
                b[..read.len().min(4)].copy_from_slice(&read[..read.len().min(4)]);
                if MappingEntry::from_u32(u32::from_le_bytes(b)) != *e {
                    return Err(EthercatError::ReadBack {
                        position: self.position,
                        role: self.role,
                        object,
                        wrote: format!("{:#010x} (the configuration's fixed PDO)", e.to_u32()),
                        read: hex(&read),
                    });
                }
            }
        }
        Ok(())
    }
}

/// Distributed clocks in PRE-OP: SOEM measures the propagation delays from the latched
/// receive times and writes every clock's offset and delay (`ecx_configdc`), then SYNC0 runs
/// every `cycle` on each drive with a clock (`ecx_dcsync0`, first event about 100 ms ahead, no
/// shift). From then on every process-data frame carries the reference clock's time to the
/// others (SOEM's FRMW), which follow it. Returns the stations whose SYNC0 runs.
fn configure_dc(
    ctx: &mut Soem,
    roles: &[(&'static str, SlaveIdentity)],
    cycle: Duration,
) -> Vec<u16> {
    if !ctx.config_dc() {
        return Vec::new();
    }
    let cycle_ns = u32::try_from(cycle.as_nanos()).unwrap_or(u32::MAX);
    let mut stations = Vec::new();
    for (position, (role, _)) in roles.iter().enumerate().skip(1) {
        let s = ctx.slave(position);
        if *role == "drive" && s.has_dc() {
            let station = s.config_addr();
            ctx.dcsync0(position as u16, true, cycle_ns, 0);
            stations.push(station);
        }
    }
    stations
}

/// Opens `interface` and enumerates the line (`ecx_init`, `ecx_config_init`: station
/// addresses, SII, every slave requested to PRE-OP); returns the context and the count found.
fn enumerate(interface: &str) -> Result<(Soem, usize), EthercatError> {
    let iface_err = |why: String| EthercatError::Interface {
        interface: interface.to_owned(),
        why,
    };
    let c_iface = CString::new(interface)
        .map_err(|_| iface_err("the name contains a NUL byte".to_owned()))?;
    // SOEM's ecx_init ignores most socket errors: check the interface first.
    // SAFETY: `c_iface` is a valid NUL-terminated string.
    if unsafe { libc::if_nametoindex(c_iface.as_ptr()) } == 0 {
        return Err(iface_err(format!(
            "no such interface ({})",
            std::io::Error::last_os_error()
        )));
    }
    let mut ctx = Soem::new();
    if ctx.init(&c_iface) <= 0 {
        return Err(iface_err("ecx_init failed".to_owned()));
    }
    let found = ctx.config_init().max(0) as usize;
    Ok((ctx, found))
}

/// One slave as [`scan`] found it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScannedSlave {
    /// 1-based, in wire order.
    pub position: u16,
    /// The station address the master gave it.
    pub station: u16,
    pub identity: SlaveIdentity,
    pub revision: u32,
    /// The SII's device name.
    pub name: String,
    /// AL state and status code after enumeration (PRE-OP when it is fine).
    pub state: u16,
    pub al_status_code: u16,
    /// The SII's mailbox protocols (bit 0x02 EoE, 0x04 CoE, 0x08 FoE, 0x10 SoE).
    pub mailbox_protocols: u16,
    /// Whether the slave has a distributed clock.
    pub dc: bool,
}

impl ScannedSlave {
    /// The mailbox protocols by name (`CoE, FoE`), `-` without a mailbox.
    pub fn protocols(&self) -> String {
        let names: Vec<&str> = [(0x02, "EoE"), (0x04, "CoE"), (0x08, "FoE"), (0x10, "SoE")]
            .iter()
            .filter(|(bit, _)| self.mailbox_protocols & bit != 0)
            .map(|(_, n)| *n)
            .collect();
        if names.is_empty() {
            "-".to_owned()
        } else {
            names.join(", ")
        }
    }

    /// The AL state by name (`PRE-OP`, `SAFE-OP + ERROR`).
    pub fn state_name(&self) -> String {
        let base = match self.state & 0x0F {
            0x01 => "INIT",
            0x02 => "PRE-OP",
            0x03 => "BOOT",
            0x04 => "SAFE-OP",
            0x08 => "OP",
            _ => "NONE",
        };
        if self.state & STATE_ERROR != 0 {
            format!("{base} + ERROR")
        } else {
            base.to_owned()
        }
    }
}

/// Enumerates the line on `interface` and lists every slave, the way `ethercat slaves` or
/// SOEM's slaveinfo does. Leaves the slaves in PRE-OP; writes no process data and no SDO.
///
/// # Errors
/// [`EthercatError::Interface`] when the interface cannot be opened.
pub fn scan(interface: &str) -> Result<Vec<ScannedSlave>, EthercatError> {
    let (mut ctx, _) = enumerate(interface)?;
    ctx.read_state();
    Ok((1..=ctx.slave_count())
        .map(|p| {
            let s = &ctx.slave(p);
            ScannedSlave {
                position: p as u16,
                station: s.config_addr(),
                identity: SlaveIdentity {
                    vendor_id: s.eep_man(),
                    product_code: s.eep_id(),
                },
                revision: s.eep_rev(),
                name: s.name(),
                state: s.state(),
                al_status_code: s.al_status_code(),
                mailbox_protocols: s.mbx_proto(),
                dc: s.has_dc(),
            }
        })
        .collect())
}

/// Little-endian bytes as the number they encode, `0x...`.
fn hex(data: &[u8]) -> String {
    let mut s = String::from("0x");
    for b in data.iter().rev() {
        s += &format!("{b:02x}");
    }
    s
}

fn roles(layout: &Layout, drive: SlaveIdentity) -> Vec<(&'static str, SlaveIdentity)> {
    let mut v = vec![("master", drive); layout.slave_count() + 1];
    for arm in layout.drives() {
        for &p in arm {
            v[usize::from(p)] = ("drive", drive);
        }
    }
    for &p in layout.sensors() {
        v[usize::from(p)] = ("force/torque sensor", layout.ft_identity);
    }
    v
}

/// Every position in 1..=N exactly once.
fn validate_layout(layout: &Layout) -> Result<(), EthercatError> {
    if !(1..=MAX_ARMS).contains(&layout.arms) {
        return Err(EthercatError::Layout(format!(
            "{} arms, expected 1..={MAX_ARMS}",
            layout.arms
        )));
    }
    let n = layout.slave_count();
    if n > usize::from(MAX_SLAVES) {
        return Err(EthercatError::Layout(format!(
            "{n} slaves, SOEM holds {MAX_SLAVES}"
        )));
    }
    let mut seen = vec![false; n + 1];
    let all = layout.drives().iter().flatten().chain(layout.sensors());
    for &p in all {
        let i = usize::from(p);
        if i == 0 || i > n {
            return Err(EthercatError::Layout(format!(
                "slave position {p} is outside 1..={n}"
            )));
        }
        if seen[i] {
            return Err(EthercatError::Layout(format!(
                "slave position {p} is given to two devices"
            )));
        }
        seen[i] = true;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_of_drives_alone_has_twelve_slaves() {
        let l = Layout::drives_only();
        assert_eq!(l.slave_count(), 12);
        assert!(validate_layout(&l).is_ok());
        let mut l = Layout::drives_only();
        l.drive_positions[1][5] = 13;
        let e = validate_layout(&l).expect_err("outside");
        assert!(e.to_string().contains("outside 1..=12"), "{e}");
    }

    #[test]
    fn a_one_arm_line_has_its_six_drives_then_its_sensor() {
        let l = Layout::sim(1);
        assert_eq!(l.slave_count(), 7);
        assert_eq!(l.drives(), &[[1, 2, 3, 4, 5, 6]]);
        assert_eq!(l.sensors(), &[7]);
        assert!(validate_layout(&l).is_ok());
        let e = validate_layout(&Layout { arms: 0, ..l }).expect_err("no arm");
        assert!(e.to_string().contains("0 arms"), "{e}");
    }

    #[test]
    fn the_default_layout_is_valid_and_a_duplicate_is_refused() {
        assert!(validate_layout(&Layout::default()).is_ok());
        let mut l = Layout {
            ft_positions: Some([13, 3]),
            ..Layout::default()
        };
        let e = validate_layout(&l).expect_err("duplicate");
        assert!(
            e.to_string().contains("position 3 is given to two devices"),
            "{e}"
        );
        l.ft_positions = Some([13, 15]);
        let e = validate_layout(&l).expect_err("outside");
        assert!(
            e.to_string().contains("position 15 is outside 1..=14"),
            "{e}"
        );
    }

    #[test]
    fn a_missing_interface_is_named() {
        let e = EthercatBus::open(MasterConfig::sim("vservo-no-such0")).expect_err("no iface");
        assert!(
            e.to_string()
                .contains("\"vservo-no-such0\": no such interface"),
            "{e}"
        );
        assert_eq!(e.kind(), ErrorKind::Disconnected);
    }
}
