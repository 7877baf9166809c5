//! A sweep's figures: lines for one axis with the detector's trade-off,
//! heat maps per law for two.

#[allow(unused_imports)]
use crate::plots::draw::*;
use anyhow::{Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// A sweep's figures: for one axis, each law's mean RMSE (95 % CI) against
/// it (`sweep`) and the detector's trade-off, detection latency against false
/// alarms per flight, one point per value (`sweep-detection`); for two, heat
/// maps of the mean RMSE per law and of the share of seeds beating PD.
pub fn write_grid_figures(dir: &Path, r: &crate::sweep::SweepResult) -> Result<()> {
    ensure_font()?;
    // axes of one value are fixed settings, not dimensions of the figure
    let varying: Vec<usize> = (0..r.axes.len())
        .filter(|&i| r.axes[i].values.len() > 1)
        .collect();
    match varying[..] {
        [ax] => {
            png_and_svg!(dir, "sweep", (900, 520), draw_sweep_lines, r, ax)?;
            png_and_svg!(
                dir,
                "sweep-detection",
                (900, 560),
                draw_sweep_detection,
                r,
                ax
            )
        }
        [ax, ay] => {
            let panels = heat_panels(r);
            let cols = panels.len().min(3);
            let rows = panels.len().div_ceil(cols.max(1));
            let size = (440 * cols as u32, 400 * rows as u32 + 30);
            png_and_svg!(dir, "sweep", size, draw_sweep_heat, r, &panels, (ax, ay))
        }
        _ => {
            eprintln!(
                "note: a sweep over {} axes of more than one value has no figure (one: lines; two: heat maps)",
                varying.len()
            );
            Ok(())
        }
    }
}

/// Where a row's value of axis `ax` is among that axis's values.
fn index_on(r: &crate::sweep::SweepResult, row: &crate::sweep::Row, ax: usize) -> usize {
    r.axes[ax]
        .values
        .iter()
        .position(|v| *v == row.values[ax])
        .unwrap_or(0)
}

fn draw_sweep_lines<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    r: &crate::sweep::SweepResult,
    ax: usize,
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let axis = &r.axes[ax];
    let (xs, numeric) = axis_coords(&axis.values);
    let (x0, x1) = (xs[0].min(xs[xs.len() - 1]), xs[0].max(xs[xs.len() - 1]));
    let pad = 0.05 * (x1 - x0).max(1e-9);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for row in &r.rows {
        for v in row.rmse_ci95.iter().flatten() {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
    }
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    let ypad = 0.1 * (hi - lo).max(1e-6);
    let n = r.rows.first().map_or(0, |x| x.seeds);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{}: mean RMSE of z_ref − z, 95 % CI, {n} seeds, against {}",
                r.scenario, axis.key
            ),
            ("sans-serif", 16),
        )
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d((x0 - pad)..(x1 + pad), (lo - ypad)..(hi + ypad))
        .map_err(err)?;
    let labels = axis.values.clone();
    chart
        .configure_mesh()
        .x_desc(axis.key.as_str())
        .y_desc("RMSE [m]")
        .x_label_formatter(&|x: &f64| {
            if numeric {
                crate::sweep::decimal(*x)
            } else {
                labels.get(x.round() as usize).cloned().unwrap_or_default()
            }
        })
        .draw()
        .map_err(err)?;
    for (k, law) in r.provenance.laws.iter().enumerate() {
        let color = law_color(law);
        let dx = (k as f64 - 1.0) * pad * 0.3;
        let pts: Vec<(f64, f64, f64, f64)> = r
            .rows
            .iter()
            .filter(|x| &x.law == law)
            .filter_map(|x| {
                let (m, [a, b]) = (x.rmse_mean?, x.rmse_ci95);
                Some((xs[index_on(r, x, ax)] + dx, m, a?, b?))
            })
            .collect();
        law_line(&mut chart, pts.iter().map(|p| (p.0, p.1)), color, law)?;
        chart
            .draw_series(
                pts.iter()
                    .map(|p| PathElement::new([(p.0, p.2), (p.0, p.3)], color.stroke_width(1))),
            )
            .map_err(err)?;
        chart
            .draw_series(
                pts.iter()
                    .map(|p| Circle::new((p.0, p.1), 3, color.filled())),
            )
            .map_err(err)?;
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft, None)?;
    root.present().map_err(err)
}

