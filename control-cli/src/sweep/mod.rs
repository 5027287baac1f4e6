//! `control-cli sweep`: a parameter sweep as one headless child process per point.
//!
//! A sweep is the cartesian product of the `--vary` keys times the seeds. Every point gets a
//! folder named after its parameters (`f=20_A0=0.3_seed=1`), holding `point.json` (what the
//! point is), `run.log` (the child's output) and, once done, the child's `summary.json`. A
//! point whose `summary.json` exists is skipped, so an interrupted sweep resumes where it
//! stopped, and `--shard i/n` lets a Slurm array, GNU parallel or HTCondor share the points
//! with no daemon of ours: shard i runs the points k with k mod n = i.
//!
//! Points whose step is past the integrator's stability bound (low f with few steps per
//! cycle, large γ) are not run: they get `refused.json` with the bound's message and the
//! number of steps per cycle that would do, are listed at the end and in `sweep collect`, and
//! the sweep exits with an error. `--raise-steps` instead raises `run.steps_per_cycle` of
//! exactly those points to the bound's minimum (rounded up to a multiple of 100); the value
//! used is in `point.json` and in the collected CSV.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use msgs::Scene;
use serde::{Deserialize, Serialize};
use sim_node::engine::{Physics, StepBound};

// ---------------------------------------------------------------------------------------
// Command line
// ---------------------------------------------------------------------------------------

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    pub action: Option<SweepAction>,
    /// Scene file (TOML), e.g. scenes/fig2.toml.
    pub scene: Option<PathBuf>,
    #[command(flatten)]
    pub def: SweepDefArgs,
    #[command(flatten)]
    pub exec: ExecArgs,
}

#[derive(Debug, Subcommand)]
pub enum SweepAction {
    /// Print the sweep as a Slurm job-array script or as one command per line (GNU parallel).
    Plan(PlanArgs),
    /// Merge the points of a sweep folder into points.csv and averaged.csv (seeds combined).
    Collect(CollectArgs),
}

/// What a sweep is: shared by `sweep`, `sweep plan` and `figure`.
#[derive(Debug, Args, Clone, Default)]
pub struct SweepDefArgs {
    /// A varied key: KEY=START:STOP:STEP (STOP included) or KEY=V1,V2,... (repeatable;
    /// the points are the cartesian product), e.g. --vary plate.frequency_hz=20:100:10.
    #[arg(long = "vary", value_name = "KEY=START:STOP:STEP|KEY=V1,V2")]
    pub vary: Vec<String>,
    /// Seeds per parameter set: particles.seed = FIRST_SEED .. FIRST_SEED + SEEDS - 1.
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    #[arg(long, default_value_t = 1)]
    pub first_seed: u64,
    /// Override a scene key for every point: --set run.measure_cycles=100 (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Sweep folder (default `out/sweep/<scene name>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Raise run.steps_per_cycle of points past the stability bound to the bound's minimum
    /// (rounded up to a multiple of 100) instead of refusing them.
    #[arg(long)]
    pub raise_steps: bool,
}

#[derive(Debug, Args, Clone, Default)]
pub struct ExecArgs {
    /// Child processes at once (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run only shard I of N: the points k with k mod N = I, I counted from 0 (see --shard-base).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// What the first shard index is called: 0 (default) or 1 (Slurm `--array=1-N`).
    #[arg(long, default_value_t = 0)]
    pub shard_base: usize,
    /// Let the children draw their figures (snapshot, displacements); off by default for speed.
    #[arg(long)]
    pub figures: bool,
}

