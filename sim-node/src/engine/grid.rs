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
//! On several threads the counting sort runs on the pool (per-thread counts, offsets by
//! ranges of cells) and gives the same order as on one.

use super::par::{Pool, Raw};

#[derive(Debug, Clone, Default, PartialEq)]
pub struct CellGrid {
    pub cols: usize,
    pub rows: usize,
    col_width_inv: f64,
    row_height_inv: f64,
    y_origin: f64,
    periodic: bool,
    /// Cell of each particle (scratch).
    cell_of: Vec<u32>,
    /// `start[c]..start[c + 1]` indexes `order` for cell c.
    pub start: Vec<u32>,
    /// Particle indices sorted by cell.
    pub order: Vec<u32>,
    /// Running write position per cell during the scatter (scratch).
    cursor: Vec<u32>,
    /// Per-thread counts, then write positions, per cell (scratch of the parallel sort).
    counts: Vec<Vec<u32>>,
}

/// Below this many particles per thread the parallel sort's fork-joins cost more than the
/// sort.
const MIN_PER_THREAD: usize = 2048;

impl CellGrid {
    /// A grid for pairs closer than `cell`: the cells are at least that wide and high.
    pub fn new(width: f64, cell: f64, periodic: bool) -> CellGrid {
        let d_max = cell;
        let mut cols = ((width / d_max).floor() as usize).max(1);
        if periodic && cols < 3 {
            cols = 1;
        }
        CellGrid {
            cols,
            rows: 1,
            col_width_inv: cols as f64 / width,
            row_height_inv: 1.0 / d_max,
            periodic,
            ..Default::default()
        }
    }

    /// Bins `x, y` into cells (counting sort); O(N), no allocation after the first call.
    pub fn rebuild(&mut self, x: &[f64], y: &[f64]) {
        let (lo, hi) = y_range(y);
        self.size_rows(x.len(), lo, hi);
        let n = x.len();
        let cells = self.cols * self.rows;
        self.start.clear();
        self.start.resize(cells + 1, 0);
        self.cell_of.resize(n, 0);
        let bins = self.bins();
        for i in 0..n {
            let c = bins.cell(x[i], y[i]);
            self.cell_of[i] = c as u32;
            self.start[c + 1] += 1;
        }
        for c in 0..cells {
            self.start[c + 1] += self.start[c];
        }
        self.order.resize(n, 0);
        self.cursor.clear();
        self.cursor.extend_from_slice(&self.start[..cells]);
        for i in 0..n {
            let c = self.cell_of[i] as usize;
            self.order[self.cursor[c] as usize] = i as u32;
            self.cursor[c] += 1;
        }
    }

