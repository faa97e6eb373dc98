//! A map of a field frame's incremental shear strain on a slice of the 1-3
//! plane: the spheres whose centres lie within half the slice's thickness
//! of the cell's middle along axis 2, drawn as their sections, coloured by
//! their shear strain over the frame's mean (the scale of the MCAP scenes).

use super::{FONT, REGISTER};
use crate::log::color_by;
use crate::pipeline::monitor::FIELD_COLOUR_MAX;
use crate::stages::fields::FieldFrame;
use plotters::prelude::*;
use std::path::Path;

/// Pixels of the map's plotting square, and of the figure.
const SIZE: (u32, u32) = (820, 760);

/// Write `<stem>.svg` and `<stem>.png` (the stem may hold a dot, as in
/// `strain_map_0.400`): the map of `frame` on a slice `thickness` (m) thick.
pub fn write(frame: &FieldFrame, thickness: f64, stem: &Path) -> anyhow::Result<()> {
    REGISTER.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
    let with = |ext: &str| {
        let mut s = stem.as_os_str().to_owned();
        s.push(format!(".{ext}"));
        std::path::PathBuf::from(s)
    };
    let (svg, png) = (with("svg"), with("png"));
    draw(
        frame,
        thickness,
        SVGBackend::new(&svg, SIZE).into_drawing_area(),
    )
    .map_err(|e| anyhow::anyhow!("drawing {}: {e}", svg.display()))?;
    draw(
        frame,
        thickness,
        BitMapBackend::new(&png, SIZE).into_drawing_area(),
    )
    .map_err(|e| anyhow::anyhow!("drawing {}: {e}", png.display()))?;
    Ok(())
}

fn draw<DB: DrawingBackend>(
    frame: &FieldFrame,
    thickness: f64,
    root: DrawingArea<DB, plotters::coord::Shift>,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let h = frame.cell;
    // the triaxial cell is orthogonal: axis k spans [0, H_kk]
    let (l1, l2, l3) = (h[(0, 0)] * 1e3, h[(1, 1)] * 1e3, h[(2, 2)] * 1e3);
    let mean = frame.window.mean(|l| l.shear);
    let (title, body) = root.split_vertically(40);
    title.draw(&Text::new(
        format!(
            "incremental shear strain, gamma/Delta0 {:.3} to {:.3}; slice {:.3} mm thick at x2 = L2/2",
            frame.gamma_over_delta0,
            frame.window.end_gamma_over_delta0,
            thickness * 1e3
        ),
        (15, 12),
        ("sans-serif", 18).into_font(),
    ))?;
    let (plot, scale) = body.split_horizontally(SIZE.0 - 90);
    // one scale on both axes: the ranges follow the plotting area's shape,
    // padded by a radius so that no section is cut at the edge
    let r_max = frame.particles.radius.iter().copied().fold(0.0, f64::max) * 1e3;
    let chart_on = |x: f64, y: f64| {
        ChartBuilder::on(&plot)
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(-r_max..x, -r_max..y)
    };
    let probe = chart_on(l1 + r_max, l3 + r_max)?;
    let (w, hgt) = probe.plotting_area().dim_in_pixel();
    let per_mm = (w as f64 / (l1 + 2.0 * r_max)).min(hgt as f64 / (l3 + 2.0 * r_max));
    let mut chart = chart_on(w as f64 / per_mm - r_max, hgt as f64 / per_mm - r_max)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x1 (mm), the compression axis")
        .y_desc("x3 (mm)")
        .label_style(("sans-serif", 15))
        .draw()?;
    let rgb = |value: f64| {
        let [r, g, b, _] = color_by(value, 0.0, FIELD_COLOUR_MAX);
        RGBColor((r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8)
    };
    // the cell's outline
    chart.draw_series(std::iter::once(Rectangle::new(
        [(0.0, 0.0), (l1, l3)],
        BLACK.stroke_width(1),
    )))?;
    let positions = frame.positions();
    for ((x, &r), l) in positions
        .iter()
        .zip(&frame.particles.radius)
        .zip(&frame.window.strains)
    {
        let (r, dy) = (r * 1e3, x.y * 1e3 - 0.5 * l2);
        if dy.abs() > 0.5 * thickness * 1e3 || dy.abs() >= r {
            continue;
        }
        let section = (r * r - dy * dy).sqrt();
        let value = if mean > 0.0 { l.shear / mean } else { 0.0 };
        chart.draw_series(std::iter::once(Circle::new(
            (x.x * 1e3, x.z * 1e3),
            ((section * per_mm).round() as i32).max(1),
            rgb(value).filled(),
        )))?;
    }
    // the colour scale: shear strain over the frame's mean
    let (_, height) = scale.dim_in_pixel();
    let (top, bottom) = (40i32, height as i32 - 90);
    let steps = (bottom - top).max(1);
    for y in top..=bottom {
        let t = (bottom - y) as f64 / steps as f64;
        scale.draw(&Rectangle::new(
            [(20, y), (45, y + 1)],
            rgb(t * FIELD_COLOUR_MAX).filled(),
        ))?;
    }
    let style = ("sans-serif", 15).into_font();
    scale.draw(&Text::new(
        format!("{FIELD_COLOUR_MAX}"),
        (50, top - 6),
        style.clone(),
    ))?;
    scale.draw(&Text::new("0", (50, bottom - 6), style.clone()))?;
    scale.draw(&Text::new("x mean", (8, bottom + 20), style.clone()))?;
    scale.draw(&Text::new(format!("{mean:.1e}"), (8, bottom + 40), style))?;
    root.present()?;
    Ok(())
}
