//! CiA 301 service data objects: abort codes, the 8-byte SDO frame, and sans-I/O SDO client
//! and server state machines.
//!
//! Both ends speak SDO payloads, not a transport: a CAN transport carries each 8-byte frame in
//! one CAN frame (COB-ID 0x600 + node id to the server, 0x580 + node id back), a CoE transport
//! wraps it in a mailbox header and a CoE header ([`crate::ethercat::coe`]). CoE lets a frame
//! carry more than 8 bytes ("normal" transfers, ETG.1000.6 5.6.2): an initiate frame with
//! the complete size followed by data, and segments longer than 7 bytes. Both ends accept such
//! frames whatever their length; the server sends them when the response buffer it is given
//! is longer than 8 bytes (a CoE mailbox), and 8-byte frames, valid on either transport,
//! otherwise. Block transfers are not implemented (the server aborts them with
//! [`AbortCode::INVALID_COMMAND`]).
//!
//! # Frames
//! Byte 0 is the command specifier (client: ccs, server: scs, in bits 5..=7), bytes 1..=2
//! the index (little-endian), byte 3 the subindex, bytes 4..=7 data; segments carry 7 data
//! bytes after the command byte.
//!
//! | frame | byte 0 |
//! |---|---|
//! | initiate download request | `001x nnes` (n: unused of 4 bytes when e, s: size indicated) |
//! | initiate download response | `0110 0000` |
//! | download segment request | `000t nnnc` (t toggle, n unused of 7, c last) |
//! | download segment response | `001t 0000` |
//! | initiate upload request | `0100 0000` |
//! | initiate upload response | `010x nnes` |
//! | upload segment request | `011t 0000` |
//! | upload segment response | `000t nnnc` |
//! | abort (either side) | `1000 0000`, data: the abort code (u32) |
//!
//! # Time
//! Neither end reads a clock: the client is given `now_ns` (any monotonic clock) with every
//! call and fails a transfer with [`SdoError::Timeout`] once a response is overdue.
//! Nothing here allocates or panics on any input.

use super::od::{ObjectAddr, ObjectDictionary};
use crate::{Error, ErrorKind};

/// Bytes of a CiA 301 SDO frame.
pub const SDO_FRAME: usize = 8;
/// The most data bytes one transfer carries here (both ends hold it in a fixed buffer).
pub const SDO_MAX_DATA: usize = 1024;

/// One 8-byte SDO frame.
pub type SdoFrame = [u8; SDO_FRAME];

/// Command specifiers (byte 0, bits 5..=7).
mod cs {
    // client
    pub const DOWNLOAD_SEGMENT: u8 = 0;
    pub const INITIATE_DOWNLOAD: u8 = 1;
    pub const INITIATE_UPLOAD: u8 = 2;
    pub const UPLOAD_SEGMENT: u8 = 3;
    pub const ABORT: u8 = 4;
    pub const BLOCK_UPLOAD: u8 = 5;
    pub const BLOCK_DOWNLOAD: u8 = 6;
    // server
    pub const UPLOAD_SEGMENT_RESPONSE: u8 = 0;
    pub const DOWNLOAD_SEGMENT_RESPONSE: u8 = 1;
    pub const INITIATE_UPLOAD_RESPONSE: u8 = 2;
    pub const INITIATE_DOWNLOAD_RESPONSE: u8 = 3;
}

const TOGGLE: u8 = 0x10;
const EXPEDITED: u8 = 0x02;
const SIZE_INDICATED: u8 = 0x01;
const LAST_SEGMENT: u8 = 0x01;

/// An SDO abort code (CiA 301 table 22), shown with its standard text.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct AbortCode(pub u32);

impl AbortCode {
    pub const TOGGLE_BIT_NOT_ALTERNATED: Self = Self(0x0503_0000);
    pub const TIMED_OUT: Self = Self(0x0504_0000);
    pub const INVALID_COMMAND: Self = Self(0x0504_0001);
    pub const INVALID_BLOCK_SIZE: Self = Self(0x0504_0002);
    pub const INVALID_SEQUENCE: Self = Self(0x0504_0003);
    pub const CRC_ERROR: Self = Self(0x0504_0004);
    pub const OUT_OF_MEMORY: Self = Self(0x0504_0005);
    pub const UNSUPPORTED_ACCESS: Self = Self(0x0601_0000);
    pub const READ_WRITE_ONLY: Self = Self(0x0601_0001);
    pub const WRITE_READ_ONLY: Self = Self(0x0601_0002);
    pub const SUBINDEX_CANNOT_BE_WRITTEN: Self = Self(0x0601_0003);
    pub const COMPLETE_ACCESS_UNSUPPORTED: Self = Self(0x0601_0004);
    pub const OBJECT_DOES_NOT_EXIST: Self = Self(0x0602_0000);
    pub const OBJECT_CANNOT_BE_MAPPED: Self = Self(0x0604_0041);
    pub const PDO_LENGTH_EXCEEDED: Self = Self(0x0604_0042);
    pub const PARAMETER_INCOMPATIBILITY: Self = Self(0x0604_0043);
    pub const DEVICE_INCOMPATIBILITY: Self = Self(0x0604_0047);
    pub const HARDWARE_ERROR: Self = Self(0x0606_0000);
    pub const TYPE_MISMATCH: Self = Self(0x0607_0010);
    pub const LENGTH_TOO_HIGH: Self = Self(0x0607_0012);
    pub const LENGTH_TOO_LOW: Self = Self(0x0607_0013);
    pub const SUBINDEX_DOES_NOT_EXIST: Self = Self(0x0609_0011);
    pub const VALUE_RANGE_EXCEEDED: Self = Self(0x0609_0030);
    pub const VALUE_TOO_HIGH: Self = Self(0x0609_0031);
    pub const VALUE_TOO_LOW: Self = Self(0x0609_0032);
    pub const MAX_BELOW_MIN: Self = Self(0x0609_0036);
    pub const RESOURCE_NOT_AVAILABLE: Self = Self(0x060A_0023);
    pub const GENERAL_ERROR: Self = Self(0x0800_0000);
    pub const CANNOT_TRANSFER: Self = Self(0x0800_0020);
    pub const CANNOT_TRANSFER_LOCAL_CONTROL: Self = Self(0x0800_0021);
    pub const CANNOT_TRANSFER_DEVICE_STATE: Self = Self(0x0800_0022);
    pub const NO_OBJECT_DICTIONARY: Self = Self(0x0800_0023);
    pub const NO_DATA: Self = Self(0x0800_0024);

    /// Every code this module names, for tests and tools.
    pub const ALL: [Self; 33] = [
        Self::TOGGLE_BIT_NOT_ALTERNATED,
        Self::TIMED_OUT,
        Self::INVALID_COMMAND,
        Self::INVALID_BLOCK_SIZE,
        Self::INVALID_SEQUENCE,
        Self::CRC_ERROR,
        Self::OUT_OF_MEMORY,
        Self::UNSUPPORTED_ACCESS,
        Self::READ_WRITE_ONLY,
        Self::WRITE_READ_ONLY,
        Self::SUBINDEX_CANNOT_BE_WRITTEN,
        Self::COMPLETE_ACCESS_UNSUPPORTED,
        Self::OBJECT_DOES_NOT_EXIST,
        Self::OBJECT_CANNOT_BE_MAPPED,
        Self::PDO_LENGTH_EXCEEDED,
        Self::PARAMETER_INCOMPATIBILITY,
        Self::DEVICE_INCOMPATIBILITY,
        Self::HARDWARE_ERROR,
        Self::TYPE_MISMATCH,
        Self::LENGTH_TOO_HIGH,
        Self::LENGTH_TOO_LOW,
        Self::SUBINDEX_DOES_NOT_EXIST,
        Self::VALUE_RANGE_EXCEEDED,
        Self::VALUE_TOO_HIGH,
        Self::VALUE_TOO_LOW,
        Self::MAX_BELOW_MIN,
        Self::RESOURCE_NOT_AVAILABLE,
        Self::GENERAL_ERROR,
        Self::CANNOT_TRANSFER,
        Self::CANNOT_TRANSFER_LOCAL_CONTROL,
        Self::CANNOT_TRANSFER_DEVICE_STATE,
        Self::NO_OBJECT_DICTIONARY,
        Self::NO_DATA,
    ];

