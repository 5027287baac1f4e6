//! The live loop as a user drives it: a `--forever` run steered through drive changes with
//! `control-cli param set`, real sim-node and analysis-node processes on real shared memory.
//!
//! Every acknowledged drive change opens exactly one epoch, labelled with the drive it
//! measured, also when two changes follow each other before the first epoch could measure
//! anything; each epoch keeps measuring for as long as its drive holds, so the error bars
//! it publishes on the results service shrink until the next change.

use std::time::Duration;

use tests::{read_json, scene, Harness};

const DEADLINE: Duration = Duration::from_secs(300);
const PATIENCE: Duration = Duration::from_secs(120);
/// Relaxation of the first epoch (from the scene's resting start) and of every epoch that
/// a drive change starts (the paper's 10-20: with 5 the flow after a change of B still
/// drifts, and an honest error bar then does not shrink), and the cycles after which a
/// result is ready.
const FIRST_RELAX: u64 = 20;
const RELAX: u64 = 15;
const MINIMUM: u64 = 5;
/// Cycles each steered epoch measures before the next change: far beyond the minimum.
const MEASURE: u64 = 100;
const _: () = assert!(MEASURE > 4 * MINIMUM);

/// The reports `control-cli results --json` printed so far.
fn reports(h: &Harness) -> Vec<serde_json::Value> {
    std::fs::read_to_string(h.stdout_path("results"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// The most cycles a report of this drive revision counted.
fn cycles_of(h: &Harness, revision: u64) -> u64 {
    reports(h)
        .iter()
        .filter(|r| r["drive_revision"] == revision)
        .filter_map(|r| r["cycles_measured"].as_u64())
        .max()
        .unwrap_or(0)
}

/// `control-cli param set NAME VALUE --json`; the reply.
fn set(h: &Harness, name: &str, value: &str) -> serde_json::Value {
    let out = h.cli(&["param", "set", name, value, "--json"]);
    assert!(
        out.status.success(),
        "param set {name} {value}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let reply: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(reply["status"], "accepted", "{reply}");
    reply
}

#[test]
fn steered_epochs_follow_the_drive_and_their_errors_shrink() {
    let mut h = Harness::new("epochs", DEADLINE);
    let out = h.dir.join("out");
    let mut a = h.command("analysis-node");
    a.args(["--once", "--no-figures", "--lossless", "--relax-cycles"])
        .arg(RELAX.to_string())
        .arg("--out")
        .arg(&out);
    h.spawn("analysis", a);
    let mut results = h.command("control-cli");
    results.args(["results", "--json"]);
    h.spawn("results", results);
    let mut sim = h.command("sim-node");
    sim.arg(scene("fig1b.toml"))
        .args(["--set", &format!("run.relax_cycles={FIRST_RELAX}")])
        .args(["--set", &format!("run.measure_cycles={MINIMUM}")])
        .args(["--forever", "--wait-for-subscribers", "1"]);
    h.spawn("sim", sim);

    // (parameter, value, f in Hz, A0 in d0, B after the change)
    let steered = [
        ("f", "45", 45.0, 0.5, 0.5),
        ("A0", "0.55", 45.0, 0.55, 0.5),
        ("f", "55", 55.0, 0.55, 0.5),
        ("B", "0.4", 55.0, 0.55, 0.4),
        ("f", "50", 50.0, 0.55, 0.4),
    ];
    let mut drives = vec![(50.0, 0.5, 0.5)];
    h.wait_until("epoch 0 to measure", PATIENCE, || {
        cycles_of(&h, 0) >= MEASURE
    });
    for (revision, (name, value, f, a0, b)) in (1u64..).zip(steered) {
        let reply = set(&h, name, value);
        // f applies at once; A0 and B at the next zero of sin φ, counted once applied.
        assert!(reply["drive_revision"].as_u64().unwrap() + 1 >= revision);
        drives.push((f, a0, b));
        h.wait_until(
            &format!("epoch {revision} ({name} = {value}) to measure"),
            PATIENCE,
            || cycles_of(&h, revision) >= MEASURE,
        );
    }
    // Two changes in a row, as pressing F twice in `view`: the first drive holds for too
    // short a time to be measured, yet it gets its own epoch with its own label.
    set(&h, "f", "49");
    set(&h, "f", "48");
    drives.push((49.0, 0.55, 0.4));
    drives.push((48.0, 0.55, 0.4));
    let last = drives.len() as u64 - 1;
    h.wait_until("the last epoch to measure", PATIENCE, || {
        cycles_of(&h, last) >= 3
    });
    // A late `results` starts with the drive in force, not with the history of earlier ones.
    let late = h.cli(&["results", "--count", "1", "--json"]);
    assert!(late.status.success());
    let first: serde_json::Value = serde_json::from_slice(&late.stdout).unwrap();
    assert_eq!(first["drive_revision"], last, "{first}");

    assert!(h.cli(&["stop"]).status.success());
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert!(
        h.wait("analysis", PATIENCE).success(),
        "{}",
        h.log("analysis")
    );

    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["samples_lost"], 0, "lossless analysis");
    let epochs = summary["epochs"].as_array().unwrap();
    assert_eq!(epochs.len(), drives.len(), "one epoch per drive: {summary}");
    for (i, (e, (f, a0, b))) in epochs.iter().zip(&drives).enumerate() {
        let i = i as u64;
        assert_eq!(
            (e["epoch"].as_u64(), e["drive_revision"].as_u64()),
            (Some(i), Some(i))
        );
        assert_eq!(e["frequency_hz"].as_f64(), Some(*f), "epoch {i}: {e}");
        assert!(
            (e["amplitude_d0"].as_f64().unwrap() - a0).abs() < 1e-9,
            "{e}"
        );
        assert!((e["modulation"].as_f64().unwrap() - b).abs() < 1e-12, "{e}");
    }
    let all = reports(&h);
    for (i, e) in epochs.iter().enumerate().take(1 + steered.len()) {
        // Kept measuring past the scene's measure_cycles, and said it was ready.
        let cycles = e["cycles_measured"].as_u64().unwrap();
        assert!(cycles >= MEASURE, "epoch {i}: {e}");
        assert_eq!(e["done"], true);
        assert_eq!(e["samples_lost"], 0);
        // (cycles measured, error of v1 - v2) as published, cycle by cycle.
        let errors: Vec<(u64, f64)> = all
            .iter()
            .filter(|r| r["drive_revision"] == i as u64)
            .filter_map(|r| {
                Some((
                    r["cycles_measured"].as_u64()?,
                    r["v1_minus_v2_stderr_mm_s"].as_f64()?,
                ))
            })
            .collect();
        assert!(errors.len() as u64 >= MEASURE - 2, "epoch {i}: {errors:?}");
        // Robust to the noise of the first few estimates: the median over cycles 4-10
        // against the last (1/sqrt(n) predicts a factor of about 3.8).
        let mut early: Vec<f64> = errors
            .iter()
            .filter(|(n, _)| (4..=10).contains(n))
            .map(|(_, e)| *e)
            .collect();
        early.sort_by(f64::total_cmp);
        assert!(!early.is_empty(), "epoch {i}: {errors:?}");
        let early = early[early.len() / 2];
        // The late error as the median of the last ten reports too: the blocking rule may
        // step to a longer block at one report and back at the next.
        let mut late: Vec<f64> = errors.iter().rev().take(10).map(|(_, e)| *e).collect();
        late.sort_by(f64::total_cmp);
        let late = late[late.len() / 2];
        eprintln!(
            "epoch {i}: error of v1 - v2 {early:.3} mm/s over cycles 4-10, {late:.3} over the \
             last ten reports, up to cycle {}",
            errors.last().unwrap().0
        );
        assert!(
            late < early / 1.5,
            "epoch {i}: the error of v1 - v2 did not shrink: {errors:?}"
        );
        let mean = e["v1_minus_v2_mm_s"].as_f64().unwrap();
        assert!(e["v1_minus_v2_block_cycles"].as_u64().unwrap() >= 1);
        assert_eq!(
            e["v1_minus_v2_significant"].as_bool(),
            Some(e["v1_minus_v2_sigmas"].as_f64().unwrap() >= 3.0),
            "{e}"
        );
        assert!(mean.is_finite());
    }
    // The short-lived drive: an epoch with its own drive and nothing, or next to nothing,
    // measured (it may have closed a cycle if the second change came late).
    let short = &epochs[drives.len() - 2];
    assert!(
        short["cycles_measured"].as_u64().unwrap() < MEASURE,
        "{short}"
    );
    h.finish();
}

/// A subscriber that attaches to a run already going counts what it missed: the samples
/// sent before its first one apart from those lost after it, and losses while an epoch
/// relaxes apart from losses of its measurement.
#[test]
fn a_late_subscriber_counts_what_it_missed() {
    let mut h = Harness::new("lateattach", DEADLINE);
    let out = h.dir.join("out");
    let report = h.dir.join("sim.json");
    let mut sim = h.command("sim-node");
    sim.arg(scene("fig1b.toml"))
        .args(["--steps", "200000", "--report"])
        .arg(&report);
    h.spawn("sim", sim);
    h.wait_until("the simulation to pass step 2000", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 2000)
    });
    let mut a = h.command("analysis-node");
    a.args([
        "--once",
        "--no-figures",
        "--lossless",
        "--wait-for-sim",
        "60",
    ])
    .arg("--out")
    .arg(&out);
    h.spawn("analysis", a);
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert!(
        h.wait("analysis", PATIENCE).success(),
        "{}",
        h.log("analysis")
    );
    let sent = read_json(&report)["samples_sent"].as_u64().unwrap();
    let s = read_json(&out.join("summary.json"));
    let before = s["samples_before_attach"].as_u64().expect("counted");
    assert!(before > 2000, "{s}");
    assert_eq!(s["first_sequence"].as_u64(), Some(before));
    let received = s["samples_received"].as_u64().unwrap();
    let lost = s["samples_lost"].as_u64().unwrap();
    assert_eq!(lost, 0, "lossless from the attach on: {s}");
    assert_eq!(before + received + lost, sent, "{s}");
    let epoch = &s["epochs"][0];
    assert_eq!(epoch["samples_lost"], 0);
    assert_eq!(epoch["relaxation_samples_lost"], 0);
    h.finish();
}
