//! `solvr inspect`: what a dataset folder holds, without reading its images.

use anyhow::Context;

#[derive(clap::Args)]
#[command(
    long_about = "Summarise a dataset: frames, duration, path length (of the poses' sensor: \
    the OXTS unit on KITTI raw, the camera otherwise), stereo baseline, LiDAR coverage and pose coverage. \
    The format is detected from the folder (KITTI odometry root or sequence folder, KITTI raw date or \
    drive folder, KITTI-360 root); --format overrides."
)]
pub struct Args {
    #[command(flatten)]
    pub data: super::dataset::DatasetArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let seq = args.data.open()?;
    let s =
        solvr_io::summarize(seq.as_ref()).with_context(|| format!("inspecting {}", seq.name()))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(());
    }
    let lidar_mean = s
        .mean_lidar_points
        .map_or_else(|| "–".to_string(), |m| format!("{m:.0}"));
    let rows: Vec<(&str, String)> = vec![
        ("sequence", s.name.clone()),
        ("format", s.format.clone()),
        (
            "frames",
            format!("{} (of {} found)", s.frames, s.frames_found),
        ),
        ("duration_s", format!("{:.3}", s.duration_s)),
        ("path_length_m", format!("{:.3}", s.path_length_m)),
        (
            "camera_path_length_m",
            format!("{:.3}", s.camera_path_length_m),
        ),
        ("stereo_baseline_m", format!("{:.4}", s.stereo_baseline_m)),
        ("fx", format!("{:.4}", s.fx)),
        ("image", format!("{}x{}", s.image_width, s.image_height)),
        ("frames_with_lidar", s.frames_with_lidar.to_string()),
        ("mean_lidar_points", lidar_mean),
        ("pose_coverage", format!("{:.3}", s.pose_coverage)),
    ];
    for (k, v) in rows {
        println!("{k:<22} {v}");
    }
    for n in &s.notes {
        println!("note: {n}");
    }
    Ok(())
}
