//! `[plant]` and `[nominal]`: the simulated vehicle's true parameters, and the model the
//! controllers assume. Values with a thesis default (drag, rotor constants, gravity) may be left
//! out; masses, arms and inertias are required. Their checks sit beside them.

use serde::{Deserialize, Serialize};

use super::validate::Validator;
use crate::time::period_ns;

/// Standard gravity used by default, m/s^2 (the thesis's value).
pub const GRAVITY_M_S2: f64 = 9.81;
/// Rotor speed bound of the thesis, RPM.
pub const ROTOR_MAX_RPM: f64 = 7000.0;
/// Thrust coefficient, N/RPM^2: four rotors at 7000 RPM lift twice the nominal 1 kg (notes).
pub const THRUST_COEFF: f64 = 2.0 * 1.0 * GRAVITY_M_S2 / (4.0 * 7000.0 * 7000.0);
/// Torque coefficient, N m/RPM^2: 0.016 m times the thrust coefficient (notes).
pub const TORQUE_COEFF: f64 = 0.016 * THRUST_COEFF;
/// Drag coefficient per earth axis, N s/m (eq 2.29, Table 7.1).
pub const DRAG: f64 = 0.01;

/// Which plant, and its true parameters.
#[allow(clippy::large_enum_variant)] // read once per run; boxing would only obscure the schema
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum PlantConfig {
    /// The nonlinear 6-DOF quadrotor of the notes (eqs 2.18-2.24, 2.29, 2.30).
    Quadrotor(QuadrotorPlant),
    /// The single-axis design model `q_dot = l u / J + d`, `theta_dot = q` (eqs 4.20-4.21).
    SingleAxis(SingleAxisPlant),
    /// The chapter 4.2 example `x_dot = a1 x + a2 x^2 + u + d` (eq 4.1).
    Example(ExamplePlant),
}

/// Integration step and publication rate, common to every plant kind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantTiming {
    /// Fixed RK4 step, ns (default 100_000 = 0.1 ms).
    #[serde(default = "default_step_ns")]
    pub step_ns: u64,
    /// State publication rate, Hz (default 1000); its period is a whole number of steps. Commands
    /// may take effect at any step.
    #[serde(default = "default_plant_rate")]
    pub rate_hz: u32,
}

impl Default for PlantTiming {
    fn default() -> Self {
        Self { step_ns: default_step_ns(), rate_hz: default_plant_rate() }
    }
}

fn default_step_ns() -> u64 {
    100_000
}
fn default_plant_rate() -> u32 {
    1000
}

/// True parameters of the 6-DOF plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadrotorPlant {
    #[serde(default)]
    pub timing: PlantTiming,
    /// Mass, kg (> 0).
    pub mass_kg: f64,
    /// Moment arm about body x and y, m (> 0).
    pub arm_m: f64,
    /// `[Jx, Jy, Jz]`, kg m^2 (> 0).
    pub inertia_kg_m2: [f64; 3],
    /// Drag per earth axis, N s/m (>= 0; default 0.01).
    #[serde(default = "default_drag")]
    pub drag_n_s_m: [f64; 3],
    /// `KT`, N/RPM^2 (> 0; default [`THRUST_COEFF`]).
    #[serde(default = "default_kt")]
    pub thrust_coeff_n_per_rpm2: f64,
    /// `KQ`, N m/RPM^2 (> 0; default [`TORQUE_COEFF`]).
    #[serde(default = "default_kq")]
    pub torque_coeff_nm_per_rpm2: f64,
    /// Upper rotor speed bound, RPM (> 0; default 7000). The lower bound is 0.
    #[serde(default = "default_rotor_max")]
    pub rotor_max_rpm: f64,
    /// Ground effect of eq 2.30 (default on).
    #[serde(default = "super::yes")]
    pub ground_effect: bool,
    /// First-order motor lag time constant, s (> 0). Absent: no lag, as in the thesis.
    #[serde(default)]
    pub motor_time_constant_s: Option<f64>,
    /// m/s^2 (> 0; default 9.81).
    #[serde(default = "default_gravity")]
    pub gravity_m_s2: f64,
    #[serde(default)]
    pub initial: QuadrotorInitial,
}

/// Initial state of the 6-DOF plant.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadrotorInitial {
    /// m, earth frame, z up (z >= 0).
    #[serde(default)]
    pub position_m: [f64; 3],
    /// Earth frame, z up.
    #[serde(default)]
    pub velocity_m_s: [f64; 3],
    /// ZYX `[roll, pitch, yaw]`, rad.
    #[serde(default)]
    pub euler_rad: [f64; 3],
    /// `[p, q, r]`, rad/s.
    #[serde(default)]
    pub body_rate_rad_s: [f64; 3],
    /// Initial rotor speeds, RPM (only meaningful with a motor lag). Absent: the true hover speed.
    #[serde(default)]
    pub rotor_rpm: Option<[f64; 4]>,
}

