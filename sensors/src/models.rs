//! The sensors: what each reads of the true state, with its noise, bias and clock.

use rig_contract::angle::wrap;
use rig_contract::msg::{ImuSample, PositionFix, sensor_flags};
use rig_contract::rng;
use rig_contract::scenario::sensors::{ImuConfig, PositionSensor};

use crate::ActiveFaults;

/// What the sensors can see of the true state at one plant step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrueSample {
    pub body_rate_rad_s: [f64; 3],
    /// Specific force, body frame (see `rig_plant::quadrotor::Quadrotor::specific_force_body`).
    pub specific_force_body_m_s2: [f64; 3],
    pub position_m: [f64; 3],
    pub yaw_rad: f64,
}

/// Random streams of the sensors (`rng::stream::SENSORS + offset`; the axes of a sample are
/// consecutive draws of one stream).
mod stream {
    pub const GYRO_NOISE: u64 = 0;
    pub const GYRO_WALK: u64 = 3;
    pub const ACCEL_NOISE: u64 = 6;
    pub const ACCEL_WALK: u64 = 9;
    pub const POSITION_NOISE: u64 = 12;
    pub const POSITION_WALK: u64 = 15;
    pub const HEADING_NOISE: u64 = 18;
}

fn normal(seed: u64, offset: u64, n: u64) -> f64 {
    rng::normal(seed, rng::stream::SENSORS + offset, n)
}

/// The three axes of one sample from one generator (the sensors' hot path).
fn normal3(seed: u64, offset: u64, n: u64) -> [f64; 3] {
    rng::normals::<3>(seed, rng::stream::SENSORS + offset, n)
}

/// Three axes of white noise plus a random-walk bias.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Channel3 {
    noise_std: f64,
    walk_per_sample: f64,
    bias: [f64; 3],
    noise_stream: u64,
    walk_stream: u64,
}

impl Channel3 {
    /// The next reading of `truth`, sample `n`.
    fn read(&mut self, seed: u64, n: u64, truth: [f64; 3]) -> [f64; 3] {
        let walk = if self.walk_per_sample > 0.0 { normal3(seed, self.walk_stream, n) } else { [0.0; 3] };
        let noise = if self.noise_std > 0.0 { normal3(seed, self.noise_stream, n) } else { [0.0; 3] };
        let mut out = truth;
        for a in 0..3 {
            self.bias[a] += self.walk_per_sample * walk[a];
            out[a] += self.bias[a] + self.noise_std * noise[a];
        }
        out
    }
}

/// A sensor's sample clock on the plant's steps: it ticks every `period_steps` and delivers each
/// sample `latency_steps` after it measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleClock {
    pub period_steps: u64,
    pub latency_steps: u64,
    step_ns: u64,
}

impl SampleClock {
    fn new(rate_hz: u32, latency_s: f64, step_ns: u64) -> Self {
        let period_ns = 1_000_000_000 / u64::from(rate_hz);
        Self {
            period_steps: period_ns / step_ns,
            latency_steps: (latency_s * 1e9 / step_ns as f64).round() as u64,
            step_ns,
        }
    }

    pub fn period_s(&self) -> f64 {
        (self.period_steps * self.step_ns) as f64 * 1e-9
    }

    /// Whether the clock ticks at plant step `k`.
    pub fn ticks(&self, k: u64) -> bool {
        k.is_multiple_of(self.period_steps)
    }

    /// The index of the sample measured at a ticking step `k`.
    fn sample_index(&self, k: u64) -> u64 {
        k / self.period_steps
    }
}

/// Gyro and accelerometer on one sample clock.
#[derive(Debug, Clone)]
pub struct ImuModel {
    seed: u64,
    pub clock: SampleClock,
    gyro: Channel3,
    accel: Channel3,
    last: Option<ImuSample>,
}

impl ImuModel {
    pub fn new(c: &ImuConfig, seed: u64, step_ns: u64) -> Self {
        let clock = SampleClock::new(c.rate_hz, c.latency_s, step_ns);
        let dt_s = clock.period_s();
        Self {
            seed,
            clock,
            gyro: Channel3 {
                noise_std: c.gyro.noise_std_rad_s,
                walk_per_sample: c.gyro.bias_walk_rad_s_per_sqrt_s * dt_s.sqrt(),
                bias: c.gyro.bias_rad_s,
                noise_stream: stream::GYRO_NOISE,
                walk_stream: stream::GYRO_WALK,
            },
            accel: Channel3 {
                noise_std: c.accel.noise_std_m_s2,
                walk_per_sample: c.accel.bias_walk_m_s2_per_sqrt_s * dt_s.sqrt(),
                bias: c.accel.bias_m_s2,
                noise_stream: stream::ACCEL_NOISE,
                walk_stream: stream::ACCEL_WALK,
            },
            last: None,
        }
    }

