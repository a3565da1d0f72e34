//! Checks that know the domain (decision 0027): values that type-check and pass their ranges but
//! cannot be meant together (a step after the end of the run, a vehicle too heavy to hover) are
//! errors, run by [`Scenario::validate`] once everything else is valid; values that are legal but
//! probably a mistake (10 rad, a 100 ns step, a run of 1e10 steps) are warnings, from
//! [`Scenario::lint`]. Each message names the value, what it implies and the likely fix.

use std::f64::consts::{PI, TAU};

use super::validate::Validator;
use super::{PlantConfig, ReferenceConfig, Scenario};
use crate::scenario::{NominalParams, QuadrotorPlant};

/// A legal value that is probably a mistake: its dotted path in the file and why.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldWarning {
    pub path: String,
    pub message: String,
    /// A time past the end of the run: an error in a scenario as written, a warning only in a
    /// run shortened on purpose (`--duration`, a sweep's `duration_s`), which cuts it off.
    pub outside_run: bool,
}

/// Plant steps above which a run's cost is worth a warning (about 15 to 40 s of `rig sim`).
pub const MANY_STEPS: f64 = 1e8;
/// What one plant step of `rig sim` costs, ns: the range measured on the 2-core VM (the default
/// scenario flies 10 s of 0.1 ms steps in 15 to 40 ms of compute per 100,000 steps, loops included).
pub const SIM_NS_PER_STEP: (f64, f64) = (150.0, 400.0);
/// Below this a step is probably given in the wrong unit, ns (1 us).
const SHORTEST_LIKELY_STEP_NS: u64 = 1_000;
/// Hover taking more than this share of the rotors' thrust leaves little to control with.
const HOVER_SHARE_WARN: f64 = 0.9;
/// Above this a mass in kg is probably grams.
const HEAVIEST_LIKELY_KG: f64 = 50.0;
/// A roll or pitch beyond this (just over pi/2) cannot be meant in radians.
const TILT_LIKELY_RAD: f64 = 1.6;

impl Scenario {
    /// The errors of decision 0027, on a scenario whose every value is otherwise valid.
    pub(crate) fn check_domain(&self, v: &mut Validator) {
        let t = self.timing();
        let run = self.duration_s;
        let delay_ns = self.schedule.actuation_delay_steps.saturating_mul(t.step_ns);
        v.check(delay_ns < t.duration_ns, "schedule.actuation_delay_steps", || {
            format!(
                "{} steps of {} ns are {} s, not less than the run (duration_s = {run} s): no rotor command ever \
                 takes effect; the delay counts plant steps (10 steps of 0.1 ms are 1 ms)",
                self.schedule.actuation_delay_steps,
                t.step_ns,
                delay_ns as f64 / 1e9
            )
        });
        if let PlantConfig::Quadrotor(q) = &self.plant {
            check_hover(q, v);
            self.check_tilt_reference(v);
        }
    }

    /// Times that fall outside the run: warnings, not errors, because a run shortened on purpose
    /// (`--duration 1`, a sweep's `duration_s`) cuts off what comes later; `--strict` refuses them.
    fn lint_times(&self, w: &mut Lint) {
        let mut v = Validator::default();
        self.check_times(&mut v);
        for e in v.into_errors() {
            w.0.push(FieldWarning { path: e.path, message: e.message, outside_run: true });
        }
    }

