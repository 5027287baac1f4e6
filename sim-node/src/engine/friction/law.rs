//! One contact of the frictional step (docs/model.md §9): the normal law (linear or
//! Hertz, with the paper's dashpot), the paper's shear γ_s on the contact point's velocity,
//! and the Cundall-Strack tangential spring with its Coulomb limit.
//!
//! Every law is written as the acceleration of the particle it acts on, as the paper writes
//! eqs. 1a-c (docs/model.md §1): no mass enters, the acceleration of the partner is exactly
//! the negative, and the Coulomb limit |a_t| ≤ μ|a_n| therefore holds for the force on
//! each particle with its own normal force. A torque divided by I = ½ m r² is mass-free too.

use msgs::scene::{NormalLaw, TangentialRates};

/// The laws of one kind of contact (pairs, side walls, plate or lid), SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactLaw {
    pub normal_law: NormalLaw,
    /// Y, s⁻² (linear) or Y_H, m^{-1/2} s⁻² (Hertz).
    pub stiffness: f64,
    /// γ, s⁻¹: the dashpot −γ v_n with either law.
    pub normal_damping: f64,
    /// γ_s, s⁻¹, on the contact point's tangential velocity (0 where the scene switches
    /// it off).
    pub shear_damping: f64,
    /// μ, k_t (s⁻²), γ_t (s⁻¹) of the Coulomb law (μ = 0: none).
    pub tangential: TangentialRates,
    pub clip_attraction: bool,
}

/// What one touching contact does to particle i (and, negated, to its partner).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactForce {
    /// The coefficient of n in a_i (elastic and dashpot), m/s².
    pub normal: f64,
    /// v_n = (v_i − v_j)·n and the contact point's v_t, m/s.
    pub vn: f64,
    pub vt: f64,
    /// Acceleration of i, m/s².
    pub ax: f64,
    pub ay: f64,
    /// Tangential acceleration of i along t, m/s²: the torque on i per unit mass over
    /// its lever arm.
    pub tangential: f64,
    /// The Coulomb law's part of `tangential` (spring and γ_t), m/s², for the ledger.
    pub coulomb: f64,
}

/// The geometry and kinematics of one contact, as the step finds them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Touch {
    /// δ = distance − reach, m (negative while touching).
    pub overlap: f64,
    /// Unit normal from i towards its partner.
    pub nx: f64,
    pub ny: f64,
    /// Relative velocity v_i − v_partner, m/s.
    pub dvx: f64,
    pub dvy: f64,
    /// Rotation's part of the contact point's tangential velocity, ω_i l_i + ω_j l_j, m/s.
    pub spin: f64,
}

impl ContactLaw {
    /// The elastic part of the coefficient of n in a_i: Y δ, or −Y_H |δ|^{3/2}.
    #[inline]
    pub fn elastic(&self, overlap: f64) -> f64 {
        match self.normal_law {
            NormalLaw::Linear => self.stiffness * overlap,
            NormalLaw::Hertz => {
                let depth = -overlap;
                -self.stiffness * depth * depth.sqrt()
            }
        }
    }

    /// The elastic energy per unit mass at overlap δ, m²/s²: Y δ²/2, or (2/5) Y_H |δ|^{5/2}.
    #[inline]
    pub fn elastic_energy(&self, overlap: f64) -> f64 {
        match self.normal_law {
            NormalLaw::Linear => 0.5 * self.stiffness * overlap * overlap,
            NormalLaw::Hertz => {
                let depth = -overlap;
                0.4 * self.stiffness * depth * depth * depth.sqrt()
            }
        }
    }

    /// The coefficient of n in a_i: elastic (Y δ, or −Y_H |δ|^{3/2}) minus the dashpot
    /// γ v_n, clipped where the scene asks for it.
    #[inline]
    pub fn normal(&self, overlap: f64, vn: f64) -> f64 {
        let normal = self.elastic(overlap) - self.normal_damping * vn;
        if self.clip_attraction && normal > 0.0 {
            0.0
        } else {
            normal
        }
    }

    /// The contact's accelerations of i, updating its tangential displacement ξ (m, a
    /// scalar along t) over a step of `h` (0: evaluate without advancing ξ).
    ///
    /// Cundall-Strack with LAMMPS `gran/hooke/history`'s convention: ξ += v_t h first, the
    /// trial force −k_t ξ − γ_t v_t, and where it exceeds μ|a_n| (a_n with its dashpot) the
    /// whole force (spring and damping) is scaled to the limit and ξ set to the spring that
    /// gives it, ξ = (μ|a_n|/|a_t|)(ξ + γ_t v_t/k_t) − γ_t v_t/k_t. In 2D the tangent of a
    /// contact is n turned by +90°, so a scalar ξ along t turns with the contact and needs
    /// no rotation of its own.
    #[inline]
    pub fn force(&self, c: &Touch, xi: &mut f64, h: f64) -> ContactForce {
        let (tx, ty) = (-c.ny, c.nx);
        let vn = c.dvx * c.nx + c.dvy * c.ny;
        let vt = c.dvx * tx + c.dvy * ty + c.spin;
        let normal = self.normal(c.overlap, vn);
        let mut coulomb = 0.0;
        let t = self.tangential;
        if t.mu > 0.0 {
            if t.stiffness > 0.0 {
                *xi += vt * h;
            }
            let trial = -t.stiffness * *xi - t.damping * vt;
            let limit = t.mu * normal.abs();
            coulomb = trial;
            if trial.abs() > limit {
                let scale = limit / trial.abs();
                coulomb = trial * scale;
                if t.stiffness > 0.0 {
                    let lag = t.damping * vt / t.stiffness;
                    *xi = scale * (*xi + lag) - lag;
                }
            }
        }
        let tangential = coulomb - self.shear_damping * vt;
        ContactForce {
            normal,
            vn,
            vt,
            ax: normal * c.nx + tangential * tx,
            ay: normal * c.ny + tangential * ty,
            tangential,
            coulomb,
        }
    }
}

/// Angular acceleration of a disk of radius `r` from a tangential acceleration `a_t` at
/// lever arm `lever`: τ/I = m a_t l / (½ m r²).
#[inline]
pub fn spin_up(a_t: f64, lever: f64, r: f64) -> f64 {
    2.0 * a_t * lever / (r * r)
}
