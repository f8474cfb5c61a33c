//! Polar maps of a reflectance factor over the viewing hemisphere (thesis Fig. 32–33, 48–49,
//! drawn flat): radius = view zenith θr (deg, linear), angle = relative azimuth φ, colour = the
//! value on a viridis scale with a colour bar per panel. φ = 0° (backscatter, the lamp's side)
//! points left, φ = 180° (forward, where the specular lobe lies) right, φ = 90° up.
//!
//! A panel is a set of annular cells ([`PolarCell`]); [`cells_from_nodes`] tessellates
//! scattered (θr, φ, value) nodes — a measured scan or a model grid — into cells whose edges
//! lie half-way between neighbouring nodes, so every node is drawn at its own place and no
//! value is interpolated.

use super::{write_png_svg, PlotError};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// One annular cell: θr from `theta_r_deg.0` to `.1`, φ from `phi_deg.0` to `.1`
/// (counter-clockwise, may pass 360°), all in degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolarCell {
    /// Inner and outer view zenith (deg).
    pub theta_r_deg: (f64, f64),
    /// Start and end azimuth (deg), `end > start`.
    pub phi_deg: (f64, f64),
    /// The value drawn (NaN: grey).
    pub value: f64,
}

/// One polar map.
#[derive(Clone, Debug)]
pub struct PolarPanel {
    /// Caption above the map.
    pub title: String,
    /// The cells.
    pub cells: Vec<PolarCell>,
    /// Colour scale (lo, hi); values outside are clamped.
    pub range: (f64, f64),
    /// Logarithmic colour scale (lo raised to at least hi/1000), for a narrow specular lobe
    /// over a dim diffuse field.
    pub log: bool,
    /// A direction to mark with a thin red ring, (θr, φ) in degrees (e.g. the specular one).
    pub marker: Option<(f64, f64)>,
}

/// Key of a nominal angle, to 1e-6 deg.
fn key(x: f64) -> i64 {
    (x * 1e6).round() as i64
}

/// Cells around scattered nodes `(θr, φ, value)` (deg). Rings are the distinct θr; a ring's
/// radial edges lie half-way to its neighbours (a ring at θr = 0 is a disc; the outermost
/// ring reaches as far beyond its node as half the gap to the one inside, at most 90°). Within
/// a ring the azimuthal edges lie half-way between neighbouring φ, around the full circle;
/// a ring with one φ is a full annulus. Non-finite nodes are dropped.
pub fn cells_from_nodes(nodes: &[(f64, f64, f64)]) -> Vec<PolarCell> {
    let mut pts: Vec<(f64, f64, f64)> = nodes
        .iter()
        .copied()
        .filter(|n| n.0.is_finite() && n.1.is_finite() && n.0 >= 0.0)
        .map(|(t, p, v)| (t, p.rem_euclid(360.0), v))
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut rings: Vec<(f64, Vec<(f64, f64)>)> = Vec::new();
    for (t, p, v) in pts {
        match rings.last_mut() {
            Some((rt, list)) if key(*rt) == key(t) => {
                if list.last().is_none_or(|l| key(l.0) != key(p)) {
                    list.push((p, v));
                }
            }
            _ => rings.push((t, vec![(p, v)])),
        }
    }
    let n = rings.len();
    let mut cells = Vec::new();
    for (i, (t, list)) in rings.iter().enumerate() {
        let gap_in = if i > 0 { t - rings[i - 1].0 } else { f64::NAN };
        let gap_out = if i + 1 < n {
            rings[i + 1].0 - t
        } else {
            f64::NAN
        };
        let half = |g: f64, other: f64| {
            if g.is_finite() {
                g / 2.0
            } else if other.is_finite() {
                other / 2.0
            } else {
                5.0
            }
        };
        let r0 = if *t <= 1e-9 {
            0.0
        } else {
            (t - half(gap_in, gap_out)).max(0.0)
        };
        let r1 = (t + half(gap_out, gap_in)).min(90.0);
        let m = list.len();
        for j in 0..m {
            let (p, v) = list[j];
            let (lo, hi) = if m == 1 {
                (0.0, 360.0)
            } else {
                let prev = if j == 0 {
                    list[m - 1].0 - 360.0
                } else {
                    list[j - 1].0
                };
                let next = if j + 1 == m {
                    list[0].0 + 360.0
                } else {
                    list[j + 1].0
                };
                ((prev + p) / 2.0, (p + next) / 2.0)
            };
            cells.push(PolarCell {
                theta_r_deg: (r0, r1),
                phi_deg: (lo, hi),
                value: v,
            });
        }
    }
    cells
}

