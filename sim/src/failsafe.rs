//! The plant's failsafe: a watchdog on the rotor commands, and what the plant flies when it fires.
//!
//! Both are pure: the [`Watchdog`] runs on whatever clock its caller gives it (sim time of the
//! commands taking effect on the explicit schedule, so `rig sim` and lockstep engage at the same
//! step; CLOCK_MONOTONIC in a realtime run), and the [`Recovery`] law maps the plant's own true
//! state and parameters to rotor speeds, PX4-style: damp the body rates first, then level (roll
//! and pitch to 0, yaw held), then hover (vertical speed to 0, the altitude of the engagement
//! held). It knows the true mass and inertia, as a vehicle's own backup would know its airframe;
//! it does not hold horizontal position (the vehicle drifts with the wind until the rig's loop
//! is back).

use attitude_ctl::mixer::Mixer;
use rig_contract::msg::{Header, NO_SEQ, RotorCommand, event_kind};
use rig_contract::scenario::{Failsafe, PlantConfig, Scenario};

/// Watches the time since the last rotor command.
#[derive(Debug, Clone, PartialEq)]
pub struct Watchdog {
    timeout_ns: u64,
    last_fed_ns: u64,
    engaged_at_ns: Option<u64>,
}

/// A change of the watchdog's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    /// No command for `silent_ns` (just over the timeout).
    Engaged { silent_ns: u64 },
    /// A command arrived after `silent_ns` without one; the failsafe was in effect `engaged_ns`.
    Released { silent_ns: u64, engaged_ns: u64 },
}

impl Watchdog {
    /// A watchdog whose clock starts at `start_ns` (as if a command had arrived then).
    pub fn new(timeout_ns: u64, start_ns: u64) -> Self {
        Self { timeout_ns, last_fed_ns: start_ns, engaged_at_ns: None }
    }

    /// A command arrived at `now_ns`.
    pub fn feed(&mut self, now_ns: u64) -> Option<Transition> {
        let silent_ns = now_ns.saturating_sub(self.last_fed_ns);
        self.last_fed_ns = self.last_fed_ns.max(now_ns);
        let at = self.engaged_at_ns.take()?;
        Some(Transition::Released { silent_ns, engaged_ns: now_ns.saturating_sub(at) })
    }

    /// Whether the timeout passed at `now_ns` without a command.
    pub fn check(&mut self, now_ns: u64) -> Option<Transition> {
        let silent_ns = now_ns.saturating_sub(self.last_fed_ns);
        if self.engaged_at_ns.is_some() || silent_ns <= self.timeout_ns {
            return None;
        }
        self.engaged_at_ns = Some(now_ns);
        Some(Transition::Engaged { silent_ns })
    }

    pub fn engaged(&self) -> bool {
        self.engaged_at_ns.is_some()
    }
}

/// What the recovery law needs of the vehicle: its true parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Airframe {
    pub mass_kg: f64,
    pub inertia_kg_m2: [f64; 3],
    pub arm_m: f64,
    pub gravity_m_s2: f64,
    pub mixer: Mixer,
}

impl Airframe {
    /// The true airframe of a quadrotor scenario (`None` for the reduced models).
    pub fn of(s: &Scenario) -> Option<Self> {
        let PlantConfig::Quadrotor(q) = &s.plant else { return None };
        Some(Self {
            mass_kg: q.mass_kg,
            inertia_kg_m2: q.inertia_kg_m2,
            arm_m: q.arm_m,
            gravity_m_s2: q.gravity_m_s2,
            mixer: Mixer {
                thrust_coeff: q.thrust_coeff_n_per_rpm2,
                torque_coeff: q.torque_coeff_nm_per_rpm2,
                rotor_max_rpm: q.rotor_max_rpm,
            },
        })
    }
}

