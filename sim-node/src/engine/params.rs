//! What the engine runs: [`Parameters`] (the model in SI, built from a scene or set by
//! hand), and the set of effects they enable.
//!
//! A scene file is one way to say what to run; the engine itself takes these plain structs,
//! each field with its unit and, where the scene format has one, its default (docs/model.md
//! §2-§4 for the symbols).

use msgs::scene::{
    IntegratorKind, NormalLaw, Placement, Scene, Sides, TangentialRates, Velocities,
};

/// Everything a [`Simulation`](super::Simulation) needs, in SI: the contact law, geometry
/// and step ([`Physics`]), the drive at t = 0 ([`Drive`]) and the bed at t = 0 ([`Bed`]).
/// [`Parameters::from_scene`] builds them from a scene; a binding or a notebook may fill
/// them in directly.
///
/// ```
/// use sim_node::engine::{Parameters, SimOptions, Simulation};
///
/// let scene = msgs::Scene::parse(
///     r#"
///     [particles]
///     count = 40
///     [container]
///     width_d0 = 20
///     sides = "periodic"
///     [plate]
///     frequency_hz = 50
///     amplitude_d0 = 0.5
///     [contact]
///     stiffness_per_s2 = 5e6
///     normal_damping_per_s = 500
///     [run]
///     integrator = "verlet"
///     steps_per_cycle = 1000
///     "#,
///     "example",
///     &[],
/// )
/// .unwrap();
/// let mut parameters = Parameters::from_scene(&scene);
/// // Twice the scene's amplitude, A0 = 1 mm.
/// parameters.drive.amplitude_m = 2.0 * parameters.drive.amplitude_m;
/// let mut sim = Simulation::from_parameters(&parameters, SimOptions::default()).unwrap();
/// sim.run(100).unwrap();
/// assert_eq!(sim.plate().amplitude, 1e-3);
/// assert_eq!(sim.particle_count(), 40);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Parameters {
    pub physics: Physics,
    pub drive: Drive,
    pub bed: Bed,
    /// Steps per drive cycle at the scene's f, the unit in which a refusal of an unstable dt
    /// is stated (`[run] steps_per_cycle`, required; dt = 1/(f · steps_per_cycle)).
    pub steps_per_cycle: u64,
    /// Run even where dt exceeds the stability bound (`[run] skip_stability_check`,
    /// default false).
    pub skip_stability_check: bool,
    /// Carried in every [`msgs::StepHeader`] so that a reader can tell runs apart
    /// ([`Scene::id`]; any value for parameters set by hand).
    pub scene_id: u64,
    /// A name for messages (`[scene] name`, default empty).
    pub name: String,
}

impl Parameters {
    /// The parameters a (validated) scene describes.
    pub fn from_scene(scene: &Scene) -> Parameters {
        Parameters {
            physics: Physics::from_scene(scene),
            drive: Drive {
                frequency_hz: scene.plate.frequency_hz,
                amplitude_m: scene.amplitude(),
                modulation: scene.plate.modulation,
                initial_phase_rad: scene.plate.initial_phase_rad,
            },
            bed: Bed {
                count: scene.particles.count as usize,
                polydispersity: scene.particles.polydispersity,
                seed: scene.particles.seed,
                placement: scene.initial.placement,
                height_factor: scene.initial.height_factor,
                velocities: scene.initial.velocities,
                speed_m_s: scene.initial.speed_m_s,
            },
            steps_per_cycle: scene.run.steps_per_cycle,
            skip_stability_check: scene.run.skip_stability_check,
            scene_id: scene.id(),
            name: scene.scene.name.clone(),
        }
    }
}

/// The vibrating plate at t = 0, y_plate(x, t) = A(x) sin φ(t) with A(x) = A0 [1 − B
/// cos(2πx/L)] (docs/model.md §2). f, A0 and B may change at run time
/// ([`Simulation::set_frequency`](super::Simulation::set_frequency) and its siblings).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drive {
    /// f, Hz (`[plate] frequency_hz`, required).
    pub frequency_hz: f64,
    /// A0, m (`[plate] amplitude_d0` × d0, required).
    pub amplitude_m: f64,
    /// B, dimensionless (`[plate] modulation`, default 0: a flat plate).
    pub modulation: f64,
    /// φ(0), rad (`[plate] initial_phase_rad`, default 0).
    pub initial_phase_rad: f64,
}

