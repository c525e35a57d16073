//! fleet.html's figures: a robot's accuracy over time, and each identifiable combination's
//! value over time with its σ (small multiples). The x axis is the day; its labels are dates.
use anyhow::Result;
use plotters::prelude::*;

use super::{
    chart_on, err, lin_fmt, log_fmt, note_style, padded, svg, svg_sized, with_legend, HouseStyle,
    Mark,
};
use super::{C_BEFORE, C_RMS, C_TRAIN, FONT, INK, WIDTH};

/// A day number's date (`YYYY-MM-DD`) as a tick label.
fn date_fmt(day: &f64) -> String {
    crate::civil::date_of(day.round() as i64)
}

/// The day axis of `days`: padded by a day at least, so a single day sits in the middle.
fn day_range(days: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = days.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), d| {
        (l.min(d), h.max(d))
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.06).max(1.0);
    (lo - pad, hi + pad)
}

/// One accuracy curve: (label, colour, dashed, [(day, mm)]).
pub type Curve<'a> = (&'a str, RGBColor, bool, Vec<(f64, f64)>);

/// One combination's small chart: (label, [(day, value, σ)]).
pub type Series = (String, Vec<(f64, f64, f64)>);

/// The accuracy of a robot's sessions over time: the nominal and the calibrated model's
/// cross-validated distance RMS, and what the noise model predicts for the latter.
#[expect(
    clippy::too_many_lines,
    reason = "one figure: its curves drawn on a linear or a log axis (as `iterations` does)"
)]
pub fn accuracy_over_time(
    nominal: &[(f64, f64)],
    calibrated: &[(f64, f64)],
    predicted: &[(f64, f64)],
) -> Result<String> {
    let curves: [Curve; 3] = [
        (
            "nominal (left-out pairs)",
            C_BEFORE,
            false,
            nominal.to_vec(),
        ),
        (
            "calibrated (left-out pairs)",
            C_TRAIN,
            false,
            calibrated.to_vec(),
        ),
        (
            "predicted for the calibrated",
            C_RMS,
            true,
            predicted.to_vec(),
        ),
    ];
    let all = || curves.iter().flat_map(|c| c.3.iter());
    let (x_lo, x_hi) = day_range(all().map(|p| p.0));
    let top = all().map(|p| p.1).fold(0.0, f64::max);
    let bottom = all()
        .map(|p| p.1)
        .filter(|v| *v > 0.0)
        .fold(f64::INFINITY, f64::min);
    // the nominal is often 100× the calibrated: a log scale shows both
    let log = top > 0.0 && bottom.is_finite() && top / bottom > 30.0;
    svg(|root| {
        let items: Vec<(String, Mark)> = curves
            .iter()
            .map(|(l, c, _, _)| ((*l).to_owned(), Mark::Line(*c)))
            .collect();
        let body = with_legend(root, &items)?;
        let builder = || chart_on(&body);
        macro_rules! draw {
            ($chart:expr, $yfmt:expr, $ydesc:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc("session date")
                    .y_desc($ydesc)
                    .x_labels(5)
                    .x_label_formatter(&date_fmt)
                    .y_label_formatter($yfmt)
                    .house_style()
                    .draw()
                    .map_err(err)?;
                for (_, color, dashed, pts) in &curves {
                    let style = color.stroke_width(2);
                    if *dashed {
                        chart
                            .draw_series(DashedLineSeries::new(pts.iter().copied(), 6, 4, style))
                            .map_err(err)?;
                    } else {
                        chart
                            .draw_series(LineSeries::new(pts.iter().copied(), style))
                            .map_err(err)?;
                    }
                    chart
                        .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
                        .map_err(err)?;
                }
            }};
        }
        if log {
            let chart = builder()
                .build_cartesian_2d(x_lo..x_hi, (bottom / 2.0..top * 2.0).log_scale())
                .map_err(err)?;
            draw!(chart, &log_fmt, "distance RMS (mm, log scale)");
        } else {
            let top = if top > 0.0 { top * 1.1 } else { 1.0 };
            let chart = builder()
                .build_cartesian_2d(x_lo..x_hi, 0.0..top)
                .map_err(err)?;
            let yf = lin_fmt(top);
            draw!(chart, &yf, "distance RMS (mm)");
        }
        if curves.iter().all(|c| c.3.is_empty()) {
            body.draw_text("no dated calibrated session", &note_style(), (260, 150))
                .map_err(err)?;
        }
        Ok(())
    })
}

/// Height of one small multiple.
const CELL: u32 = 170;
/// Small multiples a row.
const COLUMNS: usize = 3;

/// Each combination's value over time (± σ): one small chart per combination, `label` above it,
/// at most `COLUMNS` a row. `series`: (label, [(day, value, σ)]).
pub fn combinations_over_time(series: &[Series]) -> Result<String> {
    let rows = series.len().div_ceil(COLUMNS).max(1);
    let (x_lo, x_hi) = day_range(series.iter().flat_map(|s| s.1.iter().map(|p| p.0)));
    let height = CELL * rows as u32 + 8;
    svg_sized(height, |root| {
        let cells = root.margin(4, 4, 0, 0).split_evenly((rows, COLUMNS));
        for (cell, (label, points)) in cells.iter().zip(series) {
            let lo = points
                .iter()
                .map(|p| p.1 - p.2)
                .fold(f64::INFINITY, f64::min);
            let hi = points
                .iter()
                .map(|p| p.1 + p.2)
                .fold(f64::NEG_INFINITY, f64::max);
            let (y_lo, y_hi) = padded(lo, hi, 0.08);
            // plotters' naive text estimate: ~7 px a character at 12 px
            let room = (WIDTH as usize / COLUMNS).saturating_sub(20) / 6;
            let caption: String = if label.chars().count() > room {
                label
                    .chars()
                    .take(room.saturating_sub(1))
                    .chain(['…'])
                    .collect()
            } else {
                label.clone()
            };
            let mut chart = ChartBuilder::on(cell)
                .margin(4)
                .caption(caption, (FONT, 12).into_font().color(&INK))
                .x_label_area_size(22)
                .y_label_area_size(46)
                .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
                .map_err(err)?;
            let yf = lin_fmt(y_hi - y_lo);
            chart
                .configure_mesh()
                .x_labels(2)
                .y_labels(4)
                .x_label_formatter(&date_fmt)
                .y_label_formatter(&yf)
                .house_style()
                .label_style((FONT, 11).into_font().color(&INK))
                .draw()
                .map_err(err)?;
            chart
                .draw_series(LineSeries::new(
                    points.iter().map(|p| (p.0, p.1)),
                    C_TRAIN.stroke_width(1),
                ))
                .map_err(err)?;
            chart
                .draw_series(points.iter().map(|&(d, v, s)| {
                    ErrorBar::new_vertical(d, v - s, v, v + s, C_TRAIN.filled(), 6)
                }))
                .map_err(err)?;
        }
        Ok(())
    })
}
