//! Types that cross a process boundary, and their byte layout.
//!
//! Every frame starts with the same 12-byte prefix: the magic `OCMW`, the wire version (u16 LE),
//! the frame kind (u16 LE) and the length of a JSON header (u32 LE). Small messages (acks,
//! control, status, evaluation results) are the JSON header alone. An [`Episode`] appends its
//! float arrays after the header in a fixed order ("bulk layout"), padded to 4 bytes, little
//! endian, so that a 1 MiB episode is one copy in and one copy out.
//!
//! Decoding never trusts its input: every length is checked against the header and the
//! environment spec, sizes are capped, and non-finite floats are rejected with a typed error.

mod batch;
mod episode;
mod messages;
mod weights;

pub use batch::{Batch, BatchRequest, SourceWeights};
pub use episode::{EnvSpec, Episode, EpisodeBuilder, FrameMeta, Step};
pub use messages::{
    Ack, AckStatus, Acks, BatchError, Control, EvalResult, ServerStatus, SourceCount, StatusRequest, MAX_ACKS,
};
pub use weights::Weights;

use serde::{de::DeserializeOwned, Serialize};

/// Version of the byte layout. A decoder rejects any other version.
pub const WIRE_VERSION: u16 = 1;
/// First four bytes of every frame.
pub const MAGIC: [u8; 4] = *b"OCMW";
/// Largest frame a decoder accepts (256 MiB), so a corrupt length cannot ask for more memory.
pub const MAX_FRAME_BYTES: usize = 256 << 20;
/// Largest JSON header a decoder accepts.
pub const MAX_HEADER_BYTES: usize = 64 << 10;
const PREFIX: usize = 12;

/// What a frame holds; the second field of the prefix. A new kind takes the next number and
/// leaves the wire version alone (an older build refuses the unknown kind with a typed error);
/// a changed layout of an existing kind bumps [`WIRE_VERSION`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum Kind {
    Episode = 1,
    /// Retired: one frame per episode's ack (now [`Acks`]); the number stays taken.
    Ack = 2,
    Control = 3,
    StatusRequest = 4,
    ServerStatus = 5,
    EvalResult = 6,
    Weights = 7,
    BatchRequest = 8,
    Batch = 9,
    BatchError = 10,
    Acks = 11,
}

impl Kind {
    fn from_u16(v: u16) -> Option<Kind> {
        use Kind::*;
        Some(match v {
            1 => Episode,
            2 => Ack,
            3 => Control,
            4 => StatusRequest,
            5 => ServerStatus,
            6 => EvalResult,
            7 => Weights,
            8 => BatchRequest,
            9 => Batch,
            10 => BatchError,
            11 => Acks,
            _ => return None,
        })
    }
}

/// Why bytes were refused. Fields say what was expected and what came.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WireError {
    #[error("frame too short: {got} bytes, need at least {need}")]
    Truncated { need: usize, got: usize },
    #[error("bad magic {got:?}: not an offcomm frame")]
    BadMagic { got: [u8; 4] },
    #[error("wire version {got}, this build reads version {expected}")]
    Version { expected: u16, got: u16 },
    #[error("frame kind {got} where {expected:?} was expected")]
    WrongKind { expected: Kind, got: u16 },
    #[error("frame of {got} bytes is over the limit of {limit}")]
    TooLarge { got: usize, limit: usize },
    #[error("bad header: {0}")]
    Header(String),
    #[error("field `{field}` has {got} values, expected {expected}")]
    Shape { field: &'static str, expected: usize, got: usize },
    #[error("field `{field}` holds a non-finite value at index {index}")]
    NonFinite { field: &'static str, index: usize },
    #[error("field `{field}` is out of range at index {index}: {why}")]
    OutOfRange { field: &'static str, index: usize, why: String },
    #[error("{extra} trailing bytes after the frame")]
    Trailing { extra: usize },
}

fn write_prefix(out: &mut Vec<u8>, kind: Kind, header_len: usize) {
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&WIRE_VERSION.to_le_bytes());
    out.extend_from_slice(&(kind as u16).to_le_bytes());
    out.extend_from_slice(&(header_len as u32).to_le_bytes());
}

/// Reads the prefix and returns (kind, header bytes, rest of the frame).
fn read_prefix(bytes: &[u8]) -> Result<(u16, &[u8], &[u8]), WireError> {
    if bytes.len() < PREFIX {
        return Err(WireError::Truncated { need: PREFIX, got: bytes.len() });
    }
    if bytes.len() > MAX_FRAME_BYTES {
        return Err(WireError::TooLarge { got: bytes.len(), limit: MAX_FRAME_BYTES });
    }
    let magic: [u8; 4] = bytes[0..4].try_into().unwrap();
    if magic != MAGIC {
        return Err(WireError::BadMagic { got: magic });
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != WIRE_VERSION {
        return Err(WireError::Version { expected: WIRE_VERSION, got: version });
    }
    let kind = u16::from_le_bytes([bytes[6], bytes[7]]);
    let header_len = u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize;
    if header_len > MAX_HEADER_BYTES {
        return Err(WireError::TooLarge { got: header_len, limit: MAX_HEADER_BYTES });
    }
    let end = PREFIX + header_len;
    if bytes.len() < end {
        return Err(WireError::Truncated { need: end, got: bytes.len() });
    }
    Ok((kind, &bytes[PREFIX..end], &bytes[end..]))
}

/// The kind of a frame, read from its prefix alone (no validation of the rest).
pub fn peek_kind(bytes: &[u8]) -> Result<Kind, WireError> {
    let (kind, _, _) = read_prefix(bytes)?;
    Kind::from_u16(kind).ok_or(WireError::Header(format!("unknown frame kind {kind}")))
}

/// A message that is a JSON header alone.
pub trait Message: Serialize + DeserializeOwned {
    const KIND: Kind;

    fn encode(&self) -> Vec<u8> {
        let header = serde_json::to_vec(self).expect("message types serialize");
        let mut out = Vec::with_capacity(PREFIX + header.len());
        write_prefix(&mut out, Self::KIND, header.len());
        out.extend_from_slice(&header);
        out
    }

    fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let (kind, header, rest) = read_prefix(bytes)?;
        if kind != Self::KIND as u16 {
            return Err(WireError::WrongKind { expected: Self::KIND, got: kind });
        }
        if !rest.is_empty() {
            return Err(WireError::Trailing { extra: rest.len() });
        }
        serde_json::from_slice(header).map_err(|e| WireError::Header(e.to_string()))
    }
}