    /// The CiA 301 text of the code, `None` for a code the table does not list.
    pub const fn name(self) -> Option<&'static str> {
        Some(match self.0 {
            0x0503_0000 => "toggle bit not alternated",
            0x0504_0000 => "SDO protocol timed out",
            0x0504_0001 => "client/server command specifier not valid or unknown",
            0x0504_0002 => "invalid block size",
            0x0504_0003 => "invalid sequence number",
            0x0504_0004 => "CRC error",
            0x0504_0005 => "out of memory",
            0x0601_0000 => "unsupported access to an object",
            0x0601_0001 => "attempt to read a write only object",
            0x0601_0002 => "attempt to write a read only object",
            0x0601_0003 => "subindex cannot be written, subindex 0 must be 0 for write access",
            0x0601_0004 => "complete access not supported for this object",
            0x0602_0000 => "object does not exist in the object dictionary",
            0x0604_0041 => "object cannot be mapped to the PDO",
            0x0604_0042 => {
                "the number and length of the objects to be mapped would exceed the PDO length"
            }
            0x0604_0043 => "general parameter incompatibility reason",
            0x0604_0047 => "general internal incompatibility in the device",
            0x0606_0000 => "access failed due to a hardware error",
            0x0607_0010 => "data type does not match, length of service parameter does not match",
            0x0607_0012 => "data type does not match, length of service parameter too high",
            0x0607_0013 => "data type does not match, length of service parameter too low",
            0x0609_0011 => "subindex does not exist",
            0x0609_0030 => "value range of parameter exceeded",
            0x0609_0031 => "value of parameter written too high",
            0x0609_0032 => "value of parameter written too low",
            0x0609_0036 => "maximum value is less than minimum value",
            0x060A_0023 => "resource not available: SDO connection",
            0x0800_0000 => "general error",
            0x0800_0020 => "data cannot be transferred or stored to the application",
            0x0800_0021 => {
                "data cannot be transferred or stored to the application because of local control"
            }
            0x0800_0022 => {
                "data cannot be transferred or stored to the application because of the present device state"
            }
            0x0800_0023 => {
                "object dictionary dynamic generation fails or no object dictionary is present"
            }
            0x0800_0024 => "no data available",
            _ => return None,
        })
    }
}

impl core::fmt::Display for AbortCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.name() {
            Some(n) => write!(f, "{:#010x} {n}", self.0),
            None => write!(f, "{:#010x} (unknown abort code)", self.0),
        }
    }
}

impl core::fmt::Debug for AbortCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "AbortCode({self})")
    }
}

/// An abort frame for `addr` with `code`.
pub fn abort_frame(addr: ObjectAddr, code: AbortCode) -> SdoFrame {
    let mut f = header(cs::ABORT << 5, addr);
    f[4..8].copy_from_slice(&code.0.to_le_bytes());
    f
}

fn header(command: u8, addr: ObjectAddr) -> SdoFrame {
    let mut f = [0u8; SDO_FRAME];
    f[0] = command;
    f[1..3].copy_from_slice(&addr.index.to_le_bytes());
    f[3] = addr.sub;
    f
}

fn addr_of(frame: &[u8]) -> ObjectAddr {
    ObjectAddr::new(u16::from_le_bytes([frame[1], frame[2]]), frame[3])
}

fn u32_at(frame: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([frame[at], frame[at + 1], frame[at + 2], frame[at + 3]])
}

/// The data bytes of a segment frame: after the command byte; in an 8-byte frame, 7 less the
/// unused count (bits 1..=3), in a longer (CoE) frame every byte.
fn segment_data(frame: &[u8]) -> &[u8] {
    let unused = usize::from((frame[0] >> 1) & 0x07);
    if frame.len() == SDO_FRAME {
        &frame[1..SDO_FRAME - unused]
    } else {
        &frame[1..]
    }
}

/// Writes a segment of `data` (at most `out.len() - 1` bytes) into `out`; returns the frame
/// length (at least 8: a short segment is padded and its unused bytes counted).
fn put_segment(out: &mut [u8], command: u8, data: &[u8]) -> usize {
    out[1..].fill(0);
    out[1..1 + data.len()].copy_from_slice(data);
    let unused = (SDO_FRAME - 1).saturating_sub(data.len()) as u8;
    out[0] = command | unused << 1;
    (1 + data.len()).max(SDO_FRAME)
}

/// A decoded SDO frame, either direction (the command specifier's meaning depends on it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameView<'a> {
    /// The command specifier (bits 5..=7 of byte 0).
    pub specifier: u8,
    /// Byte 0 whole.
    pub command: u8,
    /// The object, for the frames that carry one (not segments).
    pub addr: ObjectAddr,
    /// Bytes 4.. for initiate and abort frames, 1.. for segments.
    pub rest: &'a [u8],
}

impl<'a> FrameView<'a> {
    /// Splits a frame of at least 8 bytes; `None` for a shorter one.
    pub fn parse(frame: &'a [u8]) -> Option<Self> {
        if frame.len() < SDO_FRAME {
            return None;
        }
        Some(Self {
            specifier: frame[0] >> 5,
            command: frame[0],
            addr: addr_of(frame),
            rest: &frame[4..],
        })
    }
}

/// Why an SDO transfer failed, as its client sees it. Copy: it is returned on every path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SdoError {
    /// A transfer was started while another one runs.
    #[error("SDO {addr}: a transfer of {running} is running")]
    Busy {
        addr: ObjectAddr,
        running: ObjectAddr,
    },
    /// The data to download does not fit one transfer here.
    #[error("SDO {addr}: {len} bytes, at most {max} per transfer")]
    TooLong {
        addr: ObjectAddr,
        len: usize,
        max: usize,
    },
    /// The server aborted the transfer.
    #[error("SDO {addr}: aborted by the server: {code}")]
    Aborted { addr: ObjectAddr, code: AbortCode },
    /// The server answered with a frame that does not belong in the transfer.
    #[error("SDO {addr}: unexpected response (command {command:#04x}) while {expected}")]
    Unexpected {
        addr: ObjectAddr,
        command: u8,
        expected: &'static str,
    },
    /// A segment response carried the wrong toggle bit.
    #[error("SDO {addr}: segment response with toggle bit {got}, expected {expected}")]
    Toggle {
        addr: ObjectAddr,
        expected: u8,
        got: u8,
    },
    /// An upload delivered more or less data than its indicated size.
    #[error("SDO {addr}: upload of {indicated} bytes delivered {delivered}")]
    Length {
        addr: ObjectAddr,
        indicated: usize,
        delivered: usize,
    },
    /// No response within the request timeout.
    #[error("SDO {addr}: no response within {timeout_ns} ns")]
    Timeout { addr: ObjectAddr, timeout_ns: u64 },
    /// A frame shorter than 8 bytes.
    #[error("SDO {addr}: a {len}-byte frame, SDO frames have 8")]
    Short { addr: ObjectAddr, len: usize },
    /// A frame came while no transfer runs.
    #[error("SDO: a response (command {command:#04x}) while no transfer runs")]
    Idle { command: u8 },
}

