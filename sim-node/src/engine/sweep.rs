//! The step's threading choreography: how the bed is cut into strips of two chunks per
//! thread, and how one sweep over them runs as a single fork-join with waits between
//! neighbouring threads only (see [`Crew::sweep`]). The physics is in the passes; this
//! module only decides who runs which of them on which particles, and when.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use crossbeam::utils::CachePadded;

use super::boundary::{BoundaryCandidates, BoundaryLaw};
use super::contact::{PairKernel, PairLaw};
use super::grid::CellGrid;
use super::integrate::{
    GearCorrect, GearPredict, GearRaw, HalfStepRing, PassReport, RingRaw, StepConsts, VerletDrift,
    VerletKick, VerletRaw,
};
use super::neighbours::NeighbourList;
use super::par::{PhaseMarks, Pool};
use super::particles::ParticlesRaw;
use super::phase_timers::{self, Phase};
use super::plate::PlateNow;

/// The step's cut of the particles (in list order) into chunks.
#[derive(Clone, Debug, Default)]
pub(super) struct Strips {
    /// Chunk k is particles `bounds[k]..bounds[k + 1]`, whole cell columns; thread t owns
    /// chunks 2t and 2t + 1. One chunk when running on one thread.
    pub(super) bounds: Vec<usize>,
    /// `bounds[k]..heads[k]`: the particles of chunk k that pairs listed under an earlier
    /// chunk (or, for chunk 0, across the periodic seam) write to. An even chunk's head is
    /// finished only after phase B.
    pub(super) heads: Vec<usize>,
    /// Largest j − i over the listed pairs (seam pairs aside): the pairs of particle i read
    /// and write particles up to i + lead.
    pub(super) lead: usize,
}

impl Strips {
    /// Cuts the bed into 2·threads chunks of whole cell columns (one chunk if the box has
    /// too few columns) with about equal work: equal numbers of particles for the list
    /// build (`pair_start` None; it sets the list build's columns, `col_bounds`, too), or, given the new
    /// list's `start`, equal particles + 1.5 × pairs for the step's sweep (a pair costs
    /// the pair kernel about 1.5 times what a particle costs the drift and the kick; with
    /// equal particle counts alone, `perf` found the calling thread spinning in the fork-join for
    /// 6.9 % of a two-thread run's samples, later in a run).
    pub(super) fn split(
        &mut self,
        n: usize,
        threads: usize,
        grid: &CellGrid,
        col_bounds: &mut Vec<usize>,
        pair_start: Option<&[u32]>,
    ) {
        let chunks = 2 * threads;
        let bounds = &mut self.bounds;
        bounds.clear();
        // A fork-join costs microseconds (a whole time slice if a worker is descheduled):
        // below a few hundred particles per chunk one thread is faster.
        if threads == 1 || grid.cols < chunks || n < MIN_PER_CHUNK * chunks {
            bounds.extend([0, n]);
            col_bounds.clear();
            col_bounds.extend([0, grid.cols]);
            return;
        }
        // Work before particle index i (a column's first particle), in half-particles.
        let work = |i: usize| match pair_start {
            Some(start) => 2 * i + 3 * start[i] as usize,
            None => i,
        };
        let total = work(n);
        let mut cols = vec![0usize];
        for k in 1..chunks {
            let target = k * total / chunks;
            let prev = *cols.last().expect("starts with 0");
            // First column starting at or after the target, leaving a column per chunk.
            let mut c = prev + 1;
            while c < grid.cols - (chunks - k) && work(grid.column_start(c)) < target {
                c += 1;
            }
            cols.push(c);
        }
        cols.push(grid.cols);
        bounds.extend(cols.iter().map(|&c| grid.column_start(c)));
        if pair_start.is_none() {
            col_bounds.clear();
            col_bounds.extend(cols.iter().step_by(2));
        }
    }

