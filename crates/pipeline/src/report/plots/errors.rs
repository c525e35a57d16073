//! The figures of the errors: over the iterations, per pair before and after, and their
//! histograms.
use anyhow::Result;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{
    chart_on, err, int_fmt, lin_fmt, log_fmt, note_style, padded, svg, svg_sized, with_legend,
    HouseStyle, Mark, C_BEFORE, C_MAX, C_MEAN, C_RMS, C_TRAIN, C_VALID, FONT, INK,
};
use crate::report::input::{Iteration, Pair};

/// The max, mean and RMS error of each iteration, as (colour, points) curves.
fn iteration_curves(iters: &[Iteration]) -> Vec<(RGBColor, Vec<(f64, f64)>)> {
    type Series = (RGBColor, fn(&Iteration) -> Option<f64>);
    let series: [Series; 3] = [
        (C_MAX, |i| Some(i.max)),
        (C_MEAN, |i| Some(i.mean)),
        (C_RMS, |i| i.rms),
    ];
    series
        .iter()
        .map(|(c, get)| {
            (
                *c,
                iters
                    .iter()
                    .filter_map(|i| {
                        get(i)
                            .filter(|v| v.is_finite())
                            .map(|v| (i.iteration as f64, v))
                    })
                    .collect(),
            )
        })
        .collect()
}

/// The smallest positive and the largest value of the curves.
fn positive_range(curves: &[(RGBColor, Vec<(f64, f64)>)]) -> (f64, f64) {
    let y_hi = curves
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| q.1))
        .fold(0.0f64, f64::max);
    let y_lo = curves
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| q.1))
        .filter(|v| *v > 0.0)
        .fold(f64::INFINITY, f64::min);
    (y_lo, y_hi)
}

/// Like the paper's Fig. 3: max, mean and RMS distance error over the iterations (iteration 0 =
/// nominal). Linear like the paper; logarithmic when the error falls by more than 30×, so that the
/// later iterations stay readable.
pub fn iterations(iters: &[Iteration]) -> Result<String> {
    let curves = iteration_curves(iters);
    let (y_lo, y_hi) = positive_range(&curves);
    let log = y_hi > 0.0 && y_lo.is_finite() && y_hi / y_lo > 30.0;
    let n = iters.iter().map(|i| i.iteration).max().unwrap_or(0).max(1) as f64;
    svg(|root| {
        let mut items = vec![
            ("max".to_owned(), Mark::Line(C_MAX)),
            ("mean".to_owned(), Mark::Line(C_MEAN)),
        ];
        if iters.iter().any(|i| i.rms.is_some()) {
            items.push(("RMS".to_owned(), Mark::Line(C_RMS)));
        }
        let body = with_legend(root, &items)?;
        let builder = || chart_on(&body);
        macro_rules! draw {
            ($chart:expr, $yfmt:expr, $ydesc:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc("iteration (0 = nominal model)")
                    .y_desc($ydesc)
                    .x_labels((n as usize + 1).min(11))
                    .x_label_formatter(&int_fmt)
                    .y_label_formatter($yfmt)
                    .house_style()
                    .draw()
                    .map_err(err)?;
                for (color, pts) in &curves {
                    chart
                        .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))
                        .map_err(err)?;
                    chart
                        .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
                        .map_err(err)?;
                }
            }};
        }
        if log {
            let chart = builder()
                .build_cartesian_2d(-0.25..n + 0.25, (y_lo / 2.0..y_hi * 2.0).log_scale())
                .map_err(err)?;
            draw!(chart, &log_fmt, "distance error (mm, log scale)");
        } else {
            let top = if y_hi > 0.0 { y_hi * 1.08 } else { 1.0 };
            let chart = builder()
                .build_cartesian_2d(-0.25..n + 0.25, 0.0..top)
                .map_err(err)?;
            let yf = lin_fmt(top);
            draw!(chart, &yf, "distance error (mm)");
        }
        if iters.is_empty() {
            body.draw_text("no iterations recorded", &note_style(), (300, 150))
                .map_err(err)?;
        }
        Ok(())
    })
}

