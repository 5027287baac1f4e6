//! Plain-data types that travel through shared memory.
//!
//! Every type here is `#[repr(C)]`, holds no pointer and has no `Drop`, so a subscriber in
//! another process can read it in place. The `type_name` carries a layout version: a node
//! built from an older layout gets a service-open error instead of misreading bytes.

#[cfg(feature = "bus")]
use iceoryx2::prelude::ZeroCopySend;

/// The state of one disk at the end of a step, in SI units (m, m/s).
///
/// `x` is wrapped into `[0, L)` for periodic scenes; `x_unwrapped` keeps counting across the
/// seam so that displacements (Fig. 1a) need no guessing.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend))]
#[cfg_attr(feature = "bus", type_name("granular.ParticleState.v1"))]
pub struct ParticleState {
    pub x: f64,
    pub y: f64,
    pub vx: f64,
    pub vy: f64,
    pub x_unwrapped: f64,
    /// Diameter d_i; the mass is m_i = (d_i/d0)² in units of the mass of a d0 disk.
    pub diameter: f64,
}

/// The rotation of one disk at the end of a step (docs/model.md §9), beside its
/// [`ParticleState`] of the same id: a scene with rotation publishes these on their own
/// service, with the same [`StepHeader`] as the states of that step.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend))]
#[cfg_attr(feature = "bus", type_name("granular.RotationState.v1"))]
pub struct RotationState {
    /// Angular velocity ω, rad/s, counter-clockwise positive.
    pub omega: f64,
    /// Angle θ turned since the start, rad (not wrapped), counter-clockwise positive.
    pub angle: f64,
}

/// What every sample carries besides the particles: where in the run and in the drive it is.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend))]
#[cfg_attr(feature = "bus", type_name("granular.StepHeader.v1"))]
pub struct StepHeader {
    /// Steps completed since the start of the run (the state is at the end of this step).
    pub step: u64,
    /// Simulated time t = step · dt, in s.
    pub time: f64,
    /// Plate phase φ, accumulated (not wrapped), rad. The cycle index is ⌊φ / 2π⌋.
    pub phase: f64,
    /// Plate frequency f in Hz at this step.
    pub frequency: f64,
    /// Plate amplitude A0 in m at this step.
    pub amplitude: f64,
    /// Spatial modulation B of the amplitude at this step.
    pub modulation: f64,
    /// Completed drive cycles, ⌊φ / 2π⌋.
    pub cycle: u64,
    /// Counts samples sent by this publisher; a gap means a lost sample.
    pub sequence: u64,
    /// Identifies the scene (hash of its canonical encoding) so mixed runs are noticed.
    pub scene_id: u64,
    /// Incremented by every drive change, so an analysis can start a new epoch.
    pub drive_revision: u64,
    /// Number of particles in the sample.
    pub particle_count: u64,
    /// Time step dt in s.
    pub time_step: f64,
}

impl StepHeader {
    /// Plate height z0(x) = A(x) sin φ with A(x) = A0 [1 - B cos(2πx/L)], in m.
    pub fn plate_height(&self, x: f64, width: f64) -> f64 {
        let a =
            self.amplitude * (1.0 - self.modulation * (std::f64::consts::TAU * x / width).cos());
        a * self.phase.sin()
    }
}

/// Bits of [`CycleReport::valid`]: which of the report's numbers hold a value. A quantity
/// that could not be measured (no particle in a region, fewer than two cycles for an error)
/// is 0.0 with its bit clear, never NaN.
pub mod report_valid {
    pub const V1: u32 = 1 << 0;
    pub const V2: u32 = 1 << 1;
    pub const V1_MINUS_V2_MEAN: u32 = 1 << 2;
    pub const V1_MINUS_V2_STDERR: u32 = 1 << 3;
    pub const V1_MEAN: u32 = 1 << 4;
    pub const V1_STDERR: u32 = 1 << 5;
    pub const V2_MEAN: u32 = 1 << 6;
    pub const V2_STDERR: u32 = 1 << 7;
    pub const ENERGY_MEAN: u32 = 1 << 8;
    pub const ENERGY_STDERR: u32 = 1 << 9;
    pub const ENERGY: u32 = 1 << 10;
}

