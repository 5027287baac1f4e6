//! Verlet neighbour list with a skin, rebuilt from the cell grid only when some particle has
//! moved more than half the skin since the last build.
//!
//! Every pair closer than r_i + r_j + skin at build time is listed once (j after i in the
//! half stencil). A pair that touches now was listed as long as neither particle moved more
//! than skin/2, so the list stays exact between builds. Each build also reorders the particle
//! arrays by cell, which keeps listed partners close in memory (and makes N = 10⁶ scale).

use std::sync::Mutex;

use crossbeam::utils::CachePadded;

use super::grid::CellGrid;
use super::lanes::Lanes;
use super::par::{Pool, Raw};
use super::particles::Particles;

/// One thread's part of a parallel build: offsets (local), partners and owners.
type Piece = (Vec<u32>, Vec<u32>, Vec<u32>);

/// The list. Its fields are private and only [`NeighbourList::build_with`] writes them, after
/// checking every index it lists against the particle count: the kernels then trust them
/// without bounds checks.
#[derive(Debug, Default)]
pub struct NeighbourList {
    /// Extra distance beyond contact, m.
    skin: f64,
    /// Partners of particle i: `partners[start[i]..start[i + 1]]`.
    start: Vec<u32>,
    partners: Vec<u32>,
    /// The i of every listed pair (`owners[k] = i` for k in `start[i]..start[i + 1]`): with
    /// it the pair kernel runs one flat loop over a block's pairs, whose trip count is known
    /// before it starts, instead of a loop per particle whose zero, one or two partners make
    /// its exit branch unpredictable.
    owners: Vec<u32>,
    /// Positions at the last build, for the displacement test, which the final passes make
    /// only where [`NeighbourList::moved`] no longer rules it out (f32 copies at half the
    /// bytes were tried and were slower with blocks of 1024: benches/README.md, "Tried and not
    /// kept").
    x_build: Vec<f64>,
    y_build: Vec<f64>,
    /// An upper bound, m, on every particle's distance from its build position at the
    /// current step's force evaluation: 0 at a build, then what each step's final passes
    /// report (`PassReport::moved`). While the bound after the next drift stays below the
    /// trigger distance, the final passes need not read the build positions at all.
    moved: f64,
    /// Builds so far (a diagnostic of how well the skin is chosen).
    builds: u64,
    /// Whether builds may use the AVX2 candidate test where the CPU has it (the same list
    /// as the scalar one, pair for pair; `SimOptions::simd`).
    simd: bool,
    /// Per-thread pieces of a parallel build (scratch) for threads 1.., local offsets and
    /// partners; thread 0 writes straight into `start` and `partners`. Each piece sits in
    /// its own cache lines, since the threads push to them at once (two `Vec` headers in
    /// one line would bounce between the cores on every push).
    pieces: Vec<CachePadded<Mutex<Piece>>>,
}

impl Clone for NeighbourList {
    fn clone(&self) -> Self {
        NeighbourList {
            skin: self.skin,
            start: self.start.clone(),
            partners: self.partners.clone(),
            owners: self.owners.clone(),
            x_build: self.x_build.clone(),
            y_build: self.y_build.clone(),
            moved: self.moved,
            builds: self.builds,
            simd: self.simd,
            pieces: Vec::new(),
        }
    }

    fn clone_from(&mut self, source: &Self) {
        self.skin = source.skin;
        self.start.clone_from(&source.start);
        self.partners.clone_from(&source.partners);
        self.owners.clone_from(&source.owners);
        self.x_build.clone_from(&source.x_build);
        self.y_build.clone_from(&source.y_build);
        self.moved = source.moved;
        self.builds = source.builds;
        self.simd = source.simd;
    }
}

impl PartialEq for NeighbourList {
    fn eq(&self, other: &Self) -> bool {
        (
            self.skin,
            &self.start,
            &self.partners,
            &self.owners,
            &self.x_build,
            &self.y_build,
            self.builds,
        ) == (
            other.skin,
            &other.start,
            &other.partners,
            &other.owners,
            &other.x_build,
            &other.y_build,
            other.builds,
        )
    }
}

impl NeighbourList {
    pub fn new(skin: f64, simd: bool) -> NeighbourList {
        NeighbourList {
            skin,
            simd,
            ..Default::default()
        }
    }

    /// `start[i]..start[i + 1]` indexes the pairs of particle i in [`Self::partners`] and
    /// [`Self::owners`]; `n + 1` entries.
    #[inline(always)]
    pub fn start(&self) -> &[u32] {
        &self.start
    }

    /// The j of every listed pair, each `< n`.
    #[inline(always)]
    pub fn partners(&self) -> &[u32] {
        &self.partners
    }

    /// The i of every listed pair, each `< n`.
    #[inline(always)]
    pub fn owners(&self) -> &[u32] {
        &self.owners
    }

    /// x at the last build, m.
    #[inline(always)]
    pub fn x_build(&self) -> &[f64] {
        &self.x_build
    }

    /// y at the last build, m.
    #[inline(always)]
    pub fn y_build(&self) -> &[f64] {
        &self.y_build
    }

    /// The bound on every particle's distance from its build position, m (see the field).
    #[inline(always)]
    pub fn moved(&self) -> f64 {
        self.moved
    }

    /// Sets the bound after a step's final passes (`PassReport::moved`).
    #[inline(always)]
    pub fn set_moved(&mut self, moved: f64) {
        self.moved = moved;
    }

