//! Cycle-by-cycle measurement: relaxation, per-cycle blocks of v1, v2 and ⟨E⟩, the velocity
//! field and the displacements (MODEL.md §5).
//!
//! [`CycleAnalysis::push`] sees every sample the simulation publishes, up to ~10⁵ per
//! simulated second, at N up to 10⁵. It therefore does one pass over the particles with
//! branch-free sums, allocates nothing (every buffer is sized when the analysis is built) and
//! touches per-particle buffers only at cycle boundaries.
//!
//! Time is counted in drive cycles, using `header.cycle` = ⌊φ/2π⌋ as published: a change of
//! f at run time changes the cycle duration, never the meaning of a cycle. A block is one
//! cycle: it holds every sample whose `cycle` equals the block's, and it is closed by the
//! first sample of a later cycle. That closing sample is also where the Lagrangian
//! displacements of the cycle end and where the next block starts.

use crate::displacement::{DisplacementSet, DisplacementTracker};
use crate::field::{FieldGrid, VelocityField};
use crate::regions::Regions;
use crate::summary::Summary;
use msgs::{ParticleState, Scene, StepHeader};
use serde::{Deserialize, Serialize};

/// What the analysis measures and for how long.
#[derive(Debug, Clone, PartialEq)]
pub struct AnalysisConfig {
    /// Cycles skipped before measuring, counted from the cycle of the epoch's first sample
    /// (the paper: 10 or 20).
    pub relax_cycles: u64,
    /// Cycles measured after the relaxation (the paper: up to 200).
    pub measure_cycles: u64,
    /// The velocity field averages the last K measured cycles (Fig. 1b: 15); `None`: all.
    pub field_cycles: Option<u64>,
    /// Displacements span this many cycles from the first measured sample (Fig. 1a: 15,
    /// Fig. 3a: 8); `None`, or more than `measure_cycles`: the whole measurement.
    pub displacement_cycles: Option<u64>,
    pub grid: FieldGrid,
}

impl AnalysisConfig {
    /// The scene's `run.relax_cycles` and `run.measure_cycles`, the field and the
    /// displacements over the whole measurement, bins of about d0.
    pub fn from_scene(scene: &Scene) -> Self {
        AnalysisConfig {
            relax_cycles: scene.run.relax_cycles,
            measure_cycles: scene.run.measure_cycles,
            field_cycles: None,
            displacement_cycles: None,
            grid: FieldGrid::for_scene(scene),
        }
    }

    /// The same with explicit relaxation and measurement lengths.
    pub fn with_cycles(mut self, relax_cycles: u64, measure_cycles: u64) -> Self {
        self.relax_cycles = relax_cycles;
        self.measure_cycles = measure_cycles;
        self
    }
}

/// Where the analysis stands after a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// Still skipping the relaxation cycles.
    Relaxing,
    /// The sample went into the current cycle's block.
    Measuring,
    /// The sample closed the block of this cycle (and opened the next one).
    CycleClosed(u64),
    /// All measured cycles are closed; later samples are ignored until a new epoch.
    Done,
}

/// A sample the analysis cannot use; the bus node reports it and may start a new epoch.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnalysisError {
    #[error("sample has {got} particles but the scene has {expected}; the sample belongs to another scene (check scene_id)")]
    ParticleCount { expected: usize, got: usize },
    #[error("cycle went back from {from} to {to} (step {step}); the simulation restarted, start a new epoch")]
    CycleWentBack { from: u64, to: u64, step: u64 },
}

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

/// Particle positions and velocities at one sample (the end of the last measured cycle).
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub header: StepHeader,
    pub particles: Vec<ParticleState>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    AwaitingFirstSample,
    Relaxing,
    Measuring,
    Done,
}

/// Sums over the samples of the open block.
#[derive(Debug, Clone, Copy, Default)]
struct BlockSums {
    cycle: u64,
    first_step: u64,
    start_time: f64,
    samples: u64,
    centre_vy: f64,
    centre_count: u64,
    edge_vy: f64,
    edge_count: u64,
    /// Σ over samples of Σ m_i v_i² (twice the kinetic energy).
    twice_energy: f64,
}

/// The drive of an epoch, as the first measured sample reported it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct EpochDrive {
    pub(crate) frequency: f64,
    pub(crate) amplitude: f64,
    pub(crate) modulation: f64,
    pub(crate) revision: u64,
}

/// Region bits of a particle at the start of a block, for the Lagrangian velocities.
const IN_CENTRE: u8 = 1;
const IN_EDGE: u8 = 2;

