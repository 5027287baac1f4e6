//! Why a run could not start, or had to stop.

use msgs::ParticleState;
use thiserror::Error;

#[derive(Debug, Clone, Error, PartialEq)]
pub enum EngineError {
    /// The scene's time step is past the integrator's stability bound (docs/model.md §4).
    #[error(
        "time step dt = {dt:.3e} s is past the {integrator} stability bound {bound:.3e} s \
         ({rule}; ω_max = {omega_max:.4e} s⁻¹, c_max = {c_max:.4e} s⁻¹): \
         set run.steps_per_cycle to at least {min_steps_per_cycle} (now {steps_per_cycle})"
    )]
    Unstable {
        integrator: String,
        dt: f64,
        bound: f64,
        rule: String,
        omega_max: f64,
        c_max: f64,
        steps_per_cycle: u64,
        min_steps_per_cycle: u64,
    },
    /// A combination of effects the engine does not integrate (the reason names the key
    /// and the fix).
    #[error("{key} is not supported here: {reason}")]
    Unsupported { key: &'static str, reason: String },
    /// The initial condition could not be built.
    #[error("cannot build the initial condition: {0}")]
    Initial(#[from] InitialError),
    /// A NaN or infinity appeared; the simulation has been rolled back to `last_finite`.
    #[error(
        "non-finite state at step {step}: particle {particle} became {bad:?}; its last finite \
         state (step {last_finite_step}) was {last_finite:?}. The simulation was rolled back to \
         step {last_finite_step}. Usually the step is too coarse for the contacts: raise \
         run.steps_per_cycle"
    )]
    NonFinite {
        step: u64,
        particle: usize,
        bad: ParticleState,
        last_finite_step: u64,
        last_finite: ParticleState,
    },
}

/// A drive change that was refused; the simulation is unchanged.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum DriveError {
    #[error("{what} = {value} is out of range: allowed {allowed}")]
    OutOfRange {
        what: &'static str,
        value: f64,
        allowed: String,
    },
    #[error("{what} = {value} would break the step's stability bound: {reason}")]
    Unstable {
        what: &'static str,
        value: f64,
        reason: String,
    },
}

/// Why the initial condition could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InitialError {
    /// Random placement found no room, or the scene's rows do not fit (the reason says which
    /// key to change).
    #[error("{0}")]
    Placement(String),
    /// `initial.from_file` could not be read (the reason names the file and line).
    #[error("{0}")]
    File(String),
    /// Given states of another count than the scene's.
    #[error("{given} states given for particles.count = {count}")]
    Count { given: usize, count: usize },
    /// A given state with a non-finite value or a diameter ≤ 0.
    #[error("state of particle {particle} is not finite or has diameter ≤ 0")]
    State { particle: usize },
}
