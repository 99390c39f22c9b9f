//! iceoryx2: zero-copy shared memory between the processes of one machine, no daemon.
//!
//! Names: a topic `t` of namespace `ns` is the publish-subscribe service `ns/t`, paired with
//! three event services: `ns/t/ev` (publishers notify after each send; subscribers wait on
//! it), `ns/t/pubs` (a new publisher says hello) and `ns/t/join` (a subscriber says hello when
//! it opens and when it has connected to a new publisher). A request-reply service `s` is
//! iceoryx2's own request-response service `ns/s` (one client request at a time, the reply
//! routed to the asking client by iceoryx2, a timed-out request dropped so the server skips
//! it), paired with `ns/s/req` (clients notify after a request) and `ns/s/rep` (servers notify
//! after a reply, and once when they start, which wakes clients waiting for a server).
//!
//! Connections: a connection carries frames only once both ports have taken their side, and
//! each side does so only inside its own port's calls. A subscriber that was there first takes
//! its side when it next looks, and until then a `RetryUntilDelivered` publisher drops (without
//! error) every frame beyond the subscriber's buffer. So every subscriber keeps a small thread
//! that waits on `pubs`, connects at once and answers on `join`; a new publisher waits up to
//! [`ATTACH_WAIT`] for that answer, and `wait_for_subscriber` waits for it too.
//!
//! Delivery:
//! - `Queue { depth }`: every subscriber buffers `depth` frames per publisher, history 0, no safe
//!   overflow. A publisher facing a full subscriber retries until there is room (iceoryx2's
//!   `RetryUntilDelivered`), for at most [`SEND_BLOCK_LIMIT`] per subscriber; only then does that
//!   one subscriber miss the frame (a dead subscriber not yet cleaned up must not block its
//!   publishers forever; the actors resend what is not acknowledged). Nothing is dropped
//!   silently otherwise.
//! - `Latest`: buffer 1, history 1, safe overflow: a slow subscriber sees the newest frame, a
//!   late one gets the last frame sent. iceoryx2 hands history to a new subscriber only inside
//!   the *publisher's* `update_connections`, so an idle publisher would never serve a late
//!   joiner: each `Latest` publisher keeps a helper thread that waits on `ns/t/join` and then
//!   updates the connections and notifies `ns/t/ev`. These helper threads (and the
//!   subscribers' attach threads) are why the ports are of the thread-safe service flavour
//!   (`ipc_threadsafe`, a mutex per port).
//!
//! Waits: receive first; if nothing is there, `Listener::timed_wait` on the event service (it
//! drains every pending notification) for what is left of the timeout, and try again. A
//! notification sent between the failed receive and the wait stays pending, so none is lost.
//! Notifications coalesce: a busy subscriber costs its publishers no syscall.
//!
//! Memory: a publisher's segment holds `max_subscribers * (buffer + 1) + history + 1` samples
//! of the largest frame so far (PowerOfTwo growth: a 1 MiB frame takes a 2 MiB sample, header
//! included). The pages are sparse: only the samples in flight are ever touched (the pool hands
//! out the most recently freed sample first).
//!
//! Crashes: iceoryx2 removes what a dead process left (its node, ports, and the services only
//! it held) when another process makes a node, opens one of those services or drops a node,
//! and `cleanup_dead` does it on demand. Two things a process killed *while it makes* a service
//! leaves are beyond that cleanup in iceoryx2 0.10, and we remove them ourselves:
//! - a static config still locked for writing: every later open of the service hangs in
//!   creation. An open that hangs removes it once it is [`ORPHAN_AGE`] old, and opens again;
//! - a shared memory object of size 0: the dead-node cleanup waits without end to open it, in
//!   every process that meets it. It is removed once [`UNSIZED_AGE`] old: before each endpoint
//!   is opened (which makes the node the first time), before the node is dropped, and in
//!   `cleanup_dead`.
//!
//! A process killed while it makes its *node*, or a tag of it, leaves a node that iceoryx2's
//! cleanup never removes: a tag file still locked for writing, which its cleanup cannot list
//! but which keeps the node's directory from being removed (so every later node made on the
//! machine tries that dead node again and fails), or a node whose monitor was never started,
//! which iceoryx2 does not list at all. `cleanup_dead` removes both (see
//! [`remove_locked_tags`] and [`remove_unstarted_nodes`]).
//!
//! Logging: iceoryx2's own log level is set to Error once per process (`IOX2_LOG_LEVEL`
//! overrides it). Nodes are made with signal handling disabled: iceoryx2 never installs
//! handlers for SIGINT/SIGTERM on our behalf.

use std::mem::MaybeUninit;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, Once};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, LoanError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::builder::request_response::{
    RequestResponseCreateError, RequestResponseOpenError, RequestResponseOpenOrCreateError,
};
use iceoryx2::service::messaging_pattern::MessagingPattern;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};
use iceoryx2::service::service_hash::ServiceHash;

use crate::{Delivery, Result, TopicOpts, TransportConfig, TransportError, TransportKind, SEND_BLOCK_LIMIT};

type Svc = ipc_threadsafe::Service;
type PubSub = publish_subscribe::PortFactory<Svc, [u8], ()>;
type RequestResponse = request_response::PortFactory<Svc, [u8], (), [u8], ()>;
type Events = event::PortFactory<Svc>;
type PubPort = iceoryx2::port::publisher::Publisher<Svc, [u8], ()>;
type SubPort = iceoryx2::port::subscriber::Subscriber<Svc, [u8], ()>;
type ServerPort = iceoryx2::port::server::Server<Svc, [u8], (), [u8], ()>;
type ClientPort = iceoryx2::port::client::Client<Svc, [u8], (), [u8], ()>;

/// Many actors publish to one `episodes` topic.
const MAX_PUBLISHERS: usize = 64;
/// Queue topics have few readers (the dataset server, one actor's acks, the launcher).
const MAX_QUEUE_SUBSCRIBERS: usize = 8;
/// Latest topics (weights, control) are read by every actor; their buffers are 1 deep.
const MAX_LATEST_SUBSCRIBERS: usize = 128;
const MAX_CLIENTS: usize = 64;
const MAX_SERVERS: usize = 4;
const MAX_NODES: usize = 256;
/// Notifiers and listeners per event service (publishers + subscribers, twice for `join`).
const MAX_EVENT_PORTS: usize = 512;
/// How long a new publisher waits for the subscribers already there to connect to it (only a
/// dead subscriber, not yet cleaned up, takes that long).
const ATTACH_WAIT: Duration = Duration::from_secs(1);
/// How often `open_or_create` is retried while another process creates or removes the service.
const FLUX_RETRIES: usize = 100;
/// How often `open_or_create` is retried while the service hangs in creation; each try waits
/// iceoryx2's creation timeout (1 s by default) for the creator to finish.
const HANG_RETRIES: usize = 5;
/// A static config still locked this long after its last write is an orphan: setting up a
/// service takes milliseconds.
const ORPHAN_AGE: Duration = Duration::from_secs(3);
/// Where iceoryx2's shared memory objects live (POSIX shared memory on Linux).
const SHM_DIR: &str = "/dev/shm";
/// A shared memory object still of size 0 this long after it was made is an orphan: iceoryx2
/// sizes it microseconds after it makes it.
const UNSIZED_AGE: Duration = Duration::from_secs(1);

