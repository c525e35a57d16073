//! What a long command tells its caller while it works. The library never prints: the CLI
//! implements [`Progress`] with progress bars and lines on stderr, a library caller (the Python
//! module, a fleet job) with whatever it likes, or gives [`Silent`].
use std::path::Path;

/// The stages of a run that report their steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Stage 1: one step per scan (a cached fit is a step too).
    Markers,
    /// Stage 3: one step per fit of the cross-validation and the final fit.
    Identification,
}

/// Something a caller may want to know at once, not only in the summary at the end.
#[derive(Debug, Clone, Copy)]
pub enum Event<'a> {
    /// Another process holds the output folder's run lock; this one waits for it.
    WaitingForLock {
        /// the output folder
        folder: &'a Path,
        /// the lock file
        lock: &'a Path,
    },
    /// One marker row of a scan is done (fitted or from the cache), with its status.
    Scan {
        /// scan id
        scan: &'a str,
        /// marker name (`tool` for the robot's own)
        marker: &'a str,
        /// the row's status (its text is what markers.parquet holds)
        status: &'a crate::markers::ScanStatus,
    },
}

/// The receiver of a command's progress and events. Every method has a default that does
/// nothing; `step` may be called from worker threads.
pub trait Progress: Sync {
    /// `done` of `total` steps of `stage` are finished.
    fn step(&self, stage: Stage, done: usize, total: usize) {
        let _ = (stage, done, total);
    }
    /// `stage` is over (a bar can be cleared).
    fn finished(&self, stage: Stage) {
        let _ = stage;
    }
    /// See [`Event`].
    fn event(&self, event: &Event<'_>) {
        let _ = event;
    }
}

/// Hears nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Progress for Silent {}