    fn check_times(&self, v: &mut Validator) {
        let run = self.duration_s;
        let inside = |v: &mut Validator, t: f64, path: &str, what: &str| {
            v.check(t < run, path, || {
                format!(
                    "{t} s is not inside the run (duration_s = {run} s): {what} never happens; make it less than \
                     {run} s or lengthen duration_s (a run cut short on purpose with --duration only warns)"
                )
            });
        };
        match &self.reference {
            ReferenceConfig::Step { at_s, .. } => inside(v, *at_s, "reference.step.at_s", "the step"),
            ReferenceConfig::AttitudeStep { at_s, .. } => inside(v, *at_s, "reference.attitude_step.at_s", "the step"),
            ReferenceConfig::ScalarStep { at_s, .. } => inside(v, *at_s, "reference.scalar_step.at_s", "the step"),
            ReferenceConfig::Waypoints { points } => {
                for (i, p) in points.iter().enumerate() {
                    inside(v, p.at_s, &format!("reference.waypoints.points.{i}.at_s"), "the waypoint");
                }
            }
            _ => {}
        }
        for (i, e) in self.events.iter().enumerate() {
            let p = format!("events.{i}");
            inside(v, e.at_s, &format!("{p}.at_s"), "the event");
            let longer = |v: &mut Validator, d: f64, path: &str| {
                v.check(d <= run, path, || {
                    format!("{d} s is longer than the run (duration_s = {run} s); leave it out to last to the end")
                });
            };
            if let Some(g) = &e.gust {
                v.check(g.duration_s <= run, &format!("{p}.gust.duration_s"), || {
                    format!("a {} s gust is longer than the run (duration_s = {run} s)", g.duration_s)
                });
            }
            if let Some(u) = e.turbulence.as_ref().and_then(|t| t.until_s) {
                v.check(u <= run, &format!("{p}.turbulence.until_s"), || {
                    format!("{u} s is past the end of the run (duration_s = {run} s); leave it out to last to the end")
                });
            }
            if let Some(d) = e.sensor.as_ref().and_then(|s| s.duration_s) {
                longer(v, d, &format!("{p}.sensor.duration_s"));
            }
        }
        for (base, f) in [("noise.attitude", &self.noise.attitude), ("noise.position", &self.noise.position)] {
            let windows = [
                ("compute_delay", f.compute_delay.as_ref().map(|d| (d.from_s, d.until_s))),
                ("publication_delay", f.publication_delay.as_ref().map(|d| (d.from_s, d.until_s))),
                ("drop", f.drop.as_ref().map(|d| (d.from_s, d.until_s))),
                ("stale_input", f.stale_input.as_ref().map(|d| (d.from_s, d.until_s))),
            ];
            for (kind, (from, until)) in windows.into_iter().filter_map(|(k, w)| w.map(|w| (k, w))) {
                inside(v, from, &format!("{base}.{kind}.from_s"), "the fault");
                if let Some(u) = until {
                    v.check(u <= run, &format!("{base}.{kind}.until_s"), || {
                        format!(
                            "{u} s is past the end of the run (duration_s = {run} s); leave it out to last to the end"
                        )
                    });
                }
            }
        }
        if let Some(s) = &self.sensors {
            let latencies = [
                ("sensors.imu.latency_s", s.imu.as_ref().map(|i| i.latency_s)),
                ("sensors.position.latency_s", s.position.as_ref().map(|p| p.resolved().latency_s)),
            ];
            for (path, l) in latencies.into_iter().filter_map(|(p, l)| l.map(|l| (p, l))) {
                v.check(l < run, path, || {
                    format!("{l} s: no sample arrives within the run (duration_s = {run} s); latencies are seconds")
                });
            }
        }
    }

    /// An attitude reference on the 6-DOF plant tilts less than `limits.max_tilt_deg`.
    fn check_tilt_reference(&self, v: &mut Validator) {
        let ReferenceConfig::AttitudeStep { from_rad, to_rad, .. } = &self.reference else { return };
        let max = self.limits.max_tilt_deg;
        for (name, a) in [("from_rad", from_rad), ("to_rad", to_rad)] {
            let tilt_deg = (a[0].cos() * a[1].cos()).clamp(-1.0, 1.0).acos().to_degrees();
            let hint = if a[0].abs() > TILT_LIKELY_RAD || a[1].abs() > TILT_LIKELY_RAD {
                format!(
                    "; the angles are radians: degrees meant? ({} deg is {:.4} rad)",
                    a[0].abs().max(a[1].abs()),
                    a[0].abs().max(a[1].abs()).to_radians()
                )
            } else {
                String::new()
            };
            v.check(tilt_deg < max, &format!("reference.attitude_step.{name}"), || {
                format!(
                    "roll {} rad and pitch {} rad tilt the vehicle {tilt_deg:.1} deg, past limits.max_tilt_deg \
                     ({max} deg): the run stops as diverged there{hint}",
                    a[0], a[1]
                )
            });
        }
    }

