//! `control-cli bench`: the real binary times every configuration it is given, its
//! rounds end in the state the engine reaches in this process (so it measures the real
//! engine, not something cheaper), and bad options are refused with a message that names
//! the option and what is allowed.

use std::process::{Command, Output};

use sim_node::engine::{SimOptions, Simulation};
use tests::{bin_dir, scene};

fn bench(args: &[&str]) -> Output {
    Command::new(bin_dir().join("control-cli"))
        .arg("bench")
        .args(args)
        .output()
        .expect("run control-cli bench")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The median computed here, independently of the bench's own, which these tests check.
fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let k = s.len();
    if k % 2 == 1 {
        s[k / 2]
    } else {
        0.5 * (s[k / 2 - 1] + s[k / 2])
    }
}

fn rounds(r: &serde_json::Value) -> Vec<f64> {
    r["rounds_ns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

/// 4000 disks in the Fig. 3d wall box: enough for two threads.
const WIDE: [&str; 4] = [
    "--set",
    "particles.count=4000",
    "--set",
    "container.width_d0=400",
];

#[test]
fn bench_times_every_configuration_and_ends_where_the_engine_does() {
    let fig3d = scene("fig3d.toml").display().to_string();
    let mut args = vec![fig3d.as_str()];
    args.extend(WIDE);
    args.extend([
        "--integrator",
        "verlet,gear5",
        "--threads",
        "1,2",
        "--warmup",
        "200",
        "--steps",
        "300",
        "--rounds",
        "3",
        "--format",
        "json",
    ]);
    let out = bench(&args);
    assert!(out.status.success(), "bench failed: {}", stderr(&out));
    let rows: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    assert_eq!(rows.len(), 4, "two integrators × two thread counts");
    let configs: Vec<(String, u64, u64)> = rows
        .iter()
        .map(|r| {
            (
                r["integrator"].as_str().unwrap().to_owned(),
                r["threads"].as_u64().unwrap(),
                r["threads_used"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        configs,
        [
            ("verlet".to_owned(), 1, 1),
            ("verlet".to_owned(), 2, 2),
            ("gear5".to_owned(), 1, 1),
            ("gear5".to_owned(), 2, 2)
        ]
    );
    // Fig. 3d: 100 Hz, 2000 steps per cycle.
    let dt = 1.0 / (100.0 * 2000.0);
    for r in &rows {
        let ns = r["ns_per_particle_step"].as_f64().unwrap();
        assert!(ns.is_finite() && ns > 0.0, "{r}");
        let all = rounds(r);
        assert_eq!(all.len(), 3, "{r}");
        assert_eq!(ns, median(&all), "{r}");
        let real = r["times_real_time"].as_f64().unwrap();
        assert!((real * ns * 1e-9 * 4000.0 / dt - 1.0).abs() < 1e-9, "{r}");
        assert!(r["list_builds"].as_u64().unwrap() > 0, "{r}");
        assert_eq!(r["particles"].as_u64(), Some(4000));
        // Linux: a process holding 4000 disks' state and the binary's pages.
        let rss = r["process_peak_rss_mb"].as_f64().unwrap();
        assert!(rss > 1.0 && rss < 2000.0, "{r}");
    }
    // Speed-ups: medians of the per-round ratios, against the first row and against the
    // same integrator's first thread count.
    for (k, r) in rows.iter().enumerate() {
        let against = |base: &serde_json::Value| {
            let ratios: Vec<f64> = rounds(base)
                .iter()
                .zip(rounds(r))
                .map(|(a, b)| a / b)
                .collect();
            median(&ratios)
        };
        let first = r["speedup_vs_first"].as_f64().unwrap();
        assert!((first - against(&rows[0])).abs() < 1e-12, "{r}");
        let same = r["speedup_vs_first_threads"].as_f64().unwrap();
        assert!((same - against(&rows[k / 2 * 2])).abs() < 1e-12, "{r}");
    }
    // Gear holds more per-particle state than Verlet.
    assert!(
        rows[2]["state_bytes_per_particle"].as_f64() > rows[0]["state_bytes_per_particle"].as_f64()
    );

    // The state the bench reports is the engine's after warm-up + timed steps, on the
    // same number of threads.
    let wide: Vec<String> = WIDE
        .iter()
        .skip(1)
        .step_by(2)
        .map(|s| s.to_string())
        .collect();
    for (row, integrator, threads) in [
        (&rows[0], "verlet", 1),
        (&rows[1], "verlet", 2),
        (&rows[3], "gear5", 2),
    ] {
        let mut keys = wide.clone();
        keys.push(format!("run.integrator={integrator}"));
        let s = msgs::Scene::load(scene("fig3d.toml").as_ref(), &keys).unwrap();
        let options = SimOptions {
            threads,
            ..SimOptions::default()
        };
        let mut sim = Simulation::with_options(&s, options).unwrap();
        sim.run(500).unwrap();
        assert_eq!(
            row["state_checksum"].as_str().unwrap(),
            format!("{:016x}", sim.state_checksum()),
            "{integrator} on {threads} thread(s)"
        );
    }
}

/// Too few disks for a second thread: the bench says it ran on one.
#[test]
fn bench_says_when_it_ran_on_fewer_threads_than_asked() {
    let fig1b = scene("fig1b.toml").display().to_string();
    let out = bench(&[
        &fig1b,
        "--threads",
        "1,2",
        "--warmup",
        "100",
        "--steps",
        "100",
        "--rounds",
        "1",
    ]);
    assert!(out.status.success(), "bench failed: {}", stderr(&out));
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("2 (1)"), "{table}");
    assert!(table.contains("a asked for, b used"), "{table}");
    assert!(table.contains("peak RSS of this process"), "{table}");
}

#[test]
fn bench_refuses_bad_options_and_says_what_is_allowed() {
    let fig1b = scene("fig1b.toml").display().to_string();
    let cases: [(&[&str], &[&str]); 4] = [
        (&["--threads", "1,0"], &["--threads", "at least 1"]),
        (&["--steps", "0"], &["--steps", "at least 1"]),
        (
            &["--integrator", "euler"],
            &["run.integrator", "euler", "gear5", "verlet"],
        ),
        (
            &["--set", "particles.count=0"],
            &["particles.count", "allowed range"],
        ),
    ];
    for (args, words) in cases {
        let mut all = vec![fig1b.as_str()];
        all.extend_from_slice(args);
        let out = bench(&all);
        assert!(!out.status.success(), "{args:?} was accepted");
        let msg = stderr(&out);
        for w in words {
            assert!(
                msg.contains(w),
                "{args:?}: the error does not say {w:?}: {msg}"
            );
        }
        assert!(
            out.stdout.is_empty(),
            "{args:?}: no results after bad input"
        );
    }
}
