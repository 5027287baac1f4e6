//! `control-cli figure fig1a|fig1b|fig2|fig3|fig4|claims|all`: each figure of the paper from
//! the scenes as the paper states them, as sweeps of headless points (`sweep`), drawn as PNG
//! and SVG with the CSV behind every plot and a JSON of the numbers REPRODUCTION.md quotes.
//!
//! The points go to `--work` (default `out/figures`, `out/figures-quick` with `--quick`) and
//! are resumable like any sweep: a second call redraws from the points already run. The
//! figures go to `--out` (default `out/paper-figures`, `out/paper-figures-quick` with
//! `--quick`); `--update-committed` writes the tracked copies in `figures/` that
//! REPRODUCTION.md shows, so that no default run rewrites a tracked file.
//!
//! Seeds are combined as in [`crate::sweep::combine_seeds`]: the mean of the per-seed means,
//! with the larger of the propagated block error and the between-seed standard error.

use std::path::{Path, PathBuf};
use std::time::Instant;

use analysis_node::fits::{self, fit_exponential, fit_linear, Fit};
use analysis_node::plot::{self, Marker, Series, SeriesPlot, SeriesPoint};
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use serde_json::{json, Value};

use crate::sweep::{self, AveragedRow, ExecOptions, Row, SeedMean, SweepSpec};

#[derive(Debug, Args)]
pub struct FigureArgs {
    /// Which figure (all: every one, Fig. 2 last as it costs the most).
    #[arg(value_enum)]
    pub which: Which,
    /// Where the figures, CSVs and JSONs go (default out/paper-figures/,
    /// out/paper-figures-quick/ with --quick).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Write to figures/, the tracked copies REPRODUCTION.md shows (full runs only).
    #[arg(long, conflicts_with_all = ["out", "quick"])]
    pub update_committed: bool,
    /// Where the sweep points go (default out/figures/, out/figures-quick/ with --quick).
    #[arg(long, value_name = "DIR")]
    pub work: Option<PathBuf>,
    /// Fewer cycles, seeds and points: every figure in a minute or two, numbers not to quote.
    #[arg(long)]
    pub quick: bool,
    /// Child processes at once (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Which {
    Fig1a,
    Fig1b,
    Fig2,
    Fig3,
    Fig4,
    /// Claims 2 and 3 of docs/model.md §8: γ×10, γ_s = 0, Y, w = 0, random start, B = 0 at 50 Hz.
    Claims,
    /// The Fig. 2 sweep at A0 = 0.5 on the bus: one running simulation, control-cli steps f,
    /// the analysis node's epochs; compared with the headless points of `fig2`.
    Fig2Bus,
    All,
}

/// One sweep of a figure.
#[derive(Debug, Clone)]
struct Job {
    name: &'static str,
    scene: &'static str,
    vary: Vec<String>,
    seeds: u64,
    sets: Vec<String>,
    raise_steps: bool,
    figures: bool,
}

impl Job {
    fn new(name: &'static str, scene: &'static str) -> Job {
        Job {
            name,
            scene,
            vary: vec![],
            seeds: 1,
            sets: vec![],
            raise_steps: false,
            figures: false,
        }
    }
    fn vary(mut self, v: &str) -> Job {
        self.vary.push(v.into());
        self
    }
    fn set(mut self, s: &str) -> Job {
        self.sets.push(s.into());
        self
    }
    fn seeds(mut self, n: u64) -> Job {
        self.seeds = n;
        self
    }
    fn raise(mut self) -> Job {
        self.raise_steps = true;
        self
    }
    fn figures(mut self) -> Job {
        self.figures = true;
        self
    }
}

/// A finished sweep: its rows, seed averages and cost.
struct Done {
    job: Job,
    dir: PathBuf,
    rows: Vec<Row>,
    averaged: Vec<AveragedRow>,
}

impl Done {
    fn core_seconds(&self) -> f64 {
        self.rows.iter().filter_map(|r| r.wall_seconds).sum::<f64>() + 0.0
    }

    fn cost(&self) -> Value {
        let count = |s: &str| self.rows.iter().filter(|r| r.status == s).count();
        json!({
            "sweep": self.job.name,
            "scene": self.job.scene,
            "vary": self.job.vary,
            "set": self.job.sets,
            "seeds": self.job.seeds,
            "raise_steps": self.job.raise_steps,
            "points": self.rows.len(),
            "done": count("done"),
            "refused": count("refused"),
            "failed": count("failed") + count("stopped_early"),
            "core_seconds": self.core_seconds(),
            "dir": self.dir.display().to_string(),
        })
    }
}

struct Context_ {
    out: PathBuf,
    work: PathBuf,
    quick: bool,
    jobs: usize,
}

impl Context_ {
    fn run(&self, figure: &str, job: Job) -> Result<Done> {
        let dir = self.work.join(figure).join(job.name);
        let def = sweep::SweepDefArgs {
            vary: job.vary.clone(),
            seeds: job.seeds,
            first_seed: 1,
            overrides: job.sets.clone(),
            out: Some(dir.clone()),
            raise_steps: job.raise_steps,
        };
        let spec = SweepSpec::from_args(Path::new(job.scene), &def)?;
        let opts = ExecOptions {
            jobs: self.jobs,
            shard: None,
            figures: job.figures,
            checkpoints: sweep::Checkpointing::default(),
            exe: None,
        };
        eprintln!("{figure}/{}: {} points", job.name, spec.points().len());
        let report = sweep::execute(&spec, &opts)?;
        if !report.refused.is_empty() || !report.failed.is_empty() {
            report.print();
        }
        let rows = sweep::collect(&dir)?;
        sweep::write_collected(&dir, &rows)?;
        let averaged = sweep::average_over_seeds(&rows);
        Ok(Done {
            job,
            dir,
            rows,
            averaged,
        })
    }

    fn path(&self, name: &str) -> PathBuf {
        self.out.join(name)
    }

