//! Particle state as one array per field, and the paper's two initial conditions.

use msgs::scene::{Placement, Velocities};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use super::par::Raw;
use super::params::{Bed, Physics};
use super::reorder::Plan;

/// Per-particle state, structure of arrays. Arrays an effect does not need stay empty:
/// `radius` only for polydisperse scenes, `wraps` only for periodic ones.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Particles {
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    /// Velocity at the point where forces are evaluated (predicted within a step, exact
    /// at the end of it).
    pub vx: Vec<f64>,
    pub vy: Vec<f64>,
    pub ax: Vec<f64>,
    pub ay: Vec<f64>,
    /// Radius r_i = d_i/2 (empty when monodisperse: then every radius is `Particles::radius0`).
    pub radius: Vec<f64>,
    /// Times each particle crossed the periodic seam (+1 rightwards): x_unwrapped = x + wraps·L.
    pub wraps: Vec<i32>,
    /// Identity of the particle stored at each index (arrays are reordered for locality).
    pub id: Vec<u32>,
    /// Angular velocity ω, rad/s, counter-clockwise (empty unless the scene turns rotation
    /// on: docs/model.md §9).
    pub omega: Vec<f64>,
    /// Angle θ turned since the start, rad (empty unless rotating).
    pub theta: Vec<f64>,
    /// Angular acceleration α, rad/s² (empty unless rotating).
    pub alpha: Vec<f64>,
    /// Radius of every particle when monodisperse, m.
    pub radius0: f64,
}

impl Particles {
    pub fn len(&self) -> usize {
        self.x.len()
    }

    #[cfg_attr(not(feature = "internals"), allow(dead_code))]
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    #[inline(always)]
    pub fn radius_of(&self, i: usize) -> f64 {
        if self.radius.is_empty() {
            self.radius0
        } else {
            self.radius[i]
        }
    }

    /// The arrays as raw views that the step's threads share (each touching its own range).
    pub fn raw(&mut self) -> ParticlesRaw<'_> {
        let n = self.x.len();
        ParticlesRaw {
            x: Raw::new(&mut self.x),
            y: Raw::new(&mut self.y),
            vx: Raw::new(&mut self.vx),
            vy: Raw::new(&mut self.vy),
            ax: Raw::new(&mut self.ax),
            ay: Raw::new(&mut self.ay),
            radius: Raw::new(&mut self.radius),
            wraps: Raw::new(&mut self.wraps),
            radius0: self.radius0,
            n,
        }
    }

    /// Reorders every per-particle array by the plan's permutation,
    /// except the accelerations, which must be zero: the list is rebuilt right after the
    /// drift (or predictor), which clears them for the pair kernel (debug-checked).
    pub fn permute(&mut self, plan: &mut Plan<'_>) {
        debug_assert!(self.ax.iter().chain(&self.ay).all(|&a| a == 0.0));
        for v in [
            &mut self.x,
            &mut self.y,
            &mut self.vx,
            &mut self.vy,
            &mut self.radius,
            &mut self.omega,
            &mut self.theta,
            &mut self.alpha,
        ] {
            plan.apply(v);
        }
        plan.apply(&mut self.wraps);
        plan.apply(&mut self.id);
    }
}

/// [`Particles`] as raw views for the step's threads; valid while the `Particles` it was
/// made from is neither moved nor resized.
#[derive(Debug, Clone, Copy)]
pub struct ParticlesRaw<'a> {
    pub x: Raw<'a, f64>,
    pub y: Raw<'a, f64>,
    pub vx: Raw<'a, f64>,
    pub vy: Raw<'a, f64>,
    pub ax: Raw<'a, f64>,
    pub ay: Raw<'a, f64>,
    /// Empty when monodisperse.
    pub radius: Raw<'a, f64>,
    /// Empty unless periodic.
    pub wraps: Raw<'a, i32>,
    pub radius0: f64,
    pub n: usize,
}

/// Builds diameters, positions and velocities from the bed's seed: same seed, same bits.
pub fn initial_particles(
    bed: &Bed,
    physics: &Physics,
    polydisperse: bool,
    periodic: bool,
) -> Result<Particles, String> {
    let n = bed.count;
    let d0 = physics.d0;
    let w = bed.polydispersity;
    let width = physics.width;
    let mut rng = Pcg64::seed_from_u64(bed.seed);
    let diameters: Vec<f64> = (0..n)
        .map(|_| {
            if w > 0.0 {
                d0 * (1.0 - w / 2.0 + w * rng.gen::<f64>())
            } else {
                d0
            }
        })
        .collect();
    let d_max = d0 * (1.0 + w / 2.0);
    // Resting on the plate's rest line means y - 0 = (d_i + d0)/2; a row of the largest disks.
    let bottom = (d_max + d0) / 2.0;
    let (x, y) = match bed.placement {
        Placement::Regular => regular(n, width, d_max, d0, bottom, periodic),
        Placement::Random => random(
            n,
            width,
            d_max,
            // Between walls, keep clear of the walls' virtual particles.
            if periodic { 0.0 } else { d0 / 2.0 },
            bottom,
            &diameters,
            bed.height_factor,
            &mut rng,
        )?,
    };
    let (vx, vy) = match bed.velocities {
        Velocities::Zero => (vec![0.0; n], vec![0.0; n]),
        Velocities::Random => {
            let s = bed.speed_m_s;
            let mut g = || gaussian(&mut rng) * s;
            let v: Vec<(f64, f64)> = (0..n).map(|_| (g(), g())).collect();
            v.into_iter().unzip()
        }
    };
    Ok(Particles {
        x,
        y,
        vx,
        vy,
        ax: vec![0.0; n],
        ay: vec![0.0; n],
        radius: if polydisperse {
            diameters.iter().map(|d| d / 2.0).collect()
        } else {
            Vec::new()
        },
        wraps: if periodic { vec![0; n] } else { Vec::new() },
        id: (0..n as u32).collect(),
        omega: Vec::new(),
        theta: Vec::new(),
        alpha: Vec::new(),
        radius0: d0 / 2.0,
    })
}

