//! The explicit schedule as the simulation applies it.

use crate::common::*;
use rig_contract::msg::RotorCommand;
use rig_plant::Plant;

#[test]
fn commands_take_effect_at_the_step_of_their_state_by_default() {
    let mut s = preset("default");
    s.duration_s = 0.5;
    let (rec, _, _) = fly(&s);
    assert_eq!(rec.commands.len(), 500, "1 kHz for 0.5 s");
    assert_eq!(rec.actuations.len(), rec.commands.len());
    for a in &rec.actuations {
        assert_eq!(a.effect_step, a.source_state_step);
        assert_eq!(a.latency_ns, 0);
    }
    // Every state names the command in effect and when it took effect.
    for st in rec.states.iter().skip(1) {
        let cmd = &rec.commands[st.cmd_seq as usize];
        assert_eq!(st.cmd_effect_step, cmd.source_state_sim_time_ns / 100_000);
    }
}

#[test]
fn actuation_delay_moves_the_effect_step() {
    let mut s = preset("default");
    s.duration_s = 0.5;
    s.schedule.actuation_delay_steps = 7;
    let (rec, _, _) = fly(&s);
    for a in &rec.actuations {
        assert_eq!(a.effect_step, a.source_state_step + 7);
        assert_eq!(a.latency_ns, 700_000);
    }
    // A delay changes the trajectory (the thesis's ideal is delay 0).
    let mut ideal = s.clone();
    ideal.schedule.actuation_delay_steps = 0;
    let (rec0, _, _) = fly(&ideal);
    assert_ne!(rec0.states.last().unwrap().euler_rad, rec.states.last().unwrap().euler_rad);
}

#[test]
fn position_runs_first_and_attitude_uses_the_fresh_setpoint() {
    let mut s = preset("default");
    s.duration_s = 0.2;
    let (rec, _, _) = fly(&s);
    // At every 100 Hz release, the 1 kHz command of the same step used the setpoint of that step.
    for sp in &rec.setpoints {
        let cmd = rec.commands.iter().find(|c| c.header.sim_time_ns == sp.header.sim_time_ns).unwrap();
        assert_eq!(cmd.setpoint_seq, sp.header.seq);
    }
    assert_eq!(rec.setpoints.len(), 20);
}

#[test]
fn a_non_finite_command_never_reaches_the_physics() {
    let s = preset("default");
    let mut plant = Plant::new(&s);
    let good = RotorCommand { rotor_rpm: [5000.0; 4], wrench_demand: [10.0, 0.0, 0.0, 0.0], ..Default::default() };
    plant.apply(&good, 0).unwrap();
    let mut bad = good;
    bad.header.seq = 1;
    bad.rotor_rpm[2] = f64::NAN;
    assert!(plant.apply(&bad, 1).is_err());
    for k in 0..1000 {
        plant.step(k);
    }
    let st = plant.state_msg(1000, Default::default());
    assert!(plant.is_finite());
    assert_eq!(st.cmd_seq, 0, "the last good command stays in effect");
    assert_ne!(st.flags & rig_contract::msg::state_flags::INPUT_REJECTED, 0);
    assert_eq!(plant.rejected_commands(), 1);
}
