//! The plots' tests: the series in bounded memory, and every plot drawn, decoded and looked at.

use rig_contract::msg::*;
use rig_contract::sink::MessageSink;

use super::data::*;
use super::draw::*;
use super::phase::*;
use super::spectrum::*;
use super::time::*;
use super::*;

#[test]
fn a_short_series_is_kept_whole() {
    let mut s = Thinned::default();
    for i in 0..MAX_BUCKETS {
        s.push(i as f64, (i % 7) as f64);
    }
    assert_eq!(s.points.len(), 2 * MAX_BUCKETS);
    assert!(s.points.chunks(2).enumerate().all(|(i, b)| b[0] == b[1] && b[0] == (i as f64, (i % 7) as f64)));
}

#[test]
fn a_long_series_stays_bounded_and_keeps_its_extremes_and_its_ends() {
    let mut s = Thinned::default();
    let n = 37 * MAX_BUCKETS as u64 + 11;
    let spike = 123_457;
    for i in 0..n {
        let y = if i == spike {
            9.0
        } else if i == spike + 3 {
            -9.0
        } else {
            (i % 10) as f64 / 9.0
        };
        s.push(i as f64, y);
    }
    assert!(s.points.len() <= 2 * MAX_BUCKETS && s.points.len() >= MAX_BUCKETS, "{}", s.points.len());
    assert!(s.points.capacity() <= 2 * MAX_BUCKETS, "room for {} points, not flat in flight time", s.points.capacity());
    assert!(s.points.contains(&(spike as f64, 9.0)) && s.points.contains(&((spike + 3) as f64, -9.0)), "spikes kept");
    assert!(s.points.windows(2).all(|w| w[0].0 <= w[1].0), "in time order");
    assert_eq!(s.span(), Some((0.0, (n - 1) as f64)), "the whole run is drawn");
    // Every bucket of a signal that spans [0, 1) many times over keeps nearly that whole span.
    let full = s.points.chunks(2).rev().skip(1).filter(|b| b[0].1.min(b[1].1) < 0.01 && b[0].1.max(b[1].1) > 0.99);
    assert!(full.count() >= s.points.len() / 2 - 2, "the band of a chattering signal is its envelope");
}

#[test]
fn a_step_stays_at_its_sample_in_a_long_series() {
    let mut s = Thinned::default();
    let step = 1_000_003u64;
    for i in 0..2_000_000u64 {
        s.push(i as f64 * 1e-3, if i < step { 0.0 } else { 0.5 });
    }
    let rises: Vec<f64> = held(&s.drawn()).windows(2).filter(|w| w[1].1 > w[0].1).map(|w| w[1].0).collect();
    assert_eq!(rises, vec![step as f64 * 1e-3], "the held reference steps once, at the step's own sample");
}

#[test]
fn a_nan_in_a_bucket_gives_way_to_a_number() {
    let mut s = Thinned::default();
    for i in 0..(4 * MAX_BUCKETS) {
        s.push(i as f64, if i % 5 == 0 { f64::NAN } else { 1.0 });
    }
    assert!(s.points.iter().all(|p| p.1 == 1.0), "a bucket with a number draws it");
}

#[test]
fn the_phase_path_stays_bounded_and_evenly_spaced() {
    let mut s = Strided::default();
    let n = 37 * MAX_POINTS as u64 + 11;
    for i in 0..n {
        s.push(i as f64, 0.0);
    }
    assert!(s.points.len() <= MAX_POINTS && s.points.len() > MAX_POINTS / 4, "{}", s.points.len());
    assert!(s.points.capacity() <= MAX_POINTS, "room for {} points, not flat in flight time", s.points.capacity());
    let gap = s.points[1].0 - s.points[0].0;
    assert_eq!(gap, s.stride as f64);
    assert!(s.points.windows(2).all(|w| w[1].0 - w[0].0 == gap), "uneven spacing");
    assert_eq!(s.points[0].0, 0.0);
    assert!(s.points.last().unwrap().0 > (n - 1 - s.stride) as f64, "the end of the run is drawn");
}

