//! The paper's figures: Figure 7 (sensors, reference, the detector) and
//! Figure 8 (the outer law's v_ref), and a campaign's RMSE per law.

#[allow(unused_imports)]
use crate::plots::draw::*;
use anyhow::{Context, Result};
use hoverguard_services::sim::TraceRow;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// Figure 7: per law, sensors and reference (top) and detection (bottom).
fn fig7<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    flights: &[(&str, &[TraceRow])],
    j_th: f64,
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let cols = root.split_evenly((2, flights.len()));
    for (i, (law, rows)) in flights.iter().enumerate() {
        let top = &cols[i];
        let bottom = &cols[flights.len() + i];
        panel(
            top,
            &format!("{} — sensors and reference", law.to_uppercase()),
            "height [m]",
            rows,
            vec![
                ("y_r (altimeter)", C_YR, Box::new(|r: &TraceRow| r.y_r)),
                ("y_v (SLAM)", C_YV, Box::new(|r: &TraceRow| r.y_v)),
                ("z (truth)", C_Z, Box::new(|r: &TraceRow| r.z)),
                ("z_ref", C_REF, Box::new(|r: &TraceRow| r.z_ref)),
            ],
        )?;
        panel(
            bottom,
            &format!("{} — fault detection", law.to_uppercase()),
            "J_eval, flag",
            rows,
            vec![
                ("J_eval (eq. 15)", C_J, Box::new(|r: &TraceRow| r.j_eval)),
                ("J_th", C_TH, Box::new(move |_: &TraceRow| j_th)),
                (
                    "fault flag ×0.5",
                    C_YR,
                    Box::new(|r: &TraceRow| 0.5 * r.fault as f64),
                ),
            ],
        )?;
    }
    root.present().map_err(err)
}

/// Figure 8: the outer control action v_ref of each law.
fn fig8<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    flights: &[(&str, &[TraceRow])],
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let cells = root.split_evenly((flights.len(), 1));
    for (i, (law, rows)) in flights.iter().enumerate() {
        panel(
            &cells[i],
            &format!("{} — control action", law.to_uppercase()),
            "v_ref [m/s]",
            rows,
            vec![("v_ref (outer law)", C_U, Box::new(|r: &TraceRow| r.v_ref))],
        )?;
    }
    root.present().map_err(err)
}

/// Writes fig7 and fig8 as PNG and SVG into `dir`.
pub fn write_figures(dir: &Path, flights: &[(&str, &[TraceRow])], j_th: f64) -> Result<()> {
    ensure_font()?;
    let n = flights.len() as u32;
    let (w7, h7) = (520 * n.max(1), 640);
    let (w8, h8) = (900, 240 * n.max(1));
    png_and_svg!(dir, "fig7_detection", (w7, h7), fig7, flights, j_th)?;
    png_and_svg!(dir, "fig8_control", (w8, h8), fig8, flights)
}

/// Campaign figure: the RMSE of each law over seeds, as histograms.
pub fn write_campaign_figure(dir: &Path, per_law: &[(&str, &[f64])]) -> Result<()> {
    ensure_font()?;
    fn draw<DB: DrawingBackend>(
        root: DrawingArea<DB, Shift>,
        per_law: &[(&str, &[f64])],
    ) -> Result<()> {
        root.fill(&WHITE).map_err(err)?;
        let all: Vec<f64> = per_law
            .iter()
            .flat_map(|(_, v)| v.iter().copied())
            .filter(|v| v.is_finite())
            .collect();
        let lo = all.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = all.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if lo < hi {
            (lo, hi)
        } else {
            (lo - 1e-3, hi + 1e-3)
        };
        let bins = 40usize;
        let w = (hi - lo) / bins as f64;
        let hist = |v: &[f64]| {
            let mut h = vec![0usize; bins];
            for x in v {
                h[(((x - lo) / w) as usize).min(bins - 1)] += 1;
            }
            h
        };
        let max_count = per_law
            .iter()
            .map(|(_, v)| hist(v).into_iter().max().unwrap_or(0))
            .max()
            .unwrap_or(1);
        let mut chart = ChartBuilder::on(&root)
            .caption("RMSE of z_ref − z over seeds", ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(34)
            .y_label_area_size(48)
            .build_cartesian_2d(lo..hi, 0usize..(max_count + 1))
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("RMSE [m]")
            .y_desc("seeds")
            .draw()
            .map_err(err)?;
        for ((name, v), color) in per_law.iter().zip([C_YR, C_YV, C_REF]) {
            let h = hist(v);
            chart
                .draw_series(h.iter().enumerate().map(|(i, c)| {
                    let x0 = lo + i as f64 * w;
                    Rectangle::new([(x0, 0), (x0 + w, *c)], color.mix(0.35).filled())
                }))
                .map_err(err)?
                .label(*name)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 12, y + 5)], color.mix(0.6).filled())
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
        root.present().map_err(err)
    }
    png_and_svg!(dir, "campaign_rmse", (900, 480), draw, per_law)
}