/// The part of the true state the law reads.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Vehicle {
    pub position_m: [f64; 3],
    pub velocity_m_s: [f64; 3],
    pub euler_rad: [f64; 3],
    pub body_rate_rad_s: [f64; 3],
}

/// Where the recovery is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Body rates to zero, collective at the weight.
    DampRates,
    /// Roll and pitch to zero, yaw to the yaw of the engagement, vertical speed to zero.
    Level,
    /// Level, and the altitude of the engagement held.
    Hover,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Self::DampRates => "rate damping",
            Self::Level => "level",
            Self::Hover => "hover",
        }
    }
}

// Gains as dynamics, scaled by the true inertia and mass. Rate damping: body rates decay with a
// 50 ms time constant. Attitude: critically damped at 8 rad/s (roll, pitch), 3 rad/s (yaw).
// Vertical: critically damped at 1 rad/s (speed 2/s, altitude 1/s^2).
const RATE_DAMPING_PER_S: f64 = 20.0;
const TILT_OMEGA: f64 = 8.0;
const YAW_OMEGA: f64 = 3.0;
const CLIMB_GAIN_PER_S: f64 = 2.0;
const ALTITUDE_GAIN_PER_S2: f64 = 1.0;
/// Below this roll and pitch rate the vehicle is level-able; above `RATES_HIGH` it damps again.
/// (Yaw's rate, the same bound, decides when the yaw is held.)
const RATES_LOW_RAD_S: f64 = 0.5;
const RATES_HIGH_RAD_S: f64 = 2.0;
/// Below this tilt error (roll and pitch) it hovers.
const LEVEL_RAD: f64 = 0.05;
/// Thrust is divided by the tilt's cosine, never by less than this (no boost when far off level).
const MIN_TILT_COSINE: f64 = 0.5;

/// The `recover` failsafe law: one engagement.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovery {
    airframe: Airframe,
    /// The yaw held once the yaw rate is low (at the engagement if it was).
    hold_yaw_rad: Option<f64>,
    hold_z_m: f64,
    phase: Phase,
}

/// One output of the law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecoveryOut {
    pub phase: Phase,
    /// `[u1 (N), u2 (N), u3 (N), u4 (N m)]` the law wants.
    pub wrench_demand: [f64; 4],
    /// Within `[0, max]`: the torques fitted to the rotor bounds (roll and pitch first).
    pub rotor_rpm: [f64; 4],
}

