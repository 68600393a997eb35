//! `solvr export-ply`: a LiDAR scan, or the map accumulated over frames, in world coordinates.

use crate::progress;
use anyhow::{Context, bail};
use std::ops::Range;
use std::path::PathBuf;

#[derive(clap::Args)]
#[command(
    long_about = "Write the LiDAR scan of one frame (--frame I) or the scans of a range of \
    frames (--frames A..B, end exclusive; A..=B inclusive) moved into the world frame by the dataset's \
    poses and calibration, as a binary PLY, PCD or KITTI .bin with intensity. Frame indices count the frames \
    that have a pose. --voxel V downsamples to one point per V-metre voxel."
)]
#[command(group(clap::ArgGroup::new("which").required(true).args(["frame", "frames"])))]
pub struct Args {
    #[command(flatten)]
    pub data: super::dataset::DatasetArgs,
    /// One frame.
    #[arg(long)]
    pub frame: Option<usize>,
    /// A range of frames: `A..B` (B excluded) or `A..=B`.
    #[arg(long)]
    pub frames: Option<String>,
    /// Output file; its extension decides the format: .ply, .pcd or .bin (KITTI).
    #[arg(long)]
    pub out: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Voxel size (m, 0.001–100) for downsampling.
    #[arg(long, value_parser = super::range::within(0.001f32, 100.0))]
    pub voxel: Option<f32>,
    /// With a .pcd output: `DATA binary_compressed` (LZF, what PCL writes for large maps)
    /// instead of `binary`.
    #[arg(long)]
    pub compress: bool,
}

fn parse_range(s: &str) -> anyhow::Result<Range<usize>> {
    let (a, b, inclusive) = if let Some((a, b)) = s.split_once("..=") {
        (a, b, true)
    } else if let Some((a, b)) = s.split_once("..") {
        (a, b, false)
    } else {
        bail!("--frames `{s}`: expected A..B or A..=B");
    };
    let a: usize = a
        .trim()
        .parse()
        .with_context(|| format!("--frames `{s}`: bad start"))?;
    let b: usize = b
        .trim()
        .parse()
        .with_context(|| format!("--frames `{s}`: bad end"))?;
    let end = if inclusive { b + 1 } else { b };
    if end <= a {
        bail!("--frames `{s}` is empty");
    }
    Ok(a..end)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    // The format is known from the name: refuse a wrong one before reading any scan.
    solvr_io::output::check_file(&args.out, solvr_io::CLOUD_FORMATS)?;
    let pcd = solvr_io::extension(&args.out) == "pcd";
    if args.compress && !pcd {
        bail!(
            "{}: --compress writes binary_compressed PCD; the output is not .pcd",
            args.out.display()
        );
    }
    let seq = args.data.open()?;
    let range = match (&args.frame, &args.frames) {
        (Some(i), _) => *i..*i + 1,
        (None, Some(r)) => parse_range(r)?,
        (None, None) => bail!("give --frame I or --frames A..B"),
    };
    if range.end > seq.len() {
        bail!("{}: frames {range:?} outside 0..{}", seq.name(), seq.len());
    }
    let with = range.clone().filter(|&i| seq.has_lidar(i)).count();
    if with == 0 {
        let why = seq
            .notes()
            .iter()
            .find(|n| n.contains("LiDAR"))
            .cloned()
            .unwrap_or_default();
        bail!("{}: no LiDAR scan in frames {range:?} {why}", seq.name());
    }
    let pb = progress::bar(range.len() as u64, "scans");
    let start = range.start;
    let (map, used) = solvr_io::lidar_map(seq.as_ref(), range.clone(), args.voxel, &|i| {
        pb.set_position((i + 1 - start) as u64)
    })?;
    pb.finish_and_clear();
    if args.compress {
        solvr_io::pcd::write_pcd_compressed(&args.out, &map)?;
    } else {
        solvr_io::write_cloud(&args.out, &map)?;
    }
    let skipped = range.len() - used;
    if args.json {
        let v = serde_json::json!({
            "dataset": seq.name(),
            "points": map.len(),
            "scans": used,
            "frames_without_lidar": skipped,
            "out": args.out.display().to_string(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "wrote {} points from {used} scan(s) of {} to {}{}",
        map.len(),
        seq.name(),
        args.out.display(),
        if skipped > 0 {
            format!(" ({skipped} frame(s) without LiDAR skipped)")
        } else {
            String::new()
        }
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::parse_range;

    #[test]
    fn ranges() {
        assert_eq!(parse_range("2..5").unwrap(), 2..5);
        assert_eq!(parse_range("2..=5").unwrap(), 2..6);
        assert!(parse_range("5..5").is_err());
        assert!(parse_range("a..5").is_err());
        assert!(parse_range("7").is_err());
    }
}
