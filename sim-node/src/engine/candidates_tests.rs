//! The boundary candidates: every particle that touches the plate, a side wall or the lid at a
//! force evaluation is one of them, through rebuilds and through a drive change that raises
//! the plate (the final passes visit no other particle for the boundaries).

use super::boundary::{for_each_boundary_contact, Fx};
use super::{SimOptions, Simulation};
use msgs::Scene;

fn scene(file: &str, overrides: &[&str]) -> Scene {
    super::internals::repo_scene(file, overrides)
}

/// Particles touching a boundary now that are not candidates, the number touching one, and
/// the number touching the lid (normal pointing up).
/// With velocity Verlet the positions at the end of a step are those of its force
/// evaluation (the kick changes only velocities).
fn missed(sim: &Simulation) -> (Vec<usize>, usize, usize) {
    let d = &sim.now;
    let plate = d.plate.now(sim.physics.width);
    let p = &d.particles;
    let (mut missed, mut touching, mut lid) = (Vec::new(), 0, 0);
    for i in 0..p.len() {
        let mut touches = false;
        let mut on_lid = false;
        let mut touch = |c: super::boundary::BoundaryContact| {
            touches = true;
            on_lid |= c.ny > 0.0;
        };
        let (law, x, y, r) = (&d.boundary_law, p.x[i], p.y[i], p.radius_of(i));
        // Plate and lid (infinitely high without one) always; walls where the scene has them.
        if sim.effects.periodic {
            type Periodic = Fx<false, false, false, true, true, true>;
            for_each_boundary_contact::<Periodic>(law, &plate, x, y, r, &mut touch);
        } else {
            type Walls = Fx<true, false, false, true, true, true>;
            for_each_boundary_contact::<Walls>(law, &plate, x, y, r, &mut touch);
        }
        lid += usize::from(on_lid);
        if touches {
            touching += 1;
            if d.near.near.binary_search(&(i as u32)).is_err() {
                missed.push(i);
            }
        }
    }
    (missed, touching, lid)
}

/// Runs `steps` steps checking the candidates after each; returns the lid contacts seen.
fn check(s: &Scene, steps: u64, raise_at: Option<u64>) -> usize {
    let mut sim = Simulation::with_options(s, SimOptions::default()).unwrap();
    let (mut touching, mut lid, mut builds) = (0, 0, sim.neighbour_builds());
    for k in 0..steps {
        if Some(k) == raise_at {
            let a0 = sim.plate().amplitude;
            sim.set_amplitude(2.0 * a0).unwrap();
        }
        sim.step().unwrap();
        let (missed, now, on_lid) = missed(&sim);
        lid += on_lid;
        assert!(
            missed.is_empty(),
            "step {k}: touching but not candidates: {missed:?}"
        );
        touching += now;
    }
    builds = sim.neighbour_builds() - builds;
    assert!(
        touching > steps as usize,
        "the test must see contacts: {touching}"
    );
    assert!(builds > 2, "and rebuilds: {builds}");
    let n = sim.particle_count();
    assert!(sim.now.near.near.len() < n / 2, "candidates are a minority");
    lid
}

#[test]
fn walls_and_plate_are_found_through_rebuilds() {
    let s = scene(
        "fig3d.toml",
        &[
            "particles.count=600",
            "container.width_d0=30",
            "run.integrator=verlet",
        ],
    );
    check(&s, 3000, None);
}

#[test]
fn a_drive_change_that_raises_the_plate_keeps_them_complete() {
    let s = scene(
        "fig3d.toml",
        &[
            "particles.count=300",
            "container.width_d0=30",
            "run.integrator=verlet",
        ],
    );
    check(&s, 3000, Some(500));
}

#[test]
fn the_lid_is_found() {
    let s = scene(
        "fig1b.toml",
        &["container.lid_height_d0=12", "run.integrator=verlet"],
    );
    assert!(check(&s, 3000, None) > 0, "the lid must be touched");
}

#[test]
fn the_clipped_law_changes_no_candidate() {
    let s = scene(
        "fig1b.toml",
        &[
            "container.lid_height_d0=12",
            "contact.clip_attraction=true",
            "run.integrator=verlet",
        ],
    );
    assert!(check(&s, 3000, None) > 0, "the lid must be touched");
}
