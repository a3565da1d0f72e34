//! How a run ended, in terms every mode can state: the simulation's outcome, the recorder's last
//! state, a log's end metadata. The run summary reads it, so the summary needs neither the
//! simulator nor the processes.

/// How a run ended, as the summary needs it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunEnd {
    /// Sim time reached, ns.
    pub end_ns: u64,
    /// Plant steps integrated.
    pub steps: u64,
    /// `(sim time in ns, what was past which bound)` when the run diverged.
    pub divergence: Option<(u64, String)>,
    /// Rotor commands the plant refused as non-finite.
    pub rejected_commands: u64,
}
