//! The live view: a Foxglove WebSocket server fed through a bounded queue that drops, never
//! blocks.
//!
//! A run's recorder hands every message it writes to the MCAP file to a [`LiveTap`] as well. The
//! tap's [`LiveTap::offer`] never waits: a message for a topic no client watches is counted and
//! left (the common case, and nearly free: one atomic load); a watched one is copied into a
//! bounded queue, or counted as dropped when the queue is full. A [`LiveServer`] owns a small
//! tokio runtime (one worker) that drains the queue every few milliseconds and sends each client
//! what it subscribed to, over the Foxglove WebSocket protocol ([`protocol`]) under either of its
//! names, `foxglove.websocket.v1` (Lichtblick, `@foxglove/ws-protocol`) and `foxglove.sdk.v1`
//! (current Foxglove apps), with time messages so the app's clock follows the run.
//!
//! - [`LiveServer::start`] binds the address (port 0: one the kernel picks, see
//!   [`LiveServer::addr`]) and fails with [`LiveStartError::Bind`] naming it when it is taken.
//! - [`LiveOptions`] sets the queue's capacity, the per-client backlog, the drain period, how
//!   long a client may stall, how many may connect, and the core every thread of the server is
//!   pinned to (always at SCHED_OTHER), so the server stays off the cores of the real-time loops.
//!   [`LiveServer::threads`] says what the kernel reports for them.
//! - [`LiveTap::channel`] announces a channel (topic, encodings, schema: any encoding, advertised
//!   as given); clients see it advertised and may subscribe. [`LiveTap::remove`] unadvertises it.
//!   [`LiveTap::latched_channel`] keeps a channel's newest message for clients that subscribe
//!   later (a late client gets `/tf_static`, which is sent once).
//! - [`LiveServer::stop`] hands over what is queued, closes the connections and returns the
//!   counters ([`LiveStats`]).
//!
//! [`client::LiveClient`] is a small blocking client of the same protocol, for tests and checks.
//!
//! ```no_run
//! use rig_live::{ChannelSpec, LiveOptions, LiveServer};
//! let server = LiveServer::start("127.0.0.1:8765".parse().unwrap(), &LiveOptions::default())?;
//! let tap = server.tap();
//! let schema = br#"{"type":"object"}"#;
//! let spec = ChannelSpec { topic: "/plant/state", message_encoding: "json", schema_name: "rig.PlantState", schema_encoding: "jsonschema", schema };
//! let state = tap.channel(&spec).expect("a text schema");
//! tap.offer(&state, 1_700_000_000_000_000_000, br#"{"seq":1}"#);
//! let stats = server.stop();
//! println!("{} offered, {} sent, {} dropped", stats.offered, stats.sent, stats.dropped);
//! # Ok::<(), rig_live::LiveStartError>(())
//! ```
//!
//! Panics: none on purpose; a client that misbehaves or stalls is dropped.

#![warn(missing_docs)]

pub mod client;
pub mod protocol;
mod server;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

pub use protocol::{ChannelError, Subprotocol};
use server::{Announcement, Hub, Item, SessionRules, Slot};

/// How a [`LiveServer`] is set up. `Default` plus `with_*` setters.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveOptions {
    queue_capacity: usize,
    client_backlog: usize,
    drain_period: Duration,
    stall_limit: Duration,
    max_clients: usize,
    core: Option<usize>,
}

impl Default for LiveOptions {
    fn default() -> Self {
        Self {
            queue_capacity: 4096,
            client_backlog: 4096,
            drain_period: Duration::from_millis(5),
            stall_limit: Duration::from_secs(5),
            max_clients: 8,
            core: None,
        }
    }
}

impl LiveOptions {
    /// Messages the queue between the producer and the server holds (at least 1; default 4096,
    /// half a second of the rig's traffic). Past it, [`LiveTap::offer`] drops.
    pub fn with_queue_capacity(mut self, n: usize) -> Self {
        self.queue_capacity = n.max(1);
        self
    }

    /// Frames (messages, time messages, announcements) queued per client before that client
    /// loses messages (default 4096; counted in [`LiveStats::lagged`]).
    pub fn with_client_backlog(mut self, n: usize) -> Self {
        self.client_backlog = n.max(1);
        self
    }

    /// How often the server takes what is queued (default 5 ms: the producer never wakes it).
    pub fn with_drain_period(mut self, d: Duration) -> Self {
        self.drain_period = d.max(Duration::from_micros(100));
        self
    }

