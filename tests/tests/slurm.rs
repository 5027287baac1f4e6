//! `control-cli sweep` killed mid-point resumes every point from its checkpoint, bit for bit,
//! and refuses a checkpoint or a finished point of another scene; told by SIGUSR1 that its
//! time is up, it checkpoints its running points at once and stops, and continues them, bit
//! for bit. The script of `sweep plan --emit slurm` on a real one-node Slurm cluster (munged,
//! slurmctld and slurmd started here, in the foreground, on free ports, with their state in
//! the test's folder) gives, collected, the bits of a local sweep of the same plan: with one
//! task requeued by `scontrol requeue` and one told its time limit is near (USR1 to the
//! batch shell, as `--signal` does), which checkpoints and requeues itself, both after their
//! first checkpoint; and one task submitted again alone (`sbatch --array=1`) runs exactly its
//! own shard.

use std::io::Read as _;
use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use tests::{scene, Harness};

/// Columns and summary fields that measure the machine, not the run.
const TIMINGS: &[&str] = &[
    "wall_seconds",
    "particle_steps_per_second",
    "wall_seconds_total",
];

/// The point files that must be equal bit for bit (summary.json apart: timings).
const POINT_TABLES: &[&str] = &["blocks.csv", "field.csv", "displacements.csv"];

/// A CSV without its timing columns.
fn csv_without_timings(path: &Path) -> String {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let keep: Vec<bool> = header.iter().map(|h| !TIMINGS.contains(h)).collect();
    let pick = |line: &str| -> String {
        // No quoted commas in these tables' kept columns before `message` (the last one).
        let cells: Vec<&str> = line.splitn(header.len(), ',').collect();
        cells
            .iter()
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(c, _)| *c)
            .collect::<Vec<_>>()
            .join(",")
    };
    let mut out = pick(&header.join(","));
    for l in lines {
        out.push('\n');
        out.push_str(&pick(l));
    }
    out
}

fn summary_without_timings(path: &Path) -> serde_json::Value {
    let mut v = tests::read_json(path);
    for k in TIMINGS {
        v.as_object_mut().expect("summary is an object").remove(*k);
    }
    v
}

/// The point folders of a sweep folder, by name.
fn point_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("read {}: {e}", dir.display()))
        .flatten()
        .filter(|e| e.path().join("point.json").exists())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// Two collected sweep folders hold the same results, bit for bit (timings aside).
fn assert_same_sweep(expected: &Path, got: &Path, what: &str) {
    let names = point_names(expected);
    assert!(
        !names.is_empty(),
        "{what}: the reference sweep has no points"
    );
    assert_eq!(point_names(got), names, "{what}: other points");
    for table in ["points.csv", "averaged.csv"] {
        let (a, b) = (
            csv_without_timings(&expected.join(table)),
            csv_without_timings(&got.join(table)),
        );
        if table == "points.csv" {
            assert_eq!(a.lines().count(), names.len() + 1, "{what}: {table}:\n{a}");
        }
        assert!(a == b, "{what}: {table} differs:\n{a}\n---\n{b}");
    }
    for name in &names {
        let (e, g) = (expected.join(name), got.join(name));
        assert_eq!(
            summary_without_timings(&e.join("summary.json")),
            summary_without_timings(&g.join("summary.json")),
            "{what}: {name}/summary.json differs"
        );
        for f in POINT_TABLES {
            let a = std::fs::read(e.join(f)).unwrap_or_else(|err| panic!("{name}/{f}: {err}"));
            let b =
                std::fs::read(g.join(f)).unwrap_or_else(|err| panic!("{what}: {name}/{f}: {err}"));
            assert!(a == b, "{what}: {name}/{f} differs");
        }
        // A finished point keeps its results, not its checkpoint.
        assert!(
            !g.join("checkpoint.bin").exists(),
            "{what}: {name} kept its checkpoint after finishing"
        );
    }
}

