//! The nonlinear 6-DOF quadrotor of the notes.
//!
//! Translation (eqs 2.18, 2.29, 2.30): `m a = R [0, 0, c(z) u1] - [0, 0, m g] - K v + m d1`.
//! Rotation (eqs 2.19 corrected, 2.22): `J omega_dot = M - omega x (J omega)` plus `d2` on roll and
//! pitch, `M = [l u2, l u3, u4]`. Rotor inputs (eq 2.24) from the clamped rotor speeds.
//!
//! The attitude is integrated as a unit quaternion, not as Euler angles: the kinematics
//! `q_dot = q (0, omega) / 2` are the same rotation as eq 2.20 without its `tan(theta)` singularity
//! and without a sine or cosine in the RK4 hot path. Euler angles (ZYX, eq 2.4) are derived for
//! every published state; `tests` checks the two formulations against each other.

use nalgebra::{SVector, UnitQuaternion, Vector3};
use rig_contract::scenario::QuadrotorPlant;

use crate::rk4::rk4;

/// State vector layout: position (3), velocity (3), quaternion w, x, y, z (4), body rates (3),
/// rotor speeds (4).
pub type StateVec = SVector<f64, 17>;

const POS: usize = 0;
const VEL: usize = 3;
const QUAT: usize = 6;
const RATE: usize = 10;
const ROTOR: usize = 13;

/// True physical parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct QuadParams {
    pub mass_kg: f64,
    pub arm_m: f64,
    pub inertia_kg_m2: [f64; 3],
    pub drag_n_s_m: [f64; 3],
    pub thrust_coeff: f64,
    pub torque_coeff: f64,
    pub rotor_max_rpm: f64,
    pub ground_effect: bool,
    pub motor_time_constant_s: Option<f64>,
    pub gravity_m_s2: f64,
}

impl From<&QuadrotorPlant> for QuadParams {
    fn from(p: &QuadrotorPlant) -> Self {
        Self {
            mass_kg: p.mass_kg,
            arm_m: p.arm_m,
            inertia_kg_m2: p.inertia_kg_m2,
            drag_n_s_m: p.drag_n_s_m,
            thrust_coeff: p.thrust_coeff_n_per_rpm2,
            torque_coeff: p.torque_coeff_nm_per_rpm2,
            rotor_max_rpm: p.rotor_max_rpm,
            ground_effect: p.ground_effect,
            motor_time_constant_s: p.motor_time_constant_s,
            gravity_m_s2: p.gravity_m_s2,
        }
    }
}

impl QuadParams {
    /// Speed of each rotor that holds the vehicle still in the air (out of ground effect).
    pub fn hover_rpm(&self) -> f64 {
        (self.mass_kg * self.gravity_m_s2 / (4.0 * self.thrust_coeff)).sqrt()
    }

    /// Ground-effect factor of eq 2.30: `2.6 - 1.6 z / (2 l)` for `0 <= z <= 2 l`, else 1.
    #[inline]
    pub fn ground_factor(&self, z_m: f64) -> f64 {
        if !self.ground_effect {
            return 1.0;
        }
        let span = 2.0 * self.arm_m;
        if z_m >= span { 1.0 } else { 2.6 - 1.6 * z_m.max(0.0) / span }
    }
}

/// `[u1, u2, u3, u4]` of eq 2.24 from squared rotor speeds, thrust scaled by the ground factor.
#[inline]
pub fn rotor_wrench(w: [f64; 4], kt: f64, kq: f64, ground_factor: f64) -> [f64; 4] {
    let ktc = kt * ground_factor;
    [
        ktc * (w[0] + w[1] + w[2] + w[3]),
        ktc * (w[0] - w[1] - w[2] + w[3]),
        ktc * (-w[0] + w[1] - w[2] + w[3]),
        kq * (-w[0] - w[1] + w[2] + w[3]),
    ]
}

/// Inputs held over one integration step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadInputs {
    /// Clamped rotor speed commands, RPM.
    pub rotor_cmd_rpm: [f64; 4],
    /// `d1`, m/s^2, earth frame.
    pub d1_m_s2: [f64; 3],
    /// `d2`, rad/s^2, on `[p, q, r]`.
    pub d2_rad_s2: [f64; 3],
    /// Share of each rotor's thrust and torque it gives (1 healthy, 0 failed).
    pub rotor_efficiency: [f64; 4],
}

