//! The engine's arrays as wire states: every particle's [`ParticleState`] in id order, for
//! the bus (written straight into a loaned sample) and for the headless analysis.
//!
//! The engine keeps its arrays in cell order (they are re-sorted at every list build), so
//! this is a scatter: particle i goes to slot `id[i]`. At N = 200 it costs as much as a
//! sixth of a step, so it has an AVX2 version that loads four particles' x, y, vx, vy,
//! transposes them into four rows of the wire layout and stores each row whole; it writes
//! the same bits (the same two IEEE operations for `x_unwrapped` and `diameter`, which
//! are x + wraps·L and 2r).

use std::mem::MaybeUninit;

use msgs::ParticleState;

use super::particles::Particles;

/// Writes every particle's state in id order into `out` (`out.len()` must be N), with the
/// AVX2 scatter if `simd` and the CPU has it.
pub fn write(p: &Particles, width: f64, simd: bool, out: &mut [MaybeUninit<ParticleState>]) {
    assert_eq!(
        out.len(),
        p.len(),
        "write_states needs one slot per particle"
    );
    #[cfg(target_arch = "x86_64")]
    if simd && std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        let done = unsafe { avx2::write(p, width, out) };
        write_scalar(p, width, done, out);
        return;
    }
    let _ = simd;
    write_scalar(p, width, 0, out);
}

/// The scalar scatter of particles `from..`, the optional arrays chosen once, so that the
/// loop has no branch.
fn write_scalar(p: &Particles, width: f64, from: usize, out: &mut [MaybeUninit<ParticleState>]) {
    let r0 = p.radius0;
    match (p.radius.is_empty(), p.wraps.is_empty()) {
        (true, true) => fill(p, out, from, |_| r0, |_| 0.0, width),
        (true, false) => fill(p, out, from, |_| r0, |i| p.wraps[i] as f64, width),
        (false, true) => fill(p, out, from, |i| p.radius[i], |_| 0.0, width),
        (false, false) => fill(p, out, from, |i| p.radius[i], |i| p.wraps[i] as f64, width),
    }
}

