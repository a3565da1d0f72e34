//! The live server against a client of the protocol: what it advertises under each subprotocol,
//! what it sends (messages and time), whom it refuses or drops, and that a full queue drops
//! instead of blocking.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use rig_live::client::{Event, LiveClient, LiveClientError};
use rig_live::{ChannelSpec, LiveChannel, LiveOptions, LiveServer, LiveTap, Offered};

const SCHEMA: &[u8] = br#"{"type":"object","title":"test.Sample","properties":{"seq":{"type":"integer"}}}"#;

/// A JSON channel of [`SCHEMA`].
fn json_channel(tap: &LiveTap, topic: &str) -> LiveChannel {
    let spec = ChannelSpec {
        topic,
        message_encoding: "json",
        schema_name: "test.Sample",
        schema_encoding: "jsonschema",
        schema: SCHEMA,
    };
    tap.channel(&spec).expect("a text schema")
}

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
    let ch = json_channel(&tap, "/test/sample");
    // GIVEN a client that found the channel's advertisement
    let (mut client, adv) = connect_and_find(server.addr(), "/test/sample");
    assert_eq!(adv.encoding, "json");
    assert_eq!(adv.schema_name, "test.Sample");
    assert_eq!(adv.schema_encoding, "jsonschema");
    assert_eq!(adv.schema, SCHEMA, "the schema travels as given");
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

    // THEN each arrives in order as a message frame of that subscription, bytes and time intact,
    // after a time message that set the client's clock to the first one's log time
    let mut got = vec![];
    let mut clocks = vec![];
    while got.len() < 200 {
        until(&mut client, Duration::from_secs(5), |_, e| match e {
            Event::Message { channel, log_time_ns, payload } if log_time_ns >= t0 => {
                assert_eq!(channel, adv.id);
                got.push((log_time_ns, payload));
                Some(())
            }
            Event::Time(t) => {
                clocks.push((t, got.len()));
                None
            }
            _ => None,
        });
    }
    assert!(clocks.contains(&(t0, 0)), "the clock was set to the first message's time before it: {clocks:?}");
    assert!(clocks.windows(2).all(|w| w[0].0 < w[1].0), "the clock only moves forward: {clocks:?}");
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
    let ch = json_channel(&tap, "/test/burst");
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

/// A client offering `subprotocols` joins, subscribes to `topic` and returns the first message at
/// or after `t0` that `tap` offers (offering until one arrives).
fn first_message(server: &LiveServer, ch: &LiveChannel, subprotocols: &[&str], t0: u64) -> (String, Vec<u8>, u64) {
    let tap = server.tap();
    let mut client =
        LiveClient::connect_offering(server.addr(), Duration::from_millis(20), subprotocols).expect("accepted");
    let adv = until(&mut client, Duration::from_secs(5), |c, _| c.channel(ch.topic()).cloned());
    client.subscribe(&[adv.id]).unwrap();
    wait_watched(&tap, ch);
    let end = Instant::now() + Duration::from_secs(5);
    while Instant::now() < end {
        tap.offer(ch, t0, b"\x08\x96\x01");
        match client.read().expect("the connection holds") {
            Event::Message { log_time_ns, payload, .. } if log_time_ns == t0 => {
                let chosen = client.subprotocol().to_string();
                client.close();
                return (chosen, adv.schema, payload.len() as u64);
            }
            _ => {}
        }
    }
    panic!("no message for a client offering {subprotocols:?}");
}

#[test]
fn both_subprotocols_get_the_same_channels_and_bytes_and_binary_schemas_travel_intact() {
    let server = LiveServer::start(ephemeral(), &LiveOptions::default()).expect("starts");
    let tap = server.tap();
    // A protobuf channel: its schema a binary FileDescriptorSet (any bytes, some not UTF-8).
    let fds: Vec<u8> = (0..=255u8).rev().collect();
    let spec = ChannelSpec {
        topic: "/test/proto",
        message_encoding: "protobuf",
        schema_name: "test.Proto",
        schema_encoding: "protobuf",
        schema: &fds,
    };
    let ch = tap.channel(&spec).expect("binary schemas are fine");
    // Lichtblick's and @foxglove/ws-protocol's name; current Foxglove's; one listed after a
    // name this server does not speak
    let cases: [(&[&str], &str); 3] = [
        (&["foxglove.websocket.v1"], "foxglove.websocket.v1"),
        (&["foxglove.sdk.v1"], "foxglove.sdk.v1"),
        (&["foxglove.sdk.v1.1", "foxglove.websocket.v1"], "foxglove.websocket.v1"),
    ];
    for (i, (offered, expected)) in cases.into_iter().enumerate() {
        let (chosen, schema, len) = first_message(&server, &ch, offered, 1_000 + i as u64);
        assert_eq!(chosen, expected, "offering {offered:?}");
        assert_eq!(schema, fds, "offering {offered:?}: the schema's bytes");
        assert_eq!(len, 3, "offering {offered:?}");
    }
    let s = server.stop();
    assert_eq!(s.clients_seen, 3, "{s:?}");
}

