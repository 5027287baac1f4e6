//! Bad input over the bus: control requests out of range, of the wrong type or
//! with no simulation; another layout or version on a service name; two simulations on one
//! machine. (Scene files are covered by `msgs/tests/scene_inputs.rs` and
//! `sim-node/tests/scene_fuzz.rs`; a second simulation on the same prefix by
//! `control_cli_exit_codes` in bus.rs.)

use std::time::Duration;

use msgs::bus::iceoryx2::prelude::*;
use msgs::bus::{names, Bus};
use msgs::control::{Command, ReplyStatus};
use msgs::StepHeader;
use tests::{read_json, read_trace, scene, Harness, RawControl};

const DEADLINE: Duration = Duration::from_secs(300);
const PATIENCE: Duration = Duration::from_secs(120);

fn fig1b() -> String {
    scene("fig1b.toml").display().to_string()
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Requests sent straight over the bus (past control-cli's own checks): out of range, NaN,
/// infinite, past the stability bound, unknown command codes. Each is refused with a reason
/// and the simulation's drive and step are unchanged. control-cli refuses wrong types
/// (not a number, unknown parameter) before sending anything.
#[test]
fn bad_control_requests_are_refused_and_change_nothing() {
    let mut h = Harness::new("badreq", DEADLINE);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b()).args(["--forever", "--paused"]);
    h.spawn("sim", sim);
    h.wait_until("the simulation to answer", PATIENCE, || {
        h.sim_step().is_some()
    });
    let control = RawControl::connect("test-raw", &h.prefix).expect("a simulation serves");
    let before = control.raw(Command::Status as u32, 0.0).unwrap();
    let f = Command::SetFrequency as u32;
    let a = Command::SetAmplitude as u32;
    let b = Command::SetModulation as u32;
    let cases: Vec<(u32, f64, &str)> = vec![
        (f, f64::NAN, "f"),
        (f, f64::INFINITY, "f"),
        (f, -50.0, "f"),
        (f, 0.0, "f"),
        (f, 1e9, "f"),
        (f, 0.001, "stab"),
        (a, f64::NAN, "A0"),
        (a, f64::NEG_INFINITY, "A0"),
        (a, -1e-3, "A0"),
        (b, 1.5, "B"),
        (b, -0.1, "B"),
        (b, f64::NAN, "B"),
    ];
    for (command, value, names_) in &cases {
        let reply = control.raw(*command, *value).expect("an answer");
        assert_eq!(
            reply.status,
            ReplyStatus::Refused as u32,
            "command {command} value {value}: {}",
            reply.reason()
        );
        let reason = reply.reason();
        assert!(
            !reason.is_empty() && reason.to_lowercase().contains(&names_.to_lowercase()),
            "command {command} value {value}: reason `{reason}`"
        );
    }
    for code in [0u32, 8, 99, u32::MAX] {
        let reply = control.raw(code, 1.0).expect("an answer");
        assert_eq!(reply.status, ReplyStatus::UnknownCommand as u32);
        assert!(
            reply.reason().contains("unknown command code"),
            "{}",
            reply.reason()
        );
    }
    let after = control.raw(Command::Status as u32, 0.0).unwrap();
    assert_eq!(
        (
            after.frequency,
            after.amplitude,
            after.modulation,
            after.drive_revision,
            after.step
        ),
        (
            before.frequency,
            before.amplitude,
            before.modulation,
            before.drive_revision,
            before.step
        ),
        "the refused requests changed nothing"
    );
    // control-cli: wrong types and names are refused before anything is sent.
    let not_a_number = h.cli(&["param", "set", "f", "fifty"]);
    assert_eq!(
        not_a_number.status.code(),
        Some(2),
        "{}",
        stderr(&not_a_number)
    );
    assert!(stderr(&not_a_number).contains("invalid value"));
    let unknown = h.cli(&["param", "set", "gamma", "1"]);
    assert_eq!(unknown.status.code(), Some(1));
    assert!(
        stderr(&unknown).contains("unknown parameter"),
        "{}",
        stderr(&unknown)
    );
    for (name, value) in [("f", "nan"), ("f", "inf"), ("A0", "-0.1"), ("B", "NaN")] {
        let out = h.cli(&["param", "set", name, value]);
        assert_eq!(
            out.status.code(),
            Some(4),
            "{name} = {value}: {}",
            stderr(&out)
        );
        assert!(
            stderr(&out).contains("nothing was sent"),
            "{}",
            stderr(&out)
        );
    }
    let after_cli = control.raw(Command::Status as u32, 0.0).unwrap();
    assert_eq!(after_cli.drive_revision, before.drive_revision);
    assert_eq!(after_cli.step, before.step);
    // Still a working simulation.
    assert!(h.cli(&["resume"]).status.success());
    h.wait_until("the simulation to step", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 100)
    });
    assert!(h.cli(&["stop"]).status.success());
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    drop(control);
    h.finish();
}

