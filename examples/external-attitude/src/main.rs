//! An attitude loop that is not the rig's: it joins a run that `rig run --external attitude`
//! started, using only what docs/contract.md publishes (service names, QoS, message layouts, the
//! start/stop protocol, the timing rules), and flies the scenario's attitude law from
//! `attitude_ctl` as a stand-in for your own flight-control code.
//!
//! `external-attitude --run-id ID --scenario FILE` (both printed by the launcher while it waits,
//! or given by `rig run --external attitude --external-cmd external-attitude`). Realtime: it runs
//! on its own clock (contract section 6). Lockstep: it runs once per release the plant tells it
//! (section 7), and so gives the built-in law's commands bit for bit.

use std::collections::VecDeque;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use rig_contract::msg::*;
use rig_contract::scenario::{RunMode, Scenario};
use rig_contract::topic;

type Result<T> = std::result::Result<T, String>;

/// CLOCK_MONOTONIC, ns: the clock of every stamp and of the run's `t0_mono_ns`.
fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid out-pointer; CLOCK_MONOTONIC exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// SIGTERM or SIGINT arrived: stop as after the launcher's STOP (contract section 4).
static SIGNALLED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    SIGNALLED.store(true, std::sync::atomic::Ordering::Relaxed);
}

fn signalled() -> bool {
    SIGNALLED.load(std::sync::atomic::Ordering::Relaxed)
}

fn sleep_until(t_ns: u64) {
    let now = now_ns();
    if t_ns > now {
        std::thread::sleep(Duration::from_nanos(t_ns - now));
    }
}

/// One channel: a publish-subscribe service and the event service of the same name (contract §2).
struct Channel<T: ZeroCopySend + std::fmt::Debug + 'static> {
    ps: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    ev: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
}

fn channel<T: ZeroCopySend + std::fmt::Debug + 'static>(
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

struct Out<T: ZeroCopySend + std::fmt::Debug + 'static> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
}

impl<T: ZeroCopySend + Copy + std::fmt::Debug + 'static> Out<T> {
    fn new(c: &Channel<T>) -> Result<Self> {
        Ok(Self {
            publisher: c.ps.publisher_builder().create().map_err(|e| format!("{e:?}"))?,
            notifier: c.ev.notifier_builder().create().map_err(|e| format!("{e:?}"))?,
        })
    }
    /// Copy, send, wake the subscribers (contract §3: every sample is followed by a notification).
    fn send(&self, m: T) -> Result<()> {
        self.publisher.send_copy(m).map_err(|e| format!("{e:?}"))?;
        self.notifier.notify().map_err(|e| format!("{e:?}"))?;
        Ok(())
    }
}

struct In<T: ZeroCopySend + std::fmt::Debug + 'static> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
}

impl<T: ZeroCopySend + Copy + std::fmt::Debug + 'static> In<T> {
    fn new(c: &Channel<T>) -> Result<Self> {
        Ok(Self {
            subscriber: c.ps.subscriber_builder().buffer_size(16).create().map_err(|e| format!("{e:?}"))?,
            listener: c.ev.listener_builder().create().map_err(|e| format!("{e:?}"))?,
        })
    }
    fn with_buffer(c: &Channel<T>, buffer: usize) -> Result<Self> {
        Ok(Self {
            subscriber: c.ps.subscriber_builder().buffer_size(buffer).create().map_err(|e| format!("{e:?}"))?,
            listener: c.ev.listener_builder().create().map_err(|e| format!("{e:?}"))?,
        })
    }
    /// Every sample received since the last call, oldest first, onto `keep` (which holds at most
    /// `max`); clears the wake-ups.
    fn drain_into(&self, keep: &mut VecDeque<T>, max: usize) -> Result<()> {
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
    fn wait(&self, timeout: Duration) {
        let _ = self.listener.timed_wait(|_| {}, timeout);
    }
    /// The newest sample received since the last call, if any; clears the wake-ups.
    fn newest(&self) -> Result<Option<T>> {
        let mut last = None;
        while let Some(s) = self.subscriber.receive().map_err(|e| format!("{e:?}"))? {
            last = Some(*s.payload());
        }
        let _ = self.listener.try_wait(|_| {});
        Ok(last)
    }
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("external-attitude: {e}");
            std::process::ExitCode::from(2)
        }
    }
}

