//! The report in a real browser: headless Debian Chromium loads report.html, takes a screenshot,
//! and an injected check (added to a copy of the page only; the report itself has no scripts)
//! measures every figure's SVG. Console messages are read from Chromium's log.
//!
//! Without /usr/bin/chromium (or $CHROMIUM) the test fails when CI=true and is skipped otherwise;
//! `.ci/install-chromium.sh` installs it.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;
#[path = "fixtures/report/fixture.rs"]
mod fixture;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use fixture::{run_report, temp_dir, Options};
use serde_json::Value;

const FIGURES: [&str; 6] = [
    "fig-iterations",
    "fig-pairs",
    "fig-singular",
    "fig-cv",
    "fig-methods",
    "fig-histogram",
];

/// Measures the page after load and writes the result as JSON into <pre id="report-check">.
const CHECK_JS: &str = r#"
window.__errors = [];
window.addEventListener('error', function (e) {
  __errors.push(String(e.message || (e.target && (e.target.src || e.target.href)) || 'error'));
}, true);
window.addEventListener('load', function () {
  var out = { ready: document.readyState, errors: __errors,
    resources: performance.getEntriesByType('resource').map(function (r) { return r.name; }),
    innerWidth: window.innerWidth, scrollWidth: document.documentElement.scrollWidth,
    height: document.documentElement.scrollHeight, scripts: document.scripts.length, figures: [] };
  document.querySelectorAll('figure').forEach(function (f) {
    var svgs = f.querySelectorAll('svg');
    var o = { id: f.id, svgs: svgs.length };
    if (svgs.length) {
      var s = svgs[0], r = s.getBoundingClientRect(), b = s.getBBox(), t = s.querySelector('text');
      o.width = r.width; o.height = r.height; o.bboxWidth = b.width; o.bboxHeight = b.height;
      o.shapes = s.querySelectorAll('circle,rect,line,polyline,path,polygon').length;
      o.texts = s.querySelectorAll('text').length;
      o.textWidth = t ? t.getComputedTextLength() : 0;
    }
    out.figures.push(o);
  });
  var pre = document.createElement('pre');
  pre.id = 'report-check';
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
"#;

fn chromium() -> Option<PathBuf> {
    let path = std::env::var_os("CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| "/usr/bin/chromium".into());
    path.exists().then_some(path)
}

struct Run {
    stdout: String,
    stderr: String,
}

/// Runs headless Chromium with a fresh profile on `url` plus `extra` arguments.
fn chromium_run(
    exe: &Path,
    profile: &Path,
    width: u32,
    height: u32,
    extra: &[String],
    url: &str,
) -> Run {
    let _ = std::fs::remove_dir_all(profile);
    std::fs::create_dir_all(profile).unwrap();
    let mut child = Command::new(exe)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-quic",
            "--hide-scrollbars",
            "--enable-logging=stderr",
            "--v=0",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--window-size={width},{height}"))
        .args(extra)
        .arg(url)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting chromium");
    let (mut out, mut err) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut out, &mut s).ok();
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut err, &mut s).ok();
        s
    });
    // a guard against a hung browser, not a speed assertion
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > Duration::from_secs(180) {
            let _ = child.kill();
            panic!("chromium did not finish within 180 s on {url}");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let run = Run {
        stdout: t_out.join().unwrap(),
        stderr: t_err.join().unwrap(),
    };
    assert!(
        status.success(),
        "chromium failed ({status}) on {url}:\n{}",
        run.stderr
    );
    run
}

fn console_lines(stderr: &str) -> Vec<&str> {
    stderr.lines().filter(|l| l.contains(":CONSOLE")).collect()
}

fn unescape(s: &str) -> String {
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&amp;", "&")
}

