//! The engine: the paper's model, stepped in one process, with no knowledge of the bus.
//!
//! [`Simulation`] owns the state. At start-up the scene's set of effects picks one
//! specialised pair kernel and one fused per-particle pass (see [`params::Effects`]); the
//! step then runs with no branch or memory for effects the scene does not call for.

pub mod boundary;
#[cfg(test)]
mod candidates_tests;
pub mod checkpoint;
pub mod contact;
pub mod energy;
pub mod error;
pub mod from_file;
pub mod grid;
pub mod integrate;
#[cfg(target_arch = "x86_64")]
mod lanes;
#[cfg(test)]
mod moved_bound_tests;
pub mod neighbours;
pub mod par;
pub mod params;
pub mod particles;
pub mod phase_timers;
pub mod plate;
pub mod reorder;
pub mod stability;
pub mod states;
#[cfg(test)]
mod threads_tests;

use std::mem::MaybeUninit;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use crossbeam::utils::CachePadded;

use boundary::{BoundaryCandidates, BoundaryLaw};
use contact::{select_pair_kernel, PairKernel, PairLaw};
use energy::{EnergyLedger, EnergyState};
pub use error::{DriveError, EngineError};
use grid::CellGrid;
use integrate::{
    select_passes, Drift, Gear, GearCorrect, GearRaw, HalfStepRing, PassReport, RingRaw,
    StepConsts, Verlet, VerletKick, VerletRaw,
};
use msgs::scene::{IntegratorKind, Scene};
use msgs::{ParticleState, StepHeader};
use neighbours::NeighbourList;
use par::{PhaseMarks, Pool};
pub use params::{Effects, Physics};
use particles::Particles;
use phase_timers::Phase;
use plate::Plate;
use reorder::Reorder;
pub use stability::StepBound;

/// Knobs that do not change the physics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Run every effect through the general kernel (to measure what specialisation saves).
    pub general_kernels: bool,
    /// Skin of the neighbour list in d0: larger means fewer rebuilds but more listed pairs.
    pub skin_d0: f64,
    /// Steps between checkpoints used to report the last finite state after a NaN.
    pub checkpoint_every: u64,
    /// Keep the energy ledger (plate work, dissipation): one extra pass over the pairs per step.
    pub energy_ledger: bool,
    /// Threads that share the step (vertical strips of the bed; a persistent pool). 1 runs
    /// on the caller's thread alone. Results are deterministic for a given count; with more
    /// than one, pair forces are summed in another order than with one (same physics,
    /// different last bits). A box fewer than 2·threads cell columns wide, or with fewer
    /// than 1024 particles per thread, runs on one.
    pub threads: usize,
    /// Use the AVX2 versions of the per-particle passes where the CPU has them: the same
    /// bits, four particles per instruction instead of two. Off to measure what they gain.
    pub simd: bool,
    /// Keep Verlet's half-step velocities, between a particle's drift and its kick, in a
    /// small ring per thread instead of arrays as long as the state (see
    /// [`integrate::VerletRaw`]): the same bits, 16 bytes per particle-step less memory
    /// traffic. Off to measure what it saves.
    pub half_step_ring: bool,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            general_kernels: false,
            skin_d0: 0.1,
            checkpoint_every: 1024,
            energy_ledger: false,
            threads: 1,
            simd: true,
            half_step_ring: true,
        }
    }
}

/// A drive change that was accepted: the first step whose header carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveChange {
    pub effective_step: u64,
}

/// The per-integrator state and its selected final pass. (One per simulation and never
/// moved in the step, so the size of the Gear variant does not matter.)
#[derive(Clone)]
#[allow(clippy::large_enum_variant)]
enum Stepper {
    Verlet(Verlet, Drift<VerletRaw>, VerletKick),
    Gear(Gear, Drift<GearRaw>, GearCorrect),
}

/// Everything that changes from step to step: what a checkpoint holds.
#[derive(Clone)]
struct Dynamic {
    particles: Particles,
    stepper: Stepper,
    plate: Plate,
    step: u64,
    pair_law: PairLaw,
    boundary_law: BoundaryLaw,
    neighbours: NeighbourList,
    ledger: Option<EnergyLedger>,
    /// How the list's particles are cut into strips for threads (made with the list).
    strips: Strips,
    /// Whether the next step's drift or predictor takes a particle more than half the skin
    /// from the list build (found by the final pass), so that the step must rebuild first.
    rebuild_due: bool,
    /// The particles that can touch a boundary before the next rebuild (made with the list).
    near: BoundaryCandidates,
}

/// The step's cut of the particles (in list order) into chunks.
#[derive(Clone, Debug, Default)]
struct Strips {
    /// Chunk k is particles `bounds[k]..bounds[k + 1]`, whole cell columns; thread t owns
    /// chunks 2t and 2t + 1. One chunk when running on one thread.
    bounds: Vec<usize>,
    /// `bounds[k]..heads[k]`: the particles of chunk k that pairs listed under an earlier
    /// chunk (or, for chunk 0, across the periodic seam) write to. An even chunk's head is
    /// finished only after phase B.
    heads: Vec<usize>,
    /// Largest j − i over the listed pairs (seam pairs aside): the pairs of particle i read
    /// and write particles up to i + lead.
    lead: usize,
}

/// One run of the paper's model.
pub struct Simulation {
    scene: Scene,
    physics: Physics,
    effects: Effects,
    options: SimOptions,
    scene_id: u64,
    pair_kernel: PairKernel,
    grid: CellGrid,
    now: Dynamic,
    checkpoint: Option<Dynamic>,
    warnings: Vec<String>,
    /// Spare buffers of the spatial sort at each list build.
    reorder: Reorder,
    perm: Vec<u32>,
    pool: Pool,
    /// Cell columns of each thread's strip, for the parallel neighbour-list build.
    col_bounds: Vec<usize>,
    /// Per-thread results of a step (a particle will be too far from the list build;
    /// finiteness), each in its own cache lines: side by side, the two threads' stores
    /// would move one line between the cores every sweep.
    reports: Vec<CachePadded<ThreadReport>>,
    /// Each thread's phases A and B of the current multi-threaded sweep, done.
    phase_a: PhaseMarks,
    phase_b: PhaseMarks,
    /// Sweeps so far: the epoch a multi-threaded sweep's phase marks carry.
    sweeps: u64,
    /// Each thread's ring of Verlet half-step velocities (see [`VerletRaw`]), and raw
    /// views of them for the step.
    rings: Vec<HalfStepRing>,
    ring_raws: Vec<RingRaw>,
}