/// Every request with no simulation on the prefix: exit 3 and a message saying so; the same
/// after a simulation was killed (its stale server does not count).
#[test]
fn requests_without_a_running_simulation_exit_3() {
    let mut h = Harness::new("nosim", DEADLINE);
    let requests: [&[&str]; 7] = [
        &["status"],
        &["param", "get", "f"],
        &["param", "list"],
        &["param", "set", "f", "55"],
        &["pause"],
        &["resume"],
        &["stop"],
    ];
    let check = |h: &Harness, when: &str| {
        for r in requests {
            let out = h.cli(r);
            assert_eq!(
                out.status.code(),
                Some(3),
                "{when}: {r:?}: {}",
                stderr(&out)
            );
            assert!(
                stderr(&out).contains("no simulation is running"),
                "{when}: {r:?}: {}",
                stderr(&out)
            );
        }
    };
    check(&h, "never started");
    let mut sim = h.command("sim-node");
    sim.arg(fig1b()).arg("--forever");
    h.spawn("sim", sim);
    h.wait_until("the simulation to answer", PATIENCE, || {
        h.sim_step().is_some()
    });
    h.kill("sim");
    check(&h, "killed");
    h.finish();
}

/// A states sample of another layout under the same type name: what a build with another
/// `ParticleState` (another version) would create.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
struct OtherParticleState {
    x: f64,
    y: f64,
}

// SAFETY: plain `repr(C)` data; the name is deliberately that of the real type.
unsafe impl ZeroCopySend for OtherParticleState {
    unsafe fn type_name() -> &'static str {
        "granular.ParticleState.v1"
    }
}

/// A control request of a later version.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
struct ControlRequestV2 {
    command: u32,
    flags: u32,
    value: f64,
    extra: f64,
}

// SAFETY: plain `repr(C)` data.
unsafe impl ZeroCopySend for ControlRequestV2 {
    unsafe fn type_name() -> &'static str {
        "granular.ControlRequest.v2"
    }
}

/// Another layout (same type name, other size) or another version (other type name) on a
/// service name: every node is refused at open, names the service and says why; no
/// undefined behaviour, no hang.
#[test]
fn another_layout_or_version_is_refused_at_open() {
    let h = Harness::new("layout", DEADLINE);
    let foreign = Bus::new("foreign-build", &h.prefix).unwrap();
    // Another layout of the states.
    let states = foreign
        .node()
        .service_builder(&ServiceName::new(names::STATES).unwrap())
        .publish_subscribe::<[OtherParticleState]>()
        .user_header::<StepHeader>()
        .create()
        .unwrap();
    let mut sim = h.command("sim-node");
    sim.arg(fig1b()).arg("--forever");
    let out = h.output(sim);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains(names::STATES)
            && err.contains("IncompatibleTypes")
            && err.contains("another version"),
        "{err}"
    );
    drop(states);
    // Another version of the control request.
    let control = foreign
        .node()
        .service_builder(&ServiceName::new(names::CONTROL).unwrap())
        .request_response::<ControlRequestV2, msgs::control::ControlReply>()
        .create()
        .unwrap();
    let _server = control.server_builder().create().unwrap();
    let status = h.cli(&["status"]);
    let err = stderr(&status);
    assert_eq!(status.status.code(), Some(1), "{err}");
    assert!(
        err.contains(names::CONTROL) && err.contains("another version"),
        "{err}"
    );
    let mut sim = h.command("sim-node");
    sim.arg(fig1b()).arg("--forever");
    let out = h.output(sim);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains(names::CONTROL), "{}", stderr(&out));
    // Results of another type: `control-cli results` is refused too.
    let results = foreign
        .node()
        .service_builder(&ServiceName::new(names::RESULTS).unwrap())
        .publish_subscribe::<u64>()
        .create()
        .unwrap();
    let watch = h.cli(&["results", "--count", "1"]);
    assert_eq!(watch.status.code(), Some(1), "{}", stderr(&watch));
    assert!(
        stderr(&watch).contains("another version"),
        "{}",
        stderr(&watch)
    );
    drop(results);
    drop(_server);
    drop(control);
    drop(foreign);
    h.finish();
}

