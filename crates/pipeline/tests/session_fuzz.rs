//! Session fuzz test (issue 12): random mutations of a tiny session — session.toml, robot.toml,
//! joints.csv, centres.csv, pairs.csv and the files themselves (truncation, wrong types, NaN,
//! huge numbers, BOM, CRLF, duplicate rows, missing files, symlinks, directories for files,
//! unreadable files) — each run through the real binary. Asserted for every case:
//!
//! - no panic, no signal: the exit code is 0 or 1;
//! - a failing run prints exactly one line, `error: …`, that names a file of the session or the
//!   output folder;
//! - a successful run's outputs are complete and agree: markers.parquet, identification.json and
//!   summary.json on the number of scans (total, used), distances.parquet, identification.json
//!   and summary.json on the number of pairs (training, validation); calibrated_robot.toml reads.
//!
//! Fixed seed. `FUZZ_CASES` overrides the number of cases; `FUZZ_REPORT=path` writes the tally
//! (cases, exit codes, errors by kind) as JSON. The long variant is `#[ignore]`d:
//! `cargo test -p pipeline --test session_fuzz -- --ignored` (10 000 cases; docs/reliability.md).
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use common::*;
use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TEXT_FILES: &[&str] = &[
    "session.toml",
    "robot.toml",
    "joints.csv",
    "centres.csv",
    "pairs.csv",
];
use common::OUTPUTS;

const WEIRD_NUMBERS: &[&str] = &[
    "nan",
    "NaN",
    "inf",
    "-inf",
    "-1",
    "0",
    "-0",
    "1e308",
    "-1e308",
    "1e-320",
    "99999999999999999999999",
    "1.5",
    "\"12\"",
    "true",
    "[1, 2]",
    "{}",
    "",
    "0x10",
    "1_000",
    "x",
    "1,5",
];

const WEIRD_STRINGS: &[&str] = &[
    "",
    "nonexistent",
    "..",
    "/",
    "scans",
    "robot.toml",
    "joints.csv",
    "session.toml",
    "pairs.csv",
    "centres.csv",
    "deg",
    "rad",
    "m",
    "cm",
    "in",
    "MM",
    "from-first",
    "chain",
    "all",
    "template",
    "sphere",
    "revolute",
    "prismatic",
    "é\u{0}",
];

const KEY_LINES: &[&str] = &[
    "huber = {n}",
    "max_iterations = {n}",
    "validation = {n}",
    "joint_repeatability_deg = {n}",
    "pairs = \"{s}\"",
    "anchor = \"{s}\"",
    "anchor = \"0003\"",
    "pairs = \"from-first\"",
    "pairs = \"chain\"",
    "pairs = \"pairs.csv\"",
    "[identification]\nhuber = {n}",
    "[identification]\nmax_iterations = {n}",
    "[scanner]\nlength_unit = \"{s}\"\norigin = [{n}, 0, 0]",
    "centres = \"centres.csv\"",
    "limit = [-1, 1]",
    "[[joints]]\nname = \"extra\"\ntype = \"revolute\"\naxis = [0, 0, 1]\npoint = [{n}, 0, 0]",
    "[tool]\npoint = [{n}, 0, 0]",
    "length_unit = \"{s}\"",
    "angle_unit = \"{s}\"",
    "unknown_key = 1",
];

#[derive(Default)]
struct Tally {
    cases: usize,
    ok: usize,
    /// runs that exited 0 saying their accuracy is a defect
    defects: usize,
    errors: usize,
    by_kind: BTreeMap<String, usize>,
    mutations: BTreeMap<String, usize>,
    failures: Vec<String>,
}

/// One random session: the base session copied and mutated 1–3 times. Returns the names of the
/// mutations applied.
fn mutate(dir: &Path, rng: &mut ChaCha8Rng) -> Vec<String> {
    let mut applied = Vec::new();
    if rng.random_bool(0.3) {
        // an explicit pairs file and a centres file to mutate too
        let mut csv = String::from("scan_a,scan_b\n");
        for _ in 0..rng.random_range(0..40) {
            csv.push_str(&format!(
                "{:04},{:04}\n",
                rng.random_range(0..14),
                rng.random_range(0..14)
            ));
        }
        std::fs::write(dir.join("pairs.csv"), csv).unwrap();
        std::fs::write(dir.join("centres.csv"), "scan,x,y,z\n0001,1,2,3\n").unwrap();
    }
    for _ in 0..rng.random_range(1..=3) {
        let kind = rng.random_range(0..20);
        let name = match kind {
            0..=9 => text_mutation(dir, rng),
            10..=13 => option_mutation(dir, rng),
            _ => file_mutation(dir, rng),
        };
        applied.push(name);
    }
    applied
}

