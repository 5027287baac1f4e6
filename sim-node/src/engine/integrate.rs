//! The two integrators of MODEL.md §4, each as passes over the particle arrays:
//! a pass before the pair forces (drift or predict) and one fused pass after them
//! (boundaries + gravity + update).

use super::boundary::{boundary_acceleration, BoundaryLaw, Fx};
use super::neighbours::NeighbourList;
use super::par::Raw;
use super::particles::{Particles, ParticlesRaw};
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

/// [`moved2`] with the periodicity as an argument (a constant once monomorphised).
#[inline(always)]
fn moved2_if(periodic: bool, x: f64, y: f64, xb: f64, yb: f64, width: f64) -> f64 {
    if periodic {
        moved2::<true>(x, y, xb, yb, width)
    } else {
        moved2::<false>(x, y, xb, yb, width)
    }
}

/// `x` kept in [0, L) as [`wrap`] keeps it.
#[inline(always)]
fn wrapped(x: f64, width: f64) -> f64 {
    if x >= width {
        x - width
    } else if x < 0.0 {
        x + width
    } else {
        x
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

    pub fn raw(&mut self) -> VerletRaw {
        VerletRaw {
            vhx: Raw::new(&mut self.vhx),
            vhy: Raw::new(&mut self.vhy),
        }
    }
}

/// [`Verlet`]'s arrays as raw views for the step's threads.
#[derive(Debug, Clone, Copy)]
pub struct VerletRaw {
    pub vhx: Raw<f64>,
    pub vhy: Raw<f64>,
}

/// Largest of the squared displacements, with four independent running maxima (one chain
/// of dependent maxima would cost more than the update it sits in).
#[derive(Debug, Clone, Copy, Default)]
struct Worst([f64; 4]);

impl Worst {
    #[inline(always)]
    fn take(&mut self, k: usize, d: f64) {
        // Not f64::max: NaN is ignored all the same (the comparison is false), and this is
        // one maxsd instead of a NaN-aware sequence.
        let w = &mut self.0[k & 3];
        *w = if d > *w { d } else { *w };
    }

    fn get(self) -> f64 {
        let [a, b, c, d] = self.0;
        a.max(b).max(c.max(d))
    }
}

/// What the final pass reports: finiteness (v·0 summed over four lanes is 0 exactly when
/// every v is finite, see [`all_finite`]) and the largest squared displacement the next
/// step's drift or predictor will give (the same arithmetic, so the rebuild decision is the
/// one a check after that drift would make).
#[derive(Debug, Clone, Copy, Default)]
struct Report {
    zeros: [f64; 4],
    next: Worst,
}

impl Report {
    #[inline(always)]
    fn take(&mut self, k: usize, x: f64, y: f64, vx: f64, vy: f64, moved2: f64) {
        let z = &mut self.zeros[k & 3];
        *z += (x * 0.0 + y * 0.0) + (vx * 0.0 + vy * 0.0);
        self.next.take(k, moved2);
    }

    fn get(self) -> (bool, f64) {
        let [a, b, c, d] = self.zeros;
        ((a + b) + (c + d) == 0.0, self.next.get())
    }
}

/// Kick half a step, drift a full one, predict v(t+h) for the force evaluation, and clear
/// the accelerations for the pair kernel, for particles `lo..hi`. Returns the largest
/// squared displacement there since the neighbour list was built if `CHECK` (else 0).
///
/// # Safety
/// No other thread touches particles `lo..hi` meanwhile.
pub unsafe fn verlet_drift<const PERIODIC: bool, const CHECK: bool>(
    v: &VerletRaw,
    p: &ParticlesRaw,
    list: &NeighbourList,
    h: f64,
    width: f64,
    lo: usize,
    hi: usize,
) -> f64 {
    let half = 0.5 * h;
    let n = hi - lo;
    let (x, y, vx, vy, ax, ay) = unsafe {
        (
            p.x.part(lo, hi),
            p.y.part(lo, hi),
            p.vx.part(lo, hi),
            p.vy.part(lo, hi),
            p.ax.part(lo, hi),
            p.ay.part(lo, hi),
        )
    };
    let wraps = unsafe { p.wraps.part(lo, hi) };
    let (vhx_all, vhy_all) =
        unsafe { (&mut v.vhx.part(lo, hi)[..n], &mut v.vhy.part(lo, hi)[..n]) };
    let (xb, yb) = if CHECK {
        (&list.x_build[lo..hi], &list.y_build[lo..hi])
    } else {
        (&[][..], &[][..])
    };
    let mut worst = Worst::default();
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
        if CHECK {
            worst.take(i, moved2::<PERIODIC>(x[i], y[i], xb[i], yb[i], width));
        }
    }
    worst.get()
}