    /// Copies `seed=1/<stem>.{png,svg}` (and a CSV) of a sweep into the figure folder.
    fn copy_point_figure(
        &self,
        done: &Done,
        stem: &str,
        csv: &str,
        to: &str,
    ) -> Result<Vec<String>> {
        let Some(row) = done.rows.iter().find(|r| r.status == "done") else {
            bail!("{}: no point finished; nothing to draw", done.job.name);
        };
        let from = done.dir.join(&row.name);
        let mut written = vec![];
        for (src, dst) in [
            (format!("{stem}.png"), format!("{to}.png")),
            (format!("{stem}.svg"), format!("{to}.svg")),
            (csv.to_string(), format!("{to}.csv")),
        ] {
            let src = from.join(src);
            if src.exists() {
                std::fs::copy(&src, self.path(&dst))
                    .with_context(|| format!("cannot copy {}", src.display()))?;
                written.push(dst);
            }
        }
        Ok(written)
    }

    fn write_json(&self, name: &str, value: &Value) -> Result<()> {
        let p = self.path(name);
        std::fs::write(&p, serde_json::to_string_pretty(value)? + "\n")
            .with_context(|| format!("cannot write {}", p.display()))
    }

    fn write_text(&self, name: &str, text: &str) -> Result<()> {
        let p = self.path(name);
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))
    }
}

