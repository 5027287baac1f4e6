//! A-priori step bounds of docs/model.md §4, checked before a run and before every drive change.
//!
//! Test equation x'' = -ω²x - cx'. The fastest mode of a particle with z contacts has
//! ω_max ≈ sqrt(2zY) and c_max ≈ 2z·max(γ, γ_s). We count a contact with a plate, wall or lid
//! as half a pair (its ω² is Y, not 2Y), and cap the count at the 2D maximum of six pairs, so a
//! lone disk on the plate gets its exact bound and a packing gets the rule of docs/model.md §4.

use super::params::Physics;
use msgs::scene::{IntegratorKind, Sides};

/// The largest stable step for a scene, and where it comes from.
#[derive(Debug, Clone, PartialEq)]
pub struct StepBound {
    pub integrator: IntegratorKind,
    /// Largest accepted dt, s.
    pub limit: f64,
    pub omega_max: f64,
    pub c_max: f64,
    /// The rule, in words, for the error message.
    pub rule: &'static str,
}

/// Gear 5th order: stable to ωh = 0.31 undamped, 0.156 at c = ω; 0.15 keeps a margin.
pub const GEAR_SAFE_PRODUCT: f64 = 0.15;
/// Velocity Verlet as integrated here (the dashpot at the predicted velocity v + h·a, see
/// `integrate.rs`): stable to ωh = 2 undamped but only to ch = 1 with pure damping and to
/// ωh = 2(√2 − 1) ≈ 0.83 at c = ω (the 2.0 and 1.24 of docs/model.md §4's table hold for the
/// dashpot at the half-step velocity); 0.8 keeps a margin at c = ω.
pub const VERLET_SAFE_PRODUCT: f64 = 0.8;

impl StepBound {
    /// Bound for `physics` with `n` particles and shear rate `shear` (γ_s may follow f).
    pub fn of(physics: &Physics, n: usize, shear: f64) -> StepBound {
        if physics.frictional() {
            return super::friction::bound::step_bound(physics, n, shear);
        }
        let boundaries =
            1.0 + if physics.sides == Sides::Walls {
                1.0
            } else {
                0.0
            } + if physics.lid.is_some() { 1.0 } else { 0.0 };
        // Contacts in units of a pair's stiffness 2Y.
        let units = (2.0 * (n.saturating_sub(1).min(6)) as f64 + boundaries).min(12.0);
        let omega_max = (units * physics.stiffness).sqrt();
        let c_max = units * physics.normal_damping.max(shear);
        let fastest = omega_max.max(c_max);
        let (product, rule) = match physics.integrator {
            IntegratorKind::Gear5 => (
                GEAR_SAFE_PRODUCT,
                "Gear 5th order needs dt ≤ 0.15 / max(ω_max, c_max)",
            ),
            IntegratorKind::Verlet => (
                VERLET_SAFE_PRODUCT,
                "velocity Verlet needs dt ≤ 0.8 / max(ω_max, c_max)",
            ),
        };
        StepBound {
            integrator: physics.integrator,
            limit: product / fastest,
            omega_max,
            c_max,
            rule,
        }
    }

    /// Whether `dt` is within the bound; a relative 1e-9 absorbs the rounding of
    /// dt = 1/(f · steps) for a step count chosen exactly at the bound.
    pub fn admits(&self, dt: f64) -> bool {
        dt <= self.limit * (1.0 + 1e-9)
    }

    /// The fewest steps per cycle at frequency `f` that the bound admits.
    pub fn min_steps_per_cycle(&self, f: f64) -> u64 {
        (1.0 / (f * self.limit) * (1.0 - 1e-9)).ceil() as u64
    }
}

/// Accuracy, not stability: fewer than 100 steps per pair oscillation period (2π/sqrt(2Y))
/// resolves a contact poorly (docs/model.md §4's 0.02π/ω0 rule). Returned as a warning.
pub fn accuracy_warning(physics: &Physics) -> Option<String> {
    let period = std::f64::consts::TAU / (2.0 * physics.stiffness).sqrt();
    let per_period = period / physics.dt;
    (per_period < 100.0).then(|| {
        format!(
            "dt = {:.3e} s gives {:.0} steps per contact oscillation period (fewer than 100): \
             restitution and contact time are resolved coarsely; raise run.steps_per_cycle for accuracy",
            physics.dt, per_period
        )
    })
}