/// Loads the injected-check copy of the page at `width` and returns the measurements.
fn measure(exe: &Path, dir: &Path, page: &str, width: u32) -> Value {
    let html = std::fs::read_to_string(dir.join(page)).unwrap();
    let csp = "<meta http-equiv=\"Content-Security-Policy\" content=\"";
    assert!(html.contains(csp), "{page} has no Content-Security-Policy");
    let check = html
        .replacen(csp, &format!("{csp}script-src 'unsafe-inline'; "), 1)
        .replacen("<head>", &format!("<head>\n<script>{CHECK_JS}</script>"), 1);
    let check_path = dir.join("check.html");
    std::fs::write(&check_path, check).unwrap();
    let run = chromium_run(
        exe,
        &dir.join(format!("profile-check-{width}")),
        width,
        900,
        &["--dump-dom".into()],
        &format!("file://{}", check_path.display()),
    );
    assert!(
        console_lines(&run.stderr).is_empty(),
        "console messages:\n{}",
        console_lines(&run.stderr).join("\n")
    );
    let start = run
        .stdout
        .find("<pre id=\"report-check\">")
        .unwrap_or_else(|| {
            panic!(
                "the page's load event never ran (no check output); stderr:\n{}",
                run.stderr
            )
        })
        + "<pre id=\"report-check\">".len();
    let end = start + run.stdout[start..].find("</pre>").unwrap();
    serde_json::from_str(&unescape(&run.stdout[start..end])).unwrap()
}

fn check_page(exe: &Path, dir: &Path, what: &str) {
    check_page_of(exe, dir, "report.html", &FIGURES, what);
}

