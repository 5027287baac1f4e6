//! `control-cli run` killed with SIGKILL after a checkpoint and resumed with `--resume`
//! gives, bit for bit, the summary (timings aside), tables and dump of the run that was
//! never killed: both integrators, periodic and walls, one and two threads. Real processes,
//! a real kill -9.

use std::path::Path;
use std::time::{Duration, Instant};

use tests::{scene, Harness};

/// Summary fields that measure the machine, not the run.
const TIMINGS: &[&str] = &["wall_seconds", "particle_steps_per_second"];

fn summary_without_timings(dir: &Path) -> serde_json::Value {
    let mut v = tests::read_json(&dir.join("summary.json"));
    for k in TIMINGS {
        v.as_object_mut().expect("summary is an object").remove(*k);
    }
    v
}

fn case(file: &str, integrator: &str, threads: usize, dump: bool) {
    case_with(file, integrator, threads, dump, &[]);
}

/// [`case`] with more `--set` overrides (`extra`, e.g. a frictional scene's keys).
fn case_with(file: &str, integrator: &str, threads: usize, dump: bool, extra: &[&str]) {
    let tag = format!(
        "ckpt_{}_{integrator}_{threads}{}",
        &file[..5],
        if extra.is_empty() { "" } else { "_x" }
    );
    let mut h = Harness::new(&tag, Duration::from_secs(240));
    // N = 2100 in a box 210 d0 wide: enough for two threads to share the step.
    let mut args: Vec<String> = vec!["run".into(), scene(file).display().to_string()];
    for set in [
        "particles.count=2100",
        "container.width_d0=210",
        "run.steps_per_cycle=1100",
        "run.relax_cycles=1",
        "run.measure_cycles=3",
        &format!("run.integrator={integrator}"),
    ]
    .into_iter()
    .chain(extra.iter().copied())
    {
        args.extend(["--set".into(), set.to_string()]);
    }
    args.extend([
        "--no-figures".into(),
        "--threads".into(),
        threads.to_string(),
        "--checkpoint-every-cycles".into(),
        "1".into(),
    ]);
    if dump {
        args.extend(["--dump-every".into(), "300".into()]);
    }
    let straight = h.dir.join("straight");
    let killed = h.dir.join("killed");
    let with_out = |out: &Path| {
        let mut a = args.clone();
        a.extend(["--out".into(), out.display().to_string()]);
        a
    };

    let out = h.cli(
        &with_out(&straight)
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert!(
        out.status.success(),
        "{tag}: the uninterrupted run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );

    let mut cmd = h.command("control-cli");
    cmd.args(with_out(&killed));
    h.spawn("run", cmd);
    let checkpoint = killed.join("checkpoint.bin");
    let started = Instant::now();
    while !checkpoint.exists() {
        assert!(
            h.running("run"),
            "{tag}: the run ended before its first checkpoint: {}",
            h.log("run")
        );
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "{tag}: no checkpoint after 120 s"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(
        h.running("run"),
        "{tag}: the run finished before it could be killed; give it more cycles"
    );
    h.kill("run");
    assert!(
        !killed.join("summary.json").exists(),
        "{tag}: the killed run must not have finished"
    );

    let mut resume = args.clone();
    resume.extend(["--resume".into(), killed.display().to_string()]);
    let out = h.cli(&resume.iter().map(String::as_str).collect::<Vec<_>>());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{tag}: the resumed run failed: {stderr}"
    );
    assert!(
        stderr.contains("resumed at step"),
        "{tag}: the run did not say where it resumed: {stderr}"
    );

    assert_eq!(
        summary_without_timings(&killed),
        summary_without_timings(&straight),
        "{tag}: summary.json differs"
    );
    let mut files = vec!["blocks.csv", "field.csv", "displacements.csv"];
    if dump {
        files.push("dump.lammpstrj");
    }
    for f in files {
        let (a, b) = (
            std::fs::read(straight.join(f)).unwrap_or_else(|e| panic!("{tag}: {f}: {e}")),
            std::fs::read(killed.join(f)).unwrap_or_else(|e| panic!("{tag}: resumed {f}: {e}")),
        );
        assert!(a == b, "{tag}: {f} differs after the resume");
    }
    h.finish();
}

#[test]
fn resume_after_kill_periodic_verlet_one_thread() {
    case("fig1b.toml", "verlet", 1, true);
}

/// Disks that rotate, with Coulomb friction between them and at the plate (docs/model.md §9):
/// the frictional path's state (ω, θ, springs) and the summary's rotation sums resume too.
const FRICTION: [&str; 7] = [
    // One thread (the frictional path's), so a smaller bed.
    "particles.count=400",
    "container.width_d0=40",
    "friction.pair_mu=0.5",
    "friction.pair_stiffness_ratio=0.2857",
    "friction.plate_mu=0.3",
    "friction.plate_stiffness_ratio=0.2857",
    "run.steps_per_cycle=3000",
];

#[test]
fn resume_after_kill_rotating_verlet() {
    case_with("fig1b.toml", "verlet", 1, true, &FRICTION);
}

#[test]
fn resume_after_kill_rotating_gear() {
    case_with("fig1b.toml", "gear5", 1, false, &FRICTION);
}

#[test]
fn resume_after_kill_periodic_gear_one_thread() {
    case("fig1b.toml", "gear5", 1, false);
}

#[test]
fn resume_after_kill_walls_verlet_one_thread() {
    case("fig3d.toml", "verlet", 1, false);
}

#[test]
fn resume_after_kill_walls_gear_one_thread() {
    case("fig3d.toml", "gear5", 1, true);
}

#[test]
fn resume_after_kill_periodic_verlet_two_threads() {
    case("fig1b.toml", "verlet", 2, false);
}

#[test]
fn resume_after_kill_periodic_gear_two_threads() {
    case("fig1b.toml", "gear5", 2, true);
}

#[test]
fn resume_after_kill_walls_verlet_two_threads() {
    case("fig3d.toml", "verlet", 2, true);
}

#[test]
fn resume_after_kill_walls_gear_two_threads() {
    case("fig3d.toml", "gear5", 2, false);
}

/// A checkpoint of another scene (an override changed) is refused, naming the key, before
/// anything is written.
#[test]
fn a_checkpoint_of_another_scene_is_refused() {
    let h = Harness::new("ckpt_refuse", Duration::from_secs(120));
    let out_dir = h.dir.join("r");
    let out_s = out_dir.display().to_string();
    let s = scene("fig1b.toml").display().to_string();
    let base = [
        "run",
        &s,
        "--set",
        "run.relax_cycles=1",
        "--set",
        "run.measure_cycles=2",
        "--no-figures",
        "--checkpoint-every-cycles",
        "1",
    ];
    let mut first = base.to_vec();
    first.extend(["--out", &out_s]);
    assert!(h.cli(&first).status.success());
    let summary = std::fs::read(out_dir.join("summary.json")).unwrap();
    let mut other = base.to_vec();
    other.extend(["--set", "plate.frequency_hz=40", "--resume", &out_s]);
    let out = h.cli(&other);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("plate.frequency_hz is 50.0 in the checkpoint, 40.0 now"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(out_dir.join("summary.json")).unwrap(),
        summary
    );
    h.finish();
}

/// sim-node killed with SIGKILL after a checkpoint and resumed with `--resume` ends at the
/// same step, with the same sample count and the same state bits as a sim-node never killed;
/// the resumed node takes over the bus resources the killed one left.
#[test]
fn sim_node_resumes_after_kill() {
    let mut h = Harness::new("ckpt_sim", Duration::from_secs(240));
    let s = scene("fig1b.toml").display().to_string();
    let base: Vec<String> = [
        s.as_str(),
        "--set",
        "particles.count=2100",
        "--set",
        "container.width_d0=210",
        "--set",
        "run.steps_per_cycle=1100",
        "--cycles",
        "4",
        "--checkpoint-every-cycles",
        "1",
        "--quiet",
    ]
    .iter()
    .map(|a| a.to_string())
    .collect();
    let scratch = h.dir.clone();
    let report = |name: &str| tests::read_json(&scratch.join(name));
    let dir = |name: &str| scratch.join(name).display().to_string();

    let mut cmd = h.command("sim-node");
    cmd.args(&base).args([
        "--checkpoint-dir",
        &dir("straight"),
        "--report",
        &dir("straight.json"),
    ]);
    h.spawn("straight", cmd);
    assert!(
        h.wait("straight", Duration::from_secs(200)).success(),
        "{}",
        h.log("straight")
    );

    let mut cmd = h.command("sim-node");
    cmd.args(&base).args(["--checkpoint-dir", &dir("killed")]);
    h.spawn("killed", cmd);
    let killed_dir = scratch.join("killed");
    let started = Instant::now();
    while msgs::checkpoint::cycles_in(&killed_dir, "sim-node").is_empty() {
        assert!(
            h.running("killed"),
            "ended before its first checkpoint: {}",
            h.log("killed")
        );
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no checkpoint after 120 s"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(
        h.running("killed"),
        "sim-node finished before it could be killed"
    );
    h.kill("killed");

    let mut cmd = h.command("sim-node");
    cmd.args(&base)
        .args(["--resume", &dir("killed"), "--report", &dir("resumed.json")]);
    h.spawn("resumed", cmd);
    assert!(
        h.wait("resumed", Duration::from_secs(200)).success(),
        "{}",
        h.log("resumed")
    );

    let (a, b) = (report("straight.json"), report("resumed.json"));
    for key in [
        "steps",
        "samples_sent",
        "state_checksum",
        "ended_by",
        "scene_id",
    ] {
        assert_eq!(a[key], b[key], "{key}: never killed {a}, resumed {b}");
    }
    assert_eq!(b["ended_by"], "cycles");
    assert!(
        b["steps_per_second"].as_f64().unwrap() > 0.0,
        "the resumed node must have stepped"
    );
    h.finish();
}

/// Kills the whole process group of a launch (launch, sim-node, analysis-node) on drop, so
/// that a failing test leaves no `--forever` simulation behind.
struct Group(i32);

impl Group {
    fn kill(&self) {
        // SAFETY: kill(2) on the process group of a launch this test started.
        unsafe {
            libc::kill(-self.0, libc::SIGKILL);
        }
    }
}

impl Drop for Group {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The pids launch says it started ("sim-node pid X, analysis-node pid Y").
fn launched_pids(log: &str) -> Vec<u32> {
    let mut pids = Vec::new();
    for what in ["sim-node pid ", "analysis-node pid "] {
        if let Some(rest) = log.split(what).nth(1) {
            let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
            pids.extend(digits.parse::<u32>());
        }
    }
    pids
}

/// Whether a process is gone (or a zombie).
fn gone(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        Ok(stat) => stat
            .rsplit(')')
            .next()
            .is_some_and(|rest| rest.trim_start().starts_with('Z')),
    }
}

/// The newest cycle that both the simulation and the analysis saved.
fn common_cycle(dir: &Path) -> Option<u64> {
    let sim = msgs::checkpoint::cycles_in(dir, "sim-node");
    let analysis = msgs::checkpoint::cycles_in(dir, "analysis-node");
    analysis.into_iter().rev().find(|c| sim.contains(c))
}

/// A `launch --forever` with checkpoints killed with SIGKILL (launch and both nodes) at
/// random moments, 20 times, and resumed each time; the last resume runs to a fixed cycle.
/// Nothing is lost but the cycles after each last checkpoint: the common checkpoint cycle
/// only grows, and the final results (every sample counted once, epoch 0's running means,
/// tables) equal those of a launch that ran to the same cycle without a kill.
#[test]
fn launch_forever_killed_twenty_times_loses_nothing() {
    const KILLS: usize = 20;
    let mut h = Harness::new("ckpt_launch", Duration::from_secs(400));
    let seed: u64 = std::env::var("GRANULAR_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(25);
    eprintln!("kill moments from GRANULAR_TEST_SEED={seed}");
    let mut state = seed;
    let mut next = move || {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    let s = scene("fig1b.toml").display().to_string();
    let common: Vec<String> = [
        "launch",
        s.as_str(),
        "--set",
        "run.relax_cycles=2",
        "--set",
        "run.measure_cycles=3",
        "--no-figures",
        "--checkpoint-every-cycles",
        "1",
    ]
    .iter()
    .map(|a| a.to_string())
    .collect();
    let out = h.dir.join("killed");
    let checkpoints = out.join("checkpoints");
    let mut last = None;
    for round in 0..KILLS {
        let mut cmd = h.command("control-cli");
        cmd.args(&common).arg("--forever");
        if round == 0 {
            cmd.arg("--out").arg(&out);
        } else {
            cmd.arg("--resume").arg(&out);
        }
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        let name = format!("launch-{round}");
        let pid = h.spawn(&name, cmd);
        let group = Group(pid as i32);
        // Progress first: a checkpoint newer than the one this launch resumed from.
        let started = Instant::now();
        while common_cycle(&checkpoints) <= last {
            assert!(
                h.running(&name),
                "round {round}: launch ended: {}",
                h.log(&name)
            );
            assert!(
                started.elapsed() < Duration::from_secs(60),
                "round {round}: no new checkpoint after 60 s: {}",
                h.log(&name)
            );
            std::thread::sleep(Duration::from_millis(2));
        }
        // Then a random moment within the next few cycles.
        std::thread::sleep(Duration::from_millis(next() % 150));
        let pids = launched_pids(&h.log(&name));
        assert_eq!(pids.len(), 2, "round {round}: {}", h.log(&name));
        group.kill();
        let _ = h.wait(&name, Duration::from_secs(10));
        h.wait_until(
            "the killed nodes to be gone",
            Duration::from_secs(10),
            || pids.iter().all(|&p| gone(p)),
        );
        let now = common_cycle(&checkpoints);
        assert!(
            now > last,
            "round {round}: the checkpoints went from {last:?} back to {now:?}"
        );
        last = now;
        drop(group);
    }
    let end_cycle = last.expect("checkpoints were written") + 3;
    let end = end_cycle.to_string();

    // The last resume runs to a fixed cycle; so does the launch that is never killed.
    let mut resume = common.clone();
    resume.extend(["--cycles".into(), end.clone(), "--resume".into()]);
    resume.push(out.display().to_string());
    let r = h.cli(&resume.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(
        r.status.success(),
        "final resume: {}",
        String::from_utf8_lossy(&r.stderr)
    );
    let straight = h.dir.join("straight");
    let mut once = common.clone();
    once.extend(["--cycles".into(), end, "--out".into()]);
    once.push(straight.display().to_string());
    let r = h.cli(&once.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(
        r.status.success(),
        "uninterrupted launch: {}",
        String::from_utf8_lossy(&r.stderr)
    );

    let strip = |dir: &Path| {
        let mut v = tests::read_json(&dir.join("summary.json"));
        let o = v.as_object_mut().expect("summary is an object");
        for k in ["receiving_seconds", "prefix"] {
            o.remove(k);
        }
        v
    };
    let (a, b) = (strip(&out), strip(&straight));
    assert_eq!(a["samples_lost"], 0, "{a}");
    assert_eq!(
        a, b,
        "the killed-and-resumed launch differs from the one never killed"
    );
    assert!(
        a["epochs"][0]["cycles_measured"].as_u64().unwrap() >= end_cycle - 3,
        "{a}"
    );
    for f in ["blocks.csv", "field.csv", "displacements.csv"] {
        let p = Path::new("epoch-00").join(f);
        assert!(
            std::fs::read(out.join(&p)).unwrap() == std::fs::read(straight.join(&p)).unwrap(),
            "{f} differs"
        );
    }
    h.finish();
}

/// `initial.from_file` continues from a dump that `run --dump-every` wrote: the state read
/// from its last frame is the engine's state at that step (to the rounding of mm in text),
/// and stepping on from it follows the run that wrote it. A malformed dump is refused with
/// its line number before any step.
#[test]
fn a_run_continues_from_its_dump() {
    use sim_node::engine::{SimOptions, Simulation};
    let h = Harness::new("ckpt_from_file", Duration::from_secs(240));
    let s = scene("fig1b.toml");
    let sets: Vec<String> = [
        "run.integrator=verlet",
        "run.relax_cycles=1",
        "run.measure_cycles=1",
    ]
    .iter()
    .map(|x| x.to_string())
    .collect();
    let out = h.dir.join("a");
    let mut args = vec!["run".to_string(), s.display().to_string()];
    for x in &sets {
        args.extend(["--set".into(), x.clone()]);
    }
    args.extend(
        ["--dump-every", "1000", "--no-figures", "--out"]
            .iter()
            .map(|x| x.to_string()),
    );
    args.push(out.display().to_string());
    let r = h.cli(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let dump = out.join("dump.lammpstrj");
    let text = std::fs::read_to_string(&dump).unwrap();
    let last_step: u64 = text
        .split("ITEM: TIMESTEP\n")
        .last()
        .and_then(|f| f.lines().next())
        .and_then(|l| l.trim().parse().ok())
        .expect("a last frame");
    assert!(last_step > 0);

    let original = msgs::Scene::load(&s, &sets).unwrap();
    let options = SimOptions {
        energy_ledger: false,
        ..SimOptions::default()
    };
    let mut a = Simulation::with_options(&original, options).unwrap();
    a.run(last_step).unwrap();
    // The plate's phase is the scene's, not the file's: continue at the run's phase.
    let mut from = sets.clone();
    from.push(format!("initial.from_file={}", dump.display()));
    from.push(format!("plate.initial_phase_rad={:?}", a.plate().phase));
    let continued = msgs::Scene::load(&s, &from).unwrap();
    let mut b = Simulation::with_options(&continued, options).unwrap();
    let differ = |a: &Simulation, b: &Simulation| {
        a.states()
            .iter()
            .zip(b.states())
            .map(|(p, q)| {
                [
                    (p.x - q.x).abs(),
                    (p.y - q.y).abs(),
                    (p.vx - q.vx).abs(),
                    (p.vy - q.vy).abs(),
                    (p.diameter - q.diameter).abs(),
                ]
                .into_iter()
                .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max)
    };
    let d = differ(&a, &b);
    assert!(d < 1e-15, "the state read back differs by {d:e}");
    // A dump holds no accelerations: the first step's forces are evaluated at the exact
    // velocities rather than the integrator's predicted ones, so the runs agree closely,
    // not bit for bit (that is what checkpoints are for).
    a.run(500).unwrap();
    b.run(500).unwrap();
    let (mut dx, mut dv, mut vmax) = (0.0f64, 0.0f64, 0.0f64);
    for (p, q) in a.states().iter().zip(b.states()) {
        dx = dx.max((p.x - q.x).abs()).max((p.y - q.y).abs());
        dv = dv.max((p.vx - q.vx).abs()).max((p.vy - q.vy).abs());
        vmax = vmax.max(p.vx.hypot(p.vy));
    }
    let d0 = original.d0();
    assert!(dx < 1e-5 * d0, "500 steps on, positions differ by {dx:e} m");
    assert!(
        dv < 1e-3 * vmax,
        "500 steps on, velocities differ by {dv:e} m/s of {vmax:e}"
    );
    eprintln!(
        "500 steps on: positions within {:.2e} d0, velocities within {:.2e} of the fastest",
        dx / d0,
        dv / vmax
    );

    // A row with a value that is not a number: named by file and line.
    let lines: Vec<&str> = text.lines().collect();
    let bad_line = lines.len() - 3;
    let mut broken: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
    broken[bad_line] = broken[bad_line].replacen(' ', " x", 2);
    let bad = h.dir.join("bad.lammpstrj");
    std::fs::write(&bad, broken.join("\n") + "\n").unwrap();
    let r = h.cli(&[
        "run",
        &s.display().to_string(),
        "--set",
        &format!("initial.from_file={}", bad.display()),
        "--out",
        &h.dir.join("b").display().to_string(),
    ]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!("bad.lammpstrj:{}:", bad_line + 1)),
        "{err}"
    );
    h.finish();
}
