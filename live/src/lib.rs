//! The live view: a Foxglove WebSocket server fed through a bounded queue that drops, never
//! blocks.
//!
//! A run's recorder hands every message it writes to the MCAP file to a [`LiveTap`] as well. The
//! tap's [`LiveTap::offer`] never waits: a message for a topic no client watches is counted and
//! left (the common case, and nearly free: one atomic load); a watched one is copied into a
//! bounded queue, or counted as dropped when the queue is full. A [`LiveServer`] owns a small
//! tokio runtime (one worker) that drains the queue every few milliseconds into Foxglove's own
//! WebSocket server (the `foxglove` crate), which sends each client what it subscribed to.
//!
//! - [`LiveServer::start`] binds the address (port 0: one the kernel picks, see
//!   [`LiveServer::addr`]) and fails with [`LiveStartError::Bind`] naming it when it is taken.
//! - [`LiveOptions`] sets the queue's capacity, the server's per-client backlog, the drain period,
//!   and the core every thread of the server is pinned to (always at SCHED_OTHER), so the server
//!   stays off the cores of the real-time loops. [`LiveServer::threads`] says what the kernel
//!   reports for them.
//! - [`LiveTap::channel`] announces a channel (topic, schema name and jsonschema bytes; messages
//!   are JSON); clients see it advertised and may subscribe.
//! - [`LiveServer::stop`] hands over what is queued, closes the connections and returns the
//!   counters ([`LiveStats`]).
//!
//! [`client::LiveClient`] is a small blocking client of the same protocol, for tests and checks.
//!
//! ```no_run
//! use rig_live::{LiveOptions, LiveServer};
//! let server = LiveServer::start("127.0.0.1:8765".parse().unwrap(), &LiveOptions::default())?;
//! let tap = server.tap();
//! let state = tap.channel("/plant/state", "rig.PlantState", br#"{"type":"object"}"#);
//! tap.offer(&state, 1_700_000_000_000_000_000, br#"{"seq":1}"#);
//! let stats = server.stop();
//! println!("{} offered, {} sent, {} dropped", stats.offered, stats.sent, stats.dropped);
//! # Ok::<(), rig_live::LiveStartError>(())
//! ```
//!
//! Panics: none on purpose; a client that misbehaves is the server's to drop.

#![warn(missing_docs)]

pub mod client;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use foxglove::websocket::ServerListener;
use foxglove::{ChannelBuilder, Context, FoxgloveError, PartialMetadata, RawChannel, Schema, WebSocketServer};

/// How a [`LiveServer`] is set up. `Default` plus `with_*` setters.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveOptions {
    queue_capacity: usize,
    client_backlog: usize,
    drain_period: Duration,
    core: Option<usize>,
}

impl Default for LiveOptions {
    fn default() -> Self {
        Self { queue_capacity: 4096, client_backlog: 4096, drain_period: Duration::from_millis(5), core: None }
    }
}

impl LiveOptions {
    /// Messages the queue between the producer and the server holds (at least 1; default 4096,
    /// half a second of the rig's traffic). Past it, [`LiveTap::offer`] drops.
    pub fn with_queue_capacity(mut self, n: usize) -> Self {
        self.queue_capacity = n.max(1);
        self
    }

    /// Messages the server keeps per client before it drops that client's oldest (default 4096).
    /// Drops there are the `foxglove` crate's and are not counted in [`LiveStats`].
    pub fn with_client_backlog(mut self, n: usize) -> Self {
        self.client_backlog = n.max(1);
        self
    }

