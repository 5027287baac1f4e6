//! `control-cli sweep`: a parameter sweep as one headless child process per point.
//!
//! A sweep is the cartesian product of the `--vary` keys times the seeds. Every point gets a
//! folder named after its parameters (`f=20_A0=0.3_seed=1`), holding `point.json` (what the
//! point is), `run.log` (the child's output, every attempt's), while it runs the child's
//! `checkpoint.bin` (`run --checkpoint-every-minutes`, every 5 minutes unless told) and, once
//! done, the child's `summary.json`. Run again, a sweep skips the points whose `summary.json`
//! exists and continues the others from their checkpoints (`run --resume`), so that a sweep
//! killed at any moment ends with the bits of one never killed; `--shard i/n` lets a Slurm
//! array, GNU parallel or HTCondor share the points with no daemon of ours: shard i runs the
//! points k with k mod n = i. A finished point of another scene stops the sweep before any
//! point runs; a checkpoint of another scene or build fails its point with `run`'s reason.
//!
//! Points whose step is past the integrator's stability bound (low f with few steps per
//! cycle, large γ) are not run: they get `refused.json` with the bound's message and the
//! number of steps per cycle that would do, are listed at the end and in `sweep collect`, and
//! the sweep exits with an error. `--raise-steps` instead raises `run.steps_per_cycle` of
//! exactly those points to the bound's minimum (rounded up to a multiple of 100); the value
//! used is in `point.json` and in the collected CSV.

use std::path::PathBuf;

use anyhow::{anyhow, Result};
use clap::{Args, Subcommand, ValueEnum};

mod checkpoints;
mod collect;
mod plan;
mod run;
mod stop;

pub use checkpoints::*;
pub use collect::*;
pub use plan::*;
pub use run::*;

// ---------------------------------------------------------------------------------------
// Command line
// ---------------------------------------------------------------------------------------

#[derive(Debug, Args)]
#[command(
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true,
    after_help = "Resuming: every point writes POINT/checkpoint.bin while it runs (every 5 minutes \
of wall time unless told). After a kill, a reboot or a time limit, run the same command again: \
finished points (summary.json) are skipped and the others continue from their checkpoints, \
with the same bits as a sweep never interrupted. SIGUSR1 (a batch system's warning before its \
time limit) makes the running points write a checkpoint at their next cycle boundary and \
stop, and the sweep start no more. A checkpoint of another scene or build fails \
its point with the reason (in failed.txt and points.csv): delete that checkpoint.bin to start \
the point from zero. A finished point of another scene in --out stops the sweep before \
anything runs."
)]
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
    /// The first seed of each parameter set (the next ones count up from it).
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
    #[command(flatten)]
    pub checkpoints: PointCheckpointArgs,
}

/// How often every point writes its checkpoint: shared by `sweep` and `sweep plan`.
#[derive(Debug, Args, Clone, Default)]
pub struct PointCheckpointArgs {
    /// Every point writes POINT/checkpoint.bin at every K-th drive cycle boundary (besides
    /// the --checkpoint-every-minutes schedule); a killed point resumes from it.
    #[arg(long, value_name = "K")]
    pub checkpoint_every_cycles: Option<u64>,
    /// Every point writes POINT/checkpoint.bin at the first cycle boundary after every T
    /// minutes of wall time [default: 5].
    #[arg(long, value_name = "T")]
    pub checkpoint_every_minutes: Option<f64>,
    /// No checkpoints: a point killed before its summary starts again from zero.
    #[arg(long, conflicts_with_all = ["checkpoint_every_cycles", "checkpoint_every_minutes"])]
    pub no_checkpoints: bool,
}