impl Recovery {
    /// Engages on `v`, holding its yaw and altitude.
    pub fn engage(airframe: Airframe, v: &Vehicle) -> Self {
        let still = v.body_rate_rad_s[2].abs() < RATES_LOW_RAD_S;
        Self {
            airframe,
            hold_yaw_rad: still.then_some(v.euler_rad[2]),
            hold_z_m: v.position_m[2],
            phase: Phase::DampRates,
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Yaw: damped until its rate is low, then held where it was then.
    fn yaw(&mut self, v: &Vehicle) -> f64 {
        let r = v.body_rate_rad_s[2];
        if self.hold_yaw_rad.is_none() && r.abs() < RATES_LOW_RAD_S {
            self.hold_yaw_rad = Some(v.euler_rad[2]);
        }
        match self.hold_yaw_rad {
            Some(hold) => {
                let e = rig_contract::angle::wrap(v.euler_rad[2] - hold);
                -YAW_OMEGA * YAW_OMEGA * e - 2.0 * YAW_OMEGA * r
            }
            None => -RATE_DAMPING_PER_S * r,
        }
    }

    /// Rotor speeds for state `v`; the phase moves on (or back to damping) as `v` allows.
    pub fn command(&mut self, v: &Vehicle) -> RecoveryOut {
        // Roll and pitch rates gate the phases: yaw has little authority (rotor drag) and a
        // spinning yaw must not keep the vehicle from levelling.
        let max_rate = v.body_rate_rad_s[0].abs().max(v.body_rate_rad_s[1].abs());
        let tilt = v.euler_rad[0].abs().max(v.euler_rad[1].abs());
        // As far as the state allows in one sample (a still, level vehicle hovers at once).
        for _ in 0..2 {
            self.phase = match self.phase {
                _ if max_rate > RATES_HIGH_RAD_S => Phase::DampRates,
                Phase::DampRates if max_rate < RATES_LOW_RAD_S => Phase::Level,
                Phase::Level if tilt < LEVEL_RAD && max_rate < RATES_LOW_RAD_S => Phase::Hover,
                p => p,
            };
        }
        let a = self.airframe;
        let w = v.body_rate_rad_s;
        let j = a.inertia_kg_m2;
        // Angular acceleration wanted per axis, then J alpha + omega x (J omega).
        let alpha: [f64; 3] = match self.phase {
            Phase::DampRates => w.map(|r| -RATE_DAMPING_PER_S * r),
            Phase::Level | Phase::Hover => {
                let tilt = |i: usize| -TILT_OMEGA * TILT_OMEGA * v.euler_rad[i] - 2.0 * TILT_OMEGA * w[i];
                [tilt(0), tilt(1), self.yaw(v)]
            }
        };
        let jw = [j[0] * w[0], j[1] * w[1], j[2] * w[2]];
        let gyro = [w[1] * jw[2] - w[2] * jw[1], w[2] * jw[0] - w[0] * jw[2], w[0] * jw[1] - w[1] * jw[0]];
        let moment: [f64; 3] = std::array::from_fn(|i| j[i] * alpha[i] + gyro[i]);
        let weight = a.mass_kg * a.gravity_m_s2;
        let cos_tilt = (v.euler_rad[0].cos() * v.euler_rad[1].cos()).max(MIN_TILT_COSINE);
        let vertical_accel = match self.phase {
            Phase::DampRates => None,
            Phase::Level => Some(-CLIMB_GAIN_PER_S * v.velocity_m_s[2]),
            Phase::Hover => {
                Some(-CLIMB_GAIN_PER_S * v.velocity_m_s[2] - ALTITUDE_GAIN_PER_S2 * (v.position_m[2] - self.hold_z_m))
            }
        };
        let thrust = vertical_accel.map_or(weight, |acc| a.mass_kg * (a.gravity_m_s2 + acc) / cos_tilt);
        let wrench_demand = [thrust, moment[0] / a.arm_m, moment[1] / a.arm_m, moment[2]];
        RecoveryOut { phase: self.phase, wrench_demand, rotor_rpm: fit(&a.mixer, wrench_demand) }
    }
}

/// Squared rotor speeds for `u` within `[0, max^2]`: roll and pitch torque scaled down only when
/// their spread alone exceeds the range, the collective moved to make room for them (torque comes
/// before thrust while recovering), yaw torque given what room is left.
pub fn fit(m: &Mixer, u: [f64; 4]) -> [f64; 4] {
    // A non-finite demand (it cannot come from a finite state) asks for nothing on that channel.
    let u = u.map(|x| if x.is_finite() { x } else { 0.0 });
    let top = m.rotor_max_rpm * m.rotor_max_rpm;
    let collective = (u[0] / (4.0 * m.thrust_coeff)).clamp(0.0, top);
    let roll_pitch = m.squared_speeds([0.0, u[1], u[2], 0.0]);
    let yaw = m.squared_speeds([0.0, 0.0, 0.0, u[3]]);
    let (lo, hi) = roll_pitch.iter().fold((0.0f64, 0.0f64), |(l, h), x| (l.min(*x), h.max(*x)));
    let scale = if hi - lo > top { top / (hi - lo) } else { 1.0 };
    let (lo, hi) = (lo * scale, hi * scale);
    let base = collective.min(top - hi).max(-lo);
    let w_rp = roll_pitch.map(|x| base + scale * x);
    // The largest share of the yaw torque every rotor can still take.
    let yaw_scale = (0..4).fold(1.0f64, |s, i| {
        let room = if yaw[i] > 0.0 { top - w_rp[i] } else { w_rp[i] };
        if yaw[i].abs() * s > room { (room / yaw[i].abs()).max(0.0) } else { s }
    });
    std::array::from_fn(|i| (w_rp[i] + yaw_scale * yaw[i]).clamp(0.0, top).sqrt())
}

/// The command a `hold` or `cut` failsafe applies (`recover` computes its own each plant period).
pub fn fixed_command(s: &Scenario, mode: Failsafe) -> RotorCommand {
    let n = s.nominal_or_thesis();
    let hover = (n.mass_kg * n.gravity_m_s2 / (4.0 * n.thrust_coeff_n_per_rpm2)).sqrt().min(n.rotor_max_rpm);
    let rpm = match mode {
        Failsafe::Hold => hover,
        Failsafe::Cut | Failsafe::Recover => 0.0,
    };
    rotor_command([4.0 * n.thrust_coeff_n_per_rpm2 * rpm * rpm, 0.0, 0.0, 0.0], [rpm; 4])
}

/// A failsafe's rotor command (no sequence number: no loop made it).
pub fn rotor_command(wrench_demand: [f64; 4], rotor_rpm: [f64; 4]) -> RotorCommand {
    RotorCommand {
        header: Header { seq: NO_SEQ, ..Default::default() },
        wrench_demand,
        rotor_rpm_unclamped: rotor_rpm,
        rotor_rpm,
        ..Default::default()
    }
}

/// Something the failsafe did, for the run's event log.
#[derive(Debug, Clone, PartialEq)]
pub struct Notice {
    /// `event_kind::WATCHDOG` or `event_kind::FAILSAFE`.
    pub kind: u32,
    /// 1 info, 2 warning, 3 error.
    pub level: u32,
    pub text: String,
    /// Sim time of the plant step it happened at.
    pub at_ns: u64,
}

/// Whose clock the watchdog runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogClock {
    /// Sim time of the commands taking effect (`rig sim`, lockstep): the same step in both.
    Schedule,
    /// The caller's wall clock (a realtime plant): [`PlantFailsafe::command_arrived`] and
    /// [`PlantFailsafe::watch`].
    Wall,
}

/// Engagements logged one by one; beyond, at powers of two (every one is counted).
const LOGGED_ENGAGEMENTS: u64 = 16;

/// The plant's watchdog and the failsafe it engages, with what it tells the log.
#[derive(Debug, Clone)]
pub struct PlantFailsafe {
    pub mode: Failsafe,
    pub clock: WatchdogClock,
    watchdog: Watchdog,
    timeout_ms: u64,
    airframe: Option<Airframe>,
    fixed: RotorCommand,
    recovery: Option<Recovery>,
    /// Just engaged: the failsafe acts at once, not from the next plant period.
    fresh: bool,
    engagements: u64,
    notices: Vec<Notice>,
}

impl PlantFailsafe {
    pub fn new(s: &Scenario) -> Self {
        let timeout_ms = s.rig.watchdog_ms;
        Self {
            mode: s.rig.failsafe,
            clock: WatchdogClock::Schedule,
            watchdog: Watchdog::new(timeout_ms.saturating_mul(1_000_000), 0),
            timeout_ms,
            airframe: Airframe::of(s),
            fixed: fixed_command(s, s.rig.failsafe),
            recovery: None,
            fresh: false,
            engagements: 0,
            notices: Vec::new(),
        }
    }

