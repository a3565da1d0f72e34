//! The bus: iceoryx2 publish-subscribe channels, each paired with an event service of the same
//! name so a subscriber can sleep until data arrives (publish-subscribe has no wake-up of its own).
//!
//! Every resource of a rig lives under one iceoryx2 prefix ([`PREFIX`]), so listing and cleanup
//! see exactly the rig's; every service name carries the run id (`rig/<run id>/<topic>`), so two
//! runs on one machine never exchange data. Publishers use safe overflow: a slow subscriber loses
//! its oldest samples (counted by sequence number downstream) and never blocks a loop.

use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use rig_contract::catalogue::{Message, Topic};
use rig_contract::msg::Role;

/// The rig's iceoryx2 resource prefix.
pub const PREFIX: &[u8] = b"rig_";

/// Samples a subscriber can hold: 1024 states is 256 ms at 4 kHz, well past a host stall.
pub const MAX_BUFFER: usize = 1024;
/// Buffer of control-path subscribers, which only ever want the newest sample.
pub const LATEST_BUFFER: usize = 16;

/// Why the bus could not be used.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("cannot create the iceoryx2 node `{name}`: {detail}")]
    NodeCreate { name: String, detail: String },
    #[error("cannot open channel `{service}`: {detail}")]
    ChannelOpen { service: String, detail: String },
    #[error(
        "channel `{service}` carries another message layout than this build's `{type_name}`: \\
         the processes of a run must come from one build of the rig"
    )]
    LayoutMismatch { service: String, type_name: String },
    #[error(
        "no launcher started run `{run_id}`: its control channel did not appear within {waited_ms} ms (start runs with `rig run`)"
    )]
    NoSuchRun { run_id: String, waited_ms: u64 },
    #[error("run `{run_id}` already exists on this machine (pick another run id)")]
    RunExists { run_id: String },
    #[error("{role} may not publish on `{topic}` (the catalogue, rig_contract::catalogue, lets {allowed} publish it)")]
    NotPublisher { role: &'static str, topic: String, allowed: String },
    #[error("sending on `{service}` failed: {detail}")]
    Send { service: String, detail: String },
    #[error("receiving on `{service}` failed: {detail}")]
    Receive { service: String, detail: String },
    #[error("lockstep: no {what} within {waited_s} s: is a peer process stuck or gone?")]
    Timeout { what: String, waited_s: f64 },
    #[error(
        "lockstep: {what} is no longer kept: the loop fell more than {kept} samples behind the release naming it \
         (a loop far slower than the plant; report it, with the scenario)"
    )]
    Lost { what: String, kept: usize },
}

/// The config every process of a rig uses: the rig prefix, quiet logging.
pub fn config() -> Config {
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(PREFIX).expect("a valid prefix");
    cfg
}

/// `rig/<run id>/<topic>`.
pub fn service_name(run_id: &str, topic: &str) -> String {
    format!("rig/{run_id}/{topic}")
}

/// One process's connection to one run.
pub struct Bus {
    node: Node<ipc::Service>,
    run_id: String,
    role: Role,
}

impl Bus {
    /// A node named `<role>-<run id>` under the rig prefix.
    pub fn new(run_id: &str, role: Role) -> Result<Self, BusError> {
        set_log_level(LogLevel::Error);
        let name = format!("{}-{run_id}", role.name());
        let node_name =
            NodeName::new(&name).map_err(|e| BusError::NodeCreate { name: name.clone(), detail: format!("{e:?}") })?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config())
            .create::<ipc::Service>()
            .map_err(|e| BusError::NodeCreate { name, detail: format!("{e:?}") })?;
        Ok(Self { node, run_id: run_id.to_string(), role })
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// A publisher on `topic` (created if need be), if this process's role may publish it.
    pub fn publisher<T: Message>(&self, topic: &Topic<T>) -> Result<Pub<T>, BusError> {
        self.check_publisher(topic)?;
        let (ps, ev, service) = self.open::<T>(&topic.name(), Open::OrCreate)?;
        make_pub(&ps, &ev, service)
    }

    /// A subscriber on `topic` holding up to `buffer` samples (created if need be).
    pub fn subscriber<T: Message>(&self, topic: &Topic<T>, buffer: usize) -> Result<Sub<T>, BusError> {
        let (ps, ev, service) = self.open::<T>(&topic.name(), Open::OrCreate)?;
        make_sub(&ps, &ev, service, buffer)
    }

    /// The launcher's side of the run's control channel: creating it claims the run id.
    pub fn create_control<T: Message>(&self, topic: &Topic<T>) -> Result<Pub<T>, BusError> {
        self.check_publisher(topic)?;
        match self.open::<T>(&topic.name(), Open::Create) {
            Ok((ps, ev, service)) => make_pub(&ps, &ev, service),
            Err(BusError::ChannelOpen { detail, .. }) if detail.contains("AlreadyExists") => {
                Err(BusError::RunExists { run_id: self.run_id.clone() })
            }
            Err(e) => Err(e),
        }
    }

