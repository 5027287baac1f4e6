//! The analysis of the vibrated granular bed, free of any message bus: it turns samples
//! (a [`msgs::StepHeader`] and the particles, in id order) into the paper's measurements
//! and figures.
//!
//! - [`CycleAnalysis`]: relaxation, per-cycle blocks of v1, v2 and ⟨E⟩ with error bars, the
//!   coarse-grained velocity field, displacements and the last snapshot (docs/model.md §5).
//! - [`Summary`]: the numbers of an epoch for summary.json.
//! - [`csv`]: tables of blocks, the field and the displacements.
//! - [`plot`]: Fig. 1a/3a (displacements), Fig. 1b/3b (snapshot with the velocity field) and
//!   Fig. 2/4 (series with error bars), as PNG and SVG with an embedded font.
//! - [`outputs`]: all files of an epoch in one call ([`write_epoch_outputs`]).
//! - [`surface`]: the bed surface per column of the field (the heap at the wall).
//! - [`fits`]: the figures' least-squares fits with their covariance, and the bootstrap of a
//!   series' peak.
//!
//! The bus node (`node`) and the headless runner feed the same [`CycleAnalysis`], so a run on
//! the bus and a run in one process produce the same files.
//!
//! ```
//! use analysis_node::{AnalysisConfig, CycleAnalysis, Progress};
//! use msgs::{ParticleState, Scene, StepHeader};
//!
//! let scene = Scene::parse(
//!     r#"
//!     [particles]
//!     count = 2
//!     [container]
//!     width_d0 = 20
//!     sides = "periodic"
//!     [plate]
//!     frequency_hz = 50
//!     amplitude_d0 = 0.5
//!     [contact]
//!     stiffness_per_s2 = 5e6
//!     normal_damping_per_s = 500
//!     [run]
//!     integrator = "verlet"
//!     steps_per_cycle = 10
//!     "#,
//!     "example",
//!     &[],
//! )
//! .unwrap();
//! // Relax 1 cycle, measure 3 (the scene's own defaults are 10 and 10).
//! let config = AnalysisConfig::from_scene(&scene).with_cycles(1, 3);
//! let mut analysis = CycleAnalysis::new(&scene, config);
//! let d0 = scene.d0();
//! // One particle in the centre rising at 3 mm/s, one at the edge at rest.
//! let mut particles = [
//!     ParticleState { x: 10.0 * d0, y: 2.0 * d0, vy: 3e-3, diameter: d0, ..Default::default() },
//!     ParticleState { x: 0.5 * d0, y: 1.0 * d0, diameter: d0, ..Default::default() },
//! ];
//! let mut step = 0;
//! while !analysis.is_ready() {
//!     step += 1;
//!     let header = StepHeader {
//!         step,
//!         time: step as f64 * scene.time_step(),
//!         phase: std::f64::consts::TAU * step as f64 / 10.0,
//!         cycle: step / 10,
//!         frequency: 50.0,
//!         time_step: scene.time_step(),
//!         sequence: step,
//!         ..Default::default()
//!     };
//!     particles[0].x_unwrapped = particles[0].x;
//!     if let Progress::CycleClosed(cycle) = analysis.push(&header, &particles).unwrap() {
//!         println!("cycle {cycle}: {:?}", analysis.blocks().last());
//!     }
//! }
//! let summary = analysis.summary();
//! assert!((summary.v1_mm_s.unwrap() - 3.0).abs() < 1e-12);
//! assert_eq!(summary.v2_mm_s, Some(0.0));
//! assert_eq!(summary.cycles_measured, 3);
//! ```

mod atomic;
mod block;
pub mod checkpoint;
pub mod csv;
pub mod cycles;
pub mod displacement;
pub mod export;
pub mod field;
pub mod fits;
#[cfg(feature = "node")]
pub mod node;
pub mod outputs;
pub mod plot;
pub mod regions;
pub mod rotation;
pub mod stats;
pub mod summary;
pub mod surface;

#[cfg(test)]
mod test_support;

pub use cycles::{AnalysisConfig, AnalysisError, CycleAnalysis, CycleBlock, Progress, Snapshot};
pub use displacement::{Displacement, DisplacementSet};
pub use field::{FieldBin, FieldGrid, VelocityField};
pub use outputs::{write_epoch_outputs, EpochFiles, OutputOptions};
pub use regions::Regions;
pub use stats::MeanWithError;
pub use summary::Summary;