    /// Builds so far.
    pub fn builds(&self) -> u64 {
        self.builds
    }

    /// Half the skin squared: the squared displacement that forces a rebuild.
    #[inline]
    pub fn trigger(&self) -> f64 {
        0.25 * self.skin * self.skin
    }

    /// Lists every pair within contact + skin. `grid` must have been rebuilt from `p` and `p`
    /// reordered by it, so that the particles of cell c are `start[c]..start[c + 1]`.
    #[cfg_attr(not(feature = "internals"), allow(dead_code))]
    pub fn build<const POLY: bool, const PERIODIC: bool>(
        &mut self,
        grid: &CellGrid,
        p: &Particles,
        width: f64,
    ) {
        self.build_with::<POLY, PERIODIC>(grid, p, width, &Pool::new(1), &[0, grid.cols]);
    }

    /// [`NeighbourList::build`] on the pool: thread t lists the pairs of the particles in
    /// columns `cols[t]..cols[t + 1]` (`cols` has threads + 1 entries), then the pieces are
    /// joined in order, so the list is the same whatever the number of threads.
    pub fn build_with<const POLY: bool, const PERIODIC: bool>(
        &mut self,
        grid: &CellGrid,
        p: &Particles,
        width: f64,
        pool: &Pool,
        cols: &[usize],
    ) {
        let n = p.len();
        let threads = cols.len() - 1;
        debug_assert!(threads <= pool.threads());
        // The builds read particles at the grid's indices unchecked: the grid must have
        // binned exactly these particles (a safe caller cannot get this wrong silently).
        assert_eq!(
            grid.start.last().map_or(0, |&s| s as usize),
            n,
            "the grid was binned from another number of particles"
        );
        assert_eq!(grid.start.len(), grid.cols * grid.rows + 1);
        self.start.clear();
        self.start.reserve(n + 1);
        self.partners.clear();
        self.owners.clear();
        self.x_build.resize(n, 0.0);
        self.y_build.resize(n, 0.0);
        if threads == 1 {
            let (start, partners) = (&mut self.start, &mut self.partners);
            let owners = &mut self.owners;
            let job = Job {
                grid,
                p,
                width,
                skin: self.skin,
                cols: (cols[0], cols[1]),
            };
            list_columns::<POLY, PERIODIC>(job, start, partners, owners, self.simd);
            self.x_build.copy_from_slice(&p.x);
            self.y_build.copy_from_slice(&p.y);
        } else {
            while self.pieces.len() < threads {
                self.pieces.push(CachePadded::new(Mutex::default()));
            }
            let (pieces, skin, simd) = (&self.pieces, self.skin, self.simd);
            let first = Mutex::new((&mut self.start, &mut self.partners, &mut self.owners));
            let (xb, yb) = (Raw::new(&mut self.x_build), Raw::new(&mut self.y_build));
            pool.run(&|t| {
                if t < threads {
                    let (lo, hi) = (grid.column_start(cols[t]), grid.column_start(cols[t + 1]));
                    // SAFETY: thread t alone copies the particles of its own columns, within
                    // the n the grid binned.
                    unsafe { xb.part(lo, hi) }.copy_from_slice(&p.x[lo..hi]);
                    // SAFETY: likewise.
                    unsafe { yb.part(lo, hi) }.copy_from_slice(&p.y[lo..hi]);
                    let job = Job {
                        grid,
                        p,
                        width,
                        skin,
                        cols: (cols[t], cols[t + 1]),
                    };
                    if t == 0 {
                        let mut main = first.lock().expect("no panic while listing");
                        let (start, partners, owners) = &mut *main;
                        list_columns::<POLY, PERIODIC>(job, start, partners, owners, simd);
                    } else {
                        let mut piece = pieces[t].lock().expect("no panic while listing");
                        let (start, partners, owners) = &mut *piece;
                        start.clear();
                        partners.clear();
                        owners.clear();
                        list_columns::<POLY, PERIODIC>(job, start, partners, owners, simd);
                    }
                }
            });
            for piece in &self.pieces[1..threads] {
                let piece = piece.lock().expect("no panic while listing");
                let offset = self.partners.len() as u32;
                self.start.extend(piece.0.iter().map(|s| s + offset));
                self.partners.extend_from_slice(&piece.1);
                self.owners.extend_from_slice(&piece.2);
            }
        }
        self.start.push(self.partners.len() as u32);
        // The invariants the kernels read the particles by, unchecked: checked here once per
        // build (two vectorised scans, a fraction of the build's cost), so that nothing but
        // a list whose every index is in range can reach them.
        let below_n = |v: &[u32]| v.iter().copied().max().is_none_or(|m| (m as usize) < n);
        assert!(
            self.start.len() == n + 1
                && self.owners.len() == self.partners.len()
                && below_n(&self.owners)
                && below_n(&self.partners),
            "a neighbour list with an index out of range"
        );
        self.moved = 0.0;
        self.builds += 1;
    }
}

