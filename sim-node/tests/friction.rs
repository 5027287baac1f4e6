//! docs/model.md §9: rotation, Coulomb friction with a tangential spring, and the Hertz law,
//! tested against analytic results of rigid-body mechanics and of the one-body contact ODE.
//!
//! Every dynamic test runs both integrators of the frictional path. The lever
//! arm of a contact reaches the middle of the overlap, l = r + δ/2 (§9); where a rigid-disk
//! result assumes l = r, the test allows the model's δ/r, which it computes, and no more.
//! Touch times fall at fractions of a step (the initial gaps are not multiples of v h).

mod common;

use common::{start, state, D0};
use msgs::scene::Scene;
use msgs::ParticleState;
use sim_node::engine::{EngineError, Parameters, SimOptions, Simulation};

const R: f64 = D0 / 2.0;

/// The integrators, as the scene names them.
const INTEGRATORS: [&str; 2] = ["verlet", "gear5"];

/// A scene of `count` disks with a still plate (f = 10 Hz, A0 = 0), no gravity unless the
/// overrides give one, the linear law (Y, γ), and dt = 1/(10 · `steps`) s.
fn scene(
    integrator: &str,
    count: u64,
    sides: &str,
    y: f64,
    gamma: f64,
    steps: u64,
    overrides: &[&str],
) -> Scene {
    let text = format!(
        r#"
        [particles]
        count = {count}
        [container]
        width_d0 = 40
        sides = "{sides}"
        [plate]
        frequency_hz = 10
        amplitude_d0 = 0
        [contact]
        stiffness_per_s2 = {y}
        normal_damping_per_s = {gamma}
        [gravity]
        g_m_s2 = 0
        [run]
        integrator = "{integrator}"
        steps_per_cycle = {steps}
        "#
    );
    parse(&text, overrides).unwrap_or_else(|e| panic!("{e}"))
}

/// A Hertz scene: Y_H (m^-1/2 s⁻²), γ, a disk against the side walls.
fn hertz_scene(integrator: &str, y_h: f64, gamma: f64, steps: u64, overrides: &[&str]) -> Scene {
    let text = format!(
        r#"
        [particles]
        count = 1
        [container]
        width_d0 = 40
        sides = "walls"
        [plate]
        frequency_hz = 10
        amplitude_d0 = 0
        [contact]
        normal_law = "hertz"
        hertz_stiffness_per_s2_per_sqrt_m = {y_h}
        normal_damping_per_s = {gamma}
        hertz_max_overlap_d0 = 0.2
        [gravity]
        g_m_s2 = 0
        [run]
        integrator = "{integrator}"
        steps_per_cycle = {steps}
        "#
    );
    parse(&text, overrides).unwrap_or_else(|e| panic!("{e}"))
}

fn parse(text: &str, overrides: &[&str]) -> Result<Scene, msgs::scene::SceneError> {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scene::parse(text, "friction.toml", &o)
}

/// ω of particle `i` (id order).
fn omega(sim: &Simulation, i: usize) -> f64 {
    sim.rotation_states().expect("a rotating scene").0[i]
}

/// A disk that hits the left wall with normal speed `vn` and tangential (y) speed `vt`,
/// stepped until it has left the wall's reach: its state and ω before and after.
fn wall_impact(scene: &Scene, vn: f64, vt: f64) -> (ParticleState, ParticleState, f64) {
    let reach = R + D0 / 2.0;
    // A gap of 0.0123 d0: the touch falls inside a step.
    let x0 = reach + 0.0123 * D0;
    let s0 = state(x0, 20.0 * D0, -vn, vt, D0);
    let mut sim = start(scene, &[s0]);
    let mut touched = false;
    for _ in 0..2_000_000 {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        let s = sim.states()[0];
        if s.x < reach {
            touched = true;
        } else if touched {
            let w = sim.rotation_states().map_or(0.0, |r| r.0[0]);
            return (s0, s, w);
        }
    }
    panic!("the disk never left the wall");
}

/// Gross sliding: the tangential impulse is μ times the normal one at every step, so the
/// centre's tangential velocity changes by μ(1 + e)v_n, e measured from the normal
/// velocities (the dashpot is clipped, so the normal force never changes sign and its
/// impulse is (1 + e)v_n exactly). The spin follows from the torque: Δω = 2Δv_t l/r², so
/// the contact point's tangential velocity changes by μ(1 + e)v_n(1 + m r²/I) = 3μ(1 + e)v_n
/// for l = r; the model's l = r + δ/2 makes Δω r/(2Δv_t) fall short of 1 by less than
/// δ_max/(2r), δ_max ≤ v_n/√Y.
#[test]
fn oblique_wall_impact_in_gross_sliding_changes_v_t_by_mu_one_plus_e_v_n() {
    for integrator in INTEGRATORS {
        let (y, gamma, mu) = (5e6, 150.0, 0.1);
        let scene = scene(
            integrator,
            1,
            "walls",
            y,
            gamma,
            47_000,
            &[
                "contact.clip_attraction=true",
                &format!("friction.wall_mu={mu}"),
                "friction.wall_stiffness_ratio=1",
            ],
        );
        // k_t v_t h (the spring after one step) exceeds μ γ v_n (the limit at touch, where the
        // dashpot dominates), so the contact slides from the first step to the last.
        let (vn, vt) = (0.01, 0.05);
        let (before, after, w) = wall_impact(&scene, vn, vt);
        let e = after.vx / vn;
        assert!(e > 0.5 && e < 1.0, "e = {e}");
        let dvt = before.vy - after.vy;
        let predicted = mu * (1.0 + e) * vn;
        assert!(
            (dvt - predicted).abs() <= 1e-9 * predicted,
            "{integrator}: Δv_t = {dvt:.12e}, μ(1 + e)v_n = {predicted:.12e}"
        );
        // At the left wall t = (0, −1): v_t = −v_y + ω l, which friction drives towards 0.
        let spin_ratio = w * R / (2.0 * dvt);
        let delta_max = vn / y.sqrt();
        assert!(
            spin_ratio <= 1.0 && spin_ratio >= 1.0 - delta_max / (2.0 * R),
            "{integrator}: Δω r/(2Δv_t) = {spin_ratio}, allowed [1 − {:.2e}, 1]",
            delta_max / (2.0 * R)
        );
        let contact_point = (-after.vy + w * R) - (-before.vy);
        let rigid = 3.0 * predicted;
        assert!(
            (contact_point - rigid).abs() <= rigid * delta_max / R,
            "contact point: Δv_t = {contact_point:.6e}, μ(1 + e)v_n(1 + m r²/I) = {rigid:.6e}"
        );
        // Still sliding at the end: the contact point kept moving the same way.
        assert!(-after.vy + w * R < 0.0);
    }
}

