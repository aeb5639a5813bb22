//! Figures with plotters, as SVG and PNG: stacked panels of lines over a
//! shared x axis, like the paper's Figures 8 to 11.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::FontStyle;

/// A line of a panel.
#[derive(Debug, Clone)]
pub struct Line {
    /// Legend label.
    pub label: String,
    /// Points (x, y); NaN y values break the line.
    pub points: Vec<(f64, f64)>,
    /// Index into the palette.
    pub color: usize,
    /// Dashed (drawn as points) rather than solid.
    pub dashed: bool,
}

/// One panel of a figure.
#[derive(Debug, Clone)]
pub struct Panel {
    /// The y axis label.
    pub y_label: String,
    /// The lines.
    pub lines: Vec<Line>,
}

/// Why a figure could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// No font for the labels.
    #[error(
        "figures need a TrueType font for their labels: install fonts-dejavu-core ({0} not found) or set FELBRAKE_FONT to a .ttf file"
    )]
    NoFont(String),
    /// Drawing.
    #[error("drawing {path}: {message}")]
    Draw {
        /// The file.
        path: String,
        /// What plotters said.
        message: String,
    },
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(90, 90, 90),
];

/// Registers the font plotters draws labels with (once per process).
pub fn init_font() -> Result<(), PlotError> {
    static DONE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        let path = std::env::var("FELBRAKE_FONT")
            .unwrap_or_else(|_| "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf".into());
        let bytes = std::fs::read(&path).map_err(|_| path.clone())?;
        // plotters keeps the font for the life of the process.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).map_err(|_| path)
    })
    .clone()
    .map_err(PlotError::NoFont)
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    x_label: &str,
    panels: &[Panel],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| e.to_string())?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    let all_x: Vec<f64> = panels
        .iter()
        .flat_map(|p| p.lines.iter().flat_map(|l| l.points.iter().map(|q| q.0)))
        .collect();
    let (x0, x1) = bounds(&all_x);
    for (k, (panel, area)) in panels.iter().zip(&areas).enumerate() {
        let ys: Vec<f64> = panel
            .lines
            .iter()
            .flat_map(|l| l.points.iter().map(|q| q.1))
            .collect();
        let (y0, y1) = bounds(&ys);
        let pad = ((y1 - y0) * 0.08).max(1e-6);
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(if k + 1 == panels.len() { 36 } else { 18 })
            .y_label_area_size(64)
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
            .map_err(|e| e.to_string())?;
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(panel.y_label.as_str())
            .light_line_style(RGBColor(235, 235, 235));
        if k + 1 == panels.len() {
            mesh.x_desc(x_label);
        }
        mesh.draw().map_err(|e| e.to_string())?;
        for line in &panel.lines {
            let color = PALETTE[line.color % PALETTE.len()];
            // Split at NaN, so that "no value" is a gap, not a jump to 0.
            let mut segments: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
            for &(x, y) in &line.points {
                if y.is_finite() {
                    if let Some(seg) = segments.last_mut() {
                        seg.push((x, y));
                    }
                } else if segments.last().is_some_and(|s| !s.is_empty()) {
                    segments.push(Vec::new());
                }
            }
            let mut first = true;
            for seg in segments.into_iter().filter(|s| !s.is_empty()) {
                let style = if line.dashed {
                    color.stroke_width(1)
                } else {
                    color.stroke_width(2)
                };
                let series = if line.dashed {
                    chart.draw_series(DashedLineSeries::new(seg, 6, 4, style))
                } else {
                    chart.draw_series(LineSeries::new(seg, style))
                }
                .map_err(|e| e.to_string())?;
                if first {
                    series.label(line.label.as_str()).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                    });
                    first = false;
                }
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(200, 200, 200))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

fn bounds(xs: &[f64]) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &x in xs.iter().filter(|x| x.is_finite()) {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 0.5, hi + 0.5);
    }
    (lo, hi)
}

/// Draws the panels into `BASE.svg` and `BASE.png`.
pub fn figure(base: &Path, title: &str, x_label: &str, panels: &[Panel]) -> Result<(), PlotError> {
    init_font()?;
    let h = 120 + 230 * panels.len() as u32;
    let svg = base.with_extension("svg");
    let png = base.with_extension("png");
    let err = |p: &Path, message: String| PlotError::Draw {
        path: p.display().to_string(),
        message,
    };
    draw(
        SVGBackend::new(&svg, (900, h)).into_drawing_area(),
        title,
        x_label,
        panels,
    )
    .map_err(|m| err(&svg, m))?;
    draw(
        BitMapBackend::new(&png, (900, h)).into_drawing_area(),
        title,
        x_label,
        panels,
    )
    .map_err(|m| err(&png, m))?;
    Ok(())
}
