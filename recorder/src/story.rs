//! The run log's story (`/log`): what happened over stretches of the run, told once per stretch,
//! derived from the samples every run already logs (docs/decisions/0035-run-log-episodes.md).
//!
//! - **Deadline misses** of each loop, from its `timing/<role>` records: an episode opens at the
//!   first miss and closes after [`QUIET_GAP_NS`] of records without one; its line counts the
//!   misses (from `misses_total`, so records the recorder lost still count), how long they took
//!   (the first missed cycle's release to the last one's end), the worst lateness and the loop's
//!   deadline. The loops' own deadline-miss events (`/run/events` keeps them) are
//!   folded into these lines once the loop's timing is seen.
//! - **Injected faults** (`[noise.<loop>]`), from the same records' fault flags, grouped the same way.
//! - **Rotor saturation**, from `attitude/rotor_command` (`saturated_mask`, and the demand before
//!   the clamp for which bound): an episode closes after [`QUIET_GAP_NS`] of commands with no
//!   rotor at a bound.
//!
//! A line is told when its episode closes (at the end of the log for one still open; "so far"
//! after [`LONGEST_EPISODE_NS`], and the episode goes on as a new one), at the
//! time it became known, and starts with the episode's own start ("2.315 s: attitude: ...").
//! Every number carries its unit; rotors are numbered 1 to 4 as the plots and the viewer name them
//! (rotor 1 is `rotor_rpm[0]`, a scenario's `rotor = { index = 0 }`).
//!
//! [`LiveFold`] rate-limits the lines a live view gets, per producer, with a count of what it folded.
//!
//! Pure state machines over samples: no IO, so every rule is unit-tested here.

use rig_contract::msg::{LoopTiming, Role, RotorCommand, RunEvent, event_kind, timing_flags};

/// An episode closes after this long without what opened it (ns of log time): longer than any
/// stall or chattering burst of one transient, short enough that separate incidents read apart.
pub const QUIET_GAP_NS: u64 = 100_000_000;

/// An episode still going after this long (ns of log time) is told so far and goes on as a new
/// one: a live view learns of a loop that keeps missing, a rotor that stays saturated.
pub const LONGEST_EPISODE_NS: u64 = 10_000_000_000;

/// A line of the run's log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Line {
    /// When it became known (log time, ns): the sample that closed the episode, so the log's
    /// times never go back (a stream can pause longer than the gap: a starved loop's commands).
    pub time_ns: u64,
    /// When what it tells started (log time, ns).
    pub start_ns: u64,
    /// The process the line is about (`foxglove.Log.name`).
    pub name: &'static str,
    /// Foxglove's level: 2 info, 3 warning.
    pub level: u32,
    pub text: String,
    /// What the plots' event timeline calls it ([`Line::mark`]), when it is an event a person
    /// looks for on the plots (not the processes' startup and settings lines).
    pub mark: Option<&'static str>,
}

impl Line {
    /// The event timeline's label (`/viewer/events`, decision 0039): when it started and what,
    /// "1.000 s saturation", the start the run log's line opens with.
    pub fn mark(&self, origin_ns: u64) -> Option<String> {
        self.mark.map(|m| format!("{} {m}", at(self.start_ns, origin_ns)))
    }
}

/// A loop's deadline misses since the episode opened.
#[derive(Debug, Clone)]
struct MissEpisode {
    start_ns: u64,
    last_ns: u64,
    misses: u64,
    skipped: u64,
    worst_late_ns: u64,
    /// The deadline after release (ns).
    deadline_ns: u64,
    /// The first missed cycle's release and the last one's end (the loop's clock, ns): how long
    /// the misses took, which a catch-up's records published back to back do not show.
    first_release_ns: u64,
    last_end_ns: u64,
}

/// A loop's injected faults since the episode opened.
#[derive(Debug, Clone, Default)]
struct FaultEpisode {
    start_ns: u64,
    last_ns: u64,
    cycles: u64,
    delayed: u64,
    worst_delay_ns: u64,
    dropped: u64,
    stale: u64,
    worst_stale_cycles: u32,
}

/// What the story keeps of one loop's timing records.
#[derive(Debug, Clone, Default)]
struct LoopStory {
    /// `misses_total` and `skipped_total` of the newest record (none before the first).
    totals: Option<(u64, u64)>,
    misses: Option<MissEpisode>,
    faults: Option<FaultEpisode>,
}

/// Rotor saturation since the episode opened.
#[derive(Debug, Clone)]
struct SaturationEpisode {
    start_ns: u64,
    /// The newest command with a rotor at a bound.
    last_saturated_ns: u64,
    /// When saturation last ended (the first command after it with no rotor at a bound).
    ended_ns: Option<u64>,
    /// Time with a rotor at a bound, summed over commands (each until the next).
    saturated_ns: u64,
    /// Bit i: rotor i was at its upper bound; at its lower.
    at_max: u32,
    at_min: u32,
}

/// The run's episodes, fed every sample in log-time order per producer.
#[derive(Debug, Clone)]
pub struct Story {
    origin_ns: u64,
    loops: [LoopStory; 6],
    saturation: Option<SaturationEpisode>,
    /// The previous command: its time and whether a rotor was at a bound.
    last_command: Option<(u64, bool)>,
    /// A watchdog's engagement line waiting for the failsafe's line that follows it (its role, its
    /// sim time): the two are told as one.
    engagement: Option<(u32, u64, Line)>,
}

impl Story {
    /// A story of a run whose times count from `origin_ns` (UTC ns: the start the texts' seconds
    /// are counted from).
    pub fn new(origin_ns: u64) -> Self {
        Self { origin_ns, loops: Default::default(), saturation: None, last_command: None, engagement: None }
    }

