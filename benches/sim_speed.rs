//! `cargo bench --bench sim_speed`: prints figures, asserts nothing.
//!
//! - the real-time factor of `rig sim` on the default scenario at the default plant step, one
//!   core, without recording (the target: >= 500x);
//! - the cost of one plant RK4 step and of the whole loop per plant step, so the share of the
//!   physics is visible;
//! - what a longer plant step would cost in accuracy (inputs are piecewise constant over 1 ms).

use std::hint::black_box;
use std::time::Instant;

use rig_contract::PlantState;
use rig_contract::msg::RotorCommand;
use rig_contract::scenario::Scenario;
use rig_contract::sink::MessageSink;
use rig_plant::Plant;
use rig_sim::Simulation;

const DEFAULT: &str = include_str!("../scenarios/default.toml");
const SENSORS: &str = include_str!("../scenarios/sensors-mocap.toml");

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// Keeps every published state.
#[derive(Default)]
struct Last(Vec<PlantState>);
impl MessageSink for Last {
    fn plant_state(&mut self, m: &PlantState) {
        self.0.push(*m);
    }
}

fn main() {
    let scenario = Scenario::from_toml(DEFAULT, "default").unwrap();
    // Single-threaded: one core by construction (run under `taskset -c 1` to pin it).

    // Real-time factor, median of 9 runs (after 1 warm-up).
    let sim_s = scenario.duration_s;
    let _ = Simulation::new(&scenario).run(&mut ());
    let walls: Vec<f64> = (0..9)
        .map(|_| {
            let t = Instant::now();
            black_box(Simulation::new(&scenario).run(&mut ()));
            t.elapsed().as_secs_f64()
        })
        .collect();
    let rtf: Vec<f64> = walls.iter().map(|w| sim_s / w).collect();
    let steps = scenario.timing().duration_ns / scenario.timing().step_ns;
    println!(
        "rig sim, default scenario, {} s at {} ns steps: median {:.0}x real time (min {:.0}x, max {:.0}x, 9 runs)",
        sim_s,
        scenario.timing().step_ns,
        median(rtf.clone()),
        rtf.iter().cloned().fold(f64::MAX, f64::min),
        rtf.iter().cloned().fold(0.0, f64::max)
    );
    println!("  whole loop per plant step: {:.0} ns", median(walls.clone()) * 1e9 / steps as f64);

    // The same flight on sensors (IMU 1 kHz, motion capture 100 Hz, the complementary filter),
    // alternating with the truth-fed run so both see the same machine: the ratio is the figure.
    let sensors = Scenario::from_toml(SENSORS, "sensors-mocap").unwrap();
    let (mut plain, mut sensed) = (vec![], vec![]);
    for _ in 0..5 {
        for (s, out) in [(&scenario, &mut plain), (&sensors, &mut sensed)] {
            let t = Instant::now();
            black_box(Simulation::new(s).run(&mut ()));
            out.push(t.elapsed().as_secs_f64());
        }
    }
    let (p, q) = (median(plain), median(sensed));
    println!(
        "  with [sensors] (sensors-mocap): {:.0} ns per plant step, {:.2}x the truth-fed run ({:.0} ns), {:.0}x real time",
        q * 1e9 / steps as f64,
        q / p,
        p * 1e9 / steps as f64,
        sim_s / q
    );

    // One plant step alone (the RK4 of the 6-DOF model with its disturbances).
    let mut plant = Plant::new(&scenario);
    let hover = RotorCommand { rotor_rpm: [6062.0; 4], wrench_demand: [14.7, 0.0, 0.0, 0.0], ..Default::default() };
    plant.apply(&hover, 0).unwrap();
    let n = 2_000_000u64;
    let per_step: Vec<f64> = (0..5)
        .map(|_| {
            let t = Instant::now();
            for k in 0..n {
                plant.step(black_box(k));
            }
            t.elapsed().as_secs_f64() * 1e9 / n as f64
        })
        .collect();
    println!("  plant RK4 step alone: {:.0} ns (median of 5 x {n} steps)", median(per_step));

    // Accuracy of longer steps against the default: largest difference over the whole trajectory
    // (every published state, 1 kHz), same scenario, laws at 1 kHz and 100 Hz.
    let reference = trajectory(&scenario, 100_000);
    let fine = trajectory(&scenario, 10_000);
    let (dp, de) = max_diff(&fine, &reference);
    println!("  step  100 us vs   10 us: position differs by up to {dp:.2e} m, attitude by up to {de:.2e} rad");
    for step_ns in [250_000u64, 500_000, 1_000_000] {
        let (dp, de) = max_diff(&trajectory(&scenario, step_ns), &reference);
        println!(
            "  step {:>4} us vs  100 us: position differs by up to {dp:.2e} m, attitude by up to {de:.2e} rad",
            step_ns / 1000
        );
    }
}

fn max_diff(a: &[PlantState], b: &[PlantState]) -> (f64, f64) {
    assert_eq!(a.len(), b.len());
    let mut dp = 0.0f64;
    let mut de = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        for i in 0..3 {
            dp = dp.max((x.position_m[i] - y.position_m[i]).abs());
            de = de.max((x.euler_rad[i] - y.euler_rad[i]).abs());
        }
    }
    (dp, de)
}

fn trajectory(base: &Scenario, step_ns: u64) -> Vec<PlantState> {
    let mut s = base.clone();
    if let rig_contract::scenario::PlantConfig::Quadrotor(q) = &mut s.plant {
        q.timing.step_ns = step_ns;
    }
    let mut last = Last::default();
    Simulation::new(&s).run(&mut last);
    last.0
}
