//! The Foxglove / Lichtblick layout of a run: which panels a user sees when opening its log.
//!
//! [`for_run`] builds it from the run's scenario and the log's channels, so a panel exists only
//! for topics the log has (no `/timing/*` plots for a `rig sim` log, sensor plots only with
//! `[sensors]`, no rotor plots for the reduced plants) and the rotor plots carry this scenario's
//! bounds. The run writes it as `layout.json` beside `run.mcap` (and attaches it); [`for_log`]
//! rebuilds it from a log alone (`rig layout`). `layouts/` in the repository holds the general
//! ones, made by the same function (a test keeps them equal).
//!
//! What both viewers read (checked in Lichtblick 1.28.1, whose panels Foxglove's share):
//! - a panel's title from `foxglovePanelTitle` (Foxglove) and `lichtblickPanelTitle` (Lichtblick);
//! - plots on the log time (`timestampMethod: receiveTime`, which for an MCAP file is each
//!   message's `log_time`), fields by their Rust names (`/plant/state.position_m[0]`);
//! - a numeric "message path" (`"7000"`) as a horizontal reference line, and `minYValue` /
//!   `maxYValue` as the y range: the rotor bounds use both;
//! - axis titles from `xAxisLabel` / `yAxisLabel` (Lichtblick 1.28.1's `PlotConfig`,
//!   `panels/Plot/utils/config.ts`, drawn by `ChartRenderer.ts`); the units are in the panel
//!   titles too, for a viewer without them. Timing in µs from the recorder's
//!   `/viewer/timing_us/<process>` and `/viewer/actuation_us` (a Plot cannot scale a series);
//! - an x-axis path (`xAxisVal: custom`) whose values pair, by count, with the series' (the
//!   phase portrait). Lichtblick 1.28.1 (`panels/Plot/builders/CustomDatasetsBuilder.ts`) reads
//!   them two ways. From a file (a range source) `handleMessageRange` gives a batch of the x
//!   path's topic to the x axis and returns, so x and y on one topic draw nothing ("Mismatch in
//!   the number of elements"): [`for_run`] takes x from `/viewer/attitude_error` and y from
//!   `/viewer/phase`, one message each per `/attitude/internals` message. Live (no range source)
//!   `handlePlayerState` reads x and y from each frame's messages, where two topics a lagging
//!   client loses unequally pair different messages: [`for_live`] takes both from `/viewer/phase`;
//! - the 3D panel following `base_link`; transforms (`/tf`, `/tf_static`) are read by schema,
//!   scenes and poses only when their topic is listed visible.

use std::path::Path;

use anyhow::{Context, Result};
use rig_contract::catalogue::Topic;
use rig_contract::msg::Role;
use rig_contract::scenario::AttitudeLawConfig;
use rig_contract::scenario::{PlantConfig, Scenario};
use rig_contract::topic;
use rig_recorder::encode::{ACTUATION_US_TOPIC, ATTITUDE_ERROR_TOPIC, EVENTS_TOPIC, PHASE_TOPIC, timing_us_topic};
use serde_json::{Map, Value, json};

use crate::report;

/// The file name of a run's layout, in its folder and as the log's attachment.
pub const LAYOUT_FILE: &str = "layout.json";

/// Schema of the 3D scene (the vehicle drawn), shown in the 3D panel.
const SCENE_SCHEMA: &str = "foxglove.SceneUpdate";
/// Schema of the vehicle's pose, shown in the 3D panel as an arrow.
const POSE_SCHEMA: &str = "foxglove.PoseInFrame";
/// Schemas whose topics carry the frame tree the 3D panel needs.
const TRANSFORM_SCHEMAS: [&str; 2] = ["foxglove.FrameTransform", "foxglove.FrameTransforms"];
/// Schema of the run's log lines (the Log panel).
const LOG_SCHEMA: &str = "foxglove.Log";

/// Colours of the bound lines: the plots' series take the viewer's palette.
const BOUND_COLOUR: &str = "#d62728";
/// The phase portrait's switching line: a neutral grey that reads on both themes, apart from the
/// palette's colours of the trajectory.
const SWITCHING_LINE_COLOUR: &str = "#8c8c8c";
/// The x axis of every plot on the log time (the viewers count it from the log's start).
const TIME_AXIS: &str = "time (s)";

/// Where the layout is opened: what the phase portrait's XY pairing needs differs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Source {
    /// A recorded log: x and y from two topics of equal counts.
    File,
    /// A live run: x and y from one message.
    Live,
}

/// The layout for a run of `scenario` whose log has `channels` (`(topic, schema name)`, topics as
/// logged: `/plant/state`), opened from its file.
pub fn for_run(scenario: &Scenario, channels: &[(String, String)]) -> Value {
    layout(scenario, channels, Source::File)
}

/// The layout for watching a run of `scenario` live (`rig run --live`) whose channels are
/// `channels`: [`for_run`]'s, with the phase portrait's x and y from one message.
pub fn for_live(scenario: &Scenario, channels: &[(String, String)]) -> Value {
    layout(scenario, channels, Source::Live)
}

fn layout(scenario: &Scenario, channels: &[(String, String)], source: Source) -> Value {
    let log = Channels(channels);
    let mut panels = Panels::default();
    flight_panels(scenario, source, &log, &mut panels);
    sensor_panels(scenario, &log, &mut panels);
    battery_panels(scenario, &log, &mut panels);
    timing_panels(&log, &mut panels);
    let view = scene_panel(&log);
    let log_panel = log_panel(&log);

    let mut config = panels.config;
    // The event timeline under the flight's plots, on their time axis.
    let flight = match (grid(&panels.flight, 2), events_panel(&log)) {
        (Some(plots), Some(events)) => {
            config.insert(EVENTS_PANEL.into(), events);
            Some(split("column", plots, EVENTS_PANEL.into(), 90.0))
        }
        (plots, _) => plots,
    };
    let mut right = vec![];
    if let Some(view) = view {
        config.insert("3D!vehicle".into(), view);
        right.push(("3D!vehicle".into(), 45.0));
    }
    if let Some(timing) = grid(&panels.timing, 2) {
        right.push((timing, 35.0));
    }
    config.insert("RosOut!log".into(), log_panel);
    right.push(("RosOut!log".into(), 20.0));
    let right = weighted("column", right);
    let layout = match flight {
        Some(flight) => split("row", flight, right, 60.0),
        None => right,
    };
    json!({
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": { "speed": 1.0 },
        "layout": layout,
    })
}

/// The layout of the log at `path`: its channels from the summary (or, in a log whose recorder
/// did not finish it, from reading it through), its scenario from its `rig.run` metadata unless
/// `scenario` is given.
pub fn for_log(path: &Path, scenario: Option<Scenario>) -> Result<Value> {
    let log = report::open_log(path)?;
    let scenario = match scenario {
        Some(s) => s,
        None => report::logged_scenario(&log, path).with_context(|| {
            format!("{}: no scenario for its layout (give one with --scenario FILE)", path.display())
        })?,
    };
    let mut messages = log.messages();
    if log.outline().summary.is_none() {
        // Channels are defined as the messages come: read it all.
        messages.by_ref().for_each(drop);
    }
    let mut channels: Vec<(String, String)> =
        messages.channels().map(|c| (c.topic.clone(), c.schema_name.clone())).collect();
    channels.sort();
    Ok(for_run(&scenario, &channels))
}

