//! What the study writes: `accuracy.csv` (every point), `timings.csv`, `stability.csv`, the
//! figures, and `report.md` (also to `--doc`, e.g. ACCURACY.md) with the tables of the
//! fastest setting per accuracy level and the recommendation.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use msgs::scene::IntegratorKind;

use super::accuracy::{Plan, Results, Row};
use super::figures::{self, Line, Panel, StabilityColumn, GEAR, GEAR_LIGHT, VERLET, VERLET_LIGHT};
use super::machine::Machine;
use super::measure::{fastest_reaching, WorkPoint};
use super::scenes::INTEGRATORS;
use super::stability::{Edge, StabilityPlan, CASES};

/// The report's opening, with `{key}` placeholders filled by [`fill`].
const INTRO: &str = include_str!("report_intro.md");

/// `template` with every `{key}` of `values` replaced; a placeholder left unfilled is a bug
/// in the caller, caught by the report's tests.
fn fill(template: &str, values: &[(&str, &str)]) -> String {
    let mut out = template.to_string();
    for (key, value) in values {
        out = out.replace(&format!("{{{key}}}"), value);
    }
    out
}

/// How the study ran, for the report's header.
#[derive(Debug, Clone)]
pub struct Facts {
    pub quick: bool,
    /// Written with `--update-committed` (the tracked ACCURACY.md and figures/accuracy).
    pub committed: bool,
    pub wall_seconds: f64,
    pub accuracy_seconds: f64,
    pub cpu_seconds: f64,
    /// The host, read before the measurement (its load again when the report is written).
    pub machine: Machine,
    pub plan: Plan,
    pub stability_plan: StabilityPlan,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Unit {
    Absolute,
    Relative,
    MmPerS,
}

/// A metric as the tables show it.
#[derive(Debug, Clone, Copy)]
struct Metric {
    key: &'static str,
    reading: &'static str,
    name: &'static str,
    axis: &'static str,
    levels: &'static [f64],
    unit: Unit,
}

const METRICS: [Metric; 13] = [
    Metric {
        key: "pair_e",
        reading: "C",
        name: "pair restitution e, reading C",
        axis: "|e - e(§3)|",
        levels: &[1e-2, 1e-3, 1e-4],
        unit: Unit::Absolute,
    },
    Metric {
        key: "pair_e",
        reading: "A",
        name: "pair restitution e, reading A",
        axis: "|e - e(§3)|",
        levels: &[1e-2, 1e-3, 1e-4],
        unit: Unit::Absolute,
    },
    Metric {
        key: "pair_tc",
        reading: "C",
        name: "pair contact time, reading C",
        axis: "|t_c - t_c(§3)| / t_c",
        levels: &[1e-2, 1e-3, 1e-4],
        unit: Unit::Relative,
    },
    Metric {
        key: "pair_tc",
        reading: "A",
        name: "pair contact time, reading A",
        axis: "|t_c - t_c(§3)| / t_c",
        levels: &[1e-2, 1e-3, 1e-4],
        unit: Unit::Relative,
    },
    Metric {
        key: "plate_e",
        reading: "C",
        name: "plate restitution e, reading C",
        axis: "|e - e(§3)|",
        levels: &[1e-2, 1e-3, 1e-4],
        unit: Unit::Absolute,
    },
    Metric {
        key: "plate_e",
        reading: "A",
        name: "plate restitution e, reading A",
        axis: "|e - e(§3)|",
        levels: &[1e-2, 1e-3, 1e-4],
        unit: Unit::Absolute,
    },
    Metric {
        key: "plate_tc",
        reading: "C",
        name: "plate contact time, reading C",
        axis: "|t_c - t_c(§3)| / t_c",
        levels: &[1e-2, 1e-3, 1e-4],
        unit: Unit::Relative,
    },
    Metric {
        key: "plate_tc",
        reading: "A",
        name: "plate contact time, reading A",
        axis: "|t_c - t_c(§3)| / t_c",
        levels: &[1e-2, 1e-3, 1e-4],
        unit: Unit::Relative,
    },
    Metric {
        key: "trajectory",
        reading: "C",
        name: "Fig. 1 positions (short horizon)",
        axis: "RMS |r - r_ref| / d0",
        levels: &[1e-1, 1e-2, 1e-3, 1e-4],
        unit: Unit::Absolute,
    },
    Metric {
        key: "E_short",
        reading: "C",
        name: "⟨E⟩ over the short horizon (deterministic)",
        axis: "|<E>_H - <E>_H,ref| / <E>_H,ref",
        levels: &[1e-1, 3e-2, 1e-2, 3e-3, 1e-3],
        unit: Unit::Relative,
    },
    Metric {
        key: "energy",
        reading: "C",
        name: "energy balance (B = 0)",
        axis: "|residual| / plate work",
        levels: &[1e-2, 1e-3, 1e-4],
        unit: Unit::Relative,
    },
    Metric {
        key: "E",
        reading: "C",
        name: "⟨E⟩ after relaxation",
        axis: "|<E> - <E>_ref| / <E>_ref",
        levels: &[1e-1, 3e-2, 1e-2],
        unit: Unit::Relative,
    },
    Metric {
        key: "v1_minus_v2",
        reading: "C",
        name: "v1 − v2 after relaxation",
        axis: "|Δ(v1 - v2)|, mm/s",
        levels: &[2.0, 1.0, 0.5],
        unit: Unit::MmPerS,
    },
];

fn level_text(m: &Metric, level: f64) -> String {
    match m.unit {
        Unit::MmPerS => format!("{level} mm/s"),
        Unit::Relative if level >= 1e-2 => format!("{} %", level * 100.0),
        _ => format!("{level:.0e}"),
    }
}

fn rows_of<'a>(
    r: &'a Results,
    m: &Metric,
    integrator: IntegratorKind,
) -> impl Iterator<Item = &'a Row> + 'a {
    let (key, reading) = (m.key, m.reading);
    r.rows
        .iter()
        .filter(move |x| x.metric == key && x.reading == reading && x.integrator == integrator)
}

