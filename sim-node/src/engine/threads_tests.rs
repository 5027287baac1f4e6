//! The step on several threads: deterministic, and the same physics as on one thread (the
//! pair sums differ only in order, so the trajectories agree to rounding over a short run).

use super::{SimOptions, Simulation};
use msgs::Scene;

fn scene(file: &str, overrides: &[String]) -> Scene {
    super::internals::repo_scene(file, overrides)
}

fn wide(file: &str, n: u64, integrator: &str) -> Scene {
    scene(
        file,
        &[
            format!("particles.count={n}"),
            format!("container.width_d0={}", n / 10),
            format!("run.integrator={integrator}"),
        ],
    )
}

fn with_threads(s: &Scene, threads: usize) -> Simulation {
    Simulation::with_options(
        s,
        SimOptions {
            threads,
            ..SimOptions::default()
        },
    )
    .unwrap()
}

fn max_difference(a: &Simulation, b: &Simulation) -> f64 {
    a.states()
        .iter()
        .zip(b.states())
        .map(|(p, q)| {
            [
                (p.x - q.x) / 1e-3,
                (p.y - q.y) / 1e-3,
                (p.x_unwrapped - q.x_unwrapped) / 1e-3,
                p.vx - q.vx,
                p.vy - q.vy,
            ]
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()))
        })
        .fold(0.0, f64::max)
}

#[test]
fn threads_agree_with_one_thread_and_repeat_exactly() {
    for (file, integrator) in [
        ("fig3d.toml", "verlet"),
        ("fig3d.toml", "gear5"),
        ("fig1b.toml", "verlet"),
        ("fig1b.toml", "gear5"),
    ] {
        let s = wide(file, 4000, integrator);
        let mut one = with_threads(&s, 1);
        let mut two = with_threads(&s, 2);
        let mut again = with_threads(&s, 2);
        let mut three = with_threads(&s, 3);
        for _ in 0..4 {
            one.run(150).unwrap();
            two.run(150).unwrap();
            again.run(150).unwrap();
            three.run(150).unwrap();
            let d = max_difference(&one, &two);
            assert!(
                d < 1e-9,
                "{file} {integrator}: 1 vs 2 threads differ by {d:e}"
            );
            let d = max_difference(&one, &three);
            assert!(
                d < 1e-9,
                "{file} {integrator}: 1 vs 3 threads differ by {d:e}"
            );
            assert_eq!(
                max_difference(&two, &again),
                0.0,
                "{file} {integrator}: two runs on 2 threads differ"
            );
        }
        assert!(one.neighbour_builds() > 1, "the run must rebuild the list");
        assert_eq!(one.neighbour_builds(), two.neighbour_builds());
    }
}

#[test]
fn a_narrow_box_runs_on_one_thread_with_the_same_bits() {
    let s = scene("fig1b.toml", &[]);
    let mut one = with_threads(&s, 1);
    let mut many = with_threads(&s, 8);
    one.run(300).unwrap();
    many.run(300).unwrap();
    assert_eq!(max_difference(&one, &many), 0.0);
}
