//! Harness for the cross-process tests: the real binaries, real shared memory.
//!
//! Every [`Harness`] owns a unique iceoryx2 prefix (so tests run in parallel without
//! crosstalk), a scratch folder, the child processes it spawned and a watchdog: a test that
//! hangs past its deadline has its children killed and the test binary aborted, so CI fails
//! instead of hanging. No test asserts a maximum run time; deadlines only bound waits.
//! Dropping the harness kills what is left and removes the prefix's files from /dev/shm and
//! /tmp/iceoryx2.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, Once};
use std::time::{Duration, Instant};

pub use msgs::bus::{remove_prefix_files, PREFIX_ENV};

/// The folder holding the workspace's binaries (`target/debug` or `target/release`), built
/// once per test binary with the same profile as the tests.
pub fn bin_dir() -> PathBuf {
    static BUILD: Once = Once::new();
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test>-<hash>
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_path_buf();
    BUILD.call_once(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.args([
            "build",
            "--bins",
            "-p",
            "sim-node",
            "-p",
            "analysis-node",
            "-p",
            "control-cli",
        ]);
        if dir.file_name().is_some_and(|n| n == "release") {
            cmd.arg("--release");
        }
        cmd.current_dir(workspace_root());
        let status = cmd.status().expect("run cargo build for the node binaries");
        assert!(status.success(), "cargo build of the node binaries failed");
    });
    dir
}

/// The workspace root (where `scenes/` lives).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

pub fn scene(name: &str) -> PathBuf {
    workspace_root().join("scenes").join(name)
}

/// Files of `prefix` still in /dev/shm or /tmp/iceoryx2.
pub fn leftovers(prefix: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let path = e.path();
            if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(path);
            } else if e.file_type().map(|t| t.is_dir()).unwrap_or(false) {
                walk(&path, prefix, out);
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new("/dev/shm"), prefix, &mut out);
    walk(Path::new("/tmp/iceoryx2"), prefix, &mut out);
    out
}

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// One test's world: prefix, scratch folder, children, watchdog.
pub struct Harness {
    pub prefix: String,
    pub dir: PathBuf,
    pids: Arc<Mutex<Vec<u32>>>,
    children: Vec<(String, Child)>,
    done: Arc<AtomicBool>,
}

