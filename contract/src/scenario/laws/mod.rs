//! `[attitude]` and `[position]`: the two loops, their laws and the laws' gains.
//!
//! - `attitude`: the inner loop and its laws (gains per attitude axis);
//! - `position`: the outer loop, its horizontal law (gains per `x`, `y`) and its altitude law;
//! - `gains`: the gains both loops use (PID) and how a gain set declares its checks.
//!
//! A law's gains are checked by declaration: each gain set implements `DeclaredGains`, a table
//! of its fields and the rule each meets, and one checker applies every table. A new law is a
//! variant, one arm of its loop's `parts` (its name and its gains) and the declaration.

use serde::{Deserialize, Serialize};

use super::validate::Validator;
use crate::time::period_ns;

mod attitude;
mod gains;
mod position;

pub use attitude::*;
pub use gains::*;
pub use position::*;

/// `[attitude.law.plugin]`: a registered law chosen by name, with its own parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PluginLaw {
    /// The name the law was registered under.
    pub name: String,
    /// Handed to the law's constructor as they are (it checks them and names what is wrong).
    #[serde(default)]
    pub params: toml::Table,
}

impl PluginLaw {
    /// The number parameter `name` (an integer is taken as a float), or `default` when absent.
    pub fn number(&self, name: &str, default: Option<f64>) -> Result<f64, String> {
        match self.params.get(name) {
            Some(toml::Value::Float(x)) if x.is_finite() => Ok(*x),
            Some(toml::Value::Integer(i)) => Ok(*i as f64),
            Some(other) => Err(format!("params.{name}: must be a finite number (got {other})")),
            None => default.ok_or_else(|| format!("params.{name}: required")),
        }
    }

    /// Refuses parameters the law does not know: a typo must not leave a default in place.
    pub fn reject_unknown(&self, known: &[&str]) -> Result<(), String> {
        match self.params.keys().find(|k| !known.contains(&k.as_str())) {
            Some(k) => Err(format!("params.{k}: unknown parameter (this law takes {})", known.join(", "))),
            None => Ok(()),
        }
    }
}

/// A loop's rate: whole nanoseconds, and a whole number of plant periods (a loop reads the
/// states the plant publishes).
fn check_loop_rate(rate: u32, path: &str, plant_period: Option<u64>, v: &mut Validator) {
    match (period_ns(rate), plant_period) {
        (None, _) => v.fail(path, format!("{rate} Hz does not divide a second into whole nanoseconds")),
        (Some(p), Some(pp)) if p % pp != 0 => v.fail(
            path,
            format!(
                "the loop period ({p} ns) must be a whole number of plant periods ({pp} ns): a loop reads published states"
            ),
        ),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::gains::DeclaredGains;
    use super::*;

    /// Each declared field is a key of the file (an unknown key fails to parse) and reads its own
    /// field: the error paths name what the user wrote. `extra`: the set's other required keys.
    fn declared<G: DeclaredGains + serde::de::DeserializeOwned>(extra: &str) {
        let mut src: String = G::FIELDS.iter().enumerate().map(|(i, (key, _, _))| format!("{key} = {i}.5\n")).collect();
        src += extra;
        let gains: G = toml::from_str(&src).unwrap_or_else(|e| panic!("{src}: {e}"));
        for (i, (key, value, _)) in G::FIELDS.iter().enumerate() {
            assert_eq!(value(&gains), i as f64 + 0.5, "{key}");
        }
    }

    #[test]
    fn every_declaration_names_its_fields() {
        let sign = "error_sign = \"measured_minus_reference\"\n";
        declared::<PidGains>(sign);
        declared::<SignExactGains>("");
        declared::<SignRobustGains>("");
        declared::<SatGains>("");
        declared::<SatRobustGains>("");
        declared::<ApproxGains>("");
        declared::<MixedGains>("");
        declared::<Ch7Gains>("");
        declared::<ExampleSignGains>("");
        declared::<ExamplePidGains>(sign);
        declared::<CsmcSwitchingGains>("");
        declared::<CsmcGains>("");
        declared::<RobustTerm>("");
        declared::<AgileGains>("");
        declared::<CsmcIntegralGains>("");
    }
}
