//! The recorder process: subscribes to every topic before the plant's first sample, writes one
//! MCAP file per run, computes the run's summary, and counts every message lost. Nothing on the
//! control path waits for it in realtime; in lockstep it acknowledges the states it has taken
//! everything of, in bursts, and the plant runs at most a window of periods ahead.

use std::collections::HashMap;
use std::io::BufWriter;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use rig_contract::catalogue::{EveryMessage, Message, Sequence, Topic, TopicVisitor};
use rig_contract::msg::*;
use rig_contract::run_end::RunEnd;
use rig_contract::scenario::{RunMode, Scenario};
use rig_contract::sink::{MessageSink, Tee};
use rig_contract::topic;
use rig_metrics::SummaryBuilder;
use rig_metrics::timing::TimingBuilder;
use rig_recorder::{McapSink, TimeBase};
use rig_runtime::bus::{BusError, MAX_BUFFER, Pub, Sub};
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

/// One recorded topic's subscriber, typed by the catalogue.
struct Channel<T: Message> {
    topic: Topic<T>,
    name: String,
    sub: Sub<T>,
}

/// A recorded topic whose message type the recorder's loop need not know.
trait Recorded {
    /// Hands every message received so far to the sinks; returns how many.
    fn drain(&self, sinks: &mut Sinks) -> Result<usize, BusError>;
}

impl<T: Message> Recorded for Channel<T> {
    fn drain(&self, sinks: &mut Sinks) -> Result<usize, BusError> {
        self.sub.drain(|m| sinks.take(&self.topic, &self.name, &m))
    }
}

/// Subscribes to one catalogue topic.
#[derive(Clone, Copy)]
struct Subscribe<'a>(&'a rig_runtime::bus::Bus);

impl TopicVisitor for Subscribe<'_> {
    type Output = Result<Box<dyn Recorded>, BusError>;
    fn visit<T: Message>(self, topic: Topic<T>) -> Self::Output {
        Ok(Box::new(Channel { name: topic.name(), sub: self.0.subscriber(&topic, MAX_BUFFER)?, topic }))
    }
}

/// What the run's own bookkeeping needs of the messages: the end of the flight, a divergence,
/// and (lockstep) which steps have all their outputs.
#[derive(Default)]
struct Progress {
    last_state: Option<PlantState>,
    divergence: Option<String>,
    /// Lockstep: commands and setpoints taken (their seqs count from 0, one per release).
    commands_through: u64,
    setpoints_through: u64,
    /// Lockstep: the states not yet acknowledged, oldest first (acknowledged ones are dropped, and
    /// a realtime run keeps none: nothing acknowledges there).
    unacked: std::collections::VecDeque<PlantState>,
    lockstep: bool,
}

impl MessageSink for Progress {
    fn plant_state(&mut self, m: &PlantState) {
        self.last_state = Some(*m);
        if self.lockstep {
            self.unacked.push_back(*m);
        }
    }
    fn rotor_command(&mut self, m: &RotorCommand) {
        self.commands_through = self.commands_through.max(m.header.seq + 1);
    }
    fn attitude_setpoint(&mut self, m: &AttitudeSetpoint) {
        self.setpoints_through = self.setpoints_through.max(m.header.seq + 1);
    }
    fn run_event(&mut self, m: &RunEvent) {
        if m.kind == event_kind::DIVERGED {
            self.divergence = Some(m.text().to_string());
        }
        if m.level >= 2 {
            let role = Role::from_u32(m.role).map_or("?", Role::name);
            eprintln!("rig {role}: {}", m.text());
        }
    }
}

/// Everything the recorder feeds.
struct Sinks {
    mcap: McapSink<BufWriter<Box<dyn std::io::Write>>>,
    logging: bool,
    summary: SummaryBuilder,
    timing: TimingBuilder,
    progress: Progress,
    event_gaps: HashMap<Option<Role>, rig_metrics::timing::GapCounter>,
    rejected: std::collections::BTreeMap<String, u64>,
    /// With a log: what the plots draw, taken as the messages come (no reading the log back).
    plots: Option<rig_analysis::plots::PlotData>,
}

