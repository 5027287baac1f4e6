//! Checkpoints of the simulation node: `DIR/sim-node.ckpt`, written atomically at drive
//! cycle boundaries, holding the engine ([`Simulation::checkpoint_bytes`]: the state, the
//! drive as changed at run time, its revision) and the node's own counters (the next
//! sample's sequence number and the cycle the run counts from). A node resumed from it
//! publishes, from the step after the checkpoint on, the samples (sequence numbers
//! included) the node that was killed would have published.

use std::path::Path;

use anyhow::{bail, Context};
use msgs::checkpoint::{Checkpoint, Stamp};
use msgs::Scene;
use serde::{Deserialize, Serialize};

use crate::engine::{SimOptions, Simulation};

/// The checkpoint's file name in the checkpoint folder.
pub const FILE: &str = "sim-node.ckpt";
const KIND: &str = "sim-node";

/// The node's counters that carry across a resume.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NodeState {
    /// Sequence number of the next sample to publish.
    pub sequence: u64,
    /// The cycle the run's `--cycles` count from.
    pub first_cycle: u64,
}

pub fn save(dir: &Path, scene: &Scene, sim: &Simulation, node: NodeState) -> anyhow::Result<()> {
    let h = sim.header();
    let node_bytes = bincode::serde::encode_to_vec(node, bincode::config::standard())
        .expect("node state encodes");
    let c = Checkpoint::new(Stamp::now(KIND, scene, h.step, h.cycle))
        .with_section("engine", sim.checkpoint_bytes())
        .with_section("node", node_bytes);
    let path = dir.join(FILE);
    c.write(&path)
        .with_context(|| format!("cannot write the checkpoint {}", path.display()))
}

pub fn load(
    dir: &Path,
    scene: &Scene,
    options: SimOptions,
) -> anyhow::Result<(Simulation, NodeState)> {
    let path = dir.join(FILE);
    if !path.is_file() {
        bail!(
            "{} does not exist: --resume DIR needs the --checkpoint-dir of a sim-node that wrote a checkpoint",
            path.display()
        );
    }
    let c = Checkpoint::read(&path, KIND, scene)?;
    let section = |name: &str| {
        c.section(name)
            .with_context(|| format!("{} has no {name} section; it is damaged", path.display()))
    };
    let sim = Simulation::resume(scene, options, section("engine")?)
        .with_context(|| format!("cannot resume from {}", path.display()))?;
    let (node, _): (NodeState, usize) =
        bincode::serde::decode_from_slice(section("node")?, bincode::config::standard())
            .with_context(|| format!("{} has a damaged node section", path.display()))?;
    Ok((sim, node))
}
