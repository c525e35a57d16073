//! report.html: one self-contained page (inline CSS and SVG, no scripts, nothing fetched).
//!
//! Every piece of text that comes from the inputs (scan names, statuses, robot and joint names,
//! null-direction descriptions) goes through [`esc`]; the Content-Security-Policy forbids scripts
//! and any fetch, so even a missed escape could not run code.
use std::fmt::Write as _;

use anyhow::Result;

use super::input::{Inputs, Marker, Method, Pair};
use super::plots;
use super::summary::{Level, SetSummary, Summary};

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

const CSS: &str = r#"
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

fn stats_rows(p: &mut Page, name: &str, s: Option<&SetSummary>) {
    match s {
        Some(s) => {
            let _ = write!(
                p.html,
                "<tr><th scope=\"row\" rowspan=\"2\">{name}</th><td class=\"num\" rowspan=\"2\">{}</td><td>before</td>\
                 <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\" rowspan=\"2\">{}</td></tr>\n\
                 <tr><td>after</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>\n",
                s.pairs,
                mm(s.before.mean_mm),
                mm(s.before.rms_mm),
                mm(s.before.max_mm),
                opt(s.improvement_rms, |f| format!("{}×", factor(f))),
                mm(s.after.mean_mm),
                mm(s.after.rms_mm),
                mm(s.after.max_mm),
            );
        }
        None => {
            let _ = writeln!(p.html, "<tr><th scope=\"row\">{name}</th><td class=\"num\">0</td><td colspan=\"5\" class=\"muted\">no pairs</td></tr>");
        }
    }
}

/// How the model was chosen, the noise model and repeatability, in words.
fn accuracy_details(p: &mut Page, inp: &Inputs) {
    let id = &inp.identification;
    let Some(a) = &id.accuracy else {
        return;
    };
    p.push("<h3>Accuracy, model choice and noise</h3>\n");
    let tau = id.model_choice.as_ref().and_then(|m| m.tau_mm);
    let _ = writeln!(
        p.html,
        "<p>The final model is fitted on every usable scan. Its accuracy is measured by {}-fold \
         cross-validation grouped by scan: each fold's scans are left out of a fit and the pairs \
         among them ({} in all) are predicted by it. Nominal {} mm, calibrated {} mm, predicted by \
         the noise model {} mm. Tikhonov prior toward the nominal: {} (chosen by the same \
         cross-validation).</p>",
        a.folds,
        a.pairs,
        mm(a.nominal_rms),
        mm(a.calibrated_rms),
        mm(a.predicted_rms),
        esc(&tau.map_or("none".to_owned(), |t| format!("τ = {} mm", sig(t))))
    );
    if let Some(m) = &id.model_choice {
        if !m.candidates.is_empty() {
            let cap = p.table_caption("Cross-validated distance RMS of each candidate, mm.");
            let _ = writeln!(p.html, "{cap}<div class=\"scroll\"><table><thead><tr><th>τ (mm)</th><th class=\"num\">RMS</th></tr></thead><tbody>");
            let _ = writeln!(
                p.html,
                "<tr><td>nominal</td><td class=\"num\">{}</td></tr>",
                mm(a.nominal_rms)
            );
            for c in &m.candidates {
                let _ = writeln!(
                    p.html,
                    "<tr><td>{}</td><td class=\"num\">{}</td></tr>",
                    c.tau.map_or("∞ (none)".to_owned(), sig),
                    mm(c.cv_rms)
                );
            }
            p.push("</tbody></table></div>\n");
        }
    }
    groups_table(p, inp);
    if let Some(o) = &id.joint_offsets {
        let list: Vec<String> = id
            .joint_changes
            .iter()
            .filter_map(|j| {
                o.offsets_deg
                    .get(&j.name)
                    .map(|v| format!("{} {}°", esc(&j.name), fixed(*v, 4)))
                    .or_else(|| {
                        o.offsets_mm
                            .get(&j.name)
                            .map(|v| format!("{} {} mm", esc(&j.name), fixed(*v, 4)))
                    })
            })
            .collect();
        let _ = writeln!(
            p.html,
            "<p>Joint offsets alone (for controllers that accept nothing else; with the marker \
             point as the tool): {}. Cross-validated on the same pairs {} mm, against {} mm for \
             the nominal and {} mm for the full model: {}% of the calibration's reduction of the \
             mean square error.</p>",
            list.join(", "),
            mm(o.cv_rms),
            mm(o.nominal_rms),
            mm(o.full_rms),
            fixed(100.0 * o.captured, 0)
        );
    }
    if let Some(n) = &id.noise {
        let _ = writeln!(
            p.html,
            "<p>Noise model ({}; {} effective degrees of freedom): positioning {} mm per coordinate \
             (joint repeatability and unmodelled errors), centre measurement {} mm.</p>",
            esc(&n.source),
            fixed(n.dof, 0),
            mm(n.positioning_sigma),
            mm(n.measurement_sigma)
        );
        if let Some(r) = n.repeat_sigma {
            let _ = writeln!(
                p.html,
                "<p>The repeated poses alone give {} mm per coordinate of repeatability ({} degrees \
                 of freedom){}.</p>",
                sig(r),
                fixed(n.repeat_dof, 0),
                if r < 0.5 * n.positioning_sigma {
                    ": much less than the positioning noise of the residuals, which therefore holds errors the model does not describe"
                } else {
                    ""
                }
            );
        }
    }
    if let Some(r) = &id.repeatability {
        if let Some(rp) = r.rp_max {
            let _ = writeln!(
                p.html,
                "<p>Repeated poses: {} groups; ISO 9283 positional repeatability RP = l̄ + 3·S_l up to {} mm.</p>",
                r.groups.len(),
                mm(rp)
            );
            p.push("<ul class=\"dirs small\">\n");
            for g in &r.groups {
                let _ = writeln!(
                    p.html,
                    "<li>scans {}: RP {} mm</li>",
                    esc(&g.scans.join(", ")),
                    mm(g.rp)
                );
            }
            p.push("</ul>\n");
        }
    }
}

