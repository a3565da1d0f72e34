//! Where a Zenoh endpoint (`tcp/<host>:<port>`) listens: this host only, every interface, or
//! addresses the user chose. Read as the C library reads a host (so `0`, `0x0`, `0.0` and
//! `[::0]` are the wildcard they bind, and `127.1` is loopback); host names need a resolver, which
//! the caller brings ([`scope`] takes the addresses).

use std::net::{IpAddr, Ipv4Addr};

/// Where a listening endpoint accepts connections from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scope {
    /// Only this host (every address is loopback).
    Loopback,
    /// Every interface (some address is `0.0.0.0` or `::`).
    AllInterfaces,
    /// Addresses of this host's interfaces that other hosts may reach.
    Specific,
}

/// The host and port of a `tcp/<host>:<port>` endpoint (Zenoh's `?metadata` and `#config`
/// suffixes ignored; an IPv6 host without its brackets).
pub fn tcp_host_port(endpoint: &str) -> Result<(&str, u16), String> {
    let Some(rest) = endpoint.strip_prefix("tcp/") else {
        return Err(format!("`{endpoint}`: the bridge speaks TCP (`tcp/<address>:<port>`)"));
    };
    let addr = rest.split(['?', '#']).next().unwrap_or_default();
    let needs_port = || format!("`{endpoint}`: needs a port (`tcp/<address>:<port>`)");
    let (host, port) = match addr.strip_prefix('[') {
        Some(v6) => {
            let (host, after) = v6.split_once(']').ok_or_else(|| format!("`{endpoint}`: no `]` after the address"))?;
            (host, after.strip_prefix(':').ok_or_else(needs_port)?)
        }
        None => addr.rsplit_once(':').ok_or_else(needs_port)?,
    };
    let port: u16 = port.parse().map_err(|_| format!("`{endpoint}`: `{port}` is not a port (0..=65535)"))?;
    if host.is_empty() {
        return Err(format!("`{endpoint}`: no address before the port (write 127.0.0.1 for this host only)"));
    }
    Ok((host, port))
}

/// `host` as an address when it is a numeric one, in any form the C library accepts: IPv6, or
/// IPv4 in `inet_aton`'s forms (`a.b.c.d`, `a.b.c`, `a.b`, `a`; each part decimal, octal with a
/// leading 0, or hex with 0x). `None`: a name, to be resolved.
pub fn literal_ip(host: &str) -> Option<IpAddr> {
    if let Ok(ip) = host.parse::<IpAddr>() {
        return Some(ip);
    }
    // A scope id (`fe80::1%eth0`) does not change which address it is.
    if let Some((ip, _)) = host.split_once('%')
        && let Ok(ip) = ip.parse::<IpAddr>()
    {
        return Some(ip);
    }
    inet_aton(host).map(IpAddr::V4)
}

fn inet_aton(host: &str) -> Option<Ipv4Addr> {
    let parts: Vec<u64> = host.split('.').map(aton_part).collect::<Option<_>>()?;
    let (last, leading) = parts.split_last()?;
    if leading.len() > 3 || leading.iter().any(|p| *p > 255) {
        return None;
    }
    let room = 8 * (4 - leading.len() as u32);
    if room < 64 && *last >= 1u64 << room {
        return None;
    }
    let mut v = 0u64;
    for p in leading {
        v = v << 8 | p;
    }
    Some(Ipv4Addr::from(((v << room) | last) as u32))
}

fn aton_part(p: &str) -> Option<u64> {
    let (digits, radix) = if let Some(h) = p.strip_prefix("0x").or_else(|| p.strip_prefix("0X")) {
        (h, 16)
    } else if p.len() > 1 && p.starts_with('0') {
        (&p[1..], 8)
    } else {
        (p, 10)
    };
    if digits.is_empty() && radix != 16 || !digits.chars().all(|c| c.is_digit(radix)) {
        return None;
    }
    if digits.is_empty() {
        return Some(0);
    }
    u64::from_str_radix(digits, radix).ok().filter(|v| *v <= u64::from(u32::MAX))
}