const KIND: TransportKind = TransportKind::Iceoryx2;

fn open_err(topic: &str, why: impl std::fmt::Debug) -> TransportError {
    TransportError::Open { kind: KIND, topic: topic.to_owned(), why: format!("{why:?}") }
}

fn send_err(topic: &str, why: impl std::fmt::Debug) -> TransportError {
    TransportError::Send { kind: KIND, topic: topic.to_owned(), why: format!("{why:?}") }
}

fn recv_err(topic: &str, why: impl std::fmt::Debug) -> TransportError {
    TransportError::Receive { kind: KIND, topic: topic.to_owned(), why: format!("{why:?}") }
}

fn loan_err(topic: &str, len: usize, max: usize, e: LoanError) -> TransportError {
    match e {
        LoanError::ExceedsMaxLoanSize => TransportError::TooLarge { topic: topic.to_owned(), len, max },
        e => send_err(topic, e),
    }
}

/// Once per process: iceoryx2 logs warnings (e.g. about degraded connections) to the console
/// by default.
fn init_once() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| set_log_level_from_env_or(LogLevel::Error));
}

/// Why an `open_or_create` failed, as far as [`open_service`] cares.
enum OpenFailure {
    /// Another process creates or removes the service at this moment.
    InFlux,
    /// The service still looked half made after iceoryx2's creation timeout: its creator is
    /// slow, or it died half way and left an [orphan](remove_orphan).
    HangsInCreation,
    Other,
}

/// Opens (or creates) the service `name` of messaging pattern `pattern` with `open`.
///
/// Retries while iceoryx2 reports the service as in flux. When it hangs in creation, removes
/// its static config if that is an orphan (see [`remove_orphan`]) and tries again; a creator
/// that is only slow gets `HANG_RETRIES` more creation timeouts.
fn open_service<T, E>(
    name: &ServiceName,
    pattern: MessagingPattern,
    mut open: impl FnMut() -> std::result::Result<T, E>,
    why: impl Fn(&E) -> OpenFailure,
) -> std::result::Result<T, E> {
    let (mut flux, mut hangs) = (0, 0);
    loop {
        let e = match open() {
            Err(e) => e,
            ok => return ok,
        };
        match why(&e) {
            OpenFailure::InFlux if flux < FLUX_RETRIES => {
                flux += 1;
                std::thread::sleep(Duration::from_millis(5));
            }
            OpenFailure::HangsInCreation if hangs < HANG_RETRIES => {
                hangs += 1;
                // an orphan still young (or one we may not remove: then the error stands) gets
                // another look on the next failure
                let _ = remove_orphan(&static_config_path(name, pattern), None);
            }
            _ => return Err(e),
        }
    }
}

/// Where iceoryx2 keeps the static config of the service `name` of messaging pattern
/// `pattern`: `<root>/<services>/<prefix><hash><suffix>`, as its static storage names it.
fn static_config_path(name: &ServiceName, pattern: MessagingPattern) -> PathBuf {
    let global = &Config::global_config().global;
    let hash = ServiceHash::new::<<Svc as iceoryx2::service::Service>::ServiceNameHasher>(name, pattern);
    let file = format!("{}{}{}", global.prefix, hash.as_str(), global.service.static_config_storage_suffix);
    PathBuf::from(global.service_dir().to_string()).join(file)
}

/// Removes the static config at `path` if it is an orphan: still locked for writing (iceoryx2
/// makes it read-only once the service is set up) and untouched for `ORPHAN_AGE`. A process
/// killed while it creates a service leaves one (between creating that file and making it
/// read-only, a write and an fsync), and iceoryx2 0.10 never removes it: its dead-node cleanup
/// reads a locked config as "no service", so every later open of that service hangs in
/// creation. With `namespace`, only an orphan that names a service of that namespace is removed
/// (one killed before it wrote its contents names none). True when it was removed.
fn remove_orphan(path: &Path, namespace: Option<&str>) -> std::io::Result<bool> {
    match locked_config(path)? {
        Some(age) if age >= ORPHAN_AGE && namespace.is_none_or(|ns| names_namespace(path, ns)) => {}
        _ => return Ok(false),
    }
    remove_if_there(path)
}

/// How long ago the static storage file at `path` (a service's config, a node's details or
/// tag) was last written, if it is still locked for writing, i.e. not (yet) finished.
fn locked_config(path: &Path) -> std::io::Result<Option<Duration>> {
    use std::os::unix::fs::PermissionsExt;
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e),
    };
    let locked = meta.is_file() && meta.permissions().mode() & 0o200 != 0;
    Ok(locked.then(|| since_written(&meta)))
}

/// How long ago the file of `meta` was last written (0 when the clock says the future).
fn since_written(meta: &std::fs::Metadata) -> Duration {
    meta.modified().ok().and_then(|m| m.elapsed().ok()).unwrap_or_default()
}

/// Whether the static config at `path` is that of a service of `namespace`.
fn names_namespace(path: &Path, namespace: &str) -> bool {
    std::fs::read_to_string(path).is_ok_and(|c| c.contains(&format!("service_name = \"{namespace}/")))
}

