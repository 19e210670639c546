//! The master's own thin context over SOEM's C API (`ethercat-soem-sys`): the storage an
//! `ecx_contextt` points into, and safe calls for what [`super::master`] needs.
//!
//! `ethercat-soem-ctx` wraps the same context but exposes neither raw register access
//! (`ecx_FPRD`: distributed-clock registers, diagnostics) nor
//! `ecx_dcsync0`, `ecx_reconfig_slave` or `ecx_recover_slave`; this one does, and nothing
//! more than the master uses.
//!
//! Everything SOEM's context points to lives in boxes owned by [`Soem`], so the context's
//! pointers stay valid however the `Soem` value moves; the I/O map too (SOEM's slave and
//! group records point into it after `ecx_config_map_group`).

use ethercat_soem_sys as sys;
use std::ffi::{CStr, CString, c_int, c_void};
use std::mem::zeroed;
use std::time::Duration;

/// `EC_MAXSLAVE` of the SOEM this links: entry 0 is the master's.
pub const MAX_SLAVES: usize = 200;
/// `EC_MAXGROUP`.
const MAX_GROUPS: usize = 2;
/// `EC_MAXEEPBITMAP` and `EC_MAXEEPBUF`.
const EEP_BITMAP: usize = 128;
const EEP_BUF: usize = EEP_BITMAP << 5;
/// `EC_MAX_MAPT`.
const MAX_MAPT: usize = 1;
/// Bytes of the process-data I/O map.
pub const IO_MAP_BYTES: usize = 4096;
/// SOEM's timeout of one register round trip (`EC_TIMEOUTRET`), us.
const TIMEOUT_RET_US: c_int = 2000;

/// One slave's record as SOEM keeps it (read-only view).
#[derive(Clone, Copy)]
pub struct Slave<'a>(&'a sys::ec_slavet);

impl core::fmt::Debug for Slave<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Slave")
            .field("station", &self.config_addr())
            .field("state", &self.state())
            .finish_non_exhaustive()
    }
}

impl Slave<'_> {
    pub fn state(&self) -> u16 {
        self.0.state
    }
    pub fn al_status_code(&self) -> u16 {
        self.0.ALstatuscode
    }
    pub fn config_addr(&self) -> u16 {
        self.0.configadr
    }
    pub fn eep_man(&self) -> u32 {
        self.0.eep_man
    }
    pub fn eep_id(&self) -> u32 {
        self.0.eep_id
    }
    pub fn eep_rev(&self) -> u32 {
        self.0.eep_rev
    }
    pub fn mbx_proto(&self) -> u16 {
        self.0.mbx_proto
    }
    pub fn has_dc(&self) -> bool {
        self.0.hasdc != 0
    }
    /// Propagation delay from the reference clock SOEM measured (`ecx_configdc`), ns.
    pub fn propagation_delay_ns(&self) -> i32 {
        self.0.pdelay
    }
    pub fn output_bytes(&self) -> u32 {
        self.0.Obytes
    }
    pub fn input_bytes(&self) -> u32 {
        self.0.Ibytes
    }
    pub fn output_start_bit(&self) -> u8 {
        self.0.Ostartbit
    }
    /// Where the slave's outputs start in the I/O map (null before mapping).
    pub fn outputs_ptr(&self) -> *const u8 {
        self.0.outputs
    }
    /// Where the slave's inputs start in the I/O map (null before mapping).
    pub fn inputs_ptr(&self) -> *const u8 {
        self.0.inputs
    }
    /// The SII's device name.
    pub fn name(&self) -> String {
        // SAFETY: SOEM writes `name` as a NUL-terminated string of at most EC_MAXNAME bytes
        // into a 41-byte array that starts zeroed.
        unsafe { CStr::from_ptr(self.0.name.as_ptr()) }
            .to_string_lossy()
            .into_owned()
    }
}

/// An SOEM error from its error list.
#[derive(Debug, Clone, Copy)]
pub struct SoemError {
    /// The SDO abort code, 0 for other errors.
    pub abort_code: u32,
}