/// Viridis (matplotlib), nine anchors, linear between them; `t` in [0, 1].
pub(crate) fn viridis(t: f64) -> RGBColor {
    const A: [(u8, u8, u8); 9] = [
        (68, 1, 84),
        (71, 44, 122),
        (59, 81, 139),
        (44, 113, 142),
        (33, 144, 141),
        (39, 173, 129),
        (92, 200, 99),
        (170, 220, 50),
        (253, 231, 37),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * 8.0;
    let i = (x.floor() as usize).min(7);
    let f = x - i as f64;
    let mix = |a: u8, b: u8| (a as f64 + (b as f64 - a as f64) * f).round() as u8;
    RGBColor(
        mix(A[i].0, A[i + 1].0),
        mix(A[i].1, A[i + 1].1),
        mix(A[i].2, A[i + 1].2),
    )
}

/// A short label of a colour-bar value: three significant digits.
pub(crate) fn tick_label(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e4).contains(&a) {
        return format!("{v:.2e}");
    }
    let digits = (2 - a.log10().floor() as i32).max(0) as usize;
    format!("{v:.digits$}")
}

/// Pixel position of (θr, φ) in a disc of radius `rad` px around `c` showing θr ≤ `rmax`.
fn to_px(c: (i32, i32), rad: f64, rmax: f64, theta_r: f64, phi_deg: f64) -> (i32, i32) {
    let r = rad * theta_r / rmax;
    let a = phi_deg.to_radians();
    (
        c.0 - (r * a.cos()).round() as i32,
        c.1 - (r * a.sin()).round() as i32,
    )
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &PolarPanel,
    rmax: f64,
    outline: bool,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let (w, h) = area.dim_in_pixel();
    let (w, h) = (w as i32, h as i32);
    let font = |size: u32| ("sans-serif", size).into_font();
    area.draw(&Text::new(
        panel.title.clone(),
        (12, 6),
        font(16).color(&BLACK),
    ))
    .map_err(e)?;
    // Disc on the left, colour bar on the right.
    let bar_w = 16;
    let bar_space = 78;
    let top = 34;
    let label_pad = 30;
    let rad = (((w - bar_space - 2 * label_pad).min(h - top - 2 * label_pad - 4)) / 2).max(10);
    let c = (label_pad + rad + 6, top + label_pad + rad);
    let radf = rad as f64;
    let (lo, hi) = panel.range;
    let log = panel.log && hi > 0.0;
    let lo = if log { lo.max(hi * 1e-3) } else { lo };
    let span = if hi > lo { hi - lo } else { 1.0 };
    let lspan = if hi > lo { (hi / lo).ln() } else { 1.0 };
    // Position of a value on the colour scale, 0…1, and back.
    let frac = |v: f64| {
        if log {
            (v.max(lo) / lo).ln() / lspan
        } else {
            (v - lo) / span
        }
    };
    let at = |f: f64| {
        if log {
            lo * (lspan * f).exp()
        } else {
            lo + span * f
        }
    };
    for cell in &panel.cells {
        let (r0, r1) = (cell.theta_r_deg.0.min(rmax), cell.theta_r_deg.1.min(rmax));
        if r1 <= r0 {
            continue;
        }
        let (p0, p1) = cell.phi_deg;
        let steps = (((p1 - p0) / 2.0).ceil() as usize).max(1);
        let mut poly = Vec::with_capacity(2 * steps + 2);
        for k in 0..=steps {
            poly.push(to_px(
                c,
                radf,
                rmax,
                r1,
                p0 + (p1 - p0) * k as f64 / steps as f64,
            ));
        }
        if r0 <= 1e-9 {
            poly.push(c);
        } else {
            for k in (0..=steps).rev() {
                poly.push(to_px(
                    c,
                    radf,
                    rmax,
                    r0,
                    p0 + (p1 - p0) * k as f64 / steps as f64,
                ));
            }
        }
        let col = if cell.value.is_finite() {
            viridis(frac(cell.value))
        } else {
            RGBColor(190, 190, 190)
        };
        area.draw(&Polygon::new(poly.clone(), col.filled()))
            .map_err(e)?;
        if outline {
            // The outline in the same colour closes the bitmap's hairline gaps between cells.
            poly.push(poly[0]);
            area.draw(&PathElement::new(poly, col.stroke_width(1)))
                .map_err(e)?;
        }
    }
    // Grid: θr circles every 15° (labelled), φ spokes every 30° (labelled every 45° … 30°).
    let grid = RGBColor(255, 255, 255).mix(0.55);
    let mut t = 15.0;
    while t <= rmax + 1e-9 {
        let pts: Vec<(i32, i32)> = (0..=120)
            .map(|k| to_px(c, radf, rmax, t, 3.0 * k as f64))
            .collect();
        area.draw(&PathElement::new(pts, grid.stroke_width(1)))
            .map_err(e)?;
        let (x, y) = to_px(c, radf, rmax, t, 112.0);
        area.draw(&Text::new(
            format!("{t:.0}°"),
            (x + 2, y - 6),
            font(11).color(&WHITE),
        ))
        .map_err(e)?;
        t += 15.0;
    }
    for k in 0..12 {
        let p = 30.0 * k as f64;
        area.draw(&PathElement::new(
            vec![c, to_px(c, radf, rmax, rmax, p)],
            grid.stroke_width(1),
        ))
        .map_err(e)?;
        let (x, y) = to_px(c, radf + 16.0, rmax, rmax, p);
        let text = format!("{p:.0}°");
        let tw = 7 * text.chars().count() as i32 / 2;
        area.draw(&Text::new(text, (x - tw, y - 7), font(12).color(&BLACK)))
            .map_err(e)?;
    }
    let outline: Vec<(i32, i32)> = (0..=180)
        .map(|k| to_px(c, radf, rmax, rmax, 2.0 * k as f64))
        .collect();
    area.draw(&PathElement::new(outline, BLACK.stroke_width(1)))
        .map_err(e)?;
    if let Some((mt, mp)) = panel.marker {
        if mt <= rmax {
            // A thin ring, so the value under it stays visible.
            let (x, y) = to_px(c, radf, rmax, mt, mp);
            area.draw(&Circle::new((x, y), 7, RED.stroke_width(2)))
                .map_err(e)?;
        }
    }
    // Colour bar.
    let bx = c.0 + rad + label_pad + 8;
    let (by0, by1) = (c.1 - rad, c.1 + rad);
    let nseg = 100;
    for k in 0..nseg {
        let ya = by1 - (by1 - by0) * k / nseg;
        let yb = by1 - (by1 - by0) * (k + 1) / nseg;
        area.draw(&Rectangle::new(
            [(bx, yb), (bx + bar_w, ya)],
            viridis((k as f64 + 0.5) / nseg as f64).filled(),
        ))
        .map_err(e)?;
    }
    area.draw(&Rectangle::new([(bx, by0), (bx + bar_w, by1)], BLACK))
        .map_err(e)?;
    for k in 0..=4 {
        let v = at(k as f64 / 4.0);
        let y = by1 - (by1 - by0) * k / 4;
        area.draw(&PathElement::new(
            vec![(bx + bar_w, y), (bx + bar_w + 4, y)],
            BLACK.stroke_width(1),
        ))
        .map_err(e)?;
        area.draw(&Text::new(
            tick_label(v),
            (bx + bar_w + 6, y - 6),
            font(12).color(&BLACK),
        ))
        .map_err(e)?;
    }
    Ok(())
}

