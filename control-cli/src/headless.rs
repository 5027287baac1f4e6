//! `control-cli run`: one process, no bus. The engine steps, the analysis sees every step,
//! and the results land in `--out`: summary.json, CSV tables, figures and, on request, a
//! LAMMPS dump that OVITO opens. With checkpoints, a run killed at any moment continues
//! from the last one (`checkpoints`).

mod checkpoints;

use std::path::{Path, PathBuf};
use std::time::Instant;

use analysis_node::export::{ExportArgs, Exports};
use analysis_node::outputs::write_atomic;
use analysis_node::rotation::{RotationStats, RotationSummary};
use analysis_node::{write_epoch_outputs, CycleAnalysis, OutputOptions, Summary};
use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use msgs::scene::{CollisionForm, Scene};
use msgs::{ParticleState, RotationState};
use serde::Serialize;
use sim_node::engine::EnergyState;
use sim_node::engine::{SimOptions, Simulation};

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Scene file (TOML), e.g. scenes/fig1b.toml.
    pub scene: PathBuf,
    /// Override a scene key: --set plate.frequency_hz=60 (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Results folder (default: `out/<scene file stem>`, as `launch`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Replace results already in --out.
    #[arg(long)]
    pub force: bool,
    /// Threads over spatial strips (worth it from about 10⁴ particles; results for a given
    /// thread count are reproducible, but differ in the last bits from one thread).
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub threads: usize,
    /// LAMMPS dump (OVITO), VTK time series (ParaView) and animated GIF of the run.
    #[command(flatten)]
    pub exports: ExportArgs,
    /// No figures (tables and summary only).
    #[arg(long)]
    pub no_figures: bool,
    /// Skip the energy ledger (plate work and dissipation), which costs one extra pass over
    /// the pairs per step.
    #[arg(long)]
    pub no_energy_ledger: bool,
    #[command(flatten)]
    pub checkpoints: checkpoints::CheckpointArgs,
}

/// summary.json of a headless run: the analysis' numbers, the cost, and the scene as run.
#[derive(Debug, Serialize)]
pub struct RunSummary {
    pub scene_name: String,
    /// v1 − v2, the strength of the convection, with its blocking error (docs/model.md §5).
    pub v1_minus_v2_mm_s: Option<f64>,
    pub v1_minus_v2_stderr_mm_s: Option<f64>,
    /// Cycles per block at which the error of v1 − v2 was taken.
    pub v1_minus_v2_block_cycles: Option<u64>,
    /// |v1 − v2| / its error, and whether that reaches the significance threshold.
    pub v1_minus_v2_sigmas: Option<f64>,
    pub v1_minus_v2_significant: Option<bool>,
    /// How every error bar here was found.
    pub error_method: String,
    pub v1_mm_s: Option<f64>,
    pub v1_stderr_mm_s: Option<f64>,
    pub v2_mm_s: Option<f64>,
    pub v2_stderr_mm_s: Option<f64>,
    /// ⟨E⟩ in m0·m²/s² (m0: the mass of a disk of diameter d0).
    pub kinetic_energy_mean: Option<f64>,
    pub kinetic_energy_stderr: Option<f64>,
    pub cycles_measured: u64,
    pub steps: u64,
    pub wall_seconds: f64,
    pub particle_steps_per_second: f64,
    pub integrator: String,
    pub time_step_s: f64,
    pub contact: ContactEcho,
    /// Energy flows over the whole run (relaxation included), m0·m²/s²; `None` with
    /// --no-energy-ledger.
    pub energy: Option<EnergyReport>,
    /// The frictional path's books (docs/model.md §9), in place of `energy` on a scene with
    /// rotation, Coulomb friction or the Hertz law.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_energy: Option<FrictionEnergyReport>,
    /// The disks' rotation (docs/model.md §9); absent for a scene without rotation.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rotation: Option<RotationSummary>,
    /// Set when the run stopped early (e.g. a non-finite state); the numbers are what was
    /// measured until then.
    pub stopped_early: Option<String>,
    pub warnings: Vec<String>,
    pub analysis: Summary,
    pub scene: Scene,
}

