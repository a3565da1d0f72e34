//! `rig report` and `rig recover`: a run's summary from its log alone, with the estimators the run
//! used live; and a killed recorder's file rewritten complete and indexed.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use rig_contract::catalogue::{EveryMessage, Message, Sequence, Topic};
use rig_contract::msg::*;
use rig_contract::run_end::RunEnd;
use rig_contract::scenario::Scenario;
use rig_contract::sink::{MessageSink, Tee};
use rig_contract::topic;
use rig_metrics::timing::TimingBuilder;
use rig_metrics::{Summary, SummaryBuilder};
use rig_recorder::read::{FileSource, LogReader, LogState, Logged, ReadOutcome};

/// Metadata record naming the run (scenario, mode, run id, versions, host, revision).
pub const RUN_METADATA: &str = "rig.run";
/// Metadata record written when a run ends: how far it got and why it stopped.
pub const END_METADATA: &str = "rig.end";

/// A report on one log.
#[derive(Debug)]
pub struct Report {
    pub summary: Summary,
    /// The file has its footer; `false`: the recorder did not finish it (killed?).
    pub finished: bool,
    /// Finished, unfinished or damaged, and what could not be read.
    pub read: ReadOutcome,
    /// What the run's `[log]` left out of the file (thinned topics, rounded floats), when it
    /// did: the figures are then the run's own record, and plots from the samples are the
    /// thinned samples'.
    pub reduced: Option<String>,
}

impl Report {
    /// Some of the log could not be read: the figures may be incomplete or wrong.
    pub fn partial(&self) -> bool {
        self.read.state == LogState::Damaged
    }

    /// The summary as JSON text (fields in `summary.json`'s order); a partial report also says
    /// `partial: true` and lists the damage.
    pub fn to_json(&self) -> Result<String> {
        if !self.partial() {
            return Ok(serde_json::to_string_pretty(&self.summary)?);
        }
        let mut v = serde_json::to_value(&self.summary)?;
        if let Some(o) = v.as_object_mut() {
            o.insert("partial".into(), true.into());
            o.insert("damage".into(), damage_json(&self.read));
        }
        Ok(serde_json::to_string_pretty(&v)?)
    }
}

/// The damage of a read as JSON: each region with its times also as seconds into the log.
pub fn damage_json(read: &ReadOutcome) -> serde_json::Value {
    let secs = |t: Option<u64>| match (t, read.start_ns) {
        (Some(t), Some(t0)) => serde_json::json!(t.saturating_sub(t0) as f64 * 1e-9),
        _ => serde_json::Value::Null,
    };
    read.damage
        .iter()
        .map(|d| {
            let mut v = serde_json::to_value(d).unwrap_or_default();
            if let Some(o) = v.as_object_mut() {
                o.insert("start_s".into(), secs(d.start_ns));
                o.insert("end_s".into(), secs(d.end_ns));
            }
            v
        })
        .collect()
}

/// A log that is damaged, refused by a command that needs it whole (`rig` exits 5 on it).
#[derive(Debug)]
pub struct DamagedLog {
    pub path: std::path::PathBuf,
    /// The damage, one region a line.
    pub damage: String,
    /// Messages known lost, and whether an unknown number more were.
    pub lost: (u64, bool),
    /// All of it was lost before the file was rewritten (`rig recover`'s `rig.losses`): the file
    /// itself reads whole.
    pub rewritten: bool,
}

impl std::fmt::Display for DamagedLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (n, more) = self.lost;
        let lost = match (n, more) {
            (0, false) => "no message is known lost, but the file is not what was written".to_string(),
            (n, false) => format!("{n} messages could not be read"),
            (0, true) => "an unknown number of messages could not be read".to_string(),
            (n, true) => format!("at least {n} messages (and an unknown number more) could not be read"),
        };
        let is = if self.rewritten { "is incomplete (rewritten without what it lost)" } else { "is damaged" };
        write!(f, "{} {is}: {lost}:\n{}", self.path.display(), self.damage.trim_end())
    }
}

impl std::error::Error for DamagedLog {}

impl DamagedLog {
    pub fn new(path: &Path, read: &ReadOutcome) -> Self {
        let rewritten = read.damage.iter().all(|d| d.kind == rig_recorder::read::DamageKind::Dropped);
        Self { path: path.to_path_buf(), damage: read.describe(), lost: read.lost(), rewritten }
    }
}