/// SOEM's context and everything it points into. See the module docs.
pub struct Soem {
    ctx: sys::ecx_contextt,
    _port: Box<sys::ecx_portt>,
    slaves: Box<[sys::ec_slavet; MAX_SLAVES]>,
    slave_count: Box<c_int>,
    groups: Box<[sys::ec_groupt; MAX_GROUPS]>,
    _esibuf: Box<[u8; EEP_BUF]>,
    _esimap: Box<[u32; EEP_BITMAP]>,
    _elist: Box<sys::ec_eringt>,
    _idxstack: Box<sys::ec_idxstackT>,
    _ecaterror: Box<sys::boolean>,
    dc_time: Box<i64>,
    _smcommtype: Box<[sys::ec_SMcommtypet; MAX_MAPT]>,
    _pdoassign: Box<[sys::ec_PDOassignt; MAX_MAPT]>,
    _pdodesc: Box<[sys::ec_PDOdesct; MAX_MAPT]>,
    _eepsm: Box<sys::ec_eepromSMt>,
    _eepfmmu: Box<sys::ec_eepromFMMUt>,
    /// The process-data image; SOEM's records point into it once mapped.
    pub io_map: Box<[u8; IO_MAP_BYTES]>,
}

impl core::fmt::Debug for Soem {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Soem")
            .field("slaves", &self.slave_count())
            .finish_non_exhaustive()
    }
}

/// A zeroed heap value of a plain C type.
fn zeroed_box<T>() -> Box<T> {
    // SAFETY: only used for SOEM's C structs and arrays of them, for which all-zero bytes are
    // a valid (empty) value, as SOEM's own static context starts.
    Box::new(unsafe { zeroed() })
}

impl Soem {
    /// An empty context (no interface opened yet).
    pub fn new() -> Self {
        let mut port = zeroed_box::<sys::ecx_portt>();
        let mut slaves = zeroed_box::<[sys::ec_slavet; MAX_SLAVES]>();
        let mut slave_count = Box::new(0 as c_int);
        let mut groups = zeroed_box::<[sys::ec_groupt; MAX_GROUPS]>();
        let mut esibuf = Box::new([0u8; EEP_BUF]);
        let mut esimap = Box::new([0u32; EEP_BITMAP]);
        let mut elist = zeroed_box::<sys::ec_eringt>();
        let mut idxstack = zeroed_box::<sys::ec_idxstackT>();
        let mut ecaterror = Box::new(0 as sys::boolean);
        let mut dc_time = Box::new(0i64);
        let mut smcommtype = zeroed_box::<[sys::ec_SMcommtypet; MAX_MAPT]>();
        let mut pdoassign = zeroed_box::<[sys::ec_PDOassignt; MAX_MAPT]>();
        let mut pdodesc = zeroed_box::<[sys::ec_PDOdesct; MAX_MAPT]>();
        let mut eepsm = zeroed_box::<sys::ec_eepromSMt>();
        let mut eepfmmu = zeroed_box::<sys::ec_eepromFMMUt>();
        let ctx = sys::ecx_contextt {
            port: &mut *port,
            slavelist: slaves.as_mut_ptr(),
            slavecount: &mut *slave_count,
            maxslave: MAX_SLAVES as c_int,
            grouplist: groups.as_mut_ptr(),
            maxgroup: MAX_GROUPS as c_int,
            esibuf: esibuf.as_mut_ptr(),
            esimap: esimap.as_mut_ptr(),
            esislave: 0,
            elist: &mut *elist,
            idxstack: &mut *idxstack,
            ecaterror: &mut *ecaterror,
            DCtime: &mut *dc_time,
            SMcommtype: smcommtype.as_mut_ptr(),
            PDOassign: pdoassign.as_mut_ptr(),
            PDOdesc: pdodesc.as_mut_ptr(),
            eepSM: &mut *eepsm,
            eepFMMU: &mut *eepfmmu,
            FOEhook: None,
            EOEhook: None,
            manualstatechange: 0,
            userdata: std::ptr::null_mut(),
        };
        Self {
            ctx,
            _port: port,
            slaves,
            slave_count,
            groups,
            _esibuf: esibuf,
            _esimap: esimap,
            _elist: elist,
            _idxstack: idxstack,
            _ecaterror: ecaterror,
            dc_time,
            _smcommtype: smcommtype,
            _pdoassign: pdoassign,
            _pdodesc: pdodesc,
            _eepsm: eepsm,
            _eepfmmu: eepfmmu,
            io_map: Box::new([0u8; IO_MAP_BYTES]),
        }
    }

