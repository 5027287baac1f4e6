//! Checkpoint files: the container every checkpointing process writes and reads.
//!
//! A file is `MAGIC`, the layout version (u32, little endian) and then, bincode-encoded, a
//! [`Stamp`] saying who wrote it for which scene, and named sections (the engine's state,
//! the analysis' accumulators), each encoded by its owner. The layout is checked before
//! anything else is decoded, so a file of another layout is refused by name rather than
//! misread. A checkpoint resumes only in the build that wrote it (same crate version, same
//! executable bytes) and for the same scene as run (overrides included): floating-point
//! state carried into another build or scene would no longer reproduce the run bit for bit.
//!
//! Files are written atomically: a temporary file beside the target, fsync, rename, fsync of
//! the directory. A process killed at any moment leaves the previous checkpoint or the new
//! one, never a torn file.

use std::fmt;
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::Scene;

/// The first bytes of every checkpoint file.
pub const MAGIC: &[u8; 8] = b"GRANCKPT";

/// Version of the layout of the file and of every section in it; raised with any change
/// to what a section holds.
pub const LAYOUT: u32 = 1;

/// Who wrote a checkpoint, for which scene, and where in the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stamp {
    /// What wrote it: "run", "sim-node" or "analysis-node" (each resumes only its own).
    pub kind: String,
    /// The workspace's crate version.
    pub version: String,
    /// [`build_id`] of the executable that wrote it.
    pub build: String,
    /// The scene as run, bincode ([`Scene::to_bytes`]), so that a refusal can name the keys
    /// that differ.
    pub scene: Vec<u8>,
    /// Completed drive cycles at the checkpoint (⌊φ/2π⌋ of the last step).
    pub cycle: u64,
    /// Steps completed at the checkpoint.
    pub step: u64,
}

/// A checkpoint: its stamp and its sections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    pub stamp: Stamp,
    pub sections: Vec<(String, Vec<u8>)>,
}

/// Why a checkpoint cannot be resumed.
#[derive(Debug)]
pub enum CheckpointError {
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    /// Not a checkpoint, truncated, or a section that does not decode.
    Corrupt { path: PathBuf, reason: String },
    /// Written by another layout, build, kind of process or scene: `what` names it.
    Mismatch { path: PathBuf, what: String },
}

impl fmt::Display for CheckpointError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CheckpointError::Io { path, error } => {
                write!(f, "cannot read checkpoint {}: {error}", path.display())
            }
            CheckpointError::Corrupt { path, reason } => write!(
                f,
                "{} is not a usable checkpoint: {reason}; resume from another checkpoint or start the run again",
                path.display()
            ),
            CheckpointError::Mismatch { path, what } => write!(
                f,
                "checkpoint {} cannot resume this run: {what}; start the run again (without --resume), \
                 or resume with the build and scene that wrote it",
                path.display()
            ),
        }
    }
}

impl std::error::Error for CheckpointError {}

/// Identity of the running executable: FNV-1a over its bytes (computed once per process).
/// Two builds that differ in any byte of code differ here; `unknown` if the executable
/// cannot be read.
pub fn build_id() -> &'static str {
    static ID: OnceLock<String> = OnceLock::new();
    ID.get_or_init(|| {
        let bytes = std::env::current_exe().and_then(fs::read);
        match bytes {
            Ok(b) => {
                // Eight bytes a step: the executable is tens of MB, read once.
                let mut h = 0xcbf2_9ce4_8422_2325_u64;
                let mut chunks = b.chunks_exact(8);
                for c in &mut chunks {
                    let w = u64::from_le_bytes(c.try_into().expect("8 bytes"));
                    h = (h ^ w).wrapping_mul(0x0100_0000_01b3);
                }
                for &x in chunks.remainder() {
                    h = (h ^ x as u64).wrapping_mul(0x0100_0000_01b3);
                }
                format!("{h:016x}-{}", b.len())
            }
            Err(_) => "unknown".to_string(),
        }
    })
}

impl Stamp {
    /// A stamp of this executable for `scene` at `step` and `cycle`.
    pub fn now(kind: &str, scene: &Scene, step: u64, cycle: u64) -> Stamp {
        Stamp {
            kind: kind.to_string(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            build: build_id().to_string(),
            scene: scene.to_bytes(),
            cycle,
            step,
        }
    }
}

impl Checkpoint {
    pub fn new(stamp: Stamp) -> Checkpoint {
        Checkpoint {
            stamp,
            sections: Vec::new(),
        }
    }

