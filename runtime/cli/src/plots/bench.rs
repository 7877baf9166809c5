//! `runtime bench`'s figure: one-way latency against payload.

#[allow(unused_imports)]
use crate::plots::draw::*;
use anyhow::{Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// Latency against payload size, one panel per mode, as iceoryx2's own
/// comparison draws it: log-log, p50 solid, p99 faint.
pub fn write_bench_figure(dir: &Path, rows: &serde_json::Value) -> Result<()> {
    ensure_font()?;
    fn draw<DB: DrawingBackend>(
        root: DrawingArea<DB, Shift>,
        rows: &[serde_json::Value],
    ) -> Result<()> {
        root.fill(&WHITE).map_err(err)?;
        let modes = ["event_same_cpu", "event_other_cpu", "poll_other_cpu"];
        let kinds = [
            ("iceoryx2", RGBColor(31, 119, 180)),
            ("layer", RGBColor(44, 160, 44)),
            ("uds", RGBColor(214, 39, 40)),
            ("udp", RGBColor(255, 127, 14)),
            ("crossbeam", RGBColor(148, 103, 189)),
            ("zenoh", RGBColor(140, 86, 75)),
        ];
        let us = |x: &serde_json::Value, k: &str| x[k].as_f64().map(|v| (v / 1000.0).max(0.01));
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for x in rows {
            for k in ["p50_ns", "p99_ns"] {
                if let Some(v) = us(x, k) {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
        }
        if !lo.is_finite() {
            return root.present().map_err(err);
        }
        let panels = root.split_evenly((1, modes.len()));
        for (area, mode) in panels.iter().zip(modes) {
            let mut chart = ChartBuilder::on(area)
                .caption(mode.replace('_', " "), ("sans-serif", 16))
                .margin(8)
                .x_label_area_size(34)
                .y_label_area_size(52)
                .build_cartesian_2d(
                    (40.0f64..2.0e6).log_scale(),
                    ((lo * 0.7)..(hi * 1.5)).log_scale(),
                )
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("payload [bytes]")
                .y_desc("one-way latency [µs]")
                .x_label_formatter(&|v| {
                    if *v >= 1e6 {
                        format!("{:.1}M", v / 1048576.0)
                    } else if *v >= 1024.0 {
                        format!("{:.0}K", v / 1024.0)
                    } else {
                        format!("{v:.0}")
                    }
                })
                .draw()
                .map_err(err)?;
            for (kind, color) in kinds {
                let pts = |k: &str| -> Vec<(f64, f64)> {
                    rows.iter()
                        .filter(|x| x["transport"] == kind && x["mode"] == mode)
                        .filter_map(|x| Some((x["payload_bytes"].as_f64()?, us(x, k)?)))
                        .collect()
                };
                let p50 = pts("p50_ns");
                if p50.is_empty() {
                    continue;
                }
                chart
                    .draw_series(LineSeries::new(p50.clone(), color.stroke_width(2)))
                    .map_err(err)?
                    .label(format!("{kind} p50"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 14, y)], color.stroke_width(2))
                    });
                chart
                    .draw_series(p50.iter().map(|p| Circle::new(*p, 3, color.filled())))
                    .map_err(err)?;
                chart
                    .draw_series(LineSeries::new(
                        pts("p99_ns"),
                        color.mix(0.4).stroke_width(1),
                    ))
                    .map_err(err)?;
            }
            legend(&mut chart, SeriesLabelPosition::UpperLeft, Some(11))?;
        }
        root.present().map_err(err)
    }
    let rows: Vec<serde_json::Value> = rows.as_array().cloned().unwrap_or_default();
    png_and_svg!(dir, "latency_vs_payload", (1500, 520), draw, &rows)
}
