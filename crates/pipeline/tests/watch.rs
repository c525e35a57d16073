//! Issue 15: a real `pipeline watch` process on a folder that fills scan by scan, as a technician
//! fills it: one scan written in two halves with a pause, one without a joints row, one with the
//! marker out of view. Each is judged within 2 s of its completion with the right reason, the
//! half-written file is never fitted half, and after the last scan the outputs equal a plain
//! `pipeline run` of the same folder byte for byte.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

mod common;

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The watch process's stdout lines with the time each arrived.
struct Watcher {
    child: Child,
    lines: mpsc::Receiver<(Instant, String)>,
    seen: Vec<(Instant, String)>,
}

impl Watcher {
    fn start(session: &Path, out: &Path) -> Watcher {
        let mut child = common::bin()
            .args([
                "watch",
                session.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
                "--settle-ms",
                "800",
                "--poll-ms",
                "100",
                "--candidates",
                "40",
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send((Instant::now(), line)).is_err() {
                    break;
                }
            }
        });
        Watcher {
            child,
            lines: rx,
            seen: Vec::new(),
        }
    }

    /// The first line after `since` that starts with `prefix` (waits up to 30 s).
    fn wait_for(&mut self, prefix: &str, since: Instant) -> (Instant, String) {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(l) = self
                .seen
                .iter()
                .find(|(t, l)| *t >= since && l.starts_with(prefix))
            {
                return l.clone();
            }
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) => {
                    eprintln!("watch: {}", l.1);
                    self.seen.push(l);
                }
                Err(_) => panic!("no line starting with {prefix:?}; saw {:#?}", self.seen),
            }
        }
    }
}

impl Drop for Watcher {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn watch_judges_each_scan_as_it_lands_and_ends_where_run_does() {
    let tmp = tempfile::tempdir().unwrap();
    let src = common::simulate(tmp.path(), 12, 17, &[]);
    let truth = common::read_json(&tmp.path().join("truth.json"));
    let ids: Vec<String> = truth["scans"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["scan"].as_str().unwrap().to_string())
        .collect();
    // the watched folder: joints.csv without 0005's row; scans come one by one
    let w = tmp.path().join("w");
    std::fs::create_dir_all(w.join("scans")).unwrap();
    for f in ["session.toml", "robot.toml"] {
        std::fs::copy(src.join(f), w.join(f)).unwrap();
    }
    let joints = std::fs::read_to_string(src.join("joints.csv")).unwrap();
    let kept: String = joints
        .lines()
        .filter(|l| !l.starts_with("0005,"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(w.join("joints.csv"), kept).unwrap();
    // 0003 with its marker out of view: every point near the true sphere removed
    let hidden = tmp.path().join("0003-hidden.ply");
    let c3 = common::true_centre(&truth["scans"][2]);
    common::rewrite_ply(&src.join("scans/0003.ply"), &hidden, |points| {
        points
            .into_iter()
            .filter(|p| (p - c3).norm() > 12.7 + 3.0)
            .collect()
    });

    let out = tmp.path().join("out");
    let mut watcher = Watcher::start(&w, &out);
    watcher.wait_for("watching ", Instant::now() - Duration::from_secs(60));
    for id in &ids {
        let to = w.join(format!("scans/{id}.ply"));
        let done = match id.as_str() {
            "0003" => {
                std::fs::copy(&hidden, &to).unwrap();
                Instant::now()
            }
            "0004" => {
                // two halves 300 ms apart: never fitted half
                let bytes = std::fs::read(src.join("scans/0004.ply")).unwrap();
                let mut f = std::fs::File::create(&to).unwrap();
                f.write_all(&bytes[..bytes.len() / 2]).unwrap();
                f.flush().unwrap();
                std::thread::sleep(Duration::from_millis(300));
                f.write_all(&bytes[bytes.len() / 2..]).unwrap();
                f.sync_all().unwrap();
                Instant::now()
            }
            _ => {
                std::fs::copy(src.join(format!("scans/{id}.ply")), &to).unwrap();
                Instant::now()
            }
        };
        let (at, line) = watcher.wait_for(&format!("{id}: "), done);
        let after = at.duration_since(done);
        match id.as_str() {
            "0003" => assert!(line.starts_with("0003: flagged: no marker"), "{line}"),
            "0005" => assert!(line.contains("no joints row"), "{line}"),
            _ => assert!(line.contains(": ok"), "{line}"),
        }
        if ["0003", "0004", "0005"].contains(&id.as_str()) {
            assert!(
                after < Duration::from_secs(2),
                "{id} judged {after:?} after it was complete"
            );
        }
        // the next update says what to scan next (or that the scans are enough)
        watcher.wait_for("", at);
    }
    // 0004 was judged once, ok: no line ever called its half file unreadable
    let about_4: Vec<&String> = watcher
        .seen
        .iter()
        .map(|(_, l)| l)
        .filter(|l| l.starts_with("0004"))
        .collect();
    assert_eq!(about_4.len(), 1, "{about_4:?}");
    // the last update, then stop it as a technician would
    let last = watcher.wait_for(
        &format!("{} scans used", ids.len() - 2),
        Instant::now() - Duration::from_secs(120),
    );
    assert!(
        last.1.contains("cross-validated RMS") && last.1.contains("next: "),
        "{}",
        last.1
    );
    drop(watcher);
    let log = std::fs::read_to_string(out.join("watch.log")).unwrap();
    assert!(log.contains(") 0003: flagged: no marker"), "{log}");

    // a plain run of the same folder writes the same bytes
    let plain = tmp.path().join("plain");
    common::run_quiet(&w, &plain);
    for f in common::OUTPUTS {
        let (a, b) = (
            std::fs::read(out.join(f)).unwrap(),
            std::fs::read(plain.join(f)).unwrap(),
        );
        assert!(a == b, "{f} differs between watch and run");
    }
}