/// Like the paper's Fig. 4: the signed distance error of every pair before (nominal model, top
/// panel) and after calibration (bottom panel, its own scale: the errors shrink by orders of
/// magnitude); training pairs first, then validation pairs.
///
/// Beyond [`PAIRS_DRAWN`] pairs, an even sample of them and the [`PAIRS_EXTREMES`] largest
/// errors before and after are drawn, each at its place in the order (the figure's size stays
/// bounded whatever the session's); returns the figure and how many pairs it draws.
pub fn pairs(pairs: &[Pair]) -> Result<(String, usize)> {
    let mut ordered: Vec<&Pair> = pairs.iter().filter(|p| !p.is_validation()).collect();
    let n_train = ordered.len();
    ordered.extend(pairs.iter().filter(|p| p.is_validation()));
    let drawn = drawn_pairs(&ordered);
    let svg = svg_sized(PAIRS_HEIGHT, |root| {
        let mut items = vec![("before (nominal model)".to_owned(), Mark::Ring(C_BEFORE))];
        if n_train > 0 {
            items.push(("after, training".to_owned(), Mark::Dot(C_TRAIN)));
        }
        if n_train < ordered.len() {
            items.push(("after, validation".to_owned(), Mark::Dot(C_VALID)));
        }
        let body = with_legend(root, &items)?;
        let (top, bottom) = body.split_vertically(body.dim_in_pixel().1 / 2 - 12);
        pair_panel(&top, &ordered, &drawn, n_train, false)?;
        pair_panel(&bottom, &ordered, &drawn, n_train, true)?;
        if ordered.is_empty() {
            body.draw_text("no distance pairs", &note_style(), (320, 150))
                .map_err(err)?;
        }
        Ok(())
    })?;
    Ok((svg, drawn.len()))
}

pub const PAIRS_HEIGHT: u32 = 540;

/// Pairs drawn at most in the pair figure (beyond, a sample and the extremes).
pub const PAIRS_DRAWN: usize = 2000;
/// The largest errors before and after that the pair figure always draws.
pub const PAIRS_EXTREMES: usize = 100;

/// The indices (into `ordered`) of the pairs the figure draws: all of them up to
/// [`PAIRS_DRAWN`], else an even sample and the [`PAIRS_EXTREMES`] largest errors before and
/// after, in order.
fn drawn_pairs(ordered: &[&Pair]) -> Vec<usize> {
    let n = ordered.len();
    if n <= PAIRS_DRAWN {
        return (0..n).collect();
    }
    let even = PAIRS_DRAWN - 2 * PAIRS_EXTREMES;
    let mut keep: Vec<usize> = (0..even).map(|k| k * n / even).collect();
    for key in [
        (|p: &Pair| p.residual_before.abs()) as fn(&Pair) -> f64,
        |p: &Pair| p.residual_after.abs(),
    ] {
        let mut by: Vec<usize> = (0..n).collect();
        by.sort_by(|&a, &b| key(ordered[b]).total_cmp(&key(ordered[a])).then(a.cmp(&b)));
        keep.extend(by.into_iter().take(PAIRS_EXTREMES));
    }
    keep.sort_unstable();
    keep.dedup();
    keep
}

pub(super) fn pair_panel(
    area: &DrawingArea<SVGBackend, Shift>,
    ordered: &[&Pair],
    drawn: &[usize],
    n_train: usize,
    after: bool,
) -> Result<()> {
    let value = |p: &Pair| {
        if after {
            p.residual_after
        } else {
            p.residual_before
        }
    };
    let vals: Vec<(usize, f64)> = drawn.iter().map(|&i| (i, value(ordered[i]))).collect();
    let n = ordered.len().max(1) as f64;
    let (lo, hi) = vals
        .iter()
        .fold((0.0f64, 0.0f64), |(lo, hi), &(_, r)| (lo.min(r), hi.max(r)));
    let (lo, hi) = padded(lo, hi, 0.06);
    // room at the top of the upper panel for the set labels
    let hi = if after { hi } else { hi + (hi - lo) * 0.1 };
    let mut chart = ChartBuilder::on(area)
        .margin(14)
        .margin_top(6)
        .margin_bottom(if after { 14 } else { 2 })
        .x_label_area_size(if after { 50 } else { 26 })
        .y_label_area_size(70)
        .build_cartesian_2d(-0.5..n - 0.5, lo..hi)
        .map_err(err)?;
    let yf = lin_fmt(hi - lo);
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(if after { "after (mm)" } else { "before (mm)" })
        .x_label_formatter(&int_fmt)
        .y_label_formatter(&yf)
        .y_labels(6)
        .house_style();
    if after {
        mesh.x_desc("pair number (training, then validation); measured − model distance");
    }
    mesh.draw().map_err(err)?;
    chart
        .draw_series(LineSeries::new(
            [(-0.5, 0.0), (n - 0.5, 0.0)],
            INK.stroke_width(1),
        ))
        .map_err(err)?;
    if n_train > 0 && n_train < ordered.len() {
        draw_set_split(&mut chart, n_train as f64 - 0.5, (lo, hi), after)?;
    }
    draw_pair_points(&mut chart, &vals, n_train, after)?;
    Ok(())
}

/// A pair figure's chart: pair number against error, mm.
type PairChart<'a, 'b> =
    ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The dashed line between training and validation pairs at `x`, labelled in the upper panel.
fn draw_set_split(chart: &mut PairChart, x: f64, (lo, hi): (f64, f64), after: bool) -> Result<()> {
    chart
        .draw_series(DashedLineSeries::new(
            [(x, lo), (x, hi)],
            6,
            4,
            INK.stroke_width(1),
        ))
        .map_err(err)?;
    if !after {
        let style = (FONT, 15).into_font().color(&INK);
        let right = style.pos(Pos::new(HPos::Right, VPos::Top));
        let left = style.pos(Pos::new(HPos::Left, VPos::Top));
        chart
            .draw_series([
                EmptyElement::at((x, hi)) + Text::new("training", (-8, 2), right),
                EmptyElement::at((x, hi)) + Text::new("validation", (8, 2), left),
            ])
            .map_err(err)?;
    }
    Ok(())
}