/// The log's channels.
struct Channels<'a>(&'a [(String, String)]);

impl Channels<'_> {
    /// The logged name of `topic` (`/plant/state`), if the log has it.
    fn topic<T>(&self, topic: Topic<T>) -> Option<String> {
        let name = format!("/{}", topic.name());
        self.0.iter().any(|(t, _)| *t == name).then_some(name)
    }

    /// `name` (a derived topic, `/viewer/attitude_error`), if the log has it.
    fn named(&self, name: &str) -> Option<String> {
        self.0.iter().any(|(t, _)| t == name).then(|| name.to_string())
    }

    /// Topics whose schema is one of `schemas`, in the log's order.
    fn with_schema(&self, schemas: &[&str]) -> Vec<&str> {
        self.0.iter().filter(|(_, s)| schemas.contains(&s.as_str())).map(|(t, _)| t.as_str()).collect()
    }
}

/// Panels made so far: their configurations, and their ids by where they go.
#[derive(Default)]
struct Panels {
    config: Map<String, Value>,
    /// The flight: states, references, rotors, surfaces, sensors.
    flight: Vec<String>,
    /// The loops' timing (realtime logs).
    timing: Vec<String>,
}

impl Panels {
    /// Adds a plot with `series` (none: no panel, its topics are not in the log).
    fn plot(&mut self, timing: bool, id: &str, plot: Plot) {
        if plot.paths.iter().all(|p| p.reference) {
            return;
        }
        let id = format!("Plot!{id}");
        self.config.insert(id.clone(), plot.into_json());
        let place = if timing { &mut self.timing } else { &mut self.flight };
        place.push(id);
    }
}

/// One series of a plot: a message path, or a constant (a reference line).
struct Series {
    value: String,
    label: String,
    reference: bool,
    /// Its own colour (else the viewer's palette; reference lines take [`BOUND_COLOUR`]).
    colour: Option<&'static str>,
}

/// A Plot panel's configuration, built up.
struct Plot {
    title: String,
    paths: Vec<Series>,
    /// `[min, max]` of the y axis, when it is fixed.
    y_range: Option<[f64; 2]>,
    /// The x-axis path of an XY plot (values paired by count with the series').
    x_path: Option<String>,
    /// The axes' titles, with their units.
    x_label: String,
    y_label: String,
}

impl Plot {
    /// A plot on the log time whose values read in `y_label` (`"position (m)"`).
    fn new(title: impl Into<String>, y_label: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            paths: vec![],
            y_range: None,
            x_path: None,
            x_label: TIME_AXIS.into(),
            y_label: y_label.into(),
        }
    }

    /// Adds `field` of `topic` (`position_m[0]`) when the log has the topic.
    fn series(mut self, topic: &Option<String>, field: &str, label: impl Into<String>) -> Self {
        if let Some(topic) = topic {
            let value = format!("{topic}.{field}");
            self.paths.push(Series { value, label: label.into(), reference: false, colour: None });
        }
        self
    }

    /// A horizontal line at `value`.
    fn reference_line(mut self, value: f64, label: impl Into<String>) -> Self {
        let value = format!("{value}");
        self.paths.push(Series { value, label: label.into(), reference: true, colour: Some(BOUND_COLOUR) });
        self
    }

    fn into_json(self) -> Value {
        let legend = legend_width(self.paths.iter().map(|p| p.label.as_str()));
        let paths: Vec<Value> = self
            .paths
            .into_iter()
            .map(|p| {
                let mut v = json!({
                    "value": p.value,
                    "enabled": true,
                    "timestampMethod": "receiveTime",
                    "label": p.label,
                });
                if let Some(colour) = p.colour {
                    v["color"] = colour.into();
                }
                v
            })
            .collect();
        let mut v = json!({
            "foxglovePanelTitle": self.title,
            "lichtblickPanelTitle": self.title,
            "paths": paths,
            "showLegend": true,
            // Beside the plot: a floating legend covers the first second of each transient, and one
            // on top takes 240 px of height (Lichtblick's default `sidebarDimension`), all of a
            // small panel's (seen in its screenshots). Sized to the longest label.
            "legendDisplay": "left",
            "sidebarDimension": legend,
            "showXAxisLabels": true,
            "showYAxisLabels": true,
            "xAxisLabel": self.x_label,
            "yAxisLabel": self.y_label,
            "isSynced": true,
            "xAxisVal": "timestamp",
        });
        if let Some([min, max]) = self.y_range {
            v["minYValue"] = min.into();
            v["maxYValue"] = max.into();
        }
        if let Some(x) = self.x_path {
            v["xAxisVal"] = "custom".into();
            v["xAxisPath"] = json!({ "value": x, "enabled": true });
            // An XY plot of the whole run: not synced to the time plots' x range.
            v["isSynced"] = false.into();
        }
        v
    }
}

const XYZ: [&str; 3] = ["x", "y", "z"];
const AXES: [&str; 3] = ["roll", "pitch", "yaw"];

/// States against references, rotors, sliding surfaces and the phase portrait, as the plant
/// kind has them.
fn flight_panels(s: &Scenario, source: Source, log: &Channels, panels: &mut Panels) {
    let state = log.topic(topic::PLANT_STATE);
    let reference = log.topic(topic::REFERENCE);
    let setpoint = log.topic(topic::ATTITUDE_SETPOINT);
    let attitude = log.topic(topic::ATTITUDE_INTERNALS);
    let position = log.topic(topic::POSITION_INTERNALS);
    match &s.plant {
        PlantConfig::Quadrotor(plant) => {
            let mut p = Plot::new("Position vs reference (m)", "position (m)");
            for (i, axis) in XYZ.iter().enumerate() {
                p = p.series(&state, &format!("position_m[{i}]"), *axis).series(
                    &reference,
                    &format!("position_m[{i}]"),
                    format!("{axis} ref"),
                );
            }
            panels.plot(false, "position", p);
            let mut p = Plot::new("Euler angles vs setpoints (rad)", "angle (rad)");
            for (i, axis) in AXES.iter().enumerate() {
                p = p.series(&state, &format!("euler_rad[{i}]"), *axis).series(
                    &setpoint,
                    &format!("euler_ref_rad[{i}]"),
                    format!("{axis} ref"),
                );
            }
            panels.plot(false, "euler", p);
            rotor_panels(s.nominal_or_thesis().rotor_max_rpm, plant.rotor_max_rpm, log, panels);
            // s = a e + e_dot: rad/s for the attitude axes, m/s for the position axes.
            let mut p = Plot::new("Sliding surfaces s (rad/s, m/s)", "s (rad/s, m/s)");
            for axis in AXES {
                p = p.series(&attitude, &format!("{axis}.s"), axis);
            }
            for axis in XYZ {
                p = p.series(&position, &format!("{axis}.s"), axis);
            }
            panels.plot(false, "surfaces", p);
            phase_portrait(s, source, "pitch", &attitude, log, panels);
        }
        PlantConfig::SingleAxis(plant) => {
            let (axis, i) = (plant.axis.name(), plant.axis.index());
            let p = Plot::new(format!("{axis} vs setpoint (rad)"), "angle (rad)")
                .series(&state, &format!("euler_rad[{i}]"), axis)
                .series(&setpoint, &format!("euler_ref_rad[{i}]"), format!("{axis} ref"));
            panels.plot(false, "angle", p);
            let input = if plant.axis.index() == 2 { "u (N m)" } else { "u (N)" };
            control_panels(s, source, axis, ("s (rad/s)", input), &attitude, log, panels);
        }
        PlantConfig::Example(_) => {
            // The example's x is the state's position_m[0]; its scalar reference the reference's;
            // its law's internals fill the first axis slot (`roll`).
            let p = Plot::new("x vs reference (dimensionless)", "x").series(&state, "position_m[0]", "x").series(
                &reference,
                "position_m[0]",
                "x ref",
            );
            panels.plot(false, "x", p);
            control_panels(s, source, "roll", ("s = e", "u"), &attitude, log, panels);
        }
    }
}

