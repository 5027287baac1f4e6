//! Faults: `kill -9` of the simulation, of an analysis node and of control-cli at
//! random moments; SIGINT/SIGTERM of every node; a lossless recorder next to a lagging reader.
//!
//! The moments are drawn from a seeded generator whose seed each test prints
//! (`GRANULAR_TEST_SEED=<seed>` replays a schedule). Each test kills a bounded number of
//! times within bounded windows; deadlines only bound waits, nothing asserts a run time.
//! Every test has its own prefix and checks nothing of it is left in /dev/shm or
//! /tmp/iceoryx2.

use std::time::Duration;

use msgs::control::Command;
use tests::{check_results_tree, read_json, scene, Harness, RawControl, Rng};

const DEADLINE: Duration = Duration::from_secs(300);
const PATIENCE: Duration = Duration::from_secs(120);

fn fig1b() -> String {
    scene("fig1b.toml").display().to_string()
}

/// The simulation is killed three times at random steps; each time a new one starts on the
/// same prefix at once (not refused: the dead one's server is cleaned up), and the analysis
/// node, which survives all of it, writes what it had of the dead run and follows the next.
#[test]
fn killed_sims_are_replaced_and_the_analysis_follows_each() {
    let mut rng = Rng::from_env("killsims");
    let mut h = Harness::new("killsims", DEADLINE);
    let out = h.dir.join("out");
    let mut a = h.command("analysis-node");
    a.args(["--no-figures", "--relax-cycles", "1", "--out"])
        .arg(&out);
    h.spawn("analysis", a);
    let rounds = 3;
    for round in 0..=rounds {
        let name = format!("sim{round}");
        let mut sim = h.command("sim-node");
        sim.arg(fig1b()).args([
            "--forever",
            "--wait-for-subscribers",
            "1",
            "--set",
            "run.relax_cycles=1",
        ]);
        h.spawn(&name, sim);
        let kill_after = rng.range(100, 4000);
        h.wait_until(
            &format!("{name} to pass step {kill_after}"),
            PATIENCE,
            || h.sim_step().is_some_and(|s| s > kill_after),
        );
        assert!(h.running(&name), "{}", h.log(&name));
        if round < rounds {
            std::thread::sleep(rng.millis(0, 300));
            h.kill(&name);
            assert!(h.running("analysis"), "the analysis survives the kill");
        } else {
            assert!(h.cli(&["stop"]).status.success());
            assert!(h.wait(&name, PATIENCE).success(), "{}", h.log(&name));
        }
        // The analysis wrote the run it followed (run 0 at the top, then run-1, ...).
        let summary = if round == 0 {
            out.join("summary.json")
        } else {
            out.join(format!("run-{round}/summary.json"))
        };
        h.wait_until(&format!("the summary of run {round}"), PATIENCE, || {
            summary.is_file()
        });
        let s = read_json(&summary);
        let publisher = s["publisher"].as_str().unwrap().to_string();
        if round < rounds {
            assert!(
                publisher == "dead" || publisher == "vanished",
                "run {round}: {s}"
            );
        } else {
            assert_eq!(publisher, "ended", "{s}");
        }
        if round == 0 {
            assert_eq!(s["first_sequence"], 0, "run 0 seen from its start: {s}");
        }
        // Samples of one run only: a restarted simulation's samples (sequence from 0 again)
        // mixed into the dead one's would break this count.
        let (first, last) = (
            s["first_sequence"].as_u64().unwrap(),
            s["last_sequence"].as_u64().unwrap(),
        );
        let (received, lost) = (
            s["samples_received"].as_u64().unwrap(),
            s["samples_lost"].as_u64().unwrap(),
        );
        assert!(received > 0, "{s}");
        assert_eq!(received + lost, last - first + 1, "run {round}: {s}");
        assert!(h.running("analysis"), "{}", h.log("analysis"));
    }
    h.signal("analysis", libc::SIGTERM);
    assert!(
        h.wait("analysis", PATIENCE).success(),
        "{}",
        h.log("analysis")
    );
    let files = check_results_tree(&out).unwrap_or_else(|e| panic!("{e}"));
    assert!(files >= 4, "{files} results files");
    // No dead node is left registered once someone cleaned up.
    let nodes = msgs::bus::list_nodes(&h.prefix).unwrap();
    assert!(nodes.iter().all(|n| n.state != "alive"), "{nodes:?}");
    h.finish();
}

