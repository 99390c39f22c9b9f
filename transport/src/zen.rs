//! zenoh: TCP between machines, peer mode, explicit endpoints, no multicast scouting.
//!
//! One session per [`crate::Transport`] (shared by its clones and every endpoint opened from
//! them), opened on first use with `.wait()` (never call it from inside a current-thread tokio
//! runtime). Key expressions are `<namespace>/<topic>` and `<namespace>/<service>`; a topic and
//! a service must not share a name.
//!
//! Delivery:
//! - every publisher uses `CongestionControl::Block` (the default, `Drop`, silently loses large
//!   messages under load) and the default reliability (reliable; TCP).
//! - `Queue { depth }`: the subscriber's channel holds `depth` frames per publisher
//!   (`depth * 64`). When it is full zenoh's receive task blocks, TCP backs up and the
//!   publishers block: nothing is lost. zenoh closes a link whose blocking send waits longer
//!   than `wait_before_close`, so that is raised from 5 s to 60 s (a dataset server may stall
//!   on its disk that long).
//! - `Latest`: the subscriber keeps one slot, overwritten by each newer frame. A late joiner
//!   gets the last frame because every `Latest` publisher also declares a queryable on its key
//!   that answers with its last frame, and the subscriber asks (`get`) whenever a publisher
//!   becomes reachable (a querier's matching listener: once at open if one already is, again
//!   when the link to a peer comes up later). Each frame carries `(publisher id, sequence)` as
//!   attachment; the slot refuses a frame not newer than one already seen from the same
//!   publisher, so an answer can never undo a newer live frame.
//!
//! Request-reply: the server declares a queryable (a bounded channel); `serve` waits on it with
//! the timeout and replies on the query's key. The client waits (condition variable fed by a
//! querier's matching listener) until a server is reachable, then issues `get` with the
//! payload, the remaining timeout, no consolidation (a reply is handed over as soon as it
//! arrives) and `Block` (replies travel with the query's QoS). A `get` that closes without a
//! reply (the server went away meanwhile) is sent again after a short back-off until the
//! deadline.
//!
//! Waits: every wait is a channel or condition-variable wait with a deadline.
//!
//! Copies: a frame is written by `fill` into a fresh `Vec` that becomes the `ZBytes` without
//! another copy; zenoh copies it into its TCP batches (at most 64 KiB each). A received frame
//! that fits one batch is handed over borrowed; a larger one arrives as one slice per fragment
//! (22 for 1 MiB) and is put together in a buffer the subscriber reuses (`to_bytes()` would
//! allocate a fresh one per frame).
//!
//! A full `Queue` subscriber stalls everything its session receives from that peer (zenoh's
//! receive task waits for room), not only its own topic.
//!
//! Declarations: the endpoints of one session are declared one at a time. zenoh 1.10 gives a
//! key expression declared a second time the id of the first declaration even while that one
//! has not yet reached the session's router, and the router drops what arrives under an id it
//! does not know ("Route data with unknown scope"): two publishers of one topic opened at once
//! by two threads lost every frame of one of them, about one run in fifty on a loaded machine.

use std::collections::HashMap;
use std::hash::{BuildHasher, Hasher};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use zenoh::bytes::ZBytes;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::matching::MatchingListener;
use zenoh::pubsub::Subscriber as ZSubscriber;
use zenoh::qos::CongestionControl;
use zenoh::query::{ConsolidationMode, Querier, QueryTarget, Queryable};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::{Delivery, Result, TopicOpts, TransportConfig, TransportError, TransportKind};

const KIND: TransportKind = TransportKind::Zenoh;
/// `Queue` subscribers buffer `depth` frames for each of this many publishers.
const QUEUE_PUBLISHERS: usize = 64;
/// Requests a server may have waiting.
const SERVER_QUEUE: usize = 64;
/// How long a late `Latest` subscriber waits for the publishers' answers to its `get`.
const LATE_JOIN_QUERY_TIMEOUT: Duration = Duration::from_secs(10);
/// Longest pause between two tries of a request that found no server.
const MAX_RETRY_PAUSE: Duration = Duration::from_millis(50);

