//! `rig run`: starts the processes of a run in order, supervises them, stops them in order, and
//! reports. How it finds the processes: by default it starts its own executable with the role as
//! subcommand (`rig plant ...`), so `cargo run --release` builds everything a run needs; with
//! `--process-bin DIR` it starts `DIR/rig-plant`, `DIR/rig-attitude-ctl`, ... instead (the
//! standalone binaries of this crate, the same entry points).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use rig_contract::msg::*;
use rig_contract::scenario::{ExternalRole, RunMode, Scenario};
use rig_contract::topic;
use rig_metrics::Summary;
use rig_runtime::bus::{Bus, Pub, Sub};
use rig_runtime::clock::monotonic_ns;
use rig_runtime::signal;
use rig_runtime::supervise::{Supervisor, describe};

use crate::noise::{self, NoiseProcess};

/// What `rig run` was asked.
#[derive(Debug, Clone)]
pub struct RunRequest {
    pub scenario: Scenario,
    pub out_dir: PathBuf,
    pub json: Option<PathBuf>,
    pub run_id: Option<String>,
    pub process_bin: Option<PathBuf>,
    /// Print progress lines.
    pub verbose: bool,
    /// `--baseline`: measure the machine's floor in a block of this many seconds per part before
    /// the flight and another after it (see [`crate::baseline`]).
    pub baseline_seconds: Option<f64>,
    /// `--remote attitude`: a role another host runs (`rig join`), through a bridge this run starts.
    pub remote: Option<Role>,
    /// `--live ADDR`: the recorder serves the live view (Foxglove WebSocket) there.
    pub live: Option<std::net::SocketAddr>,
}

/// How a run ended.
#[derive(Debug)]
pub struct RunReport {
    pub summary: Option<Summary>,
    /// Processes that failed, with how they ended.
    pub failures: Vec<String>,
    pub interrupted: bool,
    pub run_id: String,
    pub out_dir: PathBuf,
    /// The plots the recorder drew into the run folder as it finished the log, in their order.
    pub plots: Vec<PathBuf>,
    /// What the run's processes left behind, for the summary.
    pub leftovers: Option<rig_metrics::Leftovers>,
}

/// The environment variable that marks every process a run started, and what those start.
const RUN_MARK: &str = "RIG_RUN_MARK";

/// The run's graph: which processes it has, the order they start and stop in.
fn graph(req: &RunRequest) -> rig_contract::graph::Graph {
    rig_contract::graph::Graph::of(&req.scenario, req.remote)
}

fn command_for(req: &RunRequest, role: Role, scenario_path: &Path, run_id: &str) -> Result<Command> {
    let mut cmd = match &req.process_bin {
        Some(dir) => Command::new(dir.join(format!("rig-{}", role.name()))),
        None => {
            let mut c = Command::new(std::env::current_exe().context("cannot find the rig executable")?);
            c.arg(role.name());
            c
        }
    };
    if role == Role::Bridge {
        // No standalone binary: always this executable's subcommand.
        cmd = Command::new(std::env::current_exe().context("cannot find the rig executable")?);
        cmd.arg("bridge");
    }
    cmd.arg("--run-id").arg(run_id).arg("--scenario").arg(scenario_path);
    if role == Role::Recorder || role == Role::Bridge {
        cmd.arg("--out").arg(&req.out_dir);
        if let Some(addr) = req.live {
            cmd.arg("--live").arg(addr.to_string());
        }
    }
    Ok(cmd)
}

/// `rig noise SCENARIO` (or `DIR/rig-noise SCENARIO` with `--process-bin DIR`).
fn noise_command(req: &RunRequest, scenario_path: &Path) -> Result<Command> {
    let mut cmd = match &req.process_bin {
        Some(dir) => Command::new(dir.join("rig-noise")),
        None => {
            let mut c = Command::new(std::env::current_exe().context("cannot find the rig executable")?);
            c.arg(noise::NAME);
            c
        }
    };
    cmd.arg(scenario_path);
    Ok(cmd)
}

fn new_run_id() -> String {
    let t = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    format!("{:08x}", (t ^ (u64::from(std::process::id()) << 32)).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 32)
}