/// Removes iceoryx2's shared memory objects of size 0 that are older than `UNSIZED_AGE`, and
/// returns how many. A process killed between making one and sizing it leaves it behind, and
/// iceoryx2 0.10 waits without end to open a shared memory of size 0: the dead-node cleanup
/// that making a node, opening a service or dropping a node does (for every dead node on the
/// machine, or of the service) would then never return, in every process. An empty one still
/// younger is waited for until it is sized (its creator is alive) or old enough to remove.
fn remove_unsized_orphans() -> usize {
    let prefix = Config::global_config().global.prefix.to_string();
    let deadline = Instant::now() + 2 * UNSIZED_AGE;
    let mut removed = 0;
    loop {
        let Ok(entries) = std::fs::read_dir(SHM_DIR) else { return removed };
        let mut young = false;
        for entry in entries.filter_map(|e| e.ok()) {
            if !entry.file_name().to_string_lossy().starts_with(&prefix) {
                continue;
            }
            let Ok(meta) = entry.metadata() else { continue };
            if !meta.is_file() || meta.len() != 0 {
                continue;
            }
            if since_written(&meta) < UNSIZED_AGE {
                young = true;
            } else if std::fs::remove_file(entry.path()).is_ok() {
                removed += 1;
            }
        }
        if !young || Instant::now() >= deadline {
            return removed;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Lets a thread wait for the next frame by waiting on the paired event service.
fn wait_on(listener: &Listener<Svc>, deadline: Instant) -> std::result::Result<bool, String> {
    let now = Instant::now();
    if now >= deadline {
        return Ok(false);
    }
    match listener.timed_wait(|_| {}, deadline - now) {
        Ok(_) => Ok(true),
        // A signal (SIGTERM, Ctrl-C) woke the wait: report a timeout so the caller can look at
        // its stop flag.
        Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(false),
        Err(e) => Err(format!("{e:?}")),
    }
}

/// The iceoryx2 side of one [`crate::Transport`] and its clones: one node, made on first use.
pub(crate) struct Iox {
    namespace: String,
    node: Mutex<Option<Node<Svc>>>,
}

impl Drop for Iox {
    fn drop(&mut self) {
        let node = self.node.get_mut().unwrap_or_else(|e| e.into_inner());
        if node.is_some() {
            // dropping the node (this is usually its last holder: the ports made from it go
            // first) cleans up every dead node, which an unsized orphan would hang
            remove_unsized_orphans();
            *node = None;
        }
    }
}

impl Iox {
    pub(crate) fn new(cfg: &TransportConfig) -> Iox {
        Iox { namespace: cfg.namespace.clone(), node: Mutex::new(None) }
    }

    /// Runs `f` with the node, making it first if needed. The node is named after the
    /// namespace, which is how [`cleanup_dead`] finds the dead nodes of this namespace.
    fn with_node<R>(&self, what: &str, f: impl FnOnce(&Node<Svc>) -> Result<R>) -> Result<R> {
        init_once();
        // making the node cleans up every dead node, and opening a service the dead nodes of
        // that service: an unsized orphan would hang either. Once per endpoint, not per service
        // it opens (a topic is four) nor per retry.
        remove_unsized_orphans();
        let mut node = self.node.lock().unwrap_or_else(|e| e.into_inner());
        if node.is_none() {
            let name = NodeName::new(&self.namespace).map_err(|e| open_err(what, e))?;
            let made = NodeBuilder::new()
                .name(&name)
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .create::<Svc>()
                .map_err(|e| open_err(what, e))?;
            *node = Some(made);
        }
        f(node.as_ref().expect("made above"))
    }

    fn name(&self, what: &str, suffix: &str) -> Result<ServiceName> {
        let full = format!("{}/{what}{suffix}", self.namespace);
        ServiceName::new(&full).map_err(|e| open_err(what, e))
    }

    fn pubsub(&self, node: &Node<Svc>, topic: &str, delivery: Delivery) -> Result<PubSub> {
        let name = self.name(topic, "")?;
        open_service(
            &name,
            MessagingPattern::PublishSubscribe,
            || {
                let b = node
                    .service_builder(&name)
                    .publish_subscribe::<[u8]>()
                    .max_publishers(MAX_PUBLISHERS)
                    .max_nodes(MAX_NODES)
                    .subscriber_max_borrowed_samples(1);
                match delivery {
                    Delivery::Queue { depth } => b
                        .max_subscribers(MAX_QUEUE_SUBSCRIBERS)
                        .subscriber_max_buffer_size(depth.max(1))
                        .history_size(0)
                        .enable_safe_overflow(false),
                    Delivery::Latest => b
                        .max_subscribers(MAX_LATEST_SUBSCRIBERS)
                        .subscriber_max_buffer_size(1)
                        .history_size(1)
                        .enable_safe_overflow(true),
                }
                .open_or_create()
            },
            |e| match e {
                PublishSubscribeOpenOrCreateError::SystemInFlux => OpenFailure::InFlux,
                PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                    PublishSubscribeOpenError::HangsInCreation,
                )
                | PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(
                    PublishSubscribeCreateError::HangsInCreation,
                ) => OpenFailure::HangsInCreation,
                _ => OpenFailure::Other,
            },
        )
        .map_err(|e| open_err(topic, e))
    }

    fn events(&self, node: &Node<Svc>, what: &str, suffix: &str) -> Result<Events> {
        let name = self.name(what, suffix)?;
        open_service(
            &name,
            MessagingPattern::Event,
            || {
                node.service_builder(&name)
                    .event()
                    .max_notifiers(MAX_EVENT_PORTS)
                    .max_listeners(MAX_EVENT_PORTS)
                    .max_nodes(MAX_NODES)
                    .open_or_create()
            },
            |e| match e {
                EventOpenOrCreateError::SystemInFlux => OpenFailure::InFlux,
                EventOpenOrCreateError::EventOpenError(EventOpenError::HangsInCreation) => {
                    OpenFailure::HangsInCreation
                }
                _ => OpenFailure::Other,
            },
        )
        .map_err(|e| open_err(what, format!("event service `{suffix}`: {e:?}")))
    }

    fn request_response(&self, node: &Node<Svc>, service: &str) -> Result<RequestResponse> {
        let name = self.name(service, "")?;
        open_service(
            &name,
            MessagingPattern::RequestResponse,
            || {
                node.service_builder(&name)
                    .request_response::<[u8], [u8]>()
                    .max_clients(MAX_CLIENTS)
                    .max_servers(MAX_SERVERS)
                    .max_nodes(MAX_NODES)
                    // a request whose client gave up (timed out) is skipped by the server
                    .enable_fire_and_forget_requests(false)
                    .open_or_create()
            },
            |e| match e {
                RequestResponseOpenOrCreateError::SystemInFlux => OpenFailure::InFlux,
                RequestResponseOpenOrCreateError::RequestResponseOpenError(
                    RequestResponseOpenError::HangsInCreation,
                )
                | RequestResponseOpenOrCreateError::RequestResponseCreateError(
                    RequestResponseCreateError::HangsInCreation,
                ) => OpenFailure::HangsInCreation,
                _ => OpenFailure::Other,
            },
        )
        .map_err(|e| open_err(service, e))
    }

    pub(crate) fn publisher(&self, topic: &str, opts: TopicOpts) -> Result<Box<dyn crate::Publisher>> {
        self.with_node(topic, |node| {
            let service = self.pubsub(node, topic, opts.delivery)?;
            let data = self.events(node, topic, "/ev")?;
            let join = self.events(node, topic, "/join")?;
            let port = service
                .publisher_builder()
                .initial_max_slice_len(opts.initial_max_len.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .max_loaned_samples(1)
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(|info: &BackpressureInfo| {
                    if info.elapsed_time >= SEND_BLOCK_LIMIT {
                        BackpressureAction::DiscardData
                    } else {
                        BackpressureAction::Retry
                    }
                })
                .create()
                .map_err(|e| open_err(topic, e))?;
            let port = Arc::new(port);
            let notifier = Arc::new(data.notifier_builder().create().map_err(|e| open_err(topic, e))?);
            // before the hello below, so that no subscriber's answer is missed
            let joined = join.listener_builder().create().map_err(|e| open_err(topic, e))?;
            port.update_connections().map_err(|e| open_err(topic, e))?;
            let pubs = self.events(node, topic, "/pubs")?;
            let hello = pubs.notifier_builder().create().map_err(|e| open_err(topic, e))?;
            hello.notify().map_err(|e| open_err(topic, e))?;
            // Until a subscriber that was already there has taken its side of the connection,
            // iceoryx2 drops (without error) every frame beyond its buffer instead of blocking:
            // give its attach thread a moment to answer
            let mut attached = false;
            if service.dynamic_config().number_of_subscribers() > 0 {
                let n = joined.timed_wait(|_| {}, ATTACH_WAIT).map_err(|e| open_err(topic, e))?;
                attached = n > 0;
            }
            let late_joiners = match opts.delivery {
                Delivery::Queue { .. } => None,
                // a subscriber joined: connecting to it hands it the history (the last frame);
                // then wake it up
                Delivery::Latest => {
                    let (port, notifier) = (Arc::clone(&port), Arc::clone(&notifier));
                    let on_join = move || {
                        if port.update_connections().is_ok() {
                            let _ = notifier.notify();
                        }
                    };
                    Some(EventThread::start(topic, "latest", &join, on_join)?)
                }
            };
            Ok(Box::new(IoxPublisher {
                topic: topic.to_owned(),
                max_len: opts.initial_max_len,
                _late_joiners: late_joiners,
                port,
                notifier,
                joined,
                attached,
                service,
            }) as Box<dyn crate::Publisher>)
        })
    }

    pub(crate) fn subscriber(&self, topic: &str, opts: TopicOpts) -> Result<Box<dyn crate::Subscriber>> {
        self.with_node(topic, |node| {
            let service = self.pubsub(node, topic, opts.delivery)?;
            let data = self.events(node, topic, "/ev")?;
            let join = self.events(node, topic, "/join")?;
            let (buffer, history) = match opts.delivery {
                Delivery::Queue { depth } => (depth.max(1), 0),
                Delivery::Latest => (1, 1),
            };
            let port = Arc::new(
                service
                    .subscriber_builder()
                    .buffer_size(buffer)
                    .history_request(history)
                    .create()
                    .map_err(|e| open_err(topic, e))?,
            );
            // the listener first, so that the wake-up after a late joiner's history is not missed
            let listener = data.listener_builder().create().map_err(|e| open_err(topic, e))?;
            let hello = Arc::new(join.notifier_builder().create().map_err(|e| open_err(topic, e))?);
            // a new publisher says hello on `pubs`: take our side of the connection at once,
            // then tell it we are there
            let pubs = self.events(node, topic, "/pubs")?;
            let (attach_port, attached) = (Arc::clone(&port), Arc::clone(&hello));
            let attacher = EventThread::start(topic, "attach", &pubs, move || {
                if attach_port.update_connections().is_ok() {
                    let _ = attached.notify();
                }
            })?;
            hello.notify().map_err(|e| open_err(topic, e))?;
            Ok(Box::new(IoxSubscriber {
                topic: topic.to_owned(),
                _attacher: attacher,
                port,
                listener,
                _service: service,
            }) as Box<dyn crate::Subscriber>)
        })
    }

    pub(crate) fn server(&self, service: &str, max_len: usize) -> Result<Box<dyn crate::Server>> {
        self.with_node(service, |node| {
            let rr = self.request_response(node, service)?;
            let req = self.events(node, service, "/req")?;
            let rep = self.events(node, service, "/rep")?;
            let port = rr
                .server_builder()
                .initial_max_slice_len(max_len.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create()
                .map_err(|e| open_err(service, e))?;
            let requests = req.listener_builder().create().map_err(|e| open_err(service, e))?;
            let replies = rep.notifier_builder().create().map_err(|e| open_err(service, e))?;
            // wakes clients that wait for a server to appear
            replies.notify().map_err(|e| open_err(service, e))?;
            Ok(Box::new(IoxServer { service: service.to_owned(), port, requests, replies, _rr: rr })
                as Box<dyn crate::Server>)
        })
    }

    pub(crate) fn client(&self, service: &str, max_len: usize) -> Result<Box<dyn crate::Client>> {
        self.with_node(service, |node| {
            let rr = self.request_response(node, service)?;
            let req = self.events(node, service, "/req")?;
            let rep = self.events(node, service, "/rep")?;
            let port = rr
                .client_builder()
                .initial_max_slice_len(max_len.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create()
                .map_err(|e| open_err(service, e))?;
            let requests = req.notifier_builder().create().map_err(|e| open_err(service, e))?;
            let replies = rep.listener_builder().create().map_err(|e| open_err(service, e))?;
            Ok(Box::new(IoxClient { service: service.to_owned(), max_len, port, requests, replies, _rr: rr })
                as Box<dyn crate::Client>)
        })
    }
}

/// Removes the stale resources of the dead nodes whose name is `namespace` (or that have no
/// readable details, so no name), the orphaned static configs of its services (see
/// [`remove_orphan`]), any unsized shared memory orphan (see [`remove_unsized_orphans`]) and
/// any node left half made by a killed process (see [`remove_locked_tags`] and
/// [`remove_unstarted_nodes`]); returns how many of these it removed.
pub(crate) fn cleanup_dead(namespace: &str) -> Result<usize> {
    init_once();
    // first: iceoryx2's cleanup of a dead node that left one would never return
    let mut removed = remove_unsized_orphans();
    let mut dead = Vec::new();
    Node::<Svc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            // a dead node without readable details died making itself (or was half cleaned up):
            // it is nobody's, and iceoryx2 would remove it from any process anyway
            if view.details().as_ref().is_none_or(|d| d.name().as_str() == namespace) {
                dead.push(view);
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| open_err(namespace, format!("listing nodes: {e:?}")))?;
    let io_err = |e: std::io::Error| open_err(namespace, format!("removing a dead node's files: {e}"));
    for view in dead {
        removed += remove_locked_tags(&view.id().value().to_string()).map_err(io_err)?;
        // Err only when another process is cleaning the same node for longer than that, or on
        // missing permissions: either way not ours to finish now
        if view.blocking_remove_stale_resources(Duration::from_secs(1)).is_ok() {
            removed += 1;
        }
    }
    removed += remove_unstarted_nodes().map_err(io_err)?;
    // after the nodes: what their cleanup cannot remove
    for path in static_configs()? {
        removed += usize::from(
            remove_orphan(&path, Some(namespace))
                .map_err(|e| open_err(namespace, format!("removing an orphaned service config: {e}")))?,
        );
    }
    Ok(removed)
}

/// iceoryx2's node directory: a directory per node (its details and tags) and its monitor files.
fn node_dir() -> PathBuf {
    PathBuf::from(Config::global_config().global.node_dir().to_string())
}

/// The monitor files of the node `id`; iceoryx2 reads from them whether the node is alive.
/// The context file is made first (write-only until the monitor is started) and is the last
/// of the three made read-only.
fn monitor_files(id: &str) -> [PathBuf; 3] {
    let global = &Config::global_config().global;
    let state = format!("{}{id}{}", global.prefix, global.node.monitor_suffix);
    let dir = node_dir();
    [dir.join(format!("{state}_context")), dir.join(format!("{state}_owner_lock")), dir.join(state)]
}

/// Removes the tag files of the dead node `id` that are still locked for writing, and returns
/// how many. A node writes a tag (of a service it opens, or of a port) before it registers
/// there, and makes it read-only once written; a process killed in between leaves it locked.
/// iceoryx2 0.10's cleanup lists only finished tags, so it never removes that file, and then
/// cannot remove the node's directory: the cleanup fails, and is tried again, in vain, every
/// time a node is made on this machine. A locked tag of a dead node registered nothing, so
/// removing it loses nothing. Only for a node iceoryx2 reports dead (its monitor's lock is
/// free): a live node may be writing its tag.
fn remove_locked_tags(id: &str) -> std::io::Result<usize> {
    let global = &Config::global_config().global;
    let suffixes = [global.node.service_tag_suffix.to_string(), global.node.port_tag_suffix.to_string()];
    let mut removed = 0;
    for entry in dir_entries(&node_dir().join(id))? {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !suffixes.iter().any(|s| name.ends_with(s.as_str())) || locked_config(&entry.path())?.is_none() {
            continue;
        }
        removed += usize::from(remove_if_there(&entry.path())?);
    }
    Ok(removed)
}

/// Removes the nodes whose maker was killed before their monitor was started, and returns how
/// many. A node writes its details first, then starts its monitor; until the monitor's context
/// file is read-only, iceoryx2 lists the node as not existing and never removes it. Such a node
/// has opened nothing, so its directory holds its details at most. It is removed when that and
/// its monitor files are all `ORPHAN_AGE` old: a live maker starts its monitor at once.
fn remove_unstarted_nodes() -> std::io::Result<usize> {
    use std::io::ErrorKind::{DirectoryNotEmpty, NotFound};
    use std::os::unix::fs::PermissionsExt;
    let global = &Config::global_config().global;
    let details = format!("{}node{}", global.prefix, global.node.static_config_suffix);
    // a file that is not there is as old as it gets
    let old = |path: &Path| match std::fs::symlink_metadata(path) {
        Ok(meta) => Ok(since_written(&meta) >= ORPHAN_AGE),
        Err(e) if e.kind() == NotFound => Ok(true),
        Err(e) => Err(e),
    };
    let mut removed = 0;
    for entry in dir_entries(&node_dir())? {
        let (id, dir) = (entry.file_name().to_string_lossy().into_owned(), entry.path());
        if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) || !dir.is_dir() {
            continue;
        }
        let monitor = monitor_files(&id);
        let started = match std::fs::metadata(&monitor[0]) {
            Ok(meta) => meta.permissions().mode() & 0o777 != 0o200,
            Err(e) if e.kind() == NotFound => false,
            Err(e) => return Err(e),
        };
        // (a directory removed meanwhile reads as empty, and its removal below finds it gone)
        if started || dir_entries(&dir)?.iter().any(|e| e.file_name().to_string_lossy() != details) {
            continue;
        }
        let mut files = monitor.iter().cloned().chain([dir.join(&details), dir.clone()]);
        if !files.try_fold(true, |all, path| Ok::<_, std::io::Error>(all && old(&path)?))? {
            continue;
        }
        remove_if_there(&dir.join(&details))?;
        match std::fs::remove_dir(&dir) {
            Ok(()) => removed += 1,
            // another process removed it first, or its maker is alive after all
            Err(e) if matches!(e.kind(), NotFound | DirectoryNotEmpty) => continue,
            Err(e) => return Err(e),
        }
        for path in &monitor {
            remove_if_there(path)?;
        }
    }
    Ok(removed)
}

/// The entries of the directory `dir`; none when it does not exist (yet, or any more).
fn dir_entries(dir: &Path) -> std::io::Result<Vec<std::fs::DirEntry>> {
    match std::fs::read_dir(dir) {
        Ok(entries) => Ok(entries.filter_map(|e| e.ok()).collect()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(e),
    }
}

/// Removes the file at `path`; false when another process removed it first.
fn remove_if_there(path: &Path) -> std::io::Result<bool> {
    match std::fs::remove_file(path) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(e),
    }
}

/// The static service configs on this machine (the files of iceoryx2's service directory).
fn static_configs() -> Result<Vec<PathBuf>> {
    let global = &Config::global_config().global;
    let dir = PathBuf::from(global.service_dir().to_string());
    let suffix = global.service.static_config_storage_suffix.to_string();
    let entries =
        dir_entries(&dir).map_err(|e| open_err("services", format!("listing {}: {e}", dir.display())))?;
    Ok(entries
        .into_iter()
        .map(|e| e.path())
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().ends_with(&suffix)))
        .collect())
}

/// What of `namespace` is still on this machine: its nodes (alive or dead) and its services.
pub(crate) fn leftovers(namespace: &str) -> Result<Vec<String>> {
    init_once();
    let mut left = Vec::new();
    Node::<Svc>::list(Config::global_config(), |state| {
        let (what, details) = match &state {
            NodeState::Alive(v) => ("alive", v.details()),
            NodeState::Dead(v) => ("dead", v.details()),
            _ => return CallbackProgression::Continue,
        };
        if details.as_ref().is_some_and(|d| d.name().as_str() == namespace) {
            left.push(format!("{what} node"));
        }
        CallbackProgression::Continue
    })
    .map_err(|e| open_err(namespace, format!("listing nodes: {e:?}")))?;
    let prefix = format!("{namespace}/");
    Svc::list(Config::global_config(), |service| {
        let name = service.static_details.name().as_str();
        if name.starts_with(&prefix) {
            left.push(format!("service {name}"));
        }
        CallbackProgression::Continue
    })
    .map_err(|e| open_err(namespace, format!("listing services: {e:?}")))?;
    for path in static_configs()? {
        let locked = locked_config(&path).map_err(|e| open_err(namespace, e))?.is_some();
        if locked && names_namespace(&path, namespace) {
            left.push(format!("half-made service config {}", path.display()));
        }
    }
    Ok(left)
}

struct IoxPublisher {
    topic: String,
    max_len: usize,
    /// Declared before `port`: stops first.
    _late_joiners: Option<EventThread>,
    port: Arc<PubPort>,
    notifier: Arc<Notifier<Svc>>,
    /// Subscribers say hello here when they open, and when they have taken their side of the
    /// connection to a new publisher; `wait_for_subscriber` waits on it.
    joined: Listener<Svc>,
    /// A subscriber said hello since this publisher was made.
    attached: bool,
    service: PubSub,
}

impl crate::Publisher for IoxPublisher {
    fn send_with(&mut self, len: usize, fill: &mut dyn FnMut(&mut [u8])) -> Result<()> {
        let mut sample =
            self.port.loan_slice_uninit(len).map_err(|e| loan_err(&self.topic, len, self.max_len, e))?;
        let payload: &mut [MaybeUninit<u8>] = sample.payload_mut();
        // SAFETY: the loaned sample lies in a mapped shared-memory segment; every byte of such a
        // mapping holds a value (zero from the kernel, or an older frame), so viewing it as
        // `[u8]` reads nothing uninitialised. The slice is exactly `len` bytes, exclusively ours
        // until `send`.
        let bytes =
            unsafe { std::slice::from_raw_parts_mut(payload.as_mut_ptr().cast::<u8>(), payload.len()) };
        fill(bytes);
        // SAFETY: as above, all bytes are initialised; `fill` wrote the frame.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| send_err(&self.topic, e))?;
        self.notifier.notify().map_err(|e| send_err(&self.topic, e))?;
        Ok(())
    }

    /// True once a subscriber exists and has answered this publisher's hello (or opened after
    /// it): only then are both sides of their connection in place.
    fn wait_for_subscriber(&mut self, timeout: Duration) -> Result<bool> {
        let deadline = Instant::now() + timeout;
        loop {
            if !self.attached {
                let n = self.joined.try_wait(|_| {}).map_err(|e| send_err(&self.topic, e))?;
                self.attached = n > 0;
            }
            if self.attached && self.service.dynamic_config().number_of_subscribers() > 0 {
                self.port.update_connections().map_err(|e| send_err(&self.topic, e))?;
                return Ok(true);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(false);
            }
            let n = self.joined.timed_wait(|_| {}, deadline - now).map_err(|e| send_err(&self.topic, e))?;
            self.attached |= n > 0;
        }
    }
}

/// A thread that runs `on_event` whenever a listener of `events` wakes up, until dropped.
struct EventThread {
    stop: Arc<AtomicBool>,
    /// Wakes the thread when it is to stop.
    waker: Notifier<Svc>,
    thread: Option<JoinHandle<()>>,
}

impl EventThread {
    fn start(
        topic: &str,
        what: &str,
        events: &Events,
        mut on_event: impl FnMut() + Send + 'static,
    ) -> Result<EventThread> {
        let listener = events.listener_builder().create().map_err(|e| open_err(topic, e))?;
        let waker = events.notifier_builder().create().map_err(|e| open_err(topic, e))?;
        let stop = Arc::new(AtomicBool::new(false));
        let stopped = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name(format!("iox-{what}-{topic}"))
            .spawn(move || {
                while !stopped.load(Ordering::Acquire) {
                    match listener.timed_wait(|_| {}, Duration::from_secs(1)) {
                        Ok(0) => {}
                        Ok(_) if stopped.load(Ordering::Acquire) => {}
                        Ok(_) => on_event(),
                        Err(_) => std::thread::sleep(Duration::from_millis(10)),
                    }
                }
            })
            .map_err(|e| open_err(topic, e))?;
        Ok(EventThread { stop, waker, thread: Some(thread) })
    }
}

impl Drop for EventThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        let _ = self.waker.notify();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct IoxSubscriber {
    topic: String,
    /// Declared before `port`: stops first.
    _attacher: EventThread,
    port: Arc<SubPort>,
    listener: Listener<Svc>,
    _service: PubSub,
}

impl crate::Subscriber for IoxSubscriber {
    fn recv(&mut self, timeout: Duration, f: &mut dyn FnMut(&[u8])) -> Result<bool> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(sample) = self.port.receive().map_err(|e| recv_err(&self.topic, e))? {
                f(sample.payload());
                return Ok(true);
            }
            if !wait_on(&self.listener, deadline).map_err(|e| recv_err(&self.topic, e))? {
                return Ok(false);
            }
        }
    }
}

