//! The a-priori step bound of the frictional path (docs/model.md §4, §9): the paper's
//! count of contacts, with every stiffness and damping of this path in it.

use msgs::scene::{IntegratorKind, NormalLaw, Sides};

use crate::engine::params::Physics;
use crate::engine::stability::{StepBound, GEAR_SAFE_PRODUCT, VERLET_SAFE_PRODUCT};

/// The bound for a frictional `physics` with `n` particles and shear rate `shear`.
///
/// Contacts are counted as on the paper's path, in units of a boundary contact (a pair is
/// two). Per unit, the normal stiffness is Y, or for Hertz its tangent stiffness
/// 1.5 Y_H √δ_max at the stated largest overlap. A tangential spring k_t acts on the
/// contact point, which moves with the centre and with the rim: for a disk
/// (I = ½ m r²) its ω² is k_t (1 + m r²/I) = 3 k_t per unit, and the tangential dampings
/// (γ_s and γ_t) act through the same factor 3. The normal and tangential terms are added,
/// which bounds the fastest mode of a packing from above.
pub fn step_bound(physics: &Physics, n: usize, shear: f64) -> StepBound {
    let boundaries =
        1.0 + if physics.sides == Sides::Walls {
            1.0
        } else {
            0.0
        } + if physics.lid.is_some() { 1.0 } else { 0.0 };
    let units = (2.0 * (n.saturating_sub(1).min(6)) as f64 + boundaries).min(12.0);
    let normal = match physics.normal_law {
        NormalLaw::Linear => physics.stiffness,
        NormalLaw::Hertz => 1.5 * physics.hertz_stiffness * physics.hertz_max_overlap.sqrt(),
    };
    let laws = [
        physics.pair_friction,
        physics.wall_friction,
        physics.plate_friction,
    ];
    let on = laws.iter().filter(|l| l.on());
    let tangential = on.clone().map(|l| l.stiffness).fold(0.0, f64::max);
    let tangential_damping = on.map(|l| l.damping).fold(0.0, f64::max);
    let through_rim = if physics.rotation() { 3.0 } else { 1.0 };
    let omega_max = (units * (normal + through_rim * tangential)).sqrt();
    let c_max = units
        * physics
            .normal_damping
            .max(through_rim * (shear + tangential_damping));
    let fastest = omega_max.max(c_max);
    let (product, rule) = match physics.integrator {
        IntegratorKind::Gear5 => (
            GEAR_SAFE_PRODUCT,
            "Gear 5th order needs dt ≤ 0.15 / max(ω_max, c_max), with Hertz's stiffness at \
             contact.hertz_max_overlap_d0 and the tangential spring and dampings through \
             rotation (×3) counted (docs/model.md §9)",
        ),
        IntegratorKind::Verlet => (
            VERLET_SAFE_PRODUCT,
            "velocity Verlet needs dt ≤ 0.8 / max(ω_max, c_max), with Hertz's stiffness at \
             contact.hertz_max_overlap_d0 and the tangential spring and dampings through \
             rotation (×3) counted (docs/model.md §9)",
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