#[test]
fn shading_merges_neighbours_past_its_bound() {
    let mut d = PlotData::default();
    for i in 0..3 * MAX_SHADES {
        d.push_shade(i as f64, i as f64 + 0.5);
    }
    assert!(d.shade.len() <= MAX_SHADES);
    assert_eq!(d.shade[0].0, 0.0);
    assert_eq!(d.shade.last().unwrap().1, 3.0 * MAX_SHADES as f64 - 0.5);
}

/// Data for every plot: states and their estimates, references, spinning rotors, the
/// attitude loop's internals (a pitch surface that moves), and each loop's timing.
fn every_plots_data() -> PlotData {
    let mut d = PlotData::default();
    for k in 0..1000u64 {
        let h = Header { seq: k, sim_time_ns: k * 1_000_000, mono_time_ns: 0 };
        let x = (k as f64 * 0.01).sin();
        let position_m = [x, 0.3 * x, 10.0 + 0.1 * x];
        d.plant_state(&PlantState { header: h, position_m, ..Default::default() });
        let estimate = [x + 1e-3, 0.3 * x, 10.0 + 0.1 * x];
        d.estimated_state(&PlantState { header: h, position_m: estimate, ..Default::default() });
        d.reference(&Reference { header: h, position_m: [0.5, 0.0, 10.0], ..Default::default() });
        d.attitude_setpoint(&AttitudeSetpoint { header: h, ..Default::default() });
        let rpm = 4000.0 + 3000.0 * x;
        d.rotor_command(&RotorCommand { header: h, rotor_rpm: [rpm; 4], ..Default::default() });
        let mut a = AttitudeInternals { header: h, ..Default::default() };
        (a.pitch.e, a.pitch.e_dot, a.pitch.u, a.pitch.s) = (x, x.cos(), x, 6.0 * x);
        d.attitude_internals(&a);
        d.actuation(&Actuation { header: h, latency_ns: 1000 + k, ..Default::default() });
        for role in TIMED_ROLES {
            d.loop_timing(&LoopTiming {
                header: h,
                role: role as u32,
                wake_latency_ns: 5000 + k,
                ..Default::default()
            });
        }
    }
    d
}

fn setup() -> RunSetup {
    RunSetup {
        scenario: "unit".into(),
        laws: "ch7 / csmc".into(),
        pitch_slope: Some(6.0),
        attitude_hz: Some(1000.0),
        position_hz: Some(100.0),
        rotor_max_rpm: Some(7000.0),
        ..RunSetup::default()
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rig-plots-unit-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A PNG's width, height and RGB pixels.
fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
    let mut png = png::Decoder::new(std::fs::File::open(path).unwrap()).read_info().unwrap();
    let mut buf = vec![0; png.output_buffer_size()];
    let info = png.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb, "{}", path.display());
    (info.width, info.height, buf)
}

/// The colours of the middle half (in height) of stacked panel `k`, with their pixel counts.
fn panel_colours(png: &(u32, u32, Vec<u8>), k: u32) -> std::collections::HashMap<[u8; 3], usize> {
    let (w, _, px) = png;
    let top = TITLE_H + k * PANEL_H;
    let mut seen = std::collections::HashMap::new();
    for y in top + PANEL_H / 4..top + 3 * PANEL_H / 4 {
        for x in 0..*w {
            let i = 3 * (y * w + x) as usize;
            *seen.entry([px[i], px[i + 1], px[i + 2]]).or_insert(0) += 1;
        }
    }
    seen
}

fn has(c: &std::collections::HashMap<[u8; 3], usize>, color: RGBColor) -> bool {
    c.get(&[color.0, color.1, color.2]).is_some_and(|n| *n > 20)
}