/// The points a level is judged on. A statistical deviation counts as its upper bound at 2σ
/// (|Δ| + 2σ): a long-run observable reaches a level only if this study can vouch for it.
fn work_points(r: &Results, m: &Metric, integrator: IntegratorKind) -> Vec<WorkPoint> {
    rows_of(r, m, integrator)
        .map(|x| WorkPoint {
            steps_per_cycle: x.steps_per_cycle,
            cost: x.cost,
            error: match x.error_sigma {
                Some(s) => x.error + 2.0 * s,
                None => x.error,
            },
        })
        .collect()
}

pub fn write(
    out: &Path,
    doc: Option<&Path>,
    r: &Results,
    edges: &[Edge],
    facts: &Facts,
) -> Result<()> {
    write_csv(out, r, edges)?;
    draw(out, r, edges, facts)?;
    let report = markdown(r, edges, facts, Path::new(""));
    std::fs::write(out.join("report.md"), report)
        .with_context(|| format!("cannot write {}", out.join("report.md").display()))?;
    if let Some(doc) = doc {
        let link = relative_link(doc, out);
        std::fs::write(doc, markdown(r, edges, facts, &link))
            .with_context(|| format!("cannot write {}", doc.display()))?;
    }
    Ok(())
}

/// The folder `out` as seen from the folder of `doc` (both relative to the working
/// directory, as the command line gives them).
fn relative_link(doc: &Path, out: &Path) -> PathBuf {
    let doc_dir = doc.parent().unwrap_or(Path::new(""));
    match out.strip_prefix(doc_dir) {
        Ok(rest) => rest.to_path_buf(),
        Err(_) => std::fs::canonicalize(out).unwrap_or_else(|_| out.to_path_buf()),
    }
}

fn opt(v: Option<f64>) -> String {
    v.map(|v| format!("{v:e}")).unwrap_or_default()
}

fn write_csv(out: &Path, r: &Results, edges: &[Edge]) -> Result<()> {
    let mut s = String::from(
        "metric,integrator,reading,steps_per_cycle,dt_s,steps_per_contact,seconds_per_cycle,value,value_error,reference,error,error_sigma\n",
    );
    for x in &r.rows {
        writeln!(
            s,
            "{},{},{},{},{:e},{:.3},{:e},{:e},{},{:e},{:e},{}",
            x.metric,
            x.integrator,
            x.reading,
            x.steps_per_cycle,
            x.dt,
            x.steps_per_contact,
            x.cost,
            x.value,
            opt(x.value_error),
            x.reference,
            x.error,
            opt(x.error_sigma)
        )?;
    }
    std::fs::write(out.join("accuracy.csv"), s)?;
    let mut s = String::from(
        "integrator,steps_per_cycle,seconds_per_cycle_median,seconds_per_cycle_min,seconds_per_cycle_model,seconds_per_cycle_with_analysis\n",
    );
    for t in &r.timings {
        writeln!(
            s,
            "{},{},{:e},{:e},{:e},{}",
            t.integrator,
            t.steps_per_cycle,
            t.median,
            t.min,
            t.model,
            opt(t.with_analysis)
        )?;
    }
    std::fs::write(out.join("timings.csv"), s)?;
    let mut s = String::from(
        "case,rates,stiffness_per_s2,normal_damping_per_s,shear_damping_per_s,integrator,bound_s,omega_max,c_max,largest_stable_s,smallest_unstable_s,ratio,bound_stable,half_bound_stable,runs,verdict\n",
    );
    for e in edges {
        writeln!(
            s,
            "{},{},{:e},{:e},{:e},{},{:e},{:e},{:e},{},{},{},{},{},{},{}",
            e.case,
            e.variant.0,
            e.variant.1,
            e.variant.2,
            e.variant.3,
            e.integrator,
            e.bound,
            e.omega_max,
            e.c_max,
            opt(e.stable),
            opt(e.unstable),
            opt(e.ratio()),
            e.bound_stable,
            e.half_bound_stable,
            e.runs,
            e.verdict()
        )?;
    }
    std::fs::write(out.join("stability.csv"), s)?;
    Ok(())
}

fn colour(integrator: IntegratorKind, light: bool) -> plotters::style::RGBColor {
    match (integrator, light) {
        (IntegratorKind::Gear5, false) => GEAR,
        (IntegratorKind::Gear5, true) => GEAR_LIGHT,
        (IntegratorKind::Verlet, false) => VERLET,
        (IntegratorKind::Verlet, true) => VERLET_LIGHT,
    }
}

fn name(integrator: IntegratorKind) -> &'static str {
    match integrator {
        IntegratorKind::Gear5 => "Gear",
        IntegratorKind::Verlet => "Verlet",
    }
}

fn lines(r: &Results, key: &str, readings: &[&str], with_errors: bool) -> Vec<Line> {
    let mut out = Vec::new();
    for (k, reading) in readings.iter().enumerate() {
        for integrator in INTEGRATORS {
            let mut points: Vec<(f64, f64, Option<f64>)> = r
                .rows
                .iter()
                .filter(|x| x.metric == key && x.reading == *reading && x.integrator == integrator)
                .map(|x| {
                    (
                        x.cost,
                        x.error,
                        if with_errors { x.error_sigma } else { None },
                    )
                })
                .collect();
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            out.push(Line {
                label: if readings.len() > 1 {
                    format!("{} ({reading})", name(integrator))
                } else {
                    name(integrator).to_string()
                },
                colour: colour(integrator, k > 0),
                filled: k == 0,
                points,
            });
        }
    }
    out
}

