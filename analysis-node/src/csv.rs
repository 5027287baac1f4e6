//! CSV tables that a spreadsheet, gnuplot or pandas reads directly: per-cycle blocks, the
//! velocity field and the displacements.
//!
//! Units are in every column name (mm/s for velocities, d0 for lengths, m0·m²/s² for
//! energies) so that a table needs no side documentation. A value that could not be measured
//! is an empty cell, never `NaN`. Numbers use Rust's shortest round-trip formatting, so a
//! table read back gives the same f64.

use crate::cycles::CycleBlock;
use crate::displacement::DisplacementSet;
use crate::field::VelocityField;
use crate::regions::Regions;
use crate::surface::SurfaceProfile;
use std::fmt::Display;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

const MM_PER_M: f64 = 1e3;

/// An optional number as a CSV cell (empty when absent).
struct Cell(Option<f64>);

impl Display for Cell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0 {
            Some(v) if v.is_finite() => write!(f, "{v}"),
            _ => Ok(()),
        }
    }
}

fn mm_s(v: Option<f64>) -> Cell {
    Cell(v.map(|v| v * MM_PER_M))
}

/// One row per closed cycle: the blocks whose scatter gives the error bars.
pub fn write_cycle_blocks<W: Write>(mut out: W, blocks: &[CycleBlock]) -> io::Result<()> {
    writeln!(
        out,
        "cycle,first_step,samples,duration_s,v1_mm_s,v2_mm_s,v1_lagrangian_mm_s,v2_lagrangian_mm_s,\
         centre_particles,edge_particles,kinetic_energy_m0_m2_s2"
    )?;
    for b in blocks {
        writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{}",
            b.cycle,
            b.first_step,
            b.samples,
            b.duration,
            mm_s(b.v1),
            mm_s(b.v2),
            mm_s(b.v1_lagrangian),
            mm_s(b.v2_lagrangian),
            b.centre_particles,
            b.edge_particles,
            Cell(Some(b.kinetic_energy)),
        )?;
    }
    out.flush()
}

/// One row per bin, from the bottom row up; `d0` (m) sets the length unit.
pub fn write_velocity_field<W: Write>(
    mut out: W,
    field: &VelocityField,
    d0: f64,
) -> io::Result<()> {
    writeln!(out, "ix,iy,x_d0,y_d0,count,occupancy,vx_mm_s,vy_mm_s")?;
    for b in field.bins() {
        writeln!(
            out,
            "{},{},{},{},{},{},{},{}",
            b.ix,
            b.iy,
            b.x / d0,
            b.y / d0,
            b.count,
            b.occupancy,
            mm_s(b.velocity.map(|v| v.0)),
            mm_s(b.velocity.map(|v| v.1)),
        )?;
    }
    out.flush()
}

/// The bed surface of every column of the field ([`SurfaceProfile`]), `d0` (m) the length
/// unit, with the region of docs/model.md §5 each column's centre lies in (`edge`: v2's,
/// `centre`: v1's), so that the heap at the wall is the mean of the `edge` rows minus that of
/// the `centre` rows. An empty surface is a column never visited.
pub fn write_surface<W: Write>(
    mut out: W,
    profile: &SurfaceProfile,
    regions: &Regions,
    d0: f64,
) -> io::Result<()> {
    writeln!(out, "x_d0,surface_d0,region")?;
    for &(x, h) in &profile.columns {
        let region = if regions.in_edge(x) {
            "edge"
        } else if regions.in_centre(x) {
            "centre"
        } else {
            ""
        };
        let h = h.map(|h| (h / d0).to_string()).unwrap_or_default();
        writeln!(out, "{},{h},{region}", x / d0)?;
    }
    out.flush()
}

/// One row per particle, in id order; `d0` (m) sets the length unit.
pub fn write_displacements<W: Write>(mut out: W, set: &DisplacementSet, d0: f64) -> io::Result<()> {
    writeln!(out, "id,x0_d0,y0_d0,dx_d0,dy_d0,diameter_d0")?;
    for (id, d) in set.particles.iter().enumerate() {
        writeln!(
            out,
            "{},{},{},{},{},{}",
            id,
            d.x0 / d0,
            d.y0 / d0,
            d.dx / d0,
            d.dy / d0,
            d.diameter / d0
        )?;
    }
    out.flush()
}

/// Creates `path` (and its directory) and writes a table into it with `write`, e.g.
/// `write_file(&dir.join("cycles.csv"), |w| write_cycle_blocks(w, analysis.blocks()))`.
pub fn write_file(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>,
) -> io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    // Temp file + rename: a reader, or a kill mid-write, sees the old file or the new one.
    let tmp = crate::atomic::temp_path(path);
    let mut out = BufWriter::new(File::create(&tmp)?);
    write(&mut out)?;
    out.flush()?;
    drop(out);
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::displacement::Displacement;
    use crate::field::FieldGrid;
    use crate::test_support::particle;

    #[test]
    fn blocks_table_has_units_and_empty_cells_for_missing_values() {
        let block = CycleBlock {
            cycle: 12,
            first_step: 1200,
            samples: 100,
            duration: 0.02,
            v1: Some(3e-3),
            v2: None,
            v1_lagrangian: Some(-2.5e-3),
            v2_lagrangian: None,
            centre_particles: 40.0,
            edge_particles: 0.0,
            kinetic_energy: 0.125,
        };
        let mut out = Vec::new();
        write_cycle_blocks(&mut out, &[block]).unwrap();
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2);
        assert!(lines[0].starts_with("cycle,first_step,samples,duration_s,v1_mm_s,v2_mm_s"));
        assert!(lines[0].ends_with("kinetic_energy_m0_m2_s2"));
        assert_eq!(lines[1], "12,1200,100,0.02,3,,-2.5,,40,0,0.125");
        assert_eq!(lines[0].split(',').count(), lines[1].split(',').count());
    }

    #[test]
    fn field_table_lists_every_bin_in_d0_and_mm_s() {
        let grid = FieldGrid {
            nx: 2,
            ny: 2,
            bin_width: 1e-3,
            bin_height: 1e-3,
            y_origin: 0.0,
        };
        let mut field = VelocityField::new(grid);
        field.accumulate(&[particle(1.5e-3, 0.5e-3, 2e-3, -4e-3, 1e-3)]);
        let mut out = Vec::new();
        write_velocity_field(&mut out, &field, 1e-3).unwrap();
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 5);
        assert_eq!(lines[1], "0,0,0.5,0.5,0,0,,");
        assert_eq!(lines[2], "1,0,1.5,0.5,1,1,2,-4");
    }

    #[test]
    fn displacement_table_is_in_d0() {
        let set = DisplacementSet {
            cycles: 15,
            start_step: 0,
            end_step: 1500,
            duration: 0.3,
            particles: vec![Displacement {
                x0: 19.5e-3,
                y0: 2e-3,
                dx: 1e-3,
                dy: -0.5e-3,
                diameter: 1.25e-3,
            }],
        };
        let mut out = Vec::new();
        write_displacements(&mut out, &set, 1e-3).unwrap();
        let text = String::from_utf8(out).unwrap();
        assert_eq!(
            text,
            "id,x0_d0,y0_d0,dx_d0,dy_d0,diameter_d0\n0,19.5,2,1,-0.5,1.25\n"
        );
    }

    #[test]
    fn write_file_creates_the_directory() {
        let dir = std::env::temp_dir().join(format!("analysis-node-csv-{}", std::process::id()));
        let path = dir.join("nested").join("cycles.csv");
        write_file(&path, |w| write_cycle_blocks(w, &[])).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("cycle,"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