#[derive(Debug, Args)]
pub struct PlanArgs {
    pub scene: PathBuf,
    #[command(flatten)]
    pub def: SweepDefArgs,
    /// Output form.
    #[arg(long, value_enum, default_value_t = Emit::List)]
    pub emit: Emit,
    /// Number of array tasks / lines (default: one per point).
    #[arg(long)]
    pub shards: Option<usize>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Emit {
    /// A Slurm job-array script (`sbatch` it).
    Slurm,
    /// One `control-cli sweep ... --shard k/N` per line (`| parallel -j 8`).
    List,
}

#[derive(Debug, Args)]
pub struct CollectArgs {
    /// The sweep folder.
    pub dir: PathBuf,
}

pub fn run(args: SweepArgs) -> Result<()> {
    match args.action {
        Some(SweepAction::Plan(p)) => {
            let spec = SweepSpec::from_args(&p.scene, &p.def)?;
            print!("{}", plan_text(&spec, &p.def, p.emit, p.shards)?);
            Ok(())
        }
        Some(SweepAction::Collect(c)) => {
            let rows = collect(&c.dir)?;
            let (points, averaged) = write_collected(&c.dir, &rows)?;
            println!(
                "{} points ({} done) -> {}\n{} parameter sets -> {}",
                rows.len(),
                rows.iter().filter(|r| r.status == "done").count(),
                points.display(),
                average_over_seeds(&rows).len(),
                averaged.display()
            );
            report_bad_rows(&rows);
            Ok(())
        }
        None => {
            let scene = args.scene.ok_or_else(|| {
                anyhow!("sweep needs a SCENE, e.g. control-cli sweep scenes/fig2.toml --vary plate.frequency_hz=20:100:10")
            })?;
            let spec = SweepSpec::from_args(&scene, &args.def)?;
            let opts = ExecOptions::from_args(&args.exec)?;
            let report = execute(&spec, &opts)?;
            let rows = collect(&spec.out)?;
            write_collected(&spec.out, &rows)?;
            report.print();
            report.into_result()
        }
    }
}

// ---------------------------------------------------------------------------------------
// Varied keys, points, shards
// ---------------------------------------------------------------------------------------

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
fn number_text(v: f64) -> String {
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
fn name_part(value: &str) -> String {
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

// ---------------------------------------------------------------------------------------
// Running
// ---------------------------------------------------------------------------------------

#[derive(Debug, Clone)]
pub struct ExecOptions {
    pub jobs: usize,
    pub shard: Option<Shard>,
    pub figures: bool,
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
/// all (a typo in a key) is an error for the whole sweep.
pub fn assess(spec: &SweepSpec, point: &Point) -> Result<Readiness> {
    if spec.out.join(&point.name).join(SUMMARY).exists() {
        return Ok(Readiness::Done);
    }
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
            "sweep: {} points, {} in this shard: {} run, {} already done, {} refused, {} failed ({:.1} s wall on {} jobs)",
            self.total,
            self.in_shard,
            self.ran.len(),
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
    }

    pub fn into_result(self) -> Result<()> {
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
    let mut todo = vec![];
    for point in all
        .into_iter()
        .filter(|p| opts.shard.is_none_or(|s| s.contains(p)))
    {
        report.in_shard += 1;
        let dir = spec.out.join(&point.name);
        match assess(spec, &point)? {
            Readiness::Done => report.skipped.push(point.name.clone()),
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
                let rec = record(spec, &point, &extra, steps_per_cycle, raised_from);
                write_json(&dir.join(POINT), &rec)?;
                todo.push((rec, cost));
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
    let total_cost: f64 = todo.iter().map(|(_, c)| c).sum();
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
    let results: Mutex<Vec<(String, Result<(), String>)>> = Mutex::new(vec![]);
    let say = |msg: String| {
        if multi.is_hidden() {
            eprintln!("{msg}");
        } else {
            let _ = multi.println(msg);
        }
    };
    std::thread::scope(|s| {
        for _ in 0..opts.jobs.min(n_todo) {
            s.spawn(|| {
                let line = multi.add(ProgressBar::new_spinner());
                line.set_style(
                    ProgressStyle::with_template("  {spinner} {elapsed:>4} {msg}")
                        .expect("valid template"),
                );
                loop {
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    let Some((rec, cost)) = todo.get(k) else {
                        break;
                    };
                    line.reset_elapsed();
                    line.set_message(rec.point.name.clone());
                    line.enable_steady_tick(Duration::from_millis(250));
                    let t0 = Instant::now();
                    let outcome = run_point(&exe, spec, rec, opts.figures);
                    let done = finished.fetch_add(1, Ordering::SeqCst) + 1;
                    bar.inc((cost / 1e6).round() as u64);
                    bar.set_message(format!("{done}/{n_todo} points"));
                    say(format!(
                        "[{done}/{n_todo}] {} {} in {:.1} s",
                        rec.point.name,
                        if outcome.is_ok() { "done" } else { "FAILED" },
                        t0.elapsed().as_secs_f64()
                    ));
                    results
                        .lock()
                        .expect("no panics while holding the lock")
                        .push((rec.point.name.clone(), outcome));
                }
                line.finish_and_clear();
            });
        }
    });
    bar.finish_and_clear();
    for (name, outcome) in results.into_inner().expect("threads joined") {
        match outcome {
            Ok(()) => report.ran.push(name),
            Err(e) => report.failed.push((name, e)),
        }
    }
    report.wall_seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

fn record(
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

/// The child's command line (without the binary).
pub fn child_args(rec: &PointRecord, out: &Path, figures: bool) -> Vec<String> {
    let mut args = vec!["run".to_string(), rec.scene.display().to_string()];
    for o in &rec.overrides {
        args.push("--set".into());
        args.push(o.clone());
    }
    args.push("--out".into());
    args.push(out.join(&rec.point.name).display().to_string());
    // The sweep already skips finished points (summary.json); what is left of a killed
    // attempt is replaced, which `run` only does when told.
    args.push("--force".into());
    if !figures {
        args.push("--no-figures".into());
    }
    args
}

/// One child, its output in run.log; a failure leaves failed.txt with the log's last lines.
fn run_point(exe: &Path, spec: &SweepSpec, rec: &PointRecord, figures: bool) -> Result<(), String> {
    let dir = spec.out.join(&rec.point.name);
    let log_path = dir.join("run.log");
    let log = std::fs::File::create(&log_path)
        .map_err(|e| format!("cannot create {}: {e}", log_path.display()))?;
    let err_log = log
        .try_clone()
        .map_err(|e| format!("cannot share {}: {e}", log_path.display()))?;
    let status = Command::new(exe)
        .args(child_args(rec, &spec.out, figures))
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err_log)
        .status()
        .map_err(|e| format!("cannot start {}: {e}", exe.display()))?;
    if status.success() && dir.join(SUMMARY).exists() {
        return Ok(());
    }
    let text = std::fs::read_to_string(&log_path).unwrap_or_default();
    let reason = text
        .lines()
        .rev()
        .find(|l| l.starts_with("Error:"))
        .unwrap_or_else(|| text.lines().last().unwrap_or("no output"))
        .to_string();
    let reason = format!("{status}: {reason} (see {})", log_path.display());
    let _ = std::fs::write(dir.join(FAILED), &reason);
    Err(reason)
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(value)? + "\n")
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Plan
// ---------------------------------------------------------------------------------------

fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// `sweep SCENE --vary ... --out DIR` as text, for the plan's commands.
fn sweep_command(spec: &SweepSpec, def: &SweepDefArgs) -> String {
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
    parts.join(" ")
}

/// A Slurm array script or one command per shard.
pub fn plan_text(
    spec: &SweepSpec,
    def: &SweepDefArgs,
    emit: Emit,
    shards: Option<usize>,
) -> Result<String> {
    let points = spec.points();
    let n = shards.unwrap_or(points.len()).clamp(1, points.len().max(1));
    let base = sweep_command(spec, def);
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
                "# Submit with `sbatch THIS`; afterwards: control-cli sweep collect {}",
                shell_quote(&spec.out.display().to_string())
            );
            let _ = writeln!(
                text,
                "# Create {} first (Slurm opens --output before the script runs); \
                 control-cli must be on PATH.",
                shell_quote(&spec.out.display().to_string())
            );
            let _ = writeln!(text, "#SBATCH --job-name=sweep-{name}");
            let _ = writeln!(text, "#SBATCH --array=0-{}", n - 1);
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
            let _ = writeln!(text, "set -euo pipefail");
            let _ = writeln!(
                text,
                "mkdir -p {}",
                shell_quote(&spec.out.display().to_string())
            );
            let _ = writeln!(
                text,
                "# The shard is the task id minus the array's first id, so --array=1-{n} works too.",
            );
            let _ = writeln!(
                text,
                "{base} --jobs 1 --shard $((SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN))/$SLURM_ARRAY_TASK_COUNT"
            );
        }
    }
    Ok(text)
}

// ---------------------------------------------------------------------------------------
// Collect
// ---------------------------------------------------------------------------------------

/// One point as collected.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub index: usize,
    pub name: String,
    pub params: Vec<(String, String)>,
    pub seed: u64,
    /// done, stopped_early, refused, failed, pending
    pub status: String,
    pub message: String,
    pub v1: Option<f64>,
    pub v1_err: Option<f64>,
    pub v2: Option<f64>,
    pub v2_err: Option<f64>,
    pub v1_minus_v2: Option<f64>,
    pub v1_minus_v2_err: Option<f64>,
    pub v1_lagrangian: Option<f64>,
    pub v2_lagrangian: Option<f64>,
    pub energy: Option<f64>,
    pub energy_err: Option<f64>,
    pub drive_strength: Option<f64>,
    pub cycles: Option<u64>,
    pub steps: Option<u64>,
    pub steps_per_cycle: u64,
    pub wall_seconds: Option<f64>,
    pub particle_steps_per_second: Option<f64>,
}

fn num(v: &serde_json::Value, path: &[&str]) -> Option<f64> {
    path.iter()
        .try_fold(v, |v, k| v.get(k))
        .and_then(|v| v.as_f64())
}

/// Reads every point folder (one with point.json) of a sweep folder, in sweep order.
pub fn collect(dir: &Path) -> Result<Vec<Row>> {
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))?;
    let mut rows = vec![];
    for entry in entries {
        let path = entry?.path();
        let point_file = path.join(POINT);
        if !point_file.exists() {
            continue;
        }
        let rec: PointRecord = serde_json::from_str(&std::fs::read_to_string(&point_file)?)
            .with_context(|| format!("{} does not parse", point_file.display()))?;
        let mut row = Row {
            index: rec.point.index,
            name: rec.point.name.clone(),
            params: rec.point.params.clone(),
            seed: rec.point.seed,
            status: "pending".into(),
            message: String::new(),
            v1: None,
            v1_err: None,
            v2: None,
            v2_err: None,
            v1_minus_v2: None,
            v1_minus_v2_err: None,
            v1_lagrangian: None,
            v2_lagrangian: None,
            energy: None,
            energy_err: None,
            drive_strength: None,
            cycles: None,
            steps: None,
            steps_per_cycle: rec.steps_per_cycle,
            wall_seconds: None,
            particle_steps_per_second: None,
        };
        if let Some(from) = rec.raised_from {
            row.message = format!("steps per cycle raised from {from}");
        }
        let summary = path.join(SUMMARY);
        if summary.exists() {
            let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary)?)
                .with_context(|| format!("{} does not parse", summary.display()))?;
            row.v1 = num(&s, &["v1_mm_s"]);
            row.v1_err = num(&s, &["v1_stderr_mm_s"]);
            row.v2 = num(&s, &["v2_mm_s"]);
            row.v2_err = num(&s, &["v2_stderr_mm_s"]);
            row.v1_minus_v2 = num(&s, &["analysis", "v1_minus_v2_mm_s"]);
            row.v1_minus_v2_err = num(&s, &["analysis", "v1_minus_v2_stderr_mm_s"]);
            row.v1_lagrangian = num(&s, &["analysis", "v1_lagrangian_mm_s"]);
            row.v2_lagrangian = num(&s, &["analysis", "v2_lagrangian_mm_s"]);
            row.energy = num(&s, &["kinetic_energy_mean"]);
            row.energy_err = num(&s, &["kinetic_energy_stderr"]);
            row.drive_strength = num(&s, &["analysis", "drive_strength"]);
            row.cycles = s.get("cycles_measured").and_then(|v| v.as_u64());
            row.steps = s.get("steps").and_then(|v| v.as_u64());
            row.wall_seconds = num(&s, &["wall_seconds"]);
            row.particle_steps_per_second = num(&s, &["particle_steps_per_second"]);
            match s.get("stopped_early").and_then(|v| v.as_str()) {
                Some(e) => {
                    row.status = "stopped_early".into();
                    row.message = e.to_string();
                }
                None => row.status = "done".into(),
            }
        } else if path.join(REFUSED).exists() {
            let r: Refusal = serde_json::from_str(&std::fs::read_to_string(path.join(REFUSED))?)?;
            row.status = "refused".into();
            row.message = r.reason;
        } else if path.join(FAILED).exists() {
            row.status = "failed".into();
            row.message = std::fs::read_to_string(path.join(FAILED))?
                .trim()
                .to_string();
        }
        rows.push(row);
    }
    rows.sort_by_key(|r| r.index);
    Ok(rows)
}