/// Whether this process was asked to stop (Ctrl-C, SIGTERM): a run that failed then was stopped.
pub fn stop_requested() -> bool {
    signal::stop_requested()
}

/// Runs a whole rig: checks, the run folder, the processes started in order, the start,
/// supervision, the stop in order, the summary.
pub fn run(req: &RunRequest) -> Result<RunReport> {
    signal::install();
    check_live_view(req)?;
    let noise = CpuNoise::check(&req.scenario)?;
    let folder = write_run_folder(req)?;
    let s = &folder.scenario;
    clean_stale_resources(req.verbose);
    let run_id = req.run_id.clone().unwrap_or_else(new_run_id);
    let mut bus = LauncherBus::open(&run_id, folder.external.clone())?;
    bus.names = folder.external.iter().map(|&r| (r, who(s, r, &req.out_dir))).collect();
    if req.verbose {
        eprintln!("rig: run {run_id} ({}) in {}", s.rig.mode.name(), req.out_dir.display());
    }
    // PM QoS: the request holds while the file stays open (the kernel drops it when we exit).
    let _pm_qos = hold_cpu_dma_latency(s, &mut bus);
    // `--baseline`: the floor before the flight, before any process of the run is started.
    let baseline_before = match req.baseline_seconds {
        Some(seconds) => Some(rig_machine::baseline::before_flight(s, seconds, req.verbose)?),
        None => None,
    };
    // What an external loop starts and leaves behind, even in a session of its own, is found
    // and ended with the run (docs/decisions/0029-contained-loops-and-joiners.md).
    if !rig_runtime::supervise::become_subreaper() && folder.scenario.external.is_some() {
        eprintln!(
            "rig: warning: cannot become the reaper of what the external loops start (PR_SET_CHILD_SUBREAPER): a process one starts in a session of its own may outlive the run"
        );
    }
    let mut sup = Supervisor::marked(RUN_MARK, &format!("{}-{run_id}", std::process::id()));
    let startup = s.rig.startup_wait();
    let mut report = RunReport {
        summary: None,
        failures: vec![],
        interrupted: false,
        run_id: run_id.clone(),
        out_dir: req.out_dir.clone(),
        plots: vec![],
        leftovers: None,
    };
    let started = start_processes(req, &folder, &run_id, &mut sup, &mut bus, startup)
        .and_then(|()| start_noise(req, &noise, &folder.scenario_path, &mut bus, startup))
        .and_then(|noise_proc| start_run(s, &run_id, &mut bus, noise_proc));
    let mut noise_proc = match started {
        Ok(noise_proc) => noise_proc,
        Err(e) => {
            sup.stop_all(&graph(req).stop_order(), Duration::from_millis(500));
            return Err(e);
        }
    };
    let loop_s = supervise(s, &req.out_dir, &mut sup, noise_proc.as_mut(), &mut bus, &mut report);
    stop_processes(req, &mut sup, noise_proc.as_mut(), &mut bus, &mut report);
    report.plots = plot_files(&req.out_dir).filter(|p| p.is_file()).collect();
    // `--baseline`: the floor after the flight, with every process stopped; into the log and summary.
    if let Some(before) = &baseline_before
        && !report.interrupted
    {
        rig_machine::baseline::after_flight(s, before, &req.out_dir, req.verbose);
    }
    finish_summary(req, &mut report, loop_s)?;
    Ok(report)
}

/// A taken live-view address stops the run here, before anything starts.
fn check_live_view(req: &RunRequest) -> Result<()> {
    if let Some(addr) = req.live {
        crate::live_view::check_free(addr)?;
        if let Some(w) = crate::live_view::exposure_warning(addr) {
            eprintln!("rig: warning: {w}");
        }
    }
    Ok(())
}

/// The run's CPU noise: realtime runs only.
struct CpuNoise {
    on: bool,
    warnings: Vec<String>,
}