/// The sweep of these tests: four points of Fig. 1(b)'s scene (f = 40 and 50 Hz, two seeds),
/// 2 + `measure` cycles each.
fn sweep_def(out: &Path, measure: u64) -> Vec<String> {
    let mut a: Vec<String> = vec![scene("fig1b.toml").display().to_string()];
    for x in [
        "--vary",
        "plate.frequency_hz=40,50",
        "--seeds",
        "2",
        "--set",
        "run.relax_cycles=2",
    ] {
        a.push(x.into());
    }
    a.extend(["--set".into(), format!("run.measure_cycles={measure}")]);
    a.extend(["--out".into(), out.display().to_string()]);
    a
}

/// A checkpoint at every cycle, so that one exists long before a point ends.
const EVERY_CYCLE: [&str; 2] = ["--checkpoint-every-cycles", "1"];

/// Measured cycles of the sweeps killed or signalled here: a point ends some 0.3 s after its
/// first checkpoint, and the test acts within milliseconds of seeing it.
const LOCAL_CYCLES: u64 = 30;

/// Measured cycles on the cluster, where a requeue passes through slurmctld and slurmd: a
/// point ends some 0.7 s after its first checkpoint.
const SLURM_CYCLES: u64 = 60;

fn cli_ok(h: &Harness, args: &[String], what: &str) -> Output {
    let out = h.cli(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(
        out.status.success(),
        "{what} failed ({}): {}{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn local_sweep(h: &Harness, out: &Path, measure: u64) {
    let mut args = vec!["sweep".to_string()];
    args.extend(sweep_def(out, measure));
    args.extend(EVERY_CYCLE.map(String::from));
    args.extend(["--jobs".into(), "2".into()]);
    cli_ok(h, &args, "the local sweep");
}

/// The cycle K of the first `{what} N (cycle K)` in a point's run.log.
fn cycle_after(log: &str, what: &str) -> Option<u64> {
    let rest = log.split(what).nth(1)?;
    let cycle = rest.split("(cycle ").nth(1)?;
    cycle.split(')').next()?.trim().parse().ok()
}

/// The cycle the run of a point resumed at (`resumed at step N (cycle K)`).
fn resumed_cycle(log: &str) -> Option<u64> {
    cycle_after(log, "resumed at step ")
}

/// The cycle at which SIGUSR1 stopped the run of a point, after its checkpoint.
fn stopped_cycle(log: &str) -> Option<u64> {
    cycle_after(log, "stopped on SIGUSR1 at step ")
}

fn wait_for_file(h: &Harness, path: &Path, patience: Duration) {
    h.wait_until(&format!("{}", path.display()), patience, || path.exists());
}

/// A sweep killed with SIGKILL (the sweep and its children, as a cluster's kill does) after
/// its first checkpoints resumes its points from them: the sweep says so, the run says at
/// which cycle, and the results are those of the sweep never killed. A checkpoint of another
/// scene is refused with the run's message and a hint, and nothing is lost: the point then
/// resumes with the right scene.
#[test]
fn a_killed_sweep_resumes_its_points_bit_for_bit() {
    let mut h = Harness::new("sweep_resume", Duration::from_secs(240));
    let straight = h.dir.join("straight");
    let killed = h.dir.join("killed");
    local_sweep(&h, &straight, LOCAL_CYCLES);

    let mut args = vec!["sweep".to_string()];
    args.extend(sweep_def(&killed, LOCAL_CYCLES));
    args.extend(EVERY_CYCLE.map(String::from));
    args.extend(["--jobs".into(), "2".into()]);
    let mut cmd = h.command("control-cli");
    cmd.args(&args).process_group(0);
    let pid = h.spawn("sweep", cmd);
    // The first two points run at once (--jobs 2).
    let first = killed.join("f=40_seed=1").join("checkpoint.bin");
    wait_for_file(&h, &first, Duration::from_secs(120));
    wait_for_file(
        &h,
        &killed.join("f=40_seed=2/checkpoint.bin"),
        Duration::from_secs(120),
    );
    assert!(
        !killed.join("f=40_seed=1/summary.json").exists(),
        "the point finished before it could be killed; give it more cycles"
    );
    // SAFETY: kill(2) on the process group of the sweep this test spawned.
    unsafe {
        libc::kill(-(pid as libc::pid_t), libc::SIGKILL);
    }
    h.wait("sweep", Duration::from_secs(30));
    assert!(first.exists(), "the kill took the checkpoint with it");

    // The two points with checkpoints, with another drive: the checkpoints are refused, and
    // kept.
    let mut other: Vec<String> = args
        .iter()
        .map(|a| match a.as_str() {
            "plate.frequency_hz=40,50" => "plate.frequency_hz=40".to_string(),
            _ => a.clone(),
        })
        .collect();
    other.extend(["--set".into(), "plate.modulation=0.4".into()]);
    let out = h.cli(&other.iter().map(String::as_str).collect::<Vec<_>>());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    let failed = std::fs::read_to_string(killed.join("f=40_seed=1/failed.txt"))
        .unwrap_or_else(|e| panic!("no failed.txt for the refused checkpoint ({e}): {err}"));
    assert!(
        failed.contains("plate.modulation") && failed.contains("delete that file"),
        "{failed}"
    );
    assert!(first.exists(), "a refused checkpoint must not be removed");
    assert!(!killed.join("f=40_seed=1/summary.json").exists());

    let out = cli_ok(&h, &args, "the resumed sweep");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("resumed from a checkpoint"), "{err}");
    let log = std::fs::read_to_string(killed.join("f=40_seed=1/run.log")).unwrap();
    assert!(
        log.contains("sweep: resuming from") && resumed_cycle(&log).is_some_and(|c| c >= 1),
        "{log}"
    );
    assert_same_sweep(&straight, &killed, "resumed sweep");
    assert!(!killed.join("f=40_seed=1/failed.txt").exists());
    // Finished points of another scene are not taken as this sweep's.
    let mut other = args.clone();
    other.extend(["--set".into(), "plate.modulation=0.4".into()]);
    let out = h.cli(&other.iter().map(String::as_str).collect::<Vec<_>>());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("holds the result of another scene (plate.modulation is 0.5 there, 0.4 now)"),
        "{err}"
    );
    assert_same_sweep(&straight, &killed, "refused sweep");
    h.finish();
}

