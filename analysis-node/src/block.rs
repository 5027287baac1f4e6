//! What one measured cycle leaves behind: the data that the cycle analysis
//! ([`crate::cycles`]) produces and the summary ([`crate::summary`]) reads, in a module of
//! its own so that neither has to import the other for it.

use serde::{Deserialize, Serialize};

/// The per-cycle block: means over all samples of one drive cycle. Velocities in m/s,
/// energies in m0·m²/s².
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CycleBlock {
    pub cycle: u64,
    pub first_step: u64,
    pub samples: u64,
    /// From the block's first sample to the sample that closed it, s.
    pub duration: f64,
    /// Eulerian v1: mean vy of the particle-samples in the centre; `None` if none was there.
    pub v1: Option<f64>,
    /// Eulerian v2: the same in the edge region.
    pub v2: Option<f64>,
    /// Lagrangian v1: mean vertical displacement over the cycle, divided by its duration, of
    /// the particles that were in the centre at the block's first sample.
    pub v1_lagrangian: Option<f64>,
    pub v2_lagrangian: Option<f64>,
    /// Mean number of particles in the centre and edge regions per sample.
    pub centre_particles: f64,
    pub edge_particles: f64,
    /// ⟨E⟩ over the cycle: the mean of Σ ½ m_i v_i², m_i = (d_i/d0)² in units of m0, the mass
    /// of a disk of diameter d0; units m0·m²/s².
    pub kinetic_energy: f64,
}

/// The drive of an epoch, as the first measured sample reported it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub(crate) struct EpochDrive {
    pub(crate) frequency: f64,
    pub(crate) amplitude: f64,
    pub(crate) modulation: f64,
    pub(crate) revision: u64,
}
