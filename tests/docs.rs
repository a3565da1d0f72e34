//! The docs' commands run (issue 29, decision 0040): every ` ```sh ` and ` ```console ` block of
//! README.md and docs/ is executed on the built `rig`, in a fresh folder that sees the
//! repository's `scenarios/`, `sweeps/` and `examples/`, and a `console` block's output is
//! compared with what it shows. A block that needs what a test machine may lack says so after
//! its language (` ```sh root `) and is skipped here, where the tests that have it run the same
//! thing (`tests/rig.rs`, `tests/slurm.rs`, `tests/remote.rs`, `tests/python_attitude.rs`).
//! And docs/contract.md's Python skeleton flies the default scenario in lockstep.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::fresh_dir;

/// What a block may need that the docs runner does not give it, and why it is skipped.
const MARKS: [(&str, &str); 8] = [
    ("root", "real-time settings or a whole real-time rig run (tests/rig.rs runs rigs)"),
    ("slurm", "a Slurm cluster (tests/slurm.rs has a one-node one)"),
    ("kubernetes", "a Kubernetes cluster (deploy/k8s-indexed-job.yaml)"),
    ("remote", "two hosts (tests/remote.rs, in network namespaces)"),
    ("python", "a virtualenv from PyPI (tests/python_attitude.rs and the skeleton test below)"),
    ("long", "longer than the docs runner's budget (benchmarks, whole sweeps, the full CI)"),
    ("synopsis", "a form with placeholders (SCENARIO, PROGRAM), not a command to copy"),
    ("live", "a viewer connected to a live run (scripts/viewer-check)"),
];

/// The longest a block may take, s.
const BLOCK_TIMEOUT_S: u64 = 120;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// README.md and every markdown file under docs/.
fn documents() -> Vec<PathBuf> {
    let mut files = vec![root().join("README.md")];
    let mut stack = vec![root().join("docs")];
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
    files.sort();
    files
}

/// A fenced block: where it is, its language, its marks and its text.
struct Block {
    place: String,
    lang: String,
    marks: Vec<String>,
    text: String,
}

fn blocks(file: &Path) -> Vec<Block> {
    let doc = std::fs::read_to_string(file).unwrap();
    let name = file.strip_prefix(root()).unwrap().display().to_string();
    let mut out = vec![];
    let mut open: Option<(usize, String, Vec<String>, String)> = None;
    for (n, line) in doc.lines().enumerate() {
        let t = line.trim_start();
        if let Some(info) = t.strip_prefix("```") {
            match open.take() {
                Some((start, lang, marks, text)) => {
                    out.push(Block { place: format!("{name}:{}", start + 1), lang, marks, text })
                }
                None => {
                    let mut words = info.split_whitespace().map(str::to_string);
                    let lang = words.next().unwrap_or_default();
                    open = Some((n, lang, words.collect(), String::new()));
                }
            }
            continue;
        }
        if let Some((_, _, _, text)) = open.as_mut() {
            text.push_str(line);
            text.push('\n');
        }
    }
    out
}

/// A folder where the docs' relative paths resolve: links to the repository's inputs.
fn workspace(tag: &str) -> PathBuf {
    let d = fresh_dir(tag);
    for input in ["scenarios", "sweeps", "examples", "layouts", "docs"] {
        std::os::unix::fs::symlink(root().join(input), d.join(input)).unwrap();
    }
    d
}

/// A reader's `cargo run --release -- X` is `rig X` here: the built binary is on the PATH.
fn as_run_here(script: &str) -> String {
    script.replace("cargo run --release --", "rig")
}