impl std::fmt::Debug for Simulation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulation")
            .field("scene", &self.scene.scene.name)
            .field("step", &self.now.step)
            .field("effects", &self.effects)
            .finish()
    }
}

impl Simulation {
    /// Builds the initial condition and checks the step; refuses an unstable scene.
    pub fn new(scene: &Scene) -> Result<Simulation, EngineError> {
        Simulation::with_options(scene, SimOptions::default())
    }

    pub fn with_options(scene: &Scene, options: SimOptions) -> Result<Simulation, EngineError> {
        if let Some(path) = &scene.initial.from_file {
            let states = from_file::read(scene, path).map_err(EngineError::Initial)?;
            return Simulation::with_particles(scene, options, &states);
        }
        Simulation::build(scene, options, None)
    }

    /// Starts from given states (id order) instead of the scene's initial condition: for
    /// tests of single contacts and for restarting from a recorded state. `diameter`, `x`,
    /// `y`, `vx`, `vy` are used (unequal diameters switch on per-particle radii); `x_unwrapped` sets the seam crossings of periodic scenes.
    pub fn with_particles(
        scene: &Scene,
        options: SimOptions,
        states: &[ParticleState],
    ) -> Result<Simulation, EngineError> {
        if states.len() as u64 != scene.particles.count {
            return Err(EngineError::Initial(format!(
                "{} states given for particles.count = {}",
                states.len(),
                scene.particles.count
            )));
        }
        if let Some((i, _)) = states.iter().enumerate().find(|(_, s)| {
            ![s.x, s.y, s.vx, s.vy, s.diameter, s.x_unwrapped]
                .iter()
                .all(|v| v.is_finite())
                || s.diameter <= 0.0
        }) {
            return Err(EngineError::Initial(format!(
                "state of particle {i} is not finite or has diameter ≤ 0"
            )));
        }
        Simulation::build(scene, options, Some(states))
    }

    fn build(
        scene: &Scene,
        options: SimOptions,
        given: Option<&[ParticleState]>,
    ) -> Result<Simulation, EngineError> {
        let mut physics = Physics::from_scene(scene);
        if let Some(g) = given {
            // The cell size must cover the largest given disk.
            physics.d_max = g.iter().map(|s| s.diameter).fold(physics.d_max, f64::max);
        }
        let n = scene.particles.count as usize;
        let bound = StepBound::of(&physics, n, physics.shear_damping);
        if !bound.admits(physics.dt) && !scene.run.skip_stability_check {
            return Err(unstable(
                &bound,
                scene,
                physics.dt,
                scene.plate.frequency_hz,
            ));
        }
        let mut warnings = Vec::new();
        warnings.extend(stability::accuracy_warning(&physics));
        let scene_effects = Effects::of(scene, &physics);
        let mut effects = if options.general_kernels {
            scene_effects.general()
        } else {
            scene_effects
        };
        // Given states with unequal diameters need per-particle radii whatever w says.
        if given.is_some_and(|g| g.iter().any(|s| s.diameter != physics.d0)) {
            effects.polydisperse = true;
        }
        let mut particles =
            particles::initial_particles(scene, effects.polydisperse, effects.periodic)
                .map_err(EngineError::Initial)?;
        if effects.polydisperse && particles.radius.is_empty() {
            particles.radius = vec![particles.radius0; n];
        }
        if let Some(states) = given {
            for (i, s) in states.iter().enumerate() {
                particles.x[i] = s.x;
                particles.y[i] = s.y;
                particles.vx[i] = s.vx;
                particles.vy[i] = s.vy;
                if effects.polydisperse {
                    particles.radius[i] = s.diameter / 2.0;
                }
                if effects.periodic {
                    particles.wraps[i] = ((s.x_unwrapped - s.x) / physics.width).round() as i32;
                }
            }
        }
        let plate = Plate::new(
            scene.plate.frequency_hz,
            scene.amplitude(),
            scene.plate.modulation,
            scene.plate.initial_phase_rad,
        );
        let pair_law = PairLaw {
            stiffness: physics.stiffness,
            normal_damping: physics.normal_damping,
            shear_damping: physics.shear_damping,
            clip_attraction: physics.clip_attraction,
            width: physics.width,
        };
        let boundary_law = BoundaryLaw {
            stiffness: physics.stiffness,
            normal_damping: physics.normal_damping,
            plate_shear: if physics.plate_shear {
                physics.shear_damping
            } else {
                0.0
            },
            wall_shear: if physics.wall_shear {
                physics.shear_damping
            } else {
                0.0
            },
            gravity: physics.gravity,
            virtual_radius: physics.d0 / 2.0,
            width: physics.width,
            lid: physics.lid.unwrap_or(f64::INFINITY),
            clip_attraction: physics.clip_attraction,
        };
        let e = effects;
        let pair_kernel = select_pair_kernel(
            e.normal_damping,
            e.pair_shear,
            e.polydisperse,
            e.periodic,
            options.simd,
        );
        let flags = [
            !e.periodic,
            e.wall_shear,
            e.plate_shear,
            e.gravity,
            e.normal_damping,
            e.lid,
        ];
        let passes = select_passes(flags, options.simd);
        let kick = passes.verlet_kick;
        let skin = options.skin_d0 * physics.d0;
        let mut grid = CellGrid::new(physics.width, physics.d_max + skin, effects.periodic);
        grid.set_simd(options.simd);
        let mut sim = Simulation {
            scene_id: scene.id(),
            scene: scene.clone(),
            physics,
            effects,
            options,
            pair_kernel,
            grid,
            now: Dynamic {
                particles,
                stepper: Stepper::Verlet(Verlet::new(n), passes.verlet_drift, kick),
                plate,
                step: 0,
                pair_law,
                boundary_law,
                neighbours: NeighbourList::new(skin, options.simd),
                ledger: None,
                strips: Strips::default(),
                rebuild_due: true,
                near: BoundaryCandidates::default(),
            },
            checkpoint: None,
            warnings,
            reorder: Reorder::default(),
            perm: Vec::new(),
            pool: Pool::new(options.threads),
            col_bounds: Vec::new(),
            reports: (0..options.threads.max(1))
                .map(|_| CachePadded::new(ThreadReport::default()))
                .collect(),
            phase_a: PhaseMarks::new(options.threads),
            phase_b: PhaseMarks::new(options.threads),
            sweeps: 0,
            rings: vec![HalfStepRing::default(); options.threads.max(1)],
            ring_raws: Vec::with_capacity(options.threads.max(1)),
        };
        sim.rebuild_neighbours();
        sim.mark_boundary_candidates();
        // a(0): the Verlet pass with h = 0 adds boundaries to the pair accelerations and
        // leaves velocities as they are.
        let d = &mut sim.now;
        d.particles.ax.fill(0.0);
        d.particles.ay.fill(0.0);
        let raw = d.particles.raw();
        (sim.pair_kernel)(&d.pair_law, &d.neighbours, &raw, 0, n);
        let mut at_rest = Verlet {
            vhx: d.particles.vx.clone(),
            vhy: d.particles.vy.clone(),
        };
        let plate_now = d.plate.now(sim.physics.width);
        let consts = StepConsts {
            h: 0.0,
            ..sim.step_consts()
        };
        let d = &mut sim.now;
        // SAFETY: one thread; `raw` views `d.particles`, which is not otherwise touched.
        unsafe {
            kick(
                &at_rest.raw(),
                &raw,
                &d.boundary_law,
                &plate_now,
                &consts,
                &d.neighbours,
                &d.near.near,
                0,
                n,
            )
        };
        if sim.physics.integrator == IntegratorKind::Gear5 {
            let gear = Gear::start(&d.particles, sim.physics.dt);
            // Cleared for the first pair kernel, as every corrector leaves them.
            d.particles.ax.fill(0.0);
            d.particles.ay.fill(0.0);
            d.stepper = Stepper::Gear(gear, passes.gear_predict, passes.gear_correct);
        }
        if options.energy_ledger {
            let view = sim.energy_view();
            let ledger = EnergyLedger::open(view.state(), view.powers());
            sim.now.ledger = Some(ledger);
        }
        Ok(sim)
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    pub fn physics(&self) -> &Physics {
        &self.physics
    }

    /// The effects the step was specialised for.
    pub fn effects(&self) -> Effects {
        self.effects
    }

    /// Advice that does not stop the run (e.g. a coarsely resolved contact).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    pub fn steps(&self) -> u64 {
        self.now.step
    }

