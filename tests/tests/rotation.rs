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
    // The frictional path's books replace the paper path's in the summary, and they close.
    let books = &summary["friction_energy"];
    let plate_work = books["plate_work"].as_f64().unwrap();
    let residual = books["balance_residual"].as_f64().unwrap();
    assert!(plate_work > 0.0, "{books}");
    assert!(residual.abs() < 1e-3 * plate_work, "{books}");
    assert!(
        books["final"]["rotational"].as_f64().unwrap() > 0.0,
        "{books}"
    );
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
    let plain_summary = read_json(&plain.join("summary.json"));
    assert!(plain_summary.get("rotation").is_none());
    assert!(plain_summary.get("friction_energy").is_none());
    let (columns, _) = last_frame(&plain.join("dump.lammpstrj"));
    assert_eq!(columns.last().map(String::as_str), Some("radius"));
    h.finish();
}

/// `launch` of a rotating scene: its analysis node follows the states and the rotation
/// service and writes the dump and VTK frames of the headless run, byte for byte (ω and θ
/// from the bus), with the same measurement.
#[test]
fn launch_writes_the_headless_runs_rotating_dump() {
    let h = Harness::new("rotation-launch", DEADLINE);
    let scene_path = fig1b();
    let exports = ["--dump-every", "500", "--vtk-every", "3000"];
    let mut outs = Vec::new();
    for command in ["launch", "run"] {
        let out = h.dir.join(command);
        let out_s = out.display().to_string();
        let mut args = vec![command, &scene_path, "--no-figures", "--out", &out_s];
        args.extend(exports);
        args.extend(ROTATING);
        let ran = h.cli(&args);
        assert!(
            ran.status.success(),
            "{command} failed: {}",
            String::from_utf8_lossy(&ran.stderr)
        );
        outs.push(out);
    }
    let read = |p: &Path| std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let (bus, headless) = (&outs[0], &outs[1]);
    let dump = read(&bus.join("dump.lammpstrj"));
    assert!(String::from_utf8_lossy(&dump).contains("radius omegaz theta\n"));
    assert!(
        dump == read(&headless.join("dump.lammpstrj")),
        "the dumps differ"
    );
    for frame in ["vtk/frame-000000000.vtp", "vtk/frame-000003000.vtp"] {
        assert!(
            read(&bus.join(frame)) == read(&headless.join(frame)),
            "{frame} differs"
        );
    }
    let bus_summary = read_json(&bus.join("summary.json"));
    assert_eq!(bus_summary["samples_lost"], 0);
    assert_eq!(
        bus_summary["epochs"][0]["v1_minus_v2_mm_s"],
        read_json(&headless.join("summary.json"))["analysis"]["v1_minus_v2_mm_s"]
    );
    h.finish();
}

/// Which scenes publish the rotation service is the engine's choice: a Coulomb law turns
/// the disks (at a wall too), the Hertz law alone does not.
#[test]
fn the_bus_knows_which_scenes_rotate() {
    let linear = "stiffness_per_s2 = 1e6\nnormal_damping_per_s = 100";
    let hertz = "normal_law = \"hertz\"\nhertz_stiffness_per_s2_per_sqrt_m = 1e8\nnormal_damping_per_s = 100";
    let cases = [
        (linear, "", false),
        (linear, "wall_mu = 0.3\nwall_damping_per_s = 100", true),
        (linear, "pair_mu = 0.3\npair_stiffness_ratio = 0.5", true),
        (hertz, "", false),
        (hertz, "plate_mu = 0.3\nplate_damping_per_s = 100", true),
    ];
    for (contact, friction, rotates) in cases {
        let text = format!(
            "[particles]\ncount = 4\n[container]\nwidth_d0 = 10\nsides = \"walls\"\n\
             [plate]\nfrequency_hz = 10\namplitude_d0 = 0\n[contact]\n{contact}\n\
             [friction]\n{friction}\n[run]\nintegrator = \"verlet\"\nsteps_per_cycle = 10000\n"
        );
        let scene = Scene::parse(&text, "rotates.toml", &[]).unwrap_or_else(|e| panic!("{e}"));
        let sim = sim_node::engine::Simulation::new(&scene).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(sim.rotation_states().is_some(), rotates, "{text}");
        assert_eq!(msgs::bus::rotates(&scene), rotates, "{text}");
    }
}
