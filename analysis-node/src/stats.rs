//! Error bars from per-cycle blocks.
//!
//! Samples within one drive cycle are strongly correlated (the bed moves through the same
//! phases every cycle), so the error bar of a time average is taken from the scatter of the
//! per-cycle means (blocks), not from the scatter of the samples.

use serde::{Deserialize, Serialize};

/// A mean over blocks and its standard error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanWithError {
    pub mean: f64,
    /// Sample standard deviation of the block values (n - 1 in the denominator) divided by
    /// sqrt(n). `None` with fewer than two blocks, where no scatter can be measured.
    pub stderr: Option<f64>,
    /// Number of blocks that entered the mean.
    pub blocks: usize,
}

impl MeanWithError {
    /// Mean and standard error of the present values; `None` if there are none.
    ///
    /// Absent values (a cycle in which no particle visited the region) are skipped rather
    /// than counted as zero, which would bias the mean towards zero.
    pub fn of_blocks(values: impl IntoIterator<Item = Option<f64>>) -> Option<MeanWithError> {
        // Welford's update: one pass and no cancellation when the scatter is small
        // compared with the mean (v1 in mm/s with a scatter of µm/s, say).
        let mut n = 0usize;
        let mut mean = 0.0;
        let mut sum_sq = 0.0;
        for v in values.into_iter().flatten() {
            n += 1;
            let delta = v - mean;
            mean += delta / n as f64;
            sum_sq += delta * (v - mean);
        }
        if n == 0 {
            return None;
        }
        // Rounding can leave a tiny negative sum of squares; clamp it without hiding a NaN.
        let sum_sq = if sum_sq < 0.0 { 0.0 } else { sum_sq };
        let stderr = (n >= 2).then(|| (sum_sq / (n - 1) as f64 / n as f64).sqrt());
        Some(MeanWithError {
            mean,
            stderr,
            blocks: n,
        })
    }

    /// The same quantity in other units (e.g. m/s to mm/s).
    pub fn scaled(self, factor: f64) -> MeanWithError {
        MeanWithError {
            mean: self.mean * factor,
            stderr: self.stderr.map(|s| s * factor.abs()),
            blocks: self.blocks,
        }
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
    }

    #[test]
    fn one_block_has_no_stderr_and_none_has_no_mean() {
        let m = MeanWithError::of_blocks([Some(7.0)]).unwrap();
        assert_eq!((m.mean, m.stderr), (7.0, None));
        assert!(MeanWithError::of_blocks([None, None]).is_none());
        assert!(MeanWithError::of_blocks(std::iter::empty()).is_none());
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
}