fn draw(out: &Path, r: &Results, edges: &[Edge], facts: &Facts) -> Result<()> {
    let p = &facts.plan;
    let panel = |title: String, y_label: &str, key: &str, readings: &[&str], errors: bool| Panel {
        title,
        y_label: y_label.into(),
        lines: lines(r, key, readings, errors),
        marks: vec![],
    };
    let mut panels = vec![
        panel(
            "pair restitution vs §3".into(),
            "|e - e(§3)|",
            "pair_e",
            &["C", "A"],
            false,
        ),
        panel(
            "pair contact time vs §3".into(),
            "|Δt_c| / t_c",
            "pair_tc",
            &["C", "A"],
            false,
        ),
        panel(
            "plate restitution vs §3".into(),
            "|e - e(§3)|",
            "plate_e",
            &["C", "A"],
            false,
        ),
        panel(
            "plate contact time vs §3".into(),
            "|Δt_c| / t_c",
            "plate_tc",
            &["C", "A"],
            false,
        ),
        panel(
            format!("Fig. 1 positions after {} cycles", p.trajectory_cycles),
            "RMS |r - r_ref| / d0",
            "trajectory",
            &["C"],
            false,
        ),
        panel(
            format!("<E> over those {} cycles", p.trajectory_cycles),
            "|Δ<E>_H| / <E>_H",
            "E_short",
            &["C"],
            false,
        ),
        panel(
            format!("energy balance over {} cycles, B = 0", p.energy_cycles),
            "|residual| / plate work",
            "energy",
            &["C"],
            false,
        ),
        panel(
            format!(
                "<E> after relaxation ({}+{} cycles x {} seeds)",
                p.relax_cycles,
                p.measure_cycles,
                p.seeds.len()
            ),
            "|<E> - <E>_ref| / <E>_ref",
            "E",
            &["C"],
            true,
        ),
        panel(
            "v1 - v2 after relaxation".into(),
            "|Δ(v1 - v2)|, mm/s",
            "v1_minus_v2",
            &["C"],
            true,
        ),
    ];
    panels[4]
        .marks
        .push((r.trajectory_floor.max(1e-300), "reference floor".into()));
    panels[5]
        .marks
        .push((r.short_energy_floor.max(1e-300), "reference floor".into()));
    figures::work_precision(
        &out.join("work_precision"),
        "Work-precision, Fig. 1 scene (N = 200, 50 Hz, reading C): error against wall time per cycle",
        &panels,
        3,
        "wall seconds per simulated cycle",
    )?;
    if !edges.is_empty() {
        let mut columns = Vec::new();
        for case in CASES {
            for v in &facts.stability_plan.variants {
                let pick = |i: IntegratorKind| {
                    edges
                        .iter()
                        .find(|e| e.case == case && e.variant.0 == v.0 && e.integrator == i)
                        .and_then(|e| e.ratio())
                };
                columns.push(StabilityColumn {
                    label: format!("{case} {}", v.0),
                    gear: pick(IntegratorKind::Gear5),
                    verlet: pick(IntegratorKind::Verlet),
                });
            }
        }
        figures::stability_map(
            &out.join("stability"),
            "Stability map: measured largest stable step over the engine's a-priori bound",
            &columns,
        )?;
    }
    Ok(())
}

fn fmt_cost(p: &WorkPoint) -> String {
    format!("{} ({:.3} s)", p.steps_per_cycle, p.cost)
}

/// The recommendation sentence for one metric and level, if both integrators reach it.
fn compare(r: &Results, m: &Metric, level: f64) -> Option<(WorkPoint, WorkPoint)> {
    let g = fastest_reaching(&work_points(r, m, IntegratorKind::Gear5), level)?;
    let v = fastest_reaching(&work_points(r, m, IntegratorKind::Verlet), level)?;
    Some((g, v))
}

fn pct(v: f64) -> String {
    format!("{:.2} %", v * 100.0)
}

