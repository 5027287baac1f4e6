//! The four accuracy measurements, each at every step of each integrator's ladder:
//! the two-body collision against docs/model.md §3, a short trajectory of the Fig. 1 scene
//! against a finer reference, the energy ledger's residual, and v1, v2, ⟨E⟩ after the
//! relaxation. Every point carries the wall time per simulated cycle of the Fig. 1 scene at
//! its step (median of a few repeats of the trajectory run, engine only).

use std::time::Instant;

use analysis_node::{AnalysisConfig, CycleAnalysis, MeanWithError};
use anyhow::{bail, Context, Result};
use msgs::scene::{ContactRates, IntegratorKind};
use msgs::ParticleState;
use sim_node::engine::{Physics, SimOptions, Simulation, StepBound};

use super::measure::{
    collision_from_samples, ladder, median, pair_blocks, per_step_cost, pool, weighted_mean,
    Collision, CollisionSample,
};
use super::scenes::{fig1, state, Case, D0, INTEGRATORS, READING_A, READING_C};

/// How much of everything to run.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Multiples of the bound's minimum steps per cycle (1 = at the bound).
    pub factors: Vec<u64>,
    /// The paper's steps per cycle (2000-6000), always on the ladder.
    pub paper: Vec<u64>,
    /// Cycles of Verlet at 2000 steps per cycle that give the start of the trajectory and
    /// energy runs (a bed in motion rather than the regular rows).
    pub warmup_cycles: u64,
    pub trajectory_cycles: u64,
    pub energy_cycles: u64,
    pub relax_cycles: u64,
    pub measure_cycles: u64,
    pub seeds: Vec<u64>,
    /// Repeats of each timed run; the median is reported.
    pub repeats: usize,
    /// Points within a step at which the two-body contacts start (the error of e depends on it).
    pub phases: usize,
}

impl Plan {
    pub fn full() -> Plan {
        Plan {
            factors: vec![1, 2, 4, 8, 16],
            paper: vec![2000, 4000, 6000],
            warmup_cycles: 5,
            // At 2 cycles chaos had already separated runs at any step by 0.1-0.9 d0.
            trajectory_cycles: 1,
            energy_cycles: 5,
            relax_cycles: 10,
            measure_cycles: 20,
            seeds: vec![1, 2],
            repeats: 3,
            phases: 8,
        }
    }

    pub fn quick() -> Plan {
        Plan {
            factors: vec![1, 4, 16],
            paper: vec![2000],
            warmup_cycles: 2,
            trajectory_cycles: 1,
            energy_cycles: 2,
            relax_cycles: 2,
            measure_cycles: 3,
            seeds: vec![1],
            repeats: 2,
            phases: 4,
        }
    }
}

/// One measured point: a metric at one step of one integrator.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// `pair_e`, `pair_tc`, `plate_e`, `plate_tc`, `trajectory`, `E_short` (⟨E⟩ over the
    /// trajectory's horizon), `energy`, `E`, `v1`, `v2`, `v1_minus_v2`.
    pub metric: &'static str,
    pub integrator: IntegratorKind,
    /// `C` or `A` for the contact metrics; `C` elsewhere.
    pub reading: &'static str,
    /// Steps per cycle of the Fig. 1 scene at 50 Hz with the same dt (reading A: the same
    /// steps per contact as the reading C point).
    pub steps_per_cycle: u64,
    /// The ladder point (reading C steps per cycle) the row belongs to.
    pub ladder_steps: u64,
    pub dt: f64,
    /// Pair contact time over dt.
    pub steps_per_contact: f64,
    /// Wall seconds per simulated cycle of the Fig. 1 scene (N = 200) at this step, engine
    /// only; reading A: scaled from the reading C point by the step ratio.
    pub cost: f64,
    pub value: f64,
    pub value_error: Option<f64>,
    pub reference: f64,
    /// |value − reference| in the metric's unit (relative where the metric is relative).
    pub error: f64,
    /// Statistical uncertainty of `error` (observables only).
    pub error_sigma: Option<f64>,
}

/// Wall seconds per simulated cycle of the Fig. 1 scene at one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Timing {
    pub integrator: IntegratorKind,
    pub steps_per_cycle: u64,
    /// Median and minimum over the repeats, engine only.
    pub median: f64,
    pub min: f64,
    /// The cost the figures and tables use: the integrator's seconds per step (the median
    /// over its ladder of min/steps) times the steps per cycle. On a machine shared with
    /// other work single timings scatter by tens of %, while the cost per step of a fixed
    /// bed hardly depends on dt.
    pub model: f64,
    /// Median over the seeds of the observables' runs, engine + `CycleAnalysis` per step.
    pub with_analysis: Option<f64>,
}

