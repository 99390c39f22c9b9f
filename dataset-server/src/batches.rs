//! Mixed-source batches: the sampler, the service the server process answers with, and the
//! learner's prefetching client.
//!
//! # Sampling
//!
//! A [`BatchRequest`] of B episodes gets, per source s with weight w_s (the request's `Fixed`
//! ratios, or the stored counts for `Proportional`), a quota of B w_s / W episodes: every
//! source gets the integer part, and the fractional parts are rounded by systematic sampling
//! (one uniform draw), so a source's count is its quota rounded down or up and is right on
//! average. Within a source, episodes are drawn without replacement (with replacement only if
//! the source holds fewer episodes than its count), then the batch is shuffled. The random
//! numbers are ChaCha8 with the request's `seed` as key and its `index` as stream: the same
//! (seed, index) over the same episodes gives the same batch, on any machine.
//!
//! # What the service reads
//!
//! The dataset is fixed while a learner trains, so the service reads it through a read-only
//! [`Dataset`] (memory-mapped, opened on the first request) and never touches the server's
//! `Store`. It serves only the first `durable` episodes, those the server has acknowledged, in
//! an order that does not depend on the order they arrived in (see [`Sampler::new`]), and when
//! the store has grown it reopens the dataset, at most once every [`REOPEN_EVERY`] (a reopen
//! scans every record).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender};
use offcomm_settings::topics;
use offcomm_transport::{Transport, TransportError};
use offcomm_wire::{
    peek_kind, Batch, BatchError, BatchRequest, Episode, Kind, Message, SourceWeights, WireError,
    MAX_FRAME_BYTES,
};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::store::{Dataset, StoreError};

/// Least time between two reopens of a growing dataset.
pub const REOPEN_EVERY: Duration = Duration::from_secs(1);
const WAIT: Duration = Duration::from_millis(100);

/// Why a batch request was refused. [`SampleError::reason`] is the key it is counted under.
#[derive(Debug, thiserror::Error)]
pub enum SampleError {
    #[error("batch size 0: ask for at least one episode")]
    ZeroBatch,
    #[error("batch size {got} is over the server's limit of {limit} (dataset.max_batch_size)")]
    TooManyEpisodes { got: u32, limit: u32 },
    #[error("a batch of {got} bytes would be over the frame limit of {limit}: ask for fewer episodes")]
    TooManyBytes { got: usize, limit: usize },
    #[error("unknown source `{name}`: the dataset holds {known:?}")]
    UnknownSource { name: String, known: Vec<String> },
    #[error("source `{name}` is listed twice in the weights")]
    ListedTwice { name: String },
    #[error("weight {weight} of source `{name}` is not a finite number >= 0")]
    BadWeight { name: String, weight: f64 },
    #[error("every source weight is zero: give at least one source a positive weight")]
    AllZero,
    #[error("the dataset holds no episodes yet")]
    Empty,
    // The wrapped errors below are part of the message, which travels to the learner as text,
    // and so are not also sources: a printed chain names each cause once.
    #[error("cannot read the dataset: {0}")]
    Store(StoreError),
    #[error("undecodable request: {0}")]
    Request(WireError),
}

impl From<StoreError> for SampleError {
    fn from(e: StoreError) -> Self {
        SampleError::Store(e)
    }
}

impl From<WireError> for SampleError {
    fn from(e: WireError) -> Self {
        SampleError::Request(e)
    }
}

impl SampleError {
    /// The short key under which the server counts the refusal.
    pub fn reason(&self) -> &'static str {
        match self {
            SampleError::ZeroBatch => "zero batch size",
            SampleError::TooManyEpisodes { .. } | SampleError::TooManyBytes { .. } => "batch too large",
            SampleError::UnknownSource { .. } => "unknown source",
            SampleError::ListedTwice { .. } | SampleError::BadWeight { .. } => "bad weight",
            SampleError::AllZero => "zero weights",
            SampleError::Empty => "empty dataset",
            SampleError::Store(_) => "unreadable dataset",
            SampleError::Request(_) => "bad request",
        }
    }

    /// The wire form sent back to the learner.
    pub fn to_wire(&self) -> BatchError {
        BatchError { reason: self.reason().to_string(), message: self.to_string() }
    }
}

