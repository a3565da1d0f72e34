//! The remote host's end (`rig join`): asks for the run, writes its scenario, echoes the heartbeat
//! and starts and supervises the role on this host.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use rig_bridge::{Hello, Ping, wire};
use rig_contract::msg::{ClockOffset, Header, LAYOUT_VERSION, Role};
use rig_contract::scenario::{Scenario, Trigger};
use rig_contract::topic;
use rig_runtime::bus::SharedPub;
use rig_runtime::clock::monotonic_ns;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

use super::{JoinArgs, Shared, Side, forward::forward, join_auth, open_session, pin, role_of, seat};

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
