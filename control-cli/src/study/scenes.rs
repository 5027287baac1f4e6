//! The scenes of the study, written as TOML and parsed by `msgs::Scene::parse`, so every
//! run goes through the same validation as a user's scene.
//!
//! [`Case`] is a small builder in the manner of the hard-case tests' `Spec`
//! (sim-node/tests/common/mod.rs), which a binary crate cannot import: only the keys the
//! study varies. The Fig. 1 scene is the shipped `scenes/fig1b.toml`, embedded at build time
//! so that the study runs from any directory and always measures the scene users run.

use anyhow::{Context, Result};
use msgs::scene::{IntegratorKind, Scene};
use msgs::ParticleState;

/// scenes/fig1b.toml: N = 200, L = 20 d0, w = 0.5, A0 = 0.5 d0, B = 0.5, 50 Hz, reading C.
pub const FIG1B: &str = include_str!("../../../scenes/fig1b.toml");

/// d0 of every study scene, m.
pub const D0: f64 = 1e-3;

/// (Y s⁻², γ s⁻¹) of the two readings of docs/model.md §3.
pub const READING_C: (f64, f64) = (5e6, 500.0);
pub const READING_A: (f64, f64) = (5e7, 5000.0);

pub const INTEGRATORS: [IntegratorKind; 2] = [IntegratorKind::Gear5, IntegratorKind::Verlet];

/// The Fig. 1 scene with `integrator`, `steps_per_cycle` and further `section.key=value`
/// overrides.
pub fn fig1(integrator: IntegratorKind, steps_per_cycle: u64, extra: &[String]) -> Result<Scene> {
    let mut overrides = vec![
        format!("run.integrator={integrator}"),
        format!("run.steps_per_cycle={steps_per_cycle}"),
    ];
    overrides.extend_from_slice(extra);
    Scene::parse(FIG1B, "scenes/fig1b.toml", &overrides).context("the Fig. 1 scene")
}

/// Every key a study case varies; [`Case::build`] writes the TOML and parses it.
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    pub count: u64,
    pub polydispersity: f64,
    pub seed: u64,
    pub width_d0: f64,
    pub walls: bool,
    pub lid_d0: Option<f64>,
    pub frequency_hz: f64,
    pub amplitude_d0: f64,
    pub modulation: f64,
    pub stiffness: f64,
    pub damping: f64,
    /// γ_s, s⁻¹ (plate, walls and pairs alike).
    pub shear: f64,
    pub gravity: f64,
    pub integrator: IntegratorKind,
    pub steps_per_cycle: u64,
}

impl Case {
    /// A still plate, no gravity, no shear, reading C, a periodic box of 20 d0.
    pub fn quiet(count: u64, integrator: IntegratorKind) -> Case {
        Case {
            count,
            polydispersity: 0.0,
            seed: 1,
            width_d0: 20.0,
            walls: false,
            lid_d0: None,
            frequency_hz: 100.0,
            amplitude_d0: 0.0,
            modulation: 0.0,
            stiffness: READING_C.0,
            damping: READING_C.1,
            shear: 0.0,
            gravity: 0.0,
            integrator,
            steps_per_cycle: 1000,
        }
    }

    /// Sets dt exactly through f (the plate is still, so f means nothing else).
    pub fn with_dt(mut self, dt: f64) -> Case {
        self.frequency_hz = 1.0 / (dt * self.steps_per_cycle as f64);
        self
    }

    pub fn toml(&self) -> String {
        let lid = self
            .lid_d0
            .map(|h| format!("lid_height_d0 = {h:?}"))
            .unwrap_or_default();
        format!(
            r#"[scene]
name = "study"
[particles]
count = {count}
diameter_mm = 1.0
polydispersity = {w:?}
seed = {seed}
[container]
width_d0 = {width:?}
sides = "{sides}"
{lid}
[plate]
frequency_hz = {f:?}
amplitude_d0 = {a:?}
modulation = {b:?}
[contact]
stiffness_per_s2 = {y:?}
normal_damping_per_s = {gamma:?}
shear_damping_per_s = {shear:?}
[gravity]
g_m_s2 = {g:?}
[initial]
placement = "regular"
velocities = "zero"
[run]
integrator = "{integrator}"
steps_per_cycle = {spc}
skip_stability_check = true
"#,
            count = self.count,
            w = self.polydispersity,
            seed = self.seed,
            width = self.width_d0,
            sides = if self.walls { "walls" } else { "periodic" },
            f = self.frequency_hz,
            a = self.amplitude_d0,
            b = self.modulation,
            y = self.stiffness,
            gamma = self.damping,
            shear = self.shear,
            g = self.gravity,
            integrator = self.integrator,
            spc = self.steps_per_cycle,
        )
    }

    /// The scene, always with `run.skip_stability_check`: the study itself compares the step
    /// with the engine's a-priori bound.
    pub fn build(&self) -> Result<Scene> {
        let text = self.toml();
        Scene::parse(&text, "study case", &[]).with_context(|| format!("study scene:\n{text}"))
    }
}

/// A particle state in a frame where x needs no unwrapping.
pub fn state(x: f64, y: f64, vx: f64, vy: f64, diameter: f64) -> ParticleState {
    ParticleState {
        x,
        y,
        vx,
        vy,
        x_unwrapped: x,
        diameter,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_fig1_scene_parses_with_overrides() {
        let s = fig1(IntegratorKind::Verlet, 3000, &["plate.modulation=0".into()]).unwrap();
        assert_eq!(s.particles.count, 200);
        assert_eq!(s.run.steps_per_cycle, 3000);
        assert_eq!(s.plate.modulation, 0.0);
        assert_eq!(s.run.integrator, IntegratorKind::Verlet);
    }

    #[test]
    fn a_case_has_the_step_it_asks_for() {
        let s = Case::quiet(2, IntegratorKind::Gear5)
            .with_dt(3e-6)
            .build()
            .unwrap();
        assert!((s.time_step() / 3e-6 - 1.0).abs() < 1e-12);
        assert!(s.run.skip_stability_check);
    }
}
