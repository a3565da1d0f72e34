//! Where the live server's threads run. Alone in its test binary (its own process), so the
//! threads it finds are this server's.

use std::net::SocketAddr;
use std::time::Duration;

use rig_live::client::{Event, LiveClient};
use rig_live::{LiveOptions, LiveServer};

/// Kernel ids of this process's threads whose name starts with `prefix`.
fn threads_named(prefix: &str) -> Vec<i32> {
    std::fs::read_dir("/proc/self/task")
        .unwrap()
        .flatten()
        .filter_map(|e| {
            let tid = e.file_name().to_string_lossy().parse::<i32>().ok()?;
            let comm = std::fs::read_to_string(e.path().join("comm")).ok()?;
            comm.trim().starts_with(prefix).then_some(tid)
        })
        .collect()
}

#[test]
fn every_server_thread_is_pinned_to_the_given_core_at_sched_other() {
    // GIVEN a server pinned to core 0 (every machine has one), started from a thread on the last
    // core: its threads must not just inherit where their creator runs
    let last = std::thread::available_parallelism().map_or(1, |n| n.get()) - 1;
    assert!(core_affinity::set_for_current(core_affinity::CoreId { id: last }));
    let opts = LiveOptions::default().with_core(Some(0));
    let server = LiveServer::start("127.0.0.1:0".parse().unwrap(), &opts).expect("starts");
    let addr: SocketAddr = server.addr();
    // A connected client, so the server's connection task runs too.
    let mut client = LiveClient::connect(addr, Duration::from_millis(50)).expect("connects");
    assert!(matches!(client.read().expect("serverInfo"), Event::ServerInfo(_)));
    // THEN the kernel reports each of its threads on core 0 only, SCHED_OTHER
    let threads = server.threads();
    assert!(!threads.is_empty());
    for t in &threads {
        assert_eq!(t.cores, vec![0], "{t:?}");
        assert_eq!(t.policy, "SCHED_OTHER", "{t:?}");
    }
    // AND every thread named like the runtime's is one of them (nothing escaped the placement)
    let ours: Vec<i32> = threads.iter().map(|t| t.tid).collect();
    for tid in threads_named("rig-live") {
        assert!(ours.contains(&tid), "thread {tid} is not accounted for: {ours:?}");
    }
    // AND the foxglove crate did not start its own default runtime (threads named tokio-runtime-w)
    assert!(threads_named("tokio-runtime").is_empty(), "the crate's default runtime was started");
    client.close();
    server.stop();
}
