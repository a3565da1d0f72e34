//! [`Scenario::validate`]: the checks that no type can express (ranges, units, whole periods),
//! run section by section in a fixed order, each section's in its own module, and the checks
//! that span sections (which laws fly which plant, what needs the nominal model) here.

use super::{MAX_DURATION_S, PlantConfig, ReferenceConfig, SCHEMA_VERSION, Scenario};
use crate::scenario::Axis;
use crate::time::s_to_ns;

/// One invalid value: its dotted path in the file and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    pub path: String,
    pub message: String,
}

/// Collects the problems of a scenario: one [`FieldError`] per failed check, in check order.
#[derive(Default)]
pub(crate) struct Validator {
    errors: Vec<FieldError>,
}

impl Validator {
    pub(crate) fn into_errors(self) -> Vec<FieldError> {
        self.errors
    }

    pub(crate) fn fail(&mut self, path: &str, message: String) {
        self.errors.push(FieldError { path: path.to_string(), message });
    }
    pub(crate) fn check(&mut self, ok: bool, path: &str, message: impl FnOnce() -> String) {
        if !ok {
            self.fail(path, message());
        }
    }
    pub(crate) fn finite(&mut self, x: f64, path: &str) {
        self.check(x.is_finite(), path, || format!("must be a finite number (got {x})"));
    }
    pub(crate) fn positive(&mut self, x: f64, path: &str) {
        self.check(x.is_finite() && x > 0.0, path, || format!("must be > 0 (got {x})"));
    }
    pub(crate) fn non_negative(&mut self, x: f64, path: &str) {
        self.check(x.is_finite() && x >= 0.0, path, || format!("must be >= 0 (got {x})"));
    }
    pub(crate) fn finite_all(&mut self, xs: &[f64], path: &str) {
        self.check(xs.iter().all(|x| x.is_finite()), path, || format!("must be finite numbers (got {xs:?})"));
    }
    pub(crate) fn positive_all(&mut self, xs: &[f64], path: &str) {
        self.check(xs.iter().all(|x| x.is_finite() && *x > 0.0), path, || format!("each must be > 0 (got {xs:?})"));
    }
    pub(crate) fn non_negative_all(&mut self, xs: &[f64], path: &str) {
        self.check(xs.iter().all(|x| x.is_finite() && *x >= 0.0), path, || format!("each must be >= 0 (got {xs:?})"));
    }
    fn is_clean(&self) -> bool {
        self.errors.is_empty()
    }
}

impl Scenario {
    /// Checks ranges and everything that spans fields. Returns every problem found, in the order
    /// of the calls below (`from_toml` locates the first in the file; keep the order stable).
    pub fn validate(&self) -> Result<(), Vec<FieldError>> {
        let mut v = Validator::default();
        self.check_header(&mut v);
        let plant_period = self.plant.check_timing(&mut v);
        self.check_duration(&mut v);
        self.rig.check_timeout_limits(&mut v);
        if let Some(r) = &self.remote {
            r.check_time_limits(&mut v);
        }
        self.rig.check_process_time_limits(&mut v);
        self.attitude.check_rate(plant_period, &mut v);
        if let Some(p) = &self.position {
            p.check_rate(plant_period, &mut v);
        }
        self.plant.validate(&mut v);
        if let Some(n) = &self.nominal {
            n.validate(&mut v);
        }
        self.disturbance.validate(plant_period, &mut v);
        self.check_loops_fit_plant(&mut v);
        self.check_nominal_given(&mut v);
        if let Some(p) = &self.position {
            p.validate(&mut v);
        }
        self.reference.validate(&mut v);
        self.rig.validate(self.timing().attitude_period_ns, &mut v);
        self.limits.validate(&mut v);
        self.noise.validate(self.timing().position_period_ns.is_some(), &mut v);
        let quad = matches!(self.plant, PlantConfig::Quadrotor(_));
        for (i, e) in self.events.iter().enumerate() {
            e.validate(&format!("events.{i}"), quad, &mut v);
        }
        if let Some(r) = &self.remote {
            r.validate(&mut v);
        }
        self.check_external(&mut v);
        if let Some(c) = &self.sensors {
            v.check(quad, "sensors", || "sensors are modelled on the quadrotor plant only".into());
            c.validate(self.plant.timing().step_ns, &mut v);
        }
        if let Some(b) = &self.battery {
            v.check(quad, "battery", || "the battery is modelled on the quadrotor plant only".into());
            b.validate(self.timing().plant_period_ns, &mut v);
        }
        for (i, e) in self.events.iter().enumerate() {
            e.check_sensor_and_controller(&format!("events.{i}"), self.sensors.as_ref(), &mut v);
        }
        // Building the stages validates each; only worth it on an otherwise valid scenario.
        if v.is_clean()
            && let Err((i, message)) = self.controller_stages()
        {
            v.fail(&format!("events.{i}.controller.set"), message);
        }
        for (i, vd) in self.verdicts.iter().enumerate() {
            vd.validate(&format!("verdicts.{i}"), &mut v);
        }
        self.golden.validate(&mut v);
        self.log.validate(&mut v);
        // What the domain rules out, once every value is valid on its own (decision 0027).
        if v.is_clean() {
            self.check_domain(&mut v);
        }
        if v.is_clean() { Ok(()) } else { Err(v.errors) }
    }

