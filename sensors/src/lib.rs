//! What the loops measure: sensor models and the estimator that turns their samples into the
//! state the loops fly on (`[sensors]`, see `rig_contract::scenario::sensors`).
//!
//! [`SensorSuite`] is pure logic, stepped by the plant node on plant steps in every mode: at step
//! `k` it samples the true state for each sensor whose clock ticks, queues the sample until
//! its latency has passed, delivers what is due to the [`estimator::Estimator`] (and to the log),
//! and describes the estimate as a [`PlantState`] with the true state's header, so the loops and
//! the lockstep bookkeeping see the same sequence numbers either way. Noise comes from keyed random
//! streams: a run's sensor noise is a function of its seed alone.
//!
//! ```
//! use rig_contract::scenario::Scenario;
//! let mut s = Scenario::from_toml(include_str!("../../scenarios/default.toml"), "default").unwrap();
//! s.sensors = Some(toml::from_str("[imu]\ngyro = { noise_std_rad_s = 0.01 }\n").unwrap());
//! let suite = rig_sensors::SensorSuite::new(&s).unwrap();
//! assert!(suite.has_imu() && !suite.has_position());
//! ```

pub mod estimator;
pub mod models;

use std::collections::VecDeque;

use rig_contract::msg::{Header, ImuSample, PlantState, PositionFix, state_flags};
use rig_contract::scenario::events::{SensorFault, SensorName};
use rig_contract::scenario::{PlantConfig, Scenario};
use rig_contract::time::ns_to_s;

pub use estimator::Estimator;
use models::{ImuModel, PositionModel, TrueSample};

/// One delivered sensor message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SensorMessage {
    Imu(ImuSample),
    Fix(PositionFix),
}

/// A `sensor` event, in plant steps.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FaultWindow {
    from_step: u64,
    until_step: u64,
    name: SensorName,
    fault: SensorFault,
}

/// Which faults hold at a step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ActiveFaults {
    pub gyro_stuck: bool,
    pub accel_stuck: bool,
    pub imu_dropout: bool,
    pub position_stuck: bool,
    pub position_dropout: bool,
}

/// The sensors and the estimator of a run.
#[derive(Debug, Clone)]
pub struct SensorSuite {
    step_ns: u64,
    imu: Option<ImuModel>,
    position: Option<PositionModel>,
    estimator: Estimator,
    faults: Vec<FaultWindow>,
    imu_queue: VecDeque<(u64, ImuSample)>,
    fix_queue: VecDeque<(u64, PositionFix)>,
    imu_seq: u64,
    fix_seq: u64,
}

impl SensorSuite {
    /// The sensors of a validated scenario; `None` without `[sensors]` (or off the quadrotor).
    pub fn new(s: &Scenario) -> Option<Self> {
        let c = s.sensors.as_ref()?;
        let PlantConfig::Quadrotor(q) = &s.plant else { return None };
        let step_ns = s.plant.timing().step_ns;
        let seed = c.seed.unwrap_or(s.seed);
        let imu = c.imu.as_ref().map(|i| ImuModel::new(i, seed, step_ns));
        let position = c.position.as_ref().map(|p| PositionModel::new(&p.resolved(), seed, step_ns));
        let steps = |t_s: f64| (t_s * 1e9 / step_ns as f64).round() as u64;
        let faults = s
            .events
            .iter()
            .filter_map(|e| {
                let f = e.sensor.as_ref()?;
                let from_step = steps(e.at_s);
                let until_step = f.duration_s.map_or(u64::MAX, |d| from_step + steps(d).max(1));
                Some(FaultWindow { from_step, until_step, name: f.name, fault: f.fault })
            })
            .collect();
        let i = &q.initial;
        let estimator = Estimator::new(
            &c.estimator,
            i.position_m,
            i.velocity_m_s,
            i.euler_rad,
            q.gravity_m_s2,
            imu.as_ref().map(|m| m.clock.period_s()),
            position.as_ref().map(|m| m.clock.period_s()),
        );
        Some(Self {
            step_ns,
            imu,
            position,
            estimator,
            faults,
            imu_queue: VecDeque::new(),
            fix_queue: VecDeque::new(),
            imu_seq: 0,
            fix_seq: 0,
        })
    }

