//! This engine's side of the comparison with LAMMPS (`benches/lammps_harness.py`): the
//! Fig. 3d wall scene (docs/model.md §2, §3), monodisperse (LAMMPS's `gran/hooke` puts the
//! pair's effective mass in the dashpot, which equals this engine's per-mass law only for
//! equal masses), velocity Verlet, 2000 steps per cycle, a box N/10 d0 wide.
//!
//! Both codes start from one state that this engine settled and wrote as a LAMMPS data file,
//! so they time the same steady, fluidised bed:
//!
//! ```text
//! lammps_bed settle n=N reading=C|A cycles=C average=M warmup=W sample=P out=FILE
//! lammps_bed run data=FILE reading=C|A warmup=W steps=S sample=P threads=T
//! lammps_bed restitution reading=C|A out=FILE
//! ```
//!
//! Any mode also takes `friction.KEY=VALUE` scene keys (scenes/README.md), the frictional
//! comparison with LAMMPS `gran/hooke/history` (docs/model.md §9.5). The data file then
//! carries no spin and no springs: both codes start from the settled positions and
//! velocities with ω = 0 and every tangential spring relaxed.
//!
//! `settle` runs C cycles from the scene's rows and writes the state at the bottom of the
//! stroke (φ = 3π/2: where `fix wall/gran ... wiggle` starts its plate) to FILE; it prints
//! the kinetic energy per grain and the centre-of-mass height of every cycle, and their
//! means over M cycles after W more steps: what a run from FILE should find. `run` starts
//! from FILE, steps W steps, then times S steps and samples the same two quantities after
//! every P steps (LAMMPS samples the same steps). `restitution` writes three disks (a
//! head-on pair and one disk flying at a side wall) to FILE and measures both restitution
//! coefficients. Each mode prints one JSON object; with friction its samples include the mean
//! |ω| (rad/s). Energies are per grain in m0·m²/s² (m0:
//! the mass of a d0 disk), heights in d0 above the plate's mean line.

use std::f64::consts::PI;
use std::fmt::Write as _;
use std::time::Instant;

use msgs::{ParticleState, Scene};
use serde_json::json;
use sim_node::engine::{SimOptions, Simulation};

/// The plate's phase where `fix wall/gran ... wiggle` starts: the bottom of the stroke,
/// at rest (z0 = A0 sin φ = -A0; LAMMPS's wall is at lo + A0 (1 - cos ωt)).
const BOTTOM: f64 = 1.5 * PI;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(mode) = args.first() else {
        fail("give a mode: settle, run or restitution (see the doc comment of lammps_bed.rs)");
    };
    let kv = |key: &str| -> Option<String> {
        args.iter()
            .skip(1)
            .find_map(|a| a.strip_prefix(&format!("{key}=")).map(str::to_string))
    };
    if let Some(bad) = args.iter().skip(1).find(|a| !a.contains('=')) {
        fail(&format!("argument {bad:?} is not KEY=VALUE"));
    }
    let num = |key: &str, default: u64| -> u64 {
        kv(key).map_or(default, |v| {
            v.parse()
                .unwrap_or_else(|_| fail(&format!("{key}={v}: not a whole number")))
        })
    };
    let reading = kv("reading").unwrap_or_else(|| "C".into());
    let friction: Vec<String> = args
        .iter()
        .skip(1)
        .filter(|a| a.starts_with("friction."))
        .cloned()
        .collect();
    match mode.as_str() {
        "settle" => settle(
            num("n", 200),
            &reading,
            num("cycles", 20),
            num("average", 5),
            num("warmup", 200),
            num("sample", 100),
            &kv("out").unwrap_or_else(|| fail("settle needs out=FILE")),
            &friction,
        ),
        "run" => run(
            &kv("data").unwrap_or_else(|| fail("run needs data=FILE")),
            &reading,
            num("warmup", 200),
            num("steps", 2000),
            num("sample", 100),
            num("threads", 1) as usize,
            &friction,
        ),
        "restitution" => restitution(
            &reading,
            &kv("out").unwrap_or_else(|| fail("restitution needs out=FILE")),
            &friction,
        ),
        other => fail(&format!(
            "unknown mode {other:?}: settle, run or restitution"
        )),
    }
}

fn fail(message: &str) -> ! {
    eprintln!("lammps_bed: {message}");
    std::process::exit(2)
}

