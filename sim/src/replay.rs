//! Timing replay in bounded memory: the schedule a recorded run actually had, built while the
//! simulation flies it, from the log's messages in log order, with a bounded look-ahead.
//!
//! Every command becomes an attitude release at the step of the state it was computed from (or
//! at the release before it, a step after it when it uses a newer setpoint, or after the setpoint
//! it used; never after the step it took effect), taking effect at the step the plant recorded
//! for it (never, for one the plant never applied); every setpoint becomes a
//! position release at its state's step, visible from the first command that used it. Position
//! releases come first within a step. All of that is local in time: a command's effect comes a
//! few steps after it ran, a setpoint's visibility from the next commands. So a release is built
//! once the log has been read [`LOOK_AHEAD_S`] past its input, and emitted once the log has been
//! read twice that past its step; what is older than four look-aheads is forgotten.
//!
//! A log whose messages are further out of order than that cannot be replayed exactly from there
//! on: the schedule then ends at that step and says why ([`Schedule::end`]), instead of flying on.

use std::collections::{BTreeMap, HashMap, VecDeque};

use rig_contract::msg::NO_SEQ;

use crate::schedule::{LoopId, Release, Schedule};

/// How far past a release's input the log is read before the release is built, s of sim time.
pub const LOOK_AHEAD_S: f64 = 2.0;

/// What the replay needs of one logged message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Recorded {
    State {
        seq: u64,
        step: u64,
    },
    /// A rotor command: its sequence, the step of the state it was computed from, the setpoint it used.
    Command {
        seq: u64,
        input_step: u64,
        setpoint_seq: u64,
    },
    /// A command applied by the plant at `effect_step`.
    Actuation {
        cmd_seq: u64,
        effect_step: u64,
    },
    /// A setpoint: its sequence, the state it was computed from, and that state's step as its
    /// stamp says (for the look-ahead only).
    Setpoint {
        seq: u64,
        source_state_seq: u64,
        stamp_step: u64,
    },
}

#[derive(Debug, Clone, Copy)]
struct Command {
    seq: u64,
    input_step: u64,
    setpoint_seq: u64,
}

#[derive(Debug, Clone, Copy)]
struct Setpoint {
    seq: u64,
    source_state_seq: u64,
    stamp_step: u64,
}

/// A position release whose setpoint no command has used yet.
#[derive(Debug, Clone, Copy)]
struct Unresolved {
    seq: u64,
    index: u64,
    release: Release,
}

/// A map from sequence numbers that forgets entries older (in steps) than a horizon, and knows
/// which sequence numbers it forgot.
#[derive(Debug, Default)]
struct Window {
    values: HashMap<u64, u64>,
    order: VecDeque<(u64, u64)>,
    /// The highest sequence forgotten: a miss at or below it may be a forgotten entry.
    forgotten_through: Option<u64>,
}

impl Window {
    fn insert(&mut self, key: u64, value: u64, at_step: u64) {
        self.values.insert(key, value);
        self.order.push_back((at_step, key));
    }

    fn forget_before(&mut self, step: u64) {
        while let Some(&(at, key)) = self.order.front() {
            if at >= step {
                break;
            }
            self.order.pop_front();
            self.values.remove(&key);
            self.forgotten_through = self.forgotten_through.max(Some(key));
        }
    }

    /// `Err` when the answer may have been forgotten.
    fn get(&self, key: u64) -> Result<Option<u64>, ()> {
        match self.values.get(&key) {
            Some(v) => Ok(Some(*v)),
            None if self.forgotten_through.is_some_and(|f| key <= f) => Err(()),
            None => Ok(None),
        }
    }
}

/// The recorded schedule of a log, built lazily from its messages (see the module's text).
pub struct ReplaySchedule<I> {
    messages: I,
    look_ahead: u64,
    exhausted: bool,
    /// The newest state step read.
    latest: Option<u64>,
    states: Window,
    effects: Window,
    /// Setpoint sequence -> its source state's sequence.
    setpoint_sources: Window,
    commands: VecDeque<Command>,
    setpoints: VecDeque<Setpoint>,
    /// Attitude releases built, by command sequence (for late actuations): the effect used.
    built_effects: Window,
    /// The run step of the last command built, and the setpoint it used.
    last_attitude_run: Option<(u64, u64)>,
    last_position_run: u64,
    /// `(setpoint seq, run)` each time the highest setpoint used by the commands so far rose.
    first_users: VecDeque<(u64, u64)>,
    forgotten_users_through: Option<u64>,
    /// Position releases waiting for the first command that used their setpoint.
    unresolved: Vec<Unresolved>,
    /// Built releases by `(step, attitude?, order within the loop)`.
    ready: BTreeMap<(u64, bool, u64), Release>,
    counts: [u64; 2],
    /// The last step released.
    released_through: Option<u64>,
    history: u64,
    end: Option<(u64, String)>,
}

