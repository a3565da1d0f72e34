//! iceoryx2: bare channels and event pairs, and the round trips and channel latency through them.

use super::*;

pub(super) type PsFactory =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, PlantState, ()>;
pub(super) type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

pub(super) static SERVICES: AtomicU64 = AtomicU64::new(0);

/// A fresh service name of this process, under the rig's resource prefix.
pub(super) fn fresh_name(what: &str) -> String {
    format!("rig/baseline-{}-{}/{what}", std::process::id(), SERVICES.fetch_add(1, Ordering::Relaxed))
}

pub(super) fn iox<E: std::fmt::Debug>(what: &str) -> impl FnOnce(E) -> anyhow::Error + '_ {
    move |e| anyhow!("iceoryx2: {what}: {e:?}")
}

pub(super) fn node() -> Result<Node<ipc::Service>> {
    NodeBuilder::new().config(&bus::config()).create::<ipc::Service>().map_err(iox("cannot create a node"))
}

pub(super) fn event_service(node: &Node<ipc::Service>, name: &str) -> Result<EventFactory> {
    let n = ServiceName::new(name).map_err(iox(name))?;
    node.service_builder(&n).event().open_or_create().map_err(iox(name))
}

/// A bare iceoryx2 channel: a publish-subscribe service of [`PlantState`] paired with an event
/// service of the same name, as the rig's bus pairs them, without the bus around it. Each side
/// opens it with its own node (as separate processes do); keep it alive while its ports are used.
pub struct BareChannel {
    pub(super) node: Node<ipc::Service>,
    pub(super) ps: PsFactory,
    pub(super) ev: EventFactory,
}

impl BareChannel {
    /// Opens (or creates) the channel `name` under the rig's resource prefix.
    pub fn open(name: &str) -> Result<Self> {
        set_log_level(LogLevel::Error);
        let node = node()?;
        let n = ServiceName::new(name).map_err(iox(name))?;
        let ps = node
            .service_builder(&n)
            .publish_subscribe::<PlantState>()
            .subscriber_max_buffer_size(bus::LATEST_BUFFER)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(iox(name))?;
        let ev = event_service(&node, name)?;
        Ok(Self { node, ps, ev })
    }

    pub fn publisher(&self) -> Result<BarePublisher> {
        Ok(BarePublisher {
            publisher: self.ps.publisher_builder().create().map_err(iox("publisher"))?,
            notifier: self.ev.notifier_builder().create().map_err(iox("notifier"))?,
        })
    }

    pub fn subscriber(&self) -> Result<BareSubscriber> {
        Ok(BareSubscriber {
            subscriber: self
                .ps
                .subscriber_builder()
                .buffer_size(bus::LATEST_BUFFER)
                .create()
                .map_err(iox("subscriber"))?,
            listener: self.ev.listener_builder().create().map_err(iox("listener"))?,
        })
    }

    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }
}

/// Sends and notifies.
pub struct BarePublisher {
    pub(super) publisher: Publisher<ipc::Service, PlantState, ()>,
    pub(super) notifier: Notifier<ipc::Service>,
}

impl BarePublisher {
    pub fn send(&self, m: &PlantState) -> Result<()> {
        self.publisher.send_copy(*m).map_err(iox("send"))?;
        self.notifier.notify().map_err(iox("notify"))?;
        Ok(())
    }
}

/// Sleeps on the event, then takes the samples.
pub struct BareSubscriber {
    pub(super) subscriber: Subscriber<ipc::Service, PlantState, ()>,
    pub(super) listener: Listener<ipc::Service>,
}

impl BareSubscriber {
    /// Sleeps until a notification or `timeout`; the wake time (CLOCK_MONOTONIC, ns) if one came.
    pub fn wait(&self, timeout: Duration) -> Option<u64> {
        match self.listener.timed_wait(|_| {}, timeout) {
            Ok(n) if n > 0 => Some(monotonic_ns()),
            _ => None,
        }
    }

    /// Hands every sample received so far to `f`; returns how many.
    pub fn drain(&self, mut f: impl FnMut(&PlantState)) -> usize {
        let mut n = 0;
        while let Ok(Some(s)) = self.subscriber.receive() {
            f(s.payload());
            n += 1;
        }
        n
    }
}

/// Where the two threads of a pair meet once set up (placed, ports opened), so neither measures
/// before the other listens; if either failed to set up, neither measures.
pub(super) struct Meet {
    pub(super) barrier: Barrier,
    pub(super) failed: AtomicBool,
    /// Set by a side that is done or failed: the other stops too.
    pub(super) stop: AtomicBool,
}

impl Meet {
    pub(super) fn new() -> Self {
        Self { barrier: Barrier::new(2), failed: AtomicBool::new(false), stop: AtomicBool::new(false) }
    }

