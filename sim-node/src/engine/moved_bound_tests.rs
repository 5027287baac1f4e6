//! The bound on the distance moved since the list build, which lets the final passes skip
//! the build positions: after every step, every particle's next force-evaluation position
//! (where the next drift or predictor puts it) is no farther from its build position than
//! the bound the step reported, with velocity Verlet and with Gear, walls and periodic
//! sides, one thread and two, through rebuilds; and the bound follows the farthest particle
//! closely enough that the build positions are seldom read.

use super::integrate::wrapped;
use super::{SimOptions, Simulation, Stepper};
use msgs::Scene;

fn scene(overrides: &[&str]) -> Scene {
    super::internals::repo_scene("fig3d.toml", overrides)
}

/// Where the next drift (Verlet, its arithmetic) or the last corrector's prediction (Gear)
/// puts every particle, x wrapped into [0, L) where periodic.
fn next_positions(sim: &Simulation) -> (Vec<f64>, Vec<f64>) {
    let p = &sim.now.particles;
    let (h, width, periodic) = (sim.physics.dt, sim.physics.width, sim.effects.periodic);
    let wrap = |x: f64| if periodic { wrapped(x, width) } else { x };
    match &sim.now.stepper {
        Stepper::Verlet(..) => {
            let half = 0.5 * h;
            let x = (0..p.len()).map(|i| wrap(p.x[i] + h * (p.vx[i] + half * p.ax[i])));
            let y = (0..p.len()).map(|i| p.y[i] + h * (p.vy[i] + half * p.ay[i]));
            (x.collect(), y.collect())
        }
        Stepper::Gear(g, ..) => (g.xp.iter().map(|&x| wrap(x)).collect(), g.yp.clone()),
    }
}

/// The largest distance of the next positions from the list-build ones (minimum image).
fn farthest(sim: &Simulation) -> f64 {
    let list = &sim.now.neighbours;
    let width = sim.physics.width;
    let (x, y) = next_positions(sim);
    let mut most: f64 = 0.0;
    for i in 0..x.len() {
        let mut dx = x[i] - list.x_build()[i];
        if sim.effects.periodic {
            dx -= width * (dx / width).round();
        }
        most = most.max(dx.hypot(y[i] - list.y_build()[i]));
    }
    most
}

fn check(overrides: &[&str], threads: usize, steps: u64) {
    let s = scene(overrides);
    let options = SimOptions {
        threads,
        ..SimOptions::default()
    };
    let mut sim = Simulation::with_options(&s, options).unwrap();
    let (mut tight, builds) = (0, sim.neighbour_builds());
    for k in 0..steps {
        sim.step().unwrap();
        let (far, bound) = (farthest(&sim), sim.now.neighbours.moved());
        assert!(far <= bound, "step {k}: {far} m moved, bound {bound}");
        // The bound follows the farthest particle, not the sum of every step's fastest
        // one (what keeps the reads of the build positions rare).
        tight += usize::from(bound < 1.5 * far + 1e-9);
    }
    let builds = sim.neighbour_builds() - builds;
    assert!(builds > 3, "the test must see rebuilds: {builds}");
    assert!(
        tight > steps as usize * 3 / 4,
        "the bound within 1.5× of the distance on {tight} of {steps} steps"
    );
}

#[test]
fn verlet_walls_one_thread() {
    check(
        &[
            "particles.count=2000",
            "container.width_d0=200",
            "run.integrator=verlet",
        ],
        1,
        3000,
    );
}

#[test]
fn verlet_periodic_two_threads() {
    check(
        &[
            "particles.count=4000",
            "container.width_d0=400",
            "container.sides=periodic",
            "run.integrator=verlet",
        ],
        2,
        3000,
    );
}

#[test]
fn gear_walls_one_thread_and_periodic_two() {
    check(
        &[
            "particles.count=2000",
            "container.width_d0=200",
            "run.integrator=gear5",
        ],
        1,
        3000,
    );
    check(
        &[
            "particles.count=4000",
            "container.width_d0=400",
            "container.sides=periodic",
            "run.integrator=gear5",
        ],
        2,
        3000,
    );
}
