//! The engine: the paper's model, stepped in one process, with no knowledge of the bus.
//!
//! [`Simulation`] owns the state. At start-up the scene's set of effects picks one
//! specialised pair kernel and one fused per-particle pass (see [`params::Effects`]); the
//! step then runs with no branch or memory for effects the scene does not call for.
//!
//! Every `unsafe` block says why it is sound (`// SAFETY:`), and holds as few unsafe
//! operations as it can: with value intrinsics safe inside `#[target_feature]` functions
//! (Rust 1.87), what stays unsafe is the loads, stores and gathers, and the calls that
//! rely on a promise.
#![deny(clippy::undocumented_unsafe_blocks)]
#![warn(clippy::multiple_unsafe_ops_per_block)]

pub(crate) mod boundary;
#[cfg(test)]
mod candidates_tests;
pub(crate) mod checkpoint;
pub use checkpoint::ResumeError;
pub(crate) mod contact;
pub(crate) mod energy;
pub(crate) mod error;
pub(crate) mod friction;
pub(crate) mod from_file;
pub(crate) mod grid;
pub(crate) mod integrate;
mod lanes;
#[cfg(test)]
mod moved_bound_tests;
pub(crate) mod neighbours;
pub(crate) mod par;
pub(crate) mod params;
pub(crate) mod particles;
pub(crate) mod phase_timers;
pub(crate) mod plate;
pub(crate) mod reorder;
pub(crate) mod stability;
pub(crate) mod states;
mod sweep;
#[cfg(test)]
mod threads_tests;

use std::mem::MaybeUninit;

use boundary::{BoundaryCandidates, BoundaryLaw};
use contact::{select_pair_kernel, PairKernel, PairLaw};
pub use energy::{EnergyLedger, EnergyState};
pub use error::{DriveError, EngineError, InitialError};
pub use friction::energy::{FrictionEnergy, FrictionLedger};
use grid::CellGrid;
use integrate::{
    select_passes, Gear, GearCorrect, GearPredict, HalfStepRing, RingRaw, StepConsts, Verlet,
    VerletDrift, VerletKick,
};
use msgs::scene::{IntegratorKind, Scene};
use msgs::{ParticleState, RotationState, StepHeader};
use neighbours::NeighbourList;
pub use params::{Bed, Drive, Effects, Parameters, Physics};
use particles::Particles;
use phase_timers::Phase;
pub use plate::Plate;
use plate::PlateNow;
use reorder::Reorder;
pub use stability::{StepBound, GEAR_SAFE_PRODUCT, VERLET_SAFE_PRODUCT};
use sweep::{Crew, Pass, Rings, Strips, Sweep};

#[cfg(any(test, feature = "internals"))]
pub mod internals;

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
    Verlet(Verlet, VerletDrift, VerletKick),
    Gear(Gear, GearPredict, GearCorrect),
}

impl Dynamic {
    /// The passes of a sweep over raw views of this state with the threads' `rings` (of
    /// [`Rings::views`], or none), and the strips that share it out.
    fn sweep<'a>(
        &'a mut self,
        consts: StepConsts,
        plate: PlateNow,
        kernel: PairKernel,
        rings: &'a [RingRaw<'a>],
    ) -> (Sweep<'a>, &'a Strips) {
        let pass = match &mut self.stepper {
            Stepper::Verlet(v, drift, kick) => Pass::Verlet(v.raw(), *drift, *kick),
            Stepper::Gear(g, predict, correct) => Pass::Gear(g.raw(), *predict, *correct),
        };
        let sweep = Sweep {
            p: self.particles.raw(),
            pass,
            list: &self.neighbours,
            law: &self.pair_law,
            boundary: &self.boundary_law,
            plate,
            kernel,
            consts,
            near: &self.near,
            lead: self.strips.lead,
            rings,
        };
        (sweep, &self.strips)
    }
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
    /// The frictional path's laws and springs, for a scene that asks for rotation,
    /// Coulomb friction or the Hertz law (docs/model.md §9); `None` runs the paper's kernels.
    friction: Option<Box<friction::Frictional>>,
}

/// One run of the paper's model.
pub struct Simulation {
    parameters: Parameters,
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
    /// The threads that share the step.
    crew: Crew,
    /// Their rings of Verlet half-step velocities.
    rings: Rings,
    /// Cell columns of each thread's strip, for the parallel neighbour-list build.
    col_bounds: Vec<usize>,
}

