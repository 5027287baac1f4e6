//! Error bars of time averages: per-cycle blocks and a blocking analysis over them.
//!
//! Samples within one drive cycle are strongly correlated (the bed moves through the same
//! phases every cycle), so a time average is first taken per cycle (a block). Successive
//! cycles are correlated too: at Γ ≈ 5 the bed's flights alternate from one cycle to the
//! next (period doubling, lag-1 autocorrelation of v1 about −0.94 at 30 Hz), so the scatter
//! of single cycles overstates the error of the mean several times, and a slow drift would
//! understate it. [`Blocking`] therefore pair-averages the per-cycle series again and again
//! (Flyvbjerg & Petersen, J. Chem. Phys. 91, 461 (1989)) and reports the standard error at
//! the first block length from which on it stops changing within its own uncertainty
//! (docs/model.md §5; the rule is [`Blocking::estimate`]).

use serde::{Deserialize, Serialize};

/// A mean and its standard error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanWithError {
    pub mean: f64,
    /// Standard error of `mean`. `None` with fewer than two values, where no scatter can be
    /// measured.
    pub stderr: Option<f64>,
    /// Number of values (cycles) that entered the mean.
    pub blocks: usize,
    /// Values per block at which the error was taken (1: the scatter of single values).
    pub block_len: usize,
    /// Whether the blocking analysis found its plateau; `false`: too few values for the
    /// error to settle, and the error is that of the longest blocks of which there are
    /// still [`FALLBACK_MIN_BLOCKS`].
    pub converged: bool,
}

impl MeanWithError {
    /// Mean and standard error of the present values, from their scatter alone (each value
    /// taken as independent); `None` if there are none.
    ///
    /// Absent values (a cycle in which no particle visited the region) are skipped rather
    /// than counted as zero, which would bias the mean towards zero.
    pub fn of_blocks(values: impl IntoIterator<Item = Option<f64>>) -> Option<MeanWithError> {
        let mut level = Level::default();
        for v in values.into_iter().flatten() {
            level.add(v);
        }
        (level.n > 0).then(|| MeanWithError {
            mean: level.mean,
            stderr: level.stderr(),
            blocks: level.n as usize,
            block_len: 1,
            converged: true,
        })
    }

    /// Mean of the present values and its standard error from a blocking analysis
    /// ([`Blocking::estimate`]); `None` if there are none.
    pub fn blocking(values: impl IntoIterator<Item = Option<f64>>) -> Option<MeanWithError> {
        let mut b = Blocking::new();
        for v in values.into_iter().flatten() {
            b.push(v);
        }
        b.estimate()
    }

    /// The same quantity in other units (e.g. m/s to mm/s).
    pub fn scaled(self, factor: f64) -> MeanWithError {
        MeanWithError {
            mean: self.mean * factor,
            stderr: self.stderr.map(|s| s * factor.abs()),
            ..self
        }
    }
}

/// |mean| / stderr at and above which a difference is called significant.
pub const SIGNIFICANCE_SIGMA: f64 = 3.0;

/// How many standard errors a mean lies from zero, and whether that is significant
/// (|mean| ≥ [`SIGNIFICANCE_SIGMA`] σ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Significance {
    pub sigmas: f64,
    pub significant: bool,
}

impl Significance {
    /// `None` without an error bar; an error bar of zero makes any non-zero mean
    /// significant (infinitely many σ) and zero not.
    pub fn of(mean: f64, stderr: Option<f64>) -> Option<Significance> {
        let stderr = stderr?;
        if !(mean.is_finite() && stderr.is_finite()) {
            return None;
        }
        let sigmas = if stderr > 0.0 {
            mean.abs() / stderr
        } else if mean == 0.0 {
            0.0
        } else {
            f64::INFINITY
        };
        Some(Significance {
            sigmas,
            significant: sigmas >= SIGNIFICANCE_SIGMA,
        })
    }
}

impl std::fmt::Display for Significance {
    /// `significant (4.1σ)` / `not significant (0.8σ)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let word = if self.significant {
            "significant"
        } else {
            "not significant"
        };
        if self.sigmas.is_finite() {
            write!(f, "{word} ({:.1}σ)", self.sigmas)
        } else {
            write!(f, "{word} (no scatter)")
        }
    }
}

