//! `[remote]`: a role on another host (`rig run --remote attitude`), met by the simulator host's
//! bridge, with its checks.

use serde::{Deserialize, Serialize};

use super::rig::check_timeout_ms;
use super::validate::Validator;
use crate::endpoint;

/// The longest a run waits for a remote role to join, s: one day.
pub const MAX_JOIN_TIMEOUT_S: u64 = 86_400;

/// `[remote]`: how the simulator host's bridge meets a remote role (see the `rig-bridge` crate).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemoteConfig {
    /// The Zenoh endpoint the bridge listens on (default `tcp/127.0.0.1:7447`: this host only).
    #[serde(default = "default_remote_listen")]
    pub listen: String,
    /// Required to listen on every interface (`0.0.0.0`, `[::]`): nothing does unless asked.
    #[serde(default)]
    pub listen_on_all_interfaces: bool,
    /// Zenoh's user/password dictionary of the peers allowed to join, `user:password` per line,
    /// readable by its owner only (`chmod 600`). Required unless `listen` is loopback; absent on
    /// loopback: any process of this host may join (a warning says so).
    #[serde(default)]
    pub peers_file: Option<std::path::PathBuf>,
    /// What a lost link does to the run once it comes back: go on (default) or end the run.
    #[serde(default)]
    pub on_link_loss: LinkLoss,
    /// No heartbeat for this long is a lost link, ms (default 200).
    #[serde(default = "default_link_timeout")]
    pub link_timeout_ms: u64,
    /// How long `rig run` waits for the remote role to join, s (default 120).
    #[serde(default = "default_join_timeout")]
    pub join_timeout_s: u64,
}

fn default_remote_listen() -> String {
    "tcp/127.0.0.1:7447".into()
}
fn default_link_timeout() -> u64 {
    200
}
fn default_join_timeout() -> u64 {
    120
}

impl Default for RemoteConfig {
    fn default() -> Self {
        Self {
            listen: default_remote_listen(),
            listen_on_all_interfaces: false,
            peers_file: None,
            on_link_loss: LinkLoss::default(),
            link_timeout_ms: default_link_timeout(),
            join_timeout_s: default_join_timeout(),
        }
    }
}

/// What a lost link to a remote role does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkLoss {
    /// The plant's watchdog holds the failsafe; when commands are back, the run goes on.
    #[default]
    Resume,
    /// The run ends (what was recorded is kept).
    End,
}

impl RemoteConfig {
    /// Upper bounds of its waits (they become `Duration`s in the bridge and the launcher).
    pub(crate) fn check_time_limits(&self, v: &mut Validator) {
        check_timeout_ms(self.link_timeout_ms, "remote.link_timeout_ms", v);
        v.check(self.join_timeout_s <= MAX_JOIN_TIMEOUT_S, "remote.join_timeout_s", || {
            format!("at most {MAX_JOIN_TIMEOUT_S} s (a day) (got {})", self.join_timeout_s)
        });
    }

    /// The listen address (numeric forms here; a host name is resolved when the run starts, and
    /// the bridge checks what it resolves to the same way), the peers file and the link timeout.
    pub(crate) fn validate(&self, v: &mut Validator) {
        match endpoint::tcp_host_port(&self.listen) {
            Err(e) => v.fail("remote.listen", e),
            Ok((host, _)) => {
                let scope = endpoint::literal_ip(host).map(|ip| endpoint::scope(&[ip]));
                v.check(
                    scope != Some(endpoint::Scope::AllInterfaces) || self.listen_on_all_interfaces,
                    "remote.listen",
                    || {
                        format!(
                            "`{}` listens on every interface: set remote.listen_on_all_interfaces = true to mean it",
                            self.listen
                        )
                    },
                );
            }
        }
        if let Some(p) = &self.peers_file {
            v.check(!p.as_os_str().is_empty(), "remote.peers_file", || {
                "is empty: name the file of `user:password` lines".into()
            });
        }
        v.check(self.link_timeout_ms >= 20, "remote.link_timeout_ms", || {
            "must be >= 20 (the heartbeat is 20 ms)".into()
        });
    }
}