/// Two simulations on one machine under two prefixes: each analysis sees only its own
/// simulation's samples, a change on one leaves the other alone, and each prefix lists only
/// its own nodes.
#[test]
fn two_simulations_on_two_prefixes_do_not_cross_talk() {
    let mut one = Harness::new("twoA", DEADLINE);
    let mut two = Harness::new("twoB", DEADLINE);
    for (h, f) in [(&mut one, "50"), (&mut two, "60")] {
        let mut a = h.command("analysis-node");
        a.args(["--once", "--no-figures", "--out"])
            .arg(h.dir.join("a"))
            .arg("--trace")
            .arg(h.dir.join("trace.txt"));
        h.spawn("a", a);
        let mut sim = h.command("sim-node");
        sim.arg(fig1b())
            .args([
                "--forever",
                "--lossless",
                "--wait-for-subscribers",
                "1",
                "--set",
            ])
            .arg(format!("plate.frequency_hz={f}"));
        h.spawn("sim", sim);
    }
    for h in [&one, &two] {
        h.wait_until("both simulations to pass step 500", PATIENCE, || {
            h.sim_step().is_some_and(|s| s > 500)
        });
    }
    let set = one.cli(&["param", "set", "B", "0.3", "--json"]);
    assert!(set.status.success(), "{}", stderr(&set));
    let k: serde_json::Value = serde_json::from_slice(&set.stdout).unwrap();
    let k = k["effective_step"].as_u64().unwrap();
    one.wait_until("the change to apply", PATIENCE, || {
        one.sim_step().is_some_and(|s| s > k + 200)
    });
    let b_two = two.cli(&["param", "get", "B"]);
    assert_eq!(String::from_utf8_lossy(&b_two.stdout).trim(), "0.5");
    let f_two = two.cli(&["param", "get", "f"]);
    assert_eq!(String::from_utf8_lossy(&f_two.stdout).trim(), "60");
    let (pid_one, pid_two) = (one.pid("sim") as i32, two.pid("sim") as i32);
    let nodes_one = msgs::bus::list_nodes(&one.prefix).unwrap();
    assert!(nodes_one.iter().any(|n| n.pid == pid_one));
    assert!(nodes_one.iter().all(|n| n.pid != pid_two), "{nodes_one:?}");
    for h in [&mut one, &mut two] {
        assert!(h.cli(&["stop"]).status.success());
        assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
        assert!(h.wait("a", PATIENCE).success(), "{}", h.log("a"));
    }
    let (t1, t2) = (
        read_trace(&one.dir.join("trace.txt")),
        read_trace(&two.dir.join("trace.txt")),
    );
    assert!(t1.iter().all(|l| l.frequency == 50.0));
    assert!(t2
        .iter()
        .all(|l| l.frequency == 60.0 && l.modulation == 0.5));
    assert!(t1.iter().any(|l| l.modulation == 0.3));
    for (h, t) in [(&one, &t1), (&two, &t2)] {
        assert!(t
            .windows(2)
            .all(|w| w[1].sequence == w[0].sequence + 1 && w[1].step == w[0].step + 1));
        let s = read_json(&h.dir.join("a/summary.json"));
        assert_eq!(s["samples_lost"], 0, "{s}");
    }
    one.finish();
    two.finish();
}