/// Runs `script` with `sh -e` in `dir`, the built `rig` first on the PATH; (success, output).
fn run_script(script: &str, dir: &Path) -> (bool, String) {
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_rig"));
    let path = format!("{}:{}", bin.parent().unwrap().display(), std::env::var("PATH").unwrap_or_default());
    // One pipe for both streams, so the output reads in the order a terminal shows it.
    let script = format!("exec 2>&1\n{}", as_run_here(script));
    let mut child = Command::new("sh")
        .args(["-e", "-c", &script])
        .current_dir(dir)
        .env("PATH", path)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("sh starts");
    let start = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if start.elapsed() > Duration::from_secs(BLOCK_TIMEOUT_S) {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            return (false, format!("timed out after {BLOCK_TIMEOUT_S} s\n{}", text(&out)));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    (out.status.success(), text(&out))
}

fn text(out: &std::process::Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// Whether `line` is what `pattern` shows: `[..]` stands for any text.
fn line_matches(pattern: &str, line: &str) -> bool {
    let parts: Vec<&str> = pattern.split("[..]").collect();
    if parts.len() == 1 {
        return pattern.trim_end() == line.trim_end();
    }
    let mut rest = line;
    for (i, part) in parts.iter().enumerate() {
        if i == 0 {
            let Some(r) = rest.strip_prefix(part) else { return false };
            rest = r;
        } else if i == parts.len() - 1 {
            return rest.trim_end().ends_with(part.trim_end());
        } else {
            let Some(at) = rest.find(part) else { return false };
            rest = &rest[at + part.len()..];
        }
    }
    true
}

/// Whether `actual` shows `expected`'s lines in order; a `...` line stands for any lines.
fn output_matches(expected: &[&str], actual: &str) -> Result<(), String> {
    let lines: Vec<&str> = actual.lines().collect();
    let mut at = 0;
    let mut gap = false;
    for want in expected {
        if want.trim() == "..." {
            gap = true;
            continue;
        }
        let found = if gap {
            (at..lines.len()).find(|&i| line_matches(want, lines[i]))
        } else {
            (at < lines.len() && line_matches(want, lines[at])).then_some(at)
        };
        match found {
            Some(i) => at = i + 1,
            None => return Err(format!("expected the line\n  {want}\nafter line {at} of the output")),
        }
        gap = false;
    }
    if !gap && at < lines.len() {
        return Err(format!("the output goes on past what the block shows, from\n  {}", lines[at]));
    }
    Ok(())
}

/// A `console` block: `$ command` lines, each followed by the output it shows; a last line
/// `[exit N]` says the command exits with N (else it must succeed).
fn run_console(block: &Block, dir: &Path) -> Result<(), String> {
    let mut steps: Vec<(String, Vec<&str>)> = vec![];
    for line in block.text.lines() {
        match line.strip_prefix("$ ") {
            Some(cmd) => steps.push((cmd.to_string(), vec![])),
            None => match steps.last_mut() {
                Some((_, out)) => out.push(line),
                None => return Err("a console block starts with a `$ command` line".into()),
            },
        }
    }
    for (cmd, mut expected) in steps {
        let status = match expected.last().and_then(|l| l.strip_prefix("[exit ")).and_then(|l| l.strip_suffix(']')) {
            Some(n) => {
                let n: i32 = n.parse().map_err(|_| format!("`{cmd}`: `[exit {n}]` is not a status"))?;
                expected.pop();
                n
            }
            None => 0,
        };
        let cmd_with_status = format!("{cmd}\necho \"[exit $?]\"");
        let (_, out) = run_script(&format!("set +e\n{cmd_with_status}"), dir);
        let Some((out, got)) = out
            .trim_end()
            .rsplit_once('\n')
            .map(|(o, l)| (o.to_string(), l.to_string()))
            .or_else(|| out.trim_end().starts_with("[exit ").then(|| (String::new(), out.trim_end().to_string())))
        else {
            return Err(format!("`{cmd}`: no exit status in\n{out}"));
        };
        if got != format!("[exit {status}]") {
            return Err(format!("`{cmd}` ended with {got}, the page says [exit {status}]:\n{out}"));
        }
        output_matches(&expected, &out).map_err(|e| format!("`{cmd}`: {e}\n--- its output:\n{out}"))?;
    }
    Ok(())
}

#[test]
fn the_docs_commands_run() {
    let start = Instant::now();
    let (mut ran, mut skipped, mut failures) = (0, 0, vec![]);
    for file in documents() {
        // A page is one reader's session: its blocks run in order in one folder.
        let stem = file.strip_prefix(root()).unwrap().display().to_string().replace(['/', '.'], "-");
        let mut dir: Option<PathBuf> = None;
        for block in blocks(&file) {
            if block.lang != "sh" && block.lang != "console" {
                continue;
            }
            if let Some(bad) = block.marks.iter().find(|m| !MARKS.iter().any(|(k, _)| k == *m)) {
                let known: Vec<&str> = MARKS.iter().map(|(k, _)| *k).collect();
                failures.push(format!("{}: unknown mark `{bad}` (the marks: {})", block.place, known.join(", ")));
                continue;
            }
            if !block.marks.is_empty() {
                skipped += 1;
                continue;
            }
            let dir = dir.get_or_insert_with(|| workspace(&format!("docs-{stem}"))).clone();
            let t = Instant::now();
            let result = if block.lang == "console" {
                run_console(&block, &dir)
            } else {
                let (ok, out) = run_script(&block.text, &dir);
                if ok { Ok(()) } else { Err(format!("failed:\n{}\n--- its output:\n{out}", block.text)) }
            };
            eprintln!("{}: {} block, {:.1} s", block.place, block.lang, t.elapsed().as_secs_f64());
            if let Err(e) = result {
                failures.push(format!("{}: {e}", block.place));
            }
            ran += 1;
        }
        if let Some(d) = dir {
            let _ = std::fs::remove_dir_all(d);
        }
    }
    eprintln!("docs: {ran} blocks ran, {skipped} marked and skipped, in {:.1} s", start.elapsed().as_secs_f64());
    assert!(ran >= 5, "only {ran} blocks ran: is the runner finding the docs?");
    assert!(failures.is_empty(), "docs' commands that do not do what the docs say:\n\n{}", failures.join("\n\n"));
}

#[test]
fn the_runner_compares_output_as_documented() {
    assert!(line_matches("wall time [..] s, [..]x real time", "wall time 0.542 s, 18x real time"));
    assert!(!line_matches("no divergence", "diverged at 2.0 s"));
    assert!(output_matches(&["a", "...", "d"], "a\nb\nc\nd\n").is_ok());
    assert!(output_matches(&["a", "d"], "a\nb\nd\n").is_err());
    assert!(output_matches(&["a"], "a\nb\n").is_err(), "unshown output must be marked with ...");
    assert!(output_matches(&["a", "..."], "a\nb\n").is_ok());
}

/// docs/contract.md's Python skeleton, copied out of the page as a reader would, flies the
/// default scenario in lockstep as the rig's own attitude loop does.
#[test]
fn the_contract_skeleton_flies_the_default_scenario_in_lockstep() {
    let page = std::fs::read_to_string(root().join("docs/contract.md")).unwrap();
    let python_blocks: Vec<Block> =
        blocks(&root().join("docs/contract.md")).into_iter().filter(|b| b.lang == "python").collect();
    assert_eq!(python_blocks.len(), 1, "docs/contract.md has one Python block, the skeleton");
    let skeleton = &python_blocks[0].text;
    let lines = skeleton.lines().filter(|l| !l.trim().is_empty()).count();
    assert!(lines <= 60, "the skeleton is {lines} lines: the page promises about 40");
    assert!(page.contains("## 8. A loop in 40 lines of Python"));

    let python = crate::python_attitude::venv_python();
    let dir = fresh_dir("docs-skeleton");
    std::fs::write(dir.join("skeleton.py"), skeleton).unwrap();
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let fly = |tag: &str, external: bool| {
        let out_dir = dir.join(tag);
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_rig"));
        cmd.args(["run", "--mode", "lockstep", "--duration", "3", "--out"]).arg(&out_dir);
        if external {
            // As the page says: the example's folder holds the layouts, the ports and the law.
            let pythonpath = format!("PYTHONPATH={}", root().join("examples/python-attitude").display());
            cmd.args(["--external", "attitude", "--external-cmd", "env", &pythonpath])
                .arg(&python)
                .arg(dir.join("skeleton.py"));
        }
        let out = cmd.output().unwrap();
        let log = std::fs::read_to_string(out_dir.join("external-attitude.log")).unwrap_or_default();
        assert!(out.status.success(), "{tag}: rig run failed:\n{}\n--- the skeleton's output:\n{log}", text(&out));
        let s = std::fs::read_to_string(out_dir.join("summary.json")).unwrap();
        rig_metrics::Summary::from_json(&s).unwrap()
    };
    let skel = fly("skeleton", true);
    let own = fly("built-in", false);
    assert!(skel.divergence.is_none());
    for axis in ["x", "y", "z", "roll", "pitch", "yaw"] {
        let (a, b) = (skel.axes[axis].rms_error, own.axes[axis].rms_error);
        eprintln!("{axis}: RMS error skeleton {a:e}, built-in {b:e}");
        assert!((a - b).abs() <= 1e-6 * b.abs().max(1e-9), "{axis}: RMS error {a} against the built-in loop's {b}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// GitHub's anchor of a heading: lower case, spaces to dashes, other punctuation dropped.
fn anchor(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// Every relative link of README.md, CHANGELOG.md and docs/ names a file that exists, and an
/// anchor into a markdown file names one of its headings (pages moved in issue 29 link each other).
#[test]
fn the_docs_links_resolve() {
    let mut files = documents();
    files.push(root().join("CHANGELOG.md"));
    let mut broken = vec![];
    for file in &files {
        let doc = std::fs::read_to_string(file).unwrap();
        let name = file.strip_prefix(root()).unwrap().display().to_string();
        for link in doc.split("](").skip(1).filter_map(|rest| rest.split([')', ' ']).next()) {
            if link.starts_with("http") || link.starts_with("mailto:") {
                continue;
            }
            let (path, fragment) = link.split_once('#').unwrap_or((link, ""));
            let target = if path.is_empty() { file.clone() } else { file.parent().unwrap().join(path) };
            if !target.exists() {
                broken.push(format!("{name}: {link}: no such file"));
                continue;
            }
            if !fragment.is_empty() && target.extension().is_some_and(|x| x == "md") {
                let text = std::fs::read_to_string(&target).unwrap();
                let found = text
                    .lines()
                    .filter_map(|l| l.strip_prefix('#').map(|h| h.trim_start_matches('#')))
                    .any(|h| anchor(h) == fragment);
                if !found {
                    broken.push(format!("{name}: {link}: no heading with that anchor"));
                }
            }
        }
    }
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}
