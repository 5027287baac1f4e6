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
