//! Figures 4 and 5 with plotters, as PNG and SVG.
//!
//! Text needs a TrueType font (plotters' `ab_glyph` backend, pure Rust):
//! the first of `$ECOFUSION_FONT` and the usual DejaVu / Liberation sans
//! locations (Debian's `fonts-dejavu-core`) that exists is registered once.
//! Without a font no figure is drawn and the report says so.

use super::report::Point;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

const FONT_CANDIDATES: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Registers a sans-serif font for plotters; the error says what was tried.
pub fn ensure_font() -> Result<(), String> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let mut tried: Vec<String> = std::env::var("ECOFUSION_FONT").ok().into_iter().collect();
        tried.extend(FONT_CANDIDATES.iter().map(|s| s.to_string()));
        for p in &tried {
            if let Ok(bytes) = std::fs::read(p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    tracing::debug!(font = %p, "figure font");
                    return Ok(());
                }
            }
        }
        Err(format!("no TrueType font for the figures (tried $ECOFUSION_FONT and {})", tried.join(", ")))
    })
    .clone()
}

/// λ_E in [0, 1] to a colour (dark blue → yellow, viridis-like).
pub fn lambda_colour(l: f64) -> RGBColor {
    let t = l.clamp(0.0, 1.0).sqrt();
    let stops =
        [(68.0, 1.0, 84.0), (59.0, 82.0, 139.0), (33.0, 145.0, 140.0), (94.0, 201.0, 98.0), (253.0, 231.0, 37.0)];
    let x = t * (stops.len() - 1) as f64;
    let i = (x.floor() as usize).min(stops.len() - 2);
    let u = x - i as f64;
    let mix = |a: f64, b: f64| (a + (b - a) * u).round() as u8;
    RGBColor(mix(stops[i].0, stops[i + 1].0), mix(stops[i].1, stops[i + 1].1), mix(stops[i].2, stops[i + 1].2))
}

fn range(v: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let lo = v.clone().fold(f64::INFINITY, f64::min);
    let hi = v.fold(f64::NEG_INFINITY, f64::max);
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-3);
    (lo - pad, hi + pad)
}

