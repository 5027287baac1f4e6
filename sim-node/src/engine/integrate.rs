//! The two integrators of MODEL.md §4, each as passes over the particle arrays:
//! a pass before the pair forces (drift or predict) and one fused pass after them
//! (boundaries + gravity + update).

use super::boundary::{boundary_acceleration, BoundaryLaw, Fx};
use super::neighbours::NeighbourList;
use super::particles::Particles;
use super::plate::PlateNow;

/// Keeps x in [0, L) and counts seam crossings for the unwrapped position.
#[inline(always)]
fn wrap(x: &mut f64, wraps: &mut i32, width: f64) {
    if *x >= width {
        *x -= width;
        *wraps += 1;
    } else if *x < 0.0 {
        *x += width;
        *wraps -= 1;
    }
}

/// Squared displacement of (x, y) from its position at the last neighbour-list build
/// (minimum image across the seam): folded into the position update so that the
/// rebuild test costs no pass of its own.
#[inline(always)]
fn moved2<const PERIODIC: bool>(x: f64, y: f64, xb: f64, yb: f64, width: f64) -> f64 {
    let mut dx = x - xb;
    if PERIODIC {
        if dx > 0.5 * width {
            dx -= width;
        } else if dx < -0.5 * width {
            dx += width;
        }
    }
    let dy = y - yb;
    dx * dx + dy * dy
}

/// Velocity Verlet. Velocity-dependent forces are evaluated at the predicted velocity
/// v(t+h) ≈ v(t) + h a(t), which keeps the dashpot second-order (evaluating it at the
/// half-step velocity would bias the restitution by O(γh)).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Verlet {
    /// Half-step velocities v(t + h/2).
    pub vhx: Vec<f64>,
    pub vhy: Vec<f64>,
}

impl Verlet {
    pub fn new(n: usize) -> Verlet {
        Verlet {
            vhx: vec![0.0; n],
            vhy: vec![0.0; n],
        }
    }

    /// Kick half a step, drift a full one, predict v(t+h) for the force evaluation, and
    /// clear the accelerations for the pair kernel. Returns the largest squared displacement
    /// since the neighbour list was built.
    pub fn drift<const PERIODIC: bool>(
        &mut self,
        p: &mut Particles,
        list: &NeighbourList,
        h: f64,
        width: f64,
    ) -> f64 {
        let half = 0.5 * h;
        let n = p.len();
        let Particles {
            x,
            y,
            vx,
            vy,
            ax,
            ay,
            wraps,
            ..
        } = p;
        let (x, y, vx, vy, ax, ay) = (
            &mut x[..n],
            &mut y[..n],
            &mut vx[..n],
            &mut vy[..n],
            &mut ax[..n],
            &mut ay[..n],
        );
        let (vhx_all, vhy_all) = (&mut self.vhx[..n], &mut self.vhy[..n]);
        let (xb, yb) = (&list.x_build[..n], &list.y_build[..n]);
        let mut worst = 0.0f64;
        for i in 0..n {
            let vhx = vx[i] + half * ax[i];
            let vhy = vy[i] + half * ay[i];
            vhx_all[i] = vhx;
            vhy_all[i] = vhy;
            x[i] += h * vhx;
            y[i] += h * vhy;
            vx[i] = vhx + half * ax[i];
            vy[i] = vhy + half * ay[i];
            ax[i] = 0.0;
            ay[i] = 0.0;
            if PERIODIC {
                wrap(&mut x[i], &mut wraps[i], width);
            }
            worst = worst.max(moved2::<PERIODIC>(x[i], y[i], xb[i], yb[i], width));
        }
        worst
    }
}

/// Signature of the fused final Verlet pass.
pub type VerletKick = fn(&mut Verlet, &mut Particles, &BoundaryLaw, &PlateNow, f64);

/// Adds boundary and gravity accelerations to the pair ones and completes v(t+h).
pub fn verlet_kick<
    const W: bool,
    const WS: bool,
    const PS: bool,
    const G: bool,
    const D: bool,
    const L: bool,
