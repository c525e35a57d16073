//! `pipeline report DIR` on synthetic output folders that follow the output contract.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
#[path = "fixtures/report/fixture.rs"]
mod fixture;

use fixture::{run_report, stats, temp_dir, Options};
use serde_json::Value;

fn read(dir: &std::path::Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + b.abs())
}

#[test]
fn report_has_every_figure_and_table_and_summary_matches_the_tables() {
    let fx = fixture::write(&temp_dir("full"), &Options::default());
    let (ok, err) = run_report(&fx.dir);
    assert!(ok, "pipeline report failed: {err}");
    let html = read(&fx.dir, "report.html");
    for id in [
        "fig-iterations",
        "fig-pairs",
        "fig-singular",
        "fig-methods",
        "fig-histogram",
    ] {
        let at = html
            .find(&format!("<figure id=\"{id}\">"))
            .unwrap_or_else(|| panic!("no figure {id}"));
        let end = at + html[at..].find("</figure>").unwrap();
        let fig = &html[at..end];
        assert!(
            fig.contains("<svg ") && fig.contains("</svg>"),
            "{id} has no svg"
        );
        assert!(
            fig.matches("<circle").count() + fig.matches("<rect").count() > 10,
            "{id} draws nothing"
        );
    }
    // every joint of Table 1, nominal and identified
    for j in ["a1", "a2", "a3", "a4", "a5"] {
        assert!(
            html.contains(&format!("<th scope=\"row\" rowspan=\"2\">{j}</th>")),
            "joint {j} missing from Table 1"
        );
    }
    assert_eq!(html.matches("<td>identified</td>").count(), 5);
    // every method of the identifiability table, in the contract's order
    let pos: Vec<usize> = [
        "rotate-joint",
        "from-initial",
        "adjacent-locked",
        "combined",
        "random",
        "session",
    ]
    .iter()
    .map(|m| {
        html.find(&format!("<th scope=\"row\">{m}</th>"))
            .unwrap_or_else(|| panic!("method {m} missing"))
    })
    .collect();
    assert!(pos.windows(2).all(|w| w[0] < w[1]), "methods out of order");
    // one scatter point per pair and state (before + after) in the per-pair figure
    let at = html.find("<figure id=\"fig-pairs\">").unwrap();
    let fig = &html[at..at + html[at..].find("</figure>").unwrap()];
    assert_eq!(
        fig.matches("<circle").count(),
        2 * fx.pairs.len() + 3,
        "2 points per pair + 3 legend marks"
    );

    // marker table: flagged scans first, each with its reason
    let markers = &html[html.find("<section id=\"markers\">").unwrap()..];
    let first_ok = fx
        .ok
        .iter()
        .map(|s| markers.find(&format!(">{s}</td>")).unwrap())
        .min()
        .unwrap();
    for f in &fx.flagged {
        let at = markers
            .find(&format!(">{f}</td>"))
            .unwrap_or_else(|| panic!("flagged scan {f} missing"));
        assert!(
            at < first_ok,
            "flagged scan {f} is not listed before the used scans"
        );
    }
    assert!(markers.contains("no marker found: best sphere fit has 212 inliers (&lt; 500)"));
    assert_eq!(
        markers.matches("<tr class=\"flag\">").count(),
        fx.flagged.len()
    );

    // summary.json: the headline numbers, equal to the contract files' numbers
    let s: Value = serde_json::from_str(&read(&fx.dir, "summary.json")).unwrap();
    let id = &fx.identification;
    assert_eq!(s["robot"], id["robot"]);
    assert_eq!(s["rank"], id["rank"]);
    assert_eq!(s["parameters"], id["parameters"]);
    assert_eq!(s["iterations"], 4);
    assert_eq!(
        s["scans"]["flagged"].as_u64().unwrap() as usize,
        fx.flagged.len()
    );
    assert_eq!(
        s["flagged_scans"].as_array().unwrap().len(),
        fx.flagged.len()
    );
    for set in ["training", "validation"] {
        for when in ["before", "after"] {
            for (k, k_out) in [("mean", "mean_mm"), ("rms", "rms_mm"), ("max", "max_mm")] {
                let want = id[set][when][k].as_f64().unwrap();
                let got = s[set][when][k_out].as_f64().unwrap();
                assert!(close(got, want), "{set}.{when}.{k}: {got} vs {want}");
            }
        }
    }
    let v = &s["validation"];
    let imp = v["improvement_rms"].as_f64().unwrap();
    assert!(close(
        imp,
        v["before"]["rms_mm"].as_f64().unwrap() / v["after"]["rms_mm"].as_f64().unwrap()
    ));
    // the verdict's yardstick is the scanner's noise: the median sphere-fit residual
    assert!(close(
        s["scanner_noise_mm"].as_f64().unwrap(),
        fx.scanner_noise
    ));
    assert!(close(
        s["noise_level_mm"].as_f64().unwrap(),
        fx.scanner_noise
    ));
    assert!(close(s["distance_sigma_mm"].as_f64().unwrap(), 0.03));
    // the page shows the same validation RMS as summary.json, in its fixed format
    let rms_after = format!("{:.3}", v["after"]["rms_mm"].as_f64().unwrap());
    assert!(html.contains(&format!("Validation error {rms_after} mm RMS")));
    assert!(html.contains("rigid motion of its base"));
}