/// Everything the accuracy part measured.
#[derive(Debug, Clone, Default)]
pub struct Results {
    pub rows: Vec<Row>,
    pub timings: Vec<Timing>,
    /// RMS position distance between the reference and a run at half its step, d0: the
    /// floor of the trajectory errors.
    pub trajectory_floor: f64,
    /// The same for the short-horizon ⟨E⟩ (relative).
    pub short_energy_floor: f64,
    pub reference_steps: u64,
    /// The points whose observables make the reference.
    pub observables_reference: Vec<(IntegratorKind, u64)>,
    /// The ladders, per integrator.
    pub ladders: Vec<(IntegratorKind, u64, Vec<u64>)>,
}

/// The Fig. 1 scene's frequency.
const F: f64 = 50.0;

/// The ladder of each integrator for the Fig. 1 scene: (integrator, bound's minimum, ladder).
pub fn ladders(plan: &Plan) -> Result<Vec<(IntegratorKind, u64, Vec<u64>)>> {
    INTEGRATORS
        .iter()
        .map(|&integrator| {
            let scene = fig1(integrator, 2000, &[])?;
            let physics = Physics::from_scene(&scene);
            let bound = StepBound::of(
                &physics,
                scene.particles.count as usize,
                physics.shear_damping,
            );
            let min = bound.min_steps_per_cycle(scene.plate.frequency_hz);
            Ok((integrator, min, ladder(min, &plan.factors, &plan.paper)))
        })
        .collect()
}

pub fn run(plan: &Plan) -> Result<Results> {
    let mut out = Results {
        ladders: ladders(plan)?,
        ..Default::default()
    };
    for (integrator, min, steps) in &out.ladders {
        eprintln!("study: {integrator} ladder (bound: {min} steps per cycle): {steps:?}");
    }
    let start = warm_start(plan)?;
    trajectories(plan, &start, &mut out)?;
    two_body(plan, &mut out)?;
    energy(plan, &start, &mut out)?;
    observables(plan, &mut out)?;
    Ok(out)
}

fn cost_of(out: &Results, integrator: IntegratorKind, steps: u64) -> f64 {
    out.timings
        .iter()
        .find(|t| t.integrator == integrator && t.steps_per_cycle == steps)
        .map(|t| t.model)
        .unwrap_or(f64::NAN)
}

/// Pair contact time of a reading, s.
fn pair_contact_time((y, g): (f64, f64)) -> f64 {
    ContactRates {
        stiffness: y,
        normal_damping: g,
    }
    .pair()
    .contact_time_s
}

/// The Fig. 1 bed after `warmup_cycles` of Verlet at 2000 steps per cycle (plate phase 0).
fn warm_start(plan: &Plan) -> Result<Vec<ParticleState>> {
    let scene = fig1(IntegratorKind::Verlet, 2000, &[])?;
    let mut sim = Simulation::new(&scene)?;
    sim.run(plan.warmup_cycles * 2000)?;
    Ok(sim.states())
}

/// Runs `cycles` of the Fig. 1 scene from `start`; returns the final states, the wall
/// seconds of the stepping and, if `energy`, the time mean of the kinetic energy over the
/// run (computed outside the timed loop's interest: such a run is not timed).
fn trajectory(
    integrator: IntegratorKind,
    steps: u64,
    start: &[ParticleState],
    cycles: u64,
    energy: bool,
) -> Result<(Vec<ParticleState>, f64, f64)> {
    let scene = fig1(integrator, steps, &["run.skip_stability_check=true".into()])?;
    let mut sim = Simulation::with_particles(&scene, SimOptions::default(), start)?;
    let n = cycles * steps;
    let context = || format!("{integrator} at {steps} steps per cycle");
    let t0 = Instant::now();
    let mut mean_energy = 0.0;
    if energy {
        for _ in 0..n {
            sim.step().with_context(context)?;
            mean_energy += sim.kinetic_energy();
        }
        mean_energy /= n as f64;
    } else {
        sim.run(n).with_context(context)?;
    }
    let seconds = t0.elapsed().as_secs_f64();
    Ok((sim.states(), seconds, mean_energy))
}