/// The analysis node is killed at random moments while drive changes make it write epoch
/// files several times a second: every JSON, CSV, PNG and SVG left is complete, a rerun into
/// the same folder is refused (even when the killed node never wrote summary.json), and with
/// `--force` a new node attaches to the simulation, which ran on through every kill.
#[test]
fn killed_analysis_never_leaves_a_torn_file() {
    let mut rng = Rng::from_env("tornfiles");
    let mut h = Harness::new("tornfiles", DEADLINE);
    let out = h.dir.join("out");
    let mut sim = h.command("sim-node");
    sim.arg(fig1b()).args(["--forever"]);
    h.spawn("sim", sim);
    h.wait_until("the simulation to answer", PATIENCE, || {
        h.sim_step().is_some()
    });
    // Drive changes from another thread: each closes an epoch, whose files are written.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let driver = {
        let stop = stop.clone();
        let prefix = h.prefix.clone();
        let mut rng = rng.clone();
        std::thread::spawn(move || {
            let control = RawControl::connect("test-driver", &prefix).expect("control");
            let mut changes = 0u64;
            let mut f = 50.0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                f = if f == 50.0 { 52.0 } else { 50.0 };
                let reply = control
                    .raw(Command::SetFrequency as u32, f)
                    .expect("the simulation answers");
                assert!(reply.accepted(), "{}", reply.reason());
                changes += 1;
                std::thread::sleep(rng.millis(30, 200));
            }
            changes
        })
    };
    let rounds = 4;
    for round in 0..rounds {
        let name = format!("analysis{round}");
        let mut a = h.command("analysis-node");
        a.args(["--once", "--relax-cycles", "0", "--out"]).arg(&out);
        if round > 0 {
            // Round 0 started on an empty folder; the others replace what the last left.
            a.arg("--force");
        }
        h.spawn(&name, a);
        h.wait_until(&format!("{name} to write an epoch"), PATIENCE, || {
            out.join("epoch-01").is_dir()
        });
        std::thread::sleep(rng.millis(0, 1500));
        assert!(h.running(&name), "{}", h.log(&name));
        let step = h.sim_step().expect("the simulation answers");
        h.kill(&name);
        let files = check_results_tree(&out).unwrap_or_else(|e| panic!("round {round}: {e}"));
        assert!(files > 0, "round {round}: no results files");
        // Temporary files left by the kill show it landed mid-write (they are never read).
        let pending = walk_names(&out)
            .into_iter()
            .filter(|n| n.contains(".tmp"))
            .count();
        eprintln!("tornfiles: round {round}: {files} complete files, {pending} temporary left by the kill");
        // The same folder again, without --force: refused, with the way out named.
        let mut again = h.command("analysis-node");
        again.args(["--once", "--out"]).arg(&out);
        let again = h.output(again);
        let err = String::from_utf8_lossy(&again.stderr);
        assert_eq!(again.status.code(), Some(1), "{err}");
        assert!(
            err.contains("already holds results") && err.contains("--force"),
            "{err}"
        );
        // The simulation ran on through the kill.
        h.wait_until("the simulation to run on", PATIENCE, || {
            h.sim_step().is_some_and(|s| s > step + 500)
        });
        let _ = std::fs::remove_dir_all(out.join("epoch-01"));
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let changes = driver.join().expect("the driver thread");
    assert!(changes > 4, "{changes} drive changes");
    assert!(h.cli(&["stop"]).status.success());
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    h.finish();
}

/// Names of every file under `dir`.
fn walk_names(dir: &std::path::Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            if e.path().is_dir() {
                stack.push(e.path());
            } else {
                out.push(e.file_name().to_string_lossy().into_owned());
            }
        }
    }
    out
}