    pub fn time_step(&self) -> f64 {
        self.physics.dt
    }

    pub fn particle_count(&self) -> usize {
        self.now.particles.len()
    }

    /// The plate as it is now (phase, f, A0, B, pending change).
    pub fn plate(&self) -> &Plate {
        &self.now.plate
    }

    /// One step of dt. A NaN or infinity rolls the state back to the last finite step and
    /// reports it; nothing non-finite is ever visible through [`Simulation::states`].
    pub fn step(&mut self) -> Result<(), EngineError> {
        if self.now.step.is_multiple_of(self.options.checkpoint_every) {
            match &mut self.checkpoint {
                Some(c) => c.clone_from(&self.now),
                None => self.checkpoint = Some(self.now.clone()),
            }
        }
        if self.advance() {
            Ok(())
        } else {
            Err(self.roll_back())
        }
    }

    /// Runs `n` steps, stopping at the first error.
    pub fn run(&mut self, n: u64) -> Result<(), EngineError> {
        for _ in 0..n {
            self.step()?;
        }
        Ok(())
    }

    /// The step itself; says whether every position and velocity is finite after it.
    ///
    /// The final pass of each step predicts where the next drift (or predictor) puts every
    /// particle, so the step knows beforehand whether the neighbour list will need a
    /// rebuild. If not (all but one step in tens), the step is a single sweep: drift a block
    /// ahead, pair forces of a block, the final pass on it, the data still in L2. If so, it
    /// drifts, rebuilds at the drifted positions (as a check after the drift would) and then
    /// sweeps. On several threads each owns a strip of two chunks (see [`Strips`]) and the
    /// sweep is one fork-join: phase A sweeps the even chunk, phase B the odd one once the
    /// next strip's phase A is done, then the even chunk's head once the previous strip's
    /// phase B is (waits between neighbours, not barriers of all threads).
    fn advance(&mut self) -> bool {
        let h = self.physics.dt;
        if let Stepper::Gear(g, ..) = &mut self.now.stepper {
            g.take_prediction(&mut self.now.particles);
        }
        self.now.plate.advance(h);
        // A drive change that raised the plate's top makes the boundary candidates stale.
        let rebuild = self.now.rebuild_due || self.now.plate.top() > self.now.near.plate_top;
        if rebuild {
            let (p, pass) = self.raws();
            let sweep = self.sweep_with(p, pass);
            let b = &self.now.strips.bounds;
            let tn = b.len() / 2;
            if tn <= 1 {
                // SAFETY (every call on a `Sweep`): one thread, or thread t alone in its
                // strip, as the strips guarantee; see `Sweep`.
                unsafe { sweep.drift(0, b[b.len() - 1]) };
            } else {
                self.pool.run(&|t| {
                    if t < tn {
                        unsafe { sweep.drift(b[2 * t], b[2 * t + 2]) };
                    }
                });
            }
            let clock = phase_timers::start();
            self.rebuild_neighbours();
            let candidates = phase_timers::start();
            self.mark_boundary_candidates();
            phase_timers::stop(candidates, Phase::Candidates);
            phase_timers::stop(clock, Phase::Rebuild);
        }
        let clock = phase_timers::start();
        self.sweeps += 1;
        let epoch = self.sweeps;
        // Without a rebuild, half-step velocities live in the threads' rings.
        let rings = !rebuild && self.size_rings();
        let (p, pass) = self.raws();
        let sweep = self.sweep_with(p, pass);
        let strips = &self.now.strips;
        let (b, heads) = (&strips.bounds[..], &strips.heads[..]);
        let tn = b.len() / 2;
        let report = if tn <= 1 {
            let n = b[b.len() - 1];
            let mut drifted = if rebuild { n } else { 0 };
            let sweep = if rings {
                sweep.on_ring(0, heads[0], 0)
            } else {
                sweep
            };
            unsafe {
                let main = sweep.sweep(0, n, heads[0], &mut drifted, n);
                main.and(sweep.finish(0, heads[0]))
            }
        } else {
            let reports = &self.reports[..];
            // Thread t's odd chunk writes into the next strip's even head (across the
            // periodic seam, the last strip's into strip 0's), so its phase B waits for that
            // strip's phase A, and that strip's head waits for t's phase B: every particle
            // sees the same operations in the same order as with a fork-join per phase.
            let periodic = self.effects.periodic;
            let next = |t: usize| (t + 1 < tn || periodic).then_some((t + 1) % tn);
            let prev = |t: usize| (t > 0 || periodic).then_some((t + tn - 1) % tn);
            let (marks_a, marks_b) = (&self.phase_a, &self.phase_b);
            self.pool.run(&|t| {
                if t >= tn {
                    return;
                }
                let (lo, mid, hi) = (b[2 * t], b[2 * t + 1], b[2 * t + 2]);
                let sweep = if rings {
                    sweep.on_ring(t, heads[2 * t], lo)
                } else {
                    sweep.clone()
                };
                // Both marks are armed first: a panic in phase A must release the neighbour
                // waiting for phase B as well.
                let done_a = marks_a.mark_when_dropped(t, epoch);
                let done_b = marks_b.mark_when_dropped(t, epoch);
                let [even, odd, head, wait] = if t == 0 {
                    [
                        Phase::Thread0Even,
                        Phase::Thread0Odd,
                        Phase::Thread0Head,
                        Phase::Thread0Wait,
                    ]
                } else {
                    [
                        Phase::Thread1Even,
                        Phase::Thread1Odd,
                        Phase::Thread1Head,
                        Phase::Thread1Wait,
                    ]
                };
                let mut clock = phase_timers::start();
                // Phase A: the even chunk, drifting as far ahead as its pairs need (the odd
                // chunk is this thread's alone: its drift goes on in phase B).
                let mut drifted = if rebuild { hi } else { lo };
                let mut report = unsafe { sweep.sweep(lo, mid, heads[2 * t], &mut drifted, hi) };
                drop(done_a);
                clock.lap(even);
                // Phase B: the odd chunk, once the next strip's head is swept.
                if let Some(u) = next(t) {
                    marks_a.wait_for(u, epoch);
                }
                clock.lap(wait);
                report = report.and(unsafe { sweep.sweep(mid, hi, mid, &mut drifted, hi) });
                drop(done_b);
                clock.lap(odd);
                // The even chunk's head, complete once the previous strip's phase B is.
                if let Some(u) = prev(t) {
                    marks_b.wait_for(u, epoch);
                }
                clock.lap(wait);
                let r = unsafe { sweep.finish(lo, heads[2 * t]) };
                reports[t].set(report.and(r));
                clock.lap(head);
            });
            reports[..tn]
                .iter()
                .fold(PassReport::CLEAN, |all, r| all.and(r.get()))
        };
        let swept = if rebuild {
            Phase::SweepAfterRebuild
        } else {
            Phase::Sweep
        };
        phase_timers::stop(clock, swept);
        self.now.rebuild_due = report.far;
        self.now.neighbours.moved = report.moved;
        self.now.step += 1;
        if let Some(mut ledger) = self.now.ledger.take() {
            ledger.step(h, &self.energy_view());
            self.now.ledger = Some(ledger);
        }
        report.finite
    }

