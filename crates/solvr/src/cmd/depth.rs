//! `solvr depth`: stereo depth of one frame as a colour-mapped disparity PNG and/or a PLY.

use anyhow::Context;
use solvr_stereo::{Sgm, SgmConfig, disparity_to_depth};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub data: super::dataset::DatasetArgs,
    /// Frame index.
    #[arg(long, default_value_t = 0)]
    pub frame: usize,
    /// Colour-mapped disparity PNG (near red, far blue, invalid black).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Depth projection in the camera frame as PLY, with σ_z per point.
    #[arg(long)]
    pub ply: Option<PathBuf>,
    /// Disparity as KITTI's 16-bit PNG (pixels × 256, 0 = no disparity), what the KITTI stereo
    /// devkit reads.
    #[arg(long)]
    pub disparity16: Option<PathBuf>,
    /// Metric depth (m, z along the optical axis) as float PFM or NumPy `.npy`, NaN = no depth.
    #[arg(long)]
    pub depth: Option<PathBuf>,
    /// σ_z (m) of each depth pixel, in the same formats, NaN = no depth.
    #[arg(long)]
    pub sigma: Option<PathBuf>,
    /// Aggregation paths: 3, 4, 5 or 8.
    #[arg(long)]
    pub paths: Option<solvr_stereo::Paths>,
    /// Disparities searched (8–1024).
    #[arg(long, value_parser = super::range::within(8usize, 1024))]
    pub max_disparity: Option<usize>,
    /// Depth cut (m, 0.5–1000).
    #[arg(long, value_parser = super::range::within(0.5f32, 1000.0))]
    pub max_depth: Option<f32>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    // The extension decides the format; a wrong one is refused before any matching.
    for (path, formats) in [
        (&args.out, &["png"][..]),
        (&args.ply, &["ply"]),
        (&args.disparity16, &["png"]),
        (&args.depth, solvr_io::raster::FLOAT_FORMATS),
        (&args.sigma, solvr_io::raster::FLOAT_FORMATS),
    ] {
        if let Some(p) = path {
            solvr_io::output::check_file(p, formats)?;
        }
    }
    let seq = args.data.open()?;
    if args.frame >= seq.len() {
        anyhow::bail!(
            "{}: frame {} out of range (0..{})",
            seq.name(),
            args.frame,
            seq.len()
        );
    }
    let mut config = SgmConfig::default();
    if let Some(p) = args.paths {
        config.paths = p;
    }
    if let Some(d) = args.max_disparity {
        config.max_disparity = d;
    }
    if let Some(z) = args.max_depth {
        config.max_depth = z;
    }
    let calib = seq.calib().clone();
    calib.validate().with_context(|| seq.name().to_string())?;
    let (left, right) = seq.stereo(args.frame)?;
    let sgm = Sgm::new(config.clone());
    let t = Instant::now();
    let disp = sgm
        .disparity(&left, &right)
        .with_context(|| format!("{} frame {}", seq.name(), args.frame))?;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    let depth = disparity_to_depth(
        &disp,
        &calib,
        &config.sigma,
        config.max_depth,
        config.max_sigma_z.unwrap_or(f32::INFINITY),
    );
    write_images(&args, &calib, &disp, &depth)?;
    if let Some(ply) = &args.ply {
        let proj = depth.project(&calib, Some(&left));
        solvr_io::ply::write_ply(ply, &proj.cloud, &[("sigma_z", &proj.sigma)])?;
    }
    let n = disp.width * disp.height;
    let report = serde_json::json!({
        "sequence": seq.name(),
        "frame": args.frame,
        "ms": ms,
        "disparity_density": disp.valid_count() as f64 / n as f64,
        "depth_density": depth.valid_count() as f64 / n as f64,
        "max_depth": config.max_depth,
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        for (k, v) in report.as_object().expect("object") {
            println!("{k:<18} {v}");
        }
    }
    Ok(())
}

/// The colour-mapped disparity, and the metric outputs: KITTI's 16-bit disparity, float depth
/// and σ_z.
fn write_images(
    args: &Args,
    calib: &solvr_core::Calibration,
    disp: &solvr_stereo::Disparity,
    depth: &solvr_core::DepthImage,
) -> anyhow::Result<()> {
    if let Some(out) = &args.out {
        // Scaled to the largest disparity found, so that near objects are red in every scene.
        let max_d = disp
            .disp
            .iter()
            .copied()
            .filter(|d| d.is_finite())
            .fold(1.0, f32::max);
        let rgb = solvr_stereo::colormap::disparity_rgb(&disp.disp, max_d);
        let fb = calib.fx * calib.baseline;
        solvr_eval::plot::image_with_colour_bar(
            out,
            (disp.width as u32, disp.height as u32),
            &rgb,
            solvr_stereo::colormap::jet,
            "depth (m)",
            &depth_ticks(fb as f32, max_d),
        )?;
    }
    if let Some(p) = &args.disparity16 {
        let px: Vec<u16> = disp
            .disp
            .iter()
            .map(|&d| {
                if d.is_finite() && d > 0.0 {
                    (d * 256.0).round().clamp(1.0, 65535.0) as u16
                } else {
                    0
                }
            })
            .collect();
        solvr_io::png::write_gray16(p, disp.width, disp.height, &px)?;
    }
    let masked = |v: &[f32]| -> Vec<f32> {
        v.iter()
            .zip(&depth.depth)
            .map(|(&x, z)| if z.is_finite() { x } else { f32::NAN })
            .collect()
    };
    if let Some(p) = &args.depth {
        solvr_io::raster::write_f32(p, depth.width, depth.height, &depth.depth)?;
    }
    if let Some(p) = &args.sigma {
        solvr_io::raster::write_f32(p, depth.width, depth.height, &masked(&depth.sigma))?;
    }
    Ok(())
}

/// Round depths (m) along the disparity ramp, at `t = fx·B / z / max_d`: the colour bar reads
/// in metres though the image is coloured by disparity (so near objects get the resolution).
fn depth_ticks(fb: f32, max_d: f32) -> Vec<(f32, String)> {
    const DEPTHS_M: [f32; 14] = [
        1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 50.0, 80.0, 120.0, 200.0, 500.0,
    ];
    let mut ticks: Vec<(f32, String)> = Vec::new();
    for z in DEPTHS_M {
        let t = fb / z / max_d;
        // Far depths crowd towards t = 0: a label at least 5 % of the bar from the last one.
        if (0.0..=1.0).contains(&t) && ticks.last().is_none_or(|(last, _)| last - t >= 0.05) {
            ticks.push((t, format!("{z:.0}")));
        }
    }
    ticks
}

#[cfg(test)]
mod tests {
    #[test]
    fn depth_ticks_follow_the_disparity_and_do_not_crowd() {
        // KITTI: fx·B ≈ 387 m·px; 120 px largest disparity puts 5 m at t ≈ 0.64.
        let ticks = super::depth_ticks(387.0, 120.0);
        let at = |z: &str| ticks.iter().find(|(_, l)| l == z).map(|t| t.0);
        assert!((at("5").unwrap() - 387.0 / 5.0 / 120.0).abs() < 1e-6);
        assert!(
            at("1").is_none() && at("2").is_none(),
            "beyond the largest disparity"
        );
        assert!(
            ticks.windows(2).all(|p| p[0].0 - p[1].0 >= 0.05),
            "{ticks:?}"
        );
        assert!(ticks.len() >= 5, "{ticks:?}");
    }
}
