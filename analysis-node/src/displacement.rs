//! Displacements of every particle over n cycles (Fig. 1a: 15 cycles, Fig. 3a: 8 cycles).
//!
//! The horizontal displacement comes from `x_unwrapped`, so a particle that crosses the seam
//! of a periodic box moves by its true distance, not by about L. The start position is the
//! wrapped `x`, which is where the arrow of Fig. 1a begins.

use msgs::ParticleState;
use serde::{Deserialize, Serialize};

/// Start and displacement of one particle, m.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Displacement {
    /// Start position (x wrapped into [0, L) for periodic scenes).
    pub x0: f64,
    pub y0: f64,
    /// Unwrapped displacement over the tracked cycles.
    pub dx: f64,
    pub dy: f64,
    pub diameter: f64,
}

/// Displacements of all particles, in id order, between two samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DisplacementSet {
    /// Cycles between the start and the end sample (by cycle index).
    pub cycles: u64,
    pub start_step: u64,
    pub end_step: u64,
    /// Elapsed simulated time, s.
    pub duration: f64,
    pub particles: Vec<Displacement>,
}

/// Remembers the start positions and fills in the displacements when the end sample comes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct DisplacementTracker {
    start_x_unwrapped: Vec<f64>,
    start_cycle: u64,
    start_time: f64,
    finished: bool,
    set: DisplacementSet,
}

impl DisplacementTracker {
    pub(crate) fn with_capacity(particles: usize) -> Self {
        DisplacementTracker {
            start_x_unwrapped: Vec::with_capacity(particles),
            start_cycle: 0,
            start_time: 0.0,
            finished: false,
            set: DisplacementSet {
                cycles: 0,
                start_step: 0,
                end_step: 0,
                duration: 0.0,
                particles: Vec::with_capacity(particles),
            },
        }
    }

    /// Records the start (reuses the buffers of an earlier epoch).
    pub(crate) fn start(&mut self, step: u64, cycle: u64, time: f64, particles: &[ParticleState]) {
        self.start_x_unwrapped.clear();
        self.start_x_unwrapped
            .extend(particles.iter().map(|p| p.x_unwrapped));
        self.set.particles.clear();
        self.set
            .particles
            .extend(particles.iter().map(|p| Displacement {
                x0: p.x,
                y0: p.y,
                dx: 0.0,
                dy: 0.0,
                diameter: p.diameter,
            }));
        self.set.start_step = step;
        self.set.end_step = step;
        self.set.cycles = 0;
        self.set.duration = 0.0;
        self.start_cycle = cycle;
        self.start_time = time;
        self.finished = false;
    }

    /// Fills in the displacements from the end sample; later calls change nothing.
    pub(crate) fn finish(&mut self, step: u64, cycle: u64, time: f64, particles: &[ParticleState]) {
        if self.finished {
            return;
        }
        for ((d, x_start), p) in self
            .set
            .particles
            .iter_mut()
            .zip(&self.start_x_unwrapped)
            .zip(particles)
        {
            d.dx = p.x_unwrapped - x_start;
            d.dy = p.y - d.y0;
        }
        self.set.end_step = step;
        self.set.cycles = cycle - self.start_cycle;
        self.set.duration = time - self.start_time;
        self.finished = true;
    }

    /// Forgets the result (keeps the buffers) for a new epoch.
    pub(crate) fn reset(&mut self) {
        self.finished = false;
    }

    pub(crate) fn start_cycle(&self) -> u64 {
        self.start_cycle
    }

    pub(crate) fn is_finished(&self) -> bool {
        self.finished
    }

    /// The displacements once the end sample has been seen.
    pub(crate) fn result(&self) -> Option<&DisplacementSet> {
        self.finished.then_some(&self.set)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn displacement_across_the_seam_is_the_unwrapped_one() {
        let width = 20.0;
        // Particle 0 starts at x = 19.5 and moves right by 1 across the seam: wrapped x = 0.5.
        let start = [
            ParticleState {
                x: 19.5,
                y: 2.0,
                x_unwrapped: 19.5,
                diameter: 1.1,
                ..Default::default()
            },
            ParticleState {
                x: 5.0,
                y: 1.0,
                x_unwrapped: 5.0 - width,
                diameter: 0.9,
                ..Default::default()
            },
        ];
        let end = [
            ParticleState {
                x: 0.5,
                y: 2.5,
                x_unwrapped: 20.5,
                diameter: 1.1,
                ..Default::default()
            },
            ParticleState {
                x: 4.0,
                y: 3.0,
                x_unwrapped: 4.0 - width,
                diameter: 0.9,
                ..Default::default()
            },
        ];
        let mut t = DisplacementTracker::with_capacity(2);
        t.start(100, 12, 0.24, &start);
        assert!(t.result().is_none());
        t.finish(900, 27, 0.54, &end);
        let set = t.result().unwrap();
        assert_eq!((set.cycles, set.start_step, set.end_step), (15, 100, 900));
        assert!((set.duration - 0.3).abs() < 1e-12);
        let d = set.particles[0];
        assert_eq!(
            (d.x0, d.y0, d.dx, d.dy, d.diameter),
            (19.5, 2.0, 1.0, 0.5, 1.1)
        );
        assert_eq!((set.particles[1].dx, set.particles[1].dy), (-1.0, 2.0));
        // A later end sample does not overwrite the result.
        t.finish(1000, 30, 0.6, &start);
        assert_eq!(t.result().unwrap().end_step, 900);
    }
}