    /// Raw views of the state for the passes of a step.
    fn raws(&mut self) -> (particles::ParticlesRaw, Pass) {
        let d = &mut self.now;
        let pass = match &mut d.stepper {
            Stepper::Verlet(v, drift, kick) => Pass::Verlet(v.raw(), *drift, *kick),
            Stepper::Gear(g, predict, correct) => Pass::Gear(g.raw(), *predict, *correct),
        };
        (d.particles.raw(), pass)
    }

    /// Sizes each thread's ring of half-step velocities for the strips and lead of the
    /// current list (a no-op but after a build that changed them, or a roll-back), and
    /// takes raw views of them; false if this run uses none (Gear, or strips too short
    /// for a ring to pay).
    fn size_rings(&mut self) -> bool {
        if !self.options.half_step_ring || !matches!(self.now.stepper, Stepper::Verlet(..)) {
            return false;
        }
        let strips = &self.now.strips;
        let b = &strips.bounds;
        let tn = (b.len() / 2).max(1);
        self.ring_raws.clear();
        let mut any = false;
        for (t, ring) in self.rings.iter_mut().enumerate().take(tn) {
            let len = b[(2 * t + 2).min(b.len() - 1)] - b[2 * t];
            ring.resize(HalfStepRing::slots_for(strips.lead, BLOCK, len));
            any |= !ring.is_empty();
            self.ring_raws.push(ring.raw());
        }
        any
    }

