//! The numbers of one epoch, as written to summary.json: v1 − v2, v1 and v2 (Eulerian and
//! Lagrangian) and ⟨E⟩, each the mean over the epoch's measured cycles with its error bar
//! from a blocking analysis of the per-cycle series (docs/model.md §5), and the drive they
//! were measured at.
//!
//! No field is ever NaN: a quantity that could not be measured (no block, or no scatter
//! with fewer than two blocks) is `None`, which JSON writes as `null`.

use crate::block::{CycleBlock, EpochDrive};
use crate::stats::{Blocking, MeanWithError, Significance};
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
    /// Cycles measured before the result is reported ready (the measurement goes on after).
    pub measure_cycles: u64,
    /// Cycles whose block closed and entered the means.
    pub cycles_measured: u64,
    /// Samples that went into the blocks.
    pub samples: u64,
    /// Samples missing from the sequence numbers since the epoch's first measured sample.
    pub samples_lost: u64,
    /// Samples missing from the sequence numbers while the epoch relaxed (they touch no mean).
    #[serde(default)]
    pub relaxation_samples_lost: u64,
    /// Measured samples whose drive revision differed from the epoch's (the drive changed
    /// without a new epoch; the averages then mix two drives).
    pub drive_mismatched_samples: u64,
    /// Steps of the first and the last sample that went into the blocks.
    pub first_step: Option<u64>,
    pub last_step: Option<u64>,
    /// Whether `measure_cycles` cycles have been measured (the result is ready).
    pub done: bool,
    /// How the error bars were found: a blocking analysis of the per-cycle values, the
    /// error taken at the block length (in cycles, the `*_block_cycles` fields) where it
    /// stops changing within its uncertainty (docs/model.md §5).
    #[serde(default)]
    pub error_method: String,

    /// v1 - v2 (Eulerian), the strength of the convection: the mean and error bar of the
    /// per-cycle differences. The whole bed's vertical motion over a cycle is common to v1
    /// and v2 and cancels in each block; at Γ ≈ 5 the bed's flights alternate between
    /// cycles (period doubling), which makes single-cycle v1 and v2 scatter by tens of mm/s
    /// while their difference stays sharp.
    pub v1_minus_v2_mm_s: Option<f64>,
    pub v1_minus_v2_stderr_mm_s: Option<f64>,
    #[serde(default)]
    pub v1_minus_v2_block_cycles: Option<u64>,
    /// |v1 − v2| in units of its error, and whether that reaches
    /// [`crate::stats::SIGNIFICANCE_SIGMA`]; `None` without an error bar (or with a zero one).
    #[serde(default)]
    pub v1_minus_v2_sigmas: Option<f64>,
    #[serde(default)]
    pub v1_minus_v2_significant: Option<bool>,
    /// Whether the blocking analysis of v1 − v2 found its plateau (false: too few cycles,
    /// the error is a conservative bound).
    #[serde(default)]
    pub v1_minus_v2_error_converged: Option<bool>,

    /// v1, Eulerian: mean vy in the centre x ∈ [0.4L, 0.6L), mm/s.
    pub v1_mm_s: Option<f64>,
    pub v1_stderr_mm_s: Option<f64>,
    #[serde(default)]
    pub v1_block_cycles: Option<u64>,
    /// v2, Eulerian: mean vy at the edges (periodic: x < 0.1L or x ≥ 0.9L; walls: within
    /// 2 d0 of a wall), mm/s.
    pub v2_mm_s: Option<f64>,
    pub v2_stderr_mm_s: Option<f64>,
    #[serde(default)]
    pub v2_block_cycles: Option<u64>,
    /// v1, Lagrangian: displacement rate over a cycle of the particles that start it in the
    /// centre, mm/s.
    pub v1_lagrangian_mm_s: Option<f64>,
    pub v1_lagrangian_stderr_mm_s: Option<f64>,
    pub v2_lagrangian_mm_s: Option<f64>,
    pub v2_lagrangian_stderr_mm_s: Option<f64>,
    /// ⟨E⟩: time mean of the total kinetic energy Σ ½ m_i v_i², with m_i = (d_i/d0)² in units
    /// of m0, the mass of a disk of diameter d0. Units m0·m²/s² (multiply by m0 in kg for J).
    pub kinetic_energy_mean: Option<f64>,
    /// Standard error of ⟨E⟩ from the blocking analysis, m0·m²/s².
    pub kinetic_energy_stderr: Option<f64>,
    #[serde(default)]
    pub kinetic_energy_block_cycles: Option<u64>,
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
    pub(crate) relaxation_samples_lost: u64,
    pub(crate) drive_mismatches: u64,
    pub(crate) first_step: Option<u64>,
    pub(crate) last_step: Option<u64>,
    pub(crate) displacement_cycles: Option<u64>,
    pub(crate) field_samples: u64,
    pub(crate) field_cycles: u64,
    pub(crate) done: bool,
}

/// Text of [`Summary::error_method`].
pub const ERROR_METHOD: &str = "blocking analysis of per-cycle values (Flyvbjerg-Petersen; error at the first block length that agrees within 3 expected spreads with every longer one of at least 4 blocks)";

