//! The engine's state as bytes, and a simulation resumed from them bit for bit.
//!
//! A checkpoint holds everything that carries from one step to the next (see `Dynamic`):
//! every per-particle array in its current (cell-sorted) order with the identities, the
//! integrator's arrays (Gear's scaled derivatives r2..r5 and its prediction for the next
//! step; Verlet's half-step velocities), the plate (φ, f, A0, B, a pending change, the
//! revision), the step counter, the shear damping that follows f, the neighbour list as
//! built (partners, build positions, the bound on the distance moved: the next rebuild and
//! the order of the pair sums depend on them), the strips of the threads, the boundary
//! candidates and the energy ledger. The scene's initial condition is drawn from its seed
//! when the simulation is built, so no random state is left to keep. Everything else
//! (kernels, passes, the cell grid, scratch buffers) is rebuilt from the scene and the
//! options, which must be those of the run that wrote the checkpoint.

use serde::{Deserialize, Serialize};

use super::energy::EnergyState;
use super::{EngineError, SimOptions, Simulation, Stepper};
use msgs::Scene;

/// Why a simulation cannot resume from an engine checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    #[error(transparent)]
    Engine(#[from] Box<EngineError>),
    #[error("the engine checkpoint does not decode ({0}); it is damaged or of another layout")]
    Decode(String),
    #[error("the engine checkpoint does not fit this run: {0}")]
    Mismatch(String),
}

/// The options that shape the step's arithmetic, as the checkpoint records them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct OptionsEcho {
    general_kernels: bool,
    skin_d0: f64,
    energy_ledger: bool,
    threads: usize,
    simd: bool,
    half_step_ring: bool,
}