impl Default for QuadInputs {
    /// Hover-free inputs: no command, no disturbance, healthy rotors.
    fn default() -> Self {
        Self { rotor_cmd_rpm: [0.0; 4], d1_m_s2: [0.0; 3], d2_rad_s2: [0.0; 3], rotor_efficiency: [1.0; 4] }
    }
}

/// The 6-DOF plant.
#[derive(Debug, Clone)]
pub struct Quadrotor {
    pub params: QuadParams,
    x: StateVec,
    on_ground: bool,
    /// The inputs of the last step: what an accelerometer feels now.
    last_inputs: QuadInputs,
}

impl Quadrotor {
    /// A plant at the scenario's initial state.
    pub fn new(cfg: &QuadrotorPlant) -> Self {
        let params = QuadParams::from(cfg);
        let i = &cfg.initial;
        let q = UnitQuaternion::from_euler_angles(i.euler_rad[0], i.euler_rad[1], i.euler_rad[2]);
        let rotors = i.rotor_rpm.unwrap_or([params.hover_rpm().min(params.rotor_max_rpm); 4]);
        let mut x = StateVec::zeros();
        x.fixed_rows_mut::<3>(POS).copy_from_slice(&i.position_m);
        x.fixed_rows_mut::<3>(VEL).copy_from_slice(&i.velocity_m_s);
        x.fixed_rows_mut::<4>(QUAT).copy_from_slice(&[q.w, q.i, q.j, q.k]);
        x.fixed_rows_mut::<3>(RATE).copy_from_slice(&i.body_rate_rad_s);
        x.fixed_rows_mut::<4>(ROTOR).copy_from_slice(&rotors);
        // Before the first step the rotors turn at their initial speeds.
        let last_inputs = QuadInputs { rotor_cmd_rpm: rotors, ..Default::default() };
        Self { params, x, on_ground: i.position_m[2] <= 0.0, last_inputs }
    }

    /// The raw state vector.
    pub fn state(&self) -> &StateVec {
        &self.x
    }

    /// When the motors have no lag, the rotor speeds are the commands themselves.
    pub fn set_rotor_speeds_if_instant(&mut self, rpm: [f64; 4]) {
        if self.params.motor_time_constant_s.is_none() {
            self.x.fixed_rows_mut::<4>(ROTOR).copy_from_slice(&rpm);
        }
    }

    /// Advances the state by `h_s`, inputs held, then applies the ground contact.
    pub fn step(&mut self, inputs: &QuadInputs, h_s: f64) {
        let p = &self.params;
        let x = rk4(&self.x, h_s, |x| derivative(p, inputs, x));
        self.last_inputs = *inputs;
        self.x = x;
        // Renormalise: RK4 does not preserve the quaternion's unit length.
        let n = self.x.fixed_rows::<4>(QUAT).norm();
        self.x.fixed_rows_mut::<4>(QUAT).unscale_mut(n);
        self.ground_contact();
    }

    /// Nothing falls through `z = 0`: on contact the vehicle stops falling, does not slide and
    /// does not spin; it leaves the ground as soon as its thrust lifts it.
    fn ground_contact(&mut self) {
        self.on_ground = self.x[POS + 2] <= 0.0;
        if self.on_ground {
            self.x[POS + 2] = 0.0;
            self.x[VEL + 2] = self.x[VEL + 2].max(0.0);
            self.x[VEL] = 0.0;
            self.x[VEL + 1] = 0.0;
            self.x.fixed_rows_mut::<3>(RATE).fill(0.0);
        }
    }