/// The bed at t = 0, drawn from `seed`: the same parameters give the same bits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bed {
    /// N, disks (`[particles] count`, required).
    pub count: usize,
    /// w, dimensionless: diameters uniform in [d0 (1 − w/2), d0 (1 + w/2)]
    /// (`[particles] polydispersity`, default 0).
    pub polydispersity: f64,
    /// Seed of every random draw: diameters, positions, velocities (`[particles] seed`,
    /// default 1).
    pub seed: u64,
    /// Rows on the plate, or random without overlap (`[initial] placement`, default
    /// regular).
    pub placement: Placement,
    /// A random placement fills this many times the dense-packing height, dimensionless
    /// (`[initial] height_factor`, default 7, the paper's).
    pub height_factor: f64,
    /// At rest, or Gaussian components (`[initial] velocities`, default zero).
    pub velocities: Velocities,
    /// Standard deviation of each random velocity component, m/s (`[initial] speed_m_s`,
    /// default 0.1).
    pub speed_m_s: f64,
}

/// Physical parameters in SI, as the kernels use them. Plain data; the drive lives in
/// [`Drive`] and then in the plate, because it changes at run time.
#[derive(Debug, Clone, PartialEq)]
pub struct Physics {
    /// Y, the mass-normalised stiffness, s⁻² (`[contact] stiffness_per_s2`, or from a
    /// restitution and a contact time; required).
    pub stiffness: f64,
    /// γ, the normal dissipation rate, s⁻¹ (`[contact] normal_damping_per_s`, or as Y).
    pub normal_damping: f64,
    /// γ_s now, s⁻¹ (`[contact] shear_damping_per_s`, or γ_s·f over f; default 0).
    pub shear_damping: f64,
    /// γ_s·f, dimensionless, if γ_s follows the frequency (`[contact]
    /// shear_damping_times_frequency`, default none).
    pub shear_damping_times_frequency: Option<f64>,
    /// g, m/s² downwards (`[gravity] g_m_s2`, default 10, the paper's; 0: none).
    pub gravity: f64,
    /// d0, m: the mean diameter, also that of the virtual particle of the plate and walls
    /// (`[particles] diameter_mm` × 10⁻³, default 1 mm).
    pub d0: f64,
    /// L, m (`[container] width_d0` × d0, required).
    pub width: f64,
    /// Height of the lid above y = 0, m (`[container] lid_height_d0` × d0, default none;
    /// beyond the paper).
    pub lid: Option<f64>,
    /// Largest diameter, m, d0 (1 + w/2): sets the cell size.
    pub d_max: f64,
    /// Periodic sides or walls (`[container] sides`, required).
    pub sides: Sides,
    /// γ_s also with the side walls (`[contact] wall_shear`, default true).
    pub wall_shear: bool,
    /// γ_s also with the plate (`[contact] plate_shear`, default true).
    pub plate_shear: bool,
    /// Clip the dashpot so that the normal force never pulls (`[contact] clip_attraction`,
    /// default false; not the paper's law).
    pub clip_attraction: bool,
    /// Gear (the paper's) or velocity Verlet (`[run] integrator`, required).
    pub integrator: IntegratorKind,
    /// dt, s, fixed for the run (1/(f · `[run] steps_per_cycle`)).
    pub dt: f64,
    /// The elastic normal law (`[contact] normal_law`, default the paper's linear one).
    pub normal_law: NormalLaw,
    /// Y_H of the Hertz law a = Y_H |δ|^{3/2}, m^{-1/2} s⁻² (`[contact]
    /// hertz_stiffness_per_s2_per_sqrt_m`; 0 with the linear law).
    pub hertz_stiffness: f64,
    /// The overlap, m, at which the stability check takes the Hertz law's stiffness
    /// (`[contact] hertz_max_overlap_d0` × d0, default 0.05 d0).
    pub hertz_max_overlap: f64,
    /// Coulomb friction with a tangential spring between particles (`[friction] pair_*`;
    /// off by default), docs/model.md §9.
    pub pair_friction: TangentialRates,
    /// The same with the side walls (`[friction] wall_*`).
    pub wall_friction: TangentialRates,
    /// The same with the plate (`[friction] plate_*`).
    pub plate_friction: TangentialRates,
    /// Gravity along +x, m/s² (`[gravity] x_m_s2`, default 0; an incline, on the
    /// frictional step only).
    pub gravity_x: f64,
}

