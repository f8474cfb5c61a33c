//! Charts (feature `plot`): PNG and SVG via plotters, pure Rust with an embedded font
//! (DejaVu Sans, `fonts/`), no fontconfig. Every chart is written atomically (temp + rename).
//!
//! [`line_chart`] draws named series of (x, y) points with optional log axes — the shape of the
//! speed-versus-accuracy and fit charts; richer plots build on the same backend set-up:
//! [`figures`] (fit curves, chains, spectra), [`polar`] (hemisphere maps) and [`brf`] (the
//! `cuticle plot brf|dhrf` figures of datasets and models).

pub mod brf;
pub mod figures;
pub mod heatmap;
pub mod polar;

use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Once;

static FONT: &[u8] = include_bytes!("fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Chart failures (I/O or drawing), with the file.
#[derive(Debug, thiserror::Error)]
#[error("chart `{path}`: {message}")]
pub struct PlotError {
    /// Output file.
    pub path: String,
    /// What failed.
    pub message: String,
}

pub(crate) fn register_font() {
    REGISTER.call_once(|| {
        // The bytes are a fixed, valid TTF (tested); registration can only fail on bad bytes.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One named series.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points (x, y).
    pub points: Vec<(f64, f64)>,
}

/// Axis and title settings of [`line_chart`].
#[derive(Clone, Debug)]
pub struct ChartSpec {
    /// Title.
    pub title: String,
    /// x-axis label (with unit).
    pub x_label: String,
    /// y-axis label (with unit).
    pub y_label: String,
    /// Log-scaled x axis.
    pub log_x: bool,
    /// Log-scaled y axis.
    pub log_y: bool,
}

fn range(vals: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite() && (!log || *v > 0.0)) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return if log { (1e-3, 1.0) } else { (0.0, 1.0) };
    }
    if log {
        (lo / 1.5, hi * 1.5)
    } else {
        let pad = ((hi - lo) * 0.05).max(1e-12);
        (lo - pad, hi + pad)
    }
}

pub(crate) const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    spec: &ChartSpec,
    series: &[Series],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let (x0, x1) = range(
        series.iter().flat_map(|s| s.points.iter().map(|p| p.0)),
        spec.log_x,
    );
    let (y0, y1) = range(
        series.iter().flat_map(|s| s.points.iter().map(|p| p.1)),
        spec.log_y,
    );
    macro_rules! body {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .label_style(("sans-serif", 14))
                .x_desc(spec.x_label.as_str())
                .y_desc(spec.y_label.as_str())
                .draw()
                .map_err(|e| e.to_string())?;
            for (i, s) in series.iter().enumerate() {
                let c = COLORS[i % COLORS.len()];
                let pts: Vec<(f64, f64)> = s
                    .points
                    .iter()
                    .copied()
                    .filter(|p| {
                        p.0.is_finite()
                            && p.1.is_finite()
                            && (!spec.log_x || p.0 > 0.0)
                            && (!spec.log_y || p.1 > 0.0)
                    })
                    .collect();
                chart
                    .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
                    .map_err(|e| e.to_string())?
                    .label(s.label.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                    });
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
                    .map_err(|e| e.to_string())?;
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| e.to_string())?;
        }};
    }
    let mut b = ChartBuilder::on(&root);
    b.caption(spec.title.as_str(), ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70);
    match (spec.log_x, spec.log_y) {
        (false, false) => body!(b
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| e.to_string())?),
        (true, false) => body!(b
            .build_cartesian_2d((x0..x1).log_scale(), y0..y1)
            .map_err(|e| e.to_string())?),
        (false, true) => body!(b
            .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
            .map_err(|e| e.to_string())?),
        (true, true) => body!(b
            .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
            .map_err(|e| e.to_string())?),
    }
    root.present().map_err(|e| e.to_string())?;
    Ok(())
}

pub(crate) fn tmp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_string())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}.{ext}", std::process::id()))
}

/// Write `stem.png` and `stem.svg` with `draw(is_png, temp_path)` for each; each file goes to
/// a temp name first and is renamed into place, so no partial file is left on failure.
pub(crate) fn write_png_svg<F>(stem: &Path, draw: F) -> Result<[PathBuf; 2], PlotError>
where
    F: Fn(bool, &Path) -> Result<(), String>,
{
    register_font();
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    for (path, is_png) in [(&png, true), (&svg, false)] {
        let tmp = tmp_path(path);
        let res = draw(is_png, &tmp)
            .and_then(|()| std::fs::rename(&tmp, path).map_err(|e| e.to_string()));
        if let Err(message) = res {
            let _ = std::fs::remove_file(&tmp);
            return Err(PlotError {
                path: path.display().to_string(),
                message,
            });
        }
    }
    Ok([png, svg])
}

/// Draw `series` to `stem.png` and `stem.svg` (800 × 560 px). Returns the two paths.
///
/// # Errors
/// Drawing or I/O failures; no partial file is left behind.
pub fn line_chart(
    stem: &Path,
    spec: &ChartSpec,
    series: &[Series],
) -> Result<[PathBuf; 2], PlotError> {
    write_png_svg(stem, |png, tmp| {
        if png {
            draw(
                BitMapBackend::new(tmp, (800, 560)).into_drawing_area(),
                spec,
                series,
            )
        } else {
            draw(
                SVGBackend::new(tmp, (800, 560)).into_drawing_area(),
                spec,
                series,
            )
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plot_line_chart_writes_png_and_svg() {
        let dir = std::env::temp_dir().join(format!("cuticle-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let s = vec![
            Series {
                label: "series-alpha".into(),
                points: (1..10).map(|i| (i as f64, 1.0 / i as f64)).collect(),
            },
            Series {
                label: "b".into(),
                points: vec![(2.0, 0.5), (5.0, 1e-3)],
            },
        ];
        let spec = ChartSpec {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            log_x: true,
            log_y: true,
        };
        let [png, svg] = line_chart(&dir.join("chart"), &spec, &s).unwrap();
        let png_bytes = std::fs::read(&png).unwrap();
        assert_eq!(&png_bytes[1..4], b"PNG");
        let svg_text = std::fs::read_to_string(&svg).unwrap();
        assert!(svg_text.contains("<svg"), "svg");
        assert!(svg_text.contains("series-alpha"), "legend text rendered");
        std::fs::remove_dir_all(&dir).ok();
    }
}