/// The running means of an epoch: one blocking analysis per quantity, fed one closed cycle
/// at a time (absent values, a region nobody visited, are skipped).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EpochStats {
    pub v1: Blocking,
    pub v2: Blocking,
    pub v1_minus_v2: Blocking,
    pub v1_lagrangian: Blocking,
    pub v2_lagrangian: Blocking,
    pub kinetic_energy: Blocking,
    pub centre_particles: Blocking,
    pub edge_particles: Blocking,
}

impl EpochStats {
    pub fn push(&mut self, b: &CycleBlock) {
        let put = |s: &mut Blocking, v: Option<f64>| {
            if let Some(v) = v {
                s.push(v)
            }
        };
        put(&mut self.v1, b.v1);
        put(&mut self.v2, b.v2);
        put(&mut self.v1_minus_v2, b.v1.zip(b.v2).map(|(a, c)| a - c));
        put(&mut self.v1_lagrangian, b.v1_lagrangian);
        put(&mut self.v2_lagrangian, b.v2_lagrangian);
        put(&mut self.kinetic_energy, Some(b.kinetic_energy));
        put(&mut self.centre_particles, Some(b.centre_particles));
        put(&mut self.edge_particles, Some(b.edge_particles));
    }

    pub fn clear(&mut self) {
        // Clearing each keeps its allocation.
        for s in [
            &mut self.v1,
            &mut self.v2,
            &mut self.v1_minus_v2,
            &mut self.v1_lagrangian,
            &mut self.v2_lagrangian,
            &mut self.kinetic_energy,
            &mut self.centre_particles,
            &mut self.edge_particles,
        ] {
            s.clear();
        }
    }

    pub fn of_blocks(blocks: &[CycleBlock]) -> EpochStats {
        let mut s = EpochStats::default();
        blocks.iter().for_each(|b| s.push(b));
        s
    }
}

/// A mean and its error as a summary reports them: in the given units, never non-finite.
/// The engine never publishes a non-finite state, but a summary must stay valid JSON with
/// numbers in it even if one slipped through: a non-finite mean drops its error bar too.
pub fn finite_estimate(b: &Blocking, scale: f64) -> Option<MeanWithError> {
    b.estimate()
        .map(|m| m.scaled(scale))
        .filter(|m| m.mean.is_finite())
        .map(|m| MeanWithError {
            stderr: m.stderr.filter(|e| e.is_finite()),
            ..m
        })
}

impl Summary {
    #[cfg(test)]
    pub(crate) fn from_blocks(blocks: &[CycleBlock], facts: EpochFacts) -> Summary {
        Summary::from_stats(&EpochStats::of_blocks(blocks), facts)
    }

    pub(crate) fn from_stats(stats: &EpochStats, facts: EpochFacts) -> Summary {
        let stat = |b: &Blocking, scale: f64| {
            let m = finite_estimate(b, scale);
            (
                m.map(|m| m.mean),
                m.and_then(|m| m.stderr),
                m.filter(|m| m.stderr.is_some()).map(|m| m.block_len as u64),
            )
        };
        let (v1, v1_err, v1_block) = stat(&stats.v1, MM_PER_M);
        let (v2, v2_err, v2_block) = stat(&stats.v2, MM_PER_M);
        let (difference, difference_err, difference_block) = stat(&stats.v1_minus_v2, MM_PER_M);
        let difference_converged = finite_estimate(&stats.v1_minus_v2, MM_PER_M)
            .filter(|m| m.stderr.is_some())
            .map(|m| m.converged);
        let significance = difference
            .and_then(|d| Significance::of(d, difference_err))
            .filter(|s| s.sigmas.is_finite());
        let (v1_l, v1_l_err, _) = stat(&stats.v1_lagrangian, MM_PER_M);
        let (v2_l, v2_l_err, _) = stat(&stats.v2_lagrangian, MM_PER_M);
        let (energy, energy_err, energy_block) = stat(&stats.kinetic_energy, 1.0);
        let (centre, _, _) = stat(&stats.centre_particles, 1.0);
        let (edge, _, _) = stat(&stats.edge_particles, 1.0);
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
            cycles_measured: stats.kinetic_energy.len(),
            samples: facts.samples,
            samples_lost: facts.samples_lost,
            relaxation_samples_lost: facts.relaxation_samples_lost,
            drive_mismatched_samples: facts.drive_mismatches,
            first_step: facts.first_step,
            last_step: facts.last_step,
            done: facts.done,
            error_method: ERROR_METHOD.to_string(),
            v1_minus_v2_mm_s: difference,
            v1_minus_v2_stderr_mm_s: difference_err,
            v1_minus_v2_block_cycles: difference_block,
            v1_minus_v2_sigmas: significance.map(|s| s.sigmas),
            v1_minus_v2_significant: significance.map(|s| s.significant),
            v1_minus_v2_error_converged: difference_converged,
            v1_mm_s: v1,
            v1_stderr_mm_s: v1_err,
            v1_block_cycles: v1_block,
            v2_mm_s: v2,
            v2_stderr_mm_s: v2_err,
            v2_block_cycles: v2_block,
            v1_lagrangian_mm_s: v1_l,
            v1_lagrangian_stderr_mm_s: v1_l_err,
            v2_lagrangian_mm_s: v2_l,
            v2_lagrangian_stderr_mm_s: v2_l_err,
            kinetic_energy_mean: energy,
            kinetic_energy_stderr: energy_err,
            kinetic_energy_block_cycles: energy_block,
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
            relaxation_samples_lost: 0,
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