/// The energy ledger of the run: where the plate's work went.
#[derive(Debug, Serialize)]
pub struct EnergyReport {
    pub plate_work: f64,
    pub dissipated_normal: f64,
    pub dissipated_shear: f64,
    /// Work of the unequal pair forces of unequal masses (docs/model.md §1); 0 when monodisperse.
    pub asymmetry_work: f64,
    /// The plate contacts' elastic energy gained along a modulated plate's slope, which the
    /// vertical plate force does not pay for (docs/model.md §5); 0 when B = 0.
    pub slope_work: f64,
    pub initial: EnergyState,
    #[serde(rename = "final")]
    pub end: EnergyState,
    /// Δ energy − (plate work + slope work − dissipation + asymmetry work): the integration
    /// error.
    pub balance_residual: f64,
}

/// The frictional path's energy books and its state at the end (docs/model.md §9).
#[derive(Debug, Serialize)]
pub struct FrictionEnergyReport {
    #[serde(flatten)]
    pub books: sim_node::engine::FrictionLedger,
    #[serde(rename = "final")]
    pub end: sim_node::engine::FrictionEnergy,
    /// Δ energy − (plate work − dissipation + asymmetry work): the integration error.
    pub balance_residual: f64,
}

/// The contact law in both forms (docs/model.md §3), echoed so a user sees what the rates mean.
#[derive(Debug, Serialize)]
pub struct ContactEcho {
    pub stiffness_per_s2: f64,
    pub normal_damping_per_s: f64,
    pub shear_damping_per_s: f64,
    pub pair: CollisionForm,
    pub wall: CollisionForm,
}

/// Files a run writes into --out; any of them means the folder holds an earlier run.
const RESULT_FILES: &[&str] = &[
    "summary.json",
    "blocks.csv",
    "field.csv",
    "displacements.csv",
    "snapshot.png",
    "displacements.png",
    "dump.lammpstrj",
    "run.gif",
    "vtk/run.pvd",
    checkpoints::FILE,
];

/// The results folder a command writes to when not told: `out/<scene file stem>`.
pub fn default_out(scene: &Path) -> PathBuf {
    let stem = scene
        .file_stem()
        .map_or_else(|| "run".into(), |s| s.to_string_lossy());
    Path::new("out").join(stem.as_ref())
}

pub fn run(mut args: RunArgs) -> Result<()> {
    // A resumed run writes into the folder it resumes from.
    let out = match (args.checkpoints.resume.clone(), args.out.take()) {
        (Some(dir), Some(o)) if o != dir => bail!(
            "--resume {} writes its results into {0}; drop --out {} (or make it the same folder)",
            dir.display(),
            o.display()
        ),
        (Some(dir), _) => dir,
        (None, Some(o)) => o,
        (None, None) => default_out(&args.scene),
    };
    run_to(args, out)
}

fn run_to(args: RunArgs, out: PathBuf) -> Result<()> {
    let scene = Scene::load(&args.scene, &args.overrides)?;
    let schedule = args.checkpoints.schedule()?;
    if args.checkpoints.any() {
        checkpoints::catch_stop_signal();
    }
    if args.checkpoints.any() && (args.exports.vtk_every.is_some() || args.exports.gif) {
        bail!(
            "--vtk-every and --gif cannot be combined with checkpoints or --resume (a dump can); \
             drop one of them"
        );
    }
    let resume = args.checkpoints.resume.clone();
    if let Some(dir) = &resume {
        if !dir.join(checkpoints::FILE).is_file() {
            bail!(
                "{} does not exist: --resume DIR needs the --out of a run started with \
                 --checkpoint-every-cycles or --checkpoint-every-minutes that wrote a checkpoint",
                dir.join(checkpoints::FILE).display()
            );
        }
    }
    // A run killed before its summary still leaves a dump or tables: refuse on any of them.
    let earlier: Vec<&str> = RESULT_FILES
        .iter()
        .copied()
        .filter(|f| out.join(f).exists())
        .collect();
    if !earlier.is_empty() && !args.force && resume.is_none() {
        bail!(
            "{} already holds results ({}); choose another --out or pass --force to replace them",
            out.display(),
            earlier.join(", ")
        );
    }
    if args.threads == 0 {
        bail!("--threads must be at least 1");
    }
    // Before --force clears anything: a bad export flag loses no earlier result.
    if args.exports.dump_every == Some(0) {
        bail!("--dump-every must be at least 1");
    }
    if args.exports.vtk_every == Some(0) {
        bail!("--vtk-every must be at least 1");
    }
    let options = SimOptions {
        energy_ledger: !args.no_energy_ledger,
        threads: args.threads,
        ..SimOptions::default()
    };
    // The scene's checks (the stability bound among them) before anything touches --out.
    let (sim, analysis, resumed) = match &resume {
        Some(dir) => {
            let (sim, analysis, run) =
                checkpoints::load(dir, &scene, options, args.exports.dump_every)?;
            (sim, analysis, Some(run))
        }
        None => (
            Simulation::with_options(&scene, options)?,
            CycleAnalysis::from_scene(&scene),
            None,
        ),
    };
    // An unwritable folder is found now, not after the whole run; --force replaces the whole
    // earlier result (epoch folders, figures a --no-figures run would not overwrite), never
    // the run being resumed.
    crate::outdir::prepare(&out, args.force && resume.is_none())?;
    if resume.is_none() {
        // An earlier run's checkpoint must not be resumed as this run's.
        let stale = out.join(checkpoints::FILE);
        if stale.exists() {
            std::fs::remove_file(&stale)
                .with_context(|| format!("cannot remove {}", stale.display()))?;
        }
    }
    let started = Started {
        sim,
        analysis,
        resumed,
        schedule,
    };
    simulate(&args, &out, &scene, started).map_err(|e| {
        if crate::outdir::is_disk_full(&e) {
            // Partial tables and figures are of no use and keep the disk full.
            let removed = crate::outdir::clear_results(&out).unwrap_or(0);
            e.context(format!(
                "the disk holding {} is full; removed the {removed} partial result file(s) \
                 written there; free some space or choose another --out",
                out.display()
            ))
        } else {
            e
        }
    })
}

