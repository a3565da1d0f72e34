//! A real one-node Slurm cluster for tests: Debian's `slurmctld`, `slurmd` and `munge`,
//! installed here when missing, started in a temporary folder with a generated `slurm.conf`.
//!
//! The node is this machine with 2 CPUs; every daemon listens on loopback only, on ports free
//! at start; munged has its own key (mode 0400), socket, pid and log in the folder; processes are
//! tracked by proctrack/linuxproc, without cgroups, and no accounting database runs (so no
//! `sacct`). Every client call gets `SLURM_CONF` from [`Cluster::env`]. Dropping the [`Cluster`]
//! cancels its jobs and stops every daemon, also when a test fails, and ends the job processes
//! it started (those whose environment names its `slurm.conf`).
//!
//! ```ignore
//! let cluster = Cluster::start();
//! let jobs = rig_sweep::slurm::submit(&cluster.client(), &plan)?;
//! let status = cluster.wait_until("the array ends", Duration::from_secs(60), || ...);
//! ```

use std::net::{Ipv4Addr, SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// The node's name in `slurm.conf` (slurmd runs with `-N` it, whatever the host is called).
pub const NODE: &str = "rignode";
/// The one partition.
pub const PARTITION: &str = "rig";
/// How long [`Cluster::start`] waits for the node to come up idle.
const START_TIMEOUT: Duration = Duration::from_secs(30);

/// The Debian packages of the cluster, and a program of each that must be there.
const PACKAGES: [(&str, &str); 4] =
    [("slurmctld", "slurmctld"), ("slurmd", "slurmd"), ("slurm-client", "sbatch"), ("munge", "munged")];
/// Every program the harness and the tests call.
const PROGRAMS: [&str; 9] = ["slurmctld", "slurmd", "munged", "sbatch", "squeue", "scontrol", "scancel", "sinfo", "sh"];

struct Daemon {
    name: &'static str,
    child: Child,
    log: PathBuf,
}

/// A running one-node cluster; stopped on drop.
pub struct Cluster {
    /// Its temporary folder (state, spool, logs, munge key and socket, `slurm.conf`).
    pub dir: PathBuf,
    /// `slurm.conf`.
    pub conf: PathBuf,
    /// slurmctld's and slurmd's ports (on 127.0.0.1).
    pub ports: [u16; 2],
    /// From the call to the node being idle.
    pub started_in: Duration,
    /// Reverse order of start: slurmd, slurmctld, munged.
    daemons: Vec<Daemon>,
}

/// Installs the packages once per test process when a program is missing.
fn ensure_installed() {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    if let Err(e) = DONE.get_or_init(install) {
        panic!("{e}");
    }
}

fn find(program: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    // The daemons live in /usr/sbin, which a user's PATH may lack.
    std::env::split_paths(&path)
        .chain(["/usr/sbin", "/usr/bin", "/sbin", "/bin"].map(PathBuf::from))
        .map(|d| d.join(program))
        .find(|p| p.is_file())
}

fn install() -> Result<(), String> {
    let missing: Vec<&str> = PROGRAMS.iter().copied().filter(|p| find(p).is_none()).collect();
    if missing.is_empty() {
        return Ok(());
    }
    let packages: Vec<&str> = PACKAGES.iter().map(|(p, _)| *p).collect();
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Err(format!(
            "Slurm is not installed ({} missing) and installing it needs root: `apt-get install {}`",
            missing.join(", "),
            packages.join(" ")
        ));
    }
    let apt = |args: &[&str]| {
        Command::new("apt-get").args(args).env("DEBIAN_FRONTEND", "noninteractive").stdin(Stdio::null()).output()
    };
    let mut args = vec!["install", "-y", "-q", "--no-install-recommends"];
    args.extend(&packages);
    let first = apt(&args).map_err(|e| format!("cannot run apt-get to install Slurm ({}): {e}", packages.join(" ")))?;
    if !first.status.success() {
        // A fresh machine may have no package lists yet.
        let _ = apt(&["update", "-q"]);
        let again = apt(&args).map_err(|e| format!("cannot run apt-get: {e}"))?;
        if !again.status.success() {
            return Err(format!(
                "apt-get install {} failed ({}):\n{}",
                packages.join(" "),
                again.status,
                tail(&String::from_utf8_lossy(&[again.stdout, again.stderr].concat()), 30)
            ));
        }
    }
    let still: Vec<&str> = PROGRAMS.iter().copied().filter(|p| find(p).is_none()).collect();
    if !still.is_empty() {
        return Err(format!("after apt-get install {}, still missing: {}", packages.join(" "), still.join(", ")));
    }
    Ok(())
}

