//! SIGINT and SIGTERM during a run: the first one stops feeding new items and lets the ones
//! in flight finish (their artifacts, the manifest and the run record are written, the lock
//! released); a second one stops at once, releasing the lock. Either way the message says
//! which.

use std::path::PathBuf;
use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::{Arc, Mutex};

use signal_hook::consts::{SIGINT, SIGTERM};

/// Set by the first signal; read by the runner.
#[derive(Debug, Clone, Default)]
pub struct Stop(Arc<AtomicI32>);

impl Stop {
    /// Whether a signal asked the run to stop.
    pub fn requested(&self) -> bool {
        self.0.load(Ordering::SeqCst) != 0
    }

    /// The signal's name, once one came.
    pub fn signal(&self) -> Option<&'static str> {
        match self.0.load(Ordering::SeqCst) {
            0 => None,
            SIGINT => Some("SIGINT"),
            _ => Some("SIGTERM"),
        }
    }

    /// The exit code of a run stopped by that signal (128 + its number, as shells report).
    pub fn exit_code(&self) -> Option<u8> {
        match self.0.load(Ordering::SeqCst) {
            0 => None,
            n => Some((128 + n).min(255) as u8),
        }
    }
}

/// The process's one watcher: its flag and the lock a second signal removes.
static WATCHER: std::sync::OnceLock<(Stop, Arc<Mutex<Option<PathBuf>>>)> =
    std::sync::OnceLock::new();

/// Whether a signal asked the process's run to stop (false before [`watch`]): stages that
/// wait (the verifier's requests, an open breaker) give up their item on it.
pub fn requested() -> bool {
    WATCHER.get().is_some_and(|(stop, _)| stop.requested())
}

/// Watches for SIGINT and SIGTERM for the rest of the process. `lock` is removed before a
/// second signal ends the process. Called again (the runs of `curate ablate`), it returns
/// the same flag — a signal stops every run after it — and the new lock replaces the old.
pub fn watch(lock: Option<PathBuf>) -> std::io::Result<Stop> {
    if let Some((stop, held)) = WATCHER.get() {
        *held.lock().unwrap_or_else(|e| e.into_inner()) = lock;
        return Ok(stop.clone());
    }
    let stop = Stop::default();
    let held = Arc::new(Mutex::new(lock));
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])?;
    let (flag, lock) = (stop.0.clone(), held.clone());
    std::thread::Builder::new().name("curate-signals".into()).spawn(move || {
        for sig in signals.forever() {
            let name = if sig == SIGINT { "SIGINT" } else { "SIGTERM" };
            if flag.swap(sig, Ordering::SeqCst) == 0 {
                crate::say!(
                    "\ncurate: {name} received: finishing the items in flight, then stopping \
                     (finished items are kept; send it again to stop at once)"
                );
            } else {
                if let Some(lock) = lock.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
                    let _ = std::fs::remove_file(lock);
                }
                crate::say!(
                    "\ncurate: {name} received again: stopping now; items in flight are not \
                     finished (the next run redoes them), the lock is released"
                );
                // `_exit`, not `exit`: no C++ static destructors run under threads still
                // inside ONNX Runtime (which then print its raw, coloured error text).
                signal_hook::low_level::exit(128 + sig);
            }
        }
    })?;
    let _ = WATCHER.set((stop.clone(), held));
    Ok(stop)
}