/// What a run starts stepping from: new, or resumed from a checkpoint.
struct Started {
    sim: Simulation,
    analysis: CycleAnalysis,
    resumed: Option<checkpoints::RunState>,
    schedule: checkpoints::Schedule,
}

/// Steps the scene to its end and writes the results into the prepared --out.
fn simulate(args: &RunArgs, out: &Path, scene: &Scene, started: Started) -> Result<()> {
    let Started {
        mut sim,
        mut analysis,
        resumed,
        mut schedule,
    } = started;
    let scene = scene.clone();
    let rates = scene.contact_rates();
    let contact = ContactEcho {
        stiffness_per_s2: rates.stiffness,
        normal_damping_per_s: rates.normal_damping,
        shear_damping_per_s: sim.physics().shear_damping,
        pair: rates.pair(),
        wall: rates.wall(),
    };
    let law = contact_law_line(&scene, &contact);
    let f = &scene.friction;
    let coulomb = if sim.effects().rotation {
        format!(
            "; rotation on, Coulomb μ pair {} wall {} plate {}",
            f.pair_mu, f.wall_mu, f.plate_mu
        )
    } else {
        String::new()
    };
    eprintln!(
        "{}: N = {}, {} at dt = {:.3e} s; {law}{coulomb}",
        scene.scene.name,
        scene.particles.count,
        scene.run.integrator,
        sim.time_step(),
    );
    for w in sim.warnings() {
        eprintln!("warning: {w}");
    }

    let cycles = scene.run.relax_cycles + scene.run.measure_cycles;
    // The analysis ends the run; the cap only guards against a drive that never completes cycles.
    let planned = cycles * scene.run.steps_per_cycle;
    let cap = planned + 2 * scene.run.steps_per_cycle;
    let bar = progress_bar(planned);
    let mut exports = match (&resumed, args.exports.any()) {
        (Some(run), true) => Some(Exports::resume(&args.exports, out, &scene, run.dump_len)?),
        (None, true) => Some(Exports::new(&args.exports, out, &scene)?),
        (_, false) => None,
    };
    let mut states: Vec<ParticleState> = Vec::with_capacity(sim.particle_count());
    // With rotation, ω and θ are read on the same steps as the states, into one buffer.
    let mut rotation: Option<(Vec<RotationState>, RotationStats)> =
        sim.rotation_states().map(|_| {
            (
                Vec::with_capacity(sim.particle_count()),
                resumed
                    .as_ref()
                    .and_then(|run| run.rotation.clone())
                    .unwrap_or_else(|| RotationStats::new(scene.d0())),
            )
        });
    let started = Instant::now();
    let mut stopped_early = None;
    sim.copy_states(&mut states);
    if let Some((r, _)) = rotation.as_mut() {
        sim.copy_rotation_states(r);
    }
    match &resumed {
        // The checkpoint's sample is in the analysis already.
        Some(_) => {
            schedule.written(sim.header().cycle);
            eprintln!(
                "resumed at step {} (cycle {}) from {}",
                sim.steps(),
                sim.header().cycle,
                out.join(checkpoints::FILE).display()
            );
        }
        None => {
            analysis.push(&sim.header(), &states)?;
            if let Some((r, stats)) = rotation.as_mut().filter(|_| analysis.is_measuring()) {
                stats.push(&states, r);
            }
            // The initial state is a frame of every export, so that a viewer starts where the
            // run did.
            if let Some(x) = exports.as_mut() {
                x.push(
                    &sim.header(),
                    &states,
                    rotation.as_ref().map(|(r, _)| &r[..]),
                )?;
            }
            schedule.written(sim.header().cycle);
        }
    }
    while !analysis.is_ready() && sim.steps() < cap {
        if let Err(e) = sim.step() {
            stopped_early = Some(e.to_string());
            break;
        }
        let header = sim.header();
        // The id-ordered states cost as much as a fifth of a small run: convert them only
        // for a step that something reads (the analysis skips the relaxation's).
        let read = analysis.needs_particles(&header)
            || exports
                .as_ref()
                .is_some_and(|x| x.needs_particles(header.step));
        if read {
            sim.copy_states(&mut states);
            if let Some((r, _)) = rotation.as_mut() {
                sim.copy_rotation_states(r);
            }
        }
        analysis.push(&header, &states)?;
        if let Some((r, stats)) = rotation
            .as_mut()
            .filter(|_| read && analysis.is_measuring())
        {
            stats.push(&states, r);
        }
        if let Some(x) = exports.as_mut() {
            x.push(&header, &states, rotation.as_ref().map(|(r, _)| &r[..]))?;
        }
        if schedule.due(&header) {
            let run = checkpoints::RunState {
                rotation: rotation.as_ref().map(|(_, stats)| stats.clone()),
                dump_every: args.exports.dump_every,
                dump_len: match exports.as_mut() {
                    Some(x) => x.durable_dump_len()?,
                    None => 0,
                },
            };
            checkpoints::save(out, &scene, &sim, &analysis, &run)?;
            schedule.written(header.cycle);
            if checkpoints::stop_requested() {
                bar.finish_and_clear();
                bail!(
                    "stopped on SIGUSR1 at step {} (cycle {}) after writing {}; continue with --resume {}",
                    header.step,
                    header.cycle,
                    out.join(checkpoints::FILE).display(),
                    out.display()
                );
            }
        }
        if header.step.is_multiple_of(1024) {
            bar.set_position(header.step.min(planned));
        }
    }
    bar.finish_and_clear();
    let wall_seconds = started.elapsed().as_secs_f64();
    if let Some(x) = exports {
        for file in x.finish()? {
            eprintln!("wrote {}", file.display());
        }
    }

    let a = analysis.summary();
    let summary = RunSummary {
        scene_name: scene.scene.name.clone(),
        v1_minus_v2_mm_s: a.v1_minus_v2_mm_s,
        v1_minus_v2_stderr_mm_s: a.v1_minus_v2_stderr_mm_s,
        v1_minus_v2_block_cycles: a.v1_minus_v2_block_cycles,
        v1_minus_v2_sigmas: a.v1_minus_v2_sigmas,
        v1_minus_v2_significant: a.v1_minus_v2_significant,
        error_method: a.error_method.clone(),
        v1_mm_s: a.v1_mm_s,
        v1_stderr_mm_s: a.v1_stderr_mm_s,
        v2_mm_s: a.v2_mm_s,
        v2_stderr_mm_s: a.v2_stderr_mm_s,
        kinetic_energy_mean: a.kinetic_energy_mean,
        kinetic_energy_stderr: a.kinetic_energy_stderr,
        cycles_measured: a.cycles_measured,
        steps: sim.steps(),
        wall_seconds,
        particle_steps_per_second: sim.steps() as f64 * sim.particle_count() as f64
            / wall_seconds.max(1e-9),
        integrator: scene.run.integrator.to_string(),
        time_step_s: sim.time_step(),
        contact,
        energy: sim.energy_ledger().map(|l| {
            let end = sim.energy();
            EnergyReport {
                plate_work: l.plate_work,
                dissipated_normal: l.dissipated_normal,
                dissipated_shear: l.dissipated_shear,
                asymmetry_work: l.asymmetry_work,
                slope_work: l.slope_work,
                initial: l.initial,
                end,
                balance_residual: l.residual(&end),
            }
        }),
        friction_energy: sim.friction_ledger().and_then(|l| {
            let end = sim.friction_energy()?;
            Some(FrictionEnergyReport {
                books: l.clone(),
                end,
                balance_residual: l.residual(&end),
            })
        }),
        rotation: rotation.as_mut().map(|(r, stats)| {
            sim.copy_rotation_states(r);
            stats.summary(r)
        }),
        stopped_early: stopped_early.clone(),
        warnings: sim.warnings().to_vec(),
        analysis: a,
        scene: scene.clone(),
    };
    write_outputs(args, out, &scene, &analysis, &summary)?;
    print_summary(&summary, out);
    if let Some(e) = stopped_early {
        bail!(
            "the run stopped early; what was measured until then is in {}: {e}",
            out.display()
        );
    }
    Ok(())
}