/// RMS distance between two states of the same particles (unwrapped x), in d0.
fn rms_distance(a: &[ParticleState], b: &[ParticleState]) -> f64 {
    let sum: f64 = a
        .iter()
        .zip(b)
        .map(|(p, q)| (p.x_unwrapped - q.x_unwrapped).powi(2) + (p.y - q.y).powi(2))
        .sum();
    (sum / a.len() as f64).sqrt() / D0
}

/// Positions and the short-horizon ⟨E⟩ against the reference, and the timing: `repeats`
/// timed runs of the stepping alone, then one untimed run that also sums the kinetic energy.
fn trajectories(plan: &Plan, start: &[ParticleState], out: &mut Results) -> Result<()> {
    let finest = out.ladders.iter().flat_map(|l| l.2.iter()).max().copied();
    let reference_steps = 4 * finest.context("empty ladder")?;
    let cycles = plan.trajectory_cycles;
    let (reference, _, reference_energy) =
        trajectory(IntegratorKind::Gear5, reference_steps, start, cycles, true)?;
    let (half, _, half_energy) = trajectory(
        IntegratorKind::Gear5,
        reference_steps / 2,
        start,
        cycles,
        true,
    )?;
    out.trajectory_floor = rms_distance(&reference, &half);
    out.short_energy_floor = (half_energy / reference_energy - 1.0).abs();
    out.reference_steps = reference_steps;
    eprintln!(
        "study: trajectory reference Gear at {reference_steps} steps per cycle; half of it differs by {:.2e} d0, <E> by {:.2e}",
        out.trajectory_floor, out.short_energy_floor
    );
    for (integrator, _, steps) in out.ladders.clone() {
        let mut measured = Vec::new();
        for &s in &steps {
            let mut seconds = Vec::new();
            for _ in 0..plan.repeats {
                let (_, t, _) = trajectory(integrator, s, start, cycles, false)?;
                seconds.push(t / cycles as f64);
            }
            let (end, _, energy) = trajectory(integrator, s, start, cycles, true)?;
            let error = rms_distance(&end, &reference);
            let energy_error = (energy / reference_energy - 1.0).abs();
            eprintln!(
                "study: trajectory {integrator} {s:>6} steps/cycle: {error:.3e} d0 after {cycles} cycle(s), <E> over them off by {energy_error:.2e}, {:.4} s per cycle (median of {})",
                median(&seconds),
                seconds.len()
            );
            measured.push((s, seconds, error, energy, energy_error));
        }
        let minima: Vec<(u64, f64)> = measured
            .iter()
            .map(|m| (m.0, m.1.iter().copied().fold(f64::INFINITY, f64::min)))
            .collect();
        let per_step = per_step_cost(&minima);
        for (s, seconds, error, energy, energy_error) in measured {
            let cost = per_step * s as f64;
            out.timings.push(Timing {
                integrator,
                steps_per_cycle: s,
                median: median(&seconds),
                min: seconds.iter().copied().fold(f64::INFINITY, f64::min),
                model: cost,
                with_analysis: None,
            });
            let dt = 1.0 / (F * s as f64);
            let row = |metric, value, reference, error| Row {
                metric,
                integrator,
                reading: "C",
                steps_per_cycle: s,
                ladder_steps: s,
                dt,
                steps_per_contact: pair_contact_time(READING_C) / dt,
                cost,
                value,
                value_error: None,
                reference,
                error,
                error_sigma: None,
            };
            out.rows.push(row("trajectory", error, 0.0, error));
            out.rows
                .push(row("E_short", energy, reference_energy, energy_error));
        }
    }
    Ok(())
}

/// A head-on pair at ±0.1 m/s, far above a still plate, no gravity: the collision as the
/// engine integrates it, read by [`collision_from_samples`]. The contact starts `phase`
/// (in [0, 1)) of a step after a step.
pub fn pair_collision(
    integrator: IntegratorKind,
    (y, g): (f64, f64),
    dt: f64,
    phase: f64,
) -> Result<Collision> {
    let mut case = Case::quiet(2, integrator);
    (case.stiffness, case.damping) = (y, g);
    let scene = case.with_dt(dt).build()?;
    let (xc, yc, v0) = (0.5 * scene.width(), 30.0 * D0, 0.1);
    // 0.02 d0 apart (1e-4 s of approach, a whole number of many steps) plus the phase.
    let dx = D0 + 0.02 * D0 + 2.0 * v0 * dt * phase;
    let states = [
        state(xc - dx / 2.0, yc, v0, 0.0, D0),
        state(xc + dx / 2.0, yc, -v0, 0.0, D0),
    ];
    collide(&scene, &states, |s| {
        (s[1].x - s[0].x - D0, s[1].vx - s[0].vx)
    })
}