/// Sticking: with a large μ and no damping the contact point's tangential velocity
/// oscillates on the spring at ω_t = √(k_t(1 + m r²/I)) = √(3 k_t) for the normal contact
/// time π/√Y, so the tangential restitution is β = −v_t'/v_t = −cos(π√(3 k_t/Y)), from
/// −cos(...) < 0 (the contact point keeps its direction) to nearly +1 at k_t/Y = 2/7.
#[test]
fn sticking_impact_has_the_tangential_restitution_of_k_t_over_k_n() {
    for integrator in INTEGRATORS {
        let y = 5e6;
        for kappa in [0.05_f64, 1.0 / 12.0, 0.2, 2.0 / 7.0] {
            let scene = scene(
                integrator,
                1,
                "walls",
                y,
                0.0,
                45_000,
                &[
                    "friction.wall_mu=500",
                    &format!("friction.wall_stiffness_ratio={kappa}"),
                ],
            );
            let (vn, vt) = (0.002, 0.002);
            let (before, after, w) = wall_impact(&scene, vn, vt);
            let (t_in, t_out) = (-before.vy, -after.vy + w * R);
            let beta = -t_out / t_in;
            let expected = -(std::f64::consts::PI * (3.0 * kappa).sqrt()).cos();
            assert!(
                (beta - expected).abs() < 5e-3,
                "{integrator}: k_t/Y = {kappa}: β = {beta:.5}, −cos(π√(3k_t/Y)) = {expected:.5}"
            );
            assert!((after.vx / vn - 1.0).abs() < 1e-3, "elastic normal law");
        }
    }
}

/// A disk on a plate tilted by θ (gravity g cos θ into the plate, g sin θ along it) rolls
/// without slipping, a = ⅔ g sin θ, when μ ≥ ⅓ tan θ, and slides at g(sin θ − μ cos θ)
/// when μ is below. With the lever arm l = r + δ/2 of the model, rolling is
/// a = g sin θ · 2λ²/(1 + 2λ²), λ = l/r, which the test meets to 1e-4 and ⅔ g sin θ to 1e-3.
#[test]
fn disk_on_an_incline_rolls_at_two_thirds_g_sin_theta_or_slides() {
    for integrator in INTEGRATORS {
        let (g, theta) = (10.0_f64, 20.0_f64.to_radians());
        let (y, gamma) = (5e7, 2000.0);
        let critical = theta.tan() / 3.0;
        for (mu, rolls) in [
            (2.0 * critical, true),
            (1.1 * critical, true),
            (0.9 * critical, false),
            (0.4 * critical, false),
        ] {
            let scene = scene(
                integrator,
                1,
                "periodic",
                y,
                gamma,
                10_000,
                &[
                    &format!("gravity.g_m_s2={}", g * theta.cos()),
                    &format!("gravity.x_m_s2={}", g * theta.sin()),
                    &format!("friction.plate_mu={mu}"),
                    "friction.plate_stiffness_ratio=0.2857",
                    "friction.plate_damping_per_s=3000",
                ],
            );
            let overlap = g * theta.cos() / y;
            let y0 = R + D0 / 2.0 - overlap;
            let mut sim = start(&scene, &[state(3.3 * D0, y0, 0.0, 0.0, D0)]);
            let dt = sim.time_step();
            let settle = 2000;
            sim.run(settle).unwrap();
            let (v1, w1) = (sim.states()[0].vx, omega(&sim, 0));
            let more = 3000;
            sim.run(more).unwrap();
            let (v2, w2) = (sim.states()[0].vx, omega(&sim, 0));
            let a = (v2 - v1) / (more as f64 * dt);
            let lambda = (R - overlap / 2.0) / R;
            if rolls {
                let model = g * theta.sin() * 2.0 * lambda * lambda / (1.0 + 2.0 * lambda * lambda);
                let rigid = 2.0 / 3.0 * g * theta.sin();
                assert!(
                    (a - model).abs() < 1e-4 * model,
                    "{integrator}: μ = {mu}: a = {a}, model {model}"
                );
                assert!(
                    (a - rigid).abs() < 1e-3 * rigid,
                    "{integrator}: μ = {mu}: a = {a}, ⅔ g sin θ = {rigid}"
                );
                let slip = v2 + w2 * R * lambda;
                assert!(
                    slip.abs() < 1e-4 * v2,
                    "{integrator}: μ = {mu}: contact point moves at {slip}"
                );
            } else {
                let sliding = g * (theta.sin() - mu * theta.cos());
                assert!(
                    (a - sliding).abs() < 1e-4 * sliding,
                    "{integrator}: μ = {mu}: a = {a}, g(sin θ − μ cos θ) = {sliding}"
                );
                let alpha = (w2 - w1) / (more as f64 * dt);
                let expected = -2.0 * mu * g * theta.cos() * lambda / R;
                assert!(
                    (alpha - expected).abs() < 1e-4 * expected.abs(),
                    "{integrator}: μ = {mu}: α = {alpha}, −2μ g cos θ l/r² = {expected}"
                );
            }
        }
    }
}