/// Opens a log (an error for what is not an MCAP file).
pub fn open_log(path: &Path) -> Result<LogReader<FileSource>> {
    Ok(LogReader::open(path)?)
}

/// The scenario a rig log was made with; a clear error for an MCAP file that is no rig log.
pub fn logged_scenario(log: &LogReader<FileSource>, path: &Path) -> Result<Scenario> {
    let Some(run) = log.metadata().get(RUN_METADATA) else {
        // A damaged log may have lost it: say so rather than call it foreign.
        let read = log.messages().finish()?;
        if read.state == LogState::Damaged {
            return Err(DamagedLog::new(path, &read).into());
        }
        let topics: Vec<String> = log
            .outline()
            .summary
            .as_ref()
            .map(|s| s.channels.iter().map(|c| c.topic.clone()).collect())
            .unwrap_or_default();
        let has = if topics.is_empty() { String::new() } else { format!(" (its channels: {})", topics.join(", ")) };
        bail!(
            "{}: an MCAP file but not a rig log: no `{RUN_METADATA}` metadata{has}; or a rig log cut before its first chunk",
            path.display()
        );
    };
    Scenario::from_toml(
        run.get("scenario").map(String::as_str).unwrap_or_default(),
        &format!("{} (its scenario)", path.display()),
    )
    .or_else(|e| {
        // Damaged metadata reads as a bad scenario: name the damage, the cause.
        let read = log.messages().finish()?;
        if read.state == LogState::Damaged {
            return Err(DamagedLog::new(path, &read).into());
        }
        Err(e.into())
    })
}

/// The metadata every log carries, besides the scenario: so a log explains itself.
pub fn run_metadata(s: &Scenario, mode: &str, run_id: &str) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("scenario".into(), s.to_toml());
    m.insert("mode".into(), mode.into());
    m.insert("run_id".into(), run_id.into());
    m.insert("rig_version".into(), env!("CARGO_PKG_VERSION").into());
    m.insert("git_revision".into(), option_env!("RIG_GIT_REVISION").unwrap_or("unknown").into());
    m.insert(
        "host".into(),
        std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map_or_else(|_| "unknown".into(), |h| h.trim().to_string()),
    );
    m.insert(
        "kernel".into(),
        std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .map_or_else(|_| "unknown".into(), |h| h.trim().to_string()),
    );
    m.insert("layout_version".into(), LAYOUT_VERSION.to_string());
    m.insert("encoding_version".into(), rig_recorder::encode::ENCODING_VERSION.to_string());
    m.insert("summary_schema".into(), rig_metrics::SUMMARY_SCHEMA.into());
    m
}

/// The `rig.noise` record: the run's seed and its `[noise]` section as JSON (empty: no noise), so
/// a log says what abuse it was made under without parsing its scenario.
pub fn noise_metadata(s: &Scenario) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("seed".into(), s.seed.to_string());
    m.insert("noise".into(), serde_json::to_string(&s.noise).unwrap_or_default());
    m.insert("quiet".into(), s.noise.is_quiet().to_string());
    m
}

/// The name of the `rig.noise` metadata record.
pub const NOISE_METADATA: &str = "rig.noise";

/// The end-of-run record.
pub fn end_metadata(end: &RunEnd) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("end_ns".into(), end.end_ns.to_string());
    m.insert("steps".into(), end.steps.to_string());
    m.insert("rejected_commands".into(), end.rejected_commands.to_string());
    if let Some((at, reason)) = &end.divergence {
        m.insert("divergence_at_ns".into(), at.to_string());
        m.insert("divergence".into(), reason.clone());
    }
    m
}

/// What a report takes from each logged message, besides the summary and the timing builder:
/// sequence gaps, the last state, a divergence event.
struct Feed<'a> {
    summary: &'a mut SummaryBuilder,
    timing: &'a mut TimingBuilder,
    last_state: Option<PlantState>,
    divergence: Option<String>,
}

impl EveryMessage for Feed<'_> {
    fn message<T: Message>(&mut self, topic: &Topic<T>, msg: &T) {
        if topic.sequence() == Sequence::PerTopic {
            self.timing.sequence(&topic.name(), msg.header().seq);
        }
        topic.deliver(msg, &mut Tee(&mut *self.summary, &mut *self.timing));
        let any = msg as &dyn std::any::Any;
        if let Some(s) = any.downcast_ref::<PlantState>()
            && topic.is(&topic::PLANT_STATE)
        {
            self.last_state = Some(*s);
        }
        if let Some(e) = any.downcast_ref::<RunEvent>()
            && e.kind == event_kind::DIVERGED
        {
            self.divergence = Some(e.text().to_string());
        }
    }
}