fn kpi(p: &mut Page, key: &str, value: &str, detail: &str) {
    let _ = writeln!(
        p.html,
        "<div class=\"kpi\"><div class=\"k\">{key}</div><div class=\"v\">{value}</div><div class=\"d\">{detail}</div></div>"
    );
}

fn summary_section(p: &mut Page, inp: &Inputs, s: &Summary) {
    let id = &inp.identification;
    p.push("<section id=\"summary\">\n");
    let level = match s.level {
        Level::Good => "good",
        Level::Fair => "fair",
        Level::Poor => "poor",
        Level::Unknown => "unknown",
    };
    let _ = writeln!(
        p.html,
        "<div class=\"verdict {level}\" role=\"status\">{}</div>",
        esc(&s.verdict)
    );

    p.push("<div class=\"kpis\">\n");
    if let Some(a) = &s.accuracy {
        kpi(
            p,
            "cross-validated RMS",
            &format!("{} mm", mm(a.calibrated_rms)),
            &format!(
                "nominal {} mm; predicted {} mm; {} folds",
                mm(a.nominal_rms),
                mm(a.predicted_rms),
                a.folds
            ),
        );
        kpi(
            p,
            "result",
            if a.improved {
                "calibrated"
            } else {
                "nominal kept"
            },
            &format!(
                "{}× on left-out scans",
                factor(a.nominal_rms / a.calibrated_rms.max(1e-300))
            ),
        );
    }
    match (&s.validation, &s.training) {
        (Some(v), _) => kpi(
            p,
            "validation RMS",
            &format!("{} mm", mm(v.after.rms_mm)),
            &format!(
                "before {} mm; max {} mm",
                mm(v.before.rms_mm),
                mm(v.after.max_mm)
            ),
        ),
        (None, Some(t)) => kpi(
            p,
            "training RMS",
            &format!("{} mm", mm(t.after.rms_mm)),
            &format!("before {} mm; no validation pairs", mm(t.before.rms_mm)),
        ),
        (None, None) => kpi(p, "distance error", "—", "no pairs"),
    }
    let imp = s
        .validation
        .as_ref()
        .or(s.training.as_ref())
        .and_then(|x| x.improvement_rms);
    kpi(
        p,
        "improvement",
        &opt(imp, |f| format!("{}×", factor(f))),
        if s.validation.is_some() {
            "validation RMS, before / after"
        } else {
            "training RMS, before / after"
        },
    );
    kpi(
        p,
        "identifiable",
        &format!("{} of {}", s.rank, s.parameters),
        &format!("rank of the Jacobian; {} joints, 4n+3 parameters", s.joints),
    );
    // (rows: a scan that measures several markers is a row per marker)
    let poses = match s.scans.poses {
        Some(n) if n != s.scans.used => format!("; {n} poses, several markers each"),
        _ => String::new(),
    };
    kpi(
        p,
        "scans used",
        &format!("{} of {}", s.scans.used, s.scans.total),
        &format!("{} flagged{poses}", s.scans.flagged),
    );
    kpi(
        p,
        "pairs",
        &format!(
            "{} + {}",
            s.training.as_ref().map_or(0, |t| t.pairs),
            s.validation.as_ref().map_or(0, |v| v.pairs)
        ),
        "training + validation",
    );
    let conv = match s.converged {
        Some(true) => "converged",
        Some(false) => "not converged",
        None => "—",
    };
    kpi(p, "solver", conv, &format!("{} iterations", s.iterations));
    p.push("</div>\n");

    let cap = p.table_caption(
        "Distance error before (nominal model) and after calibration, mm. Mean is of |error|.",
    );
    let _ = write!(
        p.html,
        "{cap}<div class=\"scroll\"><table>\n<thead><tr><th>set</th><th class=\"num\">pairs</th><th>model</th>\
         <th class=\"num\">mean</th><th class=\"num\">RMS</th><th class=\"num\">max</th><th class=\"num\">improvement</th></tr></thead>\n<tbody>\n"
    );
    stats_rows(p, "training", s.training.as_ref());
    stats_rows(p, "validation", s.validation.as_ref());
    p.push("</tbody></table></div>\n");

    // pairs per measurement mode and set
    let mut modes: std::collections::BTreeMap<&str, (usize, usize)> = Default::default();
    for pair in &inp.pairs {
        let e = modes
            .entry(pair.mode.as_deref().unwrap_or("—"))
            .or_default();
        if pair.is_validation() {
            e.1 += 1
        } else {
            e.0 += 1
        }
    }
    if !modes.is_empty() {
        let list: Vec<String> = modes
            .iter()
            .map(|(m, (t, v))| format!("{} {t} + {v}", esc(m)))
            .collect();
        let _ = writeln!(
            p.html,
            "<p class=\"muted\">Pairs by measurement mode (training + validation): {}.</p>",
            list.join("; ")
        );
    }

    let _ = writeln!(
        p.html,
        "<p class=\"caveat\"><b>What distances can and cannot tell.</b> The marker distances do not change when the \
         whole robot is moved rigidly, so they fix the kinematic model only up to a rigid motion of its base: the \
         calibrated model ({robot}) reproduces the distances between tool positions, not the base's absolute pose. \
         {r} of {n} parameter combinations are identifiable; the others are held at their nominal values.</p>",
        robot = esc(&id.robot),
        r = s.rank,
        n = s.parameters,
    );
    p.push("</section>\n");
}

