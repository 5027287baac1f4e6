//! The statistics of the figures: weighted least-squares fits with their covariance
//! (Fig. 4's v against γ, linear and exponential), and the parametric bootstrap of where a
//! series peaks (Fig. 2's resonance), with the deterministic Gaussian deviates it draws.
//!
//! The fits solve the normal equations with nalgebra: p = (XᵀWX)⁻¹ XᵀWy with W = 1/σ², and
//! report that inverse as the covariance of p (not rescaled by χ²/dof: the error bars are
//! taken as known, docs/model.md §5).

use nalgebra::{Matrix2, Vector2};
use serde::Serialize;

/// A fitted two-parameter model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    /// Linear: intercept a, slope b (y = a + b x). Exponential: amplitude A, rate c
    /// (y = A exp(-c x)).
    pub p: [f64; 2],
    /// Standard errors, the square roots of the covariance's diagonal.
    pub err: [f64; 2],
    /// Covariance of `p`, (JᵀWJ)⁻¹ at the optimum (J the model's Jacobian, W = 1/σ²).
    pub covariance: [[f64; 2]; 2],
    pub chi2: f64,
    pub dof: usize,
}

impl Fit {
    pub fn linear_at(&self, x: f64) -> f64 {
        self.p[0] + self.p[1] * x
    }

    pub fn exponential_at(&self, x: f64) -> f64 {
        self.p[0] * (-self.p[1] * x).exp()
    }

    fn new(p: Vector2<f64>, covariance: Matrix2<f64>, chi2: f64, n: usize) -> Fit {
        Fit {
            p: [p[0], p[1]],
            err: [covariance[(0, 0)].sqrt(), covariance[(1, 1)].sqrt()],
            covariance: [
                [covariance[(0, 0)], covariance[(0, 1)]],
                [covariance[(1, 0)], covariance[(1, 1)]],
            ],
            chi2,
            dof: n - 2,
        }
    }
}

/// JᵀWJ and JᵀWr summed over the points, for the Jacobian rows `jacobian(i)` and the
/// residuals `residual(i)`.
fn normal_equations(
    n: usize,
    sigma: &[f64],
    jacobian: impl Fn(usize) -> Vector2<f64>,
    residual: impl Fn(usize) -> f64,
) -> (Matrix2<f64>, Vector2<f64>) {
    let (mut m, mut g) = (Matrix2::zeros(), Vector2::zeros());
    for i in 0..n {
        let (j, w) = (jacobian(i), 1.0 / (sigma[i] * sigma[i]));
        m += w * j * j.transpose();
        g += w * residual(i) * j;
    }
    (m, g)
}

/// Weighted least squares of y = a + b x; `sigma` the error bars (all > 0). None with fewer
/// than two points or a singular design (all x equal).
pub fn fit_linear(x: &[f64], y: &[f64], sigma: &[f64]) -> Option<Fit> {
    let n = x.len();
    if n < 2 || y.len() != n || sigma.len() != n || sigma.iter().any(|&s| s.is_nan() || s <= 0.0) {
        return None;
    }
    let (m, g) = normal_equations(n, sigma, |i| Vector2::new(1.0, x[i]), |i| y[i]);
    let covariance = m.try_inverse()?;
    let p = covariance * g;
    if !(p[0].is_finite() && p[1].is_finite()) {
        return None;
    }
    let chi2 = (0..n)
        .map(|i| ((y[i] - p[0] - p[1] * x[i]) / sigma[i]).powi(2))
        .sum();
    Some(Fit::new(p, covariance, chi2, n))
}