/// Feeds every logged message of a catalogue topic to the summary and the timing builder.
fn feed(
    messages: impl Iterator<Item = Logged>,
    summary: &mut SummaryBuilder,
    timing: &mut TimingBuilder,
) -> Result<(Option<PlantState>, Option<String>)> {
    let mut feed = Feed { summary, timing, last_state: None, divergence: None };
    for m in messages {
        rig_recorder::encode::deliver(&m, &mut feed).map_err(|e| anyhow!(e))?;
    }
    Ok((feed.last_state, feed.divergence))
}

/// The summary of a log, from what could be read of it (see [`Report::partial`]).
pub fn report(path: &Path) -> Result<Report> {
    let log = open_log(path)?;
    let scenario = logged_scenario(&log, path)?;
    let run = &log.metadata()[RUN_METADATA];
    let mode = run.get("mode").cloned().unwrap_or_else(|| "sim".into());
    let t = scenario.timing();
    let mut summary = SummaryBuilder::new(&scenario);
    let mut timing = TimingBuilder::default();
    timing.set_period(Role::Plant, t.plant_period_ns);
    timing.set_period(Role::Attitude, t.attitude_period_ns);
    if let Some(p) = t.position_period_ns {
        timing.set_period(Role::Position, p);
    }
    let mut messages = log.messages();
    let (last_state, divergence_event) = feed(&mut messages, &mut summary, &mut timing)?;
    let read = messages.finish()?;
    let end = match log.metadata().get(END_METADATA) {
        Some(e) => RunEnd {
            end_ns: e.get("end_ns").and_then(|v| v.parse().ok()).unwrap_or(0),
            steps: e.get("steps").and_then(|v| v.parse().ok()).unwrap_or(0),
            divergence: e
                .get("divergence")
                .map(|r| (e.get("divergence_at_ns").and_then(|v| v.parse().ok()).unwrap_or(0), r.clone())),
            rejected_commands: e.get("rejected_commands").and_then(|v| v.parse().ok()).unwrap_or(0),
        },
        None => {
            let end_ns = last_state.map_or(0, |s| s.header.sim_time_ns);
            RunEnd {
                end_ns,
                steps: end_ns / t.step_ns,
                divergence: divergence_event.map(|r| (end_ns, r)),
                rejected_commands: 0,
            }
        }
    };
    let mut s = summary.finish(&end);
    s.mode = mode.clone();
    if mode != "sim" {
        s.timing = Some(timing.finish());
    }
    if let Some(recorded) = reduced_log_summary(&log, &scenario, path)? {
        s = recorded;
    }
    // `rig run --baseline`: each loop against the floor the log carries.
    if let Some(meta) = log.metadata().get(rig_metrics::baseline::BASELINE_METADATA)
        && let Some(floors) = rig_metrics::baseline::floors_from_metadata(meta)
            .map_err(|e| anyhow!(e))
            .with_context(|| format!("{}: `{}`", path.display(), rig_metrics::baseline::BASELINE_METADATA))?
    {
        s.baseline = s.timing.as_ref().map(|t| rig_metrics::baseline::compare(&floors, t));
    }
    Ok(Report { summary: s, finished: log.finished(), read, reduced: reduction(&scenario.log) })
}

/// What `[log]` did to the file, as a person reads it; `None`: every message, bit for bit.
fn reduction(cfg: &rig_contract::scenario::LogConfig) -> Option<String> {
    let mut parts = vec![];
    if let Some(hz) = cfg.max_rate_hz.filter(|hz| hz.is_finite()) {
        parts.push(format!("every topic kept at most {hz} Hz"));
    }
    for (topic, hz) in &cfg.topic_max_rate_hz {
        parts.push(if hz.is_finite() { format!("{topic} at most {hz} Hz") } else { format!("{topic} whole") });
    }
    if cfg.floats != rig_contract::scenario::LogFloats::F64 {
        parts.push("floats rounded to f32".to_string());
    }
    cfg.reduces().then(|| parts.join(", "))
}

