//! The outputs of a scene with rotation (docs/model.md §9): ω and θ in the headless run's
//! dump, VTK frames and summary, and the same dump from a run followed on the bus.

use std::path::Path;
use std::time::Duration;

use msgs::{ParticleState, RotationState, Scene};
use tests::{read_json, scene, Harness};

const DEADLINE: Duration = Duration::from_secs(300);

/// Fig. 1b (N = 200, periodic) with Coulomb friction between the disks and with the plate,
/// on the frictional path's Verlet step, shortened to three cycles.
const ROTATING: [&str; 14] = [
    "--set",
    "run.relax_cycles=1",
    "--set",
    "run.measure_cycles=2",
    "--set",
    "run.integrator=verlet",
    "--set",
    "friction.pair_mu=0.5",
    "--set",
    "friction.pair_stiffness_ratio=0.5",
    "--set",
    "friction.plate_mu=0.5",
    "--set",
    "friction.plate_stiffness_ratio=0.5",
];

fn fig1b() -> String {
    scene("fig1b.toml").display().to_string()
}

fn overrides() -> Vec<String> {
    ROTATING
        .iter()
        .filter(|a| **a != "--set")
        .map(|a| a.to_string())
        .collect()
}

/// The rows of the last frame of a dump, by column name.
fn last_frame(dump: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(dump).unwrap();
    let at = text.rfind("ITEM: ATOMS ").unwrap();
    let mut lines = text[at..].lines();
    let columns = lines.next().unwrap()["ITEM: ATOMS ".len()..]
        .split(' ')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| l.split(' ').map(|v| v.parse().unwrap()).collect())
        .collect();
    (columns, rows)
}

/// The summary's Σ ½ I ω² uses the analysis' masses and a disk's I = ½ m r²: it equals the
/// rotational energy the engine books, to round-off, in a bed that turns.
#[test]
fn the_rotational_energy_is_the_engines() {
    let scene = Scene::load(&scene("fig1b.toml"), &overrides()).unwrap();
    let mut sim = sim_node::engine::Simulation::new(&scene).unwrap();
    for _ in 0..3000 {
        sim.step().unwrap();
    }
    let mut states: Vec<ParticleState> = Vec::new();
    sim.copy_states(&mut states);
    let (omega, angle) = sim.rotation_states().expect("the scene rotates");
    let rotation: Vec<RotationState> = omega
        .into_iter()
        .zip(angle)
        .map(|(omega, angle)| RotationState { omega, angle })
        .collect();
    let ours = analysis_node::rotation::rotational_energy(&states, &rotation, scene.d0());
    let engine = sim.friction_energy().unwrap().rotational;
    assert!(engine > 1e-3, "the disks turn: {engine}");
    assert!(
        (ours - engine).abs() <= 1e-12 * engine,
        "{ours} against the engine's {engine}"
    );
}

/// `run` of a rotating scene: `omegaz` and `theta` after `radius` in the dump, `omega` and
/// `angle` in the VTK frames, a `rotation` block in summary.json whose final ω rms is that
/// of the dump's last frame (the run's last step); the same scene without friction has
/// neither.
#[test]
fn a_rotating_headless_run_writes_omega_and_angle() {
    let h = Harness::new("rotation-headless", DEADLINE);
    let out = h.dir.join("rotating");
    let out_s = out.display().to_string();
    let scene_path = fig1b();
    let mut args = vec!["run", &scene_path, "--no-figures", "--out", &out_s];
    args.extend(["--dump-every", "500", "--vtk-every", "3000", "--vtk-binary"]);
    args.extend(ROTATING);
    let ran = h.cli(&args);
    assert!(
        ran.status.success(),
        "run failed: {}",
        String::from_utf8_lossy(&ran.stderr)
    );
    let summary = read_json(&out.join("summary.json"));
    let rotation = &summary["rotation"];
    let energy = rotation["rotational_energy_mean"].as_f64().unwrap();
    assert!(energy > 0.0, "{rotation}");
    assert_eq!(rotation["rotational_energy_samples"], 4000);
    let (columns, rows) = last_frame(&out.join("dump.lammpstrj"));
    let tail: Vec<&str> = columns[columns.len() - 3..]
        .iter()
        .map(String::as_str)
        .collect();
    assert_eq!(tail, ["radius", "omegaz", "theta"]);
    assert_eq!(rows.len(), 200);
    let steps = summary["steps"].as_u64().unwrap();
    assert_eq!(steps % 500, 0, "the last step is a frame");
    let omegaz = columns.iter().position(|c| c == "omegaz").unwrap();
    let rms = (rows.iter().map(|r| r[omegaz] * r[omegaz]).sum::<f64>() / 200.0).sqrt();
    assert!(rms > 0.0);
    // serde_json's default float parser may miss the last bit: compare to a few ulps.
    let final_rms = rotation["omega_rms_final_rad_s"].as_f64().unwrap();
    assert!(
        (final_rms - rms).abs() <= 1e-14 * rms,
        "{final_rms} against {rms}"
    );
    let vtp = std::fs::read_to_string(out.join("vtk/frame-000003000.vtp")).unwrap();
    for name in ["omega", "angle"] {
        assert!(
            vtp.contains(&format!("Name=\"{name}\" format=\"binary\"")),
            "{name}"
        );
    }

    let plain = h.dir.join("plain");
    let plain_s = plain.display().to_string();
    let mut args = vec!["run", &scene_path, "--no-figures", "--out", &plain_s];
    args.extend(["--dump-every", "3000", "--set", "run.relax_cycles=1"]);
    args.extend(["--set", "run.measure_cycles=1"]);
    let ran = h.cli(&args);
    assert!(
        ran.status.success(),
        "run failed: {}",
        String::from_utf8_lossy(&ran.stderr)
    );
    assert!(read_json(&plain.join("summary.json"))
        .get("rotation")
        .is_none());
    let (columns, _) = last_frame(&plain.join("dump.lammpstrj"));
    assert_eq!(columns.last().map(String::as_str), Some("radius"));
    h.finish();
}