impl<I: Iterator<Item = Result<Recorded, String>>> ReplaySchedule<I> {
    /// The schedule of `messages` (in log order), on a plant of `step_ns`.
    pub fn new(messages: I, step_ns: u64) -> Self {
        Self::with_look_ahead(messages, (LOOK_AHEAD_S * 1e9) as u64 / step_ns.max(1))
    }

    /// With the look-ahead in plant steps (tests use a short one).
    pub fn with_look_ahead(messages: I, look_ahead_steps: u64) -> Self {
        Self {
            messages,
            look_ahead: look_ahead_steps.max(1),
            exhausted: false,
            latest: None,
            states: Window::default(),
            effects: Window::default(),
            setpoint_sources: Window::default(),
            commands: VecDeque::new(),
            setpoints: VecDeque::new(),
            built_effects: Window::default(),
            last_attitude_run: None,
            last_position_run: 0,
            first_users: VecDeque::new(),
            forgotten_users_through: None,
            unresolved: Vec::new(),
            ready: BTreeMap::new(),
            counts: [0, 0],
            released_through: None,
            history: 0,
            end: None,
        }
    }

    fn fail(&mut self, why: String) {
        if self.end.is_none() {
            let at = self.released_through.map_or(0, |s| s + 1);
            self.end = Some((at, why));
        }
    }

    /// Reads one message; `false` at the end of the log.
    fn read_one(&mut self) -> bool {
        let Some(m) = self.messages.next() else {
            self.exhausted = true;
            return false;
        };
        let latest = self.latest.unwrap_or(0);
        match m {
            Err(e) => {
                self.fail(format!("the log cannot be read further: {e}"));
                self.exhausted = true;
                return false;
            }
            Ok(Recorded::State { seq, step }) => {
                self.states.insert(seq, step, step);
                self.latest = self.latest.max(Some(step));
            }
            Ok(Recorded::Actuation { cmd_seq, effect_step }) => {
                if let Ok(Some(used)) = self.built_effects.get(cmd_seq)
                    && used != effect_step
                {
                    self.fail(format!(
                        "command #{cmd_seq}'s actuation comes more than {} s after its command in the log",
                        LOOK_AHEAD_S
                    ));
                }
                self.effects.insert(cmd_seq, effect_step, latest);
            }
            Ok(Recorded::Command { seq, input_step, setpoint_seq }) => {
                self.commands.push_back(Command { seq, input_step, setpoint_seq });
            }
            Ok(Recorded::Setpoint { seq, source_state_seq, stamp_step }) => {
                self.setpoint_sources.insert(seq, source_state_seq, latest);
                self.setpoints.push_back(Setpoint { seq, source_state_seq, stamp_step });
            }
        }
        true
    }

    /// Whether the log has been read `steps` past `step`.
    fn read_past(&self, step: u64, steps: u64) -> bool {
        self.exhausted || self.latest.is_some_and(|l| l >= step.saturating_add(steps))
    }

    fn state_step(&mut self, seq: u64) -> Option<u64> {
        match self.states.get(seq) {
            Ok(v) => v,
            Err(()) => {
                self.fail(format!("state #{seq} is needed more than {} s after it was logged", 4.0 * LOOK_AHEAD_S));
                None
            }
        }
    }

    /// Builds the releases of every command and setpoint the log has been read far enough past.
    fn build(&mut self) {
        while let Some(&c) = self.commands.front() {
            if !self.read_past(c.input_step, self.look_ahead) {
                break;
            }
            self.commands.pop_front();
            self.build_command(c);
        }
        while let Some(&sp) = self.setpoints.front() {
            if !self.read_past(sp.stamp_step, self.look_ahead) {
                break;
            }
            self.setpoints.pop_front();
            self.build_setpoint(sp);
        }
        if let Some(latest) = self.latest {
            let horizon = latest.saturating_sub(4 * self.look_ahead);
            for w in [&mut self.states, &mut self.effects, &mut self.setpoint_sources, &mut self.built_effects] {
                w.forget_before(horizon);
            }
            while self.first_users.len() > 1 && self.first_users[1].1 < horizon {
                let (seq, _) = self.first_users.pop_front().expect("two");
                self.forgotten_users_through = Some(seq);
            }
        }
    }