/// The summary of a log that `[log]` reduced: the one its run computed from every message and
/// put in the file ([`rig_recorder::SUMMARY_METADATA`]); the file's samples would give other
/// figures (a thinned topic's) or rounded ones. `None`: an unreduced log, or one reduced only
/// in its floats that lost that record (its figures from the samples are good to `f32`).
fn reduced_log_summary(log: &LogReader<FileSource>, scenario: &Scenario, path: &Path) -> Result<Option<Summary>> {
    let cfg = &scenario.log;
    if !cfg.reduces() {
        return Ok(None);
    }
    match log.metadata().get(rig_recorder::SUMMARY_METADATA).and_then(|m| m.get("summary")) {
        Some(text) => Summary::from_json(text).map(Some).ok_or_else(|| {
            anyhow!("{}: its `{}` metadata is not a summary rig reads", path.display(), rig_recorder::SUMMARY_METADATA)
        }),
        None if cfg.thins() => bail!(
            "{}: its scenario's [log] thins topics, so figures from its samples would be wrong, and the log has no \
             `{}` record (its recorder did not finish it); the run folder's summary.json has the run's figures",
            path.display(),
            rig_recorder::SUMMARY_METADATA
        ),
        None => Ok(None),
    }
}

/// The pitch surface slope `a` of the scenario's inner law (for the phase portrait's sliding line).
pub fn pitch_slope(s: &Scenario) -> Option<f64> {
    use rig_contract::scenario::AttitudeLawConfig as L;
    match &s.attitude.law {
        L::SignExact(g) => g.pitch.as_ref().map(|g| g.a),
        L::SignRobust(g) => g.pitch.as_ref().map(|g| g.a),
        L::Sat(g) => g.pitch.as_ref().map(|g| g.a),
        L::SatRobust(g) => g.pitch.as_ref().map(|g| g.a),
        L::Approx(g) => g.pitch.as_ref().map(|g| g.a),
        L::Mixed(g) => g.pitch.as_ref().map(|g| g.a),
        L::Ch7(g) => g.pitch.as_ref().map(|g| g.a),
        _ => None,
    }
}

/// The folder beside a log that `rig report` draws its plots into: never the run's own plots,
/// which the run drew from every message.
pub const REPORT_DIR: &str = "report";

/// What [`plots`] drew.
#[derive(Debug)]
pub struct ReportPlots {
    /// The folder they are in ([`REPORT_DIR`] beside the log).
    pub dir: std::path::PathBuf,
    pub files: Vec<std::path::PathBuf>,
    /// Figures not drawn, each with why.
    pub refused: Vec<String>,
}

