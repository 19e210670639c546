//! The EtherCAT mailbox and CoE framing around SDO payloads (ETG.1000.4 5.6, ETG.1000.6 5.6):
//! a 6-byte mailbox header, a 2-byte CoE header, then the CiA 301 SDO frame
//! ([`crate::canopen::sdo`]). Pure codec: bytes in, fields out, and back. Not behind the
//! `ethercat` feature: the slave emulator and the master's own SDO client both use it.
//!
//! # Mailbox header (6 bytes, little-endian)
//! | bytes | field |
//! |---|---|
//! | 0..2 | length of the data after the header |
//! | 2..4 | station address (0: from the master) |
//! | 4 | channel (bits 0..=5), priority (bits 6..=7) |
//! | 5 | type (bits 0..=3: 3 = CoE), counter (bits 4..=6: 1..=7, 0 before the first) |
//!
//! # CoE header (2 bytes, little-endian)
//! Number (bits 0..=8, the PDO number; 0 for SDOs), service (bits 12..=15): 1 emergency,
//! 2 SDO request, 3 SDO response, 8 SDO information. A server's SDO abort goes out as
//! service 2 (an SDO request carrying command 0x80), as ETG.1000.6 has it and masters (SOEM)
//! expect.

/// Bytes of the mailbox header.
pub const MAILBOX_HEADER: usize = 6;
/// Bytes of the CoE header.
pub const COE_HEADER: usize = 2;

/// Mailbox types (ETG.1000.4 table 29).
pub mod mailbox_type {
    pub const ERROR: u8 = 0x00;
    pub const AOE: u8 = 0x01;
    pub const EOE: u8 = 0x02;
    pub const COE: u8 = 0x03;
    pub const FOE: u8 = 0x04;
    pub const SOE: u8 = 0x05;
    pub const VOE: u8 = 0x0F;
}

/// The mailbox header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MailboxHeader {
    /// Bytes after the header.
    pub length: u16,
    pub address: u16,
    /// 6 bits.
    pub channel: u8,
    /// 2 bits.
    pub priority: u8,
    /// 4 bits, [`mailbox_type`].
    pub mailbox_type: u8,
    /// 3 bits: 1..=7 cycling, 0 for "not counted".
    pub counter: u8,
}

impl MailboxHeader {
    /// A CoE header from the master (address 0, channel 0, priority 0) for `length` bytes.
    pub const fn coe(length: u16, counter: u8) -> Self {
        Self {
            length,
            address: 0,
            channel: 0,
            priority: 0,
            mailbox_type: mailbox_type::COE,
            counter,
        }
    }

    /// Writes the header into `out[..6]`; fields wider than theirs are masked.
    ///
    /// # Errors
    /// [`CoeError::Short`] when `out` is shorter than 6 bytes.
    pub fn encode(&self, out: &mut [u8]) -> Result<(), CoeError> {
        let o = out.get_mut(..MAILBOX_HEADER).ok_or(CoeError::Short {
            what: "mailbox header",
            need: MAILBOX_HEADER,
            got: 0,
        })?;
        o[0..2].copy_from_slice(&self.length.to_le_bytes());
        o[2..4].copy_from_slice(&self.address.to_le_bytes());
        o[4] = (self.channel & 0x3F) | (self.priority & 0x03) << 6;
        o[5] = (self.mailbox_type & 0x0F) | (self.counter & 0x07) << 4;
        Ok(())
    }

    /// Reads a header (every 6 bytes are one; the reserved bit 7 of byte 5 is ignored).
    ///
    /// # Errors
    /// [`CoeError::Short`] for fewer than 6 bytes.
    pub fn decode(b: &[u8]) -> Result<Self, CoeError> {
        let h = b.get(..MAILBOX_HEADER).ok_or(CoeError::Short {
            what: "mailbox header",
            need: MAILBOX_HEADER,
            got: b.len(),
        })?;
        Ok(Self {
            length: u16::from_le_bytes([h[0], h[1]]),
            address: u16::from_le_bytes([h[2], h[3]]),
            channel: h[4] & 0x3F,
            priority: h[4] >> 6,
            mailbox_type: h[5] & 0x0F,
            counter: (h[5] >> 4) & 0x07,
        })
    }
}