/// Every subcommand with hostile values (inf, NaN, -0, 1e308, empty, 10 kB, non-UTF-8, an
/// over-long prefix): none panics (exit 101) and none hangs (each invocation is bounded and
/// killed past its patience). No simulation runs, so bus commands end with exit 3 at most
/// after their (short) timeout.
#[test]
fn hostile_values_never_panic_or_hang() {
    use std::ffi::{OsStr, OsString};
    use std::os::unix::ffi::OsStrExt;
    let h = Harness::new("hostile", DEADLINE);
    let big = "9".repeat(10_000);
    let long_prefix = "p".repeat(200);
    let not_utf8 = OsStr::from_bytes(b"\xff\xfe\x80").to_os_string();
    let mut values: Vec<OsString> = ["inf", "-inf", "NaN", "-0", "1e308", "-1", ""]
        .iter()
        .map(OsString::from)
        .collect();
    values.push(OsString::from(&big));
    values.push(not_utf8);
    let f = fig1b();
    let nowhere = h.dir.join("none.grec").display().to_string();
    let rec = h.dir.join("r.grec").display().to_string();
    // `V` is replaced by each value, `OUT` by a fresh folder.
    let t = "0.2";
    let templates: Vec<Vec<&str>> = vec![
        vec!["control-cli", "status", "--timeout", "V"],
        vec!["control-cli", "status", "--prefix", "V", "--timeout", t],
        vec!["control-cli", "param", "set", "f", "V", "--timeout", t],
        vec!["control-cli", "param", "set", "A0", "V", "--timeout", t],
        vec!["control-cli", "param", "set", "V", "1", "--timeout", t],
        vec!["control-cli", "param", "get", "V", "--timeout", t],
        vec!["control-cli", "pause", "--timeout", "V"],
        vec!["control-cli", "stop", "--timeout", "V"],
        vec!["control-cli", "node", "list", "--prefix", "V"],
        vec!["control-cli", "clean", "--prefix", "V"],
        vec!["control-cli", "topic", "echo", "states", "--timeout", "V"],
        vec!["control-cli", "topic", "echo", "V", "--timeout", t],
        vec![
            "control-cli",
            "topic",
            "echo",
            "states",
            "--count",
            "V",
            "--timeout",
            t,
        ],
        vec![
            "control-cli",
            "topic",
            "hz",
            "states",
            "--every",
            "V",
            "--timeout",
            t,
        ],
        vec![
            "control-cli",
            "topic",
            "hz",
            "states",
            "--window",
            "V",
            "--timeout",
            t,
        ],
        vec!["control-cli", "topic", "info", "V", "--timeout", t],
        vec!["control-cli", "results", "--timeout", "V"],
        vec!["control-cli", "results", "--count", "V", "--timeout", t],
        vec!["control-cli", "view", "--fps", "V", "--timeout", t],
        vec!["control-cli", "record", "-o", "OUT", "--wait-for-sim", "V"],
        vec![
            "control-cli",
            "record",
            "-o",
            "OUT",
            "--max-size",
            "V",
            "--wait-for-sim",
            t,
        ],
        vec![
            "control-cli",
            "record",
            "-o",
            "OUT",
            "--stride",
            "V",
            "--wait-for-sim",
            t,
        ],
        vec!["control-cli", "record", "-o", "V", "--wait-for-sim", t],
        vec!["control-cli", "replay", "V"],
        vec!["control-cli", "replay", &nowhere, "--rate", "V"],
        vec![
            "control-cli",
            "replay",
            &rec,
            "--rate",
            "V",
            "--wait-for-subscribers",
            "0",
        ],
        vec!["control-cli", "replay", &rec, "--start", "V", "--info"],
        vec!["control-cli", "launch", &f, "--stride", "V", "--out", "OUT"],
        vec![
            "control-cli",
            "launch",
            &f,
            "--cycles",
            "V",
            "--out",
            "OUT",
            "--prefix",
            "a b",
        ],
        vec!["control-cli", "launch", &f, "--prefix", "V", "--out", "OUT"],
        vec!["control-cli", "launch", "V", "--out", "OUT"],
        vec![
            "control-cli",
            "run",
            &f,
            "--set",
            "plate.frequency_hz=V",
            "--out",
            "OUT",
        ],
        vec![
            "control-cli",
            "run",
            &f,
            "--set",
            "run.steps_per_cycle=V",
            "--out",
            "OUT",
        ],
        vec!["control-cli", "run", &f, "--set", "V", "--out", "OUT"],
        vec!["control-cli", "run", &f, "--threads", "V", "--out", "OUT"],
        vec![
            "control-cli",
            "run",
            &f,
            "--dump-every",
            "V",
            "--set",
            "run.steps_per_cycle=1",
            "--out",
            "OUT",
        ],
        vec!["control-cli", "run", "V", "--out", "OUT"],
        vec![
            "control-cli",
            "run",
            &f,
            "--out",
            "V",
            "--set",
            "run.steps_per_cycle=1",
        ],
        vec![
            "control-cli",
            "sweep",
            "plan",
            &f,
            "--vary",
            "plate.frequency_hz=V",
        ],
        vec!["control-cli", "sweep", "plan", &f, "--vary", "V"],
        vec![
            "control-cli",
            "sweep",
            "plan",
            &f,
            "--vary",
            "plate.frequency_hz=40:V:10",
        ],
        vec![
            "control-cli",
            "sweep",
            "plan",
            &f,
            "--vary",
            "plate.frequency_hz=40,50",
            "--seeds",
            "V",
        ],
        vec![
            "control-cli",
            "sweep",
            "plan",
            &f,
            "--vary",
            "plate.frequency_hz=40,50",
            "--shards",
            "V",
        ],
        vec!["control-cli", "sweep", "collect", "V"],
        vec!["control-cli", "figure", "V"],
        vec![
            "control-cli",
            "figure",
            "fig1a",
            "--jobs",
            "V",
            "--out",
            "OUT",
            "--work",
            "OUT",
        ],
        vec!["control-cli", "study", "V"],
        vec![
            "control-cli",
            "bench",
            &f,
            "--steps",
            "V",
            "--rounds",
            "1",
            "--warmup",
            "0",
        ],
        vec![
            "control-cli",
            "bench",
            &f,
            "--threads",
            "V",
            "--steps",
            "10",
            "--rounds",
            "1",
            "--warmup",
            "0",
        ],
        vec![
            "control-cli",
            "bench",
            &f,
            "--integrator",
            "V",
            "--steps",
            "10",
            "--rounds",
            "1",
        ],
        vec![
            "control-cli",
            "bench",
            &f,
            "--set",
            "particles.count=V",
            "--steps",
            "10",
            "--rounds",
            "1",
            "--warmup",
            "0",
        ],
        vec!["control-cli", "completions", "V"],
        vec!["control-cli", "V"],
        vec!["sim-node", &f, "--stride", "V", "--steps", "10"],
        vec![
            "sim-node",
            &f,
            "--steps",
            "V",
            "--set",
            "run.steps_per_cycle=1",
        ],
        vec![
            "sim-node",
            &f,
            "--set",
            "plate.amplitude_d0=V",
            "--steps",
            "10",
        ],
        vec!["sim-node", &f, "--prefix", "V", "--steps", "10"],
        vec!["sim-node", "V"],
        vec![
            "analysis-node",
            "--out",
            "OUT",
            "--once",
            "--wait-for-sim",
            "V",
        ],
        vec!["analysis-node", "--out", "V", "--once", "--wait-for-sim", t],
        vec![
            "analysis-node",
            "--out",
            "OUT",
            "--once",
            "--prefix",
            "V",
            "--wait-for-sim",
            t,
        ],
    ];
    // A real recording for the replay cases: a short headless-free sim, recorded.
    make_recording(&h, &rec, 200, 50);
    let mut jobs: Vec<Vec<OsString>> = Vec::new();
    for template in &templates {
        let mut with: Vec<&OsString> = values.iter().collect();
        let prefix = OsString::from(&long_prefix);
        if template.contains(&"--prefix") {
            with.push(&prefix);
        }
        for v in with {
            let n = jobs.len();
            jobs.push(
                template
                    .iter()
                    .map(|a| match *a {
                        "V" => v.clone(),
                        "OUT" => h.dir.join(format!("out-{n}")).into_os_string(),
                        other if other.contains('V') && other.contains('=') => {
                            let mut s = OsString::from(other.replace('V', ""));
                            s.push(v);
                            s
                        }
                        other => OsString::from(other),
                    })
                    .collect(),
            );
        }
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let failures = std::sync::Mutex::new(Vec::<String>::new());
    std::thread::scope(|s| {
        for _ in 0..3 {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                let Some(args) = jobs.get(i) else { return };
                let mut cmd = h.command(args[0].to_str().unwrap());
                cmd.args(&args[1..]);
                let shown: Vec<String> = args
                    .iter()
                    .map(|a| {
                        let t = a.to_string_lossy();
                        if t.len() > 40 {
                            format!("{}…({} bytes)", &t[..20], t.len())
                        } else {
                            t.into_owned()
                        }
                    })
                    .collect();
                match h.output_within(cmd, Duration::from_secs(30)) {
                    None => failures
                        .lock()
                        .unwrap()
                        .push(format!("hung: {}", shown.join(" "))),
                    Some(o) => {
                        let e = stderr(&o);
                        if o.status.code() == Some(101) || e.contains("panicked") {
                            failures.lock().unwrap().push(format!(
                                "panicked ({:?}): {}\n{}",
                                o.status.code(),
                                shown.join(" "),
                                e.lines().take(3).collect::<Vec<_>>().join("\n")
                            ));
                        }
                    }
                }
            });
        }
    });
    let failures = failures.into_inner().unwrap();
    assert!(
        failures.is_empty(),
        "{} of {} invocations failed:\n{}",
        failures.len(),
        jobs.len(),
        failures.join("\n")
    );
    h.finish();
}