/// One disk falling at 0.1 m/s onto a still plate, no gravity, touching `phase` of a step
/// after a step.
pub fn plate_collision(
    integrator: IntegratorKind,
    (y, g): (f64, f64),
    dt: f64,
    phase: f64,
) -> Result<Collision> {
    let mut case = Case::quiet(1, integrator);
    (case.stiffness, case.damping) = (y, g);
    let scene = case.with_dt(dt).build()?;
    // The plate's virtual disk of d0 sits on y = 0: contact at y < d0.
    let states = [state(
        10.0 * D0,
        1.02 * D0 + 0.1 * dt * phase,
        0.0,
        -0.1,
        D0,
    )];
    collide(&scene, &states, |s| (s[0].y - D0, s[0].vy))
}

fn collide(
    scene: &msgs::Scene,
    states: &[ParticleState],
    read: impl Fn(&[ParticleState]) -> (f64, f64),
) -> Result<Collision> {
    let mut sim = Simulation::with_particles(scene, SimOptions::default(), states)?;
    let dt = sim.time_step();
    let sample = |sim: &Simulation| {
        let (gap, normal_velocity) = read(&sim.states());
        CollisionSample {
            t: sim.steps() as f64 * dt,
            gap,
            normal_velocity,
        }
    };
    let mut samples = vec![sample(&sim)];
    let (mut touched, mut apart) = (false, 0);
    while apart < 20 {
        sim.step()?;
        let s = sample(&sim);
        touched |= s.gap < 0.0;
        if touched && s.gap >= 0.0 {
            apart += 1;
        }
        samples.push(s);
        if samples.len() > 10_000_000 {
            bail!("no collision within 10⁷ steps of {dt:e} s");
        }
    }
    collision_from_samples(&samples).context("the samples hold no single complete collision")
}