    /// How long a client may leave the server's writes waiting (its socket full: it does not
    /// read) before it is dropped; also the limit on its handshake (default 5 s).
    pub fn with_stall_limit(mut self, d: Duration) -> Self {
        self.stall_limit = d.max(Duration::from_millis(10));
        self
    }

    /// Clients served at once (at least 1, default 8); more are refused with HTTP 503.
    pub fn with_max_clients(mut self, n: usize) -> Self {
        self.max_clients = n.max(1);
        self
    }

    /// Pin every thread of the server to this core (default: where the caller's threads may run).
    pub fn with_core(mut self, core: Option<usize>) -> Self {
        self.core = core;
        self
    }

    /// The queue's capacity.
    pub fn queue_capacity(&self) -> usize {
        self.queue_capacity
    }
}

/// Why a [`LiveServer`] did not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveStartError {
    /// The address is taken (another server, another run) or not this machine's.
    #[error("the live view cannot listen on {addr}: {source}")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// What the kernel said.
        source: std::io::Error,
    },
    /// The server's runtime could not be built (out of threads or memory).
    #[error("the live view cannot start its runtime: {0}")]
    Runtime(std::io::Error),
}

/// The server's counters. `offered = unwatched + dropped + sent` once the server has stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LiveStats {
    /// Messages offered to the tap.
    pub offered: u64,
    /// Offered while no client was subscribed to their topic: left, not queued.
    pub unwatched: u64,
    /// Watched, but the queue was full (or the server had stopped): dropped, not queued.
    pub dropped: u64,
    /// Handed to the clients subscribed to their topic.
    pub sent: u64,
    /// Copies of sent messages a client's full backlog could not take: lost for that (slow)
    /// client alone.
    pub lagged: u64,
    /// Clients that connected (refused handshakes are not counted).
    pub clients_seen: u64,
    /// Clients dropped: they sent what is not the protocol, or stalled past the limit.
    pub clients_dropped: u64,
}

/// What the kernel reports for one of the server's threads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ThreadInEffect {
    /// Kernel thread id.
    pub tid: i32,
    /// Cores the thread may run on.
    pub cores: Vec<usize>,
    /// Scheduling policy (`SCHED_OTHER`, `SCHED_FIFO`, ...).
    pub policy: String,
}

/// A running live server. Dropping it without [`LiveServer::stop`] stops it too.
pub struct LiveServer {
    addr: SocketAddr,
    shared: Arc<Shared>,
    hub: Arc<Hub>,
    tap: LiveTap,
    runtime: Option<tokio::runtime::Runtime>,
    bridge: Option<tokio::task::JoinHandle<()>>,
    acceptor: Option<(tokio::task::JoinHandle<()>, tokio::sync::watch::Sender<bool>)>,
}

/// The producer's handle: announces channels and offers messages, never blocking. Clones share
/// the server's queue and counters.
#[derive(Clone)]
pub struct LiveTap {
    shared: Arc<Shared>,
    data: SyncSender<Item>,
    announcements: tokio::sync::mpsc::UnboundedSender<Announcement>,
}

/// A channel to announce: what a client needs to decode its messages, as the log declares it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChannelSpec<'a> {
    /// Topic.
    pub topic: &'a str,
    /// Message encoding (`protobuf`, `json`, ...).
    pub message_encoding: &'a str,
    /// Schema name (`rig.PlantState`, `foxglove.FrameTransform`, ...).
    pub schema_name: &'a str,
    /// Schema encoding (`protobuf`: a binary FileDescriptorSet; `jsonschema`, ...).
    pub schema_encoding: &'a str,
    /// The schema's bytes.
    pub schema: &'a [u8],
}

/// One announced channel, for [`LiveTap::offer`].
#[derive(Clone)]
pub struct LiveChannel(Arc<Slot>);

impl LiveChannel {
    /// The channel's topic.
    pub fn topic(&self) -> &str {
        &self.0.topic
    }

    /// The channel's id on the wire (what clients see advertised).
    pub fn id(&self) -> u64 {
        self.0.id
    }
}

/// What became of one [`LiveTap::offer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offered {
    /// No client subscribed to the topic (or it is not advertised yet): left.
    Unwatched,
    /// In the queue.
    Queued,
    /// The queue was full, or the server had stopped: dropped.
    Dropped,
}

