//! The vibrating bottom: z0(x, t) = A(x) sin φ(t), A(x) = A0 [1 - B cos(2πx/L)].
//!
//! φ is accumulated (φ += 2πf dt every step) rather than recomputed as 2πft, so that a new f
//! continues from the current phase and the plate never jumps. A new A0 or B waits for the
//! next zero of sin φ, where z0 = 0 for any amplitude: the plate position stays continuous
//! (its velocity changes there, by design).

use std::f64::consts::{PI, TAU};

#[derive(Debug, Clone, PartialEq)]
pub struct Plate {
    /// φ, accumulated, rad.
    pub phase: f64,
    /// f, Hz.
    pub frequency: f64,
    /// A0, m.
    pub amplitude: f64,
    /// B.
    pub modulation: f64,
    /// A0 and B waiting for the next zero of sin φ.
    pub pending: Option<(f64, f64)>,
    /// Incremented by every change that took effect.
    pub revision: u64,
}

/// What the per-particle kernel needs of the plate at one instant; computed once per step.
#[derive(Debug, Clone, Copy)]
pub struct PlateNow {
    pub sin_phase: f64,
    /// 2πf cos φ: the plate velocity is A(x) times this.
    pub omega_cos_phase: f64,
    pub amplitude: f64,
    pub modulation: f64,
    /// 2π / L.
    pub wave_number: f64,
    /// Highest point the plate can reach now, m: particles above it plus a contact
    /// distance skip the cosine.
    pub max_height: f64,
}

impl Plate {
    pub fn new(frequency: f64, amplitude: f64, modulation: f64, phase: f64) -> Plate {
        Plate {
            phase,
            frequency,
            amplitude,
            modulation,
            pending: None,
            revision: 0,
        }
    }

    /// Advances φ by one step of `dt` and applies a pending amplitude at a zero of sin φ.
    #[inline]
    pub fn advance(&mut self, dt: f64) {
        let before = self.phase;
        self.phase += TAU * self.frequency * dt;
        if let Some((a, b)) = self.pending {
            if (self.phase / PI).floor() > (before / PI).floor() {
                self.amplitude = a;
                self.modulation = b;
                self.pending = None;
                self.revision += 1;
            }
        }
    }

    /// Steps from now until a pending change would apply at the current frequency: the
    /// same float accumulation as [`Plate::advance`], so the answer is exact.
    pub fn steps_to_next_zero(&self, dt: f64) -> u64 {
        let start = (self.phase / PI).floor();
        let mut phase = self.phase;
        let mut k = 0u64;
        loop {
            phase += TAU * self.frequency * dt;
            k += 1;
            if (phase / PI).floor() > start {
                return k;
            }
        }
    }

    /// The highest the plate can reach with the current drive or the pending one, m:
    /// A(x) ≤ A0 (1 + |B|) and sin φ ≤ 1.
    pub fn top(&self) -> f64 {
        let top = |a: f64, b: f64| a.abs() * (1.0 + b.abs());
        let now = top(self.amplitude, self.modulation);
        match self.pending {
            Some((a, b)) => now.max(top(a, b)),
            None => now,
        }
    }

    pub fn now(&self, width: f64) -> PlateNow {
        let (s, c) = self.phase.sin_cos();
        PlateNow {
            sin_phase: s,
            omega_cos_phase: TAU * self.frequency * c,
            amplitude: self.amplitude,
            modulation: self.modulation,
            wave_number: TAU / width,
            max_height: (self.amplitude * (1.0 + self.modulation) * s).max(0.0),
        }
    }

    /// Completed cycles ⌊φ / 2π⌋ (0 before the first full cycle).
    pub fn cycle(&self) -> u64 {
        (self.phase / TAU).floor().max(0.0) as u64
    }
}

impl PlateNow {
    /// A(x) at `x`.
    #[inline(always)]
    pub fn local_amplitude(&self, x: f64) -> f64 {
        if self.modulation == 0.0 {
            self.amplitude
        } else {
            self.amplitude * (1.0 - self.modulation * (self.wave_number * x).cos())
        }
    }