    /// Heads and lead of the list just built. One branch-free pass over the pairs finds the
    /// lead (the longest forward reach j − i) and the furthest partner across the periodic
    /// seam (j < i: into column 0, i.e. chunk 0); then only the last `lead` particles of
    /// each chunk can reach the next one, and only their pairs are looked at for its head.
    /// (A loop over particles with a branch per pair had mispredicted on nearly every
    /// particle: a few partners each, their number irregular.)
    pub(super) fn mark_heads(&mut self, list: &NeighbourList) {
        let b = &self.bounds;
        let chunks = b.len() - 1;
        self.heads.clear();
        self.heads.extend_from_slice(&b[..chunks]);
        let (mut lead, mut seam) = (0u32, 0u32);
        for (&i, &j) in list.owners().iter().zip(list.partners()) {
            lead = lead.max(j.saturating_sub(i));
            seam = seam.max(if j < i { j + 1 } else { 0 });
        }
        let lead = lead as usize;
        debug_assert!(seam as usize <= b[1]);
        self.heads[0] = self.heads[0].max(seam as usize);
        for k in 0..chunks - 1 {
            let end = b[k + 1];
            let from = b[k].max(end.saturating_sub(lead));
            let (lo, hi) = (list.start()[from] as usize, list.start()[end] as usize);
            for (&i, &j) in list.owners()[lo..hi].iter().zip(&list.partners()[lo..hi]) {
                let j = j as usize;
                if j >= end {
                    debug_assert!(j > i as usize && k + 2 <= chunks && j < b[k + 2]);
                    self.heads[k + 1] = self.heads[k + 1].max(j + 1);
                }
            }
        }
        self.lead = lead;
    }
}

/// The final pass of the integrator, with its arrays.
#[derive(Clone, Copy)]
pub(super) enum Pass<'a> {
    Verlet(VerletRaw<'a>, VerletDrift, VerletKick),
    Gear(GearRaw<'a>, GearPredict, GearCorrect),
}

/// Fewest particles per chunk for which the step uses more than one thread.
const MIN_PER_CHUNK: usize = 512;

/// Particles of a block: the pair kernel's and the final pass's unit of work. 8 KB per
/// array, so a block's data waits in L2 (not L1, as with the 256 of before) between its
/// passes, yet 1024 is faster: against 256, medians of per-round ratios over 5 rounds, N =
/// 10⁶ Verlet 0.91, Gear 0.78; 10⁵ 0.97, 0.85; 10⁴ 0.97, 0.96; two threads at 10⁴ 0.98, 0.97
/// (2048 about as fast, 128 and 64 slower). Part of it is the per-block work spread over
/// more particles (6 % fewer instructions at 10⁴); the rest, at large N, a memory effect
/// that the drift and kick alone on ten arrays do not show (`benches/stream_passes.c
/// -DBLOCK=`: the same at either size).
pub(super) const BLOCK: usize = 1024;

/// The passes of one step over raw views of the state.
///
/// Safety of its methods: the caller guarantees that no two threads touch the same
/// particle at once: the ranges given to concurrent calls are the strips of [`Strips`]
/// (pairs of chunk k reach chunk k + 1 only), and a phase that reaches into a neighbour's
/// strip waits for the neighbour's phase that touches the same particles (see
/// [`Crew::sweep`]).
#[derive(Clone)]
pub(super) struct Sweep<'a> {
    pub(super) p: ParticlesRaw<'a>,
    pub(super) pass: Pass<'a>,
    pub(super) list: &'a NeighbourList,
    pub(super) law: &'a PairLaw,
    pub(super) boundary: &'a BoundaryLaw,
    pub(super) plate: PlateNow,
    pub(super) kernel: PairKernel,
    pub(super) consts: StepConsts,
    pub(super) near: &'a BoundaryCandidates,
    pub(super) lead: usize,
    /// The threads' rings of half-step velocities, for [`Sweep::on_ring`] (set by
    /// [`Crew::sweep`]).
    pub(super) rings: &'a [RingRaw<'a>],
}

impl<'a> Sweep<'a> {
    /// This sweep for thread t, whose strip starts at `base`, which keeps the half-step
    /// velocities of its particles from `from` on in its ring (Verlet; as it is for Gear,
    /// or if t has no ring).
    fn on_ring(&self, t: usize, from: usize, base: usize) -> Self {
        let mut s = self.clone();
        if let (Pass::Verlet(v, ..), Some(&ring)) = (&mut s.pass, self.rings.get(t)) {
            *v = v.with_ring(ring, from, base);
        }
        s
    }

    /// Drift or predict particles `lo..hi` (Verlet's in pieces whose half-step
    /// velocities are contiguous, see [`VerletRaw::piece`]).
    ///
    /// # Safety
    /// No other thread touches particles `lo..hi` meanwhile (see [`Sweep`]).
    unsafe fn drift(&self, lo: usize, hi: usize) {
        let (p, h, w) = (&self.p, self.consts.h, self.consts.width);
        match &self.pass {
            Pass::Verlet(v, drift, _) => {
                let mut a = lo;
                while a < hi {
                    let (b, piece) = v.piece(a, hi);
                    // SAFETY: a..b is within lo..hi, the caller's.
                    unsafe { drift(&piece, p, h, w, a, b) };
                    a = b;
                }
            }
            // SAFETY: the caller's promise.
            Pass::Gear(g, predict, _) => unsafe { predict(g, p, h, w, lo, hi) },
        };
    }

