//! The points of a sweep: the varied keys and their values, the points (cartesian product
//! times the seeds), their folders, the shards, and `sweep plan`'s text.

use anyhow::{anyhow, bail, Context, Result};
use msgs::Scene;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::*;

/// One varied key and its values, as text (they go to `--set` unchanged).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Vary {
    pub key: String,
    pub values: Vec<String>,
}

/// Parses `KEY=START:STOP:STEP` (numbers, STOP included when it is within 1e-9 steps of a
/// grid point) or `KEY=V1,V2,...` (any values, e.g. `initial.placement=regular,random`).
pub fn parse_vary(spec: &str) -> Result<Vary> {
    let (key, values) = spec.split_once('=').ok_or_else(|| {
        anyhow!("--vary {spec}: expected KEY=START:STOP:STEP or KEY=V1,V2, e.g. --vary plate.frequency_hz=20:100:10")
    })?;
    let key = key.trim();
    if key.split('.').count() != 2 || key.split('.').any(|p| p.is_empty()) {
        bail!("--vary {spec}: the key must be `section.key`, e.g. plate.frequency_hz");
    }
    let values = values.trim();
    let values = if values.contains(':') {
        let parts: Vec<&str> = values.split(':').collect();
        let nums: Vec<f64> = parts
            .iter()
            .map(|p| p.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| anyhow!("--vary {spec}: a range is START:STOP:STEP with numbers"))?;
        let [start, stop, step] = nums[..] else {
            bail!("--vary {spec}: a range is START:STOP:STEP (three numbers)");
        };
        if !(step > 0.0 && step.is_finite() && start.is_finite() && stop.is_finite()) {
            bail!("--vary {spec}: STEP must be a positive number");
        }
        if stop < start {
            bail!("--vary {spec}: STOP must not be below START");
        }
        let count = ((stop - start) / step + 1e-9).floor() as u64 + 1;
        if count > 100_000 {
            bail!("--vary {spec}: {count} values; that is more than 100000");
        }
        (0..count)
            .map(|i| number_text(start + i as f64 * step))
            .collect()
    } else {
        values
            .split(',')
            .map(|v| v.trim().to_string())
            .filter(|v| !v.is_empty())
            .collect::<Vec<_>>()
    };
    if values.is_empty() {
        bail!("--vary {spec}: no values");
    }
    Ok(Vary {
        key: key.to_string(),
        values,
    })
}

/// The shortest text of a number after rounding to 12 significant digits, so that
/// 0.3 + 4 · 0.1 reads `0.7` and not `0.7000000000000001`.
pub(super) fn number_text(v: f64) -> String {
    let rounded: f64 = format!("{v:.11e}").parse().expect("a formatted f64 parses");
    format!("{rounded}")
}

/// The paper's symbol for the keys it names, else the key's last part.
pub fn short_name(key: &str) -> String {
    match key {
        "plate.frequency_hz" => "f",
        "plate.amplitude_d0" => "A0",
        "plate.modulation" => "B",
        "contact.normal_damping_per_s" => "gamma",
        "contact.shear_damping_per_s" => "gamma_s",
        "contact.shear_damping_times_frequency" => "gamma_s_f",
        "contact.stiffness_per_s2" => "Y",
        "particles.polydispersity" => "w",
        "particles.count" => "N",
        "container.width_d0" => "L",
        other => other.rsplit('.').next().unwrap_or(other),
    }
    .to_string()
}

/// A value as part of a folder name: anything but `[A-Za-z0-9.+-]` becomes `-`.
pub(super) fn name_part(value: &str) -> String {
    value
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '+' | '-') {
                c
            } else {
                '-'
            }
        })
        .collect()
}

/// One run of the sweep.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Point {
    /// Position in the full sweep (shards select by it).
    pub index: usize,
    /// Folder name, e.g. `f=20_A0=0.3_seed=1`.
    pub name: String,
    /// The varied keys and their values, in --vary order.
    pub params: Vec<(String, String)>,
    pub seed: u64,
}

