//! Cross-process tests of the bus with the real binaries and real shared memory.
//!
//! Each test has its own iceoryx2 prefix and a watchdog (see `tests::Harness`); deadlines
//! only bound waits, no test asserts how fast anything ran. The scene is Fig. 1b (N = 200)
//! shortened to a few cycles.

use std::time::Duration;

use tests::{read_json, read_trace, scene, Harness};

const SHORT: [&str; 4] = [
    "--set",
    "run.relax_cycles=1",
    "--set",
    "run.measure_cycles=2",
];
const DEADLINE: Duration = Duration::from_secs(300);
const PATIENCE: Duration = Duration::from_secs(120);

fn fig1b() -> String {
    scene("fig1b.toml").display().to_string()
}

/// (1) `launch` on the bus and `run` headless give the same numbers to the last bit.
///
/// `launch` as it comes: its analysis subscribes losslessly by default, so it sees every
/// sample as the headless run does; the simulation publishes its initial state first, as
/// the headless run feeds it.
#[test]
fn launch_matches_headless_run() {
    let h = Harness::new("launch", DEADLINE);
    let bus_out = h.dir.join("bus");
    let headless_out = h.dir.join("headless");
    let scene_path = fig1b();
    let mut args = vec!["launch", &scene_path, "--out"];
    let bus_out_s = bus_out.display().to_string();
    args.push(&bus_out_s);
    args.extend(SHORT);
    let launched = h.cli(&args);
    assert!(
        launched.status.success(),
        "launch failed: {}",
        String::from_utf8_lossy(&launched.stderr)
    );
    let stdout = String::from_utf8_lossy(&launched.stdout);
    assert!(
        stdout.contains("epoch 0"),
        "launch prints the results: {stdout}"
    );

    let headless_out_s = headless_out.display().to_string();
    let mut args = vec!["run", &scene_path, "--no-figures", "--out", &headless_out_s];
    args.extend(SHORT);
    let ran = h.cli(&args);
    assert!(
        ran.status.success(),
        "run failed: {}",
        String::from_utf8_lossy(&ran.stderr)
    );

    let bus = read_json(&bus_out.join("summary.json"));
    let headless = read_json(&headless_out.join("summary.json"));
    assert_eq!(bus["publisher"], "ended");
    assert_eq!(bus["samples_lost"], 0);
    let bus_epoch = &bus["epochs"][0];
    let headless_analysis = &headless["analysis"];
    assert!(bus_epoch["v1_mm_s"].is_number(), "{bus_epoch}");
    for key in [
        "v1_minus_v2_mm_s",
        "v1_mm_s",
        "v2_mm_s",
        "kinetic_energy_mean",
        "cycles_measured",
    ] {
        assert_eq!(bus_epoch[key], headless_analysis[key], "{key}");
        assert_eq!(headless[key], headless_analysis[key], "{key} at the top");
    }
    assert_eq!(bus_epoch, headless_analysis);
    assert!(headless["error_method"]
        .as_str()
        .unwrap()
        .contains("blocking"));
    // To the last bit: serde_json prints the shortest text that reads back as the same f64,
    // so equal text is equal bits (comparing parsed values could hide one ulp).
    let bus_text = std::fs::read_to_string(bus_out.join("epoch-00/summary.json")).unwrap();
    let headless_text = std::fs::read_to_string(headless_out.join("summary.json")).unwrap();
    let analysis_lines = |text: &str| -> Vec<String> {
        let mut depth = 0;
        let mut out = Vec::new();
        for line in text.lines().map(str::trim) {
            if depth == 0 && line.starts_with("\"analysis\": {") {
                depth = 1;
                continue;
            }
            if depth > 0 {
                depth += line.matches('{').count();
                depth -= line.matches('}').count();
                if depth == 0 {
                    break;
                }
                out.push(line.trim_end_matches(',').to_string());
            }
        }
        out
    };
    let bus_lines: Vec<String> = bus_text
        .lines()
        .map(|l| l.trim().trim_end_matches(',').to_string())
        .filter(|l| l != "{" && l != "}")
        .collect();
    let headless_lines = analysis_lines(&headless_text);
    assert!(
        headless_lines.iter().any(|l| l.starts_with("\"v1_mm_s\"")),
        "{headless_text}"
    );
    assert_eq!(bus_lines, headless_lines);
    let blocks = |p: &std::path::Path| std::fs::read_to_string(p).unwrap();
    assert_eq!(
        blocks(&bus_out.join("epoch-00/blocks.csv")),
        blocks(&headless_out.join("blocks.csv"))
    );
    assert_eq!(
        blocks(&bus_out.join("epoch-00/field.csv")),
        blocks(&headless_out.join("field.csv"))
    );
    assert!(bus_out.join("epoch-00/snapshot.png").is_file());
    h.finish();
}

