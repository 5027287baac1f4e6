//! The frictional step: rotation, Coulomb friction with a tangential spring and the Hertz
//! normal law, beyond the paper (docs/model.md §9).
//!
//! A separate, plain stepping path: one thread, scalar, velocity Verlet or Gear. It is chosen when
//! the simulation is built, only for a scene that asks for one of these effects
//! ([`Physics::frictional`]); every other scene runs the paper's fused kernels, untouched,
//! and pays one branch per step for this path's existence.

pub(crate) mod bound;
mod contacts;
pub(crate) mod energy;
pub(crate) mod history;
pub(crate) mod law;
mod step;

use msgs::scene::NormalLaw;

use super::params::Physics;
use super::{EngineError, SimOptions};
use history::History;
use law::ContactLaw;

/// The frictional step's laws and the state it adds to the particles' (ω, θ and α live in
/// [`Particles`](super::particles::Particles)).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Frictional {
    pub pairs: ContactLaw,
    pub plate: ContactLaw,
    pub walls: ContactLaw,
    /// The lid has the normal law only, as on the paper's path.
    pub lid: ContactLaw,
    pub history: History,
    /// ω at the half step, between the drift and the kick (reordered with the particles
    /// at a list build, which falls between the two).
    pub omega_half: Vec<f64>,
    /// Whether disks rotate (a Coulomb law acts somewhere).
    pub rotation: bool,
    /// Gravity along +x, m/s².
    pub gravity_x: f64,
    /// Gear's scaled derivatives when the scene integrates with Gear (`None`: Verlet).
    pub gear: Option<GearDerivatives>,
    /// The energy books, when [`SimOptions::energy_ledger`] is on.
    pub ledger: Option<energy::FrictionLedger>,
}

/// Gear's scaled derivatives r2..r5 (docs/model.md §4) of x, y and, when disks rotate, θ;
/// r0 and r1/h are the particles' positions and velocities (θ and ω).
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct GearDerivatives {
    pub x: [Vec<f64>; 4],
    pub y: [Vec<f64>; 4],
    /// Empty without rotation.
    pub theta: [Vec<f64>; 4],
}

impl GearDerivatives {
    /// r2 = h²/2 a(0), r3 = r4 = r5 = 0 (docs/model.md §4), from the particles' a(0), α(0).
    pub fn start(p: &super::particles::Particles, h: f64) -> GearDerivatives {
        let s = 0.5 * h * h;
        let of = |a: &[f64]| -> [Vec<f64>; 4] {
            let n = a.len();
            [
                a.iter().map(|a| s * a).collect(),
                vec![0.0; n],
                vec![0.0; n],
                vec![0.0; n],
            ]
        };
        GearDerivatives {
            x: of(&p.ax),
            y: of(&p.ay),
            theta: if p.alpha.is_empty() {
                Default::default()
            } else {
                of(&p.alpha)
            },
        }
    }
}

impl Frictional {
    pub fn new(physics: &Physics, n: usize) -> Frictional {
        let rotation = physics.rotation();
        let normal = |shear: bool, tangential| ContactLaw {
            normal_law: physics.normal_law,
            stiffness: match physics.normal_law {
                NormalLaw::Linear => physics.stiffness,
                NormalLaw::Hertz => physics.hertz_stiffness,
            },
            normal_damping: physics.normal_damping,
            shear_damping: if shear { physics.shear_damping } else { 0.0 },
            tangential,
            clip_attraction: physics.clip_attraction,
        };
        let none = msgs::scene::TangentialRates::default();
        Frictional {
            pairs: normal(true, physics.pair_friction),
            plate: normal(physics.plate_shear, physics.plate_friction),
            walls: normal(physics.wall_shear, physics.wall_friction),
            lid: normal(false, none),
            history: History::new(n),
            omega_half: if rotation { vec![0.0; n] } else { Vec::new() },
            rotation,
            gravity_x: physics.gravity_x,
            gear: None,
            ledger: None,
        }
    }

    /// Reorders the per-particle arrays this path keeps by a list build's permutation.
    pub fn permute(&mut self, apply: &mut impl FnMut(&mut Vec<f64>)) {
        apply(&mut self.omega_half);
        if let Some(g) = &mut self.gear {
            for v in g.x.iter_mut().chain(&mut g.y).chain(&mut g.theta) {
                apply(v);
            }
        }
    }

    /// γ_s after a change of f (when the scene gives γ_s·f).
    pub fn set_shear(&mut self, shear: f64, physics: &Physics) {
        self.pairs.shear_damping = shear;
        if physics.plate_shear {
            self.plate.shear_damping = shear;
        }
        if physics.wall_shear {
            self.walls.shear_damping = shear;
        }
    }
}

/// What the frictional path refuses, before any work (the scene's validation refuses the
/// same for a scene; these are for parameters set by hand), and what it warns of.
pub(crate) fn refusals(
    physics: &Physics,
    options: &SimOptions,
    warnings: &mut Vec<String>,
) -> Result<(), EngineError> {
    if !physics.frictional() {
        if physics.gravity_x != 0.0 {
            return Err(EngineError::Unsupported {
                key: "gravity.x_m_s2",
                reason: "a tilted gravity runs on the frictional path only: set a [friction] \
                         μ above 0 or contact.normal_law = \"hertz\", or gravity.x_m_s2 = 0"
                    .into(),
            });
        }
        return Ok(());
    }
    if options.threads > 1 {
        warnings.push(format!(
            "the frictional step (docs/model.md §9) runs on one thread: {} threads asked for, \
             one used",
            options.threads
        ));
    }
    Ok(())
}
