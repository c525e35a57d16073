//! The binary's [`Progress`]: indicatif bars on a terminal's stderr (the markers' at once, the
//! identification's once it has taken a second), each scan's status under `-v`, and the wait
//! for another run's lock. Nothing under `--quiet` but errors; a closed stderr is ignored.
use std::io::{IsTerminal, Write};
use std::sync::OnceLock;
use std::time::Instant;

use pipeline::{Event, Progress, Stage};

pub struct Terminal {
    quiet: bool,
    verbose: bool,
    bars: bool,
    start: Instant,
    markers: OnceLock<indicatif::ProgressBar>,
    identification: OnceLock<indicatif::ProgressBar>,
}

impl Terminal {
    pub fn new(quiet: bool, verbose: bool) -> Terminal {
        Terminal {
            quiet,
            verbose,
            bars: !quiet && std::io::stderr().is_terminal(),
            start: Instant::now(),
            markers: OnceLock::new(),
            identification: OnceLock::new(),
        }
    }

    fn bar(&self, stage: Stage) -> &OnceLock<indicatif::ProgressBar> {
        match stage {
            Stage::Markers => &self.markers,
            Stage::Identification => &self.identification,
        }
    }
}

impl Progress for Terminal {
    fn step(&self, stage: Stage, done: usize, total: usize) {
        let slot = self.bar(stage);
        if !self.bars
            || total == 0
            || (stage == Stage::Identification
                && slot.get().is_none()
                && self.start.elapsed().as_secs_f64() < 1.0)
        {
            return;
        }
        let bar = slot.get_or_init(|| {
            let template = match stage {
                Stage::Markers => {
                    "markers {bar:30} {pos}/{len} scans  {elapsed_precise} (eta {eta})"
                }
                Stage::Identification => {
                    "identification {bar:30} {pos}/{len} fits  {elapsed_precise} (eta {eta})"
                }
            };
            let bar = indicatif::ProgressBar::new(total as u64);
            bar.set_style(indicatif::ProgressStyle::with_template(template).expect("template"));
            bar
        });
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    }

    fn finished(&self, stage: Stage) {
        if let Some(bar) = self.bar(stage).get() {
            bar.finish_and_clear();
        }
    }

    fn event(&self, event: &Event<'_>) {
        let line = match *event {
            Event::WaitingForLock { folder, lock } if !self.quiet => format!(
                "another `pipeline` run is writing to {} (lock {}); waiting for it to finish…",
                folder.display(),
                lock.display()
            ),
            Event::Scan {
                scan,
                marker,
                status,
            } if self.verbose => format!("{scan} {marker}: {status}"),
            _ => return,
        };
        let _ = writeln!(std::io::stderr(), "{line}");
    }
}
