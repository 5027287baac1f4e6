//! What an operator does by hand (kill -9, bad values, full disks, busy prefixes, a closed
//! terminal), with the real binaries on real shared memory: each case is refused at once
//! with a reason, or ends cleanly with nothing lost and nothing of another run mixed in.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::Duration;

use tests::{leftovers, read_json, remove_prefix_files, scene, Harness, PREFIX_ENV};

const DEADLINE: Duration = Duration::from_secs(240);
const PATIENCE: Duration = Duration::from_secs(60);
/// Bounds one command that should end by itself (a hang fails the test, not the binary).
const COMMAND: Duration = Duration::from_secs(60);

fn fig1b() -> String {
    scene("fig1b.toml").display().to_string()
}

/// fig1b cut to three cycles: a headless run of it takes a fraction of a second.
const SHORT: [&str; 4] = [
    "--set",
    "run.relax_cycles=1",
    "--set",
    "run.measure_cycles=2",
];

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn bounded(h: &Harness, cmd: std::process::Command, what: &str) -> Output {
    h.output_within(cmd, COMMAND)
        .unwrap_or_else(|| panic!("`{what}` still ran after {COMMAND:?}"))
}

fn cli(h: &Harness, args: &[&str]) -> Output {
    let mut cmd = h.command("control-cli");
    cmd.args(args);
    bounded(h, cmd, &args.join(" "))
}

/// Spawns a `sim-node fig1b --forever` as child `name` on `prefix` and waits until it answers.
fn live_sim(h: &mut Harness, name: &str, prefix: &str, extra: &[&str]) {
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .arg("--forever")
        .args(extra)
        .env(PREFIX_ENV, prefix);
    h.spawn(name, sim);
    let p = prefix.to_string();
    h.wait_until(&format!("`{name}` to answer"), PATIENCE, || {
        cli_status_ok(h, &p)
    });
}

fn cli_status_ok(h: &Harness, prefix: &str) -> bool {
    let mut cmd = h.command("control-cli");
    cmd.args(["status", "--timeout", "1", "--prefix", prefix]);
    h.output_within(cmd, COMMAND)
        .is_some_and(|o| o.status.success())
}

/// Removes a second prefix's files when a test ends (the harness cleans only its own).
struct OtherPrefix(String);
impl Drop for OtherPrefix {
    fn drop(&mut self) {
        let _ = remove_prefix_files(&self.0);
    }
}

/// A small tmpfs mounted for one test (root only), unmounted on drop.
struct Tmpfs(PathBuf);
impl Tmpfs {
    fn mount(dir: &Path, options: &str) -> Option<Tmpfs> {
        // SAFETY: geteuid(2) has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            return None;
        }
        std::fs::create_dir_all(dir).ok()?;
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", options, "tmpfs"])
            .arg(dir)
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Tmpfs(dir.to_path_buf()))
    }
}
impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
    }
}

