//! The forwarding threads: each bridged topic, one direction each, between this host's iceoryx2
//! services and the Zenoh keys of the run; what a bridge rewrites in a message on the way.

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use rig_bridge::{Direction, wire};
use rig_contract::catalogue::{Message, Topic, TopicVisitor};
use rig_contract::msg::{Role, RotorCommand, RunControl};
use rig_contract::topic;
use rig_metrics::link::LinkReport;
use rig_runtime::bus::{Bus, MAX_BUFFER, Pub, SharedPub};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

use super::{Shared, Side};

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
pub(super) fn forward(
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
