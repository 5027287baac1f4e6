//! `control-cli bench` (issue 7): the real binary times every configuration it is given, its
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

#[test]
fn bench_times_every_configuration_and_ends_where_the_engine_does() {
    let fig1b = scene("fig1b.toml").display().to_string();
    let out = bench(&[
        &fig1b,
        "--integrator",
        "verlet,gear5",
        "--threads",
        "1,2",
        "--warmup",
        "200",
        "--steps",
        "300",
        "--rounds",
        "2",
        "--format",
        "json",
    ]);
    assert!(out.status.success(), "bench failed: {}", stderr(&out));
    let rows: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    assert_eq!(rows.len(), 4, "two integrators × two thread counts");
    let configs: Vec<(String, u64)> = rows
        .iter()
        .map(|r| {
            (
                r["integrator"].as_str().unwrap().to_owned(),
                r["threads"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        configs,
        [
            ("verlet".to_owned(), 1),
            ("verlet".to_owned(), 2),
            ("gear5".to_owned(), 1),
            ("gear5".to_owned(), 2)
        ]
    );
    for r in &rows {
        let ns = r["ns_per_particle_step"].as_f64().unwrap();
        assert!(ns.is_finite() && ns > 0.0, "{r}");
        assert_eq!(r["rounds_ns"].as_array().unwrap().len(), 2, "{r}");
        assert!(r["times_real_time"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["list_builds"].as_u64().unwrap() > 0, "{r}");
        assert_eq!(r["particles"].as_u64(), Some(200));
    }
    assert_eq!(rows[0]["speedup_vs_first"].as_f64(), Some(1.0));
    assert_eq!(rows[2]["speedup_vs_first_threads"].as_f64(), Some(1.0));
    assert_ne!(rows[2]["speedup_vs_first"].as_f64(), Some(1.0));
    // 200 disks are too few for a second thread: the same run, the same bits.
    assert_eq!(rows[0]["state_checksum"], rows[1]["state_checksum"]);
    assert_ne!(rows[0]["state_checksum"], rows[2]["state_checksum"]);
    // Gear holds more per-particle state than Verlet.
    assert!(
        rows[2]["state_bytes_per_particle"].as_f64() > rows[0]["state_bytes_per_particle"].as_f64()
    );

    // The state the bench reports is the engine's after warm-up + timed steps.
    for (row, integrator) in [(&rows[0], "verlet"), (&rows[2], "gear5")] {
        let s = msgs::Scene::load(
            scene("fig1b.toml").as_ref(),
            &[format!("run.integrator={integrator}")],
        )
        .unwrap();
        let mut sim = Simulation::with_options(&s, SimOptions::default()).unwrap();
        sim.run(500).unwrap();
        assert_eq!(
            row["state_checksum"].as_str().unwrap(),
            format!("{:016x}", sim.state_checksum()),
            "{integrator}"
        );
    }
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
