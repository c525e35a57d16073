//! Kill-and-disk test (issue 12): a run killed at any point, or failing on a full disk or an
//! unwritable output folder, leaves either the previous outputs or the new ones, never a mix.
//!
//! Why it holds (crates/pipeline/src/commit.rs): every output is written complete into
//! `OUT/.pipeline/staging/` first; only then is the journal `OUT/.pipeline/commit.json` written
//! (by a rename) and the changed files renamed into place. Before the journal, the outputs are
//! the old ones; after it, the next `pipeline run` or `pipeline report` completes the renames
//! before it reads anything, so no command sees a mix. The only moment the folder itself holds a
//! mix is inside those few renames, and then the journal says so: the test checks that too.
//!
//! The kill points are not timed: `PIPELINE_FAULT=abort-after:N` aborts the process (no
//! unwinding, no cleanup, like SIGKILL) right after its N-th file replacement, for every N from
//! the first write to the last; `PIPELINE_FAULT=enospc-at:N` fails the N-th write as a full disk
//! would. Running as root, a read-only folder cannot be made with chmod; the unwritable cases
//! tested are an output path under a regular file and a folder in the way of an output file.
//! `PIPELINE_FAULT=panic` is the panic hook's own test (one line that says it is a bug).
//!
//! The faults exist only in a build with the `fault-injection` feature, which the crate's
//! dev-dependency on itself turns on for its tests (and only for them).
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::*;

/// The output files (not the cache folder).
fn outputs(out: &Path) -> BTreeMap<String, Vec<u8>> {
    snapshot(out)
}

/// Two sessions: `old` and `new` = `old` without its last scan (every output changes).
fn sessions(tmp: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let old = simulate(tmp, 12, 41, &[]);
    let new = tmp.join("new_session");
    copy_dir(&old, &new);
    std::fs::remove_file(new.join("scans/0012.ply")).unwrap();
    let csv = std::fs::read_to_string(new.join("joints.csv")).unwrap();
    let csv: String = csv
        .lines()
        .filter(|l| !l.starts_with("0012,"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(new.join("joints.csv"), csv).unwrap();
    (old, new)
}

fn run_with_fault(session: &Path, out: &Path, fault: &str) -> std::process::Output {
    bin()
        .args(run_args(session, out))
        .args(["-q", "--jobs", "1"])
        .env("PIPELINE_FAULT", fault)
        .output()
        .unwrap()
}

#[test]
fn a_run_killed_at_any_write_leaves_the_old_outputs_or_the_new_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let (old_session, new_session) = sessions(tmp.path());
    let reference = tmp.path().join("reference");
    run_ok(&run_args(&old_session, &reference));
    let old = outputs(&reference);
    let done = tmp.path().join("done");
    copy_dir(&reference, &done);
    run_ok(&run_args(&new_session, &done));
    let new = outputs(&done);
    for f in old.keys() {
        assert_ne!(old[f], new[f], "{f}: the test needs every output to change");
    }

    let mut kills = 0;
    let mut in_renames = 0;
    for n in 1.. {
        let out = tmp.path().join(format!("killed{n}"));
        copy_dir(&reference, &out);
        let o = run_with_fault(&new_session, &out, &format!("abort-after:{n}"));
        if o.status.success() {
            // past the last write: the run finished
            assert_eq!(outputs(&out), new);
            break;
        }
        assert_eq!(o.status.code(), None, "not killed at step {n}: {o:?}");
        kills += 1;
        let state = outputs(&out);
        let journal = out.join(".pipeline/commit.json").exists();
        if journal {
            in_renames += 1;
            for (f, bytes) in &state {
                assert!(
                    old.get(f) == Some(bytes) || new.get(f) == Some(bytes),
                    "step {n}: {f} is neither old nor new"
                );
            }
            // the next command completes the commit before anything reads the outputs
            run_ok(&["report", out.to_str().unwrap(), "-q"]);
            assert_eq!(
                outputs(&out),
                new,
                "step {n}: report did not complete the commit"
            );
        } else {
            assert!(
                state == old || state == new,
                "step {n}: a mix of old and new outputs: {:?}",
                state
                    .iter()
                    .map(|(f, b)| (f, if old.get(f) == Some(b) { "old" } else { "new" }))
                    .collect::<Vec<_>>()
            );
        }
        // and the next run finishes the job
        run_ok(&run_args(&new_session, &out));
        assert_eq!(outputs(&out), new, "step {n}: the next run did not finish");
        std::fs::remove_dir_all(&out).unwrap();
    }
    eprintln!("killed at {kills} points, {in_renames} of them inside the commit's renames");
    assert!(kills >= 8, "only {kills} kill points");
    assert!(
        in_renames >= 3,
        "no kill landed in the renames ({in_renames})"
    );
}

#[test]
fn a_full_disk_at_any_write_leaves_the_old_outputs_or_the_new_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let (old_session, new_session) = sessions(tmp.path());
    let reference = tmp.path().join("reference");
    run_ok(&run_args(&old_session, &reference));
    let old = outputs(&reference);
    let done = tmp.path().join("done");
    copy_dir(&reference, &done);
    run_ok(&run_args(&new_session, &done));
    let new = outputs(&done);

    let mut failures = 0;
    for n in 1.. {
        let out = tmp.path().join(format!("full{n}"));
        copy_dir(&reference, &out);
        let o = run_with_fault(&new_session, &out, &format!("enospc-at:{n}"));
        if o.status.success() {
            assert_eq!(outputs(&out), new);
            break;
        }
        failures += 1;
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "step {n}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "step {n}: {err}");
        assert!(
            err.contains("no space left") && err.contains(out.to_str().unwrap()),
            "step {n}: {err}"
        );
        let state = outputs(&out);
        assert!(state == old || state == new, "step {n}: a mix after: {err}");
        run_ok(&run_args(&new_session, &out));
        assert_eq!(outputs(&out), new, "step {n}: the next run did not finish");
        std::fs::remove_dir_all(&out).unwrap();
    }
    assert!(failures >= 5, "only {failures} write points");
}

