//! A position loop that is not the rig's, for lockstep runs (`rig run --mode lockstep --external
//! position --external-cmd external-position`): it follows the releases the plant tells it
//! (docs/contract.md section 7) and flies the scenario's position law through the rig's own
//! position node as a stand-in for your code, so its setpoints, and the flight, are the built-in
//! loop's bit for bit. Realtime position loops follow section 6 as the attitude example does.

use std::collections::VecDeque;
use std::time::Duration;

use rig_contract::msg::*;
use rig_contract::scenario::{RunMode, Scenario};
use rig_contract::topic;

#[path = "../ports.rs"]
#[allow(dead_code)] // shared with the attitude example, which uses all of it
mod ports;
use ports::*;

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("external-position: {e}");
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
            .ok_or(format!("usage: external-position --run-id ID --scenario FILE (missing {flag})"))
    };
    let (run, file) = (arg("--run-id")?, arg("--scenario")?);
    on_signals();
    let s = Scenario::load(std::path::Path::new(&file)).map_err(|e| e.to_string())?;
    if s.rig.mode != RunMode::Lockstep {
        return Err("this example flies lockstep runs only (a realtime loop follows contract section 6)".into());
    }
    let mut law = rig_sim::nodes::PositionNode::new(&s).ok_or("the scenario has no position loop")?;
    let node = node(&format!("external-position-{run}"))?;
    let states = In::<PlantState>::with_buffer(&channel(&node, &run, topic::loop_state(&s))?, 1024)?;
    let releases = In::<LoopRelease>::with_buffer(&channel(&node, &run, topic::POSITION_RELEASE)?, 1024)?;
    let setpoints = Out::<AttitudeSetpoint>::new(&channel(&node, &run, topic::ATTITUDE_SETPOINT)?)?;
    let internals = Out::<PositionInternals>::new(&channel(&node, &run, topic::POSITION_INTERNALS)?)?;
    let references = Out::<Reference>::new(&channel(&node, &run, topic::REFERENCE)?)?;
    let control = In::<RunControl>::new(&channel(&node, &run, topic::CONTROL)?)?;
    let ready = Out::<Ready>::new(&channel(&node, &run, topic::READY)?)?;
    if join(&ready, &control, Role::Position, &run)?.is_none() {
        return Ok(());
    }
    eprintln!("external-position: joined run {run}");
    let stopped =
        || -> Result<bool> { Ok(signalled() || control.newest()?.is_some_and(|c| c.command == control::STOP)) };
    let (mut kept, mut told) = (VecDeque::new(), VecDeque::new());
    let mut answered = 0u64;
    loop {
        releases.drain_into(&mut told, 1024)?;
        let Some(r) = told.pop_front() else {
            if stopped()? {
                break;
            }
            releases.wait(Duration::from_millis(20));
            continue;
        };
        if r.flags & release_flags::END != 0 {
            while !stopped()? {
                std::thread::sleep(Duration::from_millis(10));
            }
            break;
        }
        let x = loop {
            states.drain_into(&mut kept, 1024)?;
            if let Some(x) = kept.iter().rev().find(|x| x.header.seq == r.state_seq) {
                break *x;
            }
            if stopped()? {
                return Ok(());
            }
            states.wait(Duration::from_millis(20));
        };
        let mut out = law.run(&x, now_ns());
        // The answer carries the sequence number the release asks for (section 7).
        out.setpoint.header.seq = r.answer_seq;
        out.internals.header.seq = r.answer_seq;
        out.reference.header.seq = r.answer_seq;
        references.send(out.reference)?;
        internals.send(out.internals)?;
        setpoints.send(out.setpoint)?;
        answered += 1;
    }
    eprintln!("external-position: stopped after {answered} answers");
    Ok(())
}