impl Sinks {
    /// One received message: checked, counted, logged, summarised.
    fn take<T: Message>(&mut self, topic: &Topic<T>, name: &str, m: &T) {
        if !m.all_finite() {
            self.rejected(name);
            return;
        }
        match topic.sequence() {
            Sequence::PerTopic => self.seq(name, m.header().seq),
            Sequence::PerProducer => {
                let lost = self.event_gaps.entry(m.producer()).or_default().see(m.header().seq);
                if lost > 0 {
                    eprintln!("rig recorder: {lost} event(s) lost");
                }
            }
        }
        if self.logging {
            self.mcap.message(topic, m);
        }
        topic.deliver(m, &mut Tee(&mut self.summary, &mut self.timing));
        topic.deliver(m, &mut self.progress);
        if let Some(p) = &mut self.plots {
            topic.deliver(m, p);
        }
    }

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

/// Drains every recorded topic, in the catalogue's order (causes before effects).
fn drain(channels: &[Box<dyn Recorded>], s: &mut Sinks) -> Result<usize> {
    let mut n = 0;
    s.mcap.set_receive_time(monotonic_ns());
    for c in channels {
        n += c.drain(s)?;
    }
    if let Some(e) = s.mcap.take_error() {
        return Err(e).context("the recorder cannot write its log");
    }
    Ok(n)
}

/// Lockstep: acknowledges, in order, every state whose outputs have all arrived.
struct Acknowledger {
    acks: Pub<StepAck>,
    schedule: FaultSchedule,
    publish_every: u64,
    duration_ns: u64,
    want_commands: u64,
    want_setpoints: u64,
    window_of: Option<u64>,
    releases: Vec<rig_sim::schedule::Release>,
    acked: u64,
}

impl Acknowledger {
    /// Acknowledges, with one message for the newest, every state complete since the last call.
    fn acknowledge(&mut self, progress: &mut Progress) -> Result<()> {
        let mut newest = None;
        while let Some(&st) = progress.unacked.front() {
            // The releases of this state's plant period, counted once per state.
            if self.window_of != Some(st.step) {
                self.window_of = Some(st.step);
                self.schedule.releases_of_period(st.step, self.publish_every, &mut self.releases);
                self.want_commands += self.releases.iter().filter(|r| r.loop_id == LoopId::Attitude).count() as u64;
                self.want_setpoints += self.releases.iter().filter(|r| r.loop_id == LoopId::Position).count() as u64;
            }
            let last = st.header.sim_time_ns >= self.duration_ns;
            let have_cmd = progress.commands_through >= self.want_commands;
            let have_sp = progress.setpoints_through >= self.want_setpoints;
            if !(last || have_cmd && have_sp) {
                break;
            }
            newest = Some(st);
            progress.unacked.pop_front();
        }
        // The plant needs only the newest: it waits for "everything through state n".
        if let Some(st) = newest {
            self.acks.publish(&StepAck {
                header: Header { seq: self.acked, sim_time_ns: st.header.sim_time_ns, mono_time_ns: 0 },
                state_seq: st.header.seq,
            })?;
            self.acked += 1;
        }
        Ok(())
    }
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
        Box::new(
            rig_contract::files::create_new(&path)
                .with_context(|| format!("cannot create the log {}", path.display()))?,
        )
    } else {
        Box::new(std::io::sink())
    };
    // Before the placement too: the plots are drawn on every core at normal priority.
    let drawer = if logging {
        Some(rig_analysis::plots::Drawer::start(args.out.clone(), rig_analysis::plots::RunSetup::of(&ctx.scenario))?)
    } else {
        None
    };
    let channels = topic::each_recorded(Subscribe(&ctx.bus)).into_iter().collect::<Result<Vec<_>, _>>()?;
    let acks: Pub<StepAck> = ctx.bus.publisher(&topic::STEP_ACK)?;
    let start = ctx.ready_and_wait_start()?;
    ctx.report_machine_stats();
    let s = ctx.scenario.clone();
    let lockstep = s.rig.mode == RunMode::Lockstep;
    let time = if lockstep {
        TimeBase::Sim { start_utc_ns: start.t0_utc_ns }
    } else {
        TimeBase::Monotonic { t0_mono_ns: start.t0_mono_ns, t0_utc_ns: start.t0_utc_ns }
    };
    let mut mcap = McapSink::new(BufWriter::new(file), time)?
        .with_scene(rig_recorder::scene::Scene::for_scenario(&s))
        .with_log(&s.log)
        .with_reorder();
    if let Some(view) = &live {
        mcap = mcap.with_live(view.tap());
    }
    let mut sinks = Sinks {
        mcap,
        logging: logging || live.is_some(),
        summary: SummaryBuilder::new(&s),
        timing: TimingBuilder::default(),
        progress: Progress { lockstep, ..Default::default() },
        event_gaps: HashMap::new(),
        rejected: Default::default(),
        plots: drawer.as_ref().map(|_| Default::default()),
    };
    start_log(&mut sinks, &s, lockstep, ctx.bus.run_id())?;
    let t = s.timing();
    let mut acknowledger = Acknowledger {
        acks,
        schedule: FaultSchedule::new(&s),
        publish_every: t.plant_period_ns / t.step_ns,
        duration_ns: t.duration_ns,
        want_commands: 0,
        want_setpoints: 0,
        window_of: None,
        releases: Vec::new(),
        acked: 0,
    };
    let mut last_flush = monotonic_ns();
    loop {
        let stop = ctx.should_stop();
        if lockstep {
            // The plant runs a window of periods ahead of the acknowledgements: taking them in
            // bursts spares a wake-up per message, on cores the plant and the loops share.
            std::thread::sleep(Duration::from_millis(1));
        } else {
            std::thread::sleep(Duration::from_millis(5));
        }
        drain(&channels, &mut sinks)?;
        if lockstep {
            acknowledger.acknowledge(&mut sinks.progress)?;
        }
        let now = monotonic_ns();
        ctx.note_sim_time(sinks.progress.last_state.map_or(0, |st| st.header.sim_time_ns));
        if now > last_flush + 1_000_000_000 {
            sinks.mcap.flush()?;
            last_flush = now;
        }
        if stop {
            // Producers were stopped first: take what is left, then finish.
            std::thread::sleep(Duration::from_millis(20));
            drain(&channels, &mut sinks)?;
            break;
        }
    }
    finish(sinks, &s, &args.out, lockstep, drawer, live)
}

