//! The numbers of one epoch, as written to summary.json: v1 and v2 (Eulerian and
//! Lagrangian) and ⟨E⟩, each with its error bar from per-cycle blocks, and the drive they
//! were measured at.
//!
//! No field is ever NaN: a quantity that could not be measured (no block, or no scatter
//! with fewer than two blocks) is `None`, which JSON writes as `null`.

use crate::block::{CycleBlock, EpochDrive};
use crate::stats::MeanWithError;
use serde::{Deserialize, Serialize};

/// m/s to mm/s.
const MM_PER_M: f64 = 1e3;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// `Scene::id()` of the scene analysed.
    pub scene_id: u64,
    /// Counts the epochs of the run (a new one at every drive change), from 0.
    pub epoch: u64,
    /// `drive_revision` of the epoch's first measured sample.
    pub drive_revision: u64,
    /// f, Hz.
    pub frequency_hz: f64,
    /// A0 / d0.
    pub amplitude_d0: f64,
    /// B.
    pub modulation: f64,
    /// Γ = A0 (2πf)² / g; `None` without gravity.
    pub drive_strength: Option<f64>,
    pub relax_cycles: u64,
    /// Cycles asked for.
    pub measure_cycles: u64,
    /// Cycles whose block closed (fewer than asked while running, or after lost cycles).
    pub cycles_measured: u64,
    /// Samples that went into the blocks.
    pub samples: u64,
    /// Samples missing from the sequence numbers since the epoch's first sample.
    pub samples_lost: u64,
    /// Measured samples whose drive revision differed from the epoch's (the drive changed
    /// without a new epoch; the averages then mix two drives).
    pub drive_mismatched_samples: u64,
    /// Steps of the first and the last sample that went into the blocks.
    pub first_step: Option<u64>,
    pub last_step: Option<u64>,
    /// Whether all `measure_cycles` were measured.
    pub done: bool,

    /// v1, Eulerian: mean vy in the centre x ∈ [0.4L, 0.6L), mm/s.
    pub v1_mm_s: Option<f64>,
    pub v1_stderr_mm_s: Option<f64>,
    /// v2, Eulerian: mean vy at the edges (periodic: x < 0.1L or x ≥ 0.9L; walls: within
    /// 2 d0 of a wall), mm/s.
    pub v2_mm_s: Option<f64>,
    pub v2_stderr_mm_s: Option<f64>,
    /// v1 - v2 (Eulerian), the strength of the convection: the mean and error bar of the
    /// per-cycle differences. The whole bed's vertical motion over a cycle is common to v1
    /// and v2 and cancels in each block; at Γ ≈ 5 the bed's flights alternate between
    /// cycles (period doubling), which makes single-cycle v1 and v2 scatter by tens of mm/s
    /// while their difference stays sharp.
    pub v1_minus_v2_mm_s: Option<f64>,
    pub v1_minus_v2_stderr_mm_s: Option<f64>,
    /// v1, Lagrangian: displacement rate over a cycle of the particles that start it in the
    /// centre, mm/s.
    pub v1_lagrangian_mm_s: Option<f64>,
    pub v1_lagrangian_stderr_mm_s: Option<f64>,
    pub v2_lagrangian_mm_s: Option<f64>,
    pub v2_lagrangian_stderr_mm_s: Option<f64>,
    /// ⟨E⟩: time mean of the total kinetic energy Σ ½ m_i v_i², with m_i = (d_i/d0)² in units
    /// of m0, the mass of a disk of diameter d0. Units m0·m²/s² (multiply by m0 in kg for J).
    pub kinetic_energy_mean: Option<f64>,
    /// Standard error of ⟨E⟩ from the per-cycle blocks, m0·m²/s².
    pub kinetic_energy_stderr: Option<f64>,
    /// Mean number of particles in the centre and edge regions, so a reader can tell how
    /// many particles v1 and v2 rest on.
    pub centre_particles_mean: Option<f64>,
    pub edge_particles_mean: Option<f64>,
    /// Cycles the displacements span, once they are complete.
    pub displacement_cycles: Option<u64>,
    /// Samples and cycles averaged into the velocity field.
    pub field_samples: u64,
    pub field_cycles: u64,
}

/// What the summary needs besides the blocks.
#[derive(Debug, Clone, Copy)]
pub(crate) struct EpochFacts {
    pub(crate) scene_id: u64,
    pub(crate) epoch: u64,
    pub(crate) drive: EpochDrive,
    pub(crate) d0: f64,
    pub(crate) gravity: f64,
    pub(crate) relax_cycles: u64,
    pub(crate) measure_cycles: u64,
    pub(crate) samples: u64,
    pub(crate) samples_lost: u64,
    pub(crate) drive_mismatches: u64,
    pub(crate) first_step: Option<u64>,
    pub(crate) last_step: Option<u64>,
    pub(crate) displacement_cycles: Option<u64>,
    pub(crate) field_samples: u64,
    pub(crate) field_cycles: u64,
    pub(crate) done: bool,
}

