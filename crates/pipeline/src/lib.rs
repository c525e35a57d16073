//! The pipeline as a library: a session folder into a calibrated robot, its tables and its
//! report ([`run::run`]), and every other command of the `pipeline` binary as a function that
//! returns what it did. Nothing here prints: progress and events go to a [`Progress`] the caller
//! gives (the CLI draws bars with it; [`Silent`] hears nothing), and the text a command's front
//! end prints is written to a writer it passes.
// product code: a function over 80 lines (clippy.toml) is split by its steps, or says why
// it is one piece with #[expect(clippy::too_many_lines, reason = "…")] (tests may be long)
#![warn(clippy::too_many_lines)]

pub mod align;
pub mod analyze;
pub mod arrays;
pub mod bag;
pub mod cache;
pub mod centres;
pub mod civil;
pub mod commit;
pub mod compare;
pub mod compensate;
pub mod distances;
pub mod export;
pub mod fleet;
pub mod identification;
pub mod import;
pub mod markers;
pub mod plan;
pub mod progress;
pub mod report;
pub mod run;
pub mod scan_id;
pub mod session;
pub mod simulate;
pub mod tables;
pub mod watch;

pub use progress::{Event, Progress, Silent, Stage};
