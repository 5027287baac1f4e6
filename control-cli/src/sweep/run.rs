//! Running a sweep: which points are ready, refused or done, the pool of headless child
//! processes (one per point), their records and the report at the end.

use anyhow::{bail, Context, Result};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{Deserialize, Serialize};
use sim_node::engine::{Physics, StepBound};
use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use super::*;

#[derive(Debug, Clone)]
pub struct ExecOptions {
    pub jobs: usize,
    pub shard: Option<Shard>,
    pub figures: bool,
    pub checkpoints: Checkpointing,
    /// The binary whose `run` the children call (default: this one).
    pub exe: Option<PathBuf>,
}

impl ExecOptions {
    pub fn from_args(a: &ExecArgs) -> Result<ExecOptions> {
        let jobs = match a.jobs {
            Some(0) => bail!("--jobs must be at least 1"),
            Some(j) => j,
            None => default_jobs(),
        };
        Ok(ExecOptions {
            jobs,
            shard: a
                .shard
                .as_deref()
                .map(|s| Shard::parse(s, a.shard_base))
                .transpose()?,
            figures: a.figures,
            checkpoints: Checkpointing::from_args(&a.checkpoints)?,
            exe: None,
        })
    }
}

pub fn default_jobs() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// What `point.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PointRecord {
    #[serde(flatten)]
    pub point: Point,
    pub scene: PathBuf,
    /// Every `--set` the child got, in order.
    pub overrides: Vec<String>,
    pub steps_per_cycle: u64,
    /// Steps per cycle of the scene when --raise-steps raised them.
    pub raised_from: Option<u64>,
}

/// What a refused point's `refused.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Refusal {
    pub reason: String,
    pub steps_per_cycle: u64,
    pub min_steps_per_cycle: u64,
}

/// Where a point stands before the sweep runs it.
#[derive(Debug, Clone, PartialEq)]
pub enum Readiness {
    /// summary.json exists.
    Done,
    /// To run with these extra overrides and this many steps per cycle.
    Runnable {
        extra: Vec<String>,
        steps_per_cycle: u64,
        raised_from: Option<u64>,
        /// Particle-steps, for the progress bar.
        cost: f64,
    },
    /// Past the stability bound.
    Refused(String, u64, u64),
}

pub const SUMMARY: &str = "summary.json";
pub const POINT: &str = "point.json";
pub const REFUSED: &str = "refused.json";
pub const FAILED: &str = "failed.txt";

/// Whether a point is done, runnable (and how) or refused; a scene that does not load at
/// all (a typo in a key), or a finished point of another scene in the folder, is an error for
/// the whole sweep.
pub fn assess(spec: &SweepSpec, point: &Point) -> Result<Readiness> {
    let readiness = assess_run(spec, point)?;
    let summary = spec.out.join(&point.name).join(SUMMARY);
    if !summary.exists() {
        return Ok(readiness);
    }
    let extra = match &readiness {
        Readiness::Runnable { extra, .. } => extra.clone(),
        _ => vec![],
    };
    let differences = scene_differences(&summary, &spec.scene_of(point, &extra)?)?;
    if !differences.is_empty() {
        bail!(
            "{} holds the result of another scene ({}); this sweep would mix it with its own \
             points: choose another --out, or delete that folder to run the point again",
            summary.parent().unwrap_or(&summary).display(),
            differences.join(", ")
        );
    }
    Ok(Readiness::Done)
}