    /// The true gyro and accelerometer biases now.
    pub fn bias(&self) -> ([f64; 3], [f64; 3]) {
        (self.gyro.bias, self.accel.bias)
    }

    /// The sample measured at plant step `k`, if the clock ticks there and the IMU delivers.
    /// The biases walk on every tick, dropped or stuck, as a real sensor's do.
    pub fn sample(&mut self, k: u64, truth: &TrueSample, faults: &ActiveFaults) -> Option<ImuSample> {
        if !self.clock.ticks(k) {
            return None;
        }
        let n = self.clock.sample_index(k);
        let mut s = ImuSample {
            measured_step: k,
            gyro_rad_s: self.gyro.read(self.seed, n, truth.body_rate_rad_s),
            accel_m_s2: self.accel.read(self.seed, n, truth.specific_force_body_m_s2),
            ..Default::default()
        };
        if let Some(last) = &self.last {
            if faults.gyro_stuck {
                s.gyro_rad_s = last.gyro_rad_s;
                s.flags |= sensor_flags::GYRO_STUCK;
            }
            if faults.accel_stuck {
                s.accel_m_s2 = last.accel_m_s2;
                s.flags |= sensor_flags::ACCEL_STUCK;
            }
        }
        if faults.imu_dropout {
            return None;
        }
        self.last = Some(s);
        Some(s)
    }
}

/// Motion capture or GPS.
#[derive(Debug, Clone)]
pub struct PositionModel {
    seed: u64,
    pub clock: SampleClock,
    noise_std_m: [f64; 3],
    walk_per_sample: f64,
    bias_m: [f64; 3],
    heading_noise_std_rad: Option<f64>,
    last: Option<PositionFix>,
}

impl PositionModel {
    pub fn new(c: &PositionSensor, seed: u64, step_ns: u64) -> Self {
        let clock = SampleClock::new(c.rate_hz, c.latency_s, step_ns);
        let dt_s = clock.period_s();
        Self {
            seed,
            clock,
            noise_std_m: c.noise_std_m,
            walk_per_sample: c.bias_walk_m_per_sqrt_s * dt_s.sqrt(),
            bias_m: [0.0; 3],
            heading_noise_std_rad: c.heading_noise_std_rad,
            last: None,
        }
    }

    /// The fix measured at plant step `k`, if the clock ticks there and the sensor delivers.
    pub fn sample(&mut self, k: u64, truth: &TrueSample, faults: &ActiveFaults) -> Option<PositionFix> {
        if !self.clock.ticks(k) {
            return None;
        }
        let n = self.clock.sample_index(k);
        let walk = if self.walk_per_sample > 0.0 { normal3(self.seed, stream::POSITION_WALK, n) } else { [0.0; 3] };
        let noise = normal3(self.seed, stream::POSITION_NOISE, n);
        let mut position_m = truth.position_m;
        for a in 0..3 {
            self.bias_m[a] += self.walk_per_sample * walk[a];
            position_m[a] += self.bias_m[a] + self.noise_std_m[a] * noise[a];
        }
        let mut f = PositionFix { measured_step: k, position_m, ..Default::default() };
        if let Some(std) = self.heading_noise_std_rad {
            let noise = if std > 0.0 { std * normal(self.seed, stream::HEADING_NOISE, n) } else { 0.0 };
            f.yaw_rad = wrap(truth.yaw_rad + noise);
            f.flags |= sensor_flags::HAS_HEADING;
        }
        if faults.position_stuck
            && let Some(last) = &self.last
        {
            f = PositionFix { measured_step: k, flags: last.flags | sensor_flags::POSITION_STUCK, ..*last };
        }
        if faults.position_dropout {
            return None;
        }
        self.last = Some(f);
        Some(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bias_walk_spreads_as_the_square_root_of_time() {
        // 200 seeds x 10 s of a 0.01 rad/s/sqrt(s) walk: the spread after t is 0.01 sqrt(t).
        let c = ImuConfig {
            rate_hz: 1000,
            latency_s: 0.0,
            gyro: rig_contract::scenario::sensors::GyroConfig {
                bias_walk_rad_s_per_sqrt_s: 0.01,
                ..Default::default()
            },
            accel: Default::default(),
        };
        let mut finals = vec![];
        for seed in 0..200 {
            let mut m = ImuModel::new(&c, seed, 100_000);
            for n in 0..10_000u64 {
                m.sample(n * 10, &TrueSample::default(), &ActiveFaults::default());
            }
            finals.push(m.bias().0[0]);
        }
        let std = (finals.iter().map(|b| b * b).sum::<f64>() / finals.len() as f64).sqrt();
        assert!((std - 0.01 * 10f64.sqrt()).abs() < 0.006, "spread {std}");
    }
}
