//! The server's side: the hub that knows every channel and client, the bridge that takes what
//! the producer queued and hands each client what it subscribed to, and one task per client
//! that speaks the protocol ([`crate::protocol`]) over its WebSocket.
//!
//! Everything here runs on the server's one worker thread. The producer only touches the queue
//! and each channel's count of watchers (an atomic), never the hub's lock.

use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request as HttpRequest, Response};
use tokio_tungstenite::tungstenite::http::{HeaderValue, StatusCode};
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::{Message, Utf8Bytes};

use crate::Shared;
use crate::protocol::{self, Level, Request, Subprotocol};

/// A channel the producer announced: its id on the wire, its topic, and how many clients
/// subscribed to it now (what [`crate::LiveTap::offer`] reads).
pub(crate) struct Slot {
    pub(crate) id: u64,
    pub(crate) topic: String,
    pub(crate) watchers: AtomicUsize,
    /// A latched channel's newest message (log time, bytes), sent to each client as it
    /// subscribes; `None` for a channel that is not latched.
    pub(crate) latched: Option<Mutex<Option<Latched>>>,
}

/// A latched channel's newest message: its log time and bytes.
pub(crate) type Latched = (u64, Arc<[u8]>);

impl Slot {
    /// The newest message of a latched channel, if it has one yet.
    fn latest(&self) -> Option<Latched> {
        self.latched.as_ref()?.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

/// A change to the channel list, from the producer.
pub(crate) enum Announcement {
    /// A new channel, with its `advertise` entry.
    Add(Arc<Slot>, Value),
    /// A channel gone.
    Remove(u64),
}

/// One offered message in the queue.
pub(crate) struct Item {
    pub(crate) slot: Arc<Slot>,
    pub(crate) log_time_ns: u64,
    /// Shared by every client it goes to.
    pub(crate) payload: Arc<[u8]>,
}

/// What a client's task writes, in order.
enum Out {
    Text(String),
    Message { subscription: u32, log_time_ns: u64, payload: Arc<[u8]> },
    Time(u64),
}

/// How each client is served.
#[derive(Debug, Clone)]
pub(crate) struct SessionRules {
    pub(crate) name: String,
    pub(crate) session_id: String,
    /// Frames queued per client before it loses messages.
    pub(crate) backlog: usize,
    /// How long a write may wait on a client (its socket full) before the client is dropped;
    /// also the limit on its handshake.
    pub(crate) stall_limit: Duration,
    pub(crate) max_clients: usize,
}

/// A time message goes out when the clock it carries moved at least this far: the app's clock
/// then follows the run within a millisecond, with at most one time message per millisecond
/// of the run.
const TIME_STEP_NS: u64 = 1_000_000;

/// At most this many queued frames are written before a flush, so a busy client still reads
/// its requests.
const WRITE_BATCH: usize = 256;

/// The largest message a client may send (its requests are small JSON).
const MAX_CLIENT_MESSAGE: usize = 1 << 20;

/// What the server knows of its channels and clients.
#[derive(Default)]
pub(crate) struct Hub {
    state: Mutex<HubState>,
}

#[derive(Default)]
struct HubState {
    channels: BTreeMap<u64, (Arc<Slot>, Value)>,
    clients: HashMap<u64, Client>,
    next_client: u64,
    closed: bool,
}

struct Client {
    out: mpsc::Sender<Out>,
    /// Channel id to this client's subscription id.
    subscriptions: HashMap<u64, u32>,
    /// The clock of the last time message it was sent.
    clock_ns: u64,
}

impl Client {
    /// Queues a frame; false when the client's backlog is full (it lags) or it is gone.
    fn push(&self, out: Out) -> bool {
        self.out.try_send(out).is_ok()
    }

    /// Queues a time message first when the clock moved a step.
    fn advance_clock(&mut self, time_ns: u64) {
        if time_ns >= self.clock_ns.saturating_add(TIME_STEP_NS) && self.push(Out::Time(time_ns)) {
            self.clock_ns = time_ns;
        }
    }
}

impl Hub {
    fn state(&self) -> MutexGuard<'_, HubState> {
        // A panic while holding it would be a bug of this module; the state stays usable.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub(crate) fn announce(&self, a: Announcement) {
        let mut s = self.state();
        match a {
            Announcement::Add(slot, entry) => {
                let text = protocol::advertise([&entry]);
                for c in s.clients.values() {
                    c.push(Out::Text(text.clone()));
                }
                s.channels.insert(slot.id, (slot, entry));
            }
            Announcement::Remove(id) => {
                let Some((slot, _)) = s.channels.remove(&id) else { return };
                let text = protocol::unadvertise(&[id]);
                for c in s.clients.values_mut() {
                    if c.subscriptions.remove(&id).is_some() {
                        slot.watchers.fetch_sub(1, Ordering::Relaxed);
                    }
                    c.push(Out::Text(text.clone()));
                }
            }
        }
    }

    /// Hands each item to the clients subscribed to its channel, each message after a time
    /// message when the run's clock moved; then moves every client's clock to `newest_ns`.
    pub(crate) fn deliver(&self, items: impl Iterator<Item = Item>, newest_ns: u64, shared: &Shared) {
        let mut s = self.state();
        let (mut sent, mut unwatched, mut lagged) = (0, 0, 0);
        for item in items {
            let mut watched = false;
            for c in s.clients.values_mut() {
                let Some(&subscription) = c.subscriptions.get(&item.slot.id) else { continue };
                watched = true;
                c.advance_clock(item.log_time_ns);
                let out = Out::Message { subscription, log_time_ns: item.log_time_ns, payload: item.payload.clone() };
                if !c.push(out) {
                    lagged += 1;
                }
            }
            // Not watched: the last subscriber left while it was queued.
            if watched { sent += 1 } else { unwatched += 1 }
        }
        for c in s.clients.values_mut() {
            c.advance_clock(newest_ns);
        }
        shared.sent.fetch_add(sent, Ordering::Relaxed);
        shared.unwatched.fetch_add(unwatched, Ordering::Relaxed);
        shared.lagged.fetch_add(lagged, Ordering::Relaxed);
    }

    /// A new client: its id and its first messages (serverInfo, every channel so far), or
    /// `None` once the server closes. Taken under the lock, so no announcement falls between.
    fn join(&self, out: mpsc::Sender<Out>, rules: &SessionRules) -> Option<(u64, Vec<String>)> {
        let mut s = self.state();
        if s.closed {
            return None;
        }
        let mut hello = vec![protocol::server_info(&rules.name, &rules.session_id)];
        if !s.channels.is_empty() {
            hello.push(protocol::advertise(s.channels.values().map(|(_, entry)| entry)));
        }
        let id = s.next_client;
        s.next_client += 1;
        s.clients.insert(id, Client { out, subscriptions: HashMap::new(), clock_ns: 0 });
        Some((id, hello))
    }

    /// The client is gone: its subscriptions no longer count.
    fn leave(&self, id: u64) {
        let mut s = self.state();
        let Some(c) = s.clients.remove(&id) else { return };
        for channel in c.subscriptions.keys() {
            if let Some((slot, _)) = s.channels.get(channel) {
                slot.watchers.fetch_sub(1, Ordering::Relaxed);
            }
        }
    }

    /// Every client leaves: their tasks write what is queued for them, then close.
    pub(crate) fn close(&self) {
        let ids: Vec<u64> = {
            let mut s = self.state();
            s.closed = true;
            s.clients.keys().copied().collect()
        };
        for id in ids {
            self.leave(id);
        }
    }

    /// Acts on a client's subscribe or unsubscribe; what to tell the client, if anything.
    fn request(&self, id: u64, request: Request) -> Vec<String> {
        let mut s = self.state();
        let HubState { channels, clients, .. } = &mut *s;
        let Some(c) = clients.get_mut(&id) else { return vec![] };
        let mut replies = vec![];
        match request {
            Request::Subscribe(list) => {
                for (subscription, channel) in list {
                    let Some((slot, _)) = channels.get(&channel) else {
                        replies.push(protocol::status(
                            Level::Error,
                            &format!("subscription {subscription}: no channel {channel} is advertised"),
                        ));
                        continue;
                    };
                    if c.subscriptions.values().any(|&s| s == subscription) {
                        replies.push(protocol::status(
                            Level::Error,
                            &format!("subscription id {subscription} is in use: unsubscribe it first"),
                        ));
                    } else if let std::collections::hash_map::Entry::Vacant(free) = c.subscriptions.entry(channel) {
                        free.insert(subscription);
                        slot.watchers.fetch_add(1, Ordering::Relaxed);
                        // A latched channel's message was sent before this client came: now.
                        if let Some((log_time_ns, payload)) = slot.latest() {
                            c.advance_clock(log_time_ns);
                            c.push(Out::Message { subscription, log_time_ns, payload });
                        }
                    } else {
                        replies.push(protocol::status(
                            Level::Warning,
                            &format!("channel {channel} ({}) is subscribed already", slot.topic),
                        ));
                    }
                }
            }
            Request::Unsubscribe(list) => {
                for subscription in list {
                    let found = c.subscriptions.iter().find(|&(_, &s)| s == subscription).map(|(&ch, _)| ch);
                    match found {
                        Some(channel) => {
                            c.subscriptions.remove(&channel);
                            if let Some((slot, _)) = channels.get(&channel) {
                                slot.watchers.fetch_sub(1, Ordering::Relaxed);
                            }
                        }
                        None => replies.push(protocol::status(
                            Level::Warning,
                            &format!("no subscription {subscription} to unsubscribe"),
                        )),
                    }
                }
            }
            Request::Unsupported(op) => replies.push(protocol::status(
                Level::Warning,
                &format!("\"{op}\" is not offered: this live view only sends the run (subscribe and unsubscribe)"),
            )),
        }
        replies
    }
}

/// Takes the producer's queue: adds each announced channel as it comes; while a client is
/// connected, every `period` (and at once when stopping) hands over at most `batch` queued
/// messages, so a producer faster than the server cannot hold it. With no client nothing can be
/// queued (nothing is watched), so it sleeps until one connects: no wake-ups beside the loops.
pub(crate) async fn bridge(
    shared: Arc<Shared>,
    hub: Arc<Hub>,
    mut announcements: mpsc::UnboundedReceiver<Announcement>,
    data: Receiver<Item>,
    period: Duration,
    batch: usize,
) {
    let mut tick = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        let idle = shared.clients_now.load(Ordering::Relaxed) == 0;
        let ticked = tokio::select! {
            _ = tick.tick(), if !idle => true,
            Some(a) = announcements.recv() => {
                hub.announce(a);
                false
            }
            () = shared.wake.notified() => false,
        };
        // Read before draining: whatever was offered before stop() is handed over below.
        let stopping = shared.stop.load(std::sync::atomic::Ordering::Acquire);
        if !ticked && !stopping {
            continue;
        }
        while let Ok(a) = announcements.try_recv() {
            hub.announce(a);
        }
        // The clock read before the queue: it never runs ahead of what this tick can send.
        let newest = shared.newest_log_time_ns.load(Ordering::Relaxed);
        hub.deliver(data.try_iter().take(if stopping { usize::MAX } else { batch }), newest, &shared);
        if stopping {
            // Offers from now on find the queue closed and count as dropped.
            return;
        }
    }
}