impl Point {
    /// The `--set`s of this point: its parameters, then its seed.
    pub fn overrides(&self) -> Vec<String> {
        self.params
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .chain(std::iter::once(format!("particles.seed={}", self.seed)))
            .collect()
    }
}

/// A sweep: scene, varied keys, seeds, common overrides and where the points go.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepSpec {
    pub scene: PathBuf,
    pub varies: Vec<Vary>,
    pub seeds: Vec<u64>,
    pub overrides: Vec<String>,
    pub out: PathBuf,
    pub raise_steps: bool,
}

impl SweepSpec {
    pub fn from_args(scene: &Path, def: &SweepDefArgs) -> Result<SweepSpec> {
        let varies = def
            .vary
            .iter()
            .map(|v| parse_vary(v))
            .collect::<Result<Vec<_>>>()?;
        if def.seeds == 0 {
            bail!("--seeds must be at least 1");
        }
        let out = match &def.out {
            Some(o) => o.clone(),
            None => {
                let stem = scene
                    .file_stem()
                    .map(|s| s.to_string_lossy().to_string())
                    .unwrap_or_else(|| "sweep".into());
                PathBuf::from("out/sweep").join(stem)
            }
        };
        let spec = SweepSpec {
            scene: scene.to_path_buf(),
            varies,
            seeds: (def.first_seed..def.first_seed + def.seeds).collect(),
            overrides: def.overrides.clone(),
            out,
            raise_steps: def.raise_steps,
        };
        spec.check()?;
        Ok(spec)
    }

    fn check(&self) -> Result<()> {
        let mut keys: Vec<&str> = self.varies.iter().map(|v| v.key.as_str()).collect();
        keys.push("particles.seed");
        for (i, k) in keys.iter().enumerate() {
            if keys[..i].contains(k) {
                bail!("--vary {k} is given twice (or is particles.seed, which --seeds sets)");
            }
            if let Some(o) = self
                .overrides
                .iter()
                .find(|o| o.split('=').next().map(str::trim) == Some(k))
            {
                bail!("--set {o} and --vary/--seeds both set {k}; drop one");
            }
        }
        let names: Vec<String> = self.varies.iter().map(|v| short_name(&v.key)).collect();
        for (i, n) in names.iter().enumerate() {
            if names[..i].contains(n) || n == "seed" {
                bail!("two varied keys share the folder-name part `{n}`; vary them in two sweeps");
            }
        }
        Ok(())
    }

    /// Every point, the first --vary outermost and the seed innermost.
    pub fn points(&self) -> Vec<Point> {
        let mut combos: Vec<Vec<(String, String)>> = vec![vec![]];
        for v in &self.varies {
            combos = combos
                .into_iter()
                .flat_map(|c| {
                    v.values.iter().map(move |value| {
                        let mut c = c.clone();
                        c.push((v.key.clone(), value.clone()));
                        c
                    })
                })
                .collect();
        }
        let mut points = Vec::with_capacity(combos.len() * self.seeds.len());
        for params in combos {
            for &seed in &self.seeds {
                let mut name = String::new();
                for (k, v) in &params {
                    let _ = write!(name, "{}={}_", short_name(k), name_part(v));
                }
                let _ = write!(name, "seed={seed}");
                points.push(Point {
                    index: points.len(),
                    name,
                    params: params.clone(),
                    seed,
                });
            }
        }
        points
    }

    /// The scene of a point (common overrides first, then the point's own).
    pub fn scene_of(&self, point: &Point, extra: &[String]) -> Result<Scene> {
        let overrides: Vec<String> = self
            .overrides
            .iter()
            .cloned()
            .chain(point.overrides())
            .chain(extra.iter().cloned())
            .collect();
        Scene::load(&self.scene, &overrides).with_context(|| format!("point {}", point.name))
    }
}