/// Loads `dir/page` in Chromium: no console message, every figure of `figures` (in that order)
/// drawn at a sane size at desktop and phone width, a full-page screenshot, A4 printing.
fn check_page_of(exe: &Path, dir: &Path, page: &str, figures_expected: &[&str], what: &str) {
    let url = format!("file://{}", dir.join(page).display());

    // 1. the report itself: loads with no console message at all (CSP violations, SVG attribute
    //    errors and failed loads are console messages), and the DOM has every figure
    let run = chromium_run(
        exe,
        &dir.join("profile-plain"),
        1280,
        900,
        &["--dump-dom".into()],
        &url,
    );
    let console = console_lines(&run.stderr);
    assert!(
        console.is_empty(),
        "{what}: console messages on load:\n{}",
        console.join("\n")
    );
    for id in figures_expected {
        assert!(
            run.stdout.contains(&format!("<figure id=\"{id}\">")),
            "{what}: loaded DOM lacks {id}"
        );
    }

    // 2. measurements at desktop and at phone width (Chromium's headless minimum is 500 px)
    let mut page_height = 0.0;
    for width in [1280u32, 500] {
        let m = measure(exe, dir, page, width);
        assert_eq!(m["ready"], "complete", "{what}@{width}: {m}");
        assert_eq!(
            m["errors"].as_array().unwrap().len(),
            0,
            "{what}@{width}: errors {}",
            m["errors"]
        );
        assert_eq!(
            m["resources"].as_array().unwrap().len(),
            0,
            "{what}@{width}: fetched {}",
            m["resources"]
        );
        assert_eq!(m["scripts"], 1, "{what}: the page has scripts of its own");
        let inner = m["innerWidth"].as_f64().unwrap();
        assert!(
            m["scrollWidth"].as_f64().unwrap() <= inner + 1.0,
            "{what}@{width}: the page scrolls sideways ({} > {inner})",
            m["scrollWidth"]
        );
        let figures = m["figures"].as_array().unwrap();
        let ids: Vec<&str> = figures.iter().map(|f| f["id"].as_str().unwrap()).collect();
        assert_eq!(ids, figures_expected, "{what}: figures");
        for f in figures {
            let id = &f["id"];
            assert_eq!(f["svgs"], 1, "{what}@{width}: {id} has no svg");
            let (w, h) = (f["width"].as_f64().unwrap(), f["height"].as_f64().unwrap());
            assert!(
                w >= 0.8 * inner.min(760.0) - 40.0 && h >= 0.3 * w,
                "{what}@{width}: {id} drawn at {w}×{h}"
            );
            assert!(w <= inner, "{what}@{width}: {id} wider than the page");
            // the drawing itself fills the plot, not just a corner of it (user units: 760 × 360)
            assert!(
                f["bboxWidth"].as_f64().unwrap() >= 400.0
                    && f["bboxHeight"].as_f64().unwrap() >= 200.0,
                "{what}@{width}: {id} content bbox {}×{}",
                f["bboxWidth"],
                f["bboxHeight"]
            );
            assert!(
                f["shapes"].as_u64().unwrap() >= 10,
                "{what}@{width}: {id} has {} shapes",
                f["shapes"]
            );
            assert!(
                f["texts"].as_u64().unwrap() >= 5,
                "{what}@{width}: {id} has {} labels",
                f["texts"]
            );
            assert!(
                f["textWidth"].as_f64().unwrap() > 1.0,
                "{what}@{width}: {id}'s text did not render"
            );
        }
        if width == 1280 {
            page_height = m["height"].as_f64().unwrap();
        }
    }

    // 3. a full-page screenshot
    let png = dir.join(page.replace(".html", ".png"));
    let _ = std::fs::remove_file(&png);
    let height = (page_height.ceil() as u32).clamp(900, 16000);
    chromium_run(
        exe,
        &dir.join("profile-shot"),
        1280,
        height,
        &[format!("--screenshot={}", png.display())],
        &url,
    );
    let bytes = std::fs::read(&png).unwrap_or_else(|e| panic!("{what}: no screenshot: {e}"));
    assert_eq!(
        &bytes[..8],
        b"\x89PNG\r\n\x1a\n",
        "{what}: screenshot is not a PNG"
    );
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    assert_eq!((w, h), (1280, height), "{what}: screenshot size");
    // a blank page of this size compresses to a few kB; a drawn report does not
    assert!(
        bytes.len() > 40_000,
        "{what}: screenshot is only {} bytes: blank?",
        bytes.len()
    );
    println!(
        "{what}: screenshot {} ({w}×{h}, {} bytes)",
        png.display(),
        bytes.len()
    );

    // 4. it prints on A4 (the page's @page rule): every page of Chromium's PDF is 595 × 842 pt
    let pdf = dir.join(page.replace(".html", ".pdf"));
    let _ = std::fs::remove_file(&pdf);
    chromium_run(
        exe,
        &dir.join("profile-pdf"),
        1280,
        900,
        &[
            "--no-pdf-header-footer".into(),
            format!("--print-to-pdf={}", pdf.display()),
        ],
        &url,
    );
    let bytes = std::fs::read(&pdf).unwrap_or_else(|e| panic!("{what}: no PDF: {e}"));
    let text = String::from_utf8_lossy(&bytes);
    let boxes: Vec<&str> = text
        .match_indices("/MediaBox [")
        .map(|(i, _)| &text[i + 11..i + 11 + text[i + 11..].find(']').unwrap()])
        .collect();
    assert!(!boxes.is_empty(), "{what}: PDF has no pages");
    for b in &boxes {
        let v: Vec<f64> = b.split_whitespace().map(|x| x.parse().unwrap()).collect();
        assert!(
            (v[2] - 595.0).abs() < 1.5 && (v[3] - 842.0).abs() < 1.5,
            "{what}: page is not A4: [{b}]"
        );
    }
    println!("{what}: prints on {} A4 pages", boxes.len());
    if let Some(out) = std::env::var_os("REPORT_SCREENSHOT_OUT").filter(|_| what == "sample") {
        std::fs::copy(&png, out).unwrap();
    }
}

fn browser_or_skip() -> Option<PathBuf> {
    match chromium() {
        Some(exe) => Some(exe),
        None if std::env::var("CI").is_ok_and(|v| v == "true") => {
            panic!("chromium is not installed (expected /usr/bin/chromium or $CHROMIUM): run .ci/install-chromium.sh")
        }
        None => {
            eprintln!("SKIPPED: chromium not found at /usr/bin/chromium (set $CHROMIUM or run .ci/install-chromium.sh)");
            None
        }
    }
}