    /// Queues `r`, the `index`-th release of its loop in log order.
    fn push_ready(&mut self, r: Release, index: u64) {
        if self.released_through.is_some_and(|t| r.step <= t) {
            let what = if r.loop_id == LoopId::Attitude { "a command" } else { "a setpoint" };
            self.fail(format!(
                "{what} of step {} comes more than {} s late in the log: the replay cannot place it",
                r.step, LOOK_AHEAD_S
            ));
            return;
        }
        self.history = self.history.max(r.step.saturating_sub(r.input_step));
        self.ready.insert((r.step, r.loop_id == LoopId::Attitude, index), r);
    }

    fn next_index(&mut self, loop_id: LoopId) -> u64 {
        let n = &mut self.counts[usize::from(loop_id == LoopId::Attitude)];
        *n += 1;
        *n - 1
    }

    fn build_command(&mut self, c: Command) {
        let effect_step = match self.effects.get(c.seq) {
            Ok(e) => e,
            Err(()) => {
                self.fail(format!("command #{}'s actuation is further back than the look-ahead", c.seq));
                None
            }
        };
        // Commands run in their order (never before the one before: the law's state and the
        // commands' numbers follow that order), after the position release of the setpoint they
        // used, and no later than they took effect. A command that uses a newer setpoint than the
        // one before runs a step after it: that run step is what makes the setpoint visible, and
        // the one before must not see it. Several commands on one setpoint may share a step (a
        // late loop catching up on one state): spreading them a step apart could push one past
        // the effect step of a later command, which would then run before them.
        let floor = self.last_attitude_run.map(|(l, sp)| if c.setpoint_seq == sp { l } else { l + 1 });
        let mut run = floor.map_or(c.input_step, |f| c.input_step.max(f));
        let source = match self.setpoint_sources.get(c.setpoint_seq) {
            Ok(s) => s,
            Err(()) => {
                self.fail(format!("setpoint #{} is needed too long after it was logged", c.setpoint_seq));
                None
            }
        };
        if let Some(sp_step) = source.and_then(|s| self.state_step(s)) {
            run = run.max(sp_step);
        }
        if let Some(e) = effect_step {
            if floor.is_some_and(|f| e < f) {
                // Only when more setpoints changed in a row than steps separate the commands'
                // state from this one's effect: no run step is both in order and in time.
                self.fail(format!(
                    "command #{} took effect at step {e}, before it can run after the commands before it",
                    c.seq
                ));
            }
            run = run.min(e);
        }
        self.last_attitude_run = Some((run, c.setpoint_seq));
        self.built_effects.insert(c.seq, effect_step.unwrap_or(u64::MAX), self.latest.unwrap_or(0));
        if c.setpoint_seq != NO_SEQ && self.first_users.back().is_none_or(|&(s, _)| c.setpoint_seq > s) {
            self.first_users.push_back((c.setpoint_seq, run));
            // Setpoints waiting for a user: this is the first command with a setpoint this new.
            let mut i = 0;
            while i < self.unresolved.len() {
                if self.unresolved[i].seq <= c.setpoint_seq {
                    let u = self.unresolved.swap_remove(i);
                    self.push_ready(Release { effect_step: Some(run), ..u.release }, u.index);
                } else {
                    i += 1;
                }
            }
        }
        let index = self.next_index(LoopId::Attitude);
        self.push_ready(Release { loop_id: LoopId::Attitude, step: run, input_step: c.input_step, effect_step }, index);
    }

    fn build_setpoint(&mut self, sp: Setpoint) {
        let Some(input_step) = self.state_step(sp.source_state_seq) else { return };
        self.last_position_run = input_step.max(self.last_position_run);
        let r = Release { loop_id: LoopId::Position, step: self.last_position_run, input_step, effect_step: None };
        // Visible from the run of the first command that used it (or a later setpoint).
        if self.forgotten_users_through.is_some_and(|f| sp.seq <= f) {
            self.fail(format!("setpoint #{} comes too long after the commands that used it", sp.seq));
            return;
        }
        let index = self.next_index(LoopId::Position);
        let i = self.first_users.partition_point(|&(s, _)| s < sp.seq);
        match self.first_users.get(i) {
            Some(&(_, run)) => self.push_ready(Release { effect_step: Some(run), ..r }, index),
            None => self.unresolved.push(Unresolved { seq: sp.seq, index, release: r }),
        }
    }

