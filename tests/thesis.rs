//! Tests that hold the thesis to account. Each names its signal, window and threshold; the
//! predictions are those of `shared/thesis-notes.md` (eq numbers in each test).

use crate::common::*;
use rig_contract::scenario::{AttitudeLawConfig, PlantConfig, PositionLawConfig, Scenario};

/// Pitch error `e = theta - theta_ref` (rad) of the attitude internals, mean over the last `w` s.
fn pitch_error_tail(rec: &Recording, w: f64) -> f64 {
    tail_mean(&rec.attitude, |m| m.header.sim_time_ns, w, |m| m.pitch.e)
}

fn single_axis(s: &Scenario) -> (f64, f64) {
    match &s.plant {
        PlantConfig::SingleAxis(p) => (p.inertia_kg_m2, p.arm_m),
        _ => panic!("{} is not a single-axis scenario", s.name),
    }
}

#[test]
fn eq_5_16_boundary_layer_offset() {
    // Eqs 5.15-5.16: the saturation law leaves s_ss = d J eps / (l k1), e_ss = s_ss / a.
    // Signal: pitch e; window: last 2 s of 10 s; threshold: 1e-4 relative. Constant d = 1.5.
    for (name, eps, expected) in [("ch5-sat-eps-0.1", 0.1, 0.015), ("ch5-sat-eps-0.0125", 0.0125, 0.001875)] {
        let s = preset(name);
        let (j, l) = single_axis(&s);
        let AttitudeLawConfig::SatRobust(g) = &s.attitude.law else { panic!("{name}: sat_robust expected") };
        let g = g.pitch.as_ref().unwrap();
        assert_eq!(g.eps, eps);
        let d = s.disturbance.inner.pitch.bias;
        let predicted = d * j * eps / (l * g.k1) / g.a;
        assert!((predicted - expected).abs() < 1e-12, "{name}: the notes' numbers");
        let (rec, summary, _) = fly(&s);
        assert!(summary.divergence.is_none(), "{name}: {:?}", summary.divergence);
        let e = pitch_error_tail(&rec, 2.0);
        assert!(((e - expected) / expected).abs() < 1e-4, "{name}: e_ss = {e}, expected {expected}");
    }
}

#[test]
fn eq_4_47_robust_sign_law_boundary() {
    // Eq 4.47: in the worst corner (l = 0.2, J = 0.08, d = 1.5) k1 = 0.5 cannot hold the angle
    // (l k1 / J = 1.25 < d), k1 = 0.7 and 1.0 can. Signal: pitch e; window: last 2 s;
    // threshold: converged runs stay within 0.01 rad, the failing one diverges (|e| > 1.5 rad).
    for (name, converges) in [("ch4-sign-k1-0.5", false), ("ch4-sign-k1-0.7", true), ("ch4-sign-k1-1.0", true)] {
        let s = preset(name);
        let (rec, summary, _) = fly(&s);
        if converges {
            assert!(summary.divergence.is_none(), "{name}: {:?}", summary.divergence);
            let worst = tail_max_abs(&rec.attitude, |m| m.header.sim_time_ns, 2.0, |m| m.pitch.e);
            assert!(worst < 0.01, "{name}: |e| reaches {worst} rad in the last 2 s");
        } else {
            let d = summary.divergence.as_ref().unwrap_or_else(|| panic!("{name} should diverge"));
            assert!(d.reason.contains("pitch error"), "{name}: {}", d.reason);
        }
    }
}

/// RMS of the first difference of the commanded `u` over the last `w` s: the chattering measure.
fn command_chatter(rec: &Recording, w: f64) -> f64 {
    let end = rec.attitude.last().unwrap().header.sim_time_ns;
    let from = end - (w * 1e9) as u64;
    let u: Vec<f64> = rec.attitude.iter().filter(|m| m.header.sim_time_ns >= from).map(|m| m.pitch.u).collect();
    (u.windows(2).map(|p| (p[1] - p[0]).powi(2)).sum::<f64>() / (u.len() - 1) as f64).sqrt()
}

