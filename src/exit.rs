//! Every exit status `rig` gives, decided here ([`Exit::TABLE`] says each in words;
//! `docs/reference/cli.md` is generated from it).

use std::process::ExitCode;

/// How a `rig` command ended, as its exit status says it to a shell or CI.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exit {
    /// 0: done; the flight did not diverge and every verdict held (`--help` and `--version` too).
    Success,
    /// 1: the vehicle diverged (the run itself completed and wrote its files).
    Diverged,
    /// 2: an error: a mistake on the command line (clap's usage errors), a scenario or sweep that
    /// fails its checks, a file that cannot be read or written. Nothing flew, or what did is lost.
    Error,
    /// 3: part of the work failed: a process of a rig run (named, with its exit status or
    /// signal), or a run of a sweep (a row of its table with the error).
    Failed,
    /// 4: a verdict (or the `--golden` comparison) did not hold.
    VerdictFailed,
    /// 5: `rig report` or `rig recover` met a damaged log (docs/guide/log.md, "Damaged logs").
    DamagedLog,
    /// 130 (128 + SIGINT): interrupted by Ctrl-C; what was made so far is kept.
    Interrupted,
    /// 128 + N: a role process (`rig plant`, ...) that signal N stopped before the launcher's
    /// STOP, as a shell reports it (the launcher then counts the run failed).
    Signal(i32),
    /// The exit status of the role `rig join` started on this host, passed on as it was (1 when
    /// a signal ended it).
    Joined(u8),
}

/// What a flight, or a sweep of them, came to: the facts its exit status is chosen from.
#[derive(Clone, Copy, Debug, Default)]
pub struct Ending {
    /// Ctrl-C stopped it.
    pub interrupted: bool,
    /// A process of the run, or a run of the sweep, failed.
    pub failed: bool,
    /// A verdict or the golden comparison did not hold.
    pub verdicts_failed: bool,
    /// The vehicle diverged.
    pub diverged: bool,
}

impl Exit {
    /// Every status and its meaning, for people: what `docs/reference/cli.md` lists (a test
    /// keeps it equal to [`Exit::code`]).
    pub const TABLE: [(&'static str, &'static str); 9] = [
        ("0", "done: the flight did not diverge and every verdict held (`--help` and `--version` too)"),
        ("1", "the vehicle diverged (the run itself completed and wrote its files)"),
        (
            "2",
            "an error: a mistake on the command line, a scenario or sweep that fails its checks, a file \
             that cannot be read or written; nothing flew, or what did is lost",
        ),
        (
            "3",
            "part of the work failed: a process of a rig run (named, with its exit status or signal), or \
             a run of a sweep (a row of its table with the error)",
        ),
        ("4", "a verdict (or the `--golden` comparison) did not hold"),
        ("5", "`rig report` or `rig recover` met a damaged log"),
        ("130", "interrupted by Ctrl-C (128 + SIGINT); what was made so far is kept"),
        (
            "128 + N",
            "a role process (`rig plant`, ...) that signal N stopped before the launcher's STOP, as a shell \
             reports it",
        ),
        (
            "the joined role's",
            "`rig join`: the exit status of the role it started on this host (1 when a signal ended it)",
        ),
    ];

    /// The status of a flight or a sweep: the most serious of what happened, in this order
    /// (an interrupted run's other figures are incomplete; a failed process may explain a failed
    /// verdict; a verdict is what CI asked about, a divergence without one is the run's result).
    pub fn of(e: Ending) -> Self {
        if e.interrupted {
            Self::Interrupted
        } else if e.failed {
            Self::Failed
        } else if e.verdicts_failed {
            Self::VerdictFailed
        } else if e.diverged {
            Self::Diverged
        } else {
            Self::Success
        }
    }

    /// The number the process exits with.
    pub fn code(self) -> u8 {
        match self {
            Self::Success => 0,
            Self::Diverged => 1,
            Self::Error => 2,
            Self::Failed => 3,
            Self::VerdictFailed => 4,
            Self::DamagedLog => 5,
            Self::Interrupted => 130,
            // Signals are 1 to 64 on Linux: 129 to 192, never past a byte.
            Self::Signal(n) => 128u8.saturating_add(n.clamp(0, 127) as u8),
            Self::Joined(code) => code,
        }
    }
}

impl From<Exit> for ExitCode {
    fn from(e: Exit) -> Self {
        ExitCode::from(e.code())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_most_serious_ending_decides_the_status() {
        let all = Ending { interrupted: true, failed: true, verdicts_failed: true, diverged: true };
        assert_eq!(Exit::of(all), Exit::Interrupted);
        assert_eq!(Exit::of(Ending { interrupted: false, ..all }), Exit::Failed);
        assert_eq!(
            Exit::of(Ending { verdicts_failed: true, diverged: true, ..Ending::default() }),
            Exit::VerdictFailed
        );
        assert_eq!(Exit::of(Ending { diverged: true, ..Ending::default() }), Exit::Diverged);
        assert_eq!(Exit::of(Ending::default()), Exit::Success);
    }

    #[test]
    fn the_numbers_are_the_tables() {
        let codes: Vec<u8> = [
            Exit::Success,
            Exit::Diverged,
            Exit::Error,
            Exit::Failed,
            Exit::VerdictFailed,
            Exit::DamagedLog,
            Exit::Interrupted,
            Exit::Signal(15),
            Exit::Joined(7),
        ]
        .into_iter()
        .map(Exit::code)
        .collect();
        assert_eq!(codes, [0, 1, 2, 3, 4, 5, 130, 143, 7]);
        // The table people read says the same numbers, in the same order.
        for (row, code) in Exit::TABLE.iter().zip(&codes[..7]) {
            assert_eq!(row.0, code.to_string(), "{row:?}");
        }
        assert_eq!(Exit::TABLE[7].0, "128 + N");
    }
}
