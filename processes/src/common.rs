//! What every process does around its loop: load the scenario, join the run, place itself, say
//! it is ready, wait for the start, publish its timing (the [`Shell`] of its realtime cycle) and,
//! from a thread of its own, its machine statistics, and stop cleanly.

use std::path::PathBuf;
use std::sync::atomic::{AtomicI32, AtomicU64, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use rig_contract::msg::*;
use rig_contract::scenario::{ExternalRole, Scenario};
use rig_contract::topic;
use rig_runtime::bus::{Bus, Pub, SharedPub, Sub};
use rig_runtime::clock::monotonic_ns;
use rig_runtime::cycle::Shell;
use rig_runtime::periodic::Periodic;
use rig_runtime::placement::{self, Placement};
use rig_runtime::{rt, signal, stats};

/// Arguments every process takes.
#[derive(clap::Args, Debug, Clone)]
pub struct ProcessArgs {
    /// The run to join (printed by `rig run`; a launcher must have started it).
    #[arg(long)]
    pub run_id: String,
    /// The run's scenario file (the launcher writes it into the run folder).
    #[arg(long)]
    pub scenario: PathBuf,
}

/// A process's connection to its run.
pub struct Ctx {
    pub role: Role,
    pub scenario: Scenario,
    pub bus: Bus,
    pub placement: Placement,
    control: Sub<RunControl>,
    events: Pub<RunEvent>,
    timing: Pub<LoopTiming>,
    stats: stats::Reporter,
    event_seq: u64,
    timing_seq: u64,
    stop: bool,
    /// The newest sim time this process reached (its timing records set it).
    sim_time_ns: AtomicU64,
    pub start: RunControl,
}

/// The newest SIGINT or SIGTERM this process received (0: none).
static LAST_SIGNAL: AtomicI32 = AtomicI32::new(0);
/// The signal that stopped this process's run before the launcher's STOP (0: none did).
static ENDED_BY: AtomicI32 = AtomicI32::new(0);

extern "C" fn note_signal(sig: libc::c_int) {
    LAST_SIGNAL.store(sig, Ordering::Relaxed);
}

/// Notes which stop signal arrives. Installed before the runtime's handlers, which chain to it.
fn note_stop_signals() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        for sig in [libc::SIGINT, libc::SIGTERM] {
            // SAFETY: a zeroed sigaction with an async-signal-safe handler (one atomic store).
            unsafe {
                let mut sa: libc::sigaction = std::mem::zeroed();
                sa.sa_sigaction = note_signal as extern "C" fn(libc::c_int) as usize;
                sa.sa_flags = libc::SA_RESTART;
                libc::sigemptyset(&mut sa.sa_mask);
                libc::sigaction(sig, &sa, std::ptr::null_mut());
            }
        }
    });
}

/// The signal that cut this process's run short (a SIGTERM or SIGINT that came before the
/// launcher's STOP), if one did: the process then exits with 128 + its number, as a shell
/// reports a process a signal ended, and the launcher counts the run failed.
pub fn ended_by_signal() -> Option<i32> {
    Some(ENDED_BY.load(Ordering::Relaxed)).filter(|&s| s > 0)
}

/// The name of a stop signal, as people write it.
pub fn signal_name(sig: i32) -> String {
    match sig {
        libc::SIGINT => "SIGINT".into(),
        libc::SIGTERM => "SIGTERM".into(),
        libc::SIGKILL => "SIGKILL".into(),
        libc::SIGHUP => "SIGHUP".into(),
        libc::SIGQUIT => "SIGQUIT".into(),
        libc::SIGSEGV => "SIGSEGV".into(),
        libc::SIGABRT => "SIGABRT".into(),
        libc::SIGBUS => "SIGBUS".into(),
        other => format!("signal {other}"),
    }
}

