//! The engine's building blocks, for the crate's own benchmarks, examples and soundness
//! tests: **unstable**, behind the `internals` feature, outside semver. A user of the engine
//! needs none of this: [`Simulation`](super::Simulation) and the types around it are the
//! library. Everything here is safe to call; the raw views are what the step's threads
//! share, and their types keep them from outliving or racing on what they view:
//!
//! A raw view borrows its particles, so it cannot outlive them:
//!
//! ```compile_fail,E0597
//! use sim_node::engine::internals::Particles;
//! let view = {
//!     let mut p = Particles::default();
//!     p.raw()
//! };
//! let _ = view.n;
//! ```
//!
//! (while one that does not outlive them compiles:)
//!
//! ```
//! use sim_node::engine::internals::Particles;
//! let mut p = Particles::default();
//! let view = p.raw();
//! assert_eq!(view.n, 0);
//! ```
//!
//! Nor can the particles be resized while a view of them lives:
//!
//! ```compile_fail,E0499
//! use sim_node::engine::internals::Particles;
//! let mut p = Particles::default();
//! let view = p.raw();
//! p.x.push(1.0);
//! let _ = view.n;
//! ```
//!
//! The pool runs one fork-join at a time: it is not `Sync`, so no two threads can call
//! [`Pool::run`] at once (nor can a job reach its own pool):
//!
//! ```compile_fail,E0277
//! fn shared_between_threads<T: Sync>() {}
//! shared_between_threads::<sim_node::engine::internals::Pool>();
//! ```
//!
//! (though it may move to another thread:)
//!
//! ```
//! fn movable<T: Send>() {}
//! movable::<sim_node::engine::internals::Pool>();
//! ```
//!
//! A neighbour list is made only by its build, which checks every index it lists: its
//! fields cannot be set from outside.
//!
//! ```compile_fail,E0616
//! let list = sim_node::engine::internals::NeighbourList::new(0.1, false);
//! let _ = &list.partners;
//! ```

use std::path::Path;

use msgs::Scene;

pub use super::grid::CellGrid;
pub use super::neighbours::NeighbourList;
pub use super::par::Pool;
pub use super::particles::{Particles, ParticlesRaw};
pub use super::phase_timers::report as phase_report;

/// A scene of the repository's `scenes/` folder with `key=value` overrides, as the crate's
/// tests, examples and benchmarks load them. Panics with the file and the reason if it does
/// not load: a test's scene is part of the test.
pub fn repo_scene<S: AsRef<str>>(file: &str, overrides: &[S]) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../scenes")
        .join(file);
    let overrides: Vec<String> = overrides.iter().map(|s| s.as_ref().to_string()).collect();
    Scene::load(&path, &overrides).unwrap_or_else(|e| panic!("scenes/{file}: {e}"))
}