/// SIGUSR1 (a batch system's warning before its time limit) to a sweep whose points write a
/// checkpoint only every five minutes: the running points write one at once and stop, the
/// sweep starts no more and says how to continue; run again, it ends with the bits of a
/// sweep never stopped.
#[test]
fn a_sweep_told_its_time_is_up_checkpoints_and_continues_bit_for_bit() {
    let mut h = Harness::new("sweep_usr1", Duration::from_secs(240));
    let straight = h.dir.join("straight");
    let stopped = h.dir.join("stopped");
    local_sweep(&h, &straight, LOCAL_CYCLES);

    let mut args = vec!["sweep".to_string()];
    args.extend(sweep_def(&stopped, LOCAL_CYCLES));
    args.extend(["--jobs".into(), "1".into()]);
    let mut cmd = h.command("control-cli");
    cmd.args(&args);
    h.spawn("sweep", cmd);
    // The first point's run has started stepping once it printed its scene line.
    let log = stopped.join("f=40_seed=1/run.log");
    h.wait_until("the first point to start", Duration::from_secs(120), || {
        std::fs::read_to_string(&log).is_ok_and(|l| l.contains("fig1b: N = 200"))
    });
    h.signal("sweep", libc::SIGUSR1);
    let status = h.wait("sweep", Duration::from_secs(120));
    let err = h.log("sweep");
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains("stopped on SIGUSR1: 1 points wrote a checkpoint and stopped (f=40_seed=1)")
            && err.contains("run the same command again"),
        "{err}"
    );
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(stopped_cycle(&text).is_some(), "{text}");
    assert!(stopped.join("f=40_seed=1/checkpoint.bin").exists());
    assert!(!stopped.join("f=40_seed=1/failed.txt").exists());
    // No other point was started.
    assert!(!stopped.join("f=40_seed=2/run.log").exists());

    cli_ok(&h, &args, "the continued sweep");
    let text = std::fs::read_to_string(&log).unwrap();
    assert_eq!(resumed_cycle(&text), stopped_cycle(&text), "{text}");
    assert_same_sweep(&straight, &stopped, "the sweep stopped by SIGUSR1");
    h.finish();
}