struct IoxServer {
    service: String,
    port: ServerPort,
    requests: Listener<Svc>,
    replies: Notifier<Svc>,
    _rr: RequestResponse,
}

impl crate::Server for IoxServer {
    fn serve(&mut self, timeout: Duration, handler: &mut dyn FnMut(&[u8]) -> Vec<u8>) -> Result<bool> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(active) = self.port.receive().map_err(|e| recv_err(&self.service, e))? {
                let reply = handler(active.payload());
                let out = active
                    .loan_slice_uninit(reply.len())
                    .map_err(|e| loan_err(&self.service, reply.len(), usize::MAX, e))?;
                out.write_from_slice(&reply).send().map_err(|e| send_err(&self.service, e))?;
                self.replies.notify().map_err(|e| send_err(&self.service, e))?;
                return Ok(true);
            }
            if !wait_on(&self.requests, deadline).map_err(|e| recv_err(&self.service, e))? {
                return Ok(false);
            }
        }
    }
}

struct IoxClient {
    service: String,
    max_len: usize,
    port: ClientPort,
    requests: Notifier<Svc>,
    replies: Listener<Svc>,
    _rr: RequestResponse,
}

impl crate::Client for IoxClient {
    fn request(&mut self, req: &[u8], timeout: Duration) -> Result<Vec<u8>> {
        let deadline = Instant::now() + timeout;
        let timed_out = || TransportError::Timeout { topic: self.service.clone(), timeout };
        loop {
            let pending = self
                .port
                .loan_slice_uninit(req.len())
                .map_err(|e| loan_err(&self.service, req.len(), self.max_len, e))?
                .write_from_slice(req)
                .send()
                .map_err(|e| send_err(&self.service, e))?;
            if pending.number_of_server_connections() == 0 {
                // no server yet: a new server notifies `rep` once; then send again
                if !wait_on(&self.replies, deadline).map_err(|e| recv_err(&self.service, e))? {
                    return Err(timed_out());
                }
                continue;
            }
            self.requests.notify().map_err(|e| send_err(&self.service, e))?;
            loop {
                if let Some(reply) = pending.receive().map_err(|e| recv_err(&self.service, e))? {
                    return Ok(reply.payload().to_vec());
                }
                if !wait_on(&self.replies, deadline).map_err(|e| recv_err(&self.service, e))? {
                    // dropping `pending` tells the server the reply is no longer wanted
                    return Err(timed_out());
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt;
    use std::time::SystemTime;

    use super::*;

    const OPTS: TopicOpts = TopicOpts { delivery: Delivery::Queue { depth: 4 }, initial_max_len: 64 };

    fn iox(namespace: &str) -> Iox {
        Iox::new(&TransportConfig { namespace: namespace.to_owned(), ..TransportConfig::default() })
    }

    fn namespace(test: &str) -> String {
        format!("unit{}{test}", std::process::id())
    }

    fn path_of(namespace: &str, service: &str, pattern: MessagingPattern) -> PathBuf {
        init_once();
        let name = ServiceName::new(&format!("{namespace}/{service}")).unwrap();
        static_config_path(&name, pattern)
    }

    /// Gives the file (or directory) at `path` mode `mode`, last written `age` ago.
    fn backdate(path: &Path, mode: u32, age: Duration) {
        std::fs::File::open(path).unwrap().set_modified(SystemTime::now() - age).unwrap();
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
    }

    /// Writes `contents` to `path` with mode `mode`, last written `age` ago.
    fn plant(path: &Path, contents: &[u8], mode: u32, age: Duration) {
        std::fs::write(path, contents).unwrap();
        backdate(path, mode, age);
    }

    /// A node id no real node has (all digits, as iceoryx2 names a node's directory).
    fn node_id(test: u32) -> String {
        let nanos = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).unwrap().subsec_nanos();
        format!("7{test}{:010}{nanos:09}", std::process::id())
    }

    /// Held by the tests that plant what a killed process leaves or clean up: the cleanup is
    /// of the whole machine, so one test's would remove another's planted state under it.
    fn machine_cleanup() -> std::sync::MutexGuard<'static, ()> {
        static LOCK: Mutex<()> = Mutex::new(());
        LOCK.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// How iceoryx2 lists the node `id`, if at all.
    fn node_state(id: &str) -> Option<NodeState<Svc>> {
        let mut found = None;
        Node::<Svc>::list(Config::global_config(), |s| {
            let sid = match &s {
                NodeState::Alive(v) => v.id().value(),
                NodeState::Dead(v) => v.id().value(),
                NodeState::Inaccessible(sid) | NodeState::Undefined(sid) => sid.value(),
            };
            if sid.to_string() == id {
                found = Some(s);
            }
            CallbackProgression::Continue
        })
        .unwrap();
        found
    }

    /// What iceoryx2 lists the node `id` as, if at all.
    fn listed_as(id: &str) -> Option<&'static str> {
        node_state(id).map(|s| match s {
            NodeState::Alive(_) => "alive",
            NodeState::Dead(_) => "dead",
            NodeState::Inaccessible(_) => "inaccessible",
            NodeState::Undefined(_) => "undefined",
        })
    }

    /// Leaves at `path` what a creator killed between writing the static config and making it
    /// read-only leaves: a locked file, last written `age` ago.
    fn plant_orphan(path: &Path, namespace: &str, service: &str, age: Duration) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, format!("service_name = \"{namespace}/{service}\"\n")).unwrap();
        backdate(path, 0o600, age);
    }

