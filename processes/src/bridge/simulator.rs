//! The simulator host's end (`rig bridge`): the run's hello to the joining peer, the heartbeat,
//! and the watch on the link.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use rig_bridge::{Hello, Ping, wire};
use rig_contract::msg::{LAYOUT_VERSION, Role, event_kind};
use rig_contract::scenario::{LinkLoss, RemoteConfig};
use rig_metrics::link::LinkReport;
use rig_runtime::clock::monotonic_ns;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

use super::{BridgeArgs, Shared, Side, check_remote, forward::forward, open_session, pin, role_of, seat};
use crate::common::Ctx;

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