/// Two equal disks collide obliquely with spins, every law on (dashpot, γ_s, the Coulomb
/// spring with its damping): the angular momentum Σ m (x v_y − y v_x) + ½ m r² ω and the
/// momentum are conserved to round-off (one rounding of the terms per step at most: a
/// disk in free flight changes its x v_y by that much), because the levers l_i + l_j equal
/// the distance of the centres, so that the torques cancel the moment of the forces.
#[test]
fn angular_momentum_of_a_free_collision_is_conserved_to_round_off() {
    for integrator in INTEGRATORS {
        let scene = scene(
            integrator,
            2,
            "periodic",
            5e6,
            300.0,
            43_000,
            &[
                "contact.shear_damping_per_s=200",
                "friction.pair_mu=0.3",
                "friction.pair_stiffness_ratio=0.2857",
                "friction.pair_damping_per_s=100",
            ],
        );
        let states = [
            state(18.0 * D0, 20.0 * D0, 0.05, 0.012, D0),
            state(19.3 * D0, 20.4 * D0, -0.04, -0.02, D0),
        ];
        let mut sim = start(&scene, &states);
        let momenta = |sim: &Simulation| {
            let s = sim.states();
            let (w, _) = sim.rotation_states().unwrap();
            let mut l = 0.0;
            let mut scale = 0.0;
            let (mut px, mut py) = (0.0, 0.0);
            for (p, w) in s.iter().zip(&w) {
                let terms = [p.x * p.vy, -p.y * p.vx, 0.5 * R * R * w];
                l += terms.iter().sum::<f64>();
                scale += terms.iter().map(|t| t.abs()).sum::<f64>();
                px += p.vx;
                py += p.vy;
            }
            (l, scale, px, py)
        };
        let (l0, scale, px0, py0) = momenta(&sim);
        let w0 = omega(&sim, 0);
        let steps = 4000;
        sim.run(steps).unwrap();
        let (l1, _, px1, py1) = momenta(&sim);
        assert!(omega(&sim, 0) != w0, "the disks collided and spun up");
        assert!(
            (l1 - l0).abs() <= steps as f64 * f64::EPSILON * scale,
            "{integrator}: L changed by {:.3e} of {scale:.3e}",
            l1 - l0
        );
        assert!((px1 - px0).abs() < 1e-15 && (py1 - py0).abs() < 1e-15);
    }
}

/// ∫₀¹ du/√(1 − u^{5/2}) = (2/5) B(2/5, 1/2) = (2/5) Γ(2/5) Γ(1/2)/Γ(9/10).
fn hertz_integral() -> f64 {
    const GAMMA_2_5: f64 = 2.218_159_543_757_688;
    const GAMMA_9_10: f64 = 1.068_628_702_119_319_4;
    0.4 * GAMMA_2_5 * std::f64::consts::PI.sqrt() / GAMMA_9_10
}

/// A disk against a wall with the Hertz law: steps in contact, and the times it entered and
/// left the wall's reach (linear interpolation between steps), and the speed after.
fn hertz_impact(scene: &Scene, v: f64) -> (f64, f64) {
    let reach = R + D0 / 2.0;
    let mut sim = start(scene, &[state(reach + 0.0071 * D0, 20.0 * D0, -v, 0.0, D0)]);
    assert!(
        sim.rotation_states().is_none(),
        "Hertz alone does not rotate disks"
    );
    let dt = sim.time_step();
    let (mut last, mut t_in) = (sim.states()[0].x - reach, None);
    for k in 1..10_000_000u64 {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        let s = sim.states()[0];
        let gap = s.x - reach;
        let t = k as f64 * dt;
        let crossing = t - dt * gap / (gap - last);
        if last >= 0.0 && gap < 0.0 {
            t_in = Some(crossing);
        } else if last < 0.0 && gap >= 0.0 {
            return (crossing - t_in.expect("entered"), s.vx / v);
        }
        last = gap;
    }
    panic!("the disk never left the wall");
}

/// The Hertz law a = Y_H δ^{3/2} without damping: the contact lasts
/// t_c = 2 I δ_max/v, δ_max = (5v²/(4Y_H))^{2/5}, I = ∫₀¹ du/√(1 − u^{5/2}) ≈ 1.4716, so
/// t_c ∝ v^{−1/5}; and the disk leaves at the speed it came.
#[test]
fn hertz_contact_time_falls_as_v_to_the_minus_one_fifth() {
    for integrator in INTEGRATORS {
        let y_h = 2e9;
        let scene = hertz_scene(integrator, y_h, 0.0, 97_000, &[]);
        let mut times = Vec::new();
        for v in [0.03, 0.1, 0.3] {
            let (tc, e) = hertz_impact(&scene, v);
            let delta_max = (5.0 * v * v / (4.0 * y_h)).powf(0.4);
            let expected = 2.0 * hertz_integral() * delta_max / v;
            assert!(
                (tc - expected).abs() < 1e-3 * expected,
                "{integrator}: v = {v}: t_c = {tc:.6e}, 2Iδ_max/v = {expected:.6e}"
            );
            assert!((e - 1.0).abs() < 1e-4, "v = {v}: e = {e}");
            times.push((v, tc));
        }
        let (v0, t0) = times[0];
        for &(v, t) in &times[1..] {
            let slope = (t / t0).ln() / (v / v0).ln();
            assert!((slope + 0.2).abs() < 2e-3, "d ln t_c / d ln v = {slope}");
        }
    }
}