    /// Reads and builds until everything released at `step` is known.
    fn complete_through(&mut self, step: u64) {
        loop {
            self.build();
            let waiting = self.unresolved.iter().any(|u| u.release.step <= step);
            if self.exhausted || (self.read_past(step, 2 * self.look_ahead) && !waiting) {
                break;
            }
            self.read_one();
        }
        if self.exhausted {
            // Setpoints no command used.
            for u in std::mem::take(&mut self.unresolved) {
                self.push_ready(u.release, u.index);
            }
            if self.end.is_none() {
                let last = self.latest.unwrap_or(0);
                self.end = Some(if self.counts[1] == 0 {
                    (0, "the log has no rotor commands to replay".to_string())
                } else {
                    (last, format!("the recording ends at step {last}"))
                });
            }
        }
    }
}

impl<I: Iterator<Item = Result<Recorded, String>>> Schedule for ReplaySchedule<I> {
    fn history_steps(&self) -> u64 {
        self.history
    }

    fn releases(&mut self, step: u64, out: &mut Vec<Release>) {
        if self.end.as_ref().is_some_and(|e| step >= e.0) {
            return;
        }
        self.complete_through(step);
        if self.end.as_ref().is_some_and(|e| step >= e.0) {
            return;
        }
        while let Some(entry) = self.ready.first_entry() {
            if entry.key().0 > step {
                break;
            }
            let r = entry.remove();
            if r.step == step {
                out.push(r);
            }
        }
        self.released_through = Some(step);
    }

