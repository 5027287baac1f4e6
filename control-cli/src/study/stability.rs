//! The stability map: the largest stable step of each integrator on the hard cases, as a
//! function of Y, γ and γ_s, against the engine's a-priori [`StepBound`].
//!
//! "Stable" over a fixed horizon (definitions, so that a reader can reproduce a verdict):
//!
//! - Undriven cases (resting disk, pair, patch, pile) are dissipative, so their mechanical
//!   energy E = kinetic + gravity + elastic ([`Simulation::energy`]) can only fall. A run is
//!   stable if the engine never stops on a non-finite value and at every step
//!   E(t) − E(0) ≤ ½ S, with S = K(0) + E_elastic(0) + Σ m_i g (0.01 d0): the energy of motion
//!   at the start plus a fall of 1 % of d0 per particle. (A looser S lets an unstable contact
//!   pass: once the growing oscillation lifts the disk off, the one-sided spring saturates it
//!   into a bouncing limit cycle, whose energy gain is bounded.) Over the horizon of 50 pair
//!   oscillation periods 2π/√(2Y), and at least 2000 steps, an unstable mode grows by orders
//!   of magnitude, so the verdict does not hinge on the ½.
//! - The strong drive pumps energy in, so there the test is "no ejection": finite, every
//!   speed below 10× the plate's top speed A0(1 + B)2πf, and every centre above the plate
//!   line (hard case 6), over 3 drive cycles and at least 2000 steps.
//!
//! The edge is bracketed from the bound by factors of 2 and bisected in log dt to 3 %. The
//! bound itself and half of it must be stable: otherwise the check accepts a blow-up.

use std::ops::Not;

use anyhow::Result;
use msgs::scene::{IntegratorKind, Scene};
use msgs::ParticleState;
use sim_node::engine::{Physics, SimOptions, Simulation, StepBound};

use super::measure::{bisect_edge, bracket_edge};
use super::scenes::{state, Case, D0, INTEGRATORS};

/// A set of contact rates: (name, Y s⁻², γ s⁻¹, γ_s s⁻¹).
pub type Variant = (&'static str, f64, f64, f64);

/// Reading C at 50 Hz (γ_s = 2000/f = 40 s⁻¹), each rate raised alone, and reading A at 50 Hz.
pub const VARIANTS: [Variant; 5] = [
    ("C", 5e6, 500.0, 40.0),
    ("Yx10", 5e7, 500.0, 40.0),
    ("gx10", 5e6, 5000.0, 40.0),
    ("gs2e4", 5e6, 500.0, 2e4),
    ("A", 5e7, 5000.0, 4e4),
];

pub const CASES: [&str; 5] = ["resting", "pair", "patch", "pile", "drive"];

#[derive(Debug, Clone, PartialEq)]
pub struct StabilityPlan {
    pub variants: Vec<Variant>,
    /// Bisection stops when unstable/stable ≤ this.
    pub ratio: f64,
    /// Undriven horizon in pair oscillation periods.
    pub periods: f64,
    pub drive_cycles: u64,
    /// Every horizon is at least this many steps: a mode that grows by a small factor per
    /// step must have the steps to show it (at the coarse steps near an edge, 50 periods are
    /// only a few hundred steps).
    pub min_steps: u64,
}

impl StabilityPlan {
    pub fn full() -> StabilityPlan {
        StabilityPlan {
            variants: VARIANTS.to_vec(),
            ratio: 1.03,
            periods: 50.0,
            drive_cycles: 3,
            min_steps: 2000,
        }
    }

    pub fn quick() -> StabilityPlan {
        StabilityPlan {
            variants: vec![VARIANTS[0], VARIANTS[3], VARIANTS[4]],
            ratio: 1.1,
            periods: 20.0,
            drive_cycles: 1,
            min_steps: 1000,
        }
    }
}

/// The measured edge of one case, variant and integrator.
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    pub case: &'static str,
    pub variant: Variant,
    pub integrator: IntegratorKind,
    /// The engine's a-priori limit, s.
    pub bound: f64,
    pub omega_max: f64,
    pub c_max: f64,
    /// Largest stable dt found and the smallest unstable one; `None`: no edge within
    /// 1/256 to 256 × the bound.
    pub stable: Option<f64>,
    pub unstable: Option<f64>,
    /// Whether the bound itself and half of it were stable.
    pub bound_stable: bool,
    pub half_bound_stable: bool,
    pub runs: usize,
}

impl Edge {
    /// Measured limit over the bound (≥ 1: the check is safe; > 2: more than 2× conservative).
    pub fn ratio(&self) -> Option<f64> {
        self.stable.map(|s| s / self.bound)
    }