/// A head-on pair meets with the relative speed v: its overlap obeys δ'' = −2 Y_H δ^{3/2}
/// (each disk is pushed by Y_H δ^{3/2}), so it lasts 2 I δ_max/v with
/// δ_max = (5v²/(8Y_H))^{2/5}.
#[test]
fn a_hertz_pair_has_twice_the_stiffness_of_a_boundary_contact() {
    for integrator in INTEGRATORS {
        let y_h = 2e9;
        let scene = hertz_scene(
            integrator,
            y_h,
            0.0,
            97_000,
            &["particles.count=2", "container.sides=\"periodic\""],
        );
        let v = 0.1;
        let gap = 0.0137 * D0;
        let (x1, x2) = (20.0 * D0, 21.0 * D0 + gap);
        let mut sim = start(
            &scene,
            &[
                state(x1, 20.0 * D0, v / 2.0, 0.0, D0),
                state(x2, 20.0 * D0, -v / 2.0, 0.0, D0),
            ],
        );
        let dt = sim.time_step();
        let separation = |sim: &Simulation| {
            let s = sim.states();
            s[1].x - s[0].x - D0
        };
        let (mut last, mut t_in, mut tc) = (separation(&sim), None, None);
        for k in 1..100_000u64 {
            sim.step().unwrap();
            let gap = separation(&sim);
            let crossing = k as f64 * dt - dt * gap / (gap - last);
            if last >= 0.0 && gap < 0.0 {
                t_in = Some(crossing);
            } else if last < 0.0 && gap >= 0.0 {
                tc = Some(crossing - t_in.expect("entered"));
                break;
            }
            last = gap;
        }
        let tc = tc.expect("the pair separated");
        let expected = 2.0 * hertz_integral() * (5.0 * v * v / (8.0 * y_h)).powf(0.4) / v;
        assert!(
            (tc - expected).abs() < 1e-3 * expected,
            "{integrator}: t_c = {tc:.6e}, 2Iδ_max/v = {expected:.6e}"
        );
        let s = sim.states();
        assert!((s[0].vx + v / 2.0).abs() < 1e-4 * v && (s[1].vx - v / 2.0).abs() < 1e-4 * v);
    }
}

/// e of one-body contact δ'' = −a_n(δ) − γ δ', from δ = 0, δ' = v, integrated by RK4 at a
/// step far below the engine's, until δ < 0 again (the dashpot may pull at the end, as in
/// the paper's law).
fn reference_restitution(a_n: impl Fn(f64) -> f64, gamma: f64, v: f64) -> f64 {
    let h = 2e-9;
    let f = |d: f64, u: f64| (u, -a_n(d.max(0.0)) - gamma * u);
    let (mut d, mut u) = (0.0, v);
    loop {
        let k1 = f(d, u);
        let k2 = f(d + 0.5 * h * k1.0, u + 0.5 * h * k1.1);
        let k3 = f(d + 0.5 * h * k2.0, u + 0.5 * h * k2.1);
        let k4 = f(d + h * k3.0, u + h * k3.1);
        let (dn, un) = (
            d + h / 6.0 * (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0),
            u + h / 6.0 * (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1),
        );
        if dn < 0.0 {
            // The crossing between the two, by the velocity at the last step.
            return -(u + (un - u) * d / (d - dn)) / v;
        }
        (d, u) = (dn, un);
    }
}

/// With the linear law the restitution does not depend on the impact speed; with Hertz
/// and the plain dashpot γ v_n it does: the contact lasts longer at low speed
/// (t_c ∝ v^{−1/5}), so the dashpot takes more, and e rises with v. Both are compared with
/// a high-accuracy integration of the one-body ODE.
#[test]
fn restitution_is_constant_for_linear_and_rises_with_speed_for_hertz() {
    for integrator in INTEGRATORS {
        let gamma = 150.0;
        let slop = 2.5 * gamma * 1e-6;
        let y = 5e6;
        // The linear law on the frictional path (a Coulomb law between pairs selects it; a lone
        // disk has no pair).
        let linear = scene(
            integrator,
            1,
            "walls",
            y,
            gamma,
            100_000,
            &["friction.pair_mu=0.5", "friction.pair_stiffness_ratio=0.3"],
        );
        let mut es = Vec::new();
        for v in [0.03, 0.3] {
            let (_, e) = hertz_impact_linear(&linear, v);
            let reference = reference_restitution(|d| y * d, gamma, v);
            assert!(
                (e - reference).abs() < slop,
                "{integrator}: linear, v = {v}: e = {e}, ODE {reference}"
            );
            es.push(e);
        }
        assert!(
            (es[0] - es[1]).abs() < 2.0 * slop,
            "{integrator}: linear e at two speeds: {es:?}"
        );
        let y_h = 2e9;
        let hertz = hertz_scene(integrator, y_h, gamma, 100_000, &[]);
        let mut es = Vec::new();
        for v in [0.03, 0.3] {
            let (_, e) = hertz_impact(&hertz, v);
            let reference = reference_restitution(|d| y_h * d * d.sqrt(), gamma, v);
            assert!(
                (e - reference).abs() < slop,
                "{integrator}: Hertz, v = {v}: e = {e}, ODE {reference}"
            );
            es.push(e);
        }
        assert!(
            es[1] - es[0] > 20.0 * slop,
            "{integrator}: Hertz e at 0.03 and 0.3 m/s: {es:?}"
        );
    }
}

