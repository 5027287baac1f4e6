//! docs/model.md §7.6: a strong drive, Γ > 10.
//!
//! The Fig. 1 scene (N = 200, L = 20 d0, w = 0.5, B = 0.5, reading C) driven at 100 Hz with
//! A0 = 0.7 d0, Γ = A0 (2πf)²/g = 27.6: the plate hits a bed that is mostly in flight at up
//! to A0 (1 + B) 2πf = 0.66 m/s. Over 100 cycles, at every step: no NaN (the engine never
//! stops), no plate overlap of 0.5 d0 or more, no particle centre at or below the plate line,
//! and a bounded centre of mass: its height never above 40 d0 (the bed at rest is ~5 d0 high;
//! a disk launched at the plate's top speed rises 22 d0) and its mean over the last 20
//! cycles no higher than 1.5× that over cycles 20-40 (no secular heating). 600 steps per
//! cycle (the paper's Gear needs ≥ 517 here), both integrators.

mod common;

use common::*;

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "slow without optimisation: run with cargo test --release"
)]
fn strong_drive_stays_finite_above_the_plate_and_bounded() {
    let cycles = 100;
    let spc = 600;
    for integrator in INTEGRATORS {
        let mut spec = Spec::fig1(100.0, 1, integrator, spc);
        spec.amplitude_d0 = 0.7;
        let scene = spec.build();
        assert!(scene.drive_strength() > 10.0);
        let mut sim = sim_node::engine::Simulation::new(&scene).unwrap_or_else(|e| panic!("{e}"));
        let b = Boundaries::of(&scene);
        let (mut worst_overlap, mut lowest_gap, mut highest_com): (f64, f64, f64) =
            (0.0, f64::INFINITY, 0.0);
        let (mut early, mut late) = (0.0, 0.0);
        for k in 0..cycles * spc {
            sim.step().unwrap_or_else(|e| panic!("{integrator}: {e}"));
            let h = sim.header();
            let s = sim.states();
            let mut com = 0.0;
            for p in &s {
                let gap = p.y - h.plate_height(p.x, b.width);
                lowest_gap = lowest_gap.min(gap);
                if let Some(d) = b.plate_overlap(p, &h) {
                    worst_overlap = worst_overlap.max(-d);
                }
                com += p.y;
            }
            let com = com / s.len() as f64;
            highest_com = highest_com.max(com);
            let cycle = k / spc;
            if (20..40).contains(&cycle) {
                early += com;
            } else if cycle >= 80 {
                late += com;
            }
        }
        let (early, late) = (early / (20 * spc) as f64, late / (20 * spc) as f64);
        eprintln!(
            "{integrator} Γ = {:.1}: max plate overlap {:.3} d0, lowest centre {:.3} d0 above the plate, highest centre of mass {:.2} d0, mean {:.2} d0 (cycles 20-40) and {:.2} d0 (80-100)",
            scene.drive_strength(),
            worst_overlap / D0,
            lowest_gap / D0,
            highest_com / D0,
            early / D0,
            late / D0
        );
        assert!(
            worst_overlap < 0.5 * D0,
            "{integrator}: plate overlap {worst_overlap:e} m"
        );
        assert!(
            lowest_gap > 0.0,
            "{integrator}: a particle centre reached the plate line ({lowest_gap:e} m)"
        );
        assert!(
            highest_com < 40.0 * D0,
            "{integrator}: centre of mass rose to {highest_com:e} m"
        );
        assert!(
            late < 1.5 * early,
            "{integrator}: centre of mass grows: {early:e} m then {late:e} m"
        );
    }
}
