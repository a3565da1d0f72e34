use super::*;

fn scenario(extra: &str) -> Scenario {
    let src = format!("{}\n{extra}", include_str!("../../../scenarios/default.toml"));
    Scenario::from_toml(&src, "x").unwrap()
}

#[test]
fn probes_that_share_a_core_run_in_separate_rounds() {
    let t = targets(&scenario(""), 2);
    let r: Vec<Vec<&str>> = rounds(&t).iter().map(|r| r.iter().map(|t| t.role.name()).collect()).collect();
    assert_eq!(r, vec![vec!["plant", "attitude-ctl"], vec!["position-ctl"]]);
    // On one core, every probe in its own round.
    assert_eq!(rounds(&targets(&scenario(""), 1)).len(), 3);
}

#[test]
fn cyclictest_gets_the_rigs_pm_qos_setting() {
    let a = cyclictest_args(1, Some(80), 1000, 2.0, None);
    assert!(a.contains(&"--laptop".to_string()) && a.windows(2).any(|w| w == ["-l", "2000"]), "{a:?}");
    let a = cyclictest_args(0, None, 10_000, 1.0, Some(0));
    assert!(a.contains(&"--latency=0".to_string()) && a.contains(&"--policy=other".to_string()), "{a:?}");
}

#[test]
fn cyclictest_histogram_parses_with_overflows_and_stalls() {
    let text = "# /dev/cpu_dma_latency set to 0us\n000000 000000\n000010 000090\n000011 000005\n\
                001200 000002\n# Total: 000000099\n# Min Latencies: 00010\n# Avg Latencies: 00040\n\
                # Max Latencies: 25000\n# Histogram Overflows: 00002\n# Thread 0: 00003 00007\n";
    let h = parse_cyclictest(text, 20_000).unwrap();
    let p = h.samples.percentiles();
    assert_eq!((p.count, h.overflows, h.over_1ms, h.max_us), (99, 2, 4, 25_000));
    assert!((p.p50_us - 10.0).abs() < 0.01, "{p:?}");
    assert!(parse_cyclictest("cyclictest: unable to change scheduling policy\n", 20_000).is_none());
}

#[test]
fn a_short_block_measures_every_part_and_blocks_pool() {
    let s = scenario("");
    let a = measure(&s, 0.1).unwrap();
    let b = measure(&s, 0.1).unwrap();
    let roles: Vec<&str> = a.baseline.wake.iter().map(|w| w.role.as_str()).collect();
    assert_eq!(roles, ["plant", "attitude-ctl", "position-ctl"]);
    for w in &a.baseline.wake {
        assert!(w.latency.count > 0 && w.latency.p50_us <= w.latency.p99_us, "{w:?}");
    }
    assert!(a.baseline.channel.latency.count > 0);
    assert!(a.baseline.round_trip.same_core.as_ref().unwrap().latency.count > 0);
    let f = floors(&s, &[&a, &b]);
    let n = |x: &Block| x.baseline.wake[1].latency.count;
    assert_eq!(f.loops["attitude-ctl"].latency.count, n(&a) + n(&b));
    assert_eq!((f.blocks, f.loops["attitude-ctl"].source.as_str()), (2, "wake probe"));
    // A data-triggered attitude loop's floor is the channel.
    let data = scenario("[rig]\nattitude_trigger = \"data\"\n");
    let f = floors(&data, &[&a, &b]);
    assert_eq!(f.loops["attitude-ctl"].source, "channel");
    assert_eq!(f.loops["attitude-ctl"].latency.count, a.channel.len() + b.channel.len());
    let text = render(&a.baseline);
    assert!(text.contains("wake latency") && text.contains("round trip") && text.contains("channel"), "{text}");
}

#[test]
fn seconds_must_be_positive() {
    assert!(measure(&scenario(""), 0.0).unwrap_err().to_string().contains("seconds"));
}