    fn end(&self) -> Option<(u64, String)> {
        self.end.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Simulation;
    use rig_contract::msg::*;
    use rig_contract::scenario::Scenario;
    use rig_contract::sink::MessageSink;

    /// The messages replay reads, in the order a sink saw them.
    #[derive(Default)]
    struct Messages(Vec<Recorded>);

    impl MessageSink for Messages {
        fn plant_state(&mut self, m: &PlantState) {
            self.0.push(Recorded::State { seq: m.header.seq, step: m.step });
        }
        fn rotor_command(&mut self, m: &RotorCommand) {
            self.0.push(Recorded::Command {
                seq: m.header.seq,
                input_step: m.source_state_sim_time_ns / 100_000,
                setpoint_seq: m.setpoint_seq,
            });
        }
        fn actuation(&mut self, m: &Actuation) {
            if m.effect_step != u64::MAX {
                self.0.push(Recorded::Actuation { cmd_seq: m.cmd_seq, effect_step: m.effect_step });
            }
        }
        fn attitude_setpoint(&mut self, m: &AttitudeSetpoint) {
            self.0.push(Recorded::Setpoint {
                seq: m.header.seq,
                source_state_seq: m.source_state_seq,
                stamp_step: m.header.sim_time_ns / 100_000,
            });
        }
    }

    /// The schedule as it was built before replay streamed: every message in memory, a search of
    /// all commands per setpoint. The oracle the streaming schedule must equal.
    fn whole_log_schedule(msgs: &[Recorded]) -> Vec<Release> {
        let mut state_step = HashMap::new();
        let mut effect = HashMap::new();
        let (mut commands, mut setpoints) = (vec![], vec![]);
        for m in msgs {
            match *m {
                Recorded::State { seq, step } => {
                    state_step.insert(seq, step);
                }
                Recorded::Actuation { cmd_seq, effect_step } => {
                    effect.insert(cmd_seq, effect_step);
                }
                Recorded::Command { seq, input_step, setpoint_seq } => commands.push((seq, input_step, setpoint_seq)),
                Recorded::Setpoint { seq, source_state_seq, .. } => setpoints.push((seq, source_state_seq)),
            }
        }
        let setpoint_step: HashMap<u64, u64> =
            setpoints.iter().filter_map(|&(seq, src)| Some((seq, *state_step.get(&src)?))).collect();
        let mut attitude = vec![];
        let mut last_run: Option<(u64, u64)> = None;
        for &(seq, input_step, sp) in &commands {
            let effect_step = effect.get(&seq).copied();
            let mut run = last_run.map_or(input_step, |(l, last_sp)| input_step.max(l + u64::from(sp != last_sp)));
            if let Some(s) = setpoint_step.get(&sp) {
                run = run.max(*s);
            }
            if let Some(e) = effect_step {
                run = run.min(e);
            }
            last_run = Some((run, sp));
            attitude.push(Release { loop_id: LoopId::Attitude, step: run, input_step, effect_step });
        }
        let mut releases = vec![];
        let mut last_run = 0;
        for &(seq, src) in &setpoints {
            let Some(&input_step) = state_step.get(&src) else { continue };
            last_run = input_step.max(last_run);
            let visible =
                commands.iter().zip(&attitude).find(|(c, _)| c.2 != NO_SEQ && c.2 >= seq).map(|(_, r)| r.step);
            releases.push(Release { loop_id: LoopId::Position, step: last_run, input_step, effect_step: visible });
        }
        releases.extend(attitude);
        releases.sort_by_key(|r| (r.step, r.loop_id == LoopId::Attitude));
        releases
    }

    fn streamed(msgs: Vec<Recorded>, look_ahead: u64, steps: u64) -> (Vec<Release>, Option<(u64, String)>) {
        let mut s = ReplaySchedule::with_look_ahead(msgs.into_iter().map(Ok), look_ahead);
        let mut out = vec![];
        for k in 0..=steps {
            s.releases(k, &mut out);
            if s.end().is_some_and(|e| e.0 <= k) {
                break;
            }
        }
        (out, s.end())
    }

    /// A recorder's order: it drains setpoints, states, commands, actuations in turn, every
    /// `every` messages, so a message may come before an older one of another topic.
    fn drained(msgs: &[Recorded], every: usize) -> Vec<Recorded> {
        let rank = |m: &Recorded| match m {
            Recorded::Setpoint { .. } => 0,
            Recorded::State { .. } => 1,
            Recorded::Command { .. } => 2,
            Recorded::Actuation { .. } => 3,
        };
        msgs.chunks(every)
            .flat_map(|c| {
                let mut c = c.to_vec();
                c.sort_by_key(rank);
                c
            })
            .collect()
    }

    fn flown(extra: &str, duration_s: f64) -> Vec<Recorded> {
        let src = format!("{}\n{extra}", include_str!("../../scenarios/default.toml"));
        let mut s = Scenario::from_toml(&src, "x").unwrap();
        s.duration_s = duration_s;
        let mut m = Messages::default();
        Simulation::new(&s).run(&mut m);
        m.0
    }

    #[test]
    fn the_streamed_schedule_equals_the_whole_log_one() {
        let cases = [
            ("", 1),
            (
                "[noise.attitude.compute_delay]\ndelay = { exponential = { mean_us = 700 } }\npattern = { probability = 0.3 }\n",
                7,
            ),
            (
                "[noise.attitude.drop]\npattern = { periodic = { every_ms = 10, length_ms = 3 } }\n[noise.position.stale_input]\ncycles = 3\n",
                13,
            ),
            (
                "[rig.attitude]\nmiss = \"skip\"\n[noise.attitude.publication_delay]\ndelay = { fixed = { us = 2500 } }\n",
                29,
            ),
        ];
        for (extra, every) in cases {
            let msgs = drained(&flown(extra, 3.0), every);
            let want = whole_log_schedule(&msgs);
            assert!(want.len() > 1000, "{extra}: {}", want.len());
            // A short look-ahead (50 ms) still holds everything a release needs.
            let (got, end) = streamed(msgs, 500, 30_000);
            assert_eq!(got, want, "{extra}");
            assert_eq!(end.map(|e| e.0), Some(30_000), "{extra}");
        }
    }

    #[test]
    fn a_cut_log_ends_the_schedule_at_its_last_state() {
        let msgs = flown("", 1.0);
        let cut = msgs.len() / 2;
        let last = msgs[..cut]
            .iter()
            .filter_map(|m| if let Recorded::State { step, .. } = m { Some(*step) } else { None })
            .max();
        let (_, end) = streamed(msgs[..cut].to_vec(), 500, 10_000);
        let (at, why) = end.unwrap();
        assert_eq!(Some(at), last);
        assert!(why.contains("recording ends"), "{why}");
    }

    #[test]
    fn messages_further_out_of_order_than_the_look_ahead_end_the_schedule_there() {
        let mut msgs = flown("", 1.0);
        // Move one actuation 0.3 s later in the log: beyond a 0.1 s look-ahead.
        let i = msgs.iter().position(|m| matches!(m, Recorded::Actuation { cmd_seq: 200, .. })).unwrap();
        let a = msgs.remove(i);
        let later = msgs.iter().position(|m| matches!(m, Recorded::State { step: 5000, .. })).unwrap();
        msgs.insert(later, a);
        let (_, end) = streamed(msgs.clone(), 1000, 10_000);
        let (at, why) = end.unwrap();
        assert!(at < 5000 && why.contains("actuation"), "{at}: {why}");
        // A look-ahead longer than the displacement replays it as the whole log does.
        let (got, _) = streamed(msgs.clone(), 5000, 10_000);
        assert_eq!(got, whole_log_schedule(&msgs));
    }

    #[test]
    fn a_log_without_commands_has_nothing_to_replay() {
        let msgs: Vec<_> = flown("", 0.2).into_iter().filter(|m| matches!(m, Recorded::State { .. })).collect();
        let (got, end) = streamed(msgs, 500, 2000);
        assert!(got.is_empty());
        assert_eq!(end.unwrap(), (0, "the log has no rotor commands to replay".to_string()));
    }

    /// A realtime run as the processes fly it, in µs of wall time: the plant drains the commands
    /// that arrived and publishes state `10 n` at `plant_at(n)` (1 ms periods of ten 0.1 ms steps,
    /// late while it stalls), applying only the newest command drained; the attitude loop runs
    /// late after a slow cycle (run late), on the newest state (or a stale one) and the newest
    /// setpoint; the position loop makes setpoint `i` from state `100 i`. `cycle(c)` says what
    /// cycle `c` of the attitude loop suffered: (dropped, stale cycles, compute delay in µs).
    /// Returns the log (messages in the order they were published) and what the plant applied.
    fn realtime_log(
        duration_ms: u64,
        plant_at: impl Fn(u64) -> u64,
        cycle: impl Fn(u64) -> (bool, usize, u64),
    ) -> (Vec<Recorded>, Vec<(u64, u64)>) {
        // (wall µs, order at equal times, message)
        let mut log: Vec<(u64, u8, Recorded)> = vec![];
        let periods = duration_ms;
        for n in 0..=periods {
            log.push((plant_at(n), 0, Recorded::State { seq: n, step: 10 * n }));
        }
        // Setpoint i: computed at 10 ms i + 200 µs from state 100 i, out 30 µs later.
        let setpoints: Vec<u64> = (0..periods / 10).map(|i| plant_at(10 * i).max(10_000 * i + 200) + 30).collect();
        for (i, &at) in setpoints.iter().enumerate() {
            let i = i as u64;
            log.push((at, 2, Recorded::Setpoint { seq: i, source_state_seq: 10 * i, stamp_step: 100 * i }));
        }
        // The attitude loop: released at 1 ms c + 500 µs, 5 µs of compute plus the injected delay.
        let mut commands = vec![]; // (arrival, seq, input step)
        let (mut end, mut seq, mut seen) = (0, 0, vec![]);
        for c in 0..periods {
            let start = (1000 * c + 500).max(end);
            let newest = (0..=periods).take_while(|&n| plant_at(n) <= start).last().unwrap();
            seen.push(newest);
            let (dropped, stale, delay) = cycle(c);
            if dropped {
                end = start;
                continue;
            }
            let input = seen[seen.len().saturating_sub(1 + stale)];
            let setpoint = setpoints.iter().rposition(|&at| at <= start).map_or(NO_SEQ, |i| i as u64);
            end = start + 5 + delay;
            if end >= plant_at(periods) {
                break;
            }
            commands.push((end, seq));
            log.push((end, 1, Recorded::Command { seq, input_step: 10 * input, setpoint_seq: setpoint }));
            seq += 1;
        }
        // Each period applies the newest command that arrived since the period before.
        let mut applied = vec![];
        let mut next = 0;
        for n in 0..periods {
            let newest = commands[next..].iter().take_while(|&&(at, _)| at <= plant_at(n)).last().copied();
            next += commands[next..].iter().take_while(|&&(at, _)| at <= plant_at(n)).count();
            if let Some((_, seq)) = newest {
                applied.push((seq, 10 * n));
                log.push((plant_at(n), 1, Recorded::Actuation { cmd_seq: seq, effect_step: 10 * n }));
            }
        }
        log.sort_by_key(|&(at, order, _)| (at, order));
        (log.into_iter().map(|(_, _, m)| m).collect(), applied)
    }

    /// A command as computed: (seq, input step, setpoint).
    type Computed = (u64, u64, u64);

    /// What a replay of `msgs` on the default scenario did: each command's input step and
    /// setpoint, in the order computed, and (command, step) of each command the plant applied.
    fn replayed(msgs: Vec<Recorded>, duration_s: f64) -> (Vec<Computed>, Vec<(u64, u64)>) {
        #[derive(Default)]
        struct Out(Vec<Computed>, Vec<(u64, u64)>);
        impl MessageSink for Out {
            fn rotor_command(&mut self, m: &RotorCommand) {
                self.0.push((m.header.seq, m.source_state_sim_time_ns / 100_000, m.setpoint_seq));
            }
            fn actuation(&mut self, m: &Actuation) {
                if m.effect_step != u64::MAX {
                    self.1.push((m.cmd_seq, m.effect_step));
                }
            }
        }
        let mut s = Scenario::from_toml(include_str!("../../scenarios/default.toml"), "x").unwrap();
        s.duration_s = duration_s;
        let schedule = ReplaySchedule::with_look_ahead(msgs.into_iter().map(Ok), 500);
        let mut out = Out::default();
        let outcome = Simulation::with_schedule(&s, schedule).run(&mut out);
        assert!(outcome.divergence.is_none(), "{outcome:?}");
        (out.0, out.1)
    }

    /// The replay of a realtime log computes every command on the state and setpoint it was
    /// computed on there, in the same order, and the plant applies the same commands at the same
    /// steps.
    fn assert_replays_exactly(msgs: &[Recorded], applied: &[(u64, u64)], duration_s: f64) {
        let recorded: Vec<(u64, u64, u64)> = msgs
            .iter()
            .filter_map(|m| match *m {
                Recorded::Command { seq, input_step, setpoint_seq } => Some((seq, input_step, setpoint_seq)),
                _ => None,
            })
            .collect();
        for every in [1, 7] {
            let (commands, actuations) = replayed(drained(msgs, every), duration_s);
            assert_eq!(commands.len(), recorded.len(), "drained every {every}");
            for (got, want) in commands.iter().zip(&recorded) {
                assert_eq!(got, want, "drained every {every}: command (seq, input step, setpoint)");
            }
            // The first difference, not two lists of hundreds.
            let i =
                actuations.iter().zip(applied).position(|(a, b)| a != b).unwrap_or(actuations.len().min(applied.len()));
            assert_eq!(
                actuations.get(i..(i + 3).min(actuations.len())),
                applied.get(i..(i + 3).min(applied.len())),
                "drained every {every}: (command applied, step) from the {i}th actuation"
            );
            assert_eq!(actuations.len(), applied.len(), "drained every {every}");
        }
    }

    #[test]
    fn commands_that_piled_up_in_one_plant_period_replay_as_the_plant_applied_them() {
        // After a 14.3 ms cycle the attitude loop runs late: fourteen cycles in a row on the same
        // state, all drained by one plant period, which applies only the last.
        let (msgs, applied) =
            realtime_log(400, |n| 1000 * n, |c| (false, 0, if c == 100 || c == 250 { 14_300 } else { 0 }));
        assert!(applied.windows(2).any(|w| w[1].0 > w[0].0 + 10), "{applied:?}");
        assert_replays_exactly(&msgs, &applied, 0.4);
    }

    #[test]
    fn a_realtime_run_with_stalls_and_faults_replays_as_the_plant_applied_it() {
        // Seeded faults as in tests/faults.rs (delays, stale bursts, drops), and a plant that
        // stalls 13 ms once, then catches up period after period.
        let mut x = 0x2545_f491_4f6c_dd1d_u64;
        let faults: Vec<(bool, usize, u64)> = (0..600)
            .map(|c| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let stale = if (c / 30) % 5 == 1 { 2 } else { 0 };
                let delay = if x.is_multiple_of(2) { (x >> 8) % 900 } else { 0 };
                (x % 20 == 3, stale, if c == 420 { 11_700 } else { delay })
            })
            .collect();
        let plant_at = |n: u64| if (300..=313).contains(&n) { 313_400 + 10 * (n - 300) } else { 1000 * n };
        let (msgs, applied) = realtime_log(600, plant_at, |c| faults[c as usize]);
        assert_replays_exactly(&msgs, &applied, 0.6);
    }
}