/// Weighted least squares of y = A exp(-c x) on y itself (not on ln y): started from the
/// weighted fit of ln y, then Gauss–Newton with step halving.
pub fn fit_exponential(x: &[f64], y: &[f64], sigma: &[f64]) -> Option<Fit> {
    let n = x.len();
    if n < 2 || y.iter().any(|&v| v.is_nan() || v <= 0.0) {
        return None;
    }
    // ln y has error σ/y.
    let ln_y: Vec<f64> = y.iter().map(|v| v.ln()).collect();
    let ln_sigma: Vec<f64> = y.iter().zip(sigma).map(|(v, s)| s / v).collect();
    let start = fit_linear(x, &ln_y, &ln_sigma)?;
    let mut p = Vector2::new(start.p[0].exp(), -start.p[1]);
    let chi2 = |p: &Vector2<f64>| -> f64 {
        (0..n)
            .map(|i| ((y[i] - p[0] * (-p[1] * x[i]).exp()) / sigma[i]).powi(2))
            .sum()
    };
    let normal = |p: &Vector2<f64>| {
        normal_equations(
            n,
            sigma,
            |i| {
                let e = (-p[1] * x[i]).exp();
                Vector2::new(e, -p[0] * x[i] * e)
            },
            |i| y[i] - p[0] * (-p[1] * x[i]).exp(),
        )
    };
    let mut current = chi2(&p);
    for _ in 0..200 {
        let (m, g) = normal(&p);
        let Some(step) = m.try_inverse().map(|inverse| inverse * g) else {
            break;
        };
        let mut scale = 1.0;
        let mut improved = false;
        while scale > 1e-6 {
            let trial = p + scale * step;
            let c = chi2(&trial);
            if c <= current {
                let change = (current - c).abs();
                p = trial;
                current = c;
                improved = change > 1e-15 * (1.0 + current);
                break;
            }
            scale *= 0.5;
        }
        if !improved {
            break;
        }
    }
    let covariance = normal(&p).0.try_inverse()?;
    Some(Fit::new(p, covariance, current, n))
}

/// Where a series peaks, with its uncertainty (see [`peak`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Peak {
    /// x of the largest mean.
    pub x_at_max: f64,
    /// The largest mean and its error bar.
    pub max: f64,
    pub max_error: Option<f64>,
    /// Mean and standard deviation of the x of the maximum over the redraws.
    pub redrawn_argmax_mean: f64,
    pub redrawn_argmax_sd: f64,
    /// The share of redraws whose maximum is where the means' is.
    pub share_agreeing: f64,
}

/// The position of the maximum of a series of points (x, mean, error), with its
/// uncertainty: the argmax of the means, and over `draws` redraws of every point from
/// N(mean, error²) (a parametric bootstrap) the mean and standard deviation of the argmax
/// and the share of draws that agree with it. None for no points.
pub fn peak(points: &[(f64, f64, Option<f64>)], draws: usize, seed: u64) -> Option<Peak> {
    let argmax = |ys: &[f64]| -> usize {
        ys.iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i)
            .unwrap_or(0)
    };
    if points.is_empty() {
        return None;
    }
    let ys: Vec<f64> = points.iter().map(|p| p.1).collect();
    let best = argmax(&ys);
    let mut rng = Gauss::new(seed);
    let mut xs = Vec::with_capacity(draws);
    let mut agree = 0usize;
    for _ in 0..draws {
        let drawn: Vec<f64> = points
            .iter()
            .map(|p| p.1 + p.2.unwrap_or(0.0) * rng.next_deviate())
            .collect();
        let k = argmax(&drawn);
        agree += usize::from(k == best);
        xs.push(points[k].0);
    }
    let n = xs.len().max(1) as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    Some(Peak {
        x_at_max: points[best].0,
        max: points[best].1,
        max_error: points[best].2,
        redrawn_argmax_mean: mean,
        redrawn_argmax_sd: sd,
        share_agreeing: agree as f64 / n,
    })
}

/// Standard normal deviates: SplitMix64 and Box–Muller, deterministic for a seed.
#[derive(Debug, Clone)]
pub struct Gauss {
    state: u64,
    spare: Option<f64>,
}

impl Gauss {
    pub fn new(seed: u64) -> Gauss {
        Gauss {
            state: seed,
            spare: None,
        }
    }