/// The keys whose values differ between the scene a finished point ran (its summary.json)
/// and `scene`, as `section.key is X there, Y now`. Keys only one side knows (a summary of an
/// older build) are not compared.
fn scene_differences(summary: &Path, scene: &msgs::Scene) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(summary)
        .with_context(|| format!("cannot read {}", summary.display()))?;
    let done: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{} does not parse", summary.display()))?;
    // Through the same text as the summary's, so that equal numbers compare equal.
    let now: serde_json::Value = serde_json::from_str(&serde_json::to_string(scene)?)?;
    let (Some(done), Some(now)) = (
        done.get("scene").and_then(|s| s.as_object()),
        now.as_object(),
    ) else {
        return Ok(vec![]);
    };
    let mut out = vec![];
    for (section, was) in done {
        let Some(is) = now.get(section) else {
            continue;
        };
        match (was.as_object(), is.as_object()) {
            (Some(was), Some(is)) => {
                for (key, a) in was {
                    if let Some(b) = is.get(key).filter(|b| *b != a) {
                        out.push(format!("{section}.{key} is {a} there, {b} now"));
                    }
                }
            }
            _ if was != is => out.push(format!("{section} is {was} there, {is} now")),
            _ => {}
        }
    }
    Ok(out)
}

/// How a point would run: with which steps per cycle, or refused by the stability bound.
fn assess_run(spec: &SweepSpec, point: &Point) -> Result<Readiness> {
    let scene = spec.scene_of(point, &[])?;
    let physics = Physics::from_scene(&scene);
    let bound = StepBound::of(
        &physics,
        scene.particles.count as usize,
        physics.shear_damping,
    );
    let cost = |spc: u64| {
        ((scene.run.relax_cycles + scene.run.measure_cycles) * spc) as f64
            * scene.particles.count as f64
    };
    let spc = scene.run.steps_per_cycle;
    if bound.admits(scene.time_step()) || scene.run.skip_stability_check {
        return Ok(Readiness::Runnable {
            extra: vec![],
            steps_per_cycle: spc,
            raised_from: None,
            cost: cost(spc),
        });
    }
    let min = bound.min_steps_per_cycle(scene.plate.frequency_hz);
    if spec.raise_steps {
        let raised = min.div_ceil(100) * 100;
        return Ok(Readiness::Runnable {
            extra: vec![format!("run.steps_per_cycle={raised}")],
            steps_per_cycle: raised,
            raised_from: Some(spc),
            cost: cost(raised),
        });
    }
    Ok(Readiness::Refused(
        format!(
            "dt = {:.3e} s is past the {} bound {:.3e} s ({}; ω_max = {:.3e} s⁻¹, c_max = {:.3e} s⁻¹): \
             needs run.steps_per_cycle ≥ {min} (the scene has {spc}); rerun with --raise-steps or --set run.steps_per_cycle={min}",
            scene.time_step(),
            scene.run.integrator,
            bound.limit,
            bound.rule,
            bound.omega_max,
            bound.c_max,
        ),
        spc,
        min,
    ))
}

/// What a sweep did.
#[derive(Debug, Default, Clone)]
pub struct Report {
    pub total: usize,
    pub in_shard: usize,
    pub ran: Vec<String>,
    /// Points (run or failed) that continued from their checkpoint.
    pub resumed: Vec<String>,
    /// Points that wrote a checkpoint and stopped on SIGUSR1, and whether one came.
    pub stopped: Vec<String>,
    pub stop_requested: bool,
    pub skipped: Vec<String>,
    /// (point, reason)
    pub refused: Vec<(String, String)>,
    pub failed: Vec<(String, String)>,
    pub wall_seconds: f64,
    pub jobs: usize,
}

impl Report {
    pub fn print(&self) {
        eprintln!(
            "sweep: {} points, {} in this shard: {} run ({} resumed from a checkpoint), {} already done, {} refused, {} failed ({:.1} s wall on {} jobs)",
            self.total,
            self.in_shard,
            self.ran.len(),
            self.resumed.len(),
            self.skipped.len(),
            self.refused.len(),
            self.failed.len(),
            self.wall_seconds,
            self.jobs
        );
        for (p, r) in &self.refused {
            eprintln!("refused {p}: {r}");
        }
        for (p, r) in &self.failed {
            eprintln!("failed  {p}: {r}");
        }
        if self.stop_requested {
            eprintln!(
                "stopped on SIGUSR1: {} points wrote a checkpoint and stopped ({}); run the same \
                 command again to continue them",
                self.stopped.len(),
                self.stopped.join(", ")
            );
        }
    }

