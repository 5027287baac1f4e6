//! Cycle-by-cycle measurement: relaxation, per-cycle blocks of v1, v2 and ⟨E⟩, the velocity
//! field and the displacements (docs/model.md §5).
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
//!
//! An epoch measures for as long as its drive holds: every closed block enters the running
//! means ([`EpochStats`], blocking error bars), and `measure_cycles` is the minimum after
//! which the epoch's result is ready ([`CycleAnalysis::is_ready`]), not a cap. The velocity
//! field and the displacements span that minimum window (the last `field_cycles` of it and
//! the first `displacement_cycles`), so an epoch's figures do not depend on how long it
//! ran on.

pub use crate::block::CycleBlock;
pub(crate) use crate::block::EpochDrive;
use crate::displacement::{DisplacementSet, DisplacementTracker};
use crate::field::{FieldGrid, VelocityField};
use crate::regions::Regions;
use crate::summary::{EpochStats, Summary};
use msgs::{ParticleState, Scene, StepHeader};
use serde::{Deserialize, Serialize};

/// What the analysis measures and for how long.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnalysisConfig {
    /// Cycles skipped before measuring, counted from the cycle of the epoch's first sample
    /// (the paper: 10 or 20).
    pub relax_cycles: u64,
    /// Cycles measured after the relaxation before the result is ready (the paper: up to
    /// 200); measuring goes on after it for as long as the samples come.
    pub measure_cycles: u64,
    /// The velocity field averages the last K of the first `measure_cycles` measured cycles
    /// (Fig. 1b: 15); `None`: all of them.
    pub field_cycles: Option<u64>,
    /// The field takes every k-th sample of its window (1: every sample, as the paper).
    /// The field streams its whole grid (24 bytes per bin, about one bin per particle)
    /// through memory on each sample it takes: at N = 10⁵ that is ~6 ns per particle
    /// against ~2 ns for everything else, and successive steps are nearly identical, so a
    /// large run can take every 10th sample at no statistical cost.
    pub field_sample_interval: u64,
    /// Displacements span this many cycles from the first measured sample (Fig. 1a: 15,
    /// Fig. 3a: 8); `None`, or more than `measure_cycles`: `measure_cycles`.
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
            field_sample_interval: 1,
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
}

/// A sample the analysis cannot use; the bus node reports it and may start a new epoch.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnalysisError {
    #[error("sample has {got} particles but the scene has {expected}; the sample belongs to another scene (check scene_id)")]
    ParticleCount { expected: usize, got: usize },
    #[error("cycle went back from {from} to {to} (step {step}); the simulation restarted, start a new epoch")]
    CycleWentBack { from: u64, to: u64, step: u64 },
}

/// Particle positions and velocities at one sample (the end of the last measured cycle).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    #[serde(with = "crate::checkpoint::HeaderDef")]
    pub header: StepHeader,
    #[serde(with = "crate::checkpoint::states")]
    pub particles: Vec<ParticleState>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
enum Stage {
    AwaitingFirstSample,
    Relaxing,
    Measuring,
}

/// Sums over the samples of the open block.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
struct BlockSums {
    cycle: u64,
    first_step: u64,
    last_step: u64,
    start_time: f64,
    samples: u64,
    centre_vy: f64,
    centre_count: u64,
    edge_vy: f64,
    edge_count: u64,
    /// Σ over samples of Σ m_i v_i² (twice the kinetic energy).
    twice_energy: f64,
}

/// Region bits of a particle at the start of a block, for the Lagrangian velocities.
const IN_CENTRE: u8 = 1;
const IN_EDGE: u8 = 2;

