//! The scene as JSON, for subscribers that cannot decode the bincode scene service (Python).
//!
//! The document holds the scene's keys as the TOML has them (after `--set` overrides) and,
//! under `derived`, the quantities an analysis would otherwise recompute from them in its own
//! floating point: L and d0 in m, dt, the scene id and the region geometry's inputs. Numbers
//! are printed so that they read back bit for bit (serde_json writes the shortest exact form).

use msgs::Scene;
use serde_json::json;

/// Format version of the document; a reader refuses a version it does not know.
pub const FORMAT: &str = "granular.SceneJson.v1";

/// The UTF-8 JSON bytes published on `granular/scene/json`.
pub fn scene_json(scene: &Scene) -> Vec<u8> {
    let doc = json!({
        "format": FORMAT,
        "scene": scene,
        "derived": {
            "scene_id": scene.id(),
            "particle_count": scene.particles.count,
            "d0_m": scene.d0(),
            "width_m": scene.width(),
            "amplitude_m": scene.amplitude(),
            "time_step_s": scene.time_step(),
            "gravity_m_s2": scene.gravity.g_m_s2,
            "sides": scene.container.sides,
            "relax_cycles": scene.run.relax_cycles,
            "measure_cycles": scene.run.measure_cycles,
            // Whether the run publishes `granular/states/rotation` (docs/model.md §9).
            "rotates": msgs::bus::rotates(scene),
        },
    });
    serde_json::to_vec(&doc).expect("a scene serialises to JSON")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The document reads back to the same scene and its derived numbers are exact.
    #[test]
    fn json_scene_round_trips_exactly() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/fig1b.toml");
        let scene = Scene::load(&path, &["run.relax_cycles=3".to_string()]).unwrap();
        let doc: serde_json::Value = serde_json::from_slice(&scene_json(&scene)).unwrap();
        assert_eq!(doc["format"], FORMAT);
        let back: Scene = serde_json::from_value(doc["scene"].clone()).unwrap();
        assert_eq!(back, scene);
        let derived = &doc["derived"];
        assert_eq!(derived["scene_id"].as_u64(), Some(scene.id()));
        assert_eq!(derived["width_m"].as_f64(), Some(scene.width()));
        assert_eq!(derived["d0_m"].as_f64(), Some(scene.d0()));
        assert_eq!(derived["time_step_s"].as_f64(), Some(scene.time_step()));
        assert_eq!(derived["relax_cycles"], 3);
        assert_eq!(derived["sides"], "periodic");
        assert_eq!(derived["rotates"], false);
    }
}
