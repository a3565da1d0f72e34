//! The rig between hosts: chosen rig topics forwarded between a host's iceoryx2 bus and Zenoh,
//! with the same fixed-size payloads byte for byte.
//!
//! A run with a remote role has two bridges: the simulator host's (`rig bridge`, started by
//! `rig run --remote attitude`) listens on the scenario's `[remote] listen` endpoint and accepts only
//! peers of its user/password dictionary; the remote host's (`rig join`) connects, asks for the run
//! ([`Hello`]: layout version, message sizes, the scenario), checks it, and starts the role there.
//! Each bridged topic has one forwarding thread per direction that sleeps on its source (an
//! iceoryx2 listener or a Zenoh subscriber), so a message crosses as soon as it is published, with
//! no polling interval; Zenoh subscribers use a ring buffer, so a slow bridge drops the oldest
//! (counted by sequence number) and never blocks the other side.

pub mod wire;

use rig_contract::msg::Role;
use serde::{Deserialize, Serialize};

/// Zenoh key of a rig topic of a run: `rig/<run id>/<topic>`.
pub fn key(run_id: &str, topic: &str) -> String {
    format!("rig/{run_id}/{topic}")
}

/// What the simulator host tells a joining peer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    pub run_id: String,
    /// The role the peer is to run.
    pub role: String,
    pub layout_version: u32,
    /// `(type name, size in bytes)` of every message type the bridges carry.
    pub layouts: Vec<(String, usize)>,
    /// The run's scenario, as TOML.
    pub scenario: String,
}

/// Heartbeat from the simulator host's bridge, echoed back by the remote one.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Ping {
    pub seq: u64,
    /// Sender's CLOCK_MONOTONIC at send.
    pub sent_ns: u64,
    /// The sender's newest round trip, ns (so the echoing side can estimate its clock offset).
    pub last_rtt_ns: u64,
}

/// Direction of a bridged topic: declared with the run's graph.
pub use rig_contract::graph::Direction;

/// The topics a remote role needs, each with its direction, from the run's graph
/// ([`rig_contract::graph::Graph::bridged`]); `None` for a role that cannot be remote.
pub fn topics_for(role: Role, s: &rig_contract::scenario::Scenario) -> Option<Vec<(String, Direction)>> {
    rig_contract::graph::Graph::of(s, Some(role)).bridged(role)
}

/// The Zenoh configuration of a bridge: no scouting, no gossip (a rig connects to exactly the
/// endpoint it is told), a 1 s lease so a lost link shows within a second, TCP only.
pub fn zenoh_config(listen: &[String], connect: &[String], auth: &Auth) -> Result<zenoh::Config, String> {
    let mut c = zenoh::Config::default();
    let mut set = |k: &str, v: String| c.insert_json5(k, &v).map_err(|e| format!("zenoh config `{k}`: {e}"));
    set("mode", "\"peer\"".into())?;
    set("scouting/multicast/enabled", "false".into())?;
    set("scouting/gossip/enabled", "false".into())?;
    set("listen/endpoints", serde_json::to_string(listen).expect("strings"))?;
    // Keep retrying a lost connection quickly (Zenoh's default backs off to 4 s): a link that
    // comes back is used again within half a second.
    let connect: Vec<String> =
        connect
            .iter()
            .map(|e| {
                if e.contains('#') {
                    e.clone()
                } else {
                    format!("{e}#retry_period_init_ms=100;retry_period_max_ms=500")
                }
            })
            .collect();
    set("connect/endpoints", serde_json::to_string(&connect).expect("strings"))?;
    set("transport/link/tx/lease", "1000".into())?;
    set("transport/link/tx/keep_alive", "4".into())?;
    match auth {
        Auth::None => {}
        Auth::Dictionary(path) => {
            set("transport/auth/usrpwd/dictionary_file", serde_json::to_string(path).expect("a string"))?
        }
        Auth::User { user, password } => {
            set("transport/auth/usrpwd/user", serde_json::to_string(user).expect("a string"))?;
            set("transport/auth/usrpwd/password", serde_json::to_string(password).expect("a string"))?;
        }
    }
    Ok(c)
}

/// How a bridge authenticates.
#[derive(Debug, Clone, PartialEq)]
pub enum Auth {
    None,
    /// The listening side: Zenoh's user/password dictionary (`user:password` per line).
    Dictionary(String),
    /// The joining side.
    User {
        user: String,
        password: String,
    },
}

/// Whether a Zenoh endpoint listens on every interface (`0.0.0.0`, `[::]`).
pub fn is_wildcard(endpoint: &str) -> bool {
    let addr = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    addr.starts_with("0.0.0.0") || addr.starts_with("[::]")
}
