//! The bridge processes of a run with a remote role: `rig bridge` on the simulator host (started
//! by `rig run --remote attitude`) and `rig join` on the remote host, which connects to it, checks
//! the layouts, starts the role there and forwards its topics.
//!
//! Every bridged topic has one thread per direction, asleep on its source (an iceoryx2 listener,
//! or a Zenoh subscriber's ring buffer): a message crosses as soon as it is published, and a slow
//! side loses the oldest messages (counted by sequence number) instead of blocking anything. The
//! simulator host's bridge sends a heartbeat every 20 ms that the remote bridge echoes: round trips
//! on one clock, and a lost link when no echo came for `[remote] link_timeout_ms`.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use rig_bridge::wire;
use rig_bridge::{Auth, Direction, Hello, Ping};
use rig_contract::catalogue::{Message, Topic, TopicVisitor};
use rig_contract::endpoint::{self, Scope};
use rig_contract::msg::*;
use rig_contract::scenario::{LinkLoss, RemoteConfig, Scenario, Trigger};
use rig_contract::topic;
use rig_metrics::link::LinkReport;
use rig_runtime::bus::{Bus, MAX_BUFFER, Pub, SharedPub};
use rig_runtime::clock::monotonic_ns;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

use crate::common::{Ctx, ProcessArgs};

pub mod seat;

/// `rig bridge` arguments (the launcher passes them).
#[derive(clap::Args, Debug, Clone)]
pub struct BridgeArgs {
    #[command(flatten)]
    pub process: ProcessArgs,
    /// The remote role.
    #[arg(long, default_value = "attitude")]
    pub role: String,
    /// The run folder (`link.json` goes there).
    #[arg(long)]
    pub out: PathBuf,
}

/// `rig join` arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct JoinArgs {
    /// The run to join (`rig run --remote` prints it).
    #[arg(long)]
    pub run_id: String,
    /// The simulator host's bridge endpoint, e.g. `tcp/10.0.0.1:7447`.
    #[arg(long)]
    pub connect: String,
    /// The user name this host joins as (one of the simulator host's `[remote] peers_file`).
    #[arg(long)]
    pub user: Option<String>,
    /// A file whose first line is the password.
    #[arg(long)]
    pub password_file: Option<PathBuf>,
    /// Where this host keeps the run's scenario (default: a folder under the system's temp dir).
    #[arg(short = 'o', long)]
    pub out: Option<PathBuf>,
    /// How long to keep trying to reach the simulator host, s.
    #[arg(long, default_value_t = 30)]
    pub timeout_s: u64,
}

/// What the forwarding threads share.
#[derive(Default)]
struct Shared {
    stop: AtomicBool,
    /// Remote host: when the newest heartbeat arrived (CLOCK_MONOTONIC ns).
    last_ping_ns: AtomicU64,
    /// Simulator host: the newest state sequence sent to the remote loop.
    newest_state_seq: AtomicU64,
    /// Remote host: this clock minus the simulator host's, ns (heartbeat estimate).
    clock_offset_ns: Mutex<Vec<i64>>,
    report: Mutex<LinkReport>,
    error: Mutex<Option<String>>,
}

impl Shared {
    fn fail(&self, what: String) {
        self.error.lock().expect("not poisoned").get_or_insert(what);
        self.stop.store(true, Ordering::SeqCst);
    }

    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    fn count(&self, topic: &str, dropped: u64) {
        fn add(m: &mut std::collections::BTreeMap<String, u64>, topic: &str, n: u64) {
            // The topic's name is allocated once, not for every message.
            match m.get_mut(topic) {
                Some(v) => *v += n,
                None => {
                    m.insert(topic.to_string(), n);
                }
            }
        }
        let mut r = self.report.lock().expect("not poisoned");
        add(&mut r.forwarded, topic, 1);
        if dropped > 0 {
            add(&mut r.dropped, topic, dropped);
        }
    }

    fn offset_ns(&self) -> i64 {
        let mut v = self.clock_offset_ns.lock().expect("not poisoned").clone();
        if v.is_empty() {
            return 0;
        }
        v.sort_unstable();
        v[v.len() / 2]
    }
}

/// Which end of the link this bridge is.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Side {
    Simulator,
    Remote,
}

/// iceoryx2 topic `topic` of local run `run_id` to Zenoh key `key`.
fn forward_out<T: Message>(
    run_id: String,
    topic: Topic<T>,
    key: String,
    session: zenoh::Session,
    shared: Arc<Shared>,
    side: Side,
) -> JoinHandle<()> {
    std::thread::spawn(move || {
        let name = topic.name();
        let r = (|| -> Result<()> {
            let bus = Bus::new(&run_id, Role::Bridge)?;
            let sub = if topic.is(&topic::CONTROL) {
                bus.join_control(&topic, Duration::from_secs(10))?
            } else {
                bus.subscriber(&topic, MAX_BUFFER)?
            };
            let publisher = session
                .declare_publisher(key)
                .congestion_control(CongestionControl::Drop)
                .priority(Priority::RealTime)
                .express(true)
                .wait()
                .map_err(|e| anyhow!("cannot declare the Zenoh publisher of {name}: {e}"))?;
            let is_state = topic.is(&topic::PLANT_STATE) || topic.is(&topic::ESTIMATED_STATE);
            while !shared.stopping() {
                sub.wait(Duration::from_millis(100));
                sub.drain(|mut m| {
                    // The simulator host logs every stamp on its own clock (issue 14): a remote
                    // role's go out moved by this host's offset estimate.
                    if side == Side::Remote && m.header().mono_time_ns > 0 {
                        let h = m.header_mut();
                        h.mono_time_ns = (h.mono_time_ns as i64 - shared.offset_ns()).max(1) as u64;
                    }
                    // A full link drops (congestion control `Drop`): never blocks this side.
                    let _ = publisher.put(wire::to_bytes(&m).to_vec()).wait();
                    if is_state {
                        shared.newest_state_seq.store(m.header().seq, Ordering::Relaxed);
                    }
                    shared.count(&name, 0);
                })?;
            }
            Ok(())
        })();
        if let Err(e) = r {
            shared.fail(format!("{e:#}"));
        }
    })
}