/// Where a socket bound to every one of `addrs` listens (IPv4-mapped IPv6 read as IPv4).
pub fn scope(addrs: &[IpAddr]) -> Scope {
    let addrs: Vec<IpAddr> = addrs.iter().map(|a| a.to_canonical()).collect();
    if addrs.iter().any(IpAddr::is_unspecified) {
        Scope::AllInterfaces
    } else if !addrs.is_empty() && addrs.iter().all(IpAddr::is_loopback) {
        Scope::Loopback
    } else {
        Scope::Specific
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numeric_hosts_are_read_as_the_c_library_reads_them() {
        // (endpoint, its scope; None: a name to resolve)
        let cases: &[(&str, Option<Scope>)] = &[
            ("tcp/127.0.0.1:7447", Some(Scope::Loopback)),
            ("tcp/127.1:7447", Some(Scope::Loopback)),
            ("tcp/127.0.0.2:7447", Some(Scope::Loopback)),
            ("tcp/0x7f000001:7447", Some(Scope::Loopback)),
            ("tcp/[::1]:7447", Some(Scope::Loopback)),
            ("tcp/[::ffff:127.0.0.1]:7447", Some(Scope::Loopback)),
            ("tcp/0.0.0.0:7447", Some(Scope::AllInterfaces)),
            ("tcp/0:7447", Some(Scope::AllInterfaces)),
            ("tcp/00:7447", Some(Scope::AllInterfaces)),
            ("tcp/0x0:7447", Some(Scope::AllInterfaces)),
            ("tcp/0.0:7447", Some(Scope::AllInterfaces)),
            ("tcp/0.0.0:7447", Some(Scope::AllInterfaces)),
            ("tcp/000.000.000.000:7447", Some(Scope::AllInterfaces)),
            ("tcp/[::]:7447", Some(Scope::AllInterfaces)),
            ("tcp/[::0]:7447", Some(Scope::AllInterfaces)),
            ("tcp/[0:0:0:0:0:0:0:0]:7447", Some(Scope::AllInterfaces)),
            ("tcp/[::ffff:0.0.0.0]:7447", Some(Scope::AllInterfaces)),
            ("tcp/0.0.0.0:7447#iface=eth0", Some(Scope::AllInterfaces)),
            ("tcp/10.0.0.1:7447", Some(Scope::Specific)),
            ("tcp/[fe80::1%eth0]:7447", Some(Scope::Specific)),
            ("tcp/localhost:7447", None),
            ("tcp/rig-host.example:7447", None),
            ("tcp/256.0.0.1:7447", None),
        ];
        for (endpoint, want) in cases {
            let (host, port) = tcp_host_port(endpoint).unwrap_or_else(|e| panic!("{endpoint}: {e}"));
            assert_eq!(port, 7447, "{endpoint}");
            assert_eq!(literal_ip(host).map(|ip| scope(&[ip])), *want, "{endpoint}");
        }
    }

    #[test]
    fn endpoints_without_tcp_or_a_port_are_refused() {
        for (endpoint, says) in [
            ("udp/127.0.0.1:7447", "speaks TCP"),
            ("tcp/0.0.0.0", "needs a port"),
            ("tcp/[::]", "needs a port"),
            ("tcp/:7447", "no address"),
            ("tcp/127.0.0.1:99999", "not a port"),
        ] {
            let e = tcp_host_port(endpoint).expect_err(endpoint);
            assert!(e.contains(says), "{endpoint}: {e}");
        }
    }

    #[test]
    fn one_wildcard_among_addresses_is_every_interface() {
        let lo: IpAddr = "127.0.0.1".parse().unwrap();
        let any: IpAddr = "::".parse().unwrap();
        let lan: IpAddr = "192.168.1.2".parse().unwrap();
        assert_eq!(scope(&[lo, any]), Scope::AllInterfaces);
        assert_eq!(scope(&[lo, lan]), Scope::Specific);
        assert_eq!(scope(&[]), Scope::Specific);
    }
}
