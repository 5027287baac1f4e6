//! Soak: a lossless run of at least ten minutes with a drive change every few
//! seconds. Not in CI (`#[ignore]`); run it on demand, preferably in release:
//!
//! ```text
//! cargo test -p tests --release --test soak -- --ignored --nocapture
//! GRANULAR_SOAK_SECONDS=3600 cargo test -p tests --release --test soak -- --ignored --nocapture
//! ```
//!
//! Asserts: no lost sample (lossless), every sample sent was received, no NaN in the
//! published cycle reports or the status, every results file complete, the resident memory of
//! the simulation and the analysis flat (last quarter vs. second quarter of the run), and
//! both nodes exit 0. The figures go to stdout and to `target/issue6-soak.json`.

use std::time::{Duration, Instant};

use tests::{
    check_results_tree, proc_status_kb, read_json, scene, shm_bytes, workspace_root, Harness, Rng,
};

fn median(v: &mut [u64]) -> u64 {
    v.sort_unstable();
    v[v.len() / 2]
}

#[test]
#[ignore = "soak: ten minutes or more; run on demand"]
fn soak_lossless_with_drive_changes() {
    let seconds: u64 = std::env::var("GRANULAR_SOAK_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(600);
    let mut rng = Rng::from_env("soak");
    let mut h = Harness::new("soak", Duration::from_secs(seconds + 600));
    let out = h.dir.join("out");
    let mut a = h.command("analysis-node");
    a.args(["--once", "--relax-cycles", "2", "--out"]).arg(&out);
    h.spawn("analysis", a);
    let mut results = h.command("control-cli");
    results.args(["results", "--json"]);
    h.spawn("results", results);
    let mut sim = h.command("sim-node");
    sim.arg(scene("fig1b.toml"))
        .args(["--forever", "--lossless", "--wait-for-subscribers", "1"])
        .arg("--report")
        .arg(h.dir.join("report.json"));
    h.spawn("sim", sim);
    let patience = Duration::from_secs(120);
    h.wait_until("the simulation to answer", patience, || {
        h.sim_step().is_some_and(|s| s > 0)
    });
    let (sim_pid, analysis_pid) = (h.pid("sim"), h.pid("analysis"));

    let started = Instant::now();
    let mut rss: Vec<(f64, u64, u64, u64)> = Vec::new(); // (t, sim kB, analysis kB, shm bytes)
    let mut changes = 0u64;
    let mut refused = 0u64;
    let mut next_sample = Duration::ZERO;
    let mut last_step = 0u64;
    while started.elapsed() < Duration::from_secs(seconds) {
        // A drive change every 2-5 s: f, A0 or B, within the stability bound.
        let (name, value) = match rng.range(0, 3) {
            0 => ("f", ["45", "50", "55", "60"][rng.range(0, 4) as usize]),
            1 => ("A0", ["0.4", "0.5", "0.6"][rng.range(0, 3) as usize]),
            _ => ("B", ["0.3", "0.5", "0.7"][rng.range(0, 3) as usize]),
        };
        let set = h.cli(&["param", "set", name, value, "--timeout", "30"]);
        match set.status.code() {
            Some(0) => changes += 1,
            Some(4) => refused += 1,
            other => panic!(
                "param set {name} {value}: exit {other:?}: {}",
                String::from_utf8_lossy(&set.stderr)
            ),
        }
        let status = h.cli(&["status", "--json", "--timeout", "30"]);
        assert!(status.status.success(), "the simulation stopped answering");
        let v: serde_json::Value = serde_json::from_slice(&status.stdout).unwrap();
        for key in [
            "time_s",
            "phase_rad",
            "frequency_hz",
            "amplitude_m",
            "modulation",
        ] {
            assert!(v[key].as_f64().is_some_and(f64::is_finite), "{key} in {v}");
        }
        let step = v["step"].as_u64().unwrap();
        assert!(step > last_step, "the simulation advances ({step})");
        last_step = step;
        if started.elapsed() >= next_sample {
            next_sample += Duration::from_secs(10);
            let s = proc_status_kb(sim_pid, "VmRSS").expect("sim alive");
            let a = proc_status_kb(analysis_pid, "VmRSS").expect("analysis alive");
            rss.push((
                started.elapsed().as_secs_f64(),
                s,
                a,
                shm_bytes(&h.prefix).1,
            ));
        }
        std::thread::sleep(rng.millis(2000, 5000));
    }
    let hwm = (
        proc_status_kb(sim_pid, "VmHWM").unwrap(),
        proc_status_kb(analysis_pid, "VmHWM").unwrap(),
    );
    assert!(h.cli(&["stop", "--timeout", "30"]).status.success());
    assert!(h.wait("sim", patience).success(), "{}", h.log("sim"));
    assert!(
        h.wait("analysis", patience).success(),
        "{}",
        h.log("analysis")
    );
    h.signal("results", libc::SIGTERM);
    assert!(
        h.wait("results", patience).success(),
        "{}",
        h.log("results")
    );

    let summary = read_json(&out.join("summary.json"));
    let report = read_json(&h.dir.join("report.json"));
    let sent = report["samples_sent"].as_u64().unwrap();
    let received = summary["samples_received"].as_u64().unwrap();
    let lost = summary["samples_lost"].as_u64().unwrap();
    let epochs = summary["epochs"].as_array().unwrap().len();
    let files = check_results_tree(&out).unwrap_or_else(|e| panic!("{e}"));
    let reports = std::fs::read_to_string(h.stdout_path("results")).unwrap();
    let mut report_count = 0;
    let mut nan_reports = 0;
    for line in reports.lines() {
        let r: serde_json::Value = serde_json::from_str(line).unwrap();
        report_count += 1;
        // `control-cli results` prints NaN as null.
        if ["v1_mm_s", "v2_mm_s", "kinetic_energy"]
            .iter()
            .any(|k| !r[k].is_number())
        {
            nan_reports += 1;
        }
    }

    // RSS flat: the last quarter's median against the second quarter's (the first quarter
    // is warm-up: queues, allocator pools, the first figures).
    let q = rss.len() / 4;
    let quarter = |from: usize, to: usize, pick: fn(&(f64, u64, u64, u64)) -> u64| {
        let mut v: Vec<u64> = rss[from..to].iter().map(pick).collect();
        median(&mut v)
    };
    let (sim_early, sim_late) = (
        quarter(q, 2 * q, |r| r.1),
        quarter(rss.len() - q, rss.len(), |r| r.1),
    );
    let (an_early, an_late) = (
        quarter(q, 2 * q, |r| r.2),
        quarter(rss.len() - q, rss.len(), |r| r.2),
    );
    let figures = serde_json::json!({
        "seconds": started.elapsed().as_secs_f64(),
        "drive_changes_accepted": changes,
        "drive_changes_refused": refused,
        "steps": report["steps"], "samples_sent": sent, "samples_received": received,
        "samples_lost": lost, "epochs": epochs, "results_files_checked": files,
        "cycle_reports": report_count, "cycle_reports_with_nan": nan_reports,
        "sim_rss_kb_second_quarter": sim_early, "sim_rss_kb_last_quarter": sim_late,
        "analysis_rss_kb_second_quarter": an_early, "analysis_rss_kb_last_quarter": an_late,
        "sim_vmhwm_kb": hwm.0, "analysis_vmhwm_kb": hwm.1,
        "shm_allocated_bytes_max": rss.iter().map(|r| r.3).max(),
        "rss_samples": rss.iter().map(|r| [r.0, r.1 as f64, r.2 as f64, r.3 as f64]).collect::<Vec<_>>(),
    });
    println!("{}", serde_json::to_string_pretty(&figures).unwrap());
    let _ = std::fs::write(
        workspace_root().join("target/issue6-soak.json"),
        serde_json::to_string_pretty(&figures).unwrap(),
    );

    assert_eq!(lost, 0, "lossless: {summary}");
    assert_eq!(summary["first_sequence"], 0);
    assert_eq!(received, sent, "every sample sent was received");
    assert_eq!(summary["publisher"], "ended");
    assert!(changes >= seconds / 6, "{changes} drive changes");
    assert!(epochs >= 2, "{epochs} epochs");
    assert!(
        report_count > 0 && nan_reports == 0,
        "{nan_reports} of {report_count} reports with NaN"
    );
    assert!(q >= 2, "too few RSS samples: {rss:?}");
    for (what, early, late) in [
        ("sim", sim_early, sim_late),
        ("analysis", an_early, an_late),
    ] {
        assert!(
            late <= early + early / 10 + 4096,
            "{what} RSS grew from {early} kB to {late} kB"
        );
    }
    h.finish();
}