#[test]
fn an_unwritable_output_folder_fails_naming_it_and_changes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let (old_session, new_session) = sessions(tmp.path());

    // an output path under a regular file cannot be created
    let file = tmp.path().join("a-file");
    std::fs::write(&file, b"not a folder").unwrap();
    let out = file.join("out");
    let err = run_fails(&run_args(&old_session, &out));
    assert!(err.contains(out.to_str().unwrap()), "{err}");
    assert_eq!(std::fs::read(&file).unwrap(), b"not a folder");

    // a folder in the way of one output: found before any output is replaced
    let out = tmp.path().join("out");
    run_ok(&run_args(&old_session, &out));
    let old = outputs(&out);
    std::fs::remove_file(out.join("report.html")).unwrap();
    std::fs::create_dir(out.join("report.html")).unwrap();
    let err = run_fails(&run_args(&new_session, &out));
    assert!(
        err.contains("report.html") && err.contains("folder"),
        "{err}"
    );
    let mut expected = old.clone();
    expected.remove("report.html");
    assert_eq!(outputs(&out), expected);
    assert!(!out.join(".pipeline/commit.json").exists());
}

#[test]
fn an_internal_panic_is_one_line_that_says_it_is_a_bug() {
    let tmp = tempfile::tempdir().unwrap();
    let out = bin()
        .args(["analyze", "--robot", "youbot"])
        .env("PIPELINE_FAULT", "panic")
        .current_dir(tmp.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(101), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.starts_with("error: internal error (a bug") && err.contains("-v for a backtrace"),
        "{err}"
    );
    let verbose = bin()
        .args(["analyze", "--robot", "youbot", "-v"])
        .env("PIPELINE_FAULT", "panic")
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&verbose.stderr);
    assert_eq!(verbose.status.code(), Some(101), "{err}");
    assert!(err.lines().count() > 3 && err.contains("main"), "{err}");
}