fn opt(v: Option<f64>) -> String {
    v.map(|v| format!("{v}")).unwrap_or_default()
}

fn csv_text(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// points.csv: one row per point.
pub fn points_csv(rows: &[Row]) -> String {
    let keys: Vec<String> = rows
        .first()
        .map(|r| r.params.iter().map(|(k, _)| k.clone()).collect())
        .unwrap_or_default();
    let mut t = String::new();
    for k in &keys {
        let _ = write!(t, "{k},");
    }
    t.push_str(
        "seed,point,status,v1_mm_s,v1_stderr_mm_s,v2_mm_s,v2_stderr_mm_s,\
         v1_minus_v2_mm_s,v1_minus_v2_stderr_mm_s,v1_lagrangian_mm_s,v2_lagrangian_mm_s,\
         kinetic_energy_mean,kinetic_energy_stderr,drive_strength,cycles_measured,steps,\
         steps_per_cycle,wall_seconds,particle_steps_per_second,message\n",
    );
    for r in rows {
        for (_, v) in &r.params {
            let _ = write!(t, "{},", csv_text(v));
        }
        let _ = writeln!(
            t,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.seed,
            csv_text(&r.name),
            r.status,
            opt(r.v1),
            opt(r.v1_err),
            opt(r.v2),
            opt(r.v2_err),
            opt(r.v1_minus_v2),
            opt(r.v1_minus_v2_err),
            opt(r.v1_lagrangian),
            opt(r.v2_lagrangian),
            opt(r.energy),
            opt(r.energy_err),
            opt(r.drive_strength),
            r.cycles.map(|c| c.to_string()).unwrap_or_default(),
            r.steps.map(|c| c.to_string()).unwrap_or_default(),
            r.steps_per_cycle,
            opt(r.wall_seconds),
            opt(r.particle_steps_per_second),
            csv_text(&r.message)
        );
    }
    t
}

/// A mean over seeds and its error bar.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeedMean {
    pub mean: f64,
    pub error: Option<f64>,
    pub seeds: usize,
}

