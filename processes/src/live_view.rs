//! The recorder's live view (`rig run --live ADDR`): `rig-live`'s server, on the recorder's core
//! at SCHED_OTHER, fed by the recorder's [`McapSink`](rig_recorder::McapSink) with every channel
//! (its encodings and schema as the log declares them) and message the log gets
//! (docs/decisions/0012-live-view.md, 0020-live-protocols.md).

use std::net::SocketAddr;

use anyhow::Result;
use rig_live::{LiveChannel, LiveOptions, LiveServer, LiveStartError};
use rig_metrics::timing::LiveSummary;

/// The address `rig run --live` serves on when given none: this machine only.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Messages between the recorder and the server: half a second of the rig's traffic (about
/// 8,500 messages/s at the default rates).
pub const QUEUE_CAPACITY: usize = 4096;

/// A running live view.
pub struct LiveView {
    server: LiveServer,
}

impl LiveView {
    /// Starts the server on `addr`, every thread of it pinned to `core` (the recorder's).
    pub fn start(addr: SocketAddr, core: Option<usize>) -> Result<Self> {
        let opts = LiveOptions::default().with_queue_capacity(QUEUE_CAPACITY).with_core(core);
        let server = LiveServer::start(addr, &opts).map_err(|e| anyhow::anyhow!(explain(&e)))?;
        Ok(Self { server })
    }

    /// The URL a client opens.
    pub fn url(&self) -> String {
        self.server.url()
    }

    /// The recorder's side, for [`McapSink::with_live`](rig_recorder::McapSink::with_live).
    pub fn tap(&self) -> Box<dyn rig_recorder::live::LiveTap> {
        Box::new(Feed { tap: self.server.tap(), channels: Vec::new() })
    }

    /// Stops the server (what is queued goes out first) and says what it did.
    pub fn finish(self) -> LiveSummary {
        let threads = describe_threads(&self.server.threads());
        let address = self.server.addr().to_string();
        let s = self.server.stop();
        LiveSummary {
            address,
            queue_capacity: QUEUE_CAPACITY as u64,
            clients_seen: s.clients_seen,
            clients_dropped: s.clients_dropped,
            offered: s.offered,
            unwatched: s.unwatched,
            dropped: s.dropped,
            sent: s.sent,
            lagged: s.lagged,
            threads,
        }
    }
}

/// The warning `rig run --live ADDR` gives when ADDR is not loopback: what it exposes, to whom.
pub fn exposure_warning(addr: SocketAddr) -> Option<String> {
    let ip = addr.ip().to_canonical();
    if ip.is_loopback() {
        return None;
    }
    let whom = if ip.is_unspecified() {
        format!("every host that reaches port {} on any interface of this machine", addr.port())
    } else {
        format!("every host that reaches {addr}")
    };
    Some(format!(
        "--live {addr} serves the run to {whom}, with no TLS and no authentication: every topic of its log (the plant's state and actuation, rotor commands, setpoints and references, controller internals, sensors and estimates, loop timing, machine stats and run events) to any Foxglove client that connects. Use --live 127.0.0.1:PORT and an SSH tunnel to keep it on this host"
    ))
}

/// Fails when `addr` cannot be listened on now, saying why and what to do: the launcher asks
/// before it starts any process (the recorder's own bind can still lose a race, and says the same).
pub fn check_free(addr: SocketAddr) -> Result<()> {
    match std::net::TcpListener::bind(addr) {
        Ok(_) => Ok(()),
        Err(source) => anyhow::bail!(explain(&LiveStartError::Bind { addr, source })),
    }
}

/// The error with what to do about it.
fn explain(e: &LiveStartError) -> String {
    let hint = match e {
        LiveStartError::Bind { source, .. } => match source.kind() {
            std::io::ErrorKind::AddrInUse => {
                "another program holds it (another `rig run --live`, a Foxglove bridge?): stop it, or choose another port with `--live 127.0.0.1:PORT`"
            }
            std::io::ErrorKind::AddrNotAvailable => {
                "it is not an address of this machine: use 127.0.0.1 (this machine only) or one of its own addresses"
            }
            std::io::ErrorKind::PermissionDenied => "ports below 1024 need root: choose a port above 1024",
            _ => "choose another address with `--live HOST:PORT`",
        },
        LiveStartError::Runtime(_) => "the run needs no live view: run it without --live",
    };
    format!("{e}; {hint}")
}