fn convergence_section(p: &mut Page, inp: &Inputs) -> Result<()> {
    let iters = &inp.identification.iterations;
    p.push("<section id=\"convergence\">\n<h2>Convergence</h2>\n");
    let svg = plots::iterations(iters)?;
    let steps = iters.iter().map(|i| i.iteration).max().unwrap_or(0);
    p.figure(
        "fig-iterations",
        &svg,
        "Distance error over the iterations",
        &format!(
            "Maximum, mean and RMS distance error on the training pairs after each least-squares step \
             (cf. Fig. 3 of Shen et al. 2018; log scale when the error falls by more than 30×); \
             iteration 0 is the nominal model, {steps} steps were taken."
        ),
    );
    let cap = p.table_caption("Iterations (training pairs, mm).");
    let _ = write!(
        p.html,
        "{cap}<div class=\"scroll\"><table>\n<thead><tr><th class=\"num\">iteration</th><th class=\"num\">max</th>\
         <th class=\"num\">mean</th><th class=\"num\">RMS</th><th class=\"num\">step norm</th><th class=\"num\">λ</th></tr></thead>\n<tbody>\n"
    );
    for it in iters {
        let _ = writeln!(
            p.html,
            "<tr><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
             <td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            it.iteration,
            mm(it.max),
            mm(it.mean),
            opt(it.rms, mm),
            opt(it.step_norm, sci),
            opt(it.lambda, sci),
        );
    }
    p.push("</tbody></table></div>\n</section>\n");
    Ok(())
}

fn pairs_section(p: &mut Page, inp: &Inputs) -> Result<()> {
    p.push("<section id=\"pairs\">\n<h2>Distance error per pair</h2>\n");
    let svg = plots::pairs(&inp.pairs)?;
    let n_train = inp.pairs.iter().filter(|x| !x.is_validation()).count();
    p.figure(
        "fig-pairs",
        &svg,
        "Distance error of every pair before and after calibration",
        &format!(
            "Measured minus model distance for the {n_train} training pairs (left) and the {} validation pairs \
             (right, not used by the fit). Top: nominal model; bottom: calibrated model, on its own scale \
             (cf. Fig. 4 of Shen et al. 2018).",
            inp.pairs.len() - n_train
        ),
    );
    p.push("</section>\n");
    Ok(())
}

