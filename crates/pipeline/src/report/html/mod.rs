//! report.html: one self-contained page (inline CSS and SVG, no scripts, nothing fetched).
//!
//! Every piece of text that comes from the inputs (scan names, statuses, robot and joint names,
//! null-direction descriptions) goes through [`esc`]; the Content-Security-Policy forbids scripts
//! and any fetch, so even a missed escape could not run code.
//!
//! Why `write!` and not a template crate (maud, askama): most of the page is numbers formatted
//! by the helpers below and SVG strings from `plots`, which a template would take as raw,
//! unescaped input anyway; the escaping that matters is of the few input strings, and a test
//! (`tests/report_html.rs`, a scan named with script markup) checks it on a real page. A template
//! crate would add a proc-macro build to the binary and change the page's bytes, which the cache
//! and `pipeline report` keep stable; the sections are one function each in `summary`, `model`
//! and `scans`, so a move to maud later is one section at a time.
use std::fmt::Write as _;

use anyhow::Result;

use super::input::{Inputs, Method};
use super::summary::Summary;

mod model;
mod scans;
mod summary;

use model::{identifiability_section, screws_section};
use scans::{convergence_section, markers_section, pairs_section, residuals_section};
use summary::summary_section;

/// HTML-escapes text for element content and quoted attribute values.
pub fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            _ => out.push(c),
        }
    }
    out
}

fn fixed(x: f64, decimals: usize) -> String {
    if !x.is_finite() {
        return "—".to_owned();
    }
    let s = format!("{:.*}", decimals, x);
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_owned()
    } else {
        s
    }
}

/// Millimetres, fixed 3 decimals (µm resolution).
pub fn mm(x: f64) -> String {
    fixed(x, 3)
}

/// An improvement factor, 1 decimal.
pub fn factor(x: f64) -> String {
    fixed(x, 1)
}

/// Degrees, 4 decimals.
pub fn deg(x: f64) -> String {
    fixed(x, 4)
}

/// Scientific notation, 3 significant decimals.
pub fn sci(x: f64) -> String {
    if !x.is_finite() {
        "—".to_owned()
    } else if x == 0.0 {
        "0".to_owned()
    } else {
        format!("{:.3e}", x)
    }
}

/// 4 significant digits: plain notation in [1e-3, 1e5), scientific outside.
pub fn sig(x: f64) -> String {
    let a = x.abs();
    if !x.is_finite() {
        "—".to_owned()
    } else if a == 0.0 {
        "0".to_owned()
    } else if (1e-3..1e5).contains(&a) {
        let decimals = (3 - a.log10().floor() as i32).max(0) as usize;
        fixed(x, decimals)
    } else {
        format!("{:.3e}", x)
    }
}

fn opt<T: Copy>(v: Option<T>, f: impl Fn(T) -> String) -> String {
    v.map_or_else(|| "—".to_owned(), f)
}

fn vec3(v: &[f64; 3], f: fn(f64) -> String) -> String {
    format!("{}, {}, {}", f(v[0]), f(v[1]), f(v[2]))
}