impl SdoError {
    /// The object of the transfer, if one was named.
    pub const fn addr(&self) -> Option<ObjectAddr> {
        match *self {
            Self::Busy { addr, .. }
            | Self::TooLong { addr, .. }
            | Self::Aborted { addr, .. }
            | Self::Unexpected { addr, .. }
            | Self::Toggle { addr, .. }
            | Self::Length { addr, .. }
            | Self::Timeout { addr, .. }
            | Self::Short { addr, .. } => Some(addr),
            Self::Idle { .. } => None,
        }
    }

    /// The abort code a server sent, if it aborted.
    pub const fn abort_code(&self) -> Option<AbortCode> {
        match *self {
            Self::Aborted { code, .. } => Some(code),
            _ => None,
        }
    }
}

impl Error for SdoError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Timeout { .. } => ErrorKind::Timeout,
            Self::Aborted { .. } => ErrorKind::DeviceFault,
            Self::Busy { .. } | Self::TooLong { .. } => ErrorKind::InvalidInput,
            _ => ErrorKind::Protocol,
        }
    }
}

/// What the client does after a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// Send this frame to the server and wait for its response.
    Send(SdoFrame),
    /// The upload is complete: [`SdoClient::data`] holds its bytes.
    Uploaded { len: usize },
    /// The download is complete.
    Downloaded,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Idle,
    /// Sent an initiate upload request.
    UploadInit,
    /// Sent an upload segment request with `toggle`.
    UploadSegment {
        toggle: u8,
    },
    /// Sent an initiate download request; `segmented`: data follows in segments.
    DownloadInit {
        segmented: bool,
    },
    /// Sent a download segment request with `toggle`, `last` if it was the last.
    DownloadSegment {
        toggle: u8,
        last: bool,
    },
}

/// A sans-I/O SDO client: one transfer at a time. See the module docs.
///
/// Start a transfer with [`SdoClient::upload`] or [`SdoClient::download`] and send the frame it
/// returns; feed every response to [`SdoClient::on_response`] and send what it returns until it
/// completes; call [`SdoClient::poll`] while waiting so an overdue response becomes
/// [`SdoError::Timeout`]. After a failure the client is idle again; when the failure was
/// the client's own finding (unexpected frame, toggle, length, timeout) the server still runs
/// the transfer, and [`SdoClient::take_abort`] gives the abort frame to tell it.
#[derive(Clone)]
pub struct SdoClient {
    phase: Phase,
    addr: ObjectAddr,
    timeout_ns: u64,
    deadline_ns: u64,
    buf: [u8; SDO_MAX_DATA],
    /// Upload: bytes received; download: bytes to send.
    len: usize,
    /// Upload: the size the server indicated; download: bytes sent.
    mark: Option<usize>,
    abort: Option<SdoFrame>,
}

impl core::fmt::Debug for SdoClient {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SdoClient")
            .field("phase", &self.phase)
            .field("addr", &self.addr)
            .field("timeout_ns", &self.timeout_ns)
            .field("len", &self.len)
            .finish_non_exhaustive()
    }
}

impl SdoClient {
    /// An idle client whose requests each wait up to `timeout_ns` for their response.
    pub fn new(timeout_ns: u64) -> Self {
        Self {
            phase: Phase::Idle,
            addr: ObjectAddr::new(0, 0),
            timeout_ns,
            deadline_ns: 0,
            buf: [0; SDO_MAX_DATA],
            len: 0,
            mark: None,
            abort: None,
        }
    }

    /// Whether a transfer runs.
    pub fn busy(&self) -> bool {
        self.phase != Phase::Idle
    }

    /// The object of the current (or last) transfer.
    pub fn addr(&self) -> ObjectAddr {
        self.addr
    }

