//! Neighbour search in O(N): a cell list built by counting sort, from which the
//! [`super::neighbours::NeighbourList`] is made.
//!
//! Cells are at least one largest diameter (plus the skin) wide, so every near pair lies in the same or
//! an adjacent cell; each pair is visited once through a half stencil (same cell, the cell
//! above, and the three cells of the next column: two contiguous index ranges, see
//! [`CellGrid::half_stencil`]).
//! Cells are numbered column by column (c = cx · rows + cy): the bed is much wider than it is
//! high, so partners sit a column (a few tens of particles) apart in memory whatever N is,
//! and a range of whole columns is a vertical strip that one thread can own. Periodic sides wrap the stencil's columns; a box narrower
//! than three cells uses a single column, whose pairs the minimum image resolves.
//! Rows span the current height of the packing; a particle flung far above the others is
//! clamped into the top row, which keeps the grid O(N) and stays correct (just slower).

use std::sync::Mutex;

use crossbeam::utils::CachePadded;

use super::par::{Pool, Raw};

/// `v` clamped into [0, top] (`top` ≥ 0); a NaN gives 0, as `v.max(0.0).min(top)` would.
#[inline(always)]
fn clamp_cell(v: f64, top: f64) -> f64 {
    let v = if v > 0.0 { v } else { 0.0 };
    if v < top {
        v
    } else {
        top
    }
}