/// The single-axis design model (eqs 4.20-4.21).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SingleAxisPlant {
    #[serde(default)]
    pub timing: PlantTiming,
    /// Which attitude axis the model stands for (default pitch, as in the thesis).
    #[serde(default)]
    pub axis: Axis,
    /// True inertia about the axis, kg m^2 (> 0).
    pub inertia_kg_m2: f64,
    /// True moment arm, m (> 0); use 1 for yaw, where `u` is a torque.
    pub arm_m: f64,
    /// Initial angle, rad.
    #[serde(default)]
    pub initial_angle_rad: f64,
    /// Initial rate, rad/s.
    #[serde(default)]
    pub initial_rate_rad_s: f64,
}

/// The chapter 4.2 example plant (eq 4.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExamplePlant {
    #[serde(default)]
    pub timing: PlantTiming,
    /// Linear coefficient (thesis: 1).
    pub a1: f64,
    /// True quadratic coefficient (thesis: 1 nominal, 1 +- 0.5 uncertain).
    pub a2: f64,
    /// The state at t = 0 (default 0).
    #[serde(default)]
    pub initial_x: f64,
}

/// An attitude axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    Roll,
    #[default]
    Pitch,
    Yaw,
}

impl Axis {
    /// Index in `[roll, pitch, yaw]` arrays.
    pub fn index(self) -> usize {
        self as usize
    }
    pub fn name(self) -> &'static str {
        ["roll", "pitch", "yaw"][self.index()]
    }
}

/// What every controller assumes about the vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NominalParams {
    /// kg (> 0).
    pub mass_kg: f64,
    /// m (> 0).
    pub arm_m: f64,
    /// `[Jx, Jy, Jz]`, kg m^2 (> 0).
    pub inertia_kg_m2: [f64; 3],
    /// Drag per earth axis the controllers assume, N s/m (default 0.01).
    #[serde(default = "default_drag")]
    pub drag_n_s_m: [f64; 3],
    /// `KT` the controllers assume, N/RPM^2 (default the thesis's).
    #[serde(default = "default_kt")]
    pub thrust_coeff_n_per_rpm2: f64,
    /// `KQ` the controllers assume, N m/RPM^2 (default the thesis's).
    #[serde(default = "default_kq")]
    pub torque_coeff_nm_per_rpm2: f64,
    /// Upper rotor speed bound the mixer clamps to, RPM (default 7000).
    #[serde(default = "default_rotor_max")]
    pub rotor_max_rpm: f64,
    /// m/s^2 (default 9.81).
    #[serde(default = "default_gravity")]
    pub gravity_m_s2: f64,
}

impl NominalParams {
    /// The thesis's nominal vehicle (Table 7.1).
    pub fn thesis() -> Self {
        Self {
            mass_kg: 1.0,
            arm_m: 0.25,
            inertia_kg_m2: [0.05, 0.05, 0.09],
            drag_n_s_m: default_drag(),
            thrust_coeff_n_per_rpm2: THRUST_COEFF,
            torque_coeff_nm_per_rpm2: TORQUE_COEFF,
            rotor_max_rpm: ROTOR_MAX_RPM,
            gravity_m_s2: GRAVITY_M_S2,
        }
    }
}

fn default_drag() -> [f64; 3] {
    [DRAG; 3]
}
fn default_kt() -> f64 {
    THRUST_COEFF
}
fn default_kq() -> f64 {
    TORQUE_COEFF
}
fn default_rotor_max() -> f64 {
    ROTOR_MAX_RPM
}
fn default_gravity() -> f64 {
    GRAVITY_M_S2
}

