//! The dataset server process: receives episodes, validates them, stores them durably and
//! acknowledges each one only once it is on disk (group commit: one sync for every episode that
//! arrived together, and one [`Acks`] frame per actor for them), answers status requests, and
//! stops on a `Stop` or SIGTERM.
//!
//! One thread owns the store and the episode and ack endpoints; a second answers status
//! requests from a snapshot that the first refreshes after every commit; a third answers batch
//! requests from a read-only view of the durable episodes (`batches.rs`). Bad bytes and bad
//! requests are counted under a reason (episodes are acknowledged as rejected where the sender
//! is known); they never stop the server.

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result};
use offcomm_settings::{topics, Config};
use offcomm_transport::{Publisher, Transport};
use offcomm_wire::{
    Ack, AckStatus, Acks, Control, EnvSpec, Episode, Message, ServerStatus, SourceCount, WireError,
};

use crate::batches::{serve_batches, serve_requests, BatchService, BatchStats, Served};
use crate::store::{Appended, Dataset, Store, StoreOptions};

/// Most episodes that share one sync.
const GROUP: usize = 256;
const WAIT: Duration = Duration::from_millis(100);

/// What a server run did.
#[derive(Debug, Clone)]
pub struct ServerSummary {
    pub status: ServerStatus,
}

impl std::fmt::Display for ServerSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = &self.status;
        let rejected: u64 = s.rejected.iter().map(|(_, n)| n).sum();
        write!(f, "{} episodes stored, {} duplicates dropped, {rejected} rejected", s.episodes, s.duplicates)
    }
}

/// The short reason under which a refused episode is counted.
pub fn reason(e: &WireError) -> &'static str {
    match e {
        WireError::Truncated { .. } => "truncated",
        WireError::BadMagic { .. } | WireError::WrongKind { .. } => "not an episode",
        WireError::Version { .. } => "wire version",
        WireError::TooLarge { .. } => "oversized",
        WireError::Header(_) => "bad header",
        WireError::Shape { .. } | WireError::Trailing { .. } => "bad shape",
        WireError::NonFinite { .. } => "non-finite value",
        WireError::OutOfRange { .. } => "out of range",
    }
}

/// The server's running state; one thread owns it.
struct State {
    store: Store,
    spec: EnvSpec,
    sources: Vec<String>,
    target: u64,
    max_bytes: usize,
    duplicates: u64,
    rejected: BTreeMap<String, u64>,
    /// Acks waiting for the next sync.
    pending: Vec<Ack>,
    /// Counts changed without a commit (a refused frame): the status snapshot is behind.
    status_behind: bool,
}

impl State {
    /// Validates and appends one frame; queues its ack.
    fn ingest(&mut self, frame: &[u8]) {
        if frame.len() > self.max_bytes {
            self.reject(
                None,
                "oversized",
                format!("{} bytes over the limit of {}", frame.len(), self.max_bytes),
            );
            return;
        }
        let meta = match Episode::check_frame(frame) {
            Ok(m) => m,
            Err(e) => {
                self.reject(None, reason(&e), e.to_string());
                return;
            }
        };
        let who = Some((meta.actor_id, meta.seq));
        if meta.spec != self.spec {
            let why = format!("environment spec {:?} differs from the dataset's {:?}", meta.spec, self.spec);
            self.reject(who, "spec mismatch", why);
            return;
        }
        if !self.sources.contains(&meta.source) {
            let why = format!("source `{}` is not one of {:?}", meta.source, self.sources);
            self.reject(who, "unknown source", why);
            return;
        }
        let status = if self.store.contains(meta.actor_id, meta.seq) {
            self.duplicates += 1;
            AckStatus::Duplicate
        } else if self.store.len() as u64 >= self.target {
            AckStatus::Full
        } else {
            match self.store.append(frame, &meta) {
                Ok(Appended::Stored) => AckStatus::Stored,
                Ok(Appended::Duplicate) => {
                    self.duplicates += 1;
                    AckStatus::Duplicate
                }
                Err(e) => {
                    // Not stored, not acknowledged: the actor resends it.
                    eprintln!(
                        "dataset server: cannot store episode {} of actor {}: {e}",
                        meta.seq, meta.actor_id
                    );
                    return;
                }
            }
        };
        self.pending.push(Ack { actor_id: meta.actor_id, seq: meta.seq, status });
    }