/// The scene both codes run: scenes/fig3d.toml, monodisperse, Verlet, N/10 d0 wide, with
/// Y and γ of the reading (docs/model.md §3).
fn scene(n: u64, reading: &str, extra: &[String]) -> Scene {
    let (y, gamma) = match reading {
        "C" => (5.0e6, 500.0),
        "A" => (5.0e7, 5000.0),
        other => fail(&format!("reading={other}: C or A (docs/model.md §3)")),
    };
    let path = format!("{}/../scenes/fig3d.toml", env!("CARGO_MANIFEST_DIR"));
    let mut overrides = vec![
        format!("particles.count={n}"),
        format!("container.width_d0={}", (n / 10).max(4)),
        "particles.polydispersity=0".into(),
        "run.integrator=verlet".into(),
        format!("contact.stiffness_per_s2={y}"),
        format!("contact.normal_damping_per_s={gamma}"),
    ];
    overrides.extend_from_slice(extra);
    Scene::load(path.as_ref(), &overrides).unwrap_or_else(|e| fail(&e.to_string()))
}

/// One sample of the bed: translational kinetic energy per grain (m0·m²/s², LAMMPS's
/// `compute ke`), centre-of-mass height (d0) and mean |ω| (rad/s, 0 without rotation).
#[derive(Clone, Copy, Default)]
struct Stats {
    ke: f64,
    com: f64,
    omega: f64,
}

impl Stats {
    fn add(&mut self, o: Stats) {
        self.ke += o.ke;
        self.com += o.com;
        self.omega += o.omega;
    }

    fn scaled(self, k: f64) -> Stats {
        Stats {
            ke: self.ke * k,
            com: self.com * k,
            omega: self.omega * k,
        }
    }
}

fn bed_stats(sim: &Simulation, states: &mut Vec<ParticleState>) -> Stats {
    let n = sim.particle_count() as f64;
    sim.copy_states(states);
    let d0 = sim.parameters().physics.d0;
    let com = states.iter().map(|s| s.y).sum::<f64>() / n / d0;
    let omega = sim
        .rotation_states()
        .map_or(0.0, |(w, _)| w.iter().map(|x| x.abs()).sum::<f64>() / n);
    Stats {
        ke: sim.kinetic_energy() / n,
        com,
        omega,
    }
}

/// Runs `steps` steps and samples [`bed_stats`] after every `sample` of them (not at the
/// start: LAMMPS's `fix ave/time ... start` samples the same steps); returns the means over
/// each block of `block` steps.
fn sampled_run(sim: &mut Simulation, steps: u64, sample: u64, block: u64) -> Vec<Stats> {
    let mut states = Vec::new();
    let mut blocks = Vec::new();
    let (mut sum, mut k) = (Stats::default(), 0.0);
    let mut done = 0;
    while done < steps {
        sim.run(sample)
            .unwrap_or_else(|e| fail(&format!("the engine stopped: {e}")));
        done += sample;
        sum.add(bed_stats(sim, &mut states));
        k += 1.0;
        if done.is_multiple_of(block) || done == steps {
            blocks.push(sum.scaled(1.0 / k));
            (sum, k) = (Stats::default(), 0.0);
        }
    }
    blocks
}

fn mean(v: &[Stats]) -> Stats {
    let mut sum = Stats::default();
    for s in v {
        sum.add(*s);
    }
    sum.scaled(1.0 / v.len().max(1) as f64)
}