    /// [`CellGrid::rebuild`] on the pool: the same cells and the same order. Thread t
    /// counts the particles of its index range per cell, offsets are summed over ranges of
    /// cells, and each thread scatters its range; within a cell, lower ranges come first,
    /// each in index order, as in the serial sort.
    pub fn rebuild_on(&mut self, x: &[f64], y: &[f64], pool: &Pool) {
        let n = x.len();
        let threads = (n / MIN_PER_THREAD).clamp(1, pool.threads());
        if threads == 1 {
            return self.rebuild(x, y);
        }
        let part = |t: usize| (t * n / threads, (t + 1) * n / threads);
        let ranges: Vec<std::sync::Mutex<(f64, f64)>> =
            (0..threads).map(|_| Default::default()).collect();
        pool.run(&|t| {
            if t < threads {
                let (a, b) = part(t);
                *ranges[t].lock().expect("no panic") = y_range(&y[a..b]);
            }
        });
        let (lo, hi) = ranges
            .iter()
            .map(|r| *r.lock().expect("no panic"))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), (a, b)| {
                (l.min(a), h.max(b))
            });
        self.size_rows(n, lo, hi);
        let cells = self.cols * self.rows;
        self.cell_of.resize(n, 0);
        self.order.resize(n, 0);
        self.start.clear();
        self.start.resize(cells + 1, 0);
        self.counts.resize_with(threads, Vec::new);
        let bins = self.bins();
        let cell_of = Raw::new(&mut self.cell_of);
        let counts: Vec<Raw<u32>> = self.counts[..threads]
            .iter_mut()
            .map(|c| {
                c.clear();
                c.resize(cells, 0);
                Raw::new(c)
            })
            .collect();
        // Counts per thread and cell.
        pool.run(&|t| {
            if t < threads {
                let (a, b) = part(t);
                // SAFETY: thread t alone writes cell_of[a..b] and its own counts.
                let (cell_of, count) = unsafe { (cell_of.part(a, b), counts[t].part(0, cells)) };
                for (k, i) in (a..b).enumerate() {
                    let c = bins.cell(x[i], y[i]);
                    cell_of[k] = c as u32;
                    count[c] += 1;
                }
            }
        });
        // Offsets: totals per range of cells, then each range from its total's prefix.
        let cell_part = |t: usize| (t * cells / threads, (t + 1) * cells / threads);
        let totals: Vec<std::sync::Mutex<u32>> = (0..threads).map(|_| Default::default()).collect();
        pool.run(&|t| {
            if t < threads {
                let (a, b) = cell_part(t);
                let mut sum = 0u32;
                for count in &counts {
                    // SAFETY: counts are only read in this phase.
                    sum += unsafe { count.part(a, b) }.iter().sum::<u32>();
                }
                *totals[t].lock().expect("no panic") = sum;
            }
        });
        let mut first = vec![0u32; threads];
        for t in 1..threads {
            first[t] = first[t - 1] + *totals[t - 1].lock().expect("no panic");
        }
        let start = Raw::new(&mut self.start);
        pool.run(&|t| {
            if t < threads {
                let (a, b) = cell_part(t);
                let mut running = first[t];
                for c in a..b {
                    // SAFETY: thread t alone touches cells a..b of start and of the counts.
                    unsafe {
                        start.set(c, running);
                        for count in &counts {
                            let k = count.get(c);
                            count.set(c, running);
                            running += k;
                        }
                    }
                }
            }
        });
        self.start[cells] = n as u32;
        // Scatter: each thread its own range, at its own write positions.
        let (cell_of, order) = (&self.cell_of[..], Raw::new(&mut self.order));
        pool.run(&|t| {
            if t < threads {
                let (a, b) = part(t);
                for (i, &c) in cell_of.iter().enumerate().take(b).skip(a) {
                    let c = c as usize;
                    // SAFETY: the write positions of thread t are its own slots of `order`,
                    // distinct from every other thread's; only thread t touches counts[t].
                    unsafe {
                        let at = counts[t].get(c);
                        order.set(at as usize, i as u32);
                        counts[t].set(c, at + 1);
                    }
                }
            }
        });
    }

    fn bins(&self) -> Bins {
        Bins {
            cols: self.cols,
            rows: self.rows,
            col_width_inv: self.col_width_inv,
            row_height_inv: self.row_height_inv,
            y_origin: self.y_origin,
        }
    }

    /// Rows from the lowest to the highest particle, `lo` and `hi` (at most 2N/cols + 8).
    fn size_rows(&mut self, n: usize, lo: f64, hi: f64) {
        let (mut lo, mut hi) = (lo, hi);
        if !(lo.is_finite() && hi.is_finite()) {
            lo = 0.0;
            hi = 0.0;
        }
        let max_rows = 2 * n / self.cols + 8;
        self.y_origin = lo;
        // Saturating: a span that overflows (a particle at 1e300 m) clamps to the top row.
        let span = ((hi - lo) * self.row_height_inv) as usize;
        self.rows = span.saturating_add(1).clamp(1, max_rows);
    }

    /// The column to the right of column `cx` in the half stencil: `cx + 1`, column 0 across
    /// the periodic seam, none at a wall or in a single-column box.
    #[inline]
    fn right_of(&self, cx: usize) -> Option<usize> {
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
        let c = cx * rows + cy;
        let up_end = self.start[if cy + 1 < rows { c + 2 } else { c + 1 }] as usize;
        let right = match self.right_of(cx) {
            Some(r) => {
                let base = r * rows;
                let lo = base + cy.saturating_sub(1);
                let hi = base + (cy + 1).min(rows - 1) + 1;
                (self.start[lo] as usize, self.start[hi] as usize)
            }
            None => (0, 0),
        };
        (up_end, right)
    }

    /// First particle index of column `cx` (`cx == cols` gives N).
    #[inline]
    pub fn column_start(&self, cx: usize) -> usize {
        self.start[cx * self.rows] as usize
    }
}

/// The binning of a grid as it is now, to share with the pool while the grid's arrays are
/// written.
#[derive(Clone, Copy)]
struct Bins {
    cols: usize,
    rows: usize,
    col_width_inv: f64,
    row_height_inv: f64,
    y_origin: f64,
}

impl Bins {
    /// The cell of a position (float-to-int casts saturate, NaN -> 0, so a bad value cannot
    /// index out of range).
    #[inline(always)]
    fn cell(&self, x: f64, y: f64) -> usize {
        let (cmax, rmax) = (self.cols - 1, self.rows - 1);
        let cx = ((x * self.col_width_inv) as usize).min(cmax);
        let cy = (((y - self.y_origin) * self.row_height_inv) as usize).min(rmax);
        cx * self.rows + cy
    }
}

/// Lowest and highest of `y` (infinities when empty).
fn y_range(y: &[f64]) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &yi in y {
        lo = lo.min(yi);
        hi = hi.max(yi);
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn the_sort_on_the_pool_gives_the_serial_cells_and_order() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let pool = Pool::new(2);
        for (n, periodic) in [(10_000, false), (9_001, true), (100, false)] {
            let width = n as f64 / 10.0;
            let x: Vec<f64> = (0..n).map(|_| rng.gen::<f64>() * width).collect();
            // A few particles flung high, as in a fluidised bed.
            let y: Vec<f64> = (0..n)
                .map(|k| rng.gen::<f64>() * if k % 997 == 0 { 200.0 } else { 12.0 })
                .collect();
            let mut serial = CellGrid::new(width, 1.1, periodic);
            let mut parallel = serial.clone();
            serial.rebuild(&x, &y);
            parallel.rebuild_on(&x, &y, &pool);
            assert_eq!((serial.rows, serial.cols), (parallel.rows, parallel.cols));
            assert_eq!(serial.start, parallel.start, "N = {n}");
            assert_eq!(serial.order, parallel.order, "N = {n}");
        }
    }
}
