//! The figures of identifiability: the Jacobian's singular values and the rank cut, and the
//! methods compared.
use anyhow::Result;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::errors::log_clamped;
use super::{
    err, int_fmt, log_fmt, note_style, svg, with_legend, HouseStyle, Mark, C_MAX, C_RMS, C_TRAIN,
    FONT, PALETTE,
};

/// Singular values of the identification Jacobian, log scale, with the rank cut marked.
pub fn singular_values(sv: &[f64], rank: usize, threshold: Option<f64>) -> Result<String> {
    svg(|root| {
        let rank = rank.min(sv.len());
        let (v, lo, hi) = log_clamped(sv);
        let threshold = threshold.filter(|t| *t > lo && *t < hi);
        let mut items = vec![(format!("kept ({rank})"), Mark::Dot(C_TRAIN))];
        if sv.len() > rank {
            items.push((format!("dropped ({})", sv.len() - rank), Mark::Ring(C_MAX)));
        }
        if threshold.is_some() {
            items.push(("rank threshold".to_owned(), Mark::Line(C_RMS)));
        }
        let body = with_legend(root, &items)?;
        let n = v.len().max(1) as f64;
        let mut chart = ChartBuilder::on(&body)
            .margin(14)
            .margin_top(6)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(0.5..n + 0.5, (lo..hi).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("index i (largest first)")
            .y_desc("singular value σᵢ")
            .x_labels((v.len() + 1).min(13))
            .x_label_formatter(&int_fmt)
            .y_label_formatter(&log_fmt)
            .house_style()
            .draw()
            .map_err(err)?;
        if let Some(t) = threshold {
            chart
                .draw_series(DashedLineSeries::new(
                    [(0.5, t), (n + 0.5, t)],
                    3,
                    3,
                    C_RMS.stroke_width(1),
                ))
                .map_err(err)?;
        }
        let pts: Vec<(f64, f64)> = v
            .iter()
            .enumerate()
            .map(|(i, &s)| (i as f64 + 1.0, s))
            .collect();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), C_RMS.stroke_width(1)))
            .map_err(err)?;
        chart
            .draw_series(
                pts.iter()
                    .take(rank)
                    .map(|&p| Circle::new(p, 4, C_TRAIN.filled())),
            )
            .map_err(err)?;
        if pts.len() > rank {
            draw_rank_cut(&mut chart, &pts, rank, (lo, hi))?;
        }
        if sv.is_empty() {
            body.draw_text("no singular values recorded", &note_style(), (280, 150))
                .map_err(err)?;
        }
        Ok(())
    })
}

/// Identifiability per measurement method: each method's singular values relative to its largest.
pub fn methods(methods: &[(&str, &crate::report::input::Method)]) -> Result<String> {
    svg(|root| {
        let items: Vec<(String, Mark)> = methods
            .iter()
            .enumerate()
            .map(|(k, (name, m))| {
                (
                    format!("{name} ({})", m.rank),
                    Mark::Line(PALETTE[k % PALETTE.len()]),
                )
            })
            .collect();
        let body = with_legend(root, &items)?;
        let curves = relative_curves(methods);
        let n = curves.iter().map(Vec::len).max().unwrap_or(0).max(1) as f64;
        let lo = curves.iter().flatten().copied().fold(1.0f64, f64::min) / 3.0;
        let mut chart = ChartBuilder::on(&body)
            .margin(14)
            .margin_top(6)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(0.5..n + 0.5, (lo..3.0).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("index i (largest first)")
            .y_desc("σᵢ / σ₁")
            .x_labels((n as usize + 1).min(13))
            .x_label_formatter(&int_fmt)
            .y_label_formatter(&log_fmt)
            .house_style()
            .draw()
            .map_err(err)?;
        for (k, ((_, m), curve)) in methods.iter().zip(&curves).enumerate() {
            draw_method(&mut chart, curve, m.rank, PALETTE[k % PALETTE.len()])?;
        }
        if methods.is_empty() {
            body.draw_text("no per-method analysis recorded", &note_style(), (260, 150))
                .map_err(err)?;
        }
        Ok(())
    })
}

/// A log-scale chart of singular values against their index.
type LogChart<'a, 'b> =
    ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, LogCoord<f64>>>;

/// The dropped singular values (hollow) and the dashed, labelled rank cut.
fn draw_rank_cut(
    chart: &mut LogChart,
    pts: &[(f64, f64)],
    rank: usize,
    (lo, hi): (f64, f64),
) -> Result<()> {
    chart
        .draw_series(
            pts.iter()
                .skip(rank)
                .map(|&p| Circle::new(p, 4, C_MAX.stroke_width(2))),
        )
        .map_err(err)?;
    let x = rank as f64 + 0.5;
    chart
        .draw_series(DashedLineSeries::new(
            [(x, lo), (x, hi)],
            6,
            4,
            C_MAX.stroke_width(1),
        ))
        .map_err(err)?;
    let style = (FONT, 15)
        .into_font()
        .color(&C_MAX)
        .pos(Pos::new(HPos::Right, VPos::Top));
    chart
        .draw_series([
            EmptyElement::at((x, hi)) + Text::new(format!("rank cut: {rank}"), (-8, 2), style)
        ])
        .map_err(err)?;
    Ok(())
}

/// Each method's singular values relative to its largest (at least 10⁻¹⁶).
fn relative_curves(methods: &[(&str, &crate::report::input::Method)]) -> Vec<Vec<f64>> {
    methods
        .iter()
        .map(|(_, m)| {
            let top = m.singular_values.iter().copied().fold(0.0f64, f64::max);
            let top = if top > 0.0 { top } else { 1.0 };
            m.singular_values
                .iter()
                .map(|s| (s / top).max(1e-16))
                .collect()
        })
        .collect()
}

/// One method's curve: kept values filled, dropped ones hollow.
fn draw_method(chart: &mut LogChart, curve: &[f64], rank: usize, color: RGBColor) -> Result<()> {
    let pts: Vec<(f64, f64)> = curve
        .iter()
        .enumerate()
        .map(|(i, &s)| (i as f64 + 1.0, s))
        .collect();
    chart
        .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))
        .map_err(err)?;
    // kept values filled, dropped ones hollow
    chart
        .draw_series(pts.iter().enumerate().map(|(i, &p)| {
            let style = if i < rank {
                color.filled()
            } else {
                WHITE.filled()
            };
            Circle::new(p, 3, style)
        }))
        .map_err(err)?;
    chart
        .draw_series(
            pts.iter()
                .skip(rank)
                .map(|&p| Circle::new(p, 3, color.stroke_width(1))),
        )
        .map_err(err)?;
    Ok(())
}