/// Draws batches from the first `limit` episodes of a dataset.
pub struct Sampler {
    ds: Dataset,
    limit: usize,
    max_batch_size: u32,
    names: Vec<String>,
    /// Per source (sorted by name), its episodes below `limit`, sorted by episode index.
    pools: Vec<Vec<u32>>,
}

impl Sampler {
    /// Serves the first `limit` episodes of `ds` (all of them for `None`).
    pub fn new(ds: Dataset, limit: Option<usize>, max_batch_size: u32) -> Sampler {
        let limit = limit.map_or(ds.len(), |l| l.min(ds.len()));
        // Canonical orders, so that batches do not depend on the order in which the actors'
        // episodes happened to arrive: sources by name, a source's episodes by episode index.
        let mut names: Vec<String> = ds.sources().map(|s| s.name.to_string()).collect();
        names.sort();
        let pools = names.iter().map(|n| ds.in_episode_order(n, limit)).collect();
        Sampler { ds, limit, max_batch_size, names, pools }
    }

    /// Episodes served.
    pub fn len(&self) -> usize {
        self.limit
    }

    pub fn is_empty(&self) -> bool {
        self.limit == 0
    }

    pub fn dataset(&self) -> &Dataset {
        &self.ds
    }

    /// Source labels; a batch's `source[b]` indexes this list.
    pub fn sources(&self) -> &[String] {
        &self.names
    }

    /// The dataset indices of the episodes of the batch `req` asks for, in batch order.
    pub fn choose(&self, req: &BatchRequest) -> Result<Vec<usize>, SampleError> {
        let b = req.batch_size;
        if b == 0 {
            return Err(SampleError::ZeroBatch);
        }
        if b > self.max_batch_size {
            return Err(SampleError::TooManyEpisodes { got: b, limit: self.max_batch_size });
        }
        let weights = self.weights(&req.weights)?;
        let mut rng = ChaCha8Rng::seed_from_u64(req.seed);
        rng.set_stream(req.index);
        let counts = apportion(b as usize, &weights, rng.gen::<f64>());
        let mut chosen = Vec::with_capacity(b as usize);
        for (pool, &n) in self.pools.iter().zip(&counts) {
            if n <= pool.len() {
                let picks = rand::seq::index::sample(&mut rng, pool.len(), n);
                chosen.extend(picks.into_iter().map(|i| pool[i] as usize));
            } else {
                chosen.extend((0..n).map(|_| pool[rng.gen_range(0..pool.len())] as usize));
            }
        }
        chosen.shuffle(&mut rng);
        Ok(chosen)
    }

    /// The batch `req` asks for, padded to its longest episode.
    pub fn batch(&self, req: &BatchRequest) -> Result<Batch, SampleError> {
        let chosen = self.choose(req)?;
        let steps = chosen.iter().map(|&i| self.ds.meta(i).map_or(0, |m| m.steps)).max().unwrap_or(0);
        let bytes = batch_bytes(self.ds.spec(), chosen.len(), steps as usize);
        if bytes > MAX_FRAME_BYTES {
            return Err(SampleError::TooManyBytes { got: bytes, limit: MAX_FRAME_BYTES });
        }
        let episodes: Vec<(u16, Episode)> = chosen
            .iter()
            .map(|&i| {
                let source = self.source_of(i);
                Ok((source, self.ds.episode(i)?))
            })
            .collect::<Result<_, StoreError>>()?;
        let refs: Vec<(u16, &Episode)> = episodes.iter().map(|(s, e)| (*s, e)).collect();
        Ok(Batch::from_episodes(self.ds.spec(), self.names.clone(), &refs)?)
    }

    fn source_of(&self, index: usize) -> u16 {
        let name = self.ds.meta(index).map(|m| m.source).unwrap_or_default();
        self.names.iter().position(|n| n == name).unwrap_or(0) as u16
    }