fn open_err(topic: &str, why: impl std::fmt::Display) -> TransportError {
    TransportError::Open { kind: KIND, topic: topic.to_owned(), why: why.to_string() }
}

fn send_err(topic: &str, why: impl std::fmt::Display) -> TransportError {
    TransportError::Send { kind: KIND, topic: topic.to_owned(), why: why.to_string() }
}

fn recv_err(topic: &str, why: impl std::fmt::Display) -> TransportError {
    TransportError::Receive { kind: KIND, topic: topic.to_owned(), why: why.to_string() }
}

/// The zenoh side of one [`crate::Transport`] and its clones: one session, opened on first use.
pub(crate) struct Zen {
    cfg: TransportConfig,
    /// Also held while an endpoint declares itself (see "Declarations" above).
    session: Mutex<Option<Session>>,
}

impl Zen {
    pub(crate) fn new(cfg: &TransportConfig) -> Zen {
        Zen { cfg: cfg.clone(), session: Mutex::new(None) }
    }

    fn config(&self, what: &str) -> Result<zenoh::Config> {
        let json = |v: &Vec<String>| serde_json::to_string(v).expect("strings serialize");
        let settings = [
            ("mode", "\"peer\"".to_owned()),
            ("scouting/multicast/enabled", "false".to_owned()),
            ("listen/endpoints", json(&self.cfg.listen)),
            ("connect/endpoints", json(&self.cfg.connect)),
            // a peer that starts later is found within 0.1 s .. 1 s, not 1 s .. 4 s
            (
                "connect/retry",
                "{ period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 }".to_owned(),
            ),
            ("transport/link/tx/queue/congestion_control/block/wait_before_close", "60000000".to_owned()),
        ];
        let mut config = zenoh::Config::default();
        for (key, value) in settings {
            config
                .insert_json5(key, &value)
                .map_err(|e| open_err(what, format!("zenoh config `{key}` = {value}: {e}")))?;
        }
        Ok(config)
    }

    /// The session (opened on first use) and the lock on it, to hold until the endpoint being
    /// opened is declared.
    fn declaring(&self, what: &str) -> Result<(Session, MutexGuard<'_, Option<Session>>)> {
        let mut guard = self.session.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(s) = guard.as_ref() {
            return Ok((s.clone(), guard));
        }
        let opened = zenoh::open(self.config(what)?)
            .wait()
            .map_err(|e| open_err(what, format!("opening the zenoh session: {e}")))?;
        *guard = Some(opened.clone());
        Ok((opened, guard))
    }

    fn key(&self, what: &str) -> String {
        format!("{}/{what}", self.cfg.namespace)
    }