>(
    v: &mut Verlet,
    p: &mut Particles,
    law: &BoundaryLaw,
    plate: &PlateNow,
    h: f64,
) {
    let half = 0.5 * h;
    let n = p.len();
    let r0 = p.radius0;
    // Slices of one length let the compiler drop the bounds checks in the loop.
    let Particles {
        x,
        y,
        vx,
        vy,
        ax,
        ay,
        radius,
        ..
    } = p;
    let (x, y, vx, vy, ax, ay) = (
        &x[..n],
        &y[..n],
        &mut vx[..n],
        &mut vy[..n],
        &mut ax[..n],
        &mut ay[..n],
    );
    let (vhx, vhy) = (&v.vhx[..n], &v.vhy[..n]);
    let poly = !radius.is_empty();
    for i in 0..n {
        let r = if poly { radius[i] } else { r0 };
        let (bx, by) = boundary_acceleration::<Fx<W, WS, PS, G, D, L>>(
            law, plate, x[i], y[i], vx[i], vy[i], r,
        );
        let axi = ax[i] + bx;
        let ayi = ay[i] + by;
        ax[i] = axi;
        ay[i] = ayi;
        vx[i] = vhx[i] + half * axi;
        vy[i] = vhy[i] + half * ayi;
    }
}

/// Gear corrector coefficients for second-order equations with velocity-dependent forces
/// (Allen & Tildesley; 3/16, not 3/20, because the dashpot depends on velocity).
const GEAR_C: [f64; 6] = [
    3.0 / 16.0,
    251.0 / 360.0,
    1.0,
    11.0 / 18.0,
    1.0 / 6.0,
    1.0 / 60.0,
];

/// Gear 5th-order predictor-corrector in second-order form. Position and velocity live in
/// [`Particles`] (r0 = x, r1 = h v); the higher scaled derivatives r2..r5 live here.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Gear {
    pub r2x: Vec<f64>,
    pub r3x: Vec<f64>,
    pub r4x: Vec<f64>,
    pub r5x: Vec<f64>,
    pub r2y: Vec<f64>,
    pub r3y: Vec<f64>,
    pub r4y: Vec<f64>,
    pub r5y: Vec<f64>,
}

impl Gear {
    /// r2 = h²/2 a(0), r3 = r4 = r5 = 0.
    pub fn start(p: &Particles, h: f64) -> Gear {
        let n = p.len();
        let s = 0.5 * h * h;
        Gear {
            r2x: p.ax.iter().map(|a| s * a).collect(),
            r2y: p.ay.iter().map(|a| s * a).collect(),
            r3x: vec![0.0; n],
            r4x: vec![0.0; n],
            r5x: vec![0.0; n],
            r3y: vec![0.0; n],
            r4y: vec![0.0; n],
            r5y: vec![0.0; n],
        }
    }