/// Mean and RMS error over the phases of first touch.
fn over_phases(values: &[f64], exact: f64, relative: bool) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let scale = if relative { exact } else { 1.0 };
    let rms = (values
        .iter()
        .map(|v| ((v - exact) / scale).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    (mean, rms)
}

/// Each collision starts at `plan.phases` points spread over a step: the dashpot switches on
/// with a finite force at first touch, so the error of e depends on where in a step that
/// falls; the RMS over the phases is what a bed of many collisions sees.
fn two_body(plan: &Plan, out: &mut Results) -> Result<()> {
    let tc_c = pair_contact_time(READING_C);
    let phases: Vec<f64> = (0..plan.phases)
        .map(|k| (k as f64 + 0.5) / plan.phases as f64)
        .collect();
    for (integrator, _, steps) in out.ladders.clone() {
        for &s in &steps {
            let dt_c = 1.0 / (F * s as f64);
            let cost_c = cost_of(out, integrator, s);
            for (reading, rates) in [("C", READING_C), ("A", READING_A)] {
                // Reading A at the same steps per contact as reading C.
                let tc_pair = pair_contact_time(rates);
                let dt = dt_c * tc_pair / tc_c;
                let cost = cost_c * dt_c / dt;
                let law = ContactRates {
                    stiffness: rates.0,
                    normal_damping: rates.1,
                };
                let mut pair = Vec::new();
                let mut plate = Vec::new();
                for &phase in &phases {
                    pair.push(pair_collision(integrator, rates, dt, phase)?);
                    plate.push(plate_collision(integrator, rates, dt, phase)?);
                }
                let (pa, wa) = (law.pair(), law.wall());
                let equivalent = (1.0 / (F * dt)).round() as u64;
                let mut push = |metric, (value, error): (f64, f64), exact: f64| {
                    out.rows.push(Row {
                        metric,
                        integrator,
                        reading,
                        steps_per_cycle: equivalent,
                        ladder_steps: s,
                        dt,
                        steps_per_contact: tc_pair / dt,
                        cost,
                        value,
                        value_error: None,
                        reference: exact,
                        error,
                        error_sigma: None,
                    });
                };
                let e = |c: &[Collision]| c.iter().map(|c| c.restitution).collect::<Vec<_>>();
                let t = |c: &[Collision]| c.iter().map(|c| c.contact_time).collect::<Vec<_>>();
                let pair_e = over_phases(&e(&pair), pa.restitution, false);
                let pair_tc = over_phases(&t(&pair), pa.contact_time_s, true);
                let plate_e = over_phases(&e(&plate), wa.restitution, false);
                let plate_tc = over_phases(&t(&plate), wa.contact_time_s, true);
                push("pair_e", pair_e, pa.restitution);
                push("pair_tc", pair_tc, pa.contact_time_s);
                push("plate_e", plate_e, wa.restitution);
                push("plate_tc", plate_tc, wa.contact_time_s);
                eprintln!(
                    "study: two-body {integrator} reading {reading} {:.1} steps/contact: pair e = {:.5} (§3 {:.5}, RMS error {:.1e}), t_c error {:.1e}; plate e = {:.5} ({:.5}, {:.1e})",
                    tc_pair / dt,
                    pair_e.0,
                    pa.restitution,
                    pair_e.1,
                    pair_tc.1,
                    plate_e.0,
                    wa.restitution,
                    plate_e.1
                );
            }
        }
    }
    Ok(())
}

/// The ledger's residual over `energy_cycles` of the Fig. 1 scene with B = 0 (a flat plate, so
/// that the slope work, which the ledger books for B ≠ 0, plays no part), from the warm start.
fn energy(plan: &Plan, start: &[ParticleState], out: &mut Results) -> Result<()> {
    let options = SimOptions {
        energy_ledger: true,
        ..SimOptions::default()
    };
    for (integrator, _, steps) in out.ladders.clone() {
        for &s in &steps {
            let scene = fig1(
                integrator,
                s,
                &[
                    "plate.modulation=0".into(),
                    "run.skip_stability_check=true".into(),
                ],
            )?;
            let mut sim = Simulation::with_particles(&scene, options, start)?;
            sim.run(plan.energy_cycles * s)?;
            let ledger = sim.energy_ledger().context("the ledger is on")?;
            let residual = ledger.residual(&sim.energy());
            let relative = residual.abs() / ledger.plate_work;
            eprintln!(
                "study: energy {integrator} {s:>6} steps/cycle: residual {residual:.3e} of plate work {:.3e} ({relative:.2e})",
                ledger.plate_work
            );
            let dt = 1.0 / (F * s as f64);
            out.rows.push(Row {
                metric: "energy",
                integrator,
                reading: "C",
                steps_per_cycle: s,
                ladder_steps: s,
                dt,
                steps_per_contact: pair_contact_time(READING_C) / dt,
                cost: cost_of(out, integrator, s),
                value: residual / ledger.plate_work,
                value_error: None,
                reference: 0.0,
                error: relative,
                error_sigma: None,
            });
        }
    }
    Ok(())
}

/// The observables of one run: (v1, v2, v1 − v2 in mm/s, ⟨E⟩), each with its error.
type Observed = [(f64, Option<f64>); 4];

fn observe(
    plan: &Plan,
    integrator: IntegratorKind,
    steps: u64,
    seed: u64,
) -> Result<(Observed, f64)> {
    let scene = fig1(
        integrator,
        steps,
        &[
            format!("particles.seed={seed}"),
            "run.skip_stability_check=true".into(),
        ],
    )?;
    let mut sim = Simulation::new(&scene)?;
    let config =
        AnalysisConfig::from_scene(&scene).with_cycles(plan.relax_cycles, plan.measure_cycles);
    let mut analysis = CycleAnalysis::new(&scene, config);
    let mut states = Vec::with_capacity(sim.particle_count());
    let cap = (plan.relax_cycles + plan.measure_cycles + 2) * steps;
    let t0 = Instant::now();
    sim.copy_states(&mut states);
    analysis.push(&sim.header(), &states)?;
    while !analysis.is_ready() && sim.steps() < cap {
        sim.step()?;
        sim.copy_states(&mut states);
        analysis.push(&sim.header(), &states)?;
    }
    let seconds_per_cycle = t0.elapsed().as_secs_f64() / (sim.steps() as f64 / steps as f64);
    // Error bars from 2-cycle blocks: at Γ ≈ 5 the bed's flights alternate between cycles
    // (period doubling), so single cycles are anticorrelated and their scatter is not the
    // error of the mean.
    let blocks = analysis.blocks();
    let mm = |v: Option<f64>| v.map(|v| v * 1e3);
    let column = |pick: &dyn Fn(&analysis_node::CycleBlock) -> Option<f64>| {
        let values: Vec<Option<f64>> = blocks.iter().map(pick).collect();
        let m = MeanWithError::of_blocks(pair_blocks(&values))
            .context("an observable was not measured")?;
        Ok::<_, anyhow::Error>((m.mean, m.stderr))
    };
    Ok((
        [
            column(&|b| mm(b.v1))?,
            column(&|b| mm(b.v2))?,
            column(&|b| mm(b.v1.zip(b.v2).map(|(a, b)| a - b)))?,
            column(&|b| Some(b.kinetic_energy))?,
        ],
        seconds_per_cycle,
    ))
}

const OBSERVABLES: [&str; 4] = ["v1", "v2", "v1_minus_v2", "E"];

/// Observables at this many steps per cycle or more form the reference.
pub const REFERENCE_STEPS: u64 = 4000;

fn observables(plan: &Plan, out: &mut Results) -> Result<()> {
    // (integrator, steps, pooled observables)
    let mut pooled: Vec<(IntegratorKind, u64, Observed)> = Vec::new();
    for (integrator, _, steps) in out.ladders.clone() {
        for &s in &steps {
            let mut per_seed: Vec<Observed> = Vec::new();
            let mut seconds = Vec::new();
            for &seed in &plan.seeds {
                let (o, t) = observe(plan, integrator, s, seed)?;
                per_seed.push(o);
                seconds.push(t);
            }
            let mut p = [(0.0, None); 4];
            for k in 0..4 {
                let column: Vec<_> = per_seed.iter().map(|o| o[k]).collect();
                p[k] = pool(&column).context("no seed")?;
            }
            eprintln!(
                "study: observables {integrator} {s:>6} steps/cycle: v1 = {:.2}, v2 = {:.2}, v1 - v2 = {:.2} ± {:.2} mm/s, <E> = {:.4} ± {:.4}",
                p[0].0,
                p[1].0,
                p[2].0,
                p[2].1.unwrap_or(f64::NAN),
                p[3].0,
                p[3].1.unwrap_or(f64::NAN)
            );
            if let Some(t) = out
                .timings
                .iter_mut()
                .find(|t| t.integrator == integrator && t.steps_per_cycle == s)
            {
                t.with_analysis = Some(median(&seconds));
            }
            pooled.push((integrator, s, p));
        }
    }
    // The reference: the inverse-variance weighted mean of every point at or above
    // REFERENCE_STEPS steps per cycle, both integrators (where the deterministic bias of
    // ⟨E⟩ is far below the statistical error); one or two finest points alone would make a
    // reference as noisy as the points it judges.
    let converged: Vec<&(IntegratorKind, u64, Observed)> =
        pooled.iter().filter(|p| p.1 >= REFERENCE_STEPS).collect();
    if converged.is_empty() {
        bail!("no observables point at {REFERENCE_STEPS} steps per cycle or more");
    }
    out.observables_reference = converged.iter().map(|p| (p.0, p.1)).collect::<Vec<_>>();
    for k in 0..4 {
        let column: Vec<_> = converged.iter().map(|p| p.2[k]).collect();
        let (reference, reference_error) = weighted_mean(&column)
            .or_else(|| pool(&column))
            .context("no converged point")?;
        let relative = OBSERVABLES[k] == "E";
        let scale = if relative { reference.abs() } else { 1.0 };
        for &(integrator, s, p) in &pooled {
            let (value, value_error) = p[k];
            let sigma = match (value_error, reference_error) {
                (Some(a), Some(b)) => Some((a * a + b * b).sqrt() / scale),
                _ => None,
            };
            let dt = 1.0 / (F * s as f64);
            out.rows.push(Row {
                metric: OBSERVABLES[k],
                integrator,
                reading: "C",
                steps_per_cycle: s,
                ladder_steps: s,
                dt,
                steps_per_contact: pair_contact_time(READING_C) / dt,
                cost: cost_of(out, integrator, s),
                value,
                value_error,
                reference,
                error: (value - reference).abs() / scale,
                error_sigma: sigma,
            });
        }
    }
    Ok(())
}