    fn check_header(&self, v: &mut Validator) {
        v.check(self.schema_version == SCHEMA_VERSION, "schema_version", || {
            format!("this rig reads schema version {SCHEMA_VERSION}, the file says {}", self.schema_version)
        });
        v.check(!self.name.trim().is_empty(), "name", || "must not be empty".into());
    }

    /// Finite, within [`MAX_DURATION_S`], and a whole number of plant steps.
    fn check_duration(&self, v: &mut Validator) {
        let step_ns = self.plant.timing().step_ns;
        let d = self.duration_s;
        match s_to_ns(d) {
            _ if !d.is_finite() => v.fail("duration_s", format!("must be a finite number of seconds (got {d})")),
            _ if d > MAX_DURATION_S => v.fail(
                "duration_s",
                format!(
                    "at most {MAX_DURATION_S:e} s (about 11.6 days; split longer soak tests into runs) (got {d:e} s)"
                ),
            ),
            Some(d) if d > 0 && step_ns > 0 && d % step_ns == 0 => {}
            Some(d) if d > 0 => v.fail("duration_s", format!("must be a whole number of plant steps ({step_ns} ns)")),
            _ => v.fail("duration_s", format!("must be > 0 s (got {d})")),
        }
    }

    /// The loops against the plant kind and the reference: which laws fly which plant, which
    /// reference it follows, and the gains of the axes it has.
    fn check_loops_fit_plant(&self, v: &mut Validator) {
        let law = &self.attitude.law;
        let law_path = format!("attitude.law.{}", law.name());
        match &self.plant {
            PlantConfig::Example(_) => {
                v.check(law.is_example(), &law_path, || {
                    "the example plant is flown by `example_sign` or `example_pid`".into()
                });
                v.check(matches!(self.reference, ReferenceConfig::ScalarStep { .. }), "reference", || {
                    "the example plant follows a `scalar_step` reference".into()
                });
            }
            PlantConfig::SingleAxis(p) => {
                v.check(!law.is_example(), &law_path, || "example-plant laws fly only the example plant".into());
                v.check(matches!(self.reference, ReferenceConfig::AttitudeStep { .. }), "reference", || {
                    "the single-axis model follows an `attitude_step` reference".into()
                });
                law.check_gains(&[p.axis], v);
            }
            PlantConfig::Quadrotor(_) => {
                v.check(!law.is_example(), &law_path, || "example-plant laws fly only the example plant".into());
                v.check(!matches!(self.reference, ReferenceConfig::ScalarStep { .. }), "reference", || {
                    "`scalar_step` is for the example plant".into()
                });
                law.check_gains(&[Axis::Roll, Axis::Pitch, Axis::Yaw], v);
                if self.reference.is_position() {
                    v.check(self.position.is_some(), "position", || {
                        "a position reference needs a [position] loop".into()
                    });
                }
            }
        }
    }

    /// Every law that uses the nominal model has one to use.
    fn check_nominal_given(&self, v: &mut Validator) {
        let law = &self.attitude.law;
        if law.needs_model() && self.nominal.is_none() {
            v.fail("nominal", format!("the `{}` law uses the nominal model: add a [nominal] table", law.name()));
        }
        if self.position.is_some() && self.nominal.is_none() {
            v.fail("nominal", "the position loop uses the nominal model: add a [nominal] table".into());
        }
    }
}
