//! Bad scene input gets a clear error, never a panic: property tests over thousands of
//! random overrides of a valid scene, and hand-written cases for each kind of mistake a user
//! makes. Every rejection names the file and the key, and says what would be accepted.

use msgs::scene::{Scene, SceneError};
use proptest::prelude::*;

const BASE: &str = include_str!("../../scenes/fig1b.toml");

fn parse(overrides: &[&str]) -> Result<Scene, SceneError> {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scene::parse(BASE, "fig1b.toml", &o)
}

fn rejected(overrides: &[&str], key: &str, allowed_contains: &str) {
    let e = parse(overrides).expect_err("must be refused");
    let m = e.to_string();
    assert_eq!(e.key, key, "{m}");
    assert!(m.contains("fig1b.toml") && m.contains(key), "{m}");
    assert!(
        e.allowed.contains(allowed_contains),
        "`{}` not in: {m}",
        allowed_contains
    );
}

/// Every key of the schema, and a few that are not.
const KEYS: &[&str] = &[
    "particles.count",
    "particles.diameter_mm",
    "particles.polydispersity",
    "particles.seed",
    "container.width_d0",
    "container.sides",
    "container.lid_height_d0",
    "plate.frequency_hz",
    "plate.amplitude_d0",
    "plate.modulation",
    "plate.initial_phase_rad",
    "contact.stiffness_per_s2",
    "contact.normal_damping_per_s",
    "contact.pair_restitution",
    "contact.pair_contact_time_ms",
    "contact.wall_restitution",
    "contact.wall_contact_time_ms",
    "contact.shear_damping_per_s",
    "contact.shear_damping_times_frequency",
    "contact.wall_shear",
    "contact.plate_shear",
    "contact.clip_attraction",
    "gravity.g_m_s2",
    "initial.placement",
    "initial.velocities",
    "initial.speed_m_s",
    "initial.height_factor",
    "run.integrator",
    "run.steps_per_cycle",
    "run.relax_cycles",
    "run.measure_cycles",
    "run.skip_stability_check",
    "scene.name",
    "plate.frequency",
    "particle.count",
    "run.steps",
];

fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|v| format!("{v:e}")),
        (-1e3f64..1e3).prop_map(|v| format!("{v}")),
        any::<i64>().prop_map(|v| v.to_string()),
        (0u64..100).prop_map(|v| v.to_string()),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("true".to_string()),
        Just("\"walls\"".to_string()),
        "[a-z]{0,8}".prop_map(|s| s),
        Just("[1, 2]".to_string()),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4000, ..ProptestConfig::default() })]

    #[test]
    fn random_overrides_never_panic_and_rejections_name_the_key(
        edits in proptest::collection::vec((0..KEYS.len(), value()), 1..4)
    ) {
        let overrides: Vec<String> = edits.iter().map(|(k, v)| format!("{}={}", KEYS[*k], v)).collect();
        match Scene::parse(BASE, "fig1b.toml", &overrides) {
            Ok(scene) => {
                // What is accepted is finite where it must be and survives the wire.
                prop_assert!(scene.time_step().is_finite() && scene.time_step() > 0.0);
                prop_assert_eq!(Scene::from_bytes(&scene.to_bytes()).unwrap(), scene);
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(m.contains("fig1b.toml"), "{}", m);
                prop_assert!(!e.allowed.is_empty(), "{}", m);
                prop_assert!(!e.key.is_empty(), "a rejected override must name its key: {}", m);
                prop_assert!(m.contains(&e.key), "{}", m);
            }
        }
    }
}

#[test]
fn counts_diameters_and_frequencies_must_be_positive() {
    rejected(&["particles.count=0"], "particles.count", "[1, 10000000]");
    rejected(&["particles.count=-3"], "particles.count", "u64");
    rejected(
        &["particles.diameter_mm=0"],
        "particles.diameter_mm",
        "(0, 1000]",
    );
    rejected(
        &["particles.diameter_mm=-1"],
        "particles.diameter_mm",
        "(0, 1000]",
    );
    rejected(
        &["plate.frequency_hz=0"],
        "plate.frequency_hz",
        "(0, 100000]",
    );
    rejected(
        &["plate.frequency_hz=-50"],
        "plate.frequency_hz",
        "(0, 100000]",
    );
}

#[test]
fn polydispersity_and_modulation_stay_in_their_ranges() {
    rejected(
        &["particles.polydispersity=2"],
        "particles.polydispersity",
        "[0, 2)",
    );
    rejected(
        &["particles.polydispersity=-0.1"],
        "particles.polydispersity",
        "[0, 2)",
    );
    rejected(&["plate.modulation=1.01"], "plate.modulation", "[0, 1]");
    rejected(&["plate.modulation=-0.5"], "plate.modulation", "[0, 1]");
}

#[test]
fn a_box_too_narrow_or_too_full_is_refused() {
    rejected(
        &["container.width_d0=2"],
        "container.width_d0",
        "largest disk",
    );
    rejected(
        &["container.sides=\"walls\"", "container.width_d0=1.2"],
        "container.width_d0",
        "largest disk",
    );
    rejected(
        &["container.lid_height_d0=5"],
        "particles.count",
        "lid_height_d0",
    );
}

#[test]
fn nan_and_infinity_are_refused_in_every_float_field() {
    for key in [
        "particles.diameter_mm",
        "particles.polydispersity",
        "container.width_d0",
        "plate.frequency_hz",
        "plate.amplitude_d0",
        "plate.modulation",
        "plate.initial_phase_rad",
        "contact.stiffness_per_s2",
        "contact.normal_damping_per_s",
        "gravity.g_m_s2",
        "initial.speed_m_s",
        "initial.height_factor",
    ] {
        for bad in ["nan", "inf", "-inf"] {
            let e = parse(&[&format!("{key}={bad}")]).expect_err(key);
            assert_eq!(e.key, key, "{e}");
            assert!(e.allowed.contains("range"), "{e}");
        }
    }
}

#[test]
fn missing_sections_and_unknown_keys_are_named() {
    let without_plate = BASE.replace("[plate]", "[plates]");
    let e = Scene::parse(&without_plate, "fig1b.toml", &[]).unwrap_err();
    assert_eq!(e.key, "plates", "{e}");
    assert!(e.allowed.contains("`plate`"), "{e}");
    let e = Scene::parse("[particles]\ncount = 3\n", "tiny.toml", &[]).unwrap_err();
    assert!(e.to_string().contains("missing field `container`"), "{e}");
    rejected(
        &["plate.frequncy_hz=50"],
        "plate.frequncy_hz",
        "frequency_hz",
    );
    rejected(&["run.integrator=rk4"], "run.integrator", "gear5");
}

#[test]
fn contact_forms_must_be_exactly_one_and_complete() {
    rejected(
        &["contact.pair_restitution=0.6"],
        "contact",
        "give both keys",
    );
    rejected(
        &[
            "contact.pair_restitution=0.6",
            "contact.pair_contact_time_ms=1",
        ],
        "contact",
        "exactly one",
    );
    rejected(
        &["contact.shear_damping_per_s=10"],
        "contact.shear_damping_times_frequency",
        "not both",
    );
}
