//! Cross-process tests of the operator tools: `topic echo|hz|info`, `record` /
//! `replay`, the exports of a recording, `completions`. The real binaries, each test on its
//! own iceoryx2 prefix with a watchdog, nothing left in /dev/shm (see `tests::Harness`).

use std::path::Path;
use std::time::Duration;

use tests::{read_json, scene, Harness};

const SHORT: [&str; 4] = [
    "--set",
    "run.relax_cycles=1",
    "--set",
    "run.measure_cycles=2",
];
const DEADLINE: Duration = Duration::from_secs(400);
const PATIENCE: Duration = Duration::from_secs(180);

fn fig1b() -> String {
    scene("fig1b.toml").display().to_string()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn analysis(h: &Harness, out: &Path) -> std::process::Command {
    let mut cmd = h.command("analysis-node");
    cmd.arg("--once").arg("--no-figures").arg("--out").arg(out);
    cmd
}

/// The analysis of a replay gives the same numbers as the live analysis, to the last bit.
///
/// Live: a lossless simulation waits for two subscribers, the analysis node and the recorder,
/// so both see every sample from step 0. Replay: on another prefix, to a new analysis node.
/// The recording also seeks (`--start/--end`, checked through `topic echo`) and exports.
#[test]
fn analysis_of_a_replay_equals_the_live_analysis() {
    let mut live = Harness::new("live", DEADLINE);
    let recording = live.dir.join("run.grec");
    let live_out = live.dir.join("live");
    live.spawn("analysis", analysis(&live, &live_out));
    let mut record = live.command("control-cli");
    record.arg("record").arg("-o").arg(&recording);
    live.spawn("record", record);
    let mut sim = live.command("sim-node");
    sim.arg(fig1b())
        .args(SHORT)
        .args(["--forever", "--lossless", "--wait-for-subscribers", "2"]);
    live.spawn("sim", sim);
    // A drive change mid-run: the recording carries it, the replay's analysis opens the
    // same second epoch.
    live.wait_until("the simulation to pass step 4100", PATIENCE, || {
        live.sim_step().is_some_and(|s| s > 4100)
    });
    let set = live.cli(&["param", "set", "f", "55", "--json"]);
    assert!(set.status.success(), "{}", text(&set.stderr));
    let k: u64 = serde_json::from_slice::<serde_json::Value>(&set.stdout).unwrap()
        ["effective_step"]
        .as_u64()
        .unwrap();
    live.wait_until("the simulation to run 3 cycles on", PATIENCE, || {
        live.sim_step().is_some_and(|s| s > k + 6000)
    });
    assert!(live.cli(&["stop"]).status.success());
    assert!(live.wait("sim", PATIENCE).success(), "{}", live.log("sim"));
    assert!(
        live.wait("analysis", PATIENCE).success(),
        "{}",
        live.log("analysis")
    );
    assert!(
        live.wait("record", PATIENCE).success(),
        "{}",
        live.log("record")
    );

    let info = live.cli(&["replay", recording.to_str().unwrap(), "--info", "--json"]);
    assert!(info.status.success(), "{}", text(&info.stderr));
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    let live_summary = read_json(&live_out.join("summary.json"));
    assert_eq!(info["complete"], true);
    assert_eq!(info["lost"], 0);
    assert_eq!(live_summary["samples_lost"], 0);
    assert_eq!(info["last_step"], live_summary["last_step"]);
    // Both subscribers were counted before step 0 was sent, but under load a subscriber can
    // be counted a moment before its queue is connected, and miss the first samples (seen:
    // the analysis began at step 59 at load average 11). The replay starts where the live
    // analysis started, so that both analyse the same samples.
    let live_first = live_summary["first_step"].as_u64().unwrap();
    let recorded_first = info["first_step"].as_u64().unwrap();
    assert!(recorded_first <= live_first, "{info}");
    assert_eq!(
        info["frames"].as_u64().unwrap() - (live_first - recorded_first),
        live_summary["samples_received"].as_u64().unwrap()
    );
    if live_first > 0 || recorded_first > 0 {
        eprintln!(
            "note: the live analysis began at step {live_first}, the recording at {recorded_first}"
        );
    }

    // The replay, on its own prefix.
    let mut again = Harness::new("replay", DEADLINE);
    let replay_out = again.dir.join("replayed");
    again.spawn("analysis", analysis(&again, &replay_out));
    let mut replay = again.command("control-cli");
    replay
        .arg("replay")
        .arg(&recording)
        .args(["--rate", "0", "--start", &live_first.to_string()]);
    again.spawn("replay", replay);
    assert!(
        again.wait("replay", PATIENCE).success(),
        "{}",
        again.log("replay")
    );
    assert!(
        again.wait("analysis", PATIENCE).success(),
        "{}",
        again.log("analysis")
    );
    let replay_summary = read_json(&replay_out.join("summary.json"));
    assert_eq!(replay_summary["publisher"], "ended");
    for key in [
        "samples_received",
        "samples_lost",
        "first_sequence",
        "last_sequence",
        "first_step",
        "last_step",
        "scene_id",
        "epochs",
    ] {
        assert_eq!(replay_summary[key], live_summary[key], "{key}");
    }
    assert!(live_summary["epochs"][0]["v1_mm_s"].is_number());
    assert!(live_summary["epochs"][1]["v1_mm_s"].is_number());
    assert_eq!(
        live_summary["epochs"].as_array().unwrap().len(),
        2,
        "one epoch per drive setting"
    );
    // Equal text is equal bits (serde_json prints the shortest round-trip form).
    for epoch in ["epoch-00", "epoch-01"] {
        for file in [
            "summary.json",
            "blocks.csv",
            "field.csv",
            "displacements.csv",
        ] {
            let a = std::fs::read_to_string(live_out.join(epoch).join(file)).ok();
            let b = std::fs::read_to_string(replay_out.join(epoch).join(file)).ok();
            assert!(
                a.is_some() || file == "displacements.csv",
                "live {epoch}/{file}"
            );
            assert_eq!(a, b, "{epoch}/{file}");
        }
    }

    // Seek: steps 1000..=1002 only, seen by `topic echo` attached to the replay.
    let mut echo = again.command("control-cli");
    echo.args([
        "topic",
        "echo",
        "states",
        "-n",
        "3",
        "--json",
        "--timeout",
        "60",
    ]);
    again.spawn("echo", echo);
    let mut replay = again.command("control-cli");
    replay
        .arg("replay")
        .arg(&recording)
        .args(["--start", "1000", "--end", "1002"]);
    again.spawn("seek", replay);
    assert!(
        again.wait("seek", PATIENCE).success(),
        "{}",
        again.log("seek")
    );
    assert!(
        again.wait("echo", PATIENCE).success(),
        "{}",
        again.log("echo")
    );
    let echoed = std::fs::read_to_string(again.dir.join("echo.out")).unwrap();
    let steps: Vec<u64> = echoed
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["step"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(steps, vec![1000, 1001, 1002]);

    // A replay answers status, pause, resume and stop like a simulation; drive changes are
    // refused (exit 4).
    let mut replay = again.command("control-cli");
    replay
        .arg("replay")
        .arg(&recording)
        .args(["--rate", "0.002", "--wait-for-subscribers", "0"]);
    again.spawn("controlled", replay);
    let status = |h: &Harness| -> serde_json::Value {
        let out = h.cli(&["status", "--json"]);
        serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null)
    };
    again.wait_until("the replay to answer", PATIENCE, || {
        status(&again)["state"] == "running"
    });
    assert!(again.cli(&["pause"]).status.success());
    let paused = status(&again);
    assert_eq!(paused["state"], "paused");
    // Each status is a round trip through the replay's loop, which would send frames
    // between the answers if the pause did not hold.
    for _ in 0..5 {
        assert_eq!(status(&again)["samples_sent"], paused["samples_sent"]);
    }
    let refused = again.cli(&["param", "set", "f", "60"]);
    assert_eq!(refused.status.code(), Some(4), "{}", text(&refused.stderr));
    assert!(text(&refused.stderr).contains("cannot change the drive"));
    assert!(again.cli(&["resume"]).status.success());
    assert_eq!(status(&again)["state"], "running");
    assert!(again.cli(&["stop"]).status.success());
    assert!(
        again.wait("controlled", PATIENCE).success(),
        "{}",
        again.log("controlled")
    );

    // Exports of the recording: one VTK frame every 500 steps, a GIF of the run.
    let export_dir = again.dir.join("export");
    let exported = again.cli(&[
        "replay",
        recording.to_str().unwrap(),
        "--export-to",
        export_dir.to_str().unwrap(),
        "--vtk-every",
        "500",
        "--gif",
        "--gif-width",
        "160",
    ]);
    assert!(exported.status.success(), "{}", text(&exported.stderr));
    let pvd = std::fs::read_to_string(export_dir.join("vtk/run.pvd")).unwrap();
    let last_step = live_summary["last_step"].as_u64().unwrap();
    // Each frame's particles (part 0) and its plate and walls (part 1).
    assert_eq!(
        pvd.matches("part=\"0\"").count() as u64,
        last_step / 500 + 1,
        "{pvd}"
    );
    assert_eq!(
        pvd.matches("part=\"1\"").count(),
        pvd.matches("part=\"0\"").count(),
        "{pvd}"
    );
    let gif = std::fs::read(export_dir.join("run.gif")).unwrap();
    assert!(gif.starts_with(b"GIF89a"));
    assert_eq!(gif.last(), Some(&0x3b), "the GIF trailer");
    again.finish();
    live.finish();
}

/// `topic echo`, `hz` and `info` on a live run, and their refusals.
#[test]
fn topic_echo_hz_info_on_a_live_run() {
    let mut h = Harness::new("topic", DEADLINE);
    let out = h.dir.join("out");
    h.spawn("analysis", analysis(&h, &out));
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .args(["--forever", "--set", "run.relax_cycles=0"]);
    h.spawn("sim", sim);
    h.wait_until("the simulation to answer", PATIENCE, || {
        h.sim_step().is_some()
    });

    let echo = h.cli(&[
        "topic",
        "echo",
        "states",
        "-n",
        "5",
        "--json",
        "--particles",
        "2",
    ]);
    assert!(echo.status.success(), "{}", text(&echo.stderr));
    let lines: Vec<serde_json::Value> = text(&echo.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 5);
    assert_eq!(lines[0]["particle_count"], 200);
    assert_eq!(lines[0]["particles"].as_array().unwrap().len(), 2);
    assert_eq!(lines[0]["frequency_hz"], 50.0);
    let steps: Vec<u64> = lines.iter().map(|l| l["step"].as_u64().unwrap()).collect();
    assert!(steps.windows(2).all(|w| w[1] > w[0]), "{steps:?}");

    let once = h.cli(&["topic", "echo", "granular/states", "--once"]);
    assert!(once.status.success());
    assert_eq!(text(&once.stdout).lines().count(), 1);
    assert!(text(&once.stdout).contains("N 200"));

    // The analysis node's per-cycle reports (the first closes cycle 0).
    let results = h.cli(&["topic", "echo", "results", "-n", "1", "--json"]);
    assert!(results.status.success(), "{}", text(&results.stderr));
    let report: serde_json::Value = serde_json::from_slice(&results.stdout).unwrap();
    assert_eq!(report["epoch"], 0);
    assert_eq!(report["frequency_hz"], 50.0);
    assert!(report["kinetic_energy"].as_f64().unwrap() > 0.0, "{report}");

    let scene = h.cli(&["topic", "echo", "scene"]);
    assert!(text(&scene.stdout).contains("name = \"fig1b\""));

    let hz = h.cli(&[
        "topic",
        "hz",
        "states",
        "--reports",
        "2",
        "--every",
        "0.3",
        "--json",
    ]);
    assert!(hz.status.success(), "{}", text(&hz.stderr));
    let reports: Vec<serde_json::Value> = text(&hz.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(reports.len(), 2);
    for r in &reports {
        assert!(r["rate_hz"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["min_s"].as_f64().unwrap() <= r["max_s"].as_f64().unwrap());
        assert!(r["std_dev_s"].as_f64().unwrap() >= 0.0);
        assert!(r["window"].as_u64().unwrap() >= 1);
    }

    let info = h.cli(&["topic", "info", "states", "--json"]);
    assert!(info.status.success(), "{}", text(&info.stderr));
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(info["publishers"], 1);
    assert_eq!(
        info["subscribers"], 1,
        "the analysis node; our own is not counted"
    );
    assert_eq!(info["max_subscribers"], 8);
    assert_eq!(info["subscriber_max_buffer_size"], 1024);
    assert_eq!(info["safe_overflow"], false);
    assert!(info["types"]
        .as_str()
        .unwrap()
        .contains("granular.ParticleState.v1"));
    let control = h.cli(&["topic", "info", "control", "--json"]);
    let control: serde_json::Value = serde_json::from_slice(&control.stdout).unwrap();
    assert_eq!(control["servers"], 1);
    assert_eq!(control["max_servers"], 1);
    let table = h.cli(&["topic", "info", "wake"]);
    assert!(text(&table.stdout).contains("notifiers"));

    // `--format json` on the listings, as `--json`.
    for (what, name) in [("topic", "granular/states"), ("node", "sim-node")] {
        let a = h.cli(&[what, "list", "--format", "json"]);
        let b = h.cli(&[what, "list", "--json"]);
        assert!(a.status.success(), "{}", text(&a.stderr));
        let a: serde_json::Value = serde_json::from_slice(&a.stdout).unwrap();
        let b: serde_json::Value = serde_json::from_slice(&b.stdout).unwrap();
        assert!(
            a.as_array().unwrap().iter().any(|x| x["name"] == name),
            "{a}"
        );
        assert_eq!(a.as_array().unwrap().len(), b.as_array().unwrap().len());
    }
    let table = h.cli(&["topic", "list", "--format", "table"]);
    assert!(text(&table.stdout).contains("publish_subscribe"));

    // Refusals: an unknown topic (1), a stream command on request-response (1).
    let unknown = h.cli(&["topic", "echo", "nope"]);
    assert_eq!(unknown.status.code(), Some(1));
    assert!(text(&unknown.stderr).contains("unknown topic"));
    let control_echo = h.cli(&["topic", "echo", "control"]);
    assert_eq!(control_echo.status.code(), Some(1));
    assert!(text(&control_echo.stderr).contains("request-response"));

    assert!(h.cli(&["stop"]).status.success());
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert!(
        h.wait("analysis", PATIENCE).success(),
        "{}",
        h.log("analysis")
    );
    // Nothing runs now: info finds no service (3), echo no scene in time (3).
    let absent = h.cli(&["topic", "info", "states"]);
    assert_eq!(absent.status.code(), Some(3), "{}", text(&absent.stderr));
    let late = h.cli(&["topic", "echo", "states", "--timeout", "0.3"]);
    assert_eq!(late.status.code(), Some(3), "{}", text(&late.stderr));
    h.finish();
}

/// A recorder killed mid-run leaves a file that still replays (the index is rebuilt).
#[test]
fn a_killed_recorder_leaves_a_readable_recording() {
    let mut h = Harness::new("killrec", DEADLINE);
    let recording = h.dir.join("cut.grec");
    let mut record = h.command("control-cli");
    record.arg("record").arg("-o").arg(&recording);
    h.spawn("record", record);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .args(["--forever", "--lossless", "--wait-for-subscribers", "1"]);
    h.spawn("sim", sim);
    h.wait_until("the simulation to pass step 300", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 300)
    });
    h.kill("record");
    // The simulation finds the dead recorder and runs on.
    let step = h.sim_step().unwrap_or(0);
    h.wait_until("the simulation to run on", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > step + 200)
    });
    assert!(h.cli(&["stop"]).status.success());
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    let info = h.cli(&["replay", recording.to_str().unwrap(), "--info", "--json"]);
    assert!(info.status.success(), "{}", text(&info.stderr));
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(info["complete"], false);
    assert!(info["frames"].as_u64().unwrap() > 100, "{info}");
    assert_eq!(info["lost"], 0);
    h.finish();
}