#[derive(Default)]
struct Shared {
    offered: AtomicU64,
    unwatched: AtomicU64,
    dropped: AtomicU64,
    sent: AtomicU64,
    lagged: AtomicU64,
    clients_seen: AtomicU64,
    clients_dropped: AtomicU64,
    /// Clients connected now: with none, the bridge does not tick at all.
    clients_now: AtomicU64,
    /// The newest log time offered: the clock the time messages carry.
    newest_log_time_ns: AtomicU64,
    next_channel: AtomicU64,
    stop: AtomicBool,
    /// Wakes the bridge at once (to stop, or because a client came).
    wake: tokio::sync::Notify,
    /// Kernel ids of the runtime's threads, recorded as each starts.
    threads: Mutex<Vec<i32>>,
}

impl Shared {
    fn stats(&self) -> LiveStats {
        LiveStats {
            offered: self.offered.load(Ordering::Relaxed),
            unwatched: self.unwatched.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
            sent: self.sent.load(Ordering::Relaxed),
            lagged: self.lagged.load(Ordering::Relaxed),
            clients_seen: self.clients_seen.load(Ordering::Relaxed),
            clients_dropped: self.clients_dropped.load(Ordering::Relaxed),
        }
    }
}

impl LiveServer {
    /// Starts the server on `addr` and its runtime (one worker thread, pinned as `options` say).
    pub fn start(addr: SocketAddr, options: &LiveOptions) -> Result<Self, LiveStartError> {
        let shared = Arc::new(Shared { next_channel: AtomicU64::new(1), ..Default::default() });
        let on_start = shared.clone();
        let core = options.core;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .max_blocking_threads(1)
            .thread_name("rig-live")
            .enable_all()
            .on_thread_start(move || place_this_thread(core, &on_start))
            .build()
            .map_err(LiveStartError::Runtime)?;
        let listener = runtime
            .block_on(tokio::net::TcpListener::bind(addr))
            .map_err(|source| LiveStartError::Bind { addr, source })?;
        let bound = listener.local_addr().map_err(|source| LiveStartError::Bind { addr, source })?;
        let started_ns = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        let rules = Arc::new(SessionRules {
            name: "rig".to_string(),
            // A client that sees another session id knows the server restarted.
            session_id: started_ns.to_string(),
            backlog: options.client_backlog,
            stall_limit: options.stall_limit,
            max_clients: options.max_clients,
        });
        let hub = Arc::new(Hub::default());
        let (data, data_rx) = std::sync::mpsc::sync_channel(options.queue_capacity);
        let (announcements, announcements_rx) = tokio::sync::mpsc::unbounded_channel();
        let bridge = runtime.spawn(server::bridge(
            shared.clone(),
            hub.clone(),
            announcements_rx,
            data_rx,
            options.drain_period,
            options.queue_capacity,
        ));
        let (stop, stop_rx) = tokio::sync::watch::channel(false);
        let acceptor = runtime.spawn(server::accept(listener, hub.clone(), shared.clone(), rules, stop_rx));
        let tap = LiveTap { shared: shared.clone(), data, announcements };
        Ok(Self {
            addr: bound,
            shared,
            hub,
            tap,
            runtime: Some(runtime),
            bridge: Some(bridge),
            acceptor: Some((acceptor, stop)),
        })
    }