impl Summary {
    pub(crate) fn from_blocks(blocks: &[CycleBlock], facts: EpochFacts) -> Summary {
        let stat = |pick: fn(&CycleBlock) -> Option<f64>, scale: f64| {
            // The engine never publishes a non-finite state, but a summary must stay valid
            // JSON with numbers in it even if one slipped through: a non-finite mean drops
            // its error bar too.
            let m = MeanWithError::of_blocks(blocks.iter().map(pick))
                .map(|m| m.scaled(scale))
                .filter(|m| m.mean.is_finite());
            (
                m.map(|m| m.mean),
                m.and_then(|m| m.stderr.filter(|e| e.is_finite())),
            )
        };
        let (v1, v1_err) = stat(|b| b.v1, MM_PER_M);
        let (v2, v2_err) = stat(|b| b.v2, MM_PER_M);
        let (difference, difference_err) = stat(|b| Some(b.v1? - b.v2?), MM_PER_M);
        let (v1_l, v1_l_err) = stat(|b| b.v1_lagrangian, MM_PER_M);
        let (v2_l, v2_l_err) = stat(|b| b.v2_lagrangian, MM_PER_M);
        let (energy, energy_err) = stat(|b| Some(b.kinetic_energy), 1.0);
        let (centre, _) = stat(|b| Some(b.centre_particles), 1.0);
        let (edge, _) = stat(|b| Some(b.edge_particles), 1.0);
        let drive = facts.drive;
        let drive_strength = (facts.gravity > 0.0).then(|| {
            drive.amplitude * (std::f64::consts::TAU * drive.frequency).powi(2) / facts.gravity
        });
        Summary {
            scene_id: facts.scene_id,
            epoch: facts.epoch,
            drive_revision: drive.revision,
            frequency_hz: drive.frequency,
            amplitude_d0: drive.amplitude / facts.d0,
            modulation: drive.modulation,
            drive_strength,
            relax_cycles: facts.relax_cycles,
            measure_cycles: facts.measure_cycles,
            cycles_measured: blocks.len() as u64,
            samples: facts.samples,
            samples_lost: facts.samples_lost,
            drive_mismatched_samples: facts.drive_mismatches,
            first_step: facts.first_step,
            last_step: facts.last_step,
            done: facts.done,
            v1_mm_s: v1,
            v1_stderr_mm_s: v1_err,
            v2_mm_s: v2,
            v2_stderr_mm_s: v2_err,
            v1_minus_v2_mm_s: difference,
            v1_minus_v2_stderr_mm_s: difference_err,
            v1_lagrangian_mm_s: v1_l,
            v1_lagrangian_stderr_mm_s: v1_l_err,
            v2_lagrangian_mm_s: v2_l,
            v2_lagrangian_stderr_mm_s: v2_l_err,
            kinetic_energy_mean: energy,
            kinetic_energy_stderr: energy_err,
            centre_particles_mean: centre,
            edge_particles_mean: edge,
            displacement_cycles: facts.displacement_cycles,
            field_samples: facts.field_samples,
            field_cycles: facts.field_cycles,
        }
    }

    /// Pretty JSON for summary.json.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a summary has no map keys or NaN to refuse")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn block(v1: Option<f64>, energy: f64) -> CycleBlock {
        CycleBlock {
            cycle: 0,
            first_step: 0,
            samples: 1,
            duration: 0.02,
            v1,
            v2: Some(-1e-3),
            v1_lagrangian: None,
            v2_lagrangian: None,
            centre_particles: 1.0,
            edge_particles: 1.0,
            kinetic_energy: energy,
        }
    }

    fn facts() -> EpochFacts {
        EpochFacts {
            scene_id: 7,
            epoch: 2,
            drive: EpochDrive {
                frequency: 20.0,
                amplitude: 1.25e-3,
                modulation: 0.0,
                revision: 3,
            },
            d0: 1e-3,
            gravity: 0.0,
            relax_cycles: 10,
            measure_cycles: 20,
            samples: 2,
            samples_lost: 0,
            drive_mismatches: 0,
            first_step: Some(1),
            last_step: Some(2),
            displacement_cycles: None,
            field_samples: 0,
            field_cycles: 0,
            done: false,
        }
    }

    #[test]
    fn a_non_finite_block_never_reaches_the_json() {
        let s = Summary::from_blocks(
            &[block(Some(f64::NAN), f64::INFINITY), block(Some(1e-3), 1.0)],
            facts(),
        );
        assert_eq!((s.v1_mm_s, s.v1_stderr_mm_s), (None, None));
        assert_eq!(s.kinetic_energy_mean, None);
        // v1 - v2 inherits the NaN of v1 in the first block; v2 alone is fine.
        assert_eq!(s.v1_minus_v2_mm_s, None);
        assert!((s.v2_mm_s.unwrap() + 1.0).abs() < 1e-12);
        assert!(!s.to_json().contains("NaN"));
    }

    #[test]
    fn drive_is_reported_in_d0_and_without_gravity_no_drive_strength() {
        let s = Summary::from_blocks(&[], facts());
        assert!((s.amplitude_d0 - 1.25).abs() < 1e-12);
        assert_eq!(
            (s.frequency_hz, s.drive_revision, s.epoch, s.scene_id),
            (20.0, 3, 2, 7)
        );
        assert_eq!(s.drive_strength, None);
        assert_eq!(
            (s.cycles_measured, s.v1_mm_s, s.kinetic_energy_mean),
            (0, None, None)
        );
    }
}
