//! The contract's plumbing for the example processes (docs/contract.md sections 2 to 4): a
//! channel is a publish-subscribe service and the event service of the same name; a sample sent is
//! followed by a notification; the clock is CLOCK_MONOTONIC; SIGTERM and SIGINT stop like STOP.

use std::collections::VecDeque;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use rig_contract::topic;

pub type Result<T> = std::result::Result<T, String>;

/// CLOCK_MONOTONIC, ns: the clock of every stamp and of the run's `t0_mono_ns`.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid out-pointer; CLOCK_MONOTONIC exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// SIGTERM or SIGINT arrived: stop as after the launcher's STOP (contract section 4).
pub static SIGNALLED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    SIGNALLED.store(true, std::sync::atomic::Ordering::Relaxed);
}

pub fn signalled() -> bool {
    SIGNALLED.load(std::sync::atomic::Ordering::Relaxed)
}

pub fn sleep_until(t_ns: u64) {
    let now = now_ns();
    if t_ns > now {
        std::thread::sleep(Duration::from_nanos(t_ns - now));
    }
}

/// One channel: a publish-subscribe service and the event service of the same name (contract §2).
pub struct Channel<T: ZeroCopySend + std::fmt::Debug + 'static> {
    pub ps: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    pub ev: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
}

pub fn channel<T: ZeroCopySend + std::fmt::Debug + 'static>(
    node: &Node<ipc::Service>,
    run: &str,
    topic: topic::Topic<T>,
) -> Result<Channel<T>> {
    let topic = &topic.name();
    let name = ServiceName::new(&format!("rig/{run}/{topic}")).map_err(|e| format!("{topic}: {e:?}"))?;
    let ps = node
        .service_builder(&name)
        .publish_subscribe::<T>()
        .max_publishers(8)
        .max_subscribers(10)
        .max_nodes(12)
        .subscriber_max_buffer_size(1024)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| format!("{topic}: {e:?}"))?;
    let ev = node
        .service_builder(&name)
        .event()
        .max_notifiers(12)
        .max_listeners(12)
        .max_nodes(12)
        .open_or_create()
        .map_err(|e| format!("{topic} (event): {e:?}"))?;
    Ok(Channel { ps, ev })
}

pub struct Out<T: ZeroCopySend + std::fmt::Debug + 'static> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
}

impl<T: ZeroCopySend + Copy + std::fmt::Debug + 'static> Out<T> {
    pub fn new(c: &Channel<T>) -> Result<Self> {
        Ok(Self {
            publisher: c.ps.publisher_builder().create().map_err(|e| format!("{e:?}"))?,
            notifier: c.ev.notifier_builder().create().map_err(|e| format!("{e:?}"))?,
        })
    }
    /// Copy, send, wake the subscribers (contract §3: every sample is followed by a notification).
    pub fn send(&self, m: T) -> Result<()> {
        self.publisher.send_copy(m).map_err(|e| format!("{e:?}"))?;
        self.notifier.notify().map_err(|e| format!("{e:?}"))?;
        Ok(())
    }
}

pub struct In<T: ZeroCopySend + std::fmt::Debug + 'static> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
}

impl<T: ZeroCopySend + Copy + std::fmt::Debug + 'static> In<T> {
    pub fn new(c: &Channel<T>) -> Result<Self> {
        Ok(Self {
            subscriber: c.ps.subscriber_builder().buffer_size(16).create().map_err(|e| format!("{e:?}"))?,
            listener: c.ev.listener_builder().create().map_err(|e| format!("{e:?}"))?,
        })
    }
    pub fn with_buffer(c: &Channel<T>, buffer: usize) -> Result<Self> {
        Ok(Self {
            subscriber: c.ps.subscriber_builder().buffer_size(buffer).create().map_err(|e| format!("{e:?}"))?,
            listener: c.ev.listener_builder().create().map_err(|e| format!("{e:?}"))?,
        })
    }
    /// Every sample received since the last call, oldest first, onto `keep` (which holds at most
    /// `max`); clears the wake-ups.
    pub fn drain_into(&self, keep: &mut VecDeque<T>, max: usize) -> Result<()> {
        let _ = self.listener.try_wait(|_| {});
        while let Some(s) = self.subscriber.receive().map_err(|e| format!("{e:?}"))? {
            if keep.len() == max {
                keep.pop_front();
            }
            keep.push_back(*s.payload());
        }
        Ok(())
    }
    /// Sleeps until a sample is announced or `timeout` passes.
    pub fn wait(&self, timeout: Duration) {
        let _ = self.listener.timed_wait(|_| {}, timeout);
    }
    /// The newest sample received since the last call, if any; clears the wake-ups.
    pub fn newest(&self) -> Result<Option<T>> {
        let mut last = None;
        while let Some(s) = self.subscriber.receive().map_err(|e| format!("{e:?}"))? {
            last = Some(*s.payload());
        }
        let _ = self.listener.try_wait(|_| {});
        Ok(last)
    }
}

/// The process's iceoryx2 node, with the rig's prefix (contract section 2).
pub fn node(name: &str) -> Result<Node<ipc::Service>> {
    set_log_level(LogLevel::Error);
    let mut config = Config::default();
    config.global.prefix = FileName::new(b"rig_").map_err(|e| format!("{e:?}"))?;
    NodeBuilder::new()
        .name(&NodeName::new(name).map_err(|e| format!("{e:?}"))?)
        .config(&config)
        .create::<ipc::Service>()
        .map_err(|e| format!("cannot create the iceoryx2 node: {e:?}"))
}

/// Says Ready as `role` until START (contract section 4); `None` if the launcher stopped the run first.
pub fn join(
    ready: &Out<rig_contract::msg::Ready>,
    control: &In<rig_contract::msg::RunControl>,
    role: rig_contract::msg::Role,
    run: &str,
) -> Result<Option<rig_contract::msg::RunControl>> {
    use rig_contract::msg::{LAYOUT_VERSION, Ready, control as cmd};
    let me = Ready {
        role: role as u32,
        layout_version: LAYOUT_VERSION,
        pid: std::process::id() as u64,
        ..Default::default()
    };
    let deadline = now_ns() + 120_000_000_000;
    loop {
        ready.send(me)?;
        std::thread::sleep(Duration::from_millis(10));
        match control.newest()? {
            Some(c) if c.command == cmd::START => {
                if c.layout_version != LAYOUT_VERSION {
                    return Err(format!("the rig speaks layout {} and this build {LAYOUT_VERSION}", c.layout_version));
                }
                return Ok(Some(c));
            }
            Some(c) if c.command == cmd::STOP => return Ok(None),
            _ if now_ns() > deadline => return Err(format!("run `{run}` did not start within 120 s")),
            _ if signalled() => return Ok(None),
            _ => {}
        }
    }
}

/// Stops like STOP on SIGTERM and SIGINT.
pub fn on_signals() {
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
    }
}
