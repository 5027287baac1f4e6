//! The study's pure helpers: a collision read off a sampled trajectory, the bisection of a
//! stability edge, the step ladder, the median of repeated timings, and the choice of the
//! fastest setting that reaches an accuracy level. No engine here, so all of it is tested
//! in microseconds.

/// One sample of a two-body (or body-wall) collision: time, gap (distance minus the contact
/// distance; negative while touching) and the normal relative velocity (negative approaching).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollisionSample {
    pub t: f64,
    pub gap: f64,
    pub normal_velocity: f64,
}

/// Restitution e = −v_n(after)/v_n(before) and contact time t_c of one collision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Collision {
    pub restitution: f64,
    pub contact_time: f64,
}

/// Reads one collision from `samples` (in time order): the first sample is before the
/// contact, the last after it, with constant velocities there (no gravity, no other
/// contact). The times the gap changes sign are interpolated linearly between the samples
/// that bracket them, so t_c is resolved far below one step (the error left is the
/// integrator's). `None` if the samples hold no complete contact, or more than one.
pub fn collision_from_samples(samples: &[CollisionSample]) -> Option<Collision> {
    let first = samples.first()?;
    let last = samples.last()?;
    if first.gap < 0.0 || last.gap < 0.0 || first.normal_velocity >= 0.0 {
        return None;
    }
    let crossing =
        |a: &CollisionSample, b: &CollisionSample| a.t + (b.t - a.t) * a.gap / (a.gap - b.gap);
    let (mut enter, mut leave) = (None, None);
    for w in samples.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        if a.gap >= 0.0 && b.gap < 0.0 {
            if enter.is_some() {
                return None;
            }
            enter = Some(crossing(a, b));
        } else if a.gap < 0.0 && b.gap >= 0.0 {
            leave = Some(crossing(a, b));
        }
    }
    let (enter, leave) = (enter?, leave?);
    Some(Collision {
        restitution: -last.normal_velocity / first.normal_velocity,
        contact_time: leave - enter,
    })
}

