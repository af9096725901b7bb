//! Line plots (ROC and robustness curves) rendered with `plotters` into a pixel buffer and
//! encoded as PNG by our own encoder. Text uses the DejaVu Sans font shipped in
//! `assets/fonts/` (embedded at build time; no system fonts needed).

use plotters::prelude::*;
use thiserror::Error;

use crate::image::Image;

const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// Errors drawing a plot.
#[derive(Debug, Error)]
#[error("plot: {0}")]
pub struct PlotError(String);

fn register_font() -> Result<(), PlotError> {
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *ONCE
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(PlotError("the embedded font could not be loaded".into()))
    }
}

/// One named curve.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// Axes and size of a plot.
#[derive(Debug, Clone)]
pub struct LinePlot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    pub width: u32,
    pub height: u32,
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

impl LinePlot {
    /// Renders the series into an RGB image.
    pub fn render(&self, series: &[Series]) -> Result<Image<u8>, PlotError> {
        register_font()?;
        let (w, h) = (self.width.max(64), self.height.max(64));
        let mut buf = vec![0u8; (w * h * 3) as usize];
        {
            let err = |e: &dyn std::fmt::Display| PlotError(e.to_string());
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| err(&e))?;
            let mut chart = ChartBuilder::on(&root)
                .caption(&self.title, (FAMILY, 22))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(52)
                .build_cartesian_2d(
                    self.x_range.0..self.x_range.1,
                    self.y_range.0..self.y_range.1,
                )
                .map_err(|e| err(&e))?;
            chart
                .configure_mesh()
                .x_desc(&self.x_label)
                .y_desc(&self.y_label)
                .label_style((FAMILY, 14))
                .draw()
                .map_err(|e| err(&e))?;
            for (i, s) in series.iter().enumerate() {
                let color = PALETTE[i % PALETTE.len()];
                chart
                    .draw_series(LineSeries::new(
                        s.points.iter().copied(),
                        color.stroke_width(2),
                    ))
                    .map_err(|e| err(&e))?
                    .label(&s.name)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font((FAMILY, 14))
                .position(SeriesLabelPosition::LowerRight)
                .draw()
                .map_err(|e| err(&e))?;
            root.present().map_err(|e| err(&e))?;
        }
        Image::from_vec(w as usize, h as usize, 3, buf).map_err(|e| PlotError(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_curves_and_text() -> Result<(), PlotError> {
        let p = LinePlot {
            title: "ROC".into(),
            x_label: "FPR".into(),
            y_label: "TPR".into(),
            x_range: (0.0, 1.0),
            y_range: (0.0, 1.0),
            width: 320,
            height: 240,
        };
        let img = p.render(&[Series {
            name: "diagonal".into(),
            points: vec![(0.0, 0.0), (1.0, 1.0)],
        }])?;
        assert_eq!(img.size(), (320, 240));
        // The first palette colour appears (the curve), and dark pixels (text, axes).
        let px: Vec<&[u8]> = img.as_slice().chunks(3).collect();
        assert!(px.iter().any(|p| *p == [31, 119, 180]));
        assert!(
            px.iter()
                .filter(|p| p[0] < 60 && p[1] < 60 && p[2] < 60)
                .count()
                > 200
        );
        Ok(())
    }
}
