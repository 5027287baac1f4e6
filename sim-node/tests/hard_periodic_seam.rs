//! docs/model.md §7.8: the periodic seam.
//!
//! In a periodic box x = 0 and x = L are the same line, so a contact that straddles the seam
//! must be computed through the minimum image exactly as the same contact in the middle of
//! the box. The test runs an overlapping, sliding pair (normal and shear damping on) across
//! the seam and the same pair shifted by L/2, and compares the velocity change of every
//! step, i.e. the forces, to 1e-12 of their size, with equal and unequal diameters, in a
//! 20 d0 box and in a 2.5 d0 box (where the cell list has a single column), with both
//! integrators. It then lets a colliding pair drift through the seam many times and checks
//! that positions stay in [0, L), that `x_unwrapped - x` is a whole number of widths, and
//! that the unwrapped mean position advances at the mean velocity (the pair accelerations
//! cancel, so it moves as a free particle).

mod common;

use common::*;
use msgs::ParticleState;

fn spec(integrator: &'static str, width_d0: f64) -> Spec {
    let mut s = Spec::quiet(2, integrator).with_dt(1e-5);
    s.width_d0 = width_d0;
    s.shear = Shear::PerS(1000.0);
    s
}

/// Velocity changes of both disks for `steps` steps, starting from `states`.
fn kicks(
    integrator: &'static str,
    width_d0: f64,
    states: &[ParticleState],
    steps: usize,
) -> Vec<[f64; 4]> {
    let scene = spec(integrator, width_d0).build();
    let mut sim = start(&scene, states);
    let mut before = sim.states();
    (0..steps)
        .map(|_| {
            sim.step().unwrap_or_else(|e| panic!("{e}"));
            let after = sim.states();
            let k = [
                after[0].vx - before[0].vx,
                after[0].vy - before[0].vy,
                after[1].vx - before[1].vx,
                after[1].vy - before[1].vy,
            ];
            before = after;
            k
        })
        .collect()
}

#[test]
fn a_contact_across_the_seam_gives_the_forces_of_the_shifted_contact() {
    for integrator in INTEGRATORS {
        for width_d0 in [20.0, 2.5] {
            for (d1, d2) in [(D0, D0), (0.8 * D0, 1.2 * D0)] {
                let l = width_d0 * D0;
                let y = 30.0 * D0;
                // Overlap ≈ 0.27 d0, sliding: every term of the pair law is active.
                let seam = [
                    state(l - 0.3 * D0, y, 0.05, -0.02, d1),
                    state(0.4 * D0, y + 0.2 * D0, -0.03, 0.04, d2),
                ];
                let shifted: Vec<ParticleState> = seam
                    .iter()
                    .map(|s| {
                        let x = (s.x + 0.5 * l) % l;
                        state(x, s.y, s.vx, s.vy, s.diameter)
                    })
                    .collect();
                let a = kicks(integrator, width_d0, &seam, 20);
                let b = kicks(integrator, width_d0, &shifted, 20);
                let scale = a[0].iter().fold(0.0f64, |m, v| m.max(v.abs()));
                assert!(scale > 0.0);
                let worst = a
                    .iter()
                    .zip(&b)
                    .flat_map(|(p, q)| p.iter().zip(q).map(|(u, v)| (u - v).abs()))
                    .fold(0.0, f64::max);
                eprintln!("{integrator} L = {width_d0} d0, d = {:.1}/{:.1}: max |Δv_seam - Δv_shifted| / |Δv| = {:.2e}", d1 / D0, d2 / D0, worst / scale);
                assert!(worst <= 1e-12 * scale, "{integrator} L = {width_d0}: seam and shifted forces differ by {worst:e} of {scale:e}");
            }
        }
    }
}

#[test]
fn displacements_unwrap_across_many_crossings() {
    for integrator in INTEGRATORS {
        let width_d0 = 4.0;
        let scene = spec(integrator, width_d0).build();
        let l = scene.width();
        let y = 30.0 * D0;
        let u = 1.0; // mean drift, m/s: one crossing every 4 ms
                     // Straddling the seam and closing on each other.
        let states = [
            state(l - 0.6 * D0, y, u + 0.2, 0.0, D0),
            state(0.5 * D0, y + 0.3 * D0, u - 0.2, 0.0, D0),
        ];
        let mean0 = 0.5 * (states[0].x_unwrapped + states[1].x_unwrapped);
        let mut sim = start(&scene, &states);
        let dt = sim.time_step();
        let mut touched = false;
        for _ in 0..5000 {
            sim.step().unwrap_or_else(|e| panic!("{e}"));
            let s = sim.states();
            touched |= !pair_overlaps(&s, l, true).is_empty();
            for p in &s {
                assert!(
                    (0.0..l).contains(&p.x),
                    "{integrator}: x = {} outside [0, L)",
                    p.x
                );
                let turns = (p.x_unwrapped - p.x) / l;
                assert!(
                    (turns - turns.round()).abs() < 1e-9,
                    "{integrator}: x_unwrapped - x = {turns} L"
                );
            }
        }
        let s = sim.states();
        let t = sim.steps() as f64 * dt;
        let mean = 0.5 * (s[0].x_unwrapped + s[1].x_unwrapped);
        let turns = ((s[0].x_unwrapped - s[0].x) / l).round();
        eprintln!(
            "{integrator}: {turns} crossings; mean unwrapped x moved {:.9e} m vs u t = {:.9e} m",
            mean - mean0,
            u * t
        );
        assert!(touched, "{integrator}: the pair never collided");
        assert!(turns >= 10.0, "{integrator}: only {turns} crossings");
        assert!(
            (mean - mean0 - u * t).abs() < 1e-9,
            "{integrator}: mean moved {} vs {}",
            mean - mean0,
            u * t
        );
    }
}
