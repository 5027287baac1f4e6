//! Every file of one epoch in one call, so that the bus node and the headless runner write
//! the same set with the same names:
//!
//! | file | content |
//! |---|---|
//! | `summary.json` | [`Summary`](crate::Summary) |
//! | `blocks.csv` | per-cycle blocks ([`crate::csv::write_cycle_blocks`]) |
//! | `field.csv` | the averaged velocity field ([`crate::csv::write_velocity_field`]) |
//! | `surface.csv` | the bed surface per column of that field ([`crate::csv::write_surface`]) |
//! | `displacements.csv` | per-particle displacements, once complete |
//! | `displacements.png/.svg` | Fig. 1a / 3a style, once the displacements are complete |
//! | `snapshot.png/.svg` | Fig. 1b / 3b style, once a cycle has closed |
//!
//! Every file is written under a temporary name and renamed, so a kill at any moment leaves
//! the previous complete file or the new one, never a torn one.
//!
//! Files whose data does not exist yet (a run stopped during relaxation) are skipped, not
//! written empty, and the returned [`EpochFiles`] says which were written.

pub use crate::atomic::{temp_path, write_atomic};
use crate::csv;
use crate::cycles::CycleAnalysis;
use crate::plot::{self, BoxGeometry, FieldStyle, FigureFiles, PlotError};
use crate::regions::Regions;
use crate::surface::SurfaceProfile;
use msgs::Scene;
use std::path::{Path, PathBuf};

/// What [`write_epoch_outputs`] writes besides the tables.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputOptions {
    /// Draw the figures (about 0.2 s for N = 200; a sweep of many points may skip them).
    pub figures: bool,
    pub field_style: FieldStyle,
    /// Write summary.json (a caller with a summary of its own, as the headless run, says no).
    pub summary: bool,
}

impl Default for OutputOptions {
    fn default() -> Self {
        OutputOptions {
            figures: true,
            field_style: FieldStyle::default(),
            summary: true,
        }
    }
}

/// The files written, by role.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EpochFiles {
    pub summary_json: PathBuf,
    pub blocks_csv: PathBuf,
    pub velocity_field_csv: PathBuf,
    pub surface_csv: PathBuf,
    pub displacements_csv: Option<PathBuf>,
    pub displacement_figure: Option<FigureFiles>,
    pub snapshot_figure: Option<FigureFiles>,
}

#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("cannot write {file}: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Plot(#[from] PlotError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> OutputError + '_ {
    move |source| OutputError::Io {
        file: path.display().to_string(),
        source,
    }
}