impl Harness {
    /// `deadline` bounds the whole test; past it the watchdog kills the children and aborts.
    pub fn new(tag: &str, deadline: Duration) -> Harness {
        // Build (once) before the watchdog's clock starts: a cold build is not a hang.
        bin_dir();
        let n = COUNTER.fetch_add(1, Ordering::SeqCst);
        let prefix = format!("grt{}_{n}_{tag}_", std::process::id());
        let dir =
            std::env::temp_dir().join(format!("granular-tests-{}-{n}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch folder");
        let pids = Arc::new(Mutex::new(Vec::<u32>::new()));
        let done = Arc::new(AtomicBool::new(false));
        {
            let pids = pids.clone();
            let done = done.clone();
            let prefix = prefix.clone();
            let tag = tag.to_string();
            std::thread::spawn(move || {
                let started = Instant::now();
                while started.elapsed() < deadline {
                    if done.load(Ordering::SeqCst) {
                        return;
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
                eprintln!(
                    "watchdog: test `{tag}` passed its {deadline:?} deadline; killing its children"
                );
                for pid in pids.lock().map(|p| p.clone()).unwrap_or_default() {
                    // SAFETY: kill(2) on pids this test spawned.
                    unsafe {
                        libc::kill(pid as libc::pid_t, libc::SIGKILL);
                    }
                }
                std::thread::sleep(Duration::from_millis(200));
                let _ = remove_prefix_files(&prefix);
                std::process::abort();
            });
        }
        Harness {
            prefix,
            dir,
            pids,
            children: Vec::new(),
            done,
        }
    }

    /// A command for one of the binaries, with this harness' prefix in its environment.
    pub fn command(&self, binary: &str) -> Command {
        let mut cmd = Command::new(bin_dir().join(binary));
        cmd.env(PREFIX_ENV, &self.prefix)
            .env("IOX2_LOG_LEVEL", "Error")
            .current_dir(workspace_root());
        cmd
    }

    /// Spawns `cmd`, logging its stdout and stderr to `<dir>/<name>.out|.err`.
    pub fn spawn(&mut self, name: &str, mut cmd: Command) -> u32 {
        let out = std::fs::File::create(self.dir.join(format!("{name}.out"))).expect("log file");
        let err = std::fs::File::create(self.dir.join(format!("{name}.err"))).expect("log file");
        let child = cmd
            .stdout(out)
            .stderr(err)
            .stdin(Stdio::null())
            .spawn()
            .expect("spawn a node binary");
        let pid = child.id();
        self.pids.lock().unwrap().push(pid);
        self.children.push((name.to_string(), child));
        pid
    }

    /// Runs `cmd` to completion (bounded by the watchdog) and returns its output.
    pub fn output(&self, mut cmd: Command) -> Output {
        let child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .stdin(Stdio::null())
            .spawn()
            .expect("spawn");
        self.pids.lock().unwrap().push(child.id());
        child.wait_with_output().expect("wait for a command")
    }

    /// Runs `cmd` to completion within `patience`; `None` if it still ran then (it is killed
    /// and reaped), so that one hung command fails its test instead of the whole binary's
    /// watchdog. Output goes to files, so a child that writes much never blocks on a pipe.
    pub fn output_within(&self, mut cmd: Command, patience: Duration) -> Option<Output> {
        let n = COUNTER.fetch_add(1, Ordering::SeqCst);
        let out_path = self.dir.join(format!("bounded-{n}.out"));
        let err_path = self.dir.join(format!("bounded-{n}.err"));
        let mut child = cmd
            .stdout(std::fs::File::create(&out_path).expect("log file"))
            .stderr(std::fs::File::create(&err_path).expect("log file"))
            .stdin(Stdio::null())
            .spawn()
            .expect("spawn");
        self.pids.lock().unwrap().push(child.id());
        let started = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().expect("try_wait") {
                break Some(s);
            }
            if started.elapsed() > patience {
                let _ = child.kill();
                let _ = child.wait();
                break None;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        let output = status.map(|status| Output {
            status,
            stdout: std::fs::read(&out_path).unwrap_or_default(),
            stderr: std::fs::read(&err_path).unwrap_or_default(),
        });
        let _ = std::fs::remove_file(&out_path);
        let _ = std::fs::remove_file(&err_path);
        output
    }

    /// `control-cli ARGS...` to completion.
    pub fn cli(&self, args: &[&str]) -> Output {
        let mut cmd = self.command("control-cli");
        cmd.args(args);
        self.output(cmd)
    }

    fn child_mut(&mut self, name: &str) -> &mut Child {
        &mut self
            .children
            .iter_mut()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("no child `{name}`"))
            .1
    }

    /// Waits for a child to exit; panics (the test fails) if it has not within `patience`.
    pub fn wait(&mut self, name: &str, patience: Duration) -> ExitStatus {
        let started = Instant::now();
        loop {
            if let Some(s) = self.child_mut(name).try_wait().expect("try_wait") {
                return s;
            }
            if started.elapsed() > patience {
                let log = self.log(name);
                panic!("`{name}` still runs after {patience:?}; its stderr:\n{log}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Whether the child still runs.
    pub fn running(&mut self, name: &str) -> bool {
        self.child_mut(name).try_wait().expect("try_wait").is_none()
    }

    pub fn signal(&mut self, name: &str, signal: i32) {
        let pid = self.child_mut(name).id();
        // SAFETY: kill(2) on a child we have not reaped.
        unsafe {
            libc::kill(pid as libc::pid_t, signal);
        }
    }

    /// `kill -9` and reap.
    pub fn kill(&mut self, name: &str) {
        self.signal(name, libc::SIGKILL);
        let _ = self.child_mut(name).wait();
    }

    /// The child's stderr so far.
    pub fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{name}.err"))).unwrap_or_default()
    }

    /// Polls `condition` until it holds; panics with `what` after `patience`.
    pub fn wait_until(&self, what: &str, patience: Duration, mut condition: impl FnMut() -> bool) {
        let started = Instant::now();
        while !condition() {
            assert!(
                started.elapsed() < patience,
                "gave up after {patience:?} waiting for {what}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until the child "sim" has passed `step` or has ended: a fast run can end before
    /// a status query sees it (the query then finds no simulation), and a lossless run that
    /// waits in `send` does not answer one.
    pub fn wait_for_step_or_end(&mut self, step: u64, patience: Duration) {
        let started = Instant::now();
        while self.running("sim") && self.sim_step().is_none_or(|s| s <= step) {
            assert!(
                started.elapsed() < patience,
                "gave up after {patience:?} waiting for the simulation to pass step {step}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until `count` subscribers are attached to the states of an N-particle run.
    pub fn wait_for_state_subscribers(
        &self,
        particle_count: usize,
        count: usize,
        patience: Duration,
    ) {
        use msgs::bus::iceoryx2::prelude::PortFactory;
        let bus = msgs::bus::Bus::new("test-watcher", &self.prefix).expect("watcher node");
        let states = bus.states(particle_count).expect("states service");
        self.wait_until(
            &format!("{count} subscriber(s) on the states"),
            patience,
            || states.dynamic_config().number_of_subscribers() >= count,
        );
    }

    /// The simulation's step from `control-cli status --json`, if one answers.
    pub fn sim_step(&self) -> Option<u64> {
        let out = self.cli(&["status", "--json"]);
        if !out.status.success() {
            return None;
        }
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
        v["step"].as_u64()
    }

    /// Kills every child, removes the prefix's files and checks nothing is left.
    pub fn finish(mut self) {
        self.teardown();
        let left = leftovers(&self.prefix);
        assert!(left.is_empty(), "files left behind: {left:?}");
    }

    fn teardown(&mut self) {
        for (_, child) in &mut self.children {
            if child.try_wait().ok().flatten().is_none() {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
        let _ = remove_prefix_files(&self.prefix);
        self.done.store(true, Ordering::SeqCst);
    }
}

impl Drop for Harness {
    fn drop(&mut self) {
        self.teardown();
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Lines of an analysis-node `--trace` file: sequence, step, cycle, checksum, f, φ, A0, B.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceLine {
    pub sequence: u64,
    pub step: u64,
    pub cycle: u64,
    pub checksum: String,
    pub frequency: f64,
    pub phase: f64,
    pub amplitude: f64,
    pub modulation: f64,
}

pub fn read_trace(path: &Path) -> Vec<TraceLine> {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    text.lines()
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            TraceLine {
                sequence: f[0].parse().unwrap(),
                step: f[1].parse().unwrap(),
                cycle: f[2].parse().unwrap(),
                checksum: f[3].to_string(),
                frequency: f[4].parse().unwrap(),
                phase: f[5].parse().unwrap(),
                amplitude: f[6].parse().unwrap(),
                modulation: f[7].parse().unwrap(),
            }
        })
        .collect()
}

pub fn read_json(path: &Path) -> serde_json::Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parse {}: {e}", path.display()))
}

// ---- Helpers of the reliability tests -------------------------------------------

impl Harness {
    /// The pid of a child spawned with [`Harness::spawn`].
    pub fn pid(&mut self, name: &str) -> u32 {
        self.child_mut(name).id()
    }

    /// Whether a child with this name was spawned (and is still tracked).
    pub fn has_child(&self, name: &str) -> bool {
        self.children.iter().any(|(n, _)| n == name)
    }

    /// `kill -9` a child if it still runs, reap it; returns whether it was still running.
    pub fn kill_if_running(&mut self, name: &str) -> bool {
        let running = self.running(name);
        if running {
            self.kill(name);
        }
        running
    }

    /// Spawns `cmd` without logging to files (stdout/stderr discarded), tracked by the
    /// watchdog and reaped on teardown; for short-lived clients a test kills at random.
    pub fn spawn_quiet(&mut self, name: &str, mut cmd: Command) -> u32 {
        let child = cmd
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .stdin(Stdio::null())
            .spawn()
            .expect("spawn a node binary");
        let pid = child.id();
        self.pids.lock().unwrap().push(pid);
        self.children.push((name.to_string(), child));
        pid
    }

    /// The file a child's stdout goes to.
    pub fn stdout_path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.out"))
    }
}

/// A field of `/proc/<pid>/status` in kB (`VmHWM`: peak RSS, `VmRSS`: RSS now), if the
/// process exists.
pub fn proc_status_kb(pid: u32, field: &str) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = text.lines().find(|l| l.starts_with(&format!("{field}:")))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Bytes of the files of `prefix` in /dev/shm: (apparent size, allocated blocks × 512).
/// Shared memory on tmpfs is allocated when touched, so the second number is what the
/// segments really use.
pub fn shm_bytes(prefix: &str) -> (u64, u64) {
    use std::os::unix::fs::MetadataExt;
    let mut apparent = 0;
    let mut allocated = 0;
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                if let Ok(m) = e.metadata() {
                    apparent += m.len();
                    allocated += m.blocks() * 512;
                }
            }
        }
    }
    (apparent, allocated)
}

/// A small seeded generator (SplitMix64) for random kill moments: the seed is printed by
/// the test, so a failing schedule can be replayed with `GRANULAR_TEST_SEED`.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// Seed from `GRANULAR_TEST_SEED` if set, else from the clock; prints it.
    pub fn from_env(tag: &str) -> Rng {
        let seed = std::env::var("GRANULAR_TEST_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| {
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_nanos() as u64)
                    .unwrap_or(1)
            });
        eprintln!("{tag}: GRANULAR_TEST_SEED={seed}");
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e3779b97f4a7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d049bb133111eb);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.next_u64() % (hi - lo).max(1)
    }

    /// A duration uniform in [lo_ms, hi_ms) milliseconds.
    pub fn millis(&mut self, lo_ms: u64, hi_ms: u64) -> Duration {
        Duration::from_millis(self.range(lo_ms, hi_ms))
    }
}

/// Checks that a results file is complete: JSON parses; CSV has a header, every row has
/// as many fields as the header and the file ends with a newline; a PNG starts with its
/// signature and ends with its IEND chunk; an SVG ends with `</svg>`. Returns what is wrong.
pub fn check_results_file(path: &Path) -> Result<(), String> {
    let ext = path.extension().and_then(|e| e.to_str());
    let text = if ext == Some("png") {
        String::new()
    } else {
        std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?
    };
    match ext {
        Some("json") => serde_json::from_str::<serde_json::Value>(&text)
            .map(|_| ())
            .map_err(|e| format!("{}: torn JSON ({e}): {text:?}", path.display())),
        Some("csv") => {
            if !text.ends_with('\n') {
                return Err(format!("{}: no final newline (torn)", path.display()));
            }
            let mut lines = text.lines();
            let header = lines
                .next()
                .ok_or_else(|| format!("{}: empty CSV", path.display()))?;
            let columns = header.split(',').count();
            for (i, l) in lines.enumerate() {
                if l.split(',').count() != columns {
                    return Err(format!(
                        "{}: row {} has {} fields, the header {columns}",
                        path.display(),
                        i + 1,
                        l.split(',').count()
                    ));
                }
            }
            Ok(())
        }
        Some("png") => {
            let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
            let ok = bytes.starts_with(b"\x89PNG\r\n\x1a\n")
                && bytes.len() >= 12
                && &bytes[bytes.len() - 8..bytes.len() - 4] == b"IEND";
            ok.then_some(())
                .ok_or_else(|| format!("{}: torn PNG ({} bytes)", path.display(), bytes.len()))
        }
        Some("svg") => text
            .trim_end()
            .ends_with("</svg>")
            .then_some(())
            .ok_or_else(|| format!("{}: torn SVG", path.display())),
        _ => Ok(()),
    }
}

/// Every *.json, *.csv, *.png and *.svg under `dir` (recursively), checked with
/// [`check_results_file`]; returns how many files were checked. Hidden files are skipped:
/// they are `write_atomic`'s temporaries (`.name.tmp.ext`), which a kill may leave half
/// written and which nothing reads.
pub fn check_results_tree(dir: &Path) -> Result<usize, String> {
    let mut checked = 0;
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            let hidden = e.file_name().to_string_lossy().starts_with('.');
            if p.is_dir() {
                stack.push(p);
            } else if !hidden
                && matches!(
                    p.extension().and_then(|x| x.to_str()),
                    Some("json") | Some("csv") | Some("png") | Some("svg")
                )
            {
                check_results_file(&p)?;
                checked += 1;
            }
        }
    }
    Ok(checked)
}

/// A raw control client in the test process: sends any request (also ones control-cli
/// would refuse before sending) and returns the reply, or `None` after `patience`.
pub struct RawControl {
    client: msgs::bus::iceoryx2::port::client::Client<
        msgs::bus::Ipc,
        msgs::control::ControlRequest,
        (),
        msgs::control::ControlReply,
        (),
    >,
    _service: msgs::bus::ControlService,
    _bus: msgs::bus::Bus,
}

impl RawControl {
    /// Connects to the simulation on `prefix`; `None` if none serves.
    pub fn connect(name: &str, prefix: &str) -> Option<RawControl> {
        use msgs::bus::iceoryx2::prelude::PortFactory;
        let bus = msgs::bus::Bus::new(name, prefix).ok()?;
        bus.cleanup_dead_nodes();
        let service = bus.control_if_running().ok()??;
        if service.dynamic_config().number_of_servers() == 0 {
            return None;
        }
        let client = service.client_builder().create().ok()?;
        Some(RawControl {
            client,
            _service: service,
            _bus: bus,
        })
    }

    pub fn request(
        &self,
        request: msgs::control::ControlRequest,
        patience: Duration,
    ) -> Option<msgs::control::ControlReply> {
        let pending = self.client.send_copy(request).ok()?;
        let started = Instant::now();
        while started.elapsed() < patience {
            if let Ok(Some(reply)) = pending.receive() {
                return Some(*reply.payload());
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        None
    }

    /// A request with a raw command code and value.
    pub fn raw(&self, command: u32, value: f64) -> Option<msgs::control::ControlReply> {
        self.request(
            msgs::control::ControlRequest {
                command,
                reserved: 0,
                value,
            },
            Duration::from_secs(30),
        )
    }
}