/// A reduced plant's law on its one coordinate: surface and input (`(surface, input)`: their
/// labels, with units), phase portrait.
fn control_panels(
    s: &Scenario,
    source: Source,
    axis: &str,
    (surface, input): (&str, &str),
    attitude: &Option<String>,
    log: &Channels,
    panels: &mut Panels,
) {
    let p = Plot::new(format!("Sliding surface {surface} and control input {input}"), format!("{surface}, {input}"))
        .series(attitude, &format!("{axis}.s"), surface)
        .series(attitude, &format!("{axis}.u"), input);
    panels.plot(false, "control", p);
    phase_portrait(s, source, axis, attitude, log, panels);
}

/// The error's rate against the error on one axis, with the law's switching line `s = 0`.
///
/// In a log with `/viewer/phase` (one message per `/attitude/internals` message): y is its
/// `e_dot`, and the line its `e_dot_on_s0` (`-a e` at each sample's `e`: collinear points, so the
/// line spans the trajectory's `e`), drawn in grey when a law of the run has a surface
/// `s = a e + e_dot` (the sliding-mode laws; a PID has none). x is `/viewer/attitude_error`'s
/// `e` from a file, `/viewer/phase`'s own `e` live (see the module's notes on Lichtblick's XY
/// plot). Older logs: `e_dot` from the internals against `/viewer/attitude_error`, or fields of
/// one message (which Foxglove draws and Lichtblick does not).
fn phase_portrait(
    s: &Scenario,
    source: Source,
    axis: &str,
    attitude: &Option<String>,
    log: &Channels,
    panels: &mut Panels,
) {
    let example = matches!(s.plant, PlantConfig::Example(_));
    let (e_unit, e_dot_unit) = if example { ("", " (1/s)") } else { (" (rad)", " (rad/s)") };
    let mut p = Plot::new(format!("Phase portrait, {axis} (e_dot vs e)"), format!("{axis} e_dot{e_dot_unit}"));
    p.x_label = format!("{axis} e{e_unit}");
    let component = match axis {
        "roll" => "x",
        "pitch" => "y",
        _ => "z",
    };
    let phase = log.named(PHASE_TOPIC).filter(|_| attitude.is_some());
    let errors = log.named(ATTITUDE_ERROR_TOPIC).filter(|_| attitude.is_some());
    if let Some(phase_topic) = &phase {
        p = p.series(&phase, &format!("{axis}.e_dot"), format!("{axis} e_dot{e_dot_unit}"));
        if has_a_sliding_surface(s) {
            p = p.series(&phase, &format!("{axis}.e_dot_on_s0"), "switching line s = 0 (e_dot = -a e)");
            if let Some(line) = p.paths.last_mut() {
                line.colour = Some(SWITCHING_LINE_COLOUR);
            }
        }
        p.x_path = match (source, &errors) {
            (Source::File, Some(errors)) => Some(format!("{errors}.{component}")),
            _ => Some(format!("{phase_topic}.{axis}.e")),
        };
    } else {
        p = p.series(attitude, &format!("{axis}.e_dot"), format!("{axis} e_dot{e_dot_unit}"));
        p.x_path = match &errors {
            Some(errors) => Some(format!("{errors}.{component}")),
            None => attitude.as_ref().map(|t| format!("{t}.{axis}.e")),
        };
    }
    panels.plot(false, "phase", p);
}

/// Whether a law the run flies (its own, or one a `controller` event switches to) has a sliding
/// surface `s = a e + e_dot`, whose `s = 0` line the phase portrait draws: the thesis's sliding-mode
/// laws. A PID reports `s = 0`; the example plant's law takes `s = e`; a plug-in's is its own.
fn has_a_sliding_surface(s: &Scenario) -> bool {
    let sliding = |law: &AttitudeLawConfig| {
        !matches!(
            law,
            AttitudeLawConfig::Pid(_)
                | AttitudeLawConfig::ExampleSign(_)
                | AttitudeLawConfig::ExamplePid(_)
                | AttitudeLawConfig::Plugin(_)
        )
    };
    // A scenario whose events do not build is refused before a run; its layout shows its own law.
    let stages = s.controller_stages().unwrap_or_default();
    sliding(&s.attitude.law) || stages.iter().any(|stage| sliding(&stage.scenario.attitude.law))
}

/// Rotor speeds as applied and as demanded, with the bounds: the lower 0, the upper the
/// controller's mixer clamps to (`[nominal] rotor_max_rpm`) and the plant's own when it differs.
fn rotor_panels(command_max_rpm: f64, plant_max_rpm: f64, log: &Channels, panels: &mut Panels) {
    let command = log.topic(topic::ROTOR_COMMAND);
    let bounds = |mut p: Plot| {
        p = p
            .reference_line(0.0, "lower bound 0")
            .reference_line(command_max_rpm, format!("upper bound {command_max_rpm}"));
        if plant_max_rpm != command_max_rpm {
            p = p.reference_line(plant_max_rpm, format!("plant's bound {plant_max_rpm}"));
        }
        p
    };
    let top = command_max_rpm.max(plant_max_rpm);
    let mut p = Plot::new(format!("Rotor speeds (RPM, bounds 0 and {command_max_rpm})"), "rotor speed (RPM)");
    for i in 0..4 {
        p = p.series(&command, &format!("rotor_rpm[{i}]"), format!("rotor {}", i + 1));
    }
    // The bounds a little inside the panel's edges: a rotor at a bound runs along the red line.
    p.y_range = Some([-0.05 * top, 1.05 * top]);
    panels.plot(false, "rotors", bounds(p));
    let mut p = Plot::new("Rotor demand before the clamp (RPM)", "rotor speed (RPM)");
    for i in 0..4 {
        p = p.series(&command, &format!("rotor_rpm_unclamped[{i}]"), format!("rotor {}", i + 1));
    }
    panels.plot(false, "rotor_demand", bounds(p));
}

