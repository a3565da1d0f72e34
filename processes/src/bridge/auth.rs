//! Who may join: the listening address and the secrets.

use anyhow::{Context, Result, anyhow, bail};
use rig_bridge::Auth;
use rig_contract::endpoint::{self, Scope};
use rig_contract::scenario::RemoteConfig;

/// Where `[remote] listen` accepts connections from, host names resolved as Zenoh resolves them;
/// every wildcard form refused unless `listen_on_all_interfaces`.
pub fn check_listen(remote: &RemoteConfig) -> Result<Scope> {
    let (host, port) = endpoint::tcp_host_port(&remote.listen).map_err(|e| anyhow!("remote.listen: {e}"))?;
    let addrs: Vec<std::net::IpAddr> = match endpoint::literal_ip(host) {
        Some(ip) => vec![ip],
        None => std::net::ToSocketAddrs::to_socket_addrs(&(host, port))
            .with_context(|| format!("remote.listen `{}`: cannot resolve `{host}`", remote.listen))?
            .map(|a| a.ip())
            .collect(),
    };
    let scope = endpoint::scope(&addrs);
    if scope == Scope::AllInterfaces && !remote.listen_on_all_interfaces {
        bail!(
            "remote.listen `{}` listens on every interface ({host} is {}): set remote.listen_on_all_interfaces = true to mean it",
            remote.listen,
            addrs.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")
        );
    }
    Ok(scope)
}

/// How the simulator host's bridge authenticates, checked before anything starts: a peers file
/// that names at least one peer and only its owner can read; none only on loopback.
pub fn check_remote(remote: &RemoteConfig) -> Result<Auth> {
    let scope = check_listen(remote)?;
    let Some(path) = &remote.peers_file else {
        if scope != Scope::Loopback {
            bail!(
                "remote.listen `{}` is reachable from other hosts, and there is no remote.peers_file: anyone who reaches it could fly the remote loop. Name a file of `user:password` lines (chmod 600) in [remote] peers_file",
                remote.listen
            );
        }
        return Ok(Auth::None);
    };
    let text = read_secret(path, "remote.peers_file")?;
    let peers = count_peers(&text).map_err(|e| anyhow!("remote.peers_file {}: {e}", path.display()))?;
    if peers == 0 {
        bail!(
            "remote.peers_file {} names no peer (it is empty or blank): with it, anyone could join. Write one `user:password` line per peer",
            path.display()
        );
    }
    Ok(Auth::Dictionary(path.display().to_string()))
}

/// The peers of a Zenoh user/password dictionary, read as Zenoh reads it (one `user:password` a
/// line, blank lines skipped, user and password trimmed and not empty); a line Zenoh would refuse
/// is an error naming its line.
pub fn count_peers(text: &str) -> Result<usize, String> {
    let mut n = 0;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let Some((user, password)) = line.split_once(':') else {
            return Err(format!("line {}: not `user:password`", i + 1));
        };
        if user.trim().is_empty() {
            return Err(format!("line {}: no user before `:`", i + 1));
        }
        if password.trim().is_empty() {
            return Err(format!("line {}: user `{}` has an empty password", i + 1, user.trim()));
        }
        n += 1;
    }
    Ok(n)
}

/// A secret's text: a regular file owned by the user running the rig that neither its group nor
/// others can read or write (as ssh asks of a private key); the error says what to run.
pub fn read_secret(path: &std::path::Path, what: &str) -> Result<String> {
    use std::os::unix::fs::MetadataExt as _;
    let text =
        rig_contract::files::read_text(path).with_context(|| format!("{what} {}: cannot read it", path.display()))?;
    let meta = std::fs::metadata(path).with_context(|| format!("{what} {}", path.display()))?;
    // SAFETY: getuid cannot fail.
    let me = unsafe { libc::getuid() };
    if let Some(problem) = secret_problem(&path.display().to_string(), meta.uid(), me, meta.mode()) {
        bail!("{what} {problem}");
    }
    Ok(text)
}

/// What is wrong with the secret file `path` owned by `owner` with `mode`, read by user `me`:
/// owned by another user (ssh refuses such a file: its owner may change it), or open to others.
fn secret_problem(path: &str, owner: u32, me: u32, mode: u32) -> Option<String> {
    if owner != me {
        return Some(format!(
            "{path} is owned by user {owner}, not by the user running rig ({me}): a secret must be the rig user's own. Copy it into a file of your own (chmod 600)"
        ));
    }
    (mode & 0o077 != 0).then(|| {
        format!(
            "{path} is open to its group or others (mode {:03o}): a secret must be its owner's only. Run `chmod 600 {path}`",
            mode & 0o777
        )
    })
}

