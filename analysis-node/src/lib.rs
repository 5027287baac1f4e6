//! The analysis of the vibrated granular bed, free of any message bus: it turns samples
//! (a [`msgs::StepHeader`] and the particles, in id order) into the paper's measurements
//! and figures.
//!
//! - [`CycleAnalysis`]: relaxation, per-cycle blocks of v1, v2 and ⟨E⟩ with error bars, the
//!   coarse-grained velocity field, displacements and the last snapshot (MODEL.md §5).
//! - [`Summary`]: the numbers of an epoch for summary.json.
//! - [`csv`]: tables of blocks, the field and the displacements.
//! - [`plot`]: Fig. 1a/3a (displacements), Fig. 1b/3b (snapshot with the velocity field) and
//!   Fig. 2/4 (series with error bars), as PNG and SVG with an embedded font.
//! - [`outputs`]: all files of an epoch in one call ([`write_epoch_outputs`]).
//!
//! The bus node (`node`) and the headless runner feed the same [`CycleAnalysis`], so a run on
//! the bus and a run in one process produce the same files.

pub mod csv;
pub mod cycles;
pub mod displacement;
pub mod field;
pub mod node;
pub mod outputs;
pub mod plot;
pub mod regions;
pub mod stats;
pub mod summary;

#[cfg(test)]
mod test_support;

pub use cycles::{AnalysisConfig, AnalysisError, CycleAnalysis, CycleBlock, Progress, Snapshot};
pub use displacement::{Displacement, DisplacementSet};
pub use field::{FieldBin, FieldGrid, VelocityField};
pub use outputs::{write_epoch_outputs, EpochFiles, OutputOptions};
pub use regions::Regions;
pub use stats::MeanWithError;
pub use summary::Summary;