    /// Values that are legal but probably a mistake, in a fixed order. Call on a validated
    /// scenario (`rig check` prints them; `--strict` fails on them).
    pub fn lint(&self) -> Vec<FieldWarning> {
        let mut w = Lint::default();
        self.lint_times(&mut w);
        let t = self.timing();
        let kind = self.plant.kind();
        let step_path = format!("plant.{kind}.timing.step_ns");
        if t.step_ns < SHORTEST_LIKELY_STEP_NS {
            w.warn(
                &step_path,
                format!(
                    "{} ns is under 1 us: microseconds meant? ({} us is {} ns; the thesis step is 100_000 ns, 0.1 ms)",
                    t.step_ns,
                    t.step_ns,
                    t.step_ns * 1000
                ),
            );
        }
        let steps = t.duration_ns as f64 / t.step_ns as f64;
        if steps > MANY_STEPS {
            let (lo, hi) = SIM_NS_PER_STEP;
            w.warn(
                if t.step_ns < SHORTEST_LIKELY_STEP_NS { &step_path } else { "duration_s" },
                format!(
                    "{} s in steps of {} ns is {steps:.1e} plant steps: about {} to {} of `rig sim` ({lo}-{hi} ns a \
                     step); check step_ns and duration_s",
                    self.duration_s,
                    t.step_ns,
                    human_s(steps * lo * 1e-9),
                    human_s(steps * hi * 1e-9)
                ),
            );
        }
        let delay_ns = self.schedule.actuation_delay_steps.saturating_mul(t.step_ns);
        if delay_ns > self.rig.watchdog_ms.saturating_mul(1_000_000) {
            w.warn(
                "schedule.actuation_delay_steps",
                format!(
                    "{} steps of {} ns are {} ms, longer than the watchdog ({} ms): the first commands take effect \
                     after it fired, so the failsafe flies the start; the delay counts plant steps",
                    self.schedule.actuation_delay_steps,
                    t.step_ns,
                    delay_ns as f64 / 1e6,
                    self.rig.watchdog_ms
                ),
            );
        }
        self.lint_angles(&mut w);
        self.lint_windows(&mut w);
        if let PlantConfig::Quadrotor(q) = &self.plant {
            let share = q.mass_kg * q.gravity_m_s2 / max_thrust_n(q.thrust_coeff_n_per_rpm2, q.rotor_max_rpm);
            if share > HOVER_SHARE_WARN {
                w.warn(
                    "plant.quadrotor.mass_kg",
                    format!(
                        "hovering {} kg takes {:.0} % of the rotors' thrust at rotor_max_rpm ({} RPM): {:.0} % is \
                         left to steer and climb with",
                        q.mass_kg,
                        100.0 * share,
                        q.rotor_max_rpm,
                        100.0 * (1.0 - share)
                    ),
                );
            }
        }
        if let Some(n) = &self.nominal {
            lint_nominal(n, &mut w);
        }
        let tilt = self.limits.max_tilt_deg;
        if tilt < TILT_LIKELY_RAD {
            w.warn(
                "limits.max_tilt_deg",
                format!("{tilt} deg looks like radians: {tilt} rad is {:.0} deg", tilt.to_degrees()),
            );
        }
        let angle = self.limits.max_angle_error_rad;
        if angle > PI {
            w.warn(
                "limits.max_angle_error_rad",
                format!(
                    "{angle} rad is more than half a turn: degrees meant? ({angle} deg is {:.4} rad)",
                    angle.to_radians()
                ),
            );
        }
        w.0
    }