/// [`hertz_impact`] for a rotating scene (the linear law on the frictional path).
fn hertz_impact_linear(scene: &Scene, v: f64) -> (f64, f64) {
    let reach = R + D0 / 2.0;
    let mut sim = start(scene, &[state(reach + 0.0071 * D0, 20.0 * D0, -v, 0.0, D0)]);
    assert!(sim.effects().frictional);
    let mut touched = false;
    loop {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        let s = sim.states()[0];
        if s.x < reach {
            touched = true;
        } else if touched {
            return (0.0, s.vx / v);
        }
    }
}

/// μ = 0 and k_t = 0 select the paper's path: no rotation arrays, and the trajectory of the
/// same scene without a [friction] section, bit for bit. A μ above 0 selects the frictional
/// path.
#[test]
fn zero_friction_selects_the_papers_path_bit_for_bit() {
    for integrator in INTEGRATORS {
        let base = &format!(
            r#"
            [particles]
            count = 60
            [container]
            width_d0 = 12
            sides = "walls"
            [plate]
            frequency_hz = 50
            amplitude_d0 = 0.5
            [contact]
            stiffness_per_s2 = 5e6
            normal_damping_per_s = 500
            shear_damping_per_s = 40
            [run]
            integrator = "{integrator}"
            steps_per_cycle = 2000
            "#
        );
        let plain = parse(base, &[]).unwrap();
        let zero = parse(
            base,
            &[
                "friction.pair_mu=0",
                "friction.pair_stiffness_ratio=0",
                "friction.wall_mu=0",
                "friction.wall_stiffness_per_s2=0",
                "friction.plate_mu=0",
            ],
        )
        .unwrap();
        let mut a = Simulation::new(&plain).unwrap();
        let mut b = Simulation::new(&zero).unwrap();
        assert!(!b.effects().frictional && !b.effects().rotation);
        assert!(b.rotation_states().is_none());
        a.run(500).unwrap();
        b.run(500).unwrap();
        assert_eq!(common::state_bits(&a), common::state_bits(&b));
        for friction in [
            "friction.pair_mu=0.2",
            "friction.wall_mu=0.2",
            "friction.plate_mu=0.2",
        ] {
            let on = parse(
                base,
                &[
                    friction,
                    "friction.pair_stiffness_ratio=0.3",
                    "friction.wall_stiffness_ratio=0.3",
                    "friction.plate_stiffness_ratio=0.3",
                ],
            )
            .unwrap();
            let sim = Simulation::new(&on).unwrap();
            assert!(
                sim.effects().frictional && sim.effects().rotation,
                "{integrator}: {friction}"
            );
            assert!(sim.rotation_states().is_some());
        }
    }
}

/// The springs are kept by particle identities across list builds and reorders: a bed on
/// an incline (pairs and plate sticking and sliding, across the periodic seam) gives the
/// same trajectory, to the rounding of sums taken in another order, with a skin of 0.1 d0
/// (a build every few steps once the bed moves) and with one so wide that the list is
/// never rebuilt.
#[test]
fn springs_survive_list_builds_and_reorders() {
    for integrator in INTEGRATORS {
        let theta = 15.0_f64.to_radians();
        let scene = scene(
            integrator,
            12,
            "periodic",
            5e6,
            400.0,
            20_000,
            &[
                &format!("gravity.g_m_s2={}", 10.0 * theta.cos()),
                &format!("gravity.x_m_s2={}", 10.0 * theta.sin()),
                "friction.plate_mu=0.3",
                "friction.plate_stiffness_ratio=0.2857",
                "friction.pair_mu=0.4",
                "friction.pair_stiffness_ratio=0.2857",
                "friction.pair_damping_per_s=200",
            ],
        );
        // Two rows, the upper in the hollows of the lower, at rest, across the periodic
        // seam of the 40 d0 box (pairs by the minimum image from the start).
        let bottom = R + D0 / 2.0;
        let seam = |x: f64| if x >= 40.0 * D0 { x - 40.0 * D0 } else { x };
        let mut states = Vec::new();
        for k in 0..8 {
            let x = seam((36.0 + k as f64) * D0 * 1.0001);
            states.push(state(x, bottom, 0.0, 0.0, D0));
        }
        for k in 0..4 {
            let x = seam((36.5 + 2.0 * k as f64) * D0);
            states.push(state(x, bottom + 0.8661 * D0, 0.0, 0.0, D0));
        }
        let run = |skin_d0: f64| {
            let options = SimOptions {
                skin_d0,
                ..SimOptions::default()
            };
            let mut sim = Simulation::with_particles(&scene, options, &states).unwrap();
            sim.run(16_000).unwrap();
            // The allocation-free writer (the node's, into a loaned sample) puts every disk
            // at its id, as the allocating one does, after the reorders of the list builds.
            let (w, t) = sim.rotation_states().unwrap();
            let mut slots = vec![std::mem::MaybeUninit::uninit(); sim.particle_count()];
            assert!(sim.write_rotation_states(&mut slots));
            for (k, slot) in slots.iter().enumerate() {
                // SAFETY: `write_rotation_states` returned true: it wrote every slot.
                let r: msgs::RotationState = unsafe { slot.assume_init() };
                assert_eq!(
                    (r.omega.to_bits(), r.angle.to_bits()),
                    (w[k].to_bits(), t[k].to_bits())
                );
            }
            (
                sim.states(),
                sim.rotation_states().unwrap().0,
                sim.neighbour_builds(),
            )
        };
        let (a, wa, builds_a) = run(0.1);
        let (b, wb, builds_b) = run(15.0);
        assert!(
            builds_a > 20 && builds_b == 1,
            "{integrator}: builds: {builds_a}, {builds_b}"
        );
        let moved = a[0].x_unwrapped - states[0].x_unwrapped;
        assert!(moved > 2.0 * D0, "{integrator}: the bed moved {moved} m");
        for (k, (p, q)) in a.iter().zip(&b).enumerate() {
            assert!(
                (p.x_unwrapped - q.x_unwrapped).abs() < 1e-9 * D0,
                "{integrator}: particle {k}: x {} vs {}",
                p.x_unwrapped,
                q.x_unwrapped
            );
            assert!(
                (p.vx - q.vx).abs() < 1e-9,
                "{integrator}: particle {k}: vx {} vs {}",
                p.vx,
                q.vx
            );
            assert!(
                (wa[k] - wb[k]).abs() < 1e-6,
                "{integrator}: particle {k}: ω {} vs {}",
                wa[k],
                wb[k]
            );
        }
    }
}