impl std::fmt::Debug for Simulation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulation")
            .field("scene", &self.parameters.name)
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
            let states = from_file::read(scene, path).map_err(InitialError::File)?;
            return Simulation::with_particles(scene, options, &states);
        }
        Simulation::from_parameters(&Parameters::from_scene(scene), options)
    }

    /// [`Simulation::with_options`] from parameters rather than a scene (a binding, a
    /// notebook, a sweep that varies one of them).
    pub fn from_parameters(
        parameters: &Parameters,
        options: SimOptions,
    ) -> Result<Simulation, EngineError> {
        Simulation::build(parameters, options, None)
    }

    /// Starts from given states (id order) instead of the scene's initial condition: for
    /// tests of single contacts and for restarting from a recorded state. `diameter`, `x`,
    /// `y`, `vx`, `vy` are used (unequal diameters switch on per-particle radii); `x_unwrapped` sets the seam crossings of periodic scenes.
    pub fn with_particles(
        scene: &Scene,
        options: SimOptions,
        states: &[ParticleState],
    ) -> Result<Simulation, EngineError> {
        Simulation::from_parameters_and_particles(&Parameters::from_scene(scene), options, states)
    }

    /// [`Simulation::with_particles`] from parameters rather than a scene.
    pub fn from_parameters_and_particles(
        parameters: &Parameters,
        options: SimOptions,
        states: &[ParticleState],
    ) -> Result<Simulation, EngineError> {
        if states.len() != parameters.bed.count {
            return Err(InitialError::Count {
                given: states.len(),
                count: parameters.bed.count,
            }
            .into());
        }
        if let Some((i, _)) = states.iter().enumerate().find(|(_, s)| {
            ![s.x, s.y, s.vx, s.vy, s.diameter, s.x_unwrapped]
                .iter()
                .all(|v| v.is_finite())
                || s.diameter <= 0.0
        }) {
            return Err(InitialError::State { particle: i }.into());
        }
        Simulation::build(parameters, options, Some(states))
    }

    fn build(
        parameters: &Parameters,
        options: SimOptions,
        given: Option<&[ParticleState]>,
    ) -> Result<Simulation, EngineError> {
        let mut physics = parameters.physics.clone();
        if let Some(g) = given {
            // The cell size must cover the largest given disk.
            physics.d_max = g.iter().map(|s| s.diameter).fold(physics.d_max, f64::max);
        }
        let n = parameters.bed.count;
        let mut warnings = Vec::new();
        friction::refusals(&physics, &options, &mut warnings)?;
        let bound = StepBound::of(&physics, n, physics.shear_damping);
        if !bound.admits(physics.dt) && !parameters.skip_stability_check {
            return Err(unstable(
                &bound,
                parameters.steps_per_cycle,
                physics.dt,
                parameters.drive.frequency_hz,
            ));
        }
        warnings.extend(stability::accuracy_warning(&physics));
        let scene_effects = Effects::of(&parameters.bed, &physics);
        let mut effects = if options.general_kernels {
            scene_effects.general()
        } else {
            scene_effects
        };
        // Given states with unequal diameters need per-particle radii whatever w says.
        if given.is_some_and(|g| g.iter().any(|s| s.diameter != physics.d0)) {
            effects.polydisperse = true;
        }
        let mut particles = particles::initial_particles(
            &parameters.bed,
            &physics,
            effects.polydisperse,
            effects.periodic,
        )
        .map_err(InitialError::Placement)?;
        if effects.polydisperse && particles.radius.is_empty() {
            particles.radius = vec![particles.radius0; n];
        }
        if effects.rotation {
            particles.omega = vec![0.0; n];
            particles.theta = vec![0.0; n];
            particles.alpha = vec![0.0; n];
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
        let drive = parameters.drive;
        let plate = Plate::new(
            drive.frequency_hz,
            drive.amplitude_m,
            drive.modulation,
            drive.initial_phase_rad,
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
            scene_id: parameters.scene_id,
            parameters: parameters.clone(),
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
                friction: None,
            },
            checkpoint: None,
            warnings,
            reorder: Reorder::default(),
            perm: Vec::new(),
            crew: Crew::new(options.threads),
            rings: Rings::new(options.threads),
            col_bounds: Vec::new(),
        };
        sim.rebuild_neighbours();
        sim.mark_boundary_candidates();
        if effects.frictional {
            sim.now.friction = Some(Box::new(friction::Frictional::new(&sim.physics, n)));
            sim.start_frictional();
            return Ok(sim);
        }
        // a(0): the Verlet pass with h = 0 adds boundaries to the pair accelerations and
        // leaves velocities as they are.
        let consts = StepConsts {
            h: 0.0,
            ..sim.step_consts()
        };
        let d = &mut sim.now;
        d.particles.ax.fill(0.0);
        d.particles.ay.fill(0.0);
        let mut at_rest = Verlet {
            vhx: d.particles.vx.clone(),
            vhy: d.particles.vy.clone(),
        };
        let plate_now = d.plate.now(sim.physics.width);
        let raw = d.particles.raw();
        // SAFETY: one thread; `raw` views `d.particles`, which is not otherwise touched.
        unsafe { (sim.pair_kernel)(&d.pair_law, &d.neighbours, &raw, 0, n) };
        // SAFETY: as for the kernel.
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

    /// What this simulation runs (the drive as at t = 0; [`Simulation::plate`] has it now).
    pub fn parameters(&self) -> &Parameters {
        &self.parameters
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
        if self.now.friction.is_some() {
            return self.advance_frictional();
        }
        let h = self.physics.dt;
        if let Stepper::Gear(g, ..) = &mut self.now.stepper {
            g.take_prediction(&mut self.now.particles);
        }
        self.now.plate.advance(h);
        // A drive change that raised the plate's top makes the boundary candidates stale.
        let rebuild = self.now.rebuild_due || self.now.plate.top() > self.now.near.plate_top;
        if rebuild {
            let (consts, plate, kernel) = self.sweep_consts();
            let (sweep, strips) = self.now.sweep(consts, plate, kernel, &[]);
            self.crew.drift(&sweep, strips);
            let clock = phase_timers::start();
            self.rebuild_neighbours();
            let candidates = phase_timers::start();
            self.mark_boundary_candidates();
            phase_timers::stop(candidates, Phase::Candidates);
            phase_timers::stop(clock, Phase::Rebuild);
        }
        let clock = phase_timers::start();
        // Without a rebuild, half-step velocities live in the threads' rings.
        let rings = !rebuild
            && self.options.half_step_ring
            && matches!(self.now.stepper, Stepper::Verlet(..));
        let periodic = self.effects.periodic;
        let (consts, plate, kernel) = self.sweep_consts();
        let views = self.rings.views(&self.now.strips, rings);
        let (sweep, strips) = self.now.sweep(consts, plate, kernel, &views.views);
        let report = self
            .crew
            .sweep(&sweep, strips, rebuild, views.any, periodic);
        let spare = views.into_spare();
        self.rings.keep(spare);
        let swept = if rebuild {
            Phase::SweepAfterRebuild
        } else {
            Phase::Sweep
        };
        phase_timers::stop(clock, swept);
        self.now.rebuild_due = report.far;
        self.now.neighbours.set_moved(report.moved);
        self.now.step += 1;
        if let Some(mut ledger) = self.now.ledger.take() {
            ledger.step(h, &self.energy_view());
            self.now.ledger = Some(ledger);
        }
        report.finite
    }

    /// What every sweep of this step shares: the final passes' constants, the plate at
    /// t + h, the pair kernel.
    fn sweep_consts(&self) -> (StepConsts, PlateNow, PairKernel) {
        let plate = self.now.plate.now(self.physics.width);
        (self.step_consts(), plate, self.pair_kernel)
    }

    /// The constants of this run's final passes.
    fn step_consts(&self) -> StepConsts {
        StepConsts {
            h: self.physics.dt,
            gravity: self.now.boundary_law.gravity,
            width: self.physics.width,
            trigger: self.now.neighbours.trigger(),
            moved: self.now.neighbours.moved(),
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
            d.neighbours.x_build(),
            d.neighbours.y_build(),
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

    /// Kinetic, gravitational and elastic energy of the current state, m0·m²/s². On the
    /// frictional path (docs/model.md §9) the kinetic energy includes the rotational one and
    /// the elastic one the tangential springs (`friction_energy` has them apart).
    pub fn energy(&self) -> EnergyState {
        if let Some(e) = self.friction_energy() {
            return EnergyState {
                kinetic: e.translational + e.rotational,
                gravity: e.gravity,
                elastic: e.elastic + e.springs,
            };
        }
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
            .rebuild_with(&d.particles.x, &d.particles.y, &self.crew.pool);
        clock.lap(Phase::Grid);
        // The grid's order is scratch until the next rebuild: trade it for last time's perm.
        std::mem::swap(&mut self.perm, &mut self.grid.order);
        let perm = &self.perm;
        let mut plan = self.reorder.plan(perm, &self.crew.pool);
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
        if let Some(f) = &mut d.friction {
            f.permute(&mut apply);
        }
        clock.lap(Phase::Permute);
        self.split_strips(false);
        let d = &mut self.now;
        let (width, list, grid, p, pool, cols) = (
            self.physics.width,
            &mut d.neighbours,
            &self.grid,
            &d.particles,
            &self.crew.pool,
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
            self.split_strips(true);
        }
        let d = &mut self.now;
        d.strips.mark_heads(&d.neighbours);
        clock.lap(Phase::Strips);
    }

    /// [`Strips::split`] of this state (by the list's pairs if `by_pairs`).
    fn split_strips(&mut self, by_pairs: bool) {
        let d = &mut self.now;
        let pair_start = by_pairs.then(|| d.neighbours.start());
        d.strips.split(
            d.particles.len(),
            self.crew.pool.threads(),
            &self.grid,
            &mut self.col_bounds,
            pair_start,
        );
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
                + p.radius.len()
                + p.omega.len()
                + p.theta.len()
                + p.alpha.len());
        bytes +=
            std::mem::size_of::<i32>() * p.wraps.len() + std::mem::size_of::<u32>() * p.id.len();
        bytes += match &self.now.stepper {
            Stepper::Verlet(v, ..) => f * (v.vhx.len() + v.vhy.len()),
            Stepper::Gear(g, ..) => f * 12 * g.r2x.len(),
        };
        bytes
    }

    /// Threads the step runs on now: [`SimOptions::threads`], or fewer when the box is too
    /// narrow or holds too few particles per thread (see there); one on the frictional path
    /// (docs/model.md §9).
    pub fn threads_in_use(&self) -> usize {
        if self.now.friction.is_some() {
            return 1;
        }
        (self.now.strips.bounds.len() / 2).max(1)
    }

    /// Slots of each thread's ring of half-step velocities (0: none) as the last step sized
    /// them, a diagnostic for tests and benchmarks.
    pub fn half_step_ring_slots(&self) -> Vec<usize> {
        self.rings.rings.iter().map(HalfStepRing::len).collect()
    }

    /// Neighbour-list builds so far (each also reorders the arrays).
    pub fn neighbour_builds(&self) -> u64 {
        self.now.neighbours.builds()
    }

    /// Pairs in the current neighbour list (each once), a diagnostic of what a step streams.
    pub fn listed_pairs(&self) -> usize {
        self.now.neighbours.partners().len()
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

    /// Every particle's angular velocity ω (rad/s, counter-clockwise) and angle θ turned
    /// since the start (rad), in id order, when the scene turns rotation on (docs/model.md
    /// §9); `None` for a scene without rotation.
    pub fn rotation_states(&self) -> Option<(Vec<f64>, Vec<f64>)> {
        let p = &self.now.particles;
        if p.omega.is_empty() {
            return None;
        }
        let n = p.len();
        let (mut omega, mut theta) = (vec![0.0; n], vec![0.0; n]);
        for (i, &id) in p.id.iter().enumerate() {
            omega[id as usize] = p.omega[i];
            theta[id as usize] = p.theta[i];
        }
        Some((omega, theta))
    }

    /// [`Simulation::rotation_states`] written into `out` (`out.len()` must be N), e.g. a
    /// loaned shared-memory sample, with no allocation; false (nothing written) for a scene
    /// without rotation.
    pub fn write_rotation_states(&self, out: &mut [MaybeUninit<RotationState>]) -> bool {
        let p = &self.now.particles;
        if p.omega.is_empty() {
            return false;
        }
        assert_eq!(out.len(), p.len(), "one slot per particle");
        for ((&id, &omega), &angle) in p.id.iter().zip(&p.omega).zip(&p.theta) {
            out[id as usize].write(RotationState { omega, angle });
        }
        true
    }

    /// [`Simulation::write_rotation_states`] into `out`, replacing its contents and reusing
    /// its capacity; false (and `out` left as it was) for a scene without rotation.
    pub fn copy_rotation_states(&self, out: &mut Vec<RotationState>) -> bool {
        if self.now.particles.omega.is_empty() {
            return false;
        }
        let n = self.particle_count();
        out.clear();
        out.reserve(n);
        let wrote = self.write_rotation_states(&mut out.spare_capacity_mut()[..n]);
        debug_assert!(wrote);
        // SAFETY: `write_rotation_states` returned true, so it wrote slot `id` of every
        // particle, and `id` is a permutation of 0..n: every slot below n was written.
        unsafe { out.set_len(n) };
        true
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
        if !bound.admits(self.physics.dt) && !self.parameters.skip_stability_check {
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
        if let Some(f) = &mut d.friction {
            f.set_shear(shear, &self.physics);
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

fn unstable(bound: &StepBound, steps_per_cycle: u64, dt: f64, f: f64) -> EngineError {
    EngineError::Unstable {
        integrator: bound.integrator.to_string(),
        dt,
        bound: bound.limit,
        rule: bound.rule.to_string(),
        omega_max: bound.omega_max,
        c_max: bound.c_max,
        steps_per_cycle,
        min_steps_per_cycle: bound.min_steps_per_cycle(f),
    }
}