/// The measurement of one run, epoch by epoch. See the module docs for the cycle logic.
#[derive(Debug, Clone)]
pub struct CycleAnalysis {
    config: AnalysisConfig,
    regions: Regions,
    d0: f64,
    inverse_d0: f64,
    gravity: f64,
    scene_id: u64,
    particle_count: usize,

    epoch: u64,
    stage: Stage,
    /// First measured cycle and the first cycle past the measurement.
    measure_from: u64,
    measure_until: u64,
    field_from: u64,
    field_active: bool,
    displacement_until: u64,

    sums: BlockSums,
    start_region: Vec<u8>,
    start_y: Vec<f64>,
    blocks: Vec<CycleBlock>,
    field: VelocityField,
    displacement: DisplacementTracker,
    /// Filled at every cycle boundary; reported once `snapshot_taken`.
    snapshot: Snapshot,
    snapshot_taken: bool,

    drive: EpochDrive,
    drive_mismatches: u64,
    samples: u64,
    samples_lost: u64,
    last_sequence: Option<u64>,
    first_step: Option<u64>,
    last_step: Option<u64>,
}

impl CycleAnalysis {
    /// Sizes every buffer for the scene's N; `push` allocates nothing after this.
    pub fn new(scene: &Scene, config: AnalysisConfig) -> Self {
        let n = scene.particles.count as usize;
        let d0 = scene.d0();
        let field = VelocityField::new(config.grid);
        let blocks = Vec::with_capacity(config.measure_cycles.min(1 << 20) as usize);
        CycleAnalysis {
            regions: Regions::for_scene(scene),
            d0,
            inverse_d0: 1.0 / d0,
            gravity: scene.gravity.g_m_s2,
            scene_id: scene.id(),
            particle_count: n,
            epoch: 0,
            stage: Stage::AwaitingFirstSample,
            measure_from: 0,
            measure_until: 0,
            field_from: 0,
            field_active: false,
            displacement_until: 0,
            sums: BlockSums::default(),
            start_region: vec![0; n],
            start_y: vec![0.0; n],
            blocks,
            field,
            displacement: DisplacementTracker::with_capacity(n),
            snapshot: Snapshot { header: StepHeader::default(), particles: Vec::with_capacity(n) },
            snapshot_taken: false,
            drive: EpochDrive {
                frequency: scene.plate.frequency_hz,
                amplitude: scene.amplitude(),
                modulation: scene.plate.modulation,
                revision: 0,
            },
            drive_mismatches: 0,
            samples: 0,
            samples_lost: 0,
            last_sequence: None,
            first_step: None,
            last_step: None,
            config,
        }
    }

    /// [`CycleAnalysis::new`] with [`AnalysisConfig::from_scene`].
    pub fn from_scene(scene: &Scene) -> Self {
        CycleAnalysis::new(scene, AnalysisConfig::from_scene(scene))
    }

    /// Forgets everything measured and relaxes again for `relax_cycles` cycles from the next
    /// sample. The bus node calls this when `header.drive_revision` changes: the bed needs
    /// time to reach the new drive's steady state before its averages mean anything.
    pub fn start_epoch(&mut self, relax_cycles: u64) {
        self.config.relax_cycles = relax_cycles;
        self.epoch += 1;
        self.stage = Stage::AwaitingFirstSample;
        self.sums = BlockSums::default();
        self.blocks.clear();
        self.field.clear();
        self.field_active = false;
        self.snapshot_taken = false;
        self.drive_mismatches = 0;
        self.samples = 0;
        self.samples_lost = 0;
        self.first_step = None;
        self.last_step = None;
        // `last_sequence` stays: a gap across the epoch boundary is still a lost sample, but
        // it is charged to the new epoch only if it falls after its first sample.
        self.displacement.reset();
    }