/// The pairs' errors (index in the order, error): open before calibration, filled after
/// (training and validation coloured).
fn draw_pair_points(
    chart: &mut PairChart,
    vals: &[(usize, f64)],
    n_train: usize,
    after: bool,
) -> Result<()> {
    let r = if vals.len() > 400 { 2 } else { 3 };
    if after {
        for (color, train) in [(C_TRAIN, true), (C_VALID, false)] {
            chart
                .draw_series(
                    vals.iter()
                        .filter(|(i, _)| (*i < n_train) == train)
                        .map(|&(i, y)| Circle::new((i as f64, y), r, color.filled())),
                )
                .map_err(err)?;
        }
    } else {
        chart
            .draw_series(
                vals.iter()
                    .map(|&(i, y)| Circle::new((i as f64, y), r, C_BEFORE.stroke_width(1))),
            )
            .map_err(err)?;
    }
    Ok(())
}

/// Values for a log axis: zeros and negatives (numerically zero singular values) are drawn at a
/// floor 16 decades below the largest value.
pub(crate) fn log_clamped(values: &[f64]) -> (Vec<f64>, f64, f64) {
    let top = values
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let top = if top > 0.0 { top } else { 1.0 };
    let floor = top * 1e-16;
    let v: Vec<f64> = values
        .iter()
        .map(|&s| if s.is_finite() && s > floor { s } else { floor })
        .collect();
    let lo = v.iter().copied().fold(top, f64::min);
    (v, lo / 3.0, top * 3.0)
}

/// Bin edges and counts for a histogram symmetric about zero.
pub(super) fn bins(residuals: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let r = residuals.iter().map(|v| v.abs()).fold(0.0f64, f64::max);
    let r = if r > 0.0 { r * 1.0001 } else { 1.0 };
    let k = ((residuals.len() as f64).sqrt().ceil() as usize).clamp(6, 30);
    let k = k + k % 2; // even: zero is an edge
    let w = 2.0 * r / k as f64;
    let edges: Vec<f64> = (0..=k).map(|i| -r + w * i as f64).collect();
    let mut counts = vec![0usize; k];
    for &v in residuals {
        let i = (((v + r) / w).floor() as isize).clamp(0, k as isize - 1) as usize;
        counts[i] += 1;
    }
    (edges, counts)
}

/// Histogram of residuals (after calibration), with ±`noise` marked.
pub fn histogram(residuals: &[f64], noise: Option<f64>, what: &str) -> Result<String> {
    svg(|root| {
        let (edges, counts) = bins(residuals);
        let (x0, x1) = (edges[0], edges[edges.len() - 1]);
        let noise = noise.filter(|s| *s > 0.0 && *s < x1);
        let mut items = vec![(
            format!("{} {what} pairs", residuals.len()),
            Mark::Bar(C_VALID),
        )];
        if noise.is_some() {
            items.push(("± noise level".to_owned(), Mark::Line(INK)));
        }
        let body = with_legend(root, &items)?;
        let top = counts.iter().copied().max().unwrap_or(0).max(1) as f64 * 1.08;
        let mut chart = ChartBuilder::on(&body)
            .margin(14)
            .margin_top(6)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, 0.0..top)
            .map_err(err)?;
        let xf = lin_fmt(x1 - x0);
        chart
            .configure_mesh()
            .x_desc("measured − calibrated distance (mm)")
            .y_desc("pairs")
            .x_label_formatter(&xf)
            .y_label_formatter(&int_fmt)
            .house_style()
            .draw()
            .map_err(err)?;
        let bars = || counts.iter().enumerate().filter(|(_, &c)| c > 0);
        chart
            .draw_series(bars().map(|(i, &c)| {
                Rectangle::new(
                    [(edges[i], 0.0), (edges[i + 1], c as f64)],
                    C_VALID.mix(0.75).filled(),
                )
            }))
            .map_err(err)?;
        chart
            .draw_series(bars().map(|(i, &c)| {
                Rectangle::new(
                    [(edges[i], 0.0), (edges[i + 1], c as f64)],
                    WHITE.stroke_width(1),
                )
            }))
            .map_err(err)?;
        if let Some(s) = noise {
            for x in [-s, s] {
                chart
                    .draw_series(DashedLineSeries::new(
                        [(x, 0.0), (x, top)],
                        6,
                        4,
                        INK.stroke_width(1),
                    ))
                    .map_err(err)?;
            }
        }
        if residuals.is_empty() {
            body.draw_text("no pairs", &note_style(), (340, 150))
                .map_err(err)?;
        }
        Ok(())
    })
}