impl NeighbourList {
    /// Restores a list as a checkpoint recorded it (the next rebuild and the order of the
    /// pair sums depend on it, so a resumed run must continue from this list, not a new
    /// one). The kernels read particles by these indices unchecked: the same invariants a
    /// build asserts are checked here, and a list that breaks one is refused.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn restore(
        &mut self,
        start: Vec<u32>,
        partners: Vec<u32>,
        owners: Vec<u32>,
        x_build: Vec<f64>,
        y_build: Vec<f64>,
        moved: f64,
        builds: u64,
        n: usize,
    ) -> Result<(), String> {
        let below_n = |v: &[u32]| v.iter().copied().max().is_none_or(|m| (m as usize) < n);
        let ordered = start.windows(2).all(|w| w[0] <= w[1])
            && start.last().is_some_and(|&e| e as usize == partners.len());
        if !(start.len() == n + 1
            && ordered
            && owners.len() == partners.len()
            && below_n(&owners)
            && below_n(&partners)
            && x_build.len() == n
            && y_build.len() == n
            && moved.is_finite())
        {
            return Err(format!(
                "its neighbour list does not fit {n} particles (an index out of range)"
            ));
        }
        (self.start, self.partners, self.owners) = (start, partners, owners);
        (self.x_build, self.y_build) = (x_build, y_build);
        self.moved = moved;
        self.builds = builds;
        Ok(())
    }
}

/// The periodic minimum image of a separation `dx` with |dx| < L (listed pairs, or pairs
/// of adjacent cells): the same value as dx − L·round(dx/L), with two compares.
#[inline(always)]
pub(crate) fn min_image(dx: f64, width: f64, half_width: f64) -> f64 {
    if dx > half_width {
        dx - width
    } else if dx < -half_width {
        dx + width
    } else {
        dx
    }
}

/// The candidate test, written once for one candidate (`f64`, the scalar build) and for
/// four (`F4`, the AVX2 build), so that both builds run the same IEEE operations in the
/// same order and list the same pairs: whether particle j at (`xj`, `yj`) is closer to
/// particle i at (`xi`, `yi`) than r_i + r_j + skin, with the minimum image when
/// `PERIODIC`. `ri` is r_i when `POLY` and the whole reach 2 r0 + skin otherwise (then `rj`
/// and `skin` are not read).
#[inline(always)]
fn near<T: Lanes, const POLY: bool, const PERIODIC: bool>(
    (xi, yi, ri): (T, T, T),
    (xj, yj, rj): (T, T, T),
    skin: T,
    width: f64,
) -> T::Mask {
    let mut dx = xj - xi;
    if PERIODIC {
        dx = dx.min_image(width);
    }
    let dy = yj - yi;
    let reach = if POLY { ri + rj + skin } else { ri };
    (dx * dx + dy * dy).less(reach * reach)
}

/// What one list build reads: the particles `p` as binned in `grid` (with `width` for
/// the minimum image and the `skin`), and which columns of the grid it lists.
#[derive(Debug, Clone, Copy)]
struct Job<'a> {
    grid: &'a CellGrid,
    p: &'a Particles,
    width: f64,
    skin: f64,
    /// Columns `cols.0..cols.1`.
    cols: (usize, usize),
}

/// Appends, for every particle in the job's columns in index order, the offset of its
/// partners in `partners` to `start`, its partners to `partners` and itself once per partner
/// to `owners`; with `simd`, by [`avx2::list_columns`] where the CPU has AVX2 (the same
/// list).
fn list_columns<const POLY: bool, const PERIODIC: bool>(
    job: Job<'_>,
    start: &mut Vec<u32>,
    partners: &mut Vec<u32>,
    owners: &mut Vec<u32>,
    simd: bool,
) {
    #[cfg(target_arch = "x86_64")]
    if simd && std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2; `build_with` checked that the grid binned `p.len()`
        // particles, and a grid's starts and cells come only from its own binning.
        unsafe { avx2::list_columns::<POLY, PERIODIC>(job, start, partners, owners) };
        return;
    }
    let _ = simd;
    list_columns_scalar::<POLY, PERIODIC>(job, start, partners, owners);
}

/// Most candidates one cell reserves room for at once in the scalar build.
const MOST_PER_CELL: usize = 1 << 16;