/// One analysis node's report at the close of a measured drive cycle, published on the
/// results service: that cycle's values and the epoch's running means with their blocking
/// error bars (docs/model.md §5), which shrink for as long as the drive holds.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend))]
#[cfg_attr(feature = "bus", type_name("granular.CycleReport.v2"))]
pub struct CycleReport {
    /// Process id of the analysis node (several may publish).
    pub source: u64,
    /// Epoch: one per drive setting, counted from 0.
    pub epoch: u64,
    /// `drive_revision` the epoch measures (the one its first sample carried).
    pub drive_revision: u64,
    /// The cycle ⌊φ / 2π⌋ this report closes.
    pub cycle: u64,
    /// Step of the sample that closed the cycle.
    pub step: u64,
    /// Samples in this cycle.
    pub samples: u64,
    /// Sequence gaps of the epoch since its first measured sample, and while it relaxed.
    pub samples_lost: u64,
    pub relaxation_samples_lost: u64,
    /// Cycles in the running means, and the count after which the result is ready.
    pub cycles_measured: u64,
    pub measure_cycles: u64,
    /// Cycles per block at which the error of v1 − v2 was taken (0: no error yet).
    pub v1_minus_v2_block_cycles: u64,
    /// [`report_valid`] bits.
    pub valid: u32,
    /// 1 once `cycles_measured >= measure_cycles`.
    pub ready: u32,
    /// Drive of the cycle: f (Hz), A0 (m), B.
    pub frequency: f64,
    pub amplitude: f64,
    pub modulation: f64,
    /// This cycle's mean vertical velocity in the centre and edge regions, m/s, and its mean
    /// kinetic energy, m0·m²/s² (docs/model.md §5).
    pub v1: f64,
    pub v2: f64,
    pub energy: f64,
    /// Running means over the epoch's measured cycles and their standard errors (m/s;
    /// m0·m²/s² for the energy).
    pub v1_minus_v2_mean: f64,
    pub v1_minus_v2_stderr: f64,
    pub v1_mean: f64,
    pub v1_stderr: f64,
    pub v2_mean: f64,
    pub v2_stderr: f64,
    pub energy_mean: f64,
    pub energy_stderr: f64,
}

impl CycleReport {
    fn pick(&self, bit: u32, value: f64) -> Option<f64> {
        (self.valid & bit != 0).then_some(value)
    }

    /// Stores `value` under `bit` (a non-finite value is stored as absent).
    pub fn set(&mut self, bit: u32, slot: fn(&mut CycleReport) -> &mut f64, value: Option<f64>) {
        match value.filter(|v| v.is_finite()) {
            Some(v) => {
                *slot(self) = v;
                self.valid |= bit;
            }
            None => {
                *slot(self) = 0.0;
                self.valid &= !bit;
            }
        }
    }

    pub fn v1(&self) -> Option<f64> {
        self.pick(report_valid::V1, self.v1)
    }
    pub fn v2(&self) -> Option<f64> {
        self.pick(report_valid::V2, self.v2)
    }
    pub fn v1_minus_v2_mean(&self) -> Option<f64> {
        self.pick(report_valid::V1_MINUS_V2_MEAN, self.v1_minus_v2_mean)
    }
    pub fn v1_minus_v2_stderr(&self) -> Option<f64> {
        self.pick(report_valid::V1_MINUS_V2_STDERR, self.v1_minus_v2_stderr)
    }
    pub fn v1_mean(&self) -> Option<f64> {
        self.pick(report_valid::V1_MEAN, self.v1_mean)
    }
    pub fn v1_stderr(&self) -> Option<f64> {
        self.pick(report_valid::V1_STDERR, self.v1_stderr)
    }
    pub fn v2_mean(&self) -> Option<f64> {
        self.pick(report_valid::V2_MEAN, self.v2_mean)
    }
    pub fn v2_stderr(&self) -> Option<f64> {
        self.pick(report_valid::V2_STDERR, self.v2_stderr)
    }
    /// This cycle's kinetic energy.
    pub fn energy_value(&self) -> Option<f64> {
        self.pick(report_valid::ENERGY, self.energy)
    }
    pub fn energy_mean(&self) -> Option<f64> {
        self.pick(report_valid::ENERGY_MEAN, self.energy_mean)
    }
    pub fn energy_stderr(&self) -> Option<f64> {
        self.pick(report_valid::ENERGY_STDERR, self.energy_stderr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    /// Subscribers in other languages mirror this layout; a change must change the type name.
    #[test]
    fn cycle_report_layout_is_fixed() {
        assert_eq!(size_of::<CycleReport>(), 208);
        assert_eq!(offset_of!(CycleReport, drive_revision), 16);
        assert_eq!(offset_of!(CycleReport, v1_minus_v2_block_cycles), 80);
        assert_eq!(offset_of!(CycleReport, valid), 88);
        assert_eq!(offset_of!(CycleReport, ready), 92);
        assert_eq!(offset_of!(CycleReport, frequency), 96);
        assert_eq!(offset_of!(CycleReport, v1), 120);
        assert_eq!(offset_of!(CycleReport, v1_minus_v2_mean), 144);
        assert_eq!(offset_of!(CycleReport, energy_stderr), 200);
    }

    #[test]
    fn rotation_state_layout_is_fixed() {
        assert_eq!(size_of::<RotationState>(), 16);
        assert_eq!(offset_of!(RotationState, omega), 0);
        assert_eq!(offset_of!(RotationState, angle), 8);
    }

    #[test]
    fn absent_values_are_zero_with_their_bit_clear() {
        let mut r = CycleReport::default();
        r.set(report_valid::V1, |r| &mut r.v1, Some(f64::NAN));
        assert_eq!((r.v1(), r.v1, r.valid), (None, 0.0, 0));
        r.set(report_valid::V1, |r| &mut r.v1, Some(2e-3));
        assert_eq!(r.v1(), Some(2e-3));
        r.set(report_valid::V1, |r| &mut r.v1, None);
        assert_eq!((r.v1(), r.valid), (None, 0));
    }
}
