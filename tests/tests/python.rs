//! The Python package (`python/granular_bus`) against the Rust nodes, over real shared memory:
//! its wire types and service settings agree with msgs, its live example measures what
//! analysis-node measures, and its control client gets control-cli's answers.
//!
//! These tests need python3 with the iceoryx2 0.10 bindings and numpy (`pip install
//! ./python`; `.ci/run` does it). Without them they fail and say so: a skipped check would
//! let a wire change break Python unnoticed. `GRANULAR_PYTHON` names another interpreter.
//! The package is imported from the checkout (PYTHONPATH), not from an installed copy.

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::time::Duration;

use msgs::bus::iceoryx2::prelude::ZeroCopySend;
use msgs::bus::{self, events, Bus, CycleReport, RunEnd};
use msgs::control::{Command as ControlCommand, ControlReply, ControlRequest, Param};
use msgs::control::{ReplyStatus, RunState, REASON_LEN};
use msgs::wire::report_valid;
use msgs::{ParticleState, RotationState, StepHeader};
use serde_json::{json, Value};
use tests::{read_json, scene, workspace_root, Harness, PREFIX_ENV};

const DEADLINE: Duration = Duration::from_secs(300);
const PATIENCE: Duration = Duration::from_secs(120);

/// The interpreter: `$GRANULAR_PYTHON`, else `python3`.
fn interpreter() -> String {
    std::env::var("GRANULAR_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// A python command that imports `granular_bus` from this checkout.
fn python(prefix: &str) -> Command {
    let root = workspace_root();
    let mut path = root.join("python").into_os_string();
    if let Some(old) = std::env::var_os("PYTHONPATH") {
        path.push(":");
        path.push(old);
    }
    let mut cmd = Command::new(interpreter());
    cmd.env("PYTHONPATH", path)
        .env(PREFIX_ENV, prefix)
        .env("IOX2_LOG_LEVEL", "Error")
        .current_dir(root);
    cmd
}

/// Fails the test with what to install when the interpreter or its packages are missing.
fn require_python() {
    let check = "import importlib.metadata as m, iceoryx2, numpy; \
                 v = m.version('iceoryx2'); \
                 assert v.startswith('0.10.'), 'iceoryx2 ' + v + ' is installed, 0.10.* is needed'";
    let out = python("unused_")
        .args(["-c", check])
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run `{}` ({e}): the Python tests need python3 with the iceoryx2 0.10 \
                 bindings and numpy; install them with `pip install ./python` (or set \
                 GRANULAR_PYTHON to an interpreter that has them)",
                interpreter()
            )
        });
    assert!(
        out.status.success(),
        "`{}` lacks the iceoryx2 0.10 bindings or numpy; install them with `pip install ./python` \
         (or `pip install 'iceoryx2==0.10.*' numpy`):\n{}",
        interpreter(),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Size, alignment, iceoryx2 type name and every field's offset and size of a wire type.
macro_rules! layout {
    ($t:ty { $($field:ident),* $(,)? }) => {{
        let value = <$t>::default();
        json!({
            // SAFETY: only reads the type name the derive attached; no layout is assumed here.
            "type_name": unsafe { <$t as ZeroCopySend>::type_name() },
            "size": std::mem::size_of::<$t>(),
            "align": std::mem::align_of::<$t>(),
            "fields": [$(json!({
                "name": stringify!($field),
                "offset": std::mem::offset_of!($t, $field),
                "size": std::mem::size_of_val(&value.$field),
            })),*],
        })
    }};
}

/// The Rust side of everything Python must agree on, in the shape of
/// `granular_bus.layout.python_layout()`.
fn rust_layout() -> Value {
    let types = json!({
        "ParticleState": layout!(ParticleState { x, y, vx, vy, x_unwrapped, diameter }),
        "RotationState": layout!(RotationState { omega, angle }),
        "StepHeader": layout!(StepHeader {
            step, time, phase, frequency, amplitude, modulation, cycle, sequence, scene_id,
            drive_revision, particle_count, time_step,
        }),
        "CycleReport": layout!(CycleReport {
            source, epoch, drive_revision, cycle, step, samples, samples_lost,
            relaxation_samples_lost, cycles_measured, measure_cycles, v1_minus_v2_block_cycles,
            valid, ready, frequency, amplitude, modulation, v1, v2, energy, v1_minus_v2_mean,
            v1_minus_v2_stderr, v1_mean, v1_stderr, v2_mean, v2_stderr, energy_mean,
            energy_stderr,
        }),
        "RunEnd": layout!(RunEnd { scene_id, samples_sent }),
        "ControlRequest": layout!(ControlRequest { command, reserved, value }),
        "ControlReply": layout!(ControlReply {
            status, command, effective_step, step, state, reserved, frequency, amplitude,
            modulation, drive_revision, particle_count, time, phase, d0, time_step, scene_id,
            samples_sent, reason,
        }),
    });
    let queue: serde_json::Map<String, Value> = [0usize, 1, 200, 10_000, 100_000, 1_000_000]
        .into_iter()
        .map(|n| (n.to_string(), json!(bus::state_queue_len(n))))
        .collect();
    let n = |s: &str| json!(s);
    json!({
        "types": types,
        "bus": {
            "names": {
                "states": n(bus::names::STATES),
                "rotation": n(bus::names::ROTATION),
                "scene": n(bus::names::SCENE),
                "scene_json": n(bus::names::SCENE_JSON),
                "control": n(bus::names::CONTROL),
                "results": n(bus::names::RESULTS),
                "wake": n(bus::names::WAKE),
                "run_end": n(bus::names::RUN_END),
            },
            "events": {
                "samples": events::SAMPLES.as_value(),
                "publisher_created": events::PUBLISHER_CREATED.as_value(),
                "publisher_dropped": events::PUBLISHER_DROPPED.as_value(),
                "publisher_dead": events::PUBLISHER_DEAD.as_value(),
                "end_of_run": events::END_OF_RUN.as_value(),
            },
            "prefix_env": bus::PREFIX_ENV,
            "default_prefix": bus::DEFAULT_PREFIX,
            "max_state_subscribers": bus::MAX_STATE_SUBSCRIBERS,
            "max_nodes": bus::MAX_NODES,
            "subscriber_queue_bytes": bus::SUBSCRIBER_QUEUE_BYTES,
            "state_queue_len": queue,
            "scene_json_format": sim_node::node::scene_json::FORMAT,
        },
        "report_valid": {
            "v1": report_valid::V1,
            "v2": report_valid::V2,
            "v1_minus_v2_mean": report_valid::V1_MINUS_V2_MEAN,
            "v1_minus_v2_stderr": report_valid::V1_MINUS_V2_STDERR,
            "v1_mean": report_valid::V1_MEAN,
            "v1_stderr": report_valid::V1_STDERR,
            "v2_mean": report_valid::V2_MEAN,
            "v2_stderr": report_valid::V2_STDERR,
            "energy_mean": report_valid::ENERGY_MEAN,
            "energy_stderr": report_valid::ENERGY_STDERR,
            "energy": report_valid::ENERGY,
        },
        "control": {
            "reason_len": REASON_LEN,
            "commands": ControlCommand::ALL
                .iter()
                .map(|c| (c.name().to_string(), json!(*c as u32)))
                .collect::<serde_json::Map<_, _>>(),
            "reply_status": {
                "accepted": ReplyStatus::Accepted as u32,
                "refused": ReplyStatus::Refused as u32,
                "unknown_command": ReplyStatus::UnknownCommand as u32,
            },
            "run_state": {
                "running": RunState::Running as u32,
                "paused": RunState::Paused as u32,
                "stopping": RunState::Stopping as u32,
            },
            "params": Param::ALL
                .iter()
                .map(|p| (p.symbol().to_string(), json!({
                    "command": p.command() as u32,
                    "unit": p.unit(),
                    "allowed": p.range().2,
                })))
                .collect::<serde_json::Map<_, _>>(),
        },
    })
}

/// Runs `python3 -m granular_bus.layout check -` on `layout`; (success, stdout).
fn python_check(layout: &Value) -> (bool, String) {
    let mut child = python("unused_")
        .args(["-m", "granular_bus.layout", "check", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn python");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(layout.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), text)
}

/// Every service of the bus, opened (or created) the Rust way.
fn open_every_service(
    bus: &Bus,
    particle_count: usize,
) -> Result<Vec<Box<dyn std::any::Any>>, String> {
    let e = |e: bus::BusError| e.to_string();
    Ok(vec![
        Box::new(bus.scene().map_err(e)?),
        Box::new(bus.scene_json().map_err(e)?),
        Box::new(bus.states(particle_count).map_err(e)?),
        Box::new(bus.rotation(particle_count).map_err(e)?),
        Box::new(bus.results().map_err(e)?),
        Box::new(bus.run_end().map_err(e)?),
        Box::new(bus.wake().map_err(e)?),
        Box::new(bus.control().map_err(e)?),
    ])
}

/// The ctypes definitions, the service names and limits and the control codes of the Python
/// package equal the Rust ones; and every service opens across the two languages in both
/// directions (iceoryx2 compares type names, sizes, alignments and settings at open).
#[test]
fn python_types_and_settings_match_rust() {
    require_python();
    let layout = rust_layout();
    let (ok, text) = python_check(&layout);
    assert!(ok, "the Python wire types differ from msgs:\n{text}");
    assert!(text.contains("7 wire types"), "{text}");

    // The check can fail: a field moved in Rust is reported.
    let mut moved = layout.clone();
    moved["types"]["StepHeader"]["fields"][11]["offset"] = json!(96);
    moved["types"]["StepHeader"]["size"] = json!(104);
    let (ok, text) = python_check(&moved);
    assert!(!ok && text.contains("types.StepHeader.size"), "{text}");

    let h = Harness::new("pylayout", DEADLINE);
    // Rust creates, Python opens.
    {
        let rust = Bus::new("layout-rust", &h.prefix).expect("node");
        let _services = open_every_service(&rust, 200).expect("Rust creates the services");
        let out = python(&h.prefix)
            .args(["-m", "granular_bus.layout", "open", &h.prefix, "200"])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && text.contains("opened 8 services"),
            "{text}"
        );
    }
    // A states service made for another particle count has a shorter queue than Python asks
    // for with N = 200: refused, so the limits really are compared.
    {
        let prefix = format!("{}big_", h.prefix);
        let rust = Bus::new("layout-rust", &prefix).expect("node");
        let _states = rust.states(100_000).expect("states");
        let out = python(&prefix)
            .args(["-m", "granular_bus.layout", "open", &prefix, "200"])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            !out.status.success() && text.contains("granular/states"),
            "Python opened the states with other limits: {text}"
        );
    }
    // Python creates, Rust opens.
    let prefix = format!("{}py_", h.prefix);
    let mut child = python(&prefix)
        .args([
            "-m",
            "granular_bus.layout",
            "open",
            &prefix,
            "200",
            "--hold",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut seen = String::new();
    for line in lines.by_ref() {
        let line = line.unwrap();
        seen += &line;
        if line == "ready" {
            break;
        }
    }
    assert!(
        seen.contains("opened 8 services"),
        "Python could not create the services: {seen}"
    );
    {
        let rust = Bus::new("layout-rust", &prefix).expect("node");
        let opened = open_every_service(&rust, 200);
        assert!(
            opened.is_ok(),
            "Rust cannot open what Python created: {:?}",
            opened.err()
        );
    }
    drop(child.stdin.take());
    assert!(child.wait().unwrap().success());
    // Cleaning a prefix takes only its own files: the two longer prefixes are cleaned apart.
    for sub in ["big_", "py_"] {
        bus::remove_prefix_files(&format!("{}{sub}", h.prefix)).expect("clean a sub-prefix");
    }
    h.finish();
}

/// `python/examples/live_v1_v2.py` and analysis-node on the same lossless run, steered
/// through a drive change: the same epochs with the same drives and cycles, and v1, v2,
/// v1 - v2 equal to the printed digits (and to 1e-9 relative).
///
/// measure_cycles is set far beyond the run, so the run's end, not the cap, ends each
/// measurement: every cycle after the relaxation that the run closed is averaged.
#[test]
fn python_live_example_agrees_with_analysis_node() {
    require_python();
    let mut h = Harness::new("pyv1v2", DEADLINE);
    let mut analysis = h.command("analysis-node");
    analysis
        .args(["--once", "--no-figures", "--out"])
        .arg(h.dir.join("a"));
    h.spawn("analysis", analysis);
    let mut example = python(&h.prefix);
    example
        .arg("python/examples/live_v1_v2.py")
        .arg("--json")
        .arg(h.dir.join("py.json"));
    h.spawn("python", example);
    let report = h.dir.join("report.json");
    let mut sim = h.command("sim-node");
    sim.arg(scene("fig1b.toml"))
        .args(["--forever", "--lossless", "--wait-for-subscribers", "2"])
        .args(["--set", "run.relax_cycles=3"])
        .args(["--set", "run.measure_cycles=100000"])
        .arg("--report")
        .arg(&report);
    h.spawn("sim", sim);
    // 2000 steps per cycle at 50 Hz: epoch 0 relaxes 3 cycles and measures at least 2.
    h.wait_for_step_or_end(10_000, PATIENCE);
    let out = h.cli(&["param", "set", "f", "55"]);
    let said = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let effective: u64 = said
        .split("effective at step ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no effective step in `{said}`"));
    // About 1818 steps per cycle at 55 Hz: epoch 1 relaxes 3 cycles and measures about 5.
    h.wait_for_step_or_end(effective + 15_000, PATIENCE);
    let out = h.cli(&["stop"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert!(
        h.wait("analysis", PATIENCE).success(),
        "{}",
        h.log("analysis")
    );
    assert!(h.wait("python", PATIENCE).success(), "{}", h.log("python"));

    let sent = read_json(&report)["samples_sent"].as_u64().unwrap();
    let rust = read_json(&h.dir.join("a/summary.json"));
    let py = read_json(&h.dir.join("py.json"));
    assert_eq!(py["samples_received"], sent, "{py}");
    assert_eq!(py["samples_lost"], 0, "{py}");
    assert_eq!(rust["samples_lost"], 0, "{rust}");
    let epochs = |v: &Value| v["epochs"].as_array().cloned().unwrap_or_default();
    let (rust_epochs, py_epochs) = (epochs(&rust), epochs(&py));
    assert_eq!(py_epochs.len(), 2, "{py}");
    assert_eq!(rust_epochs.len(), py_epochs.len(), "{rust}\n{py}");
    let stdout = std::fs::read_to_string(h.dir.join("python.out")).unwrap();
    for (r, p) in rust_epochs.iter().zip(&py_epochs) {
        assert_eq!(r["frequency_hz"], p["frequency_hz"], "{r}\n{p}");
        assert!(p["cycles_measured"].as_u64().unwrap() >= 2, "{p}");
        assert_eq!(r["cycles_measured"], p["cycles_measured"], "{r}\n{p}");
        for key in ["v1_mm_s", "v2_mm_s", "v1_minus_v2_mm_s"] {
            let (Some(a), Some(b)) = (r[key].as_f64(), p[key].as_f64()) else {
                panic!("{key}: analysis-node {:?}, Python {:?}", r[key], p[key]);
            };
            assert_eq!(format!("{a:.3}"), format!("{b:.3}"), "{key}");
            assert!(
                (a - b).abs() <= 1e-9 * a.abs().max(1.0),
                "{key}: analysis-node {a}, Python {b}"
            );
            assert!(stdout.contains(&format!(" = {a:.3} mm/s")), "{stdout}");
        }
    }
    assert_eq!(py_epochs[1]["frequency_hz"], 55.0);
    h.finish();
}

/// Replaces the digits after every "step " so that two answers at different steps compare.
fn mask_steps(text: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let Some(i) = rest.find("step ") {
        out += &rest[..i + 5];
        rest = rest[i + 5..].trim_start_matches(|c: char| c.is_ascii_digit());
        out += "N";
    }
    out + rest
}

/// The Python control client and control-cli on one run: the same acknowledgements and
/// refusals, the drive in force as the simulation reports it, and `stop` ends the run.
#[test]
fn python_control_client_answers_as_control_cli() {
    require_python();
    let mut h = Harness::new("pyctl", DEADLINE);
    let report = h.dir.join("report.json");
    let mut sim = h.command("sim-node");
    sim.arg(scene("fig1b.toml"))
        .arg("--forever")
        .arg("--report")
        .arg(&report);
    h.spawn("sim", sim);
    h.wait_until("the simulation to answer", PATIENCE, || {
        h.sim_step().is_some()
    });

    let script = r#"
import json, granular_bus as gb
with gb.Bus() as bus:
    c = bus.control()
    out = {}
    r = c.set_frequency(55); out["set_f"] = [r.message, r.accepted, r.raw.frequency, r.raw.drive_revision]
    r = c.set_amplitude(0.6); out["set_a0"] = [r.message, r.accepted]
    r = c.set_modulation(0.25); out["set_b"] = [r.message, r.accepted]
    try:
        c.set_frequency(0); out["range"] = "sent"
    except gb.OutOfRange as e:
        out["range"] = str(e)
    raw = c.request(gb.Command.SET_FREQUENCY, -5.0)
    out["refused"] = [raw.status, raw.reason_text()]
    out["pause"] = c.pause().message
    out["resume"] = c.resume().message
    print(json.dumps(out))
"#;
    let out = h.output({
        let mut p = python(&h.prefix);
        p.args(["-c", script]);
        p
    });
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py: Value = serde_json::from_slice(&out.stdout).expect("one JSON line");

    let cli = |args: &[&str]| {
        let o = h.cli(args);
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stdout).trim().to_string(),
            String::from_utf8_lossy(&o.stderr).trim().to_string(),
        )
    };
    let (code, said, _) = cli(&["param", "set", "f", "55"]);
    assert_eq!(code, Some(0));
    assert_eq!(
        mask_steps(py["set_f"][0].as_str().unwrap()),
        mask_steps(&said)
    );
    assert_eq!(py["set_f"][1], true);
    assert_eq!(py["set_f"][2], 55.0);
    let (_, said, _) = cli(&["param", "set", "A0", "0.6"]);
    assert_eq!(
        mask_steps(py["set_a0"][0].as_str().unwrap()),
        mask_steps(&said)
    );
    assert_eq!(py["set_a0"][1], true);
    let (_, said, _) = cli(&["param", "set", "B", "0.25"]);
    assert_eq!(
        mask_steps(py["set_b"][0].as_str().unwrap()),
        mask_steps(&said)
    );
    let (code, _, err) = cli(&["param", "set", "f", "0"]);
    assert_eq!(code, Some(4));
    let range = py["range"].as_str().unwrap();
    assert!(err.contains(range), "control-cli: {err}\nPython: {range}");
    assert_eq!(py["refused"][0], ReplyStatus::Refused as u32);
    assert!(
        py["refused"][1].as_str().unwrap().contains("out of range"),
        "{py}"
    );
    let (_, said, _) = cli(&["pause"]);
    assert_eq!(mask_steps(py["pause"].as_str().unwrap()), mask_steps(&said));
    let (_, said, _) = cli(&["resume"]);
    assert_eq!(
        mask_steps(py["resume"].as_str().unwrap()),
        mask_steps(&said)
    );

    let out = h.output({
        let mut p = python(&h.prefix);
        p.args([
            "-c",
            "import granular_bus as gb\nwith gb.Bus() as bus:\n    print(bus.control().stop())",
        ]);
        p
    });
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("stop: done at step"), "{said}");
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    assert_eq!(read_json(&report)["ended_by"], "stop-request");
    h.finish();
}

/// A Python subscriber reads each disk's ω and θ of a rotating run from
/// `granular/states/rotation`, matched to the states by sequence number: the values of a
/// step are, bit for bit, the `omegaz` and `theta` of the headless run's dump at that step.
#[test]
fn python_reads_the_rotation_of_a_rotating_run() {
    require_python();
    let mut h = Harness::new("pyrot", DEADLINE);
    let set = [
        "run.relax_cycles=0",
        "run.measure_cycles=1",
        "run.integrator=verlet",
        "friction.pair_mu=0.5",
        "friction.pair_stiffness_ratio=0.5",
        "friction.plate_mu=0.5",
        "friction.plate_stiffness_ratio=0.5",
    ];
    let script = r#"
import json, time, granular_bus as gb
with gb.Bus() as bus:
    scene = bus.scene()
    n = scene.particle_count
    rotation = bus.rotation(n)      # first: no states sample comes without its rotation
    states = bus.states(n)
    out, deadline = None, time.monotonic() + 60
    while out is None and time.monotonic() < deadline:
        for s in states.drain():
            # Its rotation was sent just before it: take the rotations up to its sequence.
            while out is None:
                r = rotation.receive()
                if r is None:
                    break
                with r:
                    if r.header.sequence != s.header.sequence:
                        continue
                    if s.header.step == 1500:
                        out = {"rotates": scene.rotates, "step": int(r.header.step),
                               "omega": [repr(float(v)) for v in r.rotations["omega"]],
                               "angle": [repr(float(v)) for v in r.rotations["angle"]]}
                    break
        time.sleep(0.0005)
    print(json.dumps(out))
"#;
    let mut py = python(&h.prefix);
    py.args(["-c", script]);
    h.spawn("python", py);
    let mut sim = h.command("sim-node");
    sim.arg(scene("fig1b.toml"))
        .args(["--lossless", "--wait-for-subscribers", "1"]);
    for s in set {
        sim.args(["--set", s]);
    }
    h.spawn("sim", sim);
    assert!(h.wait("python", PATIENCE).success(), "{}", h.log("python"));
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    let printed = std::fs::read_to_string(h.dir.join("python.out")).unwrap();
    let got: Value =
        serde_json::from_str(printed.trim()).unwrap_or_else(|e| panic!("{e}: {printed}"));
    assert_eq!(got["rotates"], true, "{got}");
    assert_eq!(got["step"], 1500, "{got}");

    let out = h.dir.join("headless");
    let out_s = out.display().to_string();
    let scene_path = scene("fig1b.toml").display().to_string();
    let mut args = vec!["run", &scene_path, "--no-figures", "--dump-every", "1500"];
    args.extend(["--out", &out_s]);
    for s in &set {
        args.extend(["--set", s]);
    }
    let ran = h.cli(&args);
    assert!(
        ran.status.success(),
        "{}",
        String::from_utf8_lossy(&ran.stderr)
    );
    let dump = std::fs::read_to_string(out.join("dump.lammpstrj")).unwrap();
    let frame = &dump[dump.find("ITEM: TIMESTEP\n1500\n").expect("frame 1500")..];
    let mut lines = frame.lines().skip_while(|l| !l.starts_with("ITEM: ATOMS"));
    let columns: Vec<&str> = lines.next().unwrap().split(' ').skip(2).collect();
    let (o, a) = (
        columns.iter().position(|c| *c == "omegaz").unwrap(),
        columns.iter().position(|c| *c == "theta").unwrap(),
    );
    let values = |key: &str| -> Vec<f64> {
        got[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap().parse().unwrap())
            .collect()
    };
    let (omega, angle) = (values("omega"), values("angle"));
    assert_eq!(omega.len(), 200);
    let mut turning = 0;
    for (i, line) in lines.take(200).enumerate() {
        let row: Vec<f64> = line.split(' ').map(|v| v.parse().unwrap()).collect();
        assert_eq!((omega[i], angle[i]), (row[o], row[a]), "disk {}", i + 1);
        turning += usize::from(row[o] != 0.0);
    }
    assert!(turning > 50, "the disks turn: {turning} of 200");
    h.finish();
}