/// [`list_columns`] cell by cell, a candidate at a time: the baseline.
fn list_columns_scalar<const POLY: bool, const PERIODIC: bool>(
    job: Job<'_>,
    start: &mut Vec<u32>,
    partners: &mut Vec<u32>,
    owners: &mut Vec<u32>,
) {
    let Job {
        grid,
        p,
        width,
        skin,
        cols: (col_lo, col_hi),
    } = job;
    let n = p.len();
    let (x, y, r0) = (&p.x[..n], &p.y[..n], p.radius0);
    let radius = if POLY { &p.radius[..n] } else { &[][..] };
    for cx in col_lo..col_hi {
        for cy in 0..grid.rows {
            let c = cx * grid.rows + cy;
            let (lo, hi) = (grid.start[c] as usize, grid.start[c + 1] as usize);
            if lo == hi {
                // Most cells of a bed that has expanded upwards are empty.
                continue;
            }
            // Two contiguous ranges per particle (its cell and the one above; the right
            // column's three cells). Room for every candidate of the cell is reserved once,
            // so the loops below write through raw pointers without a capacity check; with
            // a few candidates per range, per-call bookkeeping (reserve, slicing, a
            // vectorised loop's prologue) had cost more than the candidates themselves.
            let (up_end, (r_lo, r_hi)) = grid.half_stencil(cx, cy);
            // Room for every candidate of the cell at once where that is modest (one
            // reserve per cell); in a crowded cell (a bed clamped into the top row) per
            // particle, as the cell's product could ask for more memory than exists.
            let most = (hi - lo).saturating_mul((up_end - lo) + (r_hi - r_lo));
            let per_cell = most <= MOST_PER_CELL;
            if per_cell {
                partners.reserve(most);
                owners.reserve(most);
            }
            start.reserve(hi - lo);
            let (mut pp, mut op) = (partners.as_mut_ptr(), owners.as_mut_ptr());
            let mut len = partners.len();
            debug_assert_eq!(len, owners.len());
            for i in lo..hi {
                if !per_cell {
                    let room = (up_end - i - 1) + (r_hi - r_lo);
                    // SAFETY: elements below `len` were written.
                    unsafe { partners.set_len(len) };
                    // SAFETY: likewise.
                    unsafe { owners.set_len(len) };
                    partners.reserve(room);
                    owners.reserve(room);
                    (pp, op) = (partners.as_mut_ptr(), owners.as_mut_ptr());
                }
                start.push(len as u32);
                // r_i, or the whole reach when monodisperse (see [`near`]).
                let ri = if POLY { radius[i] } else { 2.0 * r0 + skin };
                let probe = (x[i], y[i], ri);
                // Every candidate is written and the length advanced by whether it is
                // near: a branch on it would mispredict often (in a dense bed about half
                // the candidates are near).
                let mut candidate = |j: usize| {
                    // SAFETY: the grid's ranges hold particle indices (< n).
                    let xj = unsafe { *x.get_unchecked(j) };
                    // SAFETY: likewise.
                    let yj = unsafe { *y.get_unchecked(j) };
                    let rj = if POLY {
                        // SAFETY: likewise (`radius` has n entries when POLY).
                        unsafe { *radius.get_unchecked(j) }
                    } else {
                        0.0
                    };
                    let listed = near::<f64, POLY, PERIODIC>(probe, (xj, yj, rj), skin, width);
                    // SAFETY: room was reserved for every candidate visited: for the
                    // cell's `most` past the length at its start, or for this particle's
                    // past `len`.
                    unsafe { pp.wrapping_add(len).write(j as u32) };
                    // SAFETY: likewise.
                    unsafe { op.wrapping_add(len).write(i as u32) };
                    len += listed as usize;
                };
                for j in i + 1..up_end {
                    candidate(j);
                }
                for j in r_lo..r_hi {
                    candidate(j);
                }
            }
            // SAFETY: elements below `len` were written (each before `len` could pass it).
            unsafe { partners.set_len(len) };
            // SAFETY: likewise.
            unsafe { owners.set_len(len) };
        }
    }
}