    /// Takes one sample (`particles` in id order, the same order every sample).
    pub fn push(&mut self, header: &StepHeader, particles: &[ParticleState]) -> Result<Progress, AnalysisError> {
        if particles.len() != self.particle_count {
            return Err(AnalysisError::ParticleCount { expected: self.particle_count, got: particles.len() });
        }
        if self.stage == Stage::Done {
            return Ok(Progress::Done);
        }
        self.count_lost_samples(header);
        if self.stage == Stage::AwaitingFirstSample {
            self.begin_relaxation(header);
        }
        if self.stage == Stage::Relaxing {
            if header.cycle < self.measure_from {
                return Ok(Progress::Relaxing);
            }
            if self.config.measure_cycles == 0 {
                self.stage = Stage::Done;
                return Ok(Progress::Done);
            }
            self.begin_measurement(header, particles);
            return Ok(Progress::Measuring);
        }
        let cycle = header.cycle;
        if cycle == self.sums.cycle {
            self.accumulate(header, particles);
            return Ok(Progress::Measuring);
        }
        if cycle < self.sums.cycle {
            return Err(AnalysisError::CycleWentBack { from: self.sums.cycle, to: cycle, step: header.step });
        }
        let closed = self.sums.cycle;
        self.close_block(header, particles);
        if cycle >= self.displacement_until {
            self.displacement.finish(header.step, cycle, header.time, particles);
        }
        if cycle >= self.measure_until {
            self.displacement.finish(header.step, cycle, header.time, particles);
            self.stage = Stage::Done;
            return Ok(Progress::Done);
        }
        self.open_block(header, particles);
        self.accumulate(header, particles);
        Ok(Progress::CycleClosed(closed))
    }

    fn count_lost_samples(&mut self, header: &StepHeader) {
        if let Some(previous) = self.last_sequence {
            if header.sequence > previous + 1 && self.stage != Stage::AwaitingFirstSample {
                self.samples_lost += header.sequence - previous - 1;
            }
        }
        self.last_sequence = Some(header.sequence);
    }

    /// A cycle that the epoch's first sample joins in the middle still counts as one cycle
    /// of relaxation. Without relaxation it would become a partial block, so it is skipped.
    fn begin_relaxation(&mut self, header: &StepHeader) {
        let first = header.cycle;
        let starts_its_cycle = {
            let fraction = header.phase / std::f64::consts::TAU - first as f64;
            // The first sample of a cycle lies within one step's phase advance of its start.
            fraction <= header.frequency * header.time_step * (1.0 + 1e-6)
        };
        let skip_partial = u64::from(self.config.relax_cycles == 0 && !starts_its_cycle);
        self.measure_from = first + self.config.relax_cycles + skip_partial;
        self.stage = Stage::Relaxing;
    }

    fn begin_measurement(&mut self, header: &StepHeader, particles: &[ParticleState]) {
        let cycle = header.cycle;
        // Measure `measure_cycles` cycles by index from the first measured one, so that a
        // gap (lost samples) shortens the measurement instead of stretching it.
        self.measure_from = cycle;
        self.measure_until = cycle + self.config.measure_cycles;
        let field_span = self.config.field_cycles.unwrap_or(u64::MAX).min(self.config.measure_cycles);
        self.field_from = self.measure_until - field_span;
        let displacement_span = self.config.displacement_cycles.unwrap_or(u64::MAX).min(self.config.measure_cycles);
        self.displacement_until = cycle + displacement_span;
        self.displacement.start(header.step, cycle, header.time, particles);
        self.drive = EpochDrive {
            frequency: header.frequency,
            amplitude: header.amplitude,
            modulation: header.modulation,
            revision: header.drive_revision,
        };
        self.first_step = Some(header.step);
        self.stage = Stage::Measuring;
        self.open_block(header, particles);
        self.accumulate(header, particles);
    }

    fn open_block(&mut self, header: &StepHeader, particles: &[ParticleState]) {
        self.sums = BlockSums { cycle: header.cycle, first_step: header.step, start_time: header.time, ..Default::default() };
        self.field_active = header.cycle >= self.field_from;
        let regions = self.regions;
        for ((region, y), p) in self.start_region.iter_mut().zip(self.start_y.iter_mut()).zip(particles) {
            *region = (u8::from(regions.in_centre(p.x)) * IN_CENTRE) | (u8::from(regions.in_edge(p.x)) * IN_EDGE);
            *y = p.y;
        }
    }

    /// The hot loop: one pass, three independent sums, no branches on particle data.
    #[inline]
    fn accumulate(&mut self, header: &StepHeader, particles: &[ParticleState]) {
        let regions = self.regions;
        let inverse_d0 = self.inverse_d0;
        let (mut centre_vy, mut centre_count, mut edge_vy, mut edge_count, mut twice_energy) = (0.0, 0u64, 0.0, 0u64, 0.0);
        for p in particles {
            let centre = regions.in_centre(p.x);
            let edge = regions.in_edge(p.x);
            centre_vy += if centre { p.vy } else { 0.0 };
            centre_count += u64::from(centre);
            edge_vy += if edge { p.vy } else { 0.0 };
            edge_count += u64::from(edge);
            let relative_diameter = p.diameter * inverse_d0;
            twice_energy += relative_diameter * relative_diameter * (p.vx * p.vx + p.vy * p.vy);
        }
        let s = &mut self.sums;
        s.centre_vy += centre_vy;
        s.centre_count += centre_count;
        s.edge_vy += edge_vy;
        s.edge_count += edge_count;
        s.twice_energy += twice_energy;
        s.samples += 1;
        if self.field_active {
            self.field.accumulate(particles);
        }
        if header.drive_revision != self.drive.revision {
            self.drive_mismatches += 1;
        }
        self.samples += 1;
        self.last_step = Some(header.step);
    }

