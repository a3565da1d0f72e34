//! The recorder process: subscribes to every topic before the plant's first sample, writes one
//! MCAP file per run, computes the run's summary, and counts every message lost. Nothing on the
//! control path waits for it in realtime; in lockstep it acknowledges each step.

use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use rig_contract::msg::*;
use rig_contract::scenario::RunMode;
use rig_contract::sink::MessageSink;
use rig_contract::topic;
use rig_metrics::timing::TimingBuilder;
use rig_metrics::{RunEnd, SummaryBuilder};
use rig_recorder::{McapSink, TimeBase};
use rig_runtime::bus::{MAX_BUFFER, Pub, Sub};
use rig_runtime::clock::monotonic_ns;
use rig_sim::schedule::{FaultSchedule, LoopId, Schedule};

use crate::common::{Ctx, ProcessArgs};

/// Recorder arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct RecorderArgs {
    #[command(flatten)]
    pub process: ProcessArgs,
    /// The run folder: `run.mcap` and `summary.json` go there.
    #[arg(long)]
    pub out: PathBuf,
    /// Serve the live view (Foxglove WebSocket) on this address during the run.
    #[arg(long, value_name = "ADDR")]
    pub live: Option<SocketAddr>,
}

struct Subs {
    states: Sub<PlantState>,
    actuations: Sub<Actuation>,
    commands: Sub<RotorCommand>,
    att_internals: Sub<AttitudeInternals>,
    setpoints: Sub<AttitudeSetpoint>,
    pos_internals: Sub<PositionInternals>,
    references: Sub<Reference>,
    timing: Vec<Sub<LoopTiming>>,
    stats: Vec<Sub<MachineStats>>,
    events: Sub<RunEvent>,
    estimates: Sub<PlantState>,
    imu: Sub<ImuSample>,
    fixes: Sub<PositionFix>,
}

/// Everything the recorder feeds.
struct Sinks {
    mcap: McapSink<BufWriter<Box<dyn std::io::Write>>>,
    logging: bool,
    summary: SummaryBuilder,
    timing: TimingBuilder,
    last_state: Option<PlantState>,
    divergence: Option<String>,
    event_gaps: HashMap<u32, rig_metrics::timing::GapCounter>,
    // Lockstep bookkeeping: source-state sequences whose outputs have arrived.
    /// Lockstep: commands and setpoints taken (their seqs count from 0, one per release).
    commands_through: u64,
    setpoints_through: u64,
    /// Lockstep: the states not yet acknowledged, oldest first (acknowledged ones are dropped, and
    /// a realtime run keeps none: nothing acknowledges there).
    unacked: std::collections::VecDeque<PlantState>,
    lockstep: bool,
    rejected: std::collections::BTreeMap<String, u64>,
}

impl Sinks {
    /// A message with a non-finite value: never logged or summarised; counted and reported.
    fn rejected(&mut self, topic: &str) {
        let n = self.rejected.entry(topic.to_string()).or_insert(0);
        *n += 1;
        if n.is_power_of_two() {
            let text = format!("rejected {n} non-finite message(s) on {topic} (not logged)");
            eprintln!("rig recorder: {text}");
            let _ = self.mcap.log(3, &text);
        }
    }

    fn seq(&mut self, topic: &str, seq: u64) {
        let lost = self.timing.sequence(topic, seq);
        if lost > 0 {
            let text = format!("{lost} message(s) lost on {topic} before #{seq}");
            eprintln!("rig recorder: {text}");
            let _ = self.mcap.log(3, &text);
        }
    }
}