    /// Per source (by name), its weight; checks the request's weights.
    fn weights(&self, w: &SourceWeights) -> Result<Vec<f64>, SampleError> {
        let mut out = vec![0.0; self.names.len()];
        match w {
            SourceWeights::Proportional => {
                for (o, pool) in out.iter_mut().zip(&self.pools) {
                    *o = pool.len() as f64;
                }
            }
            SourceWeights::Fixed(list) => {
                let mut seen = vec![false; self.names.len()];
                for (name, weight) in list {
                    let Some(i) = self.names.iter().position(|n| n == name) else {
                        return Err(SampleError::UnknownSource {
                            name: name.clone(),
                            known: self.names.clone(),
                        });
                    };
                    if std::mem::replace(&mut seen[i], true) {
                        return Err(SampleError::ListedTwice { name: name.clone() });
                    }
                    if !weight.is_finite() || *weight < 0.0 {
                        return Err(SampleError::BadWeight { name: name.clone(), weight: *weight });
                    }
                    if *weight > 0.0 && self.pools[i].is_empty() {
                        // Known to the dataset, but none of its episodes is durable yet.
                        return Err(SampleError::UnknownSource {
                            name: name.clone(),
                            known: self.names.clone(),
                        });
                    }
                    out[i] = *weight;
                }
            }
        }
        let total: f64 = out.iter().sum();
        if total <= 0.0 || !total.is_finite() {
            return Err(if self.is_empty() { SampleError::Empty } else { SampleError::AllZero });
        }
        Ok(out)
    }
}

/// Splits `b` into integer counts proportional to `weights` (not all zero): each gets its
/// quota's integer part, and the `r` left over go to `r` distinct sources picked by systematic
/// sampling on the fractional parts with offset `u` in [0, 1). Zero weights get zero.
pub fn apportion(b: usize, weights: &[f64], u: f64) -> Vec<usize> {
    let total: f64 = weights.iter().sum();
    let quotas: Vec<f64> = weights.iter().map(|w| b as f64 * w / total).collect();
    let mut counts: Vec<usize> = quotas.iter().map(|q| q.floor() as usize).collect();
    let left = b - counts.iter().sum::<usize>().min(b);
    let (mut acc, mut given) = (0.0, 0);
    for (c, q) in counts.iter_mut().zip(&quotas) {
        acc += q - q.floor();
        if given < left && u + (given as f64) < acc {
            *c += 1;
            given += 1;
        }
    }
    // Rounding can leave one short: give it to the source furthest below its quota.
    while given < left {
        let short = |k: usize| quotas[k] - counts[k] as f64;
        let best = (0..counts.len())
            .filter(|&i| weights[i] > 0.0)
            .max_by(|&i, &j| short(i).total_cmp(&short(j)))
            .expect("a positive weight");
        counts[best] += 1;
        given += 1;
    }
    counts
}

/// Bytes of the frame of a batch of `b` episodes padded to `t` steps.
fn batch_bytes(spec: &offcomm_wire::EnvSpec, b: usize, t: usize) -> usize {
    let n = spec.n_agents as usize;
    let rows =
        (t + 1) * (4 * (n * spec.obs_dim as usize + spec.state_dim as usize) + n * spec.n_actions as usize);
    let steps = t * (2 * n + 4 * n * n * spec.comm_dim as usize + 4 + 1 + 1);
    b.saturating_mul(rows + steps).saturating_add(64 << 10)
}

/// Batches served and refused; the server shows them in its status.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BatchStats {
    pub served: u64,
    pub refused: BTreeMap<String, u64>,
}

/// How many episodes of the dataset the service may serve.
#[derive(Debug, Clone)]
pub enum Served {
    /// Every episode present when the dataset was opened; it is never reopened (a finished
    /// dataset, benchmarks, tests).
    All,
    /// The first `n` episodes, `n` set by the server after every sync; the dataset is reopened
    /// when `n` has grown past what it holds (at most once every [`REOPEN_EVERY`]).
    Durable(Arc<AtomicU64>),
}

/// Answers batch requests from the dataset in one folder (a store or a mixture).
pub struct BatchService {
    dir: PathBuf,
    max_batch_size: u32,
    served: Served,
    sampler: Option<(Sampler, Instant)>,
    stats: Arc<Mutex<BatchStats>>,
}

impl BatchService {
    pub fn new(dir: &Path, max_batch_size: u32, served: Served) -> BatchService {
        BatchService { dir: dir.to_path_buf(), max_batch_size, served, sampler: None, stats: Arc::default() }
    }