    pub(crate) fn publisher(&self, topic: &str, opts: TopicOpts) -> Result<Box<dyn crate::Publisher>> {
        let (session, _declaring) = self.declaring(topic)?;
        let key = self.key(topic);
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| open_err(topic, e))?;
        let latest = match opts.delivery {
            Delivery::Queue { .. } => None,
            Delivery::Latest => {
                let last: Arc<Mutex<Option<Stamped>>> = Arc::default();
                let answer = Arc::clone(&last);
                let queryable = session
                    .declare_queryable(key.clone())
                    .callback(move |query| {
                        let last = answer.lock().unwrap_or_else(|e| e.into_inner()).clone();
                        if let Some((payload, stamp)) = last {
                            let _ = query.reply(query.key_expr().clone(), payload).attachment(stamp).wait();
                        }
                    })
                    .wait()
                    .map_err(|e| open_err(topic, e))?;
                Some(LastFrame { id: random_id(), seq: 0, last, _queryable: queryable })
            }
        };
        Ok(Box::new(ZenPublisher { topic: topic.to_owned(), publisher, latest, _session: session }))
    }

    pub(crate) fn subscriber(&self, topic: &str, opts: TopicOpts) -> Result<Box<dyn crate::Subscriber>> {
        let (session, _declaring) = self.declaring(topic)?;
        let key = self.key(topic);
        match opts.delivery {
            Delivery::Queue { depth } => {
                let subscriber = session
                    .declare_subscriber(key)
                    .with(FifoChannel::new(depth.max(1).saturating_mul(QUEUE_PUBLISHERS)))
                    .wait()
                    .map_err(|e| open_err(topic, e))?;
                Ok(Box::new(QueueSubscriber {
                    topic: topic.to_owned(),
                    scratch: Vec::new(),
                    subscriber,
                    _session: session,
                }))
            }
            Delivery::Latest => {
                let slot = Arc::new(Slot::default());
                let live = Arc::clone(&slot);
                let subscriber = session
                    .declare_subscriber(key.clone())
                    .callback(move |sample: Sample| live.offer(sample.payload(), sample.attachment()))
                    .wait()
                    .map_err(|e| open_err(topic, e))?;
                // ask the publishers for their last frame whenever one becomes reachable (the
                // link to a peer may come up after this subscriber opened)
                let querier = Arc::new(
                    session
                        .declare_querier(key)
                        .target(QueryTarget::All)
                        .consolidation(ConsolidationMode::None)
                        .congestion_control(CongestionControl::Block)
                        .timeout(LATE_JOIN_QUERY_TIMEOUT)
                        .wait()
                        .map_err(|e| open_err(topic, e))?,
                );
                let (weak, late) = (Arc::downgrade(&querier), Arc::clone(&slot));
                let listener = querier
                    .matching_listener()
                    .callback(move |status| {
                        let (Some(querier), true) = (weak.upgrade(), status.matching()) else { return };
                        let late = Arc::clone(&late);
                        let _ = querier
                            .get()
                            .callback(move |reply| {
                                if let Ok(sample) = reply.result() {
                                    late.offer(sample.payload(), sample.attachment());
                                }
                            })
                            .wait();
                    })
                    .wait()
                    .map_err(|e| open_err(topic, e))?;
                Ok(Box::new(LatestSubscriber {
                    slot,
                    scratch: Vec::new(),
                    _listener: listener,
                    _querier: querier,
                    _subscriber: subscriber,
                    _session: session,
                }))
            }
        }
    }

    pub(crate) fn server(&self, service: &str, _max_len: usize) -> Result<Box<dyn crate::Server>> {
        let (session, _declaring) = self.declaring(service)?;
        let queryable = session
            .declare_queryable(self.key(service))
            .with(FifoChannel::new(SERVER_QUEUE))
            .wait()
            .map_err(|e| open_err(service, e))?;
        Ok(Box::new(ZenServer { service: service.to_owned(), queryable, _session: session }))
    }

    pub(crate) fn client(&self, service: &str, _max_len: usize) -> Result<Box<dyn crate::Client>> {
        let (session, _declaring) = self.declaring(service)?;
        let key = self.key(service);
        // only to learn whether a server is reachable; requests go through `Session::get`,
        // which takes a timeout per request
        let querier = session.declare_querier(key.clone()).wait().map_err(|e| open_err(service, e))?;
        let servers = Arc::new(Servers::default());
        let seen = Arc::clone(&servers);
        let listener = querier
            .matching_listener()
            .callback(move |status| seen.set(status.matching()))
            .wait()
            .map_err(|e| open_err(service, e))?;
        Ok(Box::new(ZenClient {
            service: service.to_owned(),
            key,
            servers,
            _listener: listener,
            _querier: querier,
            session,
        }))
    }
}

/// An id for a publisher's frames, unique enough among the publishers of one topic.
fn random_id() -> u64 {
    std::collections::hash_map::RandomState::new().build_hasher().finish()
}

fn stamp(id: u64, seq: u64) -> Vec<u8> {
    let mut out = Vec::with_capacity(16);
    out.extend_from_slice(&id.to_le_bytes());
    out.extend_from_slice(&seq.to_le_bytes());
    out
}

fn parse_stamp(attachment: Option<&ZBytes>) -> Option<(u64, u64)> {
    let bytes = attachment?.to_bytes();
    let id = u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?);
    let seq = u64::from_le_bytes(bytes.get(8..16)?.try_into().ok()?);
    Some((id, seq))
}

struct ZenPublisher {
    topic: String,
    publisher: zenoh::pubsub::Publisher<'static>,
    latest: Option<LastFrame>,
    _session: Session,
}