impl CpuNoise {
    /// Every burner's core must exist before anything starts; the warnings are printed now and
    /// logged once the rig is ready.
    fn check(s: &Scenario) -> Result<Self> {
        let on = s.rig.mode == RunMode::Realtime && !s.noise.cpu.is_empty();
        let warnings = if on {
            noise::check_cores(&s.noise.cpu, noise::online_cores())
                .map_err(|e| anyhow::anyhow!("scenario `{}`: {e}", s.name))?;
            noise::warnings_for(s)
        } else {
            if let Some(note) = noise::ignored_note(s, "lockstep runs") {
                eprintln!("rig: note: {note}");
            }
            vec![]
        };
        for w in &warnings {
            eprintln!("rig: warning: {w}");
        }
        Ok(Self { on, warnings })
    }
}

/// The run folder with the scenario as the processes read it.
struct RunFolder {
    /// The request's scenario, with `--remote`'s peers file made absolute.
    scenario: Scenario,
    scenario_path: PathBuf,
    /// Roles left to processes the user starts (`--external`), and the `--remote` one.
    external: Vec<Role>,
}

/// Creates the run folder and writes `scenario.toml` into it; `--remote` checked first.
fn write_run_folder(req: &RunRequest) -> Result<RunFolder> {
    std::fs::create_dir_all(&req.out_dir)
        .with_context(|| format!("cannot create the run folder {}", req.out_dir.display()))?;
    let mut scenario = req.scenario.clone();
    // The scenario's `[external]` loops (`--external` writes them there), and the remote one.
    let mut external: Vec<Role> =
        scenario.external.iter().flat_map(|e| e.loops()).map(|(r, _)| external_role(r)).collect();
    for (role, _) in scenario.external.iter().flat_map(|e| e.loops()) {
        let key = role.key();
        if scenario.rig.mode == RunMode::Realtime && !loop_faults(&scenario, role).is_empty() {
            eprintln!(
                "rig: note: [noise.{key}] injects faults into the rig's own {key} cycle; the external {key} loop runs its own cycle in realtime, so they do not apply (a lockstep run applies them through its releases)"
            );
        }
    }
    if let Some(role) = req.remote {
        if scenario.rig.mode != RunMode::Realtime {
            bail!("--remote runs in realtime only: a lockstep run cannot wait on another host's link");
        }
        let remote = scenario.remote.get_or_insert_with(Default::default);
        // The bridge reads the run folder's copy: make the peers file's path absolute now.
        if let Some(p) = &remote.peers_file {
            remote.peers_file = Some(std::fs::canonicalize(p).with_context(|| {
                format!("remote.peers_file `{}`: cannot read it (a path is relative to where rig runs)", p.display())
            })?);
        }
        // Who may join, before anything starts: refused here rather than in the bridge's log.
        if crate::bridge::check_remote(remote)? == rig_bridge::Auth::None {
            eprintln!(
                "rig: warning: no [remote] peers_file: any process of this host that reaches {} may join the run",
                remote.listen
            );
        }
        if external.contains(&role) {
            bail!("the {} loop cannot be both external ([external]) and remote (--remote)", role.name());
        }
        external.push(role);
    }
    let scenario_path = req.out_dir.join("scenario.toml");
    rig_contract::files::replace_file(&scenario_path, scenario.to_toml().as_bytes())
        .with_context(|| format!("cannot write {}", scenario_path.display()))?;
    // An earlier run's plots (`--force`): the plots listed after this run are this run's.
    for plot in plot_files(&req.out_dir).filter(|p| p.is_file()) {
        std::fs::remove_file(&plot)
            .with_context(|| format!("cannot remove an earlier run's plot {}", plot.display()))?;
    }
    Ok(RunFolder { scenario, scenario_path, external })
}

/// Every plot the recorder may draw into `dir`, in the order it lists them.
fn plot_files(dir: &Path) -> impl Iterator<Item = PathBuf> + '_ {
    rig_analysis::plots::FILE_NAMES.iter().map(|name| dir.join(name))
}

/// What dead rig processes of earlier runs left in iceoryx2's files.
fn clean_stale_resources(verbose: bool) {
    let stale = rig_runtime::stale::cleanup_dead_nodes();
    if stale.cleaned > 0 && verbose {
        eprintln!("rig: cleaned the resources of {} dead rig process(es) of earlier runs", stale.cleaned);
    }
    for left in &stale.left {
        eprintln!("rig: warning: stale resources of a dead rig process could not be cleaned: {left}");
    }
}