/// One pass in storage order from `from`; the slices are cut to N so that only the scatter
/// index is bounds-checked.
#[inline(always)]
fn fill(
    p: &Particles,
    out: &mut [MaybeUninit<ParticleState>],
    from: usize,
    radius: impl Fn(usize) -> f64,
    wraps: impl Fn(usize) -> f64,
    width: f64,
) {
    let n = p.x.len();
    let (x, y, vx, vy, id) = (&p.x[..n], &p.y[..n], &p.vx[..n], &p.vy[..n], &p.id[..n]);
    for i in from..n {
        out[id[i] as usize].write(ParticleState {
            x: x[i],
            y: y[i],
            vx: vx[i],
            vy: vy[i],
            x_unwrapped: x[i] + wraps(i) * width,
            diameter: 2.0 * radius(i),
        });
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;
    use std::mem::{offset_of, size_of, MaybeUninit};

    use msgs::ParticleState;

    use super::Particles;

    // The stores below write a state as six consecutive f64 in this order.
    const _: () = {
        assert!(size_of::<ParticleState>() == 6 * 8);
        assert!(offset_of!(ParticleState, x) == 0);
        assert!(offset_of!(ParticleState, y) == 8);
        assert!(offset_of!(ParticleState, vx) == 16);
        assert!(offset_of!(ParticleState, vy) == 24);
        assert!(offset_of!(ParticleState, x_unwrapped) == 32);
        assert!(offset_of!(ParticleState, diameter) == 40);
    };

    /// Scatters the particles in whole groups of four and returns how many it wrote (the
    /// rest, fewer than four, are left to the scalar loop).
    ///
    /// # Safety
    /// AVX2. `out.len()` is N (asserted by the caller) and every `id` below it is checked
    /// here before its store, so a corrupt `id` panics as the scalar loop's index would.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn write(
        p: &Particles,
        width: f64,
        out: &mut [MaybeUninit<ParticleState>],
    ) -> usize {
        let n = p.x.len();
        let (x, y, vx, vy, id) = (&p.x[..n], &p.y[..n], &p.vx[..n], &p.vy[..n], &p.id[..n]);
        let radius = (!p.radius.is_empty()).then(|| &p.radius[..n]);
        let wraps = (!p.wraps.is_empty()).then(|| &p.wraps[..n]);
        let slots = out.len();
        let base = out.as_mut_ptr() as *mut f64;
        let groups = n / 4;
        let (two, w) = (_mm256_set1_pd(2.0), _mm256_set1_pd(width));
        let r0 = _mm256_set1_pd(p.radius0);
        for g in 0..groups {
            let i = 4 * g;
            let k: [usize; 4] = std::array::from_fn(|l| id[i + l] as usize);
            for &slot in &k {
                assert!(
                    slot < slots,
                    "particle id {slot} out of range (N = {slots})"
                );
            }
            // The loads: i + 3 < n, the length of every array read (sliced to n above).
            // SAFETY: as just said.
            let xs = unsafe { _mm256_loadu_pd(x[i..i + 4].as_ptr()) };
            // SAFETY: likewise.
            let ys = unsafe { _mm256_loadu_pd(y[i..i + 4].as_ptr()) };
            // SAFETY: likewise.
            let vxs = unsafe { _mm256_loadu_pd(vx[i..i + 4].as_ptr()) };
            // SAFETY: likewise.
            let vys = unsafe { _mm256_loadu_pd(vy[i..i + 4].as_ptr()) };
            let turns = match wraps {
                Some(wr) => {
                    // SAFETY: likewise (four i32).
                    let turns = unsafe { _mm_loadu_si128(wr[i..i + 4].as_ptr().cast()) };
                    _mm256_cvtepi32_pd(turns)
                }
                None => _mm256_setzero_pd(),
            };
            // x + wraps·L and 2r, as the scalar loop computes them (no fused multiply-add).
            let unwrapped = _mm256_add_pd(xs, _mm256_mul_pd(turns, w));
            let rs = match radius {
                // SAFETY: likewise.
                Some(r) => unsafe { _mm256_loadu_pd(r[i..i + 4].as_ptr()) },
                None => r0,
            };
            let diameters = _mm256_mul_pd(two, rs);
            // Transpose: (x, y, vx, vy) of particles i, i+1, i+2, i+3.
            let xy_even = _mm256_unpacklo_pd(xs, ys); // x0 y0 x2 y2
            let xy_odd = _mm256_unpackhi_pd(xs, ys); // x1 y1 x3 y3
            let v_even = _mm256_unpacklo_pd(vxs, vys); // vx0 vy0 vx2 vy2
            let v_odd = _mm256_unpackhi_pd(vxs, vys); // vx1 vy1 vx3 vy3
            let rows = [
                _mm256_permute2f128_pd::<0x20>(xy_even, v_even),
                _mm256_permute2f128_pd::<0x20>(xy_odd, v_odd),
                _mm256_permute2f128_pd::<0x31>(xy_even, v_even),
                _mm256_permute2f128_pd::<0x31>(xy_odd, v_odd),
            ];
            let tail_even = _mm256_unpacklo_pd(unwrapped, diameters); // u0 d0 u2 d2
            let tail_odd = _mm256_unpackhi_pd(unwrapped, diameters); // u1 d1 u3 d3
            let tails = [
                _mm256_castpd256_pd128(tail_even),
                _mm256_castpd256_pd128(tail_odd),
                _mm256_extractf128_pd::<1>(tail_even),
                _mm256_extractf128_pd::<1>(tail_odd),
            ];
            for l in 0..4 {
                // SAFETY: k[l] < slots (checked above), and a state is six f64.
                let at = unsafe { base.add(6 * k[l]) };
                // SAFETY: as above, the state's first four.
                unsafe { _mm256_storeu_pd(at, rows[l]) };
                // SAFETY: as above, its last two.
                unsafe { _mm_storeu_pd(at.wrapping_add(4), tails[l]) };
            }
        }

        4 * groups
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Particles in a shuffled order with distinct values everywhere, `n` not a multiple
    /// of four, with or without radii and seam crossings (the four scalar variants).
    fn shuffled(n: usize, radii: bool, wraps: bool) -> Particles {
        let mut id: Vec<u32> = (0..n as u32).collect();
        // A fixed shuffle: stride coprime with n.
        let stride = (1..n).rev().find(|s| gcd(*s, n) == 1).unwrap_or(1);
        for (k, slot) in id.iter_mut().enumerate() {
            *slot = ((k * stride + 3) % n) as u32;
        }
        let f = |scale: f64, k: usize| scale * (k as f64 + 0.25) - 1e-3;
        Particles {
            x: (0..n).map(|k| f(1e-3, k)).collect(),
            y: (0..n).map(|k| f(-2e-3, k)).collect(),
            vx: (0..n).map(|k| f(3.1, k)).collect(),
            vy: (0..n).map(|k| f(-0.7, k)).collect(),
            ax: vec![0.0; n],
            ay: vec![0.0; n],
            radius: if radii {
                (0..n).map(|k| 4e-4 + 1e-6 * k as f64).collect()
            } else {
                Vec::new()
            },
            wraps: if wraps {
                (0..n).map(|k| k as i32 % 7 - 3).collect()
            } else {
                Vec::new()
            },
            id,
            radius0: 5e-4,
            ..Default::default()
        }
    }

    fn gcd(a: usize, b: usize) -> usize {
        if b == 0 {
            a
        } else {
            gcd(b, a % b)
        }
    }

    fn states(p: &Particles, simd: bool) -> Vec<[u64; 6]> {
        let mut out = vec![MaybeUninit::uninit(); p.len()];
        write(p, 0.02, simd, &mut out);
        out.iter()
            .map(|s| {
                // SAFETY: `write` wrote every slot (id is a permutation).
                let s = unsafe { s.assume_init() };
                [s.x, s.y, s.vx, s.vy, s.x_unwrapped, s.diameter].map(f64::to_bits)
            })
            .collect()
    }

    #[test]
    fn the_avx2_scatter_writes_the_scalar_states_bit_for_bit() {
        for n in [0, 1, 3, 4, 5, 203] {
            for (radii, wraps) in [(false, false), (false, true), (true, false), (true, true)] {
                let p = shuffled(n, radii, wraps);
                let scalar = states(&p, false);
                assert_eq!(
                    states(&p, true),
                    scalar,
                    "n = {n}, radii {radii}, wraps {wraps}"
                );
                // And the states are the right ones, in id order.
                for i in 0..n {
                    let s = scalar[p.id[i] as usize].map(f64::from_bits);
                    let turns = if wraps { p.wraps[i] as f64 } else { 0.0 };
                    assert_eq!(s[0], p.x[i]);
                    assert_eq!(s[3], p.vy[i]);
                    assert_eq!(s[4], p.x[i] + turns * 0.02);
                    assert_eq!(s[5], 2.0 * p.radius_of(i));
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "out of")]
    fn an_id_beyond_n_panics_instead_of_writing_past_the_states() {
        let mut p = shuffled(8, false, false);
        p.id[5] = 8;
        states(&p, true);
    }
}
