//! [`CanTransport`] over a Linux SocketCAN raw socket (`socketcan` 4).
//!
//! Opening fails with a sentence that names the interface and the cause: no such interface
//! (ENODEV: `ip link add dev vcan0 type vcan` makes a virtual one) or no CAN in this kernel
//! (EAFNOSUPPORT: the `can` and `can_raw` modules are missing, as on this project's build
//! machines, docs/design.md section 8).

use std::io;
use std::time::{Duration, Instant};

use socketcan::{
    CanFilter, CanFrame, CanSocket, EmbeddedFrame, Id, Socket, SocketOptions, StandardId,
};

use super::{CanTransport, Frame};
use crate::{Error, ErrorKind};

/// Why a SocketCAN call failed.
#[derive(Debug, thiserror::Error)]
pub enum SocketCanError {
    #[error("CAN interface {iface:?}: {what}: {cause}")]
    Open {
        iface: String,
        what: &'static str,
        cause: io::Error,
    },
    /// A send or receive failed (no interface name here: the loop must not allocate).
    #[error("CAN {op}: {cause}")]
    Io { op: &'static str, cause: io::Error },
}

impl Error for SocketCanError {
    fn kind(&self) -> ErrorKind {
        let e = match self {
            Self::Open { cause, .. } | Self::Io { cause, .. } => cause,
        };
        match e.kind() {
            io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock => ErrorKind::Timeout,
            io::ErrorKind::NotFound | io::ErrorKind::BrokenPipe => ErrorKind::Disconnected,
            _ => match e.raw_os_error() {
                Some(libc::ENODEV) | Some(libc::ENETDOWN) | Some(libc::ENXIO) => {
                    ErrorKind::Disconnected
                }
                Some(libc::ENOBUFS) => ErrorKind::Timeout,
                _ => ErrorKind::Other,
            },
        }
    }
}

/// A raw CAN socket bound to one interface.
#[derive(Debug)]
pub struct SocketCan {
    socket: CanSocket,
}

impl SocketCan {
    /// Opens `iface` and lets through only the frames of `ids` (the replies this master
    /// waits for; empty: everything).
    ///
    /// # Errors
    /// [`SocketCanError::Open`], saying whether the interface or the kernel's CAN is missing.
    pub fn open(iface: &str, ids: &[u16]) -> Result<Self, SocketCanError> {
        let open_err = |what, cause| SocketCanError::Open {
            iface: iface.to_owned(),
            what,
            cause,
        };
        let socket = CanSocket::open(iface).map_err(|e| {
            let what = match e.raw_os_error() {
                Some(libc::EAFNOSUPPORT) | Some(libc::EPROTONOSUPPORT) => {
                    "this kernel has no SocketCAN (AF_CAN; modules can, can_raw)"
                }
                Some(libc::ENODEV) => {
                    "no such interface (a virtual one for tests: ip link add dev vcan0 type vcan && ip link set vcan0 up)"
                }
                _ => "opening a raw CAN socket",
            };
            open_err(what, e)
        })?;
        if !ids.is_empty() {
            let filters: Vec<CanFilter> = ids
                .iter()
                .map(|id| CanFilter::new(u32::from(*id), 0x7FF))
                .collect();
            socket
                .set_filters(&filters)
                .map_err(|e| open_err("setting the receive filters", e))?;
        }
        socket
            .set_nonblocking(false)
            .map_err(|e| open_err("making the socket blocking", e))?;
        Ok(Self { socket })
    }

    fn io(&self, op: &'static str, cause: io::Error) -> SocketCanError {
        SocketCanError::Io { op, cause }
    }
}

impl CanTransport for SocketCan {
    type Error = SocketCanError;

    fn send(&mut self, frame: &Frame) -> Result<(), Self::Error> {
        let id = StandardId::new(frame.id())
            .ok_or_else(|| self.io("send", io::Error::from(io::ErrorKind::InvalidInput)))?;
        let f = CanFrame::new(id, frame.data())
            .ok_or_else(|| self.io("send", io::Error::from(io::ErrorKind::InvalidInput)))?;
        self.socket.write_frame(&f).map_err(|e| self.io("send", e))
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, Self::Error> {
        // One deadline for the whole call: frames skipped below (and EINTR) do not restart it,
        // so a busy bus cannot hold the caller past its receive window. The socket is polled
        // at least once, so a zero timeout takes what is already queued.
        let deadline = Instant::now() + timeout;
        let mut first = true;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if !first && left.is_zero() {
                return Ok(None);
            }
            first = false;
            let f = match self.socket.read_frame_timeout(left) {
                Ok(f) => f,
                Err(e) if e.kind() == io::ErrorKind::TimedOut => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(self.io("receive", e)),
            };
            // Remote, error and extended-id frames are nothing this master asked for.
            let CanFrame::Data(d) = f else { continue };
            let Id::Standard(id) = d.id() else { continue };
            if let Some(frame) = Frame::new(id.as_raw(), d.data()) {
                return Ok(Some(frame));
            }
        }
    }
}