/// `completions bash` is a script bash accepts, registering the command and its subcommands.
#[test]
fn completion_scripts() {
    let h = Harness::new("complete", DEADLINE);
    for shell in ["bash", "zsh", "fish"] {
        let out = h.cli(&["completions", shell]);
        assert!(out.status.success(), "{shell}: {}", text(&out.stderr));
        let script = text(&out.stdout);
        for word in ["control-cli", "replay", "record", "topic"] {
            assert!(script.contains(word), "{shell}: {word}");
        }
    }
    let script = h.dir.join("control-cli.bash");
    std::fs::write(&script, h.cli(&["completions", "bash"]).stdout).unwrap();
    let check = std::process::Command::new("bash")
        .arg("-c")
        .arg(format!(
            "source {} && complete -p control-cli",
            script.display()
        ))
        .output()
        .unwrap();
    assert!(check.status.success(), "{}", text(&check.stderr));
    assert!(text(&check.stdout).contains("control-cli"));
    let bad = h.cli(&["completions", "tcsh"]);
    assert_eq!(bad.status.code(), Some(2));
    h.finish();
}

/// `tmux -L SOCKET ARGS...` (a server of the test's own).
fn tmux(socket: &str, args: &[&str]) -> std::process::Output {
    std::process::Command::new("tmux")
        .arg("-L")
        .arg(socket)
        .args(args)
        .output()
        .expect("run tmux")
}