fn draw_sweep_detection<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    r: &crate::sweep::SweepResult,
    ax: usize,
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let pts = |law: &str| -> Vec<(f64, f64, String)> {
        r.rows
            .iter()
            .filter(|x| x.law == law)
            .filter_map(|x| {
                Some((
                    x.false_alarms_per_flight?,
                    x.detection_latency_mean_s?,
                    x.values[ax].clone(),
                ))
            })
            .collect()
    };
    let all: Vec<(f64, f64, String)> = r.provenance.laws.iter().flat_map(|l| pts(l)).collect();
    let fold = |f: fn(&(f64, f64, String)) -> f64| {
        all.iter()
            .map(f)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            })
    };
    let (mut x0, mut x1) = fold(|p| p.0);
    let (mut y0, mut y1) = fold(|p| p.1);
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    let (xp, yp) = (0.08 * (x1 - x0).max(1e-3), 0.08 * (y1 - y0).max(1e-3));
    let n = r.rows.first().map_or(0, |x| x.seeds);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{}: the detector's trade-off over {}, {n} seeds",
                r.scenario, r.axes[ax].key
            ),
            ("sans-serif", 16),
        )
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((x0 - xp).max(0.0)..(x1 + xp), (y0 - yp).max(0.0)..(y1 + yp))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("false alarms per flight (after start-up)")
        .y_desc("mean detection latency [s]")
        .draw()
        .map_err(err)?;
    for (k, law) in r.provenance.laws.iter().enumerate() {
        let color = law_color(law);
        let p = pts(law);
        law_line(&mut chart, p.iter().map(|q| (q.0, q.1)), color, law)?;
        chart
            .draw_series(p.iter().map(|q| Circle::new((q.0, q.1), 3, color.filled())))
            .map_err(err)?;
        if k == 0 {
            // each point's value, once
            chart
                .draw_series(
                    p.iter().map(|q| {
                        Text::new(q.2.clone(), (q.0, q.1), ("sans-serif", 12).into_font())
                    }),
                )
                .map_err(err)?;
        }
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight, None)?;
    root.present().map_err(err)
}

/// (title, law, value of a row) of each heat map.
type HeatPanel = (String, String, fn(&crate::sweep::Row) -> Option<f64>);

fn heat_panels(r: &crate::sweep::SweepResult) -> Vec<HeatPanel> {
    let mut v: Vec<HeatPanel> = r
        .provenance
        .laws
        .iter()
        .map(|l| {
            (
                format!("{l}: mean RMSE [m]"),
                l.clone(),
                (|x: &crate::sweep::Row| x.rmse_mean) as fn(&_) -> _,
            )
        })
        .collect();
    if r.provenance.laws.iter().any(|l| l == "pd") {
        for l in r.provenance.laws.iter().filter(|l| *l != "pd") {
            v.push((format!("{l}: share of seeds beating PD"), l.clone(), |x| {
                x.beats_pd
            }));
        }
    }
    v
}

fn draw_sweep_heat<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    r: &crate::sweep::SweepResult,
    panels: &[HeatPanel],
    (ax, ay): (usize, usize),
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let n = r.rows.first().map_or(0, |x| x.seeds);
    let root = root
        .titled(
            &format!(
                "{}: {} × {}, {n} seeds at every point",
                r.scenario, r.axes[ax].key, r.axes[ay].key
            ),
            ("sans-serif", 18),
        )
        .map_err(err)?;
    let cols = panels.len().min(3);
    let areas = root.split_evenly((panels.len().div_ceil(cols), cols));
    let (nx, ny) = (r.axes[ax].values.len(), r.axes[ay].values.len());
    for ((title, law, value), area) in panels.iter().zip(areas.iter()) {
        let cells: Vec<(usize, usize, Option<f64>)> = r
            .rows
            .iter()
            .filter(|x| &x.law == law)
            .map(|x| (index_on(r, x, ax), index_on(r, x, ay), value(x)))
            .collect();
        let (lo, hi) = cells
            .iter()
            .filter_map(|c| c.2)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
        let span = if hi > lo { hi - lo } else { 1.0 };
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("{title}: {} to {}", num4(lo), num4(hi)),
                ("sans-serif", 14),
            )
            .margin(8)
            .x_label_area_size(36)
            .y_label_area_size(50)
            // a..b segmented has a segment for b too
            .build_cartesian_2d(
                (0..(nx as i32 - 1).max(0)).into_segmented(),
                (0..(ny as i32 - 1).max(0)).into_segmented(),
            )
            .map_err(err)?;
        let (xl, yl) = (r.axes[ax].values.clone(), r.axes[ay].values.clone());
        // a value's label at the centre of its column or row
        let at = |labels: &[String], v: &SegmentValue<i32>| match v {
            SegmentValue::CenterOf(i) => labels.get(*i as usize).cloned().unwrap_or_default(),
            _ => String::new(),
        };
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(r.axes[ax].key.as_str())
            .y_desc(r.axes[ay].key.as_str())
            .x_labels(nx + 1)
            .y_labels(ny + 1)
            .x_label_formatter(&|v| at(&xl, v))
            .y_label_formatter(&|v| at(&yl, v))
            .draw()
            .map_err(err)?;
        let seg = |k: usize| SegmentValue::Exact(k as i32);
        chart
            .draw_series(cells.iter().map(|&(i, j, v)| {
                let c = v.map_or(RGBColor(200, 200, 200), |v| viridis((v - lo) / span));
                Rectangle::new([(seg(i), seg(j)), (seg(i + 1), seg(j + 1))], c.filled())
            }))
            .map_err(err)?;
        if nx <= 12 && ny <= 12 {
            chart
                .draw_series(cells.iter().filter_map(|&(i, j, v)| {
                    let v = v?;
                    let ink = if (v - lo) / span > 0.6 { BLACK } else { WHITE };
                    Some(Text::new(
                        num4(v),
                        (
                            SegmentValue::CenterOf(i as i32),
                            SegmentValue::CenterOf(j as i32),
                        ),
                        ("sans-serif", 10).into_font().color(&ink).pos(
                            plotters::style::text_anchor::Pos::new(
                                plotters::style::text_anchor::HPos::Center,
                                plotters::style::text_anchor::VPos::Center,
                            ),
                        ),
                    ))
                }))
                .map_err(err)?;
        }
    }
    root.present().map_err(err)
}
