//! The shared drawing: fonts, panels, colours and the PNG-and-SVG writer.

use anyhow::{anyhow, Result};
use hoverguard_services::sim::TraceRow;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::sync::OnceLock;

pub(crate) const FONT_PATHS: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Registers a system TrueType font with plotters once.
pub(crate) fn ensure_font() -> Result<()> {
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

/// The legend as every figure draws it: on a light box at `pos`, in the
/// figure's label font (`font` px; plotters' default when None).
pub(crate) fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    pos: SeriesLabelPosition,
    font: Option<u32>,
) -> Result<()> {
    let mut l = chart.configure_series_labels();
    l.position(pos)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK);
    if let Some(px) = font {
        l.label_font(("sans-serif", px));
    }
    l.draw().map_err(err)
}

/// One law's line through `pts`, 2 px wide, labelled for the legend.
pub(crate) fn law_line<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    pts: impl Iterator<Item = (f64, f64)>,
    color: RGBColor,
    law: &str,
) -> Result<()> {
    chart
        .draw_series(LineSeries::new(pts, color.stroke_width(2)))
        .map_err(err)?
        .label(law)
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 14, y)], color.stroke_width(2)));
    Ok(())
}

pub(crate) fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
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
pub(crate) use png_and_svg;

pub(crate) type Series<'a> = (&'a str, RGBColor, Box<dyn Fn(&TraceRow) -> f64 + 'a>);

pub(crate) fn panel<DB: DrawingBackend>(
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
    legend(&mut chart, SeriesLabelPosition::UpperRight, Some(12))?;
    Ok(())
}

/// An axis's values as numbers, or their positions when one is not a number.
pub(crate) fn axis_coords(values: &[String]) -> (Vec<f64>, bool) {
    match values
        .iter()
        .map(|v| v.parse::<f64>())
        .collect::<Result<Vec<_>, _>>()
    {
        Ok(x) if x.iter().all(|v| v.is_finite()) => (x, true),
        _ => ((0..values.len()).map(|i| i as f64).collect(), false),
    }
}

pub(crate) fn law_color(law: &str) -> RGBColor {
    match law {
        "pd" => C_YR,
        "ftc1" => C_YV,
        _ => C_REF,
    }
}

/// Viridis, by linear steps between five of its colours.
pub(crate) fn viridis(t: f64) -> RGBColor {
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

pub(crate) fn num4(v: f64) -> String {
    if !v.is_finite() {
        "—".into()
    } else if v.abs() >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.4}")
    }
}

pub(crate) const C_Z: RGBColor = RGBColor(0, 0, 0);
pub(crate) const C_YR: RGBColor = RGBColor(214, 39, 40);
pub(crate) const C_YV: RGBColor = RGBColor(31, 119, 180);
pub(crate) const C_REF: RGBColor = RGBColor(44, 160, 44);
pub(crate) const C_J: RGBColor = RGBColor(148, 103, 189);
pub(crate) const C_TH: RGBColor = RGBColor(127, 127, 127);
pub(crate) const C_U: RGBColor = RGBColor(255, 127, 14);
