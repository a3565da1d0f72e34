//! Starting and supervising the rig's processes.
//!
//! Each child runs in its own process group (a terminal's Ctrl-C reaches only the launcher, which
//! stops the children in order) and gets a parent-death signal (it dies with the launcher, even if
//! the launcher is killed). Every child is reaped: an unreaped child stays a zombie, which
//! iceoryx2's dead-node detection cannot see as dead.
//!
//! A child is ended with its whole group: what it started in its group (an external loop's
//! `sleep 300 &`) goes with it, when it is stopped and when it exits by itself (the group is
//! killed while the child is still an unreaped zombie, so its number cannot have been reused).
//! What left the group (`setsid`) is found through [`become_subreaper`]: once its parent is gone it
//! is the launcher's child, and [`Supervisor::end_strays`] kills and reaps every child of the
//! launcher whose environment carries the run's mark (docs/decisions/0029).

use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use rig_contract::msg::Role;

/// A started process.
pub struct Supervised {
    pub role: Role,
    child: Child,
    status: Option<ExitStatus>,
}

impl Supervised {
    pub fn pid(&self) -> u32 {
        self.child.id()
    }
    /// Its exit status, once it exited.
    pub fn status(&self) -> Option<ExitStatus> {
        self.status
    }
}

/// The children of a run.
#[derive(Default)]
pub struct Supervisor {
    children: Vec<Supervised>,
    /// `KEY=VALUE` in the environment of what this run started: strays carrying it are ended.
    mark: Option<String>,
}

/// Makes this process the reaper of its orphaned descendants (`PR_SET_CHILD_SUBREAPER`): a
/// process a child started in a session of its own becomes this process's child when its parent
/// exits, instead of init's, so [`Supervisor::end_strays`] can find it. False if the kernel refused.
pub fn become_subreaper() -> bool {
    // SAFETY: prctl with integer arguments.
    unsafe { libc::prctl(libc::PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0 }
}

/// Whether `pid` (a child) exited and waits to be reaped, without reaping it.
fn exited_unreaped(pid: u32) -> bool {
    // SAFETY: a zeroed siginfo_t for waitid to fill; WNOWAIT leaves the child waitable.
    unsafe {
        let mut info: libc::siginfo_t = std::mem::zeroed();
        let r = libc::waitid(libc::P_PID, pid as libc::id_t, &mut info, libc::WEXITED | libc::WNOHANG | libc::WNOWAIT);
        r == 0 && info.si_pid() != 0
    }
}

/// Signals the process group `pid` leads (ESRCH, an empty group, is fine).
fn signal_group(pid: u32, sig: libc::c_int) {
    // SAFETY: signalling a group this supervisor's child leads (the child is not yet reaped).
    unsafe { libc::kill(-(pid as libc::pid_t), sig) };
}

/// The children of this process whose environment holds `mark`, from /proc.
fn marked_children(mark: &str) -> Vec<libc::pid_t> {
    let me = std::process::id() as libc::pid_t;
    let mut found = vec![];
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<libc::pid_t>() else { continue };
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else { continue };
        // `pid (comm) state ppid ...`: comm may hold spaces and parentheses, so from the last `)`.
        let ppid = stat.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().nth(1)?.parse().ok());
        if ppid != Some(me) {
            continue;
        }
        let Ok(env) = std::fs::read(e.path().join("environ")) else { continue };
        if env.split(|b| *b == 0).any(|kv| kv == mark.as_bytes()) {
            found.push(pid);
        }
    }
    found
}

/// How a process ended, in words: `exit code 3`, `killed by SIGKILL`.
pub fn describe(status: ExitStatus) -> String {
    if let Some(code) = status.code() {
        format!("exit code {code}")
    } else if let Some(sig) = status.signal() {
        let name = match sig {
            libc::SIGKILL => "SIGKILL".to_string(),
            libc::SIGTERM => "SIGTERM".to_string(),
            libc::SIGINT => "SIGINT".to_string(),
            libc::SIGSEGV => "SIGSEGV".to_string(),
            libc::SIGABRT => "SIGABRT".to_string(),
            libc::SIGBUS => "SIGBUS".to_string(),
            other => format!("signal {other}"),
        };
        format!("killed by {name}{}", if status.core_dumped() { " (core dumped)" } else { "" })
    } else {
        "ended".to_string()
    }
}

/// Makes the process `cmd` starts a child of the rig: in its own process group (a terminal's
/// Ctrl-C reaches only the launcher) and sent SIGTERM when the calling process dies. For children
/// that are not one of the run's roles (the [`Supervisor`] does it for those).
pub fn tie_to_parent(cmd: &mut Command) {
    let parent = std::process::id() as libc::pid_t;
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            if libc::setpgid(0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The parent may have died between fork and prctl.
            if libc::getppid() != parent {
                libc::_exit(1);
            }
            Ok(())
        });
    }
}

impl Supervisor {
    /// A supervisor whose children carry `key=value` in their environment, and so do what they
    /// start: [`Supervisor::end_strays`] ends those.
    pub fn marked(key: &str, value: &str) -> Self {
        Self { children: vec![], mark: Some(format!("{key}={value}")) }
    }