/// Zenoh key `key` to iceoryx2 topic `topic` of local run `run_id`. The message is published from
/// Zenoh's own callback (a thread-safe iceoryx2 publisher), so crossing costs no extra thread
/// wake-up; only the remote host's control channel, which this bridge must create, goes through a
/// thread of its own.
fn forward_in<T: Message>(
    run_id: String,
    topic: Topic<T>,
    key: String,
    session: zenoh::Session,
    shared: Arc<Shared>,
    side: Side,
) -> JoinHandle<()> {
    std::thread::spawn(move || {
        let name = topic.name();
        let r = (|| -> Result<()> {
            let owns_control = topic.is(&topic::CONTROL) && side == Side::Remote;
            let publisher: Option<SharedPub<T>> =
                if owns_control { None } else { Some(SharedPub::<T>::open(&run_id, Role::Bridge, &topic)?) };
            // Sequence gaps per producer (events and ready come from several roles).
            let next_seq: Mutex<std::collections::HashMap<Option<Role>, u64>> = Default::default();
            let take = {
                let (shared, name) = (shared.clone(), name.clone());
                move |bytes: &[u8]| -> Option<T> {
                    let Some(mut m) = wire::from_bytes::<T>(bytes) else {
                        shared.fail(format!(
                            "a {} message on {name} has {} bytes: the hosts run different builds",
                            T::TYPE_NAME,
                            bytes.len()
                        ));
                        return None;
                    };
                    let mut dropped = 0;
                    let seq = m.header().seq;
                    let mut next = next_seq.lock().expect("not poisoned");
                    if let Some(want) = next.get(&m.producer())
                        && seq > *want
                    {
                        dropped = seq - want;
                    }
                    next.insert(m.producer(), seq + 1);
                    rewrite(&mut m, side, &topic, &shared);
                    shared.count(&name, dropped);
                    Some(m)
                }
            };
            if let Some(publisher) = publisher {
                let failed = shared.clone();
                let _sub = session
                    .declare_subscriber(key)
                    .callback(move |sample| {
                        if let Some(m) = take(&sample.payload().to_bytes())
                            && let Err(e) = publisher.publish(&m)
                        {
                            failed.fail(e.to_string());
                        }
                    })
                    .wait()
                    .map_err(|e| anyhow!("cannot declare the Zenoh subscriber of {name}: {e}"))?;
                while !shared.stopping() {
                    std::thread::sleep(Duration::from_millis(50));
                }
                return Ok(());
            }
            // On the remote host the bridge stands in for the launcher: it owns the run's control.
            let bus = Bus::new(&run_id, Role::Bridge)?;
            let control: Pub<T> = bus.create_control(&topic)?;
            let sub = session
                .declare_subscriber(key)
                .with(zenoh::handlers::RingChannel::new(256))
                .wait()
                .map_err(|e| anyhow!("cannot declare the Zenoh subscriber of {name}: {e}"))?;
            while !shared.stopping() {
                let Ok(Some(sample)) = sub.recv_timeout(Duration::from_millis(100)) else { continue };
                if let Some(m) = take(&sample.payload().to_bytes()) {
                    control.publish(&m)?;
                }
            }
            Ok(())
        })();
        if let Err(e) = r {
            shared.fail(format!("{e:#}"));
        }
    })
}

/// The two things a bridge changes in a message, both because monotonic clocks are per host:
/// a remote host's start time is moved onto its own clock; and, on the simulator host, a rotor
/// command computed from a state two or more states old is counted late.
fn rewrite<T: Message>(m: &mut T, side: Side, topic: &Topic<T>, shared: &Shared) {
    let m = m as &mut dyn std::any::Any;
    if side == Side::Remote
        && topic.is(&topic::CONTROL)
        && let Some(c) = m.downcast_mut::<RunControl>()
        && c.t0_mono_ns > 0
    {
        c.t0_mono_ns = (c.t0_mono_ns as i64 + shared.offset_ns()).max(0) as u64;
    }
    if side == Side::Simulator
        && topic.is(&topic::ROTOR_COMMAND)
        && let Some(c) = m.downcast_ref::<RotorCommand>()
        && shared.newest_state_seq.load(Ordering::Relaxed) >= c.source_state_seq.saturating_add(2)
    {
        shared.report.lock().expect("not poisoned").late_commands += 1;
    }
}

/// Starts the forwarder of one topic, with its message type from the catalogue.
struct Forwarder<'a> {
    outbound: bool,
    side: Side,
    run: &'a str,
    key: String,
    session: &'a zenoh::Session,
    shared: &'a Arc<Shared>,
}

impl TopicVisitor for Forwarder<'_> {
    type Output = JoinHandle<()>;
    fn visit<T: Message>(self, topic: Topic<T>) -> JoinHandle<()> {
        let (run, s, sh) = (self.run.to_string(), self.session.clone(), self.shared.clone());
        if self.outbound {
            forward_out(run, topic, self.key, s, sh, self.side)
        } else {
            forward_in(run, topic, self.key, s, sh, self.side)
        }
    }
}

/// Starts the forwarder of `topic` in `dir` (as seen from `side`).
fn forward(
    topic: &str,
    dir: Direction,
    side: Side,
    local_run: &str,
    remote_run: &str,
    session: &zenoh::Session,
    shared: &Arc<Shared>,
) -> Result<JoinHandle<()>> {
    let outbound = (dir == Direction::ToRemote) == (side == Side::Simulator);
    let key = rig_bridge::key(remote_run, topic);
    let forwarder = Forwarder { outbound, side, run: local_run, key, session, shared };
    topic::visit(topic, forwarder).ok_or_else(|| anyhow!("the bridge does not carry `{topic}`"))
}