    /// Angles in radians that look like degrees.
    fn lint_angles(&self, w: &mut Lint) {
        let mut turn = |path: &str, x: f64| {
            if x.abs() > TAU {
                w.warn(
                    path,
                    format!("{x} rad is more than a full turn: degrees meant? ({x} deg is {:.4} rad)", x.to_radians()),
                );
            }
        };
        match &self.reference {
            ReferenceConfig::Hold { yaw_rad, .. } => turn("reference.hold.yaw_rad", *yaw_rad),
            ReferenceConfig::Step { yaw_rad, .. } => turn("reference.step.yaw_rad", *yaw_rad),
            ReferenceConfig::Circle { yaw_rad, .. } => turn("reference.circle.yaw_rad", *yaw_rad),
            ReferenceConfig::FigureEight { yaw_rad, .. } => turn("reference.figure_eight.yaw_rad", *yaw_rad),
            ReferenceConfig::Waypoints { points } => {
                for (i, p) in points.iter().enumerate() {
                    turn(&format!("reference.waypoints.points.{i}.yaw_rad"), p.yaw_rad);
                }
            }
            ReferenceConfig::AttitudeStep { from_rad, to_rad, .. } => {
                // On the 6-DOF plant roll and pitch are checked against the tilt limit (an error).
                let single_axis = matches!(self.plant, PlantConfig::SingleAxis(_));
                for (name, a) in [("from_rad", from_rad), ("to_rad", to_rad)] {
                    let path = format!("reference.attitude_step.{name}");
                    for (i, x) in a.iter().enumerate() {
                        let limit = if i < 2 && single_axis { TILT_LIKELY_RAD } else { TAU };
                        if x.abs() > limit && (single_axis || i == 2) {
                            w.warn(
                                &path,
                                format!(
                                    "{} {x} rad is more than {}: degrees meant? ({x} deg is {:.4} rad)",
                                    ["roll", "pitch", "yaw"][i],
                                    if limit == TAU { "a full turn" } else { "a right angle" },
                                    x.to_radians()
                                ),
                            );
                        }
                    }
                }
            }
            ReferenceConfig::ScalarStep { .. } => {}
        }
        match &self.plant {
            PlantConfig::Quadrotor(q) => {
                let e = q.initial.euler_rad;
                if e[0].abs() > TILT_LIKELY_RAD || e[2].abs() > TAU {
                    w.warn(
                        "plant.quadrotor.initial.euler_rad",
                        format!(
                            "[{}, {}, {}] rad: degrees meant? (roll past 1.6 rad or yaw past a full turn)",
                            e[0], e[1], e[2]
                        ),
                    );
                }
            }
            PlantConfig::SingleAxis(p) => {
                let x = p.initial_angle_rad;
                if x.abs() > TILT_LIKELY_RAD {
                    w.warn(
                        "plant.single_axis.initial_angle_rad",
                        format!(
                            "{x} rad is more than a right angle: degrees meant? ({x} deg is {:.4} rad)",
                            x.to_radians()
                        ),
                    );
                }
            }
            PlantConfig::Example(_) => {}
        }
    }

