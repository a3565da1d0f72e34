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

use rig_contract::msg::*;
use rig_contract::scenario::{RunMode, Scenario};
use rig_contract::topic;

mod ports;
use ports::*;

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
    on_signals();
    let s = Scenario::load(std::path::Path::new(&file)).map_err(|e| e.to_string())?;
    let t = s.timing();
    let lockstep = s.rig.mode == RunMode::Lockstep;

    let node = node(&format!("external-attitude-{run}"))?;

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
    let Some(start) = join(&ready, &control, Role::Attitude, &run)? else { return Ok(()) };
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
