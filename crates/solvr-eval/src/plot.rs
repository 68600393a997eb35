//! PNG figures with plotters. Text needs a font and plotters is built without system-font lookup,
//! so DejaVu Sans (free licence, from Debian's fonts-dejavu-core) is compiled in and registered once.

use crate::protocol::{DistanceBin, Recall};
use plotters::coord::types::RangedCoordf64;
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
    render_sized(path, (W, H), |_| {}, draw)
}

/// [`render`] on a `size` canvas whose white RGB buffer `paint` fills first (an image drawn
/// pixel by pixel through plotters would cost a call per pixel).
fn render_sized(
    path: &Path,
    (w, h): (u32, u32),
    paint: impl FnOnce(&mut [u8]),
    draw: impl FnOnce(DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    register();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    paint(&mut buf);
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw(root.clone())?;
        root.present().map_err(|e| err(path, e))?;
    }
    let img = image_png(path, &buf, (w, h))?;
    solvr_core::atomic::write_atomic(path, &img)
}

fn image_png(path: &Path, rgb: &[u8], (w, h): (u32, u32)) -> Result<Vec<u8>> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(rgb, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|e| err(path, e))?;
    Ok(out)
}

/// Width (px) of the colour bar and its labels beside an image.
const BAR_W: u32 = 110;

/// An RGB image (`width` × `height`) with a colour bar on its right: `ramp(t)` is the colour
/// at `t` ∈ [0, 1] (bottom to top) and `ticks` label positions along it, e.g. depths in metres.
pub fn image_with_colour_bar(
    path: &Path,
    (width, height): (u32, u32),
    rgb: &[u8],
    ramp: impl Fn(f32) -> [u8; 3],
    title: &str,
    ticks: &[(f32, String)],
) -> Result<()> {
    if rgb.len() != (width * height * 3) as usize || width == 0 || height < 40 {
        return Err(err(
            path,
            format!("image of {width}×{height} has {} bytes", rgb.len()),
        ));
    }
    let canvas = (width + BAR_W, height);
    let (bar_x, bar_w, top, bottom) = (width + 12, 18u32, 24u32, height - 12);
    render_sized(
        path,
        canvas,
        |buf| {
            let stride = (canvas.0 * 3) as usize;
            for y in 0..height as usize {
                let src = &rgb[y * width as usize * 3..(y + 1) * width as usize * 3];
                buf[y * stride..y * stride + src.len()].copy_from_slice(src);
            }
            for y in top..bottom {
                let t = (bottom - 1 - y) as f32 / (bottom - top - 1).max(1) as f32;
                let c = ramp(t);
                for x in bar_x..bar_x + bar_w {
                    let i = y as usize * stride + x as usize * 3;
                    buf[i..i + 3].copy_from_slice(&c);
                }
            }
        },
        |root| {
            let style = ("sans-serif", 13).into_font().color(&BLACK);
            let text = |s: &str, at: (i32, i32)| {
                root.draw(&Text::new(s.to_string(), at, style.clone()))
                    .map_err(|e| err(path, e))
            };
            text(title, (width as i32 + 6, 4))?;
            let span = (bottom - top - 1) as f32;
            for (t, label) in ticks.iter().filter(|(t, _)| (0.0..=1.0).contains(t)) {
                let y = (bottom - 1) as i32 - (t * span).round() as i32;
                let x0 = (bar_x + bar_w) as i32;
                root.draw(&PathElement::new(vec![(x0, y), (x0 + 5, y)], BLACK))
                    .map_err(|e| err(path, e))?;
                text(label, (x0 + 8, y - 6))?;
            }
            Ok(())
        },
    )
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
    let (xs, ys) = top_view_extent(map_xy, queries);
    render(path, |root| {
        let mut chart = ChartBuilder::on(&root)
            .caption(caption, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(xs, ys)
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
        draw_outcomes(&mut chart, queries, path)?;
        draw_key(&mut chart, SeriesLabelPosition::MiddleRight, path)
    })
}

/// The x and y ranges of the top view: every point inside, at equal scale on both axes (so the
/// map is not distorted), with a margin.
fn top_view_extent(
    map_xy: &[[f64; 2]],
    queries: &[([f64; 2], Outcome)],
) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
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
    let span = ((hi[0] - lo[0]) / W as f64)
        .max((hi[1] - lo[1]) / H as f64)
        .max(1e-3)
        * 1.1;
    let cx = 0.5 * (lo[0] + hi[0]);
    let cy = 0.5 * (lo[1] + hi[1]);
    let (hx, hy) = (0.5 * span * W as f64, 0.5 * span * H as f64);
    (cx - hx..cx + hx, cy - hy..cy + hy)
}

/// The queries, one series (and legend entry) per outcome that occurs.
fn draw_outcomes<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    queries: &[([f64; 2], Outcome)],
    path: &Path,
) -> Result<()> {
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
    Ok(())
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

    #[test]
    fn colour_bar_sits_beside_the_untouched_image() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (64u32, 50u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
        let path = dir.path().join("bar.png");
        let ramp = |t: f32| [(255.0 * t) as u8, 0, (255.0 * (1.0 - t)) as u8];
        let ticks = [(0.1, "50".to_string()), (0.9, "5".to_string())];
        image_with_colour_bar(&path, (w, h), &rgb, ramp, "depth (m)", &ticks).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (w + BAR_W, h));
        for (x, y) in [(0, 0), (63, 49), (17, 33)] {
            let i = ((y * w + x) * 3) as usize;
            assert_eq!(img.get_pixel(x, y).0, [rgb[i], rgb[i + 1], rgb[i + 2]]);
        }
        // The bar runs from the ramp's 0 (blue) at the bottom to 1 (red) at the top.
        let (bottom, top) = (img.get_pixel(w + 20, h - 13).0, img.get_pixel(w + 20, 24).0);
        assert!(bottom[2] > 240 && bottom[0] < 15, "{bottom:?}");
        assert!(top[0] > 240 && top[2] < 15, "{top:?}");
        let labels = (w + 30..w + BAR_W)
            .flat_map(|x| (0..h).map(move |y| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0 != [255, 255, 255])
            .count();
        assert!(labels > 20, "tick labels drawn: {labels} inked pixels");
        assert!(image_with_colour_bar(&path, (w, h), &rgb[3..], ramp, "", &[]).is_err());
    }
}
