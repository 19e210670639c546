//! CANopen (CiA 301) application layer pieces shared by the fieldbus backends: the object
//! dictionary ([`od`]) and service data objects ([`sdo`]).
//!
//! Sans-I/O: the SDO client and server turn frames into decisions and decisions into frames;
//! a transport moves the 8-byte payloads. Over EtherCAT that is CoE
//! ([`crate::ethercat::coe`]: a mailbox header and a CoE header around each payload, SM0/SM1
//! mailboxes); over CAN one frame per payload, COB-ID 0x600 + node id to the server and
//! 0x580 + node id back (see [`sdo_cob_ids`]). Not behind any feature.

pub mod od;
pub mod sdo;

/// The default SDO COB-IDs of node `node_id` (1..=127) on CAN (CiA 301 predefined connection
/// set): `(client to server, server to client)`.
pub const fn sdo_cob_ids(node_id: u8) -> (u16, u16) {
    (0x600 + node_id as u16, 0x580 + node_id as u16)
}