/// (2) f changes mid-run: the acknowledged step is the first whose header carries the new f,
/// and the plate phase advances continuously across it.
#[test]
fn frequency_change_is_acknowledged_and_phase_continuous() {
    let mut h = Harness::new("freq", DEADLINE);
    let trace = h.dir.join("trace.txt");
    let mut analysis = h.command("analysis-node");
    analysis
        .arg("--once")
        .arg("--no-figures")
        .arg("--out")
        .arg(h.dir.join("out"))
        .arg("--trace")
        .arg(&trace);
    h.spawn("analysis", analysis);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .args(["--forever", "--lossless", "--wait-for-subscribers", "1"]);
    h.spawn("sim", sim);
    h.wait_until("the simulation to pass step 500", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 500)
    });

    let set = h.cli(&["param", "set", "f", "60", "--json"]);
    assert!(
        set.status.success(),
        "{}",
        String::from_utf8_lossy(&set.stderr)
    );
    let reply: serde_json::Value = serde_json::from_slice(&set.stdout).unwrap();
    assert_eq!(reply["status"], "accepted");
    let k = reply["effective_step"].as_u64().unwrap();
    h.wait_until("the simulation to pass the change", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > k + 200)
    });
    // A0 waits for the next zero of sin φ, so that the plate position stays continuous.
    let set = h.cli(&["param", "set", "A0", "0.6", "--json"]);
    assert!(
        set.status.success(),
        "{}",
        String::from_utf8_lossy(&set.stderr)
    );
    let reply: serde_json::Value = serde_json::from_slice(&set.stdout).unwrap();
    let k_amplitude = reply["effective_step"].as_u64().unwrap();
    h.wait_until("the amplitude change", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > k_amplitude + 200)
    });
    assert!(h.cli(&["stop"]).status.success());
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert!(
        h.wait("analysis", PATIENCE).success(),
        "{}",
        h.log("analysis")
    );

    let lines = read_trace(&trace);
    let at = |step: u64| {
        lines
            .iter()
            .find(|l| l.step == step)
            .unwrap_or_else(|| panic!("no sample of step {step}"))
    };
    assert_eq!(at(k - 1).frequency, 50.0);
    assert_eq!(
        at(k).frequency,
        60.0,
        "the acknowledged step carries the new f"
    );
    assert!(lines
        .iter()
        .filter(|l| l.step >= k)
        .all(|l| l.frequency == 60.0));
    assert!(lines
        .iter()
        .filter(|l| l.step < k)
        .all(|l| l.frequency == 50.0));
    // dt = 1 / (50 Hz · 2000): the phase advances by 2π f dt per step, with no jump.
    let dt = 1.0 / (50.0 * 2000.0);
    let advance = |step: u64| at(step).phase - at(step - 1).phase;
    let tau = std::f64::consts::TAU;
    assert!(
        (advance(k - 1) - tau * 50.0 * dt).abs() < 1e-9,
        "{}",
        advance(k - 1)
    );
    assert!(
        (advance(k) - tau * 60.0 * dt).abs() < 1e-9,
        "{}",
        advance(k)
    );
    assert!((advance(k + 1) - tau * 60.0 * dt).abs() < 1e-9);
    let a0 = 0.5e-3;
    assert_eq!(at(k_amplitude - 1).amplitude, a0);
    assert!(
        (at(k_amplitude).amplitude - 0.6e-3).abs() < 1e-15,
        "{:?}",
        at(k_amplitude)
    );
    // z0 = A(x) sin φ: at the switch sin φ is within one step of zero, so the jump in z0 is
    // at most (0.6 - 0.5) d0 · 2π f dt.
    let sin_at_switch = at(k_amplitude).phase.sin().abs();
    assert!(
        sin_at_switch <= tau * 60.0 * dt,
        "sin φ = {sin_at_switch} at the switch"
    );
    // The analysis started a new epoch at the drive change.
    let summary = read_json(&h.dir.join("out/summary.json"));
    assert_eq!(summary["samples_lost"], 0);
    assert!(
        summary["epochs"].as_array().unwrap().len() >= 2,
        "{summary}"
    );
    h.finish();
}

