//! `sim-node`: the engine of the vibrated granular bed ([`engine`], free of the bus) and the
//! node that publishes it over iceoryx2.

pub mod engine;
#[cfg(feature = "node")]
pub mod node;
