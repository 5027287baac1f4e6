//! docs/model.md §7.10: shear friction with a side wall.
//!
//! A disk hits a side wall obliquely (no gravity, far above a still plate): while it touches
//! the wall (the wall acts as a virtual d0 disk on its line, §2), its tangential velocity
//! obeys v_y' = -γ_s v_y, so it must decay as exp(-γ_s t), opposing the motion at every step,
//! and stay exactly constant before the contact. The test measures the decay between the
//! fifth step in contact and the fifth before the end (away from the entry and exit, which
//! fall between steps) against exp(-γ_s Δt) to 1e-4, and the total loss across the whole
//! contact against exp(-γ_s t_c), t_c = π / sqrt(Y - γ²/4) the wall contact time of §3, to
//! within the slop of one step at each end; at the left and the right wall, with both
//! integrators. With `contact.wall_shear = false` the tangential velocity must not change.

mod common;

use common::*;

const GAMMA_S: f64 = 1000.0;
const VY: f64 = 0.2;
const VX: f64 = 0.05;

struct Slide {
    /// (t, vy) of every step in contact.
    inside: Vec<(f64, f64)>,
    before: f64,
    after: f64,
    opposing: bool,
    dt: f64,
}

fn slide(integrator: &'static str, right_wall: bool, wall_shear: bool) -> Slide {
    let mut spec = Spec::quiet(1, integrator).with_dt(1e-5);
    spec.sides = "walls";
    spec.width_d0 = 10.0;
    spec.shear = Shear::PerS(GAMMA_S);
    spec.wall_shear = wall_shear;
    let scene = spec.build();
    let l = scene.width();
    let b = Boundaries::of(&scene);
    let (x0, vx) = if right_wall {
        (l - 1.01 * D0, VX)
    } else {
        (1.01 * D0, -VX)
    };
    let mut sim = start(&scene, &[state(x0, 30.0 * D0, vx, VY, D0)]);
    let dt = sim.time_step();
    let mut inside = Vec::new();
    let mut before = f64::NAN;
    let mut opposing = true;
    let mut last = VY;
    // Step of the first change of v_y, and of the first state inside the wall's reach: Gear
    // evaluates forces at predicted positions, so it may feel the wall one step before a
    // corrected position is inside it.
    let (mut first_change, mut first_touch) = (None, None);
    for k in 0..2000 {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        let s = sim.states()[0];
        let touching = !b.overlaps(&s, &sim.header()).is_empty();
        if s.vy != last && first_change.is_none() {
            first_change = Some(k);
            before = last;
        }
        if touching {
            first_touch.get_or_insert(k);
            inside.push((sim.steps() as f64 * dt, s.vy));
            if wall_shear {
                opposing &= s.vy < last && s.vy > 0.0;
            }
        }
        last = s.vy;
    }
    if wall_shear {
        let (c, t) = (
            first_change.expect("v_y never changed"),
            first_touch.expect("no contact"),
        );
        assert!(
            t >= c && t - c <= 1,
            "{integrator}: v_y first changed at step {c}, the disk touched the wall at step {t}"
        );
    }
    assert!(
        !inside.is_empty(),
        "{integrator}: the disk never reached the wall"
    );
    Slide {
        inside,
        before,
        after: last,
        opposing,
        dt,
    }
}

#[test]
fn tangential_speed_decays_as_exp_minus_gamma_s_t_in_wall_contact() {
    let (y, g) = READING_C;
    let tc = std::f64::consts::PI / (y - g * g / 4.0).sqrt();
    for integrator in INTEGRATORS {
        for right in [false, true] {
            let s = slide(integrator, right, true);
            let n = s.inside.len();
            let (t_a, v_a) = s.inside[4];
            let (t_b, v_b) = s.inside[n - 5];
            let measured = v_b / v_a;
            let expected = (-GAMMA_S * (t_b - t_a)).exp();
            let total = s.after / s.before;
            let total_expected = (-GAMMA_S * tc).exp();
            eprintln!(
                "{integrator} {} wall: {n} steps in contact; v_y ratio {measured:.6} vs exp(-γ_s Δt) = {expected:.6} (rel {:.1e}); whole contact {total:.4} vs exp(-γ_s t_c) = {total_expected:.4}",
                if right { "right" } else { "left" },
                (measured / expected - 1.0).abs()
            );
            assert!(
                s.opposing,
                "{integrator}: the wall friction did not oppose the motion at every step"
            );
            assert!(
                (measured / expected - 1.0).abs() < 1e-4,
                "{integrator}: ratio {measured} vs {expected}"
            );
            assert!(
                (total / total_expected - 1.0).abs() < 2.0 * GAMMA_S * s.dt,
                "{integrator}: whole contact {total} vs {total_expected}"
            );
        }
    }
}

#[test]
fn without_wall_shear_the_tangential_speed_is_kept() {
    for integrator in INTEGRATORS {
        let s = slide(integrator, false, false);
        assert!(
            s.inside.iter().all(|&(_, v)| v == VY),
            "{integrator}: v_y changed with wall_shear = false"
        );
        assert_eq!(s.after, VY);
    }
}