/// `rig join`'s credentials: both or neither; a password file that only its owner can read and
/// whose first line is a password.
pub fn join_auth(user: Option<&str>, password_file: Option<&std::path::Path>) -> Result<Auth> {
    match (user, password_file) {
        (Some(user), Some(file)) => {
            let text = read_secret(file, "--password-file")?;
            let password = text.lines().next().unwrap_or_default().trim().to_string();
            if user.trim().is_empty() {
                bail!("--user is empty: give the user name of the simulator host's peers file");
            }
            if password.is_empty() {
                bail!("--password-file {}: its first line (the password) is empty", file.display());
            }
            Ok(Auth::User { user: user.to_string(), password })
        }
        (None, None) => Ok(Auth::None),
        _ => bail!("give both --user and --password-file, or neither"),
    }
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt as _;
    use std::path::PathBuf;

    use rig_bridge::Auth;
    use rig_contract::endpoint::Scope;
    use rig_contract::scenario::RemoteConfig;

    use super::{check_listen, check_remote, join_auth, secret_problem};

    fn temp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("rig-auth-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn secret(dir: &std::path::Path, name: &str, text: &str, mode: u32) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
        p
    }

    fn remote(listen: &str, all: bool, peers: Option<PathBuf>) -> RemoteConfig {
        RemoteConfig { listen: listen.into(), listen_on_all_interfaces: all, peers_file: peers, ..Default::default() }
    }

    #[test]
    fn every_wildcard_form_needs_listen_on_all_interfaces() {
        // (listen, its scope when allowed)
        let cases = [
            ("tcp/127.0.0.1:7447", Scope::Loopback),
            ("tcp/localhost:7447", Scope::Loopback),
            ("tcp/[::1]:7447", Scope::Loopback),
            ("tcp/10.0.0.1:7447", Scope::Specific),
            ("tcp/0.0.0.0:7447", Scope::AllInterfaces),
            ("tcp/0:7447", Scope::AllInterfaces),
            ("tcp/0.0:7447", Scope::AllInterfaces),
            ("tcp/0x0:7447", Scope::AllInterfaces),
            ("tcp/[::]:7447", Scope::AllInterfaces),
            ("tcp/[::0]:7447", Scope::AllInterfaces),
            ("tcp/[::ffff:0.0.0.0]:7447", Scope::AllInterfaces),
        ];
        for (listen, scope) in cases {
            let refused = check_listen(&remote(listen, false, None));
            if scope == Scope::AllInterfaces {
                let e = format!("{:#}", refused.expect_err(listen));
                assert!(e.contains("listen_on_all_interfaces = true"), "{listen}: {e}");
            } else {
                assert_eq!(refused.unwrap(), scope, "{listen}");
            }
            assert_eq!(check_listen(&remote(listen, true, None)).unwrap(), scope, "{listen}");
        }
        for bad in ["tcp/0.0.0.0", "tcp/[::]", "udp/127.0.0.1:7447", "tcp/no-such-host.invalid:7447"] {
            assert!(check_listen(&remote(bad, true, None)).is_err(), "{bad}");
        }
    }

    #[test]
    fn authentication_cannot_be_turned_off_by_accident() {
        let d = temp("peers");
        let good = secret(&d, "good", "fc:s3cret\n", 0o600);
        // (peers file text, mode; the error says)
        let files: [(&str, u32, Option<&str>); 9] = [
            ("fc:s3cret\n", 0o600, None),
            ("\n\nfc:s3cret\n\n", 0o400, None),
            ("", 0o600, Some("names no peer")),
            ("\n   \n\t\n", 0o600, Some("names no peer")),
            ("fc\n", 0o600, Some("line 1: not `user:password`")),
            ("fc:s3cret\n:pw\n", 0o600, Some("line 2: no user")),
            ("fc:   \n", 0o600, Some("empty password")),
            ("fc:s3cret\n", 0o644, Some("chmod 600")),
            ("fc:s3cret\n", 0o660, Some("chmod 600")),
        ];
        for (i, (text, mode, says)) in files.into_iter().enumerate() {
            let p = secret(&d, &format!("peers{i}"), text, mode);
            let r = check_remote(&remote("tcp/127.0.0.1:7447", false, Some(p.clone())));
            match says {
                None => assert_eq!(r.unwrap(), Auth::Dictionary(p.display().to_string())),
                Some(s) => {
                    let e = format!("{:#}", r.expect_err(text));
                    assert!(e.contains(s) && e.contains(&p.display().to_string()), "{text:?} {mode:o}: {e}");
                }
            }
        }
        // A FIFO or a folder is not a peers file (and does not block).
        let fifo = d.join("fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a valid C string.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        for p in [fifo, d.clone()] {
            assert!(check_remote(&remote("tcp/127.0.0.1:7447", false, Some(p))).is_err());
        }
        // No peers file: loopback only.
        // (listen, listen_on_all_interfaces, allowed without a peers file)
        for (listen, all, allowed) in [
            ("tcp/127.0.0.1:7447", false, true),
            ("tcp/10.0.0.1:7447", false, false),
            ("tcp/0.0.0.0:7447", true, false),
            ("tcp/[::]:7447", true, false),
        ] {
            let r = check_remote(&remote(listen, all, None));
            assert_eq!(r.is_ok(), allowed, "{listen}: {r:?}");
            if let Err(e) = r {
                assert!(format!("{e:#}").contains("no remote.peers_file"), "{e:#}");
            }
            // With a good peers file, every one is allowed.
            assert!(check_remote(&remote(listen, all, Some(good.clone()))).is_ok(), "{listen}");
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    /// Issue 26: a peers file owned by another user with mode 0600 was accepted.
    #[test]
    fn a_secret_owned_by_another_user_is_refused() {
        // (owner, mode; the problem says)
        let cases: [(u32, u32, Option<&str>); 5] = [
            (1000, 0o100600, None),
            (1000, 0o100400, None),
            (0, 0o100600, Some("owned by user 0, not by the user running rig (1000)")),
            (1001, 0o100600, Some("owned by user 1001")),
            (1000, 0o100640, Some("mode 640")),
        ];
        for (owner, mode, says) in cases {
            match (secret_problem("f", owner, 1000, mode), says) {
                (None, None) => {}
                (Some(p), Some(s)) => assert!(p.contains(s), "{owner} {mode:o}: {p}"),
                (p, s) => panic!("{owner} {mode:o}: {p:?}, expected {s:?}"),
            }
        }
        // As root, a real file given to another user: refused by both the bridge and `rig join`.
        // SAFETY: getuid cannot fail.
        if unsafe { libc::getuid() } == 0 {
            let d = temp("owner");
            let p = secret(&d, "peers", "fc:s3cret\n", 0o600);
            std::os::unix::fs::chown(&p, Some(65534), None).unwrap();
            let e = format!("{:#}", check_remote(&remote("tcp/127.0.0.1:7447", false, Some(p.clone()))).unwrap_err());
            assert!(e.contains("owned by user 65534") && e.contains(&p.display().to_string()), "{e}");
            let e = format!("{:#}", join_auth(Some("fc"), Some(&p)).unwrap_err());
            assert!(e.contains("--password-file") && e.contains("owned by user 65534"), "{e}");
            let _ = std::fs::remove_dir_all(&d);
        }
    }

    #[test]
    fn join_refuses_a_loose_or_empty_password_file() {
        let d = temp("join");
        // (password file text, mode; the error says)
        let cases: [(&str, u32, Option<&str>); 5] = [
            ("s3cret\n", 0o600, None),
            ("s3cret\n", 0o644, Some("chmod 600")),
            ("s3cret\n", 0o604, Some("chmod 600")),
            ("\n", 0o600, Some("is empty")),
            ("", 0o600, Some("is empty")),
        ];
        for (i, (text, mode, says)) in cases.into_iter().enumerate() {
            let p = secret(&d, &format!("pw{i}"), text, mode);
            let r = join_auth(Some("fc"), Some(&p));
            match says {
                None => assert_eq!(r.unwrap(), Auth::User { user: "fc".into(), password: "s3cret".into() }),
                Some(s) => {
                    let e = format!("{:#}", r.expect_err(text));
                    assert!(e.contains(s), "{text:?} {mode:o}: {e}");
                }
            }
        }
        assert!(join_auth(Some("fc"), None).is_err());
        assert_eq!(join_auth(None, None).unwrap(), Auth::None);
        let _ = std::fs::remove_dir_all(&d);
    }
}
