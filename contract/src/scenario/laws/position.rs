//! `[position]`: the outer loop, its horizontal law (gains per `x`, `y`) and its altitude law
//! (one gain set), with their checks.

use serde::{Deserialize, Serialize};

use super::gains::{CheckGains, DeclaredGains, GainField, PidGains, gain_fields};
use super::{PluginLaw, check_loop_rate};
use crate::scenario::validate::Validator;

/// The outer loop: x and y by one law, altitude by its own, yaw reference held.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionConfig {
    /// Hz (default 100); its period is a whole number of plant periods.
    #[serde(default = "default_position_rate")]
    pub rate_hz: u32,
    /// Limit on the tilt of the attitude reference, degrees (0 < limit < 90). Absent: none (thesis).
    #[serde(default)]
    pub tilt_limit_deg: Option<f64>,
    pub law: PositionLawConfig,
    /// The altitude law; required, except with a plugin `law`, which flies all three axes.
    #[serde(default)]
    pub altitude: Option<PositionLawConfig>,
}

fn default_position_rate() -> u32 {
    100
}
impl PositionConfig {
    pub(crate) fn check_rate(&self, plant_period: Option<u64>, v: &mut Validator) {
        check_loop_rate(self.rate_hz, "position.rate_hz", plant_period, v);
    }

    /// The tilt limit, and which law flies which axes with what gains.
    pub(crate) fn validate(&self, v: &mut Validator) {
        if let Some(t) = self.tilt_limit_deg {
            v.check(t > 0.0 && t < 90.0, "position.tilt_limit_deg", || format!("must be within (0, 90) (got {t})"));
        }
        match (&self.law, &self.altitude) {
            (PositionLawConfig::Plugin(pl), alt) => {
                v.check(!pl.name.trim().is_empty(), "position.law.plugin.name", || "must name a registered law".into());
                v.check(alt.is_none(), "position.altitude", || {
                    "a plugin position law flies altitude too: remove [position.altitude]".into()
                });
            }
            (law, Some(alt)) => {
                law.check_gains("position.law", true, v);
                if matches!(alt, PositionLawConfig::Plugin(_)) {
                    v.fail(
                        "position.altitude.plugin",
                        "a plugin flies the whole outer loop: make it position.law".into(),
                    );
                } else {
                    alt.check_gains("position.altitude", false, v);
                }
            }
            (law, None) => {
                law.check_gains("position.law", true, v);
                v.fail(
                    "position.altitude",
                    "required: the altitude law (e.g. [position.altitude.csmc_integral])".into(),
                );
            }
        }
    }
}

/// Gains for x and y.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct XyGains<G> {
    /// The x axis's gains.
    pub x: G,
    /// The y axis's gains.
    pub y: G,
}

/// A position law. `e = reference - position`, `e_dot = reference rate - velocity`, output `w`:
/// `pitch_ref = w_x`, `roll_ref = -w_y` (at zero yaw), thrust `m0 g (1 + w_z)` (notes, ch. 6-7).
/// For `law`, the gains are given per axis (`x`, `y`); for `altitude`, once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum PositionLawConfig {
    /// PID (Tables 3.3, 7.3 position rows).
    Pid(AxesOrOne<PidGains>),
    /// CSMC with switching term, eq 6.3.
    CsmcSwitching(AxesOrOne<CsmcSwitchingGains>),
    /// CSMC for uncertain mass, eqs 6.10/7.3 (Table 7.2).
    Csmc(AxesOrOne<CsmcGains>),
    /// Agile adaptive-surface law, eq 7.4 (Table 7.4).
    Agile(AxesOrOne<AgileGains>),
    /// CSMC plus integral action: removes the sag under mass error (the rig's altitude default).
    CsmcIntegral(AxesOrOne<CsmcIntegralGains>),
    /// A whole outer loop from another crate (x, y and altitude), registered under `name` (see
    /// `position_ctl::plugin`). Only as `position.law`, without `position.altitude`.
    Plugin(PluginLaw),
}

impl PositionLawConfig {
    /// The law's name in the scenario file and its gains (`None`: a plugin's parameters, the
    /// plugin's to check): the one list of the laws.
    fn parts(&self) -> (&'static str, Option<&dyn AxesOrOneGains>) {
        match self {
            Self::Pid(g) => ("pid", Some(g)),
            Self::CsmcSwitching(g) => ("csmc_switching", Some(g)),
            Self::Csmc(g) => ("csmc", Some(g)),
            Self::Agile(g) => ("agile", Some(g)),
            Self::CsmcIntegral(g) => ("csmc_integral", Some(g)),
            Self::Plugin(_) => ("plugin", None),
        }
    }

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