/// Records `steps` steps of fig1b with `particles` disks to `path`.
fn make_recording(h: &Harness, path: &str, particles: u32, steps: u32) {
    let mut sim = h.command("sim-node");
    sim.args([&fig1b(), "--lossless", "--wait-for-subscribers", "1", "-q"])
        .arg("--steps")
        .arg(steps.to_string())
        .arg("--set")
        .arg(format!("particles.count={particles}"));
    let sim = sim
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn sim-node");
    let out = h.cli(&["record", "-o", path, "--wait-for-sim", "30"]);
    assert!(out.status.success(), "record: {}", stderr(&out));
    let out = sim.wait_with_output().expect("sim-node ends");
    assert!(out.status.success());
}

/// A closed stdout (`| head -1`) ends a command quietly, without a panic message, and
/// with its node removed from the bus.
#[test]
fn a_closed_pipe_ends_commands_quietly() {
    use std::process::Stdio;
    let mut h = Harness::new("pipe", DEADLINE);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b()).arg("--forever");
    h.spawn("sim", sim);
    h.wait_until("the simulation to answer", PATIENCE, || {
        h.sim_step().is_some()
    });
    for args in [
        vec!["status"],
        vec!["topic", "hz", "states", "--every", "0.05"],
        vec!["topic", "echo", "states"],
        vec!["completions", "bash"],
        vec!["node", "list"],
    ] {
        // The reading end is closed before the command starts, so its first line finds no
        // reader however fast it writes (closing it after the spawn raced a quick command).
        let (reader, writer) = std::io::pipe().expect("a pipe");
        drop(reader);
        let mut cmd = h.command("control-cli");
        let child = cmd
            .args(&args)
            .stdout(writer)
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn control-cli");
        // The command holds the only writing end now.
        drop(cmd);
        let out = child.wait_with_output().expect("wait");
        let e = stderr(&out);
        assert_eq!(out.status.code(), Some(141), "{args:?}: {e}");
        assert!(!e.contains("panicked"), "{args:?}: {e}");
    }
    let nodes = msgs::bus::list_nodes(&h.prefix).unwrap();
    assert!(
        nodes
            .iter()
            .all(|n| n.name == "sim-node" && n.state == "alive"),
        "{nodes:?}"
    );
    h.finish();
}