/// The contact law as the run's first line states it: the linear law with its collision
/// form (docs/model.md §3), or the Hertz law, whose e and t_c depend on the impact speed.
fn contact_law_line(scene: &Scene, contact: &ContactEcho) -> String {
    if scene.contact.normal_law == msgs::scene::NormalLaw::Hertz {
        return format!(
            "Hertz Y_H = {:.4e} m^-1/2 s⁻², γ = {:.4e} s⁻¹, γ_s = {:.4e} s⁻¹ (e and t_c depend \
             on the impact speed, docs/model.md §9)",
            scene
                .contact
                .hertz_stiffness_per_s2_per_sqrt_m
                .unwrap_or(0.0),
            contact.normal_damping_per_s,
            contact.shear_damping_per_s,
        );
    }
    format!(
        "Y = {:.4e} s⁻², γ = {:.4e} s⁻¹, γ_s = {:.4e} s⁻¹ ⇔ pair e = {:.4}, t_c = {:.4} ms; \
         wall e = {:.4}, t_c = {:.4} ms",
        contact.stiffness_per_s2,
        contact.normal_damping_per_s,
        contact.shear_damping_per_s,
        contact.pair.restitution,
        contact.pair.contact_time_s * 1e3,
        contact.wall.restitution,
        contact.wall.contact_time_s * 1e3,
    )
}