    /// A loop's timing record, logged at `time_ns`; lines of episodes it closes go to `out`.
    pub fn timing(&mut self, time_ns: u64, t: &LoopTiming, out: &mut Vec<Line>) {
        self.engagement_overdue(time_ns, out);
        let Some(role) = Role::from_u32(t.role) else { return };
        let origin = self.origin_ns;
        let s = &mut self.loops[role as usize];
        if let Some(e) = s.misses.take_if(|e| time_ns > e.last_ns + QUIET_GAP_NS) {
            out.push(miss_line(role, &e, time_ns, origin, false));
        }
        if let Some(e) = s.faults.take_if(|e| time_ns > e.last_ns + QUIET_GAP_NS) {
            out.push(fault_line(role, &e, time_ns, origin, false));
        }
        // Counted from the totals, so records lost on the way still count; at least the record's
        // own flag (a loop of the user's may keep no totals).
        let flagged = |bit: u32| u64::from(t.flags & bit != 0);
        let (since_misses, since_skipped) =
            s.totals.map_or((0, 0), |(m, k)| (t.misses_total.saturating_sub(m), t.skipped_total.saturating_sub(k)));
        let misses = since_misses.max(flagged(timing_flags::DEADLINE_MISSED));
        let skipped = since_skipped.max(flagged(timing_flags::SKIPPED));
        s.totals = Some((t.misses_total, t.skipped_total));
        if misses > 0 {
            let late_ns = u64::try_from(-t.slack_ns).unwrap_or(0);
            let e = s.misses.get_or_insert(MissEpisode {
                start_ns: time_ns,
                last_ns: time_ns,
                misses: 0,
                skipped: 0,
                worst_late_ns: 0,
                deadline_ns: t.deadline_ns.saturating_sub(t.release_ns),
                first_release_ns: t.release_ns,
                last_end_ns: 0,
            });
            e.last_ns = time_ns;
            e.last_end_ns = t.deadline_ns.saturating_add(late_ns);
            e.misses += misses;
            e.skipped += skipped;
            e.worst_late_ns = e.worst_late_ns.max(late_ns);
        }
        if let Some(e) = s.misses.take_if(|e| e.last_ns - e.start_ns >= LONGEST_EPISODE_NS) {
            out.push(miss_line(role, &e, time_ns, origin, true));
        }
        let fault_bits = timing_flags::FAULT_DROPPED | timing_flags::FAULT_STALE | timing_flags::FAULT_DELAYED;
        if t.flags & fault_bits != 0 {
            let e = s.faults.get_or_insert(FaultEpisode { start_ns: time_ns, ..Default::default() });
            e.last_ns = time_ns;
            e.cycles += 1;
            if t.flags & timing_flags::FAULT_DELAYED != 0 {
                e.delayed += 1;
                e.worst_delay_ns = e.worst_delay_ns.max(t.injected_compute_ns + t.injected_publication_ns);
            }
            if t.flags & timing_flags::FAULT_DROPPED != 0 {
                e.dropped += 1;
            }
            if t.flags & timing_flags::FAULT_STALE != 0 {
                e.stale += 1;
                e.worst_stale_cycles = e.worst_stale_cycles.max(t.stale_cycles);
            }
        }
        if let Some(e) = s.faults.take_if(|e| e.last_ns - e.start_ns >= LONGEST_EPISODE_NS) {
            out.push(fault_line(role, &e, time_ns, origin, true));
        }
    }

    /// An attitude loop's rotor command, logged at `time_ns`.
    pub fn command(&mut self, time_ns: u64, c: &RotorCommand, out: &mut Vec<Line>) {
        self.engagement_overdue(time_ns, out);
        let mask = c.saturated_mask & 0b1111;
        let (previous_ns, previous_saturated) = self.last_command.unwrap_or((time_ns, false));
        self.last_command = Some((time_ns, mask != 0));
        let step_ns = time_ns.saturating_sub(previous_ns);
        if let Some(e) = &mut self.saturation
            && previous_saturated
        {
            if step_ns > QUIET_GAP_NS {
                // The commands paused (a starved loop): the pause is no time at a bound.
                e.ended_ns = Some(previous_ns);
            } else {
                e.saturated_ns += step_ns;
                if mask == 0 {
                    e.ended_ns = Some(time_ns);
                }
            }
        }
        if let Some(e) = self.saturation.take_if(|e| time_ns > e.last_saturated_ns + QUIET_GAP_NS) {
            out.push(saturation_line(&e, time_ns, self.origin_ns, false));
        }
        if mask == 0 {
            return;
        }
        let e = self.saturation.get_or_insert(SaturationEpisode {
            start_ns: time_ns,
            last_saturated_ns: time_ns,
            ended_ns: None,
            saturated_ns: 0,
            at_max: 0,
            at_min: 0,
        });
        e.last_saturated_ns = time_ns;
        e.ended_ns = None;
        for i in 0..4 {
            if mask & (1 << i) == 0 {
                continue;
            }
            // Clamped down from above the bound (or sitting on a bound above zero): the upper one.
            let (demand, applied) = (c.rotor_rpm_unclamped[i], c.rotor_rpm[i]);
            if demand > applied || (demand == applied && applied > 0.0) {
                e.at_max |= 1 << i;
            } else {
                e.at_min |= 1 << i;
            }
        }
        if let Some(e) = self.saturation.take_if(|e| time_ns - e.start_ns >= LONGEST_EPISODE_NS) {
            out.push(saturation_line(&e, time_ns, self.origin_ns, true));
        }
    }

    /// Whether a run event gets its own line: not a loop's deadline-miss event once that loop's
    /// timing is seen (its episode's line tells it).
    pub fn tells_event(&self, e: &RunEvent) -> bool {
        let seen = Role::from_u32(e.role).is_some_and(|r| self.loops[r as usize].totals.is_some());
        !(e.kind == event_kind::DEADLINE_MISS && seen)
    }