fn names_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|e| {
            e.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Case 1: `clean --prefix P` takes only P's files: a live run on a longer prefix that starts
/// with P keeps serving, and a live run on P itself is never touched.
#[test]
fn clean_touches_only_its_exact_prefix_and_no_live_node() {
    let mut h = Harness::new("clean", DEADLINE);
    let live = format!("{}live_", h.prefix);
    let _other = OtherPrefix(live.clone());
    live_sim(&mut h, "live", &live, &[]);
    // Leftovers on P: a simulation killed with kill -9.
    let p = h.prefix.clone();
    live_sim(&mut h, "dead", &p, &[]);
    h.kill("dead");
    let own = |h: &Harness| {
        leftovers(&h.prefix)
            .into_iter()
            .filter(|f| !f.to_string_lossy().contains(&live))
            .count()
    };
    assert!(own(&h) > 0, "kill -9 left no files to clean");

    let out = cli(&h, &["clean", "--prefix", &p]);
    assert!(out.status.success(), "clean: {}", stderr(&out));
    assert_eq!(own(&h), 0, "files of `{p}` left after clean");
    assert!(
        cli_status_ok(&h, &live),
        "clean --prefix {p} broke the live run on `{live}`"
    );
    // Plain `clean` (the prefix from the environment) is just as exact.
    let out = cli(&h, &["clean"]);
    assert!(out.status.success(), "plain clean: {}", stderr(&out));
    assert!(cli_status_ok(&h, &live), "plain clean broke the live run");
    // The live run's own prefix: refused, nothing removed.
    let out = cli(&h, &["clean", "--prefix", &live]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("alive"), "{}", stderr(&out));
    let out = cli(&h, &["stop", "--prefix", &live]);
    assert!(out.status.success(), "stop: {}", stderr(&out));
    assert!(h.wait("live", PATIENCE).success(), "{}", h.log("live"));
    drop(_other);
    h.finish();
}

/// Case 2: `launch` on a prefix where another simulation runs refuses at once and writes
/// nothing (its analysis would otherwise record the other run's results).
#[test]
fn launch_on_a_busy_prefix_refuses_and_writes_nothing() {
    let mut h = Harness::new("busy", DEADLINE);
    let p = h.prefix.clone();
    live_sim(&mut h, "sim", &p, &[]);
    let out_dir = h.dir.join("o");
    let out = cli(
        &h,
        &[
            "launch",
            &scene("fig3d.toml").display().to_string(),
            "--out",
            &out_dir.display().to_string(),
        ],
    );
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("another simulation already runs"),
        "{}",
        stderr(&out)
    );
    assert!(!out_dir.exists(), "launch wrote {:?}", names_in(&out_dir));
    // The running simulation is unharmed and still the only one.
    assert!(cli_status_ok(&h, &p));
    let nodes = msgs::bus::list_nodes(&p).unwrap();
    assert!(
        nodes
            .iter()
            .all(|n| n.name == "sim-node" || n.name.starts_with("control-cli")),
        "{nodes:?}"
    );
    h.finish();
}

