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
use super::par::{Pool, Raw};
use super::particles::Particles;

/// One thread's part of a parallel build: offsets (local), partners and owners.
type Piece = (Vec<u32>, Vec<u32>, Vec<u32>);

#[derive(Debug, Default)]
pub struct NeighbourList {
    /// Extra distance beyond contact, m.
    pub skin: f64,
    /// Partners of particle i: `partners[start[i]..start[i + 1]]`.
    pub start: Vec<u32>,
    pub partners: Vec<u32>,
    /// The i of every listed pair (`owners[k] = i` for k in `start[i]..start[i + 1]`): with
    /// it the pair kernel runs one flat loop over a block's pairs, whose trip count is known
    /// before it starts, instead of a loop per particle whose zero, one or two partners make
    /// its exit branch unpredictable.
    pub owners: Vec<u32>,
    /// Positions at the last build, for the displacement test.
    pub x_build: Vec<f64>,
    pub y_build: Vec<f64>,
    /// Builds so far (a diagnostic of how well the skin is chosen).
    pub builds: u64,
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
            builds: self.builds,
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
        self.builds = source.builds;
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
    pub fn new(skin: f64) -> NeighbourList {
        NeighbourList {
            skin,
            ..Default::default()
        }
    }

    /// Half the skin squared: the squared displacement that forces a rebuild.
    #[inline]
    pub fn trigger(&self) -> f64 {
        0.25 * self.skin * self.skin
    }

    /// Lists every pair within contact + skin. `grid` must have been rebuilt from `p` and `p`
    /// reordered by it, so that the particles of cell c are `start[c]..start[c + 1]`.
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
        self.start.clear();
        self.start.reserve(n + 1);
        self.partners.clear();
        self.owners.clear();
        self.x_build.resize(n, 0.0);
        self.y_build.resize(n, 0.0);
        if threads == 1 {
            let (start, partners) = (&mut self.start, &mut self.partners);
            let owners = &mut self.owners;
            list_columns::<POLY, PERIODIC>(
                grid, p, width, self.skin, cols[0], cols[1], start, partners, owners,
            );
            self.x_build.copy_from_slice(&p.x);
            self.y_build.copy_from_slice(&p.y);
        } else {
            while self.pieces.len() < threads {
                self.pieces.push(CachePadded::new(Mutex::default()));
            }
            let (pieces, skin) = (&self.pieces, self.skin);
            let first = Mutex::new((&mut self.start, &mut self.partners, &mut self.owners));
            let (xb, yb) = (Raw::new(&mut self.x_build), Raw::new(&mut self.y_build));
            pool.run(&|t| {
                if t < threads {
                    let (lo, hi) = (grid.column_start(cols[t]), grid.column_start(cols[t + 1]));
                    // SAFETY: thread t alone copies the particles of its own columns.
                    unsafe {
                        xb.part(lo, hi).copy_from_slice(&p.x[lo..hi]);
                        yb.part(lo, hi).copy_from_slice(&p.y[lo..hi]);
                    }
                    let (c0, c1) = (cols[t], cols[t + 1]);
                    if t == 0 {
                        let mut main = first.lock().expect("no panic while listing");
                        let (start, partners, owners) = &mut *main;
                        list_columns::<POLY, PERIODIC>(
                            grid, p, width, skin, c0, c1, start, partners, owners,
                        );
                    } else {
                        let mut piece = pieces[t].lock().expect("no panic while listing");
                        let (start, partners, owners) = &mut *piece;
                        start.clear();
                        partners.clear();
                        owners.clear();
                        list_columns::<POLY, PERIODIC>(
                            grid, p, width, skin, c0, c1, start, partners, owners,
                        );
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
        debug_assert_eq!(self.start.len(), n + 1);
        self.builds += 1;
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

/// Appends, for every particle in columns `col_lo..col_hi` in index order, the offset of its
/// partners in `partners` to `start`, its partners to `partners` and itself once per partner
/// to `owners`.
#[allow(clippy::too_many_arguments)]
fn list_columns<const POLY: bool, const PERIODIC: bool>(
    grid: &CellGrid,
    p: &Particles,
    width: f64,
    skin: f64,
    col_lo: usize,
    col_hi: usize,
    start: &mut Vec<u32>,
    partners: &mut Vec<u32>,
    owners: &mut Vec<u32>,
) {
    let n = p.len();
    let (x, y, r0) = (&p.x[..n], &p.y[..n], p.radius0);
    let radius = if POLY { &p.radius[..n] } else { &[][..] };
    let half_width = 0.5 * width;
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
            let most = (hi - lo) * ((up_end - lo) + (r_hi - r_lo));
            partners.reserve(most);
            owners.reserve(most);
            start.reserve(hi - lo);
            let (pp, op) = (partners.as_mut_ptr(), owners.as_mut_ptr());
            let mut len = partners.len();
            debug_assert_eq!(len, owners.len());
            for i in lo..hi {
                start.push(len as u32);
                let (xi, yi) = (x[i], y[i]);
                let ri = if POLY { radius[i] } else { r0 };
                // Every candidate is written and the length advanced by whether it is
                // near: a branch on it would mispredict often (in a dense bed about half
                // the candidates are near).
                let mut candidate = |j: usize| {
                    // SAFETY: the grid's ranges hold particle indices (< n), and at most
                    // `most` candidates are visited for this cell, for which room was
                    // reserved past the length at its start.
                    unsafe {
                        let mut dx = *x.get_unchecked(j) - xi;
                        if PERIODIC {
                            dx = min_image(dx, width, half_width);
                        }
                        let dy = *y.get_unchecked(j) - yi;
                        let reach = if POLY {
                            ri + *radius.get_unchecked(j)
                        } else {
                            2.0 * r0
                        } + skin;
                        pp.add(len).write(j as u32);
                        op.add(len).write(i as u32);
                        len += (dx * dx + dy * dy < reach * reach) as usize;
                    }
                };
                for j in i + 1..up_end {
                    candidate(j);
                }
                for j in r_lo..r_hi {
                    candidate(j);
                }
            }
            // SAFETY: elements below `len` were written (each before `len` could pass it).
            unsafe {
                partners.set_len(len);
                owners.set_len(len);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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

    #[test]
    fn the_list_holds_exactly_the_near_pairs_also_across_the_seam() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        for (periodic, width) in [(true, 7.3), (false, 7.3), (true, 2.6), (true, 40.0)] {
            let n = 400;
            let radius: Vec<f64> = (0..n)
                .map(|_| 0.5 * (0.75 + 0.5 * rng.gen::<f64>()))
                .collect();
            let mut p = Particles {
                x: (0..n).map(|_| rng.gen::<f64>() * width).collect(),
                y: (0..n).map(|_| rng.gen::<f64>() * 4000.0 / width).collect(),
                radius,
                id: (0..n as u32).collect(),
                radius0: 0.5,
                ..Default::default()
            };
            let skin = 0.1;
            let mut grid = CellGrid::new(width, 1.25 + skin, periodic);
            grid.rebuild(&p.x, &p.y);
            let perm = grid.order.clone();
            p.permute(&perm, &mut Default::default(), &Pool::new(1));
            let mut list = NeighbourList::new(skin);
            if periodic {
                list.build::<true, true>(&grid, &p, width);
            } else {
                list.build::<true, false>(&grid, &p, width);
            }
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
}
