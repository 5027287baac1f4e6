//! The paper's two initial conditions, seeded: the same seed gives the same bits, another
//! seed another bed; random placement fills a region 7 times the dense-packing height with
//! no overlaps; regular placement starts in rows on the bottom, touching nothing.

use msgs::Scene;
use sim_node::engine::Simulation;

fn scene(overrides: &[&str]) -> Scene {
    let path = format!("{}/../scenes/fig1b.toml", env!("CARGO_MANIFEST_DIR"));
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scene::load(path.as_ref(), &overrides).unwrap()
}

fn min_gap_d0(s: &Scene, sim: &Simulation) -> f64 {
    let st = sim.states();
    let l = s.width();
    let mut worst = f64::INFINITY;
    for i in 0..st.len() {
        for j in i + 1..st.len() {
            let mut dx = st[j].x - st[i].x;
            dx -= l * (dx / l).round();
            let dy = st[j].y - st[i].y;
            let gap = (dx * dx + dy * dy).sqrt() - (st[i].diameter + st[j].diameter) / 2.0;
            worst = worst.min(gap);
        }
    }
    worst / s.d0()
}

#[test]
fn same_seed_same_bits_other_seed_other_bed() {
    for placement in ["regular", "random"] {
        let p = format!("initial.placement={placement}");
        let a = scene(&[&p, "initial.velocities=random", "particles.seed=7"]);
        let b = scene(&[&p, "initial.velocities=random", "particles.seed=8"]);
        let mut s1 = Simulation::new(&a).unwrap();
        let mut s2 = Simulation::new(&a).unwrap();
        let s3 = Simulation::new(&b).unwrap();
        assert_ne!(
            s1.states(),
            s3.states(),
            "{placement}: seeds 7 and 8 gave the same bed"
        );
        s1.run(3000).unwrap();
        s2.run(3000).unwrap();
        let (x, y) = (s1.states(), s2.states());
        assert!(x
            .iter()
            .zip(&y)
            .all(|(p, q)| p.x.to_bits() == q.x.to_bits() && p.vy.to_bits() == q.vy.to_bits()));
    }
}

#[test]
fn random_placement_fills_seven_dense_heights_without_overlap() {
    let s = scene(&["initial.placement=random"]);
    let sim = Simulation::new(&s).unwrap();
    assert!(min_gap_d0(&s, &sim) >= 0.0, "random placement overlaps");
    let st = sim.states();
    // Dense (hexagonal) height of 200 disks of mean square diameter 1 + w²/12 in L = 20 d0.
    let dense = 200.0 * 3f64.sqrt() / 2.0 * (1.0 + 0.25 / 12.0) / 20.0;
    let top = st.iter().map(|p| p.y / s.d0()).fold(0.0, f64::max);
    assert!(
        top > 0.8 * 7.0 * dense && top < 7.0 * dense + 2.0,
        "top {top} d0 for a region of {} d0",
        7.0 * dense
    );
}

#[test]
fn regular_placement_starts_in_rows_touching_nothing() {
    let s = scene(&[]);
    let sim = Simulation::new(&s).unwrap();
    let gap = min_gap_d0(&s, &sim);
    assert!(gap > -1e-12, "regular rows overlap by {gap} d0");
    let lowest = sim
        .states()
        .iter()
        .map(|p| p.y)
        .fold(f64::INFINITY, f64::min);
    // The first row rests on the plate's rest line: y = (d_max + d0)/2.
    assert!((lowest / s.d0() - (1.25 + 1.0) / 2.0).abs() < 1e-12);
}

#[test]
fn random_placement_that_cannot_fit_is_refused_with_the_fix() {
    let s = scene(&["initial.placement=random", "initial.height_factor=1"]);
    let e = Simulation::new(&s).unwrap_err().to_string();
    assert!(e.contains("initial.height_factor"), "{e}");
}

#[test]
fn between_walls_nothing_starts_pressed_into_a_wall() {
    for placement in ["regular", "random"] {
        let path = format!("{}/../scenes/fig3a.toml", env!("CARGO_MANIFEST_DIR"));
        let s = Scene::load(path.as_ref(), &[format!("initial.placement={placement}")]).unwrap();
        let sim = Simulation::new(&s).unwrap();
        let (d0, l) = (s.d0(), s.width());
        for p in sim.states() {
            // A wall acts as a virtual disk of diameter d0 centred on the wall line.
            let reach = (p.diameter + d0) / 2.0;
            assert!(
                p.x >= reach - 1e-12 && l - p.x >= reach - 1e-12,
                "{placement}: x = {} d0",
                p.x / d0
            );
        }
        assert!(min_gap_d0(&s, &sim) > -1e-12, "{placement}: disks overlap");
    }
}
