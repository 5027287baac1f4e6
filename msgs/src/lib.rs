#[cfg(feature = "bus")]
pub mod bus;
pub mod checkpoint;
pub mod control;
pub mod scene;
pub mod wire;
pub use scene::Scene;
pub use wire::{ParticleState, RotationState, StepHeader};