impl Ctx {
    /// Joins the run: fails with a clear message if no launcher started it.
    pub fn join(role: Role, args: &ProcessArgs) -> Result<Self> {
        note_stop_signals();
        signal::install();
        let scenario = Scenario::load(&args.scenario)?;
        rig_sim::check_plugins(&scenario).map_err(|e| anyhow::anyhow!("{}: {e}", args.scenario.display()))?;
        let bus = Bus::new(&args.run_id, role)?;
        let timeout = Duration::from_millis(scenario.rig.startup_timeout_ms);
        let control = bus.join_control(&topic::CONTROL, timeout)?;
        let events = bus.publisher(&topic::EVENTS)?.without_wakeup();
        let timing = bus.publisher(&topic::TIMING.of(role))?.without_wakeup();
        // Before the placement applies: the statistics thread keeps SCHED_OTHER and every core.
        let stats = machine_stats(&args.run_id, role)?;
        let placement = placement::resolve(&scenario, role, placement::cores());
        Ok(Self {
            role,
            scenario,
            bus,
            placement,
            control,
            events,
            timing,
            stats,
            event_seq: 0,
            timing_seq: 0,
            stop: false,
            sim_time_ns: AtomicU64::new(0),
            start: RunControl::default(),
        })
    }

    /// Applies the placement, says so on the event topic, announces readiness and waits for the
    /// launcher's start. Call once the process's own ports are open.
    pub fn ready_and_wait_start(&mut self) -> Result<RunControl> {
        let report = rt::apply(&self.placement.rt);
        for w in &report.warnings {
            eprintln!("rig {}: warning: {w}", self.role.name());
            self.event(event_kind::WARNING, 2, w);
        }
        let settings = format!(
            "{}; wake: {}; miss policy: {}; asked for: {}",
            report.in_effect.describe(),
            self.placement.wake,
            self.placement.miss,
            self.placement.rt
        );
        self.event(event_kind::REALTIME_SETTINGS, 1, &settings);
        let ready = self.bus.publisher(&topic::READY)?;
        let me = Ready {
            role: self.role as u32,
            layout_version: LAYOUT_VERSION,
            pid: std::process::id() as u64,
            ..Default::default()
        };
        let timeout = self.scenario.rig.peer_wait();
        let until = monotonic_ns() + timeout.as_nanos() as u64;
        loop {
            ready.publish(&me)?;
            self.control.wait(Duration::from_millis(10));
            let mut start = None;
            self.control.drain(|c| {
                if c.command == control::START {
                    start = Some(c);
                }
                if c.command == control::STOP {
                    start = None;
                }
            })?;
            if let Some(s) = start {
                if s.layout_version != LAYOUT_VERSION {
                    bail!(
                        "the launcher speaks message layout {} and this process {LAYOUT_VERSION}: both must come from one build",
                        s.layout_version
                    );
                }
                self.start = s;
                self.event(
                    event_kind::STARTED,
                    1,
                    &format!("{} started (pid {})", self.role.name(), std::process::id()),
                );
                return Ok(s);
            }
            if signal::stop_requested() {
                bail!("stopped before the run started");
            }
            if monotonic_ns() > until {
                bail!("the launcher of run `{}` did not start it within {} s", self.bus.run_id(), timeout.as_secs());
            }
        }
    }

    /// Whether to stop: a signal, or the launcher's STOP (the recorder's: FINISH_LOG, which the
    /// launcher sends once the producers have ended and their last words are on the bus).
    pub fn should_stop(&mut self) -> bool {
        if !self.stop {
            let signalled = signal::stop_requested();
            let mut told = false;
            let ends_me = if self.role == Role::Recorder { control::FINISH_LOG } else { control::STOP };
            let _ = self.control.drain(|c| told |= c.command == ends_me);
            self.stop = signalled || told;
            // The launcher publishes STOP before it signals anything: a signal without it came
            // from elsewhere and cut the run short.
            if signalled && !told && self.start.command == control::START {
                self.cut_short();
            }
        }
        self.stop
    }

    /// A signal stopped the run before its end: said, logged, and this process's exit status.
    fn cut_short(&mut self) {
        let sig = match LAST_SIGNAL.load(Ordering::Relaxed) {
            0 => libc::SIGTERM,
            s => s,
        };
        ENDED_BY.store(sig, Ordering::Relaxed);
        let sim_time_ns = self.sim_time_ns.load(Ordering::Relaxed);
        let text = format!(
            "{} ended by {} at {:.2} s of {:.2} s: the run is cut short",
            self.role.name(),
            signal_name(sig),
            sim_time_ns as f64 * 1e-9,
            self.scenario.duration_s
        );
        eprintln!("rig {}: {text}", self.role.name());
        self.event_at(event_kind::PROCESS_EXIT, 3, &text, sim_time_ns);
    }