    pub fn into_result(self) -> Result<()> {
        if self.stop_requested {
            bail!(
                "stopped on SIGUSR1 before every point was done; run the same command again to \
                 continue from the checkpoints"
            );
        }
        if self.refused.is_empty() && self.failed.is_empty() {
            Ok(())
        } else {
            bail!(
                "{} points refused and {} failed (listed above, and in points.csv with their reasons)",
                self.refused.len(),
                self.failed.len()
            )
        }
    }
}

/// Runs the points of `spec` (of the shard, if any) that are not done, `jobs` at a time.
pub fn execute(spec: &SweepSpec, opts: &ExecOptions) -> Result<Report> {
    let started = Instant::now();
    std::fs::create_dir_all(&spec.out)
        .with_context(|| format!("cannot create {}", spec.out.display()))?;
    let all = spec.points();
    let mut report = Report {
        total: all.len(),
        jobs: opts.jobs,
        ..Default::default()
    };
    // Every point first: a point that cannot be part of this sweep stops it before any runs.
    let assessed = all
        .into_iter()
        .filter(|p| opts.shard.is_none_or(|s| s.contains(p)))
        .map(|p| assess(spec, &p).map(|r| (p, r)))
        .collect::<Result<Vec<_>>>()?;
    let mut todo = vec![];
    for (point, readiness) in assessed {
        report.in_shard += 1;
        let dir = spec.out.join(&point.name);
        match readiness {
            Readiness::Done => {
                // A finished point without point.json (a child's --force used to remove it)
                // is still collected.
                if !dir.join(POINT).exists() {
                    let (extra, steps, raised_from) = match assess_run(spec, &point)? {
                        Readiness::Runnable {
                            extra,
                            steps_per_cycle,
                            raised_from,
                            ..
                        } => (extra, steps_per_cycle, raised_from),
                        _ => (
                            vec![],
                            spec.scene_of(&point, &[])?.run.steps_per_cycle,
                            None,
                        ),
                    };
                    write_json(
                        &dir.join(POINT),
                        &record(spec, &point, &extra, steps, raised_from),
                    )?;
                }
                report.skipped.push(point.name.clone());
            }
            Readiness::Refused(reason, steps, min) => {
                std::fs::create_dir_all(&dir)?;
                write_json(&dir.join(POINT), &record(spec, &point, &[], steps, None))?;
                write_json(
                    &dir.join(REFUSED),
                    &Refusal {
                        reason: reason.clone(),
                        steps_per_cycle: steps,
                        min_steps_per_cycle: min,
                    },
                )?;
                report.refused.push((point.name.clone(), reason));
            }
            Readiness::Runnable {
                extra,
                steps_per_cycle,
                raised_from,
                cost,
            } => {
                std::fs::create_dir_all(&dir)?;
                let _ = std::fs::remove_file(dir.join(REFUSED));
                let _ = std::fs::remove_file(dir.join(FAILED));
                let resume = dir.join(CHECKPOINT).is_file();
                if !resume {
                    // What a killed attempt without a checkpoint left is of no use; the sweep
                    // clears it (the child's --force would take point.json with it).
                    crate::outdir::clear_results(&dir).with_context(|| {
                        format!("cannot clear the earlier attempt in {}", dir.display())
                    })?;
                }
                let rec = record(spec, &point, &extra, steps_per_cycle, raised_from);
                write_json(&dir.join(POINT), &rec)?;
                todo.push((rec, cost, resume));
            }
        }
    }
    if todo.is_empty() {
        report.wall_seconds = started.elapsed().as_secs_f64();
        return Ok(report);
    }
    let exe = match &opts.exe {
        Some(e) => e.clone(),
        None => std::env::current_exe().context("cannot find this binary to run the points")?,
    };
    let total_cost: f64 = todo.iter().map(|(_, c, _)| c).sum();
    let multi = MultiProgress::new();
    if !std::io::stderr().is_terminal() {
        multi.set_draw_target(ProgressDrawTarget::hidden());
    }
    // The bar counts particle-steps (in millions) so that the ETA weighs long points more.
    let bar = multi.add(ProgressBar::new((total_cost / 1e6).ceil().max(1.0) as u64));
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{elapsed_precise}] {wide_bar} {msg}, ETA {eta}")
            .expect("valid template"),
    );
    bar.set_prefix(spec.out.display().to_string());
    let n_todo = todo.len();
    bar.set_message(format!("0/{n_todo} points"));
    bar.enable_steady_tick(Duration::from_millis(500));
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    stop::catch();
    let children = stop::Children::default();
    let workers = opts.jobs.min(n_todo);
    let working = AtomicUsize::new(workers);
    // (point, resumed, outcome)
    type Outcome = (String, bool, Result<(), PointError>);
    let results: Mutex<Vec<Outcome>> = Mutex::new(vec![]);
    let say = |msg: String| {
        if multi.is_hidden() {
            eprintln!("{msg}");
        } else {
            let _ = multi.println(msg);
        }
    };
    std::thread::scope(|s| {
        // Passes a SIGUSR1 on to the children until the last worker is done.
        s.spawn(|| {
            while working.load(Ordering::SeqCst) > 0 {
                children.pass_on();
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        for _ in 0..workers {
            s.spawn(|| {
                let line = multi.add(ProgressBar::new_spinner());
                line.set_style(
                    ProgressStyle::with_template("  {spinner} {elapsed:>4} {msg}")
                        .expect("valid template"),
                );
                loop {
                    if stop::requested() {
                        break;
                    }
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    let Some((rec, cost, resume)) = todo.get(k) else {
                        break;
                    };
                    line.reset_elapsed();
                    line.set_message(rec.point.name.clone());
                    line.enable_steady_tick(Duration::from_millis(250));
                    let t0 = Instant::now();
                    let child = PointRun {
                        figures: opts.figures,
                        checkpoints: opts.checkpoints,
                        resume: *resume,
                    };
                    let outcome = run_point(&exe, spec, rec, &child, &children);
                    let done = finished.fetch_add(1, Ordering::SeqCst) + 1;
                    bar.inc((cost / 1e6).round() as u64);
                    bar.set_message(format!("{done}/{n_todo} points"));
                    say(format!(
                        "[{done}/{n_todo}] {} {}{} in {:.1} s",
                        rec.point.name,
                        match outcome {
                            Ok(()) => "done",
                            Err(PointError::Stopped(_)) => "stopped at its checkpoint",
                            Err(PointError::Failed(_)) => "FAILED",
                        },
                        if *resume {
                            " (resumed from its checkpoint)"
                        } else {
                            ""
                        },
                        t0.elapsed().as_secs_f64()
                    ));
                    results
                        .lock()
                        .expect("no panics while holding the lock")
                        .push((rec.point.name.clone(), *resume, outcome));
                }
                line.finish_and_clear();
                working.fetch_sub(1, Ordering::SeqCst);
            });
        }
    });
    bar.finish_and_clear();
    for (name, resumed, outcome) in results.into_inner().expect("threads joined") {
        if resumed {
            report.resumed.push(name.clone());
        }
        match outcome {
            Ok(()) => report.ran.push(name),
            Err(PointError::Stopped(_)) => report.stopped.push(name),
            Err(PointError::Failed(e)) => report.failed.push((name, e)),
        }
    }
    report.stop_requested = stop::requested();
    report.wall_seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// Why a point did not finish.
#[derive(Debug, Clone, PartialEq)]
pub enum PointError {
    /// SIGUSR1 asked it to stop (at a checkpoint, when it writes them).
    Stopped(String),
    Failed(String),
}

pub(super) fn record(
    spec: &SweepSpec,
    point: &Point,
    extra: &[String],
    steps_per_cycle: u64,
    raised_from: Option<u64>,
) -> PointRecord {
    PointRecord {
        point: point.clone(),
        scene: spec.scene.clone(),
        overrides: spec
            .overrides
            .iter()
            .cloned()
            .chain(point.overrides())
            .chain(extra.iter().cloned())
            .collect(),
        steps_per_cycle,
        raised_from,
    }
}

/// How one child runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointRun {
    pub figures: bool,
    pub checkpoints: Checkpointing,
    /// Continue from the point's checkpoint.bin (`run --resume`) instead of from zero.
    pub resume: bool,
}

/// The child's command line (without the binary).
pub fn child_args(rec: &PointRecord, out: &Path, child: &PointRun) -> Vec<String> {
    let mut args = vec!["run".to_string(), rec.scene.display().to_string()];
    for o in &rec.overrides {
        args.push("--set".into());
        args.push(o.clone());
    }
    let dir = out.join(&rec.point.name).display().to_string();
    if child.resume {
        // `run` checks that the checkpoint is of this scene and build, and refuses otherwise.
        args.push("--resume".into());
        args.push(dir);
    } else {
        // The sweep skips finished points (summary.json) and cleared what a killed attempt
        // left, so `run` finds no earlier result here.
        args.push("--out".into());
        args.push(dir);
    }
    if !child.figures {
        args.push("--no-figures".into());
    }
    args.extend(child.checkpoints.flags());
    args
}

/// One child, its output appended to run.log (a resumed point keeps the log of its earlier
/// attempts); a failure leaves failed.txt with this attempt's last lines.
pub(super) fn run_point(
    exe: &Path,
    spec: &SweepSpec,
    rec: &PointRecord,
    child: &PointRun,
    children: &stop::Children,
) -> Result<(), PointError> {
    let failed = PointError::Failed;
    let dir = spec.out.join(&rec.point.name);
    let log_path = dir.join("run.log");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(|e| failed(format!("cannot create {}: {e}", log_path.display())))?;
    let attempt_start = log.metadata().map(|m| m.len()).unwrap_or(0);
    let checkpoint = dir.join(CHECKPOINT);
    {
        use std::io::Write as _;
        let line = if child.resume {
            format!("sweep: resuming from {}\n", checkpoint.display())
        } else {
            "sweep: starting from step 0\n".to_string()
        };
        log.write_all(line.as_bytes())
            .map_err(|e| failed(format!("cannot write {}: {e}", log_path.display())))?;
    }
    let err_log = log
        .try_clone()
        .map_err(|e| failed(format!("cannot share {}: {e}", log_path.display())))?;
    let mut process = Command::new(exe)
        .args(child_args(rec, &spec.out, child))
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err_log)
        .spawn()
        .map_err(|e| failed(format!("cannot start {}: {e}", exe.display())))?;
    children.add(process.id());
    children.pass_on();
    stop::wait_unreaped(process.id());
    children.remove(process.id());
    let status = process
        .wait()
        .map_err(|e| failed(format!("cannot wait for {}: {e}", exe.display())))?;
    if status.success() && dir.join(SUMMARY).exists() {
        // The summary is the point's result; its checkpoint is of no further use.
        let _ = std::fs::remove_file(&checkpoint);
        return Ok(());
    }
    let text = std::fs::read(&log_path)
        .map(|b| String::from_utf8_lossy(&b[(attempt_start as usize).min(b.len())..]).into_owned())
        .unwrap_or_default();
    let reason = text
        .lines()
        .rev()
        .find(|l| l.starts_with("Error:"))
        .unwrap_or_else(|| text.lines().last().unwrap_or("no output"))
        .to_string();
    let mut reason = format!("{status}: {reason} (see {})", log_path.display());
    if stop::requested() {
        // Not a failure: the point continues from its checkpoint when the sweep runs again.
        return Err(PointError::Stopped(reason));
    }
    if child.resume {
        let _ = write!(
            reason,
            "; the point resumed from {}: if its scene or the build changed on purpose, \
             delete that file and the point starts again from zero",
            checkpoint.display()
        );
    }
    let _ = std::fs::write(dir.join(FAILED), &reason);
    Err(failed(reason))
}

pub(super) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(value)? + "\n")
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}