/// The launcher's side of the run: the control channel it claims, the processes' readiness, and
/// its own events.
struct LauncherBus {
    control: Pub<RunControl>,
    ready: Sub<Ready>,
    events: Pub<RunEvent>,
    event_seq: u64,
    ready_roles: BTreeSet<u32>,
    /// Roles left to processes the user starts or another host runs (a late one is a hint).
    external: Vec<Role>,
    /// What the external loops the launcher starts are called when they fail.
    names: Vec<(Role, String)>,
    /// The output of the external loops the launcher started.
    logs: Vec<crate::external_log::ExternalLog>,
    /// The plant's states, read only when a process fails: how far the run got.
    states: Sub<PlantState>,
    flown_ns: u64,
    // The ports' node: it must outlive them.
    _bus: Bus,
}

impl LauncherBus {
    fn open(run_id: &str, external: Vec<Role>) -> Result<Self> {
        let bus = Bus::new(run_id, Role::Launcher)?;
        Ok(Self {
            control: bus.create_control(&topic::CONTROL)?,
            ready: bus.subscriber(&topic::READY, 64)?,
            events: bus.publisher(&topic::EVENTS)?,
            event_seq: 0,
            ready_roles: BTreeSet::new(),
            external,
            names: vec![],
            logs: vec![],
            states: bus.subscriber(&topic::PLANT_STATE, 1)?,
            flown_ns: 0,
            _bus: bus,
        })
    }

    /// The sim time of the plant's newest state, s: how far the run got.
    fn flown_s(&mut self) -> f64 {
        let flown = &mut self.flown_ns;
        let _ = self.states.drain(|st| *flown = (*flown).max(st.header.sim_time_ns));
        self.flown_ns as f64 * 1e-9
    }

    fn event(&mut self, kind: u32, level: u32, text: &str) {
        let h = Header { seq: self.event_seq, sim_time_ns: 0, mono_time_ns: monotonic_ns() };
        self.event_seq += 1;
        let _ = self.events.publish(&RunEvent::new(h, Role::Launcher, kind, level, text));
    }

    /// Waits until every one of `roles` said it is ready, within `startup`.
    fn wait_ready(&mut self, roles: &[Role], sup: &mut Supervisor, startup: Duration) -> Result<()> {
        let until = Instant::now() + startup;
        while roles.iter().any(|r| !self.ready_roles.contains(&(*r as u32))) {
            self.ready.wait(Duration::from_millis(20));
            self.ready.drain(|m| {
                self.ready_roles.insert(m.role);
            })?;
            if let Some((role, status)) = sup.poll().into_iter().next() {
                let name =
                    self.names.iter().find(|(r, _)| *r == role).map_or(role.name().to_string(), |(_, n)| n.clone());
                bail!("{name} exited before the run started: {}", describe(status));
            }
            if signal::stop_requested() {
                bail!("interrupted while starting");
            }
            if Instant::now() > until {
                let missing: Vec<&str> =
                    roles.iter().filter(|r| !self.ready_roles.contains(&(**r as u32))).map(|r| r.name()).collect();
                bail!(
                    "{} did not get ready within {} s{}",
                    missing.join(", "),
                    startup.as_secs(),
                    if self.external.is_empty() {
                        ""
                    } else {
                        " (an external process must join the run: docs/contract.md)"
                    }
                );
            }
        }
        Ok(())
    }
}

/// `[rig] cpu_dma_latency_us`: holds the PM QoS request, or warns that it cannot.
fn hold_cpu_dma_latency(s: &Scenario, bus: &mut LauncherBus) -> Option<std::fs::File> {
    let us = s.rig.cpu_dma_latency_us?;
    match rig_runtime::rt::hold_cpu_dma_latency(us) {
        Ok(f) => {
            bus.event(event_kind::REALTIME_SETTINGS, 1, &format!("holding /dev/cpu_dma_latency at {us} µs"));
            Some(f)
        }
        Err(e) => {
            let w = format!(
                "cannot hold /dev/cpu_dma_latency at {us} us ({e}); deep idle states stay allowed (needs root)"
            );
            eprintln!("rig: warning: {w}");
            bus.event(event_kind::WARNING, 2, &w);
            None
        }
    }
}