/// Rows of equal spacing (at least d_max), filled bottom-up: no overlaps whatever the diameters.
/// In a periodic box odd rows are shifted by half a spacing (wrapped into [0, L)), so that the
/// rows fall into each other's hollows: exactly stacked columns touch only vertically and
/// stay a metastable lattice of independent columns, which suppresses the convection.
fn regular(
    n: usize,
    width: f64,
    d_max: f64,
    d0: f64,
    bottom: f64,
    periodic: bool,
) -> (Vec<f64>, Vec<f64>) {
    if !periodic {
        return regular_between_walls(n, width, d_max, d0, bottom);
    }
    let per_row = ((width / d_max).floor() as usize).max(1);
    let spacing = width / per_row as f64;
    (0..n)
        .map(|k| {
            let (row, col) = (k / per_row, k % per_row);
            let shift = if row % 2 == 1 { 0.5 } else { 0.0 };
            let x = (col as f64 + 0.5 + shift) * spacing;
            (
                if x >= width { x - width } else { x },
                bottom + row as f64 * d_max,
            )
        })
        .unzip()
}

/// Rows between walls: centres stay (d_max + d0)/2 from each wall, where the largest disk
/// just touches the wall's virtual particle, so nothing starts pressed into a wall; odd rows
/// hold one disk less, in the hollows of the row below.
fn regular_between_walls(
    n: usize,
    width: f64,
    d_max: f64,
    d0: f64,
    bottom: f64,
) -> (Vec<f64>, Vec<f64>) {
    let margin = (d_max + d0) / 2.0;
    let span = width - 2.0 * margin;
    if span < d_max {
        // Room for one column only: stack it in the middle.
        return (0..n)
            .map(|k| (width / 2.0, bottom + k as f64 * d_max))
            .unzip();
    }
    let per_row = (span / d_max).floor() as usize + 1;
    let spacing = span / (per_row - 1) as f64;
    let (mut x, mut y) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let mut row = 0;
    while x.len() < n {
        let (count, offset) = if row % 2 == 0 {
            (per_row, 0.0)
        } else {
            (per_row - 1, 0.5)
        };
        for k in 0..count.min(n - x.len()) {
            x.push(margin + (k as f64 + offset) * spacing);
            y.push(bottom + row as f64 * d_max);
        }
        row += 1;
    }
    (x, y)
}

/// Random sequential addition in a region `height_factor` times the dense-packing height.
fn random(
    n: usize,
    width: f64,
    d_max: f64,
    wall_gap: f64,
    bottom: f64,
    diameters: &[f64],
    height_factor: f64,
    rng: &mut Pcg64,
) -> Result<(Vec<f64>, Vec<f64>), String> {
    // Dense (hexagonal) packing of mean-area disks: area per disk (√3/2) d².
    let mean_d2 = diameters.iter().map(|d| d * d).sum::<f64>() / n as f64;
    let dense_height = n as f64 * 3f64.sqrt() / 2.0 * mean_d2 / width;
    let height = (height_factor * dense_height).max(d_max);
    let cols = ((width / d_max).floor() as usize).max(1);
    let rows = ((height / d_max).ceil() as usize).max(1) + 1;
    let mut cells: Vec<Vec<usize>> = vec![Vec::new(); cols * rows];
    let (mut xs, mut ys) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for (i, &d) in diameters.iter().enumerate() {
        let r = d / 2.0;
        let mut placed = false;
        for _ in 0..100_000 {
            let x = r + wall_gap + rng.gen::<f64>() * (width - d - 2.0 * wall_gap).max(0.0);
            let y = bottom + rng.gen::<f64>() * height;
            let cx = ((x / width * cols as f64) as usize).min(cols - 1);
            let cy = (((y - bottom) / d_max) as usize).min(rows - 1);
            let clear = (cy.saturating_sub(1)..=(cy + 1).min(rows - 1)).all(|ry| {
                (0..3).all(|k| {
                    let rx = (cx + cols + k - 1) % cols;
                    cells[ry * cols + rx].iter().all(|&j| {
                        let mut dx = xs[j] - x;
                        if dx > width / 2.0 {
                            dx -= width;
                        } else if dx < -width / 2.0 {
                            dx += width;
                        }
                        let dy = ys[j] - y;
                        dx * dx + dy * dy >= ((diameters[j] + d) / 2.0).powi(2)
                    })
                })
            });
            if clear {
                cells[cy * cols + cx].push(i);
                xs.push(x);
                ys.push(y);
                placed = true;
                break;
            }
        }
        if !placed {
            return Err(format!(
                "random placement found no room for particle {i} of {n} in a region {:.1} d0 high; \
                 raise initial.height_factor or use initial.placement = \"regular\"",
                height / (d_max)
            ));
        }
    }
    Ok((xs, ys))
}

/// A standard normal deviate (Box–Muller): avoids a dependency for one distribution.
fn gaussian(rng: &mut Pcg64) -> f64 {
    let u1: f64 = 1.0 - rng.gen::<f64>();
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