    /// How often the server takes what is queued (default 5 ms: the producer never wakes it).
    pub fn with_drain_period(mut self, d: Duration) -> Self {
        self.drain_period = d.max(Duration::from_micros(100));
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
    /// The `foxglove` server refused to start for another reason.
    #[error("the live view on {addr} did not start: {message}")]
    Server {
        /// The address asked for.
        addr: SocketAddr,
        /// The `foxglove` crate's error.
        message: String,
    },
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
    /// Handed to the server for the clients subscribed to their topic.
    pub sent: u64,
    /// Clients that connected.
    pub clients_seen: u64,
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
    tap: LiveTap,
    runtime: Option<tokio::runtime::Runtime>,
    server: Option<foxglove::WebSocketServerHandle>,
    bridge: Option<tokio::task::JoinHandle<()>>,
}

/// The producer's handle: announces channels and offers messages, never blocking. Clones share
/// the server's queue and counters.
#[derive(Clone)]
pub struct LiveTap {
    shared: Arc<Shared>,
    data: SyncSender<Item>,
    registrations: tokio::sync::mpsc::UnboundedSender<Registration>,
}

/// One announced channel, for [`LiveTap::offer`].
#[derive(Clone)]
pub struct LiveChannel(Arc<Slot>);

impl LiveChannel {
    /// The channel's topic.
    pub fn topic(&self) -> &str {
        &self.0.topic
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

/// A channel: its topic, and the server's channel once the server has created it.
struct Slot {
    topic: String,
    raw: OnceLock<Arc<RawChannel>>,
}

struct Registration {
    slot: Arc<Slot>,
    schema_name: String,
    schema: Vec<u8>,
}

struct Item {
    slot: Arc<Slot>,
    log_time_ns: u64,
    payload: Vec<u8>,
}

#[derive(Default)]
struct Shared {
    offered: AtomicU64,
    unwatched: AtomicU64,
    dropped: AtomicU64,
    sent: AtomicU64,
    clients_seen: AtomicU64,
    /// Clients connected now: with none, the bridge does not tick at all.
    clients_now: AtomicU64,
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
            clients_seen: self.clients_seen.load(Ordering::Relaxed),
        }
    }
}

/// Counts the clients, and wakes the bridge when the first comes.
struct Clients(Arc<Shared>);

impl ServerListener for Clients {
    fn on_client_connect(&self) {
        self.0.clients_seen.fetch_add(1, Ordering::Relaxed);
        self.0.clients_now.fetch_add(1, Ordering::Relaxed);
        self.0.wake.notify_one();
    }
    fn on_client_disconnect(&self) {
        self.0.clients_now.fetch_sub(1, Ordering::Relaxed);
    }
}

impl LiveServer {
    /// Starts the server on `addr` and its runtime (one worker thread, pinned as `options` say).
    pub fn start(addr: SocketAddr, options: &LiveOptions) -> Result<Self, LiveStartError> {
        let shared = Arc::new(Shared::default());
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
        let context = Context::new();
        // An IPv6 host goes in brackets: the crate binds `format!("{host}:{port}")`.
        let host = match addr {
            SocketAddr::V4(a) => a.ip().to_string(),
            SocketAddr::V6(a) => format!("[{}]", a.ip()),
        };
        let server = WebSocketServer::new()
            .name("rig")
            .context(&context)
            .bind(host, addr.port())
            .message_backlog_size(options.client_backlog)
            .listener(Arc::new(Clients(shared.clone())));
        // Started from inside our runtime, the server spawns its tasks there, never on the
        // crate's own default runtime (a thread per core, unpinned).
        let handle = runtime.block_on(server.start()).map_err(|e| match e {
            FoxgloveError::Bind(source) => LiveStartError::Bind { addr, source },
            other => LiveStartError::Server { addr, message: other.to_string() },
        })?;
        let bound = SocketAddr::new(addr.ip(), handle.port());
        let (data, data_rx) = std::sync::mpsc::sync_channel(options.queue_capacity);
        let (registrations, reg_rx) = tokio::sync::mpsc::unbounded_channel();
        let bridge = runtime.spawn(bridge(
            shared.clone(),
            context,
            reg_rx,
            data_rx,
            options.drain_period,
            options.queue_capacity,
        ));
        let tap = LiveTap { shared: shared.clone(), data, registrations };
        Ok(Self { addr: bound, shared, tap, runtime: Some(runtime), server: Some(handle), bridge: Some(bridge) })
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

    /// Hands over what is queued, closes every connection (waiting up to a second) and stops
    /// the runtime. Offers after this are counted as dropped.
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
        if let Some(server) = self.server.take() {
            let closing = server.stop();
            let _ = runtime.block_on(async { tokio::time::timeout(Duration::from_secs(1), closing.wait()).await });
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
    /// Announces a channel of JSON messages with a jsonschema named `schema_name`; clients see it
    /// advertised at once. Never blocks (announcements have their own unbounded queue: channels
    /// are few).
    pub fn channel(&self, topic: &str, schema_name: &str, schema: &[u8]) -> LiveChannel {
        let slot = Arc::new(Slot { topic: topic.to_string(), raw: OnceLock::new() });
        let _ = self.registrations.send(Registration {
            slot: slot.clone(),
            schema_name: schema_name.to_string(),
            schema: schema.to_vec(),
        });
        LiveChannel(slot)
    }

    /// Offers one message (its JSON bytes) with its log time, ns since the Unix epoch. Never
    /// blocks: see [`Offered`].
    pub fn offer(&self, channel: &LiveChannel, log_time_ns: u64, payload: &[u8]) -> Offered {
        let s = &self.shared;
        s.offered.fetch_add(1, Ordering::Relaxed);
        if !channel.0.raw.get().is_some_and(|raw| raw.has_sinks()) {
            s.unwatched.fetch_add(1, Ordering::Relaxed);
            return Offered::Unwatched;
        }
        let item = Item { slot: channel.0.clone(), log_time_ns, payload: payload.to_vec() };
        match self.data.try_send(item) {
            Ok(()) => Offered::Queued,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                s.dropped.fetch_add(1, Ordering::Relaxed);
                Offered::Dropped
            }
        }
    }
}

/// The server side of the queue: creates each announced channel as it comes; while a client is
/// connected, every `period` (and at once when stopping) hands over at most `batch` queued
/// messages, so a producer faster than the server cannot hold it. With no client nothing can be
/// queued (nothing is watched), so it sleeps until one connects: no wake-ups beside the loops.
async fn bridge(
    shared: Arc<Shared>,
    context: Arc<Context>,
    mut registrations: tokio::sync::mpsc::UnboundedReceiver<Registration>,
    data: Receiver<Item>,
    period: Duration,
    batch: usize,
) {
    let register = |r: Registration| {
        let built = ChannelBuilder::new(r.slot.topic.clone())
            .context(&context)
            .message_encoding("json")
            .schema(Schema::new(r.schema_name, "jsonschema", r.schema))
            .build_raw();
        if let Ok(raw) = built {
            let _ = r.slot.raw.set(raw);
        }
    };
    let mut tick = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        let idle = shared.clients_now.load(Ordering::Relaxed) == 0;
        let ticked = tokio::select! {
            _ = tick.tick(), if !idle => true,
            Some(r) = registrations.recv() => {
                register(r);
                false
            }
            () = shared.wake.notified() => false,
        };
        // Read before draining: whatever was offered before stop() is handed over below.
        let stopping = shared.stop.load(Ordering::Acquire);
        if !ticked && !stopping {
            continue;
        }
        while let Ok(r) = registrations.try_recv() {
            register(r);
        }
        for item in data.try_iter().take(if stopping { usize::MAX } else { batch }) {
            match item.slot.raw.get() {
                Some(raw) if raw.has_sinks() => {
                    raw.log_with_meta(&item.payload, PartialMetadata::with_log_time(item.log_time_ns));
                    shared.sent.fetch_add(1, Ordering::Relaxed);
                }
                // The last subscriber left while it was queued.
                _ => {
                    shared.unwatched.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        if stopping {
            // Offers from now on find the queue closed and count as dropped.
            return;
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