/// Drains every subscriber, in an order that keeps causes before effects.
fn drain(subs: &Subs, s: &mut Sinks) -> Result<usize> {
    let mut n = 0;
    s.mcap.set_receive_time(monotonic_ns());
    n += subs.references.drain(|m| {
        if !m.all_finite() {
            s.rejected(topic::REFERENCE);
            return;
        }
        s.seq(topic::REFERENCE, m.header.seq);
        if s.logging {
            s.mcap.reference(&m);
        }
        s.summary.reference(&m);
    })?;
    n += subs.pos_internals.drain(|m| {
        if !m.all_finite() {
            s.rejected(topic::POSITION_INTERNALS);
            return;
        }
        s.seq(topic::POSITION_INTERNALS, m.header.seq);
        if s.logging {
            s.mcap.position_internals(&m);
        }
        s.summary.position_internals(&m);
    })?;
    n += subs.setpoints.drain(|m| {
        if !m.all_finite() {
            s.rejected(topic::ATTITUDE_SETPOINT);
            return;
        }
        s.seq(topic::ATTITUDE_SETPOINT, m.header.seq);
        if s.logging {
            s.mcap.attitude_setpoint(&m);
        }
        s.setpoints_through = s.setpoints_through.max(m.header.seq + 1);
    })?;
    n += subs.states.drain(|m| {
        if !m.all_finite() {
            s.rejected(topic::PLANT_STATE);
            return;
        }
        s.seq(topic::PLANT_STATE, m.header.seq);
        if s.logging {
            s.mcap.plant_state(&m);
        }
        s.summary.plant_state(&m);
        s.last_state = Some(m);
        if s.lockstep {
            s.unacked.push_back(m);
        }
    })?;
    n += subs.estimates.drain(|m| {
        if !m.all_finite() {
            s.rejected(topic::ESTIMATED_STATE);
            return;
        }
        s.seq(topic::ESTIMATED_STATE, m.header.seq);
        if s.logging {
            s.mcap.estimated_state(&m);
        }
        s.summary.estimated_state(&m);
    })?;
    n += subs.imu.drain(|m| {
        if !m.all_finite() {
            s.rejected(topic::IMU);
            return;
        }
        s.seq(topic::IMU, m.header.seq);
        if s.logging {
            s.mcap.imu_sample(&m);
        }
        s.summary.imu_sample(&m);
    })?;
    n += subs.fixes.drain(|m| {
        if !m.all_finite() {
            s.rejected(topic::POSITION_FIX);
            return;
        }
        s.seq(topic::POSITION_FIX, m.header.seq);
        if s.logging {
            s.mcap.position_fix(&m);
        }
        s.summary.position_fix(&m);
    })?;
    n += subs.att_internals.drain(|m| {
        if !m.all_finite() {
            s.rejected(topic::ATTITUDE_INTERNALS);
            return;
        }
        s.seq(topic::ATTITUDE_INTERNALS, m.header.seq);
        if s.logging {
            s.mcap.attitude_internals(&m);
        }
        s.summary.attitude_internals(&m);
    })?;
    n += subs.commands.drain(|m| {
        if !m.all_finite() {
            s.rejected(topic::ROTOR_COMMAND);
            return;
        }
        s.seq(topic::ROTOR_COMMAND, m.header.seq);
        if s.logging {
            s.mcap.rotor_command(&m);
        }
        s.summary.rotor_command(&m);
        s.commands_through = s.commands_through.max(m.header.seq + 1);
    })?;
    n += subs.actuations.drain(|m| {
        s.seq(topic::PLANT_ACTUATION, m.header.seq);
        if s.logging {
            s.mcap.actuation(&m);
        }
        s.summary.actuation(&m);
        s.timing.actuation(&m);
    })?;
    for t in &subs.timing {
        n += t.drain(|m| {
            let topic = Role::from_u32(m.role).map_or_else(|| "timing/?".into(), topic::timing);
            s.seq(&topic, m.header.seq);
            if s.logging {
                s.mcap.loop_timing(&m);
            }
            s.timing.loop_timing(&m);
        })?;
    }
    for t in &subs.stats {
        n += t.drain(|m| {
            let topic = Role::from_u32(m.role).map_or_else(|| "stats/?".into(), topic::stats);
            s.seq(&topic, m.header.seq);
            if s.logging {
                s.mcap.machine_stats(&m);
            }
            s.timing.machine_stats(&m);
        })?;
    }
    n += subs.events.drain(|m| {
        let lost = s.event_gaps.entry(m.role).or_default().see(m.header.seq);
        if lost > 0 {
            eprintln!("rig recorder: {lost} event(s) lost");
        }
        if s.logging {
            s.mcap.run_event(&m);
        }
        s.timing.run_event(&m);
        if m.kind == event_kind::DIVERGED {
            s.divergence = Some(m.text().to_string());
        }
        if m.level >= 2 {
            let role = Role::from_u32(m.role).map_or("?", Role::name);
            eprintln!("rig {role}: {}", m.text());
        }
    })?;
    if let Some(e) = s.mcap.take_error() {
        return Err(e).context("the recorder cannot write its log");
    }
    Ok(n)
}

