//! PNG figures with plotters. Text needs a font and plotters is built without system-font lookup,
//! so DejaVu Sans (free licence, from Debian's fonts-dejavu-core) is compiled in and registered once.

use crate::protocol::{DistanceBin, Recall};
use plotters::prelude::*;
use plotters::style::FontStyle;
use serde::Serialize;
use solvr_core::{Error, Result};
use std::path::Path;
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register() {
    REGISTER.call_once(|| {
        // The bytes are a known-good TTF compiled in; failure would be a build defect.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

const W: u32 = 900;
const H: u32 = 600;
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

fn err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::file(path, format!("cannot draw plot: {e}"))
}

/// The legend entry of a line series.
fn line_key(c: RGBColor) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
}

/// The legend box, in one style for every figure.
fn draw_key<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    at: SeriesLabelPosition,
    path: &Path,
) -> Result<()> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(at)
        .draw()
        .map_err(|e| err(path, e))
}

/// Renders into memory, then writes the PNG atomically.
fn render(
    path: &Path,
    draw: impl FnOnce(DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    register();
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(path, e))?;
        draw(root.clone())?;
        root.present().map_err(|e| err(path, e))?;
    }
    let img = image_png(path, &buf)?;
    solvr_core::atomic::write_atomic(path, &img)
}

fn image_png(path: &Path, rgb: &[u8]) -> Result<Vec<u8>> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(rgb, W, H, image::ExtendedColorType::Rgb8)
        .map_err(|e| err(path, e))?;
    Ok(out)
}

/// Comprehensive-setup success rate per distance bin, one line per labelled series.
pub fn success_vs_distance(path: &Path, series: &[(&str, &[DistanceBin])]) -> Result<()> {
    let max_x = series
        .iter()
        .flat_map(|(_, b)| b.iter().map(|b| b.hi_m))
        .fold(20.0f64, f64::max);
    render(path, |root| {
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Registration success vs distance (Comprehensive)",
                ("sans-serif", 24),
            )
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..max_x, 0.0..100.0)
            .map_err(|e| err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("query–scan distance (m)")
            .y_desc("success (%)")
            .draw()
            .map_err(|e| err(path, e))?;
        for (k, (label, bins)) in series.iter().enumerate() {
            let c = PALETTE[k % PALETTE.len()];
            let pts: Vec<(f64, f64)> = bins
                .iter()
                .filter_map(|b| b.acc.map(|a| (0.5 * (b.lo_m + b.hi_m), 100.0 * a)))
                .collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
                .map_err(|e| err(path, e))?
                .label(*label)
                .legend(line_key(c));
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))
                .map_err(|e| err(path, e))?;
        }
        draw_key(&mut chart, SeriesLabelPosition::LowerLeft, path)?;
        Ok(())
    })
}