/// Settles the bed from the scene's rows for `cycles` cycles plus three quarters (φ = 3π/2,
/// the bottom of the stroke), writes the state, then runs on `warmup` steps and `average`
/// cycles as `run` would from that file: the reference for both codes' timed windows.
#[allow(clippy::too_many_arguments)]
fn settle(
    n: u64,
    reading: &str,
    cycles: u64,
    average: u64,
    warmup: u64,
    sample: u64,
    out: &str,
    friction: &[String],
) {
    let scene = scene(n, reading, friction);
    let per_cycle = scene.run.steps_per_cycle;
    if average == 0
        || sample == 0
        || !per_cycle.is_multiple_of(sample)
        || !per_cycle.is_multiple_of(4)
    {
        fail("average=M must be at least 1, sample=K must divide run.steps_per_cycle (a multiple of 4)");
    }
    let mut sim = Simulation::new(&scene).unwrap_or_else(|e| fail(&e.to_string()));
    let run = |sim: &mut Simulation, k: u64| {
        sim.run(k)
            .unwrap_or_else(|e| fail(&format!("the engine stopped: {e}")))
    };
    // Start at φ = 0; three quarters of a cycle first, so that every block of the
    // settling ends at φ = 3π/2 as the last does.
    run(&mut sim, 3 * per_cycle / 4);
    let settling = sampled_run(&mut sim, cycles * per_cycle, sample, per_cycle);
    let phase = sim.plate().phase.rem_euclid(2.0 * PI);
    if (phase - BOTTOM).abs() > 1e-6 {
        fail(&format!("the plate's phase is {phase} rad, not 3π/2"));
    }
    let written_at = sim.steps();
    write_data(
        out,
        &sim.states(),
        &scene,
        &format!("reading {reading}"),
        written_at,
    );
    run(&mut sim, warmup);
    let reference = sampled_run(&mut sim, average * per_cycle, sample, per_cycle);
    let m = mean(&reference);
    let json = json!({
        "mode": "settle", "n": n, "reading": reading, "cycles": cycles, "friction": friction,
        "written_at_step": written_at, "time_step_s": sim.time_step(),
        "steps_per_cycle": per_cycle, "warmup": warmup, "sample": sample,
        "ke_per_grain": m.ke, "com_height_d0": m.com, "omega_abs_per_s": m.omega,
        "reference_ke_cycles": reference.iter().map(|x| x.ke).collect::<Vec<_>>(),
        "reference_com_cycles": reference.iter().map(|x| x.com).collect::<Vec<_>>(),
        "settling_ke_cycles": settling.iter().map(|x| x.ke).collect::<Vec<_>>(),
        "settling_com_cycles": settling.iter().map(|x| x.com).collect::<Vec<_>>(),
        "settling_omega_cycles": settling.iter().map(|x| x.omega).collect::<Vec<_>>(),
        "data": out,
    });
    println!("{json}");
}

/// LAMMPS `read_data` text for `atom_style sphere`: SI units, z = 0, density 1 (the mass is
/// set per atom by the input), and the velocities with zero spin.
fn write_data(path: &str, states: &[ParticleState], scene: &Scene, reading: &str, step: u64) {
    let d0 = scene.d0();
    let top = states.iter().map(|s| s.y).fold(0.0, f64::max);
    let mut t = String::new();
    let _ = writeln!(
        t,
        "LAMMPS data file: {} disks of the Fig. 3d wall scene, {reading}, after {step} steps, plate at the bottom of its stroke\n",
        states.len()
    );
    let _ = writeln!(t, "{} atoms\n1 atom types\n", states.len());
    let _ = writeln!(
        t,
        "{} {} xlo xhi\n{} {} ylo yhi\n{} {} zlo zhi\n",
        -0.6 * d0,
        scene.width() + 0.6 * d0,
        -scene.amplitude() - 2.0 * d0,
        top + 2.0 * d0,
        -0.5 * d0,
        0.5 * d0
    );
    let _ = writeln!(t, "Atoms # sphere\n");
    for (i, s) in states.iter().enumerate() {
        let _ = writeln!(t, "{} 1 {:e} 1 {:e} {:e} 0", i + 1, s.diameter, s.x, s.y);
    }
    let _ = writeln!(t, "\nVelocities\n");
    for (i, s) in states.iter().enumerate() {
        let _ = writeln!(t, "{} {:e} {:e} 0 0 0 0", i + 1, s.vx, s.vy);
    }
    std::fs::write(path, t).unwrap_or_else(|e| fail(&format!("cannot write {path}: {e}")));
}

/// The states of a data file written by [`write_data`].
fn read_data(path: &str, reading: &str) -> Vec<ParticleState> {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| fail(&format!("cannot read {path}: {e}; write it with settle")));
    let lines: Vec<&str> = text.lines().collect();
    let tag = format!("reading {reading},");
    if !lines.first().is_some_and(|l| l.contains(&tag)) {
        fail(&format!(
            "{path} was not settled with reading={reading}: settle it again with that reading"
        ));
    }
    let section = |name: &str| -> Vec<Vec<f64>> {
        let head = lines
            .iter()
            .position(|l| l.split_whitespace().next() == Some(name))
            .unwrap_or_else(|| fail(&format!("{path} has no {name} section")));
        lines[head + 1..]
            .iter()
            .skip_while(|l| l.trim().is_empty())
            .take_while(|l| !l.trim().is_empty())
            .map(|l| {
                l.split_whitespace()
                    .map(|v| {
                        v.parse()
                            .unwrap_or_else(|_| fail(&format!("{path}: bad number {v:?}")))
                    })
                    .collect()
            })
            .collect()
    };
    let atoms = section("Atoms");
    let velocities = section("Velocities");
    if atoms.len() != velocities.len() || atoms.iter().any(|a| a.len() < 6) {
        fail(&format!(
            "{path}: Atoms and Velocities do not match; write it with settle"
        ));
    }
    atoms
        .iter()
        .zip(&velocities)
        .map(|(a, v)| ParticleState {
            x: a[4],
            y: a[5],
            vx: v[1],
            vy: v[2],
            x_unwrapped: a[4],
            diameter: a[2],
        })
        .collect()
}

