//! `rig report` and `rig recover`: a run's summary from its log alone, with the estimators the run
//! used live; and a killed recorder's file rewritten complete and indexed.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use rig_contract::msg::*;
use rig_contract::scenario::Scenario;
use rig_contract::sink::MessageSink;
use rig_contract::topic;
use rig_metrics::timing::TimingBuilder;
use rig_metrics::{RunEnd, Summary, SummaryBuilder};
use rig_recorder::read::{Log, Logged, read};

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
    pub cut_short: Option<String>,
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

fn feed(
    log: &Log,
    summary: &mut SummaryBuilder,
    timing: &mut TimingBuilder,
) -> Result<(Option<PlantState>, Option<String>)> {
    let mut last_state = None;
    let mut divergence = None;
    fn de<T: serde::de::DeserializeOwned>(m: &Logged) -> Result<T> {
        serde_json::from_slice(&m.data).with_context(|| format!("a `{}` message does not decode", m.topic))
    }
    for m in &log.messages {
        match m.topic.trim_start_matches('/') {
            topic::PLANT_STATE => {
                let s: PlantState = de(m)?;
                timing.sequence(topic::PLANT_STATE, s.header.seq);
                summary.plant_state(&s);
                last_state = Some(s);
            }
            topic::PLANT_ACTUATION => {
                let a: Actuation = de(m)?;
                timing.sequence(topic::PLANT_ACTUATION, a.header.seq);
                summary.actuation(&a);
                timing.actuation(&a);
            }
            topic::ROTOR_COMMAND => {
                let c: RotorCommand = de(m)?;
                timing.sequence(topic::ROTOR_COMMAND, c.header.seq);
                summary.rotor_command(&c);
            }
            topic::ATTITUDE_INTERNALS => {
                let i: AttitudeInternals = de(m)?;
                timing.sequence(topic::ATTITUDE_INTERNALS, i.header.seq);
                summary.attitude_internals(&i);
            }
            topic::POSITION_INTERNALS => {
                let i: PositionInternals = de(m)?;
                timing.sequence(topic::POSITION_INTERNALS, i.header.seq);
                summary.position_internals(&i);
            }
            topic::REFERENCE => {
                let r: Reference = de(m)?;
                timing.sequence(topic::REFERENCE, r.header.seq);
                summary.reference(&r);
            }
            topic::ESTIMATED_STATE => {
                let s: PlantState = de(m)?;
                timing.sequence(topic::ESTIMATED_STATE, s.header.seq);
                summary.estimated_state(&s);
            }
            topic::IMU => {
                let s: ImuSample = de(m)?;
                timing.sequence(topic::IMU, s.header.seq);
                summary.imu_sample(&s);
            }
            topic::POSITION_FIX => {
                let f: PositionFix = de(m)?;
                timing.sequence(topic::POSITION_FIX, f.header.seq);
                summary.position_fix(&f);
            }
            topic::ATTITUDE_SETPOINT => {
                let s: AttitudeSetpoint = de(m)?;
                timing.sequence(topic::ATTITUDE_SETPOINT, s.header.seq);
            }
            topic::EVENTS => {
                let v: serde_json::Value = de(m)?;
                let text = v["text"].as_str().unwrap_or_default();
                let role = v["role"].as_u64().and_then(|r| Role::from_u32(r as u32)).unwrap_or(Role::Launcher);
                let ev = RunEvent::new(
                    Header::default(),
                    role,
                    v["kind"].as_u64().unwrap_or(0) as u32,
                    v["level"].as_u64().unwrap_or(1) as u32,
                    text,
                );
                timing.run_event(&ev);
                if ev.kind == event_kind::DIVERGED {
                    divergence = Some(text.to_string());
                }
            }
            t if t.starts_with("timing/") => {
                let lt: LoopTiming = de(m)?;
                timing.sequence(t, lt.header.seq);
                timing.loop_timing(&lt);
            }
            t if t.starts_with("stats/") => {
                let st: MachineStats = de(m)?;
                timing.sequence(t, st.header.seq);
                timing.machine_stats(&st);
            }
            _ => {}
        }
    }
    Ok((last_state, divergence))
}

/// A log's bytes; refuses what is not a regular file (a device such as /dev/full reads forever).
fn read_log_file(path: &Path) -> Result<Vec<u8>> {
    let meta = std::fs::metadata(path).with_context(|| format!("cannot read {}", path.display()))?;
    if !meta.is_file() {
        bail!("{} is not a regular file (a log is a run's run.mcap)", path.display());
    }
    std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
}