/// (3) A second analysis node attaching mid-run receives exactly the samples the first one
/// receives from then on.
#[test]
fn late_subscriber_gets_the_same_samples() {
    let mut h = Harness::new("late", DEADLINE);
    let (first, second) = (h.dir.join("first.txt"), h.dir.join("second.txt"));
    let mut a = h.command("analysis-node");
    a.arg("--once")
        .arg("--no-figures")
        .arg("--out")
        .arg(h.dir.join("a"))
        .arg("--trace")
        .arg(&first);
    h.spawn("a", a);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .args(["--forever", "--lossless", "--wait-for-subscribers", "1"]);
    h.spawn("sim", sim);
    h.wait_until("the simulation to pass step 1000", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 1000)
    });
    let mut b = h.command("analysis-node");
    b.arg("--once")
        .arg("--no-figures")
        .arg("--out")
        .arg(h.dir.join("b"))
        .arg("--trace")
        .arg(&second);
    h.spawn("b", b);
    h.wait_for_state_subscribers(200, 2, PATIENCE);
    let attached_at = h.sim_step().unwrap();
    h.wait_until("the second node to receive", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > attached_at + 2000)
    });
    assert!(h.cli(&["stop"]).status.success());
    assert!(h.wait("sim", PATIENCE).success());
    assert!(h.wait("a", PATIENCE).success(), "{}", h.log("a"));
    assert!(h.wait("b", PATIENCE).success(), "{}", h.log("b"));

    let (a, b) = (read_trace(&first), read_trace(&second));
    assert_eq!(
        a[0].sequence, 0,
        "the first node saw the run from its start"
    );
    assert!(
        b.len() > 1000,
        "the second node received {} samples",
        b.len()
    );
    let start = b[0].sequence;
    assert!(start > 0, "the second node attached mid-run");
    let a_from: Vec<_> = a.iter().filter(|l| l.sequence >= start).cloned().collect();
    assert_eq!(a_from, b, "same samples, same order, same bytes");
    h.finish();
}

/// (4) Killing the analysis node leaves the simulation running; a restarted one attaches.
#[test]
fn killed_analysis_leaves_the_sim_running_and_a_new_one_attaches() {
    let mut h = Harness::new("killan", DEADLINE);
    let mut a = h.command("analysis-node");
    a.arg("--once")
        .arg("--no-figures")
        .arg("--out")
        .arg(h.dir.join("a"));
    h.spawn("a", a);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .args(["--forever", "--wait-for-subscribers", "1"]);
    h.spawn("sim", sim);
    h.wait_until("the simulation to pass step 500", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 500)
    });
    h.kill("a");
    let after_kill = h.sim_step().expect("the simulation still answers");
    h.wait_until("the simulation to keep stepping", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > after_kill + 1000)
    });
    let mut b = h.command("analysis-node");
    b.arg("--once")
        .arg("--no-figures")
        .arg("--out")
        .arg(h.dir.join("b"));
    h.spawn("b", b);
    h.wait_for_state_subscribers(200, 1, PATIENCE);
    let attached = h.sim_step().unwrap();
    h.wait_until("the new node to follow", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > attached + 2000)
    });
    assert!(h.cli(&["stop"]).status.success());
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert!(h.wait("b", PATIENCE).success(), "{}", h.log("b"));
    let summary = read_json(&h.dir.join("b/summary.json"));
    assert_eq!(summary["publisher"], "ended");
    // It followed the run from its attachment to the end (samples it lost, if the machine
    // was busy, are counted, not hidden).
    let first = summary["first_sequence"].as_u64().unwrap();
    let last = summary["last_sequence"].as_u64().unwrap();
    assert!(first > 0 && last - first >= 1000, "{summary}");
    assert!(summary["samples_received"].as_u64().unwrap() > 0);
    h.finish();
}