/// A session.toml option set to a random value where it belongs: the file ends with its
/// `[measurement]` table, so measurement keys are appended and `[identification]` follows.
fn option_mutation(dir: &Path, rng: &mut ChaCha8Rng) -> String {
    let path = dir.join("session.toml");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return "session.toml option: absent".into();
    };
    let numbers: Vec<&str> = WEIRD_NUMBERS
        .iter()
        .copied()
        .chain(["3.0", "1", "20", "0.25", "0.5", "0.001", "1e-9", "10000"])
        .collect();
    let (table, key) = *[
        ("identification", "huber"),
        ("identification", "max_iterations"),
        ("measurement", "validation"),
        ("measurement", "joint_repeatability_deg"),
        ("measurement", "pairs"),
        ("measurement", "anchor"),
    ]
    .choose(rng)
    .unwrap();
    let value = match key {
        "pairs" => format!(
            "\"{}\"",
            pick(
                rng,
                &["all", "from-first", "chain", "pairs.csv", "nope", ""]
            )
        ),
        "anchor" => format!(
            "\"{}\"",
            pick(rng, &["0001", "0003", "0012", "0099", "", "x"])
        ),
        _ => pick(rng, &numbers).to_string(),
    };
    // the simulated file already has joint_repeatability_deg: replace it, or append
    let line = format!("{key} = {value}");
    let mut out: String = text
        .lines()
        .filter(|l| !l.starts_with(&format!("{key} =")))
        .map(|l| format!("{l}\n"))
        .collect();
    match table {
        "measurement" => out.push_str(&format!("{line}\n")),
        _ => out.push_str(&format!("\n[identification]\n{line}\n")),
    }
    std::fs::write(&path, out).unwrap();
    format!("session.toml option: {key}")
}

fn pick<'a>(rng: &mut ChaCha8Rng, items: &[&'a str]) -> &'a str {
    items.choose(rng).unwrap()
}

fn fill(template: &str, rng: &mut ChaCha8Rng) -> String {
    template
        .replace("{n}", pick(rng, WEIRD_NUMBERS))
        .replace("{s}", pick(rng, WEIRD_STRINGS))
}

fn text_mutation(dir: &Path, rng: &mut ChaCha8Rng) -> String {
    let file = *[
        "session.toml",
        "session.toml",
        "robot.toml",
        "robot.toml",
        "joints.csv",
        "joints.csv",
        "pairs.csv",
        "centres.csv",
    ]
    .choose(rng)
    .unwrap();
    let path = dir.join(file);
    let Ok(bytes) = std::fs::read(&path) else {
        return format!("{file}: absent");
    };
    let text = String::from_utf8_lossy(&bytes).to_string();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let op = rng.random_range(0..12);
    let (what, new): (&str, Vec<u8>) = match op {
        0 => {
            let at = rng.random_range(0..=bytes.len());
            ("truncated", bytes[..at].to_vec())
        }
        1 if !lines.is_empty() => {
            let i = rng.random_range(0..lines.len());
            lines.remove(i);
            ("line deleted", join(&lines))
        }
        2 if !lines.is_empty() => {
            let i = rng.random_range(0..lines.len());
            let l = lines[i].clone();
            lines.insert(i, l);
            ("line duplicated", join(&lines))
        }
        3 if lines.len() > 1 => {
            let (i, j) = (
                rng.random_range(0..lines.len()),
                rng.random_range(0..lines.len()),
            );
            lines.swap(i, j);
            ("lines swapped", join(&lines))
        }
        4 | 5 => (
            "number replaced",
            replace_token(&text, rng, true).into_bytes(),
        ),
        6 => (
            "string replaced",
            replace_token(&text, rng, false).into_bytes(),
        ),
        7 => {
            let line = fill(pick(rng, KEY_LINES), rng);
            let at = rng.random_range(0..=lines.len());
            lines.insert(at, line);
            ("line inserted", join(&lines))
        }
        8 => {
            let mut b = b"\xEF\xBB\xBF".to_vec();
            b.extend_from_slice(&bytes);
            ("BOM", b)
        }
        9 => ("CRLF", text.replace('\n', "\r\n").into_bytes()),
        10 => {
            let mut b = bytes.clone();
            for _ in 0..rng.random_range(1..20) {
                b.push(rng.random());
            }
            ("garbage appended", b)
        }
        _ => ("emptied", Vec::new()),
    };
    std::fs::write(&path, new).unwrap();
    format!("{file}: {what}")
}