/// `2 threads on core 0, SCHED_OTHER`, or each thread when they differ.
fn describe_threads(threads: &[rig_live::ThreadInEffect]) -> String {
    let mut kinds: Vec<(Vec<usize>, &str)> = threads.iter().map(|t| (t.cores.clone(), t.policy.as_str())).collect();
    kinds.sort();
    kinds.dedup();
    match kinds.as_slice() {
        [] => "no thread found".to_string(),
        [(cores, policy)] => {
            let n = threads.len();
            format!("{n} thread{} on {}, {policy}", if n == 1 { "" } else { "s" }, rig_runtime::rt::cores_text(cores))
        }
        _ => {
            let each: Vec<String> = threads
                .iter()
                .map(|t| format!("thread {} on {}, {}", t.tid, rig_runtime::rt::cores_text(&t.cores), t.policy))
                .collect();
            each.join("; ")
        }
    }
}

/// The recorder's channels (the MCAP's ids) mapped onto the server's.
struct Feed {
    tap: rig_live::LiveTap,
    channels: Vec<Option<LiveChannel>>,
}

impl rig_recorder::live::LiveTap for Feed {
    fn channel(&mut self, id: u16, info: &rig_recorder::live::ChannelInfo) {
        let i = usize::from(id);
        if self.channels.len() <= i {
            self.channels.resize(i + 1, None);
        }
        let spec = rig_live::ChannelSpec {
            topic: info.topic,
            message_encoding: info.message_encoding,
            schema_name: info.schema_name,
            schema_encoding: info.schema_encoding,
            schema: info.schema,
        };
        // A channel the protocol cannot carry is left out of the view, said once; the log keeps it.
        let announced = if rig_recorder::scene::LATCHED_TOPICS.contains(&info.topic) {
            self.tap.latched_channel(&spec)
        } else {
            self.tap.channel(&spec)
        };
        self.channels[i] = match announced {
            Ok(channel) => Some(channel),
            Err(e) => {
                eprintln!("rig recorder: {e}; the log has it");
                None
            }
        };
    }

    fn offer(&mut self, id: u16, log_time_ns: u64, payload: &[u8]) {
        if let Some(Some(ch)) = self.channels.get(usize::from(id)) {
            self.tap.offer(ch, log_time_ns, payload);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_taken_address_is_named_with_what_to_do() {
        let held = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = held.local_addr().unwrap();
        let text = check_free(addr).unwrap_err().to_string();
        assert!(text.contains(&addr.to_string()) && text.contains("choose another port"), "{text}");
        let text = LiveView::start(addr, None).err().expect("taken").to_string();
        assert!(text.contains(&addr.to_string()) && text.contains("choose another port"), "{text}");
    }

    #[test]
    fn threads_are_described_once_when_alike() {
        let t = |tid, core| rig_live::ThreadInEffect { tid, cores: vec![core], policy: "SCHED_OTHER".into() };
        assert_eq!(describe_threads(&[t(1, 0), t(2, 0)]), "2 threads on core 0, SCHED_OTHER");
        assert!(describe_threads(&[t(1, 0), t(2, 1)]).contains("thread 2 on core 1"));
    }
}

#[cfg(test)]
mod exposure_tests {
    use super::*;

    #[test]
    fn only_loopback_is_served_without_a_warning() {
        // (address, warned, what the warning names)
        let cases = [
            ("127.0.0.1:8765", false, ""),
            ("[::1]:8765", false, ""),
            ("[::ffff:127.0.0.1]:8765", false, ""),
            ("0.0.0.0:8765", true, "any interface"),
            ("[::]:8765", true, "any interface"),
            ("10.0.0.1:8765", true, "10.0.0.1:8765"),
        ];
        for (addr, warned, names) in cases {
            let w = exposure_warning(addr.parse().unwrap());
            assert_eq!(w.is_some(), warned, "{addr}: {w:?}");
            if let Some(w) = w {
                assert!(
                    w.contains(names) && w.contains("no TLS and no authentication") && w.contains("rotor commands"),
                    "{w}"
                );
            }
        }
    }
}