/// The estimate the loops fly on against the truth, and the sensors' readings (`[sensors]`).
fn sensor_panels(s: &Scenario, log: &Channels, panels: &mut Panels) {
    if s.sensors.is_none() {
        return;
    }
    let state = log.topic(topic::PLANT_STATE);
    let estimate = log.topic(topic::ESTIMATED_STATE);
    let imu = log.topic(topic::IMU);
    let fix = log.topic(topic::POSITION_FIX);
    let quadrotor = matches!(s.plant, PlantConfig::Quadrotor(_));
    let angles: Vec<usize> = match &s.plant {
        PlantConfig::Quadrotor(_) => vec![0, 1, 2],
        PlantConfig::SingleAxis(p) => vec![p.axis.index()],
        PlantConfig::Example(_) => vec![],
    };
    let mut p = Plot::new("Attitude estimate vs truth (rad)", "angle (rad)");
    for &i in &angles {
        p = p.series(&state, &format!("euler_rad[{i}]"), AXES[i]).series(
            &estimate,
            &format!("euler_rad[{i}]"),
            format!("{} estimate", AXES[i]),
        );
    }
    if estimate.is_some() {
        panels.plot(false, "attitude_estimate", p);
    }
    let mut p = Plot::new("Body rates: gyro vs truth (rad/s)", "body rate (rad/s)");
    for &i in &angles {
        p = p.series(&state, &format!("body_rate_rad_s[{i}]"), AXES[i]).series(
            &imu,
            &format!("gyro_rad_s[{i}]"),
            format!("{} gyro", AXES[i]),
        );
    }
    if imu.is_some() {
        panels.plot(false, "gyro", p);
    }
    let axes = if quadrotor { 3 } else { 1 };
    let mut p = Plot::new("Position: fix and estimate vs truth (m)", "position (m)");
    for (i, axis) in XYZ.iter().enumerate().take(axes) {
        p = p
            .series(&state, &format!("position_m[{i}]"), *axis)
            .series(&estimate, &format!("position_m[{i}]"), format!("{axis} estimate"))
            .series(&fix, &format!("position_m[{i}]"), format!("{axis} fix"));
    }
    if quadrotor && (fix.is_some() || estimate.is_some()) {
        panels.plot(false, "position_estimate", p);
    }
}

/// The pack (`[battery]`): its voltages, and its charge beside the rotors' reachable speed, both
/// fractions (the sag's effect: docs/decisions/0038-battery.md).
fn battery_panels(s: &Scenario, log: &Channels, panels: &mut Panels) {
    let battery = log.topic(topic::BATTERY).filter(|_| s.battery.is_some());
    let p = Plot::new("Battery voltage (V)", "voltage (V)").series(&battery, "voltage_v", "terminal (V)").series(
        &battery,
        "open_circuit_v",
        "open circuit (V)",
    );
    panels.plot(false, "battery_voltage", p);
    let mut p = Plot::new("Battery charge and reachable rotor speed (fraction)", "fraction (0-1)")
        .series(&battery, "state_of_charge", "state of charge")
        .series(&battery, "rotor_speed_fraction", "reachable speed / rotor_max_rpm");
    p.y_range = Some([0.0, 1.05]);
    panels.plot(false, "battery_charge", p);
}

/// The loops' timing, one series per process that logged `timing/<process>` (realtime logs): in
/// µs from the recorder's `/viewer/timing_us/<process>` when the log has it for every process
/// (older logs: the ns fields themselves).
fn timing_panels(log: &Channels, panels: &mut Panels) {
    let prefix = format!("/{}/", topic::TIMING.base());
    let roles: Vec<&str> = log.0.iter().filter_map(|(t, _)| t.strip_prefix(&prefix)).collect();
    if roles.is_empty() {
        return;
    }
    let micros: Option<Vec<(Option<String>, &str)>> = roles
        .iter()
        .map(|role| {
            let r = Role::ALL.into_iter().find(|r| r.name() == *role)?;
            log.named(timing_us_topic(r)).map(|t| (Some(t), *role))
        })
        .collect();
    let ns: Vec<(Option<String>, &str)> = roles.iter().map(|r| (Some(format!("{prefix}{r}")), *r)).collect();
    // `(title, y axis)`: the axis title short, as a vertical axis has room for.
    let plot = |processes: &[(Option<String>, &str)], (title, axis): (&str, &str), unit: &str, field: &str| {
        let p = Plot::new(format!("{title} ({unit})"), format!("{axis} ({unit})"));
        processes.iter().fold(p, |p, (topic, role)| p.series(topic, field, short_name(role)))
    };
    let (wake, compute, slack) =
        (("Wake latency", "wake latency"), ("Compute time", "compute"), ("Slack to the deadline", "slack"));
    match &micros {
        Some(us) => {
            panels.plot(true, "wake_latency", plot(us, wake, "µs", "wake_latency_us"));
            panels.plot(true, "compute", plot(us, compute, "µs", "compute_us"));
            panels.plot(true, "slack", plot(us, slack, "µs", "slack_us"));
            panels.plot(true, "jitter", plot(us, ("Period jitter", "jitter"), "µs", "period_jitter_us"));
        }
        None => {
            panels.plot(true, "wake_latency", plot(&ns, wake, "ns", "wake_latency_ns"));
            panels.plot(true, "compute", plot(&ns, compute, "ns", "compute_ns"));
            panels.plot(true, "slack", plot(&ns, slack, "ns", "slack_ns"));
        }
    }
    // The same field in both: from the µs copy when the log has it, so a live client subscribes
    // to no ns timing topic.
    let misses = micros
        .as_ref()
        .unwrap_or(&ns)
        .iter()
        .fold(Plot::new("Deadline misses (total)", "misses (count)"), |p, (topic, role)| {
            p.series(topic, "misses_total", short_name(role))
        });
    panels.plot(true, "misses", misses);
    let title = "Sensor-to-actuator latency";
    let latency = match log.named(ACTUATION_US_TOPIC) {
        Some(t) => Plot::new(format!("{title} (µs)"), "latency (µs)").series(&Some(t), "latency_us", "in effect"),
        None => Plot::new(format!("{title} (ns)"), "latency (ns)").series(
            &log.topic(topic::PLANT_ACTUATION),
            "latency_ns",
            "in effect",
        ),
    };
    panels.plot(true, "actuation_latency", latency);
}