    pub fn verdict(&self) -> &'static str {
        match self.ratio() {
            _ if !self.bound_stable || !self.half_bound_stable => "ACCEPTS A BLOW-UP",
            None => "no edge found",
            Some(r) if r > 2.0 => "more than 2x conservative",
            Some(_) => "ok",
        }
    }
}

/// A case at one dt: its scene, start and the energy scale S.
struct Setup {
    scene: Scene,
    start: Vec<ParticleState>,
    driven: bool,
}

fn setup(case: &str, v: Variant, integrator: IntegratorKind, dt: f64) -> Result<Setup> {
    let (_, y, g, gs) = v;
    let mut c = Case::quiet(1, integrator);
    (c.stiffness, c.damping, c.shear) = (y, g, gs);
    let mut driven = false;
    let start = match case {
        // Hard case 4: a disk pressed into a still plate by g = Y δ_eq, kicked by 1e-7 m.
        "resting" => {
            let preload = 0.05 * D0;
            c.gravity = y * preload;
            vec![state(10.0 * D0, D0 - preload + 1e-7, 0.0, 0.0, D0)]
        }
        // Hard case 1: head-on at ±0.1 m/s, far above the plate, no gravity.
        "pair" => {
            c.count = 2;
            let x = 10.0 * D0;
            let dx = 1.02 * D0;
            vec![
                state(x - dx / 2.0, 30.0 * D0, 0.1, 0.0, D0),
                state(x + dx / 2.0, 30.0 * D0, -0.1, 0.0, D0),
            ]
        }
        // Hard case 5: seven disks squeezed 1 % in a box with walls and a lid.
        "patch" => {
            c.count = 7;
            let s = 0.99 * D0;
            let edge = 0.99 * D0;
            let (cx, cy) = (s + edge, edge + s * 0.75f64.sqrt());
            c.walls = true;
            c.width_d0 = 2.0 * cx / D0;
            c.lid_d0 = Some((cy + s * 0.75f64.sqrt() + edge) / D0);
            // Fixed "random" velocities, ±0.05 m/s.
            let v = [
                0.031, -0.044, 0.012, 0.047, -0.025, -0.008, 0.038, -0.049, 0.005, 0.021, -0.036,
                0.043, -0.017, 0.029,
            ];
            let mut out = vec![state(cx, cy, v[0], v[1], D0)];
            for k in 0..6 {
                let a = std::f64::consts::FRAC_PI_3 * k as f64;
                out.push(state(
                    cx + s * a.cos(),
                    cy + s * a.sin(),
                    v[2 + 2 * k],
                    v[3 + 2 * k],
                    D0,
                ));
            }
            out
        }
        // Hard case 3: 200 disks in rows on a still plate, ten layers, gravity.
        "pile" => {
            c.count = 200;
            c.gravity = 10.0;
            let scene = c.clone().with_dt(dt).build()?;
            Simulation::new(&scene)?.states()
        }
        // Hard case 6: the Fig. 1 bed at 100 Hz, A0 = 0.7 d0, B = 0.5 (Γ = 27.6).
        "drive" => {
            driven = true;
            (c.count, c.polydispersity, c.gravity) = (200, 0.5, 10.0);
            (c.frequency_hz, c.amplitude_d0, c.modulation) = (100.0, 0.7, 0.5);
            // At least 4 steps per cycle (the scene's minimum); far past any edge anyway.
            c.steps_per_cycle = ((1.0 / (100.0 * dt)).ceil() as u64).max(4);
            let scene = c.build()?;
            let start = Simulation::new(&scene)?.states();
            return Ok(Setup {
                scene,
                start,
                driven,
            });
        }
        other => anyhow::bail!("unknown stability case {other}"),
    };
    let scene = c.with_dt(dt).build()?;
    Ok(Setup {
        scene,
        start,
        driven,
    })
}

/// The engine's a-priori bound for the case.
fn bound_of(case: &str, v: Variant, integrator: IntegratorKind) -> Result<StepBound> {
    let s = setup(case, v, integrator, 1e-6)?.scene;
    let physics = Physics::from_scene(&s);
    Ok(StepBound::of(
        &physics,
        s.particles.count as usize,
        physics.shear_damping,
    ))
}

