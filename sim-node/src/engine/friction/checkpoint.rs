//! What an engine checkpoint adds for the frictional path: ω, θ, α, the half-step ω,
//! Gear's derivatives of θ (and of x and y, which this path keeps itself), every spring and
//! the energy books, so that a resumed run gives the bits of the run that wrote it.

use serde::{Deserialize, Serialize};

use super::energy::{FrictionEnergy, FrictionLedger};
use super::{Frictional, GearDerivatives};
use crate::engine::particles::Particles;

/// The frictional path's part of a checkpoint (arrays in the particles' current order).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FrictionState {
    omega: Vec<f64>,
    theta: Vec<f64>,
    alpha: Vec<f64>,
    omega_half: Vec<f64>,
    /// Every pair's spring, by key, in ascending key order (so the bytes are the same for the
    /// same state).
    pairs: Vec<(u64, f64)>,
    /// Per boundary, per particle identity.
    boundary: Vec<Vec<f64>>,
    /// r2..r5 of x, then of y, then of θ.
    gear: Option<Vec<Vec<f64>>>,
    ledger: Option<LedgerState>,
}

/// [`FrictionLedger`] with its last powers.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct LedgerState {
    /// Plate work, the three dissipations, the asymmetry work.
    flows: [f64; 5],
    /// Translational, rotational, gravity, elastic, springs.
    initial: [f64; 5],
    last: [f64; 5],
    last_springs: f64,
}

impl Frictional {
    /// This path's state, with the particles' rotation arrays.
    pub fn checkpoint(&self, p: &Particles) -> FrictionState {
        let mut pairs: Vec<(u64, f64)> = self.history.pairs().collect();
        pairs.sort_by_key(|&(k, _)| k);
        FrictionState {
            omega: p.omega.clone(),
            theta: p.theta.clone(),
            alpha: p.alpha.clone(),
            omega_half: self.omega_half.clone(),
            pairs,
            boundary: self.history.boundary.to_vec(),
            gear: self
                .gear
                .as_ref()
                .map(|g| g.x.iter().chain(&g.y).chain(&g.theta).cloned().collect()),
            ledger: self.ledger.as_ref().map(|l| {
                let (last, last_springs) = l.last();
                let e = &l.initial;
                LedgerState {
                    flows: [
                        l.plate_work,
                        l.dissipated_normal,
                        l.dissipated_shear,
                        l.dissipated_friction,
                        l.asymmetry_work,
                    ],
                    initial: [
                        e.translational,
                        e.rotational,
                        e.gravity,
                        e.elastic,
                        e.springs,
                    ],
                    last,
                    last_springs,
                }
            }),
        }
    }

    /// Takes the state of a checkpoint for `n` particles, or says why it does not fit.
    pub fn restore(&mut self, s: FrictionState, p: &mut Particles) -> Result<(), String> {
        let n = p.len();
        let rotating = !p.omega.is_empty();
        let rotation_ok = [&s.omega, &s.theta, &s.alpha, &s.omega_half]
            .iter()
            .all(|v| v.len() == if rotating { n } else { 0 });
        let boundary_ok = s.boundary.len() == self.history.boundary.len()
            && s.boundary.iter().all(|v| v.len() == n);
        let gear_ok = match (&self.gear, &s.gear) {
            (None, None) => true,
            (Some(_), Some(g)) => {
                g.len() == 12
                    && g.iter()
                        .enumerate()
                        .all(|(k, v)| v.len() == if k >= 8 && !rotating { 0 } else { n })
            }
            _ => false,
        };
        let ledger_ok = self.ledger.is_some() == s.ledger.is_some();
        if !(rotation_ok && boundary_ok && gear_ok && ledger_ok) {
            return Err(
                "its rotation, springs, Gear derivatives or energy books do not fit this scene \
                 and options"
                    .into(),
            );
        }
        (p.omega, p.theta, p.alpha) = (s.omega, s.theta, s.alpha);
        self.omega_half = s.omega_half;
        self.history.restore(s.pairs, s.boundary);
        if let (Some(g), Some(arrays)) = (&mut self.gear, s.gear) {
            let mut it = arrays.into_iter();
            let mut take =
                || -> [Vec<f64>; 4] { std::array::from_fn(|_| it.next().unwrap_or_default()) };
            *g = GearDerivatives {
                x: take(),
                y: take(),
                theta: take(),
            };
        }
        if let (Some(l), Some(k)) = (&mut self.ledger, s.ledger) {
            let [a, b, c, d, e] = k.initial;
            *l = FrictionLedger::restored(
                k.flows,
                FrictionEnergy {
                    translational: a,
                    rotational: b,
                    gravity: c,
                    elastic: d,
                    springs: e,
                },
                k.last,
                k.last_springs,
            );
        }
        Ok(())
    }
}