/// `run` with a scene past the stability bound exits 4 (refused), as the README says,
/// and creates no results folder; prefixes that iceoryx2 would choke on are refused.
#[test]
fn refusals_have_their_exit_codes() {
    let h = Harness::new("refusals", DEADLINE);
    let out_dir = h.dir.join("unstable");
    let od = out_dir.display().to_string();
    let out = h.cli(&[
        "run",
        &fig1b(),
        "--set",
        "run.steps_per_cycle=4",
        "--out",
        &od,
    ]);
    assert_eq!(out.status.code(), Some(4), "{}", stderr(&out));
    assert!(stderr(&out).contains("stability bound"), "{}", stderr(&out));
    assert!(!out_dir.exists());
    let mut sim = h.command("sim-node");
    sim.args([&fig1b(), "--set", "run.steps_per_cycle=4"]);
    let out = h.output(sim);
    assert_eq!(out.status.code(), Some(4), "{}", stderr(&out));
    for prefix in ["p".repeat(178), "p".repeat(255), "a b".into(), "x/y".into()] {
        let out = h.cli(&["status", "--prefix", &prefix]);
        assert_eq!(out.status.code(), Some(1), "{prefix}: {}", stderr(&out));
        assert!(stderr(&out).contains("not a valid"), "{}", stderr(&out));
        let mut sim = h.command("sim-node");
        sim.args([&fig1b(), "--steps", "1"])
            .env(tests::PREFIX_ENV, &prefix);
        let out = h.output(sim);
        assert_eq!(out.status.code(), Some(1), "{prefix}: {}", stderr(&out));
    }
    h.finish();
}

/// `replay` at its recorded rate waits between samples; the clock runs on between its check
/// and its subtraction, which panicked ("overflow when subtracting durations") in about
/// four replays of five of 20,000 small samples. Five such replays end with 0.
#[test]
fn replay_at_the_recorded_rate_never_panics() {
    let h = Harness::new("replayrate", DEADLINE);
    let rec = h.dir.join("r.grec").display().to_string();
    make_recording(&h, &rec, 4, 20_000);
    for round in 0..5 {
        let out = h.cli(&["replay", &rec, "--wait-for-subscribers", "0"]);
        assert_eq!(
            out.status.code(),
            Some(0),
            "round {round}: {}",
            stderr(&out)
        );
    }
    h.finish();
}