#[test]
fn a_client_offering_neither_subprotocol_is_refused_saying_which_to_offer() {
    let server = LiveServer::start(ephemeral(), &LiveOptions::default()).expect("starts");
    for offered in [&[][..], &["foxglove.sdk.v1.1"][..], &["chat"][..]] {
        match LiveClient::connect_offering(server.addr(), Duration::from_millis(50), offered) {
            Err(LiveClientError::Refused { status, body, .. }) => {
                assert_eq!(status, 400, "{offered:?}");
                assert!(body.contains("foxglove.websocket.v1") && body.contains("foxglove.sdk.v1"), "{body}");
            }
            Ok(_) => panic!("offering {offered:?} was accepted"),
            Err(e) => panic!("offering {offered:?}: {e}"),
        }
    }
    assert_eq!(server.stop().clients_seen, 0);
}

#[test]
fn clients_past_the_limit_are_refused_until_one_leaves() {
    let server = LiveServer::start(ephemeral(), &LiveOptions::default().with_max_clients(1)).expect("starts");
    let first = LiveClient::connect(server.addr(), Duration::from_millis(50)).expect("the first is served");
    let wait = |f: &dyn Fn() -> bool| {
        let end = Instant::now() + Duration::from_secs(5);
        while !f() && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    wait(&|| server.stats().clients_seen == 1);
    match LiveClient::connect(server.addr(), Duration::from_millis(50)) {
        Err(LiveClientError::Refused { status: 503, body, .. }) => assert!(body.contains("at most 1"), "{body}"),
        Ok(_) => panic!("a second client was served"),
        Err(e) => panic!("{e}"),
    }
    first.close();
    let end = Instant::now() + Duration::from_secs(5);
    let second = loop {
        match LiveClient::connect(server.addr(), Duration::from_millis(50)) {
            Ok(c) => break c,
            Err(_) if Instant::now() < end => std::thread::sleep(Duration::from_millis(10)),
            Err(e) => panic!("the place never freed: {e}"),
        }
    };
    second.close();
    assert_eq!(server.stop().clients_seen, 2);
}

/// Issue 26: 50 handshakes at once got 28 served against a limit of 8 (the limit was checked after
/// the handshake): 50 connections opened first, then their 50 handshakes sent together. An
/// accepted connection now takes its place before any handshake.
#[test]
fn a_burst_of_handshakes_gets_no_more_than_the_limit() {
    use std::io::{Read, Write};
    const LIMIT: usize = 8;
    const BURST: usize = 50;
    let server = LiveServer::start(ephemeral(), &LiveOptions::default().with_max_clients(LIMIT)).expect("starts");
    let mut streams: Vec<std::net::TcpStream> = (0..BURST)
        .map(|_| std::net::TcpStream::connect_timeout(&server.addr(), Duration::from_secs(5)).expect("connects"))
        .collect();
    // Every connection accepted and waiting for its handshake.
    std::thread::sleep(Duration::from_millis(200));
    let request = format!(
        "GET / HTTP/1.1\r\nHost: {}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {}\r\n\r\n",
        server.addr(),
        rig_live::client::SUBPROTOCOL
    );
    for s in &mut streams {
        // A connection closed unanswered may refuse the write: it is not served either.
        let _ = s.write_all(request.as_bytes());
    }
    let mut served = 0;
    for s in &mut streams {
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut head = [0u8; 12];
        if s.read_exact(&mut head).is_ok() && head.starts_with(b"HTTP/1.1 101") {
            served += 1;
        } else if head.starts_with(b"HTTP/1.1 503") {
            let mut rest = String::new();
            let _ = s.read_to_string(&mut rest);
            assert!(rest.contains("at most 8 clients"), "{rest}");
        }
    }
    assert!(served <= LIMIT, "{served} of {BURST} handshakes served against a limit of {LIMIT}");
    assert!(served >= 1, "none of {BURST} handshakes was served");
    drop(streams);
    server.stop();
}

#[test]
fn a_client_that_stops_reading_loses_messages_then_is_dropped_while_offers_never_wait() {
    // GIVEN a client that subscribes and then never reads, with a small backlog and stall limit
    let opts = LiveOptions::default()
        .with_queue_capacity(64)
        .with_client_backlog(16)
        .with_stall_limit(Duration::from_millis(300));
    let server = LiveServer::start(ephemeral(), &opts).expect("starts");
    let tap = server.tap();
    let ch = json_channel(&tap, "/test/flood");
    let (mut client, adv) = connect_and_find(server.addr(), "/test/flood");
    client.subscribe(&[adv.id]).unwrap();
    wait_watched(&tap, &ch);
    // WHEN 64 KiB messages keep coming (filling the kernel's socket buffers)
    let big = vec![b'x'; 64 * 1024];
    let end = Instant::now() + Duration::from_secs(20);
    let mut slowest = Duration::ZERO;
    while server.stats().clients_dropped == 0 && Instant::now() < end {
        let t = Instant::now();
        tap.offer(&ch, 1, &big);
        slowest = slowest.max(t.elapsed());
        std::thread::sleep(Duration::from_micros(500));
    }
    // THEN it lost messages (counted), was dropped after the stall limit, and no offer waited
    let s = server.stats();
    assert_eq!(s.clients_dropped, 1, "{s:?}");
    assert!(s.lagged > 0, "{s:?}");
    assert!(slowest < Duration::from_millis(100), "an offer took {slowest:?}");
    // AND its subscription ended with it: offers are left again
    let end = Instant::now() + Duration::from_secs(5);
    while tap.offer(&ch, 2, b"{}") != Offered::Unwatched {
        assert!(Instant::now() < end, "the dropped client's subscription still counts");
        std::thread::sleep(Duration::from_millis(5));
    }
    drop(client);
    server.stop();
}

#[test]
fn a_client_sending_what_is_not_the_protocol_is_told_why_and_dropped() {
    let server = LiveServer::start(ephemeral(), &LiveOptions::default()).expect("starts");
    let tap = server.tap();
    let _ch = json_channel(&tap, "/test/x");
    let (mut client, adv) = connect_and_find(server.addr(), "/test/x");
    // Requests it does not offer, or that name nothing, are answered and the client stays.
    client.send(r#"{"op":"getParameters","parameterNames":[]}"#).unwrap();
    client.send(&format!(r#"{{"op":"subscribe","subscriptions":[{{"id":5,"channelId":{}}}]}}"#, adv.id + 100)).unwrap();
    let mut statuses = vec![];
    while statuses.len() < 2 {
        until(&mut client, Duration::from_secs(5), |_, e| match e {
            Event::Other(v) if v["op"] == "status" => {
                statuses.push(v);
                Some(())
            }
            _ => None,
        });
    }
    assert_eq!(statuses[0]["level"], 1, "{statuses:?}");
    assert!(statuses[0]["message"].as_str().unwrap().contains("getParameters"), "{statuses:?}");
    assert_eq!(statuses[1]["level"], 2, "{statuses:?}");
    assert!(statuses[1]["message"].as_str().unwrap().contains("no channel"), "{statuses:?}");
    // WHEN it sends what is not JSON
    client.send("hello?").unwrap();
    // THEN it is told why, then closed
    let why = until(&mut client, Duration::from_secs(5), |_, e| match e {
        Event::Other(v) if v["op"] == "status" => Some(v),
        _ => None,
    });
    assert!(why["message"].as_str().unwrap().contains("not JSON"), "{why}");
    let end = Instant::now() + Duration::from_secs(5);
    loop {
        match client.read() {
            Ok(Event::Closed) | Err(_) => break,
            Ok(_) if Instant::now() < end => {}
            Ok(e) => panic!("still open: {e:?}"),
        }
    }
    assert_eq!(server.stop().clients_dropped, 1);
}

#[test]
fn a_removed_channel_is_unadvertised_and_its_subscriptions_end() {
    let server = LiveServer::start(ephemeral(), &LiveOptions::default()).expect("starts");
    let tap = server.tap();
    let ch = json_channel(&tap, "/test/gone");
    let (mut client, adv) = connect_and_find(server.addr(), "/test/gone");
    client.subscribe(&[adv.id]).unwrap();
    wait_watched(&tap, &ch);
    tap.remove(&ch);
    let ids = until(&mut client, Duration::from_secs(5), |_, e| match e {
        Event::Other(v) if v["op"] == "unadvertise" => Some(v["channelIds"].clone()),
        _ => None,
    });
    assert_eq!(ids, serde_json::json!([adv.id]));
    assert_eq!(tap.offer(&ch, 1, b"{}"), Offered::Unwatched);
    client.close();
    server.stop();
}

#[test]
fn an_unsubscribed_channel_is_left_again() {
    let server = LiveServer::start(ephemeral(), &LiveOptions::default()).expect("starts");
    let tap = server.tap();
    let ch = json_channel(&tap, "/test/u");
    let (mut client, adv) = connect_and_find(server.addr(), "/test/u");
    client.subscribe(&[adv.id]).unwrap();
    wait_watched(&tap, &ch);
    client.unsubscribe(&[adv.id]).unwrap();
    let end = Instant::now() + Duration::from_secs(5);
    while tap.offer(&ch, 1, b"{}") != Offered::Unwatched {
        assert!(Instant::now() < end, "the subscription never ended");
        std::thread::sleep(Duration::from_millis(2));
    }
    client.close();
    server.stop();
}

#[test]
fn a_text_schema_that_is_not_utf8_is_refused_naming_the_topic() {
    let server = LiveServer::start(ephemeral(), &LiveOptions::default()).expect("starts");
    let spec = ChannelSpec {
        topic: "/test/bad",
        message_encoding: "json",
        schema_name: "x",
        schema_encoding: "jsonschema",
        schema: &[0xff, 0xfe],
    };
    let err = server.tap().channel(&spec).err().expect("refused").to_string();
    assert!(err.contains("/test/bad") && err.contains("jsonschema"), "{err}");
    server.stop();
}

/// Issue 28: `/tf_static` is sent once, at the run's start; a client that came later never got
/// it, so no rotor frame resolved. A latched channel hands its newest message to each client as
/// it subscribes; a channel that is not latched does not.
#[test]
fn a_latched_channel_reaches_a_client_that_subscribes_after_it_was_sent() {
    let server = LiveServer::start(ephemeral(), &LiveOptions::default()).expect("starts");
    let tap = server.tap();
    let spec = |topic| ChannelSpec {
        topic,
        message_encoding: "json",
        schema_name: "test.Sample",
        schema_encoding: "jsonschema",
        schema: SCHEMA,
    };
    let latched = tap.latched_channel(&spec("/test/static")).unwrap();
    let plain = tap.channel(&spec("/test/plain")).unwrap();
    let t0 = 1_700_000_000_000_000_000u64;
    // GIVEN both offered before any client (the second latched offer replaces the first)
    assert_eq!(tap.offer(&latched, t0, br#"{"seq":0}"#), Offered::Unwatched);
    assert_eq!(tap.offer(&latched, t0 + 1, br#"{"seq":1}"#), Offered::Unwatched);
    assert_eq!(tap.offer(&plain, t0 + 1, br#"{"seq":9}"#), Offered::Unwatched);
    // WHEN a client connects later and subscribes to both
    let (mut client, stat) = connect_and_find(server.addr(), "/test/static");
    let plain_id = until(&mut client, Duration::from_secs(5), |c, _| c.channel("/test/plain").map(|a| a.id));
    client.subscribe(&[stat.id, plain_id]).unwrap();
    // THEN it gets the latched channel's newest message at once, and nothing of the other
    let (channel, t, payload) = until(&mut client, Duration::from_secs(5), |_, e| match e {
        Event::Message { channel, log_time_ns, payload } => Some((channel, log_time_ns, payload)),
        _ => None,
    });
    assert_eq!((channel, t, payload.as_slice()), (stat.id, t0 + 1, &br#"{"seq":1}"#[..]));
    // A second client too, however late.
    let (mut second, stat2) = connect_and_find(server.addr(), "/test/static");
    second.subscribe(&[stat2.id]).unwrap();
    let got = until(&mut second, Duration::from_secs(5), |_, e| match e {
        Event::Message { log_time_ns, .. } => Some(log_time_ns),
        _ => None,
    });
    assert_eq!(got, t0 + 1);
    client.close();
    second.close();
    let s = server.stop();
    assert_eq!(s.offered, 3);
}
