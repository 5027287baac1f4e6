//! The two integrators of docs/model.md §4, each as passes over the particle arrays:
//! a pass before the pair forces (drift, or Gear's wrap of the prediction the last
//! corrector made) and one fused pass after them (boundaries + gravity + update, and for
//! Gear the next prediction).

use super::boundary::{boundary_acceleration, BoundaryEffects, BoundaryLaw, Fx};
use super::neighbours::NeighbourList;
use super::par::Raw;
use super::particles::{Particles, ParticlesRaw};
use super::plate::PlateNow;

/// `x` kept in [0, L) as the seam requires, as selects (no branch, so the loops that call
/// it vectorise).
#[inline(always)]
pub(crate) fn wrapped(x: f64, width: f64) -> f64 {
    let x = if x >= width { x - width } else { x };
    if x < 0.0 {
        x + width
    } else {
        x
    }
}

/// Keeps x in [0, L) and counts seam crossings for the unwrapped position (+1 rightwards).
#[inline(always)]
fn wrap(x: &mut f64, wraps: &mut i32, width: f64) {
    let (over, under) = (*x >= width, *x < 0.0);
    *x = wrapped(*x, width);
    *wraps += over as i32 - under as i32;
}

/// Squared displacement of (x, y) from its position at the last neighbour-list build
/// (minimum image across the seam): folded into the final pass so that the rebuild test
/// costs no pass of its own.
#[inline(always)]
fn moved2<const PERIODIC: bool>(x: f64, y: f64, xb: f64, yb: f64, width: f64) -> f64 {
    let dx = x_moved::<PERIODIC>(x, xb, width);
    let dy = y - yb;
    dx * dx + dy * dy
}

/// The x part of [`moved2`]'s displacement (minimum image as two selects, so loops that
/// call it vectorise).
#[inline(always)]
fn x_moved<const PERIODIC: bool>(x: f64, xb: f64, width: f64) -> f64 {
    let mut dx = x - xb;
    if PERIODIC {
        let half = 0.5 * width;
        dx = if dx > half { dx - width } else { dx };
        dx = if dx < -half { dx + width } else { dx };
    }
    dx
}

/// What a final pass reports about the particles it updated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PassReport {
    /// Every position and velocity is finite.
    pub finite: bool,
    /// Some particle's next drift (or predictor) takes it more than half the skin from
    /// where the neighbour list was built: the next step must rebuild first. Computed with
    /// the arithmetic of that drift, so the decision is the one a check after it would make.
    pub far: bool,
    /// An upper bound, m, on every one of these particles' distance from its list-build
    /// position after the next drift (see [`moved_after`]); meaningless if not `finite`.
    pub moved: f64,
}

impl PassReport {
    pub const CLEAN: PassReport = PassReport {
        finite: true,
        far: false,
        moved: 0.0,
    };

    /// Both reports' particles together.
    #[inline]
    pub fn and(self, other: PassReport) -> PassReport {
        PassReport {
            finite: self.finite && other.finite,
            far: self.far || other.far,
            moved: self.moved.max(other.moved),
        }
    }
}

/// Relative slack, and absolute slack in units of the width, of the bound on the distance
/// moved: each covers every rounding of the arithmetic it is applied to many times over (a
/// few ulps; across the periodic seam a difference is about L before the minimum image, and
/// its rounding that large).
const SLACK: f64 = 1e-12;

/// The bound on a particle's distance from its list-build position after the next drift,
/// from the bound `moved` at this step's force evaluation and the largest squared step
/// `step2` of the next drift (the triangle inequality, rounded up; with `moved` = 0 and the
/// largest squared distance from the build positions, the bound from the exact test's
/// distances): the final passes stream
/// the build positions only when it reaches the trigger ([`within_trigger`]), which makes
/// the same decisions as testing every particle every step. NaN if `step2` is.
#[inline(always)]
fn moved_after(moved: f64, step2: f64, width: f64) -> f64 {
    (moved + step2.sqrt() * (1.0 + SLACK)) * (1.0 + SLACK) + SLACK * width
}

/// Whether no particle whose distance moved is at most `bound` can be beyond the trigger
/// (squared distance) by the exact test's arithmetic. False for a NaN: a next position is
/// finite only if every term of its sum is, so this one comparison per block stands for the
/// finiteness test of the final passes too (the exact report is worked out only when it
/// fails).
#[inline(always)]
fn within_trigger(bound: f64, trigger: f64, width: f64) -> bool {
    bound < trigger.sqrt() * (1.0 - SLACK) - SLACK * width
}

/// The largest of non-negative f64s (NaN counting as larger than any) by their bits, which
/// order as the values do: an integer maximum, which the compiler vectorises (a
/// floating-point one it may not reorder).
#[inline(always)]
fn max_bits(most: u64, v: f64) -> u64 {
    most.max(v.to_bits())
}

/// Constants of a final pass.
#[derive(Debug, Clone, Copy)]
pub struct StepConsts {
    /// h, s.
    pub h: f64,
    /// g, m/s² (0 without gravity).
    pub gravity: f64,
    /// L, m.
    pub width: f64,
    /// Squared displacement from the list build that forces a rebuild.
    pub trigger: f64,
    /// A bound on every particle's distance from its list-build position at this step's
    /// force evaluation (`NeighbourList::moved`).
    pub moved: f64,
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

    /// Raw views with every half-step velocity in [`Verlet`]'s own arrays.
    pub fn raw(&mut self) -> VerletRaw<'_> {
        VerletRaw {
            vhx: Raw::new(&mut self.vhx),
            vhy: Raw::new(&mut self.vhy),
            ring_x: Raw::new(&mut []),
            ring_y: Raw::new(&mut []),
            from: usize::MAX,
            base: 0,
            shift: 0,
        }
    }
}