/// The log's metadata records and the timing builder's loop periods, before the first message.
fn start_log(sinks: &mut Sinks, s: &Scenario, lockstep: bool, run_id: &str) -> Result<()> {
    let meta = rig_analysis::report::run_metadata(s, if lockstep { "lockstep" } else { "realtime" }, run_id);
    sinks.mcap.metadata(rig_analysis::report::RUN_METADATA, meta)?;
    sinks.mcap.metadata(rig_analysis::report::NOISE_METADATA, rig_analysis::report::noise_metadata(s))?;
    let t = s.timing();
    sinks.timing.set_period(Role::Plant, t.plant_period_ns);
    sinks.timing.set_period(Role::Attitude, t.attitude_period_ns);
    if let Some(p) = t.position_period_ns {
        sinks.timing.set_period(Role::Position, p);
    }
    // The attitude loop's commands, whoever runs it; realtime: late past its release + deadline.
    let by = match s.external.as_ref().and_then(|e| e.attitude.as_ref()) {
        Some(l) if l.command.is_empty() => "external".to_string(),
        Some(l) => format!("external: {}", l.command.join(" ")),
        None => Role::Attitude.name().to_string(),
    };
    let place = rig_runtime::placement::resolve(s, Role::Attitude, rig_runtime::placement::cores());
    let late_after = (!lockstep).then(|| place.phase_ns + place.deadline_ns.unwrap_or(t.attitude_period_ns));
    sinks.timing.time_commands(&by, late_after);
    Ok(())
}

/// Writes `summary.json` and finishes the log with its end records, then draws the plots (after:
/// the log's compressor and the summary's samples are freed before the drawing's buffers are
/// taken, so the peak does not grow with the run's length; decision 0037).
fn finish(
    sinks: Sinks,
    scenario: &Scenario,
    out: &std::path::Path,
    lockstep: bool,
    drawer: Option<rig_analysis::plots::Drawer>,
    live: Option<crate::live_view::LiveView>,
) -> Result<()> {
    let Sinks { mut mcap, summary, timing, progress, rejected, plots, .. } = sinks;
    let end_ns = progress.last_state.map_or(0, |st| st.header.sim_time_ns);
    let end = RunEnd {
        end_ns,
        steps: end_ns / scenario.timing().step_ns,
        divergence: progress.divergence.clone().map(|r| (end_ns, r)),
        rejected_commands: 0,
    };
    let mut summary = summary.finish(&end);
    summary.mode = if lockstep { "lockstep" } else { "realtime" }.to_string();
    let mut timing = timing.finish();
    timing.messages_rejected = rejected;
    timing.live = live.map(crate::live_view::LiveView::finish);
    summary.timing = Some(timing);
    let json = serde_json::to_string_pretty(&summary)? + "\n";
    rig_contract::files::replace_file(&out.join("summary.json"), json.as_bytes())
        .context("cannot write summary.json")?;
    mcap.metadata(rig_analysis::report::END_METADATA, rig_analysis::report::end_metadata(&end))?;
    let settings =
        summary.timing.as_ref().map(|t| t.realtime_settings.clone().into_iter().collect()).unwrap_or_default();
    mcap.metadata("rig.realtime", settings)?;
    let layout = serde_json::to_string_pretty(&rig_analysis::layout::for_run(scenario, mcap.channels()))? + "\n";
    let layout_path = out.join(rig_analysis::layout::LAYOUT_FILE);
    rig_contract::files::replace_file(&layout_path, layout.as_bytes())
        .with_context(|| format!("cannot write {}", layout_path.display()))?;
    let files = rig_recorder::RunFiles { scenario: &scenario.to_toml(), summary: &json, layout: &layout };
    let written = mcap.finish_run(&files)?;
    if let (Some(d), Some(data)) = (&drawer, plots) {
        d.begin(data);
    }
    if let Some(d) = drawer {
        eprintln!("rig recorder: {written} messages in {}", out.join("run.mcap").display());
        // The run and its log are safe: a plot that cannot be drawn is a warning.
        if let Err(e) = d.finish() {
            eprintln!("rig recorder: warning: {e:#}");
        }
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