pub fn markdown(r: &Results, edges: &[Edge], facts: &Facts, figs: &Path) -> String {
    let fig = |name: &str| figs.join(name).display().to_string();
    let p = &facts.plan;
    let mut s = String::new();
    let w = &mut s;
    let wall = format!("{:.0}", facts.wall_seconds);
    let accuracy = format!("{:.0}", facts.accuracy_seconds);
    let cpu = format!("{:.0}", facts.cpu_seconds);
    let machine = facts.machine.describe();
    let _ = writeln!(
        w,
        "{}",
        fill(
            INTRO,
            &[
                (
                    "quick_flag",
                    if facts.quick {
                        " --quick"
                    } else if facts.committed {
                        " --update-committed"
                    } else {
                        ""
                    },
                ),
                (
                    "quick_note",
                    if facts.quick {
                        " — **quick mode: a reduced ladder and short runs, numbers indicative only**"
                    } else {
                        ""
                    },
                ),
                ("wall", &wall),
                ("accuracy", &accuracy),
                ("cpu", &cpu),
                ("machine", &machine),
                (
                    "sharing",
                    if facts.machine.shared() {
                        ". Other work shared the cores, so single timings scatter by tens of %; \
                         the ratios between the integrators are steadier"
                    } else {
                        ". Single timings scatter more than the ratios between the integrators"
                    },
                ),
            ],
        )
        .trim_end()
    );
    let _ = writeln!(w);
    let _ = writeln!(w, "## What was measured\n");
    let _ = writeln!(
        w,
        "The engine offers two integrators, Gear 5th-order predictor-corrector (the paper's) and \
         velocity Verlet (dashpot at the predicted velocity), both in f64 only: there is no f32 path, \
         so the study has no precision axis. Every point is one step size dt of the Fig. 1 scene \
         (`scenes/fig1b.toml`: N = 200, L = 20 d0, w = 0.5, A0 = 0.5 d0, B = 0.5, f = 50 Hz, reading C), \
         named by its steps per cycle. The ladder of each integrator runs from the engine's a-priori \
         bound (`StepBound`, docs/model.md §4) to 16× finer, merged with the paper's 2000-6000 steps per \
         cycle:\n"
    );
    let _ = writeln!(w, "| integrator | bound: fewest steps per cycle | ladder |");
    let _ = writeln!(w, "|---|---|---|");
    for (i, min, steps) in &r.ladders {
        let _ = writeln!(
            w,
            "| {} | {min} | {} |",
            name(*i),
            steps
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let _ = writeln!(
        w,
        "\nAt each point:\n\n\
         1. **Two-body collisions** (no gravity, still plate): a head-on pair at ±0.1 m/s and a disk \
            falling at 0.1 m/s onto the plate, in readings C (Y = 5e6 s⁻², γ = 500 s⁻¹) and A (Y = 5e7, \
            γ = 5000). e = −v_n(after)/v_n(before); t_c from the times the gap changes sign, interpolated \
            between steps. Both against the exact values of docs/model.md §3 (the linear spring-dashpot is \
            solved exactly: e = exp(−γ t_c), t_c = π/√(2Y − γ²) for a pair). The dashpot switches on \
            with a finite force at first touch, so the error depends on where within a step the \
            contact begins: each collision is run with first touch at {phases} points spread over a step, \
            and the error is the RMS over them (what a bed of many collisions sees). Reading A is run at the same \
            steps per contact as the reading C point (dt × 0.359) and its cost is the reading C cost \
            scaled by the step ratio.\n\
         2. **Short trajectory**: the Fig. 1 bed after {warm} cycles of Verlet at 2000 steps per cycle is the \
            common start; each point runs {traj} cycle(s) from it. Error: RMS over the 200 disks of the \
            distance to a reference run (Gear at {rs} steps per cycle, 4× the finest point), in d0. The \
            reference differs from a run at half its step by {floor:.1e} d0 (the line marked \"reference \
            floor\"). The time mean of the kinetic energy over the same horizon, against the reference's, \
            is the deterministic part of ⟨E⟩'s error (⟨E⟩_H; floor {efloor:.1e}). (At 2 cycles chaos had already separated the runs by 0.1-0.9 d0 at every step, the \
            reference from its half-step run included, so the horizon is one cycle.) This run is also the \
            **timing**: {rep} repeats of its stepping loop (engine only, no analysis) per point, median and \
            minimum in `timings.csv`. The cost axis of every panel is the integrator's cost per step (the \
            median over its ladder of minimum/steps) times the steps per cycle: on {machine}, \
            single timings scatter by tens of % when other work runs, while the cost per \
            step of this bed hardly depends on dt. The table below gives both.\n\
         3. **Energy balance**: the same start with B = 0 (a flat plate: the slope work that the \
            ledger books for B ≠ 0, docs/model.md §5, plays no part), {ec} cycles, the energy ledger's residual \
            Δ(kinetic + gravity + elastic) − (plate work − normal and shear dissipation + asymmetry work) \
            relative to the plate work. The ledger integrates the powers with the trapezoidal rule, whose \
            own O(dt²) error is part of the residual.\n\
         4. **Observables**: v1, v2, v1 − v2 (Eulerian, docs/model.md §5) and ⟨E⟩ from `CycleAnalysis`, \
            {relax} relaxation + {meas} measured cycles, seeds {seeds:?} from the scene's own initial \
            condition, pooled over the seeds. Error bars from 2-cycle blocks (the bed's flights alternate \
            from cycle to cycle, so single cycles are anticorrelated), combined over the seeds. The \
            reference is the inverse-variance weighted mean of every point at {refsteps} steps per cycle \
            or more ({refpoints}); error bars on the deviations combine the point's and the reference's \
            (the reference points are judged against a mean they are part of, which shrinks their \
            deviations a little).\n",
        warm = p.warmup_cycles,
        phases = p.phases,
        traj = p.trajectory_cycles,
        rs = r.reference_steps,
        floor = r.trajectory_floor,
        efloor = r.short_energy_floor,
        machine = facts.machine.describe(),
        rep = p.repeats,
        ec = p.energy_cycles,
        relax = p.relax_cycles,
        meas = p.measure_cycles,
        seeds = p.seeds,
        refsteps = super::accuracy::REFERENCE_STEPS,
        refpoints = r
            .observables_reference
            .iter()
            .map(|(i, s)| format!("{} {s}", name(*i)))
            .collect::<Vec<_>>()
            .join(", "),
    );
    let _ = writeln!(w, "## Work-precision\n");
    let _ = writeln!(
        w,
        "![work-precision]({})\n\nFilled circles: reading C; open circles (lighter colours): reading A. Points at \
         zero error are drawn at the bottom of their panel. The CSV of every point is `{}`.\n",
        fig("work_precision.png"),
        fig("accuracy.csv")
    );
    findings(w, r);
    let _ = writeln!(w, "### Fastest setting that reaches each accuracy level\n");
    let _ = writeln!(
        w,
        "Steps per cycle (wall seconds per simulated cycle). A setting counts only if every finer point \
         of the same integrator also reaches the level, so a lucky zero crossing does not. For the \
         long-run observables (⟨E⟩ after relaxation, v1 − v2) the deviation is a statistical estimate, \
         given with its ±1σ: a point counts only when |Δ| + 2σ ≤ level, i.e. when this study can vouch \
         for it; levels below about 2σ are not resolved by this budget (\"not reached\" there means \
         \"not shown\", not \"missed\").\n"
    );
    let _ = writeln!(
        w,
        "| quantity | error measure | level | Gear | Verlet | Gear cost / Verlet cost |"
    );
    let _ = writeln!(w, "|---|---|---|---|---|---|");
    for m in &METRICS {
        for &level in m.levels {
            let g = fastest_reaching(&work_points(r, m, IntegratorKind::Gear5), level);
            let v = fastest_reaching(&work_points(r, m, IntegratorKind::Verlet), level);
            let cell = |p: &Option<WorkPoint>, i: IntegratorKind| match p {
                Some(p) => {
                    let row = rows_of(r, m, i).find(|x| x.steps_per_cycle == p.steps_per_cycle);
                    let sigma = row
                        .and_then(|x| x.error_sigma.map(|s| (x.error, s)))
                        .map(|(d, s)| match m.unit {
                            Unit::Relative => format!(", dev. {} ± {}", pct(d), pct(s)),
                            _ => format!(", dev. {:.2} ± {:.2}", d, s),
                        })
                        .unwrap_or_default();
                    format!("{}{sigma}", fmt_cost(p))
                }
                None => "not reached".into(),
            };
            let ratio = match (&g, &v) {
                (Some(g), Some(v)) => format!("{:.1}", g.cost / v.cost),
                _ => String::new(),
            };
            let _ = writeln!(
                w,
                "| {} | {} | {} | {} | {} | {ratio} |",
                m.name,
                m.axis.replace('|', "\\|"),
                level_text(m, level),
                cell(&g, IntegratorKind::Gear5),
                cell(&v, IntegratorKind::Verlet)
            );
        }
    }
    let _ = writeln!(w, "\n## Recommendation\n");
    recommendation(w, r);
    let _ = writeln!(w, "\n## Errors and costs by step\n");
    let _ = writeln!(
        w,
        "| integrator | steps/cycle | steps/contact (C) | s/cycle, engine: model (median measured) | s/cycle with analysis (measured) | pair Δe (C) | pair Δe (A) | pair Δt_c/t_c (C) | trajectory / d0 | energy residual | ⟨E⟩ dev. | v1 − v2 dev. (mm/s) |"
    );
    let _ = writeln!(w, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (i, _, steps) in &r.ladders {
        for &st in steps {
            let get = |key: &str, reading: &str| {
                r.rows
                    .iter()
                    .find(|x| {
                        x.metric == key
                            && x.reading == reading
                            && x.integrator == *i
                            && x.ladder_steps == st
                    })
                    .cloned()
            };
            let e = |key: &str, reading: &str| {
                get(key, reading)
                    .map(|x| format!("{:.1e}", x.error))
                    .unwrap_or_default()
            };
            let obs = |key: &str, relative: bool| {
                get(key, "C")
                    .map(|x| {
                        let s = x.error_sigma.unwrap_or(f64::NAN);
                        if relative {
                            format!("{} ± {}", pct(x.error), pct(s))
                        } else {
                            format!("{:.2} ± {:.2}", x.error, s)
                        }
                    })
                    .unwrap_or_default()
            };
            let t = r
                .timings
                .iter()
                .find(|t| t.integrator == *i && t.steps_per_cycle == st);
            let spc = get("trajectory", "C")
                .map(|x| format!("{:.1}", x.steps_per_contact))
                .unwrap_or_default();
            let _ = writeln!(
                w,
                "| {} | {st} | {spc} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                name(*i),
                t.map(|t| format!("{:.4} ({:.4})", t.model, t.median))
                    .unwrap_or_default(),
                t.and_then(|t| t.with_analysis)
                    .map(|v| format!("{v:.4}"))
                    .unwrap_or_default(),
                e("pair_e", "C"),
                e("pair_e", "A"),
                e("pair_tc", "C"),
                e("trajectory", "C"),
                e("energy", "C"),
                obs("E", true),
                obs("v1_minus_v2", false),
            );
        }
    }
    let _ = writeln!(w, "\n### The observables themselves\n");
    let _ = writeln!(
        w,
        "| integrator | steps/cycle | v1 (mm/s) | v2 (mm/s) | v1 − v2 (mm/s) | ⟨E⟩ (m0·m²/s²) |"
    );
    let _ = writeln!(w, "|---|---|---|---|---|---|");
    for (i, _, steps) in &r.ladders {
        for &st in steps {
            let val = |key: &str, digits: usize| {
                r.rows
                    .iter()
                    .find(|x| x.metric == key && x.integrator == *i && x.steps_per_cycle == st)
                    .map(|x| {
                        format!(
                            "{:.d$} ± {:.d$}",
                            x.value,
                            x.value_error.unwrap_or(f64::NAN),
                            d = digits
                        )
                    })
                    .unwrap_or_default()
            };
            let _ = writeln!(
                w,
                "| {} | {st} | {} | {} | {} | {} |",
                name(*i),
                val("v1", 2),
                val("v2", 2),
                val("v1_minus_v2", 2),
                val("E", 4)
            );
        }
    }
    paper_resolution(w, r);
    stability_section(w, edges, facts, &fig);
    limits(w, facts);
    s
}

fn metric(key: &str, reading: &str) -> &'static Metric {
    METRICS
        .iter()
        .find(|m| m.key == key && m.reading == reading)
        .expect("a known metric")
}

/// "Verlet at N (t s) is X× cheaper than Gear at M (t s)", or who misses the level.
fn sentence(r: &Results, m: &Metric, level: f64) -> String {
    match compare(r, m, level) {
        Some((g, v)) if (g.cost / v.cost - 1.0).abs() < 0.1 => format!(
            "Verlet at {} steps per cycle and Gear at {} cost the same ({:.4} and {:.4} s per cycle)",
            v.steps_per_cycle, g.steps_per_cycle, v.cost, g.cost
        ),
        Some((g, v)) if v.cost <= g.cost => format!(
            "Verlet at {} steps per cycle ({:.4} s per cycle) is {:.1}× cheaper than Gear at {} ({:.4} s)",
            v.steps_per_cycle,
            v.cost,
            g.cost / v.cost,
            g.steps_per_cycle,
            g.cost
        ),
        Some((g, v)) => format!(
            "Gear at {} steps per cycle ({:.4} s per cycle) is {:.1}× cheaper than Verlet at {} ({:.4} s)",
            g.steps_per_cycle,
            g.cost,
            v.cost / g.cost,
            v.steps_per_cycle,
            v.cost
        ),
        None => {
            let gv = [IntegratorKind::Gear5, IntegratorKind::Verlet].map(|i| {
                fastest_reaching(&work_points(r, m, i), level)
                    .map(|p| format!("{} reaches it at {} steps per cycle", name(i), p.steps_per_cycle))
                    .unwrap_or_else(|| format!("{} does not reach it on this ladder", name(i)))
            });
            format!("{}; {}", gv[0], gv[1])
        }
    }
}

fn recommendation(w: &mut String, r: &Results) {
    let short = metric("E_short", "C");
    let caveat = compare(r, short, 1e-2)
        .and_then(|(g, v)| {
            let e = |i, p: WorkPoint| {
                at(r, "pair_e", i, p.steps_per_cycle).map(|x| format!("{:.1e}", x.error))
            };
            Some(format!(
                " At those steps the pair restitution is off by {} (Verlet) and {} (Gear): \
                 ⟨E⟩ is insensitive to it, a study of the collision law itself is not (see below).",
                e(IntegratorKind::Verlet, v)?,
                e(IntegratorKind::Gear5, g)?
            ))
        })
        .unwrap_or_default();
    let _ = writeln!(
        w,
        "- **For ⟨E⟩ within 1 %: {}.** This is the deterministic part of ⟨E⟩'s error (the bias a step \
         size puts into the mean kinetic energy, measured over the short horizon from a common start, \
         before chaos separates the runs). Within 3e-3: {}.{caveat}",
        sentence(r, short, 1e-2),
        sentence(r, short, 3e-3)
    );
    let long = metric("E", "C");
    let sigma = r
        .rows
        .iter()
        .filter(|x| x.metric == "E")
        .filter_map(|x| x.error_sigma)
        .fold(f64::INFINITY, f64::min);
    let significant: Vec<String> = r
        .rows
        .iter()
        .filter(|x| x.metric == "E" && x.error_sigma.is_some_and(|s| x.error > 2.0 * s))
        .map(|x| format!("{} at {}", name(x.integrator), x.steps_per_cycle))
        .collect();
    let _ = writeln!(
        w,
        "- ⟨E⟩ after the relaxation (long runs) is known to ±{} at best in this budget (one σ of the \
         deviation from the reference; the bed's flights change from cycle to cycle, so per-cycle ⟨E⟩ \
         scatters by tens of %). Points that deviate by more than 2σ: {} (of {} points, about one in 20 would by chance). \
         Within 10 % (|Δ| + 2σ ≤ 10 %): {}.",
        pct(sigma),
        if significant.is_empty() {
            "none".to_string()
        } else {
            significant.join(", ")
        },
        r.rows.iter().filter(|x| x.metric == "E").count(),
        sentence(r, long, 0.1)
    );
    for (key, reading, level) in [
        ("pair_e", "C", 1e-3),
        ("pair_e", "A", 1e-3),
        ("trajectory", "C", 1e-2),
        ("energy", "C", 1e-3),
    ] {
        let m = metric(key, reading);
        let _ = writeln!(
            w,
            "- {} within {}: {}.",
            m.name,
            level_text(m, level),
            sentence(r, m, level)
        );
    }
}

/// The row of `key` (reading C) at `steps` of `integrator`.
fn at<'a>(r: &'a Results, key: &str, i: IntegratorKind, steps: u64) -> Option<&'a Row> {
    r.rows.iter().find(|x| {
        x.metric == key && x.reading == "C" && x.integrator == i && x.ladder_steps == steps
    })
}