    /// The final pass (boundaries, gravity, update) on particles `lo..hi`.
    ///
    /// # Safety
    /// No other thread touches particles `lo..hi` meanwhile (see [`Sweep`]).
    unsafe fn finish(&self, lo: usize, hi: usize) -> PassReport {
        if lo >= hi {
            return PassReport::CLEAN;
        }
        let (p, b, plate, k, list) = (&self.p, self.boundary, &self.plate, &self.consts, self.list);
        match &self.pass {
            Pass::Verlet(v, _, kick) => {
                let mut report = PassReport::CLEAN;
                let mut a = lo;
                while a < hi {
                    let (e, piece) = v.piece(a, hi);
                    let near = self.near.within(a, e);
                    // SAFETY: a..e is within lo..hi, the caller's.
                    let r = unsafe { kick(&piece, p, b, plate, k, list, near, a, e) };
                    report = report.and(r);
                    a = e;
                }
                report
            }
            Pass::Gear(g, _, correct) => {
                let near = self.near.within(lo, hi);
                // SAFETY: the caller's promise.
                unsafe { correct(g, p, b, plate, k, list, near, lo, hi) }
            }
        }
    }

    /// Pair forces of the pairs listed under `lo..hi` and the final pass on
    /// `max(lo, head)..hi`, block by block, drifting ahead of them from `*drifted` up to
    /// `drift_end` (pairs under i touch particles up to i + lead, which must have been
    /// drifted, and had their accelerations cleared, first).
    ///
    /// # Safety
    /// No other thread touches, meanwhile, particles `lo..drift_end` nor those that the
    /// pairs listed under `lo..hi` reach (see [`Sweep`]).
    unsafe fn sweep(
        &self,
        lo: usize,
        hi: usize,
        head: usize,
        drifted: &mut usize,
        drift_end: usize,
    ) -> PassReport {
        let mut report = PassReport::CLEAN;
        let mut s = lo;
        while s < hi {
            let e = (s + BLOCK).min(hi);
            let need = (e + self.lead + 1).min(drift_end);
            let mut clock = phase_timers::start();
            if *drifted < need {
                // At least a block, but no further ahead than the pairs need: what is
                // drifted waits in cache for its kick (drifting whole blocks ahead instead,
                // which would keep the ring's ranges from straddling its end, cost 2-8 %).
                let to = need.max((*drifted + BLOCK).min(drift_end));
                // SAFETY: within `lo..drift_end`, the caller's.
                unsafe { self.drift(*drifted, to) };
                *drifted = to;
                clock.lap(Phase::BlockDrift);
            }
            // SAFETY: the caller's strips (see `Sweep`).
            unsafe { (self.kernel)(self.law, self.list, &self.p, s, e) };
            clock.lap(Phase::BlockPairs);
            // A particle's ring slot must still hold its half-step velocity at its kick:
            // the drift ahead may not have come round to it (see `HalfStepRing::slots_for`).
            if let Pass::Verlet(v, ..) = &self.pass {
                assert!(
                    *drifted <= s.max(head) + v.ring_slots(),
                    "half-step ring overrun"
                );
            }
            // SAFETY: within `lo..hi`, the caller's.
            report = report.and(unsafe { self.finish(s.max(head), e) });
            phase_timers::stop(clock, Phase::BlockFinal);
            s = e;
        }
        report
    }
}

/// One thread's [`PassReport`] of a multi-threaded sweep, for the caller. Relaxed
/// accesses suffice: the pool's join orders the worker's store before the caller's load.
#[derive(Debug)]
struct ThreadReport {
    finite: AtomicBool,
    far: AtomicBool,
    /// The bits of `PassReport::moved`.
    moved: AtomicU64,
}

impl Default for ThreadReport {
    fn default() -> Self {
        ThreadReport {
            finite: AtomicBool::new(true),
            far: AtomicBool::new(false),
            moved: AtomicU64::new(0),
        }
    }
}

impl ThreadReport {
    fn set(&self, r: PassReport) {
        self.finite.store(r.finite, Ordering::Relaxed);
        self.far.store(r.far, Ordering::Relaxed);
        self.moved.store(r.moved.to_bits(), Ordering::Relaxed);
    }