    /// What the passes of this step need, with the plate at t + h.
    fn sweep_with(&self, p: particles::ParticlesRaw, pass: Pass) -> Sweep<'_> {
        let d = &self.now;
        Sweep {
            p,
            pass,
            list: &d.neighbours,
            law: &d.pair_law,
            boundary: &d.boundary_law,
            plate: d.plate.now(self.physics.width),
            kernel: self.pair_kernel,
            consts: self.step_consts(),
            near: &d.near,
            lead: d.strips.lead,
            rings: &self.ring_raws,
        }
    }

    /// The constants of this run's final passes.
    fn step_consts(&self) -> StepConsts {
        StepConsts {
            h: self.physics.dt,
            gravity: self.now.boundary_law.gravity,
            width: self.physics.width,
            trigger: self.now.neighbours.trigger(),
            moved: self.now.neighbours.moved,
        }
    }

    /// Lists the particles that can touch a boundary before the next rebuild, at the
    /// positions of the list build.
    fn mark_boundary_candidates(&mut self) {
        let d = &mut self.now;
        let p = &d.particles;
        let margin = d.neighbours.trigger().sqrt();
        d.near.rebuild(
            &d.boundary_law,
            d.plate.top(),
            !self.effects.periodic,
            margin,
            &d.neighbours.x_build,
            &d.neighbours.y_build,
            |i| p.radius_of(i),
        );
    }

    fn energy_view(&self) -> energy::View<'_> {
        let d = &self.now;
        energy::View {
            particles: &d.particles,
            neighbours: &d.neighbours,
            pair_law: &d.pair_law,
            boundary_law: &d.boundary_law,
            plate: d.plate.now(self.physics.width),
            d0: self.physics.d0,
            periodic: self.effects.periodic,
            near: &d.near.near,
            simd: self.options.simd,
        }
    }

    /// Kinetic, gravitational and elastic energy of the current state, m0·m²/s².
    pub fn energy(&self) -> EnergyState {
        self.energy_view().state()
    }

    /// Plate work and dissipation since the start, if [`SimOptions::energy_ledger`] is on.
    pub fn energy_ledger(&self) -> Option<&EnergyLedger> {
        self.now.ledger.as_ref()
    }

    /// Bins the particles, reorders every per-particle array by cell (so that neighbours sit
    /// close in memory) and lists the pairs within contact + skin.
    fn rebuild_neighbours(&mut self) {
        let mut clock = phase_timers::start();
        let d = &mut self.now;
        self.grid
            .rebuild_with(&d.particles.x, &d.particles.y, &self.pool);
        clock.lap(Phase::Grid);
        // The grid's order is scratch until the next rebuild: trade it for last time's perm.
        std::mem::swap(&mut self.perm, &mut self.grid.order);
        let perm = &self.perm;
        let mut plan = self.reorder.plan(perm, &self.pool);
        d.particles.permute(&mut plan);
        let mut apply = |v: &mut Vec<f64>| plan.apply(v);
        match &mut d.stepper {
            Stepper::Gear(g, ..) => {
                for v in [
                    &mut g.r2x, &mut g.r3x, &mut g.r4x, &mut g.r5x, &mut g.r2y, &mut g.r3y,
                    &mut g.r4y, &mut g.r5y,
                ] {
                    apply(v);
                }
            }
            // Half-step velocities are live between the drift and the kick.
            Stepper::Verlet(v, ..) => {
                apply(&mut v.vhx);
                apply(&mut v.vhy);
            }
        }
        clock.lap(Phase::Permute);
        self.split_strips(None);
        let d = &mut self.now;
        let (width, list, grid, p, pool, cols) = (
            self.physics.width,
            &mut d.neighbours,
            &self.grid,
            &d.particles,
            &self.pool,
            &self.col_bounds[..],
        );
        match (self.effects.polydisperse, self.effects.periodic) {
            (true, true) => list.build_with::<true, true>(grid, p, width, pool, cols),
            (true, false) => list.build_with::<true, false>(grid, p, width, pool, cols),
            (false, true) => list.build_with::<false, true>(grid, p, width, pool, cols),
            (false, false) => list.build_with::<false, false>(grid, p, width, pool, cols),
        }
        clock.lap(Phase::List);
        // The sweep's chunks again, now by the work the list says they hold.
        if self.now.strips.bounds.len() > 2 {
            let start = std::mem::take(&mut self.now.neighbours.start);
            self.split_strips(Some(&start));
            self.now.neighbours.start = start;
        }
        let d = &mut self.now;
        d.strips.mark_heads(&d.neighbours);
        clock.lap(Phase::Strips);
    }

    /// Cuts the bed into 2·threads chunks of whole cell columns (one chunk if the box has
    /// too few columns) with about equal work: equal numbers of particles for the list
    /// build (`pair_start` None; it sets the list build's columns too), or, given the new
    /// list's `start`, equal particles + 1.5 × pairs for the step's sweep (a pair costs
    /// the pair kernel about 1.5 times what a particle costs the drift and the kick; with
    /// equal particle counts alone, `perf` found the calling thread spinning in the fork-join for
    /// 6.9 % of a two-thread run's samples, later in a run).
    fn split_strips(&mut self, pair_start: Option<&[u32]>) {
        let n = self.now.particles.len();
        let threads = self.pool.threads();
        let grid = &self.grid;
        let chunks = 2 * threads;
        let bounds = &mut self.now.strips.bounds;
        bounds.clear();
        // A fork-join costs microseconds (a whole time slice if a worker is descheduled):
        // below a few hundred particles per chunk one thread is faster.
        if threads == 1 || grid.cols < chunks || n < MIN_PER_CHUNK * chunks {
            bounds.extend([0, n]);
            self.col_bounds.clear();
            self.col_bounds.extend([0, grid.cols]);
            return;
        }
        // Work before particle index i (a column's first particle), in half-particles.
        let work = |i: usize| match pair_start {
            Some(start) => 2 * i + 3 * start[i] as usize,
            None => i,
        };
        let total = work(n);
        let mut cols = vec![0usize];
        for k in 1..chunks {
            let target = k * total / chunks;
            let prev = *cols.last().expect("starts with 0");
            // First column starting at or after the target, leaving a column per chunk.
            let mut c = prev + 1;
            while c < grid.cols - (chunks - k) && work(grid.column_start(c)) < target {
                c += 1;
            }
            cols.push(c);
        }
        cols.push(grid.cols);
        bounds.extend(cols.iter().map(|&c| grid.column_start(c)));
        if pair_start.is_none() {
            self.col_bounds.clear();
            self.col_bounds.extend(cols.iter().step_by(2));
        }
    }

    /// Bytes of per-particle state held for the step (particles and integrator): what the
    /// enabled effects cost in memory.
    pub fn state_bytes(&self) -> usize {
        let p = &self.now.particles;
        let f = std::mem::size_of::<f64>();
        let mut bytes = f
            * (p.x.len()
                + p.y.len()
                + p.vx.len()
                + p.vy.len()
                + p.ax.len()
                + p.ay.len()
                + p.radius.len());
        bytes +=
            std::mem::size_of::<i32>() * p.wraps.len() + std::mem::size_of::<u32>() * p.id.len();
        bytes += match &self.now.stepper {
            Stepper::Verlet(v, ..) => f * (v.vhx.len() + v.vhy.len()),
            Stepper::Gear(g, ..) => f * 12 * g.r2x.len(),
        };
        bytes
    }

    /// Threads the step runs on now: [`SimOptions::threads`], or fewer when the box is too
    /// narrow or holds too few particles per thread (see there).
    pub fn threads_in_use(&self) -> usize {
        (self.now.strips.bounds.len() / 2).max(1)
    }

    /// Slots of each thread's ring of half-step velocities (0: none) as the last step sized
    /// them, a diagnostic for tests and benchmarks.
    pub fn half_step_ring_slots(&self) -> Vec<usize> {
        self.rings.iter().map(HalfStepRing::len).collect()
    }

    /// Neighbour-list builds so far (each also reorders the arrays).
    pub fn neighbour_builds(&self) -> u64 {
        self.now.neighbours.builds
    }

    /// Pairs in the current neighbour list (each once), a diagnostic of what a step streams.
    pub fn listed_pairs(&self) -> usize {
        self.now.neighbours.partners.len()
    }

    /// Replays from the checkpoint to the last finite step, and says what went wrong.
    fn roll_back(&mut self) -> EngineError {
        let bad_step = self.now.step;
        let (index, bad) = (0..self.now.particles.len())
            .map(|i| (i, self.state_of(i)))
            .find(|(_, s)| ![s.x, s.y, s.vx, s.vy].iter().all(|v| v.is_finite()))
            .unwrap_or((0, self.state_of(0)));
        let particle = self.now.particles.id[index] as usize;
        let checkpoint = self
            .checkpoint
            .clone()
            .expect("a checkpoint is taken at step 0");
        self.now = checkpoint;
        while self.now.step + 1 < bad_step {
            self.advance();
        }
        let last_finite = self.states()[particle];
        EngineError::NonFinite {
            step: bad_step,
            particle,
            bad,
            last_finite_step: self.now.step,
            last_finite,
        }
    }

    fn state_of(&self, i: usize) -> ParticleState {
        let p = &self.now.particles;
        let wraps = if p.wraps.is_empty() {
            0.0
        } else {
            p.wraps[i] as f64
        };
        ParticleState {
            x: p.x[i],
            y: p.y[i],
            vx: p.vx[i],
            vy: p.vy[i],
            x_unwrapped: p.x[i] + wraps * self.physics.width,
            diameter: 2.0 * p.radius_of(i),
        }
    }

    /// Writes every particle's state in id order (`out.len()` must be N).
    pub fn write_states(&self, out: &mut [MaybeUninit<ParticleState>]) {
        states::write(
            &self.now.particles,
            self.physics.width,
            self.options.simd,
            out,
        );
    }

    /// FNV-1a over the bits of every particle's position, velocity and unwrapped x in id
    /// order: two runs that give the same value computed the same trajectory, bit for bit
    /// (what benchmarks print to show an optimisation kept the physics).
    pub fn state_checksum(&self) -> u64 {
        let mut h = 0xcbf2_9ce4_8422_2325_u64;
        for s in self.states() {
            for v in [s.x, s.y, s.vx, s.vy, s.x_unwrapped] {
                h = (h ^ v.to_bits()).wrapping_mul(0x0100_0000_01b3);
            }
        }
        h
    }

    /// Every particle's state in id order.
    pub fn states(&self) -> Vec<ParticleState> {
        let mut out = Vec::new();
        self.copy_states(&mut out);
        out
    }

    /// Every particle's state in id order into `out`, reusing its allocation.
    pub fn copy_states(&self, out: &mut Vec<ParticleState>) {
        let n = self.particle_count();
        out.clear();
        out.reserve(n);
        self.write_states(&mut out.spare_capacity_mut()[..n]);
        // SAFETY: `write_states` wrote all n slots: `id` is a permutation of 0..n (built as
        // 0..n and only ever permuted), so every slot below n was written exactly once.
        unsafe { out.set_len(n) };
    }

    /// The header of the current state (sequence 0: the publisher numbers samples).
    pub fn header(&self) -> StepHeader {
        let p = &self.now.plate;
        StepHeader {
            step: self.now.step,
            time: self.now.step as f64 * self.physics.dt,
            phase: p.phase,
            frequency: p.frequency,
            amplitude: p.amplitude,
            modulation: p.modulation,
            cycle: p.cycle(),
            sequence: 0,
            scene_id: self.scene_id,
            drive_revision: p.revision,
            particle_count: self.particle_count() as u64,
            time_step: self.physics.dt,
        }
    }

    /// Total kinetic energy Σ ½ m_i v_i², m_i = (d_i/d0)² (mass unit: a d0 disk), m²/s².
    pub fn kinetic_energy(&self) -> f64 {
        let p = &self.now.particles;
        let r0 = self.physics.d0 / 2.0;
        (0..p.len())
            .map(|i| {
                let m = (p.radius_of(i) / r0).powi(2);
                0.5 * m * (p.vx[i] * p.vx[i] + p.vy[i] * p.vy[i])
            })
            .sum()
    }

    /// Sets f (Hz) from the next step on; the phase carries on, so the plate does not jump.
    pub fn set_frequency(&mut self, hz: f64) -> Result<DriveChange, DriveError> {
        if !(hz.is_finite() && hz > 0.0 && hz <= 1e5) {
            return Err(DriveError::OutOfRange {
                what: "f",
                value: hz,
                allowed: "(0, 100000] Hz".into(),
            });
        }
        let shear = self
            .physics
            .shear_damping_times_frequency
            .map(|gf| gf / hz)
            .unwrap_or(self.physics.shear_damping);
        let bound = StepBound::of(&self.physics, self.particle_count(), shear);
        if !bound.admits(self.physics.dt) && !self.scene.run.skip_stability_check {
            return Err(DriveError::Unstable {
                what: "f",
                value: hz,
                reason: format!(
                    "γ_s = γ_s·f / f = {shear:.4e} s⁻¹ needs dt ≤ {:.3e} s ({}), the run has dt = {:.3e} s; \
                     restart with more run.steps_per_cycle",
                    bound.limit, bound.rule, self.physics.dt
                ),
            });
        }
        self.physics.shear_damping = shear;
        let d = &mut self.now;
        d.pair_law.shear_damping = shear;
        if self.physics.plate_shear {
            d.boundary_law.plate_shear = shear;
        }
        if self.physics.wall_shear {
            d.boundary_law.wall_shear = shear;
        }
        d.plate.frequency = hz;
        d.plate.revision += 1;
        Ok(DriveChange {
            effective_step: d.step + 1,
        })
    }

    /// Sets A0 (m); applied at the next zero of sin φ so that the plate position is continuous.
    pub fn set_amplitude(&mut self, a0: f64) -> Result<DriveChange, DriveError> {
        let max = 1e3 * self.physics.d0;
        if !(a0.is_finite() && (0.0..=max).contains(&a0)) {
            return Err(DriveError::OutOfRange {
                what: "A0",
                value: a0,
                allowed: format!("[0, {max}] m"),
            });
        }
        let b = self
            .now
            .plate
            .pending
            .map(|p| p.1)
            .unwrap_or(self.now.plate.modulation);
        Ok(self.schedule(a0, b))
    }

    /// Sets B; applied at the next zero of sin φ, as [`Simulation::set_amplitude`].
    pub fn set_modulation(&mut self, b: f64) -> Result<DriveChange, DriveError> {
        if !(b.is_finite() && (0.0..=1.0).contains(&b)) {
            return Err(DriveError::OutOfRange {
                what: "B",
                value: b,
                allowed: "[0, 1]".into(),
            });
        }
        let a = self
            .now
            .plate
            .pending
            .map(|p| p.0)
            .unwrap_or(self.now.plate.amplitude);
        Ok(self.schedule(a, b))
    }

    fn schedule(&mut self, a0: f64, b: f64) -> DriveChange {
        let plate = &mut self.now.plate;
        plate.pending = Some((a0, b));
        DriveChange {
            effective_step: self.now.step + plate.steps_to_next_zero(self.physics.dt),
        }
    }
}