    /// A run event logged at `time_ns`: its line to `out`, unless [`Self::tells_event`] says an
    /// episode tells it. The watchdog's engagement (its cause) and the failsafe's engagement (its
    /// action) are two events at the same step; they are told as one line.
    pub fn event(&mut self, time_ns: u64, e: &RunEvent, out: &mut Vec<Line>) {
        let line = Line {
            time_ns,
            start_ns: time_ns,
            name: Role::from_u32(e.role).map_or("rig", |r| r.name()),
            // RunEvent levels count from 0 (debug); Foxglove's from 1.
            level: e.level + 1,
            text: e.text().to_string(),
            mark: event_mark(e),
        };
        let at = e.header.sim_time_ns;
        if let Some((role, held_at, held)) = self.engagement.take() {
            if role == e.role && held_at == at && e.kind == event_kind::FAILSAFE && e.text().starts_with(ENGAGED) {
                out.push(engagement_line(held, &line));
                return;
            }
            out.push(held);
        }
        if !self.tells_event(e) {
            return;
        }
        if e.kind == event_kind::WATCHDOG && e.text().starts_with(NO_COMMAND) {
            self.engagement = Some((e.role, at, line));
            return;
        }
        out.push(line);
    }

    /// A held watchdog line whose failsafe line never came (within [`QUIET_GAP_NS`] of log time).
    fn engagement_overdue(&mut self, time_ns: u64, out: &mut Vec<Line>) {
        if let Some((_, _, held)) = self.engagement.take_if(|(_, _, l)| time_ns > l.time_ns + QUIET_GAP_NS) {
            out.push(held);
        }
    }

    /// The end of the log at `time_ns`: the lines of the episodes still open.
    pub fn finish(&mut self, time_ns: u64, out: &mut Vec<Line>) {
        let told = out.len();
        if let Some((_, _, held)) = self.engagement.take() {
            out.push(held);
        }
        for role in Role::ALL {
            let s = &mut self.loops[role as usize];
            if let Some(e) = s.misses.take() {
                out.push(miss_line(role, &e, time_ns, self.origin_ns, false));
            }
            if let Some(e) = s.faults.take() {
                out.push(fault_line(role, &e, time_ns, self.origin_ns, false));
            }
        }
        if let Some(mut e) = self.saturation.take() {
            if let Some((last_ns, true)) = self.last_command {
                e.saturated_ns += time_ns.saturating_sub(last_ns);
            }
            out.push(saturation_line(&e, time_ns, self.origin_ns, false));
        }
        out[told..].sort_by_key(|l| (l.time_ns, l.start_ns));
    }
}

/// The loop's name in a line: the word its own events use ("attitude loop woke ...").
fn loop_name(role: Role) -> &'static str {
    match role {
        Role::Plant => "plant",
        Role::Attitude => "attitude",
        Role::Position => "position",
        other => other.name(),
    }
}

/// How the watchdog's engagement event starts (`sim/src/failsafe.rs`): "no rotor command for
/// 50 ms (the last 50.3 ms ago): the `recover` failsafe is in effect (engagement 1)".
const NO_COMMAND: &str = "no rotor command for ";
/// How the failsafe's engagement event starts: "failsafe engaged: recover: rate damping, ...".
const ENGAGED: &str = "failsafe engaged: ";

/// One line of the watchdog's cause and the failsafe's action: "no rotor command for 50 ms (the
/// last 50.3 ms ago): failsafe engaged: recover: rate damping, ... (engagement 1)". A cause
/// worded otherwise keeps its whole text, then the action.
fn engagement_line(cause: Line, action: &Line) -> Line {
    let text = match (cause.text.split_once("): "), cause.text.rfind(" (engagement ")) {
        (Some((silent, _)), Some(n)) => format!("{silent}): {}{}", action.text, &cause.text[n..]),
        _ => format!("{}; {}", cause.text, action.text),
    };
    Line { level: cause.level.max(action.level), text, mark: Some("failsafe engaged"), ..cause }
}

/// The timeline's word for a run event worth marking on the plots.
fn event_mark(e: &RunEvent) -> Option<&'static str> {
    match e.kind {
        event_kind::SCENARIO_EVENT if e.text().contains(" controller: ") => Some("controller switch"),
        event_kind::SCENARIO_EVENT => Some("scenario event"),
        event_kind::WATCHDOG if e.text().starts_with(NO_COMMAND) => Some("failsafe engaged"),
        event_kind::WATCHDOG => Some("commands back"),
        event_kind::FAILSAFE if e.text().starts_with(ENGAGED) => Some("failsafe engaged"),
        event_kind::DIVERGED => Some("diverged"),
        event_kind::LINK => Some("link"),
        event_kind::DEADLINE_MISS => Some("deadline miss"),
        _ => None,
    }
}

/// `2.315 s` since the run's origin.
fn at(time_ns: u64, origin_ns: u64) -> String {
    format!("{:.3} s", time_ns.saturating_sub(origin_ns) as f64 * 1e-9)
}

/// A duration in the unit a person reads it in: `420 µs`, `1.8 ms`, `12 ms`, `0.35 s`.
pub fn duration_text(ns: u64) -> String {
    let ms = ns as f64 * 1e-6;
    if ns < 1_000_000 {
        format!("{:.0} µs", ns as f64 * 1e-3)
    } else if ms < 10.0 {
        format!("{ms:.1} ms")
    } else if ms < 1000.0 {
        format!("{ms:.0} ms")
    } else {
        format!("{:.2} s", ms * 1e-3)
    }
}

/// `2`, `2 and 4`, `1, 2 and 4` of the set bits of a rotor mask: rotor 1 is bit 0 (`rotor_rpm[0]`),
/// as the plots and the viewer name them.
fn rotors_text(mask: u32) -> String {
    let n: Vec<String> = (0..4).filter(|i| mask & (1 << i) != 0).map(|i: u32| (i + 1).to_string()).collect();
    match n.as_slice() {
        [] => String::new(),
        [one] => one.clone(),
        [rest @ .., last] => format!("{} and {last}", rest.join(", ")),
    }
}

fn plural(n: u64, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

/// ` so far` of an episode told before its end.
fn so_far(going_on: bool) -> &'static str {
    if going_on { " so far" } else { "" }
}