    #[test]
    fn the_static_config_path_is_where_iceoryx2_keeps_a_set_up_service() {
        let ns = namespace("path");
        let t = iox(&ns);
        let sub = t.subscriber("frames", OPTS).unwrap();
        for (service, pattern) in
            [("frames", MessagingPattern::PublishSubscribe), ("frames/pubs", MessagingPattern::Event)]
        {
            let path = path_of(&ns, service, pattern);
            assert!(path.is_file(), "no static config at {}", path.display());
            assert_eq!(locked_config(&path).unwrap(), None, "a set-up service's config is read-only");
            assert!(names_namespace(&path, &ns));
        }
        drop(sub);
        assert!(
            !path_of(&ns, "frames", MessagingPattern::PublishSubscribe).exists(),
            "removed with its service"
        );
    }

    #[test]
    fn a_service_left_half_made_by_a_killed_creator_opens_and_delivers() {
        let ns = namespace("reopen");
        let orphan = path_of(&ns, "acks/0/pubs", MessagingPattern::Event);
        plant_orphan(&orphan, &ns, "acks/0/pubs", ORPHAN_AGE * 2);
        let t = iox(&ns);
        let mut sub = t.subscriber("acks/0", OPTS).expect("the orphan is removed and the service made anew");
        let mut publisher = t.publisher("acks/0", OPTS).unwrap();
        publisher.send(b"ack").unwrap();
        let mut got = Vec::new();
        assert!(sub.recv(Duration::from_secs(10), &mut |f| got = f.to_vec()).unwrap());
        assert_eq!(got, b"ack");
        assert_eq!(locked_config(&orphan).unwrap(), None, "the service made anew is set up");
    }