    /// `ecx_init`: opens the raw socket on `iface`. Returns > 0 when it did.
    pub fn init(&mut self, iface: &CString) -> i32 {
        // SAFETY: the context points into storage `self` owns; `iface` is NUL-terminated.
        unsafe { sys::ecx_init(&mut self.ctx, iface.as_ptr()) }
    }

    /// `ecx_config_init`: enumeration, station addresses, SII; every slave to PRE-OP.
    pub fn config_init(&mut self) -> i32 {
        // SAFETY: as in `init`.
        unsafe { sys::ecx_config_init(&mut self.ctx, 0) }
    }

    /// With `manual`, SOEM requests no state by itself: `ecx_config_init` leaves the slaves in
    /// INIT and `ecx_config_map_group` does not request SAFE-OP.
    pub fn set_manual_state_change(&mut self, manual: bool) {
        self.ctx.manualstatechange = c_int::from(manual);
    }

    /// `ecx_config_map_group` of group 0 into the I/O map; returns the map's used bytes.
    pub fn config_map_group(&mut self) -> i32 {
        let map = self.io_map.as_mut_ptr().cast::<c_void>();
        // SAFETY: `map` is IO_MAP_BYTES long and owned by `self` (boxed, never moved).
        unsafe { sys::ecx_config_map_group(&mut self.ctx, map, 0) }
    }

    /// `ecx_configdc`: measures the propagation delays and sets the slaves' system-time
    /// offsets and delays; returns whether any slave has a distributed clock.
    pub fn config_dc(&mut self) -> bool {
        // SAFETY: as in `init`.
        unsafe { sys::ecx_configdc(&mut self.ctx) != 0 }
    }

    /// `ecx_dcsync0`: (de)activates SYNC0 of `slave` with `cycle_ns`, first event a whole
    /// cycle after SOEM's start delay, shifted by `shift_ns`.
    pub fn dcsync0(&mut self, slave: u16, active: bool, cycle_ns: u32, shift_ns: i32) {
        // SAFETY: as in `init`.
        unsafe { sys::ecx_dcsync0(&mut self.ctx, slave, u8::from(active), cycle_ns, shift_ns) }
    }

    /// The reference clock's system time the last process-data frame carried back, ns.
    pub fn dc_time(&self) -> i64 {
        *self.dc_time
    }

    pub fn slave_count(&self) -> usize {
        usize::try_from(*self.slave_count).unwrap_or(0)
    }