    /// The counters, shared with whoever reports them.
    pub fn stats(&self) -> Arc<Mutex<BatchStats>> {
        self.stats.clone()
    }

    /// The reply to one request frame: a `Batch` frame, or a `BatchError` frame (counted).
    pub fn answer(&mut self, request: &[u8]) -> Vec<u8> {
        match self.try_answer(request) {
            Ok(batch) => {
                self.stats.lock().unwrap().served += 1;
                batch.encode()
            }
            Err(e) => {
                eprintln!("dataset server: refused a batch request: {e}");
                *self.stats.lock().unwrap().refused.entry(e.reason().to_string()).or_default() += 1;
                e.to_wire().encode()
            }
        }
    }

    fn try_answer(&mut self, request: &[u8]) -> Result<Batch, SampleError> {
        let req = BatchRequest::decode(request)?;
        self.sampler()?.batch(&req)
    }

    /// The sampler, opened or reopened as [`Served`] says.
    fn sampler(&mut self) -> Result<&Sampler, SampleError> {
        let durable = match &self.served {
            Served::All => None,
            Served::Durable(n) => Some(n.load(Ordering::Acquire) as usize),
        };
        let stale = match (&self.sampler, durable) {
            (None, _) => true,
            (Some((s, at)), Some(n)) => s.len() < n && at.elapsed() >= REOPEN_EVERY,
            (Some(_), None) => false,
        };
        if stale {
            if durable == Some(0) {
                return Err(SampleError::Empty);
            }
            let ds = match Dataset::open(&self.dir) {
                Ok(ds) => ds,
                Err(StoreError::NotAStore { .. }) => return Err(SampleError::Empty),
                Err(e) => return Err(e.into()),
            };
            self.sampler = Some((Sampler::new(ds, durable, self.max_batch_size), Instant::now()));
        }
        Ok(&self.sampler.as_ref().expect("opened above").0)
    }
}

/// Answers batch requests on [`topics::BATCHES`] with `service` until `stop` is set
/// ([`serve_requests`]: a port not open yet is tried again, a failed answer is logged).
pub fn serve_batches(transport: &Transport, service: &mut BatchService, stop: &AtomicBool) {
    serve_requests(transport, topics::BATCHES, topics::BATCH_MAX_LEN, "batch", stop, &mut |req| {
        service.answer(req)
    });
}

/// Answers requests on `topic` with `answer` until `stop`. Its own failures never end it: a
/// server port that cannot be opened (say, the port of a server killed a moment ago is not
/// cleaned up yet) is tried again, and a request that cannot be answered is logged and the
/// next one served, so that the service is never gone while the process stores on.
pub(crate) fn serve_requests(
    transport: &Transport,
    topic: &str,
    max_len: usize,
    what: &str,
    stop: &AtomicBool,
    answer: &mut dyn FnMut(&[u8]) -> Vec<u8>,
) {
    let mut failed_opens = 0u32;
    while !stop.load(Ordering::SeqCst) {
        let mut server = match transport.server(topic, max_len) {
            Ok(server) => server,
            Err(e) => {
                failed_opens += 1;
                // the first failure and then every 50th (about 5 s apart), not a line per try
                if failed_opens % 50 == 1 {
                    eprintln!("dataset server: {what} service: cannot open it yet ({e}); trying again");
                }
                std::thread::sleep(WAIT);
                continue;
            }
        };
        if failed_opens > 0 {
            eprintln!("dataset server: {what} service: open after {failed_opens} failed tries");
        }
        while !stop.load(Ordering::SeqCst) {
            if let Err(e) = server.serve(WAIT, answer) {
                eprintln!("dataset server: {what} service: {e}");
                std::thread::sleep(WAIT);
            }
        }
    }
}

/// Why the client has no batch for the learner.
#[derive(Debug, thiserror::Error)]
pub enum BatchClientError {
    #[error("the dataset server refused the batch request ({}): {}", .0.reason, .0.message)]
    Refused(BatchError),
    // As in `SampleError`, a wrapped error is in the message and not also a source.
    #[error("batch request failed: {0}")]
    Transport(TransportError),
    #[error("bad reply to a batch request: {0}")]
    Reply(WireError),
    #[error("the batch client stopped after an earlier error")]
    Stopped,
}