/// Runs the case at `dt` over the horizon and says whether it stayed stable.
pub fn is_stable(
    case: &str,
    v: Variant,
    integrator: IntegratorKind,
    dt: f64,
    plan: &StabilityPlan,
) -> Result<bool> {
    let Setup {
        scene,
        start,
        driven,
    } = setup(case, v, integrator, dt)?;
    let mut sim = Simulation::with_particles(&scene, SimOptions::default(), &start)?;
    let h = sim.time_step();
    if driven {
        let steps = (plan.drive_cycles * scene.run.steps_per_cycle).max(plan.min_steps);
        let top = scene.amplitude()
            * (1.0 + scene.plate.modulation)
            * std::f64::consts::TAU
            * scene.plate.frequency_hz;
        let width = scene.width();
        let mut states = Vec::new();
        for _ in 0..steps {
            if sim.step().is_err() {
                return Ok(false);
            }
            sim.copy_states(&mut states);
            let header = sim.header();
            let bad = states
                .iter()
                .any(|p| p.vx.hypot(p.vy) > 10.0 * top || p.y <= header.plate_height(p.x, width));
            if bad {
                return Ok(false);
            }
        }
        return Ok(true);
    }
    let period = std::f64::consts::TAU / (2.0 * v.1).sqrt();
    let steps = ((plan.periods * period / h).ceil() as u64).max(plan.min_steps);
    let e0 = sim.energy();
    let mass: f64 = start.iter().map(|p| (p.diameter / D0).powi(2)).sum();
    let scale = e0.kinetic + e0.elastic + mass * scene.gravity.g_m_s2 * 0.01 * D0;
    for _ in 0..steps {
        if sim.step().is_err() {
            return Ok(false);
        }
        let e = sim.energy().total();
        // A NaN energy counts as unstable too.
        if (e - e0.total() <= 0.5 * scale).not() {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Measures one edge.
pub fn edge(
    case: &'static str,
    v: Variant,
    integrator: IntegratorKind,
    plan: &StabilityPlan,
) -> Result<Edge> {
    let bound = bound_of(case, v, integrator)?;
    let mut runs = 0;
    let mut failure = None;
    let mut test = |dt: f64| {
        runs += 1;
        match is_stable(case, v, integrator, dt, plan) {
            Ok(s) => s,
            Err(e) => {
                failure.get_or_insert(e);
                false
            }
        }
    };
    let bound_stable = test(bound.limit);
    let half_bound_stable = test(0.5 * bound.limit);
    let bracket = bracket_edge(bound.limit, 2.0, 256.0, &mut test);
    let (stable, unstable) = match bracket {
        Some((lo, hi)) => {
            let (lo, hi) = bisect_edge(lo, hi, plan.ratio, &mut test);
            (Some(lo), Some(hi))
        }
        None => (None, None),
    };
    if let Some(e) = failure {
        return Err(e.context(format!("stability case {case} {} {integrator}", v.0)));
    }
    Ok(Edge {
        case,
        variant: v,
        integrator,
        bound: bound.limit,
        omega_max: bound.omega_max,
        c_max: bound.c_max,
        stable,
        unstable,
        bound_stable,
        half_bound_stable,
        runs,
    })
}

pub fn run(plan: &StabilityPlan) -> Result<Vec<Edge>> {
    let mut out = Vec::new();
    for case in CASES {
        for &v in &plan.variants {
            for integrator in INTEGRATORS {
                let e = edge(case, v, integrator, plan)?;
                eprintln!(
                    "study: stability {case:>7} {:>5} {integrator:>6}: bound {:.3e} s, stable to {} ({} runs): {}",
                    v.0,
                    e.bound,
                    e.ratio()
                        .map(|r| format!("{:.3e} s = {r:.2}x the bound", e.stable.unwrap_or(0.0)))
                        .unwrap_or_else(|| "?".into()),
                    e.runs,
                    e.verdict()
                );
                out.push(e);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The resting disk at reading C is the test equation with c = 0.22 ω, where this
    /// project's Gear (docs/model.md §4 coefficients) is stable to ωh ≈ 0.479 (from iterating the
    /// scheme on x'' = −ω²x − cx'): the criterion must see the step past it as unstable,
    /// even though the growing oscillation soon lifts the disk off into a bounded bounce.
    #[test]
    fn the_criterion_sees_the_resting_contact_edge() {
        let plan = StabilityPlan::quick();
        let omega = VARIANTS[0].1.sqrt();
        let stable = |wh: f64| {
            is_stable(
                "resting",
                VARIANTS[0],
                IntegratorKind::Gear5,
                wh / omega,
                &plan,
            )
            .unwrap()
        };
        assert!(stable(0.45));
        assert!(!stable(0.52));
    }

    #[test]
    fn every_case_builds_and_is_stable_at_the_bound() {
        let plan = StabilityPlan {
            periods: 2.0,
            min_steps: 50,
            drive_cycles: 1,
            ..StabilityPlan::quick()
        };
        for case in ["resting", "pair", "patch"] {
            for integrator in INTEGRATORS {
                let bound = bound_of(case, VARIANTS[0], integrator).unwrap();
                assert!(
                    is_stable(case, VARIANTS[0], integrator, bound.limit, &plan).unwrap(),
                    "{case} {integrator}"
                );
            }
        }
    }
}