#[derive(Debug, Args)]
#[command(
    after_help = "The Slurm script fixes its number of tasks N: `sbatch SCRIPT` runs the tasks \
0 to N-1, `sbatch --array=K SCRIPT` runs task K again alone (its finished points are skipped). \
A task requeued (`scontrol requeue JOB_K`, a node failure, a preemption) resumes its points \
from their checkpoints, and 120 s before its time limit a task checkpoints its running point \
and requeues itself (`--signal=B:USR1@120`); its log (--output, appended) says which attempt \
it is. `--emit list` \
prints the same N shards as commands: run any line again to resume it."
)]
pub struct PlanArgs {
    /// Scene file (TOML), e.g. scenes/fig2.toml.
    pub scene: PathBuf,
    #[command(flatten)]
    pub def: SweepDefArgs,
    /// Output form.
    #[arg(long, value_enum, default_value_t = Emit::List)]
    pub emit: Emit,
    /// Number of array tasks / lines (default: one per point).
    #[arg(long)]
    pub shards: Option<usize>,
    #[command(flatten)]
    pub checkpoints: PointCheckpointArgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Emit {
    /// A Slurm job-array script (`sbatch` it; `sbatch --array=K` reruns task K alone).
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
            let checkpoints = Checkpointing::from_args(&p.checkpoints)?;
            print!(
                "{}",
                plan_text(&spec, &p.def, &checkpoints, p.emit, p.shards)?
            );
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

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
            checkpoints: Checkpointing::default(),
            exe: Some(PathBuf::from("/nonexistent/control-cli")),
        };
        let report = execute(&s, &opts).unwrap();
        assert_eq!(report.skipped.len(), 2);
        assert_eq!(report.refused.len(), 2);
        assert!(report.ran.is_empty() && report.failed.is_empty());
        assert!(report.clone().into_result().is_err());
        let rows = collect(&s.out).unwrap();
        // The finished points had no point.json: the sweep wrote it, so they are collected.
        assert_eq!(rows.len(), 4);
        assert!(rows[..2]
            .iter()
            .all(|r| r.status == "done" && r.steps_per_cycle == 3000));
        assert!(rows[2..]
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
        let every = Checkpointing::default();
        let list = plan_text(&s, &def, &every, Emit::List, None).unwrap();
        let lines: Vec<&str> = list.lines().collect();
        assert_eq!(lines.len(), 6);
        assert!(
            lines[0].contains("sweep") && lines[0].contains("--vary plate.frequency_hz=20:40:10")
        );
        assert!(
            lines[5].ends_with("--checkpoint-every-minutes 5 --jobs 1 --shard 5/6"),
            "{}",
            lines[5]
        );
        let slurm = plan_text(&s, &def, &every, Emit::Slurm, Some(3)).unwrap();
        assert!(slurm.starts_with("#!/bin/bash"));
        assert!(slurm.contains("#SBATCH --array=0-2\n"));
        assert!(slurm.contains("#SBATCH --requeue\n"));
        assert!(slurm.contains("#SBATCH --open-mode=append\n"));
        assert!(slurm.contains("#SBATCH --signal=B:USR1@120\n"));
        // The count is the script's, not the array's: `sbatch --array=2` runs shard 2 of 3.
        assert!(slurm.contains("\nshards=3\n"));
        assert!(
            slurm.contains("--checkpoint-every-minutes 5 --jobs 1 --shard \"$task/$shards\" &\n")
        );
        assert!(
            !slurm.contains("SLURM_ARRAY_TASK_COUNT") && !slurm.contains("SLURM_ARRAY_TASK_MIN")
        );
        let none = Checkpointing {
            every_cycles: None,
            every_minutes: None,
        };
        let list = plan_text(&s, &def, &none, Emit::List, Some(2)).unwrap();
        assert!(list
            .lines()
            .all(|l| l.contains(" --no-checkpoints --jobs 1 --shard ")));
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
        let fresh = PointRun {
            figures: false,
            checkpoints: Checkpointing {
                every_cycles: Some(10),
                every_minutes: Some(2.5),
            },
            resume: false,
        };
        let args = child_args(&rec, &s.out, &fresh);
        assert_eq!(args[0], "run");
        assert!(args
            .windows(2)
            .any(|w| w == ["--set", "plate.frequency_hz=20"]));
        assert!(args.windows(2).any(|w| w == ["--set", "particles.seed=1"]));
        assert!(args
            .windows(2)
            .any(|w| w == ["--set", "run.steps_per_cycle=4000"]));
        let point_dir = s.out.join("f=20_seed=1").display().to_string();
        let schedule = [
            "--checkpoint-every-cycles".to_string(),
            "10".into(),
            "--checkpoint-every-minutes".into(),
            "2.5".into(),
        ];
        let tail = |head: &[&str]| -> Vec<String> {
            head.iter()
                .map(|s| s.to_string())
                .chain(schedule.iter().cloned())
                .collect()
        };
        assert!(args.ends_with(&tail(&["--out", &point_dir, "--no-figures"])));
        // A point with a checkpoint continues from it, into the same folder.
        let resumed = child_args(
            &rec,
            &s.out,
            &PointRun {
                resume: true,
                ..fresh
            },
        );
        assert!(resumed.ends_with(&tail(&["--resume", &point_dir, "--no-figures"])));
        assert!(!resumed.iter().any(|a| a == "--force" || a == "--out"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn checkpoint_flags_default_to_five_minutes_and_are_checked() {
        let args = |cycles: Option<u64>, minutes: Option<f64>, none: bool| PointCheckpointArgs {
            checkpoint_every_cycles: cycles,
            checkpoint_every_minutes: minutes,
            no_checkpoints: none,
        };
        let d = Checkpointing::from_args(&args(None, None, false)).unwrap();
        assert_eq!(d, Checkpointing::default());
        assert_eq!(d.flags(), ["--checkpoint-every-minutes", "5"]);
        let k = Checkpointing::from_args(&args(Some(3), None, false)).unwrap();
        assert_eq!(
            k.flags(),
            [
                "--checkpoint-every-cycles",
                "3",
                "--checkpoint-every-minutes",
                "5"
            ]
        );
        let off = Checkpointing::from_args(&args(None, None, true)).unwrap();
        assert!(off.flags().is_empty());
        assert_eq!(off.sweep_flags(), ["--no-checkpoints"]);
        for bad in [
            args(Some(0), None, false),
            args(None, Some(0.0), false),
            args(None, Some(-1.0), false),
            args(None, Some(f64::NAN), false),
        ] {
            let e = Checkpointing::from_args(&bad).unwrap_err().to_string();
            assert!(
                e.contains("--checkpoint-every") && e.contains("--no-checkpoints"),
                "{e}"
            );
        }
    }
}
