//! Where a step's time goes, phase by phase: with the `phase-timers` feature each phase of a
//! rebuild and each sweep adds its wall time to a process-wide counter, and
//! [`report`] lists the means (`cargo run --release -p sim-node --features phase-timers
//! --example profile_step -- 10000 2000 verlet special threads=2`). Without the feature
//! every call is empty and inlines away, so the engine pays nothing for it. The figures are
//! wall time on a shared host: compare runs interleaved, never runs made at different times.

/// The phases timed.
#[derive(Debug, Clone, Copy)]
pub enum Phase {
    /// The grid's counting sort.
    Grid,
    /// Reordering every per-particle array by the new cell order.
    Permute,
    /// The neighbour list.
    List,
    /// The sweep's chunk cuts and heads.
    Strips,
    /// The boundary candidates.
    Candidates,
    /// The whole rebuild (the five above).
    Rebuild,
    /// A step's sweep after a rebuild.
    SweepAfterRebuild,
    /// A step's sweep without one.
    Sweep,
    /// Of every sweep, each drift ahead of a block (a block or a little more of particles)
    /// ...
    BlockDrift,
    /// ... each block's pair kernel ...
    BlockPairs,
    /// ... and each block's final pass: how the sweep's time splits between its passes
    /// (what grows from N = 10⁴ to 10⁶, see docs/architecture.md, "Performance").
    BlockFinal,
    /// Of a sweep on two threads, thread 0's (the caller's) time in each of its three
    /// pieces of work: the even chunk (with the strip's drift), the odd chunk, the even
    /// chunk's head ...
    Thread0Even,
    Thread0Odd,
    Thread0Head,
    /// ... and in its two waits for the other thread.
    Thread0Wait,
    /// The same for thread 1 (and every further thread).
    Thread1Even,
    Thread1Odd,
    Thread1Head,
    Thread1Wait,
}

#[cfg(feature = "phase-timers")]
const PHASES: &[(Phase, &str)] = &[
    (Phase::Grid, "grid"),
    (Phase::Permute, "permutation"),
    (Phase::List, "list"),
    (Phase::Strips, "cuts and heads"),
    (Phase::Candidates, "boundary candidates"),
    (Phase::Rebuild, "rebuild in all"),
    (Phase::SweepAfterRebuild, "sweep after a rebuild"),
    (Phase::Sweep, "sweep, no rebuild"),
    (Phase::BlockDrift, "block: drift ahead"),
    (Phase::BlockPairs, "block: pair kernel"),
    (Phase::BlockFinal, "block: final pass"),
    (Phase::Thread0Even, "thread 0 even chunk"),
    (Phase::Thread0Odd, "thread 0 odd chunk"),
    (Phase::Thread0Head, "thread 0 head"),
    (Phase::Thread0Wait, "thread 0 waiting"),
    (Phase::Thread1Even, "thread 1+ even chunk"),
    (Phase::Thread1Odd, "thread 1+ odd chunk"),
    (Phase::Thread1Head, "thread 1+ head"),
    (Phase::Thread1Wait, "thread 1+ waiting"),
];

// Every phase has its row (the counters are indexed by `phase as usize`).
#[cfg(feature = "phase-timers")]
const _: () = assert!(PHASES.len() == Phase::Thread1Wait as usize + 1);

#[cfg(feature = "phase-timers")]
mod on {
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::time::Instant;

    const PHASES: usize = super::PHASES.len();
    static NANOS: [AtomicU64; PHASES] = [const { AtomicU64::new(0) }; PHASES];
    static COUNT: [AtomicU64; PHASES] = [const { AtomicU64::new(0) }; PHASES];

    /// A running clock.
    #[derive(Debug)]
    pub struct Clock(Instant);

    pub fn start() -> Clock {
        Clock(Instant::now())
    }

    pub fn stop(clock: Clock, phase: super::Phase) {
        let k = phase as usize;
        NANOS[k].fetch_add(clock.0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        COUNT[k].fetch_add(1, Ordering::Relaxed);
    }

    impl Clock {
        /// Books the time since the clock started (or last lapped) to `phase` and runs on.
        pub fn lap(&mut self, phase: super::Phase) {
            let now = Instant::now();
            stop(Clock(self.0), phase);
            self.0 = now;
        }
    }

    pub fn means() -> Vec<(&'static str, f64, u64)> {
        super::PHASES
            .iter()
            .map(|&(p, name)| {
                let k = p as usize;
                let n = COUNT[k].load(Ordering::Relaxed);
                let ns = NANOS[k].load(Ordering::Relaxed);
                (name, ns as f64 / n.max(1) as f64 / 1e3, n)
            })
            .collect()
    }
}

#[cfg(not(feature = "phase-timers"))]
mod on {
    /// Nothing (the `phase-timers` feature is off).
    #[derive(Debug)]
    pub struct Clock;

    #[inline(always)]
    pub fn start() -> Clock {
        Clock
    }

    #[inline(always)]
    pub fn stop(_: Clock, _: super::Phase) {}

    impl Clock {
        #[inline(always)]
        pub fn lap(&mut self, _: super::Phase) {}
    }

    #[cfg_attr(not(feature = "internals"), allow(dead_code))]
    pub fn means() -> Vec<(&'static str, f64, u64)> {
        Vec::new()
    }
}

pub use on::{start, stop};

/// Mean µs per call and calls of every phase so far (empty without the feature).
#[cfg_attr(not(feature = "internals"), allow(dead_code))]
pub fn means() -> Vec<(&'static str, f64, u64)> {
    on::means()
}

/// The means as lines of text, or a note that the feature is off.
#[cfg_attr(not(feature = "internals"), allow(dead_code))]
pub fn report() -> String {
    let means = means();
    if means.is_empty() {
        return "phase timers off (build with --features phase-timers)".into();
    }
    means
        .iter()
        .map(|(name, us, n)| format!("{name:>22}: {us:9.2} µs × {n}"))
        .collect::<Vec<_>>()
        .join("\n")
}

#[cfg(test)]
mod tests {
    /// With the feature, a timed phase is counted; without it nothing is.
    #[test]
    fn a_timed_phase_is_counted_only_with_the_feature() {
        let before = super::means();
        super::stop(super::start(), super::Phase::Strips);
        let after = super::means();
        if cfg!(feature = "phase-timers") {
            let count = |m: &[(&str, f64, u64)]| {
                m.iter()
                    .find(|e| e.0 == "cuts and heads")
                    .expect("listed")
                    .2
            };
            assert_eq!(count(&after), count(&before) + 1);
        } else {
            assert!(after.is_empty());
        }
    }
}