fn progress_bar(len: u64) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} steps, ETA {eta}",
        )
        .expect("valid template"),
    );
    bar
}

/// The same files as an epoch of the bus analysis node (tables, figures), then the run's
/// summary.json; every file written atomically.
fn write_outputs(
    args: &RunArgs,
    out: &Path,
    scene: &Scene,
    analysis: &CycleAnalysis,
    summary: &RunSummary,
) -> Result<()> {
    let options = OutputOptions {
        figures: !args.no_figures,
        summary: false,
        ..OutputOptions::default()
    };
    write_epoch_outputs(scene, analysis, out, &options)?;
    let path = out.join("summary.json");
    write_atomic(&path, serde_json::to_string_pretty(summary)?.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

fn print_summary(s: &RunSummary, out: &Path) {
    let pm = |v: Option<f64>, e: Option<f64>| match (v, e) {
        (Some(v), Some(e)) => format!("{v:.3} ± {e:.3}"),
        (Some(v), None) => format!("{v:.3}"),
        _ => "n/a".to_string(),
    };
    println!("scene            {}", s.scene_name);
    println!(
        "v1 - v2          {}",
        analysis_node::node::difference_text(&s.analysis)
    );
    println!("v1               {} mm/s", pm(s.v1_mm_s, s.v1_stderr_mm_s));
    println!("v2               {} mm/s", pm(s.v2_mm_s, s.v2_stderr_mm_s));
    println!(
        "<E>              {} m0·m²/s²",
        pm(s.kinetic_energy_mean, s.kinetic_energy_stderr)
    );
    if let Some(r) = &s.rotation {
        println!(
            "<E_rot>          {} m0·m²/s², ω rms at the end {:.4} rad/s",
            pm(r.rotational_energy_mean, None),
            r.omega_rms_final_rad_s
        );
    }
    println!(
        "cycles measured  {} (error of v1 - v2 from blocks of {})",
        s.cycles_measured,
        match s.v1_minus_v2_block_cycles {
            Some(1) => "1 cycle".to_string(),
            Some(b) => format!("{b} cycles"),
            None => "-".to_string(),
        }
    );
    println!(
        "steps            {} in {:.2} s ({:.3e} particle-steps/s)",
        s.steps, s.wall_seconds, s.particle_steps_per_second
    );
    println!("results          {}", out.display());
}