/// A frame and its `(publisher id, sequence)` attachment.
type Stamped = (ZBytes, Vec<u8>);

/// What a `Latest` publisher keeps to answer late joiners.
struct LastFrame {
    id: u64,
    seq: u64,
    last: Arc<Mutex<Option<Stamped>>>,
    _queryable: Queryable<()>,
}

impl crate::Publisher for ZenPublisher {
    fn send_with(&mut self, len: usize, fill: &mut dyn FnMut(&mut [u8])) -> Result<()> {
        let mut frame = vec![0u8; len];
        fill(&mut frame);
        let payload = ZBytes::from(frame);
        let put = match self.latest.as_mut() {
            None => self.publisher.put(payload).wait(),
            Some(l) => {
                l.seq += 1;
                let stamp = stamp(l.id, l.seq);
                *l.last.lock().unwrap_or_else(|e| e.into_inner()) = Some((payload.clone(), stamp.clone()));
                self.publisher.put(payload).attachment(stamp).wait()
            }
        };
        put.map_err(|e| send_err(&self.topic, e))
    }

    fn wait_for_subscriber(&mut self, timeout: Duration) -> Result<bool> {
        let deadline = Instant::now() + timeout;
        let listener = self.publisher.matching_listener().wait().map_err(|e| send_err(&self.topic, e))?;
        let status = self.publisher.matching_status().wait().map_err(|e| send_err(&self.topic, e))?;
        if status.matching() {
            return Ok(true);
        }
        loop {
            match listener.recv_deadline(deadline) {
                Ok(Some(status)) if status.matching() => return Ok(true),
                Ok(Some(_)) => {}
                Ok(None) => return Ok(false),
                Err(e) => return Err(send_err(&self.topic, e)),
            }
        }
    }
}

/// Hands `f` the frame as one slice: borrowed when zenoh holds it in one piece (up to about
/// one 64 KiB batch), else copied into `scratch` (zenoh fragments larger messages and keeps
/// the fragments apart; reusing `scratch` spares an allocation per frame).
fn with_contiguous(payload: &ZBytes, scratch: &mut Vec<u8>, f: &mut dyn FnMut(&[u8])) {
    let mut slices = payload.slices();
    match (slices.next(), slices.next()) {
        (None, _) => f(&[]),
        (Some(only), None) => f(only),
        _ => {
            scratch.clear();
            scratch.reserve(payload.len());
            payload.slices().for_each(|s| scratch.extend_from_slice(s));
            f(scratch);
        }
    }
}

struct QueueSubscriber {
    topic: String,
    /// Where a fragmented frame is put together.
    scratch: Vec<u8>,
    subscriber: ZSubscriber<FifoChannelHandler<Sample>>,
    _session: Session,
}

impl crate::Subscriber for QueueSubscriber {
    fn recv(&mut self, timeout: Duration, f: &mut dyn FnMut(&[u8])) -> Result<bool> {
        match self.subscriber.recv_timeout(timeout) {
            Ok(Some(sample)) => {
                with_contiguous(sample.payload(), &mut self.scratch, f);
                Ok(true)
            }
            Ok(None) => Ok(false),
            Err(e) => Err(recv_err(&self.topic, e)),
        }
    }
}

/// The newest frame of a `Latest` topic, fed by the live subscription and the late-join `get`.
#[derive(Default)]
struct Slot {
    state: Mutex<SlotState>,
    arrived: Condvar,
}

#[derive(Default)]
struct SlotState {
    newest: Option<ZBytes>,
    /// Highest sequence accepted per publisher id.
    seen: HashMap<u64, u64>,
}

impl Slot {
    fn offer(&self, payload: &ZBytes, attachment: Option<&ZBytes>) {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((id, seq)) = parse_stamp(attachment) {
            let last = state.seen.entry(id).or_insert(0);
            if seq <= *last {
                return;
            }
            *last = seq;
        }
        state.newest = Some(payload.clone());
        self.arrived.notify_all();
    }

