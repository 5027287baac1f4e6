//! A persistent pool of worker threads for the step, and raw views of the particle arrays
//! that threads share.
//!
//! Spawning threads costs tens of microseconds, more than a whole step at N = 10⁴, so the
//! workers live as long as the [`Simulation`](super::Simulation) and wait for work on a
//! generation counter: spinning briefly, then yielding, then sleeping in short timeouts
//! when the caller stays away (so an idle simulation does not hold a core). One call of
//! [`Pool::run`] is a fork-join: every thread t in 0..T runs `job(t)` (the caller is
//! thread 0) and the call returns when all have finished.

use std::cell::{Cell, UnsafeCell};
use std::marker::PhantomData;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::utils::CachePadded;

type Job = *const (dyn Fn(usize) + Sync);

struct Shared {
    /// Bumped once per job; workers run the job when they see a new value.
    generation: AtomicU64,
    /// Workers that finished the current job.
    done: AtomicUsize,
    stop: AtomicBool,
    panicked: AtomicBool,
    job: UnsafeCell<Option<Job>>,
}

// SAFETY: the job pointer is written by the caller before the generation is released and
// read by workers after they acquire it; it is only dereferenced while `run` waits for them.
unsafe impl Sync for Shared {}
// SAFETY: as for `Sync`; the rest is atomics.
unsafe impl Send for Shared {}

/// Waits until `ready()` holds: spins, then yields, then sleeps in 50 µs naps.
#[inline]
fn wait_until(ready: impl Fn() -> bool) {
    for _ in 0..4000 {
        if ready() {
            return;
        }
        std::hint::spin_loop();
    }
    let since = Instant::now();
    while !ready() {
        if since.elapsed() < Duration::from_millis(2) {
            std::thread::yield_now();
        } else {
            std::thread::sleep(Duration::from_micros(50));
        }
    }
}

/// `threads - 1` workers plus the calling thread.
///
/// Not `Sync`: [`Pool::run`] hands the workers one job at a time, so two threads must never
/// call it at once, and a job (which is `Sync`) cannot reach its own pool.
pub struct Pool {
    threads: usize,
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
    _one_caller: PhantomData<Cell<()>>,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pool")
            .field("threads", &self.threads)
            .finish()
    }
}

impl Pool {
    pub fn new(threads: usize) -> Pool {
        let threads = threads.max(1);
        let shared = Arc::new(Shared {
            generation: AtomicU64::new(0),
            done: AtomicUsize::new(0),
            stop: AtomicBool::new(false),
            panicked: AtomicBool::new(false),
            job: UnsafeCell::new(None),
        });
        let workers = (1..threads)
            .map(|t| {
                let shared = Arc::clone(&shared);
                std::thread::Builder::new()
                    .name(format!("sim-step-{t}"))
                    .spawn(move || worker(t, &shared))
                    .expect("spawn a step worker")
            })
            .collect();
        Pool {
            threads,
            shared,
            workers,
            _one_caller: PhantomData,
        }
    }

    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Runs `job(t)` for every t in 0..threads, t = 0 on the calling thread, and returns
    /// when all are done.
    pub fn run(&self, job: &(dyn Fn(usize) + Sync)) {
        if self.threads == 1 {
            job(0);
            return;
        }
        let s = &*self.shared;
        // SAFETY: the lifetime is erased only for the duration of this call: workers
        // dereference the pointer after seeing the new generation and report `done`
        // before this function returns.
        let ptr: Job = unsafe { std::mem::transmute::<&(dyn Fn(usize) + Sync), Job>(job) };
        // SAFETY: no worker reads the slot until the generation moves, below; `Pool` is not
        // `Sync`, so no other caller writes it meanwhile.
        unsafe { *s.job.get() = Some(ptr) };
        s.done.store(0, Ordering::Relaxed);
        s.generation.fetch_add(1, Ordering::Release);
        let mine = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| job(0)));
        let others = self.threads - 1;
        wait_until(|| s.done.load(Ordering::Acquire) == others);
        if let Err(e) = mine {
            std::panic::resume_unwind(e);
        }
        if s.panicked.swap(false, Ordering::Relaxed) {
            panic!("a step worker panicked");
        }
    }
}

