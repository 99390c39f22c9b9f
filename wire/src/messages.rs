//! Small messages: the JSON header of a frame alone.

use serde::{Deserialize, Serialize};

use crate::{Kind, Message, WireError};

/// The server's answer to one episode; the actor that produced it gets it inside an [`Acks`]
/// frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ack {
    pub actor_id: u32,
    pub seq: u64,
    pub status: AckStatus,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AckStatus {
    /// Durably stored.
    Stored,
    /// Stored before (same actor and sequence number); nothing was written.
    Duplicate,
    /// Refused, with the reason; resending the same bytes will not help.
    Rejected(String),
    /// The server has all the episodes it was asked to collect; the actor can stop.
    Full,
}

/// Every answer of one group commit to one actor, in one frame: runs of consecutive stored
/// sequence numbers, then every other answer. One publish per actor and commit instead of one
/// per episode (the ack topic carries these).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Acks {
    pub actor_id: u32,
    /// Stored episodes as `(first seq, count)` runs.
    pub stored: Vec<(u64, u64)>,
    /// Duplicates, rejections and "full", in order.
    pub others: Vec<(u64, AckStatus)>,
}

impl Message for Acks {
    const KIND: Kind = Kind::Acks;
}

/// Most answers one [`Acks`] frame may stand for; a decoder refuses more.
pub const MAX_ACKS: u64 = 1 << 20;

impl Acks {
    /// The frame for `acks`, all addressed to `actor_id`.
    pub fn new(actor_id: u32, acks: &[Ack]) -> Acks {
        let mut out = Acks { actor_id, stored: Vec::new(), others: Vec::new() };
        for a in acks {
            debug_assert_eq!(a.actor_id, actor_id);
            match (&a.status, out.stored.last_mut()) {
                (AckStatus::Stored, Some((first, count))) if *first + *count == a.seq => *count += 1,
                (AckStatus::Stored, _) => out.stored.push((a.seq, 1)),
                (other, _) => out.others.push((a.seq, other.clone())),
            }
        }
        out
    }

    /// Every answer, checked: at most [`MAX_ACKS`] in all, no run past `u64::MAX`.
    pub fn entries(&self) -> Result<Vec<Ack>, WireError> {
        let mut total = self.others.len() as u64;
        for (i, &(first, count)) in self.stored.iter().enumerate() {
            total = total.saturating_add(count);
            if total > MAX_ACKS {
                return Err(WireError::TooLarge {
                    got: total.min(usize::MAX as u64) as usize,
                    limit: MAX_ACKS as usize,
                });
            }
            if first.checked_add(count).is_none() {
                return Err(WireError::OutOfRange {
                    field: "stored",
                    index: i,
                    why: format!("run {first} + {count} overflows"),
                });
            }
        }
        let stored = self.stored.iter().flat_map(|&(first, count)| first..first + count);
        let mut out: Vec<Ack> =
            stored.map(|seq| Ack { actor_id: self.actor_id, seq, status: AckStatus::Stored }).collect();
        out.extend(self.others.iter().map(|(seq, status)| Ack {
            actor_id: self.actor_id,
            seq: *seq,
            status: status.clone(),
        }));
        Ok(out)
    }
}

/// Launcher to every process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Control {
    Start,
    /// Finish the current unit of work, flush, and exit.
    Stop,
}

impl Message for Control {
    const KIND: Kind = Kind::Control;
}

/// Asks the dataset server how far it is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusRequest {}

impl Message for StatusRequest {
    const KIND: Kind = Kind::StatusRequest;
}

/// Episodes stored per source label.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SourceCount {
    pub source: String,
    pub episodes: u64,
    pub mean_return: f64,
}

/// The dataset server's state, answered to a [`StatusRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServerStatus {
    /// Episodes stored in all.
    pub episodes: u64,
    /// Episodes the run asked for (0: no target).
    pub target: u64,
    pub sources: Vec<SourceCount>,
    /// Episodes dropped as already stored.
    pub duplicates: u64,
    /// Episodes refused, with a count per reason.
    pub rejected: Vec<(String, u64)>,
    /// Batches served to learners.
    #[serde(default)]
    pub batches: u64,
    /// Batch requests refused, with a count per reason.
    #[serde(default)]
    pub batch_errors: Vec<(String, u64)>,
}

impl Message for ServerStatus {
    const KIND: Kind = Kind::ServerStatus;
}

/// Actors to learner: the score of one set of weights in the environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    pub actor_id: u32,
    /// Version of the weights evaluated.
    pub weights_version: u64,
    pub episodes: u32,
    pub mean_return: f64,
    /// Episodes that were a success in the environment's terms (Room: every goal reached;
    /// the StarCraft-like maps: won); absent where the environment has no such notion.
    #[serde(default)]
    pub successes: Option<u32>,
}

impl Message for EvalResult {
    const KIND: Kind = Kind::EvalResult;
}

/// Dataset server to learner: the answer to a [`crate::BatchRequest`] it cannot serve (unknown
/// source, zero or oversized batch, weights that are all zero, an empty dataset). Sending the
/// same request again gets the same answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchError {
    /// Short key under which the server counts it, e.g. `unknown source`.
    pub reason: String,
    /// What was wrong and what to do, in words.
    pub message: String,
}

impl Message for BatchError {
    const KIND: Kind = Kind::BatchError;
}