/// The summary of a log.
pub fn report(path: &Path) -> Result<Report> {
    let bytes = read_log_file(path)?;
    let log = read(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let Some(run) = log.metadata.get(RUN_METADATA) else {
        bail!("{}: no `{RUN_METADATA}` metadata: not a rig log, or cut before its first chunk", path.display());
    };
    let scenario = Scenario::from_toml(
        run.get("scenario").map(String::as_str).unwrap_or_default(),
        &format!("{} (its scenario)", path.display()),
    )?;
    let mode = run.get("mode").cloned().unwrap_or_else(|| "sim".into());
    let t = scenario.timing();
    let mut summary = SummaryBuilder::new(&scenario);
    let mut timing = TimingBuilder::default();
    timing.set_period(Role::Plant, t.plant_period_ns);
    timing.set_period(Role::Attitude, t.attitude_period_ns);
    if let Some(p) = t.position_period_ns {
        timing.set_period(Role::Position, p);
    }
    let (last_state, divergence_event) = feed(&log, &mut summary, &mut timing)?;
    let end = match log.metadata.get(END_METADATA) {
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
    // `rig run --baseline`: each loop against the floor the log carries.
    if let Some(meta) = log.metadata.get(crate::baseline::BASELINE_METADATA)
        && let Some(floors) = crate::baseline::floors_from_metadata(meta)
            .with_context(|| format!("{}: `{}`", path.display(), crate::baseline::BASELINE_METADATA))?
    {
        s.baseline = s.timing.as_ref().map(|t| rig_metrics::baseline::compare(&floors, t));
    }
    Ok(Report { summary: s, finished: log.finished, cut_short: log.cut_short })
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

/// Draws the report's plots next to the log; returns the files.
pub fn plots(path: &Path) -> Result<Vec<std::path::PathBuf>> {
    let bytes = read_log_file(path)?;
    let log = read(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let slope = log
        .metadata
        .get(RUN_METADATA)
        .and_then(|m| m.get("scenario"))
        .and_then(|t| Scenario::from_toml(t, "log").ok())
        .as_ref()
        .and_then(pitch_slope);
    let dir = path.parent().unwrap_or(Path::new("."));
    crate::plots::draw(&log, dir, slope).with_context(|| format!("cannot draw the plots into {}", dir.display()))
}

/// Rewrites the readable part of a (killed recorder's) log as a complete, indexed file.
/// Returns the number of messages written.
pub fn recover(input: &Path, output: &Path) -> Result<usize> {
    let bytes = read_log_file(input)?;
    let log = read(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))?;
    let mut note = BTreeMap::new();
    note.insert("from".into(), input.display().to_string());
    note.insert("was_finished".into(), log.finished.to_string());
    note.insert("cut_short".into(), log.cut_short.clone().unwrap_or_default());
    write_log(&log, output, concat!("rig ", env!("CARGO_PKG_VERSION"), " (recovered)"), &[("rig.recovered", note)])?;
    Ok(log.messages.len())
}

/// Adds the metadata record `name` to a finished log (replacing one of that name): the log is
/// rewritten whole into a file beside it, which then replaces it, so no reader sees half a file.
/// An unfinished log (a killed recorder's) is left as it is: `rig recover` it first.
pub fn add_metadata(path: &Path, name: &str, entries: BTreeMap<String, String>) -> Result<()> {
    let bytes = read_log_file(path)?;
    let log = read(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    if !log.finished || log.cut_short.is_some() {
        bail!(
            "{} was not finished (was the recorder killed?): left as it is, without `{name}` (`rig recover` writes it complete)",
            path.display()
        );
    }
    let part = path.with_extension("mcap.part");
    if let Err(e) = write_log(&log, &part, concat!("rig ", env!("CARGO_PKG_VERSION")), &[(name, entries)]) {
        let _ = std::fs::remove_file(&part);
        return Err(e);
    }
    std::fs::rename(&part, path).with_context(|| format!("cannot replace {}", path.display()))
}

/// Writes `log` whole to `output`: its channels, messages and metadata, then the `extra` records
/// (which replace the log's records of the same name).
fn write_log(log: &Log, output: &Path, library: &str, extra: &[(&str, BTreeMap<String, String>)]) -> Result<()> {
    let file = std::fs::File::create(output).with_context(|| format!("cannot create {}", output.display()))?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .library(library)
        .create(std::io::BufWriter::new(file))
        .with_context(|| format!("cannot write {}", output.display()))?;
    let mut ids = BTreeMap::new();
    for c in &log.channels {
        let schema =
            if c.schema_name.is_empty() { 0 } else { w.add_schema(&c.schema_name, &c.schema_encoding, &c.schema)? };
        ids.insert(c.topic.clone(), w.add_channel(schema, &c.topic, &c.message_encoding, &BTreeMap::new())?);
    }
    for m in &log.messages {
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ids[&m.topic],
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            },
            &m.data,
        )?;
    }
    for (name, meta) in &log.metadata {
        if !extra.iter().any(|(n, _)| n == name) {
            w.write_metadata(&mcap::records::Metadata { name: name.clone(), metadata: meta.clone() })?;
        }
    }
    for (name, meta) in extra {
        w.write_metadata(&mcap::records::Metadata { name: name.to_string(), metadata: meta.clone() })?;
    }
    w.finish().with_context(|| format!("cannot finish {}", output.display()))?;
    Ok(())
}

/// `rig report --compare`: runs side by side in one table (Markdown) and overlaid plots, written
/// into `out`. Returns the table.
pub fn compare(logs: &[std::path::PathBuf], out: &Path) -> Result<String> {
    use std::fmt::Write as _;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut reports = vec![];
    let mut names = vec![];
    for l in logs {
        let r = report(l)?;
        names.push(format!(
            "{} ({})",
            r.summary.scenario,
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
    row(&mut t, "laws", &|s| format!("{} / {}", s.attitude_law, s.position_law.as_deref().unwrap_or("-")));
    let axes: std::collections::BTreeSet<String> =
        reports.iter().flat_map(|r| r.summary.axes.keys().cloned()).collect();
    for a in &axes {
        row(&mut t, &format!("{a} rms error"), &|s| {
            s.axes.get(a).map_or("-".into(), |m| format!("{:.5}", m.rms_error))
        });
        row(&mut t, &format!("{a} steady-state error"), &|s| {
            s.axes.get(a).map_or("-".into(), |m| format!("{:.5}", m.steady_state_error))
        });
        row(&mut t, &format!("{a} settling time (s)"), &|s| {
            s.axes.get(a).and_then(|m| m.settling_time_s).map_or("-".into(), |v| format!("{v:.3}"))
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
    std::fs::write(out.join("compare.md"), &t)
        .with_context(|| format!("cannot write {}", out.join("compare.md").display()))?;
    // Overlaid plots: x position and the pitch error of every run.
    let mut series = vec![];
    for (l, name) in logs.iter().zip(&names) {
        let bytes = read_log_file(l)?;
        let log = read(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", l.display()))?;
        let states: Vec<PlantState> = log.decode(topic::PLANT_STATE).map_err(|e| anyhow::anyhow!(e))?;
        let att: Vec<AttitudeInternals> = log.decode(topic::ATTITUDE_INTERNALS).map_err(|e| anyhow::anyhow!(e))?;
        series.push((name.clone(), states, att));
    }
    crate::plots::compare(&series, out)?;
    Ok(t)
}

/// A recorded run's schedule, built while it is flown from the log's messages in log order.
pub type Replay = rig_sim::replay::ReplaySchedule<Box<dyn Iterator<Item = Result<Recorded, String>>>>;
use rig_sim::replay::Recorded;

/// What timing replay needs of a logged message (`None`: a topic it does not use).
fn recorded(m: &Logged, step_ns: u64) -> Option<Result<Recorded, String>> {
    fn de<T: serde::de::DeserializeOwned>(m: &Logged) -> Result<T, String> {
        serde_json::from_slice(&m.data).map_err(|e| format!("a `{}` message does not decode: {e}", m.topic))
    }
    let topic = m.topic.trim_start_matches('/');
    Some(match topic {
        topic::PLANT_STATE => de::<PlantState>(m).map(|s| Recorded::State { seq: s.header.seq, step: s.step }),
        topic::ROTOR_COMMAND => de::<RotorCommand>(m).map(|c| Recorded::Command {
            seq: c.header.seq,
            input_step: c.source_state_sim_time_ns / step_ns,
            setpoint_seq: c.setpoint_seq,
        }),
        topic::PLANT_ACTUATION => match de::<Actuation>(m) {
            Ok(a) if a.effect_step == u64::MAX => return None,
            a => a.map(|a| Recorded::Actuation { cmd_seq: a.cmd_seq, effect_step: a.effect_step }),
        },
        topic::ATTITUDE_SETPOINT => de::<AttitudeSetpoint>(m).map(|sp| Recorded::Setpoint {
            seq: sp.header.seq,
            source_state_seq: sp.source_state_seq,
            stamp_step: sp.header.sim_time_ns / step_ns,
        }),
        _ => return None,
    })
}

/// Timing replay: the schedule a recorded run actually had (see [`rig_sim::replay`]), with the
/// run's scenario. The schedule reads the log's messages as the replay flies.
pub fn recorded_schedule(path: &Path) -> Result<(Scenario, Replay)> {
    let bytes = read_log_file(path)?;
    let log = read(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    drop(bytes);
    let run = log.metadata.get(RUN_METADATA).ok_or_else(|| anyhow::anyhow!("{}: not a rig log", path.display()))?;
    let scenario = Scenario::from_toml(
        run.get("scenario").map(String::as_str).unwrap_or_default(),
        &format!("{} (its scenario)", path.display()),
    )?;
    let step_ns = scenario.timing().step_ns;
    let messages = log.messages.into_iter().filter_map(move |m| recorded(&m, step_ns));
    Ok((scenario, Replay::new(Box::new(messages), step_ns)))
}
