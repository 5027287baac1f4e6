//! Every command block of README.md runs as written, so the README cannot drift.
//!
//! A block is a ```sh fence preceded by `<!-- readme-test: NAME -->`. Each runs as one bash
//! script (`set -euo pipefail`) in a scratch folder that looks like the workspace root to it
//! (`scenes/` and `target/release/` are links to the real ones, the latter to the binaries
//! of this test's profile), with a unique iceoryx2 prefix in `GRANULAR_IOX2_PREFIX`: the
//! README's commands exactly, modulo the environment. Lines that call `cargo` are not run:
//! the binaries are already built for this test, and a nested build would compete with the
//! suite for the target directory. Every ```sh block of the README must carry a marker (or be
//! the `test-command` that `.ci/run` runs), so a new command cannot escape the check.

use std::io::Read;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tests::{bin_dir, remove_prefix_files, workspace_root, PREFIX_ENV};

const MARK: &str = "<!-- readme-test: ";
/// The block `.ci/run` runs (the whole suite): not run from inside the suite.
const SUITE_MARK: &str = "<!-- test-command";
/// Blocks too slow for the suite, run by the ignored test.
const SLOW: &str = "slow";

/// The README's marked blocks, in order: (name, script lines).
fn blocks() -> Vec<(String, Vec<String>)> {
    let text = std::fs::read_to_string(workspace_root().join("README.md")).expect("README.md");
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut unmarked = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        if lines[i].trim_start().starts_with("```sh") {
            let before = (0..i)
                .rev()
                .map(|k| lines[k].trim())
                .find(|l| !l.is_empty())
                .unwrap_or("");
            let end = (i + 1..lines.len())
                .find(|&k| lines[k].trim_start().starts_with("```"))
                .expect("every ```sh block of README.md is closed");
            let body: Vec<String> = lines[i + 1..end].iter().map(|s| s.to_string()).collect();
            if let Some(rest) = before.strip_prefix(MARK) {
                let name = rest.trim_end_matches("-->").trim().to_string();
                out.push((name, body));
            } else if !before.starts_with(SUITE_MARK) {
                unmarked.push(format!("README.md:{}: {}", i + 1, body.join(" / ")));
            }
            i = end + 1;
        } else {
            i += 1;
        }
    }
    assert!(
        unmarked.is_empty(),
        "README.md has command blocks no test runs; put `{MARK}NAME -->` before each:\n{}",
        unmarked.join("\n")
    );
    out
}

/// A scratch folder that the README's relative paths work in.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("readme-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("target")).expect("scratch folder");
    std::os::unix::fs::symlink(workspace_root().join("scenes"), dir.join("scenes"))
        .expect("link scenes/");
    std::os::unix::fs::symlink(bin_dir(), dir.join("target/release")).expect("link binaries");
    dir
}

/// Runs one block; panics with its output if it fails or outlives `patience`.
fn run_block(name: &str, body: &[String], patience: Duration) {
    let dir = scratch(name);
    let prefix = format!("grreadme{}_{name}_", std::process::id());
    let mut script = String::from("set -euo pipefail\n");
    for line in body {
        if line.trim_start().starts_with("cargo ") {
            script.push_str("# (built by the test) ");
        }
        script.push_str(line);
        script.push('\n');
    }
    let log = dir.join("log.txt");
    let file = std::fs::File::create(&log).expect("log file");
    let mut child = Command::new("bash")
        .arg("-c")
        .arg(&script)
        .current_dir(&dir)
        .env(PREFIX_ENV, &prefix)
        .env("IOX2_LOG_LEVEL", "Error")
        .stdin(Stdio::null())
        .stdout(file.try_clone().expect("log file"))
        .stderr(file)
        .process_group(0)
        .spawn()
        .expect("bash");
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait for bash") {
            break Some(status);
        }
        if started.elapsed() > patience {
            // SAFETY: kill(2) on the process group this test created for the block.
            unsafe {
                libc::kill(-(child.id() as i32), libc::SIGKILL);
            }
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    // Whatever the block left running (a background `launch` after a failed command) goes
    // with its process group.
    // SAFETY: kill(2) on the process group this test created for the block.
    unsafe {
        libc::kill(-(child.id() as i32), libc::SIGKILL);
    }
    let mut output = String::new();
    let _ = std::fs::File::open(&log).and_then(|mut f| f.read_to_string(&mut output));
    let _ = remove_prefix_files(&prefix);
    match status {
        Some(s) if s.success() => {
            let _ = std::fs::remove_dir_all(&dir);
        }
        Some(s) => panic!(
            "README block `{name}` failed ({s}) in {}:\n{script}\n--- output ---\n{output}",
            dir.display()
        ),
        None => panic!(
            "README block `{name}` did not finish within {patience:?}:\n{script}\n--- output ---\n{output}"
        ),
    }
}

fn run_all(slow: bool) {
    let blocks = blocks();
    assert!(
        blocks.iter().any(|(n, _)| n == "first-result"),
        "README.md lost its first-result block"
    );
    for (name, body) in blocks.iter().filter(|(n, _)| (n == SLOW) == slow) {
        let patience = if slow {
            Duration::from_secs(900)
        } else {
            Duration::from_secs(180)
        };
        run_block(name, body, patience);
    }
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "slow without optimisation: run with cargo test --release"
)]
fn every_readme_command_runs_as_written() {
    run_all(false);
}

#[test]
#[ignore = "the README's minute-long blocks (figure all --quick, study accuracy --quick): run with --ignored"]
fn the_slow_readme_commands_run_as_written() {
    run_all(true);
}

#[test]
fn every_readme_command_block_is_marked() {
    let names: Vec<String> = blocks().into_iter().map(|(n, _)| n).collect();
    assert!(
        names.len() >= 4,
        "README.md has too few tested blocks: {names:?}"
    );
    let mut sorted = names.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(
        sorted.len(),
        names.len(),
        "README block names repeat: {names:?}"
    );
    assert!(Path::new(&workspace_root().join("README.md")).exists());
}