fn tail(text: &str, lines: usize) -> String {
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// A port nothing listens on now (the listener is dropped: a small race, retried at start).
fn free_port() -> u16 {
    TcpListener::bind((Ipv4Addr::LOCALHOST, 0)).and_then(|l| l.local_addr()).map(|a| a.port()).expect("a free port")
}

fn short_hostname() -> String {
    let h = std::fs::read_to_string("/proc/sys/kernel/hostname").expect("the host name");
    h.trim().split('.').next().unwrap_or("localhost").to_string()
}

impl Cluster {
    /// Installs Slurm if needed, starts munged, slurmctld and slurmd, and waits for the node to
    /// be idle. Panics naming what failed, with the daemons' log tails.
    pub fn start() -> Cluster {
        Self::start_with(&[])
    }

    /// [`Cluster::start`] with more `slurm.conf` lines (a later line of a key wins).
    pub fn start_with(extra_conf: &[&str]) -> Cluster {
        ensure_installed();
        let mut last = String::new();
        // A port taken between the choice and the bind: choose again.
        for _ in 0..3 {
            match Self::try_start(extra_conf) {
                Ok(c) => return c,
                Err(e) if e.contains("Address already in use") => last = e,
                Err(e) => panic!("{e}"),
            }
        }
        panic!("{last}");
    }

    fn try_start(extra_conf: &[&str]) -> Result<Cluster, String> {
        use std::os::unix::fs::{DirBuilderExt as _, OpenOptionsExt as _};
        let t0 = Instant::now();
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("rig-slurm-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // munged refuses a key or socket folder others may write to, and a socket folder
        // others cannot enter (its clients run as any user).
        std::fs::DirBuilder::new().mode(0o755).create(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        for sub in ["state", "spool", "log", "munge"] {
            std::fs::DirBuilder::new().mode(0o755).create(dir.join(sub)).unwrap();
        }
        let mut cluster = Cluster {
            conf: dir.join("slurm.conf"),
            dir,
            ports: [free_port(), free_port()],
            started_in: Duration::ZERO,
            daemons: vec![],
        };
        let d = cluster.dir.clone();
        let key = d.join("munge/munge.key");
        let mut bytes = vec![0u8; 1024];
        std::fs::File::open("/dev/urandom").and_then(|mut f| std::io::Read::read_exact(&mut f, &mut bytes)).unwrap();
        let mut f = std::fs::OpenOptions::new().write(true).create_new(true).mode(0o400).open(&key).unwrap();
        std::io::Write::write_all(&mut f, &bytes).unwrap();
        drop(f);
        let socket = d.join("munge/munge.sock");
        std::fs::write(d.join("plugstack.conf"), "").unwrap();
        std::fs::write(&cluster.conf, cluster.slurm_conf(&socket, extra_conf)).unwrap();

        let munge_log = d.join("log/munged.log");
        cluster.spawn(
            "munged",
            Command::new(find("munged").unwrap())
                .arg("--foreground")
                .arg(format!("--key-file={}", key.display()))
                .arg(format!("--socket={}", socket.display()))
                .arg(format!("--pid-file={}", d.join("munge/munged.pid").display()))
                .arg(format!("--log-file={}", munge_log.display()))
                .arg(format!("--seed-file={}", d.join("munge/munged.seed").display())),
            munge_log,
        )?;
        cluster.wait_for("munged's socket", Duration::from_secs(10), || socket.exists())?;
        cluster.spawn("slurmctld", Command::new(find("slurmctld").unwrap()).arg("-D"), d.join("log/slurmctld.log"))?;
        cluster.spawn(
            "slurmd",
            Command::new(find("slurmd").unwrap()).args(["-D", "-N", NODE]),
            d.join("log/slurmd.log"),
        )?;
        let conf = cluster.conf.clone();
        cluster.wait_for("the node to be idle", START_TIMEOUT, || {
            Command::new("sinfo")
                .env("SLURM_CONF", &conf)
                .args(["-h", "-n", NODE, "-o", "%T"])
                .output()
                .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "idle")
        })?;
        cluster.started_in = t0.elapsed();
        Ok(cluster)
    }

    fn slurm_conf(&self, munge_socket: &Path, extra: &[&str]) -> String {
        let d = self.dir.display();
        let host = short_hostname();
        let mut conf = format!(
            "# A one-node test cluster of rig's tests: loopback only, no cgroups, no accounting.
ClusterName=rigtest
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={ctld}
SlurmdPort={slurmd}
# NoInAddrAny binds slurmd (and srun) to the node's address, NoCtldInAddrAny slurmctld to
# SlurmctldHost's: without the second, slurmctld 22.05 listens on 0.0.0.0.
CommunicationParameters=NoCtldInAddrAny,NoInAddrAny
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={sock}
SlurmUser=root
SlurmdUser=root
StateSaveLocation={d}/state
SlurmdSpoolDir={d}/spool
SlurmctldPidFile={d}/slurmctld.pid
SlurmdPidFile={d}/slurmd.pid
SlurmctldLogFile={d}/log/slurmctld.log
SlurmdLogFile={d}/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
PlugStackConfig={d}/plugstack.conf
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
MailProg=/bin/true
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
# The scheduler every second (default 60 s) and backfill every second (default 30 s).
SchedulerType=sched/backfill
SchedulerParameters=sched_interval=1,bf_interval=1
# The 2 CPUs below even on a machine of another size (else slurmd drains a smaller node).
SlurmdParameters=config_overrides
ReturnToService=2
# Finished jobs stay in slurmctld's memory (squeue -t all, scontrol) this long, s.
MinJobAge=300
# A cancelled task gets SIGKILL this long after SIGTERM (default 30 s).
KillWait=2
NodeName={NODE} NodeAddr=127.0.0.1 NodeHostname={host} CPUs=2 State=UNKNOWN
PartitionName={PARTITION} Nodes={NODE} Default=YES MaxTime=INFINITE State=UP
",
            ctld = self.ports[0],
            slurmd = self.ports[1],
            sock = munge_socket.display(),
        );
        for l in extra {
            conf.push_str(l);
            conf.push('\n');
        }
        conf
    }

    fn spawn(&mut self, name: &'static str, cmd: &mut Command, log: PathBuf) -> Result<(), String> {
        let out = std::fs::File::create(self.dir.join(format!("log/{name}.out"))).unwrap();
        let child = cmd
            .env("SLURM_CONF", &self.conf)
            .stdin(Stdio::null())
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .map_err(|e| format!("cannot start {name}: {e}"))?;
        self.daemons.insert(0, Daemon { name, child, log });
        Ok(())
    }

    /// Polls `ready` every 100 ms; an error with the log tails when `timeout` passes or a
    /// daemon ends.
    fn wait_for(&mut self, what: &str, timeout: Duration, mut ready: impl FnMut() -> bool) -> Result<(), String> {
        let t0 = Instant::now();
        loop {
            if ready() {
                return Ok(());
            }
            let ended = self.daemons.iter_mut().find_map(|d| d.child.try_wait().ok().flatten().map(|s| (d.name, s)));
            if let Some((name, status)) = ended {
                return Err(format!("{name} ended ({status}) while waiting for {what}\n{}", self.log_tails()));
            }
            if t0.elapsed() > timeout {
                return Err(format!("no {what} after {timeout:?}\n{}", self.log_tails()));
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// The environment of every client call: `SLURM_CONF`.
    pub fn env(&self) -> Vec<(String, String)> {
        vec![("SLURM_CONF".into(), self.conf.display().to_string())]
    }

    /// A client of this cluster for [`rig_sweep::slurm`].
    pub fn client(&self) -> rig_sweep::slurm::Client {
        self.env().into_iter().fold(rig_sweep::slurm::Client::default(), |c, (k, v)| c.with_env(k, v))
    }

    /// A Slurm command (`squeue`, `scancel`, ...) of this cluster.
    pub fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.envs(self.env());
        c
    }

    /// Runs a Slurm command; its stdout, or a panic with its stderr and the log tails.
    pub fn run(&self, program: &str, args: &[&str]) -> String {
        let o = self.command(program).args(args).output().unwrap_or_else(|e| panic!("{program}: {e}"));
        if !o.status.success() {
            panic!(
                "{program} {} failed ({}): {}\n{}",
                args.join(" "),
                o.status,
                String::from_utf8_lossy(&o.stderr),
                self.log_tails()
            );
        }
        String::from_utf8_lossy(&o.stdout).into_owned()
    }

    /// Waits for `f` to give something, polling every 200 ms; panics with `what`, the last
    /// `state` and the log tails when `timeout` passes.
    pub fn wait_until<T>(&self, what: &str, timeout: Duration, mut f: impl FnMut() -> (Option<T>, String)) -> T {
        let t0 = Instant::now();
        loop {
            let (got, state) = f();
            if let Some(t) = got {
                return t;
            }
            if t0.elapsed() > timeout {
                panic!("no {what} after {timeout:?}; last: {state}\n{}", self.log_tails());
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// The last lines of every daemon's log.
    pub fn log_tails(&self) -> String {
        let mut s = format!("cluster folder: {}\n", self.dir.display());
        for d in self.daemons.iter().rev() {
            for log in [d.log.clone(), self.dir.join(format!("log/{}.out", d.name))] {
                let text = std::fs::read_to_string(&log).unwrap_or_default();
                s.push_str(&format!("--- {} ---\n{}\n", log.display(), tail(&text, 15)));
            }
        }
        s
    }

    /// The TCP sockets listening on the cluster's ports, from /proc/net/tcp and tcp6.
    pub fn listening(&self) -> Vec<SocketAddr> {
        let mut found = Vec::new();
        for (file, v6) in [("/proc/net/tcp", false), ("/proc/net/tcp6", true)] {
            let text = std::fs::read_to_string(file).unwrap_or_default();
            for line in text.lines().skip(1) {
                let f: Vec<&str> = line.split_whitespace().collect();
                // st 0A: LISTEN.
                if f.len() < 4 || f[3] != "0A" {
                    continue;
                }
                let Some(addr) = parse_proc_addr(f[1], v6) else { continue };
                if self.ports.contains(&addr.port()) {
                    found.push(addr);
                }
            }
        }
        found
    }

    fn stop(&mut self) {
        // Jobs first, so no slurmstepd outlives its slurmd.
        let _ = self.command("scancel").args(["--quiet", "-p", PARTITION]).output();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(10) {
            let left = self.command("squeue").args(["-h", "-o", "%A"]).output();
            if !left.is_ok_and(|o| o.status.success() && !o.stdout.is_empty()) {
                break;
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        for d in &mut self.daemons {
            // SAFETY: a signal to our own child, by its pid.
            unsafe { libc::kill(d.child.id() as i32, libc::SIGTERM) };
            let t0 = Instant::now();
            while d.child.try_wait().ok().flatten().is_none() && t0.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = d.child.kill();
            let _ = d.child.wait();
        }
        // What the daemons started and left: slurmstepd and job processes, which carry this
        // cluster's SLURM_CONF in their environment.
        for pid in self.strays() {
            // SAFETY: a signal by pid to a process this cluster started.
            unsafe { libc::kill(pid, libc::SIGKILL) };
        }
    }

    /// Processes other than this one whose environment names this cluster's `slurm.conf`.
    pub fn strays(&self) -> Vec<i32> {
        let needle = format!("SLURM_CONF={}", self.conf.display());
        let me = std::process::id() as i32;
        let Ok(procs) = std::fs::read_dir("/proc") else { return vec![] };
        procs
            .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<i32>().ok())
            .filter(|&pid| pid != me)
            .filter(|pid| {
                std::fs::read(format!("/proc/{pid}/environ"))
                    .is_ok_and(|env| env.split(|&b| b == 0).any(|v| v == needle.as_bytes()))
            })
            .collect()
    }
}

/// `0100007F:1F90` (little-endian words, as /proc/net/tcp has them) as an address.
fn parse_proc_addr(s: &str, v6: bool) -> Option<SocketAddr> {
    let (ip, port) = s.split_once(':')?;
    let port = u16::from_str_radix(port, 16).ok()?;
    if v6 {
        let mut bytes = [0u8; 16];
        for (i, chunk) in ip.as_bytes().chunks(8).enumerate().take(4) {
            let word = u32::from_str_radix(std::str::from_utf8(chunk).ok()?, 16).ok()?;
            bytes[i * 4..i * 4 + 4].copy_from_slice(&word.to_le_bytes());
        }
        Some(SocketAddr::new(std::net::Ipv6Addr::from(bytes).into(), port))
    } else {
        let word = u32::from_str_radix(ip, 16).ok()?;
        Some(SocketAddr::new(Ipv4Addr::from(word.to_le_bytes()).into(), port))
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        self.stop();
        if std::thread::panicking() {
            eprintln!("the Slurm test cluster's folder is kept: {}", self.dir.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}