/// Keys that make no sense together are refused, naming the key; so is a tilted gravity in
/// parameters set by hand for the paper's path.
#[test]
fn what_the_frictional_path_refuses_is_named() {
    let base = r#"
        [particles]
        count = 1
        [container]
        width_d0 = 10
        sides = "periodic"
        [plate]
        frequency_hz = 10
        amplitude_d0 = 0
        [contact]
        stiffness_per_s2 = 5e6
        normal_damping_per_s = 100
        [run]
        integrator = "verlet"
        steps_per_cycle = 10000
    "#;
    let cases: [(&[&str], &str); 6] = [
        (&["friction.pair_mu=0.2"], "friction.pair_mu"),
        (
            &["friction.wall_mu=0.2", "friction.wall_damping_per_s=10"],
            "friction.wall_mu",
        ),
        (&["gravity.x_m_s2=1"], "gravity.x_m_s2"),
        (
            &["contact.normal_law=\"hertz\""],
            "contact.hertz_stiffness_per_s2_per_sqrt_m",
        ),
        (
            &["contact.hertz_stiffness_per_s2_per_sqrt_m=1e9"],
            "contact.hertz_stiffness_per_s2_per_sqrt_m",
        ),
        (
            &[
                "friction.pair_mu=0.2",
                "friction.pair_stiffness_ratio=0.1",
                "friction.pair_stiffness_per_s2=1e5",
            ],
            "friction.pair_stiffness_per_s2",
        ),
    ];
    for (overrides, key) in cases {
        let e = parse(base, overrides).expect_err(&format!("{overrides:?} is refused"));
        assert_eq!(e.key, key, "{overrides:?}: {e}");
    }
    let scene = parse(base, &[]).unwrap();
    let mut parameters = Parameters::from_scene(&scene);
    parameters.physics.gravity_x = 1.0;
    match Simulation::from_parameters(&parameters, SimOptions::default()) {
        Err(EngineError::Unsupported { key, .. }) => assert_eq!(key, "gravity.x_m_s2"),
        other => panic!("a tilted gravity on the paper's path: {other:?}"),
    }
}

/// The stability check counts the tangential spring through rotation (3 k_t per contact
/// unit) and Hertz's stiffness at the stated overlap: a step the paper's bound admits is
/// refused once they are large, with the step count that passes, which then starts; for
/// both integrators, each at its own bound.
#[test]
fn the_step_bound_covers_the_tangential_spring_and_hertz() {
    for integrator in INTEGRATORS {
        let steps = if integrator == "verlet" { 400 } else { 4000 };
        let base = &format!(
            r#"
        [particles]
        count = 1
        [container]
        width_d0 = 10
        sides = "periodic"
        [plate]
        frequency_hz = 10
        amplitude_d0 = 0
        [contact]
        stiffness_per_s2 = 5e6
        normal_damping_per_s = 100
        [run]
        integrator = "{integrator}"
        steps_per_cycle = {steps}
    "#
        );
        let plain = parse(base, &[]).unwrap();
        Simulation::new(&plain)
            .unwrap_or_else(|e| panic!("{integrator}: the paper's bound admits the step: {e}"));
        for overrides in [
            &["friction.plate_mu=0.5", "friction.plate_stiffness_ratio=20"][..],
            &[
                "contact.normal_law=\"hertz\"",
                "contact.stiffness_per_s2=",
                "contact.hertz_stiffness_per_s2_per_sqrt_m=1e10",
            ][..],
        ] {
            let text = if overrides[0].contains("hertz") {
                base.replace("stiffness_per_s2 = 5e6", "")
            } else {
                base.to_string()
            };
            let o: Vec<&str> = overrides
                .iter()
                .copied()
                .filter(|o| !o.ends_with('='))
                .collect();
            let scene = parse(&text, &o).unwrap_or_else(|e| panic!("{e}"));
            let Err(EngineError::Unstable {
                min_steps_per_cycle,
                ..
            }) = Simulation::new(&scene)
            else {
                panic!("{integrator}: {overrides:?} is refused at {steps} steps per cycle");
            };
            let fixed = format!("run.steps_per_cycle={min_steps_per_cycle}");
            let scene = parse(&text, &[o, vec![fixed.as_str()]].concat()).unwrap();
            let sim = Simulation::new(&scene)
                .unwrap_or_else(|e| panic!("{integrator}: {overrides:?} at the advised step: {e}"));
            // Stable at the bound, but a Hertz contact is resolved coarsely there: said so.
            let hertz = overrides[0].contains("hertz");
            assert!(
                !hertz || sim.warnings().iter().any(|w| w.contains("coarsely")),
                "{integrator}: {overrides:?}: {:?}",
                sim.warnings()
            );
        }
    }
}