/// (5) Killing the simulation is noticed by the analysis node, which writes what it has.
#[test]
fn killed_sim_is_detected_and_the_analysis_writes_what_it_has() {
    let mut h = Harness::new("killsim", DEADLINE);
    let mut a = h.command("analysis-node");
    a.arg("--once")
        .arg("--no-figures")
        .arg("--out")
        .arg(h.dir.join("a"));
    h.spawn("a", a);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b()).args([
        "--forever",
        "--wait-for-subscribers",
        "1",
        "--set",
        "run.relax_cycles=1",
    ]);
    h.spawn("sim", sim);
    // Past the relaxation and into the measurement (2000 steps per cycle).
    h.wait_until("the simulation to pass step 5000", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 5000)
    });
    h.kill("sim");
    assert!(h.wait("a", PATIENCE).success(), "{}", h.log("a"));
    let summary = read_json(&h.dir.join("a/summary.json"));
    assert!(
        matches!(
            summary["publisher"].as_str(),
            Some("dead") | Some("vanished")
        ),
        "{summary}"
    );
    assert!(
        summary["samples_received"].as_u64().unwrap() > 4000,
        "{summary}"
    );
    let epoch = read_json(&h.dir.join("a/epoch-00/summary.json"));
    assert!(epoch["cycles_measured"].as_u64().unwrap() >= 1, "{epoch}");
    assert!(epoch["v1_mm_s"].is_number());
    h.finish();
}

/// No simulation: a clear message and exit code 3; out of range: exit 4, nothing sent.
#[test]
fn control_cli_exit_codes() {
    let mut h = Harness::new("codes", DEADLINE);
    let none = h.cli(&["status"]);
    assert_eq!(none.status.code(), Some(3));
    let mut lonely = h.command("analysis-node");
    lonely
        .args(["--once", "--wait-for-sim", "0.5", "--out"])
        .arg(h.dir.join("lonely"));
    let lonely = h.output(lonely);
    assert_eq!(lonely.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&lonely.stderr).contains("no simulation appeared"));
    assert!(String::from_utf8_lossy(&none.stderr).contains("no simulation is running"));
    let mut sim = h.command("sim-node");
    sim.arg(fig1b()).args(["--forever", "--paused"]);
    h.spawn("sim", sim);
    h.wait_until("the simulation to answer", PATIENCE, || {
        h.sim_step().is_some()
    });
    let negative = h.cli(&["param", "set", "B", "-0.5"]);
    assert_eq!(
        negative.status.code(),
        Some(4),
        "a negative value is a value, not a flag"
    );
    let out_of_range = h.cli(&["param", "set", "B", "1.5"]);
    assert_eq!(out_of_range.status.code(), Some(4));
    assert!(String::from_utf8_lossy(&out_of_range.stderr).contains("[0, 1]"));
    // Past the stability bound: γ_s = 2000/f grows as f falls, refused by the simulation.
    let unstable = h.cli(&["param", "set", "f", "0.001"]);
    assert_eq!(
        unstable.status.code(),
        Some(4),
        "{}",
        String::from_utf8_lossy(&unstable.stderr)
    );
    assert!(String::from_utf8_lossy(&unstable.stderr).contains("refused"));
    let get = h.cli(&["param", "get", "f"]);
    assert_eq!(
        String::from_utf8_lossy(&get.stdout).trim(),
        "50",
        "the refused changes left f alone"
    );
    // A second simulation on the same prefix is refused clearly.
    let mut second = h.command("sim-node");
    second.arg(fig1b()).arg("--forever");
    let second = h.output(second);
    assert_eq!(second.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&second.stderr).contains("another simulation"),
        "{}",
        String::from_utf8_lossy(&second.stderr)
    );
    assert!(h.cli(&["stop"]).status.success());
    assert!(h.wait("sim", PATIENCE).success());
    h.finish();
}

/// SIGTERM ends a running simulation cleanly (exit 0) and the analysis still writes its files.
#[test]
fn sigterm_stops_cleanly() {
    let mut h = Harness::new("sigterm", DEADLINE);
    let mut a = h.command("analysis-node");
    a.arg("--once")
        .arg("--no-figures")
        .arg("--out")
        .arg(h.dir.join("a"));
    h.spawn("a", a);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .args(["--forever", "--wait-for-subscribers", "1"]);
    h.spawn("sim", sim);
    h.wait_until("the simulation to pass step 500", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 500)
    });
    h.signal("sim", libc::SIGTERM);
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert!(h.wait("a", PATIENCE).success(), "{}", h.log("a"));
    assert_eq!(
        read_json(&h.dir.join("a/summary.json"))["publisher"],
        "ended"
    );
    h.finish();
}

