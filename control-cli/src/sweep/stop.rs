//! SIGUSR1 to a sweep: the warning a batch system sends before its time limit (the Slurm
//! script's trap passes it on). The sweep starts no more points and passes the signal on to
//! the running ones, which write a checkpoint at their next cycle boundary and stop; the same
//! command run again (the requeued task) continues them.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

static REQUESTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Catches SIGUSR1 for the rest of the process.
pub fn catch() {
    // SAFETY: the handler only stores to a lock-free atomic, which is async-signal-safe.
    unsafe {
        libc::signal(
            libc::SIGUSR1,
            on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t,
        );
    }
}

/// Whether SIGUSR1 asked the sweep to stop.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}

/// The running children, and whether each was told to stop.
#[derive(Debug, Default)]
pub struct Children {
    pids: Mutex<Vec<(u32, bool)>>,
}

impl Children {
    pub fn add(&self, pid: u32) {
        self.lock().push((pid, false));
    }

    pub fn remove(&self, pid: u32) {
        self.lock().retain(|(p, _)| *p != pid);
    }

    /// Once a stop is asked, passes SIGUSR1 on to every child not yet told (a child started
    /// in the same instant is told at the next call).
    pub fn pass_on(&self) {
        if !requested() {
            return;
        }
        for (pid, told) in self.lock().iter_mut().filter(|(_, told)| !*told) {
            // SAFETY: kill(2) on a child this sweep started and has not reaped: a child leaves
            // the list before it is reaped (`wait_unreaped`), so its pid is not reused yet.
            unsafe {
                libc::kill(*pid as libc::pid_t, libc::SIGUSR1);
            }
            *told = true;
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<(u32, bool)>> {
        self.pids.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Waits until child `pid` has ended, leaving it to be reaped (`Child::wait`), so that its
/// pid stays its own while it is in [`Children`].
pub fn wait_unreaped(pid: u32) {
    loop {
        // SAFETY: an all-zero siginfo_t is a valid out-parameter.
        let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
        // SAFETY: waitid(2) on a child of this process, writing only into `info`; WNOWAIT
        // leaves it reapable.
        let rc = unsafe {
            libc::waitid(
                libc::P_PID,
                pid as libc::id_t,
                &mut info,
                libc::WEXITED | libc::WNOWAIT,
            )
        };
        if rc == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::EINTR) {
            return;
        }
    }
}
