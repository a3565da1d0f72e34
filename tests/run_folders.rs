//! Issue 26, point 2 and 3, and issue 25's tidy edges: every file the rig writes stays in the
//! folder it was given (no symbolic link followed), a folder never mixes two runs, and a
//! report never draws over a run's own plots.

use std::path::{Path, PathBuf};
use std::process::Output;

use crate::common::{fresh_dir, rig, scenario_path};

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut n: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    n.sort();
    n
}

/// A short `rig sim` into `out`, with `extra` arguments.
fn sim(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["sim", "--duration", "1", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    rig(&args)
}

#[test]
fn a_dangling_link_in_the_logs_place_is_refused_and_nothing_is_written_through_it() {
    let d = fresh_dir("folders-dangling");
    let out = d.join("run");
    std::fs::create_dir_all(&out).unwrap();
    let target = d.join("outside.mcap");
    std::os::unix::fs::symlink(&target, out.join("run.mcap")).unwrap();
    let o = sim(&out, &[]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(t.contains("is not empty and holds no rig run (it has run.mcap)"), "{t}");
    assert!(!target.exists(), "the log was written through the link");
    assert_eq!(names(&out), ["run.mcap"]);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn force_over_links_to_outside_files_replaces_the_links_never_the_files() {
    for linked in ["run.mcap", "summary.json"] {
        let d = fresh_dir(&format!("folders-linked-{linked}"));
        let out = d.join("run");
        std::fs::create_dir_all(&out).unwrap();
        let target = d.join("precious.txt");
        std::fs::write(&target, "someone else's file").unwrap();
        std::os::unix::fs::symlink(&target, out.join(linked)).unwrap();
        // Without --force: a run is there (the link names a regular file), so refused.
        let o = sim(&out, &[]);
        assert!(o.status.code() == Some(2) && text(&o).contains("already holds a run"), "{linked}: {}", text(&o));
        let o = sim(&out, &["--force"]);
        assert!(o.status.success(), "{linked}: {}", text(&o));
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "someone else's file", "{linked}");
        for f in ["run.mcap", "summary.json"] {
            let m = std::fs::symlink_metadata(out.join(f)).unwrap();
            assert!(m.is_file(), "{linked}: {f} is not a file of the run's own");
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}

#[test]
fn an_out_that_is_a_link_to_a_folder_is_refused_and_the_folder_gets_nothing() {
    let d = fresh_dir("folders-out-link");
    // A stand-in for /etc: a folder of someone else's.
    let etc = d.join("etc");
    std::fs::create_dir_all(&etc).unwrap();
    std::fs::write(etc.join("hosts"), "127.0.0.1 localhost\n").unwrap();
    let link = d.join("out");
    std::os::unix::fs::symlink(&etc, &link).unwrap();
    for force in [&[][..], &["--force"][..]] {
        let o = sim(&link, force);
        let t = text(&o);
        assert_eq!(o.status.code(), Some(2), "{force:?}: {t}");
        assert!(t.contains("is a symbolic link") && t.contains("real folder"), "{force:?}: {t}");
    }
    assert_eq!(names(&etc), ["hosts"]);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_comparison_into_a_link_to_a_folder_is_refused_and_the_folder_gets_nothing() {
    let d = fresh_dir("folders-compare-link");
    let run = d.join("run");
    let o = sim(&run, &[]);
    assert!(o.status.success(), "{}", text(&o));
    let etc = d.join("etc");
    std::fs::create_dir_all(&etc).unwrap();
    std::fs::write(etc.join("hosts"), "127.0.0.1 localhost\n").unwrap();
    let link = d.join("cmp");
    std::os::unix::fs::symlink(&etc, &link).unwrap();
    let log = run.join("run.mcap");
    let o =
        rig(&["report", "--compare", log.to_str().unwrap(), log.to_str().unwrap(), "--out", link.to_str().unwrap()]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(t.contains("is a symbolic link") && t.contains("real folder"), "{t}");
    assert_eq!(names(&etc), ["hosts"]);
    // Into the folder itself: written.
    let o = rig(&["report", "--compare", log.to_str().unwrap(), log.to_str().unwrap(), "--out", etc.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(names(&etc), ["compare.md", "compare_pitch_error.png", "compare_x.png", "hosts"]);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_folder_of_a_users_own_plots_and_layout_is_refused_untouched() {
    let d = fresh_dir("folders-users");
    std::fs::write(d.join("position.png"), "my plot").unwrap();
    std::fs::write(d.join("layout.json"), "my layout").unwrap();
    for force in [&[][..], &["--force"][..]] {
        let o = sim(&d, force);
        let t = text(&o);
        assert_eq!(o.status.code(), Some(2), "{force:?}: {t}");
        assert!(t.contains("holds no rig run (it has layout.json, position.png)"), "{force:?}: {t}");
    }
    assert_eq!(std::fs::read_to_string(d.join("position.png")).unwrap(), "my plot");
    assert_eq!(std::fs::read_to_string(d.join("layout.json")).unwrap(), "my layout");
    assert_eq!(names(&d), ["layout.json", "position.png"]);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn force_replaces_a_whole_earlier_run_so_no_folder_mixes_two() {
    let d = fresh_dir("folders-mixed");
    let out = d.join("run");
    // GIVEN a CSMC run with its log, layout and plots
    let csmc = scenario_path("ch7-csmc-nominal");
    let o = sim(&out, &[csmc.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(out.join("run.mcap").is_file() && out.join("position.png").is_file());
    // WHEN a PID run without a log is forced over it
    let pid = scenario_path("pid-table-3.3");
    let o = sim(&out, &[pid.to_str().unwrap(), "--force", "--no-log"]);
    assert!(o.status.success(), "{}", text(&o));
    // THEN only the PID run's summary is there: no CSMC log, layout or plot beside it
    assert_eq!(names(&out), ["summary.json"]);
    let s = rig_metrics::Summary::from_json(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let want = rig_contract::scenario::Scenario::load(&pid).unwrap().name;
    assert_eq!(s.scenario, want);
    let _ = std::fs::remove_dir_all(&d);
}

/// A sweep file of `seeds` runs of the default scenario, 0.2 s each.
fn small_sweep(d: &Path, seeds: u32) -> PathBuf {
    let p = d.join(format!("sweep-{seeds}.toml"));
    let base = scenario_path("default");
    std::fs::write(&p, format!("name = \"s\"\nbase = \"{}\"\nduration_s = 0.2\nseeds = {seeds}\n", base.display()))
        .unwrap();
    p
}

#[test]
fn sweep_force_removes_the_earlier_sweeps_cells_runs_and_plots() {
    let d = fresh_dir("folders-sweep");
    let out = d.join("sweep");
    let o = rig(&["sweep", small_sweep(&d, 3).to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(names(&out.join("cells")).len(), 3);
    // A plot of the earlier sweep that the next does not draw (a stand-in: its name is a plot's).
    std::fs::write(out.join("old-plot.png"), "stale").unwrap();
    let o = rig(&["sweep", small_sweep(&d, 1).to_str().unwrap(), "--out", out.to_str().unwrap(), "--force"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(names(&out.join("cells")).len(), 1, "cells of the earlier sweep stayed");
    assert!(!out.join("old-plot.png").exists(), "the earlier sweep's plot stayed");
    let rows = std::fs::read_to_string(out.join("runs.csv")).unwrap().lines().count();
    assert_eq!(rows, 2, "runs.csv: a header and one run");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn sim_no_log_with_json_leaves_no_run_folder() {
    // Issue 25: `rig sim --no-log --json FILE` left an empty run folder.
    let d = fresh_dir("folders-no-log");
    let json = d.join("s.json");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["sim", "--duration", "1", "--no-log", "--json", json.to_str().unwrap()])
        .current_dir(&d)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(names(&d), ["s.json"], "a run folder was made");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn report_draws_beside_the_runs_plots_and_says_what_it_writes() {
    // Issue 25: `rig report` rewrote the run's PNGs without saying so.
    let d = fresh_dir("folders-report");
    let out = d.join("run");
    let o = sim(&out, &[]);
    assert!(o.status.success(), "{}", text(&o));
    let before = std::fs::read(out.join("position.png")).unwrap();
    let modified = std::fs::metadata(out.join("position.png")).unwrap().modified().unwrap();
    let o = rig(&["report", out.join("run.mcap").to_str().unwrap()]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    let report = out.join("report");
    assert!(t.contains(&format!("plots written to {}", report.display())) && t.contains("position.png"), "{t}");
    assert!(!t.contains("REDUCED"), "{t}");
    assert_eq!(std::fs::read(report.join("position.png")).unwrap(), before, "the same plot, from every message");
    assert_eq!(std::fs::metadata(out.join("position.png")).unwrap().modified().unwrap(), modified);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_reduced_logs_report_says_so_and_refuses_the_spectrum_it_cannot_draw() {
    // Issue 26, point 3: the thinned samples' plots overwrote the run's, and a 50 Hz-Nyquist
    // spectrum passed for the loop's.
    let d = fresh_dir("folders-reduced");
    let scenario = d.join("soak.toml");
    let default = std::fs::read_to_string(scenario_path("default")).unwrap();
    std::fs::write(&scenario, format!("{default}\n[log]\nmax_rate_hz = 100\n")).unwrap();
    let out = d.join("run");
    let o = sim(&out, &[scenario.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let spectrum = std::fs::read(out.join("spectrum.png")).expect("the run draws its spectrum from every message");
    let o = rig(&["report", out.join("run.mcap").to_str().unwrap()]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("REDUCED: this log keeps less than every message (every topic kept at most 100 Hz)"), "{t}");
    assert!(
        t.contains("spectrum.png: not drawn: the log keeps attitude/rotor_command at most 100 Hz")
            && t.contains("would end at 50 Hz, below the attitude loop's Nyquist (500 Hz)"),
        "{t}"
    );
    assert!(!out.join("report").join("spectrum.png").exists());
    assert!(out.join("report").join("position.png").is_file());
    assert_eq!(std::fs::read(out.join("spectrum.png")).unwrap(), spectrum, "the run's own spectrum is kept");
    let _ = std::fs::remove_dir_all(&d);
}

/// Issue 26, point 6: on a full disk a sweep left a 0-byte `table.md`. Every sweep output is
/// written beside and renamed, so a write that fails leaves no file, partial or empty (the file
/// size limit stands in for the disk: writes past it fail with EFBIG; the plot is the output
/// larger than the cells and tables written before it).
#[test]
fn a_sweep_on_a_full_disk_leaves_no_partial_output() {
    use std::os::unix::process::CommandExt;
    let d = fresh_dir("folders-sweep-full");
    let file = d.join("sweep.toml");
    let base = scenario_path("default");
    std::fs::write(
        &file,
        format!(
            "name = \"s\"\nbase = \"{}\"\nduration_s = 0.2\nseeds = 1\n[plot]\nx = \"rate\"\n[[axis]]\nname = \"rate\"\n\
             [[axis.values]]\nname = \"1 kHz\"\nlevel = 1.0\nset = {{ \"attitude.rate_hz\" = 1000 }}\n\
             [[axis.values]]\nname = \"500 Hz\"\nlevel = 2.0\nset = {{ \"attitude.rate_hz\" = 500 }}\n",
            base.display()
        ),
    )
    .unwrap();
    let out = d.join("sweep");
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_rig"));
    cmd.args(["sweep", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            let lim = libc::rlimit { rlim_cur: 24 << 10, rlim_max: 24 << 10 };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let o = cmd.output().unwrap();
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(t.contains("sweep.png") && t.contains("File too large"), "{t}");
    // What was written is whole; what was not is absent.
    for name in names(&out) {
        let p = out.join(&name);
        assert!(!name.ends_with(".part") && name != "sweep.png", "left behind: {name}");
        if p.is_file() {
            assert!(std::fs::metadata(&p).unwrap().len() > 0, "{name} is empty");
        }
    }
    assert!(std::fs::read_to_string(out.join("table.md")).unwrap().contains("1 kHz"));
    let _ = std::fs::remove_dir_all(&d);
}