    /// Closes the open block with `header`/`particles`, the first sample after it.
    fn close_block(&mut self, header: &StepHeader, particles: &[ParticleState]) {
        let s = self.sums;
        let duration = header.time - s.start_time;
        let (mut centre_dy, mut centre_count, mut edge_dy, mut edge_count) = (0.0, 0u64, 0.0, 0u64);
        for ((&region, &y0), p) in self.start_region.iter().zip(&self.start_y).zip(particles) {
            let dy = p.y - y0;
            let centre = region & IN_CENTRE != 0;
            let edge = region & IN_EDGE != 0;
            centre_dy += if centre { dy } else { 0.0 };
            centre_count += u64::from(centre);
            edge_dy += if edge { dy } else { 0.0 };
            edge_count += u64::from(edge);
        }
        let rate = |sum: f64, count: u64| (count > 0 && duration > 0.0).then(|| sum / (count as f64 * duration));
        let mean = |sum: f64, count: u64| (count > 0).then(|| sum / count as f64);
        let per_sample = 1.0 / s.samples as f64;
        self.blocks.push(CycleBlock {
            cycle: s.cycle,
            first_step: s.first_step,
            samples: s.samples,
            duration,
            v1: mean(s.centre_vy, s.centre_count),
            v2: mean(s.edge_vy, s.edge_count),
            v1_lagrangian: rate(centre_dy, centre_count),
            v2_lagrangian: rate(edge_dy, edge_count),
            centre_particles: s.centre_count as f64 * per_sample,
            edge_particles: s.edge_count as f64 * per_sample,
            kinetic_energy: 0.5 * s.twice_energy * per_sample,
        });
        self.snapshot.header = *header;
        self.snapshot.particles.clear();
        self.snapshot.particles.extend_from_slice(particles);
        self.snapshot_taken = true;
    }

    pub fn is_done(&self) -> bool {
        self.stage == Stage::Done
    }

    /// Whether the relaxation is over (measuring or done).
    pub fn is_measuring(&self) -> bool {
        matches!(self.stage, Stage::Measuring | Stage::Done)
    }

    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    pub fn config(&self) -> &AnalysisConfig {
        &self.config
    }

    pub fn regions(&self) -> &Regions {
        &self.regions
    }

    /// The closed per-cycle blocks of this epoch, in cycle order.
    pub fn blocks(&self) -> &[CycleBlock] {
        &self.blocks
    }

    /// The velocity field averaged over the field window so far.
    pub fn velocity_field(&self) -> &VelocityField {
        &self.field
    }

    /// The displacements, once their end sample has been seen.
    pub fn displacements(&self) -> Option<&DisplacementSet> {
        self.displacement.result()
    }

    /// The first sample of the most recent cycle boundary of the measurement, i.e. the
    /// positions at the end of the last closed cycle (Fig. 1b, Fig. 3b).
    pub fn snapshot(&self) -> Option<&Snapshot> {
        self.snapshot_taken.then_some(&self.snapshot)
    }

    /// Everything measured so far in this epoch, as numbers for summary.json.
    pub fn summary(&self) -> Summary {
        Summary::from_blocks(
            &self.blocks,
            crate::summary::EpochFacts {
                scene_id: self.scene_id,
                epoch: self.epoch,
                drive: self.drive,
                d0: self.d0,
                gravity: self.gravity,
                relax_cycles: self.config.relax_cycles,
                measure_cycles: self.config.measure_cycles,
                samples: self.samples,
                samples_lost: self.samples_lost,
                drive_mismatches: self.drive_mismatches,
                first_step: self.first_step,
                last_step: self.last_step,
                displacement_cycles: self.displacement.result().map(|d| d.cycles),
                field_samples: self.field.samples,
                done: self.is_done(),
            },
        )
    }

    /// The cycle the displacements started from (for labels), once measuring.
    pub fn displacement_start_cycle(&self) -> Option<u64> {
        self.is_measuring().then(|| self.displacement.start_cycle())
    }

    /// Whether the displacement end sample has been seen.
    pub fn displacements_finished(&self) -> bool {
        self.displacement.is_finished()
    }
}
