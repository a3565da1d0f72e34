//! `cargo bench --bench recorder`: the recorder's encoding and file sink, figures only.
//! Throughput in messages per second (target >= 1M msg/s, issue 14; the rig's default traffic is
//! about 7k msg/s), the protobuf encoder and decoder alone, and MCAP bytes per minute of flight
//! on the default scenario.

use std::hint::black_box;
use std::time::Instant;

use rig_contract::msg::*;
use rig_contract::scenario::Scenario;
use rig_contract::sink::MessageSink;
use rig_recorder::{McapSink, TimeBase};

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    // Throughput: the rig's three busiest message kinds, interleaved; the sink as the recorder
    // process uses it (everything in the caller's thread) and as `rig sim` does (the MCAP framing
    // and zstd in a writer thread), in alternating runs.
    let n = 200_000u64;
    let (mut inline, mut threaded) = (vec![], vec![]);
    for run in 0..10 {
        let time = TimeBase::Sim { start_utc_ns: 1_700_000_000_000_000_000 };
        let out = Vec::with_capacity(64 << 20);
        let in_thread = run % 2 == 1;
        let mut sink =
            if in_thread { McapSink::with_writer_thread(out, time) } else { McapSink::new(out, time) }.unwrap();
        let t = Instant::now();
        for i in 0..n / 3 {
            let h = Header { seq: i, sim_time_ns: i * 1_000_000, mono_time_ns: 0 };
            sink.plant_state(&PlantState {
                header: h,
                position_m: [i as f64 * 1e-3, 0.1, 10.0],
                attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            });
            sink.rotor_command(&RotorCommand {
                header: h,
                rotor_rpm: [6000.0 + i as f64 * 1e-3; 4],
                ..Default::default()
            });
            sink.attitude_internals(&AttitudeInternals { header: h, ..Default::default() });
        }
        let written = sink.messages_written();
        black_box(sink.finish().unwrap());
        let rate = written as f64 / t.elapsed().as_secs_f64();
        if in_thread { threaded.push(rate) } else { inline.push(rate) }
    }
    for (what, rates) in [
        ("in the caller's thread (the recorder process)", &mut inline),
        ("with its writer thread (rig sim)", &mut threaded),
    ] {
        rates.sort_by(f64::total_cmp);
        println!(
            "recorder encode + MCAP write, {what}: median {:.0} msg/s (min {:.0}, max {:.0}; 5 runs of {n} messages) (target >= 1M)",
            rates[2], rates[0], rates[4]
        );
    }

    // The protobuf encoder and decoder alone, on the biggest message.
    let states: Vec<PlantState> = (0..n)
        .map(|i| PlantState {
            header: Header { seq: i, sim_time_ns: i * 1_000_000, mono_time_ns: i * 999_937 },
            position_m: [i as f64 * 1e-3, 0.1, 10.0 + (i as f64).sin()],
            euler_rad: [(i as f64 * 1e-2).cos(), 1.0 / 3.0, -0.5],
            attitude_wxyz: [1.0, 1e-3, 2e-3, 3e-3],
            rotor_rpm: [6000.0 + i as f64 * 1e-3; 4],
            ..Default::default()
        })
        .collect();
    let (mut enc, mut dec) = (vec![], vec![]);
    let mut bytes = 0;
    for _ in 0..5 {
        let mut buf = Vec::with_capacity(512);
        let mut all = Vec::with_capacity(states.len());
        let t = Instant::now();
        for s in &states {
            buf.clear();
            rig_recorder::proto::encode(s, &mut buf);
            all.push(buf.clone());
        }
        enc.push(n as f64 / t.elapsed().as_secs_f64());
        bytes = all.iter().map(Vec::len).sum::<usize>() / all.len();
        let t = Instant::now();
        for b in &all {
            black_box(rig_recorder::proto::decode::<PlantState>(b).unwrap());
        }
        dec.push(n as f64 / t.elapsed().as_secs_f64());
    }
    for v in [&mut enc, &mut dec] {
        v.sort_by(f64::total_cmp);
    }
    println!(
        "protobuf PlantState ({bytes} bytes): encode median {:.0} msg/s ({:.0}-{:.0}), decode median {:.0} msg/s ({:.0}-{:.0})",
        enc[2], enc[0], enc[4], dec[2], dec[0], dec[4]
    );
    // What the JSON of encoding version 1 cost on the same states (serde_json, as it wrote them).
    let mut json = vec![];
    let mut json_bytes = 0;
    for _ in 0..5 {
        let t = Instant::now();
        let all: Vec<Vec<u8>> = states.iter().map(|s| serde_json::to_vec(s).unwrap()).collect();
        json.push(n as f64 / t.elapsed().as_secs_f64());
        json_bytes = all.iter().map(Vec::len).sum::<usize>() / all.len();
    }
    json.sort_by(f64::total_cmp);
    println!(
        "JSON PlantState ({json_bytes} bytes), for comparison: encode median {:.0} msg/s ({:.0}-{:.0})",
        json[2], json[0], json[4]
    );

    // Bytes per minute of flight: the default scenario for 60 s in rig sim.
    let mut s = Scenario::from_toml(include_str!("../scenarios/default.toml"), "default").unwrap();
    s.duration_s = 60.0;
    let mut buf = Vec::new();
    {
        let mut sink = McapSink::new(&mut buf, TimeBase::Sim { start_utc_ns: 0 }).unwrap();
        rig_sim::Simulation::new(&s).run(&mut sink);
        sink.finish().unwrap();
    }
    println!(
        "MCAP size: {:.1} MiB per minute of flight (default scenario, rig sim channels, zstd)",
        buf.len() as f64 / (1u64 << 20) as f64
    );
}