/// Case 3: A run-time frequency change keeps dt, so it is held to the steps per cycle a scene
/// may have: f = 30000 (3.3 steps per cycle at fig1b's dt) and f = 1e5 are refused with
/// the bound (exit 4); f = 20000 (5 steps) is taken.
#[test]
fn a_drive_change_is_held_to_the_scenes_bound() {
    let mut h = Harness::new("drivebound", DEADLINE);
    let p = h.prefix.clone();
    live_sim(&mut h, "sim", &p, &["--paused"]);
    for f in ["30000", "1e5", "25000.5"] {
        let out = cli(&h, &["param", "set", "f", f]);
        assert_eq!(out.status.code(), Some(4), "f = {f}: {}", stderr(&out));
        let e = stderr(&out);
        assert!(
            e.contains("steps per cycle") && e.contains("25000"),
            "f = {f}: the refusal names the bound: {e}"
        );
    }
    let out = cli(&h, &["param", "get", "f"]);
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "50");
    let out = cli(&h, &["param", "set", "f", "20000"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = cli(&h, &["stop"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(h.wait("sim", PATIENCE).success(), "{}", h.log("sim"));
    h.finish();
}

/// Case 4: An --out that cannot take the results is found before the first step (a file, a
/// read-only folder, a full disk); a disk that fills while writing keeps no partial file.
#[test]
fn an_unwritable_out_is_found_before_the_first_step() {
    let h = Harness::new("outdir", DEADLINE);
    let run = |out: &Path| {
        let mut args = vec!["run", "scenes/fig1b.toml", "--out"];
        let o = out.display().to_string();
        args.push(&o);
        args.extend(SHORT);
        cli(&h, &args)
    };
    let file = h.dir.join("a-file");
    std::fs::write(&file, "not a folder").unwrap();
    let out = run(&file);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("is a file"), "{}", stderr(&out));

    let ro = Tmpfs::mount(&h.dir.join("ro"), "ro,size=1m");
    match &ro {
        Some(m) => {
            let out = run(&m.0);
            assert_eq!(out.status.code(), Some(1));
            let e = stderr(&out);
            assert!(e.contains("nothing was computed"), "{e}");
            // The run's banner (printed at its first step) never came.
            assert!(!e.contains("N = 200"), "the run started: {e}");
        }
        None => eprintln!("skipped: the read-only and full-disk cases need root (mount tmpfs)"),
    }
    drop(ro);

    if let Some(full) = Tmpfs::mount(&h.dir.join("full"), "size=64k") {
        // Fill it to the last block.
        let _ = std::fs::write(full.0.join("filler"), vec![0u8; 128 << 10]);
        let out = run(&full.0.join("o"));
        assert_eq!(out.status.code(), Some(1));
        let e = stderr(&out);
        assert!(
            e.contains("nothing was computed") && !e.contains("N = 200"),
            "{e}"
        );
        let _ = std::fs::remove_file(full.0.join("filler"));
        drop(full);
    }
    if let Some(small) = Tmpfs::mount(&h.dir.join("small"), "size=256k") {
        // Room for the check, not for the results (about 760 kB): ENOSPC while writing.
        let o = small.0.join("o");
        let out = run(&o);
        assert_eq!(out.status.code(), Some(1));
        let e = stderr(&out);
        assert!(e.contains("full"), "{e}");
        assert_eq!(
            names_in(&o),
            Vec::<String>::new(),
            "partial files left: {e}"
        );
    }
    h.finish();
}

/// Case 5: SIGHUP (the terminal closed) ends launch, sim-node and analysis-node as SIGTERM does:
/// results written, every shared-memory file removed.
#[test]
fn sighup_stops_every_node_cleanly() {
    let mut h = Harness::new("hup", DEADLINE);
    // The nodes on their own.
    let out_dir = h.dir.join("nodes");
    let mut analysis = h.command("analysis-node");
    analysis.arg("--out").arg(&out_dir).arg("--once");
    h.spawn("analysis", analysis);
    let mut sim = h.command("sim-node");
    sim.arg(fig1b())
        .args(["--forever", "--wait-for-subscribers", "1"]);
    h.spawn("sim", sim);
    h.wait_for_step_or_end(20_000, PATIENCE);
    assert!(h.running("sim"), "{}", h.log("sim"));
    // The analysis first, while the run goes on: it writes what it has.
    h.signal("analysis", libc::SIGHUP);
    let s = h.wait("analysis", PATIENCE);
    assert!(
        s.success(),
        "analysis-node on SIGHUP: {s:?}; {}",
        h.log("analysis")
    );
    assert!(
        out_dir.join("summary.json").is_file(),
        "{:?}",
        names_in(&out_dir)
    );
    h.signal("sim", libc::SIGHUP);
    let s = h.wait("sim", PATIENCE);
    assert!(s.success(), "sim-node on SIGHUP: {s:?}; {}", h.log("sim"));
    assert!(h.log("sim").contains("ended by signal"), "{}", h.log("sim"));

    // launch: stops its children and writes the results.
    let launched = h.dir.join("launched");
    let mut launch = h.command("control-cli");
    launch
        .args(["launch", &fig1b(), "--forever", "--no-figures", "--out"])
        .arg(&launched);
    h.spawn("launch", launch);
    h.wait_until("the launched simulation to answer", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 10_000)
    });
    h.signal("launch", libc::SIGHUP);
    let s = h.wait("launch", PATIENCE);
    assert_eq!(s.code(), Some(130), "launch on SIGHUP: {}", h.log("launch"));
    assert!(
        launched.join("summary.json").is_file(),
        "{:?}; {}",
        names_in(&launched),
        h.log("launch")
    );
    h.finish();
}