fn screws_section(p: &mut Page, inp: &Inputs) {
    let id = &inp.identification;
    p.push("<section id=\"screws\">\n<h2>Joint screws</h2>\n");
    if id.accuracy.as_ref().is_some_and(|a| !a.improved) {
        p.push(
            "<p class=\"caveat\"><b>Not applied.</b> No calibrated model beat the nominal on \
             left-out scans: the identified screws below are the nominal ones, and the parameter \
             corrections and combinations further down describe the best candidate fit, which was \
             not used.</p>\n",
        );
    }
    p.push(
        "<p>Each joint's screw ξ = (v, w) at the home configuration: w is the unit axis direction, \
         v = −w × q for a point q on the axis (mm); a prismatic joint's screw is (v, 0) with v its unit \
         direction of motion. The change is given as the axis tilt (angle between nominal and \
         identified axis direction) and the axis shift (distance of the nominal axis point from the \
         identified axis; 0 for a prismatic joint, whose position does not matter).</p>\n",
    );
    let cap = p.table_caption("Nominal and identified joint screws (cf. Table 1 of Shen et al. 2018), with each joint's parameter corrections (identified − nominal) and their σ.");
    let _ = write!(
        p.html,
        "{cap}<div class=\"scroll\"><table>\n<thead><tr><th>joint</th><th>model</th><th class=\"num\">w<sub>x</sub></th>\
         <th class=\"num\">w<sub>y</sub></th><th class=\"num\">w<sub>z</sub></th><th class=\"num\">v<sub>x</sub> mm</th>\
         <th class=\"num\">v<sub>y</sub> mm</th><th class=\"num\">v<sub>z</sub> mm</th><th class=\"num\">tilt °</th>\
         <th class=\"num\">shift mm</th><th>corrections ± σ</th></tr></thead>\n<tbody>\n"
    );
    for (j, jc) in id.joint_changes.iter().enumerate() {
        let params: Vec<String> = id
            .parameter_list
            .iter()
            .filter(|q| q.joint == Some(j))
            .map(|q| {
                // the row names the joint already
                let name = q
                    .name
                    .strip_prefix(&format!("{} ", jc.name))
                    .unwrap_or(&q.name);
                format!(
                    "<span class=\"nw\">{} {} ± {}</span>",
                    esc(name),
                    sig(q.value),
                    opt(q.std, sig)
                )
            })
            .collect();
        let row = |model: &str, s: &super::input::Screw| {
            format!(
                "<td>{model}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
                 <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>",
                fixed(s.w[0], 4),
                fixed(s.w[1], 4),
                fixed(s.w[2], 4),
                mm(s.v[0]),
                mm(s.v[1]),
                mm(s.v[2]),
            )
        };
        let _ = write!(
            p.html,
            "<tr><th scope=\"row\" rowspan=\"2\">{name}</th>{nom}<td class=\"num\" rowspan=\"2\">{tilt}</td>\
             <td class=\"num\" rowspan=\"2\">{shift}</td><td rowspan=\"2\" class=\"code\">{params}</td></tr>\n\
             <tr class=\"ident\">{cal}</tr>\n",
            name = esc(&jc.name),
            nom = row("nominal", &jc.nominal),
            cal = row("identified", &jc.calibrated),
            tilt = deg(jc.tilt_deg),
            shift = mm(jc.shift_mm),
            params = if params.is_empty() { "—".to_owned() } else { params.join("<br>") },
        );
    }
    if id.joint_changes.is_empty() {
        p.push("<tr><td colspan=\"11\" class=\"muted\">no joint changes recorded</td></tr>\n");
    }
    p.push("</tbody></table></div>\n");

    if let Some(tool) = &id.tool {
        let d = [
            tool.calibrated[0] - tool.nominal[0],
            tool.calibrated[1] - tool.nominal[1],
            tool.calibrated[2] - tool.nominal[2],
        ];
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let params: Vec<String> = id
            .parameter_list
            .iter()
            .filter(|q| q.joint.is_none())
            .map(|q| format!("{} = {} ± {}", esc(&q.name), sig(q.value), opt(q.std, sig)))
            .collect();
        let _ = writeln!(
            p.html,
            "<p>Marker point (tool, at home): nominal ({}) mm, identified ({}) mm, moved {} mm.{}</p>",
            vec3(&tool.nominal, mm),
            vec3(&tool.calibrated, mm),
            mm(norm),
            if params.is_empty() { String::new() } else { format!(" Parameters: <span class=\"code\">{}</span>.", params.join("; ")) },
        );
    }
    dh_table(p, inp);
    p.push("</section>\n");
}

