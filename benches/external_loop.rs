//! `cargo bench --bench external_loop`: what an external attitude loop costs under real timing.
//! The default scenario's realtime run (whole `rig run` commands of the built `rig`) flown by the
//! rig's own attitude loop, by the Rust example (examples/external-attitude) and by the Python one
//! (examples/python-attitude, in the venv the tests make under target/), in alternating blocks.
//! Per variant, medians and ranges over blocks: x RMS (and its ratio to the rig's own loop in the
//! same block), sensor-to-actuator p50/p99, the summary's state-to-command response p50/p99, commands
//! that took effect after release + deadline, messages lost. `BLOCKS` (default 3), `DURATION`
//! (s, default 10), `RIG_BIN` (default this build's; the Rust example is taken from beside it:
//! `cargo build --release -p external-attitude` first).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use rig_metrics::Summary;

fn median_range(mut xs: Vec<f64>, digits: usize) -> String {
    xs.sort_by(f64::total_cmp);
    format!("{:.*} ({:.*} to {:.*})", digits, xs[xs.len() / 2], digits, xs[0], digits, xs[xs.len() - 1])
}

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The tests' venv (target/python-attitude-venv), made here the same way when it is missing.
fn venv_python() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| workspace().join("target"), PathBuf::from);
    let venv = target.join("python-attitude-venv");
    let python = venv.join("bin").join("python");
    let ok = |p: &Path| Command::new(p).args(["-c", "import iceoryx2, numpy"]).status().is_ok_and(|s| s.success());
    if !ok(&python) {
        let req = workspace().join("examples/python-attitude/requirements.txt");
        assert!(Command::new("python3").args(["-m", "venv"]).arg(&venv).status().unwrap().success(), "python3 -m venv");
        assert!(
            Command::new(&python).args(["-m", "pip", "install", "-q", "-r"]).arg(&req).status().unwrap().success(),
            "pip install -r {}",
            req.display()
        );
        if let Some(copy) = venv.parent().map(|_| venv.join("requirements.txt")) {
            let _ = std::fs::copy(&req, copy);
        }
    }
    python
}

struct Variant {
    name: &'static str,
    command: Vec<String>,
}

fn fly(rig: &Path, v: &Variant, out: &Path, duration: &str) -> Summary {
    let _ = std::fs::remove_dir_all(out);
    let mut args: Vec<String> = ["run", "--duration", duration, "--out"].map(String::from).to_vec();
    args.push(out.display().to_string());
    if !v.command.is_empty() {
        args.extend(["--external".into(), "attitude".into(), "--external-cmd".into()]);
        args.extend(v.command.iter().cloned());
    }
    let o = Command::new(rig).args(&args).current_dir(workspace()).stdout(Stdio::null()).output().unwrap();
    assert!(o.status.success(), "{}: {}", v.name, String::from_utf8_lossy(&o.stderr));
    Summary::from_json(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

#[derive(Default)]
struct Figures {
    x_rms: Vec<f64>,
    x_ratio: Vec<f64>,
    s2a_p50: Vec<f64>,
    s2a_p99: Vec<f64>,
    resp_p50: Vec<f64>,
    resp_p99: Vec<f64>,
    misses: Vec<f64>,
    lost: Vec<f64>,
}

fn main() {
    let blocks: usize = std::env::var("BLOCKS").ok().and_then(|b| b.parse().ok()).unwrap_or(3);
    let duration = std::env::var("DURATION").unwrap_or_else(|_| "10".into());
    let rig = std::env::var_os("RIG_BIN").map_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_rig")), PathBuf::from);
    let example = rig.with_file_name("external-attitude");
    assert!(example.exists(), "{} is missing: cargo build --release -p external-attitude", example.display());
    let python = venv_python();
    let variants = [
        Variant { name: "rig's own attitude-ctl (Rust)", command: vec![] },
        Variant { name: "external, Rust (examples/external-attitude)", command: vec![example.display().to_string()] },
        Variant {
            name: "external, Python (examples/python-attitude)",
            command: vec![python.display().to_string(), "examples/python-attitude/attitude.py".into()],
        },
    ];
    let scratch = std::env::temp_dir().join(format!("rig-bench-external-{}", std::process::id()));
    let mut figures: Vec<Figures> = variants.iter().map(|_| Figures::default()).collect();
    println!(
        "external_loop: {blocks} blocks of {} runs, {duration} s each (default scenario, realtime)",
        variants.len()
    );
    for b in 0..blocks {
        // Alternate the order from block to block, so drift in the machine hits every variant.
        let order: Vec<usize> =
            if b % 2 == 0 { (0..variants.len()).collect() } else { (0..variants.len()).rev().collect() };
        let mut own_rms = None;
        let mut block: Vec<(usize, Summary)> = vec![];
        for &i in &order {
            let s = fly(&rig, &variants[i], &scratch.join(format!("b{b}-{i}")), &duration);
            if i == 0 {
                own_rms = Some(s.axes["x"].rms_error);
            }
            block.push((i, s));
        }
        for (i, s) in block {
            let t = s.timing.as_ref().unwrap();
            let f = &mut figures[i];
            let c = t.attitude_commands.as_ref().unwrap();
            f.x_rms.push(s.axes["x"].rms_error);
            f.x_ratio.push(s.axes["x"].rms_error / own_rms.unwrap());
            f.s2a_p50.push(t.sensor_to_actuator.p50_us);
            f.s2a_p99.push(t.sensor_to_actuator.p99_us);
            f.resp_p50.push(c.response.p50_us);
            f.resp_p99.push(c.response.p99_us);
            f.misses.push(c.deadline_misses as f64);
            f.lost.push(t.messages_lost_total as f64);
        }
        println!("  block {} of {blocks} done", b + 1);
    }
    println!(
        "\n| attitude loop | x RMS (m) | x RMS / own | sensor-to-actuator p50 / p99 (us) | state to command p50 / p99 (us) | late commands | lost |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (v, f) in variants.iter().zip(figures) {
        println!(
            "| {} | {} | {} | {} / {} | {} / {} | {} | {} |",
            v.name,
            median_range(f.x_rms, 5),
            median_range(f.x_ratio, 4),
            median_range(f.s2a_p50, 0),
            median_range(f.s2a_p99, 0),
            median_range(f.resp_p50, 0),
            median_range(f.resp_p99, 0),
            median_range(f.misses, 0),
            median_range(f.lost, 0),
        );
    }
    let _ = std::fs::remove_dir_all(&scratch);
}