/// Case 6: `--force` replaces the whole earlier result: no epoch or run folder, no figure of
/// the earlier run beside the new summary (also with --no-figures).
#[test]
fn force_replaces_the_whole_result() {
    let h = Harness::new("force", DEADLINE);
    let o = h.dir.join("o");
    for d in ["epoch-01", "epoch-24", "run-1"] {
        std::fs::create_dir_all(o.join(d)).unwrap();
        std::fs::write(o.join(d).join("summary.json"), "{}").unwrap();
    }
    for f in [
        "snapshot.png",
        "snapshot.svg",
        "summary.json",
        ".field.tmp.csv",
    ] {
        std::fs::write(o.join(f), "earlier").unwrap();
    }
    std::fs::write(o.join("my-notes.txt"), "kept").unwrap();
    let od = o.display().to_string();
    let mut args = vec!["run", "scenes/fig1b.toml", "--out", &od, "--no-figures"];
    args.extend(SHORT);
    let out = cli(&h, &args);
    assert_eq!(out.status.code(), Some(1), "refused without --force");
    args.push("--force");
    let out = cli(&h, &args);
    assert!(out.status.success(), "{}", stderr(&out));
    let left = names_in(&o);
    for stale in [
        "epoch-01",
        "epoch-24",
        "run-1",
        "snapshot.png",
        "snapshot.svg",
        ".field.tmp.csv",
    ] {
        assert!(!left.contains(&stale.to_string()), "{stale} left: {left:?}");
    }
    assert!(left.contains(&"my-notes.txt".to_string()), "{left:?}");
    let summary = read_json(&o.join("summary.json"));
    assert_eq!(summary["scene_name"], "fig1b");

    // launch --force: the bus analysis' epoch and run folders of an earlier result go too.
    let o2 = h.dir.join("o2");
    for d in ["epoch-07", "run-3"] {
        std::fs::create_dir_all(o2.join(d)).unwrap();
        std::fs::write(o2.join(d).join("summary.json"), "{}").unwrap();
    }
    std::fs::write(o2.join("summary.json"), "{}").unwrap();
    let o2d = o2.display().to_string();
    let mut args = vec![
        "launch",
        "scenes/fig1b.toml",
        "--out",
        &o2d,
        "--no-figures",
        "--force",
    ];
    args.extend(SHORT);
    let out = cli(&h, &args);
    assert!(out.status.success(), "{}", stderr(&out));
    let left = names_in(&o2);
    assert!(!left.contains(&"epoch-07".to_string()), "{left:?}");
    assert!(!left.contains(&"run-3".to_string()), "{left:?}");
    assert!(left.contains(&"epoch-00".to_string()), "{left:?}");
    h.finish();
}

/// Case 7: launch notices a child that ends early at once and says why: a bad --stride never
/// starts one; a sim-node killed with kill -9 stops the analysis (which writes what it
/// has) without launch waiting for it.
#[test]
fn launch_notices_a_dead_child_and_says_why() {
    let mut h = Harness::new("deadchild", DEADLINE);
    let o = h.dir.join("o");
    let od = o.display().to_string();
    let out = cli(&h, &["launch", &fig1b(), "--stride", "0", "--out", &od]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--stride"), "{}", stderr(&out));
    assert!(!o.exists());

    let mut launch = h.command("control-cli");
    launch.args([
        "launch",
        &fig1b(),
        "--forever",
        "--no-figures",
        "--out",
        &od,
    ]);
    h.spawn("launch", launch);
    h.wait_until("the launched simulation to answer", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 5_000)
    });
    let log = h.log("launch");
    let pid: i32 = log
        .split("sim-node pid ")
        .nth(1)
        .and_then(|r| r.split(',').next())
        .and_then(|p| p.trim().parse().ok())
        .unwrap_or_else(|| panic!("no sim-node pid in {log}"));
    // SAFETY: kill(2) on the launched sim-node (a grandchild of this test).
    unsafe {
        libc::kill(pid, libc::SIGKILL);
    }
    // Well within the 30 s launch used to wait for the analysis.
    let s = h.wait("launch", Duration::from_secs(20));
    assert_eq!(s.code(), Some(1), "{}", h.log("launch"));
    let log = h.log("launch");
    assert!(
        log.contains("sim-node was killed") && log.contains("stopping analysis-node"),
        "{log}"
    );
    assert!(o.join("summary.json").is_file(), "{:?}", names_in(&o));
    h.finish();
}

