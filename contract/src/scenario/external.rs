//! `[external]`: loops run by processes that are not the rig's (docs/contract.md), and what the
//! rig starts for them, with their checks.

use serde::{Deserialize, Serialize};

use super::Scenario;
use super::validate::Validator;

/// The longest the rig waits for an external process, s: one day.
pub const MAX_EXTERNAL_TIMEOUT_S: f64 = 86_400.0;

/// `[external]`: which loops another process flies (`rig run --external attitude`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExternalConfig {
    /// The attitude loop is external.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub attitude: Option<ExternalLoop>,
    /// The position loop is external.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position: Option<ExternalLoop>,
    /// How long the rig waits for an external process, s (default 120): to join the run, and in
    /// lockstep for each answer to a release. Beyond it the run fails naming the process.
    #[serde(default = "default_timeout_s")]
    pub timeout_s: f64,
}

/// One external loop.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExternalLoop {
    /// The program and its arguments that `rig run` starts for the loop (an argv: no shell), with
    /// `--run-id ID --scenario FILE` appended and `RIG_RUN_ID` / `RIG_SCENARIO` set. Empty: the
    /// user starts the process (the launcher prints how). A relative program path is taken from
    /// where rig runs, as a shell would (`./prog`, or a name looked up on `PATH`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub command: Vec<String>,
}

fn default_timeout_s() -> f64 {
    120.0
}

impl Default for ExternalConfig {
    fn default() -> Self {
        Self { attitude: None, position: None, timeout_s: default_timeout_s() }
    }
}

/// A loop an external process may fly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExternalRole {
    Attitude,
    Position,
}

impl ExternalRole {
    /// The loop's name in the scenario (`external.<name>`) and on the command line.
    pub fn key(self) -> &'static str {
        match self {
            ExternalRole::Attitude => "attitude",
            ExternalRole::Position => "position",
        }
    }
}

impl ExternalConfig {
    /// The external loops, attitude first.
    pub fn loops(&self) -> impl Iterator<Item = (ExternalRole, &ExternalLoop)> {
        [(ExternalRole::Attitude, &self.attitude), (ExternalRole::Position, &self.position)]
            .into_iter()
            .filter_map(|(r, l)| l.as_ref().map(|l| (r, l)))
    }

    /// The loop `role`, if it is external.
    pub fn get(&self, role: ExternalRole) -> Option<&ExternalLoop> {
        match role {
            ExternalRole::Attitude => self.attitude.as_ref(),
            ExternalRole::Position => self.position.as_ref(),
        }
    }

    pub(crate) fn validate(&self, v: &mut Validator) {
        let t = self.timeout_s;
        v.check(t.is_finite() && t > 0.0 && t <= MAX_EXTERNAL_TIMEOUT_S, "external.timeout_s", || {
            format!("must be > 0 and at most {MAX_EXTERNAL_TIMEOUT_S} s (a day) (got {t})")
        });
        for (role, l) in self.loops() {
            let path = format!("external.{}.command", role.key());
            if let Some(program) = l.command.first() {
                v.check(!program.trim().is_empty(), &path, || "the program (its first word) must not be empty".into());
            }
            v.check(l.command.iter().all(|a| !a.contains('\0')), &path, || "an argument holds a NUL byte".into());
        }
    }
}

impl Scenario {
    /// Whether `role` is flown by an external process.
    pub fn is_external(&self, role: ExternalRole) -> bool {
        self.external.as_ref().is_some_and(|e| e.get(role).is_some())
    }

    /// The checks that tie `[external]` to the rest of the scenario: what an external loop needs
    /// from the rig, and what the rig cannot do to a loop it does not run.
    pub(crate) fn check_external(&self, v: &mut Validator) {
        let Some(e) = &self.external else { return };
        e.validate(v);
        if e.attitude.is_some() {
            v.check(self.timing().position_period_ns.is_some(), "external.attitude", || {
                "an external attitude loop takes its setpoints from the rig's position loop, and this scenario's \
                 reference is flown by the attitude loop itself (no [position] loop)"
                    .into()
            });
        }
        if e.position.is_some() {
            v.check(self.timing().position_period_ns.is_some(), "external.position", || {
                "this scenario has no position loop to make external".into()
            });
        }
        // Controller events act inside the rig's own loop: refused where that loop is another's.
        for (i, ev) in self.events.iter().enumerate() {
            let Some(c) = &ev.controller else { continue };
            for (role, _) in e.loops() {
                let prefix = format!("{}.", role.key());
                if c.set.keys().any(|k| k.starts_with(&prefix)) {
                    v.fail(
                        &format!("events.{i}.controller"),
                        format!(
                            "changes the {} loop's controller, but that loop is external: the rig cannot change \
                             the law of a process it does not run (plant-side events, rotor, gust, turbulence \
                             and sensor, do apply)",
                            role.key()
                        ),
                    );
                }
            }
        }
    }
}
