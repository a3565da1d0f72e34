//! `[[events]]`: rotor efficiency and failure, 1-cosine gusts, turbulence, on the timeline of every mode.

use std::process::Command;

use rig_contract::msg::*;
use rig_contract::scenario::Scenario;
use rig_contract::topic;

use crate::common::*;
use crate::rig::ONE_RIG_AT_A_TIME;

fn with(events: &str, duration_s: f64) -> Scenario {
    let src = format!("{}\n{events}", std::fs::read_to_string(scenario_path("default")).unwrap());
    let mut s = Scenario::from_toml(&src, "default + events").unwrap_or_else(|e| panic!("{e}"));
    s.duration_s = duration_s;
    s
}

/// Largest |x - 0.5| over `[from, to)` s.
fn x_excursion(rec: &Recording, from: f64, to: f64) -> f64 {
    rec.states
        .iter()
        .filter(|s| (from..to).contains(&(s.header.sim_time_ns as f64 * 1e-9)))
        .map(|s| (s.position_m[0] - 0.5).abs())
        .fold(0.0, f64::max)
}

#[test]
fn a_gust_moves_the_vehicle_and_it_recovers() {
    let (calm, _, _) = fly(&with("", 10.0));
    let (gust, summary, _) =
        fly(&with("[[events]]\nat_s = 5.0\ngust = { peak_m_s2 = [3.0, 0.0, 0.0], duration_s = 0.5 }\n", 10.0));
    assert!(summary.divergence.is_none());
    // Before the gust the two runs are the same flight.
    assert_eq!(bits(&calm.states[..5000]), bits(&gust.states[..5000]));
    let (pushed, before) = (x_excursion(&gust, 5.0, 7.0), x_excursion(&calm, 5.0, 7.0));
    assert!(pushed > before + 0.05, "the gust moved x by {pushed:.3} m (calm {before:.3} m)");
    // ...and it comes back to where the calm run is.
    let end = |r: &Recording| r.states.last().unwrap().position_m[0];
    assert!((end(&gust) - end(&calm)).abs() < 0.02, "{} vs {}", end(&gust), end(&calm));
}

#[test]
fn a_weak_rotor_makes_the_others_saturate() {
    let (calm_rec, calm, _) = fly(&with("", 8.0));
    let (rec, weak, _) = fly(&with("[[events]]\nat_s = 5.0\nrotor = { index = 1, efficiency = 0.6 }\n", 8.0));
    // After the event the commands sit at a bound far more of the time.
    let after = |r: &Recording| {
        let late: Vec<_> = r.commands.iter().filter(|c| c.header.sim_time_ns >= 5_000_000_000).collect();
        late.iter().filter(|c| c.saturated_mask != 0).count() as f64 / late.len().max(1) as f64
    };
    assert!(after(&rec) > after(&calm_rec) + 0.2, "saturated share after 5 s: {} vs {}", after(&rec), after(&calm_rec));
    assert!(weak.saturation.total_time_s > calm.saturation.total_time_s + 0.5);
}

#[test]
fn a_failed_rotor_saturates_the_others_and_the_vehicle_is_lost() {
    let (rec, summary, _) = fly(&with("[[events]]\nat_s = 5.0\nrotor = { index = 1, efficiency = 0.0 }\n", 8.0));
    let late: Vec<&RotorCommand> = rec.commands.iter().filter(|c| c.header.sim_time_ns >= 5_000_000_000).collect();
    // The loop asks the three healthy rotors for what the failed one no longer gives: they hit bounds.
    let others_at_bound = late.iter().filter(|c| c.saturated_mask & !(1 << 1) != 0).count();
    assert!(others_at_bound as f64 > 0.5 * late.len() as f64, "{others_at_bound} of {} commands", late.len());
    // Without a fourth rotor there is no yaw authority (yaw torque is rotor drag): it is lost.
    let d = summary.divergence.expect("a quadrotor with three rotors cannot hold attitude");
    assert!(d.at_s > 5.0 && d.at_s < 7.0, "{d:?}");
}