/// [`Verlet`]'s arrays as raw views for the step's threads.
///
/// A half-step velocity lives only from a particle's drift to its kick, a few blocks later
/// in the same sweep. Kept in arrays as long as the state, it would cost a write and a
/// read for ownership of 16 bytes per particle-step from memory once the state outgrows
/// the caches (about a fifth of the bytes a step moves at N = 10⁶, by count of arrays); so a sweep without a rebuild keeps
/// particles `from..` in a small ring per thread (slot i mod its length, a power of two
/// larger than the distance from the drift ahead to the kick, see
/// [`HalfStepRing::slots_for`]; 4096 slots, 64 KiB, with blocks of 1024), which stays in
/// L2. A strip's head, kicked only at
/// the end of the sweep, and every particle of a step with a rebuild (which reorders the
/// half-step velocities with the particles) use the full arrays. The arithmetic is the
/// same either way.
#[derive(Debug, Clone, Copy)]
pub struct VerletRaw<'a> {
    pub vhx: Raw<'a, f64>,
    pub vhy: Raw<'a, f64>,
    /// The ring (empty: none); `ring_x.len()` is a power of two.
    pub ring_x: Raw<'a, f64>,
    pub ring_y: Raw<'a, f64>,
    /// First particle whose half-step velocity is in the ring (`usize::MAX`: none).
    pub from: usize,
    /// The particle of slot 0 (≤ `from`): the first of the strip, so that the sweep's
    /// blocks (and so its kicks) never straddle the ring's end.
    pub base: usize,
    /// What the passes see: particle i's half-step velocity at `vhx[i − shift]` (a view
    /// from [`VerletRaw::piece`]; 0 for the full arrays).
    pub shift: usize,
}

impl<'a> VerletRaw<'a> {
    /// This view with particles `from..` in `ring`, particle i in slot (i − base) mod its
    /// length (left as it is if `ring` is empty).
    pub fn with_ring(self, ring: RingRaw<'a>, from: usize, base: usize) -> VerletRaw<'a> {
        if ring.x.is_empty() {
            return self;
        }
        debug_assert!(base <= from);
        VerletRaw {
            ring_x: ring.x,
            ring_y: ring.y,
            from,
            base,
            ..self
        }
    }

    /// Slots of the ring; without one, a bound no index reaches (nothing to overrun).
    #[inline]
    pub fn ring_slots(&self) -> usize {
        if self.ring_x.is_empty() {
            usize::MAX / 2
        } else {
            self.ring_x.len()
        }
    }

    /// The piece `a..b` of `a..hi` whose half-step velocities are contiguous (all of it
    /// unless it crosses `from` or the ring's end), and the view of them the passes take
    /// (`vhx[i − shift]`, no ring). The sweep splits its ranges so, and the passes stay
    /// the plain loops over one range they were (a split inside them cost the drift ~80
    /// instructions per call in bounds checks and spills).
    #[inline]
    pub fn piece(&self, a: usize, hi: usize) -> (usize, VerletRaw<'a>) {
        let plain = |vhx, vhy, b, shift| {
            let view = VerletRaw {
                vhx,
                vhy,
                from: usize::MAX,
                shift,
                ..*self
            };
            (b, view)
        };
        if a < self.from {
            plain(self.vhx, self.vhy, hi.min(self.from), self.shift)
        } else {
            let m = self.ring_x.len();
            let slot = (a - self.base) & (m - 1);
            plain(self.ring_x, self.ring_y, hi.min(a + (m - slot)), a - slot)
        }
    }

    /// The half-step velocities of particles `lo..hi` of a view from [`VerletRaw::piece`].
    ///
    /// # Safety
    /// No other thread touches particles `lo..hi` (nor their ring slots) meanwhile.
    #[inline(always)]
    #[allow(clippy::mut_from_ref)]
    unsafe fn half_steps(&self, lo: usize, hi: usize) -> (&mut [f64], &mut [f64]) {
        let (a, b) = (lo - self.shift, hi - self.shift);
        // SAFETY: the view's arrays hold particles lo..hi at a..b, which no other thread
        // touches (the caller's promise).
        let vhx = unsafe { self.vhx.part(a, b) };
        // SAFETY: likewise.
        let vhy = unsafe { self.vhy.part(a, b) };
        (vhx, vhy)
    }
}

/// One thread's ring of half-step velocities (see [`VerletRaw`]): scratch, sized by each
/// step for the current strips and lead (a no-op unless a list build or a roll-back changed
/// them).
#[derive(Debug, Clone, Default)]
pub struct HalfStepRing {
    /// x's slots, then y's, each between a cache line of padding: one thread's ring shares
    /// no line with another's (or anything else) and its two halves do not sit a multiple
    /// of 4 KiB apart (where a store to one would seem to alias a load from the other).
    buf: Vec<f64>,
    slots: usize,
}

/// Padding of [`HalfStepRing`]'s halves: a cache line of f64.
const RING_PAD: usize = 8;

impl HalfStepRing {
    /// Slots a sweep needs whose pair forces reach `lead` particles ahead, or 0 (no ring)
    /// where that is no smaller than `len`, the particles of the thread's strip. Before the
    /// kick of a block s..e of at most `block` particles, the drift has run to at most
    /// e + lead + 1 + block (it drifts a block at a time, just far enough for the block's
    /// pairs), so particle s's slot must not come round again before s + lead + 1 + 2 block.
    pub fn slots_for(lead: usize, block: usize, len: usize) -> usize {
        let m = (lead + 2 * block + 2).next_power_of_two();
        if m >= len {
            0
        } else {
            m
        }
    }

    /// Resizes to `slots` (0: no ring); allocates only when it grows.
    pub fn resize(&mut self, slots: usize) {
        if slots != self.slots {
            self.slots = slots;
            let len = if slots == 0 {
                0
            } else {
                2 * slots + 3 * RING_PAD
            };
            self.buf.resize(len, 0.0);
        }
    }

    pub fn len(&self) -> usize {
        self.slots
    }

    pub fn is_empty(&self) -> bool {
        self.slots == 0
    }

    /// Raw views for the thread that owns the ring during a sweep.
    pub fn raw(&mut self) -> RingRaw<'_> {
        let m = self.slots;
        if m == 0 {
            return RingRaw {
                x: Raw::new(&mut []),
                y: Raw::new(&mut []),
            };
        }
        let (x, rest) = self.buf[RING_PAD..].split_at_mut(m);
        let y = &mut rest[RING_PAD..RING_PAD + m];
        RingRaw {
            x: Raw::new(x),
            y: Raw::new(y),
        }
    }
}

/// [`HalfStepRing`] as raw views.
#[derive(Debug, Clone, Copy)]
pub struct RingRaw<'a> {
    x: Raw<'a, f64>,
    y: Raw<'a, f64>,
}

