//! Shared helpers of the hard-case tests (docs/model.md §7): scenes built from TOML text through
//! `msgs::Scene::parse`, given initial states, and the few observables the tests need that the
//! engine does not report itself (overlaps, contact energy, the plate's acceleration on the
//! bed, regional mean velocities). These helpers re-derive geometry only, from the published
//! states; the dynamics always come from the engine.
#![allow(dead_code)]

use msgs::scene::Scene;
use msgs::{ParticleState, StepHeader};
use sim_node::engine::{SimOptions, Simulation};

/// d0 of every test scene, m.
pub const D0: f64 = 1e-3;

/// The two readings of docs/model.md §3: (Y s⁻², γ s⁻¹).
pub const READING_C: (f64, f64) = (5e6, 500.0);
pub const READING_A: (f64, f64) = (5e7, 5000.0);
pub const READINGS: [(&str, (f64, f64)); 2] = [("C", READING_C), ("A", READING_A)];

/// Both integrators, as the scene names them.
pub const INTEGRATORS: [&str; 2] = ["gear5", "verlet"];

/// How γ_s is given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shear {
    PerS(f64),
    TimesFrequency(f64),
}

/// Every key a hard-case scene varies; `build` writes the TOML and parses it.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    pub count: u64,
    pub polydispersity: f64,
    pub seed: u64,
    pub width_d0: f64,
    pub sides: &'static str,
    pub lid_d0: Option<f64>,
    pub frequency_hz: f64,
    pub amplitude_d0: f64,
    pub modulation: f64,
    pub stiffness: f64,
    pub damping: f64,
    pub shear: Shear,
    pub wall_shear: bool,
    pub plate_shear: bool,
    pub gravity: f64,
    pub integrator: &'static str,
    pub steps_per_cycle: u64,
    pub skip_stability_check: bool,
    pub placement: &'static str,
    pub relax_cycles: u64,
    pub measure_cycles: u64,
}

impl Spec {
    /// A still plate, no gravity, no shear, reading C, periodic box of 20 d0, dt = 1e-5 s.
    pub fn quiet(count: u64, integrator: &'static str) -> Spec {
        Spec {
            count,
            polydispersity: 0.0,
            seed: 1,
            width_d0: 20.0,
            sides: "periodic",
            lid_d0: None,
            frequency_hz: 100.0,
            amplitude_d0: 0.0,
            modulation: 0.0,
            stiffness: READING_C.0,
            damping: READING_C.1,
            shear: Shear::PerS(0.0),
            wall_shear: true,
            plate_shear: true,
            gravity: 0.0,
            integrator,
            steps_per_cycle: 1000,
            skip_stability_check: false,
            placement: "regular",
            relax_cycles: 10,
            measure_cycles: 10,
        }
    }

    /// The Fig. 1 scene of the paper in reading C (scenes/fig1b.toml) at frequency `f`.
    pub fn fig1(f: f64, seed: u64, integrator: &'static str, steps_per_cycle: u64) -> Spec {
        Spec {
            count: 200,
            polydispersity: 0.5,
            seed,
            width_d0: 20.0,
            sides: "periodic",
            lid_d0: None,
            frequency_hz: f,
            amplitude_d0: 0.5,
            modulation: 0.5,
            stiffness: READING_C.0,
            damping: READING_C.1,
            shear: Shear::TimesFrequency(2000.0),
            wall_shear: true,
            plate_shear: true,
            gravity: 10.0,
            integrator,
            steps_per_cycle,
            skip_stability_check: false,
            placement: "regular",
            relax_cycles: 10,
            measure_cycles: 30,
        }
    }

    /// Sets dt exactly (through f, keeping steps_per_cycle): for scenes whose plate is still.
    pub fn with_dt(mut self, dt: f64) -> Spec {
        self.frequency_hz = 1.0 / (dt * self.steps_per_cycle as f64);
        self
    }

    pub fn reading(mut self, (y, g): (f64, f64)) -> Spec {
        self.stiffness = y;
        self.damping = g;
        self
    }

