//! `[attitude]`: the inner loop, its law and the law's gains per attitude axis, with their checks.

use serde::{Deserialize, Serialize};

use super::gains::{CheckGains, DeclaredGains, ErrorSign, GainField, PidGains, gain_fields};
use super::{PluginLaw, check_loop_rate};
use crate::scenario::Axis;
use crate::scenario::validate::Validator;

/// The inner loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeConfig {
    /// Hz (default 1000); its period is a whole number of plant periods.
    #[serde(default = "default_attitude_rate")]
    pub rate_hz: u32,
    /// What `e_dot` is for the sliding-mode laws (eq 4.29 uses the body rate).
    #[serde(default)]
    pub error_rate: ErrorRate,
    pub law: AttitudeLawConfig,
}

fn default_attitude_rate() -> u32 {
    1000
}

impl AttitudeConfig {
    pub(crate) fn check_rate(&self, plant_period: Option<u64>, v: &mut Validator) {
        check_loop_rate(self.rate_hz, "attitude.rate_hz", plant_period, v);
    }
}

/// What the inner laws use as `e_dot`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorRate {
    /// The body rate itself (eq 4.29; the thesis).
    #[default]
    BodyRate,
    /// Body rate minus the setpoint's reference rate (a documented variant).
    RateError,
}

/// Gains per attitude axis; axes a plant does not have may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisGains<G> {
    // serde takes a missing `Option` as `None`; no `default` attribute, which would ask `G: Default`.
    /// Roll's gains; may be left out when the plant has no roll axis (the single-axis model).
    pub roll: Option<G>,
    /// Pitch's gains.
    pub pitch: Option<G>,
    /// Yaw's gains; may be left out when the plant has no yaw axis.
    pub yaw: Option<G>,
}

impl<G> AxisGains<G> {
    pub fn get(&self, axis: Axis) -> Option<&G> {
        match axis {
            Axis::Roll => self.roll.as_ref(),
            Axis::Pitch => self.pitch.as_ref(),
            Axis::Yaw => self.yaw.as_ref(),
        }
    }
}

/// The inner law and its gains. `e = angle - reference`, `s = a e + e_dot` (notes, ch. 4-5, 7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum AttitudeLawConfig {
    /// PID (eq 7.1, Tables 3.x and 7.3).
    Pid(AxisGains<PidGains>),
    /// Sign SMC with the exact model, eq 4.24: `u = -k sgn(s) - (J/l) a e_dot`.
    SignExact(AxisGains<SignExactGains>),
    /// Robust sign SMC, eq 4.40: `u = -(k1 + k2 |e_dot|) sgn(s)`.
    SignRobust(AxisGains<SignRobustGains>),
    /// Boundary layer, eq 5.6: `u = -k sat(s/eps) - (J/l) a e_dot`.
    Sat(AxisGains<SatGains>),
    /// Robust boundary layer, eq 5.11: `u = -(k1 + k2 |e_dot|) sat(s/eps)`.
    SatRobust(AxisGains<SatRobustGains>),
    /// Approximate sign, eq 5.2: `u = -k s / (|s| + eps2)`.
    Approx(AxisGains<ApproxGains>),
    /// Mixed, eq 5.17: `u = -k1a sat(s/eps) - (k1b + k2 |e_dot|) sgn(s)`.
    Mixed(AxisGains<MixedGains>),
    /// Chapter 7, eq 7.2: `u = -k1 sat(s/eps) - k2 e_dot` (Table 7.2).
    Ch7(AxisGains<Ch7Gains>),
    /// Sign SMC of the chapter 4.2 example plant, eq 4.10 (example plant only).
    ExampleSign(ExampleSignGains),
    /// PID of the chapter 4.2 example plant, Tables 4.1/4.2 (example plant only).
    ExamplePid(ExamplePidGains),
    /// A law from another crate, registered under `name` (see `attitude_ctl::plugin`).
    Plugin(PluginLaw),
}