/// The books of the frictional path close: over a driven polydisperse bed with every law
/// on (B = 0, where the plate's slope the model ignores vanishes), Δ(energy) = plate work −
/// dissipation + asymmetry work up to a residual, the integration error, below 10⁻³ of the
/// plate work and falling when the step is halved, at least as h (the kinks of the dashpot
/// at touch are first order, docs/model.md §4; measured: Verlet about 4× per halving, Gear
/// about 2× from 10⁻⁶). The friction, springs and rotation it books are not negligible.
#[test]
fn the_energy_ledger_closes_on_the_frictional_path() {
    for integrator in INTEGRATORS {
        for hertz in [false, true] {
            let mut residuals = Vec::new();
            for steps in [5000, 10_000] {
                let law = if hertz {
                    "normal_law = \"hertz\"\nhertz_stiffness_per_s2_per_sqrt_m = 2e9"
                } else {
                    "stiffness_per_s2 = 5e6"
                };
                let stiffness = |k: &str| {
                    if hertz {
                        format!("friction.{k}_stiffness_per_s2=1.4e6")
                    } else {
                        format!("friction.{k}_stiffness_ratio=0.2857")
                    }
                };
                let text = format!(
                    r#"
                    [particles]
                    count = 40
                    polydispersity = 0.3
                    [container]
                    width_d0 = 8
                    sides = "walls"
                    [plate]
                    frequency_hz = 30
                    amplitude_d0 = 0.5
                    [contact]
                    {law}
                    normal_damping_per_s = 300
                    shear_damping_per_s = 100
                    [run]
                    integrator = "{integrator}"
                    steps_per_cycle = {steps}
                    "#
                );
                let scene = parse(
                    &text,
                    &[
                        "friction.pair_mu=0.5",
                        &stiffness("pair"),
                        "friction.pair_damping_per_s=50",
                        "friction.wall_mu=0.3",
                        &stiffness("wall"),
                        "friction.plate_mu=0.4",
                        &stiffness("plate"),
                    ],
                )
                .unwrap_or_else(|e| panic!("{e}"));
                let options = SimOptions {
                    energy_ledger: true,
                    ..SimOptions::default()
                };
                let mut sim =
                    Simulation::with_options(&scene, options).unwrap_or_else(|e| panic!("{e}"));
                sim.run(3 * steps).unwrap();
                let ledger = sim.friction_ledger().expect("books kept");
                let now = sim.friction_energy().unwrap();
                let residual = ledger.residual(&now) / ledger.plate_work;
                let what = format!("{integrator}, Hertz {hertz}, {steps} steps per cycle");
                assert!(
                    residual.abs() < 1e-3,
                    "{what}: residual {residual:.3e} of the plate work"
                );
                assert!(
                    ledger.dissipated_friction > 0.1 * ledger.plate_work,
                    "{what}: friction took {:.3e} of {:.3e}",
                    ledger.dissipated_friction,
                    ledger.plate_work
                );
                assert!(now.rotational > 0.0 && now.springs > 0.0, "{what}: {now:?}");
                assert!(
                    sim.energy_ledger().is_none(),
                    "the paper's books are not kept here"
                );
                residuals.push(residual.abs());
            }
            assert!(
                residuals[1] < 0.7 * residuals[0],
                "{integrator}, Hertz {hertz}: residuals {residuals:?} for dt and dt/2"
            );
        }
    }
}

/// A checkpoint of the frictional path carries ω, θ, the springs, Gear's derivatives and
/// the books: the resumed run gives the bits of the run that wrote it.
#[test]
fn a_resumed_frictional_run_gives_the_same_bits() {
    for integrator in INTEGRATORS {
        let text = format!(
            r#"
            [particles]
            count = 30
            polydispersity = 0.2
            [container]
            width_d0 = 6
            sides = "walls"
            [plate]
            frequency_hz = 30
            amplitude_d0 = 0.5
            [contact]
            stiffness_per_s2 = 5e6
            normal_damping_per_s = 300
            shear_damping_per_s = 100
            [friction]
            pair_mu = 0.5
            pair_stiffness_ratio = 0.2857
            wall_mu = 0.3
            wall_damping_per_s = 400
            plate_mu = 0.4
            plate_stiffness_ratio = 0.2857
            [run]
            integrator = "{integrator}"
            steps_per_cycle = 5000
            "#
        );
        let scene = parse(&text, &[]).unwrap();
        let options = SimOptions {
            energy_ledger: true,
            ..SimOptions::default()
        };
        let mut a = Simulation::with_options(&scene, options).unwrap();
        let two = SimOptions {
            threads: 2,
            ..options
        };
        let wide = Simulation::with_options(&scene, two).unwrap();
        assert_eq!(wide.threads_in_use(), 1, "{integrator}: one thread");
        assert!(wide.warnings().iter().any(|w| w.contains("one thread")));
        a.run(3000).unwrap();
        let bytes = a.checkpoint_bytes();
        let mut b = Simulation::resume(&scene, options, &bytes).unwrap_or_else(|e| panic!("{e}"));
        a.run(2000).unwrap();
        b.run(2000).unwrap();
        assert_eq!(
            common::state_bits(&a),
            common::state_bits(&b),
            "{integrator}"
        );
        assert_eq!(a.rotation_states(), b.rotation_states(), "{integrator}");
        assert_eq!(a.friction_ledger(), b.friction_ledger(), "{integrator}");
        let (w, _) = a.rotation_states().unwrap();
        assert!(
            w.iter().any(|&w| w != 0.0),
            "{integrator}: the disks rotate"
        );
    }
}