fn worker(t: usize, s: &Shared) {
    let mut seen = 0u64;
    loop {
        wait_until(|| {
            s.generation.load(Ordering::Acquire) != seen || s.stop.load(Ordering::Relaxed)
        });
        if s.stop.load(Ordering::Relaxed) {
            return;
        }
        seen = s.generation.load(Ordering::Acquire);
        // SAFETY: see `Pool::run`; the caller waits for `done` before the job goes away.
        let job = unsafe { (*s.job.get()).expect("a job is set before the generation moves") };
        // SAFETY: as above: the job lives until every worker has reported `done`.
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| unsafe { (*job)(t) }));
        if r.is_err() {
            s.panicked.store(true, Ordering::Relaxed);
        }
        s.done.fetch_add(1, Ordering::Release);
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        self.shared.generation.fetch_add(1, Ordering::Release);
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

/// Per-thread marks of a phase done, for waits between neighbouring threads inside one
/// [`Pool::run`]: a thread marks its phase of sweep `epoch` done and the one thread that
/// depends on it waits for that mark alone. A fork-join per phase instead makes every
/// thread wait for the slowest and costs ~0.6 µs each (`examples/fork_join.rs`).
#[derive(Debug)]
pub struct PhaseMarks {
    done: Vec<CachePadded<AtomicU64>>,
}

/// Marks a thread's phase done when dropped: also when its job unwinds, so that a
/// neighbour never waits forever for a thread that panicked (the pool re-raises the panic).
pub struct MarkOnDrop<'a> {
    flag: &'a AtomicU64,
    epoch: u64,
}

impl Drop for MarkOnDrop<'_> {
    fn drop(&mut self) {
        self.flag.store(self.epoch, Ordering::Release);
    }
}

impl PhaseMarks {
    pub fn new(threads: usize) -> PhaseMarks {
        PhaseMarks {
            done: (0..threads.max(1))
                .map(|_| CachePadded::new(AtomicU64::new(0)))
                .collect(),
        }
    }

    /// Thread t's phase of `epoch` (each sweep's epoch larger than the last) counts as
    /// done when the returned guard drops; what t wrote before is visible to the waiter.
    pub fn mark_when_dropped(&self, t: usize, epoch: u64) -> MarkOnDrop<'_> {
        MarkOnDrop {
            flag: &self.done[t],
            epoch,
        }
    }

    /// Waits until thread t has marked its phase of `epoch` done.
    pub fn wait_for(&self, t: usize, epoch: u64) {
        let flag = &self.done[t];
        wait_until(|| flag.load(Ordering::Acquire) >= epoch);
    }
}

/// A slice shared between the pool's threads, each of which touches its own elements. It
/// borrows the slice mutably for `'a`, so it can neither outlive it nor coexist with
/// another borrow of it.
#[derive(Debug)]
pub struct Raw<'a, T> {
    ptr: *mut T,
    len: usize,
    _borrow: PhantomData<&'a mut [T]>,
}

impl<T> Clone for Raw<'_, T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Raw<'_, T> {}
// SAFETY: a `Raw` is a `&mut [T]` whose accesses are `unsafe`, each demanding that no two
// threads touch one element at once; sending or sharing it moves no `T` by itself.
unsafe impl<T: Send> Send for Raw<'_, T> {}
// SAFETY: as for `Send`.
unsafe impl<T: Send> Sync for Raw<'_, T> {}