/// A law's gains as its checks see them.
enum LawGains<'a> {
    /// One set per attitude axis.
    PerAxis(&'a dyn PerAxisGains),
    /// One set for the whole law (the example plant's laws).
    Whole(&'a dyn CheckGains),
    /// A plugin's parameters: the plugin's to check when it is built.
    Plugin(&'a PluginLaw),
}

/// [`AxisGains`] of any declared gain set.
trait PerAxisGains {
    fn axis(&self, axis: Axis) -> Option<&dyn CheckGains>;
}

impl<G: DeclaredGains> PerAxisGains for AxisGains<G> {
    fn axis(&self, axis: Axis) -> Option<&dyn CheckGains> {
        self.get(axis).map(|g| g as &dyn CheckGains)
    }
}

impl AttitudeLawConfig {
    /// The law's name in the scenario file and its gains: the one list of the laws.
    fn parts(&self) -> (&'static str, LawGains<'_>) {
        use LawGains::{PerAxis, Plugin, Whole};
        match self {
            Self::Pid(g) => ("pid", PerAxis(g)),
            Self::SignExact(g) => ("sign_exact", PerAxis(g)),
            Self::SignRobust(g) => ("sign_robust", PerAxis(g)),
            Self::Sat(g) => ("sat", PerAxis(g)),
            Self::SatRobust(g) => ("sat_robust", PerAxis(g)),
            Self::Approx(g) => ("approx", PerAxis(g)),
            Self::Mixed(g) => ("mixed", PerAxis(g)),
            Self::Ch7(g) => ("ch7", PerAxis(g)),
            Self::ExampleSign(g) => ("example_sign", Whole(g)),
            Self::ExamplePid(g) => ("example_pid", Whole(g)),
            Self::Plugin(p) => ("plugin", Plugin(p)),
        }
    }

    /// The name used in the scenario file.
    pub fn name(&self) -> &'static str {
        self.parts().0
    }

    /// The name a summary shows: a plugin's registered name.
    pub fn display_name(&self) -> String {
        match self {
            Self::Plugin(p) => p.name.clone(),
            other => other.name().to_string(),
        }
    }
    pub(crate) fn is_example(&self) -> bool {
        matches!(self, Self::ExampleSign(_) | Self::ExamplePid(_))
    }
    pub(crate) fn needs_model(&self) -> bool {
        !matches!(self, Self::Pid(_) | Self::ExampleSign(_) | Self::ExamplePid(_) | Self::Plugin(_))
    }

    /// The gains of every axis in `axes` (the plant's: each must be given), or the law's one set.
    pub(crate) fn check_gains(&self, axes: &[Axis], v: &mut Validator) {
        let (name, gains) = self.parts();
        let base = format!("attitude.law.{name}");
        match gains {
            LawGains::PerAxis(g) => {
                for &axis in axes {
                    match g.axis(axis) {
                        Some(g) => g.check(&format!("{base}.{}", axis.name()), v),
                        None => {
                            v.fail(&base, format!("gains for `{}` are missing: this plant has that axis", axis.name()))
                        }
                    }
                }
            }
            LawGains::Whole(g) => g.check(&base, v),
            LawGains::Plugin(p) => {
                v.check(!p.name.trim().is_empty(), "attitude.law.plugin.name", || "must name a registered law".into())
            }
        }
    }
}

/// PID of the chapter 4.2 example plant. On this first-order plant `e_dot = x_dot` contains `u`
/// itself, so the law is solved for `u` with the nominal model `f(x) = a1 x + a2 x^2`:
/// `u = (kp e + ki int(e) + kd sigma f(x)) / (1 - kd sigma)`, `sigma` the error sign.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExamplePidGains {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain, per s.
    pub ki: f64,
    /// Derivative gain, s.
    pub kd: f64,
    /// Which error the gains act on.
    pub error_sign: ErrorSign,
    /// Nominal linear coefficient (thesis: 1).
    pub a1: f64,
    /// Nominal quadratic coefficient (thesis: 1).
    pub a2: f64,
}

impl DeclaredGains for ExamplePidGains {
    const FIELDS: &'static [GainField<Self>] = gain_fields![kp: Finite, ki: Finite, kd: Finite, a1: Finite, a2: Finite];