pub fn run(args: FigureArgs) -> Result<()> {
    let ctx = Context_ {
        out: args.out.clone().unwrap_or_else(|| {
            PathBuf::from(if args.update_committed {
                "figures"
            } else if args.quick {
                "out/paper-figures-quick"
            } else {
                "out/paper-figures"
            })
        }),
        work: args.work.clone().unwrap_or_else(|| {
            PathBuf::from(if args.quick {
                "out/figures-quick"
            } else {
                "out/figures"
            })
        }),
        quick: args.quick,
        jobs: match args.jobs {
            Some(0) => bail!("--jobs must be at least 1"),
            Some(j) => j,
            None => sweep::default_jobs(),
        },
    };
    std::fs::create_dir_all(&ctx.out)
        .with_context(|| format!("cannot create {}", ctx.out.display()))?;
    let list: &[Which] = match args.which {
        Which::All => &[
            Which::Fig1a,
            Which::Fig1b,
            Which::Fig3,
            Which::Fig4,
            Which::Claims,
            Which::Fig2,
            Which::Fig2Bus,
        ],
        ref w => std::slice::from_ref(w),
    };
    for w in list {
        let t0 = Instant::now();
        let machine = crate::study::machine::Machine::now();
        let (name, mut summary) = match w {
            Which::Fig1a => ("fig1a", fig1(&ctx, "fig1a")?),
            Which::Fig1b => ("fig1b", fig1(&ctx, "fig1b")?),
            Which::Fig2 => ("fig2", fig2(&ctx)?),
            Which::Fig3 => ("fig3", fig3(&ctx)?),
            Which::Fig4 => ("fig4", fig4(&ctx)?),
            Which::Claims => ("claims", claims(&ctx)?),
            Which::Fig2Bus => ("fig2_bus", fig2_bus(&ctx)?),
            Which::All => unreachable!(),
        };
        summary["figure"] = json!(name);
        summary["quick"] = json!(ctx.quick);
        summary["jobs"] = json!(ctx.jobs);
        summary["machine"] = machine.json();
        summary["wall_seconds_this_call"] = json!(t0.elapsed().as_secs_f64());
        summary["command"] = json!(format!(
            "control-cli figure {name}{}",
            if ctx.quick {
                " --quick"
            } else if args.update_committed {
                " --update-committed"
            } else {
                ""
            }
        ));
        ctx.write_json(&format!("{name}.json"), &summary)?;
        eprintln!(
            "{name}: written to {} ({:.0} s)",
            ctx.out.display(),
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

fn seed_json(m: Option<SeedMean>) -> Value {
    match m {
        Some(m) => json!({"mean": m.mean, "error": m.error, "seeds": m.seeds}),
        None => Value::Null,
    }
}

fn numbers(a: &AveragedRow) -> Value {
    json!({
        "params": a.params.iter().map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
        "v1_mm_s": seed_json(a.v1),
        "v2_mm_s": seed_json(a.v2),
        "v1_minus_v2_mm_s": seed_json(a.v1_minus_v2),
        "kinetic_energy": seed_json(a.energy),
        "seeds_done": a.done,
        "cycles_measured_total": a.cycles,
        "steps_per_cycle": a.steps_per_cycle,
        "not_done": a.not_done,
    })
}

/// Per-seed values of one quantity, so a reader sees the spread (and the signs) directly.
fn per_seed(done: &Done, pick: fn(&Row) -> Option<f64>) -> Value {
    json!(done
        .rows
        .iter()
        .map(|r| json!({"seed": r.seed, "value": pick(r), "status": r.status}))
        .collect::<Vec<_>>())
}

// ---------------------------------------------------------------------------------------
// Fig. 1
// ---------------------------------------------------------------------------------------

fn fig1(ctx: &Context_, fig: &'static str) -> Result<Value> {
    let (scene, scene_a): (&'static str, &'static str) = if fig == "fig1a" {
        ("scenes/fig1a.toml", "scenes/fig1a_reading_a.toml")
    } else {
        ("scenes/fig1b.toml", "scenes/fig1b_reading_a.toml")
    };
    let mut main = Job::new("reading_c", scene).figures().seeds(3);
    if ctx.quick {
        main = main.seeds(1).set("run.relax_cycles=5");
    }
    let c = ctx.run(fig, main)?;
    let (stem, csv) = if fig == "fig1a" {
        ("displacements", "displacements.csv")
    } else {
        ("snapshot", "field.csv")
    };
    let mut files = ctx.copy_point_figure(&c, stem, csv, fig)?;
    let mut result = json!({
        "reading_c": numbers(&c.averaged[0]),
        "reading_c_per_seed_v1_minus_v2": per_seed(&c, |r| r.v1_minus_v2),
    });
    let mut costs = vec![c.cost()];
    if !ctx.quick {
        let a = ctx.run(fig, Job::new("reading_a", scene_a).figures())?;
        files.extend(ctx.copy_point_figure(&a, stem, csv, &format!("{fig}_reading_a"))?);
        result["reading_a"] = numbers(&a.averaged[0]);
        costs.push(a.cost());
    }
    // The other panel's picture of the same run is useful too (Fig. 1a is displacements,
    // but its velocity field shows the cells as well).
    let (other, other_csv) = if fig == "fig1a" {
        ("snapshot", "field.csv")
    } else {
        ("displacements", "displacements.csv")
    };
    files.extend(ctx.copy_point_figure(&c, other, other_csv, &format!("{fig}_{other}"))?);
    result["files"] = json!(files);
    result["sweeps"] = json!(costs);
    Ok(result)
}

// ---------------------------------------------------------------------------------------
// Fig. 2
// ---------------------------------------------------------------------------------------

fn point(x: f64, m: Option<SeedMean>) -> Option<SeriesPoint> {
    m.map(|m| SeriesPoint {
        x,
        y: m.mean,
        error: m.error,
    })
}

fn series_of(
    label: String,
    rows: &[&AveragedRow],
    x_key: &str,
    pick: fn(&AveragedRow) -> Option<SeedMean>,
    marker: Marker,
) -> Series {
    let mut points: Vec<SeriesPoint> = rows
        .iter()
        .filter_map(|r| point(r.param(x_key)?, pick(r)))
        .collect();
    points.sort_by(|a, b| a.x.total_cmp(&b.x));
    Series {
        label,
        points,
        marker: Some(marker),
        line: true,
    }
}

const F: &str = "plate.frequency_hz";
const A0: &str = "plate.amplitude_d0";
const GAMMA: &str = "contact.normal_damping_per_s";

fn fig2(ctx: &Context_) -> Result<Value> {
    let q = ctx.quick;
    let main = if q {
        Job::new("main", "scenes/fig2.toml")
            .vary("plate.frequency_hz=20:100:20")
            .vary("plate.amplitude_d0=0.3,0.5,0.7")
            .set("run.relax_cycles=5")
            .set("run.measure_cycles=10")
    } else {
        Job::new("main", "scenes/fig2.toml")
            .vary("plate.frequency_hz=20:100:10")
            .vary("plate.amplitude_d0=0.3,0.5,0.7")
            .seeds(3)
    };
    let main = ctx.run("fig2", main)?;
    let gamma = if q {
        Job::new("gamma", "scenes/fig2.toml")
            .vary("plate.frequency_hz=40:80:20")
            .vary("contact.normal_damping_per_s=250,2000")
            .set("run.relax_cycles=5")
            .set("run.measure_cycles=10")
            .raise()
    } else {
        Job::new("gamma", "scenes/fig2.toml")
            .vary("plate.frequency_hz=20:100:10")
            .vary("contact.normal_damping_per_s=250,1000,2000")
            .set("run.measure_cycles=100")
            .seeds(2)
            .raise()
    };
    let gamma = ctx.run("fig2", gamma)?;
    // Reading A from 40 Hz: its step bound needs 1.6e8/f² Gear steps per cycle (4e5 at 20 Hz,
    // 1.8e5 at 30 Hz), which alone would cost more than the rest of the figure; Γ < 1.8 there.
    let reading_a = (!q)
        .then(|| {
            ctx.run(
                "fig2",
                Job::new("reading_a", "scenes/fig2.toml")
                    .vary("plate.frequency_hz=40:100:10")
                    .set("contact.stiffness_per_s2=5.0e7")
                    .set("contact.normal_damping_per_s=5000")
                    .set("contact.shear_damping_times_frequency=2.0e6")
                    .set("run.measure_cycles=20")
                    .raise(),
            )
        })
        .transpose()?;

    let by_a0 = |a0: f64| -> Vec<&AveragedRow> {
        main.averaged
            .iter()
            .filter(|r| r.param(A0).is_some_and(|a| (a - a0).abs() < 1e-9))
            .collect()
    };
    let cycles_note = if q { "quick" } else { "3 seeds × 200 cycles" };
    // The paper's markers: + and * for A0 = 0.7, × and ○ for 0.5, ◇ for 0.3.
    let mut v_series = vec![];
    for (a0, m1, m2) in [
        (0.7, Marker::Plus, Marker::Triangle),
        (0.5, Marker::Cross, Marker::Circle),
        (0.3, Marker::Diamond, Marker::Square),
    ] {
        let rows = by_a0(a0);
        v_series.push(series_of(
            format!("v1, A0 = {a0} d0"),
            &rows,
            F,
            |r| r.v1,
            m1,
        ));
        v_series.push(series_of(
            format!("v2, A0 = {a0} d0"),
            &rows,
            F,
            |r| r.v2,
            m2,
        ));
    }
    plot::plot_series(
        &SeriesPlot {
            title: format!("Fig. 2: v1 (centre), v2 (edges) against f, B = 0.5 ({cycles_note})"),
            x_label: "f / Hz".into(),
            y_label: "v / (mm/s)".into(),
            series: v_series,
        },
        &ctx.path("fig2"),
    )?;
    let mut d_series = vec![];
    for (a0, m) in [
        (0.7, Marker::Plus),
        (0.5, Marker::Cross),
        (0.3, Marker::Diamond),
    ] {
        d_series.push(series_of(
            format!("A0 = {a0} d0"),
            &by_a0(a0),
            F,
            |r| r.v1_minus_v2,
            m,
        ));
    }
    if let Some(a) = &reading_a {
        let rows: Vec<&AveragedRow> = a.averaged.iter().collect();
        d_series.push(series_of(
            "A0 = 0.5 d0, reading A (1 seed × 20 cycles)".into(),
            &rows,
            F,
            |r| r.v1_minus_v2,
            Marker::Square,
        ));
    }
    plot::plot_series(
        &SeriesPlot {
            title: format!("Fig. 2: convection strength v1 − v2 against f ({cycles_note})"),
            x_label: "f / Hz".into(),
            y_label: "v1 − v2 / (mm/s)".into(),
            series: d_series.clone(),
        },
        &ctx.path("fig2_v1_minus_v2"),
    )?;
    // Claim 5: γ/2 .. 4γ at A0 = 0.5 (γ = 500 s⁻¹ from the main sweep).
    let mut g_rows: Vec<(f64, Vec<&AveragedRow>)> = vec![(500.0, by_a0(0.5))];
    for g in [250.0, 1000.0, 2000.0] {
        let rows: Vec<&AveragedRow> = gamma
            .averaged
            .iter()
            .filter(|r| r.param(GAMMA).is_some_and(|x| (x - g).abs() < 1e-9))
            .collect();
        if !rows.is_empty() {
            g_rows.push((g, rows));
        }
    }
    g_rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    let markers = [
        Marker::Triangle,
        Marker::Cross,
        Marker::Circle,
        Marker::Square,
    ];
    let g_series: Vec<Series> = g_rows
        .iter()
        .enumerate()
        .map(|(k, (g, rows))| {
            series_of(
                format!(
                    "γ = {g} s⁻¹{}",
                    if *g == 500.0 {
                        " (the paper's 50g)"
                    } else {
                        ""
                    }
                ),
                rows,
                F,
                |r| r.v1_minus_v2,
                markers[k % markers.len()],
            )
        })
        .collect();
    plot::plot_series(
        &SeriesPlot {
            title: "Claim 5: v1 − v2 against f for γ/2, γ, 2γ, 4γ (A0 = 0.5 d0)".into(),
            x_label: "f / Hz".into(),
            y_label: "v1 − v2 / (mm/s)".into(),
            series: g_series.clone(),
        },
        &ctx.path("fig2_gamma"),
    )?;

    // The table behind the three plots.
    let mut csv = String::from(
        "sweep,A0_d0,gamma_per_s,reading,f_hz,seeds_done,v1_mm_s,v1_err,v2_mm_s,v2_err,\
         v1_minus_v2_mm_s,v1_minus_v2_err,kinetic_energy_mean,kinetic_energy_err,steps_per_cycle,not_done\n",
    );
    let cell = |m: Option<SeedMean>| match m {
        Some(m) => format!(
            "{},{}",
            m.mean,
            m.error.map(|e| e.to_string()).unwrap_or_default()
        ),
        None => ",".into(),
    };
    let mut add =
        |sweep: &str, reading: &str, rows: &[AveragedRow], a0: Option<f64>, g: Option<f64>| {
            for r in rows {
                csv.push_str(&format!(
                    "{sweep},{},{},{reading},{},{},{},{},{},{},{},\"{}\"\n",
                    r.param(A0)
                        .or(a0)
                        .map(|v| v.to_string())
                        .unwrap_or_default(),
                    r.param(GAMMA)
                        .or(g)
                        .map(|v| v.to_string())
                        .unwrap_or_default(),
                    r.param(F).map(|v| v.to_string()).unwrap_or_default(),
                    r.done,
                    cell(r.v1),
                    cell(r.v2),
                    cell(r.v1_minus_v2),
                    cell(r.energy),
                    r.steps_per_cycle,
                    r.not_done.join("; ")
                ));
            }
        };
    add("main", "C", &main.averaged, None, Some(500.0));
    add("gamma", "C", &gamma.averaged, Some(0.5), None);
    if let Some(a) = &reading_a {
        add("reading_a", "A", &a.averaged, Some(0.5), Some(5000.0));
    }
    ctx.write_text("fig2.csv", &csv)?;

    // Where is the maximum of v1 − v2?
    let peaks = |series: &[Series]| -> Vec<Value> {
        series
            .iter()
            .map(|s| {
                let p = peak(&s.points, 4000, 0x5eed);
                json!({"series": s.label, "peak": p})
            })
            .collect()
    };
    let mut result = json!({
        "v1_minus_v2_peaks_by_amplitude": peaks(&d_series),
        "v1_minus_v2_peaks_by_gamma": peaks(&g_series),
        "main": main.averaged.iter().map(numbers).collect::<Vec<_>>(),
        "gamma": gamma.averaged.iter().map(numbers).collect::<Vec<_>>(),
        "files": ["fig2.png", "fig2.svg", "fig2_v1_minus_v2.png", "fig2_v1_minus_v2.svg",
                  "fig2_gamma.png", "fig2_gamma.svg", "fig2.csv"],
    });
    let mut costs = vec![main.cost(), gamma.cost()];
    if let Some(a) = &reading_a {
        result["reading_a"] = json!(a.averaged.iter().map(numbers).collect::<Vec<_>>());
        costs.push(a.cost());
    }
    result["sweeps"] = json!(costs);
    Ok(result)
}

/// [`fits::peak`] of a series, as figures.json records it (null for an empty series).
pub fn peak(points: &[SeriesPoint], draws: usize, seed: u64) -> Value {
    let points: Vec<_> = points.iter().map(|p| (p.x, p.y, p.error)).collect();
    serde_json::to_value(fits::peak(&points, draws, seed)).unwrap_or(Value::Null)
}

// ---------------------------------------------------------------------------------------
// Fig. 2 on the bus
// ---------------------------------------------------------------------------------------

/// A0 = 0.5 d0, f stepped from 20 to 100 Hz on one running simulation (`control-cli launch
/// --forever`, then `param set f` whenever the analysis node has closed the epoch). The step
/// is fixed for the whole run: dt = 1/(20 Hz · 9000) = 5.56e-6 s, the headless dt at 60 Hz
/// (9000 steps per cycle at 20 Hz, 1800 at 100 Hz; the headless points have 3000 at every f).
/// Each epoch relaxes 10 cycles from the state the previous f left and measures 100.
fn fig2_bus(ctx: &Context_) -> Result<Value> {
    use std::process::{Command, Stdio};
    let exe = std::env::current_exe().context("cannot find this binary")?;
    let dir = ctx.work.join("fig2").join("bus");
    let freqs: Vec<f64> = if ctx.quick {
        vec![40.0, 60.0, 80.0]
    } else {
        (2..=10).map(|k| 10.0 * k as f64).collect()
    };
    let (relax, measure) = if ctx.quick { (3, 10) } else { (10, 100) };
    let t0 = Instant::now();
    let epoch_file = |k: usize| dir.join(format!("epoch-{k:02}")).join("summary.json");
    let read = |k: usize| -> Option<Value> {
        serde_json::from_str(&std::fs::read_to_string(epoch_file(k)).ok()?).ok()
    };
    let complete = |k: usize, f: f64| {
        read(k).is_some_and(|s| {
            s["done"].as_bool() == Some(true)
                && s["frequency_hz"]
                    .as_f64()
                    .is_some_and(|x| (x - f).abs() < 1e-9)
        })
    };
    let reused =
        dir.join("summary.json").exists() && freqs.iter().enumerate().all(|(k, &f)| complete(k, f));
    if !reused {
        // A fresh folder rather than `launch --force` (which analysis-node refused when this
        // was written: "unexpected argument '--force'").
        if dir.exists() {
            std::fs::remove_dir_all(&dir)
                .with_context(|| format!("cannot clear {}", dir.display()))?;
        }
        std::fs::create_dir_all(&dir)?;
        let prefix = format!("iss4fig2_{}_", std::process::id());
        let log = std::fs::File::create(dir.join("launch.log"))?;
        let mut child = Command::new(&exe)
            .args([
                "launch",
                "scenes/fig2.toml",
                "--forever",
                "--lossless",
                "--no-figures",
            ])
            .args([
                "--relax-cycles",
                &relax.to_string(),
                "--prefix",
                &prefix,
                "--out",
            ])
            .arg(&dir)
            .args(["--set", &format!("plate.frequency_hz={}", freqs[0])])
            .args(["--set", "run.steps_per_cycle=9000"])
            .args(["--set", &format!("run.relax_cycles={relax}")])
            .args(["--set", &format!("run.measure_cycles={measure}")])
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .context("cannot start control-cli launch")?;
        let bus = |args: &[&str]| -> Result<()> {
            let out = Command::new(&exe)
                .args(args)
                .args(["--prefix", &prefix])
                .output()
                .with_context(|| format!("cannot run control-cli {}", args.join(" ")))?;
            if !out.status.success() {
                bail!(
                    "control-cli {} failed: {}",
                    args.join(" "),
                    String::from_utf8_lossy(&out.stderr).trim()
                );
            }
            Ok(())
        };
        let result = (|| -> Result<()> {
            for (k, &f) in freqs.iter().enumerate() {
                if k > 0 {
                    bus(&["param", "set", "f", &f.to_string()])?;
                }
                eprintln!("fig2_bus: epoch {k}, f = {f} Hz");
                while !complete(k, f) {
                    if let Some(status) = child.try_wait()? {
                        bail!("control-cli launch ended ({status}) before epoch {k} (f = {f} Hz) closed; see {}",
                            dir.join("launch.log").display());
                    }
                    std::thread::sleep(std::time::Duration::from_millis(200));
                }
            }
            Ok(())
        })();
        let stopped = bus(&["stop"]);
        let status = child.wait()?;
        result?;
        stopped?;
        if !status.success() {
            bail!(
                "control-cli launch exited with {status}; see {}",
                dir.join("launch.log").display()
            );
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    // The headless points at A0 = 0.5 (fig2/main), if they have been run.
    let headless: Vec<AveragedRow> = sweep::collect(&ctx.work.join("fig2").join("main"))
        .map(|rows| sweep::average_over_seeds(&rows))
        .unwrap_or_default()
        .into_iter()
        .filter(|r| r.param(A0).is_some_and(|a| (a - 0.5).abs() < 1e-9))
        .collect();
    let mut bus_pts = vec![];
    let mut csv = String::from(
        "f_hz,epoch,bus_v1_mm_s,bus_v1_err,bus_v2_mm_s,bus_v2_err,bus_v1_minus_v2_mm_s,bus_v1_minus_v2_err,\
         bus_kinetic_energy_mean,bus_cycles,headless_v1_minus_v2_mm_s,headless_v1_minus_v2_err,difference_over_error\n",
    );
    let mut chi2 = 0.0;
    let mut compared = 0usize;
    for (k, &f) in freqs.iter().enumerate() {
        let Some(s) = read(k) else { continue };
        let d = s["v1_minus_v2_mm_s"].as_f64();
        let de = s["v1_minus_v2_stderr_mm_s"].as_f64();
        if let Some(y) = d {
            bus_pts.push(SeriesPoint { x: f, y, error: de });
        }
        let h = headless
            .iter()
            .find(|r| r.param(F).is_some_and(|x| (x - f).abs() < 1e-9))
            .and_then(|r| r.v1_minus_v2);
        let z = match (d, de, h) {
            (Some(d), Some(de), Some(h)) => {
                let e = (de * de + h.error.unwrap_or(0.0).powi(2)).sqrt();
                let z = (d - h.mean) / e;
                chi2 += z * z;
                compared += 1;
                Some(z)
            }
            _ => None,
        };
        let o = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
        csv.push_str(&format!(
            "{f},{k},{},{},{},{},{},{},{},{},{},{},{}\n",
            o(s["v1_mm_s"].as_f64()),
            o(s["v1_stderr_mm_s"].as_f64()),
            o(s["v2_mm_s"].as_f64()),
            o(s["v2_stderr_mm_s"].as_f64()),
            o(d),
            o(de),
            o(s["kinetic_energy_mean"].as_f64()),
            o(s["cycles_measured"].as_f64()),
            o(h.map(|h| h.mean)),
            o(h.and_then(|h| h.error)),
            o(z)
        ));
    }
    ctx.write_text("fig2_bus.csv", &csv)?;
    let headless_rows: Vec<&AveragedRow> = headless.iter().collect();
    let mut series = vec![Series {
        label: format!("bus: one run, f stepped, {relax} + {measure} cycles per epoch"),
        points: bus_pts,
        marker: Some(Marker::Circle),
        line: true,
    }];
    if !headless_rows.is_empty() {
        series.push(series_of(
            "headless: fresh start per f, 20 + 200 cycles, 3 seeds".into(),
            &headless_rows,
            F,
            |r| r.v1_minus_v2,
            Marker::Cross,
        ));
    }
    plot::plot_series(
        &SeriesPlot {
            title: "Fig. 2 on the bus vs headless: v1 − v2 against f, A0 = 0.5 d0".into(),
            x_label: "f / Hz".into(),
            y_label: "v1 − v2 / (mm/s)".into(),
            series,
        },
        &ctx.path("fig2_bus"),
    )?;
    Ok(json!({
        "reused_previous_run": reused,
        "bus_run_wall_seconds": if reused { Value::Null } else { json!(wall) },
        "chi2_bus_vs_headless": chi2,
        "frequencies_compared": compared,
        "epochs": (0..freqs.len()).filter_map(read).collect::<Vec<_>>(),
        "files": ["fig2_bus.png", "fig2_bus.svg", "fig2_bus.csv"],
        "dir": dir.display().to_string(),
    }))
}

// ---------------------------------------------------------------------------------------
// Fig. 3
// ---------------------------------------------------------------------------------------

fn fig3(ctx: &Context_) -> Result<Value> {
    let q = ctx.quick;
    let seeds = |n: u64| if q { 1 } else { n };
    let quick = |j: Job| if q { j.set("run.relax_cycles=3") } else { j };
    let jobs = [
        quick(
            Job::new("fig3a", "scenes/fig3a.toml")
                .figures()
                .seeds(seeds(3)),
        ),
        quick(
            Job::new("fig3b", "scenes/fig3b.toml")
                .figures()
                .seeds(seeds(3)),
        ),
        quick(
            Job::new("fig3c", "scenes/fig3c.toml")
                .figures()
                .seeds(seeds(3)),
        ),
        quick(
            Job::new("fig3d", "scenes/fig3d.toml")
                .figures()
                .seeds(seeds(6)),
        ),
        // Claim 8's second half: shear friction between particles (200g/f at 100 Hz, as in
        // Fig. 1) but none with the walls.
        quick(
            Job::new("fig3d_wall_shear_off", "scenes/fig3d.toml")
                .figures()
                .seeds(seeds(6))
                .set("contact.shear_damping_per_s=20")
                .set("contact.wall_shear=false"),
        ),
    ];
    // Claims 7 and 8 over 100 measured cycles (the scenes' 10 and 15 leave the wall flow of
    // Fig. 3d and the surface of Fig. 3c within their error bars): numbers only, no figures.
    let long = |name: &'static str, scene: &'static str, seeds: u64| {
        Job::new(name, scene)
            .seeds(seeds)
            .set("run.measure_cycles=100")
    };
    let mut jobs = jobs.to_vec();
    if !q {
        jobs.push(long("fig3c_long", "scenes/fig3c.toml", 3));
        jobs.push(long("fig3d_long", "scenes/fig3d.toml", 6));
        jobs.push(
            long("fig3d_wall_shear_off_long", "scenes/fig3d.toml", 6)
                .set("contact.shear_damping_per_s=20")
                .set("contact.wall_shear=false"),
        );
    }
    let mut result = json!({});
    let mut files = vec![];
    let mut costs = vec![];
    for job in jobs {
        let name = job.name;
        let figures = job.figures;
        let d = ctx.run("fig3", job)?;
        match name {
            _ if !figures => {}
            "fig3b" => {
                files.extend(ctx.copy_point_figure(&d, "snapshot", "field.csv", name)?);
            }
            _ => {
                files.extend(ctx.copy_point_figure(
                    &d,
                    "displacements",
                    "displacements.csv",
                    name,
                )?);
                files.extend(ctx.copy_point_figure(
                    &d,
                    "snapshot",
                    "field.csv",
                    &format!("{name}_snapshot"),
                )?);
            }
        }
        let mut n = numbers(&d.averaged[0]);
        n["per_seed_v2_mm_s"] = per_seed(&d, |r| r.v2);
        n["per_seed_v1_mm_s"] = per_seed(&d, |r| r.v1);
        if name.starts_with("fig3c") || name == "fig3a" {
            n["surface"] = surface_profiles(&d)?;
        }
        result[name] = n;
        costs.push(d.cost());
    }
    result["files"] = json!(files);
    result["sweeps"] = json!(costs);
    Ok(result)
}

/// Height of the time-averaged bed surface near the walls and in the centre, from field.csv:
/// in each column of bins, the highest bin whose mean occupancy is at least half the
/// column's median occupancy over the bins below it (so a few particles thrown up do not
/// count). A heap at the wall shows as a wall height above the centre height.
fn surface_profiles(d: &Done) -> Result<Value> {
    let mut wall = vec![];
    let mut centre = vec![];
    for r in d.rows.iter().filter(|r| r.status == "done") {
        let path = d.dir.join(&r.name).join("field.csv");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let mut cols: std::collections::BTreeMap<i64, Vec<(f64, f64, f64)>> = Default::default();
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            if f.len() < 6 {
                continue;
            }
            let (Ok(ix), Ok(x), Ok(y), Ok(occ)) = (
                f[0].parse::<i64>(),
                f[2].parse::<f64>(),
                f[3].parse::<f64>(),
                f[5].parse::<f64>(),
            ) else {
                continue;
            };
            cols.entry(ix).or_default().push((x, y, occ));
        }
        let heights: Vec<(f64, f64)> = cols
            .values()
            .filter_map(|c| {
                let x = c.first()?.0;
                Some((x, surface_height(c)?))
            })
            .collect();
        let width = heights.iter().map(|h| h.0).fold(0.0, f64::max) + 0.5;
        let mean = |sel: &dyn Fn(f64) -> bool| {
            let v: Vec<f64> = heights.iter().filter(|h| sel(h.0)).map(|h| h.1).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        if let (Some(w), Some(c)) = (
            mean(&|x| x < 2.0 || x > width - 2.0),
            mean(&|x| x >= 0.4 * width && x < 0.6 * width),
        ) {
            wall.push(w);
            centre.push(c);
        }
    }
    let stat = |v: &[f64]| sweep::combine_seeds(&v.iter().map(|&x| (x, None)).collect::<Vec<_>>());
    let diff: Vec<f64> = wall.iter().zip(&centre).map(|(w, c)| w - c).collect();
    Ok(json!({
        "rule": "highest bin with occupancy ≥ half the median occupancy of its column's occupied bins",
        "wall_height_d0": seed_json(stat(&wall)),
        "centre_height_d0": seed_json(stat(&centre)),
        "wall_minus_centre_d0": seed_json(stat(&diff)),
        "per_seed_wall_minus_centre_d0": diff,
    }))
}

/// The surface of one column of (x, y, occupancy) bins.
fn surface_height(column: &[(f64, f64, f64)]) -> Option<f64> {
    let mut occupied: Vec<f64> = column.iter().map(|c| c.2).filter(|&o| o > 0.05).collect();
    if occupied.is_empty() {
        return None;
    }
    occupied.sort_by(f64::total_cmp);
    let median = occupied[occupied.len() / 2];
    column
        .iter()
        .filter(|c| c.2 >= 0.5 * median)
        .map(|c| c.1)
        .fold(None, |m: Option<f64>, y| Some(m.map_or(y, |m| m.max(y))))
}

// ---------------------------------------------------------------------------------------
// Fig. 4 and the fits
// ---------------------------------------------------------------------------------------

/// A fit as figures.json records it, its parameters under `names`.
fn fit_json(fit: &Fit, names: [&str; 2]) -> Value {
    json!({
        names[0]: fit.p[0], format!("{}_error", names[0]): fit.err[0],
        names[1]: fit.p[1], format!("{}_error", names[1]): fit.err[1],
        "covariance": fit.covariance,
        "chi2": fit.chi2, "dof": fit.dof,
        "chi2_per_dof": if fit.dof > 0 { fit.chi2 / fit.dof as f64 } else { f64::NAN },
    })
}

fn fig4(ctx: &Context_) -> Result<Value> {
    let job = if ctx.quick {
        Job::new("gamma", "scenes/fig4.toml")
            .vary("contact.normal_damping_per_s=200:1400:400")
            .set("run.relax_cycles=5")
            .set("run.measure_cycles=5")
    } else {
        Job::new("gamma", "scenes/fig4.toml")
            .vary("contact.normal_damping_per_s=100:1500:100")
            .seeds(3)
    };
    let d = ctx.run("fig4", job)?;
    let mut pts: Vec<(f64, f64, f64)> = d
        .averaged
        .iter()
        .filter_map(|r| {
            let e = r.energy?;
            Some((r.param(GAMMA)?, e.mean, e.error?))
        })
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    let x: Vec<f64> = pts.iter().map(|p| p.0).collect();
    let y: Vec<f64> = pts.iter().map(|p| p.1).collect();
    let s: Vec<f64> = pts.iter().map(|p| p.2).collect();
    let lin = fit_linear(&x, &y, &s);
    let exp = fit_exponential(&x, &y, &s);
    let data = Series {
        label: "⟨E⟩, mean over seeds".into(),
        points: pts
            .iter()
            .map(|p| SeriesPoint {
                x: p.0,
                y: p.1,
                error: Some(p.2),
            })
            .collect(),
        marker: Some(Marker::Square),
        line: false,
    };
    let grid: Vec<f64> = match (x.first(), x.last()) {
        (Some(&a), Some(&b)) => (0..=50).map(|k| a + (b - a) * k as f64 / 50.0).collect(),
        _ => vec![],
    };
    let curve = |label: String, f: &dyn Fn(f64) -> f64| Series {
        label,
        points: grid
            .iter()
            .map(|&g| SeriesPoint {
                x: g,
                y: f(g),
                error: None,
            })
            .collect(),
        marker: None,
        line: true,
    };
    let mut series = vec![data];
    let mut residuals = vec![];
    if let Some(l) = lin {
        series.push(curve(
            format!("linear, χ²/dof = {:.2}", l.chi2 / l.dof.max(1) as f64),
            &|g| l.linear_at(g),
        ));
        residuals.push(Series {
            label: "⟨E⟩ − linear fit".into(),
            points: pts
                .iter()
                .map(|p| SeriesPoint {
                    x: p.0,
                    y: p.1 - l.linear_at(p.0),
                    error: Some(p.2),
                })
                .collect(),
            marker: Some(Marker::Circle),
            line: false,
        });
    }
    if let Some(e) = exp {
        series.push(curve(
            format!("exponential, χ²/dof = {:.2}", e.chi2 / e.dof.max(1) as f64),
            &|g| e.exponential_at(g),
        ));
        residuals.push(Series {
            label: "⟨E⟩ − exponential fit".into(),
            points: pts
                .iter()
                .map(|p| SeriesPoint {
                    x: p.0 + 8.0,
                    y: p.1 - e.exponential_at(p.0),
                    error: Some(p.2),
                })
                .collect(),
            marker: Some(Marker::Triangle),
            line: false,
        });
    }
    let note = if ctx.quick {
        "quick"
    } else {
        "3 seeds × 20 cycles"
    };
    plot::plot_series(
        &SeriesPlot {
            title: format!("Fig. 4: ⟨E⟩ against γ, walls, B = 0, f = 20 Hz ({note})"),
            x_label: "γ / s⁻¹".into(),
            y_label: "⟨E⟩ / (m0·m²/s²)".into(),
            series,
        },
        &ctx.path("fig4"),
    )?;
    if !residuals.is_empty() {
        plot::plot_series(
            &SeriesPlot {
                title: "Fig. 4: residuals of the fits (exponential shifted right by 8 s⁻¹)".into(),
                x_label: "γ / s⁻¹".into(),
                y_label: "residual / (m0·m²/s²)".into(),
                series: residuals,
            },
            &ctx.path("fig4_residuals"),
        )?;
    }
    let mut csv = String::from(
        "gamma_per_s,kinetic_energy_mean,kinetic_energy_err,linear_fit,exponential_fit,residual_linear,residual_exponential\n",
    );
    for p in &pts {
        let l = lin.map(|f| f.linear_at(p.0));
        let e = exp.map(|f| f.exponential_at(p.0));
        let o = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
        csv.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            p.0,
            p.1,
            p.2,
            o(l),
            o(e),
            o(l.map(|l| p.1 - l)),
            o(e.map(|e| p.1 - e))
        ));
    }
    ctx.write_text("fig4.csv", &csv)?;
    // Is there a decrease at all? The slope in units of its error.
    Ok(json!({
        "linear": lin.map(|f| fit_json(&f, ["intercept", "slope_per_gamma"])),
        "exponential": exp.map(|f| fit_json(&f, ["amplitude", "rate_c"])),
        "slope_over_error": lin.map(|f| f.p[1] / f.err[1]),
        "relative_drop_over_range": match (lin, x.first(), x.last()) {
            (Some(f), Some(&a), Some(&b)) => json!((f.linear_at(a) - f.linear_at(b)) / f.linear_at(a)),
            _ => Value::Null,
        },
        "points": d.averaged.iter().map(numbers).collect::<Vec<_>>(),
        "files": ["fig4.png", "fig4.svg", "fig4_residuals.png", "fig4_residuals.svg", "fig4.csv"],
        "sweeps": [d.cost()],
    }))
}

// ---------------------------------------------------------------------------------------
// Claims 2 and 3 at the Fig. 1 parameters near the resonance (50 Hz)
// ---------------------------------------------------------------------------------------

fn claims(ctx: &Context_) -> Result<Value> {
    let q = ctx.quick;
    let base = |name: &'static str| {
        let j = Job::new(name, "scenes/fig1b.toml");
        if q {
            j.set("run.relax_cycles=5").set("run.measure_cycles=10")
        } else {
            j.set("run.measure_cycles=100").seeds(3)
        }
    };
    let jobs = vec![
        (
            base("baseline"),
            "Fig. 1 parameters, 50 Hz (γ = 500 s⁻¹, γ_s = 2000/f s⁻¹, Y = 5e6 s⁻²)",
        ),
        (
            base("gamma_x10")
                .set("contact.normal_damping_per_s=5000")
                .raise(),
            "claim 2: 10× γ",
        ),
        (
            base("gamma_s_0").set("contact.shear_damping_times_frequency=0"),
            "claim 2: γ_s = 0",
        ),
        (
            base("Y_1e6").set("contact.stiffness_per_s2=1.0e6"),
            "claim 2: Y = 1e6 s⁻² (\"10³\" in the paper's units)",
        ),
        (
            base("Y_2.5e7")
                .set("contact.stiffness_per_s2=2.5e7")
                .raise(),
            "claim 2: Y = 2.5e7 s⁻² (5×)",
        ),
        (
            base("random_start")
                .set("initial.placement=random")
                .set("initial.velocities=random"),
            "claim 3: random positions in 7× the dense height, random velocities",
        ),
        (
            base("w_0").set("particles.polydispersity=0"),
            "claim 3: monodisperse (w = 0)",
        ),
        (
            base("B_0").set("plate.modulation=0"),
            "control: no modulation (B = 0)",
        ),
    ];
    let mut table = vec![];
    let mut csv = String::from(
        "variant,description,seeds_done,v1_mm_s,v1_err,v2_mm_s,v2_err,v1_minus_v2_mm_s,v1_minus_v2_err,kinetic_energy_mean,kinetic_energy_err,steps_per_cycle,not_done\n",
    );
    let mut costs = vec![];
    let mut series_points = vec![];
    for (k, (job, what)) in jobs.into_iter().enumerate() {
        let name = job.name;
        let d = ctx.run("claims", job)?;
        let a = &d.averaged[0];
        let c = |m: Option<SeedMean>| match m {
            Some(m) => format!(
                "{},{}",
                m.mean,
                m.error.map(|e| e.to_string()).unwrap_or_default()
            ),
            None => ",".into(),
        };
        csv.push_str(&format!(
            "{name},\"{what}\",{},{},{},{},{},{},\"{}\"\n",
            a.done,
            c(a.v1),
            c(a.v2),
            c(a.v1_minus_v2),
            c(a.energy),
            a.steps_per_cycle,
            a.not_done.join("; ")
        ));
        if let Some(p) = point(k as f64, a.v1_minus_v2) {
            series_points.push(p);
        }
        let mut n = numbers(a);
        n["variant"] = json!(name);
        n["description"] = json!(what);
        n["per_seed_v1_minus_v2_mm_s"] = per_seed(&d, |r| r.v1_minus_v2);
        table.push(n);
        costs.push(d.cost());
    }
    ctx.write_text("claims.csv", &csv)?;
    plot::plot_series(
        &SeriesPlot {
            title: "Claims 2, 3 at 50 Hz: v1 − v2 per variant (order as in claims.csv)".into(),
            x_label:
                "variant: 0 baseline, 1 10γ, 2 γs=0, 3 Y=1e6, 4 Y=2.5e7, 5 random, 6 w=0, 7 B=0"
                    .into(),
            y_label: "v1 − v2 / (mm/s)".into(),
            series: vec![Series {
                label: String::new(),
                points: series_points,
                marker: Some(Marker::Square),
                line: false,
            }],
        },
        &ctx.path("claims"),
    )?;
    Ok(json!({
        "variants": table,
        "files": ["claims.csv", "claims.png", "claims.svg"],
        "sweeps": costs,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_peak_and_its_spread() {
        let pts: Vec<SeriesPoint> = [(20.0, 1.0), (40.0, 5.0), (60.0, 9.0), (80.0, 4.0)]
            .iter()
            .map(|&(x, y)| SeriesPoint {
                x,
                y,
                error: Some(0.01),
            })
            .collect();
        let p = peak(&pts, 500, 1);
        assert_eq!(p["x_at_max"], 60.0);
        assert_eq!(p["share_agreeing"], 1.0);
        // Two equal maxima within error: the draws split between them.
        let mut tied = pts.clone();
        tied[1].y = 9.0;
        tied.iter_mut().for_each(|p| p.error = Some(1.0));
        let p = peak(&tied, 2000, 1);
        let share = p["share_agreeing"].as_f64().unwrap();
        assert!(share > 0.35 && share < 0.65, "{share}");
        assert!((p["redrawn_argmax_mean"].as_f64().unwrap() - 50.0).abs() < 3.0);
    }

    #[test]
    fn the_surface_is_the_highest_well_occupied_bin() {
        let col = [
            (0.5, 0.5, 1.0),
            (0.5, 1.5, 0.9),
            (0.5, 2.5, 0.8),
            (0.5, 3.5, 0.1),
            (0.5, 4.5, 0.0),
        ];
        assert_eq!(surface_height(&col), Some(2.5));
        assert_eq!(surface_height(&[(0.5, 0.5, 0.0)]), None);
    }
}