/// Accepts connections until `stop` turns true, each served by its own task; then waits up to a
/// second for the clients' tasks (they end once [`Hub::close`] closed their queues).
pub(crate) async fn accept(
    listener: TcpListener,
    hub: Arc<Hub>,
    shared: Arc<Shared>,
    rules: Arc<SessionRules>,
    mut stop: tokio::sync::watch::Receiver<bool>,
) {
    let mut sessions = tokio::task::JoinSet::new();
    let connections = Arc::new(AtomicUsize::new(0));
    let refusing = Arc::new(AtomicUsize::new(0));
    loop {
        tokio::select! {
            accepted = listener.accept() => match accepted {
                // An accepted connection holds its place from here, before its handshake: a
                // burst of handshakes cannot all pass a check made after them (issue 26).
                Ok((stream, peer)) => match Place::take(&connections, rules.max_clients) {
                    Some(place) => {
                        sessions.spawn(session(stream, peer, hub.clone(), shared.clone(), rules.clone(), place));
                    }
                    None => {
                        if let Some(place) = Place::take(&refusing, MAX_REFUSING) {
                            sessions.spawn(refuse_full(stream, rules.max_clients, place));
                        }
                        // Past that even the refusal is not written: the connection just closes.
                    }
                },
                // Out of file descriptors, or a connection reset before it was taken: wait a
                // little rather than spin.
                Err(_) => tokio::time::sleep(Duration::from_millis(20)).await,
            },
            Some(_) = sessions.join_next(), if !sessions.is_empty() => {}
            _ = stop.changed() => break,
        }
    }
    drop(listener);
    let _ = tokio::time::timeout(Duration::from_secs(1), async { while sessions.join_next().await.is_some() {} }).await;
    sessions.abort_all();
}

