//! SIGINT and SIGTERM during a run: the first one stops feeding new items and lets the ones
//! in flight finish (their artifacts, the manifest and the run record are written, the lock
//! released); a second one stops at once, releasing the lock. Either way the message says
//! which.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicI32, Ordering};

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

/// Watches for SIGINT and SIGTERM for the rest of the process. `lock` is removed before a
/// second signal ends the process.
pub fn watch(lock: Option<PathBuf>) -> std::io::Result<Stop> {
    let stop = Stop::default();
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])?;
    let flag = stop.0.clone();
    std::thread::Builder::new().name("curate-signals".into()).spawn(move || {
        for sig in signals.forever() {
            let name = if sig == SIGINT { "SIGINT" } else { "SIGTERM" };
            if flag.swap(sig, Ordering::SeqCst) == 0 {
                crate::say!(
                    "\ncurate: {name} received: finishing the items in flight, then stopping \
                     (finished items are kept; send it again to stop at once)"
                );
            } else {
                if let Some(lock) = &lock {
                    let _ = std::fs::remove_file(lock);
                }
                crate::say!(
                    "\ncurate: {name} received again: stopping now; items in flight are not \
                     finished (the next run redoes them), the lock is released"
                );
                std::process::exit(128 + sig);
            }
        }
    })?;
    Ok(stop)
}
