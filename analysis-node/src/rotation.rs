//! The rotation of a run with friction (docs/model.md §9) for its summary: the mean
//! rotational kinetic energy over the measured samples and the spread of ω at the end.
//!
//! Masses follow the translational ⟨E⟩ of the analysis (m_i = (d_i/d0)² m0) and the moment
//! of inertia is a disk's, I_i = ½ m_i r_i², so both energies are in m0·m²/s² and add up.

use msgs::{ParticleState, RotationState};
use serde::{Deserialize, Serialize};

/// Σ ½ I_i ω_i² of one sample, m0·m²/s² (`states` and `rotation` in the same id order).
pub fn rotational_energy(states: &[ParticleState], rotation: &[RotationState], d0: f64) -> f64 {
    let inverse_d0 = 1.0 / d0;
    states
        .iter()
        .zip(rotation)
        .map(|(p, r)| {
            let m = (p.diameter * inverse_d0).powi(2);
            let radius = 0.5 * p.diameter;
            0.25 * m * radius * radius * r.omega * r.omega
        })
        .sum()
}

/// √(Σ v_i² / N) (0 for no value).
fn rms(values: impl ExactSizeIterator<Item = f64>) -> f64 {
    let n = values.len();
    if n == 0 {
        return 0.0;
    }
    let sum: f64 = values.map(|v| v * v).sum();
    (sum / n as f64).sqrt()
}

/// Sums over the measured samples of a run with rotation.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RotationStats {
    d0: f64,
    energy_sum: f64,
    samples: u64,
}

/// The `rotation` block of a run's summary.json (absent for a run without rotation).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RotationSummary {
    /// Mean of Σ ½ I ω² over the samples taken while measuring, m0·m²/s² (none before the
    /// measurement began).
    pub rotational_energy_mean: Option<f64>,
    /// Samples in that mean: every step from the first measured one (a resumed run's
    /// checkpoint carries the sums, so they count the steps before it too).
    pub rotational_energy_samples: u64,
    /// √⟨ω²⟩ over the disks at the run's last step, rad/s.
    pub omega_rms_final_rad_s: f64,
    /// √⟨θ²⟩ over the disks at the run's last step, rad: how far they turned.
    pub angle_rms_final_rad: f64,
}

impl RotationStats {
    pub fn new(d0: f64) -> RotationStats {
        RotationStats {
            d0,
            ..RotationStats::default()
        }
    }

    /// Takes the sample of a measured step.
    pub fn push(&mut self, states: &[ParticleState], rotation: &[RotationState]) {
        self.energy_sum += rotational_energy(states, rotation, self.d0);
        self.samples += 1;
    }

    /// The summary, with the rotation of the run's last step.
    pub fn summary(&self, last: &[RotationState]) -> RotationSummary {
        RotationSummary {
            rotational_energy_mean: (self.samples > 0)
                .then(|| self.energy_sum / self.samples as f64),
            rotational_energy_samples: self.samples,
            omega_rms_final_rad_s: rms(last.iter().map(|r| r.omega)),
            angle_rms_final_rad: rms(last.iter().map(|r| r.angle)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn energy_is_half_i_omega_squared_with_the_analysis_masses() {
        let d0 = 1e-3;
        let p = |d: f64| ParticleState {
            diameter: d,
            ..ParticleState::default()
        };
        let r = |omega: f64| RotationState { omega, angle: 0.0 };
        // I = ½ m r²: d0 at ω = 100 gives ½·½·1·(5e-4)²·1e4 = 6.25e-4; 2 d0 (m = 4,
        // r = 1e-3) at ω = −10 gives ½·½·4·1e-6·100 = 1e-4.
        let e = rotational_energy(&[p(d0), p(2.0 * d0)], &[r(100.0), r(-10.0)], d0);
        assert!((e - 7.25e-4).abs() < 1e-18, "{e}");
        let mut stats = RotationStats::new(d0);
        assert_eq!(stats.summary(&[]).rotational_energy_mean, None);
        stats.push(&[p(d0)], &[r(100.0)]);
        stats.push(&[p(d0)], &[r(0.0)]);
        let last = [
            RotationState {
                omega: 3.0,
                angle: 1.0,
            },
            RotationState {
                omega: -4.0,
                angle: -7.0,
            },
        ];
        let s = stats.summary(&last);
        assert!((s.rotational_energy_mean.unwrap() - 3.125e-4).abs() < 1e-18);
        assert_eq!(s.rotational_energy_samples, 2);
        assert!((s.omega_rms_final_rad_s - 12.5f64.sqrt()).abs() < 1e-15);
        assert!((s.angle_rms_final_rad - 5.0).abs() < 1e-15);
    }
}