/// At most this many connections past the limit are told so at once; more are closed unanswered.
const MAX_REFUSING: usize = 64;

/// A place among the connections counted against a limit, freed when dropped.
pub(crate) struct Place(Arc<AtomicUsize>);

impl Place {
    /// A place if fewer than `limit` are taken.
    pub(crate) fn take(taken: &Arc<AtomicUsize>, limit: usize) -> Option<Self> {
        taken.fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| (n < limit).then_some(n + 1)).ok()?;
        Some(Self(taken.clone()))
    }
}

impl Drop for Place {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// A connection past the limit: a fixed HTTP 503 written without reading or parsing anything
/// (no handshake work), then what the client sent is read away for a moment, so that closing does
/// not reset the connection before the client read the answer.
async fn refuse_full(mut stream: TcpStream, max_clients: usize, _place: Place) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let body = format!("this live view serves at most {max_clients} clients at once: close one and retry");
    let response = format!(
        "HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = stream.try_write(response.as_bytes());
    let _ = stream.shutdown().await;
    let mut sink = [0u8; 4096];
    let _ = tokio::time::timeout(Duration::from_millis(200), async {
        let mut left = 16 * 1024;
        while left > 0 {
            match stream.read(&mut sink).await {
                Ok(0) | Err(_) => break,
                Ok(n) => left -= n.min(left),
            }
        }
    })
    .await;
}

/// Why a client's connection ended, when it was the client's doing.
enum Ending {
    /// It closed, or the server did.
    Closed,
    /// It sent what is not the protocol, or did not read for the stall limit: dropped.
    Dropped,
}

/// One client: the handshake (one of [`Subprotocol::ALL`], or HTTP 400 saying which), then
/// its requests and what is queued for it, until either side closes.
async fn session(
    stream: TcpStream,
    _peer: SocketAddr,
    hub: Arc<Hub>,
    shared: Arc<Shared>,
    rules: Arc<SessionRules>,
    _place: Place,
) {
    let _ = stream.set_nodelay(true);
    let config = WebSocketConfig::default()
        .max_message_size(Some(MAX_CLIENT_MESSAGE))
        .max_frame_size(Some(MAX_CLIENT_MESSAGE))
        .write_buffer_size(64 * 1024)
        // Past this the writes fail: the stall limit drops such a client before.
        .max_write_buffer_size(16 << 20);
    let negotiate = move |req: &HttpRequest, mut res: Response| -> Result<Response, ErrorResponse> {
        let offered = req.headers().get_all("sec-websocket-protocol").iter().filter_map(|v| v.to_str().ok());
        let Some(chosen) = Subprotocol::negotiate(offered) else {
            return Err(refuse(StatusCode::BAD_REQUEST, protocol::refusal_text()));
        };
        res.headers_mut().insert("sec-websocket-protocol", HeaderValue::from_static(chosen.name()));
        Ok(res)
    };
    let handshake = tokio_tungstenite::accept_hdr_async_with_config(stream, negotiate, Some(config));
    let Ok(Ok(mut ws)) = tokio::time::timeout(rules.stall_limit, handshake).await else { return };
    let (out, mut queued) = mpsc::channel(rules.backlog);
    let Some((id, hello)) = hub.join(out, &rules) else { return };
    shared.clients_seen.fetch_add(1, Ordering::Relaxed);
    shared.clients_now.fetch_add(1, Ordering::Relaxed);
    shared.wake.notify_one();
    let stall = rules.stall_limit;
    let ending = async {
        for text in hello {
            if !write(&mut ws, stall, [Message::text(text)]).await {
                return Ending::Dropped;
            }
        }
        loop {
            tokio::select! {
                incoming = ws.next() => match incoming {
                    Some(Ok(Message::Text(text))) => {
                        let replies = match protocol::parse_request(text.as_str()) {
                            Ok(request) => hub.request(id, request),
                            Err(why) => {
                                let _ = write(&mut ws, stall, [Message::text(protocol::status(Level::Error, &why))]).await;
                                return Ending::Dropped;
                            }
                        };
                        if !write(&mut ws, stall, replies.into_iter().map(Message::text)).await {
                            return Ending::Dropped;
                        }
                    }
                    Some(Ok(Message::Binary(_))) => {
                        let text = protocol::status(Level::Warning, "this live view only sends: client publishing and services are not offered");
                        if !write(&mut ws, stall, [Message::text(text)]).await {
                            return Ending::Dropped;
                        }
                    }
                    // Pings are answered by the WebSocket layer itself.
                    Some(Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_))) => {}
                    Some(Ok(Message::Close(_))) | None => return Ending::Closed,
                    Some(Err(_)) => return Ending::Dropped,
                },
                first = queued.recv() => {
                    let Some(first) = first else {
                        // The server closes: everything queued was written.
                        let _ = tokio::time::timeout(stall, ws.close(None)).await;
                        return Ending::Closed;
                    };
                    let mut batch = vec![frame(first)];
                    while batch.len() < WRITE_BATCH {
                        match queued.try_recv() {
                            Ok(o) => batch.push(frame(o)),
                            Err(_) => break,
                        }
                    }
                    if !write(&mut ws, stall, batch).await {
                        return Ending::Dropped;
                    }
                }
            }
        }
    }
    .await;
    if matches!(ending, Ending::Dropped) {
        shared.clients_dropped.fetch_add(1, Ordering::Relaxed);
    }
    hub.leave(id);
    shared.clients_now.fetch_sub(1, Ordering::Relaxed);
}

fn refuse(status: StatusCode, text: String) -> ErrorResponse {
    let mut res = ErrorResponse::new(Some(text));
    *res.status_mut() = status;
    res
}

fn frame(out: Out) -> Message {
    match out {
        Out::Text(text) => Message::Text(Utf8Bytes::from(text)),
        Out::Message { subscription, log_time_ns, payload } => {
            Message::binary(protocol::message_frame(subscription, log_time_ns, &payload))
        }
        Out::Time(t) => Message::binary(protocol::time_frame(t)),
    }
}

/// Writes the messages and flushes, within the stall limit; false when the client did not
/// take them (gone, or not reading).
async fn write<S>(ws: &mut S, stall: Duration, messages: impl IntoIterator<Item = Message>) -> bool
where
    S: futures_util::Sink<Message> + Unpin,
{
    let work = async {
        for m in messages {
            ws.feed(m).await.map_err(|_| ())?;
        }
        ws.flush().await.map_err(|_| ())
    };
    matches!(tokio::time::timeout(stall, work).await, Ok(Ok(())))
}
