//! `benches/lammps_harness.py` at N = 200 with short windows: the comparison with LAMMPS
//! keeps working (both codes start from the engine's settled bed and stay in its steady
//! state, LAMMPS's masses are the engine's, no dangerous neighbour-list build, the ratio is
//! the median of the per-round ratios), and the broken 2D input (`set density`, whose
//! spheres weigh 4/3 π r³ ρ) is refused loudly. The frictional mode (`--friction`: the
//! engine's Coulomb laws against `gran/hooke/history`, docs/model.md §9.5) runs the same bed
//! with spinning disks in both codes. Needs LAMMPS (`lmp`, Debian's package
//! `lammps`, which .ci/run installs) and python3: without them the test fails and says so.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use tests::workspace_root;

/// `lammps_bed` built with the profile of this test binary, once per test binary.
fn lammps_bed() -> PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(build_lammps_bed).clone()
}

fn build_lammps_bed() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_path_buf();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.args(["build", "-p", "sim-node", "--example", "lammps_bed"]);
    if dir.file_name().is_some_and(|n| n == "release") {
        cmd.arg("--release");
    }
    let status = cmd
        .current_dir(workspace_root())
        .status()
        .expect("run cargo build for the lammps_bed example");
    assert!(status.success(), "cargo build of lammps_bed failed");
    dir.join("examples").join("lammps_bed")
}

fn require(tool: &str, install: &str) {
    let found = std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).any(|d| d.join(tool).is_file()))
        .unwrap_or(false);
    assert!(
        found,
        "{tool} is not installed: {install} (.ci/run installs it); the comparison with LAMMPS cannot be checked without it"
    );
}

fn harness(work: &Path, extra: &[&str]) -> Output {
    require("python3", "apt-get install -y python3");
    require("lmp", "apt-get install -y lammps");
    let bin = lammps_bed();
    let script = workspace_root().join("benches/lammps_harness.py");
    Command::new("python3")
        .arg(script)
        .args(["--quick", "--sizes", "200", "--settle-cycles", "5"])
        .arg("--bin")
        .arg(bin)
        .arg("--work")
        .arg(work)
        .args(extra)
        .output()
        .expect("run benches/lammps_harness.py")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lammps-harness-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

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

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .expect("an array")
        .iter()
        .map(|x| x.as_f64().expect("a number"))
        .collect()
}