fn run() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let arg = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
            .ok_or(format!("usage: external-attitude --run-id ID --scenario FILE (missing {flag})"))
    };
    let (run, file) = (arg("--run-id")?, arg("--scenario")?);
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
    }
    let s = Scenario::load(std::path::Path::new(&file)).map_err(|e| e.to_string())?;
    let t = s.timing();
    let lockstep = s.rig.mode == RunMode::Lockstep;

    set_log_level(LogLevel::Error);
    let mut config = Config::default();
    config.global.prefix = FileName::new(b"rig_").map_err(|e| format!("{e:?}"))?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(&format!("external-attitude-{run}")).map_err(|e| format!("{e:?}"))?)
        .config(&config)
        .create::<ipc::Service>()
        .map_err(|e| format!("cannot create the iceoryx2 node: {e:?}"))?;

    // Ports first, then Ready (contract §4), so nothing published after the start is missed.
    // Lockstep keeps every state and setpoint until a release names it (contract section 7).
    let buffer = if lockstep { 1024 } else { 16 };
    let states = In::<PlantState>::with_buffer(&channel(&node, &run, topic::loop_state(&s))?, buffer)?;
    let setpoints = In::<AttitudeSetpoint>::with_buffer(&channel(&node, &run, topic::ATTITUDE_SETPOINT)?, buffer)?;
    let releases = In::<LoopRelease>::with_buffer(&channel(&node, &run, topic::ATTITUDE_RELEASE)?, 1024)?;
    let commands = Out::<RotorCommand>::new(&channel(&node, &run, topic::ROTOR_COMMAND)?)?;
    let internals = Out::<AttitudeInternals>::new(&channel(&node, &run, topic::ATTITUDE_INTERNALS)?)?;
    let control = In::<RunControl>::new(&channel(&node, &run, topic::CONTROL)?)?;
    let ready = Out::<Ready>::new(&channel(&node, &run, topic::READY)?)?;

    // Say Ready until START (the launcher may subscribe after the first one).
    let me = Ready {
        role: Role::Attitude as u32,
        layout_version: LAYOUT_VERSION,
        pid: std::process::id() as u64,
        ..Default::default()
    };
    let deadline = now_ns() + 120_000_000_000;
    let start = loop {
        ready.send(me)?;
        std::thread::sleep(Duration::from_millis(10));
        match control.newest()? {
            Some(c) if c.command == control::START => break c,
            Some(c) if c.command == control::STOP => return Ok(()),
            _ if now_ns() > deadline => return Err(format!("run `{run}` did not start within 120 s")),
            _ => {}
        }
    };
    if start.layout_version != LAYOUT_VERSION {
        return Err(format!("the rig speaks layout {} and this build {LAYOUT_VERSION}", start.layout_version));
    }
    eprintln!("external-attitude: joined run {run} at 1/{} s", 1e9 / t.attitude_period_ns as f64);

    // The law: the scenario's own (any law that fills a RotorCommand would do).
    let mut law = attitude_ctl::AttitudeController::try_new(&s)?;
    let n = s.nominal_or_thesis();
    let dt_s = t.attitude_period_ns as f64 * 1e-9;
    // Until the position loop's first setpoint: hover, level (contract §5).
    let mut sp = AttitudeSetpoint {
        header: Header { seq: NO_SEQ, ..Default::default() },
        source_state_seq: NO_SEQ,
        thrust_vertical_n: n.mass_kg * n.gravity_m_s2,
        ..Default::default()
    };
    let ports = Ports { states, setpoints, commands, internals, control, releases };
    if lockstep {
        return lockstep_loop(&ports, &mut law, sp, dt_s);
    }
    let Ports { states, setpoints, commands, internals, control, .. } = &ports;
    let mut state: Option<PlantState> = None;
    // Release on the attitude grid, half a plant period after the plant's (contract §6).
    let phase = t.plant_period_ns / 2;
    let mut seq = 0u64;
    for cycle in 0.. {
        sleep_until(start.t0_mono_ns + phase + cycle * t.attitude_period_ns);
        if signalled() || control.newest()?.is_some_and(|c| c.command == control::STOP) {
            break;
        }
        if let Some(x) = states.newest()?.filter(|x| x.all_finite()) {
            state = Some(x);
        }
        if let Some(p) = setpoints.newest()?.filter(|p| p.all_finite()) {
            sp = p;
        }
        let Some(x) = state else { continue };
        if !answer(commands, internals, &mut law, &x, &sp, dt_s, seq, false)? {
            continue; // the plant would refuse it; its watchdog acts if this goes on
        }
        seq += 1;
    }
    eprintln!("external-attitude: stopped after {seq} commands");
    Ok(())
}