fn run(
    data: &str,
    reading: &str,
    warmup: u64,
    steps: u64,
    sample: u64,
    threads: usize,
    friction: &[String],
) {
    if sample == 0 || !steps.is_multiple_of(sample) {
        fail("steps=S must be a positive multiple of sample=K");
    }
    let states = read_data(data, reading);
    let n = states.len() as u64;
    let mut extra = vec![format!("plate.initial_phase_rad={BOTTOM}")];
    extra.extend_from_slice(friction);
    let scene = scene(n, reading, &extra);
    let options = SimOptions {
        threads,
        ..SimOptions::default()
    };
    let mut sim = Simulation::with_particles(&scene, options, &states)
        .unwrap_or_else(|e| fail(&e.to_string()));
    let start = bed_stats(&sim, &mut Vec::new());
    sim.run(warmup)
        .unwrap_or_else(|e| fail(&format!("the engine stopped: {e}")));
    let builds0 = sim.neighbour_builds();
    let cpu0 = cpu_ns();
    let t = Instant::now();
    let m = mean(&sampled_run(&mut sim, steps, sample, steps));
    let wall = t.elapsed().as_secs_f64();
    let cpu = (cpu_ns() - cpu0) as f64;
    let json = json!({
        "mode": "run", "n": n, "reading": reading, "threads": threads, "friction": friction,
        "rotates": sim.rotation_states().is_some(),
        "threads_used": sim.threads_in_use(), "warmup": warmup, "steps": steps,
        "ns_per_particle_step": wall * 1e9 / (steps * n) as f64,
        "cpu_ns_per_particle_step": cpu / (steps * n) as f64,
        "list_builds": sim.neighbour_builds() - builds0,
        "pairs_per_particle": sim.listed_pairs() as f64 / n as f64,
        "skin_d0": SimOptions::default().skin_d0,
        "ke_start": start.ke, "com_start": start.com,
        "ke_per_grain": m.ke, "com_height_d0": m.com, "omega_abs_per_s": m.omega,
    });
    println!("{json}");
}

/// Time this process's threads have spent on a CPU, ns (Linux `schedstat`; 0 elsewhere).
fn cpu_ns() -> u64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0;
    };
    tasks
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .sum()
}

/// A head-on pair and a disk flying at the left wall, high above the plate (gravity acts on
/// the pair alike and is normal to the wall's contact force, so neither e depends on it).
fn restitution(reading: &str, out: &str, friction: &[String]) {
    let n = 3;
    let mut extra = vec!["container.width_d0=20".to_string()];
    extra.extend_from_slice(friction);
    let scene = scene(n, reading, &extra);
    let d0 = scene.d0();
    let v = 0.1;
    let at = |x: f64, vx: f64| ParticleState {
        x: x * d0,
        y: 50.0 * d0,
        vx,
        vy: 0.0,
        x_unwrapped: x * d0,
        diameter: d0,
    };
    // The pair 0.1 d0 apart, the third disk 0.1 d0 from the wall's virtual disk.
    let states = [at(1.1, -v), at(10.0, v), at(11.1, -v)];
    write_data(out, &states, &scene, &format!("reading {reading}"), 0);
    let mut sim = Simulation::with_particles(&scene, SimOptions::default(), &states)
        .unwrap_or_else(|e| fail(&e.to_string()));
    // 4 ms: the gaps close in 0.5 ms, a contact lasts at most 1.41 ms.
    let steps = (4e-3 / sim.time_step()).round() as u64;
    sim.run(steps)
        .unwrap_or_else(|e| fail(&format!("the engine stopped: {e}")));
    let s = sim.states();
    let e_wall = s[0].vx / v;
    let e_pair = (s[2].vx - s[1].vx) / (2.0 * v);
    let json = json!({
        "mode": "restitution", "reading": reading, "steps": steps,
        "time_step_s": sim.time_step(), "speed_m_s": v,
        "e_pair": e_pair, "e_wall": e_wall, "data": out,
    });
    println!("{json}");
}