fn findings(w: &mut String, r: &Results) {
    use IntegratorKind::{Gear5, Verlet};
    let e = |key: &str, i| {
        at(r, key, i, 2000)
            .map(|x| format!("{:.1e}", x.error))
            .unwrap_or_else(|| "?".into())
    };
    let per_step = |i| {
        let t: Vec<f64> = r
            .timings
            .iter()
            .filter(|t| t.integrator == i)
            .map(|t| t.model / t.steps_per_cycle as f64)
            .collect();
        t.first().copied().unwrap_or(f64::NAN)
    };
    let gamma_dt = super::scenes::READING_C.1 / (50.0 * 2000.0);
    // Gear's energy residual from the paper's resolution on: its smallest and largest ("?"
    // without such points).
    let gear_floor: Vec<f64> = r
        .rows
        .iter()
        .filter(|x| {
            x.metric == "energy"
                && x.reading == "C"
                && x.integrator == Gear5
                && x.ladder_steps >= 2000
                && x.error.is_finite()
        })
        .map(|x| x.error)
        .collect();
    let (floor_lo, floor_hi) = if gear_floor.is_empty() {
        ("?".to_string(), "?".to_string())
    } else {
        let lo = gear_floor.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = gear_floor.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (format!("{lo:.0e}"), format!("{hi:.0e}"))
    };
    let step_ratio = per_step(Gear5) / per_step(Verlet);
    let share = if step_ratio.is_finite() && step_ratio > 0.0 {
        format!("{:.0} %", 100.0 / step_ratio)
    } else {
        "? %".to_string()
    };
    let _ = writeln!(
        w,
        "Reading the panels (numbers at the paper's 2000 steps per cycle, 100.6 steps per pair contact):\n\n\
         - **Restitution** errs by {} (Gear) and {} (Verlet), about {:.1} γ·dt: first order in dt for \
           both integrators. The dashpot switches on at first touch and off at the last with a finite \
           force (docs/model.md §4), a kink in the force that no integrator's order survives; the error \
           depends on where within a step first and last touch fall. Where t_c/dt is close to a whole \
           number (52.0 steps per contact at Gear's 1033 steps per cycle, 39.0 at Verlet's 776) both fall \
           at the same point of a step and their errors partly cancel in reading C (e = 0.60), hence the \
           dips of the reading C curves; not in reading A, whose exit speed is small (e = 0.16). Gear's order shows only where there is \
           no kink: the contact time errs by {} (Gear) and {} (Verlet).\n\
         - **Positions** after one cycle differ from the reference by {} (Gear) and {} (Verlet) d0, both \
           first order in dt, for the same reason: every contact's onset is a kink.\n\
         - **Energy balance**: the ledger's residual is {} of the plate work with Gear and {} with \
           Verlet: where the force is smooth (inside contacts), Gear's order pays. Verlet's residual \
           falls as dt²; Gear's stays between {} and {} from there on, not falling with dt \
           (not investigated: the ledger's trapezoidal quadrature of powers that jump at every touch, \
           and each run's different chaotic path, are the candidates).\n\
         - **Cost**: a Gear step costs {:.2}× a Verlet step here (its corrector updates position, \
           velocity and four scaled derivatives per coordinate and predicts the next step), so where \
           both are first order (e, positions) Verlet reaches the same accuracy for {} of the \
           cost; at its stability bound Verlet also takes {:.1}× longer steps.\n",
        e("pair_e", Gear5),
        e("pair_e", Verlet),
        at(r, "pair_e", Verlet, 2000).map(|x| x.error / gamma_dt).unwrap_or(f64::NAN),
        e("pair_tc", Gear5),
        e("pair_tc", Verlet),
        e("trajectory", Gear5),
        e("trajectory", Verlet),
        e("energy", Gear5),
        e("energy", Verlet),
        floor_lo,
        floor_hi,
        step_ratio,
        share,
        {
            let min = |i| {
                r.ladders
                    .iter()
                    .find(|l| l.0 == i)
                    .map(|l| l.1 as f64)
                    .unwrap_or(f64::NAN)
            };
            min(Gear5) / min(Verlet)
        }
    );
}