/// The forwarding threads of one side of a link, for tools built on the bridge (the benchmark).
pub struct Forwarding {
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

impl Forwarding {
    /// Forwards `topics` (each with its direction) between this host's run `local_run` and the
    /// Zenoh keys of run `remote_run`.
    pub fn start(
        side: Side,
        topics: &[(String, Direction)],
        local_run: &str,
        remote_run: &str,
        session: &zenoh::Session,
    ) -> Result<Self> {
        let shared = Arc::new(Shared::default());
        let threads = topics
            .iter()
            .map(|(t, d)| forward(t, *d, side, local_run, remote_run, session, &shared))
            .collect::<Result<_>>()?;
        Ok(Self { shared, threads })
    }

    /// Stops every thread; what crossed.
    pub fn stop(self) -> Result<LinkReport> {
        self.shared.stop.store(true, Ordering::SeqCst);
        for t in self.threads {
            let _ = t.join();
        }
        if let Some(e) = self.shared.error.lock().expect("not poisoned").take() {
            bail!("{e}");
        }
        Ok(self.shared.report.lock().expect("not poisoned").clone())
    }
}

/// A Zenoh session with the bridge's settings (no scouting, 1 s lease, TCP).
pub fn open_session(listen: &[String], connect: &[String], auth: &Auth) -> Result<zenoh::Session> {
    let cfg = rig_bridge::zenoh_config(listen, connect, auth).map_err(|e| anyhow!(e))?;
    zenoh::open(cfg).wait().map_err(|e| {
        anyhow!(
            "cannot open the Zenoh session (listen {listen:?}, connect {connect:?}): {e}; is the address this host's and the port free?"
        )
    })
}

/// Pins the calling thread (and every thread it starts from now on) to `core`.
fn pin(core: Option<usize>) {
    let report = rig_runtime::rt::apply(&rig_runtime::rt::RtRequest { core, ..Default::default() });
    for w in report.warnings {
        eprintln!("rig bridge: warning: {w}");
    }
}

// ---------------------------------------------------------------------------------------------
// Who may join: the listening address and the secrets.

/// Where `[remote] listen` accepts connections from, host names resolved as Zenoh resolves them;
/// every wildcard form refused unless `listen_on_all_interfaces`.
pub fn check_listen(remote: &RemoteConfig) -> Result<Scope> {
    let (host, port) = endpoint::tcp_host_port(&remote.listen).map_err(|e| anyhow!("remote.listen: {e}"))?;
    let addrs: Vec<std::net::IpAddr> = match endpoint::literal_ip(host) {
        Some(ip) => vec![ip],
        None => std::net::ToSocketAddrs::to_socket_addrs(&(host, port))
            .with_context(|| format!("remote.listen `{}`: cannot resolve `{host}`", remote.listen))?
            .map(|a| a.ip())
            .collect(),
    };
    let scope = endpoint::scope(&addrs);
    if scope == Scope::AllInterfaces && !remote.listen_on_all_interfaces {
        bail!(
            "remote.listen `{}` listens on every interface ({host} is {}): set remote.listen_on_all_interfaces = true to mean it",
            remote.listen,
            addrs.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")
        );
    }
    Ok(scope)
}

/// How the simulator host's bridge authenticates, checked before anything starts: a peers file
/// that names at least one peer and only its owner can read; none only on loopback.
pub fn check_remote(remote: &RemoteConfig) -> Result<Auth> {
    let scope = check_listen(remote)?;
    let Some(path) = &remote.peers_file else {
        if scope != Scope::Loopback {
            bail!(
                "remote.listen `{}` is reachable from other hosts, and there is no remote.peers_file: anyone who reaches it could fly the remote loop. Name a file of `user:password` lines (chmod 600) in [remote] peers_file",
                remote.listen
            );
        }
        return Ok(Auth::None);
    };
    let text = read_secret(path, "remote.peers_file")?;
    let peers = count_peers(&text).map_err(|e| anyhow!("remote.peers_file {}: {e}", path.display()))?;
    if peers == 0 {
        bail!(
            "remote.peers_file {} names no peer (it is empty or blank): with it, anyone could join. Write one `user:password` line per peer",
            path.display()
        );
    }
    Ok(Auth::Dictionary(path.display().to_string()))
}

/// The peers of a Zenoh user/password dictionary, read as Zenoh reads it (one `user:password` a
/// line, blank lines skipped, user and password trimmed and not empty); a line Zenoh would refuse
/// is an error naming its line.
pub fn count_peers(text: &str) -> Result<usize, String> {
    let mut n = 0;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let Some((user, password)) = line.split_once(':') else {
            return Err(format!("line {}: not `user:password`", i + 1));
        };
        if user.trim().is_empty() {
            return Err(format!("line {}: no user before `:`", i + 1));
        }
        if password.trim().is_empty() {
            return Err(format!("line {}: user `{}` has an empty password", i + 1, user.trim()));
        }
        n += 1;
    }
    Ok(n)
}

/// A secret's text: a regular file owned by the user running the rig that neither its group nor
/// others can read or write (as ssh asks of a private key); the error says what to run.
pub fn read_secret(path: &std::path::Path, what: &str) -> Result<String> {
    use std::os::unix::fs::MetadataExt as _;
    let text =
        rig_contract::files::read_text(path).with_context(|| format!("{what} {}: cannot read it", path.display()))?;
    let meta = std::fs::metadata(path).with_context(|| format!("{what} {}", path.display()))?;
    // SAFETY: getuid cannot fail.
    let me = unsafe { libc::getuid() };
    if let Some(problem) = secret_problem(&path.display().to_string(), meta.uid(), me, meta.mode()) {
        bail!("{what} {problem}");
    }
    Ok(text)
}