fn join(lines: &[String]) -> Vec<u8> {
    let mut s = lines.join("\n");
    s.push('\n');
    s.into_bytes()
}

/// Replaces one number (digits, maybe signed/decimal) or one quoted string of `text`.
fn replace_token(text: &str, rng: &mut ChaCha8Rng, number: bool) -> String {
    let b = text.as_bytes();
    let mut spans = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if number && (b[i].is_ascii_digit() || b[i] == b'-') {
            let s = i;
            i += 1;
            while i < b.len() && (b[i].is_ascii_digit() || b[i] == b'.' || b[i] == b'e') {
                i += 1;
            }
            spans.push((s, i));
        } else if !number && b[i] == b'"' {
            let s = i + 1;
            i += 1;
            while i < b.len() && b[i] != b'"' {
                i += 1;
            }
            spans.push((s, i.min(b.len())));
            i += 1;
        } else {
            i += 1;
        }
    }
    let Some(&(s, e)) = spans.choose(rng) else {
        return text.to_string();
    };
    let with = if number {
        pick(rng, WEIRD_NUMBERS)
    } else {
        pick(rng, WEIRD_STRINGS)
    };
    format!("{}{}{}", &text[..s], with, &text[e..])
}

fn file_mutation(dir: &Path, rng: &mut ChaCha8Rng) -> String {
    let scans: Vec<PathBuf> = std::fs::read_dir(dir.join("scans"))
        .map(|r| r.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    let mut targets: Vec<PathBuf> = TEXT_FILES.iter().map(|f| dir.join(f)).collect();
    targets.extend(scans.iter().cloned());
    targets.push(dir.join("scans"));
    let target = targets.choose(rng).unwrap().clone();
    let rel = target
        .strip_prefix(dir)
        .unwrap()
        .to_string_lossy()
        .to_string();
    let remove = |p: &Path| {
        if p.is_dir() && !p.is_symlink() {
            let _ = std::fs::remove_dir_all(p);
        } else {
            let _ = std::fs::remove_file(p);
        }
    };
    let op = rng.random_range(0..10);
    let what = match op {
        0 => {
            remove(&target);
            "removed"
        }
        1 => {
            remove(&target);
            std::fs::create_dir_all(&target).unwrap();
            "a folder instead"
        }
        2 => {
            remove(&target);
            std::os::unix::fs::symlink(dir.join("nowhere"), &target).unwrap();
            "dangling symlink"
        }
        3 => {
            remove(&target);
            std::os::unix::fs::symlink(&target, &target).unwrap();
            "symlink loop"
        }
        4 => {
            // a symlink to another file of the session (or a scan to another scan)
            let other = if let Some(s) = scans.choose(rng) {
                s.clone()
            } else {
                dir.join("robot.toml")
            };
            if other != target {
                remove(&target);
                std::os::unix::fs::symlink(&other, &target).unwrap();
            }
            "symlink to another file"
        }
        5 => {
            use std::os::unix::fs::PermissionsExt;
            let _ = std::fs::set_permissions(&target, std::fs::Permissions::from_mode(0o000));
            "unreadable (no effect as root)"
        }
        6 if !scans.is_empty() => {
            // renamed scan: unpadded id, other letter case, or a second file of one id
            let s = scans.choose(rng).unwrap();
            let stem = s.file_stem().unwrap().to_string_lossy().to_string();
            let new = match rng.random_range(0..3) {
                0 => stem.trim_start_matches('0').to_string() + ".ply",
                1 => stem.clone() + ".PLY",
                _ => "x y.ply".to_string(),
            };
            let _ = std::fs::rename(s, dir.join("scans").join(new));
            "scan renamed"
        }
        7 if !scans.is_empty() => {
            let s = scans.choose(rng).unwrap();
            if let Ok(b) = std::fs::read(s) {
                let at = rng.random_range(0..=b.len());
                std::fs::write(s, &b[..at]).unwrap();
            }
            "scan truncated"
        }
        8 if !scans.is_empty() => {
            let s = scans.choose(rng).unwrap();
            if let Ok(mut b) = std::fs::read(s) {
                // flip bytes in the header or the body
                for _ in 0..rng.random_range(1..8) {
                    if b.is_empty() {
                        break;
                    }
                    let i = rng.random_range(0..b.len().min(400));
                    b[i] = rng.random();
                }
                std::fs::write(s, b).unwrap();
            }
            "scan bytes flipped"
        }
        _ => {
            if !scans.is_empty() {
                let s = scans.choose(rng).unwrap();
                let _ = std::fs::copy(s, dir.join("scans/0099.ply"));
            }
            "scan copied under a new id"
        }
    };
    format!("file {}: {what}", if op >= 6 { "scans/*" } else { &rel })
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let p = entry.unwrap().path();
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_tree(&p, &dest);
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

/// The kind of an error, for the tally: the file it names first and the first words of what
/// it says, with positions and numbers left out.
fn error_kind(line: &str, case: &Path) -> String {
    let rest = line.trim_start_matches("error: ");
    let rest = rest.replace(&case.to_string_lossy().to_string(), "");
    let (file, message) = rest.split_once(": ").unwrap_or(("?", &rest));
    let file = file.trim_start_matches('/');
    let file = if file.starts_with("session/scans")
        || file.starts_with("session/") && !file.contains('.')
    {
        "session/<scans or folder>"
    } else {
        file
    };
    let mut words = Vec::new();
    for w in message.split_whitespace() {
        if w.starts_with('`') || w.starts_with('"') || w.starts_with('[') {
            words.push("…");
        } else if w.chars().any(|c| c.is_ascii_digit()) {
            if words.last() != Some(&"#") {
                words.push("#");
            }
        } else if !matches!(w, "line" | "column") {
            words.push(w);
        }
        if words.len() >= 5 {
            break;
        }
    }
    format!("{file}: {}", words.join(" "))
}

/// Checks one successful run's outputs against each other; returns what disagrees.
fn check_outputs(out: &Path) -> Result<(), String> {
    for f in OUTPUTS {
        if !out.join(f).is_file() {
            return Err(format!("{f} missing"));
        }
    }
    let ident = read_json(&out.join("identification.json"));
    let summary = read_json(&out.join("summary.json"));
    // rows, not scan ids: a scan's PLY and its centres.csv row are two rows (one not used)
    let status = str_column(&out.join("markers.parquet"), "status");
    let pairs = pairs_of(out);
    let total = status.len() as u64;
    let used = status.iter().filter(|s| s.as_deref() == Some("ok")).count() as u64;
    let train = pairs.iter().filter(|p| p.2 == "train").count() as u64;
    let val = pairs.len() as u64 - train;
    let n = |v: &serde_json::Value| v.as_u64();
    let checks = [
        (
            "identification scans.total",
            n(&ident["scans"]["total"]),
            total,
        ),
        (
            "identification scans.used",
            n(&ident["scans"]["used"]),
            used,
        ),
        ("summary scans.total", n(&summary["scans"]["total"]), total),
        ("summary scans.used", n(&summary["scans"]["used"]), used),
        (
            "identification training.pairs",
            n(&ident["training"]["pairs"]),
            train,
        ),
        (
            "summary training.pairs",
            n(&summary["training"]["pairs"]),
            train,
        ),
    ];
    for (what, got, expected) in checks {
        if got != Some(expected) {
            return Err(format!("{what} = {got:?}, tables say {expected}"));
        }
    }
    let ident_val = n(&ident["validation"]["pairs"]).unwrap_or(0);
    let summary_val = n(&summary["validation"]["pairs"]).unwrap_or(0);
    if ident_val != val || summary_val != val {
        return Err(format!(
            "validation pairs: identification {ident_val}, summary {summary_val}, table {val}"
        ));
    }
    let toml = std::fs::read_to_string(out.join("calibrated_robot.toml")).unwrap();
    calib::Robot::from_toml_str(&toml).map_err(|e| format!("calibrated_robot.toml: {e}"))?;
    Ok(())
}

fn fuzz(cases: usize, seed: u64) {
    let tmp = tempfile::tempdir().unwrap();
    let only = std::env::var("FUZZ_ONLY").is_ok();
    let tmp_path = if only {
        tmp.keep()
    } else {
        tmp.path().to_path_buf()
    };
    let tmp = TmpPath(tmp_path);
    let base = simulate(tmp.path(), 12, 40, &["--cap-points", "400"]);
    let base_out = tmp.path().join("base_out");
    run_ok(&run_args(&base, &base_out));
    check_outputs(&base_out).unwrap();

    let tally = Mutex::new(Tally::default());
    let next = std::sync::atomic::AtomicUsize::new(0);
    let threads = 2;
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| loop {
                let mut k = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                if k >= cases {
                    break;
                }
                // FUZZ_ONLY=k: that case alone, its folder kept (to look at a failure)
                let only = std::env::var("FUZZ_ONLY").ok().and_then(|v| v.parse().ok());
                if let Some(o) = only {
                    if k > 0 {
                        break;
                    }
                    k = o;
                }
                let mut rng = ChaCha8Rng::seed_from_u64(
                    seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
                );
                let case = tmp.path().join(format!("case{k}"));
                let session = case.join("session");
                let out = case.join("out");
                copy_tree(&base, &session);
                // the base run's cache: unchanged scans are not fitted again
                copy_tree(
                    &base_out.join(".pipeline/markers"),
                    &out.join(".pipeline/markers"),
                );
                let applied = mutate(&session, &mut rng);
                let o = bin()
                    .args(run_args(&session, &out))
                    .args(["-q", "--jobs", "1"])
                    .output()
                    .unwrap();
                let err = String::from_utf8_lossy(&o.stderr).to_string();
                let mut t = tally.lock().unwrap();
                t.cases += 1;
                for a in &applied {
                    *t.mutations.entry(a.clone()).or_default() += 1;
                }
                let what = format!("case {k} ({}): ", applied.join("; "));
                match o.status.code() {
                    Some(0) => {
                        t.ok += 1;
                        // the one thing a run that succeeds may say on stderr: that its
                        // accuracy is a defect and the nominal was kept, as identification.json
                        // says (issue 44)
                        let defect = || {
                            let id: serde_json::Value = serde_json::from_str(
                                &std::fs::read_to_string(out.join("identification.json"))
                                    .unwrap_or_default(),
                            )
                            .unwrap_or_default();
                            id["accuracy"]["status"] == "defect"
                        };
                        let warned = err.trim_end().lines().count() == 1
                            && err.starts_with("warning: ")
                            && err.contains("the nominal robot was kept");
                        if !(err.trim().is_empty() || warned && defect()) {
                            t.failures.push(format!("{what}exit 0 but stderr: {err}"));
                        }
                        if warned {
                            t.defects += 1;
                        }
                        if let Err(e) = check_outputs(&out) {
                            t.failures.push(format!("{what}outputs disagree: {e}"));
                        }
                    }
                    Some(1) => {
                        t.errors += 1;
                        let line = err.trim_end();
                        let names_file = line.contains(&*case.to_string_lossy());
                        if line.lines().count() != 1 || !line.starts_with("error: ") || !names_file
                        {
                            t.failures
                                .push(format!("{what}not one line naming a file: {err}"));
                        }
                        *t.by_kind.entry(error_kind(line, &case)).or_default() += 1;
                    }
                    code => t.failures.push(format!("{what}exit {code:?}: {err}")),
                }
                drop(t);
                // make the unreadable readable again so that the folder can go
                let _ = std::process::Command::new("chmod")
                    .args(["-R", "u+rwX"])
                    .arg(&case)
                    .status();
                if only.is_some() {
                    eprintln!("case {k} kept in {}", case.display());
                } else {
                    let _ = std::fs::remove_dir_all(&case);
                }
            });
        }
    });
    let t = tally.into_inner().unwrap();
    let report = serde_json::json!({
        "seed": seed,
        "cases": t.cases,
        "exit_0": t.ok,
        "exit_1": t.errors,
        "exit_0_defect": t.defects,
        "failures": t.failures.len(),
        "errors_by_kind": t.by_kind,
        "mutations": t.mutations,
    });
    eprintln!("{}", serde_json::to_string_pretty(&report).unwrap());
    if let Some(path) = std::env::var_os("FUZZ_REPORT") {
        std::fs::write(path, serde_json::to_string_pretty(&report).unwrap()).unwrap();
    }
    assert!(
        t.failures.is_empty(),
        "{} of {} cases failed:\n{}",
        t.failures.len(),
        t.cases,
        t.failures.join("\n")
    );
    if std::env::var("FUZZ_ONLY").is_ok() {
        return;
    }
    assert_eq!(t.cases, cases);
    // the mutations must reach both outcomes, or the test checks nothing
    assert!(t.ok > 0 && t.errors > 0, "ok {} errors {}", t.ok, t.errors);
}

/// The fuzz folder (removed at the end unless FUZZ_ONLY keeps it).
struct TmpPath(PathBuf);
impl TmpPath {
    fn path(&self) -> &Path {
        &self.0
    }
}

fn cases_from_env(default: usize) -> usize {
    std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
fn session_fuzz_no_input_crashes_a_run_or_is_misread() {
    fuzz(cases_from_env(600), 12);
}

#[test]
#[ignore = "long: 10 000 cases (about an hour on 2 cores); docs/reliability.md"]
fn session_fuzz_long() {
    fuzz(cases_from_env(10_000), 1012);
}