/// The list build with AVX2: particle by particle (each particle's cell from
/// [`CellGrid::cell_sorted`], so empty cells cost nothing), four candidates per
/// comparison: the first four of the up range `k + 1..up_end`, then the right range in
/// fours, each group loaded contiguously with masked loads (the ranges are runs of
/// indices), tested by the scalar build's own [`near`] and packed to the front of the
/// output in lane order by one byte shuffle. The list is the scalar one, pair for pair,
/// for about a quarter fewer instructions: the walk over empty cells and the per-cell
/// bookkeeping go, and each particle's candidates take three fixed groups instead of two
/// loops of 0-5 trips. Room is reserved once per column, or checked per particle in a
/// column so crowded that the per-column bound would be large. The stencil is the grid's
/// own ([`CellGrid::half_stencil_unchecked`]), so both builds visit the same ranges.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::super::lanes::F4;
    use super::{near, CellGrid, Job};

    /// For each 4-bit mask, the `pshufb` control that moves the u32 lanes whose bit is set
    /// to the front, in lane order (the rest zeroed).
    static PACK: [[u8; 16]; 16] = {
        let mut table = [[0x80u8; 16]; 16];
        let mut m = 0;
        while m < 16 {
            let mut out = 0;
            let mut lane = 0;
            while lane < 4 {
                if m & (1 << lane) != 0 {
                    let mut b = 0;
                    while b < 4 {
                        table[m][4 * out + b] = (4 * lane + b) as u8;
                        b += 1;
                    }
                    out += 1;
                }
                lane += 1;
            }
            m += 1;
        }
        table
    };

    /// Set bits of each 4-bit mask (no `popcnt` needed beyond AVX2).
    static ONES: [u8; 16] = [0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4];

    /// One particle's fixed inputs to [`group`] and the arrays it reads.
    struct Probe {
        x: *const f64,
        y: *const f64,
        /// Null when monodisperse.
        radius: *const f64,
        xi: __m256d,
        yi: __m256d,
        /// r_i broadcast (POLY), or the whole reach 2 r0 + skin.
        reach: __m256d,
        skin: __m256d,
        owner: __m128i,
        width: f64,
    }

    /// Tests candidates `j0..j0 + count` (`count` ≤ 4) of one particle by [`near`] and
    /// appends the near ones at `*len`; writes four entries of `pp` and `op` from `*len`
    /// whatever the count.
    ///
    /// # Safety
    /// `j0..j0 + count` are particle indices; `pp`, `op` have room for four entries from
    /// `*len`.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn group<const POLY: bool, const PERIODIC: bool>(
        probe: &Probe,
        j0: usize,
        count: usize,
        pp: *mut u32,
        op: *mut u32,
        len: &mut usize,
    ) {
        let valid = _mm256_cmpgt_epi64(
            _mm256_set1_epi64x(count as i64),
            _mm256_set_epi64x(3, 2, 1, 0),
        );
        // Masked lanes are not read (no fault past the end) and load 0.
        // SAFETY: the lanes below `count` are particle indices (the caller's promise).
        let xj = unsafe { _mm256_maskload_pd(probe.x.wrapping_add(j0), valid) };
        // SAFETY: likewise.
        let yj = unsafe { _mm256_maskload_pd(probe.y.wrapping_add(j0), valid) };
        let rj = if POLY {
            // SAFETY: likewise (`radius` has n entries when POLY).
            unsafe { _mm256_maskload_pd(probe.radius.wrapping_add(j0), valid) }
        } else {
            _mm256_setzero_pd()
        };
        let i = (F4::new(probe.xi), F4::new(probe.yi), F4::new(probe.reach));
        let j = (F4::new(xj), F4::new(yj), F4::new(rj));
        let near = near::<F4, POLY, PERIODIC>(i, j, F4::new(probe.skin), probe.width);
        let m = _mm256_movemask_pd(_mm256_and_pd(near, _mm256_castsi256_pd(valid))) as usize;
        let j = _mm_add_epi32(_mm_set1_epi32(j0 as i32), _mm_set_epi32(3, 2, 1, 0));
        // SAFETY: m < 16, the table's length.
        let control = unsafe { _mm_loadu_si128(PACK.as_ptr().wrapping_add(m).cast()) };
        let packed = _mm_shuffle_epi8(j, control);
        // SAFETY: room for four entries from `*len` (the caller's promise).
        unsafe { _mm_storeu_si128(pp.wrapping_add(*len).cast(), packed) };
        // SAFETY: likewise.
        unsafe { _mm_storeu_si128(op.wrapping_add(*len).cast(), probe.owner) };
        // SAFETY: m < 16, the table's length.
        *len += unsafe { *ONES.get_unchecked(m) } as usize;
    }

    /// [`super::list_columns`] with AVX2.
    ///
    /// # Safety
    /// AVX2; `grid` is one binning's output for `p.len()` particles (whether `p` was then
    /// reordered by it matters for the list's use, not for memory safety).
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn list_columns<const POLY: bool, const PERIODIC: bool>(
        job: Job<'_>,
        start: &mut Vec<u32>,
        partners: &mut Vec<u32>,
        owners: &mut Vec<u32>,
    ) {
        let Job {
            grid,
            p,
            width,
            skin,
            cols: (col_lo, col_hi),
        } = job;
        let n = p.len();
        let rows = grid.rows;
        // Indices travel as u32 lanes (as in the list itself).
        assert!(n <= u32::MAX as usize && grid.cell_sorted.len() == n);
        assert!(grid.start.len() == grid.cols * rows + 1 && p.y.len() == n);
        assert!(!POLY || p.radius.len() == n);
        let mut probe = Probe {
            x: p.x.as_ptr(),
            y: p.y.as_ptr(),
            radius: if POLY {
                p.radius.as_ptr()
            } else {
                std::ptr::null()
            },
            xi: _mm256_setzero_pd(),
            yi: _mm256_setzero_pd(),
            reach: _mm256_set1_pd(2.0 * p.radius0 + skin),
            skin: _mm256_set1_pd(skin),
            owner: _mm_setzero_si128(),
            width,
        };
        for cx in col_lo..col_hi {
            let base = cx * rows;
            let (k0, k1) = (grid.start[base] as usize, grid.start[base + rows] as usize);
            let (q0, q1) = grid.right_of(cx).map_or((0, 0), |r| {
                let rb = r * rows;
                (grid.start[rb] as usize, grid.start[rb + rows] as usize)
            });
            // Each particle has fewer than k1 - k0 up and q1 - q0 right candidates, and a
            // group writes four entries past the last: room for the whole column at once
            // unless that is a lot (a crowded column checks room per particle instead).
            let room = (k1 - k0).saturating_mul(k1 - k0 + q1 - q0 + 4);
            start.reserve(k1 - k0);
            let col = Column {
                grid,
                cx,
                right_base: grid.right_of(cx).map(|r| r * rows),
                k0,
                k1,
            };
            if room <= MOST_PER_COLUMN {
                partners.reserve(room);
                owners.reserve(room);
                // SAFETY: AVX2; the grid is one binning's output for n particles, and room
                // is reserved for the column's candidates.
                unsafe {
                    column::<POLY, PERIODIC, false>(&col, &mut probe, start, partners, owners)
                };
            } else {
                // SAFETY: AVX2; the grid is one binning's output for n particles.
                unsafe {
                    column::<POLY, PERIODIC, true>(&col, &mut probe, start, partners, owners)
                };
            }
        }
    }

    /// Most entries reserved for one column at once.
    const MOST_PER_COLUMN: usize = 1 << 16;

    /// One column `cx` of the grid for [`column`]: the first cell of the column to its
    /// right (`CellGrid::right_of`; none at a wall), its particles `k0..k1`.
    struct Column<'a> {
        grid: &'a CellGrid,
        cx: usize,
        right_base: Option<usize>,
        k0: usize,
        k1: usize,
    }

    /// Lists the pairs of one column's particles. `CHECKED`: room is checked per particle;
    /// otherwise the caller reserved room for the column's candidates plus four.
    ///
    /// # Safety
    /// AVX2; `col` is a column of one binning's output for the particles `probe` reads;
    /// `start` has room for the column's starts.
    #[inline(always)]
    unsafe fn column<const POLY: bool, const PERIODIC: bool, const CHECKED: bool>(
        col: &Column,
        probe: &mut Probe,
        start: &mut Vec<u32>,
        partners: &mut Vec<u32>,
        owners: &mut Vec<u32>,
    ) {
        let &Column {
            grid,
            cx,
            right_base,
            k0,
            k1,
        } = col;
        let base = cx * grid.rows;
        let mut len = partners.len();
        debug_assert_eq!(len, owners.len());
        let (mut pp, mut op) = (partners.as_mut_ptr(), owners.as_mut_ptr());
        let mut cap = partners.capacity().min(owners.capacity());
        let sp = start.as_mut_ptr().wrapping_add(start.len());
        for k in k0..k1 {
            #[expect(
                clippy::multiple_unsafe_ops_per_block,
                reason = "one particle's loads and stores, under the one reason above"
            )]
            // SAFETY: k < n; the grid's cells and starts are in range, its ranges hold
            // particle indices; room was made for this particle's candidates plus four
            // (below, or by the caller for the whole column), and for the column's starts.
            unsafe {
                let c = *grid.cell_sorted.get_unchecked(k) as usize;
                let (up_end, (r_lo, r_hi)) = grid.half_stencil_unchecked(c, c - base, right_base);
                let (n_up, n_right) = (up_end - k - 1, r_hi - r_lo);
                if CHECKED {
                    let room = n_up + n_right + 4;
                    if cap - len < room {
                        partners.set_len(len);
                        owners.set_len(len);
                        partners.reserve(room);
                        owners.reserve(room);
                        (pp, op) = (partners.as_mut_ptr(), owners.as_mut_ptr());
                        cap = partners.capacity().min(owners.capacity());
                    }
                }
                *sp.add(k - k0) = len as u32;
                probe.xi = _mm256_set1_pd(*probe.x.add(k));
                probe.yi = _mm256_set1_pd(*probe.y.add(k));
                if POLY {
                    probe.reach = _mm256_set1_pd(*probe.radius.add(k));
                }
                probe.owner = _mm_set1_epi32(k as i32);
                let (pp, op, probe) = (pp, op, &*probe);
                let g = |j0: usize, count: usize, len: &mut usize| {
                    group::<POLY, PERIODIC>(probe, j0, count, pp, op, len)
                };
                g(k + 1, n_up.min(4), &mut len);
                let mut j = k + 5;
                while j < up_end {
                    g(j, (up_end - j).min(4), &mut len);
                    j += 4;
                }
                g(r_lo, n_right.min(4), &mut len);
                g(r_lo + 4, n_right.saturating_sub(4).min(4), &mut len);
                let mut j = r_lo + 8;
                while j < r_hi {
                    g(j, (r_hi - j).min(4), &mut len);
                    j += 4;
                }
            }
        }
        // SAFETY: entries below `len` and the column's starts were written.
        unsafe { partners.set_len(len) };
        // SAFETY: likewise.
        unsafe { owners.set_len(len) };
        // SAFETY: likewise.
        unsafe { start.set_len(start.len() + (k1 - k0)) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::reorder::Reorder;
    use rand::{Rng, SeedableRng};

    /// Every pair within contact + skin, by brute force with the minimum image.
    fn brute_force(p: &Particles, width: f64, skin: f64, periodic: bool) -> Vec<(u32, u32)> {
        let mut pairs = Vec::new();
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                let mut dx = p.x[j] - p.x[i];
                if periodic {
                    dx -= width * (dx / width).round();
                }
                let dy = p.y[j] - p.y[i];
                let reach = p.radius_of(i) + p.radius_of(j) + skin;
                if dx * dx + dy * dy < reach * reach {
                    pairs.push((p.id[i].min(p.id[j]), p.id[i].max(p.id[j])));
                }
            }
        }
        pairs.sort_unstable();
        pairs
    }

    /// A random polydisperse bed of `n` disks (diameters 0.75-1.25) over `width` × `height`,
    /// in no particular order.
    fn random_bed(rng: &mut impl Rng, n: usize, width: f64, height: f64) -> Particles {
        Particles {
            x: (0..n).map(|_| rng.gen::<f64>() * width).collect(),
            y: (0..n).map(|_| rng.gen::<f64>() * height).collect(),
            radius: (0..n)
                .map(|_| 0.5 * (0.75 + 0.5 * rng.gen::<f64>()))
                .collect(),
            id: (0..n as u32).collect(),
            radius0: 0.5,
            ..Default::default()
        }
    }

    /// [`random_bed`] binned on a grid of `cell` and reordered by it, as the engine leaves
    /// it before a list build.
    fn sorted_bed(
        rng: &mut impl Rng,
        n: usize,
        width: f64,
        height: f64,
        periodic: bool,
        cell: f64,
    ) -> (Particles, CellGrid) {
        let mut p = random_bed(rng, n, width, height);
        let mut grid = CellGrid::new(width, cell, periodic);
        grid.rebuild(&p.x, &p.y);
        let perm = grid.order.clone();
        p.permute(&mut Reorder::default().plan(&perm, &Pool::new(1)));
        (p, grid)
    }

    /// [`NeighbourList::build_with`] with the effects as values.
    #[allow(clippy::too_many_arguments)]
    fn build_any(
        list: &mut NeighbourList,
        grid: &CellGrid,
        p: &Particles,
        width: f64,
        pool: &Pool,
        cols: &[usize],
        poly: bool,
        periodic: bool,
    ) {
        match (poly, periodic) {
            (true, true) => list.build_with::<true, true>(grid, p, width, pool, cols),
            (true, false) => list.build_with::<true, false>(grid, p, width, pool, cols),
            (false, true) => list.build_with::<false, true>(grid, p, width, pool, cols),
            (false, false) => list.build_with::<false, false>(grid, p, width, pool, cols),
        }
    }

    #[test]
    fn the_list_holds_exactly_the_near_pairs_also_across_the_seam() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        for (periodic, width) in [(true, 7.3), (false, 7.3), (true, 2.6), (true, 40.0)] {
            let skin = 0.1;
            let (p, grid) = sorted_bed(&mut rng, 400, width, 4000.0 / width, periodic, 1.25 + skin);
            let mut list = NeighbourList::new(skin, false);
            let (pool, cols) = (Pool::new(1), [0, grid.cols]);
            build_any(&mut list, &grid, &p, width, &pool, &cols, true, periodic);
            let mut listed: Vec<(u32, u32)> = (0..p.len())
                .flat_map(|i| {
                    let (a, b) = (list.start[i] as usize, list.start[i + 1] as usize);
                    let id = &p.id;
                    list.partners[a..b]
                        .iter()
                        .map(move |&j| (id[i].min(id[j as usize]), id[i].max(id[j as usize])))
                })
                .collect();
            listed.sort_unstable();
            assert_eq!(list.owners.len(), list.partners.len());
            for i in 0..p.len() {
                let (a, b) = (list.start[i] as usize, list.start[i + 1] as usize);
                assert!(list.owners[a..b].iter().all(|&o| o as usize == i));
            }
            let expected = brute_force(&p, width, skin, periodic);
            assert!(!expected.is_empty());
            assert_eq!(listed, expected, "periodic = {periodic}, L = {width}");
        }
    }

    /// The AVX2 build lists the scalar build's pairs in the scalar build's order (so the
    /// trajectory does not depend on it), across the periodic seam, with walls, in a
    /// single-column box, on two threads, and in a crowded column (cells of hundreds,
    /// where the scalar build reserves per particle).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_build_gives_the_scalar_list_pair_for_pair() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: nothing to compare");
            return;
        }
        let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
        let cases = [
            (true, 7.3, 400, 4000.0),
            (false, 7.3, 400, 4000.0),
            (true, 2.6, 300, 100.0),
            (true, 40.0, 3000, 30.0),
            (false, 40.0, 3000, 30.0),
            // Most of the bed clamped into the top row of one column: a crowded column.
            (false, 3.0, 900, 1.0e4),
        ];
        for (periodic, width, n, height) in cases {
            let skin = 0.1;
            let (p, grid) = sorted_bed(&mut rng, n, width, height / width, periodic, 1.25 + skin);
            let mono = Particles {
                radius: Vec::new(),
                ..p.clone()
            };
            for threads in [1, 2] {
                let pool = Pool::new(threads);
                let cols = if threads == 1 || grid.cols < 2 {
                    vec![0, grid.cols]
                } else {
                    vec![0, grid.cols / 2, grid.cols]
                };
                let build = |simd: bool, poly: bool| {
                    let mut list = NeighbourList::new(skin, simd);
                    let q = if poly { &p } else { &mono };
                    build_any(&mut list, &grid, q, width, &pool, &cols, poly, periodic);
                    list
                };
                for poly in [true, false] {
                    let (fast, base) = (build(true, poly), build(false, poly));
                    let case =
                        format!("periodic {periodic}, L {width}, {threads} threads, poly {poly}");
                    assert!(!base.partners.is_empty(), "{case}");
                    assert_eq!(fast.start, base.start, "{case}");
                    assert_eq!(fast.partners, base.partners, "{case}");
                    assert_eq!(fast.owners, base.owners, "{case}");
                }
            }
        }
    }

    /// The AVX2 build against the scalar one on adversarial inputs: N = 0..=9 in tiny and
    /// small boxes (one column, two columns with walls, rows == 1), particles on cell
    /// borders and outside the box, NaN/±inf/huge coordinates and radii, splits with an
    /// empty first part, a list reused across builds, and the engine's sequence (grid on
    /// the pool, its order traded for the permutation, particles permuted, list built).
    /// (From a review of the AVX2 build; it caught the mutants tried there.)
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_build_matches_the_scalar_one_on_edge_cases() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: nothing to compare");
            return;
        }
        let (skin, cell) = (0.1, 1.35);
        let pools = [Pool::new(1), Pool::new(2)];
        let mut reused = NeighbourList::new(skin, true);
        let check = |p: &Particles,
                     grid: &CellGrid,
                     width: f64,
                     periodic: bool,
                     reused: &mut NeighbourList| {
            let n = p.len();
            for c in 0..grid.cols * grid.rows {
                let (a, b) = (grid.start[c] as usize, grid.start[c + 1] as usize);
                assert!(grid.cell_sorted[a..b].iter().all(|&s| s as usize == c));
            }
            assert_eq!(grid.cell_sorted.len(), n);
            let mono = Particles {
                radius: Vec::new(),
                ..p.clone()
            };
            let cols = grid.cols;
            for split in [vec![0, cols], vec![0, cols / 2, cols], vec![0, 0, cols]] {
                let pool = &pools[split.len() - 2];
                for poly in [true, false] {
                    let q = if poly { p } else { &mono };
                    let build = |list: &mut NeighbourList| {
                        build_any(list, grid, q, width, pool, &split, poly, periodic)
                    };
                    let mut fast = NeighbourList::new(skin, true);
                    let mut base = NeighbourList::new(skin, false);
                    build(&mut fast);
                    build(&mut base);
                    build(reused);
                    let case =
                        format!("n {n}, L {width}, periodic {periodic}, {split:?}, poly {poly}");
                    assert_eq!(base.start.len(), n + 1, "{case}");
                    for list in [&fast, &*reused] {
                        assert_eq!(list.start, base.start, "{case}");
                        assert_eq!(list.partners, base.partners, "{case}");
                        assert_eq!(list.owners, base.owners, "{case}");
                    }
                }
            }
        };
        let mut rng = rand_pcg::Pcg64::seed_from_u64(17);
        let bad = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300, -0.0];
        for width in [0.5, 1.4, 2.7, 4.05, 7.3] {
            for periodic in [false, true] {
                for n in 0..=9 {
                    for height in [0.0, 1.0, 30.0] {
                        let mut p = random_bed(&mut rng, n, width, height);
                        let mut grid = CellGrid::new(width, cell, periodic);
                        let cw = width / grid.cols as f64;
                        for i in 0..n {
                            match rng.gen_range(0..8) {
                                // On a cell border, or just outside the box.
                                0 => p.x[i] = cw * rng.gen_range(0..=grid.cols) as f64,
                                1 => p.y[i] = cell * rng.gen_range(0..4) as f64,
                                2 => p.x[i] = if rng.gen() { -0.2 } else { width + 0.2 },
                                3 if height > 0.0 => {
                                    let v = bad[rng.gen_range(0..bad.len())];
                                    match rng.gen_range(0..3) {
                                        0 => p.x[i] = v,
                                        1 => p.y[i] = v,
                                        _ => p.radius[i] = v,
                                    }
                                }
                                _ => {}
                            }
                        }
                        grid.rebuild(&p.x, &p.y);
                        let perm = grid.order.clone();
                        p.permute(&mut Reorder::default().plan(&perm, &pools[0]));
                        check(&p, &grid, width, periodic, &mut reused);
                    }
                }
            }
        }
        // The engine's sequence on two threads: a parallel sort (the particles in a previous
        // grid's order, moved a little) and its serial fallback (out of order).
        let (width, n) = (300.0, 9000);
        for periodic in [false, true] {
            let mut p = random_bed(&mut rng, n, width, 60.0);
            let mut grid = CellGrid::new(width, cell, periodic);
            grid.sort_on_pool_from(2048);
            let (mut perm, mut reorder) = (Vec::new(), Reorder::default());
            let mut parallel = false;
            for round in 0..3 {
                grid.rebuild_with(&p.x, &p.y, &pools[1]);
                parallel |= grid.sorted_in_parallel;
                std::mem::swap(&mut perm, &mut grid.order);
                p.permute(&mut reorder.plan(&perm, &pools[1]));
                check(&p, &grid, width, periodic, &mut reused);
                for i in 0..n {
                    p.x[i] =
                        (p.x[i] + (rng.gen::<f64>() - 0.5) * 0.3).clamp(0.0, width * (1.0 - 1e-12));
                    p.y[i] += (rng.gen::<f64>() - 0.5) * 0.3;
                }
                if round == 1 {
                    let reversed: Vec<u32> = (0..n as u32).rev().collect();
                    p.permute(&mut reorder.plan(&reversed, &pools[1]));
                }
            }
            assert!(parallel, "the grid never sorted on the pool");
        }
    }

    /// A grid binned from other particles than the list is built from is refused (the
    /// builds read particles at the grid's indices unchecked).
    #[test]
    #[should_panic(expected = "another number of particles")]
    fn a_grid_of_other_particles_is_refused() {
        let n = 600;
        let p = Particles {
            x: (0..n).map(|i| (i % 20) as f64).collect(),
            y: (0..n).map(|i| (i / 20) as f64).collect(),
            id: (0..n as u32).collect(),
            radius0: 0.5,
            ..Default::default()
        };
        let mut grid = CellGrid::new(20.0, 1.1, false);
        grid.rebuild(&p.x, &p.y);
        let fewer = Particles {
            x: p.x[..300].to_vec(),
            y: p.y[..300].to_vec(),
            id: p.id[..300].to_vec(),
            ..p.clone()
        };
        NeighbourList::new(0.1, false).build::<false, false>(&grid, &fewer, 20.0);
    }

    /// Each build keeps the positions it was made at, on one thread and on two (where each
    /// thread copies its own columns).
    #[test]
    fn builds_keep_their_positions() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(23);
        for (periodic, width) in [(true, 40.0), (false, 40.0), (true, 7.3)] {
            let skin = 0.1;
            let mut p = random_bed(&mut rng, 3001, width, 30.0);
            p.y[1000] = 3000.0 + 1.0 / 3.0;
            let mut grid = CellGrid::new(width, 1.25 + skin, periodic);
            grid.rebuild(&p.x, &p.y);
            let perm = grid.order.clone();
            p.permute(&mut Reorder::default().plan(&perm, &Pool::new(1)));
            for threads in [1, 2] {
                let pool = Pool::new(threads);
                let cols = if threads == 1 {
                    vec![0, grid.cols]
                } else {
                    vec![0, grid.cols / 2, grid.cols]
                };
                let mut list = NeighbourList::new(skin, false);
                build_any(&mut list, &grid, &p, width, &pool, &cols, true, periodic);
                assert_eq!(list.x_build, p.x, "{threads} threads");
                assert_eq!(list.y_build, p.y, "{threads} threads");
            }
        }
    }
}