/// What is wrong with the secret file `path` owned by `owner` with `mode`, read by user `me`:
/// owned by another user (ssh refuses such a file: its owner may change it), or open to others.
fn secret_problem(path: &str, owner: u32, me: u32, mode: u32) -> Option<String> {
    if owner != me {
        return Some(format!(
            "{path} is owned by user {owner}, not by the user running rig ({me}): a secret must be the rig user's own. Copy it into a file of your own (chmod 600)"
        ));
    }
    (mode & 0o077 != 0).then(|| {
        format!(
            "{path} is open to its group or others (mode {:03o}): a secret must be its owner's only. Run `chmod 600 {path}`",
            mode & 0o777
        )
    })
}

/// `rig join`'s credentials: both or neither; a password file that only its owner can read and
/// whose first line is a password.
pub fn join_auth(user: Option<&str>, password_file: Option<&std::path::Path>) -> Result<Auth> {
    match (user, password_file) {
        (Some(user), Some(file)) => {
            let text = read_secret(file, "--password-file")?;
            let password = text.lines().next().unwrap_or_default().trim().to_string();
            if user.trim().is_empty() {
                bail!("--user is empty: give the user name of the simulator host's peers file");
            }
            if password.is_empty() {
                bail!("--password-file {}: its first line (the password) is empty", file.display());
            }
            Ok(Auth::User { user: user.to_string(), password })
        }
        (None, None) => Ok(Auth::None),
        _ => bail!("give both --user and --password-file, or neither"),
    }
}

fn role_of(name: &str) -> Result<Role> {
    match name {
        "attitude" => Ok(Role::Attitude),
        other => bail!("`{other}` cannot run on another host (only `attitude` can, for now)"),
    }
}

/// The simulator host's bridge (`rig bridge`): started by the launcher.
pub fn main(args: BridgeArgs) -> Result<()> {
    let mut ctx = Ctx::join(Role::Bridge, &args.process)?;
    let role = role_of(&args.role)?;
    let s = ctx.scenario.clone();
    let remote = s.remote.clone().unwrap_or_default();
    // The launcher checked this before starting anything; checked again here, where it is used.
    let auth = check_remote(&remote)?;
    // Pin before Zenoh starts its threads: they inherit the mask, so the whole bridge stays off
    // the loops' cores (placement gives it the recorder's core).
    pin(ctx.placement.rt.core);
    let session = open_session(std::slice::from_ref(&remote.listen), &[], &auth)?;
    let run_id = ctx.bus.run_id().to_string();
    let shared = Arc::new(Shared::default());
    let seat = Arc::new(seat::Seat::new(role.name()));
    let _hello = serve_hello(&session, &run_id, &args, seat.clone())?;
    let topics = rig_bridge::topics_for(role, &s)
        .ok_or_else(|| anyhow!("the {} cannot run on another host: the run has no such loop", role.name()))?;
    let mut threads = vec![];
    for (t, dir) in &topics {
        threads.push(forward(t, *dir, Side::Simulator, &run_id, &run_id, &session, &shared)?);
    }
    let mut heartbeat = Heartbeat::start(&session, &run_id, &shared)?;
    let peers = match &remote.peers_file {
        Some(p) => format!("peers of {}", p.display()),
        None => "any peer (no [remote] peers_file)".into(),
    };
    ctx.event(
        event_kind::STARTED,
        1,
        &format!("bridge listening on {} for the remote {} ({peers})", remote.listen, role.name()),
    );
    threads.push(heartbeat.ping(shared.clone())?);
    ctx.ready_and_wait_start()?;
    ctx.report_machine_stats();
    let ended = watch_link(&mut ctx, role, &remote, &shared, &heartbeat.last_pong, &seat);
    shared.stop.store(true, Ordering::SeqCst);
    // A lost link that ends the run ends it now: joining the forwarders and closing the Zenoh
    // session wait on a peer that is gone, for seconds, while the rest of the rig flies on.
    if ended.is_none() {
        for t in threads {
            let _ = t.join();
        }
    }
    let mut report = shared.report.lock().expect("not poisoned").clone();
    heartbeat.round_trips(&mut report);
    let path = args.out.join("link.json");
    rig_contract::files::replace_file(&path, (serde_json::to_string_pretty(&report)? + "\n").as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))?;
    if let Some(text) = ended {
        eprintln!("rig: bridge process: {text}");
        std::process::exit(2);
    }
    let _ = session.close().wait();
    if let Some(e) = shared.error.lock().expect("not poisoned").take() {
        bail!("{e}");
    }
    Ok(())
}

/// Answers the joining peer with the run: layouts to check and the scenario to fly; another
/// joiner once the role is taken gets an error reply saying who flies it.
fn serve_hello(
    session: &zenoh::Session,
    run_id: &str,
    args: &BridgeArgs,
    seat: Arc<seat::Seat>,
) -> Result<zenoh::query::Queryable<()>> {
    let hello = Hello {
        run_id: run_id.to_string(),
        role: args.role.clone(),
        layout_version: LAYOUT_VERSION,
        layouts: wire::layouts(),
        scenario: std::fs::read_to_string(&args.process.scenario)
            .with_context(|| format!("cannot read {}", args.process.scenario.display()))?,
    };
    let hello_json = serde_json::to_string(&hello)?;
    session
        .declare_queryable(rig_bridge::key(run_id, "bridge/hello"))
        .callback(move |q| {
            let payload = q.payload().map(|p| p.to_bytes());
            let joiner = seat::JoinRequest::from_payload(payload.as_deref());
            let _ = match seat.claim(&joiner) {
                Ok(()) => q.reply(q.key_expr().clone(), hello_json.clone()).wait(),
                Err(refusal) => q.reply_err(refusal).wait(),
            };
        })
        .wait()
        .map_err(|e| anyhow!("cannot declare the run's hello: {e}"))
}

/// The simulator host's heartbeat: pings out every 20 ms, echoes back; round trips on this clock.
struct Heartbeat {
    rtt: Arc<Mutex<hdrhistogram::Histogram<u64>>>,
    /// When the newest echo arrived (CLOCK_MONOTONIC ns; 0 before the first).
    last_pong: Arc<AtomicU64>,
    last_rtt: Arc<AtomicU64>,
    _pongs: zenoh::pubsub::Subscriber<()>,
    pinger: Option<zenoh::pubsub::Publisher<'static>>,
}

