//! The height of the time-averaged bed surface, column by column: the measure of the heap at
//! the wall (docs/model.md §8, claim 7), where the surface near a wall stands above the
//! surface in the middle.
//!
//! In each column of field bins the surface is where the mean occupancy falls through half
//! the median occupancy of the column's occupied bins (occupancy above 0.05): above the
//! highest bin that reaches it, interpolated linearly towards the next bin's centre. Half the
//! median keeps the few particles thrown high in flight from counting as the surface, and the
//! median (not the maximum) keeps one dense row at the plate from setting the scale. The
//! interpolation resolves a fraction of a bin (the bins are about d0 high, and a slight heap
//! is less than that). The field averages over every phase of the cycle, so this is the
//! surface of the bed in flight as much as at rest.

use crate::field::VelocityField;
use crate::regions::Regions;

/// Bins with a mean occupancy below this count as empty when the median is taken.
const OCCUPIED: f64 = 0.05;

/// The surface height of every column.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceProfile {
    /// (x of the column's centre, surface height or `None` for a column never visited), m.
    pub columns: Vec<(f64, Option<f64>)>,
}

/// The surface of one column given as (bin centre height, mean occupancy) pairs in
/// ascending height.
pub fn column_surface(column: &[(f64, f64)]) -> Option<f64> {
    let mut occupied: Vec<f64> = column
        .iter()
        .map(|c| c.1)
        .filter(|&o| o > OCCUPIED)
        .collect();
    if occupied.is_empty() {
        return None;
    }
    occupied.sort_by(f64::total_cmp);
    let threshold = 0.5 * occupied[occupied.len() / 2];
    let top = column.iter().rposition(|c| c.1 >= threshold)?;
    let (y, occupancy) = column[top];
    Some(match column.get(top + 1) {
        // occupancy ≥ threshold > above.1, so the crossing lies in [y, above.0).
        Some(above) => y + (above.0 - y) * (occupancy - threshold) / (occupancy - above.1),
        None => y,
    })
}

impl SurfaceProfile {
    /// The profile of an averaged field, in m.
    pub fn of_field(field: &VelocityField) -> Self {
        let grid = field.grid;
        let columns = (0..grid.nx)
            .map(|ix| {
                let column: Vec<(f64, f64)> = (0..grid.ny)
                    .map(|iy| {
                        let b = field.bin(ix, iy);
                        (b.y, b.occupancy)
                    })
                    .collect();
                (grid.bin_centre(ix, 0).0, column_surface(&column))
            })
            .collect();
        SurfaceProfile { columns }
    }

    /// Mean surface of the columns whose centre lies in the edge region of v2 (within 2 d0
    /// of a wall), minus the mean of those in the centre region of v1 (docs/model.md §5):
    /// positive for a heap at the walls. `None` if either set has no surface.
    pub fn edge_minus_centre(&self, regions: &Regions) -> Option<f64> {
        let mean = |keep: &dyn Fn(f64) -> bool| {
            let v: Vec<f64> = self
                .columns
                .iter()
                .filter(|c| keep(c.0))
                .filter_map(|c| c.1)
                .collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        Some(mean(&|x| regions.in_edge(x))? - mean(&|x| regions.in_centre(x))?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::FieldGrid;
    use msgs::scene::Sides;
    use msgs::ParticleState;

    #[test]
    fn the_surface_is_where_the_occupancy_falls_through_half_the_median() {
        // Median of the occupied bins is 0.8; 0.3 < 0.4 is a thrown particle, not surface:
        // the occupancy falls through 0.4 three quarters of the way from 2.5 to 3.5.
        let col = [(0.5, 0.9), (1.5, 0.8), (2.5, 0.7), (3.5, 0.3), (4.5, 0.0)];
        assert_eq!(column_surface(&col), Some(3.25));
        // A column full to the top has its surface at the top bin's centre.
        assert_eq!(column_surface(&col[..3]), Some(2.5));
        assert_eq!(column_surface(&[(0.5, 0.0), (1.5, 0.04)]), None);
    }

    fn particle_at(x: f64, y: f64) -> ParticleState {
        ParticleState {
            x,
            y,
            vx: 0.0,
            vy: 0.0,
            x_unwrapped: x,
            diameter: 1.0,
        }
    }

    #[test]
    fn a_bed_heaped_at_the_walls_has_a_positive_edge_minus_centre() {
        // 10 columns of unit bins; columns 0 and 9 filled 5 high, the others 3 high.
        let grid = FieldGrid {
            nx: 10,
            ny: 8,
            bin_width: 1.0,
            bin_height: 1.0,
            y_origin: 0.0,
        };
        let mut field = VelocityField::new(grid);
        let mut ps = vec![];
        for ix in 0..10 {
            let rows = if ix == 0 || ix == 9 { 5 } else { 3 };
            for iy in 0..rows {
                ps.push(particle_at(ix as f64 + 0.5, iy as f64 + 0.5));
            }
        }
        for _ in 0..4 {
            field.accumulate(&ps);
        }
        let p = SurfaceProfile::of_field(&field);
        // Full bins up to the top one, then empty: the surface half a bin above its centre.
        assert_eq!(p.columns[0], (0.5, Some(5.0)));
        assert_eq!(p.columns[5], (5.5, Some(3.0)));
        // Walls 2 d0 wide take columns 0, 1, 8, 9: (5 + 3) / 2 against columns 4, 5 (3).
        let walls = Regions::new(10.0, 1.0, Sides::Walls);
        assert_eq!(p.edge_minus_centre(&walls), Some(1.0));
        // Periodic edges (the outer tenth each side) take only columns 0 and 9.
        let periodic = Regions::new(10.0, 1.0, Sides::Periodic);
        assert_eq!(p.edge_minus_centre(&periodic), Some(2.0));
        // A field with no samples has no surface.
        let empty = SurfaceProfile::of_field(&VelocityField::new(grid));
        assert_eq!(empty.edge_minus_centre(&walls), None);
    }
}