/// A grid of frictional scenes, from gentle to absurd (μ up to 5, k_t up to 50 Y, γ_t up to
/// 10⁴ s⁻¹, both laws, both integrators, coarse and fine steps): each starts and steps
/// with finite states, or is refused as unstable with a step count that then starts.
#[test]
fn frictional_scenes_start_or_are_refused_with_a_reason() {
    let (mut started, mut refused) = (0, 0);
    for integrator in INTEGRATORS {
        for hertz in [false, true] {
            for mu in [0.0, 0.1, 5.0] {
                for kappa in [0.0, 0.3, 50.0] {
                    for damping in [0.0, 1e4] {
                        for steps in [200, 2000] {
                            let law = if hertz {
                                "normal_law = \"hertz\"\nhertz_stiffness_per_s2_per_sqrt_m = 1e9"
                            } else {
                                "stiffness_per_s2 = 5e6"
                            };
                            let text = format!(
                                r#"
                                [particles]
                                count = 30
                                polydispersity = 0.4
                                [container]
                                width_d0 = 6
                                sides = "walls"
                                [plate]
                                frequency_hz = 50
                                amplitude_d0 = 0.5
                                [contact]
                                {law}
                                normal_damping_per_s = 300
                                shear_damping_per_s = 50
                                [friction]
                                pair_mu = {mu}
                                pair_stiffness_per_s2 = {k}
                                pair_damping_per_s = {damping}
                                wall_mu = {mu}
                                wall_stiffness_per_s2 = {k}
                                wall_damping_per_s = {damping}
                                plate_mu = {mu}
                                plate_stiffness_per_s2 = {k}
                                plate_damping_per_s = {damping}
                                [initial]
                                placement = "random"
                                velocities = "random"
                                [run]
                                integrator = "{integrator}"
                                steps_per_cycle = {steps}
                                "#,
                                k = kappa * 5e6
                            );
                            let what = format!("{integrator}, Hertz {hertz}, μ {mu}, k_t/Y {kappa}, γ_t {damping}, {steps} steps");
                            let scene = match parse(&text, &[]) {
                                Ok(s) => s,
                                Err(e) => {
                                    // Only a Coulomb law with neither stiffness nor damping.
                                    assert!(
                                        mu > 0.0 && kappa == 0.0 && damping == 0.0,
                                        "{what}: {e}"
                                    );
                                    assert_eq!(e.key, "friction.pair_mu");
                                    continue;
                                }
                            };
                            // None: started and stepped; Some(n): refused as unstable, n steps per cycle pass.
                            let run = |scene: &Scene| -> Option<u64> {
                                let mut sim = match Simulation::new(scene) {
                                    Ok(sim) => sim,
                                    Err(EngineError::Unstable {
                                        min_steps_per_cycle,
                                        ..
                                    }) => return Some(min_steps_per_cycle),
                                    Err(e) => panic!("{what}: {e}"),
                                };
                                for _ in 0..100 {
                                    match sim.step() {
                                        Ok(()) => {}
                                        Err(EngineError::NonFinite { .. }) => break,
                                        Err(e) => panic!("{what}: {e}"),
                                    }
                                }
                                assert!(common::all_finite(&sim.states()), "{what}");
                                if let Some((w, t)) = sim.rotation_states() {
                                    assert!(w.iter().chain(&t).all(|v| v.is_finite()), "{what}");
                                }
                                None
                            };
                            match run(&scene) {
                                None => started += 1,
                                Some(min_steps_per_cycle) => {
                                    refused += 1;
                                    assert!(min_steps_per_cycle > steps, "{what}");
                                    let fixed =
                                        format!("run.steps_per_cycle={min_steps_per_cycle}");
                                    let scene = parse(&text, &[&fixed]).unwrap();
                                    assert_eq!(run(&scene), None, "{what} at the advised step");
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    assert!(
        started > 20 && refused > 20,
        "started {started}, refused {refused}"
    );
}

/// γ_s given as γ_s·f follows a change of f on the frictional path too: a disk that rubs
/// along a wall after f is doubled moves as with γ_s = γ_s·f / 2f given outright.
#[test]
fn shear_that_follows_f_follows_it_on_the_frictional_path() {
    for integrator in INTEGRATORS {
        let base = &[
            "friction.wall_mu=0.2",
            "friction.wall_stiffness_ratio=0.2857",
        ][..];
        let follows = scene(
            integrator,
            1,
            "walls",
            5e6,
            200.0,
            40_000,
            &[base, &["contact.shear_damping_times_frequency=4000"]].concat(),
        );
        let fixed = scene(
            integrator,
            1,
            "walls",
            5e6,
            200.0,
            40_000,
            &[base, &["contact.shear_damping_per_s=200"]].concat(),
        );
        let disk = [state(
            R + D0 / 2.0 + 0.0123 * D0,
            20.0 * D0,
            -0.02,
            0.05,
            D0,
        )];
        let mut a = start(&follows, &disk);
        a.set_frequency(20.0).unwrap();
        let mut b = start(&fixed, &disk);
        a.run(3000).unwrap();
        b.run(3000).unwrap();
        assert_eq!(a.physics().shear_damping, 200.0);
        assert_eq!(
            common::state_bits(&a),
            common::state_bits(&b),
            "{integrator}"
        );
        assert_eq!(a.rotation_states(), b.rotation_states(), "{integrator}");
        assert!(
            b.states()[0].vx > 0.0,
            "{integrator}: the disk came off the wall"
        );
    }
}