    /// The address the server listens on (with the port the kernel chose for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The URL a Foxglove client opens.
    pub fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }

    /// A producer handle.
    pub fn tap(&self) -> LiveTap {
        self.tap.clone()
    }

    /// The counters so far.
    pub fn stats(&self) -> LiveStats {
        self.shared.stats()
    }

    /// What the kernel reports for each of the server's threads.
    pub fn threads(&self) -> Vec<ThreadInEffect> {
        let tids = self.shared.threads.lock().map(|t| t.clone()).unwrap_or_default();
        tids.into_iter().filter_map(thread_in_effect).collect()
    }

    /// Hands over what is queued, closes every connection once its client was sent what was
    /// queued for it (waiting up to a second) and stops the runtime. Offers after this are
    /// left or dropped, as counted.
    pub fn stop(mut self) -> LiveStats {
        self.shutdown();
        self.shared.stats()
    }

    fn shutdown(&mut self) {
        let Some(runtime) = self.runtime.take() else { return };
        self.shared.stop.store(true, Ordering::Release);
        self.shared.wake.notify_one();
        if let Some(bridge) = self.bridge.take() {
            let _ = runtime.block_on(bridge);
        }
        // The clients' queues close: each task writes what is left, then closes its connection.
        self.hub.close();
        if let Some((acceptor, stop)) = self.acceptor.take() {
            let _ = stop.send(true);
            let _ = runtime.block_on(acceptor);
        }
        runtime.shutdown_timeout(Duration::from_millis(500));
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

impl LiveTap {
    /// Announces a channel; clients see it advertised exactly as given (a binary schema,
    /// `protobuf` or `flatbuffer`, travels base64-encoded, as the protocol says). Never blocks
    /// (announcements have their own unbounded queue: channels are few). Fails only for a text
    /// schema encoding whose schema is not UTF-8.
    pub fn channel(&self, spec: &ChannelSpec) -> Result<LiveChannel, ChannelError> {
        self.announce(spec, false)
    }

    /// Announces a latched channel: as [`LiveTap::channel`], and its newest message is kept and
    /// sent to each client the moment it subscribes, however late (ROS's latched topics). For
    /// what is sent once and holds for the whole run, such as `/tf_static`.
    pub fn latched_channel(&self, spec: &ChannelSpec) -> Result<LiveChannel, ChannelError> {
        self.announce(spec, true)
    }

    fn announce(&self, spec: &ChannelSpec, latched: bool) -> Result<LiveChannel, ChannelError> {
        let id = self.shared.next_channel.fetch_add(1, Ordering::Relaxed);
        let entry = protocol::ChannelEntry {
            id,
            topic: spec.topic,
            message_encoding: spec.message_encoding,
            schema_name: spec.schema_name,
            schema_encoding: spec.schema_encoding,
            schema: spec.schema,
        }
        .to_json()?;
        let slot = Arc::new(Slot {
            id,
            topic: spec.topic.to_string(),
            watchers: AtomicUsize::new(0),
            latched: latched.then(|| Mutex::new(None)),
        });
        let _ = self.announcements.send(Announcement::Add(slot.clone(), entry));
        Ok(LiveChannel(slot))
    }

    /// Unadvertises a channel: clients are told it is gone and their subscriptions to it end.
    pub fn remove(&self, channel: &LiveChannel) {
        let _ = self.announcements.send(Announcement::Remove(channel.0.id));
    }

    /// Offers one message (its bytes, in the channel's encoding) with its log time, ns since the
    /// Unix epoch. Never blocks: see [`Offered`].
    pub fn offer(&self, channel: &LiveChannel, log_time_ns: u64, payload: &[u8]) -> Offered {
        let s = &self.shared;
        s.offered.fetch_add(1, Ordering::Relaxed);
        s.newest_log_time_ns.fetch_max(log_time_ns, Ordering::Relaxed);
        if let Some(latest) = &channel.0.latched {
            // Rare (a latched channel holds what is sent once): a lock is fine here.
            *latest.lock().unwrap_or_else(|e| e.into_inner()) = Some((log_time_ns, Arc::from(payload)));
        }
        if channel.0.watchers.load(Ordering::Relaxed) == 0 {
            s.unwatched.fetch_add(1, Ordering::Relaxed);
            return Offered::Unwatched;
        }
        let item = Item { slot: channel.0.clone(), log_time_ns, payload: Arc::from(payload) };
        match self.data.try_send(item) {
            Ok(()) => Offered::Queued,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                s.dropped.fetch_add(1, Ordering::Relaxed);
                Offered::Dropped
            }
        }
    }
}

/// Runs first on every thread of the server's runtime: pin it, keep it at SCHED_OTHER (a
/// thread inherits its creator's policy, and the server must never compete with the loops),
/// and remember its id so [`LiveServer::threads`] can ask the kernel about it.
fn place_this_thread(core: Option<usize>, shared: &Shared) {
    if let Some(core) = core {
        // A refusal leaves the thread where it was; `threads()` shows it.
        let _ = core_affinity::set_for_current(core_affinity::CoreId { id: core });
    }
    // SAFETY: plain calls on the calling thread with a valid parameter block.
    unsafe {
        let param = libc::sched_param { sched_priority: 0 };
        libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param);
    }
    // SAFETY: plain query.
    let tid = unsafe { libc::gettid() };
    if let Ok(mut t) = shared.threads.lock() {
        t.push(tid);
    }
}

fn thread_in_effect(tid: i32) -> Option<ThreadInEffect> {
    // SAFETY: queries of a thread of this process by id, into a zeroed set.
    let (cores, policy) = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return None; // the thread has ended
        }
        let cores = (0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect();
        (cores, libc::sched_getscheduler(tid))
    };
    let policy = match policy {
        libc::SCHED_OTHER => "SCHED_OTHER",
        libc::SCHED_FIFO => "SCHED_FIFO",
        libc::SCHED_RR => "SCHED_RR",
        libc::SCHED_BATCH => "SCHED_BATCH",
        libc::SCHED_IDLE => "SCHED_IDLE",
        _ => "unknown",
    };
    Some(ThreadInEffect { tid, cores, policy: policy.to_string() })
}
