//! One joiner per role. A `rig join` names itself in the request for the run's hello (a token of
//! its own process and how people know it: user, host and pid); the simulator host's bridge gives
//! the role to the first joiner and answers only it. Another joiner is refused with an error reply
//! naming who flies the role, before it starts anything, so the running link is not disturbed; the
//! refusal is told on the simulator host too (printed, a run event, and `link.json`).

use std::sync::Mutex;

use serde::{Deserialize, Serialize};

/// What a `rig join` sends with its request for the run's hello.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct JoinRequest {
    /// Unique to one `rig join` process: its retries are the same joiner.
    pub token: String,
    /// How people know it: `user fc on host b (pid 4242)`.
    pub who: String,
}

impl JoinRequest {
    /// The request of this process, joining as `user` (if any).
    pub fn for_this_process(user: Option<&str>) -> Self {
        let host = host_name();
        let pid = std::process::id();
        let started_ns = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        let who = match user {
            Some(u) => format!("user {u} on host {host} (pid {pid})"),
            None => format!("host {host} (pid {pid})"),
        };
        Self { token: format!("{host}/{pid}/{started_ns}"), who }
    }

    /// The request in a hello query's payload; a query without one (a rig from before joiners
    /// named themselves) is one unnamed joiner.
    pub fn from_payload(payload: Option<&[u8]>) -> Self {
        payload.and_then(|b| serde_json::from_slice(b).ok()).unwrap_or_else(|| Self {
            token: String::new(),
            who: "a joiner that did not name itself (an older rig?)".into(),
        })
    }
}

fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: a buffer of the length given; gethostname NUL-terminates within it on success.
    let ok = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len() - 1) } == 0;
    let end = buf.iter().position(|b| *b == 0).unwrap_or(0);
    if ok && end > 0 { String::from_utf8_lossy(&buf[..end]).into_owned() } else { "unknown".into() }
}

/// The remote role's seat on the simulator host.
pub struct Seat {
    role: String,
    taken: Mutex<Option<JoinRequest>>,
    /// Refusals not yet told on this host.
    refused: Mutex<Vec<String>>,
}

impl Seat {
    /// The empty seat of `role` (its name as people read it).
    pub fn new(role: &str) -> Self {
        Self { role: role.to_string(), taken: Mutex::new(None), refused: Mutex::new(vec![]) }
    }

    /// Gives the seat to `joiner` if it is free or already its; otherwise what to answer it.
    pub fn claim(&self, joiner: &JoinRequest) -> Result<(), String> {
        let mut taken = self.taken.lock().expect("not poisoned");
        match &*taken {
            None => {
                *taken = Some(joiner.clone());
                Ok(())
            }
            Some(first) if first.token == joiner.token => Ok(()),
            Some(first) => {
                self.refused.lock().expect("not poisoned").push(format!(
                    "refused a second rig join for the remote {} from {}: {} already flies it",
                    self.role, joiner.who, first.who
                ));
                Err(format!(
                    "the remote {} of this run is taken: {} already flies it (one joiner per role)",
                    self.role, first.who
                ))
            }
        }
    }

    /// The refusals since the last call, to tell on this host.
    pub fn take_refusals(&self) -> Vec<String> {
        std::mem::take(&mut *self.refused.lock().expect("not poisoned"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joiner(token: &str, who: &str) -> JoinRequest {
        JoinRequest { token: token.into(), who: who.into() }
    }

    /// Issue 26: a second authorized `rig join` was accepted mid-run and named nowhere.
    #[test]
    fn the_first_joiner_keeps_the_role_and_a_second_is_refused_on_both_sides() {
        let seat = Seat::new("attitude-ctl");
        let a = joiner("a/1/1", "user fc on host a (pid 1)");
        let b = joiner("b/2/2", "user fc on host b (pid 2)");
        seat.claim(&a).unwrap();
        // The first joiner's retries are its own.
        seat.claim(&a).unwrap();
        assert!(seat.take_refusals().is_empty());
        let to_b = seat.claim(&b).unwrap_err();
        assert_eq!(
            to_b,
            "the remote attitude-ctl of this run is taken: user fc on host a (pid 1) already flies it (one joiner per role)"
        );
        assert_eq!(
            seat.take_refusals(),
            [
                "refused a second rig join for the remote attitude-ctl from user fc on host b (pid 2): user fc on host a (pid 1) already flies it"
            ]
        );
        assert!(seat.take_refusals().is_empty(), "told once");
        seat.claim(&a).unwrap();
    }

    #[test]
    fn a_request_reads_back_from_its_payload_and_two_processes_differ() {
        let me = JoinRequest::for_this_process(Some("fc"));
        assert!(me.who.starts_with("user fc on host ") && me.who.ends_with(&format!("(pid {})", std::process::id())));
        let bytes = serde_json::to_vec(&me).unwrap();
        assert_eq!(JoinRequest::from_payload(Some(&bytes)), me);
        let unnamed = JoinRequest::from_payload(None);
        assert_eq!(unnamed, JoinRequest::from_payload(Some(b"not json")));
        assert!(unnamed.who.contains("did not name itself"));
    }
}
