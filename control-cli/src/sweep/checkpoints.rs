//! How often the points of a sweep write their checkpoints, as flags of `sweep` and `run`.

use anyhow::{bail, Result};

use super::PointCheckpointArgs;

/// Minutes of wall time between two checkpoints of a point unless told otherwise: a killed
/// point loses at most this much, and a small point (seconds) writes none.
pub const DEFAULT_CHECKPOINT_MINUTES: f64 = 5.0;

/// The checkpoint file of a point, as `control-cli run` writes it.
pub const CHECKPOINT: &str = "checkpoint.bin";

/// When every point writes its checkpoint; both `None`: never.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Checkpointing {
    pub every_cycles: Option<u64>,
    pub every_minutes: Option<f64>,
}

impl Default for Checkpointing {
    fn default() -> Checkpointing {
        Checkpointing {
            every_cycles: None,
            every_minutes: Some(DEFAULT_CHECKPOINT_MINUTES),
        }
    }
}

impl Checkpointing {
    /// The schedule of the flags, checked before any point runs.
    pub fn from_args(a: &PointCheckpointArgs) -> Result<Checkpointing> {
        if a.no_checkpoints {
            return Ok(Checkpointing {
                every_cycles: None,
                every_minutes: None,
            });
        }
        if a.checkpoint_every_cycles == Some(0) {
            bail!("--checkpoint-every-cycles must be at least 1 (or pass --no-checkpoints)");
        }
        if let Some(t) = a.checkpoint_every_minutes {
            if !(t.is_finite() && t > 0.0) {
                bail!(
                    "--checkpoint-every-minutes must be a positive number of minutes, got {t} \
                     (or pass --no-checkpoints)"
                );
            }
        }
        Ok(Checkpointing {
            every_cycles: a.checkpoint_every_cycles,
            every_minutes: a
                .checkpoint_every_minutes
                .or(Some(DEFAULT_CHECKPOINT_MINUTES)),
        })
    }

    /// The flags that give this schedule, to `run` and to `sweep` alike.
    pub fn flags(&self) -> Vec<String> {
        let mut f = vec![];
        if let Some(k) = self.every_cycles {
            f.extend(["--checkpoint-every-cycles".to_string(), k.to_string()]);
        }
        if let Some(t) = self.every_minutes {
            f.extend(["--checkpoint-every-minutes".to_string(), t.to_string()]);
        }
        f
    }

    /// `sweep`'s flags for this schedule (`--no-checkpoints` when there is none).
    pub fn sweep_flags(&self) -> Vec<String> {
        match self.flags() {
            f if f.is_empty() => vec!["--no-checkpoints".into()],
            f => f,
        }
    }
}