/// The measurement of one run, epoch by epoch. See the module docs for the cycle logic.
#[derive(Debug, Clone, Serialize, Deserialize)]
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
    /// First measured cycle, and the first cycle past the minimum measurement: the result
    /// is ready once a sample of that cycle has closed the one before.
    measure_from: u64,
    ready_at: u64,
    field_from: u64,
    field_active: bool,
    /// Samples to skip before the field takes the next one.
    field_countdown: u64,
    displacement_until: u64,

    sums: BlockSums,
    start_region: Vec<u8>,
    start_y: Vec<f64>,
    blocks: Vec<CycleBlock>,
    stats: EpochStats,
    field: VelocityField,
    displacement: DisplacementTracker,
    /// Filled at every cycle boundary; reported once `snapshot_taken`.
    snapshot: Snapshot,
    snapshot_taken: bool,

    drive: EpochDrive,
    drive_mismatches: u64,
    /// Samples in the closed blocks.
    samples: u64,
    /// Sequence gaps since the first measured sample, and before it in this epoch.
    samples_lost: u64,
    relaxation_samples_lost: u64,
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
            ready_at: 0,
            field_from: 0,
            field_active: false,
            field_countdown: 0,
            displacement_until: 0,
            sums: BlockSums::default(),
            start_region: vec![0; n],
            start_y: vec![0.0; n],
            blocks,
            stats: EpochStats::default(),
            field,
            displacement: DisplacementTracker::with_capacity(n),
            snapshot: Snapshot {
                header: StepHeader::default(),
                particles: Vec::with_capacity(n),
            },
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
            relaxation_samples_lost: 0,
            last_sequence: None,
            first_step: None,
            last_step: None,
            config,
        }
    }

    /// The id of the scene this analysis measures ([`Scene::id`]).
    pub fn scene_id(&self) -> u64 {
        self.scene_id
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
        self.stats.clear();
        self.field.clear();
        self.field_active = false;
        self.field_countdown = 0;
        self.snapshot_taken = false;
        self.drive_mismatches = 0;
        self.samples = 0;
        self.samples_lost = 0;
        self.relaxation_samples_lost = 0;
        self.first_step = None;
        self.last_step = None;
        // `last_sequence` stays: a gap across the epoch boundary is still a lost sample, but
        // it is charged to the new epoch only if it falls after its first sample.
        self.displacement.reset();
    }

    /// Whether [`CycleAnalysis::push`] of the sample with `header` will read its particles:
    /// not while relaxing before the first measured cycle. A caller that
    /// converts states for the analysis alone (the headless run) may skip the conversion
    /// then and pass the last states it has; the samples still count, and the result is
    /// the same bit for bit.
    pub fn needs_particles(&self, header: &StepHeader) -> bool {
        match self.stage {
            Stage::Relaxing => header.cycle >= self.measure_from,
            Stage::AwaitingFirstSample | Stage::Measuring => true,
        }
    }

    /// Takes one sample (`particles` in id order, the same order every sample).
    pub fn push(
        &mut self,
        header: &StepHeader,
        particles: &[ParticleState],
    ) -> Result<Progress, AnalysisError> {
        if particles.len() != self.particle_count {
            return Err(AnalysisError::ParticleCount {
                expected: self.particle_count,
                got: particles.len(),
            });
        }
        self.count_lost_samples(header);
        if self.stage == Stage::AwaitingFirstSample {
            self.begin_relaxation(header);
        }
        if self.stage == Stage::Relaxing {
            if header.cycle < self.measure_from {
                return Ok(Progress::Relaxing);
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
            return Err(AnalysisError::CycleWentBack {
                from: self.sums.cycle,
                to: cycle,
                step: header.step,
            });
        }
        let closed = self.sums.cycle;
        self.close_block(header, particles);
        if cycle >= self.displacement_until {
            self.displacement
                .finish(header.step, cycle, header.time, particles);
        }
        self.open_block(header, particles);
        self.accumulate(header, particles);
        Ok(Progress::CycleClosed(closed))
    }

    fn count_lost_samples(&mut self, header: &StepHeader) {
        if let Some(previous) = self.last_sequence {
            if header.sequence > previous + 1 && self.stage != Stage::AwaitingFirstSample {
                let lost = header.sequence - previous - 1;
                // A gap that ends at the first measured sample took samples the measurement
                // should have begun with.
                let measuring = self.stage == Stage::Measuring
                    || (self.stage == Stage::Relaxing && header.cycle >= self.measure_from);
                if measuring {
                    self.samples_lost += lost;
                } else {
                    self.relaxation_samples_lost += lost;
                }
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
        // The epoch measures the drive of its first sample, even if it never gets as far as
        // measuring (two quick changes in a row).
        self.drive = EpochDrive {
            frequency: header.frequency,
            amplitude: header.amplitude,
            modulation: header.modulation,
            revision: header.drive_revision,
        };
    }

    fn begin_measurement(&mut self, header: &StepHeader, particles: &[ParticleState]) {
        let cycle = header.cycle;
        // The minimum measurement is `measure_cycles` cycles by index from the first measured
        // one, so that a gap (lost samples) shortens it instead of stretching it.
        self.measure_from = cycle;
        self.ready_at = cycle + self.config.measure_cycles;
        let field_span = self
            .config
            .field_cycles
            .unwrap_or(u64::MAX)
            .min(self.config.measure_cycles);
        self.field_from = self.ready_at - field_span;
        let displacement_span = self
            .config
            .displacement_cycles
            .unwrap_or(u64::MAX)
            .min(self.config.measure_cycles);
        self.displacement_until = cycle + displacement_span;
        self.displacement
            .start(header.step, cycle, header.time, particles);
        self.first_step = Some(header.step);
        self.stage = Stage::Measuring;
        self.open_block(header, particles);
        self.accumulate(header, particles);
    }

    fn open_block(&mut self, header: &StepHeader, particles: &[ParticleState]) {
        self.sums = BlockSums {
            cycle: header.cycle,
            first_step: header.step,
            start_time: header.time,
            ..Default::default()
        };
        self.field_active = header.cycle >= self.field_from && header.cycle < self.ready_at;
        self.field.cycles += u64::from(self.field_active);
        let regions = self.regions;
        for ((region, y), p) in self
            .start_region
            .iter_mut()
            .zip(self.start_y.iter_mut())
            .zip(particles)
        {
            *region = (u8::from(regions.in_centre(p.x)) * IN_CENTRE)
                | (u8::from(regions.in_edge(p.x)) * IN_EDGE);
            *y = p.y;
        }
    }

    /// The hot loop: one pass over the sample, which also bins it into the velocity field
    /// when the field takes this sample (each particle is read once per step).
    #[inline]
    fn accumulate(&mut self, header: &StepHeader, particles: &[ParticleState]) {
        let bin = self.field_active && self.field_countdown == 0;
        let sums = if bin {
            self.field_countdown = self.config.field_sample_interval.max(1);
            let mut binner = self.field.binner();
            let sums = sample_sums(self.regions, self.inverse_d0, particles, |p| binner.add(p));
            binner.finish();
            sums
        } else {
            sample_sums(self.regions, self.inverse_d0, particles, |_| {})
        };
        if self.field_active {
            self.field_countdown -= 1;
        }
        let s = &mut self.sums;
        s.centre_vy += sums.centre_vy;
        s.centre_count += sums.centre_count;
        s.edge_vy += sums.edge_vy;
        s.edge_count += sums.edge_count;
        s.twice_energy += sums.twice_energy;
        s.samples += 1;
        s.last_step = header.step;
        if header.drive_revision != self.drive.revision {
            self.drive_mismatches += 1;
        }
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
        let rate = |sum: f64, count: u64| {
            (count > 0 && duration > 0.0).then(|| sum / (count as f64 * duration))
        };
        let mean = |sum: f64, count: u64| (count > 0).then(|| sum / count as f64);
        let per_sample = 1.0 / s.samples as f64;
        self.samples += s.samples;
        self.last_step = Some(s.last_step);
        let block = CycleBlock {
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
        };
        self.stats.push(&block);
        self.blocks.push(block);
        // The figures show the minimum window: the snapshot goes with the field's cycles.
        if header.cycle <= self.ready_at {
            self.snapshot.header = *header;
            self.snapshot.particles.clear();
            self.snapshot.particles.extend_from_slice(particles);
            self.snapshot_taken = true;
        }
    }

    /// Whether the epoch's first `measure_cycles` measured cycles are closed: its result is
    /// ready. Later samples keep refining the means.
    pub fn is_ready(&self) -> bool {
        self.stage == Stage::Measuring && self.sums.cycle >= self.ready_at
    }

    /// Whether the relaxation is over.
    pub fn is_measuring(&self) -> bool {
        self.stage == Stage::Measuring
    }

    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// The drive revision of the epoch's first sample.
    pub fn drive_revision(&self) -> u64 {
        self.drive.revision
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

    /// The running means and blocking errors over the closed blocks.
    pub fn stats(&self) -> &EpochStats {
        &self.stats
    }

    /// Sequence gaps in this epoch: since its first measured sample, and before it.
    pub fn samples_lost(&self) -> (u64, u64) {
        (self.samples_lost, self.relaxation_samples_lost)
    }

    /// The velocity field averaged over the field window so far.
    pub fn velocity_field(&self) -> &VelocityField {
        &self.field
    }

    /// The displacements, once their end sample has been seen.
    pub fn displacements(&self) -> Option<&DisplacementSet> {
        self.displacement.result()
    }

    /// The first sample of the most recent cycle boundary of the minimum measurement, i.e.
    /// the positions at the end of its last closed cycle (Fig. 1b, Fig. 3b).
    pub fn snapshot(&self) -> Option<&Snapshot> {
        self.snapshot_taken.then_some(&self.snapshot)
    }

    /// Everything measured so far in this epoch, as numbers for summary.json.
    pub fn summary(&self) -> Summary {
        Summary::from_stats(
            &self.stats,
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
                relaxation_samples_lost: self.relaxation_samples_lost,
                drive_mismatches: self.drive_mismatches,
                first_step: self.first_step,
                last_step: self.last_step,
                displacement_cycles: self.displacement.result().map(|d| d.cycles),
                field_samples: self.field.samples,
                field_cycles: self.field.cycles,
                done: self.is_ready(),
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

/// One sample's sums over its particles (see [`sample_sums`]).
#[derive(Debug, Clone, Copy, Default)]
struct SampleSums {
    centre_vy: f64,
    centre_count: u64,
    edge_vy: f64,
    edge_count: u64,
    twice_energy: f64,
}

/// The sums of one sample in particle order: three independent sums and two counts, no
/// branches on particle data, and `also(p)` on every particle in the same pass.
#[inline(always)]
fn sample_sums(
    regions: Regions,
    inverse_d0: f64,
    particles: &[ParticleState],
    also: impl FnMut(&ParticleState),
) -> SampleSums {
    #[cfg(target_arch = "x86_64")]
    {
        sse2::sample_sums(regions, inverse_d0, particles, also)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        sample_sums_scalar(regions, inverse_d0, particles, also)
    }
}

/// [`sample_sums`] one value at a time: the reference of the SSE2 loop, which gives the
/// same bits.
#[cfg_attr(all(target_arch = "x86_64", not(test)), allow(dead_code))]
#[inline(always)]
fn sample_sums_scalar(
    regions: Regions,
    inverse_d0: f64,
    particles: &[ParticleState],
    mut also: impl FnMut(&ParticleState),
) -> SampleSums {
    let mut s = SampleSums::default();
    for p in particles {
        let centre = regions.in_centre(p.x);
        let edge = regions.in_edge(p.x);
        s.centre_vy += if centre { p.vy } else { 0.0 };
        s.centre_count += u64::from(centre);
        s.edge_vy += if edge { p.vy } else { 0.0 };
        s.edge_count += u64::from(edge);
        let relative_diameter = p.diameter * inverse_d0;
        s.twice_energy += relative_diameter * relative_diameter * (p.vx * p.vx + p.vy * p.vy);
        also(p);
    }
    s
}

/// The region sums of [`sample_sums_scalar`] with the centre in one lane and the edge in
/// the other of SSE2 registers (every x86-64 CPU has SSE2): each lane adds the same values
/// in the same order, so the sums are the same bits, but the selects are masks. (Written
/// as selects, they became branches, which cost more instructions and mispredict at the
/// regions' edges.)
#[cfg(target_arch = "x86_64")]
mod sse2 {
    use std::arch::x86_64::*;

    use super::{ParticleState, Regions, SampleSums};

    #[inline(always)]
    pub(super) fn sample_sums(
        regions: Regions,
        inverse_d0: f64,
        particles: &[ParticleState],
        mut also: impl FnMut(&ParticleState),
    ) -> SampleSums {
        // SAFETY: SSE2 is part of x86-64; these intrinsics only compute on registers.
        unsafe {
            // Lane 0 the centre: centre_from <= x < centre_to; lane 1 the edge:
            // x >= edge_from || x < edge_below.
            let from = _mm_set_pd(regions.edge_from, regions.centre_from);
            let below = _mm_set_pd(regions.edge_below, regions.centre_to);
            let mut vy_sums = _mm_setzero_pd();
            let mut counts = _mm_setzero_si128();
            let mut twice_energy = 0.0;
            for p in particles {
                let x = _mm_set1_pd(p.x);
                let at_least = _mm_cmpge_pd(x, from);
                let under = _mm_cmplt_pd(x, below);
                // Lane 0 from the and, lane 1 from the or.
                let inside = _mm_move_sd(_mm_or_pd(at_least, under), _mm_and_pd(at_least, under));
                vy_sums = _mm_add_pd(vy_sums, _mm_and_pd(inside, _mm_set1_pd(p.vy)));
                // A true lane is all ones, −1 as an integer.
                counts = _mm_sub_epi64(counts, _mm_castpd_si128(inside));
                let relative_diameter = p.diameter * inverse_d0;
                twice_energy += relative_diameter * relative_diameter * (p.vx * p.vx + p.vy * p.vy);
                also(p);
            }
            let mut v = [0.0f64; 2];
            _mm_storeu_pd(v.as_mut_ptr(), vy_sums);
            let mut c = [0u64; 2];
            _mm_storeu_si128(c.as_mut_ptr().cast(), counts);
            SampleSums {
                centre_vy: v[0],
                centre_count: c[0],
                edge_vy: v[1],
                edge_count: c[1],
                twice_energy,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::MeanWithError;
    use crate::test_support::{
        allocations, header, particle, scene, scene_of_width, STEPS_PER_CYCLE,
    };

    /// The SSE2 loop of the sample sums gives the scalar loop's bits, on the regions'
    /// bounds too, for particles in both regions, in neither, and outside the box.
    #[test]
    fn the_sample_sums_are_the_scalar_loops_bits() {
        let regions = Regions::new(0.02, 0.001, msgs::scene::Sides::Periodic);
        let bounds = [
            regions.centre_from,
            regions.centre_to,
            regions.edge_below,
            regions.edge_from,
        ];
        let mut particles = Vec::new();
        for k in 0..997u32 {
            let t = f64::from(k);
            let x = match k % 5 {
                0 => bounds[k as usize / 5 % 4],
                1 => -0.001 + 0.022 * (t * 0.618).fract(),
                _ => 0.02 * (t * 0.382).fract(),
            };
            particles.push(ParticleState {
                x,
                y: 0.003 * (t * 0.17).fract(),
                vx: (t * 0.7).sin() * 0.1,
                vy: (t * 1.3).cos() * 0.1 + 1e-17 * t,
                x_unwrapped: x,
                diameter: 0.001 * (0.75 + 0.5 * (t * 0.29).fract()),
            });
        }
        let bits = |s: SampleSums| {
            (
                s.centre_vy.to_bits(),
                s.centre_count,
                s.edge_vy.to_bits(),
                s.edge_count,
                s.twice_energy.to_bits(),
            )
        };
        let mut seen = (0, 0);
        let fast = sample_sums(regions, 1000.0, &particles, |_| seen.0 += 1);
        let slow = sample_sums_scalar(regions, 1000.0, &particles, |_| seen.1 += 1);
        assert_eq!(bits(fast), bits(slow));
        assert_eq!(seen, (particles.len(), particles.len()));
        assert!(fast.centre_count > 100 && fast.edge_count > 100);
    }

    /// Feeds steps `from..=to` with particles moved by `state(step, &mut particles)` and
    /// returns the progress of every sample.
    fn feed(
        analysis: &mut CycleAnalysis,
        scene: &Scene,
        steps: std::ops::RangeInclusive<u64>,
        particles: &mut [ParticleState],
        mut state: impl FnMut(u64, f64, &mut [ParticleState]),
    ) -> Vec<Progress> {
        steps
            .map(|step| {
                let h = header(scene, step);
                state(step, h.time, particles);
                analysis.push(&h, particles).expect("valid sample")
            })
            .collect()
    }

    /// Two particles in the centre moving up at 3 mm/s, one at each edge moving down at
    /// 2 mm/s, all on straight lines so that the Lagrangian rates are the same.
    fn convection(
        scene: &Scene,
    ) -> (
        Vec<ParticleState>,
        impl FnMut(u64, f64, &mut [ParticleState]),
    ) {
        let d0 = scene.d0();
        let starts = [
            (9.0 * d0, 3e-3),
            (10.5 * d0, 3e-3),
            (0.5 * d0, -2e-3),
            (19.5 * d0, -2e-3),
        ];
        let particles = starts
            .iter()
            .map(|&(x, v)| particle(x, 5.0 * d0, 0.0, v, d0))
            .collect();
        let motion = move |_: u64, t: f64, ps: &mut [ParticleState]| {
            for (p, &(_, v)) in ps.iter_mut().zip(&starts) {
                p.vy = v;
                p.y = 5.0 * d0 + v * t;
            }
        };
        (particles, motion)
    }

    #[test]
    fn centre_up_edges_down_gives_v1_and_v2_exactly() {
        let s = scene(4, "periodic", 2, 5);
        let mut a = CycleAnalysis::from_scene(&s);
        let (mut ps, motion) = convection(&s);
        let progress = feed(&mut a, &s, 0..=7 * STEPS_PER_CYCLE, &mut ps, motion);
        assert_eq!(*progress.last().unwrap(), Progress::CycleClosed(6));
        assert!(a.is_ready());
        let sum = a.summary();
        assert!((sum.v1_mm_s.unwrap() - 3.0).abs() < 1e-12, "{sum:?}");
        assert!((sum.v2_mm_s.unwrap() + 2.0).abs() < 1e-12, "{sum:?}");
        assert!(
            (sum.v1_minus_v2_mm_s.unwrap() - 5.0).abs() < 1e-12,
            "{sum:?}"
        );
        assert!(sum.v1_stderr_mm_s.unwrap() < 1e-12 && sum.v2_stderr_mm_s.unwrap() < 1e-12);
        assert!(
            (sum.v1_lagrangian_mm_s.unwrap() - 3.0).abs() < 1e-9,
            "{sum:?}"
        );
        assert!(
            (sum.v2_lagrangian_mm_s.unwrap() + 2.0).abs() < 1e-9,
            "{sum:?}"
        );
        assert_eq!(sum.cycles_measured, 5);
        assert_eq!(sum.samples, 5 * STEPS_PER_CYCLE);
        assert_eq!((sum.first_step, sum.last_step), (Some(200), Some(699)));
        assert_eq!(
            (sum.centre_particles_mean, sum.edge_particles_mean),
            (Some(2.0), Some(2.0))
        );
        assert!(sum.done);
        assert_eq!(sum.frequency_hz, 50.0);
        assert!((sum.amplitude_d0 - 0.5).abs() < 1e-12);
        assert!((sum.drive_strength.unwrap() - 4.934_802).abs() < 1e-5);
        let cycles: Vec<u64> = a.blocks().iter().map(|b| b.cycle).collect();
        assert_eq!(cycles, [2, 3, 4, 5, 6]);
        assert!(a
            .blocks()
            .iter()
            .all(|b| (b.duration - 0.02).abs() < 1e-12 && b.samples == STEPS_PER_CYCLE));
        // The measurement goes on past `measure_cycles`: the next cycle enters the means
        // once a later sample closes it.
        let before = a.summary();
        assert_eq!(a.push(&header(&s, 701), &ps), Ok(Progress::Measuring));
        assert_eq!(a.summary(), before);
        let (mut ps, motion) = convection(&s);
        feed(&mut a, &s, 702..=800, &mut ps, motion);
        let after = a.summary();
        assert_eq!((after.cycles_measured, after.last_step), (6, Some(799)));
        assert!((after.v1_mm_s.unwrap() - 3.0).abs() < 1e-12);
        assert!(after.done);
    }

    #[test]
    fn samples_whose_particles_are_not_needed_may_carry_any_particles() {
        // Real particles every sample against NaN ones wherever `needs_particles` says
        // they are not read: the summaries and blocks must agree bit for bit, and the
        // analysis must have declined the particles of every relaxation sample.
        let s = scene(4, "periodic", 2, 3);
        let (mut ps, mut motion) = convection(&s);
        let mut full = CycleAnalysis::from_scene(&s);
        let mut lean = CycleAnalysis::from_scene(&s);
        let garbage = vec![particle(f64::NAN, f64::NAN, f64::NAN, f64::NAN, f64::NAN); ps.len()];
        let mut skipped = 0;
        for step in 0..=6 * STEPS_PER_CYCLE {
            let h = header(&s, step);
            motion(step, h.time, &mut ps);
            full.push(&h, &ps).expect("valid sample");
            let given = if lean.needs_particles(&h) {
                &ps
            } else {
                skipped += 1;
                &garbage
            };
            lean.push(&h, given).expect("valid sample");
        }
        assert!(full.is_ready() && lean.is_ready());
        // Relaxation is cycles 0 and 1; the first sample is read (to place the cycle).
        assert!(
            skipped >= 2 * STEPS_PER_CYCLE - 1,
            "{skipped} samples skipped"
        );
        assert_eq!(
            serde_json::to_string(&full.summary()).unwrap(),
            serde_json::to_string(&lean.summary()).unwrap()
        );
        assert_eq!(full.blocks(), lean.blocks());
        assert_eq!(full.velocity_field(), lean.velocity_field());
        assert_eq!(full.snapshot(), lean.snapshot());
        assert_eq!(full.displacements(), lean.displacements());
    }

    #[test]
    fn blocks_with_known_values_give_known_mean_and_stderr() {
        let s = scene(1, "periodic", 0, 5);
        let mut a = CycleAnalysis::from_scene(&s);
        let mut ps = vec![particle(10.0 * s.d0(), 0.005, 0.0, 0.0, s.d0())];
        // vy = cycle mm/s: the blocks are 0, 1, 2, 3, 4.
        feed(
            &mut a,
            &s,
            0..=5 * STEPS_PER_CYCLE,
            &mut ps,
            |step, _, p| p[0].vy = 1e-3 * (step / STEPS_PER_CYCLE) as f64,
        );
        let sum = a.summary();
        assert!((sum.v1_mm_s.unwrap() - 2.0).abs() < 1e-12);
        assert!((sum.v1_stderr_mm_s.unwrap() - 0.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(sum.v2_mm_s, None, "no particle was ever at an edge");
        assert_eq!(sum.v2_stderr_mm_s, None);
    }

    #[test]
    fn v1_minus_v2_cancels_the_motion_of_the_whole_bed() {
        // The bed rises and falls by ±40 mm/s on alternate cycles (period doubling) on top
        // of a convection of v1 = 3, v2 = -2 mm/s.
        let s = scene(2, "periodic", 0, 6);
        let d0 = s.d0();
        let mut a = CycleAnalysis::from_scene(&s);
        let mut ps = vec![
            particle(10.0 * d0, 3.0 * d0, 0.0, 0.0, d0),
            particle(0.5 * d0, 3.0 * d0, 0.0, 0.0, d0),
        ];
        feed(
            &mut a,
            &s,
            0..=6 * STEPS_PER_CYCLE,
            &mut ps,
            |step, _, p| {
                let bed = if (step / STEPS_PER_CYCLE) & 1 == 0 {
                    40e-3
                } else {
                    -40e-3
                };
                p[0].vy = 3e-3 + bed;
                p[1].vy = -2e-3 + bed;
            },
        );
        let sum = a.summary();
        assert!((sum.v1_mm_s.unwrap() - 3.0).abs() < 1e-9);
        assert!(
            sum.v1_stderr_mm_s.unwrap() > 10.0,
            "single cycles scatter with the bed"
        );
        assert!((sum.v1_minus_v2_mm_s.unwrap() - 5.0).abs() < 1e-9);
        assert!(sum.v1_minus_v2_stderr_mm_s.unwrap() < 1e-9);
    }

    #[test]
    fn relaxation_counts_cycles_from_the_first_sample() {
        let s = scene(4, "periodic", 2, 3);
        let (mut ps, mut motion) = convection(&s);
        // First sample in the middle of cycle 1: cycles 1 (partial) and 2 relax, 3 is measured.
        let mut a = CycleAnalysis::from_scene(&s);
        let progress = feed(&mut a, &s, 150..=400, &mut ps, &mut motion);
        assert!(progress[..150].iter().all(|p| *p == Progress::Relaxing));
        assert_eq!(
            progress[150],
            Progress::Measuring,
            "step 300 is the first measured"
        );
        assert_eq!(a.summary().first_step, Some(300));
        assert_eq!(*progress.last().unwrap(), Progress::CycleClosed(3));
        assert_eq!(a.blocks().len(), 1);

        // Without relaxation a partial first cycle is skipped, not measured as a block.
        let mut a = CycleAnalysis::new(&s, AnalysisConfig::from_scene(&s).with_cycles(0, 3));
        feed(&mut a, &s, 150..=300, &mut ps, &mut motion);
        assert_eq!(a.summary().first_step, Some(200));
        // A first sample that begins its cycle starts the measurement at once.
        let mut a = CycleAnalysis::new(&s, AnalysisConfig::from_scene(&s).with_cycles(0, 3));
        feed(&mut a, &s, 100..=100, &mut ps, &mut motion);
        assert_eq!(a.summary().first_step, Some(100));
        // Relaxation counted from a later start: 10 cycles from cycle 7 end at cycle 17.
        let mut a = CycleAnalysis::new(&s, AnalysisConfig::from_scene(&s).with_cycles(10, 3));
        let progress = feed(&mut a, &s, 700..=1700, &mut ps, &mut motion);
        assert_eq!(
            progress
                .iter()
                .filter(|p| **p == Progress::Relaxing)
                .count(),
            1000
        );
        assert_eq!(a.summary().first_step, Some(1700));
    }

    #[test]
    fn kinetic_energy_weights_mass_by_diameter_squared() {
        let s = scene(2, "periodic", 0, 2);
        let d0 = s.d0();
        let mut a = CycleAnalysis::from_scene(&s);
        // ½·1·(3² + 4²) + ½·(1.5)²·(2²) = 12.5 + 4.5 = 17 m0·m²/s².
        let mut ps = vec![
            particle(3.0 * d0, 0.01, 3.0, 4.0, d0),
            particle(6.0 * d0, 0.01, -2.0, 0.0, 1.5 * d0),
        ];
        feed(&mut a, &s, 0..=2 * STEPS_PER_CYCLE, &mut ps, |_, _, _| {});
        let sum = a.summary();
        assert!(
            (sum.kinetic_energy_mean.unwrap() - 17.0).abs() < 1e-12,
            "{sum:?}"
        );
        assert_eq!(sum.kinetic_energy_stderr, Some(0.0));
        assert!(a
            .blocks()
            .iter()
            .all(|b| (b.kinetic_energy - 17.0).abs() < 1e-12));
    }

    #[test]
    fn wall_scenes_measure_v2_within_two_d0_of_the_walls() {
        // L = 46 d0: 0.1 L = 4.6 d0, so a particle at 3 d0 is an edge particle of a periodic
        // box but not of a box with walls.
        let run = |sides: &str| {
            let s = scene_of_width(3, sides, 46.0, 0, 2);
            let d0 = s.d0();
            let mut a = CycleAnalysis::from_scene(&s);
            let mut ps = vec![
                particle(1.5 * d0, 0.01, 0.0, -4e-3, d0),
                particle(3.0 * d0, 0.01, 0.0, 2e-3, d0),
                particle(45.0 * d0, 0.01, 0.0, -1e-3, d0),
            ];
            feed(&mut a, &s, 0..=2 * STEPS_PER_CYCLE, &mut ps, |_, _, _| {});
            a.summary().v2_mm_s.unwrap()
        };
        assert!((run("walls") - (-2.5)).abs() < 1e-12);
        assert!((run("periodic") - (-1.0)).abs() < 1e-12);
    }

    #[test]
    fn displacements_unwrap_across_the_seam() {
        let s = scene(1, "periodic", 1, 4);
        let d0 = s.d0();
        let width = s.width();
        let mut config = AnalysisConfig::from_scene(&s);
        config.displacement_cycles = Some(2);
        let mut a = CycleAnalysis::new(&s, config);
        // Moves right at 0.1 m/s from x = 19 d0: 2 cycles (0.04 s) later it has moved 4 d0
        // and wrapped to x = 3 d0.
        let speed = 0.1;
        let mut ps = vec![particle(0.0, 0.004, speed, 0.0, d0)];
        let t_start = header(&s, 100).time;
        feed(&mut a, &s, 0..=300, &mut ps, |_, t, p| {
            let unwrapped = 19.0 * d0 + speed * (t - t_start);
            p[0].x_unwrapped = unwrapped;
            p[0].x = unwrapped.rem_euclid(width);
        });
        let set = a.displacements().expect("two cycles have passed");
        assert_eq!((set.cycles, set.start_step, set.end_step), (2, 100, 300));
        let d = set.particles[0];
        assert!((d.x0 - 19.0 * d0).abs() < 1e-12);
        assert!((d.dx - 4.0 * d0).abs() < 1e-12, "dx = {} d0", d.dx / d0);
        assert_eq!(d.dy, 0.0);
        assert!(!a.is_ready());
    }

    #[test]
    fn the_field_averages_only_the_last_k_cycles() {
        let s = scene(4, "periodic", 0, 5);
        let mut config = AnalysisConfig::from_scene(&s);
        config.field_cycles = Some(2);
        let mut a = CycleAnalysis::new(&s, config);
        let d0 = s.d0();
        let mut ps = vec![particle(10.5 * d0, 2.5 * d0, 0.0, 0.0, d0); 4];
        // vy = 1 mm/s in cycles 0–2 and 7 mm/s in the last two: the field must show 7.
        feed(&mut a, &s, 0..=500, &mut ps, |step, _, p| {
            let v = if step < 300 { 1e-3 } else { 7e-3 };
            p.iter_mut().for_each(|p| p.vy = v);
        });
        let field = a.velocity_field();
        assert_eq!((field.samples, field.cycles), (200, 2));
        let occupied: Vec<_> = field.bins().filter(|b| b.count > 0).collect();
        assert_eq!(occupied.len(), 1);
        let (vx, vy) = occupied[0].velocity.unwrap();
        assert_eq!(vx, 0.0);
        assert!((vy - 7e-3).abs() < 1e-15);
        assert_eq!(occupied[0].occupancy, 4.0);
        assert_eq!(a.summary().field_samples, 200);

        // Every 10th sample of the same window.
        let mut config = AnalysisConfig::from_scene(&s);
        config.field_cycles = Some(2);
        config.field_sample_interval = 10;
        let mut a = CycleAnalysis::new(&s, config);
        feed(&mut a, &s, 0..=500, &mut ps, |_, _, _| {});
        assert_eq!(a.velocity_field().samples, 20);
    }

    #[test]
    fn snapshot_is_the_end_of_the_last_closed_cycle() {
        // Cycle 0 relaxes, cycles 1 and 2 are measured: boundaries at steps 200 and 300.
        let s = scene(4, "periodic", 1, 2);
        let mut a = CycleAnalysis::from_scene(&s);
        let (mut ps, mut motion) = convection(&s);
        feed(&mut a, &s, 0..=150, &mut ps, &mut motion);
        assert!(a.snapshot().is_none(), "no cycle closed yet");
        feed(&mut a, &s, 151..=250, &mut ps, &mut motion);
        let snap = a.snapshot().unwrap();
        assert_eq!(snap.header.step, 200);
        assert_eq!(snap.particles[0], ps_at(&s, 200));
        feed(&mut a, &s, 251..=400, &mut ps, &mut motion);
        assert!(a.is_ready());
        assert_eq!(a.snapshot().unwrap().header.step, 300);
        assert_eq!(a.snapshot().unwrap().particles.len(), 4);
    }

    /// Particle 0 of [`convection`] at `step`.
    fn ps_at(s: &Scene, step: u64) -> ParticleState {
        let (mut ps, mut motion) = convection(s);
        motion(step, header(s, step).time, &mut ps);
        ps[0]
    }

    #[test]
    fn a_new_epoch_forgets_the_measurement_and_relaxes_again() {
        let s = scene(4, "periodic", 1, 2);
        let mut a = CycleAnalysis::from_scene(&s);
        let (mut ps, mut motion) = convection(&s);
        feed(&mut a, &s, 0..=300, &mut ps, &mut motion);
        assert!(a.is_ready());
        a.start_epoch(3);
        assert_eq!(a.epoch(), 1);
        assert!(
            !a.is_ready()
                && a.blocks().is_empty()
                && a.snapshot().is_none()
                && a.displacements().is_none()
        );
        assert_eq!(a.velocity_field().samples, 0);
        // Cycles 4, 5, 6 relax; 7 and 8 are measured at the new drive.
        let progress: Vec<Progress> = (450..=900)
            .map(|step| {
                let mut h = header(&s, step);
                h.drive_revision = 1;
                h.frequency = 60.0;
                motion(step, h.time, &mut ps);
                a.push(&h, &ps).unwrap()
            })
            .collect();
        assert_eq!(
            progress
                .iter()
                .filter(|p| **p == Progress::Relaxing)
                .count(),
            250
        );
        let sum = a.summary();
        assert_eq!(
            (sum.epoch, sum.drive_revision, sum.frequency_hz),
            (1, 1, 60.0)
        );
        assert_eq!(
            (
                sum.first_step,
                sum.cycles_measured,
                sum.drive_mismatched_samples
            ),
            (Some(700), 2, 0)
        );
        assert!((sum.v1_mm_s.unwrap() - 3.0).abs() < 1e-12);
        assert!(sum.done);
    }

    #[test]
    fn lost_samples_are_counted_and_bad_samples_refused() {
        let s = scene(4, "periodic", 0, 3);
        let mut a = CycleAnalysis::from_scene(&s);
        let (mut ps, mut motion) = convection(&s);
        for step in (0..=120).filter(|s| !(50..53).contains(s)) {
            let h = header(&s, step);
            motion(step, h.time, &mut ps);
            a.push(&h, &ps).unwrap();
        }
        assert_eq!(a.summary().samples_lost, 3);
        assert_eq!(a.summary().relaxation_samples_lost, 0);
        // Cycle 0 (100 steps less the 3 lost) is closed; cycle 1 is still open.
        assert_eq!(a.summary().samples, 97);
        assert_eq!(
            a.push(&header(&s, 121), &ps[..3]),
            Err(AnalysisError::ParticleCount {
                expected: 4,
                got: 3
            })
        );
        assert!(matches!(
            a.push(&header(&s, 10), &ps),
            Err(AnalysisError::CycleWentBack {
                from: 1,
                to: 0,
                step: 10
            })
        ));
    }

    #[test]
    fn relaxation_losses_are_counted_apart_from_measurement_losses() {
        // Relax cycle 0, measure from cycle 1: 4 samples lost while relaxing, 2 while measuring.
        let s = scene(4, "periodic", 1, 3);
        let mut a = CycleAnalysis::from_scene(&s);
        let (mut ps, mut motion) = convection(&s);
        let gaps = |step: &u64| (40..44).contains(step) || (150..152).contains(step);
        for step in (0..=300).filter(|s| !gaps(s)) {
            let h = header(&s, step);
            motion(step, h.time, &mut ps);
            a.push(&h, &ps).unwrap();
        }
        let sum = a.summary();
        assert_eq!((sum.samples_lost, sum.relaxation_samples_lost), (2, 4));
        assert_eq!(a.samples_lost(), (2, 4));
    }

    #[test]
    fn an_epoch_carries_the_drive_of_its_first_sample_even_unmeasured() {
        // Two drive changes in quick succession: the first epoch never gets past its
        // relaxation, yet it reports the drive it saw, not the one before it.
        let s = scene(4, "periodic", 2, 2);
        let mut a = CycleAnalysis::from_scene(&s);
        let (mut ps, mut motion) = convection(&s);
        let mut feed_drive =
            |a: &mut CycleAnalysis, steps: std::ops::RangeInclusive<u64>, f: f64, rev: u64| {
                for step in steps {
                    let mut h = header(&s, step);
                    h.frequency = f;
                    h.drive_revision = rev;
                    motion(step, h.time, &mut ps);
                    a.push(&h, &ps).unwrap();
                }
            };
        feed_drive(&mut a, 0..=500, 50.0, 0);
        a.start_epoch(2);
        feed_drive(&mut a, 501..=510, 69.0, 1);
        let quick = a.summary();
        assert_eq!(
            (
                quick.epoch,
                quick.drive_revision,
                quick.frequency_hz,
                quick.cycles_measured
            ),
            (1, 1, 69.0, 0)
        );
        assert!(!quick.done && quick.v1_mm_s.is_none());
        a.start_epoch(2);
        feed_drive(&mut a, 511..=1100, 70.0, 2);
        let measured = a.summary();
        assert_eq!(
            (
                measured.epoch,
                measured.drive_revision,
                measured.frequency_hz
            ),
            (2, 2, 70.0)
        );
        // Cycles 5 (partial) and 6 relax; 7..=10 are closed by step 1100.
        assert_eq!(measured.cycles_measured, 4);
        assert!(measured.done);
        assert_eq!(measured.drive_mismatched_samples, 0);
    }

    #[test]
    fn running_errors_shrink_as_the_epoch_goes_on() {
        // v1 alternates by ±1 mm/s between cycles around 3 mm/s (period doubling) plus a
        // small deterministic scatter: the blocking error falls as cycles accumulate.
        let s = scene(1, "periodic", 0, 8);
        let d0 = s.d0();
        let mut a = CycleAnalysis::from_scene(&s);
        let mut ps = vec![particle(10.0 * d0, 0.005, 0.0, 0.0, d0)];
        let mut errors = Vec::new();
        for step in 0..=256 * STEPS_PER_CYCLE {
            let h = header(&s, step);
            let c = step / STEPS_PER_CYCLE;
            let alternation = if c.is_multiple_of(2) { 1e-3 } else { -1e-3 };
            let scatter = 1e-4 * ((c * 7919 % 13) as f64 - 6.0);
            ps[0].vy = 3e-3 + alternation + scatter;
            if let Progress::CycleClosed(_) = a.push(&h, &ps).unwrap() {
                if let Some(e) = a.summary().v1_stderr_mm_s {
                    errors.push(e);
                }
            }
        }
        let sum = a.summary();
        assert_eq!(sum.cycles_measured, 256);
        assert!((sum.v1_mm_s.unwrap() - 3.0).abs() < 0.01, "{sum:?}");
        let naive = MeanWithError::of_blocks(a.blocks().iter().map(|b| b.v1))
            .unwrap()
            .stderr
            .unwrap()
            * 1e3;
        let blocked = sum.v1_stderr_mm_s.unwrap();
        assert!(blocked < naive / 3.0, "blocked {blocked}, naive {naive}");
        assert!(sum.v1_block_cycles.unwrap() >= 2);
        assert!(errors.last().unwrap() < &(errors[0] / 1.5), "{errors:?}");
    }

    #[test]
    fn one_block_gives_null_error_bars_in_json() {
        let s = scene(4, "periodic", 0, 1);
        let mut a = CycleAnalysis::from_scene(&s);
        let (mut ps, motion) = convection(&s);
        feed(&mut a, &s, 0..=100, &mut ps, motion);
        let sum = a.summary();
        assert_eq!(sum.v1_stderr_mm_s, None);
        assert_eq!(sum.kinetic_energy_stderr, None);
        let json = sum.to_json();
        assert!(json.contains("\"v1_stderr_mm_s\": null"), "{json}");
        assert!(!json.contains("NaN"));
        let back: Summary = serde_json::from_str(&json).unwrap();
        assert_eq!(back, sum);
    }

    #[test]
    fn push_allocates_nothing() {
        let s = scene(4, "periodic", 1, 3);
        let mut a = CycleAnalysis::from_scene(&s);
        let (mut ps, mut motion) = convection(&s);
        // Through relaxation, measurement, every cycle boundary, the displacement end and done.
        let headers: Vec<StepHeader> = (0..=450).map(|step| header(&s, step)).collect();
        let before = allocations::count();
        for h in &headers {
            motion(h.step, h.time, &mut ps);
            a.push(h, &ps).unwrap();
        }
        assert_eq!(allocations::count() - before, 0);
        assert!(a.is_ready());
    }
}
