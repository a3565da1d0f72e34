//! Two hosts on one machine for the remote-role tests and benchmarks: network namespaces `sim`
//! (10.77.N.1) and `fc` (10.77.N.2) joined by a veth pair, made with iproute2 (root) and removed
//! on drop. iceoryx2's shared memory is not a network resource, so both "hosts" see the same
//! `/dev/shm`: their runs stay apart by run id, as two runs on one host do.

use std::process::Command;

/// Two namespaces, `sim` (10.77.N.1) and `fc` (10.77.N.2), joined by a veth pair; removed on drop.
pub struct Hosts {
    pub sim: String,
    pub fc: String,
    sim_if: String,
    subnet: u32,
    rig: String,
}

/// Runs `ip ARGS`.
pub fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run `ip`: {e} (install iproute2: scripts/setup.sh)"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("`ip {}` failed: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()))
    }
}

impl Hosts {
    /// Makes the two namespaces (`tag` keeps concurrent users apart); `rig` is the executable
    /// [`Hosts::exec`] runs in them.
    pub fn make(tag: &str, rig: &str) -> Result<Self, String> {
        let n = std::process::id() % 200 + u32::from(tag.len() as u8);
        let h = Hosts {
            sim: format!("rig-sim-{tag}-{n}"),
            fc: format!("rig-fc-{tag}-{n}"),
            sim_if: format!("rv{n}{tag}a"),
            subnet: n,
            rig: rig.to_string(),
        };
        let fc_if = format!("rv{n}{tag}b");
        let _ = ip(&["netns", "del", &h.sim]);
        let _ = ip(&["netns", "del", &h.fc]);
        ip(&["netns", "add", &h.sim])?;
        ip(&["netns", "add", &h.fc])?;
        ip(&["link", "add", &h.sim_if, "netns", &h.sim, "type", "veth", "peer", "name", &fc_if, "netns", &h.fc])?;
        for (ns, dev, addr) in [(&h.sim, &h.sim_if, h.sim_ip()), (&h.fc, &fc_if, h.fc_ip())] {
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev])?;
            ip(&["-n", ns, "link", "set", dev, "up"])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(h)
    }

    pub fn sim_ip(&self) -> String {
        format!("10.77.{}.1", self.subnet)
    }

    pub fn fc_ip(&self) -> String {
        format!("10.77.{}.2", self.subnet)
    }

    /// The rig executable with `args`, in namespace `ns`.
    pub fn exec(&self, ns: &str, args: &[&str]) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns, &self.rig]).args(args);
        c
    }

    /// Cuts (or restores) the simulator's end of the link.
    pub fn link(&self, up: bool) {
        ip(&["-n", &self.sim, "link", "set", &self.sim_if, if up { "up" } else { "down" }]).expect("link set");
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        let _ = ip(&["netns", "del", &self.sim]);
        let _ = ip(&["netns", "del", &self.fc]);
    }
}