    /// ∂z0/∂x at `x`: A0 B (2π/L) sin(2πx/L) sin φ, the slope of the plate that its contact
    /// force ignores (docs/model.md §2) and the energy ledger books (§5).
    #[inline]
    pub fn local_slope(&self, x: f64) -> f64 {
        if self.modulation == 0.0 {
            0.0
        } else {
            self.slope_from_cos(x, (self.wave_number * x).cos())
        }
    }

    /// [`PlateNow::local_slope`] from cos(2πx/L), which [`PlateNow::local_amplitude`]
    /// computes anyway: sin(2πx/L) = ±√((1 − cos)(1 + cos)), positive where x mod L < L/2.
    /// One square root instead of a second call of the sine; off by a few ulps of the
    /// largest slope at most, where the slope is nearly zero.
    #[inline(always)]
    pub fn slope_from_cos(&self, x: f64, cos: f64) -> f64 {
        let turns = x * self.wave_number * (0.5 / PI);
        let rising = turns - turns.floor() < 0.5;
        let sin = ((1.0 - cos) * (1.0 + cos)).max(0.0).sqrt();
        let sin = if rising { sin } else { -sin };
        self.amplitude * self.modulation * self.wave_number * sin * self.sin_phase
    }

    /// A(x) and ∂z0/∂x at `x`, with one cosine: the same A(x) as
    /// [`PlateNow::local_amplitude`], bit for bit.
    #[inline(always)]
    pub fn local_amplitude_and_slope(&self, x: f64) -> (f64, f64) {
        if self.modulation == 0.0 {
            (self.amplitude, 0.0)
        } else {
            let cos = (self.wave_number * x).cos();
            (
                self.amplitude * (1.0 - self.modulation * cos),
                self.slope_from_cos(x, cos),
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pending_amplitude_applies_at_zero_of_sine() {
        let mut p = Plate::new(50.0, 1e-3, 0.0, 0.3);
        p.pending = Some((2e-3, 0.5));
        let dt = 1e-5;
        let k = p.steps_to_next_zero(dt);
        for _ in 0..k - 1 {
            p.advance(dt);
            assert!(p.pending.is_some());
        }
        p.advance(dt);
        assert!(p.pending.is_none());
        assert_eq!((p.amplitude, p.modulation, p.revision), (2e-3, 0.5, 1));
        // The plate height is continuous: at the switch sin φ ≈ 0 within one step.
        assert!(p.phase.sin().abs() < TAU * 50.0 * dt);
    }

    #[test]
    fn the_slope_is_the_derivative_of_the_height() {
        let now = Plate::new(50.0, 5e-4, 0.5, 1.1).now(0.02);
        let height = |x: f64| now.local_amplitude(x) * now.sin_phase;
        for x in [0.0, 0.003, 0.01, 0.017] {
            let e = 1e-7;
            let numeric = (height(x + e) - height(x - e)) / (2.0 * e);
            assert!((now.local_slope(x) - numeric).abs() < 1e-7, "x = {x}");
        }
        // Either side of every zero of sin(2πx/L), and outside [0, L) (a disk pressed into a
        // wall): the square root's sign.
        for x in [-1e-4, 1e-4, 0.0099, 0.0101, 0.0199, 0.0201] {
            let exact = 5e-4 * 0.5 * now.wave_number * (now.wave_number * x).sin() * now.sin_phase;
            let (a, slope) = now.local_amplitude_and_slope(x);
            assert!(
                (slope - exact).abs() < 1e-12,
                "x = {x}: {slope} against {exact}"
            );
            assert_eq!(a, now.local_amplitude(x));
        }
        let flat = Plate::new(50.0, 5e-4, 0.0, 1.1).now(0.02);
        assert_eq!(flat.local_slope(0.003), 0.0);
    }
}