#[test]
fn turbulence_is_reproducible_from_the_seed_and_shakes_the_vehicle() {
    let ev = "[[events]]\nat_s = 2.0\nturbulence = { intensity_m_s2 = 0.5, time_constant_s = 0.3 }\n";
    let s = with(ev, 5.0);
    let (a, _, _) = fly(&s);
    let (b, _, _) = fly(&s);
    assert_eq!(bits(&a.states), bits(&b.states));
    let mut other = s.clone();
    other.seed += 1;
    let (c, _, _) = fly(&other);
    assert_ne!(bits(&a.states), bits(&c.states));
    let (calm, _, _) = fly(&with("", 5.0));
    assert_eq!(bits(&a.states[..2000]), bits(&calm.states[..2000]), "nothing before 2 s");
    let rate = |r: &Recording| r.states[2500..].iter().map(|s| s.velocity_m_s[1].abs()).fold(0.0, f64::max);
    assert!(rate(&a) > 2.0 * rate(&calm) + 0.01, "y speed {} vs calm {}", rate(&a), rate(&calm));
}

#[test]
fn events_are_logged_and_lockstep_feels_them_as_sim_does() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let s = with(
        "[rig]\nmode = \"lockstep\"\n[[events]]\nat_s = 1.5\ngust = { peak_m_s2 = [0.0, 2.0, 0.0], duration_s = 0.3 }\n\
         [[events]]\nat_s = 2.0\nrotor = { index = 3, efficiency = 0.8 }\n",
        2.5,
    );
    let dir = std::env::temp_dir().join(format!("rig-it-events-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("scenario.toml");
    std::fs::write(&file, s.to_toml()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["run", file.to_str().unwrap(), "--out", dir.join("run").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let log = std::fs::read(dir.join("run").join("run.mcap")).unwrap();
    let states: Vec<PlantState> = rig_recorder::read_topic(&log, &topic::PLANT_STATE).unwrap();
    let (rec, _, _) = fly(&s);
    let zero = |mut s: PlantState| {
        s.header.mono_time_ns = 0;
        s
    };
    assert_eq!(
        bits(&states.into_iter().map(zero).collect::<Vec<_>>()),
        bits(&rec.states.into_iter().map(zero).collect::<Vec<_>>())
    );
    let events: Vec<RunEvent> = rig_recorder::read_topic(&log, &topic::EVENTS).unwrap();
    let texts: Vec<(u64, String)> = events
        .iter()
        .filter(|e| e.kind == event_kind::SCENARIO_EVENT)
        .map(|e| (e.header.sim_time_ns, e.text().to_string()))
        .collect();
    assert_eq!(texts.len(), 2, "{texts:?}");
    assert_eq!(texts[0].0, 1_500_000_000);
    assert!(
        texts[0].1.contains("1-cosine gust") && texts[1].1.contains("rotor 4 (index 3) at 80 % efficiency"),
        "{texts:?}"
    );
}

#[test]
fn bad_events_name_the_field() {
    let src = std::fs::read_to_string(scenario_path("default")).unwrap();
    for (extra, field) in [
        ("[[events]]\nat_s = 1.0\nrotor = { index = 4, efficiency = 0.5 }\n", "events.0.rotor.index"),
        ("[[events]]\nat_s = 1.0\nrotor = { index = 1, efficiency = 1.5 }\n", "events.0.rotor.efficiency"),
        ("[[events]]\nat_s = 1.0\n", "events.0"),
        (
            "[[events]]\nat_s = 1.0\ngust = { peak_m_s2 = [1.0, 0.0, 0.0], duration_s = 0.0 }\n",
            "events.0.gust.duration_s",
        ),
    ] {
        let e = Scenario::from_toml(&format!("{src}\n{extra}"), "x.toml").unwrap_err().to_string();
        assert!(e.contains(field), "{extra}: {e}");
    }
}
