//! The scene resolved into SI rates, and the set of effects it enables.

use msgs::scene::{IntegratorKind, Scene, Sides};

/// Physical parameters in SI, as the kernels use them. Plain data; the drive lives in
/// [`super::plate::Plate`] because it changes at run time.
#[derive(Debug, Clone, PartialEq)]
pub struct Physics {
    /// Y, s⁻².
    pub stiffness: f64,
    /// γ, s⁻¹.
    pub normal_damping: f64,
    /// γ_s now, s⁻¹ (follows f when the scene gives γ_s·f).
    pub shear_damping: f64,
    /// γ_s·f if the scene ties γ_s to the frequency.
    pub shear_damping_times_frequency: Option<f64>,
    /// g, m/s².
    pub gravity: f64,
    /// d0, m: also the diameter of the virtual particle of the plate and walls.
    pub d0: f64,
    /// L, m.
    pub width: f64,
    /// Height of the lid above y = 0, m (beyond the paper).
    pub lid: Option<f64>,
    /// Largest diameter, m: sets the cell size.
    pub d_max: f64,
    pub sides: Sides,
    pub wall_shear: bool,
    pub plate_shear: bool,
    pub clip_attraction: bool,
    pub integrator: IntegratorKind,
    /// dt, s, fixed for the run.
    pub dt: f64,
}

impl Physics {
    pub fn from_scene(scene: &Scene) -> Physics {
        let rates = scene.contact_rates();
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
        }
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
}

impl Effects {
    pub fn of(scene: &Scene, physics: &Physics) -> Effects {
        let shear = physics.shear_damping > 0.0
            || physics.shear_damping_times_frequency.unwrap_or(0.0) > 0.0;
        let periodic = physics.sides == Sides::Periodic;
        Effects {
            normal_damping: physics.normal_damping > 0.0,
            pair_shear: shear,
            polydisperse: scene.particles.polydispersity > 0.0,
            periodic,
            wall_shear: shear && physics.wall_shear && !periodic,
            plate_shear: shear && physics.plate_shear,
            gravity: physics.gravity > 0.0,
            lid: physics.lid.is_some(),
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
        }
    }
}