    /// Kills and reaps every child of this process that carries the mark and is no supervised
    /// child: what a child started and left behind (in a session of its own, reparented here by
    /// [`become_subreaper`]). Rounds until none is left, as each one's own children come here in
    /// turn. Returns how many were ended.
    pub fn end_strays(&mut self) -> usize {
        let Some(mark) = self.mark.clone() else { return 0 };
        let mut ended = 0;
        for _ in 0..100 {
            let ours: Vec<libc::pid_t> =
                self.children.iter().filter(|c| c.status.is_none()).map(|c| c.child.id() as libc::pid_t).collect();
            let strays: Vec<libc::pid_t> = marked_children(&mark).into_iter().filter(|p| !ours.contains(p)).collect();
            if strays.is_empty() {
                break;
            }
            for pid in strays {
                // SAFETY: signalling and reaping a child of this process (the stray is ours).
                unsafe {
                    libc::kill(-pid, libc::SIGKILL);
                    libc::kill(pid, libc::SIGKILL);
                    libc::waitpid(pid, std::ptr::null_mut(), 0);
                }
                ended += 1;
            }
        }
        ended
    }

    /// Starts `cmd` as `role`.
    pub fn spawn(&mut self, role: Role, mut cmd: Command) -> std::io::Result<u32> {
        if let Some((key, value)) = self.mark.as_deref().and_then(|m| m.split_once('=')) {
            cmd.env(key, value);
        }
        tie_to_parent(&mut cmd);
        let child = cmd.spawn()?;
        let pid = child.id();
        self.children.push(Supervised { role, child, status: None });
        Ok(pid)
    }

    /// Reaps every child that has exited since the last call; returns those.
    pub fn poll(&mut self) -> Vec<(Role, ExitStatus)> {
        let mut ended = vec![];
        for c in &mut self.children {
            if c.status.is_none() && exited_unreaped(c.child.id()) {
                // What it left in its group goes with it, while its number is still taken.
                signal_group(c.child.id(), libc::SIGKILL);
                if let Ok(Some(s)) = c.child.try_wait() {
                    c.status = Some(s);
                    ended.push((c.role, s));
                }
            }
        }
        ended
    }

    /// The child of `role`.
    pub fn get(&self, role: Role) -> Option<&Supervised> {
        self.children.iter().find(|c| c.role == role)
    }

    /// Whether `role` is still running.
    pub fn running(&mut self, role: Role) -> bool {
        self.poll();
        self.get(role).is_some_and(|c| c.status.is_none())
    }

    /// Asks `role` to stop (SIGTERM), waits up to `grace`, then kills it; always reaps it.
    pub fn stop(&mut self, role: Role, grace: Duration) -> Option<ExitStatus> {
        let c = self.children.iter_mut().find(|c| c.role == role)?;
        if c.status.is_none() {
            let pid = c.child.id();
            signal_group(pid, libc::SIGTERM);
            let until = Instant::now() + grace;
            while Instant::now() < until && !exited_unreaped(pid) {
                std::thread::sleep(Duration::from_millis(5));
            }
            // Exited or not, the group ends now, before the child is reaped.
            signal_group(pid, libc::SIGKILL);
            c.status = c.child.wait().ok();
        }
        c.status
    }

    /// Waits up to `timeout` for `role` to exit by itself.
    pub fn wait_for(&mut self, role: Role, timeout: Duration) -> Option<ExitStatus> {
        let until = Instant::now() + timeout;
        loop {
            self.poll();
            let c = self.get(role)?;
            if c.status.is_some() || Instant::now() >= until {
                return c.status;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Stops everything still running, in the given order, and what they left behind.
    pub fn stop_all(&mut self, order: &[Role], grace: Duration) {
        for r in order {
            self.stop(*r, grace);
        }
        self.end_strays();
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        // Never leave a child behind, nor a zombie, nor what it started.
        for c in &mut self.children {
            if c.status.is_none() {
                signal_group(c.child.id(), libc::SIGKILL);
                let _ = c.child.kill();
                let _ = c.child.wait();
            }
        }
        self.end_strays();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_how_a_child_ended_and_reaps_it() {
        let mut s = Supervisor::default();
        let mut sleep = Command::new("sleep");
        sleep.arg("30");
        s.spawn(Role::Plant, sleep).unwrap();
        let mut fail = Command::new("sh");
        fail.args(["-c", "exit 3"]);
        s.spawn(Role::Attitude, fail).unwrap();
        let st = s.wait_for(Role::Attitude, Duration::from_secs(5)).unwrap();
        assert_eq!(describe(st), "exit code 3");
        // SAFETY: killing our own child.
        unsafe { libc::kill(s.get(Role::Plant).unwrap().pid() as i32, libc::SIGKILL) };
        let st = s.wait_for(Role::Plant, Duration::from_secs(5)).unwrap();
        assert_eq!(describe(st), "killed by SIGKILL");
    }

    #[test]
    fn stop_escalates_to_kill() {
        let mut s = Supervisor::default();
        let mut stubborn = Command::new("sh");
        stubborn.args(["-c", "trap '' TERM; sleep 30"]);
        s.spawn(Role::Recorder, stubborn).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        let st = s.stop(Role::Recorder, Duration::from_millis(200)).unwrap();
        assert!(describe(st).contains("SIGKILL"), "{}", describe(st));
    }
}