/// Combines per-seed means m_i with standard errors s_i (n seeds, equal weights: every seed
/// ran the same cycles). Mean: Σ m_i / n. Error bar: the larger of the propagated error
/// sqrt(Σ s_i²) / n and the scatter between seeds sd(m_i) / sqrt(n) (n ≥ 2): per-cycle
/// blocks are correlated through the bed's period doubling, and seeds are independent, so
/// the between-seed scatter catches what the blocks miss; when it is smaller, the blocks'
/// error is kept.
pub fn combine_seeds(values: &[(f64, Option<f64>)]) -> Option<SeedMean> {
    let n = values.len();
    if n == 0 {
        return None;
    }
    let mean = values.iter().map(|v| v.0).sum::<f64>() / n as f64;
    let propagated = values
        .iter()
        .map(|v| v.1.map(|s| s * s))
        .sum::<Option<f64>>()
        .map(|s| s.sqrt() / n as f64);
    let between = (n >= 2).then(|| {
        let var = values.iter().map(|v| (v.0 - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        (var / n as f64).sqrt()
    });
    let error = match (propagated, between) {
        (Some(a), Some(b)) => Some(a.max(b)),
        (a, b) => a.or(b),
    };
    Some(SeedMean {
        mean,
        error,
        seeds: n,
    })
}

/// One parameter set, seeds combined.
#[derive(Debug, Clone, PartialEq)]
pub struct AveragedRow {
    pub params: Vec<(String, String)>,
    pub points: usize,
    pub done: usize,
    pub v1: Option<SeedMean>,
    pub v2: Option<SeedMean>,
    pub v1_minus_v2: Option<SeedMean>,
    pub energy: Option<SeedMean>,
    pub cycles: u64,
    pub wall_seconds: f64,
    pub steps_per_cycle: u64,
    pub not_done: Vec<String>,
}

impl AveragedRow {
    /// The value of a varied key, as a number.
    pub fn param(&self, key: &str) -> Option<f64> {
        self.params
            .iter()
            .find(|(k, _)| k == key)
            .and_then(|(_, v)| v.parse().ok())
    }
}

pub fn average_over_seeds(rows: &[Row]) -> Vec<AveragedRow> {
    let mut groups: BTreeMap<usize, Vec<&Row>> = BTreeMap::new();
    let mut first_index: BTreeMap<Vec<(String, String)>, usize> = BTreeMap::new();
    for r in rows {
        let k = *first_index.entry(r.params.clone()).or_insert(r.index);
        groups.entry(k).or_default().push(r);
    }
    groups
        .into_values()
        .map(|g| {
            let done: Vec<&&Row> = g.iter().filter(|r| r.status == "done").collect();
            let pick = |f: fn(&Row) -> (Option<f64>, Option<f64>)| {
                let vals: Vec<(f64, Option<f64>)> = done
                    .iter()
                    .filter_map(|r| {
                        let (m, e) = f(r);
                        m.map(|m| (m, e))
                    })
                    .collect();
                combine_seeds(&vals)
            };
            AveragedRow {
                params: g[0].params.clone(),
                points: g.len(),
                done: done.len(),
                v1: pick(|r| (r.v1, r.v1_err)),
                v2: pick(|r| (r.v2, r.v2_err)),
                v1_minus_v2: pick(|r| (r.v1_minus_v2, r.v1_minus_v2_err)),
                energy: pick(|r| (r.energy, r.energy_err)),
                cycles: done.iter().filter_map(|r| r.cycles).sum(),
                wall_seconds: done.iter().filter_map(|r| r.wall_seconds).sum::<f64>() + 0.0,
                steps_per_cycle: g.iter().map(|r| r.steps_per_cycle).max().unwrap_or(0),
                not_done: g
                    .iter()
                    .filter(|r| r.status != "done")
                    .map(|r| format!("{}: {}", r.name, r.status))
                    .collect(),
            }
        })
        .collect()
}

/// averaged.csv: one row per parameter set.
pub fn averaged_csv(rows: &[AveragedRow]) -> String {
    let keys: Vec<String> = rows
        .first()
        .map(|r| r.params.iter().map(|(k, _)| k.clone()).collect())
        .unwrap_or_default();
    let mut t = String::new();
    for k in &keys {
        let _ = write!(t, "{k},");
    }
    t.push_str(
        "seeds_done,seeds,v1_mm_s,v1_err_mm_s,v2_mm_s,v2_err_mm_s,v1_minus_v2_mm_s,\
         v1_minus_v2_err_mm_s,kinetic_energy_mean,kinetic_energy_err,cycles_measured_total,\
         steps_per_cycle,wall_seconds_total,not_done\n",
    );
    let m = |s: Option<SeedMean>| {
        (
            s.map(|s| format!("{}", s.mean)).unwrap_or_default(),
            opt(s.and_then(|s| s.error)),
        )
    };
    for r in rows {
        for (_, v) in &r.params {
            let _ = write!(t, "{},", csv_text(v));
        }
        let (v1, e1) = m(r.v1);
        let (v2, e2) = m(r.v2);
        let (d, ed) = m(r.v1_minus_v2);
        let (en, ee) = m(r.energy);
        let _ = writeln!(
            t,
            "{},{},{v1},{e1},{v2},{e2},{d},{ed},{en},{ee},{},{},{},{}",
            r.done,
            r.points,
            r.cycles,
            r.steps_per_cycle,
            r.wall_seconds,
            csv_text(&r.not_done.join("; "))
        );
    }
    t
}

/// Writes DIR/points.csv and DIR/averaged.csv.
pub fn write_collected(dir: &Path, rows: &[Row]) -> Result<(PathBuf, PathBuf)> {
    let points = dir.join("points.csv");
    let averaged = dir.join("averaged.csv");
    // Shards of one sweep (Slurm array tasks) finish at the same time and each writes these:
    // a private temp file and a rename, so a reader never sees two writers' bytes mixed.
    for (path, text) in [
        (&points, points_csv(rows)),
        (&averaged, averaged_csv(&average_over_seeds(rows))),
    ] {
        let tmp = path.with_extension(format!("csv.{}.tmp", std::process::id()));
        std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok((points, averaged))
}

fn report_bad_rows(rows: &[Row]) {
    for r in rows.iter().filter(|r| r.status != "done") {
        eprintln!("{} {}: {}", r.status, r.name, r.message);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("control-cli-sweep-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    const SCENE: &str = r#"
[particles]
count = 20
polydispersity = 0.5
[container]
width_d0 = 10
sides = "periodic"
[plate]
frequency_hz = 50
amplitude_d0 = 0.5
modulation = 0.5
[contact]
stiffness_per_s2 = 5.0e6
normal_damping_per_s = 500.0
shear_damping_times_frequency = 2000.0
[run]
integrator = "gear5"
steps_per_cycle = 3000
relax_cycles = 1
measure_cycles = 2
"#;

    fn spec(dir: &Path, vary: &[&str], seeds: u64) -> SweepSpec {
        let scene = dir.join("scene.toml");
        std::fs::write(&scene, SCENE).unwrap();
        SweepSpec::from_args(
            &scene,
            &SweepDefArgs {
                vary: vary.iter().map(|s| s.to_string()).collect(),
                seeds,
                first_seed: 1,
                out: Some(dir.join("sweep")),
                ..Default::default()
            },
        )
        .unwrap()
    }

    #[test]
    fn ranges_include_the_stop_and_read_cleanly() {
        let v = parse_vary("plate.frequency_hz=20:100:10").unwrap();
        assert_eq!(v.key, "plate.frequency_hz");
        assert_eq!(
            v.values,
            ["20", "30", "40", "50", "60", "70", "80", "90", "100"]
        );
        let v = parse_vary("plate.amplitude_d0=0.3:0.7:0.1").unwrap();
        assert_eq!(v.values, ["0.3", "0.4", "0.5", "0.6", "0.7"]);
        // STOP off the grid: the last grid point below it.
        let v = parse_vary("plate.amplitude_d0=0:1:0.3").unwrap();
        assert_eq!(v.values, ["0", "0.3", "0.6", "0.9"]);
        assert_eq!(parse_vary("a.b=5:5:1").unwrap().values, ["5"]);
    }

    #[test]
    fn lists_keep_their_text() {
        let v = parse_vary("plate.amplitude_d0=0.3, 0.5,0.7").unwrap();
        assert_eq!(v.values, ["0.3", "0.5", "0.7"]);
        let v = parse_vary("initial.placement=regular,random").unwrap();
        assert_eq!(v.values, ["regular", "random"]);
    }

    #[test]
    fn bad_vary_specs_say_what_is_expected() {
        for bad in [
            "plate.frequency_hz",
            "frequency=1,2",
            "a.b=1:2",
            "a.b=1:2:0",
            "a.b=2:1:1",
            "a.b=x:2:1",
            "a.b=",
        ] {
            let e = parse_vary(bad).unwrap_err().to_string();
            assert!(e.contains("--vary"), "{bad}: {e}");
        }
    }

    #[test]
    fn points_are_the_cartesian_product_with_named_folders() {
        let dir = temp("points");
        let s = spec(
            &dir,
            &["plate.frequency_hz=20:40:10", "plate.amplitude_d0=0.3,0.5"],
            2,
        );
        let points = s.points();
        assert_eq!(points.len(), 3 * 2 * 2);
        assert_eq!(points[0].name, "f=20_A0=0.3_seed=1");
        assert_eq!(points[1].name, "f=20_A0=0.3_seed=2");
        assert_eq!(points[2].name, "f=20_A0=0.5_seed=1");
        assert_eq!(points[11].name, "f=40_A0=0.5_seed=2");
        assert!(points.iter().enumerate().all(|(i, p)| p.index == i));
        assert_eq!(
            points[2].overrides(),
            [
                "plate.frequency_hz=20",
                "plate.amplitude_d0=0.5",
                "particles.seed=1"
            ]
        );
        // Names are unique and deterministic.
        let mut names: Vec<_> = points.iter().map(|p| p.name.clone()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), points.len());
        assert_eq!(s.points(), points);
        // No varied key: the seeds alone.
        let plain = spec(&dir, &[], 3).points();
        assert_eq!(
            plain.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(),
            ["seed=1", "seed=2", "seed=3"]
        );
        assert_eq!(short_name("run.integrator"), "integrator");
        assert_eq!(name_part("a b/c"), "a-b-c");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_key_set_twice_is_refused() {
        let dir = temp("twice");
        let scene = dir.join("scene.toml");
        std::fs::write(&scene, SCENE).unwrap();
        let def = |vary: &[&str], set: &[&str]| SweepDefArgs {
            vary: vary.iter().map(|s| s.to_string()).collect(),
            overrides: set.iter().map(|s| s.to_string()).collect(),
            seeds: 1,
            first_seed: 1,
            ..Default::default()
        };
        for (vary, set) in [
            (
                &["plate.frequency_hz=1,2"][..],
                &["plate.frequency_hz=3"][..],
            ),
            (&["particles.seed=1,2"][..], &[][..]),
            (&[][..], &["particles.seed=4"][..]),
            (&["a.b=1", "a.b=2"][..], &[][..]),
        ] {
            assert!(SweepSpec::from_args(&scene, &def(vary, set)).is_err());
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn shards_split_the_points_round_robin_from_either_base() {
        let dir = temp("shards");
        let points = spec(&dir, &["plate.frequency_hz=20:100:10"], 1).points();
        let s0 = Shard::parse("0/4", 0).unwrap();
        assert_eq!(s0, Shard { index: 0, count: 4 });
        assert_eq!(Shard::parse("1/4", 1).unwrap(), s0);
        assert_eq!(
            Shard::parse("4/4", 1).unwrap(),
            Shard { index: 3, count: 4 }
        );
        let picked = |s: Shard| -> Vec<usize> {
            points
                .iter()
                .filter(|p| s.contains(p))
                .map(|p| p.index)
                .collect()
        };
        assert_eq!(picked(s0), [0, 4, 8]);
        assert_eq!(picked(Shard::parse("3/4", 0).unwrap()), [3, 7]);
        // Every point in exactly one shard.
        let mut all: Vec<usize> = (0..4)
            .flat_map(|i| picked(Shard { index: i, count: 4 }))
            .collect();
        all.sort();
        assert_eq!(all, (0..9).collect::<Vec<_>>());
        for bad in [("4/4", 0), ("0/4", 1), ("1/0", 0), ("x/4", 0), ("3", 0)] {
            assert!(Shard::parse(bad.0, bad.1).is_err(), "{bad:?}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn fake_summary(v1: f64, v2: f64, e: f64) -> String {
        serde_json::json!({
            "v1_mm_s": v1, "v1_stderr_mm_s": 0.5, "v2_mm_s": v2, "v2_stderr_mm_s": 0.25,
            "kinetic_energy_mean": e, "kinetic_energy_stderr": 0.1,
            "cycles_measured": 2, "steps": 9000, "wall_seconds": 1.5,
            "particle_steps_per_second": 1.2e5, "stopped_early": null,
            "analysis": {"v1_minus_v2_mm_s": v1 - v2, "v1_minus_v2_stderr_mm_s": 0.1,
                         "drive_strength": 4.93}
        })
        .to_string()
    }

    #[test]
    fn done_points_are_skipped_and_refused_ones_reported() {
        let dir = temp("resume");
        // 10 Hz at 3000 steps per cycle is within Gear's bound, 2 Hz too; a large γ is not.
        let s = spec(&dir, &["contact.normal_damping_per_s=500,5000"], 2);
        let points = s.points();
        for p in &points[..2] {
            let d = s.out.join(&p.name);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join(SUMMARY), fake_summary(1.0, -1.0, 2.0)).unwrap();
        }
        assert_eq!(assess(&s, &points[0]).unwrap(), Readiness::Done);
        let Readiness::Refused(reason, 3000, min) = assess(&s, &points[2]).unwrap() else {
            panic!("γ = 5000 s⁻¹ at 3000 steps per cycle is past the bound");
        };
        assert!(
            min > 3000 && reason.contains(&format!("≥ {min}")),
            "{reason}"
        );
        // Nothing runnable: no child is started (the binary is not even looked for).
        let opts = ExecOptions {
            jobs: 2,
            shard: None,
            figures: false,
            exe: Some(PathBuf::from("/nonexistent/control-cli")),
        };
        let report = execute(&s, &opts).unwrap();
        assert_eq!(report.skipped.len(), 2);
        assert_eq!(report.refused.len(), 2);
        assert!(report.ran.is_empty() && report.failed.is_empty());
        assert!(report.clone().into_result().is_err());
        let rows = collect(&s.out).unwrap();
        // Only points touched by the sweep have point.json: the refused ones.
        assert_eq!(rows.len(), 2);
        assert!(rows
            .iter()
            .all(|r| r.status == "refused" && r.message.contains("steps_per_cycle")));
        // --raise-steps makes them runnable with the bound's steps, rounded up to 100.
        let raised = SweepSpec {
            raise_steps: true,
            ..s.clone()
        };
        let Readiness::Runnable {
            steps_per_cycle,
            raised_from,
            extra,
            ..
        } = assess(&raised, &points[2]).unwrap()
        else {
            panic!("raised points run");
        };
        assert_eq!(steps_per_cycle, min.div_ceil(100) * 100);
        assert_eq!(raised_from, Some(3000));
        assert_eq!(extra, [format!("run.steps_per_cycle={steps_per_cycle}")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn collect_writes_one_row_per_point_and_averages_seeds() {
        let dir = temp("collect");
        let s = spec(&dir, &["plate.frequency_hz=20,40"], 2);
        let points = s.points();
        let values = [(4.0, -2.0), (6.0, -4.0), (1.0, 0.0)];
        for (p, (v1, v2)) in points.iter().zip(values) {
            let d = s.out.join(&p.name);
            std::fs::create_dir_all(&d).unwrap();
            write_json(&d.join(POINT), &record(&s, p, &[], 3000, None)).unwrap();
            std::fs::write(d.join(SUMMARY), fake_summary(v1, v2, 2.0)).unwrap();
        }
        // The last point failed.
        let d = s.out.join(&points[3].name);
        std::fs::create_dir_all(&d).unwrap();
        write_json(&d.join(POINT), &record(&s, &points[3], &[], 3000, None)).unwrap();
        std::fs::write(d.join(FAILED), "exit status: 1: Error: boom").unwrap();
        let rows = collect(&s.out).unwrap();
        let (points_path, averaged_path) = write_collected(&s.out, &rows).unwrap();
        let text = std::fs::read_to_string(points_path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 5);
        assert!(lines[0].starts_with("plate.frequency_hz,seed,point,status,v1_mm_s,"));
        assert!(
            lines[1].starts_with("20,1,f=20_seed=1,done,4,0.5,-2,0.25,6,0.1,"),
            "{}",
            lines[1]
        );
        assert!(
            lines[4].starts_with("40,2,f=40_seed=2,failed,") && lines[4].ends_with("Error: boom")
        );
        let avg = average_over_seeds(&rows);
        assert_eq!(avg.len(), 2);
        let v1 = avg[0].v1.unwrap();
        assert_eq!((v1.mean, v1.seeds), (5.0, 2));
        // Between-seed scatter sd = sqrt(2), / sqrt(2) = 1 beats sqrt(0.25 + 0.25) / 2.
        assert!((v1.error.unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(avg[0].param("plate.frequency_hz"), Some(20.0));
        assert_eq!((avg[1].done, avg[1].points), (1, 2));
        assert_eq!(avg[1].v1.unwrap().error, Some(0.5));
        assert_eq!(avg[1].not_done, ["f=40_seed=2: failed"]);
        let text = std::fs::read_to_string(averaged_path).unwrap();
        assert_eq!(text.lines().count(), 3);
        assert!(text.lines().nth(1).unwrap().starts_with("20,2,2,5,1,-3,"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn combining_seeds_propagates_when_the_scatter_is_small() {
        let m = combine_seeds(&[(1.0, Some(3.0)), (1.0, Some(4.0))]).unwrap();
        assert_eq!(m.mean, 1.0);
        assert!((m.error.unwrap() - 2.5).abs() < 1e-12);
        assert_eq!(combine_seeds(&[(2.0, None)]).unwrap().error, None);
        assert!(combine_seeds(&[]).is_none());
    }

    #[test]
    fn plans_emit_one_shard_per_line_or_a_slurm_array() {
        let dir = temp("plan");
        let s = spec(&dir, &["plate.frequency_hz=20:40:10"], 2);
        let def = SweepDefArgs {
            vary: vec!["plate.frequency_hz=20:40:10".into()],
            seeds: 2,
            first_seed: 1,
            ..Default::default()
        };
        let list = plan_text(&s, &def, Emit::List, None).unwrap();
        let lines: Vec<&str> = list.lines().collect();
        assert_eq!(lines.len(), 6);
        assert!(
            lines[0].contains("sweep") && lines[0].contains("--vary plate.frequency_hz=20:40:10")
        );
        assert!(lines[5].ends_with("--jobs 1 --shard 5/6"), "{}", lines[5]);
        let slurm = plan_text(&s, &def, Emit::Slurm, Some(3)).unwrap();
        assert!(slurm.starts_with("#!/bin/bash"));
        assert!(slurm.contains("#SBATCH --array=0-2"));
        assert!(slurm.contains(
            "--shard $((SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN))/$SLURM_ARRAY_TASK_COUNT"
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_child_gets_every_override_and_its_own_folder() {
        let dir = temp("child");
        let s = spec(&dir, &["plate.frequency_hz=20"], 1);
        let p = &s.points()[0];
        let rec = record(
            &s,
            p,
            &["run.steps_per_cycle=4000".into()],
            4000,
            Some(3000),
        );
        let args = child_args(&rec, &s.out, false);
        assert_eq!(args[0], "run");
        assert!(args
            .windows(2)
            .any(|w| w == ["--set", "plate.frequency_hz=20"]));
        assert!(args.windows(2).any(|w| w == ["--set", "particles.seed=1"]));
        assert!(args
            .windows(2)
            .any(|w| w == ["--set", "run.steps_per_cycle=4000"]));
        assert!(args.ends_with(&[
            "--out".into(),
            s.out.join("f=20_seed=1").display().to_string(),
            "--force".into(),
            "--no-figures".into()
        ]));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