fn fig4<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, points: &[Point]) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (x0, x1) = range(points.iter().map(|p| p.energy_j));
    let (y0, y1) = range(points.iter().map(|p| p.avg_loss));
    let (main, bar) = root.split_horizontally(root.dim_in_pixel().0 - 90);
    let mut chart = ChartBuilder::on(&main)
        .caption("Fig. 4: λ_E sweep, loss vs energy per gate", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(e)?;
    chart.configure_mesh().x_desc("energy per frame, px2 (J)").y_desc("average fusion loss").draw().map_err(e)?;
    let gates = ["knowledge", "deep", "attention", "loss"];
    for (k, g) in gates.iter().enumerate() {
        let pts: Vec<&Point> = points.iter().filter(|p| p.series == *g).collect();
        if pts.is_empty() {
            continue;
        }
        let line: Vec<(f64, f64)> = pts.iter().map(|p| (p.energy_j, p.avg_loss)).collect();
        chart.draw_series(LineSeries::new(line, BLACK.mix(0.25))).map_err(e)?;
        let data = pts.iter().map(|p| (p.energy_j, p.avg_loss, lambda_colour(p.lambda_e.unwrap_or(0.0))));
        let anno = match k {
            0 => chart.draw_series(data.map(|(x, y, c)| Circle::new((x, y), 6, c.filled()))).map_err(e)?,
            1 => chart.draw_series(data.map(|(x, y, c)| TriangleMarker::new((x, y), 7, c.filled()))).map_err(e)?,
            2 => chart.draw_series(data.map(|(x, y, c)| Cross::new((x, y), 6, c.stroke_width(3)))).map_err(e)?,
            _ => chart.draw_series(data.map(|(x, y, c)| Circle::new((x, y), 7, c.stroke_width(2)))).map_err(e)?,
        };
        anno.label(*g).legend(move |(x, y)| match k {
            0 => Circle::new((x, y), 5, BLACK.filled()).into_dyn(),
            1 => TriangleMarker::new((x, y), 6, BLACK.filled()).into_dyn(),
            2 => Cross::new((x, y), 5, BLACK.stroke_width(2)).into_dyn(),
            _ => Circle::new((x, y), 6, BLACK.stroke_width(2)).into_dyn(),
        });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    // Colour bar for λ_E.
    let (_, h) = bar.dim_in_pixel();
    let top = 60i32;
    let bottom = h as i32 - 60;
    let steps = 50;
    for i in 0..steps {
        let l = 1.0 - i as f64 / steps as f64;
        let ya = top + (bottom - top) * i / steps;
        let yb = top + (bottom - top) * (i + 1) / steps;
        bar.draw(&Rectangle::new([(10, ya), (30, yb)], lambda_colour(l).filled())).map_err(e)?;
    }
    let style = ("sans-serif", 14).into_font();
    bar.draw(&Text::new("λ_E", (8, top - 25), style.clone())).map_err(e)?;
    for l in [1.0f64, 0.5, 0.1, 0.01, 0.0] {
        let t = l.sqrt();
        let y = bottom - ((bottom - top) as f64 * t) as i32;
        bar.draw(&Text::new(format!("{l}"), (36, y - 7), style.clone())).map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

fn fig5<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, points: &[Point]) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let mut scenes: Vec<String> = Vec::new();
    let mut methods: Vec<String> = Vec::new();
    for p in points {
        if !scenes.contains(&p.scene) {
            scenes.push(p.scene.clone());
        }
        if !methods.contains(&p.series) {
            methods.push(p.series.clone());
        }
    }
    let colours = [RGBColor(120, 120, 120), RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44)];
    let panels = root.split_evenly((1, 2));
    for (pi, panel) in panels.iter().enumerate() {
        let value = |p: &Point| if pi == 0 { p.avg_loss } else { p.energy_j };
        let ymax = points.iter().map(value).fold(0.0, f64::max) * 1.35 + 1e-9;
        let ns = scenes.len().max(1);
        let scenes_c = scenes.clone();
        let mut chart = ChartBuilder::on(panel)
            .caption(
                if pi == 0 { "Fig. 5a: average loss per scene" } else { "Fig. 5b: energy per scene (px2, J)" },
                ("sans-serif", 20),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(0f64..ns as f64, 0f64..ymax)
            .map_err(e)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(ns * 2 + 1)
            .x_label_formatter(&move |x| {
                let i = x.floor() as usize;
                if (x - i as f64 - 0.5).abs() < 1e-6 && i < scenes_c.len() {
                    scenes_c[i].clone()
                } else {
                    String::new()
                }
            })
            .y_desc(if pi == 0 { "average fusion loss" } else { "energy per frame (J)" })
            .draw()
            .map_err(e)?;
        let w = 0.8 / methods.len().max(1) as f64;
        for (mi, m) in methods.iter().enumerate() {
            let c = colours[mi % colours.len()];
            let bars: Vec<Rectangle<(f64, f64)>> = points
                .iter()
                .filter(|p| &p.series == m)
                .filter_map(|p| {
                    let si = scenes.iter().position(|s| *s == p.scene)?;
                    let x = si as f64 + 0.1 + mi as f64 * w;
                    Some(Rectangle::new([(x, 0.0), (x + w * 0.9, value(p))], c.filled()))
                })
                .collect();
            let anno = chart.draw_series(bars).map_err(e)?;
            if pi == 0 {
                anno.label(m.clone()).legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], c.filled()));
            }
        }
        if pi == 0 {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(e)?;
        }
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Draws Figures 4 and 5 into `out` (`fig4_lambda_sweep.{png,svg}`,
/// `fig5_scenes.{png,svg}`); returns the files written. Failures are
/// logged, not fatal: the tables do not depend on them.
pub fn draw_all(out: &Path, fig4_points: &[Point], fig5_points: &[Point]) -> Vec<String> {
    if let Err(why) = ensure_font() {
        tracing::warn!(%why, "figures not drawn");
        return Vec::new();
    }
    let mut written = Vec::new();
    let mut record = |name: &str, r: Result<(), String>| match r {
        Ok(()) => written.push(name.to_string()),
        Err(why) => tracing::warn!(figure = name, %why, "figure failed"),
    };
    let size4 = (960u32, 640u32);
    let size5 = (1400u32, 560u32);
    let p = out.join("fig4_lambda_sweep.png");
    record("fig4_lambda_sweep.png", fig4(BitMapBackend::new(&p, size4).into_drawing_area(), fig4_points));
    let p = out.join("fig4_lambda_sweep.svg");
    record("fig4_lambda_sweep.svg", fig4(SVGBackend::new(&p, size4).into_drawing_area(), fig4_points));
    let p = out.join("fig5_scenes.png");
    record("fig5_scenes.png", fig5(BitMapBackend::new(&p, size5).into_drawing_area(), fig5_points));
    let p = out.join("fig5_scenes.svg");
    record("fig5_scenes.svg", fig5(SVGBackend::new(&p, size5).into_drawing_area(), fig5_points));
    written
}