    pub fn has_imu(&self) -> bool {
        self.imu.is_some()
    }

    pub fn has_position(&self) -> bool {
        self.position.is_some()
    }

    /// The faults in effect at plant step `k`.
    pub fn faults_at(&self, k: u64) -> ActiveFaults {
        let mut a = ActiveFaults::default();
        for w in self.faults.iter().filter(|w| (w.from_step..w.until_step).contains(&k)) {
            let stuck = w.fault == SensorFault::Stuck;
            match w.name {
                SensorName::Imu if stuck => (a.gyro_stuck, a.accel_stuck) = (true, true),
                SensorName::Imu => a.imu_dropout = true,
                SensorName::Gyro if stuck => a.gyro_stuck = true,
                SensorName::Accel if stuck => a.accel_stuck = true,
                // A gyro or accelerometer alone cannot drop out of a shared sample: the IMU does.
                SensorName::Gyro | SensorName::Accel => a.imu_dropout = true,
                SensorName::Position if stuck => a.position_stuck = true,
                SensorName::Position => a.position_dropout = true,
            }
        }
        a
    }

    /// Plant step `k`: samples `truth` (the true state at `k`) for every sensor whose clock ticks,
    /// then delivers every sample due at `k` to the estimator and to `out`. `mono_time_ns` stamps
    /// the delivered messages (0 in `rig sim`).
    ///
    /// `truth` is asked for only when a sensor's clock ticks at `k` (it costs a model evaluation).
    pub fn sense(
        &mut self,
        k: u64,
        truth: impl FnOnce() -> TrueSample,
        mono_time_ns: u64,
        mut out: impl FnMut(SensorMessage),
    ) {
        let ticks = self.imu.as_ref().is_some_and(|m| m.clock.ticks(k))
            || self.position.as_ref().is_some_and(|m| m.clock.ticks(k));
        if ticks {
            let truth = truth();
            let faults = if self.faults.is_empty() { ActiveFaults::default() } else { self.faults_at(k) };
            if let Some(m) = &mut self.imu
                && let Some(sample) = m.sample(k, &truth, &faults)
            {
                self.imu_queue.push_back((k + m.clock.latency_steps, sample));
            }
            if let Some(m) = &mut self.position
                && let Some(fix) = m.sample(k, &truth, &faults)
            {
                self.fix_queue.push_back((k + m.clock.latency_steps, fix));
            }
        }
        if self.imu.is_none() {
            self.estimator.coast(k, ns_to_s(self.step_ns));
        }
        let header = |seq: &mut u64| {
            let h = Header { seq: *seq, sim_time_ns: k * self.step_ns, mono_time_ns };
            *seq += 1;
            h
        };
        while self.imu_queue.front().is_some_and(|(due, _)| *due <= k) {
            let (_, mut s) = self.imu_queue.pop_front().expect("checked");
            s.header = header(&mut self.imu_seq);
            self.estimator.imu(&s);
            out(SensorMessage::Imu(s));
        }
        while self.fix_queue.front().is_some_and(|(due, _)| *due <= k) {
            let (_, mut f) = self.fix_queue.pop_front().expect("checked");
            f.header = header(&mut self.fix_seq);
            self.estimator.fix(&f);
            out(SensorMessage::Fix(f));
        }
    }

    /// The estimate as a state message: `truth` (the true state's message of this step) with
    /// what the sensors estimate in place of the true values, flagged [`state_flags::ESTIMATED`].
    pub fn estimate(&self, truth: &PlantState) -> PlantState {
        let mut m = *truth;
        m.flags |= state_flags::ESTIMATED;
        if self.imu.is_some() {
            m.attitude_wxyz = self.estimator.attitude_wxyz();
            m.euler_rad = self.estimator.euler_rad();
            m.body_rate_rad_s = self.estimator.body_rate_rad_s();
        }
        if self.position.is_some() {
            m.position_m = self.estimator.position_m();
            m.velocity_m_s = self.estimator.velocity_m_s();
        }
        m
    }

    pub fn estimator(&self) -> &Estimator {
        &self.estimator
    }
}