/// Recall@1…N curves, one line per labelled series (e.g. 5 m and 20 m).
pub fn recall_curve(path: &Path, series: &[(&str, &Recall)]) -> Result<()> {
    let n = series
        .iter()
        .map(|(_, r)| r.at.len())
        .max()
        .unwrap_or(1)
        .max(2);
    render(path, |root| {
        let mut chart = ChartBuilder::on(&root)
            .caption("Recall@N", ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(55)
            .build_cartesian_2d(1.0..n as f64, 0.0..100.0)
            .map_err(|e| err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("N (retrieved candidates)")
            .y_desc("recall (%)")
            .draw()
            .map_err(|e| err(path, e))?;
        for (k, (label, r)) in series.iter().enumerate() {
            let c = PALETTE[k % PALETTE.len()];
            let pts: Vec<(f64, f64)> =
                r.at.iter()
                    .enumerate()
                    .filter_map(|(i, v)| v.map(|v| ((i + 1) as f64, 100.0 * v)))
                    .collect();
            chart
                .draw_series(LineSeries::new(pts, c.stroke_width(2)))
                .map_err(|e| err(path, e))?
                .label(*label)
                .legend(line_key(c));
        }
        draw_key(&mut chart, SeriesLabelPosition::LowerRight, path)?;
        Ok(())
    })
}

/// Training curves: each series' values per epoch (losses on the left axis, a log scale when
/// they span more than a decade), and validation Recall@1 (%) as a dashed line on the right.
pub fn training_curves(
    path: &Path,
    losses: &[(&str, Vec<f64>)],
    recall_at_1: &[Option<f64>],
) -> Result<()> {
    let epochs = losses
        .iter()
        .map(|(_, v)| v.len())
        .chain([recall_at_1.len()])
        .max()
        .unwrap_or(1)
        .max(2);
    let vals = || {
        losses
            .iter()
            .flat_map(|(_, v)| v.iter().copied())
            .filter(|v| *v > 0.0)
    };
    let hi = vals().fold(1e-3, f64::max) * 1.1;
    let lo = vals().fold(hi, f64::min).max(hi * 1e-4) * 0.9;
    render(path, |root| {
        let mut chart = ChartBuilder::on(&root)
            .caption("Training", ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .right_y_label_area_size(60)
            .build_cartesian_2d(0.0..(epochs - 1) as f64, (lo..hi).log_scale())
            .map_err(|e| err(path, e))?
            .set_secondary_coord(0.0..(epochs - 1) as f64, 0.0..100.0);
        chart
            .configure_mesh()
            .x_desc("epoch")
            .y_desc("loss (epoch mean)")
            .draw()
            .map_err(|e| err(path, e))?;
        chart
            .configure_secondary_axes()
            .y_desc("validation Recall@1 (%)")
            .draw()
            .map_err(|e| err(path, e))?;
        for (k, (label, v)) in losses.iter().enumerate() {
            let c = PALETTE[k % PALETTE.len()];
            let pts: Vec<(f64, f64)> = v
                .iter()
                .enumerate()
                .filter(|(_, y)| **y > 0.0)
                .map(|(i, y)| (i as f64, *y))
                .collect();
            chart
                .draw_series(LineSeries::new(pts, c.stroke_width(2)))
                .map_err(|e| err(path, e))?
                .label(*label)
                .legend(line_key(c));
        }
        let pts: Vec<(f64, f64)> = recall_at_1
            .iter()
            .enumerate()
            .filter_map(|(i, r)| r.map(|r| (i as f64, 100.0 * r)))
            .collect();
        chart
            .draw_secondary_series(
                pts.iter()
                    .map(|p| Circle::new(*p, 4, BLACK.filled()))
                    .collect::<Vec<_>>(),
            )
            .map_err(|e| err(path, e))?
            .label("validation Recall@1 (right axis)")
            .legend(|(x, y)| Circle::new((x + 10, y), 4, BLACK.filled()));
        chart
            .draw_secondary_series(LineSeries::new(pts, BLACK.stroke_width(1)))
            .map_err(|e| err(path, e))?;
        draw_key(&mut chart, SeriesLabelPosition::UpperRight, path)?;
        Ok(())
    })
}

/// What happened to one query, for the top view.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Top-1 within the radius and registered successfully.
    Localised,
    /// Top-1 within the radius, registration failed.
    RegistrationFailed,
    /// Top-1 retrieval farther than the radius.
    WrongPlace,
    /// No map scan within the radius: not evaluated.
    NoMapNearby,
    /// `localize`, where the truth may be unknown: verification accepted the pose.
    Accepted,
    /// Verification rejected the pose.
    Rejected,
}

impl Outcome {
    fn style(self) -> (RGBColor, &'static str) {
        match self {
            Outcome::Localised => (RGBColor(44, 160, 44), "localised"),
            Outcome::RegistrationFailed => {
                (RGBColor(255, 127, 14), "retrieved, registration failed")
            }
            Outcome::WrongPlace => (RGBColor(214, 39, 40), "wrong place retrieved"),
            Outcome::NoMapNearby => (RGBColor(150, 150, 150), "no map scan within radius"),
            Outcome::Accepted => (RGBColor(44, 160, 44), "accepted by verification"),
            Outcome::Rejected => (RGBColor(214, 39, 40), "rejected by verification"),
        }
    }
}

/// Top view of the map (grey scan positions) with the queries coloured by outcome; coordinates
/// are ground-plane metres. `caption` says what the outcomes come from.
pub fn top_view(
    path: &Path,
    caption: &str,
    map_xy: &[[f64; 2]],
    queries: &[([f64; 2], Outcome)],
) -> Result<()> {
    let all = map_xy.iter().chain(queries.iter().map(|q| &q.0));
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in all {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    if !lo[0].is_finite() {
        lo = [0.0, 0.0];
        hi = [1.0, 1.0];
    }
    // Equal scale on both axes, so the map is not distorted.
    let span = ((hi[0] - lo[0]) / W as f64)
        .max((hi[1] - lo[1]) / H as f64)
        .max(1e-3)
        * 1.1;
    let cx = 0.5 * (lo[0] + hi[0]);
    let cy = 0.5 * (lo[1] + hi[1]);
    let (hx, hy) = (0.5 * span * W as f64, 0.5 * span * H as f64);
    render(path, |root| {
        let mut chart = ChartBuilder::on(&root)
            .caption(caption, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(cx - hx..cx + hx, cy - hy..cy + hy)
            .map_err(|e| err(path, e))?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("m")
            .y_desc("m")
            .draw()
            .map_err(|e| err(path, e))?;
        let grey = RGBColor(190, 190, 190);
        chart
            .draw_series(
                map_xy
                    .iter()
                    .map(|p| Circle::new((p[0], p[1]), 2, grey.filled())),
            )
            .map_err(|e| err(path, e))?
            .label("map scan")
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, grey.filled()));
        for o in [
            Outcome::Localised,
            Outcome::RegistrationFailed,
            Outcome::WrongPlace,
            Outcome::NoMapNearby,
            Outcome::Accepted,
            Outcome::Rejected,
        ] {
            let (c, label) = o.style();
            let pts: Vec<(f64, f64)> = queries
                .iter()
                .filter(|q| q.1 == o)
                .map(|q| (q.0[0], q.0[1]))
                .collect();
            if pts.is_empty() {
                continue;
            }
            chart
                .draw_series(pts.into_iter().map(|p| Circle::new(p, 4, c.filled())))
                .map_err(|e| err(path, e))?
                .label(label)
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(path, e))?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_pngs() {
        let dir = std::env::temp_dir().join(format!("solvr-eval-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bins = vec![DistanceBin {
            lo_m: 0.0,
            hi_m: 2.0,
            pairs: 3,
            successes: 2,
            acc: Some(2.0 / 3.0),
            rre_deg: Some(1.0),
            rte_m: Some(0.3),
        }];
        let r = Recall {
            radius_m: 5.0,
            evaluated: 3,
            at: vec![Some(0.3), Some(0.6), None, Some(0.9)],
        };
        success_vs_distance(&dir.join("a.png"), &[("bayes", &bins)]).unwrap();
        recall_curve(&dir.join("b.png"), &[("5 m", &r)]).unwrap();
        top_view(
            &dir.join("c.png"),
            "queries by outcome",
            &[[0.0, 0.0], [10.0, 5.0]],
            &[
                ([1.0, 1.0], Outcome::Localised),
                ([9.0, 4.0], Outcome::WrongPlace),
            ],
        )
        .unwrap();
        training_curves(
            &dir.join("d.png"),
            &[
                ("total", vec![20.0, 15.0, 9.0]),
                ("triplet", vec![1.0, 0.5, 0.2]),
            ],
            &[Some(0.02), Some(0.1), Some(0.3)],
        )
        .unwrap();
        for f in ["a.png", "b.png", "c.png", "d.png"] {
            let img = image::open(dir.join(f)).unwrap().to_rgb8();
            assert_eq!(img.dimensions(), (W, H));
            // Text, axes and marks were drawn: a fair share of pixels is not white.
            let inked = img.pixels().filter(|p| p.0 != [255, 255, 255]).count();
            assert!(inked > 2000, "{f}: {inked} inked pixels");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