/// The next mailbox counter after `c`: 1..=7, wrapping past 0 (ETG.1000.4 5.6.1).
pub const fn next_counter(c: u8) -> u8 {
    if c >= 7 { 1 } else { c + 1 }
}

/// CoE services (ETG.1000.6 table 29).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoeService {
    Emergency,
    SdoRequest,
    SdoResponse,
    TxPdo,
    RxPdo,
    TxPdoRemoteRequest,
    RxPdoRemoteRequest,
    SdoInformation,
    /// A code the standard reserves (0, 9..=15).
    Reserved(u8),
}

impl CoeService {
    pub const fn code(self) -> u8 {
        match self {
            Self::Emergency => 1,
            Self::SdoRequest => 2,
            Self::SdoResponse => 3,
            Self::TxPdo => 4,
            Self::RxPdo => 5,
            Self::TxPdoRemoteRequest => 6,
            Self::RxPdoRemoteRequest => 7,
            Self::SdoInformation => 8,
            Self::Reserved(c) => c & 0x0F,
        }
    }

    pub const fn from_code(c: u8) -> Self {
        match c & 0x0F {
            1 => Self::Emergency,
            2 => Self::SdoRequest,
            3 => Self::SdoResponse,
            4 => Self::TxPdo,
            5 => Self::RxPdo,
            6 => Self::TxPdoRemoteRequest,
            7 => Self::RxPdoRemoteRequest,
            8 => Self::SdoInformation,
            c => Self::Reserved(c),
        }
    }
}

/// The CoE header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CoeHeader {
    /// 9 bits.
    pub number: u16,
    pub service: CoeService,
}

impl CoeHeader {
    pub const fn sdo(service: CoeService) -> Self {
        Self { number: 0, service }
    }

    pub const fn to_u16(self) -> u16 {
        (self.number & 0x01FF) | (self.service.code() as u16) << 12
    }

    /// Decodes the header word (bits 9..=11 are reserved and ignored).
    pub const fn from_u16(w: u16) -> Self {
        Self {
            number: w & 0x01FF,
            service: CoeService::from_code((w >> 12) as u8),
        }
    }
}

/// Why a mailbox does not hold a CoE message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CoeError {
    #[error("mailbox: {what} needs {need} bytes, {got} there")]
    Short {
        what: &'static str,
        need: usize,
        got: usize,
    },
    #[error("mailbox: header length {length} is beyond the {room} bytes of the mailbox")]
    Length { length: u16, room: usize },
    #[error("mailbox: type {0:#x} is not CoE")]
    NotCoe(u8),
}

/// A CoE message found in a mailbox: its headers and the payload after them (the SDO frame,
/// of the length the mailbox header gives).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CoeMessage<'a> {
    pub mailbox: MailboxHeader,
    pub coe: CoeHeader,
    pub payload: &'a [u8],
}

/// Reads the CoE message at the start of a mailbox's bytes (the mailbox area can be longer
/// than the message).
///
/// # Errors
/// [`CoeError`]: fewer bytes than the headers, a length beyond the mailbox, another type.
pub fn decode(mailbox: &[u8]) -> Result<CoeMessage<'_>, CoeError> {
    let h = MailboxHeader::decode(mailbox)?;
    let room = mailbox.len() - MAILBOX_HEADER;
    let length = usize::from(h.length);
    if length > room {
        return Err(CoeError::Length {
            length: h.length,
            room,
        });
    }
    if h.mailbox_type != mailbox_type::COE {
        return Err(CoeError::NotCoe(h.mailbox_type));
    }
    if length < COE_HEADER {
        return Err(CoeError::Short {
            what: "CoE header",
            need: COE_HEADER,
            got: length,
        });
    }
    let body = &mailbox[MAILBOX_HEADER..MAILBOX_HEADER + length];
    Ok(CoeMessage {
        mailbox: h,
        coe: CoeHeader::from_u16(u16::from_le_bytes([body[0], body[1]])),
        payload: &body[COE_HEADER..],
    })
}