/// Shard `index` of `count`, 0-based.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// `I/N` with I counted from `base` (0, or 1 for Slurm arrays numbered 1..N).
    pub fn parse(spec: &str, base: usize) -> Result<Shard> {
        let (i, n) = spec
            .split_once('/')
            .ok_or_else(|| anyhow!("--shard {spec}: expected I/N, e.g. --shard 0/10"))?;
        let i: usize = i
            .trim()
            .parse()
            .map_err(|_| anyhow!("--shard {spec}: I is not a whole number"))?;
        let n: usize = n
            .trim()
            .parse()
            .map_err(|_| anyhow!("--shard {spec}: N is not a whole number"))?;
        if n == 0 {
            bail!("--shard {spec}: N must be at least 1");
        }
        if base > 1 {
            bail!("--shard-base is 0 or 1");
        }
        if i < base || i - base >= n {
            bail!(
                "--shard {spec}: with --shard-base {base} I runs from {base} to {} \
                 (Slurm ids from 1: --shard-base 1; from 0: the default)",
                n - 1 + base
            );
        }
        Ok(Shard {
            index: i - base,
            count: n,
        })
    }

    pub fn contains(&self, point: &Point) -> bool {
        point.index % self.count == self.index
    }
}

pub(super) fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// `sweep SCENE --vary ... --out DIR` and its checkpoint flags as text, for the plan's
/// commands.
pub(super) fn sweep_command(
    spec: &SweepSpec,
    def: &SweepDefArgs,
    checkpoints: &Checkpointing,
) -> String {
    let mut parts = vec![
        "control-cli".to_string(),
        "sweep".into(),
        shell_quote(&spec.scene.display().to_string()),
    ];
    for v in &def.vary {
        parts.push(format!("--vary {}", shell_quote(v)));
    }
    if def.seeds != 1 {
        parts.push(format!("--seeds {}", def.seeds));
    }
    if def.first_seed != 1 {
        parts.push(format!("--first-seed {}", def.first_seed));
    }
    for o in &def.overrides {
        parts.push(format!("--set {}", shell_quote(o)));
    }
    if def.raise_steps {
        parts.push("--raise-steps".into());
    }
    parts.push(format!(
        "--out {}",
        shell_quote(&spec.out.display().to_string())
    ));
    parts.extend(checkpoints.sweep_flags());
    parts.join(" ")
}

/// Seconds before its time limit at which Slurm tells a task (USR1) to checkpoint its running
/// point and requeue itself: time for the point to reach its next cycle boundary.
pub const REQUEUE_LEAD_S: u64 = 120;