/// Kick half a step, drift a full one, predict v(t+h) for the force evaluation, and clear
/// the accelerations for the pair kernel, for particles `lo..hi`.
///
/// # Safety
/// No other thread touches particles `lo..hi` meanwhile.
#[inline(always)]
#[expect(
    clippy::multiple_unsafe_ops_per_block,
    reason = "every slice taken here is of particles lo..hi, under the function's one promise"
)]
unsafe fn verlet_drift_body<const PERIODIC: bool>(
    v: &VerletRaw,
    p: &ParticlesRaw,
    h: f64,
    width: f64,
    lo: usize,
    hi: usize,
) {
    // SAFETY: the caller's promise: particles lo..hi are this thread's alone.
    unsafe {
        let (x, y) = (p.x.part(lo, hi), p.y.part(lo, hi));
        let (vx, vy) = (p.vx.part(lo, hi), p.vy.part(lo, hi));
        let (ax, ay) = (p.ax.part(lo, hi), p.ay.part(lo, hi));
        let (vhx, vhy) = v.half_steps(lo, hi);
        if PERIODIC {
            let wraps = p.wraps.part(lo, hi);
            verlet_drift_slices::<true>(x, y, vx, vy, ax, ay, vhx, vhy, wraps, h, width);
        } else {
            verlet_drift_slices::<false>(x, y, vx, vy, ax, ay, vhx, vhy, &mut [], h, width);
        }
    }
}

/// [`verlet_drift`] on slices: as arguments they are known not to alias, which lets the
/// loop vectorise (through raw pointers it would need a run-time check per pair of arrays).
#[inline(always)]
fn verlet_drift_slices<const PERIODIC: bool>(
    x: &mut [f64],
    y: &mut [f64],
    vx: &mut [f64],
    vy: &mut [f64],
    ax: &mut [f64],
    ay: &mut [f64],
    vhx_all: &mut [f64],
    vhy_all: &mut [f64],
    wraps: &mut [i32],
    h: f64,
    width: f64,
) {
    let half = 0.5 * h;
    let n = x.len();
    let (y, vx, vy, ax, ay) = (
        &mut y[..n],
        &mut vx[..n],
        &mut vy[..n],
        &mut ax[..n],
        &mut ay[..n],
    );
    let (vhx_all, vhy_all) = (&mut vhx_all[..n], &mut vhy_all[..n]);
    let wraps = if PERIODIC { &mut wraps[..n] } else { wraps };
    for i in 0..n {
        let vhx = vx[i] + half * ax[i];
        let vhy = vy[i] + half * ay[i];
        vhx_all[i] = vhx;
        vhy_all[i] = vhy;
        let mut xi = x[i] + h * vhx;
        y[i] += h * vhy;
        vx[i] = vhx + half * ax[i];
        vy[i] = vhy + half * ay[i];
        ax[i] = 0.0;
        ay[i] = 0.0;
        if PERIODIC {
            wrap(&mut xi, &mut wraps[i], width);
        }
        x[i] = xi;
    }
}

/// Adds the boundary accelerations (plate, walls, lid; not gravity) of the particles in
/// `near`, the candidates of [`BoundaryCandidates`] in the range being finished, at the
/// positions and velocities of the force evaluation.
///
/// # Safety
/// No other thread touches the particles in `near` meanwhile.
#[inline(always)]
unsafe fn boundary_pass<E: BoundaryEffects>(
    p: &ParticlesRaw,
    law: &BoundaryLaw,
    plate: &PlateNow,
    near: &[u32],
) {
    let poly = !p.radius.is_empty();
    for &i in near {
        let i = i as usize;
        #[expect(
            clippy::multiple_unsafe_ops_per_block,
            reason = "one particle's loads and stores, under the one promise above"
        )]
        // SAFETY: candidates are particle indices (< n) in the caller's range.
        unsafe {
            let r = if poly { p.radius.get(i) } else { p.radius0 };
            let (bx, by) = boundary_acceleration::<E>(
                law,
                plate,
                p.x.get(i),
                p.y.get(i),
                p.vx.get(i),
                p.vy.get(i),
                r,
            );
            p.ax.set(i, p.ax.get(i) + bx);
            p.ay.set(i, p.ay.get(i) + by);
        }
    }
}

/// Signature of the fused final Verlet pass over particles `lo..hi`.
///
/// # Safety
/// No other thread touches particles `lo..hi` (nor the candidates among them) meanwhile.
pub type VerletKick = unsafe fn(
    &VerletRaw,
    &ParticlesRaw,
    &BoundaryLaw,
    &PlateNow,
    &StepConsts,
    &NeighbourList,
    &[u32],
    usize,
    usize,
) -> PassReport;

/// Adds boundary and gravity accelerations to the pair ones and completes v(t+h), for
/// particles `lo..hi`; `near` are the boundary candidates among them. Reports whether all
/// are finite and whether the next drift takes one too far from the list build.
///
/// # Safety
/// No other thread touches particles `lo..hi` meanwhile.
#[inline(always)]
unsafe fn verlet_kick_body<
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
    k: &StepConsts,
    list: &NeighbourList,
    near: &[u32],
    lo: usize,
    hi: usize,
) -> PassReport {
    #[expect(
        clippy::multiple_unsafe_ops_per_block,
        reason = "every slice taken here is of particles lo..hi, under the function's one promise"
    )]
    // SAFETY: the caller's promise: particles lo..hi (and the candidates among them) are
    // this thread's alone.
    unsafe {
        boundary_pass::<Fx<W, WS, PS, G, D, L>>(p, law, plate, near);
        let k = StepConsts {
            gravity: if G { k.gravity } else { 0.0 },
            ..*k
        };
        let (x, y) = (p.x.part(lo, hi), p.y.part(lo, hi));
        let (vx, vy) = (p.vx.part(lo, hi), p.vy.part(lo, hi));
        let (ax, ay) = (p.ax.part(lo, hi), p.ay.part(lo, hi));
        let (vhx, vhy) = v.half_steps(lo, hi);
        let build = BuildPositions::of(list, lo, hi);
        if W {
            verlet_kick_slices::<false>(x, y, vx, vy, ax, ay, vhx, vhy, build, &k)
        } else {
            verlet_kick_slices::<true>(x, y, vx, vy, ax, ay, vhx, vhy, build, &k)
        }
    }
}