/// With several frames or markers: the left-out distance error of each (frame, marker), so a
/// station, a fixture placement or a reflector that does worse than the others shows.
fn groups_table(p: &mut Page, inp: &Inputs) {
    // (frame, marker, errors before, errors after, pairs)
    type Group = (String, String, Vec<f64>, Vec<f64>, usize);
    let mut groups: Vec<Group> = Vec::new();
    for x in &inp.pairs {
        let (f, m) = (
            x.frame.clone().unwrap_or_default(),
            x.marker.clone().unwrap_or_default(),
        );
        let k = match groups.iter().position(|g| g.0 == f && g.1 == m) {
            Some(k) => k,
            None => {
                groups.push((f, m, Vec::new(), Vec::new(), 0));
                groups.len() - 1
            }
        };
        let g = &mut groups[k];
        g.4 += 1;
        if let Some(cv) = x.cv_residual {
            g.2.push(x.residual_before);
            g.3.push(cv);
        }
    }
    if groups.len() < 2 {
        return;
    }
    let rms = |v: &[f64]| (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt();
    let cap = p.table_caption(
        "Distance error by frame (instrument station, fixture placement) and marker: pairs, and the cross-validated RMS of the nominal and the calibrated model on the left-out pairs of each, mm.",
    );
    let _ = writeln!(
        p.html,
        "{cap}<div class=\"scroll\"><table><thead><tr><th>frame</th><th>marker</th><th class=\"num\">pairs</th><th class=\"num\">left out</th><th class=\"num\">nominal</th><th class=\"num\">calibrated</th></tr></thead><tbody>"
    );
    for (f, m, before, cv, n) in &groups {
        let _ = writeln!(
            p.html,
            "<tr><td class=\"code\">{}</td><td class=\"code\">{}</td><td class=\"num\">{n}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            esc(f),
            esc(m),
            cv.len(),
            if cv.is_empty() { "—".to_owned() } else { mm(rms(before)) },
            if cv.is_empty() { "—".to_owned() } else { mm(rms(cv)) },
        );
    }
    p.push("</tbody></table></div>\n");
}

/// The calibrated robot as a modified DH table, for controllers (`pipeline export --mdh`).
fn dh_table(p: &mut Page, inp: &Inputs) {
    let Some(t) = &inp.identification.modified_dh else {
        return;
    };
    let cap = p.table_caption(&format!(
        "The calibrated robot as modified DH parameters (Craig; Hayati's β for nearly parallel axes), θ = q + θ offset; mm, degrees. Its forward kinematics match the model within {} mm. `pipeline export --dh` or `--mdh` writes it with the base transform and the tool.",
        sig(t.max_error_mm)
    ));
    let _ = writeln!(
        p.html,
        "{cap}<div class=\"scroll\"><table><thead><tr><th>joint</th><th class=\"num\">θ offset</th><th class=\"num\">d</th><th class=\"num\">a</th><th class=\"num\">α</th><th class=\"num\">β</th></tr></thead><tbody>"
    );
    for l in &t.links {
        let _ = writeln!(
            p.html,
            "<tr><td class=\"code\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            // a prismatic joint's value adds to d, not θ
            if l.kind == "prismatic" { format!("{} (prismatic: q adds to d)", esc(&l.joint)) } else { esc(&l.joint) },
            fixed(l.theta_offset_deg, 4),
            mm(l.d),
            mm(l.a),
            fixed(l.alpha_deg, 4),
            fixed(l.beta_deg, 4)
        );
    }
    p.push("</tbody></table></div>\n");
    if !t.beta_pairs.is_empty() {
        let pairs: Vec<String> = t
            .beta_pairs
            .iter()
            .map(|(a, b)| format!("{}–{}", esc(a), esc(b)))
            .collect();
        let _ = writeln!(
            p.html,
            "<p>Nearly parallel axes {}: a controller without Hayati's β cannot express them.</p>",
            pairs.join(", ")
        );
    }
}

fn identifiability_section(p: &mut Page, inp: &Inputs) -> Result<()> {
    let id = &inp.identification;
    p.push("<section id=\"identifiability\">\n<h2>Identifiability</h2>\n");
    let svg = plots::singular_values(&id.singular_values, id.rank, id.threshold)?;
    let gap = match (id.smallest_kept, id.largest_dropped) {
        (Some(k), Some(d)) if d > 0.0 => format!(" The gap at the cut is {}×.", sig(k / d)),
        _ => String::new(),
    };
    p.figure(
        "fig-singular",
        &svg,
        "Singular values of the identification Jacobian",
        &format!(
            "Log scale; the dashed red line is the rank cut: {} of {} kept{}. Smallest kept {}, largest dropped {}.{gap} \
             Values below 10⁻¹⁶ of the largest are drawn at that floor.",
            id.rank,
            id.singular_values.len(),
            opt(id.threshold, |t| format!(" (threshold {})", sci(t))),
            opt(id.smallest_kept, sci),
            opt(id.largest_dropped, sci),
        ),
    );
    if id.null_directions.is_empty() {
        p.push("<p>No unidentifiable directions were reported for this session.</p>\n");
    } else {
        p.push("<h3>Unidentifiable directions of this session</h3>\n<ul class=\"dirs\">\n");
        for d in &id.null_directions {
            let _ = writeln!(p.html, "<li>{}</li>", esc(d));
        }
        p.push("</ul>\n");
    }
    if let Some(o) = &id.observability {
        p.push("<h3>Observability of the scans used</h3>\n");
        let _ = write!(
            p.html,
            "<div class=\"scroll\"><table><thead><tr><th>O1 (σ₁…σₖ)^(1/k)/√L</th><th>O3 σ_min</th><th>O4 σ_min²/σ_max</th><th>O5 1/Σ(1/σᵢ)</th><th>rank</th></tr></thead>\n\
             <tbody><tr><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr></tbody></table></div>\n",
            sci(o.o1),
            sci(o.o3),
            sci(o.o4),
            sci(o.o5),
            o.rank
        );
    }
    accuracy_details(p, inp);

    let methods = ordered_methods(inp);
    let svg = plots::methods(&methods)?;
    p.figure(
        "fig-methods",
        &svg,
        "Identifiability per measurement method",
        "Singular values of each method's Jacobian relative to its largest, on the nominal model: \
         filled points are kept by the rank cut, hollow ones dropped; the legend gives each method's rank. \
         For r joints, Shen et al. (2018) find rank 2r when one joint rotates, 3r−1 from the initial configuration \
         and at most 4r−2 in all.",
    );
    let cap = p.table_caption("Identifiability per measurement method.");
    let _ = write!(
        p.html,
        "{cap}<div class=\"scroll\"><table>\n<thead><tr><th>method</th><th class=\"num\">pairs</th><th class=\"num\">parameters</th>\
         <th class=\"num\">rank</th><th class=\"num\">smallest kept</th><th class=\"num\">largest dropped</th>\
         <th>unidentifiable directions</th></tr></thead>\n<tbody>\n"
    );
    for (name, m) in &methods {
        // the session's own null directions are listed above; name only the others here
        let shared = m
            .null_directions
            .iter()
            .filter(|d| id.null_directions.contains(d))
            .count();
        let own: Vec<String> = m
            .null_directions
            .iter()
            .filter(|d| !id.null_directions.contains(d))
            .map(|d| format!("<li>{}</li>", esc(d)))
            .collect();
        let dirs = match (shared, own.len()) {
            (0, 0) => "none".to_owned(),
            (k, 0) => format!("the {k} of this session (above)"),
            (0, _) => format!("<ul class=\"dirs small\">{}</ul>", own.concat()),
            (k, j) => format!(
                "the {k} of this session (above), and {j} more:<ul class=\"dirs small\">{}</ul>",
                own.concat()
            ),
        };
        let _ = writeln!(
            p.html,
            "<tr><th scope=\"row\">{}</th><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
             <td class=\"num\">{}</td><td class=\"num\">{}</td><td>{dirs}</td></tr>",
            esc(name),
            m.pairs,
            m.parameters,
            m.rank,
            opt(m.smallest_kept, sci),
            opt(m.largest_dropped, sci),
        );
    }
    if methods.is_empty() {
        p.push("<tr><td colspan=\"7\" class=\"muted\">no per-method analysis recorded</td></tr>\n");
    }
    p.push("</tbody></table></div>\n");

    let cap = p.table_caption("All parameters: correction identified − nominal and its σ (mm for translations and the marker point, rad for rotations).");
    let _ = write!(
        p.html,
        "{cap}<div class=\"scroll\"><table>\n<thead><tr><th>joint</th><th>parameter</th><th class=\"num\">correction</th>\
         <th class=\"num\">σ</th><th>identifiable</th></tr></thead>\n<tbody>\n"
    );
    for q in &id.parameter_list {
        let joint = match q.joint {
            Some(j) => id
                .joint_changes
                .get(j)
                .map_or_else(|| format!("{}", j + 1), |c| esc(&c.name)),
            None => "marker".to_owned(),
        };
        let ident = match q.identifiable {
            Some(true) => "yes",
            Some(false) => "no",
            None => "—",
        };
        let _ = writeln!(
            p.html,
            "<tr><td>{joint}</td><td class=\"code\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td>{ident}</td></tr>",
            esc(&q.name),
            sig(q.value),
            opt(q.std, sig),
        );
    }
    p.push("</tbody></table></div>\n");
    if !id.combinations.is_empty() {
        let cap = p.table_caption(
            "Identifiable combinations (right singular vectors of the weighted Jacobian at the estimate, scaled coordinates: mm, rotations × L): value, σ from the noise model (distances that share a scan correlated), and the largest terms.",
        );
        let _ = write!(
            p.html,
            "{cap}<div class=\"scroll\"><table>\n<thead><tr><th class=\"num\">#</th><th class=\"num\">singular value</th><th class=\"num\">value (mm)</th>\
             <th class=\"num\">σ (mm)</th><th class=\"num\">|value|/σ</th><th>largest terms</th></tr></thead>\n<tbody>\n"
        );
        for (i, c) in id.combinations.iter().enumerate() {
            let terms: Vec<String> = c
                .terms
                .iter()
                .map(|(n, w)| format!("{} {}", sig(*w), esc(n)))
                .collect();
            let _ = writeln!(
                p.html,
                "<tr><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td>{}</td></tr>",
                i + 1,
                sci(c.singular_value),
                sig(c.value),
                sig(c.std),
                if c.std > 0.0 { factor(c.value.abs() / c.std) } else { "—".into() },
                terms.join("; ")
            );
        }
        p.push("</tbody></table></div>\n");
    }
    p.push("</section>\n");
    Ok(())
}

fn residuals_section(p: &mut Page, inp: &Inputs, s: &Summary) -> Result<()> {
    let valid: Vec<&Pair> = inp.pairs.iter().filter(|x| x.is_validation()).collect();
    let (set_name, chosen): (&str, Vec<&Pair>) = if valid.is_empty() {
        ("training", inp.pairs.iter().collect())
    } else {
        ("validation", valid)
    };
    p.push("<section id=\"residuals\">\n<h2>Validation residuals</h2>\n");
    if set_name == "training" {
        p.push("<p>No validation pairs: the training residuals are shown instead; they were fitted and so look better than new data would.</p>\n");
    }
    let residuals: Vec<f64> = chosen.iter().map(|x| x.residual_after).collect();
    let svg = plots::histogram(&residuals, s.noise_level_mm, set_name)?;
    let noise = match (s.scanner_noise_mm, s.noise_level_mm) {
        (Some(n), _) => format!(
            "dashed lines at ± the scanner's noise, {} mm (median sphere-fit residual)",
            mm(n)
        ),
        (None, Some(n)) => format!(
            "dashed lines at ± the distance σ expected from the marker fits, {} mm",
            mm(n)
        ),
        (None, None) => "no noise level known".to_owned(),
    };
    p.figure(
        "fig-histogram",
        &svg,
        &format!("Histogram of {set_name} residuals after calibration"),
        &format!(
            "{} pairs; {noise}. The distance σ propagated from the marker fits is {} mm RMS.",
            residuals.len(),
            opt(s.distance_sigma_mm, mm)
        ),
    );
    let mut worst = chosen.clone();
    worst.sort_by(|a, b| {
        b.residual_after
            .abs()
            .total_cmp(&a.residual_after.abs())
            .then_with(|| a.scan_a.cmp(&b.scan_a))
            .then_with(|| a.scan_b.cmp(&b.scan_b))
    });
    worst.truncate(10);
    let cap = p.table_caption(&format!(
        "The {} largest {set_name} residuals after calibration (mm).",
        worst.len()
    ));
    let _ = write!(
        p.html,
        "{cap}<div class=\"scroll\"><table>\n<thead><tr><th>scan a</th><th>scan b</th><th>mode</th><th class=\"num\">measured</th>\
         <th class=\"num\">nominal</th><th class=\"num\">calibrated</th><th class=\"num\">before</th><th class=\"num\">after</th>\
         <th class=\"num\">σ</th><th class=\"num\">|after| / σ</th></tr></thead>\n<tbody>\n"
    );
    for x in &worst {
        let _ = writeln!(
            p.html,
            "<tr><td class=\"code\">{}</td><td class=\"code\">{}</td><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
             <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            esc(&x.scan_a),
            esc(&x.scan_b),
            esc(x.mode.as_deref().unwrap_or("—")),
            mm(x.measured),
            mm(x.nominal),
            opt(x.calibrated, mm),
            mm(x.residual_before),
            mm(x.residual_after),
            opt(x.sigma, sig),
            opt(x.sigma.filter(|s| *s > 0.0), |s| sig(x.residual_after.abs() / s)),
        );
    }
    if worst.is_empty() {
        p.push("<tr><td colspan=\"10\" class=\"muted\">no pairs</td></tr>\n");
    }
    p.push("</tbody></table></div>\n</section>\n");
    Ok(())
}

/// Flagged scans first (with the reason), then the used ones; each group by scan id.
pub fn marker_order(markers: &[Marker]) -> Vec<&Marker> {
    let mut m: Vec<&Marker> = markers.iter().collect();
    m.sort_by(|a, b| {
        a.is_ok()
            .cmp(&b.is_ok())
            .then_with(|| crate::scan_id::cmp(&a.scan, &b.scan))
    });
    m
}

fn markers_section(p: &mut Page, inp: &Inputs, s: &Summary) {
    p.push("<section id=\"markers\">\n<h2>Markers</h2>\n");
    let _ = writeln!(
        p.html,
        "<p>{} scans, {} used, {} flagged. A flagged scan is not used; its status says why.</p>",
        s.scans.total, s.scans.used, s.scans.flagged
    );
    // frames (instrument stations, fixture placements): distances are formed within each
    let mut frames: Vec<(&str, usize, usize)> = Vec::new();
    for m in &inp.markers {
        let f = m.frame.as_deref().unwrap_or("");
        match frames.iter_mut().find(|(name, _, _)| *name == f) {
            Some(e) => {
                e.1 += 1;
                e.2 += usize::from(m.is_ok());
            }
            None => frames.push((f, 1, usize::from(m.is_ok()))),
        }
    }
    if frames.len() > 1 {
        let list: Vec<String> = frames
            .iter()
            .map(|(f, n, ok)| format!("<span class=\"code\">{}</span> ({ok} of {n} used)", esc(f)))
            .collect();
        let _ = writeln!(
            p.html,
            "<p>{} frames (instrument stations or fixture placements); distances join only centres of one frame: {}.</p>",
            frames.len(),
            list.join(", ")
        );
    }
    let cap = p.table_caption(
        "Marker centre per scan or measured row, flagged first. Centre in its frame (mm); source: a PLY scan fitted here, or centres.csv.",
    );
    let _ = write!(
        p.html,
        "{cap}<div class=\"scroll\"><table>\n<thead><tr><th>scan</th><th>status</th><th>source</th><th>frame</th><th>set</th><th class=\"num\">x</th>\
         <th class=\"num\">y</th><th class=\"num\">z</th><th class=\"num\">σ centre</th><th class=\"num\">fit RMS</th>\
         <th class=\"num\">inliers / points</th><th class=\"num\">cap half-angle °</th><th class=\"num\">free radius</th></tr></thead>\n<tbody>\n"
    );
    for m in marker_order(&inp.markers) {
        let c = m.centre;
        let counts = match (m.inliers, m.points) {
            (Some(i), Some(n)) => format!("{i} / {n}"),
            (Some(i), None) => format!("{i}"),
            (None, Some(n)) => format!("— / {n}"),
            (None, None) => "—".to_owned(),
        };
        let _ = writeln!(
            p.html,
            "<tr{cls}><td class=\"code\">{scan}</td><td class=\"status\">{status}</td><td>{source}</td><td class=\"code\">{frame}</td><td>{set}</td><td class=\"num\">{x}</td>\
             <td class=\"num\">{y}</td><td class=\"num\">{z}</td><td class=\"num\">{sigma}</td><td class=\"num\">{rms}</td>\
             <td class=\"num\">{counts}</td><td class=\"num\">{cap}</td><td class=\"num\">{free}</td></tr>",
            cls = if m.is_ok() { "" } else { " class=\"flag\"" },
            scan = esc(&m.scan),
            status = esc(&m.status),
            source = esc(m.source.as_deref().unwrap_or("scan")),
            frame = esc(m.frame.as_deref().unwrap_or("—")),
            set = esc(m.set.as_deref().unwrap_or("—")),
            x = opt(c.map(|c| c[0]), mm),
            y = opt(c.map(|c| c[1]), mm),
            z = opt(c.map(|c| c[2]), mm),
            sigma = opt(m.sigma, sig),
            rms = opt(m.rms, mm),
            cap = opt(m.cap_half_angle_deg, |a| fixed(a, 1)),
            free = opt(m.free_radius, mm),
        );
    }
    if inp.markers.is_empty() {
        p.push("<tr><td colspan=\"13\" class=\"muted\">no scans</td></tr>\n");
    }
    p.push("</tbody></table></div>\n</section>\n");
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
