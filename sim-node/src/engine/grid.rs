//! Neighbour search in O(N): a cell list built by counting sort, from which the
//! [`super::neighbours::NeighbourList`] is made.
//!
//! Cells are at least one largest diameter (plus the skin) wide, so every near pair lies in the same or
//! an adjacent cell; each pair is visited once through a half stencil (same cell, the cell
//! above, and the three cells of the next column).
//! Cells are numbered column by column (c = cx · rows + cy): the bed is much wider than it is
//! high, so partners sit a column (a few tens of particles) apart in memory whatever N is,
//! and a range of whole columns is a vertical strip that one thread can own. Periodic sides wrap the stencil's columns; a box narrower
//! than three cells uses a single column, whose pairs the minimum image resolves.
//! Rows span the current height of the packing; a particle flung far above the others is
//! clamped into the top row, which keeps the grid O(N) and stays correct (just slower).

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
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for &yi in y {
            lo = lo.min(yi);
            hi = hi.max(yi);
        }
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
        let (cmax, rmax) = (self.cols - 1, self.rows - 1);
        for i in 0..n {
            // Float-to-int casts saturate (NaN -> 0), so a bad value cannot index out of range.
            let cx = ((x[i] * self.col_width_inv) as usize).min(cmax);
            let cy = (((y[i] - self.y_origin) * self.row_height_inv) as usize).min(rmax);
            let c = cx * self.rows + cy;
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

    /// Calls `visit(cell, neighbour)` for the half stencil of every cell: each unordered
    /// pair of adjacent cells once (the cell with itself is the caller's job). Every
    /// neighbour comes later in the numbering than its cell, except across the periodic
    /// seam (the last column's neighbours are in column 0).
    #[inline]
    pub fn for_each_neighbour_cell(&self, visit: impl FnMut(usize, usize)) {
        self.for_each_neighbour_cell_in(0, self.cols, visit)
    }

    /// [`CellGrid::for_each_neighbour_cell`] for the cells of columns `col_lo..col_hi`.
    #[inline]
    pub fn for_each_neighbour_cell_in(
        &self,
        col_lo: usize,
        col_hi: usize,
        mut visit: impl FnMut(usize, usize),
    ) {
        let (cols, rows) = (self.cols, self.rows);
        for cx in col_lo..col_hi {
            let right = if cx + 1 < cols {
                Some(cx + 1)
            } else if self.periodic && cols > 1 {
                Some(0)
            } else {
                None
            };
            for cy in 0..rows {
                let c = cx * rows + cy;
                if cy + 1 < rows {
                    visit(c, c + 1);
                }
                if let Some(r) = right {
                    let next = r * rows;
                    if cy > 0 {
                        visit(c, next + cy - 1);
                    }
                    visit(c, next + cy);
                    if cy + 1 < rows {
                        visit(c, next + cy + 1);
                    }
                }
            }
        }
    }

    /// First particle index of column `cx` (`cx == cols` gives N).
    #[inline]
    pub fn column_start(&self, cx: usize) -> usize {
        self.start[cx * self.rows] as usize
    }
}