    /// Publishes a run event (and counts nothing: events are rare).
    pub fn event(&mut self, kind: u32, level: u32, text: &str) {
        self.event_at(kind, level, text, 0);
    }

    /// A run event that belongs to sim time `sim_time_ns` (a scenario event).
    pub fn event_at(&mut self, kind: u32, level: u32, text: &str, sim_time_ns: u64) {
        let header = Header { seq: self.event_seq, sim_time_ns, mono_time_ns: monotonic_ns() };
        self.event_seq += 1;
        let _ = self.events.publish(&RunEvent::new(header, self.role, kind, level, text));
    }

    /// Publishes one cycle's timing (the header is filled here).
    pub fn publish_timing(&mut self, mut t: LoopTiming, sim_time_ns: u64) {
        t.header = Header { seq: self.timing_seq, sim_time_ns, mono_time_ns: monotonic_ns() };
        t.role = self.role as u32;
        self.timing_seq += 1;
        let _ = self.timing.publish(&t);
        self.stats.set_sim_time(sim_time_ns);
        self.sim_time_ns.store(sim_time_ns, Ordering::Relaxed);
    }

    /// Starts publishing the machine statistics, once a second from their own thread (realtime
    /// loops, the recorder and the bridge; lockstep loops do not).
    pub fn report_machine_stats(&self) {
        self.stats.start();
    }

    /// The sim time the machine statistics are stamped with (a loop's timing records set it).
    pub fn note_sim_time(&self, sim_time_ns: u64) {
        self.stats.set_sim_time(sim_time_ns);
        self.sim_time_ns.store(sim_time_ns, Ordering::Relaxed);
    }

    /// This process's release grid from `first_release_ns`: every `period_ns`, with its
    /// placement's deadline (default: the period), wake mode and miss policy.
    pub fn release_grid(&self, first_release_ns: u64, period_ns: u64) -> Periodic {
        let p = &self.placement;
        Periodic::new(first_release_ns, period_ns, p.deadline_ns.unwrap_or(period_ns), p.wake, p.miss)
    }
}

/// How long a lockstep process waits for the output of the loop `peer`, and what it calls that
/// output when it does not come: an external loop gets `[external] timeout_s` (a process the user
/// wrote may be slow, a Python one starts slowly) and is named as external.
pub fn lockstep_wait(s: &Scenario, peer: ExternalRole, what: &str) -> (Duration, String) {
    match s.external.as_ref().filter(|e| e.get(peer).is_some()) {
        Some(e) => (Duration::from_secs_f64(e.timeout_s), format!("{what} from the external {} loop", peer.key())),
        None => (s.rig.peer_wait(), what.to_string()),
    }
}

impl Shell for Ctx {
    fn should_stop(&mut self) -> bool {
        Ctx::should_stop(self)
    }
    fn event(&mut self, kind: u32, level: u32, text: &str) {
        Ctx::event(self, kind, level, text)
    }
    fn publish_timing(&mut self, timing: LoopTiming, sim_time_ns: u64) {
        Ctx::publish_timing(self, timing, sim_time_ns)
    }
}

/// The machine statistics of `role` on `stats/<role>`, from a thread with a port of its own.
fn machine_stats(run_id: &str, role: Role) -> Result<stats::Reporter> {
    let port = SharedPub::<MachineStats>::open(run_id, role, &topic::STATS.of(role))?;
    let mut seq = 0;
    let reporter = stats::Reporter::spawn(Duration::from_secs(1), move |r, mono_time_ns, sim_time_ns| {
        let msg = MachineStats {
            header: Header { seq, sim_time_ns, mono_time_ns },
            role: role as u32,
            involuntary_switches: r.involuntary_switches,
            voluntary_switches: r.voluntary_switches,
            cpu_time_ns: r.cpu_time_ns,
            steal_share: r.steal_share,
            busy_share: r.busy_share,
            ..Default::default()
        };
        seq += 1;
        let _ = port.publish(&msg);
    });
    reporter.with_context(|| format!("{}: cannot start the machine statistics thread", role.name()))
}
