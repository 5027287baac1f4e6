//! The three contact laws of the paper (eqs. 1a-c divided by m_i), pair by pair.
//!
//! Every force carries the particle's own mass, so accelerations do not depend on mass and
//! each pair is computed once and applied as ±a: exactly antisymmetric. The kernel is
//! generic over the effects a scene enables; a disabled effect is compiled out.

use super::lanes::Lanes;
use super::neighbours::{min_image, NeighbourList};
use super::particles::ParticlesRaw;

/// Pair coefficients, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairLaw {
    /// Y, s⁻².
    pub stiffness: f64,
    /// γ, s⁻¹.
    pub normal_damping: f64,
    /// γ_s, s⁻¹.
    pub shear_damping: f64,
    /// Clip the normal force so it never attracts (not the paper's law; off by default).
    pub clip_attraction: bool,
    /// L, m, for the minimum image.
    pub width: f64,
}

/// Signature shared by every specialisation, so one can be picked at start-up: adds the
/// accelerations of the listed pairs (i, j) with i in `lo..hi`.
///
/// # Safety
/// No other thread touches, meanwhile, a particle that a pair listed under `lo..hi`
/// reaches (the step's strips and phase waits guarantee it).
pub type PairKernel = unsafe fn(&PairLaw, &NeighbourList, &ParticlesRaw<'_>, usize, usize);

/// Adds the pair accelerations at the current positions and velocities to `ax, ay`, which
/// the integrator's first pass has cleared, for the pairs listed under i in `lo..hi`.
///
/// The list's invariants (`start.len() == n + 1`, one owner per partner) are checked once
/// here, and its indices (`< n`) at its build, so the loop needs no bounds checks.
///
/// # Safety
/// As [`PairKernel`]: threads may run disjoint ranges at once as long as no two of them
/// touch the same particle (the step's strips guarantee it, see `sweep::Crew::sweep`).
pub unsafe fn pair_accelerations<
    const DAMP: bool,
    const SHEAR: bool,
    const POLY: bool,
    const PERIODIC: bool,
>(
    law: &PairLaw,
    list: &NeighbourList,
    p: &ParticlesRaw,
    lo: usize,
    hi: usize,
) {
    check_list::<POLY>(list, p, lo, hi);
    let (a, b) = (list.start()[lo] as usize, list.start()[hi] as usize);
    // SAFETY: the caller's promise, passed on.
    unsafe { pair_range::<DAMP, SHEAR, POLY, PERIODIC>(law, list, p, a, b) };
}

/// The list's invariants the kernels rely on instead of bounds checks (`start.len() ==
/// n + 1`, one owner per partner, radii if polydisperse; every index `< n` by construction).
#[inline(always)]
fn check_list<const POLY: bool>(list: &NeighbourList, p: &ParticlesRaw, lo: usize, hi: usize) {
    let n = p.n;
    assert!(list.start().len() == n + 1 && hi <= n && lo <= hi);
    assert!(list.partners().len() == list.start()[n] as usize);
    assert!(list.owners().len() == list.partners().len());
    assert!(!POLY || p.radius.len() == n);
}

/// The pair law's coefficients as lanes, made once per call of a kernel (inside the loop the
/// stores through the raw views could alias the law, so its fields would be loaded again).
struct Coefficients<T> {
    stiffness: T,
    damping: T,
    shear: T,
    clip_attraction: bool,
}

impl<T: Lanes> Coefficients<T> {
    #[inline(always)]
    fn of(law: &PairLaw) -> Coefficients<T> {
        Coefficients {
            stiffness: T::splat(law.stiffness),
            damping: T::splat(law.normal_damping),
            shear: T::splat(law.shear_damping),
            clip_attraction: law.clip_attraction,
        }
    }
}

/// The acceleration a_i of particle i by its partner j in a touching pair (a_j = −a_i),
/// from r², the reach r_i + r_j, the separation (dx, dy) = x_j − x_i and the relative
/// velocity (dvx, dvy) = v_i − v_j: eqs. 1a-c divided by m_i. Written once, for one pair
/// (`f64`, the scalar kernel) and for four (`F4`, the AVX2 kernel): the same IEEE
/// operations in the same order, so the kernels agree bit for bit.
#[inline(always)]
fn pair_acceleration<T: Lanes, const DAMP: bool, const SHEAR: bool>(
    c: &Coefficients<T>,
    r2: T,
    reach: T,
    dx: T,
    dy: T,
    dvx: T,
    dvy: T,
) -> (T, T) {
    let r = r2.sqrt();
    // Coincident centres: a defined direction instead of 0/0.
    let apart = r.positive();
    let inv = T::splat(1.0) / r;
    let nx = T::select(apart, dx * inv, T::splat(0.0));
    let ny = T::select(apart, dy * inv, T::splat(1.0));
    // Coefficient of n in a_i: elastic Y δ (δ < 0) minus the dashpot γ (v_ij·n).
    let mut normal = c.stiffness * (r - reach);
    if DAMP {
        normal = normal - c.damping * (dvx * nx + dvy * ny);
    }
    if c.clip_attraction {
        normal = normal.zero_where_positive();
    }
    let mut pair_x = normal * nx;
    let mut pair_y = normal * ny;
    if SHEAR {
        // t = n rotated by +90°.
        let (tx, ty) = (-ny, nx);
        let tangential = c.shear * (dvx * tx + dvy * ty);
        pair_x = pair_x - tangential * tx;
        pair_y = pair_y - tangential * ty;
    }
    (pair_x, pair_y)
}

/// The kernel on the listed pairs `a..b` (after [`check_list`]).
///
/// # Safety
/// As [`pair_accelerations`], for the pairs `a..b`.
#[inline(always)]
unsafe fn pair_range<
    const DAMP: bool,
    const SHEAR: bool,
    const POLY: bool,
    const PERIODIC: bool,
>(
    law: &PairLaw,
    list: &NeighbourList,
    p: &ParticlesRaw,
    a: usize,
    b: usize,
) {
    let r0 = p.radius0;
    let (width, half_width) = (law.width, 0.5 * law.width);
    let (owners, partners) = (&list.owners()[a..b], &list.partners()[a..b]);
    let c = Coefficients::<f64>::of(law);
    #[expect(
        clippy::multiple_unsafe_ops_per_block,
        reason = "the loads and stores of the scalar kernel, all at indices the list's build checked"
    )]
    // SAFETY: indices are < n by the asserts above and the list's build; this range's
    // writes touch particles no other thread writes meanwhile (the caller's strips).
    unsafe {
        for (&i, &j) in owners.iter().zip(partners) {
            let (i, j) = (i as usize, j as usize);
            let (xi, yi) = (p.x.get(i), p.y.get(i));
            let mut dx = p.x.get(j) - xi;
            if PERIODIC {
                dx = min_image(dx, width, half_width);
            }
            let dy = p.y.get(j) - yi;
            let reach = if POLY {
                p.radius.get(i) + p.radius.get(j)
            } else {
                2.0 * r0
            };
            let r2 = dx * dx + dy * dy;
            if r2 >= reach * reach {
                continue;
            }
            let dvx = p.vx.get(i) - p.vx.get(j);
            let dvy = p.vy.get(i) - p.vy.get(j);
            let (pair_x, pair_y) =
                pair_acceleration::<f64, DAMP, SHEAR>(&c, r2, reach, dx, dy, dvx, dvy);
            p.ax.set(i, p.ax.get(i) + pair_x);
            p.ay.set(i, p.ay.get(i) + pair_y);
            p.ax.set(j, p.ax.get(j) - pair_x);
            p.ay.set(j, p.ay.get(j) - pair_y);
        }
    }
}