    pub fn toml(&self) -> String {
        let shear = match self.shear {
            Shear::PerS(g) => format!("shear_damping_per_s = {g:?}"),
            Shear::TimesFrequency(g) => format!("shear_damping_times_frequency = {g:?}"),
        };
        let lid = self
            .lid_d0
            .map(|h| format!("lid_height_d0 = {h:?}"))
            .unwrap_or_default();
        format!(
            r#"[scene]
name = "hard-case"
[particles]
count = {count}
diameter_mm = 1.0
polydispersity = {w:?}
seed = {seed}
[container]
width_d0 = {width:?}
sides = "{sides}"
{lid}
[plate]
frequency_hz = {f:?}
amplitude_d0 = {a:?}
modulation = {b:?}
[contact]
stiffness_per_s2 = {y:?}
normal_damping_per_s = {gamma:?}
{shear}
wall_shear = {ws}
plate_shear = {ps}
[gravity]
g_m_s2 = {g:?}
[initial]
placement = "{placement}"
velocities = "zero"
[run]
integrator = "{integrator}"
steps_per_cycle = {spc}
relax_cycles = {relax}
measure_cycles = {measure}
skip_stability_check = {skip}
"#,
            count = self.count,
            w = self.polydispersity,
            seed = self.seed,
            width = self.width_d0,
            sides = self.sides,
            f = self.frequency_hz,
            a = self.amplitude_d0,
            b = self.modulation,
            y = self.stiffness,
            gamma = self.damping,
            ws = self.wall_shear,
            ps = self.plate_shear,
            g = self.gravity,
            placement = self.placement,
            integrator = self.integrator,
            spc = self.steps_per_cycle,
            relax = self.relax_cycles,
            measure = self.measure_cycles,
            skip = self.skip_stability_check,
        )
    }

    pub fn build(&self) -> Scene {
        let text = self.toml();
        Scene::parse(&text, "hard-case", &[])
            .unwrap_or_else(|e| panic!("test scene does not parse: {e}\n{text}"))
    }
}

/// A particle state at rest in a frame where x needs no unwrapping.
pub fn state(x: f64, y: f64, vx: f64, vy: f64, diameter: f64) -> ParticleState {
    ParticleState {
        x,
        y,
        vx,
        vy,
        x_unwrapped: x,
        diameter,
    }
}

/// Every particle's state as bits (id order), for tests that two ways of stepping agree
/// bit for bit.
pub fn state_bits(sim: &Simulation) -> Vec<[u64; 5]> {
    sim.states()
        .iter()
        .map(|s| [s.x, s.y, s.vx, s.vy, s.x_unwrapped].map(f64::to_bits))
        .collect()
}

/// The engine started from `states`; panics with the engine's message if it refuses.
pub fn start(scene: &Scene, states: &[ParticleState]) -> Simulation {
    Simulation::with_particles(scene, SimOptions::default(), states)
        .unwrap_or_else(|e| panic!("{e}"))
}

pub fn all_finite(states: &[ParticleState]) -> bool {
    states.iter().all(|s| {
        [s.x, s.y, s.vx, s.vy, s.x_unwrapped]
            .iter()
            .all(|v| v.is_finite())
    })
}

/// Minimum-image x separation from i to j.
pub fn separation_x(a: &ParticleState, b: &ParticleState, width: f64, periodic: bool) -> f64 {
    let mut dx = b.x - a.x;
    if periodic {
        dx -= width * (dx / width).round();
    }
    dx
}

/// Every overlapping pair (i < j) with its overlap δ = |r_ij| - (d_i + d_j)/2 < 0. O(N²).
pub fn pair_overlaps(
    states: &[ParticleState],
    width: f64,
    periodic: bool,
) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::new();
    for i in 0..states.len() {
        for j in i + 1..states.len() {
            let dx = separation_x(&states[i], &states[j], width, periodic);
            let dy = states[j].y - states[i].y;
            let reach = 0.5 * (states[i].diameter + states[j].diameter);
            if dx * dx + dy * dy < reach * reach {
                out.push((i, j, (dx * dx + dy * dy).sqrt() - reach));
            }
        }
    }
    out
}

/// The boundaries of a scene as the engine sees them (docs/model.md §2: a virtual disk of d0 on
/// each line): overlaps δ < 0 with the plate, the walls and the lid, per particle.
#[derive(Debug, Clone, Copy)]
pub struct Boundaries {
    pub width: f64,
    pub walls: bool,
    pub lid: Option<f64>,
}

impl Boundaries {
    pub fn of(scene: &Scene) -> Boundaries {
        Boundaries {
            width: scene.width(),
            walls: scene.container.sides == msgs::scene::Sides::Walls,
            lid: scene.container.lid_height_d0.map(|h| h * scene.d0()),
        }
    }

    /// The boundaries a simulation runs with.
    pub fn of_sim(sim: &Simulation) -> Boundaries {
        let physics = &sim.parameters().physics;
        Boundaries {
            width: physics.width,
            walls: physics.sides == msgs::scene::Sides::Walls,
            lid: physics.lid,
        }
    }

    /// Overlaps (δ < 0) of particle `s` with every boundary it touches, plate first.
    pub fn overlaps(&self, s: &ParticleState, header: &StepHeader) -> Vec<f64> {
        let reach = 0.5 * (s.diameter + D0);
        let mut out = Vec::new();
        let gaps = [
            Some(s.y - header.plate_height(s.x, self.width)),
            self.walls.then_some(s.x),
            self.walls.then_some(self.width - s.x),
            self.lid.map(|h| h - s.y),
        ];
        for gap in gaps.into_iter().flatten() {
            if gap < reach {
                out.push(gap - reach);
            }
        }
        out
    }