    /// Runs the watchdog on the caller's wall clock from `start_ns` on.
    pub fn on_wall_clock(&mut self, start_ns: u64) {
        self.clock = WatchdogClock::Wall;
        self.watchdog = Watchdog::new(self.timeout_ms.saturating_mul(1_000_000), start_ns);
    }

    pub fn engaged(&self) -> bool {
        self.watchdog.engaged()
    }

    pub fn engagements(&self) -> u64 {
        self.engagements
    }

    /// A loop's command arrived (or took effect) at `now_ns`, at plant step time `at_ns`.
    pub fn command_arrived(&mut self, now_ns: u64, at_ns: u64) {
        let Some(Transition::Released { silent_ns, engaged_ns }) = self.watchdog.feed(now_ns) else { return };
        self.recovery = None;
        if self.logs(self.engagements) {
            self.notify(
                event_kind::WATCHDOG,
                1,
                format!(
                    "commands are back after {:.1} ms: the watchdog released the `{}` failsafe after {:.1} ms in \
                     effect; the rig's loop flies from this command on (no blend)",
                    ms(silent_ns),
                    self.mode.name(),
                    ms(engaged_ns)
                ),
                at_ns,
            );
        }
    }

    /// Engages the failsafe when the watchdog's timeout passed at `now_ns` (plant step time `at_ns`).
    pub fn watch(&mut self, now_ns: u64, at_ns: u64) {
        let Some(Transition::Engaged { silent_ns }) = self.watchdog.check(now_ns) else { return };
        self.engagements += 1;
        self.fresh = true;
        if self.logs(self.engagements) {
            let n = self.engagements;
            self.notify(
                event_kind::WATCHDOG,
                3,
                format!(
                    "no rotor command for {} ms (the last {:.1} ms ago): the `{}` failsafe is in effect \
                     (engagement {n}{})",
                    self.timeout_ms,
                    ms(silent_ns),
                    self.mode.name(),
                    if n >= LOGGED_ENGAGEMENTS { "; further ones are logged at powers of two" } else { "" }
                ),
                at_ns,
            );
            let what = match self.mode {
                Failsafe::Recover if self.airframe.is_some() => {
                    "recover: rate damping, then level and hover, from the plant's own state"
                }
                Failsafe::Recover => "recover: no torque or thrust on a reduced model",
                Failsafe::Hold => "hold: hover speed for the nominal mass on every rotor",
                Failsafe::Cut => "cut: rotors stopped",
            };
            self.notify(event_kind::FAILSAFE, 3, format!("failsafe engaged: {what}"), at_ns);
        }
    }