macro_rules! pick_kernel {
    ($f:ident [$($acc:tt),*] []) => { $f::<$($acc),*> as _ };
    ($f:ident [$($acc:tt),*] [$b:expr $(, $rest:expr)*]) => {
        if $b { pick_kernel!($f [$($acc,)* true] [$($rest),*]) }
        else { pick_kernel!($f [$($acc,)* false] [$($rest),*]) }
    };
}
pub(crate) use pick_kernel;

/// The specialisation for this set of effects; the AVX2 one (same bits, see
/// `avx2::pair_accelerations`) if `simd` and the CPU has AVX2.
pub fn select_pair_kernel(
    damp: bool,
    shear: bool,
    poly: bool,
    periodic: bool,
    simd: bool,
) -> PairKernel {
    #[cfg(target_arch = "x86_64")]
    if simd && std::arch::is_x86_feature_detected!("avx2") {
        return pick_kernel!(pair_accelerations_avx2 [] [damp, shear, poly, periodic]);
    }
    let _ = simd;
    pick_kernel!(pair_accelerations [] [damp, shear, poly, periodic])
}

/// [`avx2::pair_accelerations`] behind the [`PairKernel`] signature: only
/// [`select_pair_kernel`] hands it out, after checking that the CPU has AVX2.
///
/// # Safety
/// As [`PairKernel`].
#[cfg(target_arch = "x86_64")]
unsafe fn pair_accelerations_avx2<
    const DAMP: bool,
    const SHEAR: bool,
    const POLY: bool,
    const PERIODIC: bool,
