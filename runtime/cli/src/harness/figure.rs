//! A case's flight drawn as a history: z, z_ref, y_r and y_v above the
//! alarm, each fault a shaded interval, each death and rejoin a mark.

#[allow(unused_imports)]
use crate::plots::draw::*;
use anyhow::{Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// Beyond this many faults or marks, a figure draws them unlabelled.
const MAX_LABELS: usize = 24;

/// Shades of the fault intervals of a case figure, one per fault kind.
const FAULT_SHADES: [RGBColor; 4] = [
    RGBColor(255, 187, 120),
    RGBColor(174, 199, 232),
    RGBColor(255, 152, 150),
    RGBColor(197, 176, 213),
];

/// A case's figure, drawn as Jepsen draws a history: z, z_ref, y_r and
/// y_v over time above the alarm, each injected fault a shaded, labelled
/// interval, restarts and degraded modes as marked instants.
pub fn write_case_figure(
    dir: &Path,
    case: &crate::harness::Case,
    role: crate::harness::Role,
    m: &crate::harness::Measured,
) -> Result<()> {
    let title = format!(
        "{} ({}, {}{})",
        case.name,
        m.law,
        role.label(),
        if role == crate::harness::Role::Twin {
            format!(": {} off", case.twin.mitigation.label())
        } else {
            String::new()
        }
    );
    write_flight_figure(dir, &title, m)
}

/// The figure of one measured flight, `figure.png` and `figure.svg`.
pub fn write_flight_figure(dir: &Path, title: &str, m: &crate::harness::Measured) -> Result<()> {
    ensure_font()?;
    fn draw<DB: DrawingBackend>(
        root: DrawingArea<DB, Shift>,
        title: &str,
        m: &crate::harness::Measured,
    ) -> Result<()> {
        root.fill(&WHITE).map_err(err)?;
        let root = root.titled(title, ("sans-serif", 18)).map_err(err)?;
        let (top, bottom) = root.split_vertically((78).percent());
        let tr = &m.trace;
        let t_max = tr.last().map_or(1.0, |p| p.t).max(1e-3);
        let vals = tr
            .iter()
            .flat_map(|p| [p.z, p.z_ref, p.y_r, p.y_v])
            .filter(|v| v.is_finite());
        let (lo, hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        let (lo, hi) = if lo < hi { (lo, hi) } else { (0.0, 1.0) };
        let (lo, hi) = (lo.min(0.0), hi + 0.08 * (hi - lo));
        let mut chart = ChartBuilder::on(&top)
            .margin(8)
            .x_label_area_size(0)
            .y_label_area_size(52)
            .build_cartesian_2d(0.0..t_max, lo..hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .y_desc("height [m]")
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(err)?;
        shade_faults(&mut chart, m, (lo, hi), t_max)?;
        for (name, color, get) in [
            (
                "z",
                C_Z,
                (|p: &crate::harness::Point| p.z) as fn(&crate::harness::Point) -> f64,
            ),
            ("z_ref", C_REF, |p| p.z_ref),
            ("y_r", C_YR, |p| p.y_r),
            ("y_v", C_YV, |p| p.y_v),
        ] {
            chart
                .draw_series(LineSeries::new(
                    tr.iter()
                        .filter(|p| get(p).is_finite())
                        .map(|p| (p.t, get(p))),
                    color.stroke_width(if name == "z" { 2 } else { 1 }),
                ))
                .map_err(err)?
                .label(name)
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 14, y)], color.stroke_width(2))
                });
        }
        draw_marks(&mut chart, m, (lo, hi))?;
        legend(&mut chart, SeriesLabelPosition::LowerRight, None)?;
        draw_alarm(&bottom, m, t_max)?;
        root.present().map_err(err)
    }
    png_and_svg!(dir, "figure", (1000, 520), draw, title, m)
}

type Chart<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// Each fault a shaded interval, a shade per kind, labelled unless there
/// are too many.
fn shade_faults<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    m: &crate::harness::Measured,
    (lo, hi): (f64, f64),
    t_max: f64,
) -> Result<()> {
    let mut kinds: Vec<&str> = Vec::new();
    for iv in &m.faults {
        let k = match kinds.iter().position(|x| *x == iv.label) {
            Some(k) => k,
            None => {
                kinds.push(&iv.label);
                kinds.len() - 1
            }
        };
        let shade = FAULT_SHADES[k % FAULT_SHADES.len()];
        // an instant fault (a kill) gets a visible width
        let b = iv.end_s.max(iv.start_s + t_max / 300.0);
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(iv.start_s, lo), (b, hi)],
                shade.mix(0.45).filled(),
            )))
            .map_err(err)?;
        // a long history (a chaos flight) keeps its shades, not its labels
        if m.faults.len() <= MAX_LABELS {
            chart
                .draw_series(std::iter::once(Text::new(
                    iv.label.clone(),
                    (iv.start_s, hi - (0.04 + 0.05 * (k % 4) as f64) * (hi - lo)),
                    ("sans-serif", 12),
                )))
                .map_err(err)?;
        }
    }
    Ok(())
}

/// Each death, rejoin and degraded mode a marked instant.
fn draw_marks<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    m: &crate::harness::Measured,
    (lo, hi): (f64, f64),
) -> Result<()> {
    for (i, (t, label)) in m.marks.iter().enumerate() {
        chart
            .draw_series(std::iter::once(PathElement::new(
                [(*t, lo), (*t, hi)],
                BLACK.mix(0.6).stroke_width(1),
            )))
            .map_err(err)?;
        // staggered, and short: a degraded mode's name before its colon
        let short = label.split(':').next().unwrap_or(label).to_string();
        if m.marks.len() <= MAX_LABELS {
            chart
                .draw_series(std::iter::once(Text::new(
                    short,
                    (*t, lo + (0.03 + 0.045 * (i % 6) as f64) * (hi - lo)),
                    ("sans-serif", 11),
                )))
                .map_err(err)?;
        }
    }
    Ok(())
}

/// The alarm below the heights, over the faults' intervals.
fn draw_alarm<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    m: &crate::harness::Measured,
    t_max: f64,
) -> Result<()> {
    let tr = &m.trace;
    let mut alarm = ChartBuilder::on(area)
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(52)
        .build_cartesian_2d(0.0..t_max, -0.1..1.1)
        .map_err(err)?;
    alarm
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc("alarm")
        .y_labels(2)
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(err)?;
    for iv in &m.faults {
        let b = iv.end_s.max(iv.start_s + t_max / 300.0);
        alarm
            .draw_series(std::iter::once(Rectangle::new(
                [(iv.start_s, -0.1), (b, 1.1)],
                FAULT_SHADES[0].mix(0.25).filled(),
            )))
            .map_err(err)?;
    }
    alarm
        .draw_series(LineSeries::new(
            tr.iter().map(|p| (p.t, p.alarm as u8 as f64)),
            C_J.stroke_width(2),
        ))
        .map_err(err)?;
    Ok(())
}