/// Welford's running mean and sum of squares of one blocking level: one pass and no
/// cancellation when the scatter is small next to the mean (v1 in mm/s scattering by µm/s).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
struct Level {
    n: u64,
    mean: f64,
    sum_sq: f64,
    /// The first of a pair waiting for its partner, to be averaged into the next level.
    pending: Option<f64>,
}

impl Level {
    fn add(&mut self, v: f64) {
        self.n += 1;
        let delta = v - self.mean;
        self.mean += delta / self.n as f64;
        self.sum_sq += delta * (v - self.mean);
    }

    /// Standard error of the mean of this level's values taken as independent.
    fn stderr(&self) -> Option<f64> {
        // Rounding can leave a tiny negative sum of squares; clamp it without hiding a NaN.
        let sum_sq = if self.sum_sq < 0.0 { 0.0 } else { self.sum_sq };
        (self.n >= 2).then(|| (sum_sq / (self.n - 1) as f64 / self.n as f64).sqrt())
    }
}

/// Blocks a level must have for its error to be compared with the level below it: with
/// fewer, the error's own uncertainty (≥ 41 %) is too large to show a plateau.
pub const PLATEAU_MIN_BLOCKS: u64 = 4;
/// How many of its own uncertainties a longer level may differ by and still agree: with
/// one, some of the ten or so longer levels of a long run would disagree by chance alone.
pub const PLATEAU_SIGMAS: f64 = 3.0;
/// Blocks a level must have to serve as the fallback when no plateau is found.
pub const FALLBACK_MIN_BLOCKS: u64 = 8;

/// One level of a blocking analysis: the series averaged in blocks of `block_len`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockLevel {
    pub block_len: u64,
    /// Complete blocks at this length.
    pub blocks: u64,
    /// Standard error of the mean from the scatter of these blocks.
    pub stderr: f64,
    /// The uncertainty of `stderr` itself, stderr / sqrt(2 (blocks − 1)).
    pub stderr_uncertainty: f64,
}

/// A streaming blocking analysis: O(log n) memory and work per value, so a run that goes on
/// for hours keeps its running error bars at no growing cost.
///
/// Level 0 holds the values; every two consecutive values of level k, averaged, are one
/// value of level k + 1. The mean is that of all values (level 0); the error is taken
/// from the level [`Blocking::estimate`] picks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Blocking {
    levels: Vec<Level>,
}

impl Default for Blocking {
    fn default() -> Self {
        Blocking::new()
    }
}

/// 2^64 values fill 64 levels: the level list never grows past its first allocation.
const MAX_LEVELS: usize = 64;

impl Blocking {
    pub fn new() -> Blocking {
        Blocking {
            levels: Vec::with_capacity(MAX_LEVELS),
        }
    }

    /// Forgets every value (keeps the allocation).
    pub fn clear(&mut self) {
        self.levels.clear();
    }

    pub fn push(&mut self, value: f64) {
        let mut v = value;
        let mut k = 0;
        while k < MAX_LEVELS {
            if k == self.levels.len() {
                self.levels.push(Level::default());
            }
            let level = &mut self.levels[k];
            level.add(v);
            match level.pending.take() {
                None => {
                    level.pending = Some(v);
                    return;
                }
                Some(first) => {
                    v = 0.5 * (first + v);
                    k += 1;
                }
            }
        }
    }

    /// Number of values pushed.
    pub fn len(&self) -> u64 {
        self.levels.first().map_or(0, |l| l.n)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Mean of all values pushed.
    pub fn mean(&self) -> Option<f64> {
        self.levels.first().filter(|l| l.n > 0).map(|l| l.mean)
    }

    /// The levels with at least two blocks, from single values upwards.
    pub fn levels(&self) -> impl Iterator<Item = BlockLevel> + '_ {
        self.levels.iter().enumerate().filter_map(|(k, l)| {
            let stderr = l.stderr()?;
            Some(BlockLevel {
                block_len: 1 << k,
                blocks: l.n,
                stderr,
                stderr_uncertainty: stderr / (2.0 * (l.n - 1) as f64).sqrt(),
            })
        })
    }