fn miss_line(role: Role, e: &MissEpisode, known_ns: u64, origin_ns: u64, going_on: bool) -> Line {
    let count = plural(e.misses, "deadline miss", "deadline misses");
    let took_ns = e.last_end_ns.saturating_sub(e.first_release_ns);
    let over = if e.misses > 1 { format!(" in {}", duration_text(took_ns)) } else { String::new() };
    let over = format!("{over}{}", so_far(going_on));
    let skipped = if e.skipped > 0 { format!("; {} skipped", e.skipped) } else { String::new() };
    let worst = if e.misses > 1 { "worst " } else { "" };
    Line {
        time_ns: known_ns,
        start_ns: e.start_ns,
        name: role.name(),
        level: 3,
        text: format!(
            "{}: {}: {count}{over} ({worst}{} late; deadline {}{skipped})",
            at(e.start_ns, origin_ns),
            loop_name(role),
            duration_text(e.worst_late_ns),
            duration_text(e.deadline_ns)
        ),
        mark: Some("deadline misses"),
    }
}

fn fault_line(role: Role, e: &FaultEpisode, known_ns: u64, origin_ns: u64, going_on: bool) -> Line {
    let mut what = vec![];
    if e.delayed > 0 {
        what.push(format!("{} delayed by up to {}", e.delayed, duration_text(e.worst_delay_ns)));
    }
    if e.dropped > 0 {
        what.push(format!("{} dropped", e.dropped));
    }
    if e.stale > 0 {
        what.push(format!(
            "{} on a stale input up to {} old",
            e.stale,
            plural(e.worst_stale_cycles.into(), "cycle", "cycles")
        ));
    }
    let over = if e.cycles > 1 { format!(" in {}", duration_text(e.last_ns - e.start_ns)) } else { String::new() };
    let over = format!("{over}{}", so_far(going_on));
    Line {
        time_ns: known_ns,
        start_ns: e.start_ns,
        name: role.name(),
        level: 2,
        text: format!(
            "{}: {}: faults injected on {}{over} ({})",
            at(e.start_ns, origin_ns),
            loop_name(role),
            plural(e.cycles, "cycle", "cycles"),
            what.join(", ")
        ),
        mark: Some("faults injected"),
    }
}

fn saturation_line(e: &SaturationEpisode, known_ns: u64, origin_ns: u64, going_on: bool) -> Line {
    // Still saturated at the end of the log: to the end.
    let span_ns = e.ended_ns.unwrap_or(known_ns).saturating_sub(e.start_ns).max(e.saturated_ns);
    let how_long = if e.saturated_ns >= span_ns {
        format!("for {}", duration_text(span_ns))
    } else {
        format!("for {} within {}", duration_text(e.saturated_ns), duration_text(span_ns))
    };
    let how_long = format!("{how_long}{}", so_far(going_on));
    let mut bounds = vec![];
    let both = e.at_max & e.at_min;
    if e.at_max & !both != 0 {
        bounds.push(format!("{} at max", rotors_text(e.at_max & !both)));
    }
    if e.at_min & !both != 0 {
        bounds.push(format!("{} at min", rotors_text(e.at_min & !both)));
    }
    if both != 0 {
        bounds.push(format!("{} at both bounds", rotors_text(both)));
    }
    let word = if (e.at_max | e.at_min).count_ones() == 1 { "rotor" } else { "rotors" };
    Line {
        time_ns: known_ns,
        start_ns: e.start_ns,
        name: Role::Attitude.name(),
        level: 2,
        text: format!("{}: rotors saturated {how_long} ({word} {})", at(e.start_ns, origin_ns), bounds.join(", ")),
        mark: Some("saturation"),
    }
}

/// How many lines of one producer a live view gets per [`LIVE_WINDOW_NS`].
pub const LIVE_LINES_PER_WINDOW: u32 = 5;
/// The window of [`LIVE_LINES_PER_WINDOW`] (ns of log time).
pub const LIVE_WINDOW_NS: u64 = 1_000_000_000;

/// One producer's lines in its current window.
#[derive(Debug, Clone)]
struct Window {
    name: String,
    start_ns: u64,
    passed: u32,
    folded: u64,
    /// The highest level folded (the note's level).
    level: u32,
}

/// Rate-limits a live view's log lines per producer: the first [`LIVE_LINES_PER_WINDOW`] of
/// each window go through, the rest are counted and said in one note when the window ends.
#[derive(Debug, Clone, Default)]
pub struct LiveFold {
    windows: Vec<Window>,
}

impl LiveFold {
    /// Whether the line of `name` at `time_ns` goes to the live view. A note of the previous
    /// window's folded lines goes to `notes` first, when there were any.
    pub fn pass(&mut self, name: &str, level: u32, time_ns: u64, notes: &mut Vec<Line>) -> bool {
        self.due(time_ns, notes);
        let w = match self.windows.iter().position(|w| w.name == name) {
            Some(i) => &mut self.windows[i],
            None => {
                self.windows.push(Window { name: name.to_string(), start_ns: time_ns, passed: 0, folded: 0, level: 0 });
                self.windows.last_mut().expect("pushed")
            }
        };
        if time_ns >= w.start_ns + LIVE_WINDOW_NS {
            *w = Window { name: w.name.clone(), start_ns: time_ns, passed: 0, folded: 0, level: 0 };
        }
        if w.passed < LIVE_LINES_PER_WINDOW {
            w.passed += 1;
            return true;
        }
        w.folded += 1;
        w.level = w.level.max(level);
        false
    }

    /// The notes of windows that have ended by `time_ns` with lines folded.
    pub fn due(&mut self, time_ns: u64, notes: &mut Vec<Line>) {
        for w in &mut self.windows {
            if w.folded > 0 && time_ns >= w.start_ns + LIVE_WINDOW_NS {
                notes.push(fold_note(w, w.start_ns + LIVE_WINDOW_NS));
                w.folded = 0;
            }
        }
    }