/// Signature of the fused final Verlet pass over particles `lo..hi`.
pub type VerletKick = unsafe fn(
    &VerletRaw,
    &ParticlesRaw,
    &BoundaryLaw,
    &PlateNow,
    f64,
    &NeighbourList,
    usize,
    usize,
) -> (bool, f64);

/// Adds boundary and gravity accelerations to the pair ones and completes v(t+h), for
/// particles `lo..hi`. Returns whether all are finite and the largest squared displacement
/// from the list build that the next drift will give.
///
/// # Safety
/// No other thread touches particles `lo..hi` meanwhile.
pub unsafe fn verlet_kick<
    const W: bool,
    const WS: bool,
    const PS: bool,
    const G: bool,
    const D: bool,
    const L: bool,
>(
    v: &VerletRaw,
    p: &ParticlesRaw,
    law: &BoundaryLaw,
    plate: &PlateNow,
    h: f64,
    list: &NeighbourList,
    lo: usize,
    hi: usize,
) -> (bool, f64) {
    let half = 0.5 * h;
    let width = law.width;
    let n = hi - lo;
    let r0 = p.radius0;
    // Slices of one length let the compiler drop the bounds checks in the loop.
    let (x, y, vx, vy, ax, ay) = unsafe {
        (
            &p.x.part(lo, hi)[..n],
            &p.y.part(lo, hi)[..n],
            &mut p.vx.part(lo, hi)[..n],
            &mut p.vy.part(lo, hi)[..n],
            &mut p.ax.part(lo, hi)[..n],
            &mut p.ay.part(lo, hi)[..n],
        )
    };
    let radius = unsafe { p.radius.part(lo, hi) };
    let (vhx, vhy) = unsafe { (&v.vhx.part(lo, hi)[..n], &v.vhy.part(lo, hi)[..n]) };
    let (xb, yb) = (&list.x_build[lo..hi][..n], &list.y_build[lo..hi][..n]);
    let poly = !radius.is_empty();
    let mut report = Report::default();
    for i in 0..n {
        let r = if poly { radius[i] } else { r0 };
        let (bx, by) = boundary_acceleration::<Fx<W, WS, PS, G, D, L>>(
            law, plate, x[i], y[i], vx[i], vy[i], r,
        );
        let axi = ax[i] + bx;
        let ayi = ay[i] + by;
        ax[i] = axi;
        ay[i] = ayi;
        let (vxi, vyi) = (vhx[i] + half * axi, vhy[i] + half * ayi);
        vx[i] = vxi;
        vy[i] = vyi;
        // Where the next drift puts the particle (its arithmetic, wrap included).
        let mut xn = x[i] + h * (vxi + half * axi);
        let yn = y[i] + h * (vyi + half * ayi);
        if !W {
            xn = wrapped(xn, width);
        }
        report.take(
            i,
            x[i],
            y[i],
            vxi,
            vyi,
            moved2_if(!W, xn, yn, xb[i], yb[i], width),
        );
    }
    report.get()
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

    pub fn raw(&mut self) -> GearRaw {
        GearRaw {
            r2x: Raw::new(&mut self.r2x),
            r3x: Raw::new(&mut self.r3x),
            r4x: Raw::new(&mut self.r4x),
            r5x: Raw::new(&mut self.r5x),
            r2y: Raw::new(&mut self.r2y),
            r3y: Raw::new(&mut self.r3y),
            r4y: Raw::new(&mut self.r4y),
            r5y: Raw::new(&mut self.r5y),
        }
    }
}

/// [`Gear`]'s arrays as raw views for the step's threads.
#[derive(Debug, Clone, Copy)]
pub struct GearRaw {
    pub r2x: Raw<f64>,
    pub r3x: Raw<f64>,
    pub r4x: Raw<f64>,
    pub r5x: Raw<f64>,
    pub r2y: Raw<f64>,
    pub r3y: Raw<f64>,
    pub r4y: Raw<f64>,
    pub r5y: Raw<f64>,
}

/// One coordinate's scaled derivatives of particles `lo..hi`, as slices of one length.
struct Derivs<'a> {
    r2: &'a mut [f64],
    r3: &'a mut [f64],
    r4: &'a mut [f64],
    r5: &'a mut [f64],
}