// ---------------------------------------------------------------------------------------
// A one-node Slurm cluster
// ---------------------------------------------------------------------------------------

/// A program of the Slurm or MUNGE packages, from PATH or the sbin folders.
fn find_program(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(["/usr/sbin", "/usr/local/sbin", "/sbin"].map(PathBuf::from))
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

/// A TCP port nobody listens on now (the kernel's pick), for a daemon to bind next.
fn free_port() -> u16 {
    std::net::TcpListener::bind("0.0.0.0:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname(2) writes at most buf.len() bytes into buf.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    assert_eq!(rc, 0, "gethostname failed");
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    let name = String::from_utf8_lossy(&buf[..end]).into_owned();
    // Slurm names a node by the short host name.
    name.split('.').next().unwrap_or(&name).to_string()
}

/// munged, slurmctld and slurmd of one test; dropping it cancels the jobs, waits for them to
/// end and stops the daemons (the harness kills and reaps them, also on a watchdog abort).
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    daemons: Vec<u32>,
}

impl Cluster {
    /// `None` (and a message) when the packages are not installed.
    fn start(h: &mut Harness) -> Option<Cluster> {
        let mut programs = vec![];
        for p in [
            "munged",
            "slurmctld",
            "slurmd",
            "sbatch",
            "squeue",
            "scontrol",
            "scancel",
            "sinfo",
        ] {
            match find_program(p) {
                Some(path) => programs.push(path),
                None => {
                    eprintln!(
                        "SKIPPED: `{p}` is not installed; the Slurm test needs Debian's \
                         slurm-wlm and munge packages (.ci/run installs them)"
                    );
                    return None;
                }
            }
        }
        // SAFETY: geteuid(2) has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            eprintln!(
                "SKIPPED: the one-node Slurm cluster runs its daemons as root (SlurmUser=root); \
                 run this test as root"
            );
            return None;
        }
        let dir = h.dir.join("cluster");
        for d in ["munge", "state", "spool", "log"] {
            std::fs::create_dir_all(dir.join(d)).expect("cluster folders");
        }
        // A fresh key: no other cluster's credentials are accepted here.
        let key = dir.join("munge/munge.key");
        let mut bytes = vec![0u8; 1024];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut f| f.read_exact(&mut bytes))
            .expect("random bytes for the munge key");
        std::fs::write(&key, &bytes).expect("munge key");
        chmod(&key, 0o600);
        let socket = dir.join("munge/munge.socket");
        let mut munged = Command::new(&programs[0]);
        munged
            .arg("--foreground")
            .arg("--force")
            .arg(format!("--key-file={}", key.display()))
            .arg(format!("--socket={}", socket.display()))
            .arg(format!(
                "--pid-file={}",
                dir.join("munge/munged.pid").display()
            ))
            .arg(format!(
                "--seed-file={}",
                dir.join("munge/munged.seed").display()
            ))
            .arg(format!(
                "--log-file={}",
                dir.join("log/munged.log").display()
            ));
        let mut cluster = Cluster {
            conf: dir.join("slurm.conf"),
            dir: dir.clone(),
            daemons: vec![],
        };
        cluster.daemons.push(h.spawn("munged", munged));
        h.wait_until("the munge socket", Duration::from_secs(20), || {
            socket.exists()
        });

        let host = hostname();
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let d = dir.display();
        let conf = format!(
            "ClusterName=granular\n\
             SlurmctldHost={host}(127.0.0.1)\n\
             SlurmctldPort={ctld}\n\
             SlurmdPort={slurmd}\n\
             SlurmUser=root\n\
             SlurmdUser=root\n\
             AuthType=auth/munge\n\
             CredType=cred/munge\n\
             AuthInfo=socket={socket}\n\
             StateSaveLocation={d}/state\n\
             SlurmdSpoolDir={d}/spool\n\
             SlurmctldPidFile={d}/slurmctld.pid\n\
             SlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/log/slurmctld.log\n\
             SlurmdLogFile={d}/log/slurmd.log\n\
             ProctrackType=proctrack/linuxproc\n\
             TaskPlugin=task/none\n\
             JobAcctGatherType=jobacct_gather/none\n\
             AccountingStorageType=accounting_storage/none\n\
             JobCompType=jobcomp/none\n\
             SelectType=select/cons_tres\n\
             SelectTypeParameters=CR_CPU\n\
             SlurmdParameters=config_overrides\n\
             MpiDefault=none\n\
             ReturnToService=2\n\
             SchedulerType=sched/builtin\n\
             KillWait=5\n\
             NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory=100 State=UNKNOWN\n\
             PartitionName=test Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
            ctld = free_port(),
            slurmd = free_port(),
            socket = socket.display(),
        );
        std::fs::write(&cluster.conf, conf).expect("slurm.conf");
        for (name, program) in [("slurmctld", &programs[1]), ("slurmd", &programs[2])] {
            let mut cmd = Command::new(program);
            cmd.arg("-D")
                .arg("-f")
                .arg(&cluster.conf)
                .env("SLURM_CONF", &cluster.conf);
            cluster.daemons.push(h.spawn(name, cmd));
        }
        let started = Instant::now();
        loop {
            let out = cluster.output(Command::new("sinfo").args(["-h", "-o", "%T"]));
            let state = String::from_utf8_lossy(&out.stdout).trim().to_string();
            if out.status.success() && state == "idle" {
                break;
            }
            for name in ["slurmctld", "slurmd", "munged"] {
                assert!(
                    h.running(name),
                    "{name} ended at start: {}\n{}",
                    h.log(name),
                    cluster.logs()
                );
            }
            assert!(
                started.elapsed() < Duration::from_secs(60),
                "the node is not idle after 60 s (sinfo: {state:?} {}):\n{}",
                String::from_utf8_lossy(&out.stderr),
                cluster.logs()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        Some(cluster)
    }

    /// The daemons' logs, for a failure message.
    fn logs(&self) -> String {
        ["slurmctld.log", "slurmd.log", "munged.log"]
            .iter()
            .map(|f| {
                let text =
                    std::fs::read_to_string(self.dir.join("log").join(f)).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(25).collect();
                format!(
                    "--- {f}\n{}",
                    tail.into_iter().rev().collect::<Vec<_>>().join("\n")
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// Runs a Slurm client against this cluster.
    fn output(&self, cmd: &mut Command) -> Output {
        cmd.env("SLURM_CONF", &self.conf)
            .stdin(Stdio::null())
            .output()
            .expect("run a Slurm client")
    }

    fn ok(&self, args: &[&str]) -> String {
        let out = self.output(Command::new(args[0]).args(&args[1..]));
        assert!(
            out.status.success(),
            "{args:?} failed: {}{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr),
            self.logs()
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// `sbatch --parsable ARGS SCRIPT` with control-cli on PATH; the job id.
    fn submit(&self, h: &Harness, script: &Path, extra: &[&str]) -> String {
        let path = std::env::var_os("PATH").unwrap_or_default();
        let path = std::env::join_paths(
            std::iter::once(tests::bin_dir()).chain(std::env::split_paths(&path)),
        )
        .expect("PATH");
        let mut cmd = Command::new("sbatch");
        cmd.arg("--parsable")
            .args(extra)
            .arg(script)
            .env("PATH", path)
            .current_dir(&h.dir);
        let out = self.output(&mut cmd);
        assert!(
            out.status.success(),
            "sbatch failed: {}\n{}",
            String::from_utf8_lossy(&out.stderr),
            self.logs()
        );
        let id = String::from_utf8_lossy(&out.stdout).trim().to_string();
        id.split(';').next().unwrap_or(&id).to_string()
    }

    /// The records of `scontrol show job JOB` (one per array task once split), as key=value.
    fn tasks(&self, job: &str) -> Vec<Vec<(String, String)>> {
        let out = self.output(Command::new("scontrol").args(["-o", "show", "job", job]));
        assert!(
            out.status.success(),
            "scontrol show job {job}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| {
                l.split_whitespace()
                    .filter_map(|kv| kv.split_once('='))
                    .map(|(k, v)| (k.to_string(), v.to_string()))
                    .collect()
            })
            .collect()
    }

    /// Waits until every task of `job` has ended and checks that all completed. `on_poll` sees
    /// the records at every poll; a task requeued (pending on its BeginTime, which Slurm puts
    /// two minutes ahead) is made eligible two seconds after the requeue.
    fn wait_done(
        &self,
        job: &str,
        tasks: usize,
        patience: Duration,
        mut on_poll: impl FnMut(&[Vec<(String, String)>]),
    ) {
        let started = Instant::now();
        let mut requeued_at = std::collections::HashMap::new();
        loop {
            let records = self.tasks(job);
            on_poll(&records);
            let field = |r: &[(String, String)], k: &str| {
                r.iter()
                    .find(|(key, _)| key == k)
                    .map(|(_, v)| v.clone())
                    .unwrap_or_default()
            };
            for r in &records {
                if field(r, "JobState") == "PENDING" && field(r, "Reason") == "BeginTime" {
                    let id = format!("{}_{}", field(r, "ArrayJobId"), field(r, "ArrayTaskId"));
                    // slurmd refuses a credential made in the second (or before) the killed
                    // run's was revoked ("Job credential revoked"), hence Slurm's delay; two
                    // seconds after the requeue is past it.
                    let since = *requeued_at.entry(id.clone()).or_insert_with(Instant::now);
                    if since.elapsed() >= Duration::from_secs(2) {
                        let _ = self.output(Command::new("scontrol").args([
                            "update",
                            &format!("jobid={id}"),
                            "StartTime=now",
                        ]));
                    }
                }
            }
            let states: Vec<String> = records.iter().map(|r| field(r, "JobState")).collect();
            let ended = |s: &str| {
                matches!(
                    s,
                    "COMPLETED"
                        | "FAILED"
                        | "CANCELLED"
                        | "TIMEOUT"
                        | "NODE_FAIL"
                        | "OUT_OF_MEMORY"
                        | "BOOT_FAIL"
                        | "DEADLINE"
                        | "PREEMPTED"
                )
            };
            if records.len() == tasks && states.iter().all(|s| ended(s)) {
                assert!(
                    states.iter().all(|s| s == "COMPLETED"),
                    "job {job}: tasks ended {states:?}:\n{}",
                    self.logs()
                );
                return;
            }
            assert!(
                started.elapsed() < patience,
                "job {job} not done after {patience:?}: {states:?}\n{}",
                self.logs()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // No job may outlive the cluster: cancel, and wait until the queue is empty (the
        // step daemons exit with their jobs).
        let _ = self.output(Command::new("scancel").args(["--user", "root"]));
        let started = Instant::now();
        while started.elapsed() < Duration::from_secs(30) {
            let out = self.output(Command::new("squeue").args(["-h", "-o", "%i"]));
            if !out.status.success() || out.stdout.iter().all(|b| b.is_ascii_whitespace()) {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        for &pid in self.daemons.iter().rev() {
            // SAFETY: kill(2) on daemons this test spawned and has not reaped (the harness
            // reaps them).
            unsafe {
                libc::kill(pid as libc::pid_t, libc::SIGTERM);
            }
        }
    }
}

fn chmod(path: &Path, mode: u32) {
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).expect("chmod");
}

fn slurm_log(dir: &Path, job: &str, task: usize) -> String {
    std::fs::read_to_string(dir.join(format!("slurm-{job}_{task}.log"))).unwrap_or_default()
}

#[test]
fn a_slurm_array_gives_the_bits_of_a_local_sweep_and_resumes_requeued_tasks() {
    let mut h = Harness::new("slurm", Duration::from_secs(300));
    let Some(cluster) = Cluster::start(&mut h) else {
        return;
    };
    let local = h.dir.join("local");
    let out = h.dir.join("array");
    local_sweep(&h, &local, SLURM_CYCLES);

    let mut plan = vec!["sweep".to_string(), "plan".into()];
    plan.extend(sweep_def(&out, SLURM_CYCLES));
    plan.extend(EVERY_CYCLE.map(String::from));
    plan.extend(["--emit", "slurm", "--shards", "2"].map(String::from));
    let text = String::from_utf8(cli_ok(&h, &plan, "sweep plan").stdout).unwrap();
    assert!(
        text.contains("#SBATCH --requeue") && text.contains("shards=2"),
        "{text}"
    );
    let script = h.dir.join("sweep.sbatch");
    std::fs::write(&script, &text).unwrap();
    std::fs::create_dir_all(&out).unwrap();

    // Shard 0 holds the points 0 and 2, shard 1 the points 1 and 3 (seed innermost).
    let job = cluster.submit(&h, &script, &[]);
    let first_of = |task: usize| {
        out.join(["f=40_seed=1", "f=40_seed=2"][task])
            .join("checkpoint.bin")
    };
    let mut requeued = [false; 2];
    cluster.wait_done(&job, 2, Duration::from_secs(180), |_| {
        // Task 0: requeued from outside; task 1: told its time limit is near (USR1 to the
        // batch shell, as `--signal` does), which requeues itself.
        if !requeued[0] && first_of(0).exists() {
            cluster.ok(&["scontrol", "requeue", &format!("{job}_0")]);
            requeued[0] = true;
        }
        if !requeued[1] && first_of(1).exists() {
            cluster.ok(&["scancel", "--batch", "--signal=USR1", &format!("{job}_1")]);
            requeued[1] = true;
        }
    });
    assert_eq!(
        requeued,
        [true, true],
        "a task ended before its first checkpoint"
    );
    let collected = cli_ok(
        &h,
        &["sweep".into(), "collect".into(), out.display().to_string()],
        "sweep collect",
    );
    assert!(
        String::from_utf8_lossy(&collected.stdout).contains("4 points (4 done)"),
        "{}",
        String::from_utf8_lossy(&collected.stdout)
    );
    for task in 0..2 {
        let point = ["f=40_seed=1", "f=40_seed=2"][task];
        let log = std::fs::read_to_string(out.join(point).join("run.log")).unwrap();
        let slurm = slurm_log(&out, &job, task);
        assert!(
            log.contains("sweep: resuming from") && resumed_cycle(&log).is_some_and(|c| c >= 1),
            "task {task}: {point} did not resume from its checkpoint:\n{log}\n{slurm}"
        );
        assert!(
            slurm.contains("attempt 2"),
            "task {task} ran once:\n{slurm}"
        );
    }
    // Task 1's point wrote its checkpoint when told, stopped, and resumed there.
    let log = std::fs::read_to_string(out.join("f=40_seed=2/run.log")).unwrap();
    assert!(
        slurm_log(&out, &job, 1)
            .contains("the time limit is near; checkpointing and requeueing task 1")
            && stopped_cycle(&log).is_some()
            && stopped_cycle(&log) == resumed_cycle(&log),
        "{}\n{log}",
        slurm_log(&out, &job, 1)
    );
    assert_same_sweep(&local, &out, "the Slurm array");

    // One task alone again: its point without a summary runs, nothing of the other shard.
    let again = out.join("f=40_seed=2");
    std::fs::remove_file(again.join("summary.json")).unwrap();
    let logs_before: Vec<String> = point_names(&out)
        .iter()
        .map(|p| std::fs::read_to_string(out.join(p).join("run.log")).unwrap())
        .collect();
    let rerun = cluster.submit(&h, &script, &["--array=1"]);
    cluster.wait_done(&rerun, 1, Duration::from_secs(120), |_| {});
    let slurm = slurm_log(&out, &rerun, 1);
    assert!(
        slurm.contains("sweep: task 1 of 2")
            && slurm.contains(
                "4 points, 2 in this shard: 1 run (0 resumed from a checkpoint), 1 already done"
            ),
        "{slurm}"
    );
    for (p, before) in point_names(&out).iter().zip(&logs_before) {
        let now = std::fs::read_to_string(out.join(p).join("run.log")).unwrap();
        assert_eq!(
            now != *before,
            p == "f=40_seed=2",
            "{p}: run again alone by `sbatch --array=1`?"
        );
    }
    cli_ok(
        &h,
        &["sweep".into(), "collect".into(), out.display().to_string()],
        "sweep collect",
    );
    assert_same_sweep(&local, &out, "the Slurm array with task 1 run again");
    drop(cluster);
    h.finish();
}
