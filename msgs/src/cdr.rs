//! CDR encoding with the 4-byte encapsulation header, as in DDS samples and rosbag2 MCAP
//! messages (message encoding `cdr`).

use byteorder::{BigEndian, LittleEndian};
use cdr_encoding::{CdrDeserializer, CdrSerializer};

use crate::RosMessage;

/// Encapsulation header of plain little-endian CDR (`CDR_LE`), options 0.
pub const ENCAPSULATION_CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a CDR payload could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// Fewer than 4 bytes: no encapsulation header.
    #[error("CDR payload of {0} bytes is too short for the 4-byte encapsulation header")]
    TooShort(usize),
    /// The encapsulation kind is not plain CDR (e.g. parameter-list or XCDR2).
    #[error("unsupported CDR encapsulation kind 0x{0:02x}{1:02x} (expected CDR_BE 0x0000 or CDR_LE 0x0001)")]
    UnsupportedEncapsulation(u8, u8),
    /// The body does not decode as the expected type.
    #[error("{type_name}: {source}")]
    Body {
        /// ROS name of the type.
        type_name: &'static str,
        /// What the CDR decoder said.
        #[source]
        source: cdr_encoding::Error,
    },
}

/// Encodes `msg` as little-endian CDR with the encapsulation header.
pub fn encode<M: RosMessage>(msg: &M) -> Result<Vec<u8>, CdrError> {
    let mut out = Vec::with_capacity(msg.size_hint() + 4);
    out.extend_from_slice(&ENCAPSULATION_CDR_LE);
    let mut ser = CdrSerializer::<_, LittleEndian>::new(&mut out);
    msg.serialize(&mut ser).map_err(|source| CdrError::Body { type_name: M::ROS_NAME, source })?;
    Ok(out)
}

/// Decodes a CDR payload that starts with the encapsulation header (big- or little-endian).
/// Trailing bytes (padding some writers add) are ignored.
pub fn decode<M: RosMessage>(payload: &[u8]) -> Result<M, CdrError> {
    if payload.len() < 4 {
        return Err(CdrError::TooShort(payload.len()));
    }
    let body = &payload[4..];
    let err = |source| CdrError::Body { type_name: M::ROS_NAME, source };
    match (payload[0], payload[1]) {
        (0x00, 0x01) => {
            let mut de = CdrDeserializer::<LittleEndian>::new(body);
            M::deserialize(&mut de).map_err(err)
        }
        (0x00, 0x00) => {
            let mut de = CdrDeserializer::<BigEndian>::new(body);
            M::deserialize(&mut de).map_err(err)
        }
        (a, b) => Err(CdrError::UnsupportedEncapsulation(a, b)),
    }
}