/// Writes the epoch's files into `dir` (created if missing).
pub fn write_epoch_outputs(
    scene: &Scene,
    analysis: &CycleAnalysis,
    dir: &Path,
    options: &OutputOptions,
) -> Result<EpochFiles, OutputError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let d0 = scene.d0();
    let summary = analysis.summary();
    let mut files = EpochFiles {
        summary_json: dir.join("summary.json"),
        blocks_csv: dir.join("blocks.csv"),
        velocity_field_csv: dir.join("field.csv"),
        surface_csv: dir.join("surface.csv"),
        ..Default::default()
    };
    if options.summary {
        write_atomic(&files.summary_json, (summary.to_json() + "\n").as_bytes())
            .map_err(io(&files.summary_json))?;
    }
    csv::write_file(&files.blocks_csv, |w| {
        csv::write_cycle_blocks(w, analysis.blocks())
    })
    .map_err(io(&files.blocks_csv))?;
    csv::write_file(&files.velocity_field_csv, |w| {
        csv::write_velocity_field(w, analysis.velocity_field(), d0)
    })
    .map_err(io(&files.velocity_field_csv))?;
    let surface = SurfaceProfile::of_field(analysis.velocity_field());
    csv::write_file(&files.surface_csv, |w| {
        csv::write_surface(w, &surface, &Regions::for_scene(scene), d0)
    })
    .map_err(io(&files.surface_csv))?;
    let drive = format!(
        "f = {} Hz, A0 = {:.2} d0, B = {}",
        summary.frequency_hz, summary.amplitude_d0, summary.modulation
    );
    let geometry = BoxGeometry::for_scene(scene);
    if let Some(set) = analysis.displacements() {
        let path = dir.join("displacements.csv");
        csv::write_file(&path, |w| csv::write_displacements(w, set, d0)).map_err(io(&path))?;
        files.displacements_csv = Some(path);
        if options.figures {
            let title = format!("Displacements over {} cycles, {drive}", set.cycles);
            files.displacement_figure = Some(plot::plot_displacements(
                set,
                &geometry,
                &title,
                &dir.join("displacements"),
            )?);
        }
    }
    if let (Some(snapshot), true) = (analysis.snapshot(), options.figures) {
        let field = analysis.velocity_field();
        let title = format!(
            "Step {}, mean velocities over {} cycles, {drive}",
            snapshot.header.step, field.cycles
        );
        let field = (field.samples > 0).then_some(field);
        files.snapshot_figure = Some(plot::plot_snapshot_with_field(
            snapshot,
            field,
            &geometry,
            &options.field_style,
            &title,
            &dir.join("snapshot"),
        )?);
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{header, particle, scene};

    #[test]
    fn a_finished_epoch_writes_every_file() {
        let s = scene(4, "periodic", 0, 2);
        let d0 = s.d0();
        let mut a = CycleAnalysis::from_scene(&s);
        let mut ps = vec![
            particle(10.0 * d0, 1.0 * d0, 0.0, 3e-3, d0),
            particle(9.0 * d0, 1.0 * d0, 0.0, 3e-3, d0),
            particle(0.5 * d0, 1.0 * d0, 0.0, -2e-3, d0),
            particle(19.5 * d0, 1.0 * d0, 0.0, -2e-3, d0),
        ];
        for step in 0..=200 {
            let h = header(&s, step);
            for p in &mut ps {
                p.y = d0 + p.vy * h.time;
            }
            a.push(&h, &ps).unwrap();
        }
        assert!(a.is_ready());
        let dir =
            std::env::temp_dir().join(format!("analysis-node-outputs-{}", std::process::id()));
        let files = write_epoch_outputs(&s, &a, &dir, &OutputOptions::default()).unwrap();
        let summary: crate::Summary =
            serde_json::from_str(&std::fs::read_to_string(&files.summary_json).unwrap()).unwrap();
        assert!((summary.v1_mm_s.unwrap() - 3.0).abs() < 1e-12);
        assert_eq!(
            std::fs::read_to_string(&files.blocks_csv)
                .unwrap()
                .lines()
                .count(),
            3
        );
        let field_rows = std::fs::read_to_string(&files.velocity_field_csv)
            .unwrap()
            .lines()
            .count();
        assert_eq!(field_rows, 1 + a.velocity_field().grid.bins());
        let surface = std::fs::read_to_string(&files.surface_csv).unwrap();
        assert_eq!(surface.lines().count(), 1 + a.velocity_field().grid.nx);
        assert!(surface.lines().any(|l| l.ends_with(",edge")));
        assert!(surface.lines().any(|l| l.ends_with(",centre")));
        assert_eq!(
            std::fs::read_to_string(files.displacements_csv.as_ref().unwrap())
                .unwrap()
                .lines()
                .count(),
            5
        );
        for figure in [
            files.displacement_figure.as_ref().unwrap(),
            files.snapshot_figure.as_ref().unwrap(),
        ] {
            assert!(std::fs::metadata(&figure.png).unwrap().len() > 1000);
            assert!(std::fs::metadata(&figure.svg).unwrap().len() > 1000);
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_run_stopped_while_relaxing_writes_only_the_tables() {
        let s = scene(4, "periodic", 5, 2);
        let mut a = CycleAnalysis::from_scene(&s);
        let ps = vec![particle(0.001, 0.001, 0.0, 0.0, 0.001); 4];
        a.push(&header(&s, 0), &ps).unwrap();
        let dir = std::env::temp_dir().join(format!(
            "analysis-node-outputs-relax-{}",
            std::process::id()
        ));
        let files = write_epoch_outputs(&s, &a, &dir, &OutputOptions::default()).unwrap();
        assert!(
            files.displacements_csv.is_none()
                && files.displacement_figure.is_none()
                && files.snapshot_figure.is_none()
        );
        assert_eq!(
            std::fs::read_to_string(&files.blocks_csv)
                .unwrap()
                .lines()
                .count(),
            1
        );
        let json = std::fs::read_to_string(&files.summary_json).unwrap();
        assert!(json.contains("\"v1_mm_s\": null") && json.contains("\"done\": false"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
