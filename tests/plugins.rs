//! The plug-in law interfaces, exercised in-process (the attitude side also flies through its own
//! rig binary in examples/super-twisting).

use position_ctl::plugin::{self, LawContext, PositionLaw, PositionLawOutput};
use position_ctl::reference::RefSample;
use rig_contract::msg::{AxisInternals, PlantState};
use rig_contract::scenario::Scenario;

use crate::common::*;

/// A PD outer loop with gravity compensation (not the thesis's): desired acceleration
/// `a = kp (r - x) + kd (v_r - v)`, tilt `pitch = a_x / g`, `roll = -a_y / g`, thrust `m0 (g + a_z)`.
struct Pd {
    kp: f64,
    kd: f64,
    mass_kg: f64,
    g: f64,
}

impl PositionLaw for Pd {
    fn update(&mut self, x: &PlantState, r: &RefSample, _dt_s: f64) -> PositionLawOutput {
        let mut out = PositionLawOutput::default();
        let mut a = [0.0; 3];
        for i in 0..3 {
            let e = r.position_m[i] - x.position_m[i];
            let e_dot = r.velocity_m_s[i] - x.velocity_m_s[i];
            a[i] = self.kp * e + self.kd * e_dot;
            out.internals[i] = AxisInternals { e, e_dot, s: e, u: a[i], u_applied: a[i] };
        }
        out.pitch_ref_rad = (a[0] / self.g).clamp(-0.5, 0.5);
        out.roll_ref_rad = (-a[1] / self.g).clamp(-0.5, 0.5);
        out.thrust_vertical_n = self.mass_kg * (self.g + a[2]);
        out
    }
}

fn build(ctx: &LawContext) -> Result<Box<dyn PositionLaw>, String> {
    Ok(Box::new(Pd {
        kp: ctx.param("kp")?,
        kd: ctx.param("kd")?,
        mass_kg: ctx.nominal.mass_kg,
        g: ctx.nominal.gravity_m_s2,
    }))
}

fn with_pd(params: &str) -> Result<Scenario, String> {
    let src = std::fs::read_to_string(scenario_path("ch7-csmc-nominal")).unwrap();
    let i = src.find("[position.law.csmc]").unwrap();
    let j = src.find("[reference.step]").unwrap();
    let src = format!("{}[position.law.plugin]\nname = \"test_pd\"\nparams = {params}\n\n{}", &src[..i], &src[j..]);
    Scenario::from_toml(&src, "pd.toml").map_err(|e| e.to_string())
}

#[test]
fn a_plugin_position_law_flies_all_three_axes() {
    plugin::register("test_pd", build);
    let s = with_pd("{ kp = 1.0, kd = 1.6 }").unwrap();
    position_ctl::plugin::check(&s).unwrap();
    let (rec, summary, _) = fly(&s);
    assert!(summary.divergence.is_none(), "{:?}", summary.divergence);
    assert_eq!(summary.position_law.as_deref(), Some("test_pd"));
    assert_eq!(summary.altitude_law, None);
    // The PD law has no integral: in the nominal-disturbance-free case it reaches the step.
    let x = rec.states.last().unwrap().position_m[0];
    assert!((x - 0.5).abs() < 0.05, "x ends at {x}");
    // A missing parameter is named.
    let e = position_ctl::plugin::check(&with_pd("{ kp = 1.0 }").unwrap()).unwrap_err();
    assert!(e.contains("position.law.plugin (test_pd): params.kd: required"), "{e}");
}

#[test]
fn a_plugin_position_law_forbids_an_altitude_law_and_an_unknown_name_is_named() {
    let src = std::fs::read_to_string(scenario_path("ch7-csmc-nominal")).unwrap();
    let i = src.find("[position.law.csmc]").unwrap();
    let j = src.find("[position.altitude").unwrap();
    let src = format!("{}[position.law.plugin]\nname = \"nobody\"\n\n{}", &src[..i], &src[j..]);
    let e = Scenario::from_toml(&src, "x.toml").unwrap_err().to_string();
    assert!(e.contains("position.altitude") && e.contains("flies altitude too"), "{e}");
    let s = with_pd("{}").unwrap().to_toml().replace("test_pd", "nobody");
    let s = Scenario::from_toml(&s, "y.toml").unwrap();
    let e = position_ctl::plugin::check(&s).unwrap_err();
    assert!(e.contains("no law is registered as `nobody`"), "{e}");
    // And a thesis law without an altitude law is refused.
    let src = std::fs::read_to_string(scenario_path("ch7-csmc-nominal")).unwrap();
    let k = src.find("[position.altitude").unwrap();
    let l = src[k..].find("\n\n").map_or(src.len(), |n| k + n);
    let e = Scenario::from_toml(&format!("{}{}", &src[..k], &src[l..]), "z.toml").unwrap_err().to_string();
    assert!(e.contains("position.altitude") && e.contains("required"), "{e}");
}