    pub fn with_section(mut self, name: &str, bytes: Vec<u8>) -> Checkpoint {
        self.sections.push((name.to_string(), bytes));
        self
    }

    /// The bytes of section `name`, if present.
    pub fn section(&self, name: &str) -> Option<&[u8]> {
        self.sections
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, b)| &b[..])
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&LAYOUT.to_le_bytes());
        let body =
            bincode::serde::encode_to_vec(self, bincode::config::standard()).expect("encodes");
        out.extend_from_slice(&body);
        out
    }

    /// Decodes a checkpoint, checking the magic and the layout before the rest.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Checkpoint, CheckpointError> {
        let corrupt = |reason: String| CheckpointError::Corrupt {
            path: path.to_path_buf(),
            reason,
        };
        if bytes.len() < 12 || &bytes[..8] != MAGIC {
            return Err(corrupt(
                "it does not start with the checkpoint magic".into(),
            ));
        }
        let layout = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
        if layout != LAYOUT {
            return Err(CheckpointError::Mismatch {
                path: path.to_path_buf(),
                what: format!(
                    "it has checkpoint layout {layout}, this build reads layout {LAYOUT}"
                ),
            });
        }
        let (c, used): (Checkpoint, usize) =
            bincode::serde::decode_from_slice(&bytes[12..], bincode::config::standard())
                .map_err(|e| corrupt(format!("it does not decode ({e})")))?;
        if used != bytes.len() - 12 {
            return Err(corrupt(format!(
                "{} bytes follow its end",
                bytes.len() - 12 - used
            )));
        }
        Ok(c)
    }

    /// Writes the checkpoint atomically (see the module docs).
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        write_atomic(path, &self.to_bytes())
    }

    /// Reads the checkpoint at `path` and checks that this executable, as a `kind`
    /// process, may resume it for `scene`; the error names what differs.
    pub fn read(path: &Path, kind: &str, scene: &Scene) -> Result<Checkpoint, CheckpointError> {
        let bytes = fs::read(path).map_err(|error| CheckpointError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        let c = Checkpoint::from_bytes(&bytes, path)?;
        c.check(path, kind, scene)?;
        Ok(c)
    }

    /// Whether this executable, as a `kind` process, may resume this checkpoint for `scene`.
    pub fn check(&self, path: &Path, kind: &str, scene: &Scene) -> Result<(), CheckpointError> {
        let mismatch = |what: String| {
            Err(CheckpointError::Mismatch {
                path: path.to_path_buf(),
                what,
            })
        };
        let s = &self.stamp;
        if s.kind != kind {
            return mismatch(format!("it was written by {}, not by {kind}", s.kind));
        }
        let version = env!("CARGO_PKG_VERSION");
        if s.version != version {
            return mismatch(format!(
                "it was written by version {}, this is version {version}",
                s.version
            ));
        }
        if s.build != build_id() {
            return mismatch(format!(
                "it was written by another build of version {version} (executable {}, this one {})",
                s.build,
                build_id()
            ));
        }
        let now = scene.to_bytes();
        if s.scene != now {
            let what = match Scene::from_bytes(&s.scene) {
                Ok(then) => scene_differences(&then, scene),
                Err(e) => format!("its scene does not decode ({e})"),
            };
            return mismatch(what);
        }
        Ok(())
    }
}

/// Names the keys in which two scenes differ: "the scene differs: plate.frequency_hz is 50
/// in the checkpoint, 60 now".
fn scene_differences(then: &Scene, now: &Scene) -> String {
    let (a, b) = (
        toml::Value::try_from(then).ok(),
        toml::Value::try_from(now).ok(),
    );
    let mut diffs = Vec::new();
    if let (Some(a), Some(b)) = (a, b) {
        diff("", &a, &b, &mut diffs);
    }
    if diffs.is_empty() {
        "the scene differs from the one it was written for".to_string()
    } else {
        format!("the scene differs: {}", diffs.join("; "))
    }
}