/// Without `--once`, the analysis node writes a run when its simulation ends and attaches to
/// the next simulation on the prefix (its files go to `run-1/`).
#[test]
fn analysis_resumes_with_the_next_simulation() {
    let mut h = Harness::new("resume", DEADLINE);
    let out = h.dir.join("out");
    let mut a = h.command("analysis-node");
    // Lossless, so that a loaded machine cannot make it drop samples.
    a.arg("--no-figures")
        .arg("--lossless")
        .arg("--out")
        .arg(&out);
    h.spawn("a", a);
    for (name, f) in [("sim1", "50"), ("sim2", "55")] {
        let mut sim = h.command("sim-node");
        sim.arg(fig1b())
            .args(SHORT)
            .args(["--cycles", "2", "--wait-for-subscribers", "1"]);
        sim.args(["--set", &format!("plate.frequency_hz={f}")]);
        h.spawn(name, sim);
        assert!(h.wait(name, PATIENCE).success(), "{}", h.log(name));
    }
    let second = out.join("run-1/summary.json");
    h.wait_until("the second run's summary", PATIENCE, || second.is_file());
    assert!(
        h.running("a"),
        "the analysis node keeps waiting for the next run"
    );
    h.signal("a", libc::SIGTERM);
    assert!(h.wait("a", PATIENCE).success(), "{}", h.log("a"));
    let first = read_json(&out.join("summary.json"));
    let second = read_json(&second);
    for s in [&first, &second] {
        assert_eq!(s["publisher"], "ended");
        assert_eq!(s["first_sequence"], 0);
        assert_eq!(s["samples_lost"], 0);
    }
    assert_eq!(second["epochs"][0]["frequency_hz"], 55.0);
    h.finish();
}

/// Ctrl-C on `launch` stops both children cleanly: the analysis writes its files, nothing
/// stays alive on the prefix, and launch exits 130.
#[test]
fn launch_interrupted_stops_its_children() {
    let mut h = Harness::new("launchint", DEADLINE);
    let out = h.dir.join("out");
    let mut launch = h.command("control-cli");
    launch
        .args(["launch", &fig1b(), "--forever", "--out"])
        .arg(&out);
    h.spawn("launch", launch);
    h.wait_until("the simulation to pass step 500", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 500)
    });
    h.signal("launch", libc::SIGINT);
    let status = h.wait("launch", PATIENCE);
    assert_eq!(status.code(), Some(130), "{}", h.log("launch"));
    assert_eq!(read_json(&out.join("summary.json"))["publisher"], "ended");
    let alive = msgs::bus::list_nodes(&h.prefix).unwrap();
    assert!(alive.iter().all(|n| n.state != "alive"), "{alive:?}");
    h.finish();
}

/// The analysis node publishes one `CycleReport` per closed measured cycle, and they carry
/// the same v1 as the epoch's blocks.csv.
#[test]
fn cycle_results_are_published() {
    use msgs::bus::Bus;
    let mut h = Harness::new("results", DEADLINE);
    let watcher = Bus::new("test-watcher", &h.prefix).unwrap();
    let results = watcher.results().unwrap();
    let subscriber = results.subscriber_builder().create().unwrap();
    let mut cli = h.command("control-cli");
    cli.args(["results", "--count", "2", "--json"]);
    h.spawn("cli", cli);
    h.wait_until("control-cli to subscribe to the results", PATIENCE, || {
        use msgs::bus::iceoryx2::prelude::PortFactory;
        results.dynamic_config().number_of_subscribers() >= 2
    });
    let mut a = h.command("analysis-node");
    a.arg("--once")
        .arg("--no-figures")
        .arg("--out")
        .arg(h.dir.join("a"));
    h.spawn("a", a);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .args(SHORT)
        .args(["--wait-for-subscribers", "1", "--lossless"]);
    h.spawn("sim", sim);
    let mut reports = Vec::new();
    h.wait_until("two cycle reports", PATIENCE, || {
        while let Ok(Some(r)) = subscriber.receive() {
            reports.push(*r.payload());
        }
        reports.len() >= 2
    });
    assert!(h.wait("sim", PATIENCE).success());
    assert!(h.wait("a", PATIENCE).success());
    let blocks = std::fs::read_to_string(h.dir.join("a/epoch-00/blocks.csv")).unwrap();
    assert_eq!(blocks.lines().count(), 1 + reports.len(), "{blocks}");
    for (i, r) in reports.iter().enumerate() {
        assert_eq!(r.cycles_measured, i as u64 + 1);
        assert_eq!(r.frequency, 50.0);
        assert!(
            r.v1().is_some() && r.energy_value().is_some_and(|e| e > 0.0),
            "{r:?}"
        );
        assert_eq!(r.v1_mean().is_some(), r.v1().is_some());
    }
    // `control-cli results` printed the same reports.
    assert!(h.wait("cli", PATIENCE).success(), "{}", h.log("cli"));
    let printed = std::fs::read_to_string(h.dir.join("cli.out")).unwrap();
    let printed: Vec<serde_json::Value> = printed
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(printed.len(), 2);
    for (p, r) in printed.iter().zip(&reports) {
        assert_eq!(p["cycle"], r.cycle);
        // serde_json's default parser may differ from the printed value in the last bit.
        let v1 = p["v1_mm_s"].as_f64().unwrap();
        assert!(
            (v1 - r.v1 * 1e3).abs() <= 1e-12 * v1.abs(),
            "{v1} vs {}",
            r.v1 * 1e3
        );
    }
    drop(subscriber);
    drop(results);
    drop(watcher);
    h.finish();
}

