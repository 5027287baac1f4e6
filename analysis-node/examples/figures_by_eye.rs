//! The figures of `plot`'s tests, written for a look by eye: Fig. 1a (displacements of two
//! convection cells), Fig. 1b (a snapshot with its velocity field) and Fig. 4 (a series
//! with error bars), as PNG and SVG.
//! `ANALYSIS_NODE_FIGURES=/tmp/figs cargo run --release -p analysis-node --example figures_by_eye`

use std::path::PathBuf;

use analysis_node::field::FieldGrid;
use analysis_node::plot::{
    plot_displacements, plot_series, plot_snapshot_with_field, BoxGeometry, FieldStyle, Marker,
    Series, SeriesPlot, SeriesPoint,
};
use analysis_node::VelocityField;
use msgs::scene::Sides;
// The test data, shared with the unit tests (its `crate::` paths resolve to these).
#[allow(unused_imports)]
use analysis_node::{cycles, displacement};

#[allow(dead_code)]
#[path = "../src/test_support.rs"]
mod test_support;
use test_support::{cells, snapshot};

fn main() {
    let dir = PathBuf::from(
        std::env::var("ANALYSIS_NODE_FIGURES")
            .unwrap_or_else(|_| "/tmp/analysis-node-figures".into()),
    );
    let d0 = 1e-3;
    let geometry = BoxGeometry {
        width: 20.0 * d0,
        d0,
        sides: Sides::Periodic,
    };
    plot_displacements(
        &cells(d0),
        &geometry,
        "Fig. 1a: displacements over 15 cycles",
        &dir.join("fig1a"),
    )
    .unwrap();
    let grid = FieldGrid {
        nx: 20,
        ny: 12,
        bin_width: d0,
        bin_height: d0,
        y_origin: -0.75 * d0,
    };
    let mut field = VelocityField::new(grid);
    let mut moving = snapshot(d0).particles;
    for p in &mut moving {
        let phase = std::f64::consts::TAU * p.x / (20.0 * d0);
        p.vx = 0.01 * phase.sin() * (p.y / d0 / 10.0 - 0.5);
        p.vy = -0.01 * phase.cos();
    }
    field.accumulate(&moving);
    plot_snapshot_with_field(
        &snapshot(d0),
        Some(&field),
        &geometry,
        &FieldStyle::default(),
        "Fig. 1b: snapshot, f = 50 Hz",
        &dir.join("fig1b"),
    )
    .unwrap();
    let plot = SeriesPlot {
        title: "Fig. 4: ⟨E⟩ against γ".into(),
        x_label: "γ / s⁻¹".into(),
        y_label: "⟨E⟩ / (m0·m²/s²)".into(),
        series: vec![Series {
            label: "⟨E⟩".into(),
            points: (1..=6)
                .map(|k| SeriesPoint {
                    x: 100.0 * k as f64,
                    y: 1e-3 * (7.0 - k as f64),
                    error: Some(3e-4),
                })
                .collect(),
            marker: Some(Marker::Square),
            line: false,
        }],
    };
    plot_series(&plot, &dir.join("fig4")).unwrap();
    println!("{}", dir.display());
}