    /// Taylor predictor (Pascal triangle) for every particle; clears the accelerations for
    /// the pair kernel and returns the largest squared displacement since the list build.
    pub fn predict<const PERIODIC: bool>(
        &mut self,
        p: &mut Particles,
        list: &NeighbourList,
        h: f64,
        width: f64,
    ) -> f64 {
        let inv_h = 1.0 / h;
        let n = p.len();
        let Particles {
            x,
            y,
            vx,
            vy,
            ax,
            ay,
            wraps,
            ..
        } = p;
        let g = self;
        let (xb, yb) = (&list.x_build[..n], &list.y_build[..n]);
        let mut worst = 0.0f64;
        for i in 0..n {
            let (r2, r3, r4, r5) = (g.r2x[i], g.r3x[i], g.r4x[i], g.r5x[i]);
            x[i] += h * vx[i] + r2 + r3 + r4 + r5;
            vx[i] += (2.0 * r2 + 3.0 * r3 + 4.0 * r4 + 5.0 * r5) * inv_h;
            g.r2x[i] = r2 + 3.0 * r3 + 6.0 * r4 + 10.0 * r5;
            g.r3x[i] = r3 + 4.0 * r4 + 10.0 * r5;
            g.r4x[i] = r4 + 5.0 * r5;
            let (r2, r3, r4, r5) = (g.r2y[i], g.r3y[i], g.r4y[i], g.r5y[i]);
            y[i] += h * vy[i] + r2 + r3 + r4 + r5;
            vy[i] += (2.0 * r2 + 3.0 * r3 + 4.0 * r4 + 5.0 * r5) * inv_h;
            g.r2y[i] = r2 + 3.0 * r3 + 6.0 * r4 + 10.0 * r5;
            g.r3y[i] = r3 + 4.0 * r4 + 10.0 * r5;
            g.r4y[i] = r4 + 5.0 * r5;
            ax[i] = 0.0;
            ay[i] = 0.0;
            if PERIODIC {
                wrap(&mut x[i], &mut wraps[i], width);
            }
            worst = worst.max(moved2::<PERIODIC>(x[i], y[i], xb[i], yb[i], width));
        }
        worst
    }
}

/// Signature of the fused Gear corrector pass.
pub type GearCorrect = fn(&mut Gear, &mut Particles, &BoundaryLaw, &PlateNow, f64);

/// Adds boundary and gravity accelerations and corrects every scaled derivative.
pub fn gear_correct<
    const W: bool,
    const WS: bool,
    const PS: bool,
    const G: bool,
    const D: bool,
    const L: bool,
>(
    g: &mut Gear,
    p: &mut Particles,
    law: &BoundaryLaw,
    plate: &PlateNow,
    h: f64,
) {
    let s = 0.5 * h * h;
    let inv_h = 1.0 / h;
    let [c0, c1, _, c3, c4, c5] = GEAR_C;
    for i in 0..p.len() {
        let r = p.radius_of(i);
        let (bx, by) = boundary_acceleration::<Fx<W, WS, PS, G, D, L>>(
            law, plate, p.x[i], p.y[i], p.vx[i], p.vy[i], r,
        );
        let ax = p.ax[i] + bx;
        let ay = p.ay[i] + by;
        p.ax[i] = ax;
        p.ay[i] = ay;
        let dx = s * ax - g.r2x[i];
        p.x[i] += c0 * dx;
        p.vx[i] += c1 * dx * inv_h;
        g.r2x[i] += dx;
        g.r3x[i] += c3 * dx;
        g.r4x[i] += c4 * dx;
        g.r5x[i] += c5 * dx;
        let dy = s * ay - g.r2y[i];
        p.y[i] += c0 * dy;
        p.vy[i] += c1 * dy * inv_h;
        g.r2y[i] += dy;
        g.r3y[i] += c3 * dy;
        g.r4y[i] += c4 * dy;
        g.r5y[i] += c5 * dy;
        if !W {
            wrap(&mut p.x[i], &mut p.wraps[i], law.width);
        }
    }
}

/// Whether every position and velocity is finite. v·0 is 0 for a finite v and NaN for an
/// infinite or NaN one, so the sum of v·0 is 0 exactly when all are finite, and cannot
/// overflow as a plain sum of large values would. A separate pass with eight independent
/// sums, which the compiler vectorises: a running sum inside the update loops would be one
/// long chain of dependent adds and cost more than the update itself.
pub fn all_finite(p: &Particles) -> bool {
    fn zeros(v: &[f64]) -> f64 {
        let mut lanes = [0.0f64; 8];
        let chunks = v.chunks_exact(8);
        let tail: f64 = chunks.remainder().iter().map(|x| x * 0.0).sum();
        for c in chunks {
            for k in 0..8 {
                lanes[k] += c[k] * 0.0;
            }
        }
        lanes.iter().sum::<f64>() + tail
    }
    zeros(&p.x) + zeros(&p.y) + zeros(&p.vx) + zeros(&p.vy) == 0.0
}