    /// A process's side of the control channel: it must exist (a launcher made it) within `timeout`.
    pub fn join_control<T: Message>(&self, topic: &Topic<T>, timeout: Duration) -> Result<Sub<T>, BusError> {
        let start = Instant::now();
        let mut announced = false;
        let topic = topic.name();
        loop {
            match self.open::<T>(&topic, Open::Existing) {
                Ok((ps, ev, service)) => return make_sub(&ps, &ev, service, LATEST_BUFFER),
                Err(BusError::ChannelOpen { detail, .. }) if detail.contains("DoesNotExist") => {
                    if !announced {
                        announced = true;
                        eprintln!(
                            "rig: waiting up to {} ms for the launcher of run `{}` (start runs with `rig run`)",
                            timeout.as_millis(),
                            self.run_id
                        );
                    }
                    if start.elapsed() >= timeout {
                        return Err(BusError::NoSuchRun {
                            run_id: self.run_id.clone(),
                            waited_ms: timeout.as_millis() as u64,
                        });
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => return Err(e),
            }
        }
    }

    fn check_publisher<T>(&self, topic: &Topic<T>) -> Result<(), BusError> {
        if topic.may_publish(self.role) {
            return Ok(());
        }
        let allowed: Vec<&str> = topic.publishers().iter().map(|r| r.name()).collect();
        Err(BusError::NotPublisher { role: self.role.name(), topic: topic.name(), allowed: allowed.join(", ") })
    }

    #[allow(clippy::type_complexity)]
    fn open<T: ZeroCopySend + Copy + std::fmt::Debug + 'static>(
        &self,
        topic: &str,
        how: Open,
    ) -> Result<
        (
            iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
            iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
            String,
        ),
        BusError,
    > {
        let service = service_name(&self.run_id, topic);
        let err = |detail: String| BusError::ChannelOpen { service: service.clone(), detail };
        let name = ServiceName::new(&service).map_err(|e| err(format!("{e:?}")))?;
        let builder = self.node.service_builder(&name).publish_subscribe::<T>();
        let builder = rig_channel(builder);
        let type_name = std::any::type_name::<T>().to_string();
        let mismatch = |e: &PublishSubscribeOpenError| matches!(e, PublishSubscribeOpenError::IncompatibleTypes);
        let ps = match how {
            Open::OrCreate => builder.open_or_create().map_err(|e| {
                if format!("{e:?}").contains("IncompatibleTypes") {
                    BusError::LayoutMismatch { service: service.clone(), type_name: type_name.clone() }
                } else {
                    err(format!("{e:?}"))
                }
            })?,
            Open::Create => builder.create().map_err(|e| err(format!("{e:?}")))?,
            Open::Existing => builder.open().map_err(|e| {
                if mismatch(&e) {
                    BusError::LayoutMismatch { service: service.clone(), type_name: type_name.clone() }
                } else {
                    err(format!("{e:?}"))
                }
            })?,
        };
        let ev = self.node.service_builder(&name).event();
        let ev = rig_wakeup(ev).open_or_create().map_err(|e| err(format!("{e:?}")))?;
        Ok((ps, ev, service))
    }
}

/// The settings of every rig publish-subscribe service (docs/contract.md states them): a service
/// opened with other limits is refused, so they are set in one place.
fn rig_channel<T: ZeroCopySend + std::fmt::Debug + 'static, S: iceoryx2::service::Service>(
    b: iceoryx2::service::builder::publish_subscribe::Builder<T, (), S>,
) -> iceoryx2::service::builder::publish_subscribe::Builder<T, (), S> {
    b.max_publishers(8)
        .max_subscribers(10)
        .max_nodes(12)
        .subscriber_max_buffer_size(MAX_BUFFER)
        .history_size(0)
        .enable_safe_overflow(true)
}

/// The settings of every rig event service (the wake-up paired with a channel).
fn rig_wakeup<S: iceoryx2::service::Service>(
    b: iceoryx2::service::builder::event::Builder<S>,
) -> iceoryx2::service::builder::event::Builder<S> {
    b.max_notifiers(12).max_listeners(12).max_nodes(12)
}

type PsFactory<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

fn make_pub<T: ZeroCopySend + Copy + std::fmt::Debug + 'static>(
    ps: &PsFactory<T>,
    ev: &EventFactory,
    service: String,
) -> Result<Pub<T>, BusError> {
    let err = |e: String| BusError::ChannelOpen { service: service.clone(), detail: e };
    Ok(Pub {
        publisher: ps.publisher_builder().create().map_err(|e| err(format!("{e:?}")))?,
        notifier: ev.notifier_builder().create().map_err(|e| err(format!("{e:?}")))?,
        service,
        notify: true,
    })
}