    /// Uniform in (0, 1): SplitMix64's next output, 53 bits.
    pub fn uniform(&mut self) -> f64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// The next standard normal deviate (Box–Muller, both of each pair used).
    pub fn next_deviate(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let (u, v) = (self.uniform(), self.uniform());
        let r = (-2.0 * u.ln()).sqrt();
        let t = std::f64::consts::TAU * v;
        self.spare = Some(r * t.sin());
        r * t.cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_fit_of_exact_data_is_exact_with_textbook_errors() {
        let x = [0.0, 1.0, 2.0, 3.0, 4.0];
        let y: Vec<f64> = x.iter().map(|x| 2.5 - 0.75 * x).collect();
        let s = [0.1; 5];
        let f = fit_linear(&x, &y, &s).unwrap();
        assert!((f.p[0] - 2.5).abs() < 1e-12 && (f.p[1] + 0.75).abs() < 1e-12);
        assert!(f.chi2 < 1e-20 && f.dof == 3);
        // σ_b = σ / sqrt(Σ (x - x̄)²) = 0.1 / sqrt(10); σ_a = σ sqrt(Σx² / (n Σ(x - x̄)²)).
        assert!((f.err[1] - 0.1 / 10f64.sqrt()).abs() < 1e-12);
        assert!((f.err[0] - 0.1 * (30.0f64 / 50.0).sqrt()).abs() < 1e-12);
        // cov(a, b) = -σ² x̄ / Σ(x - x̄)² = -0.01 · 2 / 10.
        assert!((f.covariance[0][1] + 0.002).abs() < 1e-15);
        assert_eq!(f.covariance[0][1], f.covariance[1][0]);
        assert!(fit_linear(&[1.0], &[1.0], &[1.0]).is_none());
        assert!(fit_linear(&[1.0, 1.0], &[1.0, 2.0], &[1.0, 1.0]).is_none());
        assert!(fit_linear(&[1.0, 2.0], &[1.0, 2.0], &[0.0, 1.0]).is_none());
    }

    #[test]
    fn exponential_fit_of_exact_data_is_exact() {
        let x: Vec<f64> = (1..=15).map(|k| 100.0 * k as f64).collect();
        let y: Vec<f64> = x.iter().map(|x| 1.7 * (-4.0e-4 * x).exp()).collect();
        // Errors that are not proportional to y, so the log start is not already the answer.
        let s: Vec<f64> = x.iter().map(|x| 0.01 + 1e-5 * x).collect();
        let f = fit_exponential(&x, &y, &s).unwrap();
        assert!((f.p[0] - 1.7).abs() < 1e-9, "{:?}", f);
        assert!((f.p[1] - 4.0e-4).abs() < 1e-12, "{:?}", f);
        assert!(f.chi2 < 1e-15);
        assert!(f.err[0] > 0.0 && f.err[1] > 0.0);
        // A larger amplitude goes with a faster decay through the data: correlated.
        assert!(f.covariance[0][1] > 0.0);
        // Noisy data: Gauss–Newton lowers χ² below the log-linear start.
        let noisy: Vec<f64> = y
            .iter()
            .enumerate()
            .map(|(i, v)| v + if i % 2 == 0 { 0.02 } else { -0.02 })
            .collect();
        let f = fit_exponential(&x, &noisy, &s).unwrap();
        let ln: Vec<f64> = noisy.iter().map(|v| v.ln()).collect();
        let ls: Vec<f64> = noisy.iter().zip(&s).map(|(v, s)| s / v).collect();
        let start = fit_linear(&x, &ln, &ls).unwrap();
        let chi2_start: f64 = (0..x.len())
            .map(|i| ((noisy[i] - start.p[0].exp() * (start.p[1] * x[i]).exp()) / s[i]).powi(2))
            .sum();
        assert!(f.chi2 <= chi2_start);
        assert!(fit_exponential(&x, &vec![-1.0; x.len()], &s).is_none());
    }

    #[test]
    fn the_peak_and_its_spread() {
        let pts: Vec<(f64, f64, Option<f64>)> =
            [(20.0, 1.0), (40.0, 5.0), (60.0, 9.0), (80.0, 4.0)]
                .iter()
                .map(|&(x, y)| (x, y, Some(0.01)))
                .collect();
        let p = peak(&pts, 500, 1).unwrap();
        assert_eq!(p.x_at_max, 60.0);
        assert_eq!(p.share_agreeing, 1.0);
        // Two equal maxima within error: the draws split between them.
        let mut tied = pts.clone();
        tied[1].1 = 9.0;
        tied.iter_mut().for_each(|p| p.2 = Some(1.0));
        let p = peak(&tied, 2000, 1).unwrap();
        assert!(p.share_agreeing > 0.35 && p.share_agreeing < 0.65, "{p:?}");
        assert!((p.redrawn_argmax_mean - 50.0).abs() < 3.0);
        assert!(peak(&[], 10, 1).is_none());
    }

    #[test]
    fn gaussian_deviates_have_unit_variance() {
        let mut g = Gauss::new(7);
        let v: Vec<f64> = (0..20000).map(|_| g.next_deviate()).collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64;
        assert!(m.abs() < 0.03 && (var - 1.0).abs() < 0.05, "{m} {var}");
    }
}