    /// The mean and its error. The rule: the error is that of the first level k that agrees
    /// with every longer level j of at least [`PLATEAU_MIN_BLOCKS`] blocks (there must be
    /// one) within [`PLATEAU_SIGMAS`] of the spread that level would have if s(k) were the
    /// plateau, |s(j) − s(k)| ≤ 3 s(k) / sqrt(2 (blocks(j) − 1)). Comparing with every longer level, not just the next,
    /// keeps a pattern that only longer blocks cancel (flights alternating in pairs of
    /// cycles) from passing for a plateau.
    /// Positive correlations make s grow with the block length and negative ones (the
    /// alternating flights) make it fall; either way it levels off once blocks are longer
    /// than the correlation time. Without such a level (too few values), the error is s of
    /// the longest blocks of which there are at least [`FALLBACK_MIN_BLOCKS`] (of single
    /// values if there are fewer), the level closest to the plateau from either side, and
    /// `converged` is false.
    pub fn estimate(&self) -> Option<MeanWithError> {
        let mean = self.mean()?;
        let blocks = self.len() as usize;
        let levels: Vec<BlockLevel> = self.levels().collect();
        let Some(first) = levels.first().copied() else {
            return Some(MeanWithError {
                mean,
                stderr: None,
                blocks,
                block_len: 1,
                converged: false,
            });
        };
        let comparable = levels
            .iter()
            .take_while(|l| l.blocks >= PLATEAU_MIN_BLOCKS)
            .count();
        let plateau = (0..comparable.saturating_sub(1))
            .find(|&k| {
                levels[k + 1..comparable].iter().all(|l| {
                    // The spread level j would have if s(k) were the plateau.
                    let spread = levels[k].stderr / (2.0 * (l.blocks - 1) as f64).sqrt();
                    (l.stderr - levels[k].stderr).abs() <= PLATEAU_SIGMAS * spread
                })
            })
            .map(|k| levels[k]);
        let (chosen, converged) = match plateau {
            Some(level) => (level, true),
            None => (
                levels
                    .iter()
                    .rev()
                    .find(|l| l.blocks >= FALLBACK_MIN_BLOCKS)
                    .copied()
                    .unwrap_or(first),
                false,
            ),
        };
        Some(MeanWithError {
            mean,
            stderr: Some(chosen.stderr),
            blocks,
            block_len: chosen.block_len as usize,
            converged,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_blocks_give_known_mean_and_stderr() {
        // 1, 2, 3, 4: mean 2.5, sample variance 5/3, stderr sqrt(5/3 / 4).
        let m = MeanWithError::of_blocks([1.0, 2.0, 3.0, 4.0].map(Some)).unwrap();
        assert_eq!(m.blocks, 4);
        assert!((m.mean - 2.5).abs() < 1e-15);
        assert!((m.stderr.unwrap() - (5.0f64 / 12.0).sqrt()).abs() < 1e-15);
    }

    #[test]
    fn equal_blocks_have_zero_stderr() {
        let m = MeanWithError::of_blocks([3.0; 5].map(Some)).unwrap();
        assert_eq!(m.mean, 3.0);
        assert_eq!(m.stderr, Some(0.0));
        let m = MeanWithError::blocking([3.0; 40].map(Some)).unwrap();
        assert_eq!((m.mean, m.stderr, m.block_len), (3.0, Some(0.0), 1));
    }

    #[test]
    fn one_block_has_no_stderr_and_none_has_no_mean() {
        let m = MeanWithError::of_blocks([Some(7.0)]).unwrap();
        assert_eq!((m.mean, m.stderr), (7.0, None));
        assert!(MeanWithError::of_blocks([None, None]).is_none());
        assert!(MeanWithError::of_blocks(std::iter::empty()).is_none());
        let m = MeanWithError::blocking([Some(7.0)]).unwrap();
        assert_eq!((m.mean, m.stderr), (7.0, None));
        assert!(MeanWithError::blocking([None]).is_none());
    }

    #[test]
    fn absent_blocks_are_skipped_not_zero() {
        let m = MeanWithError::of_blocks([Some(2.0), None, Some(4.0)]).unwrap();
        assert_eq!(m.blocks, 2);
        assert_eq!(m.mean, 3.0);
        assert!((m.stderr.unwrap() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn scaling_keeps_the_stderr_positive() {
        let m = MeanWithError::of_blocks([1.0, 3.0].map(Some))
            .unwrap()
            .scaled(-1000.0);
        assert_eq!(m.mean, -2000.0);
        assert!((m.stderr.unwrap() - 1000.0).abs() < 1e-9);
    }

    #[test]
    fn levels_are_pair_averages() {
        let mut b = Blocking::new();
        for v in [1.0, 3.0, 5.0, 7.0, 9.0] {
            b.push(v);
        }
        assert_eq!(b.len(), 5);
        assert_eq!(b.mean(), Some(5.0));
        let levels: Vec<BlockLevel> = b.levels().collect();
        // Level 1 holds (2, 6): mean 4, variance 8, stderr sqrt(8 / 2) = 2.
        assert_eq!(levels.len(), 2);
        assert_eq!((levels[1].block_len, levels[1].blocks), (2, 2));
        assert!((levels[1].stderr - 2.0).abs() < 1e-12);
        // Too few values for a plateau, and no level of 8 blocks: single values.
        let e = b.estimate().unwrap();
        assert!(!e.converged);
        assert_eq!(e.block_len, 1);
        assert!((e.stderr.unwrap() - levels[0].stderr).abs() < 1e-15);
    }

    #[test]
    fn significance_is_measured_against_one_threshold() {
        let s = Significance::of(4.1, Some(1.0)).unwrap();
        assert!(s.significant);
        assert_eq!(s.to_string(), "significant (4.1σ)");
        let s = Significance::of(-0.8, Some(1.0)).unwrap();
        assert_eq!(s.to_string(), "not significant (0.8σ)");
        assert!(
            Significance::of(SIGNIFICANCE_SIGMA, Some(1.0))
                .unwrap()
                .significant
        );
        assert!(Significance::of(1.0, None).is_none());
        assert!(Significance::of(f64::NAN, Some(1.0)).is_none());
        assert!(Significance::of(2.0, Some(0.0)).unwrap().significant);
        assert!(!Significance::of(0.0, Some(0.0)).unwrap().significant);
    }

    /// splitmix64 and Box–Muller: a deterministic normal sequence, no dependency.
    struct Normal(u64);

    impl Normal {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9e3779b97f4a7c15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d049bb133111eb);
            z ^= z >> 31;
            ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }

        fn next(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    const N: usize = 1 << 16;
    const SEEDS: [u64; 6] = [1, 2, 3, 5, 8, 13];
    /// The blocking error must fall within this fraction of the exact one; for every series
    /// below the naive error misses it by a factor of more than three.
    const TOLERANCE: f64 = 0.2;

    /// Stationary AR(1) with unit variance: x_t = ρ x_{t−1} + sqrt(1 − ρ²) ε_t.
    fn ar1(rho: f64, seed: u64) -> Vec<f64> {
        let mut g = Normal(seed);
        let mut x = g.next();
        let scale = (1.0 - rho * rho).sqrt();
        (0..N)
            .map(|_| {
                let v = x;
                x = rho * x + scale * g.next();
                v
            })
            .collect()
    }

    /// Exact standard error of the mean of n values of a unit-variance AR(1):
    /// Var = (1/n²) [n + 2 Σ_{k=1}^{n−1} (n − k) ρ^k].
    fn ar1_true_stderr(rho: f64, n: usize) -> f64 {
        let mut sum = n as f64;
        let mut rk = 1.0;
        for k in 1..n {
            rk *= rho;
            sum += 2.0 * (n - k) as f64 * rk;
        }
        (sum / (n as f64 * n as f64)).sqrt()
    }

    fn check(name: &str, series: &[f64], truth: f64) {
        let est = MeanWithError::blocking(series.iter().copied().map(Some)).unwrap();
        let naive = MeanWithError::of_blocks(series.iter().copied().map(Some)).unwrap();
        let ratio = est.stderr.unwrap() / truth;
        let naive_ratio = naive.stderr.unwrap() / truth;
        assert!(
            (ratio - 1.0).abs() < TOLERANCE,
            "{name}: blocking error {} against the exact {truth} (ratio {ratio:.3}, blocks of {})",
            est.stderr.unwrap(),
            est.block_len
        );
        assert!(est.converged, "{name}: {est:?}");
        assert!(
            (naive_ratio - 1.0).abs() > TOLERANCE,
            "{name}: the naive error would pass too ({naive_ratio:.3})"
        );
    }

    #[test]
    fn blocking_finds_the_true_error_of_positively_correlated_series() {
        let truth = ar1_true_stderr(0.9, N);
        for seed in SEEDS {
            check(
                &format!("AR(1) ρ = +0.9, seed {seed}"),
                &ar1(0.9, seed),
                truth,
            );
        }
    }

    #[test]
    fn blocking_finds_the_true_error_of_anticorrelated_series() {
        let truth = ar1_true_stderr(-0.9, N);
        for seed in SEEDS {
            check(
                &format!("AR(1) ρ = −0.9, seed {seed}"),
                &ar1(-0.9, seed),
                truth,
            );
        }
    }

    #[test]
    fn blocking_sees_through_a_period_two_alternation() {
        // x_t = a (−1)^t + ε_t: over an even count the alternation sums to zero exactly, so
        // the mean's error is that of the noise alone, σ/√n; single values scatter by
        // sqrt(a² + σ²).
        let (a, sigma) = (3.0, 1.0);
        let truth = sigma / (N as f64).sqrt();
        for seed in SEEDS {
            let mut g = Normal(seed);
            let series: Vec<f64> = (0..N)
                .map(|t| if t.is_multiple_of(2) { a } else { -a } + sigma * g.next())
                .collect();
            check(&format!("period 2, seed {seed}"), &series, truth);
        }
    }

    #[test]
    fn a_pattern_that_only_longer_blocks_cancel_is_no_plateau() {
        // +a, +a, −a, −a, ...: pairs do not cancel it, blocks of four do. Over a multiple of
        // four values the pattern sums to zero: the error is that of the noise alone.
        let (a, sigma) = (3.0, 1.0);
        let n: usize = 1 << 12;
        for seed in SEEDS {
            let mut g = Normal(seed);
            let series: Vec<f64> = (0..n)
                .map(|t| if (t / 2).is_multiple_of(2) { a } else { -a } + sigma * g.next())
                .collect();
            let est = MeanWithError::blocking(series.iter().copied().map(Some)).unwrap();
            let ratio = est.stderr.unwrap() * (n as f64).sqrt() / sigma;
            assert!(est.block_len >= 4, "seed {seed}: {est:?}");
            assert!((ratio - 1.0).abs() < TOLERANCE, "seed {seed}: {ratio}");
        }
    }

    #[test]
    fn a_short_anticorrelated_series_is_not_given_the_naive_error() {
        // 200 cycles, as a run of scenes/fig2.toml: whether or not a plateau shows, the
        // error must come from blocks, not from the alternating single values.
        for seed in SEEDS {
            let series = &ar1(-0.9, seed)[..200];
            let est = MeanWithError::blocking(series.iter().copied().map(Some)).unwrap();
            let naive = MeanWithError::of_blocks(series.iter().copied().map(Some)).unwrap();
            let truth = ar1_true_stderr(-0.9, 200);
            let ratio = est.stderr.unwrap() / truth;
            assert!(est.block_len >= 2, "seed {seed}: {est:?}");
            assert!(
                est.stderr.unwrap() < naive.stderr.unwrap() / 2.0 && (0.5..2.0).contains(&ratio),
                "seed {seed}: {est:?} against the exact {truth}"
            );
        }
    }

    #[test]
    fn streaming_levels_match_batch_pair_averages() {
        let series = ar1(0.5, 99);
        let mut b = Blocking::new();
        series.iter().for_each(|v| b.push(*v));
        let mut level: Vec<f64> = series.clone();
        for got in b.levels() {
            let m = MeanWithError::of_blocks(level.iter().copied().map(Some)).unwrap();
            assert_eq!(got.blocks as usize, level.len());
            assert!((got.stderr - m.stderr.unwrap()).abs() <= 1e-12 * m.stderr.unwrap());
            level = level.chunks_exact(2).map(|p| 0.5 * (p[0] + p[1])).collect();
        }
    }
}
