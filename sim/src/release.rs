//! Lockstep releases told to a loop: the plant turns each release of the explicit schedule into
//! a [`LoopRelease`] (which state to read, which setpoint is in effect, which sequence number to
//! answer), so a loop the rig does not run follows the schedule without computing it
//! (docs/contract.md section 7). Pure: the plant publishes what this returns.

use std::collections::VecDeque;

use rig_contract::msg::{Header, LoopRelease, NO_SEQ, Role, release_flags};

use crate::schedule::{LoopId, Release};

/// Numbers each loop's releases and tracks, as the attitude loop does, which setpoint is in
/// effect at each of its releases.
#[derive(Debug, Clone)]
pub struct Releaser {
    step_ns: u64,
    publish_every: u64,
    /// Releases told so far, per loop (index `LoopId as usize`): the next answer's seq.
    told: [u64; 2],
    /// Setpoints released but not yet in effect: `(effect step, seq)`, in release order.
    pending: VecDeque<(u64, u64)>,
    /// The setpoint in effect; [`NO_SEQ`] before the first.
    setpoint_seq: u64,
}

impl Releaser {
    /// `publish_every`: plant steps per published state (the plant period over the step).
    pub fn new(step_ns: u64, publish_every: u64) -> Self {
        Self {
            step_ns,
            publish_every: publish_every.max(1),
            told: [0; 2],
            pending: VecDeque::new(),
            setpoint_seq: NO_SEQ,
        }
    }

    /// Plant steps per published state.
    pub fn publish_every(&self) -> u64 {
        self.publish_every
    }

    /// The message for `r`, the next release of its loop; call for every release in schedule
    /// order (position releases before the attitude releases they feed, as the schedule gives them).
    pub fn tell(&mut self, r: &Release, mono_time_ns: u64) -> LoopRelease {
        let i = r.loop_id as usize;
        let seq = self.told[i];
        self.told[i] += 1;
        let (role, setpoint_seq) = match r.loop_id {
            LoopId::Position => {
                if let Some(e) = r.effect_step {
                    self.pending.push_back((e, seq));
                }
                (Role::Position, NO_SEQ)
            }
            LoopId::Attitude => {
                // As `AttitudeNode::run_at`: every setpoint whose effect step has come is visible.
                while let Some(&(e, sp)) = self.pending.front()
                    && e <= r.step
                {
                    self.setpoint_seq = sp;
                    self.pending.pop_front();
                }
                (Role::Attitude, self.setpoint_seq)
            }
        };
        LoopRelease {
            header: Header { seq, sim_time_ns: r.step * self.step_ns, mono_time_ns },
            answer_seq: seq,
            // States are published every `publish_every` steps from 0, numbered from 0: the
            // newest at or before the input step.
            state_seq: r.input_step / self.publish_every,
            setpoint_seq,
            step: r.step,
            input_step: r.input_step,
            effect_step: r.effect_step.unwrap_or(NO_SEQ),
            flags: 0,
            role: role as u32,
        }
    }

    /// The message that ends `loop_id`'s releases.
    pub fn end(&self, loop_id: LoopId, step: u64, mono_time_ns: u64) -> LoopRelease {
        let role = match loop_id {
            LoopId::Position => Role::Position,
            LoopId::Attitude => Role::Attitude,
        };
        LoopRelease {
            header: Header { seq: self.told[loop_id as usize], sim_time_ns: step * self.step_ns, mono_time_ns },
            answer_seq: NO_SEQ,
            state_seq: NO_SEQ,
            setpoint_seq: NO_SEQ,
            step,
            input_step: NO_SEQ,
            effect_step: NO_SEQ,
            flags: release_flags::END,
            role: role as u32,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nodes::{AttitudeNode, PositionNode};
    use crate::schedule::{FaultSchedule, Schedule};
    use rig_contract::msg::PlantState;
    use rig_contract::scenario::Scenario;

    fn scenario(noise: &str) -> Scenario {
        let text = format!("{}\n{noise}", include_str!("../../scenarios/default.toml"));
        let mut s = Scenario::from_toml(&text, "default").unwrap();
        s.duration_s = 2.0;
        s
    }

    /// What the rig's own lockstep attitude loop does with the schedule, against what the
    /// releases tell an external one: the same state, the same setpoint, the same numbering.
    fn check_against_the_nodes(s: &Scenario) -> (u64, u64) {
        let t = s.timing();
        let every = t.plant_period_ns / t.step_ns;
        let mut schedule = FaultSchedule::new(s);
        let mut releaser = Releaser::new(t.step_ns, every);
        let mut attitude = AttitudeNode::new(s);
        let mut position = PositionNode::new(s).unwrap();
        // A state per plant period; the laws' outputs are not the point, their bookkeeping is.
        let state_of = |k: u64| PlantState {
            header: Header { seq: k / every, sim_time_ns: k * t.step_ns, mono_time_ns: 0 },
            step: k,
            attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        };
        let (mut stale, mut dropped) = (0, 0);
        let mut releases = vec![];
        for k in (0..t.duration_ns / t.step_ns).step_by(every as usize) {
            schedule.releases_of_period(k, every, &mut releases);
            for r in &releases {
                let told = releaser.tell(r, 0);
                assert_eq!(told.state_seq, state_of(r.input_step).header.seq, "{r:?}");
                assert_eq!(told.effect_step, r.effect_step.unwrap_or(NO_SEQ));
                stale += u64::from(r.input_step != r.step);
                dropped += u64::from(r.effect_step.is_none());
                match r.loop_id {
                    LoopId::Position => {
                        let out = position.run(&state_of(r.input_step), 0);
                        assert_eq!(told.answer_seq, out.setpoint.header.seq);
                        if let Some(e) = r.effect_step {
                            attitude.offer_setpoint(out.setpoint, e);
                        }
                    }
                    LoopId::Attitude => {
                        let out = attitude.run_at(&state_of(r.input_step), r.step, 0);
                        assert_eq!(told.answer_seq, out.command.header.seq, "{r:?}");
                        assert_eq!(told.setpoint_seq, out.command.setpoint_seq, "{r:?}");
                    }
                }
            }
        }
        let end = releaser.end(LoopId::Attitude, 20_000, 0);
        assert_eq!(end.flags, release_flags::END);
        assert_eq!(end.answer_seq, NO_SEQ);
        (stale, dropped)
    }

    #[test]
    fn releases_name_what_the_rigs_own_loops_read_and_answer() {
        assert_eq!(check_against_the_nodes(&scenario("")), (0, 0));
    }

    #[test]
    fn injected_faults_reach_the_releases() {
        // Drops, stale inputs and delays in both loops: every release still names what the
        // rig's own loop would have read and answered.
        let (stale, dropped) = check_against_the_nodes(&scenario(
            r#"
[noise.attitude.drop]
pattern = { probability = 0.1 }
[noise.attitude.stale_input]
cycles = 2
pattern = { probability = 0.2 }
[noise.attitude.compute_delay]
delay = { exponential = { mean_us = 400 } }
pattern = { probability = 0.3 }
[noise.position.drop]
pattern = { probability = 0.2 }
[noise.position.compute_delay]
delay = { exponential = { mean_us = 6000 } }
pattern = { probability = 0.5 }
[rig.position]
miss = "skip"
"#,
        ));
        assert!(stale > 50, "stale {stale}, dropped {dropped}");
        eprintln!("stale {stale}, dropped {dropped}");
    }
}