    /// The gains under `base` (`position.law` with `horizontal`, `position.altitude` without).
    fn check_gains(&self, base: &str, horizontal: bool, v: &mut Validator) {
        if let (name, Some(gains)) = self.parts() {
            gains.check(&format!("{base}.{name}"), horizontal, v);
        }
    }
}

/// Either one gain set (altitude) or one per horizontal axis (`x`, `y`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum AxesOrOne<G> {
    Xy(XyGains<G>),
    One(G),
}

/// [`AxesOrOne`] of any declared gain set.
trait AxesOrOneGains {
    /// The horizontal law takes a set per axis, altitude one set.
    fn check(&self, base: &str, horizontal: bool, v: &mut Validator);
}

impl<G: DeclaredGains> AxesOrOneGains for AxesOrOne<G> {
    fn check(&self, base: &str, horizontal: bool, v: &mut Validator) {
        match (self, horizontal) {
            (AxesOrOne::Xy(xy), true) => {
                xy.x.check(&format!("{base}.x"), v);
                xy.y.check(&format!("{base}.y"), v);
            }
            (AxesOrOne::One(g), false) => g.check(base, v),
            (AxesOrOne::Xy(_), false) => v.fail(base, "altitude takes one gain set, not `x` and `y`".into()),
            (AxesOrOne::One(_), true) => {
                v.fail(base, "give the horizontal gains per axis: `x = {...}` and `y = {...}`".into())
            }
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CsmcSwitchingGains {
    /// Slope of the sliding surface `s = a2 e + e_dot`, 1/s.
    pub a2: f64,
    /// Gain on `s` (eq 6.3).
    pub k3: f64,
    /// `L = max |d1|`, m/s^2.
    pub disturbance_bound: f64,
}
impl DeclaredGains for CsmcSwitchingGains {
    const FIELDS: &'static [GainField<Self>] =
        gain_fields![a2: Positive, k3: NonNegative, disturbance_bound: NonNegative];
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CsmcGains {
    /// Slope of the sliding surface `s = a2 e + e_dot`, 1/s.
    pub a2: f64,
    /// Gain on `s` (eqs 6.10/7.3).
    pub k3: f64,
    /// Gain on `e_dot` (eq 7.3: `(k4/T) e_dot`).
    pub k4: f64,
    /// Documented variant: add 6.3's robust term in boundary-layer form, `(m0/T) L sat(s/eps)`.
    #[serde(default)]
    pub robust: Option<RobustTerm>,
}
impl DeclaredGains for CsmcGains {
    const FIELDS: &'static [GainField<Self>] = gain_fields![a2: Positive, k3: NonNegative, k4: NonNegative];

    fn check_rest(&self, path: &str, v: &mut Validator) {
        if let Some(r) = &self.robust {
            r.check(&format!("{path}.robust"), v);
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobustTerm {
    /// `L`, m/s^2 (>= 0).
    pub disturbance_bound: f64,
    /// Boundary-layer width (> 0).
    pub eps: f64,
}
impl DeclaredGains for RobustTerm {
    const FIELDS: &'static [GainField<Self>] = gain_fields![disturbance_bound: NonNegative, eps: Positive];
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgileGains {
    /// In the surface `s = (1/(|e| + a2) + a3) e + e_dot` (eq 7.4), m: the slope is steep near `e = 0`.
    pub a2: f64,
    /// The surface's slope far from the reference, 1/s (eq 7.4).
    pub a3: f64,
    /// In the gain `1/(|s| + k3) + k4` on `s` (eq 7.4).
    pub k3: f64,
    /// The gain on `s` far from the surface (eq 7.4).
    pub k4: f64,
}
impl DeclaredGains for AgileGains {
    const FIELDS: &'static [GainField<Self>] =
        gain_fields![a2: Positive, a3: NonNegative, k3: Positive, k4: NonNegative];
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CsmcIntegralGains {
    /// Slope of the sliding surface `s = a2 e + e_dot`, 1/s.
    pub a2: f64,
    /// Gain on `s`, as in `csmc`.
    pub k3: f64,
    /// Gain on `e_dot`, as in `csmc`.
    pub k4: f64,
    /// Integral gain on `e`, 1/(m s) (>= 0).
    pub ki: f64,
    /// Clamp on `|ki int(e)|`, dimensionless (> 0).
    pub integral_limit: f64,
}
impl DeclaredGains for CsmcIntegralGains {
    const FIELDS: &'static [GainField<Self>] =
        gain_fields![a2: Positive, k3: NonNegative, k4: NonNegative, ki: NonNegative, integral_limit: Positive];
}