/// Starts the recorder, then the loops this run owns (and the bridge), and waits until they,
/// and the external or remote ones, are ready.
fn start_processes(
    req: &RunRequest,
    folder: &RunFolder,
    run_id: &str,
    sup: &mut Supervisor,
    bus: &mut LauncherBus,
    startup: Duration,
) -> Result<()> {
    let (scenario_path, external) = (&folder.scenario_path, &folder.external);
    // Recorder first: it must be subscribed to every topic before the plant's first sample.
    sup.spawn(Role::Recorder, command_for(req, Role::Recorder, scenario_path, run_id)?)
        .context("cannot start the recorder")?;
    bus.wait_ready(&[Role::Recorder], sup, startup)?;
    let mut ours: Vec<Role> = graph(req).start_order().into_iter().filter(|r| !external.contains(r)).collect();
    for &role in &ours {
        sup.spawn(role, command_for(req, role, scenario_path, run_id)?)
            .with_context(|| format!("cannot start {}", role.name()))?;
    }
    if let Some(role) = req.remote {
        sup.spawn(Role::Bridge, command_for(req, Role::Bridge, scenario_path, run_id)?)
            .context("cannot start the bridge")?;
        ours.push(Role::Bridge);
        bus.wait_ready(&ours, sup, startup)?;
        let r = folder.scenario.remote.clone().unwrap_or_default();
        // Printed whether verbose or not: the user has to act on it.
        eprintln!(
            "rig: waiting up to {} s for the remote {}: on that host run\n  rig join --run-id {run_id} --connect {}{}",
            r.join_timeout_s,
            role.name(),
            r.listen,
            if r.peers_file.is_some() { " --user <name> --password-file <file>" } else { "" }
        );
        bus.event(
            event_kind::STARTED,
            1,
            &format!("{} is remote: waiting for it to join at {}", role.name(), r.listen),
        );
        return bus.wait_ready(&[role], sup, Duration::from_secs(r.join_timeout_s));
    }
    bus.wait_ready(&ours, sup, startup)?;
    let Some(ext) = &folder.scenario.external else { return Ok(()) };
    for (r, l) in ext.loops() {
        let role = external_role(r);
        if l.command.is_empty() {
            // Printed whether verbose or not: the user has to act on it.
            eprintln!(
                "rig: waiting up to {} s for the external {} process: start it with --run-id {run_id} --scenario {}",
                ext.timeout_s,
                role.name(),
                scenario_path.display()
            );
            bus.event(event_kind::STARTED, 1, &format!("{} is external: waiting for it to join", role.name()));
        } else {
            let what = spawn_external(req, folder, run_id, sup, bus, r, &l.command)?;
            if req.verbose {
                eprintln!("rig: {what}");
            }
            bus.event(event_kind::STARTED, 1, &what);
        }
    }
    bus.wait_ready(external, sup, Duration::from_secs_f64(ext.timeout_s))
}

/// The rig's role of an external loop.
fn external_role(r: ExternalRole) -> Role {
    match r {
        ExternalRole::Attitude => Role::Attitude,
        ExternalRole::Position => Role::Position,
    }
}

fn loop_faults(s: &Scenario, r: ExternalRole) -> &rig_contract::scenario::noise::LoopFaults {
    match r {
        ExternalRole::Attitude => &s.noise.attitude,
        ExternalRole::Position => &s.noise.position,
    }
}

/// Where an external loop's output goes: `RUN_DIR/external-<loop>.log`.
pub fn external_log(out_dir: &Path, r: ExternalRole) -> PathBuf {
    out_dir.join(format!("external-{}.log", r.key()))
}