    fn take(&self, deadline: Instant) -> Option<ZBytes> {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if let Some(frame) = state.newest.take() {
                return Some(frame);
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            state = self.arrived.wait_timeout(state, deadline - now).unwrap_or_else(|e| e.into_inner()).0;
        }
    }
}

struct LatestSubscriber {
    slot: Arc<Slot>,
    /// Where a fragmented frame is put together.
    scratch: Vec<u8>,
    /// Dropped first: its callback holds only a weak reference to the querier.
    _listener: MatchingListener<()>,
    _querier: Arc<Querier<'static>>,
    _subscriber: ZSubscriber<()>,
    _session: Session,
}

impl crate::Subscriber for LatestSubscriber {
    fn recv(&mut self, timeout: Duration, f: &mut dyn FnMut(&[u8])) -> Result<bool> {
        match self.slot.take(Instant::now() + timeout) {
            Some(frame) => {
                with_contiguous(&frame, &mut self.scratch, f);
                Ok(true)
            }
            None => Ok(false),
        }
    }
}

struct ZenServer {
    service: String,
    queryable: Queryable<FifoChannelHandler<zenoh::query::Query>>,
    _session: Session,
}

impl crate::Server for ZenServer {
    fn serve(&mut self, timeout: Duration, handler: &mut dyn FnMut(&[u8]) -> Vec<u8>) -> Result<bool> {
        let query = match self.queryable.recv_timeout(timeout) {
            Ok(Some(query)) => query,
            Ok(None) => return Ok(false),
            Err(e) => return Err(recv_err(&self.service, e)),
        };
        let reply = match query.payload() {
            Some(req) => handler(&req.to_bytes()),
            None => handler(&[]),
        };
        query.reply(query.key_expr().clone(), reply).wait().map_err(|e| send_err(&self.service, e))?;
        Ok(true)
    }
}

/// Whether any server (queryable) of a client's service is reachable.
#[derive(Default)]
struct Servers {
    up: Mutex<bool>,
    changed: Condvar,
}

impl Servers {
    fn set(&self, up: bool) {
        *self.up.lock().unwrap_or_else(|e| e.into_inner()) = up;
        self.changed.notify_all();
    }

    /// Waits until a server is reachable; false at the deadline.
    fn wait(&self, deadline: Instant) -> bool {
        let mut up = self.up.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if *up {
                return true;
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            up = self.changed.wait_timeout(up, deadline - now).unwrap_or_else(|e| e.into_inner()).0;
        }
    }
}

struct ZenClient {
    service: String,
    key: String,
    servers: Arc<Servers>,
    _listener: MatchingListener<()>,
    _querier: Querier<'static>,
    session: Session,
}

impl crate::Client for ZenClient {
    fn request(&mut self, req: &[u8], timeout: Duration) -> Result<Vec<u8>> {
        let deadline = Instant::now() + timeout;
        let timed_out = || TransportError::Timeout { topic: self.service.clone(), timeout };
        let mut pause = Duration::from_millis(1);
        loop {
            if !self.servers.wait(deadline) {
                return Err(timed_out());
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let replies = self
                .session
                .get(&self.key)
                .payload(req.to_vec())
                .consolidation(ConsolidationMode::None)
                .congestion_control(CongestionControl::Block)
                .timeout(left)
                .wait()
                .map_err(|e| send_err(&self.service, e))?;
            match replies.recv_deadline(deadline) {
                Ok(Some(reply)) => {
                    return match reply.into_result() {
                        Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
                        // what zenoh itself answers when the query's timeout passed
                        Err(e) if &*e.payload().to_bytes() == b"Timeout" => Err(timed_out()),
                        Err(e) => Err(recv_err(
                            &self.service,
                            format!(
                                "the server answered with an error: {}",
                                String::from_utf8_lossy(&e.payload().to_bytes())
                            ),
                        )),
                    };
                }
                Ok(None) => return Err(timed_out()),
                // closed without a reply: the server went away as we asked; try again
                Err(_) => {
                    let left = deadline.saturating_duration_since(Instant::now());
                    std::thread::sleep(pause.min(left));
                    pause = (pause * 2).min(MAX_RETRY_PAUSE);
                }
            }
        }
    }
}