struct Ports {
    states: In<PlantState>,
    setpoints: In<AttitudeSetpoint>,
    commands: Out<RotorCommand>,
    internals: Out<AttitudeInternals>,
    control: In<RunControl>,
    releases: In<LoopRelease>,
}

/// One run of the law on `x` and `sp`, published as answer `seq`: internals, then the command
/// (contract section 3). `false`: the output was not finite and is not published (lockstep
/// publishes it all the same when `always`: the plant refuses it and counts it, and its answer
/// keeps the run going).
#[allow(clippy::too_many_arguments)]
fn answer(
    commands: &Out<RotorCommand>,
    internals: &Out<AttitudeInternals>,
    law: &mut attitude_ctl::AttitudeController,
    x: &PlantState,
    sp: &AttitudeSetpoint,
    dt_s: f64,
    seq: u64,
    always: bool,
) -> Result<bool> {
    let out = law.update(x, sp, dt_s);
    let header = Header { seq, sim_time_ns: x.header.sim_time_ns, mono_time_ns: now_ns() };
    let cmd = RotorCommand {
        header,
        source_state_seq: x.header.seq,
        source_state_sim_time_ns: x.header.sim_time_ns,
        source_state_mono_time_ns: x.header.mono_time_ns,
        setpoint_seq: sp.header.seq,
        wrench_demand: out.wrench_demand,
        rotor_rpm_unclamped: out.rotor_rpm_unclamped,
        rotor_rpm: out.rotor_rpm,
        saturated_mask: out.saturated_mask,
        _reserved: 0,
    };
    if !cmd.all_finite() && !always {
        return Ok(false);
    }
    internals.send(AttitudeInternals {
        header,
        source_state_seq: x.header.seq,
        roll: out.internals[0],
        pitch: out.internals[1],
        yaw: out.internals[2],
        thrust_n: out.thrust_n,
        thrust_applied_n: out.thrust_applied_n,
    })?;
    commands.send(cmd)?;
    Ok(true)
}

/// Lockstep (contract section 7): for each release, in order, the state and the setpoint it names,
/// the law once, the answer it asks for; until the END release, then the launcher's STOP.
fn lockstep_loop(
    p: &Ports,
    law: &mut attitude_ctl::AttitudeController,
    hover: AttitudeSetpoint,
    dt_s: f64,
) -> Result<()> {
    let (mut states, mut setpoints, mut told) = (VecDeque::new(), VecDeque::new(), VecDeque::new());
    let mut answered = 0u64;
    let stopped = |p: &Ports| -> Result<bool> {
        Ok(signalled() || p.control.newest()?.is_some_and(|c| c.command == control::STOP))
    };
    loop {
        p.releases.drain_into(&mut told, 1024)?;
        let Some(r) = told.pop_front() else {
            if stopped(p)? {
                break;
            }
            p.releases.wait(Duration::from_millis(20));
            continue;
        };
        if r.flags & release_flags::END != 0 {
            while !stopped(p)? {
                std::thread::sleep(Duration::from_millis(10));
            }
            break;
        }
        // Both were published before the release or are on their way: wait for them.
        let x = loop {
            p.states.drain_into(&mut states, 1024)?;
            if let Some(x) = states.iter().rev().find(|x| x.header.seq == r.state_seq) {
                break *x;
            }
            if stopped(p)? {
                return Ok(());
            }
            p.states.wait(Duration::from_millis(20));
        };
        let sp = if r.setpoint_seq == NO_SEQ {
            hover
        } else {
            loop {
                p.setpoints.drain_into(&mut setpoints, 1024)?;
                if let Some(sp) = setpoints.iter().rev().find(|sp| sp.header.seq == r.setpoint_seq) {
                    break *sp;
                }
                if stopped(p)? {
                    return Ok(());
                }
                p.setpoints.wait(Duration::from_millis(20));
            }
        };
        answer(&p.commands, &p.internals, law, &x, &sp, dt_s, r.answer_seq, true)?;
        answered += 1;
    }
    eprintln!("external-attitude: stopped after {answered} answers");
    Ok(())
}