fn make_sub<T: ZeroCopySend + Copy + std::fmt::Debug + 'static>(
    ps: &PsFactory<T>,
    ev: &EventFactory,
    service: String,
    buffer: usize,
) -> Result<Sub<T>, BusError> {
    let err = |e: String| BusError::ChannelOpen { service: service.clone(), detail: e };
    Ok(Sub {
        subscriber: ps
            .subscriber_builder()
            .buffer_size(buffer.min(MAX_BUFFER))
            .create()
            .map_err(|e| err(format!("{e:?}")))?,
        listener: ev.listener_builder().create().map_err(|e| err(format!("{e:?}")))?,
        service,
    })
}

#[derive(Clone, Copy)]
enum Open {
    OrCreate,
    Create,
    Existing,
}

/// Publishes and wakes the subscribers.
pub struct Pub<T: ZeroCopySend + std::fmt::Debug + 'static> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    service: String,
    notify: bool,
}

impl<T: ZeroCopySend + Copy + std::fmt::Debug + 'static> Pub<T> {
    /// Copies `msg` into shared memory and notifies. Never blocks on a slow subscriber.
    pub fn publish(&self, msg: &T) -> Result<(), BusError> {
        let err = |e: String| BusError::Send { service: self.service.clone(), detail: e };
        self.publisher.send_copy(*msg).map_err(|e| err(format!("{e:?}")))?;
        if self.notify {
            self.notifier.notify().map_err(|e| err(format!("{e:?}")))?;
        }
        Ok(())
    }

    /// A publisher that never wakes anyone: for topics only drained by a process that is awake
    /// anyway (the recorder). A notification costs about 8 us here; lockstep pays it every step.
    pub fn without_wakeup(mut self) -> Self {
        self.notify = false;
        self
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}

/// Receives, and sleeps until something arrives.
pub struct Sub<T: ZeroCopySend + std::fmt::Debug + 'static> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
    service: String,
}

impl<T: ZeroCopySend + Copy + std::fmt::Debug + 'static> Sub<T> {
    /// Hands every sample received so far to `f`, oldest first; returns how many.
    pub fn drain(&self, mut f: impl FnMut(T)) -> Result<usize, BusError> {
        let mut n = 0;
        loop {
            match self.subscriber.receive() {
                Ok(Some(s)) => {
                    f(*s.payload());
                    n += 1;
                }
                Ok(None) => return Ok(n),
                Err(e) => return Err(BusError::Receive { service: self.service.clone(), detail: format!("{e:?}") }),
            }
        }
    }

    /// The newest sample received so far and how many were received (the rest are skipped).
    pub fn latest(&self) -> Result<(Option<T>, usize), BusError> {
        let mut newest = None;
        let n = self.drain(|m| newest = Some(m))?;
        Ok((newest, n))
    }

    /// Sleeps until a notification arrives or `timeout` passes; clears pending notifications.
    /// Returns whether one arrived (a signal also ends the wait early, with `false`).
    pub fn wait(&self, timeout: Duration) -> bool {
        matches!(self.listener.timed_wait(|_| {}, timeout), Ok(n) if n > 0)
    }

    /// Clears pending notifications without sleeping.
    pub fn clear_events(&self) {
        let _ = self.listener.try_wait(|_| {});
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}

/// Nodes of the rig on this machine: `(alive, dead)` counts and the names of the dead.
pub fn list_nodes() -> (usize, Vec<String>) {
    let mut alive = 0;
    let mut dead = vec![];
    let _ = Node::<ipc::Service>::list(&config(), |state| {
        match &state {
            NodeState::Alive(_) => alive += 1,
            NodeState::Dead(v) => {
                dead.push(v.details().as_ref().map_or_else(|| "<unnamed>".to_string(), |d| d.name().to_string()))
            }
            _ => {}
        }
        CallbackProgression::Continue
    });
    (alive, dead)
}

/// A publisher that can be used from any thread (iceoryx2's thread-safe IPC variant, the same
/// shared memory and settings as [`Pub`], so ordinary subscribers receive it): for a callback that
/// runs on a thread it does not own, such as a Zenoh subscriber's.
pub struct SharedPub<T: ZeroCopySend + std::fmt::Debug + 'static> {
    // Ports borrow nothing from their node, but the node must outlive them.
    publisher: Publisher<ipc_threadsafe::Service, T, ()>,
    notifier: Notifier<ipc_threadsafe::Service>,
    _node: Node<ipc_threadsafe::Service>,
    service: String,
}