impl PlantConfig {
    pub fn timing(&self) -> PlantTiming {
        match self {
            Self::Quadrotor(p) => p.timing,
            Self::SingleAxis(p) => p.timing,
            Self::Example(p) => p.timing,
        }
    }
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Quadrotor(_) => "quadrotor",
            Self::SingleAxis(_) => "single_axis",
            Self::Example(_) => "example",
        }
    }

    /// The step and the publication rate. Returns the plant period when it is a whole number of
    /// nanoseconds (the loops' rates and the disturbances' bandwidths are checked against it).
    pub(crate) fn check_timing(&self, v: &mut Validator) -> Option<u64> {
        let t = self.timing();
        let plant_path = format!("plant.{}.timing", self.kind());
        v.check(t.step_ns > 0, &format!("{plant_path}.step_ns"), || "must be > 0".into());
        let plant_period = period_ns(t.rate_hz);
        match plant_period {
            None => v.fail(
                &format!("{plant_path}.rate_hz"),
                format!("{} Hz does not divide a second into whole nanoseconds", t.rate_hz),
            ),
            Some(p) if t.step_ns > 0 && p % t.step_ns != 0 => v.fail(
                &format!("{plant_path}.rate_hz"),
                format!("the plant period ({p} ns) must be a whole number of plant steps ({} ns)", t.step_ns),
            ),
            _ => {}
        }
        plant_period
    }

    /// The true parameters and the initial state.
    pub(crate) fn validate(&self, v: &mut Validator) {
        match self {
            Self::Quadrotor(q) => q.validate(v),
            Self::SingleAxis(p) => p.validate(v),
            Self::Example(p) => p.validate(v),
        }
    }
}

impl QuadrotorPlant {
    fn validate(&self, v: &mut Validator) {
        let b = "plant.quadrotor";
        v.positive(self.mass_kg, &format!("{b}.mass_kg"));
        v.positive(self.arm_m, &format!("{b}.arm_m"));
        v.positive_all(&self.inertia_kg_m2, &format!("{b}.inertia_kg_m2"));
        v.non_negative_all(&self.drag_n_s_m, &format!("{b}.drag_n_s_m"));
        v.positive(self.thrust_coeff_n_per_rpm2, &format!("{b}.thrust_coeff_n_per_rpm2"));
        v.positive(self.torque_coeff_nm_per_rpm2, &format!("{b}.torque_coeff_nm_per_rpm2"));
        v.positive(self.rotor_max_rpm, &format!("{b}.rotor_max_rpm"));
        v.positive(self.gravity_m_s2, &format!("{b}.gravity_m_s2"));
        if let Some(tau) = self.motor_time_constant_s {
            v.positive(tau, &format!("{b}.motor_time_constant_s"));
        }
        self.initial.validate(self.rotor_max_rpm, v);
    }
}

impl QuadrotorInitial {
    fn validate(&self, rotor_max_rpm: f64, v: &mut Validator) {
        let b = "plant.quadrotor.initial";
        v.finite_all(&self.position_m, &format!("{b}.position_m"));
        v.check(self.position_m[2] >= 0.0, &format!("{b}.position_m"), || {
            "z must be >= 0 (the ground is z = 0)".into()
        });
        v.finite_all(&self.velocity_m_s, &format!("{b}.velocity_m_s"));
        v.finite_all(&self.euler_rad, &format!("{b}.euler_rad"));
        v.check(self.euler_rad[1].abs() < 1.5, &format!("{b}.euler_rad"), || "|pitch| must be < 1.5 rad".into());
        v.finite_all(&self.body_rate_rad_s, &format!("{b}.body_rate_rad_s"));
        if let Some(r) = &self.rotor_rpm {
            v.check(r.iter().all(|w| (0.0..=rotor_max_rpm).contains(w)), &format!("{b}.rotor_rpm"), || {
                format!("each must be within [0, {rotor_max_rpm}]")
            });
        }
    }
}

impl SingleAxisPlant {
    fn validate(&self, v: &mut Validator) {
        v.positive(self.inertia_kg_m2, "plant.single_axis.inertia_kg_m2");
        v.positive(self.arm_m, "plant.single_axis.arm_m");
        v.finite(self.initial_angle_rad, "plant.single_axis.initial_angle_rad");
        v.finite(self.initial_rate_rad_s, "plant.single_axis.initial_rate_rad_s");
    }
}

impl ExamplePlant {
    fn validate(&self, v: &mut Validator) {
        v.finite(self.a1, "plant.example.a1");
        v.finite(self.a2, "plant.example.a2");
        v.finite(self.initial_x, "plant.example.initial_x");
    }
}

impl NominalParams {
    pub(crate) fn validate(&self, v: &mut Validator) {
        v.positive(self.mass_kg, "nominal.mass_kg");
        v.positive(self.arm_m, "nominal.arm_m");
        v.positive_all(&self.inertia_kg_m2, "nominal.inertia_kg_m2");
        v.non_negative_all(&self.drag_n_s_m, "nominal.drag_n_s_m");
        v.positive(self.thrust_coeff_n_per_rpm2, "nominal.thrust_coeff_n_per_rpm2");
        v.positive(self.torque_coeff_nm_per_rpm2, "nominal.torque_coeff_nm_per_rpm2");
        v.positive(self.rotor_max_rpm, "nominal.rotor_max_rpm");
        v.positive(self.gravity_m_s2, "nominal.gravity_m_s2");
    }
}