fn paper_resolution(w: &mut String, r: &Results) {
    let _ = writeln!(
        w,
        "\n### Does the physics converge at the paper's resolution?\n"
    );
    for i in INTEGRATORS {
        let at = |key: &str| {
            r.rows
                .iter()
                .find(|x| x.metric == key && x.integrator == i && x.steps_per_cycle == 2000)
        };
        if let (Some(e), Some(c)) = (at("E"), at("v1_minus_v2")) {
            let resolved = |x: &Row| match x.error_sigma {
                Some(s) if x.error > 2.0 * s => "resolved (> 2σ)",
                Some(_) => "within 2σ of the reference",
                None => "no error bar",
            };
            let _ = writeln!(
                w,
                "- {} at the paper's 2000 steps per cycle: ⟨E⟩ deviates by {} ± {} ({}), v1 − v2 by \
                 {:.2} ± {:.2} mm/s ({}).",
                name(i),
                pct(e.error),
                pct(e.error_sigma.unwrap_or(f64::NAN)),
                resolved(e),
                c.error,
                c.error_sigma.unwrap_or(f64::NAN),
                resolved(c)
            );
        }
    }
}

fn stability_section(w: &mut String, edges: &[Edge], facts: &Facts, fig: &dyn Fn(&str) -> String) {
    let _ = writeln!(w, "\n## Stability map\n");
    if edges.is_empty() {
        let _ = writeln!(w, "Not run (`--no-stability`).");
        return;
    }
    let sp = &facts.stability_plan;
    let _ = writeln!(
        w,
        "![stability map]({})\n\nFor each hard case of docs/model.md §7 and each set of rates, the largest \
         step at which the case stays stable, found by bracketing from the engine's a-priori bound \
         (`StepBound`, which `Simulation` uses to refuse a scene) by factors of 2 and bisecting in log dt \
         to {:.0} % (`run.skip_stability_check = true`), over the bound. Cases:\n\n\
         - **resting**: one disk pressed into a still plate by g = Y·0.05 d0, kicked by 1e-7 m (hard case 4: \
           one sustained contact, the test equation of §4);\n\
         - **pair**: the head-on collision of hard case 1 (±0.1 m/s, no gravity);\n\
         - **patch**: 7 disks in a hexagon squeezed by 1 % between walls, plate and lid, seeded velocities \
           (hard case 5; the centre touches six);\n\
         - **pile**: 200 equal disks in ten rows on a still plate, gravity (hard case 3, from its start);\n\
         - **drive**: the Fig. 1 bed at 100 Hz, A0 = 0.7 d0, B = 0.5, Γ = 27.6 (hard case 6).\n\n\
         Rate sets (Y s⁻², γ s⁻¹, γ_s s⁻¹): C = (5e6, 500, 40) is reading C at 50 Hz; Yx10 = (5e7, 500, 40); \
         gx10 = (5e6, 5000, 40); gs2e4 = (5e6, 500, 2e4); A = (5e7, 5000, 4e4) is reading A at 50 Hz.\n\n\
         **Stable** means: undriven cases (resting, pair, patch, pile) never stop on a non-finite value, and \
         at every step their mechanical energy E = kinetic + gravity + elastic stays below E(0) + S/2, \
         with S = K(0) + E_elastic(0) + Σ m_i g·0.01 d0 (a dissipative system's energy can only fall; an \
         unstable mode grows it by orders of magnitude until the contact opens and the one-sided spring \
         saturates it into a bouncing limit cycle, which a looser S would let pass), over {:.0} pair oscillation periods 2π/√(2Y); the \
         strong drive stays finite, every speed below 10× the plate's top speed A0(1 + B)2πf and every \
         centre above the plate line, over {} drive cycles; every horizon at least {} steps. The check **must** hold at the bound and at \
         half of it (else: \"ACCEPTS A BLOW-UP\"); a ratio above 2 means the check refuses steps that \
         would be stable by more than 2×.\n",
        fig("stability.png"),
        (sp.ratio - 1.0) * 100.0,
        sp.periods,
        sp.drive_cycles,
        sp.min_steps
    );
    let _ = writeln!(
        w,
        "| case | rates | integrator | bound (s) | ω_max·bound, c_max·bound | largest stable (s) | ratio | verdict |"
    );
    let _ = writeln!(w, "|---|---|---|---|---|---|---|---|");
    for e in edges {
        let _ = writeln!(
            w,
            "| {} | {} | {} | {:.3e} | {:.3}, {:.3} | {} | {} | {} |",
            e.case,
            e.variant.0,
            name(e.integrator),
            e.bound,
            e.omega_max * e.bound,
            e.c_max * e.bound,
            e.stable.map(|s| format!("{s:.3e}")).unwrap_or_default(),
            e.ratio().map(|r| format!("{r:.2}")).unwrap_or_default(),
            e.verdict()
        );
    }
    let unsafe_cases: Vec<String> = edges
        .iter()
        .filter(|e| e.verdict() == "ACCEPTS A BLOW-UP")
        .map(|e| format!("{} {} {}", e.case, e.variant.0, name(e.integrator)))
        .collect();
    let loose: Vec<String> = edges
        .iter()
        .filter(|e| e.ratio().is_some_and(|r| r > 2.0))
        .map(|e| {
            format!(
                "{} {} {} ({:.1}×)",
                e.case,
                e.variant.0,
                name(e.integrator),
                e.ratio().unwrap_or(0.0)
            )
        })
        .collect();
    let _ = writeln!(
        w,
        "\n- Accepted steps that blow up: {}.",
        if unsafe_cases.is_empty() {
            "none".to_string()
        } else {
            unsafe_cases.join(", ")
        }
    );
    let _ = writeln!(
        w,
        "- More than 2× conservative: {}.",
        if loose.is_empty() {
            "none".to_string()
        } else {
            loose.join(", ")
        }
    );
    let _ = writeln!(
        w,
        "\nWhy the bound is loose where it is (the engine is unchanged; these are reasons, not fixes):\n\n\
         - **The safe products are sized for the worst case c = ω** of the test equation (Gear 0.15 for \
           its edge 0.158 at c = ω; Verlet 0.8 for 0.83) and applied to max(ω_max, c_max). Where one rate \
           dominates the edge is much further out: iterating this Gear on x'' = −ω²x − cx' gives \
           ωh = 0.59 undamped and 0.48 at reading C's c = 0.22ω (the resting disk: 3.2×), and Verlet's \
           undamped edge is 2. Only where γ ≫ √Y does the resting disk sit at the bound (gx10: c = 2.2ω, \
           1.07× and 1.19×). A bound that used both rates, e.g. the edge of the test equation at the \
           scene's c/ω, would be tight here.\n\
         - **γ_s is counted where nothing slides**: c_max takes max(γ, γ_s), but shear acts only on \
           tangential relative motion. A resting disk or a head-on pair has none, so in the gs2e4 and A \
           rate sets (γ_s = 2e4 and 4e4 s⁻¹) their ratios are {shear}. In a bed, contacts do slide, and \
           the patch, pile and drive rows are the relevant ones.\n\
         - **z = 6 contacts summed into one mode**: for N ≥ 7 the bound takes ω_max = √(12Y) and \
           c_max = 12·max(γ, γ_s). The squeezed patch's and the pile's fastest modes are slower (for the \
           patch's damping, 4.35-5 γ_s rather than 12 γ_s: hard case 5), which leaves {damped} where damping \
           sets the bound and {stiff} where stiffness does (Yx10: ω dominates, and Gear's undamped edge is 0.59).\n\
         - **Short contacts cannot blow up**: a collision lasts t_c/dt steps, and near the edge an unstable \
           mode grows by a small factor per step, so single collisions (pair) and a bed mostly in flight \
           (drive) tolerate {brief} the bound. That is a property of brief contacts, not a margin for beds \
           with lasting ones.\n\n\
         So the check is safe everywhere measured, and more than 2× conservative in most cases; the \
         largest practical loss is in dense beds at reading C, where Gear could run {pile_g} and \
         Verlet {pile_v} coarser (pile C) than the check admits.\n",
        shear = span(edges, &["resting", "pair"], &["gs2e4", "A"], None),
        damped = span(edges, &["patch", "pile"], &["gx10", "gs2e4", "A"], None),
        stiff = span(edges, &["patch", "pile"], &["C", "Yx10"], None),
        brief = span(edges, &["pair", "drive"], &["C", "Yx10", "gx10"], None),
        pile_g = span(edges, &["pile"], &["C"], Some(IntegratorKind::Gear5)),
        pile_v = span(edges, &["pile"], &["C"], Some(IntegratorKind::Verlet)),
    );
}

