//! The report figures: fit curves with error bars and a residual panel (mirror curves, s and
//! p), MCMC traces, the corner plot of a posterior, and measured spectra against model curves
//! (DHRF against PROSPECT-D). PNG and SVG, written atomically.

use super::{write_png_svg, PlotError, COLORS};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// One measured curve and its model, e.g. the s channel at 550 nm against θ.
#[derive(Clone, Debug)]
pub struct FitCurve {
    /// Legend label.
    pub label: String,
    /// Abscissa (e.g. θi, deg), ascending.
    pub x: Vec<f64>,
    /// Measured values.
    pub y: Vec<f64>,
    /// Their standard deviations.
    pub sigma: Vec<f64>,
    /// The model at the same abscissae.
    pub model: Vec<f64>,
}

fn finite_range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in v.filter(|x| x.is_finite()) {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.06).max(1e-12 * hi.abs().max(1.0));
    (lo - pad, hi + pad)
}

fn fit_panels<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    curves: &[FitCurve],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (top, bottom) = root.split_vertically((root.dim_in_pixel().1 as f64 * 0.7) as u32);
    let (x0, x1) = finite_range(curves.iter().flat_map(|c| c.x.iter().copied()));
    let (y0, y1) = finite_range(curves.iter().flat_map(|c| {
        c.y.iter()
            .zip(&c.sigma)
            .flat_map(|(y, s)| [y - s, y + s])
            .chain(c.model.iter().copied())
            .collect::<Vec<_>>()
    }));
    let mut ch = ChartBuilder::on(&top)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(10)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(e)?;
    ch.configure_mesh()
        .label_style(("sans-serif", 13))
        .y_desc(y_label)
        .x_labels(8)
        .draw()
        .map_err(e)?;
    for (i, c) in curves.iter().enumerate() {
        let col = COLORS[i % COLORS.len()];
        let mut pts: Vec<(f64, f64)> = c.x.iter().copied().zip(c.model.iter().copied()).collect();
        pts.retain(|p| p.0.is_finite() && p.1.is_finite());
        ch.draw_series(LineSeries::new(pts, col.stroke_width(2)))
            .map_err(e)?
            .label(c.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2)));
        ch.draw_series(
            c.x.iter()
                .zip(c.y.iter().zip(&c.sigma))
                .filter(|&(&x, (&y, &s))| x.is_finite() && y.is_finite() && s.is_finite())
                .map(|(&x, (&y, &s))| ErrorBar::new_vertical(x, y - s, y, y + s, col.filled(), 5)),
        )
        .map_err(e)?;
        ch.draw_series(
            c.x.iter()
                .zip(&c.y)
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .map(|(&x, &y)| Circle::new((x, y), 3, col.filled())),
        )
        .map_err(e)?;
    }
    ch.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(e)?;
    // Residuals in units of σ.
    let res: Vec<Vec<(f64, f64)>> = curves
        .iter()
        .map(|c| {
            c.x.iter()
                .zip(c.y.iter().zip(c.sigma.iter().zip(&c.model)))
                .map(|(&x, (&y, (&s, &m)))| (x, (y - m) / s))
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .collect()
        })
        .collect();
    let rmax = res
        .iter()
        .flatten()
        .map(|p| p.1.abs())
        .fold(3.0f64, f64::max)
        * 1.1;
    let mut rc = ChartBuilder::on(&bottom)
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, -rmax..rmax)
        .map_err(e)?;
    rc.configure_mesh()
        .label_style(("sans-serif", 13))
        .x_desc(x_label)
        .y_desc("(data − model)/σ")
        .x_labels(8)
        .y_labels(5)
        .draw()
        .map_err(e)?;
    rc.draw_series(LineSeries::new(
        vec![(x0, 0.0), (x1, 0.0)],
        BLACK.stroke_width(1),
    ))
    .map_err(e)?;
    for (i, r) in res.iter().enumerate() {
        let col = COLORS[i % COLORS.len()];
        rc.draw_series(r.iter().map(|&p| Circle::new(p, 3, col.filled())))
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Fit curves (data ± σ, model) over a residual panel, to `stem.png` and `stem.svg`.
///
/// # Errors
/// Drawing or I/O failures; no partial file is left behind.
pub fn fit_chart(
    stem: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    curves: &[FitCurve],
) -> Result<[PathBuf; 2], PlotError> {
    let size = (900, 720);
    write_png_svg(stem, |png, tmp| {
        if png {
            fit_panels(
                BitMapBackend::new(tmp, size).into_drawing_area(),
                title,
                x_label,
                y_label,
                curves,
            )
        } else {
            fit_panels(
                SVGBackend::new(tmp, size).into_drawing_area(),
                title,
                x_label,
                y_label,
                curves,
            )
        }
    })
}

fn trace_panels<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    names: &[String],
    traces: &[Vec<Vec<f64>>],
    burn: usize,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let panels = root.split_evenly((names.len().max(1), 1));
    for (k, (area, name)) in panels.iter().zip(names).enumerate() {
        let walkers = &traces[k];
        let n = walkers.iter().map(Vec::len).max().unwrap_or(0);
        let (y0, y1) = finite_range(walkers.iter().flatten().copied());
        let mut ch = ChartBuilder::on(area)
            .margin(6)
            .x_label_area_size(if k + 1 == names.len() { 30 } else { 5 })
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..n.max(1) as f64, y0..y1)
            .map_err(e)?;
        ch.configure_mesh()
            .label_style(("sans-serif", 11))
            .y_desc(name.as_str())
            .y_labels(4)
            .x_labels(6)
            .draw()
            .map_err(e)?;
        // At most 16 walkers drawn, translucent.
        let stride = walkers.len().div_ceil(16).max(1);
        for (w, t) in walkers.iter().enumerate().step_by(stride) {
            let col = COLORS[w % COLORS.len()].mix(0.5);
            ch.draw_series(LineSeries::new(
                t.iter().enumerate().map(|(i, &v)| (i as f64, v)),
                col.stroke_width(1),
            ))
            .map_err(e)?;
        }
        if burn > 0 {
            ch.draw_series(LineSeries::new(
                vec![(burn as f64, y0), (burn as f64, y1)],
                RED.stroke_width(1),
            ))
            .map_err(e)?;
        }
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Traces of every parameter (`traces[param][walker][step]`), one panel each, the burn-in
/// marked by a red line; to `stem.png` and `stem.svg`.
///
/// # Errors
/// Drawing or I/O failures.
pub fn trace_chart(
    stem: &Path,
    names: &[String],
    traces: &[Vec<Vec<f64>>],
    burn: usize,
) -> Result<[PathBuf; 2], PlotError> {
    let size = (900, (160 * names.len().max(1) as u32 + 40).min(4000));
    write_png_svg(stem, |png, tmp| {
        if png {
            trace_panels(
                BitMapBackend::new(tmp, size).into_drawing_area(),
                names,
                traces,
                burn,
            )
        } else {
            trace_panels(
                SVGBackend::new(tmp, size).into_drawing_area(),
                names,
                traces,
                burn,
            )
        }
    })
}

/// Counts of `v` in `bins` equal bins over `[lo, hi]`.
fn histogram(v: &[f64], lo: f64, hi: f64, bins: usize) -> Vec<f64> {
    let mut h = vec![0.0; bins];
    let w = (hi - lo) / bins as f64;
    for &x in v {
        if x.is_finite() && w > 0.0 {
            let i = (((x - lo) / w) as usize).min(bins - 1);
            h[i] += 1.0;
        }
    }
    h
}

fn corner_panels<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    names: &[String],
    samples: &[Vec<f64>],
    truth: Option<&[f64]>,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let d = names.len().max(1);
    let cells = root.split_evenly((d, d));
    let ranges: Vec<(f64, f64)> = samples
        .iter()
        .map(|s| {
            let mut v: Vec<f64> = s.iter().copied().filter(|x| x.is_finite()).collect();
            v.sort_by(f64::total_cmp);
            if v.is_empty() {
                return (0.0, 1.0);
            }
            let q = |p: f64| v[((v.len() - 1) as f64 * p) as usize];
            let (a, b) = (q(0.002), q(0.998));
            let pad = ((b - a) * 0.05).max(1e-12 * b.abs().max(1.0));
            (a - pad, b + pad)
        })
        .collect();
    const BINS: usize = 30;
    for i in 0..d {
        for j in 0..d {
            let area = &cells[i * d + j];
            if j > i {
                continue;
            }
            let bottom = i + 1 == d;
            let left = j == 0;
            let (xr, yr) = (ranges[j], ranges[i]);
            if i == j {
                let h = histogram(&samples[i], xr.0, xr.1, BINS);
                let hmax = h.iter().copied().fold(1.0, f64::max) * 1.05;
                let mut ch = ChartBuilder::on(area)
                    .margin(4)
                    .x_label_area_size(if bottom { 32 } else { 4 })
                    .y_label_area_size(if left { 50 } else { 4 })
                    .build_cartesian_2d(xr.0..xr.1, 0.0..hmax)
                    .map_err(e)?;
                let mut mesh = ch.configure_mesh();
                mesh.label_style(("sans-serif", 10))
                    .x_labels(if bottom { 3 } else { 0 })
                    .y_labels(0);
                if bottom {
                    mesh.x_desc(names[j].as_str());
                }
                mesh.draw().map_err(e)?;
                let w = (xr.1 - xr.0) / BINS as f64;
                ch.draw_series(h.iter().enumerate().map(|(b, &c)| {
                    let x = xr.0 + b as f64 * w;
                    Rectangle::new([(x, 0.0), (x + w, c)], COLORS[0].mix(0.6).filled())
                }))
                .map_err(e)?;
                if let Some(t) = truth {
                    ch.draw_series(LineSeries::new(
                        vec![(t[i], 0.0), (t[i], hmax)],
                        RED.stroke_width(2),
                    ))
                    .map_err(e)?;
                }
            } else {
                // 2-D histogram as shaded cells.
                let mut grid = vec![0.0; BINS * BINS];
                let (wx, wy) = ((xr.1 - xr.0) / BINS as f64, (yr.1 - yr.0) / BINS as f64);
                for (&x, &y) in samples[j].iter().zip(&samples[i]) {
                    if x >= xr.0 && x < xr.1 && y >= yr.0 && y < yr.1 {
                        let (a, b) = (((x - xr.0) / wx) as usize, ((y - yr.0) / wy) as usize);
                        grid[b.min(BINS - 1) * BINS + a.min(BINS - 1)] += 1.0;
                    }
                }
                let gmax = grid.iter().copied().fold(1.0, f64::max);
                let mut ch = ChartBuilder::on(area)
                    .margin(4)
                    .x_label_area_size(if bottom { 32 } else { 4 })
                    .y_label_area_size(if left { 50 } else { 4 })
                    .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
                    .map_err(e)?;
                let mut mesh = ch.configure_mesh();
                mesh.label_style(("sans-serif", 10))
                    .x_labels(if bottom { 3 } else { 0 })
                    .y_labels(if left { 3 } else { 0 });
                if bottom {
                    mesh.x_desc(names[j].as_str());
                }
                if left {
                    mesh.y_desc(names[i].as_str());
                }
                mesh.draw().map_err(e)?;
                ch.draw_series(
                    grid.iter()
                        .enumerate()
                        .filter(|(_, &c)| c > 0.0)
                        .map(|(k, &c)| {
                            let (a, b) = ((k % BINS) as f64, (k / BINS) as f64);
                            let x = xr.0 + a * wx;
                            let y = yr.0 + b * wy;
                            let shade = 1.0 - 0.85 * (c / gmax).sqrt();
                            let v = (255.0 * shade) as u8;
                            Rectangle::new([(x, y), (x + wx, y + wy)], RGBColor(v, v, 255).filled())
                        }),
                )
                .map_err(e)?;
                if let Some(t) = truth {
                    ch.draw_series([Circle::new((t[j], t[i]), 4, RED.filled())])
                        .map_err(e)?;
                }
            }
        }
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Corner plot of posterior samples (`samples[param][draw]`): 1-D histograms on the diagonal,
/// 2-D below; the truth (if given) in red. To `stem.png` and `stem.svg`.
///
/// # Errors
/// Drawing or I/O failures; a `truth` of the wrong length is a drawing error.
pub fn corner_chart(
    stem: &Path,
    names: &[String],
    samples: &[Vec<f64>],
    truth: Option<&[f64]>,
) -> Result<[PathBuf; 2], PlotError> {
    if truth.is_some_and(|t| t.len() != names.len()) || samples.len() != names.len() {
        return Err(PlotError {
            path: stem.display().to_string(),
            message: format!(
                "corner plot: {} names, {} sample columns, {} truth values",
                names.len(),
                samples.len(),
                truth.map_or(0, <[f64]>::len)
            ),
        });
    }
    let side = (220 * names.len().max(1) as u32 + 60).min(2400);
    let size = (side, side);
    write_png_svg(stem, |png, tmp| {
        if png {
            corner_panels(
                BitMapBackend::new(tmp, size).into_drawing_area(),
                names,
                samples,
                truth,
            )
        } else {
            corner_panels(
                SVGBackend::new(tmp, size).into_drawing_area(),
                names,
                samples,
                truth,
            )
        }
    })
}

/// Measured points with error bars, e.g. a DHRF spectrum.
#[derive(Clone, Debug)]
pub struct ErrorSeries {
    /// Legend label.
    pub label: String,
    /// Abscissa (e.g. λ, nm).
    pub x: Vec<f64>,
    /// Values.
    pub y: Vec<f64>,
    /// Their standard deviations.
    pub sigma: Vec<f64>,
}

fn spectrum_panel<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    measured: &[ErrorSeries],
    curves: &[super::Series],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (x0, x1) = finite_range(
        measured
            .iter()
            .flat_map(|m| m.x.iter().copied())
            .chain(curves.iter().flat_map(|c| c.points.iter().map(|p| p.0))),
    );
    let (y0, y1) = finite_range(
        measured
            .iter()
            .flat_map(|m| {
                m.y.iter()
                    .zip(&m.sigma)
                    .flat_map(|(y, s)| [y - s, y + s])
                    .collect::<Vec<_>>()
            })
            .chain(curves.iter().flat_map(|c| c.points.iter().map(|p| p.1)))
            .chain([0.0]),
    );
    // Head room above the data for the legend (upper left), so it hides no point.
    let y1 = y1 + 0.3 * (y1 - y0.max(0.0));
    let mut ch = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0.max(0.0)..y1)
        .map_err(e)?;
    ch.configure_mesh()
        .label_style(("sans-serif", 13))
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()
        .map_err(e)?;
    for (i, c) in curves.iter().enumerate() {
        let col = COLORS[(i + measured.len()) % COLORS.len()];
        let pts: Vec<(f64, f64)> = c
            .points
            .iter()
            .copied()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        ch.draw_series(LineSeries::new(pts, col.stroke_width(2)))
            .map_err(e)?
            .label(c.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2)));
    }
    for (i, m) in measured.iter().enumerate() {
        let col = COLORS[i % COLORS.len()];
        let ok = |x: f64, y: f64, s: f64| x.is_finite() && y.is_finite() && s.is_finite();
        ch.draw_series(
            m.x.iter()
                .zip(m.y.iter().zip(&m.sigma))
                .filter(|&(&x, (&y, &s))| ok(x, y, s))
                .map(|(&x, (&y, &s))| ErrorBar::new_vertical(x, y - s, y, y + s, col.filled(), 6)),
        )
        .map_err(e)?;
        ch.draw_series(
            m.x.iter()
                .zip(&m.y)
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .map(|(&x, &y)| Circle::new((x, y), 4, col.filled())),
        )
        .map_err(e)?
        .label(m.label.as_str())
        .legend(move |(x, y)| Circle::new((x + 9, y), 4, col.filled()));
    }
    ch.configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