    fn reject(&mut self, who: Option<(u32, u64)>, key: &str, why: String) {
        *self.rejected.entry(key.to_string()).or_default() += 1;
        self.status_behind = true;
        match who {
            Some((actor_id, seq)) => {
                eprintln!("dataset server: rejected episode {seq} of actor {actor_id}: {why}");
                self.pending.push(Ack {
                    actor_id,
                    seq,
                    status: AckStatus::Rejected(format!("{key}: {why}")),
                });
            }
            None => eprintln!("dataset server: rejected a frame: {why}"),
        }
    }

    fn status(&self) -> ServerStatus {
        ServerStatus {
            episodes: self.store.len() as u64,
            target: self.target,
            sources: self
                .store
                .sources()
                .map(|s| SourceCount {
                    mean_return: s.mean_return(),
                    source: s.name.to_string(),
                    episodes: s.episodes,
                })
                .collect(),
            duplicates: self.duplicates,
            rejected: self.rejected.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            // filled in from the batch thread's counters when a status is answered
            batches: 0,
            batch_errors: Vec::new(),
        }
    }
}

/// Runs the dataset server of `cfg` until a `Stop` on the control topic or `stop` (SIGTERM).
/// A mixture (a folder holding `mixture.json`) is read-only: the server then only serves
/// batches and status from it, and stores nothing.
pub fn run_server(cfg: &Config, stop: &AtomicBool) -> Result<ServerSummary> {
    let spec = cfg.env.build()?.spec();
    let dir = &cfg.dataset.dir;
    if dir.join(crate::store::MIXTURE).exists() {
        return serve_only(cfg, &spec, stop);
    }
    let (store, recovery) = Store::open(
        dir,
        StoreOptions {
            spec: spec.clone(),
            segment_bytes: cfg.dataset.segment_bytes,
            manifest_interval: Duration::from_secs(1),
        },
    )
    .with_context(|| format!("opening the dataset in {}", dir.display()))?;
    if !recovery.is_clean() {
        eprintln!("dataset server: recovered {}: {recovery}", dir.display());
    }
    let mut state = State {
        store,
        spec,
        sources: cfg.collect.sources.clone(),
        target: cfg.collect.episodes,
        max_bytes: cfg.dataset.max_episode_bytes,
        duplicates: 0,
        rejected: BTreeMap::new(),
        pending: Vec::new(),
        status_behind: false,
    };

    let transport = Transport::new(cfg.transport.clone());
    let in_flight = cfg.actors.in_flight;
    let mut episodes = transport.subscriber(topics::EPISODES, topics::episode_opts(in_flight))?;
    let mut control = transport.subscriber(topics::CONTROL, topics::control_opts())?;
    let mut acks: HashMap<u32, Box<dyn Publisher>> = HashMap::new();

    let snapshot = Arc::new(Mutex::new(state.status()));
    let durable = Arc::new(AtomicU64::new(state.store.durable_count() as u64));
    let services = Services::start(&transport, cfg, snapshot.clone(), Served::Durable(durable.clone()))?;

    let result = (|| -> Result<()> {
        loop {
            let mut timeout = WAIT;
            while state.pending.len() < GROUP && episodes.recv(timeout, &mut |frame| state.ingest(frame))? {
                timeout = Duration::ZERO;
            }
            if !state.pending.is_empty() {
                state.store.sync().context("syncing the dataset")?;
                // Durable now: the status (and the batch service) may count them before the
                // actors hear of it, never after.
                durable.store(state.store.durable_count() as u64, Ordering::Release);
                *snapshot.lock().unwrap() = state.status();
                state.status_behind = false;
                // One frame per actor for the whole commit.
                state.pending.sort_by_key(|a| (a.actor_id, a.seq));
                for group in state.pending.chunk_by(|a, b| a.actor_id == b.actor_id) {
                    let actor_id = group[0].actor_id;
                    let publisher = match acks.entry(actor_id) {
                        std::collections::hash_map::Entry::Occupied(o) => o.into_mut(),
                        std::collections::hash_map::Entry::Vacant(v) => v.insert(
                            transport.publisher(&topics::acks(actor_id), topics::ack_opts(in_flight))?,
                        ),
                    };
                    publisher.send(&Acks::new(actor_id, group).encode())?;
                }
                state.pending.clear();
            } else if state.status_behind {
                *snapshot.lock().unwrap() = state.status();
                state.status_behind = false;
            }
            if topics::stop_requested(control.as_mut())? || stop.load(Ordering::Relaxed) {
                return Ok(());
            }
        }
    })();
    let mut status = state.status();
    // Syncs what is appended and writes the manifest, so `dataset info` need not scan.
    let closed = state.store.close().context("closing the dataset on the way out");
    let served = services.finish();
    result?;
    closed?;
    add_batch_stats(&mut status, &served?);
    Ok(ServerSummary { status })
}

