//! Small messages: the JSON header of a frame alone.

use serde::{Deserialize, Serialize};

use crate::{Kind, Message};

/// The server's answer to one episode, sent back to the actor that produced it.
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

impl Message for Ack {
    const KIND: Kind = Kind::Ack;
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