impl Heartbeat {
    fn start(session: &zenoh::Session, run_id: &str, shared: &Arc<Shared>) -> Result<Self> {
        let rtt = Arc::new(Mutex::new(
            hdrhistogram::Histogram::<u64>::new_with_max(60_000_000_000, 3).expect("valid bounds"),
        ));
        let last_pong = Arc::new(AtomicU64::new(0));
        let last_rtt = Arc::new(AtomicU64::new(0));
        let pongs = {
            let (rtt, last_pong, last_rtt, shared) = (rtt.clone(), last_pong.clone(), last_rtt.clone(), shared.clone());
            session
                .declare_subscriber(rig_bridge::key(run_id, "bridge/pong"))
                .callback(move |sample| {
                    let Some(p) = wire::from_bytes::<Ping>(&sample.payload().to_bytes()) else { return };
                    let now = monotonic_ns();
                    let d = now.saturating_sub(p.sent_ns);
                    let _ = rtt.lock().expect("not poisoned").record(d.max(1));
                    last_rtt.store(d, Ordering::Relaxed);
                    last_pong.store(now, Ordering::Relaxed);
                    shared.report.lock().expect("not poisoned").pongs_received += 1;
                })
                .wait()
                .map_err(|e| anyhow!("cannot declare the heartbeat subscriber: {e}"))?
        };
        let pinger = session
            .declare_publisher(rig_bridge::key(run_id, "bridge/ping"))
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::RealTime)
            .express(true)
            .wait()
            .map_err(|e| anyhow!("cannot declare the heartbeat publisher: {e}"))?;
        Ok(Self { rtt, last_pong, last_rtt, _pongs: pongs, pinger: Some(pinger) })
    }

    /// Heartbeats from now on, on a thread of their own: the joining host estimates its clock
    /// offset before the start.
    fn ping(&mut self, shared: Arc<Shared>) -> Result<JoinHandle<()>> {
        let pinger = self.pinger.take().ok_or_else(|| anyhow!("the heartbeat is already running"))?;
        let last_rtt = self.last_rtt.clone();
        Ok(std::thread::spawn(move || {
            let mut seq = 0u64;
            while !shared.stopping() {
                let ping = Ping { seq, sent_ns: monotonic_ns(), last_rtt_ns: last_rtt.load(Ordering::Relaxed) };
                let _ = pinger.put(wire::to_bytes(&ping).to_vec()).wait();
                seq += 1;
                shared.report.lock().expect("not poisoned").pings_sent = seq;
                std::thread::sleep(Duration::from_millis(20));
            }
        }))
    }

    /// The round trips' percentiles, into the link's report.
    fn round_trips(&self, report: &mut LinkReport) {
        let h = self.rtt.lock().expect("not poisoned");
        if !h.is_empty() {
            report.rtt_p50_us = h.value_at_quantile(0.5) as f64 / 1e3;
            report.rtt_p99_us = h.value_at_quantile(0.99) as f64 / 1e3;
            report.rtt_max_us = h.max() as f64 / 1e3;
            report.one_way_estimate_us = report.rtt_p50_us / 2.0;
        }
    }
}

