//! A run with a remote role: the link through the two bridges, as the simulator host measured it.

use serde::{Deserialize, Serialize};

/// Link health and round trips, as the simulator host's bridge measured them.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LinkReport {
    pub pings_sent: u64,
    pub pongs_received: u64,
    /// Round trip through both bridges' Zenoh sessions, us (the simulator host's clock only).
    pub rtt_p50_us: f64,
    pub rtt_p99_us: f64,
    pub rtt_max_us: f64,
    /// Half the median round trip: the one-way estimate (symmetric link assumed).
    pub one_way_estimate_us: f64,
    /// Messages forwarded each way, per topic.
    pub forwarded: std::collections::BTreeMap<String, u64>,
    /// Messages lost crossing (sequence gaps at the receiving bridge, ring-buffer drops), per topic.
    pub dropped: std::collections::BTreeMap<String, u64>,
    /// Rotor commands that arrived when two newer states had already been sent to the remote loop.
    pub late_commands: u64,
    /// `(at, seconds)` of every period without a heartbeat longer than the link timeout.
    pub outages: Vec<(f64, f64)>,
    /// Every `rig join` refused because the role was taken, with who asked and who flies it.
    #[serde(default)]
    pub refused_joins: Vec<String>,
}
