//! One transport interface, two implementations chosen by config: iceoryx2 (zero-copy shared
//! memory, same machine, the default) and zenoh (peer mode, explicit endpoints, across machines).
//!
//! The transport moves opaque byte frames; it knows nothing of their layout (that is
//! `offcomm-wire`'s job). Every wait is a blocking wait with a timeout, never a busy poll.
//!
//! Topics are plain names such as `episodes` or `acks/3`; the transport prefixes them with the
//! run's namespace so that two runs (or two tests) on one machine never see each other.
//!
//! Endpoints are not `Send`: a thread opens the endpoints it uses (the interface promises no
//! more, so an implementation may use thread-bound ports, as iceoryx2's plain ones are).
//! [`Transport`] itself is cheap to clone, `Send` and `Sync`.
//!
//! One [`Transport`] per process, cloned into every thread: its clones share one iceoryx2 node
//! and one zenoh session (opened on first use). Two separate `Transport::new` calls in one
//! process behave like two processes (two nodes, two zenoh sessions); tests use that to play
//! two machines.
//!
//! How each [`Delivery`] maps to each implementation, how waits block and how request-reply
//! works is written at the top of `iox.rs` and `zen.rs`.

use std::sync::Arc;
use std::time::Duration;

mod iox;
mod zen;

use serde::{Deserialize, Serialize};

/// Which implementation, and how to reach peers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransportConfig {
    /// `iceoryx2` (same machine, shared memory) or `zenoh` (TCP, across machines).
    #[serde(default)]
    pub kind: TransportKind,
    /// Prefix of every topic; runs with different namespaces never see each other.
    #[serde(default = "default_namespace")]
    pub namespace: String,
    /// zenoh only: endpoints this process listens on, e.g. `tcp/127.0.0.1:7447`.
    #[serde(default)]
    pub listen: Vec<String>,
    /// zenoh only: endpoints of peers to connect to.
    #[serde(default)]
    pub connect: Vec<String>,
    /// zenoh only: what processes other than the one hosting `listen` (the dataset server)
    /// listen on, so that peers reach each other directly; port 0 takes any free port. On
    /// several machines use an address the other machines reach, e.g. `tcp/0.0.0.0:0`.
    #[serde(default = "default_peer_listen")]
    pub peer_listen: Vec<String>,
}

fn default_peer_listen() -> Vec<String> {
    vec!["tcp/127.0.0.1:0".into()]
}

impl TransportConfig {
    /// The config of a process that is not the dataset server: it listens on `peer_listen`
    /// instead of `listen` (which the server holds) and connects to `connect`.
    pub fn as_peer(&self) -> TransportConfig {
        TransportConfig { listen: self.peer_listen.clone(), ..self.clone() }
    }
}

fn default_namespace() -> String {
    "offcomm".into()
}

impl Default for TransportConfig {
    fn default() -> Self {
        TransportConfig {
            kind: TransportKind::default(),
            namespace: default_namespace(),
            listen: Vec::new(),
            connect: Vec::new(),
            peer_listen: default_peer_listen(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TransportKind {
    #[default]
    Iceoryx2,
    Zenoh,
}

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("{kind:?}: cannot open `{topic}`: {why}")]
    Open { kind: TransportKind, topic: String, why: String },
    #[error("{kind:?}: send on `{topic}` failed: {why}")]
    Send { kind: TransportKind, topic: String, why: String },
    #[error("{kind:?}: receive on `{topic}` failed: {why}")]
    Receive { kind: TransportKind, topic: String, why: String },
    #[error("request on `{topic}` got no reply within {timeout:?}")]
    Timeout { topic: String, timeout: Duration },
    #[error("frame of {len} bytes is over the {max} bytes `{topic}` was opened for")]
    TooLarge { topic: String, len: usize, max: usize },
}

pub type Result<T> = std::result::Result<T, TransportError>;

/// How a publisher's topic behaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Every frame is queued for every subscriber, up to `depth` per publisher (episodes,
    /// acks, evaluation results). Senders bound what is in flight (the actors' resend window).
    Queue { depth: usize },
    /// Only the newest frame matters; a subscriber that joins late still gets it (weights,
    /// control).
    Latest,
}

/// Options when opening a topic. Publisher and subscriber of one topic must agree.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicOpts {
    pub delivery: Delivery,
    /// Largest frame expected at first; iceoryx2 grows its shared memory beyond it when needed.
    pub initial_max_len: usize,
}

pub trait Publisher {
    /// Sends one frame of `len` bytes, written by `fill` (into shared memory on iceoryx2).
    ///
    /// `fill` gets exactly `len` bytes whose previous content is unspecified (old frames on
    /// iceoryx2, zeros on zenoh): it must write all of them. On a `Queue` topic whose subscriber
    /// is full this blocks (iceoryx2: up to [`SEND_BLOCK_LIMIT`] per subscriber, then that
    /// subscriber misses the frame; zenoh: TCP backpressure).
    fn send_with(&mut self, len: usize, fill: &mut dyn FnMut(&mut [u8])) -> Result<()>;

    fn send(&mut self, bytes: &[u8]) -> Result<()> {
        self.send_with(bytes.len(), &mut |out| out.copy_from_slice(bytes))
    }