impl<T: Message> SharedPub<T> {
    /// A publisher on `topic` of run `run_id` (created if need be), in a node of its own.
    pub fn open(run_id: &str, role: Role, topic: &Topic<T>) -> Result<Self, BusError> {
        if !topic.may_publish(role) {
            let allowed: Vec<&str> = topic.publishers().iter().map(|r| r.name()).collect();
            return Err(BusError::NotPublisher { role: role.name(), topic: topic.name(), allowed: allowed.join(", ") });
        }
        set_log_level(LogLevel::Error);
        let name = format!("{}-{run_id}", role.name());
        let node_name =
            NodeName::new(&name).map_err(|e| BusError::NodeCreate { name: name.clone(), detail: format!("{e:?}") })?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config())
            .create::<ipc_threadsafe::Service>()
            .map_err(|e| BusError::NodeCreate { name: name.clone(), detail: format!("{e:?}") })?;
        let service = service_name(run_id, &topic.name());
        let err = |detail: String| BusError::ChannelOpen { service: service.clone(), detail };
        let sname = ServiceName::new(&service).map_err(|e| err(format!("{e:?}")))?;
        let ps = node.service_builder(&sname).publish_subscribe::<T>();
        let ps = rig_channel(ps).open_or_create().map_err(|e| err(format!("{e:?}")))?;
        let ev = node.service_builder(&sname).event();
        let ev = rig_wakeup(ev).open_or_create().map_err(|e| err(format!("{e:?}")))?;
        Ok(Self {
            publisher: ps.publisher_builder().create().map_err(|e| err(format!("{e:?}")))?,
            notifier: ev.notifier_builder().create().map_err(|e| err(format!("{e:?}")))?,
            _node: node,
            service,
        })
    }

    /// Copies `msg` into shared memory and notifies; never blocks on a slow subscriber.
    pub fn publish(&self, msg: &T) -> Result<(), BusError> {
        let err = |e: String| BusError::Send { service: self.service.clone(), detail: e };
        self.publisher.send_copy(*msg).map_err(|e| err(format!("{e:?}")))?;
        self.notifier.notify().map_err(|e| err(format!("{e:?}")))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_contract::msg::{Header, PlantState, RotorCommand};
    use rig_contract::topic;

    fn run_id(tag: &str) -> String {
        format!("test-{tag}-{}", std::process::id())
    }

    #[test]
    fn publish_subscribe_and_wake() {
        let bus = Bus::new(&run_id("ps"), Role::Plant).unwrap();
        let sub = bus.subscriber(&topic::PLANT_STATE, 8).unwrap();
        let publ = bus.publisher(&topic::PLANT_STATE).unwrap();
        for seq in 0..3 {
            publ.publish(&PlantState { header: Header { seq, ..Default::default() }, ..Default::default() }).unwrap();
        }
        assert!(sub.wait(Duration::from_millis(500)));
        let (latest, n) = sub.latest().unwrap();
        assert_eq!((latest.unwrap().header.seq, n), (2, 3));
        assert!(!sub.wait(Duration::from_millis(10)), "events were drained");
    }

    #[test]
    fn another_layout_on_the_same_topic_is_refused() {
        let bus = Bus::new(&run_id("layout"), Role::Plant).unwrap();
        let _a = bus.publisher(&Topic::<PlantState>::unlisted("x")).unwrap();
        let err = bus.subscriber(&Topic::<RotorCommand>::unlisted("x"), 8).err().expect("must fail");
        assert!(matches!(err, BusError::LayoutMismatch { .. }), "{err}");
    }

    #[test]
    fn joining_a_run_no_launcher_started_times_out_with_a_message() {
        let bus = Bus::new(&run_id("nosuch"), Role::Attitude).unwrap();
        let err = bus.join_control(&topic::CONTROL, Duration::from_millis(100)).err().unwrap();
        assert!(err.to_string().contains("no launcher started run"), "{err}");
    }

    #[test]
    fn a_run_id_can_be_claimed_once() {
        let id = run_id("claim");
        let a = Bus::new(&id, Role::Launcher).unwrap();
        let _c = a.create_control(&topic::CONTROL).unwrap();
        let b = Bus::new(&id, Role::Launcher).unwrap();
        assert!(matches!(b.create_control(&topic::CONTROL), Err(BusError::RunExists { .. })));
    }

    #[test]
    fn a_role_the_catalogue_does_not_list_cannot_publish() {
        let bus = Bus::new(&run_id("role"), Role::Attitude).unwrap();
        let err = bus.publisher(&topic::PLANT_STATE).err().expect("must fail");
        assert!(err.to_string().contains("attitude-ctl may not publish on `plant/state`"), "{err}");
    }
}