    /// The command the failsafe applies at plant step time `at_ns` on the true state `v`, when it
    /// is engaged and acts now: when it just engaged, and at every plant period (`period_start`).
    pub fn command(&mut self, v: Option<&Vehicle>, period_start: bool, at_ns: u64) -> Option<RotorCommand> {
        if !self.engaged() || !(period_start || std::mem::take(&mut self.fresh)) {
            return None;
        }
        self.fresh = false;
        let (Failsafe::Recover, Some(airframe), Some(v)) = (self.mode, self.airframe, v) else {
            return Some(self.fixed);
        };
        let recovery = self.recovery.get_or_insert_with(|| Recovery::engage(airframe, v));
        let before = recovery.phase();
        let out = recovery.command(v);
        if out.phase != before && self.logs(self.engagements) {
            self.notify(event_kind::FAILSAFE, 2, format!("failsafe recover: {}", out.phase.name()), at_ns);
        }
        Some(rotor_command(out.wrench_demand, out.rotor_rpm))
    }

    /// What happened since the last call, in order.
    pub fn take_notices(&mut self) -> std::vec::Drain<'_, Notice> {
        self.notices.drain(..)
    }

    fn logs(&self, n: u64) -> bool {
        n <= LOGGED_ENGAGEMENTS || n.is_power_of_two()
    }

    fn notify(&mut self, kind: u32, level: u32, text: String, at_ns: u64) {
        self.notices.push(Notice { kind, level, text, at_ns });
    }
}