    fn get(&self) -> PassReport {
        PassReport {
            finite: self.finite.load(Ordering::Relaxed),
            far: self.far.load(Ordering::Relaxed),
            moved: f64::from_bits(self.moved.load(Ordering::Relaxed)),
        }
    }
}

/// The threads that share the step and what they coordinate with: the pool, each
/// thread's phase marks and report, and each thread's ring of half-step velocities.
pub(super) struct Crew {
    pub(super) pool: Pool,
    /// Per-thread results of a step (a particle will be too far from the list build;
    /// finiteness), each in its own cache lines: side by side, the two threads' stores
    /// would move one line between the cores every sweep.
    reports: Vec<CachePadded<ThreadReport>>,
    /// Each thread's phases A and B of the current multi-threaded sweep, done.
    phase_a: PhaseMarks,
    phase_b: PhaseMarks,
    /// Sweeps so far: the epoch a multi-threaded sweep's phase marks carry.
    sweeps: u64,
}

/// Each thread's ring of Verlet half-step velocities (see [`VerletRaw`]).
pub(super) struct Rings {
    pub(super) rings: Vec<HalfStepRing>,
    /// Storage for a sweep's views of the rings, empty between sweeps: kept so that a
    /// step allocates nothing (a view borrows its ring, so none outlives the sweep).
    spare: Vec<RingRaw<'static>>,
}

/// Raw views of the rings for one sweep.
pub(super) struct RingViews<'a> {
    pub(super) views: Vec<RingRaw<'a>>,
    /// Whether any ring has slots (else the sweep keeps the half-step velocities in the
    /// whole arrays).
    pub(super) any: bool,
}

impl Rings {
    pub(super) fn new(threads: usize) -> Rings {
        let threads = threads.max(1);
        Rings {
            rings: vec![HalfStepRing::default(); threads],
            spare: Vec::with_capacity(threads),
        }
    }

    /// Sizes each thread's ring for the strips' lengths and lead (a no-op but after a
    /// build that changed them) and takes views of them; none unless `wanted`.
    pub(super) fn views(&mut self, strips: &Strips, wanted: bool) -> RingViews<'_> {
        // The recycled storage, emptied, for views of this sweep's lifetime (collecting an
        // empty vector into one of the same layout keeps its allocation).
        let mut views: Vec<RingRaw<'_>> = std::mem::take(&mut self.spare)
            .into_iter()
            .map(|_| unreachable!("kept empty"))
            .collect();
        let b = &strips.bounds;
        let tn = (b.len() / 2).max(1);
        let mut any = false;
        if wanted {
            for (t, ring) in self.rings.iter_mut().enumerate().take(tn) {
                let len = b[(2 * t + 2).min(b.len() - 1)] - b[2 * t];
                ring.resize(HalfStepRing::slots_for(strips.lead, BLOCK, len));
                any |= !ring.is_empty();
                views.push(ring.raw());
            }
        }
        RingViews { views, any }
    }

    /// Takes back the storage of views whose sweep is over.
    pub(super) fn keep(&mut self, spare: Vec<RingRaw<'static>>) {
        self.spare = spare;
    }
}

impl RingViews<'_> {
    /// The views' storage, emptied: it no longer borrows the rings.
    pub(super) fn into_spare(mut self) -> Vec<RingRaw<'static>> {
        self.views.clear();
        self.views
            .into_iter()
            .map(|_| unreachable!("cleared"))
            .collect()
    }
}

impl Crew {
    pub(super) fn new(threads: usize) -> Crew {
        let threads = threads.max(1);
        Crew {
            pool: Pool::new(threads),
            reports: (0..threads)
                .map(|_| CachePadded::new(ThreadReport::default()))
                .collect(),
            phase_a: PhaseMarks::new(threads),
            phase_b: PhaseMarks::new(threads),
            sweeps: 0,
        }
    }

    /// Drifts (or predicts) every particle, each thread its strip.
    pub(super) fn drift(&self, sweep: &Sweep<'_>, strips: &Strips) {
        let b = &strips.bounds;
        let tn = b.len() / 2;
        if tn <= 1 {
            // SAFETY: one thread.
            unsafe { sweep.drift(0, b[b.len() - 1]) };
        } else {
            self.pool.run(&|t| {
                if t < tn {
                    // SAFETY: thread t alone drifts its strip, and nothing else runs.
                    unsafe { sweep.drift(b[2 * t], b[2 * t + 2]) };
                }
            });
        }
    }

