//! Plots of simulation results (SVG or PNG, with plotters): the chosen
//! variables against time, one line each, axes labelled with names and
//! units. PNG text uses Noto Sans compiled into the binary (ab_glyph), so
//! no system fonts are needed.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use vib_runtime::Results;

/// How many variables a plot draws when none are named: the first ones.
pub const DEFAULT_LINES: usize = 8;

/// Draws `vars` (all result columns when empty, at most 8) against time,
/// as SVG or PNG by the extension of `path`.
pub fn plot(
    path: &Path,
    title: &str,
    r: &Results,
    vars: &[String],
    unit_of: &dyn Fn(&str) -> Option<String>,
) -> Result<(), String> {
    with_backend(
        path,
        (960, 540),
        |root| draw(root, title, r, vars, unit_of),
        |root| draw(root, title, r, vars, unit_of),
    )
}

/// A path's extension, lower case.
pub(crate) fn extension(p: &Path) -> Option<String> {
    p.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase())
}

/// A `--plot` argument that is not `.svg` or `.png` is a usage error;
/// checked before any work is done.
pub(crate) fn check_extension(plot: Option<&Path>) -> Result<(), crate::error::CliError> {
    match plot {
        Some(p) if !matches!(extension(p).as_deref(), Some("svg" | "png")) => {
            Err(crate::error::CliError::usage(format!("--plot `{}`: a plot is written as .svg or .png", p.display())))
        }
        _ => Ok(()),
    }
}

/// Runs the SVG or the PNG drawing by the extension of `path`, with the
/// embedded font registered.
pub(crate) fn with_backend(
    path: &Path,
    size: (u32, u32),
    svg: impl FnOnce(DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), String>,
    png: impl FnOnce(DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), String>,
) -> Result<(), String> {
    // Text layout needs font metrics for SVG too.
    register_font();
    match extension(path).as_deref() {
        Some("svg") => svg(SVGBackend::new(path, size).into_drawing_area()),
        Some("png") => png(BitMapBackend::new(path, size).into_drawing_area()),
        _ => Err("a plot is written as .svg or .png".to_string()),
    }
}

/// Makes the embedded font plotters' "sans-serif" (metrics for SVG,
/// glyphs for PNG).
fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // Only fails for bytes that are not a font; these are.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, ttf_noto_sans::REGULAR);
    });
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    r: &Results,
    vars: &[String],
    unit_of: &dyn Fn(&str) -> Option<String>,
) -> Result<(), String> {
    let chosen: Vec<String> =
        if vars.is_empty() { r.names.iter().take(DEFAULT_LINES).cloned().collect() } else { vars.to_vec() };
    let columns: Vec<(String, Vec<f64>)> = chosen
        .iter()
        .map(|n| r.column(n).map(|c| (n.clone(), c)).ok_or_else(|| format!("no variable `{n}` in the results")))
        .collect::<Result<_, _>>()?;
    let (t0, t1) = (r.times.first().copied().unwrap_or(0.0), r.times.last().copied().unwrap_or(1.0));
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for (_, c) in &columns {
        for v in c.iter().filter(|v| v.is_finite()) {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
    }
    if !lo.is_finite() {
        (lo, hi) = (-1.0, 1.0);
    }
    if hi - lo < 1e-12 {
        (lo, hi) = (lo - 1.0, hi + 1.0);
    }
    let pad = 0.05 * (hi - lo);
    let units: Vec<String> = columns.iter().filter_map(|(n, _)| unit_of(n)).collect();
    let y_label = match units.first() {
        Some(u) if units.iter().all(|x| x == u) => format!("value [{u}]"),
        _ => "value".to_string(),
    };
    let err = |e: &dyn std::fmt::Display| e.to_string();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(t0..t1.max(t0 + 1e-12), (lo - pad)..(hi + pad))
        .map_err(|e| err(&e))?;
    chart.configure_mesh().x_desc("time [s]").y_desc(y_label).draw().map_err(|e| err(&e))?;
    for (k, (name, c)) in columns.iter().enumerate() {
        let color = Palette99::pick(k).to_rgba();
        let label = match unit_of(name) {
            Some(u) => format!("{name} [{u}]"),
            None => name.clone(),
        };
        chart
            .draw_series(LineSeries::new(r.times.iter().copied().zip(c.iter().copied()), color.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
