//! The bridge processes of a run with a remote role: `rig bridge` on the simulator host (started
//! by `rig run --remote attitude`) and `rig join` on the remote host, which connects to it, checks
//! the layouts, starts the role there and forwards its topics.
//!
//! Every bridged topic has one thread per direction, asleep on its source (an iceoryx2 listener,
//! or a Zenoh subscriber's ring buffer): a message crosses as soon as it is published, and a slow
//! side loses the oldest messages (counted by sequence number) instead of blocking anything. The
//! simulator host's bridge sends a heartbeat every 20 ms that the remote bridge echoes: round trips
//! on one clock, and a lost link when no echo came for `[remote] link_timeout_ms`.
//!
//! Here: the two commands' arguments and what both ends share; `forward` (the forwarding
//! threads), `simulator` (`rig bridge`), `remote` (`rig join`), `auth` (who may join) and `seat`
//! (one joiner per role).

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use anyhow::{Result, anyhow, bail};
use rig_bridge::Auth;
use rig_contract::msg::Role;
use rig_metrics::link::LinkReport;
use zenoh::Wait;

use crate::common::ProcessArgs;

mod auth;
mod forward;
mod remote;
pub mod seat;
mod simulator;

pub use auth::{check_listen, check_remote, count_peers, join_auth, read_secret};
pub use forward::Forwarding;
pub use remote::join;
pub use simulator::main;

/// `rig bridge` arguments (the launcher passes them).
#[derive(clap::Args, Debug, Clone)]
pub struct BridgeArgs {
    #[command(flatten)]
    pub process: ProcessArgs,
    /// The remote role.
    #[arg(long, default_value = "attitude")]
    pub role: String,
    /// The run folder (`link.json` goes there).
    #[arg(long)]
    pub out: PathBuf,
}

/// `rig join` arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct JoinArgs {
    /// The run to join (`rig run --remote` prints it).
    #[arg(long)]
    pub run_id: String,
    /// The simulator host's bridge endpoint, e.g. `tcp/10.0.0.1:7447`.
    #[arg(long)]
    pub connect: String,
    /// The user name this host joins as (one of the simulator host's `[remote] peers_file`).
    #[arg(long)]
    pub user: Option<String>,
    /// A file whose first line is the password.
    #[arg(long)]
    pub password_file: Option<PathBuf>,
    /// Where this host keeps the run's scenario (default: a folder under the system's temp dir).
    #[arg(short = 'o', long)]
    pub out: Option<PathBuf>,
    /// How long to keep trying to reach the simulator host, s.
    #[arg(long, default_value_t = 30)]
    pub timeout_s: u64,
}

/// What the forwarding threads share.
#[derive(Default)]
struct Shared {
    stop: AtomicBool,
    /// Remote host: when the newest heartbeat arrived (CLOCK_MONOTONIC ns).
    last_ping_ns: AtomicU64,
    /// Simulator host: the newest state sequence sent to the remote loop.
    newest_state_seq: AtomicU64,
    /// Remote host: this clock minus the simulator host's, ns (heartbeat estimate).
    clock_offset_ns: Mutex<Vec<i64>>,
    report: Mutex<LinkReport>,
    error: Mutex<Option<String>>,
}

impl Shared {
    fn fail(&self, what: String) {
        self.error.lock().expect("not poisoned").get_or_insert(what);
        self.stop.store(true, Ordering::SeqCst);
    }

    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    fn count(&self, topic: &str, dropped: u64) {
        fn add(m: &mut std::collections::BTreeMap<String, u64>, topic: &str, n: u64) {
            // The topic's name is allocated once, not for every message.
            match m.get_mut(topic) {
                Some(v) => *v += n,
                None => {
                    m.insert(topic.to_string(), n);
                }
            }
        }
        let mut r = self.report.lock().expect("not poisoned");
        add(&mut r.forwarded, topic, 1);
        if dropped > 0 {
            add(&mut r.dropped, topic, dropped);
        }
    }

    fn offset_ns(&self) -> i64 {
        let mut v = self.clock_offset_ns.lock().expect("not poisoned").clone();
        if v.is_empty() {
            return 0;
        }
        v.sort_unstable();
        v[v.len() / 2]
    }
}

/// Which end of the link this bridge is.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Side {
    Simulator,
    Remote,
}

/// A Zenoh session with the bridge's settings (no scouting, 1 s lease, TCP).
pub fn open_session(listen: &[String], connect: &[String], auth: &Auth) -> Result<zenoh::Session> {
    let cfg = rig_bridge::zenoh_config(listen, connect, auth).map_err(|e| anyhow!(e))?;
    zenoh::open(cfg).wait().map_err(|e| {
        anyhow!(
            "cannot open the Zenoh session (listen {listen:?}, connect {connect:?}): {e}; is the address this host's and the port free?"
        )
    })
}

/// Pins the calling thread (and every thread it starts from now on) to `core`.
fn pin(core: Option<usize>) {
    let report = rig_runtime::rt::apply(&rig_runtime::rt::RtRequest { core, ..Default::default() });
    for w in report.warnings {
        eprintln!("rig bridge: warning: {w}");
    }
}

fn role_of(name: &str) -> Result<Role> {
    match name {
        "attitude" => Ok(Role::Attitude),
        other => bail!("`{other}` cannot run on another host (only `attitude` can, for now)"),
    }
}
