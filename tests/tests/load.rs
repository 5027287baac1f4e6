//! Load: eight subscribers at once at N = 10,000, and N = 1,000,000 published at a
//! stride. Memory must stay bounded: the peak RSS of every process (VmHWM in
//! /proc/<pid>/status) and the shared memory of the prefix (/dev/shm, allocated blocks) are
//! sampled while the run lasts, printed, and checked against bounds derived from the bus
//! settings (queue length × sample size), which a leak or a queue sized wrongly would break.
//!
//! The 10⁶ case takes minutes in a debug build and ~30 s or more in release on this machine,
//! so it is `#[ignore]`d:
//! `cargo test -p tests --release --test load -- --ignored --nocapture million`.

use std::collections::BTreeMap;
use std::time::Duration;

use msgs::bus::{state_queue_len, MAX_STATE_SUBSCRIBERS};
use tests::{proc_status_kb, read_json, scene, shm_bytes, Harness};

const PATIENCE: Duration = Duration::from_secs(300);
const PARTICLE_BYTES: u64 = std::mem::size_of::<msgs::ParticleState>() as u64;
const MIB: u64 = 1 << 20;

/// Peaks seen while polling: VmHWM per child (kB) and the prefix's shared memory (bytes).
#[derive(Debug, Default)]
struct Peaks {
    hwm_kb: BTreeMap<String, u64>,
    shm_apparent: u64,
    shm_allocated: u64,
}

impl Peaks {
    fn sample(&mut self, h: &mut Harness, names: &[String]) {
        for n in names {
            if h.running(n) {
                let pid = h.pid(n);
                if let Some(kb) = proc_status_kb(pid, "VmHWM") {
                    let e = self.hwm_kb.entry(n.clone()).or_default();
                    *e = (*e).max(kb);
                }
            }
        }
        let (apparent, allocated) = shm_bytes(&h.prefix);
        self.shm_apparent = self.shm_apparent.max(apparent);
        self.shm_allocated = self.shm_allocated.max(allocated);
    }

    fn print(&self, what: &str) {
        println!(
            "{what}: shared memory of the prefix: {:.1} MiB allocated ({:.1} MiB apparent); peak RSS (VmHWM):",
            self.shm_allocated as f64 / MIB as f64,
            self.shm_apparent as f64 / MIB as f64
        );
        for (n, kb) in &self.hwm_kb {
            println!("  {n:<12} {:>8.1} MiB", *kb as f64 / 1024.0);
        }
    }
}

/// What the states service may hold at most: every subscriber's full queue, the borrowed
/// samples and the publisher's own, each sample N particles plus its header.
fn states_bound(n: u64) -> u64 {
    let samples = MAX_STATE_SUBSCRIBERS as u64 * (state_queue_len(n as usize) as u64 + 2) + 4;
    samples * (n * PARTICLE_BYTES + 4096)
}

fn big_scene(n: u64) -> Vec<String> {
    // Ten rows deep, as Fig. 1b: the box widens with N.
    vec![
        "--set".into(),
        format!("particles.count={n}"),
        "--set".into(),
        format!("container.width_d0={}", n / 10),
    ]
}