/// [`y_range`] compiled for AVX2 where the machine has it (the same comparisons, so the
/// same result), four lanes per instruction.
fn y_range_on(y: &[f64], avx2: bool) -> (f64, f64) {
    /// The four lanes of [`y_range`] as one register each for the least and the greatest:
    /// `vminpd(a, b)` is `a < b ? a : b` and `vmaxpd(a, b)` is `a > b ? a : b`, the scalar
    /// code's selects lane for lane (a NaN in `a` keeps `b`). (Left to the compiler, this
    /// loop came out as pairs of shuffles and blends.)
    ///
    /// # Safety
    /// The machine has AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn y_range_avx2(y: &[f64]) -> (f64, f64) {
        use std::arch::x86_64::*;
        let chunks = y.chunks_exact(4);
        let tail = chunks.remainder();
        let (mut lo, mut hi) = (
            _mm256_set1_pd(f64::INFINITY),
            _mm256_set1_pd(f64::NEG_INFINITY),
        );
        for c in chunks {
            // SAFETY: a chunk holds four f64.
            let v = unsafe { _mm256_loadu_pd(c.as_ptr()) };
            lo = _mm256_min_pd(v, lo);
            hi = _mm256_max_pd(v, hi);
        }
        let (mut l, mut h) = ([0.0; 4], [0.0; 4]);
        // SAFETY: four f64 fit each array.
        unsafe { _mm256_storeu_pd(l.as_mut_ptr(), lo) };
        // SAFETY: likewise.
        unsafe { _mm256_storeu_pd(h.as_mut_ptr(), hi) };
        fold_lanes(l, h, tail)
    }
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` only if the machine has it (`has_avx2`).
        return unsafe { y_range_avx2(y) };
    }
    let _ = avx2;
    y_range(y)
}

/// The least and greatest of `y`, NaNs skipped (as `f64::min`/`max` would), in four lanes
/// of compare-and-select, which vectorise (a fold of `f64::min` does not).
#[inline(always)]
fn y_range(y: &[f64]) -> (f64, f64) {
    let mut lo = [f64::INFINITY; 4];
    let mut hi = [f64::NEG_INFINITY; 4];
    let chunks = y.chunks_exact(4);
    let tail = chunks.remainder();
    for c in chunks {
        for k in 0..4 {
            lo[k] = if c[k] < lo[k] { c[k] } else { lo[k] };
            hi[k] = if c[k] > hi[k] { c[k] } else { hi[k] };
        }
    }
    fold_lanes(lo, hi, tail)
}

/// The end of [`y_range`]: the tail into lane 0, then the lanes folded.
#[inline(always)]
fn fold_lanes(mut lo: [f64; 4], mut hi: [f64; 4], tail: &[f64]) -> (f64, f64) {
    for &v in tail {
        lo[0] = if v < lo[0] { v } else { lo[0] };
        hi[0] = if v > hi[0] { v } else { hi[0] };
    }
    let lo = lo
        .iter()
        .fold(f64::INFINITY, |a, &b| if b < a { b } else { a });
    let hi = hi
        .iter()
        .fold(f64::NEG_INFINITY, |a, &b| if b > a { b } else { a });
    (lo, hi)
}

/// Whether this machine has AVX2 (never off x86-64).
fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx2");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Most columns of a grid: far above any scene's (10⁷ d0 of width, cells at least d0
/// wide), and low enough that cols · rows stays below 2³² for the u32 cell numbers (rows
/// are capped to fit in `CellGrid::number`) and both below 2³¹ for the binning's i32
/// truncation.
const MAX_COLS: usize = 1 << 24;

/// Fewest particles per thread for which the binning runs on the pool. The serial sort
/// (AVX2 binning, unchecked counting sort) takes about 3 ns per particle, so below this
/// the two fork-joins and the merging of the pieces cost more than a second thread saves
/// (10⁴ particles: 27-35 µs serial against 33-42 on two threads; 10⁵: 375-409 against
/// 309-404; `cargo run --release -p sim-node --example grid_sort -- N`).
const MIN_PER_THREAD: usize = 16_384;

/// One thread's part of a parallel binning: its particles' cells lie in `lo..=hi`; `hist`
/// counts them per cell from `lo`, `cursor` is where the next of them goes in `order`.
#[derive(Debug, Default)]
struct Piece {
    lo: u32,
    hi: u32,
    hist: Vec<u32>,
    cursor: Vec<u32>,
}

impl Piece {
    /// How many of this piece's particles are in cell `c`.
    #[inline]
    fn count(&self, c: u32) -> u32 {
        if c >= self.lo && c <= self.hi {
            self.hist[(c - self.lo) as usize]
        } else {
            0
        }
    }
}

/// The cell numbering of one rebuild: c = cx · rows + cy, clamped into the grid.
#[derive(Debug, Clone, Copy)]
struct Numbering {
    col_width_inv: f64,
    row_height_inv: f64,
    y_origin: f64,
    rows: u32,
    cmax: f64,
    rmax: f64,
}

impl Numbering {
    /// The cells of particles `x, y` into `out`, and the least and greatest of them (the
    /// parallel sort's ranges; `(u32::MAX, 0)` for none), with AVX2 if `avx2` (same cells:
    /// integer results, and the float steps are the same operations).
    #[inline]
    fn bin(&self, x: &[f64], y: &[f64], out: &mut [u32], avx2: bool) -> (u32, u32) {
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: `avx2` only if the machine has it (`has_avx2`).
            return unsafe { self.bin_avx2(x, y, out) };
        }
        let _ = avx2;
        self.bin_body(x, y, out)
    }

    /// [`Numbering::bin`] compiled for AVX2: four particles per instruction instead of
    /// the baseline's two, and unsigned minimum and maximum in one instruction each (SSE2
    /// emulates them in four).
    ///
    /// # Safety
    /// The machine has AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn bin_avx2(&self, x: &[f64], y: &[f64], out: &mut [u32]) -> (u32, u32) {
        self.bin_body(x, y, out)
    }

    /// The loop of [`Numbering::bin`], which vectorises.
    #[inline(always)]
    fn bin_body(&self, x: &[f64], y: &[f64], out: &mut [u32]) -> (u32, u32) {
        let n = out.len();
        let (x, y) = (&x[..n], &y[..n]);
        let Numbering {
            col_width_inv: cw,
            row_height_inv: rh,
            y_origin: y0,
            rows,
            cmax,
            rmax,
        } = *self;
        let (mut lo, mut hi) = (u32::MAX, 0);
        for i in 0..n {
            // Clamped as floats by compare-and-select (a NaN fails `>` and becomes 0, so a
            // bad value cannot index out of range; and unlike `f64::max`, this maps to one
            // instruction), then a plain truncation, not Rust's saturating cast, whose
            // checks cost more than the rest of the binning.
            let fx = clamp_cell(x[i] * cw, cmax);
            let fy = clamp_cell((y[i] - y0) * rh, rmax);
            // SAFETY: fx, fy are finite, in [0, cols - 1] and [0, rows - 1], and a grid
            // has fewer than 2³¹ columns and rows, and fewer than 2³² cells (`MAX_COLS`,
            // checked and capped in `number`). Truncated to i32, not u32: x86 converts
            // f64 to i32 in one instruction, four at a time with AVX2, but has no such
            // conversion to u32, so only this way does the loop vectorise.
            let cx = unsafe { fx.to_int_unchecked::<i32>() };
            // SAFETY: likewise.
            let cy = unsafe { fy.to_int_unchecked::<i32>() };
            let c = cx as u32 * rows + cy as u32;
            out[i] = c;
            lo = lo.min(c);
            hi = hi.max(c);
        }
        (lo, hi)
    }
}

/// The half stencil of cell c = (cx, cy) in a grid of `rows` rows whose column to the
/// right of cx starts at cell `right_base`, reading cell starts through `at` (see
/// [`CellGrid::half_stencil`]).
#[inline(always)]
fn stencil(
    rows: usize,
    c: usize,
    cy: usize,
    right_base: Option<usize>,
    at: impl Fn(usize) -> usize,
) -> (usize, (usize, usize)) {
    let up_end = at(if cy + 1 < rows { c + 2 } else { c + 1 });
    let right = match right_base {
        Some(base) => {
            let lo = base + cy.saturating_sub(1);
            let hi = base + (cy + 1).min(rows - 1) + 1;
            (at(lo), at(hi))
        }
        None => (0, 0),
    };
    (up_end, right)
}

#[derive(Debug, Default)]
pub struct CellGrid {
    pub cols: usize,
    pub rows: usize,
    col_width_inv: f64,
    row_height_inv: f64,
    periodic: bool,
    /// Cell of each particle (scratch).
    cell_of: Vec<u32>,
    /// `start[c]..start[c + 1]` indexes `order` for cell c. Crate-visible only, as are
    /// `order` and `cell_sorted`: the list build trusts them to be one binning's output
    /// (its unchecked and SIMD loads rely on that), so no code outside may edit them.
    pub(crate) start: Vec<u32>,
    /// Particle indices sorted by cell.
    pub(crate) order: Vec<u32>,
    /// The cell of the particle at each sorted position (`cell_sorted[k]` is the cell of
    /// `order[k]`): the list build walks particles rather than cells, which skips the
    /// empty cells of an expanded bed without a branch per cell.
    pub(crate) cell_sorted: Vec<u32>,
    /// Running write position per cell during the scatter (scratch).
    cursor: Vec<u32>,
    /// Per-thread parts of a parallel binning (scratch), each in its own cache lines.
    pieces: Vec<CachePadded<Mutex<Piece>>>,
    /// Whether the last [`CellGrid::rebuild_with`] sorted on the pool (a diagnostic).
    pub sorted_in_parallel: bool,
    /// Whether the binning uses AVX2 (where the machine has it; see [`CellGrid::set_simd`]).
    avx2: bool,
    /// [`MIN_PER_THREAD`], lowered by tests to sort small sets on the pool.
    min_per_thread: usize,
}

impl CellGrid {
    /// A grid for pairs closer than `cell`: the cells are at least that wide and high.
    pub fn new(width: f64, cell: f64, periodic: bool) -> CellGrid {
        let d_max = cell;
        let mut cols = ((width / d_max).floor() as usize).clamp(1, MAX_COLS);
        if periodic && cols < 3 {
            cols = 1;
        }
        CellGrid {
            cols,
            rows: 1,
            col_width_inv: cols as f64 / width,
            row_height_inv: 1.0 / d_max,
            periodic,
            avx2: has_avx2(),
            min_per_thread: MIN_PER_THREAD,
            ..Default::default()
        }
    }

    /// With `false`, bins with the baseline instructions even on an AVX2 machine (as
    /// [`super::SimOptions::simd`] asks of every pass); the cells are the same either way.
    pub fn set_simd(&mut self, simd: bool) {
        self.avx2 = simd && has_avx2();
    }

    /// Sorts on the pool from `per_thread` particles per thread (tests: small sets).
    #[cfg(test)]
    pub(crate) fn sort_on_pool_from(&mut self, per_thread: usize) {
        self.min_per_thread = per_thread.max(1);
    }

    /// Bins `x, y` into cells (counting sort); O(N), no allocation after the first call.
    pub fn rebuild(&mut self, x: &[f64], y: &[f64]) {
        let numbering = self.number(y);
        let n = x.len();
        self.cell_of.resize(n, 0);
        numbering.bin(x, y, &mut self.cell_of[..n], self.avx2);
        self.sort_by_cell();
    }

    /// [`CellGrid::rebuild`] on the pool, with the same result. The particles are still in
    /// the order of the last rebuild, so each thread's equal share of them lies in a range
    /// of cells that overlaps only its neighbours' (a particle moves less than a cell
    /// between rebuilds). Each thread bins its share and counts it over its own range of
    /// cells; then each sums the counts over its cells into `start` and places its
    /// particles, those of the thread before coming first in a shared cell (as in the
    /// serial counting sort, which orders every cell by index). If the ranges overlap
    /// otherwise (the first rebuild, or after a particle jumped), the cells binned in
    /// parallel are sorted on one thread.
    pub fn rebuild_with(&mut self, x: &[f64], y: &[f64], pool: &Pool) {
        let n = x.len();
        let threads = (n / self.min_per_thread.max(1)).clamp(1, pool.threads());
        self.sorted_in_parallel = false;
        if threads == 1 {
            self.rebuild(x, y);
            return;
        }
        let numbering = self.number(y);
        let cells = self.cols * self.rows;
        while self.pieces.len() < threads {
            self.pieces.push(CachePadded::new(Mutex::default()));
        }
        self.cell_of.resize(n, 0);
        self.order.resize(n, 0);
        self.cell_sorted.resize(n, 0);
        // Every entry of `start` is written below.
        self.start.resize(cells + 1, 0);
        let share = |t: usize| (t * n / threads, (t + 1) * n / threads);
        let pieces = &self.pieces[..threads];
        let cell_of = Raw::new(&mut self.cell_of);
        let avx2 = self.avx2;
        pool.run(&|t| {
            if t < threads {
                let (a, b) = share(t);
                // SAFETY: thread t alone writes the cells of its share.
                let out = unsafe { cell_of.part(a, b) };
                let (lo, hi) = numbering.bin(&x[a..b], &y[a..b], out, avx2);
                let mut piece = pieces[t].lock().expect("no panic while binning");
                let piece = &mut *piece;
                piece.lo = lo;
                piece.hi = hi;
                piece.hist.clear();
                piece.hist.resize((hi - lo) as usize + 1, 0);
                let hist = &mut piece.hist[..];
                for &c in out.iter() {
                    // SAFETY: lo ≤ c ≤ hi, and `hist` has hi − lo + 1 entries.
                    unsafe { *hist.get_unchecked_mut((c - lo) as usize) += 1 };
                }
            }
        });
        let guards: Vec<_> = pieces
            .iter()
            .map(|p| p.lock().expect("no panic while binning"))
            .collect();
        let view: Vec<&Piece> = guards.iter().map(|g| &**g).collect();
        // Only neighbours' ranges overlap, in order: then a cell holds particles of at
        // most two threads, t and t + 1.
        let ordered = (0..threads - 1).all(|t| {
            let (p, q) = (view[t], view[t + 1]);
            p.lo <= q.lo && p.hi <= q.hi && (t + 2 >= threads || p.hi < view[t + 2].lo)
        });
        if !ordered {
            drop(guards);
            self.sort_by_cell();
            return;
        }
        // Thread t sums the counts of cells `from[t]..from[t + 1]`, starting from the number
        // of particles in cells below `from[t]`: all of the threads before t − 1, and those
        // of t − 1 below its overlap with t.
        let from: Vec<u32> = (0..=threads)
            .map(|t| match t {
                0 => 0,
                t if t == threads => cells as u32,
                t => view[t].lo,
            })
            .collect();
        let offset: Vec<u32> = (0..threads)
            .map(|t| {
                if t == 0 {
                    return 0;
                }
                let (a, _) = share(t - 1);
                let before = view[t - 1];
                let above: u32 = (view[t].lo..=before.hi).map(|c| before.count(c)).sum();
                (share(t - 1).1 - a) as u32 + a as u32 - above
            })
            .collect();
        drop(view);
        let mut guards = guards;
        // Cursors go to separate arrays: the counts are read by the neighbours meanwhile.
        // Taken out of the pieces for the job, which reads the rest of every piece.
        let mut cursor_bufs: Vec<Vec<u32>> = guards
            .iter_mut()
            .map(|g| {
                let mut c = std::mem::take(&mut g.cursor);
                c.clear();
                c.resize(g.hist.len(), 0);
                c
            })
            .collect();
        let cursors: Vec<Raw<u32>> = cursor_bufs.iter_mut().map(|c| Raw::new(c)).collect();
        let view: Vec<&Piece> = guards.iter().map(|g| &**g).collect();
        let (start, order) = (Raw::new(&mut self.start), Raw::new(&mut self.order));
        let sorted = Raw::new(&mut self.cell_sorted);
        let cell_of = &self.cell_of;
        pool.run(&|t| {
            if t < threads {
                let me = view[t];
                let prev = if t > 0 { Some(view[t - 1]) } else { None };
                let next = view.get(t + 1).copied();
                // SAFETY: thread t alone writes `start` over its cells (`from` rises to the
                // cell count), its own cursors and the slots of `order` that its cursors
                // pass through.
                let starts = unsafe { start.part(from[t] as usize, from[t + 1] as usize) };
                // SAFETY: as above; its cursors have one entry per cell of its range.
                let cursor = unsafe { cursors[t].part(0, me.hist.len()) };
                let (f0, f1) = (from[t], from[t + 1]);
                let mut running = offset[t];
                // Cells f0..f1 get their start, cells me.lo..=me.hi this thread's cursor.
                // In order: cells below its range (thread 0 only; empty), its range while
                // the previous thread's overlaps it, its range alone (the long stretch, a
                // tight loop), its range where the next thread's overlaps it (cursors
                // only), and cells above its range (the last thread only; empty).
                let lo = me.lo.max(f0);
                for c in f0..lo.min(f1) {
                    starts[(c - f0) as usize] = running;
                }
                let shared_end = prev.map_or(lo, |p| (p.hi + 1).clamp(lo, f1));
                for c in lo..shared_end {
                    starts[(c - f0) as usize] = running;
                    let before = prev.map_or(0, |p| p.count(c));
                    // Thread t − 1's particles of this cell come first.
                    cursor[(c - me.lo) as usize] = running + before;
                    running += before + me.count(c);
                }
                let alone_end = (me.hi + 1).min(f1).max(shared_end);
                for c in shared_end..alone_end {
                    let k = (c - me.lo) as usize;
                    starts[(c - f0) as usize] = running;
                    cursor[k] = running;
                    running += me.hist[k];
                }
                for c in alone_end.max(f1)..me.hi + 1 {
                    cursor[(c - me.lo) as usize] = running;
                    running += me.count(c) + next.map_or(0, |q| q.count(c));
                }
                for c in alone_end.max(lo)..f1 {
                    starts[(c - f0) as usize] = running;
                }
                let (a, b) = share(t);
                for (i, &c) in (a..b).zip(&cell_of[a..b]) {
                    #[expect(
                        clippy::multiple_unsafe_ops_per_block,
                        reason = "one particle's slot, under the one reason above"
                    )]
                    // SAFETY: me.lo ≤ c ≤ me.hi (its share's range), and `cursor` has an
                    // entry per cell of that range; the cursors of all threads pass through
                    // disjoint slots of `order`, all below n.
                    unsafe {
                        let k = cursor.get_unchecked_mut((c - me.lo) as usize);
                        order.set(*k as usize, i as u32);
                        sorted.set(*k as usize, c);
                        *k += 1;
                    }
                }
            }
        });
        drop(view);
        for (g, c) in guards.iter_mut().zip(cursor_bufs) {
            g.cursor = c;
        }
        self.start[cells] = n as u32;
        self.sorted_in_parallel = true;
    }

    /// The numbering of a rebuild: rows span the packing's height `y` (within limits).
    fn number(&mut self, y: &[f64]) -> Numbering {
        let n = y.len();
        let (mut lo, mut hi) = y_range_on(y, self.avx2);
        if !(lo.is_finite() && hi.is_finite()) {
            lo = 0.0;
            hi = 0.0;
        }
        // `cols` is public: checked here, at every build, rather than trusted.
        assert!(
            (1..=MAX_COLS).contains(&self.cols),
            "a grid has 1 to {MAX_COLS} columns, not {}",
            self.cols
        );
        // cols · rows < 2³² (u32 cell numbers) and rows < 2³¹ (the i32 truncation).
        let max_rows = (2 * n / self.cols + 8).min((u32::MAX as usize - 1) / self.cols);
        // Saturating: a span that overflows (a particle at 1e300 m) clamps to the top row.
        let span = ((hi - lo) * self.row_height_inv) as usize;
        self.rows = span.saturating_add(1).clamp(1, max_rows);
        Numbering {
            col_width_inv: self.col_width_inv,
            row_height_inv: self.row_height_inv,
            y_origin: lo,
            rows: self.rows as u32,
            cmax: (self.cols - 1) as f64,
            rmax: (self.rows - 1) as f64,
        }
    }

    /// The counting sort of `cell_of` into `start` and `order`, on one thread.
    fn sort_by_cell(&mut self) {
        let n = self.cell_of.len();
        let cells = self.cols * self.rows;
        self.start.clear();
        self.start.resize(cells + 1, 0);
        let cell_of = &self.cell_of[..n];
        // Every cell is below `cells` (`Numbering::bin` clamps both coordinates into the
        // grid): checked once here, so that the loops below index without bounds checks.
        debug_assert!(cell_of.iter().all(|&c| (c as usize) < cells));
        let start = &mut self.start[..cells + 1];
        for &c in cell_of {
            // SAFETY: c < cells, so c + 1 ≤ cells indexes `start`.
            unsafe { *start.get_unchecked_mut(c as usize + 1) += 1 };
        }
        // The running sum in a register: `start[c + 1] += start[c]` would chain every cell
        // through a store and a load of the one before.
        let mut running = 0;
        for s in &mut start[1..] {
            running += *s;
            *s = running;
        }
        self.order.resize(n, 0);
        self.cell_sorted.resize(n, 0);
        self.cursor.clear();
        self.cursor.extend_from_slice(&start[..cells]);
        let (order, sorted, cursor) = (
            &mut self.order[..n],
            &mut self.cell_sorted[..n],
            &mut self.cursor[..cells],
        );
        for (i, &c) in cell_of.iter().enumerate() {
            #[expect(
                clippy::multiple_unsafe_ops_per_block,
                reason = "one particle's slot, under the one reason above"
            )]
            // SAFETY: c < cells; cursor[c] starts at the number of particles in cells below
            // c and passes through exactly the count of cell c, so k < start[c + 1] ≤ n.
            unsafe {
                let slot = cursor.get_unchecked_mut(c as usize);
                let k = *slot as usize;
                *order.get_unchecked_mut(k) = i as u32;
                *sorted.get_unchecked_mut(k) = c;
                *slot += 1;
            }
        }
    }

    /// The column to the right of column `cx` in the half stencil: `cx + 1`, column 0 across
    /// the periodic seam, none at a wall or in a single-column box.
    #[inline]
    pub(crate) fn right_of(&self, cx: usize) -> Option<usize> {
        if cx + 1 < self.cols {
            Some(cx + 1)
        } else if self.periodic && self.cols > 1 {
            Some(0)
        } else {
            None
        }
    }

    /// The half stencil of cell (cx, cy) as two ranges of particle indices: the cell itself
    /// and the one above it, which follow each other in the numbering (`start[c]..up_end`),
    /// and the three cells of the right column at rows cy − 1..=cy + 1, which do too
    /// (`right`, empty without a right column). Each unordered pair of adjacent cells is in
    /// exactly one cell's stencil, and the order is the cell-by-cell order of the stencil.
    #[inline]
    pub fn half_stencil(&self, cx: usize, cy: usize) -> (usize, (usize, usize)) {
        let rows = self.rows;
        let right_base = self.right_of(cx).map(|r| r * rows);
        stencil(rows, cx * rows + cy, cy, right_base, |c| {
            self.start[c] as usize
        })
    }

    /// [`CellGrid::half_stencil`] of cell `c` (row `cy`) without bounds checks, given the
    /// first cell of the column to the right (`right_of(cx)` times `rows`), which the
    /// caller finds once per column: for the list build's loop over a column's particles.
    ///
    /// # Safety
    /// `c` is cell (cx, cy) of this grid, `right_base` as said, and the grid has been
    /// rebuilt (so `start` has an entry per cell and one past the last).
    #[inline(always)]
    pub(crate) unsafe fn half_stencil_unchecked(
        &self,
        c: usize,
        cy: usize,
        right_base: Option<usize>,
    ) -> (usize, (usize, usize)) {
        debug_assert!(cy < self.rows && c % self.rows == cy && c < self.cols * self.rows);
        // SAFETY: every index the stencil reads is a cell of the grid or one past the last.
        stencil(self.rows, c, cy, right_base, |k| unsafe {
            *self.start.get_unchecked(k) as usize
        })
    }

    /// First particle index of column `cx` (`cx == cols` gives N).
    #[inline]
    pub fn column_start(&self, cx: usize) -> usize {
        self.start[cx * self.rows] as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The AVX2 binning (where the machine has it) gives the baseline's cells, order and
    /// starts, for ordinary positions mixed with NaN, ±inf, ±0 and huge values, with walls
    /// and periodic sides, from no particle to many.
    #[test]
    fn the_avx2_binning_equals_the_baseline_one() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
        let odd = [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            0.0,
            -0.0,
            1e300,
            -1e300,
        ];
        for periodic in [false, true] {
            for n in [0usize, 1, 2, 3, 5, 8, 1000, 4099] {
                let pick = |rng: &mut rand_pcg::Pcg64, scale: f64| {
                    if rng.gen::<f64>() < 0.05 {
                        odd[rng.gen_range(0..odd.len())]
                    } else {
                        rng.gen::<f64>() * scale
                    }
                };
                let x: Vec<f64> = (0..n).map(|_| pick(&mut rng, 100.0)).collect();
                let y: Vec<f64> = (0..n).map(|_| pick(&mut rng, 30.0)).collect();
                let mut base = CellGrid::new(100.0, 1.3, periodic);
                base.set_simd(false);
                base.rebuild(&x, &y);
                let mut fast = CellGrid::new(100.0, 1.3, periodic);
                fast.rebuild(&x, &y);
                assert_eq!(fast.rows, base.rows, "n {n}");
                assert_eq!(fast.start, base.start, "n {n}");
                assert_eq!(fast.order, base.order, "n {n}");
                assert_eq!(fast.cell_sorted, base.cell_sorted, "n {n}");
            }
        }
    }

    /// A grid whose public column count was set beyond the cell numbering's range is
    /// refused at the next build instead of binning into wrapped cell numbers.
    #[test]
    #[should_panic(expected = "columns")]
    fn too_many_columns_are_refused() {
        let mut grid = CellGrid::new(100.0, 1.3, false);
        grid.cols = MAX_COLS + 1;
        grid.rebuild(&[1.0], &[1.0]);
    }

    /// The binning on the pool gives the serial binning's order and cell starts, on 2-4
    /// threads: for particles in random order (which it hands to the serial sort from 3
    /// threads on) and for
    /// particles in the order of a previous binning that have since moved by up to half a
    /// cell (which it sorts in parallel), with walls and periodic sides.
    #[test]
    fn the_parallel_binning_equals_the_serial_one() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let (width, cell, n) = (600.0, 1.2, 13_001);
        for periodic in [false, true] {
            let x: Vec<f64> = (0..n).map(|_| rng.gen::<f64>() * width).collect();
            let y: Vec<f64> = (0..n).map(|_| rng.gen::<f64>() * 25.0).collect();
            let mut first = CellGrid::new(width, cell, periodic);
            first.rebuild(&x, &y);
            let jitter = |v: f64, rng: &mut rand_pcg::Pcg64| v + (rng.gen::<f64>() - 0.5) * cell;
            let xs: Vec<f64> = first
                .order
                .iter()
                .map(|&i| jitter(x[i as usize], &mut rng).clamp(0.0, width * (1.0 - 1e-12)))
                .collect();
            let ys: Vec<f64> = first
                .order
                .iter()
                .map(|&i| jitter(y[i as usize], &mut rng))
                .collect();
            for (xx, yy, parallel) in [(&x, &y, false), (&xs, &ys, true)] {
                let mut serial = CellGrid::new(width, cell, periodic);
                serial.rebuild(xx, yy);
                for c in 0..serial.cols * serial.rows {
                    let (a, b) = (serial.start[c] as usize, serial.start[c + 1] as usize);
                    assert!(serial.cell_sorted[a..b].iter().all(|&s| s as usize == c));
                }
                for threads in 2..=4 {
                    let pool = Pool::new(threads);
                    let mut grid = CellGrid::new(width, cell, periodic);
                    grid.sort_on_pool_from(2048);
                    grid.rebuild_with(xx, yy, &pool);
                    // (In random order, two threads' ranges may still qualify.)
                    assert!(grid.sorted_in_parallel || !parallel, "{threads} threads");
                    assert_eq!(grid.rows, serial.rows);
                    assert_eq!(grid.start, serial.start, "{threads} threads, starts");
                    assert_eq!(grid.order, serial.order, "{threads} threads, order");
                    assert_eq!(grid.cell_sorted, serial.cell_sorted, "{threads} threads");
                    // Again on the same grid (scratch reused).
                    grid.rebuild_with(xx, yy, &pool);
                    assert_eq!(grid.order, serial.order, "{threads} threads, again");
                    assert_eq!(grid.cell_sorted, serial.cell_sorted, "{threads} threads");
                }
            }
        }
    }
}