    /// One sweep of the step over every strip: pair forces and the final pass, block by
    /// block, drifting ahead (all particles are drifted already if `drifted`, after a
    /// rebuild). With `rings`, Verlet's half-step velocities live in the threads' rings
    /// (the sweep's, from [`Rings::views`]).
    ///
    /// On several threads each owns a strip of two chunks (see [`Strips`]) and the sweep is
    /// one fork-join: phase A sweeps the even chunk, phase B the odd one once the next
    /// strip's phase A is done, then the even chunk's head once the previous strip's phase
    /// B is (waits between neighbours, not barriers of all threads).
    pub(super) fn sweep(
        &mut self,
        sweep: &Sweep<'_>,
        strips: &Strips,
        drifted: bool,
        rings: bool,
        periodic: bool,
    ) -> PassReport {
        self.sweeps += 1;
        let epoch = self.sweeps;
        let (b, heads) = (&strips.bounds[..], &strips.heads[..]);
        let tn = b.len() / 2;
        if tn <= 1 {
            let n = b[b.len() - 1];
            let mut drifted = if drifted { n } else { 0 };
            let ringed;
            let sweep = if rings {
                ringed = sweep.on_ring(0, heads[0], 0);
                &ringed
            } else {
                sweep
            };
            // SAFETY: one thread.
            let main = unsafe { sweep.sweep(0, n, heads[0], &mut drifted, n) };
            // SAFETY: likewise.
            main.and(unsafe { sweep.finish(0, heads[0]) })
        } else {
            let reports = &self.reports[..];
            // Thread t's odd chunk writes into the next strip's even head (across the
            // periodic seam, the last strip's into strip 0's), so its phase B waits for that
            // strip's phase A, and that strip's head waits for t's phase B: every particle
            // sees the same operations in the same order as with a fork-join per phase.
            let next = |t: usize| (t + 1 < tn || periodic).then_some((t + 1) % tn);
            let prev = |t: usize| (t > 0 || periodic).then_some((t + tn - 1) % tn);
            let (marks_a, marks_b) = (&self.phase_a, &self.phase_b);
            let all_drifted = drifted;
            self.pool.run(&|t| {
                if t >= tn {
                    return;
                }
                let (lo, mid, hi) = (b[2 * t], b[2 * t + 1], b[2 * t + 2]);
                let sweep = if rings {
                    sweep.on_ring(t, heads[2 * t], lo)
                } else {
                    sweep.clone()
                };
                // Both marks are armed first: a panic in phase A must release the neighbour
                // waiting for phase B as well.
                let done_a = marks_a.mark_when_dropped(t, epoch);
                let done_b = marks_b.mark_when_dropped(t, epoch);
                let [even, odd, head, wait] = if t == 0 {
                    [
                        Phase::Thread0Even,
                        Phase::Thread0Odd,
                        Phase::Thread0Head,
                        Phase::Thread0Wait,
                    ]
                } else {
                    [
                        Phase::Thread1Even,
                        Phase::Thread1Odd,
                        Phase::Thread1Head,
                        Phase::Thread1Wait,
                    ]
                };
                let mut clock = phase_timers::start();
                // Phase A: the even chunk, drifting as far ahead as its pairs need (the odd
                // chunk is this thread's alone: its drift goes on in phase B).
                let mut drifted = if all_drifted { hi } else { lo };
                // SAFETY: thread t's strip; what it reaches of the next strip's head is
                // swept there only after phase B (the waits below).
                let mut report = unsafe { sweep.sweep(lo, mid, heads[2 * t], &mut drifted, hi) };
                drop(done_a);
                clock.lap(even);
                // Phase B: the odd chunk, once the next strip's head is swept.
                if let Some(u) = next(t) {
                    marks_a.wait_for(u, epoch);
                }
                clock.lap(wait);
                // SAFETY: the next strip's phase A, which touches this chunk's pairs'
                // partners in its head, is done.
                report = report.and(unsafe { sweep.sweep(mid, hi, mid, &mut drifted, hi) });
                drop(done_b);
                clock.lap(odd);
                // The even chunk's head, complete once the previous strip's phase B is.
                if let Some(u) = prev(t) {
                    marks_b.wait_for(u, epoch);
                }
                clock.lap(wait);
                // SAFETY: the previous strip's phase B, the last writer of this head, is
                // done.
                let r = unsafe { sweep.finish(lo, heads[2 * t]) };
                reports[t].set(report.and(r));
                clock.lap(head);
            });
            reports[..tn]
                .iter()
                .fold(PassReport::CLEAN, |all, r| all.and(r.get()))
        }
    }
}
