//! The live server against a client of the protocol: what it advertises, what it sends, where
//! its threads run, and that a full queue drops instead of blocking.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use rig_live::client::{Event, LiveClient};
use rig_live::{LiveOptions, LiveServer, Offered};

const SCHEMA: &[u8] = br#"{"type":"object","title":"test.Sample","properties":{"seq":{"type":"integer"}}}"#;

fn ephemeral() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

/// Reads events until `f` returns something, failing after `within`.
fn until<T>(client: &mut LiveClient, within: Duration, mut f: impl FnMut(&LiveClient, Event) -> Option<T>) -> T {
    let end = Instant::now() + within;
    while Instant::now() < end {
        let e = client.read().expect("the connection holds");
        assert_ne!(e, Event::Closed, "the server closed the connection");
        if let Some(t) = f(client, e) {
            return t;
        }
    }
    panic!("nothing expected arrived within {within:?}");
}

/// Connects, reads serverInfo, and waits for `topic`'s advertisement.
fn connect_and_find(addr: SocketAddr, topic: &str) -> (LiveClient, rig_live::client::Advertised) {
    let mut client = LiveClient::connect(addr, Duration::from_millis(50)).expect("connects");
    let info = until(&mut client, Duration::from_secs(5), |_, e| match e {
        Event::ServerInfo(v) => Some(v),
        _ => None,
    });
    assert_eq!(info["name"], "rig", "{info}");
    let ch = until(&mut client, Duration::from_secs(5), |c, _| c.channel(topic).cloned());
    (client, ch)
}

/// Offers on `channel` until the subscription is in effect at the server (the first offer that
/// is not left unwatched), so what follows is deterministic.
fn wait_watched(tap: &rig_live::LiveTap, ch: &rig_live::LiveChannel) -> Offered {
    let end = Instant::now() + Duration::from_secs(5);
    loop {
        match tap.offer(ch, 0, b"{}") {
            Offered::Unwatched if Instant::now() < end => std::thread::sleep(Duration::from_millis(2)),
            Offered::Unwatched => panic!("the subscription never took effect"),
            other => return other,
        }
    }
}

#[test]
fn a_client_sees_the_channel_as_announced_and_receives_the_offered_bytes() {
    let server = LiveServer::start(ephemeral(), &LiveOptions::default()).expect("starts");
    assert_ne!(server.addr().port(), 0, "the bound port is reported");
    let tap = server.tap();
    let ch = tap.channel("/test/sample", "test.Sample", SCHEMA);
    // GIVEN a client that found the channel's advertisement
    let (mut client, adv) = connect_and_find(server.addr(), "/test/sample");
    assert_eq!(adv.encoding, "json");
    assert_eq!(adv.schema_name, "test.Sample");
    assert_eq!(adv.schema_encoding, "jsonschema");
    assert_eq!(adv.schema.as_bytes(), SCHEMA, "the schema travels as given");
    // Nobody subscribed yet: offers are left, not queued.
    assert_eq!(tap.offer(&ch, 1, b"{}"), Offered::Unwatched);
    client.subscribe(&[adv.id]).unwrap();
    assert_eq!(wait_watched(&tap, &ch), Offered::Queued);

    // WHEN 200 distinct messages are offered
    let t0 = 1_700_000_000_000_000_000u64;
    for i in 0..200u64 {
        let payload = format!(r#"{{"seq":{i}}}"#);
        assert_eq!(tap.offer(&ch, t0 + i, payload.as_bytes()), Offered::Queued);
    }

    // THEN each arrives in order as a message frame of that subscription, bytes and time intact
    let mut got = vec![];
    while got.len() < 200 {
        until(&mut client, Duration::from_secs(5), |_, e| match e {
            Event::Message { channel, log_time_ns, payload } if log_time_ns >= t0 => {
                assert_eq!(channel, adv.id);
                got.push((log_time_ns, payload));
                Some(())
            }
            _ => None,
        });
    }
    for (i, (t, p)) in got.iter().enumerate() {
        assert_eq!(*t, t0 + i as u64);
        assert_eq!(p, format!(r#"{{"seq":{i}}}"#).as_bytes());
    }
    client.close();
    let s = server.stop();
    assert_eq!(s.clients_seen, 1);
    assert_eq!(s.dropped, 0);
    assert!(s.sent >= 201, "{s:?}");
    assert_eq!(s.offered, s.unwatched + s.dropped + s.sent, "every offer is accounted for: {s:?}");
}

#[test]
fn a_full_queue_drops_and_counts_instead_of_blocking() {
    // GIVEN a queue of 8 that nobody drains before stop (an hour between drains)
    let opts = LiveOptions::default().with_queue_capacity(8).with_drain_period(Duration::from_secs(3600));
    let server = LiveServer::start(ephemeral(), &opts).expect("starts");
    let tap = server.tap();
    let ch = tap.channel("/test/burst", "test.Sample", SCHEMA);
    let (mut client, adv) = connect_and_find(server.addr(), "/test/burst");
    client.subscribe(&[adv.id]).unwrap();
    assert_eq!(wait_watched(&tap, &ch), Offered::Queued);

    // WHEN 1000 more are offered
    let started = Instant::now();
    let outcomes: Vec<Offered> = (0..1000).map(|i| tap.offer(&ch, i, b"{\"x\":1}")).collect();
    let took = started.elapsed();

    // THEN the queue takes 7 more (8 in all) and the rest are dropped, counted, at once
    assert_eq!(outcomes.iter().filter(|o| **o == Offered::Queued).count(), 7);
    assert_eq!(outcomes.iter().filter(|o| **o == Offered::Dropped).count(), 993);
    assert!(took < Duration::from_secs(2), "1000 offers took {took:?}: an offer waited");
    let before = server.stats();
    assert_eq!((before.dropped, before.sent), (993, 0), "{before:?}");
    // Stopping hands the 8 queued messages over.
    let s = server.stop();
    assert_eq!((s.sent, s.dropped), (8, 993), "{s:?}");
    assert_eq!(s.offered, s.unwatched + s.dropped + s.sent, "{s:?}");
    client.close();
}

#[test]
fn a_taken_port_is_an_error_naming_the_address() {
    let first = LiveServer::start(ephemeral(), &LiveOptions::default()).expect("starts");
    let err = LiveServer::start(first.addr(), &LiveOptions::default()).err().expect("the port is taken");
    let text = err.to_string();
    assert!(matches!(err, rig_live::LiveStartError::Bind { .. }), "{err:?}");
    assert!(text.contains(&first.addr().to_string()), "{text}");
    first.stop();
}
