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

/// The least and greatest of `y`, NaNs skipped (as `f64::min`/`max` would), in four lanes
/// of compare-and-select, which vectorise (a fold of `f64::min` does not).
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
}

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
        let n = x.len();
        let (mut lo, mut hi) = y_range(y);
        if !(lo.is_finite() && hi.is_finite()) {
            lo = 0.0;
            hi = 0.0;
        }
        let max_rows = 2 * n / self.cols + 8;
        self.y_origin = lo;
        // Saturating: a span that overflows (a particle at 1e300 m) clamps to the top row.
        let span = ((hi - lo) * self.row_height_inv) as usize;
        self.rows = span.saturating_add(1).clamp(1, max_rows);
        let cells = self.cols * self.rows;
        self.start.clear();
        self.start.resize(cells + 1, 0);
        self.cell_of.resize(n, 0);
        let (cmax, rmax) = ((self.cols - 1) as f64, (self.rows - 1) as f64);
        let (x, y, cell_of) = (&x[..n], &y[..n], &mut self.cell_of[..n]);
        let (cw, rh, y0, rows) = (
            self.col_width_inv,
            self.row_height_inv,
            self.y_origin,
            self.rows,
        );
        // The cells first, in a loop of its own that vectorises; then the counts.
        for i in 0..n {
            // Clamped as floats by compare-and-select (a NaN fails `>` and becomes 0, so a
            // bad value cannot index out of range; and unlike `f64::max`, this maps to one
            // instruction), then a plain truncation, not Rust's saturating cast, whose
            // checks cost more than the rest of the binning.
            let fx = clamp_cell(x[i] * cw, cmax);
            let fy = clamp_cell((y[i] - y0) * rh, rmax);
            // SAFETY: fx, fy are finite, in [0, cols - 1] and [0, rows - 1].
            let (cx, cy) = unsafe { (fx.to_int_unchecked::<u32>(), fy.to_int_unchecked::<u32>()) };
            cell_of[i] = cx * rows as u32 + cy;
        }
        for &c in &self.cell_of[..n] {
            self.start[c as usize + 1] += 1;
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