/// Ends the test's tmux server, also when the test fails.
struct TmuxServer(String);
impl Drop for TmuxServer {
    fn drop(&mut self) {
        let _ = tmux(&self.0, &["kill-server"]);
    }
}

/// `control-cli view` in a real terminal (tmux): it draws the bed in braille and the status
/// line, and its keys change f and A0, pause and resume the run, and quit.
#[test]
fn view_under_tmux_draws_and_steers() {
    if std::process::Command::new("tmux")
        .arg("-V")
        .output()
        .is_err()
    {
        eprintln!("tmux is not installed; skipping the view test");
        return;
    }
    let mut h = Harness::new("view", DEADLINE);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b()).arg("--forever");
    h.spawn("sim", sim);
    h.wait_until("the simulation to answer", PATIENCE, || {
        h.sim_step().is_some()
    });
    let socket = h.prefix.trim_end_matches('_').to_string();
    let _server = TmuxServer(socket.clone());
    let view = format!(
        "{} view --fps 10",
        tests::bin_dir().join("control-cli").display()
    );
    let env_prefix = format!("{}={}", tests::PREFIX_ENV, h.prefix);
    let started = tmux(
        &socket,
        &[
            "new",
            "-d",
            "-x",
            "120",
            "-y",
            "40",
            "-e",
            &env_prefix,
            "-e",
            "IOX2_LOG_LEVEL=Error",
            &view,
        ],
    );
    assert!(started.status.success(), "{}", text(&started.stderr));
    let screen = || text(&tmux(&socket, &["capture-pane", "-p"]).stdout);
    h.wait_until("the view to draw the bed", PATIENCE, || {
        let s = screen();
        let braille = s
            .chars()
            .filter(|c| ('\u{2801}'..='\u{28ff}').contains(c))
            .count();
        s.contains("f = 50 Hz") && s.contains("v1, v2 per cycle") && braille > 100
    });
    let param = |name: &str| -> f64 {
        let out = h.cli(&["param", "get", name]);
        text(&out.stdout).trim().parse().unwrap_or(f64::NAN)
    };
    assert!(tmux(&socket, &["send-keys", "F"]).status.success());
    h.wait_until("F to raise f to 51 Hz", PATIENCE, || param("f") == 51.0);
    h.wait_until("the view to show f = 51 Hz", PATIENCE, || {
        screen().contains("f = 51 Hz")
    });
    tmux(&socket, &["send-keys", "a"]);
    // A0 changes at the next zero of sin φ.
    h.wait_until("a to lower A0 to 0.45 d0", PATIENCE, || {
        (param("A0") - 0.45).abs() < 1e-9
    });
    let state = || {
        let out = h.cli(&["status", "--json"]);
        serde_json::from_slice::<serde_json::Value>(&out.stdout)
            .map(|v| v["state"].as_str().unwrap_or("").to_string())
            .unwrap_or_default()
    };
    tmux(&socket, &["send-keys", "p"]);
    h.wait_until("p to pause", PATIENCE, || state() == "paused");
    tmux(&socket, &["send-keys", "p"]);
    h.wait_until("p to resume", PATIENCE, || state() == "running");
    tmux(&socket, &["send-keys", "q"]);
    h.wait_until("q to quit the view", PATIENCE, || {
        !tmux(&socket, &["has"]).status.success()
    });
    assert!(h.cli(&["stop"]).status.success());
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    h.finish();
}
