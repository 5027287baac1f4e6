//! docs/model.md §7.7: a pair that starts deep inside each other.
//!
//! Initial conditions can be bad: a pair overlapping by 50 % of its contact distance, and a
//! pair with coincident centres (r = 0, where n = r/|r| is 0/0 and the engine must pick a
//! direction). Without gravity and far above a still plate, both must give finite
//! accelerations from the first step on, of the size of the elastic law (the velocity change
//! of the first step divided by dt is Y|δ| within 5 %, opposite for the two disks), and the
//! pair must separate within two contact times t_c of §3, flying apart afterwards, with both
//! integrators and in both readings (and with unequal diameters for the coincident case).

mod common;

use common::*;

fn contact_time(y: f64, g: f64) -> f64 {
    std::f64::consts::PI / (2.0 * y - g * g).sqrt()
}

/// Starts a pair at rest with centre distance `r0` (along x, or coincident if 0), returns
/// (|a| of each disk from the first step, steps until separated, relative speed afterwards).
fn release(
    integrator: &'static str,
    reading: (f64, f64),
    d1: f64,
    d2: f64,
    r0: f64,
) -> ([f64; 2], f64, f64) {
    let tc = contact_time(reading.0, reading.1);
    let dt = tc / 200.0;
    let scene = Spec::quiet(2, integrator)
        .reading(reading)
        .with_dt(dt)
        .build();
    let width = scene.width();
    let (xc, yc) = (0.5 * width, 30.0 * D0);
    let states = [
        state(xc - r0 / 2.0, yc, 0.0, 0.0, d1),
        state(xc + r0 / 2.0, yc, 0.0, 0.0, d2),
    ];
    let mut sim = start(&scene, &states);
    sim.step()
        .unwrap_or_else(|e| panic!("{integrator}: first step of a deep overlap failed: {e}"));
    let s = sim.states();
    assert!(
        all_finite(&s),
        "{integrator}: non-finite state after one step: {s:?}"
    );
    let acc = |k: usize| ((s[k].vx - states[k].vx).hypot(s[k].vy - states[k].vy)) / dt;
    let first = [acc(0), acc(1)];
    // Opposite directions.
    let dot = s[0].vx * s[1].vx + s[0].vy * s[1].vy;
    assert!(
        dot < 0.0,
        "{integrator}: the two disks are not pushed apart: {s:?}"
    );
    let limit = (2.0 * tc / dt) as u64;
    while !pair_overlaps(&sim.states(), width, true).is_empty() {
        assert!(
            sim.steps() <= limit,
            "{integrator}: still overlapping after two contact times"
        );
        sim.step().unwrap_or_else(|e| panic!("{e}"));
    }
    let steps = sim.steps() as f64;
    sim.run(100).unwrap_or_else(|e| panic!("{e}"));
    let s = sim.states();
    assert!(all_finite(&s));
    assert!(
        pair_overlaps(&s, width, true).is_empty(),
        "{integrator}: the pair touched again"
    );
    let (dx, dy) = (separation_x(&s[0], &s[1], width, true), s[1].y - s[0].y);
    let r = dx.hypot(dy);
    let speed = ((s[1].vx - s[0].vx) * dx + (s[1].vy - s[0].vy) * dy) / r;
    (first, steps * dt / tc, speed)
}

#[test]
fn half_overlapping_and_coincident_pairs_separate() {
    for integrator in INTEGRATORS {
        for (name, reading) in READINGS {
            for (what, d1, d2, r0) in [
                ("50 % overlap", D0, D0, 0.5 * D0),
                ("coincident centres", D0, D0, 0.0),
                (
                    "coincident centres, 0.75/1.25 d0",
                    0.75 * D0,
                    1.25 * D0,
                    0.0,
                ),
            ] {
                let (a, t, speed) = release(integrator, reading, d1, d2, r0);
                let expected = reading.0 * (0.5 * (d1 + d2) - r0);
                eprintln!(
                    "{integrator} reading {name}, {what}: |a| = {:.4e}, {:.4e} vs Y|δ| = {expected:.4e} m/s², separated after {t:.3} t_c, then {speed:.3} m/s apart",
                    a[0], a[1]
                );
                for ak in a {
                    assert!(
                        ak.is_finite() && (ak / expected - 1.0).abs() < 0.05,
                        "{integrator} {name} {what}: |a| = {ak} vs {expected}"
                    );
                }
                assert!(
                    t <= 2.0,
                    "{integrator} {name} {what}: separated after {t} t_c"
                );
                assert!(
                    speed > 0.0,
                    "{integrator} {name} {what}: not flying apart ({speed} m/s)"
                );
            }
        }
    }
}