/// Eight analysis nodes (the service's limit) follow one simulation of 10,000 particles; a
/// ninth is refused clearly. Everyone exits 0, every sample each one got is accounted for
/// (received + lost = sent over its span), and memory stays within the bounds above.
#[test]
fn eight_subscribers_at_ten_thousand_particles() {
    let n = 10_000u64;
    let mut h = Harness::new("eight", Duration::from_secs(600));
    let mut names = Vec::new();
    for i in 0..MAX_STATE_SUBSCRIBERS {
        let name = format!("analysis{i}");
        let mut a = h.command("analysis-node");
        a.args(["--once", "--no-figures", "--relax-cycles", "0", "--out"])
            .arg(h.dir.join(&name));
        h.spawn(&name, a);
        names.push(name);
    }
    let report = h.dir.join("report.json");
    let mut sim = h.command("sim-node");
    sim.arg(scene("fig1b.toml"))
        .args(big_scene(n))
        .args(["--forever", "--stride", "4", "--wait-for-subscribers"])
        .arg(MAX_STATE_SUBSCRIBERS.to_string())
        .arg("--report")
        .arg(&report);
    h.spawn("sim", sim);
    names.push("sim".into());
    let mut peaks = Peaks::default();
    h.wait_until("the simulation to pass step 400", PATIENCE, || {
        h.sim_step().is_some_and(|s| s > 400)
    });
    // A ninth subscriber: refused with the reason, the others go on.
    let mut ninth = h.command("analysis-node");
    ninth
        .args(["--once", "--no-figures", "--wait-for-sim", "60", "--out"])
        .arg(h.dir.join("ninth"));
    let ninth = h.output(ninth);
    let err = String::from_utf8_lossy(&ninth.stderr);
    assert_eq!(ninth.status.code(), Some(1), "{err}");
    assert!(
        err.contains("ExceedsMaxSupported") && err.contains("nodes already follow the prefix"),
        "{err}"
    );
    let at = h.sim_step().unwrap();
    let mut polls = 0;
    while h.sim_step().is_some_and(|s| s < at + 400) {
        peaks.sample(&mut h, &names);
        polls += 1;
        std::thread::sleep(Duration::from_millis(100));
    }
    peaks.sample(&mut h, &names);
    assert!(h.cli(&["stop"]).status.success());
    for name in &names {
        assert!(h.wait(name, PATIENCE).success(), "{}", h.log(name));
    }
    let sent = read_json(&report)["samples_sent"].as_u64().unwrap();
    for name in names.iter().filter(|n| n.starts_with("analysis")) {
        let s = read_json(&h.dir.join(name).join("summary.json"));
        let (first, last) = (
            s["first_sequence"].as_u64().unwrap(),
            s["last_sequence"].as_u64().unwrap(),
        );
        let (received, lost) = (
            s["samples_received"].as_u64().unwrap(),
            s["samples_lost"].as_u64().unwrap(),
        );
        assert_eq!(first, 0, "{name} attached before the first step: {s}");
        assert_eq!(received + lost, last - first + 1, "{name}: {s}");
        assert!(last < sent && received > 0, "{name}: {s}");
        println!("{name}: received {received}, lost {lost} of {sent}");
    }
    peaks.print(&format!("N = {n}, 8 subscribers ({polls} polls)"));
    let bound = states_bound(n) + 32 * MIB;
    // What iceoryx2 reserves (apparent size) and what the run touched (allocated).
    assert!(
        peaks.shm_allocated > 0 && peaks.shm_apparent <= bound,
        "shared memory {peaks:?}, bound {bound} B"
    );
    for (name, kb) in &peaks.hwm_kb {
        // A process maps and touches at most the segments it uses, plus its own heap.
        let limit = (bound + 256 * MIB) / 1024;
        assert!(*kb <= limit, "{name}: VmHWM {kb} kB > {limit} kB");
    }
    assert_eq!(peaks.hwm_kb.len(), names.len(), "{peaks:?}");
    h.finish();
}

/// 10⁶ particles published every 10th step to two analysis nodes: nothing crashes, every
/// node exits 0, memory within the bounds. On demand (see the module doc).
#[test]
#[ignore = "N = 10^6: run on demand in release"]
fn a_million_particles_at_a_stride() {
    let n = 1_000_000u64;
    let mut h = Harness::new("million", Duration::from_secs(1800));
    let mut names = Vec::new();
    for i in 0..2 {
        let name = format!("analysis{i}");
        let mut a = h.command("analysis-node");
        a.args(["--once", "--no-figures", "--relax-cycles", "0", "--out"])
            .arg(h.dir.join(&name));
        h.spawn(&name, a);
        names.push(name);
    }
    let report = h.dir.join("report.json");
    let mut sim = h.command("sim-node");
    sim.arg(scene("fig1b.toml"))
        .args(big_scene(n))
        .args([
            "--steps",
            "200",
            "--stride",
            "10",
            "--wait-for-subscribers",
            "2",
        ])
        .arg("--report")
        .arg(&report);
    h.spawn("sim", sim);
    names.push("sim".into());
    let mut peaks = Peaks::default();
    let started = std::time::Instant::now();
    while h.running("sim") {
        peaks.sample(&mut h, &names);
        assert!(
            started.elapsed() < Duration::from_secs(1500),
            "still running"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    for name in &names {
        assert!(h.wait(name, PATIENCE).success(), "{}", h.log(name));
    }
    let r = read_json(&report);
    assert_eq!(r["samples_sent"], 21, "{r}");
    for name in names.iter().filter(|n| n.starts_with("analysis")) {
        let s = read_json(&h.dir.join(name).join("summary.json"));
        let received = s["samples_received"].as_u64().unwrap();
        let lost = s["samples_lost"].as_u64().unwrap();
        assert!(received > 0, "{name}: {s}");
        println!("{name}: received {received}, lost {lost} of 21");
    }
    println!(
        "sim: {} steps/s over {:.1} s of stepping",
        r["steps_per_second"], r["stepping_seconds"]
    );
    peaks.print(&format!("N = {n}, stride 10, 2 subscribers"));
    let bound = states_bound(n) + 64 * MIB;
    assert!(peaks.shm_apparent <= bound, "{peaks:?}");
    for (name, kb) in &peaks.hwm_kb {
        assert!(*kb <= (bound + 1024 * MIB) / 1024, "{name}: {kb} kB");
    }
    h.finish();
}