impl Strips {
    /// Heads and lead of the list just built. One branch-free pass over the pairs finds the
    /// lead (the longest forward reach j − i) and the furthest partner across the periodic
    /// seam (j < i: into column 0, i.e. chunk 0); then only the last `lead` particles of
    /// each chunk can reach the next one, and only their pairs are looked at for its head.
    /// (A loop over particles with a branch per pair had mispredicted on nearly every
    /// particle: a few partners each, their number irregular.)
    fn mark_heads(&mut self, list: &NeighbourList) {
        let b = &self.bounds;
        let chunks = b.len() - 1;
        self.heads.clear();
        self.heads.extend_from_slice(&b[..chunks]);
        let (mut lead, mut seam) = (0u32, 0u32);
        for (&i, &j) in list.owners.iter().zip(&list.partners) {
            lead = lead.max(j.saturating_sub(i));
            seam = seam.max(if j < i { j + 1 } else { 0 });
        }
        let lead = lead as usize;
        debug_assert!(seam as usize <= b[1]);
        self.heads[0] = self.heads[0].max(seam as usize);
        for k in 0..chunks - 1 {
            let end = b[k + 1];
            let from = b[k].max(end.saturating_sub(lead));
            let (lo, hi) = (list.start[from] as usize, list.start[end] as usize);
            for (&i, &j) in list.owners[lo..hi].iter().zip(&list.partners[lo..hi]) {
                let j = j as usize;
                if j >= end {
                    debug_assert!(j > i as usize && k + 2 <= chunks && j < b[k + 2]);
                    self.heads[k + 1] = self.heads[k + 1].max(j + 1);
                }
            }
        }
        self.lead = lead;
    }
}