/// The branch-free part of [`verlet_kick`] (gravity, v(t+h), the reports) on slices, which
/// the compiler vectorises.
#[inline(always)]
fn verlet_kick_slices<const PERIODIC: bool>(
    x: &[f64],
    y: &[f64],
    vx: &mut [f64],
    vy: &mut [f64],
    ax: &[f64],
    ay: &mut [f64],
    vhx: &[f64],
    vhy: &[f64],
    build: BuildPositions<'_>,
    k: &StepConsts,
) -> PassReport {
    let (g, trigger) = (k.gravity, k.trigger);
    let half = 0.5 * k.h;
    let n = x.len();
    let (y, vx, vy, ax, ay) = (&y[..n], &mut vx[..n], &mut vy[..n], &ax[..n], &mut ay[..n]);
    let (vhx, vhy) = (&vhx[..n], &vhy[..n]);
    // The largest squared step of the next drift (its arithmetic: a step "moved" from the
    // current position); NaN if a next position is not finite.
    let mut step2 = 0;
    for i in 0..n {
        let axi = ax[i];
        let ayi = ay[i] - g;
        ay[i] = ayi;
        let (vxi, vyi) = (vhx[i] + half * axi, vhy[i] + half * ayi);
        vx[i] = vxi;
        vy[i] = vyi;
        let s2 = verlet_moved2::<PERIODIC>(x[i], y[i], vxi, vyi, axi, ayi, x[i], y[i], k);
        step2 = max_bits(step2, s2);
    }
    let moved = moved_after(k.moved, f64::from_bits(step2), k.width);
    if within_trigger(moved, trigger, k.width) {
        // Every next position finite, so every term it sums (x, v, a) too.
        return PassReport {
            moved,
            ..PassReport::CLEAN
        };
    }
    // A particle may be far, or something is not finite: the exact test from the build
    // positions (a step in tens), in loops without an early exit, which the compiler
    // vectorises (`any` stays scalar).
    let (xb, yb) = (&build.x[..n], &build.y[..n]);
    let (mut far, mut most) = (false, 0);
    for i in 0..n {
        let d2 = verlet_moved2::<PERIODIC>(x[i], y[i], vx[i], vy[i], ax[i], ay[i], xb[i], yb[i], k);
        far |= d2 > trigger;
        most = max_bits(most, d2);
    }
    PassReport {
        finite: finite_parts(x, y, vx, vy),
        far,
        moved: moved_after(0.0, f64::from_bits(most), k.width),
    }
}

/// Squared distance from the list build of where the next drift puts a particle (its
/// arithmetic, wrap included).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn verlet_moved2<const PERIODIC: bool>(
    x: f64,
    y: f64,
    vx: f64,
    vy: f64,
    ax: f64,
    ay: f64,
    xb: f64,
    yb: f64,
    k: &StepConsts,
) -> f64 {
    let half = 0.5 * k.h;
    let mut xn = x + k.h * (vx + half * ax);
    let yn = y + k.h * (vy + half * ay);
    if PERIODIC {
        xn = wrapped(xn, k.width);
    }
    moved2::<PERIODIC>(xn, yn, xb, yb, k.width)
}

/// The build positions of particles `lo..hi`, which the final passes read for the rebuild
/// test.
#[derive(Clone, Copy)]
struct BuildPositions<'a> {
    x: &'a [f64],
    y: &'a [f64],
}

impl<'a> BuildPositions<'a> {
    #[inline(always)]
    fn of(list: &'a NeighbourList, lo: usize, hi: usize) -> Self {
        BuildPositions {
            x: &list.x_build()[lo..hi],
            y: &list.y_build()[lo..hi],
        }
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
///
/// The corrector of each step also predicts the next step while the corrected derivatives
/// are in registers (and the block in cache): the predicted r2..r4 replace the corrected ones
/// in place, the predicted positions and velocities go to `xp, yp, vxp, vyp`, and the next
/// step begins by swapping those with the particles' arrays. So between steps the
/// particles hold the corrected state (what is published), r2..r5 the predicted derivatives,
/// and a step passes over the Gear arrays once instead of three times (predictor, corrector,
/// the rebuild test's look-ahead); the arithmetic, and so every bit, is the predictor's.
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
    /// The next step's predicted x (not yet wrapped into [0, L)), y, vx, vy.
    pub xp: Vec<f64>,
    pub yp: Vec<f64>,
    pub vxp: Vec<f64>,
    pub vyp: Vec<f64>,
}

impl Gear {
    /// r2 = h²/2 a(0), r3 = r4 = r5 = 0, and the first step's prediction from them. (The
    /// caller then clears the accelerations, as every corrector leaves them.)
    pub fn start(p: &Particles, h: f64) -> Gear {
        let n = p.len();
        let s = 0.5 * h * h;
        let mut g = Gear {
            r2x: p.ax.iter().map(|a| s * a).collect(),
            r2y: p.ay.iter().map(|a| s * a).collect(),
            r3x: vec![0.0; n],
            r4x: vec![0.0; n],
            r5x: vec![0.0; n],
            r3y: vec![0.0; n],
            r4y: vec![0.0; n],
            r5y: vec![0.0; n],
            xp: vec![0.0; n],
            yp: vec![0.0; n],
            vxp: vec![0.0; n],
            vyp: vec![0.0; n],
        };
        let dx = Derivs {
            r2: &mut g.r2x,
            r3: &mut g.r3x,
            r4: &mut g.r4x,
            r5: &mut g.r5x,
        };
        predict_coordinate(&p.x, &p.vx, dx, &mut g.xp, &mut g.vxp, h);
        let dy = Derivs {
            r2: &mut g.r2y,
            r3: &mut g.r3y,
            r4: &mut g.r4y,
            r5: &mut g.r5y,
        };
        predict_coordinate(&p.y, &p.vy, dy, &mut g.yp, &mut g.vyp, h);
        g
    }

    /// Makes the prediction the particles' state: the first thing a Gear step does.
    pub fn take_prediction(&mut self, p: &mut Particles) {
        std::mem::swap(&mut self.xp, &mut p.x);
        std::mem::swap(&mut self.yp, &mut p.y);
        std::mem::swap(&mut self.vxp, &mut p.vx);
        std::mem::swap(&mut self.vyp, &mut p.vy);
    }

    pub fn raw(&mut self) -> GearRaw<'_> {
        GearRaw {
            r2x: Raw::new(&mut self.r2x),
            r3x: Raw::new(&mut self.r3x),
            r4x: Raw::new(&mut self.r4x),
            r5x: Raw::new(&mut self.r5x),
            r2y: Raw::new(&mut self.r2y),
            r3y: Raw::new(&mut self.r3y),
            r4y: Raw::new(&mut self.r4y),
            r5y: Raw::new(&mut self.r5y),
            xp: Raw::new(&mut self.xp),
            yp: Raw::new(&mut self.yp),
            vxp: Raw::new(&mut self.vxp),
            vyp: Raw::new(&mut self.vyp),
        }
    }
}