/// Watches the heartbeat's echoes until the run stops: a link silent for `[remote]
/// link_timeout_ms` is lost (an event; the run ends if the scenario says so), an echo after that
/// is the link back (an event and an outage in the report). Returns why the link ended the run.
fn watch_link(
    ctx: &mut Ctx,
    role: Role,
    remote: &RemoteConfig,
    shared: &Shared,
    last_pong: &AtomicU64,
    seat: &seat::Seat,
) -> Option<String> {
    let timeout_ns = remote.link_timeout_ms * 1_000_000;
    let mut lost_since: Option<u64> = None;
    let start = monotonic_ns();
    let t0 = ctx.start.t0_mono_ns;
    let outage = |since: u64, out_s: f64| {
        shared.report.lock().expect("not poisoned").outages.push(((since.saturating_sub(t0)) as f64 * 1e-9, out_s));
    };
    let tell_refusals = |ctx: &mut Ctx| {
        for text in seat.take_refusals() {
            eprintln!("rig bridge: {text}");
            ctx.event_at(event_kind::LINK, 2, &text, monotonic_ns().saturating_sub(t0));
            shared.report.lock().expect("not poisoned").refused_joins.push(text);
        }
    };
    while !ctx.should_stop() && !shared.stopping() {
        tell_refusals(ctx);
        let now = monotonic_ns();
        let heard = last_pong.load(Ordering::Relaxed).max(start);
        let silent = now.saturating_sub(heard);
        match lost_since {
            None if silent > timeout_ns => {
                lost_since = Some(heard);
                let ends = remote.on_link_loss == LinkLoss::End;
                let text = format!(
                    "link to the remote {} lost: no heartbeat for {} ms{}",
                    role.name(),
                    silent / 1_000_000,
                    if ends { "; ending the run ([remote] on_link_loss = \"end\")" } else { "" }
                );
                // The recorder prints events of level 2 and up.
                ctx.event_at(event_kind::LINK, 3, &text, now.saturating_sub(t0));
                if ends {
                    outage(heard, (monotonic_ns() - heard) as f64 * 1e-9);
                    return Some(text);
                }
            }
            Some(since) if heard > since => {
                let out_s = (heard - since) as f64 * 1e-9;
                let text = format!("link to the remote {} back after {out_s:.3} s", role.name());
                eprintln!("rig bridge: {text}");
                ctx.event_at(event_kind::LINK, 1, &text, now.saturating_sub(t0));
                outage(since, out_s);
                lost_since = None;
            }
            _ => {}
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    if let Some(since) = lost_since {
        outage(since, (monotonic_ns() - since) as f64 * 1e-9);
    }
    tell_refusals(ctx);
    None
}

/// The remote host (`rig join`): connects, checks the run, starts the role here and bridges it.
pub fn join(args: JoinArgs, process_bin: Option<PathBuf>) -> Result<u8> {
    rig_runtime::signal::install();
    let auth = join_auth(args.user.as_deref(), args.password_file.as_deref())?;
    if args.timeout_s > rig_contract::scenario::MAX_JOIN_TIMEOUT_S {
        bail!("--timeout-s: at most {} s (a day) (got {})", rig_contract::scenario::MAX_JOIN_TIMEOUT_S, args.timeout_s);
    }
    // Zenoh's threads inherit this mask: keep them off the attitude loop's core (the last one by
    // default; the loop pins itself there when it starts).
    pin(Some(0));
    // Nothing listens on this host: it only connects.
    let session = open_session(&[], std::slice::from_ref(&args.connect), &auth)?;
    let hello = ask_for_run(&session, &args)?;
    let role = role_of(&hello.role)?;
    let (scenario, scenario_path) = write_scenario(&hello, &args)?;
    // This host's services carry their own run id: another run on this machine never mixes in.
    let local_run = format!("{}-{}", hello.run_id, role.name());
    let shared = Arc::new(Shared::default());
    let topics = rig_bridge::topics_for(role, &scenario)
        .ok_or_else(|| anyhow!("the {} cannot run on another host: the run has no such loop", role.name()))?;
    // The control channel first (this bridge owns it here), then everything else.
    let mut threads = vec![];
    for (t, dir) in topics
        .iter()
        .filter(|(t, _)| *t == topic::CONTROL.name())
        .chain(topics.iter().filter(|(t, _)| *t != topic::CONTROL.name()))
    {
        threads.push(forward(t, *dir, Side::Remote, &local_run, &hello.run_id, &session, &shared)?);
    }
    let _pings = echo_heartbeat(&session, &hello.run_id, &local_run, &shared)?;
    std::thread::sleep(Duration::from_millis(200));
    eprintln!("rig join: joined run {} at {}; starting the {} here", hello.run_id, args.connect, role.name());
    let child = start_role(role, &local_run, &scenario_path, process_bin.as_deref())?;
    // The simulator host is gone when its heartbeat has been silent this long: stop the role.
    let gone_ns = scenario.remote.as_ref().map_or(200, |r| r.link_timeout_ms).max(500) * 10 * 1_000_000;
    let status = supervise_role(child, role, &hello.run_id, gone_ns, &shared)?;
    // Let the last messages cross, then stop.
    std::thread::sleep(Duration::from_millis(200));
    shared.stop.store(true, Ordering::SeqCst);
    for t in threads {
        let _ = t.join();
    }
    let _ = session.close().wait();
    if let Some(e) = shared.error.lock().expect("not poisoned").take() {
        bail!("{e}");
    }
    let code = status.and_then(|s| s.code()).unwrap_or(1);
    eprintln!("rig join: the {} exited with {code}", role.name());
    Ok(code as u8)
}

/// Asks the simulator host for the run until it answers or `--timeout-s` passes; checks that both
/// hosts speak the same message layouts.
fn ask_for_run(session: &zenoh::Session, args: &JoinArgs) -> Result<Hello> {
    let until = Instant::now() + Duration::from_secs(args.timeout_s);
    let me = serde_json::to_vec(&seat::JoinRequest::for_this_process(args.user.as_deref()))?;
    let hello: Hello = loop {
        let replies = session
            .get(rig_bridge::key(&args.run_id, "bridge/hello"))
            .payload(me.clone())
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(|e| anyhow!("cannot ask for run {}: {e}", args.run_id))?;
        if let Ok(reply) = replies.recv() {
            match reply.result() {
                Ok(sample) => {
                    let text =
                        sample.payload().try_to_string().map_err(|e| anyhow!("the run's hello is not text: {e}"))?;
                    break serde_json::from_str(&text).context("the run's hello does not decode")?;
                }
                // The role is taken: refused, before anything of this host joined the run.
                Err(refusal) => bail!(
                    "run {} at {} refused this join: {}",
                    args.run_id,
                    args.connect,
                    refusal.payload().try_to_string().unwrap_or_else(|_| "(an answer that is not text)".into())
                ),
            }
        }
        if Instant::now() > until {
            bail!(
                "no run {} answered at {} within {} s: is `rig run --remote` running there, is the address reachable, and are --user/--password-file among its [remote] peers_file?",
                args.run_id,
                args.connect,
                args.timeout_s
            );
        }
        if rig_runtime::signal::stop_requested() {
            bail!("interrupted");
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    if hello.layout_version != LAYOUT_VERSION || hello.layouts != wire::layouts() {
        bail!(
            "run {} speaks message layout {} ({:?}) and this rig {} ({:?}): both hosts need the same rig build",
            hello.run_id,
            hello.layout_version,
            hello.layouts,
            LAYOUT_VERSION,
            wire::layouts()
        );
    }
    Ok(hello)
}

/// `dir` is a folder of this user's, not a link to one: the default sits in the shared temporary
/// folder, where anyone could have planted `rig-join-<run id>` first.
fn own_folder(dir: &std::path::Path) -> Result<()> {
    use std::os::unix::fs::MetadataExt as _;
    let m = std::fs::symlink_metadata(dir).with_context(|| format!("cannot read {}", dir.display()))?;
    // SAFETY: geteuid has no failure and no side effect.
    let me = unsafe { libc::geteuid() };
    if !m.is_dir() || m.uid() != me {
        bail!(
            "{} is not a folder of this user's (a link, or owned by uid {}): remove it, or give `rig join --out DIR`",
            dir.display(),
            m.uid()
        );
    }
    Ok(())
}

/// The run's scenario as this host flies it, written where the role reads it.
fn write_scenario(hello: &Hello, args: &JoinArgs) -> Result<(Scenario, PathBuf)> {
    let mut scenario = Scenario::from_toml(&hello.scenario, &format!("run {}'s scenario", hello.run_id))?;
    // The remote loop runs on each state that arrives: its releases follow the plant's clock,
    // whatever this host's clock says.
    scenario.rig.attitude_trigger = Trigger::Data;
    let dir = args.out.clone().unwrap_or_else(|| std::env::temp_dir().join(format!("rig-join-{}", hello.run_id)));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    own_folder(&dir)?;
    let scenario_path = dir.join("scenario.toml");
    rig_contract::files::replace_file(&scenario_path, scenario.to_toml().as_bytes())
        .with_context(|| format!("cannot write {}", scenario_path.display()))?;
    Ok((scenario, scenario_path))
}

/// Echoes the simulator host's heartbeat and estimates this clock's offset from it; each estimate
/// goes to the simulator host's log (`bridge/clock`) with the role's own topics.
fn echo_heartbeat(
    session: &zenoh::Session,
    run_id: &str,
    local_run: &str,
    shared: &Arc<Shared>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let ponger = session
        .declare_publisher(rig_bridge::key(run_id, "bridge/pong"))
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("cannot declare the heartbeat echo: {e}"))?;
    let clock: SharedPub<ClockOffset> = SharedPub::open(local_run, Role::Bridge, &topic::CLOCK_OFFSET)?;
    let shared = shared.clone();
    let seq = AtomicU64::new(0);
    session
        .declare_subscriber(rig_bridge::key(run_id, "bridge/ping"))
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes();
            let _ = ponger.put(bytes.to_vec()).wait();
            shared.last_ping_ns.store(monotonic_ns(), Ordering::Relaxed);
            if let Some(p) = wire::from_bytes::<Ping>(&bytes)
                && p.last_rtt_ns > 0
            {
                let offset = monotonic_ns() as i64 - p.sent_ns as i64 - (p.last_rtt_ns / 2) as i64;
                let mut v = shared.clock_offset_ns.lock().expect("not poisoned");
                if v.len() == 64 {
                    v.remove(0);
                }
                v.push(offset);
                let samples = v.len() as u64;
                drop(v);
                let offset_ns = shared.offset_ns();
                // On this host's clock: `forward_out` moves it onto the simulator's, as every stamp.
                let header =
                    Header { seq: seq.fetch_add(1, Ordering::Relaxed), sim_time_ns: 0, mono_time_ns: monotonic_ns() };
                let _ = clock.publish(&ClockOffset { header, offset_ns, rtt_ns: p.last_rtt_ns, samples });
            }
        })
        .wait()
        .map_err(|e| anyhow!("cannot declare the heartbeat subscriber: {e}"))
}

/// Starts the role on this host; it dies with this process (a killed `rig join` leaves nothing).
fn start_role(
    role: Role,
    local_run: &str,
    scenario_path: &std::path::Path,
    process_bin: Option<&std::path::Path>,
) -> Result<std::process::Child> {
    let mut cmd = match process_bin {
        Some(d) => std::process::Command::new(d.join(format!("rig-{}", role.name()))),
        None => {
            let mut c = std::process::Command::new(std::env::current_exe().context("cannot find the rig executable")?);
            c.arg(role.name());
            c
        }
    };
    cmd.args(["--run-id", local_run, "--scenario"]).arg(scenario_path);
    unsafe {
        use std::os::unix::process::CommandExt;
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    cmd.spawn().with_context(|| format!("cannot start the {}", role.name()))
}

/// Waits for the role to exit; stops it on a signal, a failed forwarder, or when the simulator
/// host's heartbeat has been silent for `gone_ns`.
fn supervise_role(
    mut child: std::process::Child,
    role: Role,
    run_id: &str,
    gone_ns: u64,
    shared: &Shared,
) -> Result<Option<std::process::ExitStatus>> {
    loop {
        if let Some(st) = child.try_wait()? {
            return Ok(Some(st));
        }
        let silent = monotonic_ns().saturating_sub(shared.last_ping_ns.load(Ordering::Relaxed));
        let gone = shared.last_ping_ns.load(Ordering::Relaxed) > 0 && silent > gone_ns;
        if gone {
            eprintln!(
                "rig join: no heartbeat from run {run_id} for {} s: stopping the {}",
                silent / 1_000_000_000,
                role.name()
            );
        }
        if rig_runtime::signal::stop_requested() || shared.stopping() || gone {
            let _ = child.kill();
            return Ok(child.wait().ok());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[cfg(test)]
mod auth_tests {
    use std::os::unix::fs::PermissionsExt as _;

    use super::*;

    fn temp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("rig-auth-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn secret(dir: &std::path::Path, name: &str, text: &str, mode: u32) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
        p
    }

    fn remote(listen: &str, all: bool, peers: Option<PathBuf>) -> RemoteConfig {
        RemoteConfig { listen: listen.into(), listen_on_all_interfaces: all, peers_file: peers, ..Default::default() }
    }

    #[test]
    fn every_wildcard_form_needs_listen_on_all_interfaces() {
        // (listen, its scope when allowed)
        let cases = [
            ("tcp/127.0.0.1:7447", Scope::Loopback),
            ("tcp/localhost:7447", Scope::Loopback),
            ("tcp/[::1]:7447", Scope::Loopback),
            ("tcp/10.0.0.1:7447", Scope::Specific),
            ("tcp/0.0.0.0:7447", Scope::AllInterfaces),
            ("tcp/0:7447", Scope::AllInterfaces),
            ("tcp/0.0:7447", Scope::AllInterfaces),
            ("tcp/0x0:7447", Scope::AllInterfaces),
            ("tcp/[::]:7447", Scope::AllInterfaces),
            ("tcp/[::0]:7447", Scope::AllInterfaces),
            ("tcp/[::ffff:0.0.0.0]:7447", Scope::AllInterfaces),
        ];
        for (listen, scope) in cases {
            let refused = check_listen(&remote(listen, false, None));
            if scope == Scope::AllInterfaces {
                let e = format!("{:#}", refused.expect_err(listen));
                assert!(e.contains("listen_on_all_interfaces = true"), "{listen}: {e}");
            } else {
                assert_eq!(refused.unwrap(), scope, "{listen}");
            }
            assert_eq!(check_listen(&remote(listen, true, None)).unwrap(), scope, "{listen}");
        }
        for bad in ["tcp/0.0.0.0", "tcp/[::]", "udp/127.0.0.1:7447", "tcp/no-such-host.invalid:7447"] {
            assert!(check_listen(&remote(bad, true, None)).is_err(), "{bad}");
        }
    }

    #[test]
    fn authentication_cannot_be_turned_off_by_accident() {
        let d = temp("peers");
        let good = secret(&d, "good", "fc:s3cret\n", 0o600);
        // (peers file text, mode; the error says)
        let files: [(&str, u32, Option<&str>); 9] = [
            ("fc:s3cret\n", 0o600, None),
            ("\n\nfc:s3cret\n\n", 0o400, None),
            ("", 0o600, Some("names no peer")),
            ("\n   \n\t\n", 0o600, Some("names no peer")),
            ("fc\n", 0o600, Some("line 1: not `user:password`")),
            ("fc:s3cret\n:pw\n", 0o600, Some("line 2: no user")),
            ("fc:   \n", 0o600, Some("empty password")),
            ("fc:s3cret\n", 0o644, Some("chmod 600")),
            ("fc:s3cret\n", 0o660, Some("chmod 600")),
        ];
        for (i, (text, mode, says)) in files.into_iter().enumerate() {
            let p = secret(&d, &format!("peers{i}"), text, mode);
            let r = check_remote(&remote("tcp/127.0.0.1:7447", false, Some(p.clone())));
            match says {
                None => assert_eq!(r.unwrap(), Auth::Dictionary(p.display().to_string())),
                Some(s) => {
                    let e = format!("{:#}", r.expect_err(text));
                    assert!(e.contains(s) && e.contains(&p.display().to_string()), "{text:?} {mode:o}: {e}");
                }
            }
        }
        // A FIFO or a folder is not a peers file (and does not block).
        let fifo = d.join("fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a valid C string.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        for p in [fifo, d.clone()] {
            assert!(check_remote(&remote("tcp/127.0.0.1:7447", false, Some(p))).is_err());
        }
        // No peers file: loopback only.
        // (listen, listen_on_all_interfaces, allowed without a peers file)
        for (listen, all, allowed) in [
            ("tcp/127.0.0.1:7447", false, true),
            ("tcp/10.0.0.1:7447", false, false),
            ("tcp/0.0.0.0:7447", true, false),
            ("tcp/[::]:7447", true, false),
        ] {
            let r = check_remote(&remote(listen, all, None));
            assert_eq!(r.is_ok(), allowed, "{listen}: {r:?}");
            if let Err(e) = r {
                assert!(format!("{e:#}").contains("no remote.peers_file"), "{e:#}");
            }
            // With a good peers file, every one is allowed.
            assert!(check_remote(&remote(listen, all, Some(good.clone()))).is_ok(), "{listen}");
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    /// Issue 26: a peers file owned by another user with mode 0600 was accepted.
    #[test]
    fn a_secret_owned_by_another_user_is_refused() {
        // (owner, mode; the problem says)
        let cases: [(u32, u32, Option<&str>); 5] = [
            (1000, 0o100600, None),
            (1000, 0o100400, None),
            (0, 0o100600, Some("owned by user 0, not by the user running rig (1000)")),
            (1001, 0o100600, Some("owned by user 1001")),
            (1000, 0o100640, Some("mode 640")),
        ];
        for (owner, mode, says) in cases {
            match (secret_problem("f", owner, 1000, mode), says) {
                (None, None) => {}
                (Some(p), Some(s)) => assert!(p.contains(s), "{owner} {mode:o}: {p}"),
                (p, s) => panic!("{owner} {mode:o}: {p:?}, expected {s:?}"),
            }
        }
        // As root, a real file given to another user: refused by both the bridge and `rig join`.
        // SAFETY: getuid cannot fail.
        if unsafe { libc::getuid() } == 0 {
            let d = temp("owner");
            let p = secret(&d, "peers", "fc:s3cret\n", 0o600);
            std::os::unix::fs::chown(&p, Some(65534), None).unwrap();
            let e = format!("{:#}", check_remote(&remote("tcp/127.0.0.1:7447", false, Some(p.clone()))).unwrap_err());
            assert!(e.contains("owned by user 65534") && e.contains(&p.display().to_string()), "{e}");
            let e = format!("{:#}", join_auth(Some("fc"), Some(&p)).unwrap_err());
            assert!(e.contains("--password-file") && e.contains("owned by user 65534"), "{e}");
            let _ = std::fs::remove_dir_all(&d);
        }
    }

    #[test]
    fn join_refuses_a_loose_or_empty_password_file() {
        let d = temp("join");
        // (password file text, mode; the error says)
        let cases: [(&str, u32, Option<&str>); 5] = [
            ("s3cret\n", 0o600, None),
            ("s3cret\n", 0o644, Some("chmod 600")),
            ("s3cret\n", 0o604, Some("chmod 600")),
            ("\n", 0o600, Some("is empty")),
            ("", 0o600, Some("is empty")),
        ];
        for (i, (text, mode, says)) in cases.into_iter().enumerate() {
            let p = secret(&d, &format!("pw{i}"), text, mode);
            let r = join_auth(Some("fc"), Some(&p));
            match says {
                None => assert_eq!(r.unwrap(), Auth::User { user: "fc".into(), password: "s3cret".into() }),
                Some(s) => {
                    let e = format!("{:#}", r.expect_err(text));
                    assert!(e.contains(s), "{text:?} {mode:o}: {e}");
                }
            }
        }
        assert!(join_auth(Some("fc"), None).is_err());
        assert_eq!(join_auth(None, None).unwrap(), Auth::None);
        let _ = std::fs::remove_dir_all(&d);
    }
}
