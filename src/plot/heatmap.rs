//! Heat maps: a grid of labelled cells coloured by value, each cell printed with its value (the
//! stability maps of `cuticle study stability`).

use super::{write_png_svg, PlotError};
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// What a [`heatmap`] shows.
#[derive(Clone, Debug)]
pub struct HeatMap {
    /// Title.
    pub title: String,
    /// x-axis label (with unit).
    pub x_label: String,
    /// y-axis label (with unit).
    pub y_label: String,
    /// Column labels (left to right).
    pub x_ticks: Vec<String>,
    /// Row labels (bottom to top).
    pub y_ticks: Vec<String>,
    /// `values[row][col]`; NaN cells are grey.
    pub values: Vec<Vec<f64>>,
    /// Colour range (lo, hi); values are clamped into it.
    pub range: (f64, f64),
    /// Diverging (blue–white–red, white at the middle of the range) instead of red–yellow–green.
    pub diverging: bool,
    /// Digits printed in the cells.
    pub decimals: usize,
}

fn colour(h: &HeatMap, v: f64) -> RGBColor {
    if !v.is_finite() {
        return RGBColor(200, 200, 200);
    }
    let (lo, hi) = h.range;
    let t = if hi > lo {
        ((v - lo) / (hi - lo)).clamp(0.0, 1.0)
    } else {
        0.5
    };
    let mix = |a: (f64, f64, f64), b: (f64, f64, f64), s: f64| {
        RGBColor(
            (a.0 + (b.0 - a.0) * s) as u8,
            (a.1 + (b.1 - a.1) * s) as u8,
            (a.2 + (b.2 - a.2) * s) as u8,
        )
    };
    if h.diverging {
        let (blue, white, red) = ((59., 76., 192.), (245., 245., 245.), (180., 4., 38.));
        if t < 0.5 {
            mix(blue, white, t * 2.0)
        } else {
            mix(white, red, (t - 0.5) * 2.0)
        }
    } else {
        let (red, yellow, green) = ((215., 48., 39.), (254., 224., 139.), (26., 152., 80.));
        if t < 0.5 {
            mix(red, yellow, t * 2.0)
        } else {
            mix(yellow, green, (t - 0.5) * 2.0)
        }
    }
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    h: &HeatMap,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (nx, ny) = (h.x_ticks.len(), h.y_ticks.len());
    let mut chart = ChartBuilder::on(&root)
        .caption(h.title.as_str(), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(-0.5f64..nx as f64 - 0.5, -0.5f64..ny as f64 - 0.5)
        .map_err(e)?;
    let xt = h.x_ticks.clone();
    let yt = h.y_ticks.clone();
    let pick = |v: &f64, t: &[String]| -> String {
        let r = v.round();
        if (v - r).abs() < 1e-6 && r >= 0.0 && (r as usize) < t.len() {
            t[r as usize].clone()
        } else {
            String::new()
        }
    };
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(nx + 1)
        .y_labels(ny + 1)
        .x_label_formatter(&|v| pick(v, &xt))
        .y_label_formatter(&|v| pick(v, &yt))
        .label_style(("sans-serif", 14))
        .x_desc(h.x_label.as_str())
        .y_desc(h.y_label.as_str())
        .draw()
        .map_err(e)?;
    for (r, row) in h.values.iter().enumerate().take(ny) {
        for (c, &v) in row.iter().enumerate().take(nx) {
            let (x, y) = (c as f64, r as f64);
            chart
                .draw_series([Rectangle::new(
                    [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)],
                    colour(h, v).filled(),
                )])
                .map_err(e)?;
            let text = if v.is_finite() {
                format!("{v:.*}", h.decimals)
            } else {
                "n/a".into()
            };
            chart
                .draw_series([Text::new(
                    text,
                    (x - 0.2, y + 0.1),
                    ("sans-serif", 13).into_font().color(&BLACK),
                )])
                .map_err(e)?;
        }
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Draw `h` to `stem.png` and `stem.svg`.
///
/// # Errors
/// Drawing or I/O failures, or `values` not `y_ticks.len()` rows of `x_ticks.len()`; no partial
/// file is left behind.
pub fn heatmap(stem: &Path, h: &HeatMap) -> Result<[PathBuf; 2], PlotError> {
    if h.values.len() != h.y_ticks.len() || h.values.iter().any(|r| r.len() != h.x_ticks.len()) {
        return Err(PlotError {
            path: stem.display().to_string(),
            message: format!(
                "heat map: {} rows for {} y ticks, or a row not of {} values",
                h.values.len(),
                h.y_ticks.len(),
                h.x_ticks.len()
            ),
        });
    }
    let size = (
        (110 * h.x_ticks.len() as u32 + 160).max(500),
        (60 * h.y_ticks.len() as u32 + 150).max(360),
    );
    write_png_svg(stem, |png, tmp| {
        if png {
            draw(BitMapBackend::new(tmp, size).into_drawing_area(), h)
        } else {
            draw(SVGBackend::new(tmp, size).into_drawing_area(), h)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heatmap_writes_png_and_svg_and_refuses_a_ragged_grid() {
        let d = std::env::temp_dir().join(format!("cuticle-heat-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let mut h = HeatMap {
            title: "t".into(),
            x_label: "σs (nm)".into(),
            y_label: "d (nm)".into(),
            x_ticks: vec!["5".into(), "50".into(), "250".into()],
            y_ticks: vec!["0".into(), "400".into()],
            values: vec![vec![0.0, 0.5, 1.0], vec![f64::NAN, 0.25, 0.75]],
            range: (0.0, 1.0),
            diverging: false,
            decimals: 2,
        };
        let [png, svg] = heatmap(&d.join("h"), &h).unwrap();
        assert_eq!(&std::fs::read(png).unwrap()[1..4], b"PNG");
        let s = std::fs::read_to_string(svg).unwrap();
        assert!(s.contains("0.75") && s.contains("250") && s.contains("n/a"));
        h.values[1].pop();
        assert!(heatmap(&d.join("bad"), &h).is_err());
        assert!(!d.join("bad.png").exists());
        std::fs::remove_dir_all(&d).ok();
    }
}