    /// The notes of every window with lines folded (the end of the run, at `time_ns`).
    pub fn finish(&mut self, time_ns: u64, notes: &mut Vec<Line>) {
        for w in &mut self.windows {
            if w.folded > 0 {
                notes.push(fold_note(w, time_ns.max(w.start_ns)));
                w.folded = 0;
            }
        }
    }

    /// Whether a note is waiting for its window to end.
    pub fn pending(&self) -> bool {
        self.windows.iter().any(|w| w.folded > 0)
    }
}

fn fold_note(w: &Window, time_ns: u64) -> Line {
    let lines = plural(w.folded, "more line", "more lines");
    Line {
        time_ns,
        start_ns: w.start_ns,
        // The note's own name: the producer's is a borrowed `String` and `Line` names processes.
        name: "recorder",
        level: w.level.max(2),
        text: format!(
            "{lines} from {} folded in the last {} (the live view shows {LIVE_LINES_PER_WINDOW} a second per process; the run's log file has every line)",
            w.name,
            duration_text(time_ns - w.start_ns)
        ),
        mark: None,
    }
}

/// A line of the run's log as read back from a file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoggedLine {
    /// Log time, ns.
    pub time_ns: u64,
    pub name: String,
    /// Foxglove's level.
    pub level: i32,
    pub text: String,
}

/// The run log's lines (`/log`) of an MCAP file's bytes, in log-time order; a damaged log is an
/// error (an unfinished one is read up to where it ends).
pub fn read_log(mcap_bytes: &[u8]) -> Result<Vec<LoggedLine>, String> {
    read_lines(mcap_bytes, crate::encode::LOG_TOPIC)
}