    fn check_rest(&self, path: &str, v: &mut Validator) {
        let sigma = if self.error_sign == ErrorSign::MeasuredMinusReference { 1.0 } else { -1.0 };
        v.check((1.0 - self.kd * sigma).abs() > 1e-9, &format!("{path}.kd"), || {
            "with this kd and error sign the algebraic loop u = ... + kd e_dot(u) has no solution".into()
        });
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignExactGains {
    /// Slope of the sliding surface `s = a e + e_dot`, 1/s.
    pub a: f64,
    /// Switching gain on `sgn(s)`, in the law's output units.
    pub k: f64,
}
impl DeclaredGains for SignExactGains {
    const FIELDS: &'static [GainField<Self>] = gain_fields![a: Positive, k: NonNegative];
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignRobustGains {
    /// Slope of the sliding surface `s = a e + e_dot`, 1/s.
    pub a: f64,
    /// Constant part of the switching gain `k1 + k2 |e_dot|`, in the law's output units.
    pub k1: f64,
    /// Rate part of the switching gain, in the law's output units per rad/s.
    pub k2: f64,
}
impl DeclaredGains for SignRobustGains {
    const FIELDS: &'static [GainField<Self>] = gain_fields![a: Positive, k1: NonNegative, k2: NonNegative];
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SatGains {
    /// Slope of the sliding surface `s = a e + e_dot`, 1/s.
    pub a: f64,
    /// Gain on `sat(s/eps)`, in the law's output units.
    pub k: f64,
    /// Boundary-layer width on `s`, rad/s.
    pub eps: f64,
}
impl DeclaredGains for SatGains {
    const FIELDS: &'static [GainField<Self>] = gain_fields![a: Positive, k: NonNegative, eps: Positive];
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SatRobustGains {
    /// Slope of the sliding surface `s = a e + e_dot`, 1/s.
    pub a: f64,
    /// Constant part of the gain `k1 + k2 |e_dot|` on `sat(s/eps)`, in the law's output units.
    pub k1: f64,
    /// Rate part of that gain, in the law's output units per rad/s.
    pub k2: f64,
    /// Boundary-layer width on `s`, rad/s.
    pub eps: f64,
}
impl DeclaredGains for SatRobustGains {
    const FIELDS: &'static [GainField<Self>] =
        gain_fields![a: Positive, k1: NonNegative, k2: NonNegative, eps: Positive];
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApproxGains {
    /// Slope of the sliding surface `s = a e + e_dot`, 1/s.
    pub a: f64,
    /// Gain on `s / (|s| + eps2)`, in the law's output units.
    pub k: f64,
    /// Smoothing of the approximate sign, rad/s.
    pub eps2: f64,
}
impl DeclaredGains for ApproxGains {
    const FIELDS: &'static [GainField<Self>] = gain_fields![a: Positive, k: NonNegative, eps2: Positive];
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MixedGains {
    /// Slope of the sliding surface `s = a e + e_dot`, 1/s.
    pub a: f64,
    /// Gain on `sat(s/eps)`, in the law's output units.
    pub k1a: f64,
    /// Constant part of the gain `k1b + k2 |e_dot|` on `sgn(s)`, in the law's output units.
    pub k1b: f64,
    /// Rate part of that gain, in the law's output units per rad/s.
    pub k2: f64,
    /// Boundary-layer width on `s`, rad/s.
    pub eps: f64,
}
impl DeclaredGains for MixedGains {
    const FIELDS: &'static [GainField<Self>] =
        gain_fields![a: Positive, k1a: NonNegative, k1b: NonNegative, k2: NonNegative, eps: Positive];
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ch7Gains {
    /// Slope of the sliding surface `s = a e + e_dot`, 1/s.
    pub a: f64,
    /// Gain on `sat(s/eps)`, in the law's output units (Table 7.2).
    pub k1: f64,
    /// Gain on `e_dot`, in the law's output units per rad/s.
    pub k2: f64,
    /// Boundary-layer width on `s`, rad/s.
    pub eps: f64,
}
impl DeclaredGains for Ch7Gains {
    const FIELDS: &'static [GainField<Self>] =
        gain_fields![a: Positive, k1: NonNegative, k2: NonNegative, eps: Positive];
}

/// Eq 4.10: `u = -k1 sgn(s) x^2 - k2 sgn(s) - a1 x`, with `s = e = x - x_ref`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExampleSignGains {
    /// Gain of the `sgn(s) x^2` term (eq 4.10).
    pub k1: f64,
    /// Gain of the `sgn(s)` term (eq 4.10).
    pub k2: f64,
    /// The known linear coefficient the law cancels (thesis: 1).
    pub a1: f64,
}
impl DeclaredGains for ExampleSignGains {
    const FIELDS: &'static [GainField<Self>] = gain_fields![k1: NonNegative, k2: NonNegative, a1: Finite];
}
