//! The data sections: convergence, pairs, residuals, markers.

use anyhow::Result;
use std::fmt::Write as _;

use super::{esc, fixed, mm, opt, sci, sig, Page};
use crate::report::input::{Inputs, Marker, Pair};
use crate::report::plots;
use crate::report::summary::Summary;

pub(super) fn convergence_section(p: &mut Page, inp: &Inputs) -> Result<()> {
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

pub(super) fn pairs_section(p: &mut Page, inp: &Inputs) -> Result<()> {
    p.push("<section id=\"pairs\">\n<h2>Distance error per pair</h2>\n");
    let (svg, shown) = plots::pairs(&inp.pairs)?;
    let n_train = inp.pairs.iter().filter(|x| !x.is_validation()).count();
    let sample = if shown < inp.pairs.len() {
        format!(
            " Of the {} pairs, {shown} are drawn at their place in the order: an even sample, and the {} largest errors before and after (every pair is in distances.parquet).",
            inp.pairs.len(),
            plots::PAIRS_EXTREMES
        )
    } else {
        String::new()
    };
    p.figure(
        "fig-pairs",
        &svg,
        "Distance error of every pair before and after calibration",
        &format!(
            "Measured minus model distance for the {n_train} training pairs (left) and the {} validation pairs \
             (right, not used by the fit). Top: nominal model; bottom: calibrated model, on its own scale \
             (cf. Fig. 4 of Shen et al. 2018).{sample}",
            inp.pairs.len() - n_train
        ),
    );
    p.push("</section>\n");
    Ok(())
}

pub(super) fn residuals_section(p: &mut Page, inp: &Inputs, s: &Summary) -> Result<()> {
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

pub(super) fn markers_section(p: &mut Page, inp: &Inputs, s: &Summary) {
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
    let ordered = marker_order(&inp.markers);
    for m in ordered.iter().take(MARKER_ROWS) {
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
    if ordered.len() > MARKER_ROWS {
        let _ = writeln!(
            p.html,
            "<tr><td colspan=\"13\" class=\"muted\">… and {} more rows: every row is in markers.parquet</td></tr>",
            ordered.len() - MARKER_ROWS
        );
    }
    p.push("</tbody></table></div>\n</section>\n");
}

/// Rows of the markers table at most (flagged first): beyond, the table says how many more
/// markers.parquet holds, so that the page stays a few MB at any session size.
pub const MARKER_ROWS: usize = 500;