fn ms(ns: u64) -> f64 {
    ns as f64 * 1e-6
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_plant::quadrotor::rotor_wrench;

    fn default_scenario() -> Scenario {
        Scenario::from_toml(include_str!("../../scenarios/default.toml"), "default").unwrap()
    }

    fn airframe() -> Airframe {
        Airframe::of(&default_scenario()).unwrap()
    }

    /// Flies the law on the true plant of the default scenario from `v0` (no disturbance) for
    /// `seconds`, the law sampled every plant period as the plant node does.
    fn fly(v0: Vehicle, seconds: f64) -> (Vehicle, Recovery) {
        let mut s = default_scenario();
        s.disturbance = Default::default();
        let rig_contract::scenario::PlantConfig::Quadrotor(q) = &mut s.plant else { unreachable!() };
        q.initial.position_m = v0.position_m;
        q.initial.velocity_m_s = v0.velocity_m_s;
        q.initial.euler_rad = v0.euler_rad;
        q.initial.body_rate_rad_s = v0.body_rate_rad_s;
        let mut plant = rig_plant::Plant::new(&s);
        let t = s.timing();
        let per = t.plant_period_ns / t.step_ns;
        let mut law = Recovery::engage(airframe(), &v0);
        let steps = (seconds * 1e9) as u64 / t.step_ns;
        let mut v = v0;
        for k in 0..steps {
            let m = plant.state_msg(k, Default::default());
            v = Vehicle {
                position_m: m.position_m,
                velocity_m_s: m.velocity_m_s,
                euler_rad: m.euler_rad,
                body_rate_rad_s: m.body_rate_rad_s,
            };
            if k % per == 0 {
                let out = law.command(&v);
                plant.apply(&rotor_command(out.wrench_demand, out.rotor_rpm), k).unwrap();
            }
            plant.step(k);
        }
        (v, law)
    }

    #[test]
    fn at_rest_and_level_it_hovers_at_the_true_weight() {
        // GIVEN the all-zero state (level, still) at 10 m
        let v = Vehicle { position_m: [0.0, 0.0, 10.0], ..Default::default() };
        let a = airframe();
        let mut law = Recovery::engage(a, &v);
        // THEN the law goes straight to hover, with no torque and the true weight in thrust
        let out = law.command(&v);
        assert_eq!(out.phase, Phase::Hover);
        let w = out.rotor_rpm.map(|o| o * o);
        let u = rotor_wrench(w, a.mixer.thrust_coeff, a.mixer.torque_coeff, 1.0);
        assert!((u[0] - a.mass_kg * a.gravity_m_s2).abs() < 1e-9, "{u:?}");
        assert!(u[1..].iter().all(|x| x.abs() < 1e-12), "{u:?}");
    }

    #[test]
    fn it_damps_a_spinning_vehicle_then_levels_and_hovers() {
        // GIVEN a vehicle spinning at 6 rad/s in roll, 4 in pitch and 2 in yaw
        let v0 = Vehicle { position_m: [0.0, 0.0, 20.0], body_rate_rad_s: [6.0, -4.0, 2.0], ..Default::default() };
        let mut law = Recovery::engage(airframe(), &v0);
        let first = law.command(&v0);
        assert_eq!(first.phase, Phase::DampRates);
        // the torques oppose the rates
        assert!(first.wrench_demand[1] < 0.0 && first.wrench_demand[2] > 0.0 && first.wrench_demand[3] < 0.0);
        // WHEN it flies for 5 s (yaw has little authority: rotor drag at 74 % of full speed)
        let (v, law) = fly(v0, 5.0);
        // THEN roll and pitch are still and level, the yaw rate is coming down, and it hovers
        assert!(v.body_rate_rad_s[..2].iter().all(|w| w.abs() < 0.05), "{v:?}");
        assert!(v.body_rate_rad_s[2].abs() < 1.5, "{v:?}");
        assert!(v.euler_rad[0].abs() < 0.02 && v.euler_rad[1].abs() < 0.02, "{v:?}");
        // (the tumble cost altitude: it climbs back toward the 20 m of the engagement)
        assert!(v.velocity_m_s[2] > 0.0 && v.position_m[2] < 20.0, "{v:?}");
        assert_eq!(law.phase(), Phase::Hover);
    }

    #[test]
    fn it_levels_a_tilted_vehicle_and_holds_its_yaw() {
        // GIVEN a still vehicle tilted 0.5 rad in roll, -0.4 in pitch, at yaw 1.0
        let v0 = Vehicle { position_m: [0.0, 0.0, 20.0], euler_rad: [0.5, -0.4, 1.0], ..Default::default() };
        // WHEN the law flies it for 2 s
        let (v, _) = fly(v0, 2.0);
        // THEN it is level, at the yaw it had
        assert!(v.euler_rad[0].abs() < 0.01 && v.euler_rad[1].abs() < 0.01, "{v:?}");
        assert!((v.euler_rad[2] - 1.0).abs() < 0.02, "{v:?}");
    }

    #[test]
    fn it_stops_a_sinking_vehicle_and_returns_to_the_altitude_of_the_engagement() {
        // GIVEN a level vehicle sinking at 2 m/s through 15 m
        let v0 = Vehicle { position_m: [0.0, 0.0, 15.0], velocity_m_s: [0.0, 0.0, -2.0], ..Default::default() };
        // WHEN the law flies it for 10 s
        let (v, law) = fly(v0, 10.0);
        // THEN it hovers near 15 m
        assert_eq!(law.phase(), Phase::Hover);
        assert!(v.velocity_m_s[2].abs() < 0.05, "{v:?}");
        assert!((v.position_m[2] - 15.0).abs() < 0.1, "{v:?}");
    }

    #[test]
    fn fitted_speeds_stay_within_the_rotor_bounds() {
        let a = airframe();
        let top = a.mixer.rotor_max_rpm;
        for u in [
            [0.0, 0.0, 0.0, 0.0],
            [1e3, 0.0, 0.0, 0.0],
            [-5.0, 0.0, 0.0, 0.0],
            [14.7, 50.0, -50.0, 3.0],
            [14.7, 1.0, 0.0, -10.0],
            [14.7, 1e30, 0.0, 0.0],
            [14.7, f64::NAN, f64::INFINITY, 0.0],
        ] {
            let rpm = fit(&a.mixer, u);
            assert!(rpm.iter().all(|o| (0.0..=top).contains(o)), "{u:?} -> {rpm:?}");
        }
        // Roll torque that fits comes out whole, and keeps its sign when it does not.
        let small = fit(&a.mixer, [14.7, 0.5, 0.0, 0.0]);
        let u = rotor_wrench(small.map(|o| o * o), a.mixer.thrust_coeff, a.mixer.torque_coeff, 1.0);
        assert!((u[1] - 0.5).abs() < 1e-9 && (u[0] - 14.7).abs() < 1e-9, "{u:?}");
        let big = fit(&a.mixer, [14.7, 50.0, 0.0, 0.0]);
        let u = rotor_wrench(big.map(|o| o * o), a.mixer.thrust_coeff, a.mixer.torque_coeff, 1.0);
        assert!(u[1] > 9.0, "{u:?}");
    }

    #[test]
    fn the_watchdog_engages_after_its_timeout_and_releases_on_the_next_command() {
        let mut w = Watchdog::new(50, 0);
        assert_eq!(w.check(50), None);
        assert_eq!(w.feed(40), None);
        assert_eq!(w.check(90), None);
        assert_eq!(w.check(91), Some(Transition::Engaged { silent_ns: 51 }));
        assert!(w.engaged());
        assert_eq!(w.check(200), None, "engages once");
        assert_eq!(w.feed(300), Some(Transition::Released { silent_ns: 260, engaged_ns: 209 }));
        assert!(!w.engaged());
        assert_eq!(w.feed(301), None);
    }
}