#[test]
fn chattering_ranking_sign_mixed_saturation() {
    // End of ch. 5: the sign law chatters most, the mixed law less, the saturation law not at all;
    // sign and mixed reach s = 0, saturation stops at s_ss. Signal: RMS of the first difference of
    // the pitch command u (N per sample); window: last 5 s of 10 s, worst corner, constant d.
    let sign = fly(&preset("ch5-sign")).0;
    let mixed = fly(&preset("ch5-mixed-eq5.19")).0;
    let sat = fly(&preset("ch5-sat-eps-0.1")).0;
    let (c_sign, c_mixed, c_sat) =
        (command_chatter(&sign, 5.0), command_chatter(&mixed, 5.0), command_chatter(&sat, 5.0));
    assert!(c_sign > c_mixed && c_mixed > c_sat, "sign {c_sign}, mixed {c_mixed}, saturation {c_sat}");
    assert!(c_sat < 1e-6, "the boundary layer does not chatter: {c_sat}");
    assert!(c_mixed > 1e-3, "the mixed law still switches: {c_mixed}");
    // Surfaces: mixed reaches s = 0 (|s| tiny), saturation holds s_ss = d J eps / (l k1) = 0.03.
    let s_mixed = tail_mean(&mixed.attitude, |m| m.header.sim_time_ns, 2.0, |m| m.pitch.s.abs());
    let s_sat = tail_mean(&sat.attitude, |m| m.header.sim_time_ns, 2.0, |m| m.pitch.s);
    assert!(s_mixed < 2e-3, "mixed |s| = {s_mixed}");
    assert!((s_sat - 0.03).abs() < 1e-6, "saturation s_ss = {s_sat}");
}

#[test]
fn ch7_csmc_holds_every_case_where_the_table_7_3_pid_does_not() {
    // Ch. 7: the CSMC pair stays bounded and near its reference under every uncertainty case of
    // the notes; the Table 7.3 PID flies the nominal vehicle but loses the worst corner.
    // Signal: |x_ref - x| over the last 5 s of 20 s. Thresholds: CSMC < 0.1 m in every case (its
    // closed-form offsets are at most 0.081 m); PID < 0.01 m nominal, > 0.2 m in the worst corner.
    //
    // The notes say this PID "diverges" in the worst corner. With the derivative on the error
    // (their own reading) the linearised cascade is stable there (slowest pole -0.105 rad/s,
    // docs/decisions/0002), and the nonlinear run stays bounded but swings +-0.33 m 20 s after
    // the step: it fails the tracking the CSMC pair holds, without diverging.
    for name in ["ch7-csmc-nominal", "ch7-csmc-nominal-disturbance", "ch7-csmc-worst", "ch7-csmc-light"] {
        let (rec, summary, _) = fly(&preset(name));
        assert!(summary.divergence.is_none(), "{name}: {:?}", summary.divergence);
        let worst = tail_max_abs(&rec.position, |m| m.header.sim_time_ns, 5.0, |m| m.x.e);
        assert!(worst < 0.1, "{name}: |x error| reaches {worst} m");
    }
    let (rec, summary, _) = fly(&preset("pid-table-7.3-nominal"));
    assert!(summary.divergence.is_none(), "Table 7.3 PID flies the nominal vehicle: {:?}", summary.divergence);
    let nominal = tail_max_abs(&rec.position, |m| m.header.sim_time_ns, 5.0, |m| m.x.e);
    assert!(nominal < 0.01, "nominal PID |x error| {nominal}");
    let (rec, _, _) = fly(&preset("pid-table-7.3-worst"));
    let worst = tail_max_abs(&rec.position, |m| m.header.sim_time_ns, 5.0, |m| m.x.e);
    assert!(worst > 0.2, "worst-corner PID |x error| only {worst} m");
}