/// The 3D panel following the vehicle, when the log has its frame tree.
fn scene_panel(log: &Channels) -> Option<Value> {
    log.with_schema(&TRANSFORM_SCHEMAS).first()?;
    let mut topics = Map::new();
    for t in log.with_schema(&[SCENE_SCHEMA, POSE_SCHEMA]) {
        topics.insert(t.to_string(), json!({ "visible": true }));
    }
    let title = "Vehicle (3D, following base_link)";
    // Per frame (`frame:<id>`, as the viewers key them): the rotor frames' axes sit on the arms
    // and would hide the thrust arrows, the vehicle's own axes sit over its hub (seen in the
    // viewer check's screenshots), and the world frame's link to the vehicle reads as a trail; the
    // Transforms entry of the panel's settings shows them again.
    let mut frames = Map::new();
    for i in 0..4 {
        frames.insert(format!("frame:{}", rig_recorder::scene::rotor_frame(i)), json!({ "visible": false }));
    }
    frames.insert(format!("frame:{}", rig_recorder::scene::WORLD_FRAME), json!({ "visible": false }));
    frames.insert(format!("frame:{}", rig_recorder::scene::VEHICLE_FRAME), json!({ "visible": false }));
    Some(json!({
        "foxglovePanelTitle": title,
        "lichtblickPanelTitle": title,
        // The camera follows the position only: the vehicle's attitude shows against the grid,
        // and its motion against the grid, which stays in the world frame. No `followTf`: the
        // viewers follow `base_link` by default (the first of REP-105's frames present,
        // Lichtblick's `TransformTree.getDefaultFollowFrameId`), and a `followTf` set logs "Frame
        // base_link not found" each time the panel clears before the log's first transform is
        // read (`CameraStateSettings.ts`), which a viewer does on opening a file.
        "followMode": "follow-position",
        // Frame names would cover the vehicle (the rotor frames sit on its arms). The viewers
        // read the labels' switch under `scene.transforms`, not a top-level `transforms`.
        "scene": { "transforms": { "showLabel": false } },
        "transforms": frames,
        "topics": topics,
        "layers": {
            "grid": {
                "visible": true,
                "frameLocked": true,
                "frameId": rig_recorder::scene::WORLD_FRAME,
                "label": "Grid",
                "instanceId": "grid",
                "layerId": "foxglove.Grid",
                "size": 20,
                "divisions": 20,
                "position": [0, 0, 0],
                "rotation": [0, 0, 0],
                "order": 1,
            }
        },
        "cameraState": {
            "distance": 3,
            "perspective": true,
            "phi": 60,
            "thetaOffset": 45,
            "targetOffset": [0, 0, 0],
            "target": [0, 0, 0],
            "targetOrientation": [0, 0, 0, 1],
            "fovy": 45,
            "near": 0.05,
            "far": 5000,
        },
    }))
}

/// The event timeline's panel id.
const EVENTS_PANEL: &str = "StateTransitions!events";

/// The events marked on the plots (decision 0039): the viewers' Plot panel takes no annotations,
/// so a State Transitions panel draws `/viewer/events` (one short label per run-log event, at the
/// time it started) as labelled segments on the plots' time axis, its x range synced with theirs
/// (`isSynced`, Lichtblick 1.28.1's `StateTransitionConfig` in
/// `packages/suite-base/src/panels/StateTransitions/types.ts`).
fn events_panel(log: &Channels) -> Option<Value> {
    let topic = log.named(EVENTS_TOPIC)?;
    let title = "Events (as the run log tells them)";
    Some(json!({
        "foxglovePanelTitle": title,
        "lichtblickPanelTitle": title,
        "paths": [{
            "value": format!("{topic}.message"),
            "label": "event",
            "enabled": true,
            "timestampMethod": "receiveTime",
        }],
        "isSynced": true,
        "showPoints": true,
        "xAxisLabel": TIME_AXIS,
    }))
}

/// The Log panel: the run's events and the recorder's notes. Always there (a run without events
/// shows an empty log, which is what happened); on the log's `foxglove.Log` topic.
fn log_panel(log: &Channels) -> Value {
    let logs = log.with_schema(&[LOG_SCHEMA]);
    // The run log itself, not the event timeline's labels (also `foxglove.Log`).
    let topic = logs
        .iter()
        .copied()
        .find(|t| *t == rig_recorder::encode::LOG_TOPIC)
        .or_else(|| logs.iter().copied().find(|t| *t != EVENTS_TOPIC))
        .unwrap_or(rig_recorder::encode::LOG_TOPIC);
    let title = "Run log (events)";
    json!({
        "foxglovePanelTitle": title,
        "lichtblickPanelTitle": title,
        "searchTerms": [],
        "minLogLevel": 1,
        "topicToRender": topic,
    })
}

/// `first` and `second` side by side (`row`) or stacked (`column`), `first` taking `percent`.
fn split(direction: &str, first: Value, second: Value, percent: f64) -> Value {
    json!({ "direction": direction, "first": first, "second": second, "splitPercentage": percent })
}

/// `items` (a panel id or a subtree, with its weight) one after another in `direction`.
fn weighted(direction: &str, mut items: Vec<(Value, f64)>) -> Value {
    let (first, weight) = items.remove(0);
    if items.is_empty() {
        return first;
    }
    let rest: f64 = items.iter().map(|(_, w)| w).sum();
    let percent = (100.0 * weight / (weight + rest)).round();
    split(direction, first, weighted(direction, items), percent)
}

/// `ids` in rows of `columns` panels, each the same size (`None` for no panels).
fn grid(ids: &[String], columns: usize) -> Option<Value> {
    let rows: Vec<(Value, f64)> = ids
        .chunks(columns)
        .map(|row| (weighted("row", row.iter().map(|id| (Value::from(id.as_str()), 1.0)).collect()), 1.0))
        .collect();
    (!rows.is_empty()).then(|| weighted("column", rows))
}

/// Width (px) of a plot's side legend: room for its longest label at Lichtblick's legend font
/// (about 7 px a character) beside the colour swatch, between 90 and 170 px.
fn legend_width<'a>(labels: impl Iterator<Item = &'a str>) -> u32 {
    let longest = labels.map(|l| l.chars().count()).max().unwrap_or(0) as u32;
    // About 8.5 px a character in Lichtblick 1.28.1's legend, and 44 px of swatch and margins
    // (measured on its screenshots: 7 px a character cut "roll setpoint" to "roll setpoi").
    (44 + 17 * longest / 2).clamp(90, 170)
}