/// Measured spectra (points ± σ) against model curves (lines), to `stem.png` and `stem.svg`;
/// the y axis starts at 0.
///
/// # Errors
/// Nothing to draw, drawing or I/O failures; no partial file is left behind.
pub fn spectrum_chart(
    stem: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    measured: &[ErrorSeries],
    curves: &[super::Series],
) -> Result<[PathBuf; 2], PlotError> {
    if measured.iter().all(|m| m.x.is_empty()) && curves.iter().all(|c| c.points.is_empty()) {
        return Err(PlotError {
            path: stem.display().to_string(),
            message: "spectrum chart: no point to draw".into(),
        });
    }
    let size = (900, 600);
    write_png_svg(stem, |png, tmp| {
        if png {
            spectrum_panel(
                BitMapBackend::new(tmp, size).into_drawing_area(),
                title,
                x_label,
                y_label,
                measured,
                curves,
            )
        } else {
            spectrum_panel(
                SVGBackend::new(tmp, size).into_drawing_area(),
                title,
                x_label,
                y_label,
                measured,
                curves,
            )
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("cuticle-fig-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn figures_fit_trace_and_corner_write_png_and_svg() {
        let d = dir("all");
        let x: Vec<f64> = (0..10).map(|i| 5.0 * i as f64).collect();
        let model: Vec<f64> = x.iter().map(|t| 0.05 + 0.001 * t).collect();
        let curves = vec![FitCurve {
            label: "s 550 nm".into(),
            y: model.iter().map(|m| m * 1.01).collect(),
            sigma: model.iter().map(|m| m * 0.02).collect(),
            model,
            x,
        }];
        let [png, svg] = fit_chart(&d.join("fit"), "t", "θi (deg)", "BRF", &curves).unwrap();
        assert_eq!(&std::fs::read(png).unwrap()[1..4], b"PNG");
        let s = std::fs::read_to_string(svg).unwrap();
        assert!(s.contains("s 550 nm") && s.contains("(data − model)/σ"));
        let names = vec!["a".to_string(), "b".to_string()];
        let traces = vec![
            vec![(0..50).map(|i| (i as f64).sin()).collect::<Vec<_>>(); 4],
            vec![(0..50).map(|i| (i as f64).cos()).collect::<Vec<_>>(); 4],
        ];
        let [p2, _] = trace_chart(&d.join("trace"), &names, &traces, 10).unwrap();
        assert!(p2.exists());
        let samples: Vec<Vec<f64>> = vec![
            (0..500).map(|i| ((i * 37) % 101) as f64).collect(),
            (0..500).map(|i| ((i * 53) % 97) as f64).collect(),
        ];
        let [p3, s3] =
            corner_chart(&d.join("corner"), &names, &samples, Some(&[50.0, 40.0])).unwrap();
        assert!(p3.exists() && std::fs::read_to_string(s3).unwrap().contains("<svg"));
        assert!(corner_chart(&d.join("bad"), &names, &samples, Some(&[1.0])).is_err());
        assert!(!d.join("bad.png").exists());
        std::fs::remove_dir_all(&d).ok();
    }
}