    /// Overlap with the plate alone (δ < 0), if touching.
    pub fn plate_overlap(&self, s: &ParticleState, header: &StepHeader) -> Option<f64> {
        let reach = 0.5 * (s.diameter + D0);
        let gap = s.y - header.plate_height(s.x, self.width);
        (gap < reach).then_some(gap - reach)
    }
}

/// Total mechanical energy of a monodisperse (unit-mass) bed without gravity:
/// Σ ½ v² + Σ_contacts ½ Y δ² (pairs and boundaries), m²/s². With equal masses the
/// mass-normalised laws of docs/model.md §1 derive from this potential.
pub fn elastic_energy(sim: &Simulation) -> f64 {
    let states = sim.states();
    let y = sim.physics().stiffness;
    let b = Boundaries::of_sim(sim);
    let header = sim.header();
    let periodic = !b.walls;
    let kinetic: f64 = states
        .iter()
        .map(|s| 0.5 * (s.vx * s.vx + s.vy * s.vy))
        .sum();
    let pairs: f64 = pair_overlaps(&states, b.width, periodic)
        .iter()
        .map(|(_, _, d)| 0.5 * y * d * d)
        .sum();
    let walls: f64 = states
        .iter()
        .flat_map(|s| b.overlaps(s, &header))
        .map(|d| 0.5 * y * d * d)
        .sum();
    kinetic + pairs + walls
}

/// Whether any pair or boundary contact is active.
pub fn any_contact(sim: &Simulation) -> bool {
    let states = sim.states();
    let b = Boundaries::of_sim(sim);
    let header = sim.header();
    !pair_overlaps(&states, b.width, !b.walls).is_empty()
        || states.iter().any(|s| !b.overlaps(s, &header).is_empty())
}

/// Σ over particles of the plate's acceleration on them (elastic + dashpot, docs/model.md §1 and §2):
/// the plate force on the bed in units of a d0 disk's mass (N g at rest, monodisperse).
pub fn plate_acceleration_sum(sim: &Simulation) -> f64 {
    let states = sim.states();
    let header = sim.header();
    let b = Boundaries::of_sim(sim);
    let p = sim.physics();
    let omega = std::f64::consts::TAU * header.frequency;
    states
        .iter()
        .filter_map(|s| {
            let d = b.plate_overlap(s, &header)?;
            let a_x = header.amplitude
                * (1.0 - header.modulation * (std::f64::consts::TAU * s.x / b.width).cos());
            let plate_v = a_x * omega * header.phase.cos();
            Some(-p.stiffness * d - p.normal_damping * (s.vy - plate_v))
        })
        .sum()
}

/// Accumulates the Eulerian v1 and v2 of docs/model.md §5 (periodic scenes): the mean vy of all
/// particle-samples with x ∈ [0.4L, 0.6L) and with x ∈ [0, 0.1L) ∪ [0.9L, L).
#[derive(Debug, Clone, Default)]
pub struct ConvectionMeter {
    centre: (f64, u64),
    edge: (f64, u64),
}

impl ConvectionMeter {
    pub fn sample(&mut self, states: &[ParticleState], width: f64) {
        for s in states {
            if s.x >= 0.4 * width && s.x < 0.6 * width {
                self.centre.0 += s.vy;
                self.centre.1 += 1;
            } else if s.x < 0.1 * width || s.x >= 0.9 * width {
                self.edge.0 += s.vy;
                self.edge.1 += 1;
            }
        }
    }

    /// (v1, v2), m/s.
    pub fn velocities(&self) -> (f64, f64) {
        (
            self.centre.0 / self.centre.1 as f64,
            self.edge.0 / self.edge.1 as f64,
        )
    }
}

/// Runs `scene` from its own initial condition for `relax` cycles, then measures v1 and v2 at
/// every step of `measure` cycles. Returns (v1, v2) in m/s.
pub fn convection(scene: &Scene, relax: u64, measure: u64) -> (f64, f64) {
    convection_windows(scene, relax, &[measure])[0]
}

/// As [`convection`], for several measuring windows that all start after `relax` cycles
/// (one run, as long as the longest window): (v1, v2) in m/s per window.
pub fn convection_windows(scene: &Scene, relax: u64, windows: &[u64]) -> Vec<(f64, f64)> {
    let mut sim = Simulation::new(scene).unwrap_or_else(|e| panic!("{e}"));
    let spc = scene.run.steps_per_cycle;
    sim.run(relax * spc).unwrap_or_else(|e| panic!("{e}"));
    let mut meters = vec![ConvectionMeter::default(); windows.len()];
    let width = scene.width();
    let longest = windows.iter().copied().max().unwrap_or(0);
    for k in 0..longest * spc {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        let states = sim.states();
        for (m, &w) in meters.iter_mut().zip(windows) {
            if k < w * spc {
                m.sample(&states, width);
            }
        }
    }
    meters.iter().map(|m| m.velocities()).collect()
}