    /// The bytes of the last completed upload.
    pub fn data(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    /// The abort frame to send after a failure the client found itself, once.
    pub fn take_abort(&mut self) -> Option<SdoFrame> {
        self.abort.take()
    }

    fn start(&mut self, addr: ObjectAddr, now_ns: u64) -> Result<(), SdoError> {
        if self.busy() {
            return Err(SdoError::Busy {
                addr,
                running: self.addr,
            });
        }
        self.addr = addr;
        self.abort = None;
        self.mark = None;
        self.len = 0;
        self.deadline_ns = now_ns.saturating_add(self.timeout_ns);
        Ok(())
    }

    /// Starts reading `addr`; returns the initiate upload request.
    ///
    /// # Errors
    /// [`SdoError::Busy`] while another transfer runs.
    pub fn upload(&mut self, addr: ObjectAddr, now_ns: u64) -> Result<SdoFrame, SdoError> {
        self.start(addr, now_ns)?;
        self.phase = Phase::UploadInit;
        Ok(header(cs::INITIATE_UPLOAD << 5, addr))
    }

    /// Starts writing `data` to `addr`, expedited when it is 1..=4 bytes, segmented
    /// otherwise; returns the initiate download request.
    ///
    /// # Errors
    /// [`SdoError::Busy`] while another transfer runs, [`SdoError::TooLong`] past
    /// [`SDO_MAX_DATA`].
    pub fn download(
        &mut self,
        addr: ObjectAddr,
        data: &[u8],
        now_ns: u64,
    ) -> Result<SdoFrame, SdoError> {
        if data.len() > SDO_MAX_DATA {
            return Err(SdoError::TooLong {
                addr,
                len: data.len(),
                max: SDO_MAX_DATA,
            });
        }
        self.start(addr, now_ns)?;
        self.buf[..data.len()].copy_from_slice(data);
        self.len = data.len();
        // Expedited frames carry 1..=4 bytes; an empty value goes as a normal transfer of 0.
        let segmented = data.len() > 4 || data.is_empty();
        let mut f;
        if segmented {
            f = header(cs::INITIATE_DOWNLOAD << 5 | SIZE_INDICATED, addr);
            f[4..8].copy_from_slice(&(data.len() as u32).to_le_bytes());
            self.mark = Some(0);
        } else {
            let unused = (4 - data.len()) as u8;
            f = header(
                cs::INITIATE_DOWNLOAD << 5 | unused << 2 | EXPEDITED | SIZE_INDICATED,
                addr,
            );
            f[4..4 + data.len()].copy_from_slice(data);
        }
        self.phase = Phase::DownloadInit { segmented };
        Ok(f)
    }

    /// Fails the running transfer when its response is overdue at `now_ns`.
    ///
    /// # Errors
    /// [`SdoError::Timeout`], once; the abort frame (0x05040000) is then ready.
    pub fn poll(&mut self, now_ns: u64) -> Result<(), SdoError> {
        if self.busy() && now_ns > self.deadline_ns {
            return Err(self.fail_with_abort(
                SdoError::Timeout {
                    addr: self.addr,
                    timeout_ns: self.timeout_ns,
                },
                AbortCode::TIMED_OUT,
            ));
        }
        Ok(())
    }

    fn fail_with_abort(&mut self, e: SdoError, code: AbortCode) -> SdoError {
        self.abort = Some(abort_frame(self.addr, code));
        self.phase = Phase::Idle;
        self.len = 0;
        e
    }

    fn unexpected(&mut self, command: u8, expected: &'static str) -> SdoError {
        self.fail_with_abort(
            SdoError::Unexpected {
                addr: self.addr,
                command,
                expected,
            },
            AbortCode::INVALID_COMMAND,
        )
    }

    /// Takes the server's response `frame` (8 bytes, or longer from a CoE mailbox) at
    /// `now_ns`.
    ///
    /// # Errors
    /// [`SdoError::Aborted`] with the server's code, [`SdoError::Unexpected`],
    /// [`SdoError::Toggle`], [`SdoError::Length`], [`SdoError::Timeout`] (a response after
    /// the deadline), [`SdoError::Short`], [`SdoError::Idle`]. The transfer is over after any.
    pub fn on_response(&mut self, frame: &[u8], now_ns: u64) -> Result<Progress, SdoError> {
        let Some(v) = FrameView::parse(frame) else {
            if !self.busy() {
                return Err(SdoError::Idle {
                    command: frame.first().copied().unwrap_or(0),
                });
            }
            let e = SdoError::Short {
                addr: self.addr,
                len: frame.len(),
            };
            self.phase = Phase::Idle;
            return Err(e);
        };
        if !self.busy() {
            return Err(SdoError::Idle { command: v.command });
        }
        self.poll(now_ns)?;
        if v.specifier == cs::ABORT {
            let e = SdoError::Aborted {
                addr: self.addr,
                code: AbortCode(u32_at(frame, 4)),
            };
            self.phase = Phase::Idle;
            self.len = 0;
            return Err(e);
        }
        self.deadline_ns = now_ns.saturating_add(self.timeout_ns);
        match self.phase {
            Phase::Idle => Err(SdoError::Idle { command: v.command }),
            Phase::UploadInit => self.upload_init_response(frame, v),
            Phase::UploadSegment { toggle } => self.upload_segment_response(frame, toggle),
            Phase::DownloadInit { segmented } => {
                if v.specifier != cs::INITIATE_DOWNLOAD_RESPONSE || v.addr != self.addr {
                    return Err(
                        self.unexpected(v.command, "waiting for the initiate download response")
                    );
                }
                if segmented {
                    Ok(Progress::Send(self.next_download_segment(0)))
                } else {
                    self.phase = Phase::Idle;
                    Ok(Progress::Downloaded)
                }
            }
            Phase::DownloadSegment { toggle, last } => {
                if v.specifier != cs::DOWNLOAD_SEGMENT_RESPONSE {
                    return Err(
                        self.unexpected(v.command, "waiting for a download segment response")
                    );
                }
                let got = (v.command & TOGGLE) >> 4;
                if got != toggle >> 4 {
                    return Err(self.fail_with_abort(
                        SdoError::Toggle {
                            addr: self.addr,
                            expected: toggle >> 4,
                            got,
                        },
                        AbortCode::TOGGLE_BIT_NOT_ALTERNATED,
                    ));
                }
                if last {
                    self.phase = Phase::Idle;
                    Ok(Progress::Downloaded)
                } else {
                    Ok(Progress::Send(self.next_download_segment(toggle ^ TOGGLE)))
                }
            }
        }
    }

    fn upload_init_response(
        &mut self,
        frame: &[u8],
        v: FrameView<'_>,
    ) -> Result<Progress, SdoError> {
        if v.specifier != cs::INITIATE_UPLOAD_RESPONSE || v.addr != self.addr {
            return Err(self.unexpected(v.command, "waiting for the initiate upload response"));
        }
        if v.command & EXPEDITED != 0 {
            let n = if v.command & SIZE_INDICATED != 0 {
                4 - usize::from((v.command >> 2) & 0x03)
            } else {
                4
            };
            self.buf[..n].copy_from_slice(&frame[4..4 + n]);
            self.len = n;
            self.phase = Phase::Idle;
            return Ok(Progress::Uploaded { len: n });
        }
        // Normal transfer: the complete size (when indicated), then on CoE possibly data.
        let indicated = (v.command & SIZE_INDICATED != 0).then(|| u32_at(frame, 4) as usize);
        if indicated.is_some_and(|n| n > SDO_MAX_DATA) {
            return Err(self.fail_with_abort(
                SdoError::Length {
                    addr: self.addr,
                    indicated: indicated.unwrap_or(0),
                    delivered: 0,
                },
                AbortCode::OUT_OF_MEMORY,
            ));
        }
        self.mark = indicated;
        self.len = 0;
        self.append(&frame[SDO_FRAME..])?;
        if indicated.is_some_and(|n| self.len == n) {
            self.phase = Phase::Idle;
            return Ok(Progress::Uploaded { len: self.len });
        }
        self.phase = Phase::UploadSegment { toggle: 0 };
        Ok(Progress::Send(header(
            cs::UPLOAD_SEGMENT << 5,
            ObjectAddr::new(0, 0),
        )))
    }

    fn upload_segment_response(&mut self, frame: &[u8], toggle: u8) -> Result<Progress, SdoError> {
        let command = frame[0];
        if command >> 5 != cs::UPLOAD_SEGMENT_RESPONSE {
            return Err(self.unexpected(command, "waiting for an upload segment response"));
        }
        let got = (command & TOGGLE) >> 4;
        if got != toggle >> 4 {
            return Err(self.fail_with_abort(
                SdoError::Toggle {
                    addr: self.addr,
                    expected: toggle >> 4,
                    got,
                },
                AbortCode::TOGGLE_BIT_NOT_ALTERNATED,
            ));
        }
        self.append(segment_data(frame))?;
        if command & LAST_SEGMENT == 0 {
            let t = toggle ^ TOGGLE;
            self.phase = Phase::UploadSegment { toggle: t };
            return Ok(Progress::Send(header(
                cs::UPLOAD_SEGMENT << 5 | t,
                ObjectAddr::new(0, 0),
            )));
        }
        if let Some(n) = self.mark
            && n != self.len
        {
            let e = SdoError::Length {
                addr: self.addr,
                indicated: n,
                delivered: self.len,
            };
            self.phase = Phase::Idle;
            self.len = 0;
            return Err(e);
        }
        self.phase = Phase::Idle;
        Ok(Progress::Uploaded { len: self.len })
    }

    /// Appends uploaded bytes; more than indicated (or than fits) fails the transfer.
    fn append(&mut self, data: &[u8]) -> Result<(), SdoError> {
        let end = self.len + data.len();
        let limit = self.mark.unwrap_or(SDO_MAX_DATA);
        if end > limit {
            return Err(self.fail_with_abort(
                SdoError::Length {
                    addr: self.addr,
                    indicated: limit,
                    delivered: end,
                },
                AbortCode::LENGTH_TOO_HIGH,
            ));
        }
        self.buf[self.len..end].copy_from_slice(data);
        self.len = end;
        Ok(())
    }

    /// The next download segment with `toggle`: 7 bytes at most, the client sends frames
    /// valid on every transport.
    fn next_download_segment(&mut self, toggle: u8) -> SdoFrame {
        let sent = self.mark.unwrap_or(0);
        let n = (self.len - sent).min(SDO_FRAME - 1);
        let last = sent + n == self.len;
        let mut f = [0u8; SDO_FRAME];
        put_segment(
            &mut f,
            cs::DOWNLOAD_SEGMENT << 5 | toggle | if last { LAST_SEGMENT } else { 0 },
            &self.buf[sent..sent + n],
        );
        self.mark = Some(sent + n);
        self.phase = Phase::DownloadSegment { toggle, last };
        f
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ServerPhase {
    Idle,
    /// Sending `len` bytes of the buffer, `at` sent; the next request has `toggle`.
    Uploading {
        addr: ObjectAddr,
        at: usize,
        toggle: u8,
    },
    /// Receiving; `size` as indicated.
    Downloading {
        addr: ObjectAddr,
        size: Option<usize>,
        toggle: u8,
    },
}

/// A sans-I/O SDO server over an [`ObjectDictionary`]: answers one request frame with one
/// response frame. See the module docs.
///
/// Aborts: an unknown object or subindex with the dictionary's code (0x06020000,
/// 0x06090011), an upload of a write-only entry with 0x06010001, a download to a read-only
/// one with 0x06010002, a download whose length is not the entry's type's with 0x06070010
/// (a string longer than the entry holds: 0x06070012), a segment with the wrong toggle bit
/// with 0x05030000, a segment outside a transfer and an unknown command with 0x05040001.
#[derive(Clone)]
pub struct SdoServer {
    phase: ServerPhase,
    buf: [u8; SDO_MAX_DATA],
    len: usize,
}

impl core::fmt::Debug for SdoServer {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SdoServer")
            .field("phase", &self.phase)
            .field("len", &self.len)
            .finish_non_exhaustive()
    }
}

impl Default for SdoServer {
    fn default() -> Self {
        Self::new()
    }
}

impl SdoServer {
    pub const fn new() -> Self {
        Self {
            phase: ServerPhase::Idle,
            buf: [0; SDO_MAX_DATA],
            len: 0,
        }
    }

    /// Whether a segmented transfer is in progress.
    pub fn busy(&self) -> bool {
        self.phase != ServerPhase::Idle
    }

    /// Answers `request` (at least 8 bytes; longer from a CoE mailbox) into `response` and
    /// returns the response's length: 8, up to `response.len()` for a normal upload over a
    /// larger buffer, 0 when nothing is to be sent (the client's abort, or a `response`
    /// shorter than 8 bytes).
    pub fn handle<D: ObjectDictionary + ?Sized>(
        &mut self,
        od: &mut D,
        request: &[u8],
        response: &mut [u8],
    ) -> usize {
        if response.len() < SDO_FRAME {
            return 0;
        }
        let Some(v) = FrameView::parse(request) else {
            return self.abort(response, ObjectAddr::new(0, 0), AbortCode::INVALID_COMMAND);
        };
        match v.specifier {
            cs::INITIATE_UPLOAD => self.initiate_upload(od, v.addr, response),
            cs::UPLOAD_SEGMENT => self.upload_segment(v.command, response),
            cs::INITIATE_DOWNLOAD => self.initiate_download(od, request, v, response),
            cs::DOWNLOAD_SEGMENT => self.download_segment(od, request, response),
            cs::ABORT => {
                self.phase = ServerPhase::Idle;
                0
            }
            cs::BLOCK_UPLOAD | cs::BLOCK_DOWNLOAD => {
                self.abort(response, v.addr, AbortCode::INVALID_COMMAND)
            }
            _ => self.abort(response, v.addr, AbortCode::INVALID_COMMAND),
        }
    }

    fn abort(&mut self, response: &mut [u8], addr: ObjectAddr, code: AbortCode) -> usize {
        self.phase = ServerPhase::Idle;
        response[..SDO_FRAME].copy_from_slice(&abort_frame(addr, code));
        SDO_FRAME
    }

    fn initiate_upload<D: ObjectDictionary + ?Sized>(
        &mut self,
        od: &mut D,
        addr: ObjectAddr,
        response: &mut [u8],
    ) -> usize {
        let info = match od.info(addr) {
            Ok(i) => i,
            Err(code) => return self.abort(response, addr, code),
        };
        if !info.access.readable() {
            return self.abort(response, addr, AbortCode::READ_WRITE_ONLY);
        }
        let cap = info.capacity.min(SDO_MAX_DATA);
        let n = match od.read(addr, &mut self.buf[..cap]) {
            Ok(n) => n.min(cap),
            Err(code) => return self.abort(response, addr, code),
        };
        self.len = n;
        if (1..=4).contains(&n) {
            let unused = (4 - n) as u8;
            let mut f = header(
                cs::INITIATE_UPLOAD_RESPONSE << 5 | unused << 2 | EXPEDITED | SIZE_INDICATED,
                addr,
            );
            f[4..4 + n].copy_from_slice(&self.buf[..n]);
            response[..SDO_FRAME].copy_from_slice(&f);
            self.phase = ServerPhase::Idle;
            return SDO_FRAME;
        }
        let mut f = header(cs::INITIATE_UPLOAD_RESPONSE << 5 | SIZE_INDICATED, addr);
        f[4..8].copy_from_slice(&(n as u32).to_le_bytes());
        response[..SDO_FRAME].copy_from_slice(&f);
        // On a longer (CoE) buffer the first frame carries what fits.
        let first = (response.len() - SDO_FRAME).min(n);
        response[SDO_FRAME..SDO_FRAME + first].copy_from_slice(&self.buf[..first]);
        self.phase = if first == n {
            ServerPhase::Idle
        } else {
            ServerPhase::Uploading {
                addr,
                at: first,
                toggle: 0,
            }
        };
        SDO_FRAME + first
    }

    fn upload_segment(&mut self, command: u8, response: &mut [u8]) -> usize {
        let ServerPhase::Uploading { addr, at, toggle } = self.phase else {
            return self.abort(response, ObjectAddr::new(0, 0), AbortCode::INVALID_COMMAND);
        };
        if command & TOGGLE != toggle {
            return self.abort(response, addr, AbortCode::TOGGLE_BIT_NOT_ALTERNATED);
        }
        let n = (self.len - at).min(response.len() - 1);
        let last = at + n == self.len;
        let command =
            cs::UPLOAD_SEGMENT_RESPONSE << 5 | toggle | if last { LAST_SEGMENT } else { 0 };
        let len = put_segment(response, command, &self.buf[at..at + n]);
        self.phase = if last {
            ServerPhase::Idle
        } else {
            ServerPhase::Uploading {
                addr,
                at: at + n,
                toggle: toggle ^ TOGGLE,
            }
        };
        len
    }

    /// Checks a download of `len` bytes against the entry; the abort code if it is refused.
    fn check_download<D: ObjectDictionary + ?Sized>(
        od: &D,
        addr: ObjectAddr,
        len: Option<usize>,
    ) -> Result<(), AbortCode> {
        let info = od.info(addr)?;
        if !info.access.writable() {
            return Err(AbortCode::WRITE_READ_ONLY);
        }
        match (info.data_type.size(), len) {
            (Some(size), Some(n)) if n != size => Err(AbortCode::TYPE_MISMATCH),
            (None, Some(n)) if n > info.capacity => Err(AbortCode::LENGTH_TOO_HIGH),
            (_, Some(n)) if n > SDO_MAX_DATA => Err(AbortCode::OUT_OF_MEMORY),
            _ => Ok(()),
        }
    }

    fn initiate_download<D: ObjectDictionary + ?Sized>(
        &mut self,
        od: &mut D,
        request: &[u8],
        v: FrameView<'_>,
        response: &mut [u8],
    ) -> usize {
        let addr = v.addr;
        let sized = v.command & SIZE_INDICATED != 0;
        if v.command & EXPEDITED != 0 {
            let n = if sized {
                4 - usize::from((v.command >> 2) & 0x03)
            } else {
                // Size not indicated: the entry's own, if it is at most 4 bytes.
                match od.info(addr) {
                    Ok(i) => i.data_type.size().filter(|&s| s <= 4).unwrap_or(4),
                    Err(code) => return self.abort(response, addr, code),
                }
            };
            if let Err(code) = Self::check_download(od, addr, Some(n)) {
                return self.abort(response, addr, code);
            }
            if let Err(code) = od.write(addr, &request[4..4 + n]) {
                return self.abort(response, addr, code);
            }
            return self.download_response(addr, response);
        }
        let size = sized.then(|| u32_at(request, 4) as usize);
        if let Err(code) = Self::check_download(od, addr, size) {
            return self.abort(response, addr, code);
        }
        // A CoE normal download carries data after the size.
        let data = &request[SDO_FRAME..];
        if size.is_some_and(|s| data.len() > s) {
            return self.abort(response, addr, AbortCode::LENGTH_TOO_HIGH);
        }
        self.buf[..data.len()].copy_from_slice(data);
        self.len = data.len();
        if request.len() > SDO_FRAME && size == Some(data.len()) {
            if let Err(code) = od.write(addr, data) {
                return self.abort(response, addr, code);
            }
            return self.download_response(addr, response);
        }
        self.phase = ServerPhase::Downloading {
            addr,
            size,
            toggle: 0,
        };
        response[..SDO_FRAME].copy_from_slice(&header(cs::INITIATE_DOWNLOAD_RESPONSE << 5, addr));
        SDO_FRAME
    }

    fn download_response(&mut self, addr: ObjectAddr, response: &mut [u8]) -> usize {
        self.phase = ServerPhase::Idle;
        response[..SDO_FRAME].copy_from_slice(&header(cs::INITIATE_DOWNLOAD_RESPONSE << 5, addr));
        SDO_FRAME
    }

    fn download_segment<D: ObjectDictionary + ?Sized>(
        &mut self,
        od: &mut D,
        request: &[u8],
        response: &mut [u8],
    ) -> usize {
        let ServerPhase::Downloading { addr, size, toggle } = self.phase else {
            return self.abort(response, ObjectAddr::new(0, 0), AbortCode::INVALID_COMMAND);
        };
        let command = request[0];
        if command & TOGGLE != toggle {
            return self.abort(response, addr, AbortCode::TOGGLE_BIT_NOT_ALTERNATED);
        }
        let data = segment_data(request);
        let end = self.len + data.len();
        if end > size.unwrap_or(SDO_MAX_DATA) {
            return self.abort(response, addr, AbortCode::LENGTH_TOO_HIGH);
        }
        self.buf[self.len..end].copy_from_slice(data);
        self.len = end;
        if command & LAST_SEGMENT != 0 {
            if size.is_some_and(|s| s != end) {
                return self.abort(response, addr, AbortCode::LENGTH_TOO_LOW);
            }
            if size.is_none()
                && let Err(code) = Self::check_download(od, addr, Some(end))
            {
                return self.abort(response, addr, code);
            }
            if let Err(code) = od.write(addr, &self.buf[..end]) {
                return self.abort(response, addr, code);
            }
            self.phase = ServerPhase::Idle;
        } else {
            self.phase = ServerPhase::Downloading {
                addr,
                size,
                toggle: toggle ^ TOGGLE,
            };
        }
        let mut f = [0u8; SDO_FRAME];
        f[0] = cs::DOWNLOAD_SEGMENT_RESPONSE << 5 | toggle;
        response[..SDO_FRAME].copy_from_slice(&f);
        SDO_FRAME
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopen::od::{Access, ObjectTable, Value};
    use proptest::prelude::*;

    const MS: u64 = 1_000_000;
    const NAME: &str = "vservo sim CiA402 drive";

    fn od() -> ObjectTable {
        let mut t = ObjectTable::new()
            .with(0x1000, 0, Access::Const, Value::Unsigned32(0x0002_0192))
            .with(0x1018, 0, Access::Const, Value::Unsigned8(4))
            .with(0x1018, 1, Access::Const, Value::Unsigned32(0x00E1_5E60))
            .with(0x6060, 0, Access::ReadWrite, Value::Integer8(0))
            .with(0x6061, 0, Access::ReadOnly, Value::Integer8(0))
            .with(0x2001, 0, Access::WriteOnly, Value::Unsigned16(0));
        t.insert(
            ObjectAddr::new(0x1008, 0),
            Access::Const,
            Value::VisibleString(NAME),
            NAME.len(),
        );
        t.insert(
            ObjectAddr::new(0x2000, 0),
            Access::ReadWrite,
            Value::OctetString(&[]),
            200,
        );
        t
    }

    /// Runs a transfer between `client` and a server over `od`, the server answering into
    /// `resp_len`-byte buffers; returns the client's end and the frames exchanged.
    fn run(
        client: &mut SdoClient,
        server: &mut SdoServer,
        od: &mut ObjectTable,
        first: SdoFrame,
        resp_len: usize,
    ) -> (Result<Progress, SdoError>, usize) {
        let mut req: SdoFrame = first;
        let mut frames = 0;
        loop {
            let mut resp = [0u8; 64];
            let n = server.handle(od, &req, &mut resp[..resp_len]);
            frames += 1;
            assert!(n >= SDO_FRAME, "the server answers every request");
            match client.on_response(&resp[..n], frames as u64) {
                Ok(Progress::Send(f)) => req = f,
                other => return (other, frames),
            }
        }
    }

    #[test]
    fn expedited_upload_and_download_round_trip() {
        let (mut c, mut s, mut od) = (SdoClient::new(100 * MS), SdoServer::new(), od());
        let f = c.upload(ObjectAddr::new(0x1018, 1), 0).expect("idle");
        assert_eq!(f, [0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]);
        let (r, frames) = run(&mut c, &mut s, &mut od, f, 8);
        assert_eq!(r, Ok(Progress::Uploaded { len: 4 }));
        assert_eq!(frames, 1);
        assert_eq!(c.data(), &0x00E1_5E60u32.to_le_bytes());

        let f = c
            .download(ObjectAddr::new(0x6060, 0), &[9], 0)
            .expect("idle");
        assert_eq!(f[0], 0x2F, "expedited, size indicated, 3 bytes unused");
        let (r, _) = run(&mut c, &mut s, &mut od, f, 8);
        assert_eq!(r, Ok(Progress::Downloaded));
        assert_eq!(od.get(ObjectAddr::new(0x6060, 0)), Some(Value::Integer8(9)));
        assert!(!c.busy() && !s.busy());
    }

    #[test]
    fn a_string_longer_than_seven_bytes_uploads_in_segments_with_alternating_toggles() {
        let (mut c, mut s, mut od) = (SdoClient::new(100 * MS), SdoServer::new(), od());
        let f = c.upload(ObjectAddr::new(0x1008, 0), 0).expect("idle");
        let (r, frames) = run(&mut c, &mut s, &mut od, f, 8);
        assert_eq!(r, Ok(Progress::Uploaded { len: NAME.len() }));
        assert_eq!(c.data(), NAME.as_bytes());
        // Initiate, then 23 bytes in segments of 7: 4 segments.
        assert_eq!(frames, 1 + NAME.len().div_ceil(7));
        // Over a CoE-sized buffer the first frame carries it all.
        let f = c.upload(ObjectAddr::new(0x1008, 0), 0).expect("idle");
        let (r, frames) = run(&mut c, &mut s, &mut od, f, 40);
        assert_eq!((r, frames), (Ok(Progress::Uploaded { len: NAME.len() }), 1));
        assert_eq!(c.data(), NAME.as_bytes());
        // And a buffer of 12 bytes: 4 in the first frame, then segments of 11.
        let f = c.upload(ObjectAddr::new(0x1008, 0), 0).expect("idle");
        let (r, frames) = run(&mut c, &mut s, &mut od, f, 12);
        assert_eq!((r, frames), (Ok(Progress::Uploaded { len: NAME.len() }), 3));
        assert_eq!(c.data(), NAME.as_bytes());
    }

    #[test]
    fn segmented_downloads_of_every_length_round_trip() {
        let (mut c, mut s, mut od) = (SdoClient::new(100 * MS), SdoServer::new(), od());
        let data: Vec<u8> = (0..200u8).map(|b| b.wrapping_mul(37)).collect();
        for len in [0usize, 1, 4, 5, 7, 8, 13, 14, 15, 199, 200] {
            let f = c
                .download(ObjectAddr::new(0x2000, 0), &data[..len], 0)
                .expect("idle");
            let (r, frames) = run(&mut c, &mut s, &mut od, f, 8);
            assert_eq!(r, Ok(Progress::Downloaded), "{len} bytes");
            let expected = if (1..=4).contains(&len) {
                1
            } else {
                1 + len.div_ceil(7).max(1)
            };
            assert_eq!(frames, expected, "{len} bytes");
            assert_eq!(
                od.get(ObjectAddr::new(0x2000, 0)),
                Some(Value::OctetString(&data[..len]))
            );
            let f = c.upload(ObjectAddr::new(0x2000, 0), 0).expect("idle");
            let (r, _) = run(&mut c, &mut s, &mut od, f, 8);
            assert_eq!(r, Ok(Progress::Uploaded { len }));
            assert_eq!(c.data(), &data[..len]);
        }
    }

    #[test]
    fn the_server_takes_coe_normal_downloads_with_data_in_the_first_frame_and_long_segments() {
        let (mut s, mut od) = (SdoServer::new(), od());
        let data: Vec<u8> = (0..30u8).collect();
        // SOEM's form: 0x21, index, sub, size, then the data, all in one mailbox.
        let mut req = vec![0x21, 0x00, 0x20, 0x00];
        req.extend_from_slice(&30u32.to_le_bytes());
        req.extend_from_slice(&data);
        let mut resp = [0u8; 8];
        assert_eq!(s.handle(&mut od, &req, &mut resp), 8);
        assert_eq!(resp, [0x60, 0x00, 0x20, 0x00, 0, 0, 0, 0]);
        assert_eq!(
            od.get(ObjectAddr::new(0x2000, 0)),
            Some(Value::OctetString(&data))
        );
        // Part of it first, then a 20-byte segment (length from the mailbox, not n).
        let mut req = vec![0x21, 0x00, 0x20, 0x00];
        req.extend_from_slice(&30u32.to_le_bytes());
        req.extend_from_slice(&data[..10]);
        s.handle(&mut od, &req, &mut resp);
        assert_eq!(resp[0], 0x60);
        assert!(s.busy());
        let mut seg = vec![0x01];
        seg.extend_from_slice(&data[10..]);
        s.handle(&mut od, &seg, &mut resp);
        assert_eq!(resp[0], 0x20, "segment response, toggle 0");
        assert!(!s.busy());
        assert_eq!(
            od.get(ObjectAddr::new(0x2000, 0)),
            Some(Value::OctetString(&data))
        );
    }

    /// Runs one transfer against the server and returns the client's error.
    fn failing(c: &mut SdoClient, f: SdoFrame) -> SdoError {
        let (mut s, mut od) = (SdoServer::new(), od());
        let (r, _) = run(c, &mut s, &mut od, f, 8);
        r.expect_err("aborted")
    }

    #[test]
    fn every_abort_path_of_the_server_is_decoded_by_name() {
        let mut c = SdoClient::new(100 * MS);
        let cases: [(SdoFrame, AbortCode, &str); 7] = [
            (
                c.upload(ObjectAddr::new(0x1234, 0), 0).expect("idle"),
                AbortCode::OBJECT_DOES_NOT_EXIST,
                "object does not exist",
            ),
            (
                header(0x40, ObjectAddr::new(0x1018, 9)),
                AbortCode::SUBINDEX_DOES_NOT_EXIST,
                "subindex does not exist",
            ),
            (
                header(0x40, ObjectAddr::new(0x2001, 0)),
                AbortCode::READ_WRITE_ONLY,
                "read a write only object",
            ),
            (
                header(0x2F, ObjectAddr::new(0x1018, 1)),
                AbortCode::WRITE_READ_ONLY,
                "write a read only object",
            ),
            (
                // Two bytes to an INTEGER8.
                header(0x2B, ObjectAddr::new(0x6060, 0)),
                AbortCode::TYPE_MISMATCH,
                "length of service parameter does not match",
            ),
            (
                // A segmented download of 300 bytes to a 200-byte octet string.
                {
                    let mut f = header(0x21, ObjectAddr::new(0x2000, 0));
                    f[4..8].copy_from_slice(&300u32.to_le_bytes());
                    f
                },
                AbortCode::LENGTH_TOO_HIGH,
                "too high",
            ),
            (
                header(0xC0, ObjectAddr::new(0x1008, 0)),
                AbortCode::INVALID_COMMAND,
                "command specifier not valid",
            ),
        ];
        for (k, (frame, code, text)) in cases.into_iter().enumerate() {
            // The client's state for the request each frame stands for.
            c = SdoClient::new(100 * MS);
            if frame[0] & 0xE0 == 0x20 {
                let _ = c.download(addr_of(&frame), &[0; 5], 0);
            } else {
                let _ = c.upload(addr_of(&frame), 0);
            }
            let e = failing(&mut c, frame);
            assert_eq!(e.abort_code(), Some(code), "case {k}: {e}");
            assert_eq!(e.addr(), Some(addr_of(&frame)), "case {k}");
            let msg = e.to_string();
            assert!(
                msg.contains("aborted by the server") && msg.contains(text),
                "case {k}: {msg}"
            );
            assert_eq!(e.kind(), ErrorKind::DeviceFault);
            assert!(
                c.take_abort().is_none(),
                "the server ended it: no abort back"
            );
        }
    }

    #[test]
    fn abort_codes_have_their_names_and_unknown_ones_show_as_hex() {
        for code in AbortCode::ALL {
            let text = code.to_string();
            assert!(text.starts_with(&format!("{:#010x} ", code.0)), "{text}");
            assert!(code.name().is_some());
        }
        assert_eq!(
            AbortCode::OBJECT_DOES_NOT_EXIST.to_string(),
            "0x06020000 object does not exist in the object dictionary"
        );
        assert_eq!(
            AbortCode(0x1234_5678).to_string(),
            "0x12345678 (unknown abort code)"
        );
        assert_eq!(AbortCode(0x1234_5678).name(), None);
        assert_eq!(
            abort_frame(ObjectAddr::new(0x1008, 0), AbortCode::TIMED_OUT),
            [0x80, 0x08, 0x10, 0x00, 0x00, 0x00, 0x04, 0x05]
        );
    }

    #[test]
    fn a_server_segment_with_the_wrong_toggle_is_a_toggle_error_and_the_client_aborts() {
        let mut c = SdoClient::new(100 * MS);
        c.upload(ObjectAddr::new(0x1008, 0), 0).expect("idle");
        let mut init = header(0x41, ObjectAddr::new(0x1008, 0));
        init[4] = 23;
        let Ok(Progress::Send(req)) = c.on_response(&init, 1) else {
            panic!("segment request expected")
        };
        assert_eq!(req[0], 0x60, "first segment request, toggle 0");
        // The server answers with toggle 1.
        let e = c
            .on_response(&[0x10, b'v', b's', b'e', b'r', b'v', b'o', b' '], 2)
            .expect_err("toggle");
        assert_eq!(
            e,
            SdoError::Toggle {
                addr: ObjectAddr::new(0x1008, 0),
                expected: 0,
                got: 1
            }
        );
        assert!(!c.busy());
        let abort = c.take_abort().expect("an abort to send");
        assert_eq!(u32_at(&abort, 4), AbortCode::TOGGLE_BIT_NOT_ALTERNATED.0);
        assert_eq!(addr_of(&abort), ObjectAddr::new(0x1008, 0));
    }

    #[test]
    fn a_client_segment_with_the_wrong_toggle_is_aborted_by_the_server() {
        let (mut s, mut od) = (SdoServer::new(), od());
        let mut resp = [0u8; 8];
        s.handle(
            &mut od,
            &header(0x40, ObjectAddr::new(0x1008, 0)),
            &mut resp,
        );
        assert_eq!(resp[0], 0x41, "normal upload, size indicated");
        assert_eq!(u32_at(&resp, 4), NAME.len() as u32);
        s.handle(&mut od, &[0x60, 0, 0, 0, 0, 0, 0, 0], &mut resp);
        assert_eq!(resp[0] & 0xF1, 0x00, "first segment, toggle 0, more follow");
        assert_eq!(&resp[1..8], &NAME.as_bytes()[..7]);
        // Toggle 0 again instead of 1.
        s.handle(&mut od, &[0x60, 0, 0, 0, 0, 0, 0, 0], &mut resp);
        assert_eq!(resp[0], 0x80);
        assert_eq!(
            AbortCode(u32_at(&resp, 4)),
            AbortCode::TOGGLE_BIT_NOT_ALTERNATED
        );
        assert!(!s.busy());
        // A segment outside any transfer.
        s.handle(&mut od, &[0x70, 0, 0, 0, 0, 0, 0, 0], &mut resp);
        assert_eq!(AbortCode(u32_at(&resp, 4)), AbortCode::INVALID_COMMAND);
        // A client's abort gets no answer and ends the transfer.
        s.handle(
            &mut od,
            &header(0x40, ObjectAddr::new(0x1008, 0)),
            &mut resp,
        );
        assert!(s.busy());
        assert_eq!(
            s.handle(
                &mut od,
                &abort_frame(ObjectAddr::new(0x1008, 0), AbortCode::GENERAL_ERROR),
                &mut resp
            ),
            0
        );
        assert!(!s.busy());
    }

    #[test]
    fn an_overdue_response_times_out_and_the_client_aborts_with_0x05040000() {
        let mut c = SdoClient::new(10 * MS);
        c.upload(ObjectAddr::new(0x1018, 1), 5 * MS).expect("idle");
        assert_eq!(
            c.poll(15 * MS),
            Ok(()),
            "exactly at the deadline is in time"
        );
        let e = c.poll(15 * MS + 1).expect_err("late");
        assert_eq!(
            e,
            SdoError::Timeout {
                addr: ObjectAddr::new(0x1018, 1),
                timeout_ns: 10 * MS
            }
        );
        assert_eq!(e.kind(), ErrorKind::Timeout);
        let abort = c.take_abort().expect("abort");
        assert_eq!(AbortCode(u32_at(&abort, 4)), AbortCode::TIMED_OUT);
        assert_eq!(c.poll(u64::MAX), Ok(()), "idle: nothing to time out");
        // A response that comes late is a timeout too, and one after that finds no transfer.
        c.upload(ObjectAddr::new(0x1018, 1), 0).expect("idle");
        let late = [0x43, 0x18, 0x10, 0x01, 1, 2, 3, 4];
        assert!(matches!(
            c.on_response(&late, 11 * MS),
            Err(SdoError::Timeout { .. })
        ));
        assert!(matches!(
            c.on_response(&late, 12 * MS),
            Err(SdoError::Idle { command: 0x43 })
        ));
        // Each response restarts the per-request timeout.
        c.upload(ObjectAddr::new(0x1008, 0), 0).expect("idle");
        let mut init = header(0x41, ObjectAddr::new(0x1008, 0));
        init[4] = 9;
        assert!(matches!(
            c.on_response(&init, 9 * MS),
            Ok(Progress::Send(_))
        ));
        assert_eq!(c.poll(18 * MS), Ok(()));
        assert!(c.poll(20 * MS).is_err());
    }

    #[test]
    fn unexpected_responses_busy_clients_and_short_frames_are_errors() {
        let mut c = SdoClient::new(10 * MS);
        c.upload(ObjectAddr::new(0x1018, 1), 0).expect("idle");
        assert!(matches!(
            c.upload(ObjectAddr::new(0x1000, 0), 0),
            Err(SdoError::Busy { .. })
        ));
        // A download response to an upload.
        let e = c
            .on_response(&header(0x60, ObjectAddr::new(0x1018, 1)), 1)
            .expect_err("wrong response");
        assert!(
            matches!(e, SdoError::Unexpected { command: 0x60, .. }),
            "{e}"
        );
        assert_eq!(
            AbortCode(u32_at(&c.take_abort().expect("abort"), 4)),
            AbortCode::INVALID_COMMAND
        );
        // An upload response for another object.
        c.upload(ObjectAddr::new(0x1018, 1), 0).expect("idle");
        let e = c
            .on_response(&header(0x4F, ObjectAddr::new(0x1018, 2)), 1)
            .expect_err("another object");
        assert!(matches!(e, SdoError::Unexpected { .. }));
        c.upload(ObjectAddr::new(0x1018, 1), 0).expect("idle");
        assert!(matches!(
            c.on_response(&[0x43, 0x18], 1),
            Err(SdoError::Short { len: 2, .. })
        ));
        assert!(matches!(
            c.download(ObjectAddr::new(0x2000, 0), &[0; SDO_MAX_DATA + 1], 0),
            Err(SdoError::TooLong { .. })
        ));
        // An upload delivering more than its indicated size.
        c.upload(ObjectAddr::new(0x1008, 0), 0).expect("idle");
        let mut init = header(0x41, ObjectAddr::new(0x1008, 0));
        init[4] = 3;
        c.on_response(&init, 1).expect("segment request");
        let e = c
            .on_response(&[0x01, 1, 2, 3, 4, 5, 6, 7], 2)
            .expect_err("7 > 3");
        assert!(
            matches!(
                e,
                SdoError::Length {
                    indicated: 3,
                    delivered: 7,
                    ..
                }
            ),
            "{e}"
        );
    }

    proptest! {
        #[test]
        fn the_server_never_panics_on_arbitrary_requests(reqs in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..40), 1..8), resp_len in 0usize..48) {
            let (mut s, mut od) = (SdoServer::new(), od());
            let mut resp = [0u8; 48];
            for r in &reqs {
                let n = s.handle(&mut od, r, &mut resp[..resp_len]);
                prop_assert!(n == 0 || (SDO_FRAME..=resp_len).contains(&n));
            }
        }

        #[test]
        fn the_client_never_panics_on_arbitrary_responses(frames in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..40), 1..8), upload in any::<bool>()) {
            let mut c = SdoClient::new(10 * MS);
            let addr = ObjectAddr::new(0x1008, 0);
            if upload {
                c.upload(addr, 0).expect("idle");
            } else {
                c.download(addr, b"twelve bytes", 0).expect("idle");
            }
            for f in &frames {
                let _ = c.on_response(f, 1);
            }
        }

        #[test]
        fn any_octet_string_round_trips_both_ways(data in proptest::collection::vec(any::<u8>(), 0..200), resp_len in 8usize..64) {
            let (mut c, mut s, mut od) = (SdoClient::new(10 * MS), SdoServer::new(), od());
            let addr = ObjectAddr::new(0x2000, 0);
            let f = c.download(addr, &data, 0).expect("idle");
            let (r, _) = run(&mut c, &mut s, &mut od, f, resp_len);
            prop_assert_eq!(r, Ok(Progress::Downloaded));
            let f = c.upload(addr, 0).expect("idle");
            let (r, _) = run(&mut c, &mut s, &mut od, f, resp_len);
            prop_assert_eq!(r, Ok(Progress::Uploaded { len: data.len() }));
            prop_assert_eq!(c.data(), &data[..]);
        }

        #[test]
        fn frame_views_never_panic(b in proptest::collection::vec(any::<u8>(), 0..16)) {
            if let Some(v) = FrameView::parse(&b) {
                prop_assert_eq!(v.specifier, b[0] >> 5);
                prop_assert_eq!(v.addr, addr_of(&b));
            } else {
                prop_assert!(b.len() < SDO_FRAME);
            }
        }
    }
}