/// [`Gear`]'s arrays as raw views for the step's threads.
#[derive(Debug, Clone, Copy)]
pub struct GearRaw<'a> {
    pub r2x: Raw<'a, f64>,
    pub r3x: Raw<'a, f64>,
    pub r4x: Raw<'a, f64>,
    pub r5x: Raw<'a, f64>,
    pub r2y: Raw<'a, f64>,
    pub r3y: Raw<'a, f64>,
    pub r4y: Raw<'a, f64>,
    pub r5y: Raw<'a, f64>,
    pub xp: Raw<'a, f64>,
    pub yp: Raw<'a, f64>,
    pub vxp: Raw<'a, f64>,
    pub vyp: Raw<'a, f64>,
}

/// One coordinate's scaled derivatives of particles `lo..hi`, as slices of one length.
struct Derivs<'a> {
    r2: &'a mut [f64],
    r3: &'a mut [f64],
    r4: &'a mut [f64],
    r5: &'a mut [f64],
}

impl GearRaw<'_> {
    /// # Safety
    /// No other thread touches particles `lo..hi` meanwhile.
    #[expect(
        clippy::multiple_unsafe_ops_per_block,
        reason = "every slice taken here is of particles lo..hi, under the function's one promise"
    )]
    unsafe fn parts(&self, lo: usize, hi: usize) -> (Derivs<'_>, Derivs<'_>) {
        let n = hi - lo;
        // SAFETY: the caller's promise.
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

/// The predictor's pass for particles `lo..hi`: the prediction itself was made by the last
/// corrector (see [`Gear`]), which also cleared the accelerations for the pair kernel; this
/// wraps the predicted x into [0, L) (periodic sides).
///
/// # Safety
/// No other thread touches particles `lo..hi` meanwhile.
#[inline(always)]
unsafe fn gear_predict_body<const PERIODIC: bool>(
    _g: &GearRaw,
    p: &ParticlesRaw,
    _h: f64,
    width: f64,
    lo: usize,
    hi: usize,
) {
    if PERIODIC {
        // SAFETY: the caller's promise: particles lo..hi are this thread's alone.
        let x = unsafe { p.x.part(lo, hi) };
        // SAFETY: likewise.
        let wraps = unsafe { p.wraps.part(lo, hi) };
        for (x, w) in x.iter_mut().zip(wraps.iter_mut()) {
            wrap(x, w, width);
        }
    }
}

/// Taylor predictor (Pascal triangle) of one coordinate, from the corrected `x, v` and
/// derivatives: the predicted derivatives replace the corrected ones, the predicted
/// position and velocity go to `xp, vp`. On slices that cannot alias (so it vectorises).
#[inline(always)]
fn predict_coordinate(x: &[f64], v: &[f64], d: Derivs<'_>, xp: &mut [f64], vp: &mut [f64], h: f64) {
    let inv_h = 1.0 / h;
    let coefficients = Coefficients::opaque();
    let n = x.len();
    let (v, xp, vp, r2s, r3s, r4s, r5s) = (
        &v[..n],
        &mut xp[..n],
        &mut vp[..n],
        &mut d.r2[..n],
        &mut d.r3[..n],
        &mut d.r4[..n],
        &d.r5[..n],
    );
    for i in 0..n {
        let r = [x[i], v[i], r2s[i], r3s[i], r4s[i], r5s[i]];
        [xp[i], vp[i], r2s[i], r3s[i], r4s[i], _] = taylor(r, h, inv_h, &coefficients);
    }
}

/// The coefficients of Gear's corrector (`c`, [`GEAR_C`]) and of the Pascal triangle
/// (`p3..p10`, the factors 3, 4, 5, 6, 10 of [`taylor`]) as values the optimiser cannot see
/// through ([`std::hint::black_box`], once per pass). Why: the corrector's loops need about
/// fifteen constants and AVX2 has sixteen vector registers, so the compiler must reload
/// some every iteration; a literal constant it rematerialises with a separate broadcast
/// from the constant pool (AVX2 has no broadcast operand), a runtime value it spills once
/// and reloads as a memory operand of the multiplication itself. Same values, same
/// operations in the same order, so the same bits: only ten broadcasts per loop fewer
/// (4.3 instructions per particle-step at N = 10⁴, callgrind).
#[derive(Debug, Clone, Copy)]
struct Coefficients {
    c: [f64; 6],
    p3: f64,
    p4: f64,
    p5: f64,
    p6: f64,
    p10: f64,
}

impl Coefficients {
    #[inline(always)]
    fn opaque() -> Coefficients {
        let k = std::hint::black_box(Coefficients {
            c: GEAR_C,
            p3: 3.0,
            p4: 4.0,
            p5: 5.0,
            p6: 6.0,
            p10: 10.0,
        });
        // `+ 0.0` (exact, and not removable: it would turn a -0 into +0) makes each a
        // computed value rather than a load the compiler could repeat as a broadcast.
        Coefficients {
            c: k.c.map(|c| c + 0.0),
            p3: k.p3 + 0.0,
            p4: k.p4 + 0.0,
            p5: k.p5 + 0.0,
            p6: k.p6 + 0.0,
            p10: k.p10 + 0.0,
        }
    }
}

/// The Taylor predictor (Pascal triangle) of one particle's coordinate: position,
/// velocity and scaled derivatives r2..r5 one step ahead.
#[inline(always)]
fn taylor([x, v, r2, r3, r4, r5]: [f64; 6], h: f64, inv_h: f64, k: &Coefficients) -> [f64; 6] {
    let (p3, p4, p5, p6, p10) = (k.p3, k.p4, k.p5, k.p6, k.p10);
    [
        x + (h * v + r2 + r3 + r4 + r5),
        v + (2.0 * r2 + p3 * r3 + p4 * r4 + p5 * r5) * inv_h,
        r2 + p3 * r3 + p6 * r4 + p10 * r5,
        r3 + p4 * r4 + p10 * r5,
        r4 + p5 * r5,
        r5,
    ]
}

/// Signature of the fused Gear corrector pass over particles `lo..hi`.
///
/// # Safety
/// As [`VerletKick`].
pub type GearCorrect = unsafe fn(
    &GearRaw,
    &ParticlesRaw,
    &BoundaryLaw,
    &PlateNow,
    &StepConsts,
    &NeighbourList,
    &[u32],
    usize,
    usize,
) -> PassReport;

/// Adds boundary and gravity accelerations, corrects every scaled derivative and predicts
/// the next step (see [`Gear`]), for particles `lo..hi`; `near` are the boundary candidates
/// among them. Reports whether all are finite and whether the prediction takes one too far
/// from the list build.
///
/// # Safety
/// No other thread touches particles `lo..hi` meanwhile.
#[inline(always)]
unsafe fn gear_correct_body<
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
    k: &StepConsts,
    list: &NeighbourList,
    near: &[u32],
    lo: usize,
    hi: usize,
) -> PassReport {
    #[expect(
        clippy::multiple_unsafe_ops_per_block,
        reason = "every slice taken here is of particles lo..hi, under the function's one promise"
    )]
    // SAFETY: the caller's promise: particles lo..hi (and the candidates among them) are
    // this thread's alone.
    unsafe {
        boundary_pass::<Fx<W, WS, PS, G, D, L>>(p, law, plate, near);
        let (gx, gy) = g.parts(lo, hi);
        let (x, y) = (p.x.part(lo, hi), p.y.part(lo, hi));
        let (vx, vy) = (p.vx.part(lo, hi), p.vy.part(lo, hi));
        let (ax, ay) = (p.ax.part(lo, hi), p.ay.part(lo, hi));
        let build = BuildPositions::of(list, lo, hi);
        let (width, trigger) = (k.width, k.trigger);
        // Corrector and the next step's prediction in one loop per coordinate, the
        // derivatives in registers (see `Gear`); y alone carries gravity.
        // The rebuild test rides along: the x loop leaves each particle's x part of the
        // squared displacement in its x acceleration, which the x loop has used and the
        // next pair kernel needs cleared, the y loop completes it and clears it (a scratch
        // array as long as the state would cost a stream through memory).
        let (xp, yp) = (g.xp.part(lo, hi), g.yp.part(lo, hi));
        let (vxp, vyp) = (g.vxp.part(lo, hi), g.vyp.part(lo, hi));
        let g_y = if G { k.gravity } else { 0.0 };
        if W {
            correct_predict::<false, false>(x, vx, ax, 0.0, gx, xp, vxp, &mut [], &mut [], k);
        } else {
            let wraps = p.wraps.part(lo, hi);
            correct_predict::<true, false>(x, vx, ax, 0.0, gx, xp, vxp, wraps, &mut [], k);
        }
        let step2 = correct_predict::<false, true>(y, vy, ay, g_y, gy, yp, vyp, &mut [], ax, k);
        let (xp, yp) = (&xp[..], &yp[..]);
        let moved = moved_after(k.moved, f64::from_bits(step2), width);
        if within_trigger(moved, trigger, width) {
            // Every prediction finite, so every term it sums (x, h v, r2..r5) too.
            return PassReport {
                moved,
                ..PassReport::CLEAN
            };
        }
        // A particle may be far, or something is not finite: the exact test from the
        // build positions (a step in tens).
        let (xb, yb) = (build.x, build.y);
        let (far, most) = if W {
            any_far::<false>(xp, yp, xb, yb, width, trigger)
        } else {
            any_far::<true>(xp, yp, xb, yb, width, trigger)
        };
        PassReport {
            finite: finite_parts(x, y, vx, vy),
            far,
            moved: moved_after(0.0, f64::from_bits(most), width),
        }
    }
}