    /// Windows that start inside the run but reach past it or before it, and laps longer than it.
    fn lint_windows(&self, w: &mut Lint) {
        let run = self.duration_s;
        for (i, e) in self.events.iter().enumerate() {
            let p = format!("events.{i}");
            if let Some(g) = &e.gust
                && e.at_s + g.duration_s > run
            {
                w.warn(
                    &format!("{p}.gust.duration_s"),
                    format!(
                        "the gust from {} s for {} s is cut short by the end of the run ({run} s)",
                        e.at_s, g.duration_s
                    ),
                );
            }
            if let Some(d) = e.sensor.as_ref().and_then(|s| s.duration_s)
                && e.at_s + d > run
            {
                w.warn(
                    &format!("{p}.sensor.duration_s"),
                    format!(
                        "the fault from {} s for {d} s outlasts the run ({run} s); leave duration_s out to last to the end",
                        e.at_s
                    ),
                );
            }
            if let Some(c) = &e.controller {
                if c.warmup_s > e.at_s {
                    w.warn(
                        &format!("{p}.controller.warmup_s"),
                        format!(
                            "a {} s warm-up before at_s = {} s starts before the run: the new controller runs in \
                             shadow for {} s only",
                            c.warmup_s, e.at_s, e.at_s
                        ),
                    );
                }
                if e.at_s + c.blend_s > run {
                    w.warn(
                        &format!("{p}.controller.blend_s"),
                        format!(
                            "the blend from {} s for {} s is cut short by the end of the run ({run} s)",
                            e.at_s, c.blend_s
                        ),
                    );
                }
            }
        }
        let lap = match &self.reference {
            ReferenceConfig::Circle { period_s, .. } => Some(("reference.circle.period_s", *period_s)),
            ReferenceConfig::FigureEight { period_s, .. } => Some(("reference.figure_eight.period_s", *period_s)),
            _ => None,
        };
        if let Some((path, period)) = lap
            && period > run
        {
            w.warn(path, format!("a {period} s lap is longer than the run ({run} s): it flies part of one lap"));
        }
    }
}

/// The four rotors' thrust at their top speed, N.
fn max_thrust_n(kt: f64, rpm: f64) -> f64 {
    4.0 * kt * rpm * rpm
}

/// The rotor speed that holds `mass_kg` up, RPM.
fn hover_rpm(mass_kg: f64, g: f64, kt: f64) -> f64 {
    (mass_kg * g / (4.0 * kt)).sqrt()
}

/// The true vehicle can hover: its weight within the four rotors' thrust at top speed.
fn check_hover(q: &QuadrotorPlant, v: &mut Validator) {
    let weight = q.mass_kg * q.gravity_m_s2;
    let max = max_thrust_n(q.thrust_coeff_n_per_rpm2, q.rotor_max_rpm);
    let hover = hover_rpm(q.mass_kg, q.gravity_m_s2, q.thrust_coeff_n_per_rpm2);
    if weight < max {
        return;
    }
    let (path, fix) = if q.mass_kg > HEAVIEST_LIKELY_KG {
        (
            "plant.quadrotor.mass_kg",
            format!("the mass is in kg: grams meant? ({} g is {} kg)", q.mass_kg, q.mass_kg / 1e3),
        )
    } else {
        ("plant.quadrotor.rotor_max_rpm", format!("raise rotor_max_rpm above {hover:.0} RPM or lighten the vehicle"))
    };
    v.fail(
        path,
        format!(
            "the vehicle cannot hover: {} kg weighs {weight:.2} N, the four rotors give at most {max:.2} N at \
             rotor_max_rpm {} RPM (hover needs {hover:.0} RPM); {fix}",
            q.mass_kg, q.rotor_max_rpm
        ),
    );
}

/// The controllers' model: one that cannot hover makes every hover command saturate.
fn lint_nominal(n: &NominalParams, w: &mut Lint) {
    let share = n.mass_kg * n.gravity_m_s2 / max_thrust_n(n.thrust_coeff_n_per_rpm2, n.rotor_max_rpm);
    if share >= 1.0 {
        w.warn(
            "nominal.mass_kg",
            format!(
                "the nominal model cannot hover: {} kg needs {:.0} RPM per rotor, above its rotor_max_rpm ({} RPM); \
                 the controllers' hover command saturates",
                n.mass_kg,
                hover_rpm(n.mass_kg, n.gravity_m_s2, n.thrust_coeff_n_per_rpm2),
                n.rotor_max_rpm
            ),
        );
    }
}

/// A duration as people read it: seconds, minutes or hours.
fn human_s(s: f64) -> String {
    if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.0} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

#[derive(Default)]
struct Lint(Vec<FieldWarning>);

impl Lint {
    fn warn(&mut self, path: &str, message: String) {
        self.0.push(FieldWarning { path: path.to_string(), message, outside_run: false });
    }
}