impl<'a, T: Copy> Raw<'a, T> {
    pub fn new(v: &'a mut [T]) -> Raw<'a, T> {
        Raw {
            ptr: v.as_mut_ptr(),
            len: v.len(),
            _borrow: PhantomData,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    /// The first element (dangling if empty), for loads the caller keeps below `len`.
    pub fn as_ptr(&self) -> *const T {
        self.ptr
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Elements `lo..hi` (empty if the array is empty, as optional arrays are).
    ///
    /// # Safety
    /// `lo <= hi <= len` (unless the array is empty), and no other thread may touch these
    /// elements while the slice lives.
    #[inline(always)]
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn part(&self, lo: usize, hi: usize) -> &'a mut [T] {
        if self.len == 0 {
            return &mut [];
        }
        debug_assert!(lo <= hi && hi <= self.len);
        // SAFETY: `lo <= len` (the caller's promise), so the pointer stays in the slice.
        let first = unsafe { self.ptr.add(lo) };
        // SAFETY: `lo..hi` lies in the borrowed slice (likewise), and nothing else touches
        // it while the returned slice lives (likewise).
        unsafe { std::slice::from_raw_parts_mut(first, hi - lo) }
    }

    /// # Safety
    /// `i < len`, and no thread writes element i meanwhile.
    #[inline(always)]
    pub unsafe fn get(&self, i: usize) -> T {
        debug_assert!(i < self.len);
        // SAFETY: i < len (the caller's promise).
        let at = unsafe { self.ptr.add(i) };
        // SAFETY: element i of the borrowed slice, which no thread writes (likewise).
        unsafe { at.read() }
    }

    /// # Safety
    /// `i < len`, and no other thread touches element i meanwhile.
    #[inline(always)]
    pub unsafe fn set(&self, i: usize, v: T) {
        debug_assert!(i < self.len);
        // SAFETY: i < len (the caller's promise).
        let at = unsafe { self.ptr.add(i) };
        // SAFETY: element i of the borrowed slice, which no other thread touches (likewise).
        unsafe { at.write(v) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc;

    /// What a thread wrote before marking its phase done is what its neighbour reads after
    /// waiting for the mark, epoch after epoch (without the wait the reader would see the
    /// previous epoch's values now and then).
    #[test]
    fn a_phase_mark_orders_the_neighbours_read() {
        let pool = Pool::new(2);
        let marks = PhaseMarks::new(2);
        let mut data = vec![0u64; 4096];
        let shared = Raw::new(&mut data);
        let seen = AtomicUsize::new(0);
        for epoch in 1..=500u64 {
            pool.run(&|t| {
                if t == 1 {
                    let _done = marks.mark_when_dropped(1, epoch);
                    // SAFETY: thread 0 reads only after the mark, thread 1 alone writes.
                    let out = unsafe { shared.part(0, shared.len()) };
                    for (k, v) in out.iter_mut().enumerate() {
                        *v = epoch * 10_000 + k as u64;
                    }
                } else {
                    marks.wait_for(1, epoch);
                    // SAFETY: thread 1 is done writing this epoch (its mark is seen).
                    let v = unsafe { shared.part(0, shared.len()) };
                    let good = v
                        .iter()
                        .enumerate()
                        .all(|(k, &x)| x == epoch * 10_000 + k as u64);
                    if good {
                        seen.fetch_add(1, Ordering::Relaxed);
                    }
                }
            });
        }
        assert_eq!(seen.load(Ordering::Relaxed), 500);
    }

    /// Runs `job` on a pool of two in a thread of its own; whether the pool reported the
    /// job's panic within 20 s (a waiter left waiting forever never gets there).
    fn panic_reported(
        job: impl Fn(usize, &PhaseMarks, &PhaseMarks) + Send + Sync + 'static,
    ) -> bool {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let pool = Pool::new(2);
            let (first, second) = (PhaseMarks::new(2), PhaseMarks::new(2));
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                pool.run(&|t| job(t, &first, &second))
            }));
            let _ = tx.send(r.is_err());
        });
        rx.recv_timeout(Duration::from_secs(20))
            .expect("the waiting thread was released")
    }

    /// A thread that panics in its first phase also releases a neighbour waiting for its
    /// second (both marks armed before the first phase, as the sweep does).
    #[test]
    fn a_panic_in_the_first_phase_releases_a_wait_for_the_second() {
        let reported = panic_reported(|t, first, second| {
            if t == 0 {
                let _done_a = first.mark_when_dropped(0, 1);
                let _done_b = second.mark_when_dropped(0, 1);
                panic!("phase A fails");
            }
            second.wait_for(0, 1);
        });
        assert!(reported, "the caller's panic is re-raised");
    }

    /// A thread that panics in its phase still marks it done, so its neighbour goes on and
    /// the pool reports the panic instead of both waiting forever.
    #[test]
    fn a_panicking_phase_releases_its_neighbour() {
        let reported = panic_reported(|t, marks, _| {
            if t == 1 {
                let _done = marks.mark_when_dropped(1, 1);
                panic!("a phase fails");
            }
            marks.wait_for(1, 1);
        });
        assert!(reported, "the worker's panic reaches the caller");
    }
}