/// control-cli is killed at random moments of its requests, 16 times (twice the control
/// service's client limit): the simulation keeps stepping and serving, the dead clients are
/// cleaned up, and the next request is answered.
#[test]
fn killed_control_cli_leaves_the_sim_serving() {
    let mut rng = Rng::from_env("killcli");
    let mut h = Harness::new("killcli", DEADLINE);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b()).args(["--forever"]);
    h.spawn("sim", sim);
    h.wait_until("the simulation to answer", PATIENCE, || {
        h.sim_step().is_some()
    });
    let requests: [&[&str]; 5] = [
        &["status"],
        &["param", "set", "f", "50"],
        &["param", "get", "B"],
        &["topic", "list"],
        &["node", "list"],
    ];
    let mut killed_running = 0;
    for i in 0..16 {
        let name = format!("cli{i}");
        let mut cli = h.command("control-cli");
        cli.args(requests[rng.range(0, requests.len() as u64) as usize]);
        h.spawn_quiet(&name, cli);
        // Uniform over a request's life (tens of ms), but every fourth kill within its
        // first milliseconds: with delays from 0-60 ms alone, a seed that draws 16 late ones
        // after 16 quick requests killed none mid-request (seed 1797521349146716883).
        let latest = if i % 4 == 0 { 4 } else { 60 };
        std::thread::sleep(rng.millis(0, latest));
        if h.kill_if_running(&name) {
            killed_running += 1;
        }
    }
    assert!(killed_running > 0, "no client was killed mid-request");
    let before = h.sim_step().expect("the simulation still answers");
    h.wait_until("the simulation to keep stepping", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > before + 500)
    });
    let set = h.cli(&["param", "set", "f", "55", "--json"]);
    assert!(
        set.status.success(),
        "{}",
        String::from_utf8_lossy(&set.stderr)
    );
    let get = h.cli(&["param", "get", "f"]);
    assert_eq!(String::from_utf8_lossy(&get.stdout).trim(), "55");
    // Every new node cleans up dead nodes: none that got as far as writing its details
    // (and so as opening a port) is left. A client killed within the first milliseconds of
    // creating its node can stay listed as dead without details: iceoryx2 0.10 cleans such a
    // node with its global config (the default prefix), not ours; it holds no port, and
    // `control-cli clean` / the harness remove its files.
    assert!(h.sim_step().is_some());
    let nodes = msgs::bus::list_nodes(&h.prefix).unwrap();
    let stale: Vec<_> = nodes
        .iter()
        .filter(|n| n.state == "dead" && !n.name.is_empty())
        .collect();
    assert!(stale.is_empty(), "dead clients left: {nodes:?}");
    let anonymous = nodes.iter().filter(|n| n.state == "dead").count();
    eprintln!("killcli: {killed_running} killed mid-request, {anonymous} dead node(s) without details left");
    assert!(h.cli(&["stop"]).status.success());
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    h.finish();
}

/// SIGINT and SIGTERM: analysis-node (mid-run and while waiting for a simulation),
/// `control-cli results`, sim-node (running and paused) and `control-cli launch` all stop
/// cleanly; the nodes exit 0 and write what they have, launch exits 130.
/// (`sigterm_stops_cleanly` in bus.rs covers SIGTERM of a running sim-node,
/// `launch_interrupted_stops_its_children` SIGINT of launch.)
#[test]
fn every_node_stops_cleanly_on_sigint_and_sigterm() {
    let mut h = Harness::new("signals", DEADLINE);
    for name in ["a_int", "a_term"] {
        let mut a = h.command("analysis-node");
        a.args(["--once", "--no-figures", "--relax-cycles", "0", "--out"])
            .arg(h.dir.join(name));
        h.spawn(name, a);
    }
    let mut results = h.command("control-cli");
    results.args(["results", "--json"]);
    h.spawn("results", results);
    let report = h.dir.join("report.json");
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .args(["--forever", "--wait-for-subscribers", "2", "--set"])
        .arg("run.relax_cycles=0")
        .arg("--report")
        .arg(&report);
    h.spawn("sim", sim);
    // Into the second cycle: the analysis has a measured cycle to write.
    h.wait_until("the simulation to pass step 4500", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 4500)
    });
    for (name, signal) in [("a_int", libc::SIGINT), ("a_term", libc::SIGTERM)] {
        h.signal(name, signal);
        assert!(h.wait(name, PATIENCE).success(), "{}", h.log(name));
        let s = read_json(&h.dir.join(name).join("summary.json"));
        assert_eq!(s["publisher"], "still-running", "{s}");
        // These subscribers are lossy (the default for an analysis that is not launch's own),
        // so on a loaded machine some samples are dropped: what shows that the node followed
        // the run into its second cycle is the last step it saw.
        assert!(s["last_step"].as_u64().unwrap() > 4000, "{s}");
        assert!(s["samples_received"].as_u64().unwrap() > 0, "{s}");
        assert!(
            s["epochs"][0]["cycles_measured"].as_u64().unwrap() >= 1,
            "{s}"
        );
        check_results_tree(&h.dir.join(name)).unwrap_or_else(|e| panic!("{e}"));
    }
    h.signal("results", libc::SIGTERM);
    assert!(
        h.wait("results", PATIENCE).success(),
        "{}",
        h.log("results")
    );
    h.signal("sim", libc::SIGINT);
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert_eq!(read_json(&report)["ended_by"], "signal");

    // A paused simulation, and an analysis node still waiting for one.
    let mut waiting = h.command("analysis-node");
    waiting.args(["--once", "--out"]).arg(h.dir.join("waiting"));
    h.spawn("waiting", waiting);
    let mut paused = h.command("sim-node");
    paused
        .arg(fig1b())
        .args(["--forever", "--paused", "--wait-for-subscribers", "0"]);
    h.spawn("paused", paused);
    h.wait_until("the paused simulation to answer", PATIENCE, || {
        h.sim_step().is_some()
    });
    h.signal("paused", libc::SIGTERM);
    assert!(h.wait("paused", PATIENCE).success(), "{}", h.log("paused"));
    h.signal("waiting", libc::SIGINT);
    assert!(
        h.wait("waiting", PATIENCE).success(),
        "{}",
        h.log("waiting")
    );

    // launch: SIGTERM (SIGINT is in bus.rs).
    let out = h.dir.join("launched");
    let mut launch = h.command("control-cli");
    launch
        .args(["launch", &fig1b(), "--forever", "--no-figures", "--out"])
        .arg(&out);
    h.spawn("launch", launch);
    h.wait_until("the launched simulation to pass step 500", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 500)
    });
    h.signal("launch", libc::SIGTERM);
    assert_eq!(
        h.wait("launch", PATIENCE).code(),
        Some(130),
        "{}",
        h.log("launch")
    );
    assert_eq!(read_json(&out.join("summary.json"))["publisher"], "ended");
    h.finish();
}

