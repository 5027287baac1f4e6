//! docs/model.md §7.11: an overdamped pair (10× γ).
//!
//! With γ ten times the reading's value, γ² > 2Y and the relative coordinate of a pair is an
//! overdamped oscillator: after first touch the overlap grows to a maximum and then creeps
//! back towards zero without ever reaching it, so the analytic restitution is 0 (§3). The
//! test collides a head-on pair (no gravity, far above a still plate) in both readings with
//! both integrators, at the step the engine accepts, and follows it for 15 slow decay times
//! 1/λ, λ = γ - sqrt(γ² - 2Y). It asserts that the pair never separates (no rebound), that
//! the relative normal velocity changes sign exactly once (approach, then the slow release:
//! no overshoot into a second reversal), and that the creep matches the slow mode: the
//! release speed decays by e^{-λ t} within 2 % over the last ten decay times.

mod common;

use common::*;

const V0: f64 = 0.1;

#[test]
fn overdamped_pair_never_rebounds_nor_overshoots() {
    for integrator in INTEGRATORS {
        for (name, (y, g)) in READINGS {
            let gamma = 10.0 * g;
            assert!(gamma * gamma > 2.0 * y);
            let lambda = gamma - (gamma * gamma - 2.0 * y).sqrt();
            // The engine's bound for a pair (§4 rule), with a margin, and at least 200 steps per 1/λ.
            let fastest = (3.0 * y).sqrt().max(3.0 * gamma);
            let product = if integrator == "gear5" { 0.15 } else { 0.8 };
            let dt = (0.9 * product / fastest).min(1.0 / (200.0 * lambda));
            let scene = Spec::quiet(2, integrator)
                .reading((y, gamma))
                .with_dt(dt)
                .build();
            let width = scene.width();
            let (xc, yc) = (0.5 * width, 30.0 * D0);
            let gap = 1.02 * D0;
            let mut sim = start(
                &scene,
                &[
                    state(xc - gap / 2.0, yc, V0, 0.0, D0),
                    state(xc + gap / 2.0, yc, -V0, 0.0, D0),
                ],
            );
            // v_ij·n: positive while approaching.
            let approach = |s: &[msgs::ParticleState]| s[0].vx - s[1].vx;
            let mut reversals = 0;
            let mut last_sign = 1.0;
            let mut touched_at = None;
            let steps = (15.0 / lambda / dt) as u64 + (0.02 * D0 / (2.0 * V0) / dt) as u64 + 10;
            let mut trace = Vec::new();
            for k in 0..steps {
                sim.step().unwrap_or_else(|e| panic!("{e}"));
                let s = sim.states();
                let overlapping = !pair_overlaps(&s, width, true).is_empty();
                if overlapping && touched_at.is_none() {
                    touched_at = Some(k);
                }
                if touched_at.is_some() {
                    assert!(overlapping, "{integrator} reading {name}: the overdamped pair separated at step {k}: a rebound");
                    let v = approach(&s);
                    if v != 0.0 && v.signum() != last_sign {
                        reversals += 1;
                        last_sign = v.signum();
                    }
                    trace.push((k as f64 * dt, v));
                }
            }
            assert_eq!(
                reversals, 1,
                "{integrator} reading {name}: the relative velocity reversed {reversals} times"
            );
            // The release follows the slow mode: v ∝ e^{-λt} late in the contact.
            let n = trace.len();
            let (t_a, v_a) = trace[n - (10.0 / lambda / dt) as usize];
            let (t_b, v_b) = trace[n - 1];
            let rate = -(v_b / v_a).ln() / (t_b - t_a);
            eprintln!("{integrator} reading {name}: γ = {gamma}, reversals = {reversals}, release decay rate {rate:.2} vs λ = {lambda:.2} s⁻¹, final release speed {:.2e} m/s", -v_b);
            assert!(
                (rate / lambda - 1.0).abs() < 0.02,
                "{integrator} reading {name}: decay rate {rate} vs λ = {lambda}"
            );
        }
    }
}
