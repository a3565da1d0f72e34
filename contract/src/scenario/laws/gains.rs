//! Gains both loops use (PID, its error sign and derivative), and the declaration by which a
//! gain set's checks are written once: [`DeclaredGains`] lists each field's rule, and
//! [`CheckGains::check`] applies the list (and whatever a rule cannot say) at a dotted path.

use serde::{Deserialize, Serialize};

use crate::scenario::validate::Validator;

/// What a gain must be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Rule {
    Finite,
    Positive,
    NonNegative,
}

impl Rule {
    fn apply(self, x: f64, path: &str, v: &mut Validator) {
        match self {
            Self::Finite => v.finite(x, path),
            Self::Positive => v.positive(x, path),
            Self::NonNegative => v.non_negative(x, path),
        }
    }
}

/// One declared gain: its key in the file, how to read it, and its rule.
pub(crate) type GainField<G> = (&'static str, fn(&G) -> f64, Rule);

/// A gain set whose checks are a declaration: its number fields in the order they are checked,
/// each with its rule (see [`gain_fields!`]), plus what a rule cannot say.
pub(crate) trait DeclaredGains: Sized + 'static {
    const FIELDS: &'static [GainField<Self>];

    /// Checks of optional fields, nested tables and relations between gains; `path` is the set's.
    fn check_rest(&self, _path: &str, _v: &mut Validator) {}
}

/// A gain set checked at a dotted path (`attitude.law.ch7.roll`): every field under
/// `{path}.{field}`. The laws hold different gain types; this is what they share.
pub(crate) trait CheckGains {
    fn check(&self, path: &str, v: &mut Validator);
}

impl<G: DeclaredGains> CheckGains for G {
    fn check(&self, path: &str, v: &mut Validator) {
        for (field, value, rule) in G::FIELDS {
            rule.apply(value(self), &format!("{path}.{field}"), v);
        }
        self.check_rest(path, v);
    }
}

/// The [`DeclaredGains::FIELDS`] of plain `f64` fields: `gain_fields![a: Positive, k: NonNegative]`
/// (the key in the file is the field's name).
macro_rules! gain_fields {
    ($($field:ident: $rule:ident),* $(,)?) => {
        &[$((stringify!($field), |g: &Self| g.$field, $crate::scenario::laws::Rule::$rule)),*]
    };
}
pub(crate) use gain_fields;

/// `u = kp e + ki int(e) + kd e_dot`, integral by forward Euler at the loop rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    /// Proportional gain, output units per unit of error.
    pub kp: f64,
    /// Integral gain, output units per unit of error and second.
    pub ki: f64,
    /// Derivative gain, output units per unit of error rate.
    pub kd: f64,
    /// Which error the gains act on. Tables 3.x: `reference_minus_measured`; Tables 4.x and 7.3
    /// (negative angle gains): `measured_minus_reference`.
    pub error_sign: ErrorSign,
    /// Anti-windup: stop integrating while the output is saturated (rotor clamp or tilt limit)
    /// and the error would drive it further in. Off in the thesis presets.
    #[serde(default)]
    pub anti_windup: bool,
    /// Clamp on `|ki int(e)|`, in output units (> 0). Absent: unbounded (the thesis).
    #[serde(default)]
    pub integral_limit: Option<f64>,
    /// What the derivative acts on (default `error`: the notes' reading; `measurement` makes the
    /// Table 7.3 cascade unstable even linearised).
    #[serde(default)]
    pub derivative_on: DerivativeOn,
}

/// What a PID differentiates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DerivativeOn {
    /// The error's rate: `rate - reference rate` (no kick, with the reference differentiated by
    /// the loop that owns it).
    #[default]
    Error,
    /// The measured rate alone (the reference's rate is ignored).
    Measurement,
}

/// Sign convention of a PID's error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorSign {
    ReferenceMinusMeasured,
    MeasuredMinusReference,
}

impl DeclaredGains for PidGains {
    const FIELDS: &'static [GainField<Self>] = gain_fields![kp: Finite, ki: Finite, kd: Finite];

    fn check_rest(&self, path: &str, v: &mut Validator) {
        if let Some(l) = self.integral_limit {
            v.positive(l, &format!("{path}.integral_limit"));
        }
    }
}
