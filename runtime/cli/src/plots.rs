//! Figures shaped like the paper's Figures 7 and 8, as PNG and SVG.

use anyhow::{anyhow, Context, Result};
use hoverguard_services::sim::TraceRow;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

const FONT_PATHS: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Registers a system TrueType font with plotters once.
fn ensure_font() -> Result<()> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let candidates = std::env::var("HOVERGUARD_FONT").into_iter().chain(FONT_PATHS.iter().map(|s| s.to_string()));
        for p in candidates {
            if let Ok(bytes) = std::fs::read(&p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return Ok(());
                }
            }
        }
        Err(format!(
            "no TrueType font for plots: tried {} (install Debian's fonts-dejavu-core, or set HOVERGUARD_FONT)",
            FONT_PATHS.join(", ")
        ))
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("plot: {e}")
}

/// Draws one figure twice, `<stem>.png` and `<stem>.svg`, with
/// `draw(area, args…)`, a function generic over the backend.
macro_rules! png_and_svg {
    ($dir:expr, $stem:literal, $size:expr, $draw:ident, $($arg:expr),*) => {{
        let png = $dir.join(concat!($stem, ".png"));
        $draw(BitMapBackend::new(&png, $size).into_drawing_area(), $($arg),*)
            .context(concat!($stem, ".png"))?;
        let svg = $dir.join(concat!($stem, ".svg"));
        $draw(SVGBackend::new(&svg, $size).into_drawing_area(), $($arg),*)
            .context(concat!($stem, ".svg"))
    }};
}

type Series<'a> = (&'a str, RGBColor, Box<dyn Fn(&TraceRow) -> f64 + 'a>);

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    y_label: &str,
    rows: &[TraceRow],
    series: Vec<Series<'_>>,
) -> Result<()> {
    let t_max = rows.last().map_or(1.0, |r| r.t);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, _, f) in &series {
        for r in rows {
            let v = f(r);
            if v.is_finite() {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
    }
    if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) {
        lo -= 0.5;
        hi += 0.5;
    }
    let pad = 0.05 * (hi - lo);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(52)
        .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(y_label)
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(err)?;
    for (name, color, f) in series {
        chart
            .draw_series(LineSeries::new(
                rows.iter().map(|r| (r.t, f(r))),
                color.stroke_width(1),
            ))
            .map_err(err)?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 12))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(err)?;
    Ok(())
}

const C_Z: RGBColor = RGBColor(0, 0, 0);
const C_YR: RGBColor = RGBColor(214, 39, 40);
const C_YV: RGBColor = RGBColor(31, 119, 180);
const C_REF: RGBColor = RGBColor(44, 160, 44);
const C_J: RGBColor = RGBColor(148, 103, 189);
const C_TH: RGBColor = RGBColor(127, 127, 127);
const C_U: RGBColor = RGBColor(255, 127, 14);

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
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
        let mut alarm = ChartBuilder::on(&bottom)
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
        root.present().map_err(err)
    }
    png_and_svg!(dir, "figure", (1000, 520), draw, title, m)
}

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
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 11))
                .draw()
                .map_err(err)?;
        }
        root.present().map_err(err)
    }
    let rows: Vec<serde_json::Value> = rows.as_array().cloned().unwrap_or_default();
    png_and_svg!(dir, "latency_vs_payload", (1500, 520), draw, &rows)
}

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

/// An axis's values as numbers, or their positions when one is not a number.
fn axis_coords(values: &[String]) -> (Vec<f64>, bool) {
    match values
        .iter()
        .map(|v| v.parse::<f64>())
        .collect::<Result<Vec<_>, _>>()
    {
        Ok(x) if x.iter().all(|v| v.is_finite()) => (x, true),
        _ => ((0..values.len()).map(|i| i as f64).collect(), false),
    }
}

fn law_color(law: &str) -> RGBColor {
    match law {
        "pd" => C_YR,
        "ftc1" => C_YV,
        _ => C_REF,
    }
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
        chart
            .draw_series(LineSeries::new(
                pts.iter().map(|p| (p.0, p.1)),
                color.stroke_width(2),
            ))
            .map_err(err)?
            .label(law.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 14, y)], color.stroke_width(2)));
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
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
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
        chart
            .draw_series(LineSeries::new(
                p.iter().map(|q| (q.0, q.1)),
                color.stroke_width(2),
            ))
            .map_err(err)?
            .label(law.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 14, y)], color.stroke_width(2)));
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
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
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

/// Viridis, by linear steps between five of its colours.
fn viridis(t: f64) -> RGBColor {
    const K: [(u8, u8, u8); 5] = [
        (68, 1, 84),
        (59, 82, 139),
        (33, 145, 140),
        (94, 201, 98),
        (253, 231, 37),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let s = t * 4.0;
    let i = (s.floor() as usize).min(3);
    let f = s - i as f64;
    let mix = |a: u8, b: u8| (a as f64 + (b as f64 - a as f64) * f).round() as u8;
    RGBColor(
        mix(K[i].0, K[i + 1].0),
        mix(K[i].1, K[i + 1].1),
        mix(K[i].2, K[i + 1].2),
    )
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

fn num4(v: f64) -> String {
    if !v.is_finite() {
        "—".into()
    } else if v.abs() >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.4}")
    }
}
