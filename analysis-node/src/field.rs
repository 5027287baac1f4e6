//! The coarse-grained velocity field of Fig. 1b: particle velocities averaged over time in
//! bins of about one diameter.
//!
//! The average is number-weighted: each bin holds the mean velocity of the particle centres
//! that were in it, over every sample of the averaging window (a particle-sample counts once
//! whatever its size). With w = 0.5 the masses span 0.56 to 1.56 m0, so a mass-weighted
//! (momentum) field would differ only slightly; number weighting keeps the bin means equal to
//! what v1 and v2 average, so the field and the v1/v2 numbers agree.

use msgs::{ParticleState, Scene};
use serde::{Deserialize, Serialize};

/// Dense random packing in 2D fills about this fraction of the area (also used by the scene
/// validation for lidded boxes).
const PACKING_FRACTION: f64 = 0.82;
/// The grid reaches this many packing heights above the plate: a driven bed expands, and
/// Γ ≈ 5–20 lifts the top layers well above the resting height.
const HEIGHT_FACTOR: f64 = 2.0;
/// Extra rows above that, in d0, for the few particles thrown highest.
const HEIGHT_MARGIN_D0: f64 = 4.0;

/// Where the bins are: `nx × ny` bins of `bin_width × bin_height` (m), the lower left corner
/// at `(0, y_origin)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FieldGrid {
    pub nx: usize,
    pub ny: usize,
    pub bin_width: f64,
    pub bin_height: f64,
    pub y_origin: f64,
}

impl FieldGrid {
    /// Bins of about d0: nx = round(L/d0), so that the bins tile the box exactly, and rows of
    /// the same height from the lowest plate position up to twice the dense-packing height
    /// plus a margin.
    pub fn for_scene(scene: &Scene) -> Self {
        let d0 = scene.d0();
        let width = scene.width();
        let nx = (width / d0).round().max(1.0) as usize;
        let bin_width = width / nx as f64;
        let w = scene.particles.polydispersity;
        // ⟨d²⟩ = d0² (1 + w²/12) for d uniform in d0 (1 ± w/2).
        let area = scene.particles.count as f64
            * std::f64::consts::FRAC_PI_4
            * d0
            * d0
            * (1.0 + w * w / 12.0);
        let packing_height = area / (PACKING_FRACTION * width);
        let lowest_plate = scene.amplitude() * (1.0 + scene.plate.modulation);
        let height = lowest_plate + HEIGHT_FACTOR * packing_height + HEIGHT_MARGIN_D0 * d0;
        let bin_height = bin_width;
        let ny = (height / bin_height).ceil().max(1.0) as usize;
        FieldGrid {
            nx,
            ny,
            bin_width,
            bin_height,
            y_origin: -lowest_plate,
        }
    }

    pub fn bins(&self) -> usize {
        self.nx * self.ny
    }

    /// Centre of bin (ix, iy), m.
    pub fn bin_centre(&self, ix: usize, iy: usize) -> (f64, f64) {
        (
            (ix as f64 + 0.5) * self.bin_width,
            self.y_origin + (iy as f64 + 0.5) * self.bin_height,
        )
    }
}

/// Running sums of the field; the means are taken only when read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VelocityField {
    pub grid: FieldGrid,
    /// Row-major (ix fastest). One record per bin, so that a particle landing in a bin
    /// touches one cache line: at N = 10⁵ the grid is megabytes and the bins a shuffled bed
    /// visits are far apart in memory.
    sums: Vec<BinSums>,
    /// Samples accumulated, for the mean occupancy of a bin.
    pub samples: u64,
    /// Drive cycles that contributed samples (counted by the cycle analysis).
    pub cycles: u64,
    /// Particle-samples that fell outside the grid (thrown above it, or outside [0, L)).
    pub outside: u64,
    /// Reciprocal bin sizes, so that binning multiplies instead of dividing.
    inverse_bin_width: f64,
    inverse_bin_height: f64,
}

/// Σ vx, Σ vy (m/s) and the number of particle-samples of one bin.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
struct BinSums {
    vx: f64,
    vy: f64,
    count: u64,
}