    /// Slave `position` (0: the master's record).
    pub fn slave(&self, position: usize) -> Slave<'_> {
        Slave(&self.slaves[position.min(MAX_SLAVES - 1)])
    }

    /// Sets the state the next `write_state(position)` requests.
    pub fn set_requested_state(&mut self, position: usize, state: u16) {
        self.slaves[position.min(MAX_SLAVES - 1)].state = state;
    }

    /// The working counters group 0's outputs and inputs give.
    pub fn group_wkc(&self) -> (u16, u16) {
        (self.groups[0].outputsWKC, self.groups[0].inputsWKC)
    }

    pub fn write_state(&mut self, slave: u16) -> i32 {
        // SAFETY: as in `init`.
        unsafe { sys::ecx_writestate(&mut self.ctx, slave) }
    }

    pub fn state_check(&mut self, slave: u16, state: u16, timeout: Duration) -> u16 {
        let us = c_int::try_from(timeout.as_micros()).unwrap_or(c_int::MAX);
        // SAFETY: as in `init`.
        unsafe { sys::ecx_statecheck(&mut self.ctx, slave, state, us) }
    }

    pub fn read_state(&mut self) -> i32 {
        // SAFETY: as in `init`.
        unsafe { sys::ecx_readstate(&mut self.ctx) }
    }

    pub fn send_processdata(&mut self) -> i32 {
        // SAFETY: as in `init`.
        unsafe { sys::ecx_send_processdata(&mut self.ctx) }
    }

    pub fn receive_processdata(&mut self, timeout: Duration) -> i32 {
        let us = c_int::try_from(timeout.as_micros()).unwrap_or(c_int::MAX);
        // SAFETY: as in `init`.
        unsafe { sys::ecx_receive_processdata(&mut self.ctx, us) }
    }

    /// `ecx_FPRD` of `buf.len()` bytes at register `ado` of the slave at station `station`;
    /// returns the working counter (1 when it answered).
    pub fn fprd(&mut self, station: u16, ado: u16, buf: &mut [u8]) -> i32 {
        let len = u16::try_from(buf.len()).unwrap_or(u16::MAX);
        // SAFETY: `buf` is valid for `len` bytes; the port is owned by `self`.
        unsafe {
            sys::ecx_FPRD(
                self.ctx.port,
                station,
                ado,
                len,
                buf.as_mut_ptr().cast(),
                TIMEOUT_RET_US,
            )
        }
    }

    /// `ecx_SDOread` (not complete access) into `buf`; returns the working counter and the
    /// bytes read.
    pub fn sdo_read(
        &mut self,
        slave: u16,
        index: u16,
        sub: u8,
        buf: &mut [u8],
        timeout: Duration,
    ) -> (i32, usize) {
        let mut size = c_int::try_from(buf.len()).unwrap_or(c_int::MAX);
        let us = c_int::try_from(timeout.as_micros()).unwrap_or(c_int::MAX);
        // SAFETY: `buf` is valid for `size` bytes and SOEM writes at most `size`.
        let wkc = unsafe {
            sys::ecx_SDOread(
                &mut self.ctx,
                slave,
                index,
                sub,
                0,
                &mut size,
                buf.as_mut_ptr().cast(),
                us,
            )
        };
        (wkc, usize::try_from(size).unwrap_or(0).min(buf.len()))
    }

    /// `ecx_SDOwrite` (not complete access); returns the working counter.
    pub fn sdo_write(
        &mut self,
        slave: u16,
        index: u16,
        sub: u8,
        data: &[u8],
        timeout: Duration,
    ) -> i32 {
        let mut copy = data.to_vec();
        let size = c_int::try_from(copy.len()).unwrap_or(c_int::MAX);
        let us = c_int::try_from(timeout.as_micros()).unwrap_or(c_int::MAX);
        // SAFETY: `copy` is valid for `size` bytes; SOEM only reads it.
        unsafe {
            sys::ecx_SDOwrite(
                &mut self.ctx,
                slave,
                index,
                sub,
                0,
                size,
                copy.as_mut_ptr().cast(),
                us,
            )
        }
    }

    /// Whether SOEM's error list holds an error.
    pub fn is_err(&mut self) -> bool {
        // SAFETY: as in `init`.
        unsafe { sys::ecx_iserror(&mut self.ctx) != 0 }
    }

    /// The oldest error of SOEM's list.
    pub fn pop_error(&mut self) -> Option<SoemError> {
        // SAFETY: an all-zero `ec_errort` is a valid value; SOEM fills it.
        let mut e: sys::ec_errort = unsafe { zeroed() };
        // SAFETY: as in `init`.
        if unsafe { sys::ecx_poperror(&mut self.ctx, &mut e) } == 0 {
            return None;
        }
        // SAFETY: the union's abort-code member is what SOEM sets for SDO errors, and a
        // u32 read of the others is only ever compared with 0 by the caller's decoding.
        let abort_code = unsafe { e.__bindgen_anon_1.AbortCode } as u32;
        Some(SoemError { abort_code })
    }
}

impl Default for Soem {
    fn default() -> Self {
        Self::new()
    }
}