    /// What an ideal accelerometer reads now, body frame, m/s^2: the specific force
    /// `R^T (a + g e_z)` of the current state under the last step's inputs (on the ground the
    /// ground carries the weight: `R^T g e_z`). Disturbances `d1` are forces, so they are felt.
    pub fn specific_force_body(&self) -> [f64; 3] {
        let g = self.params.gravity_m_s2;
        let acc = if self.on_ground {
            Vector3::zeros()
        } else {
            let d = derivative(&self.params, &self.last_inputs, &self.x);
            Vector3::new(d[VEL], d[VEL + 1], d[VEL + 2])
        };
        let [w, qx, qy, qz] = self.attitude_wxyz();
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, qx, qy, qz));
        let f = q.inverse_transform_vector(&(acc + Vector3::new(0.0, 0.0, g)));
        [f.x, f.y, f.z]
    }

    pub fn on_ground(&self) -> bool {
        self.on_ground
    }
    pub fn position_m(&self) -> [f64; 3] {
        [self.x[POS], self.x[POS + 1], self.x[POS + 2]]
    }
    pub fn velocity_m_s(&self) -> [f64; 3] {
        [self.x[VEL], self.x[VEL + 1], self.x[VEL + 2]]
    }
    pub fn body_rate_rad_s(&self) -> [f64; 3] {
        [self.x[RATE], self.x[RATE + 1], self.x[RATE + 2]]
    }
    pub fn rotor_rpm(&self) -> [f64; 4] {
        [self.x[ROTOR], self.x[ROTOR + 1], self.x[ROTOR + 2], self.x[ROTOR + 3]]
    }
    /// `[w, x, y, z]`, body to earth.
    pub fn attitude_wxyz(&self) -> [f64; 4] {
        [self.x[QUAT], self.x[QUAT + 1], self.x[QUAT + 2], self.x[QUAT + 3]]
    }
    /// ZYX Euler angles `[roll, pitch, yaw]` of `R = Rz(yaw) Ry(pitch) Rx(roll)` (eq 2.4).
    pub fn euler_rad(&self) -> [f64; 3] {
        rig_contract::angle::euler_zyx(self.attitude_wxyz())
    }
    /// Angle between body z and earth z, rad.
    pub fn tilt_rad(&self) -> f64 {
        let [_, x, y, _] = self.attitude_wxyz();
        (1.0 - 2.0 * (x * x + y * y)).clamp(-1.0, 1.0).acos()
    }
    pub fn is_finite(&self) -> bool {
        self.x.iter().all(|v| v.is_finite())
    }
}

