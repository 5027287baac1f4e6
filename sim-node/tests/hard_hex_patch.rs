//! docs/model.md §7.5: multi-contact damping.
//!
//! The §4 rule counts a particle's contacts: with z = 6, ω_max = sqrt(2zY) and
//! c_max = 2z max(γ, γ_s). The test builds the case that rule is for: a hexagonal patch of
//! seven equal disks, the centre touching six, squeezed by 1 % into a box just large enough
//! (side walls, plate and lid each touch the outer ring, so every contact persists), with a
//! large shear rate γ_s = 2e4 s⁻¹ (40× γ, so c_max = 12 γ_s = 2.4e5 s⁻¹ sets the step) and
//! seeded random velocities. Stepped at the rule (just below the engine's a-priori bound,
//! which it must accept), the patch must stay bounded: every value finite, the energy
//! Σ ½v² + Σ ½Yδ² (equal masses) never above its start by more than 1e-3, the kinetic
//! energy down by 100× within 5 ms, the centre still touching six disks. As a check that
//! the test can fail, the same patch stepped at 4× the rule (past the check) must gain
//! energy (more than 10× its start within 1 ms, impossible for a dissipative system) or
//! stop on a non-finite value. (The rule's c_max = 12 γ_s overestimates this patch's fastest
//! damping mode, which lies between 4.35 γ_s and 5 γ_s: Gear fails at 3× and Verlet does not,
//! hence 4×.)

mod common;

use common::*;
use rand::{Rng, SeedableRng};

const GAMMA_S: f64 = 2e4;
const SQUEEZE: f64 = 0.01;

/// The §4 rule for this scene (z = 6 and the engine's safe products).
fn rule(integrator: &str) -> f64 {
    let (y, g) = READING_C;
    let fastest = (12.0 * y).sqrt().max(12.0 * g.max(GAMMA_S));
    let product = if integrator == "gear5" {
        0.15
    } else {
        sim_node::engine::VERLET_SAFE_PRODUCT
    };
    product / fastest
}

/// (largest E/E0, final kinetic energy / initial, contacts of the centre at the end, whether it stayed finite).
fn patch(integrator: &'static str, factor: f64, duration: f64) -> (f64, f64, usize, bool) {
    let dt = 0.999 * factor * rule(integrator);
    let s = D0 * (1.0 - SQUEEZE);
    let edge = D0 * (1.0 - SQUEEZE); // overlap with each boundary's virtual disk
    let (cx, cy) = (s + edge, edge + s * 0.75f64.sqrt());
    let mut spec = Spec::quiet(7, integrator).with_dt(dt);
    spec.sides = "walls";
    spec.width_d0 = 2.0 * cx / D0;
    spec.lid_d0 = Some((cy + s * 0.75f64.sqrt() + edge) / D0);
    spec.shear = Shear::PerS(GAMMA_S);
    spec.skip_stability_check = factor > 1.0;
    let scene = spec.build();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    let mut v = || 0.05 * (2.0 * rng.gen::<f64>() - 1.0);
    let mut states = vec![state(cx, cy, v(), v(), D0)];
    for k in 0..6 {
        let a = std::f64::consts::FRAC_PI_3 * k as f64;
        states.push(state(cx + s * a.cos(), cy + s * a.sin(), v(), v(), D0));
    }
    let mut sim = start(&scene, &states);
    let e0 = elastic_energy(&sim);
    let k0 = sim.kinetic_energy();
    let mut worst: f64 = 1.0;
    let steps = (duration / dt) as u64;
    for _ in 0..steps {
        if sim.step().is_err() {
            return (f64::INFINITY, f64::INFINITY, 0, false);
        }
        let e = elastic_energy(&sim) / e0;
        worst = worst.max(e);
        if !e.is_finite() || e > 1e6 {
            return (worst, e, 0, false);
        }
    }
    let end = sim.states();
    let centre_contacts = pair_overlaps(&end, scene.width(), false)
        .iter()
        .filter(|p| p.0 == 0)
        .count();
    (
        worst,
        sim.kinetic_energy() / k0,
        centre_contacts,
        all_finite(&end),
    )
}

#[test]
fn hexagonal_patch_with_large_shear_damping_is_bounded_at_the_rule() {
    for integrator in INTEGRATORS {
        let (worst, last, contacts, finite) = patch(integrator, 1.0, 5e-3);
        eprintln!("{integrator} at the §4 rule (dt = {:.3e} s): max E/E0 = {worst:.6}, kinetic energy after 5 ms = {last:.2e} of its start, centre contacts {contacts}", 0.999 * rule(integrator));
        assert!(finite, "{integrator}: non-finite state at the rule");
        assert!(
            worst <= 1.0 + 1e-3,
            "{integrator}: energy rose to {worst} E0 at the rule"
        );
        assert!(
            last < 1e-2,
            "{integrator}: kinetic energy only fell to {last} of its start"
        );
        assert_eq!(
            contacts, 6,
            "{integrator}: the centre lost contacts; the patch was not squeezed"
        );
    }
}

#[test]
fn the_same_patch_blows_up_at_four_times_the_rule() {
    for integrator in INTEGRATORS {
        let (worst, _, _, finite) = patch(integrator, 4.0, 1e-3);
        eprintln!("{integrator} at 4× the rule: max E/E0 = {worst:.3e}, finite = {finite}");
        assert!(!finite || worst > 10.0, "{integrator}: 4× the rule stayed bounded (max E/E0 = {worst}): the test cannot see an instability");
    }
}
