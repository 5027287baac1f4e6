//! Checkpoints of the simulation node: `DIR/sim-node-cNNNNNNNNNN.ckpt` (N: the cycle),
//! written atomically at drive cycle boundaries (the newest few kept), holding the engine ([`Simulation::checkpoint_bytes`]: the state, the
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

const KIND: &str = "sim-node";
/// Checkpoints kept: enough for a lossless analysis that lags by a few cycles to find its own.
const KEEP: usize = 4;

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
    let path = msgs::checkpoint::numbered(dir, KIND, h.cycle);
    c.write(&path)
        .with_context(|| format!("cannot write the checkpoint {}", path.display()))?;
    msgs::checkpoint::prune(dir, KIND, KEEP);
    Ok(())
}

/// The checkpoint at `cycle` in `dir`, or the newest one.
pub fn load(
    dir: &Path,
    cycle: Option<u64>,
    scene: &Scene,
    options: SimOptions,
) -> anyhow::Result<(Simulation, NodeState)> {
    let cycles = msgs::checkpoint::cycles_in(dir, KIND);
    let Some(&newest) = cycles.last() else {
        bail!(
            "{} holds no sim-node checkpoint: --resume DIR needs the --checkpoint-dir of a sim-node that wrote one",
            dir.display()
        );
    };
    let cycle = cycle.unwrap_or(newest);
    if !cycles.contains(&cycle) {
        bail!(
            "{} holds no sim-node checkpoint of cycle {cycle} (it has cycles {cycles:?})",
            dir.display()
        );
    }
    let path = msgs::checkpoint::numbered(dir, KIND, cycle);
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