/// Starts the `[external] <loop> command` as the loop's process (argv, no shell): the run's id and
/// scenario appended and in its environment, the loop's core and priority applied from its first
/// instruction, its output kept in the run folder, supervised like the rig's own. Returns what it
/// says of it (pid, placement as the kernel has it).
fn spawn_external(
    req: &RunRequest,
    folder: &RunFolder,
    run_id: &str,
    sup: &mut Supervisor,
    bus: &mut LauncherBus,
    r: ExternalRole,
    command: &[String],
) -> Result<String> {
    let role = external_role(r);
    let log_path = external_log(&req.out_dir, r);
    let (log, output) = crate::external_log::ExternalLog::start(&log_path, &format!("the external {} loop", r.key()))
        .with_context(|| format!("cannot create {}", log_path.display()))?;
    bus.logs.push(log);
    let mut cmd = Command::new(&command[0]);
    cmd.args(&command[1..])
        .arg("--run-id")
        .arg(run_id)
        .arg("--scenario")
        .arg(&folder.scenario_path)
        .env("RIG_RUN_ID", run_id)
        .env("RIG_SCENARIO", &folder.scenario_path)
        .stdin(std::process::Stdio::null())
        .stdout(output.try_clone().with_context(|| format!("cannot write {}", log_path.display()))?)
        .stderr(output);
    let placement = rig_runtime::placement::resolve(&folder.scenario, role, rig_runtime::placement::cores());
    rig_runtime::rt::apply_to_child(&mut cmd, &placement.rt);
    let pid = sup.spawn(role, cmd).with_context(|| {
        format!(
            "cannot start the external {} loop's command `{}` ([external.{}] command, or --external-cmd)",
            r.key(),
            command[0],
            r.key()
        )
    })?;
    let granted = rig_runtime::rt::in_effect_of(pid);
    if let Some(p) = placement.rt.fifo_priority
        && granted.policy != "SCHED_FIFO"
    {
        eprintln!(
            "rig: warning: the external {} loop runs under {} (SCHED_FIFO {p} needs root or CAP_SYS_NICE)",
            r.key(),
            granted.policy
        );
    }
    Ok(format!(
        "started the external {} loop `{}` (pid {pid}; {} priority {} on {}; output in {})",
        r.key(),
        command.join(" "),
        granted.policy,
        granted.priority,
        rig_runtime::rt::cores_text(&granted.cores),
        log_path.display()
    ))
}

/// What a role is called in what the run says of its exit: an external loop by its command.
fn who(s: &Scenario, role: Role, out_dir: &Path) -> String {
    let r = match role {
        Role::Attitude => ExternalRole::Attitude,
        Role::Position => ExternalRole::Position,
        _ => return role.name().to_string(),
    };
    match s.external.as_ref().and_then(|e| e.get(r)) {
        Some(l) if !l.command.is_empty() => format!(
            "the external {} loop (`{}`, output in {})",
            r.key(),
            l.command.join(" "),
            external_log(out_dir, r).display()
        ),
        _ => role.name().to_string(),
    }
}

/// CPU noise once the rig is ready: its burners placed (what they said logged), not yet burning.
fn start_noise(
    req: &RunRequest,
    noise: &CpuNoise,
    scenario_path: &Path,
    bus: &mut LauncherBus,
    startup: Duration,
) -> Result<Option<NoiseProcess>> {
    if !noise.on {
        return Ok(None);
    }
    for w in &noise.warnings {
        bus.event(event_kind::WARNING, 2, w);
    }
    let mut p = NoiseProcess::spawn(noise_command(req, scenario_path)?)
        .with_context(|| format!("cannot start {}", noise::NAME))?;
    for line in &p.wait_ready(startup)? {
        let (level, text) = noise::classify(line);
        if level >= 2 {
            eprintln!("rig: warning: {text}");
        } else if req.verbose {
            eprintln!("rig: {text}");
        }
        bus.event(if level >= 2 { event_kind::WARNING } else { event_kind::STARTED }, level, text);
    }
    Ok(Some(p))
}

/// One time origin for every loop, a little ahead so each is waiting when it comes: the noise
/// burns from it, and the START carries it.
fn start_run(
    s: &Scenario,
    run_id: &str,
    bus: &mut LauncherBus,
    mut noise_proc: Option<NoiseProcess>,
) -> Result<Option<NoiseProcess>> {
    let t0_mono_ns = monotonic_ns() + 50_000_000;
    let t0_utc_ns = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64) + 50_000_000;
    if let Some(p) = &mut noise_proc {
        p.start(t0_mono_ns)?;
    }
    bus.control.publish(&RunControl {
        command: control::START,
        layout_version: LAYOUT_VERSION,
        t0_mono_ns,
        t0_utc_ns,
        ..Default::default()
    })?;
    bus.event(event_kind::STARTED, 1, &format!("run {run_id} started, {} mode", s.rig.mode.name()));
    Ok(noise_proc)
}

