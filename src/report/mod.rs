//! Figures and tables for users: SVG and PNG line plots (plotters; the PNG
//! text uses an embedded DejaVu Sans, so no system font library is needed).

pub mod strain_map;
pub mod vtk;

use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// One curve of a figure.
pub struct Series<'a> {
    /// Its legend entry; empty for none.
    pub name: &'a str,
    pub color: RGBColor,
    pub points: Vec<(f64, f64)>,
    /// Mark each point with a circle (measured values, not a continuum).
    pub markers: bool,
}

/// A shaded vertical strip, e.g. a plateau's amplitude range or the region
/// where the discriminant changes sign.
pub struct Band<'a> {
    pub name: &'a str,
    pub color: RGBColor,
    pub x0: f64,
    pub x1: f64,
}

/// A shaded area between two curves sampled at the same x, e.g. the mean
/// of an ensemble plus and minus one standard deviation.
pub struct Area<'a> {
    pub name: &'a str,
    pub color: RGBColor,
    /// (x, lower, upper), x ascending.
    pub points: Vec<(f64, f64, f64)>,
}

/// A line figure: title, axis labels, curves and shaded strips.
pub struct LineFigure<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub series: Vec<Series<'a>>,
    pub bands: Vec<Band<'a>>,
    pub areas: Vec<Area<'a>>,
    /// Where the legend goes (clear of the data).
    pub legend: SeriesLabelPosition,
}

impl LineFigure<'_> {
    /// Write `<stem>.svg` and `<stem>.png`.
    pub fn write(&self, stem: &Path) -> anyhow::Result<()> {
        REGISTER.call_once(|| {
            // the font is a fixed, valid file compiled in
            let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
        });
        let svg = stem.with_extension("svg");
        let png = stem.with_extension("png");
        self.draw(SVGBackend::new(&svg, (900, 600)).into_drawing_area())
            .map_err(|e| anyhow::anyhow!("drawing {}: {e}", svg.display()))?;
        self.draw(BitMapBackend::new(&png, (900, 600)).into_drawing_area())
            .map_err(|e| anyhow::anyhow!("drawing {}: {e}", png.display()))?;
        Ok(())
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: DrawingArea<DB, plotters::coord::Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        root.fill(&WHITE)?;
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        let area_points = self
            .areas
            .iter()
            .flat_map(|a| a.points.iter().flat_map(|&(x, lo, hi)| [(x, lo), (x, hi)]));
        for (x, y) in self
            .series
            .iter()
            .flat_map(|s| s.points.iter().copied())
            .chain(area_points)
        {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        let pad = |a: f64, b: f64| if b > a { 0.05 * (b - a) } else { 0.5 };
        let (px, py) = (pad(x0, x1), pad(y0, y1));
        let mut chart = ChartBuilder::on(&root)
            .caption(self.title, ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d((x0 - px)..(x1 + px), (y0 - py)..(y1 + py))?;
        // tiny or huge values (a discriminant over Gs^4) need exponents
        let big = y0.abs().max(y1.abs());
        let scientific = big > 0.0 && !(1e-2..1e5).contains(&big);
        let y_format = |v: &f64| {
            if v.abs() <= 1e-9 * big {
                "0".to_string()
            } else if scientific {
                format!("{v:.1e}")
            } else {
                tick_label(*v, y1 - y0)
            }
        };
        let x_format = |v: &f64| tick_label(*v, x1 - x0);
        chart
            .configure_mesh()
            .x_desc(self.x_label)
            .y_desc(self.y_label)
            .x_label_formatter(&x_format)
            .y_label_formatter(&y_format)
            .label_style(("sans-serif", 16))
            .draw()?;
        let (ylo, yhi) = (y0 - py, y1 + py);
        for b in &self.bands {
            let color = b.color;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(b.x0, ylo), (b.x1, yhi)],
                    color.mix(0.25).filled(),
                )))?
                .label(b.name)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 20, y + 6)], color.mix(0.25).filled())
                });
        }
        for a in &self.areas {
            let color = a.color;
            let outline: Vec<(f64, f64)> = a
                .points
                .iter()
                .map(|&(x, lo, _)| (x, lo))
                .chain(a.points.iter().rev().map(|&(x, _, hi)| (x, hi)))
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline,
                    color.mix(0.2).filled(),
                )))?
                .label(a.name)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 20, y + 6)], color.mix(0.2).filled())
                });
        }
        for s in &self.series {
            let color = s.color;
            let finite = s
                .points
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite());
            let drawn =
                chart.draw_series(LineSeries::new(finite.clone(), color.stroke_width(2)))?;
            // an unnamed series (the second and later of a family) has no
            // legend entry of its own
            if !s.name.is_empty() {
                drawn.label(s.name).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
            }
            if s.markers {
                chart.draw_series(finite.map(|p| Circle::new(p, 4, color.filled())))?;
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 16))
            .position(self.legend.clone())
            .draw()?;
        root.present()?;
        Ok(())
    }
}

/// A tick's label as a person writes it: as many decimals as the axis's
/// span needs (about a fifth of it per tick), trailing zeros dropped, so
/// 0.30000000000000004 reads 0.3 and 0.9999999999 reads 1.
pub fn tick_label(v: f64, span: f64) -> String {
    let step = if span > 0.0 && span.is_finite() {
        span / 5.0
    } else {
        1.0
    };
    let decimals = (1.0 - step.log10().floor()).clamp(0.0, 10.0) as usize;
    let s = format!("{v:.decimals$}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    if s == "-0" { "0".to_string() } else { s }
}

#[cfg(test)]
mod tests {
    use super::tick_label;

    #[test]
    fn ticks_read_as_written() {
        assert_eq!(tick_label(0.30000000000000004, 1.2), "0.3");
        assert_eq!(tick_label(0.9999999999, 1.2), "1");
        assert_eq!(tick_label(1.0000000000000004, 0.05), "1");
        assert_eq!(tick_label(0.25, 1.0), "0.25");
        assert_eq!(tick_label(450.0, 300.0), "450");
        assert_eq!(tick_label(-0.00001, 1.0), "0");
        assert_eq!(tick_label(-7.5, 20.0), "-7.5");
    }
}