/// Case 8: `results` with no simulation ends after --timeout with exit 3; `replay` with no
/// subscriber says what it waits for.
#[test]
fn results_honours_timeout_and_replay_says_it_waits() {
    let mut h = Harness::new("waits", DEADLINE);
    let out = cli(&h, &["results", "--timeout", "0.5"]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(stderr(&out).contains("--timeout"), "{}", stderr(&out));

    let p = h.prefix.clone();
    live_sim(&mut h, "sim", &p, &["--lossless"]);
    let rec = h.dir.join("r.grec");
    let rd = rec.display().to_string();
    let out = cli(&h, &["record", "-o", &rd, "--count", "5"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = cli(&h, &["stop"]);
    assert!(out.status.success());
    assert!(h.wait("sim", PATIENCE).success());
    let mut replay = h.command("control-cli");
    replay.args(["replay", &rd]);
    h.spawn("replay", replay);
    h.wait_until("replay to say it waits", PATIENCE, || {
        h.log("replay").contains("waiting for 1 states subscriber")
    });
    h.signal("replay", libc::SIGTERM);
    h.wait("replay", PATIENCE);
    h.finish();
}

/// Case 9: The recorder stops cleanly at --max-size (the file complete, with its index), keeps
/// every K-th sample with --stride, and warns and stops before a small disk is full.
#[test]
fn recorder_caps_size_and_stride_and_watches_free_space() {
    let mut h = Harness::new("reccap", DEADLINE);
    let p = h.prefix.clone();
    live_sim(&mut h, "sim", &p, &["--lossless"]);
    let info = |h: &Harness, file: &Path| -> serde_json::Value {
        let out = cli(
            h,
            &["replay", &file.display().to_string(), "--info", "--json"],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let capped = h.dir.join("capped.grec");
    let out = cli(
        &h,
        &[
            "record",
            "-o",
            &capped.display().to_string(),
            "--max-size",
            "300k",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("--max-size cap"), "{}", stderr(&out));
    let size = std::fs::metadata(&capped).unwrap().len();
    assert!(size <= 300 << 10, "{size} bytes past the 300k cap");
    let v = info(&h, &capped);
    assert_eq!(v["complete"], true, "{v}");
    assert!(v["frames"].as_u64().unwrap() > 10, "{v}");

    let strided = h.dir.join("strided.grec");
    let out = cli(
        &h,
        &[
            "record",
            "-o",
            &strided.display().to_string(),
            "--stride",
            "10",
            "--count",
            "20",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let v = info(&h, &strided);
    assert_eq!(v["frames"], 20, "{v}");
    assert_eq!(v["lost"], 0, "skipped samples are not lost: {v}");
    let (first, last) = (
        v["first_step"].as_u64().unwrap(),
        v["last_step"].as_u64().unwrap(),
    );
    assert_eq!(last - first, 19 * 10, "{v}");
    assert_eq!(first % 10, 0, "{v}");

    match Tmpfs::mount(&h.dir.join("disk"), "size=40m") {
        Some(disk) => {
            let f = disk.0.join("r.grec");
            let out = cli(&h, &["record", "-o", &f.display().to_string()]);
            assert!(out.status.success(), "{}", stderr(&out));
            let e = stderr(&out);
            assert!(
                e.contains("warning: only") && e.contains("nearly full"),
                "{e}"
            );
            let v = info(&h, &f);
            assert_eq!(v["complete"], true, "{v}");
            drop(disk);
        }
        None => eprintln!("skipped: the free-space case needs root (mount tmpfs)"),
    }
    let out = cli(&h, &["stop"]);
    assert!(out.status.success());
    assert!(h.wait("sim", PATIENCE).success());
    h.finish();
}

/// Case 10: Clients killed with kill -9 (also one killed while its node was still being created,
/// which has no details: the `pid 0 dead` rows) are gone from the next `node list`, and a
/// `launch` starts on a clean prefix, without a manual `clean`.
#[test]
fn dead_nodes_of_killed_clients_are_cleaned_by_the_next_command() {
    let mut h = Harness::new("deadrows", DEADLINE);
    let p = h.prefix.clone();
    live_sim(&mut h, "sim", &p, &[]);
    for name in ["hz1", "hz2"] {
        let mut c = h.command("control-cli");
        c.args(["topic", "hz", "states", "--every", "0.2"]);
        h.spawn(name, c);
    }
    h.wait_until("the two clients' nodes", PATIENCE, || {
        msgs::bus::list_nodes(&p)
            .is_ok_and(|n| n.iter().filter(|n| n.state == "alive").count() >= 3)
    });
    let detailless = h.pid("hz2");
    h.kill("hz1");
    h.kill("hz2");
    // What a kill during node creation leaves: a monitor without its details file.
    let mut removed_details = false;
    for dir in std::fs::read_dir("/tmp/iceoryx2/nodes").unwrap().flatten() {
        let details = dir.path().join(format!("{p}node.details"));
        if std::fs::read_to_string(&details)
            .is_ok_and(|t| t.contains(&format!("process = {detailless}\n")))
        {
            std::fs::remove_file(&details).unwrap();
            removed_details = true;
        }
    }
    assert!(removed_details, "found no details file of pid {detailless}");
    let dead = |p: &str| {
        msgs::bus::list_nodes(p)
            .unwrap()
            .into_iter()
            .filter(|n| n.state == "dead")
            .count()
    };
    assert!(
        dead(&p) >= 1,
        "the killed clients left no dead node to clean"
    );
    let out = cli(&h, &["node", "list", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let list: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = list.as_array().unwrap();
    assert!(rows.iter().all(|n| n["state"] == "alive"), "{list}");
    assert_eq!(dead(&p), 0);
    assert!(cli_status_ok(&h, &p));
    let out = cli(&h, &["stop"]);
    assert!(out.status.success());
    assert!(h.wait("sim", PATIENCE).success());
    h.finish();
}

/// Case 11: A TOML syntax error names file:line:col and shows the offending line, in every
/// command that reads a scene.
#[test]
fn toml_syntax_errors_name_line_and_column() {
    let h = Harness::new("tomlpos", DEADLINE);
    let bad = h.dir.join("bad.toml");
    let text = std::fs::read_to_string(scene("fig1b.toml"))
        .unwrap()
        .replace("amplitude_d0 = 0.5", "amplitude_d0 = = 0.5");
    std::fs::write(&bad, &text).unwrap();
    let line = text.lines().position(|l| l.contains("= = 0.5")).unwrap() + 1;
    let where_ = format!("bad.toml:{line}:");
    let b = bad.display().to_string();
    let od = h.dir.join("o").display().to_string();
    for args in [
        vec!["control-cli", "run", &b, "--out", &od],
        vec!["control-cli", "launch", &b, "--out", &od],
        vec!["sim-node", &b],
    ] {
        let mut cmd = h.command(args[0]);
        cmd.args(&args[1..]);
        let out = bounded(&h, cmd, &args.join(" "));
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        let e = stderr(&out);
        assert!(e.contains(&where_), "{args:?}: no {where_} in {e}");
        assert!(e.contains("amplitude_d0 = = 0.5"), "{args:?}: {e}");
    }
    h.finish();
}