#[test]
fn pid_derivative_on_the_measurement_destabilises_the_cascade() {
    // Notes, PID: "with derivative on the measurement the Table 7.3 cascade is unstable even
    // linearised" (nominal: a pole at +0.23 rad/s). Signal: divergence verdict within 60 s.
    let mut s = preset("pid-table-7.3-nominal");
    s.duration_s = 60.0;
    let set =
        |g: &mut rig_contract::scenario::PidGains| g.derivative_on = rig_contract::scenario::DerivativeOn::Measurement;
    if let AttitudeLawConfig::Pid(g) = &mut s.attitude.law {
        [&mut g.roll, &mut g.pitch, &mut g.yaw].into_iter().flatten().for_each(set);
    }
    let (_, on_error, _) = fly(&preset("pid-table-7.3-nominal"));
    assert!(on_error.divergence.is_none());
    let (_, summary, _) = fly(&s);
    assert!(summary.divergence.is_some(), "derivative on the measurement should diverge");
}

#[test]
fn closed_form_steady_offsets() {
    // Notes, outer loop: with constant disturbances the CSMC pair settles at
    // x_ref - x = -(atan(d1/g) + d2 Jy eps / (l k1 a1)) / (k3 a2), and the altitude law read as
    // x's sags by z - z_ref = -(m/m0 - 1) / (k3 a2). Signal: x and z of the plant state; window:
    // last 1 s of 20 s; threshold 1e-6 m.
    for name in ["ch7-csmc-nominal-disturbance", "ch7-csmc-worst", "ch7-csmc-light"] {
        let s = preset(name);
        let PlantConfig::Quadrotor(p) = &s.plant else { panic!() };
        let AttitudeLawConfig::Ch7(inner) = &s.attitude.law else { panic!() };
        let pos = s.position.as_ref().unwrap();
        let PositionLawConfig::Csmc(rig_contract::scenario::AxesOrOne::Xy(outer)) = &pos.law else { panic!() };
        let (pitch, x) = (inner.pitch.as_ref().unwrap(), &outer.x);
        let (d1, d2, g) = (s.disturbance.outer.x.bias, s.disturbance.inner.pitch.bias, p.gravity_m_s2);
        let predicted_x =
            -((d1 / g).atan() + d2 * p.inertia_kg_m2[1] * pitch.eps / (p.arm_m * pitch.k1 * pitch.a)) / (x.k3 * x.a2);
        let m0 = s.nominal.as_ref().unwrap().mass_kg;
        let predicted_sag = -(p.mass_kg / m0 - 1.0) / (x.k3 * x.a2);
        let (rec, summary, _) = fly(&s);
        assert!(summary.divergence.is_none(), "{name}");
        let x_ref = s.reference_end_position()[0];
        let z_ref = s.reference_end_position()[2];
        let ex = tail_mean(&rec.states, |m| m.header.sim_time_ns, 1.0, |m| x_ref - m.position_m[0]);
        let ez = tail_mean(&rec.states, |m| m.header.sim_time_ns, 1.0, |m| m.position_m[2] - z_ref);
        assert!((ex - predicted_x).abs() < 1e-6, "{name}: x_ref - x = {ex}, closed form {predicted_x}");
        assert!((ez - predicted_sag).abs() < 1e-6, "{name}: z - z_ref = {ez}, closed form {predicted_sag}");
    }
}

/// The end point of a step reference.
trait EndPosition {
    fn reference_end_position(&self) -> [f64; 3];
}

impl EndPosition for Scenario {
    fn reference_end_position(&self) -> [f64; 3] {
        match &self.reference {
            rig_contract::scenario::ReferenceConfig::Step { to_m, .. } => *to_m,
            other => panic!("not a step: {other:?}"),
        }
    }
}

#[test]
fn every_shipped_scenario_loads_and_flies() {
    // Every preset is valid and runs to its end or to a divergence it reports, never a panic.
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let mut s = Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
            s.duration_s = s.duration_s.min(2.0);
            let (rec, summary, _) = fly(&s);
            assert!(!rec.states.is_empty(), "{}", path.display());
            assert!(serde_json::to_string(&summary).is_ok());
            n += 1;
        }
    }
    assert!(n >= 20, "only {n} scenarios shipped");
}