#[test]
fn fixture_report_renders_in_chromium() {
    let Some(exe) = browser_or_skip() else { return };
    let fx = fixture::write(
        &temp_dir("browser-fixture"),
        &Options {
            odd_scan: Some("<script>alert(1)</script>".into()),
            ..Options::default()
        },
    );
    let (ok, err) = run_report(&fx.dir);
    assert!(ok, "{err}");
    // the fixture's identification.json has no model candidates: no CV curve
    let figures: Vec<&str> = FIGURES.into_iter().filter(|f| *f != "fig-cv").collect();
    check_page_of(&exe, &fx.dir, "report.html", &figures, "fixture");
    // the markup in the scan name was shown as text: the page's text has it, the DOM has no such element
    let url = format!("file://{}", fx.dir.join("report.html").display());
    let run = chromium_run(
        &exe,
        &fx.dir.join("profile-dom"),
        1280,
        900,
        &["--dump-dom".into()],
        &url,
    );
    assert!(!run.stdout.contains("<script>alert(1)</script>"));
    assert!(run.stdout.contains("&lt;script&gt;alert(1)&lt;/script&gt;"));
}

/// The sample session's real output, when `pipeline run data/raw/session1` has made it
/// (data/derived/ is not committed); or any output folder named by $REPORT_SAMPLE_DIR.
#[test]
fn sample_report_renders_in_chromium() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let sample = std::env::var_os("REPORT_SAMPLE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("data/derived/session1"));
    if !sample.join("identification.json").exists() {
        eprintln!(
            "SKIPPED: no sample output at {} (run `pipeline run data/raw/session1` first)",
            sample.display()
        );
        return;
    }
    let Some(exe) = browser_or_skip() else { return };
    // work on a copy: the test must not write into the data folder
    let dir = temp_dir("browser-sample");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    for f in [
        "markers.parquet",
        "distances.parquet",
        "identification.json",
    ] {
        std::fs::copy(sample.join(f), dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    }
    let (ok, err) = run_report(&dir);
    assert!(ok, "{err}");
    check_page(&exe, &dir, "sample");
}

/// A session of thousands of poses (2 500 centres, 30 000 pairs): the report stays small (the
/// pair figure draws a sample and the extremes, the markers table lists 500 rows) and renders in
/// Chromium as the others do.
#[test]
fn a_large_session_report_stays_small_and_renders_in_chromium() {
    let dir = temp_dir("browser-large");
    let _ = std::fs::remove_dir_all(&dir);
    let (session, out) = (dir.join("session"), dir.join("out"));
    common::run_ok(&[
        "simulate",
        "--robot",
        "ur-like",
        "--centres",
        "--scans",
        "2500",
        "--out",
        session.to_str().unwrap(),
        "-q",
    ]);
    common::run_ok(&[
        "run",
        session.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        html.len() < 1_500_000,
        "report.html is {} bytes",
        html.len()
    );
    assert!(html.contains("… and 2000 more rows: every row is in markers.parquet"));
    assert!(
        html.contains("Of the 30000 pairs, "),
        "the pair figure says it is a sample"
    );
    let Some(exe) = browser_or_skip() else { return };
    check_page(&exe, &out, "large session");
}

/// fleet.html of two robots, two dated sessions each (instrument sessions, `simulate
/// --centres`): every figure drawn, like the report's.
#[test]
fn fleet_page_renders_in_chromium() {
    let dir = temp_dir("browser-fleet");
    let _ = std::fs::remove_dir_all(&dir);
    let root = dir.join("plant");
    for (i, (robot, id, date)) in [
        ("youbot", "cell1", "2026-02-01"),
        ("youbot", "cell1", "2026-06-01"),
        ("ur-like", "cell2", "2026-03-01"),
        ("ur-like", "cell2", "2026-07-01"),
    ]
    .into_iter()
    .enumerate()
    {
        let session = root.join(format!("{id}-{date}"));
        common::centres_session(&session, robot, 30, i as u64 + 1, None);
        common::set_identity(&session, id, date);
    }
    let out = dir.join("fleet");
    common::run_ok(&[
        "fleet",
        root.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]);
    let Some(exe) = browser_or_skip() else { return };
    check_page_of(
        &exe,
        &out,
        "fleet.html",
        &[
            "fig-accuracy-0",
            "fig-combinations-0",
            "fig-accuracy-1",
            "fig-combinations-1",
        ],
        "fleet",
    );
}
