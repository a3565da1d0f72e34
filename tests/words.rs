//! What a person reads names only what exists and reads as text, not as Rust (issue 25 point 4
//! and 5): every `rig <command> --flag` the README and docs name is one `rig` has, and the output
//! of the subcommands on shipped scenarios holds no debug formatting.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::common::{fresh_dir, rig, scenario_path};

fn text(out: &std::process::Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// The subcommands `rig --help` lists.
fn subcommands() -> BTreeSet<String> {
    let help = text(&rig(&["--help"]));
    let commands = help.split("Commands:").nth(1).expect("`rig --help` lists its commands");
    let commands = commands.split("Options:").next().unwrap_or(commands);
    commands.lines().filter_map(|l| l.split_whitespace().next()).map(str::to_string).collect()
}

/// The long flags (and their aliases) that `rig <sub> --help` lists, `--help` among them.
fn flags_of(sub: &str) -> BTreeSet<String> {
    let help = text(&rig(&[sub, "--help"]));
    let mut flags = BTreeSet::new();
    for word in help.split(|c: char| c.is_whitespace() || c == ',' || c == '[' || c == ']' || c == '=') {
        if let Some(name) = word.strip_prefix("--") {
            let name: String = name.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '-').collect();
            if !name.is_empty() {
                flags.insert(name);
            }
        }
    }
    flags
}

/// Every markdown file a newcomer reads: the README and everything under docs/.
fn documents() -> Vec<PathBuf> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut files = vec![root.join("README.md")];
    let mut stack = vec![root.join("docs")];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "md") {
                files.push(p);
            }
        }
    }
    files
}

/// The `rig ...` commands a document shows: in inline code (`` `rig sim --out DIR` ``) and on
/// the lines of code blocks (comments left out), where `rig` (or a path to it) stands where a
/// shell reads a command; as (line number, the words after `rig`).
fn commands_in(doc: &str) -> Vec<(usize, Vec<String>)> {
    let mut found = vec![];
    let mut in_block = false;
    for (n, line) in doc.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            in_block = !in_block;
            continue;
        }
        let spans: Vec<&str> = if in_block {
            let code = line.split(" #").next().unwrap_or("");
            vec![code.split("//").next().unwrap_or("")]
        } else {
            line.split('`').skip(1).step_by(2).collect()
        };
        for span in spans {
            let tokens: Vec<&str> = span.split_whitespace().collect();
            for (i, t) in tokens.iter().enumerate() {
                let is_rig = *t == "rig" || t.ends_with("/rig");
                let at_command = i == 0
                    || matches!(tokens[i - 1], "$" | "&&" | "||" | "|" | ";" | "sudo" | "time" | "exec")
                    || tokens[i - 1].contains('=');
                if !(is_rig && at_command) {
                    continue;
                }
                let words: Vec<String> = tokens[i + 1..]
                    .iter()
                    .take_while(|w| !matches!(**w, "&&" | "||" | "|" | ";" | ">" | "2>&1"))
                    .map(|w| w.to_string())
                    .collect();
                if words.first().is_some_and(|w| w.chars().next().is_some_and(|c| c.is_ascii_lowercase())) {
                    found.push((n + 1, words));
                }
            }
        }
    }
    found
}

#[test]
fn the_docs_name_only_commands_and_flags_that_exist() {
    let subs = subcommands();
    assert!(subs.contains("sim") && subs.contains("run") && subs.contains("report"), "{subs:?}");
    let mut flags: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut wrong = vec![];
    for file in documents() {
        let doc = std::fs::read_to_string(&file).unwrap();
        let name = file.strip_prefix(env!("CARGO_MANIFEST_DIR")).unwrap().display().to_string();
        for (line, words) in commands_in(&doc) {
            // `rig plant|attitude-ctl ...` names several commands at once.
            let alternatives: Vec<&str> = words[0].split('|').collect();
            if let Some(bad) = alternatives.iter().find(|a| !subs.contains(**a)) {
                wrong.push(format!("{name}:{line}: `rig {bad}` is not a command of rig ({})", join(&subs)));
                continue;
            }
            if alternatives.len() > 1 {
                continue;
            }
            let sub = &words[0];
            let known = flags.entry(sub.clone()).or_insert_with(|| flags_of(sub));
            for w in &words[1..] {
                if let Some(flag) = w.strip_prefix("--") {
                    let flag: String = flag.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '-').collect();
                    if !flag.is_empty() && !known.contains(&flag) {
                        wrong.push(format!("{name}:{line}: `rig {sub} --{flag}`: rig {sub} has no --{flag}"));
                    }
                }
            }
        }
    }
    assert!(wrong.is_empty(), "the docs name what rig does not have:\n{}", wrong.join("\n"));
}

fn join(s: &BTreeSet<String>) -> String {
    s.iter().cloned().collect::<Vec<_>>().join(", ")
}

/// Debug formatting that reached a person: `Some(1)`, `RtRequest { core: ..`, `RunLate`.
fn debug_text(out: &str) -> Vec<String> {
    const MARKS: [&str; 8] = ["Some(", "None,", "Ok(", "Err(", "RtRequest", "RunLate", " { ", "\\\""];
    out.lines().filter(|l| MARKS.iter().any(|m| l.contains(m))).map(str::to_string).collect()
}

fn assert_reads_as_text(what: &str, out: &std::process::Output) {
    let t = text(out);
    let found = debug_text(&t);
    assert!(found.is_empty(), "`rig {what}` printed debug text:\n{}\n--- all of it:\n{t}", found.join("\n"));
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn the_subcommands_print_text_not_rust() {
    let dir = fresh_dir("words");
    let mut runs = vec![];
    for name in ["default", "events-law-switch", "ch5-sat-eps-0.1", "sensors-gps"] {
        let scenario = scenario_path(name);
        assert_reads_as_text(&format!("check {name}"), &rig(&["check", s(&scenario)]));
        let out_dir = dir.join(name);
        let out = rig(&["sim", s(&scenario), "--duration", "1", "--out", s(&out_dir)]);
        assert!(out.status.success(), "{}", text(&out));
        assert_reads_as_text(&format!("sim {name}"), &out);
        runs.push(out_dir.join("run.mcap"));
    }
    let log = s(&runs[0]);
    assert_reads_as_text("report", &rig(&["report", log]));
    assert_reads_as_text("layout", &rig(&["layout", log, "-o", s(&dir.join("layout.json"))]));
    assert_reads_as_text("recover", &rig(&["recover", log, "-o", s(&dir.join("recovered.mcap"))]));
    let compare = rig(&["report", "--compare", log, s(&runs[1]), "-o", s(&dir.join("compare"))]);
    assert_reads_as_text("report --compare", &compare);
    assert_reads_as_text("doctor", &rig(&["doctor"]));
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    for mode in ["lockstep", "realtime"] {
        let out = rig(&["run", "--mode", mode, "--duration", "0.5", "--out", s(&dir.join(mode))]);
        assert!(out.status.success(), "{}", text(&out));
        assert_reads_as_text(&format!("run --mode {mode}"), &out);
    }
}

#[test]
fn debug_text_is_recognised() {
    let found = debug_text("ok line\nrequested RtRequest { core: Some(1) }\nwake Sleep; miss policy RunLate\n");
    assert_eq!(found.len(), 2);
    assert!(debug_text("core 1, SCHED_FIFO 80, memory locked; wake: sleep; miss policy: run_late").is_empty());
}