fn draw_maps<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    subtitle: &str,
    cols: usize,
    panels: &[PolarPanel],
    rmax: f64,
    outline: bool,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    root.draw(&Text::new(
        title.to_string(),
        (14, 10),
        ("sans-serif", 22).into_font().color(&BLACK),
    ))
    .map_err(e)?;
    root.draw(&Text::new(
        subtitle.to_string(),
        (14, 40),
        ("sans-serif", 13).into_font().color(&RGBColor(60, 60, 60)),
    ))
    .map_err(e)?;
    let body = root.margin(64, 4, 4, 4);
    let rows = panels.len().div_ceil(cols.max(1)).max(1);
    let areas = body.split_evenly((rows, cols.max(1)));
    for (a, p) in areas.iter().zip(panels) {
        draw_panel(a, p, rmax, outline)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Polar maps, `cols` per row, to `stem.png` and `stem.svg`; θr is shown up to `rmax_deg`.
/// `subtitle` explains the axes (drawn under the title).
///
/// # Errors
/// No panel, a `cols` of 0, a non-positive `rmax_deg`, drawing or I/O failures; no partial
/// file is left behind.
pub fn polar_maps(
    stem: &Path,
    title: &str,
    subtitle: &str,
    cols: usize,
    panels: &[PolarPanel],
    rmax_deg: f64,
) -> Result<[PathBuf; 2], PlotError> {
    if panels.is_empty() || cols == 0 || !(rmax_deg > 0.0 && rmax_deg <= 90.0) {
        return Err(PlotError {
            path: stem.display().to_string(),
            message: format!(
                "polar maps: {} panels, {cols} columns, θr up to {rmax_deg}° (need ≥ 1 panel, \
                 ≥ 1 column, 0 < θr ≤ 90°)",
                panels.len()
            ),
        });
    }
    let rows = panels.len().div_ceil(cols) as u32;
    let size = (430 * cols as u32, 400 * rows + 70);
    write_png_svg(stem, |png, tmp| {
        if png {
            draw_maps(
                BitMapBackend::new(tmp, size).into_drawing_area(),
                title,
                subtitle,
                cols,
                panels,
                rmax_deg,
                true,
            )
        } else {
            draw_maps(
                SVGBackend::new(tmp, size).into_drawing_area(),
                title,
                subtitle,
                cols,
                panels,
                rmax_deg,
                false,
            )
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polar_cells_tile_the_disc_around_each_node() {
        // Thesis views × a half-circle of azimuths mirrored: every node inside its own cell.
        let views = [0.0, 12.0, 24.0, 36.0, 42.0, 48.0, 54.0, 60.0, 66.0, 72.0];
        let mut nodes = Vec::new();
        for &t in &views {
            for k in 0..36 {
                nodes.push((t, 5.0 + 10.0 * k as f64, t + k as f64));
            }
        }
        let cells = cells_from_nodes(&nodes);
        assert_eq!(cells.len(), nodes.len());
        for (cell, n) in cells.iter().zip({
            let mut s = nodes.clone();
            s.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
            s
        }) {
            assert!(
                cell.theta_r_deg.0 <= n.0 && n.0 <= cell.theta_r_deg.1,
                "{cell:?} {n:?}"
            );
            assert!(
                cell.phi_deg.0 < n.1 && n.1 < cell.phi_deg.1,
                "{cell:?} {n:?}"
            );
            assert_eq!(cell.value, n.2);
        }
        // Rings: 0 is a disc to 6°, 36 spans 30…39, the last reaches 75°.
        assert_eq!(cells[0].theta_r_deg, (0.0, 6.0));
        assert!(cells.iter().any(|c| c.theta_r_deg == (30.0, 39.0)));
        assert_eq!(cells.last().unwrap().theta_r_deg, (69.0, 75.0));
        // The azimuth cells of a ring cover exactly 360°.
        let ring: f64 = cells
            .iter()
            .filter(|c| c.theta_r_deg.0 == 30.0)
            .map(|c| c.phi_deg.1 - c.phi_deg.0)
            .sum();
        assert!((ring - 360.0).abs() < 1e-9, "{ring}");
    }

    #[test]
    fn polar_viridis_and_ticks_are_monotone_and_short() {
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
        assert_eq!(viridis(1.0), RGBColor(253, 231, 37));
        assert_eq!(viridis(f64::NAN), viridis(0.0));
        assert_eq!(tick_label(0.04567), "0.0457");
        assert_eq!(tick_label(1.5), "1.50");
        assert_eq!(tick_label(0.0), "0");
    }

    #[test]
    fn polar_maps_write_png_and_svg_and_refuse_nothing_to_draw() {
        let d = std::env::temp_dir().join(format!("cuticle-polar-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let nodes: Vec<(f64, f64, f64)> = (0..20)
            .flat_map(|i| (0..36).map(move |k| (4.0 * i as f64, 10.0 * k as f64, i as f64)))
            .collect();
        let panel = PolarPanel {
            title: "panel-title".into(),
            cells: cells_from_nodes(&nodes),
            range: (0.0, 19.0),
            log: false,
            marker: Some((36.0, 180.0)),
        };
        let log_panel = PolarPanel {
            log: true,
            ..panel.clone()
        };
        let [png, svg] =
            polar_maps(&d.join("m"), "T", "sub", 2, &[panel, log_panel], 80.0).unwrap();
        assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
        let s = std::fs::read_to_string(&svg).unwrap();
        assert!(s.contains("panel-title") && s.contains("<polygon"));
        assert!(polar_maps(&d.join("none"), "T", "", 1, &[], 80.0).is_err());
        assert!(!d.join("none.png").exists());
        std::fs::remove_dir_all(&d).ok();
    }
}