    /// Makes `/dev/shm/<name>` of `len` bytes, last written `age` ago.
    fn plant_shm(name: &str, len: usize, age: Duration) -> PathBuf {
        let path = Path::new(SHM_DIR).join(name);
        std::fs::write(&path, vec![0u8; len]).unwrap();
        backdate(&path, 0o200, age);
        path
    }

    #[test]
    fn unsized_shared_memory_is_removed_once_old_and_left_once_sized() {
        init_once();
        let tag = format!("{}unit{}", Config::global_config().global.prefix, std::process::id());
        let old = plant_shm(&format!("{tag}old.dynamic"), 0, UNSIZED_AGE * 2);
        let young = plant_shm(&format!("{tag}young.dynamic"), 0, UNSIZED_AGE / 2);
        let live = plant_shm(&format!("{tag}live.dynamic"), 0, Duration::ZERO);
        let sized = plant_shm(&format!("{tag}sized.dynamic"), 8, UNSIZED_AGE * 2);
        // a live creator sizes its object a moment after making it
        let creator = {
            let live = live.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(100));
                std::fs::File::options().write(true).open(&live).unwrap().set_len(64).unwrap();
            })
        };
        remove_unsized_orphans();
        creator.join().unwrap();
        assert!(!old.exists(), "an old unsized object is an orphan");
        assert!(!young.exists(), "a young one is waited for, then removed once old");
        assert!(live.exists(), "one its creator sizes is left alone");
        assert!(sized.exists(), "a sized one is left alone");
        for p in [live, sized] {
            std::fs::remove_file(p).unwrap();
        }
    }

    #[test]
    fn cleanup_removes_only_old_orphans_of_its_own_namespace() {
        let _lock = machine_cleanup();
        let (ns, other) = (namespace("clean"), namespace("cleanother"));
        let old = path_of(&ns, "old", MessagingPattern::Event);
        let young = path_of(&ns, "young", MessagingPattern::Event);
        let foreign = path_of(&other, "old", MessagingPattern::Event);
        plant_orphan(&old, &ns, "old", ORPHAN_AGE * 2);
        plant_orphan(&young, &ns, "young", Duration::ZERO);
        plant_orphan(&foreign, &other, "old", ORPHAN_AGE * 2);
        let left = leftovers(&ns).unwrap();
        assert_eq!(left.iter().filter(|l| l.starts_with("half-made service config")).count(), 2, "{left:?}");

        assert!(cleanup_dead(&ns).unwrap() >= 1);
        assert!(!old.exists(), "an old orphan of the namespace is removed");
        assert!(young.exists(), "a young one may still be in the making");
        assert!(foreign.exists(), "another namespace's is not ours to remove");
        for p in [young, foreign] {
            std::fs::remove_file(p).unwrap();
        }
        assert_eq!(leftovers(&ns).unwrap(), Vec::<String>::new());
    }

    #[test]
    fn a_dead_node_left_with_a_half_made_tag_is_removed() {
        let _lock = machine_cleanup();
        init_once();
        let id = node_id(1);
        let dir = node_dir().join(&id);
        let [context, owner_lock, state] = monitor_files(&id);
        // what a process killed while it wrote a tag leaves, once another one's cleanup has
        // removed what it could: the locked tags, and the monitor of a dead process (context
        // read-only, no lock held)
        std::fs::create_dir_all(&dir).unwrap();
        let prefix = Config::global_config().global.prefix.to_string();
        let tags = [
            dir.join(format!("{prefix}{}.service_tag", "9a".repeat(20))),
            dir.join(format!("{prefix}{}.port_tag", 79228337336188181008147818352u128)),
        ];
        for tag in &tags {
            plant(tag, b"", 0o600, Duration::ZERO);
        }
        plant(&context, &[0xab; 16], 0o400, Duration::ZERO);
        plant(&owner_lock, b"", 0o600, Duration::ZERO);
        plant(&state, b"", 0o600, Duration::ZERO);
        assert_eq!(listed_as(&id), Some("dead"), "planted as iceoryx2 sees a dead node");
        if let Some(NodeState::Dead(v)) = node_state(&id) {
            // iceoryx2 alone (as every node made on the machine tries): it cannot
            assert!(v.try_remove_stale_resources().is_err());
            assert!(dir.exists(), "a locked tag keeps iceoryx2 from removing the node");
        }

        cleanup_dead(&namespace("halftag")).unwrap();
        assert!(!dir.exists(), "the node's directory is removed");
        for path in tags.iter().chain([&context, &owner_lock, &state]) {
            assert!(!path.exists(), "{} is removed", path.display());
        }
    }

    #[test]
    fn a_node_killed_before_its_monitor_started_is_removed_once_old_and_a_live_one_never() {
        let _lock = machine_cleanup();
        let ns = namespace("unstarted");
        let t = iox(&ns);
        let _sub = t.subscriber("frames", OPTS).unwrap();
        let prefix = Config::global_config().global.prefix.to_string();
        let details = format!("{prefix}node.details");
        // what a process killed between writing its node's details and starting its monitor
        // leaves: old (a monitor being started, and none at all) and young
        let plant_node = |test: u32, monitor: bool, age: Duration| {
            let id = node_id(test);
            let dir = node_dir().join(&id);
            std::fs::create_dir_all(&dir).unwrap();
            plant(&dir.join(&details), b"name = \"x\"\n", 0o400, age);
            let [context, owner_lock, _] = monitor_files(&id);
            if monitor {
                plant(&context, b"", 0o200, age);
                plant(&owner_lock, b"", 0o600, age);
            }
            backdate(&dir, 0o750, age);
            (id, dir)
        };
        let (starting, starting_dir) = plant_node(2, true, ORPHAN_AGE * 2);
        let (bare, bare_dir) = plant_node(3, false, ORPHAN_AGE * 2);
        let (young, young_dir) = plant_node(4, true, Duration::ZERO);
        for id in [&starting, &bare, &young] {
            assert_eq!(listed_as(id), None, "iceoryx2 does not list a node whose monitor never started");
        }
        // a live node, its files made to look as old
        let mut live = None;
        Node::<Svc>::list(Config::global_config(), |s| {
            if let NodeState::Alive(v) = &s {
                if v.details().as_ref().is_some_and(|d| d.name().as_str() == ns) {
                    live = Some(v.id().value().to_string());
                }
            }
            CallbackProgression::Continue
        })
        .unwrap();
        let live = live.expect("this test's own node is alive");
        let live_dir = node_dir().join(&live);
        for entry in std::fs::read_dir(&live_dir).unwrap() {
            let path = entry.unwrap().path();
            let mode = std::fs::metadata(&path).unwrap().permissions().mode();
            backdate(&path, mode, ORPHAN_AGE * 2);
        }

        remove_unstarted_nodes().unwrap();
        for (id, dir) in [(&starting, &starting_dir), (&bare, &bare_dir)] {
            assert!(!dir.exists(), "an old unstarted node is removed");
            assert!(monitor_files(id).iter().all(|p| !p.exists()), "and its monitor files");
        }
        assert!(young_dir.join(&details).exists(), "a young one may still be starting its monitor");
        assert!(live_dir.join(&details).exists(), "a live node is never removed");
        assert_eq!(listed_as(&live), Some("alive"));
        std::fs::remove_dir_all(&young_dir).unwrap();
        for path in monitor_files(&young) {
            let _ = std::fs::remove_file(path);
        }
    }
}