/// The lines of a `foxglove.Log` topic (`/log`, `/viewer/events`) of an MCAP file's bytes, in
/// log-time order.
pub fn read_lines(mcap_bytes: &[u8], topic: &str) -> Result<Vec<LoggedLine>, String> {
    use foxglove::Decode;
    let reader = crate::read::LogReader::from_source(mcap_bytes, "the log").map_err(|e| e.to_string())?;
    let mut stream = reader.messages();
    let mut out = vec![];
    for m in stream.by_ref().filter(|m| m.topic == topic) {
        let l = foxglove::schemas::Log::decode(m.data.as_slice())
            .map_err(|e| format!("a `{}` message does not decode as foxglove.Log: {e}", m.topic))?;
        out.push(LoggedLine { time_ns: m.log_time, name: l.name, level: l.level, text: l.message });
    }
    let outcome = stream.finish().map_err(|e| e.to_string())?;
    if outcome.state == crate::read::LogState::Damaged {
        return Err(format!("the log is damaged:\n{}", outcome.describe()));
    }
    out.sort_by_key(|l| l.time_ns);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_contract::msg::Header;

    const MS: u64 = 1_000_000;
    const ORIGIN: u64 = 1_700_000_000_000_000_000;

    /// A 1 kHz loop's record of cycle `k` (released at `k` ms, deadline 1 ms after), ending
    /// `late_us` after its deadline when positive; `misses` so far.
    fn cycle(role: Role, k: u64, late_us: i64, misses: u64) -> (u64, LoopTiming) {
        let release_ns = k * MS;
        let slack_ns = if late_us > 0 { -late_us * 1000 } else { 300_000 };
        let t = LoopTiming {
            header: Header { seq: k, sim_time_ns: release_ns, mono_time_ns: release_ns },
            role: role as u32,
            flags: if late_us > 0 { timing_flags::DEADLINE_MISSED } else { 0 },
            cycle: k,
            release_ns,
            deadline_ns: release_ns + MS,
            slack_ns,
            misses_total: misses,
            ..Default::default()
        };
        (ORIGIN + release_ns + MS, t)
    }

    /// Feeds `late_us[k]` for cycles 0.. of `role`; the lines told.
    fn fly(story: &mut Story, role: Role, late_us: &[i64]) -> Vec<Line> {
        let mut out = vec![];
        let mut misses = 0;
        for (k, &late) in late_us.iter().enumerate() {
            misses += u64::from(late > 0);
            let (t, m) = cycle(role, k as u64, late, misses);
            story.timing(t, &m, &mut out);
        }
        out
    }

    #[test]
    fn misses_close_after_the_quiet_gap_with_their_count_span_and_worst() {
        // GIVEN misses at cycles 2314, 2320, 2326 (the worst 1.8 ms late), then 200 quiet cycles
        let mut late = vec![0; 2600];
        late[2314] = 400;
        late[2320] = 1800;
        late[2326] = 900;
        let mut story = Story::new(ORIGIN);
        let out = fly(&mut story, Role::Attitude, &late);
        // THEN one line, told at the first record 100 ms after the last miss, from the first (the
        // misses took from the first one's release, 2.314 s, to the last one's end, 2.3279 s)
        assert_eq!(out.len(), 1, "{out:?}");
        assert_eq!(out[0].text, "2.315 s: attitude: 3 deadline misses in 14 ms (worst 1.8 ms late; deadline 1.0 ms)");
        assert_eq!((out[0].name, out[0].level), ("attitude-ctl", 3));
        assert_eq!(out[0].time_ns, ORIGIN + 2428 * MS);
        let mut rest = vec![];
        story.finish(ORIGIN + 3 * 1000 * MS, &mut rest);
        assert!(rest.is_empty(), "nothing open: {rest:?}");
    }

    #[test]
    fn misses_apart_by_more_than_the_gap_are_two_episodes_and_an_open_one_is_told_at_the_end() {
        let mut late = vec![0; 600];
        late[10] = 300;
        late[300] = 2500;
        late[599] = 50;
        let mut story = Story::new(ORIGIN);
        let mut out = fly(&mut story, Role::Plant, &late);
        assert_eq!(out.len(), 2, "{out:?}");
        assert_eq!(out[0].text, "0.011 s: plant: 1 deadline miss (300 µs late; deadline 1.0 ms)");
        assert_eq!(out[1].text, "0.301 s: plant: 1 deadline miss (2.5 ms late; deadline 1.0 ms)");
        story.finish(ORIGIN + 601 * MS, &mut out);
        assert_eq!(out.len(), 3, "the open one at the end: {out:?}");
        assert_eq!(out[2].text, "0.600 s: plant: 1 deadline miss (50 µs late; deadline 1.0 ms)");
        assert_eq!(out[2].time_ns, ORIGIN + 601 * MS);
    }

    #[test]
    fn lost_records_still_count_through_the_totals_and_loops_keep_apart() {
        let mut story = Story::new(ORIGIN);
        let mut out = vec![];
        // Attitude: records 0..=4, then 5..=9 lost (4 misses among them), then 10 with 6 so far.
        for k in 0..5 {
            let (t, m) = cycle(Role::Attitude, k, if k == 4 { 700 } else { 0 }, u64::from(k == 4));
            story.timing(t, &m, &mut out);
        }
        let (t, m) = cycle(Role::Attitude, 10, 1200, 6);
        story.timing(t, &m, &mut out);
        // Position: a miss of its own in between.
        let (t, m) = cycle(Role::Position, 7, 3000, 1);
        story.timing(t, &m, &mut out);
        story.finish(ORIGIN + 20 * MS, &mut out);
        let texts: Vec<&str> = out.iter().map(|l| l.text.as_str()).collect();
        assert_eq!(
            texts,
            [
                "0.005 s: attitude: 6 deadline misses in 8.2 ms (worst 1.2 ms late; deadline 1.0 ms)",
                "0.008 s: position: 1 deadline miss (3.0 ms late; deadline 1.0 ms)",
            ]
        );
    }

    #[test]
    fn an_episode_longer_than_the_longest_is_told_so_far_and_goes_on() {
        // GIVEN a loop missing every 10th cycle and a rotor at its bound for 25 s
        let mut story = Story::new(ORIGIN);
        let late: Vec<i64> = (0..25_000).map(|k| if k % 10 == 0 { 200 } else { 0 }).collect();
        let mut out = fly(&mut story, Role::Plant, &late);
        for ms in 0..25_000 {
            command(&mut story, ms, &[1], &[], &mut out);
        }
        story.finish(ORIGIN + 25_000 * MS, &mut out);
        let texts: Vec<&str> = out.iter().map(|l| l.text.as_str()).collect();
        assert_eq!(
            texts,
            [
                "0.001 s: plant: 1001 deadline misses in 10.00 s so far (worst 200 µs late; deadline 1.0 ms)",
                "10.011 s: plant: 1001 deadline misses in 10.00 s so far (worst 200 µs late; deadline 1.0 ms)",
                "0.000 s: rotors saturated for 10.00 s so far (rotor 2 at max)",
                "10.001 s: rotors saturated for 10.00 s so far (rotor 2 at max)",
                // the end of the log tells what is open, by when it started
                "20.002 s: rotors saturated for 5.00 s (rotor 2 at max)",
                "20.021 s: plant: 498 deadline misses in 4.97 s (worst 200 µs late; deadline 1.0 ms)",
            ]
        );
    }

    #[test]
    fn a_loop_that_keeps_no_totals_is_counted_by_its_flags() {
        let mut story = Story::new(ORIGIN);
        let mut out = vec![];
        for k in 0..3 {
            let (t, m) = cycle(Role::Attitude, k, 500, 0);
            story.timing(t, &m, &mut out);
        }
        story.finish(ORIGIN + 10 * MS, &mut out);
        assert_eq!(out[0].text, "0.001 s: attitude: 3 deadline misses in 3.5 ms (worst 500 µs late; deadline 1.0 ms)");
    }

    #[test]
    fn skipped_cycles_and_injected_faults_are_said() {
        let mut story = Story::new(ORIGIN);
        let mut out = vec![];
        for k in 0..300u64 {
            let (t, mut m) = cycle(Role::Attitude, k, 0, 0);
            if (100..120).contains(&k) {
                m.flags |= timing_flags::FAULT_DELAYED;
                m.injected_compute_ns = 1_500_000;
            }
            if k == 110 {
                m.flags |= timing_flags::FAULT_STALE | timing_flags::FAULT_DROPPED;
                m.stale_cycles = 3;
            }
            if (105..108).contains(&k) {
                m.flags |= timing_flags::DEADLINE_MISSED;
                m.slack_ns = -2_000_000;
            }
            if (105..107).contains(&k) {
                m.flags |= timing_flags::SKIPPED;
            }
            m.misses_total = k.clamp(104, 107) - 104;
            m.skipped_total = m.misses_total.min(2);
            story.timing(t, &m, &mut out);
        }
        let texts: Vec<&str> = out.iter().map(|l| l.text.as_str()).collect();
        assert_eq!(
            texts,
            [
                "0.106 s: attitude: 3 deadline misses in 5.0 ms (worst 2.0 ms late; deadline 1.0 ms; 2 skipped)",
                "0.101 s: attitude: faults injected on 20 cycles in 19 ms (20 delayed by up to 1.5 ms, 1 dropped, 1 on a stale input up to 3 cycles old)",
            ]
        );
    }

    #[test]
    fn a_loops_miss_events_fold_into_its_episodes_once_its_timing_is_seen() {
        let mut story = Story::new(ORIGIN);
        let event = |role, kind| RunEvent::new(Header::default(), role, kind, 2, "attitude deadline missed (1 so far)");
        assert!(story.tells_event(&event(Role::Attitude, event_kind::DEADLINE_MISS)), "no timing yet: told");
        fly(&mut story, Role::Attitude, &[0, 0]);
        assert!(!story.tells_event(&event(Role::Attitude, event_kind::DEADLINE_MISS)));
        assert!(story.tells_event(&event(Role::Attitude, event_kind::WARNING)), "other events: told");
        assert!(story.tells_event(&event(Role::Position, event_kind::DEADLINE_MISS)), "another loop's: told");
    }

    #[test]
    fn a_failsafe_engagement_is_one_line_of_its_cause_and_its_action() {
        // GIVEN the plant's two events of one engagement (sim/src/failsafe.rs), at the same step,
        // then its recovery phase and the commands' return
        let mut story = Story::new(ORIGIN);
        let event = |ms: u64, kind, level, text: &str| {
            let h = Header { seq: ms, sim_time_ns: ms * MS, mono_time_ns: 0 };
            (ORIGIN + ms * MS, RunEvent::new(h, Role::Plant, kind, level, text))
        };
        let mut out = vec![];
        for (t, e) in [
            event(
                8050,
                event_kind::WATCHDOG,
                2,
                "no rotor command for 50 ms (the last 50.3 ms ago): the `recover` failsafe is in effect (engagement 1)",
            ),
            event(
                8050,
                event_kind::FAILSAFE,
                2,
                "failsafe engaged: recover: rate damping, then level and hover, from the plant's own state",
            ),
            event(8200, event_kind::FAILSAFE, 1, "failsafe recover: level"),
            event(8310, event_kind::WATCHDOG, 0, "commands are back after 310.0 ms"),
        ] {
            story.event(t, &e, &mut out);
        }
        story.finish(ORIGIN + 10_000 * MS, &mut out);
        // THEN the engagement is one line saying both, the others their own, at their times
        let texts: Vec<(u64, u32, &str)> =
            out.iter().map(|l| ((l.time_ns - ORIGIN) / MS, l.level, l.text.as_str())).collect();
        assert_eq!(
            texts,
            [
                (
                    8050,
                    3,
                    "no rotor command for 50 ms (the last 50.3 ms ago): failsafe engaged: recover: rate damping, then level and hover, from the plant's own state (engagement 1)"
                ),
                (8200, 2, "failsafe recover: level"),
                (8310, 1, "commands are back after 310.0 ms"),
            ]
        );
        assert!(out.iter().all(|l| l.name == "plant"));
    }

    #[test]
    fn a_watchdog_line_without_its_failsafe_line_is_told_alone() {
        // GIVEN an engagement event with no failsafe event after it (another wording, or lost)
        let mut story = Story::new(ORIGIN);
        let h = Header { seq: 1, sim_time_ns: 5 * MS, mono_time_ns: 0 };
        let cause = RunEvent::new(h, Role::Plant, event_kind::WATCHDOG, 2, "no rotor command for 50 ms: failsafe on");
        let mut out = vec![];
        story.event(ORIGIN + 5 * MS, &cause, &mut out);
        assert!(out.is_empty(), "held for the failsafe's line");
        // THEN it is told as it was once the quiet gap has passed, at its own time
        command(&mut story, 200, &[], &[], &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(
            (out[0].time_ns, out[0].text.as_str()),
            (ORIGIN + 5 * MS, "no rotor command for 50 ms: failsafe on")
        );
        // and a different event right after one tells both, in order
        let mut out = vec![];
        story.event(ORIGIN + 5 * MS, &cause, &mut out);
        let other = RunEvent::new(h, Role::Plant, event_kind::WARNING, 2, "something else");
        story.event(ORIGIN + 5 * MS, &other, &mut out);
        let texts: Vec<&str> = out.iter().map(|l| l.text.as_str()).collect();
        assert_eq!(texts, ["no rotor command for 50 ms: failsafe on", "something else"]);
    }

    /// A command at `ms` with rotors of `max` clamped down to 7000 rpm and of `min` up to 0.
    fn command(story: &mut Story, ms: u64, max: &[usize], min: &[usize], out: &mut Vec<Line>) {
        let mut c = RotorCommand { rotor_rpm: [5000.0; 4], rotor_rpm_unclamped: [5000.0; 4], ..Default::default() };
        for &i in max {
            (c.rotor_rpm[i], c.rotor_rpm_unclamped[i]) = (7000.0, 8100.0);
            c.saturated_mask |= 1 << i;
        }
        for &i in min {
            (c.rotor_rpm[i], c.rotor_rpm_unclamped[i]) = (0.0, -900.0);
            c.saturated_mask |= 1 << i;
        }
        story.command(ORIGIN + ms * MS, &c, out);
    }

    #[test]
    fn saturation_episodes_say_how_long_which_rotors_and_which_bound() {
        let mut story = Story::new(ORIGIN);
        let mut out = vec![];
        for ms in 0..6000 {
            let (max, min): (&[usize], &[usize]) = match ms {
                // Continuous, 350 ms: rotors 1 and 3 at max, 2 at min for part of it.
                4020..4370 if ms < 4100 => (&[1, 3], &[2]),
                4020..4370 => (&[1, 3], &[]),
                // On and off (3 ms of every 4) for 200 ms: 150 ms of it, rotor 0 at both bounds.
                5000..5200 if ms % 4 == 1 => (&[], &[0]),
                5000..5200 if ms % 4 != 2 => (&[0], &[]),
                _ => (&[], &[]),
            };
            command(&mut story, ms, max, min, &mut out);
        }
        let texts: Vec<&str> = out.iter().map(|l| l.text.as_str()).collect();
        assert_eq!(
            texts,
            [
                "4.020 s: rotors saturated for 350 ms (rotors 2 and 4 at max, 3 at min)",
                "5.000 s: rotors saturated for 150 ms within 200 ms (rotor 1 at both bounds)",
            ]
        );
        assert_eq!(out[0].time_ns, ORIGIN + 4470 * MS, "told once the gap has passed");
        assert_eq!(out[0].name, "attitude-ctl");
    }

    #[test]
    fn a_pause_of_the_commands_ends_a_saturation_episode_without_counting_as_saturated() {
        let mut story = Story::new(ORIGIN);
        let mut out = vec![];
        for ms in (0..1100).filter(|ms| !(500..800).contains(ms)) {
            command(&mut story, ms, if (400..900).contains(&ms) { &[3] } else { &[] }, &[], &mut out);
        }
        let texts: Vec<&str> = out.iter().map(|l| l.text.as_str()).collect();
        assert_eq!(
            texts,
            [
                "0.400 s: rotors saturated for 99 ms (rotor 4 at max)",
                "0.800 s: rotors saturated for 100 ms (rotor 4 at max)"
            ]
        );
        assert_eq!(out[0].time_ns, ORIGIN + 800 * MS, "told when the commands came back");
    }

    #[test]
    fn saturation_open_at_the_end_is_told_to_the_end() {
        let mut story = Story::new(ORIGIN);
        let mut out = vec![];
        for ms in 0..1000 {
            command(&mut story, ms, if ms >= 900 { &[2] } else { &[] }, &[], &mut out);
        }
        assert!(out.is_empty());
        story.finish(ORIGIN + 1000 * MS, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].text, "0.900 s: rotors saturated for 100 ms (rotor 3 at max)");
    }

    #[test]
    fn durations_read_in_their_unit() {
        let cases =
            [(0, "0 µs"), (420_000, "420 µs"), (1_800_000, "1.8 ms"), (12_000_000, "12 ms"), (350_000_000, "350 ms")];
        for (ns, text) in cases {
            assert_eq!(duration_text(ns), text);
        }
        assert_eq!(duration_text(2_345_000_000), "2.35 s");
        assert_eq!(rotors_text(0b1011), "1, 2 and 4");
    }

    #[test]
    fn the_live_view_gets_a_few_lines_a_second_per_producer_and_a_count_of_the_rest() {
        let mut fold = LiveFold::default();
        let mut notes = vec![];
        let passed: Vec<bool> =
            (0..42).map(|i| fold.pass("attitude-ctl", 3, ORIGIN + i * 10 * MS, &mut notes)).collect();
        assert_eq!(passed.iter().filter(|p| **p).count(), LIVE_LINES_PER_WINDOW as usize);
        assert!(passed[..5].iter().all(|p| *p), "the first ones go through");
        // Another producer in the same window has its own budget.
        assert!(fold.pass("plant", 2, ORIGIN + 500 * MS, &mut notes));
        assert!(notes.is_empty() && fold.pending());
        fold.due(ORIGIN + 999 * MS, &mut notes);
        assert!(notes.is_empty(), "the window has not ended");
        fold.due(ORIGIN + 1000 * MS, &mut notes);
        assert_eq!(notes.len(), 1);
        assert_eq!(
            notes[0].text,
            "37 more lines from attitude-ctl folded in the last 1.00 s (the live view shows 5 a second per process; the run's log file has every line)"
        );
        assert_eq!((notes[0].time_ns, notes[0].level), (ORIGIN + 1000 * MS, 3));
        assert!(!fold.pending());
        // A new window: lines pass again; the end of the run tells what is still folded.
        let passed: Vec<bool> =
            (0..7).map(|i| fold.pass("attitude-ctl", 2, ORIGIN + 2000 * MS + i, &mut notes)).collect();
        assert_eq!(passed, [true, true, true, true, true, false, false]);
        fold.finish(ORIGIN + 2500 * MS, &mut notes);
        assert_eq!(notes.len(), 2);
        assert!(
            notes[1].text.starts_with("2 more lines from attitude-ctl folded in the last 500 ms"),
            "{}",
            notes[1].text
        );
    }

    /// A live view that keeps the `/log` texts it was offered.
    struct LiveLog(std::sync::Arc<std::sync::Mutex<(Option<u16>, Vec<String>)>>);

    impl crate::live::LiveTap for LiveLog {
        fn channel(&mut self, id: u16, info: &crate::live::ChannelInfo) {
            if info.topic == crate::encode::LOG_TOPIC {
                self.0.lock().unwrap().0 = Some(id);
            }
        }
        fn offer(&mut self, id: u16, _: u64, payload: &[u8]) {
            use foxglove::Decode;
            let mut seen = self.0.lock().unwrap();
            if seen.0 == Some(id) {
                seen.1.push(foxglove::schemas::Log::decode(payload).unwrap().message);
            }
        }
    }

    #[test]
    fn the_sink_writes_every_line_to_the_file_and_a_few_with_a_count_to_the_live_view() {
        use crate::{McapSink, TimeBase};
        use rig_contract::sink::MessageSink;
        // GIVEN 40 warnings from the plant in 40 ms, the plant's timing with a miss in the next second
        let seen = std::sync::Arc::new(std::sync::Mutex::new((None, vec![])));
        let mut buf = Vec::new();
        {
            let time = TimeBase::Sim { start_utc_ns: ORIGIN };
            let mut sink = McapSink::new(&mut buf, time).unwrap().with_live(Box::new(LiveLog(seen.clone())));
            for k in 0..1500u64 {
                let h = Header { seq: k, sim_time_ns: k * MS, mono_time_ns: 0 };
                if k < 40 {
                    sink.run_event(&RunEvent::new(h, Role::Plant, event_kind::WARNING, 2, &format!("warning {k}")));
                }
                let (_, mut t) = cycle(Role::Plant, k, if k == 1100 { 1800 } else { 0 }, u64::from(k >= 1100));
                t.header = h;
                sink.loop_timing(&t);
            }
            sink.finish().unwrap();
        }
        // THEN the file has every warning and the episode; the live view 5 warnings, a note, the episode
        let lines = read_log(&buf).unwrap();
        let texts: Vec<&str> = lines.iter().map(|l| l.text.as_str()).collect();
        assert_eq!(texts.len(), 41, "{texts:?}");
        assert_eq!(texts[39], "warning 39");
        assert_eq!(texts[40], "1.100 s: plant: 1 deadline miss (1.8 ms late; deadline 1.0 ms)");
        assert_eq!(lines[40].time_ns, ORIGIN + 1201 * MS);
        let live = seen.lock().unwrap().1.clone();
        assert_eq!(live.len(), 7, "{live:?}");
        assert_eq!(live[..5], ["warning 0", "warning 1", "warning 2", "warning 3", "warning 4"]);
        assert!(live[5].starts_with("35 more lines from plant folded in the last 1.00 s"), "{}", live[5]);
        assert_eq!(live[6], texts[40]);
    }
}