/// The corrector of one coordinate, the corrected position wrapped into [0, L) if
/// `PERIODIC` (x only), then the predictor from the corrected values, as
/// [`predict_coordinate`] does it: on slices that cannot alias (so it vectorises), one load
/// and one store per array. `g` is subtracted from the accelerations (gravity, for y; 0 for
/// x). The rebuild test's step: for x (`!Y`), `a` receives the squared x displacement of
/// the next prediction from this step's (minimum image if periodic) in place of the
/// acceleration it has used; for y, `e2` (the x accelerations) holds those, the y part is
/// added, the return value is the largest squared step as [`max_bits`] gives it (NaN if a
/// prediction is not finite; 0 for x), and both accelerations are cleared for the next
/// pair kernel.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn correct_predict<const PERIODIC: bool, const Y: bool>(
    x: &mut [f64],
    v: &mut [f64],
    a: &mut [f64],
    g: f64,
    d: Derivs<'_>,
    xp: &mut [f64],
    vp: &mut [f64],
    wraps: &mut [i32],
    e2: &mut [f64],
    k: &StepConsts,
) -> u64 {
    let (h, width) = (k.h, k.width);
    let s = 0.5 * h * h;
    let inv_h = 1.0 / h;
    let coefficients = Coefficients::opaque();
    let [c0, c1, _, c3, c4, c5] = coefficients.c;
    let n = x.len();
    let (v, a, xp, vp) = (&mut v[..n], &mut a[..n], &mut xp[..n], &mut vp[..n]);
    let e2 = if Y { &mut e2[..n] } else { e2 };
    let (r2s, r3s, r4s, r5s) = (
        &mut d.r2[..n],
        &mut d.r3[..n],
        &mut d.r4[..n],
        &mut d.r5[..n],
    );
    let wraps = if PERIODIC { &mut wraps[..n] } else { wraps };
    let mut step2 = 0;
    for i in 0..n {
        let now = x[i];
        let dx = s * (a[i] - g) - r2s[i];
        let mut xi = now + c0 * dx;
        let vi = v[i] + c1 * dx * inv_h;
        let r2 = r2s[i] + dx;
        let r3 = r3s[i] + c3 * dx;
        let r4 = r4s[i] + c4 * dx;
        let r5 = r5s[i] + c5 * dx;
        if PERIODIC {
            wrap(&mut xi, &mut wraps[i], width);
        }
        x[i] = xi;
        v[i] = vi;
        let [xn, vn, r2n, r3n, r4n, _] = taylor([xi, vi, r2, r3, r4, r5], h, inv_h, &coefficients);
        [xp[i], vp[i], r2s[i], r3s[i], r4s[i], r5s[i]] = [xn, vn, r2n, r3n, r4n, r5];
        // `moved2`'s arithmetic, split between the two loops, from this step's prediction.
        let e = if PERIODIC {
            x_moved::<true>(wrapped(xn, width), now, width)
        } else {
            xn - now
        };
        if Y {
            step2 = max_bits(step2, e2[i] + e * e);
            e2[i] = 0.0;
            a[i] = 0.0;
        } else {
            a[i] = e * e;
        }
    }
    step2
}