impl From<TransportError> for BatchClientError {
    fn from(e: TransportError) -> Self {
        BatchClientError::Transport(e)
    }
}

impl From<WireError> for BatchClientError {
    fn from(e: WireError) -> Self {
        BatchClientError::Reply(e)
    }
}

/// What the learner asks for; the same for every batch but `index`.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchClientOptions {
    pub batch_size: u32,
    pub weights: SourceWeights,
    pub seed: u64,
    /// Index of the first batch; the next ones follow it (resume a run at its step count).
    pub first_index: u64,
    /// Batches that may wait for the learner (at least 1): the channel's bound, and so the
    /// backpressure. One more request may be in flight.
    pub prefetch: usize,
    /// How long one request may take, a server restart included.
    pub timeout: Duration,
}

/// The learner's side: a background thread that keeps up to `prefetch` batches ready, asking
/// for batch `first_index`, then the next, and so on. When the learner stops taking batches the
/// channel fills and the thread blocks: nothing is buffered beyond the bound.
pub struct BatchClient {
    rx: Option<Receiver<Result<Batch, BatchClientError>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl BatchClient {
    pub fn start(transport: &Transport, opts: BatchClientOptions) -> BatchClient {
        let prefetch = opts.prefetch.max(1);
        let (tx, rx) = crossbeam_channel::bounded(prefetch);
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (transport, stop) = (transport.clone(), stop.clone());
            std::thread::Builder::new()
                .name("batch-prefetch".into())
                .spawn(move || prefetch_loop(&transport, &opts, &tx, &stop))
                .expect("spawning the batch prefetch thread")
        };
        BatchClient { rx: Some(rx), stop, thread: Some(thread) }
    }

    /// The next batch, in index order; blocks only when none is ready yet. After an error
    /// every later call answers [`BatchClientError::Stopped`].
    pub fn next_batch(&mut self) -> Result<Batch, BatchClientError> {
        let rx = self.rx.as_ref().ok_or(BatchClientError::Stopped)?;
        rx.recv().unwrap_or(Err(BatchClientError::Stopped))
    }

    /// Batches ready now.
    pub fn ready(&self) -> usize {
        self.rx.as_ref().map_or(0, |r| r.len())
    }
}

impl Drop for BatchClient {
    /// Stops the thread and joins it (after its request in flight, at most `timeout`).
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.rx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn prefetch_loop(
    transport: &Transport,
    opts: &BatchClientOptions,
    tx: &Sender<Result<Batch, BatchClientError>>,
    stop: &AtomicBool,
) {
    let mut client = match transport.client(topics::BATCHES, topics::BATCH_MAX_LEN) {
        Ok(c) => c,
        Err(e) => {
            let _ = tx.send(Err(e.into()));
            return;
        }
    };
    let mut index = opts.first_index;
    while !stop.load(Ordering::SeqCst) {
        let req = BatchRequest {
            batch_size: opts.batch_size,
            weights: opts.weights.clone(),
            seed: opts.seed,
            index,
        };
        let item =
            client.request(&req.encode(), opts.timeout).map_err(Into::into).and_then(|r| decode_reply(&r));
        let failed = item.is_err();
        // Blocks while `prefetch` batches wait: the backpressure. Fails once the client is gone.
        if tx.send(item).is_err() || failed {
            return;
        }
        index += 1;
    }
}

/// A `Batch` or `BatchError` frame.
pub fn decode_reply(reply: &[u8]) -> Result<Batch, BatchClientError> {
    match peek_kind(reply)? {
        Kind::BatchError => Err(BatchClientError::Refused(BatchError::decode(reply)?)),
        _ => Ok(Batch::decode(reply)?),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain(e: impl std::error::Error + Send + Sync + 'static) -> String {
        format!("{:#}", anyhow::Error::from(e))
    }

    #[test]
    fn a_wrapped_cause_is_printed_once_in_a_chain() {
        let bad = || WireError::TooLarge { got: 9, limit: 8 };
        for printed in [chain(SampleError::from(bad())), chain(BatchClientError::from(bad()))] {
            assert_eq!(printed.matches("over the limit of 8").count(), 1, "{printed}");
        }
    }
}