/// Writes a CoE message (mailbox header with `counter`, CoE header of `service`, `payload`)
/// at the start of `out`; returns its length. The rest of `out` is left as it was.
///
/// # Errors
/// [`CoeError::Short`] when it does not fit `out` (or the length field).
pub fn encode(
    out: &mut [u8],
    counter: u8,
    service: CoeService,
    payload: &[u8],
) -> Result<usize, CoeError> {
    let total = MAILBOX_HEADER + COE_HEADER + payload.len();
    let length = u16::try_from(COE_HEADER + payload.len()).map_err(|_| CoeError::Short {
        what: "mailbox length field",
        need: total,
        got: usize::from(u16::MAX),
    })?;
    if out.len() < total {
        return Err(CoeError::Short {
            what: "CoE message",
            need: total,
            got: out.len(),
        });
    }
    MailboxHeader::coe(length, counter).encode(out)?;
    out[MAILBOX_HEADER..MAILBOX_HEADER + COE_HEADER]
        .copy_from_slice(&CoeHeader::sdo(service).to_u16().to_le_bytes());
    out[MAILBOX_HEADER + COE_HEADER..total].copy_from_slice(payload);
    Ok(total)
}

/// The CoE service an SDO frame goes out as: an abort (command 0x80) and a client's request
/// as an SDO request, a server's other answers as an SDO response.
pub const fn sdo_service(frame0: u8, from_server: bool) -> CoeService {
    if !from_server || frame0 >> 5 == 4 {
        CoeService::SdoRequest
    } else {
        CoeService::SdoResponse
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn an_sdo_upload_request_is_framed_as_soem_frames_it() {
        let mut b = [0u8; 16];
        let sdo = [0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0];
        let n = encode(&mut b, 1, CoeService::SdoRequest, &sdo).expect("fits");
        assert_eq!(n, 16);
        // Length 10, address 0, channel/priority 0, type 3 with counter 1, CoE 0x2000.
        assert_eq!(&b[..8], &[0x0A, 0x00, 0x00, 0x00, 0x00, 0x13, 0x00, 0x20]);
        let m = decode(&b).expect("CoE");
        assert_eq!(m.mailbox.counter, 1);
        assert_eq!(m.coe.service, CoeService::SdoRequest);
        assert_eq!(m.payload, &sdo);
    }

    #[test]
    fn other_types_short_and_overlong_mailboxes_are_refused() {
        let mut b = [0u8; 16];
        encode(&mut b, 2, CoeService::SdoResponse, &[0; 8]).expect("fits");
        b[5] = (b[5] & 0xF0) | mailbox_type::FOE;
        assert_eq!(decode(&b), Err(CoeError::NotCoe(4)));
        b[0] = 0xFF;
        assert!(matches!(decode(&b), Err(CoeError::Length { .. })));
        assert!(matches!(decode(&b[..3]), Err(CoeError::Short { .. })));
        assert!(matches!(
            encode(&mut b[..10], 1, CoeService::SdoRequest, &[0; 8]),
            Err(CoeError::Short { need: 16, .. })
        ));
        assert_eq!(next_counter(7), 1);
        assert_eq!(next_counter(0), 1);
        assert_eq!(sdo_service(0x80, true), CoeService::SdoRequest);
        assert_eq!(sdo_service(0x43, true), CoeService::SdoResponse);
    }

    proptest! {
        #[test]
        fn mailbox_headers_round_trip(length in any::<u16>(), address in any::<u16>(), channel in 0u8..64, priority in 0u8..4, t in 0u8..16, counter in 0u8..8) {
            let h = MailboxHeader { length, address, channel, priority, mailbox_type: t, counter };
            let mut b = [0u8; 6];
            h.encode(&mut b).expect("6 bytes");
            prop_assert_eq!(MailboxHeader::decode(&b), Ok(h));
        }

        #[test]
        fn coe_headers_round_trip(number in 0u16..512, service in 0u8..16) {
            let h = CoeHeader { number, service: CoeService::from_code(service) };
            prop_assert_eq!(CoeHeader::from_u16(h.to_u16()), h);
            prop_assert_eq!(h.service.code(), service);
        }

        #[test]
        fn decoding_arbitrary_bytes_never_panics(b in proptest::collection::vec(any::<u8>(), 0..64)) {
            if let Ok(m) = decode(&b) {
                prop_assert_eq!(m.payload.len() + COE_HEADER, usize::from(m.mailbox.length));
                let mut out = vec![0u8; b.len()];
                let n = encode(&mut out, m.mailbox.counter, m.coe.service, m.payload).expect("fits");
                prop_assert_eq!(decode(&out[..n]).map(|d| d.payload), Ok(m.payload));
            }
        }
    }
}