#[test]
fn every_plot_is_drawn_in_the_listed_order_at_its_size() {
    let dir = scratch("all");
    let data = every_plots_data();
    let sizes: Vec<(u32, u32)> = plan(&data, &setup()).iter().map(|p| p.size).collect();
    let files = draw(every_plots_data(), &dir, &setup()).unwrap();
    let names: Vec<String> = files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(names, FILE_NAMES);
    for (f, size) in files.iter().zip(sizes) {
        let (w, h, px) = decode(f);
        assert_eq!((w, h), size, "{}", f.display());
        assert!(w == WIDTH && h >= SINGLE_H, "{}: {w} x {h}", f.display());
        assert!(px.chunks(3).any(|p| p != [255, 255, 255]), "{} is blank", f.display());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_tracking_plot_has_a_panel_per_axis_in_its_colour_then_the_error_panel() {
    let dir = scratch("tracking");
    draw(every_plots_data(), &dir, &setup()).unwrap();
    let png = decode(&dir.join("position.png"));
    assert_eq!(png.1, stacked_size(4, &[]).1, "x, y, z and the error: four panels");
    for k in 0..3 {
        let c = panel_colours(&png, k);
        assert!(c.len() > 8, "panel {k} is flat: {} colours", c.len());
        for (j, color) in COLORS[..3].iter().enumerate() {
            assert_eq!(has(&c, *color), j == k as usize, "panel {k}, colour of axis {j}");
        }
    }
    let error = panel_colours(&png, 3);
    assert!(COLORS[..3].iter().all(|c| has(&error, *c)), "the error panel draws every axis");
    // A single-axis plant: its axis and the error, no position plot.
    let single = RunSetup { position_axes: vec![], euler_axes: vec![1], ..setup() };
    let files = draw(every_plots_data(), &dir, &single).unwrap();
    assert!(!files.iter().any(|f| f.ends_with("position.png")), "{files:?}");
    let png = decode(&dir.join("attitude.png"));
    assert_eq!(png.1, stacked_size(2, &[]).1);
    let pitch = panel_colours(&png, 0);
    assert!(has(&pitch, COLORS[1]) && !has(&pitch, COLORS[0]) && !has(&pitch, COLORS[2]));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn events_are_numbered_on_the_plots_and_told_in_their_key() {
    let mut d = every_plots_data();
    let event = |at_ns: u64, kind: u32, text: &str| {
        RunEvent::new(Header { seq: 0, sim_time_ns: at_ns, mono_time_ns: 0 }, Role::Plant, kind, 1, text)
    };
    d.run_event(&event(400_000_000, event_kind::SCENARIO_EVENT, "0.400 s: controller: attitude.law set"));
    d.run_event(&event(600_000_000, event_kind::FAILSAFE, "failsafe engaged: hover"));
    d.run_event(&event(700_000_000, event_kind::STARTED, "not a mark"));
    let key = key_lines(&d.marks, &[]);
    assert_eq!(key, ["E1  at 0.400 s: controller: attitude.law set", "E2  at 0.600 s: failsafe engaged: hover"]);
    let dir = scratch("events");
    draw(d, &dir, &setup()).unwrap();
    assert_eq!(decode(&dir.join("position.png")).1, stacked_size(4, &key).1, "the key is under the panels");
    std::fs::remove_dir_all(&dir).unwrap();
    let many: Vec<Mark> = (0..12).map(|i| Mark { at_s: i as f64, text: format!("gust {i}") }).collect();
    let key = key_lines(&many, &[]);
    assert_eq!(key.len(), MAX_KEY_EVENTS + 1);
    assert!(key[MAX_KEY_EVENTS].starts_with("and 4 more events"), "{key:?}");
}

#[test]
fn a_long_key_line_wraps_at_spaces_and_keeps_every_word() {
    let text = "E2  at 7.000 s: controller: attitude.law = { pid = { pitch = { kp = -2.0 } } } (blend 0.3 s)";
    let lines = wrapped(text, 30);
    assert!(lines.len() > 2 && lines.iter().all(|l| l.chars().count() <= 30), "{lines:?}");
    assert!(lines[1..].iter().all(|l| l.starts_with("      ")), "{lines:?}");
    let words: Vec<&str> = lines.iter().flat_map(|l| l.split_whitespace()).collect();
    assert_eq!(words, text.split_whitespace().collect::<Vec<_>>());
    assert_eq!(wrapped("short", 30), ["short"]);
}

#[test]
fn a_flat_signal_gets_a_range_of_its_unit_whose_ticks_differ() {
    let (lo, hi) = y_range(10.0, 10.0, 0.1);
    assert!((lo - 9.95).abs() < 1e-12 && (hi - 10.05).abs() < 1e-12, "{lo} {hi}");
    for (span, min) in [(0.1, 0.1), (1e-9, 0.02), (7000.0, 100.0), (0.5, 0.1)] {
        let (lo, hi) = y_range(0.0, span, min);
        let d = decimals(hi - lo);
        let ticks: Vec<String> = (0..=10).map(|k| format!("{:.d$}", lo + (hi - lo) * k as f64 / 10.0)).collect();
        let distinct: std::collections::BTreeSet<&String> = ticks.iter().collect();
        assert_eq!(distinct.len(), ticks.len(), "span {span}: {ticks:?}");
    }
    assert_eq!((tick(-0.001, 1), tick(-0.25, 1), tick(3.0, 0)), ("0.0".into(), "-0.2".into(), "3".into()));
    // A signal that moves keeps its own range, padded.
    assert_eq!(y_range(0.0, 1.0, 0.1), (-0.06, 1.06));
}

#[test]
fn a_reference_is_held_between_its_samples_and_the_error_uses_the_held_value() {
    let r = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.5), (3.0, 0.5)];
    assert_eq!(held(&r), [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (2.0, 0.5), (3.0, 0.5)]);
    assert!(held(&r).capacity() <= r.len() + 2, "a point per change and the run's end, not twice the series");
    let measured = [(-0.5, 9.0), (0.5, 0.1), (2.5, 0.4)];
    let e = error(&r, &measured, false);
    assert_eq!(e.len(), 2, "no error before the first reference: {e:?}");
    assert!((e[0].1 + 0.1).abs() < 1e-12 && (e[1].1 - 0.1).abs() < 1e-12, "{e:?}");
    let wrapped = error(&[(0.0, 3.1)], &[(0.0, -3.1)], true);
    assert!((wrapped[0].1 - (6.2 - std::f64::consts::TAU)).abs() < 1e-12, "{wrapped:?}");
}

#[test]
fn the_phase_portrait_breaks_at_a_jump_only() {
    let smooth: Vec<(f64, f64)> = (0..100).map(|k| ((k as f64 * 0.1).cos(), (k as f64 * 0.1).sin())).collect();
    assert!(broken_at_jumps(&smooth).iter().all(|p| p.0.is_finite()));
    let mut stepped = smooth.clone();
    stepped.extend(smooth.iter().map(|(e, v)| (e + 5.0, *v)));
    let broken = broken_at_jumps(&stepped);
    assert_eq!(broken.iter().filter(|p| p.0.is_nan()).count(), 1);
    assert_eq!(pieces(&broken).count(), 2);
}

#[test]
/// A realtime recorder stalled for minutes: its loop's first two samples were 0 ns apart (a
/// catch-up), which read as a 1 GHz rate with five million harmonics to mark.
fn the_spectrum_rate_is_the_loops_median_spacing_and_survives_a_catch_up() {
    let mut d =
        PlotData { attitude_times: vec![0u64, 0, 1_000_000, 2_000_000, 2_000_000, 3_000_000], ..Default::default() };
    d.attitude_times.extend((4..70).map(|k| k * 1_000_000 + (k % 3) * 1000));
    d.attitude_times.truncate(RATE_SAMPLES);
    let rate = spectrum_rate(&d, &setup());
    assert!((rate - 1000.0).abs() < 5.0, "{rate}");
    assert!(loop_harmonics(&setup(), 1e9).len() <= 50);
}

#[test]
fn the_spectrum_marks_the_position_loop_and_finds_the_peak_off_its_harmonics() {
    assert_eq!(loop_harmonics(&setup(), 1000.0), [100.0, 200.0, 300.0, 400.0, 500.0]);
    assert!(loop_harmonics(&RunSetup { position_hz: None, ..setup() }, 1000.0).is_empty());
    // The 100 Hz loop's harmonics strong, a 437 Hz tone weaker: the tone is the peak found.
    let x: Vec<f64> = (0..4096)
        .map(|k| {
            let t = k as f64 / 1000.0;
            let tone = |f: f64, a: f64| a * (std::f64::consts::TAU * f * t).sin();
            tone(100.0, 5.0) + tone(200.0, 3.0) + tone(437.0, 0.5)
        })
        .collect();
    let s = spectrum(&x, 1000.0);
    let (f, _) = peak_off_harmonics(&s, &[100.0, 200.0, 300.0, 400.0, 500.0], 1000.0).unwrap();
    assert!((f - 437.0).abs() < 1.0, "{f} Hz");
}

#[test]
fn titles_name_the_scenario_and_every_law_flown() {
    let text = include_str!("../../../scenarios/events-law-switch.toml");
    let s = rig_contract::scenario::Scenario::from_toml(text, "events-law-switch.toml").unwrap();
    let setup = RunSetup::of(&s);
    assert_eq!(setup.laws, "ch7 / csmc, then pid / csmc from 7 s");
    assert_eq!(setup.title("Position"), "Position | events-law-switch, ch7 / csmc, then pid / csmc from 7 s");
    assert_eq!((setup.attitude_hz, setup.position_hz, setup.rotor_max_rpm), (Some(1000.0), Some(100.0), Some(7000.0)));
}

#[test]
fn estimates_pair_with_their_states_in_either_order() {
    let state = |seq: u64, x: f64| PlantState {
        header: Header { seq, sim_time_ns: seq * 1_000_000, mono_time_ns: 0 },
        position_m: [x, 0.0, 0.0],
        ..Default::default()
    };
    let mut d = PlotData::default();
    d.state(&state(0, 1.0));
    d.estimate(&state(0, 1.001));
    d.estimate(&state(1, 2.002));
    d.state(&state(1, 2.0));
    let p = &d.estimation_position[0].points;
    assert_eq!(p.len(), 4, "two samples, each its own bucket: {p:?}");
    assert!((p[0].1 - 1.0).abs() < 1e-9 && (p[2].1 - 2.0).abs() < 1e-9, "{p:?}");
}

#[test]
fn a_long_series_spectrum_averages_fixed_segments_and_finds_the_same_tone() {
    // An hour's tail (2^16 samples) and a minute's (60,000): the same bins, the same peak.
    let tone =
        |k: usize| (std::f64::consts::TAU * 289.0 * k as f64 / 1000.0).sin() + 0.3 * ((k * 7919 % 101) as f64 / 101.0);
    let long: Vec<f64> = (0..SPECTRUM_SAMPLES).map(tone).collect();
    let minute: Vec<f64> = (0..60_000).map(tone).collect();
    let (a, b) = (spectrum(&long, 1000.0), spectrum(&minute, 1000.0));
    assert_eq!(a.len(), SEGMENT / 2 - 1);
    assert_eq!(a.len(), b.len());
    let top = |s: &[(f64, f64)]| s.iter().copied().max_by(|x, y| x.1.total_cmp(&y.1)).unwrap().0;
    assert!((top(&a) - 289.0).abs() < 0.1 && (top(&b) - 289.0).abs() < 0.1, "{} Hz, {} Hz", top(&a), top(&b));
    // Shorter than a segment: one segment of the largest power of two it holds.
    assert_eq!(spectrum(&minute[..10_000], 1000.0).len(), 8192 / 2 - 1);
}