impl GearRaw {
    /// # Safety
    /// No other thread touches particles `lo..hi` meanwhile.
    unsafe fn parts(&self, lo: usize, hi: usize) -> (Derivs<'_>, Derivs<'_>) {
        let n = hi - lo;
        unsafe {
            (
                Derivs {
                    r2: &mut self.r2x.part(lo, hi)[..n],
                    r3: &mut self.r3x.part(lo, hi)[..n],
                    r4: &mut self.r4x.part(lo, hi)[..n],
                    r5: &mut self.r5x.part(lo, hi)[..n],
                },
                Derivs {
                    r2: &mut self.r2y.part(lo, hi)[..n],
                    r3: &mut self.r3y.part(lo, hi)[..n],
                    r4: &mut self.r4y.part(lo, hi)[..n],
                    r5: &mut self.r5y.part(lo, hi)[..n],
                },
            )
        }
    }
}

/// Taylor predictor (Pascal triangle) for particles `lo..hi`; clears the accelerations for
/// the pair kernel and returns the largest squared displacement there since the list build.
///
/// # Safety
/// No other thread touches particles `lo..hi` meanwhile.
pub unsafe fn gear_predict<const PERIODIC: bool, const CHECK: bool>(
    g: &GearRaw,
    p: &ParticlesRaw,
    list: &NeighbourList,
    h: f64,
    width: f64,
    lo: usize,
    hi: usize,
) -> f64 {
    let inv_h = 1.0 / h;
    let n = hi - lo;
    let (x, y, vx, vy, ax, ay) = unsafe {
        (
            &mut p.x.part(lo, hi)[..n],
            &mut p.y.part(lo, hi)[..n],
            &mut p.vx.part(lo, hi)[..n],
            &mut p.vy.part(lo, hi)[..n],
            &mut p.ax.part(lo, hi)[..n],
            &mut p.ay.part(lo, hi)[..n],
        )
    };
    let wraps = unsafe { p.wraps.part(lo, hi) };
    let (gx, gy) = unsafe { g.parts(lo, hi) };
    let (xb, yb) = if CHECK {
        (&list.x_build[lo..hi], &list.y_build[lo..hi])
    } else {
        (&[][..], &[][..])
    };
    let mut worst = Worst::default();
    for i in 0..n {
        let (r2, r3, r4, r5) = (gx.r2[i], gx.r3[i], gx.r4[i], gx.r5[i]);
        x[i] += h * vx[i] + r2 + r3 + r4 + r5;
        vx[i] += (2.0 * r2 + 3.0 * r3 + 4.0 * r4 + 5.0 * r5) * inv_h;
        gx.r2[i] = r2 + 3.0 * r3 + 6.0 * r4 + 10.0 * r5;
        gx.r3[i] = r3 + 4.0 * r4 + 10.0 * r5;
        gx.r4[i] = r4 + 5.0 * r5;
        let (r2, r3, r4, r5) = (gy.r2[i], gy.r3[i], gy.r4[i], gy.r5[i]);
        y[i] += h * vy[i] + r2 + r3 + r4 + r5;
        vy[i] += (2.0 * r2 + 3.0 * r3 + 4.0 * r4 + 5.0 * r5) * inv_h;
        gy.r2[i] = r2 + 3.0 * r3 + 6.0 * r4 + 10.0 * r5;
        gy.r3[i] = r3 + 4.0 * r4 + 10.0 * r5;
        gy.r4[i] = r4 + 5.0 * r5;
        ax[i] = 0.0;
        ay[i] = 0.0;
        if PERIODIC {
            wrap(&mut x[i], &mut wraps[i], width);
        }
        if CHECK {
            worst.take(i, moved2::<PERIODIC>(x[i], y[i], xb[i], yb[i], width));
        }
    }
    worst.get()
}

/// Signature of the fused Gear corrector pass over particles `lo..hi`.
pub type GearCorrect = unsafe fn(
    &GearRaw,
    &ParticlesRaw,
    &BoundaryLaw,
    &PlateNow,
    f64,
    &NeighbourList,
    usize,
    usize,
) -> (bool, f64);

