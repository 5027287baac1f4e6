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