/// A process's name in a legend, as short as a small tile's legend has room for: the loops
/// without their `-ctl`.
fn short_name(role: &str) -> &str {
    role.strip_suffix("-ctl").unwrap_or(role)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_contract::catalogue::{Message, TopicVisitor};
    use rig_contract::msg::Role;

    fn scenario(file: &str) -> Scenario {
        let path = format!("{}/../scenarios/{file}", env!("CARGO_MANIFEST_DIR"));
        Scenario::load(Path::new(&path)).unwrap()
    }

    struct SchemaName;
    impl TopicVisitor for SchemaName {
        type Output = &'static str;
        fn visit<T: Message>(self, _: Topic<T>) -> &'static str {
            T::SCHEMA_NAME
        }
    }

    /// The channels a log of `s` has: every recorded topic its processes publish (the timing
    /// of each process in realtime), the sensors' with `[sensors]`, and the Foxglove topics.
    fn channels_of_a_run(s: &Scenario, realtime: bool) -> Vec<(String, String)> {
        let mut topics = vec![];
        for name in topic::RECORDED {
            match name.strip_suffix("/<role>") {
                // Every process logs its cycles and machine figures in realtime only.
                Some(family) if realtime => {
                    topics.extend(
                        [Role::Plant, Role::Attitude, Role::Position, Role::Recorder]
                            .map(|r| format!("{family}/{}", r.name())),
                    );
                }
                Some(_) => {}
                None => topics.push(name.to_string()),
            }
        }
        let sensors = [topic::ESTIMATED_STATE.name(), topic::IMU.name(), topic::POSITION_FIX.name()];
        let other = [topic::CLOCK_OFFSET.name()];
        topics.retain(|t| (s.sensors.is_some() || !sensors.contains(t)) && !other.contains(t));
        topics.retain(|t| s.battery.is_some() || *t != topic::BATTERY.name());
        let mut channels: Vec<(String, String)> =
            topics.iter().map(|t| (format!("/{t}"), topic::visit(t, SchemaName).unwrap().to_string())).collect();
        for (t, schema) in [
            (rig_recorder::scene::TF_TOPIC, "foxglove.FrameTransform"),
            (rig_recorder::scene::TF_STATIC_TOPIC, "foxglove.FrameTransforms"),
            (rig_recorder::scene::POSE_TOPIC, POSE_SCHEMA),
            (rig_recorder::scene::SCENE_TOPIC, SCENE_SCHEMA),
            // Before the run log: the Log panel must pick `/log` all the same.
            (EVENTS_TOPIC, LOG_SCHEMA),
            ("/log", LOG_SCHEMA),
            (ATTITUDE_ERROR_TOPIC, "foxglove.Vector3"),
            (PHASE_TOPIC, "rig.ViewerPhase"),
            (ACTUATION_US_TOPIC, "rig.ViewerActuation"),
        ] {
            channels.push((t.into(), schema.into()));
        }
        // The recorder's µs copy of each process's timing.
        let timing = format!("/{}/", topic::TIMING.base());
        let roles: Vec<Role> = channels
            .iter()
            .filter_map(|(t, _)| Role::ALL.into_iter().find(|r| t.strip_prefix(&timing) == Some(r.name())))
            .collect();
        channels.extend(roles.into_iter().map(|r| (timing_us_topic(r).to_string(), "rig.ViewerTiming".to_string())));
        channels
    }

    /// Every panel of a layout: `(id, config)`.
    fn panels(layout: &Value) -> Vec<(&String, &Value)> {
        layout["configById"].as_object().unwrap().iter().collect()
    }

    /// The topics a layout's panels read (plot paths, the x-axis path, 3D topics, the Log panel).
    fn topics_read(layout: &Value) -> Vec<String> {
        let mut topics = vec![];
        for (_, p) in panels(layout) {
            let paths = p["paths"].as_array().into_iter().flatten().chain(p.get("xAxisPath"));
            for v in paths.filter_map(|p| p["value"].as_str()) {
                if v.parse::<f64>().is_err() {
                    topics.push(v.split('.').next().unwrap().to_string());
                }
            }
            topics.extend(p["topics"].as_object().into_iter().flat_map(|t| t.keys().cloned()));
            topics.extend(p["topicToRender"].as_str().map(String::from));
        }
        topics
    }

    /// Panel ids the mosaic places.
    fn placed(node: &Value, out: &mut Vec<String>) {
        match node {
            Value::String(id) => out.push(id.clone()),
            Value::Object(o) => {
                placed(&o["first"], out);
                placed(&o["second"], out);
            }
            _ => panic!("a mosaic node is a panel id or a split: {node}"),
        }
    }

    #[test]
    fn every_panel_has_both_titles_and_is_placed() {
        for (file, realtime) in [("default.toml", true), ("default.toml", false), ("sensors-mocap.toml", true)] {
            let s = scenario(file);
            let layout = for_run(&s, &channels_of_a_run(&s, realtime));
            let mut ids = vec![];
            placed(&layout["layout"], &mut ids);
            let mut configured: Vec<String> = panels(&layout).iter().map(|(id, _)| id.to_string()).collect();
            ids.sort();
            configured.sort();
            assert_eq!(ids, configured, "{file}: every configured panel is placed once");
            for (id, p) in panels(&layout) {
                let title = p["foxglovePanelTitle"].as_str().unwrap_or_else(|| panic!("{id}: no foxglovePanelTitle"));
                assert!(!title.is_empty());
                assert_eq!(p["lichtblickPanelTitle"].as_str(), Some(title), "{id}");
                assert!(p.get("title").is_none(), "{id}: `title` is read by neither viewer");
            }
        }
    }

    #[test]
    fn no_panel_reads_a_topic_the_log_lacks() {
        let cases = [
            ("default.toml", true),
            ("default.toml", false),
            ("sensors-mocap.toml", false),
            ("sensors-gps.toml", true),
            ("ch4-sign-exact.toml", false),
            ("example-table-4.1-pid.toml", false),
        ];
        for (file, realtime) in cases {
            let s = scenario(file);
            let channels = channels_of_a_run(&s, realtime);
            let layout = for_run(&s, &channels);
            for t in topics_read(&layout) {
                assert!(channels.iter().any(|(c, _)| *c == t), "{file} (realtime {realtime}): a panel reads {t}");
            }
            // Fewer channels, fewer panels: a log with the state alone gets its plot and the log.
            let few = [("/plant/state".to_string(), "rig.PlantState".to_string())];
            let layout = for_run(&s, &few);
            for t in topics_read(&layout) {
                assert!(t == "/plant/state" || t == "/log", "{file}: reads {t} from a log with only /plant/state");
            }
        }
    }

    #[test]
    fn timing_and_sensor_panels_only_where_the_log_has_them() {
        let s = scenario("default.toml");
        let has = |layout: &Value, id: &str| layout["configById"].get(id).is_some();
        let realtime = for_run(&s, &channels_of_a_run(&s, true));
        let sim = for_run(&s, &channels_of_a_run(&s, false));
        assert!(has(&realtime, "Plot!wake_latency") && has(&realtime, "Plot!misses"));
        assert!(!has(&sim, "Plot!wake_latency") && !has(&sim, "Plot!misses"));
        assert!(!has(&realtime, "Plot!attitude_estimate"));
        let paths = realtime["configById"]["Plot!wake_latency"]["paths"].as_array().unwrap().len();
        assert_eq!(paths, 4, "one series per process with timing");
        let sensors = scenario("sensors-mocap.toml");
        let layout = for_run(&sensors, &channels_of_a_run(&sensors, false));
        assert!(has(&layout, "Plot!attitude_estimate") && has(&layout, "Plot!position_estimate"));
        // The reduced plants: no rotors, no position; their own coordinate.
        let single = scenario("ch4-sign-exact.toml");
        let layout = for_run(&single, &channels_of_a_run(&single, false));
        assert!(!has(&layout, "Plot!rotors") && !has(&layout, "Plot!position") && has(&layout, "Plot!angle"));
        let example = scenario("example-table-4.1-pid.toml");
        let layout = for_run(&example, &channels_of_a_run(&example, false));
        assert!(!has(&layout, "Plot!rotors") && has(&layout, "Plot!x") && has(&layout, "Plot!phase"));
        // A pack: its voltages and its charge, each axis with its unit; none without one.
        assert!(!has(&sim, "Plot!battery_voltage") && !has(&sim, "Plot!battery_charge"));
        let mut pack = scenario("default.toml");
        pack.battery = Some(rig_contract::scenario::BatteryConfig {
            cells_in_series: 4,
            capacity_mah: 5000.0,
            internal_resistance_ohm: 0.05,
            cell_full_v: 4.2,
            cell_empty_v: 3.3,
            initial_charge: 1.0,
            efficiency: 0.7,
            rate_hz: 100,
        });
        let layout = for_run(&pack, &channels_of_a_run(&pack, false));
        let voltage = &layout["configById"]["Plot!battery_voltage"];
        assert_eq!(voltage["yAxisLabel"], "voltage (V)");
        assert_eq!(voltage["paths"][0]["value"], "/battery/state.voltage_v");
        let charge = &layout["configById"]["Plot!battery_charge"];
        assert_eq!(charge["paths"][0]["value"], "/battery/state.state_of_charge");
        assert_eq!(charge["yAxisLabel"], "fraction (0-1)");
    }

    /// The rotor plots' bound lines and y range.
    fn rotor_bounds(layout: &Value) -> (Vec<f64>, f64) {
        let p = &layout["configById"]["Plot!rotors"];
        let lines = p["paths"].as_array().unwrap().iter().filter_map(|p| p["value"].as_str()?.parse().ok()).collect();
        (lines, p["maxYValue"].as_f64().unwrap())
    }

    #[test]
    fn rotor_bounds_follow_the_scenario() {
        let default = scenario("default.toml");
        let mut lower = default.clone();
        if let Some(n) = lower.nominal.as_mut() {
            n.rotor_max_rpm = 5000.0;
        }
        let (lines, top) = rotor_bounds(&for_run(&default, &channels_of_a_run(&default, false)));
        assert_eq!(lines, [0.0, 7000.0]);
        let (lower_lines, lower_top) = rotor_bounds(&for_run(&lower, &channels_of_a_run(&lower, false)));
        assert_eq!(lower_lines, [0.0, 5000.0, 7000.0], "the mixer's bound, and the plant's beside it");
        assert!(top > 7000.0 && (lower_top - top).abs() < 1e-9, "the range holds both bounds");
        assert_ne!(lines, lower_lines);
    }

    /// The phase portrait's x path and y paths.
    fn phase_paths(layout: &Value) -> (String, Vec<String>) {
        let p = &layout["configById"]["Plot!phase"];
        assert_eq!(p["xAxisVal"], "custom");
        let y = p["paths"].as_array().unwrap().iter().map(|y| y["value"].as_str().unwrap().to_string()).collect();
        (p["xAxisPath"]["value"].as_str().unwrap().to_string(), y)
    }

    #[test]
    fn the_phase_portrait_takes_x_and_y_from_two_topics_of_equal_counts() {
        let s = scenario("default.toml");
        let mut channels = channels_of_a_run(&s, false);
        // From a file: x on its own topic (Lichtblick gives the x topic's batches to x only).
        let (x, y) = phase_paths(&for_run(&s, &channels));
        assert_eq!(x, "/viewer/attitude_error.y", "pitch's e, one message per internals");
        assert_eq!(y, ["/viewer/phase.pitch.e_dot", "/viewer/phase.pitch.e_dot_on_s0"]);
        // A log from before /viewer/phase: e_dot from the internals, no switching line.
        channels.retain(|(t, _)| t != PHASE_TOPIC);
        assert_eq!(
            phase_paths(&for_run(&s, &channels)),
            ("/viewer/attitude_error.y".into(), vec!["/attitude/internals.pitch.e_dot".into()])
        );
        // And from before the derived topics: x and y from fields of one message.
        channels.retain(|(t, _)| t != ATTITUDE_ERROR_TOPIC);
        assert_eq!(phase_paths(&for_run(&s, &channels)).0, "/attitude/internals.pitch.e");
        // The example plant's law fills the roll slot: x is the roll component.
        let example = scenario("example-table-4.1-pid.toml");
        assert_eq!(phase_paths(&for_run(&example, &channels_of_a_run(&example, false))).0, "/viewer/attitude_error.x");
    }

    #[test]
    fn live_the_phase_portrait_takes_x_and_y_from_one_message() {
        // Lichtblick live (no range source) pairs x and y by count within each frame's messages:
        // on one topic the counts cannot differ, whatever a lagging client loses.
        let s = scenario("default.toml");
        let channels = channels_of_a_run(&s, true);
        let (x, y) = phase_paths(&for_live(&s, &channels));
        assert_eq!(x, "/viewer/phase.pitch.e");
        for path in &y {
            assert!(path.starts_with("/viewer/phase.pitch."), "{path}: the same message as x");
        }
        // Everything else is the file's layout.
        let (mut live, mut file) = (for_live(&s, &channels), for_run(&s, &channels));
        live["configById"]["Plot!phase"]["xAxisPath"] = Value::Null;
        file["configById"]["Plot!phase"]["xAxisPath"] = Value::Null;
        assert_eq!(live, file);
    }

    #[test]
    fn the_switching_line_is_drawn_for_sliding_mode_laws_only() {
        let line = |file: &str| {
            let s = scenario(file);
            let layout = for_run(&s, &channels_of_a_run(&s, false));
            let p = &layout["configById"]["Plot!phase"];
            p["paths"]
                .as_array()
                .unwrap()
                .iter()
                .find(|y| y["value"].as_str().unwrap().ends_with(".e_dot_on_s0"))
                .cloned()
        };
        let l = line("default.toml").expect("ch7 has a surface");
        assert_eq!(l["color"], SWITCHING_LINE_COLOUR, "apart from the trajectory's palette colour");
        assert!(l["label"].as_str().unwrap().contains("s = 0"));
        assert!(line("ch4-sign-exact.toml").is_some(), "a reduced plant's sliding-mode law");
        assert!(line("events-law-switch.toml").is_some(), "ch7 until the switch to PID");
        assert!(line("pid-table-3.3.toml").is_none(), "a PID has no surface");
        assert!(line("example-table-4.1-sign.toml").is_none(), "the example's s = e is not e_dot = -a e");
        // A PID run that switches to a sliding-mode law gets it.
        let path = format!("{}/../scenarios/pid-table-3.3.toml", env!("CARGO_MANIFEST_DIR"));
        let gains = "{ a = 6.0, k1 = 10.0, k2 = 2.4, eps = 0.1 }";
        let text = std::fs::read_to_string(path).unwrap()
            + &format!(
                "\n[[events]]\nat_s = 5.0\ncontroller = {{ set = {{ \"attitude.law\" = {{ ch7 = {{ \
                 roll = {gains}, pitch = {gains}, yaw = {gains} }} }} }} }}\n"
            );
        let pid_then_ch7 = Scenario::from_toml(&text, "pid-then-ch7.toml").unwrap();
        assert!(!has_a_sliding_surface(&scenario("pid-table-3.3.toml")));
        assert!(has_a_sliding_surface(&pid_then_ch7));
    }

    #[test]
    fn timing_in_microseconds_and_every_plot_titles_its_axes() {
        // Key names as Lichtblick 1.28.1's Plot panel reads them (`PlotConfig` in
        // packages/suite-base/src/panels/Plot/utils/config.ts: `xAxisLabel`, `yAxisLabel`, drawn as
        // the axes' titles by ChartRenderer.ts; `legendDisplay` one of floating, top, left, none; `sidebarDimension` the legend's px).
        let s = scenario("default.toml");
        let layout = for_run(&s, &channels_of_a_run(&s, true));
        for (id, p) in panels(&layout) {
            // Plots (the event timeline's y is its labels).
            if !id.starts_with("Plot!") {
                continue;
            }
            for key in ["xAxisLabel", "yAxisLabel"] {
                assert!(p[key].as_str().is_some_and(|l| !l.is_empty()), "{id}: {key}");
            }
            let title = p["lichtblickPanelTitle"].as_str().unwrap();
            let y = p["yAxisLabel"].as_str().unwrap();
            assert!(y.ends_with(')'), "{id}: the y axis says its unit: {y}");
            assert!(!title.contains("(ns)") && !y.contains("(ns)"), "{id}: {title} / {y}");
        }
        let config = &layout["configById"];
        for id in ["Plot!wake_latency", "Plot!compute", "Plot!slack", "Plot!jitter", "Plot!actuation_latency"] {
            assert!(config[id]["lichtblickPanelTitle"].as_str().unwrap().ends_with("(µs)"), "{id}");
            assert!(config[id]["yAxisLabel"].as_str().unwrap().ends_with("(µs)"), "{id}");
            for path in config[id]["paths"].as_array().unwrap() {
                let v = path["value"].as_str().unwrap();
                assert!(v.starts_with("/viewer/") && v.ends_with("_us"), "{id}: {v}");
            }
        }
        assert_eq!(config["Plot!wake_latency"]["paths"][0]["value"], "/viewer/timing_us/plant.wake_latency_us");
        assert_eq!(config["Plot!misses"]["paths"][0]["value"], "/viewer/timing_us/plant.misses_total");
        let read = topics_read(&layout);
        assert!(!read.iter().any(|t| t.starts_with("/timing/") || t == "/plant/actuation"), "only the µs copies");
        assert_eq!(config["Plot!phase"]["xAxisLabel"], "pitch e (rad)");
        assert_eq!(config["Plot!phase"]["yAxisLabel"], "pitch e_dot (rad/s)");
        // A log from before the µs topics: the ns fields, saying so.
        let mut old = channels_of_a_run(&s, true);
        old.retain(|(t, _)| !t.starts_with("/viewer/timing_us/") && t != ACTUATION_US_TOPIC);
        let config = &for_run(&s, &old)["configById"];
        assert_eq!(config["Plot!wake_latency"]["paths"][0]["value"], "/timing/plant.wake_latency_ns");
        assert_eq!(config["Plot!wake_latency"]["yAxisLabel"], "wake latency (ns)");
        assert_eq!(config["Plot!actuation_latency"]["paths"][0]["value"], "/plant/actuation.latency_ns");
        assert!(config.get("Plot!jitter").is_none(), "no jitter figure in an older log");
    }

    #[test]
    fn events_are_marked_on_a_timeline_synced_with_the_plots() {
        let s = scenario("default.toml");
        let layout = for_run(&s, &channels_of_a_run(&s, true));
        let config = &layout["configById"];
        // Keys of Lichtblick 1.28.1's StateTransitionConfig
        // (packages/suite-base/src/panels/StateTransitions/types.ts).
        let events = &config["StateTransitions!events"];
        assert_eq!(events["paths"][0]["value"], "/viewer/events.message");
        assert_eq!(events["paths"][0]["timestampMethod"], "receiveTime");
        assert_eq!(events["isSynced"], true);
        for (id, p) in panels(&layout) {
            if p.get("xAxisPath").is_none() && id.starts_with("Plot!") {
                assert_eq!(p["isSynced"], true, "{id}: on the timeline's x range");
            }
        }
        assert_eq!(config["RosOut!log"]["topicToRender"], "/log", "the run log, not the timeline's labels");
        // Under the flight's plots, in the layout's tree.
        let tree = layout["layout"].to_string();
        assert!(tree.contains("\"StateTransitions!events\""), "{tree}");
        // and none without events
        let quiet: Vec<_> = channels_of_a_run(&s, true).into_iter().filter(|(t, _)| t != EVENTS_TOPIC).collect();
        assert!(for_run(&s, &quiet)["configById"].get("StateTransitions!events").is_none());
    }

    #[test]
    fn the_layout_parses_back_and_the_3d_panel_follows_the_vehicle() {
        let s = scenario("default.toml");
        let text = serde_json::to_string_pretty(&for_run(&s, &channels_of_a_run(&s, true))).unwrap();
        let layout: Value = serde_json::from_str(&text).unwrap();
        let view = &layout["configById"]["3D!vehicle"];
        // Followed by default, not named (Lichtblick 1.28.1's `TransformTree.ts`:
        // `DEFAULT_FRAME_IDS = ["base_link", ...]`; `CameraStateSettings.ts` logs "Frame ... not
        // found" for a named one at every clear before its first transform).
        assert!(view.get("followTf").is_none(), "{view}");
        assert_eq!(rig_recorder::scene::VEHICLE_FRAME, "base_link", "the frame the viewers follow by default");
        // Setting names as Lichtblick's 3D panel reads them (FrameAxes.ts: `scene.transforms.showLabel`,
        // per-frame `transforms["frame:<id>"].visible`; the grid layer's `frameId`;
        // `followMode` one of follow-pose, follow-position, follow-none).
        assert_eq!(view["followMode"], "follow-position");
        assert_eq!(view["scene"]["transforms"]["showLabel"], false);
        assert!(view.get("transforms").is_some_and(|t| t.get("showLabel").is_none()), "a key no viewer reads");
        for frame in ["rotor_1", "rotor_2", "rotor_3", "rotor_4", "world", "base_link"] {
            assert_eq!(view["transforms"][format!("frame:{frame}")]["visible"], false, "{frame}");
        }
        assert_eq!(view["layers"]["grid"]["frameId"], "world");
        for (id, p) in panels(&layout) {
            if id.starts_with("Plot!") {
                assert_eq!(p["legendDisplay"], "left", "legends off the data");
                let width = p["sidebarDimension"].as_u64().unwrap_or(0);
                assert!((90..=170).contains(&width), "a side legend sized to its labels: {width} px");
            }
        }
        assert_eq!(view["topics"]["/scene"]["visible"], true);
        assert_eq!(layout["configById"]["RosOut!log"]["topicToRender"], "/log");
        for (_, p) in panels(&layout) {
            for path in p["paths"].as_array().into_iter().flatten() {
                assert_eq!(path["timestampMethod"], "receiveTime", "plots on the log time");
            }
        }
    }

    /// The general layouts in `layouts/`: the default scenario's realtime and sim logs, and its
    /// realtime run watched live.
    fn general_layouts() -> Vec<(&'static str, Value)> {
        let s = scenario("default.toml");
        vec![
            ("rig.json", for_run(&s, &channels_of_a_run(&s, true))),
            ("rig-sim.json", for_run(&s, &channels_of_a_run(&s, false))),
            ("rig-live.json", for_live(&s, &channels_of_a_run(&s, true))),
        ]
    }

    /// Fails when `layouts/` drifts from [`for_run`]; `RIG_WRITE_LAYOUTS=1` rewrites the files.
    #[test]
    fn the_committed_layouts_are_what_for_run_makes() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../layouts");
        for (file, layout) in general_layouts() {
            let path = dir.join(file);
            let text = serde_json::to_string_pretty(&layout).unwrap() + "\n";
            if std::env::var_os("RIG_WRITE_LAYOUTS").is_some() {
                std::fs::write(&path, &text).unwrap();
            }
            let committed = std::fs::read_to_string(&path).unwrap_or_default();
            assert!(
                committed == text,
                "layouts/{file} differs from layout::for_run: rewrite it with `RIG_WRITE_LAYOUTS=1 cargo test -p rig-analysis layout`"
            );
        }
    }
}