impl OptionsEcho {
    fn of(o: &SimOptions) -> OptionsEcho {
        OptionsEcho {
            general_kernels: o.general_kernels,
            skin_d0: o.skin_d0,
            energy_ledger: o.energy_ledger,
            threads: o.threads,
            simd: o.simd,
            half_step_ring: o.half_step_ring,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
enum StepperState {
    Verlet {
        vhx: Vec<f64>,
        vhy: Vec<f64>,
    },
    Gear {
        /// r2x, r3x, r4x, r5x, r2y, r3y, r4y, r5y, xp, yp, vxp, vyp.
        arrays: Vec<Vec<f64>>,
    },
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct LedgerState {
    plate_work: f64,
    dissipated_normal: f64,
    dissipated_shear: f64,
    asymmetry_work: f64,
    /// Kinetic, gravitational, elastic.
    initial: [f64; 3],
    last_powers: [f64; 4],
}

/// What a checkpoint of the engine holds (see the module docs).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct EngineState {
    scene_id: u64,
    options: OptionsEcho,
    step: u64,
    x: Vec<f64>,
    y: Vec<f64>,
    vx: Vec<f64>,
    vy: Vec<f64>,
    ax: Vec<f64>,
    ay: Vec<f64>,
    radius: Vec<f64>,
    wraps: Vec<i32>,
    id: Vec<u32>,
    stepper: StepperState,
    phase: f64,
    frequency: f64,
    amplitude: f64,
    modulation: f64,
    pending: Option<(f64, f64)>,
    revision: u64,
    /// γ_s now (physics, pairs, plate, walls): it follows f when the scene gives γ_s·f.
    shear_damping: f64,
    pair_shear: f64,
    plate_shear: f64,
    wall_shear: f64,
    list_start: Vec<u32>,
    list_partners: Vec<u32>,
    list_owners: Vec<u32>,
    x_build: Vec<f64>,
    y_build: Vec<f64>,
    moved: f64,
    builds: u64,
    strip_bounds: Vec<usize>,
    strip_heads: Vec<usize>,
    strip_lead: usize,
    rebuild_due: bool,
    near: Vec<u32>,
    plate_top: f64,
    ledger: Option<LedgerState>,
}

fn encode<T: Serialize>(v: &T) -> Vec<u8> {
    bincode::serde::encode_to_vec(v, bincode::config::standard()).expect("engine state encodes")
}

impl Simulation {
    /// The state after the last step as bytes (see the module docs); resume it with
    /// [`Simulation::resume`] in the same build, for the same scene and options.
    pub fn checkpoint_bytes(&self) -> Vec<u8> {
        let d = &self.now;
        let p = &d.particles;
        let stepper = match &d.stepper {
            Stepper::Verlet(v, ..) => StepperState::Verlet {
                vhx: v.vhx.clone(),
                vhy: v.vhy.clone(),
            },
            Stepper::Gear(g, ..) => StepperState::Gear {
                arrays: [
                    &g.r2x, &g.r3x, &g.r4x, &g.r5x, &g.r2y, &g.r3y, &g.r4y, &g.r5y, &g.xp, &g.yp,
                    &g.vxp, &g.vyp,
                ]
                .iter()
                .map(|v| v.to_vec())
                .collect(),
            },
        };
        let state = EngineState {
            scene_id: self.scene_id,
            options: OptionsEcho::of(&self.options),
            step: d.step,
            x: p.x.clone(),
            y: p.y.clone(),
            vx: p.vx.clone(),
            vy: p.vy.clone(),
            ax: p.ax.clone(),
            ay: p.ay.clone(),
            radius: p.radius.clone(),
            wraps: p.wraps.clone(),
            id: p.id.clone(),
            stepper,
            phase: d.plate.phase,
            frequency: d.plate.frequency,
            amplitude: d.plate.amplitude,
            modulation: d.plate.modulation,
            pending: d.plate.pending,
            revision: d.plate.revision,
            shear_damping: self.physics.shear_damping,
            pair_shear: d.pair_law.shear_damping,
            plate_shear: d.boundary_law.plate_shear,
            wall_shear: d.boundary_law.wall_shear,
            list_start: d.neighbours.start().to_vec(),
            list_partners: d.neighbours.partners().to_vec(),
            list_owners: d.neighbours.owners().to_vec(),
            x_build: d.neighbours.x_build().to_vec(),
            y_build: d.neighbours.y_build().to_vec(),
            moved: d.neighbours.moved(),
            builds: d.neighbours.builds(),
            strip_bounds: d.strips.bounds.clone(),
            strip_heads: d.strips.heads.clone(),
            strip_lead: d.strips.lead,
            rebuild_due: d.rebuild_due,
            near: d.near.near.clone(),
            plate_top: d.near.plate_top,
            ledger: d.ledger.as_ref().map(|l| LedgerState {
                plate_work: l.plate_work,
                dissipated_normal: l.dissipated_normal,
                dissipated_shear: l.dissipated_shear,
                asymmetry_work: l.asymmetry_work,
                initial: [l.initial.kinetic, l.initial.gravity, l.initial.elastic],
                last_powers: l.last_powers(),
            }),
        };
        encode(&state)
    }

    /// The simulation of `scene` with `options` as [`Simulation::checkpoint_bytes`] left it:
    /// stepping it on gives the bits the run that wrote the checkpoint would have given.
    /// Refused, naming what differs, for another scene, other options or another integrator.
    pub fn resume(
        scene: &Scene,
        options: SimOptions,
        bytes: &[u8],
    ) -> Result<Simulation, ResumeError> {
        if scene.frictional() {
            return Err(ResumeError::Mismatch(
                "an engine checkpoint does not carry ω, θ and the tangential springs of the                  frictional step (docs/model.md §9): run a scene with [friction] or                  contact.normal_law = \"hertz\" from its start"
                    .into(),
            ));
        }
        let (s, used): (EngineState, usize) =
            bincode::serde::decode_from_slice(bytes, bincode::config::standard())
                .map_err(|e| ResumeError::Decode(e.to_string()))?;
        if used != bytes.len() {
            return Err(ResumeError::Decode(format!(
                "{} bytes follow its end",
                bytes.len() - used
            )));
        }
        let mismatch = |m: String| Err(ResumeError::Mismatch(m));
        if s.scene_id != scene.id() {
            return mismatch(format!(
                "it was written for scene id {:016x}, this scene is {:016x}",
                s.scene_id,
                scene.id()
            ));
        }
        let now = OptionsEcho::of(&options);
        if s.options != now {
            let (a, b) = (&s.options, &now);
            let pairs = [
                ("threads", a.threads.to_string(), b.threads.to_string()),
                (
                    "energy_ledger",
                    a.energy_ledger.to_string(),
                    b.energy_ledger.to_string(),
                ),
                ("skin_d0", a.skin_d0.to_string(), b.skin_d0.to_string()),
                (
                    "general_kernels",
                    a.general_kernels.to_string(),
                    b.general_kernels.to_string(),
                ),
                ("simd", a.simd.to_string(), b.simd.to_string()),
                (
                    "half_step_ring",
                    a.half_step_ring.to_string(),
                    b.half_step_ring.to_string(),
                ),
            ];
            let diffs: Vec<String> = pairs
                .iter()
                .filter(|(_, x, y)| x != y)
                .map(|(k, x, y)| format!("{k} is {x} in the checkpoint, {y} now"))
                .collect();
            return mismatch(format!(
                "{} (resume with the same --threads and flags)",
                diffs.join("; ")
            ));
        }
        let mut sim = Simulation::with_options(scene, options).map_err(Box::new)?;
        let n = sim.particle_count();
        let lengths_ok = [&s.x, &s.y, &s.vx, &s.vy, &s.ax, &s.ay]
            .iter()
            .all(|v| v.len() == n)
            && s.id.len() == n
            && s.radius.len() == sim.now.particles.radius.len()
            && s.wraps.len() == sim.now.particles.wraps.len()
            && s.list_start.len() == n + 1
            && s.x_build.len() == n
            && s.y_build.len() == n;
        if !lengths_ok {
            return mismatch(format!(
                "its arrays do not hold the {n} particles (and effects) of this scene"
            ));
        }
        let d = &mut sim.now;
        match (&mut d.stepper, s.stepper) {
            (Stepper::Verlet(v, ..), StepperState::Verlet { vhx, vhy })
                if vhx.len() == n && vhy.len() == n =>
            {
                v.vhx = vhx;
                v.vhy = vhy;
            }
            (Stepper::Gear(g, ..), StepperState::Gear { arrays })
                if arrays.len() == 12 && arrays.iter().all(|a| a.len() == n) =>
            {
                let mut it = arrays.into_iter();
                for slot in [
                    &mut g.r2x, &mut g.r3x, &mut g.r4x, &mut g.r5x, &mut g.r2y, &mut g.r3y,
                    &mut g.r4y, &mut g.r5y, &mut g.xp, &mut g.yp, &mut g.vxp, &mut g.vyp,
                ] {
                    *slot = it.next().expect("12 arrays");
                }
            }
            _ => {
                return mismatch(format!(
                    "its integrator state is not that of {} for {n} particles",
                    scene.run.integrator
                ))
            }
        }
        let p = &mut d.particles;
        (p.x, p.y, p.vx, p.vy, p.ax, p.ay) = (s.x, s.y, s.vx, s.vy, s.ax, s.ay);
        (p.radius, p.wraps, p.id) = (s.radius, s.wraps, s.id);
        let plate = &mut d.plate;
        plate.phase = s.phase;
        plate.frequency = s.frequency;
        plate.amplitude = s.amplitude;
        plate.modulation = s.modulation;
        plate.pending = s.pending;
        plate.revision = s.revision;
        d.step = s.step;
        sim.physics.shear_damping = s.shear_damping;
        d.pair_law.shear_damping = s.pair_shear;
        d.boundary_law.plate_shear = s.plate_shear;
        d.boundary_law.wall_shear = s.wall_shear;
        if let Err(e) = d.neighbours.restore(
            s.list_start,
            s.list_partners,
            s.list_owners,
            s.x_build,
            s.y_build,
            s.moved,
            s.builds,
            n,
        ) {
            return mismatch(e);
        }
        d.strips.bounds = s.strip_bounds;
        d.strips.heads = s.strip_heads;
        d.strips.lead = s.strip_lead;
        d.rebuild_due = s.rebuild_due;
        d.near.near = s.near;
        d.near.plate_top = s.plate_top;
        match (&mut d.ledger, s.ledger) {
            (Some(l), Some(k)) => {
                l.plate_work = k.plate_work;
                l.dissipated_normal = k.dissipated_normal;
                l.dissipated_shear = k.dissipated_shear;
                l.asymmetry_work = k.asymmetry_work;
                l.initial = EnergyState {
                    kinetic: k.initial[0],
                    gravity: k.initial[1],
                    elastic: k.initial[2],
                };
                l.set_last_powers(k.last_powers);
            }
            (None, None) => {}
            _ => return mismatch("its energy ledger does not match the options".into()),
        }
        // The list was checked by its restore; the strips and boundary candidates here.
        let list_ok =
            d.strips.bounds.last() == Some(&n) && d.near.near.iter().all(|&i| (i as usize) < n);
        if !list_ok {
            return mismatch("its neighbour list or strips do not index its particles".into());
        }
        // A roll-back after a non-finite step replays from here.
        sim.checkpoint = Some(sim.now.clone());
        Ok(sim)
    }
}