/// `x_dot = f(x)` with the inputs held.
#[inline]
fn derivative(p: &QuadParams, u: &QuadInputs, x: &StateVec) -> StateVec {
    let rotor = match p.motor_time_constant_s {
        Some(_) => [x[ROTOR], x[ROTOR + 1], x[ROTOR + 2], x[ROTOR + 3]],
        None => u.rotor_cmd_rpm,
    };
    let mut w = rotor.map(|o| o * o);
    for i in 0..4 {
        w[i] *= u.rotor_efficiency[i];
    }
    let [u1, u2, u3, u4] = rotor_wrench(w, p.thrust_coeff, p.torque_coeff, p.ground_factor(x[POS + 2]));

    let (qw, qx, qy, qz) = (x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3]);
    // Third column of R (body z in the earth frame), exact for a quaternion of any norm.
    let n2 = qw * qw + qx * qx + qy * qy + qz * qz;
    let body_z =
        Vector3::new(2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), qw * qw - qx * qx - qy * qy + qz * qz) / n2;
    let vel = Vector3::new(x[VEL], x[VEL + 1], x[VEL + 2]);
    let drag = Vector3::new(p.drag_n_s_m[0] * vel.x, p.drag_n_s_m[1] * vel.y, p.drag_n_s_m[2] * vel.z);
    let acc =
        (body_z * u1 - drag) / p.mass_kg + Vector3::new(u.d1_m_s2[0], u.d1_m_s2[1], u.d1_m_s2[2] - p.gravity_m_s2);

    let (pr, qr, rr) = (x[RATE], x[RATE + 1], x[RATE + 2]);
    let [jx, jy, jz] = p.inertia_kg_m2;
    let p_dot = (p.arm_m * u2 - qr * rr * (jz - jy)) / jx + u.d2_rad_s2[0];
    let q_dot = (p.arm_m * u3 - pr * rr * (jx - jz)) / jy + u.d2_rad_s2[1];
    let r_dot = (u4 - pr * qr * (jy - jx)) / jz + u.d2_rad_s2[2];

    let mut d = StateVec::zeros();
    d[POS] = vel.x;
    d[POS + 1] = vel.y;
    d[POS + 2] = vel.z;
    d[VEL] = acc.x;
    d[VEL + 1] = acc.y;
    d[VEL + 2] = acc.z;
    d[RATE] = p_dot;
    d[RATE + 1] = q_dot;
    d[RATE + 2] = r_dot;
    d[QUAT] = -0.5 * (qx * pr + qy * qr + qz * rr);
    d[QUAT + 1] = 0.5 * (qw * pr + qy * rr - qz * qr);
    d[QUAT + 2] = 0.5 * (qw * qr + qz * pr - qx * rr);
    d[QUAT + 3] = 0.5 * (qw * rr + qx * qr - qy * pr);
    if let Some(tau) = p.motor_time_constant_s {
        for i in 0..4 {
            d[ROTOR + i] = (u.rotor_cmd_rpm[i] - x[ROTOR + i]) / tau;
        }
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_contract::scenario::{QuadrotorInitial, QuadrotorPlant};

    const H: f64 = 1e-4;

    fn plant(initial: QuadrotorInitial) -> QuadrotorPlant {
        QuadrotorPlant {
            timing: Default::default(),
            mass_kg: 1.0,
            arm_m: 0.25,
            inertia_kg_m2: [0.05, 0.05, 0.09],
            drag_n_s_m: [0.01; 3],
            thrust_coeff_n_per_rpm2: rig_contract::scenario::THRUST_COEFF,
            torque_coeff_nm_per_rpm2: rig_contract::scenario::TORQUE_COEFF,
            rotor_max_rpm: 7000.0,
            ground_effect: true,
            motor_time_constant_s: None,
            gravity_m_s2: 9.81,
            initial,
        }
    }

    fn airborne() -> QuadrotorInitial {
        QuadrotorInitial { position_m: [0.0, 0.0, 10.0], ..Default::default() }
    }

    #[test]
    fn hover_is_an_equilibrium() {
        // GIVEN the nominal vehicle at 10 m, out of ground effect, all rotors at hover speed
        let mut q = Quadrotor::new(&plant(airborne()));
        let hover = q.params.hover_rpm();
        assert!((hover - 4949.747).abs() < 1e-3, "{hover}");
        let inputs = QuadInputs { rotor_cmd_rpm: [hover; 4], ..Default::default() };
        // WHEN it flies 10 s
        for _ in 0..100_000 {
            q.step(&inputs, H);
        }
        // THEN it has not moved
        let p = q.position_m();
        assert!((p[2] - 10.0).abs() < 1e-9 && p[0].abs() < 1e-12 && p[1].abs() < 1e-12, "{p:?}");
        assert!(q.euler_rad().iter().all(|a| a.abs() < 1e-12));
    }

    #[test]
    fn signs_of_the_notes() {
        // Positive pitch accelerates toward +x, positive roll toward -y (notes, eq 3.3 corrected).
        for (euler, axis, sign) in [([0.0, 0.1, 0.0], 0, 1.0), ([0.1, 0.0, 0.0], 1, -1.0)] {
            let mut q = Quadrotor::new(&plant(QuadrotorInitial { euler_rad: euler, ..airborne() }));
            let hover = q.params.hover_rpm();
            let inputs = QuadInputs { rotor_cmd_rpm: [hover; 4], ..Default::default() };
            for _ in 0..1000 {
                q.step(&inputs, H);
            }
            assert!(q.velocity_m_s()[axis] * sign > 0.05, "{euler:?}: {:?}", q.velocity_m_s());
        }
        // Rotor 1+4 faster than 2+3 rolls positive; 2+4 faster pitches positive; 3+4 yaws positive.
        for (delta, axis) in [([1.0, -1.0, -1.0, 1.0], 0), ([-1.0, 1.0, -1.0, 1.0], 1), ([-1.0, -1.0, 1.0, 1.0], 2)] {
            let mut q = Quadrotor::new(&plant(airborne()));
            let hover = q.params.hover_rpm();
            let inputs =
                QuadInputs { rotor_cmd_rpm: std::array::from_fn(|i| hover + 50.0 * delta[i]), ..Default::default() };
            q.step(&inputs, H);
            assert!(q.body_rate_rad_s()[axis] > 0.0, "axis {axis}: {:?}", q.body_rate_rad_s());
        }
    }

    /// Eq 2.20 integrated directly in Euler angles: an independent formulation of the same rotation.
    fn euler_rates(e: [f64; 3], w: [f64; 3]) -> [f64; 3] {
        let (sp, cp) = e[0].sin_cos();
        let (tt, ct) = (e[1].tan(), e[1].cos());
        [w[0] + (w[1] * sp + w[2] * cp) * tt, w[1] * cp - w[2] * sp, (w[1] * sp + w[2] * cp) / ct]
    }

    #[test]
    fn rotation_kinematics_match_euler_formulation() {
        // GIVEN a tumbling vehicle with no torque: Euler's equations drive all three rates
        let init = QuadrotorInitial { euler_rad: [0.2, -0.3, 0.5], body_rate_rad_s: [0.7, -0.4, 0.9], ..airborne() };
        let mut q = Quadrotor::new(&plant(init.clone()));
        let mut e = init.euler_rad;
        let inputs = QuadInputs::default();
        let [jx, jy, jz] = q.params.inertia_kg_m2;
        // WHEN both formulations integrate 1 s
        for _ in 0..10_000 {
            let w0 = q.body_rate_rad_s();
            q.step(&inputs, H);
            let w1 = q.body_rate_rad_s();
            // Euler angles by RK4 on eq 2.20 with the rates interpolated over the step.
            let wm = std::array::from_fn(|i| 0.5 * (w0[i] + w1[i]));
            let k1 = euler_rates(e, w0);
            let k2 = euler_rates(std::array::from_fn(|i| e[i] + 0.5 * H * k1[i]), wm);
            let k3 = euler_rates(std::array::from_fn(|i| e[i] + 0.5 * H * k2[i]), wm);
            let k4 = euler_rates(std::array::from_fn(|i| e[i] + H * k3[i]), w1);
            e = std::array::from_fn(|i| e[i] + H / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
        }
        // THEN they agree (the rate interpolation is second order: 1e-6 over 1 s)
        let eq = q.euler_rad();
        for i in 0..3 {
            assert!((eq[i] - e[i]).abs() < 1e-6, "axis {i}: quaternion {eq:?}, euler {e:?}");
        }
        // and the rates followed Euler's equations (gyroscopic coupling changed them)
        assert!((q.body_rate_rad_s()[0] - 0.7).abs() > 1e-3);
        let _ = (jx, jy, jz);
    }

    #[test]
    fn ground_contact_stops_the_fall() {
        // GIVEN a vehicle 1 m up with its rotors stopped
        let mut q = Quadrotor::new(&plant(QuadrotorInitial { position_m: [0.0, 0.0, 1.0], ..Default::default() }));
        let off = QuadInputs::default();
        let mut lowest = f64::MAX;
        for _ in 0..20_000 {
            q.step(&off, H);
            lowest = lowest.min(q.position_m()[2]);
        }
        // THEN it lands and stays at z = 0
        assert_eq!(lowest, 0.0);
        assert!(q.on_ground());
        assert_eq!(q.velocity_m_s(), [0.0; 3]);
        // and takes off again when the rotors lift it (ground effect helps)
        let lift = QuadInputs { rotor_cmd_rpm: [q.params.hover_rpm() * 1.05; 4], ..Default::default() };
        for _ in 0..10_000 {
            q.step(&lift, H);
        }
        assert!(q.position_m()[2] > 0.1 && !q.on_ground());
    }

    #[test]
    fn ground_effect_factor() {
        let q = Quadrotor::new(&plant(airborne()));
        assert_eq!(q.params.ground_factor(0.0), 2.6);
        assert!((q.params.ground_factor(0.25) - 1.8).abs() < 1e-12);
        assert_eq!(q.params.ground_factor(0.5), 1.0);
        assert_eq!(q.params.ground_factor(3.0), 1.0);
    }

    #[test]
    fn motor_lag_is_first_order() {
        // GIVEN a 20 ms lag and a step in the command
        let mut cfg = plant(airborne());
        cfg.motor_time_constant_s = Some(0.02);
        cfg.initial.rotor_rpm = Some([4000.0; 4]);
        let mut q = Quadrotor::new(&cfg);
        let inputs = QuadInputs { rotor_cmd_rpm: [5000.0; 4], ..Default::default() };
        // WHEN one time constant passes
        for _ in 0..200 {
            q.step(&inputs, H);
        }
        // THEN the rotors made 1 - 1/e of the step
        let expected = 5000.0 - 1000.0 * (-1.0f64).exp();
        assert!((q.rotor_rpm()[0] - expected).abs() < 1e-6, "{}", q.rotor_rpm()[0]);
    }
}