fn diff(prefix: &str, a: &toml::Value, b: &toml::Value, out: &mut Vec<String>) {
    match (a, b) {
        (toml::Value::Table(ta), toml::Value::Table(tb)) => {
            let mut keys: Vec<&String> = ta.keys().chain(tb.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match (ta.get(k), tb.get(k)) {
                    (Some(x), Some(y)) => diff(&key, x, y, out),
                    (Some(x), None) => {
                        out.push(format!("{key} is {x} in the checkpoint, unset now"))
                    }
                    (None, Some(y)) => {
                        out.push(format!("{key} is unset in the checkpoint, {y} now"))
                    }
                    (None, None) => {}
                }
            }
        }
        _ if a != b => out.push(format!("{prefix} is {a} in the checkpoint, {b} now")),
        _ => {}
    }
}

/// The file of a `kind` checkpoint at `cycle` in a folder of numbered checkpoints (the bus
/// nodes keep several: a lossless analysis lags the simulation, and both resume from the
/// last cycle they both saved).
pub fn numbered(dir: &Path, kind: &str, cycle: u64) -> PathBuf {
    dir.join(format!("{kind}-c{cycle:010}.ckpt"))
}

/// The cycles of the `kind` checkpoints in `dir`, ascending.
pub fn cycles_in(dir: &Path, kind: &str) -> Vec<u64> {
    let head = format!("{kind}-c");
    let mut cycles: Vec<u64> = fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .filter_map(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    name.strip_prefix(&head)?
                        .strip_suffix(".ckpt")?
                        .parse()
                        .ok()
                })
                .collect()
        })
        .unwrap_or_default();
    cycles.sort_unstable();
    cycles
}

/// Removes every numbered `kind` checkpoint in `dir`: a new run must not leave an earlier
/// run's checkpoints (of later cycles) to be resumed in place of its own.
pub fn remove_all(dir: &Path, kind: &str) {
    prune(dir, kind, 0);
}

/// Removes all but the newest `keep` numbered `kind` checkpoints in `dir`.
pub fn prune(dir: &Path, kind: &str, keep: usize) {
    let cycles = cycles_in(dir, kind);
    for &c in &cycles[..cycles.len().saturating_sub(keep)] {
        let _ = fs::remove_file(numbered(dir, kind, c));
    }
}

/// Writes `bytes` to `path` so that a reader (or a crash) sees the old file or the new one:
/// a temporary file beside it, fsync, rename over it, fsync of the directory.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "checkpoint".into());
    let tmp = dir.join(format!(".{name}.tmp"));
    let result = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        fs::rename(&tmp, path)?;
        // The rename is durable only once the directory is.
        File::open(&dir)?.sync_all()
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> Scene {
        let text = include_str!("../../scenes/fig1b.toml");
        Scene::parse(text, "<test>", &[]).expect("a scene")
    }

    #[test]
    fn round_trip_and_refusals_name_what_differs() {
        let dir = std::env::temp_dir().join(format!("ckpt-msgs-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.bin");
        let s = scene();
        let c = Checkpoint::new(Stamp::now("run", &s, 10, 1)).with_section("x", vec![1, 2, 3]);
        c.write(&path).unwrap();
        let back = Checkpoint::read(&path, "run", &s).unwrap();
        assert_eq!(back, c);
        assert_eq!(back.section("x"), Some(&[1u8, 2, 3][..]));

        let e = Checkpoint::read(&path, "sim-node", &s)
            .unwrap_err()
            .to_string();
        assert!(e.contains("written by run, not by sim-node"), "{e}");

        let mut other = s.clone();
        other.plate.frequency_hz += 1.0;
        let e = Checkpoint::read(&path, "run", &other)
            .unwrap_err()
            .to_string();
        assert!(e.contains("plate.frequency_hz"), "{e}");

        let mut foreign = c.clone();
        foreign.stamp.build = "0000000000000000-1".into();
        foreign.write(&path).unwrap();
        let e = Checkpoint::read(&path, "run", &s).unwrap_err().to_string();
        assert!(e.contains("another build"), "{e}");

        let mut bytes = c.to_bytes();
        bytes[8] = 99;
        fs::write(&path, &bytes).unwrap();
        let e = Checkpoint::read(&path, "run", &s).unwrap_err().to_string();
        assert!(e.contains("layout 99"), "{e}");

        fs::write(&path, &c.to_bytes()[..20]).unwrap();
        let e = Checkpoint::read(&path, "run", &s).unwrap_err().to_string();
        assert!(e.contains("does not decode"), "{e}");
        fs::remove_dir_all(&dir).unwrap();
    }
}