/// The final pass of the integrator, with its arrays.
#[derive(Clone, Copy)]
enum Pass {
    Verlet(VerletRaw, Drift<VerletRaw>, VerletKick),
    Gear(GearRaw, Drift<GearRaw>, GearCorrect),
}

/// Fewest particles per chunk for which the step uses more than one thread.
const MIN_PER_CHUNK: usize = 512;

/// Particles of a block: the pair kernel's and the final pass's unit of work. 8 KB per
/// array, so a block's data waits in L2 (not L1, as with the 256 of before) between its
/// passes, yet 1024 is faster: against 256, medians of per-round ratios over 5 rounds, N =
/// 10⁶ Verlet 0.91, Gear 0.78; 10⁵ 0.97, 0.85; 10⁴ 0.97, 0.96; two threads at 10⁴ 0.98, 0.97
/// (2048 about as fast, 128 and 64 slower). Part of it is the per-block work spread over
/// more particles (6 % fewer instructions at 10⁴); the rest, at large N, a memory effect
/// that the drift and kick alone on ten arrays do not show (`benches/stream_passes.c
/// -DBLOCK=`: the same at either size).
const BLOCK: usize = 1024;

/// The passes of one step over raw views of the state.
///
/// Safety of its methods: the caller guarantees that no two threads touch the same
/// particle at once: the ranges given to concurrent calls are the strips of [`Strips`]
/// (pairs of chunk k reach chunk k + 1 only), and a phase that reaches into a neighbour's
/// strip waits for the neighbour's phase that touches the same particles (see
/// [`Simulation::advance`]).
#[derive(Clone)]
struct Sweep<'a> {
    p: particles::ParticlesRaw,
    pass: Pass,
    list: &'a NeighbourList,
    law: &'a PairLaw,
    boundary: &'a BoundaryLaw,
    plate: plate::PlateNow,
    kernel: PairKernel,
    consts: StepConsts,
    near: &'a BoundaryCandidates,
    lead: usize,
    /// The threads' rings of half-step velocities, for [`Sweep::on_ring`].
    rings: &'a [RingRaw],
}