/// A lossless recorder loses nothing while its reader lags: the analysis node is stopped
/// (SIGSTOP) and continued at random moments, so its queue fills again and again; every
/// sample sent is received, none is counted lost.
#[test]
fn lossless_recorder_with_a_lagging_reader_loses_nothing() {
    let mut rng = Rng::from_env("lossless_lag");
    let mut h = Harness::new("losslag", DEADLINE);
    let out = h.dir.join("a");
    let mut a = h.command("analysis-node");
    a.args(["--once", "--no-figures", "--out"]).arg(&out);
    h.spawn("a", a);
    let report = h.dir.join("report.json");
    let mut sim = h.command("sim-node");
    // Long enough that the stalls below fall inside the run on a fast machine (the status
    // query is not answered while the run waits in `send`, hence the check of the process).
    sim.arg(fig1b())
        .args([
            "--steps",
            "120000",
            "--lossless",
            "--wait-for-subscribers",
            "1",
        ])
        .arg("--report")
        .arg(&report);
    h.spawn("sim", sim);
    h.wait_for_step_or_end(200, PATIENCE);
    for _ in 0..5 {
        if !h.running("sim") {
            break;
        }
        h.signal("a", libc::SIGSTOP);
        std::thread::sleep(rng.millis(100, 600));
        h.signal("a", libc::SIGCONT);
        std::thread::sleep(rng.millis(50, 300));
    }
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert!(h.wait("a", PATIENCE).success(), "{}", h.log("a"));
    let sent = read_json(&report)["samples_sent"].as_u64().unwrap();
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["samples_lost"], 0, "{s}");
    assert_eq!(s["samples_received"].as_u64().unwrap(), sent, "{s}");
    assert_eq!(sent, 120001, "the initial state and 120000 steps");
    h.finish();
}

/// A subscriber stalled until the run is over must still count what it missed: it reads the
/// samples queued when it stalled and then the run ends, so no sequence gap reveals the
/// samples dropped for it after that; the simulation's `RunEnd` count does (it reported 0
/// lost of 20,001 before `granular/states/end` existed).
///
/// The run is long (200,000 steps, about a second) so that it cannot end before the test has
/// seen it pass step 200 and stopped the subscriber (with 20,000 steps a fast run could end
/// first and the status query, with no simulation left to answer, never saw step 200). The
/// subscriber must have received something before it stalls: one stopped before its first
/// sample reports nothing received and nothing lost, as it cannot tell which samples were
/// meant for it.
#[test]
fn subscriber_stalled_to_the_end_counts_its_losses() {
    let mut h = Harness::new("stalltail", DEADLINE);
    let out = h.dir.join("a");
    let mut a = h.command("analysis-node");
    a.args(["--once", "--no-figures", "--out"]).arg(&out);
    h.spawn("a", a);
    let report = h.dir.join("report.json");
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .args(["--steps", "200000", "--wait-for-subscribers", "1"])
        .arg("--report")
        .arg(&report);
    h.spawn("sim", sim);
    h.wait_for_step_or_end(200, PATIENCE);
    h.signal("a", libc::SIGSTOP);
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    h.signal("a", libc::SIGCONT);
    assert!(h.wait("a", PATIENCE).success(), "{}", h.log("a"));
    let sent = read_json(&report)["samples_sent"].as_u64().unwrap();
    let s = read_json(&out.join("summary.json"));
    let received = s["samples_received"].as_u64().unwrap();
    let lost = s["samples_lost"].as_u64().unwrap();
    assert!(received < sent, "the stall dropped samples: {s}");
    assert_eq!(
        received + lost,
        sent,
        "every sample received or counted lost: {s}"
    );
    h.finish();
}
