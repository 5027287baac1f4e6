//! The analysis' accumulators as bytes, and an analysis resumed from them bit for bit.
//!
//! The checkpoint is the whole [`CycleAnalysis`]: the stage and cycle bookkeeping of the
//! epoch, the open block's sums, the closed per-cycle blocks, the running means with their
//! blocking levels, the velocity field's sums, the displacement references (unwrapped x and
//! y at the start), the Lagrangian start regions, the end-of-cycle snapshot and the sample
//! and loss counters. Floating-point sums are kept as their bits, so an analysis resumed
//! from a checkpoint and fed the same samples ends with the same numbers as one that was
//! never interrupted.

use msgs::{ParticleState, Scene, StepHeader};
use serde::{Deserialize, Serialize};

use crate::cycles::CycleAnalysis;

/// Why an analysis cannot resume from a checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    #[error("the analysis checkpoint does not decode ({0}); it is damaged or of another layout")]
    Decode(String),
    #[error("the analysis checkpoint does not fit this run: {0}")]
    Mismatch(String),
}

impl CycleAnalysis {
    /// Every accumulator as bytes (see the module docs).
    pub fn checkpoint_bytes(&self) -> Vec<u8> {
        bincode::serde::encode_to_vec(self, bincode::config::standard())
            .expect("analysis state encodes")
    }

    /// The analysis of `scene` as [`CycleAnalysis::checkpoint_bytes`] left it; refused for
    /// another scene.
    pub fn resume(scene: &Scene, bytes: &[u8]) -> Result<CycleAnalysis, ResumeError> {
        let (a, used): (CycleAnalysis, usize) =
            bincode::serde::decode_from_slice(bytes, bincode::config::standard())
                .map_err(|e| ResumeError::Decode(e.to_string()))?;
        if used != bytes.len() {
            return Err(ResumeError::Decode(format!(
                "{} bytes follow its end",
                bytes.len() - used
            )));
        }
        if a.scene_id() != scene.id() {
            return Err(ResumeError::Mismatch(format!(
                "it was written for scene id {:016x}, this scene is {:016x}",
                a.scene_id(),
                scene.id()
            )));
        }
        Ok(a)
    }
}

/// [`StepHeader`] for serde (the wire type stays free of serde).
#[derive(Serialize, Deserialize)]
#[serde(remote = "StepHeader")]
pub(crate) struct HeaderDef {
    step: u64,
    time: f64,
    phase: f64,
    frequency: f64,
    amplitude: f64,
    modulation: f64,
    cycle: u64,
    sequence: u64,
    scene_id: u64,
    drive_revision: u64,
    particle_count: u64,
    time_step: f64,
}

/// `Vec<ParticleState>` for serde, as `[x, y, vx, vy, x_unwrapped, diameter]` rows.
pub(crate) mod states {
    use super::ParticleState;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &[ParticleState], s: S) -> Result<S::Ok, S::Error> {
        v.iter()
            .map(|p| [p.x, p.y, p.vx, p.vy, p.x_unwrapped, p.diameter])
            .collect::<Vec<_>>()
            .serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<ParticleState>, D::Error> {
        let rows = Vec::<[f64; 6]>::deserialize(d)?;
        Ok(rows
            .into_iter()
            .map(|[x, y, vx, vy, x_unwrapped, diameter]| ParticleState {
                x,
                y,
                vx,
                vy,
                x_unwrapped,
                diameter,
            })
            .collect())
    }
}

#[cfg(feature = "node")]
/// Checkpoint kind of the analysis node.
pub(crate) const NODE_KIND: &str = "analysis-node";
#[cfg(feature = "node")]
/// Checkpoints the analysis node keeps.
const NODE_KEEP: usize = 4;

#[cfg(feature = "node")]
/// What the analysis node carries across a resume besides the analysis: the run's summary
/// so far (epochs finished, samples received and lost), the drive revision and sequence
/// number it expects next, and the epochs whose files it wrote.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct NodeState {
    pub analysis: Vec<u8>,
    /// summary.json of the run so far.
    pub summary: String,
    pub revision: Option<u64>,
    pub expected_sequence: Option<u64>,
    pub written: Vec<u64>,
}

#[cfg(feature = "node")]
/// Writes the node's checkpoint at `cycle` into `dir` (atomically) and keeps the newest few.
pub(crate) fn save_node(
    dir: &std::path::Path,
    scene: &Scene,
    header: &StepHeader,
    state: &NodeState,
) -> anyhow::Result<()> {
    use anyhow::Context;
    let c = msgs::checkpoint::Checkpoint::new(msgs::checkpoint::Stamp::now(
        NODE_KIND,
        scene,
        header.step,
        header.cycle,
    ))
    .with_section(
        "node",
        bincode::serde::encode_to_vec(state, bincode::config::standard())
            .expect("node state encodes"),
    );
    let path = msgs::checkpoint::numbered(dir, NODE_KIND, header.cycle);
    c.write(&path)
        .with_context(|| format!("cannot write the checkpoint {}", path.display()))?;
    msgs::checkpoint::prune(dir, NODE_KIND, NODE_KEEP);
    Ok(())
}

#[cfg(feature = "node")]
/// The node's checkpoint at `cycle` in `dir`, or the newest one, checked for `scene`.
pub(crate) fn load_node(
    dir: &std::path::Path,
    cycle: Option<u64>,
    scene: &Scene,
) -> anyhow::Result<(NodeState, CycleAnalysis)> {
    use anyhow::{bail, Context};
    let cycles = msgs::checkpoint::cycles_in(dir, NODE_KIND);
    let Some(&newest) = cycles.last() else {
        bail!(
            "{} holds no analysis-node checkpoint: --resume DIR needs the --checkpoint-dir of an analysis-node that wrote one",
            dir.display()
        );
    };
    let cycle = cycle.unwrap_or(newest);
    if !cycles.contains(&cycle) {
        bail!(
            "{} holds no analysis-node checkpoint of cycle {cycle} (it has cycles {cycles:?})",
            dir.display()
        );
    }
    let path = msgs::checkpoint::numbered(dir, NODE_KIND, cycle);
    let c = msgs::checkpoint::Checkpoint::read(&path, NODE_KIND, scene)?;
    let bytes = c
        .section("node")
        .with_context(|| format!("{} has no node section; it is damaged", path.display()))?;
    let (state, _): (NodeState, usize) =
        bincode::serde::decode_from_slice(bytes, bincode::config::standard())
            .with_context(|| format!("{} has a damaged node section", path.display()))?;
    let analysis = CycleAnalysis::resume(scene, &state.analysis)
        .with_context(|| format!("cannot resume from {}", path.display()))?;
    Ok((state, analysis))
}