/// `--stride K` publishes every K-th step; the sequence numbers stay contiguous, so nothing
/// counts as lost, and a rerun into the same folder is refused rather than overwriting.
#[test]
fn stride_publishes_every_kth_step() {
    let mut h = Harness::new("stride", DEADLINE);
    let trace = h.dir.join("trace.txt");
    let out = h.dir.join("a");
    let mut a = h.command("analysis-node");
    a.arg("--once")
        .arg("--no-figures")
        .arg("--out")
        .arg(&out)
        .arg("--trace")
        .arg(&trace);
    h.spawn("a", a);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b()).args(SHORT).args([
        "--stride",
        "10",
        "--wait-for-subscribers",
        "1",
        "--lossless",
    ]);
    h.spawn("sim", sim);
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert!(h.wait("a", PATIENCE).success(), "{}", h.log("a"));
    let lines = read_trace(&trace);
    assert!(lines.iter().all(|l| l.step % 10 == 0));
    assert!(lines
        .windows(2)
        .all(|w| w[1].step == w[0].step + 10 && w[1].sequence == w[0].sequence + 1));
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["samples_lost"], 0);
    assert_eq!(summary["epochs"][0]["cycles_measured"], 2);
    let mut again = h.command("analysis-node");
    again.arg("--once").arg("--out").arg(&out);
    let again = h.output(again);
    assert_eq!(again.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&again.stderr).contains("--force"));
    h.finish();
}

/// A subscriber that stops reading (SIGSTOP) never stalls the simulation in the default
/// mode, even while another one asks for lossless delivery (as launch's analysis does);
/// once it reads again it reports the samples it lost, and the lossless one lost none.
#[test]
fn stalled_subscriber_does_not_stall_the_sim() {
    let mut h = Harness::new("stall", DEADLINE);
    let out = h.dir.join("a");
    let lossless_out = h.dir.join("b");
    let mut a = h.command("analysis-node");
    a.arg("--once").arg("--no-figures").arg("--out").arg(&out);
    h.spawn("a", a);
    let mut b = h.command("analysis-node");
    b.arg("--once")
        .arg("--no-figures")
        .arg("--lossless")
        .arg("--out")
        .arg(&lossless_out);
    h.spawn("b", b);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .args(["--forever", "--wait-for-subscribers", "2"]);
    h.spawn("sim", sim);
    h.wait_until("the simulation to pass step 500", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 500)
    });
    h.signal("a", libc::SIGSTOP);
    let stalled_at = h.sim_step().unwrap();
    // Far more steps than the subscriber's queue holds (1024 at N = 200).
    h.wait_until("the simulation to run on", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > stalled_at + 5000)
    });
    h.signal("a", libc::SIGCONT);
    assert!(h.cli(&["stop"]).status.success());
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert!(h.wait("a", PATIENCE).success(), "{}", h.log("a"));
    let summary = read_json(&out.join("summary.json"));
    let lost = summary["samples_lost"].as_u64().unwrap();
    assert!(lost > 3000, "lost {lost}: {summary}");
    let received = summary["samples_received"].as_u64().unwrap();
    assert!(h.wait("b", PATIENCE).success(), "{}", h.log("b"));
    let lossless = read_json(&lossless_out.join("summary.json"));
    assert_eq!(lossless["samples_lost"], 0, "{lossless}");
    assert_eq!(lossless["first_sequence"], 0, "{lossless}");
    // The lossless subscriber received every sample the run sent.
    let sent = lossless["last_sequence"].as_u64().unwrap() + 1;
    assert_eq!(lossless["samples_received"].as_u64().unwrap(), sent);
    // The stalled one counts sequence gaps and, from the run's own count at its end, the
    // samples dropped after its last received one (which leave no gap).
    assert_eq!(
        received + lost,
        sent,
        "every sample is either received or counted lost: {summary}"
    );
    h.finish();
}

