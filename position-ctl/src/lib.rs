//! The position loop's logic: x, y, altitude and yaw, and the reference trajectories.
//!
//! [`PositionController::update`] turns the state and a reference sample into an attitude
//! setpoint (the contract between the loops, [`AttitudeSetpoint`]) and the internals of each
//! axis. It owns the reference: it differentiates its attitude reference by backward difference
//! at its own rate (zero on its first sample, so there is no derivative kick at start).
//!
//! ```
//! use rig_contract::{scenario::Scenario, PlantState};
//! let s = Scenario::from_toml(include_str!("../../scenarios/default.toml"), "default").unwrap();
//! let mut ctl = position_ctl::PositionController::new(&s).unwrap();
//! let r = position_ctl::reference::RefSample { position_m: [0.5, 0.0, 10.0], ..Default::default() };
//! let state = PlantState { position_m: [0.0, 0.0, 10.0], ..Default::default() };
//! let out = ctl.update(&state, &r, 0.01);
//! assert!(out.setpoint.euler_ref_rad[1] > 0.0); // pitch forward toward +x
//! ```

pub mod law;
pub mod plugin;
pub mod reference;

use law::{AxisModel, OuterLaw};
use reference::RefSample;
use rig_contract::msg::{AttitudeSetpoint, AxisInternals, PlantState, setpoint_flags};
use rig_contract::scenario::{AxesOrOne, PositionLawConfig, Scenario};

/// One sample's result (headers are the caller's).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PositionOutput {
    pub setpoint: AttitudeSetpoint,
    /// `[x, y, z]`.
    pub internals: [AxisInternals; 3],
}

/// The outer loop.
pub struct PositionController {
    /// x, y, z (the thesis's laws); `None` with a plugin law.
    laws: Option<[OuterLaw; 3]>,
    /// A whole outer loop from another crate (`[position.law.plugin]`).
    plugin: Option<Box<dyn plugin::PositionLaw>>,
    models: [AxisModel; 3],
    gravity_m_s2: f64,
    mass_kg: f64,
    tilt_limit_rad: Option<f64>,
    prev_ref: Option<[f64; 3]>,
}

impl std::fmt::Debug for PositionController {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PositionController").field("laws", &self.laws).field("plugin", &self.plugin.is_some()).finish()
    }
}

impl PositionController {
    /// The outer loop of a validated scenario whose plugin (if any) passed [`plugin::check`];
    /// `None` when the scenario has no position loop.
    pub fn new(s: &Scenario) -> Option<Self> {
        // Every entry point checks plugins when it loads a scenario: this cannot fail there.
        Self::try_new(s).unwrap_or_else(|e| panic!("{e}"))
    }

    /// As [`PositionController::new`]; fails only for a plugin law that is not registered or
    /// refuses its parameters.
    pub fn try_new(s: &Scenario) -> Result<Option<Self>, String> {
        let Some(p) = s.position.as_ref().filter(|_| s.reference.is_position()) else { return Ok(None) };
        let n = s.nominal_or_thesis();
        let thrust = n.mass_kg * n.gravity_m_s2;
        let models =
            std::array::from_fn(|i| AxisModel { mass_kg: n.mass_kg, thrust_n: thrust, drag_n_s_m: n.drag_n_s_m[i] });
        let plugin = plugin::build(s)?;
        let laws = match &plugin {
            Some(_) => None,
            None => (|| Some([horizontal(&p.law, 0)?, horizontal(&p.law, 1)?, single(p.altitude.as_ref()?)?]))(),
        };
        if plugin.is_none() && laws.is_none() {
            return Ok(None);
        }
        Ok(Some(Self {
            laws,
            plugin,
            models,
            gravity_m_s2: n.gravity_m_s2,
            mass_kg: n.mass_kg,
            tilt_limit_rad: p.tilt_limit_deg.map(f64::to_radians),
            prev_ref: None,
        }))
    }