/// Supervises until the plant ends the run, a process fails, or the user interrupts; the wall
/// time of the flight when the plant ended it.
fn supervise(
    s: &Scenario,
    out_dir: &Path,
    sup: &mut Supervisor,
    mut noise_proc: Option<&mut NoiseProcess>,
    bus: &mut LauncherBus,
    report: &mut RunReport,
) -> Option<f64> {
    let grace = Duration::from_millis(s.rig.watchdog_ms + 500);
    let budget = match s.rig.mode {
        RunMode::Realtime => Duration::from_secs_f64(s.duration_s + 30.0),
        RunMode::Lockstep => Duration::from_secs_f64(s.duration_s * 20.0 + 120.0),
    };
    let begin = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(10));
        if signal::stop_requested() {
            report.interrupted = true;
            eprintln!("rig: interrupted: stopping every process");
            return None;
        }
        let mut plant_done = false;
        for (role, status) in sup.poll() {
            if role == Role::Plant && status.success() {
                plant_done = true;
            } else {
                let what = ended(&who(s, role, out_dir), status, bus.flown_s(), s.duration_s);
                eprintln!("rig: {what}");
                bus.event(event_kind::PROCESS_EXIT, 3, &what);
                report.failures.push(what);
            }
        }
        if let Some(status) = noise_proc.as_deref_mut().and_then(NoiseProcess::poll) {
            let what = format!("{} exited: {}", noise::NAME, describe(status));
            eprintln!("rig: {what}");
            bus.event(event_kind::PROCESS_EXIT, 3, &what);
            report.failures.push(what);
        }
        if !report.failures.is_empty() {
            // Let the plant's watchdog and failsafe act, and be recorded, before stopping.
            let until = Instant::now() + grace;
            while Instant::now() < until && sup.running(Role::Plant) {
                std::thread::sleep(Duration::from_millis(10));
            }
            return None;
        }
        if plant_done {
            return Some(begin.elapsed().as_secs_f64() - 0.05);
        }
        if begin.elapsed() > budget {
            report.failures.push(format!("the run did not end within {} s", budget.as_secs()));
            return None;
        }
    }
}

/// How a process that ended during the flight ended, in words. A signal is named with how far
/// the run got: a rig process a SIGTERM or SIGINT cut short exits with 128 + its number
/// (`common::ended_by_signal`), one killed outright has the signal in its status.
fn ended(who: &str, status: std::process::ExitStatus, flown_s: f64, duration_s: f64) -> String {
    use std::os::unix::process::ExitStatusExt as _;
    let at = format!("at {flown_s:.2} s of {duration_s:.2} s: the run was cut short");
    match (status.code(), status.signal()) {
        (Some(c), _) if c == 128 + libc::SIGTERM || c == 128 + libc::SIGINT => {
            format!("{who} ended by {} {at}", crate::common::signal_name(c - 128))
        }
        (None, Some(_)) => format!("{who} exited: {} {at}", describe(status)),
        _ => format!("{who} exited: {}", describe(status)),
    }
}