/// The largest `x` in [`lo`, `hi`] for which `stable(x)` holds, by bisection in log x until
/// hi/lo ≤ `ratio`: `stable(lo)` is taken as true and `stable(hi)` as false (the caller has
/// checked both). Returns (largest stable, smallest unstable) found. Assumes one edge in the
/// interval; a non-monotone `stable` gives one of its edges.
pub fn bisect_edge(
    mut lo: f64,
    mut hi: f64,
    ratio: f64,
    mut stable: impl FnMut(f64) -> bool,
) -> (f64, f64) {
    assert!(
        lo > 0.0 && hi > lo && ratio > 1.0,
        "bisect_edge({lo}, {hi}, {ratio})"
    );
    while hi / lo > ratio {
        let mid = (lo * hi).sqrt();
        if stable(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (lo, hi)
}

/// Brackets the stability edge around `start`: multiplies by `factor` upwards while stable
/// (at most `max_factor` above `start`), or divides downwards while unstable. Returns
/// (stable, unstable) neighbours, or `None` if no edge lies within the search.
pub fn bracket_edge(
    start: f64,
    factor: f64,
    max_factor: f64,
    mut stable: impl FnMut(f64) -> bool,
) -> Option<(f64, f64)> {
    let (mut a, mut b) = (start, start);
    if stable(start) {
        while b < start * max_factor {
            a = b;
            b *= factor;
            if !stable(b) {
                return Some((a, b));
            }
        }
        None
    } else {
        while a > start / max_factor {
            b = a;
            a /= factor;
            if stable(a) {
                return Some((a, b));
            }
        }
        None
    }
}

/// Steps per cycle of the ladder: the bound's minimum times `factors` (1 is the bound
/// itself, 16 the finest), merged with the paper's `paper` values; a value within 15 % of
/// a paper value gives way to it. Sorted ascending.
pub fn ladder(min_steps: u64, factors: &[u64], paper: &[u64]) -> Vec<u64> {
    let mut out: Vec<u64> = paper.to_vec();
    for &f in factors {
        let s = min_steps * f;
        if !paper
            .iter()
            .any(|&p| (s as f64 / p as f64 - 1.0).abs() < 0.15)
        {
            out.push(s);
        }
    }
    out.sort_unstable();
    out.dedup();
    out
}

/// Median of a few values (the mean of the middle two for an even count).
pub fn median(values: &[f64]) -> f64 {
    assert!(!values.is_empty(), "median of nothing");
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Seconds per step from (steps per cycle, seconds per cycle) points: the median of their
/// ratios, robust to the few points a busy machine slows down.
pub fn per_step_cost(points: &[(u64, f64)]) -> f64 {
    let ratios: Vec<f64> = points.iter().map(|(s, t)| t / *s as f64).collect();
    median(&ratios)
}

/// One point of a work-precision curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkPoint {
    pub steps_per_cycle: u64,
    /// Wall seconds per simulated cycle.
    pub cost: f64,
    /// The error (≥ 0) against which levels are compared.
    pub error: f64,
}

/// The cheapest point from which on every costlier point also has error ≤ `level`, so that
/// an error that crosses zero by chance at one coarse step does not count as accuracy.
/// `None` if even the costliest point misses the level.
pub fn fastest_reaching(points: &[WorkPoint], level: f64) -> Option<WorkPoint> {
    let mut sorted = points.to_vec();
    sorted.sort_by(|a, b| a.cost.total_cmp(&b.cost));
    let mut best = None;
    for p in sorted.iter().rev() {
        if p.error.is_finite() && p.error <= level {
            best = Some(*p);
        } else {
            break;
        }
    }
    best
}

/// Mean of seed means with the error of the mean from the per-seed standard errors
/// (independent seeds): (mean, error). `None` if no seed measured it.
pub fn pool(values: &[(f64, Option<f64>)]) -> Option<(f64, Option<f64>)> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().map(|v| v.0).sum::<f64>() / n;
    let err = values
        .iter()
        .map(|v| v.1.map(|e| e * e))
        .sum::<Option<f64>>()
        .map(|s| s.sqrt() / n);
    Some((mean, err))
}

/// Consecutive pairs of per-cycle values merged into 2-cycle blocks (the mean of the values
/// present; an odd last cycle stays alone; a pair with none stays absent).
pub fn pair_blocks(values: &[Option<f64>]) -> Vec<Option<f64>> {
    values
        .chunks(2)
        .map(|c| {
            let present: Vec<f64> = c.iter().flatten().copied().collect();
            (!present.is_empty()).then(|| present.iter().sum::<f64>() / present.len() as f64)
        })
        .collect()
}

/// Inverse-variance weighted mean and its error; `None` if any value lacks a positive error.
pub fn weighted_mean(values: &[(f64, Option<f64>)]) -> Option<(f64, Option<f64>)> {
    if values.is_empty() {
        return None;
    }
    let mut sw = 0.0;
    let mut swx = 0.0;
    for &(x, e) in values {
        let e = e.filter(|e| *e > 0.0 && e.is_finite())?;
        let w = 1.0 / (e * e);
        sw += w;
        swx += w * x;
    }
    Some((swx / sw, Some(1.0 / sw.sqrt())))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A damped pair contact sampled every `h`: ballistic approach at −v0, the analytic
    /// δ(t) = −(v0/ω) e^{−γt} sin(ωt) while touching, ballistic separation after.
    fn analytic_samples(h: f64, offset: f64) -> (Vec<CollisionSample>, f64, f64) {
        let (y, g, v0) = (5e6f64, 500.0f64, 0.2f64);
        let w = (2.0 * y - g * g).sqrt();
        let tc = std::f64::consts::PI / w;
        let e = (-g * tc).exp();
        let t_in = 1e-4 + offset;
        let mut out = Vec::new();
        let mut t = 0.0;
        while t < t_in + tc + 2e-4 {
            let (gap, v) = if t < t_in {
                (v0 * (t_in - t), -v0)
            } else if t < t_in + tc {
                let s = t - t_in;
                let d = -(v0 / w) * (-g * s).exp() * (w * s).sin();
                let dv = -(v0 / w) * (-g * s).exp() * (w * (w * s).cos() - g * (w * s).sin());
                (d, dv)
            } else {
                (e * v0 * (t - t_in - tc), e * v0)
            };
            out.push(CollisionSample {
                t,
                gap,
                normal_velocity: v,
            });
            t += h;
        }
        (out, e, tc)
    }

    #[test]
    fn collision_of_the_exact_trajectory_matches_the_analytic_values() {
        for offset in [0.0, 1.3e-6, 3.7e-6] {
            let (s, e, tc) = analytic_samples(5e-6, offset);
            let c = collision_from_samples(&s).unwrap();
            assert!((c.restitution - e).abs() < 1e-12, "{c:?} vs e = {e}");
            // Linear interpolation of a smooth gap: far below one step of 5 µs.
            assert!((c.contact_time - tc).abs() < 2e-8, "{c:?} vs t_c = {tc}");
        }
    }

    #[test]
    fn collision_needs_one_complete_contact() {
        let (s, _, _) = analytic_samples(5e-6, 0.0);
        let half = s.len() / 2;
        assert_eq!(collision_from_samples(&s[..half]), None, "ends in contact");
        assert_eq!(collision_from_samples(&[]), None);
        let mut twice = s.clone();
        let shift = s.last().unwrap().t + 5e-6;
        twice.extend(s.iter().map(|p| CollisionSample {
            t: p.t + shift,
            ..*p
        }));
        assert_eq!(collision_from_samples(&twice), None, "two contacts");
    }

    #[test]
    fn bisection_finds_the_edge_within_the_ratio() {
        let edge = 3.3e-5;
        let mut calls = 0;
        let (lo, hi) = bisect_edge(1e-5, 1.6e-4, 1.01, |x| {
            calls += 1;
            x <= edge
        });
        assert!(lo <= edge && hi > edge && hi / lo <= 1.01, "{lo} {hi}");
        assert!(calls <= 9, "{calls} evaluations");
    }

    #[test]
    fn bracketing_goes_up_or_down_from_the_start() {
        let edge = 3.0;
        assert_eq!(
            bracket_edge(1.0, 2.0, 64.0, |x| x <= edge),
            Some((2.0, 4.0))
        );
        assert_eq!(
            bracket_edge(10.0, 2.0, 64.0, |x| x <= edge),
            Some((2.5, 5.0))
        );
        assert_eq!(bracket_edge(1.0, 2.0, 8.0, |_| true), None);
        assert_eq!(bracket_edge(1.0, 2.0, 8.0, |_| false), None);
    }

    #[test]
    fn ladder_merges_the_paper_values() {
        assert_eq!(
            ladder(1033, &[1, 2, 4, 8, 16], &[2000, 4000, 6000]),
            vec![1033, 2000, 4000, 6000, 8264, 16528]
        );
        assert_eq!(
            ladder(194, &[1, 2, 4, 8, 16], &[2000, 4000, 6000]),
            vec![194, 388, 776, 1552, 2000, 3104, 4000, 6000]
        );
    }

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
    }

    #[test]
    fn fastest_setting_must_hold_for_every_finer_one() {
        let p = |s: u64, cost: f64, error: f64| WorkPoint {
            steps_per_cycle: s,
            cost,
            error,
        };
        // The coarsest point hits the level by a chance zero crossing; it does not count.
        let points = [
            p(100, 1.0, 0.0),
            p(200, 2.0, 0.3),
            p(400, 4.0, 0.05),
            p(800, 8.0, 0.01),
        ];
        assert_eq!(fastest_reaching(&points, 0.1).unwrap().steps_per_cycle, 400);
        assert_eq!(
            fastest_reaching(&points, 0.01).unwrap().steps_per_cycle,
            800
        );
        assert_eq!(fastest_reaching(&points, 0.001), None);
        assert_eq!(fastest_reaching(&points, 1.0).unwrap().steps_per_cycle, 100);
    }

    #[test]
    fn cost_per_step_ignores_a_slowed_point() {
        let points = [(1000, 0.010), (2000, 0.020), (4000, 0.080), (8000, 0.080)];
        assert!((per_step_cost(&points) - 1e-5).abs() < 1e-12);
    }

    #[test]
    fn two_cycle_blocks() {
        let v = [Some(1.0), Some(3.0), None, Some(4.0), None, None, Some(5.0)];
        assert_eq!(pair_blocks(&v), vec![Some(2.0), Some(4.0), None, Some(5.0)]);
    }

    #[test]
    fn weighted_mean_favours_the_sharper_value() {
        let (m, e) = weighted_mean(&[(1.0, Some(1.0)), (2.0, Some(0.5))]).unwrap();
        assert!((m - 1.8).abs() < 1e-12);
        assert!((e.unwrap() - (0.8f64).sqrt() / 2.0).abs() < 1e-12);
        assert_eq!(weighted_mean(&[(1.0, None)]), None);
    }

    #[test]
    fn pooled_seeds() {
        let (m, e) = pool(&[(1.0, Some(0.3)), (3.0, Some(0.4))]).unwrap();
        assert_eq!(m, 2.0);
        assert!((e.unwrap() - 0.25).abs() < 1e-15);
        assert_eq!(pool(&[(1.0, None), (2.0, Some(0.1))]).unwrap().1, None);
    }
}
