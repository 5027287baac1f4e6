//! `control-cli sweep` end to end, with real child processes: every point's numbers reach
//! the collected tables, a second call runs nothing, and a point's row is what a lone `run`
//! of the same scene and overrides gives.

use std::path::Path;
use std::time::Duration;

use tests::{read_json, scene, Harness};

const DEADLINE: Duration = Duration::from_secs(240);
const COMMAND: Duration = Duration::from_secs(120);

/// Rows of a CSV as (header → value) maps.
fn csv_rows(path: &Path) -> Vec<Vec<(String, String)>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("a header")
        .split(',')
        .map(str::to_string)
        .collect();
    lines
        .map(|l| {
            header
                .iter()
                .cloned()
                .zip(l.split(',').map(str::to_string))
                .collect()
        })
        .collect()
}

fn field<'a>(row: &'a [(String, String)], key: &str) -> &'a str {
    &row.iter()
        .find(|(k, _)| k == key)
        .unwrap_or_else(|| panic!("no column {key} in {row:?}"))
        .1
}

fn cli(h: &Harness, args: &[&str]) -> std::process::Output {
    let mut cmd = h.command("control-cli");
    cmd.args(args);
    let out = h
        .output_within(cmd, COMMAND)
        .unwrap_or_else(|| panic!("`{}` still ran after {COMMAND:?}", args.join(" ")));
    assert!(
        out.status.success(),
        "`{}` failed: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

const SHORT: [&str; 4] = [
    "--set",
    "run.relax_cycles=1",
    "--set",
    "run.measure_cycles=3",
];

/// Seeds alone and a varied key: the tables hold one done row per point, with the v1 − v2
/// of that point's summary, and the seed average of each parameter set.
#[test]
fn a_sweep_collects_every_point_and_a_second_call_runs_none() {
    let h = Harness::new("sweep", DEADLINE);
    let fig1b = scene("fig1b.toml").display().to_string();
    for (name, vary) in [
        ("seeds", None),
        ("varied", Some("plate.amplitude_d0=0.4,0.6")),
    ] {
        let out = h.dir.join(name);
        let out_s = out.display().to_string();
        let mut args = vec!["sweep", &fig1b, "--seeds", "2", "--out", &out_s];
        args.extend(SHORT);
        if let Some(v) = vary {
            args.extend(["--vary", v]);
        }
        cli(&h, &args);
        let points = csv_rows(&out.join("points.csv"));
        let expected = if vary.is_some() { 4 } else { 2 };
        assert_eq!(points.len(), expected, "{name}: one row per point");
        for row in &points {
            assert_eq!(field(row, "status"), "done", "{name}: {row:?}");
            let folder = out.join(field(row, "point"));
            let summary = read_json(&folder.join("summary.json"));
            let from_summary = summary["v1_minus_v2_mm_s"].as_f64().expect("v1 - v2");
            let in_table: f64 = field(row, "v1_minus_v2_mm_s").parse().expect("a number");
            assert_eq!(in_table, from_summary, "{name}: {row:?}");
            assert!(
                folder.join("point.json").exists(),
                "{name}: the point keeps its record beside its result"
            );
        }
        let averaged = csv_rows(&out.join("averaged.csv"));
        assert_eq!(
            averaged.len(),
            expected / 2,
            "{name}: one row per parameter set"
        );
        // A second call finds every point done and runs nothing.
        let again = cli(&h, &args);
        let said = String::from_utf8_lossy(&again.stdout).into_owned()
            + &String::from_utf8_lossy(&again.stderr);
        assert!(
            said.contains(&format!("{expected} already done")) && said.contains(": 0 run"),
            "{name}: {said}"
        );
        assert_eq!(
            csv_rows(&out.join("points.csv")),
            points,
            "{name}: unchanged"
        );
    }
    // A point is the lone run of its scene and overrides.
    let lone = h.dir.join("lone");
    let lone_s = lone.display().to_string();
    let mut args = vec![
        "run",
        &fig1b,
        "--set",
        "particles.seed=2",
        "--no-figures",
        "--out",
        &lone_s,
    ];
    args.extend(SHORT);
    cli(&h, &args);
    let lone_v = read_json(&lone.join("summary.json"))["v1_minus_v2_mm_s"].as_f64();
    let seeds = csv_rows(&h.dir.join("seeds/points.csv"));
    let row = seeds
        .iter()
        .find(|r| field(r, "seed") == "2")
        .expect("seed 2");
    assert_eq!(
        field(row, "v1_minus_v2_mm_s").parse::<f64>().ok(),
        lone_v,
        "the sweep's point equals the lone run"
    );
    h.finish();
}
