//! The policy's weights, learner to actors: a JSON header (version, environment, learner
//! section, length and CRC-32 of the blob) and the libtorch parameter blob after it.

use serde::{Deserialize, Serialize};

use crate::{read_prefix, write_prefix, EnvSpec, Kind, WireError, MAX_FRAME_BYTES};

/// One version of the policy (agent and communication module). Also the format of the policy
/// files a run writes (`policy.bin`), which the `medium` source loads.
#[derive(Debug, Clone, PartialEq)]
pub struct Weights {
    /// Training steps behind these weights.
    pub version: u64,
    pub spec: EnvSpec,
    /// The `[learner]` section that shapes the networks, as JSON.
    pub learner: String,
    /// The parameters, as libtorch's `VarStore` stream writes them.
    pub blob: Vec<u8>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    version: u64,
    spec: EnvSpec,
    learner: String,
    blob_len: u64,
    blob_crc32: u32,
}

impl Weights {
    pub fn encode(&self) -> Vec<u8> {
        let header = Header {
            version: self.version,
            spec: self.spec.clone(),
            learner: self.learner.clone(),
            blob_len: self.blob.len() as u64,
            blob_crc32: crc32fast::hash(&self.blob),
        };
        let header = serde_json::to_vec(&header).expect("a weights header serializes");
        let mut out = Vec::with_capacity(crate::PREFIX + header.len() + self.blob.len());
        write_prefix(&mut out, Kind::Weights, header.len());
        out.extend_from_slice(&header);
        out.extend_from_slice(&self.blob);
        out
    }

    /// Checks the prefix, the header, the blob's length and its checksum.
    pub fn decode(bytes: &[u8]) -> Result<Weights, WireError> {
        let (kind, header, rest) = read_prefix(bytes)?;
        if kind != Kind::Weights as u16 {
            return Err(WireError::WrongKind { expected: Kind::Weights, got: kind });
        }
        let h: Header = serde_json::from_slice(header).map_err(|e| WireError::Header(e.to_string()))?;
        if h.blob_len > MAX_FRAME_BYTES as u64 {
            return Err(WireError::TooLarge { got: h.blob_len as usize, limit: MAX_FRAME_BYTES });
        }
        if (rest.len() as u64) < h.blob_len {
            return Err(WireError::Truncated {
                need: bytes.len() - rest.len() + h.blob_len as usize,
                got: bytes.len(),
            });
        }
        if rest.len() as u64 > h.blob_len {
            return Err(WireError::Trailing { extra: rest.len() - h.blob_len as usize });
        }
        let crc = crc32fast::hash(rest);
        if crc != h.blob_crc32 {
            return Err(WireError::Header(format!(
                "the weights' checksum is {crc:08x}, the header says {:08x}: damaged",
                h.blob_crc32
            )));
        }
        Ok(Weights { version: h.version, spec: h.spec, learner: h.learner, blob: rest.to_vec() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn weights() -> Weights {
        let spec = EnvSpec {
            name: "room".into(),
            n_agents: 2,
            obs_dim: 3,
            state_dim: 4,
            n_actions: 5,
            comm_dim: 3,
            episode_limit: 7,
        };
        Weights { version: 42, spec, learner: "{\"method\":\"mhci\"}".into(), blob: (0..=255).collect() }
    }

    #[test]
    fn round_trips() {
        let w = weights();
        assert_eq!(Weights::decode(&w.encode()).unwrap(), w);
    }

    #[test]
    fn refuses_truncated_trailing_damaged_and_other_kinds() {
        let bytes = weights().encode();
        assert!(matches!(Weights::decode(&bytes[..bytes.len() - 1]), Err(WireError::Truncated { .. })));
        let mut long = bytes.clone();
        long.push(0);
        assert!(matches!(Weights::decode(&long), Err(WireError::Trailing { extra: 1 })));
        let mut flipped = bytes.clone();
        *flipped.last_mut().unwrap() ^= 1;
        let e = Weights::decode(&flipped).unwrap_err().to_string();
        assert!(e.contains("checksum"), "{e}");
        use crate::Message;
        let other = crate::Control::Stop.encode();
        assert!(matches!(Weights::decode(&other), Err(WireError::WrongKind { .. })));
    }
}