    /// Waits up to `timeout` until at least one subscriber is connected; false on timeout.
    /// A `Queue` frame sent while no subscriber is connected reaches no one, so a sender that
    /// must not lose its first frames waits here first (zenoh needs this even after the peer is
    /// connected: subscriptions travel to the publisher asynchronously).
    fn wait_for_subscriber(&mut self, timeout: Duration) -> Result<bool>;
}

pub trait Subscriber {
    /// Waits up to `timeout` for a frame and hands it to `f` (borrowed from shared memory on
    /// iceoryx2). Returns false on timeout.
    fn recv(&mut self, timeout: Duration, f: &mut dyn FnMut(&[u8])) -> Result<bool>;
}

/// The answering side of a request-reply service.
pub trait Server {
    /// Waits up to `timeout` for one request and answers it with `handler`'s bytes.
    /// Returns false on timeout. A reply to a client that gave up meanwhile is dropped.
    fn serve(&mut self, timeout: Duration, handler: &mut dyn FnMut(&[u8]) -> Vec<u8>) -> Result<bool>;
}

/// The asking side of a request-reply service.
pub trait Client {
    /// Sends `req` and waits up to `timeout` for the reply. While no server is up yet the
    /// request is re-sent when one appears (a request that reached a server is never re-sent).
    /// [`TransportError::Timeout`] when no reply came in time; a late reply is dropped.
    fn request(&mut self, req: &[u8], timeout: Duration) -> Result<Vec<u8>>;
}

/// How long an iceoryx2 `Queue` publisher waits for a full subscriber before that subscriber
/// misses the frame (a live subscriber drains faster than this; a dead one, not yet cleaned up,
/// would block its publishers forever). Senders resend unacknowledged frames anyway.
pub const SEND_BLOCK_LIMIT: Duration = Duration::from_secs(5);

/// A handle from which a thread opens its endpoints.
#[derive(Clone)]
pub struct Transport {
    cfg: TransportConfig,
    /// What the clones of one `Transport` share: the iceoryx2 node, the zenoh session.
    shared: Arc<Shared>,
}

struct Shared {
    iox: iox::Iox,
    zen: zen::Zen,
}

impl std::fmt::Debug for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Transport").field("cfg", &self.cfg).finish_non_exhaustive()
    }
}

impl Transport {
    /// Opens nothing yet: the iceoryx2 node or zenoh session is opened by the first endpoint.
    pub fn new(cfg: TransportConfig) -> Transport {
        let shared = Arc::new(Shared { iox: iox::Iox::new(&cfg), zen: zen::Zen::new(&cfg) });
        Transport { cfg, shared }
    }

    pub fn config(&self) -> &TransportConfig {
        &self.cfg
    }

    pub fn publisher(&self, topic: &str, opts: TopicOpts) -> Result<Box<dyn Publisher>> {
        match self.cfg.kind {
            TransportKind::Iceoryx2 => self.shared.iox.publisher(topic, opts),
            TransportKind::Zenoh => self.shared.zen.publisher(topic, opts),
        }
    }

    pub fn subscriber(&self, topic: &str, opts: TopicOpts) -> Result<Box<dyn Subscriber>> {
        match self.cfg.kind {
            TransportKind::Iceoryx2 => self.shared.iox.subscriber(topic, opts),
            TransportKind::Zenoh => self.shared.zen.subscriber(topic, opts),
        }
    }

    /// `max_len`: the largest request and reply expected at first (iceoryx2 grows beyond it).
    pub fn server(&self, service: &str, max_len: usize) -> Result<Box<dyn Server>> {
        match self.cfg.kind {
            TransportKind::Iceoryx2 => self.shared.iox.server(service, max_len),
            TransportKind::Zenoh => self.shared.zen.server(service, max_len),
        }
    }

    /// `max_len`: the largest request and reply expected at first (iceoryx2 grows beyond it).
    pub fn client(&self, service: &str, max_len: usize) -> Result<Box<dyn Client>> {
        match self.cfg.kind {
            TransportKind::Iceoryx2 => self.shared.iox.client(service, max_len),
            TransportKind::Zenoh => self.shared.zen.client(service, max_len),
        }
    }

    /// Removes what dead processes of this namespace left behind (iceoryx2: stale nodes and
    /// their shared memory, ports and publisher slots, and what a process killed while it made a
    /// service leaves: the locked config of that service, once a few seconds old, and shared
    /// memory still of size 0; and, of any namespace, the nodes whose process was killed while
    /// it made the node or one of its tags, which iceoryx2 never removes). The launcher calls
    /// it at start and after reaping a crashed child (reap first: a zombie still counts as
    /// alive). Returns how many of these were removed; always 0 on zenoh, where a dead peer's
    /// session simply closes.
    pub fn cleanup_dead(&self) -> Result<usize> {
        match self.cfg.kind {
            TransportKind::Iceoryx2 => iox::cleanup_dead(&self.cfg.namespace),
            TransportKind::Zenoh => Ok(0),
        }
    }
    /// What this namespace still holds on the machine (iceoryx2: nodes, alive or dead, and
    /// services), for tests and diagnostics; empty once every process of a run has ended and
    /// been cleaned up. Always empty on zenoh, which leaves nothing behind a closed session.
    pub fn leftovers(&self) -> Result<Vec<String>> {
        match self.cfg.kind {
            TransportKind::Iceoryx2 => iox::leftovers(&self.cfg.namespace),
            TransportKind::Zenoh => Ok(Vec::new()),
        }
    }
}