impl Sweep<'_> {
    /// This sweep for thread t, whose strip starts at `base`, which keeps the half-step
    /// velocities of its particles from `from` on in its ring (Verlet; as it is for Gear,
    /// or if t has no ring).
    fn on_ring(&self, t: usize, from: usize, base: usize) -> Self {
        let mut s = self.clone();
        if let (Pass::Verlet(v, ..), Some(&ring)) = (&mut s.pass, self.rings.get(t)) {
            *v = v.with_ring(ring, from, base);
        }
        s
    }

    /// Drift or predict particles `lo..hi` (Verlet's in pieces whose half-step
    /// velocities are contiguous, see [`VerletRaw::piece`]).
    unsafe fn drift(&self, lo: usize, hi: usize) {
        let (p, h, w) = (&self.p, self.consts.h, self.consts.width);
        unsafe {
            match &self.pass {
                Pass::Verlet(v, drift, _) => {
                    let mut a = lo;
                    while a < hi {
                        let (b, piece) = v.piece(a, hi);
                        drift(&piece, p, h, w, a, b);
                        a = b;
                    }
                }
                Pass::Gear(g, predict, _) => predict(g, p, h, w, lo, hi),
            };
        }
    }

    /// The final pass (boundaries, gravity, update) on particles `lo..hi`.
    unsafe fn finish(&self, lo: usize, hi: usize) -> PassReport {
        if lo >= hi {
            return PassReport::CLEAN;
        }
        let (p, b, plate, k, list) = (&self.p, self.boundary, &self.plate, &self.consts, self.list);
        unsafe {
            match &self.pass {
                Pass::Verlet(v, _, kick) => {
                    let mut report = PassReport::CLEAN;
                    let mut a = lo;
                    while a < hi {
                        let (e, piece) = v.piece(a, hi);
                        let near = self.near.within(a, e);
                        report = report.and(kick(&piece, p, b, plate, k, list, near, a, e));
                        a = e;
                    }
                    report
                }
                Pass::Gear(g, _, correct) => {
                    let near = self.near.within(lo, hi);
                    correct(g, p, b, plate, k, list, near, lo, hi)
                }
            }
        }
    }

    /// Pair forces of the pairs listed under `lo..hi` and the final pass on
    /// `max(lo, head)..hi`, block by block, drifting ahead of them from `*drifted` up to
    /// `drift_end` (pairs under i touch particles up to i + lead, which must have been
    /// drifted, and had their accelerations cleared, first).
    unsafe fn sweep(
        &self,
        lo: usize,
        hi: usize,
        head: usize,
        drifted: &mut usize,
        drift_end: usize,
    ) -> PassReport {
        let mut report = PassReport::CLEAN;
        let mut s = lo;
        while s < hi {
            let e = (s + BLOCK).min(hi);
            let need = (e + self.lead + 1).min(drift_end);
            let mut clock = phase_timers::start();
            if *drifted < need {
                // At least a block, but no further ahead than the pairs need: what is
                // drifted waits in cache for its kick (drifting whole blocks ahead instead,
                // which would keep the ring's ranges from straddling its end, cost 2-8 %).
                let to = need.max((*drifted + BLOCK).min(drift_end));
                unsafe { self.drift(*drifted, to) };
                *drifted = to;
                clock.lap(Phase::BlockDrift);
            }
            (self.kernel)(self.law, self.list, &self.p, s, e);
            clock.lap(Phase::BlockPairs);
            // A particle's ring slot must still hold its half-step velocity at its kick:
            // the drift ahead may not have come round to it (see `HalfStepRing::slots_for`).
            if let Pass::Verlet(v, ..) = &self.pass {
                assert!(
                    *drifted <= s.max(head) + v.ring_slots(),
                    "half-step ring overrun"
                );
            }
            report = report.and(unsafe { self.finish(s.max(head), e) });
            phase_timers::stop(clock, Phase::BlockFinal);
            s = e;
        }
        report
    }
}

/// One thread's [`PassReport`] of a multi-threaded sweep, for the caller. Relaxed
/// accesses suffice: the pool's join orders the worker's store before the caller's load.
#[derive(Debug)]
struct ThreadReport {
    finite: AtomicBool,
    far: AtomicBool,
    /// The bits of `PassReport::moved`.
    moved: AtomicU64,
}

impl Default for ThreadReport {
    fn default() -> Self {
        ThreadReport {
            finite: AtomicBool::new(true),
            far: AtomicBool::new(false),
            moved: AtomicU64::new(0),
        }
    }
}

impl ThreadReport {
    fn set(&self, r: PassReport) {
        self.finite.store(r.finite, Ordering::Relaxed);
        self.far.store(r.far, Ordering::Relaxed);
        self.moved.store(r.moved.to_bits(), Ordering::Relaxed);
    }

    fn get(&self) -> PassReport {
        PassReport {
            finite: self.finite.load(Ordering::Relaxed),
            far: self.far.load(Ordering::Relaxed),
            moved: f64::from_bits(self.moved.load(Ordering::Relaxed)),
        }
    }
}

fn unstable(bound: &StepBound, scene: &Scene, dt: f64, f: f64) -> EngineError {
    EngineError::Unstable {
        integrator: bound.integrator.to_string(),
        dt,
        bound: bound.limit,
        rule: bound.rule.to_string(),
        omega_max: bound.omega_max,
        c_max: bound.c_max,
        steps_per_cycle: scene.run.steps_per_cycle,
        min_steps_per_cycle: bound.min_steps_per_cycle(f),
    }
}