impl Physics {
    pub fn from_scene(scene: &Scene) -> Physics {
        let rates = scene.contact_rates();
        let friction = scene.tangential_rates();
        let d0 = scene.d0();
        Physics {
            stiffness: rates.stiffness,
            normal_damping: rates.normal_damping,
            shear_damping: scene.shear_damping_at(scene.plate.frequency_hz),
            shear_damping_times_frequency: if scene.contact.shear_damping_per_s.is_some() {
                None
            } else {
                scene.contact.shear_damping_times_frequency
            },
            gravity: scene.gravity.g_m_s2,
            d0,
            width: scene.width(),
            lid: scene.container.lid_height_d0.map(|h| h * d0),
            d_max: d0 * (1.0 + scene.particles.polydispersity / 2.0),
            sides: scene.container.sides,
            wall_shear: scene.contact.wall_shear,
            plate_shear: scene.contact.plate_shear,
            clip_attraction: scene.contact.clip_attraction,
            integrator: scene.run.integrator,
            dt: scene.time_step(),
            normal_law: scene.contact.normal_law,
            hertz_stiffness: scene
                .contact
                .hertz_stiffness_per_s2_per_sqrt_m
                .unwrap_or(0.0),
            hertz_max_overlap: scene.contact.hertz_max_overlap_d0 * d0,
            pair_friction: friction[0],
            wall_friction: friction[1],
            plate_friction: friction[2],
            gravity_x: scene.gravity.x_m_s2,
        }
    }

    /// Whether a Coulomb law acts anywhere: then disks rotate (docs/model.md §9).
    pub fn rotation(&self) -> bool {
        self.pair_friction.on()
            || self.plate_friction.on()
            || (self.wall_friction.on() && self.sides == Sides::Walls)
    }

    /// Whether the run needs the frictional step (rotation, or the Hertz law): the paper's
    /// fused kernels have neither (docs/model.md §9).
    pub fn frictional(&self) -> bool {
        self.rotation() || self.normal_law == NormalLaw::Hertz
    }
}

/// Which effects of docs/model.md §6 the scene calls for. Each flag selects a monomorphised
/// kernel at start-up, so a disabled effect costs no branch and no memory in the step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Effects {
    /// γ > 0.
    pub normal_damping: bool,
    /// γ_s > 0 between particles.
    pub pair_shear: bool,
    /// w > 0: per-particle radii are stored; otherwise one radius for all.
    pub polydisperse: bool,
    /// Periodic sides (minimum image) rather than walls.
    pub periodic: bool,
    /// γ_s > 0 with the side walls.
    pub wall_shear: bool,
    /// γ_s > 0 with the plate.
    pub plate_shear: bool,
    /// g > 0.
    pub gravity: bool,
    /// A lid closes the top.
    pub lid: bool,
    /// A Coulomb law acts somewhere, so disks rotate (docs/model.md §9).
    pub rotation: bool,
    /// Rotation or the Hertz law: the run takes the frictional step, not the paper's fused
    /// kernels (docs/model.md §9).
    pub frictional: bool,
}

impl Effects {
    pub fn of(bed: &Bed, physics: &Physics) -> Effects {
        let shear = physics.shear_damping > 0.0
            || physics.shear_damping_times_frequency.unwrap_or(0.0) > 0.0;
        let periodic = physics.sides == Sides::Periodic;
        Effects {
            normal_damping: physics.normal_damping > 0.0,
            pair_shear: shear,
            polydisperse: bed.polydispersity > 0.0,
            periodic,
            wall_shear: shear && physics.wall_shear && !periodic,
            plate_shear: shear && physics.plate_shear,
            gravity: physics.gravity > 0.0,
            lid: physics.lid.is_some(),
            rotation: physics.rotation(),
            frictional: physics.frictional(),
        }
    }

    /// Everything on that can be on for this geometry: the general path, used to show what
    /// specialisation saves (the results agree; only the time differs).
    pub fn general(self) -> Effects {
        Effects {
            normal_damping: true,
            pair_shear: true,
            polydisperse: true,
            periodic: self.periodic,
            wall_shear: !self.periodic,
            plate_shear: true,
            gravity: true,
            lid: self.lid,
            rotation: self.rotation,
            frictional: self.frictional,
        }
    }
}