    /// `Ok(None)`: the other side failed to set up.
    pub(super) fn arrive<T>(&self, setup: Result<T>) -> Result<Option<T>> {
        if setup.is_err() {
            self.failed.store(true, Ordering::SeqCst);
        }
        self.barrier.wait();
        let t = setup?;
        Ok((!self.failed.load(Ordering::SeqCst)).then_some(t))
    }

    pub(super) fn stopped(&self) -> bool {
        self.stop.load(Ordering::SeqCst) || signal::stop_requested()
    }

    pub(super) fn stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }
}

/// Joins a side of a pair; a panic becomes an error.
pub(super) fn join<T>(h: std::thread::ScopedJoinHandle<'_, Result<T>>, what: &str) -> Result<T> {
    h.join().map_err(|_| anyhow!("the {what} thread panicked"))?
}

pub(super) fn cycles(seconds: f64, period_ns: u64) -> u64 {
    ((seconds * 1e9) / period_ns as f64).ceil().max(1.0) as u64
}

/// Ping-pong through two event services, paced at `period_ns`: the pinger notifies `ping` and
/// sleeps on `pong`, the ponger sleeps on `ping` and notifies `pong`; the round trip is measured
/// at the pinger.
pub(super) fn round_trip(
    ping_req: RtRequest,
    pong_req: RtRequest,
    period_ns: u64,
    seconds: f64,
    warnings: &Mutex<Vec<String>>,
) -> Result<RoundTrip> {
    let (ping, pong) = (fresh_name("ping"), fresh_name("pong"));
    // Created here, kept through the measurement: both sides only open them.
    let keeper = node()?;
    let _services = (event_service(&keeper, &ping)?, event_service(&keeper, &pong)?);
    let meet = Meet::new();
    let n = cycles(seconds, period_ns);
    let granted_to = Mutex::new([String::new(), String::new()]);
    let note = |side: usize, r: rt::RtReport| {
        let mut w = warnings.lock().unwrap_or_else(|e| e.into_inner());
        for x in r.warnings {
            push_unique(&mut w, format!("round trip: {x}"));
        }
        granted_to.lock().unwrap_or_else(|e| e.into_inner())[side] = granted(&r.in_effect);
    };
    let (hist, lost) = std::thread::scope(|sc| -> Result<(NsHistogram, u64)> {
        let ponger = sc.spawn(|| -> Result<()> {
            note(1, rt::apply(&pong_req));
            let setup = (|| -> Result<_> {
                let node = node()?;
                let listener = event_service(&node, &ping)?.listener_builder().create().map_err(iox("listener"))?;
                let notifier = event_service(&node, &pong)?.notifier_builder().create().map_err(iox("notifier"))?;
                Ok((node, listener, notifier))
            })();
            let Some((_node, listener, notifier)) = meet.arrive(setup)? else { return Ok(()) };
            let r = (|| -> Result<()> {
                while !meet.stopped() {
                    let got = listener.timed_wait(|_| {}, Duration::from_millis(100)).map_err(iox("wait"))?;
                    if got > 0 && !meet.stopped() {
                        notifier.notify().map_err(iox("notify"))?;
                    }
                }
                Ok(())
            })();
            meet.stop();
            r
        });
        let pinger = sc.spawn(|| -> Result<(NsHistogram, u64)> {
            note(0, rt::apply(&ping_req));
            let setup = (|| -> Result<_> {
                let node = node()?;
                let notifier = event_service(&node, &ping)?.notifier_builder().create().map_err(iox("notifier"))?;
                let listener = event_service(&node, &pong)?.listener_builder().create().map_err(iox("listener"))?;
                Ok((node, notifier, listener))
            })();
            let mut hist = NsHistogram::default();
            let mut lost = 0;
            let Some((_node, notifier, listener)) = meet.arrive(setup)? else { return Ok((hist, lost)) };
            let r = (|| -> Result<()> {
                let clock = Monotonic;
                let start = clock.now_ns() + 10_000_000;
                for k in 0..n {
                    if meet.stopped() {
                        break;
                    }
                    clock.sleep_until(start + k * period_ns);
                    let t0 = monotonic_ns();
                    notifier.notify().map_err(iox("notify"))?;
                    if listener.timed_wait(|_| {}, Duration::from_secs(1)).map_err(iox("wait"))? > 0 {
                        hist.record(monotonic_ns() - t0);
                    } else {
                        lost += 1;
                    }
                }
                Ok(())
            })();
            meet.stop();
            // Wake the ponger so it sees the stop.
            let _ = notifier.notify();
            r.map(|_| (hist, lost))
        });
        let p = join(pinger, "pinger");
        meet.stop();
        join(ponger, "ponger")?;
        p
    })?;
    Ok(RoundTrip {
        cores: [ping_req.core.unwrap_or(0), pong_req.core.unwrap_or(0)],
        priorities: [ping_req.fifo_priority, pong_req.fifo_priority],
        granted: granted_to.into_inner().unwrap_or_else(|e| e.into_inner()),
        period_us: period_ns as f64 / 1000.0,
        latency: hist.percentiles(),
        lost,
    })
}