pub(crate) const CSS: &str = r#"
:root { --ink:#222; --muted:#5f6368; --line:#d6d6d6; --soft:#f5f6f7; --accent:#1f5fa8;
        --good:#2e7d4f; --fair:#b26a00; --poor:#b3261e; --unknown:#5f6368; }
* { box-sizing: border-box; }
html { -webkit-text-size-adjust: 100%; }
body { margin: 0; color: var(--ink); background: #fff;
       font: 15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, "Liberation Sans", "DejaVu Sans", sans-serif; }
main { max-width: 1040px; margin: 0 auto; padding: 20px 20px 40px; }
header.top { border-bottom: 3px solid var(--accent); padding-bottom: 10px; margin-bottom: 16px; }
h1 { font-size: 1.6rem; margin: 0 0 2px; line-height: 1.25; }
h2 { font-size: 1.2rem; margin: 34px 0 8px; padding-bottom: 4px; border-bottom: 1px solid var(--line); }
h3 { font-size: 1rem; margin: 20px 0 6px; }
p { margin: 6px 0 10px; }
.sub { color: var(--muted); margin: 0; }
nav.toc { font-size: .9rem; margin: 8px 0 0; }
nav.toc a { color: var(--accent); text-decoration: none; margin-right: 14px; white-space: nowrap; }
.verdict { border-left: 6px solid var(--unknown); background: var(--soft); padding: 10px 14px; margin: 14px 0; font-size: 1.05rem; }
.verdict.good { border-color: var(--good); } .verdict.fair { border-color: var(--fair); }
.verdict.poor { border-color: var(--poor); }
.kpis { display: grid; grid-template-columns: repeat(auto-fit, minmax(150px, 1fr)); gap: 10px; margin: 14px 0; }
.kpi { border: 1px solid var(--line); border-radius: 4px; padding: 8px 12px; }
.kpi .k { color: var(--muted); font-size: .8rem; text-transform: uppercase; letter-spacing: .03em; }
.kpi .v { font-size: 1.25rem; font-weight: 600; font-variant-numeric: tabular-nums; }
.kpi .d { color: var(--muted); font-size: .85rem; }
.caveat { color: var(--muted); font-size: .92rem; }
.scroll { overflow-x: auto; -webkit-overflow-scrolling: touch; margin: 8px 0 14px; }
table { border-collapse: collapse; width: 100%; font-size: .88rem; font-variant-numeric: tabular-nums; }
.tcap { font-weight: 600; font-size: .88rem; margin: 14px 0 4px; }
th, td { padding: 4px 9px; border-bottom: 1px solid var(--line); vertical-align: top; }
th { background: var(--soft); text-align: left; font-weight: 600; vertical-align: bottom; }
td.num { text-align: right; white-space: nowrap; }
th.num { text-align: right; }
td.code { font-family: ui-monospace, "DejaVu Sans Mono", "Liberation Mono", monospace; font-size: .84rem; }
tr.flag td { background: #fdf1ef; }
tr.flag td.status { color: var(--poor); font-weight: 600; min-width: 12em; }
tbody th { vertical-align: top; white-space: nowrap; }
.nw { white-space: nowrap; }
ul.dirs.small { font-size: .84rem; margin: 2px 0; padding-left: 16px; }
tr.ident td { border-bottom: 2px solid var(--line); }
.muted { color: var(--muted); }
figure { margin: 14px 0 18px; border: 1px solid var(--line); border-radius: 4px; padding: 8px; }
figure svg { display: block; width: 100%; height: auto; max-width: 760px; margin: 0 auto; }
figcaption { font-size: .88rem; color: var(--muted); margin-top: 6px; }
figcaption b { color: var(--ink); }
ul.dirs { margin: 4px 0 10px; padding-left: 22px; }
footer { margin-top: 36px; padding-top: 8px; border-top: 1px solid var(--line); color: var(--muted); font-size: .82rem; }
@media (max-width: 600px) {
  body { font-size: 14px; }
  main { padding: 12px 10px 30px; }
  h1 { font-size: 1.3rem; }
  .kpis { grid-template-columns: 1fr 1fr; gap: 6px; }
  .kpi .v { font-size: 1.05rem; }
  figure { padding: 4px; margin: 10px 0; }
  th, td { padding: 3px 6px; }
}
@media print {
  @page { size: A4; margin: 14mm 12mm; }
  body { font-size: 9.5pt; }
  main { max-width: none; padding: 0; }
  nav.toc { display: none; }
  h2 { break-after: avoid; page-break-after: avoid; margin-top: 18px; }
  figure, .kpis, .verdict, tr { break-inside: avoid; page-break-inside: avoid; }
  .tcap { break-after: avoid; page-break-after: avoid; }
  figure svg { max-width: 165mm; }
  .scroll { overflow: visible; }
  table { font-size: 7.5pt; }
  th, td { padding: 2px 5px; }
  a { color: inherit; text-decoration: none; }
  .verdict, tr.flag td, th { -webkit-print-color-adjust: exact; print-color-adjust: exact; }
}
"#;

/// The order in which methods are shown: the contract's order, then any others by name.
const METHOD_ORDER: [&str; 6] = [
    "rotate-joint",
    "from-initial",
    "adjacent-locked",
    "combined",
    "random",
    "session",
];

fn ordered_methods(inp: &Inputs) -> Vec<(&str, &Method)> {
    let methods = &inp.identification.methods;
    let mut out: Vec<(&str, &Method)> = METHOD_ORDER
        .iter()
        .filter_map(|k| methods.get_key_value(*k).map(|(k, m)| (k.as_str(), m)))
        .collect();
    out.extend(
        methods
            .iter()
            .filter(|(k, _)| !METHOD_ORDER.contains(&k.as_str()))
            .map(|(k, m)| (k.as_str(), m)),
    );
    out
}

struct Page {
    html: String,
    figure: usize,
    table: usize,
}

impl Page {
    fn push(&mut self, s: &str) {
        self.html.push_str(s);
    }

    fn figure(&mut self, id: &str, svg: &str, title: &str, caption: &str) {
        self.figure += 1;
        let svg = svg.trim_end().replacen(
            "<svg ",
            &format!("<svg role=\"img\" aria-labelledby=\"{id}-cap\" "),
            1,
        );
        let _ = write!(
            self.html,
            "<figure id=\"{id}\">\n{svg}\n<figcaption id=\"{id}-cap\"><b>Figure {n}. {title}.</b> {caption}</figcaption>\n</figure>\n",
            n = self.figure
        );
    }

    fn table_caption(&mut self, title: &str) -> String {
        self.table += 1;
        format!("<p class=\"tcap\">Table {}. {}</p>\n", self.table, title)
    }
}

/// The whole page.
pub fn render(inp: &Inputs, s: &Summary) -> Result<String> {
    let mut p = Page {
        html: String::with_capacity(256 * 1024),
        figure: 0,
        table: 0,
    };
    let robot = esc(&inp.identification.robot);
    let _ = write!(
        p.html,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; style-src 'unsafe-inline'; img-src data:\">\n\
         <title>Calibration report: {robot}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<main>\n\
         <header class=\"top\">\n<h1>Kinematic calibration report</h1>\n\
         <p class=\"sub\">{robot} · {j} joints · POE model, distance errors (Shen et al. 2018)</p>\n\
         <nav class=\"toc\">\n<a href=\"#convergence\">Convergence</a>\n<a href=\"#pairs\">Per pair</a>\n\
         <a href=\"#screws\">Joint screws</a>\n<a href=\"#identifiability\">Identifiability</a>\n\
         <a href=\"#residuals\">Residuals</a>\n<a href=\"#markers\">Markers</a>\n</nav>\n</header>\n",
        j = inp.identification.joints,
    );
    summary_section(&mut p, inp, s);
    convergence_section(&mut p, inp)?;
    pairs_section(&mut p, inp)?;
    screws_section(&mut p, inp);
    identifiability_section(&mut p, inp)?;
    residuals_section(&mut p, inp, s)?;
    markers_section(&mut p, inp, s);
    let _ = write!(
        p.html,
        "<footer>Made by <code>pipeline report</code> {} from markers.parquet, distances.parquet and identification.json \
         in this folder; summary.json beside this page holds the headline numbers.</footer>\n</main>\n</body>\n</html>\n",
        env!("CARGO_PKG_VERSION")
    );
    Ok(p.html)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_markup_and_quotes() {
        assert_eq!(
            esc("<script>alert('x')</script> & \"q\""),
            "&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt; &amp; &quot;q&quot;"
        );
    }

    #[test]
    fn number_formats_are_fixed() {
        assert_eq!(mm(0.04149), "0.041");
        assert_eq!(mm(-0.0001), "0.000");
        assert_eq!(sig(0.012345), "0.01235");
        assert_eq!(sig(-123.456), "-123.5");
        assert_eq!(sig(1.5e-7), "1.500e-7");
        assert_eq!(sci(f64::NAN), "—");
    }
}