#[test]
fn both_codes_time_the_same_steady_bed_and_lammps_shows_no_dangerous_build() {
    let work = scratch("ok");
    let json = work.join("report.json");
    let two_ranks = if std::env::var_os("PATH")
        .is_some_and(|p| std::env::split_paths(&p).any(|d| d.join("mpirun").is_file()))
    {
        "200"
    } else {
        ""
    };
    let out = harness(
        &work,
        &[
            "--rounds",
            "2",
            "--two-ranks",
            two_ranks,
            "--json",
            json.to_str().expect("utf-8 path"),
        ],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "the harness failed:\n{stdout}\n{stderr}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("the report")).expect("JSON");

    // The contact laws agree: both codes' restitution within 2.5 γ h of docs/model.md §3.
    let r = &report["restitution"];
    let tol = r["tolerance"].as_f64().unwrap();
    for what in ["pair", "wall"] {
        let model = r[format!("e_{what}_model")].as_f64().unwrap();
        let ours = r["engine"][format!("e_{what}")].as_f64().unwrap();
        let lammps = r[format!("lammps_e_{what}")].as_f64().unwrap();
        assert!(
            (ours - model).abs() <= tol,
            "{what}: engine {ours}, model {model}"
        );
        assert!(
            (lammps - model).abs() <= tol,
            "{what}: LAMMPS {lammps}, model {model}"
        );
    }

    let size = &report["sizes"]["200"];
    let reference = size["reference"]["ke_per_grain"].as_f64().unwrap();
    for (threads, row) in size["table"].as_object().expect("a table per thread count") {
        let engine = floats(&row["engine_rounds"]);
        let lammps = floats(&row["lammps_rounds"]);
        assert_eq!(engine.len(), 2, "{threads}: two rounds of the engine");
        assert_eq!(lammps.len(), 2, "{threads}: two rounds of LAMMPS");
        let ratios: Vec<f64> = lammps.iter().zip(&engine).map(|(l, e)| l / e).collect();
        let quoted = row["ratio_median"].as_f64().unwrap();
        assert!(
            (quoted - median(&ratios)).abs() <= 1e-12 * quoted,
            "{threads}: the ratio quoted, {quoted}, is not the median of the per-round ratios {ratios:?}"
        );
        for d in row["lammps_dangerous"].as_array().unwrap() {
            assert_eq!(d.as_u64(), Some(0), "{threads}: a dangerous build");
        }
        let pairs = row["engine_pairs_per_particle"].as_f64().unwrap();
        for k in floats(&row["lammps_neighs_per_atom"]) {
            assert!(
                (0.9 * pairs..=6.0).contains(&k),
                "{threads}: LAMMPS lists {k} neighbours per atom, the engine {pairs} pairs per particle"
            );
        }
        // The same steady state: both windows near the engine's own continuation.
        for key in ["engine_ke", "lammps_ke"] {
            let ke = row[key].as_f64().unwrap();
            assert!(
                (ke - reference).abs() <= 0.1 * reference,
                "{threads}: {key} = {ke}, the reference {reference}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&work);
}

#[test]
fn with_friction_both_codes_spin_alike_on_the_same_steady_bed() {
    let work = scratch("friction");
    let json = work.join("report.json");
    let out = harness(
        &work,
        &[
            "--friction",
            "--rounds",
            "2",
            "--json",
            json.to_str().expect("utf-8 path"),
        ],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "the frictional harness failed:\n{stdout}\n{stderr}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("the report")).expect("JSON");
    assert_eq!(
        report["friction"]["mu"].as_f64(),
        Some(0.5),
        "μ of the report"
    );
    let size = &report["sizes"]["200"];
    let table = size["table"].as_object().expect("a table per thread count");
    assert_eq!(
        table.keys().collect::<Vec<_>>(),
        ["1"],
        "one thread only: the frictional path is scalar"
    );
    let row = &table["1"];
    assert!(
        row["lammps_command"]
            .as_str()
            .is_some_and(|c| c.contains("-var mu 0.5")),
        "LAMMPS ran without friction: {}",
        row["lammps_command"]
    );
    assert!(
        row["engine_command"]
            .as_str()
            .is_some_and(|c| c.contains("friction.pair_mu=0.5")),
        "the engine ran without friction: {}",
        row["engine_command"]
    );
    for d in row["lammps_dangerous"].as_array().unwrap() {
        assert_eq!(d.as_u64(), Some(0), "a dangerous build");
    }
    // Both codes' disks spin, and alike: the tangential laws are mapped alike.
    let (ours, lammps) = (
        row["engine_omega"].as_f64().unwrap(),
        row["lammps_omega"].as_f64().unwrap(),
    );
    assert!(ours > 1.0, "the engine's disks barely spin: {ours} rad/s");
    assert!(
        (lammps - ours).abs() <= 0.15 * ours,
        "mean |ω|: LAMMPS {lammps}, the engine {ours} rad/s"
    );
    let reference = size["reference"]["ke_per_grain"].as_f64().unwrap();
    for key in ["engine_ke", "lammps_ke"] {
        let ke = row[key].as_f64().unwrap();
        assert!(
            (ke - reference).abs() <= 0.15 * reference,
            "{key} = {ke}, the reference {reference}"
        );
    }
    let _ = std::fs::remove_dir_all(&work);
}

#[test]
fn the_broken_two_dimensional_input_fails_loudly() {
    let work = scratch("density");
    let out = harness(
        &work,
        &["--rounds", "1", "--two-ranks", "", "--mass", "density"],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(1),
        "the harness accepted LAMMPS grains of the wrong mass:\n{stderr}"
    );
    assert!(
        stderr.contains("not m0") && stderr.contains("set density"),
        "the failure does not name the masses:\n{stderr}"
    );
    assert!(
        stderr.contains("restitution (pair)"),
        "the restitution check did not catch the wrong masses:\n{stderr}"
    );
    let _ = std::fs::remove_dir_all(&work);
}