/// Draws the report's plots into [`REPORT_DIR`] beside the log (created; refused when it is a
/// symbolic link). A figure the log's thinning makes meaningless is not drawn: the spectrum,
/// when a topic it is drawn from was kept below the attitude loop's rate (its Nyquist would be
/// below the band where chattering shows).
pub fn plots(path: &Path) -> Result<ReportPlots> {
    let log = open_log(path)?;
    let scenario = log
        .metadata()
        .get(RUN_METADATA)
        .and_then(|m| m.get("scenario"))
        .and_then(|t| Scenario::from_toml(t, "log").ok());
    let setup = scenario.as_ref().map_or_else(crate::plots::RunSetup::default, crate::plots::RunSetup::of);
    let mut messages = log.messages();
    let mut data = crate::plots::PlotData::from_messages(&mut messages)?;
    // Damage is the report's to tell; the plots show what could be read.
    messages.finish()?;
    let mut refused = vec![];
    if let Some(s) = &scenario {
        let loop_hz = 1e9 / s.timing().attitude_period_ns.max(1) as f64;
        let thinned = [topic::ROTOR_COMMAND.name(), topic::ATTITUDE_INTERNALS.name()]
            .into_iter()
            .filter_map(|t| s.log.max_rate_of(&t).filter(|hz| *hz < loop_hz).map(|hz| (t, hz)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((t, hz)) = thinned {
            data.drop_spectrum();
            refused.push(format!(
                "spectrum.png: not drawn: the log keeps {t} at most {hz} Hz, so its spectrum would end at {} Hz, \
                 below the attitude loop's Nyquist ({} Hz) where chattering shows",
                hz / 2.0,
                loop_hz / 2.0
            ));
        }
    }
    let dir = path.parent().unwrap_or(Path::new(".")).join(REPORT_DIR);
    match std::fs::symlink_metadata(&dir) {
        Ok(m) if m.file_type().is_symlink() => {
            bail!("{} is a symbolic link: the report's plots are written into a real folder only", dir.display())
        }
        Ok(_) => {}
        Err(_) => std::fs::create_dir(&dir).with_context(|| format!("cannot create {}", dir.display()))?,
    }
    let files = crate::plots::draw(data, &dir, &setup)
        .with_context(|| format!("cannot draw the plots into {}", dir.display()))?;
    Ok(ReportPlots { dir, files, refused })
}

/// What `rig recover` wrote.
#[derive(Debug)]
pub struct Recovered {
    pub messages: u64,
    pub read: ReadOutcome,
}

impl Recovered {
    /// Something of the input is not in the output (messages or metadata), or might not be.
    pub fn dropped(&self) -> bool {
        self.read.damage.iter().any(|d| d.drops_data())
    }
}

/// Rewrites the readable part of a log (a killed recorder's, or a damaged one: its damaged
/// chunks are skipped) as a complete, indexed file. The output appears whole or not at all.
/// What it dropped travels with it: a [`rig_recorder::read::LOSSES_METADATA`] record, so every
/// reader of the output treats it as partial, as the input was. Recovering no message is an
/// error (nothing is written), and so is an output that exists already (it is never replaced).
pub fn recover(input: &Path, output: &Path) -> Result<Recovered> {
    use rig_recorder::read::{LOSSES_METADATA, losses_metadata};
    if std::fs::symlink_metadata(output).is_ok() {
        bail!(
            "{} exists already: `rig recover` never writes over a file; remove it or give another -o",
            output.display()
        );
    }
    let log = open_log(input)?;
    let was_finished = log.finished();
    let read = write_log(&log, output, concat!("rig ", env!("CARGO_PKG_VERSION"), " (recovered)"), |read| {
        if read.messages == 0 {
            bail!(
                "{}: no message could be recovered ({}), so there is no log to write{}",
                input.display(),
                match read.state {
                    LogState::Damaged => "every chunk is damaged or missing",
                    _ => "the file holds none",
                },
                if read.damage.is_empty() { String::new() } else { format!(":\n{}", read.describe().trim_end()) }
            );
        }
        let state = match read.state {
            LogState::Finished => "finished",
            LogState::Unfinished => "unfinished",
            LogState::Damaged => "damaged",
        };
        let mut note = BTreeMap::new();
        note.insert("from".into(), input.display().to_string());
        note.insert("was_finished".into(), was_finished.to_string());
        note.insert("state".into(), state.into());
        note.insert("damage".into(), read.describe());
        let mut extra = vec![("rig.recovered".to_string(), note)];
        let lost: Vec<_> = read.damage.iter().filter(|d| d.drops_data()).cloned().collect();
        if !lost.is_empty() {
            extra.push((LOSSES_METADATA.to_string(), losses_metadata(&lost, read.start_ns)));
        }
        Ok(extra)
    })?;
    Ok(Recovered { messages: read.messages, read })
}

/// Adds the metadata record `name` to a finished log (replacing one of that name): the log is
/// rewritten whole into a file beside it, which then replaces it, so no reader sees half a file.
/// An unfinished log (a killed recorder's) is left as it is (`rig recover` it first); so is a
/// damaged one.
pub fn add_metadata(path: &Path, name: &str, entries: BTreeMap<String, String>) -> Result<()> {
    let log = open_log(path)?;
    if !log.finished() {
        bail!(
            "{} was not finished (was the recorder killed?): left as it is, without `{name}` (`rig recover` writes it complete)",
            path.display()
        );
    }
    if !log.outline().damage.is_empty() {
        let text: String = log.outline().damage.iter().map(|d| format!("  {}\n", d.describe(None))).collect();
        return Err(DamagedLog { path: path.to_path_buf(), damage: text, lost: (0, true), rewritten: false }.into());
    }
    let part = path.with_extension("mcap.part");
    let read =
        write_log(&log, &part, concat!("rig ", env!("CARGO_PKG_VERSION")), |_| Ok(vec![(name.to_string(), entries)]))?;
    if read.state == LogState::Damaged {
        let _ = std::fs::remove_file(&part);
        return Err(DamagedLog::new(path, &read).into());
    }
    // Synced before the rename: a crash leaves the old log or the new one, never a torn one.
    Ok(rig_contract::files::commit(&part, path)?)
}

/// A temporary name beside `output`, for a file that appears whole or not at all.
fn part_path(output: &Path) -> std::path::PathBuf {
    let name = output.file_name().map_or_else(|| "log".into(), |n| n.to_string_lossy().into_owned());
    output.with_file_name(format!(".{name}.{}.part", std::process::id()))
}

/// Writes what can be read of `log` to `output`: its channels, messages and metadata, then the
/// records `extra` makes from how the read went (they replace the log's records of the same
/// name; an error from it writes nothing). Written beside `output` first and renamed once
/// complete and synced: a full disk or a failure leaves no partial output.
fn write_log(
    log: &LogReader<FileSource>,
    output: &Path,
    library: &str,
    extra: impl FnOnce(&ReadOutcome) -> Result<Vec<(String, BTreeMap<String, String>)>>,
) -> Result<ReadOutcome> {
    let part = part_path(output);
    let written = write_log_to(log, &part, library, extra).and_then(|read| {
        // A rename replaces a link in `output`'s place, never the file it points to.
        std::fs::rename(&part, output)
            .with_context(|| format!("cannot rename {} to {}", part.display(), output.display()))?;
        Ok(read)
    });
    if written.is_err() {
        let _ = std::fs::remove_file(&part);
    }
    written.with_context(|| format!("{} was not written", output.display()))
}

fn write_log_to(
    log: &LogReader<FileSource>,
    part: &Path,
    library: &str,
    extra: impl FnOnce(&ReadOutcome) -> Result<Vec<(String, BTreeMap<String, String>)>>,
) -> Result<ReadOutcome> {
    let cannot = || format!("cannot write {}", part.display());
    let file = rig_contract::files::create_new(part)?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .library(library)
        .create(std::io::BufWriter::new(file))
        .with_context(cannot)?;
    let mut ids: BTreeMap<String, u16> = BTreeMap::new();
    let mut messages = log.messages();
    while let Some(m) = messages.next() {
        let id = match ids.get(&m.topic) {
            Some(id) => *id,
            None => {
                let c = messages.channel(&m.topic).cloned().unwrap_or_else(|| rig_recorder::read::ChannelInfo {
                    topic: m.topic.clone(),
                    message_encoding: "json".into(),
                    schema_name: String::new(),
                    schema_encoding: String::new(),
                    schema: vec![],
                    metadata: BTreeMap::new(),
                });
                let schema = if c.schema_name.is_empty() {
                    0
                } else {
                    w.add_schema(&c.schema_name, &c.schema_encoding, &c.schema).with_context(cannot)?
                };
                let id = w.add_channel(schema, &c.topic, &c.message_encoding, &c.metadata).with_context(cannot)?;
                ids.insert(m.topic.clone(), id);
                id
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        w.write_to_known_channel(&header, &m.data).with_context(cannot)?;
    }
    // The run's files (scenario, summary, layout) travel with the rewritten log too.
    for a in messages.attachments() {
        let attachment = mcap::Attachment {
            log_time: a.log_time,
            create_time: a.create_time,
            name: a.name.clone(),
            media_type: a.media_type.clone(),
            data: a.data.as_slice().into(),
        };
        w.attach(&attachment).with_context(cannot)?;
    }
    let read = messages.finish()?;
    let extra = extra(&read)?;
    for (name, meta) in log.metadata() {
        if !extra.iter().any(|(n, _)| n == name) {
            w.write_metadata(&mcap::records::Metadata { name: name.clone(), metadata: meta.clone() })
                .with_context(cannot)?;
        }
    }
    for (name, meta) in extra {
        w.write_metadata(&mcap::records::Metadata { name, metadata: meta }).with_context(cannot)?;
    }
    w.finish().with_context(cannot)?;
    let file = w.into_inner().into_inner().map_err(|e| e.into_error()).with_context(cannot)?;
    file.sync_all().with_context(cannot)?;
    Ok(read)
}

/// `rig report --compare`: runs side by side in one table (Markdown) and overlaid plots, written
/// into `out`. Returns the table.
/// A damaged log is refused ([`DamagedLog`]) unless `allow_partial`, and then named partial.
pub fn compare(logs: &[std::path::PathBuf], out: &Path, allow_partial: bool) -> Result<String> {
    use std::fmt::Write as _;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut reports = vec![];
    let mut names = vec![];
    for l in logs {
        let r = report(l)?;
        if r.partial() && !allow_partial {
            return Err(DamagedLog::new(l, &r.read).into());
        }
        names.push(format!(
            "{}{} ({})",
            r.summary.scenario,
            if r.partial() { ", PARTIAL" } else { "" },
            l.parent()
                .and_then(|p| p.file_name())
                .map_or_else(|| l.display().to_string(), |f| f.to_string_lossy().into_owned())
        ));
        reports.push(r);
    }
    let mut t = String::new();
    let _ = writeln!(t, "| figure | {} |", names.join(" | "));
    let _ = writeln!(t, "|---|{}", "---|".repeat(names.len()));
    let row = |t: &mut String, label: &str, f: &dyn Fn(&Summary) -> String| {
        let _ = writeln!(t, "| {label} | {} |", reports.iter().map(|r| f(&r.summary)).collect::<Vec<_>>().join(" | "));
    };
    row(&mut t, "mode", &|s| s.mode.clone());
    // Each segment's laws and times when they changed mid-run (a switch at 7 s is not `ch7`).
    row(&mut t, "laws (attitude / position)", &|s| s.laws_label());
    let mut axes: Vec<String> = reports.iter().flat_map(|r| r.summary.axes.keys().cloned()).collect();
    // The plant's order (positions, then angles), each axis once.
    let order = ["x", "y", "z", "roll", "pitch", "yaw"];
    axes.sort_by_key(|a| (order.iter().position(|o| *o == a.as_str()).unwrap_or(order.len()), a.clone()));
    axes.dedup();
    // Values with their units (m, or deg for the angles), errors as reference - final.
    let value = rig_metrics::render::axis_value;
    for a in &axes {
        row(&mut t, &format!("{a} reference / final"), &|s| {
            s.axes
                .get(a)
                .map_or("-".into(), |m| format!("{} / {}", value(a, m.final_reference, 3), value(a, m.final_value, 3)))
        });
        row(&mut t, &format!("{a} final error"), &|s| {
            s.axes.get(a).map_or("-".into(), |m| value(a, m.steady_state_error, 5))
        });
        row(&mut t, &format!("{a} rms error"), &|s| s.axes.get(a).map_or("-".into(), |m| value(a, m.rms_error, 5)));
        row(&mut t, &format!("{a} overshoot past the reference"), &|s| {
            s.axes.get(a).and_then(|m| m.last_step()).map_or("-".into(), |st| format!("{:.1} %", st.overshoot_pct))
        });
        row(&mut t, &format!("{a} overshoot past the final value (final-value reading)"), &|s| {
            s.axes
                .get(a)
                .and_then(|m| m.last_step())
                .map_or("-".into(), |st| format!("{:.1} %", st.overshoot_vs_final_value_pct))
        });
        row(&mut t, &format!("{a} settling (2 % around the reference)"), &|s| {
            s.axes.get(a).map_or("-".into(), |m| rig_metrics::render::settling_words(a, m))
        });
    }
    row(&mut t, "rotor saturation (% of run)", &|s| format!("{:.2}", 100.0 * s.saturation.share));
    row(&mut t, "rotor 1 command diff RMS (RPM)", &|s| {
        s.chattering.rotor_cmd_diff_rms_rpm.first().map_or("-".into(), |v| format!("{v:.1}"))
    });
    row(&mut t, "pitch surface zero crossings /s", &|s| {
        s.chattering.surface_zero_crossings_per_s.get("pitch").map_or("-".into(), |v| format!("{v:.1}"))
    });
    row(&mut t, "attitude wake p99 (us)", &|s| {
        s.timing
            .as_ref()
            .and_then(|t| t.processes.get("attitude-ctl"))
            .map_or("-".into(), |p| format!("{:.1}", p.wake_latency.p99_us))
    });
    row(&mut t, "sensor-to-actuator p99 (us)", &|s| {
        s.timing.as_ref().map_or("-".into(), |t| format!("{:.1}", t.sensor_to_actuator.p99_us))
    });
    row(&mut t, "diverged", &|s| s.divergence.as_ref().map_or("no".into(), |d| format!("at {:.2} s", d.at_s)));
    // Whole, and through no link in its place.
    rig_contract::files::replace_file(&out.join("compare.md"), t.as_bytes())
        .with_context(|| format!("cannot write {}", out.join("compare.md").display()))?;
    // Overlaid plots: x position and the pitch error of every run.
    let mut series = vec![];
    for (l, name) in logs.iter().zip(&names) {
        let (states, att) = compare_series(l)?;
        series.push((name.clone(), states, att));
    }
    crate::plots::compare(&series, out)?;
    Ok(t)
}

/// The x position and pitch error of a log, for the overlaid plots (thinned: bounded memory).
fn compare_series(path: &Path) -> Result<(crate::plots::Thinned, crate::plots::Thinned)> {
    #[derive(Default)]
    struct Series(crate::plots::Thinned, crate::plots::Thinned);
    impl MessageSink for Series {
        fn plant_state(&mut self, s: &PlantState) {
            self.0.push(s.header.sim_time_ns as f64 * 1e-9, s.position_m[0]);
        }
        fn attitude_internals(&mut self, a: &AttitudeInternals) {
            self.1.push(a.header.sim_time_ns as f64 * 1e-9, a.pitch.e);
        }
    }
    let log = open_log(path)?;
    let mut series = Series::default();
    let mut messages = log.messages();
    for m in &mut messages {
        if topic::PLANT_STATE.matches(&m.topic) || topic::ATTITUDE_INTERNALS.matches(&m.topic) {
            rig_recorder::encode::deliver(&m, &mut series).map_err(|e| anyhow!("{}: {e}", path.display()))?;
        }
    }
    messages.finish()?;
    Ok((series.0, series.1))
}

/// A recorded run's schedule, built while it is flown from the log's messages in log order.
pub type Replay = rig_sim::replay::ReplaySchedule<Box<dyn Iterator<Item = Result<Recorded, String>>>>;
use rig_sim::replay::Recorded;

/// What timing replay takes of one message.
struct Replayed {
    step_ns: u64,
    taken: Option<Recorded>,
}

impl MessageSink for Replayed {
    fn plant_state(&mut self, s: &PlantState) {
        self.taken = Some(Recorded::State { seq: s.header.seq, step: s.step });
    }
    fn rotor_command(&mut self, c: &RotorCommand) {
        self.taken = Some(Recorded::Command {
            seq: c.header.seq,
            input_step: c.source_state_sim_time_ns / self.step_ns,
            setpoint_seq: c.setpoint_seq,
        });
    }
    fn actuation(&mut self, a: &Actuation) {
        if a.effect_step != u64::MAX {
            self.taken = Some(Recorded::Actuation { cmd_seq: a.cmd_seq, effect_step: a.effect_step });
        }
    }
    fn attitude_setpoint(&mut self, sp: &AttitudeSetpoint) {
        self.taken = Some(Recorded::Setpoint {
            seq: sp.header.seq,
            source_state_seq: sp.source_state_seq,
            stamp_step: sp.header.sim_time_ns / self.step_ns,
        });
    }
}

/// What timing replay needs of a logged message (`None`: a topic it does not use).
fn recorded(m: &Logged, step_ns: u64) -> Option<Result<Recorded, String>> {
    let used = topic::PLANT_STATE.matches(&m.topic)
        || topic::ROTOR_COMMAND.matches(&m.topic)
        || topic::PLANT_ACTUATION.matches(&m.topic)
        || topic::ATTITUDE_SETPOINT.matches(&m.topic);
    if !used {
        return None;
    }
    let mut replayed = Replayed { step_ns, taken: None };
    match rig_recorder::encode::deliver(m, &mut replayed) {
        Err(e) => Some(Err(e)),
        Ok(_) => replayed.taken.map(Ok),
    }
}

/// Timing replay: the schedule a recorded run actually had (see [`rig_sim::replay`]), with the
/// run's scenario. The schedule reads the log's messages as the replay flies.
pub fn recorded_schedule(path: &Path) -> Result<(Scenario, Replay)> {
    // The whole log is checked before anything flies: a replay must not fly a damaged schedule.
    let check = open_log(path)?;
    let scenario = logged_scenario(&check, path)?;
    // What `recorded` reads: every message of each.
    let schedule = [
        topic::PLANT_STATE.name(),
        topic::ROTOR_COMMAND.name(),
        topic::PLANT_ACTUATION.name(),
        topic::ATTITUDE_SETPOINT.name(),
    ];
    let thinned: Vec<String> = schedule.into_iter().filter(|t| scenario.log.max_rate_of(t).is_some()).collect();
    if !thinned.is_empty() {
        bail!(
            "{}: its scenario's [log] thins {}: a timing replay needs every one of their messages; \
             log the run without thinning them (`[log] topic_max_rate_hz` may thin the others)",
            path.display(),
            thinned.join(", ")
        );
    }
    let read = check.messages().finish()?;
    if read.state == LogState::Damaged {
        return Err(DamagedLog::new(path, &read).into());
    }
    drop(check);
    let step_ns = scenario.timing().step_ns;
    let messages = open_log(path)?.into_messages().filter_map(move |m| recorded(&m, step_ns));
    Ok((scenario, Replay::new(Box::new(messages), step_ns)))
}
