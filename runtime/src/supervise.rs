//! Starting and supervising the rig's processes.
//!
//! Each child runs in its own process group (a terminal's Ctrl-C reaches only the launcher, which
//! stops the children in order) and gets a parent-death signal (it dies with the launcher, even if
//! the launcher is killed). Every child is reaped: an unreaped child stays a zombie, which
//! iceoryx2's dead-node detection cannot see as dead.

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
    /// Starts `cmd` as `role`.
    pub fn spawn(&mut self, role: Role, mut cmd: Command) -> std::io::Result<u32> {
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
            if c.status.is_none()
                && let Ok(Some(s)) = c.child.try_wait()
            {
                c.status = Some(s);
                ended.push((c.role, s));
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
            // SAFETY: signalling our own child.
            unsafe { libc::kill(c.child.id() as libc::pid_t, libc::SIGTERM) };
            let until = Instant::now() + grace;
            while Instant::now() < until {
                if let Ok(Some(s)) = c.child.try_wait() {
                    c.status = Some(s);
                    break;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            if c.status.is_none() {
                let _ = c.child.kill();
                c.status = c.child.wait().ok();
            }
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

    /// Stops everything still running, in the given order.
    pub fn stop_all(&mut self, order: &[Role], grace: Duration) {
        for r in order {
            self.stop(*r, grace);
        }
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        // Never leave a child behind, nor a zombie.
        for c in &mut self.children {
            if c.status.is_none() {
                let _ = c.child.kill();
                let _ = c.child.wait();
            }
        }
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