/// Whether a predicted position (x not yet wrapped) lies more than the trigger from the
/// list build, and the largest squared distance from it as [`max_bits`] gives it.
#[inline(always)]
fn any_far<const PERIODIC: bool>(
    xp: &[f64],
    yp: &[f64],
    xb: &[f64],
    yb: &[f64],
    width: f64,
    trigger: f64,
) -> (bool, u64) {
    let n = xp.len();
    let (yp, xb, yb) = (&yp[..n], &xb[..n], &yb[..n]);
    let (mut far, mut most) = (false, 0);
    for i in 0..n {
        let xn = if PERIODIC {
            wrapped(xp[i], width)
        } else {
            xp[i]
        };
        let d2 = moved2::<PERIODIC>(xn, yp[i], xb[i], yb[i], width);
        far |= d2 > trigger;
        most = max_bits(most, d2);
    }
    (far, most)
}

/// Defines a pass twice over one body: for the baseline target, and (on x86-64) compiled
/// for AVX2, picked at start-up where the CPU has it. Both run the same IEEE operations
/// on each particle (no FMA: the compiler never contracts a product and a sum unasked), so
/// they give the same bits; AVX2 only does four particles per instruction instead of two.
macro_rules! pass_variants {
    ($(#[$doc:meta])* $name:ident, $avx2:ident = $body:ident
     <$(const $c:ident: bool),*> ($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?) => {
        $(#[$doc])*
        ///
        /// # Safety
        /// No other thread touches particles `lo..hi` meanwhile.
        pub unsafe fn $name<$(const $c: bool),*>($($arg: $ty),*) $(-> $ret)? {
            // SAFETY: the caller's promise, passed on.
            unsafe { $body::<$($c),*>($($arg),*) }
        }

        $(#[$doc])*
        ///
        /// # Safety
        /// As the baseline version; and the CPU must have AVX2.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        pub unsafe fn $avx2<$(const $c: bool),*>($($arg: $ty),*) $(-> $ret)? {
            // SAFETY: the caller's promise, passed on.
            unsafe { $body::<$($c),*>($($arg),*) }
        }
    };
}

pass_variants!(
    /// Velocity Verlet's first pass (see `verlet_drift_body`).
    verlet_drift, verlet_drift_avx2 = verlet_drift_body
    <const PERIODIC: bool>
    (v: &VerletRaw, p: &ParticlesRaw, h: f64, width: f64, lo: usize, hi: usize)
);

pass_variants!(
    /// Velocity Verlet's final pass (see `verlet_kick_body`).
    verlet_kick, verlet_kick_avx2 = verlet_kick_body
    <const W: bool, const WS: bool, const PS: bool, const G: bool, const D: bool, const L: bool>
    (
        v: &VerletRaw,
        p: &ParticlesRaw,
        law: &BoundaryLaw,
        plate: &PlateNow,
        k: &StepConsts,
        list: &NeighbourList,
        near: &[u32],
        lo: usize,
        hi: usize,
    ) -> PassReport
);

pass_variants!(
    /// Gear's predictor (see `gear_predict_body`).
    gear_predict, gear_predict_avx2 = gear_predict_body
    <const PERIODIC: bool>
    (g: &GearRaw, p: &ParticlesRaw, h: f64, width: f64, lo: usize, hi: usize)
);

pass_variants!(
    /// Gear's corrector, the final pass (see `gear_correct_body`).
    gear_correct, gear_correct_avx2 = gear_correct_body
    <const W: bool, const WS: bool, const PS: bool, const G: bool, const D: bool, const L: bool>
    (
        g: &GearRaw,
        p: &ParticlesRaw,
        law: &BoundaryLaw,
        plate: &PlateNow,
        k: &StepConsts,
        list: &NeighbourList,
        near: &[u32],
        lo: usize,
        hi: usize,
    ) -> PassReport
);

/// Signature of Verlet's drift over particles `lo..hi` (for views of any lifetime: a
/// function pointer's elided lifetimes are its own).
///
/// # Safety
/// No other thread touches particles `lo..hi` meanwhile.
pub type VerletDrift = unsafe fn(&VerletRaw<'_>, &ParticlesRaw<'_>, f64, f64, usize, usize);
/// Signature of Gear's predictor over particles `lo..hi`.
///
/// # Safety
/// As [`VerletDrift`].
pub type GearPredict = unsafe fn(&GearRaw<'_>, &ParticlesRaw<'_>, f64, f64, usize, usize);

/// Whether every position and velocity is finite. v·0 is 0 for a finite v and NaN for an
/// infinite or NaN one, so the sum of v·0 is 0 exactly when all are finite, and cannot
/// overflow as a plain sum of large values would. A separate pass with eight independent
/// sums, which the compiler vectorises: a running sum inside the update loops would be one
/// long chain of dependent adds and cost more than the update itself.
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

/// The passes a run uses, specialised for its effects.
#[derive(Clone, Copy)]
pub struct Passes {
    pub verlet_drift: VerletDrift,
    pub verlet_kick: VerletKick,
    pub gear_predict: GearPredict,
    pub gear_correct: GearCorrect,
}

/// The passes for the effects `[walls, wall shear, plate shear, gravity, normal damping,
/// lid]`; the AVX2 versions if `simd` and the CPU has AVX2.
pub fn select_passes(flags: [bool; 6], simd: bool) -> Passes {
    use super::contact::pick_kernel;
    let [w, ws, ps, g, d, l] = flags;
    #[cfg(target_arch = "x86_64")]
    if simd && std::arch::is_x86_feature_detected!("avx2") {
        return Passes {
            verlet_drift: if w {
                verlet_drift_avx2::<false>
            } else {
                verlet_drift_avx2::<true>
            },
            verlet_kick: pick_kernel!(verlet_kick_avx2 [] [w, ws, ps, g, d, l]),
            gear_predict: if w {
                gear_predict_avx2::<false>
            } else {
                gear_predict_avx2::<true>
            },
            gear_correct: pick_kernel!(gear_correct_avx2 [] [w, ws, ps, g, d, l]),
        };
    }
    let _ = simd;
    Passes {
        verlet_drift: if w {
            verlet_drift::<false>
        } else {
            verlet_drift::<true>
        },
        verlet_kick: pick_kernel!(verlet_kick [] [w, ws, ps, g, d, l]),
        gear_predict: if w {
            gear_predict::<false>
        } else {
            gear_predict::<true>
        },
        gear_correct: pick_kernel!(gear_correct [] [w, ws, ps, g, d, l]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pieces of a range cover it in order, below `from` in the whole arrays, from
    /// `from` on in slot i mod the ring's length, split where the ring wraps.
    #[test]
    fn half_step_pieces_cover_the_range_in_the_right_slots() {
        let (n, m, from) = (40, 8, 5);
        let mut full = Verlet::new(n);
        let mut ring = HalfStepRing::default();
        ring.resize(m);
        let mut seen = Vec::new();
        let mut pieces = 0;
        for (lo, hi) in [(0, 3), (3, 13), (13, 14), (14, 31)] {
            // A view per range: the slots are read below, once it is done with.
            let v = full.raw().with_ring(ring.raw(), from, 0);
            let mut a = lo;
            while a < hi {
                let (b, view) = v.piece(a, hi);
                // SAFETY: one thread.
                let (vhx, vhy) = unsafe { view.half_steps(a, b) };
                assert!(a < b && vhx.len() == b - a && vhy.len() == b - a);
                for (k, (x, y)) in vhx.iter_mut().zip(vhy.iter_mut()).enumerate() {
                    *x = (a + k) as f64;
                    *y = -((a + k) as f64);
                }
                seen.extend(a..b);
                pieces += 1;
                a = b;
            }
            // The slots hold the last particles written to them.
            for i in lo.max(from).max(hi.saturating_sub(m))..hi {
                let (x, y) = (
                    ring.buf[RING_PAD + i % m],
                    ring.buf[2 * RING_PAD + m + i % m],
                );
                assert_eq!((x, y), (i as f64, -(i as f64)));
            }
        }
        assert_eq!(seen, (0..31).collect::<Vec<_>>());
        // 0..3, 3..5 | 5..8, 8..13 | 13..14 | 14..16, 16..24, 24..31.
        assert_eq!(pieces, 8);
        assert!((0..from).all(|i| full.vhx[i] == i as f64 && full.vhy[i] == -(i as f64)));
        assert!(full.vhx[from..].iter().all(|&x| x == 0.0));
    }

    /// A ring smaller than what the drift ahead needs is never sized; none where it would
    /// not be smaller than the strip.
    #[test]
    fn ring_slots_cover_the_drift_ahead() {
        for lead in [0, 1, 100, 255, 256, 1000, 5000] {
            let m = HalfStepRing::slots_for(lead, 256, 1 << 20);
            assert!(
                m.is_power_of_two() && m > lead + 2 * 256 + 1,
                "lead {lead}: {m}"
            );
        }
        assert_eq!(HalfStepRing::slots_for(10, 256, 1024), 0);
        assert_eq!(HalfStepRing::slots_for(10, 256, 1025), 1024);
    }

    /// The bound on the distance moved never lets a particle beyond the trigger pass: walks
    /// from build positions between 0 and 10 m, straight (where the triangle inequality is
    /// tight and only the slack covers the roundings) and turning at random, with steps of
    /// up to a tenth of the trigger distance, on walls and across the periodic seam (build
    /// positions on it too), each step's bound from the last one and the step as the final
    /// passes compute them, reset to the exact distance where the exact test runs. The bound
    /// is never below the distance, and where the exact test finds the particle beyond the
    /// trigger the bound had already sent it there.
    #[test]
    fn the_bound_on_the_distance_moved_never_misses_the_exact_test() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let skin = 1e-4f64;
        let trigger = 0.25 * skin * skin;
        let s = trigger.sqrt();
        let (mut beyond, mut exact_runs, mut steps) = (0u64, 0u64, 0u64);
        for magnitude in [1e-3, 0.1, 10.0] {
            let width = magnitude;
            for walk in 0..400 {
                let periodic = walk % 2 == 1;
                let straight = walk % 4 < 2;
                let start = match walk % 16 {
                    3 => (0.0, 0.5 * magnitude),
                    7 => (width * (1.0 - 1e-12), 0.5 * magnitude),
                    _ => (rng.gen::<f64>() * width, rng.gen::<f64>() * magnitude),
                };
                let wrap = |x: f64| if periodic { wrapped(x, width) } else { x };
                let d2_of = |x: f64, y: f64, xb: f64, yb: f64| {
                    if periodic {
                        moved2::<true>(x, y, xb, yb, width)
                    } else {
                        moved2::<false>(x, y, xb, yb, width)
                    }
                };
                let (b, mut p, mut moved) = (start, start, 0.0);
                let mut angle = rng.gen::<f64>() * std::f64::consts::TAU;
                let step = s * (0.01 + 0.09 * rng.gen::<f64>());
                for _ in 0..400 {
                    if !straight {
                        angle += rng.gen::<f64>() - 0.5;
                    }
                    let next = (wrap(p.0 + step * angle.cos()), p.1 + step * angle.sin());
                    let bound = moved_after(moved, d2_of(next.0, next.1, p.0, p.1), width);
                    let d2 = d2_of(next.0, next.1, b.0, b.1);
                    steps += 1;
                    assert!(d2.sqrt() <= bound, "{d2} against the bound {bound}");
                    if within_trigger(bound, trigger, width) {
                        assert!(d2 <= trigger, "missed: {d2} > {trigger}, bound {bound}");
                        moved = bound;
                    } else {
                        exact_runs += 1;
                        if d2 > trigger {
                            beyond += 1;
                            break;
                        }
                        moved = moved_after(0.0, d2, width);
                    }
                    p = next;
                }
            }
        }
        assert!(beyond > 1000, "{beyond} walks reached the trigger");
        // Straight walks reach it within a few steps of the bound's first failure.
        assert!(
            exact_runs < 4 * beyond,
            "{exact_runs} exact tests, {beyond} beyond"
        );
        assert!(steps > 30_000, "{steps} steps");
        // NaN and infinity never pass.
        assert!(!within_trigger(
            moved_after(0.0, f64::NAN, 1.0),
            trigger,
            1.0
        ));
        assert!(!within_trigger(
            moved_after(0.0, f64::INFINITY, 1.0),
            trigger,
            1.0
        ));
        assert_eq!(
            max_bits(max_bits(0, 1.0), f64::NAN),
            f64::NAN.to_bits().max(1f64.to_bits())
        );
        assert!(f64::from_bits(max_bits(max_bits(0, 2.0), -f64::NAN)).is_nan());
    }
}