    /// One sample on `state` against the reference sample `r`, `dt_s` the loop's period.
    pub fn update(&mut self, state: &PlantState, r: &RefSample, dt_s: f64) -> PositionOutput {
        let mut out = PositionOutput::default();
        let mut w = [0.0; 3];
        let (mut roll, mut pitch, thrust) = if let Some(p) = &mut self.plugin {
            let o = p.update(state, r, dt_s);
            out.internals = o.internals;
            (o.roll_ref_rad, o.pitch_ref_rad, o.thrust_vertical_n)
        } else {
            let laws = self.laws.as_mut().expect("thesis laws without a plugin");
            for i in 0..3 {
                let e = r.position_m[i] - state.position_m[i];
                let e_dot = r.velocity_m_s[i] - state.velocity_m_s[i];
                let step = laws[i].update(e, e_dot, state.velocity_m_s[i], &self.models[i], dt_s);
                w[i] = step.w;
                out.internals[i] =
                    AxisInternals { e: step.e, e_dot: step.e_dot, s: step.s, u: step.w, u_applied: step.w };
            }
            // The outer outputs are earth-frame tilts; the attitude references are body-frame.
            let (sp, cp) = state.euler_rad[2].sin_cos();
            (w[0] * sp - w[1] * cp, w[0] * cp + w[1] * sp, self.mass_kg * self.gravity_m_s2 * (1.0 + w[2]))
        };
        if let Some(limit) = self.tilt_limit_rad {
            let tilt = roll.hypot(pitch);
            let limited = tilt > limit;
            if limited {
                let k = limit / tilt;
                roll *= k;
                pitch *= k;
                out.setpoint.flags |= setpoint_flags::TILT_LIMITED;
            }
            if let Some(p) = &mut self.plugin {
                p.tilt_limited(limited);
            } else if let Some(laws) = &mut self.laws {
                let k = if limited { limit / tilt } else { 1.0 };
                for i in 0..2 {
                    out.internals[i].u_applied = w[i] * k;
                    let dir = if limited { (w[i] - out.internals[i].u_applied).signum() as i8 } else { 0 };
                    laws[i].set_saturation(dir);
                }
            }
        }
        let euler_ref = [roll, pitch, r.euler_rad[2]];
        let rate = match self.prev_ref {
            Some(prev) => std::array::from_fn(|i| (euler_ref[i] - prev[i]) / dt_s),
            None => [0.0; 3],
        };
        self.prev_ref = Some(euler_ref);
        out.setpoint.euler_ref_rad = euler_ref;
        out.setpoint.euler_rate_ref_rad_s = rate;
        out.setpoint.thrust_vertical_n = thrust;
        out
    }

    /// Clears every law's state.
    pub fn reset(&mut self) {
        for l in self.laws.iter_mut().flatten() {
            l.reset();
        }
        if let Some(p) = &mut self.plugin {
            p.reset();
        }
        self.prev_ref = None;
    }
}

fn horizontal(cfg: &PositionLawConfig, axis: usize) -> Option<OuterLaw> {
    fn pick<G>(g: &AxesOrOne<G>, axis: usize) -> Option<&G> {
        match g {
            AxesOrOne::Xy(xy) => Some(if axis == 0 { &xy.x } else { &xy.y }),
            AxesOrOne::One(_) => None,
        }
    }
    Some(match cfg {
        PositionLawConfig::Pid(g) => OuterLaw::pid(pick(g, axis)?),
        PositionLawConfig::CsmcSwitching(g) => OuterLaw::csmc_switching(pick(g, axis)?),
        PositionLawConfig::Csmc(g) => OuterLaw::csmc(pick(g, axis)?),
        PositionLawConfig::Agile(g) => OuterLaw::agile(pick(g, axis)?),
        PositionLawConfig::CsmcIntegral(g) => OuterLaw::csmc_integral(pick(g, axis)?),
        PositionLawConfig::Plugin(_) => return None,
    })
}

fn single(cfg: &PositionLawConfig) -> Option<OuterLaw> {
    fn one<G>(g: &AxesOrOne<G>) -> Option<&G> {
        match g {
            AxesOrOne::One(g) => Some(g),
            AxesOrOne::Xy(_) => None,
        }
    }
    Some(match cfg {
        PositionLawConfig::Pid(g) => OuterLaw::pid(one(g)?),
        PositionLawConfig::CsmcSwitching(g) => OuterLaw::csmc_switching(one(g)?),
        PositionLawConfig::Csmc(g) => OuterLaw::csmc(one(g)?),
        PositionLawConfig::Agile(g) => OuterLaw::agile(one(g)?),
        PositionLawConfig::CsmcIntegral(g) => OuterLaw::csmc_integral(one(g)?),
        PositionLawConfig::Plugin(_) => return None,
    })
}