pub(super) fn target(targets: &[Target], role: Role) -> Result<&Target> {
    targets.iter().find(|t| t.role == role).ok_or_else(|| anyhow!("the scenario has no {} loop", role.name()))
}

pub(super) fn round_trips(
    targets: &[Target],
    cores: usize,
    seconds: f64,
    warnings: &mut Vec<String>,
) -> Result<RoundTrips> {
    let plant = target(targets, Role::Plant)?;
    let attitude = target(targets, Role::Attitude)?;
    let period = plant.period_ns;
    let shared = Mutex::new(std::mem::take(warnings));
    let ping = plant.thread_request();
    let on = |core: usize| RtRequest { core: Some(core), ..attitude.thread_request() };
    // Cross-core: the attitude loop's core, or another one if it shares the plant's.
    let other = if attitude.core() != plant.core() {
        Some(attitude.core())
    } else {
        (cores > 1).then(|| (plant.core() + 1) % cores)
    };
    let cross_core = match other {
        Some(core) => Some(round_trip(ping.clone(), on(core), period, seconds, &shared)?),
        None => None,
    };
    interrupted()?;
    let same_core = Some(round_trip(ping, on(plant.core()), period, seconds, &shared)?);
    *warnings = shared.into_inner().unwrap_or_else(|e| e.into_inner());
    if other.is_none() {
        push_unique(warnings, "one core: no cross-core round trip");
    }
    Ok(RoundTrips { same_core, cross_core })
}

/// The bare channel: publisher placed as the plant, subscriber as the attitude loop.
pub(super) fn channel(
    targets: &[Target],
    seconds: f64,
    warnings: &mut Vec<String>,
) -> Result<(ChannelLatency, NsHistogram)> {
    let plant = target(targets, Role::Plant)?;
    let attitude = target(targets, Role::Attitude)?;
    let period = plant.period_ns;
    let name = fresh_name("channel");
    let _keeper = BareChannel::open(&name)?;
    let meet = Meet::new();
    let n = cycles(seconds, period);
    let ((hist, received, sub_report), (sent, pub_report)) = std::thread::scope(|sc| {
        let sub = sc.spawn(|| -> Result<(NsHistogram, u64, rt::RtReport)> {
            let report = rt::apply(&attitude.thread_request());
            let setup = BareChannel::open(&name).and_then(|c| Ok((c.subscriber()?, c)));
            let mut hist = NsHistogram::default();
            let mut received = 0;
            let Some((sub, _c)) = meet.arrive(setup)? else { return Ok((hist, received, report)) };
            while !meet.stopped() {
                if let Some(now) = sub.wait(Duration::from_millis(100)) {
                    received += sub.drain(|m| hist.record(now.saturating_sub(m.header.mono_time_ns))) as u64;
                }
            }
            let now = monotonic_ns();
            received += sub.drain(|m| hist.record(now.saturating_sub(m.header.mono_time_ns))) as u64;
            Ok((hist, received, report))
        });
        let publ = sc.spawn(|| -> Result<(u64, rt::RtReport)> {
            let report = rt::apply(&plant.thread_request());
            let setup = BareChannel::open(&name).and_then(|c| Ok((c.publisher()?, c)));
            let mut sent = 0;
            let Some((publ, _c)) = meet.arrive(setup)? else { return Ok((sent, report)) };
            let r = (|| -> Result<()> {
                let clock = Monotonic;
                let start = clock.now_ns() + 10_000_000;
                for seq in 0..n {
                    if meet.stopped() {
                        break;
                    }
                    clock.sleep_until(start + seq * period);
                    let header = Header { seq, sim_time_ns: 0, mono_time_ns: monotonic_ns() };
                    publ.send(&PlantState { header, ..Default::default() })?;
                    sent += 1;
                }
                Ok(())
            })();
            // Let the last message arrive, then stop the subscriber.
            std::thread::sleep(Duration::from_millis(20));
            meet.stop();
            r.map(|_| (sent, report))
        });
        let p = join(publ, "publisher");
        meet.stop();
        let s = join(sub, "subscriber");
        Ok::<_, anyhow::Error>((s?, p?))
    })?;
    let (publisher_granted, subscriber_granted) = (granted(&pub_report.in_effect), granted(&sub_report.in_effect));
    for w in sub_report.warnings.into_iter().chain(pub_report.warnings) {
        push_unique(warnings, format!("channel: {w}"));
    }
    Ok((
        ChannelLatency {
            publisher_core: plant.core(),
            subscriber_core: attitude.core(),
            publisher_priority: plant.priority(),
            subscriber_priority: attitude.priority(),
            publisher_granted,
            subscriber_granted,
            subscriber_in_effect: sub_report.in_effect.describe(),
            period_us: period as f64 / 1000.0,
            latency: hist.percentiles(),
            lost: sent.saturating_sub(received),
        },
        hist,
    ))
}