>(
    law: &PairLaw,
    list: &NeighbourList,
    p: &ParticlesRaw,
    lo: usize,
    hi: usize,
) {
    // SAFETY: selected only where the CPU has AVX2 (see above); the rest is the caller's.
    unsafe { avx2::pair_accelerations::<DAMP, SHEAR, POLY, PERIODIC>(law, list, p, lo, hi) }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::super::lanes::{gather, min_image, F4};
    use super::{check_list, pair_range, Coefficients, NeighbourList, PairLaw, ParticlesRaw};

    /// The scalar kernel's arithmetic on four listed pairs at once (the same IEEE
    /// operations in the same order on each pair, no FMA, so the same bits), then its
    /// accumulation into the accelerations pair by pair, in list order, for the pairs in
    /// contact: the sums come out bit for bit as the scalar kernel's. A group of four with
    /// no contact (most of them in a dilute bed) costs the distance test alone; in a dense
    /// bed the square roots and divisions of four pairs take about the time of one, and the
    /// contact branch that mispredicts about once per particle is gone.
    ///
    /// # Safety
    /// The CPU has AVX2; otherwise as [`super::pair_accelerations`].
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn pair_accelerations<
        const DAMP: bool,
        const SHEAR: bool,
        const POLY: bool,
        const PERIODIC: bool,
    >(
        law: &PairLaw,
        list: &NeighbourList,
        p: &ParticlesRaw,
        lo: usize,
        hi: usize,
    ) {
        check_list::<POLY>(list, p, lo, hi);
        let (a, b) = (list.start()[lo] as usize, list.start()[hi] as usize);
        let whole = a + (b - a) / 4 * 4;
        let (x, y) = (p.x.as_ptr(), p.y.as_ptr());
        let (vx, vy) = (p.vx.as_ptr(), p.vy.as_ptr());
        let radius = p.radius.as_ptr();
        let (owners, partners) = (list.owners(), list.partners());
        // Only the loads, gathers and stores below are unsafe. Every index is < n (the
        // list's build checked them, `check_list` ties the list to `p`), and no other thread
        // writes what this range reads or touches what it writes (the caller's strips): the
        // one reason each `SAFETY` below stands on.
        let diameter = _mm256_set1_pd(2.0 * p.radius0);
        let c = Coefficients::<F4>::of(law);
        let mut k = a;
        while k < whole {
            // SAFETY: k + 3 < whole <= b <= owners.len() (`check_list`).
            let i = [0, 1, 2, 3].map(|l| unsafe { *owners.get_unchecked(k + l) } as usize);
            // SAFETY: likewise for the partners.
            let j = [0, 1, 2, 3].map(|l| unsafe { *partners.get_unchecked(k + l) } as usize);
            // SAFETY: i, j < n, not written meanwhile (see above).
            let (xi, yi) = (unsafe { gather(x, i) }, unsafe { gather(y, i) });
            // SAFETY: as above.
            let mut dx = _mm256_sub_pd(unsafe { gather(x, j) }, xi);
            if PERIODIC {
                dx = min_image(dx, law.width);
            }
            // SAFETY: as above.
            let dy = _mm256_sub_pd(unsafe { gather(y, j) }, yi);
            let reach = if POLY {
                // SAFETY: as above.
                _mm256_add_pd(unsafe { gather(radius, i) }, unsafe { gather(radius, j) })
            } else {
                diameter
            };
            let r2 = _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy));
            // Not `<`: the scalar kernel skips a pair only if r2 >= reach², so a NaN
            // goes on (and shows up in the accelerations).
            let touch = _mm256_cmp_pd::<_CMP_NGE_UQ>(r2, _mm256_mul_pd(reach, reach));
            let mut mask = _mm256_movemask_pd(touch);
            if mask == 0 {
                k += 4;
                continue;
            }
            // SAFETY: as above.
            let dvx = _mm256_sub_pd(unsafe { gather(vx, i) }, unsafe { gather(vx, j) });
            // SAFETY: as above.
            let dvy = _mm256_sub_pd(unsafe { gather(vy, i) }, unsafe { gather(vy, j) });
            let (pair_x, pair_y) = super::pair_acceleration::<F4, DAMP, SHEAR>(
                &c,
                F4::new(r2),
                F4::new(reach),
                F4::new(dx),
                F4::new(dy),
                F4::new(dvx),
                F4::new(dvy),
            );
            let (mut px, mut py) = ([0.0f64; 4], [0.0f64; 4]);
            // SAFETY: four f64 fit each array.
            unsafe { _mm256_storeu_pd(px.as_mut_ptr(), pair_x.get()) };
            // SAFETY: likewise.
            unsafe { _mm256_storeu_pd(py.as_mut_ptr(), pair_y.get()) };
            while mask != 0 {
                let l = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let (i, j) = (i[l], j[l]);
                #[expect(
                    clippy::multiple_unsafe_ops_per_block,
                    reason = "one pair's read-modify-writes, under one reason"
                )]
                // SAFETY: as above (the caller's strips: no other thread touches i or j).
                unsafe {
                    p.ax.set(i, p.ax.get(i) + px[l]);
                    p.ay.set(i, p.ay.get(i) + py[l]);
                    p.ax.set(j, p.ax.get(j) - px[l]);
                    p.ay.set(j, p.ay.get(j) - py[l]);
                }
            }
            k += 4;
        }
        // The last pairs of the block, fewer than four, one by one.
        // SAFETY: the caller's promise, for these pairs.
        unsafe { pair_range::<DAMP, SHEAR, POLY, PERIODIC>(law, list, p, whole, b) };
    }
}