/// One bin of the averaged field, ready for a table or a figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldBin {
    pub ix: usize,
    pub iy: usize,
    /// Bin centre, m.
    pub x: f64,
    pub y: f64,
    /// Particle-samples that were in the bin.
    pub count: u64,
    /// Mean number of particle centres in the bin (count / samples).
    pub occupancy: f64,
    /// Number-weighted mean velocity, m/s; `None` for a bin that was never visited.
    pub velocity: Option<(f64, f64)>,
}

impl VelocityField {
    /// Panics if `nx` or `ny` exceeds u32 (binning casts through u32), or is zero.
    pub fn new(grid: FieldGrid) -> Self {
        assert!(
            (1..=u32::MAX as usize).contains(&grid.nx)
                && (1..=u32::MAX as usize).contains(&grid.ny),
            "field grid of {} × {} bins: each side must be in 1..=u32::MAX",
            grid.nx,
            grid.ny
        );
        let n = grid.bins();
        VelocityField {
            grid,
            sums: vec![BinSums::default(); n],
            samples: 0,
            cycles: 0,
            outside: 0,
            inverse_bin_width: 1.0 / grid.bin_width,
            inverse_bin_height: 1.0 / grid.bin_height,
        }
    }

    /// Forgets every sample (the grid stays).
    pub fn clear(&mut self) {
        self.sums.fill(BinSums::default());
        self.samples = 0;
        self.cycles = 0;
        self.outside = 0;
    }

    /// Adds one sample. Allocation-free; a particle costs two multiplications, four
    /// comparisons and three additions.
    pub fn accumulate(&mut self, particles: &[ParticleState]) {
        let mut binner = self.binner();
        for p in particles {
            binner.add(p);
        }
        binner.finish();
    }

    /// A sample's binning one particle at a time, for a pass that reads each particle once
    /// for several sums (the cycle analysis): [`Binner::add`] every particle, then
    /// [`Binner::finish`].
    #[inline]
    pub fn binner(&mut self) -> Binner<'_> {
        Binner {
            nx: self.grid.nx,
            nx_f: self.grid.nx as f64,
            ny_f: self.grid.ny as f64,
            y_origin: self.grid.y_origin,
            inverse_width: self.inverse_bin_width,
            inverse_height: self.inverse_bin_height,
            outside: 0,
            sums: &mut self.sums[..],
            samples: &mut self.samples,
            total_outside: &mut self.outside,
        }
    }

    /// Bin (ix, iy) with its mean velocity.
    pub fn bin(&self, ix: usize, iy: usize) -> FieldBin {
        let k = iy * self.grid.nx + ix;
        let BinSums { vx, vy, count } = self.sums[k];
        let (x, y) = self.grid.bin_centre(ix, iy);
        let velocity = (count > 0).then(|| (vx / count as f64, vy / count as f64));
        let occupancy = if self.samples > 0 {
            count as f64 / self.samples as f64
        } else {
            0.0
        };
        FieldBin {
            ix,
            iy,
            x,
            y,
            count,
            occupancy,
            velocity,
        }
    }

    /// Every bin, row by row from the bottom.
    pub fn bins(&self) -> impl Iterator<Item = FieldBin> + '_ {
        let nx = self.grid.nx;
        (0..self.grid.bins()).map(move |k| self.bin(k % nx, k / nx))
    }
}

/// One sample's binning in progress (see [`VelocityField::binner`]): the grid's constants
/// in locals, so the loop that calls [`Binner::add`] keeps them in registers.
pub struct Binner<'a> {
    nx: usize,
    nx_f: f64,
    ny_f: f64,
    y_origin: f64,
    inverse_width: f64,
    inverse_height: f64,
    outside: u64,
    sums: &'a mut [BinSums],
    samples: &'a mut u64,
    total_outside: &'a mut u64,
}