/// Adds boundary and gravity accelerations and corrects every scaled derivative, for
/// particles `lo..hi`. Returns whether all are finite and the largest squared displacement
/// from the list build that the next predictor will give.
///
/// # Safety
/// No other thread touches particles `lo..hi` meanwhile.
pub unsafe fn gear_correct<
    const W: bool,
    const WS: bool,
    const PS: bool,
    const G: bool,
    const D: bool,
    const L: bool,
>(
    g: &GearRaw,
    p: &ParticlesRaw,
    law: &BoundaryLaw,
    plate: &PlateNow,
    h: f64,
    list: &NeighbourList,
    lo: usize,
    hi: usize,
) -> (bool, f64) {
    let s = 0.5 * h * h;
    let width = law.width;
    let inv_h = 1.0 / h;
    let [c0, c1, _, c3, c4, c5] = GEAR_C;
    let n = hi - lo;
    let r0 = p.radius0;
    let (x, y, vx, vy, ax, ay) = unsafe {
        (
            &mut p.x.part(lo, hi)[..n],
            &mut p.y.part(lo, hi)[..n],
            &mut p.vx.part(lo, hi)[..n],
            &mut p.vy.part(lo, hi)[..n],
            &mut p.ax.part(lo, hi)[..n],
            &mut p.ay.part(lo, hi)[..n],
        )
    };
    let radius = unsafe { p.radius.part(lo, hi) };
    let wraps = unsafe { p.wraps.part(lo, hi) };
    let poly = !radius.is_empty();
    let (gx, gy) = unsafe { g.parts(lo, hi) };
    let (xb, yb) = (&list.x_build[lo..hi][..n], &list.y_build[lo..hi][..n]);
    let mut report = Report::default();
    for i in 0..n {
        let r = if poly { radius[i] } else { r0 };
        let (bx, by) = boundary_acceleration::<Fx<W, WS, PS, G, D, L>>(
            law, plate, x[i], y[i], vx[i], vy[i], r,
        );
        let axi = ax[i] + bx;
        let ayi = ay[i] + by;
        ax[i] = axi;
        ay[i] = ayi;
        let dx = s * axi - gx.r2[i];
        x[i] += c0 * dx;
        vx[i] += c1 * dx * inv_h;
        gx.r2[i] += dx;
        gx.r3[i] += c3 * dx;
        gx.r4[i] += c4 * dx;
        gx.r5[i] += c5 * dx;
        let dy = s * ayi - gy.r2[i];
        y[i] += c0 * dy;
        vy[i] += c1 * dy * inv_h;
        gy.r2[i] += dy;
        gy.r3[i] += c3 * dy;
        gy.r4[i] += c4 * dy;
        gy.r5[i] += c5 * dy;
        if !W {
            wrap(&mut x[i], &mut wraps[i], law.width);
        }
        // Where the next predictor puts the particle (its arithmetic, wrap included).
        let mut xn = x[i] + (h * vx[i] + gx.r2[i] + gx.r3[i] + gx.r4[i] + gx.r5[i]);
        let yn = y[i] + (h * vy[i] + gy.r2[i] + gy.r3[i] + gy.r4[i] + gy.r5[i]);
        if !W {
            xn = wrapped(xn, width);
        }
        report.take(
            i,
            x[i],
            y[i],
            vx[i],
            vy[i],
            moved2_if(!W, xn, yn, xb[i], yb[i], width),
        );
    }
    report.get()
}

/// Whether every position and velocity is finite. v·0 is 0 for a finite v and NaN for an
/// infinite or NaN one, so the sum of v·0 is 0 exactly when all are finite, and cannot
/// overflow as a plain sum of large values would. A separate pass with eight independent
/// sums, which the compiler vectorises: a running sum inside the update loops would be one
/// long chain of dependent adds and cost more than the update itself.
pub fn all_finite(p: &Particles) -> bool {
    finite_parts(&p.x, &p.y, &p.vx, &p.vy)
}

/// [`all_finite`] for particles `lo..hi`.
///
/// # Safety
/// No thread writes particles `lo..hi` meanwhile.
pub unsafe fn all_finite_range(p: &ParticlesRaw, lo: usize, hi: usize) -> bool {
    unsafe {
        finite_parts(
            p.x.part(lo, hi),
            p.y.part(lo, hi),
            p.vx.part(lo, hi),
            p.vy.part(lo, hi),
        )
    }
}

fn finite_parts(x: &[f64], y: &[f64], vx: &[f64], vy: &[f64]) -> bool {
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
    zeros(x) + zeros(y) + zeros(vx) + zeros(vy) == 0.0
}