/// What the oldest unacknowledged lockstep step waits for.
#[derive(Clone, Copy)]
enum Missing {
    State,
    Command,
    Setpoint,
}

/// Runs the recorder to the end of the run.
pub fn main(args: RecorderArgs) -> Result<()> {
    let mut ctx = Ctx::join(Role::Recorder, &args.process)?;
    let path = args.out.join("run.mcap");
    // Before saying Ready: a taken address stops the run before it starts. Its threads go on
    // the recorder's core now, before this thread is placed there.
    let live = match args.live {
        Some(addr) => {
            let view = crate::live_view::LiveView::start(addr, ctx.placement.rt.core)?;
            eprintln!("rig recorder: live view: {} (Foxglove: Open connection -> Foxglove WebSocket)", view.url());
            Some(view)
        }
        None => None,
    };
    // `[rig] log = false`: every message is still taken and summarised; nothing is encoded,
    // unless the live view needs it (then it is encoded for the view, and no file is written).
    let logging = ctx.scenario.rig.log;
    let file: Box<dyn std::io::Write> = if logging {
        Box::new(File::create(&path).with_context(|| format!("cannot create the log {}", path.display()))?)
    } else {
        Box::new(std::io::sink())
    };
    let roles = [Role::Plant, Role::Attitude, Role::Position, Role::Recorder];
    let subs = Subs {
        states: ctx.bus.subscriber(topic::PLANT_STATE, MAX_BUFFER)?,
        actuations: ctx.bus.subscriber(topic::PLANT_ACTUATION, MAX_BUFFER)?,
        commands: ctx.bus.subscriber(topic::ROTOR_COMMAND, MAX_BUFFER)?,
        att_internals: ctx.bus.subscriber(topic::ATTITUDE_INTERNALS, MAX_BUFFER)?,
        setpoints: ctx.bus.subscriber(topic::ATTITUDE_SETPOINT, MAX_BUFFER)?,
        pos_internals: ctx.bus.subscriber(topic::POSITION_INTERNALS, MAX_BUFFER)?,
        references: ctx.bus.subscriber(topic::REFERENCE, MAX_BUFFER)?,
        timing: roles.iter().map(|r| ctx.bus.subscriber(&topic::timing(*r), MAX_BUFFER)).collect::<Result<_, _>>()?,
        stats: roles.iter().map(|r| ctx.bus.subscriber(&topic::stats(*r), MAX_BUFFER)).collect::<Result<_, _>>()?,
        events: ctx.bus.subscriber(topic::EVENTS, MAX_BUFFER)?,
        estimates: ctx.bus.subscriber(topic::ESTIMATED_STATE, MAX_BUFFER)?,
        imu: ctx.bus.subscriber(topic::IMU, MAX_BUFFER)?,
        fixes: ctx.bus.subscriber(topic::POSITION_FIX, MAX_BUFFER)?,
    };
    let acks: Pub<StepAck> = ctx.bus.publisher(topic::STEP_ACK)?;
    let start = ctx.ready_and_wait_start()?;
    ctx.report_machine_stats();
    let s = ctx.scenario.clone();
    let t = s.timing();
    let lockstep = s.rig.mode == RunMode::Lockstep;
    let time = if lockstep {
        TimeBase::Sim { start_utc_ns: start.t0_utc_ns }
    } else {
        TimeBase::Monotonic { t0_mono_ns: start.t0_mono_ns, t0_utc_ns: start.t0_utc_ns }
    };
    let mut mcap = McapSink::new(BufWriter::new(file), time)?;
    if let Some(view) = &live {
        mcap = mcap.with_live(view.tap());
    }
    let mut sinks = Sinks {
        mcap,
        logging: logging || live.is_some(),
        summary: SummaryBuilder::new(&s),
        timing: TimingBuilder::default(),
        last_state: None,
        divergence: None,
        event_gaps: HashMap::new(),
        commands_through: 0,
        setpoints_through: 0,
        unacked: std::collections::VecDeque::new(),
        lockstep,
        rejected: Default::default(),
    };
    let meta = crate::report::run_metadata(&s, if lockstep { "lockstep" } else { "realtime" }, ctx.bus.run_id());
    sinks.mcap.metadata(crate::report::RUN_METADATA, meta)?;
    sinks.mcap.metadata(crate::report::NOISE_METADATA, crate::report::noise_metadata(&s))?;
    sinks.timing.set_period(Role::Plant, t.plant_period_ns);
    sinks.timing.set_period(Role::Attitude, t.attitude_period_ns);
    if let Some(p) = t.position_period_ns {
        sinks.timing.set_period(Role::Position, p);
    }
    let mut schedule = FaultSchedule::new(&s);
    let publish_every = t.plant_period_ns / t.step_ns;
    let (mut want_commands, mut want_setpoints) = (0, 0);
    let mut window_of = None;
    let mut releases = Vec::new();
    let mut acked = 0usize;
    let mut last_flush = monotonic_ns();
    let mut missing = Missing::State;
    loop {
        let stop = ctx.should_stop();
        if lockstep {
            // Sleep on what the oldest unacknowledged step still lacks.
            match missing {
                Missing::State => subs.states.wait(Duration::from_millis(20)),
                Missing::Command => subs.commands.wait(Duration::from_millis(20)),
                Missing::Setpoint => subs.setpoints.wait(Duration::from_millis(20)),
            };
        } else {
            std::thread::sleep(Duration::from_millis(5));
        }
        drain(&subs, &mut sinks)?;
        missing = Missing::State;
        if lockstep {
            // Acknowledge, in order, every state whose outputs have all arrived.
            while let Some(&st) = sinks.unacked.front() {
                // The releases of this state's plant period, counted once per state.
                if window_of != Some(st.step) {
                    window_of = Some(st.step);
                    releases.clear();
                    for j in st.step..st.step + publish_every {
                        schedule.releases(j, &mut releases);
                    }
                    want_commands += releases.iter().filter(|r| r.loop_id == LoopId::Attitude).count() as u64;
                    want_setpoints += releases.iter().filter(|r| r.loop_id == LoopId::Position).count() as u64;
                }
                let last = st.header.sim_time_ns >= t.duration_ns;
                let have_cmd = sinks.commands_through >= want_commands;
                let have_sp = sinks.setpoints_through >= want_setpoints;
                if !(last || have_cmd && have_sp) {
                    missing = if have_sp { Missing::Command } else { Missing::Setpoint };
                    break;
                }
                acks.publish(&StepAck {
                    header: Header { seq: acked as u64, sim_time_ns: st.header.sim_time_ns, mono_time_ns: 0 },
                    state_seq: st.header.seq,
                })?;
                sinks.unacked.pop_front();
                acked += 1;
            }
        }
        let now = monotonic_ns();
        ctx.note_sim_time(sinks.last_state.map_or(0, |st| st.header.sim_time_ns));
        if now > last_flush + 1_000_000_000 {
            sinks.mcap.flush()?;
            last_flush = now;
        }
        if stop {
            // Producers were stopped first: take what is left, then finish.
            std::thread::sleep(Duration::from_millis(20));
            drain(&subs, &mut sinks)?;
            break;
        }
    }
    let end_ns = sinks.last_state.map_or(0, |st| st.header.sim_time_ns);
    let end = RunEnd {
        end_ns,
        steps: end_ns / t.step_ns,
        divergence: sinks.divergence.clone().map(|r| (end_ns, r)),
        rejected_commands: 0,
    };
    let mut summary = sinks.summary.finish(&end);
    summary.mode = if lockstep { "lockstep" } else { "realtime" }.to_string();
    let mut timing = sinks.timing.finish();
    timing.messages_rejected = sinks.rejected.clone();
    timing.live = live.map(crate::live_view::LiveView::finish);
    summary.timing = Some(timing);
    let json = serde_json::to_string_pretty(&summary)? + "\n";
    std::fs::write(args.out.join("summary.json"), json).context("cannot write summary.json")?;
    sinks.mcap.metadata(crate::report::END_METADATA, crate::report::end_metadata(&end))?;
    let settings =
        summary.timing.as_ref().map(|t| t.realtime_settings.clone().into_iter().collect()).unwrap_or_default();
    sinks.mcap.metadata("rig.realtime", settings)?;
    let written = sinks.mcap.finish()?;
    if logging {
        eprintln!("rig recorder: {written} messages in {}", path.display());
    }
    Ok(())
}

/// `main` of the standalone `rig-recorder` binary (it takes `--live` too).
pub fn standalone_main() -> std::process::ExitCode {
    #[derive(clap::Parser)]
    struct Args {
        #[command(flatten)]
        recorder: RecorderArgs,
    }
    match main(<Args as clap::Parser>::parse().recorder) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("rig-recorder: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}
