//! Sharded sweeps: `rig sweep FILE --shard K/N --out DIR` and `rig sweep-merge DIR`.

use std::path::{Path, PathBuf};

use crate::common::{fresh_dir, rig};
use crate::rig::ONE_RIG_AT_A_TIME;
use crate::sweep::{csv_rows, small_sweep};

fn text(o: &std::process::Output) -> String {
    format!("{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

fn shard(file: &Path, k: usize, n: usize, out: &Path, extra: &[&str]) -> std::process::Output {
    let spec = format!("{k}/{n}");
    let mut args = vec!["sweep", file.to_str().unwrap(), "--shard", &spec, "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    rig(&args)
}

fn merge(dir: &Path) -> std::process::Output {
    rig(&["sweep-merge", dir.to_str().unwrap()])
}

/// Every file under `dir` (relative path, bytes), links followed, in name order.
fn tree(dir: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(root: &Path, d: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        let mut es: Vec<_> = std::fs::read_dir(d).unwrap().map(|e| e.unwrap().path()).collect();
        es.sort();
        for p in es {
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.push((p.strip_prefix(root).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut v = vec![];
    walk(dir, dir, &mut v);
    v
}

/// `runs.csv` without its wall_s column.
fn runs_without_wall(dir: &Path) -> Vec<Vec<String>> {
    let rows = csv_rows(&dir.join("runs.csv"));
    let wall = rows[0].iter().position(|h| h == "wall_s").unwrap();
    rows.into_iter()
        .map(|mut r| {
            r.remove(wall);
            r
        })
        .collect()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

#[test]
fn a_sweep_sharded_and_merged_writes_the_unsharded_sweeps_files() {
    let d = fresh_dir("shards-equal");
    let file = small_sweep(&d, "");
    let (whole, sharded) = (d.join("whole"), d.join("sharded"));
    let o = rig(&["sweep", file.to_str().unwrap(), "--out", whole.to_str().unwrap(), "--duration", "0.5"]);
    assert!(o.status.success(), "{}", text(&o));
    // Four shards at once into one folder, as a job array's tasks write it.
    let outs: Vec<std::process::Output> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..4)
            .map(|k| {
                let (file, sharded) = (&file, &sharded);
                s.spawn(move || shard(file, k, 4, sharded, &["--duration", "0.5", "--jobs", "1"]))
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (k, o) in outs.iter().enumerate() {
        let t = text(o);
        assert!(o.status.success(), "shard {k}: {t}");
        // Its own share, labelled as a shard's: four runs of the sixteen.
        assert!(t.contains(&format!("# Shard {k}-of-4 of sweep `small`: 4 of its runs")), "{t}");
        assert!(t.contains("4 of the sweep's 16 runs"), "{t}");
        let a = sharded.join(format!("shards/{k}-of-4/attempt-1"));
        let m = json(&a.join("shard.json"));
        assert_eq!(m["state"], "complete", "{m}");
        assert_eq!(m["cells"], serde_json::json!([k, k + 4, k + 8, k + 12]));
        assert_eq!(m["counts"]["ok"], 4);
        assert_eq!(
            m["build"]["exe"].as_str().unwrap(),
            std::fs::canonicalize(env!("CARGO_BIN_EXE_rig")).unwrap().to_str().unwrap()
        );
        assert_eq!(m["build"]["size"], std::fs::metadata(env!("CARGO_BIN_EXE_rig")).unwrap().len());
        assert!(m["host"]["libc"].as_str().unwrap().starts_with("glibc 2."), "{m}");
        assert!(!m["host"]["cpu_model"].as_str().unwrap().is_empty() && m["ended_utc"].is_string(), "{m}");
        assert!(m["sweep_file"].as_str().unwrap().ends_with("small.toml"));
        let names: Vec<String> = tree(&a.join("cells")).into_iter().map(|(n, _)| n).collect();
        assert_eq!(names, [k, k + 4, k + 8, k + 12].map(|i| format!("{i:04}.toml")));
        assert_eq!(json(&a.join("progress.json"))["done"], 4);
    }
    // Before the merge, nothing in the folder looks like a sweep's table.
    assert!(!sharded.join("runs.csv").exists() && !sharded.join("table.md").exists());
    let o = merge(&sharded);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("merged 16 runs of sweep `small` from 4 shards") && !t.contains("attempt"), "{t}");
    assert_eq!(runs_without_wall(&sharded), runs_without_wall(&whole));
    for f in ["table.csv", "table.md", "sweep.png"] {
        assert!(std::fs::read(sharded.join(f)).unwrap() == std::fs::read(whole.join(f)).unwrap(), "{f} differs");
    }
    assert!(tree(&sharded.join("cells")) == tree(&whole.join("cells")), "cells/ differ");
    // Twice: the same files.
    let first: Vec<(String, Vec<u8>)> = tree(&sharded).into_iter().filter(|(n, _)| !n.starts_with("shards/")).collect();
    let o = merge(&sharded);
    assert!(o.status.success(), "{}", text(&o));
    let again: Vec<(String, Vec<u8>)> = tree(&sharded).into_iter().filter(|(n, _)| !n.starts_with("shards/")).collect();
    assert!(first == again, "a second merge wrote other files");
    // The unsharded sweep's folder is not a merge's to write over; nor a shard's to join.
    copy_dir(&sharded.join("shards"), &whole.join("shards"));
    let o = merge(&whole);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("unsharded sweep's outputs (runs.csv, not written by a merge)"), "{}", text(&o));
    let o = shard(&file, 0, 4, &whole, &["--duration", "0.5"]);
    assert!(text(&o).contains("holds an unsharded sweep"), "{}", text(&o));
    // And an unsharded sweep does not write beside shards.
    let o = rig(&["sweep", file.to_str().unwrap(), "--out", sharded.to_str().unwrap(), "--force"]);
    assert!(!o.status.success() && text(&o).contains("rig sweep-merge"), "{}", text(&o));
    let _ = std::fs::remove_dir_all(&d);
}

/// Three complete shards of the small sweep (0.2 s runs) in `dir`.
fn three_shards(d: &Path, dir: &Path) -> PathBuf {
    let file = small_sweep(d, "");
    for k in 0..3 {
        let o = shard(&file, k, 3, dir, &["--duration", "0.2"]);
        assert!(o.status.success(), "{}", text(&o));
    }
    file
}

/// The merge refuses, names `says`, and writes nothing.
fn refused(dir: &Path, says: &[&str]) {
    let o = merge(dir);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    for s in says {
        assert!(t.contains(s), "missing `{s}`:\n{t}");
    }
    assert!(t.contains("nothing was written"), "{t}");
    for f in ["runs.csv", "table.csv", "table.md", "sweep.png", "cells", "runs", "merge.json"] {
        assert!(!dir.join(f).exists(), "{f} written: {t}");
    }
}

#[test]
fn a_merge_names_missing_duplicate_foreign_and_other_sweeps_shards_and_writes_nothing() {
    let d = fresh_dir("shards-refused");
    let good = d.join("good");
    let file = three_shards(&d, &good);
    let variant = |tag: &str| {
        let v = d.join(tag);
        copy_dir(&good.join("shards"), &v.join("shards"));
        v
    };
    // A missing shard.
    let v = variant("missing");
    std::fs::remove_dir_all(v.join("shards/1-of-3")).unwrap();
    refused(&v, &["missing: shard 1-of-3"]);
    // Two folders claiming one shard: shard 1's attempt copied in as shard 2's latest.
    let v = variant("duplicate");
    copy_dir(&v.join("shards/1-of-3/attempt-1"), &v.join("shards/2-of-3/attempt-2"));
    refused(
        &v,
        &[
            "duplicate: shard 1-of-3 is claimed by shards/1-of-3/attempt-1 and shards/2-of-3/attempt-2",
            "shards/2-of-3/attempt-2: its shard.json is of shard 1-of-3",
        ],
    );
    // The same shard under two names.
    let v = variant("renamed");
    copy_dir(&v.join("shards/2-of-3"), &v.join("shards/02-of-3"));
    refused(&v, &["duplicate: shard 2-of-3 is claimed by shards/02-of-3/attempt-1 and shards/2-of-3/attempt-1"]);
    // A foreign shard: another sweep file's shard 0, and folders that are no shard at all.
    let other = d.join("other");
    std::fs::create_dir_all(&other).unwrap();
    let other_file = small_sweep(&other, "");
    std::fs::write(
        &other_file,
        std::fs::read_to_string(&other_file).unwrap().replace("name = \"small\"", "name = \"other\""),
    )
    .unwrap();
    let o = shard(&other_file, 0, 3, &other.join("out"), &["--duration", "0.2"]);
    assert!(o.status.success(), "{}", text(&o));
    let v = variant("foreign");
    copy_dir(&other.join("out/shards/0-of-3/attempt-1"), &v.join("shards/0-of-3/attempt-2"));
    std::fs::create_dir_all(v.join("shards/notes")).unwrap();
    std::fs::write(v.join("shards/1-of-3/README"), "x").unwrap();
    refused(
        &v,
        &[
            "the shards are of different sweeps (fingerprints)",
            "sweep `other`",
            "0-of-3 (shards/0-of-3/attempt-2)",
            "foreign: shards/notes is not a shard folder",
            "foreign: shards/1-of-3/README is not an attempt folder",
        ],
    );
    // Issue 26: a digit edited in a shard's results.json was merged.
    let v = variant("edited");
    let p = v.join("shards/1-of-3/attempt-1/results.json");
    let text_before = std::fs::read_to_string(&p).unwrap();
    let at = text_before.find("\"rms_error\": ").unwrap() + "\"rms_error\": ".len();
    let digit = text_before[at..].find(|c: char| c.is_ascii_digit() && c != '0').unwrap() + at;
    let mut edited = text_before.clone().into_bytes();
    edited[digit] = if edited[digit] == b'9' { b'8' } else { edited[digit] + 1 };
    std::fs::write(&p, edited).unwrap();
    refused(&v, &["shards/1-of-3/attempt-1 (shard 1-of-3): results.json does not match its digest"]);
    // A shard of another split.
    let v = variant("split");
    copy_dir(&v.join("shards/0-of-3"), &v.join("shards/0-of-2"));
    refused(
        &v,
        &["shards of different splits: N = 2: shards/0-of-2; N = 3: shards/0-of-3, shards/1-of-3, shards/2-of-3"],
    );
    // A shard started into a folder of another sweep or split is refused before it flies.
    let o = shard(&other_file, 1, 3, &good, &["--duration", "0.2"]);
    let t = text(&o);
    assert!(o.status.code() == Some(2) && t.contains("a shard of another sweep") && t.contains("sweep `small`"), "{t}");
    let o = shard(&file, 1, 3, &good, &["--duration", "0.3"]);
    assert!(
        text(&o).contains("other cells: it or its scenarios were edited since, or other --mode/--duration"),
        "{}",
        text(&o)
    );
    let o = shard(&file, 1, 2, &good, &["--duration", "0.2"]);
    assert!(text(&o).contains("holds shards of a split into 3 (shards/0-of-3), this is shard 1-of-2"), "{}", text(&o));
    assert!(!good.join("shards/1-of-3/attempt-2").exists(), "a refused shard made no attempt");
    // Arguments that cannot make a shard.
    let o = rig(&["sweep", file.to_str().unwrap(), "--shard", "1/3"]);
    assert!(
        text(&o).contains("--shard 1/3 needs --out DIR: every shard of a sweep writes into the same DIR"),
        "{}",
        text(&o)
    );
    let o = rig(&["sweep", file.to_str().unwrap(), "--shard", "3/3", "--out", good.to_str().unwrap()]);
    assert!(text(&o).contains("`3/3` is not a shard: write K/N with 0 <= K < N"), "{}", text(&o));
    let o = shard(&file, 0, 17, &d.join("many"), &[]);
    assert!(text(&o).contains("the sweep has 16 runs, so at most 16 shards"), "{}", text(&o));
    let o = merge(&d.join("empty"));
    assert!(!o.status.success(), "{}", text(&o));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_rerun_is_a_new_attempt_and_the_merge_takes_the_latest_complete_one() {
    let d = fresh_dir("shards-attempts");
    let dir = d.join("out");
    let file = three_shards(&d, &dir);
    let a1 = dir.join("shards/2-of-3/attempt-1");
    let before = tree(&a1);
    // A re-run of shard 2 writes attempt 2 and leaves attempt 1 as it was.
    let o = shard(&file, 2, 3, &dir, &["--duration", "0.2"]);
    assert!(o.status.success() && text(&o).contains("shard 2-of-3 (attempt 2)"), "{}", text(&o));
    assert!(tree(&a1) == before, "attempt 1 was written over");
    // Attempt 1 as a killed shard leaves it: never complete.
    let mut m = json(&a1.join("shard.json"));
    m["state"] = "running".into();
    std::fs::write(a1.join("shard.json"), m.to_string()).unwrap();
    let o = merge(&dir);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("shard 2-of-3: attempt 2 (attempt 1 incomplete (running since"), "{}", text(&o));
    assert_eq!(json(&dir.join("merge.json"))["attempts"][2]["attempt"], 2);
    // A third attempt that dies: the merge takes attempt 2 still, and says why.
    let a3 = dir.join("shards/2-of-3/attempt-3");
    copy_dir(&a1, &a3);
    std::fs::remove_file(a3.join("results.json")).unwrap();
    let o = merge(&dir);
    assert!(o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains("shard 2-of-3: attempt 2 (attempt 1 incomplete (running since")
            && t.contains("attempt 3 incomplete"),
        "{t}"
    );
    // A shard with no complete attempt at all is named incomplete, with its progress.
    let mut m = json(&dir.join("shards/2-of-3/attempt-2/shard.json"));
    m["state"] = "interrupted".into();
    std::fs::write(dir.join("shards/2-of-3/attempt-2/shard.json"), m.to_string()).unwrap();
    let v = d.join("incomplete");
    copy_dir(&dir.join("shards"), &v.join("shards"));
    refused(
        &v,
        &[
            "incomplete: shard 2-of-3 (shards/2-of-3) has no complete attempt",
            "attempt 2: incomplete (interrupted since",
            "5 of 5 runs done",
        ],
    );
    // The survey says the same from the files.
    let s = rig_sweep::shards::survey(&v).unwrap();
    assert_eq!(s.shards, Some(3));
    let st: Vec<_> = s.per_shard.iter().map(|p| (p.state, p.attempt, p.complete_attempt)).collect();
    use rig_sweep::shards::State;
    let done = (State::Complete, Some(1), Some(1));
    assert_eq!(st, [done, done, (State::Incomplete, Some(3), None)]);
    assert_eq!((s.per_shard[0].done, s.per_shard[0].of), (Some(6), Some(6)));
    assert!(s.per_shard[0].host.is_some() && s.per_shard[0].ended_utc.is_some());
    // Before any shard starts, N comes from the Slurm plan.
    let planned = d.join("planned");
    std::fs::create_dir_all(planned.join("slurm")).unwrap();
    std::fs::write(planned.join("slurm/plan.json"), r#"{"shards": 5, "max_parallel": 2}"#).unwrap();
    let s = rig_sweep::shards::survey(&planned).unwrap();
    assert_eq!((s.shards, s.per_shard.len()), (Some(5), 5));
    assert!(s.per_shard.iter().all(|p| p.state == State::None && p.attempt.is_none()));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn failed_runs_of_a_complete_shard_are_rows_of_the_merged_sweep() {
    let d = fresh_dir("shards-failed");
    let dir = d.join("out");
    three_shards(&d, &dir);
    // Run 4 as a shard stores a run that failed: NaN figures and its error.
    let p = dir.join("shards/1-of-3/attempt-1/results.json");
    let mut r = json(&p);
    let run = r["results"].as_array_mut().unwrap().iter_mut().find(|x| x["index"] == 4).unwrap();
    for k in ["rms_error", "steady_state_error", "chattering_rpm", "saturation_share", "deadline_miss_share"] {
        run[k] = "NaN".into();
    }
    run["status"] = "failed".into();
    run["error"] = "the plant process died".into();
    // Sealed again as the shard would have written it: a merge checks the digest.
    let mut sealed: rig_sweep::shards::stored::ResultsFile = serde_json::from_value(r).unwrap();
    sealed.digest = sealed.digest_of();
    std::fs::write(&p, serde_json::to_string(&sealed).unwrap()).unwrap();
    let o = merge(&dir);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("run 0004 (shard 1-of-3) failed: the plant process died") && t.contains("1 failed"), "{t}");
    let rows = csv_rows(&dir.join("runs.csv"));
    let col = |n: &str| rows[0].iter().position(|h| h == n).unwrap();
    assert_eq!((rows[5][col("status")].as_str(), rows[5][col("rms_error")].as_str()), ("failed", "NaN"));
    assert_eq!(rows[5][col("error")], "the plant process died");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_lockstep_shard_flies_in_scratch_and_keeps_its_runs() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let d = fresh_dir("shards-lockstep");
    let base = crate::common::scenario_path("default");
    let file = d.join("two.toml");
    std::fs::write(
        &file,
        format!("name = \"two\"\nbase = \"{}\"\nmode = \"lockstep\"\nduration_s = 0.3\nseeds = 2\n", base.display()),
    )
    .unwrap();
    let (dir, scratch) = (d.join("out"), d.join("node-local"));
    let o = shard(&file, 0, 2, &dir, &["--scratch", scratch.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let a = dir.join("shards/0-of-2/attempt-1");
    assert!(a.join("runs/0000/run.mcap").is_file(), "copied from scratch");
    assert!(!scratch.join("0-of-2-attempt-1").exists(), "the scratch copy is removed");
    assert_eq!(json(&a.join("shard.json"))["scratch"], scratch.to_str().unwrap());
    let o = shard(&file, 1, 2, &dir, &[]);
    assert!(o.status.success(), "{}", text(&o));
    let o = merge(&dir);
    assert!(o.status.success(), "{}", text(&o));
    for (n, k) in [("0000", 0), ("0001", 1)] {
        let link = dir.join("runs").join(n);
        assert_eq!(std::fs::read_link(&link).unwrap(), Path::new(&format!("../shards/{k}-of-2/attempt-1/runs/{n}")));
        assert!(link.join("summary.json").is_file());
    }
    assert_eq!(csv_rows(&dir.join("runs.csv")).len(), 3);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn cell_names_sort_in_cell_order_past_ten_thousand() {
    let d = fresh_dir("shards-names");
    let base = crate::common::scenario_path("default");
    let file = d.join("big.toml");
    std::fs::write(
        &file,
        format!(
            "name = \"big\"\nbase = \"{}\"\nseeds = 3\n[uncertainty]\nmonte_carlo = {{ draws = 3400 }}\n",
            base.display()
        ),
    )
    .unwrap();
    let f = rig_sweep::SweepFile::load(&file).unwrap();
    let cells = rig_sweep::matrix::expand(&f, &file).unwrap();
    assert_eq!(cells.len(), 10_200);
    assert_eq!((cells[0].name.as_str(), cells[10_199].name.as_str()), ("00000", "10199"));
    assert_eq!(cells[10_000].scenario.name, "big-10000");
    let mut names: Vec<&str> = cells.iter().map(|c| c.name.as_str()).collect();
    names.sort();
    assert!(names.iter().zip(&cells).all(|(n, c)| *n == c.name), "names sort in cell order");
    let places: Vec<rig_sweep::matrix::Place> = cells.iter().map(|c| c.place()).collect();
    assert_eq!(places, rig_sweep::matrix::places(&f));
    let _ = std::fs::remove_dir_all(&d);
}