/// In lossless mode a killed subscriber stalls the simulation only until it is found dead:
/// the publisher drops its stuck queue, cleans the node up and runs to its end by itself.
/// (No other node is created after the kill: a new node would clean up the dead one.)
///
/// Deterministic: the run waits for two subscribers; the first is stopped (SIGSTOP) before the
/// second attaches, so the run fills its queue and stalls at about step 1024 whatever the
/// machine's speed (with a running subscriber a fast run could end before the test killed
/// it: a clean-clone CI run failed so), and only then is the first killed.
#[test]
fn lossless_run_survives_a_killed_subscriber() {
    let mut h = Harness::new("lossdead", DEADLINE);
    let report = h.dir.join("report.json");
    let mut sim = h.command("sim-node");
    sim.arg(fig1b()).args([
        "--steps",
        "6000",
        "--lossless",
        "--wait-for-subscribers",
        "2",
    ]);
    sim.arg("--report").arg(&report);
    h.spawn("sim", sim);
    let analysis = |h: &Harness, name: &str| {
        let mut a = h.command("analysis-node");
        a.arg("--once")
            .arg("--no-figures")
            .arg("--out")
            .arg(h.dir.join(name));
        a
    };
    let a = analysis(&h, "a");
    h.spawn("a", a);
    h.wait_for_state_subscribers(200, 1, PATIENCE);
    h.signal("a", libc::SIGSTOP);
    let b = analysis(&h, "b");
    h.spawn("b", b);
    h.wait_for_state_subscribers(200, 2, PATIENCE);
    // The run is stepping now and stalls once the stopped subscriber's queue is full; it
    // then serves no control request, which is the event waited for (6000 steps would take
    // a few tenths of a second if nothing held them back).
    h.wait_until("the simulation to stall in send", PATIENCE, || {
        h.cli(&["status", "--timeout", "0.3"]).status.code() == Some(5)
    });
    assert!(
        h.running("sim"),
        "the run should wait for the stopped subscriber"
    );
    h.kill("a");
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert_eq!(read_json(&report)["steps"], 6000);
    assert!(h.wait("b", PATIENCE).success(), "{}", h.log("b"));
    let summary = read_json(&h.dir.join("b/summary.json"));
    assert_eq!(
        summary["samples_lost"], 0,
        "lossless for the live one: {summary}"
    );
    h.finish();
}

/// SIGTERM ends a lossless run even while a live subscriber stalls it (SIGSTOP).
#[test]
fn sigterm_ends_a_lossless_run_stalled_by_a_subscriber() {
    let mut h = Harness::new("lossterm", DEADLINE);
    let mut a = h.command("analysis-node");
    a.arg("--once")
        .arg("--no-figures")
        .arg("--out")
        .arg(h.dir.join("a"));
    h.spawn("a", a);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .args(["--forever", "--lossless", "--wait-for-subscribers", "1"]);
    h.spawn("sim", sim);
    h.wait_until("the simulation to pass step 500", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 500)
    });
    h.signal("a", libc::SIGSTOP);
    // Past the subscriber's queue (1024 samples) the simulation waits in `send` and no
    // longer answers: wait for that.
    h.wait_until("the simulation to stall in send", PATIENCE, || {
        h.cli(&["status", "--timeout", "0.3"]).status.code() == Some(5)
    });
    h.signal("sim", libc::SIGTERM);
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    h.signal("a", libc::SIGCONT);
    assert!(h.wait("a", PATIENCE).success(), "{}", h.log("a"));
    let summary = read_json(&h.dir.join("a/summary.json"));
    assert_eq!(
        summary["samples_lost"], 0,
        "lossless up to the end: {summary}"
    );
    h.finish();
}
