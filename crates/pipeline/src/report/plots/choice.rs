//! The model choice as a figure: each Tikhonov candidate's cross-validated RMS (the CV curve),
//! and the other families as levels on the same axis.
use anyhow::Result;
use plotters::prelude::*;

use super::{chart_on, err, lin_fmt, log_fmt, svg, with_legend, HouseStyle, Mark};
use super::{C_BEFORE, C_MAX, C_RMS, C_TRAIN, C_VALID};

/// One family drawn as a level: (label, cross-validated RMS in mm).
pub type Level<'a> = (&'a str, f64);

/// The CV curve: `candidates` (Tikhonov τ in mm, `None` = no prior; cross-validated distance
/// RMS in mm) in their order, the chosen one ringed (`chosen`, an index), and each of `levels`
/// (the nominal first, then other families) as a horizontal line. Log scale when the values
/// differ by more than 30×.
#[expect(
    clippy::too_many_lines,
    reason = "one figure: its curve and levels drawn on a linear or a log axis (as `iterations` does)"
)]
pub fn cv_curve(
    candidates: &[(Option<f64>, f64)],
    chosen: Option<usize>,
    levels: &[Level],
) -> Result<String> {
    let k = candidates.len();
    let values = || {
        candidates
            .iter()
            .map(|c| c.1)
            .chain(levels.iter().map(|l| l.1))
            .filter(|v| v.is_finite())
    };
    let top = values().fold(0.0, f64::max);
    let bottom = values().filter(|v| *v > 0.0).fold(f64::INFINITY, f64::min);
    let log = top > 0.0 && bottom.is_finite() && top / bottom > 30.0;
    let label = |i: usize| match candidates[i].0 {
        Some(t) => format!("{t}"),
        None => "none".to_owned(),
    };
    let x_fmt = move |v: &f64| {
        let i = v.round();
        if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < k {
            label(i as usize)
        } else {
            String::new()
        }
    };
    let colours = [C_BEFORE, C_VALID, C_MAX, C_RMS];
    svg(|root| {
        let mut items: Vec<(String, Mark)> = vec![(
            "geometry at each Tikhonov τ".to_owned(),
            Mark::Line(C_TRAIN),
        )];
        if chosen.is_some() {
            items.push(("chosen τ".to_owned(), Mark::Ring(C_TRAIN)));
        }
        for (i, (l, _)) in levels.iter().enumerate() {
            items.push(((*l).to_owned(), Mark::Line(colours[i % colours.len()])));
        }
        let body = with_legend(root, &items)?;
        let builder = || chart_on(&body);
        let x_hi = k.max(1) as f64 - 0.5;
        let curve: Vec<(f64, f64)> = candidates
            .iter()
            .enumerate()
            .map(|(i, c)| (i as f64, c.1))
            .collect();
        macro_rules! draw {
            ($chart:expr, $yfmt:expr, $ydesc:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc("Tikhonov prior τ toward the nominal (mm; none = no prior)")
                    .y_desc($ydesc)
                    .x_labels(k.max(2))
                    .x_label_formatter(&x_fmt)
                    .y_label_formatter($yfmt)
                    .house_style()
                    .draw()
                    .map_err(err)?;
                for (i, (_, v)) in levels.iter().enumerate() {
                    let c = colours[i % colours.len()].stroke_width(2);
                    chart
                        .draw_series(DashedLineSeries::new([(-0.5, *v), (x_hi, *v)], 6, 4, c))
                        .map_err(err)?;
                }
                chart
                    .draw_series(LineSeries::new(
                        curve.iter().copied(),
                        C_TRAIN.stroke_width(2),
                    ))
                    .map_err(err)?;
                chart
                    .draw_series(curve.iter().map(|&p| Circle::new(p, 4, C_TRAIN.filled())))
                    .map_err(err)?;
                if let Some(&p) = chosen.and_then(|c| curve.get(c)) {
                    chart
                        .draw_series([Circle::new(p, 9, C_TRAIN.stroke_width(2))])
                        .map_err(err)?;
                }
            }};
        }
        if log {
            let chart = builder()
                .build_cartesian_2d(-0.5..x_hi, (bottom / 1.5..top * 1.5).log_scale())
                .map_err(err)?;
            draw!(chart, &log_fmt, "cross-validated distance RMS (mm, log)");
        } else {
            let top = if top > 0.0 { top * 1.1 } else { 1.0 };
            let chart = builder()
                .build_cartesian_2d(-0.5..x_hi, 0.0..top)
                .map_err(err)?;
            let yf = lin_fmt(top);
            draw!(chart, &yf, "cross-validated distance RMS (mm)");
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_curve_names_every_candidate_and_level() {
        let svg = cv_curve(
            &[(Some(0.01), 0.8), (Some(0.1), 0.05), (None, 0.04)],
            Some(2),
            &[("nominal", 4.0), ("offsets", 0.3)],
        )
        .unwrap();
        for text in ["0.01", "none", "nominal", "offsets", "chosen τ", "log"] {
            assert!(svg.contains(text), "{text} missing");
        }
        // the same data, the same bytes
        let again = cv_curve(
            &[(Some(0.01), 0.8), (Some(0.1), 0.05), (None, 0.04)],
            Some(2),
            &[("nominal", 4.0), ("offsets", 0.3)],
        )
        .unwrap();
        assert_eq!(svg, again);
    }
}