/// "a-b×" (or "a×") over the ratios of the named cases and rate sets.
fn span(edges: &[Edge], cases: &[&str], variants: &[&str], only: Option<IntegratorKind>) -> String {
    let r: Vec<f64> = edges
        .iter()
        .filter(|e| cases.contains(&e.case) && variants.contains(&e.variant.0))
        .filter(|e| only.is_none_or(|i| e.integrator == i))
        .filter_map(|e| e.ratio())
        .collect();
    if r.is_empty() {
        return "(not measured)".into();
    }
    let (lo, hi) = r
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
    if hi / lo < 1.05 {
        format!("{lo:.1}×")
    } else {
        format!("{lo:.1}-{hi:.1}×")
    }
}

fn limits(w: &mut String, facts: &Facts) {
    let _ = writeln!(w, "\n## Limits of this study\n");
    let _ = writeln!(
        w,
        "- f64 only, two integrators: the engine has no f32 path and no third integrator; an f32 \
           variant would need a generic particle store in the engine (not done here).\n\
         - The restitution's first-order error comes from the contact law's kink, not from the \
           integrators; an engine that located first and last touch within a step (a sub-step event) \
           would make e converge at the integrator's order. Not in the engine; not attempted.\n\
         - The cost axis is the engine alone at N = 200 on the machine named at the top; `control-cli run` \
           adds the analysis per step (the \"with analysis\" column), which narrows the ratio between the \
           integrators. Reading A costs are scaled, not measured.\n\
         - The observables' deviations are limited by statistics ({} + {} cycles, {} seed(s)): levels \
           below about twice the error bar are not resolved.\n\
         - Stability is probed on a finite horizon and assumed monotone in dt between the bracket's \
           points; the bisection reports one edge.",
        facts.plan.relax_cycles,
        facts.plan.measure_cycles,
        facts.plan.seeds.len()
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_intro_template_has_no_placeholder_left() {
        let keys = [
            "quick_flag",
            "quick_note",
            "wall",
            "accuracy",
            "cpu",
            "machine",
            "sharing",
        ];
        let values: Vec<(&str, &str)> = keys.iter().map(|k| (*k, "X")).collect();
        let text = fill(INTRO, &values);
        assert!(!text.contains('{') && !text.contains('}'), "{text}");
        assert!(text.contains("--update-committed"));
        assert_eq!(fill("a {b} {c}", &[("b", "1"), ("c", "2")]), "a 1 2");
    }
}