impl Binner<'_> {
    /// Adds one particle of the sample.
    #[inline(always)]
    pub fn add(&mut self, p: &ParticleState) {
        let fx = p.x * self.inverse_width;
        let fy = (p.y - self.y_origin) * self.inverse_height;
        // Explicit range checks instead of floor(): truncation of a value in [0, n) is
        // the floor, and anything else (including NaN) is outside. All four comparisons
        // in one test: one branch per particle instead of four.
        if (fx >= 0.0) & (fx < self.nx_f) & (fy >= 0.0) & (fy < self.ny_f) {
            // SAFETY: 0 ≤ fx < nx and 0 ≤ fy < ny, both at most u32::MAX (`new`), so the
            // truncations are in range; unlike Rust's saturating `as` casts, whose
            // checks cost more than the rest of the binning, they are one instruction.
            let (ix, iy) = unsafe { (fx.to_int_unchecked::<u32>(), fy.to_int_unchecked::<u32>()) };
            let bin = &mut self.sums[iy as usize * self.nx + ix as usize];
            bin.vx += p.vx;
            bin.vy += p.vy;
            bin.count += 1;
        } else {
            self.outside += 1;
        }
    }

    /// Ends the sample.
    #[inline]
    pub fn finish(self) {
        *self.total_outside += self.outside;
        *self.samples += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn particle(x: f64, y: f64, vx: f64, vy: f64) -> ParticleState {
        ParticleState {
            x,
            y,
            vx,
            vy,
            x_unwrapped: x,
            diameter: 1.0,
        }
    }

    #[test]
    fn bins_average_the_particles_in_them() {
        let grid = FieldGrid {
            nx: 4,
            ny: 3,
            bin_width: 1.0,
            bin_height: 1.0,
            y_origin: -0.5,
        };
        let mut field = VelocityField::new(grid);
        // Bin (1, 1) covers x ∈ [1, 2), y ∈ [0.5, 1.5).
        field.accumulate(&[
            particle(1.2, 0.6, 1.0, 2.0),
            particle(1.9, 1.4, 3.0, -4.0),
            particle(3.5, -0.4, 5.0, 5.0),
        ]);
        field.accumulate(&[
            particle(1.5, 1.0, 2.0, 5.0),
            particle(9.0, 1.0, 1.0, 1.0),
            particle(0.5, 2.6, 0.0, 0.0),
        ]);
        let b = field.bin(1, 1);
        assert_eq!(b.count, 3);
        assert_eq!(b.velocity, Some((2.0, 1.0)));
        assert_eq!(b.occupancy, 1.5);
        assert_eq!((b.x, b.y), (1.5, 1.0));
        assert_eq!(field.bin(3, 0).velocity, Some((5.0, 5.0)));
        // x = 9 is beyond nx bins and y = 2.6 above the top row (ends at 2.5).
        assert_eq!(field.outside, 2);
        assert_eq!(field.bin(0, 0).velocity, None);
        assert_eq!(field.bins().filter(|b| b.count > 0).count(), 2);
        field.clear();
        assert_eq!(field.bin(1, 1).count, 0);
        assert_eq!(field.samples, 0);
    }

    #[test]
    fn the_default_grid_has_bins_of_about_d0_and_covers_the_bed() {
        let s = crate::test_support::scene(200, "periodic", 10, 10);
        let d0 = s.d0();
        let g = FieldGrid::for_scene(&s);
        assert_eq!(g.nx, 20);
        assert!((g.bin_width - d0).abs() < 1e-15 && g.bin_height == g.bin_width);
        // The plate goes down to -A0 (1 + B) = -0.75 d0.
        assert!((g.y_origin + 0.75 * d0).abs() < 1e-15);
        // Dense packing of 200 disks (w = 0.5) over 20 d0 is about 9.8 d0 high; the grid
        // reaches twice that and a margin.
        let top = g.y_origin + g.ny as f64 * g.bin_height;
        assert!(top > 23.0 * d0 && top < 25.0 * d0, "top at {} d0", top / d0);
        // A width that is no multiple of d0 keeps whole bins across the box.
        let s = crate::test_support::scene_of_width(200, "walls", 20.4, 10, 10);
        let g = FieldGrid::for_scene(&s);
        assert_eq!(g.nx, 20);
        assert!((g.nx as f64 * g.bin_width - s.width()).abs() < 1e-15);
    }

    #[test]
    fn a_particle_below_the_grid_is_outside_not_in_row_zero() {
        let grid = FieldGrid {
            nx: 2,
            ny: 2,
            bin_width: 1.0,
            bin_height: 1.0,
            y_origin: 0.0,
        };
        let mut field = VelocityField::new(grid);
        field.accumulate(&[particle(0.5, -0.3, 1.0, 1.0), particle(-0.2, 0.5, 1.0, 1.0)]);
        assert_eq!(field.outside, 2);
        assert_eq!(field.bin(0, 0).count, 0);
    }
}