/// A Slurm array script or one command per shard. Both fix the shard count, so that one
/// task or line run again (`sbatch --array=K`, a requeue, the same line) does exactly its own
/// points: the finished ones are skipped, the others resume from their checkpoints.
pub fn plan_text(
    spec: &SweepSpec,
    def: &SweepDefArgs,
    checkpoints: &Checkpointing,
    emit: Emit,
    shards: Option<usize>,
) -> Result<String> {
    let points = spec.points();
    let n = shards.unwrap_or(points.len()).clamp(1, points.len().max(1));
    let base = sweep_command(spec, def, checkpoints);
    let mut text = String::new();
    match emit {
        Emit::List => {
            for i in 0..n {
                let _ = writeln!(text, "{base} --jobs 1 --shard {i}/{n}");
            }
        }
        Emit::Slurm => {
            // Cost estimate from the points as they stand (done ones cost nothing).
            let mut cost = 0.0f64;
            let mut refused = 0;
            for p in &points {
                match assess(spec, p)? {
                    Readiness::Runnable { cost: c, .. } => cost += c,
                    Readiness::Refused(..) => refused += 1,
                    Readiness::Done => {}
                }
            }
            // About 2e7 particle-steps per second per core (BENCHMARKS.md, N = 200, Gear);
            // twice that as the limit, and at least ten minutes.
            let per_task_s = cost / 2e7 / n as f64;
            let minutes = ((2.0 * per_task_s / 60.0).ceil() as u64).max(10);
            let name = spec
                .scene
                .file_stem()
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_else(|| "sweep".into());
            let out = shell_quote(&spec.out.display().to_string());
            let last = n - 1;
            let _ = writeln!(text, "#!/bin/bash");
            let _ = writeln!(
                text,
                "# {} points ({} refused by the stability bound) in {n} array tasks; \
                 about {:.0} core-seconds of simulation in all.",
                points.len(),
                refused,
                cost / 2e7
            );
            let _ = writeln!(
                text,
                "# Submit with `sbatch THIS`; afterwards: control-cli sweep collect {out}"
            );
            let _ = writeln!(
                text,
                "# Task K (0 to {last}) runs the points k with k mod {n} = K. Run task K alone \
                 again with `sbatch --array=K THIS`."
            );
            let _ = writeln!(
                text,
                "# A task run again (resubmitted, `scontrol requeue`d, requeued after a node \
                 failure) skips its finished points and resumes the others from their \
                 checkpoints; near its time limit a task checkpoints and requeues itself."
            );
            let _ = writeln!(
                text,
                "# Create {out} first (Slurm opens --output before the script runs); \
                 control-cli must be on PATH."
            );
            let _ = writeln!(text, "#SBATCH --job-name=sweep-{name}");
            let _ = writeln!(text, "#SBATCH --array=0-{last}");
            let _ = writeln!(text, "#SBATCH --ntasks=1");
            let _ = writeln!(text, "#SBATCH --cpus-per-task=1");
            let _ = writeln!(
                text,
                "#SBATCH --time={:02}:{:02}:00",
                minutes / 60,
                minutes % 60
            );
            let _ = writeln!(
                text,
                "#SBATCH --output={}/slurm-%A_%a.log",
                spec.out.display()
            );
            let _ = writeln!(text, "#SBATCH --open-mode=append");
            let _ = writeln!(text, "#SBATCH --requeue");
            let _ = writeln!(text, "#SBATCH --signal=B:USR1@{REQUEUE_LEAD_S}");
            let _ = writeln!(text, "set -euo pipefail");
            let _ = writeln!(text, "shards={n}");
            let _ = writeln!(
                text,
                "task=${{SLURM_ARRAY_TASK_ID:?this is a Slurm array job: sbatch it (sbatch --array=K reruns task K alone)}}"
            );
            let _ = writeln!(
                text,
                "if [ \"$task\" -ge \"$shards\" ]; then echo \"task $task: this sweep has tasks 0 to {last}\" >&2; exit 2; fi"
            );
            let _ = writeln!(text, "mkdir -p {out}");
            let _ = writeln!(
                text,
                "# USR1 comes {REQUEUE_LEAD_S} s before the time limit (--signal above): the sweep \
                 passes it on to its running point, which writes a checkpoint at its next cycle \
                 boundary and stops; then back into the queue, to resume from there."
            );
            let _ = writeln!(text, "requeue() {{");
            let _ = writeln!(
                text,
                "  echo \"sweep: the time limit is near; checkpointing and requeueing task $task\""
            );
            let _ = writeln!(text, "  kill -USR1 \"$sweep\" 2>/dev/null || true");
            let _ = writeln!(text, "  wait \"$sweep\" || true");
            let _ = writeln!(text, "  scontrol requeue \"${{SLURM_ARRAY_JOB_ID}}_$task\"");
            let _ = writeln!(text, "}}");
            let _ = writeln!(text, "trap requeue USR1");
            let _ = writeln!(
                text,
                "echo \"sweep: task $task of {n}, attempt $((${{SLURM_RESTART_COUNT:-0}} + 1))\""
            );
            // In the background, so that the trap runs as soon as the signal comes; the shell
            // then waits on, so that the sweep stays its child until Slurm ends them together
            // (a shell that left first would orphan the sweep out of the task's reach).
            let _ = writeln!(text, "{base} --jobs 1 --shard \"$task/$shards\" &");
            let _ = writeln!(text, "sweep=$!");
            let _ = writeln!(
                text,
                "# `wait` returns early when a trap ran; wait on while the sweep runs, so that it never outlives this shell."
            );
            let _ = writeln!(text, "until wait \"$sweep\"; do");
            let _ = writeln!(text, "  status=$?");
            let _ = writeln!(text, "  kill -0 \"$sweep\" 2>/dev/null || exit \"$status\"");
            let _ = writeln!(text, "done");
        }
    }
    Ok(text)
}