/// The threads that answer requests beside the main loop: status (from a snapshot the main
/// loop refreshes) and batches.
struct Services {
    done: Arc<AtomicBool>,
    status: std::thread::JoinHandle<()>,
    batches: std::thread::JoinHandle<()>,
    stats: Arc<Mutex<BatchStats>>,
}

impl Services {
    fn start(
        transport: &Transport,
        cfg: &Config,
        snapshot: Arc<Mutex<ServerStatus>>,
        served: Served,
    ) -> Result<Services> {
        let done = Arc::new(AtomicBool::new(false));
        let mut batches = BatchService::new(&cfg.dataset.dir, cfg.dataset.max_batch_size, served);
        let stats = batches.stats();
        let status = {
            let (done, transport, stats) = (done.clone(), transport.clone(), stats.clone());
            std::thread::Builder::new()
                .name("status".into())
                .spawn(move || serve_status(&transport, &snapshot, &stats, &done))?
        };
        let batches = {
            let (done, transport) = (done.clone(), transport.clone());
            std::thread::Builder::new()
                .name("batches".into())
                .spawn(move || serve_batches(&transport, &mut batches, &done))?
        };
        Ok(Services { done, status, batches, stats })
    }

    /// Stops and joins both threads; returns what the batch service served.
    fn finish(self) -> Result<BatchStats> {
        self.done.store(true, Ordering::SeqCst);
        let (status, batches) = (self.status.join(), self.batches.join());
        if batches.is_err() {
            anyhow::bail!("the batch thread panicked");
        }
        if status.is_err() {
            anyhow::bail!("the status thread panicked");
        }
        let stats = self.stats.lock().unwrap().clone();
        Ok(stats)
    }
}

/// Serves batches and status from a read-only dataset (a mixture) until `Stop` or `stop`.
fn serve_only(cfg: &Config, spec: &EnvSpec, stop: &AtomicBool) -> Result<ServerSummary> {
    let dir = &cfg.dataset.dir;
    let ds = Dataset::open(dir).with_context(|| format!("opening the dataset in {}", dir.display()))?;
    if ds.spec() != spec {
        anyhow::bail!(
            "the dataset in {} holds episodes of {:?}, the config's environment is {:?}",
            dir.display(),
            ds.spec(),
            spec
        );
    }
    let status = ServerStatus {
        episodes: ds.len() as u64,
        target: ds.len() as u64,
        sources: ds
            .sources()
            .map(|s| SourceCount {
                mean_return: s.mean_return(),
                source: s.name.to_string(),
                episodes: s.episodes,
            })
            .collect(),
        duplicates: 0,
        rejected: Vec::new(),
        batches: 0,
        batch_errors: Vec::new(),
    };
    drop(ds);
    eprintln!("dataset server: {} is read-only (a mixture): serving batches only", dir.display());
    let transport = Transport::new(cfg.transport.clone());
    let mut control = transport.subscriber(topics::CONTROL, topics::control_opts())?;
    let snapshot = Arc::new(Mutex::new(status));
    let services = Services::start(&transport, cfg, snapshot.clone(), Served::All)?;
    let result = (|| -> Result<()> {
        loop {
            let mut stop_msg = false;
            control.recv(WAIT, &mut |b| stop_msg |= Control::decode(b) == Ok(Control::Stop))?;
            if stop_msg || stop.load(Ordering::Relaxed) {
                return Ok(());
            }
        }
    })();
    let served = services.finish();
    result?;
    let mut status = snapshot.lock().unwrap().clone();
    add_batch_stats(&mut status, &served?);
    Ok(ServerSummary { status })
}

fn add_batch_stats(status: &mut ServerStatus, stats: &BatchStats) {
    status.batches = stats.served;
    status.batch_errors = stats.refused.iter().map(|(k, v)| (k.clone(), *v)).collect();
}

fn serve_status(
    transport: &Transport,
    snapshot: &Mutex<ServerStatus>,
    batch_stats: &Mutex<BatchStats>,
    done: &AtomicBool,
) {
    serve_requests(transport, topics::STATUS, 1 << 20, "status", done, &mut |_req| {
        let mut status = snapshot.lock().unwrap().clone();
        add_batch_stats(&mut status, &batch_stats.lock().unwrap());
        status.encode()
    });
}