/// Stops the noise first (so the loops stop and the recorder drains without it), then the
/// producers, then waits for the recorder to drain and finish.
fn stop_processes(
    req: &RunRequest,
    sup: &mut Supervisor,
    noise_proc: Option<&mut NoiseProcess>,
    bus: &mut LauncherBus,
    report: &mut RunReport,
) {
    if let Some(p) = noise_proc {
        let (status, said) = p.stop(Duration::from_secs(2));
        for line in &said {
            if req.verbose {
                eprintln!("rig: {line}");
            }
            bus.event(event_kind::STOPPING, 1, line);
        }
        if let Some(st) = status
            && !st.success()
            && !report.failures.iter().any(|f| f.starts_with(noise::NAME))
        {
            report.failures.push(format!("{} did not stop cleanly: {}", noise::NAME, describe(st)));
        }
    }
    let stop = RunControl { command: control::STOP, layout_version: LAYOUT_VERSION, ..Default::default() };
    let _ = bus.control.publish(&stop);
    // Producers first, innermost loop first; the recorder ends last, on FINISH_LOG below.
    for role in graph(req).stop_order().into_iter().filter(|r| *r != Role::Recorder) {
        if let Some(st) = sup.stop(role, Duration::from_secs(2))
            && !st.success()
            && !report.failures.iter().any(|f| f.starts_with(role.name()))
            && !report.interrupted
        {
            // Stopped by us with SIGTERM after the run: not a failure.
            if st.code().is_some() {
                report.failures.push(format!("{} exited: {}", role.name(), describe(st)));
            }
        }
    }
    // While the recorder still logs (it ends on FINISH_LOG, below): what the loops left running,
    // and what their output lost, into the log's events and the summary.
    let strays = sup.end_strays();
    let mut leftovers = rig_metrics::Leftovers { processes_ended: strays as u64, output_dropped: vec![] };
    if strays > 0 {
        let what = format!(
            "ended {strays} process{} the run's processes left running (started in a session of their own)",
            if strays == 1 { "" } else { "es" }
        );
        eprintln!("rig: {what}");
        bus.event(event_kind::STOPPING, 2, &what);
    }
    for log in std::mem::take(&mut bus.logs) {
        let finished = log.finish(Duration::from_secs(2));
        for note in finished.notes {
            eprintln!("rig: warning: {note}");
            bus.event(event_kind::WARNING, 2, &note);
        }
        if let Some(e) = finished.error {
            eprintln!("rig: {e}");
            bus.event(event_kind::PROCESS_EXIT, 3, &e);
            report.failures.push(e);
        }
        leftovers.output_dropped.extend(finished.dropped);
    }
    if leftovers != rig_metrics::Leftovers::default() {
        report.leftovers = Some(leftovers);
    }
    let finish = RunControl { command: control::FINISH_LOG, layout_version: LAYOUT_VERSION, ..Default::default() };
    let _ = bus.control.publish(&finish);
    let rec = sup.wait_for(Role::Recorder, Duration::from_secs(10)).or_else(|| {
        eprintln!("rig: the recorder had not exited 10 s after the run ended (its log, summary or plots unfinished): stopping it");
        sup.stop(Role::Recorder, Duration::from_secs(2))
    });
    if let Some(st) = rec
        && !st.success()
    {
        report.failures.push(format!("recorder exited: {}", describe(st)));
    }
}

/// Reads the recorder's summary into the report, with the bridge's view of the link and the
/// flight's wall time written into it, and copies it to `--json`.
fn finish_summary(req: &RunRequest, report: &mut RunReport, loop_s: Option<f64>) -> Result<()> {
    let summary_path = req.out_dir.join("summary.json");
    if let Ok(text) = std::fs::read_to_string(&summary_path) {
        report.summary = rig_metrics::Summary::from_json(&text);
        if let Some(summary) = &mut report.summary {
            let mut changed = false;
            // The bridge's view of the link.
            if let Ok(link) = std::fs::read_to_string(req.out_dir.join("link.json")) {
                summary.remote = serde_json::from_str(&link).ok();
                changed = true;
            }
            // What the run's processes left behind, found after the recorder wrote its summary.
            if report.leftovers.is_some() {
                summary.leftovers = report.leftovers.clone();
                changed = true;
            }
            // The wall time of the flight itself (start to the plant's end), not the process startup.
            if let Some(wall) = loop_s {
                summary.wall =
                    Some(rig_metrics::Wall { elapsed_s: wall, real_time_factor: summary.duration_s / wall.max(1e-9) });
                changed = true;
            }
            if changed {
                let text = serde_json::to_string_pretty(summary)? + "\n";
                rig_contract::files::replace_file(&summary_path, text.as_bytes())?;
            }
        }
    }
    if let (Some(json), Ok(text)) = (&req.json, std::fs::read_to_string(&summary_path)) {
        rig_contract::files::replace_file(json, text.as_bytes())
            .with_context(|| format!("cannot write {}", json.display()))?;
    }
    Ok(())
}