#[test]
fn rerunning_changes_no_byte_and_output_does_not_depend_on_the_folder() {
    let a = fixture::write(&temp_dir("det-a"), &Options::default());
    let b = fixture::write(&temp_dir("det-b-other-name"), &Options::default());
    assert!(run_report(&a.dir).0);
    let html1 = std::fs::read(a.dir.join("report.html")).unwrap();
    let json1 = std::fs::read(a.dir.join("summary.json")).unwrap();
    let mtime1 = std::fs::metadata(a.dir.join("report.html"))
        .unwrap()
        .modified()
        .unwrap();
    assert!(run_report(&a.dir).0);
    assert_eq!(std::fs::read(a.dir.join("report.html")).unwrap(), html1);
    assert_eq!(std::fs::read(a.dir.join("summary.json")).unwrap(), json1);
    // nothing changed, so the file was not even rewritten
    assert_eq!(
        std::fs::metadata(a.dir.join("report.html"))
            .unwrap()
            .modified()
            .unwrap(),
        mtime1
    );
    assert!(run_report(&b.dir).0);
    assert_eq!(std::fs::read(b.dir.join("report.html")).unwrap(), html1);
    assert_eq!(std::fs::read(b.dir.join("summary.json")).unwrap(), json1);
    // no temporary files left behind
    for dir in [&a.dir, &b.dir] {
        let names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(
            names.iter().all(|n| !n.ends_with(".tmp")),
            "left over: {names:?}"
        );
    }
}

#[test]
fn a_scan_name_with_script_markup_is_shown_as_text() {
    let name = "<script>alert(\"x\")</script>&<b>0099";
    let fx = fixture::write(
        &temp_dir("escape"),
        &Options {
            odd_scan: Some(name.to_owned()),
            ..Options::default()
        },
    );
    assert!(
        fx.pairs.iter().any(|p| p.a == name || p.b == name),
        "fixture should use the odd scan in a pair"
    );
    let (ok, err) = run_report(&fx.dir);
    assert!(ok, "{err}");
    let html = read(&fx.dir, "report.html");
    assert!(
        !html.to_ascii_lowercase().contains("<script"),
        "markup from a scan name reached the page"
    );
    assert!(!html.contains("<b>0099"));
    assert!(html.contains("&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;&amp;&lt;b&gt;0099"));
    // it is a row of the marker table, as text
    let markers = &html[html.find("<section id=\"markers\">").unwrap()..];
    assert!(markers.contains("<td class=\"code\">&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;&amp;&lt;b&gt;0099</td>"));
}

#[test]
fn verdict_follows_the_validation_error_against_the_noise_level() {
    let good = fixture::write(
        &temp_dir("verdict-good"),
        &Options {
            after_scale: 1.0,
            ..Options::default()
        },
    );
    let poor = fixture::write(
        &temp_dir("verdict-poor"),
        &Options {
            after_scale: 8.0,
            ..Options::default()
        },
    );
    for (fx, level, words) in [
        (&good, "good", "at the scanner's noise level"),
        (&poor, "poor", "well above"),
    ] {
        assert!(run_report(&fx.dir).0);
        let s: Value = serde_json::from_str(&read(&fx.dir, "summary.json")).unwrap();
        let val_after: Vec<f64> = fx
            .pairs
            .iter()
            .filter(|p| p.set == "validation")
            .map(|p| p.after())
            .collect();
        let (_, rms, _) = stats(&val_after);
        assert_eq!(
            s["level"], level,
            "validation RMS {rms} vs scanner noise {}",
            fx.scanner_noise
        );
        assert!(
            s["verdict"].as_str().unwrap().contains(words),
            "{}",
            s["verdict"]
        );
        assert!(read(&fx.dir, "report.html").contains(&format!("class=\"verdict {level}\"")));
    }
}

#[test]
fn without_validation_pairs_the_report_says_so() {
    let fx = fixture::write(
        &temp_dir("no-validation"),
        &Options {
            with_validation: false,
            ..Options::default()
        },
    );
    assert!(fx.pairs.iter().all(|p| p.set == "train"));
    let (ok, err) = run_report(&fx.dir);
    assert!(ok, "{err}");
    let s: Value = serde_json::from_str(&read(&fx.dir, "summary.json")).unwrap();
    assert!(s["validation"].is_null());
    assert_eq!(s["level"], "unknown");
    assert!(s["verdict"]
        .as_str()
        .unwrap()
        .starts_with("No validation pairs"));
    let html = read(&fx.dir, "report.html");
    assert!(html.contains("Histogram of training residuals"));
}

#[test]
fn a_missing_table_is_an_error_naming_it() {
    let fx = fixture::write(&temp_dir("missing"), &Options::default());
    std::fs::remove_file(fx.dir.join("distances.parquet")).unwrap();
    let (ok, err) = run_report(&fx.dir);
    assert!(!ok);
    assert!(err.contains("distances.parquet"), "{err}");
    assert!(!fx.dir.join("report.html").exists());
}
